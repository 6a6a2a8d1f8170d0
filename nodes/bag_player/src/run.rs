//! The bag_player node's main, as a library function so the `bag_player` binary and
//! `coax bag play` run the same code: it republishes a bag with one `RawPublisher` per (topic,
//! type), paced on a monotonic clock from the first message in the window by the
//! [`plan`](crate::plan) engine; the source timestamp of republished samples is the time of
//! publication, as with `ros2 bag play` (header stamps inside payloads are untouched).

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use coax_bag::{BagReader, ChannelInfo, OpenMode, ReadOptions};
use coax_msgs::types::schema_for;
use coax_wire::{
    CommonArgs, History, Node, Qos, RawPublisher, Reliability, StopSignals, TopicType, system_time_ns,
};

use crate::PlayOptions;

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

/// Open a bag for reading; with `recover`, a bag without a valid summary (a killed recording)
/// is read as far as its complete chunks go.
pub fn open_bag(path: &std::path::Path, recover: bool) -> Result<BagReader> {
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

/// A positive duration from seconds, or an error naming the flag.
pub fn seconds(name: &str, s: f64) -> Result<Duration> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("--{name} {s}: expected a positive number of seconds"))
}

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

/// Play the bag (until its end, SIGINT/SIGTERM, or forever with `--loop`).
pub async fn play(a: PlayArgs) -> Result<()> {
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
    let plan = crate::plan(
        &reader,
        &PlayOptions {
            rate: a.rate,
            loop_playback: a.loop_playback,
            topics: playable.iter().map(|(c, _)| c.topic.clone()).collect(),
            start_s: a.start_s,
            duration_s: a.duration_s,
        },
    )?;
    let mut signals = StopSignals::install().context("cannot handle SIGINT/SIGTERM")?;
    let node = Node::open("bag_player", &a.common).await.context("cannot open the zenoh session")?;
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
