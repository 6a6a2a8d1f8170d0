//! The 2×2 RGB-NIR mosaic of contract v1: checking a raw frame and splitting it into planes.
//! The estimator reads the NIR samples through it and the camera grabber the RGB ones: the one
//! place the layout and the RGB conversion are defined.
//!
//! Layout "RGBN": R at (row 0, col 0), G at (0, 1), B at (1, 0), NIR at (1, 1) of every 2×2 cell,
//! so NIR pixel (u, v) is the cell at raw columns 2u..2u+1, rows 2v..2v+1, and the RGB of that
//! cell is co-registered with it (no parallax, no registration step).

use crate::coax::RawFrame;

/// A raw frame or mosaic text that breaks capture contract v1.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MosaicError {
    /// The mosaic layout text is not a permutation of R, G, B, N.
    #[error("mosaic {mosaic:?} is not a 2x2 layout of R, G, B and N (e.g. \"RGBN\")")]
    BadLayout {
        /// the mosaic text
        mosaic: String,
    },
    /// The frame's image breaks the contract.
    #[error("raw frame {sequence}: {reason}")]
    BadImage {
        /// camera sequence number
        sequence: u64,
        /// what is wrong
        reason: String,
    },
}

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
    pub fn parse(text: &str) -> Result<Self, MosaicError> {
        let bad = || MosaicError::BadLayout { mosaic: text.to_owned() };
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

/// A raw frame checked against the contract: a zero-copy view of its little-endian samples
/// (the image bytes are read in place, row by row; a 4.5 MB copy per frame would cost as much as
/// the whole depth estimate is allowed to).
#[derive(Debug, Clone, Copy)]
pub struct RawMosaic<'a> {
    /// raw columns
    pub width: usize,
    /// raw rows
    pub height: usize,
    /// significant bits
    pub bit_depth: u8,
    /// channel positions
    pub layout: MosaicLayout,
    /// image bytes, `step` per row, little endian
    data: &'a [u8],
    /// bytes per row
    step: usize,
}

impl<'a> RawMosaic<'a> {
    /// Validate a RawFrame's image (encoding, size, step, even dimensions, bit depth, mosaic).
    pub fn from_raw_frame(frame: &'a RawFrame) -> Result<Self, MosaicError> {
        let img = &frame.image;
        if img.encoding != "mono16" {
            return Err(MosaicError::BadImage {
                sequence: frame.sequence,
                reason: format!("encoding is {:?}, contract v1 requires \"mono16\"", img.encoding),
            });
        }
        let layout = MosaicLayout::parse(&frame.mosaic)?;
        if !(1..=16).contains(&frame.bit_depth) {
            return Err(MosaicError::BadImage {
                sequence: frame.sequence,
                reason: format!("bit_depth {} is outside 1..=16", frame.bit_depth),
            });
        }
        crate::image::check_mono16(img)
            .map_err(|e| MosaicError::BadImage { sequence: frame.sequence, reason: e.to_string() })?;
        let (width, height) = (img.width as usize, img.height as usize);
        if width % 2 != 0 || height % 2 != 0 || width == 0 || height == 0 {
            return Err(MosaicError::BadImage {
                sequence: frame.sequence,
                reason: format!("mosaic image {width}x{height} must have even, non-zero dimensions"),
            });
        }
        Ok(Self {
            width,
            height,
            bit_depth: frame.bit_depth,
            layout,
            data: &img.data,
            step: img.step as usize,
        })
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

    /// The bytes of raw row `r` (2 per sample).
    fn raw_row(&self, r: usize) -> &'a [u8] {
        &self.data[r * self.step..][..2 * self.width]
    }

    /// Samples of channel `(dr, dc)` in mosaic row `v` from channel column `x_lo` on, written to
    /// `out` (as many as it holds). A sample above the bit depth's maximum (a device that lies
    /// about its bit depth) reads as that maximum: saturated, and within the range the exact
    /// sums are sized for.
    #[inline(always)]
    fn channel_span_into(&self, (dr, dc): (usize, usize), v: usize, x_lo: usize, out: &mut [u16]) {
        let row = &self.raw_row(2 * v + dr)[4 * x_lo..][..4 * out.len()];
        let max = self.max_value();
        // Each cell as one little-endian u32 word, the channel its low or high half: the
        // compiler turns that into a mask or shift and a pack (byte gathers compiled to slower
        // shuffles).
        let shift = 16 * dc as u32;
        let words = row.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        out.iter_mut().zip(words).for_each(|(o, word)| *o = ((word >> shift) as u16).min(max));
    }

    /// NIR samples of mosaic row `v` into `out` (`nir_width` long), clamped to the bit depth's
    /// maximum.
    #[inline(always)]
    pub fn nir_row_into(&self, v: usize, out: &mut [u16]) {
        self.channel_span_into(self.layout.nir, v, 0, out);
    }

    /// [`RawMosaic::nir_row_into`] for the NIR columns from `x_lo` on, as many as `out` holds.
    #[inline(always)]
    pub fn nir_span_into(&self, v: usize, x_lo: usize, out: &mut [u16]) {
        self.channel_span_into(self.layout.nir, v, x_lo, out);
    }

    /// Extract the NIR plane as f32 (row-major, `nir_width × nir_height`).
    pub fn nir_plane(&self) -> Vec<f32> {
        let mut out = vec![0.0f32; self.nir_width() * self.nir_height()];
        self.nir_into(&mut out);
        out
    }

