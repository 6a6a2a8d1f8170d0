//! Defocus transfer functions and their lookup tables.
//!
//! - [`hopkins_defocus_otf`]: the diffraction OTF of a circular pupil with defocus (Hopkins 1955),
//!   `H(q) = (4/π)∫₀^{1−q} √(1−(x+q)²)·cos(4k·W020·q·x) dx`, `q = λf/D`, `W020 = ΔV·D²/8`
//!   (optics.md §1.5). Signed: it goes negative past its zeros (contrast reversal).
//! - [`geometric_defocus_otf`]: the geometric limit `2·J1(x)/x`, `x = π·D·|ΔV|·f`.
//! - [`sinc`]: aperture transfer of a uniform slit (pixel) — `sinc²` for the diamond DMD mirror.
//!
//! For an astigmatic pupil the OTF along each principal meridian depends only on that
//! meridian's defocus, so a grating along a meridian is attenuated by a 1-D function of one
//! defocus. [`OtfTable`] tabulates it over |ΔV| so the per-pixel cost is one lerp.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Which defocus transfer model to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OtfModel {
    /// Hopkins defocus OTF with diffraction at the working wavelength.
    #[default]
    Hopkins,
    /// Geometric pillbox: `2·J1(x)/x`.
    Geometric,
}

/// `sin(πx)/(πx)`.
pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-9 { 1.0 } else { (PI * x).sin() / (PI * x) }
}

/// Bessel J1 (Abramowitz & Stegun 9.4.4/9.4.6 polynomial fits, |error| < 1e-7).
pub fn bessel_j1(x: f64) -> f64 {
    let ax = x.abs();
    if ax <= 3.0 {
        let y = (x / 3.0) * (x / 3.0);
        x * (0.5
            + y * (-0.562_499_85
                + y * (0.210_935_73
                    + y * (-0.039_542_89 + y * (0.004_433_19 + y * (-0.000_317_61 + y * 0.000_011_09))))))
    } else {
        let y = 3.0 / ax;
        let f1 = 0.797_884_56
            + y * (0.000_001_56
                + y * (0.016_596_67
                    + y * (0.000_171_05 + y * (-0.002_495_11 + y * (0.001_136_53 + y * (-0.000_200_33))))));
        let t1 = ax - 2.356_194_49
            + y * (0.124_996_12
                + y * (0.000_056_5
                    + y * (-0.006_378_79 + y * (0.000_743_48 + y * (0.000_798_24 + y * (-0.000_291_66))))));
        let v = f1 * t1.cos() / ax.sqrt();
        if x < 0.0 { -v } else { v }
    }
}

/// Geometric defocus MTF `2·J1(x)/x`, `x = π·D·|ΔV|·f` (f in cycles/rad, D in m).
pub fn geometric_defocus_otf(freq_cpr: f64, pupil_diameter_m: f64, defocus_dpt: f64) -> f64 {
    let x = PI * pupil_diameter_m * defocus_dpt.abs() * freq_cpr.abs();
    if x < 1e-6 { 1.0 - x * x / 8.0 } else { 2.0 * bessel_j1(x) / x }
}

/// Hopkins defocus OTF of a circular pupil (diameter `pupil_diameter_m`) at angular frequency
/// `freq_cpr` (cycles/rad), defocus `defocus_dpt`, wavelength `wavelength_m`. Zero beyond the
/// incoherent cut-off `D/λ`. Composite Simpson with `n` intervals (even).
pub fn hopkins_defocus_otf(freq_cpr: f64, pupil_diameter_m: f64, defocus_dpt: f64, wavelength_m: f64) -> f64 {
    let q = wavelength_m * freq_cpr.abs() / pupil_diameter_m;
    if q >= 1.0 {
        return 0.0;
    }
    if q == 0.0 {
        return 1.0; // DC: the OTF is normalised to 1 at zero frequency for any defocus
    }
    let w020_m = defocus_dpt * pupil_diameter_m * pupil_diameter_m / 8.0;
    let k = 2.0 * PI / wavelength_m;
    let a = 4.0 * k * w020_m * q; // phase slope across the overlap (rad per unit x)
    // Substituting x + q = cos φ removes the √ edge singularity (Simpson then converges as h⁴):
    // H = (4/π)∫₀^{acos q} sin²φ·cos(a(cos φ − q)) dφ.
    let upper = q.acos();
    // Enough samples to resolve the ~a(1−q)/2π oscillations.
    let oscillations = (a * (1.0 - q)).abs() / (2.0 * PI);
    let n = (((oscillations * 24.0) as usize).max(64) + 1) & !1;
    let h = upper / n as f64;
    let fun = |phi: f64| {
        let s = phi.sin();
        s * s * (a * (phi.cos() - q)).cos()
    };
    let mut sum = fun(0.0) + fun(upper);
    for i in 1..n {
        let w = if i % 2 == 1 { 4.0 } else { 2.0 };
        sum += w * fun(i as f64 * h);
    }
    4.0 / PI * sum * h / 3.0
}

