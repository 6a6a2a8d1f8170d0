//! The fused window-sum kernel of single-shot estimation: one pass over the raw mosaic bytes that
//! multiplies each NIR sample by the quantized basis planes, keeps running column sums, and hands
//! over the window sums of one output row at a time. [`window_sums_reference`] is its scalar
//! oracle (a plain f64 loop over every window).
//!
//! Why it is shaped like this: per frame the estimator may touch each byte of the frame and of
//! the basis once (the bandwidth floor), so the products are never stored as planes, the basis is
//! stored as i16 (half the bytes of f32), the integer channels (Σ I, Σ I², saturated count) run in
//! exact wrapping integer arithmetic, and rows leave the running sums by being recomputed from
//! rows still in cache rather than being kept.

use crate::mosaic::RawMosaic;
use crate::window::Grid;

/// A basis plane stored as i16 with one scale: value = q · scale.
#[derive(Debug, Clone, PartialEq)]
pub struct QuantPlane {
    /// quantized values, row-major
    pub q: Vec<i16>,
    /// value of one quantum
    pub scale: f64,
}

impl QuantPlane {
    /// Quantize `values` to i16 on a symmetric scale that just holds the largest magnitude. The
    /// rounding (≤ 1.5e-5 of the largest value) makes this a slightly different basis, not an
    /// error: the Gram matrices are built from the quantized values, so the fit stays exact for
    /// it, and the mismatch to the true pattern is far below one noise standard deviation.
    pub fn new(values: &[f64]) -> Self {
        let max = values.iter().fold(0.0f64, |m, v| if v.is_finite() { m.max(v.abs()) } else { m });
        let scale = if max > 0.0 { max / f64::from(i16::MAX) } else { 1.0 };
        let q = values
            .iter()
            .map(|&v| if v.is_finite() { (v / scale).round().clamp(-32767.0, 32767.0) as i16 } else { 0 })
            .collect();
        Self { q, scale }
    }

    /// Dequantized value at index `i`.
    pub fn value(&self, i: usize) -> f64 {
        f64::from(self.q[i]) * self.scale
    }
}

/// The functions the kernel sums the NIR samples against.
///
/// Channel order of the sums of one window: Σ I·B_k for each plane k, then (with `moments`)
/// Σ I·B_0·x̂ and Σ I·B_0·ŷ, then Σ I, Σ I², and the count of samples at the ADC maximum. x̂, ŷ are
/// the centred pixel coordinates of [`centred`].
#[derive(Debug, Clone, Copy)]
pub struct KernelBasis<'a> {
    /// per-pixel basis planes, `grid.width × grid.height` each
    pub planes: &'a [QuantPlane],
    /// add the two first-moment channels of plane 0 (the gradient terms of the fit)
    pub moments: bool,
}

impl KernelBasis<'_> {
    /// Number of channels per window.
    pub fn channels(&self) -> usize {
        self.unknowns() + 3
    }
    /// Number of fitted basis functions (planes plus moments).
    pub fn unknowns(&self) -> usize {
        self.planes.len() + if self.moments { 2 } else { 0 }
    }
}

/// Centred normalized coordinate of pixel `i` of `n`: (i + 0.5)/n − 0.5.
pub fn centred(i: usize, n: usize) -> f64 {
    (i as f64 + 0.5) / n as f64 - 0.5
}

/// Accumulator types of the product channels.
pub trait Accum:
    Copy
    + Default
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::Mul<Output = Self>
    + From<u16>
    + From<i16>
    + Into<f64>
{
    /// rounding error accumulates in running sums of this type (rebuild them now and then)
    const DRIFTS: bool;
    /// narrow from f64
    fn from_f64(v: f64) -> Self;
}
impl Accum for f32 {
    const DRIFTS: bool = true;
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}
impl Accum for f64 {
    const DRIFTS: bool = false;
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// f32 running column sums are rebuilt from scratch this often (output rows). Between rebuilds
/// a column sum of ~1e5 DN sees at most a few hundred roundings of 2^-24 relative: a few
/// thousandths of a DN against a shot noise of ~1e3 DN on the window sum.
const REBUILD_ROWS: usize = 32;

/// Most channels a window can have (5 unknowns + 3).
pub const MAX_CHANNELS: usize = 8;

/// Running column sums over the current window rows.
struct Columns<T> {
    /// Σ I·B_k per plane, then Σ I·B_0·ŷ (moments)
    products: Vec<Vec<T>>,
    sum_i: Vec<u32>,
    sum_ii: Vec<u64>,
    saturated: Vec<u32>,
    row: Vec<u16>,
    row_t: Vec<T>,
}

impl<T: Accum> Columns<T> {
    fn new(w: usize, basis: &KernelBasis) -> Self {
        let n_products = basis.planes.len() + usize::from(basis.moments);
        Self {
            products: vec![vec![T::default(); w]; n_products],
            sum_i: vec![0; w],
            sum_ii: vec![0; w],
            saturated: vec![0; w],
            row: vec![0; w],
            row_t: vec![T::default(); w],
        }
    }

