//! Building a calibration from flat-target captures (contract v1): RawFrames grouped by the
//! CalibrationTarget logged before them. Nothing about the simulator is read: the pattern's
//! frequency, orientation and phase, which grating focuses with which meridian, the noise model
//! and the q-to-vergence curves all come from the captures.
//!
//! Two passes over the captures (so a multi-GB bag is streamed, never held in memory):
//! 1. `observe_pattern`: per (sub-range, pattern, shift) keep the frame with the strongest
//!    x grating and the one with the strongest y grating (near each grating's focus, where its
//!    transfer function is positive); `measure_patterns` then measures both phase maps.
//! 2. `observe_curve`: fit every window of every frame with those phase maps; aggregate q and the
//!    modulation per field zone and distance, and residual variance against level for the noise
//!    model. `finish` fits monotone curves and refuses when the captures cannot support them.

use crate::calib::{
    Calibration, FORMAT, NoiseModel, PatternCalibration, SensorGeometry, ShiftCalibration,
    SubrangeCalibration, VERSION,
};
use crate::calib::{FlatField, Illuminated};
use crate::curve::{Curve, Sample};
use crate::error::DepthError;
use crate::estimate::{Estimator, EstimatorConfig, FitBasis};
use crate::mosaic::RawMosaic;
use crate::phase::{Axis, find_grating, measure_pair};
use crate::window::Precision;
use coax_msgs::coax_msgs::RawFrame;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Calibration knobs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CalibrationConfig {
    /// window of the calibration fits, pixels
    pub window_px: usize,
    /// stride of the calibration fits, pixels
    pub stride_px: usize,
    /// field zones across x
    pub zones_x: usize,
    /// field zones across y
    pub zones_y: usize,
    /// shortest grating period searched, pixels
    pub min_period_px: f64,
    /// longest grating period searched, pixels
    pub max_period_px: f64,
    /// phase-correction tile, pixels
    pub tile_px: usize,
    /// pixels trimmed from each side of the projected field (its edge is blurred by defocus)
    pub field_edge_margin_px: usize,
    /// fewest distances a monotone run must span
    pub min_monotone_points: usize,
    /// smallest q span a curve must cover
    pub min_q_span: f64,
    /// q noise tolerated against the monotone direction
    pub monotone_tolerance: f64,
    /// fraction of the span cut from each end of the usable q interval
    pub q_margin: f64,
    /// the usable interval ends where |dq/dV| drops below this fraction of its maximum
    pub min_relative_slope: f64,
    /// fraction of zones that must calibrate for a pattern to be accepted
    pub min_zone_fraction: f64,
    /// cells below this SNR are not used for curves
    pub min_snr: f64,
}

impl Default for CalibrationConfig {
    fn default() -> Self {
        Self {
            window_px: 32,
            stride_px: 16,
            zones_x: 16,
            zones_y: 8,
            min_period_px: 6.0,
            max_period_px: 80.0,
            tile_px: 32,
            field_edge_margin_px: 16,
            min_monotone_points: 5,
            min_q_span: 0.2,
            monotone_tolerance: 0.02,
            q_margin: 0.005,
            min_relative_slope: 0.2,
            min_zone_fraction: 0.75,
            min_snr: 10.0,
        }
    }
}

#[derive(Debug)]
struct Best {
    score: f64,
    plane: Vec<f32>,
}

#[derive(Debug, Default)]
struct PatternCandidates {
    best_x: Option<Best>,
    best_y: Option<Best>,
}

/// Running sum of tile means normalised by the frame mean, per (sub-range, pattern): summed over
/// all shifts of a phase-shift set, the pattern cancels and the flat field remains.
#[derive(Debug, Default)]
struct FlatAccumulator {
    sum: Vec<f64>,
    /// per-pixel level relative to the frame mean (for the extent of the projected field)
    full: Vec<f32>,
    frames: usize,
}

/// Zone aggregation of one (sub-range, pattern) at one distance.
#[derive(Debug, Default, Clone)]
struct ZoneSamples {
    q: Vec<f64>,
    contrast: Vec<f64>,
    var_q: Vec<f64>,
}

