//! The Grbl 1.1 driver: one serial port, character-counting flow control, status
//! polling, incremental jogs.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::error::GrblError;
use super::status::{GrblLine, GrblStatus, MachineState, parse_line};
use crate::actuator::Actuator;

/// Grbl's real-time command: status report query.
pub const STATUS_QUERY: u8 = b'?';
/// Grbl's real-time command: jog cancel (flushes queued jogs, decelerates to a stop).
pub const JOG_CANCEL: u8 = 0x85;
/// Grbl's real-time command: soft reset (Ctrl-X).
pub const SOFT_RESET: u8 = 0x18;
/// Grbl's serial receive buffer on an ATmega328p (`RX_BUFFER_SIZE`).
pub const GRBL_RX_BUFFER: usize = 128;
/// Grbl's longest line (`LINE_BUFFER_SIZE` 80, including the newline).
pub const GRBL_MAX_LINE: usize = 80;
/// Most lines we keep unanswered (each is ≥ 3 bytes, so 128 bytes hold fewer).
const MAX_PENDING: usize = 48;

/// Settings of [`Grbl`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrblConfig {
    /// Baud rate. Default 115200 (Grbl 1.1's).
    pub baud: u32,
    /// Bytes of Grbl's serial RX buffer we may fill with unanswered lines. Default 128;
    /// 16..=1024 (grblHAL boards have larger buffers).
    pub rx_buffer_bytes: usize,
    /// Longest wait for an `ok`/`error`, a status report or room in the RX buffer, ms.
    /// Default 2000.
    pub response_timeout_ms: u64,
    /// Longest wait for the welcome banner after a reset, ms. Default 3000 (an Arduino
    /// that resets on DTR needs ~2 s for its bootloader).
    pub startup_timeout_ms: u64,
    /// Soft-reset Grbl on open (clean state, known modal settings). Default true.
    pub reset_on_open: bool,
    /// Send `$X` on open if Grbl is in its alarm lock (homing enabled, or an old alarm).
    /// Default true; false makes such an open fail with [`GrblError::Locked`].
    pub unlock_on_open: bool,
    /// Largest jog feed, mm/min. Default 3000.
    pub max_feed_mm_min: f64,
    /// Largest jog along one axis, mm. Default 100.
    pub max_jog_mm: f64,
    /// Interval of status queries while waiting for Idle, ms. Default 50 (Grbl's docs
    /// advise ≤ 5–10 Hz for a DRO; look-and-move wants to notice the stop sooner).
    pub status_interval_ms: u64,
}

impl Default for GrblConfig {
    fn default() -> Self {
        Self {
            baud: 115_200,
            rx_buffer_bytes: GRBL_RX_BUFFER,
            response_timeout_ms: 2000,
            startup_timeout_ms: 3000,
            reset_on_open: true,
            unlock_on_open: true,
            max_feed_mm_min: 3000.0,
            max_jog_mm: 100.0,
            status_interval_ms: 50,
        }
    }
}

impl GrblConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), GrblError> {
        let bad = |field, value: f64, reason| {
            Err(GrblError::Config {
                field,
                value,
                reason,
            })
        };
        if self.baud == 0 {
            return bad("baud", 0.0, "must be > 0");
        }
        if !(16..=1024).contains(&self.rx_buffer_bytes) {
            return bad(
                "rx_buffer_bytes",
                self.rx_buffer_bytes as f64,
                "must be 16..=1024 (128 on classic Grbl)",
            );
        }
        if !(10..=60_000).contains(&self.response_timeout_ms) {
            return bad(
                "response_timeout_ms",
                self.response_timeout_ms as f64,
                "must be 10..=60000",
            );
        }
        if !(10..=60_000).contains(&self.startup_timeout_ms) {
            return bad(
                "startup_timeout_ms",
                self.startup_timeout_ms as f64,
                "must be 10..=60000",
            );
        }
        if !(self.max_feed_mm_min.is_finite() && self.max_feed_mm_min > 0.0) {
            return bad("max_feed_mm_min", self.max_feed_mm_min, "must be > 0");
        }
        if !(self.max_jog_mm.is_finite() && self.max_jog_mm > 0.0 && self.max_jog_mm < 1e5) {
            return bad("max_jog_mm", self.max_jog_mm, "must be in (0, 1e5)");
        }
        if !(1..=1000).contains(&self.status_interval_ms) {
            return bad(
                "status_interval_ms",
                self.status_interval_ms as f64,
                "must be 1..=1000",
            );
        }
        Ok(())
    }
}

