//! A NatNet server (OptiTrack Motive's streaming protocol), bitstream 4.1 — what Motive 3.1
//! sends and what NatNet clients (libmotioncapture and crazyswarm2's
//! `motion_capture_tracking`, the NatNet SDK's samples, `natnet` on PyPI, game-engine
//! plug-ins) read.
//!
//! - **Command socket** (UDP, default 127.0.0.1:1510): `NAT_CONNECT` → `NAT_SERVERINFO`
//!   (application "Ocellus", NatNet 4.1, a 1 GHz clock: the stamps are CLOCK_MONOTONIC ns,
//!   the data port, unicast or the multicast group); `NAT_REQUEST_MODELDEF` →
//!   `NAT_MODELDEF` (one marker set and one rigid-body description per rig body, named
//!   as in the rig); `NAT_KEEPALIVE`, `NAT_DISCONNECT`, `NAT_ECHOREQUEST`, `NAT_REQUEST`
//!   (`Bitstream,4.1` accepted; other commands refused); anything else →
//!   `NAT_UNRECOGNIZED_REQUEST`, counted as malformed.
//! - **Frames** (`NAT_FRAMEOFDATA`, one per tracks message), sent from the command socket:
//!   unicast to every connected client's address at the data port (where libmotioncapture
//!   listens) and to the address of every client that sends keep-alives (where the NatNet
//!   SDK's and `natnet`'s unicast clients listen); or to `multicast:data_port`. A frame
//!   is never sent to a client's command address before its server info: some clients
//!   read the next two datagrams there as the server info and the model definitions.
//! - **A frame** holds: the frame number (the tracks message's `frame_index`); a marker set
//!   per rigid body (its markers where the pose puts them); every rigid body (position,
//!   orientation, mean marker error in metres, tracking-valid when measured this frame);
//!   every measured point as a labeled marker — a body's markers as
//!   `body_id << 16 | marker` (1-based, in rig order), free markers as unlabeled
//!   (`0x10`) with their track ID as the point-cloud ID — and the stamps: `timestamp` in
//!   seconds since the server started (at mid-exposure), camera mid-exposure, data
//!   received (the whole frame set at fusion) and transmit, in ns.
//!
//! The legacy unlabeled-marker list stays empty: clients that build a point cloud append
//! the labeled list to it (libmotioncapture), and Motive 3 sends it empty too.

use std::net::{IpAddr, Ipv4Addr, SocketAddr, SocketAddrV4, UdpSocket};

use super::axes::Axes;
use super::{OutputCounters, OutputError, RigInfo, Sink};
use crate::rig::outputs::NatNetSettings;
use crate::wire::{
    POINT_BODY_MEMBER, POINT_COASTING, POSE_KABSCH, POSE_RAYS, RigidBodyPose, TracksMessage,
};

/// Message IDs.
pub const NAT_CONNECT: u16 = 0;
/// Server info (reply to connect).
pub const NAT_SERVERINFO: u16 = 1;
/// A command string.
pub const NAT_REQUEST: u16 = 2;
/// Reply to a command.
pub const NAT_RESPONSE: u16 = 3;
/// Model definitions request.
pub const NAT_REQUEST_MODELDEF: u16 = 4;
/// Model definitions.
pub const NAT_MODELDEF: u16 = 5;
/// One-frame request.
pub const NAT_REQUEST_FRAMEOFDATA: u16 = 6;
/// A frame.
pub const NAT_FRAMEOFDATA: u16 = 7;
/// A client leaves.
pub const NAT_DISCONNECT: u16 = 9;
/// A client is alive (unicast).
pub const NAT_KEEPALIVE: u16 = 10;
/// Clock-sync echo request.
pub const NAT_ECHOREQUEST: u16 = 12;
/// Clock-sync echo response.
pub const NAT_ECHORESPONSE: u16 = 13;
/// Reply to an unknown message.
pub const NAT_UNRECOGNIZED_REQUEST: u16 = 100;

