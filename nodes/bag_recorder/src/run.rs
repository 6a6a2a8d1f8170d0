//! The bag_recorder node's main, as a library function so the `bag_recorder` binary and
//! `coax bag record` run the same code: it subscribes raw (`<domain>/coax/**` and
//! `<domain>/diagnostics/**`, or the given topics with any type) and hands every sample to the
//! [`Recorder`](crate::Recorder) engine on a writer thread of its own, so a slow disk never
//! blocks zenoh's receive path; a full queue shows up as counted drops.
//!
//! - The received wire bytes are written as they are: payload with its CDR encapsulation header,
//!   log time = receive time, publish time = the attachment's source timestamp, sequence = the
//!   attachment's sequence. Schemas come from [`coax_msgs::types::schema_for`]; samples of types
//!   Coax does not know (or whose hash differs from the known one) are counted and skipped, since
//!   a bag whose schema does not describe its payloads is unreadable for every other tool.
//! - Chunk compression: one setting for the whole bag, `none` by default, because zstd cannot
//!   keep up with 4.5 MB raw frames at the camera rate (uncompressed ~148 fps, zstd ≤ 63 fps on
//!   the 2-core dev box). `--compression zstd` suits recordings without `/coax/camera/raw`.
//! - A timer calls `Recorder::tick`, so a `kill -9` loses at most `--max-chunk-age-ms` of data:
//!   every closed chunk is complete and `coax bag info --recover` / `play --recover` read it.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use coax_bag::{Compression, WriterOptions};
use coax_msgs::types::schema_for;
use coax_wire::{
    CommonArgs, CountersHandle, History, Node, Qos, RawSample, Reliability, StopSignals, SubscriberCounters,
    system_time_ns,
};
use tokio::sync::{mpsc, oneshot};

use crate::throttle::LimitedWrite;
use crate::{Recorder, Sample};

/// Chunk compression of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CompressionArg {
    /// Uncompressed chunks: keeps up with raw camera frames.
    None,
    /// zstd chunks (see --zstd-level): smaller, but too slow for 4.5 MB raw frames at full rate.
    Zstd,
}

/// `coax bag record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Output bag file (.mcap), or with --rosbag2 the bag directory to create.
    #[arg(short = 'o', long = "output", value_name = "FILE.mcap|DIR")]
    pub output: PathBuf,
    /// Write the rosbag2 directory layout: OUTPUT is a directory holding `<name>_0.mcap` and the
    /// `metadata.yaml` that `ros2 bag info|play OUTPUT` read (written when the recording stops;
    /// a killed recording keeps its closed chunks in the .mcap but has no metadata.yaml).
    #[arg(long)]
    pub rosbag2: bool,
    /// Topics to record [default: every /coax topic, /tf_static and /diagnostics].
    #[arg(value_name = "TOPIC")]
    pub topics: Vec<String>,
    /// Chunk compression, one for the whole bag. `none` by default: zstd cannot keep up with
    /// /coax/camera/raw (4.5 MB frames) at the camera rate.
    #[arg(long, value_enum, default_value_t = CompressionArg::None)]
    pub compression: CompressionArg,
    /// zstd level with --compression zstd (negative = fast modes).
    #[arg(long, default_value_t = 1, allow_negative_numbers = true)]
    pub zstd_level: i32,
    /// Stop after this many seconds.
    #[arg(long = "duration", value_name = "S")]
    pub duration_s: Option<f64>,
    /// Stop after recording this many messages.
    #[arg(long, value_name = "N")]
    pub max_messages: Option<u64>,
    /// Close a chunk once its first message is this old, so a killed recording loses at most
    /// this much.
    #[arg(long, value_name = "MS", default_value_t = 1000)]
    pub max_chunk_age_ms: u64,
    /// Samples queued per subscription (and towards the writer) before the oldest are dropped.
    #[arg(long, value_name = "N", default_value_t = 64)]
    pub queue_depth: u32,
    /// Overwrite the output file if it exists.
    #[arg(long)]
    pub force: bool,
    /// Pace the bag's file writes to this bandwidth, as a disk that takes only so many MiB/s
    /// would (the writer thread blocks in write; queues fill and drops are counted as on a real
    /// slow disk). For testing loss accounting (`coax bench record`); off by default.
    #[arg(long, value_name = "MIB_S", value_parser = parse_write_limit, conflicts_with = "direct_io")]
    pub max_write_mib_s: Option<f64>,
    /// Write the bag with O_DIRECT, past the page cache: for raw-frame recordings of hundreds of
    /// MiB/s (no copy into cache pages, no eviction of what the rest of the machine caches).
    /// The filesystem must support it (ext4, xfs, btrfs do; one that does not is a clear error).
    #[arg(long)]
    pub direct_io: bool,
    /// Seconds to keep writing, after a stop, the samples already received and queued (a second
    /// SIGINT/SIGTERM stops at once); what is still queued then is counted as dropped.
    #[arg(long, value_name = "S", default_value_t = 30.0)]
    pub drain_s: f64,
    #[command(flatten)]
    pub common: CommonArgs,
}

