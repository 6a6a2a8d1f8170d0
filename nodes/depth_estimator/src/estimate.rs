//! Per-frame depth: windowed known-phase least squares of the two gratings, the bounded contrast
//! measure q, the calibrated curve per field zone, σ from the noise model, and rejection rules
//! that answer "no depth" (NaN) rather than guess.
//!
//! For each output cell the model over its window is I = c + A_x·cos φ_x + A_y·cos φ_y (known
//! phase; or with sin terms too, `FitBasis::Quadrature`), solved from box sums with a Gram matrix
//! inverse precomputed from the calibrated phase maps.

use crate::calib::{Calibration, NoiseModel, PatternCalibration, zone_weights};
use crate::error::DepthError;
use crate::linalg::{idx, invert_sym3, invert_symmetric, packed_len};
use crate::mosaic::RawMosaic;
use crate::window::{Grid, Precision, box_sums};
use coax_msgs::coax_msgs::RawFrame;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;

/// Which functions the windowed fit uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitBasis {
    /// 1, cos φ_x, cos φ_y: three unknowns, the lowest variance when the phase map is right
    KnownPhase,
    /// 1, cos/sin φ_x, cos/sin φ_y: five unknowns, amplitude = projection on the measured phase
    /// plus tolerance to phase-map error (at 5/3 the variance)
    Quadrature,
    /// 1, cos φ_x, cos φ_y plus a linear gradient in x and y: absorbs smooth albedo and
    /// illumination slopes across the window (tilted or shaded surfaces), at a variance cost
    /// that is large when the window is shorter than a pattern period
    KnownPhaseGradient,
    /// per window, the known-phase fit, or the gradient fit when its gradient terms are
    /// significant (χ² test on the residual drop, `gradient_chi2`): shading no longer leaks
    /// into the amplitudes, and windows without shading keep the lower variance
    Auto,
}

/// Estimator knobs (documented defaults: window 16, stride 4, known phase, f32).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// window side, NIR pixels (4..=128); raised to `min_window_periods` pattern periods
    pub window_px: usize,
    /// the window spans at least this many periods of the pattern's longer grating: shorter
    /// windows make the DC and cosine terms nearly collinear, and then any model error (shading,
    /// blur) leaks into the amplitudes far beyond the noise the σ model predicts. 0 = off.
    pub min_window_periods: f64,
    /// output stride, NIR pixels (1 = every pixel; the map is filled per stride block)
    pub stride_px: usize,
    /// fit basis
    pub basis: FitBasis,
    /// accumulator precision
    pub precision: Precision,
    /// reject when (A_x + A_y) is below this many standard deviations
    pub min_snr: f64,
    /// reject when the fit residual exceeds this multiple of the expected noise variance
    /// (an edge or texture inside the window)
    pub max_residual_ratio: f64,
    /// reject when more than this fraction of the window is saturated
    pub max_saturated_fraction: f64,
    /// accepted range of measured / calibrated modulation at the inferred depth (catches
    /// out-of-range surfaces whose q happens to fall inside the calibrated interval)
    pub contrast_ratio_min: f64,
    /// see `contrast_ratio_min`
    pub contrast_ratio_max: f64,
    /// reject when σ_z / z exceeds this (depth too poorly determined to be useful)
    pub max_relative_sigma: f64,
    /// q must lie this many σ_q inside the calibrated interval (0 = anywhere inside)
    pub interval_sigma: f64,
    /// `FitBasis::Auto`: use the gradient fit when the residual drops by more than this many
    /// noise variances (χ² with 2 degrees of freedom: 13.8 ≈ 0.1 % false alarms)
    pub gradient_chi2: f64,
    /// multi-shot mode: window over which per-pixel amplitudes are pooled, pixels
    pub multishot_window_px: usize,
    /// frames whose lens power differs from the calibrated power of their sub-range by more
    /// than this are refused, diopters (a 0.01 D error is 10 mm at 1 m, 40 mm at 2 m)
    pub lens_power_tolerance_dpt: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            window_px: 16,
            min_window_periods: 1.0,
            stride_px: 4,
            basis: FitBasis::Auto,
            precision: Precision::F32,
            min_snr: 8.0,
            max_residual_ratio: 2.0,
            max_saturated_fraction: 0.0,
            contrast_ratio_min: 0.6,
            contrast_ratio_max: 1.5,
            max_relative_sigma: 0.03,
            interval_sigma: 2.0,
            gradient_chi2: 13.8,
            multishot_window_px: 8,
            lens_power_tolerance_dpt: 0.01,
        }
    }
}

