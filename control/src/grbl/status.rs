//! Parsing what Grbl 1.1 sends: response lines (`ok`, `error:N`), push messages
//! (`ALARM:N`, the welcome banner, `[MSG:…]`) and real-time status reports
//! (`<Idle|MPos:0.000,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>`).
//!
//! Pure and allocation-free: every parser borrows the line.

use super::error::GrblError;

/// Grbl's machine state (the first field of a status report).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MachineState {
    /// Idle: ready for the next command.
    Idle,
    /// Running a G-code motion.
    Run,
    /// Feed hold; `Hold:0` complete, `Hold:1` still decelerating.
    Hold(u8),
    /// Executing a `$J=` jog.
    Jog,
    /// Alarm: G-code locked out until `$X` or a reset.
    Alarm,
    /// Safety door (`Door:0..3`).
    Door(u8),
    /// Check mode (`$C`).
    Check,
    /// Homing cycle.
    Home,
    /// Sleep mode.
    Sleep,
}

impl MachineState {
    /// Parses `Idle`, `Hold:0`, `Door:2`, ….
    pub fn parse(s: &str) -> Option<Self> {
        let (name, sub) = match s.split_once(':') {
            Some((n, d)) => (n, Some(d.parse::<u8>().ok()?)),
            None => (s, None),
        };
        Some(match (name, sub) {
            ("Idle", None) => Self::Idle,
            ("Run", None) => Self::Run,
            ("Hold", s) => Self::Hold(s.unwrap_or(0)),
            ("Jog", None) => Self::Jog,
            ("Alarm", None) => Self::Alarm,
            ("Door", s) => Self::Door(s.unwrap_or(0)),
            ("Check", None) => Self::Check,
            ("Home", None) => Self::Home,
            ("Sleep", None) => Self::Sleep,
            _ => return None,
        })
    }

    /// Whether motion is in progress or pending (anything but Idle, Alarm, Check, Sleep,
    /// and a completed hold).
    pub fn moving(self) -> bool {
        matches!(self, Self::Run | Self::Jog | Self::Home | Self::Hold(1))
    }
}

/// One real-time status report. Grbl sends either `MPos` or `WPos` (setting `$10`) and
/// the work coordinate offset `WCO` only every 10–30 reports; [`super::Grbl`] fills the
/// missing one from the last `WCO` (machine = work + WCO).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrblStatus {
    /// Machine state.
    pub state: MachineState,
    /// Machine position X, Y, Z, mm (given or derived).
    pub mpos_mm: Option<[f64; 3]>,
    /// Work position X, Y, Z, mm (given or derived).
    pub wpos_mm: Option<[f64; 3]>,
    /// Work coordinate offset, mm, if this report carried it.
    pub wco_mm: Option<[f64; 3]>,
    /// Current feed, mm/min (`FS:` or `F:`).
    pub feed_mm_min: Option<f64>,
    /// Spindle speed, RPM (`FS:` only).
    pub spindle_rpm: Option<f64>,
    /// `Bf:` free planner blocks and free serial RX bytes.
    pub buffer: Option<(u16, u16)>,
    /// `Ln:` line number being executed.
    pub line_number: Option<u32>,
    /// `Ov:` feed, rapid, spindle overrides, %.
    pub overrides: Option<[u16; 3]>,
    /// `Pn:` any input pin active (limit switches, probe, door, …).
    pub pins_active: bool,
}

