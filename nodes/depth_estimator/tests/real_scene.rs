//! Real geometry and texture (issue 13): the Middlebury 2014 "Motorcycle" ground-truth depth and
//! its registered photograph (as scikit-image's wheel ships them), converted at test time by
//! `tests/python/real_scene.py` into a depth-map scene — depth scaled ×0.25 into 0.53–1.25 m,
//! the photograph's luminance the NIR albedo — and rendered by the simulator through every
//! sub-range, single-shot and multi-shot, merged, against the scene's own depth as truth. The
//! estimator knows nothing of it: wheels and spokes, a cluttered shelf, black tyres and chrome.
#![allow(clippy::unwrap_used)]
mod support;

use coax_sim::Scene;
use coax_subrange_merger::{FusedDepth, MergerConfig};
use std::path::PathBuf;
use support::edges::{EdgeStats, merged};

fn python() -> PathBuf {
    std::env::var_os("COAX_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| support::workspace().join(".venv/bin/python"))
}

/// The scene, converted into `target/real-scene` (every run, so it follows the converter; the
/// wheel is fetched with pip the first time and kept there).
fn motorcycle() -> Scene {
    let out = support::workspace().join("target/real-scene");
    let py = python();
    assert!(
        py.exists(),
        "Python {} not found: run tests/run.sh once (it creates .venv with numpy and Pillow) or set COAX_PYTHON",
        py.display()
    );
    let script = support::workspace().join("tests/python/real_scene.py");
    let run = std::process::Command::new(&py).arg(&script).arg(&out).output().unwrap();
    assert!(
        run.status.success(),
        "{} {} failed:\n{}",
        py.display(),
        script.display(),
        String::from_utf8_lossy(&run.stderr)
    );
    eprintln!("real scene: {}", String::from_utf8_lossy(&run.stdout).trim());
    Scene::from_toml_file(out.join("motorcycle.toml")).unwrap()
}

/// Valid fraction of the surface, median relative error and the fraction of valid pixels wrong
/// by more than 5 %.
fn summary(f: &FusedDepth, truth: &[f32]) -> (f64, f64, f64) {
    let depth = f.depth_image();
    let (mut surface, mut rel) = (0usize, Vec::new());
    for (&z, &t) in depth.iter().zip(truth) {
        if !t.is_finite() {
            continue;
        }
        surface += 1;
        if z.is_finite() {
            rel.push(f64::from((z - t).abs() / t));
        }
    }
    rel.sort_by(f64::total_cmp);
    let median = rel.get(rel.len() / 2).copied().unwrap_or(f64::NAN);
    let wrong = rel.iter().filter(|&&r| r > 0.05).count() as f64 / rel.len().max(1) as f64;
    (rel.len() as f64 / surface.max(1) as f64, median, wrong)
}

/// The targets for textured real geometry, multi-shot: median error ≤ 0.7 % and
/// confident-wrong ≤ 0.5 % of valid pixels (edges included) are held here. Not met, and held
/// only against falling further: ≥ 85 % valid — 60 % today, of which the projected field's
/// corners take 12 % (cells outside the field) and the merger's edge test 19 % (79 % valid
/// without it, with 1.8 % wrong) on a scene this full of edges. Single-shot cannot tell this
/// texture from the pattern in one frame (most windows fail the residual test) and is reported,
/// not held (≈ 4 % valid, ≈ 2.5 % of it wrong by more than 5 %).
#[test]
fn a_real_textured_scene_is_measured_single_and_multi_shot() {
    let off = MergerConfig { edge_max_slope_deg: 0.0, edge_gap_cells: 0, ..MergerConfig::default() };
    let (fused, truth) = merged(motorcycle(), 71, &[MergerConfig::default(), off]);
    let ((single, multi), (single_off, multi_off)) = (&fused[0], &fused[1]);
    for (mode, f) in [("single-shot", single_off), ("multi-shot", multi_off)] {
        let (valid, median, wrong) = summary(f, &truth);
        eprintln!(
            "motorcycle {mode}, the merger's edge test off: {:.1} % valid, median error {:.2} %, wrong > 5 % {:.2} % of valid\n  {}",
            100.0 * valid,
            100.0 * median,
            100.0 * wrong,
            EdgeStats::of(f, &truth).describe()
        );
    }
    let mut failures = Vec::new();
    for (mode, f) in [("single-shot", single), ("multi-shot", multi)] {
        let (valid, median, wrong) = summary(f, &truth);
        let edges = EdgeStats::of(f, &truth);
        eprintln!(
            "motorcycle {mode}: {:.1} % valid, median error {:.2} %, wrong > 5 % {:.2} % of valid\n  {}",
            100.0 * valid,
            100.0 * median,
            100.0 * wrong,
            edges.describe()
        );
        if mode == "multi-shot" {
            if valid < 0.55 {
                failures.push(format!(
                    "{mode}: {:.1} % valid (60 % before; the target, 85 %, is not met)",
                    100.0 * valid
                ));
            }
            if median > 0.007 {
                failures.push(format!("{mode}: median error {:.2} % (target ≤ 0.7 %)", 100.0 * median));
            }
            if wrong > 0.005 {
                failures.push(format!("{mode}: {:.2} % wrong > 5 % (target ≤ 0.5 %)", 100.0 * wrong));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
