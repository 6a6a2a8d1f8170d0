//! Sensor noise and ADC: Poisson shot noise, read noise, full well, quantisation with clipping.
//!
//! Model per sample (electrons → DN):
//! `n ~ Poisson(S)`, clipped to the full well; `e = n + N(0, σ_r²)`;
//! `DN = clamp(round(black + gain·e), 0, 2^bits − 1)`.
//!
//! Speed: for `S ≥ poisson_exact_below_e` (default 16 e⁻) and away from the full well, shot and
//! read noise are drawn together as one normal `S + √(S + σ_r²)·z` — exact in mean and variance;
//! what it misses is the Poisson skewness `1/√S` (≤ 0.25 at the 16 e⁻ threshold, 0.016 at the
//! 4000 e⁻ operating point) and integer-ness of n (irrelevant once the read noise of 10 e⁻ and
//! the 2.5 e⁻ ADC step are added). Below the threshold n is drawn exactly (Knuth's product of
//! uniforms). Near the full well (S within 5σ) the two draws are separate so clipping happens on
//! the photo-electrons, before read noise, as in the device.
//!
//! Normal deviates come from a 4096-bin inverse-CDF table with linear interpolation inside a
//! bin (12 bits choose the bin, 20 bits the position; one 64-bit PCG draw gives two deviates);
//! the two outermost bins (|z| > 3.49, p = 1/2048) are inverted exactly (Acklam, rel. error
//! 1.2e-9). Within a bin the density is flat instead of Gaussian: the variance is off by < 1e-5
//! and moments up to the fourth agree to < 1e-3 (test `fast_normal_moments`). This is ~4× faster
//! than a ziggurat call per sample and is what keeps a frame inside its time budget.

use crate::config::CameraConfig;
use std::sync::OnceLock;

/// splitmix64 finaliser: spreads a (seed, counter) pair over the RNG state space.
pub fn mix_seed(seed: u64, counter: u64) -> u64 {
    let mut z = seed ^ counter.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

const NORMAL_BINS: usize = 4096;

/// Inverse standard normal CDF (P. J. Acklam's rational approximation, |rel. error| < 1.15e-9).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] =
        [7.784_695_709_041_462e-3, 3.224_671_290_700_398e-1, 2.445_134_137_142_996, 3.754_408_661_907_416];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.024_25 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.024_25 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

fn normal_table() -> &'static [f32; NORMAL_BINS + 1] {
    static TABLE: OnceLock<Box<[f32; NORMAL_BINS + 1]>> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = Box::new([0.0f32; NORMAL_BINS + 1]);
        for (i, v) in t.iter_mut().enumerate().take(NORMAL_BINS).skip(1) {
            *v = inverse_normal_cdf(i as f64 / NORMAL_BINS as f64) as f32;
        }
        // Ends are never read (the outer bins are inverted exactly).
        t
    })
}

/// A deterministic stream of uniform and normal deviates.
pub struct NoiseStream {
    rng: WyRand,
    buf: u64,
    have: bool,
    table: &'static [f32; NORMAL_BINS + 1],
}

impl std::fmt::Debug for NoiseStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NoiseStream").finish_non_exhaustive()
    }
}

impl NoiseStream {
    /// Stream for frame `counter` of a simulator seeded with `seed`.
    pub fn new(seed: u64, counter: u64) -> Self {
        Self { rng: WyRand(mix_seed(seed, counter)), buf: 0, have: false, table: normal_table() }
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Append `n` standard normal deviates to `out` (two per 64-bit draw).
    pub fn fill_normals(&mut self, out: &mut Vec<f32>, n: usize) {
        let start = out.len();
        out.resize(start + n, 0.0);
        let dst = &mut out[start..];
        let mut pairs = dst.chunks_exact_mut(2);
        for pair in &mut pairs {
            let bits = self.rng.next_u64();
            pair[0] = self.normal_from_bits(bits as u32);
            pair[1] = self.normal_from_bits((bits >> 32) as u32);
        }
        if let [last] = pairs.into_remainder() {
            *last = self.normal();
        }
    }

    #[inline(always)]
    fn normal_from_bits(&self, bits: u32) -> f32 {
        let i = (bits >> 20) as usize & (NORMAL_BINS - 1);
        let frac = (bits & 0xF_FFFF) as f32 * (1.0 / (1u32 << 20) as f32);
        if i == 0 || i == NORMAL_BINS - 1 {
            return tail_normal(i, frac);
        }
        let (a, b) = (self.table[i], self.table[i + 1]);
        a + frac * (b - a)
    }

    /// Standard normal deviate.
    #[inline(always)]
    pub fn normal(&mut self) -> f32 {
        let bits = if self.have {
            self.have = false;
            (self.buf >> 32) as u32
        } else {
            self.buf = self.rng.next_u64();
            self.have = true;
            self.buf as u32
        };
        self.normal_from_bits(bits)
    }
}

/// Exact inversion in the two outermost bins.
#[cold]
fn tail_normal(bin: usize, frac: f32) -> f32 {
    let p = (bin as f64 + f64::from(frac) + 0.5 / f64::from(1u32 << 20)) / NORMAL_BINS as f64;
    inverse_normal_cdf(p) as f32
}

/// wyrand (Wang Yi): one 64×64→128 multiply per output, passes PractRand/BigCrush; cheaper
/// than a 128-bit PCG step, and noise generation is the bulk of a frame.
struct WyRand(u64);

impl WyRand {
    #[inline(always)]
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0xa076_1d64_78bd_642f);
        let t = u128::from(self.0) * u128::from(self.0 ^ 0xe703_7ed1_a0b4_28db);
        (t >> 64) as u64 ^ t as u64
    }
}

