//! `coax bench`: depth error against run time over the estimator's knobs (window, stride, basis,
//! precision, single/multi-shot, sub-range count) on a fixed set of simulated scenes, and error
//! against the shot-noise bound. Writes `bench.csv`, `pareto.png` (median relative error vs
//! ms per raw frame, Pareto front marked) and `bound.png` (σ_z / bound per configuration).
//!
//! Times are the fastest of `--repeats` runs of the same frames in this process, on one thread
//! (on a shared machine the noise only ever adds time, so the minimum is the steadiest
//! statistic); compare rows of one run, not runs on different days.

use crate::plot::{PALETTE, Plot, Series, Style};
use crate::simcal::sim_calibration;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use coax_camera::frames::raw_frame;
use coax_depth_estimator::{DepthEstimatorNode, Estimator, EstimatorConfig, FitBasis, Mode, Precision};
use coax_msgs::coax_msgs::RawFrame;
use coax_sim::{Scene, SensorConfig, Simulator};
use coax_subrange_merger::{
    MergerConfig, MergerInput, MergerNodeConfig, PinholeModel, SubrangeMergerNode, Wants,
};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// `coax bench`.
#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    /// `live`: the live pipeline at the sensor's rate; without: the estimator's knobs.
    #[command(subcommand)]
    pub what: Option<BenchWhat>,
    /// Simulated sensor parameters.
    #[arg(long, default_value = "config/sensor.toml")]
    pub sensor: PathBuf,
    /// Calibration file; built from simulated flat targets (cached in --out) when absent.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// Output directory for bench.csv, pareto.png, bound.png (and the cached calibration).
    #[arg(long, default_value = "out/bench")]
    pub out: PathBuf,
    /// Timing repeats per configuration (the fastest is reported).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Simulation seed.
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

struct Knobs {
    name: String,
    cfg: EstimatorConfig,
    mode: Mode,
    /// sub-ranges used (skipping the others is the "sub-range count" knob)
    subranges: Vec<usize>,
}

fn knob_grid(n_sub: usize) -> Vec<Knobs> {
    let d = EstimatorConfig::default;
    let all: Vec<usize> = (0..n_sub).collect();
    let mut v = vec![Knobs {
        name: "default (auto, w16, s4, f32, single)".into(),
        cfg: d(),
        mode: Mode::Single,
        subranges: all.clone(),
    }];
    for w in [8usize, 24, 32, 48] {
        v.push(Knobs {
            name: format!("window {w}"),
            cfg: EstimatorConfig { window_px: w, ..d() },
            mode: Mode::Single,
            subranges: all.clone(),
        });
    }
    for s in [1usize, 2, 8] {
        v.push(Knobs {
            name: format!("stride {s}"),
            cfg: EstimatorConfig { stride_px: s, ..d() },
            mode: Mode::Single,
            subranges: all.clone(),
        });
    }
    for (n, b) in [
        ("known_phase", FitBasis::KnownPhase),
        ("quadrature", FitBasis::Quadrature),
        ("gradient", FitBasis::KnownPhaseGradient),
    ] {
        v.push(Knobs {
            name: format!("basis {n}"),
            cfg: EstimatorConfig { basis: b, ..d() },
            mode: Mode::Single,
            subranges: all.clone(),
        });
    }
    v.push(Knobs {
        name: "2 threads".into(),
        cfg: EstimatorConfig { threads: 2, ..d() },
        mode: Mode::Single,
        subranges: all.clone(),
    });
    v.push(Knobs {
        name: "f64".into(),
        cfg: EstimatorConfig { precision: Precision::F64, ..d() },
        mode: Mode::Single,
        subranges: all.clone(),
    });
    for w in [4usize, 8, 16] {
        v.push(Knobs {
            name: format!("multi-shot K=5, pool {w}"),
            cfg: EstimatorConfig { multishot_window_px: w, ..d() },
            mode: Mode::Multi,
            subranges: all.clone(),
        });
    }
    if n_sub > 1 {
        v.push(Knobs {
            name: "2 sub-ranges (middle, far)".into(),
            cfg: d(),
            mode: Mode::Single,
            subranges: (1..n_sub).collect(),
        });
    }
    v
}

