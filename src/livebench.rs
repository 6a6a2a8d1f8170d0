//! The live-pipeline benchmark behind `coax bench live`: the camera grabber replays a capture
//! from memory at the sensor's frame rate (a looping bag source, so the simulator's cost is not
//! counted), the depth estimator and sub-range merger run as launched nodes, and this process —
//! another process, as a robot would be — subscribes to the clouds and measures exposure → cloud
//! latency, the rates and losses the nodes report on `/diagnostics`, and the CPU time of every
//! node process from `/proc`. Beside it, in the same run, the floor: raw frames of the same size
//! published by this process and taken by a child process with nothing else to do.
//!
//! Variants: each node its own process over TCP loopback, the same with zenoh's shared memory
//! for large messages, and all nodes in one process (`--in-process`).

use anyhow::{Context, Result, bail};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::sensor_msgs::PointCloud2;
use coax_msgs::topics;
use coax_wire::diag::Latency;
use coax_wire::{CommonArgs, Node, Qos, TopicType, system_time_ns};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How the nodes of one measured run are deployed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Variant {
    /// row label
    pub name: String,
    /// all nodes in the launcher's process
    pub in_process: bool,
    /// shared-memory pool per node process, MiB (0 = TCP loopback only)
    pub shm_pool_mib: u32,
}

/// What every run of one benchmark shares.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// the `coax` executable (this one)
    pub coax_exe: PathBuf,
    /// the capture the grabber loops
    pub capture: PathBuf,
    /// the estimator's calibration
    pub calibration: PathBuf,
    /// estimator mode: `single` or `multi`
    pub mode: String,
    /// raw frames per second the grabber publishes
    pub rate_hz: f64,
    /// time before measuring starts (the estimator's first frames, zenoh's route set-up), s
    pub warmup_s: f64,
    /// measured time, s
    pub measure_s: f64,
    /// zenoh endpoint of the launch
    pub endpoint: String,
    /// where launch files and logs go
    pub out: PathBuf,
    /// a soak: snapshot memory, rates, latency and loss every this many seconds of the
    /// measurement (None = one figure for the whole interval)
    pub snapshot_s: Option<f64>,
}

/// One interval of a soak.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Snapshot {
    /// end of the interval, s since the measurement began
    pub t_s: f64,
    /// resident memory of the launch and its node processes, MiB
    pub rss_mib: f64,
    /// resident memory per process, MiB
    pub rss_mib_by_process: BTreeMap<String, f64>,
    /// clouds received in the interval, per second
    pub clouds_hz: f64,
    /// exposure → cloud in the interval, median ms
    pub latency_p50_ms: f64,
    /// raw frames lost so far (the estimator's transport gaps + dropped inputs)
    pub raw_frames_lost: u64,
}

/// CPU time of one process over the measured interval.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProcessCpu {
    /// node name (or `launch`)
    pub name: String,
    /// CPU time over wall time, % of one core
    pub cpu_pct: f64,
}

/// One measured run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LiveResult {
    /// row label
    pub variant: String,
    /// raw frames per second the grabber published (its diagnostics)
    pub raw_hz: f64,
    /// raw frames the estimator took per second (its `frames_in` over the interval)
    pub estimator_in_hz: f64,
    /// clouds received here per second
    pub clouds_hz: f64,
    /// exposure → cloud received here, ms
    pub latency_p50_ms: f64,
    /// exposure → cloud received here, 99th percentile, ms
    pub latency_p99_ms: f64,
    /// raw frames lost between grabber and estimator (transport gaps + dropped on input)
    pub raw_frames_lost: u64,
    /// time of the estimator's steps that give estimates (a raw frame single-shot, a set multi-shot), median ms (its diagnostics)
    pub estimate_step_ms_median: f64,
    /// bytes through the loopback interface per raw frame the estimator took, MB: every TCP hop
    /// of a raw frame, a sub-range depth, a cloud (to the launcher and to this process) and the
    /// diagnostics; what shared memory and one process avoid
    pub loopback_mb_per_raw_frame: f64,
    /// CPU of each process
    pub cpu: Vec<ProcessCpu>,
    /// CPU of all processes, % of one core
    pub cpu_total_pct: f64,
    /// cores on this machine
    pub cores: usize,
    /// a soak's intervals (empty without `snapshot_s`)
    pub snapshots: Vec<Snapshot>,
}

