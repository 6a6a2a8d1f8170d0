//! Image formation: one raw RGB-NIR mosaic frame per call.
//!
//! Per NIR pixel (u, v) with depth z (vergence V = 1/z) and camera focus V_o:
//!
//! ```text
//! N = k_exp·vig·[ P̄·mask·fall(z)·B{ρ·cosi}·(1 + Σ_k a_k·T_k(V − δ(r) − V_o)·cos φ_k(u,v)) + A·B{ρ} ]
//! T_k(w) = H_proj(f_E,k; σD, w − ΔA)·H_proj(f_O,k; σD, w)·H_cam(|f_k|; D, w)·M_dmd(f_k)·M_pix(f_k)
//! R,G,B = k_exp·vig·E_c·B{ρ_c}
//! ```
//! with ρ the NIR/visible albedo, B{·} the layered camera defocus blur (blur.rs), P̄ the mean
//! projector signal, A the ambient NIR, δ(r) the field-curvature focus shift, ΔA = V_e − V_o, and
//! `cos φ_k` the analytic grating evaluated at the pixel centre — so frequencies above the NIR
//! Nyquist (15.4 c/deg) alias exactly as they would on the device. The projector OTF is exactly
//! separable for gratings along a meridian (optics.md §1.5); for components with both E and O
//! frequency (checkerboard harmonics, a rotated pattern) the product of the two meridian OTFs is
//! an approximation. The camera term is exact (no astigmatism in the imaging path).
//!
//! Not modelled: DMD pixelation/PWM of grey levels (only the mirror aperture transfer), the
//! field dependence of the angular frequency per pixel (paraxial θ = x/f), camera blur of the
//! *pattern* across depth edges (each pixel's pattern uses its own depth), the 0.25-px offset of
//! the R/G/B/NIR subpixels within the 2×2 cell (all channels are rendered at the NIR pixel centre,
//! as the co-registration of the contract assumes), and lens aberrations beyond field curvature.
//!
//! Speed: the scene ray cast, the camera blur and all per-pixel constants are cached (per
//! sub-range) while the scene is static; a frame then costs a transfer-table lerp, two cos-tables
//! products per grating, and four noise draws per mosaic cell. With
//! [`Simulator::set_noiseless_cache_mib`] the noiseless projector term of each frame state
//! (sub-range, pattern, shift, foci) is kept as well, so a repeated state costs only the noise:
//! the frame is the same, bit for bit, as one rendered without the cache.

use crate::blur::layered_defocus_blur;
use crate::config::{Axis, PATTERN_DARK, SensorConfig};
use crate::error::{Result, SimError};
use crate::noise::{Adc, NoiseStream};
use crate::otf::{OtfModel, OtfTable};
use crate::pattern::Pattern;
use crate::scene::{Scene, SceneSample};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f64::consts::TAU;
use std::sync::Arc;

/// Mosaic layout string of the contract (R G / B N).
pub const MOSAIC: &str = "RGBN";

/// What to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRequest {
    /// Sub-range (TL state) index.
    pub subrange_index: usize,
    /// Pattern id, or [`PATTERN_DARK`].
    pub pattern_id: u16,
    /// Phase-shift step.
    pub pattern_shift: u8,
    /// Mid-exposure time (s).
    pub time_s: f64,
    /// Exposure override; `None` = the sub-range's `exposure_us`.
    pub exposure_us: Option<f64>,
    /// Tunable-lens power during the exposure as an external lens model reports it (the
    /// lens_controller node); `None` = the simulator's own first-order lens. The sensor's
    /// non-idealities (power error, temperature drift) still apply on top of it.
    pub lens_power_dpt: Option<f64>,
}

/// The true state a frame was taken under (ground truth, not all of it observable).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameState {
    /// Frame counter of this simulator (+1 per render).
    pub sequence: u64,
    /// Sub-range index.
    pub subrange_index: usize,
    /// Pattern id (65535 = dark).
    pub pattern_id: u16,
    /// Phase-shift step.
    pub pattern_shift: u8,
    /// Mid-exposure time (s).
    pub time_s: f64,
    /// Exposure (µs).
    pub exposure_us: f64,
    /// Commanded TL power (D).
    pub commanded_lens_power_dpt: f64,
    /// TL power the lens driver reports (commanded + settling dynamics) (D).
    pub lens_power_dpt: f64,
    /// Actual TL power including static error and temperature drift (D).
    pub true_lens_power_dpt: f64,
    /// Whether the lens was within tolerance of its target.
    pub lens_settled: bool,
    /// True ordinary (and camera) focus on axis (D).
    pub ordinary_focus_dpt: f64,
    /// True extraordinary focus on axis (D).
    pub extraordinary_focus_dpt: f64,
    /// Lens temperature (°C).
    pub temperature_c: f64,
}

/// One rendered raw frame with its ground truth.
#[derive(Debug, Clone)]
pub struct RenderedFrame {
    /// Raw mosaic, row-major `width × height`, low `bit_depth` bits significant.
    pub raw_mosaic: Vec<u16>,
    /// Raw width (2048).
    pub width: usize,
    /// Raw height (1088).
    pub height: usize,
    /// ADC bits (12).
    pub bit_depth: u8,
    /// Mosaic layout (`"RGBN"`).
    pub mosaic: &'static str,
    /// Reported TL power (D), as `RawFrame.lens_power_dpt`.
    pub lens_power_dpt: f64,
    /// As `RawFrame.lens_settled`.
    pub lens_settled: bool,
    /// Exposure (µs).
    pub exposure_us: f64,
    /// Truth depth along the axis (m), NIR resolution, NaN = no surface. Shared between frames
    /// of a static scene.
    pub truth_depth_m: Arc<[f32]>,
    /// NIR width of the truth map (1024).
    pub truth_width: usize,
    /// NIR height of the truth map (544).
    pub truth_height: usize,
    /// The true state.
    pub state: FrameState,
}

