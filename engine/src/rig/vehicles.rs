//! The rig file's `[[vehicles]]`: rigid bodies that are MAVLink vehicles (PX4, ArduPilot),
//! and what Ocellus sends each one (`docs/VEHICLES.md`). Read and validated here;
//! `crate::outputs::mavlink` runs them.
//!
//! `mode = "pose"` streams the body's pose to the autopilot's own estimator (ODOMETRY or
//! VISION_POSITION_ESTIMATE, the usual external-vision setup of a drone lab).
//! `mode = "offboard"` streams the pose too and flies the vehicle: Ocellus runs the
//! position loop and sends attitude set-points (SET_ATTITUDE_TARGET) at 50 Hz, with the
//! flight of `[vehicles.offboard]` (take-off, hover, a waypoint tour, landing).

use std::net::SocketAddr;

use ocellus_control::mavlink_link::{
    DEFAULT_COMPONENT_ID, DEFAULT_SYSTEM_ID, DEFAULT_TARGET_COMPONENT, DEFAULT_TARGET_SYSTEM,
    Endpoint, EstimatorType, LocalFrame, MavlinkConfig, OurType, VisionConfig, VisionMessage,
};
use serde::{Deserialize, Serialize};

use super::SettingError;

/// Most vehicles of one rig (each takes one of the tracks service's subscriber slots,
/// like an output).
pub const MAX_VEHICLES: usize = 8;

/// What Ocellus does for a vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleMode {
    /// Stream the body's pose to the autopilot's estimator; the autopilot flies itself.
    Pose,
    /// Stream the pose and fly it: Ocellus' position loop sends attitude set-points.
    Offboard,
}

/// `[vehicles.offboard]`: the flight an offboard vehicle makes.
///
/// Flight time counts from the first set-point in OFFBOARD: the take-off ramp (from
/// where the vehicle stood to the hover point in `takeoff_s`), then the waypoint tour (if
/// any), then hover; at `land_after_s` (or when the run ends) NAV_LAND.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OffboardSettings {
    /// The hover point, world m. Default: `takeoff_height_m` above where the vehicle
    /// stands when it takes off.
    pub hover_m: Option<[f64; 3]>,
    /// Without `hover_m`: how far above its start the vehicle hovers, m. Default 1.
    pub takeoff_height_m: f64,
    /// The take-off ramp's duration, s. Default 3.
    pub takeoff_s: f64,
    /// A tour through these points (relative to the hover point, m), stopping at each,
    /// back to the hover point at the end. Default none.
    pub waypoints_m: Vec<[f64; 3]>,
    /// The tour's speed limit, m/s. Default 0.5.
    pub max_speed_m_s: f64,
    /// The tour's acceleration limit, m/s². Default 1.
    pub max_accel_m_s2: f64,
    /// The tour's jerk limit, m/s³. Default 4.
    pub max_jerk_m_s3: f64,
    /// Land (NAV_LAND) at this flight time, s. Default: hover until the run ends, then
    /// land.
    pub land_after_s: Option<f64>,
    /// Take off at start-up, as soon as the body's pose is fresh and the autopilot is
    /// heard. Default true; `false` waits for `ocellus vehicle --control PATH takeoff
    /// NAME` (a run started with `--control PATH`).
    pub auto_takeoff: bool,
    /// The autopilot's hover thrust, 0..1 (PX4 `MPC_THR_HOVER`, ArduPilot
    /// `MOT_THST_HOVER`). The vertical-speed integrator learns the rest. Default 0.5.
    pub hover_thrust: f64,
    /// Attitude set-points per second, 10..=100. Default 50.
    pub setpoint_rate_hz: f64,
    /// No fresh pose for `[vehicles.pose] max_age_frames` periods: hover level on the
    /// last estimate for this long, then land, s. Default 2.
    pub hold_s: f64,
    /// The largest tilt the position loop commands, degrees. Default 30.
    pub max_tilt_deg: f64,
    /// `[vehicles.offboard.gains]`: the position cascade's gains (PX4's names).
    pub gains: OffboardGains,
}

