//! `coax run`: the simulated sensor end to end — the main job. It calibrates the simulated sensor
//! from simulated flat targets (once; the file is cached), captures a scene cycle after cycle,
//! estimates and merges depth, publishes depth, σ, the coloured cloud, RGB and camera info over
//! zenoh (rmw_zenoh keys, so ROS 2 and Python zenoh clients see them), records them into an MCAP
//! bag, writes previews, and reports accuracy against the simulator's ground truth.
//!
//! Everything runs in one process here; the five separate nodes of DESIGN.md §3 reuse the same
//! estimator/merger libraries (node processes are the subject of a later issue).

use crate::cmd::depth::{OutputBag, depth_colormap};
use crate::frames::raw_frame;
use crate::pipeline::{CycleOutput, Mode, Pipeline};
use anyhow::{Context, Result};
use clap::Args;
use coax_depth::{Calibration, CalibrationBuilder, CalibrationConfig, Estimator, EstimatorConfig};
use coax_merge::{MergerConfig, PinholeModel};
use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2, RegionOfInterest};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics;
use coax_sim::{PlanOptions, Scene, SensorConfig, Simulator};
use coax_wire::{CommonArgs, Node, Qos};
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// `coax run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scene description (TOML).
    #[arg(long, default_value = "config/scenes/five_objects.toml")]
    pub scene: PathBuf,
    /// Simulated sensor parameters.
    #[arg(long, default_value = "config/sensor.toml")]
    pub sensor: PathBuf,
    /// Calibration file; built from simulated flat targets (and cached in --out) when absent.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Sensor cycles to capture (each: every sub-range, a dark frame and every phase shift).
    #[arg(long, default_value_t = 3)]
    pub cycles: u32,
    /// Output directory: run.mcap, preview PNGs, the last cloud as PLY, the cached calibration.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// Estimation mode.
    #[arg(long, value_enum, default_value = "auto")]
    pub mode: Mode,
    /// Do not publish over zenoh.
    #[arg(long)]
    pub no_publish: bool,
    /// Simulation seed.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    #[command(flatten)]
    pub common: CommonArgs,
}

fn file_hash(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Sha256::digest(&bytes).iter().take(8).map(|b| format!("{b:02x}")).collect())
}

