//! Shared fixtures: the simulated sensor as a source of contract-v1 RawFrames, and a calibration
//! built from simulated flat-target captures through the public calibration API.
#![allow(dead_code, clippy::unwrap_used, clippy::needless_range_loop)]

pub mod edges;

use coax_depth_estimator::{Calibration, CalibrationBuilder, CalibrationConfig};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::coax_msgs::SubrangeDepth;
use coax_msgs::image::mono16;
use coax_msgs::std_msgs::Header;
use coax_sim::{RenderedFrame, Scene, SensorConfig, Simulator};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};

pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn sensor() -> SensorConfig {
    SensorConfig::from_toml_file(workspace().join("config/sensor.toml")).unwrap()
}

pub fn scene(name: &str) -> Scene {
    Scene::from_toml_file(workspace().join("config/scenes").join(name)).unwrap()
}

pub fn to_raw_frame(f: &RenderedFrame, subrange: u8, sequence: u64) -> RawFrame {
    let stamp_ns = (f.state.time_s * 1e9) as u64;
    RawFrame {
        header: Header::new(stamp_ns, "coax_optical_frame"),
        sequence,
        subrange,
        lens_power_dpt: f.lens_power_dpt,
        lens_settled: f.lens_settled,
        pattern_id: f.state.pattern_id,
        pattern_shift: f.state.pattern_shift,
        exposure_us: f.exposure_us as f32,
        mosaic: f.mosaic.to_owned(),
        bit_depth: f.bit_depth,
        image: mono16(
            Header::new(stamp_ns, "coax_optical_frame"),
            f.width as u32,
            f.height as u32,
            &f.raw_mosaic,
        ),
    }
}

/// Calibration distances: uniform in vergence over 0.30–2.2 m.
pub const CAL_DISTANCES: usize = 36;

/// Render the calibration captures of `sensor` and run both builder passes.
pub fn calibrate(
    sensor: &SensorConfig,
    cfg: CalibrationConfig,
    seed: u64,
) -> Result<Calibration, coax_depth_estimator::DepthError> {
    calibrate_with(sensor, cfg, seed, CAL_DISTANCES)
}

/// [`calibrate`] with `distances` target placements.
pub fn calibrate_with(
    sensor: &SensorConfig,
    cfg: CalibrationConfig,
    seed: u64,
    distances: usize,
) -> Result<Calibration, coax_depth_estimator::DepthError> {
    let plan = coax_sim::calibration_plan(
        sensor,
        distances,
        0.30,
        2.2,
        &[0.8, 0.5],
        1,
        coax_sim::PlanOptions::default(),
    )
    .unwrap();
    let mut builder = CalibrationBuilder::new(cfg, "simulated flat targets");
    let (mut t_render, mut t_build) = (std::time::Duration::ZERO, std::time::Duration::ZERO);
    for pass in 0..2 {
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(1.0, 0.8), seed + pass).unwrap();
        let mut seq = 0;
        for step in &plan {
            sim.set_scene(step.target.scene());
            for pf in &step.frames {
                let t = std::time::Instant::now();
                let f = sim
                    .render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)
                    .unwrap();
                let raw = to_raw_frame(&f, pf.subrange_index as u8, seq);
                t_render += t.elapsed();
                let t = std::time::Instant::now();
                seq += 1;
                if pass == 0 {
                    builder.observe_pattern(step.target.distance_m, &raw)?;
                } else {
                    builder.observe_curve(step.target.distance_m, &raw)?;
                }
                t_build += t.elapsed();
            }
        }
        if pass == 0 {
            let t = std::time::Instant::now();
            builder.measure_patterns()?;
            eprintln!("measure_patterns {:?}", t.elapsed());
        }
    }
    eprintln!("calibration: render {t_render:?}, builder passes {t_build:?}");
    builder.finish()
}

/// The default calibration, built once per test binary.
pub fn default_calibration() -> Arc<Calibration> {
    static CAL: OnceLock<Arc<Calibration>> = OnceLock::new();
    CAL.get_or_init(|| {
        let cal = calibrate(&sensor(), CalibrationConfig::default(), 1000).unwrap();
        // Kept for the exploratory probes (ignored tests) and for inspection.
        let _ = cal.save(&workspace().join("target/test-calibration.json"));
        Arc::new(cal)
    })
    .clone()
}

/// Render one settled frame of sub-range `sub` (lens commanded 50 ms before the exposure).
pub fn settled_frame(
    sim: &mut Simulator,
    sub: usize,
    pattern_id: u16,
    shift: u8,
    t0_s: f64,
    seq: u64,
) -> RawFrame {
    sim.command_lens(sub, t0_s).unwrap();
    let f = sim.render_raw_frame(sub, pattern_id, shift, t0_s + 0.05).unwrap();
    assert!(f.lens_settled, "the simulated lens settles within 50 ms");
    to_raw_frame(&f, sub as u8, seq)
}

/// Every phase shift of sub-range `sub`'s pattern, settled, 10 ms apart from `t0_s` (a
/// multi-shot set; sequence numbers are the shifts).
pub fn shift_set(sim: &mut Simulator, sensor: &SensorConfig, sub: usize, t0_s: f64) -> Vec<RawFrame> {
    let pid = sensor.subranges[sub].pattern_id;
    let k = sensor.patterns[usize::from(pid)].shift_count;
    (0..k).map(|s| settled_frame(sim, sub, pid, s, t0_s + 0.01 * f64::from(s), u64::from(s))).collect()
}