/// What a calibration saw and fitted, for `coax calibrate --report`.
#[derive(Debug, Clone, Default)]
pub struct CalibrationReport {
    /// (mean level DN, residual variance DN²) bin medians used for the noise model
    pub noise_points: Vec<(f64, f64)>,
    /// per (sub-range, pattern, zone)
    pub curves: Vec<CurveReport>,
}

/// The samples and fit of one field zone.
#[derive(Debug, Clone)]
pub struct CurveReport {
    /// sub-range index
    pub subrange: u8,
    /// pattern id
    pub pattern_id: u16,
    /// zone (column, row)
    pub zone: (usize, usize),
    /// (vergence D, q, one-window σ_q) per target distance
    pub samples: Vec<(f64, f64, f64)>,
    /// the fitted curve, if any
    pub curve: Option<Curve>,
}

/// The streaming calibration builder.
#[derive(Debug)]
pub struct CalibrationBuilder {
    cfg: CalibrationConfig,
    geometry: Option<SensorGeometry>,
    candidates: BTreeMap<(u8, u16, u8), PatternCandidates>,
    flats: BTreeMap<(u8, u16), FlatAccumulator>,
    measured: Option<Arc<Calibration>>,
    estimator: Option<Estimator>,
    /// (subrange, pattern, distance in µm) → per zone samples
    zone_data: BTreeMap<(u8, u16, u64), Vec<ZoneSamples>>,
    noise_points: Vec<(f64, f64)>,
    lens_power: BTreeMap<u8, Vec<f64>>,
    distances: Vec<f64>,
    frames_seen: usize,
    source: String,
}

/// High-pass energy of a 1-D profile (removes illumination fall-off and vignetting trends).
fn profile_energy(profile: &[f64]) -> f64 {
    let n = profile.len();
    let half = 32.min(n / 4).max(1);
    let mut e = 0.0;
    for i in half..n.saturating_sub(half) {
        let local: f64 = profile[i - half..i + half].iter().sum::<f64>() / (2 * half) as f64;
        e += (profile[i] - local).powi(2);
    }
    e
}

impl CalibrationBuilder {
    /// A builder; `source` is stored in the file (e.g. the input path).
    pub fn new(cfg: CalibrationConfig, source: &str) -> Self {
        Self {
            cfg,
            geometry: None,
            candidates: BTreeMap::new(),
            flats: BTreeMap::new(),
            measured: None,
            estimator: None,
            zone_data: BTreeMap::new(),
            noise_points: Vec::new(),
            lens_power: BTreeMap::new(),
            distances: Vec::new(),
            frames_seen: 0,
            source: source.to_owned(),
        }
    }

    fn check_geometry(&mut self, frame: &RawFrame, raw: &RawMosaic) -> Result<(), DepthError> {
        match &self.geometry {
            None => {
                self.geometry =
                    Some(SensorGeometry::contract_v1(raw.width, raw.height, &frame.mosaic, frame.bit_depth));
                Ok(())
            }
            Some(g) if g.raw_width == raw.width && g.raw_height == raw.height && g.mosaic == frame.mosaic => {
                Ok(())
            }
            Some(g) => Err(DepthError::GeometryMismatch {
                sequence: frame.sequence,
                found: format!("{}x{} {}", raw.width, raw.height, frame.mosaic),
                expected: format!(
                    "{}x{} {} (the first calibration frame)",
                    g.raw_width, g.raw_height, g.mosaic
                ),
            }),
        }
    }

