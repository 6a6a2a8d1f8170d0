//! `coax calibrate` and `coax depth`: the offline tools of capture contract v1 (DESIGN.md §5).
//!
//! Both read MCAP bags through `coax_bag` and run the same estimator and merger code as the live
//! nodes. A frame that fails is reported and skipped; the rest are processed.
//!
//! Outputs (issue 14): an output that is one of the inputs is refused, and so is an existing
//! output (or preview/report files already in the directory) without `--force`, before anything
//! is read or written; every output is written to a temporary file next to it and moved into
//! place only when the whole run has succeeded ([`crate::output_file`]), so a failed run leaves
//! nothing at the output paths and an existing output is replaced whole or not at all.

use crate::output_file::{AtomicOutput, CreatedDir, Existing, check_outputs, check_product_dir, commit_all};
use crate::pipeline::{CycleOutput, Pipeline};
use crate::plot::{PALETTE, Plot, Series, Style};
use crate::products::OutputBag;
use anyhow::{Context, Result, bail};
use clap::Args;
use coax_bag::{BagReader, MessageFilter, OpenMode, ReadOptions};
use coax_camera::{BagSource, CameraError};
use coax_depth_estimator::{
    Calibration, CalibrationBuilder, CalibrationConfig, CalibrationReport, DepthEstimatorNode, Estimator,
    EstimatorConfig, Mode,
};
use coax_msgs::coax_msgs::{CalibrationTarget, RawFrame};
use coax_msgs::mosaic::ColorScale;
use coax_msgs::{decode, topics};
use coax_subrange_merger::preview::{depth_rgb_preview, write_ply};
use coax_subrange_merger::{MergerNodeConfig, PinholeModel, SubrangeMergerNode, Wants};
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
    /// model, σ(z), the projected field with its zones) into this directory.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Calibration knobs as TOML (keys of `CalibrationConfig`); defaults otherwise.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Read a bag whose recording was interrupted (scan complete chunks).
    #[arg(long)]
    pub recover: bool,
    /// Replace an existing output file (and report plots of an earlier run).
    #[arg(long)]
    pub force: bool,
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
    #[arg(long, default_value = "auto")]
    pub mode: Mode,
    /// Read a bag whose recording was interrupted.
    #[arg(long)]
    pub recover: bool,
    /// Replace an existing output bag (and preview files of an earlier run).
    #[arg(long)]
    pub force: bool,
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

/// The files `write_report` writes: `noise.png` and `sub*_pattern*_{q,residual,sigma,field}.png`.
fn is_report_file(name: &str) -> bool {
    name == "noise.png"
        || (name.starts_with("sub")
            && name.contains("_pattern")
            && ["_q.png", "_residual.png", "_sigma.png", "_field.png"].iter().any(|s| name.ends_with(s)))
}

