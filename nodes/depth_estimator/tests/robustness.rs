//! The robustness matrix (issue 13): calibrate and estimate on captures of the simulated sensor
//! with physical parameters the estimator is not told, one at a time and jointly, and measure
//! per cell and sub-range on fronto-parallel flat targets: coverage (valid fraction of the
//! target's surface), σ against the shot-noise bound of the window used (central field), bias,
//! the confident-wrong fraction (valid pixels wrong by more than 5 %) and the fraction of errors
//! within 2σ.
//!
//! Expected values come from the simulator's ground-truth depth and from the analytic
//! shot-noise (Cramér–Rao) bound computed from the simulator's optics and noise settings of the
//! cell (`coax_sim::bound`), never from the estimator's output.
//!
//! `robustness_matrix_ci` runs a few representative cells and asserts the targets that hold;
//! `robustness_matrix_full` (ignored; `cargo test --release -p coax-depth-estimator --test
//! robustness -- --ignored --nocapture`) runs every cell and prints the table
//! (`COAX_MATRIX_CELLS=PRNU,joint` for only the cells whose names hold one of those words;
//! `COAX_MATRIX_WHERE=1` prints where each plane's wrong pixels lie, by image region and by
//! column at the sides).
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod support;

use coax_depth_estimator::{CalibrationConfig, Estimator, EstimatorConfig};
use coax_sim::{PlanOptions, Scene, SensorConfig, Simulator};
use std::sync::Arc;

/// One cell of the matrix: a change to the sensor the estimator is not told, and how the
/// calibration was captured.
struct Cell {
    name: &'static str,
    single_shift: bool,
    vary: fn(&mut SensorConfig),
}

fn none(_: &mut SensorConfig) {}
fn vignetting_15(s: &mut SensorConfig) {
    s.nonideal.vignetting_extra_at_corner = 0.15;
}
fn projector_50(s: &mut SensorConfig) {
    s.illumination.projector_corner_relative = 0.5;
}
/// The issue's unit: vignetting cos⁴ + 8 % and a projector at 50 % in the corners.
fn issue_field(s: &mut SensorConfig) {
    s.nonideal.vignetting_extra_at_corner = 0.08;
    s.illumination.projector_corner_relative = 0.5;
}
fn prnu_2(s: &mut SensorConfig) {
    s.sensor.prnu_rms = 0.02;
}
fn jitter_1(s: &mut SensorConfig) {
    s.illumination.projector_jitter_rms = 0.01;
}
fn ambient_10(s: &mut SensorConfig) {
    s.illumination.ambient_nir_e = 0.10 * s.illumination.projector_mean_e;
}
fn ambient_0(s: &mut SensorConfig) {
    s.illumination.ambient_nir_e = 0.0;
}
fn black_0(s: &mut SensorConfig) {
    s.sensor.black_level_dn = 0.0;
}
fn curvature_plus(s: &mut SensorConfig) {
    s.nonideal.field_curvature_dpt_at_corner = 0.1;
}
fn curvature_minus(s: &mut SensorConfig) {
    s.nonideal.field_curvature_dpt_at_corner = -0.1;
}
/// An anamorphic magnification of 1.15 that the DMD pattern does not pre-compensate.
fn anamorphic_115(s: &mut SensorConfig) {
    s.nonideal.anamorphic_factor = 1.15;
    s.nonideal.anamorphic_precompensation = false;
}
fn anamorphic_100(s: &mut SensorConfig) {
    s.nonideal.anamorphic_enabled = false;
}
fn rotation_plus(s: &mut SensorConfig) {
    s.nonideal.pattern_rotation_deg = 1.0;
}
fn rotation_minus(s: &mut SensorConfig) {
    s.nonideal.pattern_rotation_deg = -1.0;
}
/// Every variation at the end of its tolerance at once.
fn joint(s: &mut SensorConfig) {
    vignetting_15(s);
    projector_50(s);
    prnu_2(s);
    jitter_1(s);
    ambient_10(s);
    curvature_plus(s);
    anamorphic_115(s);
    rotation_plus(s);
}