struct SceneFrames {
    name: String,
    /// per sub-range: the K phase-shifted frames
    frames: Vec<Vec<RawFrame>>,
    truth: Vec<f32>,
    /// (sub-range, z) for fronto-parallel planes, for the bound
    plane: Option<(usize, f64)>,
}

fn render_scene(
    sensor: &SensorConfig,
    name: &str,
    scene: Scene,
    seed: u64,
    plane: Option<(usize, f64)>,
) -> Result<SceneFrames> {
    let mut sim = Simulator::new(sensor.clone(), scene, seed)?;
    let mut frames = Vec::new();
    let mut seq = 0;
    for (sub, sr) in sensor.subranges.iter().enumerate() {
        let k = sensor.patterns.get(usize::from(sr.pattern_id)).map_or(1, |p| p.shift_count);
        let t0 = sub as f64;
        sim.command_lens(sub, t0)?;
        let mut set = Vec::new();
        for shift in 0..k {
            let f = sim.render_raw_frame(sub, sr.pattern_id, shift, t0 + 0.05 + 0.006 * f64::from(shift))?;
            set.push(raw_frame(&f, sub as u8, seq, 0));
            seq += 1;
        }
        frames.push(set);
    }
    Ok(SceneFrames { name: name.into(), frames, truth: sim.truth_depth_m(0.0).to_vec(), plane })
}

