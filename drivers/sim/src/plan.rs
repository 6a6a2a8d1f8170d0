//! Capture and calibration plans: which frames `coax sim capture` and `coax sim calibration`
//! render, in which order, at which mid-exposure times.
//!
//! A *cycle* visits every sub-range; per sub-range it takes an optional projector-dark frame
//! (`pattern_id` 65535, the albedo/ambient reference) and then all K phase shifts of the
//! sub-range's pattern. Frames are spaced by `1/frame_rate_hz` (170 Hz is the sensor's rate).

use crate::config::{PATTERN_DARK, SensorConfig};
use crate::error::{Result, SimError};
use crate::scene::Scene;

/// One frame to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedFrame {
    /// Cycle number.
    pub cycle: u32,
    /// Sub-range index.
    pub subrange_index: usize,
    /// Pattern id (65535 = dark).
    pub pattern_id: u16,
    /// Phase step.
    pub pattern_shift: u8,
    /// Mid-exposure time (s), from `start_time_s`.
    pub time_s: f64,
}

/// Options of a capture plan.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Frame rate (Hz).
    pub frame_rate_hz: f64,
    /// Take a projector-dark frame per sub-range and cycle.
    pub dark_frame: bool,
    /// Time of the first frame (s).
    pub start_time_s: f64,
    /// Only shift 0 of each sub-range's pattern (a single-shift capture: the pattern then does
    /// not cancel in any average over the frames).
    pub single_shift: bool,
    /// Frames taken per (sub-range, shift) and cycle (≥ 1).
    pub frames_per_shift: u32,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            frame_rate_hz: 170.0,
            dark_frame: true,
            start_time_s: 0.0,
            single_shift: false,
            frames_per_shift: 1,
        }
    }
}

impl PlanOptions {
    /// The single-shift calibration capture: shift 0 only, two frames per sub-range.
    pub fn single_shift() -> Self {
        Self { single_shift: true, frames_per_shift: 2, ..Self::default() }
    }
}

/// All sub-ranges × (dark +) all shifts of each sub-range's pattern, `cycles` times.
pub fn capture_plan(cfg: &SensorConfig, cycles: u32, opts: PlanOptions) -> Result<Vec<PlannedFrame>> {
    if !(opts.frame_rate_hz.is_finite() && opts.frame_rate_hz > 0.0) {
        return Err(SimError::Request(format!("frame_rate_hz = {}", opts.frame_rate_hz)));
    }
    if opts.frames_per_shift == 0 {
        return Err(SimError::Request("frames_per_shift must be ≥ 1".into()));
    }
    let dt = 1.0 / opts.frame_rate_hz;
    let mut out = Vec::new();
    for cycle in 0..cycles {
        for (s, sr) in cfg.subranges.iter().enumerate() {
            let shifts = if opts.single_shift {
                1
            } else {
                cfg.patterns.get(usize::from(sr.pattern_id)).map_or(1, |p| p.shift_count)
            };
            let mut push = |pattern_id: u16, pattern_shift: u8| {
                let time_s = opts.start_time_s + out.len() as f64 * dt;
                out.push(PlannedFrame { cycle, subrange_index: s, pattern_id, pattern_shift, time_s });
            };
            if opts.dark_frame {
                push(PATTERN_DARK, 0);
            }
            for k in 0..shifts {
                for _ in 0..opts.frames_per_shift {
                    push(sr.pattern_id, k);
                }
            }
        }
    }
    Ok(out)
}

/// A flat calibration target (as `coax_msgs/msg/CalibrationTarget`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CalibrationTarget {
    /// Distance from the stop along the axis (m).
    pub distance_m: f64,
    /// Nominal NIR reflectance 0..1.
    pub reflectance: f32,
}

impl CalibrationTarget {
    /// The scene: a matte plane perpendicular to the axis.
    pub fn scene(&self) -> Scene {
        Scene::flat_target(self.distance_m, f64::from(self.reflectance))
    }
}

