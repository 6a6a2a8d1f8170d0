//! The frame sync against the simulated trigger line, on an injected clock: a 170 Hz trigger
//! train of sub-range visits (a dark frame and five shifts, then idle slots while the lens
//! moves), the camera's frames stamped on its own drifting clock and arriving 12–40 ms later,
//! the projector's states reaching the grabber 0.2–3 ms after their edge. The truth of every
//! frame (which edge started it, or none) is kept beside it and never shown to the sync; every
//! label the sync gives is checked against it.

use coax_camera::sim_line::{LineFaults, SimTriggerLine};
use coax_camera::sync::{ExtraFrame, FrameStamp, FrameSync, MissingFrame, SyncConfig, SyncEvent};
use std::collections::{BTreeMap, HashMap};

const PERIOD_NS: i64 = 5_882_353;

/// (visit, slot): what a trigger said was shown
type Label = (u32, u32);

/// What really happened to one frame.
#[derive(Debug, Clone, Copy)]
struct Truth {
    /// the edge's label, `None` for a spurious edge
    label: Option<Label>,
}

#[derive(Debug)]
enum Input {
    Trigger {
        host_ns: i64,
        label: Label,
    },
    /// `serial`: the frame's key in the truth (the camera's counter restarts with it)
    Frame {
        stamp: FrameStamp,
        serial: u64,
    },
    Tick,
}

struct Run {
    inputs: BTreeMap<(i64, u64), Input>,
    truth: HashMap<u64, Truth>,
    /// labels whose edge was missed or whose frame was lost
    not_delivered: Vec<Label>,
    triggers: usize,
    delivered: usize,
}

struct Train {
    visits: u32,
    slots_per_visit: u32,
    idle_slots: u32,
    /// camera restarts before this visit
    restart_at_visit: Option<u32>,
    /// the states reach the grabber this much later than usual (slower than the frames)
    state_delay_ns: i64,
    /// the camera streams from this visit on (the projector ran before it)
    camera_from_visit: u32,
    /// one slot left idle after every this many visits (the projector's sync marker; 0: none)
    marker_every_visits: u32,
}

impl Default for Train {
    fn default() -> Self {
        Self {
            visits: 400,
            slots_per_visit: 6,
            idle_slots: 5,
            restart_at_visit: None,
            state_delay_ns: 0,
            camera_from_visit: 0,
            marker_every_visits: 0,
        }
    }
}

fn uniform(rng: &mut u64) -> f64 {
    *rng ^= *rng << 13;
    *rng ^= *rng >> 7;
    *rng ^= *rng << 17;
    (*rng >> 11) as f64 / (1u64 << 53) as f64
}

fn simulate(train: &Train, faults: LineFaults, seed: u64) -> Run {
    let mut line = SimTriggerLine::new(faults, seed);
    let mut rng = seed | 1;
    let t0 = 1_767_000_000_000_000_000i64;
    let mut run = Run {
        inputs: BTreeMap::new(),
        truth: HashMap::new(),
        not_delivered: Vec::new(),
        triggers: 0,
        delivered: 0,
    };
    let (mut slot, mut seq, mut last_arrival, mut serial) = (0i64, 0u64, 0i64, 0u64);
    let mut key = |t: i64| {
        seq += 1;
        (t, seq)
    };
    for visit in 0..train.visits {
        if train.restart_at_visit == Some(visit) {
            line.restart(t0 + slot * PERIOD_NS);
        }
        for s in 0..train.slots_per_visit {
            let stamp = t0 + slot * PERIOD_NS;
            // the projector's edge is where its state says, within its timer's jitter
            let edge = stamp + ((uniform(&mut rng) - 0.5) * 200_000.0) as i64;
            let label = (visit, s);
            let heard = stamp + 200_000 + (uniform(&mut rng) * 2_800_000.0) as i64 + train.state_delay_ns;
            run.inputs.insert(key(heard), Input::Trigger { host_ns: stamp, label });
            run.triggers += 1;
            if visit < train.camera_from_visit {
                slot += 1;
                continue;
            }
            let out = line.edge(edge);
            if out.missed || out.lost > 0 && out.exposures.iter().all(|e| e.spurious) {
                run.not_delivered.push(label);
            }
            for e in out.exposures {
                let arrival = (e.host_ns + 12_000_000 + (uniform(&mut rng) * 28_000_000.0) as i64)
                    .max(last_arrival + 1000);
                last_arrival = arrival;
                serial += 1;
                run.truth.insert(serial, Truth { label: (!e.spurious).then_some(label) });
                let stamp = FrameStamp {
                    frame_id: e.frame_id,
                    device_ns: e.device_ns,
                    arrival_ns: arrival,
                    skipped_before: e.skipped_before,
                };
                run.inputs.insert(key(arrival), Input::Frame { stamp, serial });
                run.delivered += 1;
            }
            slot += 1;
        }
        slot += i64::from(train.idle_slots);
        if train.marker_every_visits > 0 && (visit + 1).is_multiple_of(train.marker_every_visits) {
            slot += 1;
        }
    }
    let end = t0 + (slot + 200) * PERIOD_NS;
    let mut t = t0;
    while t < end {
        run.inputs.insert(key(t), Input::Tick);
        t += 10_000_000;
    }
    run
}

