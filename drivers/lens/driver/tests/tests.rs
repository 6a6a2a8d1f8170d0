//! Integration tests of the lens driver: against the simulated LD4 in memory (deterministic,
//! injected clock), over a pseudo-terminal through the real serial stack, and, behind the
//! `hardware-tests` feature, against a real LD4 (see TESTING.md).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod it {
    pub mod common;
    pub mod faults;
    pub mod hardware;
    pub mod memory;
    #[cfg(unix)]
    pub mod pty;
}
