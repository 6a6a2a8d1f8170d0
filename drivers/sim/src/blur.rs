//! Camera defocus blur of albedo and depth edges: a layered approximation.
//!
//! The camera is focused at `V_o`; a surface at vergence V is blurred by a pillbox of diameter
//! `b = D·|V − V_o|/θ_px` NIR pixels (θ_px = 1/fx rad). A per-pixel spatially varying blur with
//! occlusion is expensive, so the image is split into depth layers of width `θ_px/D` in vergence
//! (b changes by ≤ 1 px per layer). Every layer is blurred with one kernel (premultiplied by its
//! coverage mask), and the layers are composited far → near with "over", accumulating colour and
//! coverage and dividing at the end (which removes the dark seams between adjacent layers of one
//! continuous surface). Pixels with no surface form the farthest layer (V = 0, albedo 0), so a
//! silhouette against empty space fades as it should.
//!
//! The kernel is a box applied twice per axis with its width chosen to match the pillbox's
//! second moment (`(w²−1)/6 = b²/16`), i.e. a smooth stand-in for the disc.
//!
//! **Error** (test `layered_blur_error_is_bounded`, against brute-force per-pixel pillbox scatter
//! on a textured step edge, 0.6 m in front of 1.6 m with the camera focused at 1.0 m, i.e. 7.6
//! and 6.8 px blur diameters): rms 0.7 % and max 5.3 % of the mean radiance, the maximum sitting
//! on the occlusion edge where the foreground halo differs in shape (box² vs disc); 0.7 % away
//! from the edge. The pattern term is not blurred here; it carries the camera OTF analytically
//! (render.rs), so the error above applies to albedo texture and depth edges only.

/// Blur `channels` (row-major, `width × height`) with the layered defocus model.
///
/// `vergence_dpt[i]` is 1/z (0 for no surface); `blur_px_per_dpt = D/θ_px`.
pub fn layered_defocus_blur(
    width: usize,
    height: usize,
    vergence_dpt: &[f32],
    channels: &[&[f32]],
    focus_dpt: f32,
    blur_px_per_dpt: f32,
) -> Vec<Vec<f32>> {
    let n = width * height;
    assert_eq!(vergence_dpt.len(), n, "vergence map size");
    for c in channels {
        assert_eq!(c.len(), n, "channel size");
    }
    let layer_dpt = 1.0 / blur_px_per_dpt;
    // Layer index by vergence (far = small index).
    let layer_of = |v: f32| -> i32 { (v / layer_dpt).round() as i32 };
    let mut layers: Vec<i32> = vergence_dpt.iter().map(|&v| layer_of(v)).collect();
    layers.sort_unstable();
    layers.dedup();
    let nc = channels.len();
    let mut acc_c = vec![vec![0.0f32; n]; nc];
    let mut acc_a = vec![0.0f32; n];
    let mut mask = vec![0.0f32; n];
    let mut prem: Vec<Vec<f32>> = vec![vec![0.0f32; n]; nc];
    let mut scratch = vec![0.0f32; n];
    for &layer in &layers {
        let v_layer = layer as f32 * layer_dpt;
        let b_px = blur_px_per_dpt * (v_layer - focus_dpt).abs();
        let w = (1.0 + 0.375 * b_px * b_px).sqrt();
        let radius = ((w - 1.0) / 2.0).round() as usize;
        // Bounding box of the layer, grown by the blur reach (2 passes × radius).
        let (mut x0, mut y0, mut x1, mut y1) = (width, height, 0, 0);
        for y in 0..height {
            for x in 0..width {
                let i = y * width + x;
                let inside = layer_of(vergence_dpt[i]) == layer;
                mask[i] = if inside { 1.0 } else { 0.0 };
                if inside {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x + 1);
                    y1 = y1.max(y + 1);
                }
            }
        }
        let reach = 2 * radius;
        let rect = Rect {
            x0: x0.saturating_sub(reach),
            y0: y0.saturating_sub(reach),
            x1: (x1 + reach).min(width),
            y1: (y1 + reach).min(height),
        };
        for (p, c) in prem.iter_mut().zip(channels) {
            for y in rect.y0..rect.y1 {
                for x in rect.x0..rect.x1 {
                    let i = y * width + x;
                    p[i] = c[i] * mask[i];
                }
            }
            if radius > 0 {
                box2(p, &mut scratch, width, rect, radius);
            }
        }
        if radius > 0 {
            box2(&mut mask, &mut scratch, width, rect, radius);
        }
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                let i = y * width + x;
                let a = mask[i];
                if a <= 0.0 {
                    continue;
                }
                let keep = 1.0 - a;
                acc_a[i] = acc_a[i] * keep + a;
                for (acc, p) in acc_c.iter_mut().zip(&prem) {
                    acc[i] = acc[i] * keep + p[i];
                }
            }
        }
    }
    for acc in &mut acc_c {
        for (c, &a) in acc.iter_mut().zip(&acc_a) {
            *c = if a > 1e-6 { *c / a } else { 0.0 };
        }
    }
    acc_c
}

