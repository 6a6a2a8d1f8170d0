//! The calibration file: everything estimation needs, measured from flat-target captures.
//!
//! Format: one JSON document (human-inspectable with any text tool), `"format": "coax-calibration"`
//! and an integer `version`; readers refuse other formats and versions with a clear message. The
//! tables are small (phase corrections per 32-pixel tile, curve knots per field zone), so no
//! binary side file is needed; the one per-pixel table, the pixel gain map (PRNU), is 16-bit
//! fixed point in base64 inside the document.

use crate::curve::Curve;
use crate::error::DepthError;
use crate::phase::GratingModel;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `format` value of a calibration file.
pub const FORMAT: &str = "coax-calibration";
/// Current calibration file version.
pub const VERSION: u32 = 1;

/// Sensor geometry the calibration was taken with (checked against every frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensorGeometry {
    /// raw mosaic columns
    pub raw_width: usize,
    /// raw mosaic rows
    pub raw_height: usize,
    /// mosaic layout, e.g. "RGBN"
    pub mosaic: String,
    /// significant bits per sample
    pub bit_depth: u8,
    /// pinhole focal length, NIR pixels
    pub fx_px: f64,
    /// pinhole focal length, NIR pixels
    pub fy_px: f64,
    /// principal point, NIR pixels
    pub cx_px: f64,
    /// principal point, NIR pixels
    pub cy_px: f64,
}

impl SensorGeometry {
    /// NIR width.
    pub fn nir_width(&self) -> usize {
        self.raw_width / 2
    }
    /// NIR height.
    pub fn nir_height(&self) -> usize {
        self.raw_height / 2
    }
    /// Contract v1 pinhole model for a NIR grid of the given size (DESIGN.md §5).
    pub fn contract_v1(raw_width: usize, raw_height: usize, mosaic: &str, bit_depth: u8) -> Self {
        // f = 19.387 mm at 11 µm NIR pitch; principal point at the grid centre.
        Self {
            raw_width,
            raw_height,
            mosaic: mosaic.to_owned(),
            bit_depth,
            fx_px: 1762.5,
            fy_px: 1762.5,
            cx_px: (raw_width / 2) as f64 / 2.0,
            cy_px: (raw_height / 2) as f64 / 2.0,
        }
    }
}

/// Sample variance as a function of the mean level: var = offset + slope·mean + square·mean²
/// (DN², DN, 1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// variance at zero signal (read noise, quantisation, less slope·black level), DN²
    pub var_offset_dn2: f64,
    /// variance per DN of mean (the conversion gain, DN/e⁻), DN
    pub var_per_dn: f64,
    /// variance per DN² of mean: the pixels' response non-uniformity (rms gain error squared);
    /// 0 in files written before it was fitted
    #[serde(default)]
    pub var_per_dn2: f64,
}

impl NoiseModel {
    /// Variance of a sample whose expected value is `mean_dn`.
    pub fn variance(&self, mean_dn: f64) -> f64 {
        (self.var_offset_dn2 + (self.var_per_dn + self.var_per_dn2 * mean_dn) * mean_dn).max(0.25)
    }
}

/// The two gratings of one (pattern, shift) as measured on the sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShiftCalibration {
    /// phase-shift step
    pub shift: u8,
    /// the grating varying along x (sensor columns)
    pub grating_x: GratingModel,
    /// the grating varying along y (sensor rows)
    pub grating_y: GratingModel,
}

/// Relative DC level across the field (vignetting × projector illumination), mean 1, on a
/// coarse tile grid interpolated bilinearly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlatField {
    /// tile side, pixels
    pub tile_px: usize,
    /// tiles across x
    pub tiles_x: usize,
    /// tiles across y
    pub tiles_y: usize,
    /// relative gain per tile (row-major)
    pub gain: Vec<f64>,
}

impl FlatField {
    /// A flat field of ones.
    pub fn uniform() -> Self {
        Self { tile_px: 1 << 20, tiles_x: 1, tiles_y: 1, gain: vec![1.0] }
    }

