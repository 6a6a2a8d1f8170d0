//! Whole-frame checks of the simulator against independently derived expectations: analytic
//! contrast (OTFs computed here by a 2-D pupil autocorrelation, not with the crate's tables),
//! the q monotonicity design rule, the noise model, the mosaic layout, aliasing and I/O.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::needless_range_loop)]

use coax_sim::config::SensorConfig;
use coax_sim::scene::{Material, Scene};
use coax_sim::{PATTERN_DARK, Simulator, mosaic_channel};
use std::f64::consts::{PI, TAU};

const D_M: f64 = 6.46e-3;
const LAMBDA_M: f64 = 810e-9;
const FX: f64 = 1762.5;

/// Ideal test configuration: no vignetting, field curvature, ambient or pattern rotation.
fn clean_config() -> SensorConfig {
    let mut c = SensorConfig::paper_default();
    c.nonideal.vignetting_cos_power = 0.0;
    c.nonideal.field_curvature_dpt_at_corner = 0.0;
    c.illumination.ambient_nir_e = 0.0;
    c.nonideal.pattern_rotation_deg = 0.0;
    c
}

/// OTF of a circular pupil with defocus, by direct 2-D autocorrelation on a grid.
fn otf_2d(freq_cpr: f64, d_m: f64, dv: f64) -> f64 {
    let n = 600;
    let r = d_m / 2.0;
    let shift = LAMBDA_M * freq_cpr;
    let k = TAU / LAMBDA_M;
    let h = 2.0 * r / n as f64;
    let (mut re, mut area) = (0.0, 0.0);
    for i in 0..n {
        let x = -r + (i as f64 + 0.5) * h;
        for j in 0..n {
            let y = -r + (j as f64 + 0.5) * h;
            if x * x + y * y > r * r {
                continue;
            }
            area += 1.0;
            let (x1, x2) = (x + shift / 2.0, x - shift / 2.0);
            if x1 * x1 + y * y <= r * r && x2 * x2 + y * y <= r * r {
                re += (k * dv * x * shift).cos();
            }
        }
    }
    re / area
}

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 { 1.0 } else { (PI * x).sin() / (PI * x) }
}

/// Least-squares fit of `c0 + c1 cos + c2 sin (along x) + c3 cos + c4 sin (along y)` over a
/// window of the NIR channel at frequency `f_cpp` (cycles per NIR pixel) on both axes.
/// Returns (mean, complex amplitude along x, complex amplitude along y).
fn fit_crossed(nir: &[f64], w: usize, win: (usize, usize, usize), f_cpp: f64) -> (f64, [f64; 2], [f64; 2]) {
    let (u0, v0, n) = win;
    let mut ata = [[0.0f64; 5]; 5];
    let mut atb = [0.0f64; 5];
    for v in v0..v0 + n {
        let y = v as f64 + 0.5 - 272.0;
        for u in u0..u0 + n {
            let x = u as f64 + 0.5 - 512.0;
            let row = [
                1.0,
                (TAU * f_cpp * x).cos(),
                (TAU * f_cpp * x).sin(),
                (TAU * f_cpp * y).cos(),
                (TAU * f_cpp * y).sin(),
            ];
            let b = nir[v * w + u];
            for i in 0..5 {
                atb[i] += row[i] * b;
                for j in 0..5 {
                    ata[i][j] += row[i] * row[j];
                }
            }
        }
    }
    let c = solve5(ata, atb);
    (c[0], [c[1], c[2]], [c[3], c[4]])
}

