//! Monotone contrast-to-vergence curves: finding the monotonic part of measured q(V) samples,
//! isotonic regression, and a monotone cubic (Fritsch–Carlson PCHIP) for V(q) and its slope.

use serde::{Deserialize, Serialize};

/// A sample of the calibration: bounded contrast measure q at vergence V.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// vergence 1/z, diopters
    pub vergence_dpt: f64,
    /// q = (A_a − A_b)/(A_a + A_b)
    pub q: f64,
    /// relative modulation (A_a + A_b)/DC at that depth
    pub contrast: f64,
    /// weight (number of cells aggregated)
    pub weight: f64,
}

/// Why a set of samples cannot support a monotone curve.
#[derive(Debug, Clone, PartialEq)]
pub struct NotMonotone {
    /// longest monotone run found (number of distances)
    pub longest_run: usize,
    /// q span of that run
    pub q_span: f64,
}

/// A monotone curve V(q) over a usable q interval, with the expected contrast along it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    /// knots in q, strictly increasing
    pub q_knots: Vec<f64>,
    /// vergence at each knot, diopters (monotone in q)
    pub v_knots: Vec<f64>,
    /// PCHIP slopes dV/dq at each knot
    pub slopes: Vec<f64>,
    /// expected relative modulation at each knot
    pub contrast_knots: Vec<f64>,
    /// usable q interval after margins
    pub q_min: f64,
    /// usable q interval after margins
    pub q_max: f64,
}

