//! `depth_estimator`: the depth_estimator node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "depth_estimator", version, about = "Coax depth_estimator node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_depth_estimator::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("depth_estimator", &cli.log, 2, || {
        coax_depth_estimator::run::main(cli.args)
    })
}