impl EstimatorConfig {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), DepthError> {
        let bad = |field, value: String, reason| Err(DepthError::Config { field, value, reason });
        if !(4..=128).contains(&self.window_px) {
            return bad("window_px", self.window_px.to_string(), "must be 4..=128");
        }
        if !(1..=64).contains(&self.stride_px) {
            return bad("stride_px", self.stride_px.to_string(), "must be 1..=64");
        }
        if !(self.min_snr >= 0.0) {
            return bad("min_snr", self.min_snr.to_string(), "must be ≥ 0");
        }
        if !(self.max_residual_ratio > 0.0) {
            return bad("max_residual_ratio", self.max_residual_ratio.to_string(), "must be > 0");
        }
        if !(0.0..=1.0).contains(&self.max_saturated_fraction) {
            return bad("max_saturated_fraction", self.max_saturated_fraction.to_string(), "must be 0..=1");
        }
        if !(self.contrast_ratio_min >= 0.0 && self.contrast_ratio_max > self.contrast_ratio_min) {
            return bad("contrast_ratio_min", self.contrast_ratio_min.to_string(), "need 0 ≤ min < max");
        }
        if !(1..=64).contains(&self.multishot_window_px) {
            return bad("multishot_window_px", self.multishot_window_px.to_string(), "must be 1..=64");
        }
        if !(self.lens_power_tolerance_dpt >= 0.0) {
            return bad("lens_power_tolerance_dpt", self.lens_power_tolerance_dpt.to_string(), "must be ≥ 0");
        }
        if !(self.interval_sigma >= 0.0) {
            return bad("interval_sigma", self.interval_sigma.to_string(), "must be ≥ 0");
        }
        if !(self.max_relative_sigma > 0.0) {
            return bad("max_relative_sigma", self.max_relative_sigma.to_string(), "must be > 0");
        }
        Ok(())
    }
}

/// Raw fit of one cell (before the curve): what calibration aggregates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellFit {
    /// mean level (DC term), DN
    pub dc: f64,
    /// amplitude of the x grating, DN (signed)
    pub a_x: f64,
    /// amplitude of the y grating, DN (signed)
    pub a_y: f64,
    /// variance of a_x + a_y from the noise model, DN²
    pub var_sum: f64,
    /// variance of q from the noise model
    pub var_q: f64,
    /// residual variance / expected noise variance
    pub residual_ratio: f64,
    /// fraction of saturated samples
    pub saturated: f64,
    /// mean sample value, DN
    pub mean: f64,
    /// residual sum of squares per degree of freedom, DN²
    pub residual_var: f64,
}

impl CellFit {
    /// q = (A_x − A_y)/(A_x + A_y)
    pub fn q(&self) -> f64 {
        (self.a_x - self.a_y) / (self.a_x + self.a_y)
    }
    /// signal-to-noise of A_x + A_y
    pub fn snr(&self) -> f64 {
        (self.a_x + self.a_y) / self.var_sum.sqrt()
    }
}

/// Everything precomputed for one (sub-range, pattern, shift) at one window/stride.
#[derive(Debug)]
struct Prepared {
    grid: Grid,
    basis: FitBasis,
    /// basis planes, the flat field F(x, y) applied: F, F·cos φ_x, F·cos φ_y, then
    /// F·sin φ_x, F·sin φ_y (quadrature) or F·x, F·y (gradient)
    planes: Vec<Vec<f32>>,
    planes64: Vec<Vec<f64>>,
    /// packed symmetric Gram inverses per cell
    ginv: Vec<f64>,
    /// `Auto`: inverses of the leading 3 × 3 block (the known-phase fit without gradient)
    ginv3: Vec<f64>,
    /// field-zone interpolation weights per cell
    zones: Vec<[(usize, f64); 4]>,
    /// the cell's window lies inside the projected field
    inside: Vec<bool>,
}

fn unknowns(basis: FitBasis) -> usize {
    match basis {
        FitBasis::KnownPhase => 3,
        FitBasis::Quadrature | FitBasis::KnownPhaseGradient | FitBasis::Auto => 5,
    }
}

