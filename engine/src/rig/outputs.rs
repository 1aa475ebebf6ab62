//! The rig file's `[[outputs]]`: where the tracks go besides the iceoryx2 `tracks` topic —
//! a NatNet server (OptiTrack's protocol), a VRPN tracker server, a ROS 2 publisher
//! (`docs/OUTPUTS.md`). Read and validated here; `crate::outputs` runs them.
//!
//! Every output binds to loopback unless its `address` says otherwise: a LAN address is
//! only ever used when it is written in the rig.

use std::net::{IpAddr, Ipv4Addr};

use serde::{Deserialize, Serialize};

use super::SettingError;

/// Default NatNet command port (Motive's).
pub const NATNET_COMMAND_PORT: u16 = 1510;
/// Default NatNet data port (Motive's).
pub const NATNET_DATA_PORT: u16 = 1511;
/// Motive's default multicast group.
pub const NATNET_MULTICAST_GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 42, 99);
/// Default VRPN port.
pub const VRPN_PORT: u16 = 3883;

/// The web UI's default port: 8610 (`ocellus run|demo --ui`).
pub const UI_PORT: u16 = 8610;

/// `[[outputs]] kind = "ui"`: the web UI (docs/UI.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UiSettings {
    /// Name of the output; default `ui`.
    #[serde(default)]
    pub name: Option<String>,
    /// The address it binds (default 127.0.0.1). Any other address needs the run's token
    /// (printed on the console) on every request.
    #[serde(default = "loopback")]
    pub address: IpAddr,
    /// TCP port (default 8610).
    #[serde(default = "ui_port")]
    pub port: u16,
}

fn ui_port() -> u16 {
    UI_PORT
}
/// Most outputs of one rig (each takes one of the tracks service's subscriber slots).
pub const MAX_OUTPUTS: usize = 8;
/// Longest rigid-body name the outputs carry, bytes (VRPN's sender names are at most
/// 99 bytes with their NUL; NatNet's are C strings).
pub const MAX_NAME_BYTES: usize = 95;

/// Which way is up in an output's coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// The rig's world frame as it is (Z up, as every Ocellus calibration's world frame
    /// and as crazyswarm2, ROS and PX4 expect). The default.
    #[default]
    Z,
    /// Motive's default streaming frame: Y up, X unchanged, Z toward the viewer
    /// (`x' = x, y' = z, z' = −y`, a −90° turn about X). For NatNet clients such as game
    /// engines that assume Motive's default.
    Y,
}

fn loopback() -> IpAddr {
    IpAddr::V4(Ipv4Addr::LOCALHOST)
}

/// `[[outputs]] kind = "natnet"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NatNetSettings {
    /// Name of the output (the summary's `latency_us.tracks_to_<name>`); default `natnet`.
    #[serde(default)]
    pub name: Option<String>,
    /// The address the command socket binds (default 127.0.0.1; a LAN address to serve
    /// other hosts).
    #[serde(default = "loopback")]
    pub address: IpAddr,
    /// Command port (connect, model definitions, keep-alive): default 1510.
    #[serde(default = "natnet_command_port")]
    pub command_port: u16,
    /// Data port (frames): default 1511. Unicast frames go to each connected client's
    /// address at this port; multicast frames to `multicast:data_port`.
    #[serde(default = "natnet_data_port")]
    pub data_port: u16,
    /// Multicast group for the frames (e.g. Motive's 239.255.42.99); without it frames go
    /// unicast to every connected client.
    #[serde(default)]
    pub multicast: Option<Ipv4Addr>,
    /// Multicast TTL (1: this subnet).
    #[serde(default = "one")]
    pub multicast_ttl: u32,
    /// Axes of the streamed coordinates (default Z up, the rig's world frame).
    #[serde(default)]
    pub up_axis: UpAxis,
}

