//! `MavlinkAttitude`: the [`Actuator`] that sends an [`AttitudeCommand`] to PX4 or
//! ArduPilot as SET_ATTITUDE_TARGET (#82).
//!
//! Conversion (see docs/INTERFACES.md for a worked example):
//!
//! * attitude: `q_enu_flu = Rz(ψ_enu)·Ry(θ_flu)·Rx(φ)` from the commanded roll and pitch
//!   and the vehicle's *current* yaw, then `q_ned_frd = q_ned_enu · q_enu_flu · q_flu_frd`
//!   ([`attitude_enu_flu_to_ned_frd`]); sent as `[w, x, y, z]` with `w ≥ 0`.
//! * yaw rate: ours is about world z-up, MAVLink's about body z-down. With
//!   [`YawRateMapping::EulerNed`] (default) `body_yaw_rate = −ψ̇_enu`, the heading rate
//!   about NED down — what PX4 (`yaw_sp_move_rate`, projected onto the body by its
//!   attitude controller) and ArduPilot (Euler yaw rate) actually do with the field.
//!   [`YawRateMapping::BodyFrd`] sends the exact body-z component of that world rate,
//!   `r = −ψ̇_enu · cos φ · cos θ` (the spec's literal "body yaw rate").
//! * thrust: collective fraction, clamped to `[0, 1]`.
//! * `type_mask` = roll-rate and pitch-rate ignored (`0b0000_0011`): attitude, yaw rate
//!   and thrust are used.

use mavlink::dialects::common::{AttitudeTargetTypemask, SET_ATTITUDE_TARGET_DATA};
use nalgebra::UnitQuaternion;

use super::error::{MavlinkError, check_finite};
use super::link::MavlinkLink;
use crate::actuator::Actuator;
use crate::attitude::AttitudeCommand;
use crate::frames::{attitude_enu_flu_to_ned_frd, attitude_ned_frd_to_enu_flu};
use ocellus_clock::Clock;

const MSG: &str = "SET_ATTITUDE_TARGET";

/// How our yaw rate about world z-up becomes `body_yaw_rate` about FRD z-down.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum YawRateMapping {
    /// `−ψ̇_enu`: the heading rate about NED down (sign flip only). What PX4 and
    /// ArduPilot do with the field when an attitude is also given. Default.
    EulerNed,
    /// `−ψ̇_enu · cos φ · cos θ`: the exact body-z component of the world-z rate.
    BodyFrd,
}

/// Where the current yaw (the heading the attitude quaternion keeps) comes from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum YawSource {
    /// The caller's [`MavlinkAttitude::set_yaw_enu_rad`], normally the mocap yaw — the
    /// same frame the autopilot's vision-fused heading lives in. Default.
    Caller,
    /// The vehicle's own ATTITUDE message, if younger than `max_age_ns`.
    Vehicle {
        /// Oldest usable ATTITUDE, ns.
        max_age_ns: u64,
    },
}

/// Settings of [`MavlinkAttitude`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeTargetConfig {
    /// Yaw-rate mapping. Default [`YawRateMapping::EulerNed`].
    pub yaw_rate: YawRateMapping,
    /// Yaw source. Default [`YawSource::Caller`].
    pub yaw_source: YawSource,
}

impl Default for AttitudeTargetConfig {
    fn default() -> Self {
        Self {
            yaw_rate: YawRateMapping::EulerNed,
            yaw_source: YawSource::Caller,
        }
    }
}

/// Builds the SET_ATTITUDE_TARGET for `cmd` at the current heading `yaw_enu_rad`
/// (about world z-up, from east). Pure; refuses non-finite inputs.
pub fn set_attitude_target(
    cmd: &AttitudeCommand,
    yaw_enu_rad: f64,
    mapping: YawRateMapping,
    time_boot_ms: u32,
    target_system: u8,
    target_component: u8,
) -> Result<SET_ATTITUDE_TARGET_DATA, MavlinkError> {
    check_finite(MSG, "roll_rad", cmd.roll_rad)?;
    check_finite(MSG, "pitch_rad", cmd.pitch_rad)?;
    check_finite(MSG, "yaw_rate_rad_s", cmd.yaw_rate_rad_s)?;
    check_finite(MSG, "thrust", cmd.thrust)?;
    check_finite(MSG, "current yaw_enu_rad", yaw_enu_rad)?;
    let q_enu_flu = UnitQuaternion::from_euler_angles(cmd.roll_rad, cmd.pitch_rad, yaw_enu_rad);
    let mut q = attitude_enu_flu_to_ned_frd(&q_enu_flu).into_inner();
    if q.w < 0.0 {
        q = -q;
    }
    let body_yaw_rate = match mapping {
        YawRateMapping::EulerNed => -cmd.yaw_rate_rad_s,
        YawRateMapping::BodyFrd => {
            // (Rᵀ · (0, 0, ψ̇))_z = R_zz · ψ̇, R_zz = cos φ cos θ; FLU z-up → FRD z-down.
            let r_zz = q_enu_flu.to_rotation_matrix().matrix()[(2, 2)];
            -cmd.yaw_rate_rad_s * r_zz
        }
    };
    Ok(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: body_yaw_rate as f32,
        thrust: cmd.thrust.clamp(0.0, 1.0) as f32,
        target_system,
        target_component,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
        thrust_body: [0.0; 3],
    })
}

