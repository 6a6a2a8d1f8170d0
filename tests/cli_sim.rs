//! End-to-end tests of `coax sim render|capture|calibration`, run against the built binary.
//!
//! What is checked against what: the mosaic layout by physics (only the NIR sample of each 2×2
//! cell sees the projector, so pattern − dark is large there and noise elsewhere), bag contents
//! with `coax_bag::BagReader` and — for calibration — independently with Python `rosbags`,
//! target distances against the plan's own rule (uniform in vergence), lens settling against the
//! first-order lens model the simulator documents, with the parameters of config/sensor.toml.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use anyhow::{Context, Result, ensure};
use coax_bag::{BagReader, MessageFilter};
use coax_msgs::coax_msgs::{CalibrationTarget, RawFrame};
use coax_msgs::sensor_msgs::{CameraInfo, Image};
use coax_msgs::{decode, topics};
use coax_sim::{PATTERN_DARK, SensorConfig};

const BIN: &str = env!("CARGO_BIN_EXE_coax");
const WORKSPACE: &str = env!("CARGO_MANIFEST_DIR");
const EPOCH_NS: u64 = 1_700_000_000_000_000_000;

fn ws(p: &str) -> PathBuf {
    Path::new(WORKSPACE).join(p)
}

/// Run `coax sim ARGS` in the workspace (so the default `--sensor config/sensor.toml` resolves).
fn sim(args: &[&str]) -> Result<Output> {
    let out = Command::new(BIN)
        .current_dir(WORKSPACE)
        .arg("sim")
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .context("cannot run coax")?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    ensure!(!stderr.contains("panicked"), "coax panicked: {stderr}");
    Ok(out)
}