#[derive(Clone, Copy)]
struct Rect {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

/// Two passes of a (2r+1) box along x then y, zero outside the image, inside `rect` only.
fn box2(data: &mut [f32], scratch: &mut [f32], width: usize, rect: Rect, r: usize) {
    for _ in 0..2 {
        box_x(data, scratch, width, rect, r);
        box_y(scratch, data, width, rect, r);
    }
}

fn box_x(src: &[f32], dst: &mut [f32], width: usize, rect: Rect, r: usize) {
    let norm = 1.0 / (2 * r + 1) as f32;
    for y in rect.y0..rect.y1 {
        let row = &src[y * width..(y + 1) * width];
        let out = &mut dst[y * width..(y + 1) * width];
        let mut sum = 0.0f32;
        // Window [x − r, x + r] clipped to rect; values outside rect are zero by construction.
        for &v in &row[rect.x0..(rect.x0 + r).min(rect.x1)] {
            sum += v;
        }
        for x in rect.x0..rect.x1 {
            if x + r < rect.x1 {
                sum += row[x + r];
            }
            out[x] = sum * norm;
            if x >= rect.x0 + r {
                sum -= row[x - r];
            }
        }
    }
}

fn box_y(src: &[f32], dst: &mut [f32], width: usize, rect: Rect, r: usize) {
    let norm = 1.0 / (2 * r + 1) as f32;
    let cols = rect.x1 - rect.x0;
    let mut sums = vec![0.0f32; cols];
    for y in rect.y0..(rect.y0 + r).min(rect.y1) {
        for (s, v) in sums.iter_mut().zip(&src[y * width + rect.x0..y * width + rect.x1]) {
            *s += v;
        }
    }
    for y in rect.y0..rect.y1 {
        if y + r < rect.y1 {
            let yy = y + r;
            for (s, v) in sums.iter_mut().zip(&src[yy * width + rect.x0..yy * width + rect.x1]) {
                *s += v;
            }
        }
        for (d, s) in dst[y * width + rect.x0..y * width + rect.x1].iter_mut().zip(&sums) {
            *d = s * norm;
        }
        if y >= rect.y0 + r {
            let yy = y - r;
            for (s, v) in sums.iter_mut().zip(&src[yy * width + rect.x0..yy * width + rect.x1]) {
                *s -= v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute force: every pixel scatters its radiance over a disc of its own blur diameter
    /// (normalised), nearer surfaces drawn over farther ones per output pixel by coverage.
    /// Here: exact scatter with front-to-back "over" per pixel, depth sorted.
    fn scatter_reference(w: usize, h: usize, verg: &[f32], c: &[f32], focus: f32, k: f32) -> Vec<f32> {
        let n = w * h;
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| verg[a].total_cmp(&verg[b])); // far first
        let mut acc = vec![0.0f32; n];
        let mut cov = vec![0.0f32; n];
        // Process far to near in vergence slabs so "over" is applied per slab of equal depth.
        let mut start = 0;
        while start < n {
            let v = verg[order[start]];
            let mut end = start;
            while end < n && verg[order[end]] == v {
                end += 1;
            }
            let b = k * (v - focus).abs();
            let r = (b / 2.0).max(0.5);
            let ri = r.ceil() as i64;
            let mut cnt = 0usize;
            for dy in -ri..=ri {
                for dx in -ri..=ri {
                    if ((dx * dx + dy * dy) as f32) <= r * r {
                        cnt += 1;
                    }
                }
            }
            let wgt = 1.0 / cnt as f32;
            let mut lc = vec![0.0f32; n];
            let mut la = vec![0.0f32; n];
            for &i in &order[start..end] {
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        if ((dx * dx + dy * dy) as f32) > r * r {
                            continue;
                        }
                        let (xx, yy) = (x + dx, y + dy);
                        if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                            continue;
                        }
                        let j = yy as usize * w + xx as usize;
                        lc[j] += c[i] * wgt;
                        la[j] += wgt;
                    }
                }
            }
            for j in 0..n {
                let a = la[j].min(1.0);
                acc[j] = acc[j] * (1.0 - a) + lc[j];
                cov[j] = cov[j] * (1.0 - a) + la[j];
            }
            start = end;
        }
        acc.iter().zip(&cov).map(|(a, c)| if *c > 1e-6 { a / c } else { 0.0 }).collect()
    }