fn solve5(mut a: [[f64; 5]; 5], mut b: [f64; 5]) -> [f64; 5] {
    for col in 0..5 {
        let p = (col..5).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs())).unwrap();
        a.swap(col, p);
        b.swap(col, p);
        for r in col + 1..5 {
            let f = a[r][col] / a[col][col];
            for k in col..5 {
                a[r][k] -= f * a[col][k];
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 5];
    for r in (0..5).rev() {
        let s: f64 = (r + 1..5).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    x
}

fn nir_minus_black(frame: &coax_sim::RenderedFrame) -> Vec<f64> {
    mosaic_channel(&frame.raw_mosaic, frame.width, frame.height, 3)
        .into_iter()
        .map(|d| f64::from(d) - 64.0)
        .collect()
}

/// Signed contrasts (x = E, y = O) at each depth, signs relative to the phase at `ref_index`.
fn contrasts(
    cfg: &SensorConfig,
    subrange: usize,
    pattern: u16,
    f_cpp: f64,
    depths_m: &[f64],
    ref_index: usize,
    win: (usize, usize, usize),
) -> Vec<(f64, f64)> {
    let fits: Vec<(f64, [f64; 2], [f64; 2])> = depths_m
        .iter()
        .map(|&z| {
            let mut sim = Simulator::new(cfg.clone(), Scene::flat_target(z, 0.8), 7).unwrap();
            let f = sim.render_raw_frame(subrange, pattern, 0, 0.0).unwrap();
            fit_crossed(&nir_minus_black(&f), 1024, win, f_cpp)
        })
        .collect();
    let (_, rx, ry) = fits[ref_index];
    let unit = |c: [f64; 2]| {
        let n = c[0].hypot(c[1]);
        [c[0] / n, c[1] / n]
    };
    let (ux, uy) = (unit(rx), unit(ry));
    fits.iter()
        .map(|(m, cx, cy)| ((cx[0] * ux[0] + cx[1] * ux[1]) / m, (cy[0] * uy[0] + cy[1] * uy[1]) / m))
        .collect()
}

#[test]
fn contrast_vs_depth_matches_analytic_otf() {
    let cfg = clean_config();
    // Middle sub-range, Table 3 foci, design-rule frequency computed here.
    let (vo, ve) = (1.0, 2.5);
    let f_cpr = 2.2 / (PI * D_M * (ve - vo));
    let f_cpp = f_cpr / FX;
    let a = 1.117; // anamorphic factor (optics.md §1.2); the pattern is pre-compensated
    let f_lens = 1.0 / 51.58;
    let s_mirror = 7.6e-6 / 2f64.sqrt();
    let pix = sinc(f_cpp * 0.5);
    let mirror_o = sinc(s_mirror * f_cpr / f_lens).powi(2);
    let mirror_e = sinc(s_mirror * a * f_cpr / f_lens).powi(2);
    let depths = [0.35, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0, 1.2, 1.5, 2.0];
    let win = (448, 208, 128);
    let got = contrasts(&cfg, 1, 1, f_cpp, &depths, 6, win);
    // Reference phase at 1.0 m: both gratings have positive transfer there (O in focus, E at
    // 1.5 D defocus with x = 2.2 < 3.83), so the signs below are absolute.
    for (&z, &(ce, co)) in depths.iter().zip(&got) {
        let v = 1.0 / z;
        let cam = otf_2d(f_cpr, D_M, v - vo);
        let exp_o = 0.5 * otf_2d(f_cpr, D_M, v - vo) * cam * pix * mirror_o;
        let exp_e = 0.5 * otf_2d(f_cpr, D_M, v - ve) * cam * pix * mirror_e;
        eprintln!("z={z:.2} m: C_O {co:.4} (analytic {exp_o:.4})  C_E {ce:.4} (analytic {exp_e:.4})");
        assert!((co - exp_o).abs() < 0.002, "z={z}: C_O {co:.4} vs {exp_o:.4}");
        assert!((ce - exp_e).abs() < 0.002, "z={z}: C_E {ce:.4} vs {exp_e:.4}");
    }
}

#[test]
fn q_rises_monotonically_between_the_foci_for_the_default_pattern() {
    // Full default non-idealities (vignetting, field curvature, ambient) and noise.
    let cfg = SensorConfig::paper_default();
    let f_cpp = 2.2 / (PI * D_M * 1.5) / FX;
    // 12 depths uniform in vergence from V_e = 2.5 D (0.4 m) to V_o = 1.0 D (1.0 m).
    let depths: Vec<f64> = (0..12).map(|i| 1.0 / (2.5 - 1.5 * i as f64 / 11.0)).collect();
    let c = contrasts(&cfg, 1, 1, f_cpp, &depths, 6, (480, 240, 64));
    let q: Vec<f64> = c.iter().map(|(ce, co)| (co - ce) / (co + ce)).collect();
    eprintln!("default pattern q(z): {q:.3?}");
    assert!(q.windows(2).all(|w| w[1] > w[0] + 0.02), "q = {q:?}");
    // Design rule x = 2.2: R = C_O/C_E spans ≈0.53 → 1.9, i.e. q ≈ −0.31 → +0.31 (optics.md §3).
    assert!(q[0] < -0.28 && q[11] > 0.28, "span {:?}", (q[0], q[11]));
}

#[test]
fn q_is_non_monotonic_for_the_paper_20_cpd_pattern() {
    let mut cfg = clean_config();
    cfg.sensor.noise_enabled = false;
    let f_cpr = 20.0 * 180.0 / PI;
    let f_cpp = f_cpr / FX;
    let depths: Vec<f64> = (0..30).map(|i| 1.0 / (2.5 - 1.5 * i as f64 / 29.0)).collect();
    // Reference phase at the O focus (1.0 m), where C_O is large.
    let c = contrasts(&cfg, 1, 3, f_cpp, &depths, 29, (448, 208, 128));
    let q: Vec<f64> = c.iter().map(|(ce, co)| (co - ce) / (co + ce)).collect();
    let turns = q.windows(3).filter(|w| (w[1] - w[0]) * (w[2] - w[1]) < 0.0).count();
    eprintln!("20 c/deg q(z): {turns} direction changes, C_O(focus)/m = {:.3}", c[29].1 / 0.5);
    assert!(turns >= 2, "q changes direction {turns}× : {q:?}");
    // In focus, C_O/m matches optics.md §4.2 (0.396 at 1000 mm, middle).
    let co_focus = c[29].1 / 0.5;
    assert!((co_focus - 0.396).abs() < 0.01, "C_O at focus {co_focus}");
    // And the analytic curve computed here is non-monotonic too (the optics, not noise).
    let vo = 1.0;
    let ve = 2.5;
    let qa: Vec<f64> = depths
        .iter()
        .map(|&z| {
            let v = 1.0 / z;
            let o = otf_2d(f_cpr, D_M, v - vo);
            let e = otf_2d(f_cpr, D_M, v - ve);
            (o - e) / (o + e)
        })
        .collect();
    let turns_a = qa.windows(3).filter(|w| (w[1] - w[0]) * (w[2] - w[1]) < 0.0).count();
    assert!(turns_a >= 2);
}

#[test]
fn twenty_cpd_aliases_to_the_expected_frequency() {
    // 20 c/deg = 0.650 c/px on the 11 µm grid, above Nyquist: it must appear at 1 − 0.650.
    let mut cfg = clean_config();
    cfg.sensor.noise_enabled = false;
    let mut sim = Simulator::new(cfg, Scene::flat_target(1.0, 0.8), 1).unwrap();
    let f = sim.render_raw_frame(1, 3, 0, 0.0).unwrap();
    let nir = nir_minus_black(&f);
    let f_true = 20.0 * 180.0 / PI / FX;
    let alias = 1.0 - f_true;
    // DFT magnitude of a 512-pixel column segment: at 1.0 m the O grating (varying along y)
    // is in focus for the middle range, the E grating (varying along x) is 1.5 D out of focus.
    let row: Vec<f64> = (16..528).map(|v| nir[v * 1024 + 512]).collect();
    let mean = row.iter().sum::<f64>() / row.len() as f64;
    let power = |fr: f64| {
        let (mut re, mut im) = (0.0, 0.0);
        for (k, x) in row.iter().enumerate() {
            re += (x - mean) * (TAU * fr * k as f64).cos();
            im += (x - mean) * (TAU * fr * k as f64).sin();
        }
        re.hypot(im)
    };
    let best = (1..=500).map(|i| i as f64 / 1000.0).max_by(|a, b| power(*a).total_cmp(&power(*b))).unwrap();
    assert!((best - alias).abs() < 0.003, "peak at {best}, alias {alias}");
}

/// Per-pixel temporal mean and variance of one channel over `frames` noisy frames.
fn temporal_stats(sim: &mut Simulator, exposure_us: f64, channel: usize, frames: usize) -> (f64, f64) {
    let mut sum = vec![0.0f64; 1024 * 544];
    let mut sum2 = vec![0.0f64; 1024 * 544];
    for k in 0..frames {
        let f = sim
            .render(&coax_sim::FrameRequest {
                subrange_index: 1,
                pattern_id: PATTERN_DARK,
                pattern_shift: 0,
                time_s: k as f64 * 0.01,
                exposure_us: Some(exposure_us),
                lens_power_dpt: None,
            })
            .unwrap();
        for (i, d) in mosaic_channel(&f.raw_mosaic, f.width, f.height, channel).into_iter().enumerate() {
            sum[i] += f64::from(d);
            sum2[i] += f64::from(d) * f64::from(d);
        }
    }
    let n = frames as f64;
    let (mut m, mut v, mut cnt) = (0.0, 0.0, 0.0);
    for y in 172..372 {
        for x in 312..712 {
            let i = y * 1024 + x;
            let mu = sum[i] / n;
            m += mu;
            v += (sum2[i] - n * mu * mu) / (n - 1.0);
            cnt += 1.0;
        }
    }
    (m / cnt, v / cnt)
}

#[test]
fn noise_statistics_match_poisson_plus_read_noise() {
    let mut cfg = clean_config();
    cfg.illumination.ambient_nir_e = 4000.0; // albedo-1 ambient at 2000 µs
    cfg.illumination.visible_rgb_e = [1000.0, 4000.0, 1000.0];
    let mut sim = Simulator::new(cfg, Scene::flat_target(1.0, 1.0), 99).unwrap();
    let (gain, black, read) = (0.4, 64.0, 10.0);
    let mut points = Vec::new();
    // Means 4 e⁻ (exact Poisson branch), 200, 2000, 8000 e⁻.
    for exposure in [2.0, 100.0, 1000.0, 4000.0] {
        let s = 4000.0 * exposure / 2000.0;
        for channel in [1usize, 3] {
            let (m, v) = temporal_stats(&mut sim, exposure, channel, 8);
            let exp_m = black + gain * s;
            let exp_v = gain * gain * (s + read * read) + 1.0 / 12.0;
            assert!((m - exp_m).abs() < 0.05 + 1e-3 * gain * s, "S={s} ch{channel}: mean {m} vs {exp_m}");
            assert!((v - exp_v).abs() / exp_v < 0.03, "S={s} ch{channel}: var {v} vs {exp_v}");
            points.push((m, v));
        }
    }
    // Photon-transfer slope d(var)/d(mean) = gain (DN/e⁻).
    let (m0, v0) = points[2];
    let (m1, v1) = points[6];
    let slope = (v1 - v0) / (m1 - m0);
    assert!((slope - gain).abs() < 0.01, "slope {slope}");
}

#[test]
fn rendered_mosaic_puts_channels_where_the_contract_says() {
    let mut cfg = clean_config();
    cfg.sensor.noise_enabled = false;
    cfg.illumination.ambient_nir_e = 150.0;
    let mut scene = Scene::flat_target(1.0, 0.3);
    scene.objects[0].material = Material { rgb_albedo: [0.9, 0.1, 0.5], ..Material::matte(0.3) };
    let mut sim = Simulator::new(cfg, scene, 0).unwrap();
    let f = sim.render_raw_frame(1, PATTERN_DARK, 0, 0.0).unwrap();
    assert_eq!((f.width, f.height, f.bit_depth, f.mosaic), (2048, 1088, 12, "RGBN"));
    // Expected DN = 64 + 0.4·E_c·ρ_c with E = (2500, 3500, 2000) and NIR ambient 150 e⁻.
    let expect = [
        64.0 + 0.4 * 2500.0 * 0.9,
        64.0 + 0.4 * 3500.0 * 0.1,
        64.0 + 0.4 * 2000.0 * 0.5,
        64.0 + 0.4 * 150.0 * 0.3,
    ];
    let (u, v) = (700usize, 300usize);
    let cells = [
        f.raw_mosaic[2 * v * 2048 + 2 * u],
        f.raw_mosaic[2 * v * 2048 + 2 * u + 1],
        f.raw_mosaic[(2 * v + 1) * 2048 + 2 * u],
        f.raw_mosaic[(2 * v + 1) * 2048 + 2 * u + 1],
    ];
    for (c, (&got, want)) in cells.iter().zip(expect).enumerate() {
        assert!((f64::from(got) - want).abs() <= 0.5, "channel {c}: {got} vs {want}");
    }
    assert!(f.truth_depth_m.iter().all(|&z| (z - 1.0).abs() < 1e-6));
}

#[test]
fn deterministic_for_a_seed() {
    let cfg = SensorConfig::paper_default();
    let scene =
        Scene::from_toml_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/scenes/five_objects.toml"))
            .unwrap();
    let mut a = Simulator::new(cfg.clone(), scene.clone(), 5).unwrap();
    let mut b = Simulator::new(cfg.clone(), scene.clone(), 5).unwrap();
    let mut c = Simulator::new(cfg, scene, 6).unwrap();
    let fa = a.render_raw_frame(0, 0, 2, 0.0).unwrap();
    let fb = b.render_raw_frame(0, 0, 2, 0.0).unwrap();
    let fc = c.render_raw_frame(0, 0, 2, 0.0).unwrap();
    assert_eq!(fa.raw_mosaic, fb.raw_mosaic);
    assert_ne!(fa.raw_mosaic, fc.raw_mosaic);
    // Consecutive frames differ in noise only.
    let fa2 = a.render_raw_frame(0, 0, 2, 0.0).unwrap();
    assert_ne!(fa.raw_mosaic, fa2.raw_mosaic);
    assert_eq!(fa2.state.sequence, 1);
}

#[test]
fn lens_switch_is_reported_unsettled_then_settles() {
    let cfg = SensorConfig::paper_default(); // τ = 1.5 ms, tolerance 0.005 D
    let mut sim = Simulator::new(cfg, Scene::flat_target(1.0, 0.5), 3).unwrap();
    let f0 = sim.render_raw_frame(2, 2, 0, 0.0).unwrap();
    assert!(f0.lens_settled && (f0.lens_power_dpt + 0.35).abs() < 1e-12);
    // Far → near (0.85 D) commanded at t = 0; at 1/170 s the residual is 0.85·e^(−5.88/1.5).
    let dt = 1.0 / 170.0;
    let f1 = sim.render_raw_frame(0, 0, 0, dt).unwrap();
    let expect = 0.5 - 0.85 * (-dt / 1.5e-3).exp();
    assert!((f1.lens_power_dpt - expect).abs() < 1e-12);
    assert!(!f1.lens_settled);
    let f2 = sim.render_raw_frame(0, 0, 1, 2.0 * dt).unwrap();
    assert!(f2.lens_settled);
    // Table 3 foci of the near range, shifted by the unsettled power (foci are kept on a
    // 1e-4 D grid).
    assert!((f1.state.ordinary_focus_dpt - (1.818 + (expect - 0.5))).abs() <= 0.5e-4 + 1e-12);
    assert!((f1.state.extraordinary_focus_dpt - (2.941 + (expect - 0.5))).abs() <= 0.5e-4 + 1e-12);
}

#[test]
fn dark_frame_has_no_pattern_and_dmd_field_edge_is_dark() {
    let mut cfg = clean_config();
    cfg.sensor.noise_enabled = false;
    cfg.illumination.ambient_nir_e = 100.0;
    let mut sim = Simulator::new(cfg, Scene::flat_target(1.0, 1.0), 0).unwrap();
    let dark = nir_minus_black(&sim.render_raw_frame(1, PATTERN_DARK, 0, 0.0).unwrap());
    let (lo, hi) = dark.iter().fold((f64::MAX, f64::MIN), |(a, b), &x| (a.min(x), b.max(x)));
    assert!(hi - lo <= 1.0, "dark frame not flat: {lo}..{hi}");
    let lit = nir_minus_black(&sim.render_raw_frame(1, 1, 0, 0.0).unwrap());
    // The DMD (9.80 mm × 1.117 = 10.95 mm wide) does not reach the outer ~13 columns of the
    // 11.26 mm sensor: there only ambient is seen.
    let half_px: f64 = 912.0 * 10.75e-3 * 1.117 / 2.0 / 0.011;
    let edge = (512.0 - half_px).floor() as usize - 2;
    assert!((lit[272 * 1024 + edge] - 40.0).abs() <= 1.0, "{}", lit[272 * 1024 + edge]);
    assert!(lit[272 * 1024 + 512] > 500.0);
}

#[test]
fn raw_png_and_sidecar_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mut sim = Simulator::new(SensorConfig::paper_default(), Scene::flat_target(0.7, 0.5), 1).unwrap();
    let f = sim.render_raw_frame(1, 1, 3, 0.25).unwrap();
    let png = dir.path().join("frame.png");
    let json = coax_sim::io::write_frame_files(&png, &f, "flat", 1, 64.0).unwrap();
    let (data, w, h) = coax_sim::io::read_png16(&png).unwrap();
    assert_eq!((w, h), (2048, 1088));
    assert_eq!(data, f.raw_mosaic);
    let side = coax_sim::io::FrameSidecar::read(&json).unwrap();
    assert_eq!(side.state, f.state);
    assert_eq!(side.mosaic, "RGBN");
    let (truth, tw, th) = coax_sim::io::read_png16(dir.path().join("frame.truth.png")).unwrap();
    assert_eq!((tw, th), (1024, 544));
    assert_eq!(truth[0], 7000);
    coax_sim::io::write_preview_png(dir.path().join("p.png"), &f, 64.0, (0.3, 2.5)).unwrap();
}

