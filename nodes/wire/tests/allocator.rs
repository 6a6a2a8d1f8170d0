//! The node processes' allocator setting: large message buffers are reused from message to
//! message instead of being faulted in afresh (`process::keep_large_buffers`).
//!
//! Its own test binary, because the setting is process-wide and must come before other threads.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;

/// Minor page faults of the calling thread so far (`/proc/thread-self/stat`, field 10).
fn minor_faults() -> u64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").expect("/proc/thread-self/stat");
    // the command name (field 2) may hold spaces; the fields after its closing parenthesis don't
    let rest = &stat[stat.rfind(')').expect("stat format") + 2..];
    rest.split(' ').nth(7).expect("minflt field").parse().expect("minflt number")
}

/// What one merged cycle holds at once: a cloud, its encoded copy, two depth-sized images.
fn one_cycle() {
    let buffers: Vec<Vec<u8>> =
        [8_900_000, 8_900_000, 2_200_000, 2_200_000, 4_460_000].into_iter().map(|n| vec![1u8; n]).collect();
    black_box(&buffers);
}

#[test]
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn a_cycles_buffers_are_reused_not_faulted_in_again() {
    coax_wire::process::keep_large_buffers();
    one_cycle();
    let before = minor_faults();
    for _ in 0..20 {
        one_cycle();
    }
    let faults = minor_faults() - before;
    // 26.7 MB a cycle is 6 500 pages of 4 KiB; glibc's own thresholds (mmap above 128 KiB at
    // first, trim above twice the largest freed chunk) fault about that many in every cycle
    let pages_per_cycle = 26_660_000 / 4096;
    assert!(
        faults < pages_per_cycle as u64,
        "{faults} minor faults in 20 cycles: the buffers were handed back to the kernel and faulted in again"
    );
}