    /// Pass 1: look at a frame taken with a flat target at `distance_m`.
    pub fn observe_pattern(&mut self, distance_m: f64, frame: &RawFrame) -> Result<(), DepthError> {
        // Dark frames carry no pattern; frames taken while the lens moved would blur the curves.
        if frame.pattern_id == RawFrame::PATTERN_DARK || !frame.lens_settled {
            return Ok(());
        }
        let raw = RawMosaic::from_raw_frame(frame)?;
        self.check_geometry(frame, &raw)?;
        self.frames_seen += 1;
        let key = (frame.subrange, frame.pattern_id, frame.pattern_shift);
        self.lens_power.entry(frame.subrange).or_default().push(frame.lens_power_dpt);
        let dist_um = (distance_m * 1e6).round();
        if !self.distances.iter().any(|d| (d * 1e6).round() == dist_um) {
            self.distances.push(distance_m);
        }
        let (w, h) = (raw.nir_width(), raw.nir_height());
        let plane = raw.nir_plane();
        // Column means carry the x grating (the y grating averages out), row means the y grating.
        let mut col = vec![0.0f64; w];
        let mut row = vec![0.0f64; h];
        for (y, r) in plane.chunks_exact(w).enumerate() {
            for (x, &v) in r.iter().enumerate() {
                col[x] += f64::from(v);
                row[y] += f64::from(v);
            }
        }
        let mean = col.iter().sum::<f64>() / (w * h) as f64;
        // Normalised by the mean level so exposure and reflectance do not pick the frame.
        let sx = profile_energy(&col) / (h as f64 * mean.max(1.0)).powi(2);
        let sy = profile_energy(&row) / (w as f64 * mean.max(1.0)).powi(2);
        // Flat field: tile means relative to the frame mean, over targets and shifts.
        let t = self.cfg.tile_px;
        let (tx, ty) = (w.div_ceil(t), h.div_ceil(t));
        let acc = self.flats.entry((frame.subrange, frame.pattern_id)).or_default();
        if acc.sum.is_empty() {
            acc.sum = vec![0.0; tx * ty];
        }
        let mut tiles = vec![(0.0f64, 0usize); tx * ty];
        for (y, r) in plane.chunks_exact(w).enumerate() {
            for (x, &v) in r.iter().enumerate() {
                let e = &mut tiles[(y / t) * tx + x / t];
                e.0 += f64::from(v);
                e.1 += 1;
            }
        }
        for (a, (s, n)) in acc.sum.iter_mut().zip(&tiles) {
            *a += s / (*n).max(1) as f64 / mean.max(1e-9);
        }
        if acc.full.is_empty() {
            acc.full = vec![0.0; w * h];
        }
        let inv = (1.0 / mean.max(1e-9)) as f32;
        for (a, &v) in acc.full.iter_mut().zip(&plane) {
            *a += v * inv;
        }
        acc.frames += 1;
        let c = self.candidates.entry(key).or_default();
        if c.best_x.as_ref().is_none_or(|b| sx > b.score) {
            c.best_x = Some(Best { score: sx, plane: plane.clone() });
        }
        if c.best_y.as_ref().is_none_or(|b| sy > b.score) {
            c.best_y = Some(Best { score: sy, plane });
        }
        Ok(())
    }

    fn flat_field(&self, s: u8, p: u16, w: usize, h: usize) -> FlatField {
        let t = self.cfg.tile_px;
        let (tx, ty) = (w.div_ceil(t), h.div_ceil(t));
        match self.flats.get(&(s, p)) {
            Some(acc) if acc.frames > 0 && acc.sum.len() == tx * ty => {
                let mut gain: Vec<f64> = acc.sum.iter().map(|v| v / acc.frames as f64).collect();
                let mean = gain.iter().sum::<f64>() / gain.len() as f64;
                // Tiles outside the projected field are ambient-only; keep them positive so the
                // basis stays well-posed there (those windows fail the SNR test anyway).
                gain.iter_mut().for_each(|g| *g = (*g / mean).max(0.05));
                FlatField { tile_px: t, tiles_x: tx, tiles_y: ty, gain }
            }
            _ => FlatField::uniform(),
        }
    }