/// `[vehicles.offboard.gains]`: the cascade's gains, PX4's parameters and defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OffboardGains {
    /// `MPC_XY_P`, 1/s. Default 0.95.
    pub xy_p: f64,
    /// `MPC_Z_P`, 1/s. Default 1.
    pub z_p: f64,
    /// `MPC_XY_VEL_P_ACC`, 1/s. Default 1.8.
    pub xy_vel_p: f64,
    /// `MPC_XY_VEL_I_ACC`, 1/s². Default 0.4.
    pub xy_vel_i: f64,
    /// `MPC_XY_VEL_D_ACC`. Default 0.2.
    pub xy_vel_d: f64,
    /// `MPC_Z_VEL_P_ACC`, 1/s. Default 4.
    pub z_vel_p: f64,
    /// `MPC_Z_VEL_I_ACC`, 1/s². Default 2.
    pub z_vel_i: f64,
    /// `MPC_Z_VEL_D_ACC`. Default 0.
    pub z_vel_d: f64,
}

impl Default for OffboardGains {
    fn default() -> Self {
        let p = ocellus_control::position::PositionConfig::default();
        OffboardGains {
            xy_p: p.xy_p,
            z_p: p.z_p,
            xy_vel_p: p.vel_xy.kp,
            xy_vel_i: p.vel_xy.ki,
            xy_vel_d: p.vel_xy.kd,
            z_vel_p: p.vel_z.kp,
            z_vel_i: p.vel_z.ki,
            z_vel_d: p.vel_z.kd,
        }
    }
}

impl OffboardGains {
    /// `base` with these gains.
    pub fn apply(
        &self,
        base: ocellus_control::position::PositionConfig,
    ) -> ocellus_control::position::PositionConfig {
        ocellus_control::position::PositionConfig {
            xy_p: self.xy_p,
            z_p: self.z_p,
            vel_xy: ocellus_control::pid::PidConfig {
                kp: self.xy_vel_p,
                ki: self.xy_vel_i,
                kd: self.xy_vel_d,
                ..base.vel_xy
            },
            vel_z: ocellus_control::pid::PidConfig {
                kp: self.z_vel_p,
                ki: self.z_vel_i,
                kd: self.z_vel_d,
                ..base.vel_z
            },
            ..base
        }
    }
}

impl Default for OffboardSettings {
    fn default() -> Self {
        OffboardSettings {
            hover_m: None,
            takeoff_height_m: 1.0,
            takeoff_s: 3.0,
            waypoints_m: Vec::new(),
            max_speed_m_s: 0.5,
            max_accel_m_s2: 1.0,
            max_jerk_m_s3: 4.0,
            land_after_s: None,
            auto_takeoff: true,
            hover_thrust: 0.5,
            setpoint_rate_hz: 50.0,
            hold_s: 2.0,
            max_tilt_deg: 30.0,
            gains: OffboardGains::default(),
        }
    }
}

impl OffboardSettings {
    /// The tour's limits.
    pub fn limits(&self) -> ocellus_control::trajectory::MotionLimits {
        ocellus_control::trajectory::MotionLimits {
            max_speed_m_s: self.max_speed_m_s,
            max_accel_m_s2: self.max_accel_m_s2,
            max_jerk_m_s3: self.max_jerk_m_s3,
        }
    }
}

/// `[vehicles.pose]`: the external-vision stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseSettings {
    /// Which message: `odometry` (the default) or `vision_position_estimate`.
    pub message: VisionMessage,
    /// Poses per second, by their exposure stamps, 1..=100. Default 50 (PX4's EKF2 wants
    /// 30–50 Hz; ArduPilot ≥ 4 Hz).
    pub rate_hz: f64,
    /// Local frame id: `frd` (`MAV_FRAME_LOCAL_FRD`, the default) or `ned` (only when the
    /// world's +Y was surveyed to north).
    pub frame: LocalFrame,
    /// ODOMETRY `estimator_type`: `vision` (what PX4's EKF2 fuses, the default) or `mocap`.
    pub estimator: EstimatorType,
    /// Smallest position σ sent, m: the covariance is the body's RMS marker residual, or
    /// this if larger. Default 0.001.
    pub min_sigma_m: f64,
    /// A pose that moved further from the last one sent than `max_speed_m_s` allows plus
    /// this is a jump of the world (a flipped or swapped fit, a new calibration): the
    /// `reset_counter` goes up, so the autopilot resets rather than fuses it. Default 0.2 m.
    pub reset_jump_m: f64,
    /// The fastest the vehicle moves, m/s, for the jump test. Default 5.
    pub max_speed_m_s: f64,
    /// A pose whose exposure is older than this many trigger periods when it could be
    /// sent is not sent (counted as stale). 1..=100, default 3.
    pub max_age_frames: u32,
}

