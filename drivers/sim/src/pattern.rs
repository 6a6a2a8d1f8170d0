//! DMD pattern generation, shared by the simulator and (later) the projector driver.
//!
//! A pattern is defined in *projected angle* coordinates along the two meridians: `θ_e` along the
//! extraordinary (cylinder) meridian and `θ_o` along the ordinary one, both in radians from the
//! optical axis. Intensities are relative to a mean of 1 and lie in `[0, 2]`, so that
//! `modulation = 0.5` per grating gives the optics.md §4 operating point (mean 4000 e⁻, peak
//! 8000 e⁻ = 80 % of full well).
//!
//! Two views of the same pattern:
//! - [`Pattern::components`]: the Fourier components (frequency vector in cycles/rad, amplitude,
//!   phase) that the simulator attenuates per meridian with the defocus OTF. Periodic patterns only.
//! - [`Pattern::value_at_angle`] / [`Pattern::render_dmd`]: the intensity itself, and an 8-bit
//!   image for the DLP4500NIR's diamond mirror array (what the projector driver uploads).
//!
//! Phase shifts: shift `k` of `K = shift_count` moves the O grating by `2π·k·o_cycles/K` and the E
//! grating by `2π·k·e_cycles/K`. Giving E and O different temporal frequencies (default 1 and 2
//! with K = 5) lets an estimator separate albedo, O and E modulation per pixel.

use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Pattern families.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PatternKind {
    /// `1 + m·cos(2π f_o θ_o + φ_o) + m·cos(2π f_e θ_e + φ_e)`.
    CrossedSine,
    /// Crossed 50 %-duty square bars: `1 + m·sq(…o…) + m·sq(…e…)`, `sq ∈ {−1, 1}`.
    CrossedBars,
    /// `1 + m·sq(…o…)·sq(…e…)` (m = 1 gives a 0/2 checkerboard).
    Checkerboard,
    /// The paper's tri-bar resolution target (groups of three bars in both orientations).
    /// Not periodic: available for the DMD, not as Fourier components.
    TriBar,
}

/// One Fourier component of a projected pattern, relative to mean 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Component {
    /// Signed frequency along the E meridian (cycles/rad).
    pub e_cpr: f64,
    /// Signed frequency along the O meridian (cycles/rad).
    pub o_cpr: f64,
    /// Amplitude (can be negative).
    pub amplitude: f64,
    /// Phase (rad) at the optical axis.
    pub phase_rad: f64,
}

/// A resolved pattern (frequencies known).
#[derive(Debug, Clone, PartialEq)]
pub struct Pattern {
    /// Family.
    pub kind: PatternKind,
    /// Fundamental frequency of the O grating (cycles/rad, projected).
    pub o_cpr: f64,
    /// Fundamental frequency of the E grating (cycles/rad, projected).
    pub e_cpr: f64,
    /// Modulation per grating (0..=0.5 for crossed patterns, 0..=1 for a checkerboard).
    pub modulation: f64,
    /// Number of phase steps K (≥ 1).
    pub shift_count: u8,
    /// O grating cycles moved over K steps.
    pub o_shift_cycles: u32,
    /// E grating cycles moved over K steps.
    pub e_shift_cycles: u32,
    /// Highest odd harmonic kept for bars/checkerboards.
    pub max_harmonic: u32,
    /// Phase offsets (rad) of the O and E gratings at shift 0.
    pub phase0_rad: [f64; 2],
}

/// Square wave `sign(cos θ)` Fourier series coefficient of harmonic `n` (odd): `(4/π)(−1)^((n−1)/2)/n`.
fn square_coefficient(n: u32) -> f64 {
    let sign = if (n / 2).is_multiple_of(2) { 1.0 } else { -1.0 };
    4.0 / PI * sign / f64::from(n)
}

impl Pattern {
    /// Phases (O, E) in radians of the fundamentals at shift `shift`.
    pub fn phases_rad(&self, shift: u8) -> (f64, f64) {
        let k = f64::from(shift % self.shift_count.max(1));
        let kk = f64::from(self.shift_count.max(1));
        (
            self.phase0_rad[0] + TAU * k * f64::from(self.o_shift_cycles) / kk,
            self.phase0_rad[1] + TAU * k * f64::from(self.e_shift_cycles) / kk,
        )
    }