/// Pool-adjacent-violators: the weighted least-squares non-decreasing fit of `y`.
pub fn isotonic_increasing(y: &[f64], w: &[f64]) -> Vec<f64> {
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(y.len()); // (mean, weight, count)
    for (&yi, &wi) in y.iter().zip(w) {
        blocks.push((yi, wi.max(1e-12), 1));
        while blocks.len() > 1 {
            let n = blocks.len();
            if blocks[n - 2].0 <= blocks[n - 1].0 {
                break;
            }
            let (m2, w2, c2) = blocks[n - 1];
            let (m1, w1, c1) = blocks[n - 2];
            blocks.truncate(n - 2);
            blocks.push(((m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, c1 + c2));
        }
    }
    blocks.into_iter().flat_map(|(m, _, c)| std::iter::repeat_n(m, c)).collect()
}

/// Longest run of consecutive samples (sorted by V) along which q moves in one direction,
/// allowing steps against the direction up to `tolerance` (noise). Returns (start, end, +1/−1).
pub fn longest_monotone_run(q: &[f64], tolerance: f64) -> (usize, usize, f64) {
    let mut best = (0, 0, 1.0);
    for dir in [1.0, -1.0] {
        let mut start = 0;
        // running extreme reached so far in the run: a step may fall back by at most `tolerance`
        let mut extreme = q.first().copied().unwrap_or(0.0) * dir;
        for i in 1..q.len() {
            let v = q[i] * dir;
            if v < extreme - tolerance {
                start = i;
                extreme = v;
            } else {
                extreme = extreme.max(v);
            }
            let span = (q[i] - q[start]) * dir;
            let best_span = (q[best.1] - q[best.0]) * best.2;
            if i - start > best.1 - best.0 || (i - start == best.1 - best.0 && span > best_span) {
                best = (start, i, dir);
            }
        }
    }
    best
}

impl Curve {
    /// Fit a monotone curve through samples; `min_points` distances and a q span of `min_span`
    /// are required. `margin` (fraction of the span) is cut from each end of the usable interval,
    /// and so are the ends where the sensitivity |dq/dV| falls below `min_relative_slope` of its
    /// maximum: there a small bias in q becomes a large bias in depth.
    pub fn fit(
        samples: &[Sample],
        min_points: usize,
        min_span: f64,
        tolerance: f64,
        margin: f64,
        min_relative_slope: f64,
    ) -> Result<Self, NotMonotone> {
        let mut s: Vec<Sample> =
            samples.iter().copied().filter(|x| x.q.is_finite() && x.vergence_dpt.is_finite()).collect();
        s.sort_by(|a, b| a.vergence_dpt.total_cmp(&b.vergence_dpt));
        if s.len() < min_points.max(2) {
            return Err(NotMonotone { longest_run: s.len(), q_span: 0.0 });
        }
        let q: Vec<f64> = s.iter().map(|x| x.q).collect();
        let (i0, i1, dir) = longest_monotone_run(&q, tolerance);
        let run = &s[i0..=i1.min(s.len().saturating_sub(1)).max(i0)];
        let span = if run.is_empty() { 0.0 } else { (run[run.len() - 1].q - run[0].q) * dir };
        if run.len() < min_points || span < min_span {
            return Err(NotMonotone { longest_run: run.len(), q_span: span.max(0.0) });
        }
        // Isotonic in the run direction, so q is a function of V and can be inverted.
        let qs: Vec<f64> = run.iter().map(|x| x.q * dir).collect();
        let ws: Vec<f64> = run.iter().map(|x| x.weight).collect();
        let iso: Vec<f64> = isotonic_increasing(&qs, &ws).into_iter().map(|x| x * dir).collect();
        // Knots sorted by q; merge ties (flat isotonic blocks) by averaging their V.
        let mut knots: Vec<(f64, f64, f64, f64)> = Vec::new(); // (q, V·w, contrast·w, w)
        let mut order: Vec<usize> = (0..run.len()).collect();
        order.sort_by(|&a, &b| iso[a].total_cmp(&iso[b]));
        for idx in order {
            let w = run[idx].weight.max(1e-12);
            match knots.last_mut() {
                Some(k) if (iso[idx] - k.0).abs() < 1e-9 => {
                    k.1 += run[idx].vergence_dpt * w;
                    k.2 += run[idx].contrast * w;
                    k.3 += w;
                }
                _ => knots.push((iso[idx], run[idx].vergence_dpt * w, run[idx].contrast * w, w)),
            }
        }
        if knots.len() < 2 {
            return Err(NotMonotone { longest_run: run.len(), q_span: 0.0 });
        }
        let q_knots: Vec<f64> = knots.iter().map(|k| k.0).collect();
        let v_knots: Vec<f64> = knots.iter().map(|k| k.1 / k.3).collect();
        let contrast_knots: Vec<f64> = knots.iter().map(|k| k.2 / k.3).collect();
        let slopes = pchip_slopes(&q_knots, &v_knots);
        let lo = q_knots[0];
        let hi = q_knots[q_knots.len() - 1];
        let cut = (hi - lo) * margin;
        // Sensitivity |dq/dV| = 1/|dV/dq| at the knots; keep the span where it is high enough.
        let sens: Vec<f64> = slopes.iter().map(|m| if *m == 0.0 { 0.0 } else { 1.0 / m.abs() }).collect();
        let best = sens.iter().copied().fold(0.0, f64::max);
        let keep = |i: &usize| sens[*i] >= min_relative_slope * best;
        let first = (0..sens.len()).find(keep).unwrap_or(0);
        let last = (0..sens.len()).rev().find(keep).unwrap_or(sens.len() - 1);
        let q_min = (lo + cut).max(q_knots[first]);
        let q_max = (hi - cut).min(q_knots[last]);
        if !(q_max - q_min >= min_span) {
            return Err(NotMonotone { longest_run: run.len(), q_span: (q_max - q_min).max(0.0) });
        }
        Ok(Self { q_knots, v_knots, slopes, contrast_knots, q_min, q_max })
    }

    /// Why this curve cannot be evaluated, if it cannot: for a curve read from a file. It needs
    /// at least 2 finite, strictly increasing knots in q (|q| ≤ 1, as the bounded measure is),
    /// finite values, slopes and contrasts for each, and a usable interval inside the knots.
    pub fn check(&self) -> Result<(), String> {
        let n = self.q_knots.len();
        if n < 2 {
            return Err(format!("curve has {n} knots (needs at least 2)"));
        }
        if self.v_knots.len() != n || self.slopes.len() != n || self.contrast_knots.len() != n {
            return Err(format!(
                "curve has {n} q knots but {} vergences, {} slopes and {} contrasts",
                self.v_knots.len(),
                self.slopes.len(),
                self.contrast_knots.len()
            ));
        }
        if !self.q_knots.iter().all(|q| q.abs() <= 1.0) || !self.q_knots.windows(2).all(|w| w[0] < w[1]) {
            return Err("curve knots are not finite, strictly increasing values in [-1, 1]".into());
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.v_knots) || !finite(&self.slopes) || !finite(&self.contrast_knots) {
            return Err("curve has a non-finite vergence, slope or contrast".into());
        }
        if !(self.q_min >= self.q_knots[0] && self.q_max <= self.q_knots[n - 1] && self.q_min < self.q_max) {
            return Err(format!(
                "usable interval [{}, {}] is not a non-empty part of the knots' [{}, {}]",
                self.q_min,
                self.q_max,
                self.q_knots[0],
                self.q_knots[n - 1]
            ));
        }
        Ok(())
    }

    /// Vergence (diopters), slope dV/dq and expected contrast at `q`, or `None` outside the
    /// usable interval.
    pub fn eval(&self, q: f64) -> Option<(f64, f64, f64)> {
        if !(q >= self.q_min && q <= self.q_max) {
            return None;
        }
        Some(self.eval_piece(q))
    }

    /// The cubic of the knot interval holding `q` at `q` (the end intervals' cubics continued
    /// beyond the knots).
    fn eval_piece(&self, q: f64) -> (f64, f64, f64) {
        let n = self.q_knots.len();
        let i = match self.q_knots.partition_point(|&k| k <= q) {
            0 => 0,
            p if p >= n => n - 2,
            p => p - 1,
        };
        let (x0, x1) = (self.q_knots[i], self.q_knots[i + 1]);
        let h = x1 - x0;
        let t = (q - x0) / h;
        let (y0, y1) = (self.v_knots[i], self.v_knots[i + 1]);
        let (m0, m1) = (self.slopes[i] * h, self.slopes[i + 1] * h);
        let t2 = t * t;
        let t3 = t2 * t;
        let v = (2.0 * t3 - 3.0 * t2 + 1.0) * y0
            + (t3 - 2.0 * t2 + t) * m0
            + (-2.0 * t3 + 3.0 * t2) * y1
            + (t3 - t2) * m1;
        let dv = ((6.0 * t2 - 6.0 * t) * y0
            + (3.0 * t2 - 4.0 * t + 1.0) * m0
            + (-6.0 * t2 + 6.0 * t) * y1
            + (3.0 * t2 - 2.0 * t) * m1)
            / h;
        let c = self.contrast_knots[i] * (1.0 - t) + self.contrast_knots[i + 1] * t;
        (v, dv, c)
    }

    /// Per knot interval: V = c0 + c1·t + c2·t² + c3·t³ and contrast c4 + c5·t, with t the
    /// offset from the interval's first knot (the cubic of [`Curve::eval`] in power form).
    fn pieces(&self) -> Vec<[f64; 6]> {
        (0..self.q_knots.len().saturating_sub(1))
            .map(|i| {
                power_form(
                    (self.v_knots[i], self.slopes[i], self.contrast_knots[i]),
                    (self.v_knots[i + 1], self.slopes[i + 1], self.contrast_knots[i + 1]),
                    self.q_knots[i + 1] - self.q_knots[i],
                )
            })
            .collect()
    }

    /// Like [`Curve::eval`], but only when the whole interval `q ± margin` is usable: an estimate
    /// whose noise could as well put its true value outside the calibrated interval is refused,
    /// which removes the truncation bias at the interval ends.
    pub fn eval_inside(&self, q: f64, margin: f64) -> Option<(f64, f64, f64)> {
        // written so that a NaN q or margin is outside
        if !(q - margin >= self.q_min && q + margin <= self.q_max) {
            return None;
        }
        self.eval(q)
    }

    /// Vergence interval covered by the usable q interval (min, max), diopters.
    pub fn vergence_interval(&self) -> (f64, f64) {
        let a = self.eval(self.q_min).map(|x| x.0).unwrap_or(f64::NAN);
        let b = self.eval(self.q_max).map(|x| x.0).unwrap_or(f64::NAN);
        (a.min(b), a.max(b))
    }
}

/// The curves of all field zones of a sub-range resampled on one uniform q grid, for per-cell
/// evaluation: a cell finds its grid interval once (no search) for the four zones it blends, and
/// blends their polynomial coefficients before evaluating one cubic.
///
/// Per zone and grid interval, the coefficients are the zone's PCHIP cubic of that interval,
/// re-expanded at the interval start: the same cubic, so the same values to rounding. A grid
/// interval that holds one of the zone's knots has no single cubic: the Hermite cubic of its
/// ends stands in where, at 17 points across the interval, it is within 1e-6 D, 0.1 % of the
/// slope and 1e-3 of the contrast of the zone's curve; otherwise the interval is flagged and a
/// cell that lands there evaluates the zone's own pieces. The coefficients are stored as f64,
/// one 64-byte row (a cache line) per zone and interval: f32 rows, for half the table's 6.5 MB,
/// were no faster (3 % slower with a scalar blend, within noise with a vectorized one).
/// Rows outside a zone's usable interval are zeros (the zone never has weight there).
#[derive(Debug, Clone, PartialEq)]
pub struct ZoneCurves {
    q_origin: f64,
    dq: f64,
    inv_dq: f64,
    intervals: usize,
    /// usable q interval per zone; `[∞, −∞]` for a zone without a curve (never inside)
    bounds: Vec<[f64; 2]>,
    /// per zone and interval: V = c0 + c1·t + c2·t² + c3·t³ and contrast c4 + c5·t, with t the
    /// offset of q from the interval start; lane 6 is 1 where the interval holds a knot, and
    /// lane 7 then the zone's knot interval at the grid interval's start
    coeffs: Vec<CoeffRow>,
    /// per zone, for the flagged intervals: its knots, and per knot interval its cubic and
    /// contrast as polynomials in the offset from the interval's first knot
    knots: Vec<Vec<f64>>,
    pieces: Vec<Vec<[f64; 6]>>,
}

/// One zone's row of [`ZoneCurves`] for one grid interval: one cache line.
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(C, align(64))]
struct CoeffRow([f64; 8]);

