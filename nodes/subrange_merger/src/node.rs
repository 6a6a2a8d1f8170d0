//! The subrange_merger node's logic: `SubrangeDepth` (and the grabber's RGB image and camera info)
//! in; per merged cycle the depth and σ images, the organized XYZRGB cloud, the coverage per
//! sub-range and the `SubrangeSchedule` out. No zenoh, and time comes in with the inputs: the
//! node's `main`, `coax depth`, `coax bench` and an in-process launch drive this type.
//!
//! A cycle is complete when every sub-range of the current schedule has reported since the last
//! merge, or when a sub-range reports a second time (one that was scheduled never came: its
//! estimate failed or the lens skipped it). Each product is built once per cycle, and only the
//! ones asked for ([`Wants`]): a cloud nobody subscribes to is never computed.

use crate::cloud::{PinholeModel, points_from_fused};
use crate::coverage::Coverage;
use crate::fuse::{FusedDepth, MergeError, Merger, MergerConfig};
use coax_msgs::coax_msgs::{SubrangeDepth, SubrangeSchedule};
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2};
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
}

impl Default for MergerNodeConfig {
    fn default() -> Self {
        Self {
            fusion: MergerConfig::default(),
            subrange_count: 3,
            schedule: ScheduleConfig::default(),
            coverage_bins: 32,
            coverage_max_depth_m: 4.0,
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
}

impl Wants {
    /// Every product.
    pub const ALL: Self = Self { depth: true, sigma: true, points: true };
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
    stats: MergerStats,
}

impl SubrangeMergerNode {
    /// A merger node (checks the config).
    pub fn new(cfg: MergerNodeConfig, model: PinholeModel) -> Result<Self, MergeError> {
        cfg.validate().map_err(|reason| MergeError::Config { reason })?;
        let all: Vec<u8> = (0..cfg.subrange_count).collect();
        Ok(Self {
            merger: Merger::new(cfg.fusion.clone()),
            since_visit: vec![0; all.len()],
            schedule: all,
            cfg,
            model,
            rgb: std::collections::VecDeque::new(),
            cycle: Vec::new(),
            sequences: (u64::MAX, 0),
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
        if self.cycle.contains(&d.subrange) {
            self.stats.incomplete_cycles += 1;
            out = self.merge(wants);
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
        self.cycle.clear();
        let sequences = std::mem::replace(&mut self.sequences, (u64::MAX, 0));
        let fused = self.merger.fuse()?;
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
        let points = wants.points.then(|| match rgb {
            Some(img) => points_from_fused(header.clone(), &fused, &img.data, &self.model),
            None => points_from_fused(header.clone(), &fused, &vec![0; n_rgb], &self.model),
        });
        let coverage = self.merger.coverage(self.cfg.coverage_bins, self.cfg.coverage_max_depth_m);
        let schedule = self.next_schedule(&coverage, header);
        self.stats.cycles_out += 1;
        Some(MergedCycle { fused, depth, sigma, points, coverage, schedule, sequences, color })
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
