//! Building a calibration from flat-target captures (contract v1): RawFrames grouped by the
//! CalibrationTarget logged before them. Nothing about the simulator is read: the pattern's
//! frequency, orientation and phase, which grating focuses with which meridian, the noise model
//! and the q-to-vergence curves all come from the captures.
//!
//! Two passes over the captures (so a multi-GB bag is streamed, never held in memory):
//! 1. `observe_pattern`: per (sub-range, pattern, shift) keep the frame with the strongest
//!    x grating and the one with the strongest y grating (near each grating's focus, where its
//!    transfer function is positive); `measure_patterns` then measures both phase maps.
//! 2. `observe_curve`: fit every window of every frame with those phase maps and keep the fits
//!    per window (a few MB per sub-range). `finish` fits the noise model to residual variance
//!    against level, finds the projected field from the fits under that model (where the
//!    pattern carries signal and the model explains the window), aggregates q and the modulation
//!    of the windows in the field per zone and distance, fits monotone curves, and refuses when
//!    the captures cannot support them. The same fits give each pixel the level its window's
//!    model predicts; over every frame, a pixel's ratio to that prediction is its own gain (PRNU),
//!    kept as a map when it is large enough to matter.

use crate::calib::{
    Calibration, FORMAT, NoiseModel, PatternCalibration, SensorGeometry, ShiftCalibration,
    SubrangeCalibration, VERSION,
};
use crate::calib::{FlatField, Illuminated, PixelGain, zone_weights};
use crate::curve::{Curve, Sample, ZoneCurves};
use crate::error::DepthError;
use crate::estimate::{Estimator, EstimatorConfig, FitBasis};
use crate::mosaic::RawMosaic;
use crate::phase::{Axis, find_grating, measure_pair};
use crate::rowfit::CellFit;
use crate::window::{Grid, Precision};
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
    /// projected field: a window is in it when, on some target, the pattern's modulation
    /// A_x + A_y stands this many noise σ above zero (outside only ambient light falls)
    pub field_min_snr: f64,
    /// projected field: and when its residual variance, median over the targets, stays within
    /// this multiple of the noise model (a window across the field's edge mixes two levels)
    pub field_max_residual_ratio: f64,
    /// the pixel gain map (PRNU) is stored when its measured rms (relative, the measurement
    /// noise taken out) is at least this; below it a fixed gain error is far under the shot
    /// noise (0 = always when measured, ≥ 1 = never)
    pub pixel_gain_min_rms: f64,
    /// a calibration window whose q, read through its zones' curves, misses some target's
    /// vergence by more than this fraction (beyond 4 σ of its median there) is left out of the
    /// projected field: the curves do not describe it (the field's blurred edge, a defect), and
    /// depth there would be confidently wrong (0 = off)
    pub max_cell_vergence_error: f64,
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
            min_monotone_points: 5,
            min_q_span: 0.2,
            monotone_tolerance: 0.02,
            q_margin: 0.005,
            min_relative_slope: 0.2,
            min_zone_fraction: 0.75,
            min_snr: 10.0,
            field_min_snr: 20.0,
            field_max_residual_ratio: 1.5,
            pixel_gain_min_rms: 0.003,
            max_cell_vergence_error: 0.02,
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

/// Running sum of the per-pixel level relative to the frame mean, per (sub-range, pattern):
/// smoothed over one pattern period it is the flat field (vignetting × projector illumination),
/// whether or not the shifts of a set cancel the pattern.
#[derive(Debug, Default)]
struct FlatAccumulator {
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

/// One window fit of pass 2, kept until `finish` knows the noise model and so the field.
#[derive(Debug, Clone, Copy)]
struct CellObservation {
    /// target distance, µm (the zone-data key)
    distance_um: u64,
    mean: f32,
    residual_var: f32,
    /// A_x + A_y, DN
    sum: f32,
    /// variance of A_x + A_y under the provisional noise model, DN²
    var_sum: f32,
    q: f32,
    /// (A_x + A_y) / DC
    contrast: f32,
    var_q: f32,
    dc: f32,
}

/// Per-pixel sums of pass 2 for the pixel gain map of one (sub-range, pattern): each pixel's
/// sample I against the level m its cell's window fit predicts for it, over every frame.
#[derive(Debug)]
struct GainSums {
    grid: Grid,
    /// Σ I·m, Σ m², Σ m³ per NIR pixel (m³: the shot-noise part of the estimate's variance)
    im: Vec<f64>,
    mm: Vec<f64>,
    mmm: Vec<f64>,
}

/// cos φ_x and cos φ_y of one (sub-range, pattern, shift) at every pixel.
type GratingPlanes = (Vec<f32>, Vec<f32>);

/// How the pixel gain map was measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PixelGainReport {
    /// pixels measured (inside some sub-range's projected field)
    pub pixels: usize,
    /// rms of gain − 1, the measurement noise taken out
    pub rms: f64,
    /// rms measurement error of one pixel's gain
    pub measurement_rms: f64,
    /// whether the map was stored (`rms` ≥ `pixel_gain_min_rms`)
    pub stored: bool,
    /// the noise model's squared term (fixed-pattern variance per DN²) before and after the
    /// stored map took out the part it explains
    pub var_per_dn2_before: f64,
    pub var_per_dn2_after: f64,
}

/// Every window fit of one (sub-range, pattern), per cell of the calibration grid.
#[derive(Debug)]
struct CellStore {
    grid: Grid,
    cells: Vec<Vec<CellObservation>>,
}

/// Where one (sub-range, pattern)'s pattern carries signal the model explains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldReport {
    /// sub-range index
    pub subrange: u8,
    /// pattern id
    pub pattern_id: u16,
    /// calibration windows whose pattern carries signal on some target
    pub signal_cells: usize,
    /// of those, windows the model explains (the projected field)
    pub field_cells: usize,
    /// calibration windows in all
    pub cells: usize,
    /// fraction of the sensor's pixels inside the field's row spans
    pub area_fraction: f64,
    /// windows of the field left out because the curves do not describe them
    /// (`max_cell_vergence_error`)
    pub undescribed_cells: usize,
}

