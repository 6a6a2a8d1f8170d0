//! Sensor configuration (`config/sensor.toml`): optics, sub-ranges, patterns, camera, noise and
//! non-idealities, with the paper's Tables 2–4 as defaults and units in every key name.
//!
//! Two stages (style.md §10 item 10): the serde structs below mirror the TOML one-to-one
//! (`deny_unknown_fields`, every field defaulted so a file may override only what it needs), and
//! [`SensorConfig::validate`] checks that every number is finite and in a physically sensible
//! range and that the tables agree, naming the dotted key (`subranges[1].exposure_us`); loaded
//! from a file, the error also names the file, line and column of that key (issue 14). Derived
//! quantities (foci per sub-range, resolved pattern frequencies) come from methods, never from
//! duplicated keys.

use crate::error::{Result, SimError, locate, toml_error};
use crate::optics::{Geometry, GeometryMode, design_frequency_cpr};
use crate::otf::OtfModel;
use crate::pattern::{DmdLayout, Pattern, PatternKind};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `pattern_id` meaning "projector dark" (ambient/albedo-only frame), DESIGN.md §5.
pub const PATTERN_DARK: u16 = 65535;

/// Largest raw mosaic side accepted (a 16k × 16k mosaic is already 512 MB of u16).
const MAX_RAW_SIDE_PX: usize = 16384;
/// Largest DMD side accepted (mirror counts; real DMDs have a few thousand).
const MAX_DMD_SIDE: usize = 16384;
/// 0 K in °C.
const ABSOLUTE_ZERO_C: f64 = -273.15;

/// What a number must satisfy; every bound also requires it to be finite.
#[derive(Debug, Clone, Copy)]
enum Bound {
    /// Any finite number.
    Finite,
    /// `> 0`.
    Positive,
    /// `≥ lo`.
    AtLeast(f64),
    /// `> lo`.
    Above(f64),
    /// `lo ≤ v ≤ hi`.
    Within(f64, f64),
}

fn invalid(key: &str, message: impl Into<String>) -> Result<()> {
    Err(SimError::Invalid { key: key.to_owned(), message: message.into() })
}

/// Check `v` (the value at dotted `key`) against `bound`.
fn check(key: &str, v: f64, bound: Bound) -> Result<()> {
    let (ok, want) = match bound {
        Bound::Finite => (true, "a finite number".to_owned()),
        Bound::Positive => (v > 0.0, "a finite number > 0".to_owned()),
        Bound::AtLeast(lo) => (v >= lo, format!("a finite number ≥ {lo}")),
        Bound::Above(lo) => (v > lo, format!("a finite number > {lo}")),
        Bound::Within(lo, hi) => ((lo..=hi).contains(&v), format!("a finite number in [{lo}, {hi}]")),
    };
    if v.is_finite() && ok { Ok(()) } else { invalid(key, format!("must be {want}, got {v}")) }
}

/// Whole sensor configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Paraxial geometry (Table 2).
    pub optics: OpticsConfig,
    /// Focus model per sub-range.
    pub focus: FocusConfig,
    /// Transfer functions and apertures.
    pub transfer: TransferConfig,
    /// Image sensor and ADC (Table 4, optics.md §4).
    pub sensor: CameraConfig,
    /// Signal levels.
    pub illumination: IlluminationConfig,
    /// Non-idealities, each a switch.
    pub nonideal: NonIdealConfig,
    /// DMD array.
    pub dmd: DmdLayout,
    /// Tunable-lens sub-ranges (Table 3).
    pub subranges: Vec<SubrangeConfig>,
    /// Pattern table; `pattern_id` indexes it.
    pub patterns: Vec<PatternConfig>,
}

/// Table 2 geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OpticsConfig {
    /// Φo.
    pub projection_power_dpt: f64,
    /// |zo|: DMD → projection lens.
    pub dmd_distance_mm: f64,
    /// Φc (E meridian only).
    pub cylinder_power_dpt: f64,
    /// |zc|: DMD → cylinder (used only with `geometry = "paper_literal"`).
    pub cylinder_distance_mm: f64,
    /// t: cylinder → projection lens.
    pub cylinder_to_lens_mm: f64,
    /// DXP: stop diameter, shared by projector and camera.
    pub pupil_diameter_mm: f64,
    /// h0: DMD pixel size used by the paper's eqs. (2)–(5).
    pub dmd_pixel_um: f64,
    /// Working wavelength of the NIR channel.
    pub wavelength_nm: f64,
    /// `paper_literal` or `self_consistent` (see [`GeometryMode`] for the Table 2 inconsistency).
    pub geometry: GeometryMode,
    /// Sensor axis along which the extraordinary (cylinder) meridian lies: `"x"` (columns) or `"y"`.
    pub extraordinary_axis: Axis,
}

