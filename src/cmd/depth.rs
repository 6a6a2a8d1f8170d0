//! `coax calibrate` and `coax depth`: the offline tools of capture contract v1 (DESIGN.md §5).
//!
//! Both read MCAP bags through `coax_bag` and run the same estimator and merger code as the live
//! nodes. A frame that fails is reported and skipped; the rest are processed.

use crate::pipeline::{CycleOutput, Mode, Pipeline};
use crate::plot::{PALETTE, Plot, Series, Style};
use anyhow::{Context, Result, bail};
use clap::Args;
use coax_bag::{
    BagReader, BagWriter, ChannelSpec, Compression, MessageFilter, OpenMode, QosProfile, ReadOptions,
    WriterOptions,
};
use coax_depth::{
    Calibration, CalibrationBuilder, CalibrationConfig, CalibrationReport, Estimator, EstimatorConfig,
};
use coax_merge::{MergerConfig, PinholeModel};
use coax_msgs::coax_msgs::{CalibrationTarget, RawFrame};
use coax_msgs::{RosMessage, decode, topics};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// `coax calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Bag of flat-target captures: CalibrationTarget messages on /coax/calibration/target, each
    /// followed by the RawFrames (/coax/camera/raw) taken with that target in place.
    #[arg(long, short)]
    pub input: PathBuf,
    /// Calibration file to write (JSON, versioned, human-readable).
    #[arg(long, short)]
    pub output: PathBuf,
    /// Also write PNG plots (q against depth per sub-range and field zone, fit residuals, noise
    /// model, σ(z)) into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Calibration knobs as TOML (keys of `CalibrationConfig`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Read a bag whose recording was interrupted (scan complete chunks).
    #[arg(long)]
    pub recover: bool,
}

/// `coax depth`.
#[derive(Debug, Args)]
pub struct DepthArgs {
    /// Bag with RawFrames on /coax/camera/raw (contract v1).
    #[arg(long, short)]
    pub input: PathBuf,
    /// Calibration file from `coax calibrate`.
    #[arg(long, short)]
    pub calibration: PathBuf,
    /// Output bag: /coax/depth/image, /coax/depth/sigma, /coax/points, /coax/camera/color/image_raw
    /// per merged cycle.
    #[arg(long, short)]
    pub output: PathBuf,
    /// Also write colour-mapped depth PNGs per cycle and a PLY of the last cloud here.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Estimator knobs as TOML (keys of `EstimatorConfig`, e.g. `window_px = 24`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// single-shot, multi-shot, or multi-shot when a cycle holds a complete shift set.
    #[arg(long, value_enum, default_value = "auto")]
    pub mode: Mode,
    /// Read a bag whose recording was interrupted.
    #[arg(long)]
    pub recover: bool,
}

fn open(path: &Path, recover: bool) -> Result<BagReader> {
    let mode = if recover { OpenMode::Recover } else { OpenMode::Auto };
    BagReader::open_with(path, &ReadOptions { mode, ..ReadOptions::default() })
        .with_context(|| format!("cannot read bag {}", path.display()))
}

fn load_toml<T: serde::de::DeserializeOwned + Default>(path: Option<&Path>) -> Result<T> {
    match path {
        None => Ok(T::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            toml_from_str(&text).with_context(|| format!("invalid config {}", p.display()))
        }
    }
}

fn toml_from_str<T: serde::de::DeserializeOwned>(text: &str) -> Result<T> {
    Ok(toml::from_str(text)?)
}