/// How the noise model was fitted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct NoiseFitReport {
    /// the unconstrained least-squares fit (var = a + b·m + c·m²)
    pub unconstrained: [f64; 3],
    /// lowest window level seen, DN
    pub min_level_dn: f64,
    /// highest window level seen, DN
    pub max_level_dn: f64,
    /// what the unconstrained fit broke (negative variance at the darkest level seen, falling
    /// with level, …); empty when it was physical as it stood
    pub violations: Vec<String>,
}

/// What a calibration saw and fitted, for `coax calibrate --report`.
#[derive(Debug, Clone, Default)]
pub struct CalibrationReport {
    /// (mean level DN, residual variance DN²) bin medians of every calibration window
    pub noise_points: Vec<(f64, f64)>,
    /// the same over the windows the noise model was fitted to (those within twice a first
    /// fit's variance: windows across the field's edge or on a defect are left out)
    pub noise_points_fitted: Vec<(f64, f64)>,
    /// per (sub-range, pattern, zone)
    pub curves: Vec<CurveReport>,
    /// the projected field per (sub-range, pattern)
    pub fields: Vec<FieldReport>,
    /// the noise fit
    pub noise_fit: NoiseFitReport,
    /// what a user should look at: an empty or shrunken field, zones without a monotone curve,
    /// a noise fit that had to be held to physical values
    pub warnings: Vec<String>,
    /// the pixel gain map's measurement (None when no window fitted)
    pub pixel_gain: Option<PixelGainReport>,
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
    /// leave-one-out check of the curve, per target inside its vergence range: (target
    /// vergence D, vergence of a curve fitted without that target at the target's q, minus
    /// the target's, D). A curve passes through its own samples, so only a target it has not
    /// seen shows how well it interpolates between targets.
    pub held_out: Vec<(f64, f64)>,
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
    /// (subrange, pattern) → every window fit of pass 2
    cell_data: BTreeMap<(u8, u16), CellStore>,
    /// (subrange, pattern) → the pixel gain sums of pass 2
    gain_sums: BTreeMap<(u8, u16), GainSums>,
    /// (subrange, pattern, shift) → the measured cos φ_x, cos φ_y planes, and (subrange,
    /// pattern) → the flat field plane: the per-pixel model of pass 2
    gratings: BTreeMap<(u8, u16, u8), Arc<GratingPlanes>>,
    flat_planes: BTreeMap<(u8, u16), Arc<Vec<f32>>>,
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
            cell_data: BTreeMap::new(),
            gain_sums: BTreeMap::new(),
            gratings: BTreeMap::new(),
            flat_planes: BTreeMap::new(),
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
        let acc = self.flats.entry((frame.subrange, frame.pattern_id)).or_default();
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

    /// The flat field of (sub-range, pattern): the mean relative level over all its frames,
    /// smoothed over one period of each grating (`period_px`: along x, along y), which removes
    /// the pattern even from a single-shift capture, then averaged per tile.
    fn flat_field(&self, s: u8, p: u16, w: usize, h: usize, period_px: (f64, f64)) -> FlatField {
        let t = self.cfg.tile_px;
        let (tx, ty) = (w.div_ceil(t), h.div_ceil(t));
        let Some(acc) = self.flats.get(&(s, p)).filter(|a| a.frames > 0 && a.full.len() == w * h) else {
            return FlatField::uniform();
        };
        let level = period_smoothed(&acc.full, w, h, period_px);
        let mut tiles = vec![(0.0f64, 0usize); tx * ty];
        for (y, row) in level.chunks_exact(w).enumerate() {
            for (x, &v) in row.iter().enumerate() {
                let e = &mut tiles[(y / t) * tx + x / t];
                e.0 += v;
                e.1 += 1;
            }
        }
        let mut gain: Vec<f64> = tiles.iter().map(|&(sum, n)| sum / n.max(1) as f64).collect();
        let mean = gain.iter().sum::<f64>() / gain.len() as f64;
        // Tiles outside the projected field are ambient-only; keep them positive so the basis
        // stays well-posed there (those windows are outside the field anyway).
        gain.iter_mut().for_each(|g| *g = (*g / mean.max(1e-12)).max(0.05));
        FlatField { tile_px: t, tiles_x: tx, tiles_y: ty, gain }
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
                        flat_field: self.flat_field(s, p, w, h, (period(ax, bxv), period(ay, byv))),
                        // measured in `finish`, from how the windows fit (pass 2 fits them all)
                        illuminated: Illuminated::full(w, h),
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
            noise: NoiseModel { var_offset_dn2: 1.0, var_per_dn: 1.0, var_per_dn2: 0.0 },
            target_distances_m: distances,
            subranges: subranges.into_values().collect(),
            pixel_gain: None,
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
        let Some(est) = self.estimator.as_mut() else {
            return Err(DepthError::Calibration("observe_curve called before measure_patterns".into()));
        };
        let (grid, fits) = est.cell_fits(frame, self.cfg.window_px)?;
        let distance_um = (distance_m * 1e6).round() as u64;
        let store = self
            .cell_data
            .entry((frame.subrange, frame.pattern_id))
            .or_insert_with(|| CellStore { grid, cells: vec![Vec::new(); grid.cells()] });
        if store.grid != grid {
            return Err(DepthError::Calibration(format!(
                "sub-range {} pattern {}: the calibration grid changed between frames",
                frame.subrange, frame.pattern_id
            )));
        }
        for (cell, f) in fits.iter().enumerate() {
            let Some(f) = f else { continue };
            if f.saturated > 0.0 {
                continue;
            }
            // Residual variance against level: on a flat matte target the sinusoid model is
            // complete, so what is left is sensor noise.
            if f.mean > 0.0 {
                self.noise_points.push((f.mean, f.residual_var));
            }
            let sum = f.a_x + f.a_y;
            store.cells[cell].push(CellObservation {
                distance_um,
                mean: f.mean as f32,
                residual_var: f.residual_var as f32,
                sum: sum as f32,
                var_sum: f.var_sum as f32,
                q: f.q() as f32,
                contrast: if f.dc > 0.0 { (sum / f.dc) as f32 } else { f32::NAN },
                var_q: f.var_q as f32,
                dc: f.dc as f32,
            });
        }
        self.accumulate_gain(frame, grid, &fits)
    }

