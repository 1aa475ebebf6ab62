//! Where MAVLink bytes go: UDP out, UDP in, or a serial port — and the transport that
//! moves them, non-blocking in both directions.
//!
//! The strings follow MAVProxy/pymavlink and the `mavlink` crate:
//!
//! | string | meaning |
//! |---|---|
//! | `udpout:HOST:PORT` | send to the vehicle (or a mavlink-router endpoint) at HOST:PORT from an ephemeral local port (on loopback when HOST is); only datagrams from HOST:PORT are read |
//! | `udpin:HOST:PORT` | listen on HOST:PORT; the peer is the configured one ([`Peer::Only`]), or the first sender whose frame comes from the target system ([`Peer::FirstFrom`]), kept for the life of the link |
//! | `serial:PATH:BAUD` | a serial port (telemetry radio, USB CDC, companion UART), 8N1, no flow control |
//!
//! Datagrams from anyone but the peer are dropped unread and counted
//! ([`LinkCounters::foreign_datagrams`](super::LinkCounters)): another host or user cannot
//! take a link over by sending to its port.

use std::fmt;
use std::io::{self, Read};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::str::FromStr;
use std::time::Duration;

use super::error::MavlinkError;

/// A parsed MAVLink endpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpout:HOST:PORT`: we send to `remote`.
    UdpOut {
        /// The vehicle's (or router's) address.
        remote: SocketAddr,
    },
    /// `udpin:HOST:PORT`: we listen on `bind` and reply to the latest sender.
    UdpIn {
        /// The local address to listen on (`0.0.0.0:14550`, or port 0 for any free port).
        bind: SocketAddr,
    },
    /// `serial:PATH:BAUD`.
    Serial {
        /// Device path, e.g. `/dev/ttyACM0`.
        path: String,
        /// Baud rate, e.g. 57600 (SiK radios) or 921600 (companion UARTs).
        baud: u32,
    },
}

impl FromStr for Endpoint {
    type Err = MavlinkError;

    fn from_str(s: &str) -> Result<Self, MavlinkError> {
        let bad = |reason: &str| MavlinkError::Endpoint {
            given: s.to_owned(),
            reason: reason.to_owned(),
        };
        let (kind, rest) = s.split_once(':').ok_or_else(|| bad("no `kind:` prefix"))?;
        match kind {
            "udpout" | "udpin" => {
                let addr = rest
                    .to_socket_addrs()
                    .map_err(|e| bad(&format!("cannot resolve {rest:?}: {e}")))?
                    .next()
                    .ok_or_else(|| bad(&format!("{rest:?} resolves to no address")))?;
                if kind == "udpout" {
                    if addr.port() == 0 {
                        return Err(bad("udpout needs a port other than 0"));
                    }
                    Ok(Endpoint::UdpOut { remote: addr })
                } else {
                    Ok(Endpoint::UdpIn { bind: addr })
                }
            }
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| bad("serial needs PATH:BAUD"))?;
                if path.is_empty() {
                    return Err(bad("empty serial device path"));
                }
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| bad(&format!("baud {baud:?} is not a positive integer")))?;
                if baud == 0 {
                    return Err(bad("baud must be > 0"));
                }
                Ok(Endpoint::Serial {
                    path: path.to_owned(),
                    baud,
                })
            }
            other => Err(bad(&format!(
                "unknown kind {other:?} (udpout, udpin or serial)"
            ))),
        }
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Endpoint::UdpOut { remote } => write!(f, "udpout:{remote}"),
            Endpoint::UdpIn { bind } => write!(f, "udpin:{bind}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

/// Whom a UDP link talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    /// This address only (a udpout link's remote; a udpin link's configured peer).
    Only(SocketAddr),
    /// udpin without a configured peer: the first sender whose first frame carries this
    /// system id (0: any), then that address only.
    FirstFrom(u8),
}

/// The sender's system id of the MAVLink frame starting `datagram` (v2 `0xFD`, v1 `0xFE`).
fn frame_system_id(datagram: &[u8]) -> Option<u8> {
    match datagram {
        [0xFD, _, _, _, _, sys, ..] => Some(*sys),
        [0xFE, _, _, sys, ..] => Some(*sys),
        _ => None,
    }
}

/// Largest UDP payload; one `recv` must never truncate a datagram.
pub(crate) const MAX_DATAGRAM: usize = 65_536;

/// The open socket or port. Reads never block: "nothing yet" is
/// [`io::ErrorKind::WouldBlock`].
pub(crate) enum Transport {
    Udp {
        socket: UdpSocket,
        /// Whom we talk to; `Peer::Only` once known.
        peer: Peer,
        /// Datagrams dropped because they came from someone else.
        foreign: u64,
    },
    Serial {
        port: Box<dyn serialport::SerialPort>,
    },
}

