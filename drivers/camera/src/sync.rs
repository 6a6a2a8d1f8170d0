//! Ties hardware-triggered frames to the exposures that triggered them. On the rig the
//! projector is the timing master (hardware.md §4): its TRIG_OUT starts every exposure, and the
//! host learns what was shown from the projector's `PatternState`s, over another path and with
//! another latency than the frames. Taking "the next frame" for "the next trigger" mislabels
//! every later frame once the camera misses one edge or sees a spurious one, and a missed edge
//! leaves no gap in the camera's frame counter. So frames are matched by time: the camera's
//! exposure-start stamp, mapped to host time through an offset learned from the trigger train,
//! must fall within a tolerance of one trigger. A trigger without a frame is reported missing,
//! a frame without a trigger extra; neither shifts the labels of the others.
//!
//! The offset is learned (the sync *locks*) only when exactly one offset explains every pending
//! frame: a periodic train is ambiguous by one period until a gap in it (the idle slots while
//! the lens moves between sub-ranges, or the pattern_projector's sync marker: an idle slot at
//! least every `sync_marker_ms` while a lens is held) is among the frames, and until then frames
//! wait (up to `max_wait_ns`) rather than being guessed at. The lock follows clock drift through the match
//! errors and is dropped when frames stop being explained (a camera restarted, its clock reset).

use std::collections::VecDeque;

/// Host time now, ns since the Unix epoch (the clock triggers and arrivals are stamped on).
pub fn host_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// Tolerances of the matching.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SyncConfig {
    /// a frame belongs to a trigger when its exposure start, in host time, is this close, ns
    /// (below half the shortest trigger period, above the trigger stamps' jitter)
    pub tolerance_ns: i64,
    /// how long a trigger waits for its frame, and a frame for its trigger, ns
    pub max_wait_ns: i64,
    /// longest exposure-start → arrival time of a frame (exposure, readout, transfer), ns. The
    /// sub-range schedule repeats itself, so an offset of one whole schedule explains the frames
    /// as well as the true one; only this bound (and that a frame cannot arrive before its
    /// trigger) tells them apart while locking. Keep it below the true latency plus the
    /// schedule's period.
    pub max_latency_ns: i64,
    /// frames (the newest pending ones) that one offset, and no other, must explain before the
    /// sync locks (they must fit in `max_wait_ns`: 8 frames are 0.5 s at 15 Hz)
    pub lock_frames: usize,
    /// consecutive frames without a trigger that drop the lock
    pub unlock_after: usize,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            tolerance_ns: 1_000_000,
            max_wait_ns: 1_000_000_000,
            max_latency_ns: 60_000_000,
            lock_frames: 8,
            unlock_after: 3,
        }
    }
}

/// When and how a frame arrived, as the camera reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameStamp {
    /// the camera's frame counter (GigE Vision block id)
    pub frame_id: u64,
    /// exposure start on the camera's clock, ns
    pub device_ns: i64,
    /// host time the frame arrived, ns
    pub arrival_ns: i64,
    /// frames the camera's counter skipped just before this one (lost on the link)
    pub skipped_before: u64,
}

/// Why a trigger got no frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissingFrame {
    /// a later frame matched a later trigger: the camera missed this edge, or its frame was lost
    /// without the counter showing it
    NoFrame,
    /// the camera's counter skipped a frame here: lost on the link
    LostOnLink,
    /// no frame came within `max_wait_ns`
    TimedOut,
    /// the sync was not locked, so no frame could be tied to it
    NotLocked,
}

/// Why a frame got no trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExtraFrame {
    /// no trigger near its time: a spurious edge, or a trigger whose state never reached us
    NoTrigger,
    /// the sync was not locked (no offset explains the frames yet)
    NotLocked,
    /// the camera's clock went backwards (it restarted): the lock is dropped
    ClockReset,
}

/// What the sync decided.
#[derive(Debug, Clone, PartialEq)]
pub enum SyncEvent<T, F> {
    /// `frame` was exposed under `label`'s trigger
    Matched {
        /// the trigger's label (what the frame is stamped with)
        label: T,
        /// the frame
        frame: F,
        /// its stamp
        stamp: FrameStamp,
        /// frame time (host clock, through the offset) minus trigger time, ns
        error_ns: i64,
    },
    /// a trigger without a frame
    Missing {
        /// the trigger's label
        label: T,
        /// why
        why: MissingFrame,
    },
    /// a frame without a trigger: not published, never labelled
    Extra {
        /// the frame
        frame: F,
        /// its stamp
        stamp: FrameStamp,
        /// why
        why: ExtraFrame,
    },
}