impl LiveResult {
    /// Share of the machine's cores left idle by the sensor's processes, %.
    pub fn idle_pct(&self) -> f64 {
        100.0 - self.cpu_total_pct / self.cores.max(1) as f64
    }
}

/// The floor: raw-frame-sized samples from this process to a child sink.
#[derive(Debug, Clone, Default)]
pub struct FloorResult {
    /// row label
    pub variant: String,
    /// payload bytes per sample
    pub payload_bytes: usize,
    /// samples per second received
    pub received_hz: f64,
    /// samples published
    pub published: u64,
    /// samples the sink received while it listened (the publisher blocks when the link is
    /// full, so a slow link shows as fewer samples delivered, not as loss)
    pub received: u64,
    /// gaps in the sequence numbers the sink saw
    pub lost: u64,
    /// publish → receive, ms
    pub latency_p50_ms: f64,
    /// publish → receive, 99th percentile, ms
    pub latency_p99_ms: f64,
    /// the sink's CPU, % of one core
    pub sink_cpu_pct: f64,
}

fn launch_file(cfg: &LiveConfig, v: &Variant) -> String {
    format!(
        r#"# written by `coax bench live` ({name})
[launch]
name = "bench"
endpoint = "{endpoint}"
respawn = false
shm_pool_mib = {shm}

[[node]]
name = "camera_grabber"
params_file = "config/camera_grabber.toml"
params = ["source=bag", "bag={capture}", "bag_loop=true", "bag_loop_rate_hz={rate}", "lossless=true"]

[[node]]
name = "depth_estimator"
params_file = "config/depth_estimator.toml"
params = ["calibration={calibration}", "mode={mode}", "lossless=true"]

[[node]]
name = "subrange_merger"
params_file = "config/subrange_merger.toml"
params = ["schedule.enabled=false"]
"#,
        name = v.name,
        endpoint = cfg.endpoint,
        shm = v.shm_pool_mib,
        capture = cfg.capture.display(),
        rate = cfg.rate_hz,
        calibration = cfg.calibration.display(),
        mode = cfg.mode,
    )
}

/// Bytes the loopback interface has sent, from `/proc/net/dev` text (its `lo:` line, the first
/// transmit column); each byte between two processes of this host crosses it once.
pub(crate) fn loopback_tx_bytes(net_dev: &str) -> Option<u64> {
    let line = net_dev.lines().find(|l| l.trim_start().starts_with("lo:"))?;
    let columns: Vec<&str> = line.split_once(':')?.1.split_whitespace().collect();
    // receive: bytes packets errs drop fifo frame compressed multicast; then transmit bytes
    columns.get(8)?.parse().ok()
}

fn loopback_now() -> Option<u64> {
    loopback_tx_bytes(&std::fs::read_to_string("/proc/net/dev").ok()?)
}

/// Clock ticks per second of `/proc/<pid>/stat` times.
fn clock_ticks_per_s() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse::<f64>().ok())
        .filter(|t| *t > 0.0)
        .unwrap_or(100.0)
}

/// (ppid, utime + stime in ticks) of `pid`, from `/proc/<pid>/stat`.
fn proc_stat(pid: u32) -> Option<(u32, u64)> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // the command name is in parentheses and may hold spaces: fields start after the last ')'
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ppid = f.get(1)?.parse().ok()?;
    let ticks = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some((ppid, ticks))
}

/// The node name of a `coax node NAME …` process, `launch` for the launcher.
fn process_name(pid: u32) -> String {
    let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).into_owned()).collect();
    match args.iter().position(|a| a == "node") {
        Some(i) => args.get(i + 1).cloned().unwrap_or_else(|| "node".into()),
        None => "launch".into(),
    }
}

/// CPU ticks of `root` and each of its children, by name.
pub(crate) fn tree_ticks(root: u32) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    if let Some((_, t)) = proc_stat(root) {
        out.insert("launch".to_owned(), t);
    }
    let Ok(dir) = std::fs::read_dir("/proc") else { return out };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if let Some((ppid, t)) = proc_stat(pid)
            && ppid == root
        {
            *out.entry(process_name(pid)).or_default() += t;
        }
    }
    out
}