/// What an autopilot reads from a SET_ATTITUDE_TARGET that [`set_attitude_target`] (with
/// [`YawRateMapping::EulerNed`]) wrote: the command, and the heading the attitude
/// quaternion holds (about world z-up, from east), which PX4 takes as the heading
/// set-point. The inverse of [`set_attitude_target`] for what it sends.
///
/// Refused: non-finite fields, a quaternion far from unit length, an ignored attitude
/// (a rates-only set-point: the sim autopilot flies attitude + yaw rate only), a thrust
/// outside `[0, 1]`.
pub fn attitude_command_from_target(
    m: &SET_ATTITUDE_TARGET_DATA,
) -> Result<(AttitudeCommand, f64), MavlinkError> {
    for (field, v) in [
        ("q[0]", m.q[0]),
        ("q[1]", m.q[1]),
        ("q[2]", m.q[2]),
        ("q[3]", m.q[3]),
        ("body_yaw_rate", m.body_yaw_rate),
        ("thrust", m.thrust),
    ] {
        check_finite(MSG, field, f64::from(v))?;
    }
    let bad = |field: &'static str, value: String, reason: &'static str| MavlinkError::Refused {
        message: MSG,
        field,
        value,
        reason,
    };
    if m.type_mask
        .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    {
        return Err(bad(
            "type_mask",
            format!("{:#x}", m.type_mask.bits()),
            "the attitude is ignored: only attitude + yaw rate + thrust set-points are flown",
        ));
    }
    let q = nalgebra::Quaternion::new(
        f64::from(m.q[0]),
        f64::from(m.q[1]),
        f64::from(m.q[2]),
        f64::from(m.q[3]),
    );
    if (q.norm() - 1.0).abs() > 1e-3 {
        return Err(bad("q", format!("{:?}", m.q), "must be a unit quaternion"));
    }
    if !(0.0..=1.0).contains(&m.thrust) {
        return Err(bad("thrust", m.thrust.to_string(), "must be within [0, 1]"));
    }
    let q_enu_flu = attitude_ned_frd_to_enu_flu(&UnitQuaternion::from_quaternion(q));
    let (roll, pitch, yaw) = q_enu_flu.euler_angles();
    let yaw_rate = if m
        .type_mask
        .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
    {
        0.0
    } else {
        -f64::from(m.body_yaw_rate)
    };
    Ok((
        AttitudeCommand {
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rate_rad_s: yaw_rate,
            thrust: f64::from(m.thrust),
        },
        yaw,
    ))
}

/// A flight controller behind a MAVLink link, commanded in attitude
/// (SET_ATTITUDE_TARGET). Owns the link; [`link_mut`](Self::link_mut) lends it to a
/// [`VisionPoseSender`](super::VisionPoseSender) so pose and commands share one socket
/// and one sequence counter.
///
/// Every [`send`](Actuator::send) also services the link (HEARTBEAT at 1 Hz, TIMESYNC
/// replies, the vehicle's HEARTBEAT/ATTITUDE), so if the loop stops, our heartbeat
/// stops and the autopilot's offboard failsafe sees it. PX4 leaves offboard mode when
/// set-points stop for `COM_OF_LOSS_T`; stream at ≥ 2 Hz (the servo runs at 50 Hz).
#[derive(Debug)]
pub struct MavlinkAttitude<C: Clock> {
    link: MavlinkLink<C>,
    cfg: AttitudeTargetConfig,
    yaw_enu_rad: Option<f64>,
    sent: u64,
    last: Option<SET_ATTITUDE_TARGET_DATA>,
}

impl<C: Clock> MavlinkAttitude<C> {
    /// Wraps an open link.
    pub fn new(link: MavlinkLink<C>, cfg: AttitudeTargetConfig) -> Self {
        Self {
            link,
            cfg,
            yaw_enu_rad: None,
            sent: 0,
            last: None,
        }
    }

