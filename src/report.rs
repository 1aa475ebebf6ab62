//! Everything the `ocellus` binary prints: the status line while a rig runs, and the exit
//! tables of the commands. The library returns typed summaries; how they read is here.

pub mod calibrate;

use std::io::{IsTerminal, Write};

use ocellus_engine::bench::latency::LatencyBenchReport;
use ocellus_engine::demo::run::DemoSummary;
use ocellus_engine::live::RunSummary;
use ocellus_engine::metrics::LatencySummary;
use ocellus_engine::realtime::RealtimeReport;
use ocellus_engine::recorder::frames::FramesReport;
use ocellus_engine::servo::live::LiveServoSummary;

/// The status line on stderr: rewritten in place on a terminal, one line each otherwise.
/// Dropping it ends the line.
pub struct StatusLine {
    tty: bool,
    shown: bool,
}

impl StatusLine {
    /// A status line on stderr.
    pub fn stderr() -> Self {
        StatusLine {
            tty: std::io::stderr().is_terminal(),
            shown: false,
        }
    }

    /// Shows `line`.
    pub fn show(&mut self, line: &str) {
        self.shown = true;
        if self.tty {
            eprint!("\r{line}\x1b[K");
        } else {
            eprintln!("{line}");
        }
    }
}

impl Drop for StatusLine {
    fn drop(&mut self) {
        if self.tty && self.shown {
            eprintln!();
        }
    }
}

/// The latency table, stage by stage.
fn latency_table(out: &mut impl Write, l: &LatencySummary) -> std::io::Result<()> {
    writeln!(
        out,
        "  {:<26} {:>9} {:>9} {:>9} {:>9} {:>8}",
        "latency (µs)", "p50", "p99", "p99.9", "max", "stalls"
    )?;
    for (name, p) in [
        ("exposure → published", &l.exposure_to_published),
        ("exposure → received", &l.exposure_to_received),
        ("received → detected", &l.received_to_detected),
        ("received → triangulated", &l.received_to_triangulated),
        ("received → tracks", &l.received_to_tracks),
        ("exposure → tracks", &l.exposure_to_tracks),
    ] {
        writeln!(
            out,
            "  {name:<26} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>8}",
            p.p50,
            p.p99,
            p.p999,
            p.max,
            p.stalls.unwrap_or(0)
        )?;
    }
    for (key, p) in &l.outputs {
        let name = match (
            key.strip_prefix("tracks_to_"),
            key.strip_prefix("exposure_to_"),
        ) {
            (Some(n), _) => format!("tracks → {n} sent"),
            (_, Some(n)) => format!("exposure → {n} sent"),
            _ => key.clone(),
        };
        writeln!(
            out,
            "  {name:<26} {:>9.0} {:>9.0} {:>9.0} {:>9.0} {:>8}",
            p.p50, p.p99, p.p999, p.max, "",
        )?;
    }
    writeln!(
        out,
        "  (whole run, corrected for coordinated omission; a stall is a frame set more \
         than {:.1} ms above its stage's median)",
        l.stall_threshold_us as f64 / 1000.0
    )?;
    Ok(())
}

/// One line per output (`[[outputs]]`, `demo --natnet/--vrpn/--ros2`).
fn output_lines(
    out: &mut impl Write,
    outputs: &[ocellus_engine::outputs::OutputReport],
) -> std::io::Result<()> {
    for o in outputs {
        if let Some(v) = &o.vehicle {
            write!(
                out,
                "  vehicle {} ({}): {} poses sent, {} not measured, {} stale, {} non-finite, \
                 {} resets, {} send errors, {} before the autopilot spoke; autopilot heartbeats \
                 {}{}, {} TIMESYNC answered, {} foreign datagrams, {} frames of other systems \
                 ignored",
                o.name,
                o.endpoint,
                v.poses_sent,
                v.not_measured,
                v.stale,
                v.non_finite,
                v.resets,
                v.send_errors,
                v.no_peer,
                v.vehicle_heartbeats,
                if v.vehicle_armed { " (armed)" } else { "" },
                v.timesync_replies,
                v.foreign_datagrams,
                v.other_systems,
            )?;
        } else {
            let c = &o.counters;
            write!(
                out,
                "  output {} ({}): {} frames sent, {} connections, {} clients at the end, \
                 {} malformed requests, {} send errors, {} clients dropped, {} frames missed",
                o.name,
                o.endpoint,
                c.frames_sent,
                c.connections,
                c.clients,
                c.malformed,
                c.send_errors,
                c.dropped_clients,
                o.frames_missed
            )?;
        }
        match &o.error {
            Some(e) => writeln!(out, "; FAILED: {e}")?,
            None => writeln!(out)?,
        }
        if let Some(f) = o.vehicle.as_ref().and_then(|v| v.flight.as_ref()) {
            flight_lines(out, f)?;
        }
    }
    Ok(())
}

