//! The simulated RGB-NIR camera: `drivers/sim` renders each exposure from the scene, the optics
//! and the noise model, and the frame goes out as the contract-v1 RawFrame a real camera's
//! driver would produce.

use crate::frames::{raw_frame, sim_color_scale};
use crate::sim_line::{LineFaults, SimTriggerLine};
use crate::sync::FrameStamp;
use crate::{Camera, CameraError, Exposure, Intrinsics, TriggeredFrame, Triggering};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::mosaic::ColorScale;
use coax_sim::{FrameRequest, RenderedFrame, Scene, SensorConfig, Simulator};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

/// A simulated camera over a scene.
#[derive(Debug)]
pub struct SimCamera {
    sim: Simulator,
    epoch_ns: u64,
    /// line-triggered: the trigger input and the frames it started, not yet read
    line: Option<(SimTriggerLine, VecDeque<TriggeredFrame>)>,
}

/// Link time of a frame from its exposure's end to the host: a GigE Vision link at 1 Gbit/s
/// less its protocol overhead (the render time is the simulator's cost, not the camera's).
fn link_ns(raw: &RawFrame) -> i64 {
    (raw.image.data.len() as f64 * 8.0 / 0.95e9 * 1e9) as i64
}

impl SimCamera {
    /// A camera looking at `scene`; frame stamps are `epoch_ns` + simulation time.
    pub fn new(sensor: SensorConfig, scene: Scene, seed: u64, epoch_ns: u64) -> Result<Self, CameraError> {
        Ok(Self { sim: Simulator::new(sensor, scene, seed)?, epoch_ns, line: None })
    }

    /// The camera on a trigger line with `faults` (the projector's edges start its exposures,
    /// as on the rig): frames come out of [`Camera::next_triggered`] unlabelled, stamped on the
    /// camera's own clock.
    pub fn line_triggered(mut self, faults: LineFaults, seed: u64) -> Self {
        self.line = Some((SimTriggerLine::new(faults, seed), VecDeque::new()));
        self
    }

    /// Keep the noiseless projector term of up to `limit_mib` MiB of frame states (sub-range,
    /// pattern, shift, foci) while the scene is static, so a repeated state costs only its noise;
    /// the frames are the same, bit for bit ([`Simulator::set_noiseless_cache_mib`]).
    pub fn with_noiseless_cache_mib(mut self, limit_mib: usize) -> Self {
        self.sim.set_noiseless_cache_mib(limit_mib);
        self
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
        if self.line.is_some() {
            return Err(CameraError::Request(
                "the simulated camera is line-triggered: it exposes on edges".into(),
            ));
        }
        self.render(e).map(|(raw, _)| Some(raw))
    }

    fn triggering(&self) -> Triggering {
        if self.line.is_some() { Triggering::Line } else { Triggering::OnCapture }
    }

    fn device_counters(&self) -> Vec<(&'static str, u64)> {
        let c = self.sim.noiseless_cache_stats();
        vec![
            ("noiseless_cache_hits", c.hits),
            ("noiseless_cache_misses", c.misses),
            ("noiseless_cache_evictions", c.evictions),
            ("noiseless_cache_states", c.entries as u64),
            ("noiseless_cache_bytes", c.bytes as u64),
        ]
    }

    fn line_edge(&mut self, e: &Exposure) -> Result<(), CameraError> {
        let Some((line, _)) = self.line.as_mut() else { return Ok(()) };
        let outcome = line.edge(e.stamp_ns as i64);
        for x in outcome.exposures {
            // a spurious edge exposes whatever the projector shows then: the same pattern, later
            let dt_s = (x.host_ns - e.stamp_ns as i64) as f64 * 1e-9;
            let (mut raw, _) = self.render(&Exposure { time_s: e.time_s + dt_s, ..e.clone() })?;
            let arrival_ns = x.host_ns + (f64::from(raw.exposure_us) * 500.0) as i64 + link_ns(&raw);
            // what the camera knows of a frame: its counter and clock, not the projector's state
            raw.sequence = x.frame_id;
            raw.subrange = u8::MAX;
            raw.pattern_id = 0;
            raw.pattern_shift = 0;
            raw.lens_power_dpt = f64::NAN;
            raw.lens_settled = false;
            let stamp = FrameStamp {
                frame_id: x.frame_id,
                device_ns: x.device_ns,
                arrival_ns,
                skipped_before: x.skipped_before,
            };
            if let Some((_, queue)) = self.line.as_mut() {
                queue.push_back(TriggeredFrame { raw, stamp });
            }
        }
        Ok(())
    }

    fn next_triggered(&mut self, _timeout: Duration) -> Result<Option<TriggeredFrame>, CameraError> {
        match self.line.as_mut() {
            Some((_, queue)) => Ok(queue.pop_front()),
            None => {
                Err(CameraError::Request("the simulated camera renders on request, not on a line".into()))
            }
        }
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
