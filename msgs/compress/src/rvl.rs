//! RVL (A. D. Wilson, "Fast Lossless Depth Image Compression", ISS 2017), the byte layout
//! compressed_depth_image_transport's `RvlCodec` uses.
//!
//! The pixels are a sequence of runs: a count of zeros, a count of non-zeros, then each non-zero
//! as the zig-zag of its difference from the previous non-zero (`(d << 1) ^ (d >> 31)`). Every
//! number is written as 3-bit groups, least significant first, in 4-bit nibbles whose high bit
//! says "more follows". Nibbles fill 32-bit words from the most significant end; the words are
//! stored little endian (what the C++ codec's `int*` stores do on x86/ARM); a last partial word
//! is shifted up so its nibbles sit at the top.

/// Errors of the RVL decoder.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RvlError {
    /// The words end before `pixels` pixels were decoded.
    #[error("RVL data ends after {decoded} of {pixels} pixels")]
    Truncated {
        /// pixels decoded before the end
        decoded: usize,
        /// pixels expected
        pixels: usize,
    },
    /// A run reaches past the image.
    #[error("RVL run of {run} pixels at pixel {at} passes the image's {pixels} pixels")]
    Overrun {
        /// the run's length
        run: usize,
        /// where it starts
        at: usize,
        /// pixels expected
        pixels: usize,
    },
    /// A number longer than 32 bits (11 nibbles): not RVL.
    #[error("RVL number at word {word} longer than 32 bits")]
    Overlong {
        /// index of the 32-bit word where it was found
        word: usize,
    },
}

struct NibbleWriter {
    out: Vec<u8>,
    word: u32,
    nibbles: u32,
}

impl NibbleWriter {
    fn put(&mut self, mut value: u32) {
        loop {
            let mut nibble = value & 0x7;
            value >>= 3;
            if value != 0 {
                nibble |= 0x8;
            }
            self.word = (self.word << 4) | nibble;
            self.nibbles += 1;
            if self.nibbles == 8 {
                self.out.extend_from_slice(&self.word.to_le_bytes());
                self.word = 0;
                self.nibbles = 0;
            }
            if value == 0 {
                break;
            }
        }
    }

    fn finish(mut self) -> Vec<u8> {
        if self.nibbles > 0 {
            let w = self.word << (4 * (8 - self.nibbles));
            self.out.extend_from_slice(&w.to_le_bytes());
        }
        self.out
    }
}

/// RVL of 16-bit samples (0 = no depth).
pub fn encode(samples: &[u16]) -> Vec<u8> {
    let mut w = NibbleWriter { out: Vec::with_capacity(samples.len()), word: 0, nibbles: 0 };
    let mut previous = 0i32;
    let mut i = 0;
    while i < samples.len() {
        let zeros = samples[i..].iter().take_while(|&&s| s == 0).count();
        w.put(zeros as u32);
        i += zeros;
        let nonzeros = samples[i..].iter().take_while(|&&s| s != 0).count();
        w.put(nonzeros as u32);
        for &s in &samples[i..i + nonzeros] {
            let delta = i32::from(s) - previous;
            w.put(((delta << 1) ^ (delta >> 31)) as u32);
            previous = i32::from(s);
        }
        i += nonzeros;
    }
    w.finish()
}

struct NibbleReader<'a> {
    words: std::slice::ChunksExact<'a, u8>,
    word: u32,
    nibbles: u32,
    index: usize,
}

impl NibbleReader<'_> {
    fn get(&mut self) -> Option<Result<u32, RvlError>> {
        let mut value = 0u64;
        let mut shift = 0;
        loop {
            if self.nibbles == 0 {
                let c = self.words.next()?;
                self.word = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                self.nibbles = 8;
                self.index += 1;
            }
            let nibble = self.word >> 28;
            self.word <<= 4;
            self.nibbles -= 1;
            value |= u64::from(nibble & 0x7) << shift;
            shift += 3;
            if nibble & 0x8 == 0 {
                return Some(u32::try_from(value).map_err(|_| RvlError::Overlong { word: self.index }));
            }
            if shift > 33 {
                return Some(Err(RvlError::Overlong { word: self.index }));
            }
        }
    }
}

/// Decode `pixels` samples of RVL data (what [`encode`] wrote; trailing bytes are ignored, as
/// the C++ decoder does).
pub fn decode(data: &[u8], pixels: usize) -> Result<Vec<u16>, RvlError> {
    let mut r = NibbleReader { words: data.chunks_exact(4), word: 0, nibbles: 0, index: 0 };
    let mut out = Vec::with_capacity(pixels);
    let mut previous = 0i32;
    let truncated = |decoded| RvlError::Truncated { decoded, pixels };
    while out.len() < pixels {
        let zeros = r.get().ok_or_else(|| truncated(out.len()))?? as usize;
        if zeros > pixels - out.len() {
            return Err(RvlError::Overrun { run: zeros, at: out.len(), pixels });
        }
        out.resize(out.len() + zeros, 0);
        if out.len() == pixels {
            break;
        }
        let nonzeros = r.get().ok_or_else(|| truncated(out.len()))?? as usize;
        if nonzeros > pixels - out.len() {
            return Err(RvlError::Overrun { run: nonzeros, at: out.len(), pixels });
        }
        for _ in 0..nonzeros {
            let z = r.get().ok_or_else(|| truncated(out.len()))??;
            let delta = (z >> 1) as i32 ^ -((z & 1) as i32);
            let current = previous.wrapping_add(delta);
            out.push(current as u16);
            previous = current;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use proptest::prelude::*;

    /// Golden bytes worked out by hand from the algorithm: [0, 0, 5, 6] → zeros 2, nonzeros 2,
    /// zigzag(5) = 10, zigzag(1) = 2 → nibbles 2 | 2 | A(=2|8) 1 | 2 → 0x22A12000 padded.
    #[test]
    fn golden_words() {
        assert_eq!(encode(&[0, 0, 5, 6]), 0x22A1_2000u32.to_le_bytes().to_vec());
        assert_eq!(decode(&0x22A1_2000u32.to_le_bytes(), 4).unwrap(), vec![0, 0, 5, 6]);
        // empty image: no words at all
        assert!(encode(&[]).is_empty());
    }

    #[test]
    fn errors_name_the_problem() {
        assert_eq!(decode(&[], 3), Err(RvlError::Truncated { decoded: 0, pixels: 3 }));
        // zeros run of 2 for a 1-pixel image
        assert_eq!(
            decode(&0x2000_0000u32.to_le_bytes(), 1),
            Err(RvlError::Overrun { run: 2, at: 0, pixels: 1 })
        );
        assert!(matches!(decode(&[0xff; 8], 4), Err(RvlError::Overlong { .. })));
    }

    proptest! {
        #[test]
        fn round_trip(v in proptest::collection::vec(prop_oneof![Just(0u16), any::<u16>(), 900u16..1100], 0..600)) {
            prop_assert_eq!(decode(&encode(&v), v.len()).unwrap(), v);
        }

        #[test]
        fn garbage_never_panics(b in proptest::collection::vec(any::<u8>(), 0..64), n in 0usize..50) {
            let _ = decode(&b, n);
        }
    }
}