/// The weighted sums over the zones of a cell whose usable interval holds q: vergence, slope
/// dV/dq and expected contrast, each Σ w·value, and Σ w.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZoneBlend {
    /// Σ w·V, diopters
    pub vergence: f64,
    /// Σ w·dV/dq
    pub slope: f64,
    /// Σ w·expected contrast
    pub contrast: f64,
    /// Σ w of the zones that hold q
    pub weight: f64,
}

impl ZoneCurves {
    /// Largest grid step in q.
    pub const MAX_STEP_Q: f64 = 1.0 / 512.0;

    /// Resample `curves` (one per field zone, `None` where a zone has none).
    pub fn new(curves: &[Option<Curve>]) -> Self {
        let present = || curves.iter().flatten();
        // q is bounded to [-1, 1]; so is the grid, whatever a curve claims
        let lo = present().map(|c| c.q_min).fold(f64::INFINITY, f64::min).max(-1.0);
        let hi = present().map(|c| c.q_max).fold(f64::NEG_INFINITY, f64::max).min(1.0);
        let (q_origin, span) = if hi > lo { (lo, hi - lo) } else { (0.0, 1.0) };
        let intervals = ((span / Self::MAX_STEP_Q).ceil() as usize).max(1);
        let dq = span / intervals as f64;
        let grid = |k: usize| q_origin + k as f64 * dq;
        let mut coeffs = vec![CoeffRow([0.0; 8]); curves.len() * intervals];
        for (z, c) in curves.iter().enumerate() {
            let Some(c) = c else { continue };
            for k in 0..intervals {
                // Rows wholly outside the zone's usable interval stay zeros: the zone has weight
                // 0 there, and 0 × an extrapolated cubic could be 0 × ∞.
                if grid(k + 1) < c.q_min || grid(k) > c.q_max {
                    continue;
                }
                // The Hermite cubic from the ends: the zone's own cubic where one spans the grid
                // interval.
                let h = grid(k + 1) - grid(k);
                let hermite = power_form(c.eval_piece(grid(k)), c.eval_piece(grid(k + 1)), h);
                let p = c.q_knots.partition_point(|&x| x <= grid(k));
                let holds_knot = p < c.q_knots.len() && c.q_knots[p] < grid(k + 1);
                if holds_knot && !close_enough(c, &hermite, grid(k), h) {
                    let piece = p.saturating_sub(1).min(c.q_knots.len().saturating_sub(2));
                    coeffs[z * intervals + k].0[6] = 1.0;
                    coeffs[z * intervals + k].0[7] = piece as f64;
                    continue;
                }
                coeffs[z * intervals + k].0[..6].copy_from_slice(&hermite);
            }
        }
        let bounds = curves
            .iter()
            .map(|c| c.as_ref().map_or([f64::INFINITY, f64::NEG_INFINITY], |c| [c.q_min, c.q_max]))
            .collect();
        let knots = curves.iter().map(|c| c.as_ref().map_or(Vec::new(), |c| c.q_knots.clone())).collect();
        let pieces = curves.iter().map(|c| c.as_ref().map_or(Vec::new(), Curve::pieces)).collect();
        Self { q_origin, dq, inv_dq: 1.0 / dq, intervals, bounds, coeffs, knots, pieces }
    }