impl Prepared {
    fn new(
        pc: &PatternCalibration,
        shift: usize,
        cal: &Calibration,
        cfg: &EstimatorConfig,
        window: usize,
    ) -> Self {
        let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
        let grid = Grid::new(w, h, window, cfg.stride_px);
        let s = &pc.shifts[shift];
        let (cx, sx) = s.grating_x.basis_planes(w, h);
        let (cy, sy) = s.grating_y.basis_planes(w, h);
        // The flat field (vignetting × projector illumination) multiplies DC and pattern alike;
        // folding it into the basis keeps the model exact on flat targets, where a constant DC
        // would leak the vignetting slope into the amplitudes when a window spans < 1 period.
        let flat = pc.flat_field.plane(w, h);
        let xs: Vec<f32> = (0..w * h).map(|i| ((i % w) as f32 + 0.5) / w as f32 - 0.5).collect();
        let ys: Vec<f32> = (0..w * h).map(|i| ((i / w) as f32 + 0.5) / h as f32 - 0.5).collect();
        let raw_basis: Vec<Vec<f32>> = match cfg.basis {
            FitBasis::KnownPhase => vec![vec![1.0; w * h], cx, cy],
            FitBasis::Quadrature => vec![vec![1.0; w * h], cx, cy, sx, sy],
            FitBasis::KnownPhaseGradient | FitBasis::Auto => vec![vec![1.0; w * h], cx, cy, xs, ys],
        };
        let planes: Vec<Vec<f32>> =
            raw_basis.into_iter().map(|b| b.iter().zip(&flat).map(|(v, f)| v * f).collect()).collect();
        let p = unknowns(cfg.basis);
        let b64: Vec<Vec<f64>> = planes.iter().map(|pl| pl.iter().map(|&v| f64::from(v)).collect()).collect();
        let mut gram_planes: Vec<Vec<f64>> = Vec::new();
        for i in 0..p {
            for j in 0..=i {
                gram_planes.push(b64[i].iter().zip(&b64[j]).map(|(x, y)| x * y).collect());
            }
        }
        let refs: Vec<&[f64]> = gram_planes.iter().map(|v| v.as_slice()).collect();
        let mut sums = vec![0.0; grid.cells() * refs.len()];
        box_sums(&refs, &grid, &mut sums);
        let m = packed_len(p);
        let mut ginv = vec![f64::NAN; grid.cells() * m];
        let mut ginv3 = Vec::new();
        if cfg.basis == FitBasis::Auto {
            ginv3 = vec![f64::NAN; grid.cells() * 6];
        }
        for cell in 0..grid.cells() {
            let g = &sums[cell * m..][..m];
            if let Some(inv) = invert_symmetric(g, p) {
                ginv[cell * m..][..m].copy_from_slice(&inv);
            }
            if cfg.basis == FitBasis::Auto {
                // packed storage: the leading 3 × 3 block is the first 6 entries
                if let Some(inv) = invert_symmetric(&g[..6], 3) {
                    ginv3[cell * 6..][..6].copy_from_slice(&inv);
                }
            }
        }
        let mut zones = Vec::with_capacity(grid.cells());
        let mut inside = Vec::with_capacity(grid.cells());
        for j in 0..grid.rows() {
            for i in 0..grid.cols() {
                let (x, y) = grid.centre(i, j);
                zones.push(zone_weights(x, y, w, h, pc.zones_x, pc.zones_y));
                inside.push(pc.illuminated.contains_window(grid.x0(i), grid.y0(j), grid.window));
            }
        }
        Self { inside, grid, basis: cfg.basis, planes, planes64: b64, ginv, ginv3, zones }
    }
}

/// Depth of one sub-range, at NIR resolution.
#[derive(Debug, Clone, PartialEq)]
pub struct SubrangeResult {
    /// sub-range index
    pub subrange: u8,
    /// lens power of the frame, diopters
    pub lens_power_dpt: f64,
    /// NIR width
    pub width: usize,
    /// NIR height
    pub height: usize,
    /// metres along the optical axis, NaN = no depth
    pub depth_m: Vec<f32>,
    /// one-sigma uncertainty, metres, NaN = no depth
    pub sigma_m: Vec<f32>,
    /// pixels with depth
    pub valid_pixels: u32,
    /// pixels with pattern signal (valid or rejected later)
    pub signal_pixels: u32,
    /// calibrated depth interval of this sub-range, metres
    pub depth_range_m: (f64, f64),
    /// camera sequence of the (last) frame used
    pub sequence: u64,
    /// camera sequence of the first frame used
    pub first_sequence: u64,
    /// stamp of the frame, ns
    pub stamp_ns: u64,
}

/// Counts of why cells were rejected (diagnostics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectCounts {
    /// low signal
    pub low_snr: u32,
    /// fit residual too large
    pub residual: u32,
    /// saturated
    pub saturated: u32,
    /// q outside the calibrated interval
    pub out_of_range: u32,
    /// modulation inconsistent with the calibrated curve
    pub contrast: u32,
    /// σ too large
    pub sigma: u32,
    /// singular fit
    pub singular: u32,
    /// window not inside the projected field
    pub outside_field: u32,
}

