//! `coax bag record|play|info`: `record` and `play` are the bag_recorder and bag_player nodes
//! (the same code their binaries run); `info` reads a bag's summary.

use anyhow::Result;
use clap::{Args, Subcommand};
use coax_bag_player::run::{PlayArgs, open_bag};
use coax_bag_recorder::run::RecordArgs;
use std::path::PathBuf;

/// Bag subcommands.
#[derive(Debug, Subcommand)]
pub enum BagCommand {
    /// Record topics into an MCAP bag (ros2 profile) until SIGINT/SIGTERM or a limit.
    Record(RecordArgs),
    /// Republish a bag's messages with their original relative timing.
    Play(PlayArgs),
    /// Print topics, types, counts, rates, duration, size, chunks and compression of a bag.
    Info(InfoArgs),
}

/// `coax bag info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Bag file (.mcap) or rosbag2 directory holding one .mcap file.
    #[arg(value_name = "BAG")]
    pub bag: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Ignore the summary and scan for complete chunks (killed recordings); reports where the
    /// scan stopped.
    #[arg(long)]
    pub recover: bool,
}

/// Run a bag subcommand.
pub fn run(cmd: BagCommand) -> Result<()> {
    match cmd {
        BagCommand::Info(a) => info(&a),
        BagCommand::Record(a) => crate::runtime()?.block_on(coax_bag_recorder::run::record(a)),
        BagCommand::Play(a) => crate::runtime()?.block_on(coax_bag_player::run::play(a)),
    }
}

// ---------------------------------------------------------------------------------------------
// info

fn info(a: &InfoArgs) -> Result<()> {
    let reader = open_bag(&a.bag, a.recover)?;
    let info = reader.info();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{info}");
    }
    Ok(())
}
