//! Integration tests of the projector driver, one module per area.
#![allow(clippy::unwrap_used)]

mod it;