fn parse_write_limit(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    crate::throttle::check_limit(v)
}

/// The recording's sink.
enum BagSink {
    /// through the page cache: 1 MiB of buffering in front of the file (small messages go out in
    /// few syscalls; large frames pass straight through), the writes paced by `--max-write-mib-s`
    Cached(std::io::BufWriter<LimitedWrite<std::fs::File>>),
    /// `--direct-io`: past the page cache
    Direct(crate::direct::DirectWrite),
}

impl BagSink {
    fn create(path: &std::path::Path, direct_io: bool, max_write_mib_s: Option<f64>) -> Result<Self> {
        Ok(if direct_io {
            Self::Direct(
                crate::direct::DirectWrite::create(path)
                    .with_context(|| format!("cannot create {} for direct I/O", path.display()))?,
            )
        } else {
            let file =
                std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
            Self::Cached(std::io::BufWriter::with_capacity(1 << 20, LimitedWrite::new(file, max_write_mib_s)))
        })
    }

    /// Time the writes spent waiting on `--max-write-mib-s`.
    fn write_limit_waited(&self) -> Duration {
        match self {
            Self::Cached(w) => w.get_ref().waited(),
            Self::Direct(_) => Duration::ZERO,
        }
    }
}

impl std::io::Write for BagSink {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        match self {
            Self::Cached(w) => w.write(buf),
            Self::Direct(w) => w.write(buf),
        }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        match self {
            Self::Cached(w) => w.flush(),
            Self::Direct(w) => w.flush(),
        }
    }
}

impl std::io::Seek for BagSink {
    fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
        match self {
            Self::Cached(w) => w.seek(pos),
            Self::Direct(w) => w.seek(pos),
        }
    }
}

/// A positive duration from seconds, or an error naming the flag.
pub fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--{name} {s}: expected a positive number of seconds"))
}

enum WriterMsg {
    Sample {
        sample: RawSample,
        recv_ns: u64,
    },
    Tick {
        now_ns: u64,
    },
    /// the subscriptions' counters at the end, stored in the bag beside its per-topic gaps
    Finish {
        subscriptions: Vec<(String, SubscriberCounters)>,
    },
}

/// What the writer thread skipped, per topic.
#[derive(Debug, Default)]
struct Skipped {
    unknown_type: BTreeMap<String, (String, u64)>,
    hash_mismatch: BTreeMap<String, (String, u64)>,
}

struct WriterOutcome {
    /// the rosbag2 metadata written beside the bag, with --rosbag2
    rosbag2: Option<PathBuf>,
    counters: HashMap<String, crate::TopicCounters>,
    stats: coax_bag::WriteStats,
    skipped: Skipped,
    /// time the writes spent blocked by `--max-write-mib-s`
    write_limit_waited: Duration,
}

fn non_negative(ns: i64) -> u64 {
    u64::try_from(ns).unwrap_or(0)
}