#[test]
fn every_checked_in_scene_renders_with_the_expected_truth() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/scenes");
    let preview_dir = std::env::var_os("COAX_SIM_PREVIEW_DIR");
    let mut names = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let scene = Scene::from_toml_file(&path).unwrap();
        let name = scene.name.clone();
        let mut sim = Simulator::new(SensorConfig::paper_default(), scene, 2).unwrap();
        let f = sim.render_raw_frame(1, 1, 0, 0.0).unwrap();
        let z: Vec<f32> = f.truth_depth_m.iter().copied().filter(|z| z.is_finite()).collect();
        let (lo, hi) = z.iter().fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        let nir = nir_minus_black(&f);
        let mean_nir = nir.iter().sum::<f64>() / nir.len() as f64;
        match name.as_str() {
            "flat_1m" | "low_albedo" => {
                assert!((lo - 1.0).abs() < 1e-6 && (hi - 1.0).abs() < 1e-6, "{name}")
            }
            "wall_3m" => assert!((lo - 3.0).abs() < 1e-6 && (hi - 3.0).abs() < 1e-6),
            "fronto_planes" => {
                for want in [0.34f32, 0.55, 0.70, 1.00, 1.40, 2.00] {
                    assert!(z.iter().any(|&x| (x - want).abs() < 1e-5), "{name}: no {want} m");
                }
            }
            "tilted_plane" => assert!(lo < 0.7 && hi > 1.4, "{name}: {lo}..{hi}"),
            "five_objects" => assert!(lo < 0.5 && (hi - 2.0).abs() < 0.05, "{name}: {lo}..{hi}"),
            "tiny_depthmap" => assert!(f.truth_depth_m[0].is_nan() && (lo - 0.7).abs() < 1e-3),
            _ => {}
        }
        if name == "low_albedo" {
            // 3 % albedo: mean NIR ≈ 0.4 DN/e⁻ · 0.03 · (4000 + 150) e⁻ · vignetting ≈ 45 DN.
            assert!((30.0..55.0).contains(&mean_nir), "low_albedo mean {mean_nir}");
        }
        if let Some(d) = &preview_dir {
            let p = std::path::Path::new(d).join(format!("{name}.png"));
            coax_sim::io::write_preview_png(p, &f, 64.0, (0.3, 2.5)).unwrap();
        }
        names.push(name);
    }
    assert!(names.len() >= 10, "{names:?}");
}