    fn clear(&mut self) {
        self.products.iter_mut().for_each(|p| p.fill(T::default()));
        self.sum_i.fill(0);
        self.sum_ii.fill(0);
        self.saturated.fill(0);
    }

    /// Add (or remove) NIR row `v` to the column sums. Integer channels wrap: a removal undoes
    /// its addition exactly, whatever happened in between.
    fn update<const ADD: bool>(&mut self, raw: &RawMosaic, basis: &KernelBasis, v: usize, y_hat: T, max: u16) {
        let w = self.row.len();
        raw.nir_row_into(v, &mut self.row);
        for (t, &s) in self.row_t.iter_mut().zip(&self.row) {
            *t = T::from(s);
        }
        for (acc, plane) in self.products.iter_mut().zip(basis.planes) {
            let q = &plane.q[v * w..][..w];
            if ADD {
                acc.iter_mut().zip(&self.row_t).zip(q).for_each(|((a, &i), &q)| *a += i * T::from(q));
            } else {
                acc.iter_mut().zip(&self.row_t).zip(q).for_each(|((a, &i), &q)| *a -= i * T::from(q));
            }
        }
        if basis.moments {
            let q = &basis.planes[0].q[v * w..][..w];
            let acc = &mut self.products[basis.planes.len()];
            if ADD {
                acc.iter_mut().zip(&self.row_t).zip(q).for_each(|((a, &i), &q)| *a += i * T::from(q) * y_hat);
            } else {
                acc.iter_mut().zip(&self.row_t).zip(q).for_each(|((a, &i), &q)| *a -= i * T::from(q) * y_hat);
            }
        }
        let row = &self.row;
        if ADD {
            self.sum_i.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_add(u32::from(i)));
            self.sum_ii.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_add(u64::from(i) * u64::from(i)));
            self.saturated.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_add(u32::from(i >= max)));
        } else {
            self.sum_i.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_sub(u32::from(i)));
            self.sum_ii.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_sub(u64::from(i) * u64::from(i)));
            self.saturated.iter_mut().zip(row).for_each(|(a, &i)| *a = a.wrapping_sub(u32::from(i >= max)));
        }
    }
}

