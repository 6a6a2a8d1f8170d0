//! Files for `coax sim render`: the raw mosaic as a 16-bit PNG, a JSON sidecar with the frame
//! state, the truth depth as a 16-bit PNG, and a preview PNG (NIR | RGB | colour-mapped depth);
//! and the ground-truth files of `coax sim capture` ([`TruthWriter`]).

use crate::error::{Result, SimError};
use crate::plan::PlannedFrame;
use crate::render::{FrameState, RenderedFrame, mosaic_channel};
use image::{ImageBuffer, Luma, Rgb};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Truth-depth PNG scale: one count is 0.1 mm (max 6.5535 m), 0 = no surface.
pub const TRUTH_DEPTH_SCALE_M: f64 = 1e-4;

/// JSON sidecar written next to a rendered raw PNG.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSidecar {
    /// Sidecar format version.
    pub version: u32,
    /// The raw PNG file name.
    pub raw_file: String,
    /// Raw width.
    pub width: usize,
    /// Raw height.
    pub height: usize,
    /// ADC bits.
    pub bit_depth: u8,
    /// Mosaic layout.
    pub mosaic: String,
    /// Black level (DN) of the samples (calibration should measure it; stated for convenience).
    pub black_level_dn: f64,
    /// Reported TL power (D).
    pub lens_power_dpt: f64,
    /// Lens settled.
    pub lens_settled: bool,
    /// Exposure (µs).
    pub exposure_us: f64,
    /// Full true state.
    pub state: FrameState,
    /// Scene name.
    pub scene: String,
    /// Simulator seed.
    pub seed: u64,
    /// Truth depth PNG file name, if written.
    pub truth_depth_file: Option<String>,
    /// Metres per count of the truth PNG.
    pub truth_depth_scale_m: f64,
    /// Truth map width (NIR).
    pub truth_width: usize,
    /// Truth map height (NIR).
    pub truth_height: usize,
}

impl FrameSidecar {
    /// Build from a frame.
    pub fn new(
        frame: &RenderedFrame,
        raw_file: &str,
        truth_depth_file: Option<&str>,
        scene: &str,
        seed: u64,
        black_level_dn: f64,
    ) -> Self {
        Self {
            version: 1,
            raw_file: raw_file.into(),
            width: frame.width,
            height: frame.height,
            bit_depth: frame.bit_depth,
            mosaic: frame.mosaic.into(),
            black_level_dn,
            lens_power_dpt: frame.lens_power_dpt,
            lens_settled: frame.lens_settled,
            exposure_us: frame.exposure_us,
            state: frame.state,
            scene: scene.into(),
            seed,
            truth_depth_file: truth_depth_file.map(Into::into),
            truth_depth_scale_m: TRUTH_DEPTH_SCALE_M,
            truth_width: frame.truth_width,
            truth_height: frame.truth_height,
        }
    }

    /// Write as pretty JSON.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| SimError::Json { path: path.to_path_buf(), message: e.to_string() })?;
        std::fs::write(path, text).map_err(|source| SimError::Io { path: path.to_path_buf(), source })
    }

    /// Read back.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?;
        serde_json::from_str(&text)
            .map_err(|e| SimError::Json { path: path.to_path_buf(), message: e.to_string() })
    }
}

fn image_err(path: &Path, e: impl std::fmt::Display) -> SimError {
    SimError::Image { path: path.to_path_buf(), message: e.to_string() }
}

/// Write 16-bit grey samples as a PNG.
pub fn write_png16(path: impl AsRef<Path>, data: &[u16], width: usize, height: usize) -> Result<()> {
    let path = path.as_ref();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(width as u32, height as u32, data.to_vec())
            .ok_or_else(|| image_err(path, "buffer size does not match width × height"))?;
    img.save_with_format(path, image::ImageFormat::Png).map_err(|e| image_err(path, e))
}

/// Read a 16-bit grey PNG: (samples, width, height).
pub fn read_png16(path: impl AsRef<Path>) -> Result<(Vec<u16>, usize, usize)> {
    let path = path.as_ref();
    let img = image::ImageReader::open(path)
        .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?
        .decode()
        .map_err(|e| image_err(path, e))?
        .to_luma16();
    let (w, h) = img.dimensions();
    Ok((img.into_raw(), w as usize, h as usize))
}