impl Transport {
    /// Opens `endpoint`. A udpin link talks to `peer` if given, else to the first sender
    /// of a frame from `target_system`; a udpout link to its remote only (`peer`, if given,
    /// must be that remote).
    pub(crate) fn open(
        endpoint: &Endpoint,
        peer: Option<SocketAddr>,
        target_system: u8,
    ) -> io::Result<Self> {
        match endpoint {
            Endpoint::UdpOut { remote } => {
                if peer.is_some_and(|p| p != *remote) {
                    return Err(io::Error::new(
                        io::ErrorKind::InvalidInput,
                        format!("a udpout link's peer is its remote {remote}, not {peer:?}"),
                    ));
                }
                // A loopback remote answers to a loopback address: nothing on the network
                // can reach the socket.
                let local: SocketAddr = match (remote.is_ipv4(), remote.ip().is_loopback()) {
                    (true, true) => ([127, 0, 0, 1], 0).into(),
                    (true, false) => ([0, 0, 0, 0], 0).into(),
                    (false, true) => (std::net::Ipv6Addr::LOCALHOST, 0).into(),
                    (false, false) => (std::net::Ipv6Addr::UNSPECIFIED, 0).into(),
                };
                let socket = UdpSocket::bind(local)?;
                socket.set_nonblocking(true)?;
                Ok(Transport::Udp {
                    socket,
                    peer: Peer::Only(*remote),
                    foreign: 0,
                })
            }
            Endpoint::UdpIn { bind } => {
                let socket = UdpSocket::bind(bind)?;
                socket.set_nonblocking(true)?;
                Ok(Transport::Udp {
                    socket,
                    peer: peer.map_or(Peer::FirstFrom(target_system), Peer::Only),
                    foreign: 0,
                })
            }
            Endpoint::Serial { path, baud } => {
                let port = serialport::new(path, *baud)
                    .data_bits(serialport::DataBits::Eight)
                    .parity(serialport::Parity::None)
                    .stop_bits(serialport::StopBits::One)
                    .flow_control(serialport::FlowControl::None)
                    // Zero: a read returns at once when nothing is waiting.
                    .timeout(Duration::ZERO)
                    .open()
                    .map_err(io::Error::from)?;
                Ok(Transport::Serial { port })
            }
        }
    }

    /// Writes one whole frame. `Ok(false)`: no peer to send to yet (udpin).
    pub(crate) fn send(&mut self, frame: &[u8]) -> io::Result<bool> {
        match self {
            Transport::Udp { socket, peer, .. } => match peer {
                Peer::Only(to) => {
                    let n = socket.send_to(frame, *to)?;
                    if n == frame.len() {
                        Ok(true)
                    } else {
                        Err(io::Error::new(
                            io::ErrorKind::WriteZero,
                            "datagram truncated",
                        ))
                    }
                }
                Peer::FirstFrom(_) => Ok(false),
            },
            Transport::Serial { port } => {
                let mut rest = frame;
                // A zero read timeout is also the write timeout: give the UART a
                // bounded moment (one frame at 57600 baud is ~50 ms at most).
                port.set_timeout(Duration::from_millis(100))
                    .map_err(io::Error::from)?;
                let r = (|| {
                    while !rest.is_empty() {
                        match io::Write::write(port, rest) {
                            Ok(0) => {
                                return Err(io::Error::new(
                                    io::ErrorKind::WriteZero,
                                    "serial port accepted no bytes",
                                ));
                            }
                            Ok(n) => rest = &rest[n..],
                            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                            Err(e) => return Err(e),
                        }
                    }
                    Ok(true)
                })();
                port.set_timeout(Duration::ZERO).map_err(io::Error::from)?;
                r
            }
        }
    }

    /// The local socket address (UDP only).
    pub(crate) fn local_addr(&self) -> Option<SocketAddr> {
        match self {
            Transport::Udp { socket, .. } => socket.local_addr().ok(),
            Transport::Serial { .. } => None,
        }
    }

    /// The address frames go to (UDP only; `None` before a udpin link has heard its peer).
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        match self {
            Transport::Udp {
                peer: Peer::Only(p),
                ..
            } => Some(*p),
            _ => None,
        }
    }

    /// Datagrams dropped because they came from someone other than the peer.
    pub(crate) fn foreign(&self) -> u64 {
        match self {
            Transport::Udp { foreign, .. } => *foreign,
            Transport::Serial { .. } => 0,
        }
    }
}