/// Totals for diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SyncStats {
    /// frames tied to their trigger
    pub matched: u64,
    /// triggers whose edge the camera missed (a later one matched)
    pub missing_no_frame: u64,
    /// triggers whose frame the link lost
    pub missing_lost_on_link: u64,
    /// triggers that waited out `max_wait_ns`
    pub missing_timed_out: u64,
    /// triggers before the sync locked
    pub missing_not_locked: u64,
    /// frames without a trigger while locked
    pub extra_no_trigger: u64,
    /// frames before the sync locked
    pub extra_not_locked: u64,
    /// frames after the camera's clock went backwards
    pub extra_clock_reset: u64,
    /// times the sync locked
    pub locks: u64,
    /// times the lock was dropped
    pub unlocks: u64,
    /// largest |match error| since the last lock, ns
    pub max_abs_error_ns: i64,
}

struct PendingTrigger<T> {
    host_ns: i64,
    received_ns: i64,
    label: T,
}

/// The matcher. `T`: a trigger's label (the exposure); `F`: the frame.
pub struct FrameSync<T, F> {
    cfg: SyncConfig,
    triggers: VecDeque<PendingTrigger<T>>,
    /// host times of the triggers since the last matched one (of the last `3 · max_wait_ns`),
    /// the expired ones too: a lock must be unique among all of them, not only among those
    /// still waiting. A pending frame cannot belong to a trigger at or before the last match
    /// (frames come in exposure order), which is what keeps a restarted camera from aligning
    /// with a visit it did not see.
    history: VecDeque<i64>,
    frames: VecDeque<(FrameStamp, F)>,
    /// host time − device time, ns
    offset_ns: Option<f64>,
    last_device_ns: Option<i64>,
    /// frames the counter skipped, not yet attributed to a trigger
    lost_on_link: u64,
    unexplained_run: usize,
    /// no frame matched since the lock: triggers before the first match were shown before the
    /// camera streamed, not missed by it
    fresh_lock: bool,
    stats: SyncStats,
}

impl<T, F> std::fmt::Debug for FrameSync<T, F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSync")
            .field("offset_ns", &self.offset_ns)
            .field("pending_triggers", &self.triggers.len())
            .field("pending_frames", &self.frames.len())
            .field("stats", &self.stats)
            .finish()
    }
}

impl<T, F> FrameSync<T, F> {
    /// An unlocked sync.
    pub fn new(cfg: SyncConfig) -> Self {
        Self {
            cfg,
            triggers: VecDeque::new(),
            history: VecDeque::new(),
            frames: VecDeque::new(),
            offset_ns: None,
            last_device_ns: None,
            lost_on_link: 0,
            unexplained_run: 0,
            fresh_lock: false,
            stats: SyncStats::default(),
        }
    }

    /// Totals so far.
    pub fn stats(&self) -> &SyncStats {
        &self.stats
    }

    /// Host time minus camera time, ns, while locked.
    pub fn offset_ns(&self) -> Option<i64> {
        self.offset_ns.map(|o| o.round() as i64)
    }

    /// Triggers and frames waiting for each other.
    pub fn pending(&self) -> (usize, usize) {
        (self.triggers.len(), self.frames.len())
    }

    /// A trigger that started an exposure at `host_ns`, learned at `now_ns`.
    pub fn trigger(&mut self, now_ns: i64, host_ns: i64, label: T) -> Vec<SyncEvent<T, F>> {
        // stamps usually come in order; a late one is put in its place
        let at = self.triggers.iter().rposition(|t| t.host_ns <= host_ns).map_or(0, |i| i + 1);
        self.triggers.insert(at, PendingTrigger { host_ns, received_ns: now_ns, label });
        let at = self.history.iter().rposition(|&t| t <= host_ns).map_or(0, |i| i + 1);
        self.history.insert(at, host_ns);
        while self.history.front().is_some_and(|&t| host_ns - t > 3 * self.cfg.max_wait_ns) {
            self.history.pop_front();
        }
        self.advance(now_ns)
    }

