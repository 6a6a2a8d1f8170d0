//! `coax sim render|capture|calibration`: the simulated sensor (`coax_sim`) as a command-line
//! tool that writes what the real sensor would — single frames as PNG files, capture and
//! calibration runs as ros2-profile MCAP bags following capture contract v1 (DESIGN.md §5).
//!
//! - `render`: one raw frame → `X.png` (16-bit raw mosaic), `X.truth.png` (truth depth, 16-bit,
//!   [`io::TRUTH_DEPTH_SCALE_M`] metres per count, 0 = no surface) and `X.json` (the sim's
//!   [`FrameSidecar`] plus `subrange_name` and `sensor_config`). The lens is commanded to the
//!   sub-range once on a fresh simulator, which the sim treats as "has been sitting there", so the
//!   frame is settled; the sidecar's `lens_settled` says so either way.
//! - `capture`: [`capture_plan`] frames (every sub-range × (dark +) every shift, N cycles) as
//!   `coax_msgs/msg/RawFrame` on `/coax/camera/raw`; with `--also-images` also an rgb8
//!   `/coax/camera/color/image_raw` and a `/coax/camera/color/camera_info` per raw frame (same
//!   stamp). Ground truth goes to `X.truth.json` next to the bag (format in `coax_sim::io::TruthWriter`).
//! - `calibration`: per [`calibration_plan`] target a `coax_msgs/msg/CalibrationTarget` on
//!   `/coax/calibration/target`, then that target's RawFrames; the target message is stamped half
//!   a frame interval before its first frame, so stamps (= log times) strictly increase.
//!
//! The lens is simulated as it moves: the first frame after a sub-range switch is taken while the
//! lens is still settling (at the defaults, 1.5 ms time constant vs 5.9 ms frame interval, it is
//! not yet inside the 0.005 D tolerance), and its `lens_settled` is false. That is the sensor's
//! truth and stays in the bag; consumers skip such frames.
//!
//! Bags are written uncompressed: zstd cannot keep up with 4.5 MB raw frames (see `coax bag`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail, ensure};
use clap::{Args, Subcommand};
use coax_camera::{BagSummary, ContractBagWriter, Intrinsics, frames};
use coax_sim::io::{self, FrameSidecar, TruthWriter};
use coax_sim::{
    PATTERN_DARK, PlanOptions, RenderedFrame, Scene, SensorConfig, Simulator, calibration_plan, capture_plan,
};

/// Simulator subcommands.
#[derive(Debug, Subcommand)]
pub enum SimCommand {
    /// Render one raw frame: 16-bit PNG of the RGBN mosaic, truth-depth PNG, JSON sidecar, and
    /// optionally a preview (NIR | RGB | colour-mapped truth depth).
    Render(RenderArgs),
    /// Capture a scene into an MCAP bag: RawFrames per capture contract v1, every sub-range ×
    /// (dark +) every phase shift, N cycles, plus a ground-truth side file.
    Capture(CaptureArgs),
    /// Capture flat calibration targets from near to far into an MCAP bag: a CalibrationTarget
    /// message, then the RawFrames taken with that target, per placement.
    Calibration(CalibrationArgs),
}

/// Options every subcommand shares.
#[derive(Debug, Args)]
pub struct SimArgs {
    /// Sensor configuration (optics, sub-ranges, patterns, noise).
    #[arg(long, value_name = "FILE.toml", default_value = "config/sensor.toml")]
    pub sensor: PathBuf,
    /// Seed of the simulator's noise: the same seed and inputs give the same frames.
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
}

/// `coax sim render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    #[command(flatten)]
    pub sim: SimArgs,
    /// Scene description (TOML, see config/scenes/).
    #[arg(long, value_name = "FILE.toml")]
    pub scene: PathBuf,
    /// Sub-range (tunable-lens state): a name from the sensor config (near, middle, far in the
    /// default config) or its 0-based index.
    #[arg(long, value_name = "NAME|INDEX", default_value = "0")]
    pub subrange: String,
    /// Projected pattern: index into the sensor config's pattern table, its name, or `dark`
    /// (projector off, pattern_id 65535) [default: the sub-range's pattern].
    #[arg(long, value_name = "ID|NAME|dark")]
    pub pattern: Option<String>,
    /// Phase-shift step of the pattern (0 = unshifted; below the pattern's shift_count).
    #[arg(long = "shift", value_name = "K", default_value_t = 0)]
    pub shift: u8,
    /// Mid-exposure simulation time (s): matters for moving scenes.
    #[arg(long = "time", value_name = "S", default_value_t = 0.0)]
    pub time_s: f64,
    /// Raw mosaic PNG (16-bit grey, 2048×1088). `X.truth.png` and `X.json` are written next to it.
    #[arg(short = 'o', long, value_name = "FRAME.png")]
    pub output: PathBuf,
    /// Also write a preview PNG: NIR | RGB | truth depth (turbo), side by side at NIR resolution.
    #[arg(long, value_name = "PREVIEW.png")]
    pub preview: Option<PathBuf>,
    /// Depth range of the preview's colour map, metres [default: the truth depth's min,max].
    #[arg(long = "depth-range-m", value_name = "MIN,MAX", value_parser = parse_range_m)]
    pub depth_range_m: Option<(f64, f64)>,
}