/// One incremental move in the machine frame (the robot frame of the registration):
/// `$J=G91 G21 X.. Y.. Z.. F..`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrblJog {
    /// Displacement along the machine's X, Y, Z, m.
    pub delta_m: Vector3<f64>,
    /// Feed along the path, m/s.
    pub feed_m_s: f64,
}

/// Counters of a [`Grbl`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GrblCounters {
    /// Lines written.
    pub lines_sent: u64,
    /// Jog lines written.
    pub jogs_sent: u64,
    /// Jogs that rounded to zero at 1 µm and were not sent.
    pub jogs_skipped: u64,
    /// Jog cancels written.
    pub jog_cancels: u64,
    /// `ok` responses.
    pub oks: u64,
    /// `error:N` responses.
    pub errors: u64,
    /// `ALARM:N` messages.
    pub alarms: u64,
    /// Status reports parsed.
    pub status_reports: u64,
    /// Times a line waited for room in Grbl's RX buffer.
    pub buffer_waits: u64,
}

#[derive(Clone, Copy)]
struct Pending {
    len: usize,
    text: [u8; GRBL_MAX_LINE],
}

/// A Grbl 1.1 controller on a serial port, and an [`Actuator`] of [`GrblJog`]s.
///
/// Flow control is Grbl's "character counting": the byte lengths of the lines not yet
/// answered by `ok`/`error` never exceed [`GrblConfig::rx_buffer_bytes`], so Grbl's RX
/// buffer cannot overflow and no line is lost. Real-time commands (`?`, 0x85, 0x18) are
/// not counted (Grbl picks them off the stream as they arrive).
///
/// After [`Grbl::open`] nothing allocates on the success path: lines are formatted into
/// and parsed from fixed buffers.
pub struct Grbl {
    port: Box<dyn serialport::SerialPort>,
    name: String,
    cfg: GrblConfig,
    rx: [u8; 512],
    rx_len: usize,
    pending: [Pending; MAX_PENDING],
    pending_head: usize,
    pending_count: usize,
    pending_bytes: usize,
    status: Option<GrblStatus>,
    status_seq: u64,
    wco_mm: Option<[f64; 3]>,
    alarm: Option<u8>,
    locked: bool,
    welcomes: u64,
    version: [u8; 16],
    version_len: usize,
    counters: GrblCounters,
}

impl std::fmt::Debug for Grbl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Grbl")
            .field("port", &self.name)
            .field("pending_bytes", &self.pending_bytes)
            .field("status", &self.status)
            .field("alarm", &self.alarm)
            .finish_non_exhaustive()
    }
}

