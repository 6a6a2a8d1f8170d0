//! The multi-shot fast path: per-pixel fits of I_k = F·(c + A_x·cos φ_x,k + A_y·cos φ_y,k) across
//! the K frames of one shift set, streamed one NIR row at a time into windowed sums, so no
//! full-resolution intermediate plane is ever stored.
//!
//! Why it is shaped like this (issue 13, multi-shot speed): the first form stored eleven f64
//! planes at NIR resolution (49 MB a set), re-read them for the box sums and read a 27 MB table of
//! f64 inverses: ≈ 39 ms per set of five frames, nearly all of it memory traffic. Here each
//! frame's NIR row is read once, the per-pixel work runs on row buffers that stay in cache (f32,
//! vectorized), each pixel's 3 × 3 Gram matrix is summed and inverted from the basis values the
//! fit reads anyway (no table per shift set: any subset of shifts costs the same, nothing to
//! build), and the per-pixel residual is summed from its K residuals (stable in f32, where the
//! shortcut Σ I² − β·b loses everything to cancellation). The window sums are taken fresh from
//! a ring of the last `window` rows for every output row (column sums in f32, along the row in
//! f64; no running sums, so no drift and no poisoning by a singular pixel: those are counted,
//! not marked by NaN).
//!
//! `Estimator::estimate_multishot_reference` is the plain f64 form it is tested against.

use crate::calib::NoiseModel;
use crate::kernel::QuantPlane;
use crate::mosaic::RawMosaic;
use crate::window::Grid;

/// Channels per pixel and per window: A_x, A_y, DC, σ²·G⁻¹ (11, 22, 12), RSS/σ², saturated
/// count, A_x², A_y², A_x·A_y, singular count.
pub(crate) const CHANNELS: usize = 12;

/// The channel of the singular-pixel count (a window holding one has no fit).
pub(crate) const SINGULAR: usize = 11;

/// The basis of one frame of the set: its quantized planes F·cos φ_x, F·cos φ_y.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ShotBasis<'a> {
    pub cos_x: &'a QuantPlane,
    pub cos_y: &'a QuantPlane,
}

/// Row buffers reused across rows and sets.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    /// per shot: the row's NIR samples as read, then as f32
    raw: Vec<u16>,
    samples: Vec<Vec<f32>>,
    /// per-pixel scratch: Σ_k I, Σ_k B_x·I, Σ_k B_y·I and the Gram sums Σ_k B_x, Σ_k B_y,
    /// Σ_k B_x², Σ_k B_x·B_y, Σ_k B_y²
    b: [Vec<f32>; 8],
    /// ring of the last `window` rows of channels: `ring[slot][channel][x]`
    ring: Vec<[Vec<f32>; CHANNELS]>,
    /// per channel: the column sums of the current window rows (f32: sums of `window` values,
    /// rounding at 1e-7 of their magnitude, far below the noise of any of them)
    col: [Vec<f32>; CHANNELS],
    /// prefix sums of `col` along the row, f64, interleaved: `prefix[x * CHANNELS + c]` is the
    /// sum of channel `c` over columns before `x`
    prefix: Vec<f64>,
    /// window sums of one output row, `CHANNELS` per cell
    pub sums: Vec<f64>,
}

/// What the streamed kernel reads.
pub(crate) struct SetInputs<'a> {
    pub frames: &'a [RawMosaic<'a>],
    pub shots: &'a [ShotBasis<'a>],
    pub flat: &'a QuantPlane,
    pub noise: NoiseModel,
    /// samples at or above this are counted as saturated
    pub max: f32,
}

/// The window sums of every output row in `rows`, columns `cols` (their windows only are read):
/// `emit(j, sums)` with `CHANNELS` sums per cell of `cols`, in order.
pub(crate) fn window_sums(
    inp: &SetInputs,
    grid: &Grid,
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
    scratch: &mut Scratch,
    mut emit: impl FnMut(usize, &[f64]),
) {
    if rows.is_empty() || cols.is_empty() {
        return;
    }
    let n = grid.window;
    let (x_lo, x_hi) = (grid.x0(cols.start), grid.x0(cols.end - 1) + n);
    let (y_lo, y_hi) = (grid.y0(rows.start), grid.y0(rows.end - 1) + n);
    let len = x_hi - x_lo;
    let k = inp.frames.len();
    scratch.raw.resize(len, 0);
    scratch.samples.resize_with(k, Vec::new);
    for s in &mut scratch.samples {
        s.resize(len, 0.0);
    }
    for b in &mut scratch.b {
        b.resize(len, 0.0);
    }
    scratch.ring.resize_with(n, || std::array::from_fn(|_| Vec::new()));
    for slot in &mut scratch.ring {
        for c in slot.iter_mut() {
            c.resize(len, 0.0);
        }
    }
    for c in &mut scratch.col {
        c.resize(len, 0.0);
    }
    scratch.prefix.resize((len + 1) * CHANNELS, 0.0);
    scratch.sums.resize(cols.len() * CHANNELS, 0.0);
    let w = grid.width;
    let mut next_row = rows.start;
    for y in y_lo..y_hi {
        for (frame, out) in inp.frames.iter().zip(&mut scratch.samples) {
            nir_samples(frame, y, x_lo, &mut scratch.raw, out);
        }
        let slot = &mut scratch.ring[y % n];
        let px = y * w + x_lo..y * w + x_hi;
        pixel_row(inp, px, &scratch.samples, &mut scratch.b, slot);
        while next_row < rows.end && grid.y0(next_row) + n - 1 == y {
            // The window of this output row is rows y + 1 − n ..= y, all in the ring.
            for (c, col) in scratch.col.iter_mut().enumerate() {
                column_sums(col, &scratch.ring, c);
            }
            prefix_sums(&scratch.col, &mut scratch.prefix);
            for (cell, i) in cols.clone().enumerate() {
                let x0 = grid.x0(i) - x_lo;
                let (lo, hi) = (
                    &scratch.prefix[x0 * CHANNELS..][..CHANNELS],
                    &scratch.prefix[(x0 + n) * CHANNELS..][..CHANNELS],
                );
                let out = &mut scratch.sums[cell * CHANNELS..][..CHANNELS];
                for ((o, &hi), &lo) in out.iter_mut().zip(hi).zip(lo) {
                    *o = hi - lo;
                }
            }
            emit(next_row, &scratch.sums);
            next_row += 1;
        }
    }
}