/// `[[outputs]] kind = "vrpn"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VrpnSettings {
    /// Name of the output; default `vrpn`.
    #[serde(default)]
    pub name: Option<String>,
    /// The address the server listens on (TCP and UDP; default 127.0.0.1).
    #[serde(default = "loopback")]
    pub address: IpAddr,
    /// Port (default 3883).
    #[serde(default = "vrpn_port")]
    pub port: u16,
    /// Axes of the streamed coordinates (default Z up).
    #[serde(default)]
    pub up_axis: UpAxis,
}

/// `[[outputs]] kind = "ros2"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Settings {
    /// Name of the output; default `ros2`.
    #[serde(default)]
    pub name: Option<String>,
    /// The DDS domain (`ROS_DOMAIN_ID`), 0–232.
    #[serde(default)]
    pub domain_id: u16,
    /// Namespace of the topics (e.g. `/mocap`); empty: the root.
    #[serde(default)]
    pub namespace: String,
    /// `header.frame_id` of every message (default `world`).
    #[serde(default = "world")]
    pub frame_id: String,
    /// Only loopback: DDS discovery and data stay on this host (default true; false lets
    /// DDS use every interface, as a ROS 2 node normally does).
    #[serde(default = "yes")]
    pub localhost_only: bool,
}

fn natnet_command_port() -> u16 {
    NATNET_COMMAND_PORT
}
fn natnet_data_port() -> u16 {
    NATNET_DATA_PORT
}
fn vrpn_port() -> u16 {
    VRPN_PORT
}
fn one() -> u32 {
    1
}
fn yes() -> bool {
    true
}
fn world() -> String {
    "world".into()
}

/// One `[[outputs]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum OutputSettings {
    /// A NatNet server.
    Natnet(NatNetSettings),
    /// A VRPN tracker server.
    Vrpn(VrpnSettings),
    /// A ROS 2 publisher.
    Ros2(Ros2Settings),
    /// The web UI.
    Ui(UiSettings),
}

impl OutputSettings {
    /// `natnet`, `vrpn` or `ros2`.
    pub fn kind(&self) -> &'static str {
        match self {
            OutputSettings::Natnet(_) => "natnet",
            OutputSettings::Vrpn(_) => "vrpn",
            OutputSettings::Ros2(_) => "ros2",
            OutputSettings::Ui(_) => "ui",
        }
    }

    /// The output's name: its `name`, or its kind.
    pub fn name(&self) -> &str {
        let name = match self {
            OutputSettings::Natnet(s) => &s.name,
            OutputSettings::Vrpn(s) => &s.name,
            OutputSettings::Ros2(s) => &s.name,
            OutputSettings::Ui(s) => &s.name,
        };
        name.as_deref().unwrap_or(self.kind())
    }

    /// The default output of `kind` (what `ocellus demo --natnet` adds).
    pub fn default_of(kind: &str) -> Option<OutputSettings> {
        Some(match kind {
            "natnet" => OutputSettings::Natnet(NatNetSettings {
                name: None,
                address: loopback(),
                command_port: NATNET_COMMAND_PORT,
                data_port: NATNET_DATA_PORT,
                multicast: None,
                multicast_ttl: 1,
                up_axis: UpAxis::Z,
            }),
            "vrpn" => OutputSettings::Vrpn(VrpnSettings {
                name: None,
                address: loopback(),
                port: VRPN_PORT,
                up_axis: UpAxis::Z,
            }),
            "ui" => OutputSettings::Ui(UiSettings {
                name: None,
                address: loopback(),
                port: UI_PORT,
            }),
            "ros2" => OutputSettings::Ros2(Ros2Settings {
                name: None,
                domain_id: 0,
                namespace: String::new(),
                frame_id: world(),
                localhost_only: true,
            }),
            _ => return None,
        })
    }
}

