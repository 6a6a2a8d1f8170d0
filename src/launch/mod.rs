//! `coax launch`: launch files (which nodes, their params files, overrides and remaps, the
//! respawn policy), and the launcher that runs them — each node as a child process of this
//! binary (`coax node NAME …`), or all on one zenoh session in this process (`--in-process`) —
//! with per-node log prefixes, respawn, ordered shutdown and a live status line.

pub mod file;
pub mod monitor;
pub mod shm;
pub mod supervisor;

pub use file::LaunchFile;
