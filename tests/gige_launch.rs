//! The sensor's trigger path on a real GigE Vision stack: `coax launch` with the simulated lens
//! and projector and the camera_grabber on `source = "genicam"`. Against aravis's emulator
//! (Debian's aravis-tools, installed by tests/run.sh): the projector's states trigger the camera
//! in software and RawFrames come out at the projector's rate; on a trigger line nobody drives
//! nothing is published and `/diagnostics` says why. Against the twin (`coax_gige::twin`, whose
//! line this test drives from the projector's states, with edges missed and spurious ones): every
//! RawFrame carries the labels of the state that exposed it. The nodes must stop cleanly.

use anyhow::{Context, Result, bail};
use std::process::{Command, Stdio};

/// The emulator binds the fixed GVCP port: one test at a time (and one launch at a time: the
/// nodes of two would find each other).
static EMULATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A launch file of the simulated lens and projector (at `frame_rate_hz`) and the camera_grabber
/// on a GenICam camera with `grabber` params, on `endpoint`.
fn camera_launch(name: &str, endpoint: &str, frame_rate_hz: u32, grabber: &[&str]) -> String {
    let params: Vec<String> = grabber.iter().map(|p| format!("{p:?}")).collect();
    format!(
        r#"[launch]
name = "{name}"
endpoint = "{endpoint}"
respawn = false

[[node]]
name = "lens_controller"
params_file = "config/lens_controller.toml"

[[node]]
name = "pattern_projector"
params_file = "config/pattern_projector.toml"
params = ["frame_rate_hz={frame_rate_hz}"]

[[node]]
name = "camera_grabber"
params_file = "config/camera_grabber.toml"
params = ["source=genicam", {}]
"#,
        params.join(", ")
    )
}

/// A launch running for `seconds` in the background, its output collected at the end.
struct Launched {
    child: std::process::Child,
    endpoint: String,
    _dir: tempfile::TempDir,
}

