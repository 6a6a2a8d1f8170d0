//! `bag_player`: the bag_player node as a process (arguments → zenoh → run → exit status).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "bag_player", version, about = "Coax bag_player node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_bag_player::run::PlayArgs,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("bag_player", &cli.log, 2, || coax_bag_player::run::play(cli.args))
}