/// An offboard vehicle's flight, under its vehicle line.
fn flight_lines(
    out: &mut impl Write,
    f: &ocellus_engine::outputs::offboard::FlightReport,
) -> std::io::Result<()> {
    writeln!(
        out,
        "    flight: {:?}{}, {:.1} s flown; {} set-points sent ({} from fresh poses, {} safe hover, {} not sent); ARM {} sent/{} refused/{} withheld ticks without a fresh pose; mode {} sent/{} refused; NAV_LAND {}; {} safe-hover entries, {} geofence breaches",
        f.state,
        f.reason.map(|r| format!(" ({r})")).unwrap_or_default(),
        f.flight_s,
        f.setpoints_sent,
        f.commands,
        f.safe_commands,
        f.setpoint_errors,
        f.arm_requests,
        f.arm_refused,
        f.arm_withheld,
        f.mode_requests,
        f.mode_refused,
        f.land_requests,
        f.safe_entries,
        f.geofence_breaches,
    )?;
    let l = &f.exposure_to_setpoint_us;
    writeln!(
        out,
        "    hover phase, estimate − set-point (disturbances included) {:.1} mm RMS; exposure → set-point sent p50 {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        f.hover_rms_mm, l.p50, l.p99, l.max
    )?;
    if let Some(t) = &f.truth {
        writeln!(
            out,
            "    sim truth (entity {}): hover {:.1} mm RMS, {:.1} mm max over {} ticks; {} gusts, peak {:.0} mm, back within 2 cm {:.2} s after the gust; {}, {} touchdowns (last at {:.2} m/s), {} link failsafes",
            t.entity,
            t.hover_rms_mm,
            t.hover_max_mm,
            t.hover_samples,
            t.gusts,
            t.gust_peak_mm,
            t.gust_recovery_s,
            if t.landed { "landed" } else { "not landed" },
            t.touchdowns,
            t.touchdown_speed_m_s,
            t.link_failsafes,
        )?;
    }
    Ok(())
}

/// The `[realtime]` lines: each process's hot threads as `/proc` shows them at the end,
/// then every refused setting with its reason.
fn realtime_lines(out: &mut impl Write, r: &RealtimeReport) -> std::io::Result<()> {
    writeln!(out, "  realtime (as the threads ran, from /proc):")?;
    for p in &r.observed {
        write!(out, "    {:<22}", p.process)?;
        let hot = p.threads.iter().filter(|t| {
            t.tid == p.pid
                || t.name.starts_with("fusion")
                || t.name.starts_with("servo")
                || t.name.starts_with("out-")
                || t.policy != "SCHED_OTHER"
        });
        for (k, t) in hot.enumerate() {
            let name = if t.tid == p.pid { "main" } else { &t.name };
            let prio = if t.priority > 0 {
                format!(" {}", t.priority)
            } else {
                String::new()
            };
            write!(
                out,
                "{}{name} {}{prio} cpus {}",
                if k == 0 { "" } else { "; " },
                t.policy,
                t.cpus
            )?;
        }
        writeln!(out, "; {} KiB locked", p.locked_kib)?;
    }
    for o in r.outcomes.iter().filter(|o| !o.applied) {
        writeln!(out, "    {o}")?;
    }
    Ok(())
}

/// The line about the raw frames of `--record-frames`.
fn frames_line(out: &mut impl Write, f: &FramesReport) -> std::io::Result<()> {
    write!(
        out,
        "  recorded raw frames ({} MB) to {}:",
        f.bytes / 1_000_000,
        f.dir.display()
    )?;
    for c in &f.cameras {
        write!(
            out,
            " {} {} frames ({} missing, {} files)",
            c.camera, c.frames, c.missing, c.segments
        )?;
    }
    writeln!(out)
}

