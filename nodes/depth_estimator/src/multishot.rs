//! The multi-shot fast path: per-pixel fits of I_k = F·(c + A_x·cos φ_x,k + A_y·cos φ_y,k) across
//! the K frames of one shift set, streamed one NIR row at a time into windowed sums, so no
//! full-resolution intermediate plane is ever stored.
//!
//! Why it is shaped like this (issue 13, multi-shot speed): the first form stored eleven f64
//! planes at NIR resolution (49 MB a set), re-read them for the box sums and read a 27 MB table of
//! f64 inverses: ≈ 39 ms per set of five frames, nearly all of it memory traffic. Here each
//! frame's NIR row is read once, the per-pixel work runs on row buffers that stay in cache (f32,
//! vectorized), the inverses are f32 (13 MB a set, built once per calibration and shift set),
//! and the per-pixel residual is summed from its K residuals (stable in f32, where the shortcut
//! Σ I² − β·b loses everything to cancellation). The window sums are f64 and taken fresh from a
//! ring of the last `window` rows for every output row (no running sums, so no drift and no
//! poisoning by a singular pixel: those are counted, not marked by NaN).
//!
//! `Estimator::estimate_multishot_reference` is the plain f64 form it is tested against.

use crate::calib::NoiseModel;
use crate::kernel::QuantPlane;
use crate::linalg::{idx, invert_sym3};
use crate::mosaic::RawMosaic;
use crate::window::Grid;

/// Channels per pixel and per window: A_x, A_y, DC, σ²·G⁻¹ (11, 22, 12), RSS/σ², saturated
/// count, A_x², A_y², A_x·A_y, singular count.
pub(crate) const CHANNELS: usize = 12;

/// The channel of the singular-pixel count (a window holding one has no fit).
pub(crate) const SINGULAR: usize = 11;

/// The per-pixel packed 3 × 3 Gram inverses of one set of shifts, f32 (0 where singular), and
/// which pixels are singular (1.0) — depends on the calibration and the set only.
#[derive(Debug)]
pub(crate) struct SetInverses {
    g: [Vec<f32>; 6],
    singular: Vec<f32>,
}

impl SetInverses {
    /// From the quantized basis planes the kernel sums against: the flat field F and, per shift
    /// in the order the frames will be given, F·cos φ_x and F·cos φ_y.
    pub fn new(flat: &QuantPlane, cos_x: &[&QuantPlane], cos_y: &[&QuantPlane]) -> Self {
        let npx = flat.q.len();
        let mut g: [Vec<f32>; 6] = std::array::from_fn(|_| Vec::with_capacity(npx));
        let mut singular = Vec::with_capacity(npx);
        for px in 0..npx {
            let mut m = [0.0f64; 6];
            for (bx, by) in cos_x.iter().zip(cos_y) {
                let f = [flat.value(px), bx.value(px), by.value(px)];
                for r in 0..3 {
                    for c in 0..=r {
                        m[idx(r, c)] += f[r] * f[c];
                    }
                }
            }
            let inv = invert_sym3(&m);
            singular.push(if inv.is_some() { 0.0 } else { 1.0 });
            let inv = inv.unwrap_or([0.0; 6]);
            for (plane, v) in g.iter_mut().zip(inv) {
                plane.push(v as f32);
            }
        }
        Self { g, singular }
    }
}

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
    /// per-pixel scratch: Σ_k I, Σ_k B_x·I, Σ_k B_y·I
    b0: Vec<f32>,
    b1: Vec<f32>,
    b2: Vec<f32>,
    /// ring of the last `window` rows of channels: `ring[slot][channel][x]`
    ring: Vec<[Vec<f32>; CHANNELS]>,
    /// per channel: the column sums of the current window rows
    col: [Vec<f64>; CHANNELS],
    /// window sums of one output row, `CHANNELS` per cell
    pub sums: Vec<f64>,
}

/// What the streamed kernel reads.
pub(crate) struct SetInputs<'a> {
    pub frames: &'a [RawMosaic<'a>],
    pub shots: &'a [ShotBasis<'a>],
    pub flat: &'a QuantPlane,
    pub inverses: &'a SetInverses,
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
    for b in [&mut scratch.b0, &mut scratch.b1, &mut scratch.b2] {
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
    scratch.sums.resize(cols.len() * CHANNELS, 0.0);
    let w = grid.width;
    let mut next_row = rows.start;
    for y in y_lo..y_hi {
        for (frame, out) in inp.frames.iter().zip(&mut scratch.samples) {
            frame.nir_span_into(y, x_lo, &mut scratch.raw);
            out.iter_mut().zip(&scratch.raw).for_each(|(o, &s)| *o = f32::from(s));
        }
        let slot = &mut scratch.ring[y % n];
        let px = y * w + x_lo..y * w + x_hi;
        let mut b = RowBuffers { b0: &mut scratch.b0, b1: &mut scratch.b1, b2: &mut scratch.b2 };
        pixel_row(inp, px, &scratch.samples, &mut b, slot);
        while next_row < rows.end && grid.y0(next_row) + n - 1 == y {
            // The window of this output row is rows y + 1 − n ..= y, all in the ring.
            for (c, col) in scratch.col.iter_mut().enumerate() {
                column_sums(col, &scratch.ring, c);
            }
            for (cell, i) in cols.clone().enumerate() {
                let x0 = grid.x0(i) - x_lo;
                let out = &mut scratch.sums[cell * CHANNELS..][..CHANNELS];
                for (o, col) in out.iter_mut().zip(&scratch.col) {
                    *o = col[x0..x0 + n].iter().sum();
                }
            }
            emit(next_row, &scratch.sums);
            next_row += 1;
        }
    }
}

