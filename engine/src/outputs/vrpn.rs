//! A VRPN tracker server: one `vrpn_Tracker` per rigid body, named as in the rig, sending
//! `vrpn_Tracker Pos_Quat` reports at the tracking rate — what VRPN clients (libmotioncapture
//! and crazyswarm2, `vrpn_mocap` for ROS 2, Unity/Unreal plug-ins) read from a mocap system.
//!
//! The protocol is VRPN's `vrpn_Connection` (upstream vrpn `vrpn_Connection.C`), spoken
//! here without the library:
//!
//! - A standard client sends a UDP datagram `"<its IP> <TCP port>\0"` to the server's port
//!   and listens; the server connects back over TCP. A `tcp://` client connects to the
//!   server's TCP port instead. Both are served. A connect-back goes only to the address
//!   the datagram came from (a datagram naming another host is refused and counted): a
//!   stranger cannot make the server connect elsewhere.
//! - Both sides write the 24-byte magic cookie `"vrpn: ver. 07.38"`, then describe their
//!   senders and message types (system messages −1 and −2); each side maps the other's
//!   IDs by name.
//! - Messages: a 24-byte big-endian header (length, time s/µs, sender, type, sequence),
//!   the payload padded to 8 bytes. `Pos_Quat`: sensor `i32`, padding, position `3×f64`,
//!   quaternion `4×f64` in x, y, z, w order.
//!
//! Everything goes over the TCP connection (the client offers a UDP port; the client reads
//! both, and TCP keeps the reports in order and lossless on loopback). The client's pings
//! (`vrpn_Base ping_message`) are answered with pongs from the same tracker. Sockets are
//! non-blocking; a client whose unsent backlog exceeds [`MAX_BACKLOG`] is dropped.

use std::io::{ErrorKind, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream, UdpSocket};

use super::axes::Axes;
use super::{OutputCounters, OutputError, RigInfo, Sink, unix_offset_ns};
use crate::rig::outputs::VrpnSettings;
use crate::wire::{POSE_KABSCH, POSE_RAYS, TracksMessage};

/// The cookie every VRPN connection starts with (16 bytes, then two spaces, the log mode
/// `'0'` and NULs to 24).
pub const MAGIC: &[u8; 16] = b"vrpn: ver. 07.38";
/// What a peer's cookie must start with (VRPN compares up to the last dot).
pub const MAGIC_PREFIX: &[u8] = b"vrpn: ver. 07.";
/// Cookie length.
pub const COOKIE_LEN: usize = 24;
/// Message header length.
pub const HEADER_LEN: usize = 24;
/// Largest message accepted from a client (VRPN's own TCP buffer is 64000 bytes).
pub const MAX_MESSAGE: usize = 64_000;
/// Unsent bytes a client may have queued before it is dropped as too slow (a few seconds
/// of four bodies at 100 Hz).
pub const MAX_BACKLOG: usize = 512 * 1024;
/// Most clients at once.
pub const MAX_CLIENTS: usize = 32;
/// How long a connect-back may take, ns.
pub const CONNECT_TIMEOUT_NS: u64 = 2_000_000_000;
/// How long a client has to send its cookie, ns.
pub const COOKIE_TIMEOUT_NS: u64 = 2_000_000_000;
/// Most clients still connecting or handshaking; a new one evicts the oldest (a flood of
/// half-open connections cannot keep real clients out).
pub const MAX_HANDSHAKING: usize = 8;
/// Most connections accepted and requests read per wake.
pub const MAX_PER_POLL: usize = 64;
/// Most sender and type names kept per client (a client registers about twenty).
pub const MAX_NAMES: usize = 512;

/// System message types.
const SENDER_DESCRIPTION: i32 = -1;
const TYPE_DESCRIPTION: i32 = -2;

/// Our message type IDs: the index in [`TYPES`] (the client's pings and texts are
/// recognised by their names in the client's own table).
const TYPE_POS_QUAT: i32 = 0;
const TYPE_PONG: i32 = 2;
const TYPES: [&str; 4] = [
    "vrpn_Tracker Pos_Quat",
    "vrpn_Base ping_message",
    "vrpn_Base pong_message",
    "vrpn_Base text_message",
];
/// Our sender 0 (every VRPN connection has it; clients skip it as a tracker).
const CONTROL: &str = "VRPN Control";