    /// Σ w·(V, dV/dq, contrast) over the zones whose grid interval `k` is flagged, from their own
    /// pieces (rare: out of line, so the common path stays tight).
    #[cold]
    #[inline(never)]
    fn flagged_zones(&self, k: usize, q: f64, margin: f64, zones: &[(usize, f64); 4]) -> (f64, f64, f64) {
        let mut sum = (0.0, 0.0, 0.0);
        for &(z, w) in zones {
            let w = if self.holds(z, q, margin) { w } else { 0.0 };
            let c = &self.coeffs[z * self.intervals + k].0;
            if c[6] != 0.0 && w != 0.0 {
                let (v, dv, cc) = self.exact_at(z, c[7] as usize, q);
                sum = (sum.0 + w * v, sum.1 + w * dv, sum.2 + w * cc);
            }
        }
        sum
    }

    /// Whether zone `z`'s usable interval holds all of `q ± margin` (never for a NaN).
    #[inline(always)]
    fn holds(&self, z: usize, q: f64, margin: f64) -> bool {
        interval_holds(self.bounds[z], q, margin)
    }

    /// Zone `z`'s own curve at `q`, starting the search at knot interval `first`.
    fn exact_at(&self, z: usize, first: usize, q: f64) -> (f64, f64, f64) {
        let (knots, pieces) = (&self.knots[z], &self.pieces[z]);
        let mut i = first;
        while i + 1 < pieces.len() && q >= knots[i + 1] {
            i += 1;
        }
        pieces.get(i).map_or((0.0, 0.0, 0.0), |c| eval_power(c, q - knots[i]))
    }

    /// Blend the zones `(zone, weight)` (weights ≥ 0) at `q`, counting only zones whose usable
    /// interval holds all of `q ± margin` (see [`Curve::eval_inside`]). A NaN q or margin holds
    /// in none; where no zone holds q the weight is 0 and the other sums mean nothing (they may
    /// be NaN).
    #[inline(always)]
    pub fn blend(&self, q: f64, margin: f64, zones: &[(usize, f64); 4]) -> ZoneBlend {
        let mut coeffs = BlendCoeffs::default();
        self.blend_coeffs(q, margin, zones, &mut coeffs);
        self.eval_blend(q, margin, || *zones, &coeffs)
    }

    /// What [`ZoneCurves::blend_coeffs_in`] needs of a cell's four zones, which it would
    /// otherwise look up per cell: where their rows start in the table, and the intersection of
    /// their usable intervals.
    pub fn cell_zones(&self, zones: [usize; 4]) -> CellZones {
        let bounds = zones.map(|z| self.bounds[z]);
        CellZones {
            // (a NaN bound, which `Curve::check` refuses, would make the intersection NaN: no
            // cell then takes the fast path, as no cell holds in that zone)
            q_min: bounds.iter().fold(f64::NEG_INFINITY, |m, b| nan_or(m, b[0], f64::max)),
            q_max: bounds.iter().fold(f64::INFINITY, |m, b| nan_or(m, b[1], f64::min)),
            first_row: zones.map(|z| z * self.intervals),
        }
    }

