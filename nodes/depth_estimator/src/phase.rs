//! Measuring a grating as the sensor sees it: local frequency vector, orientation and phase map,
//! from a flat-target NIR plane. The co-axial design has no parallax, so the map measured once
//! per (sub-range, pattern, shift) holds at every depth.
//!
//! Model: phase(x, y) = 2π(α·x + β·y) + φ0 + δ(x, y), with (α, β) in cycles/pixel found by a
//! global Fourier peak search and δ a smooth correction (lens distortion, field effects) measured
//! per tile and interpolated bilinearly.

use crate::linalg::{idx, invert_symmetric};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Which way a grating's stripes vary on the sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// phase varies mostly along x (sensor columns)
    X,
    /// phase varies mostly along y (sensor rows)
    Y,
}

/// A measured grating.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GratingModel {
    /// dominant axis
    pub axis: Axis,
    /// frequency along x, cycles/pixel
    pub alpha_cpp: f64,
    /// frequency along y, cycles/pixel
    pub beta_cpp: f64,
    /// phase at pixel (0, 0) centre offset: phase(x, y) uses pixel centres x = u + 0.5
    pub phi0_rad: f64,
    /// correction tiles: columns
    pub tiles_x: usize,
    /// correction tiles: rows
    pub tiles_y: usize,
    /// tile side, pixels
    pub tile_px: usize,
    /// per-tile phase correction, radians (row-major `tiles_y × tiles_x`)
    pub correction_rad: Vec<f64>,
    /// modulation amplitude of the fundamental in the frame it was measured on (DN)
    pub amplitude_dn: f64,
}

/// Hann taper over `n` samples: suppresses the leakage of the negative-frequency image and of the
/// other grating, which would otherwise bias the frequency peak by ~1e-4 cycles/pixel.
fn hann(i: usize, n: usize) -> f64 {
    0.5 - 0.5 * (TAU * (i as f64 + 0.5) / n as f64).cos()
}

fn correlate(plane: &[f32], w: usize, h: usize, alpha: f64, beta: f64, step: usize) -> (f64, f64) {
    let (mut re, mut im) = (0.0f64, 0.0f64);
    let wx: Vec<f64> = (0..w).map(|x| hann(x, w)).collect();
    // Rotate a phasor along each row instead of calling sin/cos per pixel.
    let (dre, dim) = ((TAU * alpha * step as f64).cos(), -(TAU * alpha * step as f64).sin());
    for y in (0..h).step_by(step) {
        let row = &plane[y * w..][..w];
        let mean =
            row.iter().step_by(step).map(|&v| f64::from(v)).sum::<f64>() / row.len().div_ceil(step) as f64;
        let p0 = TAU * (alpha * 0.5 + beta * (y as f64 + 0.5));
        let (mut cr, mut ci) = (p0.cos(), -p0.sin());
        let wy = hann(y, h);
        for x in (0..w).step_by(step) {
            let v = (f64::from(row[x]) - mean) * wx[x] * wy;
            re += v * cr;
            im += v * ci;
            let nr = cr * dre - ci * dim;
            ci = cr * dim + ci * dre;
            cr = nr;
        }
    }
    (re, im)
}

/// Strongest grating frequency along `axis` in the period range [min_period, max_period] pixels,
/// as (α, β, |peak|). Rows (or columns) are demeaned first, so the DC and the orthogonal grating do
/// not contribute.
pub fn find_grating(
    plane: &[f32],
    w: usize,
    h: usize,
    axis: Axis,
    min_period_px: f64,
    max_period_px: f64,
) -> (f64, f64, f64) {
    let score = |a: f64, b: f64, step: usize| {
        let (re, im) = match axis {
            Axis::X => correlate(plane, w, h, a, b, step),
            Axis::Y => correlate_y(plane, w, h, a, b, step),
        };
        re.hypot(im)
    };
    let (fmin, fmax) = (1.0 / max_period_px, 1.0 / min_period_px);
    let extent = match axis {
        Axis::X => w,
        Axis::Y => h,
    } as f64;
    // Coarse scan: resolution half a cycle over the extent.
    let df = 0.5 / extent;
    let mut best = (fmin, 0.0f64);
    let mut f = fmin;
    while f <= fmax {
        let s = score(f, 0.0, 2);
        if s > best.1 {
            best = (f, s);
        }
        f += df;
    }
    // Refine frequency and the orthogonal component (small rotation) by shrinking steps.
    let (mut fa, mut fb) = (best.0, 0.0f64);
    // Decimated scores while the steps are coarse (4× cheaper), full resolution at the end.
    let mut best_score = score(fa, fb, 2);
    let other = match axis {
        Axis::X => h,
        Axis::Y => w,
    } as f64;
    let mut steps = (df, 1.0 / other);
    for iteration in 0..48 {
        let step = if iteration < 36 { 2 } else { 1 };
        if iteration == 36 {
            best_score = score(fa, fb, 1);
        }
        let mut improved = false;
        for (da, db) in [(steps.0, 0.0), (-steps.0, 0.0), (0.0, steps.1), (0.0, -steps.1)] {
            let s = score(fa + da, fb + db, step);
            if s > best_score {
                best_score = s;
                fa += da;
                fb += db;
                improved = true;
            }
        }
        if !improved {
            steps = (steps.0 * 0.5, steps.1 * 0.5);
        }
    }
    let n = (w * h) as f64;
    match axis {
        Axis::X => (fa, fb, 8.0 * best_score / n),
        Axis::Y => (fb, fa, 8.0 * best_score / n),
    }
}

