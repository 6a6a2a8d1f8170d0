//! `coax bag record|play|info`: the zenoh and clock half of bags; the file format, recovery and
//! play planning live in `coax_bag`.
//!
//! - `record` subscribes raw (`<domain>/coax/**` and `<domain>/diagnostics/**`, or the given
//!   topics with any type) and writes the received wire bytes as they are: payload with its CDR
//!   encapsulation header, log time = receive time, publish time = the attachment's source
//!   timestamp, sequence = the attachment's sequence. Schemas come from
//!   [`coax_msgs::types::schema_for`]; samples of types Coax does not know (or whose hash differs
//!   from the known one) are counted and skipped, since a bag whose schema does not describe its
//!   payloads is unreadable for every other tool. Writing happens on its own thread so a slow
//!   disk never blocks zenoh's receive path; a full queue shows up as counted drops.
//! - Chunk compression: one setting for the whole bag (the writer has no per-channel option), and
//!   the default is `none`, because zstd cannot keep up with 4.5 MB raw frames at the camera
//!   rate (uncompressed ~148 fps, zstd ≤ 63 fps on the 2-core dev box). `--compression zstd`
//!   is the right choice for recordings without `/coax/camera/raw`.
//! - A timer calls `Recorder::tick`, so a `kill -9` loses at most `--max-chunk-age-ms` of data:
//!   every closed chunk is complete and `coax bag info --recover` / `play --recover` read it.
//! - `play` republishes with one `RawPublisher` per (topic, type), paced on a monotonic clock
//!   from the first message in the window; the source timestamp of republished samples is the
//!   time of publication, as with `ros2 bag play` (header stamps inside payloads are untouched).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use coax_bag::{
    BagReader, ChannelInfo, Compression, OpenMode, PlayOptions, ReadOptions, Recorder, Sample, WriterOptions,
};
use coax_msgs::types::schema_for;
use coax_wire::{
    CommonArgs, CountersHandle, History, Node, Qos, RawPublisher, RawSample, Reliability, SubscriberCounters,
    TopicType, system_time_ns,
};
use tokio::signal::unix::{Signal, SignalKind, signal};
use tokio::sync::{mpsc, oneshot};

/// Bag subcommands.
#[derive(Debug, Subcommand)]
pub enum BagCommand {
    /// Record topics into an MCAP bag (ros2 profile) until SIGINT/SIGTERM or a limit.
    Record(RecordArgs),
    /// Republish a bag's messages with their original relative timing.
    Play(PlayArgs),
    /// Print topics, types, counts, rates, duration, size, chunks and compression of a bag.
    Info(InfoArgs),
}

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
    /// Output bag file (.mcap).
    #[arg(short = 'o', long = "output", value_name = "FILE.mcap")]
    pub output: PathBuf,
    /// Topics to record [default: every /coax topic and /diagnostics].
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
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `coax bag play`.
#[derive(Debug, Args)]
pub struct PlayArgs {
    /// Bag file (.mcap) or rosbag2 directory holding one .mcap file.
    #[arg(value_name = "BAG")]
    pub bag: PathBuf,
    /// Speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Repeat until interrupted.
    #[arg(long = "loop")]
    pub loop_playback: bool,
    /// Play only these topics [default: all].
    #[arg(long, num_args = 1.., value_name = "TOPIC")]
    pub topics: Vec<String>,
    /// Skip this many seconds from the bag's first message.
    #[arg(long = "start", value_name = "S", default_value_t = 0.0)]
    pub start_s: f64,
    /// Play at most this many seconds of bag time.
    #[arg(long = "duration", value_name = "S")]
    pub duration_s: Option<f64>,
    /// Before the first message, wait until every publisher has a matching subscriber.
    #[arg(long)]
    pub wait_for_subscribers: bool,
    /// Give up waiting for subscribers after this many seconds (error) [default: wait forever].
    #[arg(long = "wait-timeout", value_name = "S", requires = "wait_for_subscribers")]
    pub wait_timeout_s: Option<f64>,
    /// Open a bag without a valid summary (killed recording) by scanning its complete chunks.
    #[arg(long)]
    pub recover: bool,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// `coax bag info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// Bag file (.mcap) or rosbag2 directory holding one .mcap file.
    #[arg(value_name = "BAG")]
    pub bag: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Ignore the summary and scan for complete chunks (killed recordings); reports where the
    /// scan stopped.
    #[arg(long)]
    pub recover: bool,
}

