//! A ROS 2 publisher (feature `ros2`) without a ROS installation: `ros2-client` over
//! RustDDS, the message types written out here as serde structs (CDR on the wire, as
//! every ROS 2 middleware sends them).
//!
//! Topics, under the output's `namespace` (default the root):
//!
//! - `<ns>/<body>/pose`: `geometry_msgs/msg/PoseStamped` per rigid body, each frame its
//!   pose was measured;
//! - `<ns>/markers`: `sensor_msgs/msg/PointCloud2` of every point measured this frame
//!   (`x`, `y`, `z` FLOAT32 at offsets 0, 4, 8, one row, as motion_capture_tracking sends it);
//! - `<ns>/poses`: `motion_capture_tracking_interfaces/msg/NamedPoseArray` of the measured
//!   bodies, named as in the rig: crazyswarm2's `crazyflie_server` subscribes to `/poses`.
//!
//! Every `header.stamp` is the frame set's mid-exposure in Unix time (ROS time without a
//! sim clock), `header.frame_id` the output's `frame_id` (default `world`). QoS: best
//! effort, volatile, keep-last 1, with an offered deadline of one trigger period (at most
//! 10 ms: crazyswarm2 asks for 10 ms and refuses a publisher offering none) — what mocap
//! drivers use; a `RELIABLE` subscriber (e.g. `ros2 topic echo` without
//! `--qos-reliability best_effort`) does not match, as with any sensor-data publisher.
//!
//! With `localhost_only` (the default) the DDS participant announces and listens on
//! loopback only. Unlike the NatNet and VRPN outputs this one allocates per message:
//! RustDDS serializes each sample into a buffer of its own.

use std::time::Duration;

use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::qos::{Durability, History};
use ros2_client::{Context, MessageTypeName, Name, NodeName, NodeOptions, Publisher, QosProfile};
use serde::Serialize;

use super::{OutputCounters, OutputError, RigInfo, Sink, unix_offset_ns};
use crate::rig::outputs::Ros2Settings;
use crate::wire::{POINT_COASTING, POSE_KABSCH, POSE_RAYS, TracksMessage};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Serialize)]
pub struct Header {
    /// Stamp.
    pub stamp: Time,
    /// Frame.
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Point {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Pose {
    /// Position.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Serialize)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// Pose.
    pub pose: Pose,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, Serialize)]
pub struct PointField {
    /// Name.
    pub name: String,
    /// Byte offset in a point.
    pub offset: u32,
    /// Type (7 = FLOAT32).
    pub datatype: u8,
    /// Elements.
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Debug, Clone, Serialize)]
pub struct PointCloud2 {
    /// Header.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The fields of a point.
    pub fields: Vec<PointField>,
    /// Byte order.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: Vec<u8>,
    /// No invalid points.
    pub is_dense: bool,
}

/// `motion_capture_tracking_interfaces/msg/NamedPose`.
#[derive(Debug, Clone, Serialize)]
pub struct NamedPose {
    /// The body's name.
    pub name: String,
    /// Its pose.
    pub pose: Pose,
}

/// `motion_capture_tracking_interfaces/msg/NamedPoseArray`.
#[derive(Debug, Clone, Serialize)]
pub struct NamedPoseArray {
    /// Header.
    pub header: Header,
    /// The poses.
    pub poses: Vec<NamedPose>,
}

const FLOAT32: u8 = 7;

/// The ROS 2 publisher of one `[[outputs]]` entry.
pub struct Publisher2 {
    // Publishers first: dropped before the node and context they belong to.
    bodies: Vec<(u32, String, Publisher<PoseStamped>)>,
    markers: Publisher<PointCloud2>,
    poses: Publisher<NamedPoseArray>,
    _node: ros2_client::Node,
    _context: Context,
    frame_id: String,
    endpoint: String,
    counters: OutputCounters,
    unix_offset_ns: i128,
}

fn err(name: &str, what: &'static str, e: impl std::fmt::Display) -> OutputError {
    OutputError::Socket {
        output: name.to_owned(),
        what,
        address: "DDS".into(),
        source: std::io::Error::other(e.to_string()),
    }
}

