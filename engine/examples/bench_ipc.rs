//! Stand-alone `bench ipc` (the same measurement as `ocellus bench ipc`, without the CLI):
//! Unix-socket baseline with the receiver in a child process (this executable, `peer` role).
//!
//! ```text
//! cargo run --release -p ocellus-engine --example bench_ipc -- \
//!     --width 1280 --height 720 --channels 3 [--frames N] [--rate HZ] [--receive spin|block] [--json]
//! ```

use std::ffi::OsString;
use std::process::ExitCode;

use ocellus_engine::bench::ipc::{IpcBenchOptions, PeerLauncher, PeerOptions, run, run_peer};

fn main() -> ExitCode {
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("bench_ipc: {e}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<OsString> = std::env::args_os().skip(1).collect();
    if args.first().is_some_and(|a| a == "peer") {
        let opts = PeerOptions::from_args(args.split_off(1))?;
        return Ok(run_peer(&opts, &mut std::io::stdout().lock())?);
    }
    let mut opts = IpcBenchOptions::new(640, 480, 1);
    opts.peer = PeerLauncher::Process {
        program: std::env::current_exe()?,
        args: vec!["peer".into()],
    };
    let mut json = false;
    let mut it = args.into_iter().map(|a| a.to_string_lossy().into_owned());
    while let Some(key) = it.next() {
        if key == "--json" {
            json = true;
            continue;
        }
        let value = it.next().ok_or(format!("{key} needs a value"))?;
        match key.as_str() {
            "--width" => opts.width = value.parse()?,
            "--height" => opts.height = value.parse()?,
            "--channels" => opts.channels = value.parse()?,
            "--frames" => opts.frames = value.parse()?,
            "--rate" => opts.rate_hz = value.parse()?,
            "--throughput-frames" => opts.throughput_frames = value.parse()?,
            "--receive" => opts.receive = value.parse()?,
            _ => return Err(format!("unknown option {key}").into()),
        }
    }
    let report = run(&opts)?;
    if json {
        println!("{}", report.to_json());
    } else {
        println!(
            "{}x{}x{}, {} frames at {} Hz, receiver {}",
            opts.width,
            opts.height,
            opts.channels,
            opts.frames,
            opts.rate_hz,
            opts.receive.name()
        );
        println!("{}", report.table());
    }
    Ok(())
}