/// Options of a bag-writing run.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// Frame rate of the camera (Hz): frames are spaced 1/rate in simulation time.
    #[arg(long = "rate-hz", value_name = "HZ", default_value_t = 170.0)]
    pub rate_hz: f64,
    /// Skip the projector-dark frame (pattern_id 65535) before each sub-range's shifts.
    #[arg(long)]
    pub no_dark: bool,
    /// Take only shift 0 of each sub-range's pattern (a single-shift capture).
    #[arg(long)]
    pub single_shift: bool,
    /// Frames per (sub-range, shift) and cycle.
    #[arg(long = "frames-per-shift", value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub frames_per_shift: u32,
    /// Stamp of simulation time 0, ns since the Unix epoch [default: now]. Fix it for
    /// byte-reproducible bags.
    #[arg(long = "epoch-ns", value_name = "NS")]
    pub epoch_ns: Option<u64>,
}

/// `coax sim capture`.
#[derive(Debug, Args)]
pub struct CaptureArgs {
    #[command(flatten)]
    pub sim: SimArgs,
    #[command(flatten)]
    pub run: RunArgs,
    /// Scene description (TOML, see config/scenes/).
    #[arg(long, value_name = "FILE.toml")]
    pub scene: PathBuf,
    /// Output bag. Ground truth goes to `X.truth.json` (+ truth-depth PNGs) next to it.
    #[arg(short = 'o', long, value_name = "X.mcap")]
    pub output: PathBuf,
    /// Capture cycles (each visits every sub-range).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub cycles: u32,
    /// Also write /coax/camera/color/image_raw (rgb8 from the mosaic) and
    /// /coax/camera/color/camera_info, one each per raw frame.
    #[arg(long)]
    pub also_images: bool,
}

/// `coax sim calibration`.
#[derive(Debug, Args)]
pub struct CalibrationArgs {
    #[command(flatten)]
    pub sim: SimArgs,
    #[command(flatten)]
    pub run: RunArgs,
    /// Output bag.
    #[arg(short = 'o', long, value_name = "CAL.mcap")]
    pub output: PathBuf,
    /// Number of target placements, uniformly spaced in vergence from --near to --far (≥ 2).
    #[arg(long, default_value_t = 36)]
    pub distances: usize,
    /// Nearest target distance from the stop (m).
    #[arg(long = "near", value_name = "M", default_value_t = 0.30)]
    pub near_m: f64,
    /// Farthest target distance from the stop (m).
    #[arg(long = "far", value_name = "M", default_value_t = 2.2)]
    pub far_m: f64,
    /// Target NIR reflectances (0..1], used round-robin over the placements.
    #[arg(long, value_name = "R,R,…", value_delimiter = ',', default_value = "0.8,0.5")]
    pub reflectances: Vec<f32>,
    /// Capture cycles per placement (each visits every sub-range).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub cycles: u32,
}

/// Run a simulator subcommand.
pub fn run(cmd: SimCommand) -> Result<()> {
    match cmd {
        SimCommand::Render(a) => render(&a),
        SimCommand::Capture(a) => capture(&a),
        SimCommand::Calibration(a) => calibration(&a),
    }
}

// ---------------------------------------------------------------------------------------------
// inputs

/// A simulator error as an anyhow error holding only its message: `SimError::Io` prints its
/// source in its own message *and* chains it, so `{:#}` would repeat the OS error.
fn sim_error(e: coax_sim::SimError) -> anyhow::Error {
    anyhow::anyhow!("{e}")
}