avx2_twin! {
    /// The NIR samples of row `y` from column `x_lo` on, as f32 (`raw` is scratch of the same
    /// length): the mosaic's words unpacked with AVX2 where the CPU has it.
    fn nir_samples, nir_samples_avx2 => nir_samples_any(frame: &RawMosaic, y: usize, x_lo: usize, raw: &mut [u16],
        out: &mut [f32])
}

#[inline(always)]
fn nir_samples_any(frame: &RawMosaic, y: usize, x_lo: usize, raw: &mut [u16], out: &mut [f32]) {
    frame.nir_span_into(y, x_lo, raw);
    out.iter_mut().zip(&*raw).for_each(|(o, &s)| *o = f32::from(s));
}

avx2_twin! {
    /// `col` = Σ over the ring's rows of channel `c`.
    fn column_sums, column_sums_avx2 => column_sums_any(col: &mut [f32], ring: &[[Vec<f32>; CHANNELS]], c: usize)
}

#[inline(always)]
fn column_sums_any(col: &mut [f32], ring: &[[Vec<f32>; CHANNELS]], c: usize) {
    col.iter_mut().for_each(|v| *v = 0.0);
    for slot in ring {
        col.iter_mut().zip(&slot[c]).for_each(|(v, &x)| *v += x);
    }
}

/// Prefix sums of every channel of `col` along the row, all channels in one loop: twelve
/// independent chains of additions instead of one long chain per channel (a chain of
/// dependent additions waits on each one's latency).
fn prefix_sums(col: &[Vec<f32>; CHANNELS], prefix: &mut [f64]) {
    let len = col[0].len();
    let mut acc = [0.0f64; CHANNELS];
    prefix[..CHANNELS].fill(0.0);
    for (x, out) in prefix[CHANNELS..].chunks_exact_mut(CHANNELS).take(len).enumerate() {
        for c in 0..CHANNELS {
            acc[c] += f64::from(col[c][x]);
        }
        out.copy_from_slice(&acc);
    }
}

avx2_twin! {
    /// The channels of the pixels `px` (flat indices of one row) into `out`.
    fn pixel_row, pixel_row_avx2 => pixel_row_any(inp: &SetInputs, px: std::ops::Range<usize>, samples: &[Vec<f32>],
        b: &mut [Vec<f32>; 8], out: &mut [Vec<f32>; CHANNELS])
}

/// A pixel's Gram matrix counts as singular below this determinant, relative to the cube of its
/// largest diagonal entry (f32: the f64 reference uses 1e-12).
const SINGULAR_DET: f32 = 1e-5;