#[test]
fn moving_scene_is_recast_per_frame() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/scenes/moving_sphere.toml");
    let scene = Scene::from_toml_file(path).unwrap();
    let mut sim = Simulator::new(SensorConfig::paper_default(), scene, 4).unwrap();
    let a = sim.render_raw_frame(2, 2, 0, 0.0).unwrap();
    let b = sim.render_raw_frame(2, 2, 1, 0.2).unwrap();
    // Sphere front pole: 1.4 − 0.1 at t = 0, then 0.5 m/s closer.
    let c = 272 * 1024 + 512;
    assert!((a.truth_depth_m[c] - 1.3).abs() < 1e-3, "{}", a.truth_depth_m[c]);
    assert!((b.truth_depth_m[c] - 1.2).abs() < 1e-3, "{}", b.truth_depth_m[c]);
}

#[test]
fn anamorphic_magnification_without_precompensation_lowers_the_e_frequency() {
    // Without pre-compensation the E grating lands at f/1.117 on the sensor (optics.md §3).
    let mut cfg = clean_config();
    cfg.sensor.noise_enabled = false;
    cfg.nonideal.anamorphic_precompensation = false;
    let mut sim = Simulator::new(cfg, Scene::flat_target(0.45, 0.8), 1).unwrap();
    let f = sim.render_raw_frame(1, 1, 0, 0.0).unwrap();
    let nir = nir_minus_black(&f);
    let f_cpp = 2.2 / (PI * D_M * 1.5) / FX;
    let row: Vec<f64> = (200..824).map(|u| nir[272 * 1024 + u]).collect();
    let mean = row.iter().sum::<f64>() / row.len() as f64;
    let power = |fr: f64| {
        let (mut re, mut im) = (0.0, 0.0);
        for (k, x) in row.iter().enumerate() {
            re += (x - mean) * (TAU * fr * k as f64).cos();
            im += (x - mean) * (TAU * fr * k as f64).sin();
        }
        re.hypot(im)
    };
    let best = (200..800).map(|i| i as f64 * 1e-4).max_by(|a, b| power(*a).total_cmp(&power(*b))).unwrap();
    assert!((best - f_cpp / 1.117).abs() < 0.0006, "E peak {best} vs {}", f_cpp / 1.117);
}

