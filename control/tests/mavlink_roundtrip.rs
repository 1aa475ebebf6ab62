//! The MAVLink link against the `mavlink` crate's own parser, over real loopback UDP
//! and a pseudo-terminal: what we send parses back field by field (CRC checked by the
//! parser), and what a vehicle sends (HEARTBEAT, ATTITUDE, TIMESYNC) is understood.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion};
use nalgebra::{UnitQuaternion, Vector3};
use ocellus_clock::ManualClock;
use ocellus_control::actuator::Actuator;
use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::mavlink_link::common::{
    ATTITUDE_DATA, HEARTBEAT_DATA, MavAutopilot, MavEstimatorType, MavFrame, MavMessage,
    MavModeFlag, MavState, MavType, TIMESYNC_DATA,
};
use ocellus_control::mavlink_link::{
    AttitudeTargetConfig, Endpoint, MavlinkAttitude, MavlinkConfig, MavlinkError, MavlinkLink,
    MocapPose, OurType, VisionConfig, VisionMessage, VisionPoseSender, YawSource,
};

/// A fake vehicle: a UDP socket that parses what it receives with the mavlink crate.
struct Vehicle {
    socket: UdpSocket,
    seq: u8,
}

impl Vehicle {
    fn new() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_secs(5)))
            .unwrap();
        Self { socket, seq: 0 }
    }

    fn port(&self) -> u16 {
        self.socket.local_addr().unwrap().port()
    }

    /// Receives one datagram and parses every frame in it (MAVLink 2 only).
    fn recv(&self) -> Vec<(MavHeader, MavMessage, Vec<u8>)> {
        let mut buf = [0u8; 2048];
        let (n, _) = self.socket.recv_from(&mut buf).unwrap();
        let bytes = buf[..n].to_vec();
        assert_eq!(bytes[0], mavlink::MAV_STX_V2, "not a MAVLink 2 frame");
        let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
        let mut out = Vec::new();
        while let Ok((h, m)) = reader.read_message::<MavMessage>(MavlinkVersion::V2) {
            out.push((h, m, bytes.clone()));
        }
        assert!(!out.is_empty(), "datagram did not parse: {bytes:02x?}");
        out
    }

    /// The next parsed message that is not a HEARTBEAT.
    fn recv_non_heartbeat(&self) -> (MavHeader, MavMessage) {
        loop {
            for (h, m, _) in self.recv() {
                if !matches!(m, MavMessage::HEARTBEAT(_)) {
                    return (h, m);
                }
            }
        }
    }

    fn send_to(&mut self, port: u16, msg: &MavMessage) {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(
            MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: self.seq,
            },
            msg,
        );
        self.seq = self.seq.wrapping_add(1);
        self.socket
            .send_to(raw.raw_bytes(), ("127.0.0.1", port))
            .unwrap();
    }
}

fn udpout(port: u16) -> Endpoint {
    format!("udpout:127.0.0.1:{port}").parse().unwrap()
}

fn heartbeat_from_px4() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 6 << 16, // PX4 offboard main mode
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
            | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Polls `link` until `cond` holds (bounded: the datagram is on loopback already).