/// `MIN,MAX` in metres, MIN < MAX.
fn parse_range_m(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s.split_once(',').ok_or_else(|| format!("expected MIN,MAX in metres, got `{s}`"))?;
    let num = |t: &str| t.trim().parse::<f64>().map_err(|e| format!("`{t}`: {e}"));
    let (z0, z1) = (num(a)?, num(b)?);
    if !(z0.is_finite() && z1.is_finite() && z1 > z0) {
        return Err(format!("need finite MIN < MAX, got {z0},{z1}"));
    }
    Ok((z0, z1))
}

fn load_sensor(path: &Path) -> Result<SensorConfig> {
    // The sim's errors already name file, line, column and field; the context says which input.
    SensorConfig::from_toml_file(path).map_err(sim_error).context("cannot load the sensor configuration")
}

fn load_scene(path: &Path) -> Result<Scene> {
    Scene::from_toml_file(path).map_err(sim_error).context("cannot load the scene")
}

/// A sub-range by name or index.
fn resolve_subrange(cfg: &SensorConfig, sensor_path: &Path, arg: &str) -> Result<usize> {
    if let Some(i) = cfg.subranges.iter().position(|s| s.name == arg) {
        return Ok(i);
    }
    let names: Vec<&str> = cfg.subranges.iter().map(|s| s.name.as_str()).collect();
    match arg.parse::<usize>() {
        Ok(i) if i < cfg.subranges.len() => Ok(i),
        _ => bail!(
            "unknown sub-range `{arg}`: {} has {} (or an index 0..={})",
            sensor_path.display(),
            names.join(", "),
            cfg.subranges.len().saturating_sub(1)
        ),
    }
}

/// A pattern by index, name or `dark`.
fn resolve_pattern(cfg: &SensorConfig, sensor_path: &Path, arg: &str) -> Result<u16> {
    if arg.eq_ignore_ascii_case("dark") {
        return Ok(PATTERN_DARK);
    }
    if let Some(i) = cfg.patterns.iter().position(|p| p.name == arg) {
        return u16::try_from(i).context("pattern index does not fit u16");
    }
    match arg.parse::<u16>() {
        Ok(PATTERN_DARK) => Ok(PATTERN_DARK),
        Ok(i) if usize::from(i) < cfg.patterns.len() => Ok(i),
        _ => {
            let names: Vec<String> =
                cfg.patterns.iter().enumerate().map(|(i, p)| format!("{i} {}", p.name)).collect();
            bail!("unknown pattern `{arg}`: {} has {}, or `dark`", sensor_path.display(), names.join(", "))
        }
    }
}

fn plan_options(run: &RunArgs) -> Result<PlanOptions> {
    ensure!(run.rate_hz.is_finite() && run.rate_hz > 0.0, "--rate-hz must be > 0, got {}", run.rate_hz);
    Ok(PlanOptions {
        frame_rate_hz: run.rate_hz,
        dark_frame: !run.no_dark,
        start_time_s: 0.0,
        single_shift: run.single_shift,
        frames_per_shift: run.frames_per_shift,
    })
}

fn epoch_ns(run: &RunArgs) -> u64 {
    run.epoch_ns.unwrap_or_else(|| {
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
    })
}

