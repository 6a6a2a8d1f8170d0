//! `subrange_merger`: the subrange_merger node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "subrange_merger", version, about = "Coax subrange_merger node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_subrange_merger::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("subrange_merger", &cli.log, 1, || {
        coax_subrange_merger::run::main(cli.args)
    })
}