/// One line from Grbl, classified.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GrblLine<'a> {
    /// `ok`: the oldest unanswered line was accepted.
    Ok,
    /// `error:N`: the oldest unanswered line was rejected.
    Error(u8),
    /// `ALARM:N` push message.
    Alarm(u8),
    /// A status report.
    Status(GrblStatus),
    /// The welcome banner `Grbl 1.1h ['$' for help]` (after power-up or reset), with its
    /// version.
    Welcome(&'a str),
    /// A bracketed feedback message (`[MSG:…]`, `[GC:…]`, …), without the brackets.
    Feedback(&'a str),
    /// `$x=val` settings lines, `>…:ok` startup lines, anything else.
    Other(&'a str),
}

fn triple(s: &str, line: &str) -> Result<[f64; 3], GrblError> {
    let mut out = [0.0; 3];
    let mut n = 0;
    for part in s.split(',') {
        let v: f64 = part.trim().parse().map_err(|_| GrblError::Malformed {
            line: line.to_owned(),
            reason: "a position value is not a number",
        })?;
        // Machines with more axes (A, B, C) send more values; X, Y, Z come first.
        if n < 3 {
            out[n] = v;
        }
        n += 1;
    }
    if n < 3 {
        return Err(GrblError::Malformed {
            line: line.to_owned(),
            reason: "a position needs at least three values (X, Y, Z)",
        });
    }
    Ok(out)
}

/// Parses a status report `<…>` (Grbl 1.1 format, `|`-separated fields in any order).
pub fn parse_status(line: &str) -> Result<GrblStatus, GrblError> {
    let bad = |reason| GrblError::Malformed {
        line: line.to_owned(),
        reason,
    };
    let body = line
        .strip_prefix('<')
        .and_then(|s| s.strip_suffix('>'))
        .ok_or_else(|| bad("a status report is enclosed in < >"))?;
    let mut fields = body.split('|');
    let state_str = fields.next().unwrap_or("");
    if state_str.contains(',') {
        return Err(bad(
            "Grbl 0.9 status format (comma-separated); Grbl 1.1 or later is needed",
        ));
    }
    let state = MachineState::parse(state_str).ok_or_else(|| bad("unknown machine state"))?;
    let mut st = GrblStatus {
        state,
        mpos_mm: None,
        wpos_mm: None,
        wco_mm: None,
        feed_mm_min: None,
        spindle_rpm: None,
        buffer: None,
        line_number: None,
        overrides: None,
        pins_active: false,
    };
    for field in fields {
        let (key, value) = field.split_once(':').unwrap_or((field, ""));
        let num = |s: &str| -> Result<f64, GrblError> {
            s.trim()
                .parse::<f64>()
                .map_err(|_| bad("a status value is not a number"))
        };
        match key {
            "MPos" => st.mpos_mm = Some(triple(value, line)?),
            "WPos" => st.wpos_mm = Some(triple(value, line)?),
            "WCO" => st.wco_mm = Some(triple(value, line)?),
            "FS" => {
                let (f, s) = value
                    .split_once(',')
                    .ok_or_else(|| bad("FS needs feed,speed"))?;
                st.feed_mm_min = Some(num(f)?);
                st.spindle_rpm = Some(num(s)?);
            }
            "F" => st.feed_mm_min = Some(num(value)?),
            "Bf" => {
                let (b, r) = value
                    .split_once(',')
                    .ok_or_else(|| bad("Bf needs blocks,bytes"))?;
                let int = |s: &str| {
                    s.trim()
                        .parse::<u16>()
                        .map_err(|_| bad("Bf values are integers"))
                };
                st.buffer = Some((int(b)?, int(r)?));
            }
            "Ln" => {
                st.line_number = Some(value.trim().parse().map_err(|_| bad("Ln is an integer"))?)
            }
            "Ov" => {
                let mut ov = [0u16; 3];
                let mut n = 0;
                for p in value.split(',') {
                    if n < 3 {
                        ov[n] = p
                            .trim()
                            .parse()
                            .map_err(|_| bad("Ov values are integers"))?;
                    }
                    n += 1;
                }
                if n != 3 {
                    return Err(bad("Ov needs feed,rapid,spindle"));
                }
                st.overrides = Some(ov);
            }
            "Pn" => st.pins_active = !value.is_empty(),
            // A: accessory states, and fields of newer firmware: not needed here.
            _ => {}
        }
    }
    if st.mpos_mm.is_none() && st.wpos_mm.is_none() {
        return Err(bad("a status report carries MPos or WPos"));
    }
    Ok(st)
}

/// Classifies one line (without its `\r\n`).
pub fn parse_line(line: &str) -> Result<GrblLine<'_>, GrblError> {
    let code = |s: &str| {
        s.parse::<u8>().map_err(|_| GrblError::Malformed {
            line: line.to_owned(),
            reason: "the code is not a number 0..=255",
        })
    };
    Ok(if line == "ok" {
        GrblLine::Ok
    } else if let Some(n) = line.strip_prefix("error:") {
        GrblLine::Error(code(n)?)
    } else if let Some(n) = line.strip_prefix("ALARM:") {
        GrblLine::Alarm(code(n)?)
    } else if line.starts_with('<') {
        GrblLine::Status(parse_status(line)?)
    } else if let Some(rest) = line.strip_prefix("Grbl ") {
        GrblLine::Welcome(rest.split_whitespace().next().unwrap_or(""))
    } else if let Some(inner) = line.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
        GrblLine::Feedback(inner)
    } else {
        GrblLine::Other(line)
    })
}