/// Appends one message: header, payload, zero padding to 8 bytes.
pub fn put_message(out: &mut Vec<u8>, time_ns: i128, sender: i32, kind: i32, payload: &[u8]) {
    let secs = time_ns.div_euclid(1_000_000_000);
    let usecs = time_ns.rem_euclid(1_000_000_000) / 1000;
    out.extend_from_slice(&((HEADER_LEN + payload.len()) as u32).to_be_bytes());
    out.extend_from_slice(&(secs as u32).to_be_bytes());
    out.extend_from_slice(&(usecs as u32).to_be_bytes());
    out.extend_from_slice(&sender.to_be_bytes());
    out.extend_from_slice(&kind.to_be_bytes());
    out.extend_from_slice(&0u32.to_be_bytes());
    out.extend_from_slice(payload);
    out.resize(out.len() + (8 - payload.len() % 8) % 8, 0);
}

/// Appends a sender or type description (`kind` −1 or −2) of `id` = `name`.
fn put_description(out: &mut Vec<u8>, time_ns: i128, kind: i32, id: i32, name: &str) {
    let mut payload = Vec::with_capacity(name.len() + 5);
    payload.extend_from_slice(&((name.len() + 1) as u32).to_be_bytes());
    payload.extend_from_slice(name.as_bytes());
    payload.push(0);
    put_message(out, time_ns, id, kind, &payload);
}

/// The 64-byte `Pos_Quat` payload: sensor 0, position, quaternion `[x, y, z, w]`.
pub fn pos_quat_payload(position: [f64; 3], quaternion_wxyz: [f64; 4]) -> [u8; 64] {
    let mut p = [0u8; 64];
    let [w, x, y, z] = quaternion_wxyz;
    for (k, v) in position.into_iter().chain([x, y, z, w]).enumerate() {
        p[8 + 8 * k..16 + 8 * k].copy_from_slice(&v.to_be_bytes());
    }
    p
}

/// The cookie this server writes.
pub fn cookie() -> [u8; COOKIE_LEN] {
    let mut c = [0u8; COOKIE_LEN];
    c[..16].copy_from_slice(MAGIC);
    c[16] = b' ';
    c[17] = b' ';
    c[18] = b'0';
    c
}

/// Parses a connection request datagram `"<IPv4> <port>\0"`: the address the client
/// listens on.
pub fn parse_request(datagram: &[u8]) -> Option<SocketAddr> {
    let text = datagram.strip_suffix(&[0]).unwrap_or(datagram);
    if text.len() > 199 {
        return None;
    }
    let text = std::str::from_utf8(text).ok()?;
    let mut parts = text.split_ascii_whitespace();
    let ip: std::net::Ipv4Addr = parts.next()?.parse().ok()?;
    let port: u16 = parts.next()?.parse().ok()?;
    if parts.next().is_some() || port < 1024 {
        return None;
    }
    Some(SocketAddr::new(IpAddr::V4(ip), port))
}

enum State {
    /// A connect-back in progress, since `ns`.
    Connecting { socket: socket2::Socket, since: u64 },
    /// Connected; waiting for the peer's cookie since `ns`.
    Cookie { since: u64 },
    /// Exchanging messages.
    Live,
}

struct Client {
    peer: SocketAddr,
    /// The address a UDP request asked to be connected back to (for duplicates).
    requested: Option<SocketAddr>,
    stream: Option<TcpStream>,
    state: State,
    inbox: Vec<u8>,
    outbox: Vec<u8>,
    /// The peer's sender and type names by the peer's IDs.
    senders: Vec<(i32, String)>,
    types: Vec<(i32, String)>,
}

/// Why a client was dropped.
enum Dropped {
    Gone,
    Slow,
    Malformed(String),
}

/// The VRPN server of one `[[outputs]]` entry.
pub struct Server {
    name: String,
    udp: UdpSocket,
    tcp: TcpListener,
    endpoint: String,
    /// (tracker ID in the tracks message, our sender ID, tracker name).
    bodies: Vec<(u32, i32, String)>,
    axes: Axes,
    clients: Vec<Client>,
    counters: OutputCounters,
    complaints: super::Complaints,
    unix_offset_ns: i128,
    frame: Vec<u8>,
}

