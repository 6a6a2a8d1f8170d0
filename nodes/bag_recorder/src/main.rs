//! `bag_recorder`: the bag_recorder node as a process (arguments → zenoh → run → exit status).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "bag_recorder", version, about = "Coax bag_recorder node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_bag_recorder::run::RecordArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("bag_recorder", &cli.log, 2, || coax_bag_recorder::run::record(cli.args))
}
