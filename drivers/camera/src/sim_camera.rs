//! The simulated RGB-NIR camera: `drivers/sim` renders each exposure from the scene, the optics
//! and the noise model, and the frame goes out as the contract-v1 RawFrame a real camera's
//! driver would produce.

use crate::frames::{raw_frame, sim_color_scale};
use crate::{Camera, CameraError, Exposure, Intrinsics};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::mosaic::ColorScale;
use coax_sim::{FrameRequest, RenderedFrame, Scene, SensorConfig, Simulator};
use std::sync::Arc;

/// A simulated camera over a scene.
#[derive(Debug)]
pub struct SimCamera {
    sim: Simulator,
    epoch_ns: u64,
}

impl SimCamera {
    /// A camera looking at `scene`; frame stamps are `epoch_ns` + simulation time.
    pub fn new(sensor: SensorConfig, scene: Scene, seed: u64, epoch_ns: u64) -> Result<Self, CameraError> {
        Ok(Self { sim: Simulator::new(sensor, scene, seed)?, epoch_ns })
    }

    /// The simulator (ground truth, scene changes).
    pub fn simulator(&mut self) -> &mut Simulator {
        &mut self.sim
    }

    /// Ground-truth depth at `time_s`, NIR resolution, metres (NaN = no surface).
    pub fn truth_depth_m(&mut self, time_s: f64) -> Arc<[f32]> {
        self.sim.truth_depth_m(time_s)
    }

    /// Render one exposure, keeping the simulator's frame (truth, true state) beside the message.
    pub fn render(&mut self, e: &Exposure) -> Result<(RawFrame, RenderedFrame), CameraError> {
        let f = self.sim.render(&FrameRequest {
            subrange_index: usize::from(e.subrange),
            pattern_id: e.pattern_id,
            pattern_shift: e.pattern_shift,
            time_s: e.time_s,
            exposure_us: None,
            lens_power_dpt: e.lens_power_dpt,
        })?;
        let mut raw = raw_frame(&f, e.subrange, e.sequence, self.epoch_ns);
        if e.lens_power_dpt.is_some() {
            raw.lens_settled = e.lens_settled;
        }
        Ok((raw, f))
    }
}

impl Camera for SimCamera {
    fn capture(&mut self, e: &Exposure) -> Result<Option<RawFrame>, CameraError> {
        self.render(e).map(|(raw, _)| Some(raw))
    }

    fn color_scale(&self, frame: &RawFrame) -> ColorScale {
        sim_color_scale(self.sim.config(), f64::from(frame.exposure_us))
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        let cam = &self.sim.config().sensor;
        Some(Intrinsics {
            focal_px: (cam.fx_px, cam.fy_px),
            principal_px: (cam.cx_px, cam.cy_px),
            size_px: (cam.nir_width_px() as u32, cam.nir_height_px() as u32),
        })
    }

    fn hardware_id(&self) -> String {
        format!("sim:{}", self.sim.scene().name)
    }
}