    /// The projected field per row: pixels whose level, averaged over all targets and shifts,
    /// reaches half the median level. Outside it only ambient light falls, and windows that
    /// straddle its edge mix two DC levels no flat field can describe at every albedo.
    fn illuminated(&self, s: u8, p: u16, w: usize, h: usize) -> Illuminated {
        let Some(acc) = self.flats.get(&(s, p)).filter(|a| a.full.len() == w * h) else {
            return Illuminated::full(w, h);
        };
        let mut sorted = acc.full.clone();
        sorted.sort_by(f32::total_cmp);
        // Vignetting leaves the corners above ~0.8 of the median; the blurred edge of the
        // projected field falls through this level within a blur radius, which the erosion
        // below then removes.
        let threshold = 0.7 * sorted[sorted.len() / 2];
        let lit: Vec<bool> = acc.full.iter().map(|&v| v >= threshold).collect();
        let m = self.cfg.field_edge_margin_px;
        let lit = erode(&erode_rows(&lit, w, h, m), w, h, m);
        let row_spans = lit
            .chunks_exact(w)
            .map(|row| match (row.iter().position(|&v| v), row.iter().rposition(|&v| v)) {
                (Some(a), Some(b)) => (a as u32, b as u32 + 1),
                _ => (0, 0),
            })
            .collect();
        Illuminated { row_spans }
    }

    /// Between the passes: measure both gratings of every (sub-range, pattern, shift).
    pub fn measure_patterns(&mut self) -> Result<(), DepthError> {
        let geometry = self.geometry.clone().ok_or_else(|| {
            DepthError::Calibration("no raw frames with a projected pattern in the captures".into())
        })?;
        let mut distances = self.distances.clone();
        distances.sort_by(f64::total_cmp);
        if distances.len() < self.cfg.min_monotone_points {
            return Err(DepthError::Calibration(format!(
                "captures hold {} target distances ({:?} m); at least {} are needed to fit monotone curves",
                distances.len(),
                distances,
                self.cfg.min_monotone_points
            )));
        }
        let (w, h) = (geometry.nir_width(), geometry.nir_height());
        let mut subranges: BTreeMap<u8, SubrangeCalibration> = BTreeMap::new();
        // Phase shifts move a pattern without changing its frequency: search once per pattern.
        let mut frequencies: BTreeMap<(u8, u16), GratingFrequencies> = BTreeMap::new();
        for (&(s, p, k), cand) in &self.candidates {
            let (Some(bx), Some(by)) = (&cand.best_x, &cand.best_y) else {
                continue;
            };
            let ((ax, bxv), (ay, byv)) = *frequencies.entry((s, p)).or_insert_with(|| {
                let (a, b, _) =
                    find_grating(&bx.plane, w, h, Axis::X, self.cfg.min_period_px, self.cfg.max_period_px);
                let (c, d, _) =
                    find_grating(&by.plane, w, h, Axis::Y, self.cfg.min_period_px, self.cfg.max_period_px);
                ((a, b), (c, d))
            });
            let (gx, gy) = measure_pair(&bx.plane, &by.plane, w, h, (ax, bxv), (ay, byv), self.cfg.tile_px);
            let powers = self.lens_power.get(&s).cloned().unwrap_or_default();
            let sub = subranges.entry(s).or_insert_with(|| SubrangeCalibration {
                subrange: s,
                lens_power_dpt: median(&powers).unwrap_or(f64::NAN),
                patterns: Vec::new(),
            });
            let pat = match sub.patterns.iter_mut().position(|x| x.pattern_id == p) {
                Some(i) => &mut sub.patterns[i],
                None => {
                    sub.patterns.push(PatternCalibration {
                        pattern_id: p,
                        shifts: Vec::new(),
                        zones_x: self.cfg.zones_x,
                        zones_y: self.cfg.zones_y,
                        curves: vec![None; self.cfg.zones_x * self.cfg.zones_y],
                        depth_range_m: (f64::NAN, f64::NAN),
                        window_px: self.cfg.window_px,
                        ordinary_grating: String::new(),
                        flat_field: self.flat_field(s, p, w, h),
                        illuminated: self.illuminated(s, p, w, h),
                    });
                    let n = sub.patterns.len();
                    &mut sub.patterns[n - 1]
                }
            };
            pat.shifts.push(ShiftCalibration { shift: k, grating_x: gx, grating_y: gy });
        }
        self.candidates.clear();
        let cal = Calibration {
            format: FORMAT.into(),
            version: VERSION,
            source: self.source.clone(),
            sensor: geometry,
            // Provisional, replaced after pass 2; only used for σ there, not for q.
            noise: NoiseModel { var_offset_dn2: 1.0, var_per_dn: 1.0 },
            target_distances_m: distances,
            subranges: subranges.into_values().collect(),
        };
        let cal = Arc::new(cal);
        let est_cfg = EstimatorConfig {
            window_px: self.cfg.window_px,
            stride_px: self.cfg.stride_px,
            basis: FitBasis::KnownPhase,
            precision: Precision::F64,
            lens_power_tolerance_dpt: f64::INFINITY,
            ..EstimatorConfig::default()
        };
        self.estimator = Some(Estimator::new(cal.clone(), est_cfg)?);
        self.measured = Some(cal);
        Ok(())
    }