fn sim_ok(args: &[&str]) -> Result<String> {
    let out = sim(args)?;
    ensure!(
        out.status.success(),
        "coax sim {args:?} failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(String::from_utf8_lossy(&out.stdout).into_owned())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap_or_default()
}

fn sensor() -> Result<SensorConfig> {
    SensorConfig::from_toml_file(ws("config/sensor.toml")).context("sensor config")
}

/// Frames per cycle: every sub-range × (dark +) its pattern's shifts.
fn frames_per_cycle(cfg: &SensorConfig, dark: bool) -> usize {
    cfg.subranges
        .iter()
        .map(|sr| usize::from(cfg.patterns[usize::from(sr.pattern_id)].shift_count) + usize::from(dark))
        .sum()
}

fn read_png16(path: &Path) -> Result<(Vec<u16>, u32, u32)> {
    let img = image::open(path).with_context(|| format!("decode {}", path.display()))?;
    ensure!(img.color() == image::ColorType::L16, "{} is {:?}, not 16-bit grey", path.display(), img.color());
    let (w, h) = (img.width(), img.height());
    Ok((img.into_luma16().into_raw(), w, h))
}

/// Mean of the samples at (row parity, column parity) of the 2×2 cells.
fn cell_mean(raw: &[u16], width: usize, row: usize, col: usize) -> f64 {
    let height = raw.len() / width;
    let (mut sum, mut n) = (0.0, 0usize);
    for y in (row..height).step_by(2) {
        for x in (col..width).step_by(2) {
            sum += f64::from(raw[y * width + x]);
            n += 1;
        }
    }
    sum / n as f64
}

fn mono16(img: &Image) -> Vec<u16> {
    img.data.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect()
}

fn stamp(h: &coax_msgs::std_msgs::Header) -> u64 {
    h.stamp.sec as u64 * 1_000_000_000 + u64::from(h.stamp.nanosec)
}

// ---------------------------------------------------------------------------------------------
// 1. render

#[test]
fn render_writes_mosaic_png_sidecar_truth_and_preview() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let scene = ws("config/scenes/flat_1m.toml");
    let frame = dir.path().join("frame.png");
    let dark = dir.path().join("dark.png");
    let preview = dir.path().join("preview.png");
    sim_ok(&[
        "render",
        "--scene",
        s(&scene),
        "--subrange",
        "near",
        "--output",
        s(&frame),
        "--preview",
        s(&preview),
    ])?;
    sim_ok(&["render", "--scene", s(&scene), "--subrange", "0", "--pattern", "dark", "--output", s(&dark)])?;

    let (raw, w, h) = read_png16(&frame)?;
    assert_eq!((w, h), (2048, 1088));
    assert!(raw.iter().all(|&v| v < 4096), "samples exceed 12 bits");
    // Only NIR (row 1, col 1 of each cell) sees the projector: pattern − dark ≈ the projector's
    // mean signal there (4000 e⁻ × 0.8 albedo × 0.4 DN/e⁻ ≈ 1280 DN before vignetting), ≈ 0 in R,
    // G and B.
    let (dark_raw, _, _) = read_png16(&dark)?;
    for (row, col, name) in [(0, 0, "R"), (0, 1, "G"), (1, 0, "B"), (1, 1, "NIR")] {
        let diff = cell_mean(&raw, 2048, row, col) - cell_mean(&dark_raw, 2048, row, col);
        if name == "NIR" {
            assert!(diff > 500.0, "NIR pattern − dark = {diff} DN");
        } else {
            assert!(diff.abs() < 5.0, "{name} changes with the projector by {diff} DN");
        }
    }

    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("frame.json"))?)?;
    let cfg = sensor()?;
    let near = &cfg.subranges[0];
    assert_eq!(side["subrange_name"], "near");
    assert_eq!(side["state"]["subrange_index"], 0);
    assert_eq!(side["state"]["pattern_id"], u64::from(near.pattern_id));
    assert_eq!(side["mosaic"], "RGBN");
    assert_eq!(side["bit_depth"], 12);
    assert_eq!(side["raw_file"], "frame.png");
    assert_eq!(side["lens_settled"], true);
    let power = side["lens_power_dpt"].as_f64().context("lens_power_dpt")?;
    assert!((power - near.tl_power_dpt).abs() < 1e-9, "lens power {power} vs {}", near.tl_power_dpt);
    assert_eq!(side["state"]["lens_power_dpt"], side["lens_power_dpt"]);

    // Truth: 0.1 mm counts, the plane at 1 m everywhere.
    assert_eq!(side["truth_depth_file"], "frame.truth.png");
    let (truth, tw, th) = read_png16(&dir.path().join("frame.truth.png"))?;
    assert_eq!((tw, th), (1024, 544));
    let scale = side["truth_depth_scale_m"].as_f64().context("scale")?;
    let centre = f64::from(truth[272 * 1024 + 512]) * scale;
    assert!((centre - 1.0).abs() < 2e-4, "truth at centre {centre} m");

    // Preview layout of the sim (io::preview_image): NIR | RGB | depth, each at NIR resolution.
    let p = image::open(&preview)?.into_rgb8();
    assert_eq!(p.dimensions(), (3 * 1024, 544));
    let nir_px = p.get_pixel(300, 200).0;
    assert!(nir_px[0] == nir_px[1] && nir_px[1] == nir_px[2], "NIR panel is grey: {nir_px:?}");
    // A flat scene has one depth, so the depth panel is a single non-black colour.
    let d0 = p.get_pixel(2 * 1024 + 10, 10).0;
    assert_ne!(d0, [0, 0, 0]);
    assert!((2 * 1024..3 * 1024).step_by(37).all(|x| p.get_pixel(x, 300).0 == d0));
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 2. capture

