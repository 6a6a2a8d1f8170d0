//! The subrange_merger node's logic: `SubrangeDepth` (and the grabber's RGB image and camera info)
//! in; per merged cycle the depth and σ images, the organized XYZRGB cloud, the coverage per
//! sub-range and the `SubrangeSchedule` out. No zenoh, and time comes in with the inputs: the
//! node's `main`, `coax depth`, `coax bench` and an in-process launch drive this type.
//!
//! A cycle is complete when every sub-range of the current schedule has reported since the last
//! merge, or when a sub-range reports a second time (one that was scheduled never came: its
//! estimate failed or the lens skipped it). At start, such an incomplete cycle is held back
//! (its maps are kept, nothing is published) until every scheduled sub-range has reported once,
//! for at most `startup_wait_ns`: a sensor joined mid-sequence otherwise opens with a depth
//! image of one sub-range. Each product is built once per cycle, and only the
//! ones asked for ([`Wants`]): a cloud nobody subscribes to is never computed.

use crate::cloud::{PinholeModel, points_from_fused, points_from_fused_decimated};
use crate::coverage::Coverage;
use crate::fuse::{FusedDepth, MergeError, Merger, MergerConfig};
use coax_compress::DepthCodec;
use coax_msgs::coax_msgs::{SubrangeDepth, SubrangeSchedule};
use coax_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics::FRAME_OPTICAL;
use serde::{Deserialize, Serialize};

/// Sub-range scheduling: visit the sub-ranges the scene does not occupy less often.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// schedule at all (off: every sub-range every cycle)
    pub enabled: bool,
    /// a sub-range is needed when this fraction of the image has depth (or signal without
    /// depth) in it
    pub min_fraction: f32,
    /// a sub-range that is not needed is still visited every this many cycles, so a new object
    /// in it is found within that many cycles
    pub revisit_cycles: u32,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self { enabled: false, min_fraction: 0.005, revisit_cycles: 4 }
    }
}

/// Codec of `/coax/depth/image/compressedDepth`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CompressedDepthCodec {
    /// 16-bit PNG (what every compressed_depth_image_transport version decodes)
    Png,
    /// RVL: several times faster to encode and decode (compressed_depth_image_transport ≥ Humble)
    Rvl,
}

/// The streams for consumers on a thin link, each built only while subscribed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamsConfig {
    /// `/coax/depth/image/compressedDepth` codec: "png" or "rvl" (depth in millimetres, 16 bits)
    pub compressed_depth_codec: CompressedDepthCodec,
    /// zlib level of the PNG streams, 1 (fast, ROS's default) … 9 (small)
    pub png_level: u8,
    /// `/coax/points/decimated` keeps every this many pixels in both directions
    pub decimation_stride: u32,
}

impl Default for StreamsConfig {
    fn default() -> Self {
        Self { compressed_depth_codec: CompressedDepthCodec::Png, png_level: 1, decimation_stride: 4 }
    }
}

impl StreamsConfig {
    /// The compressedDepth codec with its level.
    pub fn depth_codec(&self) -> DepthCodec {
        match self.compressed_depth_codec {
            CompressedDepthCodec::Png => DepthCodec::Png { level: self.png_level },
            CompressedDepthCodec::Rvl => DepthCodec::Rvl,
        }
    }
}

/// The merger node's parameters (`config/subrange_merger.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergerNodeConfig {
    /// fusion knobs
    pub fusion: MergerConfig,
    /// the sensor's sub-range count (the sequence the lens runs when nothing is scheduled)
    pub subrange_count: u8,
    /// scheduling
    pub schedule: ScheduleConfig,
    /// coverage histogram bins over [0, coverage_max_depth_m)
    pub coverage_bins: usize,
    /// coverage histogram upper edge, metres
    pub coverage_max_depth_m: f32,
    /// compressed and decimated streams
    pub streams: StreamsConfig,
    /// at start, an incomplete cycle is not published until every scheduled sub-range has
    /// reported once, for at most this long after the first estimate (stamp time, ns; 0 =
    /// publish from the first estimate on)
    pub startup_wait_ns: u64,
}

impl Default for MergerNodeConfig {
    fn default() -> Self {
        Self {
            fusion: MergerConfig::default(),
            subrange_count: 3,
            schedule: ScheduleConfig::default(),
            coverage_bins: 32,
            coverage_max_depth_m: 4.0,
            streams: StreamsConfig::default(),
            startup_wait_ns: 5_000_000_000,
        }
    }
}

