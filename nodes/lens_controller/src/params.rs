//! Parameters of the lens_controller node (`config/lens_controller.toml`).

use crate::lens::SimLensParams;
use coax_wire::params::{ParamError, Params, check_range};
use std::path::PathBuf;

/// The lens_controller's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LensParams {
    /// sensor config the sub-ranges' focal powers come from
    pub sensor_config: PathBuf,
    /// `sim` (the simulated lens) or `optotune` (an Optotune Lens Driver 4; not built yet)
    pub device: String,
    /// serial port of the real lens driver
    pub port: String,
    /// the lens counts as settled within this of the commanded power, diopters
    pub settle_tolerance_dpt: f64,
    /// a sub-range visit the projector does not complete within this (after settling) is left
    /// anyway, ms
    pub visit_timeout_ms: f64,
    /// state period while the lens moves, ms
    pub moving_state_period_ms: f64,
    /// state period while the lens is settled, ms
    pub idle_state_period_ms: f64,
    /// start running the sequence (else hold sub-range 0 until commanded)
    pub run_sequence: bool,
    /// the simulated lens
    pub sim: SimLensParams,
}

impl Default for LensParams {
    fn default() -> Self {
        Self {
            sensor_config: PathBuf::from("config/sensor.toml"),
            device: "sim".into(),
            port: String::new(),
            settle_tolerance_dpt: 0.005,
            visit_timeout_ms: 250.0,
            moving_state_period_ms: 1.0,
            idle_state_period_ms: 20.0,
            run_sequence: true,
            sim: SimLensParams::default(),
        }
    }
}

impl Params for LensParams {
    fn validate(&self) -> Result<(), ParamError> {
        if !matches!(self.device.as_str(), "sim" | "optotune") {
            return Err(ParamError::new(
                "device",
                format!("{:?} is not one of \"sim\", \"optotune\"", self.device),
            ));
        }
        check_range("settle_tolerance_dpt", self.settle_tolerance_dpt, 1e-5..=0.5)?;
        check_range("visit_timeout_ms", self.visit_timeout_ms, 1.0..=60_000.0)?;
        check_range("moving_state_period_ms", self.moving_state_period_ms, 0.1..=1000.0)?;
        check_range("idle_state_period_ms", self.idle_state_period_ms, 0.1..=10_000.0)?;
        let s = &self.sim;
        check_range("sim.time_constant_ms", s.time_constant_ms, 0.0..=1000.0)?;
        check_range("sim.min_power_dpt", s.min_power_dpt, -20.0..=20.0)?;
        check_range("sim.max_power_dpt", s.max_power_dpt, s.min_power_dpt..=20.0)?;
        check_range("sim.ambient_c", s.ambient_c, -40.0..=85.0)?;
        check_range("sim.heating_c_per_dpt", s.heating_c_per_dpt, 0.0..=50.0)?;
        check_range("sim.thermal_time_constant_s", s.thermal_time_constant_s, 0.0..=1e5)?;
        check_range("sim.drift_dpt_per_c", s.drift_dpt_per_c, -0.1..=0.1)?;
        check_range("sim.reference_c", s.reference_c, -40.0..=85.0)
    }
}
