//! Coverage feedback: which sub-ranges the scene occupies, for skipping the ones it does not need.

use crate::fuse::HeldMap;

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

/// Share of the image by which a sub-range's signal without depth may exceed the depth other
/// sub-ranges measured and still count as explained by it (their fields and rejections differ
/// by a few %: 1.8 % for a 1.5 m wall seen by the near sub-range). An object smaller than this
/// in an unscheduled sub-range is found at its next revisit.
pub const EXPLAINED_MARGIN: f32 = 0.05;

impl Coverage {
    /// Sub-ranges worth visiting: those whose occupancy exceeds `min_fraction`, and those whose
    /// signal without depth does beyond what the other sub-ranges' depth explains (a sub-range
    /// with signal but no depth may hold a surface just outside its calibrated interval; but a
    /// far wall is seen by the near sub-ranges too, as signal without depth, and the far ones
    /// measure it). The other sub-ranges' depth is taken as their largest occupancy (they overlap
    /// and see the same surfaces), less [`EXPLAINED_MARGIN`] for what each one's field and
    /// rejections leave out.
    pub fn needed(&self, min_fraction: f32) -> Vec<u8> {
        let n = self.subranges.len();
        (0..n)
            .filter(|&i| {
                let explained = (0..n).filter(|&j| j != i).map(|j| self.occupancy[j]).fold(0.0f32, f32::max);
                let unexplained = self.signal_without_depth[i] - explained - EXPLAINED_MARGIN;
                self.occupancy[i] > min_fraction
                    || (self.signal_without_depth[i] > min_fraction && unexplained > min_fraction)
            })
            .map(|i| self.subranges[i])
            .collect()
    }
}

/// Coverage from the held per-sub-range maps (with their signal-pixel counts).
pub(crate) fn coverage_from_maps(maps: &[HeldMap], bins: usize, max_depth_m: f32) -> Coverage {
    let mut c = Coverage {
        subranges: Vec::new(),
        occupancy: Vec::new(),
        signal_without_depth: Vec::new(),
        histograms: Vec::new(),
        max_depth_m,
    };
    for m in maps {
        let (layout, signal_pixels) = (m.layout, m.signal_pixels);
        let n = (layout.width * layout.height).max(1) as f32;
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
    use crate::{Merger, MergerConfig};
    use coax_msgs::coax_msgs::SubrangeDepth;
    use coax_msgs::std_msgs::Header;

    fn msg(s: u8, z: f32, signal_pixels: u32) -> SubrangeDepth {
        let sg = if z.is_finite() { 0.01 } else { f32::NAN };
        SubrangeDepth {
            signal_pixels,
            ..SubrangeDepth::from_cells(Header::new(0, "f"), s, (4, 1, 1), &[z; 4], &[sg; 4])
        }
    }

    #[test]
    fn empty_subranges_are_not_needed() {
        let mut m = Merger::new(MergerConfig::default());
        m.push(&msg(0, 0.4, 4)).unwrap();
        m.push(&msg(1, f32::NAN, 0)).unwrap();
        let c = m.coverage(10, 3.0);
        assert_eq!(c.occupancy, vec![1.0, 0.0]);
        assert_eq!(c.needed(0.01), vec![0]);
        assert_eq!(c.histograms[0][1], 4); // 0.4 m in bin [0.3, 0.6)
        // signal without depth where sub-range 0 measured every pixel: its surface, out of range
        m.push(&msg(1, f32::NAN, 2)).unwrap();
        assert_eq!(m.coverage(10, 3.0).needed(0.01), vec![0], "signal explained by sub-range 0's depth");
        // signal without depth that no sub-range explains keeps its sub-range
        m.push(&msg(0, f32::NAN, 0)).unwrap();
        assert_eq!(m.coverage(10, 3.0).needed(0.01), vec![1], "signal without depth keeps a sub-range");
    }
}