    /// Pass 2, per pixel: the sample against the level its cell's window model predicts, for
    /// the pixel gain map. A cell's window is centred on its block of pixels, so each pixel is
    /// compared with the one fit that sees it from the middle.
    fn accumulate_gain(
        &mut self,
        frame: &RawFrame,
        grid: Grid,
        fits: &[Option<CellFit>],
    ) -> Result<(), DepthError> {
        let Some(cal) = self.measured.clone() else { return Ok(()) };
        let (s, p, k) = (frame.subrange, frame.pattern_id, frame.pattern_shift);
        let Some(pc) = cal.pattern(s, p) else { return Ok(()) };
        let Some(shift) = pc.shifts.iter().find(|x| x.shift == k) else { return Ok(()) };
        let raw = RawMosaic::from_raw_frame(frame)?;
        let (w, h) = (raw.nir_width(), raw.nir_height());
        if grid.width != w || grid.height != h {
            return Ok(());
        }
        let flat =
            self.flat_planes.entry((s, p)).or_insert_with(|| Arc::new(pc.flat_field.plane(w, h))).clone();
        let gratings = self
            .gratings
            .entry((s, p, k))
            .or_insert_with(|| {
                Arc::new((shift.grating_x.basis_planes(w, h).0, shift.grating_y.basis_planes(w, h).0))
            })
            .clone();
        let (cx, cy) = (&gratings.0, &gratings.1);
        let sums = self.gain_sums.entry((s, p)).or_insert_with(|| GainSums {
            grid,
            im: vec![0.0; w * h],
            mm: vec![0.0; w * h],
            mmm: vec![0.0; w * h],
        });
        let (stride, cols) = (grid.stride, grid.cols());
        // one NIR row at a time, in a reused buffer: no frame-sized copy per frame
        let mut row = vec![0u16; w];
        for y in 0..h {
            raw.nir_row_into(y, &mut row);
            let cells = &fits[(y / stride) * cols..][..cols];
            for (i, f) in cells.iter().enumerate() {
                let Some(f) = f else { continue };
                if f.saturated > 0.0 || !(f.dc > 0.0) {
                    continue;
                }
                let x0 = i * stride;
                for (dx, &sample) in row[x0..((i + 1) * stride).min(w)].iter().enumerate() {
                    let at = y * w + x0 + dx;
                    // (a model level ≤ 0 adds nothing: branch-free, the loop vectorises)
                    let m = (f64::from(flat[at])
                        * (f.dc + f.a_x * f64::from(cx[at]) + f.a_y * f64::from(cy[at])))
                    .max(0.0);
                    let m2 = m * m;
                    sums.im[at] += f64::from(sample) * m;
                    sums.mm[at] += m2;
                    sums.mmm[at] += m2 * m;
                }
            }
        }
        Ok(())
    }

    /// Leave out of `in_field` the calibration windows the fitted curves do not describe: per
    /// target, the median vergence its observations read through the blend of the cell's zones'
    /// curves, against the target's; a window off by more than `max_cell_vergence_error` of the
    /// vergence plus 4 σ of that median at any target is out. Returns how many were left out.
    fn leave_out_undescribed_cells(
        &self,
        store: &CellStore,
        pat: &PatternCalibration,
        in_field: &mut [bool],
        (noise, provisional): (&NoiseModel, &NoiseModel),
        (w, h): (usize, usize),
    ) -> usize {
        let curves = ZoneCurves::new(&pat.curves);
        let grid = &store.grid;
        let mut left_out = 0;
        let mut per_target: BTreeMap<u64, Vec<(f64, f64)>> = BTreeMap::new();
        for (cell, obs) in store.cells.iter().enumerate() {
            if !in_field.get(cell).copied().unwrap_or(false) {
                continue;
            }
            let (x, y) = grid.centre(cell % grid.cols(), cell / grid.cols());
            let zones = zone_weights(x, y, w, h, pat.zones_x, pat.zones_y);
            per_target.values_mut().for_each(Vec::clear);
            for o in obs {
                let sum = f64::from(o.sum);
                // the fits ran under the provisional noise model: variances scale with the fitted one
                let m = f64::from(o.mean);
                let scale = noise.variance(m) / provisional.variance(m);
                if !(o.dc > 0.0
                    && sum > 0.0
                    && sum * sum >= self.cfg.min_snr.powi(2) * f64::from(o.var_sum) * scale)
                {
                    continue;
                }
                let b = curves.blend(f64::from(o.q), 0.0, &zones);
                if !(b.weight > 0.0) {
                    continue;
                }
                let v = b.vergence / b.weight;
                let sigma_v = (b.slope / b.weight).abs() * (f64::from(o.var_q).max(0.0) * scale).sqrt();
                per_target.entry(o.distance_um).or_default().push((v, sigma_v));
            }
            let off = per_target.iter().any(|(&d_um, reads)| {
                if reads.is_empty() {
                    return false;
                }
                let target_v = 1e6 / d_um as f64;
                let vs: Vec<f64> = reads.iter().map(|r| r.0).collect();
                let Some(v) = median(&vs) else { return false };
                let ss: Vec<f64> = reads.iter().map(|r| r.1).collect();
                // the median of n reads scatters ≈ 1.25 σ/√n
                let sigma = median(&ss).unwrap_or(0.0) * 1.25 / (reads.len() as f64).sqrt();
                (v - target_v).abs() > self.cfg.max_cell_vergence_error * target_v + 4.0 * sigma
            });
            if off {
                in_field[cell] = false;
                left_out += 1;
            }
        }
        left_out
    }