/// Noise-free NIR of a flat albedo-1 target at 1 m, black level removed (DN).
fn noise_free_nir(cfg: &SensorConfig, seed: u64, pattern: u16, time_s: f64) -> Vec<f64> {
    let mut cfg = cfg.clone();
    cfg.sensor.noise_enabled = false;
    let mut sim = Simulator::new(cfg, Scene::flat_target(1.0, 1.0), seed).unwrap();
    nir_minus_black(&sim.render_raw_frame(1, pattern, 0, time_s).unwrap())
}

/// r² of NIR pixel (u, v) with r = 1 at the sensor corner (principal point at the centre).
fn field_radius2(u: usize, v: usize) -> f64 {
    let (x, y) = (u as f64 + 0.5 - 512.0, v as f64 + 0.5 - 272.0);
    (x * x + y * y) / (512.0f64.powi(2) + 272.0f64.powi(2))
}

#[test]
fn projector_fall_off_reaches_its_corner_value() {
    let mut cfg = clean_config();
    let uniform = noise_free_nir(&cfg, 0, 1, 0.0);
    cfg.illumination.projector_corner_relative = 0.5;
    let falling = noise_free_nir(&cfg, 0, 1, 0.0);
    // Without ambient the whole signal is projector light: the ratio is the profile 1 − 0.5·r²,
    // grating and all; checked where the signal is well above the 1-DN quantisation.
    for &(u, v) in &[(512, 272), (300, 100), (40, 20), (1000, 530), (20, 272)] {
        let i = v * 1024 + u;
        if uniform[i] < 200.0 {
            continue;
        }
        let expect = 1.0 - 0.5 * field_radius2(u, v);
        let got = falling[i] / uniform[i];
        assert!((got - expect).abs() < 0.01, "({u}, {v}): ratio {got:.4}, expected {expect:.4}");
    }
    // the dark frame is ambient only: no projector, no fall-off
    cfg.illumination.ambient_nir_e = 100.0;
    let mut c0 = cfg.clone();
    c0.illumination.projector_corner_relative = 1.0;
    assert_eq!(noise_free_nir(&cfg, 0, PATTERN_DARK, 0.0), noise_free_nir(&c0, 0, PATTERN_DARK, 0.0));
}