/// The estimator: a calibration plus knobs, with per-pattern precomputation cached.
#[derive(Debug)]
pub struct Estimator {
    cal: Arc<Calibration>,
    cfg: EstimatorConfig,
    prepared: HashMap<(u8, u16, u8, usize), Arc<Prepared>>,
    /// rejection counts of the last frame
    pub last_rejects: RejectCounts,
}

impl Estimator {
    /// Validate the config against the calibration.
    pub fn new(cal: Arc<Calibration>, cfg: EstimatorConfig) -> Result<Self, DepthError> {
        cfg.validate()?;
        Ok(Self { cal, cfg, prepared: HashMap::new(), last_rejects: RejectCounts::default() })
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &Calibration {
        &self.cal
    }

    /// The knobs in use.
    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }

    /// Refuse frames taken while the lens moved or away from the calibrated power: their q maps
    /// to another vergence than the curve's, and the answer would be confidently wrong.
    fn check_lens(&self, frame: &RawFrame) -> Result<(), DepthError> {
        if !frame.lens_settled {
            return Err(DepthError::LensState {
                sequence: frame.sequence,
                reason: "lens_settled is false (the tunable lens was moving during the exposure)".into(),
            });
        }
        if let Some(sub) = self.cal.subranges.iter().find(|s| s.subrange == frame.subrange) {
            let d = frame.lens_power_dpt - sub.lens_power_dpt;
            if !(d.abs() <= self.cfg.lens_power_tolerance_dpt) {
                return Err(DepthError::LensState {
                    sequence: frame.sequence,
                    reason: format!(
                        "lens power {:.4} D differs from the calibrated {:.4} D of sub-range {} by more than {} D",
                        frame.lens_power_dpt,
                        sub.lens_power_dpt,
                        frame.subrange,
                        self.cfg.lens_power_tolerance_dpt
                    ),
                });
            }
        }
        Ok(())
    }

    fn check_geometry(&self, frame: &RawFrame, raw: &RawMosaic) -> Result<(), DepthError> {
        self.check_lens(frame)?;
        let s = &self.cal.sensor;
        if raw.width != s.raw_width || raw.height != s.raw_height || frame.mosaic != s.mosaic {
            return Err(DepthError::GeometryMismatch {
                sequence: frame.sequence,
                found: format!("{}x{} {}", raw.width, raw.height, frame.mosaic),
                expected: format!("{}x{} {}", s.raw_width, s.raw_height, s.mosaic),
            });
        }
        Ok(())
    }

    /// The single-shot window for a frame's pattern: `window_px`, raised to span
    /// `min_window_periods` periods of the longer grating.
    pub fn effective_window(&self, frame: &RawFrame) -> usize {
        let period = self
            .cal
            .pattern(frame.subrange, frame.pattern_id)
            .and_then(|pc| pc.shifts.iter().find(|s| s.shift == frame.pattern_shift))
            .map_or(0.0, |s| s.grating_x.period_px().max(s.grating_y.period_px()));
        let w = self.cfg.window_px.max((self.cfg.min_window_periods * period).ceil() as usize);
        w.min(self.cal.sensor.nir_width().min(self.cal.sensor.nir_height()))
    }

    fn prepared(&mut self, frame: &RawFrame, window: usize) -> Result<(Arc<Prepared>, usize), DepthError> {
        let key = (frame.subrange, frame.pattern_id, frame.pattern_shift, window);
        let not_cal = || DepthError::NotCalibrated {
            sequence: frame.sequence,
            subrange: frame.subrange,
            pattern_id: frame.pattern_id,
            pattern_shift: frame.pattern_shift,
            calibrated: self.cal.describe(),
        };
        let pc = self.cal.pattern(frame.subrange, frame.pattern_id).ok_or_else(not_cal)?;
        let shift = pc.shifts.iter().position(|s| s.shift == frame.pattern_shift).ok_or_else(not_cal)?;
        if let Some(p) = self.prepared.get(&key) {
            return Ok((p.clone(), shift));
        }
        let p = Arc::new(Prepared::new(pc, shift, &self.cal, &self.cfg, window));
        self.prepared.insert(key, p.clone());
        Ok((p, shift))
    }