/// Where the bag goes: a file, or a rosbag2 directory with the file inside.
#[derive(Debug, Clone)]
struct Output {
    mcap: PathBuf,
    /// the rosbag2 directory and the bag's file name in it
    rosbag2: Option<(PathBuf, String)>,
}

impl Output {
    /// Check the output path (and create the rosbag2 directory) before anything is recorded.
    fn prepare(path: &std::path::Path, rosbag2: bool, force: bool) -> Result<Self> {
        if !rosbag2 {
            if path.is_dir() {
                bail!(
                    "{} is a directory; pass --rosbag2 to record a rosbag2 directory there",
                    path.display()
                );
            }
            if path.exists() && !force {
                bail!("{} exists; pass --force to overwrite it", path.display());
            }
            return Ok(Self { mcap: path.to_path_buf(), rosbag2: None });
        }
        if path.exists() {
            if !path.is_dir() {
                bail!("--rosbag2: {} exists and is not a directory", path.display());
            }
            let non_empty = std::fs::read_dir(path)
                .with_context(|| format!("cannot list {}", path.display()))?
                .next()
                .is_some();
            if non_empty && !force {
                bail!("--rosbag2: directory {} is not empty; pass --force to write into it", path.display());
            }
        } else {
            std::fs::create_dir_all(path)
                .with_context(|| format!("cannot create directory {}", path.display()))?;
        }
        let name = coax_bag::rosbag2::bag_file_name(path);
        Ok(Self { mcap: path.join(&name), rosbag2: Some((path.to_path_buf(), name)) })
    }
}

fn writer_loop(
    mut recorder: Recorder<BagSink>,
    mut rx: mpsc::Receiver<WriterMsg>,
    max_messages: Option<u64>,
    done: oneshot::Sender<()>,
    rosbag2: Option<(PathBuf, String)>,
) -> Result<WriterOutcome> {
    let mut skipped = Skipped::default();
    let mut written = 0u64;
    let mut done = Some(done);
    let mut extra = BTreeMap::new();
    while let Some(msg) = rx.blocking_recv() {
        match msg {
            WriterMsg::Finish { subscriptions } => {
                for (key, c) in subscriptions {
                    extra.insert(
                        format!("subscription {key}/lost_in_transport"),
                        c.lost_in_transport.to_string(),
                    );
                    extra.insert(
                        format!("subscription {key}/dropped_queue_full"),
                        c.dropped_queue_full.to_string(),
                    );
                    extra.insert(
                        format!("subscription {key}/dropped_other"),
                        (c.dropped() - c.dropped_queue_full).to_string(),
                    );
                }
            }
            WriterMsg::Tick { now_ns } => {
                recorder.tick(now_ns)?;
            }
            WriterMsg::Sample { sample, recv_ns } => {
                let ty = &sample.key.topic_type;
                let Some(info) = schema_for(&ty.ros_name) else {
                    let e = skipped
                        .unknown_type
                        .entry(sample.key.topic.clone())
                        .or_insert_with(|| (ty.ros_name.clone(), 0));
                    if e.1 == 0 {
                        tracing::warn!(
                            topic = %sample.key.topic, type_name = %ty.ros_name,
                            "type unknown to coax_msgs (no schema): not recording this topic"
                        );
                    }
                    e.1 += 1;
                    continue;
                };
                if info.type_hash != ty.type_hash {
                    let e = skipped
                        .hash_mismatch
                        .entry(sample.key.topic.clone())
                        .or_insert_with(|| (ty.type_hash.clone(), 0));
                    if e.1 == 0 {
                        tracing::warn!(
                            topic = %sample.key.topic, type_name = %ty.ros_name,
                            got = %ty.type_hash, known = %info.type_hash,
                            "type hash differs from this build's definition: not recording \
                             this topic (its schema would not describe the payload)"
                        );
                    }
                    e.1 += 1;
                    continue;
                }
                if max_messages.is_some_and(|n| written >= n) {
                    continue;
                }
                recorder
                    .record(&Sample {
                        topic: &sample.key.topic,
                        type_name: &ty.ros_name,
                        type_hash: Some(&ty.type_hash),
                        schema_text: &info.schema_text,
                        payload: &sample.payload,
                        recv_time_ns: recv_ns,
                        source_time_ns: non_negative(sample.attachment.source_timestamp_ns),
                        sequence: sample.attachment.sequence_number,
                        publisher_gid: sample.attachment.source_gid,
                    })
                    .with_context(|| format!("cannot record a sample of {}", sample.key.topic))?;
                written += 1;
                if max_messages.is_some_and(|n| written >= n)
                    && let Some(d) = done.take()
                {
                    // the receiver may already be gone if a signal arrived at the same time
                    let _ = d.send(());
                }
            }
        }
    }
    let stats = recorder.write_stats().clone();
    let (counters, rosbag2, sink) = match rosbag2 {
        None => {
            let (sink, counters) = recorder.finish(extra).context("cannot finish the bag")?;
            (counters, None, sink)
        }
        Some((dir, name)) => {
            let (meta, sink, counters) =
                recorder.finish_rosbag2(&name, extra).context("cannot finish the bag")?;
            let path = meta.write_to_dir(&dir).context("cannot write the rosbag2 metadata")?;
            (counters, Some(path), sink)
        }
    };
    let write_limit_waited = sink.write_limit_waited();
    Ok(WriterOutcome { rosbag2, counters, stats, skipped, write_limit_waited })
}

