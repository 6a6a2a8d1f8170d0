//! Accuracy against simulated ground truth (issue: depth from astigmatic contrast).
//!
//! A calibration is built once from simulated flat-target captures through the public API; then
//! scenes are rendered and estimated. Expected values come from the simulator's truth depth and
//! from a shot-noise (Cramér–Rao) bound computed from the simulator's optics and noise settings
//! (`support::shot_noise_bound_m`), never from the estimator's own output.
#![allow(clippy::unwrap_used, clippy::needless_range_loop, clippy::type_complexity)]
mod support;

use coax_depth_estimator::{Calibration, DepthError, Estimator, EstimatorConfig, FitBasis, Precision};
use coax_sim::{Scene, Simulator};
use coax_subrange_merger::{Merger, MergerConfig};
use support::{error_stats, settled_frame};

fn estimator(cfg: EstimatorConfig) -> Estimator {
    Estimator::new(support::default_calibration(), cfg).unwrap()
}

/// Central field (half the width and height): vignetting-free enough for the on-axis bound.
fn central(w: usize, h: usize) -> impl Fn(usize) -> bool {
    move |i| {
        let (x, y) = (i % w, i / w);
        x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4
    }
}

/// Fronto-parallel planes inside each sub-range's design interval (between its two foci):
/// σ_z within 1.5× of the shot-noise bound for the window used, bias below σ/3, and σ honest.
#[test]
fn fronto_parallel_planes_meet_the_shot_noise_bound() {
    let sensor = support::sensor();
    let mut est = estimator(EstimatorConfig::default());
    let cases: [(usize, &[f64]); 3] =
        [(0, &[0.35, 0.42, 0.5]), (1, &[0.45, 0.6, 0.8, 0.95]), (2, &[0.75, 1.0, 1.4, 2.0])];
    let mut table = String::from("sub  z_m   window  valid  bias_mm  sd_mm  bound_mm  ratio  z-sd\n");
    let mut failures = Vec::new();
    for (sub, depths) in cases {
        let pid = sensor.subranges[sub].pattern_id;
        for &z in depths {
            let mut sim =
                Simulator::new(sensor.clone(), Scene::flat_target(z, 0.8), 11 + sub as u64).unwrap();
            let frame = settled_frame(&mut sim, sub, pid, 0, 0.0, 1);
            let window = est.effective_window(&frame);
            let m = support::cells(&est.estimate(&frame).unwrap());
            let truth = sim.truth_depth_m(0.05);
            let (depth, sigma) = (m.expand(&m.depth_m), m.expand(&m.sigma_m));
            let s = error_stats(&depth, &sigma, &truth, central(m.width, m.height));
            let bound = support::shot_noise_bound_m(&sensor, sub, z, 0.8, window);
            table += &format!(
                "{sub}    {z:.2}  {window:>6}  {:.3}  {:+7.2}  {:5.2}  {:8.2}  {:5.2}  {:.2}\n",
                s.valid_fraction,
                s.bias_m * 1e3,
                s.sd_m * 1e3,
                bound * 1e3,
                s.sd_m / bound,
                s.z_score_sd
            );
            if s.valid_fraction < 0.9 {
                failures.push(format!(
                    "sub {sub} z {z}: only {:.3} of the central field valid",
                    s.valid_fraction
                ));
            }
            if s.sd_m > 1.5 * bound {
                failures.push(format!(
                    "sub {sub} z {z}: sd {:.2} mm > 1.5 × bound {:.2} mm",
                    s.sd_m * 1e3,
                    bound * 1e3
                ));
            }
            if s.bias_m.abs() > s.sd_m / 3.0 {
                failures.push(format!("sub {sub} z {z}: bias {:.2} mm > σ/3", s.bias_m * 1e3));
            }
            if !(0.67..=1.5).contains(&s.z_score_sd) {
                failures.push(format!("sub {sub} z {z}: reported σ is off (z-score sd {:.2})", s.z_score_sd));
            }
        }
    }
    eprintln!("{table}");
    assert!(failures.is_empty(), "{}\n{table}", failures.join("\n"));
}