    /// A frame that arrived.
    pub fn frame(&mut self, now_ns: i64, stamp: FrameStamp, frame: F) -> Vec<SyncEvent<T, F>> {
        let mut out = Vec::new();
        if self.last_device_ns.is_some_and(|last| stamp.device_ns < last) {
            // a restarted camera counts from zero again: nothing it sent before can be trusted
            // to line up with what it sends now
            self.unlock();
            for (s, f) in self.frames.drain(..) {
                self.stats.extra_clock_reset += 1;
                out.push(SyncEvent::Extra { frame: f, stamp: s, why: ExtraFrame::ClockReset });
            }
        }
        self.last_device_ns = Some(stamp.device_ns);
        self.lost_on_link += stamp.skipped_before;
        self.frames.push_back((stamp, frame));
        out.extend(self.advance(now_ns));
        out
    }

    /// Time passed: what waited too long is reported.
    pub fn tick(&mut self, now_ns: i64) -> Vec<SyncEvent<T, F>> {
        self.advance(now_ns)
    }

    fn unlock(&mut self) {
        if self.offset_ns.take().is_some() {
            self.stats.unlocks += 1;
        }
        self.unexplained_run = 0;
    }

    fn advance(&mut self, now_ns: i64) -> Vec<SyncEvent<T, F>> {
        let mut out = Vec::new();
        if self.offset_ns.is_none() {
            self.try_lock();
        }
        if self.offset_ns.is_some() {
            self.match_locked(now_ns, &mut out);
        }
        self.expire(now_ns, &mut out);
        out
    }

    fn nearest_trigger(&self, host_ns: f64) -> Option<(usize, f64)> {
        // triggers are sorted: the nearest is at the partition point or just before it
        let i = self.triggers.partition_point(|t| (t.host_ns as f64) < host_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| self.triggers.get(j).map(|t| (j, t.host_ns as f64 - host_ns)))
            .min_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
    }

    /// Error to the nearest trigger of the history, for a frame exposed at `host_ns` (through a
    /// candidate offset) that arrived at `arrival_ns`; `None` when that trigger could not have
    /// started it (after its arrival, or longer before it than `max_latency_ns`).
    fn nearest_seen(&self, host_ns: f64, arrival_ns: i64) -> Option<f64> {
        let i = self.history.partition_point(|&t| (t as f64) < host_ns);
        let (tol, latency) = (self.cfg.tolerance_ns, self.cfg.max_latency_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| self.history.get(j))
            .filter(|&&t| t <= arrival_ns + tol && arrival_ns - t <= latency)
            .map(|&t| t as f64 - host_ns)
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
    }

    fn try_lock(&mut self) {
        if self.frames.len() < self.cfg.lock_frames || self.triggers.is_empty() {
            return;
        }
        let tol = self.cfg.tolerance_ns as f64;
        // every offset that ties the first frame to some trigger is a candidate; one that
        // explains every pending frame, alone, is the lock
        // the newest frames: an older spurious one must not hold the lock off until it expires
        let window = self.frames.range(self.frames.len() - self.cfg.lock_frames..);
        let mut explaining: Vec<f64> = Vec::new();
        let first = self.frames[self.frames.len() - self.cfg.lock_frames].0.device_ns as f64;
        for &t in &self.history {
            let c = t as f64 - first;
            let all = window.clone().all(|(s, _)| {
                self.nearest_seen(s.device_ns as f64 + c, s.arrival_ns).is_some_and(|e| e.abs() <= tol)
            });
            if all {
                explaining.push(c);
                if explaining.len() > 1 {
                    return;
                }
            }
        }
        let [c] = explaining[..] else { return };
        // the frames must be waiting for triggers still pending, or they cannot be tied
        let pending = window
            .clone()
            .all(|(s, _)| self.nearest_trigger(s.device_ns as f64 + c).is_some_and(|(_, e)| e.abs() <= tol));
        if !pending {
            return;
        }
        // refine to the mean error over the frames
        let mean =
            window.filter_map(|(s, _)| self.nearest_seen(s.device_ns as f64 + c, s.arrival_ns)).sum::<f64>()
                / self.cfg.lock_frames as f64;
        self.offset_ns = Some(c + mean);
        self.fresh_lock = true;
        self.stats.locks += 1;
        self.stats.max_abs_error_ns = 0;
    }