impl Default for PoseSettings {
    fn default() -> Self {
        PoseSettings {
            message: VisionMessage::Odometry,
            rate_hz: 50.0,
            frame: LocalFrame::Frd,
            estimator: EstimatorType::Vision,
            min_sigma_m: 0.001,
            reset_jump_m: 0.2,
            max_speed_m_s: 5.0,
            max_age_frames: 3,
        }
    }
}

impl PoseSettings {
    /// The MAVLink sender's settings.
    pub fn vision_config(&self) -> VisionConfig {
        VisionConfig {
            message: self.message,
            local_frame: self.frame,
            estimator: self.estimator,
            max_rate_hz: self.rate_hz,
        }
    }
}

fn default_system_id() -> u8 {
    DEFAULT_SYSTEM_ID
}
fn default_component_id() -> u8 {
    DEFAULT_COMPONENT_ID
}
fn default_target_system() -> u8 {
    DEFAULT_TARGET_SYSTEM
}
fn default_target_component() -> u8 {
    DEFAULT_TARGET_COMPONENT
}

/// `[[vehicles]]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSettings {
    /// Name (the summary's `vehicles`, `latency_us.tracks_to_<name>`); default the body's.
    #[serde(default)]
    pub name: Option<String>,
    /// The `[[rigid_bodies]]` name of the vehicle.
    pub body: String,
    /// `udpout:HOST:PORT` (send to the autopilot, e.g. PX4 SITL's 14540 or a
    /// mavlink-router endpoint), `udpin:ADDR:PORT` (listen; a non-loopback address needs
    /// `peer`), or `serial:PATH:BAUD` (a telemetry radio or the companion UART).
    pub endpoint: String,
    /// udpin: the only address datagrams are taken from. Default: the first sender of a
    /// frame from `target_system`, for the life of the run.
    #[serde(default)]
    pub peer: Option<SocketAddr>,
    /// Our MAVLink system id, default 255 (a GCS; ArduPilot's `SYSID_MYGCS`). On a
    /// companion computer use the vehicle's.
    #[serde(default = "default_system_id")]
    pub system_id: u8,
    /// Our component id, default 190 (a GCS); 191 on a companion computer.
    #[serde(default = "default_component_id")]
    pub component_id: u8,
    /// The autopilot's system id (`MAV_SYS_ID`, `SYSID_THISMAV`), default 1. Frames from
    /// other systems are ignored and counted.
    #[serde(default = "default_target_system")]
    pub target_system: u8,
    /// The autopilot's component id, default 1.
    #[serde(default = "default_target_component")]
    pub target_component: u8,
    /// Our HEARTBEAT says `MAV_TYPE_ONBOARD_CONTROLLER` instead of `MAV_TYPE_GCS`.
    #[serde(default)]
    pub companion: bool,
    /// What Ocellus does for it.
    pub mode: VehicleMode,
    /// `[vehicles.pose]`: the pose stream (both modes).
    #[serde(default)]
    pub pose: PoseSettings,
    /// `[vehicles.offboard]`: the flight (mode `offboard`).
    #[serde(default)]
    pub offboard: OffboardSettings,
}

impl VehicleSettings {
    /// The name: `name`, or the body's.
    pub fn name(&self) -> &str {
        self.name.as_deref().unwrap_or(&self.body)
    }

    /// The parsed endpoint (checked by [`validate`]).
    pub fn parsed_endpoint(&self) -> Result<Endpoint, String> {
        self.endpoint.parse::<Endpoint>().map_err(|e| e.to_string())
    }

