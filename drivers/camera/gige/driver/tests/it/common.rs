//! The emulator as a child process: started on 127.0.0.1, waited for until it answers
//! discovery, killed on drop.

use anyhow::{Context, bail};
use coax_gige::{DiscoverOn, GigeCamera, GigeConfig, discover};
use std::net::{Ipv4Addr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The emulator's binary (override with COAX_ARV_FAKE_CAMERA).
pub fn emulator_binary() -> String {
    std::env::var("COAX_ARV_FAKE_CAMERA").unwrap_or_else(|_| "arv-fake-gv-camera-0.8".into())
}

pub const LOOPBACK: Ipv4Addr = Ipv4Addr::LOCALHOST;

static EMULATOR: Mutex<()> = Mutex::new(());

/// One emulator at a time (they would share 127.0.0.1:3956).
pub fn emulator_lock() -> MutexGuard<'static, ()> {
    EMULATOR.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running `arv-fake-gv-camera-0.8 -i 127.0.0.1`.
pub struct Emulator {
    child: Option<Child>,
    extra_args: Vec<String>,
}

impl Emulator {
    /// Start it and wait until it answers a unicast DISCOVERY.
    pub fn start() -> anyhow::Result<Self> {
        Self::start_with(&[])
    }

    /// Start it with extra arguments (`-r 20`: drop 2 % of GVSP packets).
    pub fn start_with(extra_args: &[&str]) -> anyhow::Result<Self> {
        let mut e = Self { child: None, extra_args: extra_args.iter().map(|s| s.to_string()).collect() };
        e.restart()?;
        Ok(e)
    }

    /// (Re)start the process.
    pub fn restart(&mut self) -> anyhow::Result<()> {
        self.kill();
        // A GVCP port still bound means another emulator (or a real camera's software) is
        // running here; the test would talk to that one instead.
        if UdpSocket::bind((LOOPBACK, 3956)).is_err() {
            bail!("127.0.0.1:3956 (GVCP) is already in use: stop the other GigE Vision emulator first");
        }
        let bin = emulator_binary();
        let child = Command::new(&bin)
            .args(["-i", "127.0.0.1"])
            .args(&self.extra_args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| {
                format!(
                    "cannot run {bin}: the GigE Vision emulator is missing. Install Debian's \
                     aravis-tools package (apt-get install aravis-tools; tests/run.sh does it)"
                )
            })?;
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Some(c) = self.child.as_mut()
                && let Some(status) = c.try_wait()?
            {
                bail!("{bin} exited at start-up with {status}");
            }
            if !discover(&DiscoverOn::Unicast(LOOPBACK), Duration::from_millis(200))?.is_empty() {
                return Ok(());
            }
        }
        bail!("{bin} did not answer discovery within 10 s")
    }

    /// Kill the process (as a crash would: no goodbye on the wire).
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.kill();
    }
}

/// The emulator's camera, connected.
pub fn connect() -> anyhow::Result<GigeCamera> {
    GigeCamera::connect(GigeConfig::new(LOOPBACK)).context("connecting to the emulator")
}