    /// [`ZoneCurves::blend_coeffs`] of a cell with the constants `cell` of its `zones`: the
    /// same coefficients, bit for bit. When all four zones hold `q ± margin` (most cells), their
    /// weights are taken as they are, with two compares instead of eight.
    #[inline(always)]
    pub fn blend_coeffs_in(
        &self,
        cell: &CellZones,
        q: f64,
        margin: f64,
        zones: &[(usize, f64); 4],
        out: &mut BlendCoeffs,
    ) {
        if !interval_holds([cell.q_min, cell.q_max], q, margin) {
            self.blend_coeffs(q, margin, zones, out);
            return;
        }
        let k = self.interval_of(q);
        let w = [zones[0].1, zones[1].1, zones[2].1, zones[3].1];
        let row = |n: usize| &self.coeffs[cell.first_row[n] + k].0;
        self.sum_rows(k, q, &w, [row(0), row(1), row(2), row(3)], out);
    }

    /// q's grid interval. Saturating casts: q below the grid (or NaN) lands in interval 0,
    /// above in the last; such a q is inside no zone, so the interval's coefficients get
    /// weight 0.
    #[inline(always)]
    fn interval_of(&self, q: f64) -> usize {
        // (through i32, and a grid of at most 2/MAX_STEP_Q intervals: one conversion
        // instruction, where a saturating cast to usize takes several)
        let last = self.intervals as i32 - 1;
        (((q - self.q_origin) * self.inv_dq) as i32).clamp(0, last) as usize
    }

    /// Σ w·row over four rows of interval `k`, into `out`.
    #[inline(always)]
    fn sum_rows(&self, k: usize, q: f64, w: &[f64; 4], rows: [&[f64; 8]; 4], out: &mut BlendCoeffs) {
        // (summed in a local array and stored whole: stores into `out` between the loads
        // would have to stay ordered with them, as far as the compiler knows, and that kept
        // this from vectorizing)
        let mut sums = [0.0f64; 8];
        for (l, a) in sums.iter_mut().enumerate() {
            *a = (w[0] * rows[0][l] + w[1] * rows[1][l]) + (w[2] * rows[2][l] + w[3] * rows[3][l]);
        }
        out.sums = sums;
        out.weight = (w[0] + w[1]) + (w[2] + w[3]);
        out.t = q - (self.q_origin + f64::from(k as u32) * self.dq);
        out.interval = k;
    }

    /// The first half of [`ZoneCurves::blend`]: the blended coefficients of q's grid interval,
    /// into `out`. Split from the evaluation so a row of cells can be blended in one loop with
    /// nothing else in it, which the compiler vectorizes.
    #[inline(always)]
    pub fn blend_coeffs(&self, q: f64, margin: f64, zones: &[(usize, f64); 4], out: &mut BlendCoeffs) {
        let k = self.interval_of(q);
        // All eight lanes of each row, without a branch: the six coefficients, then Σ w over
        // the rows that are flagged (lane 6 is 1 there; the weights are ≥ 0, so the sum is
        // nonzero exactly when a zone with weight holds a flagged row) and a lane unused here.
        // (written out: `[T; N]::map` and `array::from_fn` stayed out-of-line calls here)
        let held = |(z, w): (usize, f64)| {
            debug_assert!(w >= 0.0, "negative zone weight");
            if self.holds(z, q, margin) { w } else { 0.0 }
        };
        let w = [held(zones[0]), held(zones[1]), held(zones[2]), held(zones[3])];
        // a flagged row's coefficients are zeros: it adds nothing here
        let row = |n: usize| &self.coeffs[zones[n].0 * self.intervals + k].0;
        self.sum_rows(k, q, &w, [row(0), row(1), row(2), row(3)], out);
    }

    /// The second half of [`ZoneCurves::blend`]: evaluate blended coefficients (of the same `q`,
    /// `margin` and zones; `zones` gives them, called only for a cell that needs them: one in a
    /// few hundred).
    #[inline(always)]
    pub fn eval_blend(
        &self,
        q: f64,
        margin: f64,
        zones: impl FnOnce() -> [(usize, f64); 4],
        b: &BlendCoeffs,
    ) -> ZoneBlend {
        let mut direct = (0.0, 0.0, 0.0);
        if b.sums[6] != 0.0 {
            direct = self.flagged_zones(b.interval, q, margin, &zones());
        }
        let [c0, c1, c2, c3, k0, k1, _, _] = b.sums;
        let (v, dv, cc) = eval_power(&[c0, c1, c2, c3, k0, k1], b.t);
        ZoneBlend { vergence: v + direct.0, slope: dv + direct.1, contrast: cc + direct.2, weight: b.weight }
    }
}

/// Whether `[q_min, q_max]` holds all of `q ± margin` (never for a NaN).
#[inline(always)]
fn interval_holds([q_min, q_max]: [f64; 2], q: f64, margin: f64) -> bool {
    // (`&`, not `&&`: two compares and no branch, as cells near an interval's end would
    // mispredict one)
    (q - margin >= q_min) & (q + margin <= q_max)
}

/// `f(a, b)`, or NaN when either is NaN (`f64::max` and `min` would drop it).
fn nan_or(a: f64, b: f64, f: fn(f64, f64) -> f64) -> f64 {
    if a.is_nan() || b.is_nan() { f64::NAN } else { f(a, b) }
}

