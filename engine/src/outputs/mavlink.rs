//! The rig's MAVLink vehicles (`[[vehicles]]`, `crate::rig::vehicles`; `docs/VEHICLES.md`).
//!
//! A vehicle in `pose` mode gets its rigid body's pose as external vision (ODOMETRY or
//! VISION_POSITION_ESTIMATE) at 30–50 Hz, with a covariance from the fit's residual, a
//! `reset_counter` that goes up when the pose jumps, our HEARTBEAT and TIMESYNC answers.
//! It runs as an output does ([`crate::outputs`]): a thread of its own, its own
//! subscription to the tracks, never in fusion's way; what it sent and refused is in [`VehicleCounters`].
//!
//! Only a measured pose is sent: a body that is not seen, only predicted (coasting), not
//! finite, or whose exposure is older than `max_age_frames` periods when it could be sent
//! is counted and skipped, so the autopilot's estimator never fuses a made-up or stale
//! position (its own timeout then takes over, as on a real rig when the markers vanish).

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use ocellus_clock::MonotonicClock;
use ocellus_control::mavlink_link::{MavlinkError, MavlinkLink, MocapPose, VisionPoseSender};
use serde::Serialize;

use super::{Complaints, OutputCounters, OutputError, RigInfo, Sink};
use crate::rig::vehicles::{PoseSettings, VehicleMode, VehicleSettings};
use crate::wire::{POSE_KABSCH, POSE_RAYS, TracksMessage};

/// What a vehicle's stream did, for the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct VehicleCounters {
    /// Poses sent (ODOMETRY or VISION_POSITION_ESTIMATE).
    pub poses_sent: u64,
    /// Tracks messages without a measured pose of the body (not seen, or only predicted).
    pub not_measured: u64,
    /// Poses with a non-finite position, orientation or residual: never sent.
    pub non_finite: u64,
    /// Poses older than `max_age_frames` periods when they could be sent: not sent.
    pub stale: u64,
    /// Poses left out by the rate limit.
    pub rate_limited: u64,
    /// Jumps of the pose: `reset_counter` increments.
    pub resets: u64,
    /// Sends that failed (an unreachable peer, a full buffer).
    pub send_errors: u64,
    /// Poses not sent because a udpin link has not heard its autopilot yet (nobody to
    /// send to: not an error).
    pub no_peer: u64,
    /// Our HEARTBEATs sent.
    pub heartbeats_sent: u64,
    /// The autopilot's HEARTBEATs received.
    pub vehicle_heartbeats: u64,
    /// TIMESYNC requests answered.
    pub timesync_replies: u64,
    /// Datagrams from someone other than the peer, dropped unread.
    pub foreign_datagrams: u64,
    /// Frames from another MAVLink system, ignored.
    pub other_systems: u64,
    /// Frames that did not parse.
    pub parse_errors: u64,
    /// Whether the autopilot said it was armed in its last HEARTBEAT.
    pub vehicle_armed: bool,
    /// An offboard vehicle's flight (mode `offboard`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flight: Option<super::offboard::FlightReport>,
}

/// One `[[vehicles]]` entry in `pose` mode, its link open.
pub struct PoseVehicle {
    name: String,
    body_id: u32,
    settings: PoseSettings,
    max_age_ns: u64,
    /// RMS distance of the body's markers from their centroid, m: a residual of σ over
    /// this lever is an attitude error of about σ / radius rad.
    radius_m: f64,
    link: MavlinkLink<MonotonicClock>,
    sender: VisionPoseSender,
    last_measured: Option<(u64, Vector3<f64>)>,
    counters: VehicleCounters,
    complaints: Complaints,
    heard: bool,
}

impl std::fmt::Debug for PoseVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PoseVehicle")
            .field("name", &self.name)
            .field("link", &self.link)
            .finish_non_exhaustive()
    }
}

/// The sink of one `[[vehicles]]` entry, its link open (a serial port or UDP socket that
/// cannot be opened fails the start-up, naming the vehicle and the endpoint).
/// An offboard vehicle with `control` takes the control socket's commands.
pub fn sink(
    v: &VehicleSettings,
    rig: &RigInfo,
    control: Option<super::control::VehicleEnd>,
) -> Result<Box<dyn Sink>, OutputError> {
    match v.mode {
        VehicleMode::Pose => Ok(Box::new(PoseVehicle::open(v, rig)?)),
        VehicleMode::Offboard => Ok(Box::new(
            super::offboard::OffboardVehicle::open(v, rig)?.with_control(control),
        )),
    }
}

