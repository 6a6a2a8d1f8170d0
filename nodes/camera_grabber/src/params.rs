//! Parameters of the camera_grabber node (`config/camera_grabber.toml`).

use coax_wire::params::{ParamError, Params, check_range};
use std::path::PathBuf;

/// The camera_grabber's parameters.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GrabberParams {
    /// `sim` (render the scene), `bag` (replay RawFrames from `bag`), or `genicam` (a GigE
    /// Vision camera, `genicam_*`)
    pub source: String,
    /// sensor config of the simulated camera
    pub sensor_config: PathBuf,
    /// scene of the simulated camera
    pub scene: PathBuf,
    /// noise seed of the simulated camera
    pub seed: u64,
    /// the bag of the bag source
    pub bag: PathBuf,
    /// read a bag without a summary (a killed recording)
    pub bag_recover: bool,
    /// bag playback speed: 1 = as recorded, 0 = as fast as the subscribers take the frames
    pub bag_rate: f64,
    /// replay the bag's RawFrames forever from memory, each with a fresh stamp and sequence
    /// number (a camera that never ends: the live-rate benchmark)
    pub bag_loop: bool,
    /// with `bag_loop`: frames per second (a fixed period; the recorded spacing does not
    /// survive a restamp)
    pub bag_loop_rate_hz: f64,
    /// publish a frame whose exposure the lens was not settled for (flagged `lens_settled =
    /// false`); otherwise it is dropped and counted
    pub keep_unsettled: bool,
    /// a lens state older than this at a trigger means the lens state is unknown: no frame, ms
    pub lens_state_timeout_ms: f64,
    /// queue RawFrames for subscribers that block (lossless) rather than drop the oldest
    pub lossless: bool,
    /// GigE Vision camera address (IPv4); empty: the first camera discovery finds on the host's
    /// adapters
    pub genicam_address: String,
    /// how the camera's exposures start: `software` (TriggerSoftware per projector state),
    /// `free-run`, or a trigger line name such as `Line1` (the projector's TRIG_OUT, hardware.md §4)
    pub genicam_trigger: String,
    /// exposure set at start, µs (0: leave the camera's)
    pub genicam_exposure_us: f64,
    /// pixel format set at start (empty: leave the camera's), e.g. `Mono12`
    pub genicam_pixel_format: String,
    /// 2×2 mosaic layout of the camera's sensor (not read from the device: hardware.md §3.1)
    pub genicam_mosaic: String,
    /// how long one exposure waits for its frame, ms
    pub genicam_frame_timeout_ms: f64,
    /// JPEG quality of `/coax/camera/color/image_raw/compressed` (1–100; encoded only while
    /// subscribed)
    pub jpeg_quality: u8,
    /// how the simulated camera exposes: `request` (it renders each projector state it is
    /// given, the labels are the state's) or `line` (the projector's edges start its exposures
    /// on its own clock and counter, and the frames are tied to the states by time, as on the
    /// rig with a hardware trigger; `sim_line_*` make the line misbehave)
    pub sim_trigger: String,
    /// the simulated camera keeps each frame state's noiseless projector term, up to this many
    /// MiB (2.2 MiB a state; 0 = render every exposure whole): a static scene then costs only
    /// the noise per exposure, the frames unchanged bit for bit
    pub sim_noiseless_cache_mib: u32,
    /// `sim_trigger = "line"`: share of edges the camera misses
    pub sim_line_missed_ratio: f64,
    /// `sim_trigger = "line"`: share of edges followed by a spurious one
    pub sim_line_spurious_ratio: f64,
    /// `sim_trigger = "line"`: share of frames lost on the link
    pub sim_line_lost_ratio: f64,
    /// `sim_trigger = "line"`: jitter of the camera's exposure stamp, ± µs
    pub sim_line_jitter_us: f64,
    /// `sim_trigger = "line"`: rate error of the camera's clock, ppm
    pub sim_line_drift_ppm: f64,
    /// line-triggered cameras: a frame belongs to a projector state when its exposure, in host
    /// time, is this close to the state's, µs (below half the frame period)
    pub sync_tolerance_us: f64,
    /// line-triggered cameras: longest exposure → arrival time of a frame, ms (below the true
    /// latency plus the period at which the sub-range schedule repeats: it tells a one-schedule
    /// offset from the true one while locking)
    pub sync_max_latency_ms: f64,
    /// line-triggered cameras: how long a state waits for its frame and a frame for its state, ms
    pub sync_max_wait_ms: f64,
}