/// Extract one channel (`0` = R, `1` = G, `2` = B, `3` = NIR) of an RGBN mosaic at channel
/// resolution: channel `c` of cell (u, v) sits at raw row `2v + c/2`, column `2u + c%2`.
pub fn mosaic_channel(raw: &[u16], width: usize, height: usize, channel: usize) -> Vec<u16> {
    assert_eq!(raw.len(), width * height, "raw size");
    assert!(channel < 4, "channel 0..4");
    let (dy, dx) = (channel / 2, channel % 2);
    let mut out = Vec::with_capacity(width * height / 4);
    for v in 0..height / 2 {
        let row = &raw[(2 * v + dy) * width..(2 * v + dy + 1) * width];
        out.extend(row.iter().skip(dx).step_by(2));
    }
    out
}

/// Interleave four channel planes (R, G, B, NIR; each `width/2 × height/2`) into an RGBN mosaic.
pub fn mosaic_from_channels(planes: [&[u16]; 4], width: usize, height: usize) -> Vec<u16> {
    let (cw, ch) = (width / 2, height / 2);
    for p in planes {
        assert_eq!(p.len(), cw * ch, "plane size");
    }
    let mut raw = vec![0u16; width * height];
    for v in 0..ch {
        for u in 0..cw {
            for (c, p) in planes.iter().enumerate() {
                raw[(2 * v + c / 2) * width + 2 * u + c % 2] = p[v * cw + u];
            }
        }
    }
    raw
}

/// Per-pixel constants of one sub-range for a given scene state.
struct SubrangeCache {
    /// V − δ(r) (D); 0 where no surface.
    w0: Vec<f32>,
    /// Projector term without P̄ and exposure: vig·mask·fall·B{ρ cosi}.
    proj: Vec<f32>,
    /// Ambient term without A and exposure: vig·B{ρ}.
    amb: Vec<f32>,
    /// Visible terms without exposure: vig·E_c·B{ρ_c}, interleaved RGB.
    rgb: Vec<[f32; 3]>,
    /// Per-pixel signed grating amplitudes `proj·T_k(w)` for the last (pattern, V_o, V_e) used
    /// in this sub-range, pixel-major `[i·n + k]`. Rebuilt only when the key changes (a settled
    /// lens and a static scene hit it every frame; phase shifts do not change it).
    amp: Option<AmpCache>,
}

struct AmpCache {
    key: (u16, u64, u64),
    n_comp: usize,
    amp: Vec<f32>,
}

struct SceneCache {
    time_s: f64,
    sample: SceneSample,
    truth: Arc<[f32]>,
    subranges: Vec<Option<SubrangeCache>>,
    /// Noiseless NIR projector terms of the frame states rendered so far (static scenes only).
    noiseless: Vec<NoiselessFrame>,
}

/// What fixes a frame's noiseless NIR projector term in a static scene (the projector's power
/// and the exposure scale it afterwards, per frame).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct NoiselessKey {
    subrange: usize,
    pattern_id: u16,
    shift: u8,
    vo_bits: u64,
    ve_bits: u64,
}

/// One frame state's `proj·(1 + Σ a_k·T_k·cos φ_k)` per NIR pixel, row-major.
struct NoiselessFrame {
    key: NoiselessKey,
    projected: Vec<f32>,
    last_use: u64,
}

/// Use of the noiseless-frame cache since the simulator was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoiselessCacheStats {
    /// Frames whose noiseless projector term came from the cache.
    pub hits: u64,
    /// Patterned frames that computed it (and stored it, if it fit).
    pub misses: u64,
    /// Frame states held now.
    pub entries: usize,
    /// Bytes held now.
    pub bytes: usize,
    /// Frame states dropped to make room (least recently used first).
    pub evictions: u64,
}

/// Per-pixel optics that never change (field radius, vignetting, DMD field).
struct PixelGeometry {
    /// Field-curvature focus shift δ(r) per pixel (D).
    field_shift_dpt: Vec<f32>,
    /// Vignetting × pixel response (PRNU) per pixel: every channel's signal.
    vignetting: Vec<f32>,
    /// Projector illumination relative to the centre inside the projected DMD field, 0 outside.
    dmd_mask: Vec<f32>,
    /// x − cx of each column centre (NIR px).
    x_px: Vec<f64>,
    /// y − cy of each row centre (NIR px).
    y_px: Vec<f64>,
}

/// One Fourier component as the sensor sees it.
#[derive(Clone)]
struct SensorComponent {
    kx_cpp: f64,
    ky_cpp: f64,
    /// Aperture transfers (DMD mirror × pixel) × amplitude sign-free factor.
    aperture: f64,
    proj_e: Arc<OtfTable>,
    proj_o: Arc<OtfTable>,
    cam: Arc<OtfTable>,
}

struct PreparedPattern {
    pattern: Pattern,
    comps: Vec<SensorComponent>,
}

struct LensSim {
    subrange: Option<usize>,
    target_dpt: f64,
    start_dpt: f64,
    command_time_s: f64,
    last_render_time_s: Option<f64>,
}

/// Domain of the per-frame transfer tables in w = V − δ − V_o (D).
const W_MIN_DPT: f64 = -4.0;
const W_MAX_DPT: f64 = 10.5;
const W_STEP_DPT: f64 = 0.002;

/// The simulated sensor.
pub struct Simulator {
    cfg: SensorConfig,
    scene: Scene,
    seed: u64,
    width: usize,
    height: usize,
    geometry: PixelGeometry,
    /// `None` until first use, and for non-periodic patterns.
    patterns: Vec<Option<PreparedPattern>>,
    prepared: Vec<bool>,
    otf_cache: HashMap<(u64, u64), Arc<OtfTable>>,
    cache: Option<SceneCache>,
    lens: LensSim,
    sequence: u64,
    adc: Adc,
    // Reused per-frame buffers (no per-pixel or per-row allocation).
    /// Transfer tables, component-major: `tables[k·n_w + j]`.
    tables: Vec<f32>,
    /// (cos, sin) of the x phase, pixel-major: `cos_x[u·n + k]`.
    cos_x: Vec<[f32; 2]>,
    /// (cos, sin) of the y phase incl. the component phase: `cos_y[v·n + k]`.
    cos_y: Vec<[f32; 2]>,
    rows: RowBuffers,
    /// Bytes the noiseless-frame cache may hold (0 = off).
    noiseless_limit_bytes: usize,
    noiseless_stats: NoiselessCacheStats,
}