    fn missing_reason(&mut self) -> MissingFrame {
        if self.lost_on_link > 0 {
            self.lost_on_link -= 1;
            MissingFrame::LostOnLink
        } else {
            MissingFrame::NoFrame
        }
    }

    fn count_missing(&mut self, why: MissingFrame) {
        match why {
            MissingFrame::NoFrame => self.stats.missing_no_frame += 1,
            MissingFrame::LostOnLink => self.stats.missing_lost_on_link += 1,
            MissingFrame::TimedOut => self.stats.missing_timed_out += 1,
            MissingFrame::NotLocked => self.stats.missing_not_locked += 1,
        }
    }

    fn match_locked(&mut self, now_ns: i64, out: &mut Vec<SyncEvent<T, F>>) {
        let tol = self.cfg.tolerance_ns as f64;
        while let (Some(offset), Some((stamp, _))) = (self.offset_ns, self.frames.front()) {
            let (stamp, at) = (*stamp, stamp.device_ns as f64 + offset);
            match self.nearest_trigger(at) {
                Some((i, e)) if e.abs() <= tol => {
                    // frames come in exposure order: a trigger before this one will get none
                    for _ in 0..i {
                        let why =
                            if self.fresh_lock { MissingFrame::NotLocked } else { self.missing_reason() };
                        self.count_missing(why);
                        if let Some(t) = self.triggers.pop_front() {
                            out.push(SyncEvent::Missing { label: t.label, why });
                        }
                    }
                    let (Some(t), Some((_, frame))) = (self.triggers.pop_front(), self.frames.pop_front())
                    else {
                        break;
                    };
                    while self.history.front().is_some_and(|&h| h <= t.host_ns) {
                        self.history.pop_front();
                    }
                    // follow the camera clock's drift, slowly enough that one late stamp
                    // does not move it far
                    self.offset_ns = Some(offset + 0.1 * e);
                    let error_ns = (-e).round() as i64;
                    self.stats.matched += 1;
                    self.stats.max_abs_error_ns = self.stats.max_abs_error_ns.max(error_ns.abs());
                    self.unexplained_run = 0;
                    self.fresh_lock = false;
                    // the counter's skips before a matched frame belong to the triggers between
                    // it and the last match, which were just reported
                    self.lost_on_link = 0;
                    out.push(SyncEvent::Matched { label: t.label, frame, stamp, error_ns });
                }
                _ => {
                    let passed = self.triggers.back().is_some_and(|t| t.host_ns as f64 > at + tol);
                    if !passed && now_ns - stamp.arrival_ns <= self.cfg.max_wait_ns {
                        // its trigger may still be on its way
                        break;
                    }
                    let Some((stamp, frame)) = self.frames.pop_front() else { break };
                    self.stats.extra_no_trigger += 1;
                    out.push(SyncEvent::Extra { frame, stamp, why: ExtraFrame::NoTrigger });
                    self.unexplained_run += 1;
                    if self.unexplained_run >= self.cfg.unlock_after {
                        self.unlock();
                    }
                }
            }
        }
    }

    fn expire(&mut self, now_ns: i64, out: &mut Vec<SyncEvent<T, F>>) {
        let locked = self.offset_ns.is_some();
        while self.triggers.front().is_some_and(|t| now_ns - t.received_ns > self.cfg.max_wait_ns) {
            let why = if locked { MissingFrame::TimedOut } else { MissingFrame::NotLocked };
            self.count_missing(why);
            if let Some(t) = self.triggers.pop_front() {
                out.push(SyncEvent::Missing { label: t.label, why });
            }
        }
        if !locked {
            while self.frames.front().is_some_and(|(s, _)| now_ns - s.arrival_ns > self.cfg.max_wait_ns) {
                if let Some((stamp, frame)) = self.frames.pop_front() {
                    self.stats.extra_not_locked += 1;
                    out.push(SyncEvent::Extra { frame, stamp, why: ExtraFrame::NotLocked });
                }
            }
            if self.frames.is_empty() {
                self.lost_on_link = 0;
            }
        }
    }
}