fn file_name(p: &Path) -> String {
    p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

// ---------------------------------------------------------------------------------------------
// render

fn render(a: &RenderArgs) -> Result<()> {
    ensure!(a.time_s.is_finite() && a.time_s >= 0.0, "--time must be a time ≥ 0 s, got {}", a.time_s);
    let cfg = load_sensor(&a.sim.sensor)?;
    let scene = load_scene(&a.scene)?;
    let sub = resolve_subrange(&cfg, &a.sim.sensor, &a.subrange)?;
    let sub_cfg = &cfg.subranges[sub];
    let pattern_id = match &a.pattern {
        Some(p) => resolve_pattern(&cfg, &a.sim.sensor, p)?,
        None => sub_cfg.pattern_id,
    };
    if pattern_id == PATTERN_DARK {
        ensure!(a.shift == 0, "--shift {} given for the dark pattern, which has no phase steps", a.shift);
    } else if let Some(p) = cfg.patterns.get(usize::from(pattern_id)) {
        ensure!(
            a.shift < p.shift_count,
            "--shift {} out of range: pattern {pattern_id} `{}` has {} shifts (0..={})",
            a.shift,
            p.name,
            p.shift_count,
            p.shift_count.saturating_sub(1)
        );
    }
    let sub_name = sub_cfg.name.clone();
    let black_level_dn = cfg.sensor.black_level_dn;
    let mut sim = Simulator::new(cfg, scene, a.sim.seed).context("cannot build the simulator")?;
    // The first command of a fresh simulator leaves the lens settled at the target (it "has been
    // sitting there"), so a single render never shows settling.
    sim.command_lens(sub, a.time_s)?;
    let frame = sim.render_raw_frame(sub, pattern_id, a.shift, a.time_s).context("render failed")?;
    if !frame.lens_settled {
        tracing::warn!("the lens was not settled during this frame (see lens_settled in the sidecar)");
    }
    let scene_name = sim.scene().name.clone();
    let json_path = io::write_frame_files(&a.output, &frame, &scene_name, a.sim.seed, black_level_dn)
        .map_err(sim_error)?;
    // Add what the sim's sidecar does not know: the sub-range's name and the config it came from.
    let mut sidecar = serde_json::to_value(FrameSidecar::read(&json_path).map_err(sim_error)?)?;
    if let Some(obj) = sidecar.as_object_mut() {
        obj.insert("subrange_name".into(), sub_name.clone().into());
        obj.insert("sensor_config".into(), a.sim.sensor.display().to_string().into());
        obj.insert("scene_file".into(), a.scene.display().to_string().into());
    }
    std::fs::write(&json_path, serde_json::to_string_pretty(&sidecar)?)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    if let Some(preview) = &a.preview {
        let range = a.depth_range_m.unwrap_or_else(|| truth_range_m(&frame));
        io::write_preview_png(preview, &frame, black_level_dn, range).map_err(sim_error)?;
        tracing::info!("preview {} (depth colour map {:.3}–{:.3} m)", preview.display(), range.0, range.1);
    }
    println!(
        "rendered {} sub-range {sub} `{sub_name}` pattern {pattern_id} shift {} at t={} s: lens {:.4} D{} → {} ({})",
        scene_name,
        a.shift,
        a.time_s,
        frame.lens_power_dpt,
        if frame.lens_settled { "" } else { " (NOT settled)" },
        a.output.display(),
        json_path.display()
    );
    Ok(())
}

/// Colour-map range of the preview: the finite truth depths, widened if (nearly) flat so the
/// map's denominator stays meaningful.
fn truth_range_m(frame: &RenderedFrame) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &z in frame.truth_depth_m.iter().filter(|z| z.is_finite()) {
        lo = lo.min(f64::from(z));
        hi = hi.max(f64::from(z));
    }
    if !lo.is_finite() {
        return (0.30, 2.2);
    }
    if hi - lo < 0.02 { (lo - 0.1, hi + 0.1) } else { (lo, hi) }
}

// ---------------------------------------------------------------------------------------------
// bags

/// The simulated camera's pinhole model (the config's intrinsics).
fn intrinsics(cfg: &SensorConfig) -> Intrinsics {
    let cam = &cfg.sensor;
    Intrinsics {
        focal_px: (cam.fx_px, cam.fy_px),
        principal_px: (cam.cx_px, cam.cy_px),
        size_px: (cam.nir_width_px() as u32, cam.nir_height_px() as u32),
    }
}

/// Write a rendered frame (planned sub-range index) as a RawFrame; returns its stamp.
fn write_frame(
    bag: &mut ContractBagWriter,
    frame: &RenderedFrame,
    cfg: &SensorConfig,
    epoch_ns: u64,
) -> Result<u64> {
    let sub = u8::try_from(frame.state.subrange_index).context("sub-range index does not fit u8")?;
    let msg = frames::raw_frame(frame, sub, frame.state.sequence, epoch_ns);
    bag.write_frame(&msg, cfg, &intrinsics(cfg))?;
    Ok(msg.header.stamp.as_nanos())
}

fn summary(kind: &str, bag: &BagSummary, wall_s: f64, extra: &str) {
    println!(
        "coax sim {kind}: {} raw frames, {} messages, {} bytes, {:.3} s of sensor time ({wall_s:.1} s to \
         simulate) → {}{extra}",
        bag.raw_frames,
        bag.messages,
        bag.bytes,
        bag.duration_s,
        bag.path.display()
    );
}

// ---------------------------------------------------------------------------------------------
// capture