/// A cell's four zones as [`ZoneCurves::blend_coeffs_in`] reads them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellZones {
    /// the intersection of the four zones' usable intervals (empty where one has no curve)
    q_min: f64,
    q_max: f64,
    /// the table rows of each zone's first interval
    first_row: [usize; 4],
}

/// The blended coefficient row of one cell, between [`ZoneCurves::blend_coeffs`] and
/// [`ZoneCurves::eval_blend`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BlendCoeffs {
    /// Σ w·row over the zones that hold q (lane 6: Σ w over the flagged rows)
    sums: [f64; 8],
    /// Σ w of those zones
    weight: f64,
    /// q's offset in its grid interval, and the interval
    t: f64,
    interval: usize,
}

/// Whether the cubic `row` (power form at `q0`, over `[q0, q0 + h]`) stands in for `c` there: at
/// 17 points across the interval (the bounds hold at those points), within 1e-6 D in vergence
/// (against a vergence noise of ~1e-3 D), 0.1 % in slope (so in σ_z) and 1e-3 in the expected
/// contrast (which only the contrast-ratio test reads, against bounds a factor apart). Between
/// knots the two are piecewise cubics, so their difference is smooth and the samples see its
/// size.
fn close_enough(c: &Curve, row: &[f64; 6], q0: f64, h: f64) -> bool {
    (0..=16).all(|s| {
        let t = h * f64::from(s) / 16.0;
        let (v, dv, cc) = c.eval_piece(q0 + t);
        let (va, dva, ca) = eval_power(row, t);
        (va - v).abs() <= 1e-6 && (dva - dv).abs() <= 1e-3 * dv.abs() && (ca - cc).abs() <= 1e-3
    })
}

/// The cubic Hermite of the ends `(V, dV/dq, contrast)` of an interval of width `h`, in power
/// form at its start: V = c0 + c1·t + c2·t² + c3·t³, contrast c4 + c5·t (linear).
fn power_form((y0, m0, k0): (f64, f64, f64), (y1, m1, k1): (f64, f64, f64), h: f64) -> [f64; 6] {
    let d = (y1 - y0) / h;
    [y0, m0, (3.0 * d - 2.0 * m0 - m1) / h, (m0 + m1 - 2.0 * d) / (h * h), k0, (k1 - k0) / h]
}

/// (V, dV/dq, contrast) of a [`power_form`] row at offset `t`.
#[inline(always)]
fn eval_power(&[c0, c1, c2, c3, k0, k1]: &[f64; 6], t: f64) -> (f64, f64, f64) {
    (((c3 * t + c2) * t + c1) * t + c0, (3.0 * c3 * t + 2.0 * c2) * t + c1, k0 + k1 * t)
}

/// Fritsch–Carlson monotone slopes.
pub fn pchip_slopes(x: &[f64], y: &[f64]) -> Vec<f64> {
    let n = x.len();
    let d: Vec<f64> = (0..n - 1).map(|i| (y[i + 1] - y[i]) / (x[i + 1] - x[i])).collect();
    let mut m = vec![0.0; n];
    if n == 2 {
        return vec![d[0], d[0]];
    }
    for i in 1..n - 1 {
        if d[i - 1] * d[i] <= 0.0 {
            m[i] = 0.0;
        } else {
            let (h0, h1) = (x[i] - x[i - 1], x[i + 1] - x[i]);
            let (w1, w2) = (2.0 * h1 + h0, h1 + 2.0 * h0);
            m[i] = (w1 + w2) / (w1 / d[i - 1] + w2 / d[i]);
        }
    }
    let end = |h0: f64, h1: f64, d0: f64, d1: f64| {
        let s = ((2.0 * h0 + h1) * d0 - h0 * d1) / (h0 + h1);
        if s * d0 <= 0.0 {
            0.0
        } else if d0 * d1 <= 0.0 && s.abs() > 3.0 * d0.abs() {
            3.0 * d0
        } else {
            s
        }
    };
    m[0] = end(x[1] - x[0], x[2] - x[1], d[0], d[1]);
    m[n - 1] = end(x[n - 1] - x[n - 2], x[n - 2] - x[n - 3], d[n - 2], d[n - 3]);
    m
}

