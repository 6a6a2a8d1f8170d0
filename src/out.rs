//! Standard output that never panics.
//!
//! `println!` panics when stdout is a pipe whose reader has gone (`coax bag info BAG | head -1`:
//! "failed printing to stdout: Broken pipe", exit 101) or a full device (`> /dev/full`). Rust
//! ignores SIGPIPE, so such a write returns an error instead of ending the process; everything a
//! command prints on stdout goes through [`outln!`] / [`write_fmt`], which turn that error into:
//! - [`BrokenPipe`] when the reader has gone: `main` ends the command quietly with status
//!   [`BROKEN_PIPE_STATUS`] (141 = 128 + SIGPIPE, what shells show for a process that SIGPIPE
//!   ended), having unwound normally (files are finished, not cut off);
//! - an error naming standard output for anything else (ENOSPC on /dev/full): printed as
//!   `coax: error: …` with status 1.

use std::fmt;
use std::io::{self, Write};
use std::process::ExitCode;

/// Exit status of a command whose stdout reader went away: 128 + SIGPIPE (13).
pub const BROKEN_PIPE_STATUS: u8 = 141;

/// The reader of standard output has gone (a closed pipe). Not a failure of the command.
#[derive(Debug)]
pub struct BrokenPipe;

impl fmt::Display for BrokenPipe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("standard output is a pipe whose reader has gone")
    }
}

impl std::error::Error for BrokenPipe {}

/// Writes `args` to stdout and flushes, so a failure shows here and not at exit.
pub fn write_fmt(args: fmt::Arguments<'_>) -> anyhow::Result<()> {
    let mut out = io::stdout().lock();
    out.write_fmt(args).and_then(|()| out.flush()).map_err(stdout_error)
}

fn stdout_error(e: io::Error) -> anyhow::Error {
    if e.kind() == io::ErrorKind::BrokenPipe {
        anyhow::Error::new(BrokenPipe)
    } else {
        anyhow::Error::new(e).context("cannot write to standard output")
    }
}

/// `Some(status 141)` when `result` failed because stdout's reader went away: `main` returns
/// it without printing anything.
pub fn quiet_exit(result: &anyhow::Result<()>) -> Option<ExitCode> {
    let e = result.as_ref().err()?;
    e.chain().any(|c| c.is::<BrokenPipe>()).then(|| ExitCode::from(BROKEN_PIPE_STATUS))
}

/// `println!` to stdout through [`write_fmt`]; evaluates to `anyhow::Result<()>`.
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::out::write_fmt(format_args!("{}\n", format_args!($($arg)*)))
    };
}
pub(crate) use outln;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_broken_pipe_is_quiet() {
        let broken = Err(stdout_error(io::ErrorKind::BrokenPipe.into()).context("printing the info"));
        assert_eq!(quiet_exit(&broken), Some(ExitCode::from(141)));
        let full = Err(stdout_error(io::Error::from_raw_os_error(28)));
        assert_eq!(quiet_exit(&full), None);
        let text = full.as_ref().err().map(|e| format!("{e:#}")).unwrap_or_default();
        assert!(text.starts_with("cannot write to standard output: "), "{text}");
        // a broken pipe elsewhere (a child process, a socket) is a real error
        let other: anyhow::Result<()> = Err(anyhow::Error::new(io::Error::from(io::ErrorKind::BrokenPipe)));
        assert_eq!(quiet_exit(&other), None);
        assert_eq!(quiet_exit(&Ok(())), None);
    }
}
