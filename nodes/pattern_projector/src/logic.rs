//! The pattern_projector's logic: the pattern sequence of each sub-range visit.
//!
//! A visit starts at a frame slot when the lens reports itself settled on a sub-range (a state
//! fresher than `lens_state_timeout_ms`) that differs from the last visit's, or on the same one
//! `repeat_after_ms` after its set was shown (a held lens keeps the camera running). It shows the
//! dark frame (where configured) and then shifts 0..K−1 of the sub-range's pattern, one per slot.
//! A lens that leaves the sub-range or stops being settled mid-visit aborts it: those frames
//! would be mislabelled otherwise.
//!
//! With `visit_sequence` (the default) a projector that can runs the whole visit by itself
//! ([`Projector::run_visit`]): programmed once at the visit's first slot, it is then the timing
//! master, and each slot only announces the frame it is showing, stamped where the sequence
//! puts it (its start plus whole frame periods), not where the node's timer fired.
//!
//! A held lens with `repeat_after_ms` below a frame period would give a trigger train without a
//! gap, which a line-triggered camera's frame sync cannot align on (every offset by whole periods
//! explains its frames alike). So at least every `sync_marker_ms` one slot is left idle before a
//! visit starts: the sync marker, one frame in a few dozen.

use crate::projector::{Projector, ProjectorError};
use coax_msgs::coax_msgs::{LensState, PatternState};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics::FRAME_OPTICAL;
use std::collections::VecDeque;

/// The pattern of one sub-range, as the sensor config gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct SubrangePatterns {
    /// pattern id
    pub pattern_id: u16,
    /// phase shifts
    pub shift_count: u8,
    /// exposure of each frame, µs
    pub exposure_us: f64,
    /// grating period of the ordinary meridian on the sensor, NIR pixels
    pub period_o_px: f32,
    /// grating period of the extraordinary meridian on the sensor, NIR pixels
    pub period_e_px: f32,
    /// pattern name
    pub name: String,
}

/// One input.
#[derive(Debug, Clone)]
pub enum ProjectorInput {
    /// a frame slot (the node's frame-rate timer)
    Slot,
    /// the lens's state
    Lens(LensState),
}

/// Totals for diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ProjectorStats {
    /// patterns shown (triggers sent)
    pub shown: u64,
    /// visits started
    pub visits: u64,
    /// visits aborted because the lens moved
    pub aborted: u64,
    /// visits the projector ran by itself as one sequence
    pub sequences: u64,
    /// slots without a visit (waiting for the lens, or a sync marker)
    pub idle_slots: u64,
    /// of those, slots left idle as a sync marker (the train had no gap for `sync_marker_ms`)
    pub marker_slots: u64,
    /// projector errors, with the last one
    pub errors: u64,
    /// the last error
    pub last_error: Option<String>,
}

/// The pattern_projector's logic.
pub struct PatternProjectorNode {
    projector: Box<dyn Projector>,
    subranges: Vec<SubrangePatterns>,
    dark_frame: bool,
    repeat_after_ns: i64,
    lens_timeout_ns: i64,
    lens: Option<(LensState, i64)>,
    queue: VecDeque<(u16, u8)>,
    /// (sub-range, commanded power) of the visit in progress or last shown
    visit: Option<(u8, u64)>,
    /// run visits as one projector sequence where the projector can
    sequences: bool,
    /// frame period, ns
    period_ns: i64,
    /// the visit the projector runs by itself: its first frame's stamp and the next frame's index
    running: Option<(i64, i64)>,
    set_done_ns: Option<i64>,
    /// longest run without an idle slot, ns (0: no marker)
    marker_ns: i64,
    last_idle_ns: Option<i64>,
    stats: ProjectorStats,
}

impl std::fmt::Debug for PatternProjectorNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PatternProjectorNode")
            .field("visit", &self.visit)
            .field("queue", &self.queue)
            .finish()
    }
}