const CELLS: &[Cell] = &[
    Cell { name: "baseline", single_shift: false, vary: none },
    Cell { name: "single-shift", single_shift: true, vary: none },
    Cell { name: "vignetting cos4+15%", single_shift: false, vary: vignetting_15 },
    Cell { name: "projector 50% corners", single_shift: false, vary: projector_50 },
    Cell { name: "issue field, single-shift", single_shift: true, vary: issue_field },
    Cell { name: "PRNU 2%", single_shift: false, vary: prnu_2 },
    Cell { name: "jitter 1%", single_shift: false, vary: jitter_1 },
    Cell { name: "ambient 10%", single_shift: false, vary: ambient_10 },
    Cell { name: "ambient 0%", single_shift: false, vary: ambient_0 },
    Cell { name: "black level 0 DN", single_shift: false, vary: black_0 },
    Cell { name: "field curvature +0.1 D", single_shift: false, vary: curvature_plus },
    Cell { name: "field curvature -0.1 D", single_shift: false, vary: curvature_minus },
    Cell { name: "anamorphic 1.15 uncompensated", single_shift: false, vary: anamorphic_115 },
    Cell { name: "anamorphic 1.0", single_shift: false, vary: anamorphic_100 },
    Cell { name: "rotation +1 deg", single_shift: false, vary: rotation_plus },
    Cell { name: "rotation -1 deg", single_shift: false, vary: rotation_minus },
    Cell { name: "joint, multi-shift", single_shift: false, vary: joint },
    Cell { name: "joint, single-shift", single_shift: true, vary: joint },
];

/// Flat targets inside each sub-range: (sub-range, depths m).
const PLANES: [(usize, &[f64]); 3] = [(0, &[0.36, 0.46]), (1, &[0.6, 0.85]), (2, &[1.1, 1.7])];

/// What one sub-range of one cell measured, over its planes (the worst plane for each figure).
#[derive(Debug, Clone, Copy)]
struct SubrangeResult {
    coverage: f64,
    sigma_over_bound: f64,
    bias_over_sigma: f64,
    confident_wrong: f64,
    within_2sigma: f64,
}

/// One cell's outcome: per sub-range results, or why calibration refused.
struct CellResult {
    name: &'static str,
    calibration: Result<Vec<String>, String>,
    subranges: Vec<SubrangeResult>,
}

/// Central field (half the width and height), where the on-axis shot-noise bound applies.
fn central(i: usize, w: usize, h: usize) -> bool {
    let (x, y) = (i % w, i / w);
    x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4
}