fn capture(a: &CaptureArgs) -> Result<()> {
    let t0 = Instant::now();
    let cfg = load_sensor(&a.sim.sensor)?;
    let scene = load_scene(&a.scene)?;
    let opts = plan_options(&a.run)?;
    let plan = capture_plan(&cfg, a.cycles, opts)?;
    let epoch = epoch_ns(&a.run);
    let mut sim = Simulator::new(cfg.clone(), scene, a.sim.seed).context("cannot build the simulator")?;
    let truth_json = a.output.with_extension("truth.json");
    let mut truth = TruthWriter::new(&a.output, &truth_json);
    let mut bag = ContractBagWriter::create(&a.output, a.also_images, false)?;
    for (i, pf) in plan.iter().enumerate() {
        let frame = sim
            .render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)
            .with_context(|| format!("render of planned frame {i} failed"))?;
        let stamp = write_frame(&mut bag, &frame, &cfg, epoch)?;
        truth.add(pf, &frame, stamp).map_err(sim_error)?;
    }
    let done = bag.finish()?;
    let scene_name = sim.scene().name.clone();
    let header = serde_json::json!({
        "version": 1,
        "bag": file_name(&a.output),
        "scene": scene_name,
        "scene_file": a.scene.display().to_string(),
        "sensor_config": a.sim.sensor.display().to_string(),
        "seed": a.sim.seed,
        "epoch_ns": epoch,
        "frame_rate_hz": opts.frame_rate_hz,
        "cycles": a.cycles,
        "dark_frames": opts.dark_frame,
        "subranges": subranges_json(&cfg),
    });
    truth.finish(header).map_err(sim_error)?;
    summary("capture", &done, t0.elapsed().as_secs_f64(), &format!("; truth {}", truth_json.display()));
    Ok(())
}

fn subranges_json(cfg: &SensorConfig) -> serde_json::Value {
    cfg.subranges
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let shifts = cfg.patterns.get(usize::from(s.pattern_id)).map_or(1, |p| p.shift_count);
            serde_json::json!({
                "index": i, "name": s.name, "tl_power_dpt": s.tl_power_dpt,
                "pattern_id": s.pattern_id, "shift_count": shifts, "exposure_us": s.exposure_us,
            })
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// calibration

fn calibration(a: &CalibrationArgs) -> Result<()> {
    let t0 = Instant::now();
    ensure!(a.distances >= 2, "--distances must be ≥ 2, got {}", a.distances);
    ensure!(
        a.near_m.is_finite() && a.far_m.is_finite() && a.near_m > 0.0 && a.far_m > a.near_m,
        "--near and --far must satisfy 0 < near < far, got {} and {}",
        a.near_m,
        a.far_m
    );
    ensure!(!a.reflectances.is_empty(), "--reflectances needs at least one value");
    for &r in &a.reflectances {
        ensure!(r.is_finite() && r > 0.0 && r <= 1.0, "--reflectances must be in (0, 1], got {r}");
    }
    let cfg = load_sensor(&a.sim.sensor)?;
    let mut opts = plan_options(&a.run)?;
    let dt_s = 1.0 / opts.frame_rate_hz;
    // The first target is stamped half a frame before its first frame, at t = 0.
    opts.start_time_s = 0.5 * dt_s;
    let plan = calibration_plan(&cfg, a.distances, a.near_m, a.far_m, &a.reflectances, a.cycles, opts)?;
    let epoch = epoch_ns(&a.run);
    let first_scene = plan.first().map(|s| s.target.scene()).context("empty calibration plan")?;
    let mut sim =
        Simulator::new(cfg.clone(), first_scene, a.sim.seed).context("cannot build the simulator")?;
    let mut bag = ContractBagWriter::create(&a.output, false, true)?;
    for (i, step) in plan.iter().enumerate() {
        let t = &step.target;
        if i > 0 {
            // Keeps the lens state and frame counter: one continuous camera run.
            sim.set_scene(t.scene());
        }
        let t_target = step.frames.first().map_or(0.0, |f| f.time_s - 0.5 * dt_s);
        bag.write_target(i as u32, t.distance_m, t.reflectance, frames::stamp_ns(epoch, t_target))?;
        for pf in &step.frames {
            let frame = sim
                .render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)
                .with_context(|| format!("render at target {i} ({:.4} m) failed", t.distance_m))?;
            write_frame(&mut bag, &frame, &cfg, epoch)?;
        }
        tracing::info!(
            "target {}/{}: {:.4} m, reflectance {}",
            i + 1,
            plan.len(),
            t.distance_m,
            t.reflectance
        );
    }
    let done = bag.finish()?;
    let extra = format!(
        "; {} targets {:.3}–{:.3} m",
        plan.len(),
        plan.first().map_or(0.0, |s| s.target.distance_m),
        plan.last().map_or(0.0, |s| s.target.distance_m)
    );
    summary("calibration", &done, t0.elapsed().as_secs_f64(), &extra);
    Ok(())
}