impl Server {
    /// Binds UDP and TCP on the settings' address and port.
    pub fn bind(name: &str, s: &VrpnSettings, rig: &RigInfo) -> Result<Server, OutputError> {
        let addr = SocketAddr::new(s.address, s.port);
        let err = |what| OutputError::socket(name, what, addr);
        let udp = UdpSocket::bind(addr).map_err(err("bind UDP"))?;
        udp.set_nonblocking(true).map_err(err("configure UDP"))?;
        let tcp = TcpListener::bind(addr).map_err(err("listen on TCP"))?;
        tcp.set_nonblocking(true).map_err(err("configure TCP"))?;
        let bodies = rig
            .bodies
            .iter()
            .enumerate()
            .map(|(i, b)| (b.id, i as i32 + 1, b.name.clone()))
            .collect();
        Ok(Server {
            name: name.to_owned(),
            udp,
            tcp,
            endpoint: format!("tcp+udp {addr}"),
            bodies,
            axes: Axes(s.up_axis),
            clients: Vec::new(),
            counters: OutputCounters::default(),
            complaints: super::Complaints::default(),
            unix_offset_ns: unix_offset_ns(),
            frame: Vec::with_capacity(4096),
        })
    }

    fn greeting(&self, now_ns: u64) -> Vec<u8> {
        let t = self.unix_offset_ns + i128::from(now_ns);
        let mut out = cookie().to_vec();
        put_description(&mut out, t, SENDER_DESCRIPTION, 0, CONTROL);
        for (_, id, name) in &self.bodies {
            put_description(&mut out, t, SENDER_DESCRIPTION, *id, name);
        }
        for (id, name) in TYPES.iter().enumerate() {
            put_description(&mut out, t, TYPE_DESCRIPTION, id as i32, name);
        }
        out
    }

    fn admit(
        &mut self,
        peer: SocketAddr,
        requested: Option<SocketAddr>,
        state: State,
        stream: Option<TcpStream>,
        now_ns: u64,
    ) {
        if !self.has_room() {
            tracing::warn!(output = %self.name, %peer, "VRPN: {MAX_CLIENTS} clients already; refused");
            self.counters.dropped_clients += 1;
            return;
        }
        self.counters.connections += 1;
        let connected = stream.is_some();
        self.clients.push(Client {
            peer,
            requested,
            stream,
            state,
            inbox: Vec::new(),
            outbox: if connected {
                self.greeting(now_ns)
            } else {
                Vec::new()
            },
            senders: Vec::new(),
            types: Vec::new(),
        });
    }

    /// Whether a new client fits: below [`MAX_CLIENTS`], after evicting the oldest
    /// handshaking client if [`MAX_HANDSHAKING`] are.
    fn has_room(&mut self) -> bool {
        let handshaking = |c: &Client| !matches!(c.state, State::Live);
        if self.clients.iter().filter(|c| handshaking(c)).count() >= MAX_HANDSHAKING
            && let Some(i) = self.clients.iter().position(handshaking)
        {
            self.drop_client(
                i,
                Dropped::Malformed("evicted while handshaking (too many)".into()),
            );
        }
        self.clients.len() < MAX_CLIENTS
    }

    fn accept(&mut self, now_ns: u64) {
        for _ in 0..MAX_PER_POLL {
            match self.tcp.accept() {
                Ok((stream, peer)) => {
                    if stream.set_nonblocking(true).is_err() {
                        continue;
                    }
                    let _ = stream.set_nodelay(true);
                    tracing::info!(output = %self.name, %peer, "VRPN client connected (TCP)");
                    self.admit(
                        peer,
                        None,
                        State::Cookie { since: now_ns },
                        Some(stream),
                        now_ns,
                    );
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => {
                    tracing::debug!(output = %self.name, "VRPN accept: {e}");
                    break;
                }
            }
        }
    }

    fn requests(&mut self, now_ns: u64) {
        let mut buf = [0u8; 256];
        for _ in 0..MAX_PER_POLL {
            let (n, from) = match self.udp.recv_from(&mut buf) {
                Ok(r) => r,
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) => {
                    tracing::debug!(output = %self.name, "VRPN UDP: {e}");
                    break;
                }
            };
            let Some(target) = parse_request(&buf[..n]) else {
                self.counters.malformed += 1;
                if self.complaints.should_log() {
                    tracing::warn!(
                        output = %self.name, %from,
                        "VRPN: ignored a datagram that is not a connection request ({n} bytes; {} so far)",
                        self.counters.malformed
                    );
                }
                continue;
            };
            if target.ip() != from.ip() {
                self.counters.malformed += 1;
                if self.complaints.should_log() {
                    tracing::warn!(
                        output = %self.name, %from, %target,
                        "VRPN: refused a request to connect to another host than the sender"
                    );
                }
                continue;
            }
            if self.clients.iter().any(|c| c.requested == Some(target)) {
                continue; // a repeat while connecting or connected
            }
            if !self.has_room() {
                self.counters.dropped_clients += 1;
                continue;
            }
            match connect_nonblocking(target) {
                Ok(socket) => self.admit(
                    target,
                    Some(target),
                    State::Connecting {
                        socket,
                        since: now_ns,
                    },
                    None,
                    now_ns,
                ),
                Err(e) => tracing::debug!(output = %self.name, %target, "VRPN connect-back: {e}"),
            }
        }
    }

