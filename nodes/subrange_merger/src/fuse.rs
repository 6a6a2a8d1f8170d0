//! Inverse-variance fusion of per-sub-range depth maps.
//!
//! Per pixel, the valid estimates of the sub-ranges that are fresh (younger than `max_age_ns`
//! relative to the newest input) are fused when they agree within `agreement_sigma` combined
//! standard deviations; when they disagree, the pixel is "no depth": two confident answers that
//! contradict each other mean at least one of them is wrong, and a wrong depth is worse than none.

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A per-sub-range depth map (metres, NaN = none) with its σ.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// sub-range index
    pub subrange: u8,
    /// stamp, ns
    pub stamp_ns: u64,
    /// columns
    pub width: usize,
    /// rows
    pub height: usize,
    /// metres along the optical axis
    pub depth_m: Vec<f32>,
    /// one-sigma, metres
    pub sigma_m: Vec<f32>,
}

/// Merger knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergerConfig {
    /// inputs older than this relative to the newest are ignored (moving scenes), ns
    pub max_age_ns: u64,
    /// estimates agree when |z_i − z_j| ≤ this × sqrt(σ_i² + σ_j²)
    pub agreement_sigma: f64,
}

impl Default for MergerConfig {
    fn default() -> Self {
        Self { max_age_ns: 200_000_000, agreement_sigma: 3.0 }
    }
}

/// Why an input was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MergeError {
    /// The map's size differs from the others.
    #[error("depth map of sub-range {subrange} is {found}, the merger holds {expected}")]
    SizeMismatch {
        /// sub-range
        subrange: u8,
        /// size of the input
        found: String,
        /// size of the others
        expected: String,
    },
    /// depth/sigma buffers do not match width × height.
    #[error("depth map of sub-range {subrange}: {len} values for {width}x{height}")]
    BadBuffer {
        /// sub-range
        subrange: u8,
        /// buffer length
        len: usize,
        /// columns
        width: usize,
        /// rows
        height: usize,
    },
}

/// The fused map.
#[derive(Debug, Clone, PartialEq)]
pub struct FusedDepth {
    /// newest input stamp, ns
    pub stamp_ns: u64,
    /// columns
    pub width: usize,
    /// rows
    pub height: usize,
    /// metres, NaN = none
    pub depth_m: Vec<f32>,
    /// metres, NaN = none
    pub sigma_m: Vec<f32>,
    /// pixels where sub-ranges disagreed (rejected)
    pub conflicts: u32,
    /// pixels with depth
    pub valid_pixels: u32,
    /// sub-ranges that contributed
    pub used_subranges: Vec<u8>,
}

/// Holds the latest map of each sub-range.
#[derive(Debug, Clone, Default)]
pub struct Merger {
    cfg: MergerConfig,
    latest: Vec<DepthMap>,
}

impl Merger {
    /// A merger with knobs.
    pub fn new(cfg: MergerConfig) -> Self {
        Self { cfg, latest: Vec::new() }
    }

    /// Replace the latest map of its sub-range.
    pub fn push(&mut self, map: DepthMap) -> Result<(), MergeError> {
        let n = map.width * map.height;
        if map.depth_m.len() != n || map.sigma_m.len() != n {
            return Err(MergeError::BadBuffer {
                subrange: map.subrange,
                len: map.depth_m.len().min(map.sigma_m.len()),
                width: map.width,
                height: map.height,
            });
        }
        if let Some(o) = self.latest.iter().find(|m| m.subrange != map.subrange)
            && (o.width != map.width || o.height != map.height)
        {
            return Err(MergeError::SizeMismatch {
                subrange: map.subrange,
                found: format!("{}x{}", map.width, map.height),
                expected: format!("{}x{}", o.width, o.height),
            });
        }
        self.latest.retain(|m| m.subrange != map.subrange);
        self.latest.push(map);
        self.latest.sort_by_key(|m| m.subrange);
        Ok(())
    }

    /// The latest maps held.
    pub fn maps(&self) -> &[DepthMap] {
        &self.latest
    }

    /// Fuse the fresh maps (None when nothing is held).
    pub fn fuse(&self) -> Option<FusedDepth> {
        let newest = self.latest.iter().map(|m| m.stamp_ns).max()?;
        let fresh: Vec<&DepthMap> =
            self.latest.iter().filter(|m| newest.saturating_sub(m.stamp_ns) <= self.cfg.max_age_ns).collect();
        let first = fresh.first()?;
        let (w, h) = (first.width, first.height);
        Some(fuse_maps(&fresh, w, h, newest, self.cfg.agreement_sigma))
    }
}