impl Default for OpticsConfig {
    fn default() -> Self {
        Self {
            projection_power_dpt: 51.58,
            dmd_distance_mm: 19.75,
            cylinder_power_dpt: 5.9,
            cylinder_distance_mm: 17.7,
            cylinder_to_lens_mm: 0.46,
            pupil_diameter_mm: 6.46,
            dmd_pixel_um: 7.68,
            wavelength_nm: 810.0,
            geometry: GeometryMode::PaperLiteral,
            extraordinary_axis: Axis::X,
        }
    }
}

/// A sensor axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    /// Along the columns (u).
    X,
    /// Along the rows (v).
    Y,
}

/// Where the per-sub-range foci come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FocusPreset {
    /// Table 3 distances as vergences: (1.818, 2.941), (1.0, 2.5), (0.5, 1.429) D.
    Table3,
    /// From the ABCD geometry: `V = V(0) + g·Φ_TL`.
    Paraxial,
    /// `ordinary_focus_dpt` / `extraordinary_focus_dpt` given per sub-range.
    Custom,
}

/// Focus model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FocusConfig {
    /// Preset (default `table3`).
    pub preset: FocusPreset,
    /// Gain g of TL power on vergence (1 with the TL at the stop; ≈1.52 fits Table 3's O foci).
    pub tl_gain: f64,
}

impl Default for FocusConfig {
    fn default() -> Self {
        Self { preset: FocusPreset::Table3, tl_gain: 1.0 }
    }
}

/// Table 3 foci (V_o, V_e) in diopters for near, middle, far.
pub const TABLE3_FOCI_DPT: [(f64, f64); 3] = [(1.818, 2.941), (1.0, 2.5), (0.5, 1.429)];

/// Transfer-function settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransferConfig {
    /// `hopkins` (diffraction) or `geometric` (2·J1(x)/x).
    pub model: OtfModel,
    /// Projector pupil fill σ (fraction of the stop diameter the illumination fills).
    pub projector_pupil_fill: f64,
    /// Apply the DMD mirror aperture transfer.
    pub dmd_mirror_aperture: bool,
    /// Apply the sensor pixel aperture transfer.
    pub pixel_aperture: bool,
    /// Width of the light-sensitive NIR pixel (the 5.5 µm subpixel of the 11 µm cell).
    pub pixel_aperture_um: f64,
}

impl Default for TransferConfig {
    fn default() -> Self {
        Self {
            model: OtfModel::Hopkins,
            projector_pupil_fill: 1.0,
            dmd_mirror_aperture: true,
            pixel_aperture: true,
            pixel_aperture_um: 5.5,
        }
    }
}

/// Image sensor, pinhole model and ADC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Raw mosaic width (2 × NIR width).
    pub raw_width_px: usize,
    /// Raw mosaic height.
    pub raw_height_px: usize,
    /// Raw pixel pitch.
    pub raw_pitch_um: f64,
    /// Pinhole focal length in NIR pixels.
    pub fx_px: f64,
    /// Pinhole focal length in NIR pixels.
    pub fy_px: f64,
    /// Principal point (NIR pixels; pixel centres at u + 0.5).
    pub cx_px: f64,
    /// Principal point (NIR pixels).
    pub cy_px: f64,
    /// ADC bits.
    pub bit_depth: u8,
    /// Black level added before quantisation.
    pub black_level_dn: f64,
    /// Conversion gain.
    pub gain_dn_per_e: f64,
    /// Full-well capacity.
    pub full_well_e: f64,
    /// Read noise (rms).
    pub read_noise_e: f64,
    /// Noise on/off (off: expected signal, still quantised and clipped).
    pub noise_enabled: bool,
    /// Shot noise is drawn exactly (Poisson) below this mean and by the normal approximation above.
    pub poisson_exact_below_e: f64,
    /// Pixel response non-uniformity: rms of a fixed per-pixel gain around 1 (0 disables). A
    /// property of the unit, so it is drawn from `prnu_seed`, not from the simulator's seed:
    /// every simulator of the same config sees the same pixels.
    pub prnu_rms: f64,
    /// Seed of the PRNU map.
    pub prnu_seed: u64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            raw_width_px: 2048,
            raw_height_px: 1088,
            raw_pitch_um: 5.5,
            fx_px: 1762.5,
            fy_px: 1762.5,
            cx_px: 512.0,
            cy_px: 272.0,
            bit_depth: 12,
            black_level_dn: 64.0,
            gain_dn_per_e: 0.4,
            full_well_e: 10_000.0,
            read_noise_e: 10.0,
            noise_enabled: true,
            poisson_exact_below_e: 16.0,
            prnu_rms: 0.0,
            prnu_seed: 1,
        }
    }
}

impl CameraConfig {
    /// NIR (and per-colour) channel width.
    pub fn nir_width_px(&self) -> usize {
        self.raw_width_px / 2
    }
    /// NIR channel height.
    pub fn nir_height_px(&self) -> usize {
        self.raw_height_px / 2
    }
    /// NIR pixel pitch (m).
    pub fn nir_pitch_m(&self) -> f64 {
        2.0 * self.raw_pitch_um * 1e-6
    }
    /// Largest ADC code.
    pub fn max_dn(&self) -> f64 {
        f64::from((1u32 << self.bit_depth) - 1)
    }
}