/// The lines about the servo of `ocellus run`.
fn live_servo_line(out: &mut impl Write, v: &LiveServoSummary) -> std::io::Result<()> {
    write!(
        out,
        "  servo {} loop on {}, {:.1} s:",
        v.mode.name(),
        v.actuator,
        v.seconds
    )?;
    if v.vision_error_mm.samples > 0 {
        write!(
            out,
            " vision |target - tip| RMS {:.3} mm, max {:.3} mm ({} samples);",
            v.vision_error_mm.rms_mm, v.vision_error_mm.max_mm, v.vision_error_mm.samples
        )?;
    }
    if let Some(c) = &v.continuous {
        write!(
            out,
            " {:.1} Hz, {} commands, {} holds, exposure->command p50/p99 {:.0}/{:.0} us",
            c.loop_hz,
            c.commands_sent,
            c.holds_sent,
            c.latency_exposure_to_command_us.p50,
            c.latency_exposure_to_command_us.p99
        )?;
    }
    if let Some(l) = &v.look_and_move {
        write!(
            out,
            " {} moves, {} converged looks, move p50 {:.0} ms, last error {:.3} mm",
            l.moves, l.converged_looks, l.move_time_ms.p50, l.last_error_mm
        )?;
    }
    writeln!(out)
}

fn shm_warning(out: &mut impl Write, leftovers: usize) -> std::io::Result<()> {
    if leftovers > 0 {
        writeln!(out, "  warning: {leftovers} files left in /dev/shm")?;
    }
    Ok(())
}

/// The table of `ocellus bench latency`.
pub fn latency_bench(r: &LatencyBenchReport) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "ocellus bench latency: {} cameras, {:.0} Hz, exposure {} µs, readout {} µs, {:.1} s",
        r.cameras, r.trigger_hz, r.exposure_us, r.readout_latency_us, r.seconds
    )?;
    writeln!(
        out,
        "  {} onsets of the LED: {} tracked ({} with their first frame), {} missed; {} stray frames (another marker on the LED's pixel while it was off)",
        r.pulses, r.tracked, r.framed, r.missed, r.stray_frames
    )?;
    writeln!(
        out,
        "  {:<34} {:>9} {:>9} {:>9}",
        "delay from the onset (µs)", "p50", "p99", "max"
    )?;
    let s = &r.tracks_split_us;
    for (name, p) in [
        ("onset → first frame published", &r.onset_to_frame_us),
        ("onset → tracks sent", &r.onset_to_tracks_us),
        ("onset → tracks received", &r.onset_to_output_us),
        ("  exposure phase (onset → mid)", &s.exposure_phase),
        ("  readout (mid → published)", &s.readout),
        ("  transport (→ set complete)", &s.transport),
        ("  detection", &s.detection),
        ("  fusion (→ tracks sent)", &s.fusion),
        ("  output (sent → received)", &s.output),
    ]
    .into_iter()
    .chain(r.natnet.iter().flat_map(|n| {
        [
            ("onset → NatNet frame received", &n.onset_to_frame_us),
            ("  tracks sent → NatNet received", &n.tracks_to_frame_us),
        ]
    })) {
        writeln!(
            out,
            "  {name:<34} {:>9.0} {:>9.0} {:>9.0}",
            p.p50, p.p99, p.max
        )?;
    }
    if let Some(n) = &r.natnet {
        writeln!(
            out,
            "  (NatNet: a unicast client on loopback of the output at {}; {} onsets without their frame)",
            n.command, n.missed
        )?;
    }
    let e = &r.expected;
    writeln!(
        out,
        "  expected from the rig: phase {:.0} + readout {:.0} = onset → frame {:.0} µs; sweep and \
         confirmation wait {:.0} (every {} sets, {} hits) + readout + pipeline {:.0} (measured) = onset → tracks {:.0} µs; \
         p50s within one period ({:.0} µs): {}",
        e.exposure_phase_us,
        e.readout_us,
        e.onset_to_frame_us,
        e.tracks_phase_us,
        e.full_sweep_every,
        e.confirm_hits,
        e.pipeline_us,
        e.onset_to_tracks_us,
        e.period_us,
        if e.p50_within_one_period { "yes" } else { "NO" }
    )
}

