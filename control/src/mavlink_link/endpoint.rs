//! Where MAVLink bytes go: UDP out, UDP in, or a serial port — and the transport that
//! moves them, non-blocking in both directions.
//!
//! The strings follow MAVProxy/pymavlink and the `mavlink` crate:
//!
//! | string | meaning |
//! |---|---|
//! | `udpout:HOST:PORT` | send to the vehicle (or a mavlink-router endpoint) at HOST:PORT from an ephemeral local port; replies come back to that port |
//! | `udpin:HOST:PORT` | listen on HOST:PORT; we reply to the address of the latest datagram received (the vehicle speaks first) |
//! | `serial:PATH:BAUD` | a serial port (telemetry radio, USB CDC, companion UART), 8N1, no flow control |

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

/// Largest UDP payload; one `recv` must never truncate a datagram.
pub(crate) const MAX_DATAGRAM: usize = 65_536;

/// The open socket or port. Reads never block: "nothing yet" is
/// [`io::ErrorKind::WouldBlock`].
pub(crate) enum Transport {
    Udp {
        socket: UdpSocket,
        /// Where frames go: fixed for udpout, the latest sender for udpin.
        peer: Option<SocketAddr>,
        /// Whether `peer` follows the latest sender (udpin).
        learn_peer: bool,
    },
    Serial {
        port: Box<dyn serialport::SerialPort>,
    },
}

impl Transport {
    pub(crate) fn open(endpoint: &Endpoint) -> io::Result<Self> {
        match endpoint {
            Endpoint::UdpOut { remote } => {
                let any: SocketAddr = if remote.is_ipv4() {
                    ([0, 0, 0, 0], 0).into()
                } else {
                    (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
                };
                let socket = UdpSocket::bind(any)?;
                socket.set_nonblocking(true)?;
                Ok(Transport::Udp {
                    socket,
                    peer: Some(*remote),
                    learn_peer: false,
                })
            }
            Endpoint::UdpIn { bind } => {
                let socket = UdpSocket::bind(bind)?;
                socket.set_nonblocking(true)?;
                Ok(Transport::Udp {
                    socket,
                    peer: None,
                    learn_peer: true,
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
                Some(to) => {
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
                None => Ok(false),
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

    /// The address frames go to (UDP only; `None` before a udpin link has heard anyone).
    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        match self {
            Transport::Udp { peer, .. } => *peer,
            Transport::Serial { .. } => None,
        }
    }
}

impl Read for Transport {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Transport::Udp {
                socket,
                peer,
                learn_peer,
            } => loop {
                let (n, from) = socket.recv_from(buf)?;
                if n == 0 {
                    continue; // an empty datagram is not end-of-stream
                }
                if *learn_peer {
                    *peer = Some(from);
                }
                return Ok(n);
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
}
