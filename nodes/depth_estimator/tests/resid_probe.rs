//! Exploratory probe (ignored): residual of the window fit on a flat target vs the noise model.
#![allow(clippy::unwrap_used, clippy::needless_range_loop, clippy::type_complexity)]
mod support;

use coax_depth::{Calibration, Estimator, EstimatorConfig};
use coax_sim::{Scene, Simulator};
use std::sync::Arc;

#[test]
#[ignore]
fn resid_probe() {
    let cal =
        Arc::new(Calibration::load(&support::workspace().join("target/test-calibration.json")).unwrap());
    let sensor = support::sensor();
    let mut est = Estimator::new(cal.clone(), EstimatorConfig::default()).unwrap();
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(0.45, 0.8), 3).unwrap();
    let raw = support::settled_frame(&mut sim, 0, 0, 0, 0.0, 1);
    let (g, fits) = est.cell_fits(&raw, 32).unwrap();
    let pc = cal.pattern(0, 0).unwrap();
    let gx = &pc.shifts[0].grating_x;
    let gy = &pc.shifts[0].grating_y;
    eprintln!(
        "x: a {:.6} b {:.6}  y: a {:.6} b {:.6}; corr x max {:.3} y max {:.3}",
        gx.alpha_cpp,
        gx.beta_cpp,
        gy.alpha_cpp,
        gy.beta_cpp,
        gx.correction_rad.iter().fold(0.0f64, |a, b| a.max(b.abs())),
        gy.correction_rad.iter().fold(0.0f64, |a, b| a.max(b.abs()))
    );
    for &(fx, fy) in &[(0.5, 0.5), (0.25, 0.5), (0.75, 0.25), (0.1, 0.1), (0.9, 0.9)] {
        let (i, j) = (((g.cols() as f64) * fx) as usize, ((g.rows() as f64) * fy) as usize);
        let f = fits[j * g.cols() + i].unwrap();
        eprintln!(
            "cell ({i},{j}): mean {:.1} resid {:.1} expected {:.1} ratio {:.2} ax {:.1} ay {:.1}",
            f.mean,
            f.residual_var,
            cal.noise.variance(f.mean),
            f.residual_ratio,
            f.a_x,
            f.a_y
        );
    }
}

#[test]
#[ignore]
fn grating_probe() {
    let sensor = support::sensor();
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(0.45, 0.8), 3).unwrap();
    let raw = support::settled_frame(&mut sim, 0, 0, 0, 0.0, 1);
    let m = coax_depth::mosaic::RawMosaic::from_raw_frame(&raw).unwrap();
    let plane = m.nir_plane();
    let (w, h) = (m.nir_width(), m.nir_height());
    let (a, b, amp) = coax_depth::phase::find_grating(&plane, w, h, coax_depth::phase::Axis::X, 6.0, 80.0);
    eprintln!(
        "x grating: a {a:.6} b {b:.7} amp {amp:.1} (rotation 0.2° → b ≈ {:.7})",
        a * 0.2f64.to_radians().tan()
    );
    let (a, b, amp) = coax_depth::phase::find_grating(&plane, w, h, coax_depth::phase::Axis::Y, 6.0, 80.0);
    eprintln!("y grating: a {a:.7} b {b:.6} amp {amp:.1}");
}

#[test]
#[ignore]
fn scene_probe() {
    let cal =
        Arc::new(Calibration::load(&support::workspace().join("target/test-calibration.json")).unwrap());
    let sensor = support::sensor();
    let name = std::env::var("SCENE").unwrap_or("low_albedo.toml".into());
    let mut est = Estimator::new(cal.clone(), EstimatorConfig::default()).unwrap();
    let mut sim = Simulator::new(sensor.clone(), support::scene(&name), 5).unwrap();
    let truth = sim.truth_depth_m(0.0).to_vec();
    for sub in 0..3 {
        let pid = sensor.subranges[sub].pattern_id;
        let raw = support::settled_frame(&mut sim, sub, pid, 0, 0.1 * sub as f64, 1);
        let r = est.estimate(&raw).unwrap();
        let s = support::error_stats(&r.depth_m, &r.sigma_m, &truth, |_| true);
        eprintln!(
            "sub {sub}: valid {:.4} bias {:.1} mm sd {:.1} mm σ {:.1} zsd {:.2} wrong5 {:.4} rejects {:?}",
            s.valid_fraction,
            s.bias_m * 1e3,
            s.sd_m * 1e3,
            s.mean_sigma_m * 1e3,
            s.z_score_sd,
            s.wrong_5pct_fraction,
            est.last_rejects
        );
        // where are the wrong ones?
        let (w, h) = (r.width, r.height);
        let mut xs = Vec::new();
        for i in 0..w * h {
            if r.depth_m[i].is_finite()
                && truth[i].is_finite()
                && ((r.depth_m[i] - truth[i]) / truth[i]).abs() > 0.05
            {
                xs.push((i % w, i / w, r.depth_m[i], truth[i], r.sigma_m[i]));
            }
        }
        for x in xs.iter().step_by((xs.len() / 8).max(1)).take(8) {
            eprintln!("   wrong at {:?}", x);
        }
    }
}

#[test]
#[ignore]
fn multishot_probe() {
    let cal =
        Arc::new(Calibration::load(&support::workspace().join("target/test-calibration.json")).unwrap());
    let sensor = support::sensor();
    let name = std::env::var("SCENE").unwrap_or("textured.toml".into());
    let mut est = Estimator::new(cal.clone(), EstimatorConfig::default()).unwrap();
    let mut sim = Simulator::new(sensor.clone(), support::scene(&name), 21).unwrap();
    let truth = sim.truth_depth_m(0.0).to_vec();
    for sub in 0..3 {
        let pid = sensor.subranges[sub].pattern_id;
        let k = sensor.patterns[usize::from(pid)].shift_count;
        let t0 = sub as f64;
        let frames: Vec<_> = (0..k)
            .map(|s| support::settled_frame(&mut sim, sub, pid, s, t0 + 0.01 * f64::from(s), u64::from(s)))
            .collect();
        let refs: Vec<_> = frames.iter().collect();
        let r = est.estimate_multishot(&refs).unwrap();
        let s = support::error_stats(&r.depth_m, &r.sigma_m, &truth, |_| true);
        eprintln!(
            "sub {sub}: valid {:.4} bias {:.1} mm sd {:.1} mm σ {:.1} zsd {:.2} wrong5 {:.4} rejects {:?}",
            s.valid_fraction,
            s.bias_m * 1e3,
            s.sd_m * 1e3,
            s.mean_sigma_m * 1e3,
            s.z_score_sd,
            s.wrong_5pct_fraction,
            est.last_rejects
        );
        let (w, h) = (r.width, r.height);
        let mut xs = Vec::new();
        for i in 0..w * h {
            if r.depth_m[i].is_finite()
                && truth[i].is_finite()
                && ((r.depth_m[i] - truth[i]) / truth[i]).abs() > 0.05
            {
                xs.push((i % w, i / w, r.depth_m[i], truth[i], r.sigma_m[i]));
            }
        }
        for x in xs.iter().step_by((xs.len() / 10).max(1)).take(10) {
            eprintln!("   wrong at {:?}", x);
        }
    }
}
