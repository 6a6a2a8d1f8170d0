//! The 2×2 RGB-NIR mosaic of contract v1: checking a raw frame and splitting it into planes.
//!
//! Layout "RGBN": R at (row 0, col 0), G at (0, 1), B at (1, 0), NIR at (1, 1) of every 2×2 cell,
//! so NIR pixel (u, v) is the cell at raw columns 2u..2u+1, rows 2v..2v+1, and the RGB of that
//! cell is co-registered with it (no parallax, no registration step).

use crate::error::DepthError;
use coax_msgs::coax_msgs::RawFrame;

/// Where each channel sits in the 2×2 cell, as (row, col) offsets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MosaicLayout {
    /// red
    pub r: (usize, usize),
    /// green
    pub g: (usize, usize),
    /// blue
    pub b: (usize, usize),
    /// near infrared
    pub nir: (usize, usize),
}

impl MosaicLayout {
    /// Parse a row-major 4-letter layout such as "RGBN".
    pub fn parse(text: &str) -> Result<Self, DepthError> {
        let bad = || DepthError::BadMosaic { mosaic: text.to_owned() };
        let chars: Vec<char> = text.chars().collect();
        if chars.len() != 4 {
            return Err(bad());
        }
        let find = |c: char| {
            chars.iter().position(|x| x.eq_ignore_ascii_case(&c)).map(|i| (i / 2, i % 2)).ok_or_else(bad)
        };
        let layout = Self { r: find('R')?, g: find('G')?, b: find('B')?, nir: find('N')? };
        Ok(layout)
    }
}

/// A raw frame checked against the contract, with its samples as u16.
#[derive(Debug, Clone)]
pub struct RawMosaic {
    /// raw columns
    pub width: usize,
    /// raw rows
    pub height: usize,
    /// significant bits
    pub bit_depth: u8,
    /// channel positions
    pub layout: MosaicLayout,
    /// row-major samples
    pub samples: Vec<u16>,
}

impl RawMosaic {
    /// Validate a RawFrame's image (encoding, size, step, even dimensions, bit depth, mosaic).
    pub fn from_raw_frame(frame: &RawFrame) -> Result<Self, DepthError> {
        let img = &frame.image;
        if img.encoding != "mono16" {
            return Err(DepthError::BadImage {
                sequence: frame.sequence,
                reason: format!("encoding is {:?}, contract v1 requires \"mono16\"", img.encoding),
            });
        }
        let layout = MosaicLayout::parse(&frame.mosaic)?;
        if !(1..=16).contains(&frame.bit_depth) {
            return Err(DepthError::BadImage {
                sequence: frame.sequence,
                reason: format!("bit_depth {} is outside 1..=16", frame.bit_depth),
            });
        }
        let samples = coax_msgs::image::mono16_samples(img)
            .map_err(|e| DepthError::BadImage { sequence: frame.sequence, reason: e.to_string() })?;
        let (width, height) = (img.width as usize, img.height as usize);
        if width % 2 != 0 || height % 2 != 0 || width == 0 || height == 0 {
            return Err(DepthError::BadImage {
                sequence: frame.sequence,
                reason: format!("mosaic image {width}x{height} must have even, non-zero dimensions"),
            });
        }
        Ok(Self { width, height, bit_depth: frame.bit_depth, layout, samples })
    }

    /// NIR channel width.
    pub fn nir_width(&self) -> usize {
        self.width / 2
    }

    /// NIR channel height.
    pub fn nir_height(&self) -> usize {
        self.height / 2
    }

    /// The largest sample value the ADC can produce (clipped samples sit here).
    pub fn max_value(&self) -> u16 {
        ((1u32 << self.bit_depth) - 1) as u16
    }

    /// Extract the NIR plane as f32 (row-major, `nir_width × nir_height`).
    pub fn nir_plane(&self) -> Vec<f32> {
        let mut out = vec![0.0f32; self.nir_width() * self.nir_height()];
        self.nir_into(&mut out);
        out
    }

    /// Extract the NIR plane into a preallocated buffer.
    pub fn nir_into(&self, out: &mut [f32]) {
        let (dr, dc) = self.layout.nir;
        let w = self.nir_width();
        assert_eq!(out.len(), w * self.nir_height(), "NIR buffer size");
        for (v, row_out) in out.chunks_exact_mut(w).enumerate() {
            let row = &self.samples[(2 * v + dr) * self.width..][..self.width];
            for (o, pair) in row_out.iter_mut().zip(row.chunks_exact(2)) {
                *o = f32::from(pair[dc]);
            }
        }
    }

    /// Interleaved 8-bit RGB of every cell (`nir_width × nir_height × 3`), scaled from `bit_depth`.
    pub fn rgb8(&self) -> Vec<u8> {
        let w = self.nir_width();
        let shift = i32::from(self.bit_depth) - 8;
        let to8 = |s: u16| -> u8 {
            if shift >= 0 { (s >> shift).min(255) as u8 } else { (s << (-shift)).min(255) as u8 }
        };
        let mut out = Vec::with_capacity(w * self.nir_height() * 3);
        for v in 0..self.nir_height() {
            for u in 0..w {
                let at = |(dr, dc): (usize, usize)| self.samples[(2 * v + dr) * self.width + 2 * u + dc];
                out.push(to8(at(self.layout.r)));
                out.push(to8(at(self.layout.g)));
                out.push(to8(at(self.layout.b)));
            }
        }
        out
    }
}
