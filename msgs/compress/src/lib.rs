//! Coax stream encoders for consumers on a thin link (a headset on Wi-Fi, Foxglove over the
//! internet): each turns a full-rate product into a `sensor_msgs/CompressedImage` that a
//! standard decoder reads. No transport here; the nodes call these only while someone
//! subscribes.
//!
//! - [`compressed_depth`]: `/coax/depth/image/compressedDepth` in ROS's
//!   `compressed_depth_image_transport` format — a 12-byte `ConfigHeader` then a 16-bit PNG
//!   ([`DepthCodec::Png`]) or RVL ([`DepthCodec::Rvl`]) of the depth in **millimetres in 16
//!   bits** (format `16UC1; compressedDepth png|rvl`: `16UC1` is REP 118's millimetre depth, which
//!   the plugin's decoder hands back as a `16UC1` image). 0 = no depth; depth ≥ 65.535 m is 0.
//! - [`png16_depth`]: `/coax/depth/image/compressed`, the same millimetres as a plain 16-bit
//!   grayscale PNG (format `16UC1; png compressed`, compressed_image_transport's spelling), which
//!   Foxglove's image panel decodes (it does not decode compressedDepth).
//! - [`jpeg_rgb`]: `/coax/camera/color/image_raw/compressed`, JPEG of an `rgb8` image (format
//!   `rgb8; jpeg compressed bgr8`, as compressed_image_transport writes it for rgb8 input).
//! - [`rvl`]: Wilson's RVL codec (run-length of zeros + variable-length zig-zag deltas).
//! - [`colormap`]: the Turbo colour map of the depth previews and the browser viewer.
#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod colormap;
pub mod rvl;

use coax_msgs::sensor_msgs::{CompressedImage, Image};
use coax_msgs::std_msgs::Header;
use image::ImageEncoder;
use image::codecs::jpeg::JpegEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};

/// Largest depth a 16-bit millimetre value holds, metres.
pub const DEPTH_MAX_M: f32 = 65.535;
/// Bytes of compressed_depth_image_transport's `ConfigHeader` before the PNG/RVL bytes.
pub const CONFIG_HEADER_BYTES: usize = 12;

/// Errors of the encoders: what is wrong with the input or the encoder's refusal.
#[derive(Debug, thiserror::Error)]
pub enum CompressError {
    /// The image's buffer does not hold `width × height` pixels of its encoding.
    #[error("{what}: {width}×{height} needs {expected} elements, got {got}")]
    Size {
        /// which input
        what: &'static str,
        /// pixels per row
        width: u32,
        /// rows
        height: u32,
        /// elements needed
        expected: usize,
        /// elements given
        got: usize,
    },
    /// The image has an encoding this encoder does not take.
    #[error("{what}: encoding {got:?}, expected {expected:?}")]
    Encoding {
        /// which input
        what: &'static str,
        /// encoding given
        got: String,
        /// encoding needed
        expected: &'static str,
    },
    /// An option out of range.
    #[error("{name} = {value}: {reason}")]
    Option {
        /// option name
        name: &'static str,
        /// value given
        value: i64,
        /// the allowed range
        reason: &'static str,
    },
    /// The image crate refused to encode.
    #[error("{codec} encoder: {source}")]
    Codec {
        /// codec name
        codec: &'static str,
        /// the image crate's error
        source: image::ImageError,
    },
}

/// Codec of the compressedDepth stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthCodec {
    /// 16-bit grayscale PNG at zlib level 1–9 (ROS's default is 1: the depth stream is large
    /// and level 1 is several times faster than 9 for a few percent of size).
    Png {
        /// zlib level 1 (fast) … 9 (small)
        level: u8,
    },
    /// RVL: several times faster than PNG at a similar size on smooth depth.
    Rvl,
}

impl DepthCodec {
    /// The name in the message's format field.
    pub fn name(self) -> &'static str {
        match self {
            DepthCodec::Png { .. } => "png",
            DepthCodec::Rvl => "rvl",
        }
    }
}

/// Depth in metres → millimetres in 16 bits: round to nearest, halves away from zero; NaN, ≤ 0
/// and anything that rounds above 65535 mm → 0. The product is taken in f64, where an f32 times
/// 1000 is exact, so the result is the same on every platform and in any other language.
pub fn depth_mm_from_m(depth_m: &[f32]) -> Vec<u16> {
    depth_m
        .iter()
        .map(|&d| {
            let mm = (f64::from(d) * 1000.0).round();
            // the comparison is false for NaN, which therefore maps to 0 as well
            if (1.0..=f64::from(u16::MAX)).contains(&mm) { mm as u16 } else { 0 }
        })
        .collect()
}

fn check_len(
    what: &'static str,
    width: u32,
    height: u32,
    bytes_per_px: usize,
    got: usize,
) -> Result<(), CompressError> {
    let expected = width as usize * height as usize * bytes_per_px;
    if expected != got {
        return Err(CompressError::Size { what, width, height, expected, got });
    }
    Ok(())
}

/// A 16-bit grayscale PNG of `samples` (row-major, `width × height`).
pub fn png16(samples: &[u16], width: u32, height: u32, level: u8) -> Result<Vec<u8>, CompressError> {
    check_len("png16 samples", width, height, 1, samples.len())?;
    if !(1..=9).contains(&level) {
        return Err(CompressError::Option {
            name: "png_level",
            value: i64::from(level),
            reason: "must be 1..=9",
        });
    }
    // PngEncoder takes 16-bit samples in native byte order and writes them big endian.
    let bytes: Vec<u8> = samples.iter().flat_map(|s| s.to_ne_bytes()).collect();
    let mut out = Vec::with_capacity(samples.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Level(level), FilterType::Up)
        .write_image(&bytes, width, height, image::ExtendedColorType::L16)
        .map_err(|source| CompressError::Codec { codec: "png", source })?;
    Ok(out)
}

