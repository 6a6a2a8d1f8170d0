//! Per-frame depth: windowed known-phase least squares of the two gratings, the bounded contrast
//! measure q, the calibrated curve per field zone, σ from the noise model, and rejection rules
//! that answer "no depth" (NaN) rather than guess.
//!
//! For each output cell the model over its window is I = c + A_x·cos φ_x + A_y·cos φ_y (known
//! phase; or with sin terms too, `FitBasis::Quadrature`), solved from box sums with a Gram matrix
//! inverse precomputed from the calibrated phase maps.

use crate::calib::{Calibration, NoiseModel, PatternCalibration, zone_weights};
use crate::clip;
use crate::curve::{BlendCoeffs, CellZones, ZoneBlend, ZoneCurves};
use crate::error::DepthError;
use crate::kernel::{KernelBasis, QuantPlane, centred, window_sums_rows_clipped};
use crate::linalg::{idx, invert_sym3, invert_symmetric, packed_len};
use crate::mosaic::RawMosaic;
use crate::multishot::{self, SetInputs, ShotBasis};
use crate::rowfit::{
    CellFit, InverseRow, RowFits, RowModel, WindowCentre, WindowConsts, contrast_measure, fit_row,
    inverse_index, inverse_row_len, sd_q,
};
use crate::window::{Grid, Precision, box_sums, box_sums_reference};
use coax_msgs::coax_msgs::{RawFrame, SubrangeDepth};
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

/// Estimator knobs (defaults: window 16, stride 4, `Auto` basis, f32, one thread).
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
    /// with the gradient terms in the fit (`Auto` where they are significant, `Gradient`):
    /// reject when the fitted level changes by more than this fraction from the window's
    /// centre to its edges. A level that steep is a brightness step inside the window (a depth
    /// edge, an albedo edge), where the amplitudes mix two surfaces; the flat field, which the
    /// basis already holds, and the slow shading of a tilted surface stay well below it.
    /// Counted as a residual reject.
    pub max_level_variation: f64,
    /// single-shot: a window holding clipped samples (at the ADC maximum, or in the frame's
    /// pile-up at the pixels' full well, see `clip`) is fitted again from its unclipped samples
    /// alone, with σ from those; rejected as saturated when more than this fraction of it is
    /// clipped (multi-shot: any clipped sample rejects the window)
    pub max_saturated_fraction: f64,
    /// single-shot, on a dark surface (fitted level below 4 × `max_offset_dn`): cells without
    /// depth for too little signal (an SNR a window this many times larger could bring to
    /// `min_snr`, or σ too large), and valid cells whose σ_z / z exceeds
    /// `target_relative_sigma`, are estimated again through a window this many times larger,
    /// and take that answer when it has depth (the valid ones: when its σ is smaller). The
    /// window grows to the signal instead of a dark surface going without depth (issue 13
    /// finding 6). Cells rejected for any other reason (residual, contrast: edges, texture) are
    /// not retried. 1 = off.
    pub max_window_scale: usize,
    /// see `max_window_scale`
    pub target_relative_sigma: f64,
    /// the contrast test's lower bound allows this much of the fitted level to be offset
    /// without pattern (black level, ambient light), DN: on a dark surface such an offset is
    /// most of the level and lowers the measured contrast by far more than any depth error
    /// would (issue 13 finding 6: a 3 % albedo plane was rejected whole); on a bright one it
    /// loosens the bound by only a few %
    pub max_offset_dn: f64,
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
    /// single-shot: σ is checked against the depth's scatter between independent windows within
    /// this many windows of each cell, and scaled up to it where it is significantly larger (the
    /// fit errs beyond its photons where a surface is tilted or curved inside the window; see
    /// [`crate::scatter`]). 0 = off.
    pub scatter_radius_windows: usize,
    /// multi-shot mode: window over which per-pixel amplitudes are pooled, pixels
    pub multishot_window_px: usize,
    /// threads per frame (row strips; 1 = the calling thread only)
    pub threads: usize,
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
            max_level_variation: 0.02,
            max_saturated_fraction: 0.8,
            max_offset_dn: 96.0,
            max_window_scale: 2,
            target_relative_sigma: 0.01,
            contrast_ratio_min: 0.6,
            contrast_ratio_max: 1.5,
            max_relative_sigma: 0.03,
            interval_sigma: 2.0,
            gradient_chi2: 13.8,
            scatter_radius_windows: 2,
            multishot_window_px: 8,
            threads: 1,
            lens_power_tolerance_dpt: 0.01,
        }
    }
}