/// One target placement and the frames taken with it.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationStep {
    /// The target.
    pub target: CalibrationTarget,
    /// Frames (one capture cycle per placement, times continuing across steps).
    pub frames: Vec<PlannedFrame>,
}

/// Flat targets at `count` distances from `near_m` to `far_m` (default 0.30–2.2 m), spaced
/// uniformly in vergence (depth precision and the contrast curves are uniform in diopters),
/// with reflectances taken round-robin from `reflectances`; each placement gets `cycles`
/// capture cycles (every sub-range, dark + every shift).
pub fn calibration_plan(
    cfg: &SensorConfig,
    count: usize,
    near_m: f64,
    far_m: f64,
    reflectances: &[f32],
    cycles: u32,
    opts: PlanOptions,
) -> Result<Vec<CalibrationStep>> {
    if count < 2 || !(near_m > 0.0 && far_m > near_m) || reflectances.is_empty() {
        return Err(SimError::Request(
            "calibration plan needs count ≥ 2, 0 < near_m < far_m and at least one reflectance".into(),
        ));
    }
    let (v0, v1) = (1.0 / near_m, 1.0 / far_m);
    let mut time_s = opts.start_time_s;
    let mut steps = Vec::with_capacity(count);
    for i in 0..count {
        let v = v0 + (v1 - v0) * i as f64 / (count - 1) as f64;
        let frames = capture_plan(cfg, cycles, PlanOptions { start_time_s: time_s, ..opts })?;
        time_s = frames.last().map_or(time_s, |f| f.time_s) + 1.0 / opts.frame_rate_hz;
        steps.push(CalibrationStep {
            target: CalibrationTarget {
                distance_m: 1.0 / v,
                reflectance: reflectances[i % reflectances.len()],
            },
            frames,
        });
    }
    Ok(steps)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capture_plan_covers_subranges_and_shifts() {
        let cfg = SensorConfig::paper_default();
        let plan = capture_plan(&cfg, 2, PlanOptions::default()).expect("plan");
        // 2 cycles × 3 sub-ranges × (1 dark + 5 shifts).
        assert_eq!(plan.len(), 36);
        assert_eq!(plan[0].pattern_id, PATTERN_DARK);
        assert_eq!((plan[1].subrange_index, plan[1].pattern_id, plan[1].pattern_shift), (0, 0, 0));
        assert_eq!((plan[17].subrange_index, plan[17].pattern_id, plan[17].pattern_shift), (2, 2, 4));
        assert!((plan[35].time_s - 35.0 / 170.0).abs() < 1e-12);
    }

    #[test]
    fn single_shift_plan_takes_shift_zero_twice_per_subrange() {
        let cfg = SensorConfig::paper_default();
        let plan = capture_plan(&cfg, 1, PlanOptions { dark_frame: false, ..PlanOptions::single_shift() })
            .expect("plan");
        let got: Vec<(usize, u16, u8)> =
            plan.iter().map(|f| (f.subrange_index, f.pattern_id, f.pattern_shift)).collect();
        assert_eq!(got, vec![(0, 0, 0), (0, 0, 0), (1, 1, 0), (1, 1, 0), (2, 2, 0), (2, 2, 0)]);
        let zero = PlanOptions { frames_per_shift: 0, ..PlanOptions::default() };
        assert!(capture_plan(&cfg, 1, zero).is_err());
    }

    #[test]
    fn calibration_plan_spans_030_to_22_m() {
        let cfg = SensorConfig::paper_default();
        let steps =
            calibration_plan(&cfg, 12, 0.30, 2.2, &[0.8, 0.3], 1, PlanOptions::default()).expect("plan");
        assert_eq!(steps.len(), 12);
        assert!((steps[0].target.distance_m - 0.30).abs() < 1e-12);
        assert!((steps[11].target.distance_m - 2.2).abs() < 1e-9);
        assert_eq!(steps[1].target.reflectance, 0.3);
        // Times increase monotonically across steps.
        let t: Vec<f64> = steps.iter().flat_map(|s| s.frames.iter().map(|f| f.time_s)).collect();
        assert!(t.windows(2).all(|w| w[1] > w[0]));
    }
}
