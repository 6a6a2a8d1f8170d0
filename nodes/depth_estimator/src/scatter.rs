//! Single-shot σ checked against the depth map's own scatter: the noise model gives each window's
//! σ from its photons, but one frame's fit also errs where the window's content departs from the
//! model (a surface tilted or curved inside it changes the fringes' amplitude across the window,
//! which leaks into the amplitudes by an amount that depends on the pattern's phase there), and
//! that error varies from cell to cell like noise. Where the depth varies between independent
//! windows more than their σ say, σ is scaled up to the scatter measured.
//!
//! The scatter is measured on vergence (1/z), in which any plane of the scene is linear in the
//! image, so the second difference `v(c − Δ) − 2 v(c) + v(c + Δ)` of a plane is zero and its
//! variance for independent errors is `σ_v(c − Δ)² + 4 σ_v(c)² + σ_v(c + Δ)²`. The steps Δ are
//! four spread evenly from one window to two (cells whose windows do not overlap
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
/// `radius_cells`: the neighbourhood's half side. Returns the cells whose σ was scaled and the
/// cells with depth (0 of them when the check is off).
pub fn scale_sigma_by_scatter(
    cols: usize,
    rows: usize,
    window_cells: usize,
    radius_cells: usize,
    depth_m: &[f32],
    sigma_m: &mut [f32],
) -> (usize, usize) {
    let cells = cols * rows;
    assert!(depth_m.len() == cells && sigma_m.len() == cells, "grid size");
    if radius_cells == 0 || cells == 0 {
        return (0, 0);
    }
    let window = window_cells.max(1);
    // vergence and its variance (NaN where there is no depth: every sample touching it is NaN,
    // and a NaN fails the outlier test, so the loops below need no branch)
    let (mut v, mut var) = (vec![0.0f32; cells], vec![0.0f32; cells]);
    let mut with_depth = 0;
    for (((v, var), &z), &s) in v.iter_mut().zip(var.iter_mut()).zip(depth_m).zip(sigma_m.iter()) {
        let ok = z > 0.0 && s > 0.0 && s < f32::INFINITY;
        let inv = 1.0 / z;
        let sv = s * inv * inv;
        *v = if ok { inv } else { f32::NAN };
        *var = if ok { sv * sv } else { f32::NAN };
        with_depth += usize::from(ok);
    }
    // per cell: sum of the samples centred on it and their count; row by row and step by step,
    // contiguous loops the compiler vectorizes
    let (mut cell_sum, mut cell_count) = (vec![0.0f32; cells], vec![0.0f32; cells]);
    // four steps spread evenly over one window to two (all of them when a window is ≤ 4 cells)
    let mut steps: Vec<usize> = (0..4).map(|k| window + k * window / 4).collect();
    steps.dedup();
    for &step in &steps {
        if cols > 2 * step {
            let n = cols - 2 * step;
            for j in 0..rows {
                let at = |k: usize| j * cols + k..j * cols + k + n;
                add_samples(
                    [&v[at(0)], &v[at(step)], &v[at(2 * step)]],
                    [&var[at(0)], &var[at(step)], &var[at(2 * step)]],
                    &mut cell_sum[at(step)],
                    &mut cell_count[at(step)],
                );
            }
        }
        for j in step..rows.saturating_sub(step) {
            let row = |k: usize| k * cols..(k + 1) * cols;
            let (above, here, below) = (row(j - step), row(j), row(j + step));
            add_samples(
                [&v[above.clone()], &v[here.clone()], &v[below.clone()]],
                [&var[above], &var[here.clone()], &var[below]],
                &mut cell_sum[here.clone()],
                &mut cell_count[here],
            );
        }
    }
    // their totals over the neighbourhood, evaluated every `g` cells (half a window; the
    // neighbourhood is four windows wide, so its totals barely change over `g`) and applied to
    // the `g × g` block around: a running sum down the columns (row-wide, vectorized), then
    // along the rows that are evaluated (f32 holds the counts exactly and the sums to ~10⁻⁶ of
    // a neighbourhood's)
    let g = (window / 2).max(1);
    let (mut col_sum, mut col_count) = (vec![0.0f32; cols], vec![0.0f32; cols]);
    let add_row =
        |acc: &mut [f32], row: &[f32], sign: f32| acc.iter_mut().zip(row).for_each(|(a, &r)| *a += sign * r);
    for j in 0..radius_cells.min(rows) {
        add_row(&mut col_sum, &cell_sum[j * cols..(j + 1) * cols], 1.0);
        add_row(&mut col_count, &cell_count[j * cols..(j + 1) * cols], 1.0);
    }
    // samples closer than a window share pixels, and a cell's samples (two axes, up to four
    // steps) share it: about two independent samples per window² of cells
    let per_independent = (window * window * steps.len()) as f32;
    let mut scaled = 0;
    for j in 0..rows {
        // rows j − r ..= j + r
        if j + radius_cells < rows {
            let r = (j + radius_cells) * cols..(j + radius_cells + 1) * cols;
            add_row(&mut col_sum, &cell_sum[r.clone()], 1.0);
            add_row(&mut col_count, &cell_count[r], 1.0);
        }
        if j > radius_cells {
            let r = (j - radius_cells - 1) * cols..(j - radius_cells) * cols;
            add_row(&mut col_sum, &cell_sum[r.clone()], -1.0);
            add_row(&mut col_count, &cell_count[r], -1.0);
        }
        // each block is evaluated once, at its middle row (the last row when the grid ends first)
        let evaluated = |k: usize, n: usize| k % g == g / 2 || (k + 1 == n && k % g < g / 2);
        if !evaluated(j, rows) {
            continue;
        }
        let block_rows = (j - j % g)..(j - j % g + g).min(rows);
        let (mut run_sum, mut run_count): (f32, f32) = (
            col_sum[..radius_cells.min(cols)].iter().sum(),
            col_count[..radius_cells.min(cols)].iter().sum(),
        );
        for i in 0..cols {
            if i + radius_cells < cols {
                run_sum += col_sum[i + radius_cells];
                run_count += col_count[i + radius_cells];
            }
            if i > radius_cells {
                run_sum -= col_sum[i - radius_cells - 1];
                run_count -= col_count[i - radius_cells - 1];
            }
            if !evaluated(i, cols) {
                continue;
            }
            let excess = run_sum / run_count - 1.0;
            let independent = run_count / per_independent;
            // above 1 by more than two standard errors (a χ²₁ has variance 2), from at least
            // four independent samples
            if !(independent >= 4.0 && excess > 0.0 && excess * excess * independent > 4.0 * 2.0) {
                continue;
            }
            let factor = (1.0 + excess).sqrt();
            for jj in block_rows.clone() {
                for c in jj * cols + i - i % g..jj * cols + (i - i % g + g).min(cols) {
                    if !v[c].is_nan() {
                        sigma_m[c] *= factor;
                        scaled += 1;
                    }
                }
            }
        }
    }
    (scaled, with_depth)
}