/// Run `coax calibrate`.
pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    let cfg: CalibrationConfig = load_toml(a.config.as_deref())?;
    let bag = open(&a.input, a.recover)?;
    let source = format!("coax calibrate --input {}", a.input.display());
    let mut builder = CalibrationBuilder::new(cfg, &source);
    let filter = MessageFilter {
        topics: vec![topics::CALIBRATION_TARGET.to_owned(), topics::CAMERA_RAW.to_owned()],
        ..MessageFilter::default()
    };
    let mut counts = (0usize, 0usize, 0usize);
    for pass in 0..2 {
        let mut target: Option<CalibrationTarget> = None;
        for m in bag.messages(&filter) {
            let m = m.with_context(|| format!("reading {}", a.input.display()))?;
            match m.channel.topic.as_str() {
                t if t == topics::CALIBRATION_TARGET => {
                    let t: CalibrationTarget = decode(&m.data).with_context(|| {
                        format!("{} message at {} ns", topics::CALIBRATION_TARGET, m.log_time_ns)
                    })?;
                    if !(t.distance_m.is_finite() && t.distance_m > 0.0) {
                        bail!(
                            "CalibrationTarget at {} ns has distance_m = {} (must be > 0)",
                            m.log_time_ns,
                            t.distance_m
                        );
                    }
                    if pass == 0 {
                        counts.0 += 1;
                    }
                    target = Some(t);
                }
                _ => {
                    let Some(t) = &target else {
                        bail!(
                            "a RawFrame at {} ns comes before any CalibrationTarget: contract v1 needs the target first",
                            m.log_time_ns
                        );
                    };
                    let frame: RawFrame = match decode(&m.data) {
                        Ok(f) => f,
                        Err(e) => {
                            if pass == 0 {
                                eprintln!("skipping undecodable RawFrame at {} ns: {e}", m.log_time_ns);
                                counts.2 += 1;
                            }
                            continue;
                        }
                    };
                    let r = if pass == 0 {
                        counts.1 += 1;
                        builder.observe_pattern(t.distance_m, &frame)
                    } else {
                        builder.observe_curve(t.distance_m, &frame)
                    };
                    if let Err(e) = r {
                        match e {
                            coax_depth::DepthError::GeometryMismatch { .. }
                            | coax_depth::DepthError::BadMosaic { .. } => {
                                return Err(e)
                                    .context("calibration captures must come from one sensor geometry");
                            }
                            _ => {
                                if pass == 0 {
                                    eprintln!("skipping frame {}: {e}", frame.sequence);
                                    counts.2 += 1;
                                }
                            }
                        }
                    }
                }
            }
        }
        if pass == 0 {
            eprintln!(
                "pass 1: {} targets, {} raw frames ({} skipped); measuring the pattern",
                counts.0, counts.1, counts.2
            );
            builder.measure_patterns()?;
        }
    }
    let (cal, report) = builder.finish_with_report()?;
    cal.save(&a.output)?;
    println!("wrote {} ({})", a.output.display(), summary(&cal));
    if let Some(dir) = &a.report {
        write_report(dir, &cal, &report)?;
        println!("report in {}", dir.display());
    }
    Ok(())
}

fn summary(cal: &Calibration) -> String {
    let subs: Vec<String> = cal
        .subranges
        .iter()
        .flat_map(|s| {
            s.patterns.iter().map(move |p| {
                let ok = p.curves.iter().filter(|c| c.is_some()).count();
                format!(
                    "sub-range {} ({:+.3} D) pattern {}: {:.3}–{:.3} m, {ok}/{} zones, period {:.1}/{:.1} px",
                    s.subrange,
                    s.lens_power_dpt,
                    p.pattern_id,
                    p.depth_range_m.0,
                    p.depth_range_m.1,
                    p.curves.len(),
                    p.shifts[0].grating_x.period_px(),
                    p.shifts[0].grating_y.period_px()
                )
            })
        })
        .collect();
    format!(
        "noise var = {:.2} + {:.4}·DN; {}",
        cal.noise.var_offset_dn2,
        cal.noise.var_per_dn,
        subs.join("; ")
    )
}

