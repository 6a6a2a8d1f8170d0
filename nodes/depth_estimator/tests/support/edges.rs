//! Depth edges in a merged map against the simulator's truth: which pixels lie near a
//! discontinuity, the error statistics near and away from them, and the merged single- and
//! multi-shot maps of a scene (shared by the edges and real-scene tests).

use coax_depth_estimator::{Estimator, EstimatorConfig};
use coax_sim::{Scene, Simulator};
use coax_subrange_merger::{FusedDepth, Merger, MergerConfig};

/// Pixels within `radius` px of a truth discontinuity (neighbours differing by > 3 %, or one of
/// them without a surface).
pub fn near_edges(truth: &[f32], w: usize, h: usize, radius: usize) -> Vec<bool> {
    let jump = |a: f32, b: f32| a.is_finite() != b.is_finite() || (a - b).abs() > 0.03 * a.min(b);
    let mut edge = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            let z = truth[y * w + x];
            if (x + 1 < w && jump(z, truth[y * w + x + 1])) || (y + 1 < h && jump(z, truth[(y + 1) * w + x]))
            {
                edge[y * w + x] = true;
            }
        }
    }
    // square dilation: rows, then columns
    let dilate = |src: &[bool], along_x: bool| {
        let mut out = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                out[y * w + x] = if along_x {
                    (x.saturating_sub(radius)..=(x + radius).min(w - 1)).any(|k| src[y * w + k])
                } else {
                    (y.saturating_sub(radius)..=(y + radius).min(h - 1)).any(|k| src[k * w + x])
                };
            }
        }
        out
    };
    let rows = dilate(&edge, true);
    dilate(&rows, false)
}

#[derive(Debug, Default, Clone, Copy)]
pub struct EdgeStats {
    pub near_surface: usize,
    pub near_valid: usize,
    pub near_wrong: usize,
    pub near_within_2sigma: usize,
    pub away_surface: usize,
    pub away_valid: usize,
    pub away_wrong: usize,
    pub away_within_2sigma: usize,
}

impl EdgeStats {
    pub fn of(f: &FusedDepth, truth: &[f32]) -> Self {
        let (w, h) = (f.width(), f.height());
        let near = near_edges(truth, w, h, 12);
        let (depth, sigma) = (f.depth_image(), f.sigma_image());
        let mut s = Self::default();
        for i in 0..w * h {
            let t = truth[i];
            if !t.is_finite() {
                continue;
            }
            let (surface, valid, wrong, within) = if near[i] {
                (&mut s.near_surface, &mut s.near_valid, &mut s.near_wrong, &mut s.near_within_2sigma)
            } else {
                (&mut s.away_surface, &mut s.away_valid, &mut s.away_wrong, &mut s.away_within_2sigma)
            };
            *surface += 1;
            if depth[i].is_finite() {
                *valid += 1;
                let e = (depth[i] - t).abs();
                *wrong += usize::from(e > 0.05 * t);
                *within += usize::from(e <= 2.0 * sigma[i]);
            }
        }
        s
    }
    pub fn near_wrong_fraction(&self) -> f64 {
        self.near_wrong as f64 / self.near_valid.max(1) as f64
    }
    pub fn near_within_2sigma_fraction(&self) -> f64 {
        self.near_within_2sigma as f64 / self.near_valid.max(1) as f64
    }

    pub fn away_wrong_fraction(&self) -> f64 {
        self.away_wrong as f64 / self.away_valid.max(1) as f64
    }
    pub fn describe(&self) -> String {
        let pct = |a: usize, b: usize| 100.0 * a as f64 / b.max(1) as f64;
        format!(
            "near edges: {:.1} % valid, {:.2} % of valid wrong > 5 %, {:.1} % within 2σ | away: {:.1} % valid, {:.3} % wrong, {:.1} % within 2σ",
            pct(self.near_valid, self.near_surface),
            pct(self.near_wrong, self.near_valid),
            pct(self.near_within_2sigma, self.near_valid),
            pct(self.away_valid, self.away_surface),
            pct(self.away_wrong, self.away_valid),
            pct(self.away_within_2sigma, self.away_valid),
        )
    }
}

/// Every sub-range of `scene`, single-shot (shift 0) and multi-shot (every shift), each merged
/// with every fusion config of `fusions` (the same estimates).
pub fn merged(
    scene: Scene,
    seed: u64,
    fusions: &[MergerConfig],
) -> (Vec<(FusedDepth, FusedDepth)>, Vec<f32>) {
    let sensor = super::sensor();
    let mut est = Estimator::new(super::default_calibration(), EstimatorConfig::default()).unwrap();
    let mut sim = Simulator::new(sensor.clone(), scene, seed).unwrap();
    let truth = sim.truth_depth_m(0.0).to_vec();
    let mut mergers: Vec<(Merger, Merger)> =
        fusions.iter().map(|c| (Merger::new(c.clone()), Merger::new(c.clone()))).collect();
    for sub in 0..sensor.subranges.len() {
        let frames = super::shift_set(&mut sim, &sensor, sub, sub as f64);
        let one = super::for_merger(est.estimate(&frames[0]).unwrap());
        let refs: Vec<_> = frames.iter().collect();
        let set = super::for_merger(est.estimate_multishot(&refs).unwrap());
        for (single, multi) in &mut mergers {
            single.push(&one).unwrap();
            multi.push(&set).unwrap();
        }
    }
    (mergers.iter().map(|(s, m)| (s.fuse().unwrap(), m.fuse().unwrap())).collect(), truth)
}