/// Inputs of one NIR row of the pixel loop.
struct RowInputs<'a> {
    proj: &'a [f32],
    amb: &'a [f32],
    rgb: &'a [[f32; 3]],
    /// Per-pixel amplitudes, `n` per pixel.
    amp: &'a [f32],
    /// Per-column (cos, sin), `n` per column.
    cos_x: &'a [[f32; 2]],
    /// This row's (cos, sin), `n`.
    cos_y: &'a [[f32; 2]],
    proj_scale: f32,
    amb_scale: f32,
    k_exp: f32,
}

impl RowInputs<'_> {
    /// The row's projector term `proj + Σ_k a_k·cos φ_k` (before P̄ and exposure), `N ≥ 1`
    /// components.
    fn projected<const N: usize>(&self, out: &mut [f32]) {
        let (amp, _) = self.amp.as_chunks::<N>();
        let (cos_x, _) = self.cos_x.as_chunks::<N>();
        let cy: [[f32; 2]; N] = std::array::from_fn(|k| self.cos_y[k]);
        let amp_iter = amp.iter().chain(std::iter::repeat(&[0.0; N]));
        for (((o, &proj), a), cx) in out.iter_mut().zip(self.proj).zip(amp_iter).zip(cos_x) {
            let mut modulation = 0.0f32;
            for k in 0..N {
                modulation += a[k] * (cx[k][0] * cy[k][0] - cx[k][1] * cy[k][1]);
            }
            *o = proj + modulation;
        }
    }

    /// Any component count (bars, checkerboards).
    fn projected_dyn(&self, n: usize, out: &mut [f32]) {
        for (u, (o, &proj)) in out.iter_mut().zip(self.proj).enumerate() {
            let a = &self.amp[u * n..(u + 1) * n];
            let cx = &self.cos_x[u * n..(u + 1) * n];
            let modulation: f32 = a
                .iter()
                .zip(cx)
                .zip(self.cos_y)
                .map(|((&ak, &[cxu, sxu]), &[cyv, syv])| ak * (cxu * cyv - sxu * syv))
                .sum();
            *o = proj + modulation;
        }
    }

    /// Mean signals (e⁻) of the row into the two mosaic rows (R G … / B N …) from its projector
    /// term (`proj` itself for a dark frame or a pattern without components).
    fn shade(&self, projected: &[f32], top: &mut [f32], bottom: &mut [f32]) {
        let (top, _) = top.as_chunks_mut::<2>();
        let (bottom, _) = bottom.as_chunks_mut::<2>();
        let pixels = projected.iter().zip(self.amb).zip(self.rgb);
        for (((&p, &amb), rgb), (t, b)) in pixels.zip(top.iter_mut().zip(bottom.iter_mut())) {
            t[0] = self.k_exp * rgb[0];
            t[1] = self.k_exp * rgb[1];
            b[0] = self.k_exp * rgb[2];
            b[1] = self.proj_scale * p + self.amb_scale * amb;
        }
    }
}

/// Per-row scratch of the pixel loop.
#[derive(Default)]
struct RowBuffers {
    top: Vec<f32>,
    bottom: Vec<f32>,
    projected: Vec<f32>,
    z: Vec<f32>,
}

impl RowBuffers {
    fn resize(&mut self, nir_width: usize) {
        self.top.resize(2 * nir_width, 0.0);
        self.bottom.resize(2 * nir_width, 0.0);
        self.projected.resize(nir_width, 0.0);
    }
}

impl std::fmt::Debug for Simulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Simulator")
            .field("scene", &self.scene.name)
            .field("seed", &self.seed)
            .field("sequence", &self.sequence)
            .finish_non_exhaustive()
    }
}

impl Simulator {
    /// Build a simulator: validates the config, precomputes per-pixel geometry and the OTF
    /// tables of every periodic pattern. The scene is ray cast lazily on the first frame.
    pub fn new(sensor: SensorConfig, scene: Scene, seed: u64) -> Result<Self> {
        sensor.validate()?;
        let cam = &sensor.sensor;
        let (width, height) = (cam.nir_width_px(), cam.nir_height_px());
        let geometry = PixelGeometry::new(&sensor);
        // Patterns resolve now (so a bad table fails here) but their OTF tables are built on first
        // use: a CLI render of one sub-range should not pay for every stress pattern.
        for id in 0..sensor.patterns.len() {
            sensor.pattern(id as u16)?;
        }
        let patterns = (0..sensor.patterns.len()).map(|_| None).collect();
        let prepared = vec![false; sensor.patterns.len()];
        let adc = Adc::new(cam);
        Ok(Self {
            cfg: sensor,
            scene,
            seed,
            width,
            height,
            geometry,
            patterns,
            prepared,
            otf_cache: HashMap::new(),
            cache: None,
            lens: LensSim {
                subrange: None,
                target_dpt: 0.0,
                start_dpt: 0.0,
                command_time_s: f64::NEG_INFINITY,
                last_render_time_s: None,
            },
            sequence: 0,
            adc,
            tables: Vec::new(),
            cos_x: Vec::new(),
            cos_y: Vec::new(),
            rows: RowBuffers::default(),
            noiseless_limit_bytes: 0,
            noiseless_stats: NoiselessCacheStats::default(),
        })
    }

