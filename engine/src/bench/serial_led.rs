//! A real LED for `ocellus bench latency --led serial:PORT:LINE`: switched by a serial
//! port's DTR or RTS modem-control line (`TIOCMBIS` / `TIOCMBIC` through the `serialport`
//! crate), placed in front of a camera. Every switch is stamped on CLOCK_MONOTONIC
//! before and after the system call; the onset is their midpoint and its uncertainty
//! half their difference (docs/LATENCY.md, "A real LED" has the wiring).
//!
//! The port is opened exclusively, the line is cleared at once (Linux raises DTR and RTS
//! on open) and again when the LED is dropped, so the light is off outside a pulse.

use std::path::{Path, PathBuf};

use serialport::SerialPort;

/// The modem-control line that drives the LED.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SerialLine {
    /// Data Terminal Ready.
    Dtr,
    /// Request To Send.
    Rts,
}

impl SerialLine {
    /// `dtr` or `rts`.
    pub fn name(self) -> &'static str {
        match self {
            SerialLine::Dtr => "dtr",
            SerialLine::Rts => "rts",
        }
    }
}

/// `serial:/dev/ttyUSB0:dtr` → the port and the line.
pub fn parse_spec(spec: &str) -> Result<(PathBuf, SerialLine), String> {
    let rest = spec
        .strip_prefix("serial:")
        .ok_or_else(|| format!("{spec:?}: an LED is `serial:PORT:dtr` or `serial:PORT:rts`"))?;
    let (port, line) = rest
        .rsplit_once(':')
        .ok_or_else(|| format!("{spec:?}: name the line: `serial:{rest}:dtr` or `:rts`"))?;
    let line = match line {
        "dtr" | "DTR" => SerialLine::Dtr,
        "rts" | "RTS" => SerialLine::Rts,
        other => return Err(format!("{spec:?}: line {other:?} is neither dtr nor rts")),
    };
    if port.is_empty() {
        return Err(format!("{spec:?}: no port"));
    }
    Ok((PathBuf::from(port), line))
}

/// Errors of the serial LED; each names the port and the line.
#[derive(Debug, thiserror::Error)]
pub enum SerialLedError {
    /// The port could not be opened as a serial port.
    #[error("LED on {port} ({line}): cannot open it as a serial port: {reason}")]
    Open {
        /// The port.
        port: PathBuf,
        /// The line.
        line: &'static str,
        /// Why.
        reason: String,
    },
    /// The line could not be switched.
    #[error(
        "LED on {port} ({line}): cannot switch the line {state}: {reason} (a pseudo-terminal \
         or an adapter without modem-control lines cannot drive an LED)"
    )]
    Switch {
        /// The port.
        port: PathBuf,
        /// The line.
        line: &'static str,
        /// `on` or `off`.
        state: &'static str,
        /// Why.
        reason: String,
    },
}

/// When a switch happened: CLOCK_MONOTONIC ns just before and just after the system call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SwitchStamp {
    /// Before the call.
    pub before_ns: u64,
    /// After it returned.
    pub after_ns: u64,
}

impl SwitchStamp {
    /// The switch's time: the midpoint.
    pub fn at_ns(&self) -> u64 {
        self.before_ns + (self.after_ns.saturating_sub(self.before_ns)) / 2
    }

    /// How far the true switch may be from [`SwitchStamp::at_ns`], ns.
    pub fn uncertainty_ns(&self) -> u64 {
        self.after_ns.saturating_sub(self.before_ns).div_ceil(2)
    }
}

/// Stamps `switch` (the system call that changes the light) on CLOCK_MONOTONIC.
pub fn stamped<E>(switch: impl FnOnce() -> Result<(), E>) -> Result<SwitchStamp, E> {
    let before_ns = ocellus_clock::monotonic_ns();
    switch()?;
    let after_ns = ocellus_clock::monotonic_ns();
    Ok(SwitchStamp {
        before_ns,
        after_ns,
    })
}

/// An LED on a serial port's modem-control line.
pub struct SerialLed {
    port: Box<dyn SerialPort>,
    path: PathBuf,
    line: SerialLine,
    on: bool,
}

impl std::fmt::Debug for SerialLed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialLed")
            .field("port", &self.path)
            .field("line", &self.line)
            .field("on", &self.on)
            .finish()
    }
}

impl SerialLed {
    /// Opens `path` (exclusively) and switches the LED off.
    pub fn open(path: &Path, line: SerialLine) -> Result<Self, SerialLedError> {
        let port = serialport::new(path.to_string_lossy(), 9600)
            .open()
            .map_err(|e| SerialLedError::Open {
                port: path.to_owned(),
                line: line.name(),
                reason: e.to_string(),
            })?;
        let mut led = SerialLed {
            port,
            path: path.to_owned(),
            line,
            on: true,
        };
        led.set(false)?;
        Ok(led)
    }

    /// Switches the LED on or off; returns when the call was made.
    pub fn set(&mut self, on: bool) -> Result<SwitchStamp, SerialLedError> {
        let (port, line) = (&mut self.port, self.line);
        let stamp = stamped(|| match line {
            SerialLine::Dtr => port.write_data_terminal_ready(on),
            SerialLine::Rts => port.write_request_to_send(on),
        })
        .map_err(|e| SerialLedError::Switch {
            port: self.path.clone(),
            line: self.line.name(),
            state: if on { "on" } else { "off" },
            reason: e.to_string(),
        })?;
        self.on = on;
        Ok(stamp)
    }