    /// The pixel gain map from the sums of pass 2, over the pixels inside some sub-range's
    /// projected field (`masks`: per (sub-range, pattern), the calibration cells in it).
    ///
    /// Per pixel, the least-squares gain r = Σ I·m / Σ m² over every frame, with measurement
    /// variance (a·Σm² + b·Σm³)/(Σm²)² from the noise model's read and shot terms (the squared
    /// term is the fixed pattern being measured). The spread of r less that variance is the
    /// pixels' true spread v; each pixel's gain is shrunk toward the mean by v / (v + its
    /// variance) (Wiener), so a poorly measured pixel is not given a noisy gain.
    fn pixel_gain(
        &self,
        masks: &BTreeMap<(u8, u16), Vec<bool>>,
        noise: &NoiseModel,
        w: usize,
        h: usize,
    ) -> Option<(PixelGain, PixelGainReport)> {
        let n = w * h;
        let (mut im, mut mm, mut mmm) = (vec![0.0f64; n], vec![0.0f64; n], vec![0.0f64; n]);
        for (key, sums) in &self.gain_sums {
            let Some(mask) = masks.get(key) else { continue };
            let (stride, cols) = (sums.grid.stride, sums.grid.cols());
            if sums.im.len() != n {
                continue;
            }
            for at in 0..n {
                let (x, y) = (at % w, at / w);
                if mask.get((y / stride) * cols + x / stride).copied().unwrap_or(false) {
                    im[at] += sums.im[at];
                    mm[at] += sums.mm[at];
                    mmm[at] += sums.mmm[at];
                }
            }
        }
        let mut ratio = vec![f64::NAN; n];
        let mut var = vec![0.0f64; n];
        let (mut sum, mut count) = (0.0f64, 0usize);
        for at in 0..n {
            if mm[at] > 0.0 {
                ratio[at] = im[at] / mm[at];
                var[at] = (noise.var_offset_dn2.max(0.0) * mm[at] + noise.var_per_dn.max(0.0) * mmm[at])
                    / (mm[at] * mm[at]);
                sum += ratio[at];
                count += 1;
            }
        }
        if count < 2 {
            return None;
        }
        let mean = sum / count as f64;
        let (mut spread, mut measurement) = (0.0f64, 0.0f64);
        for at in 0..n {
            if ratio[at].is_finite() {
                spread += (ratio[at] - mean).powi(2);
                measurement += var[at];
            }
        }
        let (spread, measurement) = (spread / (count - 1) as f64, measurement / count as f64);
        let v = (spread - measurement).max(0.0);
        let max = f64::from(PixelGain::MAX_DEVIATION);
        let gain: Vec<f32> = (0..n)
            .map(|at| {
                if ratio[at].is_finite() {
                    let k = if v > 0.0 { v / (v + var[at]) } else { 0.0 };
                    (1.0 + ((ratio[at] / mean - 1.0) * k).clamp(-max, max)) as f32
                } else {
                    1.0
                }
            })
            .collect();
        let report = PixelGainReport {
            pixels: count,
            rms: v.sqrt(),
            measurement_rms: measurement.sqrt(),
            stored: false,
            var_per_dn2_before: noise.var_per_dn2,
            var_per_dn2_after: noise.var_per_dn2,
        };
        let map = PixelGain { width: w, height: h, rms: v.sqrt(), measurement_rms: measurement.sqrt(), gain };
        Some((map, report))
    }

    /// The projected field of one (sub-range, pattern) from its window fits under the fitted
    /// `noise` model: per calibration cell, whether it is in the field, and the report.
    ///
    /// A window is in the field when (1) on some target its modulation A_x + A_y stands
    /// `field_min_snr` σ above zero — outside the field only ambient light falls and the fitted
    /// modulation is noise, whatever the vignetting or projector fall-off inside it — and (2)
    /// its residual variance, median over the targets, is within `field_max_residual_ratio` of
    /// the noise model: a window across the field's (defocus-blurred) edge holds two DC levels
    /// the flat field cannot describe, and its residual is far above the noise. Neither test is
    /// a fraction of the image's level, so the field survives vignetting, a projector whose
    /// light falls off toward the corners, and a single-shift capture.
    fn field(
        &self,
        key: (u8, u16),
        noise: &NoiseModel,
        provisional: &NoiseModel,
    ) -> (Vec<bool>, FieldReport) {
        let mut report = FieldReport {
            subrange: key.0,
            pattern_id: key.1,
            signal_cells: 0,
            field_cells: 0,
            cells: 0,
            area_fraction: 0.0,
            undescribed_cells: 0,
        };
        let Some(store) = self.cell_data.get(&key) else {
            return (Vec::new(), report);
        };
        report.cells = store.cells.len();
        let mut in_field = vec![false; store.cells.len()];
        let mut ratios = Vec::new();
        for (obs, keep) in store.cells.iter().zip(in_field.iter_mut()) {
            // The fits ran under the provisional model; σ of A_x + A_y scales with the noise
            // variance of the window's level.
            let snr = obs
                .iter()
                .map(|o| {
                    let m = f64::from(o.mean);
                    let var = f64::from(o.var_sum) * noise.variance(m) / provisional.variance(m);
                    f64::from(o.sum) / var.max(1e-12).sqrt()
                })
                .fold(f64::NEG_INFINITY, f64::max);
            if !(snr >= self.cfg.field_min_snr) {
                continue;
            }
            report.signal_cells += 1;
            ratios.clear();
            ratios.extend(obs.iter().map(|o| f64::from(o.residual_var) / noise.variance(f64::from(o.mean))));
            if median(&ratios).is_some_and(|r| r <= self.cfg.field_max_residual_ratio) {
                *keep = true;
                report.field_cells += 1;
            }
        }
        (in_field, report)
    }

    /// Fit the noise model and the curves; refuse when they cannot be supported.
    pub fn finish(self) -> Result<Calibration, DepthError> {
        self.finish_with_report().map(|(c, _)| c)
    }

