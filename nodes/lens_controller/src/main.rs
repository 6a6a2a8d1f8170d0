//! `lens_controller`: the lens_controller node as a process.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "lens_controller", version, about = "Coax lens_controller node")]
struct Cli {
    /// Log filter (tracing `EnvFilter` syntax), also read from `RUST_LOG`.
    #[arg(long, default_value = coax_wire::process::DEFAULT_LOG)]
    log: String,
    #[command(flatten)]
    args: coax_lens_controller::run::Args,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    coax_wire::process::node_main("lens_controller", &cli.log, 1, || {
        coax_lens_controller::run::main(cli.args)
    })
}