impl MergerNodeConfig {
    /// Check ranges; the error names the key and what is allowed.
    pub fn validate(&self) -> Result<(), String> {
        if self.subrange_count == 0 {
            return Err("subrange_count must be ≥ 1".into());
        }
        let f = self.schedule.min_fraction;
        if !(f.is_finite() && (0.0..1.0).contains(&f)) {
            return Err(format!("schedule.min_fraction must be in [0, 1), got {f}"));
        }
        if self.schedule.revisit_cycles == 0 {
            return Err("schedule.revisit_cycles must be ≥ 1".into());
        }
        if self.coverage_bins == 0 || self.coverage_bins > 4096 {
            return Err(format!("coverage_bins must be in 1..=4096, got {}", self.coverage_bins));
        }
        let m = self.coverage_max_depth_m;
        if !(m.is_finite() && m > 0.0) {
            return Err(format!("coverage_max_depth_m must be finite and > 0, got {m}"));
        }
        let st = &self.streams;
        if !(1..=9).contains(&st.png_level) {
            return Err(format!("streams.png_level must be in 1..=9, got {}", st.png_level));
        }
        if !(1..=64).contains(&st.decimation_stride) {
            return Err(format!("streams.decimation_stride must be in 1..=64, got {}", st.decimation_stride));
        }
        self.fusion.validate()
    }
}

/// One input of the merger.
#[derive(Debug, Clone)]
pub enum MergerInput {
    /// an estimate of one sub-range
    Depth(SubrangeDepth),
    /// the grabber's rgb8 image (NIR resolution), for the cloud's colour
    Color(Image),
    /// the grabber's camera model, for the cloud's geometry
    CameraInfo(CameraInfo),
}

/// Which products to build (the node sets these from its publishers' matching status).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wants {
    /// `/coax/depth/image`
    pub depth: bool,
    /// `/coax/depth/sigma`
    pub sigma: bool,
    /// `/coax/points`
    pub points: bool,
    /// `/coax/depth/image/compressedDepth`
    pub compressed_depth: bool,
    /// `/coax/depth/image/compressed` (16-bit PNG)
    pub depth_png: bool,
    /// `/coax/points/decimated`
    pub points_decimated: bool,
}

impl Wants {
    /// Every product.
    pub const ALL: Self = Self {
        depth: true,
        sigma: true,
        points: true,
        compressed_depth: true,
        depth_png: true,
        points_decimated: true,
    };
    /// The full-rate products only (depth, σ, cloud): what `coax depth` and `coax run` use.
    pub const RAW: Self = Self {
        depth: true,
        sigma: true,
        points: true,
        compressed_depth: false,
        depth_png: false,
        points_decimated: false,
    };
}

/// The products of one merged cycle, each built once.
#[derive(Debug, Clone)]
pub struct MergedCycle {
    /// the fused cells
    pub fused: FusedDepth,
    /// `/coax/depth/image` (when wanted)
    pub depth: Option<Image>,
    /// `/coax/depth/sigma` (when wanted)
    pub sigma: Option<Image>,
    /// `/coax/points` (when wanted)
    pub points: Option<PointCloud2>,
    /// `/coax/depth/image/compressedDepth` (when wanted)
    pub compressed_depth: Option<CompressedImage>,
    /// `/coax/depth/image/compressed` (when wanted)
    pub depth_png: Option<CompressedImage>,
    /// `/coax/points/decimated` (when wanted)
    pub points_decimated: Option<PointCloud2>,
    /// occupancy per sub-range
    pub coverage: Coverage,
    /// which sub-ranges to visit next
    pub schedule: SubrangeSchedule,
    /// camera sequences of the merged estimates (first, last)
    pub sequences: (u64, u64),
    /// the RGB image the cloud was coloured from (same size), if any
    pub color: Option<Image>,
}

impl MergedCycle {
    /// Header stamp of the products, ns (the newest estimate's).
    pub fn stamp_ns(&self) -> u64 {
        self.fused.stamp_ns
    }
}

/// Running totals for diagnostics.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MergerStats {
    /// estimates received
    pub estimates_in: u64,
    /// estimates refused (bad message, size mismatch)
    pub refused: u64,
    /// cycles merged
    pub cycles_out: u64,
    /// cycles that ended because a sub-range reported twice before the schedule was complete
    pub incomplete_cycles: u64,
    /// incomplete cycles at start not published (waiting for every sub-range's first estimate)
    pub held_back_cycles: u64,
    /// compressed streams that could not be encoded (the last reason is in `last_stream_error`)
    pub stream_errors: u64,
    /// why the last stream failed to encode
    pub last_stream_error: String,
}

