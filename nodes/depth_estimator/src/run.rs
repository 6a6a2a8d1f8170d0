//! The depth_estimator's main, as a library function: the calibration, zenoh, and a worker
//! thread running [`DepthEstimatorNode`] on the RawFrames received, publishing each
//! `SubrangeDepth` it returns, with `/diagnostics` (rates, estimation time, valid fraction and
//! rejection counts by reason per sub-range) once a second.

use crate::{Calibration, DepthEstimatorNode, Estimator, EstimatorConfig, EstimatorStats, Mode};
use anyhow::{Context, Result};
use coax_msgs::coax_msgs::{RawFrame, SubrangeDepth};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::topics;
use coax_wire::diag::{Latency, RateMeter, Status};
use coax_wire::params::{ParamError, Params, check_range};
use coax_wire::{History, Node, Qos, Reliability, Shutdown, system_time_ns};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Node name on the graph.
pub const NODE: &str = "depth_estimator";

/// The depth_estimator's parameters (`config/depth_estimator.toml`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorParams {
    /// calibration file from `coax calibrate` (or the sim launch's cached one)
    pub calibration: PathBuf,
    /// single- or multi-shot
    pub mode: Mode,
    /// take every RawFrame (reliable, unbounded queue) rather than drop the oldest when behind
    pub lossless: bool,
    /// RawFrames queued when not lossless
    pub input_queue: u32,
    /// estimator knobs
    pub estimator: EstimatorConfig,
}

impl Default for EstimatorParams {
    fn default() -> Self {
        Self {
            calibration: PathBuf::from("out/calibration.json"),
            mode: Mode::Auto,
            lossless: true,
            input_queue: 16,
            estimator: EstimatorConfig::default(),
        }
    }
}

impl Params for EstimatorParams {
    fn validate(&self) -> Result<(), ParamError> {
        check_range("input_queue", f64::from(self.input_queue), 1.0..=4096.0)?;
        self.estimator.validate().map_err(|e| match e {
            crate::DepthError::Config { field, value, reason } => {
                ParamError::new(format!("estimator.{field}"), format!("{value} {reason}"))
            }
            other => ParamError::new("estimator", other.to_string()),
        })
    }
}

/// Command-line arguments of the node.
pub type Args = coax_wire::NodeArgs;

/// The node as a process: open zenoh from the arguments, stop on SIGINT/SIGTERM.
pub async fn main(args: Args) -> Result<()> {
    let (node, params, stop) = coax_wire::start_node::<EstimatorParams>(NODE, &args).await?;
    run(node, params, stop).await
}

/// What the worker reports per frame.
struct Outcome {
    estimates: Vec<SubrangeDepth>,
    errors: Vec<String>,
    elapsed: Duration,
    stats: EstimatorStats,
}

