//! The camera_grabber's main, as a library function: the camera on a worker thread of its own
//! (a render or a bag read never stalls the triggers), the trigger logic on the async side, and
//! the products — RawFrame, NIR mono16 and RGB JPEG (only while subscribed), RGB and camera info — published
//! as they come, with `/diagnostics` once a second.

use crate::{ColorPicker, GrabberParams, LineSync, TriggerLogic};
use anyhow::{Context, Result, bail};
use coax_camera::sync::FrameStamp;
use coax_camera::{BagSource, Camera, Exposure, Intrinsics, LinkCounters, SimCamera, Triggering};
use coax_msgs::coax_msgs::{LensState, PatternState, RawFrame};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::mosaic::{ColorScale, RawMosaic};
use coax_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics;
use coax_wire::diag::{PoolFit, RateMeter, Status};
use coax_wire::{History, Node, Qos, Reliability, Shutdown, system_time_ns};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;

/// Node name on the graph.
pub const NODE: &str = "camera_grabber";

/// Command-line arguments of the node.
pub type Args = coax_wire::NodeArgs;

/// What one exposure gives.
struct Products {
    raw: RawFrame,
    nir: Option<Image>,
    color: Option<(Image, Option<CameraInfo>)>,
    /// the colour image as JPEG, while subscribed (or why it could not be encoded)
    jpeg: Option<Result<CompressedImage, String>>,
    capture_ms: f64,
    /// a line-triggered frame's counter and clock: not yet tied to an exposure
    stamp: Option<FrameStamp>,
    /// a line-triggered frame's colour scale and the camera's intrinsics: which frame gives the
    /// RGB image depends on its labels, so its colour is made once it is tied
    deferred_color: Option<(ColorScale, Option<Intrinsics>)>,
}

/// Give a line-triggered frame, and the NIR image built from it, its trigger's labels.
fn relabel(p: &mut Products, e: &Exposure) {
    let stamp = |h: &mut Header| h.stamp = Header::new(e.stamp_ns, "").stamp;
    let r = &mut p.raw;
    stamp(&mut r.header);
    stamp(&mut r.image.header);
    (r.sequence, r.subrange, r.pattern_id, r.pattern_shift) =
        (e.sequence, e.subrange, e.pattern_id, e.pattern_shift);
    r.lens_power_dpt = e.lens_power_dpt.unwrap_or(f64::NAN);
    r.lens_settled = e.lens_settled;
    if let Some(n) = p.nir.as_mut() {
        stamp(&mut n.header);
    }
}

/// The RGB image (when `picker` picks the frame), its camera info and, while subscribed, its
/// JPEG, from the frame's labels.
fn add_color(
    p: &mut Products,
    picker: &mut ColorPicker,
    scale: &ColorScale,
    intrinsics: Option<Intrinsics>,
    wants: &WantFlags,
) -> Result<(), String> {
    let color = picker.color_image(&p.raw, scale).map_err(|e| e.to_string())?;
    // a camera that does not know its intrinsics (a bag source) sends no CameraInfo rather than
    // one made up; the merger keeps the contract's model then
    let info = intrinsics.map(|i| i.camera_info(p.raw.header.clone()));
    p.jpeg = match &color {
        Some(c) if wants.jpeg.load(Ordering::Relaxed) => Some(
            coax_compress::jpeg_rgb(c, wants.jpeg_quality.load(Ordering::Relaxed)).map_err(|e| e.to_string()),
        ),
        _ => None,
    };
    p.color = color.map(|c| (c, info));
    Ok(())
}

/// What the worker builds besides the RawFrame: kept current from the publishers' matching
/// status by the async side, read by the worker at each frame.
#[derive(Debug, Default)]
struct WantFlags {
    nir: AtomicBool,
    jpeg: AtomicBool,
    /// JPEG quality 1–100 (from the parameters)
    jpeg_quality: std::sync::atomic::AtomicU8,
}

