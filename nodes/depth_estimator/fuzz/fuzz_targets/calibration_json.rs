//! Calibration JSON as a user might hand it over (edited, truncated, from another version):
//! parsing and its checks never panic, and an estimator is built from whatever passes them.
#![no_main]

use coax_depth_estimator::{Calibration, Estimator, EstimatorConfig};
use libfuzzer_sys::fuzz_target;
use std::sync::Arc;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(cal) = Calibration::from_json(text) {
        let _ = Estimator::new(Arc::new(cal), EstimatorConfig::default());
    }
});