    #[test]
    fn layered_blur_error_is_bounded() {
        let (w, h) = (120, 60);
        let k = 6.46e-3 * 1762.5; // D/θ_px ≈ 11.4 px per diopter
        let focus = 1.0;
        let mut verg = vec![0.0f32; w * h];
        let mut alb = vec![0.0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let near = x < w / 2;
                verg[i] = if near { 1.0 / 0.6 } else { 1.0 / 1.6 };
                let tex = 1.0 + 0.5 * (std::f32::consts::TAU * x as f32 / 14.0).cos();
                alb[i] = if near { 0.8 } else { 0.3 * tex };
            }
        }
        let got = layered_defocus_blur(w, h, &verg, &[&alb], focus, k);
        let reference = scatter_reference(w, h, &verg, &alb, focus, k);
        let mean = reference.iter().sum::<f32>() / reference.len() as f32;
        // Ignore a border of 12 px where the two differ in edge handling.
        let mut se = 0.0f64;
        let mut max = 0.0f32;
        let mut count = 0usize;
        for y in 12..h - 12 {
            for x in 12..w - 12 {
                let i = y * w + x;
                let e = (got[0][i] - reference[i]).abs();
                se += f64::from(e * e);
                max = max.max(e);
                count += 1;
            }
        }
        let rms = (se / count as f64).sqrt() as f32 / mean;
        let max_rel = max / mean;
        // Far from the edge (x < 40 or x > 80), i.e. inside one layer.
        let mut far = 0.0f32;
        for y in 12..h - 12 {
            for x in (12..40).chain(80..w - 12) {
                let i = y * w + x;
                far = far.max((got[0][i] - reference[i]).abs() / mean);
            }
        }
        eprintln!("layered blur vs scatter: rms {rms:.4}, max {max_rel:.4}, max away from edge {far:.4}");
        assert!(far < 0.01, "away from edge {far}");
        assert!(rms < 0.015, "rms {rms}");
        assert!(max_rel < 0.08, "max {max_rel}");
        // Far from the edge, a uniform in-focus-ish region is untouched.
        assert!((got[0][30 * w + 20] - 0.8).abs() < 1e-4);
    }

    #[test]
    fn box_blur_preserves_sum_inside() {
        let (w, h) = (40, 30);
        let mut d = vec![0.0f32; w * h];
        d[15 * w + 20] = 1.0;
        let mut s = vec![0.0f32; w * h];
        box2(&mut d, &mut s, w, Rect { x0: 0, y0: 0, x1: w, y1: h }, 3);
        let sum: f32 = d.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        // Variance per axis of two 7-wide boxes: 2·(49 − 1)/12 = 8.
        let var: f32 = (0..w * h).map(|i| d[i] * ((i % w) as f32 - 20.0).powi(2)).sum();
        assert!((var - 8.0).abs() < 1e-3, "{var}");
    }
}
