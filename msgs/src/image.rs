//! Helpers to build and read `sensor_msgs/Image` payloads for the encodings Coax uses.

use crate::ros::sensor_msgs::Image;
use crate::ros::std_msgs::Header;
use thiserror::Error;

/// An image message whose contents do not match its declared layout.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ImageLayoutError {
    /// The encoding is not the one expected.
    #[error("image encoding is {found:?}, expected {expected:?}")]
    Encoding {
        /// declared encoding
        found: String,
        /// expected encoding
        expected: &'static str,
    },
    /// `step`/`data` do not match width × height × bytes per pixel.
    #[error(
        "image {width}x{height} {encoding}: step {step} and {len} data bytes do not hold {bytes_per_pixel} bytes per pixel"
    )]
    Size {
        /// columns
        width: u32,
        /// rows
        height: u32,
        /// encoding
        encoding: String,
        /// declared step
        step: u32,
        /// data length
        len: usize,
        /// bytes per pixel of the encoding
        bytes_per_pixel: usize,
    },
    /// Big-endian sample data (Coax writes and reads little endian only).
    #[error("image data is big endian; only little-endian images are supported")]
    BigEndian,
}

fn check(img: &Image, encoding: &'static str, bpp: usize) -> Result<(), ImageLayoutError> {
    if img.encoding != encoding {
        return Err(ImageLayoutError::Encoding { found: img.encoding.clone(), expected: encoding });
    }
    if bpp > 1 && img.is_bigendian != 0 {
        return Err(ImageLayoutError::BigEndian);
    }
    let row = img.width as usize * bpp;
    let ok = (img.step as usize) >= row && img.data.len() == img.step as usize * img.height as usize;
    if !ok {
        return Err(ImageLayoutError::Size {
            width: img.width,
            height: img.height,
            encoding: img.encoding.clone(),
            step: img.step,
            len: img.data.len(),
            bytes_per_pixel: bpp,
        });
    }
    Ok(())
}

fn rows<'a>(img: &'a Image, bpp: usize) -> impl Iterator<Item = &'a [u8]> + 'a {
    let row = img.width as usize * bpp;
    img.data.chunks_exact(img.step.max(1) as usize).map(move |r| &r[..row])
}

/// Build a `mono16` image from samples (row-major, `width * height`).
pub fn mono16(header: Header, width: u32, height: u32, samples: &[u16]) -> Image {
    let mut data = Vec::with_capacity(samples.len() * 2);
    for s in samples {
        data.extend_from_slice(&s.to_le_bytes());
    }
    Image { header, height, width, encoding: "mono16".into(), is_bigendian: 0, step: width * 2, data }
}

/// Check that a `mono16` image is little endian and its `step`/`data` hold its rows, without
/// copying the samples (the zero-copy readers then index `data` row by row).
pub fn check_mono16(img: &Image) -> Result<(), ImageLayoutError> {
    check(img, "mono16", 2)
}

/// Read the samples of a `mono16` image.
pub fn mono16_samples(img: &Image) -> Result<Vec<u16>, ImageLayoutError> {
    check(img, "mono16", 2)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize);
    for r in rows(img, 2) {
        out.extend(r.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])));
    }
    Ok(out)
}

/// Build a `32FC1` image (metres for depth; NaN = no value).
pub fn float32(header: Header, width: u32, height: u32, values: &[f32]) -> Image {
    let mut data = vec![0u8; values.len() * 4];
    for (out, v) in data.chunks_exact_mut(4).zip(values) {
        out.copy_from_slice(&v.to_le_bytes());
    }
    Image { header, height, width, encoding: "32FC1".into(), is_bigendian: 0, step: width * 4, data }
}

/// Little-endian f32 values of packed bytes (a trailing partial value is ignored).
pub fn f32_le_values(bytes: &[u8]) -> Vec<f32> {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
}

/// Read the values of a `32FC1` image.
pub fn float32_values(img: &Image) -> Result<Vec<f32>, ImageLayoutError> {
    check(img, "32FC1", 4)?;
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize);
    for r in rows(img, 4) {
        out.extend(r.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])));
    }
    Ok(out)
}

/// Build an `rgb8` image from interleaved RGB bytes.
pub fn rgb8(header: Header, width: u32, height: u32, rgb: Vec<u8>) -> Image {
    Image { header, height, width, encoding: "rgb8".into(), is_bigendian: 0, step: width * 3, data: rgb }
}

/// Check an `rgb8` image and return its tightly packed bytes.
pub fn rgb8_bytes(img: &Image) -> Result<Vec<u8>, ImageLayoutError> {
    check(img, "rgb8", 3)?;
    Ok(rows(img, 3).flat_map(|r| r.iter().copied()).collect())
}

/// A pinhole CameraInfo without distortion. `principal_px` is in contract v1's convention (pixel
/// centres at u + 0.5); ROS and OpenCV put pixel centres at integers, so K holds cx − 0.5,
/// cy − 0.5 (511.5, 271.5 for the contract's 512, 272).
pub fn pinhole_camera_info(
    header: Header,
    width: u32,
    height: u32,
    (fx, fy): (f64, f64),
    principal_px: (f64, f64),
) -> crate::sensor_msgs::CameraInfo {
    let (cx, cy) = (principal_px.0 - 0.5, principal_px.1 - 0.5);
    crate::sensor_msgs::CameraInfo {
        header,
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        binning_x: 0,
        binning_y: 0,
        roi: crate::sensor_msgs::RegionOfInterest::default(),
    }
}