struct Row {
    knobs: usize,
    scene: usize,
    ms_per_frame: f64,
    valid: f64,
    median_rel: f64,
    wrong5: f64,
    sd_over_bound: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Run `coax bench`.
pub fn bench(a: BenchArgs) -> Result<()> {
    let sensor = SensorConfig::from_toml_file(&a.sensor)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let cal = sim_calibration(a.calibration.as_deref(), &a.sensor, &sensor, &a.out, a.seed)?;
    let n_sub = sensor.subranges.len();
    println!("rendering the benchmark scenes…");
    let mut scenes = Vec::new();
    for (sub, z) in [(0usize, 0.42), (1, 0.7), (2, 1.4)] {
        if sub < n_sub {
            let name = format!("plane {z} m (sub-range {sub})");
            scenes.push(render_scene(
                &sensor,
                &name,
                Scene::flat_target(z, 0.8),
                a.seed + sub as u64,
                Some((sub, z)),
            )?);
        }
    }
    for f in ["tilted_plane.toml", "stepped.toml", "textured.toml"] {
        let p = PathBuf::from("config/scenes").join(f);
        let scene = Scene::from_toml_file(&p)?;
        scenes.push(render_scene(&sensor, f.trim_end_matches(".toml"), scene, a.seed, None)?);
    }
    let grid = knob_grid(n_sub);
    let mut ests = Vec::with_capacity(grid.len());
    for k in &grid {
        ests.push(DepthEstimatorNode::new(Estimator::new(cal.clone(), k.cfg.clone())?, k.mode));
    }
    // The scenes' sub-ranges are rendered a second apart: nothing is stale in a bench.
    let merger_cfg = MergerNodeConfig {
        fusion: MergerConfig { max_age_ns: u64::MAX, ..MergerConfig::default() },
        subrange_count: u8::try_from(n_sub).unwrap_or(u8::MAX),
        ..MergerNodeConfig::default()
    };
    // Only the fused cells are timed (the images and cloud are the merger bench's subject).
    let no_products = Wants { depth: false, sigma: false, points: false, ..Wants::RAW };
    // Repeats go round-robin over the configurations, so a burst of load on a shared machine
    // slows one repeat of every configuration rather than every repeat of one. Repeat 0 is the
    // warm-up (precomputation per pattern is cached) and gives the maps that are scored.
    let mut times = vec![vec![Vec::new(); scenes.len()]; grid.len()];
    let mut fused = vec![vec![None; scenes.len()]; grid.len()];
    for rep in 0..=a.repeats {
        for (ki, k) in grid.iter().enumerate() {
            for (si, sc) in scenes.iter().enumerate() {
                let est = &mut ests[ki];
                let mut merger = SubrangeMergerNode::new(merger_cfg.clone(), PinholeModel::CONTRACT_V1)?;
                let t = Instant::now();
                let mut frames_used = 0usize;
                let mut merged = None;
                for &sub in &k.subranges {
                    let set = &sc.frames[sub];
                    let frames = if k.mode == Mode::Multi { &set[..] } else { &set[..1] };
                    let mut estimates = Vec::new();
                    for f in frames {
                        estimates.extend(est.step(f.clone()).estimates);
                    }
                    let step = est.flush();
                    estimates.extend(step.estimates);
                    if let Some(e) = step.errors.first() {
                        anyhow::bail!("{}: {}: {e}", k.name, sc.name);
                    }
                    for e in estimates {
                        frames_used += usize::from(e.depth.shot_count);
                        merged = merger.step(MergerInput::Depth(e.depth), no_products)?.or(merged);
                    }
                }
                let f = merged.or_else(|| merger.flush(no_products)).map(|m| m.fused);
                if rep == 0 {
                    fused[ki][si] = f;
                } else {
                    times[ki][si].push(t.elapsed().as_secs_f64() * 1e3 / frames_used.max(1) as f64);
                }
            }
        }
        let what = if rep == 0 { "warm-up".to_string() } else { format!("repeat {rep} of {}", a.repeats) };
        println!("  {what} done ({} configurations × {} scenes)", grid.len(), scenes.len());
    }
    let mut rows = Vec::new();
    for (ki, k) in grid.iter().enumerate() {
        let est = &ests[ki];
        for (si, sc) in scenes.iter().enumerate() {
            let times = &times[ki][si];
            let Some(f) = &fused[ki][si] else { continue };
            let (mut rel, mut err, mut considered) = (Vec::new(), Vec::new(), 0usize);
            let (w, h) = (f.width(), f.height());
            for (i, (z, t)) in f.depth_image().iter().zip(&sc.truth).enumerate() {
                let (x, y) = (i % w, i / w);
                let central = x >= w / 4 && x < 3 * w / 4 && y >= h / 4 && y < 3 * h / 4;
                if !t.is_finite() || (sc.plane.is_some() && !central) {
                    continue;
                }
                considered += 1;
                if z.is_finite() {
                    rel.push(f64::from(((z - t) / t).abs()));
                    err.push(f64::from(z - t));
                }
            }
            let sd_over_bound = match sc.plane {
                Some((sub, z)) if !err.is_empty() && k.mode != Mode::Multi => {
                    let window = est.estimator().effective_window(&sc.frames[sub][0]);
                    let bound = coax_sim::bound::depth_sigma_bound_m(&sensor, sub, z, 0.8, window)?;
                    let m = err.iter().sum::<f64>() / err.len() as f64;
                    (err.iter().map(|e| (e - m).powi(2)).sum::<f64>() / err.len() as f64).sqrt() / bound
                }
                _ => f64::NAN,
            };
            let wrong = rel.iter().filter(|r| **r > 0.05).count();
            rows.push(Row {
                knobs: ki,
                scene: si,
                ms_per_frame: times.iter().copied().reduce(f64::min).unwrap_or(f64::NAN),
                valid: rel.len() as f64 / considered.max(1) as f64,
                median_rel: median(rel.clone()),
                wrong5: wrong as f64 / considered.max(1) as f64,
                sd_over_bound,
            });
        }
    }
    // CSV
    let mut csv = String::from(
        "config,scene,ms_per_raw_frame,valid_fraction,median_rel_error,wrong_over_5pct,sd_over_bound\n",
    );
    for r in &rows {
        let _ = writeln!(
            csv,
            "\"{}\",\"{}\",{:.3},{:.4},{:.5},{:.5},{:.3}",
            grid[r.knobs].name,
            scenes[r.scene].name,
            r.ms_per_frame,
            r.valid,
            r.median_rel,
            r.wrong5,
            r.sd_over_bound
        );
    }
    let csv_path = a.out.join("bench.csv");
    std::fs::write(&csv_path, &csv).with_context(|| format!("cannot write {}", csv_path.display()))?;
    // Per configuration: median over scenes of time and error; Pareto front of (time, error).
    let mut summary: Vec<(usize, f64, f64, f64, f64)> = grid
        .iter()
        .enumerate()
        .map(|(ki, _)| {
            let mine: Vec<&Row> = rows.iter().filter(|r| r.knobs == ki).collect();
            let t = median(mine.iter().map(|r| r.ms_per_frame).collect());
            let e = median(mine.iter().map(|r| r.median_rel).collect());
            let wrong = mine.iter().map(|r| r.wrong5).fold(0.0, f64::max);
            let b = median(mine.iter().map(|r| r.sd_over_bound).filter(|x| x.is_finite()).collect());
            (ki, t, e, wrong, b)
        })
        .collect();
    summary.sort_by(|x, y| x.1.total_cmp(&y.1));
    let mut front = Vec::new();
    let mut best = f64::INFINITY;
    for s in &summary {
        if s.2 < best {
            best = s.2;
            front.push(s.0);
        }
    }
    // Both figures number the configurations alike and carry the key to those numbers.
    let key: Vec<String> =
        grid.iter().enumerate().map(|(ki, k)| format!("{:>2} {}", ki + 1, k.name)).collect();
    let front_points = || summary.iter().filter(|s| front.contains(&s.0)).map(|s| (s.1, s.2 * 100.0));
    let plot = Plot {
        title: format!(
            "DEPTH ERROR AGAINST RUN TIME: MEDIAN OVER {} SCENES, FASTEST OF {} RUN{} ON ONE CORE",
            scenes.len(),
            a.repeats,
            if a.repeats == 1 { "" } else { "S" }
        ),
        x_label: "RUN TIME PER RAW FRAME (MS, LOG SCALE)".into(),
        y_label: "MEDIAN |DEPTH ERROR| / DEPTH (%)".into(),
        series: vec![
            Series {
                label: "configuration (number: see key)".into(),
                color: PALETTE[0],
                points: summary.iter().map(|s| (s.1, s.2 * 100.0)).collect(),
                style: Style::Points,
            },
            Series {
                label: "pareto front: none is faster and more accurate".into(),
                color: PALETTE[3],
                points: front_points().collect(),
                style: Style::LinePoints,
            },
        ],
        log_x: true,
        point_labels: summary.iter().map(|s| (s.1, s.2 * 100.0, (s.0 + 1).to_string())).collect(),
        notes: key.clone(),
        ..Plot::default()
    };
    plot.save(&a.out.join("pareto.png"))?;
    let bound = Plot {
        title: "DEPTH NOISE OVER THE SHOT-NOISE BOUND, FRONTO-PARALLEL PLANES (SINGLE-SHOT)".into(),
        x_label: "CONFIGURATION (SEE KEY; MULTI-SHOT HAS NO SINGLE-FRAME BOUND)".into(),
        y_label: "SD(DEPTH) / BOUND".into(),
        series: vec![Series {
            label: "median over the planes".into(),
            color: PALETTE[2],
            points: grid
                .iter()
                .enumerate()
                .map(|(ki, _)| {
                    (
                        (ki + 1) as f64,
                        median(
                            rows.iter()
                                .filter(|r| r.knobs == ki)
                                .map(|r| r.sd_over_bound)
                                .filter(|x| x.is_finite())
                                .collect(),
                        ),
                    )
                })
                .collect(),
            style: Style::Points,
        }],
        integer_x: true,
        reference_y: vec![(1.0, "THE BOUND".into())],
        notes: [
            vec![
                "the merged map against one sub-range's single-frame bound: below 1 where sub-ranges overlap"
                    .to_owned(),
            ],
            key,
        ]
        .concat(),
        ..Plot::default()
    };
    bound.save(&a.out.join("bound.png"))?;
    println!(
        "\n| configuration | ms / raw frame | median rel. error | worst wrong > 5 % | σ / bound | Pareto |"
    );
    println!("|---|---|---|---|---|---|");
    for s in summary.iter() {
        println!(
            "| {} | {:.1} | {:.3} % | {:.3} % | {} | {} |",
            grid[s.0].name,
            s.1,
            s.2 * 100.0,
            s.3 * 100.0,
            if s.4.is_finite() { format!("{:.2}", s.4) } else { "–".into() },
            if front.contains(&s.0) { "yes" } else { "" }
        );
    }
    println!("\nwrote {}, pareto.png, bound.png in {}", csv_path.display(), a.out.display());
    Ok(())
}

/// `coax bench live|sink`.
#[derive(Debug, Subcommand)]
pub enum BenchWhat {
    /// The live pipeline: a looping bag source at the sensor's rate through the launched
    /// estimator and merger, measured from another process (rates, losses, exposure → cloud
    /// latency, CPU per node), per deployment variant, beside the raw zenoh floor.
    Live(LiveArgs),
    /// (internal) the floor's subscriber process.
    #[command(hide = true)]
    Sink(SinkArgs),
    /// What each product costs a consumer: messages/s, bytes, exposure → received latency and
    /// decode time of every stream beside the raw product it stands in for, on a sim launch.
    Streams(StreamsArgs),
    /// What skipping buys, on against off: sub-range scheduling on near-only, far-only and
    /// full-range scenes (merged depth rate, valid fraction, error), and the merger's CPU with
    /// and without a subscriber on the cloud.
    Skip(SkipArgs),
    /// What `bag record` keeps of raw frames at the sensor's rate: nothing lost while the disk
    /// keeps up, and on a disk paced below the stream's bandwidth every frame not in the bag
    /// counted by the recorder (published = in bag + counted missing).
    Record(RecordArgs),
}

/// `coax bench record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Raw frames per second (the sensor runs at 170).
    #[arg(long, default_value_t = 170.0)]
    pub rate_hz: f64,
    /// Seconds published per run (each second of raw frames at 170 Hz is 760 MB of bag).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Runs besides the disk as it is: a bandwidth in MiB/s (the recorder's --max-write-mib-s,
    /// a slower disk), `direct` (the recorder's --direct-io, past the page cache); `none` for
    /// the disk as it is alone.
    #[arg(long, value_delimiter = ',', default_value = "direct,400")]
    pub write_limits: Vec<String>,
    /// Shared-memory pool of the publisher and the recorder, MiB (0: TCP loopback, which tops
    /// out below 170 Hz of 4.5 MB frames on a 2-core machine).
    #[arg(long, default_value_t = 512)]
    pub shm_pool_mib: u32,
    /// The recorder's --queue-depth (128 frames: 0.75 s of slack at 170 Hz for a disk's stalls).
    #[arg(long, default_value_t = 128)]
    pub queue_depth: u32,
    /// Scene of the capture whose raw frame is published.
    #[arg(long, default_value = "config/scenes/five_objects.toml")]
    pub scene: PathBuf,
    /// Simulated sensor parameters.
    #[arg(long, default_value = "config/sensor.toml")]
    pub sensor: PathBuf,
    /// zenoh endpoint of the publisher.
    #[arg(long, default_value = "tcp/127.0.0.1:7465")]
    pub endpoint: String,
    /// Keep the recorded bags (they are read back and deleted by default: gigabytes each).
    #[arg(long)]
    pub keep_bags: bool,
    /// Output directory (capture, logs, record.md, record.json).
    #[arg(long, default_value = "out/bench-record")]
    pub out: PathBuf,
}

