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
    // issue 13: the report names each sub-range's projected field and the noise fit
    assert!(text.contains("projected field") && text.contains("noise model over"), "{text}");
    for f in [
        "noise.png",
        "sub0_pattern0_q.png",
        "sub1_pattern1_residual.png",
        "sub2_pattern2_sigma.png",
        "sub1_pattern1_field.png",
    ] {
        assert!(report.join(f).exists(), "report misses {f}");
    }
    // issue 16: the field picture shows the projected field (green) as the text reports it
    let field = image::open(report.join("sub1_pattern1_field.png")).unwrap().to_rgb8();
    let green =
        field.pixels().filter(|p| p[1] > p[0].saturating_add(40) && p[1] > p[2].saturating_add(40)).count();
    let reported: f64 = text
        .lines()
        .find(|l| l.starts_with("sub-range 1 pattern 1: projected field"))
        .and_then(|l| l.split("projected field ").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no field figure for sub-range 1 in {text}"));
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    let nir_px =
        json["sensor"]["raw_width"].as_f64().unwrap() * json["sensor"]["raw_height"].as_f64().unwrap() / 4.0;
    let shown = green as f64 / nir_px * 100.0;
    assert!(
        (shown - reported).abs() < 3.0,
        "picture shows {shown:.1} % in the field, text says {reported} %"
    );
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

// ---------------------------------------------------------------------------------------------
// Issue 14, finding 1 and the "Outputs" class: an output that is an input is refused, an
// existing output needs --force, and a failed run leaves nothing at the output path.

/// Inputs shared by the output-safety tests, made once per test binary run. They use a sensor
/// with a quarter of the mosaic (the centre crop: same optics and pixel scale), which keeps the
/// calibration bag at ~230 MB and the setup at seconds.
struct Inputs {
    cal_bag: PathBuf,
    cal: PathBuf,
    /// A flat wall at 1 m, one cycle: `coax depth` with `cal` produces depth from it.
    scene: PathBuf,
    /// The same scene from the full-size sensor (config/sensor.toml): `cal` does not match it.
    other_sensor_scene: PathBuf,
}

fn inputs() -> &'static Inputs {
    static INPUTS: std::sync::OnceLock<Inputs> = std::sync::OnceLock::new();
    INPUTS.get_or_init(|| {
        // One fixed directory, replaced by each run, so that runs leave at most one behind.
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_depth_outputs");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let sensor = dir.join("crop_sensor.toml");
        std::fs::write(
            &sensor,
            "[sensor]\nraw_width_px = 1024\nraw_height_px = 544\ncx_px = 256.0\ncy_px = 136.0\n",
        )
        .unwrap();
        let cal_bag = dir.join("cal.mcap");
        let mut c = coax();
        c.args(["sim", "calibration", "--distances", "12", "--sensor"])
            .arg(&sensor)
            .arg("--output")
            .arg(&cal_bag);
        run_ok(c);
        let cal = dir.join("cal.json");
        let mut c = coax();
        c.args(["calibrate", "--input"]).arg(&cal_bag).arg("--output").arg(&cal);
        run_ok(c);
        let scene = dir.join("scene.mcap");
        let mut c = coax();
        c.args(["sim", "capture", "--scene", "config/scenes/flat_1m.toml", "--sensor"])
            .arg(&sensor)
            .arg("--output")
            .arg(&scene);
        run_ok(c);
        let other_sensor_scene = dir.join("full_sensor.mcap");
        let mut c = coax();
        c.args(["sim", "capture", "--scene", "config/scenes/flat_1m.toml", "--output"])
            .arg(&other_sensor_scene);
        run_ok(c);
        Inputs { cal_bag, cal, scene, other_sensor_scene }
    })
}

fn digest(path: &Path) -> Vec<u8> {
    use sha2::Digest;
    sha2::Sha256::digest(std::fs::read(path).unwrap()).to_vec()
}

/// Names in `dir`, sorted (to show that no temporary or partial file is left behind).
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

fn depth_cmd(input: &Path, cal: &Path, output: &Path) -> Command {
    let mut c = coax();
    c.args(["depth", "--input"]).arg(input).arg("--calibration").arg(cal).arg("--output").arg(output);
    c
}

const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