/// Signal levels (electrons per NIR/colour pixel at the nominal exposure, albedo 1, before
/// vignetting).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IlluminationConfig {
    /// Mean projector signal (mean of the pattern) at `nominal_exposure_us`.
    pub projector_mean_e: f64,
    /// Exposure at which the levels are given.
    pub nominal_exposure_us: f64,
    /// Ambient NIR signal at the nominal exposure (0 disables).
    pub ambient_nir_e: f64,
    /// Visible ambient signal of the R, G, B channels at the nominal exposure.
    pub visible_rgb_e: [f64; 3],
    /// Scale the projector signal by `(reference/z)²`. Off by default: the design operating point
    /// and the shot-noise bounds (optics.md §4) assume the mean is held at 4000 e⁻ (exposure or
    /// source power follows the sub-range); switch it on to study the fall-off.
    pub falloff_enabled: bool,
    /// Distance at which the fall-off factor is 1.
    pub falloff_reference_m: f64,
    /// Co-axial illumination of a Lambertian surface: projector signal × cos(incidence).
    pub lambert_cosine: bool,
    /// Projector illumination at the sensor corner relative to the centre, falling as
    /// `1 − (1 − c)·r²` (r = 1 at the corner) on top of the camera's vignetting (1 = uniform).
    pub projector_corner_relative: f64,
    /// Frame-to-frame jitter of the projector power: rms of a per-frame gain around 1 (0 = none).
    pub projector_jitter_rms: f64,
}

impl Default for IlluminationConfig {
    fn default() -> Self {
        Self {
            projector_mean_e: 4000.0,
            nominal_exposure_us: 2000.0,
            ambient_nir_e: 150.0,
            visible_rgb_e: [2500.0, 3500.0, 2000.0],
            falloff_enabled: false,
            falloff_reference_m: 1.0,
            lambert_cosine: true,
            projector_corner_relative: 1.0,
            projector_jitter_rms: 0.0,
        }
    }
}

/// Non-idealities.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NonIdealConfig {
    /// Model the E meridian's anamorphic angular magnification.
    pub anamorphic_enabled: bool,
    /// The factor; 0 = take it from the ABCD geometry (≈1.117 for the literal Table 2).
    pub anamorphic_factor: f64,
    /// Pre-compensate it in the DMD pattern (E frequency × factor on the DMD).
    pub anamorphic_precompensation: bool,
    /// Focus shift (both meridians, projector and camera) at the sensor corner, ∝ field radius².
    pub field_curvature_dpt_at_corner: f64,
    /// Natural vignetting cos^n of the field angle (0 disables).
    pub vignetting_cos_power: f64,
    /// Extra radial fall-off `1 − k·r²` (r = 1 at the corner) for the lens's mechanical vignetting.
    pub vignetting_extra_at_corner: f64,
    /// Static TL power error (true − commanded).
    pub tl_power_error_dpt: f64,
    /// TL temperature drift.
    pub tl_drift_dpt_per_k: f64,
    /// Lens temperature.
    pub temperature_c: f64,
    /// Temperature at which the drift is zero.
    pub temperature_reference_c: f64,
    /// Time constant of the TL response to a power step (0 = instant).
    pub tl_time_constant_ms: f64,
    /// The lens is reported settled when within this of the target.
    pub tl_settled_tolerance_dpt: f64,
    /// Rotation of the projected pattern about the optical axis relative to the sensor.
    pub pattern_rotation_deg: f64,
    /// Pixels outside the projected DMD field receive no pattern light.
    pub dmd_field_mask: bool,
    /// Blur albedo and depth edges with the camera defocus (layered approximation).
    pub camera_blur_enabled: bool,
}

impl Default for NonIdealConfig {
    fn default() -> Self {
        Self {
            anamorphic_enabled: true,
            anamorphic_factor: 0.0,
            anamorphic_precompensation: true,
            field_curvature_dpt_at_corner: -0.03,
            vignetting_cos_power: 4.0,
            vignetting_extra_at_corner: 0.0,
            tl_power_error_dpt: 0.0,
            tl_drift_dpt_per_k: 0.0,
            temperature_c: 25.0,
            temperature_reference_c: 25.0,
            tl_time_constant_ms: 1.5,
            tl_settled_tolerance_dpt: 0.005,
            pattern_rotation_deg: 0.2,
            dmd_field_mask: true,
            camera_blur_enabled: true,
        }
    }
}