impl EstimatorConfig {
    /// Check ranges.
    pub fn validate(&self) -> Result<(), DepthError> {
        let bad = |field, value: String, reason| Err(DepthError::Config { field, value, reason });
        let count = |field, value: usize, range: std::ops::RangeInclusive<usize>, reason| {
            if range.contains(&value) { Ok(()) } else { bad(field, value.to_string(), reason) }
        };
        count("window_px", self.window_px, 4..=128, "must be 4..=128")?;
        count("stride_px", self.stride_px, 1..=64, "must be 1..=64")?;
        count("multishot_window_px", self.multishot_window_px, 1..=64, "must be 1..=64")?;
        count("threads", self.threads, 1..=64, "must be 1..=64")?;
        count("max_window_scale", self.max_window_scale, 1..=8, "must be 1..=8")?;
        count("scatter_radius_windows", self.scatter_radius_windows, 0..=16, "must be 0..=16 (0 = off)")?;
        if !(self.target_relative_sigma > 0.0) {
            return bad("target_relative_sigma", self.target_relative_sigma.to_string(), "must be > 0");
        }
        if !(self.min_snr >= 0.0) {
            return bad("min_snr", self.min_snr.to_string(), "must be ≥ 0");
        }
        if !(self.max_level_variation > 0.0) {
            return bad(
                "max_level_variation",
                self.max_level_variation.to_string(),
                "must be > 0 (inf: no limit)",
            );
        }
        if !(self.max_residual_ratio > 0.0) {
            return bad("max_residual_ratio", self.max_residual_ratio.to_string(), "must be > 0");
        }
        if !(0.0..=1.0).contains(&self.max_saturated_fraction) {
            return bad("max_saturated_fraction", self.max_saturated_fraction.to_string(), "must be 0..=1");
        }
        if !(self.max_offset_dn >= 0.0) {
            return bad("max_offset_dn", self.max_offset_dn.to_string(), "must be ≥ 0");
        }
        if !(self.contrast_ratio_min >= 0.0 && self.contrast_ratio_max > self.contrast_ratio_min) {
            return bad("contrast_ratio_min", self.contrast_ratio_min.to_string(), "need 0 ≤ min < max");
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

/// `snr() >= min_snr` of a fit with these fields, without the square root and division (a zero
/// amplitude never counts as signal).
#[inline(always)]
fn has_signal(a_x: f64, a_y: f64, var_sum: f64, min_snr: f64) -> bool {
    let sum = a_x + a_y;
    sum > 0.0 && var_sum >= 0.0 && sum * sum >= min_snr * min_snr * var_sum
}

/// The fields of a fit the tests before the curve read.
#[derive(Debug, Clone, Copy, Default)]
struct PretestFields {
    saturated: f64,
    a_x: f64,
    a_y: f64,
    var_sum: f64,
    residual_ratio: f64,
    level_variation: f64,
}

/// The fields of a fit the curve and the tests after it read.
#[derive(Debug, Clone, Copy, Default)]
struct CurveFields {
    dc: f64,
    a_x: f64,
    a_y: f64,
    var_q: f64,
    /// [`contrast_measure`] and [`sd_q`] of the fields above
    q: f64,
    sd_q: f64,
}

impl CellFit {
    fn pretest_fields(&self) -> PretestFields {
        PretestFields {
            saturated: self.saturated,
            a_x: self.a_x,
            a_y: self.a_y,
            var_sum: self.var_sum,
            residual_ratio: self.residual_ratio,
            level_variation: self.level_variation,
        }
    }
    fn curve_fields(&self) -> CurveFields {
        CurveFields {
            dc: self.dc,
            a_x: self.a_x,
            a_y: self.a_y,
            var_q: self.var_q,
            q: contrast_measure(self.a_x, self.a_y),
            sd_q: sd_q(self.var_q),
        }
    }
}

/// What the tests before the curve make of a cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pretest {
    OutsideField,
    Singular,
    Saturated,
    LowSnr,
    Residual,
    /// on to the curve
    Curve,
}

/// The four field zones of a cell between zone columns `x0`, `x1` and zone rows `y0`, `y1`, in
/// the order of [`zone_weights`].
fn zone_ids((x0, x1): (usize, usize), (y0, y1): (usize, usize), zones_x: usize) -> [usize; 4] {
    [y0 * zones_x + x0, y0 * zones_x + x1, y1 * zones_x + x0, y1 * zones_x + x1]
}

/// Mean of [`centred`] over the `n` pixels from `x0` of `extent`.
fn mean_centred(x0: usize, n: usize, extent: usize) -> f64 {
    (x0 as f64 + n as f64 / 2.0) / extent as f64 - 0.5
}

/// Everything precomputed for one (sub-range, pattern, shift) at one window/stride.
#[derive(Debug)]
struct Prepared {
    grid: Grid,
    /// `grid.cols()`
    cols: usize,
    /// mean x̂ of each output column's window, and mean ŷ of each output row's
    window_x_hat: Vec<f64>,
    window_y_hat: Vec<f64>,
    basis: FitBasis,
    /// per-pixel basis planes, the flat field F(x, y) applied: F, F·cos φ_x, F·cos φ_y, then
    /// F·sin φ_x, F·sin φ_y (quadrature); the gradient terms F·x̂, F·ŷ are kernel moments of F
    planes: Vec<QuantPlane>,
    /// packed symmetric Gram inverses per cell, in the chunked layout of `rowfit` (one stream
    /// per output row; `Auto` derives its 3-term fit from the 5-term inverse, so a window whose
    /// 5-term Gram matrix is singular has no fit at all), of the centred gradient terms of
    /// `WindowCentre`. Stored in the configured precision: uncentred, f32 inverses cost the χ²
    /// test of `Auto` its accuracy (measured: 3× more wrong pixels on the tilted plane)
    ginv: std::sync::OnceLock<StoredInverses>,
    precision: Precision,
    /// per grid column / row: the two neighbouring field zones along that axis and the weight of
    /// the second (zone interpolation is separable)
    zone_cols: Vec<(usize, usize, f64)>,
    zone_rows: Vec<(usize, usize, f64)>,
    /// the curve blend's constants of each cell's zones, per band of output rows with the same
    /// two zone rows (a few bands), per column; and each output row's band
    band_zones: Vec<CellZones>,
    band_of_row: Vec<usize>,
    /// zone columns of the calibration
    zones_x: usize,
    /// the calibration curves per field zone, prepared for fast evaluation
    curves: Arc<ZoneCurves>,
    /// the cell's window lies inside the projected field
    inside: Vec<bool>,
    /// the output rows and columns that hold a cell inside the field (empty without one): the
    /// others are rejected unread, and the image columns only their windows cover are not read
    active_rows: std::ops::Range<usize>,
    active_cols: std::ops::Range<usize>,
}

fn unknowns(basis: FitBasis) -> usize {
    match basis {
        FitBasis::KnownPhase => 3,
        FitBasis::Quadrature | FitBasis::KnownPhaseGradient | FitBasis::Auto => 5,
    }
}

fn has_moments(basis: FitBasis) -> bool {
    matches!(basis, FitBasis::KnownPhaseGradient | FitBasis::Auto)
}

impl Prepared {
    fn new(
        pc: &PatternCalibration,
        curves: Arc<ZoneCurves>,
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
        let mut flat = pc.flat_field.plane(w, h);
        // A pixel's own gain (PRNU) multiplies everything it sees, like the flat field.
        if let Some(g) = cal.pixel_gain.as_ref().filter(|g| g.gain.len() == flat.len()) {
            flat.iter_mut().zip(&g.gain).for_each(|(f, &g)| *f *= g);
        }
        let mut pixel_planes = vec![&flat, &cx, &cy];
        if cfg.basis == FitBasis::Quadrature {
            pixel_planes.extend([&sx, &sy]);
        }
        let planes: Vec<QuantPlane> = pixel_planes
            .iter()
            .enumerate()
            .map(|(k, b)| {
                let v: Vec<f64> = if k == 0 {
                    flat.iter().map(|&f| f64::from(f)).collect()
                } else {
                    b.iter().zip(&flat).map(|(&v, &f)| f64::from(v) * f64::from(f)).collect()
                };
                QuantPlane::new(&v)
            })
            .collect();
        let mut inside = Vec::with_capacity(grid.cells());
        for j in 0..grid.rows() {
            for i in 0..grid.cols() {
                inside.push(pc.illuminated.contains_window(grid.x0(i), grid.y0(j), grid.window));
            }
        }
        let (cols, rows) = (grid.cols(), grid.rows());
        let span = |hit: &dyn Fn(usize) -> bool, n: usize| match (0..n).position(hit) {
            Some(a) => a..n - (0..n).rev().position(hit).unwrap_or(0),
            None => 0..0,
        };
        let active_rows = span(&|j| inside[j * cols..][..cols].contains(&true), rows);
        let active_cols = span(&|i| (0..rows).any(|j| inside[j * cols + i]), cols);
        // zone_weights is separable: the x part depends on the grid column only, the y part on the row.
        let axis = |weights: [(usize, f64); 4], zones_x: usize, along_x: bool| {
            let (a, b) = if along_x { (weights[0].0, weights[1].0) } else { (weights[0].0, weights[2].0) };
            let w_second = if along_x { weights[1].1 + weights[3].1 } else { weights[2].1 + weights[3].1 };
            if along_x { (a % zones_x, b % zones_x, w_second) } else { (a / zones_x, b / zones_x, w_second) }
        };
        let zone_cols: Vec<(usize, usize, f64)> = (0..grid.cols())
            .map(|i| {
                axis(
                    zone_weights(grid.centre(i, 0).0, h as f64 / 2.0, w, h, pc.zones_x, pc.zones_y),
                    pc.zones_x,
                    true,
                )
            })
            .collect();
        let zone_rows: Vec<(usize, usize, f64)> = (0..grid.rows())
            .map(|j| {
                axis(
                    zone_weights(w as f64 / 2.0, grid.centre(0, j).1, w, h, pc.zones_x, pc.zones_y),
                    pc.zones_x,
                    false,
                )
            })
            .collect();
        // The zones of a cell depend on its column and its row's two zone rows only.
        let mut bands: Vec<(usize, usize)> = Vec::new();
        let band_of_row = zone_rows
            .iter()
            .map(|&(y0, y1, _)| match bands.iter().position(|&b| b == (y0, y1)) {
                Some(b) => b,
                None => {
                    bands.push((y0, y1));
                    bands.len() - 1
                }
            })
            .collect();
        let band_zones = bands
            .iter()
            .flat_map(|&(y0, y1)| {
                let (zx, curves) = (pc.zones_x, &curves);
                zone_cols.iter().map(move |&(x0, x1, _)| curves.cell_zones(zone_ids((x0, x1), (y0, y1), zx)))
            })
            .collect();
        Self {
            inside,
            active_rows,
            active_cols,
            band_zones,
            band_of_row,
            grid,
            cols: grid.cols(),
            window_x_hat: (0..grid.cols()).map(|i| mean_centred(grid.x0(i), grid.window, w)).collect(),
            window_y_hat: (0..grid.rows()).map(|j| mean_centred(grid.y0(j), grid.window, h)).collect(),
            basis: cfg.basis,
            planes,
            ginv: std::sync::OnceLock::new(),
            precision: cfg.precision,
            zone_cols,
            zone_rows,
            zones_x: pc.zones_x,
            curves,
        }
    }

    /// The packed Gram inverses of every cell, built on first use: multi-shot sets use only the
    /// basis planes, and building the inverses (a box sum of 15 product planes and an inversion
    /// per cell) was most of the cold-start time of a multi-shot cycle.
    fn inverses(&self) -> &StoredInverses {
        self.ginv.get_or_init(|| {
            let (w, h, grid) = (self.grid.width, self.grid.height, self.grid);
            // The Gram matrices come from the quantized basis the kernel actually sums against.
            let mut b64: Vec<Vec<f64>> =
                self.planes.iter().map(|p| (0..w * h).map(|i| p.value(i)).collect()).collect();
            if has_moments(self.basis) {
                let xs: Vec<f64> = (0..w * h).map(|i| b64[0][i] * centred(i % w, w)).collect();
                let ys: Vec<f64> = (0..w * h).map(|i| b64[0][i] * centred(i / w, h)).collect();
                b64.push(xs);
                b64.push(ys);
            }
            let p = unknowns(self.basis);
            debug_assert_eq!(b64.len(), p);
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
            let cols = grid.cols();
            let mut ginv = vec![f64::NAN; grid.rows() * inverse_row_len(cols, m)];
            for cell in 0..grid.cells() {
                let g = &sums[cell * m..][..m];
                let (i, j) = (cell % cols, cell / cols);
                let centred;
                let g = if has_moments(self.basis) {
                    let centre = self.window_centre(j);
                    centred = centre.centre_gram(g, centre.x[i]);
                    &centred[..]
                } else {
                    g
                };
                if let Some(inv) = invert_symmetric(g, p) {
                    for (k, v) in inv.iter().enumerate() {
                        ginv[inverse_index(cols, m, i, j, k)] = *v;
                    }
                }
            }
            match self.precision {
                Precision::F32 => StoredInverses::F32(ginv.iter().map(|&v| v as f32).collect()),
                Precision::F64 => StoredInverses::F64(ginv),
            }
        })
    }

    /// Field-zone interpolation weights of a cell, as [`zone_weights`] gives them.
    fn zones(&self, i: usize, j: usize) -> [(usize, f64); 4] {
        let (x0, x1, ax) = self.zone_cols[i];
        let (y0, y1, ay) = self.zone_rows[j];
        let z = zone_ids((x0, x1), (y0, y1), self.zones_x);
        [(z[0], (1.0 - ax) * (1.0 - ay)), (z[1], ax * (1.0 - ay)), (z[2], (1.0 - ax) * ay), (z[3], ax * ay)]
    }

    fn kernel_basis(&self) -> KernelBasis<'_> {
        KernelBasis { planes: &self.planes, moments: has_moments(self.basis) }
    }

    /// The window sums of the cells of output rows `rows` and columns `cols` of `raw`, one
    /// output row at a time.
    fn window_sums(
        &self,
        raw: &RawMosaic,
        precision: Precision,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
        clip_dn: u16,
        emit: impl FnMut(usize, &[f64]),
    ) {
        let (basis, grid) = (&self.kernel_basis(), &self.grid);
        match precision {
            Precision::F32 => window_sums_rows_clipped::<f32>(raw, basis, grid, rows, cols, clip_dn, emit),
            Precision::F64 => window_sums_rows_clipped::<f64>(raw, basis, grid, rows, cols, clip_dn, emit),
        }
    }

    /// Where the windows of output row `j` lie, for the gradient terms.
    fn window_centre(&self, j: usize) -> WindowCentre<'_> {
        let half = self.grid.window as f64 / 2.0;
        WindowCentre {
            x: &self.window_x_hat,
            y: self.window_y_hat[j],
            half_x: half / self.grid.width as f64,
            half_y: half / self.grid.height as f64,
        }
    }

