//! First-order (paraxial) optics of the co-axial astigmatic projector/camera.
//!
//! Reduced ray-transfer (ABCD) matrices per meridian, in metres and diopters, following
//! `reference/optics.md` §1.3:
//! - ordinary (O) meridian: `M_o = L(Φt)·T(f)·L(Φo)·T(|zo|)`
//! - extraordinary (E) meridian: `M_e = L(Φt)·T(f)·L(Φo)·T(t)·L(Φc)·T(|zc|)`
//!
//! with the DMD as object, the projection lens Φo, the stop (and the tunable lens, TL) at its
//! rear focal point F', and the scene beyond. Focus distance from the stop `s = −B/D`, vergence
//! `V = 1/s`; chief-ray angle per unit DMD height `−1/B` (so the anamorphic angular magnification
//! E/O is `B_o/B_e`). The imaging path is the reverse of the O path, so the camera focuses at `V_o`.
//!
//! The module also carries literal transcriptions of the paper's eqs. (1)–(5) (as reconstructed in
//! optics.md §1.4) so tests can check them against the matrix trace and the dioptric rule
//! "blur = pupil × defocus".

use serde::{Deserialize, Serialize};

/// A reduced 2×2 ray-transfer matrix acting on (height m, angle rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Abcd {
    /// A element.
    pub a: f64,
    /// B element (m).
    pub b: f64,
    /// C element (1/m).
    pub c: f64,
    /// D element.
    pub d: f64,
}

impl Abcd {
    /// Identity.
    pub const IDENTITY: Self = Self { a: 1.0, b: 0.0, c: 0.0, d: 1.0 };

    /// Thin lens of power `power_dpt`.
    pub fn lens(power_dpt: f64) -> Self {
        Self { a: 1.0, b: 0.0, c: -power_dpt, d: 1.0 }
    }

    /// Free propagation over `distance_m`.
    pub fn translate(distance_m: f64) -> Self {
        Self { a: 1.0, b: distance_m, c: 0.0, d: 1.0 }
    }

    /// `self · rhs` (apply `rhs` first).
    pub fn then_after(self, rhs: Self) -> Self {
        Self {
            a: self.a * rhs.a + self.b * rhs.c,
            b: self.a * rhs.b + self.b * rhs.d,
            c: self.c * rhs.a + self.d * rhs.c,
            d: self.c * rhs.b + self.d * rhs.d,
        }
    }

    /// Build a system from elements listed in the order light meets them.
    pub fn chain(elements: &[Abcd]) -> Self {
        elements.iter().fold(Self::IDENTITY, |acc, e| e.then_after(acc))
    }

    /// Distance from the output plane to the image of the input plane (`−B/D`, m).
    pub fn image_distance_m(&self) -> f64 {
        -self.b / self.d
    }

    /// Determinant (1 for reduced matrices in a single medium).
    pub fn det(&self) -> f64 {
        self.a * self.d - self.b * self.c
    }
}

/// Which reading of the Table 2 geometry to use.
///
/// Table 2 of the paper is internally inconsistent (optics.md §2a): `|zc| + t = 18.16 mm` while
/// `|zo| = 19.75 mm`, although the cylinder sits between the DMD and the lens. Read literally,
/// eq. (1) reproduces the paper's ≈600 mm range (−587 mm at Φc = 5.9 D) but never returns 0 as
/// Φc → 0 and has a pole at Φc = 3.66 D. The self-consistent reading puts the cylinder at
/// `|zo| − t` from the DMD; then 5.9 D gives ≈904 mm and 600 mm would need Φc ≈ 1.31 D.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GeometryMode {
    /// DMD → cylinder = `cylinder_distance_mm` (17.7 mm) as printed.
    #[default]
    PaperLiteral,
    /// DMD → cylinder = `dmd_distance_mm − cylinder_to_lens_mm` (19.29 mm).
    SelfConsistent,
}

