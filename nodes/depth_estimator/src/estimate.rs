//! Per-frame depth: windowed known-phase least squares of the two gratings, the bounded contrast
//! measure q, the calibrated curve per field zone, σ from the noise model, and rejection rules
//! that answer "no depth" (NaN) rather than guess.
//!
//! For each output cell the model over its window is I = c + A_x·cos φ_x + A_y·cos φ_y (known
//! phase; or with sin terms too, `FitBasis::Quadrature`), solved from box sums with a Gram matrix
//! inverse precomputed from the calibrated phase maps.

use crate::calib::{Calibration, NoiseModel, PatternCalibration, zone_weights};
use crate::error::DepthError;
use crate::linalg::{idx, invert_symmetric, packed_len};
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
}

/// Estimator knobs (documented defaults: window 16, stride 4, known phase, f32).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// window side, NIR pixels (≥ one pattern period is best; 8..=64)
    pub window_px: usize,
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
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            window_px: 16,
            stride_px: 4,
            basis: FitBasis::KnownPhase,
            precision: Precision::F32,
            min_snr: 8.0,
            max_residual_ratio: 2.0,
            max_saturated_fraction: 0.0,
            contrast_ratio_min: 0.6,
            contrast_ratio_max: 1.5,
            max_relative_sigma: 0.05,
        }
    }
}

impl EstimatorConfig {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), DepthError> {
        let bad = |field, value: String, reason| {
            Err(DepthError::Config {
                field,
                value,
                reason,
            })
        };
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
            return bad(
                "max_residual_ratio",
                self.max_residual_ratio.to_string(),
                "must be > 0",
            );
        }
        if !(0.0..=1.0).contains(&self.max_saturated_fraction) {
            return bad(
                "max_saturated_fraction",
                self.max_saturated_fraction.to_string(),
                "must be 0..=1",
            );
        }
        if !(self.contrast_ratio_min >= 0.0 && self.contrast_ratio_max > self.contrast_ratio_min) {
            return bad(
                "contrast_ratio_min",
                self.contrast_ratio_min.to_string(),
                "need 0 ≤ min < max",
            );
        }
        if !(self.max_relative_sigma > 0.0) {
            return bad(
                "max_relative_sigma",
                self.max_relative_sigma.to_string(),
                "must be > 0",
            );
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
    /// basis planes: cos φ_x, cos φ_y (+ sin φ_x, sin φ_y for quadrature)
    planes: Vec<Vec<f32>>,
    planes64: Vec<Vec<f64>>,
    /// packed symmetric Gram inverses per cell
    ginv: Vec<f64>,
    /// indices of A_x and A_y among the unknowns, and their sin partners (quadrature)
    zones: Vec<[(usize, f64); 4]>,
}