/// One sub-range (TL state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SubrangeConfig {
    /// Name (`near`, `middle`, `far`).
    pub name: String,
    /// Commanded TL power.
    pub tl_power_dpt: f64,
    /// Pattern used in this sub-range (index into `patterns`).
    pub pattern_id: u16,
    /// Exposure.
    pub exposure_us: f64,
    /// Ordinary focus for `preset = "custom"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ordinary_focus_dpt: Option<f64>,
    /// Extraordinary focus for `preset = "custom"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extraordinary_focus_dpt: Option<f64>,
}

/// One pattern-table entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PatternConfig {
    /// Name.
    pub name: String,
    /// Family.
    pub kind: PatternKind,
    /// Fixed projected frequency (both gratings) in cycles/degree; else the design rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frequency_cpd: Option<f64>,
    /// Sub-range whose astigmatic interval sets the frequency via `π·D·ΔA·f = design_x`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub design_subrange: Option<usize>,
    /// Design-rule constant (2.2).
    #[serde(default = "default_design_x")]
    pub design_x: f64,
    /// Modulation per grating.
    #[serde(default = "default_modulation")]
    pub modulation: f64,
    /// Phase steps K.
    #[serde(default = "default_shift_count")]
    pub shift_count: u8,
    /// O cycles over K steps.
    #[serde(default = "one")]
    pub ordinary_shift_cycles: u32,
    /// E cycles over K steps.
    #[serde(default = "two")]
    pub extraordinary_shift_cycles: u32,
    /// Highest odd harmonic kept for bars/checkerboards.
    #[serde(default = "default_harmonic")]
    pub max_harmonic: u32,
}

fn default_design_x() -> f64 {
    2.2
}
fn default_modulation() -> f64 {
    0.5
}
fn default_shift_count() -> u8 {
    5
}
fn one() -> u32 {
    1
}
fn two() -> u32 {
    2
}
fn default_harmonic() -> u32 {
    21
}

impl SensorConfig {
    /// The paper defaults with the three Table 3 sub-ranges and the default pattern table:
    /// 0–2 design-rule crossed sines for near/middle/far, 3 the paper's 20 c/deg (sine,
    /// stress case), 4 the 20 c/deg crossed bars, 5 a middle-range checkerboard, 6 the tri-bar
    /// target (DMD only).
    pub fn paper_default() -> Self {
        let sub = |name: &str, tl: f64, pid: u16| SubrangeConfig {
            name: name.into(),
            tl_power_dpt: tl,
            pattern_id: pid,
            exposure_us: 2000.0,
            ordinary_focus_dpt: None,
            extraordinary_focus_dpt: None,
        };
        let pat = |name: &str, kind, cpd: Option<f64>, sub: Option<usize>| PatternConfig {
            name: name.into(),
            kind,
            frequency_cpd: cpd,
            design_subrange: sub,
            design_x: 2.2,
            modulation: 0.5,
            shift_count: 5,
            ordinary_shift_cycles: 1,
            extraordinary_shift_cycles: 2,
            max_harmonic: 21,
        };
        let mut checker = pat("checkerboard_middle", PatternKind::Checkerboard, None, Some(1));
        checker.modulation = 1.0;
        checker.max_harmonic = 9;
        Self {
            subranges: vec![sub("near", 0.5, 0), sub("middle", 0.0, 1), sub("far", -0.35, 2)],
            patterns: vec![
                pat("sine_near", PatternKind::CrossedSine, None, Some(0)),
                pat("sine_middle", PatternKind::CrossedSine, None, Some(1)),
                pat("sine_far", PatternKind::CrossedSine, None, Some(2)),
                pat("paper_20cpd_sine", PatternKind::CrossedSine, Some(20.0), None),
                pat("paper_20cpd_bars", PatternKind::CrossedBars, Some(20.0), None),
                checker,
                pat("tribar", PatternKind::TriBar, Some(2.0), None),
            ],
            ..Self::default()
        }
    }