/// Paraxial geometry of the projector (and, reversed, of the camera), SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Projection lens power Φo (D).
    pub lens_power_dpt: f64,
    /// DMD → projection lens distance |zo| (m).
    pub dmd_distance_m: f64,
    /// Cylinder power Φc (D), E meridian only.
    pub cylinder_power_dpt: f64,
    /// DMD → cylinder distance |zc| (m), already resolved for the [`GeometryMode`].
    pub cylinder_distance_m: f64,
    /// Cylinder → projection lens distance t (m).
    pub cylinder_to_lens_m: f64,
    /// Exit/stop pupil diameter DXP (m).
    pub pupil_diameter_m: f64,
    /// DMD pixel size h0 used by eqs. (2)–(5) (m).
    pub dmd_pixel_m: f64,
}

impl Geometry {
    /// Table 2 of the paper, read in `mode`.
    pub fn table2(mode: GeometryMode) -> Self {
        Self::new(51.58, 19.75e-3, 5.9, 17.7e-3, 0.46e-3, 6.46e-3, 7.68e-6, mode)
    }

    /// Build from raw values; `cylinder_distance_m` is used only in [`GeometryMode::PaperLiteral`].
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        lens_power_dpt: f64,
        dmd_distance_m: f64,
        cylinder_power_dpt: f64,
        cylinder_distance_m: f64,
        cylinder_to_lens_m: f64,
        pupil_diameter_m: f64,
        dmd_pixel_m: f64,
        mode: GeometryMode,
    ) -> Self {
        let cylinder_distance_m = match mode {
            GeometryMode::PaperLiteral => cylinder_distance_m,
            GeometryMode::SelfConsistent => dmd_distance_m - cylinder_to_lens_m,
        };
        Self {
            lens_power_dpt,
            dmd_distance_m,
            cylinder_power_dpt,
            cylinder_distance_m,
            cylinder_to_lens_m,
            pupil_diameter_m,
            dmd_pixel_m,
        }
    }

    /// Focal length of the projection lens (m).
    pub fn focal_length_m(&self) -> f64 {
        1.0 / self.lens_power_dpt
    }

    /// DMD → scene matrix of the ordinary meridian with TL power `tl_dpt` at the stop.
    pub fn ordinary_matrix(&self, tl_dpt: f64) -> Abcd {
        Abcd::chain(&[
            Abcd::translate(self.dmd_distance_m),
            Abcd::lens(self.lens_power_dpt),
            Abcd::translate(self.focal_length_m()),
            Abcd::lens(tl_dpt),
        ])
    }

    /// DMD → scene matrix of the extraordinary meridian with TL power `tl_dpt` at the stop.
    pub fn extraordinary_matrix(&self, tl_dpt: f64) -> Abcd {
        Abcd::chain(&[
            Abcd::translate(self.cylinder_distance_m),
            Abcd::lens(self.cylinder_power_dpt),
            Abcd::translate(self.cylinder_to_lens_m),
            Abcd::lens(self.lens_power_dpt),
            Abcd::translate(self.focal_length_m()),
            Abcd::lens(tl_dpt),
        ])
    }

    /// (V_o, V_e): vergences (D) of the two meridians' DMD images, from the stop.
    pub fn foci_dpt(&self, tl_dpt: f64) -> (f64, f64) {
        (
            1.0 / self.ordinary_matrix(tl_dpt).image_distance_m(),
            1.0 / self.extraordinary_matrix(tl_dpt).image_distance_m(),
        )
    }

    /// Anamorphic angular magnification E/O (chief-ray angle per DMD height, `B_o/B_e`).
    pub fn anamorphic_factor(&self) -> f64 {
        self.ordinary_matrix(0.0).b / self.extraordinary_matrix(0.0).b
    }

    /// Eq. (1) of the paper, transcribed literally (optics.md §1.4), in metres:
    /// `Δz = ze/(1 + ze·Φe) − t·Φc/Φe − z'o` with `Φe = Φo + Φc − Φo·Φc·t`,
    /// `z'o = zo/(1 + zo·Φo)` and `ze = zc − t·Φo/Φe` (signed: zo, zc < 0).
    pub fn paper_eq1_range_m(&self) -> f64 {
        let (po, pc, t) = (self.lens_power_dpt, self.cylinder_power_dpt, self.cylinder_to_lens_m);
        let zo = -self.dmd_distance_m;
        let zc = -self.cylinder_distance_m;
        let pe = po + pc - po * pc * t;
        let zo_img = zo / (1.0 + zo * po);
        let ze = zc - t * po / pe;
        ze / (1.0 + ze * pe) - t * pc / pe - zo_img
    }

    /// Image distance z'o of the DMD in the O meridian from the lens (m), TL off.
    fn zo_image_m(&self) -> f64 {
        let zo = -self.dmd_distance_m;
        zo / (1.0 + zo * self.lens_power_dpt)
    }

    /// Eq. (2): projected O-spot radius-like size `h_p` (m) on a target displaced `zm_m` from
    /// the ordinary image plane (positive = farther). Magnitudes of the chief-ray and blur terms
    /// are added, as in the paper.
    pub fn paper_eq2_hp_m(&self, zm_m: f64) -> f64 {
        let (po, h0, dxp) = (self.lens_power_dpt, self.dmd_pixel_m, self.pupil_diameter_m);
        let zo = -self.dmd_distance_m;
        let zoi = self.zo_image_m();
        let chief = h0 / (1.0 + zo * po) * (1.0 + po * zm_m / (zoi * po - 1.0));
        let blur = dxp / 2.0 * zm_m / (zoi - 1.0 / po);
        chief.abs() + blur.abs()
    }

    /// Eq. (3), exact marginal-ray form (optics.md §1.4 corrects the printed numerator): size
    /// `y'` (m) on the sensor of the camera image of the projected O spot.
    pub fn paper_eq3_y_m(&self, zm_m: f64) -> f64 {
        let (po, dxp) = (self.lens_power_dpt, self.pupil_diameter_m);
        let f = 1.0 / po;
        let l = self.zo_image_m() + zm_m; // target distance from the lens
        let l_img = f * l / (l - f); // conjugate of the target on the sensor side
        let z_m_img = l_img - self.dmd_distance_m; // image-space defocus at the sensor
        let magnification = l_img / l;
        let camera_blur = 0.5 * (z_m_img / l_img).abs() * (po * l / (po * l - 1.0)) * dxp;
        magnification * self.paper_eq2_hp_m(zm_m) + camera_blur
    }

    /// Eq. (4): projected E-spot size `h*_p` (m) on a target displaced `zm_m` from the ordinary
    /// image plane. Uses `d_e = z'e − t·Φc/Φe − 1/Φo` (stop → E image) and `z'e = ze/(1+ze·Φe)`.
    pub fn paper_eq4_hp_star_m(&self, zm_m: f64) -> f64 {
        let (po, pc, t) = (self.lens_power_dpt, self.cylinder_power_dpt, self.cylinder_to_lens_m);
        let (h0, dxp) = (self.dmd_pixel_m, self.pupil_diameter_m);
        let pe = po + pc - po * pc * t;
        let ze = -self.cylinder_distance_m - t * po / pe;
        let ze_img = ze / (1.0 + ze * pe);
        let de = ze_img - t * pc / pe - 1.0 / po;
        let dz = self.paper_eq1_range_m();
        let chief = h0 * (ze_img / ze) * (1.0 + (zm_m - dz) / de);
        let blur = dxp / 2.0 * (zm_m - dz).abs() / de;
        chief.abs() + blur.abs()
    }

    /// Eq. (5): sensor-side size `y*` (m) of the camera image of the projected E spot: the same
    /// target→sensor magnification as eq. (3) applied to `h*_p`, plus the camera blur radius.
    pub fn paper_eq5_y_star_m(&self, zm_m: f64) -> f64 {
        let (po, dxp) = (self.lens_power_dpt, self.pupil_diameter_m);
        let f = 1.0 / po;
        let l = self.zo_image_m() + zm_m;
        let l_img = f * l / (l - f);
        let z_m_img = l_img - self.dmd_distance_m;
        let camera_blur = 0.5 * (z_m_img / l_img).abs() * (po * l / (po * l - 1.0)) * dxp;
        l_img / l * self.paper_eq4_hp_star_m(zm_m) + camera_blur
    }

    /// Stop → target distance (m) for a displacement `zm_m` from the O image plane (TL off).
    pub fn stop_distance_m(&self, zm_m: f64) -> f64 {
        self.zo_image_m() + zm_m - self.focal_length_m()
    }
}