#[test]
fn issue14_depth_refuses_an_output_that_is_its_input() {
    let f = inputs();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bag = d.join("same.mcap");
    std::fs::copy(&f.scene, &bag).unwrap();
    std::fs::create_dir(d.join("sub")).unwrap();
    let before = digest(&bag);
    // The same file under other names: `..`, a hard link, a symlink; --force changes nothing.
    let mut aliases = vec![bag.clone(), d.join("sub/../same.mcap")];
    #[cfg(unix)]
    {
        std::fs::hard_link(&bag, d.join("hard.mcap")).unwrap();
        std::os::unix::fs::symlink(&bag, d.join("soft.mcap")).unwrap();
        aliases.push(d.join("hard.mcap"));
        aliases.push(d.join("soft.mcap"));
    }
    for out in &aliases {
        for force in [false, true] {
            let mut c = depth_cmd(&bag, &f.cal, out);
            if force {
                c.arg("--force");
            }
            let text = run_err(c);
            assert!(text.contains("is the input"), "-o {}: {text}", out.display());
            assert_eq!(digest(&bag), before, "-o {} changed the input", out.display());
        }
    }
    // The calibration is an input too.
    let cal = d.join("cal.json");
    std::fs::copy(&f.cal, &cal).unwrap();
    let cal_before = digest(&cal);
    let text = run_err(depth_cmd(&bag, &cal, &cal));
    assert!(text.contains("is the input"), "{text}");
    assert_eq!(digest(&cal), cal_before);
    let mut expect = vec!["cal.json", "same.mcap", "sub"];
    if cfg!(unix) {
        expect.extend(["hard.mcap", "soft.mcap"]);
    }
    expect.sort();
    assert_eq!(names(d), expect);
}

#[test]
fn issue14_depth_needs_force_to_replace_an_output() {
    let f = inputs();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("depth.mcap");
    std::fs::write(&out, "an earlier result").unwrap();
    let text = run_err(depth_cmd(&f.scene, &f.cal, &out));
    assert!(text.contains("exists") && text.contains("--force"), "{text}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier result");

    // Preview files of an earlier run count as outputs too.
    let preview = d.join("preview");
    std::fs::create_dir(&preview).unwrap();
    std::fs::write(preview.join("depth_0000.png"), "old preview").unwrap();
    std::fs::write(preview.join("notes.txt"), "not ours").unwrap();
    let mut c = depth_cmd(&f.scene, &f.cal, &d.join("new.mcap"));
    c.arg("--preview").arg(&preview);
    let text = run_err(c);
    assert!(text.contains("depth_0000.png") && text.contains("--force"), "{text}");
    assert_eq!(std::fs::read_to_string(preview.join("depth_0000.png")).unwrap(), "old preview");
    assert!(!d.join("new.mcap").exists());

    let mut c = depth_cmd(&f.scene, &f.cal, &out);
    c.arg("--preview").arg(&preview).arg("--force");
    let text = run_ok(c);
    assert!(text.contains("wrote 1 cycles"), "{text}");
    assert!(std::fs::read(&out).unwrap().starts_with(MCAP_MAGIC), "the bag replaced the old file");
    assert!(std::fs::read(preview.join("depth_0000.png")).unwrap().starts_with(b"\x89PNG"));
    assert_eq!(names(&preview), ["depth_0000.png", "last_cloud.ply", "notes.txt"]);
    assert_eq!(names(d), ["depth.mcap", "preview"]);
}

#[test]
fn issue14_failed_depth_leaves_no_output() {
    let f = inputs();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // RawFrames of another sensor geometry: every frame is skipped, no cycle, exit 1.
    let out = d.join("depth.mcap");
    let mut c = depth_cmd(&f.other_sensor_scene, &f.cal, &out);
    c.arg("--preview").arg(d.join("preview"));
    let text = run_err(c);
    assert!(text.contains("no cycle produced depth"), "{text}");
    assert!(names(d).is_empty(), "a failed run left {:?}", names(d));

    // With --force over an existing output, a failed run leaves the old file as it was.
    std::fs::write(&out, "an earlier result").unwrap();
    let mut c = depth_cmd(&f.other_sensor_scene, &f.cal, &out);
    c.arg("--force");
    run_err(c);
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier result");

    // A bag without RawFrames (the calibration bag has them; a depth bag does not).
    let mut c = depth_cmd(&f.scene, &f.cal, &d.join("products.mcap"));
    run_ok(c);
    c = depth_cmd(&d.join("products.mcap"), &f.cal, &d.join("again.mcap"));
    let text = run_err(c);
    assert!(text.contains("no /coax/camera/raw"), "{text}");
    assert_eq!(names(d), ["depth.mcap", "products.mcap"]);
}