    /// Gain at pixel centre (x, y).
    pub fn at(&self, x: f64, y: f64) -> f64 {
        crate::linalg::bilinear_tiles(&self.gain, self.tiles_x, self.tiles_y, self.tile_px, x, y)
    }

    /// The gain at every pixel.
    pub fn plane(&self, w: usize, h: usize) -> Vec<f32> {
        (0..w * h).map(|i| self.at((i % w) as f64 + 0.5, (i / w) as f64 + 0.5) as f32).collect()
    }
}

/// The pixels' response relative to their neighbourhood (photo-response non-uniformity, PRNU),
/// measured in calibration: a pixel's signal is `gain ×` what its neighbours' model predicts.
/// Estimation folds it into the flat field, so a fixed per-pixel gain error stops counting as
/// noise in every window (at 2 % rms it made σ ≈ 1.6× the shot-noise bound). It also holds
/// whatever finer structure of the level the windows' models miss on average over the targets
/// (the flat field is a 32-pixel tile grid; a field edge blurred across a few pixels is not):
/// on a simulated unit without PRNU whose field edges fall inside the image it measures 0.46 %
/// rms, and using it there changes nothing measurable. Taking that structure out (the ratio less
/// its 33 × 33 mean, the spread less the neighbours' covariance) was tried: the side columns
/// of a unit whose field reaches the image's sides then read more often wrong (1.3 → 1.6 %).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PixelGain {
    /// NIR columns
    pub width: usize,
    /// NIR rows
    pub height: usize,
    /// rms of gain − 1 over the measured pixels (the estimation noise taken out)
    pub rms: f64,
    /// rms of the measurement error of one pixel's gain (shot noise of the captures)
    pub measurement_rms: f64,
    /// one gain per NIR pixel (row-major); 1 where the captures did not measure it. In the file:
    /// little-endian i16 q with gain = 1 + q / 65536, base64 (RFC 4648, padded)
    #[serde(rename = "gain_minus_one_q16_le_base64", with = "gain_q16")]
    pub gain: Vec<f32>,
}

impl PixelGain {
    /// Largest |gain − 1| the file format holds.
    pub const MAX_DEVIATION: f32 = 0.49;
}

/// The pixel gains as base64 of i16 fixed point: half the bytes of f32 and 1.5e-5 resolution,
/// far below any measurable PRNU.
mod gain_q16 {
    use base64::Engine as _;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(gain: &[f32], s: S) -> Result<S::Ok, S::Error> {
        let mut bytes = Vec::with_capacity(gain.len() * 2);
        for &g in gain {
            let q = ((g - 1.0) * 65536.0).round().clamp(-32767.0, 32767.0) as i16;
            bytes.extend_from_slice(&q.to_le_bytes());
        }
        s.serialize_str(&base64::engine::general_purpose::STANDARD.encode(bytes))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        let text = String::deserialize(d)?;
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(text.as_bytes())
            .map_err(|e| serde::de::Error::custom(format!("pixel gain map: not base64 ({e})")))?;
        if bytes.len() % 2 != 0 {
            return Err(serde::de::Error::custom(format!(
                "pixel gain map: {} bytes, not a whole number of 16-bit values",
                bytes.len()
            )));
        }
        Ok(bytes
            .chunks_exact(2)
            .map(|b| 1.0 + f32::from(i16::from_le_bytes([b[0], b[1]])) / 65536.0)
            .collect())
    }
}

/// Where the pattern falls on the sensor: per row, the half-open column span `[start, end)` of
/// the projected field (empty spans for rows outside it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Illuminated {
    /// one span per NIR row
    pub row_spans: Vec<(u32, u32)>,
}

impl Illuminated {
    /// The whole sensor.
    pub fn full(w: usize, h: usize) -> Self {
        Self { row_spans: vec![(0, w as u32); h] }
    }