/// Angular blur diameter (rad) of a pupil `pupil_diameter_m` defocused by `defocus_dpt`:
/// the exact paraxial rule with the stop at F' (optics.md §1.5).
pub fn blur_diameter_rad(pupil_diameter_m: f64, defocus_dpt: f64) -> f64 {
    pupil_diameter_m * defocus_dpt.abs()
}

/// Pattern angular frequency (cycles/rad) from the design rule `π·D·ΔA·f = x` (x ≈ 2.2 keeps
/// q monotonic with good span; x < 3.8 is required for monotonicity).
pub fn design_frequency_cpr(pupil_diameter_m: f64, interval_dpt: f64, x: f64) -> f64 {
    x / (std::f64::consts::PI * pupil_diameter_m * interval_dpt.abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lit() -> Geometry {
        Geometry::table2(GeometryMode::PaperLiteral)
    }

    #[test]
    fn eq1_literal_table2_gives_minus_587_mm() {
        let dz_mm = lit().paper_eq1_range_m() * 1e3;
        assert!((dz_mm - (-587.0)).abs() < 1.5, "Δz = {dz_mm} mm");
        // Within 2.1 % of the paper's 600 mm.
        assert!((dz_mm.abs() - 600.0).abs() / 600.0 < 0.025);
    }

    #[test]
    fn eq1_equals_abcd_focus_difference() {
        // Independent paths: the literal eq. (1) vs the matrix trace (E focus − O focus).
        for mode in [GeometryMode::PaperLiteral, GeometryMode::SelfConsistent] {
            let g = Geometry::table2(mode);
            let so = g.ordinary_matrix(0.0).image_distance_m();
            let se = g.extraordinary_matrix(0.0).image_distance_m();
            assert!(
                ((se - so) - g.paper_eq1_range_m()).abs() < 1e-9,
                "{mode:?}: {} vs {}",
                se - so,
                g.paper_eq1_range_m()
            );
        }
    }

    #[test]
    fn paraxial_foci_and_anamorphic_factor_match_optics_md() {
        let g = lit();
        let (vo, ve) = g.foci_dpt(0.0);
        // optics.md §1.2: 1036.5 mm (0.965 D) and 449 mm (2.226 D) from the stop.
        assert!((1.0 / vo - 1.0365).abs() < 1.5e-3, "so = {}", 1.0 / vo);
        assert!((1.0 / ve - 0.449).abs() < 1.5e-3, "se = {}", 1.0 / ve);
        assert!((ve - vo - 1.261).abs() < 2e-3);
        assert!((g.anamorphic_factor() - 1.117).abs() < 1.5e-3);
        // Self-consistent reading: 5.9 D gives ≈904 mm range, factor 1.128.
        let c = Geometry::table2(GeometryMode::SelfConsistent);
        assert!((c.paper_eq1_range_m().abs() - 0.904).abs() < 3e-3);
        assert!((c.anamorphic_factor() - 1.128).abs() < 2e-3);
        // O meridian is telecentric on the DMD side: B = f exactly.
        assert!((g.ordinary_matrix(0.3).b - g.focal_length_m()).abs() < 1e-15);
        assert!((g.ordinary_matrix(0.3).det() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn tl_sweep_moves_both_foci_by_the_same_diopters() {
        for mode in [GeometryMode::PaperLiteral, GeometryMode::SelfConsistent] {
            let g = Geometry::table2(mode);
            let (vo0, ve0) = g.foci_dpt(0.0);
            for tl in [-2.0, -0.35, 0.5, 1.0, 3.0] {
                let (vo, ve) = g.foci_dpt(tl);
                assert!((vo - vo0 - tl).abs() < 1e-9, "O shift at {tl} D");
                assert!((ve - ve0 - tl).abs() < 1e-9, "E shift at {tl} D");
                // Magnification (chief ray through the TL centre) does not change.
                let a = g.ordinary_matrix(tl).b / g.extraordinary_matrix(tl).b;
                assert!((a - g.anamorphic_factor()).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn eq2_to_eq5_equal_pupil_times_defocus() {
        let g = lit();
        let f = g.focal_length_m();
        let h0 = g.dmd_pixel_m;
        let dxp = g.pupil_diameter_m;
        let (vo, ve) = g.foci_dpt(0.0);
        // Anamorphic factor from eq. (4)'s own chief term, to compare with the ABCD factor.
        let a = g.anamorphic_factor();
        for zm in [-0.7, -0.5, -0.2, 0.0, 0.1, 0.4, 1.2] {
            let d = g.stop_distance_m(zm);
            let v = 1.0 / d;
            let hp = h0 * d / f + dxp / 2.0 * (v - vo).abs() * d;
            assert!((g.paper_eq2_hp_m(zm) - hp).abs() < 1e-12, "eq2 at zm={zm}");
            let y = h0 + f * dxp * (v - vo).abs();
            assert!((g.paper_eq3_y_m(zm) - y).abs() < 1e-12, "eq3 at zm={zm}");
            let hps = a * h0 * d / f + dxp / 2.0 * (v - ve).abs() * d;
            assert!(
                (g.paper_eq4_hp_star_m(zm) - hps).abs() < 1e-11,
                "eq4 at zm={zm}: {} vs {hps}",
                g.paper_eq4_hp_star_m(zm)
            );
            let ys = a * h0 + f * dxp / 2.0 * ((v - ve).abs() + (v - vo).abs());
            assert!((g.paper_eq5_y_star_m(zm) - ys).abs() < 1e-11, "eq5 at zm={zm}");
        }
    }

    #[test]
    fn dmd_pixel_image_is_h0_at_ordinary_focus() {
        let g = lit();
        assert!((g.paper_eq3_y_m(0.0) - 7.68e-6).abs() < 1e-12);
        // optics.md §1.4: at the E plane of the middle range, y* = 87.5 µm and y' = 166 µm.
        let zm_e = g.paper_eq1_range_m();
        assert!((g.paper_eq5_y_star_m(zm_e) * 1e6 - 87.5).abs() < 0.5);
        assert!((g.paper_eq3_y_m(zm_e) * 1e6 - 166.0).abs() < 1.0);
    }

    #[test]
    fn design_rule_frequency() {
        // optics.md §3: f* = 1.24 c/deg for a 1.50 D interval, 2.01 c/deg for 0.93 D. Those
        // figures correspond to x ≈ 2.16 ("≈ 2.2"), so compare to 2 %.
        let cpd = |da: f64| design_frequency_cpr(6.46e-3, da, 2.2) * std::f64::consts::PI / 180.0;
        assert!((cpd(1.50) / 1.24 - 1.0).abs() < 0.02, "{}", cpd(1.5));
        assert!((cpd(0.929) / 2.01 - 1.0).abs() < 0.02, "{}", cpd(0.929));
        // Period in NIR pixels of the middle-range pattern: 1/(f·θ_px) ≈ 24.4 px.
        let period_px = 1762.5 / design_frequency_cpr(6.46e-3, 1.5, 2.2);
        assert!((period_px - 24.4).abs() < 0.1, "{period_px}");
    }
}
