//! The offline/in-process depth pipeline: RawFrames in, merged depth + σ + coloured cloud + RGB
//! out, one set per sensor cycle. `coax depth`, `coax run` and `coax bench` drive this same code
//! (and the live nodes use the same estimator and merger libraries).
//!
//! A cycle ends when the sub-range sequence wraps (a frame of a sub-range already seen in the
//! current cycle arrives) or the input ends. Per sub-range the cycle's frames are estimated
//! multi-shot when they hold ≥ 3 distinct phase shifts of one pattern (texture-robust),
//! single-shot otherwise; dark frames (pattern 65535) give the RGB image.

use coax_depth::Estimator;
use coax_depth::mosaic::RawMosaic;
use coax_merge::{DepthMap, FusedDepth, Merger, MergerConfig, PinholeModel, points_from_fused};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::sensor_msgs::{Image, PointCloud2};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics::FRAME_OPTICAL;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How frames of one sub-range become depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum Mode {
    /// multi-shot when a cycle holds ≥ 3 shifts of the pattern, else single-shot
    Auto,
    /// every frame on its own (the latest per sub-range is merged)
    Single,
    /// only complete phase-shift sets
    Multi,
}

/// One merged cycle.
#[derive(Debug, Clone)]
pub struct CycleOutput {
    /// stamp of the newest frame used, ns
    pub stamp_ns: u64,
    /// fused depth and σ (per estimator output cell)
    pub fused: FusedDepth,
    /// interleaved RGB of the cycle (NIR resolution)
    pub rgb: Vec<u8>,
    /// camera sequence numbers used
    pub sequences: (u64, u64),
    /// frames that failed and were skipped, with the reason
    pub skipped: Vec<String>,
    /// estimator time spent on this cycle's frames
    pub estimate_time: Duration,
    /// raw frames estimated (dark frames excluded)
    pub frames_estimated: usize,
}

impl CycleOutput {
    /// `/coax/depth/image`
    pub fn depth_image(&self) -> Image {
        self.fused.depth_msg(Header::new(self.stamp_ns, FRAME_OPTICAL))
    }
    /// `/coax/depth/sigma`
    pub fn sigma_image(&self) -> Image {
        self.fused.sigma_msg(Header::new(self.stamp_ns, FRAME_OPTICAL))
    }
    /// `/coax/camera/color/image_raw`
    pub fn color_image(&self) -> Image {
        let h = Header::new(self.stamp_ns, FRAME_OPTICAL);
        coax_msgs::image::rgb8(h, self.width() as u32, self.height() as u32, self.rgb.clone())
    }
    /// `/coax/points`
    pub fn points(&self, model: &PinholeModel) -> PointCloud2 {
        let h = Header::new(self.stamp_ns, FRAME_OPTICAL);
        points_from_fused(h, &self.fused, &self.rgb, model)
    }
    /// NIR columns.
    pub fn width(&self) -> usize {
        self.fused.width()
    }
    /// NIR rows.
    pub fn height(&self) -> usize {
        self.fused.height()
    }
}

/// The merger's view of an estimator result.
pub fn depth_map(r: coax_depth::SubrangeResult) -> DepthMap {
    DepthMap {
        subrange: r.subrange,
        stamp_ns: r.stamp_ns,
        width: r.width,
        height: r.height,
        stride_px: r.stride_px,
        depth_m: r.depth_m,
        sigma_m: r.sigma_m,
    }
}

/// The pipeline state.
#[derive(Debug)]
pub struct Pipeline {
    est: Estimator,
    merger: Merger,
    mode: Mode,
    /// this cycle's frames per sub-range
    cycle: BTreeMap<u8, Vec<RawFrame>>,
    order: Vec<u8>,
    rgb: Option<Vec<u8>>,
    skipped: Vec<String>,
}

impl Pipeline {
    /// A pipeline over an estimator.
    pub fn new(est: Estimator, merger: MergerConfig, mode: Mode) -> Self {
        Self {
            est,
            merger: Merger::new(merger),
            mode,
            cycle: BTreeMap::new(),
            order: Vec::new(),
            rgb: None,
            skipped: Vec::new(),
        }
    }