/// The bitstream version served.
pub const NATNET_VERSION: [u8; 4] = [4, 1, 0, 0];
/// Ticks per second of the stamps (they are CLOCK_MONOTONIC ns).
pub const CLOCK_HZ: u64 = 1_000_000_000;
/// Most unicast clients (connected plus keep-alive); the one heard from longest ago goes.
pub const MAX_CLIENTS: usize = 32;
/// A keep-alive client not heard from for this long gets no more frames, ns.
pub const KEEPALIVE_TIMEOUT_NS: u64 = 10_000_000_000;
/// Marker diameter reported, m.
pub const MARKER_SIZE_M: f32 = 0.014;

/// Labeled-marker `params` bits.
const MARKER_PC_SOLVED: i16 = 0x02;
const MARKER_MODEL_SOLVED: i16 = 0x04;
const MARKER_HAS_MODEL: i16 = 0x08;
const MARKER_UNLABELED: i16 = 0x10;

/// A datagram being written: little-endian fields, sections with 4.1 byte sizes.
#[derive(Debug, Default)]
pub struct Writer {
    /// The bytes so far (header included).
    pub buf: Vec<u8>,
}

impl Writer {
    /// Starts a message `id` (its length is patched by [`Writer::finish`]).
    pub fn begin(&mut self, id: u16) {
        self.buf.clear();
        self.u16(id);
        self.u16(0);
    }

    /// Patches the payload length; `false` if it does not fit in a datagram.
    pub fn finish(&mut self) -> bool {
        let n = self.buf.len() - 4;
        match u16::try_from(n) {
            Ok(n) => {
                self.buf[2..4].copy_from_slice(&n.to_le_bytes());
                true
            }
            Err(_) => false,
        }
    }

    fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn i16(&mut self, v: i16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn f32(&mut self, v: f64) {
        self.buf.extend_from_slice(&(v as f32).to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    fn xyz(&mut self, p: [f64; 3]) {
        for v in p {
            self.f32(v);
        }
    }
    fn cstr(&mut self, s: &str) {
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }
    /// A placeholder `i32`, patched by [`Writer::patch`].
    fn mark(&mut self) -> usize {
        self.i32(0);
        self.buf.len()
    }
    /// Patches the placeholder before `at` with the bytes written since.
    fn patch(&mut self, at: usize) {
        let n = (self.buf.len() - at) as i32;
        self.buf[at - 4..at].copy_from_slice(&n.to_le_bytes());
    }
    /// Patches the `i32` at `at` with `v`.
    fn set_i32(&mut self, at: usize, v: i32) {
        self.buf[at..at + 4].copy_from_slice(&v.to_le_bytes());
    }
}

/// The server-info payload (279 bytes) after the header.
pub fn server_info(w: &mut Writer, data_port: u16, multicast: Option<Ipv4Addr>) {
    w.begin(NAT_SERVERINFO);
    let mut name = [0u8; 256];
    name[..7].copy_from_slice(b"Ocellus");
    w.buf.extend_from_slice(&name);
    w.buf.extend_from_slice(&app_version());
    w.buf.extend_from_slice(&NATNET_VERSION);
    w.u64(CLOCK_HZ);
    w.u16(data_port);
    w.buf.push(u8::from(multicast.is_some()));
    w.buf
        .extend_from_slice(&multicast.unwrap_or(Ipv4Addr::UNSPECIFIED).octets());
    w.finish();
}

/// This build's version as NatNet's four application-version bytes (never all zero:
/// some clients read 0.0.0.0 as "not connected").
fn app_version() -> [u8; 4] {
    let mut v = [0u8; 4];
    for (slot, part) in v
        .iter_mut()
        .zip(env!("CARGO_PKG_VERSION").split(['.', '-']).take(3))
    {
        *slot = part.parse().unwrap_or(0);
    }
    if v == [0; 4] {
        v[3] = 1;
    }
    v
}

/// The model definitions: per body a marker set and a rigid-body description.
pub fn model_def(w: &mut Writer, rig: &RigInfo) -> bool {
    w.begin(NAT_MODELDEF);
    w.i32(2 * rig.bodies.len() as i32);
    for b in &rig.bodies {
        // Marker set (type 0).
        w.i32(0);
        let size = w.mark();
        w.cstr(&b.name);
        w.i32(b.markers_m.len() as i32);
        for k in 1..=b.markers_m.len() {
            w.cstr(&format!("{}_{k}", b.name));
        }
        w.patch(size);
        // Rigid body (type 1): name, ID, parent, offset (0: clients add it to every
        // position), markers in the body frame, their active labels, their names.
        w.i32(1);
        let size = w.mark();
        w.cstr(&b.name);
        w.i32(b.id as i32);
        w.i32(-1);
        w.xyz([0.0; 3]);
        w.i32(b.markers_m.len() as i32);
        for m in &b.markers_m {
            w.xyz(*m);
        }
        for _ in &b.markers_m {
            w.i32(0);
        }
        for k in 1..=b.markers_m.len() {
            w.cstr(&format!("Marker{k}"));
        }
        w.patch(size);
    }
    w.finish()
}

/// `r` applied to `v` for a unit quaternion `[w, x, y, z]`.
fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let t = [
        2.0 * (y * v[2] - z * v[1]),
        2.0 * (z * v[0] - x * v[2]),
        2.0 * (x * v[1] - y * v[0]),
    ];
    [
        v[0] + w * t[0] + y * t[2] - z * t[1],
        v[1] + w * t[1] + z * t[0] - x * t[2],
        v[2] + w * t[2] + x * t[1] - y * t[0],
    ]
}

fn world_marker(pose: &RigidBodyPose, m: [f64; 3]) -> [f64; 3] {
    let r = rotate(pose.quaternion, m);
    [
        r[0] + pose.position[0],
        r[1] + pose.position[1],
        r[2] + pose.position[2],
    ]
}

fn measured(pose: &RigidBodyPose) -> bool {
    pose.method == POSE_KABSCH || pose.method == POSE_RAYS
}

/// One frame of data for `msg`; `start_ns` is the server's start (the frame's
/// `timestamp` counts from it), `transmit_ns` its transmit stamp.
pub fn frame(
    w: &mut Writer,
    rig: &RigInfo,
    axes: Axes,
    msg: &TracksMessage,
    start_ns: u64,
    transmit_ns: u64,
) -> bool {
    w.begin(NAT_FRAMEOFDATA);
    w.i32(msg.frame_index as i32);
    let pose_of = |id: u32| msg.bodies().iter().find(|p| p.id == id && p.method != 0);
    // Marker sets: each body's markers where its pose puts them (none without a pose).
    w.i32(rig.bodies.len() as i32);
    let size = w.mark();
    for b in &rig.bodies {
        w.cstr(&b.name);
        match pose_of(b.id) {
            Some(p) => {
                w.i32(b.markers_m.len() as i32);
                for m in &b.markers_m {
                    w.xyz(axes.point(world_marker(p, *m)));
                }
            }
            None => w.i32(0),
        }
    }
    w.patch(size);
    // Legacy unlabeled markers: empty (module docs).
    w.i32(0);
    let size = w.mark();
    w.patch(size);
    // Rigid bodies, every one of the rig, tracking-valid when measured this frame.
    w.i32(rig.bodies.len() as i32);
    let size = w.mark();
    for b in &rig.bodies {
        w.i32(b.id as i32);
        match pose_of(b.id) {
            Some(p) => {
                w.xyz(axes.point(p.position));
                let [qw, qx, qy, qz] = axes.quaternion(p.quaternion);
                w.xyz([qx, qy, qz]);
                w.f32(qw);
                w.f32(p.residual);
                w.i16(i16::from(measured(p)));
            }
            None => {
                w.xyz([0.0; 3]);
                w.xyz([0.0; 3]);
                w.f32(1.0);
                w.f32(0.0);
                w.i16(0);
            }
        }
    }
    w.patch(size);
    // Skeletons and assets: none.
    for _ in 0..2 {
        w.i32(0);
        let size = w.mark();
        w.patch(size);
    }
    // Labeled markers: every point measured this frame.
    let count_at = w.buf.len();
    w.i32(0);
    let size = w.mark();
    let mut count = 0;
    for pt in msg.points() {
        if pt.flags & POINT_COASTING != 0 {
            continue;
        }
        let body = (pt.flags & POINT_BODY_MEMBER != 0)
            .then(|| {
                let b = rig.bodies.iter().find(|b| b.id == pt.body_id)?;
                let pose = pose_of(b.id)?;
                // The body's marker nearest to the point (the message says which body,
                // not which of its markers).
                let k = b
                    .markers_m
                    .iter()
                    .map(|m| {
                        let q = world_marker(pose, *m);
                        (0..3).map(|i| (q[i] - pt.position[i]).powi(2)).sum::<f64>()
                    })
                    .enumerate()
                    .min_by(|a, b| a.1.total_cmp(&b.1))?
                    .0;
                Some((b.id, k as u32 + 1))
            })
            .flatten();
        let (id, params) = match body {
            Some((body, k)) => (
                ((body & 0xffff) << 16) | k,
                MARKER_PC_SOLVED | MARKER_MODEL_SOLVED | MARKER_HAS_MODEL,
            ),
            None => (pt.id & 0xffff, MARKER_PC_SOLVED | MARKER_UNLABELED),
        };
        w.u32(id);
        w.xyz(axes.point(pt.position));
        w.f32(f64::from(MARKER_SIZE_M));
        w.i16(params);
        w.f32(0.0);
        count += 1;
    }
    w.set_i32(count_at, count);
    w.patch(size);
    // Force plates and devices: none.
    for _ in 0..2 {
        w.i32(0);
        let size = w.mark();
        w.patch(size);
    }
    // Timecode, subframe, timestamp, the three stamps, the precision timestamp (none),
    // frame params, end of data.
    w.u32(0);
    w.u32(0);
    w.f64(msg.stamps.exposure_ns.saturating_sub(start_ns) as f64 * 1e-9);
    w.u64(msg.stamps.exposure_ns);
    w.u64(msg.stamps.received_ns);
    w.u64(transmit_ns);
    w.u32(0);
    w.u32(0);
    w.i16(0);
    w.i32(0);
    w.finish()
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// Connected (`NAT_CONNECT` from `from`): frames to its IP at the data port.
    Connected,
    /// Sends keep-alives: frames to `from` itself.
    KeepAlive,
}

#[derive(Debug, Clone, Copy)]
struct Client {
    from: SocketAddr,
    kind: Kind,
    dest: SocketAddr,
    heard_ns: u64,
}

/// The NatNet server of one `[[outputs]]` entry.
pub struct Server {
    name: String,
    socket: UdpSocket,
    endpoint: String,
    rig: RigInfo,
    axes: Axes,
    data_port: u16,
    multicast: Option<SocketAddr>,
    clients: Vec<Client>,
    counters: OutputCounters,
    complaints: super::Complaints,
    start_ns: u64,
    out: Writer,
    reply: Writer,
    last_frame: Vec<u8>,
    /// The server info and model definitions, built once (the rig does not change).
    server_info: Vec<u8>,
    model_def: Option<Vec<u8>>,
}

impl Server {
    /// Binds the command socket (and sets the multicast options).
    pub fn bind(name: &str, s: &NatNetSettings, rig: &RigInfo) -> Result<Server, OutputError> {
        let addr = SocketAddr::new(s.address, s.command_port);
        let err = |what| OutputError::socket(name, what, addr);
        let socket = UdpSocket::bind(addr).map_err(err("bind the command socket"))?;
        socket
            .set_nonblocking(true)
            .map_err(err("configure the command socket"))?;
        if let (Some(_), IpAddr::V4(interface)) = (s.multicast, s.address) {
            let s2 = socket2::SockRef::from(&socket);
            s2.set_multicast_ttl_v4(s.multicast_ttl)
                .and_then(|()| s2.set_multicast_loop_v4(true))
                .and_then(|()| {
                    if interface.is_unspecified() {
                        Ok(())
                    } else {
                        s2.set_multicast_if_v4(&interface)
                    }
                })
                .map_err(err("set the multicast options on"))?;
        }
        let multicast = s
            .multicast
            .map(|g| SocketAddr::V4(SocketAddrV4::new(g, s.data_port)));
        let endpoint = match multicast {
            Some(m) => format!("udp {addr}, frames multicast to {m}"),
            None => format!("udp {addr}, frames unicast to port {}", s.data_port),
        };
        let group = s.multicast;
        let mut w = Writer::default();
        server_info(&mut w, s.data_port, group);
        let server_info_bytes = std::mem::take(&mut w.buf);
        let model_def_bytes = model_def(&mut w, rig).then(|| std::mem::take(&mut w.buf));
        if model_def_bytes.is_none() {
            tracing::warn!(
                output = name,
                "NatNet: the model definitions do not fit in a datagram; not served"
            );
        }
        Ok(Server {
            server_info: server_info_bytes,
            model_def: model_def_bytes,
            name: name.to_owned(),
            socket,
            endpoint,
            rig: rig.clone(),
            axes: Axes(s.up_axis),
            data_port: s.data_port,
            multicast,
            clients: Vec::with_capacity(MAX_CLIENTS),
            counters: OutputCounters::default(),
            complaints: super::Complaints::default(),
            start_ns: ocellus_clock::monotonic_ns(),
            out: Writer {
                buf: Vec::with_capacity(16 * 1024),
            },
            reply: Writer {
                buf: Vec::with_capacity(4096),
            },
            last_frame: Vec::with_capacity(16 * 1024),
        })
    }

    fn add(&mut self, from: SocketAddr, kind: Kind, now_ns: u64) {
        let dest = match kind {
            Kind::Connected => SocketAddr::new(from.ip(), self.data_port),
            Kind::KeepAlive => from,
        };
        // One entry per command address (a keep-alive must come from an address that had
        // its server info); frames go once per distinct destination (`send`), so clients
        // that reconnect from new command ports (libmotioncapture opens one per run) do
        // not multiply the frames.
        if let Some(c) = self
            .clients
            .iter_mut()
            .find(|c| c.from == from && c.kind == kind)
        {
            c.heard_ns = now_ns;
            return;
        }
        if kind == Kind::Connected {
            self.counters.connections += 1;
            tracing::info!(output = %self.name, client = %from, frames_to = %self.multicast.unwrap_or(dest), "NatNet client connected");
        }
        if self.clients.len() >= MAX_CLIENTS {
            // Keep-alive entries go first (their clients re-announce themselves), then the
            // one heard from longest ago.
            let victim = self
                .clients
                .iter()
                .enumerate()
                .min_by_key(|(_, c)| (c.kind == Kind::Connected, c.heard_ns))
                .map(|(i, _)| i);
            if let Some(i) = victim {
                let c = self.clients.swap_remove(i);
                self.counters.dropped_clients += 1;
                if self.complaints.should_log() {
                    tracing::warn!(output = %self.name, client = %c.from, "NatNet: {MAX_CLIENTS} clients; one dropped");
                }
            }
        }
        self.clients.push(Client {
            from,
            kind,
            dest,
            heard_ns: now_ns,
        });
    }

    /// Sends the server info (or the model definitions) to `to`.
    fn send_cached(&mut self, model: bool, to: SocketAddr) {
        let bytes = if model {
            self.model_def.as_deref()
        } else {
            Some(self.server_info.as_slice())
        };
        if let Some(b) = bytes
            && self.socket.send_to(b, to).is_err()
        {
            self.counters.send_errors += 1;
        }
    }

    fn reply_to(&mut self, to: SocketAddr) {
        if self.socket.send_to(&self.reply.buf, to).is_err() {
            self.counters.send_errors += 1;
        }
    }

    fn handle(&mut self, packet: &[u8], from: SocketAddr, now_ns: u64) {
        if packet.len() < 4 {
            self.malformed(from, format_args!("a {}-byte datagram", packet.len()));
            return;
        }
        let id = u16::from_le_bytes([packet[0], packet[1]]);
        let n = usize::from(u16::from_le_bytes([packet[2], packet[3]]));
        let payload = &packet[4..];
        if n > payload.len() {
            self.malformed(
                from,
                format_args!(
                    "message {id} says {n} payload bytes, carries {}",
                    payload.len()
                ),
            );
            return;
        }
        let payload = &payload[..n];
        match id {
            NAT_CONNECT => {
                self.send_cached(false, from);
                if self.multicast.is_none() {
                    self.add(from, Kind::Connected, now_ns);
                }
            }
            NAT_REQUEST_MODELDEF => self.send_cached(true, from),
            NAT_KEEPALIVE => {
                // Only a client that has had its server info gets frames on this address.
                if self.multicast.is_none() && self.clients.iter().any(|c| c.from == from) {
                    self.add(from, Kind::KeepAlive, now_ns);
                }
            }
            NAT_DISCONNECT => {
                self.clients.retain(|c| c.from != from);
                tracing::info!(output = %self.name, client = %from, "NatNet client disconnected");
            }
            NAT_REQUEST => {
                let command = payload.split(|&b| b == 0).next().unwrap_or(&[]);
                let command = String::from_utf8_lossy(command);
                let ok = command.eq_ignore_ascii_case("Bitstream,4.1")
                    || command.eq_ignore_ascii_case("Bitstream,4.1.0.0");
                if !ok {
                    tracing::info!(output = %self.name, client = %from, "NatNet command {command:?} not supported (answered with failure)");
                }
                self.reply.begin(NAT_RESPONSE);
                self.reply.i32(i32::from(!ok));
                self.reply.finish();
                self.reply_to(from);
            }
            NAT_REQUEST_FRAMEOFDATA => {
                if !self.last_frame.is_empty() {
                    std::mem::swap(&mut self.reply.buf, &mut self.last_frame);
                    self.reply_to(from);
                    std::mem::swap(&mut self.reply.buf, &mut self.last_frame);
                }
            }
            NAT_ECHOREQUEST => {
                self.reply.begin(NAT_ECHORESPONSE);
                self.reply
                    .buf
                    .extend_from_slice(&payload[..payload.len().min(8)]);
                self.reply.buf.resize(12, 0);
                self.reply.u64(now_ns);
                self.reply.finish();
                self.reply_to(from);
            }
            // What a server sends (another server's or a reflected datagram): never
            // answered, or two servers would answer each other forever.
            NAT_SERVERINFO
            | NAT_RESPONSE
            | NAT_MODELDEF
            | NAT_FRAMEOFDATA
            | 8
            | 11
            | NAT_ECHORESPONSE
            | NAT_UNRECOGNIZED_REQUEST => {
                self.malformed(from, format_args!("a server's message {id}"));
            }
            _ => {
                self.malformed(from, format_args!("unknown message {id}"));
                self.reply.begin(NAT_UNRECOGNIZED_REQUEST);
                self.reply.finish();
                self.reply_to(from);
            }
        }
    }

    fn malformed(&mut self, from: SocketAddr, what: std::fmt::Arguments<'_>) {
        self.counters.malformed += 1;
        if self.complaints.should_log() {
            tracing::warn!(output = %self.name, %from, "NatNet: ignored {what} ({} so far)", self.counters.malformed);
        }
    }
}

impl Sink for Server {
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize {
        let live = now_ns.saturating_sub(KEEPALIVE_TIMEOUT_NS);
        self.clients
            .retain(|c| c.kind == Kind::Connected || c.heard_ns >= live);
        if self.multicast.is_none() && self.clients.is_empty() {
            return 0;
        }
        if !frame(
            &mut self.out,
            &self.rig,
            self.axes,
            msg,
            self.start_ns,
            ocellus_clock::monotonic_ns(),
        ) {
            self.counters.send_errors += 1;
            return 0;
        }
        let mut sent = 0;
        if let Some(group) = self.multicast {
            match self.socket.send_to(&self.out.buf, group) {
                Ok(_) => sent += 1,
                Err(_) => self.counters.send_errors += 1,
            }
        } else {
            for (i, c) in self.clients.iter().enumerate() {
                if self.clients[..i].iter().any(|o| o.dest == c.dest) {
                    continue;
                }
                match self.socket.send_to(&self.out.buf, c.dest) {
                    Ok(_) => sent += 1,
                    Err(_) => self.counters.send_errors += 1,
                }
            }
        }
        self.last_frame.clear();
        self.last_frame.extend_from_slice(&self.out.buf);
        if sent > 0 {
            self.counters.frames_sent += 1;
        }
        sent
    }

    fn poll(&mut self, now_ns: u64) {
        let mut buf = [0u8; 2048];
        // A bounded number per wake: a flood of requests cannot starve the frames.
        for _ in 0..256 {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => self.handle(&buf[..n], from, now_ns),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                // An ICMP error of an earlier send (a client gone): nothing to read.
                Err(_) => continue,
            }
        }
    }

    fn counters(&self) -> OutputCounters {
        let mut c = self.counters.clone();
        c.clients = self
            .clients
            .iter()
            .filter(|c| c.kind == Kind::Connected)
            .count() as u64;
        c
    }

    fn endpoint(&self) -> String {
        self.endpoint.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outputs::Body;
    use crate::rig::outputs::UpAxis;
    use crate::wire::{POINT_TENTATIVE, TrackedPoint};

    fn rig() -> RigInfo {
        RigInfo::of_bodies(
            "t",
            100.0,
            vec![
                Body {
                    id: 1,
                    name: "cf1".into(),
                    markers_m: vec![[0.02, 0.0, 0.0], [-0.02, 0.0, 0.0], [0.0, 0.03, 0.0]],
                },
                Body {
                    id: 2,
                    name: "cf2".into(),
                    markers_m: vec![[0.03, 0.0, 0.0], [0.0, -0.03, 0.0], [0.0, 0.0, 0.02]],
                },
            ],
        )
    }

    fn decode(bytes: &[u8]) -> natnet::Message {
        natnet::Decoder::new(natnet::Version::new(4, 1, 0, 0))
            .unwrap()
            .parse(bytes)
            .expect("the natnet crate's strict decoder takes it")
            .into_message()
    }

    fn message() -> TracksMessage {
        let mut m = TracksMessage {
            frame_index: 4242,
            ..TracksMessage::default()
        };
        m.stamps.exposure_ns = 5_000_000_000;
        m.stamps.received_ns = 5_003_000_000;
        let h = std::f64::consts::FRAC_1_SQRT_2;
        m.bodies[0] = RigidBodyPose {
            id: 1,
            method: POSE_KABSCH,
            markers: 3,
            position: [1.0, 2.0, 0.5],
            quaternion: [h, 0.0, 0.0, h], // 90° about Z
            residual: 0.0002,
            ..RigidBodyPose::default()
        };
        m.bodies[1] = RigidBodyPose {
            id: 2,
            method: crate::wire::POSE_PREDICTED,
            position: [0.0, 0.0, 1.0],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..RigidBodyPose::default()
        };
        m.n_bodies = 2;
        // Body 1's third marker ([0, 0.03, 0] turned 90° about Z = [−0.03, 0, 0]).
        m.points[0] = TrackedPoint {
            id: 17,
            flags: POINT_BODY_MEMBER,
            body_id: 1,
            position: [0.9701, 2.0, 0.5],
            ..TrackedPoint::default()
        };
        m.points[1] = TrackedPoint {
            id: 70_001,
            flags: POINT_TENTATIVE,
            body_id: u32::MAX,
            position: [0.25, -0.5, 0.1],
            ..TrackedPoint::default()
        };
        m.points[2] = TrackedPoint {
            id: 9,
            flags: POINT_COASTING,
            body_id: u32::MAX,
            position: [9.0, 9.0, 9.0],
            ..TrackedPoint::default()
        };
        m.n_points = 3;
        m
    }

    #[test]
    fn server_info_and_model_definitions_decode_independently() {
        let mut w = Writer::default();
        server_info(&mut w, 1511, None);
        assert_eq!(w.buf.len(), 4 + 279);
        let natnet::Message::ServerInfo(s) = decode(&w.buf) else {
            panic!("not server info")
        };
        assert_eq!(s.application_name, "Ocellus");
        assert_eq!(s.protocol_version, natnet::Version::new(4, 1, 0, 0));
        assert_eq!(s.high_res_clock_frequency, CLOCK_HZ);
        assert!(model_def(&mut w, &rig()));
        let natnet::Message::ModelDef(m) = decode(&w.buf) else {
            panic!("not model definitions")
        };
        let names: Vec<_> = m
            .datasets
            .iter()
            .map(|d| match d {
                natnet::DataSet::MarkerSet(s) => format!("set {} {:?}", s.name, s.marker_names),
                natnet::DataSet::RigidBody(b) => {
                    format!("body {} {} {} {:?}", b.name, b.id, b.parent_id, b.offset)
                }
                other => format!("{other:?}"),
            })
            .collect();
        assert_eq!(
            names,
            [
                "set cf1 [\"cf1_1\", \"cf1_2\", \"cf1_3\"]",
                "body cf1 1 -1 [0.0, 0.0, 0.0]",
                "set cf2 [\"cf2_1\", \"cf2_2\", \"cf2_3\"]",
                "body cf2 2 -1 [0.0, 0.0, 0.0]"
            ]
        );
    }

    #[test]
    fn a_frame_carries_bodies_markers_and_stamps() {
        let mut w = Writer::default();
        assert!(frame(
            &mut w,
            &rig(),
            Axes(UpAxis::Z),
            &message(),
            1_000_000_000,
            5_004_000_000
        ));
        let natnet::Message::FrameOfData(f) = decode(&w.buf) else {
            panic!("not a frame")
        };
        assert_eq!(f.frame_number, 4242);
        assert!(f.other_markers.is_empty());
        assert_eq!(f.rigid_bodies.len(), 2);
        let b = &f.rigid_bodies[0];
        assert_eq!((b.id, b.params & 1), (1, 1));
        assert_eq!(b.position, [1.0, 2.0, 0.5]);
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert_eq!(b.orientation, [0.0, 0.0, h, h]); // x, y, z, w
        assert!((b.mean_marker_error - 0.0002).abs() < 1e-9);
        // Predicted only: sent, but not tracking-valid.
        assert_eq!((f.rigid_bodies[1].id, f.rigid_bodies[1].params & 1), (2, 0));
        assert_eq!(f.marker_sets[0].name, "cf1");
        let m = f.marker_sets[0].markers[2];
        assert!((m[0] + 0.03 - 1.0).abs() < 1e-6 && (m[1] - 2.0).abs() < 1e-6);
        // The coasting point is left out; the body's marker is its third, the free one
        // unlabeled with its track ID's low 16 bits.
        let ids: Vec<_> = f.labeled_markers.iter().map(|m| (m.id, m.params)).collect();
        assert_eq!(ids, [((1 << 16) | 3, 0x0e), (70_001 & 0xffff, 0x12)]);
        assert_eq!(f.labeled_markers[1].position, [0.25, -0.5, 0.1]);
        assert_eq!(f.timing.camera_mid_exposure, 5_000_000_000);
        assert_eq!(f.timing.camera_data_received, 5_003_000_000);
        assert_eq!(f.timing.transmit, 5_004_000_000);
        assert!((f.timing.timestamp - 4.0).abs() < 1e-12);
    }

    #[test]
    fn y_up_turns_positions_and_orientations() {
        let mut w = Writer::default();
        assert!(frame(&mut w, &rig(), Axes(UpAxis::Y), &message(), 0, 0));
        let natnet::Message::FrameOfData(f) = decode(&w.buf) else {
            panic!("not a frame")
        };
        assert_eq!(f.rigid_bodies[0].position, [1.0, 0.5, -2.0]);
        assert_eq!(f.labeled_markers[1].position, [0.25, 0.1, 0.5]);
    }

    #[test]
    fn garbage_is_counted_and_answered_without_effect() {
        let mut s = Server::bind(
            "natnet",
            &NatNetSettings {
                command_port: 0,
                ..match crate::rig::outputs::OutputSettings::default_of("natnet") {
                    Some(crate::rig::outputs::OutputSettings::Natnet(s)) => s,
                    _ => unreachable!(),
                }
            },
            &rig(),
        )
        .unwrap();
        let from: SocketAddr = "127.0.0.1:9".parse().unwrap();
        s.handle(&[1, 2], from, 0);
        s.handle(&[0, 0, 200, 0, 1], from, 0); // says 200 bytes, carries 1
        s.handle(&[77, 0, 0, 0], from, 0); // unknown message
        s.handle(&[NAT_KEEPALIVE as u8, 0, 0, 0], from, 0); // not connected: ignored
        assert_eq!(s.counters().malformed, 3);
        assert!(s.clients.is_empty());
        s.handle(&[NAT_CONNECT as u8, 0, 0, 0], from, 0);
        assert_eq!(s.clients.len(), 1);
        assert_eq!(s.clients[0].dest, "127.0.0.1:1511".parse().unwrap());
        s.handle(&[NAT_DISCONNECT as u8, 0, 0, 0], from, 0);
        assert!(s.clients.is_empty());
    }
}