/// Window sums of every cell of `grid` over the NIR channel of `raw`, one output row at a time:
/// `emit(j, sums)` gets row `j` with `sums[i * channels + c]` for column `i`, channel `c` (order of
/// [`KernelBasis`]). Same result as [`window_sums_reference`] to rounding (exact for the integer
/// channels).
pub fn window_sums<T: Accum>(
    raw: &RawMosaic,
    basis: &KernelBasis,
    grid: &Grid,
    mut emit: impl FnMut(usize, &[f64]),
) {
    let (w, h, n) = (grid.width, grid.height, grid.window);
    assert_eq!((raw.nir_width(), raw.nir_height()), (w, h), "grid size");
    for p in basis.planes {
        assert_eq!(p.q.len(), w * h, "basis plane size");
    }
    let m = basis.channels();
    assert!(m <= MAX_CHANNELS, "too many channels");
    let np = basis.planes.len();
    let max = raw.max_value();
    let y_hat: Vec<T> = (0..h).map(|y| T::from_f64(centred(y, h))).collect();
    let x_hat: Vec<f64> = (0..w).map(|x| centred(x, w)).collect();
    let mut cols: Columns<T> = Columns::new(w, basis);
    // Column sums widened to f64 and interleaved per column, then the horizontal slide.
    let mut wide = vec![0.0f64; w * m];
    let mut out = vec![0.0f64; grid.cols() * m];
    let mut prev_y0: Option<usize> = None;
    for j in 0..grid.rows() {
        let y0 = grid.y0(j);
        let rebuild = match prev_y0 {
            None => true,
            Some(p) => y0 - p >= n || (T::DRIFTS && j % REBUILD_ROWS == 0),
        };
        if rebuild {
            cols.clear();
            for y in y0..y0 + n {
                cols.update::<true>(raw, basis, y, y_hat[y], max);
            }
        } else if let Some(p) = prev_y0 {
            for y in p..y0 {
                cols.update::<false>(raw, basis, y, y_hat[y], max);
                cols.update::<true>(raw, basis, y + n, y_hat[y + n], max);
            }
        }
        prev_y0 = Some(y0);
        for (k, acc) in cols.products.iter().take(np).enumerate() {
            let s = basis.planes[k].scale;
            for (x, &a) in acc.iter().enumerate() {
                wide[x * m + k] = a.into() * s;
            }
        }
        let mut c = np;
        if basis.moments {
            let s = basis.planes[0].scale;
            for x in 0..w {
                wide[x * m + c] = cols.products[0][x].into() * s * x_hat[x];
                wide[x * m + c + 1] = cols.products[np][x].into() * s;
            }
            c += 2;
        }
        for x in 0..w {
            wide[x * m + c] = f64::from(cols.sum_i[x]);
            wide[x * m + c + 1] = cols.sum_ii[x] as f64;
            wide[x * m + c + 2] = f64::from(cols.saturated[x]);
        }
        slide_rows(&wide, m, grid, &mut out);
        emit(j, &out);
    }
}

/// Horizontal sliding sums of the interleaved column sums `wide` (`width × m`) into `out`
/// (`cols × m`). The m channels are independent chains, so they run side by side.
fn slide_rows(wide: &[f64], m: usize, grid: &Grid, out: &mut [f64]) {
    let n = grid.window;
    let mut s = [0.0f64; MAX_CHANNELS];
    let mut prev_x0: Option<usize> = None;
    for (i, cell) in out.chunks_exact_mut(m).enumerate() {
        let x0 = grid.x0(i);
        match prev_x0 {
            Some(p) if x0 - p < n => {
                for x in p..x0 {
                    let (add, sub) = (&wide[(x + n) * m..][..m], &wide[x * m..][..m]);
                    for c in 0..m {
                        s[c] += add[c] - sub[c];
                    }
                }
            }
            _ => {
                s = [0.0; MAX_CHANNELS];
                for x in x0..x0 + n {
                    for c in 0..m {
                        s[c] += wide[x * m + c];
                    }
                }
            }
        }
        prev_x0 = Some(x0);
        cell.copy_from_slice(&s[..m]);
    }
}