    /// [`CalibrationBuilder::finish`], also returning the samples and fits for a report.
    pub fn finish_with_report(self) -> Result<(Calibration, CalibrationReport), DepthError> {
        let mut report = CalibrationReport::default();
        let Some(cal) = self.measured.clone() else {
            return Err(DepthError::Calibration("finish called before measure_patterns".into()));
        };
        let mut cal = Arc::unwrap_or_clone(cal);
        let provisional = cal.noise;
        let NoiseFit { model: noise, report: noise_fit, fitted } = fit_noise(&self.noise_points)?;
        report.noise_points_fitted = noise_bins(&fitted);
        cal.noise = noise;
        for v in &noise_fit.violations {
            report.warnings.push(format!("noise model held to physical values: {v}"));
        }
        report.noise_fit = noise_fit;
        let (zx, zy) = (self.cfg.zones_x, self.cfg.zones_y);
        let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
        let mut problems = Vec::new();
        let mut field_masks = BTreeMap::new();
        for sub in &mut cal.subranges {
            for pat in &mut sub.patterns {
                let key = (sub.subrange, pat.pattern_id);
                let (in_field, field) = self.field(key, &cal.noise, &provisional);
                field_masks.insert(key, in_field.clone());
                let zone_data = match self.cell_data.get(&key) {
                    Some(store) => {
                        pat.illuminated = illuminated_from_cells(&store.grid, &in_field, w, h);
                        zone_samples(store, &in_field, zx, zy, w, h)
                    }
                    None => BTreeMap::new(),
                };
                let field = FieldReport { area_fraction: pat.illuminated.area_fraction(w, h), ..field };
                if field.field_cells == 0 {
                    report.warnings.push(format!(
                        "sub-range {} pattern {}: the projected field is empty ({} of {} calibration windows carry the pattern, none of them fits the model within {}× the noise) — every cell of this sub-range will be rejected as outside the field",
                        sub.subrange, pat.pattern_id, field.signal_cells, field.cells, self.cfg.field_max_residual_ratio
                    ));
                } else if field.area_fraction < 0.5
                    || (field.field_cells as f64) < 0.8 * field.signal_cells as f64
                {
                    report.warnings.push(format!(
                        "sub-range {} pattern {}: the projected field is shrunken: {:.0} % of the sensor; {} of the {} windows that carry the pattern fit the model within {}× the noise",
                        sub.subrange, pat.pattern_id, 100.0 * field.area_fraction, field.field_cells, field.signal_cells, self.cfg.field_max_residual_ratio
                    ));
                }
                report.fields.push(field);
                let mut per_zone: Vec<Vec<Sample>> = vec![Vec::new(); zx * zy];
                for (&d_um, zones) in &zone_data {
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
                    let mut seen: Vec<(f64, f64, f64)> = zone_data
                        .iter()
                        .filter_map(|(d_um, zs)| {
                            let q = median(&zs[z].q)?;
                            let sq = median(&zs[z].var_q).unwrap_or(f64::NAN).max(0.0).sqrt();
                            Some((1.0 / (*d_um as f64 * 1e-6), q, sq))
                        })
                        .collect();
                    seen.sort_by(|a, b| a.0.total_cmp(&b.0));
                    let fit = |samples: &[Sample]| {
                        Curve::fit(
                            samples,
                            self.cfg.min_monotone_points,
                            self.cfg.min_q_span,
                            self.cfg.monotone_tolerance,
                            self.cfg.q_margin,
                            self.cfg.min_relative_slope,
                        )
                    };
                    let mut held_out = Vec::new();
                    match fit(samples) {
                        Ok(c) => {
                            let (a, b) = c.vergence_interval();
                            vmin = vmin.min(a);
                            vmax = vmax.max(b);
                            for (i, t) in samples.iter().enumerate() {
                                if t.vergence_dpt < a.min(b) || t.vergence_dpt > a.max(b) {
                                    continue;
                                }
                                let rest: Vec<Sample> = samples
                                    .iter()
                                    .enumerate()
                                    .filter(|(j, _)| *j != i)
                                    .map(|(_, s)| *s)
                                    .collect();
                                if let Some((v, _, _)) = fit(&rest).ok().and_then(|c2| c2.eval(t.q)) {
                                    held_out.push((t.vergence_dpt, v - t.vergence_dpt));
                                }
                            }
                            held_out.sort_by(|x, y| x.0.total_cmp(&y.0));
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
                        held_out,
                    });
                }
                // Zones the projected field does not reach have no samples: they are not
                // counted against the curves (cells there are rejected as outside the field).
                let lit_zones: Vec<usize> =
                    (0..zx * zy).filter(|&z| zone_has_samples(&zone_data, z)).collect();
                if lit_zones.is_empty() {
                    problems.push(if field.signal_cells == 0 {
                        format!(
                            "sub-range {} pattern {}: the projected field is empty: in none of the {} calibration windows does the pattern stand {} σ above the noise on any target (projector off, or targets outside the sub-range?)",
                            sub.subrange, pat.pattern_id, field.cells, self.cfg.field_min_snr
                        )
                    } else {
                        format!(
                            "sub-range {} pattern {}: the projected field is empty: the pattern model (two gratings at the measured frequencies and phases) explains none of the {} windows that carry the pattern (residual variance above {}× the noise model in all of them) — the pattern is not two gratings the NIR grid resolves (it aliases, or is not sinusoidal), or the targets are not flat",
                            sub.subrange, pat.pattern_id, field.signal_cells, self.cfg.field_max_residual_ratio
                        )
                    });
                    continue;
                }
                let failed: Vec<String> = lit_zones
                    .iter()
                    .filter(|&&z| pat.curves[z].is_none())
                    .map(|&z| format!("({},{})", z % zx, z / zx))
                    .collect();
                if !failed.is_empty() {
                    report.warnings.push(format!(
                        "sub-range {} pattern {}: {} of {} zones in the field have no monotone curve (zones {}); cells there take the neighbouring zones' curves",
                        sub.subrange,
                        pat.pattern_id,
                        failed.len(),
                        lit_zones.len(),
                        failed.join(" ")
                    ));
                }
                let needed = (self.cfg.min_zone_fraction * lit_zones.len() as f64).ceil() as usize;
                if ok < needed {
                    problems.push(format!(
                        "sub-range {} pattern {}: q is monotone over ≥ {} distances with a span ≥ {} in only {ok} of the {} field zones the projected field reaches (need {needed}; longest monotone run {longest} of {} distances) — the pattern frequency does not suit this sub-range's astigmatic interval (π·D·ΔA·f must stay below ≈3.8), or the captures are too sparse",
                        sub.subrange,
                        pat.pattern_id,
                        self.cfg.min_monotone_points,
                        self.cfg.min_q_span,
                        lit_zones.len(),
                        cal.target_distances_m.len()
                    ));
                    continue;
                }
                pat.depth_range_m = (1.0 / vmax, 1.0 / vmin);
                if let Some(store) = self.cell_data.get(&key)
                    && self.cfg.max_cell_vergence_error > 0.0
                {
                    let mut in_field = field_masks.get(&key).cloned().unwrap_or_default();
                    let left_out = self.leave_out_undescribed_cells(
                        store,
                        pat,
                        &mut in_field,
                        (&cal.noise, &provisional),
                        (w, h),
                    );
                    if left_out > 0 {
                        pat.illuminated = illuminated_from_cells(&store.grid, &in_field, w, h);
                        report.warnings.push(format!(
                            "sub-range {} pattern {}: {left_out} calibration windows read a target's depth more than {:.1} % off through the curves; left out of the projected field",
                            sub.subrange,
                            pat.pattern_id,
                            100.0 * self.cfg.max_cell_vergence_error
                        ));
                    }
                    if let Some(f) =
                        report.fields.iter_mut().rev().find(|f| (f.subrange, f.pattern_id) == key)
                    {
                        f.undescribed_cells = left_out;
                        f.area_fraction = pat.illuminated.area_fraction(w, h);
                    }
                    field_masks.insert(key, in_field);
                }
                // q = (A_x − A_y)/(A_x + A_y) grows toward the x grating's focus; V(q) increasing
                // means the x grating focuses nearer (extraordinary), so y is ordinary.
                pat.ordinary_grating = if dir_sum > 0.0 { "y".into() } else { "x".into() };
            }
        }
        if !problems.is_empty() {
            return Err(DepthError::Calibration(problems.join("; ")));
        }
        if let Some((map, mut gain_report)) = self.pixel_gain(&field_masks, &cal.noise, w, h) {
            let v = gain_report.rms * gain_report.rms;
            if gain_report.rms > 0.0 && gain_report.rms >= self.cfg.pixel_gain_min_rms {
                // The noise model's squared term is the fixed-pattern variance the windows saw;
                // the map takes out what it explains, less what its own error leaves behind.
                let left =
                    v * gain_report.measurement_rms.powi(2) / (v + gain_report.measurement_rms.powi(2));
                cal.noise.var_per_dn2 = (cal.noise.var_per_dn2 - v + left).max(0.0);
                gain_report.stored = true;
                gain_report.var_per_dn2_after = cal.noise.var_per_dn2;
                cal.pixel_gain = Some(map);
            }
            report.pixel_gain = Some(gain_report);
        }
        report.noise_points = noise_bins(&self.noise_points);
        Ok((cal, report))
    }
}