/// Estimate every sub-range of a scene (shift 0, single shot) and merge.
fn merged(scene: Scene, seed: u64, cfg: EstimatorConfig) -> (coax_subrange_merger::FusedDepth, Vec<f32>) {
    let sensor = support::sensor();
    let mut est = estimator(cfg);
    let mut sim = Simulator::new(sensor.clone(), scene, seed).unwrap();
    let mut merger = Merger::new(MergerConfig::default());
    for sub in 0..sensor.subranges.len() {
        let pid = sensor.subranges[sub].pattern_id;
        let frame = settled_frame(&mut sim, sub, pid, 0, 0.1 * sub as f64, sub as u64);
        let r = est.estimate(&frame).unwrap();
        merger.push(&support::for_merger(r)).unwrap();
    }
    let fused = merger.fuse().unwrap();
    (fused, sim.truth_depth_m(0.0).to_vec())
}

fn check_scene(name: &str, min_valid: f64) {
    let (f, truth) = merged(support::scene(name), 5, EstimatorConfig::default());
    let s = error_stats(&f.depth_image(), &f.sigma_image(), &truth, |_| true);
    eprintln!("{name}: {s:?}");
    assert!(s.valid_fraction >= min_valid, "{name}: valid fraction {:.3} < {min_valid}", s.valid_fraction);
    assert!(s.median_rel <= 0.01, "{name}: median relative error {:.4} > 1 %", s.median_rel);
    assert!(
        s.wrong_5pct_fraction <= 0.005,
        "{name}: {:.4} of pixels valid but > 5 % wrong",
        s.wrong_5pct_fraction
    );
}

#[test]
fn tilted_plane_median_error_below_one_percent() {
    check_scene("tilted_plane.toml", 0.5);
}

#[test]
fn stepped_scene_median_error_below_one_percent() {
    check_scene("stepped.toml", 0.5);
}

/// A wall beyond every sub-range: no confident wrong depth.
#[test]
fn out_of_range_wall_gives_no_wrong_depth() {
    let (f, truth) = merged(support::scene("wall_3m.toml"), 6, EstimatorConfig::default());
    let s = error_stats(&f.depth_image(), &f.sigma_image(), &truth, |_| true);
    eprintln!("wall_3m: {s:?}");
    assert!(
        s.wrong_5pct_fraction <= 0.005,
        "wall at 3 m: {:.4} of pixels wrong by > 5 %",
        s.wrong_5pct_fraction
    );
}

/// 3 % albedo: correct depth with an honest σ, or NaN.
#[test]
fn low_albedo_is_correct_or_absent() {
    let (f, truth) = merged(support::scene("low_albedo.toml"), 7, EstimatorConfig::default());
    let s = error_stats(&f.depth_image(), &f.sigma_image(), &truth, |_| true);
    eprintln!("low_albedo: {s:?}");
    assert!(s.wrong_5pct_fraction <= 0.005, "3 % albedo: {:.4} wrong by > 5 %", s.wrong_5pct_fraction);
    if s.count > 1000 {
        assert!(s.z_score_sd <= 1.5, "3 % albedo: σ understated (z-score sd {:.2})", s.z_score_sd);
        assert!(s.bias_m.abs() <= s.sd_m / 3.0 + 1e-4, "3 % albedo: bias {:.2} mm", s.bias_m * 1e3);
    }
}

/// The paper's 20 c/deg pattern aliases and makes q non-monotonic: calibration must refuse it,
/// and the estimator has no curve to map such frames with.
#[test]
fn paper_20cpd_pattern_is_refused() {
    let mut sensor = support::sensor();
    let stress = sensor.patterns.iter().position(|p| p.name == "paper_20cpd_sine").unwrap() as u16;
    for sr in &mut sensor.subranges {
        sr.pattern_id = stress;
    }
    let cfg = coax_depth_estimator::CalibrationConfig::default();
    let err = support::calibrate_with(&sensor, cfg, 77, 14).unwrap_err();
    let text = err.to_string();
    eprintln!("{text}");
    assert!(matches!(err, DepthError::Calibration(_)), "{text}");
    // refused because q is not monotone, or (issue 13) because the aliased pattern is not two
    // gratings the model can fit, so no window of it counts as inside the projected field
    assert!(text.contains("monotone") || text.contains("explains none"), "{text}");
    // Frames of that pattern under the default calibration: no depth, a clear error.
    let default = support::sensor();
    let mut sim = Simulator::new(default.clone(), Scene::flat_target(1.0, 0.8), 3).unwrap();
    let frame = settled_frame(&mut sim, 1, stress, 0, 0.0, 9);
    let mut est = estimator(EstimatorConfig::default());
    assert!(matches!(est.estimate(&frame), Err(DepthError::NotCalibrated { .. })));
}

