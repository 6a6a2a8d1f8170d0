//! Coverage feedback: which sub-ranges the scene occupies, for skipping the ones it does not need.

use crate::fuse::DepthMap;

/// Occupancy of each sub-range in the latest maps.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// sub-range indices, in the order of the other fields
    pub subranges: Vec<u8>,
    /// fraction of pixels with valid depth from that sub-range
    pub occupancy: Vec<f32>,
    /// fraction of pixels with pattern signal but no valid depth in that sub-range
    pub signal_without_depth: Vec<f32>,
    /// histogram of valid depth per sub-range: `bins` pixel counts over [0, max_depth_m)
    pub histograms: Vec<Vec<u32>>,
    /// histogram upper edge, metres
    pub max_depth_m: f32,
}

impl Coverage {
    /// Sub-ranges worth visiting: those whose occupancy or signal-without-depth fraction exceeds
    /// `min_fraction` (a sub-range with only signal but no depth may hold a surface just outside
    /// its calibrated interval, so it is kept too).
    pub fn needed(&self, min_fraction: f32) -> Vec<u8> {
        self.subranges
            .iter()
            .zip(self.occupancy.iter().zip(&self.signal_without_depth))
            .filter(|(_, (o, s))| **o > min_fraction || **s > min_fraction)
            .map(|(s, _)| *s)
            .collect()
    }
}

/// Coverage from per-sub-range maps and their signal-pixel counts.
pub fn coverage_from_maps(maps: &[(&DepthMap, u32)], bins: usize, max_depth_m: f32) -> Coverage {
    let mut c = Coverage {
        subranges: Vec::new(),
        occupancy: Vec::new(),
        signal_without_depth: Vec::new(),
        histograms: Vec::new(),
        max_depth_m,
    };
    for (m, signal_pixels) in maps {
        let layout = m.layout();
        let n = (m.width * m.height).max(1) as f32;
        let mut hist = vec![0u32; bins.max(1)];
        let mut valid = 0u32;
        for (cell, &z) in m.depth_m.iter().enumerate() {
            if z.is_finite() {
                let px = layout.block_pixels(cell) as u32;
                valid += px;
                let b = ((z / max_depth_m) * bins as f32) as usize;
                if let Some(slot) = hist.get_mut(b) {
                    *slot += px;
                }
            }
        }
        c.subranges.push(m.subrange);
        c.occupancy.push(valid as f32 / n);
        c.signal_without_depth.push(signal_pixels.saturating_sub(valid) as f32 / n);
        c.histograms.push(hist);
    }
    c
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn empty_subranges_are_not_needed() {
        let a = DepthMap {
            subrange: 0,
            stamp_ns: 0,
            width: 4,
            height: 1,
            stride_px: 1,
            depth_m: vec![0.4; 4],
            sigma_m: vec![0.01; 4],
        };
        let b = DepthMap {
            subrange: 1,
            stamp_ns: 0,
            width: 4,
            height: 1,
            stride_px: 1,
            depth_m: vec![f32::NAN; 4],
            sigma_m: vec![f32::NAN; 4],
        };
        let c = coverage_from_maps(&[(&a, 4), (&b, 0)], 10, 3.0);
        assert_eq!(c.occupancy, vec![1.0, 0.0]);
        assert_eq!(c.needed(0.01), vec![0]);
        assert_eq!(c.histograms[0][1], 4); // 0.4 m in bin [0.3, 0.6)
        let c = coverage_from_maps(&[(&a, 4), (&b, 2)], 10, 3.0);
        assert_eq!(c.needed(0.01), vec![0, 1], "signal without depth keeps a sub-range");
    }
}