fn write_report(dir: &Path, cal: &Calibration, report: &CalibrationReport) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let save = |plot: Plot, name: &str| -> Result<()> {
        let p = dir.join(name);
        plot.save(&p).with_context(|| format!("cannot write {}", p.display()))
    };
    for s in &cal.subranges {
        for p in &s.patterns {
            // Zones: centre, the four corners.
            let (zx, zy) = (p.zones_x, p.zones_y);
            let picks = [(zx / 2, zy / 2), (0, 0), (zx - 1, 0), (0, zy - 1), (zx - 1, zy - 1)];
            let mut q_series = Vec::new();
            let mut res_series = Vec::new();
            let mut sig_series = Vec::new();
            for (k, zone) in picks.iter().enumerate() {
                let Some(cr) = report
                    .curves
                    .iter()
                    .find(|c| c.subrange == s.subrange && c.pattern_id == p.pattern_id && c.zone == *zone)
                else {
                    continue;
                };
                let color = PALETTE[k % PALETTE.len()];
                q_series.push(Series {
                    label: format!("zone {},{}", zone.0, zone.1),
                    color,
                    points: cr.samples.iter().map(|&(v, q, _)| (1.0 / v, q)).collect(),
                    style: Style::Points,
                });
                if let Some(c) = &cr.curve {
                    let n = 200;
                    q_series.push(Series {
                        label: "fit".into(),
                        color,
                        points: (0..=n)
                            .filter_map(|i| {
                                let q = c.q_min + (c.q_max - c.q_min) * f64::from(i) / f64::from(n);
                                c.eval(q).map(|(v, _, _)| (1.0 / v, q))
                            })
                            .collect(),
                        style: Style::Line,
                    });
                    res_series.push(Series {
                        label: format!("zone {},{}", zone.0, zone.1),
                        color,
                        points: cr
                            .samples
                            .iter()
                            .filter_map(|&(v, q, _)| c.eval(q).map(|(vf, _, _)| (1.0 / v, (vf - v) * 1e3)))
                            .collect(),
                        style: Style::LinePoints,
                    });
                    sig_series.push(Series {
                        label: format!("zone {},{}", zone.0, zone.1),
                        color,
                        points: cr
                            .samples
                            .iter()
                            .filter_map(|&(v, q, sq)| {
                                c.eval(q).map(|(_, dv, _)| (1.0 / v, sq * dv.abs() / (v * v) * 1e3))
                            })
                            .collect(),
                        style: Style::LinePoints,
                    });
                }
            }
            let tag = format!("sub{}_pattern{}", s.subrange, p.pattern_id);
            save(
                Plot {
                    title: format!("SUB-RANGE {} PATTERN {}: Q AGAINST DEPTH", s.subrange, p.pattern_id),
                    x_label: "DEPTH (M)".into(),
                    y_label: "Q".into(),
                    series: q_series,
                    log_x: false,
                    log_y: false,
                },
                &format!("{tag}_q.png"),
            )?;
            save(
                Plot {
                    title: format!("SUB-RANGE {}: FIT RESIDUAL", s.subrange),
                    x_label: "DEPTH (M)".into(),
                    y_label: "V FIT - V (MILLIDIOPTERS)".into(),
                    series: res_series,
                    log_x: false,
                    log_y: false,
                },
                &format!("{tag}_residual.png"),
            )?;
            save(
                Plot {
                    title: format!("SUB-RANGE {}: SIGMA(Z) OF ONE {} PX WINDOW", s.subrange, p.window_px),
                    x_label: "DEPTH (M)".into(),
                    y_label: "SIGMA Z (MM)".into(),
                    series: sig_series,
                    log_x: false,
                    log_y: true,
                },
                &format!("{tag}_sigma.png"),
            )?;
        }
    }
    let n = &cal.noise;
    let lo = report.noise_points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = report.noise_points.iter().map(|p| p.0).fold(0.0, f64::max);
    save(
        Plot {
            title: "NOISE MODEL: RESIDUAL VARIANCE AGAINST LEVEL".into(),
            x_label: "MEAN LEVEL (DN)".into(),
            y_label: "VARIANCE (DN2)".into(),
            series: vec![
                Series {
                    label: "window residuals".into(),
                    color: PALETTE[0],
                    points: report.noise_points.clone(),
                    style: Style::Points,
                },
                Series {
                    label: "model".into(),
                    color: PALETTE[3],
                    points: vec![(lo, n.variance(lo)), (hi, n.variance(hi))],
                    style: Style::Line,
                },
            ],
            log_x: false,
            log_y: false,
        },
        "noise.png",
    )
}