/// Run a bag subcommand.
pub fn run(cmd: BagCommand) -> Result<()> {
    match cmd {
        BagCommand::Info(a) => info(&a),
        BagCommand::Record(a) => runtime()?.block_on(record(a)),
        BagCommand::Play(a) => runtime()?.block_on(play(a)),
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the tokio runtime")
}

fn open_bag(path: &std::path::Path, recover: bool) -> Result<BagReader> {
    let opts = ReadOptions {
        mode: if recover { OpenMode::Recover } else { OpenMode::Strict },
        ..ReadOptions::default()
    };
    BagReader::open_with(path, &opts).map_err(|e| {
        // a missing summary/footer is what a killed recording looks like
        let hint = if !recover && matches!(e, coax_bag::BagError::Truncated { .. }) {
            " (a killed recording? try --recover)"
        } else {
            ""
        };
        anyhow::Error::new(e).context(format!("cannot open bag {}{hint}", path.display()))
    })
}

fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--{name} {s}: expected a positive number of seconds"))
}

// ---------------------------------------------------------------------------------------------
// info

fn info(a: &InfoArgs) -> Result<()> {
    let reader = open_bag(&a.bag, a.recover)?;
    let info = reader.info();
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{info}");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// signals

/// SIGINT and SIGTERM, registered before the command announces itself so neither kills the
/// process half-way through a file.
struct StopSignals {
    int: Signal,
    term: Signal,
}

impl StopSignals {
    fn install() -> Result<Self> {
        Ok(Self {
            int: signal(SignalKind::interrupt()).context("cannot handle SIGINT")?,
            term: signal(SignalKind::terminate()).context("cannot handle SIGTERM")?,
        })
    }

    async fn recv(&mut self) -> &'static str {
        tokio::select! {
            _ = self.int.recv() => "SIGINT",
            _ = self.term.recv() => "SIGTERM",
        }
    }
}

// ---------------------------------------------------------------------------------------------
// record

enum WriterMsg {
    Sample { sample: RawSample, recv_ns: u64 },
    Tick { now_ns: u64 },
}

/// What the writer thread skipped, per topic.
#[derive(Debug, Default)]
struct Skipped {
    unknown_type: BTreeMap<String, (String, u64)>,
    hash_mismatch: BTreeMap<String, (String, u64)>,
}

struct WriterOutcome {
    counters: HashMap<String, coax_bag::TopicCounters>,
    stats: coax_bag::WriteStats,
    skipped: Skipped,
}

fn non_negative(ns: i64) -> u64 {
    u64::try_from(ns).unwrap_or(0)
}