    /// The MAVLink link's settings.
    pub fn link_config(&self) -> MavlinkConfig {
        MavlinkConfig {
            system_id: self.system_id,
            component_id: self.component_id,
            target_system: self.target_system,
            target_component: self.target_component,
            our_type: if self.companion {
                OurType::OnboardController
            } else {
                OurType::Gcs
            },
            peer: self.peer,
            ..MavlinkConfig::default()
        }
    }
}

/// Checks `[[vehicles]]` against the rig's bodies and the output names (a vehicle's name
/// shares the summary's `latency_us` with them); the error names the field
/// (`vehicles[0].endpoint`).
pub fn validate(
    vehicles: &[VehicleSettings],
    bodies: &[&str],
    outputs: &[&str],
    geofence: Option<&super::VolumeSettings>,
) -> Result<(), SettingError> {
    if vehicles.len() > MAX_VEHICLES {
        return Err(SettingError::new(
            "vehicles",
            format!("{} entries", vehicles.len()),
            format!("at most {MAX_VEHICLES} vehicles"),
        ));
    }
    let mut names = std::collections::HashSet::new();
    let mut taken_bodies = std::collections::HashSet::new();
    let mut endpoints = std::collections::HashSet::new();
    for (i, v) in vehicles.iter().enumerate() {
        let field = |f: &str| format!("vehicles[{i}].{f}");
        if !bodies.contains(&v.body.as_str()) {
            return Err(SettingError::new(
                field("body"),
                format!("{:?}", v.body),
                format!("is not a [[rigid_bodies]] name (the rig has {bodies:?})"),
            ));
        }
        if !taken_bodies.insert(v.body.as_str()) {
            return Err(SettingError::new(
                field("body"),
                format!("{:?}", v.body),
                "is already another vehicle's body",
            ));
        }
        let name = v.name();
        if !names.insert(name.to_owned())
            || outputs.contains(&name)
            || name.is_empty()
            || name.len() > 32
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(SettingError::new(
                field("name"),
                format!("{name:?}"),
                "must be unique among the vehicles and outputs, 1–32 letters, digits, `_` or \
                 `-` (it defaults to the body's name)",
            ));
        }
        let endpoint = v
            .parsed_endpoint()
            .map_err(|e| SettingError::new(field("endpoint"), format!("{:?}", v.endpoint), e))?;
        check_link(&endpoint, v.peer, &v.endpoint)
            .map_err(|(f, value, reason)| SettingError::new(field(f), value, reason))?;
        if !endpoints.insert(v.endpoint.clone()) {
            return Err(SettingError::new(
                field("endpoint"),
                format!("{:?}", v.endpoint),
                "is already another vehicle's",
            ));
        }
        if let Err(e) = v.link_config().validate() {
            return Err(SettingError::new(field("ids"), v.name(), e.to_string()));
        }
        if v.target_system == 0 || v.target_component == 0 {
            return Err(SettingError::new(
                field("target_system"),
                format!("{}/{}", v.target_system, v.target_component),
                "a vehicle's system and component ids are 1..=255 (0 is broadcast)",
            ));
        }
        let p = &v.pose;
        let bad = |f: &str, value: String, reason: &str| {
            Err(SettingError::new(
                field(&format!("pose.{f}")),
                value,
                reason,
            ))
        };
        if !(p.rate_hz.is_finite() && (1.0..=100.0).contains(&p.rate_hz)) {
            return bad(
                "rate_hz",
                p.rate_hz.to_string(),
                "must be 1..=100 Hz (PX4 wants 30–50, ArduPilot at least 4)",
            );
        }
        if !(p.min_sigma_m.is_finite() && p.min_sigma_m > 0.0 && p.min_sigma_m <= 1.0) {
            return bad(
                "min_sigma_m",
                p.min_sigma_m.to_string(),
                "must be in (0, 1] m",
            );
        }
        if !(p.reset_jump_m.is_finite() && p.reset_jump_m > 0.0) {
            return bad(
                "reset_jump_m",
                p.reset_jump_m.to_string(),
                "must be a positive distance, m",
            );
        }
        if !(p.max_speed_m_s.is_finite() && p.max_speed_m_s > 0.0) {
            return bad(
                "max_speed_m_s",
                p.max_speed_m_s.to_string(),
                "must be a positive speed, m/s",
            );
        }
        if !(1..=100).contains(&p.max_age_frames) {
            return bad(
                "max_age_frames",
                p.max_age_frames.to_string(),
                "must be 1..=100 trigger periods",
            );
        }
        if v.mode == VehicleMode::Offboard {
            validate_offboard(&v.offboard, geofence).map_err(|(f, value, reason)| {
                SettingError::new(field(&format!("offboard.{f}")), value, reason)
            })?;
        }
    }
    Ok(())
}

