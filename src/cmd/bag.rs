//! `coax bag record|play|info`: `record` and `play` are the bag_recorder and bag_player nodes
//! (the same code their binaries run); `info` reads a bag's summary, and with `--verify` also
//! reads every chunk and checks it. `info` prints through [`crate::out`], so a closed pipe or
//! a full disk ends it with an exit status, not a panic.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use coax_bag::{BagInfo, ReadOptions, VerifyReport};
use coax_bag_player::run::{PlayArgs, open_bag};
use coax_bag_recorder::run::RecordArgs;
use std::path::PathBuf;

use crate::out::{self, outln};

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
    /// Ignore the summary and scan for intact chunks, past damage (killed recordings, damaged
    /// files); reports what was damaged, where, and where the scan stopped.
    #[arg(long)]
    pub recover: bool,
    /// Also read the whole file and check every chunk's CRC and framing, the Message Index
    /// records, and the data section and summary CRCs; lists every damaged chunk with its byte
    /// offset. Exit status 1 if anything is damaged. (Without it, info reads only the summary.)
    #[arg(long)]
    pub verify: bool,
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
    if !a.verify {
        let info = open_bag(&a.bag, a.recover)?.info();
        return if a.json {
            outln!("{}", serde_json::to_string_pretty(&info)?)
        } else {
            out::write_fmt(format_args!("{info}"))
        };
    }
    let report = coax_bag::verify(&a.bag, &ReadOptions::default())
        .with_context(|| format!("cannot verify bag {}", a.bag.display()))?;
    // The verify report stands even when the summary (or a recovery scan) cannot be read.
    let opened = open_bag(&a.bag, a.recover).map(|r| r.info());
    if a.json {
        #[derive(serde::Serialize)]
        struct Verified<'a> {
            #[serde(flatten)]
            info: Option<&'a BagInfo>,
            open_error: Option<String>,
            verify: &'a VerifyReport,
        }
        let v = Verified {
            info: opened.as_ref().ok(),
            open_error: opened.as_ref().err().map(|e| format!("{e:#}")),
            verify: &report,
        };
        outln!("{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        match &opened {
            Ok(info) => out::write_fmt(format_args!("{info}"))?,
            Err(e) => outln!("Open:        {e:#}")?,
        }
        out::write_fmt(format_args!("{report}"))?;
    }
    if let Some(first) = report.problems.first() {
        bail!(
            "bag {}: --verify found {} problems; the first at {first}",
            a.bag.display(),
            report.problems.len()
        );
    }
    Ok(())
}