    /// The fits of the cells `cols` of output row `j` from its planar window sums, into `out`
    /// (the row form of `rowfit::Solve`, which its tests check it against).
    fn fit_row(
        &self,
        (j, cols_fitted): (usize, std::ops::Range<usize>),
        sums: &[f64],
        noise: &NoiseModel,
        gradient_chi2: f64,
        out: &mut RowFits,
    ) {
        let cols = self.cols;
        let k = WindowConsts::new(self.grid.window * self.grid.window);
        let m = packed_len(unknowns(self.basis));
        let ginv = self.inverses().row(j * inverse_row_len(cols, m)..(j + 1) * inverse_row_len(cols, m));
        let model = match self.basis {
            FitBasis::Auto => RowModel::Auto { ginv, chi2: gradient_chi2, centre: self.window_centre(j) },
            b => RowModel::Single {
                unknowns: unknowns(b),
                ginv,
                centre: has_moments(b).then(|| self.window_centre(j)),
            },
        };
        fit_row(model, sums, cols, cols_fitted, &k, noise, out);
    }
}

/// The packed Gram inverses of every cell, as stored.
#[derive(Debug)]
enum StoredInverses {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

impl StoredInverses {
    fn row(&self, range: std::ops::Range<usize>) -> InverseRow<'_> {
        match self {
            Self::F32(v) => InverseRow::F32(&v[range]),
            Self::F64(v) => InverseRow::F64(&v[range]),
        }
    }
}

/// Depth per output cell and the pixel counts, filled cell by cell.
/// (For a row strip: the slices start at cell `first_cell`.)
struct CellMaps<'a> {
    depth: &'a mut [f32],
    sigma: &'a mut [f32],
    first_cell: usize,
    valid: u32,
    signal: u32,
    rejects: RejectCounts,
    /// the cells rejected for too little signal (low SNR, or σ too large): a larger window may
    /// still give them depth
    /// (cell, Some(true): σ too large / Some(false): low SNR / None: valid with σ_z / z above
    /// `target_relative_sigma`), on a dark surface only (see `dark_level`)
    low_signal: Vec<(usize, Option<bool>)>,
    /// per output row: the cells on to the curve, and their blended curve coefficients
    to_judge: Vec<usize>,
    coeffs: Vec<BlendCoeffs>,
}

impl<'a> CellMaps<'a> {
    fn new(depth: &'a mut [f32], sigma: &'a mut [f32], first_cell: usize) -> Self {
        let (to_judge, coeffs) = (Vec::new(), Vec::new());
        Self {
            depth,
            sigma,
            first_cell,
            valid: 0,
            signal: 0,
            rejects: RejectCounts::default(),
            low_signal: Vec::new(),
            to_judge,
            coeffs,
        }
    }

    /// Record one cell: `signal` when it had pattern signal, its depth and σ when accepted.
    fn record(
        &mut self,
        grid: &Grid,
        (i, j): (usize, usize),
        cell: usize,
        signal: bool,
        out: Option<(f64, f64)>,
    ) {
        let n_px = grid.block_pixels_at(i, j) as u32;
        if signal {
            self.signal += n_px;
        }
        if let Some((z, s)) = out {
            self.valid += n_px;
            self.depth[cell - self.first_cell] = z as f32;
            self.sigma[cell - self.first_cell] = s as f32;
        }
    }
}

impl RejectCounts {
    fn add(&mut self, o: &Self) {
        self.low_snr += o.low_snr;
        self.residual += o.residual;
        self.saturated += o.saturated;
        self.out_of_range += o.out_of_range;
        self.contrast += o.contrast;
        self.sigma += o.sigma;
        self.singular += o.singular;
        self.outside_field += o.outside_field;
    }
}

/// A checked multi-shot set: its frames in shift order, their mosaics and bases.
struct MultishotSetup<'f> {
    frames: Vec<&'f RawFrame>,
    raws: Vec<RawMosaic<'f>>,
    bases: Vec<Arc<Prepared>>,
    /// the ADC maximum (saturated samples sit there)
    max: f32,
    /// the frame with the highest sequence number (the result's header)
    last: &'f RawFrame,
}

/// Buffers of the multi-shot fast path, kept from set to set.
#[derive(Debug, Default)]
struct MultishotScratch {
    kernel: multishot::Scratch,
    fits: RowFits,
}

/// The pooled fit of a multi-shot window from the window sums of its per-pixel channels
/// (`multishot::ch` order; the first 11 are all it reads).
struct PoolConsts {
    /// pixels per window
    n: f64,
    /// residual degrees of freedom of the window's per-pixel fits
    dof: f64,
    spatial_test: bool,
}

impl PoolConsts {
    fn new(grid: &Grid, shots: usize) -> Self {
        let n = (grid.window * grid.window) as f64;
        Self { n, dof: (shots as f64 - 3.0) * n, spatial_test: grid.window > 1 }
    }

