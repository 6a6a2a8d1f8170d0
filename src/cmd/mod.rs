//! Subcommands of the `coax` tool, one module each.

pub mod bag;
