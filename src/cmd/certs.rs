//! `coax certs init DIR`: the command-line side of `crate::secure`.

use anyhow::Result;
use clap::{Args, Subcommand};
use std::path::PathBuf;

/// `coax certs`.
#[derive(Debug, Subcommand)]
pub enum CertsCommand {
    /// Make a CA, a certificate and key per sensor node, `coax` and `consumer`, and each one's
    /// zenoh config (mutual TLS + access control) in DIR, for `coax launch --secure DIR`.
    Init(InitArgs),
}

/// `coax certs init`.
#[derive(Debug, Args)]
pub struct InitArgs {
    /// The certificate directory to create.
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Replace DIR if it exists (a new CA: every old certificate stops working).
    #[arg(long)]
    pub force: bool,
    /// Validity of the CA and every certificate, days from now.
    #[arg(long, value_name = "DAYS", default_value_t = 365)]
    pub valid_days: u32,
    /// A host name or IP address the sensor is reached at besides loopback, e.g. the robot's LAN
    /// address for a headset on Wi-Fi (repeatable; every certificate carries every name).
    #[arg(long = "host", value_name = "HOST")]
    pub hosts: Vec<String>,
}

/// Run a `coax certs` subcommand.
pub fn run(c: CertsCommand) -> Result<()> {
    match c {
        CertsCommand::Init(a) => {
            let w = crate::secure::init(&a.dir, a.force, a.valid_days, &a.hosts)?;
            println!(
                "[certs] wrote {}: CA, {} certificates ({}), valid {} days, names {}; keys are mode 0600",
                w.dir.display(),
                w.names.len(),
                w.names.join(", "),
                w.valid_days,
                w.sans.join(", ")
            );
            println!(
                "[certs] start the sensor with `coax launch --secure {}`; consumers use {}",
                w.dir.display(),
                crate::secure::config_path(&w.dir, crate::secure::CONSUMER).display()
            );
            Ok(())
        }
    }
}