    fn fit(&self, s: &[f64]) -> CellFit {
        let n = self.n;
        // Pooling assumes one (A_x : A_y) direction across the window, scaled by albedo.
        // Across a depth edge the per-pixel pairs point two ways: their spread
        // orthogonal to the pooled direction, against its noise, exposes the mixture
        // that the per-pixel temporal residual cannot see.
        // (no overflow at these magnitudes: hypot's care cost 1 % of a set)
        let norm = (s[0] * s[0] + s[1] * s[1]).sqrt();
        let spatial_ratio = if self.spatial_test && norm > 0.0 {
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
        CellFit {
            dc,
            a_x: ax,
            a_y: ay,
            var_sum: v11 + v22 + 2.0 * v12,
            var_q: dqx * dqx * v11 + dqy * dqy * v22 + 2.0 * dqx * dqy * v12,
            // With K = 3 the per-pixel fit is exact and carries no residual information.
            residual_ratio: spatial_ratio.max(if self.dof > 0.0 { s[6] / self.dof } else { 0.0 }),
            // Multi-shot does not refit without clipped samples (a clipped shot biases that
            // pixel's fit): any clipped sample rejects the window, whatever the single-shot
            // `max_saturated_fraction` allows.
            saturated: if s[7] > 0.0 { f64::INFINITY } else { 0.0 },
            mean: dc,
            residual_var: f64::NAN,
            // per-pixel fits: no gradient terms
            level_variation: 0.0,
        }
    }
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

impl RejectCounts {
    /// The counts with their reasons' names, for diagnostics.
    pub fn by_reason(&self) -> [(&'static str, u32); 8] {
        [
            ("low_snr", self.low_snr),
            ("residual", self.residual),
            ("saturated", self.saturated),
            ("out_of_range", self.out_of_range),
            ("contrast", self.contrast),
            ("sigma", self.sigma),
            ("singular", self.singular),
            ("outside_field", self.outside_field),
        ]
    }

    /// Cells rejected, all reasons.
    pub fn total(&self) -> u64 {
        self.by_reason().iter().map(|&(_, n)| u64::from(n)).sum()
    }

    /// "outside_field 1200, low_snr 31" (non-zero reasons, most first), or "none".
    pub fn describe(&self) -> String {
        let mut reasons: Vec<(&str, u32)> = self.by_reason().into_iter().filter(|&(_, n)| n > 0).collect();
        reasons.sort_by_key(|&(_, n)| std::cmp::Reverse(n));
        if reasons.is_empty() {
            return "none".into();
        }
        reasons.iter().map(|(r, n)| format!("{r} {n}")).collect::<Vec<_>>().join(", ")
    }
}

fn pattern_calibration<'a>(
    cal: &'a Calibration,
    frame: &RawFrame,
) -> Result<&'a PatternCalibration, DepthError> {
    cal.pattern(frame.subrange, frame.pattern_id).ok_or_else(|| DepthError::NotCalibrated {
        sequence: frame.sequence,
        subrange: frame.subrange,
        pattern_id: frame.pattern_id,
        pattern_shift: frame.pattern_shift,
        calibrated: cal.describe(),
    })
}

/// The estimator: a calibration plus knobs, with per-pattern precomputation cached.
#[derive(Debug)]
pub struct Estimator {
    cal: Arc<Calibration>,
    cfg: EstimatorConfig,
    prepared: HashMap<(u8, u16, u8, usize), Arc<Prepared>>,
    /// the zone curves per (sub-range, pattern), shared by its shifts and windows
    zone_curves: HashMap<(u8, u16), Arc<ZoneCurves>>,
    /// multi-shot: the fast path's row buffers, kept from set to set
    multishot_scratch: MultishotScratch,
    /// rejection counts of the last frame
    pub last_rejects: RejectCounts,
    /// share of the last single-shot frame's valid cells whose σ the scatter check scaled up
    pub last_sigma_scaled_fraction: f64,
}

impl Estimator {
    /// Validate the config against the calibration.
    pub fn new(cal: Arc<Calibration>, cfg: EstimatorConfig) -> Result<Self, DepthError> {
        cfg.validate()?;
        Ok(Self {
            cal,
            cfg,
            prepared: HashMap::new(),
            zone_curves: HashMap::new(),
            multishot_scratch: MultishotScratch::default(),
            last_rejects: RejectCounts::default(),
            last_sigma_scaled_fraction: 0.0,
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
        self.window_for(frame.subrange, frame.pattern_id, frame.pattern_shift)
    }

    fn window_for(&self, subrange: u8, pattern_id: u16, pattern_shift: u8) -> usize {
        let period = self
            .cal
            .pattern(subrange, pattern_id)
            .and_then(|pc| pc.shifts.iter().find(|s| s.shift == pattern_shift))
            .map_or(0.0, |s| s.grating_x.period_px().max(s.grating_y.period_px()));
        let w = self.cfg.window_px.max((self.cfg.min_window_periods * period).ceil() as usize);
        w.min(self.cal.sensor.nir_width().min(self.cal.sensor.nir_height()))
    }

    /// The fitted level below which a surface counts as dark for `max_window_scale`: within a
    /// few offsets (`max_offset_dn`) of the black level. There σ comes from too few photons,
    /// which a larger window gathers; elsewhere a large σ comes from the curve's slope at the
    /// ends of its interval, which it does not fix (and retrying those cost a second pass over
    /// most frames of a cluttered scene).
    fn dark_level(&self) -> f64 {
        4.0 * self.cfg.max_offset_dn
    }

    fn prepared(&mut self, frame: &RawFrame, window: usize) -> Result<(Arc<Prepared>, usize), DepthError> {
        self.prepared_for((frame.subrange, frame.pattern_id, frame.pattern_shift), window, frame.sequence)
    }

    /// The precomputation of one (sub-range, pattern, shift) at one window, built on first use.
    fn prepared_for(
        &mut self,
        (subrange, pattern_id, pattern_shift): (u8, u16, u8),
        window: usize,
        sequence: u64,
    ) -> Result<(Arc<Prepared>, usize), DepthError> {
        let key = (subrange, pattern_id, pattern_shift, window);
        let not_cal = || DepthError::NotCalibrated {
            sequence,
            subrange,
            pattern_id,
            pattern_shift,
            calibrated: self.cal.describe(),
        };
        let pc = self.cal.pattern(subrange, pattern_id).ok_or_else(not_cal)?;
        let shift = pc.shifts.iter().position(|s| s.shift == pattern_shift).ok_or_else(not_cal)?;
        if let Some(p) = self.prepared.get(&key) {
            return Ok((p.clone(), shift));
        }
        let curves = self
            .zone_curves
            .entry((subrange, pattern_id))
            .or_insert_with(|| Arc::new(ZoneCurves::new(&pc.curves)))
            .clone();
        let p = Arc::new(Prepared::new(pc, curves, shift, &self.cal, &self.cfg, window));
        self.prepared.insert(key, p.clone());
        Ok((p, shift))
    }

    /// Build, before the first frame, what the first frames of every calibrated (sub-range,
    /// pattern, shift) would otherwise build on arrival: the basis planes at the single-shot and
    /// multi-shot windows, and the single-shot Gram inverses when `single_shot`. A live node
    /// calls this at start, so its first cycle is not seconds late (and not estimated from a
    /// backlog). Returns how many precomputations were built. The larger window tried on dark
    /// surfaces is still built on first use.
    pub fn warm_up(&mut self, single_shot: bool, multi_shot: bool) -> usize {
        let keys: Vec<(u8, u16, u8)> = self
            .cal
            .subranges
            .iter()
            .flat_map(|s| {
                s.patterns
                    .iter()
                    .flat_map(move |p| p.shifts.iter().map(move |sh| (s.subrange, p.pattern_id, sh.shift)))
            })
            .collect();
        let before = self.prepared.len();
        for key in keys {
            // the keys come from the calibration, so these cannot be "not calibrated"
            if single_shot
                && let Ok((prep, _)) = self.prepared_for(key, self.window_for(key.0, key.1, key.2), 0)
            {
                prep.inverses();
            }
            if multi_shot {
                let _ = self.prepared_for(key, self.cfg.multishot_window_px, 0);
            }
        }
        self.prepared.len() - before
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
        let cols = prep.grid.cols();
        let mut fits = Vec::with_capacity(prep.grid.cells());
        let (noise, chi2) = (self.cal.noise, self.cfg.gradient_chi2);
        let mut row_fits = RowFits::default();
        prep.window_sums(
            &raw,
            self.cfg.precision,
            0..prep.grid.rows(),
            0..cols,
            raw.max_value(),
            |j, row| {
                prep.fit_row((j, 0..cols), row, &noise, chi2, &mut row_fits);
                fits.extend((0..cols).map(|i| row_fits.get(i)));
            },
        );
        Ok((prep.grid, fits))
    }

    /// Depth of one raw frame: the fused window-sum kernel feeds fit, rejection rules and curve
    /// one output row at a time, so no full-resolution intermediate plane is ever stored. With
    /// `threads` > 1 the output rows are cut into that many strips, one per thread.
    pub fn estimate(&mut self, frame: &RawFrame) -> Result<SubrangeDepth, DepthError> {
        let raw = RawMosaic::from_raw_frame(frame)?;
        self.check_geometry(frame, &raw)?;
        let window = self.effective_window(frame);
        let (prep, _) = self.prepared(frame, window)?;
        let cal = self.cal.clone();
        let pc = pattern_calibration(&cal, frame)?;
        let grid = prep.grid;
        let (mut depth, mut sigma) = (vec![f32::NAN; grid.cells()], vec![f32::NAN; grid.cells()]);
        let clip_dn = clip::clip_level(&raw);
        let strips = self.cfg.threads.clamp(1, grid.rows());
        let per_strip = grid.rows().div_ceil(strips);
        let this = &*self;
        let parts: Vec<CellMaps> = std::thread::scope(|scope| {
            let mut handles = Vec::new();
            let mut pieces =
                depth.chunks_mut(per_strip * grid.cols()).zip(sigma.chunks_mut(per_strip * grid.cols()));
            let mut mine = None;
            for k in 0..strips {
                let Some((d, s)) = pieces.next() else { break };
                let rows = k * per_strip..((k + 1) * per_strip).min(grid.rows());
                let mut maps = CellMaps::new(d, s, rows.start * grid.cols());
                let (prep, raw) = (&prep, &raw);
                if k == 0 {
                    // the calling thread does the first strip
                    mine = Some((rows, maps));
                    continue;
                }
                handles.push(scope.spawn(move || {
                    this.estimate_rows(raw, prep, rows, 0..usize::MAX, clip_dn, &mut maps);
                    maps
                }));
            }
            let mut parts = Vec::new();
            if let Some((rows, mut maps)) = mine {
                this.estimate_rows(&raw, &prep, rows, 0..usize::MAX, clip_dn, &mut maps);
                parts.push(maps);
            }
            parts.extend(handles.into_iter().filter_map(|h| h.join().ok()));
            parts
        });
        let (mut valid, mut signal, mut rejects) = (0, 0, RejectCounts::default());
        let mut low_signal = Vec::new();
        for p in &parts {
            valid += p.valid;
            signal += p.signal;
            rejects.add(&p.rejects);
            low_signal.extend_from_slice(&p.low_signal);
        }
        drop(parts);
        let wide = (window * self.cfg.max_window_scale)
            .min(self.cal.sensor.nir_width().min(self.cal.sensor.nir_height()));
        if wide > window {
            let candidates = low_signal;
            if !candidates.is_empty() {
                let (wide_depth, wide_sigma) =
                    self.estimate_cells(frame, &raw, wide, clip_dn, &candidates)?;
                for &(c, why) in &candidates {
                    let (z, s) = (wide_depth[c], wide_sigma[c]);
                    if !z.is_finite() || !(why.is_some() || s < sigma[c]) {
                        continue;
                    }
                    let px = grid.block_pixels(c) as u32;
                    match why {
                        Some(true) => {
                            rejects.sigma -= 1;
                            valid += px;
                        }
                        Some(false) => {
                            rejects.low_snr -= 1;
                            valid += px;
                            signal += px;
                        }
                        None => {}
                    }
                    (depth[c], sigma[c]) = (z, s);
                }
            }
        }
        self.last_rejects = rejects;
        let window_cells = window.div_ceil(grid.stride);
        let (scaled, with_depth) = crate::scatter::scale_sigma_by_scatter(
            grid.cols(),
            grid.rows(),
            window_cells,
            self.cfg.scatter_radius_windows * window_cells,
            &depth,
            &mut sigma,
        );
        self.last_sigma_scaled_fraction = scaled as f64 / with_depth.max(1) as f64;
        Ok(self.result(frame, pc, &grid, &depth, &sigma, valid, signal))
    }

    /// Depth and σ of the cells `cells` of a frame through `window` (NaN elsewhere and where
    /// rejected): the output rows that hold them, between the first and last column that does.
    fn estimate_cells(
        &mut self,
        frame: &RawFrame,
        raw: &RawMosaic,
        window: usize,
        clip_dn: u16,
        cells: &[(usize, Option<bool>)],
    ) -> Result<(Vec<f32>, Vec<f32>), DepthError> {
        let (prep, _) = self.prepared(frame, window)?;
        let (grid, cols) = (prep.grid, prep.cols);
        let (mut depth, mut sigma) = (vec![f32::NAN; grid.cells()], vec![f32::NAN; grid.cells()]);
        let mut rows = vec![None::<(usize, usize)>; grid.rows()];
        for &(c, _) in cells {
            let (i, j) = (c % cols, c / cols);
            let r = rows[j].get_or_insert((i, i + 1));
            *r = (r.0.min(i), r.1.max(i + 1));
        }
        // runs of consecutive rows with candidates, each over the union of their columns
        let mut j = 0;
        while j < rows.len() {
            let Some(first) = rows[j] else {
                j += 1;
                continue;
            };
            let (start, mut span) = (j, first);
            while j + 1 < rows.len() {
                let Some(next) = rows[j + 1] else { break };
                span = (span.0.min(next.0), span.1.max(next.1));
                j += 1;
            }
            let run = start..j + 1;
            let mut maps = CellMaps::new(
                &mut depth[run.start * cols..run.end * cols],
                &mut sigma[run.start * cols..run.end * cols],
                run.start * cols,
            );
            self.estimate_rows(raw, &prep, run, span.0..span.1, clip_dn, &mut maps);
            j += 1;
        }
        Ok((depth, sigma))
    }

    /// Fit, judge and record the cells of output rows `rows`.
    fn estimate_rows(
        &self,
        raw: &RawMosaic,
        prep: &Prepared,
        rows: std::ops::Range<usize>,
        cols: std::ops::Range<usize>,
        clip_dn: u16,
        maps: &mut CellMaps,
    ) {
        let (noise, chi2) = (self.cal.noise, self.cfg.gradient_chi2);
        // Rows and columns without a cell inside the projected field are rejected unread.
        let active = rows.start.max(prep.active_rows.start)..rows.end.min(prep.active_rows.end);
        let skipped = rows.len() - active.len();
        maps.rejects.outside_field += u32::try_from(skipped * prep.cols).unwrap_or(u32::MAX);
        let mut fits = RowFits::default();
        let cols = cols.start.max(prep.active_cols.start)..cols.end.min(prep.active_cols.end);
        if cols.is_empty() {
            return;
        }
        let mut row_buf = Vec::new();
        let mut emit = |j: usize, row: &[f64]| {
            // Every active cell is solved (branch-free, vectorized); outside the projected field
            // the answer is discarded unseen.
            prep.fit_row((j, cols.clone()), row, &noise, chi2, &mut fits);
            // Windows with clipped samples (rare outside over-exposed frames): fitted again
            // without them, or rejected as saturated when too few are left.
            for i in cols.clone() {
                let clipped = fits.saturated[i];
                if fits.ok[i] && clipped > 0.0 && clipped <= self.cfg.max_saturated_fraction {
                    match clip::refit_unclipped(
                        raw,
                        &prep.grid,
                        &prep.planes,
                        (i, j),
                        clip_dn,
                        &noise,
                        &mut row_buf,
                    ) {
                        clip::Refit::Fit(f) => fits.set(i, &f),
                        clip::Refit::TooFew => fits.saturated[i] = 1.0,
                        clip::Refit::Singular => fits.ok[i] = false,
                    }
                }
            }
            self.conclude_row(prep, j, &fits, maps);
        };
        prep.window_sums(raw, self.cfg.precision, active, cols.clone(), clip_dn, &mut emit);
    }

    /// Check a multi-shot set (≥ 3 frames of one sub-range and pattern, no shift twice, each
    /// frame's geometry and lens) and prepare its bases, in shift order.
    fn multishot_setup<'f>(&mut self, frames: &[&'f RawFrame]) -> Result<MultishotSetup<'f>, DepthError> {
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
        // In shift order, so what is cached per set does not depend on the order of the frames.
        let mut sorted: Vec<&'f RawFrame> = frames.to_vec();
        sorted.sort_unstable_by_key(|f| f.pattern_shift);
        let (mut raws, mut bases) = (Vec::with_capacity(k), Vec::with_capacity(k));
        let mut max = 0.0f32;
        for &f in &sorted {
            let raw = RawMosaic::from_raw_frame(f)?;
            self.check_geometry(f, &raw)?;
            max = f32::from(raw.max_value());
            let (prep, _) = self.prepared(f, self.cfg.multishot_window_px)?;
            raws.push(raw);
            bases.push(prep);
        }
        let last = frames.iter().max_by_key(|f| f.sequence).copied().unwrap_or(first);
        Ok(MultishotSetup { frames: sorted, raws, bases, max, last })
    }