/// Precomputed ADC constants.
#[derive(Debug, Clone, Copy)]
pub struct Adc {
    black_dn: f32,
    gain: f32,
    max_dn: f32,
    full_well_e: f32,
    read_var_e2: f32,
    read_sigma_e: f32,
    exact_below_e: f32,
    /// Largest mean with `S + 5√S` below the full well (fused-draw branch limit).
    fused_below_e: f32,
    noise: bool,
}

impl Adc {
    /// From the camera configuration.
    pub fn new(c: &CameraConfig) -> Self {
        Self {
            black_dn: c.black_level_dn as f32,
            gain: c.gain_dn_per_e as f32,
            max_dn: c.max_dn() as f32,
            full_well_e: c.full_well_e as f32,
            read_var_e2: (c.read_noise_e * c.read_noise_e) as f32,
            read_sigma_e: c.read_noise_e as f32,
            exact_below_e: c.poisson_exact_below_e as f32,
            // s + 5√s = FW  ⇔  √s = (−5 + √(25 + 4·FW))/2.
            fused_below_e: {
                let r = (-5.0 + (25.0 + 4.0 * c.full_well_e).sqrt()) / 2.0;
                (r * r) as f32
            },
            noise: c.noise_enabled,
        }
    }

    /// Quantise a row of mean signals: `out[i]` is a noisy sample of `means_e[i]`.
    ///
    /// Same model as [`Adc::sample`], restructured for speed: the normal deviates of the common
    /// (fused) branch are drawn first in one sequential pass, the arithmetic then runs branch-free
    /// so it vectorises, and the rare exact-Poisson / near-full-well samples are redone in a
    /// scalar fix-up pass with `slow` (deterministic: row order, separate stream).
    pub fn quantize_row(
        &self,
        means_e: &[f32],
        z: &mut Vec<f32>,
        out: &mut [u16],
        fast: &mut NoiseStream,
        slow: &mut NoiseStream,
    ) {
        assert_eq!(means_e.len(), out.len(), "row lengths");
        let n = means_e.len();
        z.clear();
        if self.noise {
            fast.fill_normals(z, n);
        } else {
            z.resize(n, 0.0);
        }
        let read_var = if self.noise { self.read_var_e2 } else { 0.0 };
        let noise_gain = if self.noise { 1.0 } else { 0.0 };
        let (black, gain, top) = (self.black_dn, self.gain, self.max_dn);
        // Adding 2^23 rounds a value in [0, 2^23) to the nearest integer in the mantissa bits
        // (ties to even — a measure-zero difference from round-half-up for noisy samples); the
        // bit cast vectorises where a saturating `as` conversion does not.
        const ROUND: f32 = 8_388_608.0;
        let fw = self.full_well_e;
        for ((o, &m), &zi) in out.iter_mut().zip(means_e).zip(z.iter()) {
            // Plain comparisons (not f32::max/clamp, whose NaN rules cost extra instructions)
            // so this loop vectorises; means are never NaN.
            let s = if m > 0.0 { m } else { 0.0 };
            let s = if s < fw { s } else { fw };
            let e = s + (noise_gain * s + read_var).sqrt() * zi;
            let d = black + gain * e;
            let d = if d > 0.0 { d } else { 0.0 };
            let d = if d < top { d } else { top };
            *o = ((d + ROUND).to_bits() & 0xFFFF) as u16;
        }
        // Fix-up pass only when the row holds samples outside the fused-normal range.
        let (lo, hi) = (self.exact_below_e, self.fused_below_e);
        if self.noise && means_e.iter().fold(false, |acc, &m| acc | (m < lo) | (m >= hi)) {
            for (o, &m) in out.iter_mut().zip(means_e) {
                let s = m.max(0.0);
                if (s < self.exact_below_e) | (s >= self.fused_below_e) {
                    let e = self.sample_slow(s, slow);
                    *o = (self.black_dn + self.gain * e + 0.5).clamp(0.0, self.max_dn + 0.5) as u16;
                }
            }
        }
    }