fn writer_loop(
    mut recorder: Recorder<std::io::BufWriter<std::fs::File>>,
    mut rx: mpsc::Receiver<WriterMsg>,
    max_messages: Option<u64>,
    done: oneshot::Sender<()>,
) -> Result<WriterOutcome> {
    let mut skipped = Skipped::default();
    let mut written = 0u64;
    let mut done = Some(done);
    while let Some(msg) = rx.blocking_recv() {
        match msg {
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
    let (_, counters) = recorder.finish().context("cannot finish the bag")?;
    Ok(WriterOutcome { counters, stats, skipped })
}

/// Key expressions to subscribe to: the topic with any type, or the defaults.
fn record_keys(node: &Node, topics: &[String]) -> Result<Vec<String>> {
    let domain = node.domain_id();
    if topics.is_empty() {
        return Ok(vec![format!("{domain}/coax/**"), format!("{domain}/diagnostics/**")]);
    }
    let mut keys = BTreeSet::new();
    for t in topics {
        let fqn = node.resolve_topic(t)?;
        keys.insert(format!("{domain}/{}/*/*", fqn.trim_start_matches('/')));
    }
    Ok(keys.into_iter().collect())
}

async fn record(a: RecordArgs) -> Result<()> {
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
    if a.output.exists() && !a.force {
        bail!("{} exists; pass --force to overwrite it", a.output.display());
    }
    let mut signals = StopSignals::install()?;
    let compression = match a.compression {
        CompressionArg::None => Compression::None,
        CompressionArg::Zstd => Compression::Zstd { level: a.zstd_level, threads: 2 },
    };
    // zenoh first: a bad endpoint or topic name must not leave an empty bag behind
    let node = Node::open("coax_bag_record", &a.common).await.context("cannot open the zenoh session")?;
    let keys = record_keys(&node, &a.topics)?;
    let writer = coax_bag::BagWriter::create(
        &a.output,
        WriterOptions { max_chunk_age_ns, compression, ..WriterOptions::default() },
    )
    .with_context(|| format!("cannot create {}", a.output.display()))?;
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
        .spawn(move || writer_loop(recorder, rx, max_messages, done_tx))
        .context("cannot start the writer thread")?;

    let mut tasks = Vec::new();
    let mut drop_counters: Vec<(String, CountersHandle)> = Vec::new();
    for key in &keys {
        let mut sub =
            node.raw_subscriber(key, qos).await.with_context(|| format!("cannot subscribe to {key}"))?;
        drop_counters.push((key.clone(), sub.counters_handle()));
        let tx = tx.clone();
        tasks.push(tokio::spawn(async move {
            while let Ok(sample) = sub.recv().await {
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
    tasks.push(tokio::spawn(async move {
        let mut interval = tokio::time::interval(tick_every);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            interval.tick().await;
            let now_ns = non_negative(system_time_ns());
            if tick_tx.send(WriterMsg::Tick { now_ns }).await.is_err() {
                break;
            }
        }
    }));

    eprintln!(
        "coax bag record: recording to {} from {} (compression {}); SIGINT/SIGTERM stops",
        a.output.display(),
        keys.join(", "),
        match a.compression {
            CompressionArg::None => "none",
            CompressionArg::Zstd => "zstd",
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
    for t in &tasks {
        t.abort();
    }
    for t in tasks {
        // an aborted task returns a cancellation error: expected here
        let _ = t.await;
    }
    drop(tx);
    let outcome = tokio::task::spawn_blocking(move || writer_thread.join())
        .await
        .context("cannot join the writer thread")?
        .map_err(|_| anyhow::anyhow!("the bag writer thread panicked"))?;
    let drops: Vec<(String, SubscriberCounters)> =
        drop_counters.into_iter().map(|(k, h)| (k, h.get())).collect();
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
    let topics: BTreeMap<_, _> = o.counters.iter().collect();
    for (topic, c) in topics {
        println!("  {topic}: {} messages, {} bytes", c.messages, c.payload_bytes);
    }
    for (key, c) in drops {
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
    println!("dropped {dropped} samples");
}

// ---------------------------------------------------------------------------------------------
// play

/// QoS to offer when republishing a channel: the first profile of its `offered_qos_profiles`
/// (rosbag2 writes names since Iron, numbers before), RELIABLE KEEP_LAST 10 where absent.
/// TRANSIENT_LOCAL is offered as VOLATILE (the wire layer does not serve history).
fn qos_from_metadata(ch: &ChannelInfo) -> Qos {
    let mut qos = Qos::reliable(10);
    let Some(yaml) = ch.metadata.get("offered_qos_profiles") else {
        return qos;
    };
    let mut keep_all = false;
    let mut depth = None;
    let mut profiles = 0;
    for raw in yaml.lines() {
        // `- ` at column 0 starts a profile (one per publisher seen): use the first one
        if raw.starts_with('-') {
            profiles += 1;
            if profiles > 1 {
                break;
            }
        }
        let line = raw.trim_start_matches(['-', ' ']).trim();
        let Some((k, v)) = line.split_once(':') else {
            continue;
        };
        let v = v.trim();
        match k.trim() {
            "reliability" => {
                if matches!(v, "best_effort" | "2") {
                    qos.reliability = Reliability::BestEffort;
                }
            }
            "history" => keep_all = matches!(v, "keep_all" | "2"),
            "depth" => depth = v.parse::<u32>().ok(),
            "durability" => {
                if matches!(v, "transient_local" | "1") {
                    tracing::warn!(
                        topic = %ch.topic,
                        "recorded with TRANSIENT_LOCAL durability; republishing as VOLATILE"
                    );
                }
            }
            _ => {}
        }
    }
    qos.history = if keep_all { History::KeepAll } else { History::KeepLast(depth.unwrap_or(10)) };
    qos
}

/// The wire type of a channel, or why it cannot be played.
fn channel_type(ch: &ChannelInfo) -> std::result::Result<TopicType, String> {
    if ch.message_encoding != "cdr" {
        return Err(format!("message encoding {:?} is not cdr", ch.message_encoding));
    }
    let hash = match (&ch.type_hash, schema_for(&ch.type_name)) {
        (Some(h), _) => h.clone(),
        (None, Some(info)) => info.type_hash.clone(),
        (None, None) => {
            return Err(format!(
                "the bag has no topic_type_hash for {:?} and coax_msgs does not know the type, \
                 so its rmw_zenoh key cannot be formed",
                ch.type_name
            ));
        }
    };
    TopicType::new(&ch.type_name, &hash).map_err(|e| e.to_string())
}

async fn play(a: PlayArgs) -> Result<()> {
    let wait_timeout = a.wait_timeout_s.map(|s| seconds("wait-timeout", s)).transpose()?;
    let reader = open_bag(&a.bag, a.recover)?;
    if let Some(r) = reader.recovery() {
        match &r.stopped_at {
            Some(s) => eprintln!(
                "coax bag play: recovered {} messages in {} chunks; scan stopped at byte {}: {}",
                r.messages_recovered, r.chunks_recovered, s.offset, s.reason
            ),
            None => eprintln!("coax bag play: recovery scan found a complete file"),
        }
    }
    let known: BTreeSet<&str> = reader.channels().map(|c| c.topic.as_str()).collect();
    for t in &a.topics {
        if !known.contains(t.as_str()) {
            bail!(
                "topic {t} is not in {} (it has: {})",
                a.bag.display(),
                known.iter().copied().collect::<Vec<_>>().join(", ")
            );
        }
    }
    let mut playable: Vec<(Arc<ChannelInfo>, TopicType)> = Vec::new();
    for ch in reader.channels() {
        if !a.topics.is_empty() && !a.topics.contains(&ch.topic) {
            continue;
        }
        match channel_type(ch) {
            Ok(ty) => playable.push((ch.clone(), ty)),
            Err(why) => eprintln!("coax bag play: not playing {}: {why}", ch.topic),
        }
    }
    if playable.is_empty() {
        bail!("nothing to play in {}", a.bag.display());
    }
    let plan = coax_bag::plan(
        &reader,
        &PlayOptions {
            rate: a.rate,
            loop_playback: a.loop_playback,
            topics: playable.iter().map(|(c, _)| c.topic.clone()).collect(),
            start_s: a.start_s,
            duration_s: a.duration_s,
        },
    )?;
    let mut signals = StopSignals::install()?;
    let node = Node::open("coax_bag_play", &a.common).await.context("cannot open the zenoh session")?;
    // channel id → publisher; one publisher per (topic, type)
    let mut by_key: HashMap<(String, String), usize> = HashMap::new();
    let mut publishers: Vec<RawPublisher> = Vec::new();
    let mut by_channel: HashMap<u16, usize> = HashMap::new();
    for (ch, ty) in &playable {
        let k = (ch.topic.clone(), ty.type_hash.clone());
        let idx = match by_key.get(&k) {
            Some(&i) => i,
            None => {
                let p = node
                    .raw_publisher(&ch.topic, ty.clone(), qos_from_metadata(ch))
                    .await
                    .with_context(|| format!("cannot publish {}", ch.topic))?;
                publishers.push(p);
                by_key.insert(k, publishers.len() - 1);
                publishers.len() - 1
            }
        };
        by_channel.insert(ch.id, idx);
    }

    if a.wait_for_subscribers {
        eprintln!("coax bag play: waiting for subscribers on {} topics", publishers.len());
        let waited = Instant::now();
        loop {
            if publishers.iter().all(RawPublisher::is_matched) {
                break;
            }
            if wait_timeout.is_some_and(|t| waited.elapsed() >= t) {
                let missing: Vec<&str> =
                    publishers.iter().filter(|p| !p.is_matched()).map(RawPublisher::topic).collect();
                bail!("no subscriber appeared within --wait-timeout on {}", missing.join(", "));
            }
            tokio::select! {
                s = signals.recv() => {
                    eprintln!("coax bag play: {s} while waiting for subscribers");
                    close_all(publishers, node).await;
                    return Ok(());
                }
                _ = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
    }

    eprintln!("coax bag play: playing {}", a.bag.display());
    let start = tokio::time::Instant::now();
    let mut published: BTreeMap<String, u64> = BTreeMap::new();
    let mut max_lag = Duration::ZERO;
    let mut stopped_by = None;
    for ev in plan {
        let ev = ev.with_context(|| format!("cannot read {}", a.bag.display()))?;
        let Some(&idx) = by_channel.get(&ev.channel.id) else {
            continue;
        };
        let due = start + Duration::from_nanos(ev.delay_ns);
        tokio::select! {
            s = signals.recv() => { stopped_by = Some(s); break; }
            _ = tokio::time::sleep_until(due) => {}
        }
        max_lag = max_lag.max(tokio::time::Instant::now().saturating_duration_since(due));
        publishers[idx]
            .publish_encoded_at(ev.payload.to_vec(), system_time_ns())
            .await
            .with_context(|| format!("cannot publish on {}", ev.topic()))?;
        *published.entry(ev.channel.topic.clone()).or_default() += 1;
    }
    let elapsed = start.elapsed();
    // zenoh hands samples to its transmission pipeline and returns; give the last ones time to
    // leave before the session goes away
    tokio::time::sleep(Duration::from_millis(200)).await;
    close_all(publishers, node).await;
    let total: u64 = published.values().sum();
    println!(
        "played {total} messages on {} topics in {:.3} s (max lag behind schedule {:.1} ms){}",
        published.len(),
        elapsed.as_secs_f64(),
        max_lag.as_secs_f64() * 1e3,
        stopped_by.map(|s| format!("; stopped by {s}")).unwrap_or_default()
    );
    for (topic, n) in &published {
        println!("  {topic}: {n} messages");
    }
    Ok(())
}

async fn close_all(publishers: Vec<RawPublisher>, node: Node) {
    for p in publishers {
        if let Err(e) = p.close().await {
            tracing::warn!("closing a publisher: {e}");
        }
    }
    if let Err(e) = node.close().await {
        tracing::warn!("closing the zenoh session: {e}");
    }
}