fn service_until<C: ocellus_clock::Clock>(
    link: &mut MavlinkLink<C>,
    mut cond: impl FnMut(&MavlinkLink<C>) -> bool,
) {
    let deadline = Instant::now() + Duration::from_secs(5);
    while !cond(link) {
        assert!(Instant::now() < deadline, "condition not reached: {link:?}");
        link.service().unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn attitude_target_and_heartbeat_parse_back_with_our_ids() {
    let vehicle = Vehicle::new();
    let clock = ManualClock::new(12_345_000_000);
    let cfg = MavlinkConfig {
        system_id: 42,
        component_id: 191,
        our_type: OurType::OnboardController,
        ..MavlinkConfig::default()
    };
    let link = MavlinkLink::open(&udpout(vehicle.port()), cfg, &clock).unwrap();
    let mut fc = MavlinkAttitude::new(link, AttitudeTargetConfig::default());

    // No yaw yet: refused, nothing but the heartbeat leaves.
    let cmd = AttitudeCommand {
        roll_rad: 0.1,
        pitch_rad: -0.05,
        yaw_rate_rad_s: 0.3,
        thrust: 0.62,
    };
    assert!(matches!(
        fc.send(&cmd),
        Err(MavlinkError::YawUnknown { .. })
    ));
    let first = vehicle.recv();
    let (h, m, _) = &first[0];
    match m {
        MavMessage::HEARTBEAT(hb) => {
            assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
            assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
            assert_eq!(hb.mavlink_version, 3);
        }
        other => panic!("expected HEARTBEAT, got {other:?}"),
    }
    assert_eq!((h.system_id, h.component_id, h.sequence), (42, 191, 0));

    fc.set_yaw_enu_rad(0.0).unwrap();
    fc.send(&cmd).unwrap();
    let (h, m) = vehicle.recv_non_heartbeat();
    assert_eq!((h.system_id, h.component_id, h.sequence), (42, 191, 1));
    let MavMessage::SET_ATTITUDE_TARGET(sat) = m else {
        panic!("expected SET_ATTITUDE_TARGET, got {m:?}");
    };
    assert_eq!(sat.time_boot_ms, 12_345);
    assert_eq!((sat.target_system, sat.target_component), (1, 1));
    assert_eq!(sat.type_mask.bits(), 0b11);
    assert!((sat.thrust - 0.62).abs() < 1e-6);
    assert!((sat.body_yaw_rate + 0.3).abs() < 1e-6);
    // Nose east, small roll and pitch: NED Euler (0.1, +0.05, 90°).
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(sat.q[0]),
        f64::from(sat.q[1]),
        f64::from(sat.q[2]),
        f64::from(sat.q[3]),
    ));
    let (r, p, y) = q.euler_angles();
    assert!((r - 0.1).abs() < 1e-6 && (p - 0.05).abs() < 1e-6, "{r} {p}");
    assert!((y - std::f64::consts::FRAC_PI_2).abs() < 1e-6, "{y}");
    assert_eq!(fc.sent(), 1);

    // Non-finite input: a typed error and nothing on the wire.
    let bad = AttitudeCommand {
        thrust: f64::NAN,
        ..cmd
    };
    assert!(matches!(
        fc.send(&bad),
        Err(MavlinkError::NonFinite {
            field: "thrust",
            ..
        })
    ));
    vehicle
        .socket
        .set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let mut buf = [0u8; 512];
    assert!(
        vehicle.socket.recv_from(&mut buf).is_err(),
        "something was sent for a NaN command"
    );

    // A second heartbeat only after the interval.
    vehicle
        .socket
        .set_read_timeout(Some(Duration::from_secs(5)))
        .unwrap();
    clock.advance_ns(1_000_000_000);
    fc.link_mut().service().unwrap();
    let (h, m, _) = &vehicle.recv()[0];
    assert!(matches!(m, MavMessage::HEARTBEAT(_)), "{m:?}");
    assert_eq!(h.sequence, 2);
    assert_eq!(fc.link().counters().heartbeats, 2);
}

#[test]
fn vision_messages_parse_back_and_rate_limit_by_stamp() {
    let vehicle = Vehicle::new();
    let clock = ManualClock::new(1_000_000_000);
    let mut link =
        MavlinkLink::open(&udpout(vehicle.port()), MavlinkConfig::default(), &clock).unwrap();
    link.send_heartbeat().unwrap();
    let _ = vehicle.recv();
    let mut odom = VisionPoseSender::new(VisionConfig::default()).unwrap();
    let q = UnitQuaternion::from_euler_angles(0.05, -0.1, 0.4);
    let mut pose = MocapPose::new(2_000_000_000, Vector3::new(0.3, -1.2, 0.8), q);
    pose.velocity_enu_m_s = Some(Vector3::new(0.2, 0.1, -0.05));
    pose.position_variance_enu_m2 = Some(Vector3::new(1e-6, 2e-6, 3e-6));
    pose.quality_percent = Some(95);

    assert!(odom.send(&mut link, &pose).unwrap());
    let (h, m) = vehicle.recv_non_heartbeat();
    assert_eq!((h.system_id, h.component_id), (255, 190));
    let MavMessage::ODOMETRY(o) = m else {
        panic!("expected ODOMETRY, got {m:?}");
    };
    assert_eq!(o.time_usec, 2_000_000);
    assert_eq!((o.x, o.y, o.z), (-1.2, 0.3, -0.8));
    assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
    assert_eq!(o.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
    assert_eq!(
        o.estimator_type,
        MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
    );
    assert_eq!(o.quality, 95);
    assert_eq!(o.reset_counter, 0);
    assert_eq!(o.pose_covariance[0], 2e-6);
    assert!(o.pose_covariance[15].is_nan());
    // The body-frame velocity rotates back onto the NED one.
    let q_ned = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(o.q[0]),
        f64::from(o.q[1]),
        f64::from(o.q[2]),
        f64::from(o.q[3]),
    ));
    let v_ned = q_ned * Vector3::new(f64::from(o.vx), f64::from(o.vy), f64::from(o.vz));
    assert!(
        (v_ned - Vector3::new(0.1, 0.2, 0.05)).norm() < 1e-6,
        "{v_ned}"
    );

    // 10 ms later: under the 50 Hz limit, skipped; 20 ms later: sent.
    pose.stamp_ns += 10_000_000;
    assert!(!odom.send(&mut link, &pose).unwrap());
    pose.stamp_ns += 10_000_000;
    odom.reset();
    assert!(odom.send(&mut link, &pose).unwrap());
    let (_, m) = vehicle.recv_non_heartbeat();
    let MavMessage::ODOMETRY(o) = m else {
        panic!("{m:?}")
    };
    assert_eq!(o.reset_counter, 1);
    assert_eq!(o.time_usec, 2_020_000);
    assert_eq!(odom.counters().rate_limited, 1);

    let mut vpe = VisionPoseSender::new(VisionConfig {
        message: VisionMessage::VisionPositionEstimate,
        ..VisionConfig::default()
    })
    .unwrap();
    assert!(vpe.send(&mut link, &pose).unwrap());
    let (_, m) = vehicle.recv_non_heartbeat();
    let MavMessage::VISION_POSITION_ESTIMATE(v) = m else {
        panic!("{m:?}")
    };
    assert_eq!(v.usec, 2_020_000);
    assert!((v.roll - 0.05).abs() < 1e-6);
    assert!((v.pitch - 0.1).abs() < 1e-6);
    assert!((f64::from(v.yaw) - (std::f64::consts::FRAC_PI_2 - 0.4)).abs() < 1e-6);
    assert_eq!(v.covariance[6], 1e-6);
}