impl Read for Transport {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Transport::Udp {
                socket,
                peer,
                foreign,
            } => loop {
                let (n, from) = socket.recv_from(buf)?;
                if n == 0 {
                    continue; // an empty datagram is not end-of-stream
                }
                match *peer {
                    Peer::Only(p) if p == from => return Ok(n),
                    Peer::FirstFrom(sys)
                        if frame_system_id(&buf[..n]).is_some_and(|s| sys == 0 || s == sys) =>
                    {
                        *peer = Peer::Only(from);
                        return Ok(n);
                    }
                    _ => *foreign += 1,
                }
            },
            Transport::Serial { port } => match port.read(buf) {
                Ok(0) => Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "serial port closed",
                )),
                Ok(n) => Ok(n),
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {
                    Err(io::ErrorKind::WouldBlock.into())
                }
                Err(e) => Err(e),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_kinds() {
        assert_eq!(
            "udpout:127.0.0.1:14580".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut {
                remote: "127.0.0.1:14580".parse().unwrap()
            }
        );
        assert_eq!(
            "udpin:0.0.0.0:14550".parse::<Endpoint>().unwrap(),
            Endpoint::UdpIn {
                bind: "0.0.0.0:14550".parse().unwrap()
            }
        );
        assert_eq!(
            "serial:/dev/ttyACM0:921600".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
        let e = "serial:/dev/ttyACM0:fast".parse::<Endpoint>().unwrap_err();
        assert!(e.to_string().contains("\"fast\""), "{e}");
        let e = "tcp:1.2.3.4:5".parse::<Endpoint>().unwrap_err();
        assert!(e.to_string().contains("\"tcp\""), "{e}");
        assert!("udpout:127.0.0.1:0".parse::<Endpoint>().is_err());
        assert!("udpin:no-port".parse::<Endpoint>().is_err());
        let ep = "udpout:127.0.0.1:14580".parse::<Endpoint>().unwrap();
        assert_eq!(ep.to_string(), "udpout:127.0.0.1:14580");
    }

    fn heartbeat_from(sys: u8) -> Vec<u8> {
        // A MAVLink 2 header is enough for the peer check (the reader checks the rest).
        vec![0xFD, 9, 0, 0, 0, sys, 1, 0, 0, 0]
    }

    fn read_all(t: &mut Transport) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut buf = [0u8; 64];
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(n) = t.read(&mut buf) {
            out.push(buf[..n].to_vec());
        }
        out
    }

    #[test]
    fn udpout_reads_only_its_remote_and_binds_loopback() {
        let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
        let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
        let ep = Endpoint::UdpOut {
            remote: vehicle.local_addr().unwrap(),
        };
        let mut t = Transport::open(&ep, None, 1).unwrap();
        let local = t.local_addr().unwrap();
        assert!(local.ip().is_loopback(), "{local}");
        intruder.send_to(&heartbeat_from(1), local).unwrap();
        vehicle.send_to(&heartbeat_from(1), local).unwrap();
        assert_eq!(read_all(&mut t).len(), 1);
        assert_eq!(t.foreign(), 1);
        assert_eq!(t.peer(), Some(vehicle.local_addr().unwrap()));
        let other = "127.0.0.1:9".parse().unwrap();
        assert!(Transport::open(&ep, Some(other), 1).is_err());
    }

    #[test]
    fn udpin_locks_onto_the_first_sender_of_the_target_system() {
        let ep = Endpoint::UdpIn {
            bind: "127.0.0.1:0".parse().unwrap(),
        };
        let mut t = Transport::open(&ep, None, 1).unwrap();
        let local = t.local_addr().unwrap();
        assert!(!t.send(b"x").unwrap(), "no peer yet: nothing sent");
        let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
        let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
        intruder.send_to(&heartbeat_from(7), local).unwrap(); // another system: ignored
        intruder.send_to(b"garbage", local).unwrap();
        vehicle.send_to(&heartbeat_from(1), local).unwrap(); // the vehicle: locks
        intruder.send_to(&heartbeat_from(1), local).unwrap(); // too late: ignored
        assert_eq!(read_all(&mut t).len(), 1);
        assert_eq!(t.foreign(), 3);
        assert_eq!(t.peer(), Some(vehicle.local_addr().unwrap()));
    }

    #[test]
    fn udpin_with_a_configured_peer_ignores_everyone_else() {
        let vehicle = UdpSocket::bind("127.0.0.1:0").unwrap();
        let intruder = UdpSocket::bind("127.0.0.1:0").unwrap();
        let ep = Endpoint::UdpIn {
            bind: "127.0.0.1:0".parse().unwrap(),
        };
        let mut t = Transport::open(&ep, Some(vehicle.local_addr().unwrap()), 1).unwrap();
        let local = t.local_addr().unwrap();
        assert!(
            t.send(b"to the vehicle").unwrap(),
            "the peer is known from the start"
        );
        let mut buf = [0u8; 64];
        vehicle
            .set_read_timeout(Some(Duration::from_secs(2)))
            .unwrap();
        assert_eq!(vehicle.recv(&mut buf).unwrap(), 14);
        intruder.send_to(&heartbeat_from(1), local).unwrap();
        vehicle.send_to(&heartbeat_from(1), local).unwrap();
        assert_eq!(read_all(&mut t).len(), 1);
        assert_eq!(t.foreign(), 1);
    }
}
