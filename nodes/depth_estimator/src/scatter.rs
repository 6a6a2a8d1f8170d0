//! Single-shot σ checked against the depth map's own scatter: the noise model gives each window's
//! σ from its photons, but one frame's fit also errs where the window's content departs from the
//! model (a surface tilted or curved inside it changes the fringes' amplitude across the window,
//! which leaks into the amplitudes by an amount that depends on the pattern's phase there), and
//! that error varies from cell to cell like noise. Where the depth varies between independent
//! windows more than their σ say, σ is scaled up to the scatter measured.
//!
//! The scatter is measured on vergence (1/z), in which any plane of the scene is linear in the
//! image, so the second difference `v(c − Δ) − 2 v(c) + v(c + Δ)` of a plane is zero and its
//! variance for independent errors is `σ_v(c − Δ)² + 4 σ_v(c)² + σ_v(c + Δ)²`. The steps Δ run
//! over every whole number of cells from one window to two (cells whose windows do not overlap
//! have independent noise; the window spans about a pattern period, and an error that follows
//! the pattern's phase repeats with the period or half of it, which one step could match and
//! cancel; over steps that span a period, the mean of a periodic error's `d²` is what
//! independent errors of its variance give), along rows and columns. Each squared second
//! difference over its predicted variance, a χ²₁ where σ is honest, is averaged over a square
//! neighbourhood, leaving out those beyond [`OUTLIER`] (a depth edge: two surfaces, not a
//! scatter). A neighbourhood whose mean exceeds 1 by more than two of its standard errors scales
//! its cell's σ by the square root of the mean; σ is never lowered (the noise model is a floor).

/// Samples `d² / var(d)` above this are left out (a 5σ second difference: an edge; a χ²₁ exceeds
/// it with probability 6·10⁻⁷, so the honest mean stays 1 and its variance 2).
pub const OUTLIER: f64 = 25.0;