fn correlate_y(plane: &[f32], w: usize, h: usize, beta: f64, alpha: f64, step: usize) -> (f64, f64) {
    // Same as `correlate` along columns: demean each column, correlate with exp(-i·phase).
    let mut col_mean = vec![0.0f64; w];
    let rows = h.div_ceil(step) as f64;
    for y in (0..h).step_by(step) {
        for (m, &v) in col_mean.iter_mut().zip(&plane[y * w..][..w]) {
            *m += f64::from(v);
        }
    }
    col_mean.iter_mut().for_each(|m| *m /= rows);
    let (mut re, mut im) = (0.0, 0.0);
    let wx: Vec<f64> = (0..w).map(|x| hann(x, w)).collect();
    let (dre, dim) = ((TAU * alpha * step as f64).cos(), -(TAU * alpha * step as f64).sin());
    for y in (0..h).step_by(step) {
        let row = &plane[y * w..][..w];
        let p0 = TAU * (alpha * 0.5 + beta * (y as f64 + 0.5));
        let (mut cr, mut ci) = (p0.cos(), -p0.sin());
        let wy = hann(y, h);
        for x in (0..w).step_by(step) {
            let v = (f64::from(row[x]) - col_mean[x]) * wx[x] * wy;
            re += v * cr;
            im += v * ci;
            let nr = cr * dre - ci * dim;
            ci = cr * dim + ci * dre;
            cr = nr;
        }
    }
    (re, im)
}

/// Measure both gratings: global frequency (from [`find_grating`]) and phase, then a per-tile
/// phase correction from a joint least-squares fit of both gratings (the two are not orthogonal
/// over a tile, so fitting one at a time would leak the other into it). The x grating is measured
/// on `plane_x` (where it is strongest) and the y grating on `plane_y`.
pub fn measure_pair(
    plane_x: &[f32],
    plane_y: &[f32],
    w: usize,
    h: usize,
    freq_x: (f64, f64),
    freq_y: (f64, f64),
    tile_px: usize,
) -> (GratingModel, GratingModel) {
    let global = |plane: &[f32], axis: Axis, (a, b): (f64, f64)| {
        let (re, im) = match axis {
            Axis::X => correlate(plane, w, h, a, b, 1),
            Axis::Y => correlate_y(plane, w, h, b, a, 1),
        };
        // correlation with exp(-i·2π(αx+βy)) under a Hann taper = (n/8)·A·exp(iφ0)
        GratingModel {
            axis,
            alpha_cpp: a,
            beta_cpp: b,
            phi0_rad: im.atan2(re),
            tiles_x: w.div_ceil(tile_px),
            tiles_y: h.div_ceil(tile_px),
            tile_px,
            correction_rad: vec![0.0; w.div_ceil(tile_px) * h.div_ceil(tile_px)],
            amplitude_dn: 8.0 * re.hypot(im) / (w * h) as f64,
        }
    };
    let mut gx = global(plane_x, Axis::X, freq_x);
    let mut gy = global(plane_y, Axis::Y, freq_y);
    let cx = tile_corrections(plane_x, w, h, &gx, &gy, tile_px, 0);
    let cy = tile_corrections(plane_y, w, h, &gx, &gy, tile_px, 1);
    gx.correction_rad = cx;
    gy.correction_rad = cy;
    (gx, gy)
}