/// A ROS 2 name part (namespace segment, frame id, body name in a topic): letters,
/// digits, `_`, not starting with a digit, no `__`.
pub fn is_ros_token(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && !s.contains("__")
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Checks `[[outputs]]`: names unique and usable, ports non-zero and distinct per address,
/// multicast groups in 224.0.0.0/4. `bodies` are the rig's rigid-body names (a ROS 2
/// topic is named after each).
pub fn validate(outputs: &[OutputSettings], bodies: &[&str]) -> Result<(), SettingError> {
    if outputs.len() > MAX_OUTPUTS {
        return Err(SettingError::new(
            "outputs",
            format!("{} entries", outputs.len()),
            format!("at most {MAX_OUTPUTS} outputs"),
        ));
    }
    if !outputs.is_empty()
        && let Some(b) = bodies
            .iter()
            .find(|b| b.len() > MAX_NAME_BYTES || b.chars().any(|c| c.is_control()))
    {
        return Err(SettingError::new(
            "outputs",
            format!("{b:?}"),
            format!(
                "the outputs name each rigid body: a body's name must be at most \
                 {MAX_NAME_BYTES} bytes without control characters (VRPN's limit)"
            ),
        ));
    }
    let mut names = std::collections::HashSet::new();
    let mut ports: Vec<(IpAddr, u16, &'static str, String)> = Vec::new();
    for (i, o) in outputs.iter().enumerate() {
        let name = o.name();
        if !names.insert(name.to_owned())
            || name.is_empty()
            || name.len() > 32
            || !name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(SettingError::new(
                format!("outputs[{i}].name"),
                format!("{name:?}"),
                "must be unique among the outputs, 1–32 letters, digits, `_` or `-` (two \
                 outputs of one kind need a name each)",
            ));
        }
        let mut port = |field: &str, address: IpAddr, port: u16, proto: &'static str| {
            if port == 0 {
                return Err(SettingError::new(
                    format!("outputs[{i}].{field}"),
                    "0",
                    "must be a port number (1–65535)",
                ));
            }
            if let Some((_, _, _, other)) = ports.iter().find(|(a, p, pr, _)| {
                *p == port
                    && *pr == proto
                    && (*a == address || a.is_unspecified() || address.is_unspecified())
            }) {
                return Err(SettingError::new(
                    format!("outputs[{i}].{field}"),
                    port.to_string(),
                    format!("{proto} port already used by {other}"),
                ));
            }
            ports.push((address, port, proto, format!("outputs[{i}]")));
            Ok(())
        };
        match o {
            OutputSettings::Natnet(s) => {
                port("command_port", s.address, s.command_port, "udp")?;
                if s.multicast.is_none() && s.data_port == s.command_port {
                    return Err(SettingError::new(
                        format!("outputs[{i}].data_port"),
                        s.data_port.to_string(),
                        "must differ from command_port",
                    ));
                }
                if s.data_port == 0 {
                    return Err(SettingError::new(
                        format!("outputs[{i}].data_port"),
                        "0",
                        "must be a port number (1–65535)",
                    ));
                }
                if let Some(g) = s.multicast
                    && !g.is_multicast()
                {
                    return Err(SettingError::new(
                        format!("outputs[{i}].multicast"),
                        g.to_string(),
                        "must be a multicast group (224.0.0.0 – 239.255.255.255), e.g. Motive's 239.255.42.99",
                    ));
                }
                if s.multicast.is_some() && !s.address.is_ipv4() {
                    return Err(SettingError::new(
                        format!("outputs[{i}].address"),
                        s.address.to_string(),
                        "multicast needs an IPv4 interface address",
                    ));
                }
                if !(1..=255).contains(&s.multicast_ttl) {
                    return Err(SettingError::new(
                        format!("outputs[{i}].multicast_ttl"),
                        s.multicast_ttl.to_string(),
                        "must be 1–255",
                    ));
                }
            }
            OutputSettings::Ui(s) => {
                port("port", s.address, s.port, "tcp")?;
            }
            OutputSettings::Vrpn(s) => {
                port("port", s.address, s.port, "tcp")?;
                port("port", s.address, s.port, "udp")?;
                if let Some(b) = bodies.iter().find(|b| **b == "VRPN Control") {
                    return Err(SettingError::new(
                        format!("outputs[{i}]"),
                        format!("{b:?}"),
                        "VRPN clients hide a tracker of this name (every connection's own \
                         sender): rename the rigid body",
                    ));
                }
            }
            OutputSettings::Ros2(s) => {
                if s.domain_id > 232 {
                    return Err(SettingError::new(
                        format!("outputs[{i}].domain_id"),
                        s.domain_id.to_string(),
                        "must be 0–232 (ROS_DOMAIN_ID)",
                    ));
                }
                let ns = s.namespace.trim_end_matches('/');
                let valid =
                    ns.is_empty() || (ns.starts_with('/') && ns[1..].split('/').all(is_ros_token));
                if !valid {
                    return Err(SettingError::new(
                        format!("outputs[{i}].namespace"),
                        format!("{:?}", s.namespace),
                        "must be empty or /segment[/segment…] of letters, digits and `_`",
                    ));
                }
                if !is_ros_token(&s.frame_id) {
                    return Err(SettingError::new(
                        format!("outputs[{i}].frame_id"),
                        format!("{:?}", s.frame_id),
                        "must be letters, digits and `_`, not starting with a digit",
                    ));
                }
                if let Some(b) = bodies.iter().find(|b| !is_ros_token(b)) {
                    return Err(SettingError::new(
                        format!("outputs[{i}]"),
                        format!("{b:?}"),
                        "a ROS 2 topic is named after each rigid body: rename the body to \
                         letters, digits and `_`, not starting with a digit",
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Vec<OutputSettings> {
        #[derive(Deserialize)]
        struct W {
            outputs: Vec<OutputSettings>,
        }
        toml::from_str::<W>(s).unwrap().outputs
    }

    #[test]
    fn defaults_are_loopback_and_motive_ports() {
        let o = parse("[[outputs]]\nkind = \"natnet\"\n[[outputs]]\nkind = \"vrpn\"\n");
        assert_eq!(o[0], OutputSettings::default_of("natnet").unwrap());
        assert_eq!(o[1], OutputSettings::default_of("vrpn").unwrap());
        assert_eq!(o[0].name(), "natnet");
        validate(&o, &["body"]).unwrap();
    }

    #[test]
    fn bad_settings_name_the_field() {
        let dup = parse("[[outputs]]\nkind = \"natnet\"\n[[outputs]]\nkind = \"natnet\"\n");
        assert_eq!(validate(&dup, &[]).unwrap_err().field, "outputs[1].name");
        let two = parse(
            "[[outputs]]\nkind = \"natnet\"\n[[outputs]]\nkind = \"natnet\"\nname = \"lan\"\n",
        );
        let e = validate(&two, &[]).unwrap_err();
        assert_eq!(e.field, "outputs[1].command_port", "{e}");
        let mc = parse("[[outputs]]\nkind = \"natnet\"\nmulticast = \"10.0.0.1\"\n");
        assert_eq!(
            validate(&mc, &[]).unwrap_err().field,
            "outputs[0].multicast"
        );
        let ros = parse("[[outputs]]\nkind = \"ros2\"\nnamespace = \"mocap\"\n");
        assert_eq!(
            validate(&ros, &[]).unwrap_err().field,
            "outputs[0].namespace"
        );
        let ros = parse("[[outputs]]\nkind = \"ros2\"\n");
        assert!(validate(&ros, &["cf-1"]).is_err());
        validate(&ros, &["cf1"]).unwrap();
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct W {
            outputs: Vec<OutputSettings>,
        }
        let e = toml::from_str::<W>("[[outputs]]\nkind = \"natnet\"\nport = 1\n").unwrap_err();
        assert!(e.to_string().contains("port"), "{e}");
        let e = toml::from_str::<W>("[[outputs]]\nkind = \"vicon\"\n").unwrap_err();
        assert!(e.to_string().contains("vicon"), "{e}");
    }
}