#[test]
fn issue14_calibrate_outputs_are_safe() {
    let f = inputs();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bag = d.join("cal.mcap");
    std::fs::copy(&f.cal_bag, &bag).unwrap();
    let before = digest(&bag);
    let calibrate = |output: &Path| {
        let mut c = coax();
        c.args(["calibrate", "--input"]).arg(&bag).arg("--output").arg(output);
        c
    };
    // The input as the output: refused at once, the bag intact.
    let text = run_err(calibrate(&bag));
    assert!(text.contains("is the input"), "{text}");
    assert_eq!(digest(&bag), before);

    // An existing output needs --force.
    let out = d.join("cal.json");
    std::fs::write(&out, "an earlier calibration").unwrap();
    let text = run_err(calibrate(&out));
    assert!(text.contains("--force"), "{text}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "an earlier calibration");

    // A report directory that cannot be one fails the run before the calibration is written.
    let not_a_dir = d.join("report");
    std::fs::write(&not_a_dir, "a file").unwrap();
    let mut c = calibrate(&d.join("new.json"));
    c.arg("--report").arg(&not_a_dir);
    let text = run_err(c);
    assert!(text.contains("not a directory"), "{text}");
    assert!(!d.join("new.json").exists());

    // A bag without calibration targets: no output.
    let mut c = coax();
    c.args(["calibrate", "--input"]).arg(&f.scene).arg("--output").arg(d.join("none.json"));
    run_err(c);
    assert_eq!(names(d), ["cal.json", "cal.mcap", "report"]);

    // --force replaces the old file with a whole calibration.
    let mut c = calibrate(&out);
    c.arg("--force");
    run_ok(c);
    assert!(std::fs::read_to_string(&out).unwrap().contains("\"format\": \"coax-calibration\""));
    assert_eq!(names(d), ["cal.json", "cal.mcap", "report"]);
}

/// Issue 13, finding 2: `coax depth` says per sub-range and cycle how much is depth and why the
/// rest is not, and a bag whose pattern the calibration does not hold names the pattern and
/// what the calibration holds instead of ending with only "no cycle produced depth".
#[test]
fn issue13_depth_reports_rejections_and_names_an_uncalibrated_pattern() {
    let f = inputs();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let text = run_ok(depth_cmd(&f.scene, &f.cal, &d.join("depth.mcap")));
    for sub in 0..3 {
        let line = text
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("sub-range {sub}:")))
            .unwrap_or_else(|| panic!("no line for sub-range {sub}:\n{text}"));
        assert!(line.contains("% valid") && line.contains("rejected") && line.contains("cells"), "{line}");
    }

    // The same crop sensor projecting the checkerboard (pattern 5) in every sub-range.
    let sensor = d.join("checker_sensor.toml");
    let mut toml =
        String::from("[sensor]\nraw_width_px = 1024\nraw_height_px = 544\ncx_px = 256.0\ncy_px = 136.0\n");
    for (name, tl) in [("near", 0.5), ("middle", 0.0), ("far", -0.35)] {
        toml += &format!(
            "[[subranges]]\nname = \"{name}\"\ntl_power_dpt = {tl}\npattern_id = 5\nexposure_us = 2000.0\n"
        );
    }
    std::fs::write(&sensor, toml).unwrap();
    let scene = d.join("checker.mcap");
    let mut c = coax();
    c.args(["sim", "capture", "--scene", "config/scenes/flat_1m.toml", "--sensor"])
        .arg(&sensor)
        .arg("--output")
        .arg(&scene);
    run_ok(c);
    let text = run_err(depth_cmd(&scene, &f.cal, &d.join("checker_depth.mcap")));
    assert!(text.contains("no cycle produced depth"), "{text}");
    assert!(text.contains("pattern 5"), "the pattern is not named: {text}");
    assert!(
        text.contains("calibrated: sub-range 0: patterns [0"),
        "the calibrated patterns are not named: {text}"
    );
}