fn unknowns(basis: FitBasis) -> usize {
    match basis {
        FitBasis::KnownPhase => 3,
        FitBasis::Quadrature => 5,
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
        let planes = match cfg.basis {
            FitBasis::KnownPhase => vec![cx, cy],
            FitBasis::Quadrature => vec![cx, cy, sx, sy],
        };
        let p = unknowns(cfg.basis);
        // Gram sums: 1, each basis plane, and every product of two basis planes.
        let ones = vec![1.0f64; w * h];
        let b64: Vec<Vec<f64>> = planes
            .iter()
            .map(|pl| pl.iter().map(|&v| f64::from(v)).collect())
            .collect();
        let mut gram_planes: Vec<Vec<f64>> = Vec::new();
        let basis_fn = |k: usize| -> &Vec<f64> { if k == 0 { &ones } else { &b64[k - 1] } };
        for i in 0..p {
            for j in 0..=i {
                let (a, b) = (basis_fn(i), basis_fn(j));
                gram_planes.push(a.iter().zip(b).map(|(x, y)| x * y).collect());
            }
        }
        let refs: Vec<&[f64]> = gram_planes.iter().map(|v| v.as_slice()).collect();
        let mut sums = vec![0.0; grid.cells() * refs.len()];
        box_sums(&refs, &grid, &mut sums);
        let m = packed_len(p);
        let mut ginv = vec![f64::NAN; grid.cells() * m];
        for cell in 0..grid.cells() {
            if let Some(inv) = invert_symmetric(&sums[cell * m..][..m], p) {
                ginv[cell * m..][..m].copy_from_slice(&inv);
            }
        }
        let mut zones = Vec::with_capacity(grid.cells());
        for j in 0..grid.rows() {
            for i in 0..grid.cols() {
                let (x, y) = grid.centre(i, j);
                zones.push(zone_weights(x, y, w, h, pc.zones_x, pc.zones_y));
            }
        }
        Self {
            grid,
            basis: cfg.basis,
            planes,
            planes64: b64,
            ginv,
            zones,
        }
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
    /// camera sequence of the frame
    pub sequence: u64,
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
        Ok(Self {
            cal,
            cfg,
            prepared: HashMap::new(),
            last_rejects: RejectCounts::default(),
        })
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &Calibration {
        &self.cal
    }

    /// The knobs in use.
    pub fn config(&self) -> &EstimatorConfig {
        &self.cfg
    }

    fn check_geometry(&self, frame: &RawFrame, raw: &RawMosaic) -> Result<(), DepthError> {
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

    fn prepared(
        &mut self,
        frame: &RawFrame,
        window: usize,
    ) -> Result<(Arc<Prepared>, usize), DepthError> {
        let key = (
            frame.subrange,
            frame.pattern_id,
            frame.pattern_shift,
            window,
        );
        let not_cal = || DepthError::NotCalibrated {
            sequence: frame.sequence,
            subrange: frame.subrange,
            pattern_id: frame.pattern_id,
            pattern_shift: frame.pattern_shift,
            calibrated: self.cal.describe(),
        };
        let pc = self
            .cal
            .pattern(frame.subrange, frame.pattern_id)
            .ok_or_else(not_cal)?;
        let shift = pc
            .shifts
            .iter()
            .position(|s| s.shift == frame.pattern_shift)
            .ok_or_else(not_cal)?;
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
        let fits = fit_cells(&raw, &prep, &self.cal.noise, self.cfg.precision);
        Ok((prep.grid, fits))
    }

    /// Depth of one raw frame.
    pub fn estimate(&mut self, frame: &RawFrame) -> Result<SubrangeResult, DepthError> {
        let raw = RawMosaic::from_raw_frame(frame)?;
        self.check_geometry(frame, &raw)?;
        let (prep, _) = self.prepared(frame, self.cfg.window_px)?;
        let fits = fit_cells(&raw, &prep, &self.cal.noise, self.cfg.precision);
        let pc = self
            .cal
            .pattern(frame.subrange, frame.pattern_id)
            .ok_or_else(|| DepthError::NotCalibrated {
                sequence: frame.sequence,
                subrange: frame.subrange,
                pattern_id: frame.pattern_id,
                pattern_shift: frame.pattern_shift,
                calibrated: self.cal.describe(),
            })?;
        let (w, h) = (raw.nir_width(), raw.nir_height());
        let mut depth = vec![f32::NAN; w * h];
        let mut sigma = vec![f32::NAN; w * h];
        let mut rejects = RejectCounts::default();
        let (mut valid, mut signal) = (0u32, 0u32);
        let g = prep.grid;
        for j in 0..g.rows() {
            for i in 0..g.cols() {
                let cell = j * g.cols() + i;
                let out = match fits[cell] {
                    None => {
                        rejects.singular += 1;
                        None
                    }
                    Some(f) => self.judge(&f, pc, &prep.zones[cell], &mut rejects),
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
        Ok(SubrangeResult {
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
            stamp_ns: frame.header.stamp.as_nanos(),
        })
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
        let (mut v, mut dv, mut cexp, mut wsum) = (0.0, 0.0, 0.0, 0.0);
        for &(z, wt) in zones {
            if wt <= 0.0 {
                continue;
            }
            if let Some((vz, dvz, cz)) = pc.curves[z].as_ref().and_then(|cv| cv.eval(q)) {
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
) -> Vec<Option<CellFit>> {
    let (w, h) = (raw.nir_width(), raw.nir_height());
    let max = f32::from(raw.max_value());
    let nir = raw.nir_plane();
    let g = &prep.grid;
    let p = unknowns(prep.basis);
    // channels: I, I·basis_k..., I², saturated
    let m = 1 + (p - 1) + 2;
    let mut sums = vec![0.0f64; g.cells() * m];
    match precision {
        Precision::F32 => {
            let mut chans: Vec<Vec<f32>> = Vec::with_capacity(m);
            chans.push(nir.clone());
            for b in &prep.planes {
                chans.push(nir.iter().zip(b).map(|(i, c)| i * c).collect());
            }
            chans.push(nir.iter().map(|i| i * i).collect());
            chans.push(
                nir.iter()
                    .map(|&i| if i >= max { 1.0 } else { 0.0 })
                    .collect(),
            );
            let refs: Vec<&[f32]> = chans.iter().map(|v| v.as_slice()).collect();
            box_sums(&refs, g, &mut sums);
        }
        Precision::F64 => {
            let n64: Vec<f64> = nir.iter().map(|&v| f64::from(v)).collect();
            let mut chans: Vec<Vec<f64>> = Vec::with_capacity(m);
            for b in &prep.planes64 {
                chans.push(n64.iter().zip(b).map(|(i, c)| i * c).collect());
            }
            chans.insert(0, n64.clone());
            chans.push(n64.iter().map(|i| i * i).collect());
            chans.push(
                n64.iter()
                    .map(|&i| if i >= f64::from(max) { 1.0 } else { 0.0 })
                    .collect(),
            );
            let refs: Vec<&[f64]> = chans.iter().map(|v| v.as_slice()).collect();
            box_sums(&refs, g, &mut sums);
        }
    }
    let _ = (w, h);
    let n = (g.window * g.window) as f64;
    let pk = packed_len(p);
    (0..g.cells())
        .map(|cell| {
            let s = &sums[cell * m..][..m];
            let gi = &prep.ginv[cell * pk..][..pk];
            if gi[0].is_nan() {
                return None;
            }
            let b = &s[..p];
            let mut beta = [0.0f64; 5];
            for (i, bi) in beta.iter_mut().enumerate().take(p) {
                *bi = (0..p).map(|k| gi[idx(i, k)] * b[k]).sum();
            }
            let fitted: f64 = (0..p).map(|k| beta[k] * b[k]).sum();
            let rss = (s[p] - fitted).max(0.0);
            let mean = s[0] / n;
            let var_i = noise.variance(mean);
            let dof = (n - p as f64).max(1.0);
            let residual_var = rss / dof;
            // Unknown order: [1, cos x, cos y, (sin x, sin y)]: A_x = β1, A_y = β2.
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
                saturated: s[p + 1] / n,
                mean,
                residual_var,
            })
        })
        .collect()
}