    /// Serves one client's socket; `Err` drops it.
    fn serve(&mut self, i: usize, now_ns: u64) -> Result<(), Dropped> {
        if let State::Connecting { socket, since } = &self.clients[i].state {
            match socket.take_error() {
                Ok(Some(_)) | Err(_) => return Err(Dropped::Gone),
                Ok(None) => {}
            }
            if socket.peer_addr().is_err() {
                if now_ns.saturating_sub(*since) > CONNECT_TIMEOUT_NS {
                    return Err(Dropped::Gone);
                }
                return Ok(());
            }
            let State::Connecting { socket, .. } =
                std::mem::replace(&mut self.clients[i].state, State::Cookie { since: now_ns })
            else {
                unreachable!("matched above")
            };
            let stream: TcpStream = socket.into();
            let _ = stream.set_nodelay(true);
            tracing::info!(output = %self.name, peer = %self.clients[i].peer, "VRPN client connected (connect-back)");
            self.clients[i].outbox = self.greeting(now_ns);
            self.clients[i].stream = Some(stream);
        }
        self.read(i, now_ns)?;
        self.flush(i)
    }

    fn read(&mut self, i: usize, now_ns: u64) -> Result<(), Dropped> {
        let c = &mut self.clients[i];
        let Some(stream) = c.stream.as_mut() else {
            return Ok(());
        };
        let mut buf = [0u8; 4096];
        // At end of stream what came before is still parsed (a bad cookie is malformed,
        // not just gone), then the client is dropped.
        let mut eof = false;
        loop {
            match stream.read(&mut buf) {
                Ok(0) => {
                    eof = true;
                    break;
                }
                Ok(n) => {
                    c.inbox.extend_from_slice(&buf[..n]);
                    if c.inbox.len() > MAX_MESSAGE + COOKIE_LEN {
                        // Consumed below message by message; more than one whole message
                        // pending means the loop below could not parse it.
                        break;
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => return Err(Dropped::Gone),
            }
        }
        if let State::Cookie { since } = c.state {
            if c.inbox.len() < COOKIE_LEN {
                if eof {
                    return Err(Dropped::Gone);
                }
                if now_ns.saturating_sub(since) > COOKIE_TIMEOUT_NS {
                    return Err(Dropped::Malformed("no VRPN cookie".into()));
                }
                return Ok(());
            }
            let cookie: Vec<u8> = c.inbox.drain(..COOKIE_LEN).collect();
            if !cookie.starts_with(MAGIC_PREFIX) {
                return Err(Dropped::Malformed(format!(
                    "not a VRPN 07.x cookie: {:?}",
                    String::from_utf8_lossy(&cookie[..16])
                )));
            }
            if cookie[18] != b'0' {
                tracing::debug!(output = %self.name, "VRPN client asked for remote logging; not supported, ignored");
            }
            c.state = State::Live;
        }
        let mut pongs: Vec<i32> = Vec::new();
        let mut used = 0;
        while c.inbox.len() - used >= HEADER_LEN {
            let h = &c.inbox[used..];
            let len = u32::from_be_bytes([h[0], h[1], h[2], h[3]]) as usize;
            if !(HEADER_LEN..=MAX_MESSAGE).contains(&len) {
                return Err(Dropped::Malformed(format!(
                    "a message length of {len} bytes"
                )));
            }
            let padded = HEADER_LEN + (len - HEADER_LEN).div_ceil(8) * 8;
            if c.inbox.len() - used < padded {
                break;
            }
            let sender = i32::from_be_bytes([h[12], h[13], h[14], h[15]]);
            let kind = i32::from_be_bytes([h[16], h[17], h[18], h[19]]);
            let payload = &h[HEADER_LEN..len];
            match kind {
                SENDER_DESCRIPTION | TYPE_DESCRIPTION => {
                    let name = description_name(payload).ok_or_else(|| {
                        Dropped::Malformed("a sender or type description without a name".into())
                    })?;
                    let table = if kind == SENDER_DESCRIPTION {
                        &mut c.senders
                    } else {
                        &mut c.types
                    };
                    if table.len() >= MAX_NAMES {
                        return Err(Dropped::Malformed(format!("more than {MAX_NAMES} names")));
                    }
                    table.retain(|(id, _)| *id != sender);
                    table.push((sender, name));
                }
                k if k >= 0 => {
                    let type_name = c
                        .types
                        .iter()
                        .find(|(id, _)| *id == k)
                        .map(|(_, n)| n.as_str());
                    match type_name {
                        Some("vrpn_Base ping_message") => {
                            let tracker = c
                                .senders
                                .iter()
                                .find(|(id, _)| *id == sender)
                                .map(|(_, n)| n.as_str());
                            if let Some(&(_, ours, _)) = self
                                .bodies
                                .iter()
                                .find(|(_, _, n)| Some(n.as_str()) == tracker)
                            {
                                pongs.push(ours);
                            }
                        }
                        Some("vrpn_Base text_message") if payload.len() > 8 => {
                            let text = String::from_utf8_lossy(&payload[8..]);
                            tracing::debug!(output = %self.name, peer = %c.peer, "VRPN client says: {}", text.trim_end_matches('\0'));
                        }
                        _ => {}
                    }
                }
                _ => {} // UDP and log descriptions: everything goes over TCP
            }
            used += padded;
        }
        c.inbox.drain(..used);
        if eof {
            return Err(Dropped::Gone);
        }
        let t = self.unix_offset_ns + i128::from(now_ns);
        for ours in pongs {
            put_message(&mut c.outbox, t, ours, TYPE_PONG, &[]);
        }
        if c.outbox.len() > MAX_BACKLOG {
            return Err(Dropped::Slow);
        }
        Ok(())
    }

    fn flush(&mut self, i: usize) -> Result<(), Dropped> {
        let c = &mut self.clients[i];
        let Some(stream) = c.stream.as_mut() else {
            return Ok(());
        };
        let mut written = 0;
        while written < c.outbox.len() {
            match stream.write(&c.outbox[written..]) {
                Ok(0) => return Err(Dropped::Gone),
                Ok(n) => written += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => return Err(Dropped::Gone),
            }
        }
        c.outbox.drain(..written);
        Ok(())
    }

    fn drop_client(&mut self, i: usize, why: Dropped) {
        let c = self.clients.swap_remove(i);
        self.counters.dropped_clients += 1;
        match why {
            Dropped::Gone => {
                tracing::info!(output = %self.name, peer = %c.peer, "VRPN client gone")
            }
            Dropped::Slow => {
                tracing::warn!(output = %self.name, peer = %c.peer, "VRPN client dropped: it did not keep up ({MAX_BACKLOG} bytes unsent)")
            }
            Dropped::Malformed(why) => {
                self.counters.malformed += 1;
                tracing::warn!(output = %self.name, peer = %c.peer, "VRPN client dropped: {why}");
            }
        }
    }
}

fn description_name(payload: &[u8]) -> Option<String> {
    let n = u32::from_be_bytes(payload.get(..4)?.try_into().ok()?) as usize;
    let bytes = payload.get(4..4 + n.min(100))?;
    let name = bytes.split(|&b| b == 0).next()?;
    Some(String::from_utf8_lossy(name).into_owned())
}

fn connect_nonblocking(target: SocketAddr) -> std::io::Result<socket2::Socket> {
    let socket = socket2::Socket::new(
        socket2::Domain::for_address(target),
        socket2::Type::STREAM,
        Some(socket2::Protocol::TCP),
    )?;
    socket.set_nonblocking(true)?;
    match socket.connect(&target.into()) {
        Ok(()) => Ok(socket),
        Err(e) if e.raw_os_error() == Some(libc::EINPROGRESS) => Ok(socket),
        Err(e) => Err(e),
    }
}

impl Sink for Server {
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize {
        let live = self
            .clients
            .iter()
            .filter(|c| matches!(c.state, State::Live))
            .count();
        if live == 0 {
            return 0;
        }
        self.frame.clear();
        let t = self.unix_offset_ns + i128::from(msg.stamps.exposure_ns);
        for pose in msg.bodies() {
            if pose.method != POSE_KABSCH && pose.method != POSE_RAYS {
                continue; // no measured pose this frame: VRPN has no "not tracked" report
            }
            let Some(&(_, sender, _)) = self.bodies.iter().find(|(id, _, _)| *id == pose.id) else {
                continue;
            };
            let payload = pos_quat_payload(
                self.axes.point(pose.position),
                self.axes.quaternion(pose.quaternion),
            );
            put_message(&mut self.frame, t, sender, TYPE_POS_QUAT, &payload);
        }
        if self.frame.is_empty() {
            return 0;
        }
        let mut sent = 0;
        let mut i = 0;
        while i < self.clients.len() {
            if !matches!(self.clients[i].state, State::Live) {
                i += 1;
                continue;
            }
            if self.clients[i].outbox.len() + self.frame.len() > MAX_BACKLOG {
                self.counters.send_errors += 1;
                self.drop_client(i, Dropped::Slow);
                continue;
            }
            let frame = std::mem::take(&mut self.frame);
            self.clients[i].outbox.extend_from_slice(&frame);
            self.frame = frame;
            match self.flush(i) {
                Ok(()) => {
                    // Sent when all of it is in the kernel; a backlog is sent later
                    // (and not measured).
                    if self.clients[i].outbox.is_empty() {
                        sent += 1;
                    }
                    i += 1;
                }
                Err(why) => {
                    self.counters.send_errors += 1;
                    self.drop_client(i, why);
                }
            }
        }
        let _ = now_ns;
        if sent > 0 {
            self.counters.frames_sent += 1;
        }
        sent
    }

    fn poll(&mut self, now_ns: u64) {
        self.accept(now_ns);
        self.requests(now_ns);
        let mut i = 0;
        while i < self.clients.len() {
            match self.serve(i, now_ns) {
                Ok(()) => i += 1,
                Err(why) => self.drop_client(i, why),
            }
        }
        self.counters.clients = self.clients.len() as u64;
    }

    fn counters(&self) -> OutputCounters {
        let mut c = self.counters.clone();
        c.clients = self.clients.len() as u64;
        c
    }

    fn endpoint(&self) -> String {
        self.endpoint.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_are_framed_as_vrpn_does() {
        // The bytes of upstream VRPN's Pos_Quat for sender 1, type 4 at 1700000000.25 s.
        let mut out = Vec::new();
        let p = pos_quat_payload([1.0, 2.0, 3.0], [0.5f64.sqrt(), 0.0, 0.0, 0.5f64.sqrt()]);
        put_message(&mut out, 1_700_000_000_250_000_000, 1, 4, &p);
        assert_eq!(out.len(), 88);
        assert_eq!(
            &out[..20],
            &[
                0, 0, 0, 0x58, 0x65, 0x53, 0xf1, 0, 0, 3, 0xd0, 0x90, 0, 0, 0, 1, 0, 0, 0, 4
            ]
        );
        assert_eq!(&out[32..40], &1.0f64.to_be_bytes());
        assert_eq!(&out[80..88], &0.5f64.sqrt().to_be_bytes()); // w last
        let mut d = Vec::new();
        put_description(&mut d, 0, SENDER_DESCRIPTION, 1, "body1");
        assert_eq!(d.len(), 40);
        assert_eq!(u32::from_be_bytes(d[0..4].try_into().unwrap()), 34);
        assert_eq!(&d[24..34], b"\0\0\0\x06body1\0");
        assert_eq!(description_name(&d[24..34]).as_deref(), Some("body1"));
        assert_eq!(&cookie()[..19], b"vrpn: ver. 07.38  0");
    }

    #[test]
    fn connection_requests_parse_strictly() {
        assert_eq!(
            parse_request(b"127.0.0.1 54195\0"),
            Some("127.0.0.1:54195".parse().unwrap())
        );
        for bad in [
            &b"127.0.0.1 80\0"[..],
            b"host 5000\0",
            b"1.2.3.4\0",
            b"",
            b"1.2.3.4 5000 6\0",
            &[0xff; 300],
        ] {
            assert_eq!(parse_request(bad), None, "{bad:?}");
        }
    }
}