/// Per target distance (µm) and field zone, the q, contrast and σ_q² of the calibration
/// windows in the projected field (a zone's sample is the cell at its centre's position).
fn zone_samples(
    store: &CellStore,
    in_field: &[bool],
    zx: usize,
    zy: usize,
    w: usize,
    h: usize,
) -> BTreeMap<u64, Vec<ZoneSamples>> {
    let grid = &store.grid;
    let mut out: BTreeMap<u64, Vec<ZoneSamples>> = BTreeMap::new();
    for (cell, obs) in store.cells.iter().enumerate() {
        if !in_field.get(cell).copied().unwrap_or(false) {
            continue;
        }
        let (x, y) = grid.centre(cell % grid.cols(), cell / grid.cols());
        let z = ((y / h as f64 * zy as f64) as usize).min(zy - 1) * zx
            + ((x / w as f64 * zx as f64) as usize).min(zx - 1);
        for o in obs {
            if !(o.dc > 0.0 && o.sum.abs() > 0.0) {
                continue;
            }
            let zones = out.entry(o.distance_um).or_insert_with(|| vec![ZoneSamples::default(); zx * zy]);
            zones[z].q.push(f64::from(o.q));
            zones[z].contrast.push(f64::from(o.contrast));
            zones[z].var_q.push(f64::from(o.var_q));
        }
    }
    out
}

fn zone_has_samples(zone_data: &BTreeMap<u64, Vec<ZoneSamples>>, z: usize) -> bool {
    zone_data.values().any(|zones| zones.get(z).is_some_and(|s| !s.q.is_empty()))
}

/// The field's extent per row: the union of the windows of the cells in the field, as the span
/// from its first to its last column (a window inside the span of every row it covers is then
/// inside windows that fitted the model).
fn illuminated_from_cells(grid: &Grid, in_field: &[bool], w: usize, h: usize) -> Illuminated {
    let mut spans: Vec<(u32, u32)> = vec![(u32::MAX, 0); h];
    for j in 0..grid.rows() {
        for i in 0..grid.cols() {
            if !in_field.get(j * grid.cols() + i).copied().unwrap_or(false) {
                continue;
            }
            let (x0, y0) = (grid.x0(i), grid.y0(j));
            let (x1, y1) = ((x0 + grid.window).min(w), (y0 + grid.window).min(h));
            for span in &mut spans[y0..y1] {
                span.0 = span.0.min(x0 as u32);
                span.1 = span.1.max(x1 as u32);
            }
        }
    }
    Illuminated { row_spans: spans.into_iter().map(|(a, b)| if a < b { (a, b) } else { (0, 0) }).collect() }
}

/// Period of a grating of frequency (α, β) cycles/pixel, pixels (the widest the search allows
/// when no grating was found).
fn period(alpha_cpp: f64, beta_cpp: f64) -> f64 {
    let f = alpha_cpp.hypot(beta_cpp);
    if f > 0.0 && f.is_finite() { 1.0 / f } else { 1.0 }
}

