//! Sensor and scene TOML on arbitrary text (the first byte picks which): no panic; a config
//! that loads holds only finite values where the loader promises them.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    if which % 2 == 0 {
        if let Ok(cfg) = coax_sim::SensorConfig::from_toml_str(text, Path::new("fuzz.toml")) {
            for s in &cfg.subranges {
                assert!(s.tl_power_dpt.is_finite() && s.exposure_us.is_finite(), "a non-finite value was accepted");
            }
        }
    } else {
        let _ = coax_sim::Scene::from_toml_str(text, Path::new("fuzz.toml"));
    }
});