fn validate_offboard(
    o: &OffboardSettings,
    geofence: Option<&super::VolumeSettings>,
) -> Result<(), (&'static str, String, String)> {
    let Some(fence) = geofence else {
        return Err((
            "geofence",
            "none".into(),
            "an offboard vehicle needs the rig's [fusion.volume]: it is the geofence (a \
             vehicle that leaves it lands) and where the hover point must lie"
                .into(),
        ));
    };
    let positive = |f: &'static str, v: f64, max: f64, unit: &str| {
        if v.is_finite() && v > 0.0 && v <= max {
            Ok(())
        } else {
            Err((f, v.to_string(), format!("must be in (0, {max}] {unit}")))
        }
    };
    positive("takeoff_height_m", o.takeoff_height_m, 10.0, "m")?;
    positive("takeoff_s", o.takeoff_s, 60.0, "s")?;
    positive("max_speed_m_s", o.max_speed_m_s, 5.0, "m/s")?;
    positive("max_accel_m_s2", o.max_accel_m_s2, 10.0, "m/s²")?;
    positive("max_jerk_m_s3", o.max_jerk_m_s3, 100.0, "m/s³")?;
    positive("hold_s", o.hold_s, 10.0, "s")?;
    positive("max_tilt_deg", o.max_tilt_deg, 60.0, "degrees")?;
    let g = &o.gains;
    for (f, v) in [
        ("gains.xy_p", g.xy_p),
        ("gains.z_p", g.z_p),
        ("gains.xy_vel_p", g.xy_vel_p),
        ("gains.xy_vel_i", g.xy_vel_i),
        ("gains.xy_vel_d", g.xy_vel_d),
        ("gains.z_vel_p", g.z_vel_p),
        ("gains.z_vel_i", g.z_vel_i),
        ("gains.z_vel_d", g.z_vel_d),
    ] {
        if !(v.is_finite() && (0.0..=50.0).contains(&v)) {
            return Err((f, v.to_string(), "must be in [0, 50]".into()));
        }
    }
    if !(o.hover_thrust.is_finite() && o.hover_thrust > 0.05 && o.hover_thrust < 0.95) {
        return Err((
            "hover_thrust",
            o.hover_thrust.to_string(),
            "must be in (0.05, 0.95): the autopilot's hover thrust fraction".into(),
        ));
    }
    if !(o.setpoint_rate_hz.is_finite() && (10.0..=100.0).contains(&o.setpoint_rate_hz)) {
        return Err((
            "setpoint_rate_hz",
            o.setpoint_rate_hz.to_string(),
            "must be 10..=100 Hz (PX4 leaves offboard below 2 Hz; 50 is usual)".into(),
        ));
    }
    if let Some(t) = o.land_after_s
        && !(t.is_finite() && t > o.takeoff_s)
    {
        return Err((
            "land_after_s",
            t.to_string(),
            format!("must be after the take-off ({} s)", o.takeoff_s),
        ));
    }
    let inside = |p: [f64; 3]| (0..3).all(|k| p[k] >= fence.min_m[k] && p[k] <= fence.max_m[k]);
    if let Some(h) = o.hover_m {
        if !h.iter().all(|v| v.is_finite()) || !inside(h) {
            return Err((
                "hover_m",
                format!("{h:?}"),
                format!(
                    "must lie inside the geofence [fusion.volume] {:?} … {:?}",
                    fence.min_m, fence.max_m
                ),
            ));
        }
        for w in &o.waypoints_m {
            let p = [h[0] + w[0], h[1] + w[1], h[2] + w[2]];
            if !p.iter().all(|v| v.is_finite()) || !inside(p) {
                return Err((
                    "waypoints_m",
                    format!("{w:?}"),
                    format!(
                        "hover point + waypoint = {p:?} is outside the geofence \
                         [fusion.volume] {:?} … {:?}",
                        fence.min_m, fence.max_m
                    ),
                ));
            }
        }
    }
    if o.waypoints_m.len() > 64 || o.waypoints_m.iter().flatten().any(|v| !v.is_finite()) {
        return Err((
            "waypoints_m",
            format!("{} points", o.waypoints_m.len()),
            "at most 64 finite points".into(),
        ));
    }
    Ok(())
}