/// Shot-noise (Cramér–Rao) bound on σ_z for a fronto-parallel plane at `z_m` seen in sub-range
/// `sub` through an `n × n` window, from the simulator's optics and noise settings alone
/// (`coax_sim::bound`, independent of the estimator under test). Use on the central field.
pub fn shot_noise_bound_m(sensor: &SensorConfig, sub: usize, z_m: f64, albedo: f64, n: usize) -> f64 {
    coax_sim::bound::depth_sigma_bound_m(sensor, sub, z_m, albedo, n).unwrap()
}

/// Error statistics of `depth` against `truth` over pixels where `mask` holds.
#[derive(Debug, Clone, Copy)]
pub struct ErrorStats {
    pub valid_fraction: f64,
    pub bias_m: f64,
    pub sd_m: f64,
    pub median_rel: f64,
    pub wrong_5pct_fraction: f64,
    pub mean_sigma_m: f64,
    pub z_score_sd: f64,
    pub count: usize,
}

/// An estimate as the merger takes it, stamped 0: the tests render sub-ranges seconds apart in
/// simulation time, and a bench of still frames has nothing stale in it.
pub fn for_merger(mut r: SubrangeDepth) -> SubrangeDepth {
    r.header.stamp = Default::default();
    r
}

/// The cells of an estimate, decoded once.
#[derive(Debug, Clone)]
pub struct Cells {
    pub depth_m: Vec<f32>,
    pub sigma_m: Vec<f32>,
    pub stride_px: usize,
    pub width: usize,
    pub height: usize,
    pub valid_pixels: u32,
    pub signal_pixels: u32,
}

pub fn cells(r: &SubrangeDepth) -> Cells {
    Cells {
        depth_m: r.depth_cells(),
        sigma_m: r.sigma_cells(),
        stride_px: usize::from(r.cell_px),
        width: r.image_width as usize,
        height: r.image_height as usize,
        valid_pixels: r.valid_pixels,
        signal_pixels: r.signal_pixels,
    }
}

impl Cells {
    /// Cells expanded to NIR resolution.
    pub fn expand(&self, values: &[f32]) -> Vec<f32> {
        coax_subrange_merger::CellLayout { width: self.width, height: self.height, stride_px: self.stride_px }
            .expand(values)
    }
}

pub fn error_stats(depth: &[f32], sigma: &[f32], truth: &[f32], mask: impl Fn(usize) -> bool) -> ErrorStats {
    let (mut errs, mut rels, mut zs, mut sigs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut considered = 0usize;
    for i in 0..depth.len() {
        if !mask(i) || !truth[i].is_finite() {
            continue;
        }
        considered += 1;
        if depth[i].is_finite() {
            assert!(sigma[i].is_finite() && sigma[i] > 0.0, "valid depth at {i} without a finite σ");
            let e = depth[i] as f64 - truth[i] as f64;
            errs.push(e);
            rels.push((e / truth[i] as f64).abs());
            zs.push(e / sigma[i] as f64);
            sigs.push(sigma[i] as f64);
        }
    }
    let n = errs.len().max(1) as f64;
    let bias = errs.iter().sum::<f64>() / n;
    let sd = (errs.iter().map(|e| (e - bias).powi(2)).sum::<f64>() / n).sqrt();
    let zm = zs.iter().sum::<f64>() / n;
    let zsd = (zs.iter().map(|e| (e - zm).powi(2)).sum::<f64>() / n).sqrt();
    let mut r = rels.clone();
    r.sort_by(f64::total_cmp);
    ErrorStats {
        valid_fraction: errs.len() as f64 / considered.max(1) as f64,
        bias_m: bias,
        sd_m: sd,
        median_rel: r.get(r.len() / 2).copied().unwrap_or(f64::NAN),
        wrong_5pct_fraction: rels.iter().filter(|&&x| x > 0.05).count() as f64 / considered.max(1) as f64,
        mean_sigma_m: sigs.iter().sum::<f64>() / n,
        z_score_sd: zsd,
        count: errs.len(),
    }
}

/// Render the calibration captures of `sensor` with plan options `opts` (e.g. a single-shift
/// capture) at `distances` placements and run both builder passes, keeping the report.
pub fn calibrate_captures(
    sensor: &SensorConfig,
    cfg: CalibrationConfig,
    seed: u64,
    distances: usize,
    opts: coax_sim::PlanOptions,
) -> Result<(Calibration, coax_depth_estimator::CalibrationReport), coax_depth_estimator::DepthError> {
    let plan = coax_sim::calibration_plan(sensor, distances, 0.30, 2.2, &[0.8, 0.5], 1, opts).unwrap();
    let mut builder = CalibrationBuilder::new(cfg, "simulated flat targets");
    for pass in 0..2 {
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(1.0, 0.8), seed + pass).unwrap();
        let mut seq = 0;
        for step in &plan {
            sim.set_scene(step.target.scene());
            for pf in &step.frames {
                let f = sim
                    .render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)
                    .unwrap();
                let raw = to_raw_frame(&f, pf.subrange_index as u8, seq);
                seq += 1;
                if pass == 0 {
                    builder.observe_pattern(step.target.distance_m, &raw)?;
                } else {
                    builder.observe_curve(step.target.distance_m, &raw)?;
                }
            }
        }
        if pass == 0 {
            builder.measure_patterns()?;
        }
    }
    builder.finish_with_report()
}