/// Loops over the row with the shot loop outside, so each one is a plain vectorizable pass over
/// contiguous slices (measured: the same steps on `[f32; 8]` lanes with the shot loop inside
/// were slower, the compiler spilling the accumulators). The Gram matrix of each pixel is
/// summed and inverted here, from the basis values the fit reads anyway: a stored table of
/// inverses (24 bytes a pixel per shift set) was a third of the memory traffic of a set, and
/// every new set of shifts needed one.
#[inline(always)]
fn pixel_row_any(
    inp: &SetInputs,
    px: std::ops::Range<usize>,
    samples: &[Vec<f32>],
    b: &mut [Vec<f32>; 8],
    out: &mut [Vec<f32>; CHANNELS],
) {
    let (start, len) = (px.start, px.len());
    let [b0, b1, b2, sx, sy, sxx, sxy, syy] = b;
    let (b0, b1, b2) = (&mut b0[..len], &mut b1[..len], &mut b2[..len]);
    let (sx, sy, sxx, sxy, syy) =
        (&mut sx[..len], &mut sy[..len], &mut sxx[..len], &mut sxy[..len], &mut syy[..len]);
    let [ax, ay, dc, v11, v22, v12, rss, sat, axx, ayy, axy, sing] = out;
    let (ax, ay, dc, rss, sat) =
        (&mut ax[..len], &mut ay[..len], &mut dc[..len], &mut rss[..len], &mut sat[..len]);
    let (v11, v22, v12) = (&mut v11[..len], &mut v22[..len], &mut v12[..len]);
    let (axx, ayy, axy, sing) = (&mut axx[..len], &mut ayy[..len], &mut axy[..len], &mut sing[..len]);
    let max = inp.max;
    // b_r = Σ_k B_r,k·I_k (the flat field's factor of b_0 is applied below), the Gram sums and
    // the saturated count.
    for (k, (shot, s)) in inp.shots.iter().zip(samples).enumerate() {
        let s = &s[..len];
        let (qx, scale_x) = (&shot.cos_x.q[start..][..len], shot.cos_x.scale as f32);
        let (qy, scale_y) = (&shot.cos_y.q[start..][..len], shot.cos_y.scale as f32);
        for x in 0..len {
            let i = s[x];
            let hit = if i >= max { 1.0 } else { 0.0 };
            let (bx, by) = (f32::from(qx[x]) * scale_x, f32::from(qy[x]) * scale_y);
            if k == 0 {
                (b0[x], b1[x], b2[x], sat[x]) = (i, bx * i, by * i, hit);
                (sx[x], sy[x], sxx[x], sxy[x], syy[x]) = (bx, by, bx * bx, bx * by, by * by);
            } else {
                (b0[x], b1[x], b2[x], sat[x]) = (b0[x] + i, b1[x] + bx * i, b2[x] + by * i, sat[x] + hit);
                sx[x] += bx;
                sy[x] += by;
                sxx[x] += bx * bx;
                sxy[x] += bx * by;
                syy[x] += by * by;
            }
        }
    }
    // G = Σ_k (F, B_x, B_y)ᵀ(F, B_x, B_y), its inverse (closed form, as `invert_sym3`), and
    // β = G⁻¹·b. The inverse's entries 11, 22, 12 wait in v11, v22, v12 for the noise variance.
    let shots = inp.shots.len() as f32;
    let (fq, fs) = (&inp.flat.q[start..][..len], inp.flat.scale as f32);
    for x in 0..len {
        let f = f32::from(fq[x]) * fs;
        // packed [00, 01, 11, 02, 12, 22]
        let (a, bb, d, c, e, ff) = (shots * f * f, f * sx[x], sxx[x], f * sy[x], sxy[x], syy[x]);
        let c00 = d * ff - e * e;
        let c01 = c * e - bb * ff;
        let c02 = bb * e - c * d;
        let det = a * c00 + bb * c01 + c * c02;
        let scale = a.max(d).max(ff);
        let ok = det.abs() > SINGULAR_DET * scale * scale * scale;
        let inv = if ok { 1.0 / det } else { 0.0 };
        let (c11, c12, c22) = (a * ff - c * c, bb * c - a * e, a * d - bb * bb);
        let g = [c00 * inv, c01 * inv, c11 * inv, c02 * inv, c12 * inv, c22 * inv];
        let bv = [f * b0[x], b1[x], b2[x]];
        dc[x] = g[0] * bv[0] + g[1] * bv[1] + g[3] * bv[2];
        ax[x] = g[1] * bv[0] + g[2] * bv[1] + g[4] * bv[2];
        ay[x] = g[3] * bv[0] + g[4] * bv[1] + g[5] * bv[2];
        v11[x] = g[2];
        v22[x] = g[5];
        v12[x] = g[4];
        sing[x] = if ok { 0.0 } else { 1.0 };
    }
    // RSS from the residuals themselves.
    for (k, (shot, s)) in inp.shots.iter().zip(samples).enumerate() {
        let s = &s[..len];
        let (qx, scale_x) = (&shot.cos_x.q[start..][..len], shot.cos_x.scale as f32);
        let (qy, scale_y) = (&shot.cos_y.q[start..][..len], shot.cos_y.scale as f32);
        for x in 0..len {
            let f = f32::from(fq[x]) * fs;
            let model = f * dc[x] + f32::from(qx[x]) * scale_x * ax[x] + f32::from(qy[x]) * scale_y * ay[x];
            let r = s[x] - model;
            rss[x] = if k == 0 { r * r } else { rss[x] + r * r };
        }
    }
    let nm = inp.noise;
    let (off, per, per2) = (nm.var_offset_dn2 as f32, nm.var_per_dn as f32, nm.var_per_dn2 as f32);
    for x in 0..len {
        // NoiseModel::variance at the pixel's mean level F·c.
        let m = f32::from(fq[x]) * fs * dc[x];
        let var = (off + (per + per2 * m) * m).max(0.25);
        v11[x] *= var;
        v22[x] *= var;
        v12[x] *= var;
        rss[x] /= var;
        axx[x] = ax[x] * ax[x];
        ayy[x] = ay[x] * ay[x];
        axy[x] = ax[x] * ay[x];
    }
}