    /// Keep the noiseless projector term of up to `limit_mib` MiB of frame states while the
    /// scene is static (2.2 MiB a state at 1024 × 544 NIR; 0, the default, keeps none). A live
    /// camera repeats a few states (sub-range × pattern × shift with a settled lens), and the
    /// noise is then all a frame costs; frames are the same, bit for bit, as without the cache.
    /// The least recently used state makes room for a new one.
    pub fn set_noiseless_cache_mib(&mut self, limit_mib: usize) {
        self.noiseless_limit_bytes = limit_mib.saturating_mul(1 << 20);
        if let Some(c) = self.cache.as_mut() {
            c.noiseless.clear();
        }
    }

    /// What the noiseless-frame cache did so far and holds now.
    pub fn noiseless_cache_stats(&self) -> NoiselessCacheStats {
        let held = self.cache.as_ref().map(|c| &c.noiseless);
        NoiselessCacheStats {
            entries: held.map_or(0, Vec::len),
            bytes: held.map_or(0, |n| n.iter().map(|f| f.projected.len() * 4).sum()),
            ..self.noiseless_stats
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &SensorConfig {
        &self.cfg
    }

    /// The scene in use.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Replace the scene (drops the ray-cast cache; lens state and frame counter are kept).
    pub fn set_scene(&mut self, scene: Scene) {
        self.scene = scene;
        self.cache = None;
    }

    /// NIR resolution (width, height).
    pub fn nir_size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The resolved pattern `id` (frequencies in projected cycles/rad).
    pub fn pattern(&self, id: u16) -> Result<Pattern> {
        self.cfg.pattern(id)
    }

    /// Command the lens to sub-range `subrange_index` at `time_s` (the next frame of that
    /// sub-range sees the settling from this time). Rendering a different sub-range commands it
    /// implicitly at the previous frame's time.
    pub fn command_lens(&mut self, subrange_index: usize, time_s: f64) -> Result<()> {
        let sr = self
            .cfg
            .subranges
            .get(subrange_index)
            .ok_or_else(|| SimError::Request(format!("no sub-range {subrange_index}")))?;
        let target = sr.tl_power_dpt;
        if self.lens.subrange.is_none() {
            // First command: the lens has been sitting there.
            self.lens.start_dpt = target;
            self.lens.command_time_s = f64::NEG_INFINITY;
        } else {
            self.lens.start_dpt = self.lens_power_at(time_s);
            self.lens.command_time_s = time_s;
        }
        self.lens.target_dpt = target;
        self.lens.subrange = Some(subrange_index);
        Ok(())
    }

    fn lens_power_at(&self, time_s: f64) -> f64 {
        let tau_s = self.cfg.nonideal.tl_time_constant_ms * 1e-3;
        let dt = time_s - self.lens.command_time_s;
        if tau_s <= 0.0 || !dt.is_finite() {
            return self.lens.target_dpt;
        }
        let dt = dt.max(0.0);
        self.lens.target_dpt + (self.lens.start_dpt - self.lens.target_dpt) * (-dt / tau_s).exp()
    }

    /// Render with the contract's arguments (exposure from the sub-range config).
    pub fn render_raw_frame(
        &mut self,
        subrange_index: usize,
        pattern_id: u16,
        pattern_shift: u8,
        time_s: f64,
    ) -> Result<RenderedFrame> {
        self.render(&FrameRequest {
            subrange_index,
            pattern_id,
            pattern_shift,
            time_s,
            exposure_us: None,
            lens_power_dpt: None,
        })
    }

    /// Render one raw frame.
    pub fn render(&mut self, req: &FrameRequest) -> Result<RenderedFrame> {
        let sr = self
            .cfg
            .subranges
            .get(req.subrange_index)
            .ok_or_else(|| SimError::Request(format!("no sub-range {}", req.subrange_index)))?
            .clone();
        let dark = req.pattern_id == PATTERN_DARK;
        if !dark && usize::from(req.pattern_id) >= self.patterns.len() {
            return Err(SimError::Request(format!(
                "no pattern {} (table has {})",
                req.pattern_id,
                self.patterns.len()
            )));
        }
        if !dark {
            self.ensure_pattern(req.pattern_id)?;
        }
        if !dark && self.patterns[usize::from(req.pattern_id)].is_none() {
            return Err(SimError::Request(format!(
                "pattern {} ({:?}) is not periodic; the simulator renders only periodic patterns",
                req.pattern_id,
                self.cfg.patterns[usize::from(req.pattern_id)].kind
            )));
        }
        let exposure_us = req.exposure_us.unwrap_or(sr.exposure_us);
        if !(exposure_us.is_finite() && exposure_us > 0.0) {
            return Err(SimError::Request(format!("exposure_us = {exposure_us}")));
        }

        // Lens: implicit command at the previous frame's time when the sub-range changes.
        if self.lens.subrange != Some(req.subrange_index) {
            let t_cmd = self.lens.last_render_time_s.filter(|&t| t <= req.time_s).unwrap_or(req.time_s);
            self.command_lens(req.subrange_index, t_cmd)?;
        }
        self.lens.last_render_time_s = Some(req.time_s);
        let ni = self.cfg.nonideal;
        let reported = req.lens_power_dpt.unwrap_or_else(|| self.lens_power_at(req.time_s));
        if !reported.is_finite() {
            return Err(SimError::Request(format!("lens power {reported} D is not a number")));
        }
        let settled = (reported - sr.tl_power_dpt).abs() <= ni.tl_settled_tolerance_dpt;
        let true_power = reported
            + ni.tl_power_error_dpt
            + ni.tl_drift_dpt_per_k * (ni.temperature_c - ni.temperature_reference_c);
        let (vo_nom, ve_nom) = self.cfg.nominal_foci_dpt(req.subrange_index)?;
        let shift = self.cfg.focus.tl_gain * (true_power - sr.tl_power_dpt);
        // Foci on a 1e-4 D grid: the transfer tables are sampled every 0.002 D, so finer changes
        // (the tail of the lens settling) cannot matter, and the amplitude cache keeps hitting.
        let q = |x: f64| (x * 1e4).round() * 1e-4;
        let (vo, ve) = (q(vo_nom + shift), q(ve_nom + shift));

        self.ensure_cache(req.subrange_index, req.time_s, vo_nom as f32);
        let key = NoiselessKey {
            subrange: req.subrange_index,
            pattern_id: req.pattern_id,
            shift: req.pattern_shift,
            vo_bits: vo.to_bits(),
            ve_bits: ve.to_bits(),
        };
        let frame_bytes = self.width * self.height * std::mem::size_of::<f32>();
        let caching = !dark && self.scene.is_static() && frame_bytes <= self.noiseless_limit_bytes;
        let cached = if caching { self.touch_noiseless(key) } else { None };
        let sequence = self.sequence;
        self.sequence += 1;

        let il = self.cfg.illumination;
        let k_exp = (exposure_us / il.nominal_exposure_us) as f32;
        // The projector's power wanders from frame to frame; its own stream, so the sensor noise
        // of a frame is the same with and without jitter.
        let jitter = if il.projector_jitter_rms > 0.0 {
            let z = NoiseStream::new(self.seed ^ 0x6a09_e667_f3bc_c909, sequence).normal();
            (1.0 + il.projector_jitter_rms * f64::from(z)).max(0.0)
        } else {
            1.0
        };
        let proj_scale = if dark { 0.0 } else { (f64::from(k_exp) * il.projector_mean_e * jitter) as f32 };
        let amb_scale = k_exp * il.ambient_nir_e as f32;

        let n_comp = if dark || cached.is_some() {
            0
        } else {
            self.ensure_amplitudes(req.subrange_index, req.pattern_id, vo, ve);
            self.prepare_phase_tables(req.pattern_id, req.pattern_shift)
        };

        let (w, h) = (self.width, self.height);
        let raw_w = 2 * w;
        let mut raw = vec![0u16; raw_w * 2 * h];
        let mut fast = NoiseStream::new(self.seed, 2 * sequence);
        let mut slow = NoiseStream::new(self.seed, 2 * sequence + 1);
        let adc = self.adc;
        let Some(cache) = self.cache.as_ref() else {
            return Err(SimError::Request("internal: scene cache missing".into()));
        };
        let Some(sc) = cache.subranges[req.subrange_index].as_ref() else {
            return Err(SimError::Request("internal: sub-range cache missing".into()));
        };
        let empty = Vec::new();
        let amp = match (&sc.amp, n_comp) {
            (Some(a), n) if n > 0 && a.n_comp == n => &a.amp,
            _ => &empty,
        };
        let n_comp = if amp.is_empty() { 0 } else { n_comp };
        let cos_x = &self.cos_x[..];
        let cos_y = &self.cos_y[..];
        let rows = &mut self.rows;
        rows.resize(w);
        let from_cache = cached.map(|i| &cache.noiseless[i].projected[..]);
        let mut fresh = (caching && from_cache.is_none() && !dark).then(|| Vec::with_capacity(w * h));
        for v in 0..h {
            // 1. Mean signals of the row (electrons), channel-interleaved like the mosaic rows:
            //    row 2v = R G R G …, row 2v+1 = B N B N ….
            let base = v * w;
            let row = RowInputs {
                proj: &sc.proj[base..base + w],
                amb: &sc.amb[base..base + w],
                rgb: &sc.rgb[base..base + w],
                amp: &amp[(base * n_comp).min(amp.len())..((base + w) * n_comp).min(amp.len())],
                cos_x,
                cos_y: &cos_y[v * n_comp..(v + 1) * n_comp],
                proj_scale,
                amb_scale,
                k_exp,
            };
            let projected: &[f32] = if let Some(p) = from_cache {
                &p[base..base + w]
            } else {
                // Monomorphised for the common component counts so the inner loop unrolls.
                match n_comp {
                    0 => row.proj,
                    2 => {
                        row.projected::<2>(&mut rows.projected);
                        &rows.projected
                    }
                    4 => {
                        row.projected::<4>(&mut rows.projected);
                        &rows.projected
                    }
                    _ => {
                        row.projected_dyn(n_comp, &mut rows.projected);
                        &rows.projected
                    }
                }
            };
            if let Some(f) = fresh.as_mut() {
                f.extend_from_slice(projected);
            }
            row.shade(projected, &mut rows.top, &mut rows.bottom);
            // 2. Noise + ADC straight into the two mosaic rows.
            let (row0, row1) = raw[2 * v * raw_w..(2 * v + 2) * raw_w].split_at_mut(raw_w);
            adc.quantize_row(&rows.top, &mut rows.z, row0, &mut fast, &mut slow);
            adc.quantize_row(&rows.bottom, &mut rows.z, row1, &mut fast, &mut slow);
        }
        let state = FrameState {
            sequence,
            subrange_index: req.subrange_index,
            pattern_id: req.pattern_id,
            pattern_shift: req.pattern_shift,
            time_s: req.time_s,
            exposure_us,
            commanded_lens_power_dpt: sr.tl_power_dpt,
            lens_power_dpt: reported,
            true_lens_power_dpt: true_power,
            lens_settled: settled,
            ordinary_focus_dpt: vo,
            extraordinary_focus_dpt: ve,
            temperature_c: ni.temperature_c,
        };
        let truth_depth_m = Arc::clone(&cache.truth);
        if let Some(projected) = fresh {
            self.store_noiseless(key, projected);
        }
        Ok(RenderedFrame {
            raw_mosaic: raw,
            width: raw_w,
            height: 2 * h,
            bit_depth: self.cfg.sensor.bit_depth,
            mosaic: MOSAIC,
            lens_power_dpt: reported,
            lens_settled: settled,
            exposure_us,
            truth_depth_m,
            truth_width: w,
            truth_height: h,
            state,
        })
    }

    /// Index of the cached noiseless frame of `key`, marked as just used; counts the hit or miss.
    fn touch_noiseless(&mut self, key: NoiselessKey) -> Option<usize> {
        let cache = self.cache.as_mut()?;
        let found = cache.noiseless.iter().position(|f| f.key == key);
        match found {
            Some(i) => {
                self.noiseless_stats.hits += 1;
                cache.noiseless[i].last_use = self.sequence;
            }
            None => self.noiseless_stats.misses += 1,
        }
        found
    }

    /// Keep a frame state's noiseless projector term, dropping the least recently used ones
    /// until it fits under the limit.
    fn store_noiseless(&mut self, key: NoiselessKey, projected: Vec<f32>) {
        let limit = self.noiseless_limit_bytes;
        let Some(cache) = self.cache.as_mut() else { return };
        let bytes = |held: &[NoiselessFrame]| held.iter().map(|f| f.projected.len() * 4).sum::<usize>();
        while !cache.noiseless.is_empty() && bytes(&cache.noiseless) + projected.len() * 4 > limit {
            let oldest = (0..cache.noiseless.len()).min_by_key(|&i| cache.noiseless[i].last_use);
            if let Some(i) = oldest {
                cache.noiseless.swap_remove(i);
                self.noiseless_stats.evictions += 1;
            }
        }
        if projected.len() * 4 <= limit {
            cache.noiseless.push(NoiselessFrame { key, projected, last_use: self.sequence });
        }
    }

    /// Ray cast (if the scene moved or was never cast) and build the sub-range constants.
    fn ensure_cache(&mut self, subrange: usize, time_s: f64, vo_nominal_dpt: f32) {
        let stale = match &self.cache {
            None => true,
            Some(c) => !self.scene.is_static() && c.time_s != time_s,
        };
        if stale {
            let cam = &self.cfg.sensor;
            let sample = self.scene.sample(
                self.width,
                self.height,
                [cam.fx_px, cam.fy_px, cam.cx_px, cam.cy_px],
                time_s,
            );
            let truth: Arc<[f32]> = sample.depth_m.clone().into();
            self.cache = Some(SceneCache {
                time_s,
                sample,
                truth,
                subranges: (0..self.cfg.subranges.len()).map(|_| None).collect(),
                noiseless: Vec::new(),
            });
        }
        let Some(cache) = self.cache.as_mut() else {
            return;
        };
        if cache.subranges[subrange].is_none() {
            cache.subranges[subrange] =
                Some(build_subrange_cache(&self.cfg, &self.geometry, &cache.sample, vo_nominal_dpt));
        }
    }

    /// Build the OTF tables of pattern `id` if not done yet.
    fn ensure_pattern(&mut self, id: u16) -> Result<()> {
        let i = usize::from(id);
        if i >= self.patterns.len() {
            return Err(SimError::Request(format!("no pattern {id}")));
        }
        if !self.prepared[i] {
            let p = self.cfg.pattern(id)?;
            self.patterns[i] = prepare_pattern(&self.cfg, p, &mut self.otf_cache);
            self.prepared[i] = true;
        }
        Ok(())
    }

    /// Make sure the sub-range cache holds per-pixel amplitudes for (pattern, V_o, V_e).
    fn ensure_amplitudes(&mut self, subrange: usize, pattern_id: u16, vo: f64, ve: f64) {
        let key = (pattern_id, vo.to_bits(), ve.to_bits());
        let Some(pp) = self.patterns[usize::from(pattern_id)].as_ref() else {
            return;
        };
        let Some(sc) = self.cache.as_mut().and_then(|c| c.subranges[subrange].as_mut()) else {
            return;
        };
        if sc.amp.as_ref().is_some_and(|a| a.key == key) {
            return;
        }
        let comps = pp.pattern.components(0).unwrap_or_default();
        let n = comps.len();
        // Transfer tables over w = V − δ − V_o, component-major.
        let n_w = ((W_MAX_DPT - W_MIN_DPT) / W_STEP_DPT) as usize + 1;
        let da = (ve - vo) as f32;
        let tables = &mut self.tables;
        tables.clear();
        for (c, pc) in comps.iter().zip(&pp.comps) {
            let a = (c.amplitude * pc.aperture) as f32;
            tables.extend((0..n_w).map(|j| {
                let wv = (W_MIN_DPT + j as f64 * W_STEP_DPT) as f32;
                a * pc.cam.eval(wv) * pc.proj_o.eval(wv) * pc.proj_e.eval(wv - da)
            }));
        }
        let (vo32, w_min, inv_step) = (vo as f32, W_MIN_DPT as f32, (1.0 / W_STEP_DPT) as f32);
        let last = n_w - 2;
        let mut amp = Vec::with_capacity(sc.w0.len() * n);
        for (&w0, &proj) in sc.w0.iter().zip(&sc.proj) {
            let x = ((w0 - vo32 - w_min) * inv_step).max(0.0);
            let j = (x as usize).min(last);
            let t = (x - j as f32).min(1.0);
            for k in 0..n {
                let tab = &tables[k * n_w + j..k * n_w + j + 2];
                amp.push(proj * (tab[0] + t * (tab[1] - tab[0])));
            }
        }
        sc.amp = Some(AmpCache { key, n_comp: n, amp });
    }

    /// Fill `self.cos_x`, `self.cos_y` (grating phases) for one frame; returns the component
    /// count.
    fn prepare_phase_tables(&mut self, pattern_id: u16, shift: u8) -> usize {
        let Some(pp) = self.patterns[usize::from(pattern_id)].as_ref() else {
            return 0;
        };
        let Some(comps) = pp.pattern.components(shift) else {
            return 0;
        };
        self.cos_x.clear();
        for &x in &self.geometry.x_px {
            self.cos_x.extend(pp.comps.iter().map(|sc| {
                let a = TAU * sc.kx_cpp * x;
                [a.cos() as f32, a.sin() as f32]
            }));
        }
        self.cos_y.clear();
        for &y in &self.geometry.y_px {
            self.cos_y.extend(comps.iter().zip(&pp.comps).map(|(c, sc)| {
                let a = TAU * sc.ky_cpp * y + c.phase_rad;
                [a.cos() as f32, a.sin() as f32]
            }));
        }
        comps.len()
    }

    /// Ground-truth depth of the scene at `time_s` (m, NaN = none), without rendering a frame.
    pub fn truth_depth_m(&mut self, time_s: f64) -> Arc<[f32]> {
        self.ensure_cache(0, time_s, 0.0);
        self.cache.as_ref().map_or_else(|| Arc::from(Vec::new()), |c| Arc::clone(&c.truth))
    }

    /// Signed analytic contrast `T(V)` of every component of pattern `id` at shift 0 on the
    /// optical axis for foci (V_o, V_e): amplitude × OTFs × apertures, in component order.
    /// Exposed for calibration studies; tests derive their expectations independently.
    pub fn component_transfer(&mut self, id: u16, v_dpt: f64, vo: f64, ve: f64) -> Result<Vec<f64>> {
        self.ensure_pattern(id)?;
        let pp = self
            .patterns
            .get(usize::from(id))
            .and_then(Option::as_ref)
            .ok_or_else(|| SimError::Request(format!("no periodic pattern {id}")))?;
        let comps = pp.pattern.components(0).unwrap_or_default();
        let w = (v_dpt - vo) as f32;
        Ok(comps
            .iter()
            .zip(&pp.comps)
            .map(|(c, sc)| {
                c.amplitude
                    * sc.aperture
                    * f64::from(sc.cam.eval(w) * sc.proj_o.eval(w) * sc.proj_e.eval(w - (ve - vo) as f32))
            })
            .collect())
    }
}

/// The unit's fixed pixel response (PRNU), one gain per NIR pixel (row-major): what the
/// simulator multiplies every pixel's signal by, for tests that check a measured gain map.
pub fn pixel_response(cam: &crate::config::CameraConfig) -> Vec<f32> {
    let n = cam.nir_width_px() * cam.nir_height_px();
    if cam.prnu_rms <= 0.0 {
        return vec![1.0; n];
    }
    // Its own stream (counter past any frame's), seeded by the unit, not by the simulator.
    let mut stream = NoiseStream::new(cam.prnu_seed, u64::MAX);
    (0..n).map(|_| (1.0 + cam.prnu_rms * f64::from(stream.normal())).max(0.0) as f32).collect()
}

impl PixelGeometry {
    fn new(cfg: &SensorConfig) -> Self {
        let cam = &cfg.sensor;
        let (w, h) = (cam.nir_width_px(), cam.nir_height_px());
        let x_px: Vec<f64> = (0..w).map(|u| u as f64 + 0.5 - cam.cx_px).collect();
        let y_px: Vec<f64> = (0..h).map(|v| v as f64 + 0.5 - cam.cy_px).collect();
        let r2_corner =
            cam.cx_px.max(w as f64 - cam.cx_px).powi(2) + cam.cy_px.max(h as f64 - cam.cy_px).powi(2);
        let ni = &cfg.nonideal;
        // Projected DMD field on the sensor: magnification 1 in O, the anamorphic factor in E.
        let a = cfg.anamorphic_factor();
        let (dmd_w, dmd_h) = cfg.dmd.size_m();
        let pitch = cam.nir_pitch_m();
        let (half_x, half_y) = match cfg.optics.extraordinary_axis {
            Axis::X => (a * dmd_w / 2.0 / pitch, dmd_h / 2.0 / pitch),
            Axis::Y => (dmd_w / 2.0 / pitch, a * dmd_h / 2.0 / pitch),
        };
        let mut field_shift_dpt = Vec::with_capacity(w * h);
        let mut vignetting = Vec::with_capacity(w * h);
        let mut dmd_mask = Vec::with_capacity(w * h);
        let corner = cfg.illumination.projector_corner_relative;
        let mut response = pixel_response(cam).into_iter();
        for &y in &y_px {
            for &x in &x_px {
                let r2 = (x * x + y * y) / r2_corner;
                field_shift_dpt.push((ni.field_curvature_dpt_at_corner * r2) as f32);
                let (xn, yn) = (x / cam.fx_px, y / cam.fy_px);
                let cos_t = 1.0 / (1.0 + xn * xn + yn * yn).sqrt();
                let vig =
                    cos_t.powf(ni.vignetting_cos_power) * (1.0 - ni.vignetting_extra_at_corner * r2).max(0.0);
                let response = response.next().map_or(1.0, f64::from);
                vignetting.push((vig * response) as f32);
                let inside = !ni.dmd_field_mask || (x.abs() <= half_x && y.abs() <= half_y);
                let projector = 1.0 - (1.0 - corner) * r2.min(1.0);
                dmd_mask.push(if inside { projector as f32 } else { 0.0 });
            }
        }
        Self { field_shift_dpt, vignetting, dmd_mask, x_px, y_px }
    }
}

fn prepare_pattern(
    cfg: &SensorConfig,
    pattern: Pattern,
    otf_cache: &mut HashMap<(u64, u64), Arc<OtfTable>>,
) -> Option<PreparedPattern> {
    let comps = pattern.components(0)?;
    let model: OtfModel = cfg.transfer.model;
    let lambda = cfg.wavelength_m();
    let d_cam = cfg.pupil_diameter_m();
    let d_proj = d_cam * cfg.transfer.projector_pupil_fill;
    let a = cfg.anamorphic_factor();
    let precomp = cfg.nonideal.anamorphic_enabled && cfg.nonideal.anamorphic_precompensation;
    let rot = cfg.nonideal.pattern_rotation_deg.to_radians();
    let theta_px = 1.0 / cfg.sensor.fx_px; // rad per NIR pixel (paraxial)
    let f_m = cfg.geometry().focal_length_m();
    let pix = cfg.transfer.pixel_aperture_um * 1e-6 / cfg.sensor.nir_pitch_m();
    let mut table = |f_cpr: f64, d: f64| {
        let key = (f_cpr.abs().to_bits(), d.to_bits());
        Arc::clone(
            otf_cache.entry(key).or_insert_with(|| Arc::new(OtfTable::new(model, f_cpr.abs(), d, lambda))),
        )
    };
    let sensor = comps
        .iter()
        .map(|c| {
            // Projected frequency along E: the DMD shows e·a when pre-compensating, so the
            // projection (× a in angle) lands at e; otherwise it lands at e/a.
            let e_proj = if precomp { c.e_cpr } else { c.e_cpr / a };
            let o_proj = c.o_cpr;
            // DMD-plane frequencies (cycles/m): O: f/f_lens; E: f·a/f_lens.
            let (fe_dmd, fo_dmd) = (e_proj * a / f_m, o_proj / f_m);
            // Rotate the (E, O) frequency vector into sensor axes.
            let (fx0, fy0) = match cfg.optics.extraordinary_axis {
                Axis::X => (e_proj, o_proj),
                Axis::Y => (o_proj, e_proj),
            };
            let (s, co) = rot.sin_cos();
            let (fx, fy) = (co * fx0 - s * fy0, s * fx0 + co * fy0);
            // Meridian components of the rotated frequency (meridians fixed to the sensor axes).
            let (fe_m, fo_m) = match cfg.optics.extraordinary_axis {
                Axis::X => (fx, fy),
                Axis::Y => (fy, fx),
            };
            let (kx, ky) = (fx * theta_px, fy * theta_px);
            let mut aperture = 1.0;
            if cfg.transfer.pixel_aperture {
                aperture *= crate::otf::sinc(kx * pix) * crate::otf::sinc(ky * pix);
            }
            if cfg.transfer.dmd_mirror_aperture {
                let (dx, dy) = match cfg.optics.extraordinary_axis {
                    Axis::X => (fe_dmd, fo_dmd),
                    Axis::Y => (fo_dmd, fe_dmd),
                };
                aperture *= cfg.dmd.mirror_transfer(dx, dy);
            }
            SensorComponent {
                kx_cpp: kx,
                ky_cpp: ky,
                aperture,
                proj_e: table(fe_m, d_proj),
                proj_o: table(fo_m, d_proj),
                cam: table(fx.hypot(fy), d_cam),
            }
        })
        .collect();
    Some(PreparedPattern { pattern, comps: sensor })
}

fn build_subrange_cache(
    cfg: &SensorConfig,
    geo: &PixelGeometry,
    sample: &SceneSample,
    vo_nominal_dpt: f32,
) -> SubrangeCache {
    let n = sample.depth_m.len();
    let il = &cfg.illumination;
    let vergence: Vec<f32> =
        sample.depth_m.iter().map(|&z| if z.is_finite() && z > 0.0 { 1.0 / z } else { 0.0 }).collect();
    let falloff: Vec<f32> = sample
        .depth_m
        .iter()
        .map(|&z| {
            if !(il.falloff_enabled && z.is_finite() && z > 0.0) {
                1.0
            } else {
                (il.falloff_reference_m as f32 / z).powi(2)
            }
        })
        .collect();
    let cos_term: Vec<f32> = if il.lambert_cosine { sample.cos_incidence.clone() } else { vec![1.0; n] };
    let proj_src: Vec<f32> = (0..n).map(|i| sample.nir_albedo[i] * cos_term[i] * falloff[i]).collect();
    let r: Vec<f32> = sample.rgb_albedo.iter().map(|c| c[0]).collect();
    let g: Vec<f32> = sample.rgb_albedo.iter().map(|c| c[1]).collect();
    let b: Vec<f32> = sample.rgb_albedo.iter().map(|c| c[2]).collect();
    let blurred = if cfg.nonideal.camera_blur_enabled {
        let k = (cfg.pupil_diameter_m() * cfg.sensor.fx_px) as f32;
        layered_defocus_blur(
            sample.width,
            sample.height,
            &vergence,
            &[&proj_src, &sample.nir_albedo, &r, &g, &b],
            vo_nominal_dpt,
            k,
        )
    } else {
        vec![proj_src, sample.nir_albedo.clone(), r, g, b]
    };
    let vis = il.visible_rgb_e.map(|e| e as f32);
    let mut w0 = Vec::with_capacity(n);
    let mut proj = Vec::with_capacity(n);
    let mut amb = Vec::with_capacity(n);
    let mut rgb = Vec::with_capacity(n);
    for i in 0..n {
        let vig = geo.vignetting[i];
        w0.push(vergence[i] - geo.field_shift_dpt[i]);
        proj.push(vig * geo.dmd_mask[i] * blurred[0][i]);
        amb.push(vig * blurred[1][i]);
        rgb.push([vig * vis[0] * blurred[2][i], vig * vis[1] * blurred[3][i], vig * vis[2] * blurred[4][i]]);
    }
    SubrangeCache { w0, proj, amb, rgb, amp: None }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mosaic_round_trips_and_matches_the_contract_layout() {
        let (w, h) = (8, 6);
        let planes: Vec<Vec<u16>> =
            (0..4).map(|c| (0..(w / 2) * (h / 2)).map(|i| (c * 1000 + i) as u16).collect()).collect();
        let raw = mosaic_from_channels([&planes[0], &planes[1], &planes[2], &planes[3]], w, h);
        // R at row 0 col 0, G row 0 col 1, B row 1 col 0, NIR row 1 col 1 of each cell; NIR
        // pixel (u, v) = raw columns 2u..2u+1, rows 2v..2v+1.
        let (u, v) = (2usize, 1usize);
        assert_eq!(raw[(2 * v) * w + 2 * u], planes[0][v * (w / 2) + u]);
        assert_eq!(raw[(2 * v) * w + 2 * u + 1], planes[1][v * (w / 2) + u]);
        assert_eq!(raw[(2 * v + 1) * w + 2 * u], planes[2][v * (w / 2) + u]);
        assert_eq!(raw[(2 * v + 1) * w + 2 * u + 1], planes[3][v * (w / 2) + u]);
        for (c, plane) in planes.iter().enumerate() {
            assert_eq!(&mosaic_channel(&raw, w, h, c), plane);
        }
    }
}