    /// The depth map of a multi-shot set from its pooled window fits.
    fn multishot_result(
        &self,
        setup: &MultishotSetup,
        fits: impl FnOnce(&Self, &mut CellMaps),
    ) -> Result<(SubrangeDepth, RejectCounts), DepthError> {
        let grid = setup.bases[0].grid;
        let (mut depth, mut sigma) = (vec![f32::NAN; grid.cells()], vec![f32::NAN; grid.cells()]);
        let mut maps = CellMaps::new(&mut depth, &mut sigma, 0);
        fits(self, &mut maps);
        let (valid, signal, rejects) = (maps.valid, maps.signal, maps.rejects);
        let last = setup.last;
        let pc = pattern_calibration(&self.cal, last)?;
        let mut result = self.result(last, pc, &grid, &depth, &sigma, valid, signal);
        result.first_sequence = setup.frames.iter().map(|f| f.sequence).min().unwrap_or(last.sequence);
        result.shot_count = u8::try_from(setup.frames.len()).unwrap_or(u8::MAX);
        Ok((result, rejects))
    }

    /// Multi-shot depth from K phase-shifted frames of one sub-range and pattern: amplitudes are
    /// fitted per pixel across the frames (texture stays put while the pattern moves, so albedo
    /// and modulation separate), then pooled over `multishot_window_px` windows. The pooled q is
    /// an albedo-weighted mean of per-pixel contrast differences, so NIR texture cancels.
    ///
    /// The streamed fast path of [`crate::multishot`]; [`Estimator::estimate_multishot_reference`]
    /// is the plain form it is tested against.
    pub fn estimate_multishot(&mut self, frames: &[&RawFrame]) -> Result<SubrangeDepth, DepthError> {
        let setup = self.multishot_setup(frames)?;
        let mut scratch = std::mem::take(&mut self.multishot_scratch);
        let prep = &setup.bases[0];
        let shots: Vec<ShotBasis> =
            setup.bases.iter().map(|p| ShotBasis { cos_x: &p.planes[1], cos_y: &p.planes[2] }).collect();
        let inputs = SetInputs {
            frames: &setup.raws,
            shots: &shots,
            flat: &prep.planes[0],
            noise: self.cal.noise,
            max: setup.max,
        };
        let pool = PoolConsts::new(&prep.grid, setup.frames.len());
        let result = self.multishot_result(&setup, |this, maps| {
            let grid = &prep.grid;
            // Rows and columns without a cell inside the projected field are rejected unread.
            let skipped = grid.rows() - prep.active_rows.len();
            maps.rejects.outside_field += u32::try_from(skipped * prep.cols).unwrap_or(u32::MAX);
            let cols = prep.active_cols.clone();
            let mut fits = std::mem::take(&mut scratch.fits);
            multishot::window_sums(
                &inputs,
                grid,
                prep.active_rows.clone(),
                cols.clone(),
                &mut scratch.kernel,
                |j, sums| {
                    fits.clear(prep.cols);
                    for (c, i) in cols.clone().enumerate() {
                        let s = &sums[c * multishot::CHANNELS..][..multishot::CHANNELS];
                        if s[multishot::SINGULAR] == 0.0 {
                            fits.set(i, &pool.fit(s));
                        }
                    }
                    this.conclude_row(prep, j, &fits, maps);
                },
            );
            scratch.fits = fits;
        });
        self.multishot_scratch = scratch;
        let (result, rejects) = result?;
        self.last_rejects = rejects;
        Ok(result)
    }