/// `coax bench record`.
pub fn record(a: RecordArgs) -> Result<()> {
    if !(a.rate_hz.is_finite() && a.rate_hz > 0.0 && a.rate_hz <= 10_000.0) {
        anyhow::bail!("--rate-hz {}: expected 0 < Hz <= 10000", a.rate_hz);
    }
    if !(a.seconds.is_finite() && a.seconds > 0.0 && a.seconds <= 3600.0) {
        anyhow::bail!("--seconds {}: expected 0 < s <= 3600", a.seconds);
    }
    if a.queue_depth == 0 {
        anyhow::bail!("--queue-depth must be > 0");
    }
    use crate::recordbench::DiskMode;
    let mut modes = vec![DiskMode::AsIs];
    for l in &a.write_limits {
        match l.as_str() {
            "none" => {}
            "direct" => modes.push(DiskMode::Direct),
            _ => {
                let v: f64 = l
                    .parse()
                    .map_err(|_| anyhow::anyhow!("--write-limits: {l:?} is not MiB/s, direct or none"))?;
                let v = coax_bag_recorder::throttle::check_limit(v).map_err(anyhow::Error::msg)?;
                modes.push(DiskMode::Paced(v));
            }
        }
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let capture = bench_capture(&exe, &a.out, &a.sensor, &a.scene, 1)?;
    let cfg = crate::recordbench::RecordBenchConfig {
        coax_exe: exe,
        capture,
        rate_hz: a.rate_hz,
        seconds: a.seconds,
        endpoint: a.endpoint,
        shm_pool_mib: a.shm_pool_mib,
        queue_depth: a.queue_depth,
        out: a.out.clone(),
        keep_bags: a.keep_bags,
    };
    // the disk's floor before the recordings (the state they start in) and after them
    let floor_bytes: u64 = 2 << 30;
    let frame_bytes = crate::livebench::first_raw_frame(&cfg.capture).map(|f| coax_msgs::encode(&f).len())?;
    eprintln!("coax bench record: the disk's floor (2 GiB of plain writes) …");
    let floor_before = crate::recordbench::disk_floor_mib_s(&a.out, floor_bytes, frame_bytes)?;
    let rt = crate::runtime()?;
    let mut rows = Vec::new();
    for m in modes {
        eprintln!("coax bench record: disk {m:?} …");
        rows.push(crate::recordbench::run_one(&rt, &cfg, m)?);
    }
    eprintln!("coax bench record: the disk's floor again …");
    let floor_after = crate::recordbench::disk_floor_mib_s(&a.out, floor_bytes, frame_bytes)?;
    let table = crate::recordbench::table(&cfg, &rows, (floor_before, floor_after));
    print!("{table}");
    let path = a.out.join("record.md");
    std::fs::write(&path, &table).with_context(|| format!("cannot write {}", path.display()))?;
    let json = a.out.join("record.json");
    std::fs::write(&json, serde_json::to_string_pretty(&rows)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    eprintln!("coax bench record: wrote {} and {}", path.display(), json.display());
    Ok(())
}

/// `coax bench skip`.
#[derive(Debug, Args)]
pub struct SkipArgs {
    /// Measured seconds per run.
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// Seconds after the first depth image before measuring.
    #[arg(long, default_value_t = 8.0)]
    pub warmup_s: f64,
    /// zenoh endpoint of the benchmark's launches.
    #[arg(long, default_value = "tcp/127.0.0.1:7463")]
    pub endpoint: String,
    /// Output directory (scenes, launch files and logs, skip.md).
    #[arg(long, default_value = "out/bench-skip")]
    pub out: PathBuf,
}

/// `coax bench streams`.
#[derive(Debug, Args)]
pub struct StreamsArgs {
    /// Measured seconds per topic.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// The launch whose products are measured.
    #[arg(long, default_value = "launch/sim.toml")]
    pub launch_file: PathBuf,
    /// zenoh endpoint of the benchmark's launch.
    #[arg(long, default_value = "tcp/127.0.0.1:7461")]
    pub endpoint: String,
    /// Output directory (launch log and outputs, streams.md).
    #[arg(long, default_value = "out/bench-streams")]
    pub out: PathBuf,
}

/// `coax bench live`.
#[derive(Debug, Args)]
pub struct LiveArgs {
    /// Raw frames per second (the sensor runs at 170).
    #[arg(long, default_value_t = 170.0)]
    pub rate_hz: f64,
    /// Measured seconds per variant.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seconds after the first cloud before measuring.
    #[arg(long, default_value_t = 5.0)]
    pub warmup_s: f64,
    /// Estimator mode: single (one estimate per raw frame) or multi (one per visit).
    #[arg(long, default_value = "single", value_parser = ["single", "multi"])]
    pub mode: String,
    /// Variants: tcp (a process per node, TCP loopback), shm (the same with shared memory),
    /// in-process (all nodes in one process).
    #[arg(long, value_delimiter = ',', default_value = "tcp,shm,in-process")]
    pub variants: Vec<String>,
    /// Shared-memory pool per node process for the shm variant, MiB.
    #[arg(long, default_value_t = 256)]
    pub shm_pool_mib: u32,
    /// No raw zenoh floor.
    #[arg(long)]
    pub no_floor: bool,
    /// Scene of the capture the grabber loops.
    #[arg(long, default_value = "config/scenes/five_objects.toml")]
    pub scene: PathBuf,
    /// Simulated sensor parameters.
    #[arg(long, default_value = "config/sensor.toml")]
    pub sensor: PathBuf,
    /// Output directory (capture, calibration, launch files and logs, live.md).
    #[arg(long, default_value = "out/bench-live")]
    pub out: PathBuf,
    /// zenoh endpoint of the benchmark's launches.
    #[arg(long, default_value = "tcp/127.0.0.1:7460")]
    pub endpoint: String,
    /// A soak: resident memory, cloud rate, latency and loss every this many seconds of the
    /// measurement (e.g. `--variants tcp --no-floor --seconds 600 --snapshot-s 30`).
    #[arg(long, value_name = "S")]
    pub snapshot_s: Option<f64>,
}

/// `coax bench sink`.
#[derive(Debug, Args)]
pub struct SinkArgs {
    /// Seconds to listen.
    #[arg(long)]
    pub seconds: f64,
    #[command(flatten)]
    pub common: coax_wire::CommonArgs,
}

/// The capture a benchmark replays, `OUT/capture-<scene>.mcap`, made with `coax sim capture`
/// (`cycles` sensor cycles) unless it is there.
fn bench_capture(
    exe: &std::path::Path,
    out: &std::path::Path,
    sensor: &std::path::Path,
    scene: &std::path::Path,
    cycles: u32,
) -> Result<PathBuf> {
    let capture =
        out.join(format!("capture-{}.mcap", scene.file_stem().and_then(|s| s.to_str()).unwrap_or("scene")));
    if !capture.exists() {
        let s = std::process::Command::new(exe)
            .args(["sim", "capture", "--cycles", &cycles.to_string(), "--sensor"])
            .arg(sensor)
            .arg("--scene")
            .arg(scene)
            .arg("-o")
            .arg(&capture)
            .status()
            .context("cannot run coax sim capture")?;
        if !s.success() {
            anyhow::bail!("coax sim capture failed ({s})");
        }
    }
    Ok(capture)
}

/// `coax bench live`.
pub fn live(a: LiveArgs) -> Result<()> {
    if !(a.rate_hz > 0.0 && a.rate_hz <= 10_000.0) {
        anyhow::bail!("--rate-hz {}: expected 0 < Hz <= 10000", a.rate_hz);
    }
    if !(a.seconds > 0.0 && a.warmup_s >= 0.0) {
        anyhow::bail!("--seconds must be > 0 and --warmup-s >= 0");
    }
    if let Some(s) = a.snapshot_s
        && !(s.is_finite() && s >= 1.0 && s <= a.seconds)
    {
        anyhow::bail!("--snapshot-s {s}: expected 1 s to --seconds ({})", a.seconds);
    }
    let mut variants = Vec::new();
    for v in &a.variants {
        variants.push(match v.as_str() {
            "tcp" => crate::livebench::Variant { name: "tcp".into(), in_process: false, shm_pool_mib: 0 },
            "shm" => crate::livebench::Variant {
                name: "shm".into(),
                in_process: false,
                shm_pool_mib: a.shm_pool_mib,
            },
            "in-process" => {
                crate::livebench::Variant { name: "in-process".into(), in_process: true, shm_pool_mib: 0 }
            }
            other => anyhow::bail!("--variants: {other:?} is not one of tcp, shm, in-process"),
        });
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let sensor = SensorConfig::from_toml_file(&a.sensor)?;
    // the sim launch's calibration cache (out/calibration.json), built once for both
    let cal_dir = PathBuf::from("out");
    sim_calibration(None, &a.sensor, &sensor, &cal_dir, 42)?;
    let calibration = cal_dir.join("calibration.json");
    let exe = std::env::current_exe().context("cannot find this executable")?;
    let capture = bench_capture(&exe, &a.out, &a.sensor, &a.scene, 2)?;
    let cfg = crate::livebench::LiveConfig {
        coax_exe: exe,
        capture,
        calibration,
        mode: a.mode.clone(),
        rate_hz: a.rate_hz,
        warmup_s: a.warmup_s,
        measure_s: a.seconds,
        endpoint: a.endpoint.clone(),
        out: a.out.clone(),
        snapshot_s: a.snapshot_s,
    };
    let rt = crate::runtime()?;
    let mut rows = Vec::new();
    for v in &variants {
        eprintln!("coax bench live: {} …", v.name);
        rows.push(crate::livebench::run_variant(&rt, &cfg, v)?);
    }
    let mut floors = Vec::new();
    if !a.no_floor {
        for shm in [0, a.shm_pool_mib] {
            eprintln!("coax bench live: zenoh floor (shm pool {shm} MiB) …");
            floors.push(crate::livebench::run_floor(&rt, &cfg, shm)?);
        }
    }
    let table = crate::livebench::table(&cfg, &rows, &floors);
    print!("{table}");
    let path = a.out.join(format!("live-{}.md", a.mode));
    std::fs::write(&path, &table).with_context(|| format!("cannot write {}", path.display()))?;
    let json = a.out.join(format!("live-{}.json", a.mode));
    std::fs::write(&json, serde_json::to_string_pretty(&rows)?)
        .with_context(|| format!("cannot write {}", json.display()))?;
    eprintln!("coax bench live: wrote {} and {}", path.display(), json.display());
    Ok(())
}

/// `coax bench streams`.
pub fn streams(a: StreamsArgs) -> Result<()> {
    if !(a.seconds.is_finite() && a.seconds >= 1.0 && a.seconds <= 3600.0) {
        anyhow::bail!("--seconds {}: expected 1 to 3600", a.seconds);
    }
    let cfg = crate::streambench::StreamsConfig {
        coax_exe: std::env::current_exe().context("cannot find this executable")?,
        launch_file: a.launch_file,
        endpoint: a.endpoint,
        seconds: a.seconds,
        out: a.out,
    };
    let rows = crate::streambench::run(&crate::runtime()?, &cfg)?;
    let table = crate::streambench::table(&cfg, &rows);
    print!("{table}");
    let path = cfg.out.join("streams.md");
    std::fs::write(&path, &table).with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("coax bench streams: wrote {}", path.display());
    Ok(())
}

/// `coax bench skip`.
pub fn skip(a: SkipArgs) -> Result<()> {
    if !(a.seconds.is_finite() && a.seconds >= 1.0 && a.warmup_s >= 0.0) {
        anyhow::bail!("--seconds must be >= 1 and --warmup-s >= 0");
    }
    let cfg = crate::skipbench::SkipConfig {
        coax_exe: std::env::current_exe().context("cannot find this executable")?,
        endpoint: a.endpoint,
        seconds: a.seconds,
        warmup_s: a.warmup_s,
        out: a.out,
    };
    let rows = crate::skipbench::run(&crate::runtime()?, &cfg)?;
    let table = crate::skipbench::table(&cfg, &rows);
    print!("{table}");
    let path = cfg.out.join("skip.md");
    std::fs::write(&path, &table).with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("coax bench skip: wrote {}", path.display());
    Ok(())
}

/// `coax bench sink`.
pub fn sink(a: SinkArgs) -> Result<()> {
    crate::runtime()?.block_on(crate::livebench::sink(a.common, a.seconds))
}