/// The subrange_merger node's logic.
#[derive(Debug)]
pub struct SubrangeMergerNode {
    cfg: MergerNodeConfig,
    merger: Merger,
    model: PinholeModel,
    /// the latest RGB images (oldest first): a cycle is coloured from the newest one taken
    /// before its newest estimate, so the colour does not depend on which message came first
    rgb: std::collections::VecDeque<Image>,
    /// sub-ranges reported since the last merge
    cycle: Vec<u8>,
    sequences: (u64, u64),
    /// the schedule in force, and the cycles since each sub-range was last scheduled
    schedule: Vec<u8>,
    since_visit: Vec<u32>,
    /// stamp of the first estimate, and whether a cycle has been published since
    first_stamp_ns: Option<u64>,
    started: bool,
    stats: MergerStats,
}

impl SubrangeMergerNode {
    /// A merger node (checks the config).
    pub fn new(cfg: MergerNodeConfig, model: PinholeModel) -> Result<Self, MergeError> {
        cfg.validate().map_err(|reason| MergeError::Config { reason })?;
        let all: Vec<u8> = (0..cfg.subrange_count).collect();
        let mut merger = Merger::new(cfg.fusion.clone());
        merger.set_focal_px(model.fx_px);
        Ok(Self {
            merger,
            since_visit: vec![0; all.len()],
            schedule: all,
            cfg,
            model,
            rgb: std::collections::VecDeque::new(),
            cycle: Vec::new(),
            sequences: (u64::MAX, 0),
            first_stamp_ns: None,
            started: false,
            stats: MergerStats::default(),
        })
    }

    /// The camera model in use.
    pub fn model(&self) -> &PinholeModel {
        &self.model
    }

    /// Totals so far.
    pub fn stats(&self) -> &MergerStats {
        &self.stats
    }

    /// The schedule in force.
    pub fn schedule(&self) -> &[u8] {
        &self.schedule
    }

    /// Before the first published cycle: the scheduled sub-ranges that have not reported yet.
    pub fn waiting_for(&self) -> Vec<u8> {
        if self.started {
            return Vec::new();
        }
        let held = self.merger.subranges();
        self.schedule.iter().copied().filter(|s| !held.contains(s)).collect()
    }

    /// Take one input; returns a merged cycle when it completes one. A refused estimate is an
    /// error and changes nothing held.
    pub fn step(&mut self, input: MergerInput, wants: Wants) -> Result<Option<MergedCycle>, MergeError> {
        match input {
            MergerInput::Color(img) => {
                if self.rgb.len() >= 4 {
                    self.rgb.pop_front();
                }
                self.rgb.push_back(img);
                Ok(None)
            }
            MergerInput::CameraInfo(info) => {
                self.model = PinholeModel::from_camera_info(&info)?;
                self.merger.set_focal_px(self.model.fx_px);
                Ok(None)
            }
            MergerInput::Depth(d) => self.push_depth(&d, wants),
        }
    }

    /// End of input: merge what is pending.
    pub fn flush(&mut self, wants: Wants) -> Option<MergedCycle> {
        if self.cycle.is_empty() { None } else { self.merge(wants) }
    }

    fn push_depth(&mut self, d: &SubrangeDepth, wants: Wants) -> Result<Option<MergedCycle>, MergeError> {
        self.stats.estimates_in += 1;
        let mut out = None;
        let first = *self.first_stamp_ns.get_or_insert(d.stamp_ns());
        if self.cycle.contains(&d.subrange) {
            self.stats.incomplete_cycles += 1;
            let waiting = !self.waiting_for().is_empty()
                && d.stamp_ns().saturating_sub(first) < self.cfg.startup_wait_ns;
            if waiting {
                self.stats.held_back_cycles += 1;
                self.cycle.clear();
                self.sequences = (u64::MAX, 0);
            } else {
                out = self.merge(wants);
            }
        }
        if let Err(e) = self.merger.push(d) {
            self.stats.refused += 1;
            return if out.is_some() { Ok(out) } else { Err(e) };
        }
        self.cycle.push(d.subrange);
        self.sequences.0 = self.sequences.0.min(d.first_sequence);
        self.sequences.1 = self.sequences.1.max(d.last_sequence);
        if out.is_none() && self.schedule.iter().all(|s| self.cycle.contains(s)) {
            out = self.merge(wants);
        }
        Ok(out)
    }

