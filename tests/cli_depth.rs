//! `coax calibrate` and `coax depth` end to end through bags, as a third-party tool would use
//! them: simulated calibration captures → calibration file (+ report) → depth of a simulated
//! scene bag, checked with an independent reader (Python rosbags) and against the known
//! geometry; plus the error paths of bad input.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn coax() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_coax"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn run_ok(mut c: Command) -> String {
    let out = c.output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "command failed: {c:?}\n{text}");
    text
}

fn run_err(mut c: Command) -> String {
    let out = c.output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(!out.status.success(), "command should fail: {c:?}\n{text}");
    assert!(!text.contains("panicked"), "{text}");
    text
}

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("COAX_PYTHON") {
        return PathBuf::from(p);
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "Python test clients missing: run tests/run.sh (it creates .venv) or set COAX_PYTHON"
    );
    p
}

#[test]
fn calibrate_then_depth_through_bags() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cal_bag = d.join("cal.mcap");
    let mut c = coax();
    c.args(["sim", "calibration", "--distances", "20", "--output"]).arg(&cal_bag);
    run_ok(c);

    let cal = d.join("cal.json");
    let report = d.join("report");
    let mut c = coax();
    c.args(["calibrate", "--input"]).arg(&cal_bag).arg("--output").arg(&cal).arg("--report").arg(&report);
    let text = run_ok(c);
    assert!(text.contains("sub-range 0") && text.contains("sub-range 2"), "{text}");
    for f in ["noise.png", "sub0_pattern0_q.png", "sub1_pattern1_residual.png", "sub2_pattern2_sigma.png"] {
        assert!(report.join(f).exists(), "report misses {f}");
    }
    let head = std::fs::read_to_string(&cal).unwrap();
    assert!(head.contains("\"format\": \"coax-calibration\""), "calibration file is not self-describing");
    std::fs::remove_file(&cal_bag).unwrap();

    // A flat wall at 1 m: the merged depth's median must be 1 m within 1 %.
    let scene_bag = d.join("scene.mcap");
    let mut c = coax();
    c.args(["sim", "capture", "--scene", "config/scenes/flat_1m.toml", "--cycles", "2", "--output"])
        .arg(&scene_bag);
    run_ok(c);
    let out = d.join("depth.mcap");
    let preview = d.join("preview");
    let mut c = coax();
    c.args(["depth", "--input"])
        .arg(&scene_bag)
        .arg("--calibration")
        .arg(&cal)
        .arg("--output")
        .arg(&out)
        .arg("--preview")
        .arg(&preview);
    let text = run_ok(c);
    assert!(text.contains("wrote 2 cycles"), "{text}");
    assert!(preview.join("depth_0000.png").exists() && preview.join("last_cloud.ply").exists());

    let py = Command::new(python())
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/depth_check.py"))
        .arg(&out)
        .output()
        .unwrap();
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    let v: serde_json::Value = serde_json::from_slice(&py.stdout).unwrap();
    for topic in ["/coax/depth/image", "/coax/depth/sigma", "/coax/points", "/coax/camera/color/image_raw"] {
        assert_eq!(v["counts"][topic], 2, "{topic}: {v}");
    }
    for d in v["depth"].as_array().unwrap() {
        assert_eq!((d["width"].as_u64(), d["height"].as_u64()), (Some(1024), Some(544)));
        assert_eq!(d["frame_id"], "coax_optical_frame");
        assert!(d["valid_fraction"].as_f64().unwrap() > 0.8, "{d}");
        let m = d["median_m"].as_f64().unwrap();
        assert!((m - 1.0).abs() < 0.01, "median depth {m} m for a wall at 1 m");
    }
    assert_eq!(v["sigma_positive"], true);
    let cloud = &v["cloud"];
    assert_eq!(cloud["width"], 1024);
    assert_eq!(cloud["height"], 544);
    assert_eq!(cloud["is_dense"], false);
    assert_eq!(cloud["point_step"], 16);
    let names: Vec<&str> =
        cloud["fields"].as_array().unwrap().iter().map(|f| f[0].as_str().unwrap()).collect();
    assert_eq!(names, ["x", "y", "z", "rgb"]);
    assert!((cloud["median_z"].as_f64().unwrap() - 1.0).abs() < 0.01);
    assert_eq!(v["color"]["encoding"], "rgb8");

    // Bad inputs: clear errors, no panics.
    let mut c = coax();
    c.args(["calibrate", "--input"]).arg(&scene_bag).arg("--output").arg(d.join("x.json"));
    let text = run_err(c);
    assert!(text.contains("before any CalibrationTarget"), "{text}");

    let bad_cal = d.join("bad.json");
    std::fs::write(&bad_cal, head.replacen("\"version\": 1", "\"version\": 99", 1)).unwrap();
    let mut c = coax();
    c.args(["depth", "--input"])
        .arg(&scene_bag)
        .arg("--calibration")
        .arg(&bad_cal)
        .arg("--output")
        .arg(d.join("y.mcap"));
    let text = run_err(c);
    assert!(text.contains("version") && text.contains("bad.json"), "{text}");

    let mut c = coax();
    c.args(["depth", "--input"])
        .arg(&out)
        .arg("--calibration")
        .arg(&cal)
        .arg("--output")
        .arg(d.join("z.mcap"));
    let text = run_err(c);
    assert!(text.contains("no /coax/camera/raw"), "{text}");
}