/// NIR texture at pattern-like frequencies: single shot may reject but never lies; multi-shot
/// (K phase-shifted frames) separates texture from modulation per pixel.
#[test]
fn textured_scene_single_shot_rejects_multishot_recovers() {
    let sensor = support::sensor();
    let scene = support::scene("textured.toml");
    let mut est = estimator(EstimatorConfig::default());
    let mut sim = Simulator::new(sensor.clone(), scene, 21).unwrap();
    let truth = sim.truth_depth_m(0.0).to_vec();
    let mut single = Merger::new(MergerConfig::default());
    let mut multi = Merger::new(MergerConfig::default());
    for sub in 0..sensor.subranges.len() {
        let frames = support::shift_set(&mut sim, &sensor, sub, sub as f64);
        let r1 = est.estimate(&frames[0]).unwrap();
        let refs: Vec<_> = frames.iter().collect();
        let rk = est.estimate_multishot(&refs).unwrap();
        for (m, r) in [(&mut single, r1), (&mut multi, rk)] {
            m.push(&support::for_merger(r)).unwrap();
        }
    }
    let s1 = single.fuse().unwrap();
    let sk = multi.fuse().unwrap();
    let e1 = error_stats(&s1.depth_image(), &s1.sigma_image(), &truth, |_| true);
    let ek = error_stats(&sk.depth_image(), &sk.sigma_image(), &truth, |_| true);
    eprintln!("textured single-shot: {e1:?}\ntextured multi-shot: {ek:?}");
    assert!(e1.wrong_5pct_fraction <= 0.005, "single shot lies on texture: {:.4}", e1.wrong_5pct_fraction);
    assert!(ek.wrong_5pct_fraction <= 0.005, "multi-shot lies on texture: {:.4}", ek.wrong_5pct_fraction);
    assert!(ek.median_rel <= 0.01, "multi-shot median relative error {:.4}", ek.median_rel);
    assert!(ek.valid_fraction > e1.valid_fraction, "multi-shot should recover textured pixels");
}

/// Frames whose lens was moving, or sits at another power than calibrated, are refused.
#[test]
fn unsettled_or_detuned_lens_is_refused() {
    let sensor = support::sensor();
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(0.8, 0.8), 4).unwrap();
    let mut frame = settled_frame(&mut sim, 1, sensor.subranges[1].pattern_id, 0, 0.0, 1);
    let mut est = estimator(EstimatorConfig::default());
    assert!(est.estimate(&frame).is_ok());
    frame.lens_settled = false;
    assert!(matches!(est.estimate(&frame), Err(DepthError::LensState { .. })));
    frame.lens_settled = true;
    frame.lens_power_dpt += 0.05;
    let err = est.estimate(&frame).unwrap_err();
    assert!(err.to_string().contains("differs from the calibrated"), "{err}");
}

/// Saturated, all-zero and denormal-level frames: no panic, no depth.
#[test]
fn degenerate_frames_give_no_depth() {
    let sensor = support::sensor();
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(0.8, 0.8), 4).unwrap();
    let template = settled_frame(&mut sim, 1, sensor.subranges[1].pattern_id, 0, 0.0, 1);
    let mut est = estimator(EstimatorConfig::default());
    let n = template.image.data.len() / 2;
    let mut s = 12345u32;
    let fills: [(&str, Box<dyn FnMut(usize) -> u16>); 4] = [
        ("saturated", Box::new(|_| 4095)),
        ("zero", Box::new(|_| 0)),
        (
            "denormal-level",
            Box::new(move |_| {
                s = s.wrapping_mul(1_103_515_245).wrapping_add(12345);
                ((s >> 16) % 2) as u16
            }),
        ),
        ("constant", Box::new(|_| 1000)),
    ];
    for (name, mut fill) in fills {
        let mut f = template.clone();
        let samples: Vec<u16> = (0..n).map(&mut fill).collect();
        f.image = coax_msgs::image::mono16(f.image.header.clone(), f.image.width, f.image.height, &samples);
        let r = support::cells(&est.estimate(&f).unwrap());
        assert_eq!(r.valid_pixels, 0, "{name} frame produced depth");
        assert!(r.depth_m.iter().all(|z| z.is_nan()), "{name}");
    }
}