/// Per tile: fit c + a·cos φx + b·sin φx + c·cos φy + d·sin φy and return the residual phase of
/// grating `which` (0 = x, 1 = y) against its global model.
fn tile_corrections(
    plane: &[f32],
    w: usize,
    h: usize,
    gx: &GratingModel,
    gy: &GratingModel,
    tile_px: usize,
    which: usize,
) -> Vec<f64> {
    let (tx_n, ty_n) = (w.div_ceil(tile_px), h.div_ceil(tile_px));
    let mut out = vec![0.0; tx_n * ty_n];
    for ty in 0..ty_n {
        for tx in 0..tx_n {
            let (x0, y0) = (tx * tile_px, ty * tile_px);
            let (x1, y1) = ((x0 + tile_px).min(w), (y0 + tile_px).min(h));
            let mut ata = [0.0f64; 15];
            let mut atb = [0.0f64; 5];
            for y in y0..y1 {
                for x in x0..x1 {
                    let (px, py) = (
                        gx.global_phase(x as f64 + 0.5, y as f64 + 0.5),
                        gy.global_phase(x as f64 + 0.5, y as f64 + 0.5),
                    );
                    let f = [1.0, px.cos(), px.sin(), py.cos(), py.sin()];
                    let v = f64::from(plane[y * w + x]);
                    for i in 0..5 {
                        atb[i] += f[i] * v;
                        for j in 0..=i {
                            ata[idx(i, j)] += f[i] * f[j];
                        }
                    }
                }
            }
            let Some(inv) = invert_symmetric(&ata, 5) else {
                continue;
            };
            let beta: Vec<f64> = (0..5).map(|i| (0..5).map(|k| inv[idx(i, k)] * atb[k]).sum()).collect();
            // a·cos φ + b·sin φ = A·cos(φ − δ) with δ = atan2(b, a): the true phase is φ − δ.
            let (a, b) = if which == 0 { (beta[1], beta[2]) } else { (beta[3], beta[4]) };
            out[ty * tx_n + tx] = -(b.atan2(a));
        }
    }
    out
}

impl GratingModel {
    fn global_phase(&self, x: f64, y: f64) -> f64 {
        TAU * (self.alpha_cpp * x + self.beta_cpp * y) + self.phi0_rad
    }

    /// Phase at pixel centre (x, y), with the bilinear tile correction.
    pub fn phase(&self, x: f64, y: f64) -> f64 {
        // Corrections are small (|δ| ≪ π), so plain bilinear interpolation needs no unwrapping.
        let d = crate::linalg::bilinear_tiles(
            &self.correction_rad,
            self.tiles_x,
            self.tiles_y,
            self.tile_px,
            x,
            y,
        );
        self.global_phase(x, y) + d
    }

    /// Period along the dominant direction, pixels.
    pub fn period_px(&self) -> f64 {
        1.0 / self.alpha_cpp.hypot(self.beta_cpp)
    }

    /// cos and sin of the phase at every pixel centre.
    pub fn basis_planes(&self, w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
        let mut c = vec![0.0f32; w * h];
        let mut s = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let p = self.phase(x as f64 + 0.5, y as f64 + 0.5);
                c[y * w + x] = p.cos() as f32;
                s[y * w + x] = p.sin() as f32;
            }
        }
        (c, s)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// A synthetic crossed grating with a known small rotation and phases; the measurement must
    /// recover frequency, orientation and per-pixel phase.
    #[test]
    fn recovers_rotated_crossed_grating() {
        let (w, h) = (256, 160);
        let (ax, bx, px) = (1.0 / 21.3, 0.0009, 0.7);
        let (ay, by, py) = (-0.0011, 1.0 / 23.9, -2.1);
        let plane: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
                (2000.0
                    + 600.0 * (TAU * (ax * x + bx * y) + px).cos()
                    + 300.0 * (TAU * (ay * x + by * y) + py).cos()) as f32
            })
            .collect();
        let (a, b, amp) = find_grating(&plane, w, h, Axis::X, 8.0, 64.0);
        assert!((a - ax).abs() < 2e-5 && (b - bx).abs() < 5e-5, "{a} {b}");
        assert!((amp - 600.0).abs() < 30.0, "{amp}");
        let (a2, b2, _) = find_grating(&plane, w, h, Axis::Y, 8.0, 64.0);
        assert!((b2 - by).abs() < 2e-5 && (a2 - ay).abs() < 5e-5, "{a2} {b2}");
        let (gx, gy) = measure_pair(&plane, &plane, w, h, (a, b), (a2, b2), 32);
        for &(x, y) in &[(10.5, 10.5), (128.5, 80.5), (250.5, 150.5)] {
            let wrap = |d: f64| (d + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI;
            let ex = TAU * (ax * x + bx * y) + px;
            let ey = TAU * (ay * x + by * y) + py;
            assert!(wrap(gx.phase(x, y) - ex).abs() < 0.05, "x grating at {x},{y}");
            assert!(wrap(gy.phase(x, y) - ey).abs() < 0.05, "y grating at {x},{y}");
        }
    }
}