avx2_twin! {
    /// `col` = Σ over the ring's rows of channel `c`, in f64.
    fn column_sums, column_sums_avx2 => column_sums_any(col: &mut [f64], ring: &[[Vec<f32>; CHANNELS]], c: usize)
}

#[inline(always)]
fn column_sums_any(col: &mut [f64], ring: &[[Vec<f32>; CHANNELS]], c: usize) {
    col.iter_mut().for_each(|v| *v = 0.0);
    for slot in ring {
        col.iter_mut().zip(&slot[c]).for_each(|(v, &x)| *v += f64::from(x));
    }
}

struct RowBuffers<'a> {
    b0: &'a mut [f32],
    b1: &'a mut [f32],
    b2: &'a mut [f32],
}

avx2_twin! {
    /// The channels of the pixels `px` (flat indices of one row) into `out`.
    fn pixel_row, pixel_row_avx2 => pixel_row_any(inp: &SetInputs, px: std::ops::Range<usize>, samples: &[Vec<f32>],
        b: &mut RowBuffers, out: &mut [Vec<f32>; CHANNELS])
}

/// Loops over the row with the shot loop outside, so each one is a plain vectorizable pass over
/// contiguous slices.
#[inline(always)]
fn pixel_row_any(
    inp: &SetInputs,
    px: std::ops::Range<usize>,
    samples: &[Vec<f32>],
    b: &mut RowBuffers,
    out: &mut [Vec<f32>; CHANNELS],
) {
    let (start, len) = (px.start, px.len());
    let (b0, b1, b2) = (&mut b.b0[..len], &mut b.b1[..len], &mut b.b2[..len]);
    let [ax, ay, dc, v11, v22, v12, rss, sat, axx, ayy, axy, sing] = out;
    let (ax, ay, dc, rss, sat) = (&mut ax[..len], &mut ay[..len], &mut dc[..len], &mut rss[..len], &mut sat[..len]);
    let max = inp.max;
    // b_r = Σ_k B_r,k·I_k (the flat field's factor is applied once, below) and the saturated count.
    for (k, (shot, s)) in inp.shots.iter().zip(samples).enumerate() {
        let s = &s[..len];
        let (qx, sx) = (&shot.cos_x.q[start..][..len], shot.cos_x.scale as f32);
        let (qy, sy) = (&shot.cos_y.q[start..][..len], shot.cos_y.scale as f32);
        let it = b0.iter_mut().zip(b1.iter_mut()).zip(b2.iter_mut()).zip(sat.iter_mut());
        for ((((b0, b1), b2), sat), ((&i, &qx), &qy)) in it.zip(s.iter().zip(qx).zip(qy)) {
            let hit = if i >= max { 1.0 } else { 0.0 };
            let (bx, by) = (f32::from(qx) * sx, f32::from(qy) * sy);
            if k == 0 {
                (*b0, *b1, *b2, *sat) = (i, bx * i, by * i, hit);
            } else {
                (*b0, *b1, *b2, *sat) = (*b0 + i, *b1 + bx * i, *b2 + by * i, *sat + hit);
            }
        }
    }
    // β = G⁻¹·b, with b_0 = F·Σ I.
    let (fq, fs) = (&inp.flat.q[start..][..len], inp.flat.scale as f32);
    let g: [&[f32]; 6] = std::array::from_fn(|e| &inp.inverses.g[e][start..][..len]);
    for x in 0..len {
        let f = f32::from(fq[x]) * fs;
        let b = [f * b0[x], b1[x], b2[x]];
        let gi = |r: usize, c: usize| g[idx(r, c)][x];
        let beta: [f32; 3] = std::array::from_fn(|r| gi(r, 0) * b[0] + gi(r, 1) * b[1] + gi(r, 2) * b[2]);
        dc[x] = beta[0];
        ax[x] = beta[1];
        ay[x] = beta[2];
    }
    // RSS from the residuals themselves.
    for (k, (shot, s)) in inp.shots.iter().zip(samples).enumerate() {
        let s = &s[..len];
        let (qx, sx) = (&shot.cos_x.q[start..][..len], shot.cos_x.scale as f32);
        let (qy, sy) = (&shot.cos_y.q[start..][..len], shot.cos_y.scale as f32);
        for x in 0..len {
            let f = f32::from(fq[x]) * fs;
            let model = f * dc[x] + f32::from(qx[x]) * sx * ax[x] + f32::from(qy[x]) * sy * ay[x];
            let r = s[x] - model;
            rss[x] = if k == 0 { r * r } else { rss[x] + r * r };
        }
    }
    let nm = inp.noise;
    let (off, per, per2) = (nm.var_offset_dn2 as f32, nm.var_per_dn as f32, nm.var_per_dn2 as f32);
    let (v11, v22, v12) = (&mut v11[..len], &mut v22[..len], &mut v12[..len]);
    let (axx, ayy, axy, sing) = (&mut axx[..len], &mut ayy[..len], &mut axy[..len], &mut sing[..len]);
    let singular = &inp.inverses.singular[start..][..len];
    for x in 0..len {
        // NoiseModel::variance at the pixel's mean level F·c.
        let m = f32::from(fq[x]) * fs * dc[x];
        let var = (off + (per + per2 * m) * m).max(0.25);
        v11[x] = var * g[idx(1, 1)][x];
        v22[x] = var * g[idx(2, 2)][x];
        v12[x] = var * g[idx(1, 2)][x];
        rss[x] /= var;
        axx[x] = ax[x] * ax[x];
        ayy[x] = ay[x] * ay[x];
        axy[x] = ax[x] * ay[x];
        sing[x] = singular[x];
    }
}