/// Resident memory (`VmRSS`) of `root` and each of its children, by name, MiB.
fn tree_rss_mib(root: u32) -> BTreeMap<String, f64> {
    let rss = |pid: u32| -> Option<f64> {
        let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
        let kib: f64 = s
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))?
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse()
            .ok()?;
        Some(kib / 1024.0)
    };
    let mut out = BTreeMap::new();
    if let Some(m) = rss(root) {
        out.insert("launch".to_owned(), m);
    }
    let Ok(dir) = std::fs::read_dir("/proc") else { return out };
    for e in dir.flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        if let Some((ppid, _)) = proc_stat(pid)
            && ppid == root
            && let Some(m) = rss(pid)
        {
            *out.entry(process_name(pid)).or_default() += m;
        }
    }
    out
}

fn lost_so_far(diag: &BTreeMap<String, BTreeMap<String, String>>) -> u64 {
    (diag_value(diag, "depth_estimator", "raw_frames_lost_in_transport").unwrap_or(0.0)
        + diag_value(diag, "depth_estimator", "raw_frames_dropped").unwrap_or(0.0)) as u64
}

pub(crate) fn cpu_between(
    a: &BTreeMap<String, u64>,
    b: &BTreeMap<String, u64>,
    wall_s: f64,
) -> Vec<ProcessCpu> {
    let hz = clock_ticks_per_s();
    b.iter()
        .map(|(name, &t1)| {
            let t0 = a.get(name).copied().unwrap_or(0);
            ProcessCpu { name: name.clone(), cpu_pct: t1.saturating_sub(t0) as f64 / hz / wall_s * 100.0 }
        })
        .collect()
}

pub(crate) fn kill_tree(child: &mut Child) {
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
}

fn diag_value(d: &BTreeMap<String, BTreeMap<String, String>>, node: &str, key: &str) -> Option<f64> {
    d.get(&format!("coax: {node}"))?.get(key)?.parse().ok()
}

/// Run one variant: launch, measure from this process, stop.
pub fn run_variant(rt: &tokio::runtime::Runtime, cfg: &LiveConfig, v: &Variant) -> Result<LiveResult> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("cannot create {}", cfg.out.display()))?;
    let file = cfg.out.join(format!("launch-{}.toml", v.name));
    std::fs::write(&file, launch_file(cfg, v)).with_context(|| format!("cannot write {}", file.display()))?;
    let log_path = cfg.out.join(format!("launch-{}.log", v.name));
    let log =
        std::fs::File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut cmd = Command::new(&cfg.coax_exe);
    cmd.arg("launch").arg(&file).args(["--quiet", "--out"]).arg(cfg.out.join(format!("out-{}", v.name)));
    if v.in_process {
        cmd.arg("--in-process");
    }
    let mut child = cmd
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("cannot start {}", cfg.coax_exe.display()))?;
    let measured = rt.block_on(measure(cfg, child.id()));
    kill_tree(&mut child);
    let mut r = measured.with_context(|| format!("variant {} (log: {})", v.name, log_path.display()))?;
    r.variant = v.name.clone();
    Ok(r)
}

/// Where the measured interval starts: time, CPU ticks by process, the estimator's frame count and
/// the loopback's transmit bytes.
struct Mark {
    at: Instant,
    ticks: BTreeMap<String, u64>,
    frames_in: f64,
    loopback_bytes: Option<u64>,
}