    /// Raw per-cell fits of a frame (no curve): used by calibration and diagnostics.
    pub fn cell_fits(
        &mut self,
        frame: &RawFrame,
        window: usize,
    ) -> Result<(Grid, Vec<Option<CellFit>>), DepthError> {
        let raw = RawMosaic::from_raw_frame(frame)?;
        self.check_geometry(frame, &raw)?;
        let (prep, _) = self.prepared(frame, window)?;
        let fits = fit_cells(&raw, &prep, &self.cal.noise, self.cfg.precision, self.cfg.gradient_chi2);
        Ok((prep.grid, fits))
    }

    /// Depth of one raw frame.
    pub fn estimate(&mut self, frame: &RawFrame) -> Result<SubrangeResult, DepthError> {
        let raw = RawMosaic::from_raw_frame(frame)?;
        self.check_geometry(frame, &raw)?;
        let window = self.effective_window(frame);
        let (prep, _) = self.prepared(frame, window)?;
        let fits = fit_cells(&raw, &prep, &self.cal.noise, self.cfg.precision, self.cfg.gradient_chi2);
        let cal = self.cal.clone();
        let pc = cal.pattern(frame.subrange, frame.pattern_id).ok_or_else(|| DepthError::NotCalibrated {
            sequence: frame.sequence,
            subrange: frame.subrange,
            pattern_id: frame.pattern_id,
            pattern_shift: frame.pattern_shift,
            calibrated: cal.describe(),
        })?;
        let (w, h) = (raw.nir_width(), raw.nir_height());
        let grid = prep.grid;
        Ok(self.build_result(frame, pc, &grid, &prep.zones, &prep.inside, &fits, w, h))
    }