/// Load the calibration file given, or the cached calibration of this sensor config in `out`,
/// or build one from simulated flat targets (36 distances, 0.30–2.2 m) and cache it.
pub fn sim_calibration(
    given: Option<&Path>,
    sensor_path: &Path,
    sensor: &SensorConfig,
    out: &Path,
    seed: u64,
) -> Result<Arc<Calibration>> {
    if let Some(p) = given {
        return Ok(Arc::new(Calibration::load(p)?));
    }
    let tag = format!(
        "simulated flat targets, sensor config {} sha256:{}",
        sensor_path.display(),
        file_hash(sensor_path)?
    );
    let cache = out.join("calibration.json");
    if let Ok(c) = Calibration::load(&cache)
        && c.source == tag
    {
        println!("using cached calibration {}", cache.display());
        return Ok(Arc::new(c));
    }
    println!(
        "calibrating the simulated sensor from flat targets at 36 distances, 0.30–2.2 m (once; cached)…"
    );
    let t0 = Instant::now();
    let plan = coax_sim::calibration_plan(sensor, 36, 0.30, 2.2, &[0.8, 0.5], 1, PlanOptions::default())?;
    let mut builder = CalibrationBuilder::new(CalibrationConfig::default(), &tag);
    for pass in 0..2u64 {
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(1.0, 0.8), seed + 1000 + pass)?;
        let mut seq = 0;
        for step in &plan {
            sim.set_scene(step.target.scene());
            for pf in &step.frames {
                let f =
                    sim.render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)?;
                let raw = raw_frame(&f, pf.subrange_index as u8, seq, 0);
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
    let cal = builder.finish()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    cal.save(&cache)?;
    println!("calibrated in {:.0} s → {}", t0.elapsed().as_secs_f64(), cache.display());
    Ok(Arc::new(cal))
}

struct Publishers {
    node: Node,
    depth: coax_wire::Publisher<Image>,
    sigma: coax_wire::Publisher<Image>,
    points: coax_wire::Publisher<PointCloud2>,
    color: coax_wire::Publisher<Image>,
    info: coax_wire::Publisher<CameraInfo>,
    diag: coax_wire::Publisher<DiagnosticArray>,
}

impl Publishers {
    async fn open(common: &CommonArgs) -> Result<Self> {
        let node = Node::open("coax_sensor", common).await?;
        let q = Qos::sensor_data();
        Ok(Self {
            depth: node.publisher(topics::DEPTH_IMAGE, q).await?,
            sigma: node.publisher(topics::DEPTH_SIGMA, q).await?,
            points: node.publisher(topics::POINTS, q).await?,
            color: node.publisher(topics::CAMERA_COLOR, q).await?,
            info: node.publisher(topics::CAMERA_INFO, q).await?,
            diag: node.publisher(topics::DIAGNOSTICS, Qos::default()).await?,
            node,
        })
    }
}

/// ROS puts pixel centres at integer coordinates, contract v1 at u + 0.5: the principal point
/// moves by half a pixel between the two conventions.
fn camera_info(stamp_ns: u64, m: &PinholeModel, w: u32, h: u32) -> CameraInfo {
    let (cx, cy) = (m.cx_px - 0.5, m.cy_px - 0.5);
    CameraInfo {
        header: Header::new(stamp_ns, topics::FRAME_OPTICAL),
        height: h,
        width: w,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [m.fx_px, 0.0, cx, 0.0, m.fy_px, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [m.fx_px, 0.0, cx, 0.0, 0.0, m.fy_px, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    }
}

/// Accuracy of one cycle against the truth depth.
struct Accuracy {
    valid: f64,
    median_rel: f64,
    wrong5: f64,
}

/// Accuracy of a merged depth image (NIR resolution) against the simulator's truth.
fn accuracy(depth: &[f32], truth: &[f32]) -> Accuracy {
    let mut rel = Vec::new();
    let mut considered = 0usize;
    for (z, t) in depth.iter().zip(truth) {
        if !t.is_finite() {
            continue;
        }
        considered += 1;
        if z.is_finite() {
            rel.push(((z - t) / t).abs());
        }
    }
    let wrong = rel.iter().filter(|r| **r > 0.05).count();
    rel.sort_by(f32::total_cmp);
    Accuracy {
        valid: rel.len() as f64 / considered.max(1) as f64,
        median_rel: rel.get(rel.len() / 2).copied().map_or(f64::NAN, f64::from),
        wrong5: wrong as f64 / considered.max(1) as f64,
    }
}

/// Run `coax run`.
pub fn run(a: RunArgs) -> Result<()> {
    let sensor = SensorConfig::from_toml_file(&a.sensor)?;
    let scene = Scene::from_toml_file(&a.scene)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let cal = sim_calibration(a.calibration.as_deref(), &a.sensor, &sensor, &a.out, a.seed)?;
    let model = PinholeModel {
        fx_px: cal.sensor.fx_px,
        fy_px: cal.sensor.fy_px,
        cx_px: cal.sensor.cx_px,
        cy_px: cal.sensor.cy_px,
    };
    let est = Estimator::new(cal.clone(), EstimatorConfig::default())?;
    let mut pipe = Pipeline::new(est, MergerConfig::default(), a.mode);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
    let pubs = if a.no_publish { None } else { Some(rt.block_on(Publishers::open(&a.common))?) };
    if pubs.is_some() {
        println!(
            "publishing {} {} {} {} on zenoh domain {} (peer mode; see --connect/--listen)",
            topics::DEPTH_IMAGE,
            topics::POINTS,
            topics::CAMERA_COLOR,
            topics::CAMERA_INFO,
            a.common.domain_id().unwrap_or(0)
        );
    }
    let bag_path = a.out.join("run.mcap");
    let mut bag = OutputBag::create(&bag_path)?;
    let name = scene.name.clone();
    let mut sim = Simulator::new(sensor.clone(), scene, a.seed)?;
    let plan = coax_sim::capture_plan(&sensor, a.cycles, PlanOptions::default())?;
    let epoch_ns = coax_wire::system_time_ns().max(0) as u64;
    println!("scene {name}: {} cycles, {} raw frames", a.cycles, plan.len());
    let mut n_cycle = 0usize;
    let mut render_s = 0.0;
    let mut last: Option<CycleOutput> = None;
    let mut emit = |c: CycleOutput, sim: &mut Simulator, time_s: f64| -> Result<()> {
        let truth = sim.truth_depth_m(time_s);
        let depth = c.fused.depth_image();
        let acc = accuracy(&depth, &truth);
        bag.write_cycle(&c, &model)?;
        let png = a.out.join(format!("depth_{n_cycle:02}.png"));
        depth_colormap(&depth, c.width(), c.height(), (0.3, 2.2))
            .save(&png)
            .with_context(|| format!("cannot write {}", png.display()))?;
        let ms = c.estimate_time.as_secs_f64() * 1e3 / c.frames_estimated.max(1) as f64;
        println!(
            "cycle {n_cycle}: {:5.1} % of surface pixels with depth, median |error| {:.2} %, wrong > 5 %: {:.3} % of pixels, \
             {} sub-range conflicts, estimation {ms:.1} ms per raw frame",
            acc.valid * 100.0,
            acc.median_rel * 100.0,
            acc.wrong5 * 100.0,
            c.fused.conflicts
        );
        for s in &c.skipped {
            println!("  skipped: {s}");
        }
        if let Some(p) = &pubs {
            let info = camera_info(c.stamp_ns, &model, c.width() as u32, c.height() as u32);
            let diag = DiagnosticArray {
                header: Header::new(c.stamp_ns, ""),
                status: vec![DiagnosticStatus {
                    level: if acc.valid > 0.0 { DiagnosticStatus::OK } else { DiagnosticStatus::WARN },
                    name: "coax: depth pipeline".into(),
                    message: format!("{:.1} % valid", acc.valid * 100.0),
                    hardware_id: "sim".into(),
                    values: vec![
                        KeyValue { key: "estimation_ms_per_frame".into(), value: format!("{ms:.2}") },
                        KeyValue { key: "conflicts".into(), value: c.fused.conflicts.to_string() },
                    ],
                }],
            };
            rt.block_on(async {
                p.depth.publish(&c.depth_image()).await?;
                p.sigma.publish(&c.sigma_image()).await?;
                p.points.publish(&c.points(&model)).await?;
                p.color.publish(&c.color_image()).await?;
                p.info.publish(&info).await?;
                p.diag.publish(&diag).await?;
                anyhow::Ok(())
            })?;
        }
        n_cycle += 1;
        last = Some(c);
        Ok(())
    };
    let mut last_time = 0.0;
    for (seq, pf) in plan.iter().enumerate() {
        let t = Instant::now();
        let f = sim.render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)?;
        render_s += t.elapsed().as_secs_f64();
        let raw = raw_frame(&f, pf.subrange_index as u8, seq as u64, epoch_ns);
        if let Some(c) = pipe.push(raw) {
            emit(c, &mut sim, last_time)?;
        }
        last_time = pf.time_s;
    }
    if let Some(c) = pipe.flush() {
        emit(c, &mut sim, last_time)?;
    }
    bag.finish()?;
    if let Some(c) = &last {
        let cloud = c.points(&model);
        let ply = a.out.join("points.ply");
        write_ply(&ply, &cloud)?;
    }
    if let Some(p) = pubs {
        rt.block_on(p.node.close())?;
    }
    println!(
        "done: {n_cycle} merged cycles → {} (and depth_*.png, points.ply in {}); simulator {:.1} ms per frame",
        bag_path.display(),
        a.out.display(),
        render_s * 1e3 / plan.len().max(1) as f64
    );
    Ok(())
}

/// ASCII PLY of the points of an organized cloud that have depth (x, y, z, rgb).
pub(crate) fn write_ply(path: &Path, c: &PointCloud2) -> Result<()> {
    use std::io::Write as _;
    let f32_at = |p: &[u8], o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
    let pts: Vec<&[u8]> =
        c.data.chunks_exact(c.point_step as usize).filter(|p| f32_at(p, 8).is_finite()).collect();
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(
        f,
        "ply\nformat ascii 1.0\ncomment coax cloud in coax_optical_frame (z forward, x right, y down), metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    )?;
    for p in pts {
        let rgb = f32_at(p, 12).to_bits();
        writeln!(
            f,
            "{:.5} {:.5} {:.5} {} {} {}",
            f32_at(p, 0),
            f32_at(p, 4),
            f32_at(p, 8),
            (rgb >> 16) & 255,
            (rgb >> 8) & 255,
            rgb & 255
        )?;
    }
    Ok(())
}