#[test]
fn vehicle_heartbeat_attitude_and_timesync_are_handled() {
    let mut vehicle = Vehicle::new();
    let clock = ManualClock::new(5_000_000_000);
    let link =
        MavlinkLink::open(&udpout(vehicle.port()), MavlinkConfig::default(), &clock).unwrap();
    let mut fc = MavlinkAttitude::new(
        link,
        AttitudeTargetConfig {
            yaw_source: YawSource::Vehicle {
                max_age_ns: 500_000_000,
            },
            ..AttitudeTargetConfig::default()
        },
    );
    fc.link_mut().service().unwrap(); // our first heartbeat tells nobody our port; udpout knows it
    let our_port = fc.link().local_addr().unwrap().port();
    let _ = vehicle.recv();
    assert!(!fc.link().vehicle_alive(3_000_000_000));

    vehicle.send_to(our_port, &heartbeat_from_px4());
    vehicle.send_to(
        our_port,
        &MavMessage::ATTITUDE(ATTITUDE_DATA {
            time_boot_ms: 99,
            roll: 0.0,
            pitch: 0.0,
            yaw: 0.5, // NED heading 0.5 rad = ENU yaw π/2 − 0.5
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        }),
    );
    vehicle.send_to(
        our_port,
        &MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1: 777_000,
            target_system: 0,
            target_component: 0,
        }),
    );
    service_until(fc.link_mut(), |l| {
        l.vehicle_attitude().is_some() && l.counters().timesync_replies == 1
    });
    let hb = *fc.link().vehicle_heartbeat().unwrap();
    assert_eq!(hb.mav_type, MavType::MAV_TYPE_QUADROTOR as u32);
    assert_eq!(hb.autopilot, MavAutopilot::MAV_AUTOPILOT_PX4 as u32);
    assert!(hb.armed());
    assert!(fc.link().vehicle_alive(3_000_000_000));
    let yaw = fc.link().vehicle_attitude().unwrap().yaw_enu_rad();
    assert!((yaw - (std::f64::consts::FRAC_PI_2 - 0.5)).abs() < 1e-6);

    let (_, m) = vehicle.recv_non_heartbeat();
    let MavMessage::TIMESYNC(t) = m else {
        panic!("expected the TIMESYNC reply, got {m:?}")
    };
    assert_eq!(t.tc1, 5_000_000_000);
    assert_eq!(t.ts1, 777_000);
    assert_eq!((t.target_system, t.target_component), (1, 1));

    // The vehicle's heading is the yaw the set-point keeps.
    fc.send(&AttitudeCommand {
        thrust: 0.5,
        ..AttitudeCommand::default()
    })
    .unwrap();
    let (_, m) = vehicle.recv_non_heartbeat();
    let MavMessage::SET_ATTITUDE_TARGET(sat) = m else {
        panic!("{m:?}")
    };
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        f64::from(sat.q[0]),
        f64::from(sat.q[1]),
        f64::from(sat.q[2]),
        f64::from(sat.q[3]),
    ));
    assert!((q.euler_angles().2 - 0.5).abs() < 1e-6);

    // Four seconds of silence: the vehicle is gone, and its ATTITUDE is too old to use.
    clock.advance_ns(4_000_000_000);
    assert!(!fc.link().vehicle_alive(3_000_000_000));
    assert!(matches!(
        fc.send(&AttitudeCommand::default()),
        Err(MavlinkError::YawUnknown { .. })
    ));
}

