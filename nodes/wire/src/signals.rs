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

/// A stop request shared by the tasks of a node, or by every node of an in-process launch.
#[derive(Debug, Clone)]
pub struct Shutdown {
    rx: tokio::sync::watch::Receiver<bool>,
}

/// The side that requests the stop.
#[derive(Debug)]
pub struct ShutdownTrigger {
    tx: tokio::sync::watch::Sender<bool>,
}

impl ShutdownTrigger {
    /// Ask every holder of the paired [`Shutdown`] to stop.
    pub fn trigger(&self) {
        self.tx.send_replace(true);
    }
}

impl Shutdown {
    /// A trigger and the stop it controls.
    pub fn pair() -> (ShutdownTrigger, Self) {
        let (tx, rx) = tokio::sync::watch::channel(false);
        (ShutdownTrigger { tx }, Self { rx })
    }

    /// A stop triggered by SIGINT or SIGTERM (the handlers are installed now; the returned name
    /// of the signal is logged when it comes).
    pub fn on_signals(node: &str) -> std::io::Result<Self> {
        let mut signals = StopSignals::install()?;
        let (trigger, stop) = Self::pair();
        let node = node.to_owned();
        tokio::spawn(async move {
            let s = signals.recv().await;
            tracing::info!("{node}: {s}: stopping");
            trigger.trigger();
            // keep the trigger alive: dropping it would end the watch without the stop
            std::future::pending::<()>().await;
        });
        Ok(stop)
    }

    /// Whether the stop was requested.
    pub fn is_set(&self) -> bool {
        *self.rx.borrow()
    }

    /// Wait for the stop (also returns when the trigger is gone).
    pub async fn wait(&mut self) {
        let _ = self.rx.wait_for(|v| *v).await;
    }
}
