//! The pattern_projector's main, as a library function: parameters, the projector device, zenoh,
//! and the frame-slot timer that steps [`PatternProjectorNode`]; each pattern it shows goes out
//! on `/coax/projector/state` (the camera's trigger), with `/diagnostics` once a second.

use crate::{
    PatternProjectorNode, Projector, ProjectorInput, ProjectorParams, SimProjector, SubrangePatterns,
};
use anyhow::{Context, Result, bail};
use coax_msgs::coax_msgs::{LensState, PatternState};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::topics;
use coax_sim::SensorConfig;
use coax_wire::diag::{RateMeter, Status};
use coax_wire::{Node, Qos, Shutdown, system_time_ns};
use std::time::Duration;

/// Node name on the graph.
pub const NODE: &str = "pattern_projector";

/// Command-line arguments of the node.
pub type Args = coax_wire::NodeArgs;

/// The sub-ranges' patterns from the sensor config.
pub fn subrange_patterns(sensor: &SensorConfig) -> Result<Vec<SubrangePatterns>> {
    sensor
        .subranges
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let p = sensor.patterns.get(usize::from(s.pattern_id)).with_context(|| {
                format!("sub-range {i} names pattern {}, which the config lacks", s.pattern_id)
            })?;
            // co-axial: the period on the sensor is the focal length over the angular frequency
            let resolved =
                sensor.pattern(s.pattern_id).with_context(|| format!("pattern {}", s.pattern_id))?;
            let period = |cpr: f64| if cpr > 0.0 { (sensor.sensor.fx_px / cpr) as f32 } else { 0.0 };
            Ok(SubrangePatterns {
                pattern_id: s.pattern_id,
                shift_count: p.shift_count,
                exposure_us: s.exposure_us,
                period_o_px: period(resolved.o_cpr),
                period_e_px: period(resolved.e_cpr),
                name: p.name.clone(),
            })
        })
        .collect()
}

/// Open the projector the parameters name.
pub fn open_projector(p: &ProjectorParams, sensor: &SensorConfig) -> Result<Box<dyn Projector>> {
    match p.device.as_str() {
        "sim" => Ok(Box::new(SimProjector::new(sensor.patterns.iter().map(|p| p.shift_count).collect()))),
        "dlpc350" => Ok(Box::new(
            crate::Dlpc350Projector::open(&p.dlpc350, sensor)
                .context("projector device \"dlpc350\": the TI DLPC350 over USB (VID:PID 0451:6401)")?,
        )),
        other => bail!("projector device {other:?}: not one of sim, dlpc350"),
    }
}

/// The node as a process: open zenoh from the arguments, stop on SIGINT/SIGTERM.
pub async fn main(args: Args) -> Result<()> {
    let (node, params, stop) = coax_wire::start_node::<ProjectorParams>(NODE, &args).await?;
    run(node, params, stop).await
}

/// Run the node on `node` until `stop`.
pub async fn run(node: Node, params: ProjectorParams, mut stop: Shutdown) -> Result<()> {
    let drops = node.watch_drops();
    let sensor = SensorConfig::from_toml_file(&params.sensor_config)
        .with_context(|| format!("sensor_config {}", params.sensor_config.display()))?;
    let projector = open_projector(&params, &sensor)?;
    let mut logic = PatternProjectorNode::new(projector, subrange_patterns(&sensor)?, &params);
    let state_pub = node.publisher::<PatternState>(topics::PROJECTOR_STATE, Qos::reliable(100)).await?;
    let diag_pub = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::default()).await?;
    let mut lens = node.subscriber::<LensState>(topics::LENS_STATE, Qos::reliable(10)).await?;
    let period = Duration::from_secs_f64(1.0 / params.frame_rate_hz);
    tracing::info!("{NODE}: {:.1} frame slots/s, dark frame {}", params.frame_rate_hz, params.dark_frame);
    let mut slots = tokio::time::interval(period);
    slots.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut diag_every = tokio::time::interval(Duration::from_secs(1));
    let mut rate = RateMeter::new(2.0);
    let mut errors_reported = 0;
    loop {
        let input = tokio::select! {
            _ = stop.wait() => break,
            _ = slots.tick() => ProjectorInput::Slot,
            r = lens.recv() => match r { Ok(l) => ProjectorInput::Lens(l.msg), Err(_) => break },
            _ = diag_every.tick() => {
                let now = system_time_ns();
                let st = logic.stats().clone();
                let hz = rate.hz(now);
                let mut s = Status::new(NODE, &logic.hardware_id())
                    .transport(&drops.latest())
                    .kv("trigger_rate_hz", format!("{hz:.1}"))
                    .kv("frame_rate_hz", params.frame_rate_hz)
                    .kv("patterns_shown", st.shown)
                    .kv("visits", st.visits)
                    .kv("visits_aborted", st.aborted)
                    .kv("visits_run_as_sequence", st.sequences)
                    .kv("idle_slots", st.idle_slots)
                    .kv("sync_marker_slots", st.marker_slots)
                    .kv("errors", st.errors)
                    .input("lens_states", &lens.counters());
                if st.errors > errors_reported {
                    errors_reported = st.errors;
                    s = s.error(st.last_error.unwrap_or_default());
                }
                if hz == 0.0 && st.shown > 0 {
                    s = s.warn("no patterns shown for 2 s: waiting for a settled lens");
                }
                diag_pub.publish(&s.array(now.max(0) as u64)).await?;
                continue;
            }
        };
        let now = system_time_ns();
        for state in logic.step(now, input) {
            state_pub.publish(&state).await?;
            rate.tick(now);
        }
    }
    lens.close().await?;
    state_pub.close().await?;
    diag_pub.close().await?;
    node.close().await?;
    Ok(())
}