#[test]
fn capture_writes_contract_v1_raw_frames_images_and_truth() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bag_path = dir.path().join("cap.mcap");
    let cycles = 2;
    let stdout = sim_ok(&[
        "capture",
        "--scene",
        s(&ws("config/scenes/flat_1m.toml")),
        "--output",
        s(&bag_path),
        "--cycles",
        "2",
        "--also-images",
        "--epoch-ns",
        &EPOCH_NS.to_string(),
    ])?;
    let cfg = sensor()?;
    let per_cycle = frames_per_cycle(&cfg, true);
    let n = cycles * per_cycle;
    assert!(stdout.contains(&format!("{n} raw frames")), "summary: {stdout}");
    assert_eq!(stdout.trim().lines().count(), 1, "one-line summary: {stdout}");

    let bag = BagReader::open(&bag_path)?;
    let mut raws = Vec::new();
    let mut colors = Vec::new();
    let mut infos = Vec::new();
    for m in bag.messages(&MessageFilter::default()) {
        let m = m?;
        assert_eq!(m.log_time_ns, m.publish_time_ns);
        match m.channel.topic.as_str() {
            topics::CAMERA_RAW => raws.push((m.log_time_ns, decode::<RawFrame>(&m.data)?)),
            topics::CAMERA_COLOR => colors.push((m.log_time_ns, decode::<Image>(&m.data)?)),
            topics::CAMERA_INFO => infos.push((m.log_time_ns, decode::<CameraInfo>(&m.data)?)),
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(raws.len(), n);
    assert_eq!(colors.len(), n);
    assert_eq!(infos.len(), n);

    // Plan order: per cycle, per sub-range, dark then shifts 0..K.
    let mut expect = Vec::new();
    for _ in 0..cycles {
        for (i, sr) in cfg.subranges.iter().enumerate() {
            expect.push((i, PATTERN_DARK, 0u8));
            for k in 0..cfg.patterns[usize::from(sr.pattern_id)].shift_count {
                expect.push((i, sr.pattern_id, k));
            }
        }
    }
    let ni = &cfg.nonideal;
    let dt_s = 1.0 / 170.0;
    let mut prev: Option<&RawFrame> = None;
    let mut unsettled = 0;
    for (i, ((log_ns, f), &(sub, pid, shift))) in raws.iter().zip(&expect).enumerate() {
        assert_eq!(stamp(&f.header), *log_ns, "frame {i}: log time = stamp");
        let want_ns = EPOCH_NS + (i as f64 * dt_s * 1e9).round() as u64;
        assert_eq!(*log_ns, want_ns, "frame {i} stamp");
        assert_eq!(f.header.frame_id, topics::FRAME_OPTICAL);
        assert_eq!((usize::from(f.subrange), f.pattern_id, f.pattern_shift), (sub, pid, shift), "frame {i}");
        assert_eq!(f.mosaic, "RGBN");
        assert_eq!(f.bit_depth, 12);
        assert_eq!((f.image.encoding.as_str(), f.image.width, f.image.height), ("mono16", 2048, 1088));
        assert_eq!((f.image.step, f.image.data.len()), (4096, 4096 * 1088));
        assert!((f.exposure_us - cfg.subranges[sub].exposure_us as f32).abs() < 1e-3);
        // The lens follows a first-order step response from its power at the previous frame
        // (the sim's implicit command on a sub-range switch); the very first frame finds it
        // already there. `lens_settled` = within tolerance of the target.
        let target = cfg.subranges[sub].tl_power_dpt;
        let settled_expected = match prev {
            Some(p) if usize::from(p.subrange) != sub => {
                let residual =
                    (p.lens_power_dpt - target).abs() * (-dt_s / (ni.tl_time_constant_ms * 1e-3)).exp();
                let want =
                    target + (p.lens_power_dpt - target) * (-dt_s / (ni.tl_time_constant_ms * 1e-3)).exp();
                assert!(
                    (f.lens_power_dpt - want).abs() < 1e-9,
                    "frame {i}: lens {} vs {want}",
                    f.lens_power_dpt
                );
                residual <= ni.tl_settled_tolerance_dpt
            }
            _ => true,
        };
        assert_eq!(f.lens_settled, settled_expected, "frame {i} lens_settled (power {})", f.lens_power_dpt);
        if f.lens_settled {
            assert!((f.lens_power_dpt - target).abs() <= ni.tl_settled_tolerance_dpt, "frame {i}");
        } else {
            unsettled += 1;
        }
        if let Some(p) = prev {
            assert_eq!(f.sequence, p.sequence + 1, "frame {i}: sequence +1");
        }
        prev = Some(f);
    }
    // With the default lens (1.5 ms vs 5.9 ms frames) every switch but the first-ever frame
    // leaves the first frame of the new sub-range unsettled; the test should see that happen.
    assert!(unsettled > 0, "no unsettled frame: the lens model or the config changed");
    assert!(unsettled < n / 4, "{unsettled} of {n} unsettled");

    // Dark frames: NIR without projector ≪ NIR with it (flat 1 m plane, albedo 0.8).
    let nir = |f: &RawFrame| cell_mean(&mono16(&f.image), 2048, 1, 1);
    let (d, p) = (nir(&raws[0].1), nir(&raws[1].1));
    assert!(p - d > 500.0, "NIR dark {d} vs pattern {p}");

    // Colour images and camera info: same stamps as the raw frames, rgb8 at NIR resolution.
    for ((rt, _), ((ct, c), (it, info))) in raws.iter().zip(colors.iter().zip(&infos)) {
        assert_eq!((rt, rt), (ct, it));
        assert_eq!(stamp(&c.header), *ct);
        assert_eq!((c.encoding.as_str(), c.width, c.height, c.step), ("rgb8", 1024, 544, 3072));
        assert_eq!((info.width, info.height), (1024, 544));
        assert_eq!(stamp(&info.header), *it);
        // Contract pinhole: fx = fy = 1762.5, principal point (512, 272) with pixel centres at
        // u + 0.5, i.e. (511.5, 271.5) in the ROS convention of integer pixel centres.
        assert_eq!(info.k, [1762.5, 0.0, 511.5, 0.0, 1762.5, 271.5, 0.0, 0.0, 1.0]);
        assert_eq!(info.p[0..4], [1762.5, 0.0, 511.5, 0.0]);
    }
    // Albedo 0.8 grey maps to ≈ 0.8 × 255 in every channel (centre, where vignetting ≈ 1).
    let c = &colors[0].1;
    for ch in 0..3 {
        let mut sum = 0.0;
        for v in 262..282 {
            for u in 502..522 {
                sum += f64::from(c.data[(v * 1024 + u) * 3 + ch]);
            }
        }
        let mean = sum / 400.0;
        assert!((mean - 204.0).abs() < 12.0, "channel {ch} mean {mean}");
    }

    // Truth side file: one entry per RawFrame with the same sequence and stamp, and the plane's
    // depth in the PNG it names.
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("cap.truth.json"))?)?;
    let frames = truth["frames"].as_array().context("frames")?;
    assert_eq!(frames.len(), n);
    for (t, (ns, f)) in frames.iter().zip(&raws) {
        assert_eq!(t["sequence"], f.sequence);
        assert_eq!(t["stamp_ns"], *ns);
        assert_eq!(t["state"]["lens_settled"], f.lens_settled);
        assert_eq!(t["truth_depth_file"], "cap.truth.png");
    }
    assert_eq!(truth["epoch_ns"], EPOCH_NS);
    let scale = truth["truth_depth_scale_m"].as_f64().context("scale")?;
    let (depth, w, h) = read_png16(&dir.path().join("cap.truth.png"))?;
    assert_eq!((w, h), (1024, 544));
    assert!(depth.iter().all(|&z| (f64::from(z) * scale - 1.0).abs() < 2e-4), "flat 1 m truth");
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 3. calibration

