//! Simulator frames as contract-v1 messages (DESIGN.md §5), and the colour scale of the
//! simulated camera.

use coax_msgs::coax_msgs::{CalibrationTarget, RawFrame};
use coax_msgs::image::mono16;
use coax_msgs::mosaic::ColorScale;
use coax_msgs::std_msgs::Header;
use coax_msgs::topics::FRAME_OPTICAL;
use coax_sim::{RenderedFrame, SensorConfig};

/// Stamp of a simulated frame: simulation time since the run's start epoch.
pub fn stamp_ns(epoch_ns: u64, time_s: f64) -> u64 {
    epoch_ns + (time_s.max(0.0) * 1e9).round() as u64
}

/// A rendered frame as a RawFrame (stamp = mid-exposure simulation time + `epoch_ns`).
pub fn raw_frame(f: &RenderedFrame, subrange: u8, sequence: u64, epoch_ns: u64) -> RawFrame {
    let ns = stamp_ns(epoch_ns, f.state.time_s);
    RawFrame {
        header: Header::new(ns, FRAME_OPTICAL),
        sequence,
        subrange,
        lens_power_dpt: f.lens_power_dpt,
        lens_settled: f.lens_settled,
        pattern_id: f.state.pattern_id,
        pattern_shift: f.state.pattern_shift,
        exposure_us: f.exposure_us as f32,
        mosaic: f.mosaic.to_owned(),
        bit_depth: f.bit_depth,
        image: mono16(Header::new(ns, FRAME_OPTICAL), f.width as u32, f.height as u32, &f.raw_mosaic),
    }
}

/// A CalibrationTarget message.
pub fn calibration_target(distance_m: f64, reflectance: f32, stamp_ns: u64) -> CalibrationTarget {
    CalibrationTarget { header: Header::new(stamp_ns, FRAME_OPTICAL), distance_m, reflectance }
}

/// The simulated camera's colour scale for a frame of `exposure_us`: the black level of the ADC,
/// and albedo 1 under the config's visible illumination at that exposure as white (clipped at
/// full scale). A scale from the camera's settings, not from the frame, so colours are
/// comparable across frames and sub-ranges.
pub fn sim_color_scale(cfg: &SensorConfig, exposure_us: f64) -> ColorScale {
    let (il, cam) = (&cfg.illumination, &cfg.sensor);
    let k_exp = exposure_us / il.nominal_exposure_us;
    let full_dn = (cam.max_dn() - cam.black_level_dn).max(1.0);
    let white_dn = il.visible_rgb_e.map(|e| {
        let dn = e * cam.gain_dn_per_e * k_exp;
        if dn > 0.0 { dn.min(full_dn) } else { full_dn }
    });
    ColorScale { black_level_dn: cam.black_level_dn, white_dn }
}