impl Default for GrabberParams {
    fn default() -> Self {
        Self {
            source: "sim".into(),
            sensor_config: PathBuf::from("config/sensor.toml"),
            scene: PathBuf::from("config/scenes/five_objects.toml"),
            seed: 42,
            bag: PathBuf::new(),
            bag_recover: false,
            bag_rate: 1.0,
            bag_loop: false,
            bag_loop_rate_hz: 0.0,
            keep_unsettled: false,
            lens_state_timeout_ms: 200.0,
            lossless: true,
            jpeg_quality: 80,
            genicam_address: String::new(),
            genicam_trigger: "software".into(),
            genicam_exposure_us: 0.0,
            genicam_pixel_format: String::new(),
            genicam_mosaic: "RGBN".into(),
            genicam_frame_timeout_ms: 1000.0,
            sim_trigger: "request".into(),
            sim_noiseless_cache_mib: 128,
            sim_line_missed_ratio: 0.0,
            sim_line_spurious_ratio: 0.0,
            sim_line_lost_ratio: 0.0,
            sim_line_jitter_us: 20.0,
            sim_line_drift_ppm: 50.0,
            sync_tolerance_us: 1000.0,
            sync_max_latency_ms: 60.0,
            sync_max_wait_ms: 1000.0,
        }
    }
}

impl GrabberParams {
    /// The line sync's tolerances.
    pub fn sync_config(&self) -> coax_camera::sync::SyncConfig {
        coax_camera::sync::SyncConfig {
            tolerance_ns: (self.sync_tolerance_us * 1e3) as i64,
            max_latency_ns: (self.sync_max_latency_ms * 1e6) as i64,
            max_wait_ns: (self.sync_max_wait_ms * 1e6) as i64,
            ..coax_camera::sync::SyncConfig::default()
        }
    }

    /// The simulated line's faults.
    pub fn sim_line_faults(&self) -> coax_camera::sim_line::LineFaults {
        coax_camera::sim_line::LineFaults {
            missed_ratio: self.sim_line_missed_ratio,
            spurious_ratio: self.sim_line_spurious_ratio,
            lost_ratio: self.sim_line_lost_ratio,
            jitter_ns: (self.sim_line_jitter_us * 1e3) as i64,
            clock_drift_ppm: self.sim_line_drift_ppm,
            ..coax_camera::sim_line::LineFaults::default()
        }
    }
}