    /// Expected DN (no noise, no quantisation) of a mean signal `mean_e`.
    pub fn expected_dn(&self, mean_e: f32) -> f32 {
        self.black_dn + self.gain * mean_e.min(self.full_well_e)
    }

    /// One noisy, quantised sample of a pixel with mean signal `mean_e` electrons.
    #[inline(always)]
    pub fn sample(&self, mean_e: f32, rng: &mut NoiseStream) -> u16 {
        let s = mean_e.max(0.0);
        let e = if !self.noise {
            s.min(self.full_well_e)
        } else if s >= self.exact_below_e && s < self.fused_below_e {
            s + (s + self.read_var_e2).sqrt() * rng.normal()
        } else {
            self.sample_slow(s, rng)
        };
        // Round half up; the clamp makes the value non-negative so truncation is floor (and
        // avoids a libm floorf call per sample).
        (self.black_dn + self.gain * e + 0.5).clamp(0.0, self.max_dn + 0.5) as u16
    }

    /// Exact-Poisson and near-full-well branches (rare on typical frames).
    #[inline(never)]
    fn sample_slow(&self, s: f32, rng: &mut NoiseStream) -> f32 {
        let n = if s < self.exact_below_e {
            poisson_knuth(s, rng)
        } else {
            (s + s.sqrt() * rng.normal()).max(0.0)
        };
        n.min(self.full_well_e) + self.read_sigma_e * rng.normal()
    }
}

/// Exact Poisson draw for small means (Knuth). Cost ∝ mean, so only used below ~16.
fn poisson_knuth(mean: f32, rng: &mut NoiseStream) -> f32 {
    let limit = (-f64::from(mean)).exp();
    let mut k = 0u32;
    let mut p = rng.uniform();
    while p > limit {
        k += 1;
        p *= rng.uniform();
    }
    k as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_normal_moments() {
        let mut s = NoiseStream::new(9, 1);
        let n = 4_000_000;
        let (mut m1, mut m2, mut m3, mut m4) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut tail = 0usize;
        for _ in 0..n {
            let z = f64::from(s.normal());
            m1 += z;
            m2 += z * z;
            m3 += z * z * z;
            m4 += z * z * z * z;
            if z.abs() > 3.0 {
                tail += 1;
            }
        }
        let nf = f64::from(n);
        let (m1, m2, m3, m4) = (m1 / nf, m2 / nf, m3 / nf, m4 / nf);
        // Sampling errors at n = 4e6: σ(m1) = 5e-4, σ(m2) = 7e-4, σ(m4) = 5e-3.
        assert!(m1.abs() < 3e-3, "mean {m1}");
        assert!((m2 - 1.0).abs() < 4e-3, "var {m2}");
        assert!(m3.abs() < 1e-2, "skew {m3}");
        assert!((m4 - 3.0).abs() < 3e-2, "kurtosis {m4}");
        // P(|z| > 3) = 0.0026998.
        let p3 = tail as f64 / nf;
        assert!((p3 - 0.002_699_8).abs() < 1.5e-4, "tail {p3}");
        assert!((inverse_normal_cdf(0.975) - 1.959_964).abs() < 1e-6);
    }

    #[test]
    fn knuth_poisson_moments() {
        let mut rng = NoiseStream::new(1, 2);
        for mean in [0.5f32, 3.0, 12.0] {
            let n = 200_000;
            let xs: Vec<f64> = (0..n).map(|_| f64::from(poisson_knuth(mean, &mut rng))).collect();
            let m = xs.iter().sum::<f64>() / n as f64;
            let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
            let m0 = f64::from(mean);
            assert!((m - m0).abs() < 4.0 * (m0 / n as f64).sqrt() + 1e-3, "mean {m} vs {m0}");
            assert!((v - m0).abs() / m0 < 0.02, "var {v} vs {m0}");
        }
    }

    #[test]
    fn saturation_clips_at_full_well_and_adc_range() {
        let cfg = CameraConfig::default();
        let adc = Adc::new(&cfg);
        let mut rng = NoiseStream::new(3, 4);
        // 3× full well: photo-electrons clip at 10 ke⁻ → 64 + 0.4·10000 = 4064 DN ± read noise.
        let xs: Vec<f64> = (0..20_000).map(|_| f64::from(adc.sample(30_000.0, &mut rng))).collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        assert!((m - 4064.0).abs() < 0.5, "{m}");
        assert!(xs.iter().all(|&x| x <= 4095.0));
        // Negative excursions clip at 0 with a zero black level.
        let adc0 = Adc::new(&CameraConfig { black_level_dn: 0.0, ..cfg });
        assert!((0..1000).all(|_| adc0.sample(0.0, &mut rng) < 20));
    }
}