/// Run the node on `node` until `stop`.
pub async fn run(node: Node, params: EstimatorParams, mut stop: Shutdown) -> Result<()> {
    let drops = node.watch_drops();
    let cal = Calibration::load(&params.calibration)
        .with_context(|| format!("calibration {}", params.calibration.display()))?;
    let est = Estimator::new(Arc::new(cal), params.estimator.clone())?;
    let logic = DepthEstimatorNode::new(est, params.mode);
    // before subscribing: otherwise the first frames of each pattern wait for it, seconds on a
    // loaded machine, and the first cycles come out of a backlog
    let t0 = Instant::now();
    let (mut logic, built) = tokio::task::spawn_blocking(move || {
        let mut logic = logic;
        let built = logic.warm_up();
        (logic, built)
    })
    .await
    .context("the warm-up thread failed")?;
    tracing::info!("{NODE}: {built} pattern precomputations built in {:.2} s", t0.elapsed().as_secs_f64());
    let qos = if params.lossless {
        Qos { reliability: Reliability::Reliable, history: History::KeepAll, ..Qos::default() }
    } else {
        Qos {
            reliability: Reliability::Reliable,
            history: History::KeepLast(params.input_queue),
            ..Qos::default()
        }
    };
    let mut frames = node.subscriber::<RawFrame>(topics::CAMERA_RAW, qos).await?;
    let depth_pub = node.publisher::<SubrangeDepth>(topics::DEPTH_SUBRANGE, Qos::reliable(16)).await?;
    let diag_pub = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::default()).await?;
    tracing::info!("{NODE}: mode {}, calibration {}", params.mode, params.calibration.display());
    let (to_worker, mut from_main) = mpsc::channel::<Option<RawFrame>>(2);
    // unbounded: the loop below may be waiting to hand the worker a frame while the worker hands
    // back an outcome; a bounded channel both ways deadlocks (outcomes are small and one per frame)
    let (to_main, mut outcomes) = mpsc::unbounded_channel::<Outcome>();
    let worker = std::thread::spawn(move || {
        while let Some(item) = from_main.blocking_recv() {
            let t0 = Instant::now();
            let step = match item {
                Some(frame) => logic.step(frame),
                None => logic.flush(),
            };
            let out = Outcome {
                estimates: step.estimates.into_iter().map(|e| e.depth).collect(),
                errors: step.errors.iter().map(ToString::to_string).collect(),
                elapsed: t0.elapsed(),
                stats: logic.stats().clone(),
            };
            if to_main.send(out).is_err() {
                return;
            }
        }
    });
    let mut diag_every = tokio::time::interval(Duration::from_secs(1));
    let (mut rate_in, mut rate_out) = (RateMeter::new(2.0), RateMeter::new(2.0));
    let mut step_ms = Latency::default();
    // a multi-shot step that only stores a frame takes microseconds: the time of the steps that
    // estimate is what says whether the estimator keeps up
    let mut estimate_ms = Latency::default();
    let mut stats = EstimatorStats::default();
    let (mut errors, mut last_error) = (0u64, String::new());
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            r = frames.recv() => {
                let Ok(f) = r else { break };
                rate_in.tick(system_time_ns());
                tracing::debug!(
                    "{NODE}: frame {} sub-range {} pattern {} shift {} settled {}",
                    f.msg.sequence, f.msg.subrange, f.msg.pattern_id, f.msg.pattern_shift, f.msg.lens_settled
                );
                // the worker may be busy for a while (a multi-shot set): keep hearing the stop
                tokio::select! {
                    _ = stop.wait() => break,
                    sent = to_worker.send(Some(f.msg)) => if sent.is_err() { break },
                }
            }
            o = outcomes.recv() => {
                let Some(o) = o else { break };
                tracing::debug!("{NODE}: step {:.1} ms, {} estimates", o.elapsed.as_secs_f64() * 1e3, o.estimates.len());
                step_ms.add(o.elapsed.as_nanos() as i64);
                if !o.estimates.is_empty() {
                    estimate_ms.add(o.elapsed.as_nanos() as i64);
                }
                stats = o.stats;
                for e in o.errors {
                    errors += 1;
                    tracing::warn!("{NODE}: {e}");
                    last_error = e;
                }
                for d in &o.estimates {
                    depth_pub.publish(d).await?;
                    rate_out.tick(system_time_ns());
                }
            }
            _ = diag_every.tick() => {
                let now = system_time_ns();
                let c = frames.counters();
                let mut s = Status::new(NODE, "")
                    .transport(&drops.latest())
                    .kv("raw_rate_hz", format!("{:.1}", rate_in.hz(now)))
                    .kv("estimate_rate_hz", format!("{:.1}", rate_out.hz(now)))
                    .kv("step_ms_median", format!("{:.2}", step_ms.quantile_ms(0.5)))
                    .kv("step_ms_p99", format!("{:.2}", step_ms.quantile_ms(0.99)))
                    .kv("estimate_step_ms_median", format!("{:.2}", estimate_ms.quantile_ms(0.5)))
                    .kv("estimate_step_ms_p99", format!("{:.2}", estimate_ms.quantile_ms(0.99)))
                    .kv("frames_in", stats.frames_in)
                    .kv("dark_frames", stats.dark_frames)
                    .kv("unsettled_frames", stats.unsettled_frames)
                    .kv("estimates_out", stats.estimates_out)
                    .kv("errors", errors)
                    .input("raw_frames", &c);
                step_ms.clear();
                estimate_ms.clear();
                for (sub, frac) in &stats.sigma_scaled_fraction {
                    s = s.kv(&format!("subrange_{sub}_single_shot_sigma_scaled_fraction"), format!("{frac:.4}"));
                }
                for (sub, frac) in &stats.valid_fraction {
                    s = s.kv(&format!("subrange_{sub}_valid_fraction"), format!("{frac:.4}"));
                }
                for (sub, r) in &stats.rejects {
                    for (reason, n) in r.by_reason() {
                        s = s.kv(&format!("subrange_{sub}_rejected_{reason}"), n);
                    }
                }
                // a sub-range that gives nothing says why (issue 13, finding 2)
                for (sub, frac) in &stats.valid_fraction {
                    if *frac == 0.0 && let Some(r) = stats.rejects.get(sub) {
                        s = s.warn(format!("sub-range {sub}: no valid depth; rejected cells: {}", r.describe()));
                    }
                }
                if errors > 0 {
                    s = s.warn(format!("estimation failed: {last_error}"));
                }
                diag_pub.publish(&s.array(now.max(0) as u64)).await?;
            }
        }
    }
    // what is pending is estimated before the node goes, if the worker answers in time
    let flushed = tokio::time::timeout(Duration::from_secs(2), async {
        if to_worker.send(None).await.is_err() {
            return Vec::new();
        }
        let mut out = Vec::new();
        while let Some(o) = outcomes.recv().await {
            let last = o.estimates.is_empty();
            out.extend(o.estimates);
            if last || outcomes.is_empty() {
                break;
            }
        }
        out
    })
    .await;
    match flushed {
        Ok(estimates) => {
            for d in &estimates {
                depth_pub.publish(d).await?;
            }
        }
        Err(_) => tracing::warn!("{NODE}: the estimator is still busy; stopping without the pending visit"),
    }
    drop(to_worker);
    drop(outcomes);
    // the worker ends after its current frame; it holds nothing that needs flushing
    drop(worker);
    frames.close().await?;
    depth_pub.close().await?;
    diag_pub.close().await?;
    node.close().await?;
    Ok(())
}
