//! Small dense linear algebra for the per-window least-squares fits (packed symmetric storage).

/// Entries of a packed symmetric `p × p` matrix.
pub fn packed_len(p: usize) -> usize {
    p * (p + 1) / 2
}

/// Index of (i, j) in packed lower-triangular storage.
pub fn idx(i: usize, j: usize) -> usize {
    let (a, b) = if i <= j { (i, j) } else { (j, i) };
    b * (b + 1) / 2 + a
}

/// Invert a small symmetric positive-definite matrix (packed lower) by Gauss–Jordan with partial
/// pivoting; `None` when singular (a window where the gratings are not separable).
pub fn invert_symmetric(packed: &[f64], p: usize) -> Option<Vec<f64>> {
    let mut a = vec![0.0; p * 2 * p];
    for i in 0..p {
        for j in 0..p {
            a[i * 2 * p + j] = packed[idx(i, j)];
        }
        a[i * 2 * p + p + i] = 1.0;
    }
    let scale = (0..p).map(|i| packed[idx(i, i)].abs()).fold(0.0, f64::max).max(1e-300);
    for col in 0..p {
        let piv = (col..p).max_by(|&x, &y| a[x * 2 * p + col].abs().total_cmp(&a[y * 2 * p + col].abs()))?;
        if a[piv * 2 * p + col].abs() < 1e-10 * scale {
            return None;
        }
        if piv != col {
            for k in 0..2 * p {
                a.swap(piv * 2 * p + k, col * 2 * p + k);
            }
        }
        let d = a[col * 2 * p + col];
        for k in 0..2 * p {
            a[col * 2 * p + k] /= d;
        }
        for r in 0..p {
            if r != col {
                let f = a[r * 2 * p + col];
                if f != 0.0 {
                    for k in 0..2 * p {
                        a[r * 2 * p + k] -= f * a[col * 2 * p + k];
                    }
                }
            }
        }
    }
    let mut out = vec![0.0; packed_len(p)];
    for i in 0..p {
        for j in 0..=i {
            out[idx(i, j)] = a[i * 2 * p + p + j];
        }
    }
    Some(out)
}

/// Closed-form inverse of a symmetric 3 × 3 matrix in packed storage (no allocation: this runs
/// once per pixel in multi-shot mode). `None` when (near-)singular.
pub fn invert_sym3(g: &[f64; 6]) -> Option<[f64; 6]> {
    // packed: [a00, a01, a11, a02, a12, a22]
    let (a, b, d, c, e, f) = (g[0], g[1], g[2], g[3], g[4], g[5]);
    let c00 = d * f - e * e;
    let c01 = c * e - b * f;
    let c02 = b * e - c * d;
    let det = a * c00 + b * c01 + c * c02;
    let scale = a.abs().max(d.abs()).max(f.abs());
    if !(det.abs() > 1e-12 * scale * scale * scale) {
        return None;
    }
    let inv = 1.0 / det;
    let c11 = a * f - c * c;
    let c12 = b * c - a * e;
    let c22 = a * d - b * b;
    Some([c00 * inv, c01 * inv, c11 * inv, c02 * inv, c12 * inv, c22 * inv])
}

/// Bilinear interpolation of a row-major `nx × ny` table of values at tile centres
/// (`tile_px` apart, first centre at `tile_px / 2`), at pixel-centre coordinates (x, y); clamped
/// to the table at its borders.
pub fn bilinear_tiles(table: &[f64], nx: usize, ny: usize, tile_px: usize, x: f64, y: f64) -> f64 {
    let t = tile_px as f64;
    let fx = (x / t - 0.5).clamp(0.0, (nx - 1) as f64);
    let fy = (y / t - 0.5).clamp(0.0, (ny - 1) as f64);
    let (ix, iy) = (fx.floor() as usize, fy.floor() as usize);
    let (ix1, iy1) = ((ix + 1).min(nx - 1), (iy + 1).min(ny - 1));
    let (ax, ay) = (fx - ix as f64, fy - iy as f64);
    let g = |i: usize, j: usize| table[j * nx + i];
    (1.0 - ay) * ((1.0 - ax) * g(ix, iy) + ax * g(ix1, iy))
        + ay * ((1.0 - ax) * g(ix, iy1) + ax * g(ix1, iy1))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn closed_form_matches_gauss_jordan() {
        let g = [4.0, 1.0, 3.0, 0.5, -0.2, 2.0];
        let a = invert_sym3(&g).unwrap();
        let b = invert_symmetric(&g, 3).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-12, "{x} {y}");
        }
        assert!(invert_sym3(&[1.0, 1.0, 1.0, 1.0, 1.0, 1.0]).is_none());
    }
}
