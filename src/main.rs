//! The `ocellus` binary: one executable for every subcommand; child processes are the
//! same executable.

use anyhow::Result;
use clap::{Parser, Subcommand};

/// Ocellus: real-time multi-camera 3-D tracking.
#[derive(Debug, Parser)]
#[command(name = "ocellus", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The embedded default: synthetic rig, capture processes, fusion, report.
    Demo,
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo => {
            eprintln!(
                "ocellus demo: not yet — the live pipeline lands with the fusion issue; \
                 try `ocellus triangulate --help` for the offline tool"
            );
            Ok(())
        }
    }
}