#[derive(Debug, Default)]
struct Outcome {
    matched: usize,
    mislabelled: usize,
    missing: HashMap<&'static str, usize>,
    extra: HashMap<&'static str, usize>,
    /// missing labels that were in fact delivered (a frame the sync failed to tie)
    missing_but_delivered_after_lock: usize,
    /// extra frames that had a real edge, after the first lock
    extra_real_after_lock: usize,
    locks: u64,
}

fn play(run: Run, cfg: SyncConfig) -> Outcome {
    let mut sync = FrameSync::<Label, u64>::new(cfg);
    let mut o = Outcome::default();
    let not_delivered: std::collections::HashSet<Label> = run.not_delivered.iter().copied().collect();
    for ((now, _), input) in run.inputs {
        let events = match input {
            Input::Trigger { host_ns, label } => sync.trigger(now, host_ns, label),
            Input::Frame { stamp, serial } => sync.frame(now, stamp, serial),
            Input::Tick => sync.tick(now),
        };
        let locked_once = sync.stats().locks > 0;
        for e in events {
            match e {
                SyncEvent::Matched { label, frame, .. } => {
                    o.matched += 1;
                    if run.truth[&frame].label != Some(label) {
                        o.mislabelled += 1;
                    }
                }
                SyncEvent::Missing { label, why } => {
                    *o.missing.entry(format!("{why:?}").leak()).or_default() += 1;
                    if locked_once && why != MissingFrame::NotLocked && !not_delivered.contains(&label) {
                        o.missing_but_delivered_after_lock += 1;
                    }
                }
                SyncEvent::Extra { frame, why, .. } => {
                    *o.extra.entry(format!("{why:?}").leak()).or_default() += 1;
                    if locked_once && why == ExtraFrame::NoTrigger && run.truth[&frame].label.is_some() {
                        o.extra_real_after_lock += 1;
                    }
                }
            }
        }
    }
    o.locks = sync.stats().locks;
    let (t, f) = sync.pending();
    assert_eq!((t, f), (0, 0), "everything is reported by the end");
    o
}

fn count(m: &HashMap<&'static str, usize>, k: &str) -> usize {
    m.get(k).copied().unwrap_or(0)
}

#[test]
fn a_clean_line_ties_every_frame_to_its_trigger() {
    let run = simulate(&Train::default(), LineFaults { jitter_ns: 20_000, ..LineFaults::default() }, 1);
    let (triggers, delivered) = (run.triggers, run.delivered);
    let o = play(run, SyncConfig::default());
    println!("clean: {triggers} triggers, {delivered} frames: {o:?}");
    assert_eq!(o.mislabelled, 0);
    assert_eq!(o.locks, 1);
    // only the frames before the lock (the first visits, waiting for a gap to align on) are
    // not tied; they are reported, not guessed
    let unlocked = count(&o.extra, "NotLocked");
    assert!(o.matched + unlocked == delivered && unlocked <= 12, "{o:?}");
    assert_eq!(o.matched + count(&o.missing, "NotLocked"), triggers, "{o:?}");
}

#[test]
fn missed_spurious_and_lost_frames_are_reported_and_never_shift_the_labels() {
    let faults = LineFaults {
        missed_ratio: 0.01,
        spurious_ratio: 0.01,
        lost_ratio: 0.005,
        clock_drift_ppm: 100.0,
        jitter_ns: 20_000,
        ..LineFaults::default()
    };
    let run = simulate(&Train::default(), faults, 7);
    let (triggers, delivered, not_delivered) = (run.triggers, run.delivered, run.not_delivered.len());
    let o = play(run, SyncConfig::default());
    println!("faults: {triggers} triggers, {delivered} frames, {not_delivered} edges without a frame: {o:?}");
    assert_eq!(o.mislabelled, 0, "{o:?}");
    assert_eq!(o.missing_but_delivered_after_lock, 0, "a delivered frame was reported missing: {o:?}");
    assert_eq!(o.extra_real_after_lock, 0, "a real frame was thrown away as extra: {o:?}");
    let reported_missing =
        count(&o.missing, "NoFrame") + count(&o.missing, "LostOnLink") + count(&o.missing, "TimedOut");
    assert!(
        reported_missing + 12 >= not_delivered && reported_missing <= not_delivered,
        "{reported_missing} reported missing of {not_delivered}: {o:?}"
    );
    assert!(count(&o.missing, "LostOnLink") > 0 && count(&o.extra, "NoTrigger") > 10, "{o:?}");
}

#[test]
fn a_camera_restart_drops_the_lock_and_it_locks_again() {
    let train = Train { restart_at_visit: Some(200), ..Train::default() };
    let run = simulate(&train, LineFaults { jitter_ns: 20_000, ..LineFaults::default() }, 3);
    let o = play(run, SyncConfig::default());
    println!("restart: {o:?}");
    assert_eq!(o.mislabelled, 0);
    assert_eq!(o.locks, 2, "{o:?}");
    assert!(o.matched > 2 * 6 * 190, "{o:?}");
}