async fn measure(cfg: &LiveConfig, launch_pid: u32) -> Result<LiveResult> {
    let args = CommonArgs { connect: vec![cfg.endpoint.clone()], ..CommonArgs::default() };
    let node = Node::open("bench_live", &args).await.context("cannot open the zenoh session")?;
    let mut points = node.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(4)).await?;
    let mut diags = node.subscriber::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::reliable(64)).await?;
    let mut diag: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    let mut latency = Latency::default();
    let (mut clouds, mut first_cloud) = (0u64, None::<Instant>);
    let setup_deadline = Instant::now() + Duration::from_secs(120);
    // warm-up: until the first cloud, then `warmup_s` more
    let mut phase_end: Option<Instant> = None;
    let mut start: Option<Mark> = None;
    let mut snapshots = Vec::new();
    let (mut next_snapshot, mut interval_latency, mut interval_clouds) =
        (None::<Instant>, Latency::default(), 0u64);
    loop {
        let now = Instant::now();
        match (&start, phase_end) {
            (None, None) if now > setup_deadline => bail!("no cloud within 120 s of the launch"),
            (None, Some(end)) if now >= end => {
                let frames_in = diag_value(&diag, "depth_estimator", "frames_in").unwrap_or(0.0);
                start = Some(Mark {
                    at: now,
                    ticks: tree_ticks(launch_pid),
                    frames_in,
                    loopback_bytes: loopback_now(),
                });
                latency.clear();
                clouds = 0;
                phase_end = Some(now + Duration::from_secs_f64(cfg.measure_s));
                if let Some(every) = cfg.snapshot_s {
                    next_snapshot = Some(now + Duration::from_secs_f64(every));
                    interval_latency.clear();
                    interval_clouds = 0;
                }
            }
            (Some(_), Some(end)) if now >= end => break,
            _ => {}
        }
        if let (Some(at), Some(Mark { at: t0, .. }), Some(every)) = (next_snapshot, &start, cfg.snapshot_s)
            && now >= at
        {
            let by_process = tree_rss_mib(launch_pid);
            snapshots.push(Snapshot {
                t_s: t0.elapsed().as_secs_f64(),
                rss_mib: by_process.values().sum(),
                rss_mib_by_process: by_process,
                clouds_hz: interval_clouds as f64 / every,
                latency_p50_ms: interval_latency.quantile_ms(0.5),
                raw_frames_lost: lost_so_far(&diag),
            });
            interval_latency.clear();
            interval_clouds = 0;
            next_snapshot = Some(at + Duration::from_secs_f64(every));
        }
        tokio::select! {
            r = points.recv() => {
                let p = r?;
                let lat = system_time_ns() - p.msg.header.stamp.as_nanos() as i64;
                latency.add(lat);
                interval_latency.add(lat);
                clouds += 1;
                interval_clouds += 1;
                if first_cloud.is_none() {
                    first_cloud = Some(Instant::now());
                    phase_end = Some(Instant::now() + Duration::from_secs_f64(cfg.warmup_s));
                }
            }
            r = diags.recv() => {
                for s in r?.msg.status {
                    diag.insert(s.name, s.values.into_iter().map(|k| (k.key, k.value)).collect());
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(50)) => {}
        }
    }
    let Some(Mark { at: t0, ticks: ticks0, frames_in: frames_in0, loopback_bytes: loopback0 }) = start else {
        bail!("the measurement did not start")
    };
    // the diagnostics of the last second of the interval
    let settle = Instant::now() + Duration::from_millis(1100);
    while Instant::now() < settle {
        tokio::select! {
            r = diags.recv() => {
                for s in r?.msg.status {
                    diag.insert(s.name, s.values.into_iter().map(|k| (k.key, k.value)).collect());
                }
            }
            _ = tokio::time::sleep(Duration::from_millis(50)) => {}
        }
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let ticks1 = tree_ticks(launch_pid);
    let cpu = cpu_between(&ticks0, &ticks1, wall_s);
    let frames_in1 = diag_value(&diag, "depth_estimator", "frames_in").unwrap_or(0.0);
    let loopback_mb_per_raw_frame = match (loopback0, loopback_now()) {
        (Some(a), Some(b)) if frames_in1 > frames_in0 => {
            b.saturating_sub(a) as f64 * 1e-6 / (frames_in1 - frames_in0)
        }
        _ => f64::NAN,
    };
    let lost = lost_so_far(&diag);
    points.close().await?;
    diags.close().await?;
    node.close().await?;
    Ok(LiveResult {
        variant: String::new(),
        raw_hz: diag_value(&diag, "camera_grabber", "raw_rate_hz").unwrap_or(f64::NAN),
        estimator_in_hz: (frames_in1 - frames_in0) / wall_s,
        clouds_hz: clouds as f64 / cfg.measure_s,
        latency_p50_ms: latency.quantile_ms(0.5),
        latency_p99_ms: latency.quantile_ms(0.99),
        raw_frames_lost: lost,
        estimate_step_ms_median: diag_value(&diag, "depth_estimator", "estimate_step_ms_median")
            .unwrap_or(f64::NAN),
        loopback_mb_per_raw_frame,
        cpu_total_pct: cpu.iter().map(|c| c.cpu_pct).sum(),
        cpu,
        cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        snapshots,
    })
}

/// The floor: publish the capture's first raw frame, as encoded bytes, at `rate_hz` for
/// `seconds` to a child `coax bench sink` process, which reports what it received.
pub fn run_floor(rt: &tokio::runtime::Runtime, cfg: &LiveConfig, shm_pool_mib: u32) -> Result<FloorResult> {
    let frame = first_raw_frame(&cfg.capture)?;
    let payload = coax_msgs::encode(&frame);
    let child = Command::new(&cfg.coax_exe)
        .args(["bench", "sink", "--connect", &cfg.endpoint, "--seconds"])
        .arg(format!("{}", cfg.measure_s + cfg.warmup_s + 5.0))
        .args(["--shm-pool-mib", &shm_pool_mib.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start the sink")?;
    let published = rt.block_on(async {
        let args = CommonArgs {
            listen: vec![cfg.endpoint.clone()],
            shm_pool_mib: Some(shm_pool_mib),
            ..CommonArgs::default()
        };
        let node = Node::open("bench_floor", &args).await.context("cannot open the zenoh session")?;
        let qos = Qos { history: coax_wire::History::KeepAll, ..Qos::default() };
        let publisher = node.raw_publisher(topics::CAMERA_RAW, TopicType::of::<RawFrame>(), qos).await?;
        let t0 = Instant::now();
        while !publisher.is_matched() {
            if t0.elapsed() > Duration::from_secs(30) {
                bail!("the sink did not subscribe within 30 s");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
        let total = ((cfg.warmup_s + cfg.measure_s) * cfg.rate_hz) as u64;
        let t0 = tokio::time::Instant::now();
        for i in 0..total {
            tokio::time::sleep_until(t0 + period * i as u32).await;
            publisher.publish_encoded(payload.clone()).await?;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        publisher.close().await?;
        node.close().await?;
        Ok::<u64, anyhow::Error>(total)
    })?;
    // the sink measures its own CPU time (it is gone by the time it has reported)
    let out = child.wait_with_output().context("the sink")?;
    let text = String::from_utf8_lossy(&out.stdout);
    let line =
        text.lines().find(|l| l.starts_with("sink ")).with_context(|| format!("the sink said: {text}"))?;
    let kv: BTreeMap<&str, f64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|p| p.split_once('='))
        .filter_map(|(k, v)| v.parse().ok().map(|v| (k, v)))
        .collect();
    let get = |k: &str| kv.get(k).copied().unwrap_or(f64::NAN);
    Ok(FloorResult {
        variant: if shm_pool_mib > 0 {
            format!("zenoh floor, shm {shm_pool_mib} MiB")
        } else {
            "zenoh floor, tcp".into()
        },
        payload_bytes: payload.len(),
        received_hz: get("received_hz"),
        published,
        received: get("received") as u64,
        lost: get("lost_in_transport") as u64,
        latency_p50_ms: get("p50_ms"),
        latency_p99_ms: get("p99_ms"),
        sink_cpu_pct: get("cpu_pct"),
    })
}

/// The sink of [`run_floor`]: take raw frames for `seconds`, print one `sink k=v …` line.
pub async fn sink(args: CommonArgs, seconds: f64) -> Result<()> {
    let node = Node::open("bench_sink", &args).await.context("cannot open the zenoh session")?;
    let key = format!("{}/coax/camera/raw/**", node.domain_id());
    let mut sub =
        node.raw_subscriber(&key, Qos { history: coax_wire::History::KeepAll, ..Qos::default() }).await?;
    let mut latency = Latency::default();
    let (mut n, mut first, mut last) = (0u64, None::<Instant>, Instant::now());
    let cpu0 = proc_stat(std::process::id()).map_or(0, |(_, t)| t);
    let wall0 = Instant::now();
    let end = tokio::time::sleep(Duration::from_secs_f64(seconds));
    tokio::pin!(end);
    loop {
        tokio::select! {
            _ = &mut end => break,
            r = sub.recv() => {
                let s = r?;
                latency.add(system_time_ns() - s.attachment.source_timestamp_ns);
                n += 1;
                first.get_or_insert_with(Instant::now);
                last = Instant::now();
            }
        }
    }
    let cpu_s = (proc_stat(std::process::id()).map_or(0, |(_, t)| t) - cpu0) as f64 / clock_ticks_per_s();
    let span_s = first.map_or(0.0, |f| last.duration_since(f).as_secs_f64());
    let hz = if n > 1 && span_s > 0.0 { (n - 1) as f64 / span_s } else { 0.0 };
    println!(
        "sink received={n} received_hz={hz:.2} p50_ms={:.3} p99_ms={:.3} cpu_pct={:.1} lost_in_transport={}",
        latency.quantile_ms(0.5),
        latency.quantile_ms(0.99),
        cpu_s / wall0.elapsed().as_secs_f64() * 100.0,
        sub.counters().lost_in_transport
    );
    sub.close().await?;
    node.close().await?;
    Ok(())
}

pub(crate) fn first_raw_frame(capture: &Path) -> Result<RawFrame> {
    let mut source = coax_camera::BagSource::open(capture, false)?;
    source.next_frame().context("the capture holds no RawFrame")?.map_err(Into::into)
}

/// The table of a benchmark run (Markdown).
pub fn table(cfg: &LiveConfig, rows: &[LiveResult], floors: &[FloorResult]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "live pipeline, {} mode, raw frames at {} Hz from a looping bag ({}), {:.0} s measured after {:.0} s warm-up\n",
        cfg.mode,
        cfg.rate_hz,
        cfg.capture.display(),
        cfg.measure_s,
        cfg.warmup_s
    );
    let _ = writeln!(
        s,
        "| variant | raw Hz | estimator in Hz | clouds Hz | exposure→cloud p50 ms | p99 ms | raw frames lost | estimator ms per estimating step, median | loopback MB per raw frame | CPU % of one core (per process) | cores idle % |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let per: Vec<String> = r.cpu.iter().map(|c| format!("{} {:.0}", c.name, c.cpu_pct)).collect();
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.1} | {:.2} | {:.1} | {:.1} | {} | {:.2} | {:.2} | {:.0} ({}) | {:.0} |",
            r.variant,
            r.raw_hz,
            r.estimator_in_hz,
            r.clouds_hz,
            r.latency_p50_ms,
            r.latency_p99_ms,
            r.raw_frames_lost,
            r.estimate_step_ms_median,
            r.loopback_mb_per_raw_frame,
            r.cpu_total_pct,
            per.join(", "),
            r.idle_pct()
        );
    }
    for r in rows.iter().filter(|r| !r.snapshots.is_empty()) {
        let _ = writeln!(
            s,
            "\nsoak, variant {}: every interval\n\n| t s | RSS MiB (all processes) | largest | clouds Hz | exposure→cloud p50 ms | raw frames lost so far |\n|---|---|---|---|---|---|",
            r.variant
        );
        for n in &r.snapshots {
            let largest = n
                .rss_mib_by_process
                .iter()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .map(|(k, v)| format!("{k} {v:.0}"))
                .unwrap_or_default();
            let _ = writeln!(
                s,
                "| {:.0} | {:.0} | {largest} | {:.2} | {:.0} | {} |",
                n.t_s, n.rss_mib, n.clouds_hz, n.latency_p50_ms, n.raw_frames_lost
            );
        }
    }
    if !floors.is_empty() {
        let _ = writeln!(
            s,
            "\n| floor | payload bytes | received Hz | delivered / published | lost (gaps) | p50 ms | p99 ms | sink CPU % |"
        );
        let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
        for f in floors {
            let _ = writeln!(
                s,
                "| {} | {} | {:.1} | {} / {} | {} | {:.2} | {:.2} | {:.0} |",
                f.variant,
                f.payload_bytes,
                f.received_hz,
                f.received,
                f.published,
                f.lost,
                f.latency_p50_ms,
                f.latency_p99_ms,
                f.sink_cpu_pct
            );
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loopback_transmit_count_is_read_from_proc_net_dev() {
        // the layout of /proc/net/dev as this machine printed it
        let text = "Inter-|   Receive                                                |  Transmit\n face |bytes    packets errs drop fifo frame compressed multicast|bytes    packets errs drop fifo colls carrier compressed\n  eth0: 9 8 0 0 0 0 0 0 7 6 0 0 0 0 0 0\n    lo: 167296011056 4929353    0    0    0     0          0         0 167296011057 4929354    0    0    0     0       0          0\n";
        assert_eq!(loopback_tx_bytes(text), Some(167_296_011_057));
        assert_eq!(loopback_tx_bytes("  eth0: 1 2 3\n"), None);
        assert_eq!(loopback_tx_bytes("    lo: 1 2 3\n"), None);
    }
}