/// The address rules of a MAVLink link, shared by `[[vehicles]]` and the sim autopilot
/// (`[sim.entities.mavlink]`): a udpin endpoint off loopback needs `peer` (anyone on the
/// network could speak first), a udpout one talks to its one remote only, a serial link
/// has no addresses. `Err((field, value, reason))`; `text` is the endpoint as written.
pub fn check_link(
    endpoint: &Endpoint,
    peer: Option<std::net::SocketAddr>,
    text: &str,
) -> Result<(), (&'static str, String, String)> {
    match endpoint {
        Endpoint::UdpIn { bind } if !bind.ip().is_loopback() && peer.is_none() => Err((
            "peer",
            "none".into(),
            format!(
                "a udpin endpoint on {} (not loopback) needs the peer's address as `peer`: \
                 anyone on the network could speak first",
                bind.ip()
            ),
        )),
        Endpoint::UdpOut { remote } if peer.is_some_and(|p| p != *remote) => Err((
            "peer",
            format!("{peer:?}"),
            format!("a udpout endpoint talks to {remote} only; leave `peer` out"),
        )),
        Endpoint::UdpOut { remote }
            if remote.ip().is_unspecified() || remote.ip().is_multicast() =>
        {
            Err((
                "endpoint",
                format!("{text:?}"),
                "udpout needs one host's (the vehicle's or a router's) address".into(),
            ))
        }
        Endpoint::Serial { .. } if peer.is_some() => Err((
            "peer",
            format!("{peer:?}"),
            "a serial link has no addresses; leave `peer` out".into(),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Deserialize)]
    struct Doc {
        vehicles: Vec<VehicleSettings>,
    }

    fn parse(text: &str) -> Result<Vec<VehicleSettings>, String> {
        let d: Doc = toml::from_str(text).map_err(|e| e.to_string())?;
        let fence = super::super::VolumeSettings {
            min_m: [-2.0, -2.0, 0.0],
            max_m: [2.0, 2.0, 2.5],
        };
        validate(&d.vehicles, &["cf1", "cf2"], &["natnet"], Some(&fence))
            .map_err(|e| e.to_string())?;
        Ok(d.vehicles)
    }

    #[test]
    fn a_pose_vehicle_with_defaults() {
        let v = parse(
            "[[vehicles]]\nbody = \"cf1\"\nendpoint = \"udpout:127.0.0.1:14540\"\nmode = \"pose\"\n",
        )
        .unwrap();
        assert_eq!(v[0].name(), "cf1");
        assert_eq!(v[0].pose, PoseSettings::default());
        let c = v[0].link_config();
        assert_eq!(
            (c.system_id, c.component_id, c.target_system),
            (255, 190, 1)
        );
        assert_eq!(v[0].pose.vision_config().max_rate_hz, 50.0);
    }

    #[test]
    fn a_full_entry_parses() {
        let v = parse(
            "[[vehicles]]\nname = \"x500\"\nbody = \"cf2\"\nendpoint = \"udpin:0.0.0.0:14550\"\n\
             peer = \"10.0.0.7:14555\"\nsystem_id = 1\ncomponent_id = 191\ncompanion = true\n\
             mode = \"pose\"\n[vehicles.pose]\nmessage = \"vision_position_estimate\"\n\
             rate_hz = 30\nframe = \"ned\"\nestimator = \"mocap\"\n",
        )
        .unwrap();
        assert_eq!(v[0].name(), "x500");
        assert_eq!(v[0].pose.message, VisionMessage::VisionPositionEstimate);
        let c = v[0].link_config();
        assert_eq!(c.our_type, OurType::OnboardController);
        assert_eq!(c.peer, Some("10.0.0.7:14555".parse().unwrap()));
    }

    #[test]
    fn bad_entries_name_the_field() {
        let base = |extra: &str| {
            format!(
                "[[vehicles]]\nbody = \"cf1\"\nendpoint = \"udpout:127.0.0.1:14540\"\n\
                 mode = \"pose\"\n{extra}"
            )
        };
        for (text, field) in [
            (
                "[[vehicles]]\nbody = \"nope\"\nendpoint = \"udpout:127.0.0.1:1\"\nmode = \"pose\"\n"
                    .to_owned(),
                "vehicles[0].body",
            ),
            (
                "[[vehicles]]\nbody = \"cf1\"\nendpoint = \"tcp:1.2.3.4:5\"\nmode = \"pose\"\n"
                    .to_owned(),
                "vehicles[0].endpoint",
            ),
            (
                "[[vehicles]]\nbody = \"cf1\"\nendpoint = \"udpin:0.0.0.0:14550\"\nmode = \"pose\"\n"
                    .to_owned(),
                "vehicles[0].peer",
            ),
            (base("peer = \"127.0.0.1:9\"\n"), "vehicles[0].peer"),
            (base("name = \"natnet\"\n"), "vehicles[0].name"),
            (base("name = \"a b\"\n"), "vehicles[0].name"),
            (base("system_id = 0\n"), "vehicles[0].ids"),
            (base("target_system = 0\n"), "vehicles[0].target_system"),
            (base("[vehicles.pose]\nrate_hz = 500\n"), "vehicles[0].pose.rate_hz"),
            (base("[vehicles.pose]\nmin_sigma_m = 0\n"), "vehicles[0].pose.min_sigma_m"),
            (base("[vehicles.pose]\nmax_age_frames = 0\n"), "vehicles[0].pose.max_age_frames"),
            (
                format!("{}{}", base(""), base("").replace("14540", "14541")),
                "vehicles[1].body",
            ),
        ] {
            let e = parse(&text).unwrap_err();
            assert!(e.starts_with(field), "{text}\n→ {e}");
        }
        assert!(
            parse(&base("[vehicles.pose]\nrate = 3\n"))
                .unwrap_err()
                .contains("unknown field")
        );
        assert!(
            parse(&base("").replace("\"pose\"", "\"orbit\""))
                .unwrap_err()
                .contains("unknown variant")
        );
    }

    #[test]
    fn offboard_entries_are_checked_against_the_geofence() {
        let base = |extra: &str| {
            format!(
                "[[vehicles]]\nbody = \"cf1\"\nendpoint = \"udpout:127.0.0.1:14540\"\n\
                 mode = \"offboard\"\n[vehicles.offboard]\n{extra}"
            )
        };
        let v = parse(&base(
            "hover_m = [0.5, 0.0, 1.2]\nwaypoints_m = [[0.5, 0, 0]]\n",
        ))
        .unwrap();
        assert_eq!(v[0].mode, VehicleMode::Offboard);
        assert_eq!(v[0].offboard.setpoint_rate_hz, 50.0);
        for (extra, field) in [
            (
                "hover_m = [0.0, 0.0, 3.0]\n",
                "vehicles[0].offboard.hover_m",
            ),
            (
                "hover_m = [1.8, 0.0, 1.0]\nwaypoints_m = [[0.5, 0, 0]]\n",
                "vehicles[0].offboard.waypoints_m",
            ),
            ("hover_thrust = 1.0\n", "vehicles[0].offboard.hover_thrust"),
            (
                "setpoint_rate_hz = 1\n",
                "vehicles[0].offboard.setpoint_rate_hz",
            ),
            ("land_after_s = 1\n", "vehicles[0].offboard.land_after_s"),
            ("takeoff_s = -1\n", "vehicles[0].offboard.takeoff_s"),
        ] {
            let e = parse(&base(extra)).unwrap_err();
            assert!(e.starts_with(field), "{extra}\n→ {e}");
        }
        // No [fusion.volume]: no geofence, no offboard.
        let d: Doc = toml::from_str(&base("")).unwrap();
        let e = validate(&d.vehicles, &["cf1"], &[], None).unwrap_err();
        assert_eq!(e.field, "vehicles[0].offboard.geofence");
    }
}