fn python() -> PathBuf {
    let p = std::env::var_os("COAX_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(WORKSPACE).join(".venv/bin/python"));
    assert!(
        p.exists(),
        "Python interpreter {} not found: run tests/run.sh once (it creates .venv with rosbags) or set \
         COAX_PYTHON",
        p.display()
    );
    p
}

#[test]
fn calibration_writes_targets_then_their_frames() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bag_path = dir.path().join("cal.mcap");
    let (count, near, far) = (3usize, 0.30, 2.2);
    let stdout = sim_ok(&[
        "calibration",
        "--output",
        s(&bag_path),
        "--distances",
        "3",
        "--near",
        "0.30",
        "--far",
        "2.2",
        "--reflectances",
        "0.8,0.5",
        "--cycles",
        "1",
        "--no-dark",
        "--epoch-ns",
        &EPOCH_NS.to_string(),
    ])?;
    let cfg = sensor()?;
    let per_target = frames_per_cycle(&cfg, false);
    assert!(stdout.contains(&format!("{} raw frames", count * per_target)), "summary: {stdout}");
    // Uniform in vergence from 1/near to 1/far.
    let planned: Vec<f64> = (0..count)
        .map(|i| 1.0 / (1.0 / near + (1.0 / far - 1.0 / near) * i as f64 / (count - 1) as f64))
        .collect();
    let reflect = [0.8f32, 0.5, 0.8];

    // coax_bag: the log-time order is target, its frames, next target, …, stamps increasing.
    let bag = BagReader::open(&bag_path)?;
    let mut last_ns = None;
    let mut targets = Vec::new();
    let mut after: Vec<usize> = Vec::new();
    for m in bag.messages(&MessageFilter::default()) {
        let m = m?;
        assert!(last_ns.is_none_or(|l| m.log_time_ns > l), "log times strictly increase");
        last_ns = Some(m.log_time_ns);
        match m.channel.topic.as_str() {
            topics::CALIBRATION_TARGET => {
                let t = decode::<CalibrationTarget>(&m.data)?;
                assert_eq!(stamp(&t.header), m.log_time_ns);
                targets.push(t);
                after.push(0);
            }
            topics::CAMERA_RAW => {
                let f = decode::<RawFrame>(&m.data)?;
                assert_eq!(stamp(&f.header), m.log_time_ns);
                assert_ne!(f.pattern_id, PATTERN_DARK, "--no-dark");
                *after.last_mut().context("a RawFrame before the first CalibrationTarget")? += 1;
            }
            other => panic!("unexpected topic {other}"),
        }
    }
    assert_eq!(targets.len(), count);
    assert_eq!(after, vec![per_target; count]);
    for (t, (&d, &r)) in targets.iter().zip(planned.iter().zip(&reflect)) {
        assert!((t.distance_m - d).abs() < 1e-9, "target at {} vs planned {d}", t.distance_m);
        assert_eq!(t.reflectance, r);
    }

    // Independent reader: rosbags with types from the .msg files.
    let out = Command::new(python())
        .arg(ws("tests/python/contract_check.py"))
        .arg(&bag_path)
        .arg("--msg-dir")
        .arg(ws("msgs/ros2/coax_msgs/msg"))
        .output()?;
    ensure!(out.status.success(), "contract_check.py failed: {}", String::from_utf8_lossy(&out.stderr));
    let py: serde_json::Value = serde_json::from_slice(&out.stdout)?;
    let py_targets = py["targets"].as_array().context("targets")?;
    assert_eq!(py_targets.len(), count);
    for (t, &d) in py_targets.iter().zip(&planned) {
        let got = t["distance_m"].as_f64().context("distance")?;
        assert!((got - d).abs() < 1e-9, "rosbags: target {got} vs {d}");
        assert_eq!(t["frame_id"], topics::FRAME_OPTICAL);
    }
    assert_eq!(py["raw_count"], count * per_target);
    assert_eq!(py["raw_before_first_target"], 0);
    assert_eq!(py["raw_after_target"], serde_json::json!(vec![per_target; count]));
    assert_eq!(py["mosaics"], serde_json::json!(["RGBN"]));
    assert_eq!(py["bit_depths"], serde_json::json!([12]));
    assert_eq!(py["encodings"], serde_json::json!(["mono16"]));
    assert_eq!(py["sizes"], serde_json::json!([[2048, 1088]]));
    assert_eq!(py["data_lengths"], serde_json::json!([2048 * 1088 * 2]));
    let seq: Vec<u64> = serde_json::from_value(py["sequences"].clone())?;
    assert!(seq.windows(2).all(|w| w[1] == w[0] + 1), "sequences +1: {seq:?}");
    let stamps: Vec<u64> = serde_json::from_value(py["stamps_ns"].clone())?;
    assert!(stamps.windows(2).all(|w| w[1] > w[0]));
    // Each target's stamp lies between the previous target's frames and its own.
    let t_ns: Vec<u64> = py_targets.iter().filter_map(|t| t["stamp_ns"].as_u64()).collect();
    for (i, &t) in t_ns.iter().enumerate() {
        assert!(t < stamps[i * per_target], "target {i} after its first frame");
        if i > 0 {
            assert!(t > stamps[i * per_target - 1], "target {i} before the previous target's frames");
        }
    }
    // Frames see the target: NIR signal present in every frame (reflectance ≥ 0.5).
    let nir: Vec<f64> = serde_json::from_value(py["nir_mean_dn"].clone())?;
    assert!(nir.iter().all(|&m| m > 400.0), "NIR means {nir:?}");
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 4. bad input

#[test]
fn bad_inputs_fail_with_located_messages() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let out_png = dir.path().join("x.png");
    let out_bag = dir.path().join("x.mcap");

    // A value that fails validation: file, line and dotted field.
    let bad = dir.path().join("bad_radius.toml");
    std::fs::write(
        &bad,
        "name = \"b\"\n[[objects]]\nkind = \"sphere\"\nposition_m = [0, 0, 1]\nradius_m = -0.1\n",
    )?;
    for args in [
        vec!["render", "--scene", s(&bad), "--output", s(&out_png)],
        vec!["capture", "--scene", s(&bad), "--output", s(&out_bag)],
    ] {
        let o = sim(&args)?;
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} succeeded");
        assert!(err.contains(&format!("{}:5:", bad.display())), "no file:line in {err}");
        assert!(err.contains("objects[0].radius_m"), "no field in {err}");
    }
    assert!(!out_bag.exists() && !out_png.exists(), "nothing written for a bad scene");

    // An unknown key (a typo): file, line and the key.
    let typo = dir.path().join("typo.toml");
    std::fs::write(&typo, "[[objects]]\nkind = \"sphere\"\nposition_m = [0, 0, 1]\nradius = 0.1\n")?;
    let o = sim(&["render", "--scene", s(&typo), "--output", s(&out_png)])?;
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains(&format!("{}:4:", typo.display())) && err.contains("`radius`"), "{err}");

    // A scene that does not exist: named, no panic.
    let missing = dir.path().join("missing.toml");
    let o = sim(&["render", "--scene", s(&missing), "--output", s(&out_png)])?;
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.toml"));

    // Unknown sub-range: the valid names are listed.
    let scene = ws("config/scenes/flat_1m.toml");
    let o = sim(&["render", "--scene", s(&scene), "--subrange", "nearest", "--output", s(&out_png)])?;
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("nearest") && err.contains("near, middle, far"), "{err}");

    // Out-of-range shift and a bad calibration request.
    let o = sim(&["render", "--scene", s(&scene), "--shift", "9", "--output", s(&out_png)])?;
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--shift 9"));
    let o = sim(&["calibration", "--output", s(&out_bag), "--near", "2.5", "--far", "2.2"])?;
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--near"));
    Ok(())
}