/// One plane: coverage over the whole target, σ / bound and bias on the central field,
/// confident-wrong and 2σ fractions over all valid pixels.
fn measure_plane(
    sensor: &SensorConfig,
    est: &mut Estimator,
    sub: usize,
    z_m: f64,
    seed: u64,
) -> SubrangeResult {
    let pid = sensor.subranges[sub].pattern_id;
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(z_m, 0.8), seed).unwrap();
    let frame = support::settled_frame(&mut sim, sub, pid, 0, 0.0, 1);
    let window = est.effective_window(&frame);
    let m = support::cells(&est.estimate(&frame).unwrap());
    let truth = sim.truth_depth_m(0.05);
    let (depth, sigma) = (m.expand(&m.depth_m), m.expand(&m.sigma_m));
    let (w, h) = (m.width, m.height);
    let (mut surface, mut valid, mut wrong, mut within) = (0usize, 0usize, 0usize, 0usize);
    let mut central_err = Vec::new();
    for i in 0..depth.len() {
        let t = f64::from(truth[i]);
        if !t.is_finite() {
            continue;
        }
        surface += 1;
        if !depth[i].is_finite() {
            continue;
        }
        valid += 1;
        let e = f64::from(depth[i]) - t;
        if (e / t).abs() > 0.05 {
            wrong += 1;
        }
        if e.abs() <= 2.0 * f64::from(sigma[i]) {
            within += 1;
        }
        if central(i, w, h) {
            central_err.push(e);
        }
    }
    if std::env::var_os("COAX_MATRIX_WHERE").is_some() {
        // where the wrong pixels are: counts on an 8 × 4 grid of the image, and their errors
        let mut grid = [[0usize; 8]; 4];
        let mut tot = [[0usize; 8]; 4];
        let mut errs = Vec::new();
        for i in 0..depth.len() {
            if !(depth[i].is_finite() && truth[i].is_finite()) {
                continue;
            }
            let (x, y) = (i % w * 8 / w, i / w * 4 / h);
            tot[y][x] += 1;
            let e = (f64::from(depth[i]) - f64::from(truth[i])) / f64::from(truth[i]);
            if e.abs() > 0.05 {
                grid[y][x] += 1;
                errs.push((e, f64::from(sigma[i]) / f64::from(truth[i])));
            }
        }
        eprintln!("sub {sub} z {z_m}: wrong per region (of valid):");
        for (g, t) in grid.iter().zip(&tot) {
            eprintln!(
                "  {}",
                g.iter().zip(t).map(|(a, b)| format!("{a:5}/{b:6}")).collect::<Vec<_>>().join(" ")
            );
        }
        let mut cols = vec![(0usize, 0usize); w / 4];
        for i in 0..depth.len() {
            if depth[i].is_finite() && truth[i].is_finite() {
                let c = &mut cols[(i % w) / 4];
                c.1 += 1;
                if (depth[i] - truth[i]).abs() > 0.05 * truth[i] {
                    c.0 += 1;
                }
            }
        }
        let show = |r: std::ops::Range<usize>| {
            r.map(|k| format!("{}:{}/{}", 4 * k, cols[k].0, cols[k].1)).collect::<Vec<_>>().join(" ")
        };
        eprintln!("  left columns  {}", show(0..12));
        eprintln!("  right columns {}", show(w / 4 - 12..w / 4));
        errs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let k = errs.len();
        if k > 0 {
            eprintln!(
                "  rel errors: min {:.3} median {:.3} max {:.3}; σ/z median {:.4}",
                errs[0].0,
                errs[k / 2].0,
                errs[k - 1].0,
                errs[k / 2].1
            );
        }
    }
    let n = central_err.len().max(1) as f64;
    let bias = central_err.iter().sum::<f64>() / n;
    let sd = (central_err.iter().map(|e| (e - bias).powi(2)).sum::<f64>() / n).sqrt();
    let bound = support::shot_noise_bound_m(sensor, sub, z_m, 0.8, window);
    SubrangeResult {
        coverage: valid as f64 / surface.max(1) as f64,
        sigma_over_bound: if central_err.is_empty() { f64::NAN } else { sd / bound },
        bias_over_sigma: if central_err.is_empty() { f64::NAN } else { bias.abs() / sd },
        confident_wrong: wrong as f64 / valid.max(1) as f64,
        within_2sigma: if valid == 0 { f64::NAN } else { within as f64 / valid as f64 },
    }
}

