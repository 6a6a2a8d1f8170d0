//! `foxglove_bridge`: the foxglove_bridge node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(
    name = "foxglove_bridge",
    version,
    about = "Coax foxglove_bridge node (Foxglove WebSocket + viewer page)"
)]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_foxglove_bridge::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("foxglove_bridge", &cli.log, 1, || {
        coax_foxglove_bridge::run::main(cli.args)
    })
}
