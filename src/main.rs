//! `coax`: the command-line entry point of the Coax depth-sensor stack. It only parses arguments
//! and hands over to a subcommand module; the work happens in the library crates.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Coax: co-axial astigmatic structured-light depth sensor — simulate, record, replay, calibrate,
/// estimate depth, benchmark.
#[derive(Debug, Parser)]
#[command(name = "coax", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, global = true, default_value = "info,zenoh=warn,zenoh_transport=warn")]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record, replay and inspect MCAP bags (ROS 2 `ros2` profile).
    #[command(subcommand)]
    Bag(cmd::bag::BagCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .or_else(|_| tracing_subscriber::EnvFilter::try_new(&cli.log))
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
    let result = match cli.command {
        Command::Bag(c) => cmd::bag::run(c),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("coax: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
