//! Subcommands of the `coax` tool, one module each.

pub mod bag;
pub mod bench;
pub mod certs;
pub mod depth;
pub mod device;
pub mod launch;
pub mod run;
pub mod sim;
pub mod topic;