/// Defocus OTF of the chosen model.
pub fn defocus_otf(
    model: OtfModel,
    freq_cpr: f64,
    pupil_diameter_m: f64,
    defocus_dpt: f64,
    wavelength_m: f64,
) -> f64 {
    match model {
        OtfModel::Hopkins => hopkins_defocus_otf(freq_cpr, pupil_diameter_m, defocus_dpt, wavelength_m),
        OtfModel::Geometric => geometric_defocus_otf(freq_cpr, pupil_diameter_m, defocus_dpt),
    }
}

/// A defocus OTF tabulated over |ΔV| ∈ [0, `max_defocus_dpt`] at one frequency, linear lerp.
/// Beyond the end the last value is held (documented: |ΔV| > 6 D means z < 0.17 m, outside any
/// sub-range, where the contrast is ≈ 0 anyway).
#[derive(Debug, Clone)]
pub struct OtfTable {
    values: Vec<f32>,
    inv_step_dpt: f32,
}

impl OtfTable {
    /// Table step (D). 0.002 D keeps the lerp error of the Hopkins curve below ~1e-4.
    pub const STEP_DPT: f64 = 0.002;
    /// Largest tabulated |ΔV| (D).
    pub const MAX_DEFOCUS_DPT: f64 = 6.0;

    /// Tabulate `model` at `freq_cpr` for a pupil `pupil_diameter_m`.
    pub fn new(model: OtfModel, freq_cpr: f64, pupil_diameter_m: f64, wavelength_m: f64) -> Self {
        let n = (Self::MAX_DEFOCUS_DPT / Self::STEP_DPT).round() as usize + 1;
        let values = (0..n)
            .map(|i| {
                defocus_otf(model, freq_cpr, pupil_diameter_m, i as f64 * Self::STEP_DPT, wavelength_m) as f32
            })
            .collect();
        Self { values, inv_step_dpt: (1.0 / Self::STEP_DPT) as f32 }
    }