/// The files `coax depth --preview` writes: `depth_NNNN.png` and `last_cloud.ply`.
fn is_preview_file(name: &str) -> bool {
    name == "last_cloud.ply"
        || name
            .strip_prefix("depth_")
            .and_then(|n| n.strip_suffix(".png"))
            .is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Run `coax calibrate`.
pub fn calibrate(a: CalibrateArgs) -> Result<()> {
    let existing = Existing::from_force(a.force);
    let mut inputs = vec![a.input.as_path()];
    inputs.extend(a.config.as_deref());
    check_outputs(&inputs, &[&a.output], existing)?;
    if let Some(dir) = &a.report {
        check_product_dir(dir, is_report_file, &inputs, existing)?;
    }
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
                            coax_depth_estimator::DepthError::GeometryMismatch { .. }
                            | coax_depth_estimator::DepthError::BadMosaic { .. } => {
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
    print_report(&cal, &report);
    // Declared before the outputs, so that on failure their temporary files are gone before
    // the directory (if this run created it) is removed.
    let report_dir = a.report.as_deref().map(CreatedDir::create).transpose()?;
    let out = AtomicOutput::create(&a.output, existing)?;
    cal.save(out.temp_path()).with_context(|| format!("cannot write {}", a.output.display()))?;
    let mut outputs = vec![out];
    if let Some(dir) = &a.report {
        outputs.extend(write_report(dir, &cal, &report, existing)?);
    }
    commit_all(outputs)?;
    println!("wrote {} ({})", a.output.display(), summary(&cal));
    if let (Some(dir), Some(created)) = (&a.report, report_dir) {
        created.keep();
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
    let prnu = cal
        .pixel_gain
        .as_ref()
        .map_or(String::new(), |g| format!(", pixel gain map {:.2} % rms", 100.0 * g.rms));
    format!(
        "noise var = {:.2} + {:.4}·DN + {:.2e}·DN²{prnu}; {}",
        cal.noise.var_offset_dn2,
        cal.noise.var_per_dn,
        cal.noise.var_per_dn2,
        subs.join("; ")
    )
}

/// The calibration report on stdout: the projected field and the curves per sub-range, the
/// noise fit, and a warning for what should be looked at (issue 13, finding 2): an empty or
/// shrunken field, zones without a monotone curve, a noise fit held to physical values.
fn print_report(cal: &Calibration, report: &CalibrationReport) {
    for f in &report.fields {
        let zones = cal
            .pattern(f.subrange, f.pattern_id)
            .map_or((0, 0), |p| (p.curves.iter().filter(|c| c.is_some()).count(), p.curves.len()));
        println!(
            "sub-range {} pattern {}: projected field {:.1} % of the sensor ({} of {} calibration windows; {} carry the pattern), monotone curves in {}/{} zones",
            f.subrange,
            f.pattern_id,
            100.0 * f.area_fraction,
            f.field_cells,
            f.cells,
            f.signal_cells,
            zones.0,
            zones.1
        );
    }
    let n = &report.noise_fit;
    let u = n.unconstrained;
    println!(
        "noise model over {:.0}–{:.0} DN: var = {:.2} + {:.4}·DN + {:.2e}·DN² (least squares alone: {:.2} + {:.4}·DN + {:.2e}·DN²)",
        n.min_level_dn,
        n.max_level_dn,
        cal.noise.var_offset_dn2,
        cal.noise.var_per_dn,
        cal.noise.var_per_dn2,
        u[0],
        u[1],
        u[2]
    );
    if let Some(g) = &report.pixel_gain {
        println!(
            "pixel response (PRNU) over {} pixels: {:.2} % rms, each pixel measured to {:.2} % — {}",
            g.pixels,
            100.0 * g.rms,
            100.0 * g.measurement_rms,
            if g.stored {
                format!(
                    "gain map stored; the noise model's fixed-pattern term {:.2e} → {:.2e}·DN²",
                    g.var_per_dn2_before, g.var_per_dn2_after
                )
            } else {
                "below pixel_gain_min_rms, no map stored".to_owned()
            }
        );
    }
    for w in &report.warnings {
        println!("warning: {w}");
    }
}

/// The report plots, written to temporary files (moved into place by the caller).
fn write_report(
    dir: &Path,
    cal: &Calibration,
    report: &CalibrationReport,
    existing: Existing,
) -> Result<Vec<AtomicOutput>> {
    let mut outputs = Vec::new();
    // a plot, or a picture already drawn
    let mut save = |picture: Result<image::RgbImage, crate::plot::PlotError>, name: &str| -> Result<()> {
        let p = dir.join(name);
        let img = picture.with_context(|| format!("cannot draw {}", p.display()))?;
        let out = AtomicOutput::create(&p, existing)?;
        img.save(out.temp_path()).with_context(|| format!("cannot write {}", p.display()))?;
        outputs.push(out);
        Ok(())
    };
    for s in &cal.subranges {
        for p in &s.patterns {
            // Zones: centre, the four corners.
            let (zx, zy) = (p.zones_x, p.zones_y);
            // Zones outside the field have no curve: each corner is shown by the zone with a
            // curve nearest to it.
            let with_curve = |(x, y): (usize, usize)| p.curves.get(y * zx + x).is_some_and(Option::is_some);
            let nearest = |(cx, cy): (usize, usize)| {
                (0..zx * zy)
                    .map(|i| (i % zx, i / zx))
                    .filter(|&z| with_curve(z))
                    .min_by_key(|&(x, y)| x.abs_diff(cx).pow(2) + y.abs_diff(cy).pow(2))
                    .unwrap_or((cx, cy))
            };
            let picks = [
                (nearest((zx / 2, zy / 2)), "centre"),
                (nearest((0, 0)), "top left"),
                (nearest((zx - 1, 0)), "top right"),
                (nearest((0, zy - 1)), "bottom left"),
                (nearest((zx - 1, zy - 1)), "bottom right"),
            ];
            let mut q_series = Vec::new();
            let mut res_series = Vec::new();
            let mut sig_series = Vec::new();
            for (k, (zone, place)) in picks.iter().enumerate() {
                let label = format!("zone {},{} ({place})", zone.0, zone.1);
                let Some(cr) = report
                    .curves
                    .iter()
                    .find(|c| c.subrange == s.subrange && c.pattern_id == p.pattern_id && c.zone == *zone)
                else {
                    continue;
                };
                let color = PALETTE[k % PALETTE.len()];
                q_series.push(Series {
                    label: label.clone(),
                    color,
                    points: cr.samples.iter().map(|&(v, q, _)| (1.0 / v, q)).collect(),
                    style: Style::Points,
                });
                if let Some(c) = &cr.curve {
                    let n = 200;
                    q_series.push(Series {
                        label: String::new(),
                        color,
                        points: (0..=n)
                            .filter_map(|i| {
                                let q = c.q_min + (c.q_max - c.q_min) * f64::from(i) / f64::from(n);
                                c.eval(q).map(|(v, _, _)| (1.0 / v, q))
                            })
                            .collect(),
                        style: Style::Line,
                    });
                    // Targets beyond the curve's vergence range are not read by it: their q
                    // folds back into the interval (that is why the interval ends there).
                    let (v_lo, v_hi) = c.vergence_interval();
                    let in_range = |v: f64| !(v < v_lo - 1e-9 || v > v_hi + 1e-9);
                    res_series.push(Series {
                        label: label.clone(),
                        color,
                        points: cr.held_out.iter().map(|&(v, dv)| (1.0 / v, dv * 1e3)).collect(),
                        style: Style::LinePoints,
                    });
                    sig_series.push(Series {
                        label: label.clone(),
                        color,
                        points: cr
                            .samples
                            .iter()
                            .filter(|s| in_range(s.0))
                            .filter_map(|&(v, q, sq)| {
                                c.eval(q).map(|(_, dv, _)| (1.0 / v, sq * dv.abs() / (v * v) * 1e3))
                            })
                            .collect(),
                        style: Style::LinePoints,
                    });
                }
            }
            // one legend entry says what the lines are (each fit is drawn in its zone's colour)
            q_series.push(Series {
                label: "fitted curve (line, in its zone's colour)".into(),
                color: [0, 0, 0],
                points: Vec::new(),
                style: Style::Line,
            });
            let tag = format!("sub{}_pattern{}", s.subrange, p.pattern_id);
            save(field_picture(cal, s.subrange, p, report), &format!("{tag}_field.png"))?;
            let targets = report
                .curves
                .iter()
                .filter(|c| c.subrange == s.subrange && c.pattern_id == p.pattern_id)
                .map(|c| c.samples.len())
                .max()
                .unwrap_or(0);
            let notes = vec![format!(
                "{} of {} zones have a monotone curve; {targets} target distances, {:.3}–{:.3} m within the curves (the σ plot shows only those); window {} px",
                p.curves.iter().filter(|c| c.is_some()).count(),
                p.curves.len(),
                p.depth_range_m.0,
                p.depth_range_m.1,
                p.window_px
            )];
            save(
                Plot {
                    title: format!(
                        "SUB-RANGE {} PATTERN {}: CONTRAST MEASURE Q AGAINST TARGET DEPTH",
                        s.subrange, p.pattern_id
                    ),
                    x_label: "TARGET DEPTH (M)".into(),
                    y_label: "Q = (A1 - A2) / (A1 + A2), UNITLESS".into(),
                    series: q_series,
                    notes: notes.clone(),
                    ..Plot::default()
                }
                .render(),
                &format!("{tag}_q.png"),
            )?;
            save(
                Plot {
                    title: format!(
                        "SUB-RANGE {} PATTERN {}: LEAVE-ONE-OUT, EACH TARGET READ BY A CURVE FITTED WITHOUT IT",
                        s.subrange, p.pattern_id
                    ),
                    x_label: "TARGET DEPTH (M)".into(),
                    y_label: "VERGENCE READ - TARGET'S (MILLIDIOPTRES)".into(),
                    series: res_series,
                    reference_y: vec![(0.0, "NO ERROR".into())],
                    notes: [
                        notes.clone(),
                        vec!["1 millidioptre is z² × 1 mm of depth: 1 mm at 1 m, 0.25 mm at 0.5 m, 4 mm at 2 m".to_owned()],
                    ]
                    .concat(),
                    ..Plot::default()
                }
                .render(),
                &format!("{tag}_residual.png"),
            )?;
            save(
                Plot {
                    title: format!(
                        "SUB-RANGE {} PATTERN {}: DEPTH NOISE OF ONE {} PX WINDOW, FROM THE TARGETS' SCATTER",
                        s.subrange, p.pattern_id, p.window_px
                    ),
                    x_label: "TARGET DEPTH (M)".into(),
                    y_label: "σ(DEPTH) (MM, LOG SCALE)".into(),
                    series: sig_series,
                    log_y: true,
                    notes,
                    ..Plot::default()
                }
                .render(),
                &format!("{tag}_sigma.png"),
            )?;
        }
    }
    let n = &cal.noise;
    let lo = report.noise_points_fitted.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = report.noise_points_fitted.iter().map(|p| p.0).fold(0.0, f64::max);
    save(
        Plot {
            title: "NOISE MODEL: VARIANCE OF THE WINDOW FITS' RESIDUALS AGAINST THEIR LEVEL".into(),
            x_label: "MEAN LEVEL OF THE WINDOW (DN)".into(),
            y_label: "RESIDUAL VARIANCE (DN², LOG SCALE)".into(),
            series: vec![
                Series {
                    label: "every window (bin medians)".into(),
                    color: [170, 170, 170],
                    points: report.noise_points.clone(),
                    style: Style::Points,
                },
                Series {
                    label: "the windows the model was fitted to".into(),
                    color: PALETTE[0],
                    points: report.noise_points_fitted.clone(),
                    style: Style::Points,
                },
                Series {
                    label: format!(
                        "model: {:.1} + {:.3}·m + {:.1e}·m² (m: level)",
                        n.var_offset_dn2, n.var_per_dn, n.var_per_dn2
                    ),
                    color: PALETTE[3],
                    // the PRNU term bends it: drawn through many points, not as a chord
                    points: (0..=64)
                        .map(|i| lo + (hi - lo) * f64::from(i) / 64.0)
                        .map(|m| (m, n.variance(m)))
                        .collect(),
                    style: Style::Line,
                },
            ],
            log_y: true,
            notes: vec![format!(
                "fitted over {:.0}–{:.0} DN; {}",
                report.noise_fit.min_level_dn,
                report.noise_fit.max_level_dn,
                if report.noise_fit.violations.is_empty() {
                    "the least-squares fit was physical as it stood".to_owned()
                } else {
                    format!("held to physical values: {}", report.noise_fit.violations.join("; "))
                }
            )],
            ..Plot::default()
        }
        .render(),
        "noise.png",
    )?;
    Ok(outputs)
}

/// Where one (sub-range, pattern) projects, at the NIR grid: the flat field's relative level in
/// the projected field (green) and outside it (grey), the curve zones, and a cross on each zone
/// without a monotone curve, captioned with what the colours mean and the field's figures.
fn field_picture(
    cal: &Calibration,
    subrange: u8,
    p: &coax_depth_estimator::calib::PatternCalibration,
    report: &CalibrationReport,
) -> Result<image::RgbImage, crate::plot::PlotError> {
    let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
    let gain_max = p.flat_field.gain.iter().copied().fold(f64::MIN_POSITIVE, f64::max);
    let (in_rgb, out_rgb, miss_rgb) = ([40u8, 200, 80], [150u8, 150, 150], [220u8, 30, 30]);
    let mut img = image::RgbImage::new(w as u32, h as u32);
    for (y, &(a, b)) in p.illuminated.row_spans.iter().enumerate().take(h) {
        for x in 0..w {
            let level = (p.flat_field.at(x as f64 + 0.5, y as f64 + 0.5) / gain_max).clamp(0.0, 1.0);
            let base = if (x as u32) >= a && (x as u32) < b { in_rgb } else { out_rgb };
            let shade = |c: u8| (f64::from(c) * (0.25 + 0.75 * level)) as u8;
            img.put_pixel(x as u32, y as u32, image::Rgb(base.map(shade)));
        }
    }
    let (zx, zy) = (p.zones_x.max(1), p.zones_y.max(1));
    let white = image::Rgb([255, 255, 255]);
    for k in 1..zx {
        let x = (k * w / zx) as u32;
        (0..h as u32).for_each(|y| img.put_pixel(x.min(w as u32 - 1), y, white));
    }
    for k in 1..zy {
        let y = (k * h / zy) as u32;
        (0..w as u32).for_each(|x| img.put_pixel(x, y.min(h as u32 - 1), white));
    }
    let mut missing = 0;
    for (i, c) in p.curves.iter().enumerate() {
        if c.is_some() {
            continue;
        }
        missing += 1;
        let (cx, cy) = (i % zx, i / zx);
        let (x0, x1, y0, y1) = (cx * w / zx, (cx + 1) * w / zx, cy * h / zy, (cy + 1) * h / zy);
        let n = (x1 - x0).max(y1 - y0).max(1);
        for t in 0..=n {
            for d in 0..3 {
                let x = (x0 + (x1 - x0) * t / n + d).min(w - 1) as u32;
                let (ya, yb) = (y0 + (y1 - y0) * t / n, y1.saturating_sub(1 + (y1 - y0) * t / n));
                img.put_pixel(x, ya.min(h - 1) as u32, image::Rgb(miss_rgb));
                img.put_pixel(x, yb.min(h - 1) as u32, image::Rgb(miss_rgb));
            }
        }
    }
    let f = report.fields.iter().find(|f| f.subrange == subrange && f.pattern_id == p.pattern_id);
    let mut caption = vec![
        (Some(in_rgb), "projected field: the pattern is seen and the model explains it".to_owned()),
        (Some(out_rgb), "outside the field: no depth is estimated there".to_owned()),
        (None, "brightness: the flat field's relative level (vignetting × projector falloff)".to_owned()),
        (Some([255, 255, 255]), format!("lines: the {zx} × {zy} zones, each with its own curve")),
        (Some(miss_rgb), format!("cross: a zone without a monotone curve ({missing} of {})", p.curves.len())),
    ];
    if let Some(f) = f {
        caption.push((
            None,
            format!(
                "{:.1} % of the sensor; {} of {} windows in the field, {} carry the pattern",
                f.area_fraction * 100.0,
                f.field_cells,
                f.cells,
                f.signal_cells
            ),
        ));
    }
    let title =
        format!("SUB-RANGE {subrange} PATTERN {}: PROJECTED FIELD, {w} × {h} NIR PIXELS", p.pattern_id);
    crate::plot::with_caption(&img, &title, &caption)
}

/// The distinct reasons frames failed, with how many frames each (the per-frame prefix
/// `raw frame N: ` dropped), for a run that produced nothing.
fn failure_summary(skipped: &[String]) -> String {
    let mut reasons: Vec<(String, usize)> = Vec::new();
    for s in skipped {
        let reason = s
            .strip_prefix("raw frame ")
            .and_then(|r| r.split_once(": "))
            .filter(|(n, _)| n.bytes().all(|b| b.is_ascii_digit()))
            .map_or(s.as_str(), |(_, r)| r);
        match reasons.iter_mut().find(|(r, _)| r == reason) {
            Some((_, n)) => *n += 1,
            None => reasons.push((reason.to_owned(), 1)),
        }
    }
    reasons.iter().map(|(r, n)| format!("; {n} frame{}: {r}", if *n == 1 { "" } else { "s" })).collect()
}

/// Run `coax depth`: the bag source feeds the grabber's colour rule, the estimator and the
/// merger ([`Pipeline`]), and every merged cycle is written to the output bag.
pub fn depth(a: DepthArgs) -> Result<()> {
    let existing = Existing::from_force(a.force);
    let mut inputs = vec![a.input.as_path(), a.calibration.as_path()];
    inputs.extend(a.config.as_deref());
    check_outputs(&inputs, &[&a.output], existing)?;
    if let Some(dir) = &a.preview {
        check_product_dir(dir, is_preview_file, &inputs, existing)?;
    }
    let cal = Arc::new(Calibration::load(&a.calibration)?);
    let cfg: EstimatorConfig = load_toml(a.config.as_deref())?;
    let est = Estimator::new(cal.clone(), cfg)?;
    let mut source = BagSource::open(&a.input, a.recover)?;
    let model = PinholeModel {
        fx_px: cal.sensor.fx_px,
        fy_px: cal.sensor.fy_px,
        cx_px: cal.sensor.cx_px,
        cy_px: cal.sensor.cy_px,
    };
    let merger_cfg = MergerNodeConfig {
        subrange_count: u8::try_from(cal.subranges.len()).unwrap_or(u8::MAX).max(1),
        ..MergerNodeConfig::default()
    };
    let merger = SubrangeMergerNode::new(merger_cfg, model)?;
    let mut pipe = Pipeline::new(DepthEstimatorNode::new(est, a.mode), merger, Wants::RAW);
    let mut out = OutputBag::new(AtomicOutput::create(&a.output, existing)?)?;
    let preview_dir = a.preview.as_deref().map(CreatedDir::create).transpose()?;
    let mut previews: Vec<AtomicOutput> = Vec::new();
    let (mut cycles, mut frames, mut bad) = (0usize, 0usize, 0usize);
    let mut last: Option<CycleOutput> = None;
    let mut handle = |c: CycleOutput, out: &mut OutputBag| -> Result<()> {
        for s in &c.skipped {
            eprintln!("skipped: {s}");
        }
        out.write_cycle(&c, &model)?;
        if let (Some(dir), Some(depth)) = (&a.preview, &c.merged.depth) {
            let p = dir.join(format!("depth_{cycles:04}.png"));
            let values = coax_msgs::image::float32_values(depth)?;
            let rgb = c.merged.color.as_ref().map(|i| i.data.as_slice());
            let png = AtomicOutput::create(&p, existing)?;
            let preview = depth_rgb_preview(&values, rgb, c.width(), c.height(), (0.3, 2.2));
            crate::plot::with_depth_bar(&preview, (0.3, 2.2))
                .save(png.temp_path())
                .with_context(|| format!("cannot write {}", p.display()))?;
            previews.push(png);
        }
        let valid = c.merged.fused.valid_pixels as f64 / (c.width() * c.height()).max(1) as f64;
        println!(
            "cycle {cycles}: frames {}–{}, {:.1} % valid, {} conflicts, {} mixed at depth edges, {} with σ grown beside one, {:.2} ms per raw frame",
            c.merged.sequences.0,
            c.merged.sequences.1,
            valid * 100.0,
            c.merged.fused.conflicts,
            c.merged.fused.mixed,
            c.merged.fused.sigma_grown,
            c.estimate_time.as_secs_f64() * 1e3 / c.frames_estimated.max(1) as f64
        );
        // why the rest is not depth, per sub-range (issue 13, finding 2)
        for e in &c.estimates {
            println!("  {e}");
        }
        cycles += 1;
        last = Some(c);
        Ok(())
    };
    while let Some(item) = source.next_frame() {
        let frame = match item {
            Ok(f) => f,
            Err(e @ CameraError::Decode { .. }) => {
                eprintln!("skipping an undecodable RawFrame: {e}");
                bad += 1;
                continue;
            }
            Err(e) => {
                eprintln!("stopping at a damaged record: {e}");
                break;
            }
        };
        frames += 1;
        // a bag carries no white balance: the colour spans the samples' whole range
        let scale = ColorScale::full_range(frame.bit_depth);
        for c in pipe.push(frame, &scale) {
            handle(c, &mut out)?;
        }
    }
    for c in pipe.flush() {
        handle(c, &mut out)?;
    }
    if cycles == 0 {
        // `out` and the previews are dropped here: nothing is left at the output paths
        bail!(
            "no cycle produced depth ({frames} frames read, {bad} undecodable){}",
            failure_summary(&pipe.take_skipped())
        );
    }
    let bag = out.finish_staged()?;
    if let (Some(dir), Some(cloud)) = (&a.preview, last.as_ref().and_then(|c| c.merged.points.as_ref())) {
        let p = dir.join("last_cloud.ply");
        let ply = AtomicOutput::create(&p, existing)?;
        write_ply(ply.temp_path(), cloud).with_context(|| format!("cannot write {}", p.display()))?;
        previews.push(ply);
    }
    commit_all(std::iter::once(bag).chain(previews))?;
    if let Some(created) = preview_dir {
        created.keep();
    }
    println!("wrote {cycles} cycles from {frames} raw frames to {} ({bad} undecodable)", a.output.display());
    Ok(())
}