/// Key expressions to subscribe to: the topic with any type, or the defaults.
fn record_keys(node: &Node, topics: &[String]) -> Result<Vec<String>> {
    let domain = node.domain_id();
    if topics.is_empty() {
        // /tf_static too: without it Foxglove's 3D panel cannot place the cloud's frame
        return Ok(vec![
            format!("{domain}/coax/**"),
            format!("{domain}/tf_static/**"),
            format!("{domain}/diagnostics/**"),
        ]);
    }
    let mut keys = BTreeSet::new();
    for t in topics {
        let fqn = node.resolve_topic(t)?;
        keys.insert(format!("{domain}/{}/*/*", fqn.trim_start_matches('/')));
    }
    Ok(keys.into_iter().collect())
}

/// Record until SIGINT/SIGTERM or a limit, then print the summary.
pub async fn record(a: RecordArgs) -> Result<()> {
    let max_chunk_age_ns = a
        .max_chunk_age_ms
        .checked_mul(1_000_000)
        .filter(|&ns| ns > 0)
        .context("--max-chunk-age-ms must be between 1 and 2^64/1e6")?;
    let duration = a.duration_s.map(|s| seconds("duration", s)).transpose()?;
    if a.max_messages == Some(0) {
        bail!("--max-messages must be > 0");
    }
    if a.queue_depth == 0 {
        bail!("--queue-depth must be > 0");
    }
    if !(a.drain_s.is_finite() && a.drain_s >= 0.0) {
        bail!("--drain-s {}: expected seconds >= 0", a.drain_s);
    }
    let mut signals = StopSignals::install().context("cannot handle SIGINT/SIGTERM")?;
    let compression = match a.compression {
        CompressionArg::None => Compression::None,
        CompressionArg::Zstd => Compression::Zstd { level: a.zstd_level, threads: 2 },
    };
    // zenoh first: a bad endpoint or topic name must not leave an empty bag behind
    let node = Node::open("bag_recorder", &a.common).await.context("cannot open the zenoh session")?;
    let keys = record_keys(&node, &a.topics)?;
    let output = Output::prepare(&a.output, a.rosbag2, a.force)?;
    let sink = BagSink::create(&output.mcap, a.direct_io, a.max_write_mib_s)?;
    let writer = coax_bag::BagWriter::new(
        sink,
        &output.mcap,
        WriterOptions { max_chunk_age_ns, compression, ..WriterOptions::default() },
    )
    .with_context(|| format!("cannot start the bag {}", output.mcap.display()))?;
    let recorder = Recorder::new(writer);
    let qos = Qos {
        reliability: Reliability::Reliable,
        history: History::KeepLast(a.queue_depth),
        ..Qos::default()
    };

    let (tx, rx) = mpsc::channel::<WriterMsg>(a.queue_depth as usize);
    let (done_tx, mut done_rx) = oneshot::channel();
    let max_messages = a.max_messages;
    let writer_thread = std::thread::Builder::new()
        .name("bag-writer".into())
        .spawn({
            let rosbag2 = output.rosbag2.clone();
            let bag = output.mcap.clone();
            move || {
                writer_loop(recorder, rx, max_messages, done_tx, rosbag2)
                    .with_context(|| format!("recording to {} stopped", bag.display()))
            }
        })
        .context("cannot start the writer thread")?;

    let mut tasks = Vec::new();
    let mut drop_counters: Vec<(String, CountersHandle)> = Vec::new();
    // on a stop the subscriptions stop taking samples and hand the writer what they still hold
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    for key in &keys {
        let mut sub =
            node.raw_subscriber(key, qos).await.with_context(|| format!("cannot subscribe to {key}"))?;
        drop_counters.push((key.clone(), sub.counters_handle()));
        let tx = tx.clone();
        let mut stop = stop_rx.clone();
        tasks.push(tokio::spawn(async move {
            let mut stopping = false;
            loop {
                let next = if stopping {
                    sub.recv().await
                } else {
                    tokio::select! {
                        r = sub.recv() => r,
                        _ = stop.changed() => {
                            stopping = true;
                            if let Err(e) = sub.stop_receiving().await {
                                tracing::warn!("stopping a subscription: {e}");
                            }
                            continue;
                        }
                    }
                };
                let Ok(sample) = next else { break };
                let recv_ns = non_negative(system_time_ns());
                if tx.send(WriterMsg::Sample { sample, recv_ns }).await.is_err() {
                    break;
                }
            }
            // undeclare the MS tokens and the subscriber; errors do not matter on the way out
            let _ = sub.close().await;
        }));
    }
    let tick_every = Duration::from_nanos((max_chunk_age_ns / 4).max(10_000_000));
    let tick_tx = tx.clone();
    let ticker = tokio::spawn(async move {
        let mut interval = tokio::time::interval(tick_every);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            interval.tick().await;
            let now_ns = non_negative(system_time_ns());
            if tick_tx.send(WriterMsg::Tick { now_ns }).await.is_err() {
                break;
            }
        }
    });

    eprintln!(
        "coax bag record: recording to {} from {} (compression {}{}); SIGINT/SIGTERM stops",
        output.mcap.display(),
        keys.join(", "),
        match a.compression {
            CompressionArg::None => "none",
            CompressionArg::Zstd => "zstd",
        },
        match (a.direct_io, a.max_write_mib_s) {
            (true, _) => ", direct I/O".to_owned(),
            (false, Some(l)) => format!(", writes paced to {l} MiB/s"),
            (false, None) => String::new(),
        }
    );
    let started = Instant::now();
    let stop_after = async {
        match duration {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
    let reason = tokio::select! {
        s = signals.recv() => s.to_string(),
        _ = stop_after => "--duration reached".to_string(),
        r = &mut done_rx => match r {
            Ok(()) => "--max-messages reached".to_string(),
            Err(_) => "the writer stopped".to_string(),
        },
    };
    let elapsed = started.elapsed();
    // what was received before the stop is written: the queues drain into the bag
    let _ = stop_tx.send(true);
    let drain_limit = Duration::try_from_secs_f64(a.drain_s).unwrap_or(Duration::ZERO);
    let drain_started = Instant::now();
    let all_drained = async {
        for t in tasks.iter_mut() {
            // a task that ended on an error has nothing left to hand over
            let _ = t.await;
        }
    };
    let drain_cut_short = tokio::select! {
        () = all_drained => None,
        () = tokio::time::sleep(drain_limit) => Some(format!("--drain-s {} elapsed", a.drain_s)),
        s = signals.recv() => Some(format!("a second {s}")),
    };
    if let Some(why) = &drain_cut_short {
        tracing::warn!(
            "stopped writing the queued samples after {:.1} s ({why}): up to {} samples per \
             subscription were still queued and are not in the bag",
            drain_started.elapsed().as_secs_f64(),
            a.queue_depth
        );
    }
    for t in &tasks {
        t.abort();
    }
    for t in tasks {
        // a handle the drain already saw finish must not be polled again; an aborted task
        // returns a cancellation error: expected here
        if !t.is_finished() {
            let _ = t.await;
        }
    }
    ticker.abort();
    let _ = ticker.await;
    let drops: Vec<(String, SubscriberCounters)> =
        drop_counters.into_iter().map(|(k, h)| (k, h.get())).collect();
    // the writer may have stopped on an error: then the send fails and its error is reported below
    let _ = tx.send(WriterMsg::Finish { subscriptions: drops.clone() }).await;
    drop(tx);
    let outcome = tokio::task::spawn_blocking(move || writer_thread.join())
        .await
        .context("cannot join the writer thread")?
        .map_err(|_| anyhow::anyhow!("the bag writer thread panicked"))?;
    if let Err(e) = node.close().await {
        tracing::warn!("closing the zenoh session: {e}");
    }
    let outcome = outcome?;
    print_record_summary(&a, &reason, elapsed, &outcome, &drops);
    Ok(())
}

fn print_record_summary(
    a: &RecordArgs,
    reason: &str,
    elapsed: Duration,
    o: &WriterOutcome,
    drops: &[(String, SubscriberCounters)],
) {
    println!(
        "recorded {} messages ({} payload bytes, {} chunks) to {} in {:.3} s; stopped by {reason}",
        o.stats.message_count,
        o.stats.payload_bytes,
        o.stats.chunks_closed,
        a.output.display(),
        elapsed.as_secs_f64()
    );
    if let Some(limit) = a.max_write_mib_s {
        println!(
            "  writes paced to {limit} MiB/s (--max-write-mib-s): {:.3} s spent waiting on the limit",
            o.write_limit_waited.as_secs_f64()
        );
    }
    if let Some(m) = &o.rosbag2 {
        println!("  rosbag2 metadata: {}", m.display());
    }
    let topics: BTreeMap<_, _> = o.counters.iter().collect();
    for (topic, c) in topics {
        let missing = match (c.missing, c.out_of_order) {
            (0, 0) => String::new(),
            (m, 0) => format!(", {m} missing (sequence gaps)"),
            (m, o) => format!(", {m} missing (sequence gaps), {o} out of order"),
        };
        println!("  {topic}: {} messages, {} bytes{missing}", c.messages, c.payload_bytes);
    }
    for (key, c) in drops {
        if c.lost_in_transport > 0 {
            println!(
                "  lost in transport on {key}: {} samples (publisher sequence gaps)",
                c.lost_in_transport
            );
        }
        if c.dropped() > 0 {
            println!(
                "  dropped on {key}: {} queue full, {} without attachment, {} bad attachment, \
                 {} bad key",
                c.dropped_queue_full, c.dropped_no_attachment, c.dropped_bad_attachment, c.dropped_bad_key
            );
        }
    }
    for (topic, (ty, n)) in &o.skipped.unknown_type {
        println!("  skipped {n} messages on {topic}: type {ty} unknown to coax_msgs");
    }
    for (topic, (hash, n)) in &o.skipped.hash_mismatch {
        println!("  skipped {n} messages on {topic}: type hash {hash} differs from coax_msgs");
    }
    let dropped: u64 = drops.iter().map(|(_, c)| c.dropped()).sum();
    let missing: u64 = o.counters.values().map(|c| c.missing).sum();
    println!(
        "dropped {dropped} samples; the bag is missing {missing} messages (sequence gaps, stored in its {} metadata)",
        crate::recorder::LOSS_METADATA
    );
}
