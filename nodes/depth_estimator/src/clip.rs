//! Clipped samples (issue 13, finding 6): where a frame clips, and the fit of a window from its
//! unclipped samples alone.
//!
//! A pixel clips at its full well, which on most sensors lies below the ADC's range (here
//! 64 + 0.4 · 10 000 = 4064 DN of 4095), so "at the ADC maximum" misses it: the clipped peaks
//! then enter the fit as if the pattern were flat-topped and the residual test rejects the
//! whole frame. The level is not in the calibration (its captures never clip) and differs
//! between units, so it is read from each frame: clipped samples pile up within the read noise
//! of one level, the brightest of the frame, while an unclipped frame's brightest samples are a
//! thinning tail. Windows that hold clipped samples are then fitted from the others; what is
//! left decides whether the window has depth (the usual tests on that fit, whose σ comes from
//! the samples used, so it grows where fewer are).

use crate::calib::NoiseModel;
use crate::kernel::QuantPlane;
use crate::linalg::{idx, invert_sym3};
use crate::mosaic::RawMosaic;
use crate::rowfit::CellFit;
use crate::window::Grid;

/// Width of the band at the top of a frame's histogram that a pile-up of clipped samples
/// occupies, DN: ± 4 read-noise standard deviations of sensors of this class (≈ 4 DN).
const CLIP_BAND_DN: u16 = 32;

/// Fewest samples in the top band (of the rows read) that count as a pile-up.
const MIN_PILE_SAMPLES: usize = 32;

/// Every this many NIR rows are read to find the level (clipped regions span many rows; this
/// runs on every single-shot frame, so it reads as little as it can).
const ROW_STEP: usize = 8;

/// The level at and above which samples of `raw` count as clipped: one and a half bands below
/// its brightest sample when its brightest band holds a pile-up (more than twice the samples
/// of the band below it), otherwise the ADC maximum. Below the band, so that the whole pile is
/// dropped (the brightest sample is at its top) with the pixels just under the full well
/// whose noise reached it.
pub(crate) fn clip_level(raw: &RawMosaic) -> u16 {
    let adc_max = raw.max_value();
    let (w, h) = (raw.nir_width(), raw.nir_height());
    let mut row = vec![0u16; w];
    // each row read's brightest sample: the counts below only read the rows that reach the bands
    let row_max: Vec<(usize, u16)> = (0..h)
        .step_by(ROW_STEP)
        .map(|v| {
            raw.nir_row_into(v, &mut row);
            (v, row.iter().fold(0, |m, &s| m.max(s)))
        })
        .collect();
    let top = row_max.iter().fold(0, |m, &(_, s)| m.max(s));
    let (band_lo, below_lo) = (top.saturating_sub(CLIP_BAND_DN), top.saturating_sub(2 * CLIP_BAND_DN));
    if below_lo == 0 {
        return adc_max;
    }
    let (mut in_band, mut below) = (0usize, 0usize);
    for &(v, _) in row_max.iter().filter(|&&(_, m)| m >= below_lo) {
        raw.nir_row_into(v, &mut row);
        for &s in &row {
            in_band += usize::from(s >= band_lo);
            below += usize::from(s >= below_lo && s < band_lo);
        }
    }
    if in_band >= MIN_PILE_SAMPLES && in_band > 2 * below {
        top.saturating_sub(CLIP_BAND_DN + CLIP_BAND_DN / 2).min(adc_max)
    } else {
        adc_max
    }
}

/// The outcome of [`refit_unclipped`].
#[derive(Debug)]
pub(crate) enum Refit {
    /// the fit of the unclipped samples
    Fit(CellFit),
    /// fewer unclipped samples than the fit needs
    TooFew,
    /// the unclipped samples do not separate the gratings
    Singular,
}

/// Fewest unclipped samples per unknown of the fit.
const MIN_SAMPLES_PER_UNKNOWN: usize = 8;

/// The known-phase fit (F, F·cos φ_x, F·cos φ_y: `planes[..3]`) of window (i, j) of `grid` from
/// its samples below `clip_dn`. In two passes: the first drops the samples measured at or above
/// the level; the second also drops those whose fitted value lies within two noise σ of it, so
/// that the kept samples are not just the lucky low draws of pixels that clip half the time
/// (which would bias the amplitudes low).
pub(crate) fn refit_unclipped(
    raw: &RawMosaic,
    grid: &Grid,
    planes: &[QuantPlane],
    (i, j): (usize, usize),
    clip_dn: u16,
    noise: &NoiseModel,
    row: &mut Vec<u16>,
) -> Refit {
    let (x0, y0, n, w) = (grid.x0(i), grid.y0(j), grid.window, grid.width);
    row.resize(n, 0);
    let clip = f64::from(clip_dn);
    let limit = clip - 2.0 * noise.variance(clip).sqrt();
    let mut beta: Option<[f64; 3]> = None;
    let mut last = None;
    for _pass in 0..2 {
        let (mut g, mut b, mut s_i, mut s_ii, mut kept) = ([0.0f64; 6], [0.0f64; 3], 0.0, 0.0, 0usize);
        for y in y0..y0 + n {
            raw.nir_span_into(y, x0, row);
            for (t, &v) in row.iter().enumerate() {
                if v >= clip_dn {
                    continue;
                }
                let px = y * w + x0 + t;
                let f = [planes[0].value(px), planes[1].value(px), planes[2].value(px)];
                if let Some(bt) = beta
                    && f[0] * bt[0] + f[1] * bt[1] + f[2] * bt[2] >= limit
                {
                    continue;
                }
                let v = f64::from(v);
                for r in 0..3 {
                    b[r] += f[r] * v;
                    for c in 0..=r {
                        g[idx(r, c)] += f[r] * f[c];
                    }
                }
                s_i += v;
                s_ii += v * v;
                kept += 1;
            }
        }
        if kept < 3 * MIN_SAMPLES_PER_UNKNOWN {
            return Refit::TooFew;
        }
        let Some(gi) = invert_sym3(&g) else { return Refit::Singular };
        let bt: [f64; 3] = std::array::from_fn(|r| (0..3).map(|c| gi[idx(r, c)] * b[c]).sum());
        beta = Some(bt);
        last = Some((gi, b, bt, s_i, s_ii, kept));
    }
    let Some((gi, b, bt, s_i, s_ii, kept)) = last else { return Refit::Singular };
    let n_kept = kept as f64;
    let mean = s_i / n_kept;
    let var_i = noise.variance(mean);
    let rss = (s_ii - (0..3).map(|r| bt[r] * b[r]).sum::<f64>()).max(0.0);
    let residual_var = rss / (n_kept - 3.0);
    let (ax, ay) = (bt[1], bt[2]);
    let (g11, g22, g12) = (gi[idx(1, 1)], gi[idx(2, 2)], gi[idx(1, 2)]);
    let inv_sum = 1.0 / (ax + ay);
    let (dqx, dqy) = (2.0 * ay * inv_sum * inv_sum, -2.0 * ax * inv_sum * inv_sum);
    Refit::Fit(CellFit {
        dc: bt[0],
        a_x: ax,
        a_y: ay,
        var_sum: var_i * (g11 + g22 + 2.0 * g12),
        var_q: var_i * (dqx * dqx * g11 + dqy * dqy * g22 + 2.0 * dqx * dqy * g12),
        residual_ratio: residual_var / var_i,
        // the clipped samples are not in this fit
        saturated: 0.0,
        mean,
        residual_var,
        level_variation: 0.0,
    })
}
