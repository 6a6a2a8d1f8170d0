//! `camera_grabber`: the camera_grabber node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "camera_grabber", version, about = "Coax camera_grabber node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_camera_grabber::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("camera_grabber", &cli.log, 2, || coax_camera_grabber::run::main(cli.args))
}