#[test]
fn prnu_is_a_fixed_gain_map_of_the_unit() {
    let mut cfg = clean_config();
    cfg.illumination.ambient_nir_e = 0.0;
    let flat = noise_free_nir(&cfg, 0, PATTERN_DARK, 0.0);
    // a dark frame without ambient is all zeros; use the lit frame and the ratio instead
    assert!(flat.iter().all(|&v| v.abs() <= 0.5));
    let clean = noise_free_nir(&cfg, 0, 1, 0.0);
    cfg.sensor.prnu_rms = 0.02;
    let a = noise_free_nir(&cfg, 0, 1, 0.0);
    let b = noise_free_nir(&cfg, 7, 1, 0.0);
    // the same map whatever the simulator's seed
    assert_eq!(a, b);
    let ratios: Vec<f64> =
        clean.iter().zip(&a).filter(|(c, _)| **c > 1000.0).map(|(c, p)| p / c - 1.0).collect();
    let n = ratios.len() as f64;
    let mean = ratios.iter().sum::<f64>() / n;
    let rms = (ratios.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    // quantisation adds ≤ 0.29 DN / 1000 DN of rms
    assert!(ratios.len() > 100_000, "{}", ratios.len());
    assert!(mean.abs() < 0.001, "mean gain error {mean}");
    assert!((rms - 0.02).abs() < 0.001, "rms gain error {rms}");
    // and another unit has another map
    cfg.sensor.prnu_seed = 2;
    assert_ne!(noise_free_nir(&cfg, 0, 1, 0.0), a);
}

#[test]
fn projector_jitter_scales_whole_frames() {
    let mut cfg = clean_config();
    cfg.illumination.projector_jitter_rms = 0.01;
    cfg.sensor.noise_enabled = false;
    let mut sim = Simulator::new(cfg.clone(), Scene::flat_target(1.0, 1.0), 3).unwrap();
    let reference = noise_free_nir(
        &{
            let mut c = cfg.clone();
            c.illumination.projector_jitter_rms = 0.0;
            c
        },
        3,
        1,
        0.0,
    );
    let total_ref: f64 = reference.iter().sum();
    let mut gains = Vec::new();
    for k in 0..24 {
        let f = nir_minus_black(&sim.render_raw_frame(1, 1, 0, 0.01 * k as f64).unwrap());
        let g = f.iter().sum::<f64>() / total_ref;
        // one gain for the whole frame: every bright pixel moves by it
        let i = 272 * 1024 + 512;
        assert!(
            (f[i] / reference[i] - g).abs() < 2e-3,
            "pixel ratio {} vs frame gain {g}",
            f[i] / reference[i]
        );
        gains.push(g - 1.0);
    }
    let n = gains.len() as f64;
    let rms = (gains.iter().map(|g| g * g).sum::<f64>() / n).sqrt();
    // 24 draws of a 1 % rms: the sample rms lies within ±40 % of it (χ² with 24 dof, > 99.9 %)
    assert!((0.006..0.014).contains(&rms), "jitter rms {rms}");
    assert!(gains.iter().any(|g| g.abs() > 1e-4), "no jitter at all");
}

/// The shipped sensor and a scene from `config/` (the live camera's inputs).
fn shipped(scene: &str) -> (SensorConfig, Scene) {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config");
    let cfg = SensorConfig::from_toml_file(format!("{root}/sensor.toml")).unwrap();
    let scene = Scene::from_toml_file(format!("{root}/scenes/{scene}.toml")).unwrap();
    (cfg, scene)
}

/// Two capture cycles rendered by a simulator with and one without the noiseless-frame cache:
/// every frame is the same, bit for bit (the cache may only save work), the second cycle's
/// settled states come from the cache, and the cache never holds more than it was given.
#[test]
fn the_noiseless_frame_cache_changes_no_pixel() {
    let (mut cfg, scene) = shipped("five_objects");
    // the projector's power wandering frame to frame scales the cached term per frame
    cfg.illumination.projector_jitter_rms = 0.02;
    let plan = coax_sim::capture_plan(&cfg, 2, coax_sim::PlanOptions::default()).unwrap();
    let states = plan.iter().filter(|p| p.pattern_id != PATTERN_DARK).count() / 2;
    let state_mib = 1024 * 544 * 4 / (1 << 20) + 1;
    // room for every state, and room for two (evicting on every other frame)
    for limit_mib in [64, 2 * state_mib] {
        let mut plain = Simulator::new(cfg.clone(), scene.clone(), 11).unwrap();
        let mut cached = Simulator::new(cfg.clone(), scene.clone(), 11).unwrap();
        cached.set_noiseless_cache_mib(limit_mib);
        for (i, p) in plan.iter().enumerate() {
            let a =
                plain.render_raw_frame(p.subrange_index, p.pattern_id, p.pattern_shift, p.time_s).unwrap();
            let b =
                cached.render_raw_frame(p.subrange_index, p.pattern_id, p.pattern_shift, p.time_s).unwrap();
            assert_eq!(a.state, b.state, "frame {i}");
            let differing = a.raw_mosaic.iter().zip(&b.raw_mosaic).filter(|(x, y)| x != y).count();
            assert_eq!(
                differing, 0,
                "frame {i} ({p:?}) with a {limit_mib} MiB cache: {differing} pixels differ"
            );
            let stats = cached.noiseless_cache_stats();
            assert!(stats.bytes <= limit_mib << 20, "{stats:?} over {limit_mib} MiB");
        }
        let stats = cached.noiseless_cache_stats();
        assert_eq!(plain.noiseless_cache_stats().entries, 0, "off unless asked for");
        eprintln!("{limit_mib} MiB: {states} patterned frames a cycle, {stats:?}");
        if limit_mib == 64 {
            // the second cycle repeats the first one's settled states
            assert!(stats.hits >= (states / 2) as u64, "{stats:?}");
            assert_eq!(stats.evictions, 0, "{stats:?}");
        } else {
            assert!(stats.entries <= 2 && stats.evictions > 0, "{stats:?}");
        }
    }
}

/// A moving scene is ray cast anew for every frame: nothing is kept for it.
#[test]
fn the_noiseless_frame_cache_keeps_nothing_of_a_moving_scene() {
    let (cfg, scene) = shipped("moving_sphere");
    assert!(!scene.is_static());
    let mut sim = Simulator::new(cfg, scene, 3).unwrap();
    sim.set_noiseless_cache_mib(64);
    for k in 0..4 {
        sim.render_raw_frame(1, 1, 0, 1.0 + f64::from(k) / 170.0).unwrap();
    }
    let stats = sim.noiseless_cache_stats();
    assert_eq!((stats.entries, stats.hits), (0, 0), "{stats:?}");
}