    /// Pass 2: fit a frame with the measured phase maps.
    pub fn observe_curve(&mut self, distance_m: f64, frame: &RawFrame) -> Result<(), DepthError> {
        if frame.pattern_id == RawFrame::PATTERN_DARK || !frame.lens_settled {
            return Ok(());
        }
        let (Some(est), Some(cal)) = (self.estimator.as_mut(), self.measured.as_ref()) else {
            return Err(DepthError::Calibration("observe_curve called before measure_patterns".into()));
        };
        let (zx, zy) = (self.cfg.zones_x, self.cfg.zones_y);
        let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
        let (grid, fits) = est.cell_fits(frame, self.cfg.window_px)?;
        let key = (frame.subrange, frame.pattern_id, (distance_m * 1e6).round() as u64);
        let zones = self.zone_data.entry(key).or_insert_with(|| vec![ZoneSamples::default(); zx * zy]);
        for j in 0..grid.rows() {
            for i in 0..grid.cols() {
                let Some(f) = fits[j * grid.cols() + i] else {
                    continue;
                };
                if f.saturated > 0.0 {
                    continue;
                }
                // Residual variance against level: on a flat matte target the sinusoid model is
                // complete, so what is left is sensor noise.
                if f.mean > 0.0 {
                    self.noise_points.push((f.mean, f.residual_var));
                }
                let (x, y) = grid.centre(i, j);
                let z = ((y / h as f64 * zy as f64) as usize).min(zy - 1) * zx
                    + ((x / w as f64 * zx as f64) as usize).min(zx - 1);
                let sum = f.a_x + f.a_y;
                if f.dc > 0.0 && sum.abs() > 0.0 {
                    zones[z].q.push(f.q());
                    zones[z].contrast.push(sum / f.dc);
                    zones[z].var_q.push(f.var_q);
                }
            }
        }
        Ok(())
    }

    /// Fit the noise model and the curves; refuse when they cannot be supported.
    pub fn finish(self) -> Result<Calibration, DepthError> {
        self.finish_with_report().map(|(c, _)| c)
    }