/// One settled frame of the stepped scene in the middle sub-range (the frame the agreement
/// tests compare configurations on).
fn stepped_middle_frame() -> coax_msgs::coax_msgs::RawFrame {
    let sensor = support::sensor();
    let mut sim = Simulator::new(sensor.clone(), support::scene("stepped.toml"), 8).unwrap();
    settled_frame(&mut sim, 1, sensor.subranges[1].pattern_id, 0, 0.0, 1)
}

/// The AVX2 copies of the kernels (accumulation, column and window sums, row fit, the per-cell
/// tests and curve) and their baseline copies give the same estimate bit for bit, whichever
/// the suite ran on, for each basis and precision.
#[test]
fn dispatched_and_baseline_estimates_agree_exactly() {
    #[cfg(target_arch = "x86_64")]
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("no AVX2 on this CPU: both runs take the baseline copies, so this checks nothing here");
    }
    let frame = stepped_middle_frame();
    for (basis, precision) in [
        (FitBasis::Auto, Precision::F32),
        (FitBasis::KnownPhase, Precision::F64),
        (FitBasis::Quadrature, Precision::F32),
    ] {
        let mut est = estimator(EstimatorConfig { basis, precision, ..Default::default() });
        let vector = est.estimate(&frame).unwrap();
        let vector_rejects = est.last_rejects;
        // (process-wide: tests running meanwhile take the baseline copies too, which give
        // them the same results)
        coax_depth_estimator::set_vector_dispatch(false);
        let baseline = est.estimate(&frame);
        coax_depth_estimator::set_vector_dispatch(true);
        let (vector, baseline) = (support::cells(&vector), support::cells(&baseline.unwrap()));
        assert!(vector.valid_pixels > 10_000, "{basis:?}: {} valid pixels", vector.valid_pixels);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(bits(&vector.depth_m) == bits(&baseline.depth_m), "{basis:?} {precision:?}: depth differs");
        assert!(bits(&vector.sigma_m) == bits(&baseline.sigma_m), "{basis:?} {precision:?}: σ differs");
        assert_eq!(
            (vector.valid_pixels, vector.signal_pixels, vector_rejects),
            (baseline.valid_pixels, baseline.signal_pixels, est.last_rejects),
            "{basis:?} {precision:?}"
        );
        // every cell is either valid or counted under one reason, those outside the field
        // (skipped unread) included
        let r = vector_rejects;
        let rejected = r.low_snr
            + r.residual
            + r.saturated
            + r.out_of_range
            + r.contrast
            + r.sigma
            + r.singular
            + r.outside_field;
        let valid_cells = vector.depth_m.iter().filter(|d| d.is_finite()).count();
        assert_eq!(rejected as usize + valid_cells, vector.depth_m.len(), "{basis:?}: cells unaccounted for");
        assert!(r.outside_field > 0, "the bench patterns leave the sides dark");
    }
}

/// f32 and f64 accumulators agree (fixed basis: `Auto` may legitimately pick a different model
/// when its χ² statistic sits at the threshold).
#[test]
fn f32_and_f64_agree() {
    let (frame, basis) = (stepped_middle_frame(), FitBasis::KnownPhase);
    let mut a = estimator(EstimatorConfig { precision: Precision::F32, basis, ..Default::default() });
    let mut b = estimator(EstimatorConfig { precision: Precision::F64, basis, ..Default::default() });
    let (ra, rb) =
        (support::cells(&a.estimate(&frame).unwrap()), support::cells(&b.estimate(&frame).unwrap()));
    let (mut both, mut differ, mut worst) = (0usize, 0usize, 0.0f64);
    for i in 0..ra.depth_m.len() {
        match (ra.depth_m[i].is_finite(), rb.depth_m[i].is_finite()) {
            (true, true) => {
                both += 1;
                worst = worst.max(((ra.depth_m[i] - rb.depth_m[i]) / rb.sigma_m[i]).abs() as f64);
            }
            (false, false) => {}
            _ => differ += 1,
        }
    }
    assert!(both * ra.stride_px * ra.stride_px > 10_000, "{both} cells");
    assert!((differ as f64) < 0.005 * ra.depth_m.len() as f64, "valid masks differ at {differ} cells");
    assert!(worst < 0.05, "f32 and f64 depths differ by {worst:.3} σ");
}

