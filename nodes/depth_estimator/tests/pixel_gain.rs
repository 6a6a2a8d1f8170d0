//! The pixel gain map (issue 13's PRNU cell): calibration measures each pixel's response from
//! the flat-target captures, the estimator folds it into the flat field, and σ comes back to
//! the shot-noise bound. The expected values are independent of the estimator: the simulator's
//! own response map (`coax_sim::pixel_response`) and the analytic shot-noise bound
//! (`coax_sim::bound`).
#![allow(clippy::unwrap_used, clippy::needless_range_loop)]
mod support;

use coax_depth_estimator::{Calibration, CalibrationConfig, Estimator, EstimatorConfig};
use coax_sim::{PlanOptions, Scene, SensorConfig, Simulator};
use std::sync::Arc;

/// Central field (half the width and height), where the on-axis shot-noise bound applies.
fn central(i: usize, w: usize, h: usize) -> bool {
    let (x, y) = (i % w, i / w);
    x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4
}

/// Per sub-range, one fronto-parallel plane: (sd of the central field's error / shot-noise
/// bound, fraction of the valid pixels' errors within 2σ).
fn sigma_over_bound(sensor: &SensorConfig, cal: &Calibration, seed: u64) -> Vec<(f64, f64)> {
    let mut est = Estimator::new(Arc::new(cal.clone()), EstimatorConfig::default()).unwrap();
    [(0usize, 0.42), (1, 0.7), (2, 1.3)]
        .iter()
        .map(|&(sub, z_m)| {
            let pid = sensor.subranges[sub].pattern_id;
            let mut sim =
                Simulator::new(sensor.clone(), Scene::flat_target(z_m, 0.8), seed + sub as u64).unwrap();
            let frame = support::settled_frame(&mut sim, sub, pid, 0, 0.0, 1);
            let window = est.effective_window(&frame);
            let m = support::cells(&est.estimate(&frame).unwrap());
            let (depth, sigma) = (m.expand(&m.depth_m), m.expand(&m.sigma_m));
            let truth = sim.truth_depth_m(0.05);
            let (mut errs, mut valid, mut within) = (Vec::new(), 0usize, 0usize);
            for i in 0..depth.len() {
                if !(depth[i].is_finite() && truth[i].is_finite()) {
                    continue;
                }
                let e = f64::from(depth[i]) - f64::from(truth[i]);
                valid += 1;
                if e.abs() <= 2.0 * f64::from(sigma[i]) {
                    within += 1;
                }
                if central(i, m.width, m.height) {
                    errs.push(e);
                }
            }
            let n = errs.len().max(1) as f64;
            let mean = errs.iter().sum::<f64>() / n;
            let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
            let bound = support::shot_noise_bound_m(sensor, sub, z_m, 0.8, window);
            (sd / bound, within as f64 / valid.max(1) as f64)
        })
        .collect()
}

/// The measured map against the simulator's response over the measured pixels (those whose
/// gain is not exactly 1): (rms of the truth's deviation, rms of the map's error, correlation).
fn against_truth(sensor: &SensorConfig, cal: &Calibration) -> (f64, f64, f64) {
    let map = cal.pixel_gain.as_ref().unwrap();
    let truth = coax_sim::pixel_response(&sensor.sensor);
    assert_eq!(truth.len(), map.gain.len());
    let idx: Vec<usize> = (0..truth.len()).filter(|&i| map.gain[i] != 1.0).collect();
    let n = idx.len() as f64;
    let mt = idx.iter().map(|&i| f64::from(truth[i])).sum::<f64>() / n;
    let (mut st, mut sg, mut stg, mut se) = (0.0, 0.0, 0.0, 0.0);
    for &i in &idx {
        let t = f64::from(truth[i]) / mt - 1.0;
        let g = f64::from(map.gain[i]) - 1.0;
        st += t * t;
        sg += g * g;
        stg += t * g;
        se += (g - t) * (g - t);
    }
    ((st / n).sqrt(), (se / n).sqrt(), stg / (st * sg).sqrt())
}

/// Calibrate `sensor` from captures made with `opts`, require a stored map, and compare it with
/// the unit's response: (calibration, its gain report, (truth rms, map error rms, correlation)).
fn calibrated_map(
    sensor: &SensorConfig,
    seed: u64,
    opts: PlanOptions,
    label: &str,
) -> (Calibration, coax_depth_estimator::PixelGainReport, (f64, f64, f64)) {
    let (cal, report) =
        support::calibrate_captures(sensor, CalibrationConfig::default(), seed, support::CAL_DISTANCES, opts)
            .unwrap();
    let r = report.pixel_gain.unwrap();
    eprintln!("{label}: {r:?}");
    assert!(r.stored, "{r:?}");
    let (truth_rms, error_rms, correlation) = against_truth(sensor, &cal);
    eprintln!(
        "map vs the unit: truth rms {:.3} %, map error rms {:.3} %, correlation {correlation:.4}, {} pixels",
        100.0 * truth_rms,
        100.0 * error_rms,
        r.pixels
    );
    (cal, r, (truth_rms, error_rms, correlation))
}