/// Plain oracle of [`window_sums`]: every window summed directly in f64 from the dequantized
/// basis. Returns `cells × channels` sums.
pub fn window_sums_reference(raw: &RawMosaic, basis: &KernelBasis, grid: &Grid) -> Vec<f64> {
    let (w, h) = (grid.width, grid.height);
    let m = basis.channels();
    let np = basis.planes.len();
    let nir = raw.nir_plane();
    let max = f32::from(raw.max_value());
    let mut out = vec![0.0; grid.cells() * m];
    for j in 0..grid.rows() {
        for i in 0..grid.cols() {
            let s = &mut out[(j * grid.cols() + i) * m..][..m];
            for y in grid.y0(j)..grid.y0(j) + grid.window {
                for x in grid.x0(i)..grid.x0(i) + grid.window {
                    let px = y * w + x;
                    let v = f64::from(nir[px]);
                    for (k, p) in basis.planes.iter().enumerate() {
                        s[k] += v * p.value(px);
                    }
                    let mut c = np;
                    if basis.moments {
                        s[c] += v * basis.planes[0].value(px) * centred(x, w);
                        s[c + 1] += v * basis.planes[0].value(px) * centred(y, h);
                        c += 2;
                    }
                    s[c] += v;
                    s[c + 1] += v * v;
                    s[c + 2] += f64::from(u8::from(nir[px] >= max));
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use coax_msgs::coax_msgs::RawFrame;
    use coax_msgs::image::mono16;
    use coax_msgs::std_msgs::Header;
    use proptest::prelude::*;

    fn xorshift(s: &mut u64) -> u64 {
        *s ^= *s << 13;
        *s ^= *s >> 7;
        *s ^= *s << 17;
        *s
    }

    /// A raw frame whose NIR samples are random in 0..=max, some of them at max.
    fn frame(w: usize, h: usize, bits: u8, seed: u64) -> RawFrame {
        let mut s = seed | 1;
        let max = (1u32 << bits) - 1;
        let samples: Vec<u16> = (0..4 * w * h)
            .map(|_| {
                let r = xorshift(&mut s);
                if r % 17 == 0 { max as u16 } else { (r % u64::from(max + 1)) as u16 }
            })
            .collect();
        RawFrame {
            header: Header::new(0, "f"),
            mosaic: "RGBN".into(),
            bit_depth: bits,
            image: mono16(Header::new(0, "f"), 2 * w as u32, 2 * h as u32, &samples),
            ..Default::default()
        }
    }

    fn planes(w: usize, h: usize, count: usize, seed: u64) -> Vec<QuantPlane> {
        let mut s = seed | 3;
        (0..count)
            .map(|k| {
                let v: Vec<f64> = (0..w * h)
                    .map(|_| {
                        let u = (xorshift(&mut s) % 20001) as f64 / 10000.0 - 1.0;
                        if k == 0 { 1.0 + 0.3 * u } else { u }
                    })
                    .collect();
                QuantPlane::new(&v)
            })
            .collect()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        #[test]
        fn fast_matches_reference(
            w in 1usize..60, h in 1usize..45, win in 1usize..40, stride in 1usize..9,
            nplanes in 1usize..6, moments in any::<bool>(), bits in prop::sample::select(vec![8u8, 12, 16]),
            seed in any::<u64>(),
        ) {
            let nplanes = if moments { nplanes.min(3) } else { nplanes };
            let f = frame(w, h, bits, seed);
            let raw = RawMosaic::from_raw_frame(&f).unwrap();
            let grid = Grid::new(w, h, win, stride);
            let pl = planes(w, h, nplanes, seed);
            let basis = KernelBasis { planes: &pl, moments };
            let m = basis.channels();
            let reference = window_sums_reference(&raw, &basis, &grid);
            let n = (grid.window * grid.window) as f64;
            let max_i = f64::from(raw.max_value());
            for precision in 0..2 {
                let mut fast = vec![f64::NAN; grid.cells() * m];
                let mut sink = |j: usize, row: &[f64]| {
                    fast[j * grid.cols() * m..][..row.len()].copy_from_slice(row);
                };
                if precision == 0 { window_sums::<f32>(&raw, &basis, &grid, &mut sink) } else { window_sums::<f64>(&raw, &basis, &grid, &mut sink) }
                for (cell, (a, b)) in reference.chunks_exact(m).zip(fast.chunks_exact(m)).enumerate() {
                    // integer channels are exact
                    prop_assert_eq!(&a[m - 3..], &b[m - 3..], "cell {}", cell);
                    // products: within f32 rounding of the largest possible window sum
                    let bound = n * max_i * 1.3;
                    let tol = if precision == 0 { 2e-5 * bound } else { 1e-11 * bound };
                    for c in 0..m - 3 {
                        prop_assert!((a[c] - b[c]).abs() <= tol, "cell {} channel {}: {} vs {}", cell, c, a[c], b[c]);
                    }
                }
            }
        }
    }

    #[test]
    fn quantization_is_symmetric_and_bounded() {
        let v = [-2.0, -1.0, 0.0, 0.5, 2.0, f64::NAN];
        let p = QuantPlane::new(&v);
        assert_eq!(p.q[0], -32767);
        assert_eq!(p.q[4], 32767);
        assert_eq!(p.q[5], 0);
        for (i, &x) in v.iter().enumerate().take(5) {
            assert!((p.value(i) - x).abs() <= p.scale / 2.0 + 1e-15);
        }
        assert_eq!(QuantPlane::new(&[0.0, 0.0]).q, vec![0, 0]);
    }
}