    /// The plain f64 form of [`Estimator::estimate_multishot`], the oracle its fast path is
    /// tested against: per-pixel planes at NIR resolution, per-pixel f64 inverses built on every
    /// call, the RSS as Σ I² − β·b, and the window sums of [`box_sums_reference`].
    pub fn estimate_multishot_reference(
        &mut self,
        frames: &[&RawFrame],
    ) -> Result<SubrangeDepth, DepthError> {
        let setup = self.multishot_setup(frames)?;
        let k = setup.frames.len();
        let bases = &setup.bases;
        let (w, h) = (self.cal.sensor.nir_width(), self.cal.sensor.nir_height());
        let npx = w * h;
        let planes: Vec<Vec<f32>> = setup.raws.iter().map(|r| r.nir_plane()).collect();
        let max = setup.max;
        let noise = self.cal.noise;
        let f0 = &bases[0].planes[0];
        // Per-pixel planes: A_x, A_y, DC, σ²·G⁻¹ (11, 22, 12), RSS/σ², saturated count,
        // A_x², A_y², A_x·A_y; DC is NaN where the pixel's fit is singular.
        let mut out = vec![vec![0.0f64; npx]; 11];
        for px in 0..npx {
            let (mut g, mut b, mut s2, mut sat) = ([0.0f64; 6], [0.0f64; 3], 0.0, 0.0);
            for (plane, prep) in planes.iter().zip(bases) {
                let f = [prep.planes[0].value(px), prep.planes[1].value(px), prep.planes[2].value(px)];
                let i = f64::from(plane[px]);
                for r in 0..3 {
                    b[r] += f[r] * i;
                    for c in 0..=r {
                        g[idx(r, c)] += f[r] * f[c];
                    }
                }
                s2 += i * i;
                sat += f64::from(u8::from(plane[px] >= max));
            }
            let Some(gi) = invert_sym3(&g) else {
                out[2][px] = f64::NAN;
                continue;
            };
            let beta: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| gi[idx(r, c)] * b[c]).sum());
            let rss = (s2 - (0..3).map(|r| beta[r] * b[r]).sum::<f64>()).max(0.0);
            let var = noise.variance(beta[0] * f0.value(px));
            let values = [
                beta[1],
                beta[2],
                beta[0],
                var * gi[idx(1, 1)],
                var * gi[idx(2, 2)],
                var * gi[idx(1, 2)],
                rss / var,
                sat,
                beta[1] * beta[1],
                beta[2] * beta[2],
                beta[1] * beta[2],
            ];
            for (plane, v) in out.iter_mut().zip(values) {
                plane[px] = v;
            }
        }
        let grid = bases[0].grid;
        let refs: Vec<&[f64]> = out.iter().map(|v| v.as_slice()).collect();
        let mut sums = vec![0.0; grid.cells() * 11];
        box_sums_reference(&refs, &grid, &mut sums);
        let pool = PoolConsts::new(&grid, k);
        let prep = &bases[0];
        let cols = grid.cols();
        let (result, rejects) = self.multishot_result(&setup, |this, maps| {
            for cell in 0..grid.cells() {
                let s = &sums[cell * 11..][..11];
                // a singular pixel in the window: no fit
                let fit = s[2].is_finite().then(|| pool.fit(s));
                this.conclude(prep, (cell % cols, cell / cols), fit.as_ref(), maps);
            }
        })?;
        self.last_rejects = rejects;
        Ok(result)
    }
    #[allow(clippy::too_many_arguments)]
    fn result(
        &self,
        frame: &RawFrame,
        pc: &PatternCalibration,
        g: &Grid,
        depth_m: &[f32],
        sigma_m: &[f32],
        valid_pixels: u32,
        signal_pixels: u32,
    ) -> SubrangeDepth {
        let cell_px = u16::try_from(g.stride).unwrap_or(u16::MAX);
        let geometry = (g.width as u32, g.height as u32, cell_px);
        SubrangeDepth {
            lens_power_dpt: frame.lens_power_dpt,
            first_sequence: frame.sequence,
            last_sequence: frame.sequence,
            min_depth_m: pc.depth_range_m.0 as f32,
            max_depth_m: pc.depth_range_m.1 as f32,
            valid_pixels,
            signal_pixels,
            ..SubrangeDepth::from_cells(frame.header.clone(), frame.subrange, geometry, depth_m, sigma_m)
        }
    }

    /// Judge one cell's fit and record the answer (depth or the reason there is none).
    fn conclude(&self, prep: &Prepared, (i, j): (usize, usize), fit: Option<&CellFit>, maps: &mut CellMaps) {
        // (the column count is kept: Grid::cols is an integer division, too slow per cell)
        let cell = j * prep.cols + i;
        let pre = fit.map_or_else(PretestFields::default, CellFit::pretest_fields);
        let (verdict, signal) = self.pretest(prep.inside[cell], fit.is_some(), &pre);
        // (without a fit the verdict is never `Curve`, so the default fields are never read)
        let curve = fit.map_or_else(CurveFields::default, CellFit::curve_fields);
        self.finish(prep, (i, j), verdict, signal, &curve, maps);
    }

    avx2_twin! {
        /// [`Estimator::conclude`] for every cell of output row `j`, reading the fields each test
        /// needs straight from the row's arrays (building a whole `CellFit` per cell cost a quarter
        /// of the per-cell time).
        fn conclude_row, conclude_row_avx2 => conclude_row_any(&self, prep: &Prepared, j: usize, fits: &RowFits,
        maps: &mut CellMaps)
    }

    #[inline(always)]
    fn conclude_row_any(&self, prep: &Prepared, j: usize, fits: &RowFits, maps: &mut CellMaps) {
        let cols = prep.cols;
        let inside = &prep.inside[j * cols..][..cols];
        let (ok, dc, a_x, a_y) = (&fits.ok[..cols], &fits.dc[..cols], &fits.a_x[..cols], &fits.a_y[..cols]);
        let (var_sum, var_q) = (&fits.var_sum[..cols], &fits.var_q[..cols]);
        let (q, sd_q) = (&fits.q[..cols], &fits.sd_q[..cols]);
        let (saturated, residual_ratio, level_variation) =
            (&fits.saturated[..cols], &fits.residual_ratio[..cols], &fits.level_variation[..cols]);
        // Three passes: the tests before the curve, then the curve's blend for the cells that
        // passed them, then its evaluation and the tests after it. With its sums stored, the
        // blend vectorizes; used in place by scalar code, it stayed scalar (measured: the
        // blend was most of the judged cells' time, and this saves ~0.1 ms per frame).
        let mut to_judge = std::mem::take(&mut maps.to_judge);
        to_judge.clear();
        for i in 0..cols {
            let pre = PretestFields {
                saturated: saturated[i],
                a_x: a_x[i],
                a_y: a_y[i],
                var_sum: var_sum[i],
                residual_ratio: residual_ratio[i],
                level_variation: level_variation[i],
            };
            let (verdict, signal) = self.pretest(inside[i], ok[i], &pre);
            if verdict == Pretest::Curve {
                to_judge.push(i);
            } else {
                // Too little signal for this window, but enough for the larger one (its SNR
                // grows with its side): a candidate for it. Below that, a larger window would
                // be rejected too, so it is not tried (most such cells see no pattern at all).
                let wide_snr = self.cfg.min_snr / self.cfg.max_window_scale as f64;
                if verdict == Pretest::LowSnr
                    && dc[i] < self.dark_level()
                    && has_signal(pre.a_x, pre.a_y, pre.var_sum, wide_snr)
                {
                    maps.low_signal.push((j * cols + i, Some(false)));
                }
                // (the curve fields are read only for the verdict `Curve`)
                self.finish(prep, (i, j), verdict, signal, &CurveFields::default(), maps);
            }
        }
        let mut coeffs = std::mem::take(&mut maps.coeffs);
        coeffs.resize(to_judge.len(), BlendCoeffs::default());
        let margin_sigmas = self.cfg.interval_sigma;
        let band = &prep.band_zones[prep.band_of_row[j] * cols..][..cols];
        for (c, &i) in coeffs.iter_mut().zip(&to_judge) {
            prep.curves.blend_coeffs_in(&band[i], q[i], margin_sigmas * sd_q[i], &prep.zones(i, j), c);
        }
        for (c, &i) in coeffs.iter().zip(&to_judge) {
            let curve =
                CurveFields { dc: dc[i], a_x: a_x[i], a_y: a_y[i], var_q: var_q[i], q: q[i], sd_q: sd_q[i] };
            let blend = prep.curves.eval_blend(q[i], margin_sigmas * sd_q[i], || prep.zones(i, j), c);
            let sigma_rejects = maps.rejects.sigma;
            let out = after_curve(&self.cfg, &curve, blend, &mut maps.rejects);
            if dc[i] < self.dark_level() {
                if maps.rejects.sigma != sigma_rejects {
                    maps.low_signal.push((j * cols + i, Some(true)));
                } else if out.is_some_and(|(z, s)| s > self.cfg.target_relative_sigma * z) {
                    maps.low_signal.push((j * cols + i, None));
                }
            }
            // (a cell on to the curve has signal: the signal test is one before it)
            maps.record(&prep.grid, (i, j), j * cols + i, true, out);
        }
        maps.to_judge = to_judge;
        maps.coeffs = coeffs;
    }

    /// The tests before the curve, in order: the cell's window inside the projected field, a
    /// fit at all (`fitted` false: singular window), saturation, signal, the fit's residual and
    /// the level's variation across the window. And whether the cell has pattern signal.
    #[inline(always)]
    fn pretest(&self, inside: bool, fitted: bool, f: &PretestFields) -> (Pretest, bool) {
        let c = &self.cfg;
        let signal = inside && fitted && has_signal(f.a_x, f.a_y, f.var_sum, c.min_snr);
        let verdict = if !inside {
            Pretest::OutsideField
        } else if !fitted {
            Pretest::Singular
        } else if f.saturated > c.max_saturated_fraction {
            Pretest::Saturated
        } else if !signal {
            Pretest::LowSnr
        } else if !(f.residual_ratio <= c.max_residual_ratio && f.level_variation <= c.max_level_variation) {
            Pretest::Residual
        } else {
            Pretest::Curve
        };
        (verdict, signal)
    }

    /// Count the verdict of the tests before the curve, apply the curve to a cell that passed
    /// them, and record the cell.
    #[inline(always)]
    fn finish(
        &self,
        prep: &Prepared,
        (i, j): (usize, usize),
        verdict: Pretest,
        signal: bool,
        curve: &CurveFields,
        maps: &mut CellMaps,
    ) {
        let rejects = &mut maps.rejects;
        let out = match verdict {
            Pretest::Curve => self.judge(curve, &prep.curves, &prep.zones(i, j), rejects),
            Pretest::OutsideField => {
                rejects.outside_field += 1;
                None
            }
            Pretest::Singular => {
                rejects.singular += 1;
                None
            }
            Pretest::Saturated => {
                rejects.saturated += 1;
                None
            }
            Pretest::LowSnr => {
                rejects.low_snr += 1;
                None
            }
            Pretest::Residual => {
                rejects.residual += 1;
                None
            }
        };
        maps.record(&prep.grid, (i, j), j * prep.cols + i, signal, out);
    }

    /// The curve and the rejection rules after it: (depth m, σ m) or None. q and σ_q come with
    /// the fit, and the tests after the curve use one division (this runs for most cells of
    /// every frame). A row of cells takes the same steps in passes (`conclude_row`).
    #[inline(always)]
    fn judge(
        &self,
        f: &CurveFields,
        curves: &ZoneCurves,
        zones: &[(usize, f64); 4],
        rejects: &mut RejectCounts,
    ) -> Option<(f64, f64)> {
        // (a negative or NaN variance gets no margin here, and fails the σ test after it)
        let blend = curves.blend(f.q, self.cfg.interval_sigma * f.sd_q, zones);
        after_curve(&self.cfg, f, blend, rejects)
    }
}