impl Launched {
    fn start(name: &str, frame_rate_hz: u32, grabber: &[&str], seconds: u32) -> Result<Self> {
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let dir = tempfile::tempdir()?;
        let file = dir.path().join(format!("{name}.toml"));
        std::fs::write(&file, camera_launch(name, &endpoint, frame_rate_hz, grabber))?;
        let child = Command::new(env!("CARGO_BIN_EXE_coax"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .arg("launch")
            .arg(&file)
            .args(["--duration", &seconds.to_string(), "--no-foxglove", "--out"])
            .arg(dir.path().join("out"))
            .env("RUST_LOG", "info,zenoh=warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()?;
        Ok(Self { child, endpoint, _dir: dir })
    }

    /// Three seconds of `/diagnostics`, read by `coax topic echo` from another process.
    fn diagnostics(&self) -> Result<String> {
        let out = Command::new("timeout")
            .args([
                "3",
                env!("CARGO_BIN_EXE_coax"),
                "topic",
                "echo",
                "/diagnostics",
                "--connect",
                &self.endpoint,
            ])
            .output()?;
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    }

    /// Wait for the end; its output, after checking it exited 0 and the grabber did too.
    fn finish(self) -> Result<String> {
        let out = self.child.wait_with_output()?;
        let text =
            format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "coax launch failed: {}\n{text}", out.status);
        assert!(text.contains("camera_grabber: exit 0"), "{text}");
        Ok(text)
    }
}

/// The status line's RawFrame rates, sampled once a second.
fn raw_rates(text: &str) -> Vec<f64> {
    text.split(['\r', '\n'])
        .filter_map(|l| l.split("[status] raw ").nth(1)?.split(" Hz").next()?.trim().parse().ok())
        .collect()
}

/// The newest value of `key` in `coax topic echo /diagnostics` output.
fn diag_value(diagnostics: &str, key: &str) -> Option<String> {
    let at = diagnostics.rfind(&format!("key: \"{key}\""))?;
    diagnostics[at..].split("value: \"").nth(1)?.split('"').next().map(str::to_owned)
}

/// aravis's emulator on 127.0.0.1, killed on drop.
struct Aravis(std::process::Child);

impl Aravis {
    fn start() -> Result<Self> {
        let bin = "arv-fake-gv-camera-0.8";
        if std::net::UdpSocket::bind(("127.0.0.1", 3956)).is_err() {
            bail!("127.0.0.1:3956 (GVCP) is in use: another GigE Vision emulator is running");
        }
        let child = Command::new(bin)
            .args(["-i", "127.0.0.1"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .with_context(|| {
                format!("cannot run {bin}: install Debian's aravis-tools (tests/run.sh does)")
            })?;
        std::thread::sleep(std::time::Duration::from_millis(500));
        Ok(Self(child))
    }
}

impl Drop for Aravis {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn launch_with_the_emulated_gige_camera_publishes_raw_frames() -> Result<()> {
    let _one = EMULATOR.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let _aravis = Aravis::start()?;
    let launch =
        Launched::start("gige_emulator", 15, &["genicam_address=127.0.0.1", "genicam_exposure_us=2000"], 10)?;
    // the grabber's /diagnostics carry the GigE link's frame counters
    std::thread::sleep(std::time::Duration::from_secs(6));
    let diagnostics = launch.diagnostics()?;
    let text = launch.finish()?;
    assert!(text.contains("camera gige:Aravis Fake GV01@127.0.0.1"), "{text}");
    let rates = raw_rates(&text);
    println!("RawFrame rates: {rates:?}");
    assert!(rates.iter().any(|&r| r >= 10.0), "no RawFrames at the projector's 15 Hz: {rates:?}\n{text}");
    let complete: Vec<u64> = diagnostics
        .split("\"link_complete_frames\"")
        .skip(1)
        .filter_map(|t| t.split('"').nth(1)?.parse().ok())
        .collect();
    println!("link_complete_frames in /diagnostics: {complete:?}");
    assert!(complete.iter().any(|&n| n > 0), "no GigE frame counters in /diagnostics:\n{diagnostics}");
    assert!(diagnostics.contains("\"link_missing_packets\""), "{diagnostics}");
    Ok(())
}

/// A camera on a trigger line nobody drives: aravis's emulator on `TriggerSource = Line0` has no
/// line input and exposes nothing. The grabber must neither stall nor make frames up: no
/// RawFrame, the projector's states reported as untied, and `/diagnostics` asking whether
/// TRIG_OUT is wired. (The emulator cannot show the tied path: its software trigger fires on a
/// fixed 25 Hz grid. The twin below does.)
#[test]
fn an_undriven_trigger_line_publishes_nothing_and_says_so() -> Result<()> {
    let _one = EMULATOR.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let _aravis = Aravis::start()?;
    let launch = Launched::start(
        "gige_line",
        15,
        &["genicam_address=127.0.0.1", "genicam_exposure_us=2000", "genicam_trigger=Line0"],
        10,
    )?;
    std::thread::sleep(std::time::Duration::from_secs(6));
    let diagnostics = launch.diagnostics()?;
    let text = launch.finish()?;
    let rates = raw_rates(&text);
    println!("RawFrame rates: {rates:?}");
    assert!(!rates.is_empty() && rates.iter().all(|&r| r == 0.0), "frames were published: {rates:?}\n{text}");
    let untied: u64 =
        diag_value(&diagnostics, "sync_missing_not_locked").and_then(|v| v.parse().ok()).unwrap_or(0);
    let locked = diag_value(&diagnostics, "sync_locked");
    println!("line trigger: locked {locked:?}, {untied} projector states without a frame");
    assert_eq!(locked.as_deref(), Some("false"), "{diagnostics}");
    assert!(untied > 20, "{diagnostics}");
    assert!(diagnostics.contains("is the projector's TRIG_OUT wired"), "{diagnostics}");
    Ok(())
}

/// The tied path end to end through real GVSP bytes: the camera_grabber on `genicam_trigger =
/// "Line1"` at the twin (`coax_gige::twin`, 127.0.0.2), the simulated lens and projector, and
/// this test as the wire from the projector's TRIG_OUT to the camera's line: each projector
/// state becomes an edge at the state's stamp, tagged with it in the frame's pixels — except
/// every 17th (a missed edge), and every 23rd is followed by a spurious one. Every RawFrame the
/// grabber publishes must carry the labels of the state whose edge exposed it (read from its
/// pixels); no spurious frame may be published.
#[test]
fn line_triggered_gige_frames_are_labelled_with_the_state_that_exposed_them() -> Result<()> {
    use coax_msgs::coax_msgs::{PatternState, RawFrame};
    use coax_msgs::topics;
    use coax_wire::{CommonArgs, Node, Qos};
    use std::collections::HashMap;
    let _one = EMULATOR.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let twin_ip = std::net::Ipv4Addr::new(127, 0, 0, 2);
    let twin = coax_gige::twin::Twin::start(coax_gige::twin::TwinConfig::new(twin_ip))
        .context("the twin's GVCP port 127.0.0.2:3956")?;
    let launch = Launched::start(
        "gige_twin",
        30,
        &["genicam_address=127.0.0.2", "genicam_exposure_us=2000", "genicam_trigger=Line1"],
        14,
    )?;
    let endpoint = launch.endpoint.clone();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    let (states, frames) = rt.block_on(async {
        let args = CommonArgs { connect: vec![endpoint.clone()], ..CommonArgs::default() };
        let node = Node::open("trigger_wire", &args).await?;
        let mut states = node.subscriber::<PatternState>(topics::PROJECTOR_STATE, Qos::reliable(100)).await?;
        let mut raw = node.subscriber::<RawFrame>(topics::CAMERA_RAW, Qos::reliable(100)).await?;
        let (mut seen, mut frames) = (HashMap::new(), Vec::new());
        let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(11);
        let mut n = 0u64;
        loop {
            tokio::select! {
                _ = tokio::time::sleep_until(deadline) => break,
                s = states.recv() => {
                    let Ok(s) = s else { break };
                    let stamp = s.msg.header.stamp.as_nanos();
                    n += 1;
                    seen.insert(stamp, (s.msg.pattern_id, s.msg.pattern_shift, s.msg.exposure_us));
                    if !n.is_multiple_of(17) {
                        twin.edge(stamp as i64, stamp);
                    }
                    if n.is_multiple_of(23) {
                        twin.edge(stamp as i64 + 2_500_000, 0);
                    }
                }
                r = raw.recv() => {
                    let Ok(r) = r else { break };
                    let d = &r.msg.image.data;
                    let tag = (0..8).fold(0u64, |t, i| t | (u64::from(d[2 * i]) << (8 * i)));
                    frames.push((tag, r.msg.header.stamp.as_nanos(), r.msg.pattern_id, r.msg.pattern_shift));
                }
            }
        }
        node.close().await?;
        anyhow::Ok((seen, frames))
    })?;
    let text = launch.finish()?;
    let log = twin.log();
    let mut wrong = 0;
    for &(tag, stamp, pattern, shift) in &frames {
        assert_ne!(tag, 0, "a spurious edge's frame was published");
        let Some(&(p, k, exposure_us)) = states.get(&tag) else {
            panic!("a frame exposed for stamp {tag} no state had")
        };
        // the grabber stamps mid-exposure
        let expected = tag + (f64::from(exposure_us) * 500.0) as u64;
        if (pattern, shift, stamp) != (p, k, expected) {
            if wrong < 5 {
                println!(
                    "mislabelled: tag {tag} stamp {stamp} pattern {pattern} shift {shift}; expected {expected} {p} {k}"
                );
            }
            wrong += 1;
        }
    }
    println!(
        "{} states, {} edges exposed by the twin ({} ignored), {} RawFrames published, {wrong} mislabelled",
        states.len(),
        log.exposed.len(),
        log.ignored_edges,
        frames.len()
    );
    assert_eq!(wrong, 0);
    assert!(frames.len() > 100, "{} frames\n{text}", frames.len());
    Ok(())
}