/// What Grbl 1.1's `error:N` means (from its interface documentation).
pub fn error_meaning(code: u8) -> &'static str {
    match code {
        1 => "G-code word without a letter",
        2 => "bad number format or missing value",
        3 => "unrecognised '$' system command",
        4 => "negative value for a positive-only parameter",
        8 => "'$' command only valid when Idle",
        9 => "G-code locked out during alarm or jog state",
        11 => "line too long",
        13 => "safety door open",
        15 => "jog target exceeds machine travel (soft limits); jog ignored",
        16 => "jog command without '=' or with prohibited G-code",
        20 => "unsupported or invalid G-code command",
        22 => "feed rate not set",
        24 | 25 | 26 | 36 => "bad axis or repeated words in the block",
        _ => "see the Grbl 1.1 error code table",
    }
}

/// What Grbl 1.1's `ALARM:N` means.
pub fn alarm_meaning(code: u8) -> &'static str {
    match code {
        1 => "hard limit triggered; machine position likely lost, re-home",
        2 => "motion target exceeds machine travel (soft limit); position retained",
        3 => "reset while in motion; position lost, re-home",
        4 | 5 => "probe fail",
        6..=9 => "homing fail",
        _ => "see the Grbl 1.1 alarm code table",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_variants() {
        let s =
            parse_status("<Idle|MPos:1.000,-2.500,3.250|FS:0,0|WCO:0.000,1.000,0.000>").unwrap();
        assert_eq!(s.state, MachineState::Idle);
        assert_eq!(s.mpos_mm, Some([1.0, -2.5, 3.25]));
        assert_eq!(s.wco_mm, Some([0.0, 1.0, 0.0]));
        assert_eq!((s.feed_mm_min, s.spindle_rpm), (Some(0.0), Some(0.0)));

        let s = parse_status("<Jog|WPos:10.5,0.000,-1.000|Bf:15,127|F:600|Ln:12>").unwrap();
        assert_eq!(s.state, MachineState::Jog);
        assert_eq!((s.mpos_mm, s.wpos_mm), (None, Some([10.5, 0.0, -1.0])));
        assert_eq!(s.buffer, Some((15, 127)));
        assert_eq!((s.feed_mm_min, s.spindle_rpm), (Some(600.0), None));
        assert_eq!(s.line_number, Some(12));

        let s =
            parse_status("<Hold:1|MPos:0,0,0,5.0|FS:120,1000|Ov:100,100,90|Pn:XP|A:SF>").unwrap();
        assert_eq!(s.state, MachineState::Hold(1));
        assert!(s.state.moving() && s.pins_active);
        assert_eq!(s.overrides, Some([100, 100, 90]));
        assert_eq!(s.mpos_mm, Some([0.0, 0.0, 0.0]));
        assert_eq!(
            parse_status("<Door:2|MPos:0,0,0>").unwrap().state,
            MachineState::Door(2)
        );
        assert_eq!(
            parse_status("<Alarm|MPos:0,0,0>").unwrap().state,
            MachineState::Alarm
        );
    }

    #[test]
    fn malformed_status_is_an_error_naming_the_line() {
        for bad in [
            "<Idle,MPos:0.000,0.000,0.000,WPos:0.000,0.000,0.000>",
            "<Dancing|MPos:0,0,0>",
            "<Idle|MPos:0,0>",
            "<Idle|MPos:0,x,0>",
            "<Idle|FS:0,0>",
            "<Idle|MPos:0,0,0",
        ] {
            let e = parse_status(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn lines() {
        assert_eq!(parse_line("ok").unwrap(), GrblLine::Ok);
        assert_eq!(parse_line("error:15").unwrap(), GrblLine::Error(15));
        assert_eq!(parse_line("ALARM:1").unwrap(), GrblLine::Alarm(1));
        assert_eq!(
            parse_line("Grbl 1.1h ['$' for help]").unwrap(),
            GrblLine::Welcome("1.1h")
        );
        assert_eq!(
            parse_line("[MSG:'$H'|'$X' to unlock]").unwrap(),
            GrblLine::Feedback("MSG:'$H'|'$X' to unlock")
        );
        assert_eq!(parse_line("$10=1").unwrap(), GrblLine::Other("$10=1"));
        assert!(parse_line("error:x").is_err());
    }
}