/// Monotone in, monotone out: planes at increasing distance give increasing median depth.
#[test]
fn monotone_distance_gives_monotone_depth() {
    let sensor = support::sensor();
    let mut est = estimator(EstimatorConfig::default());
    let mut last = 0.0f32;
    for i in 0..8u32 {
        let z = 0.72 + 0.15 * f64::from(i);
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(z, 0.6), 30 + u64::from(i)).unwrap();
        let frame = settled_frame(&mut sim, 2, sensor.subranges[2].pattern_id, 0, 0.0, 1);
        let r = support::cells(&est.estimate(&frame).unwrap());
        let mut v: Vec<f32> = r.depth_m.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(f32::total_cmp);
        let median = v[v.len() / 2];
        assert!(median > last, "z {z}: median {median} not above {last}");
        last = median;
    }
}

/// Random scenes, noise levels and knobs: no panics, and every valid pixel has a finite σ.
#[test]
fn random_scenes_and_knobs_never_leak_nan() {
    use proptest::prelude::*;
    use proptest::test_runner::{Config, TestRunner};
    let sensor = support::sensor();
    let cal = support::default_calibration();
    let mut runner = TestRunner::new(Config { cases: 10, ..Config::default() });
    runner
        .run(
            &(0.3f64..2.6, 0.02f64..1.0, 0u64..1000, 8usize..48, 1usize..9, 0usize..3, 0usize..3, -40.0f64..40.0),
            |(z, albedo, seed, window, stride, basis, sub, tilt)| {
                let basis = [FitBasis::KnownPhase, FitBasis::Quadrature, FitBasis::KnownPhaseGradient][basis];
                let cfg = EstimatorConfig { window_px: window, stride_px: stride, basis, ..Default::default() };
                let mut est = Estimator::new(cal.clone(), cfg).unwrap();
                let text = format!(
                    "name = \"p\"\n[[objects]]\nkind = \"plane\"\nposition_m = [0.0, 0.0, {z}]\nrotation_deg = [0.0, {tilt}, 0.0]\n[objects.material]\nnir_albedo = {albedo}\n"
                );
                let scene = Scene::from_toml_str(&text, std::path::Path::new("random.toml")).unwrap();
                let mut sim = Simulator::new(sensor.clone(), scene, seed).unwrap();
                let frame = settled_frame(&mut sim, sub, sensor.subranges[sub].pattern_id, 0, 0.0, seed);
                let r = support::cells(&est.estimate(&frame).unwrap());
                for (z, s) in r.depth_m.iter().zip(&r.sigma_m) {
                    prop_assert_eq!(z.is_finite(), s.is_finite());
                    if z.is_finite() {
                        prop_assert!(*z > 0.0 && *s > 0.0);
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

/// Bad knobs are refused with the field named.
#[test]
fn bad_config_names_the_field() {
    let cal = support::default_calibration();
    for (cfg, field) in [
        (EstimatorConfig { window_px: 1, ..Default::default() }, "window_px"),
        (EstimatorConfig { stride_px: 0, ..Default::default() }, "stride_px"),
        (EstimatorConfig { min_snr: f64::NAN, ..Default::default() }, "min_snr"),
        (EstimatorConfig { max_level_variation: 0.0, ..Default::default() }, "max_level_variation"),
        (
            EstimatorConfig { contrast_ratio_min: 2.0, contrast_ratio_max: 1.0, ..Default::default() },
            "contrast_ratio_min",
        ),
    ] {
        let err = Estimator::new(cal.clone(), cfg).unwrap_err();
        assert!(err.to_string().contains(field), "{err}");
    }
}

/// A calibration file whose curve cannot be evaluated is refused on load, naming the zone,
/// instead of poisoning the depth of every cell that blends it.
#[test]
fn calibration_with_a_malformed_curve_is_refused() {
    let mut cal = (*support::default_calibration()).clone();
    let curves = &mut cal.subranges[1].patterns[0].curves;
    let zone = curves.iter().rposition(Option::is_some).expect("a zone with a curve");
    // (a JSON file cannot hold ∞ or NaN; a missing slope it can)
    curves[zone].as_mut().expect("curve").slopes.pop();
    let text = serde_json::to_string(&cal).expect("serialize");
    let err = Calibration::from_json(&text).unwrap_err();
    assert!(err.contains(&format!("zone {zone}:")) && err.contains("slopes"), "{err}");
}

/// Row strips on several threads give the single-thread result (to rounding: a strip's prefix
/// sums start at its own first row, so the last bits of a window sum may differ; the basis is
/// fixed because `Auto` may flip its model choice on a statistic that sits at the threshold).
#[test]
fn threads_give_the_single_thread_result() {
    let (frame, basis) = (stepped_middle_frame(), FitBasis::KnownPhase);
    let one =
        support::cells(&estimator(EstimatorConfig { basis, ..Default::default() }).estimate(&frame).unwrap());
    let three = support::cells(
        &estimator(EstimatorConfig { basis, threads: 3, ..Default::default() }).estimate(&frame).unwrap(),
    );
    assert!(one.valid_pixels > 10_000);
    let (mut differ, mut worst) = (0usize, 0.0f32);
    for i in 0..one.depth_m.len() {
        match (one.depth_m[i].is_finite(), three.depth_m[i].is_finite()) {
            (true, true) => worst = worst.max((one.depth_m[i] - three.depth_m[i]).abs() / one.sigma_m[i]),
            (false, false) => {}
            _ => differ += 1,
        }
    }
    assert!(differ * 1000 < one.depth_m.len(), "valid masks differ at {differ} cells");
    assert!(worst < 1e-3, "thread strips change depth by {worst} σ");
}

/// The multi-shot fast path (streamed rows, f32 per-pixel fits, cached f32 inverses) gives the
/// plain f64 reference's answer: the same cells valid but for a few at a test's threshold,
/// depth and σ within rounding, on a textured scene with depth edges and on a plane, every
/// sub-range, and the same result whatever the order of the frames.
#[test]
fn multishot_fast_path_matches_its_reference() {
    let sensor = support::sensor();
    let mut est = estimator(EstimatorConfig::default());
    let mut compared = 0usize;
    for (name, scene) in
        [("textured", support::scene("textured.toml")), ("plane", Scene::flat_target(0.7, 0.8))]
    {
        let mut sim = Simulator::new(sensor.clone(), scene, 31).unwrap();
        for sub in 0..sensor.subranges.len() {
            let frames = support::shift_set(&mut sim, &sensor, sub, 2.0 * sub as f64);
            let refs: Vec<_> = frames.iter().collect();
            let fast = support::cells(&est.estimate_multishot(&refs).unwrap());
            let fast_rejects = est.last_rejects;
            let reference = support::cells(&est.estimate_multishot_reference(&refs).unwrap());
            let ref_rejects = est.last_rejects;
            let reversed: Vec<_> = refs.iter().rev().copied().collect();
            let again = support::cells(&est.estimate_multishot(&reversed).unwrap());
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert!(bits(&fast.depth_m) == bits(&again.depth_m), "{name} sub {sub}: frame order matters");
            let (mut flips, mut both) = (0usize, 0usize);
            for (c, (&zf, &zr)) in fast.depth_m.iter().zip(&reference.depth_m).enumerate() {
                match (zf.is_finite(), zr.is_finite()) {
                    (true, true) => {
                        both += 1;
                        let (sf, sr) = (fast.sigma_m[c], reference.sigma_m[c]);
                        assert!(
                            (zf - zr).abs() <= 1e-5 * zr,
                            "{name} sub {sub} cell {c}: depth {zf} vs {zr}"
                        );
                        assert!((sf - sr).abs() <= 1e-3 * sr, "{name} sub {sub} cell {c}: σ {sf} vs {sr}");
                    }
                    (false, false) => {}
                    _ => flips += 1,
                }
            }
            let cells = fast.depth_m.len();
            eprintln!(
                "{name} sub {sub}: {both} cells valid in both, {flips} differ; fast {fast_rejects:?}, reference {ref_rejects:?}"
            );
            assert!(flips * 1000 <= cells, "{name} sub {sub}: {flips} of {cells} cells differ in validity");
            assert_eq!(fast_rejects.outside_field, ref_rejects.outside_field, "{name} sub {sub}");
            compared += both;
        }
    }
    assert!(compared > 50_000, "only {compared} cells valid in both: the comparison says little");
}

/// Every sub-range of `scene` single-shot (shift 0) at exposure `exposure_us` (`None`: each
/// sub-range's own), merged; with the simulator's truth depth and, per sub-range, its rejection
/// counts, the error statistics of its own map and the fraction of its NIR samples within
/// 20 DN of the full well (from the simulator's sensor settings, which the estimator is not
/// told).
fn merged_at_exposure(
    sensor: &coax_sim::SensorConfig,
    scene: Scene,
    seed: u64,
    exposure_us: Option<f64>,
) -> (
    coax_subrange_merger::FusedDepth,
    Vec<f32>,
    Vec<(coax_depth_estimator::RejectCounts, support::ErrorStats, f64)>,
) {
    let mut est = estimator(EstimatorConfig::default());
    let mut sim = Simulator::new(sensor.clone(), scene, seed).unwrap();
    let truth = sim.truth_depth_m(0.0).to_vec();
    let mut merger = Merger::new(MergerConfig::default());
    let mut per_subrange = Vec::new();
    let s = &sensor.sensor;
    let full_well_dn = (s.black_level_dn + s.gain_dn_per_e * s.full_well_e) as f32;
    for sub in 0..sensor.subranges.len() {
        let t0 = 0.1 * sub as f64;
        sim.command_lens(sub, t0).unwrap();
        let req = coax_sim::FrameRequest {
            subrange_index: sub,
            pattern_id: sensor.subranges[sub].pattern_id,
            pattern_shift: 0,
            time_s: t0 + 0.05,
            exposure_us,
            lens_power_dpt: None,
        };
        let f = sim.render(&req).unwrap();
        let frame = support::to_raw_frame(&f, sub as u8, sub as u64);
        let nir = coax_depth_estimator::mosaic::RawMosaic::from_raw_frame(&frame).unwrap().nir_plane();
        let clipped = nir.iter().filter(|&&v| v >= full_well_dn - 20.0).count() as f64 / nir.len() as f64;
        let r = est.estimate(&frame).unwrap();
        let m = support::cells(&r);
        let stats = error_stats(&m.expand(&m.depth_m), &m.expand(&m.sigma_m), &truth, |_| true);
        per_subrange.push((est.last_rejects, stats, clipped));
        merger.push(&support::for_merger(r)).unwrap();
    }
    (merger.fuse().unwrap(), truth, per_subrange)
}

/// The checks of finding 6: at least `min_valid` of the surface valid, none of it (≤ 0.2 % of
/// the valid pixels) wrong by more than 5 %, median error ≤ 1 %, and in every sub-range map with
/// depth an honest σ (z-score sd within 0.67–1.5: σ grows where fewer samples were used).
fn check_dynamic_range(
    name: &str,
    sensor: &coax_sim::SensorConfig,
    scene: Scene,
    seed: u64,
    exposure_us: Option<f64>,
    min_valid: f64,
) {
    let (f, truth, per_subrange) = merged_at_exposure(sensor, scene, seed, exposure_us);
    let s = error_stats(&f.depth_image(), &f.sigma_image(), &truth, |_| true);
    let mut report = format!("{name}: merged {s:?}\n");
    for (sub, (rejects, stats, clipped)) in per_subrange.iter().enumerate() {
        report += &format!(
            "  sub-range {sub}: {:.1} % of samples at the full well, valid {:.3}, median {:.4}, z-sd {:.2}, rejects {}\n",
            100.0 * clipped,
            stats.valid_fraction,
            stats.median_rel,
            stats.z_score_sd,
            rejects.describe()
        );
    }
    eprintln!("{report}");
    let wrong_of_valid = s.wrong_5pct_fraction / s.valid_fraction.max(1e-9);
    assert!(s.valid_fraction >= min_valid, "{name}: only {:.3} valid\n{report}", s.valid_fraction);
    assert!(wrong_of_valid <= 0.002, "{name}: {wrong_of_valid:.4} of valid pixels > 5 % wrong\n{report}");
    assert!(s.median_rel <= 0.01, "{name}: median relative error {:.4}\n{report}", s.median_rel);
    for (sub, (_, stats, _)) in per_subrange.iter().enumerate() {
        if stats.count > 10_000 {
            assert!((0.67..=1.5).contains(&stats.z_score_sd), "{name}: sub-range {sub} σ is off\n{report}");
        }
    }
}

/// Issue 13 finding 6, the partly clipped plane at 0.6 m. With the 1/z² fall-off of the live
/// frames (fixed exposure, set for 1 m) the plane gets 2.8× the calibrated signal: the pattern
/// peaks clip at the full well (below the ADC's maximum) in a third of the samples of the near
/// and middle sub-ranges and in places in the far one; then, without the fall-off, the
/// exposure doubled (3–5 % of the samples clip). Before the per-window refit both gave no
/// depth in the sub-ranges that clip (the first none at all).
#[test]
fn partly_clipped_plane_keeps_depth() {
    let mut sensor = support::sensor();
    sensor.illumination.falloff_enabled = true;
    check_dynamic_range(
        "clipped 0.6 m plane, 1/z² fall-off",
        &sensor,
        Scene::flat_target(0.6, 0.8),
        41,
        None,
        0.8,
    );
    let sensor = support::sensor();
    let doubled = Some(2.0 * sensor.subranges[1].exposure_us);
    check_dynamic_range(
        "clipped 0.6 m plane, exposure doubled",
        &sensor,
        Scene::flat_target(0.6, 0.8),
        43,
        doubled,
        0.8,
    );
}

/// Issue 13 finding 6, the dark plane: 3 % albedo at 0.8 m, where the black level is most of
/// the level (the contrast test rejected every window) and the 25-pixel window leaves σ_z at
/// 2–3 % (the window grows to the signal). Before: 0 % valid.
#[test]
fn three_percent_albedo_plane_keeps_depth() {
    check_dynamic_range(
        "3 % albedo 0.8 m plane",
        &support::sensor(),
        Scene::flat_target(0.8, 0.03),
        42,
        None,
        0.4,
    );
}

/// Multi-shot does not fit around clipped samples: a window holding one is rejected as
/// saturated (one frame of the set clipped over its top half), whatever the single-shot
/// `max_saturated_fraction` allows; the bottom half keeps its depth.
#[test]
fn multishot_rejects_windows_with_clipped_samples() {
    let sensor = support::sensor();
    let mut est = estimator(EstimatorConfig::default());
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(0.7, 0.8), 51).unwrap();
    let mut frames = support::shift_set(&mut sim, &sensor, 1, 0.0);
    let (w, h) = (frames[0].image.width as usize, frames[0].image.height as usize);
    let mut samples = coax_msgs::image::mono16_samples(&frames[0].image).unwrap();
    samples[..w * h / 2].iter_mut().for_each(|s| *s = 4095);
    frames[0].image = coax_msgs::image::mono16(frames[0].image.header.clone(), w as u32, h as u32, &samples);
    let refs: Vec<_> = frames.iter().collect();
    let m = support::cells(&est.estimate_multishot(&refs).unwrap());
    let rejects = est.last_rejects;
    let cols = m.width.div_ceil(m.stride_px);
    let rows = m.depth_m.len() / cols;
    let valid = |r: std::ops::Range<usize>| {
        r.flat_map(|j| (0..cols).map(move |i| j * cols + i)).filter(|&c| m.depth_m[c].is_finite()).count()
    };
    // (the windows of the rows at the middle straddle the clipped half)
    let (top, bottom) = (valid(0..rows / 2 - 2), valid(rows / 2 + 2..rows));
    eprintln!("top half {top} valid cells, bottom half {bottom}; {rejects:?}");
    assert_eq!(top, 0, "multi-shot gave depth from clipped samples");
    assert!(bottom > 5000, "the unclipped half lost its depth: {bottom} cells");
    assert!(rejects.saturated > 5000, "{rejects:?}");
}