    /// Feed a frame; returns a merged cycle when this frame starts a new one.
    pub fn push(&mut self, frame: RawFrame) -> Option<CycleOutput> {
        let s = frame.subrange;
        let wraps = self.order.last().is_some_and(|&last| last != s && self.cycle.contains_key(&s));
        let out = if wraps { self.finish_cycle() } else { None };
        if self.order.last() != Some(&s) {
            self.order.push(s);
        }
        self.cycle.entry(s).or_default().push(frame);
        out
    }

    /// Merge what is pending (end of input).
    pub fn flush(&mut self) -> Option<CycleOutput> {
        self.finish_cycle()
    }

    fn finish_cycle(&mut self) -> Option<CycleOutput> {
        let frames = std::mem::take(&mut self.cycle);
        self.order.clear();
        if frames.is_empty() {
            return None;
        }
        let t0 = Instant::now();
        let mut estimated = 0;
        let (mut seq_lo, mut seq_hi, mut stamp) = (u64::MAX, 0u64, 0u64);
        let mut rgb_src: Option<&RawFrame> = None;
        for (sub, list) in &frames {
            for f in list {
                seq_lo = seq_lo.min(f.sequence);
                seq_hi = seq_hi.max(f.sequence);
                stamp = stamp.max(f.header.stamp.as_nanos());
            }
            // RGB from a dark frame when there is one (no NIR pattern leaks into it at all); the
            // last sub-range's choice is the one converted, once per cycle.
            rgb_src =
                list.iter().find(|f| f.pattern_id == RawFrame::PATTERN_DARK).or(list.last()).or(rgb_src);
            let lit: Vec<&RawFrame> =
                list.iter().filter(|f| f.pattern_id != RawFrame::PATTERN_DARK).collect();
            let results = self.estimate_subrange(*sub, &lit, &mut estimated);
            for r in results {
                if let Err(e) = self.merger.push(depth_map(r)) {
                    self.skipped.push(e.to_string());
                }
            }
        }
        if let Some(f) = rgb_src {
            match RawMosaic::from_raw_frame(f) {
                Ok(m) => self.rgb = Some(m.rgb8()),
                Err(e) => self.skipped.push(e.to_string()),
            }
        }
        let estimate_time = t0.elapsed();
        let fused = self.merger.fuse()?;
        let (w, h) = (fused.width(), fused.height());
        let rgb = self.rgb.clone().filter(|c| c.len() == w * h * 3).unwrap_or_else(|| vec![0; w * h * 3]);
        Some(CycleOutput {
            stamp_ns: stamp,
            fused,
            rgb,
            sequences: (seq_lo, seq_hi),
            skipped: std::mem::take(&mut self.skipped),
            estimate_time,
            frames_estimated: estimated,
        })
    }

    fn estimate_subrange(
        &mut self,
        _sub: u8,
        lit: &[&RawFrame],
        estimated: &mut usize,
    ) -> Vec<coax_depth::SubrangeResult> {
        let mut out = Vec::new();
        // Group by pattern; a complete shift set goes multi-shot.
        let mut by_pattern: BTreeMap<u16, Vec<&RawFrame>> = BTreeMap::new();
        for f in lit {
            by_pattern.entry(f.pattern_id).or_default().push(f);
        }
        for (_, mut set) in by_pattern {
            set.sort_by_key(|f| f.pattern_shift);
            set.dedup_by_key(|f| f.pattern_shift);
            let settled: Vec<&RawFrame> = set.iter().copied().filter(|f| f.lens_settled).collect();
            let multi = match self.mode {
                Mode::Single => false,
                Mode::Multi => true,
                Mode::Auto => settled.len() >= 3,
            };
            if multi {
                *estimated += settled.len();
                match self.est.estimate_multishot(&settled) {
                    Ok(r) => out.push(r),
                    Err(e) => self.skipped.push(e.to_string()),
                }
            } else {
                for f in set {
                    *estimated += 1;
                    match self.est.estimate(f) {
                        Ok(r) => out.push(r),
                        Err(e) => self.skipped.push(e.to_string()),
                    }
                }
            }
        }
        out
    }
}