fn prnu_sensor() -> SensorConfig {
    let mut s = support::sensor();
    s.sensor.prnu_rms = 0.02;
    s.validate().unwrap();
    s
}

/// Multi-shift calibration of a unit with 2 % PRNU: the map matches the unit's response and
/// σ returns to the bound; without the map (same curves, the noise model as first fitted) σ
/// is ≈ 1.6× the bound.
#[test]
fn a_units_prnu_is_measured_and_taken_out() {
    let sensor = prnu_sensor();
    let (cal, r, (truth_rms, error_rms, correlation)) =
        calibrated_map(&sensor, 61, PlanOptions::default(), "multi-shift");
    assert!(correlation > 0.97, "correlation {correlation}");
    assert!(error_rms < 0.2 * truth_rms, "error {error_rms} vs truth {truth_rms}");
    assert!((r.rms / truth_rms - 1.0).abs() < 0.1, "reported rms {} vs the unit's {truth_rms}", r.rms);

    let with = sigma_over_bound(&sensor, &cal, 700);
    let mut without_cal = cal.clone();
    without_cal.pixel_gain = None;
    without_cal.noise.var_per_dn2 = r.var_per_dn2_before;
    let without = sigma_over_bound(&sensor, &without_cal, 700);
    for (sub, (w, wo)) in with.iter().zip(&without).enumerate() {
        eprintln!(
            "sub-range {sub}: σ/bound {:.2} with the map, {:.2} without; within 2σ {:.1} % / {:.1} %",
            w.0,
            wo.0,
            100.0 * w.1,
            100.0 * wo.1
        );
    }
    for (sub, (w, wo)) in with.iter().zip(&without).enumerate() {
        assert!(w.0 <= 1.25, "sub-range {sub}: σ/bound {:.2} with the map (target ≤ 1.25)", w.0);
        assert!(
            wo.0 > 1.3,
            "sub-range {sub}: σ/bound {:.2} without the map: the test no longer sees PRNU",
            wo.0
        );
        assert!((0.93..=0.975).contains(&w.1), "sub-range {sub}: {:.1} % within 2σ", 100.0 * w.1);
    }
}

/// A single-shift capture cannot average the pattern away, but the map comes from each window's
/// model, not from a mean: it is measured there too.
#[test]
fn a_single_shift_capture_measures_the_map_too() {
    let sensor = prnu_sensor();
    let opts = PlanOptions { dark_frame: false, ..PlanOptions::single_shift() };
    let (cal, _, (_, _, correlation)) = calibrated_map(&sensor, 62, opts, "single-shift");
    assert!(correlation > 0.9, "correlation {correlation}");
    let with = sigma_over_bound(&sensor, &cal, 800);
    for (sub, w) in with.iter().enumerate() {
        eprintln!("sub-range {sub}: σ/bound {:.2}, within 2σ {:.1} %", w.0, 100.0 * w.1);
        assert!(w.0 <= 1.25, "sub-range {sub}: σ/bound {:.2} (target ≤ 1.25)", w.0);
    }
}

/// A unit without PRNU gets no map (and the file stays as it was), and a map survives the
/// file round trip; a map of the wrong size is refused by name.
#[test]
fn no_prnu_no_map_and_the_file_round_trips() {
    let cal = support::default_calibration();
    assert!(
        cal.pixel_gain.is_none(),
        "a unit without PRNU got a gain map of rms {:?}",
        cal.pixel_gain.as_ref().map(|g| g.rms)
    );
    let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
    let mut with = (*cal).clone();
    let gain: Vec<f32> = (0..w * h).map(|i| 1.0 + 0.01 * ((i % 7) as f32 - 3.0)).collect();
    with.pixel_gain = Some(coax_depth_estimator::PixelGain {
        width: w,
        height: h,
        rms: 0.02,
        measurement_rms: 0.001,
        gain,
    });
    let text = serde_json::to_string(&with).unwrap();
    let back = Calibration::from_json(&text).unwrap();
    let (a, b) = (&with.pixel_gain.as_ref().unwrap().gain, &back.pixel_gain.as_ref().unwrap().gain);
    assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 2e-5));
    let mut wrong = with.clone();
    wrong.pixel_gain.as_mut().unwrap().width = w - 1;
    let err = Calibration::from_json(&serde_json::to_string(&wrong).unwrap()).unwrap_err();
    assert!(err.contains("pixel gain map is"), "{err}");
    let bad = text.replacen("\"gain_minus_one_q16_le_base64\":\"", "\"gain_minus_one_q16_le_base64\":\"!", 1);
    let err = Calibration::from_json(&bad).unwrap_err();
    assert!(err.contains("pixel gain map: not base64"), "{err}");
}
