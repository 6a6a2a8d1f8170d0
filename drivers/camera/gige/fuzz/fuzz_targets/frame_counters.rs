//! coax-gige's loss counters on any sequence of frames (ids, sizes, packet sizes as a camera
//! might report them): never panic, and every frame is counted once as complete or incomplete.
#![no_main]

use coax_gige::{FrameCounters, frames_skipped};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut c = FrameCounters::default();
    let mut n = 0u64;
    for rec in data.chunks_exact(21) {
        let id = u64::from_le_bytes(rec[0..8].try_into().unwrap_or_default());
        let received = u32::from_le_bytes(rec[8..12].try_into().unwrap_or_default()) as usize;
        let expected = u32::from_le_bytes(rec[12..16].try_into().unwrap_or_default()) as usize;
        let packet = u16::from_le_bytes(rec[16..18].try_into().unwrap_or_default());
        let complete = rec[18] & 1 == 1;
        let _ = frames_skipped(id, u64::from(rec[19]) << (rec[20] % 64));
        c.record(id, complete, received, expected, packet);
        n += 1;
    }
    assert_eq!(c.complete_frames + c.incomplete_frames, n);
});