impl Params for GrabberParams {
    fn validate(&self) -> Result<(), ParamError> {
        match self.source.as_str() {
            "sim" => {
                if !matches!(self.sim_trigger.as_str(), "request" | "line") {
                    return Err(ParamError::new(
                        "sim_trigger",
                        format!("{:?} is not one of \"request\", \"line\"", self.sim_trigger),
                    ));
                }
                check_range(
                    "sim_noiseless_cache_mib",
                    f64::from(self.sim_noiseless_cache_mib),
                    0.0..=16384.0,
                )?;
                check_range("sim_line_missed_ratio", self.sim_line_missed_ratio, 0.0..=0.5)?;
                check_range("sim_line_spurious_ratio", self.sim_line_spurious_ratio, 0.0..=0.5)?;
                check_range("sim_line_lost_ratio", self.sim_line_lost_ratio, 0.0..=0.5)?;
                check_range("sim_line_jitter_us", self.sim_line_jitter_us, 0.0..=1000.0)?;
                check_range("sim_line_drift_ppm", self.sim_line_drift_ppm, -1000.0..=1000.0)?;
            }
            "genicam" => {
                if !self.genicam_address.is_empty()
                    && self.genicam_address.parse::<std::net::Ipv4Addr>().is_err()
                {
                    return Err(ParamError::new("genicam_address", "not an IPv4 address (empty: discover)"));
                }
                if self.genicam_trigger.is_empty() {
                    return Err(ParamError::new(
                        "genicam_trigger",
                        "software, free-run or a line name (Line1)",
                    ));
                }
                coax_msgs::mosaic::MosaicLayout::parse(&self.genicam_mosaic)
                    .map_err(|e| ParamError::new("genicam_mosaic", e.to_string()))?;
                check_range("genicam_exposure_us", self.genicam_exposure_us, 0.0..=10_000_000.0)?;
                check_range("genicam_frame_timeout_ms", self.genicam_frame_timeout_ms, 1.0..=60_000.0)?;
            }
            "bag" if self.bag.as_os_str().is_empty() => {
                return Err(ParamError::new("bag", "source = \"bag\" needs the bag's path"));
            }
            "bag" => {}
            other => {
                return Err(ParamError::new(
                    "source",
                    format!("{other:?} is not one of \"sim\", \"bag\", \"genicam\""),
                ));
            }
        }
        check_range("bag_rate", self.bag_rate, 0.0..=1000.0)?;
        check_range("bag_loop_rate_hz", self.bag_loop_rate_hz, 0.0..=10_000.0)?;
        if (self.bag_loop_rate_hz > 0.0) != self.bag_loop {
            return Err(ParamError::new(
                "bag_loop_rate_hz",
                "a looping bag source (bag_loop = true) needs its frame rate, bag_loop_rate_hz > 0, and only it has one",
            ));
        }
        check_range("jpeg_quality", f64::from(self.jpeg_quality), 1.0..=100.0)?;
        check_range("sync_tolerance_us", self.sync_tolerance_us, 10.0..=100_000.0)?;
        check_range("sync_max_latency_ms", self.sync_max_latency_ms, 1.0..=10_000.0)?;
        check_range("sync_max_wait_ms", self.sync_max_wait_ms, 10.0..=60_000.0)?;
        check_range("lens_state_timeout_ms", self.lens_state_timeout_ms, 1.0..=60_000.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn genicam() -> GrabberParams {
        GrabberParams { source: "genicam".into(), ..GrabberParams::default() }
    }

    #[test]
    fn genicam_defaults_are_valid() {
        assert_eq!(genicam().validate(), Ok(()));
        let at = GrabberParams { genicam_address: "10.0.0.5".into(), ..genicam() };
        assert_eq!(at.validate(), Ok(()));
    }

    #[test]
    fn genicam_settings_are_checked_at_load() {
        let bad_address = GrabberParams { genicam_address: "camera.local".into(), ..genicam() };
        assert!(bad_address.validate().is_err());
        let bad_mosaic = GrabberParams { genicam_mosaic: "RGGB".into(), ..genicam() };
        assert!(bad_mosaic.validate().is_err());
        let no_trigger = GrabberParams { genicam_trigger: String::new(), ..genicam() };
        assert!(no_trigger.validate().is_err());
        let negative = GrabberParams { genicam_exposure_us: -1.0, ..genicam() };
        assert!(negative.validate().is_err());
    }

    #[test]
    fn the_simulated_cameras_cache_size_is_checked_at_load() {
        assert_eq!(GrabberParams::default().validate(), Ok(()));
        let off = GrabberParams { sim_noiseless_cache_mib: 0, ..GrabberParams::default() };
        assert_eq!(off.validate(), Ok(()));
        let huge = GrabberParams { sim_noiseless_cache_mib: 100_000, ..GrabberParams::default() };
        let e = huge.validate().expect_err("100 000 MiB");
        assert!(e.to_string().contains("sim_noiseless_cache_mib"), "{e}");
    }
}