    /// Fraction of the `w × h` sensor's pixels inside the row spans.
    pub fn area_fraction(&self, w: usize, h: usize) -> f64 {
        let area: u64 = self.row_spans.iter().map(|&(a, b)| u64::from(b.saturating_sub(a))).sum();
        area as f64 / (w * h).max(1) as f64
    }

    /// Whether the window `[x0, x0 + n) × [y0, y0 + n)` lies inside the projected field.
    pub fn contains_window(&self, x0: usize, y0: usize, n: usize) -> bool {
        (y0..y0 + n)
            .all(|y| self.row_spans.get(y).is_some_and(|&(a, b)| x0 as u32 >= a && (x0 + n) as u32 <= b))
    }
}

/// Contrast-to-vergence curves of one pattern in one sub-range, per field zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatternCalibration {
    /// pattern id (index into the projector config)
    pub pattern_id: u16,
    /// measured phase maps, one per shift used
    pub shifts: Vec<ShiftCalibration>,
    /// field zones across x
    pub zones_x: usize,
    /// field zones across y
    pub zones_y: usize,
    /// curve per zone (row-major), `None` where the captures did not give a monotone curve
    pub curves: Vec<Option<Curve>>,
    /// depth interval covered by the curves, metres (min over zones, max over zones)
    pub depth_range_m: (f64, f64),
    /// window the curves were measured with, pixels
    pub window_px: usize,
    /// which grating focuses farther: "x" or "y" (the ordinary meridian's grating)
    pub ordinary_grating: String,
    /// relative DC level across the field
    pub flat_field: FlatField,
    /// extent of the projected field on the sensor
    pub illuminated: Illuminated,
}

/// One sub-range (tunable-lens state).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SubrangeCalibration {
    /// sub-range index of the RawFrames
    pub subrange: u8,
    /// median lens power seen in the captures, diopters
    pub lens_power_dpt: f64,
    /// patterns used in this sub-range
    pub patterns: Vec<PatternCalibration>,
}

/// A whole calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// always [`FORMAT`]
    pub format: String,
    /// file version
    pub version: u32,
    /// free text: what made it, from which input
    pub source: String,
    /// sensor geometry
    pub sensor: SensorGeometry,
    /// noise model for σ
    pub noise: NoiseModel,
    /// distances of the flat targets used, metres
    pub target_distances_m: Vec<f64>,
    /// per sub-range
    pub subranges: Vec<SubrangeCalibration>,
    /// the pixels' gain map, when calibration measured a non-uniformity worth correcting
    /// (absent in files written before it was measured)
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pixel_gain: Option<PixelGain>,
}