#[test]
fn udpin_waits_for_the_vehicle_then_replies_to_it() {
    let mut vehicle = Vehicle::new();
    let clock = ManualClock::new(0);
    let ep: Endpoint = "udpin:127.0.0.1:0".parse().unwrap();
    let mut link = MavlinkLink::open(&ep, MavlinkConfig::default(), &clock).unwrap();
    // No peer: the heartbeat is skipped quietly, a message is an error.
    assert_eq!(link.service().unwrap(), 0);
    assert!(matches!(
        link.send_heartbeat(),
        Err(MavlinkError::NoPeer { .. })
    ));
    let port = link.local_addr().unwrap().port();
    vehicle.send_to(port, &heartbeat_from_px4());
    service_until(&mut link, |l| l.vehicle_heartbeat().is_some());
    assert_eq!(link.peer_addr().unwrap().port(), vehicle.port());
    link.send_heartbeat().unwrap();
    assert!(
        vehicle
            .recv()
            .iter()
            .any(|(_, m, _)| matches!(m, MavMessage::HEARTBEAT(_)))
    );
}

#[test]
fn serial_link_over_a_pseudo_terminal() {
    let (mut master, slave) = serialport::TTYPort::pair().unwrap();
    let path = serialport::SerialPort::name(&slave).unwrap();
    drop(slave); // the device stays while the master is open; we open it by path
    let clock = ManualClock::new(3_000_000);
    let ep: Endpoint = format!("serial:{path}:921600").parse().unwrap();
    let link = MavlinkLink::open(&ep, MavlinkConfig::default(), &clock).unwrap();
    let mut fc = MavlinkAttitude::new(link, AttitudeTargetConfig::default());
    fc.set_yaw_enu_rad(std::f64::consts::FRAC_PI_2).unwrap(); // nose north: heading 0
    fc.send(&AttitudeCommand {
        thrust: 0.25,
        ..AttitudeCommand::default()
    })
    .unwrap();
    serialport::SerialPort::set_timeout(&mut master, Duration::from_secs(5)).unwrap();
    let mut reader = mavlink::MavlinkReader::new(&mut master);
    let mut got = Vec::new();
    while got.len() < 2 {
        let (_, m) = reader
            .read_message::<MavMessage>(MavlinkVersion::V2)
            .unwrap();
        got.push(m);
    }
    assert!(matches!(got[0], MavMessage::HEARTBEAT(_)), "{:?}", got[0]);
    let MavMessage::SET_ATTITUDE_TARGET(sat) = &got[1] else {
        panic!("{:?}", got[1])
    };
    assert_eq!(sat.time_boot_ms, 3);
    assert!((sat.q[0] - 1.0).abs() < 1e-6, "{:?}", sat.q);
    assert_eq!(sat.thrust, 0.25);

    // The vehicle answers over the same wire.
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message(
        MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        },
        &heartbeat_from_px4(),
    );
    std::io::Write::write_all(reader.get_mut(), raw.raw_bytes()).unwrap();
    service_until(fc.link_mut(), |l| l.vehicle_heartbeat().is_some());
    assert_eq!(
        fc.link().vehicle_heartbeat().unwrap().autopilot,
        MavAutopilot::MAV_AUTOPILOT_PX4 as u32
    );

    // The port vanishes (the other end closes): a receive error naming the port, not a hang.
    drop(reader);
    drop(master);
    let deadline = Instant::now() + Duration::from_secs(5);
    let e = loop {
        assert!(
            Instant::now() < deadline,
            "no error after the port vanished"
        );
        match fc.link_mut().poll() {
            Ok(Some(_)) => continue,
            Ok(None) => std::thread::sleep(Duration::from_millis(1)),
            Err(e) => break e,
        }
    };
    assert!(matches!(e, MavlinkError::Receive { .. }), "{e:?}");
    assert!(e.to_string().contains(&path), "{e}");
}