/// Run `coax depth`.
pub fn depth(a: DepthArgs) -> Result<()> {
    let cal = Arc::new(Calibration::load(&a.calibration)?);
    let cfg: EstimatorConfig = load_toml(a.config.as_deref())?;
    let est = Estimator::new(cal.clone(), cfg)?;
    let bag = open(&a.input, a.recover)?;
    let filter = MessageFilter { topics: vec![topics::CAMERA_RAW.to_owned()], ..MessageFilter::default() };
    let raw_count =
        bag.info().topics.iter().find(|t| t.topic == topics::CAMERA_RAW).map_or(0, |t| t.message_count);
    if raw_count == 0 {
        bail!("{} holds no {} messages", a.input.display(), topics::CAMERA_RAW);
    }
    let mut out = OutputBag::create(&a.output)?;
    if let Some(dir) = &a.preview {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let model = PinholeModel {
        fx_px: cal.sensor.fx_px,
        fy_px: cal.sensor.fy_px,
        cx_px: cal.sensor.cx_px,
        cy_px: cal.sensor.cy_px,
    };
    let mut pipe = Pipeline::new(est, MergerConfig::default(), a.mode);
    let (mut cycles, mut frames, mut bad) = (0usize, 0usize, 0usize);
    let mut last: Option<CycleOutput> = None;
    let handle = |c: CycleOutput, out: &mut OutputBag, cycles: &mut usize| -> Result<()> {
        for s in &c.skipped {
            eprintln!("skipped: {s}");
        }
        out.write_cycle(&c, &model)?;
        if let Some(dir) = &a.preview {
            let p = dir.join(format!("depth_{:04}.png", *cycles));
            write_depth_png(&p, &c)?;
        }
        let valid = c.fused.valid_pixels as f64 / (c.width() * c.height()) as f64;
        println!(
            "cycle {}: frames {}–{}, {:.1} % valid, {} conflicts, {:.2} ms per raw frame",
            *cycles,
            c.sequences.0,
            c.sequences.1,
            valid * 100.0,
            c.fused.conflicts,
            c.estimate_time.as_secs_f64() * 1e3 / c.frames_estimated.max(1) as f64
        );
        *cycles += 1;
        Ok(())
    };
    for m in bag.messages(&filter) {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                eprintln!("stopping at a damaged record: {e}");
                break;
            }
        };
        let frame: RawFrame = match decode(&m.data) {
            Ok(f) => f,
            Err(e) => {
                eprintln!("skipping undecodable RawFrame at {} ns: {e}", m.log_time_ns);
                bad += 1;
                continue;
            }
        };
        frames += 1;
        if let Some(c) = pipe.push(frame) {
            handle(c.clone(), &mut out, &mut cycles)?;
            last = Some(c);
        }
    }
    if let Some(c) = pipe.flush() {
        handle(c.clone(), &mut out, &mut cycles)?;
        last = Some(c);
    }
    out.finish()?;
    if let (Some(dir), Some(c)) = (&a.preview, &last) {
        let p = dir.join("last_cloud.ply");
        crate::cmd::run::write_ply(&p, &c.points(&model))?;
    }
    if cycles == 0 {
        bail!("no cycle produced depth ({frames} frames read, {bad} undecodable)");
    }
    println!(
        "wrote {} cycles from {frames} raw frames to {} ({bad} undecodable)",
        cycles,
        a.output.display()
    );
    Ok(())
}

/// The output bag of `coax depth` / `coax run`.
pub struct OutputBag {
    writer: BagWriter<std::io::BufWriter<std::fs::File>>,
    ch: [coax_bag::ChannelId; 4],
    seq: u32,
}

