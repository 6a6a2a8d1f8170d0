//! `coax-sim`: the simulated co-axial astigmatic structured-light depth sensor.
//!
//! Without hardware this crate *is* the sensor: it renders the raw 2048×1088 RGB-NIR mosaic the
//! camera would deliver for a scene, a tunable-lens (TL) sub-range, a projected pattern and a
//! phase shift, together with the ground truth (depth along the axis, true TL state, true foci).
//!
//! Physics (see `reference/optics.md` and DESIGN.md §1):
//! - [`optics`]: paraxial ABCD model of both meridians (DMD → cylinder → lens → TL at the stop),
//!   the paper's eqs. (1)–(5), foci per TL power.
//! - [`otf`]: Hopkins defocus OTF with diffraction (or geometric 2·J1(x)/x), tabulated.
//! - [`pattern`]: DMD patterns (crossed sines/bars, checkerboard, tri-bar), phase shifts, the
//!   diamond-mirror layout — shared with the projector driver.
//! - [`scene`]: TOML scenes (planes, boxes, spheres, cylinders, depth maps, textures, motion),
//!   ray cast per NIR pixel.
//! - [`blur`]: layered camera defocus blur of albedo and depth edges.
//! - [`noise`]: Poisson + read noise, full well, ADC.
//! - [`render`]: the [`Simulator`] and [`RenderedFrame`].
//! - [`plan`]: capture and calibration plans; [`io`]: PNG/JSON outputs and the preview.
//!
//! ```no_run
//! use coax_sim::{Scene, SensorConfig, Simulator};
//! let sensor = SensorConfig::from_toml_file("config/sensor.toml")?;
//! let scene = Scene::from_toml_file("config/scenes/five_objects.toml")?;
//! let mut sim = Simulator::new(sensor, scene, 42)?;
//! let frame = sim.render_raw_frame(1, 1, 0, 0.0)?; // middle sub-range, its pattern, shift 0
//! assert_eq!(frame.raw_mosaic.len(), 2048 * 1088);
//! coax_sim::io::write_frame_files("frame.png", &frame, &sim.scene().name, 42, 64.0)?;
//! # Ok::<(), coax_sim::SimError>(())
//! ```

#![deny(missing_docs)]

pub mod blur;
pub mod bound;
pub mod config;
pub mod error;
pub mod io;
pub mod noise;
pub mod optics;
pub mod otf;
pub mod pattern;
pub mod plan;
pub mod render;
pub mod scene;

pub use config::{PATTERN_DARK, SensorConfig};
pub use error::{FileLocation, Result, SimError};
pub use plan::{
    CalibrationStep, CalibrationTarget, PlanOptions, PlannedFrame, calibration_plan, capture_plan,
};
pub use render::{
    FrameRequest, FrameState, MOSAIC, NoiselessCacheStats, RenderedFrame, Simulator, mosaic_channel,
    mosaic_from_channels, pixel_response,
};
pub use scene::Scene;
