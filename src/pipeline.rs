//! The sensor pipeline without a bus: the camera_grabber's colour rule, the depth_estimator and
//! the subrange_merger logic types composed in one call chain. `coax depth`, `coax bench` and
//! `coax run --no-publish` drive it; the live nodes run the same types, one per process (or
//! task), over zenoh. Nothing here decides anything the nodes do not: it only hands each
//! node's outputs to the next one.

use coax_camera_grabber::ColorPicker;
use coax_depth_estimator::{DepthEstimatorNode, EstimatorStep, RejectCounts, SubrangeEstimate};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::mosaic::ColorScale;
use coax_subrange_merger::{MergedCycle, MergerInput, SubrangeMergerNode, Wants};
use std::time::{Duration, Instant};

/// One merged cycle and what it took.
#[derive(Debug, Clone)]
pub struct CycleOutput {
    /// the merger's products
    pub merged: MergedCycle,
    /// frames that failed and were skipped, with the reason
    pub skipped: Vec<String>,
    /// estimator time spent on this cycle's frames
    pub estimate_time: Duration,
    /// raw frames estimated (dark frames excluded)
    pub frames_estimated: usize,
    /// what the estimator made of each sub-range visit of this cycle, in arrival order
    pub estimates: Vec<EstimateSummary>,
}

/// One sub-range estimate of a cycle: how much of it is depth, and why the rest is not.
#[derive(Debug, Clone)]
pub struct EstimateSummary {
    /// sub-range index
    pub subrange: u8,
    /// frames behind it (1 single-shot, K multi-shot)
    pub shots: u8,
    /// valid pixels / pixels
    pub valid_fraction: f64,
    /// pixels with pattern signal / pixels
    pub signal_fraction: f64,
    /// cells in the estimate (output grid)
    pub cells: u64,
    /// rejected cells by reason
    pub rejects: RejectCounts,
}

impl EstimateSummary {
    fn of(e: &SubrangeEstimate) -> Self {
        let d = &e.depth;
        let px = (f64::from(d.image_width) * f64::from(d.image_height)).max(1.0);
        let cell = u64::from(d.cell_px.max(1));
        Self {
            subrange: d.subrange,
            shots: d.shot_count,
            valid_fraction: f64::from(d.valid_pixels) / px,
            signal_fraction: f64::from(d.signal_pixels) / px,
            cells: u64::from(d.image_width).div_ceil(cell) * u64::from(d.image_height).div_ceil(cell),
            rejects: e.rejects,
        }
    }
}

impl std::fmt::Display for EstimateSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "sub-range {}: {:.1} % valid, {:.1} % with pattern signal ({} shot{}); rejected {} of {} cells: {}",
            self.subrange,
            100.0 * self.valid_fraction,
            100.0 * self.signal_fraction,
            self.shots,
            if self.shots == 1 { "" } else { "s" },
            self.rejects.total(),
            self.cells,
            self.rejects.describe()
        )
    }
}

impl CycleOutput {
    /// NIR columns.
    pub fn width(&self) -> usize {
        self.merged.fused.width()
    }
    /// NIR rows.
    pub fn height(&self) -> usize {
        self.merged.fused.height()
    }
}

/// Grabber colour rule → estimator → merger.
#[derive(Debug)]
pub struct Pipeline {
    /// the depth_estimator logic
    pub estimator: DepthEstimatorNode,
    /// the subrange_merger logic
    pub merger: SubrangeMergerNode,
    color: ColorPicker,
    wants: Wants,
    skipped: Vec<String>,
    estimate_time: Duration,
    frames_estimated: usize,
    estimates: Vec<EstimateSummary>,
}

impl Pipeline {
    /// Compose the nodes; `wants` says which merger products to build.
    pub fn new(estimator: DepthEstimatorNode, merger: SubrangeMergerNode, wants: Wants) -> Self {
        Self {
            estimator,
            merger,
            color: ColorPicker::default(),
            wants,
            skipped: Vec::new(),
            estimate_time: Duration::ZERO,
            frames_estimated: 0,
            estimates: Vec::new(),
        }
    }

    /// Frames that failed since the last cycle, with the reason (what a run that never completed
    /// a cycle has to say).
    pub fn take_skipped(&mut self) -> Vec<String> {
        std::mem::take(&mut self.skipped)
    }

    /// Feed one raw frame (its RGB under `scale` when the grabber rule picks it); returns the
    /// cycles it completed.
    pub fn push(&mut self, frame: RawFrame, scale: &ColorScale) -> Vec<CycleOutput> {
        let mut out = Vec::new();
        match self.color.color_image(&frame, scale) {
            Ok(Some(img)) => self.merge(MergerInput::Color(img), &mut out),
            Ok(None) => {}
            Err(e) => self.skipped.push(e.to_string()),
        }
        let t0 = Instant::now();
        let step = self.estimator.step(frame);
        self.estimate_time += t0.elapsed();
        self.feed(step, &mut out);
        out
    }

    /// End of input: estimate and merge what is pending.
    pub fn flush(&mut self) -> Vec<CycleOutput> {
        let mut out = Vec::new();
        let t0 = Instant::now();
        let step = self.estimator.flush();
        self.estimate_time += t0.elapsed();
        self.feed(step, &mut out);
        if let Some(m) = self.merger.flush(self.wants) {
            out.push(self.cycle(m));
        }
        out
    }

    fn feed(&mut self, step: EstimatorStep, out: &mut Vec<CycleOutput>) {
        self.frames_estimated += step.frames_estimated;
        self.skipped.extend(step.errors.iter().map(ToString::to_string));
        for e in step.estimates {
            self.estimates.push(EstimateSummary::of(&e));
            self.merge(MergerInput::Depth(e.depth), out);
        }
    }

    fn merge(&mut self, input: MergerInput, out: &mut Vec<CycleOutput>) {
        match self.merger.step(input, self.wants) {
            Ok(Some(m)) => out.push(self.cycle(m)),
            Ok(None) => {}
            Err(e) => self.skipped.push(e.to_string()),
        }
    }

    fn cycle(&mut self, merged: MergedCycle) -> CycleOutput {
        CycleOutput {
            merged,
            skipped: std::mem::take(&mut self.skipped),
            estimate_time: std::mem::take(&mut self.estimate_time),
            frames_estimated: std::mem::take(&mut self.frames_estimated),
            estimates: std::mem::take(&mut self.estimates),
        }
    }
}