/// From the worker to the async side.
enum Event {
    Frame(Box<Products>),
    Failed(String),
    /// the camera's link counters after a capture (cameras that keep them)
    Link(LinkCounters),
    /// the camera's own counters after a capture (cameras that keep them)
    Device(Vec<(&'static str, u64)>),
    /// a finite source (a bag) has ended
    Ended,
}

/// The node as a process: open zenoh from the arguments, stop on SIGINT/SIGTERM.
pub async fn main(args: Args) -> Result<()> {
    let (node, params, stop) = coax_wire::start_node::<GrabberParams>(NODE, &args).await?;
    run(node, params, stop).await
}

/// What a frame gives. `picker` `None` (a line-triggered frame, labels not yet known): the
/// colour is left for [`add_color`] once the frame is tied.
fn products(
    camera: &dyn Camera,
    picker: Option<&mut ColorPicker>,
    raw: RawFrame,
    wants: &WantFlags,
) -> Result<Products, String> {
    let want_nir = wants.nir.load(Ordering::Relaxed);
    let mosaic = RawMosaic::from_raw_frame(&raw).map_err(|e| e.to_string())?;
    let header = raw.header.clone();
    let nir = want_nir.then(|| {
        let plane: Vec<u16> = {
            let (w, h) = (mosaic.nir_width(), mosaic.nir_height());
            let mut out = vec![0u16; w * h];
            for (v, row) in out.chunks_exact_mut(w).enumerate() {
                mosaic.nir_row_into(v, row);
            }
            out
        };
        coax_msgs::image::mono16(
            header.clone(),
            mosaic.nir_width() as u32,
            mosaic.nir_height() as u32,
            &plane,
        )
    });
    let (scale, intrinsics) = (camera.color_scale(&raw), camera.intrinsics());
    let mut p =
        Products { raw, nir, color: None, jpeg: None, capture_ms: 0.0, stamp: None, deferred_color: None };
    match picker {
        // encoded here, on the camera's worker thread, so the async side never stalls on it
        Some(picker) => add_color(&mut p, picker, &scale, intrinsics, wants)?,
        // at most one frame a visit is picked, so the async side encodes it (≈ 4 ms a visit)
        None => p.deferred_color = Some((scale, intrinsics)),
    }
    Ok(p)
}

/// Triggered capture (the simulated camera): one exposure per request; a request that finds the
/// camera busy is refused by the bounded queue and counted as a missed trigger.
fn triggered_worker(
    mut camera: Box<dyn Camera>,
    wants: Arc<WantFlags>,
    out: mpsc::Sender<Event>,
) -> SyncSender<Exposure> {
    let (tx, rx) = sync_channel::<Exposure>(1);
    if camera.triggering() == Triggering::Line {
        std::thread::spawn(move || line_worker(camera, &rx, &wants, &out));
        return tx;
    }
    std::thread::spawn(move || {
        let mut picker = ColorPicker::default();
        while let Ok(e) = rx.recv() {
            let t0 = Instant::now();
            let ev = match camera.capture(&e) {
                Ok(Some(raw)) => match products(camera.as_ref(), Some(&mut picker), raw, &wants) {
                    Ok(mut p) => {
                        p.capture_ms = t0.elapsed().as_secs_f64() * 1e3;
                        Event::Frame(Box::new(p))
                    }
                    Err(e) => Event::Failed(e),
                },
                Ok(None) => Event::Ended,
                Err(e) => Event::Failed(e.to_string()),
            };
            if let Some(link) = camera.link_counters()
                && out.blocking_send(Event::Link(link)).is_err()
            {
                return;
            }
            let device = camera.device_counters();
            if !device.is_empty() && out.blocking_send(Event::Device(device)).is_err() {
                return;
            }
            if out.blocking_send(ev).is_err() {
                return;
            }
        }
    });
    tx
}

/// Frames the line sync tied, with their exposure's labels and then their colour.
fn tied(
    matched: Vec<(Exposure, Box<Products>)>,
    picker: &mut ColorPicker,
    wants: &WantFlags,
    ready: &mut Vec<Products>,
) {
    for (e, mut p) in matched {
        relabel(&mut p, &e);
        if let Some((scale, intrinsics)) = p.deferred_color.take()
            && let Err(err) = add_color(&mut p, picker, &scale, intrinsics, wants)
        {
            tracing::warn!("{NODE}: no RGB from frame {}: {err}", p.raw.sequence);
        }
        ready.push(*p);
    }
}

/// Line-triggered capture (the projector's TRIG_OUT starts the exposures): frames are read as
/// they come and sent on with the camera's stamp, to be tied to their trigger by the sync; an
/// edge is passed to the camera (the simulated one exposes on it, a wired one ignores it).
fn line_worker(
    mut camera: Box<dyn Camera>,
    edges: &std::sync::mpsc::Receiver<Exposure>,
    wants: &WantFlags,
    out: &mpsc::Sender<Event>,
) {
    use std::sync::mpsc::RecvTimeoutError;
    loop {
        let t0 = Instant::now();
        match edges.recv_timeout(Duration::from_millis(5)) {
            Ok(e) => {
                if let Err(err) = camera.line_edge(&e)
                    && out.blocking_send(Event::Failed(err.to_string())).is_err()
                {
                    return;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        loop {
            let ev = match camera.next_triggered(Duration::ZERO) {
                Ok(None) => break,
                Ok(Some(f)) => match products(camera.as_ref(), None, f.raw, wants) {
                    Ok(mut p) => {
                        p.capture_ms = t0.elapsed().as_secs_f64() * 1e3;
                        p.stamp = Some(f.stamp);
                        Event::Frame(Box::new(p))
                    }
                    Err(e) => Event::Failed(e),
                },
                Err(e) => Event::Failed(e.to_string()),
            };
            let failed = matches!(ev, Event::Failed(_));
            if out.blocking_send(ev).is_err() {
                return;
            }
            if let Some(link) = camera.link_counters()
                && out.blocking_send(Event::Link(link)).is_err()
            {
                return;
            }
            if failed {
                break;
            }
        }
    }
}

/// Free-running capture (the bag source): frames at their recorded spacing over `rate`, or as
/// fast as the channel takes them (`rate` 0); a looping source (`loop_rate_hz`) at that fixed
/// rate instead, each frame restamped as a fresh exposure at the moment it is due.
fn free_worker(
    mut source: BagSource,
    rate: f64,
    loop_rate_hz: Option<f64>,
    wants: Arc<WantFlags>,
    out: mpsc::Sender<Event>,
) {
    std::thread::spawn(move || {
        let mut picker = ColorPicker::default();
        let mut first: Option<(u64, Instant)> = None;
        let (started, mut sequence) = (Instant::now(), 0u64);
        let sleep_until = |due: Instant| {
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        };
        loop {
            let ev = match source.next_frame() {
                None => Event::Ended,
                Some(Err(e)) => Event::Failed(e.to_string()),
                Some(Ok(mut raw)) => {
                    let t0 = match loop_rate_hz {
                        Some(hz) => {
                            sleep_until(started + Duration::from_secs_f64(sequence as f64 / hz));
                            // the exposure happens now: latency downstream is measured from this stamp
                            coax_camera::bag_source::restamp(
                                &mut raw,
                                system_time_ns().max(0) as u64,
                                sequence,
                            );
                            sequence += 1;
                            Instant::now()
                        }
                        None => {
                            let t0 = Instant::now();
                            let stamp = raw.header.stamp.as_nanos();
                            if rate > 0.0 {
                                let (s0, t) = *first.get_or_insert((stamp, Instant::now()));
                                sleep_until(
                                    t + Duration::from_secs_f64(
                                        stamp.saturating_sub(s0) as f64 * 1e-9 / rate,
                                    ),
                                );
                            }
                            t0
                        }
                    };
                    match products(&source, Some(&mut picker), raw, &wants) {
                        Ok(mut p) => {
                            p.capture_ms = t0.elapsed().as_secs_f64() * 1e3;
                            Event::Frame(Box::new(p))
                        }
                        Err(e) => Event::Failed(e),
                    }
                }
            };
            let end = matches!(ev, Event::Ended);
            if out.blocking_send(ev).is_err() || end {
                return;
            }
        }
    });
}

/// The GigE Vision camera of `source = "genicam"`: at `genicam_address`, or the first one
/// discovery finds; "device not found" naming where it looked when there is none.
fn open_genicam(p: &GrabberParams) -> Result<coax_gige::GigeSource> {
    use coax_gige::{DiscoverOn, GigeConfig, GigeSource, SourceConfig, Trigger};
    let address = if p.genicam_address.is_empty() {
        let found = coax_gige::discover(&DiscoverOn::AllAdapters, Duration::from_secs(1))?;
        let first = found.into_iter().find(|c| c.reachable).with_context(|| {
            "camera source \"genicam\": device not found — no reachable GigE Vision camera answered discovery \
             (set genicam_address to look at one address)"
        })?;
        tracing::info!(
            "{NODE}: discovered {} {} serial {} at {}",
            first.manufacturer,
            first.model,
            first.serial,
            first.ip
        );
        first.ip
    } else {
        p.genicam_address.parse().context("genicam_address")?
    };
    let trigger = match p.genicam_trigger.as_str() {
        "software" => Trigger::Software,
        "free-run" => Trigger::FreeRun,
        line => Trigger::Line(line.to_owned()),
    };
    let source = GigeSource::open(SourceConfig {
        camera: GigeConfig::new(address),
        trigger,
        exposure_us: (p.genicam_exposure_us > 0.0).then_some(p.genicam_exposure_us),
        pixel_format: (!p.genicam_pixel_format.is_empty()).then(|| p.genicam_pixel_format.clone()),
        mosaic: p.genicam_mosaic.clone(),
        frame_timeout_ms: p.genicam_frame_timeout_ms as u64,
    })
    .map_err(|e| match e.kind() {
        coax_gige::ErrorKind::NoDevice => {
            anyhow::anyhow!("camera source \"genicam\": device not found — {e}")
        }
        _ => anyhow::anyhow!("camera source \"genicam\": {e}"),
    })?;
    Ok(source)
}

/// Run the node on `node` until `stop` (or, for a bag source, until the bag ends).
pub async fn run(node: Node, params: GrabberParams, mut stop: Shutdown) -> Result<()> {
    let drops = node.watch_drops();
    let epoch_ns = system_time_ns();
    let raw_qos = if params.lossless {
        Qos { reliability: Reliability::Reliable, history: History::KeepAll, ..Qos::default() }
    } else {
        Qos::sensor_data()
    };
    let raw_pub = node.publisher::<RawFrame>(topics::CAMERA_RAW, raw_qos).await?;
    let mut pool = PoolFit::new("raw_frames", node.shm_pool_mib());
    let nir_pub = node.publisher::<Image>(topics::CAMERA_NIR, Qos::sensor_data()).await?;
    let color_pub = node.publisher::<Image>(topics::CAMERA_COLOR, Qos::reliable(4)).await?;
    let info_pub = node.publisher::<CameraInfo>(topics::CAMERA_INFO, Qos::reliable(4)).await?;
    // for a consumer on a thin link: the newest frame matters, so it drops under congestion
    let jpeg_pub =
        node.publisher::<CompressedImage>(topics::CAMERA_COLOR_COMPRESSED, Qos::sensor_data()).await?;
    let diag_pub = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::default()).await?;
    let wants = Arc::new(WantFlags::default());
    wants.jpeg_quality.store(params.jpeg_quality, Ordering::Relaxed);
    let (ev_tx, mut events) = mpsc::channel::<Event>(4);
    // the simulated and GenICam cameras expose on each projector state (and its sub-range count
    // labels the frames); the bag source paces itself
    let (triggered, hardware_id): (Option<(Box<dyn Camera>, u8)>, _) = match params.source.as_str() {
        "sim" => {
            let sensor = coax_sim::SensorConfig::from_toml_file(&params.sensor_config)
                .with_context(|| format!("sensor_config {}", params.sensor_config.display()))?;
            let scene = coax_sim::Scene::from_toml_file(&params.scene)
                .with_context(|| format!("scene {}", params.scene.display()))?;
            let n = u8::try_from(sensor.subranges.len()).unwrap_or(u8::MAX);
            let mut camera = SimCamera::new(sensor, scene, params.seed, epoch_ns.max(0) as u64)?
                .with_noiseless_cache_mib(params.sim_noiseless_cache_mib as usize);
            if params.sim_trigger == "line" {
                camera = camera.line_triggered(params.sim_line_faults(), params.seed);
            }
            let id = camera.hardware_id();
            (Some((Box::new(camera) as Box<dyn Camera>, n)), id)
        }
        "bag" => {
            let source = if params.bag_loop {
                BagSource::open_looping(&params.bag, params.bag_recover)?
            } else {
                BagSource::open(&params.bag, params.bag_recover)?
            };
            // a replay is only useful to someone: wait for the first RawFrame subscriber, so the
            // first frames are not published into the void (what a trigger-less source would do)
            tracing::info!("{NODE}: waiting for a {} subscriber", topics::CAMERA_RAW);
            while !raw_pub.is_matched() {
                tokio::select! {
                    _ = stop.wait() => return Ok(()),
                    _ = tokio::time::sleep(Duration::from_millis(20)) => {}
                }
            }
            let id = source.hardware_id();
            tracing::info!("{NODE}: {} RawFrames in {}", source.raw_frame_count(), params.bag.display());
            let loop_rate_hz =
                (params.bag_loop && params.bag_loop_rate_hz > 0.0).then_some(params.bag_loop_rate_hz);
            free_worker(source, params.bag_rate, loop_rate_hz, wants.clone(), ev_tx.clone());
            (None, id)
        }
        "genicam" => {
            let sensor = coax_sim::SensorConfig::from_toml_file(&params.sensor_config)
                .with_context(|| format!("sensor_config {}", params.sensor_config.display()))?;
            let n = u8::try_from(sensor.subranges.len()).unwrap_or(u8::MAX);
            let cfg = params.clone();
            // discovery and connect block for a second or two: off the async threads
            let camera = tokio::task::spawn_blocking(move || open_genicam(&cfg)).await??;
            let id = camera.hardware_id();
            (Some((Box::new(camera) as Box<dyn Camera>, n)), id)
        }
        other => bail!("camera source {other:?} is not one of sim, bag, genicam"),
    };
    let mut line = None::<LineSync<Box<Products>>>;
    // the RGB pick of line-triggered frames, made once they are tied
    let mut line_picker = ColorPicker::default();
    let (mut triggers, mut lens, mut logic, request) = match triggered {
        Some((camera, n)) => {
            let triggers =
                node.subscriber::<PatternState>(topics::PROJECTOR_STATE, Qos::reliable(100)).await?;
            let lens = node.subscriber::<LensState>(topics::LENS_STATE, Qos::reliable(100)).await?;
            let logic = TriggerLogic::new(n, params.keep_unsettled, params.lens_state_timeout_ms, epoch_ns);
            if camera.triggering() == Triggering::Line {
                line = Some(LineSync::<Box<Products>>::new(params.sync_config()));
            }
            let request = triggered_worker(camera, wants.clone(), ev_tx);
            (Some(triggers), Some(lens), Some(logic), Some(request))
        }
        None => {
            // the bag worker holds its own sender: the event stream ends when the bag does
            drop(ev_tx);
            (None, None, None, None)
        }
    };
    // frames to publish: the camera's as they come, a line-triggered camera's once tied to
    // their exposure
    let mut ready: Vec<Products> = Vec::new();
    let mut sync_every = tokio::time::interval(Duration::from_millis(50));
    let mut line_warned = crate::LineTally::default();
    // frames from the line, and (frames, states) at the last diagnostics
    let (mut line_frames, mut line_seen) = (0u64, (0u64, 0u64));
    tracing::info!("{NODE}: camera {hardware_id}");
    let mut diag_every = tokio::time::interval(Duration::from_secs(1));
    let (mut rate, mut missed, mut failed, mut last_failure) =
        (RateMeter::new(2.0), 0u64, 0u64, String::new());
    let mut capture_ms = coax_wire::diag::Latency::default();
    let (mut jpeg_failed, mut last_jpeg_failure) = (0u64, String::new());
    let mut ended = false;
    // the camera's link counters, and the incomplete frames already warned about
    let (mut link, mut link_warned) = (None::<LinkCounters>, 0u64);
    let mut device = Vec::<(&'static str, u64)>::new();
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            r = async { match triggers.as_mut() { Some(t) => t.recv().await, None => std::future::pending().await } } => {
                let Ok(p) = r else { break };
                let now = system_time_ns();
                let (Some(logic), Some(request)) = (logic.as_mut(), request.as_ref()) else { continue };
                let exposure = logic.trigger(now, &p.msg);
                if let Some(l) = line.as_mut() {
                    tied(l.trigger(now, &p.msg, exposure.clone()), &mut line_picker, &wants, &mut ready);
                }
                if let Ok(e) = exposure
                    && let Err(TrySendError::Full(_)) = request.try_send(e)
                {
                    missed += 1;
                }
            }
            r = async { match lens.as_mut() { Some(l) => l.recv().await, None => std::future::pending().await } } => {
                let Ok(l) = r else { break };
                if let Some(logic) = logic.as_mut() {
                    logic.lens(system_time_ns(), l.msg);
                }
            }
            _ = sync_every.tick(), if line.is_some() => {
                if let Some(l) = line.as_mut() {
                    tied(l.tick(system_time_ns()), &mut line_picker, &wants, &mut ready);
                }
            }
            ev = events.recv() => match ev {
                Some(Event::Frame(p)) if p.stamp.is_some() => {
                    line_frames += 1;
                    if let (Some(l), Some(stamp)) = (line.as_mut(), p.stamp) {
                        tied(l.frame(system_time_ns(), stamp, p), &mut line_picker, &wants, &mut ready);
                    }
                }
                Some(Event::Frame(p)) => ready.push(*p),
                Some(Event::Link(l)) => link = Some(l),
                Some(Event::Device(d)) => device = d,
                Some(Event::Failed(e)) => {
                    failed += 1;
                    tracing::warn!("{NODE}: capture failed: {e}");
                    last_failure = e;
                }
                Some(Event::Ended) | None => {
                    tracing::info!("{NODE}: the source has ended");
                    ended = true;
                    break;
                }
            },
            _ = diag_every.tick() => {
                let now = system_time_ns();
                let hz = rate.hz(now);
                let mut s = Status::new(NODE, &hardware_id)
                    .transport(&drops.latest())
                    .kv("raw_rate_hz", format!("{hz:.1}"))
                    .kv("frames", rate.total())
                    .kv("capture_ms_median", format!("{:.2}", capture_ms.quantile_ms(0.5)))
                    .kv("missed_triggers", missed)
                    .kv("failed_captures", failed);
                capture_ms.clear();
                if let Some(t) = triggers.as_ref() {
                    s = s.input("pattern_states", &t.counters());
                }
                if let Some(l) = lens.as_ref() {
                    s = s.input("lens_states", &l.counters());
                }
                if let Some(l) = logic.as_ref() {
                    let st = l.stats();
                    s = s
                        .kv("triggers", st.triggers)
                        .kv("unsettled_frames", st.unsettled)
                        .kv("skipped_no_lens_state", st.skipped_no_lens)
                        .kv("skipped_manual_lens", st.skipped_manual);
                    if st.triggers == 0 {
                        s = s.warn("no triggers from the projector");
                    }
                }
                if let Some(l) = line.as_ref() {
                    let (t, fs) = (*l.tally(), l.frame_sync());
                    let (pending_states, pending_frames) = fs.pending();
                    s = s
                        .kv("trigger", "line")
                        .kv("sync_locked", fs.offset_ns().is_some())
                        .kv("sync_locks", fs.stats().locks)
                        .kv("sync_max_error_us", format!("{:.1}", fs.stats().max_abs_error_ns as f64 * 1e-3))
                        .kv("sync_pending_states", pending_states)
                        .kv("sync_pending_frames", pending_frames)
                        .kv("sync_matched", t.matched)
                        .kv("sync_matched_skipped_state", t.matched_skipped)
                        .kv("sync_missing_no_frame", t.missing_no_frame)
                        .kv("sync_missing_lost_on_link", t.missing_lost_on_link)
                        .kv("sync_missing_timed_out", t.missing_timed_out)
                        .kv("sync_missing_not_locked", t.missing_not_locked)
                        .kv("sync_extra_no_trigger", t.extra_no_trigger)
                        .kv("sync_extra_not_locked", t.extra_not_locked)
                        .kv("sync_extra_clock_reset", t.extra_clock_reset);
                    let states = logic.as_ref().map_or(0, |g| g.stats().triggers);
                    if states > line_seen.1 && line_frames == line_seen.0 {
                        s = s.warn(format!(
                            "line trigger: {} projector states and no frame from the camera since the last report: \
                             is the projector's TRIG_OUT wired to the camera's trigger input ({hardware_id})?",
                            states - line_seen.1
                        ));
                    }
                    line_seen = (line_frames, states);
                    if fs.offset_ns().is_none() {
                        s = s.warn(format!(
                            "line trigger not synchronised: {pending_frames} frames wait for an offset that alone ties them to \
                             the projector's states (it needs a gap in the trigger train, a frame latency below \
                             sync_max_latency_ms and a stamp error below sync_tolerance_us); none is published untied"
                        ));
                    }
                    let missing = t.missing_no_frame + t.missing_lost_on_link + t.missing_timed_out;
                    let was = line_warned.missing_no_frame + line_warned.missing_lost_on_link + line_warned.missing_timed_out;
                    if missing > was {
                        s = s.warn(format!(
                            "line trigger: {} edges the camera missed, {} frames lost on the link, {} never came; \
                             their projector states got no frame (the others keep their labels)",
                            t.missing_no_frame, t.missing_lost_on_link, t.missing_timed_out
                        ));
                    }
                    if t.extra_no_trigger + t.extra_clock_reset > line_warned.extra_no_trigger + line_warned.extra_clock_reset {
                        s = s.warn(format!(
                            "line trigger: {} frames without a projector state (spurious edges), {} dropped at a camera \
                             clock reset; not published",
                            t.extra_no_trigger, t.extra_clock_reset
                        ));
                    }
                    line_warned = t;
                }
                if let Some(c) = &link {
                    for (k, v) in c.by_name() {
                        s = s.kv(&format!("link_{k}"), v);
                    }
                    let lost = c.incomplete_frames + c.missing_frames;
                    if lost > link_warned {
                        s = s.warn(format!(
                            "camera link: {} incomplete and {} missing frames, {} packets missing in all",
                            c.incomplete_frames, c.missing_frames, c.missing_packets
                        ));
                        link_warned = lost;
                    }
                }
                for (k, v) in &device {
                    s = s.kv(&format!("camera_{k}"), v);
                }
                s = s.kv("jpeg_subscribed", jpeg_pub.is_matched());
                if jpeg_failed > 0 {
                    s = s.warn(format!("{jpeg_failed} JPEG encodes failed: {last_jpeg_failure}"));
                }
                if missed > 0 {
                    s = s.warn(format!("{missed} triggers found the camera busy"));
                }
                s = pool.report(s);
                if failed > 0 {
                    s = s.error(format!("capture failed: {last_failure}"));
                }
                diag_pub.publish(&s.array(now.max(0) as u64)).await?;
            }
        }
        for p in ready.drain(..) {
            wants.nir.store(nir_pub.is_matched(), Ordering::Relaxed);
            wants.jpeg.store(jpeg_pub.is_matched(), Ordering::Relaxed);
            capture_ms.add((p.capture_ms * 1e6) as i64);
            pool.observe(NODE, p.raw.image.data.len());
            raw_pub.publish(&p.raw).await?;
            rate.tick(system_time_ns());
            if let Some(nir) = &p.nir {
                nir_pub.publish(nir).await?;
            }
            if let Some((c, i)) = &p.color {
                color_pub.publish(c).await?;
                if let Some(i) = i {
                    info_pub.publish(i).await?;
                }
            }
            match &p.jpeg {
                Some(Ok(j)) => {
                    jpeg_pub.publish(j).await?;
                }
                Some(Err(e)) => {
                    jpeg_failed += 1;
                    last_jpeg_failure.clone_from(e);
                }
                None => {}
            }
        }
    }
    if ended {
        // let subscribers take the last frames before the publisher goes away
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    drop(request);
    if let Some(t) = triggers {
        t.close().await?;
    }
    if let Some(l) = lens {
        l.close().await?;
    }
    raw_pub.close().await?;
    nir_pub.close().await?;
    color_pub.close().await?;
    info_pub.close().await?;
    jpeg_pub.close().await?;
    diag_pub.close().await?;
    node.close().await?;
    Ok(())
}