    /// [`CalibrationBuilder::finish`], also returning the samples and fits for a report.
    pub fn finish_with_report(self) -> Result<(Calibration, CalibrationReport), DepthError> {
        let mut report = CalibrationReport::default();
        let Some(cal) = self.measured else {
            return Err(DepthError::Calibration("finish called before measure_patterns".into()));
        };
        let mut cal = Arc::unwrap_or_clone(cal);
        cal.noise = fit_noise(&self.noise_points)?;
        let (zx, zy) = (self.cfg.zones_x, self.cfg.zones_y);
        let mut problems = Vec::new();
        for sub in &mut cal.subranges {
            for pat in &mut sub.patterns {
                let mut per_zone: Vec<Vec<Sample>> = vec![Vec::new(); zx * zy];
                for (&(s, p, d_um), zones) in &self.zone_data {
                    if s != sub.subrange || p != pat.pattern_id {
                        continue;
                    }
                    let v = 1.0 / (d_um as f64 * 1e-6);
                    for (z, zs) in zones.iter().enumerate() {
                        if let (Some(q), Some(c)) = (median(&zs.q), median(&zs.contrast)) {
                            // Cells that all have too little modulation say nothing about q.
                            // Only where both gratings keep positive modulation: past a transfer
                            // zero |q| exceeds 1 and q stops being a usable function of depth.
                            if c > 0.0 && q.abs() < 0.98 {
                                per_zone[z].push(Sample {
                                    vergence_dpt: v,
                                    q,
                                    contrast: c,
                                    weight: zs.q.len() as f64,
                                });
                            }
                        }
                    }
                }
                let mut ok = 0;
                let mut longest = 0;
                let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
                let mut dir_sum = 0.0;
                for (z, samples) in per_zone.iter().enumerate() {
                    // Per distance: the zone's q and the median one-window σ_q (for the report).
                    let mut seen: Vec<(f64, f64, f64)> = self
                        .zone_data
                        .iter()
                        .filter(|((s, p, _), _)| *s == sub.subrange && *p == pat.pattern_id)
                        .filter_map(|((_, _, d_um), zs)| {
                            let q = median(&zs[z].q)?;
                            let sq = median(&zs[z].var_q).unwrap_or(f64::NAN).max(0.0).sqrt();
                            Some((1.0 / (*d_um as f64 * 1e-6), q, sq))
                        })
                        .collect();
                    seen.sort_by(|a, b| a.0.total_cmp(&b.0));
                    match Curve::fit(
                        samples,
                        self.cfg.min_monotone_points,
                        self.cfg.min_q_span,
                        self.cfg.monotone_tolerance,
                        self.cfg.q_margin,
                        self.cfg.min_relative_slope,
                    ) {
                        Ok(c) => {
                            let (a, b) = c.vergence_interval();
                            vmin = vmin.min(a);
                            vmax = vmax.max(b);
                            let n = c.q_knots.len();
                            // q rises with V when the x grating focuses farther (lower V).
                            dir_sum += (c.v_knots[n - 1] - c.v_knots[0]).signum();
                            longest = longest.max(n);
                            pat.curves[z] = Some(c);
                            ok += 1;
                        }
                        Err(e) => longest = longest.max(e.longest_run),
                    }
                    report.curves.push(CurveReport {
                        subrange: sub.subrange,
                        pattern_id: pat.pattern_id,
                        zone: (z % zx, z / zx),
                        samples: seen,
                        curve: pat.curves[z].clone(),
                    });
                }
                let needed = (self.cfg.min_zone_fraction * (zx * zy) as f64).ceil() as usize;
                if ok < needed {
                    problems.push(format!(
                        "sub-range {} pattern {}: q is monotone over ≥ {} distances with a span ≥ {} in only {ok} of {} field zones (need {needed}; longest monotone run {longest} of {} distances) — the pattern frequency does not suit this sub-range's astigmatic interval (π·D·ΔA·f must stay below ≈3.8), or the captures are too sparse",
                        sub.subrange,
                        pat.pattern_id,
                        self.cfg.min_monotone_points,
                        self.cfg.min_q_span,
                        zx * zy,
                        cal.target_distances_m.len()
                    ));
                    continue;
                }
                pat.depth_range_m = (1.0 / vmax, 1.0 / vmin);
                // q = (A_x − A_y)/(A_x + A_y) grows toward the x grating's focus; V(q) increasing
                // means the x grating focuses nearer (extraordinary), so y is ordinary.
                pat.ordinary_grating = if dir_sum > 0.0 { "y".into() } else { "x".into() };
            }
        }
        if !problems.is_empty() {
            return Err(DepthError::Calibration(problems.join("; ")));
        }
        report.noise_points = noise_bins(&self.noise_points);
        Ok((cal, report))
    }
}

/// Keep a pixel only if every pixel within ±m along its row is kept.
fn erode_rows(mask: &[bool], w: usize, _h: usize, m: usize) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for (row_in, row_out) in mask.chunks_exact(w).zip(out.chunks_exact_mut(w)) {
        for (x, out) in row_out.iter_mut().enumerate() {
            let (a, b) = (x.saturating_sub(m), (x + m + 1).min(w));
            *out = x >= m && x + m < w && row_in[a..b].iter().all(|&v| v);
        }
    }
    out
}