    /// Multi-shot depth from K phase-shifted frames of one sub-range and pattern: amplitudes are
    /// fitted per pixel across the frames (texture stays put while the pattern moves, so albedo
    /// and modulation separate), then pooled over `multishot_window_px` windows. The pooled q is
    /// an albedo-weighted mean of per-pixel contrast differences, so NIR texture cancels.
    pub fn estimate_multishot(&mut self, frames: &[&RawFrame]) -> Result<SubrangeResult, DepthError> {
        let Some(&first) = frames.first() else {
            return Err(DepthError::Calibration("multi-shot estimation needs at least one frame".into()));
        };
        let k = frames.len();
        if k < 3 {
            return Err(DepthError::BadImage {
                sequence: first.sequence,
                reason: format!("multi-shot needs ≥ 3 phase-shifted frames, got {k}"),
            });
        }
        let mut shifts_seen = Vec::with_capacity(k);
        for f in frames {
            if f.subrange != first.subrange || f.pattern_id != first.pattern_id {
                return Err(DepthError::BadImage {
                    sequence: f.sequence,
                    reason: format!(
                        "multi-shot set mixes sub-range/pattern ({}, {}) with ({}, {})",
                        f.subrange, f.pattern_id, first.subrange, first.pattern_id
                    ),
                });
            }
            if shifts_seen.contains(&f.pattern_shift) {
                return Err(DepthError::BadImage {
                    sequence: f.sequence,
                    reason: format!("multi-shot set repeats shift {}", f.pattern_shift),
                });
            }
            shifts_seen.push(f.pattern_shift);
        }
        let mut planes = Vec::with_capacity(k);
        let mut bases = Vec::with_capacity(k);
        let mut max = 0.0f32;
        for f in frames {
            let raw = RawMosaic::from_raw_frame(f)?;
            self.check_geometry(f, &raw)?;
            max = f32::from(raw.max_value());
            let (prep, _) = self.prepared(f, self.cfg.multishot_window_px)?;
            planes.push(raw.nir_plane());
            bases.push(prep);
        }
        let cal = self.cal.clone();
        let pc = cal.pattern(first.subrange, first.pattern_id).ok_or_else(|| DepthError::NotCalibrated {
            sequence: first.sequence,
            subrange: first.subrange,
            pattern_id: first.pattern_id,
            pattern_shift: first.pattern_shift,
            calibrated: cal.describe(),
        })?;
        let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
        let npx = w * h;
        // Per-pixel planes: A_x, A_y, DC, σ²·G⁻¹ (11, 22, 12), RSS/σ², saturated count.
        // + A_x², A_y², A_x·A_y for the homogeneity test of the pooled window.
        let mut out: Vec<Vec<f64>> = vec![vec![0.0; npx]; 11];
        let noise = cal.noise;
        for px in 0..npx {
            let (mut g, mut b, mut s2, mut sat) = ([0.0f64; 6], [0.0f64; 3], 0.0f64, 0.0f64);
            for (plane, prep) in planes.iter().zip(&bases) {
                let i = f64::from(plane[px]);
                let f = [
                    f64::from(prep.planes[0][px]),
                    f64::from(prep.planes[1][px]),
                    f64::from(prep.planes[2][px]),
                ];
                for r in 0..3 {
                    b[r] += f[r] * i;
                    for c in 0..=r {
                        g[idx(r, c)] += f[r] * f[c];
                    }
                }
                s2 += i * i;
                if plane[px] >= max {
                    sat += 1.0;
                }
            }
            let Some(gi) = invert_sym3(&g) else {
                out[2][px] = f64::NAN;
                continue;
            };
            let beta: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| gi[idx(r, c)] * b[c]).sum());
            let rss = (s2 - (0..3).map(|r| beta[r] * b[r]).sum::<f64>()).max(0.0);
            let var = noise.variance(beta[0] * f64::from(bases[0].planes[0][px]));
            out[0][px] = beta[1];
            out[1][px] = beta[2];
            out[2][px] = beta[0];
            out[3][px] = var * gi[idx(1, 1)];
            out[4][px] = var * gi[idx(2, 2)];
            out[5][px] = var * gi[idx(1, 2)];
            out[6][px] = rss / var;
            out[7][px] = sat;
            out[8][px] = beta[1] * beta[1];
            out[9][px] = beta[2] * beta[2];
            out[10][px] = beta[1] * beta[2];
        }
        // A singular pixel (NaN DC) poisons its windows: mark them by a NaN sum.
        let grid = bases[0].grid;
        let refs: Vec<&[f64]> = out.iter().map(|v| v.as_slice()).collect();
        let mut sums = vec![0.0; grid.cells() * 11];
        box_sums(&refs, &grid, &mut sums);
        let n = (grid.window * grid.window) as f64;
        let dof = (k as f64 - 3.0) * n;
        let spatial_test = grid.window > 1;
        let fits: Vec<Option<CellFit>> = (0..grid.cells())
            .map(|cell| {
                let s = &sums[cell * 11..][..11];
                if !s[2].is_finite() {
                    return None;
                }
                // Pooling assumes one (A_x : A_y) direction across the window, scaled by albedo.
                // Across a depth edge the per-pixel pairs point two ways: their spread
                // orthogonal to the pooled direction, against its noise, exposes the mixture
                // that the per-pixel temporal residual cannot see.
                let norm = s[0].hypot(s[1]);
                let spatial_ratio = if spatial_test && norm > 0.0 {
                    let (ux, uy) = (s[0] / norm, s[1] / norm);
                    let spread = uy * uy * s[8] + ux * ux * s[9] - 2.0 * ux * uy * s[10];
                    let expected = uy * uy * s[3] + ux * ux * s[4] - 2.0 * ux * uy * s[5];
                    spread / (expected * (n - 1.0) / n).max(1e-300)
                } else {
                    0.0
                };
                let (ax, ay, dc) = (s[0] / n, s[1] / n, s[2] / n);
                let (v11, v22, v12) = (s[3] / (n * n), s[4] / (n * n), s[5] / (n * n));
                let sum = ax + ay;
                let (dqx, dqy) = (2.0 * ay / (sum * sum), -2.0 * ax / (sum * sum));
                Some(CellFit {
                    dc,
                    a_x: ax,
                    a_y: ay,
                    var_sum: v11 + v22 + 2.0 * v12,
                    var_q: dqx * dqx * v11 + dqy * dqy * v22 + 2.0 * dqx * dqy * v12,
                    // With K = 3 the per-pixel fit is exact and carries no residual information.
                    residual_ratio: spatial_ratio.max(if dof > 0.0 { s[6] / dof } else { 0.0 }),
                    saturated: s[7] / (n * k as f64),
                    mean: dc,
                    residual_var: f64::NAN,
                })
            })
            .collect();
        let zones = bases[0].zones.clone();
        let last = frames.iter().max_by_key(|f| f.sequence).copied().unwrap_or(first);
        let inside = bases[0].inside.clone();
        let mut result = self.build_result(last, pc, &grid, &zones, &inside, &fits, w, h);
        result.first_sequence = frames.iter().map(|f| f.sequence).min().unwrap_or(last.sequence);
        Ok(result)
    }

    /// Turn cell fits into a depth map (replicated over each stride block).
    #[allow(clippy::too_many_arguments)]
    fn build_result(
        &mut self,
        frame: &RawFrame,
        pc: &PatternCalibration,
        g: &Grid,
        zones: &[[(usize, f64); 4]],
        inside: &[bool],
        fits: &[Option<CellFit>],
        w: usize,
        h: usize,
    ) -> SubrangeResult {
        let mut depth = vec![f32::NAN; w * h];
        let mut sigma = vec![f32::NAN; w * h];
        let mut rejects = RejectCounts::default();
        let (mut valid, mut signal) = (0u32, 0u32);
        for j in 0..g.rows() {
            for i in 0..g.cols() {
                let cell = j * g.cols() + i;
                let out = match fits[cell] {
                    _ if !inside[cell] => {
                        rejects.outside_field += 1;
                        None
                    }
                    None => {
                        rejects.singular += 1;
                        None
                    }
                    Some(f) => self.judge(&f, pc, &zones[cell], &mut rejects),
                };
                let (x0, y0) = (i * g.stride, j * g.stride);
                let (x1, y1) = ((x0 + g.stride).min(w), (y0 + g.stride).min(h));
                let n_px = ((x1 - x0) * (y1 - y0)) as u32;
                if fits[cell].is_some_and(|f| f.snr() >= self.cfg.min_snr) {
                    signal += n_px;
                }
                if let Some((z, s)) = out {
                    valid += n_px;
                    for y in y0..y1 {
                        depth[y * w + x0..y * w + x1].fill(z as f32);
                        sigma[y * w + x0..y * w + x1].fill(s as f32);
                    }
                }
            }
        }
        self.last_rejects = rejects;
        SubrangeResult {
            subrange: frame.subrange,
            lens_power_dpt: frame.lens_power_dpt,
            width: w,
            height: h,
            depth_m: depth,
            sigma_m: sigma,
            valid_pixels: valid,
            signal_pixels: signal,
            depth_range_m: pc.depth_range_m,
            sequence: frame.sequence,
            first_sequence: frame.sequence,
            stamp_ns: frame.header.stamp.as_nanos(),
        }
    }

    /// Apply the rejection rules and the curve: (depth m, σ m) or None.
    fn judge(
        &self,
        f: &CellFit,
        pc: &PatternCalibration,
        zones: &[(usize, f64); 4],
        rejects: &mut RejectCounts,
    ) -> Option<(f64, f64)> {
        let c = &self.cfg;
        if f.saturated > c.max_saturated_fraction {
            rejects.saturated += 1;
            return None;
        }
        if !(f.snr() >= c.min_snr) {
            rejects.low_snr += 1;
            return None;
        }
        if !(f.residual_ratio <= c.max_residual_ratio) {
            rejects.residual += 1;
            return None;
        }
        let q = f.q();
        let margin = c.interval_sigma * f.var_q.max(0.0).sqrt();
        let (mut v, mut dv, mut cexp, mut wsum) = (0.0, 0.0, 0.0, 0.0);
        for &(z, wt) in zones {
            if wt <= 0.0 {
                continue;
            }
            if let Some((vz, dvz, cz)) = pc.curves[z].as_ref().and_then(|cv| cv.eval_inside(q, margin)) {
                v += wt * vz;
                dv += wt * dvz;
                cexp += wt * cz;
                wsum += wt;
            }
        }
        // At least half of the interpolation weight must come from zones whose calibrated
        // interval holds this q; otherwise the answer would be an extrapolation.
        if wsum < 0.5 {
            rejects.out_of_range += 1;
            return None;
        }
        let (v, dv, cexp) = (v / wsum, dv / wsum, cexp / wsum);
        let contrast = (f.a_x + f.a_y) / f.dc;
        let ratio = contrast / cexp;
        if !(ratio >= c.contrast_ratio_min && ratio <= c.contrast_ratio_max) {
            rejects.contrast += 1;
            return None;
        }
        if !(v > 0.0) {
            rejects.out_of_range += 1;
            return None;
        }
        let z = 1.0 / v;
        let sigma_z = dv.abs() * f.var_q.sqrt() * z * z;
        if !(sigma_z.is_finite() && sigma_z <= c.max_relative_sigma * z) {
            rejects.sigma += 1;
            return None;
        }
        Some((z, sigma_z))
    }
}