/// `plane` averaged over a box of one period along x and one along y (`period_px`), each
/// fractional (the ends weighted by the part of a pixel they cover) so that a grating of that
/// period averages out whatever its phase; the box shrinks at the image border.
fn period_smoothed(plane: &[f32], w: usize, h: usize, period_px: (f64, f64)) -> Vec<f64> {
    fn box_line(line: &[f64], out: &mut [f64], half: f64, prefix: &mut Vec<f64>) {
        let n = line.len();
        prefix.clear();
        prefix.push(0.0);
        for &v in line {
            let last = prefix[prefix.len() - 1];
            prefix.push(last + v);
        }
        // ∫ of the piecewise-constant line from 0 to t (sample j covers [j, j + 1))
        let integral = |t: f64| {
            let t = t.clamp(0.0, n as f64);
            let k = (t.floor() as usize).min(n);
            prefix[k] + if k < n { (t - k as f64) * line[k] } else { 0.0 }
        };
        for (i, o) in out.iter_mut().enumerate() {
            let c = i as f64 + 0.5;
            let (a, b) = ((c - half).max(0.0), (c + half).min(n as f64));
            *o = (integral(b) - integral(a)) / (b - a).max(1e-12);
        }
    }
    let (hx, hy) = (0.5 * period_px.0.clamp(1.0, w as f64), 0.5 * period_px.1.clamp(1.0, h as f64));
    let mut rows: Vec<f64> = vec![0.0; w * h];
    let mut prefix = Vec::with_capacity(w.max(h) + 1);
    let mut line = vec![0.0; w.max(h)];
    for (src, dst) in plane.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
        line[..w].iter_mut().zip(src).for_each(|(l, &v)| *l = f64::from(v));
        box_line(&line[..w], dst, hx, &mut prefix);
    }
    let mut out = vec![0.0; w * h];
    let mut col_out = vec![0.0; h];
    for x in 0..w {
        for y in 0..h {
            line[y] = rows[y * w + x];
        }
        box_line(&line[..h], &mut col_out, hy, &mut prefix);
        for y in 0..h {
            out[y * w + x] = col_out[y];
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

/// var = a + b·mean + c·mean² over level bins: read noise and quantisation (a, less b × the
/// black level, which the calibration does not know), shot noise (b, the conversion gain) and
/// the pixels' fixed response non-uniformity (c: a gain error of rms p adds (p·signal)²; on a
/// flat target a window's residual holds it like noise, and a window's depth error does too).
/// Windows that straddle the edge of the projected field or of the target hold structure the
/// model does not explain; they are removed by fitting first to each bin's lower quartile, then
/// refitting to bin medians of the windows within 2× of that first model (pure-noise residual
/// variances scatter by only a few %).
///
/// The fit is held to physical values (finding 3 of issue 13): b ≥ 0 and c ≥ 0 (variance
/// cannot fall as the signal grows), and at the darkest level seen the variance is at least the
/// quantisation noise of 1/12 DN² (a variance below it there would mean a negative read noise).
/// The unconstrained fit and what it broke are reported.
/// The noise model, how it was fitted, and the (level, residual variance) windows it was fitted to.
struct NoiseFit {
    model: NoiseModel,
    report: NoiseFitReport,
    fitted: Vec<(f64, f64)>,
}

fn fit_noise(points: &[(f64, f64)]) -> Result<NoiseFit, DepthError> {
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
        points.iter().copied().filter(|&(m, v)| v <= 2.0 * first.0.variance(m)).collect();
    Ok(match fit_binned(&kept, 0.5) {
        Some((model, report)) => NoiseFit { model, report, fitted: kept },
        None => NoiseFit { model: first.0, report: first.1, fitted: points.to_vec() },
    })
}

/// Variance at least this at the darkest level seen: the quantisation noise of one DN step.
const MIN_VARIANCE_DN2: f64 = 1.0 / 12.0;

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

/// The constrained noise fit to the bins' `q`-quantile of the residual variance, weighted by
/// the windows per bin.
fn fit_binned(points: &[(f64, f64)], q: f64) -> Option<(NoiseModel, NoiseFitReport)> {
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
    let x_min = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let x_max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (model, report) = constrained_quadratic(&xs, &ys, &ws);
    Some((model, NoiseFitReport { min_level_dn: x_min, max_level_dn: x_max, ..report }))
}

/// Weighted least squares of y = v0 + b·(x − x0) + c·(x − x0)² (x0 the smallest x) with
/// v0 ≥ 1/12, b ≥ 0, c ≥ 0: every combination of the bounds held active, the feasible fit with
/// the least weighted squared error (three unknowns: eight small solves). Centred on x0, the
/// constraints are boxes and the model's slope is b + 2c·(x − x0) ≥ 0 over the data.
fn constrained_quadratic(xs: &[f64], ys: &[f64], ws: &[f64]) -> (NoiseModel, NoiseFitReport) {
    let x0 = xs.iter().copied().fold(f64::INFINITY, f64::min);
    // scale x so that the normal equations stay well conditioned
    let scale = xs.iter().map(|x| (x - x0).abs()).fold(0.0, f64::max).max(1.0);
    let t: Vec<f64> = xs.iter().map(|x| (x - x0) / scale).collect();
    let lower = [MIN_VARIANCE_DN2, 0.0, 0.0];
    let sse = |p: &[f64; 3]| -> f64 {
        t.iter().zip(ys).zip(ws).map(|((t, y), w)| w * (y - (p[0] + p[1] * t + p[2] * t * t)).powi(2)).sum()
    };
    let mut best: Option<([f64; 3], f64)> = None;
    let mut unconstrained = None;
    for active in 0u8..8 {
        // parameters held at their bound where `active` has their bit; the rest fitted
        let free: Vec<usize> = (0..3).filter(|k| active & (1 << k) == 0).collect();
        if free.len() > t.len() {
            continue;
        }
        let mut p = [0.0; 3];
        for k in 0..3 {
            if active & (1 << k) != 0 {
                p[k] = lower[k];
            }
        }
        let basis = |k: usize, t: f64| t.powi(k as i32);
        let n = free.len();
        let mut a = [[0.0f64; 3]; 3];
        let mut rhs = [0.0f64; 3];
        for ((&ti, &yi), &wi) in t.iter().zip(ys).zip(ws) {
            let fixed: f64 = (0..3).filter(|k| active & (1 << k) != 0).map(|k| p[k] * basis(k, ti)).sum();
            for (r, &kr) in free.iter().enumerate() {
                rhs[r] += wi * basis(kr, ti) * (yi - fixed);
                for (c, &kc) in free.iter().enumerate() {
                    a[r][c] += wi * basis(kr, ti) * basis(kc, ti);
                }
            }
        }
        let Some(sol) = solve_small(a, rhs, n) else { continue };
        for (r, &k) in free.iter().enumerate() {
            p[k] = sol[r];
        }
        if active == 0 {
            unconstrained = Some(p);
        }
        if p.iter().zip(&lower).all(|(v, lo)| *v >= *lo - 1e-12) {
            let e = sse(&p);
            if best.is_none_or(|(_, b)| e < b) {
                best = Some((p, e));
            }
        }
    }
    // (all bounds active is always feasible, so `best` is set)
    let p = best.map_or(lower, |(p, _)| p);
    // back to var = a + b·m + c·m²
    let (v0, b, c) = (p[0], p[1] / scale, p[2] / (scale * scale));
    let model = NoiseModel {
        var_offset_dn2: v0 - b * x0 + c * x0 * x0,
        var_per_dn: b - 2.0 * c * x0,
        var_per_dn2: c,
    };
    let mut violations = Vec::new();
    let raw = unconstrained.map(|u| {
        let (v0, b, c) = (u[0], u[1] / scale, u[2] / (scale * scale));
        if v0 < MIN_VARIANCE_DN2 {
            violations.push(format!(
                "the least-squares fit gives a variance of {v0:.2} DN² at the darkest level seen ({x0:.0} DN), below the quantisation noise (negative read variance)"
            ));
        }
        if b < 0.0 {
            violations.push(format!("the least-squares fit's variance falls with the level at {x0:.0} DN ({b:.4} DN²/DN)"));
        }
        if c < 0.0 {
            violations.push(format!("the least-squares fit has a negative square term ({c:.3e} DN²/DN²)"));
        }
        [v0 - b * x0 + c * x0 * x0, b - 2.0 * c * x0, c]
    });
    (
        model,
        NoiseFitReport {
            unconstrained: raw.unwrap_or([f64::NAN; 3]),
            violations,
            ..NoiseFitReport::default()
        },
    )
}

/// Solve the leading `n × n` block of `a·x = b` by Gaussian elimination with partial pivoting;
/// `None` when singular.
fn solve_small(mut a: [[f64; 3]; 3], mut b: [f64; 3], n: usize) -> Option<[f64; 3]> {
    if n == 0 {
        return Some([0.0; 3]);
    }
    for col in 0..n {
        let pivot = (col..n).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if !(a[pivot][col].abs() > 1e-12) {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for r in col + 1..n {
            let f = a[r][col] / a[col][col];
            let pivot_row = a[col];
            for (x, p) in a[r][col..n].iter_mut().zip(&pivot_row[col..n]) {
                *x -= f * p;
            }
            b[r] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for r in (0..n).rev() {
        let s: f64 = (r + 1..n).map(|c| a[r][c] * x[c]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn levels() -> Vec<f64> {
        (0..24).map(|k| 100.0 + 80.0 * f64::from(k)).collect()
    }

    #[test]
    fn noise_fit_recovers_read_shot_and_prnu_terms() {
        // read 4 DN rms, black 64 DN, gain 0.4 DN/e⁻, PRNU 2 % of the signal above black
        let truth = |m: f64| 16.0 + 0.4 * (m - 64.0) + (0.02 * (m - 64.0)).powi(2);
        let xs = levels();
        let ys: Vec<f64> = xs.iter().map(|&m| truth(m)).collect();
        let (model, report) = constrained_quadratic(&xs, &ys, &vec![1.0; xs.len()]);
        assert!(report.violations.is_empty(), "{:?}", report.violations);
        for &m in &xs {
            assert!(
                (model.variance(m) - truth(m)).abs() < 1e-6 * truth(m),
                "{m}: {} vs {}",
                model.variance(m),
                truth(m)
            );
        }
        assert!((model.var_per_dn2 - 4e-4).abs() < 1e-9);
    }

    #[test]
    fn unphysical_noise_fit_is_held_and_reported() {
        // residuals that fall below zero toward the darkest level (finding 3: −30.5 DN²)
        let xs = levels();
        let ys: Vec<f64> = xs.iter().map(|&m| -60.0 + 0.4 * m).collect();
        let (model, report) = constrained_quadratic(&xs, &ys, &vec![1.0; xs.len()]);
        assert!(
            report.violations.iter().any(|v| v.contains("negative read variance")),
            "{:?}",
            report.violations
        );
        assert!((report.unconstrained[0] + 60.0).abs() < 1e-6, "{:?}", report.unconstrained);
        let darkest = xs[0];
        assert!(model.variance(darkest) >= MIN_VARIANCE_DN2 - 1e-12);
        assert!(model.var_per_dn >= 0.0 && model.var_per_dn2 >= 0.0, "{model:?}");
        // the held fit still follows the data where the data is physical
        let m = xs[xs.len() - 1];
        assert!((model.variance(m) - (-60.0 + 0.4 * m)).abs() < 0.1 * (-60.0 + 0.4 * m), "{model:?}");
        // a variance falling with the level is refused too
        let falling: Vec<f64> = xs.iter().map(|&m| 500.0 - 0.1 * m).collect();
        let (model, report) = constrained_quadratic(&xs, &falling, &vec![1.0; xs.len()]);
        assert!(!report.violations.is_empty());
        assert!(model.variance(xs[xs.len() - 1]) >= model.variance(xs[0]) - 1e-9, "{model:?}");
    }

    #[test]
    fn period_smoothing_removes_a_grating_of_any_phase() {
        let (w, h) = (200, 60);
        let (px, py) = (23.7, 19.3);
        for phase in [0.0, 1.0, 2.5] {
            let plane: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                    let v = 1000.0
                        + 400.0 * (std::f64::consts::TAU * x / px + phase).cos()
                        + 300.0 * (std::f64::consts::TAU * y / py - phase).cos();
                    v as f32
                })
                .collect();
            let s = period_smoothed(&plane, w, h, (px, py));
            // away from the borders, where the box is whole, the gratings average to < 1 %
            for y in 12..h - 12 {
                for x in 14..w - 14 {
                    let v = s[y * w + x];
                    assert!((v - 1000.0).abs() < 10.0, "({x}, {y}) phase {phase}: {v}");
                }
            }
        }
    }

    #[test]
    fn field_spans_are_the_union_of_the_windows_in_the_field() {
        let (w, h) = (64, 48);
        let grid = Grid::new(w, h, 16, 8);
        let mut in_field = vec![false; grid.cells()];
        // two cells in one grid row, one in the next
        let (c, r) = (grid.cols(), 2);
        in_field[r * c + 2] = true;
        in_field[r * c + 4] = true;
        in_field[(r + 1) * c + 3] = true;
        let ill = illuminated_from_cells(&grid, &in_field, w, h);
        let (x_a, x_b, x_m) = (grid.x0(2), grid.x0(4), grid.x0(3));
        let (y0, y1) = (grid.y0(r), grid.y0(r + 1));
        for (y, &(a, b)) in ill.row_spans.iter().enumerate() {
            let in_r = y >= y0 && y < y0 + 16;
            let in_r1 = y >= y1 && y < y1 + 16;
            let expect = match (in_r, in_r1) {
                (false, false) => (0, 0),
                (true, false) => (x_a, x_b + 16),
                (false, true) => (x_m, x_m + 16),
                (true, true) => (x_a.min(x_m), (x_b + 16).max(x_m + 16)),
            };
            assert_eq!((a as usize, b as usize), expect, "row {y}");
        }
        assert!(ill.contains_window(x_a, y0, 16));
        assert!(!ill.contains_window(x_a, y0.saturating_sub(1), 16));
    }
}
