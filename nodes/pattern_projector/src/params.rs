//! Parameters of the pattern_projector node (`config/pattern_projector.toml`).

use coax_wire::params::{ParamError, Params, check_range};
use std::path::PathBuf;

/// The pattern_projector's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProjectorParams {
    /// sensor config the patterns, their shift counts and the sub-ranges' exposures come from
    pub sensor_config: PathBuf,
    /// `sim` or `dlpc350` (a TI DLPC350 over USB HID, VID:PID 0451:6401)
    pub device: String,
    /// frame slots per second: the camera's frame rate, Hz
    pub frame_rate_hz: f64,
    /// show a projector-dark frame before each visit's shifts (RGB and ambient without pattern)
    pub dark_frame: bool,
    /// once a visit's set is shown and the lens stays on the sub-range this long, show it again
    /// (a lens held on one sub-range keeps the camera running), ms
    pub repeat_after_ms: f64,
    /// a lens state older than this is not trusted to start a visit, ms
    pub lens_state_timeout_ms: f64,
    /// leave one frame slot idle at least this often (at a visit's start), so the trigger train
    /// always has a gap a line-triggered camera's frame sync can align on (a held lens with
    /// `repeat_after_ms` below a frame period would leave none), ms; 0 = never
    pub sync_marker_ms: f64,
    /// run each visit as one projector sequence (programmed once, timed by the projector, its
    /// TRIG_OUT the camera's trigger: hardware.md §4) where the projector can; otherwise, or
    /// `false`, the node shows one frame per slot
    pub visit_sequence: bool,
    /// the DLPC350 (with `device = "dlpc350"`)
    pub dlpc350: crate::Dlpc350Params,
}

impl Default for ProjectorParams {
    fn default() -> Self {
        Self {
            sensor_config: PathBuf::from("config/sensor.toml"),
            device: "sim".into(),
            frame_rate_hz: 170.0,
            dark_frame: true,
            repeat_after_ms: 50.0,
            lens_state_timeout_ms: 200.0,
            sync_marker_ms: 500.0,
            visit_sequence: true,
            dlpc350: crate::Dlpc350Params::default(),
        }
    }
}

impl Params for ProjectorParams {
    fn validate(&self) -> Result<(), ParamError> {
        if !matches!(self.device.as_str(), "sim" | "dlpc350") {
            return Err(ParamError::new(
                "device",
                format!("{:?} is not one of \"sim\", \"dlpc350\"", self.device),
            ));
        }
        if let Err(e) = self.dlpc350.led_select() {
            return Err(ParamError::new("dlpc350.led", e));
        }
        check_range("frame_rate_hz", self.frame_rate_hz, 0.1..=4000.0)?;
        check_range("repeat_after_ms", self.repeat_after_ms, 0.0..=60_000.0)?;
        check_range("sync_marker_ms", self.sync_marker_ms, 0.0..=60_000.0)?;
        check_range("lens_state_timeout_ms", self.lens_state_timeout_ms, 1.0..=60_000.0)
    }
}