    fn merge(&mut self, wants: Wants) -> Option<MergedCycle> {
        let cycle = std::mem::take(&mut self.cycle);
        self.started = true;
        let sequences = std::mem::replace(&mut self.sequences, (u64::MAX, 0));
        let fused = self.merger.fuse_cycle(&cycle)?;
        let header = Header::new(fused.stamp_ns, FRAME_OPTICAL);
        let depth = wants.depth.then(|| fused.depth_msg(header.clone()));
        let sigma = wants.sigma.then(|| fused.sigma_msg(header.clone()));
        let n_rgb = fused.width() * fused.height() * 3;
        let usable = |i: &&Image| {
            i.encoding == "rgb8" && i.data.len() == n_rgb && i.step as usize * i.height as usize == n_rgb
        };
        let rgb = self
            .rgb
            .iter()
            .rev()
            .filter(usable)
            .find(|i| i.header.stamp.as_nanos() <= fused.stamp_ns)
            .or_else(|| self.rgb.iter().rev().find(usable));
        let color = rgb.cloned();
        let black;
        let rgb_bytes: &[u8] = match rgb {
            Some(img) => &img.data,
            None => {
                black = vec![0; n_rgb];
                &black
            }
        };
        let points = wants.points.then(|| points_from_fused(header.clone(), &fused, rgb_bytes, &self.model));
        let stride = self.cfg.streams.decimation_stride as usize;
        let points_decimated = wants
            .points_decimated
            .then(|| points_from_fused_decimated(header.clone(), &fused, rgb_bytes, &self.model, stride));
        let (mut compressed_depth, mut depth_png) = (None, None);
        if wants.compressed_depth || wants.depth_png {
            let (w, h) = (fused.width() as u32, fused.height() as u32);
            let depth_m = fused.depth_image();
            let mut note = |r: Result<CompressedImage, coax_compress::CompressError>| match r {
                Ok(m) => Some(m),
                Err(e) => {
                    self.stats.stream_errors += 1;
                    self.stats.last_stream_error = e.to_string();
                    None
                }
            };
            if wants.compressed_depth {
                let codec = self.cfg.streams.depth_codec();
                compressed_depth =
                    note(coax_compress::compressed_depth(header.clone(), w, h, &depth_m, codec));
            }
            if wants.depth_png {
                let level = self.cfg.streams.png_level;
                depth_png = note(coax_compress::png16_depth(header.clone(), w, h, &depth_m, level));
            }
        }
        let coverage = self.merger.coverage(self.cfg.coverage_bins, self.cfg.coverage_max_depth_m);
        let schedule = self.next_schedule(&coverage, header);
        self.stats.cycles_out += 1;
        Some(MergedCycle {
            fused,
            depth,
            sigma,
            points,
            compressed_depth,
            depth_png,
            points_decimated,
            coverage,
            schedule,
            sequences,
            color,
        })
    }