impl OutputBag {
    /// Create with the four output channels.
    pub fn create(path: &Path) -> Result<Self> {
        // Depth and clouds are float data that zstd barely shrinks; level 1 keeps up.
        let opts = WriterOptions {
            compression: Compression::Zstd { level: 1, threads: 0 },
            ..WriterOptions::default()
        };
        let mut writer =
            BagWriter::create(path, opts).with_context(|| format!("cannot create {}", path.display()))?;
        let spec = |topic: &str, info: &coax_msgs::TypeInfo| ChannelSpec {
            topic: topic.to_owned(),
            type_name: info.ros_name.to_owned(),
            schema_text: info.schema_text.clone(),
            type_hash: Some(info.type_hash.clone()),
            qos: vec![QosProfile::default()],
        };
        let img = coax_msgs::sensor_msgs::Image::type_info();
        let pc = coax_msgs::sensor_msgs::PointCloud2::type_info();
        let ch = [
            writer.add_channel(&spec(topics::DEPTH_IMAGE, img))?,
            writer.add_channel(&spec(topics::DEPTH_SIGMA, img))?,
            writer.add_channel(&spec(topics::POINTS, pc))?,
            writer.add_channel(&spec(topics::CAMERA_COLOR, img))?,
        ];
        Ok(Self { writer, ch, seq: 0 })
    }

    /// Write one merged cycle.
    pub fn write_cycle(&mut self, c: &CycleOutput, model: &PinholeModel) -> Result<()> {
        self.seq += 1;
        let t = c.stamp_ns;
        let payloads = [
            coax_msgs::encode(&c.depth_image()),
            coax_msgs::encode(&c.sigma_image()),
            coax_msgs::encode(&c.points(model)),
            coax_msgs::encode(&c.color_image()),
        ];
        for (ch, p) in self.ch.iter().zip(&payloads) {
            self.writer.write(*ch, self.seq, t, t, p)?;
        }
        Ok(())
    }

    /// Finish the file (summary and index).
    pub fn finish(self) -> Result<()> {
        let w = self.writer.finish()?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        Ok(())
    }
}

/// Rainbow colour map of depth over `range_m` (near = blue, far = red), black = no depth.
pub fn depth_colormap(depth: &[f32], w: usize, h: usize, range_m: (f32, f32)) -> image::RgbImage {
    let mut img = image::RgbImage::new(w as u32, h as u32);
    for (i, z) in depth.iter().enumerate() {
        let c = if z.is_finite() {
            let t = ((z - range_m.0) / (range_m.1 - range_m.0)).clamp(0.0, 1.0);
            let r = (255.0 * (1.5 - (4.0 * t - 1.0).abs()).clamp(0.0, 1.0)) as u8;
            let g = (255.0 * (1.5 - (4.0 * t - 2.0).abs()).clamp(0.0, 1.0)) as u8;
            let b = (255.0 * (1.5 - (4.0 * t - 3.0).abs()).clamp(0.0, 1.0)) as u8;
            [b, g, r]
        } else {
            [0, 0, 0]
        };
        img.put_pixel((i % w) as u32, (i / w) as u32, image::Rgb(c));
    }
    img
}

fn write_depth_png(path: &Path, c: &CycleOutput) -> Result<()> {
    let (w, h) = (c.width(), c.height());
    // depth | RGB side by side
    let d = depth_colormap(&c.fused.depth_image(), w, h, (0.3, 2.2));
    let mut img = image::RgbImage::new(2 * w as u32, h as u32);
    for y in 0..h as u32 {
        for x in 0..w as u32 {
            img.put_pixel(x, y, *d.get_pixel(x, y));
            let i = (y as usize * w + x as usize) * 3;
            img.put_pixel(w as u32 + x, y, image::Rgb([c.rgb[i], c.rgb[i + 1], c.rgb[i + 2]]));
        }
    }
    img.save(path).with_context(|| format!("cannot write {}", path.display()))
}