/// Keep a pixel only if every pixel within ±m along its column is kept.
fn erode(mask: &[bool], w: usize, h: usize, m: usize) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (y.saturating_sub(m), (y + m + 1).min(h));
            out[y * w + x] = (a..b).all(|yy| mask[yy * w + x]);
        }
    }
    out
}

fn median(v: &[f64]) -> Option<f64> {
    let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) })
}

/// var = offset + slope·mean by weighted least squares over level bins. Windows that straddle the
/// edge of the projected field or of the target hold structure the model does not explain; they
/// are removed by fitting first to each bin's lower quartile, then refitting to bin medians of the
/// windows within 2× of that first model (pure-noise residual variances scatter by only a few %).
fn fit_noise(points: &[(f64, f64)]) -> Result<NoiseModel, DepthError> {
    if points.len() < 16 {
        return Err(DepthError::Calibration(format!(
            "only {} usable windows for the noise model; captures look empty or saturated",
            points.len()
        )));
    }
    let first = fit_binned(points, 0.25).ok_or_else(|| {
        DepthError::Calibration("noise model: the captures span no range of signal levels".into())
    })?;
    let kept: Vec<(f64, f64)> =
        points.iter().copied().filter(|&(m, v)| v <= 2.0 * first.variance(m)).collect();
    Ok(fit_binned(&kept, 0.5).unwrap_or(first))
}

/// (α, β) of the x grating and of the y grating, cycles/pixel.
type GratingFrequencies = ((f64, f64), (f64, f64));

/// Bin medians of (level, residual variance) for plotting the noise model.
fn noise_bins(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    if points.is_empty() {
        return Vec::new();
    }
    let lo = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let bins = 24usize;
    let width = ((hi - lo) / bins as f64).max(1e-9);
    let mut binned: Vec<Vec<(f64, f64)>> = vec![Vec::new(); bins];
    for &(m, v) in points {
        binned[(((m - lo) / width) as usize).min(bins - 1)].push((m, v));
    }
    binned
        .iter()
        .filter(|b| b.len() >= 8)
        .map(|b| {
            let m = quantile(&mut b.iter().map(|p| p.0).collect::<Vec<_>>(), 0.5);
            let v = quantile(&mut b.iter().map(|p| p.1).collect::<Vec<_>>(), 0.5);
            (m, v)
        })
        .collect()
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn fit_binned(points: &[(f64, f64)], q: f64) -> Option<NoiseModel> {
    let lo = points.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let hi = points.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let bins = 24usize;
    let width = ((hi - lo) / bins as f64).max(1e-9);
    let mut binned: Vec<Vec<(f64, f64)>> = vec![Vec::new(); bins];
    for &(m, v) in points {
        let b = (((m - lo) / width) as usize).min(bins - 1);
        binned[b].push((m, v));
    }
    let (mut xs, mut ys, mut ws) = (Vec::new(), Vec::new(), Vec::new());
    for b in binned.iter().filter(|b| b.len() >= 8) {
        xs.push(quantile(&mut b.iter().map(|p| p.0).collect::<Vec<_>>(), 0.5));
        ys.push(quantile(&mut b.iter().map(|p| p.1).collect::<Vec<_>>(), q));
        ws.push(b.len() as f64);
    }
    if xs.is_empty() {
        return None;
    }
    if xs.len() < 2 {
        return Some(NoiseModel { var_offset_dn2: ys[0], var_per_dn: 0.0 });
    }
    let sw: f64 = ws.iter().sum();
    let mx = xs.iter().zip(&ws).map(|(x, w)| x * w).sum::<f64>() / sw;
    let my = ys.iter().zip(&ws).map(|(y, w)| y * w).sum::<f64>() / sw;
    let sxx: f64 = xs.iter().zip(&ws).map(|(x, w)| w * (x - mx).powi(2)).sum();
    let sxy: f64 = xs.iter().zip(&ys).zip(&ws).map(|((x, y), w)| w * (x - mx) * (y - my)).sum();
    let slope = if sxx > 0.0 { (sxy / sxx).max(0.0) } else { 0.0 };
    Some(NoiseModel { var_offset_dn2: my - slope * mx, var_per_dn: slope })
}
