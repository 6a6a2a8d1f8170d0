//! `pattern_projector`: the pattern_projector node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "pattern_projector", version, about = "Coax pattern_projector node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_pattern_projector::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("pattern_projector", &cli.log, 1, || {
        coax_pattern_projector::run::main(cli.args)
    })
}
