//! SIGINT and SIGTERM for nodes and long-running commands: registered before the node announces
//! itself, so neither kills the process half-way through a file or a declaration, and every
//! node can undeclare, flush and exit 0.

use tokio::signal::unix::{Signal, SignalKind, signal};

/// The two stop signals of a node.
#[derive(Debug)]
pub struct StopSignals {
    int: Signal,
    term: Signal,
}

impl StopSignals {
    /// Take over SIGINT and SIGTERM (needs a tokio runtime with signal support).
    pub fn install() -> std::io::Result<Self> {
        Ok(Self { int: signal(SignalKind::interrupt())?, term: signal(SignalKind::terminate())? })
    }

    /// Wait for either; returns its name.
    pub async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "SIGINT",
            _ = self.term.recv() => "SIGTERM",
        }
    }
}