/// `/coax/depth/image/compressedDepth` from a depth map in metres: format
/// `16UC1; compressedDepth <codec>`, data = `ConfigHeader` (format INV_DEPTH = 0 as i32, then two
/// f32 quantization parameters, unused for 16UC1 and written 0) + PNG, or + `u32 cols, u32 rows`
/// + RVL words.
pub fn compressed_depth(
    header: Header,
    width: u32,
    height: u32,
    depth_m: &[f32],
    codec: DepthCodec,
) -> Result<CompressedImage, CompressError> {
    check_len("depth", width, height, 1, depth_m.len())?;
    let mm = depth_mm_from_m(depth_m);
    let mut data = Vec::with_capacity(mm.len() / 2);
    data.extend_from_slice(&0i32.to_le_bytes());
    data.extend_from_slice(&0f32.to_le_bytes());
    data.extend_from_slice(&0f32.to_le_bytes());
    match codec {
        DepthCodec::Png { level } => data.extend_from_slice(&png16(&mm, width, height, level)?),
        DepthCodec::Rvl => {
            data.extend_from_slice(&width.to_le_bytes());
            data.extend_from_slice(&height.to_le_bytes());
            data.extend_from_slice(&rvl::encode(&mm));
        }
    }
    Ok(CompressedImage { header, format: format!("16UC1; compressedDepth {}", codec.name()), data })
}

/// `/coax/depth/image/compressed`: millimetres as a plain 16-bit grayscale PNG.
pub fn png16_depth(
    header: Header,
    width: u32,
    height: u32,
    depth_m: &[f32],
    level: u8,
) -> Result<CompressedImage, CompressError> {
    check_len("depth", width, height, 1, depth_m.len())?;
    let data = png16(&depth_mm_from_m(depth_m), width, height, level)?;
    Ok(CompressedImage { header, format: "16UC1; png compressed".into(), data })
}

/// `/coax/camera/color/image_raw/compressed`: JPEG of an `rgb8` image at `quality` 1–100.
pub fn jpeg_rgb(img: &Image, quality: u8) -> Result<CompressedImage, CompressError> {
    if img.encoding != "rgb8" {
        return Err(CompressError::Encoding {
            what: "color image",
            got: img.encoding.clone(),
            expected: "rgb8",
        });
    }
    if !(1..=100).contains(&quality) {
        return Err(CompressError::Option {
            name: "jpeg_quality",
            value: i64::from(quality),
            reason: "must be 1..=100",
        });
    }
    let (w, h) = (img.width, img.height);
    let row = w as usize * 3;
    if img.step as usize != row {
        return Err(CompressError::Size {
            what: "color image step",
            width: w,
            height: h,
            expected: row,
            got: img.step as usize,
        });
    }
    check_len("color image", w, h, 3, img.data.len())?;
    let mut out = Vec::with_capacity(img.data.len() / 8);
    JpegEncoder::new_with_quality(&mut out, quality)
        .encode(&img.data, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|source| CompressError::Codec { codec: "jpeg", source })?;
    Ok(CompressedImage { header: img.header.clone(), format: "rgb8; jpeg compressed bgr8".into(), data: out })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn millimetres_round_and_out_of_range_is_zero() {
        let d = [0.0005, 0.0015, 1.2344, 1.2346, f32::NAN, -1.0, 65.5349, 65.6, f32::INFINITY];
        assert_eq!(depth_mm_from_m(&d), vec![1, 2, 1234, 1235, 0, 0, 65535, 0, 0]);
    }

    #[test]
    fn compressed_depth_header_and_format() {
        let d = vec![1.0f32; 6];
        let m = compressed_depth(Header::new(5, "f"), 3, 2, &d, DepthCodec::Rvl).unwrap();
        assert_eq!(m.format, "16UC1; compressedDepth rvl");
        assert_eq!(&m.data[..12], &[0u8; 12]);
        assert_eq!(&m.data[12..20], &[3, 0, 0, 0, 2, 0, 0, 0]);
        assert_eq!(rvl::decode(&m.data[20..], 6).unwrap(), vec![1000u16; 6]);
        let p = compressed_depth(Header::new(5, "f"), 3, 2, &d, DepthCodec::Png { level: 1 }).unwrap();
        assert_eq!(p.format, "16UC1; compressedDepth png");
        assert_eq!(&p.data[12..20], b"\x89PNG\r\n\x1a\n");
    }

    #[test]
    fn bad_inputs_are_named() {
        let e = compressed_depth(Header::default(), 3, 2, &[1.0; 5], DepthCodec::Rvl).unwrap_err();
        assert!(e.to_string().contains("needs 6 elements, got 5"), "{e}");
        let img = coax_msgs::image::rgb8(Header::default(), 2, 1, vec![0; 5]);
        assert!(jpeg_rgb(&img, 80).unwrap_err().to_string().contains("needs 6 elements"));
        let img = coax_msgs::image::rgb8(Header::default(), 2, 1, vec![0; 6]);
        assert!(jpeg_rgb(&img, 0).unwrap_err().to_string().contains("jpeg_quality"));
        assert!(png16(&[0; 2], 2, 1, 10).unwrap_err().to_string().contains("png_level"));
    }
}
