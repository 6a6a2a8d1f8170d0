//! `coax projector --sim`, `coax lens --sim` and `coax devices`, run against the built binary:
//! the printed values are the ones read back from the simulated devices, checked against what
//! was set and against the simulators' documented defaults.
#![allow(clippy::unwrap_used)]

use std::process::Command;

use anyhow::{Context, Result, ensure};

const BIN: &str = env!("CARGO_BIN_EXE_coax");
const WORKSPACE: &str = env!("CARGO_MANIFEST_DIR");

fn coax(args: &[&str]) -> Result<String> {
    let out = Command::new(BIN)
        .current_dir(WORKSPACE)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .context("run coax")?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    ensure!(!stderr.contains("panicked"), "coax panicked: {stderr}");
    ensure!(out.status.success(), "coax {args:?} failed: {}\n{stderr}", out.status);
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn value_after<'a>(out: &'a str, key: &str) -> &'a str {
    out.lines().find_map(|l| l.strip_prefix(key)).map(str::trim).unwrap_or_default()
}

#[test]
fn projector_info_status_and_pattern_on_the_simulated_dlpc350() -> Result<()> {
    let info = coax(&["projector", "--sim", "info"])?;
    let sim = coax_projector::sim::SimConfig::default();
    assert_eq!(value_after(&info, "flash images:"), sim.flash_images.to_string(), "{info}");
    assert_eq!(value_after(&info, "firmware:"), sim.version.to_string(), "{info}");
    let status = coax(&["projector", "--sim", "status"])?;
    // A controller fresh from power-on: video mode, stopped.
    assert_eq!(value_after(&status, "display mode:"), "Video", "{status}");
    assert_eq!(value_after(&status, "sequence:"), "Stop", "{status}");
    let out = coax(&[
        "projector",
        "--sim",
        "pattern",
        "sine_middle",
        "--exposure-us",
        "4000",
        "--first-image",
        "2",
    ])?;
    // sine_middle is pattern 1: pattern 0's five shifts take images 2 and 3, so it is on 4 and 5.
    assert!(out.contains("5 shifts from flash images [4, 5], 4000 µs each"), "{out}");
    assert!(value_after(&out, "validation:").starts_with("passed"), "{out}");
    assert_eq!(value_after(&out, "display mode:"), "Pattern", "{out}");
    assert_eq!(value_after(&out, "sequence:"), "Start", "{out}");
    assert_eq!(value_after(&out, "sequencer running:"), "true", "{out}");
    assert_eq!(value_after(&out, "exposure:"), "4000 µs, frame period: 4000 µs", "{out}");
    let bad =
        Command::new(BIN).current_dir(WORKSPACE).args(["projector", "--sim", "pattern", "nope"]).output()?;
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("no pattern \"nope\""));
    let rule = Command::new(BIN)
        .current_dir(WORKSPACE)
        .args(["projector", "--sim", "pattern", "sine_near", "--exposure-us", "0"])
        .output()?;
    assert!(!rule.status.success(), "a zero exposure is refused");
    Ok(())
}

#[test]
fn lens_read_backs_on_the_simulated_ld4() -> Result<()> {
    let out = coax(&["lens", "--sim", "set-power", "1.25"])?;
    assert!(out.starts_with("focal power: +1.250 dpt (read back"), "{out}");
    let out = coax(&["lens", "--sim", "set-power", "-0.5"])?;
    assert!(out.starts_with("focal power: -0.500 dpt"), "{out}");
    let out = coax(&["lens", "--sim", "set-current", "100"])?;
    let ma: f64 = value_after(&out, "current:").trim_end_matches(" mA (read back)").parse()?;
    // One current code is 292.84 / 4096 mA (the simulated LD4's maximum current).
    assert!((ma - 100.0).abs() <= 292.84 / 4096.0, "{out}");
    let out = coax(&["lens", "--sim", "temperature"])?;
    let t: f64 = value_after(&out, "temperature:").trim_end_matches(" °C").parse()?;
    assert!((15.0..45.0).contains(&t), "{out}");
    let out = coax(&["lens", "--sim", "info"])?;
    assert!(out.contains("Optotune LD4") && out.contains("focal-power range:"), "{out}");
    let out = coax(&["lens", "--sim", "get-power"])?;
    assert!(out.starts_with("focal power:"), "{out}");
    let far = Command::new(BIN).current_dir(WORKSPACE).args(["lens", "--sim", "set-power", "9"]).output()?;
    assert!(!far.status.success());
    assert!(String::from_utf8_lossy(&far.stderr).contains("outside the lens's range"));
    Ok(())
}

#[test]
fn devices_lists_and_says_what_coax_would_use() -> Result<()> {
    let out = coax(&["devices"])?;
    assert!(out.contains("serial ports:") && out.contains("USB devices:"), "{out}");
    assert!(out.lines().any(|l| l.starts_with("lens: ")), "{out}");
    assert!(out.lines().any(|l| l.starts_with("projector: ")), "{out}");
    assert!(out.contains("GigE Vision cameras:"), "{out}");
    assert!(out.lines().any(|l| l.starts_with("camera: ")), "{out}");
    Ok(())
}

/// `coax devices --gige 127.0.0.1` lists aravis's GigE Vision emulator (Debian's aravis-tools,
/// installed by tests/run.sh) found by unicast discovery, and would use it.
#[test]
fn devices_lists_a_gige_vision_camera_found_by_unicast() -> Result<()> {
    let bin = "arv-fake-gv-camera-0.8";
    if std::net::UdpSocket::bind(("127.0.0.1", 3956)).is_err() {
        anyhow::bail!("127.0.0.1:3956 (GVCP) is in use: another GigE Vision emulator is running");
    }
    let mut emu = Command::new(bin)
        .args(["-i", "127.0.0.1"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("cannot run {bin}: install Debian's aravis-tools (tests/run.sh does)"))?;
    // it answers within a few hundred ms of starting; coax devices waits 1 s for answers
    std::thread::sleep(std::time::Duration::from_millis(500));
    let out = coax(&["devices", "--gige", "127.0.0.1"]);
    let _ = emu.kill();
    let _ = emu.wait();
    let out = out?;
    assert!(out.lines().any(|l| l.trim_start().starts_with("127.0.0.1 Aravis Fake serial GV01")), "{out}");
    assert!(out.contains("camera: would use Aravis Fake serial GV01 at 127.0.0.1"), "{out}");
    Ok(())
}
