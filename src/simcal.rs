//! The calibration of the simulated sensor: simulated flat targets fed to the same
//! `CalibrationBuilder` `coax calibrate` uses, cached per sensor config, so `coax run`,
//! `coax launch` and `coax bench` start from a calibration without a capture bag.

use anyhow::{Context, Result};
use coax_camera::frames::raw_frame;
use coax_depth_estimator::{Calibration, CalibrationBuilder, CalibrationConfig};
use coax_sim::{PlanOptions, Scene, SensorConfig, Simulator};
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

fn file_hash(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(Sha256::digest(&bytes).iter().take(8).map(|b| format!("{b:02x}")).collect())
}

/// The calibration file given, or the cached calibration of this sensor config in `out`, or one
/// built from simulated flat targets (36 distances, 0.30–2.2 m) and cached there.
pub fn sim_calibration(
    given: Option<&Path>,
    sensor_path: &Path,
    sensor: &SensorConfig,
    out: &Path,
    seed: u64,
) -> Result<Arc<Calibration>> {
    if let Some(p) = given {
        return Ok(Arc::new(Calibration::load(p)?));
    }
    let tag = format!(
        "simulated flat targets, sensor config {} sha256:{}",
        sensor_path.display(),
        file_hash(sensor_path)?
    );
    let cache = out.join("calibration.json");
    if let Ok(c) = Calibration::load(&cache)
        && c.source == tag
    {
        println!("using cached calibration {}", cache.display());
        return Ok(Arc::new(c));
    }
    println!(
        "calibrating the simulated sensor from flat targets at 36 distances, 0.30–2.2 m (once; cached)…"
    );
    let t0 = Instant::now();
    let plan = coax_sim::calibration_plan(sensor, 36, 0.30, 2.2, &[0.8, 0.5], 1, PlanOptions::default())?;
    let mut builder = CalibrationBuilder::new(CalibrationConfig::default(), &tag);
    for pass in 0..2u64 {
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(1.0, 0.8), seed + 1000 + pass)?;
        let mut seq = 0;
        for step in &plan {
            sim.set_scene(step.target.scene());
            for pf in &step.frames {
                let f =
                    sim.render_raw_frame(pf.subrange_index, pf.pattern_id, pf.pattern_shift, pf.time_s)?;
                let raw = raw_frame(&f, pf.subrange_index as u8, seq, 0);
                seq += 1;
                if pass == 0 {
                    builder.observe_pattern(step.target.distance_m, &raw)?;
                } else {
                    builder.observe_curve(step.target.distance_m, &raw)?;
                }
            }
        }
        if pass == 0 {
            builder.measure_patterns()?;
        }
    }
    let cal = builder.finish()?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    // written whole or not at all, like every output (issue 14)
    let file = crate::output_file::AtomicOutput::create(&cache, crate::output_file::Existing::Replace)?;
    cal.save(file.temp_path())?;
    file.commit()?;
    println!("calibrated in {:.0} s → {}", t0.elapsed().as_secs_f64(), cache.display());
    Ok(Arc::new(cal))
}
