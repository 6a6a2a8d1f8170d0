//! What the integration tests that run `coax launch` share: the workspace, the binary, the
//! Python test clients, the simulated sensor's calibration, and a running launch whose output is
//! collected (SIGINT on drop, so a failed test leaves no sensor running).
// each test binary uses a different part of this module
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

pub fn ws() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

pub fn coax() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_coax"));
    c.current_dir(ws());
    c
}

pub fn python() -> PathBuf {
    std::env::var("COAX_PYTHON").map(PathBuf::from).unwrap_or_else(|_| ws().join(".venv/bin/python"))
}

/// The simulated sensor's calibration in out/ (what the sim launch uses), built once.
pub fn calibration() -> PathBuf {
    static CAL: OnceLock<PathBuf> = OnceLock::new();
    CAL.get_or_init(|| {
        let out = coax().args(["run", "--cycles", "1", "--no-publish", "--out", "out"]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        ws().join("out/calibration.json")
    })
    .clone()
}

/// Held by a test that runs a whole sensor: one at a time in a test binary. The simulated
/// sensor is specified for two cores; two of them plus a browser on two cores starve the
/// simulated camera, which then skips exposures, and a test would measure the machine.
pub fn whole_machine() -> std::sync::MutexGuard<'static, ()> {
    static MACHINE: Mutex<()> = Mutex::new(());
    MACHINE.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A running launch whose output lines are collected.
pub struct Launch {
    pub child: Child,
    lines: Arc<Mutex<Vec<String>>>,
}

impl Drop for Launch {
    /// A failed test must not leave a sensor running: SIGINT stops the launch and its nodes.
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(15) && matches!(self.child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(100));
            }
            let _ = self.child.kill();
        }
    }
}

impl Launch {
    pub fn start(args: &[&str]) -> Self {
        let mut cmd = coax();
        cmd.arg("launch").args(args);
        Self::start_command(cmd)
    }

    pub fn start_command(mut cmd: Command) -> Self {
        let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        for s in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let lines = lines.clone();
            std::thread::spawn(move || {
                for l in BufReader::new(s).lines().map_while(Result::ok) {
                    lines.lock().unwrap().push(l);
                }
            });
        }
        Self { child, lines }
    }

    pub fn text(&self) -> String {
        self.lines.lock().unwrap().join("\n")
    }

    pub fn wait_for(&self, what: &str, timeout: Duration) -> bool {
        let t0 = Instant::now();
        while t0.elapsed() < timeout {
            if self.text().contains(what) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }

    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill").args([sig, &self.child.id().to_string()]).status().unwrap();
        assert!(ok.success());
    }

    /// SIGINT, then wait up to 30 s for the exit.
    pub fn stop(&mut self) -> (i32, String) {
        self.signal("-INT");
        self.wait(Duration::from_secs(30))
    }

    pub fn wait(&mut self, timeout: Duration) -> (i32, String) {
        let t0 = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                std::thread::sleep(Duration::from_millis(200));
                return (s.code().unwrap_or(-1), self.text());
            }
            if t0.elapsed() > timeout {
                let _ = self.child.kill();
                panic!("launch did not stop within {timeout:?}:\n{}", self.text());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// Two hosts on one machine: network namespaces `<tag>s<pid>` (the sensor, 10.231.`subnet`.1) and
/// `<tag>h<pid>` (the headset, .2) joined by a veth pair, both with loopback up; deleted on drop.
/// What a robot and a headset on a LAN are, as far as zenoh can tell.
pub struct TwoHosts {
    pub sensor: String,
    pub headset: String,
    pub sensor_addr: String,
}

impl TwoHosts {
    /// `None`, saying why, where namespaces are not permitted (they need root or CAP_SYS_ADMIN).
    pub fn new(tag: &str, subnet: u8) -> Option<Self> {
        let id = std::process::id() % 100_000;
        let ok = |args: &[&str]| Command::new("ip").args(args).status().is_ok_and(|s| s.success());
        let (sensor, headset) = (format!("{tag}s{id}"), format!("{tag}h{id}"));
        if !ok(&["netns", "add", &sensor]) {
            eprintln!("SKIPPED: `ip netns add` is not permitted here (needs root or CAP_SYS_ADMIN)");
            return None;
        }
        let mut hosts = Self {
            sensor: sensor.clone(),
            headset: String::new(),
            sensor_addr: format!("10.231.{subnet}.1"),
        };
        assert!(ok(&["netns", "add", &headset]));
        hosts.headset = headset.clone();
        let (va, vb) = (format!("{tag}a{id}"), format!("{tag}b{id}"));
        let (addr_a, addr_b) = (format!("10.231.{subnet}.1/24"), format!("10.231.{subnet}.2/24"));
        for args in [
            vec!["link", "add", &va, "type", "veth", "peer", "name", &vb],
            vec!["link", "set", &va, "netns", &sensor],
            vec!["link", "set", &vb, "netns", &headset],
            vec!["-n", &sensor, "addr", "add", &addr_a, "dev", &va],
            vec!["-n", &headset, "addr", "add", &addr_b, "dev", &vb],
            vec!["-n", &sensor, "link", "set", &va, "up"],
            vec!["-n", &headset, "link", "set", &vb, "up"],
            vec!["-n", &sensor, "link", "set", "lo", "up"],
            vec!["-n", &headset, "link", "set", "lo", "up"],
        ] {
            assert!(ok(&args), "ip {args:?} failed");
        }
        Some(hosts)
    }

    fn exec(ns: &str, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", ns]).arg(program).current_dir(ws());
        c
    }

    /// `program` run on the sensor's host.
    pub fn on_sensor(&self, program: &Path) -> Command {
        Self::exec(&self.sensor, program)
    }

    /// `program` run on the headset's host.
    pub fn on_headset(&self, program: &Path) -> Command {
        Self::exec(&self.headset, program)
    }
}

impl Drop for TwoHosts {
    fn drop(&mut self) {
        for n in [&self.sensor, &self.headset] {
            if !n.is_empty() {
                let _ = Command::new("ip").args(["netns", "del", n]).status();
            }
        }
    }
}