/// σ scaled by the depth's scatter, over a grid of `cols × rows` cells (row-major; NaN depth = no
/// depth). `window_cells`: a window's side in cells (windows this far apart do not overlap);
/// `radius_cells`: the neighbourhood's half side. Returns the cells whose σ was scaled.
pub fn scale_sigma_by_scatter(
    cols: usize,
    rows: usize,
    window_cells: usize,
    radius_cells: usize,
    depth_m: &[f32],
    sigma_m: &mut [f32],
) -> usize {
    let cells = cols * rows;
    assert!(depth_m.len() == cells && sigma_m.len() == cells, "grid size");
    if radius_cells == 0 || cells == 0 {
        return 0;
    }
    let window = window_cells.max(1);
    // vergence and its variance (NaN where there is no depth: every sample touching it is NaN,
    // and a NaN fails the outlier test, so the loops below need no branch)
    let (v, var): (Vec<f32>, Vec<f32>) = depth_m
        .iter()
        .zip(sigma_m.iter())
        .map(|(&z, &s)| {
            if z > 0.0 && s > 0.0 && s.is_finite() {
                (1.0 / z, (s / (z * z)).powi(2))
            } else {
                (f32::NAN, f32::NAN)
            }
        })
        .unzip();
    // per cell: sum of the samples centred on it and their count; row by row and step by step,
    // contiguous loops the compiler vectorizes
    let (mut cell_sum, mut cell_count) = (vec![0.0f32; cells], vec![0.0f32; cells]);
    let mut add = |c: usize, d: f32, p: f32| {
        let r = d * d / p;
        let ok = r <= OUTLIER as f32;
        cell_sum[c] += if ok { r } else { 0.0 };
        cell_count[c] += f32::from(u8::from(ok));
    };
    for step in window..2 * window {
        for j in 0..rows {
            let row = j * cols;
            for i in step..cols.saturating_sub(step) {
                let (a, c, b) = (row + i - step, row + i, row + i + step);
                add(c, v[a] - 2.0 * v[c] + v[b], var[a] + 4.0 * var[c] + var[b]);
            }
        }
        for j in step..rows.saturating_sub(step) {
            let (above, row, below) = ((j - step) * cols, j * cols, (j + step) * cols);
            for i in 0..cols {
                let (a, c, b) = (above + i, row + i, below + i);
                add(c, v[a] - 2.0 * v[c] + v[b], var[a] + 4.0 * var[c] + var[b]);
            }
        }
    }
    // as summed-area tables
    let stride = cols + 1;
    let (mut sum, mut count) = (vec![0.0f64; stride * (rows + 1)], vec![0.0f64; stride * (rows + 1)]);
    for j in 0..rows {
        let (mut row_sum, mut row_count) = (0.0, 0.0);
        for i in 0..cols {
            row_sum += f64::from(cell_sum[j * cols + i]);
            row_count += f64::from(cell_count[j * cols + i]);
            let at = (j + 1) * stride + i + 1;
            sum[at] = sum[at - stride] + row_sum;
            count[at] = count[at - stride] + row_count;
        }
    }
    let box_total = |t: &[f64], i: usize, j: usize| {
        let (i0, i1) = (i.saturating_sub(radius_cells), (i + radius_cells + 1).min(cols));
        let (j0, j1) = (j.saturating_sub(radius_cells), (j + radius_cells + 1).min(rows));
        t[j1 * stride + i1] - t[j0 * stride + i1] - t[j1 * stride + i0] + t[j0 * stride + i0]
    };
    // samples closer than a window share pixels, and a cell's samples (two axes, `window`
    // steps) share it: about two independent samples per window² of cells
    let per_independent = (window * window * window) as f64;
    let mut scaled = 0;
    for j in 0..rows {
        for i in 0..cols {
            let c = j * cols + i;
            if v[c].is_nan() {
                continue;
            }
            let n = box_total(&count, i, j);
            let independent = n / per_independent;
            if independent < 4.0 {
                continue;
            }
            let mean = box_total(&sum, i, j) / n;
            // a χ²₁ has variance 2
            let standard_error = (2.0 / independent).sqrt();
            if mean > 1.0 + 2.0 * standard_error {
                sigma_m[c] = (f64::from(sigma_m[c]) * mean.sqrt()) as f32;
                scaled += 1;
            }
        }
    }
    scaled
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean and variance of a χ²₁ below `c` (conditioned on it), by the midpoint rule on x = u².
    fn truncated_moments(c: f64) -> (f64, f64) {
        // x = u², f₁(x) dx = 2 e^(−u²/2) / √(2π) du
        let n = 2_000_000;
        let du = c.sqrt() / f64::from(n);
        let (mut m0, mut m1, mut m2) = (0.0, 0.0, 0.0);
        for k in 0..n {
            let u = (f64::from(k) + 0.5) * du;
            let w = 2.0 * (-u * u / 2.0).exp() / std::f64::consts::TAU.sqrt() * du;
            m0 += w;
            m1 += u * u * w;
            m2 += u.powi(4) * w;
        }
        (m1 / m0, m2 / m0 - (m1 / m0).powi(2))
    }

    #[test]
    fn leaving_out_the_outliers_keeps_an_honest_mean_of_1_and_variance_of_2() {
        let (mean, variance) = truncated_moments(OUTLIER);
        assert!((mean - 1.0).abs() < 1e-4, "{mean}");
        assert!((variance - 2.0).abs() < 1e-2, "{variance}");
    }

    fn gauss(rng: &mut u64) -> f64 {
        let mut u = || {
            *rng ^= *rng << 13;
            *rng ^= *rng >> 7;
            *rng ^= *rng << 17;
            ((*rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }

    /// A tilted plane's vergence field (linear in the image) with errors of `true_sd` times the
    /// reported σ, each cell's the mean of white noise over its `window × window` cells (the way
    /// overlapping windows share noise: correlated closer than a window, independent beyond).
    fn plane(cols: usize, rows: usize, window: usize, true_sd: f64, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = seed | 1;
        let (wc, wr) = (cols + window, rows + window);
        let white: Vec<f64> = (0..wc * wr).map(|_| gauss(&mut rng)).collect();
        let (mut depth, mut sigma) = (Vec::new(), Vec::new());
        for j in 0..rows {
            for i in 0..cols {
                let v = 1.0 + 0.002 * i as f64 - 0.001 * j as f64;
                let z = 1.0 / v;
                let s = 0.002 * z;
                let e: f64 = (0..window)
                    .flat_map(|b| (0..window).map(move |a| (a, b)))
                    .map(|(a, b)| white[(j + b) * wc + i + a])
                    .sum();
                depth.push((z + true_sd * s * e / window as f64) as f32);
                sigma.push(s as f32);
            }
        }
        (depth, sigma)
    }

    fn within_2_sigma(depth: &[f32], sigma: &[f32], cols: usize) -> f64 {
        let mut n = (0, 0);
        for (c, (&z, &s)) in depth.iter().zip(sigma).enumerate() {
            let (i, j) = (c % cols, c / cols);
            let truth = 1.0 / (1.0 + 0.002 * i as f64 - 0.001 * j as f64);
            n.0 += usize::from((f64::from(z) - truth).abs() <= 2.0 * f64::from(s));
            n.1 += 1;
        }
        n.0 as f64 / n.1 as f64
    }

    #[test]
    fn an_honest_sigma_is_left_alone_and_an_understated_one_is_scaled_to_the_scatter() {
        let (cols, rows, window) = (160, 120, 4);
        // honest: within 2σ stays at ≈ 95 %, nearly no cell scaled
        let (depth, mut sigma) = plane(cols, rows, window, 1.0, 3);
        let before = within_2_sigma(&depth, &sigma, cols);
        let scaled = scale_sigma_by_scatter(cols, rows, window, 8, &depth, &mut sigma);
        let after = within_2_sigma(&depth, &sigma, cols);
        assert!((0.93..0.97).contains(&before), "{before}");
        assert!(scaled < cols * rows / 20, "{scaled} of {} cells scaled", cols * rows);
        assert!((after - before).abs() < 0.01, "{before} → {after}");
        // errors 1.7 × σ (what the single-shot fit shows on a tilted plane): 76 % within 2σ
        // before (P(|N| < 2/1.7)), back to 93–97 % after
        let (depth, mut sigma) = plane(cols, rows, window, 1.7, 4);
        let before = within_2_sigma(&depth, &sigma, cols);
        let scaled = scale_sigma_by_scatter(cols, rows, window, 8, &depth, &mut sigma);
        let after = within_2_sigma(&depth, &sigma, cols);
        assert!((0.72..0.80).contains(&before), "{before}");
        eprintln!("{before} -> {after}, {scaled} scaled");
        assert!(scaled > cols * rows * 3 / 4, "{scaled} of {} cells scaled", cols * rows);
        assert!((0.93..0.97).contains(&after), "{before} → {after}");
    }

    #[test]
    fn a_depth_edge_costs_its_neighbourhood_little_and_cells_without_depth_are_skipped() {
        let (cols, rows, window) = (160, 120, 4);
        let (mut depth, mut sigma) = plane(cols, rows, window, 1.0, 5);
        for j in 0..rows {
            for i in 0..cols {
                if i >= cols / 2 {
                    depth[j * cols + i] += 0.5;
                }
                if i % 7 == 0 && j % 5 == 0 {
                    depth[j * cols + i] = f32::NAN;
                }
            }
        }
        let before = sigma.clone();
        scale_sigma_by_scatter(cols, rows, window, 8, &depth, &mut sigma);
        let ratio: Vec<f64> = sigma.iter().zip(&before).map(|(a, b)| f64::from(*a / *b)).collect();
        // the 0.5 m step is left out, not taken for scatter: beside it σ stays as it was, like
        // everywhere else (a few cells scaled by chance)
        let scaled = ratio.iter().filter(|&&r| r > 1.0).count();
        assert!(scaled < cols * rows / 20, "{scaled} of {} cells scaled", cols * rows);
        let beside: Vec<f64> =
            (0..cols * rows).filter(|c| (c % cols).abs_diff(cols / 2) < 8).map(|c| ratio[c]).collect();
        let scaled_beside = beside.iter().filter(|&&r| r > 1.0).count();
        assert!(scaled_beside < beside.len() / 10, "{scaled_beside} of {} beside the step", beside.len());
        // a cell without depth keeps its σ as it came
        assert!((0..cols * rows).filter(|&c| depth[c].is_nan()).all(|c| ratio[c] == 1.0));
    }
}