    /// Sets the current heading (about world z-up, from east) that the attitude set-point
    /// keeps, for [`YawSource::Caller`]. Call it with each mocap pose.
    pub fn set_yaw_enu_rad(&mut self, yaw_enu_rad: f64) -> Result<(), MavlinkError> {
        check_finite(MSG, "current yaw_enu_rad", yaw_enu_rad)?;
        self.yaw_enu_rad = Some(yaw_enu_rad);
        Ok(())
    }

    /// The link.
    pub fn link(&self) -> &MavlinkLink<C> {
        &self.link
    }

    /// The link, for sending vision poses or polling.
    pub fn link_mut(&mut self) -> &mut MavlinkLink<C> {
        &mut self.link
    }

    /// Commands sent.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The last message sent.
    pub fn last_sent(&self) -> Option<&SET_ATTITUDE_TARGET_DATA> {
        self.last.as_ref()
    }

    fn current_yaw(&self) -> Result<f64, MavlinkError> {
        match self.cfg.yaw_source {
            YawSource::Caller => self.yaw_enu_rad.ok_or(MavlinkError::YawUnknown {
                why: "YawSource::Caller and set_yaw_enu_rad was never called",
            }),
            YawSource::Vehicle { max_age_ns } => {
                let now = self.link.now_ns();
                match self.link.vehicle_attitude() {
                    Some(a) if now.saturating_sub(a.received_ns) <= max_age_ns => {
                        Ok(a.yaw_enu_rad())
                    }
                    Some(_) => Err(MavlinkError::YawUnknown {
                        why: "the vehicle's last ATTITUDE is older than max_age_ns",
                    }),
                    None => Err(MavlinkError::YawUnknown {
                        why: "no ATTITUDE received from the vehicle yet",
                    }),
                }
            }
        }
    }
}

impl<C: Clock> Actuator for MavlinkAttitude<C> {
    type Command = AttitudeCommand;
    type Error = MavlinkError;