/// One second difference per centre, `(before, centre, after)` of vergence and of its variance,
/// added to the centre's sum and count unless an outlier (or NaN: a cell without depth).
#[inline(always)]
fn add_samples_any(v: [&[f32]; 3], var: [&[f32]; 3], sum: &mut [f32], count: &mut [f32]) {
    let n = sum.len();
    let (a, c, b) = (&v[0][..n], &v[1][..n], &v[2][..n]);
    let (pa, pc, pb) = (&var[0][..n], &var[1][..n], &var[2][..n]);
    let count = &mut count[..n];
    let outlier = OUTLIER as f32;
    for k in 0..n {
        let d = a[k] - 2.0 * c[k] + b[k];
        let r = d * d / (pa[k] + 4.0 * pc[k] + pb[k]);
        let ok = r <= outlier;
        sum[k] += if ok { r } else { 0.0 };
        count[k] += if ok { 1.0 } else { 0.0 };
    }
}

avx2_twin! {
    fn add_samples, add_samples_avx2 => add_samples_any(v: [&[f32]; 3], var: [&[f32]; 3], sum: &mut [f32], count: &mut [f32])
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
        let (scaled, _) = scale_sigma_by_scatter(cols, rows, window, 8, &depth, &mut sigma);
        let after = within_2_sigma(&depth, &sigma, cols);
        assert!((0.93..0.97).contains(&before), "{before}");
        assert!(scaled < cols * rows / 20, "{scaled} of {} cells scaled", cols * rows);
        assert!((after - before).abs() < 0.01, "{before} → {after}");
        // errors 1.7 × σ (what the single-shot fit shows on a tilted plane): 76 % within 2σ
        // before (P(|N| < 2/1.7)), back to 93–97 % after
        let (depth, mut sigma) = plane(cols, rows, window, 1.7, 4);
        let before = within_2_sigma(&depth, &sigma, cols);
        let (scaled, _) = scale_sigma_by_scatter(cols, rows, window, 8, &depth, &mut sigma);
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