    /// Whether it is on.
    pub fn is_on(&self) -> bool {
        self.on
    }

    /// The DSR input (with DTR looped back to DSR: the line's real level).
    pub fn dsr(&mut self) -> Result<bool, SerialLedError> {
        self.port
            .read_data_set_ready()
            .map_err(|e| SerialLedError::Switch {
                port: self.path.clone(),
                line: "dsr",
                state: "read",
                reason: e.to_string(),
            })
    }
}

impl Drop for SerialLed {
    fn drop(&mut self) {
        if self.on {
            let _ = self.set(false);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse_spec("serial:/dev/ttyUSB0:dtr").unwrap(),
            (PathBuf::from("/dev/ttyUSB0"), SerialLine::Dtr)
        );
        assert_eq!(
            parse_spec("serial:/dev/ttyS0:RTS").unwrap().1,
            SerialLine::Rts
        );
        for (bad, says) in [
            ("/dev/ttyUSB0", "serial:PORT:dtr"),
            ("serial:/dev/ttyUSB0", "name the line"),
            ("serial:/dev/ttyUSB0:cts", "neither dtr nor rts"),
            ("serial::dtr", "no port"),
        ] {
            let e = parse_spec(bad).unwrap_err();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn what_is_not_a_serial_port_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("not-a-port");
        std::fs::write(&file, b"").unwrap();
        for path in [
            file.clone(),
            dir.path().join("missing"),
            PathBuf::from("/dev/null"),
        ] {
            let e = SerialLed::open(&path, SerialLine::Dtr).unwrap_err();
            let text = e.to_string();
            assert!(
                text.contains(&path.display().to_string()) && text.contains("(dtr)"),
                "{text}"
            );
            assert!(matches!(e, SerialLedError::Open { .. }), "{text}");
        }
        // Nothing was written into the regular file.
        assert_eq!(std::fs::read(&file).unwrap(), b"");
    }

    #[test]
    fn a_pseudo_terminal_opens_but_has_no_line_to_drive() {
        // A pty is a tty (the open succeeds) without modem-control lines: the switch is
        // refused with the port, the line and why, not silently "done".
        let (_master, slave) = serialport::TTYPort::pair().unwrap();
        let path = PathBuf::from(slave.name().unwrap());
        drop(slave);
        match SerialLed::open(&path, SerialLine::Rts) {
            Err(e @ SerialLedError::Switch { .. }) => {
                let text = e.to_string();
                assert!(text.contains(&path.display().to_string()), "{text}");
                assert!(text.contains("(rts)") && text.contains("off"), "{text}");
            }
            // Some kernels accept modem ioctls on ptys: then the line must follow.
            Ok(mut led) => {
                assert!(!led.is_on());
                led.set(true).unwrap();
                assert!(led.is_on());
            }
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn a_switch_is_stamped_at_the_midpoint_of_the_call() {
        let s = stamped(|| {
            std::thread::sleep(std::time::Duration::from_millis(4));
            Ok::<(), ()>(())
        })
        .unwrap();
        assert!(s.after_ns - s.before_ns >= 4_000_000);
        assert_eq!(s.at_ns(), s.before_ns + (s.after_ns - s.before_ns) / 2);
        assert!(s.uncertainty_ns() >= 2_000_000);
        assert!(stamped(|| Err::<(), _>("refused")).is_err());
        let fixed = SwitchStamp {
            before_ns: 100,
            after_ns: 105,
        };
        assert_eq!((fixed.at_ns(), fixed.uncertainty_ns()), (102, 3));
    }

    /// On real hardware: an LED (with its resistor) on the DTR line of the port named by
    /// `OCELLUS_LED_PORT` (e.g. `/dev/ttyUSB0`); it blinks 5 times. With DTR looped back
    /// to DSR (pins 4 and 6 of a DE-9; on a USB-UART board, DTR to DSR) and
    /// `OCELLUS_LED_LOOPBACK=1`, the line's level is read back after every switch. Run with
    /// `OCELLUS_LED_PORT=/dev/ttyUSB0 cargo test -p ocellus-engine a_real_led -- --ignored`
    /// and watch the LED (docs/LATENCY.md, "A real LED").
    #[test]
    #[ignore = "needs a serial port with an LED on DTR (OCELLUS_LED_PORT)"]
    fn a_real_led_on_dtr_blinks() {
        let port = std::env::var("OCELLUS_LED_PORT").expect("set OCELLUS_LED_PORT");
        let loopback = std::env::var("OCELLUS_LED_LOOPBACK").is_ok_and(|v| v == "1");
        let mut led = SerialLed::open(Path::new(&port), SerialLine::Dtr).unwrap();
        for _ in 0..5 {
            let on = led.set(true).unwrap();
            assert!(on.uncertainty_ns() < 1_000_000, "{on:?}");
            std::thread::sleep(std::time::Duration::from_millis(300));
            if loopback {
                assert!(led.dsr().unwrap(), "DSR does not follow DTR on");
            }
            led.set(false).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(300));
            if loopback {
                assert!(!led.dsr().unwrap(), "DSR does not follow DTR off");
            }
        }
    }
}