/// Fit every cell of a frame.
fn fit_cells(
    raw: &RawMosaic,
    prep: &Prepared,
    noise: &NoiseModel,
    precision: Precision,
    gradient_chi2: f64,
) -> Vec<Option<CellFit>> {
    let (w, h) = (raw.nir_width(), raw.nir_height());
    let max = f32::from(raw.max_value());
    let nir = raw.nir_plane();
    let g = &prep.grid;
    let p = unknowns(prep.basis);
    // channels: I·basis_k (p of them), I, I², saturated
    let m = p + 3;
    let mut sums = vec![0.0f64; g.cells() * m];
    match precision {
        Precision::F32 => {
            let mut chans: Vec<Vec<f32>> = Vec::with_capacity(m);
            for b in &prep.planes {
                chans.push(nir.iter().zip(b).map(|(i, c)| i * c).collect());
            }
            chans.push(nir.clone());
            let refs: Vec<&[f32]> = chans.iter().map(|v| v.as_slice()).collect();
            let mut s32 = vec![0.0f64; g.cells() * (p + 1)];
            box_sums(&refs, g, &mut s32);
            // Σ I² feeds the residual, a small difference of large sums: f32 column sums would
            // cost it ~1e-6 relative, i.e. several noise variances. It runs in f64.
            let sq: Vec<f64> = nir.iter().map(|&i| f64::from(i) * f64::from(i)).collect();
            let sat: Vec<f64> = nir.iter().map(|&i| if i >= max { 1.0 } else { 0.0 }).collect();
            let mut s64 = vec![0.0f64; g.cells() * 2];
            box_sums(&[sq.as_slice(), sat.as_slice()], g, &mut s64);
            for cell in 0..g.cells() {
                sums[cell * m..cell * m + p + 1].copy_from_slice(&s32[cell * (p + 1)..][..p + 1]);
                sums[cell * m + p + 1] = s64[cell * 2];
                sums[cell * m + p + 2] = s64[cell * 2 + 1];
            }
        }
        Precision::F64 => {
            let n64: Vec<f64> = nir.iter().map(|&v| f64::from(v)).collect();
            let mut chans: Vec<Vec<f64>> = Vec::with_capacity(m);
            for b in &prep.planes64 {
                chans.push(n64.iter().zip(b).map(|(i, c)| i * c).collect());
            }
            chans.push(n64.clone());
            chans.push(n64.iter().map(|i| i * i).collect());
            chans.push(n64.iter().map(|&i| if i >= f64::from(max) { 1.0 } else { 0.0 }).collect());
            let refs: Vec<&[f64]> = chans.iter().map(|v| v.as_slice()).collect();
            box_sums(&refs, g, &mut sums);
        }
    }
    let _ = (w, h);
    let n = (g.window * g.window) as f64;
    let pk = packed_len(p);
    let solve = |gi: &[f64], b: &[f64], q: usize| -> ([f64; 5], f64) {
        let mut beta = [0.0f64; 5];
        for (i, bi) in beta.iter_mut().enumerate().take(q) {
            *bi = (0..q).map(|k| gi[idx(i, k)] * b[k]).sum();
        }
        let fitted: f64 = (0..q).map(|k| beta[k] * b[k]).sum();
        (beta, fitted)
    };
    (0..g.cells())
        .map(|cell| {
            let s = &sums[cell * m..][..m];
            let mut gi = &prep.ginv[cell * pk..][..pk];
            if gi[0].is_nan() {
                return None;
            }
            let (s_ii, mean) = (s[p + 1], s[p] / n);
            let var_i = noise.variance(mean);
            let (mut beta, fitted) = solve(gi, &s[..p], p);
            let mut rss = (s_ii - fitted).max(0.0);
            let mut used = p;
            if prep.basis == FitBasis::Auto {
                // Keep the 3-term fit unless the gradient terms explain significantly more.
                let gi3 = &prep.ginv3[cell * 6..][..6];
                if !gi3[0].is_nan() {
                    let (beta3, fitted3) = solve(gi3, &s[..3], 3);
                    let rss3 = (s_ii - fitted3).max(0.0);
                    if (rss3 - rss) / var_i <= gradient_chi2 {
                        beta = beta3;
                        rss = rss3;
                        gi = gi3;
                        used = 3;
                    }
                }
            }
            let dof = (n - used as f64).max(1.0);
            let residual_var = rss / dof;
            // Unknown order: [F, F·cos x, F·cos y, …]: A_x = β1, A_y = β2.
            let (ax, ay) = (beta[1], beta[2]);
            let (g11, g22, g12) = (gi[idx(1, 1)], gi[idx(2, 2)], gi[idx(1, 2)]);
            let var_sum = var_i * (g11 + g22 + 2.0 * g12);
            let sum = ax + ay;
            let (dqx, dqy) = (2.0 * ay / (sum * sum), -2.0 * ax / (sum * sum));
            let var_q = var_i * (dqx * dqx * g11 + dqy * dqy * g22 + 2.0 * dqx * dqy * g12);
            Some(CellFit {
                dc: beta[0],
                a_x: ax,
                a_y: ay,
                var_sum,
                var_q,
                residual_ratio: residual_var / var_i,
                saturated: s[p + 2] / n,
                mean,
                residual_var,
            })
        })
        .collect()
}