    /// OTF at defocus `defocus_dpt` (sign ignored: the OTF is even in W020).
    #[inline]
    pub fn eval(&self, defocus_dpt: f32) -> f32 {
        let x = defocus_dpt.abs() * self.inv_step_dpt;
        let i = x as usize;
        if i + 1 >= self.values.len() {
            return self.values[self.values.len() - 1];
        }
        let t = x - i as f32;
        self.values[i] + t * (self.values[i + 1] - self.values[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent reference: the OTF as the normalised 2-D autocorrelation of the defocused
    /// pupil, summed on a grid (no use of the 1-D Hopkins reduction).
    fn otf_by_2d_autocorrelation(freq_cpr: f64, d_m: f64, dv: f64, lambda: f64) -> f64 {
        let n = 500;
        let r = d_m / 2.0;
        let shift = lambda * freq_cpr; // pupil shear in metres
        let k = 2.0 * PI / lambda;
        let w = |x: f64, y: f64| dv * (x * x + y * y) / 2.0; // wavefront (m)
        let h = 2.0 * r / n as f64;
        let (mut re, mut area) = (0.0, 0.0);
        for i in 0..n {
            let x = -r + (i as f64 + 0.5) * h;
            for j in 0..n {
                let y = -r + (j as f64 + 0.5) * h;
                if x * x + y * y > r * r {
                    continue;
                }
                area += 1.0;
                let (x1, x2) = (x + shift / 2.0, x - shift / 2.0);
                if x1 * x1 + y * y <= r * r && x2 * x2 + y * y <= r * r {
                    re += (k * (w(x1, y) - w(x2, y))).cos();
                }
            }
        }
        re / area
    }

    #[test]
    fn hopkins_matches_2d_pupil_autocorrelation() {
        let (d, lambda) = (6.46e-3, 810e-9);
        for &(f_cpd, dv) in
            &[(1.5, 0.0), (1.5, 0.5), (1.5, 1.3), (20.0, 0.0), (20.0, 0.1), (20.0, 0.3), (300.0, 0.02)]
        {
            let f = f_cpd * 180.0 / PI;
            let h = hopkins_defocus_otf(f, d, dv, lambda);
            let r = otf_by_2d_autocorrelation(f, d, dv, lambda);
            assert!((h - r).abs() < 6e-3, "f={f_cpd} c/deg dv={dv}: {h} vs {r}");
        }
    }

    #[test]
    fn zeros_match_optics_md() {
        // 20 c/deg: first zero at 0.196 D (diffraction) and 0.165 D (geometric: x = 3.8317).
        let (d, lambda) = (6.46e-3, 810e-9);
        let f = 20.0 * 180.0 / PI;
        let geo_zero = 3.8317 / (PI * d * f);
        assert!((geo_zero - 0.165).abs() < 2e-3);
        assert!(geometric_defocus_otf(f, d, geo_zero).abs() < 1e-4);
        let mut zero = None;
        let mut prev = hopkins_defocus_otf(f, d, 0.0, lambda);
        for i in 1..1000 {
            let dv = i as f64 * 1e-3;
            let h = hopkins_defocus_otf(f, d, dv, lambda);
            if prev > 0.0 && h <= 0.0 {
                zero = Some(dv);
                break;
            }
            prev = h;
        }
        let zero = zero.expect("a zero below 1 D");
        assert!((zero - 0.196).abs() < 3e-3, "first zero {zero}");
    }

    #[test]
    fn geometric_limit_and_diffraction_limit() {
        // Diffraction-limited MTF at q: (2/π)(acos q − q√(1−q²)).
        let (d, lambda) = (6.46e-3, 810e-9);
        for q in [0.1f64, 0.4, 0.8] {
            let f = q * d / lambda;
            let expect = 2.0 / PI * (q.acos() - q * (1.0 - q * q).sqrt());
            assert!((hopkins_defocus_otf(f, d, 0.0, lambda) - expect).abs() < 1e-4);
        }
        // At low frequency, Hopkins → 2J1(x)/x times the diffraction-limited MTF (q = 0.0086
        // at 1.2 c/deg: the diffraction factor alone is 0.989, so it is not negligible).
        let f = 1.2 * 180.0 / PI;
        let q: f64 = lambda * f / d;
        let diffraction = 2.0 / PI * (q.acos() - q * (1.0 - q * q).sqrt());
        for dv in [0.3, 0.8, 1.5] {
            let h = hopkins_defocus_otf(f, d, dv, lambda);
            let g = geometric_defocus_otf(f, d, dv) * diffraction;
            // The product is itself an approximation (0.007 off at 1.5 D); the exact check is the
            // 2-D autocorrelation test above.
            assert!((h - g).abs() < 0.01, "dv={dv}: {h} vs {g}");
        }
        assert!((bessel_j1(1.0) - 0.440_050_585_7).abs() < 1e-7);
        assert!((bessel_j1(5.0) - (-0.327_579_137_6)).abs() < 1e-7);
    }

    #[test]
    fn table_lerp_is_accurate() {
        let (d, lambda) = (6.46e-3, 810e-9);
        let f = 1.5 * 180.0 / PI;
        let t = OtfTable::new(OtfModel::Hopkins, f, d, lambda);
        for dv in [0.0, 0.0123, 0.777, 1.5001, -0.9] {
            let h = hopkins_defocus_otf(f, d, dv, lambda);
            assert!((f64::from(t.eval(dv as f32)) - h).abs() < 2e-4);
        }
    }
}