#[test]
fn states_slower_than_the_frames_still_tie() {
    // the projector's states take 60 ms, longer than a frame's transfer
    let train = Train { state_delay_ns: 60_000_000, ..Train::default() };
    let run =
        simulate(&train, LineFaults { missed_ratio: 0.01, jitter_ns: 20_000, ..LineFaults::default() }, 5);
    let o = play(run, SyncConfig::default());
    println!("slow states: {o:?}");
    assert_eq!(o.mislabelled, 0);
    assert!(o.matched > 6 * 380, "{o:?}");
}

#[test]
fn a_train_without_gaps_is_never_guessed_at() {
    // one sub-range held: every slot shows a pattern, so any offset by whole periods explains
    // the frames as well as the true one
    let train = Train { visits: 100, idle_slots: 0, ..Train::default() };
    let run = simulate(&train, LineFaults::default(), 9);
    let delivered = run.delivered;
    let o = play(run, SyncConfig::default());
    assert_eq!((o.matched, o.locks), (0, 0), "{o:?}");
    assert_eq!(count(&o.extra, "NotLocked"), delivered);
}

#[test]
fn a_held_lens_train_locks_on_the_projectors_sync_marker() {
    // the same held lens, with one slot left idle every 14 visits (0.5 s at 170 Hz: the
    // pattern_projector's `sync_marker_ms`), and the line's faults besides
    let train = Train { visits: 200, idle_slots: 0, marker_every_visits: 14, ..Train::default() };
    let faults =
        LineFaults { missed_ratio: 0.01, spurious_ratio: 0.01, lost_ratio: 0.005, ..LineFaults::default() };
    let run = simulate(&train, faults, 21);
    let delivered = run.delivered;
    let o = play(run, SyncConfig::default());
    assert!(o.locks >= 1, "{o:?}");
    assert_eq!(o.mislabelled, 0, "{o:?}");
    // all but the frames before the first marker (14 visits of 6) are tied
    assert!(o.matched + 6 * 14 + delivered / 20 >= delivered, "{} of {delivered} tied: {o:?}", o.matched);
    assert_eq!((o.missing_but_delivered_after_lock, o.extra_real_after_lock), (0, 0), "{o:?}");
}

#[test]
fn taking_the_next_frame_for_the_next_trigger_mislabels_after_one_missed_edge() {
    // the way the grabber would label frames without the sync, on the same faults: what it
    // costs
    let faults = LineFaults { missed_ratio: 0.01, spurious_ratio: 0.01, ..LineFaults::default() };
    let run = simulate(&Train::default(), faults, 7);
    let mut triggers = Vec::new();
    let mut frames = Vec::new();
    for input in run.inputs.values() {
        match input {
            Input::Trigger { label, .. } => triggers.push(*label),
            Input::Frame { serial, .. } => frames.push(*serial),
            Input::Tick => {}
        }
    }
    let wrong = triggers.iter().zip(&frames).filter(|(l, f)| run.truth[*f].label != Some(**l)).count();
    println!("naive: {wrong} of {} frames mislabelled", frames.len());
    assert!(wrong > frames.len() / 10);
}

#[test]
fn heavy_faults_on_many_seeds_never_mislabel() {
    let faults = LineFaults {
        missed_ratio: 0.03,
        spurious_ratio: 0.03,
        lost_ratio: 0.02,
        clock_drift_ppm: 200.0,
        jitter_ns: 100_000,
        ..LineFaults::default()
    };
    let mut totals = (0, 0, 0);
    for seed in 1..=20 {
        let train = Train { visits: 150, camera_from_visit: (seed % 3) as u32 * 7, ..Train::default() };
        let run = simulate(&train, faults, seed);
        let delivered = run.delivered;
        let o = play(run, SyncConfig::default());
        assert_eq!(o.mislabelled, 0, "seed {seed}: {o:?}");
        assert_eq!(o.extra_real_after_lock, 0, "seed {seed}: {o:?}");
        assert_eq!(o.missing_but_delivered_after_lock, 0, "seed {seed}: {o:?}");
        assert!(o.matched > delivered * 9 / 10, "seed {seed}: {o:?}");
        totals = (totals.0 + o.matched, totals.1 + delivered, totals.2 + o.mislabelled);
    }
    println!("heavy faults, 20 seeds: {} of {} frames tied, {} mislabelled", totals.0, totals.1, totals.2);
}

#[test]
fn a_camera_that_starts_after_the_projector_locks_without_guessing() {
    let train = Train { camera_from_visit: 40, ..Train::default() };
    let run = simulate(&train, LineFaults { jitter_ns: 20_000, ..LineFaults::default() }, 11);
    let o = play(run, SyncConfig::default());
    println!("late camera: {o:?}");
    assert_eq!(o.mislabelled, 0);
    assert_eq!(o.matched, 6 * 360, "{o:?}");
    assert_eq!(count(&o.missing, "NotLocked"), 6 * 40, "the triggers before the camera streamed: {o:?}");
}