fn run_cell(cell: &Cell, seed: u64) -> CellResult {
    let mut sensor = support::sensor();
    (cell.vary)(&mut sensor);
    sensor.validate().unwrap();
    let opts = if cell.single_shift {
        PlanOptions { dark_frame: false, ..PlanOptions::single_shift() }
    } else {
        PlanOptions::default()
    };
    let t0 = std::time::Instant::now();
    let cal = support::calibrate_captures(
        &sensor,
        CalibrationConfig::default(),
        seed,
        support::CAL_DISTANCES,
        opts,
    );
    eprintln!("{}: calibrated in {:.0} s", cell.name, t0.elapsed().as_secs_f64());
    let (cal, report) = match cal {
        Ok(c) => c,
        Err(e) => {
            return CellResult { name: cell.name, calibration: Err(e.to_string()), subranges: Vec::new() };
        }
    };
    if let Some(g) = &report.pixel_gain {
        eprintln!(
            "{}: pixel gain rms {:.2} % (measured to {:.2} %), {}",
            cell.name,
            100.0 * g.rms,
            100.0 * g.measurement_rms,
            if g.stored { "stored" } else { "not stored" }
        );
    }
    let mut est = Estimator::new(Arc::new(cal), EstimatorConfig::default()).unwrap();
    let subranges = PLANES
        .iter()
        .map(|&(sub, depths)| {
            let planes: Vec<SubrangeResult> = depths
                .iter()
                .enumerate()
                .map(|(k, &z)| measure_plane(&sensor, &mut est, sub, z, seed + 100 + (sub * 10 + k) as u64))
                .collect();
            // the worst plane of the sub-range for each figure
            let worst = |f: fn(&SubrangeResult) -> f64, hi: bool| {
                planes.iter().map(f).fold(if hi { f64::NEG_INFINITY } else { f64::INFINITY }, |a, b| {
                    if b.is_nan() || a.is_nan() {
                        f64::NAN
                    } else if hi {
                        a.max(b)
                    } else {
                        a.min(b)
                    }
                })
            };
            SubrangeResult {
                coverage: worst(|r| r.coverage, false),
                sigma_over_bound: worst(|r| r.sigma_over_bound, true),
                bias_over_sigma: worst(|r| r.bias_over_sigma, true),
                confident_wrong: worst(|r| r.confident_wrong, true),
                within_2sigma: worst(|r| r.within_2sigma, false),
            }
        })
        .collect();
    CellResult { name: cell.name, calibration: Ok(report.warnings), subranges }
}

fn table(results: &[CellResult]) -> String {
    let mut t = String::from(
        "| cell | sub-range | coverage | σ/bound | |bias|/σ | wrong > 5 % | within 2σ |\n|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        match &r.calibration {
            Err(e) => t += &format!("| {} | – | calibration refused: {e} | | | | |\n", r.name),
            Ok(_) => {
                for (k, s) in r.subranges.iter().enumerate() {
                    t += &format!(
                        "| {} | {k} | {:.1} % | {:.2} | {:.2} | {:.3} % | {:.1} % |\n",
                        r.name,
                        100.0 * s.coverage,
                        s.sigma_over_bound,
                        s.bias_over_sigma,
                        100.0 * s.confident_wrong,
                        100.0 * s.within_2sigma
                    );
                }
            }
        }
    }
    t
}

/// Limits one cell is held to.
#[derive(Debug, Clone, Copy)]
struct Limits {
    coverage: f64,
    sigma_over_bound: f64,
    bias_over_sigma: f64,
    confident_wrong: f64,
}

/// The issue's targets (flat targets, every cell): ≥ 85 % valid, σ ≤ 1.25× the shot-noise
/// bound, |bias| ≤ σ/3, confident-wrong ≤ 0.5 %.
const ISSUE_TARGETS: Limits =
    Limits { coverage: 0.85, sigma_over_bound: 1.25, bias_over_sigma: 1.0 / 3.0, confident_wrong: 0.005 };