    /// Fourier components at shift `shift`, or `None` for non-periodic patterns (tri-bar).
    pub fn components(&self, shift: u8) -> Option<Vec<Component>> {
        let (po, pe) = self.phases_rad(shift);
        let m = self.modulation;
        let harmonics = || (1..=self.max_harmonic.max(1)).step_by(2);
        let out = match self.kind {
            PatternKind::CrossedSine => vec![
                Component { e_cpr: 0.0, o_cpr: self.o_cpr, amplitude: m, phase_rad: po },
                Component { e_cpr: self.e_cpr, o_cpr: 0.0, amplitude: m, phase_rad: pe },
            ],
            PatternKind::CrossedBars => {
                let mut v = Vec::new();
                for n in harmonics() {
                    let c = m * square_coefficient(n);
                    let nf = f64::from(n);
                    v.push(Component {
                        e_cpr: 0.0,
                        o_cpr: nf * self.o_cpr,
                        amplitude: c,
                        phase_rad: nf * po,
                    });
                    v.push(Component {
                        e_cpr: nf * self.e_cpr,
                        o_cpr: 0.0,
                        amplitude: c,
                        phase_rad: nf * pe,
                    });
                }
                v
            }
            PatternKind::Checkerboard => {
                // sq(a)·sq(b) = ΣΣ c_n c_k cos(n a) cos(k b) = ΣΣ c_n c_k/2 [cos(na+kb) + cos(na−kb)].
                let mut v = Vec::new();
                for n in harmonics() {
                    for k in harmonics() {
                        let c = m * square_coefficient(n) * square_coefficient(k) / 2.0;
                        let (nf, kf) = (f64::from(n), f64::from(k));
                        for s in [1.0, -1.0] {
                            v.push(Component {
                                e_cpr: s * kf * self.e_cpr,
                                o_cpr: nf * self.o_cpr,
                                amplitude: c,
                                phase_rad: nf * po + s * kf * pe,
                            });
                        }
                    }
                }
                v
            }
            PatternKind::TriBar => return None,
        };
        Some(out)
    }

    /// Ideal projected intensity (mean ≈ 1, range `[0, 2]`) at projected angles `(θ_e, θ_o)`.
    pub fn value_at_angle(&self, e_rad: f64, o_rad: f64, shift: u8) -> f64 {
        let (po, pe) = self.phases_rad(shift);
        let ao = TAU * self.o_cpr * o_rad + po;
        let ae = TAU * self.e_cpr * e_rad + pe;
        let sq = |a: f64| if a.cos() >= 0.0 { 1.0 } else { -1.0 };
        let m = self.modulation;
        let v = match self.kind {
            PatternKind::CrossedSine => 1.0 + m * ao.cos() + m * ae.cos(),
            PatternKind::CrossedBars => 1.0 + m * sq(ao) + m * sq(ae),
            PatternKind::Checkerboard => 1.0 + m * sq(ao) * sq(ae),
            PatternKind::TriBar => {
                // Phase shifts translate the whole target along the O direction.
                let shift_rad = (po - self.phase0_rad[0]) / (TAU * self.o_cpr.max(1e-9));
                2.0 * tribar_value(e_rad, o_rad + shift_rad, 1.0 / self.o_cpr.max(1e-9))
            }
        };
        v.clamp(0.0, 2.0)
    }

    /// 8-bit DMD image (row-major, `layout.rows × layout.columns`) of this pattern at `shift`.
    ///
    /// `focal_length_m` maps DMD position to projected angle (`θ = h/f`); `e_magnification` is the
    /// anamorphic factor used for pre-compensation (pass 1.0 to disable it): the DMD shows
    /// `P(a·h_e/f, h_o/f)` so that after the E meridian's angular magnification `a` the projected
    /// pattern is `P(θ_e, θ_o)` with the intended frequency. `e_axis_columns` says whether the E
    /// meridian runs along DMD columns (x) or rows (y).
    pub fn render_dmd(
        &self,
        layout: &DmdLayout,
        shift: u8,
        focal_length_m: f64,
        e_magnification: f64,
        e_axis_columns: bool,
    ) -> Vec<u8> {
        let mut out = Vec::with_capacity(layout.columns * layout.rows);
        for r in 0..layout.rows {
            for c in 0..layout.columns {
                let (x_m, y_m) = layout.mirror_centre_m(c, r);
                let (he, ho) = if e_axis_columns { (x_m, y_m) } else { (y_m, x_m) };
                let v =
                    self.value_at_angle(e_magnification * he / focal_length_m, ho / focal_length_m, shift);
                out.push((v * 127.5).round().clamp(0.0, 255.0) as u8);
            }
        }
        out
    }
}