/// The exit table of `ocellus run`.
pub fn run(s: &RunSummary) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "\nocellus run {}: {} cameras, {:.0} Hz trigger, {:.1} s",
        s.rig,
        s.cameras.len(),
        s.trigger_hz,
        s.seconds
    )?;
    writeln!(
        out,
        "  fused {:.1} Hz ({} sets)   complete {}  partial {}  dropped {}  late frames {}",
        s.fused_hz,
        s.frame_sets,
        s.frames_complete,
        s.frames_partial,
        s.frames_dropped,
        s.frames_late
    )?;
    for (i, name) in s.cameras.iter().enumerate() {
        writeln!(
            out,
            "  {name}: {} frames received, {} lost, {} restarts",
            s.camera_frames.get(i).copied().unwrap_or(0),
            s.camera_frames_dropped.get(i).copied().unwrap_or(0),
            s.capture_restarts.get(i).copied().unwrap_or(0)
        )?;
    }
    latency_table(&mut out, &s.latency_us)?;
    output_lines(&mut out, &s.outputs)?;
    output_lines(&mut out, &s.vehicles)?;
    realtime_lines(&mut out, &s.realtime)?;
    if let Some(r) = &s.recording {
        writeln!(
            out,
            "  recorded {} frame sets ({} dropped, {} bytes) to {}",
            r.records,
            r.dropped,
            r.bytes,
            r.dir.display()
        )?;
    }
    if let Some(f) = &s.frames {
        frames_line(&mut out, f)?;
    }
    if let Some(v) = &s.servo {
        live_servo_line(&mut out, v)?;
    }
    if let Some(e) = &s.error {
        writeln!(out, "  FAILED: {e}")?;
    }
    shm_warning(&mut out, s.shm_leftovers)
}

/// The exit table of `ocellus demo`.
pub fn demo(s: &DemoSummary) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    if let Some(r) = &s.recording {
        eprintln!(
            "recorded {} frame sets ({} dropped, {} bytes) to {}",
            r.records,
            r.dropped,
            r.bytes,
            r.dir.display()
        );
    }
    writeln!(
        out,
        "\nocellus demo: {} cameras, {} free markers, {:.0} Hz trigger, {:.1} s tracked",
        s.cameras, s.markers, s.trigger_hz, s.seconds
    )?;
    writeln!(
        out,
        "  fused {:.1} Hz   sets complete {}  partial {}  dropped {}  late frames {}  camera drops {:?}  restarts {:?}",
        s.fused_hz,
        s.frames_complete,
        s.frames_partial,
        s.frames_dropped,
        s.frames_late,
        s.camera_frames_dropped,
        s.capture_restarts
    )?;
    latency_table(&mut out, &s.latency_us)?;
    output_lines(&mut out, &s.outputs)?;
    output_lines(&mut out, &s.vehicles)?;
    realtime_lines(&mut out, &s.realtime)?;
    let a = &s.accuracy;
    writeln!(
        out,
        "  accuracy vs ground truth: free markers {:.3} mm RMS ({} samples, {} missed, {} passing another marker), {} ID switches, {} false points",
        a.rms_error_mm, a.free_samples, a.missed, a.ambiguous, a.id_switches, a.false_points
    )?;
    writeln!(
        out,
        "                            rigid body {:.3} mm / {:.3}° RMS ({} samples, {} without pose)",
        a.rigid_body_rms_mm, a.rigid_body_rms_deg, a.rigid_body_samples, a.rigid_body_missed
    )?;
    if let Some(f) = &s.frames {
        frames_line(&mut out, f)?;
    }
    if let Some(v) = &s.servo {
        let rms = v
            .rms_tracking_error_mm
            .map_or("n/a (run shorter than the window)".to_owned(), |r| {
                format!("{r:.3} mm RMS")
            });
        let settled = v.settling_time_s.map_or("never settled".to_owned(), |t| {
            format!("settled at {t:.1} s")
        });
        writeln!(
            out,
            "  servo (closed loop, gantry tip vs target): {rms} after {:.0} s, {settled}; \
             loop {:.1} Hz, jitter p99 {:.0} µs; {} commands, {} holds, {} safety events",
            v.settle_window_s,
            v.loop_hz,
            v.loop_jitter_us_p99,
            v.commands_sent,
            v.holds_sent,
            v.safety_events
        )?;
    }
    shm_warning(&mut out, s.shm_leftovers)
}