fn timed_out(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl Grbl {
    /// Opens `path` (8N1, no flow control), and unless disabled soft-resets Grbl, waits
    /// for its banner, reads its state and unlocks an alarm lock with `$X`.
    pub fn open(path: &str, cfg: GrblConfig) -> Result<Self, GrblError> {
        cfg.validate()?;
        let port = serialport::new(path, cfg.baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|source| GrblError::Open {
                port: path.to_owned(),
                source,
            })?;
        let mut g = Self {
            port,
            name: path.to_owned(),
            cfg,
            rx: [0; 512],
            rx_len: 0,
            pending: [Pending {
                len: 0,
                text: [0; GRBL_MAX_LINE],
            }; MAX_PENDING],
            pending_head: 0,
            pending_count: 0,
            pending_bytes: 0,
            status: None,
            status_seq: 0,
            wco_mm: None,
            alarm: None,
            locked: false,
            welcomes: 0,
            version: [0; 16],
            version_len: 0,
            counters: GrblCounters::default(),
        };
        // Whatever Grbl sent before we opened (its power-up banner) is stale.
        let _ = g.port.clear(serialport::ClearBuffer::Input);
        if cfg.reset_on_open {
            g.soft_reset()?;
        }
        let st = g.query_status()?;
        if st.state == MachineState::Alarm || g.locked {
            if !cfg.unlock_on_open {
                return Err(GrblError::Locked { port: g.name });
            }
            g.unlock()?;
        }
        Ok(g)
    }

    /// The device path.
    pub fn port_name(&self) -> &str {
        &self.name
    }

    /// The settings.
    pub fn config(&self) -> &GrblConfig {
        &self.cfg
    }

    /// Counters.
    pub fn counters(&self) -> &GrblCounters {
        &self.counters
    }

    /// The latest status report (positions completed from the last `WCO`).
    pub fn status(&self) -> Option<&GrblStatus> {
        self.status.as_ref()
    }

    /// Grbl's version from its banner (e.g. `1.1h`), once seen.
    pub fn version(&self) -> Option<&str> {
        std::str::from_utf8(&self.version[..self.version_len])
            .ok()
            .filter(|s| !s.is_empty())
    }

    /// The last `ALARM:N` code, until an unlock or reset clears it.
    pub fn alarm(&self) -> Option<u8> {
        self.alarm
    }

    /// Bytes of Grbl's RX buffer taken by unanswered lines.
    pub fn pending_bytes(&self) -> usize {
        self.pending_bytes
    }

    /// Lines not yet answered.
    pub fn pending_lines(&self) -> usize {
        self.pending_count
    }

    fn io(&self, doing: &'static str) -> impl FnOnce(io::Error) -> GrblError + '_ {
        move |source| GrblError::Io {
            port: self.name.clone(),
            doing,
            source,
        }
    }

    fn timeout(&self, waiting_for: &'static str, after: Duration) -> GrblError {
        GrblError::Timeout {
            port: self.name.clone(),
            waiting_for,
            after_ms: after.as_millis() as u64,
        }
    }

    fn write_raw(&mut self, bytes: &[u8], doing: &'static str) -> Result<(), GrblError> {
        let r = self.port.write_all(bytes).and_then(|()| self.port.flush());
        r.map_err(self.io(doing))
    }

    /// Reads what arrives within `wait` (zero: what is there now) and handles every
    /// complete line. Returns the first Grbl error among them (the rest stay buffered
    /// and are handled by the next call).
    fn read_and_handle(&mut self, wait: Duration) -> Result<(), GrblError> {
        // Lines already buffered first (a previous call may have stopped at an error).
        self.handle_lines()?;
        if self.port.timeout() != wait {
            self.port.set_timeout(wait).map_err(|e| GrblError::Io {
                port: self.name.clone(),
                doing: "setting the read timeout",
                source: e.into(),
            })?;
        }
        if self.rx_len == self.rx.len() {
            // A "line" longer than the buffer is garbage (wrong baud rate?): drop it.
            self.rx_len = 0;
        }
        let n = match self.port.read(&mut self.rx[self.rx_len..]) {
            Ok(n) => n,
            Err(e) if timed_out(&e) => 0,
            Err(e) => {
                return Err(GrblError::Io {
                    port: self.name.clone(),
                    doing: "reading",
                    source: e,
                });
            }
        };
        self.rx_len += n;
        self.handle_lines()
    }

    fn handle_lines(&mut self) -> Result<(), GrblError> {
        loop {
            let Some(end) = self.rx[..self.rx_len].iter().position(|&b| b == b'\n') else {
                return Ok(());
            };
            let mut line_buf = [0u8; 512];
            let mut len = end;
            line_buf[..len].copy_from_slice(&self.rx[..end]);
            self.rx.copy_within(end + 1..self.rx_len, 0);
            self.rx_len -= end + 1;
            while len > 0 && (line_buf[len - 1] == b'\r' || line_buf[len - 1] == b' ') {
                len -= 1;
            }
            // Grbl sends ASCII; anything else is line noise and skipped.
            let Ok(line) = std::str::from_utf8(&line_buf[..len]) else {
                continue;
            };
            if line.is_empty() {
                continue;
            }
            self.handle_line(line)?;
        }
    }

    fn pop_pending(&mut self) -> Option<Pending> {
        if self.pending_count == 0 {
            return None;
        }
        let p = self.pending[self.pending_head];
        self.pending_head = (self.pending_head + 1) % MAX_PENDING;
        self.pending_count -= 1;
        self.pending_bytes -= p.len;
        Some(p)
    }

    fn clear_pending(&mut self) {
        self.pending_head = 0;
        self.pending_count = 0;
        self.pending_bytes = 0;
    }

    fn handle_line(&mut self, line: &str) -> Result<(), GrblError> {
        match parse_line(line)? {
            GrblLine::Ok => {
                self.counters.oks += 1;
                self.pop_pending();
            }
            GrblLine::Error(code) => {
                self.counters.errors += 1;
                let p = self.pop_pending();
                let sent = p
                    .map(|p| {
                        String::from_utf8_lossy(&p.text[..p.len.saturating_sub(1)]).into_owned()
                    })
                    .unwrap_or_default();
                return Err(GrblError::Rejected {
                    port: self.name.clone(),
                    line: sent,
                    code,
                });
            }
            GrblLine::Alarm(code) => {
                self.counters.alarms += 1;
                self.alarm = Some(code);
                self.locked = true;
                return Err(GrblError::Alarm {
                    port: self.name.clone(),
                    code,
                });
            }
            GrblLine::Status(mut s) => {
                self.counters.status_reports += 1;
                if let Some(wco) = s.wco_mm {
                    self.wco_mm = Some(wco);
                }
                if let Some(wco) = self.wco_mm {
                    match (s.mpos_mm, s.wpos_mm) {
                        (Some(m), None) => {
                            s.wpos_mm = Some([m[0] - wco[0], m[1] - wco[1], m[2] - wco[2]])
                        }
                        (None, Some(w)) => {
                            s.mpos_mm = Some([w[0] + wco[0], w[1] + wco[1], w[2] + wco[2]])
                        }
                        _ => {}
                    }
                }
                if s.state == MachineState::Alarm {
                    self.locked = true;
                }
                self.status = Some(s);
                self.status_seq += 1;
            }
            GrblLine::Welcome(version) => {
                self.welcomes += 1;
                let v = version.as_bytes();
                let n = v.len().min(self.version.len());
                self.version[..n].copy_from_slice(&v[..n]);
                self.version_len = n;
                let pending = self.pending_count;
                self.clear_pending();
                self.wco_mm = None;
                if pending > 0 {
                    return Err(GrblError::UnexpectedReset {
                        port: self.name.clone(),
                        pending,
                    });
                }
            }
            GrblLine::Feedback(msg) => {
                if msg.contains("to unlock") || msg.contains("Reset to continue") {
                    self.locked = true;
                } else if msg.contains("Unlocked") {
                    self.locked = false;
                    self.alarm = None;
                }
            }
            GrblLine::Other(_) => {}
        }
        Ok(())
    }

    /// Handles whatever Grbl has sent, without waiting. Call it every loop tick: it
    /// surfaces `ALARM:N` and `error:N` as soon as they arrive.
    pub fn service(&mut self) -> Result<(), GrblError> {
        self.read_and_handle(Duration::ZERO)
    }

    /// Writes `line` (without newline) when Grbl's RX buffer has room for it, waiting
    /// for `ok`s up to the response timeout.
    pub fn send_line(&mut self, line: &[u8]) -> Result<(), GrblError> {
        let len = line.len() + 1;
        if len > GRBL_MAX_LINE || len > self.cfg.rx_buffer_bytes || line.contains(&b'\n') {
            return Err(GrblError::BadCommand {
                port: self.name.clone(),
                field: "line length",
                value: len as f64,
                reason: "a line must be one line of < 80 bytes",
            });
        }
        let timeout = Duration::from_millis(self.cfg.response_timeout_ms);
        let start = Instant::now();
        let mut waited = false;
        self.service()?;
        while self.pending_bytes + len > self.cfg.rx_buffer_bytes
            || self.pending_count == MAX_PENDING
        {
            waited = true;
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(self.timeout("ok (room in Grbl's RX buffer)", timeout));
            }
            self.read_and_handle(left.min(Duration::from_millis(20)))?;
        }
        if waited {
            self.counters.buffer_waits += 1;
        }
        let mut p = Pending {
            len,
            text: [0; GRBL_MAX_LINE],
        };
        p.text[..line.len()].copy_from_slice(line);
        p.text[line.len()] = b'\n';
        self.write_raw(&p.text[..len], "writing a line")?;
        let slot = (self.pending_head + self.pending_count) % MAX_PENDING;
        self.pending[slot] = p;
        self.pending_count += 1;
        self.pending_bytes += len;
        self.counters.lines_sent += 1;
        Ok(())
    }

    /// Waits until every line sent has been answered.
    pub fn wait_answered(&mut self) -> Result<(), GrblError> {
        let timeout = Duration::from_millis(self.cfg.response_timeout_ms);
        let start = Instant::now();
        while self.pending_count > 0 {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(self.timeout("ok", timeout));
            }
            self.read_and_handle(left.min(Duration::from_millis(20)))?;
        }
        Ok(())
    }

    /// Sends `line` and waits for its `ok` (or error).
    pub fn command(&mut self, line: &str) -> Result<(), GrblError> {
        self.send_line(line.as_bytes())?;
        self.wait_answered()
    }

    /// Sends `?` and waits for the status report it brings.
    pub fn query_status(&mut self) -> Result<GrblStatus, GrblError> {
        let timeout = Duration::from_millis(self.cfg.response_timeout_ms);
        let start = Instant::now();
        let seq = self.status_seq;
        self.write_raw(&[STATUS_QUERY], "writing a status query")?;
        loop {
            if self.status_seq != seq
                && let Some(s) = self.status
            {
                return Ok(s);
            }
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(self.timeout("status report", timeout));
            }
            self.read_and_handle(left.min(Duration::from_millis(20)))?;
        }
    }

    /// Soft reset (0x18): Grbl stops at once, forgets queued lines and sends its banner.
    /// Waits for the banner.
    pub fn soft_reset(&mut self) -> Result<(), GrblError> {
        let timeout = Duration::from_millis(self.cfg.startup_timeout_ms);
        let start = Instant::now();
        let welcomes = self.welcomes;
        self.clear_pending();
        self.rx_len = 0;
        self.write_raw(&[SOFT_RESET], "writing a soft reset")?;
        self.alarm = None;
        self.locked = false;
        while self.welcomes == welcomes {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(self.timeout("welcome banner after a reset", timeout));
            }
            match self.read_and_handle(left.min(Duration::from_millis(20))) {
                // Answers to lines from before the reset, and alarms it reports (e.g.
                // ALARM:3, reset while moving), are not errors of the reset.
                Ok(()) | Err(GrblError::Rejected { .. }) | Err(GrblError::Alarm { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        // The lock message (if any) follows the banner within a few ms.
        self.read_and_handle(Duration::from_millis(20))
    }

    /// `$X`: leaves the alarm lock.
    pub fn unlock(&mut self) -> Result<(), GrblError> {
        self.command("$X")?;
        self.alarm = None;
        self.locked = false;
        Ok(())
    }

    /// The error for a machine in its Alarm state: the alarm's code if one was reported,
    /// else the lock.
    pub fn alarm_error(&self) -> GrblError {
        match self.alarm {
            Some(code) => GrblError::Alarm {
                port: self.name.clone(),
                code,
            },
            None => GrblError::Locked {
                port: self.name.clone(),
            },
        }
    }

    /// Jog cancel (0x85): Grbl decelerates to a stop and drops the queued jogs.
    pub fn cancel_jog(&mut self) -> Result<(), GrblError> {
        self.write_raw(&[JOG_CANCEL], "writing a jog cancel")?;
        self.counters.jog_cancels += 1;
        Ok(())
    }

    /// Formats and sends one jog; `Ok(false)` if it rounds to zero and was not sent.
    /// Refuses non-finite or oversized jogs and feeds, and jogs while in alarm.
    pub fn jog(&mut self, jog: &GrblJog) -> Result<bool, GrblError> {
        let refuse = |field, value: f64, reason| {
            Err(GrblError::BadCommand {
                port: self.name.clone(),
                field,
                value,
                reason,
            })
        };
        let feed = jog.feed_m_s * 60_000.0;
        if !feed.is_finite() || feed <= 0.0 {
            return refuse("feed_m_s", jog.feed_m_s, "must be finite and > 0");
        }
        if feed > self.cfg.max_feed_mm_min {
            return refuse("feed_m_s", jog.feed_m_s, "above GrblConfig.max_feed_mm_min");
        }
        const AXES: [&str; 3] = ["delta_m.x", "delta_m.y", "delta_m.z"];
        for (i, d) in jog.delta_m.iter().enumerate() {
            if !d.is_finite() {
                return refuse(AXES[i], *d, "must be finite");
            }
            if d.abs() * 1000.0 > self.cfg.max_jog_mm {
                return refuse(AXES[i], *d, "above GrblConfig.max_jog_mm");
            }
        }
        self.service()?;
        if self.locked {
            return Err(GrblError::Locked {
                port: self.name.clone(),
            });
        }
        // mm with 3 decimals (Grbl's resolution); axes that round to zero are left out.
        let mut buf = [0u8; GRBL_MAX_LINE];
        let mut cur = io::Cursor::new(&mut buf[..]);
        let mut any = false;
        let fmt = (|| -> io::Result<()> {
            cur.write_all(b"$J=G91 G21")?;
            for (i, name) in ["X", "Y", "Z"].iter().enumerate() {
                let mm = (jog.delta_m[i] * 1000.0 * 1000.0).round() / 1000.0;
                if mm != 0.0 {
                    write!(cur, " {name}{mm:.3}")?;
                    any = true;
                }
            }
            write!(cur, " F{:.0}", feed.max(1.0))
        })();
        fmt.map_err(self.io("formatting a jog"))?;
        if !any {
            self.counters.jogs_skipped += 1;
            return Ok(false);
        }
        let n = cur.position() as usize;
        self.send_line(&buf[..n])?;
        self.counters.jogs_sent += 1;
        Ok(true)
    }

    /// Waits until every line is answered, then polls status every
    /// [`GrblConfig::status_interval_ms`] until Grbl is Idle, or `timeout` passes. The
    /// look-and-move wait.
    ///
    /// Only reports asked for after the last `ok` count: Grbl answers `?` at once, so a
    /// report asked for while a jog line still waits in its RX buffer says Idle.
    pub fn wait_idle(&mut self, timeout: Duration) -> Result<GrblStatus, GrblError> {
        let start = Instant::now();
        let interval = Duration::from_millis(self.cfg.status_interval_ms);
        self.wait_answered()?;
        loop {
            let st = self.query_status()?;
            if st.state == MachineState::Alarm {
                return Err(self.alarm_error());
            }
            if st.state == MachineState::Idle {
                return Ok(st);
            }
            if start.elapsed() >= timeout {
                return Err(self.timeout("Idle", timeout));
            }
            let until = Instant::now() + interval;
            while Instant::now() < until {
                self.read_and_handle(until.saturating_duration_since(Instant::now()))?;
            }
        }
    }
}

impl Actuator for Grbl {
    type Command = GrblJog;
    type Error = GrblError;

    /// Sends one jog (see [`Grbl::jog`]); a jog that rounds to zero sends nothing.
    fn send(&mut self, command: &GrblJog) -> Result<(), GrblError> {
        self.jog(command).map(|_| ())
    }
}
