//! `coax run`: the simulated sensor end to end — the main job. It calibrates the simulated sensor
//! from simulated flat targets (once; the file is cached), captures a scene cycle after cycle,
//! estimates and merges depth, publishes depth, σ, the coloured cloud, RGB and camera info over
//! zenoh (rmw_zenoh keys, so ROS 2 and Python zenoh clients see them), records them into an MCAP
//! bag, writes previews, and reports accuracy against the simulator's ground truth.
//!
//! Everything runs in one process here; the five separate nodes of DESIGN.md §3 reuse the same
//! estimator/merger libraries (node processes are the subject of a later issue).

use crate::launch::monitor::accuracy;
use crate::pipeline::{CycleOutput, Pipeline};
use crate::products::OutputBag;
use crate::simcal::sim_calibration;
use anyhow::{Context, Result};
use clap::Args;
use coax_camera::{Camera, Exposure, SimCamera};
use coax_depth_estimator::{DepthEstimatorNode, Estimator, EstimatorConfig, Mode};
use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics;
use coax_sim::{PlanOptions, Scene, SensorConfig};
use coax_subrange_merger::preview::{depth_colormap, write_ply};
use coax_subrange_merger::{MergerNodeConfig, PinholeModel, SubrangeMergerNode, Wants};
use coax_wire::{CommonArgs, Node, Qos};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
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
    #[arg(long, default_value = "auto")]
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
    let merger_cfg = MergerNodeConfig {
        subrange_count: u8::try_from(sensor.subranges.len()).unwrap_or(u8::MAX).max(1),
        ..MergerNodeConfig::default()
    };
    let merger = SubrangeMergerNode::new(merger_cfg, model)?;
    let mut pipe = Pipeline::new(DepthEstimatorNode::new(est, a.mode), merger, Wants::RAW);
    let rt = coax_wire::process::runtime(1)?;
    // SIGINT/SIGTERM end the capture early; the bag, the last cycle's PNG and the PLY are still
    // finished (a background `coax run` from a script inherits an ignored SIGINT: handled too)
    let stop_signal: Arc<Mutex<Option<&'static str>>> = Arc::new(Mutex::new(None));
    {
        let _in_runtime = rt.enter();
        let mut signals = coax_wire::StopSignals::install().context("cannot handle SIGINT/SIGTERM")?;
        let slot = stop_signal.clone();
        rt.spawn(async move {
            let name = signals.recv().await;
            if let Ok(mut s) = slot.lock() {
                *s = Some(name);
            }
        });
    }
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
    let epoch_ns = coax_wire::system_time_ns().max(0) as u64;
    let mut camera = SimCamera::new(sensor.clone(), scene, a.seed, epoch_ns)?;
    let plan = coax_sim::capture_plan(&sensor, a.cycles, PlanOptions::default())?;
    println!("scene {name}: {} cycles, {} raw frames", a.cycles, plan.len());
    let mut n_cycle = 0usize;
    let mut render_s = 0.0;
    let mut last: Option<CycleOutput> = None;
    let mut emit = |c: CycleOutput, camera: &mut SimCamera, time_s: f64| -> Result<()> {
        let truth = camera.truth_depth_m(time_s);
        let depth = c.merged.fused.depth_image();
        let acc = accuracy(&depth, &truth);
        bag.write_cycle(&c, &model)?;
        let png = a.out.join(format!("depth_{n_cycle:02}.png"));
        crate::plot::with_depth_bar(&depth_colormap(&depth, c.width(), c.height(), (0.3, 2.2)), (0.3, 2.2))
            .save(&png)
            .with_context(|| format!("cannot write {}", png.display()))?;
        let ms = c.estimate_time.as_secs_f64() * 1e3 / c.frames_estimated.max(1) as f64;
        println!(
            "cycle {n_cycle}: {:5.1} % of surface pixels with depth, median |error| {:.2} %, wrong > 5 %: {:.3} % of pixels, \
             {} sub-range conflicts, estimation {ms:.1} ms per raw frame",
            acc.valid * 100.0,
            acc.median_rel * 100.0,
            acc.wrong5 * 100.0,
            c.merged.fused.conflicts
        );
        for s in &c.skipped {
            println!("  skipped: {s}");
        }
        if let Some(p) = &pubs {
            let stamp = c.merged.stamp_ns();
            let info = model.camera_info(
                Header::new(stamp, topics::FRAME_OPTICAL),
                c.width() as u32,
                c.height() as u32,
            );
            let diag = DiagnosticArray {
                header: Header::new(stamp, ""),
                status: vec![DiagnosticStatus {
                    level: if acc.valid > 0.0 { DiagnosticStatus::OK } else { DiagnosticStatus::WARN },
                    name: "coax: depth pipeline".into(),
                    message: format!("{:.1} % valid", acc.valid * 100.0),
                    hardware_id: "sim".into(),
                    values: vec![
                        KeyValue { key: "estimation_ms_per_frame".into(), value: format!("{ms:.2}") },
                        KeyValue { key: "conflicts".into(), value: c.merged.fused.conflicts.to_string() },
                    ],
                }],
            };
            rt.block_on(async {
                if let Some(m) = &c.merged.depth {
                    p.depth.publish(m).await?;
                }
                if let Some(m) = &c.merged.sigma {
                    p.sigma.publish(m).await?;
                }
                if let Some(m) = &c.merged.points {
                    p.points.publish(m).await?;
                }
                if let Some(m) = &c.merged.color {
                    p.color.publish(m).await?;
                }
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
        if let Some(name) = stop_signal.lock().ok().and_then(|s| *s) {
            println!("{name}: stopping after {seq} of {} raw frames; finishing the outputs", plan.len());
            break;
        }
        let exposure = Exposure {
            sequence: seq as u64,
            stamp_ns: coax_camera::frames::stamp_ns(epoch_ns, pf.time_s),
            time_s: pf.time_s,
            subrange: u8::try_from(pf.subrange_index).context("sub-range index does not fit u8")?,
            lens_power_dpt: None,
            lens_settled: true,
            pattern_id: pf.pattern_id,
            pattern_shift: pf.pattern_shift,
        };
        let t = Instant::now();
        let (raw, _) = camera.render(&exposure)?;
        render_s += t.elapsed().as_secs_f64();
        let scale = camera.color_scale(&raw);
        for c in pipe.push(raw, &scale) {
            emit(c, &mut camera, last_time)?;
        }
        last_time = pf.time_s;
    }
    for c in pipe.flush() {
        emit(c, &mut camera, last_time)?;
    }
    bag.finish()?;
    if let Some(cloud) = last.as_ref().and_then(|c| c.merged.points.as_ref()) {
        let ply = a.out.join("points.ply");
        write_ply(&ply, cloud).with_context(|| format!("cannot write {}", ply.display()))?;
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
