//! The depth_estimator node's logic: RawFrames in, one `SubrangeDepth` per sub-range visit out,
//! single- or multi-shot by the pipeline rules below. No zenoh and no clock of its own: the
//! node's `main`, `coax depth`, `coax bench` and an in-process launch all drive this type.
//!
//! A sub-range visit is the run of consecutive frames of one sub-range. Its lit frames (dark
//! frames, pattern 65535, carry no pattern) are grouped by pattern; a group holding ≥ 3 distinct
//! settled phase shifts is estimated multi-shot (texture-robust), otherwise every frame of it
//! single-shot. A visit ends when a frame of another sub-range arrives, when its group holds
//! every shift the calibration has for the pattern (so a full set is answered without waiting
//! for the next visit), or at [`DepthEstimatorNode::flush`].

use crate::{DepthError, Estimator, RejectCounts};
use coax_msgs::coax_msgs::{RawFrame, SubrangeDepth};
use std::collections::BTreeMap;

/// How the frames of one sub-range visit become depth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// multi-shot when a visit holds ≥ 3 settled shifts of the pattern, else single-shot
    #[default]
    Auto,
    /// every frame on its own (the merger keeps the latest per sub-range)
    Single,
    /// only complete phase-shift sets
    Multi,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Self::Auto),
            "single" => Ok(Self::Single),
            "multi" => Ok(Self::Multi),
            _ => Err(format!("mode {s:?} is not one of auto, single, multi")),
        }
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Auto => "auto",
            Self::Single => "single",
            Self::Multi => "multi",
        })
    }
}

/// One estimate the node produced, with why its cells were rejected.
#[derive(Debug, Clone)]
pub struct SubrangeEstimate {
    /// the contract message to the merger
    pub depth: SubrangeDepth,
    /// rejected cells by reason
    pub rejects: RejectCounts,
}

/// What one [`DepthEstimatorNode::step`] produced.
#[derive(Debug, Default)]
pub struct EstimatorStep {
    /// estimates of the visits that ended with this frame
    pub estimates: Vec<SubrangeEstimate>,
    /// frames that could not be estimated, with the reason (the rest still are)
    pub errors: Vec<DepthError>,
    /// raw frames estimated (dark frames excluded)
    pub frames_estimated: usize,
}

impl EstimatorStep {
    fn absorb(&mut self, other: EstimatorStep) {
        self.estimates.extend(other.estimates);
        self.errors.extend(other.errors);
        self.frames_estimated += other.frames_estimated;
    }
}

/// Running totals for diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EstimatorStats {
    /// raw frames received
    pub frames_in: u64,
    /// dark frames received (not estimated)
    pub dark_frames: u64,
    /// frames whose lens was not settled
    pub unsettled_frames: u64,
    /// estimates produced
    pub estimates_out: u64,
    /// frames that failed
    pub errors: u64,
    /// the latest rejection counts of each sub-range
    pub rejects: BTreeMap<u8, RejectCounts>,
    /// the latest valid-pixel fraction of each sub-range
    pub valid_fraction: BTreeMap<u8, f64>,
    /// single-shot: the latest share of each sub-range's valid cells whose σ the depth's own
    /// scatter scaled up (`scatter_radius_windows`)
    pub sigma_scaled_fraction: BTreeMap<u8, f64>,
}

/// The depth_estimator node's logic.
#[derive(Debug)]
pub struct DepthEstimatorNode {
    est: Estimator,
    mode: Mode,
    visit: Vec<RawFrame>,
    stats: EstimatorStats,
}

impl DepthEstimatorNode {
    /// A node over an estimator (calibration and knobs are the estimator's).
    pub fn new(est: Estimator, mode: Mode) -> Self {
        Self { est, mode, visit: Vec::new(), stats: EstimatorStats::default() }
    }

    /// The estimator.
    pub fn estimator(&self) -> &Estimator {
        &self.est
    }

    /// The mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// Totals so far.
    pub fn stats(&self) -> &EstimatorStats {
        &self.stats
    }