/// The rejection rules after the curve under `c`, on a cell's fields `f` and curve `blend`:
/// (depth m, σ m), or None with the reason counted in `rejects`.
#[inline(always)]
fn after_curve(
    c: &EstimatorConfig,
    f: &CurveFields,
    blend: ZoneBlend,
    rejects: &mut RejectCounts,
) -> Option<(f64, f64)> {
    let (sum, sd_q) = (f.a_x + f.a_y, f.sd_q);
    let (v, dv, cexp, wsum) = (blend.vergence, blend.slope, blend.contrast, blend.weight);
    // At least half of the interpolation weight must come from zones whose calibrated
    // interval holds this q; otherwise the answer would be an extrapolation.
    if wsum < 0.5 {
        rejects.out_of_range += 1;
        return None;
    }
    // The weighted means are v/wsum, dv/wsum, cexp/wsum; the contrast ratio
    // (sum/dc)/(cexp/wsum) = num/den must lie in [min, max], tested without dividing. A
    // ratio that is not a finite number (zero or infinite den, infinite num) fails, even
    // against `contrast_ratio_max = inf`.
    let (num, den) = (sum * wsum, f.dc * cexp);
    // (the lower bound with up to `max_offset_dn` of the level taken as offset)
    let den_lo = if f.dc > 0.0 && cexp > 0.0 { (f.dc - c.max_offset_dn).max(0.0) * cexp } else { den };
    let (lo, hi) = (c.contrast_ratio_min * den_lo, c.contrast_ratio_max * den);
    let in_ratio = num.is_finite()
        && den.is_finite()
        && if den > 0.0 { num >= lo && num <= hi } else { den < 0.0 && num <= lo && num >= hi };
    if !in_ratio {
        rejects.contrast += 1;
        return None;
    }
    if !(v > 0.0) {
        rejects.out_of_range += 1;
        return None;
    }
    // σ_z = |dv/wsum|·σ_q·z² with z = wsum/v, so σ_z ≤ max·z is |dv|·σ_q ≤ max·v (v > 0):
    // tested before dividing, so the division is off the chain the verdict waits on.
    // Unclamped variance: a NaN or negative one must fail, not pass with σ = 0.
    let spread = dv.abs() * sd_q;
    if !(f.var_q >= 0.0 && spread <= c.max_relative_sigma * v) {
        rejects.sigma += 1;
        return None;
    }
    let inv_v = 1.0 / v;
    let z = wsum * inv_v;
    let sigma_z = spread * z * inv_v;
    if !(z.is_finite() && sigma_z.is_finite()) {
        rejects.sigma += 1;
        return None;
    }
    Some((z, sigma_z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The rules after the curve as they were written with divisions: the oracle of
    /// [`after_curve`], which tests the same bounds without dividing.
    fn after_curve_by_division(
        c: &EstimatorConfig,
        f: &CurveFields,
        b: ZoneBlend,
    ) -> Result<(f64, f64), &'static str> {
        let (v, dv, cexp, wsum) = (b.vergence, b.slope, b.contrast, b.weight);
        if wsum < 0.5 {
            return Err("out_of_range");
        }
        let num = (f.a_x + f.a_y) * wsum;
        let ratio = num / (f.dc * cexp);
        // (an infinite expected contrast fails the product form's finiteness test)
        let relaxed = if f.dc > 0.0 && cexp > 0.0 && cexp.is_finite() {
            let d = (f.dc - c.max_offset_dn).max(0.0) * cexp;
            if d > 0.0 {
                num / d
            } else if num >= 0.0 {
                f64::INFINITY
            } else {
                f64::NEG_INFINITY
            }
        } else {
            ratio
        };
        if !(num.is_finite() && relaxed >= c.contrast_ratio_min && ratio <= c.contrast_ratio_max) {
            return Err("contrast");
        }
        if !(v > 0.0) {
            return Err("out_of_range");
        }
        let z = wsum / v;
        let sigma_z = (dv / wsum).abs() * f.var_q.sqrt() * z * z;
        if !(sigma_z.is_finite() && sigma_z <= c.max_relative_sigma * z) {
            return Err("sigma");
        }
        Ok((z, sigma_z))
    }

    /// Accepted cells seen by the property test (it must see some).
    static ACCEPTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

    #[test]
    fn rules_after_the_curve_accept_some_cells() {
        rules_after_the_curve_match_the_division_form();
        assert!(ACCEPTED.load(std::sync::atomic::Ordering::Relaxed) > 1000, "too few accepted cells drawn");
    }

    /// A value of either sign over many decades, or one of the special values.
    fn wild() -> impl Strategy<Value = f64> {
        prop_oneof![
            6 => (-1.0f64..1.0, -6i32..6).prop_map(|(m, e)| m * 10f64.powi(e)),
            1 => prop::sample::select(vec![0.0, -0.0, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, 1e-310]),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20000))]
        /// Same verdict, same reason and the same depth and σ (to rounding) as the division
        /// form, for fields and curves of any sign, zero, infinite or NaN, away from the exact
        /// bounds (where rounding may go either way).
        #[test]
        fn rules_after_the_curve_match_the_division_form(
            (a_x, a_y, dc, var_q, v, dv, cexp, wsum) in prop_oneof![
                (wild(), wild(), wild(), wild(), wild(), wild(), wild(), prop_oneof![0.0f64..1.0, wild()]),
                // cells like real ones, near every bound: most are accepted
                (10.0f64..1000.0, 10.0f64..1000.0, 500.0f64..3000.0, 0.0f64..1e-4, 0.3f64..3.0,
                    -3.0f64..3.0, 0.4f64..1.1, 0.3f64..1.0)
                    .prop_map(|(a_x, a_y, dc, var_q, v, dv, r, wsum)| {
                        (a_x, a_y, dc, var_q, v, dv, (a_x + a_y) * wsum / dc * r, wsum)
                    }),
            ],
        ) {
            let c = EstimatorConfig::default();
            let f = CurveFields { dc, a_x, a_y, var_q, q: contrast_measure(a_x, a_y), sd_q: sd_q(var_q) };
            let b = ZoneBlend { vergence: v, slope: dv, contrast: cexp, weight: wsum };
            let near = |x: f64, bound: f64| (x - bound).abs() <= 1e-9 * bound.abs();
            let ratio = (a_x + a_y) * wsum / (dc * cexp);
            let z = wsum / v;
            let sigma_z = (dv / wsum).abs() * var_q.sqrt() * z * z;
            prop_assume!(!near(ratio, c.contrast_ratio_min) && !near(ratio, c.contrast_ratio_max));
            prop_assume!(!near(sigma_z, c.max_relative_sigma * z));
            let mut rejects = RejectCounts::default();
            let got = after_curve(&c, &f, b, &mut rejects);
            let reason = match rejects {
                r if r.out_of_range == 1 => "out_of_range",
                r if r.contrast == 1 => "contrast",
                r if r.sigma == 1 => "sigma",
                _ => "none",
            };
            match (after_curve_by_division(&c, &f, b), got) {
                (Ok((z0, s0)), Some((z1, s1))) => {
                    ACCEPTED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    prop_assert_eq!(reason, "none");
                    // (plus an absolute slack far below any real σ: a subnormal σ, which the
                    // draws reach, keeps fewer significant bits than 1e-12)
                    prop_assert!((z1 - z0).abs() <= 1e-12 * z0.abs() && (s1 - s0).abs() <= 1e-12 * s0.abs() + 1e-300,
                        "({}, {}) vs ({}, {})", z1, s1, z0, s0);
                }
                (Err(why), None) => prop_assert_eq!(reason, why),
                (want, got) => prop_assert!(false, "division form {:?}, now {:?} ({})", want, got, reason),
            }
        }
    }
}