/// Write the raw mosaic of `frame` as a 16-bit PNG.
pub fn write_raw_png(path: impl AsRef<Path>, frame: &RenderedFrame) -> Result<()> {
    write_png16(path, &frame.raw_mosaic, frame.width, frame.height)
}

/// Write the truth depth of `frame` as a 16-bit PNG in units of [`TRUTH_DEPTH_SCALE_M`].
pub fn write_truth_depth_png(path: impl AsRef<Path>, frame: &RenderedFrame) -> Result<()> {
    let data: Vec<u16> = frame
        .truth_depth_m
        .iter()
        .map(|&z| {
            if z.is_finite() && z > 0.0 {
                (f64::from(z) / TRUTH_DEPTH_SCALE_M).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    write_png16(path, &data, frame.truth_width, frame.truth_height)
}

/// Write raw PNG + truth PNG + sidecar next to `raw_path` (`X.png`, `X.truth.png`, `X.json`).
/// Returns the sidecar path.
pub fn write_frame_files(
    raw_path: impl AsRef<Path>,
    frame: &RenderedFrame,
    scene: &str,
    seed: u64,
    black_level_dn: f64,
) -> Result<PathBuf> {
    let raw_path = raw_path.as_ref();
    let truth_path = raw_path.with_extension("truth.png");
    let json_path = raw_path.with_extension("json");
    write_raw_png(raw_path, frame)?;
    write_truth_depth_png(&truth_path, frame)?;
    let name = |p: &Path| p.file_name().map_or_else(String::new, |n| n.to_string_lossy().into());
    FrameSidecar::new(frame, &name(raw_path), Some(&name(&truth_path)), scene, seed, black_level_dn)
        .write(&json_path)?;
    Ok(json_path)
}

/// Colour map (turbo polynomial approximation, Mikhailov 2019) of t ∈ [0, 1].
fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.135_721_38
        + t * (4.615_392_6 + t * (-42.660_322 + t * (132.131_08 + t * (-152.942_39 + t * 59.286_38))));
    let g = 0.091_402_6
        + t * (2.194_188_4 + t * (4.842_966_6 + t * (-14.185_033 + t * (4.277_298_6 + t * 2.829_566))));
    let b = 0.106_673_3
        + t * (12.641_946 + t * (-60.582_05 + t * (110.362_77 + t * (-89.903_11 + t * 27.348_25))));
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Preview image: NIR | RGB | truth depth (turbo, `depth_range_m`, black = none), side by side
/// at NIR resolution. NIR and each colour channel are black-subtracted and scaled to their own
/// 99.5th percentile.
pub fn preview_image(
    frame: &RenderedFrame,
    black_level_dn: f64,
    depth_range_m: (f64, f64),
) -> ImageBuffer<Rgb<u8>, Vec<u8>> {
    let (w, h) = (frame.width / 2, frame.height / 2);
    let chan: Vec<Vec<f64>> = (0..4)
        .map(|c| {
            mosaic_channel(&frame.raw_mosaic, frame.width, frame.height, c)
                .into_iter()
                .map(|d| (f64::from(d) - black_level_dn).max(0.0))
                .collect()
        })
        .collect();
    let scale = |v: &[f64]| {
        let mut s: Vec<f64> = v.iter().step_by(7).copied().collect();
        s.sort_by(f64::total_cmp);
        let p = s.get(s.len() * 995 / 1000).copied().unwrap_or(1.0).max(1.0);
        255.0 / p
    };
    let s_nir = scale(&chan[3]);
    // Per-channel scaling doubles as a white balance (the visible channels' sensitivities differ).
    let s_rgb = [scale(&chan[0]), scale(&chan[1]), scale(&chan[2])];
    let mut img = ImageBuffer::new(3 * w as u32, h as u32);
    let (z0, z1) = depth_range_m;
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let n = (chan[3][i] * s_nir).min(255.0) as u8;
            img.put_pixel(u as u32, v as u32, Rgb([n, n, n]));
            let c = [0, 1, 2].map(|k| (chan[k][i] * s_rgb[k]).min(255.0) as u8);
            img.put_pixel((w + u) as u32, v as u32, Rgb(c));
            let z = f64::from(frame.truth_depth_m[i]);
            let d = if z.is_finite() { turbo((z - z0) / (z1 - z0)) } else { [0, 0, 0] };
            img.put_pixel((2 * w + u) as u32, v as u32, Rgb(d));
        }
    }
    img
}

/// Write [`preview_image`] as a PNG.
pub fn write_preview_png(
    path: impl AsRef<Path>,
    frame: &RenderedFrame,
    black_level_dn: f64,
    depth_range_m: (f64, f64),
) -> Result<()> {
    let path = path.as_ref();
    preview_image(frame, black_level_dn, depth_range_m)
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| image_err(path, e))
}