    /// Build the estimator's per-pattern precomputation for this mode before the first frame
    /// (see [`Estimator::warm_up`]); returns how many were built.
    pub fn warm_up(&mut self) -> usize {
        let (single, multi) = match self.mode {
            // a visit that lost frames falls back to single-shot, built then: warming that too
            // doubles the start (≈ 2.3 s → 4.5 s on one core) for what a lossless link rarely needs
            Mode::Auto => (false, true),
            Mode::Single => (true, false),
            Mode::Multi => (false, true),
        };
        self.est.warm_up(single, multi)
    }

    /// Take one raw frame; returns the estimates of the visits it ended.
    pub fn step(&mut self, frame: RawFrame) -> EstimatorStep {
        self.stats.frames_in += 1;
        if frame.pattern_id == RawFrame::PATTERN_DARK {
            self.stats.dark_frames += 1;
        }
        if !frame.lens_settled {
            self.stats.unsettled_frames += 1;
        }
        let mut out = EstimatorStep::default();
        if self.visit.first().is_some_and(|f| f.subrange != frame.subrange) {
            out.absorb(self.finish_visit());
        }
        if self.mode == Mode::Single {
            if frame.pattern_id != RawFrame::PATTERN_DARK {
                out.absorb(self.estimate_single(&frame));
            }
            return out;
        }
        self.visit.push(frame);
        if self.visit_complete() {
            out.absorb(self.finish_visit());
        }
        out
    }

    /// End of input: estimate what is pending.
    pub fn flush(&mut self) -> EstimatorStep {
        self.finish_visit()
    }

    /// The visit holds every calibrated shift of its (one) pattern, all settled.
    fn visit_complete(&self) -> bool {
        let Some(last) = self.visit.last() else { return false };
        if last.pattern_id == RawFrame::PATTERN_DARK {
            return false;
        }
        let Some(pc) = self.est.calibration().pattern(last.subrange, last.pattern_id) else {
            return false;
        };
        let mut shifts: Vec<u8> = self
            .visit
            .iter()
            .filter(|f| f.pattern_id == last.pattern_id && f.lens_settled)
            .map(|f| f.pattern_shift)
            .collect();
        shifts.sort_unstable();
        shifts.dedup();
        let lit_patterns = self.visit.iter().filter(|f| f.pattern_id != RawFrame::PATTERN_DARK);
        lit_patterns.clone().all(|f| f.pattern_id == last.pattern_id)
            && shifts.len() >= pc.shifts.len().max(3)
    }

    fn estimate_single(&mut self, frame: &RawFrame) -> EstimatorStep {
        let mut out = EstimatorStep { frames_estimated: 1, ..EstimatorStep::default() };
        let r = self.est.estimate(frame);
        if let Ok(d) = &r {
            self.stats.sigma_scaled_fraction.insert(d.subrange, self.est.last_sigma_scaled_fraction);
        }
        self.record(r, &mut out);
        out
    }

    fn record(&mut self, r: Result<SubrangeDepth, DepthError>, out: &mut EstimatorStep) {
        match r {
            Ok(depth) => {
                let rejects = self.est.last_rejects;
                let px = (depth.image_width as f64 * depth.image_height as f64).max(1.0);
                self.stats.rejects.insert(depth.subrange, rejects);
                self.stats.valid_fraction.insert(depth.subrange, f64::from(depth.valid_pixels) / px);
                self.stats.estimates_out += 1;
                out.estimates.push(SubrangeEstimate { depth, rejects });
            }
            Err(e) => {
                self.stats.errors += 1;
                out.errors.push(e);
            }
        }
    }

    fn finish_visit(&mut self) -> EstimatorStep {
        let visit = std::mem::take(&mut self.visit);
        let mut out = EstimatorStep::default();
        let mut by_pattern: BTreeMap<u16, Vec<&RawFrame>> = BTreeMap::new();
        for f in visit.iter().filter(|f| f.pattern_id != RawFrame::PATTERN_DARK) {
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
                out.frames_estimated += settled.len();
                let r = self.est.estimate_multishot(&settled);
                self.record(r, &mut out);
            } else {
                for f in set {
                    out.absorb(self.estimate_single(f));
                }
            }
        }
        out
    }
}