/// Scalar fusion of `maps` (all w × h).
pub fn fuse_maps(maps: &[&DepthMap], w: usize, h: usize, stamp_ns: u64, k: f64) -> FusedDepth {
    let n = w * h;
    let mut depth = vec![f32::NAN; n];
    let mut sigma = vec![f32::NAN; n];
    let (mut conflicts, mut valid) = (0u32, 0u32);
    let k2 = (k * k) as f32;
    for px in 0..n {
        // Most pixels have one valid estimate: handle that without the pairwise check.
        let (mut sw, mut swz, mut count) = (0.0f32, 0.0f32, 0u32);
        let (mut zmin, mut zmax, mut smin_at_min, mut smin_at_max) =
            (f32::INFINITY, f32::NEG_INFINITY, 0.0, 0.0);
        let mut conflict = false;
        for m in maps {
            let (z, s) = (m.depth_m[px], m.sigma_m[px]);
            if !(z.is_finite() && s.is_finite() && s > 0.0) {
                continue;
            }
            if count > 0 {
                // Checked against the nearest and farthest estimates so far, the ones most likely to
                // disagree (exact for two sub-ranges, the common case of an overlap).
                for (zo, so) in [(zmin, smin_at_min), (zmax, smin_at_max)] {
                    let d = z - zo;
                    if d * d > k2 * (s * s + so * so) {
                        conflict = true;
                    }
                }
            }
            if z < zmin {
                zmin = z;
                smin_at_min = s;
            }
            if z > zmax {
                zmax = z;
                smin_at_max = s;
            }
            let wgt = 1.0 / (s * s);
            sw += wgt;
            swz += wgt * z;
            count += 1;
        }
        if conflict {
            conflicts += 1;
        } else if count > 0 {
            depth[px] = swz / sw;
            sigma[px] = 1.0 / sw.sqrt();
            valid += 1;
        }
    }
    FusedDepth {
        stamp_ns,
        width: w,
        height: h,
        depth_m: depth,
        sigma_m: sigma,
        conflicts,
        valid_pixels: valid,
        used_subranges: maps.iter().map(|m| m.subrange).collect(),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn map(s: u8, t: u64, z: &[f32], sg: &[f32]) -> DepthMap {
        DepthMap {
            subrange: s,
            stamp_ns: t,
            width: z.len(),
            height: 1,
            depth_m: z.to_vec(),
            sigma_m: sg.to_vec(),
        }
    }

    #[test]
    fn fuses_agreeing_and_rejects_disagreeing() {
        let mut m = Merger::new(MergerConfig::default());
        let nan = f32::NAN;
        m.push(map(0, 100, &[1.0, 1.0, nan, 0.5], &[0.01, 0.01, nan, 0.01])).unwrap();
        m.push(map(1, 110, &[1.01, 1.5, 2.0, nan], &[0.02, 0.02, 0.05, nan])).unwrap();
        let f = m.fuse().unwrap();
        // pixel 0: inverse-variance mean of 1.0 (σ .01) and 1.01 (σ .02): (1/1e-4 + 1.01/4e-4)/(1/1e-4+1/4e-4)
        let expect = (1.0 / 1e-4 + 1.01 / 4e-4) / (1.0 / 1e-4 + 1.0 / 4e-4);
        assert!((f.depth_m[0] as f64 - expect).abs() < 1e-6);
        assert!((f.sigma_m[0] as f64 - (1.0f64 / (1.0 / 1e-4 + 1.0 / 4e-4)).sqrt()).abs() < 1e-6);
        assert!(f.depth_m[1].is_nan(), "1.0±0.01 vs 1.5±0.02 disagree");
        assert_eq!(f.depth_m[2], 2.0);
        assert_eq!(f.depth_m[3], 0.5);
        assert_eq!((f.conflicts, f.valid_pixels), (1, 3));
    }

    #[test]
    fn stale_maps_are_ignored() {
        let mut m = Merger::new(MergerConfig { max_age_ns: 50, ..Default::default() });
        m.push(map(0, 0, &[1.0], &[0.01])).unwrap();
        m.push(map(1, 100, &[3.0], &[0.1])).unwrap();
        let f = m.fuse().unwrap();
        assert_eq!(f.depth_m[0], 3.0);
        assert_eq!(f.used_subranges, vec![1]);
    }

    #[test]
    fn size_mismatch_is_an_error() {
        let mut m = Merger::new(MergerConfig::default());
        m.push(map(0, 0, &[1.0, 2.0], &[0.1, 0.1])).unwrap();
        assert!(matches!(m.push(map(1, 0, &[1.0], &[0.1])), Err(MergeError::SizeMismatch { .. })));
        let bad = DepthMap {
            subrange: 2,
            stamp_ns: 0,
            width: 2,
            height: 1,
            depth_m: vec![1.0],
            sigma_m: vec![0.1],
        };
        assert!(matches!(m.push(bad), Err(MergeError::BadBuffer { .. })));
    }
}