/// Tri-bar target value in {0, 1} at a point (units arbitrary, `period` = the coarsest bar pair).
///
/// The field is tiled with cells of `6·period`; each cell holds one element: three bars varying
/// along `x` beside three bars varying along `y` (USAF-1951 style), with bar width
/// `period/2 · 2^(−j/6)` for element `j = 0..5` cycling across the cells. The bars are bright on
/// a dark ground.
pub fn tribar_value(x: f64, y: f64, period: f64) -> f64 {
    let cell = 6.0 * period;
    let (cx, cy) = ((x / cell).floor(), (y / cell).floor());
    let element = ((cx + 3.0 * cy).rem_euclid(6.0)) as i32;
    let w = 0.5 * period * 2f64.powf(-f64::from(element) / 6.0);
    let (lx, ly) = (x - cx * cell - 0.5 * period, y - cy * cell - 0.5 * period);
    let bars = |along: f64, across: f64| -> bool {
        // Three bars of width w, gaps w, length 5w.
        (0.0..5.0 * w).contains(&along)
            && (0.0..5.0 * w).contains(&across)
            && ((along / w).floor() as i32) % 2 == 0
    };
    let first = bars(lx, ly);
    let second = bars(ly, lx - 6.0 * w);
    if first || second { 1.0 } else { 0.0 }
}

/// Layout of the DLP4500NIR diamond mirror array (optics.md §1.2: the layout is derived from the
/// diamond geometry, not from a datasheet).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DmdLayout {
    /// Mirror columns.
    pub columns: usize,
    /// Mirror rows.
    pub rows: usize,
    /// Centre-to-centre column spacing (µm); odd rows are offset by half of it.
    pub column_spacing_um: f64,
    /// Row spacing (µm).
    pub row_spacing_um: f64,
    /// Mirror side (µm); the mirror is a square rotated 45°.
    pub mirror_um: f64,
}

impl Default for DmdLayout {
    fn default() -> Self {
        Self { columns: 912, rows: 1140, column_spacing_um: 10.75, row_spacing_um: 5.37, mirror_um: 7.6 }
    }
}

impl DmdLayout {
    /// Mirror centre (m) relative to the array centre.
    pub fn mirror_centre_m(&self, column: usize, row: usize) -> (f64, f64) {
        let offset = if row % 2 == 1 { 0.5 } else { 0.0 };
        let x = (column as f64 + offset + 0.5 - self.columns as f64 / 2.0) * self.column_spacing_um;
        let y = (row as f64 + 0.5 - self.rows as f64 / 2.0) * self.row_spacing_um;
        (x * 1e-6, y * 1e-6)
    }

    /// Array size (width, height) in metres.
    pub fn size_m(&self) -> (f64, f64) {
        (self.columns as f64 * self.column_spacing_um * 1e-6, self.rows as f64 * self.row_spacing_um * 1e-6)
    }