impl Publisher2 {
    /// Joins DDS domain `domain_id` and creates the topics.
    pub fn bind(name: &str, s: &Ros2Settings, rig: &RigInfo) -> Result<Publisher2, OutputError> {
        let mut builder = DomainParticipantBuilder::new(s.domain_id);
        if s.localhost_only {
            builder = builder.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
        }
        let participant = builder
            .build()
            .map_err(|e| err(name, "join the DDS domain", e))?;
        let context = Context::from_domain_participant(participant)
            .map_err(|e| err(name, "create the ROS 2 context", e))?;
        let ns = s.namespace.trim_end_matches('/');
        let node_ns = if ns.is_empty() { "/" } else { ns };
        let mut node = context
            .new_node(
                NodeName::new(node_ns, "ocellus").map_err(|e| err(name, "name the node", e))?,
                NodeOptions::new(),
            )
            .map_err(|e| err(name, "create the node", e))?;
        let period = Duration::from_secs_f64(1.0 / rig.rate_hz.max(1e-3));
        let qos = QosProfile::subscription_default()
            .reliability_best_effort()
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth: 1 })
            .deadline(Some(period.min(Duration::from_millis(10))));
        let publisher = |topic_ns: &str, base: &str, package: &str, kind: &str| {
            let topic_name = Name::new(topic_ns, base).map_err(|e| err(name, "name a topic", e))?;
            let topic = node
                .create_topic(&topic_name, MessageTypeName::new(package, kind), &qos)
                .map_err(|e| err(name, "create a topic", e))?;
            Ok::<_, OutputError>(topic)
        };
        let mut body_topics = Vec::new();
        for b in &rig.bodies {
            let t = publisher(
                &format!("{ns}/{}", b.name),
                "pose",
                "geometry_msgs",
                "PoseStamped",
            )?;
            body_topics.push((b.id, b.name.clone(), t));
        }
        let markers_topic = publisher(node_ns, "markers", "sensor_msgs", "PointCloud2")?;
        let poses_topic = publisher(
            node_ns,
            "poses",
            "motion_capture_tracking_interfaces",
            "NamedPoseArray",
        )?;
        let bodies = body_topics
            .into_iter()
            .map(|(id, n, t)| {
                node.create_publisher::<PoseStamped>(&t, Some(qos.clone()))
                    .map(|p| (id, n, p))
                    .map_err(|e| err(name, "create a publisher", e))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let markers = node
            .create_publisher::<PointCloud2>(&markers_topic, Some(qos.clone()))
            .map_err(|e| err(name, "create a publisher", e))?;
        let poses = node
            .create_publisher::<NamedPoseArray>(&poses_topic, Some(qos.clone()))
            .map_err(|e| err(name, "create a publisher", e))?;
        let shown_ns = if ns.is_empty() { "" } else { ns };
        Ok(Publisher2 {
            bodies,
            markers,
            poses,
            _node: node,
            _context: context,
            frame_id: s.frame_id.clone(),
            endpoint: format!(
                "DDS domain {}{}, {shown_ns}/<body>/pose, {shown_ns}/markers, {shown_ns}/poses",
                s.domain_id,
                if s.localhost_only { " (loopback)" } else { "" }
            ),
            counters: OutputCounters::default(),
            unix_offset_ns: unix_offset_ns(),
        })
    }
}

impl Sink for Publisher2 {
    fn send(&mut self, msg: &TracksMessage, _now_ns: u64) -> usize {
        let t = self.unix_offset_ns + i128::from(msg.stamps.exposure_ns);
        let header = Header {
            stamp: Time {
                sec: t.div_euclid(1_000_000_000) as i32,
                nanosec: t.rem_euclid(1_000_000_000) as u32,
            },
            frame_id: self.frame_id.clone(),
        };
        let mut errors = 0u64;
        let mut named = Vec::with_capacity(self.bodies.len());
        for pose in msg.bodies() {
            if pose.method != POSE_KABSCH && pose.method != POSE_RAYS {
                continue;
            }
            let Some((_, name, publisher)) = self.bodies.iter().find(|(id, _, _)| *id == pose.id)
            else {
                continue;
            };
            let [w, x, y, z] = pose.quaternion;
            let p = Pose {
                position: Point {
                    x: pose.position[0],
                    y: pose.position[1],
                    z: pose.position[2],
                },
                orientation: Quaternion { x, y, z, w },
            };
            if publisher
                .publish(PoseStamped {
                    header: header.clone(),
                    pose: p,
                })
                .is_err()
            {
                errors += 1;
            }
            named.push(NamedPose {
                name: name.clone(),
                pose: p,
            });
        }
        let points: Vec<&crate::wire::TrackedPoint> = msg
            .points()
            .iter()
            .filter(|p| p.flags & POINT_COASTING == 0)
            .collect();
        let mut data = Vec::with_capacity(12 * points.len());
        for p in &points {
            for v in p.position {
                data.extend_from_slice(&(v as f32).to_le_bytes());
            }
        }
        let fields = ["x", "y", "z"]
            .iter()
            .zip(0u32..)
            .map(|(n, k)| PointField {
                name: (*n).to_owned(),
                offset: 4 * k,
                datatype: FLOAT32,
                count: 1,
            })
            .collect();
        if self
            .markers
            .publish(PointCloud2 {
                header: header.clone(),
                height: 1,
                width: points.len() as u32,
                fields,
                is_bigendian: false,
                point_step: 12,
                row_step: 12 * points.len() as u32,
                data,
                is_dense: true,
            })
            .is_err()
        {
            errors += 1;
        }
        if self
            .poses
            .publish(NamedPoseArray {
                header,
                poses: named,
            })
            .is_err()
        {
            errors += 1;
        }
        self.counters.send_errors += errors;
        self.counters.frames_sent += 1;
        1
    }

    fn poll(&mut self, _now_ns: u64) {}

    fn counters(&self) -> OutputCounters {
        self.counters.clone()
    }

    fn endpoint(&self) -> String {
        self.endpoint.clone()
    }
}