impl Calibration {
    /// Write as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), DepthError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| DepthError::CalibrationFile {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        std::fs::write(path, text)
            .map_err(|source| DepthError::Io { path: path.display().to_string(), source })
    }

    /// Read and check format and version.
    pub fn load(path: &Path) -> Result<Self, DepthError> {
        let p = path.display().to_string();
        let text =
            std::fs::read_to_string(path).map_err(|source| DepthError::Io { path: p.clone(), source })?;
        Self::from_json(&text).map_err(|reason| DepthError::CalibrationFile { path: p, reason })
    }

    /// Parse from JSON text; the error says what is wrong.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not a calibration file (JSON: {e})"))?;
        match v.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            other => return Err(format!("format is {other:?}, expected {FORMAT:?}")),
        }
        match v.get("version").and_then(|f| f.as_u64()) {
            Some(x) if x == u64::from(VERSION) => {}
            other => {
                return Err(format!(
                    "version {other:?} is not supported by this coax (reads version {VERSION})"
                ));
            }
        }
        let cal: Self = serde_json::from_value(v).map_err(|e| format!("malformed calibration: {e}"))?;
        if let Some(g) = &cal.pixel_gain {
            let (w, h) = (cal.sensor.nir_width(), cal.sensor.nir_height());
            if (g.width, g.height) != (w, h) || g.gain.len() != w * h {
                return Err(format!(
                    "pixel gain map is {}x{} with {} values; the sensor's NIR grid is {w}x{h}",
                    g.width,
                    g.height,
                    g.gain.len()
                ));
            }
            if !(g.rms.is_finite()
                && g.rms >= 0.0
                && g.measurement_rms.is_finite()
                && g.measurement_rms >= 0.0)
            {
                return Err(format!(
                    "pixel gain map: rms {} and measurement rms {} must be finite and ≥ 0",
                    g.rms, g.measurement_rms
                ));
            }
        }
        for s in &cal.subranges {
            for p in &s.patterns {
                let ff = &p.flat_field;
                if ff.tiles_x == 0
                    || ff.tiles_y == 0
                    || ff.tile_px == 0
                    || ff.gain.len() != ff.tiles_x * ff.tiles_y
                {
                    return Err(format!(
                        "sub-range {} pattern {}: flat field has {} gains for {}x{} tiles",
                        s.subrange,
                        p.pattern_id,
                        ff.gain.len(),
                        ff.tiles_x,
                        ff.tiles_y
                    ));
                }
                if p.illuminated.row_spans.len() != cal.sensor.nir_height() {
                    return Err(format!(
                        "sub-range {} pattern {}: {} illuminated-row spans for {} NIR rows",
                        s.subrange,
                        p.pattern_id,
                        p.illuminated.row_spans.len(),
                        cal.sensor.nir_height()
                    ));
                }
                if p.curves.len() != p.zones_x * p.zones_y || p.zones_x == 0 || p.zones_y == 0 {
                    return Err(format!(
                        "sub-range {} pattern {}: {} curves for a {}x{} zone grid",
                        s.subrange,
                        p.pattern_id,
                        p.curves.len(),
                        p.zones_x,
                        p.zones_y
                    ));
                }
                for (zone, c) in p.curves.iter().enumerate() {
                    if let Some(c) = c
                        && let Err(why) = c.check()
                    {
                        return Err(format!(
                            "sub-range {} pattern {} zone {zone}: {why}",
                            s.subrange, p.pattern_id
                        ));
                    }
                }
            }
        }
        Ok(cal)
    }

    /// The calibration of (sub-range, pattern), if any.
    pub fn pattern(&self, subrange: u8, pattern_id: u16) -> Option<&PatternCalibration> {
        self.subranges
            .iter()
            .find(|s| s.subrange == subrange)
            .and_then(|s| s.patterns.iter().find(|p| p.pattern_id == pattern_id))
    }

    /// "sub-range 0: patterns [0 (shifts 0,1,2)], ..." for error messages.
    pub fn describe(&self) -> String {
        self.subranges
            .iter()
            .map(|s| {
                let pats: Vec<String> = s
                    .patterns
                    .iter()
                    .map(|p| {
                        let sh: Vec<String> = p.shifts.iter().map(|x| x.shift.to_string()).collect();
                        format!("{} (shifts {})", p.pattern_id, sh.join(","))
                    })
                    .collect();
                format!("sub-range {}: patterns [{}]", s.subrange, pats.join(", "))
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Bilinear weights of the (up to) four field zones around a point.
pub fn zone_weights(
    x: f64,
    y: f64,
    width: usize,
    height: usize,
    zones_x: usize,
    zones_y: usize,
) -> [(usize, f64); 4] {
    let zx = (x / width as f64 * zones_x as f64 - 0.5).clamp(0.0, (zones_x - 1) as f64);
    let zy = (y / height as f64 * zones_y as f64 - 0.5).clamp(0.0, (zones_y - 1) as f64);
    let (ix, iy) = (zx.floor() as usize, zy.floor() as usize);
    let (ix1, iy1) = ((ix + 1).min(zones_x - 1), (iy + 1).min(zones_y - 1));
    let (ax, ay) = (zx - ix as f64, zy - iy as f64);
    [
        (iy * zones_x + ix, (1.0 - ax) * (1.0 - ay)),
        (iy * zones_x + ix1, ax * (1.0 - ay)),
        (iy1 * zones_x + ix, (1.0 - ax) * ay),
        (iy1 * zones_x + ix1, ax * ay),
    ]
}
