//! `coax`: the command-line entry point of the Coax depth-sensor stack. It only parses arguments
//! and hands over to a subcommand module; the work happens in the library crates.

mod cmd;
mod launch;
mod livebench;
mod out;
mod output_file;
mod pipeline;
mod plot;
mod products;
mod recordbench;
mod secure;
mod simcal;
mod skipbench;
mod streambench;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Coax: co-axial astigmatic structured-light depth sensor — simulate, record, replay, calibrate,
/// estimate depth, benchmark.
#[derive(Debug, Parser)]
#[command(name = "coax", version, about, long_about = None)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, global = true, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Record, replay and inspect MCAP bags (ROS 2 `ros2` profile).
    #[command(subcommand)]
    Bag(cmd::bag::BagCommand),
    /// The simulated sensor: render frames, capture scenes and calibration targets into bags.
    #[command(subcommand)]
    Sim(cmd::sim::SimCommand),
    /// Build a calibration file from flat-target captures (contract v1).
    Calibrate(cmd::depth::CalibrateArgs),
    /// Estimate depth from a bag of RawFrames; write depth, σ, points and RGB into a bag.
    Depth(cmd::depth::DepthArgs),
    /// The main job: the simulated sensor end to end on a scene (calibrate once, capture,
    /// estimate, merge, publish over zenoh, record, preview, report accuracy).
    Run(cmd::run::RunArgs),
    /// Start the sensor's nodes from a launch file (default: the simulated sensor) with a live
    /// status line; writes depth/RGB PNGs and the cloud as PLY at the end.
    Launch(cmd::launch::LaunchArgs),
    /// A quick look at the bus: `list`, `info`, `hz`, `echo` (as `ros2 topic`).
    #[command(subcommand)]
    Topic(cmd::topic::TopicCommand),
    /// Run one node in this process (what `coax launch` starts for each node).
    #[command(subcommand)]
    Node(cmd::launch::NodeCommand),
    /// Sweep the estimator's knobs on simulated scenes: error against run time (Pareto front)
    /// and against the shot-noise bound; CSV + PNG.
    Bench(cmd::bench::BenchArgs),
    /// The DLPC350 projector (USB 0451:6401, or `--sim`): `info`, `status`, `pattern NAME`.
    Projector(cmd::device::ProjectorArgs),
    /// The Optotune lens (`--port PATH`, or `--sim`): `info`, `get-power`, `set-power DPT`,
    /// `get-current`, `set-current MA`, `temperature`.
    Lens(cmd::device::LensArgs),
    /// What is attached: serial ports, USB devices, GigE Vision cameras, and what Coax would use.
    Devices(cmd::device::DevicesArgs),
    /// Certificates of the secure zenoh profile: `init DIR` (see `coax launch --secure`).
    #[command(subcommand)]
    Certs(cmd::certs::CertsCommand),
}

fn main() -> ExitCode {
    coax_wire::process::keep_large_buffers();
    let cli = Cli::parse();
    coax_wire::process::init_logging(&cli.log);
    let result = match cli.command {
        Command::Bag(c) => cmd::bag::run(c),
        Command::Sim(c) => cmd::sim::run(c),
        Command::Calibrate(a) => cmd::depth::calibrate(a),
        Command::Depth(a) => cmd::depth::depth(a),
        Command::Run(a) => cmd::run::run(a),
        Command::Bench(a) => match a.what {
            Some(cmd::bench::BenchWhat::Live(l)) => cmd::bench::live(l),
            Some(cmd::bench::BenchWhat::Sink(s)) => cmd::bench::sink(s),
            Some(cmd::bench::BenchWhat::Streams(s)) => cmd::bench::streams(s),
            Some(cmd::bench::BenchWhat::Skip(s)) => cmd::bench::skip(s),
            Some(cmd::bench::BenchWhat::Record(r)) => cmd::bench::record(r),
            None => cmd::bench::bench(a),
        },
        Command::Launch(a) => cmd::launch::launch(a),
        Command::Node(c) => cmd::launch::node(c),
        Command::Topic(c) => cmd::topic::run(c),
        Command::Projector(a) => cmd::device::projector(a),
        Command::Lens(a) => cmd::device::lens(a),
        Command::Devices(a) => cmd::device::devices(&a),
        Command::Certs(c) => cmd::certs::run(c),
    };
    if let Some(code) = out::quiet_exit(&result) {
        return code; // stdout's reader went away (`| head`): quiet, status 141
    }
    coax_wire::process::exit_code("coax", result)
}

/// The tokio runtime of the networked subcommands.
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    use anyhow::Context as _;
    coax_wire::process::runtime(2).context("cannot start the tokio runtime")
}