    /// Parse TOML text (`path` only names the source in errors). Missing keys take the paper
    /// defaults; a file with no `[[subranges]]`/`[[patterns]]` gets the default tables. Every
    /// error, from the parser or from [`Self::validate`], is a [`SimError::Toml`] naming the file,
    /// the line and column, and the dotted key.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let mut cfg: Self = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let defaults = Self::paper_default();
        if cfg.subranges.is_empty() {
            cfg.subranges = defaults.subranges;
        }
        if cfg.patterns.is_empty() {
            cfg.patterns = defaults.patterns;
        }
        cfg.validate().map_err(|e| locate(e, path, text))?;
        Ok(cfg)
    }

    /// Read and validate a sensor TOML file.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }

    /// Range checks: every number finite and physically sensible, and the tables consistent.
    /// The error ([`SimError::Invalid`]) names the dotted key, e.g. `subranges[1].exposure_us`.
    pub fn validate(&self) -> Result<()> {
        self.check_fields()?;
        self.check_relations()
    }

    /// Each number on its own (so a bad value is reported at its own key, before any relation
    /// that involves it).
    fn check_fields(&self) -> Result<()> {
        use Bound::{Above, AtLeast, Finite, Positive, Within};
        let o = &self.optics;
        check("optics.projection_power_dpt", o.projection_power_dpt, Positive)?;
        check("optics.dmd_distance_mm", o.dmd_distance_mm, Positive)?;
        check("optics.cylinder_power_dpt", o.cylinder_power_dpt, Finite)?;
        check("optics.cylinder_distance_mm", o.cylinder_distance_mm, Positive)?;
        check("optics.cylinder_to_lens_mm", o.cylinder_to_lens_mm, AtLeast(0.0))?;
        check("optics.pupil_diameter_mm", o.pupil_diameter_mm, Positive)?;
        check("optics.dmd_pixel_um", o.dmd_pixel_um, Positive)?;
        // UV to short-wave IR: wide enough for any lens, narrow enough to catch µm or m.
        check("optics.wavelength_nm", o.wavelength_nm, Within(200.0, 2000.0))?;
        check("focus.tl_gain", self.focus.tl_gain, Positive)?;
        let t = &self.transfer;
        check("transfer.projector_pupil_fill", t.projector_pupil_fill, Within(0.05, 1.0))?;
        check("transfer.pixel_aperture_um", t.pixel_aperture_um, Positive)?;

        let s = &self.sensor;
        for (key, v) in [("sensor.raw_width_px", s.raw_width_px), ("sensor.raw_height_px", s.raw_height_px)] {
            if v == 0 || !v.is_multiple_of(2) || v > MAX_RAW_SIDE_PX {
                return invalid(key, format!("must be even and in 2..={MAX_RAW_SIDE_PX}, got {v}"));
            }
        }
        if !(1..=16).contains(&s.bit_depth) {
            return invalid("sensor.bit_depth", format!("must be 1..=16, got {}", s.bit_depth));
        }
        check("sensor.raw_pitch_um", s.raw_pitch_um, Positive)?;
        check("sensor.fx_px", s.fx_px, Positive)?;
        check("sensor.fy_px", s.fy_px, Positive)?;
        check("sensor.cx_px", s.cx_px, Finite)?;
        check("sensor.cy_px", s.cy_px, Finite)?;
        check("sensor.black_level_dn", s.black_level_dn, AtLeast(0.0))?;
        check("sensor.gain_dn_per_e", s.gain_dn_per_e, Positive)?;
        check("sensor.full_well_e", s.full_well_e, Positive)?;
        check("sensor.read_noise_e", s.read_noise_e, AtLeast(0.0))?;
        check("sensor.poisson_exact_below_e", s.poisson_exact_below_e, AtLeast(0.0))?;
        // a gain that goes negative at 5σ is no longer a pixel response
        check("sensor.prnu_rms", s.prnu_rms, Within(0.0, 0.2))?;

        let il = &self.illumination;
        check("illumination.projector_mean_e", il.projector_mean_e, AtLeast(0.0))?;
        check("illumination.nominal_exposure_us", il.nominal_exposure_us, Positive)?;
        check("illumination.ambient_nir_e", il.ambient_nir_e, AtLeast(0.0))?;
        for (i, v) in il.visible_rgb_e.iter().enumerate() {
            check(&format!("illumination.visible_rgb_e[{i}]"), *v, AtLeast(0.0))?;
        }
        check("illumination.falloff_reference_m", il.falloff_reference_m, Positive)?;
        check("illumination.projector_corner_relative", il.projector_corner_relative, Within(0.0, 1.0))?;
        check("illumination.projector_jitter_rms", il.projector_jitter_rms, Within(0.0, 0.2))?;

        let ni = &self.nonideal;
        check("nonideal.anamorphic_factor", ni.anamorphic_factor, AtLeast(0.0))?;
        check("nonideal.field_curvature_dpt_at_corner", ni.field_curvature_dpt_at_corner, Finite)?;
        check("nonideal.vignetting_cos_power", ni.vignetting_cos_power, AtLeast(0.0))?;
        check("nonideal.vignetting_extra_at_corner", ni.vignetting_extra_at_corner, Within(0.0, 1.0))?;
        check("nonideal.tl_power_error_dpt", ni.tl_power_error_dpt, Finite)?;
        check("nonideal.tl_drift_dpt_per_k", ni.tl_drift_dpt_per_k, Finite)?;
        check("nonideal.temperature_c", ni.temperature_c, Above(ABSOLUTE_ZERO_C))?;
        check("nonideal.temperature_reference_c", ni.temperature_reference_c, Above(ABSOLUTE_ZERO_C))?;
        check("nonideal.tl_time_constant_ms", ni.tl_time_constant_ms, AtLeast(0.0))?;
        check("nonideal.tl_settled_tolerance_dpt", ni.tl_settled_tolerance_dpt, Positive)?;
        check("nonideal.pattern_rotation_deg", ni.pattern_rotation_deg, Within(-180.0, 180.0))?;

        let d = &self.dmd;
        for (key, v) in [("dmd.columns", d.columns), ("dmd.rows", d.rows)] {
            if v == 0 || v > MAX_DMD_SIDE {
                return invalid(key, format!("must be in 1..={MAX_DMD_SIDE}, got {v}"));
            }
        }
        check("dmd.column_spacing_um", d.column_spacing_um, Positive)?;
        check("dmd.row_spacing_um", d.row_spacing_um, Positive)?;
        check("dmd.mirror_um", d.mirror_um, Positive)?;

        if self.subranges.is_empty() || self.subranges.len() > 255 {
            return invalid("subranges", format!("need 1..=255 [[subranges]], got {}", self.subranges.len()));
        }
        for (i, sr) in self.subranges.iter().enumerate() {
            check(&format!("subranges[{i}].tl_power_dpt"), sr.tl_power_dpt, Finite)?;
            check(&format!("subranges[{i}].exposure_us"), sr.exposure_us, Positive)?;
            for (name, v) in [
                ("ordinary_focus_dpt", sr.ordinary_focus_dpt),
                ("extraordinary_focus_dpt", sr.extraordinary_focus_dpt),
            ] {
                let Some(v) = v else { continue };
                let key = format!("subranges[{i}].{name}");
                check(&key, v, Finite)?;
                if self.focus.preset != FocusPreset::Custom {
                    return invalid(
                        &key,
                        "is used only with focus.preset = \"custom\"; remove it or set the preset",
                    );
                }
            }
        }
        for (i, p) in self.patterns.iter().enumerate() {
            if let Some(cpd) = p.frequency_cpd {
                check(&format!("patterns[{i}].frequency_cpd"), cpd, Positive)?;
            }
            check(&format!("patterns[{i}].design_x"), p.design_x, Positive)?;
            check(&format!("patterns[{i}].modulation"), p.modulation, Within(0.0, 1.0))?;
            if p.shift_count == 0 {
                return invalid(&format!("patterns[{i}].shift_count"), "must be ≥ 1");
            }
        }
        Ok(())
    }

    /// Relations between keys and the quantities derived from them (foci, frequencies).
    fn check_relations(&self) -> Result<()> {
        let s = &self.sensor;
        let (o, t) = (&self.optics, &self.transfer);
        if o.geometry == GeometryMode::SelfConsistent && o.cylinder_to_lens_mm >= o.dmd_distance_mm {
            return invalid(
                "optics.cylinder_to_lens_mm",
                format!(
                    "must be < optics.dmd_distance_mm = {} with geometry = \"self_consistent\" (the cylinder sits at |zo| − t)",
                    o.dmd_distance_mm
                ),
            );
        }
        let nir_pitch_um = 2.0 * s.raw_pitch_um;
        if t.pixel_aperture_um > nir_pitch_um {
            return invalid(
                "transfer.pixel_aperture_um",
                format!("must be ≤ the NIR pixel pitch 2·sensor.raw_pitch_um = {nir_pitch_um} µm"),
            );
        }
        for (key, v, side) in
            [("sensor.cx_px", s.cx_px, s.nir_width_px()), ("sensor.cy_px", s.cy_px, s.nir_height_px())]
        {
            if !(0.0..=side as f64).contains(&v) {
                return invalid(key, format!("must lie on the {side}-pixel NIR image (0..={side}), got {v}"));
            }
        }
        if s.black_level_dn >= s.max_dn() {
            return invalid(
                "sensor.black_level_dn",
                format!("must be below the largest code {} of a {}-bit ADC", s.max_dn(), s.bit_depth),
            );
        }
        if self.nonideal.anamorphic_enabled {
            let a = self.anamorphic_factor();
            if !(a.is_finite() && a > 0.0) {
                return invalid(
                    "nonideal.anamorphic_factor",
                    format!("the geometry in [optics] gives a factor of {a}; set one > 0 or fix [optics]"),
                );
            }
        }
        for (i, sr) in self.subranges.iter().enumerate() {
            if usize::from(sr.pattern_id) >= self.patterns.len() {
                return invalid(
                    &format!("subranges[{i}].pattern_id"),
                    format!("is {} but there are {} patterns", sr.pattern_id, self.patterns.len()),
                );
            }
            let (vo, ve) = self.nominal_foci_dpt(i).map_err(|e| match e {
                SimError::Config(message) => SimError::Invalid { key: format!("subranges[{i}]"), message },
                other => other,
            })?;
            if !(vo.is_finite() && ve.is_finite()) {
                return invalid(
                    &format!("subranges[{i}].tl_power_dpt"),
                    format!("gives foci (V_o, V_e) = ({vo}, {ve}) D from [optics] and [focus]: not finite"),
                );
            }
        }
        for (i, p) in self.patterns.iter().enumerate() {
            match (p.frequency_cpd, p.design_subrange) {
                (Some(_), Some(_)) => {
                    return invalid(
                        &format!("patterns[{i}].design_subrange"),
                        "give frequency_cpd or design_subrange, not both",
                    );
                }
                (None, None) => {
                    return invalid(&format!("patterns[{i}]"), "needs frequency_cpd or design_subrange");
                }
                (None, Some(sub)) if sub >= self.subranges.len() => {
                    return invalid(
                        &format!("patterns[{i}].design_subrange"),
                        format!("is {sub} but there are {} sub-ranges", self.subranges.len()),
                    );
                }
                _ => {}
            }
            let cpr = self.pattern(i as u16)?.o_cpr;
            if !(cpr.is_finite() && cpr > 0.0) {
                return invalid(
                    &format!("patterns[{i}].design_subrange"),
                    format!("the sub-range's astigmatic interval gives a frequency of {cpr} cycles/rad"),
                );
            }
        }
        Ok(())
    }

    /// Paraxial geometry in SI units.
    pub fn geometry(&self) -> Geometry {
        let o = &self.optics;
        Geometry::new(
            o.projection_power_dpt,
            o.dmd_distance_mm * 1e-3,
            o.cylinder_power_dpt,
            o.cylinder_distance_mm * 1e-3,
            o.cylinder_to_lens_mm * 1e-3,
            o.pupil_diameter_mm * 1e-3,
            o.dmd_pixel_um * 1e-6,
            o.geometry,
        )
    }

    /// Pupil diameter (m).
    pub fn pupil_diameter_m(&self) -> f64 {
        self.optics.pupil_diameter_mm * 1e-3
    }

    /// Wavelength (m).
    pub fn wavelength_m(&self) -> f64 {
        self.optics.wavelength_nm * 1e-9
    }

    /// Anamorphic factor actually applied (1 when disabled).
    pub fn anamorphic_factor(&self) -> f64 {
        if !self.nonideal.anamorphic_enabled {
            1.0
        } else if self.nonideal.anamorphic_factor > 0.0 {
            self.nonideal.anamorphic_factor
        } else {
            self.geometry().anamorphic_factor()
        }
    }

    /// Nominal (V_o, V_e) of sub-range `index` at its commanded TL power (D).
    pub fn nominal_foci_dpt(&self, index: usize) -> Result<(f64, f64)> {
        let sr =
            self.subranges.get(index).ok_or_else(|| SimError::Request(format!("no sub-range {index}")))?;
        match self.focus.preset {
            FocusPreset::Table3 => TABLE3_FOCI_DPT.get(index).copied().ok_or_else(|| {
                SimError::Config(format!("focus.preset = \"table3\" defines 3 sub-ranges, not {}", index + 1))
            }),
            FocusPreset::Paraxial => {
                let (vo, ve) = self.geometry().foci_dpt(0.0);
                let g = self.focus.tl_gain;
                Ok((vo + g * sr.tl_power_dpt, ve + g * sr.tl_power_dpt))
            }
            FocusPreset::Custom => match (sr.ordinary_focus_dpt, sr.extraordinary_focus_dpt) {
                (Some(o), Some(e)) => Ok((o, e)),
                _ => Err(SimError::Config(format!(
                    "focus.preset = \"custom\" needs subranges[{index}].ordinary_focus_dpt and extraordinary_focus_dpt"
                ))),
            },
        }
    }

    /// Resolve pattern `id` into frequencies (cycles/rad, projected).
    pub fn pattern(&self, id: u16) -> Result<Pattern> {
        let p = self
            .patterns
            .get(usize::from(id))
            .ok_or_else(|| SimError::Request(format!("no pattern {id}")))?;
        let cpr = match (p.frequency_cpd, p.design_subrange) {
            (Some(cpd), _) if cpd.is_finite() && cpd > 0.0 => cpd * 180.0 / std::f64::consts::PI,
            (None, Some(sub)) => {
                let (vo, ve) = self.nominal_foci_dpt(sub)?;
                design_frequency_cpr(self.pupil_diameter_m(), ve - vo, p.design_x)
            }
            _ => {
                return Err(SimError::Config(format!(
                    "patterns[{id}] needs frequency_cpd > 0 or design_subrange"
                )));
            }
        };
        Ok(Pattern {
            kind: p.kind,
            o_cpr: cpr,
            e_cpr: cpr,
            modulation: p.modulation,
            shift_count: p.shift_count,
            o_shift_cycles: p.ordinary_shift_cycles,
            e_shift_cycles: p.extraordinary_shift_cycles,
            max_harmonic: p.max_harmonic,
            phase0_rad: [0.0, 0.0],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_validates_and_checked_in_file_parses() {
        SensorConfig::paper_default().validate().expect("defaults are valid");
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/sensor.toml");
        let cfg = SensorConfig::from_toml_file(&path).expect("config/sensor.toml parses");
        assert_eq!(cfg.subranges.len(), 3);
        assert_eq!(cfg.nominal_foci_dpt(1).expect("middle"), (1.0, 2.5));
        // The checked-in file states the same values as the compiled-in defaults.
        assert_eq!(cfg, SensorConfig::paper_default());
    }

    #[test]
    fn unknown_key_names_line_and_field() {
        let text = "[optics]\npupil_diameter_mm = 6.46\npupil_diam_mm = 3\n";
        let err = SensorConfig::from_toml_str(text, Path::new("s.toml")).expect_err("typo");
        let msg = err.to_string();
        assert!(msg.contains("s.toml:3:"), "{msg}");
        assert!(msg.contains("pupil_diam_mm"), "{msg}");
    }

    /// The located error of loading `text` as `s.toml`: (line, key, message).
    fn refused(text: &str) -> (usize, String, String) {
        match SensorConfig::from_toml_str(text, Path::new("s.toml")) {
            Err(SimError::Toml { location, message }) => {
                assert_eq!(location.path, Path::new("s.toml"));
                (location.line, location.field, message)
            }
            Err(other) => panic!("expected a located error, got {other}"),
            Ok(_) => panic!("accepted:\n{text}"),
        }
    }

    // Issue 14, finding 5: these rendered all-zero frames with exit 0.
    #[test]
    fn issue14_nan_full_well_is_refused_at_its_line() {
        let (line, key, message) = refused("[sensor]\nbit_depth = 12\nfull_well_e = nan\n");
        assert_eq!((line, key.as_str()), (3, "sensor.full_well_e"));
        assert!(message.contains("finite") && message.contains("NaN"), "{message}");
    }

    #[test]
    fn issue14_nan_gain_is_refused_at_its_line() {
        let (line, key, message) = refused("# gain\n[sensor]\ngain_dn_per_e = nan\n");
        assert_eq!((line, key.as_str()), (3, "sensor.gain_dn_per_e"));
        assert!(message.contains("> 0"), "{message}");
    }

    #[test]
    fn issue14_infinite_projector_mean_is_refused_at_its_line() {
        let (line, key, message) = refused("[illumination]\nprojector_mean_e = inf\n");
        assert_eq!((line, key.as_str()), (2, "illumination.projector_mean_e"));
        assert!(message.contains("inf"), "{message}");
    }

    // Issue 14, finding 5: range errors named the key but not the file and line.
    #[test]
    fn issue14_range_errors_name_file_line_and_key() {
        let text = "[[subranges]]\nname = \"near\"\ntl_power_dpt = 0.5\npattern_id = 0\nexposure_us = 2000.0\n\n\
                    [[subranges]]\nname = \"middle\"\ntl_power_dpt = 0.0\npattern_id = 1\nexposure_us = 0.0\n";
        let err = SensorConfig::from_toml_str(text, Path::new("cfg/sensor.toml")).expect_err("exposure 0");
        let shown = err.to_string();
        assert!(
            shown.starts_with("cfg/sensor.toml:11:15: field `subranges[1].exposure_us`: must be"),
            "{shown}"
        );
        // A relation between keys is reported at the key that breaks it.
        let (line, key, message) =
            refused("[[subranges]]\nname = \"a\"\ntl_power_dpt = 0.0\npattern_id = 9\nexposure_us = 1.0\n");
        assert_eq!((line, key.as_str()), (4, "subranges[0].pattern_id"), "{message}");
        // A key left to its default stands at its table: four sub-ranges for the 3-entry Table 3.
        let four =
            "[[subranges]]\nname = \"a\"\ntl_power_dpt = 0.0\npattern_id = 0\nexposure_us = 1.0\n".repeat(4);
        let (line, key, message) = refused(&four);
        assert_eq!(key, "subranges[3]", "{message}");
        assert_eq!(line, 16, "{message}");
        // Parse errors carry the dotted key too.
        let (line, key, _) = refused("[sensor]\nraw_width_px = -2\n");
        assert_eq!((line, key.as_str()), (2, "sensor.raw_width_px"));
    }

    #[test]
    fn validate_names_the_key_without_a_file() {
        let mut cfg = SensorConfig::paper_default();
        cfg.sensor.full_well_e = f64::NAN;
        let err = cfg.validate().expect_err("nan");
        assert!(matches!(&err, SimError::Invalid { key, .. } if key == "sensor.full_well_e"), "{err}");
        cfg.sensor.full_well_e = 1e4;
        cfg.patterns[3].design_subrange = Some(0);
        let err = cfg.validate().expect_err("both frequency and design rule");
        assert!(err.to_string().contains("patterns[3].design_subrange"), "{err}");
    }

    #[test]
    fn design_rule_pattern_period() {
        let cfg = SensorConfig::paper_default();
        // Middle: ΔA = 1.5 D → f = 2.2/(π·6.46e-3·1.5) = 72.27 c/rad.
        let p = cfg.pattern(1).expect("pattern 1");
        let expect = 2.2 / (std::f64::consts::PI * 6.46e-3 * 1.5);
        assert!((p.o_cpr - expect).abs() < 1e-9);
        assert!(cfg.pattern(3).expect("20 cpd").o_cpr > 1145.0);
    }
}