impl PoseVehicle {
    /// Opens the vehicle's link.
    pub fn open(v: &VehicleSettings, rig: &RigInfo) -> Result<Self, OutputError> {
        let name = v.name().to_owned();
        let link_error = |e: MavlinkError| OutputError::Vehicle {
            vehicle: name.clone(),
            reason: e.to_string(),
        };
        let body = rig
            .bodies
            .iter()
            .find(|b| b.name == v.body)
            .ok_or_else(|| OutputError::Vehicle {
                vehicle: name.clone(),
                reason: format!("no rigid body {:?}", v.body),
            })?;
        let endpoint = v.parsed_endpoint().map_err(|reason| OutputError::Vehicle {
            vehicle: name.clone(),
            reason,
        })?;
        let link =
            MavlinkLink::open(&endpoint, v.link_config(), MonotonicClock).map_err(link_error)?;
        let sender = VisionPoseSender::new(v.pose.vision_config()).map_err(link_error)?;
        let n = body.markers_m.len().max(1) as f64;
        let centroid = body
            .markers_m
            .iter()
            .fold(Vector3::zeros(), |a, m| a + Vector3::from(*m))
            / n;
        let radius_m = (body
            .markers_m
            .iter()
            .map(|m| (Vector3::from(*m) - centroid).norm_squared())
            .sum::<f64>()
            / n)
            .sqrt()
            .max(0.01);
        let period_ns = (1e9 / rig.rate_hz) as u64;
        Ok(PoseVehicle {
            name,
            body_id: body.id,
            settings: v.pose,
            max_age_ns: period_ns.saturating_mul(u64::from(v.pose.max_age_frames)),
            radius_m,
            link,
            sender,
            last_measured: None,
            counters: VehicleCounters::default(),
            complaints: Complaints::default(),
            heard: false,
        })
    }

    /// The pose of the body in `msg`, if measured this frame and finite.
    fn measured(&mut self, msg: &TracksMessage) -> Option<MocapPose> {
        let Some(b) = msg.bodies().iter().find(|b| b.id == self.body_id) else {
            self.counters.not_measured += 1;
            return None;
        };
        if b.method != POSE_KABSCH && b.method != POSE_RAYS {
            self.counters.not_measured += 1;
            return None;
        }
        let finite = b
            .position
            .iter()
            .chain(&b.quaternion)
            .all(|v| v.is_finite())
            && b.residual.is_finite();
        let [w, x, y, z] = b.quaternion;
        let q = Quaternion::new(w, x, y, z);
        if !finite || q.norm() < 0.5 {
            self.counters.non_finite += 1;
            return None;
        }
        let sigma = b.residual.max(self.settings.min_sigma_m);
        let var = sigma * sigma;
        let att = (sigma / self.radius_m).powi(2);
        let mut pose = MocapPose::new(
            msg.stamps.exposure_ns,
            Vector3::from(b.position),
            UnitQuaternion::from_quaternion(q),
        );
        pose.position_variance_enu_m2 = Some(Vector3::repeat(var));
        pose.attitude_variance_rad2 = Some(Vector3::repeat(att));
        Some(pose)
    }

    /// Whether `pose` jumped from the last measured one by more than the vehicle can move.
    fn jumped(&mut self, pose: &MocapPose) -> bool {
        let jumped = self.last_measured.is_some_and(|(t, p)| {
            let dt = pose.stamp_ns.saturating_sub(t) as f64 * 1e-9;
            (pose.position_enu_m - p).norm()
                > self.settings.reset_jump_m + self.settings.max_speed_m_s * dt
        });
        self.last_measured = Some((pose.stamp_ns, pose.position_enu_m));
        jumped
    }

    /// The vehicle's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The link (shared with the offboard set-points: one socket, one sequence).
    pub fn link(&self) -> &MavlinkLink<MonotonicClock> {
        &self.link
    }

    /// The link, to send on.
    pub fn link_mut(&mut self) -> &mut MavlinkLink<MonotonicClock> {
        &mut self.link
    }

    /// The last measured, finite pose's exposure stamp and position.
    pub fn last_measured(&self) -> Option<(u64, Vector3<f64>)> {
        self.last_measured
    }

    /// Whether the autopilot has been heard.
    pub fn heard(&self) -> bool {
        self.heard
    }

    fn complain(&mut self, what: &str, e: &MavlinkError) {
        if self.complaints.should_log() {
            tracing::warn!(vehicle = %self.name, error = %e, "{what}");
        }
    }
}