    /// Services the link, then sends one SET_ATTITUDE_TARGET. Does not allocate.
    fn send(&mut self, command: &AttitudeCommand) -> Result<(), MavlinkError> {
        self.link.service()?;
        let yaw = self.current_yaw()?;
        let cfg = *self.link.config();
        let msg = set_attitude_target(
            command,
            yaw,
            self.cfg.yaw_rate,
            self.link.time_boot_ms(),
            cfg.target_system,
            cfg.target_component,
        )?;
        self.link.send_message(&msg)?;
        self.sent += 1;
        self.last = Some(msg);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn cmd(roll: f64, pitch: f64, yaw_rate: f64, thrust: f64) -> AttitudeCommand {
        AttitudeCommand {
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rate_rad_s: yaw_rate,
            thrust,
        }
    }

    fn euler_ned(m: &SET_ATTITUDE_TARGET_DATA) -> (f64, f64, f64) {
        let q = nalgebra::Quaternion::new(
            f64::from(m.q[0]),
            f64::from(m.q[1]),
            f64::from(m.q[2]),
            f64::from(m.q[3]),
        );
        UnitQuaternion::from_quaternion(q).euler_angles()
    }

    #[test]
    fn level_nose_east_is_identity_roll_pitch_and_heading_90() {
        let m = set_attitude_target(
            &cmd(0.0, 0.0, 0.0, 0.5),
            0.0,
            YawRateMapping::EulerNed,
            7,
            1,
            1,
        )
        .unwrap();
        // Heading 90° about down: q = (cos 45°, 0, 0, sin 45°).
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert_relative_eq!(m.q[0], h, epsilon = 1e-6);
        assert_relative_eq!(m.q[1], 0.0, epsilon = 1e-6);
        assert_relative_eq!(m.q[2], 0.0, epsilon = 1e-6);
        assert_relative_eq!(m.q[3], h, epsilon = 1e-6);
        assert_eq!(m.time_boot_ms, 7);
        assert_eq!(m.thrust, 0.5);
        assert_eq!(m.type_mask.bits(), 0b11);
    }

    #[test]
    fn roll_keeps_sign_pitch_flips_heading_maps() {
        // FLU roll +0.2 (right side down) = FRD roll +0.2; FLU pitch +0.1 (nose down) =
        // FRD pitch −0.1; ENU yaw 30° (from east, ccw) = NED heading 60°.
        let yaw = 30f64.to_radians();
        let m = set_attitude_target(
            &cmd(0.2, 0.1, 0.0, 0.4),
            yaw,
            YawRateMapping::EulerNed,
            0,
            1,
            1,
        )
        .unwrap();
        let (r, p, y) = euler_ned(&m);
        assert_relative_eq!(r, 0.2, epsilon = 1e-6);
        assert_relative_eq!(p, -0.1, epsilon = 1e-6);
        assert_relative_eq!(y, 60f64.to_radians(), epsilon = 1e-6);
        assert!(m.q[0] >= 0.0);
    }

    #[test]
    fn yaw_rate_flips_sign_and_body_mapping_projects() {
        let c = cmd(0.3, -0.2, 0.5, 0.5);
        let e = set_attitude_target(&c, 1.0, YawRateMapping::EulerNed, 0, 1, 1).unwrap();
        assert_relative_eq!(e.body_yaw_rate, -0.5, epsilon = 1e-7);
        let b = set_attitude_target(&c, 1.0, YawRateMapping::BodyFrd, 0, 1, 1).unwrap();
        let expected = -0.5 * 0.3f64.cos() * 0.2f64.cos();
        assert_relative_eq!(f64::from(b.body_yaw_rate), expected, epsilon = 1e-6);
        // Exact projection: body rates of a pure world-z rotation, from the rotation itself.
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        let w_flu = q.inverse() * nalgebra::Vector3::new(0.0, 0.0, 0.5);
        assert_relative_eq!(f64::from(b.body_yaw_rate), -w_flu.z, epsilon = 1e-6);
    }

    #[test]
    fn thrust_is_clamped_and_non_finite_is_refused() {
        let m = set_attitude_target(
            &cmd(0.0, 0.0, 0.0, 1.7),
            0.0,
            YawRateMapping::EulerNed,
            0,
            1,
            1,
        )
        .unwrap();
        assert_eq!(m.thrust, 1.0);
        let m = set_attitude_target(
            &cmd(0.0, 0.0, 0.0, -0.1),
            0.0,
            YawRateMapping::EulerNed,
            0,
            1,
            1,
        )
        .unwrap();
        assert_eq!(m.thrust, 0.0);
        for (c, field) in [
            (cmd(f64::NAN, 0.0, 0.0, 0.5), "roll_rad"),
            (cmd(0.0, f64::INFINITY, 0.0, 0.5), "pitch_rad"),
            (cmd(0.0, 0.0, f64::NAN, 0.5), "yaw_rate_rad_s"),
            (cmd(0.0, 0.0, 0.0, f64::NAN), "thrust"),
        ] {
            match set_attitude_target(&c, 0.0, YawRateMapping::EulerNed, 0, 1, 1) {
                Err(MavlinkError::NonFinite { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(matches!(
            set_attitude_target(
                &cmd(0.0, 0.0, 0.0, 0.5),
                f64::NAN,
                YawRateMapping::EulerNed,
                0,
                1,
                1
            ),
            Err(MavlinkError::NonFinite { .. })
        ));
    }

    #[test]
    fn an_autopilot_reads_back_what_was_sent() {
        for (c, yaw) in [
            (cmd(0.1, -0.2, 0.3, 0.55), 0.7),
            (cmd(-0.3, 0.25, -1.0, 0.1), -2.9),
            (cmd(0.0, 0.0, 0.0, 1.0), std::f64::consts::FRAC_PI_2),
        ] {
            let m = set_attitude_target(&c, yaw, YawRateMapping::EulerNed, 5, 1, 1).unwrap();
            let (back, heading) = attitude_command_from_target(&m).unwrap();
            assert_relative_eq!(back.roll_rad, c.roll_rad, epsilon = 1e-6);
            assert_relative_eq!(back.pitch_rad, c.pitch_rad, epsilon = 1e-6);
            assert_relative_eq!(back.yaw_rate_rad_s, c.yaw_rate_rad_s, epsilon = 1e-6);
            assert_relative_eq!(back.thrust, c.thrust, epsilon = 1e-6);
            assert_relative_eq!(crate::frames::wrap_pi(heading - yaw), 0.0, epsilon = 1e-6);
        }
        let good = set_attitude_target(
            &cmd(0.0, 0.0, 0.0, 0.5),
            0.0,
            YawRateMapping::EulerNed,
            0,
            1,
            1,
        )
        .unwrap();
        let mut m = good.clone();
        m.q[1] = f32::NAN;
        assert!(
            attitude_command_from_target(&m)
                .unwrap_err()
                .to_string()
                .contains("q[1]")
        );
        let mut m = good.clone();
        m.q = [2.0, 0.0, 0.0, 0.0];
        assert!(attitude_command_from_target(&m).is_err());
        let mut m = good.clone();
        m.thrust = 1.5;
        assert!(
            attitude_command_from_target(&m)
                .unwrap_err()
                .to_string()
                .contains("thrust")
        );
        let mut m = good.clone();
        m.type_mask |= AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE;
        assert!(
            attitude_command_from_target(&m)
                .unwrap_err()
                .to_string()
                .contains("type_mask")
        );
    }
}