/// Ground truth of a capture: `X.truth.json` next to `X.mcap`, with
/// - the run (`version` 1, `bag`, `scene`, `scene_file`, `sensor_config`, `seed`, `epoch_ns`,
///   `frame_rate_hz`, `cycles`, `dark_frames`, `subranges`),
/// - `truth_depth_scale_m` (metres per count), `truth_width`, `truth_height` (NIR grid) of the
///   truth-depth PNGs (16-bit grey, 0 = no surface, same encoding as `coax sim render`),
/// - `frames`: per RawFrame in bag order `sequence`, `stamp_ns` (= the RawFrame's header stamp),
///   `cycle`, `subrange`, `pattern_id`, `pattern_shift`, `truth_depth_file` (file name, relative to
///   the JSON) and `state` (the simulator's full true state: true lens power, true foci, …).
///
/// A static scene has one truth map for all frames (`X.truth.png`); a moving scene gets one PNG
/// per frame whose truth changed (`X.truth.<sequence>.png`).
#[derive(Debug)]
pub struct TruthWriter {
    dir: PathBuf,
    stem: String,
    json_path: PathBuf,
    frames: Vec<serde_json::Value>,
    last: Option<(Arc<[f32]>, String)>,
    size: (usize, usize),
}

impl TruthWriter {
    /// A writer for the truth of the capture `bag`, its JSON at `json_path` (PNGs beside the bag).
    pub fn new(bag: &Path, json_path: &Path) -> Self {
        let dir = bag.parent().map_or_else(PathBuf::new, Path::to_path_buf);
        let stem = bag.file_stem().map_or_else(|| "capture".into(), |s| s.to_string_lossy().into_owned());
        Self { dir, stem, json_path: json_path.to_path_buf(), frames: Vec::new(), last: None, size: (0, 0) }
    }

    /// Record the truth of one frame (a PNG when its truth map differs from the last one).
    pub fn add(&mut self, pf: &PlannedFrame, frame: &RenderedFrame, stamp_ns: u64) -> Result<()> {
        let file = match &self.last {
            // The sim shares one truth buffer between the frames of a static scene.
            Some((t, f)) if Arc::ptr_eq(t, &frame.truth_depth_m) => f.clone(),
            _ => {
                let name = if self.last.is_none() {
                    format!("{}.truth.png", self.stem)
                } else {
                    format!("{}.truth.{:06}.png", self.stem, frame.state.sequence)
                };
                write_truth_depth_png(self.dir.join(&name), frame)?;
                self.last = Some((Arc::clone(&frame.truth_depth_m), name.clone()));
                name
            }
        };
        self.size = (frame.truth_width, frame.truth_height);
        self.frames.push(serde_json::json!({
            "sequence": frame.state.sequence,
            "stamp_ns": stamp_ns,
            "cycle": pf.cycle,
            "subrange": pf.subrange_index,
            "pattern_id": pf.pattern_id,
            "pattern_shift": pf.pattern_shift,
            "truth_depth_file": file,
            "state": frame.state,
        }));
        Ok(())
    }

    /// Write the JSON: the run description `header` (an object) plus the frames.
    pub fn finish(self, header: serde_json::Value) -> Result<()> {
        let mut doc: std::collections::BTreeMap<String, serde_json::Value> =
            serde_json::from_value(header)
                .map_err(|e| SimError::Config(format!("truth header is not a JSON object: {e}")))?;
        doc.insert("truth_depth_scale_m".into(), TRUTH_DEPTH_SCALE_M.into());
        doc.insert("truth_width".into(), self.size.0.into());
        doc.insert("truth_height".into(), self.size.1.into());
        doc.insert("frames".into(), self.frames.into());
        let text = serde_json::to_string_pretty(&doc)
            .map_err(|e| SimError::Config(format!("cannot serialize the truth file: {e}")))?;
        std::fs::write(&self.json_path, text)
            .map_err(|source| SimError::Io { path: self.json_path.clone(), source })
    }
}