impl Sink for PoseVehicle {
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize {
        let Some(pose) = self.measured(msg) else {
            return 0;
        };
        if self.jumped(&pose) {
            self.sender.reset();
            self.counters.resets += 1;
            tracing::warn!(
                vehicle = %self.name,
                reset_counter = self.sender.reset_counter(),
                "the pose jumped: reset_counter incremented"
            );
        }
        if now_ns.saturating_sub(pose.stamp_ns) > self.max_age_ns {
            self.counters.stale += 1;
            return 0;
        }
        match self.sender.send(&mut self.link, &pose) {
            Ok(true) => {
                self.counters.poses_sent += 1;
                1
            }
            Ok(false) => 0,
            Err(ocellus_control::mavlink_link::MavlinkError::NoPeer { .. }) => {
                self.counters.no_peer += 1;
                0
            }
            Err(e) => {
                self.counters.send_errors += 1;
                self.complain("pose not sent", &e);
                0
            }
        }
    }

    fn poll(&mut self, _now_ns: u64) {
        if let Err(e) = self.link.service() {
            self.counters.send_errors += 1;
            self.complain("MAVLink link", &e);
        }
        if !self.heard
            && let Some(hb) = self.link.vehicle_heartbeat()
        {
            self.heard = true;
            tracing::info!(
                vehicle = %self.name,
                system = hb.system_id,
                autopilot = hb.autopilot,
                armed = hb.armed(),
                peer = ?self.link.peer_addr(),
                "autopilot heard"
            );
        }
    }

    fn counters(&self) -> OutputCounters {
        let v = self.vehicle().unwrap_or_default();
        OutputCounters {
            frames_sent: v.poses_sent,
            send_errors: v.send_errors,
            malformed: v.parse_errors + v.foreign_datagrams + v.other_systems,
            connections: u64::from(self.heard),
            dropped_clients: 0,
            clients: u64::from(
                self.link
                    .vehicle_alive(ocellus_control::mavlink_link::DEFAULT_VEHICLE_TIMEOUT_NS),
            ),
        }
    }

    fn endpoint(&self) -> String {
        match self.link.peer_addr() {
            Some(p) if !self.link.endpoint().contains(&p.to_string()) => {
                format!("{} (peer {p})", self.link.endpoint())
            }
            _ => self.link.endpoint().to_owned(),
        }
    }

