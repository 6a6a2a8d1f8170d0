//! The camera_grabber's trigger logic: which exposure a projector trigger becomes, stamped with
//! the lens state received from the lens_controller. A trigger with no fresh lens state, a lens
//! in manual mode, or an unsettled lens (unless kept) is skipped and counted by reason: a frame
//! is never labelled with a sub-range or power it was not taken under.

use coax_camera::Exposure;
use coax_msgs::coax_msgs::{LensState, PatternState};

/// Why a trigger gave no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Skip {
    /// no lens state received yet, or none recently
    NoLensState,
    /// the lens is in manual mode (no sub-range)
    ManualLens,
    /// the lens was moving and unsettled frames are not kept
    Unsettled,
}

/// Totals for diagnostics.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct GrabberStats {
    /// triggers received
    pub triggers: u64,
    /// exposures requested
    pub exposures: u64,
    /// skipped: no lens state
    pub skipped_no_lens: u64,
    /// skipped: manual lens
    pub skipped_manual: u64,
    /// skipped (or flagged, when kept): lens not settled
    pub unsettled: u64,
}

/// Trigger → exposure.
#[derive(Debug, Clone)]
pub struct TriggerLogic {
    lens: Option<(LensState, i64)>,
    epoch_ns: i64,
    sequence: u64,
    subranges: u8,
    keep_unsettled: bool,
    lens_timeout_ns: i64,
    stats: GrabberStats,
}

impl TriggerLogic {
    /// Logic for a sensor of `subranges` sub-ranges; sensor time counts from `epoch_ns`.
    pub fn new(subranges: u8, keep_unsettled: bool, lens_timeout_ms: f64, epoch_ns: i64) -> Self {
        Self {
            lens: None,
            epoch_ns,
            sequence: 0,
            subranges,
            keep_unsettled,
            lens_timeout_ns: (lens_timeout_ms * 1e6) as i64,
            stats: GrabberStats::default(),
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &GrabberStats {
        &self.stats
    }

    /// A lens state arrived at `now_ns`.
    pub fn lens(&mut self, now_ns: i64, state: LensState) {
        self.lens = Some((state, now_ns));
    }

    /// The exposure of a trigger received at `now_ns`, or why there is none.
    pub fn trigger(&mut self, now_ns: i64, p: &PatternState) -> Result<Exposure, Skip> {
        self.stats.triggers += 1;
        let Some((l, _)) = self.lens.as_ref().filter(|(_, at)| now_ns - at <= self.lens_timeout_ns) else {
            self.stats.skipped_no_lens += 1;
            return Err(Skip::NoLensState);
        };
        if l.subrange >= self.subranges {
            self.stats.skipped_manual += 1;
            return Err(Skip::ManualLens);
        }
        if !l.settled {
            self.stats.unsettled += 1;
            if !self.keep_unsettled {
                return Err(Skip::Unsettled);
            }
        }
        // mid-exposure: the pattern became visible at its stamp and stays for its exposure
        let stamp_ns = p.header.stamp.as_nanos() + (f64::from(p.exposure_us) * 500.0) as u64;
        let e = Exposure {
            sequence: self.sequence,
            stamp_ns,
            time_s: (stamp_ns as i64 - self.epoch_ns).max(0) as f64 * 1e-9,
            subrange: l.subrange,
            lens_power_dpt: Some(l.power_dpt),
            lens_settled: l.settled,
            pattern_id: p.pattern_id,
            pattern_shift: p.pattern_shift,
        };
        self.sequence += 1;
        self.stats.exposures += 1;
        Ok(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use coax_msgs::std_msgs::Header;

    #[test]
    fn triggers_take_the_received_lens_state_or_are_skipped() {
        let mut g = TriggerLogic::new(3, false, 200.0, 0);
        let p = PatternState {
            header: Header::new(10_000_000, ""),
            pattern_id: 1,
            pattern_shift: 2,
            exposure_us: 2000.0,
            ..Default::default()
        };
        assert_eq!(g.trigger(10_000_000, &p), Err(Skip::NoLensState));
        g.lens(0, LensState { subrange: 1, power_dpt: 1.01, settled: false, ..Default::default() });
        assert_eq!(g.trigger(10_000_000, &p), Err(Skip::Unsettled));
        g.lens(0, LensState { subrange: 255, settled: true, ..Default::default() });
        assert_eq!(g.trigger(10_000_000, &p), Err(Skip::ManualLens));
        g.lens(0, LensState { subrange: 1, power_dpt: 1.0, settled: true, ..Default::default() });
        let e = g.trigger(10_000_000, &p).unwrap_or_else(|s| panic!("{s:?}"));
        assert_eq!(
            (e.subrange, e.lens_power_dpt, e.pattern_shift, e.sequence, e.stamp_ns),
            (1, Some(1.0), 2, 0, 11_000_000)
        );
        assert_eq!(g.trigger(300_000_000, &p), Err(Skip::NoLensState), "a 300 ms old state is stale");
        let mut keep = TriggerLogic::new(3, true, 200.0, 0);
        keep.lens(0, LensState { subrange: 0, settled: false, ..Default::default() });
        assert!(keep.trigger(1, &p).is_ok_and(|e| !e.lens_settled));
        assert_eq!(
            (g.stats().unsettled, g.stats().skipped_manual, g.stats().skipped_no_lens, g.stats().exposures),
            (1, 1, 2, 1)
        );
    }
}