/// What failed of `limits` on one cell.
fn failures(r: &CellResult, limits: Limits) -> Vec<String> {
    let mut out = Vec::new();
    if let Err(e) = &r.calibration {
        out.push(format!("{}: calibration refused: {e}", r.name));
        return out;
    }
    for (k, s) in r.subranges.iter().enumerate() {
        if s.coverage.is_nan() || s.coverage < limits.coverage {
            out.push(format!(
                "{} sub-range {k}: coverage {:.1} % < {:.0} %",
                r.name,
                100.0 * s.coverage,
                100.0 * limits.coverage
            ));
        }
        if s.sigma_over_bound.is_nan() || s.sigma_over_bound > limits.sigma_over_bound {
            out.push(format!(
                "{} sub-range {k}: σ/bound {:.2} > {}",
                r.name, s.sigma_over_bound, limits.sigma_over_bound
            ));
        }
        if s.bias_over_sigma.is_nan() || s.bias_over_sigma > limits.bias_over_sigma {
            out.push(format!(
                "{} sub-range {k}: |bias|/σ {:.2} > {:.2}",
                r.name, s.bias_over_sigma, limits.bias_over_sigma
            ));
        }
        if s.confident_wrong.is_nan() || s.confident_wrong > limits.confident_wrong {
            out.push(format!(
                "{} sub-range {k}: {:.3} % wrong by > 5 % (limit {:.1} %)",
                r.name,
                100.0 * s.confident_wrong,
                100.0 * limits.confident_wrong
            ));
        }
    }
    out
}

/// A few representative cells, each held to the issue's targets where they hold today:
/// - the issue's unit (single-shift calibration, vignetting cos⁴ + 8 %, projector at 50 % in the
///   corners: before, two sub-ranges gave no depth at all) meets every target except coverage
///   in the far sub-range (81 %: the corners of the far planes fall below the signal test), so
///   it is held to 80 % there;
/// - every variation jointly meets coverage and bias; with the pixel gain map its σ is 1.24–1.39×
///   the shot-noise bound (≈ 1.7× before the map took the 2 % PRNU out), held to 1.5×; up to
///   1.6 % of the far sub-range's valid pixels are wrong by more than 5 % (the target is 0.5 %):
///   the outermost ≈ 50 columns at the far end of the sub-range (1.7 m), read ≈ 6 % far with σ
///   ≈ 2 % of z. Before the map their σ counted the PRNU and was over 3 %, so they were
///   rejected (1.0 % wrong then); the bias was there already. Held to 2 % so that it cannot
///   get worse unseen.
#[test]
fn robustness_matrix_ci() {
    let picks: [(&str, Limits); 2] = [
        ("issue field, single-shift", Limits { coverage: 0.80, ..ISSUE_TARGETS }),
        ("joint, single-shift", Limits { sigma_over_bound: 1.5, confident_wrong: 0.02, ..ISSUE_TARGETS }),
    ];
    let mut results = Vec::new();
    let mut failed = Vec::new();
    for (name, limits) in picks {
        let cell = CELLS.iter().find(|c| c.name == name).unwrap();
        let r = run_cell(cell, 2000);
        if let Ok(w) = &r.calibration {
            for w in w {
                eprintln!("{}: calibration warning: {w}", r.name);
            }
        }
        failed.extend(failures(&r, limits));
        for f in failures(&r, ISSUE_TARGETS) {
            eprintln!("issue target not met: {f}");
        }
        results.push(r);
    }
    let t = table(&results);
    eprintln!("{t}");
    assert!(failed.is_empty(), "{}\n{t}", failed.join("\n"));
}

/// Every cell (minutes): prints the matrix and which targets fail where.
#[test]
#[ignore]
fn robustness_matrix_full() {
    // COAX_MATRIX_CELLS="PRNU,joint" runs only the cells whose names contain one of the words
    let only: Vec<String> = std::env::var("COAX_MATRIX_CELLS")
        .map(|v| v.split(',').map(|s| s.trim().to_owned()).filter(|s| !s.is_empty()).collect())
        .unwrap_or_default();
    let mut results = Vec::new();
    for (k, c) in CELLS.iter().enumerate() {
        if !only.is_empty() && !only.iter().any(|o| c.name.contains(o.as_str())) {
            continue;
        }
        results.push(run_cell(c, 3000 + 10 * k as u64));
        eprintln!("{}", table(&results[results.len() - 1..]));
    }
    eprintln!("{}", table(&results));
    for r in &results {
        for f in failures(r, ISSUE_TARGETS) {
            eprintln!("issue target not met: {f}");
        }
    }
}