#[cfg(test)]
mod zone_tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    /// A monotone test curve from `q0` with knot steps `steps` (scaled to span at most 1.8, so
    /// that the knots stay in [-1, 1] for q0 ≥ -0.9), contrast with a kink at every knot.
    fn curve(steps: &[f64], seed: u64, q0: f64) -> Curve {
        let total: f64 = steps.iter().sum();
        let scale = if total > 1.8 { 1.8 / total } else { 1.0 };
        let mut qs = vec![q0];
        for s in steps {
            let l = *qs.last().unwrap();
            qs.push(l + s * scale);
        }
        let v: Vec<f64> = qs
            .iter()
            .enumerate()
            .map(|(i, &x)| 1.0 + x + 0.1 * (x * 3.0 + seed as f64).sin() * (i as f64 * 0.1))
            .collect();
        let mut vs = isotonic_increasing(&v, &vec![1.0; v.len()]);
        for i in 1..vs.len() {
            if vs[i] <= vs[i - 1] {
                vs[i] = vs[i - 1] + 1e-3;
            }
        }
        let slopes = pchip_slopes(&qs, &vs);
        let contrast: Vec<f64> =
            qs.iter().enumerate().map(|(i, x)| 0.3 + 0.1 * x + 0.05 * (7.0 * x + i as f64).sin()).collect();
        Curve {
            q_min: qs[0] + 0.01,
            q_max: qs[qs.len() - 1] - 0.01,
            q_knots: qs,
            v_knots: vs,
            slopes,
            contrast_knots: contrast,
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]
        /// The blend of four zones equals the weighted sum of the zones' own [`Curve`]s, over the
        /// zones that hold q: the resampling error bound of [`ZoneCurves`], and no zone counted
        /// that should not be.
        #[test]
        fn zone_blend_matches_curves(
            steps in prop::collection::vec(prop::collection::vec(1e-4f64..0.3, 1..25), 4),
            q in -1.5f64..1.5, margin in 0.0f64..0.05, seed in 0u64..1000,
            weights in prop::array::uniform4(0.0f64..1.0), missing in 0usize..6,
        ) {
            // (a curve a calibration file could not load is absent, as it would be)
            let mut curves: Vec<Option<Curve>> = steps
                .iter()
                .enumerate()
                .map(|(z, s)| Some(curve(s, seed + z as u64, -0.9 + 0.02 * z as f64)).filter(|c| c.check().is_ok()))
                .collect();
            if missing < 4 {
                curves[missing] = None;
            }
            let zc = ZoneCurves::new(&curves);
            let zones: [(usize, f64); 4] = std::array::from_fn(|z| (z, weights[z]));
            let b = zc.blend(q, margin, &zones);
            // with the cell's zone constants: the same coefficients, bit for bit
            let (mut slow, mut fast) = (BlendCoeffs::default(), BlendCoeffs::default());
            zc.blend_coeffs(q, margin, &zones, &mut slow);
            zc.blend_coeffs_in(&zc.cell_zones(zones.map(|(z, _)| z)), q, margin, &zones, &mut fast);
            let bits = |b: &BlendCoeffs| (b.sums.map(f64::to_bits), b.weight.to_bits(), b.t.to_bits(), b.interval);
            prop_assert_eq!(bits(&slow), bits(&fast));
            let (mut v, mut dv, mut c, mut w) = (0.0, 0.0, 0.0, 0.0);
            for (z, cv) in curves.iter().enumerate() {
                if let Some((vz, dz, cz)) = cv.as_ref().and_then(|cv| cv.eval_inside(q, margin)) {
                    v += weights[z] * vz;
                    dv += weights[z] * dz;
                    c += weights[z] * cz;
                    w += weights[z];
                }
            }
            prop_assert!((b.weight - w).abs() <= 1e-12, "{:?} vs weight {}", b, w);
            // rounding of the resampled cubics (knot intervals down to 1e-4 included, several
            // inside one grid step, shorter than calibrations make them)
            // plus, in an interval that holds a knot, the stand-in cubic's error bound (sampled
            // at build time at 17 points, so allowed twice that here)
            prop_assert!((b.vergence - v).abs() <= 2e-6 * v.abs().max(1.0) + 2e-6, "{:?} vs {}", b, v);
            prop_assert!((b.slope - dv).abs() <= 2e-3 * dv.abs() + 1e-9, "{:?} vs {}", b, dv);
            prop_assert!((b.contrast - c).abs() <= 2e-3, "{:?} vs {}", b, c);
        }
    }

    #[test]
    fn malformed_curves_are_refused_by_check() {
        let good = curve(&[0.1; 10], 3, -0.5);
        assert_eq!(good.check(), Ok(()));
        let mut c = good.clone();
        c.q_knots.truncate(1);
        assert!(c.check().unwrap_err().contains("1 knots"), "{:?}", c.check());
        let mut c = good.clone();
        c.slopes.pop();
        assert!(c.check().unwrap_err().contains("slopes"));
        let mut c = good.clone();
        c.q_knots[3] = c.q_knots[2];
        assert!(c.check().is_err());
        let mut c = good.clone();
        c.q_knots[0] = f64::NAN;
        assert!(c.check().is_err());
        let mut c = good.clone();
        c.v_knots[4] = f64::INFINITY;
        assert!(c.check().unwrap_err().contains("non-finite"));
        let mut c = good.clone();
        c.q_max = f64::INFINITY;
        assert!(c.check().unwrap_err().contains("usable interval"));
    }

    /// The blend's fast path (all four zones hold q) is taken where it should be, for four
    /// distinct zones and for the repeated zones of the field's edges, and gives the per-zone
    /// path's coefficients bit for bit; a q near one zone's end takes the per-zone path.
    #[test]
    fn fast_blend_path_is_taken_and_exact() {
        let steps = [0.05; 30];
        let curves: Vec<Option<Curve>> =
            (0..4).map(|z| Some(curve(&steps, z, -0.9 + 0.02 * z as f64))).collect();
        let zc = ZoneCurves::new(&curves);
        let (lo, hi) = (curves[3].as_ref().unwrap().q_min, curves[0].as_ref().unwrap().q_max);
        for zones in [[(0, 0.1), (1, 0.2), (2, 0.3), (3, 0.4)], [(0, 0.5), (0, 0.0), (3, 0.5), (3, 0.0)]] {
            let cell = zc.cell_zones(zones.map(|(z, _)| z));
            let w = zones.map(|(_, w)| w);
            for (q, margin, fast) in
                [(0.0, 0.01, true), (0.3, 0.0, true), (lo + 0.001, 0.01, false), (hi, 0.0, true)]
            {
                // the four zones' own tests, not the cell's intersection, say which path is due
                assert_eq!(zones.iter().all(|&(z, _)| zc.holds(z, q, margin)), fast, "q {q} margin {margin}");
                assert_eq!(
                    interval_holds([cell.q_min, cell.q_max], q, margin),
                    fast,
                    "q {q} margin {margin}"
                );
                let (mut slow, mut quick) = (BlendCoeffs::default(), BlendCoeffs::default());
                zc.blend_coeffs(q, margin, &zones, &mut slow);
                zc.blend_coeffs_in(&cell, q, margin, &zones, &mut quick);
                assert_eq!(slow.sums.map(f64::to_bits), quick.sums.map(f64::to_bits), "q {q}");
                assert_eq!((slow.weight, slow.t, slow.interval), (quick.weight, quick.t, quick.interval));
                if fast {
                    assert!((quick.weight - w.iter().sum::<f64>()).abs() < 1e-12, "all zones count");
                }
            }
        }
    }

    #[test]
    fn zone_without_curves_blend_to_nothing() {
        let zc = ZoneCurves::new(&[None, None]);
        let b = zc.blend(0.1, 0.0, &[(0, 0.5), (1, 0.5), (0, 0.0), (1, 0.0)]);
        assert_eq!(b.weight, 0.0);
        let c = curve(&[0.1; 10], 3, -0.5);
        let zc = ZoneCurves::new(&[Some(c), None]);
        assert_eq!(zc.blend(f64::NAN, 0.0, &[(0, 1.0), (1, 0.0), (0, 0.0), (1, 0.0)]).weight, 0.0);
        assert_eq!(zc.blend(0.0, f64::NAN, &[(0, 1.0), (1, 0.0), (0, 0.0), (1, 0.0)]).weight, 0.0);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn samples(f: impl Fn(f64) -> f64, vs: &[f64]) -> Vec<Sample> {
        vs.iter().map(|&v| Sample { vergence_dpt: v, q: f(v), contrast: 0.5, weight: 1.0 }).collect()
    }

    #[test]
    fn isotonic_pools_violators() {
        let y = isotonic_increasing(&[1.0, 3.0, 2.0, 4.0], &[1.0; 4]);
        assert_eq!(y, vec![1.0, 2.5, 2.5, 4.0]);
    }

    #[test]
    fn monotone_curve_inverts_tanh() {
        let vs: Vec<f64> = (0..30).map(|i| 0.5 + i as f64 * 0.05).collect();
        let f = |v: f64| -(v - 1.2f64).tanh() * 0.6;
        let c = Curve::fit(&samples(f, &vs), 5, 0.1, 0.005, 0.0, 0.0).unwrap();
        for &v in &[0.6, 1.0, 1.2, 1.7, 1.9] {
            let (vv, dv, _) = c.eval(f(v)).unwrap();
            assert!((vv - v).abs() < 2e-3, "{v} -> {vv}");
            // dq/dV of -0.6 tanh: -0.6 sech²; dV/dq = 1/that
            let expected = 1.0 / (-0.6 / (v - 1.2f64).cosh().powi(2));
            assert!((dv - expected).abs() / expected.abs() < 0.05, "{dv} vs {expected}");
        }
        assert!(c.eval(0.9).is_none());
    }

    #[test]
    fn oscillating_curve_is_refused() {
        let vs: Vec<f64> = (0..40).map(|i| 0.5 + i as f64 * 0.05).collect();
        let f = |v: f64| (v * 25.0).sin() * 0.8;
        let err = Curve::fit(&samples(f, &vs), 8, 0.2, 0.01, 0.0, 0.0).unwrap_err();
        assert!(err.longest_run < 8, "{err:?}");
    }

    #[test]
    fn too_few_samples_are_refused_not_panicking() {
        for n in 0..3 {
            let vs: Vec<f64> = (0..n).map(|i| 1.0 + i as f64 * 0.1).collect();
            assert!(Curve::fit(&samples(|v| v, &vs), 5, 0.1, 0.01, 0.0, 0.0).is_err());
        }
    }

    #[test]
    fn pchip_is_monotone_between_knots() {
        let x = [0.0, 0.1, 0.5, 0.6, 1.0];
        let y = [0.0, 0.5, 0.55, 2.0, 2.1];
        let m = pchip_slopes(&x, &y);
        let c = Curve {
            q_knots: x.to_vec(),
            v_knots: y.to_vec(),
            slopes: m,
            contrast_knots: vec![1.0; 5],
            q_min: 0.0,
            q_max: 1.0,
        };
        let mut prev = -1.0;
        for i in 0..=1000 {
            let (v, dv, _) = c.eval(i as f64 / 1000.0).unwrap();
            assert!(v >= prev - 1e-12 && dv >= -1e-9);
            prev = v;
        }
    }
}