    /// Transfer of one diamond mirror at DMD-plane frequency `(fx, fy)` (cycles/m): the Fourier
    /// transform of a 45°-rotated square of side s, `sinc(s(fx+fy)/√2)·sinc(s(fx−fy)/√2)`
    /// (= `sinc²(s·fx/√2)` on an axis).
    pub fn mirror_transfer(&self, fx_cpm: f64, fy_cpm: f64) -> f64 {
        let s = self.mirror_um * 1e-6 / std::f64::consts::SQRT_2;
        crate::otf::sinc(s * (fx_cpm + fy_cpm)) * crate::otf::sinc(s * (fx_cpm - fy_cpm))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(kind: PatternKind) -> Pattern {
        Pattern {
            kind,
            o_cpr: 80.0,
            e_cpr: 95.0,
            modulation: 0.5,
            shift_count: 5,
            o_shift_cycles: 1,
            e_shift_cycles: 2,
            max_harmonic: 41,
            phase0_rad: [0.3, -0.2],
        }
    }

    fn sum_components(p: &Pattern, e: f64, o: f64, shift: u8) -> f64 {
        let comps = p.components(shift).expect("periodic");
        1.0 + comps
            .iter()
            .map(|c| c.amplitude * (TAU * (c.e_cpr * e + c.o_cpr * o) + c.phase_rad).cos())
            .sum::<f64>()
    }

    #[test]
    fn components_reproduce_the_pattern() {
        for kind in [PatternKind::CrossedSine, PatternKind::CrossedBars, PatternKind::Checkerboard] {
            let p = sine(kind);
            // Compare at points away from square-wave edges (Gibbs), averaged error.
            let mut err = 0.0;
            let n = 400;
            for i in 0..n {
                let e = 1e-4 * f64::from(i) * 1.37;
                let o = 1e-4 * f64::from(i) * 0.71;
                err += (sum_components(&p, e, o, 3) - p.value_at_angle(e, o, 3)).abs();
            }
            let tol = if kind == PatternKind::CrossedSine { 1e-12 } else { 0.08 };
            assert!(err / f64::from(n) < tol, "{kind:?}: mean |err| {}", err / f64::from(n));
        }
    }

    #[test]
    fn shifts_move_phases() {
        let p = sine(PatternKind::CrossedSine);
        let (o0, e0) = p.phases_rad(0);
        let (o1, e1) = p.phases_rad(1);
        assert!((o1 - o0 - TAU / 5.0).abs() < 1e-12);
        assert!((e1 - e0 - 2.0 * TAU / 5.0).abs() < 1e-12);
        assert_eq!(p.phases_rad(5), p.phases_rad(0));
    }

    #[test]
    fn dmd_image_precompensates_anamorphic_magnification() {
        let layout = DmdLayout::default();
        let p = Pattern { e_cpr: 1.5 * 180.0 / PI, ..sine(PatternKind::CrossedSine) };
        let f = 19.387e-3;
        let img = p.render_dmd(&layout, 0, f, 1.117, true);
        assert_eq!(img.len(), 912 * 1140);
        // Along a DMD row the E grating must have 1.117× the projected frequency per metre:
        // count sign changes of (value − mean) along row 0 over the full width.
        let row: Vec<f64> = (0..912).map(|c| f64::from(img[c])).collect();
        let mean = row.iter().sum::<f64>() / row.len() as f64;
        let crossings = row.windows(2).filter(|w| (w[0] - mean) * (w[1] - mean) < 0.0).count();
        let width_m = layout.size_m().0;
        let expected = 2.0 * p.e_cpr * 1.117 * width_m / f;
        assert!((crossings as f64 - expected).abs() <= 2.0, "{crossings} vs {expected}");
    }

    #[test]
    fn tribar_has_bars_in_both_orientations() {
        let period = 1.0;
        let w = 0.5;
        // Element 0 in cell (0,0): first bar covers along ∈ [0, w) starting at 0.5·period.
        assert_eq!(tribar_value(0.5 + 0.25, 0.5 + 1.0, period), 1.0);
        assert_eq!(tribar_value(0.5 + 0.75, 0.5 + 1.0, period), 0.0);
        // The second group (bars varying along y) sits 6w to the right.
        assert_eq!(tribar_value(0.5 + 6.0 * w + 1.0, 0.5 + 0.25, period), 1.0);
        assert_eq!(tribar_value(0.5 + 6.0 * w + 1.0, 0.5 + 0.75, period), 0.0);
        // Mirror transfer: on-axis sinc².
        let l = DmdLayout::default();
        let s = 7.6e-6 / std::f64::consts::SQRT_2;
        let fx = 30_000.0;
        let expect = crate::otf::sinc(s * fx).powi(2);
        assert!((l.mirror_transfer(fx, 0.0) - expect).abs() < 1e-12);
    }
}