    /// The sub-ranges the scene needs, plus each unneeded one every `revisit_cycles` cycles.
    fn next_schedule(&mut self, coverage: &Coverage, header: Header) -> SubrangeSchedule {
        let all: Vec<u8> = (0..self.cfg.subrange_count).collect();
        let sc = &self.cfg.schedule;
        let (subranges, reason) = if !sc.enabled {
            (all.clone(), "scheduling off: every sub-range".to_owned())
        } else {
            let needed = coverage.needed(sc.min_fraction);
            let mut next = Vec::new();
            let mut revisits = Vec::new();
            for (s, since) in all.iter().zip(self.since_visit.iter_mut()) {
                // a sub-range not measured in this cycle keeps its last coverage; one never seen
                // at all is needed until it has been looked at
                let known = coverage.subranges.contains(s);
                if needed.contains(s) || !known {
                    next.push(*s);
                    *since = 0;
                } else if *since + 1 >= sc.revisit_cycles {
                    next.push(*s);
                    revisits.push(*s);
                    *since = 0;
                } else {
                    *since += 1;
                }
            }
            if next.is_empty() {
                // nothing anywhere: keep looking everywhere
                next = all.clone();
            }
            (next, format!("occupied {needed:?}, revisiting {revisits:?}"))
        };
        self.schedule = subranges.clone();
        let frac = |v: &Vec<f32>| -> Vec<f32> {
            all.iter().map(|s| coverage.subranges.iter().position(|c| c == s).map_or(0.0, |i| v[i])).collect()
        };
        SubrangeSchedule {
            header,
            subranges,
            occupancy: frac(&coverage.occupancy),
            signal_without_depth: frac(&coverage.signal_without_depth),
            reason,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn one_cycle(wants: Wants, codec: CompressedDepthCodec) -> MergedCycle {
        let cfg = MergerNodeConfig {
            subrange_count: 1,
            streams: StreamsConfig { compressed_depth_codec: codec, png_level: 1, decimation_stride: 3 },
            ..MergerNodeConfig::default()
        };
        let mut node = SubrangeMergerNode::new(cfg, PinholeModel::CONTRACT_V1).unwrap();
        let (w, h, stride) = (40u32, 20u32, 4u16);
        let cells = (w / 4 * (h / 4)) as usize;
        let depth: Vec<f32> =
            (0..cells).map(|i| if i % 7 == 0 { f32::NAN } else { 0.5 + i as f32 * 0.01 }).collect();
        let d = SubrangeDepth::from_cells(
            Header::new(9, FRAME_OPTICAL),
            0,
            (w, h, stride),
            &depth,
            &vec![0.002; cells],
        );
        node.step(MergerInput::Depth(d), wants).unwrap().unwrap()
    }

    fn estimate(subrange: u8, stamp_ns: u64) -> SubrangeDepth {
        let (w, h, stride) = (8u32, 8u32, 4u16);
        let depth = vec![0.5 + f32::from(subrange); 4];
        SubrangeDepth::from_cells(
            Header::new(stamp_ns, FRAME_OPTICAL),
            subrange,
            (w, h, stride),
            &depth,
            &[0.002; 4],
        )
    }

    #[test]
    fn a_sensor_joined_mid_sequence_opens_with_every_subrange_or_after_the_startup_wait() {
        let cfg = MergerNodeConfig { startup_wait_ns: 1_000, ..MergerNodeConfig::default() };
        let mut node = SubrangeMergerNode::new(cfg.clone(), PinholeModel::CONTRACT_V1).unwrap();
        let mut step = |sub, t| node.step(MergerInput::Depth(estimate(sub, t)), Wants::RAW).unwrap();
        // joined during sub-range 2's visit, which reports twice (two single-shot frames)
        assert!(step(2, 10).is_none());
        assert!(step(2, 20).is_none(), "a depth image of sub-range 2 alone was published");
        assert!(step(0, 30).is_none());
        let first = step(1, 40).expect("the first complete cycle");
        assert_eq!(first.fused.used_subranges, vec![0, 1, 2]);
        assert_eq!(node.stats().held_back_cycles, 1);

        // a sub-range that never reports holds back no longer than startup_wait_ns
        let mut node = SubrangeMergerNode::new(cfg, PinholeModel::CONTRACT_V1).unwrap();
        let mut step = |sub, t| node.step(MergerInput::Depth(estimate(sub, t)), Wants::RAW).unwrap();
        assert!(step(0, 0).is_none());
        assert!(step(1, 100).is_none());
        assert!(step(0, 500).is_none());
        assert!(step(1, 600).is_none());
        let late = step(0, 1_100).expect("sub-range 2 never came: what there is is published");
        assert_eq!(late.fused.used_subranges, vec![0, 1]);
    }

    #[test]
    fn streams_are_built_only_when_wanted() {
        let m = one_cycle(Wants::RAW, CompressedDepthCodec::Png);
        assert!(m.depth.is_some() && m.points.is_some());
        assert!(m.compressed_depth.is_none() && m.depth_png.is_none() && m.points_decimated.is_none());
        let none = Wants { depth: false, sigma: false, points: false, ..Wants::RAW };
        let m = one_cycle(none, CompressedDepthCodec::Png);
        assert!(m.depth.is_none() && m.sigma.is_none() && m.points.is_none());
    }

    #[test]
    fn wanted_streams_carry_the_depth_in_millimetres() {
        let m = one_cycle(Wants::ALL, CompressedDepthCodec::Rvl);
        assert_eq!(m.stamp_ns(), 9);
        let c = m.compressed_depth.unwrap();
        assert_eq!(c.format, "16UC1; compressedDepth rvl");
        let depth = coax_msgs::image::float32_values(m.depth.as_ref().unwrap()).unwrap();
        let mm = coax_compress::rvl::decode(&c.data[20..], depth.len()).unwrap();
        for (z, q) in depth.iter().zip(&mm) {
            let want = if z.is_nan() { 0 } else { (z * 1000.0).round() as u16 };
            assert_eq!(*q, want);
        }
        assert_eq!(m.depth_png.unwrap().format, "16UC1; png compressed");
        let p = m.points_decimated.unwrap();
        assert_eq!((p.width, p.height), (14, 7));
        let png = one_cycle(Wants::ALL, CompressedDepthCodec::Png).compressed_depth.unwrap();
        assert_eq!(png.format, "16UC1; compressedDepth png");
    }
}