    fn vehicle(&self) -> Option<VehicleCounters> {
        let l = self.link.counters();
        let s = self.sender.counters();
        Some(VehicleCounters {
            rate_limited: s.rate_limited + s.out_of_order,
            heartbeats_sent: l.heartbeats,
            vehicle_heartbeats: l.vehicle_heartbeats,
            timesync_replies: l.timesync_replies,
            foreign_datagrams: l.foreign_datagrams,
            other_systems: l.other_systems,
            parse_errors: l.parse_errors,
            vehicle_armed: self.link.vehicle_heartbeat().is_some_and(|h| h.armed()),
            ..self.counters
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use std::net::UdpSocket;
    use std::time::Duration;

    use mavlink::MavlinkVersion;
    use mavlink::dialects::common::MavMessage;

    use super::*;
    use crate::outputs::Body;
    use crate::rig::vehicles::PoseSettings;
    use crate::wire::{POSE_PREDICTED, RigidBodyPose};

    fn rig() -> RigInfo {
        RigInfo::of_bodies(
            "t",
            100.0,
            vec![Body {
                id: 1,
                name: "cf1".into(),
                markers_m: vec![[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.05, 0.0]],
            }],
        )
    }

    /// A vehicle sending to a socket of the test's, which decodes what arrives.
    fn vehicle() -> (PoseVehicle, UdpSocket) {
        let autopilot = UdpSocket::bind("127.0.0.1:0").unwrap();
        autopilot
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
        let v = VehicleSettings {
            name: None,
            body: "cf1".into(),
            endpoint: format!("udpout:{}", autopilot.local_addr().unwrap()),
            peer: None,
            system_id: 255,
            component_id: 190,
            target_system: 1,
            target_component: 1,
            companion: false,
            mode: VehicleMode::Pose,
            pose: PoseSettings::default(),
            offboard: Default::default(),
        };
        (PoseVehicle::open(&v, &rig()).unwrap(), autopilot)
    }

    fn message(frame: u64, position: [f64; 3], method: u32) -> TracksMessage {
        let mut m = TracksMessage {
            frame_index: frame,
            n_bodies: 1,
            ..TracksMessage::default()
        };
        m.stamps.exposure_ns = 1_000_000_000 + frame * 10_000_000;
        m.bodies[0] = RigidBodyPose {
            id: 1,
            method,
            markers: 3,
            reserved: 0,
            position,
            quaternion: [1.0, 0.0, 0.0, 0.0],
            residual: 0.0004,
        };
        m
    }

    fn received(autopilot: &UdpSocket) -> Vec<MavMessage> {
        let mut out = Vec::new();
        let mut buf = [0u8; 2048];
        while let Ok(n) = autopilot.recv(&mut buf) {
            let mut r = mavlink::MavlinkReader::new(&buf[..n]);
            while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                out.push(m);
            }
        }
        out
    }

    fn odometry(msgs: &[MavMessage]) -> Vec<&mavlink::dialects::common::ODOMETRY_DATA> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::ODOMETRY(o) => Some(o),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn only_measured_finite_fresh_poses_are_sent_at_the_rate() {
        let (mut v, autopilot) = vehicle();
        let t0 = 1_000_000_000;
        // 100 Hz frames, each handled 2 ms after its exposure: every second one is sent.
        for f in 0..10 {
            let m = message(f, [1.0, 2.0, 3.0], POSE_KABSCH);
            v.send(&m, m.stamps.exposure_ns + 2_000_000);
        }
        // Predicted, not seen, not finite, stale: none sent.
        let m = message(10, [1.0, 2.0, 3.0], POSE_PREDICTED);
        assert_eq!(v.send(&m, m.stamps.exposure_ns), 0);
        let mut m = message(12, [1.0, 2.0, 3.0], POSE_KABSCH);
        m.n_bodies = 0;
        assert_eq!(v.send(&m, m.stamps.exposure_ns), 0);
        let m = message(14, [f64::NAN, 2.0, 3.0], POSE_KABSCH);
        assert_eq!(v.send(&m, m.stamps.exposure_ns), 0);
        let m = message(16, [1.0, 2.0, 3.0], POSE_RAYS);
        assert_eq!(
            v.send(&m, m.stamps.exposure_ns + 31_000_000),
            0,
            "older than 3 periods"
        );
        let c = v.vehicle().unwrap();
        assert_eq!(
            (
                c.poses_sent,
                c.not_measured,
                c.non_finite,
                c.stale,
                c.rate_limited
            ),
            (5, 2, 1, 1, 5),
            "{c:?}"
        );
        let got = received(&autopilot);
        let odo = odometry(&got);
        assert_eq!(odo.len(), 5);
        let stamps: Vec<u64> = odo.iter().map(|o| o.time_usec).collect();
        assert_eq!(
            stamps,
            [0, 2, 4, 6, 8].map(|f| (t0 + f * 10_000_000) / 1000)
        );
        // ENU (1, 2, 3) → NED (2, 1, −3); σ = max(residual 0.4 mm, 1 mm).
        let o = odo[0];
        assert_eq!((o.x, o.y, o.z), (2.0, 1.0, -3.0));
        assert!(
            (o.pose_covariance[0] - 1e-6).abs() < 1e-12,
            "{:?}",
            o.pose_covariance
        );
        assert_eq!(o.reset_counter, 0);
        assert!(
            got.iter().any(|m| matches!(m, MavMessage::HEARTBEAT(_))) || c.heartbeats_sent == 0,
            "heartbeats come from poll"
        );
    }

    #[test]
    fn a_jump_bumps_the_reset_counter() {
        let (mut v, autopilot) = vehicle();
        for (f, x) in [(0, 1.0), (2, 1.01), (4, 1.5), (6, 1.51)] {
            let m = message(f, [x, 0.0, 1.0], POSE_KABSCH);
            v.send(&m, m.stamps.exposure_ns);
        }
        let got = received(&autopilot);
        let resets: Vec<u8> = odometry(&got).iter().map(|o| o.reset_counter).collect();
        // 0.49 m in 20 ms is more than 0.2 m + 5 m/s · 0.02 s.
        assert_eq!(resets, [0, 0, 1, 1]);
        assert_eq!(v.vehicle().unwrap().resets, 1);
    }

    #[test]
    fn poll_heartbeats_and_hears_the_autopilot_only() {
        let (mut v, autopilot) = vehicle();
        v.poll(0);
        let got = received(&autopilot);
        assert!(
            matches!(got.first(), Some(MavMessage::HEARTBEAT(_))),
            "{got:?}"
        );
        assert_eq!(v.vehicle().unwrap().heartbeats_sent, 1);
        assert!(
            v.endpoint().starts_with("udpout:127.0.0.1:"),
            "{}",
            v.endpoint()
        );
    }
}