impl PatternProjectorNode {
    /// A projector node over the sub-ranges' patterns (index = sub-range).
    pub fn new(
        projector: Box<dyn Projector>,
        subranges: Vec<SubrangePatterns>,
        p: &crate::ProjectorParams,
    ) -> Self {
        Self {
            projector,
            subranges,
            dark_frame: p.dark_frame,
            repeat_after_ns: (p.repeat_after_ms * 1e6) as i64,
            lens_timeout_ns: (p.lens_state_timeout_ms * 1e6) as i64,
            lens: None,
            queue: VecDeque::new(),
            visit: None,
            sequences: p.visit_sequence,
            period_ns: (1e9 / p.frame_rate_hz) as i64,
            running: None,
            set_done_ns: None,
            marker_ns: (p.sync_marker_ms * 1e6) as i64,
            last_idle_ns: None,
            stats: ProjectorStats::default(),
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &ProjectorStats {
        &self.stats
    }

    /// The projector's hardware id.
    pub fn hardware_id(&self) -> String {
        self.projector.hardware_id()
    }

    /// Take one input at `now_ns`; returns the pattern shown in this slot (the camera trigger).
    pub fn step(&mut self, now_ns: i64, input: ProjectorInput) -> Vec<PatternState> {
        match input {
            ProjectorInput::Lens(l) => {
                self.check_lens(&l);
                self.lens = Some((l, now_ns));
                Vec::new()
            }
            ProjectorInput::Slot => self.slot(now_ns).into_iter().collect(),
        }
    }

    /// The settled sub-range the lens reports, when the report is fresh.
    fn settled_subrange(&self, now_ns: i64) -> Option<(u8, u64)> {
        let (l, at) = self.lens.as_ref()?;
        let fresh = now_ns - at <= self.lens_timeout_ns;
        (fresh && l.settled && usize::from(l.subrange) < self.subranges.len())
            .then(|| (l.subrange, l.commanded_power_dpt.to_bits()))
    }

    fn check_lens(&mut self, l: &LensState) {
        let same = self.visit.is_some_and(|(s, p)| s == l.subrange && p == l.commanded_power_dpt.to_bits());
        if !self.queue.is_empty() && (!same || !l.settled) {
            self.queue.clear();
            self.stats.aborted += 1;
            if self.running.take().is_some()
                && let Err(e) = self.projector.stop()
            {
                self.fail(&e);
            }
        }
    }

    fn slot(&mut self, now_ns: i64) -> Option<PatternState> {
        if self.queue.is_empty() {
            let key = self.settled_subrange(now_ns);
            let start = match (key, self.visit) {
                (Some(k), Some(v)) if k == v => {
                    self.set_done_ns.is_some_and(|t| now_ns - t >= self.repeat_after_ns)
                }
                (Some(_), _) => true,
                (None, _) => false,
            };
            // the run without a gap is counted from the node's first slot
            let since_idle_ns = now_ns - *self.last_idle_ns.get_or_insert(now_ns);
            let marker = start && self.marker_ns > 0 && since_idle_ns >= self.marker_ns;
            if !start || marker {
                self.stats.idle_slots += 1;
                self.stats.marker_slots += u64::from(marker);
                self.last_idle_ns = Some(now_ns);
                return None;
            }
            let (s, _) = key?;
            let sp = &self.subranges[usize::from(s)];
            if self.dark_frame {
                self.queue.push_back((PatternState::PATTERN_DARK, 0));
            }
            self.queue.extend((0..sp.shift_count).map(|k| (sp.pattern_id, k)));
            self.visit = key;
            self.set_done_ns = None;
            self.stats.visits += 1;
            self.running = None;
            if self.sequences {
                let frames: Vec<(u16, u8)> = self.queue.iter().copied().collect();
                let period_us = self.period_ns as f64 * 1e-3;
                match self.projector.run_visit(&frames, sp.exposure_us, period_us) {
                    Ok(Some(started_after_ns)) => {
                        self.running = Some((now_ns + started_after_ns, 0));
                        self.stats.sequences += 1;
                    }
                    Ok(None) => {}
                    Err(e) => {
                        self.fail(&e);
                        self.queue.clear();
                        return None;
                    }
                }
            }
        }
        let (pattern_id, shift) = self.queue.pop_front()?;
        let (s, _) = self.visit?;
        let sp = self.subranges[usize::from(s)].clone();
        let stamp_ns = match self.running.as_mut() {
            Some((start_ns, index)) => {
                let at = *start_ns + *index * self.period_ns;
                *index += 1;
                at
            }
            None => {
                let shown = if pattern_id == PatternState::PATTERN_DARK {
                    self.projector.dark()
                } else {
                    self.projector.show(pattern_id, shift, sp.exposure_us)
                };
                if let Err(e) = shown {
                    self.fail(&e);
                    self.queue.clear();
                    return None;
                }
                now_ns
            }
        };
        if self.queue.is_empty() {
            self.set_done_ns = Some(now_ns);
            self.running = None;
        }
        self.stats.shown += 1;
        let dark = pattern_id == PatternState::PATTERN_DARK;
        Some(PatternState {
            header: Header::new(stamp_ns.max(0) as u64, FRAME_OPTICAL),
            pattern_id,
            pattern_shift: shift,
            shift_count: if dark { 0 } else { sp.shift_count },
            period_o_px: if dark { 0.0 } else { sp.period_o_px },
            period_e_px: if dark { 0.0 } else { sp.period_e_px },
            exposure_us: sp.exposure_us as f32,
            name: if dark { "dark".into() } else { sp.name },
        })
    }

    fn fail(&mut self, e: &ProjectorError) {
        tracing::warn!("projector: {e}");
        self.stats.errors += 1;
        self.stats.last_error = Some(e.to_string());
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::{ProjectorParams, SimProjector};

    const MS: i64 = 1_000_000;

    fn lens(subrange: u8, power: f64, settled: bool) -> ProjectorInput {
        ProjectorInput::Lens(LensState {
            subrange,
            commanded_power_dpt: power,
            settled,
            ..Default::default()
        })
    }

    fn node() -> PatternProjectorNode {
        let sp = |id: u16| SubrangePatterns {
            pattern_id: id,
            shift_count: 3,
            exposure_us: 2000.0,
            period_o_px: 20.0,
            period_e_px: 24.0,
            name: format!("p{id}"),
        };
        PatternProjectorNode::new(
            Box::new(SimProjector::new(vec![3, 3])),
            vec![sp(0), sp(1)],
            &ProjectorParams::default(),
        )
    }

    fn shown(n: &mut PatternProjectorNode, t: i64) -> Option<(u16, u8)> {
        n.step(t * MS, ProjectorInput::Slot).first().map(|p| (p.pattern_id, p.pattern_shift))
    }

    #[test]
    fn a_settled_visit_shows_dark_then_every_shift_once() {
        let mut n = node();
        assert_eq!(shown(&mut n, 0), None, "no lens state yet");
        n.step(0, lens(0, 0.5, false));
        assert_eq!(shown(&mut n, 1), None, "lens not settled");
        n.step(2 * MS, lens(0, 0.5, true));
        let d = PatternState::PATTERN_DARK;
        let seq: Vec<_> = (3..8).map(|t| shown(&mut n, t)).collect();
        assert_eq!(seq, [Some((d, 0)), Some((0, 0)), Some((0, 1)), Some((0, 2)), None]);
        // the lens moves on: the next visit follows as soon as it settles
        n.step(8 * MS, lens(1, 1.0, false));
        assert_eq!(shown(&mut n, 9), None);
        n.step(20 * MS, lens(1, 1.0, true));
        assert_eq!(shown(&mut n, 21), Some((d, 0)));
        // the lens leaves mid-visit: aborted, nothing mislabelled
        n.step(22 * MS, lens(0, 0.5, false));
        assert_eq!(shown(&mut n, 23), None);
        assert_eq!(n.stats().aborted, 1);
        // a stale lens state starts nothing
        n.step(24 * MS, lens(1, 1.0, true));
        assert_eq!(shown(&mut n, 24 + 300), None, "state is 300 ms old");
    }

    #[test]
    fn a_held_lens_repeats_and_bad_patterns_are_errors() {
        let mut n = node();
        n.step(0, lens(1, 1.0, true));
        let count = (1..200).filter(|&t| {
            n.step(t * MS, lens(1, 1.0, true));
            shown(&mut n, t).is_some()
        });
        // 4 frames per set, then 50 ms of rest: 4 sets in 200 ms
        assert_eq!(count.count(), 16);
        let mut bad = PatternProjectorNode::new(
            Box::new(SimProjector::new(vec![1])),
            node().subranges.clone(),
            &ProjectorParams { dark_frame: false, ..ProjectorParams::default() },
        );
        bad.step(0, lens(1, 1.0, true));
        assert_eq!(shown(&mut bad, 1), None);
        assert!(bad.stats().last_error.as_deref().unwrap().contains("not in the projector's table"));
    }

    #[test]
    fn a_visit_run_as_one_sequence_is_programmed_once_and_stamped_on_its_own_clock() {
        let mut n = node();
        let period_ns = (1e9 / ProjectorParams::default().frame_rate_hz) as i64;
        n.step(0, lens(0, 0.5, true));
        // the node's timer fires late and unevenly; the projector's frames do not
        let stamps: Vec<i64> = [1, 9, 12, 19]
            .iter()
            .map(|&t| n.step(t * MS, ProjectorInput::Slot)[0].header.stamp.as_nanos() as i64)
            .collect();
        assert_eq!(stamps, [MS, MS + period_ns, MS + 2 * period_ns, MS + 3 * period_ns]);
        assert_eq!((n.stats().sequences, n.stats().visits, n.stats().shown), (1, 1, 4));
        // per frame instead: each state is stamped when its slot came
        let mut f = PatternProjectorNode::new(
            Box::new(SimProjector::new(vec![3, 3])),
            node().subranges.clone(),
            &ProjectorParams { visit_sequence: false, ..ProjectorParams::default() },
        );
        f.step(0, lens(0, 0.5, true));
        let stamps: Vec<u64> =
            [1, 9].iter().map(|&t| f.step(t * MS, ProjectorInput::Slot)[0].header.stamp.as_nanos()).collect();
        assert_eq!(stamps, [MS as u64, 9 * MS as u64]);
        assert_eq!(f.stats().sequences, 0);
        // a sequence with a pattern the projector lacks is refused before any of it runs
        let mut bad = PatternProjectorNode::new(
            Box::new(SimProjector::new(vec![3, 2])),
            node().subranges.clone(),
            &ProjectorParams::default(),
        );
        bad.step(0, lens(1, 1.0, true));
        assert!(bad.step(MS, ProjectorInput::Slot).is_empty());
        assert!(bad.stats().last_error.as_deref().unwrap().contains("not in the projector's table"));
    }

    #[test]
    fn a_held_lens_without_rest_leaves_a_slot_idle_every_sync_marker() {
        let with = |sync_marker_ms: f64| {
            let p = ProjectorParams { repeat_after_ms: 0.0, sync_marker_ms, ..ProjectorParams::default() };
            let mut n = PatternProjectorNode::new(
                Box::new(SimProjector::new(vec![3, 3])),
                node().subranges.clone(),
                &p,
            );
            n.step(0, lens(1, 1.0, true));
            // one slot a millisecond for two seconds, the lens held and reporting
            let idle: Vec<i64> = (1..2000)
                .filter(|&t| {
                    n.step(t * MS, lens(1, 1.0, true));
                    shown(&mut n, t).is_none()
                })
                .collect();
            (idle, n.stats().marker_slots)
        };
        let (idle, markers) = with(500.0);
        // one at the first visit start 500 ms or more after the first slot or the last idle one (a
        // visit is 4 slots): never inside a visit
        let mut last = 1;
        for &t in &idle {
            assert!((500..504).contains(&(t - last)), "idle slots (ms): {idle:?}");
            last = t;
        }
        assert_eq!((idle.len(), markers), (3, 3), "idle slots (ms): {idle:?}");
        let (idle, markers) = with(0.0);
        assert_eq!((idle.len(), markers), (0, 0), "no marker: a gapless train");
    }
}
