//! A simulated LD4 on a pseudo-terminal, so that the driver's real serial stack
//! ([`crate::SerialTransport`] over `serialport`) talks to it exactly as to the USB device.
//!
//! The device side holds the PTY master; the driver opens the slave through a symlink at a
//! stable path (like `/dev/serial/by-id/…`). Unplugging closes the master and removes the
//! link, so the driver's open port hangs up and reopening fails until the device is plugged
//! back in, on a new PTY behind the same link.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use super::device::SimDevice;
use crate::error::{Error, Result};

/// How long the line must be quiet before the device gives up a half-received request.
const INTER_BYTE_TIMEOUT: Duration = Duration::from_millis(20);

/// How long the bridge waits for host bytes before looking at its commands again.
const POLL: Duration = Duration::from_millis(2);

enum Command {
    Unplug(mpsc::Sender<()>),
    Replug(mpsc::Sender<Result<()>>),
    Stop,
}

/// A [`SimDevice`] served on a pseudo-terminal by a background thread.
#[derive(Debug)]
pub struct PtySimDevice {
    device: SimDevice,
    dir: PathBuf,
    link: PathBuf,
    commands: mpsc::Sender<Command>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for Command {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Command::Unplug(_) => "Unplug",
            Command::Replug(_) => "Replug",
            Command::Stop => "Stop",
        })
    }
}

/// The open PTY: the master the device talks through, and a slave handle kept open so the
/// master does not see a hang-up while no driver has the port open.
struct Pty {
    master: TTYPort,
    _slave: TTYPort,
}

fn open_pty(link: &Path) -> Result<Pty> {
    let pty_error = |what: &str, e: &dyn std::fmt::Display| Error::Io {
        port: link.display().to_string(),
        source: std::io::Error::other(format!("{what}: {e}")),
    };
    let (mut master, slave) = TTYPort::pair().map_err(|e| pty_error("openpty", &e))?;
    master.set_timeout(POLL).map_err(|e| pty_error("timeout", &e))?;
    let slave_path = slave.name().ok_or_else(|| pty_error("ptsname", &"no name"))?;
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&slave_path, link).map_err(|e| pty_error("symlink", &e))?;
    Ok(Pty { master, _slave: slave })
}

impl PtySimDevice {
    /// Serves `device` on a new pseudo-terminal, plugged in.
    pub fn spawn(device: SimDevice) -> Result<Self> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("coax-lens-sim-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir)
            .map_err(|source| Error::Io { port: dir.display().to_string(), source })?;
        let link = dir.join("ttyLD4");
        let pty = open_pty(&link)?;
        let (commands, inbox) = mpsc::channel();
        let thread = {
            let device = device.clone();
            let link = link.clone();
            std::thread::Builder::new()
                .name("sim-ld4-pty".into())
                .spawn(move || bridge(device, link, Some(pty), inbox))
                .map_err(|source| Error::Io { port: "sim-ld4-pty thread".into(), source })?
        };
        Ok(Self { device, dir, link, commands, thread: Some(thread) })
    }

    /// The port path to give the driver (stable across unplug/replug).
    pub fn path(&self) -> &Path {
        &self.link
    }

    /// [`path`](Self::path) as a string.
    pub fn path_string(&self) -> String {
        self.link.display().to_string()
    }

    /// The simulated device (faults, truth, temperature).
    pub fn device(&self) -> &SimDevice {
        &self.device
    }

    /// Unplugs: closes the PTY and removes the link. Returns once done.
    pub fn unplug(&self) -> Result<()> {
        self.device.unplug();
        let (ack, done) = mpsc::channel();
        self.command(Command::Unplug(ack))?;
        done.recv().map_err(|_| self.gone())
    }

    /// Plugs back in on a new PTY behind the same link. Returns once done.
    pub fn replug(&self) -> Result<()> {
        self.device.replug();
        let (ack, done) = mpsc::channel();
        self.command(Command::Replug(ack))?;
        done.recv().map_err(|_| self.gone())?
    }

    fn command(&self, c: Command) -> Result<()> {
        self.commands.send(c).map_err(|_| self.gone())
    }

    fn gone(&self) -> Error {
        Error::Io {
            port: self.path_string(),
            source: std::io::Error::other("the PTY bridge thread has stopped"),
        }
    }
}

impl Drop for PtySimDevice {
    fn drop(&mut self) {
        let _ = self.commands.send(Command::Stop);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.link);
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// The device's side of the PTY: host bytes into the simulated wire, its replies back out.
fn bridge(device: SimDevice, link: PathBuf, mut pty: Option<Pty>, inbox: mpsc::Receiver<Command>) {
    let mut buf = [0u8; 256];
    let mut last_byte = Instant::now();
    loop {
        match inbox.try_recv() {
            Ok(Command::Stop) | Err(mpsc::TryRecvError::Disconnected) => return,
            Ok(Command::Unplug(ack)) => {
                pty = None;
                let _ = std::fs::remove_file(&link);
                let _ = ack.send(());
                continue;
            }
            Ok(Command::Replug(ack)) => {
                let opened = open_pty(&link);
                let _ = ack.send(opened.as_ref().map(|_| ()).map_err(|e| Error::Io {
                    port: link.display().to_string(),
                    source: std::io::Error::other(e.to_string()),
                }));
                pty = opened.ok();
                continue;
            }
            Err(mpsc::TryRecvError::Empty) => {}
        }
        let Some(p) = pty.as_mut() else {
            std::thread::sleep(POLL);
            continue;
        };
        match p.master.read(&mut buf) {
            Ok(n) if n > 0 => {
                last_byte = Instant::now();
                device.receive_from_host(&buf[..n]);
            }
            Ok(_) => std::thread::sleep(POLL),
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                if last_byte.elapsed() > INTER_BYTE_TIMEOUT
                    && device.with_wire(|w, _| w.has_partial_request())
                {
                    device.with_wire(|w, _| w.line_idle());
                }
            }
            // No driver has the slave open, or it is being reopened: wait.
            Err(_) => std::thread::sleep(POLL),
        }
        let out = device.take_for_host(usize::MAX);
        if !out.is_empty() {
            // A full slave buffer (no reader) only loses replies nobody would read.
            let _ = p.master.write_all(&out);
        }
    }
}