    /// Extract the NIR plane into a preallocated buffer.
    pub fn nir_into(&self, out: &mut [f32]) {
        let w = self.nir_width();
        assert_eq!(out.len(), w * self.nir_height(), "NIR buffer size");
        let mut row = vec![0u16; w];
        for (v, row_out) in out.chunks_exact_mut(w).enumerate() {
            self.nir_row_into(v, &mut row);
            for (o, &s) in row_out.iter_mut().zip(&row) {
                *o = f32::from(s);
            }
        }
    }

    /// Interleaved 8-bit RGB of every cell (`nir_width × nir_height × 3`) under `scale`: linear,
    /// black level subtracted, each channel's white level mapped to 255.
    pub fn rgb8(&self, scale: &ColorScale) -> Vec<u8> {
        let w = self.nir_width();
        let gain = scale.white_dn.map(|white| if white > 0.0 { 255.0 / white } else { 0.0 });
        let black = scale.black_level_dn;
        let to8 = |s: u16, c: usize| ((f64::from(s) - black).max(0.0) * gain[c]).min(255.0) as u8;
        let mut out = vec![0u8; w * self.nir_height() * 3];
        let (mut r, mut g, mut b) = (vec![0u16; w], vec![0u16; w], vec![0u16; w]);
        for (v, out_row) in out.chunks_exact_mut(3 * w).enumerate() {
            self.channel_span_into(self.layout.r, v, 0, &mut r);
            self.channel_span_into(self.layout.g, v, 0, &mut g);
            self.channel_span_into(self.layout.b, v, 0, &mut b);
            for (u, px) in out_row.chunks_exact_mut(3).enumerate() {
                px.copy_from_slice(&[to8(r[u], 0), to8(g[u], 1), to8(b[u], 2)]);
            }
        }
        out
    }

    /// The `rgb8` image of this frame under `scale` (NIR resolution, co-registered with depth).
    pub fn color_image(
        &self,
        header: crate::std_msgs::Header,
        scale: &ColorScale,
    ) -> crate::sensor_msgs::Image {
        let (w, h) = (self.nir_width() as u32, self.nir_height() as u32);
        crate::image::rgb8(header, w, h, self.rgb8(scale))
    }
}

/// How raw R, G, B samples become 8-bit colour: the black level and, per channel, the level
/// (above black) that maps to 255. A fixed scale rather than a per-frame one keeps colours
/// comparable across frames and sub-ranges; per-channel white levels are the white balance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorScale {
    /// black level, DN
    pub black_level_dn: f64,
    /// R, G, B level above black that maps to 255, DN
    pub white_dn: [f64; 3],
}

impl ColorScale {
    /// The whole sample range of `bit_depth` bits, no black level, no white balance.
    pub fn full_range(bit_depth: u8) -> Self {
        let max = f64::from((1u32 << bit_depth.clamp(1, 16)) - 1);
        Self { black_level_dn: 0.0, white_dn: [max; 3] }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::image::mono16;
    use crate::ros::std_msgs::Header;

    /// Raw sample at raw (row, col): its position in the cell in the thousands, its cell in the
    /// units, and above the 12-bit maximum for one cell of each channel.
    fn sample(row: usize, col: usize) -> u16 {
        let (u, v) = (col / 2, row / 2);
        if (u, v) == (3, 1) {
            60000 + (2 * (row % 2) + col % 2) as u16
        } else {
            (1000 * (2 * (row % 2) + col % 2) + 10 * v + u) as u16
        }
    }

    /// Golden values: each channel of every layout comes from its place in the cell, as whole
    /// rows and as spans, and a sample above the bit depth reads as its maximum.
    #[test]
    fn channels_come_from_their_place_in_the_cell() {
        let (w, h) = (10, 6);
        let samples: Vec<u16> = (0..w * h).map(|k| sample(k / w, k % w)).collect();
        for mosaic in ["RGBN", "NRGB", "GNRB", "BGNR"] {
            let frame = RawFrame {
                header: Header::new(0, "f"),
                mosaic: mosaic.into(),
                bit_depth: 12,
                image: mono16(Header::new(0, "f"), w as u32, h as u32, &samples),
                ..Default::default()
            };
            let raw = RawMosaic::from_raw_frame(&frame).unwrap();
            let (dr, dc) = raw.layout.nir;
            let expect = |u: usize, v: usize| sample(2 * v + dr, 2 * u + dc).min(4095);
            for v in 0..h / 2 {
                let mut row = vec![0u16; w / 2];
                raw.nir_row_into(v, &mut row);
                assert_eq!(row, (0..w / 2).map(|u| expect(u, v)).collect::<Vec<_>>(), "{mosaic} row {v}");
                let mut span = vec![0u16; 3];
                raw.nir_span_into(v, 2, &mut span);
                assert_eq!(span, (2..5).map(|u| expect(u, v)).collect::<Vec<_>>(), "{mosaic} span {v}");
            }
            // black 100 DN, white 1024/2048/3072 DN above it: 255 · (s − 100) / white, floored
            // (whites whose 255/white is exact in binary, so the float path floors as integers do)
            let scale = ColorScale { black_level_dn: 100.0, white_dn: [1024.0, 2048.0, 4096.0] };
            let rgb = raw.rgb8(&scale);
            for (c, pos) in [raw.layout.r, raw.layout.g, raw.layout.b].into_iter().enumerate() {
                let got = rgb[3 * (w / 2 + 2) + c]; // NIR cell (2, 1)
                let s = u32::from(sample(2 + pos.0, 4 + pos.1).min(4095));
                let want = (255 * s.saturating_sub(100) / (1024 << c)).min(255);
                assert_eq!(u32::from(got), want, "{mosaic} channel {c}");
            }
        }
    }
}
