//! End-to-end tests of `coax bag record|play|info`, run against the built binary in separate
//! processes, with zenoh on loopback only (multicast scouting is off by default, so every
//! connection is an explicit `--listen`/`--connect` pair on a port this test picked).
//!
//! The tests run one at a time (`SERIAL`): the round trip asserts relative timing, and on the
//! 2-core CI box a second recorder/player pair running alongside would only add jitter.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use coax_bag::{BagWriter, ChannelSpec, Compression, QosProfile, WriterOptions};
use coax_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use coax_msgs::sensor_msgs::{Image, PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{RosMessage, coax_msgs::LensState, decode, encode, topics};
use coax_wire::{Attachment, CommonArgs, Node, Qos, RawSample, RawSubscriber, TopicType};
use sha2::{Digest, Sha256};

static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

const BIN: &str = env!("CARGO_BIN_EXE_coax");
const WORKSPACE: &str = env!("CARGO_MANIFEST_DIR");
/// Generous bound for process start-up, zenoh connection and matching on a loaded machine.
const STARTUP: Duration = Duration::from_secs(30);

// ---------------------------------------------------------------------------------------------
// helpers

fn free_port() -> Result<u16> {
    // bind, read the port, release it: the child binds it a moment later. The window is tiny
    // and the kernel does not hand out a just-released ephemeral port again right away.
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

fn python() -> PathBuf {
    let p = std::env::var_os("COAX_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(WORKSPACE).join(".venv/bin/python"));
    assert!(
        p.exists(),
        "Python interpreter {} not found: run tests/run.sh once (it creates .venv with the \
         mcap, mcap-ros2-support and rosbags packages) or set COAX_PYTHON",
        p.display()
    );
    p
}

/// A running `coax` child with its stdout and stderr drained by threads (a full pipe would
/// block the child).
struct Proc {
    child: Child,
    stderr_lines: mpsc::Receiver<String>,
    stderr_seen: Vec<String>,
    stdout: Option<JoinHandle<String>>,
    stderr: Option<JoinHandle<()>>,
}

struct Finished {
    status: ExitStatus,
    stdout: String,
    stderr: String,
}

impl Proc {
    fn spawn(args: &[&str]) -> Result<Self> {
        let mut cmd = Command::new(BIN);
        cmd.args(args);
        Self::spawn_command(cmd)
    }

    fn spawn_command(mut cmd: Command) -> Result<Self> {
        let mut child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {BIN}"))?;
        let mut out = child.stdout.take().context("no stdout")?;
        let err = child.stderr.take().context("no stderr")?;
        let (tx, rx) = mpsc::channel();
        let stdout = std::thread::spawn(move || {
            let mut s = String::new();
            let _ = out.read_to_string(&mut s);
            s
        });
        let stderr = std::thread::spawn(move || {
            for line in BufReader::new(err).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(Self {
            child,
            stderr_lines: rx,
            stderr_seen: Vec::new(),
            stdout: Some(stdout),
            stderr: Some(stderr),
        })
    }

    async fn wait_for_stderr(&mut self, needle: &str, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        loop {
            while let Ok(line) = self.stderr_lines.try_recv() {
                let hit = line.contains(needle);
                self.stderr_seen.push(line);
                if hit {
                    return Ok(());
                }
            }
            if let Some(status) = self.child.try_wait()? {
                // what it printed last may still be on its way through the reader thread
                tokio::time::sleep(Duration::from_millis(200)).await;
                while let Ok(line) = self.stderr_lines.try_recv() {
                    self.stderr_seen.push(line);
                }
                bail!(
                    "coax exited ({status}) before printing {needle:?}; stderr:\n{}",
                    self.stderr_seen.join("\n")
                );
            }
            if Instant::now() > deadline {
                bail!(
                    "coax did not print {needle:?} within {timeout:?}; stderr:\n{}",
                    self.stderr_seen.join("\n")
                );
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    fn signal(&self, name: &str) -> Result<()> {
        let st = Command::new("kill").arg(format!("-{name}")).arg(self.child.id().to_string()).status()?;
        ensure!(st.success(), "kill -{name} failed");
        Ok(())
    }

    async fn finish(mut self, timeout: Duration) -> Result<Finished> {
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(s) = self.child.try_wait()? {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                bail!("coax did not exit within {timeout:?}");
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        if let Some(h) = self.stderr.take() {
            let _ = h.join();
        }
        while let Ok(line) = self.stderr_lines.try_recv() {
            self.stderr_seen.push(line);
        }
        let stdout = self.stdout.take().map(|h| h.join().unwrap_or_default()).unwrap_or_default();
        Ok(Finished { status, stdout, stderr: self.stderr_seen.join("\n") })
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        // a failed assertion must not leave a recorder running
        if matches!(self.child.try_wait(), Ok(None)) {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn run_coax(args: &[&str]) -> Result<Finished> {
    let out = Command::new(BIN).args(args).output()?;
    Ok(Finished {
        status: out.status,
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    })
}

fn info_json(bag: &Path, recover: bool) -> Result<serde_json::Value> {
    let p = bag.to_str().context("path")?;
    let mut args = vec!["bag", "info", p, "--json"];
    if recover {
        args.push("--recover");
    }
    let out = run_coax(&args)?;
    ensure!(out.status.success(), "coax bag info failed: {}", out.stderr);
    serde_json::from_str(&out.stdout).context("coax bag info --json output is not JSON")
}

fn topic_counts(info: &serde_json::Value) -> BTreeMap<String, u64> {
    info["topics"]
        .as_array()
        .map(|ts| {
            ts.iter()
                .filter_map(|t| Some((t["topic"].as_str()?.to_string(), t["message_count"].as_u64()?)))
                .collect()
        })
        .unwrap_or_default()
}

async fn open_node(name: &str, connect: Option<u16>, listen: Option<u16>) -> Result<Node> {
    let args = CommonArgs {
        connect: connect.map(endpoint).into_iter().collect(),
        listen: vec![endpoint(listen.unwrap_or(0))],
        ..CommonArgs::default()
    };
    Ok(Node::open(name, &args).await?)
}

async fn recv_n(sub: &mut RawSubscriber, n: usize, timeout: Duration) -> Result<Vec<(Instant, RawSample)>> {
    let mut got = Vec::with_capacity(n);
    let deadline = tokio::time::Instant::now() + timeout;
    while got.len() < n {
        match tokio::time::timeout_at(deadline, sub.recv()).await {
            Ok(s) => got.push((Instant::now(), s?)),
            Err(_) => bail!("received {} of {n} samples within {timeout:?}", got.len()),
        }
    }
    Ok(got)
}

/// Nothing more arrives within `quiet`.
async fn assert_quiet(sub: &mut RawSubscriber, quiet: Duration) -> Result<()> {
    if let Ok(s) = tokio::time::timeout(quiet, sub.recv()).await {
        bail!("unexpected extra sample on {}", s?.key.topic);
    }
    Ok(())
}

async fn wait_matched(matched: impl Fn() -> bool, what: &str) -> Result<()> {
    let deadline = Instant::now() + STARTUP;
    while !matched() {
        ensure!(Instant::now() < deadline, "{what} never matched a subscriber");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(())
}

fn lens_state(i: u32) -> LensState {
    LensState {
        header: Header::new(1_700_000_000_000_000_000 + u64::from(i) * 1000, "coax_link"),
        subrange: (i % 4) as u8,
        commanded_power_dpt: 1.5 + f64::from(i),
        power_dpt: 1.25 + f64::from(i),
        settled: i.is_multiple_of(2),
        settle_time_s: 0.004,
        temperature_c: 31.5,
        mode: LensState::MODE_FOCAL_POWER,
        hardware_id: format!("lens-{i}"),
    }
}

fn cloud(i: u32) -> PointCloud2 {
    let n = 3 + i;
    let fields = ["x", "y", "z", "rgb"]
        .iter()
        .zip(0u32..)
        .map(|(name, k)| PointField {
            name: (*name).to_string(),
            offset: 4 * k,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect();
    let data: Vec<u8> = (0..n * 16).map(|b| (b * 7 + i) as u8).collect();
    PointCloud2 {
        header: Header::new(1_700_000_000_000_000_000 + u64::from(i), "coax_optical_frame"),
        height: 1,
        width: n,
        fields,
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * n,
        data,
        is_dense: true,
    }
}

fn mono16(i: u32) -> Image {
    let (w, h) = (7u32, 3u32);
    Image {
        header: Header::new(1_700_000_000_000_000_000 + u64::from(i), "coax_optical_frame"),
        height: h,
        width: w,
        encoding: "mono16".into(),
        is_bigendian: 0,
        step: 2 * w,
        data: (0..2 * w * h).map(|b| (b ^ i) as u8).collect(),
    }
}

fn diagnostics(i: u32) -> DiagnosticArray {
    DiagnosticArray {
        header: Header::new(1_700_000_000_000_000_000 + u64::from(i), ""),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: "coax: test".into(),
            message: format!("tick {i}"),
            hardware_id: "odd".into(),
            values: vec![KeyValue { key: "i".into(), value: i.to_string() }],
        }],
    }
}

fn sha256_hex(b: &[u8]) -> String {
    Sha256::digest(b).iter().map(|x| format!("{x:02x}")).collect()
}

/// One message the test published: topic, CDR bytes, attachment, when it left.
struct Sent {
    topic: &'static str,
    payload: Vec<u8>,
    attachment: Attachment,
    at: Instant,
}

/// Gaps (ms) between the messages of the round trip: short ones and long ones, so that a
/// player ignoring timing (all gaps ~0) or playing at the wrong speed fails by far more than
/// the tolerance.
const GAPS_MS: [u64; 10] = [0, 200, 200, 1000, 200, 200, 1000, 200, 200, 200];
/// Tolerance on each played gap. Timing passes through two processes and two zenoh TCP hops
/// (publish → recorder receive time, player clock → test receive time) on a 2-core machine that
/// may be compiling at the same time: scheduling delays of tens of ms, occasionally ~100 ms, are
/// normal there. 250 ms keeps the test free of flakes while still separating 200 ms from
/// 1000 ms gaps and rate 1 from rate 2. No absolute speed (messages/s) is asserted.
const GAP_TOLERANCE_MS: f64 = 250.0;

// ---------------------------------------------------------------------------------------------
// 1. record → info → play round trip

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn record_info_play_round_trip() -> Result<()> {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("rt.mcap");
    let bag_s = bag.to_str().context("path")?;

    let rec_port = free_port()?;
    let mut rec = Proc::spawn(&[
        "bag",
        "record",
        "-o",
        bag_s,
        "--listen",
        &endpoint(rec_port),
        "--max-chunk-age-ms",
        "300",
    ])?;
    rec.wait_for_stderr("recording to", STARTUP).await?;

    let node = open_node("test_round_trip_pub", Some(rec_port), None).await?;
    let lens = node.publisher::<LensState>(topics::LENS_STATE, Qos::reliable(10)).await?;
    let points = node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10)).await?;
    let diag = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::reliable(10)).await?;
    // not under /coax or /diagnostics: the default recording must leave it out
    let other = node.publisher::<LensState>("/other/lens_state", Qos::reliable(10)).await?;
    wait_matched(|| lens.is_matched(), "lens").await?;
    wait_matched(|| points.is_matched(), "points").await?;
    wait_matched(|| diag.is_matched(), "diagnostics").await?;
    // under /coax, but not recordable: a type coax_msgs does not know, and a known type name
    // with a hash that is not this build's (its schema would not describe the payload)
    let unknown_hash = format!("RIHS01_{}", "ab".repeat(32));
    let unknown = node
        .raw_publisher(
            "/coax/chatter",
            TopicType::new("std_msgs/msg/String", &unknown_hash)?,
            Qos::reliable(10),
        )
        .await?;
    let stale = node
        .raw_publisher(
            "/coax/lens/old",
            TopicType::new(LensState::ROS_NAME, &unknown_hash)?,
            Qos::reliable(10),
        )
        .await?;
    wait_matched(|| unknown.is_matched(), "chatter").await?;
    wait_matched(|| stale.is_matched(), "old lens").await?;
    unknown.publish_encoded(vec![0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]).await?;
    stale.publish_encoded(encode(&lens_state(0))).await?;
    stale.publish_encoded(encode(&lens_state(1))).await?;

    let mut sent: Vec<Sent> = Vec::new();
    for (i, gap) in GAPS_MS.iter().enumerate() {
        tokio::time::sleep(Duration::from_millis(*gap)).await;
        let i = i as u32;
        let (topic, payload) = match i % 3 {
            0 => (topics::LENS_STATE, encode(&lens_state(i))),
            1 => (topics::POINTS, encode(&cloud(i))),
            _ => (topics::DIAGNOSTICS, encode(&diagnostics(i))),
        };
        let at = Instant::now();
        let attachment = match i % 3 {
            0 => lens.publish_encoded(payload.clone()).await?,
            1 => points.publish_encoded(payload.clone()).await?,
            _ => diag.publish_encoded(payload.clone()).await?,
        };
        other.publish(&lens_state(100 + i)).await?;
        sent.push(Sent { topic, payload, attachment, at });
    }
    // let the last samples arrive, then stop the recorder the way a user does (Ctrl-C)
    tokio::time::sleep(Duration::from_millis(500)).await;
    rec.signal("INT")?;
    let out = rec.finish(STARTUP).await?;
    ensure!(out.status.success(), "record failed: {}\n{}", out.stdout, out.stderr);
    ensure!(
        out.stdout.contains(&format!("recorded {} messages", sent.len()))
            && out.stdout.contains("stopped by SIGINT")
            && out.stdout.contains("skipped 1 messages on /coax/chatter: type std_msgs/msg/String unknown")
            && out
                .stdout
                .contains(&format!("skipped 2 messages on /coax/lens/old: type hash {unknown_hash}")),
        "record summary: {}",
        out.stdout
    );
    node.close().await?;

    // info --json: what was recorded, with types, hashes and the ros2 profile
    let info = info_json(&bag, false)?;
    ensure!(info["message_count"] == sent.len(), "info: {info:#}");
    ensure!(info["profile"] == "ros2" && info["recovered"] == false, "info: {info:#}");
    ensure!(info["chunk_count"].as_u64().is_some_and(|c| c >= 1), "info: {info:#}");
    ensure!(info["compression"] == serde_json::json!([""]), "default is uncompressed: {info:#}");
    let counts = topic_counts(&info);
    let expect: BTreeMap<String, u64> = [
        (topics::LENS_STATE.to_string(), 4),
        (topics::POINTS.to_string(), 3),
        (topics::DIAGNOSTICS.to_string(), 3),
    ]
    .into();
    ensure!(counts == expect, "per-topic counts {counts:?}");
    for t in info["topics"].as_array().context("topics")? {
        let (want_type, want_hash) = match t["topic"].as_str() {
            Some(topics::LENS_STATE) => (LensState::ROS_NAME, &LensState::type_info().type_hash),
            Some(topics::POINTS) => (PointCloud2::ROS_NAME, &PointCloud2::type_info().type_hash),
            _ => (DiagnosticArray::ROS_NAME, &DiagnosticArray::type_info().type_hash),
        };
        ensure!(t["type_name"] == want_type && t["type_hash"] == want_hash.as_str(), "{t}");
    }
    // the text form names the same things
    let text = run_coax(&["bag", "info", bag_s])?;
    ensure!(
        text.status.success() && text.stdout.contains("/coax/points | sensor_msgs/msg/PointCloud2 | 3 msgs"),
        "{}",
        text.stdout
    );

    // the record contract, read back with the library: wire bytes as-is, publish time =
    // attachment source timestamp, sequence = attachment sequence, log time = receive time
    // (after the publish, in publication order)
    let reader = coax_bag::BagReader::open(&bag)?;
    let msgs: Vec<coax_bag::BagMessage> =
        reader.messages(&coax_bag::MessageFilter::default()).collect::<Result<_, _>>()?;
    ensure!(msgs.len() == sent.len());
    for (k, (m, s)) in msgs.iter().zip(&sent).enumerate() {
        ensure!(m.channel.topic == s.topic, "bag message {k} on {}", m.channel.topic);
        ensure!(*m.data == s.payload[..], "bag message {k}: payload differs");
        ensure!(
            i64::try_from(m.publish_time_ns)? == s.attachment.source_timestamp_ns,
            "bag message {k}: publish_time {} != source timestamp {}",
            m.publish_time_ns,
            s.attachment.source_timestamp_ns
        );
        ensure!(i64::from(m.sequence) == s.attachment.sequence_number);
        ensure!(m.log_time_ns >= m.publish_time_ns, "bag message {k}: received before sent");
    }

    // play to a subscriber of this test, with the player waiting for it
    let sub_port = free_port()?;
    let snode = open_node("test_round_trip_sub", None, Some(sub_port)).await?;
    // one subscription for every topic of domain 0: one inbox, so arrival order is kept
    let mut sub = snode.raw_subscriber("0/**", Qos::reliable(100)).await?;
    let play = Proc::spawn(&[
        "bag",
        "play",
        bag_s,
        "--connect",
        &endpoint(sub_port),
        "--wait-for-subscribers",
        "--wait-timeout",
        "30",
    ])?;
    let got = recv_n(&mut sub, sent.len(), STARTUP).await?;
    let out = play.finish(STARTUP).await?;
    ensure!(out.status.success(), "play failed: {}", out.stderr);
    ensure!(out.stdout.contains("played 10 messages on 3 topics"), "{}", out.stdout);
    assert_quiet(&mut sub, Duration::from_millis(300)).await?;

    // content and order: the exact bytes that were published, in publication order
    ensure!(got.len() == sent.len());
    for (k, ((_, s), want)) in got.iter().zip(&sent).enumerate() {
        ensure!(s.key.topic == want.topic, "message {k}: topic {} != {}", s.key.topic, want.topic);
        ensure!(s.payload == want.payload, "message {k} on {}: payload differs", want.topic);
    }
    // the player is a publisher of its own: fresh sequence numbers per topic from 1
    let lens_seq: Vec<i64> = got
        .iter()
        .filter(|(_, s)| s.key.topic == topics::LENS_STATE)
        .map(|(_, s)| s.attachment.sequence_number)
        .collect();
    ensure!(lens_seq == [1, 2, 3, 4], "{lens_seq:?}");
    let decoded: LensState = decode(&got[0].1.payload)?;
    ensure!(decoded == lens_state(0));

    // timing: each played gap matches the published gap
    for k in 1..sent.len() {
        let want = (sent[k].at - sent[k - 1].at).as_secs_f64() * 1e3;
        let played = (got[k].0 - got[k - 1].0).as_secs_f64() * 1e3;
        ensure!(
            (played - want).abs() <= GAP_TOLERANCE_MS,
            "gap {k}: played {played:.0} ms, published {want:.0} ms (±{GAP_TOLERANCE_MS} ms)"
        );
    }

    // --rate 2 with --topics: only lens states, gaps halved
    let play = Proc::spawn(&[
        "bag",
        "play",
        bag_s,
        "--connect",
        &endpoint(sub_port),
        "--wait-for-subscribers",
        "--rate",
        "2",
        "--topics",
        topics::LENS_STATE,
    ])?;
    let fast = recv_n(&mut sub, 4, STARTUP).await?;
    let out = play.finish(STARTUP).await?;
    ensure!(out.status.success(), "play --rate 2 failed: {}", out.stderr);
    assert_quiet(&mut sub, Duration::from_millis(300)).await?;
    let lens_sent: Vec<&Sent> = sent.iter().filter(|s| s.topic == topics::LENS_STATE).collect();
    for k in 1..lens_sent.len() {
        ensure!(fast[k].1.payload == lens_sent[k].payload);
        let want = (lens_sent[k].at - lens_sent[k - 1].at).as_secs_f64() * 1e3 / 2.0;
        let played = (fast[k].0 - fast[k - 1].0).as_secs_f64() * 1e3;
        ensure!(
            (played - want).abs() <= GAP_TOLERANCE_MS,
            "rate 2, gap {k}: played {played:.0} ms, expected {want:.0} ms"
        );
    }
    snode.close().await?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 2. kill -9 while recording

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_recording_is_recoverable() -> Result<()> {
    killed_recording(false).await
}

/// The same with `--direct-io`: its buffer is written out at every chunk close, so a killed
/// direct recording keeps the same closed chunks.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn killed_direct_io_recording_is_recoverable() -> Result<()> {
    match killed_recording(true).await {
        Err(e) if format!("{e:#}").contains("does not support O_DIRECT") => {
            eprintln!("SKIPPED: {e:#}");
            Ok(())
        }
        r => r,
    }
}

async fn killed_recording(direct_io: bool) -> Result<()> {
    let _serial = SERIAL.lock().await;
    // under target/, not /tmp: an older tmpfs /tmp has no O_DIRECT
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR"))?;
    let bag = dir.path().join("killed.mcap");
    let bag_s = bag.to_str().context("path")?;
    let rec_port = free_port()?;
    // chunks close 1 s after their first message (the recorder's timer checks every 250 ms)
    let ep = endpoint(rec_port);
    let mut args = vec!["bag", "record", "-o", bag_s, "--listen", &ep, "--max-chunk-age-ms", "1000"];
    if direct_io {
        args.push("--direct-io");
    }
    let mut rec = Proc::spawn(&args)?;
    rec.wait_for_stderr("recording to", STARTUP).await?;
    let node = open_node("test_kill_pub", Some(rec_port), None).await?;
    let lens = node.publisher::<LensState>(topics::LENS_STATE, Qos::reliable(100)).await?;
    wait_matched(|| lens.is_matched(), "lens").await?;

    // batch A, then long enough for its chunk to be closed by age (1 s + one timer period)
    let mut payloads = Vec::new();
    for i in 0..20 {
        let p = encode(&lens_state(i));
        lens.publish_encoded(p.clone()).await?;
        payloads.push(p);
    }
    tokio::time::sleep(Duration::from_millis(2500)).await;
    // batch B goes into a chunk that is still open when the recorder dies
    for i in 20..30 {
        let p = encode(&lens_state(i));
        lens.publish_encoded(p.clone()).await?;
        payloads.push(p);
    }
    tokio::time::sleep(Duration::from_millis(150)).await;
    rec.child.kill()?; // SIGKILL: no summary, no footer
    let out = rec.finish(STARTUP).await?;
    ensure!(!out.status.success(), "the recorder should have died of SIGKILL");
    node.close().await?;

    // without --recover the damage is an error naming an offset
    let strict = run_coax(&["bag", "info", bag_s])?;
    ensure!(!strict.status.success(), "strict info accepted a killed bag");
    ensure!(strict.stderr.contains("coax: error:") && strict.stderr.contains("offset"), "{}", strict.stderr);
    ensure!(!strict.stderr.contains("panicked"), "{}", strict.stderr);

    let info = info_json(&bag, true)?;
    ensure!(info["recovered"] == true, "{info:#}");
    let n = info["message_count"].as_u64().context("message_count")? as usize;
    // batch A's chunk is complete; batch B's was open. A chunk closed in between (a stall of
    // the test longer than the age limit) may add B messages, never lose A ones.
    ensure!((20..=30).contains(&n), "recovered {n} messages: {info:#}");
    ensure!(info["recovery"]["chunks_recovered"].as_u64().is_some_and(|c| c >= 1), "{info:#}");
    let text = run_coax(&["bag", "info", bag_s, "--recover"])?;
    ensure!(text.status.success() && text.stdout.contains("Recovered:"), "{}", text.stdout);

    // play --recover delivers exactly the recovered messages, in order
    let sub_port = free_port()?;
    let snode = open_node("test_kill_sub", None, Some(sub_port)).await?;
    let mut sub = snode.raw_subscriber("0/coax/**", Qos::reliable(100)).await?;
    let play = Proc::spawn(&[
        "bag",
        "play",
        bag_s,
        "--recover",
        "--connect",
        &endpoint(sub_port),
        "--wait-for-subscribers",
        "--rate",
        "10",
    ])?;
    let got = recv_n(&mut sub, n, STARTUP).await?;
    let out = play.finish(STARTUP).await?;
    ensure!(out.status.success(), "play --recover failed: {}", out.stderr);
    ensure!(out.stderr.contains("recovered"), "{}", out.stderr);
    assert_quiet(&mut sub, Duration::from_millis(300)).await?;
    for (k, (_, s)) in got.iter().enumerate() {
        ensure!(s.payload == payloads[k], "recovered message {k} differs");
    }
    // plain play refuses the damaged bag
    let strict = run_coax(&["bag", "play", bag_s])?;
    ensure!(!strict.status.success() && strict.stderr.contains("offset"), "{}", strict.stderr);
    snode.close().await?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 3. independent readers and writers

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_readers_decode_recorded_bags_and_play_accepts_python_bags() -> Result<()> {
    let _serial = SERIAL.lock().await;
    let py = python();
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("py.mcap");
    let bag_s = bag.to_str().context("path")?;
    const PER_TOPIC: u32 = 5;

    // record with zstd (the round trip covers uncompressed) and stop by --max-messages
    let rec_port = free_port()?;
    let total = 4 * PER_TOPIC;
    let mut rec = Proc::spawn(&[
        "bag",
        "record",
        "-o",
        bag_s,
        "--listen",
        &endpoint(rec_port),
        "--compression",
        "zstd",
        "--max-messages",
        &total.to_string(),
        topics::LENS_STATE,
        topics::POINTS,
        topics::CAMERA_NIR,
        topics::DIAGNOSTICS,
    ])?;
    rec.wait_for_stderr("recording to", STARTUP).await?;
    let node = open_node("test_py_pub", Some(rec_port), None).await?;
    let lens = node.publisher::<LensState>(topics::LENS_STATE, Qos::reliable(10)).await?;
    let points = node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10)).await?;
    let nir = node.publisher::<Image>(topics::CAMERA_NIR, Qos::reliable(10)).await?;
    let diag = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::reliable(10)).await?;
    wait_matched(|| lens.is_matched(), "lens").await?;
    wait_matched(|| points.is_matched(), "points").await?;
    wait_matched(|| nir.is_matched(), "nir").await?;
    wait_matched(|| diag.is_matched(), "diag").await?;

    let mut expect: BTreeMap<&str, serde_json::Value> = BTreeMap::new();
    let mut push = |topic: &'static str, ty: &str, hash: &str, fields: serde_json::Value| {
        let e = expect.entry(topic).or_insert_with(
            || serde_json::json!({"type": ty, "count": 0, "type_hash": hash, "messages": []}),
        );
        e["count"] = (e["count"].as_u64().unwrap_or(0) + 1).into();
        if let Some(a) = e["messages"].as_array_mut() {
            a.push(fields);
        }
    };
    let rec_fields = |a: &Attachment, payload: &[u8]| {
        serde_json::json!({"@sequence": a.sequence_number, "@publish_time": a.source_timestamp_ns,
                           "@payload_sha256": sha256_hex(payload)})
    };
    for i in 0..PER_TOPIC {
        let m = lens_state(i);
        let a = lens.publish(&m).await?;
        let mut f = rec_fields(&a, &encode(&m));
        f["hardware_id"] = m.hardware_id.clone().into();
        f["power_dpt"] = m.power_dpt.into();
        f["header.frame_id"] = m.header.frame_id.clone().into();
        push(topics::LENS_STATE, LensState::ROS_NAME, &LensState::type_info().type_hash, f);

        let m = cloud(i);
        let a = points.publish(&m).await?;
        let mut f = rec_fields(&a, &encode(&m));
        f["width"] = m.width.into();
        f["fields.3.name"] = "rgb".into();
        f["data"] = serde_json::json!({"sha256": sha256_hex(&m.data)});
        push(topics::POINTS, PointCloud2::ROS_NAME, &PointCloud2::type_info().type_hash, f);

        let m = mono16(i);
        let a = nir.publish(&m).await?;
        let mut f = rec_fields(&a, &encode(&m));
        f["encoding"] = "mono16".into();
        f["data"] = serde_json::json!({"sha256": sha256_hex(&m.data)});
        push(topics::CAMERA_NIR, Image::ROS_NAME, &Image::type_info().type_hash, f);

        let m = diagnostics(i);
        let a = diag.publish(&m).await?;
        let mut f = rec_fields(&a, &encode(&m));
        f["status.0.message"] = format!("tick {i}").into();
        f["status.0.values.0.value"] = i.to_string().into();
        push(topics::DIAGNOSTICS, DiagnosticArray::ROS_NAME, &DiagnosticArray::type_info().type_hash, f);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let out = rec.finish(STARTUP).await?;
    ensure!(out.status.success(), "record failed: {}", out.stderr);
    ensure!(out.stdout.contains("stopped by --max-messages reached"), "{}", out.stdout);
    node.close().await?;

    let expect_path = dir.path().join("expect.json");
    let expect_json = serde_json::json!({"profile": "ros2", "total": total, "topics": expect});
    std::fs::write(&expect_path, serde_json::to_string_pretty(&expect_json)?)?;
    let check = Command::new(&py)
        .arg(Path::new(WORKSPACE).join("tests/python/bag_read_check.py"))
        .arg(&bag)
        .arg("--expect")
        .arg(&expect_path)
        .arg("--msg-dir")
        .arg(Path::new(WORKSPACE).join("msgs/ros2/coax_msgs/msg"))
        .output()?;
    ensure!(
        check.status.success(),
        "Python readers rejected the recorded bag:\n{}\n{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    let py_out = String::from_utf8_lossy(&check.stdout);
    ensure!(
        py_out.contains(&format!("messages={total}"))
            && py_out.contains(&format!("rosbags: read {total} messages on 4 topics"))
            && py_out.contains("all checks passed"),
        "unexpected checker output:\n{py_out}"
    );
    let info = info_json(&bag, false)?;
    ensure!(info["compression"] == serde_json::json!(["zstd"]), "{info:#}");

    // bags from the Python `mcap` writer and from rosbags (a rosbag2 directory): neither stores
    // topic_type_hash, so play takes the hash from coax_msgs
    let fixtures = dir.path().join("fixtures");
    let gen_out = Command::new(&py)
        .arg(Path::new(WORKSPACE).join("tests/python/bag_write_fixture.py"))
        .arg(&fixtures)
        .args(["--count", "6"])
        .output()?;
    ensure!(gen_out.status.success(), "fixture writer failed: {}", String::from_utf8_lossy(&gen_out.stderr));
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures.join("manifest.json"))?)?;
    for (name, path) in
        [("python_mcap", fixtures.join("python_mcap.mcap")), ("rosbags", fixtures.join("rosbags_bag"))]
    {
        let m = &manifest[name]["topics"];
        let mut want: Vec<(u64, String, String, String)> = Vec::new();
        for (topic, t) in m.as_object().context("manifest topics")? {
            for msg in t["messages"].as_array().context("manifest messages")? {
                want.push((
                    msg["log_time_ns"].as_u64().context("log_time_ns")?,
                    topic.clone(),
                    msg["sha256"].as_str().context("sha256")?.to_string(),
                    msg["header.frame_id"].as_str().context("frame_id")?.to_string(),
                ));
            }
        }
        want.sort();
        let sub_port = free_port()?;
        let snode = open_node("test_py_sub", None, Some(sub_port)).await?;
        let mut sub = snode.raw_subscriber("0/py/**", Qos::reliable(100)).await?;
        let play = Proc::spawn(&[
            "bag",
            "play",
            path.to_str().context("path")?,
            "--connect",
            &endpoint(sub_port),
            "--wait-for-subscribers",
            "--wait-timeout",
            "30",
        ])?;
        let got = recv_n(&mut sub, want.len(), STARTUP).await?;
        let out = play.finish(STARTUP).await?;
        ensure!(out.status.success(), "{name}: play failed: {}", out.stderr);
        assert_quiet(&mut sub, Duration::from_millis(300)).await?;
        for (k, ((_, s), (_, topic, sha, frame))) in got.iter().zip(&want).enumerate() {
            ensure!(&s.key.topic == topic, "{name} message {k}: topic {} != {topic}", s.key.topic);
            ensure!(&sha256_hex(&s.payload) == sha, "{name} message {k}: payload differs");
            let (hash, frame_id) = if topic == "/py/points" {
                (&PointCloud2::type_info().type_hash, decode::<PointCloud2>(&s.payload)?.header.frame_id)
            } else {
                (&Image::type_info().type_hash, decode::<Image>(&s.payload)?.header.frame_id)
            };
            ensure!(&s.key.topic_type.type_hash == hash, "{name}: key hash {}", s.key.topic_type.type_hash);
            ensure!(&frame_id == frame, "{name} message {k}: frame_id {frame_id}");
        }
        snode.close().await?;
    }
    Ok(())
}

/// `coax bag record --rosbag2`: the directory layout (`metadata.yaml` beside `<dir>_0.mcap`),
/// checked by rosbags' rosbag2 directory Reader and a YAML parser, and the .mcap against the
/// MCAP ros2 profile (tests/python/rosbag2_dir_check.py). The default topic set includes
/// /tf_static, which Foxglove's 3D panel needs to place the cloud.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rosbag2_directory_opens_in_rosbags_and_follows_the_ros2_profile() -> Result<()> {
    use coax_msgs::geometry_msgs::{Quaternion, Transform, TransformStamped, Vector3};
    use coax_msgs::tf2_msgs::TFMessage;
    let _serial = SERIAL.lock().await;
    let tmp = tempfile::tempdir()?;
    let dir = tmp.path().join("run");
    let dir_s = dir.to_str().context("path")?;

    // a plain file path that is a directory, and a non-empty directory without --force, are refused
    std::fs::create_dir(tmp.path().join("full"))?;
    std::fs::write(tmp.path().join("full/x"), b"x")?;
    let r = run_coax(&["bag", "record", "-o", tmp.path().join("full").to_str().context("p")?])?;
    ensure!(!r.status.success() && r.stderr.contains("--rosbag2"), "{}", r.stderr);
    let r = run_coax(&["bag", "record", "--rosbag2", "-o", tmp.path().join("full").to_str().context("p")?])?;
    ensure!(!r.status.success() && r.stderr.contains("not empty"), "{}", r.stderr);

    const PER_TOPIC: u32 = 4;
    let rec_port = free_port()?;
    let mut rec = Proc::spawn(&[
        "bag",
        "record",
        "--rosbag2",
        "-o",
        dir_s,
        "--listen",
        &endpoint(rec_port),
        "--max-messages",
        &(3 * PER_TOPIC).to_string(),
    ])?;
    rec.wait_for_stderr("recording to", STARTUP).await?;
    let node = open_node("test_rosbag2_pub", Some(rec_port), None).await?;
    let points = node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10)).await?;
    let color = node.publisher::<Image>(topics::CAMERA_COLOR, Qos::reliable(10)).await?;
    let tf = node.publisher::<TFMessage>(topics::TF_STATIC, Qos::reliable(10)).await?;
    wait_matched(|| points.is_matched(), "points").await?;
    wait_matched(|| color.is_matched(), "color").await?;
    wait_matched(|| tf.is_matched(), "tf_static").await?;
    for i in 0..PER_TOPIC {
        points.publish(&cloud(i)).await?;
        color.publish(&mono16(i)).await?;
        tf.publish(&TFMessage {
            transforms: vec![TransformStamped {
                header: Header::new(u64::from(i), topics::FRAME_LINK),
                child_frame_id: topics::FRAME_OPTICAL.into(),
                transform: Transform {
                    translation: Vector3 { x: 0.0, y: 0.0, z: 0.0 },
                    rotation: Quaternion { x: -0.5, y: 0.5, z: -0.5, w: 0.5 },
                },
            }],
        })
        .await?;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let out = rec.finish(STARTUP).await?;
    ensure!(out.status.success(), "record failed: {}", out.stderr);
    ensure!(out.stdout.contains("rosbag2 metadata:"), "{}", out.stdout);
    node.close().await?;
    ensure!(dir.join("run_0.mcap").is_file() && dir.join("metadata.yaml").is_file());

    let expect = serde_json::json!({"topics": {
        topics::POINTS: {"type": PointCloud2::ROS_NAME, "type_hash": PointCloud2::type_info().type_hash,
                         "min_count": PER_TOPIC, "fields": {"header.frame_id": "coax_optical_frame",
                         "fields.3.name": "rgb", "point_step": 16}},
        topics::CAMERA_COLOR: {"type": Image::ROS_NAME, "type_hash": Image::type_info().type_hash,
                               "min_count": PER_TOPIC, "fields": {"width": 7, "height": 3, "encoding": "mono16"}},
        topics::TF_STATIC: {"type": TFMessage::ROS_NAME, "type_hash": TFMessage::type_info().type_hash,
                            "min_count": PER_TOPIC, "fields": {"transforms.0.child_frame_id": topics::FRAME_OPTICAL,
                            "transforms.0.header.frame_id": topics::FRAME_LINK}},
    }});
    let expect_path = tmp.path().join("expect.json");
    std::fs::write(&expect_path, serde_json::to_string_pretty(&expect)?)?;
    let check = Command::new(python())
        .arg(Path::new(WORKSPACE).join("tests/python/rosbag2_dir_check.py"))
        .arg(&dir)
        .arg("--expect")
        .arg(&expect_path)
        .output()?;
    let py_out = String::from_utf8_lossy(&check.stdout);
    ensure!(
        check.status.success() && py_out.contains("all checks passed"),
        "the rosbag2 directory check failed:\n{py_out}\n{}",
        String::from_utf8_lossy(&check.stderr)
    );
    // coax's own reader opens the directory too
    let info = info_json(&dir, false)?;
    ensure!(info["message_count"].as_u64() == Some(u64::from(3 * PER_TOPIC)), "{info:#}");
    Ok(())
}

#[test]
fn every_sensor_topic_type_has_a_schema() {
    for (topic, ty) in topics::ALL {
        let info = coax_msgs::types::schema_for(ty);
        assert!(info.is_some_and(|i| i.ros_name == *ty && !i.schema_text.is_empty()), "{topic}: {ty}");
    }
    assert!(coax_msgs::types::schema_for("std_msgs/msg/String").is_none());
}

// ---------------------------------------------------------------------------------------------
// 4. truncated and corrupt bags

fn write_small_bag(path: &Path) -> Result<()> {
    let mut w = BagWriter::create(
        path,
        WriterOptions { compression: Compression::None, chunk_size_bytes: 512, ..WriterOptions::default() },
    )?;
    let info = LensState::type_info();
    let ch = w.add_channel(&ChannelSpec {
        topic: topics::LENS_STATE.into(),
        type_name: info.ros_name.into(),
        schema_text: info.schema_text.clone(),
        type_hash: Some(info.type_hash.clone()),
        qos: vec![QosProfile::default()],
    })?;
    for i in 0..40u32 {
        let t = 1_000_000_000 + u64::from(i) * 10_000_000;
        w.write(ch, i + 1, t, t, &encode(&lens_state(i)))?;
    }
    w.finish()?;
    Ok(())
}

/// Offset and body length of the first Chunk record (opcode 0x06), walking MCAP framing:
/// 8 magic bytes, then records of opcode u8, length u64 LE, body.
fn first_chunk(b: &[u8]) -> Option<(usize, usize)> {
    let mut pos = 8;
    while pos + 9 <= b.len() {
        let len = usize::try_from(u64::from_le_bytes(b[pos + 1..pos + 9].try_into().ok()?)).ok()?;
        if b[pos] == 0x06 {
            return Some((pos, len));
        }
        pos = pos.checked_add(9 + len)?;
    }
    None
}

fn offset_in(stderr: &str) -> Option<u64> {
    let rest = &stderr[stderr.find("offset ")? + "offset ".len()..];
    rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

#[test]
fn damaged_bags_fail_with_offsets() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let good = dir.path().join("good.mcap");
    write_small_bag(&good)?;
    let bytes = std::fs::read(&good)?;
    let ok = run_coax(&["bag", "info", good.to_str().context("path")?])?;
    ensure!(ok.status.success() && ok.stdout.contains("40 msgs"), "{}", ok.stdout);

    let check = |what: &str, out: Finished, max_offset: u64| -> Result<()> {
        ensure!(!out.status.success(), "{what}: exit status {}", out.status);
        ensure!(out.status.code() == Some(1), "{what}: not a clean error exit: {}", out.status);
        ensure!(out.stderr.contains("coax: error:"), "{what}: {}", out.stderr);
        ensure!(!out.stderr.contains("panicked"), "{what}: {}", out.stderr);
        let off = offset_in(&out.stderr).with_context(|| format!("{what}: no offset in {}", out.stderr))?;
        ensure!(off <= max_offset, "{what}: offset {off} beyond {max_offset}");
        Ok(())
    };

    // cut in the middle of the data section
    let cut = dir.path().join("cut.mcap");
    let half = bytes.len() / 2;
    std::fs::write(&cut, &bytes[..half])?;
    let cut_s = cut.to_str().context("path")?;
    check("info of truncated bag", run_coax(&["bag", "info", cut_s])?, half as u64)?;
    check("play of truncated bag", run_coax(&["bag", "play", cut_s])?, half as u64)?;

    // a flipped byte inside the first chunk's records: the summary is intact, so info passes,
    // and reading the messages finds the damage
    let flipped = dir.path().join("flipped.mcap");
    let mut b = bytes.clone();
    let (chunk_op, chunk_len) = first_chunk(&b).context("no chunk record")?;
    // chunk body: 3×u64 times/size, u32 crc, empty compression string (u32 length), u64
    // records length = 40 bytes, then the records; land 30 bytes into them
    let target = chunk_op + 9 + 40 + 30;
    ensure!(target < chunk_op + 9 + chunk_len, "chunk too small");
    b[target] ^= 0xff;
    std::fs::write(&flipped, &b)?;
    let fl_s = flipped.to_str().context("path")?;
    check("play of corrupt bag", run_coax(&["bag", "play", fl_s])?, target as u64)?;

    // not an MCAP file at all
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"definitely not a bag, just some text of reasonable length")?;
    check("info of junk", run_coax(&["bag", "info", junk.to_str().context("path")?])?, 0)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// 5. issue 14: output to a closed pipe or a full device; `info --verify`; recovery past damage

/// A bag of `n` messages, one per chunk (uncompressed), so `info --verify --json` prints a
/// line per chunk field: several hundred kilobytes, more than a pipe holds.
fn write_many_chunk_bag(path: &Path, n: u32) -> Result<()> {
    let mut w = BagWriter::create(
        path,
        WriterOptions { compression: Compression::None, chunk_size_bytes: 1, ..WriterOptions::default() },
    )?;
    let info = LensState::type_info();
    let ch = w.add_channel(&ChannelSpec {
        topic: topics::LENS_STATE.into(),
        type_name: info.ros_name.into(),
        schema_text: info.schema_text.clone(),
        type_hash: Some(info.type_hash.clone()),
        qos: vec![QosProfile::default()],
    })?;
    for i in 0..n {
        let t = 1_000_000_000 + u64::from(i) * 10_000_000;
        w.write(ch, i + 1, t, t, &encode(&lens_state(i)))?;
    }
    w.finish()?;
    Ok(())
}

/// (offset, content length) of every Chunk record, walking MCAP framing up to Data End.
fn chunks_of(b: &[u8]) -> Vec<(usize, usize)> {
    let mut v = Vec::new();
    let mut pos = 8;
    while pos + 9 <= b.len() && b[pos] != 0x0f {
        let Some(len) = b[pos + 1..pos + 9].try_into().ok().map(u64::from_le_bytes) else { break };
        let Ok(len) = usize::try_from(len) else { break };
        if b[pos] == 0x06 {
            v.push((pos, len));
        }
        pos += 9 + len;
    }
    v
}

/// Message records (opcode 0x05) in one uncompressed Chunk record: its records start after
/// the 9-byte prefix and 40 bytes of header (times, size, CRC, empty compression, length).
fn messages_in_plain_chunk(rec: &[u8]) -> u64 {
    let mut n = 0;
    let mut pos = 9 + 40;
    while pos + 9 <= rec.len() {
        let len = rec[pos + 1..pos + 9].try_into().map(u64::from_le_bytes).unwrap_or(u64::MAX);
        n += u64::from(rec[pos] == 0x05);
        pos = pos.saturating_add(9).saturating_add(usize::try_from(len).unwrap_or(usize::MAX));
    }
    n
}

fn no_panic(what: &str, stderr: &str) -> Result<()> {
    ensure!(!stderr.contains("panicked") && !stderr.contains("failed printing"), "{what}: {stderr}");
    Ok(())
}

/// Finding 2: `coax bag info FILE | head -1` ended with a panic (exit 101). Now the command
/// ends quietly with 141 (128 + SIGPIPE) when its reader goes away.
#[test]
fn r14_info_into_a_closed_pipe_exits_quietly_with_141() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("many.mcap");
    write_many_chunk_bag(&bag, 2000)?;
    let bag_s = bag.to_str().context("path")?;

    // `| head -1`: read the first line, then close the pipe while coax is still writing.
    let mut child = Command::new(BIN)
        .args(["bag", "info", bag_s, "--verify", "--json"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let mut out = BufReader::new(child.stdout.take().context("stdout")?);
    let mut first = String::new();
    out.read_line(&mut first)?;
    ensure!(first.trim() == "{", "first line {first:?}");
    drop(out);
    let mut err = String::new();
    child.stderr.take().context("stderr")?.read_to_string(&mut err)?;
    let status = child.wait()?;
    no_panic("head -1", &err)?;
    ensure!(status.code() == Some(141), "head -1: status {status}, stderr {err:?}");
    ensure!(err.is_empty(), "a closed pipe is not an error to report: {err:?}");

    // The reader gone before coax writes anything (plain text output, one small write).
    let (reader, writer) = std::io::pipe()?;
    drop(reader);
    let out = Command::new(BIN)
        .args(["bag", "info", bag_s])
        .stdin(Stdio::null())
        .stdout(Stdio::from(writer))
        .stderr(Stdio::piped())
        .output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    no_panic("closed pipe", &err)?;
    ensure!(out.status.code() == Some(141), "closed pipe: status {}, stderr {err:?}", out.status);

    // A reader that reads everything: the output is whole and the status 0.
    let all = run_coax(&["bag", "info", bag_s, "--verify", "--json"])?;
    ensure!(all.status.success(), "{}", all.stderr);
    let v: serde_json::Value = serde_json::from_str(&all.stdout)?;
    ensure!(v["verify"]["chunks"].as_array().map(Vec::len) == Some(2000), "chunks in {}", &all.stdout[..200]);
    ensure!(all.stdout.len() > 256 * 1024, "output of {} bytes would fit a pipe", all.stdout.len());
    Ok(())
}

/// Finding 2, the other half: `coax bag info FILE > /dev/full` panicked; now it is a clear
/// error and status 1.
#[test]
fn r14_info_to_a_full_device_is_a_clear_error() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("small.mcap");
    write_small_bag(&bag)?;
    let bag_s = bag.to_str().context("path")?;
    for args in [
        vec!["bag", "info", bag_s],
        vec!["bag", "info", bag_s, "--json"],
        vec!["bag", "info", bag_s, "--verify"],
    ] {
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full")?;
        let out = Command::new(BIN)
            .args(&args)
            .stdin(Stdio::null())
            .stdout(full)
            .stderr(Stdio::piped())
            .output()?;
        let err = String::from_utf8_lossy(&out.stderr);
        no_panic("/dev/full", &err)?;
        ensure!(out.status.code() == Some(1), "{args:?} > /dev/full: status {}, stderr {err:?}", out.status);
        ensure!(
            err.contains("coax: error: cannot write to standard output")
                && err.contains("No space left on device"),
            "{args:?}: {err:?}"
        );
    }
    Ok(())
}

/// `info` reads the summary and cannot see a damaged chunk; `info --verify` reads every chunk,
/// names the damaged one with its offset and exits 1.
#[test]
fn r14_info_verify_names_the_damaged_chunk() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let good = dir.path().join("good.mcap");
    write_small_bag(&good)?;
    let good_s = good.to_str().context("path")?;
    let ok = run_coax(&["bag", "info", good_s, "--verify"])?;
    ensure!(ok.status.success(), "{}", ok.stderr);
    ensure!(ok.stdout.contains("40 msgs") && ok.stdout.contains("Result:      OK"), "{}", ok.stdout);
    ensure!(ok.stdout.contains("Data CRC:    matched"), "{}", ok.stdout);

    let bytes = std::fs::read(&good)?;
    let (chunk_op, chunk_len) = first_chunk(&bytes).context("no chunk record")?;
    let target = chunk_op + 9 + 40 + 30; // 30 bytes into the first chunk's records
    ensure!(target < chunk_op + 9 + chunk_len, "chunk too small");
    let mut b = bytes.clone();
    b[target] ^= 0xff;
    let bad = dir.path().join("bad.mcap");
    std::fs::write(&bad, &b)?;
    let bad_s = bad.to_str().context("path")?;
    let plain = run_coax(&["bag", "info", bad_s])?;
    ensure!(plain.status.success(), "the summary is intact: {}", plain.stderr);
    let v = run_coax(&["bag", "info", bad_s, "--verify"])?;
    ensure!(v.status.code() == Some(1), "verify of a damaged bag: {}", v.status);
    ensure!(v.stdout.contains(&format!("Problem:     byte {chunk_op}: chunk CRC mismatch")), "{}", v.stdout);
    ensure!(v.stderr.contains(&format!("the first at byte {chunk_op}")), "{}", v.stderr);
    no_panic("verify", &v.stderr)?;
    let j = run_coax(&["bag", "info", bad_s, "--verify", "--json"])?;
    let j: serde_json::Value = serde_json::from_str(&j.stdout)?;
    ensure!(j["verify"]["chunks"][0]["offset"] == chunk_op as u64, "{j:#}");
    ensure!(j["verify"]["chunks"][0]["problem"]["kind"] == "crc_mismatch", "{j:#}");
    ensure!(j["verify"]["chunks"][1]["problem"].is_null(), "{j:#}");
    ensure!(j["message_count"] == 40, "info fields flattened in: {j:#}");
    Ok(())
}

/// Finding 3 through the command: `--recover` on a bag with a zeroed chunk in the middle keeps
/// every other message; an empty file does not suggest recovery.
#[test]
fn r14_info_recover_steps_over_a_zeroed_chunk() -> Result<()> {
    let dir = tempfile::tempdir()?;
    let good = dir.path().join("good.mcap");
    write_small_bag(&good)?;
    let mut b = std::fs::read(&good)?;
    // zero the second chunk record
    let chunks = chunks_of(&b);
    ensure!(chunks.len() > 4, "{chunks:?}");
    let (second_at, second_len) = chunks[1];
    let lost = messages_in_plain_chunk(&b[second_at..second_at + 9 + second_len]);
    ensure!(lost > 0, "no messages in the second chunk");
    b[second_at..second_at + 9 + second_len].fill(0);
    let bag = dir.path().join("zeroed.mcap");
    std::fs::write(&bag, &b)?;
    let bag_s = bag.to_str().context("path")?;
    let info = info_json(&bag, true)?;
    let rec = &info["recovery"];
    ensure!(rec["stopped_at"].is_null(), "{info:#}");
    ensure!(rec["damage"][0]["offset"] == second_at as u64, "{info:#}");
    ensure!(rec["damage"][0]["kind"] == "bad_opcode", "{info:#}");
    let kept = info["message_count"].as_u64().context("count")?;
    ensure!(kept == 40 - lost, "{kept} of 40 messages kept, {lost} lost with the chunk");
    let text = run_coax(&["bag", "info", bag_s, "--recover"])?;
    ensure!(text.status.success(), "{}", text.stderr);
    ensure!(text.stdout.contains(&format!("Damaged:     byte {second_at}")), "{}", text.stdout);

    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, b"")?;
    for recover in [true, false] {
        let mut args = vec!["bag", "info", empty.to_str().context("path")?];
        if recover {
            args.push("--recover");
        }
        let out = run_coax(&args)?;
        ensure!(out.status.code() == Some(1), "{args:?}: {}", out.status);
        ensure!(out.stderr.contains("is empty (0 bytes)"), "{}", out.stderr);
        ensure!(!out.stderr.contains("--recover") && !out.stderr.contains("recovery"), "{}", out.stderr);
    }
    Ok(())
}

/// Issue 14: the disk fills during a recording. A file-size limit (`ulimit -f`, with SIGXFSZ
/// ignored so that the write fails with EFBIG the way a full disk fails with ENOSPC) stops the
/// recorder: a clear error naming the bag, a non-zero exit, and every chunk completed before it
/// is readable with `--recover`, each message byte for byte what was published.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r14_disk_full_during_record_is_a_clear_error_and_keeps_the_complete_chunks() -> Result<()> {
    let _serial = SERIAL.lock().await;
    let dir = tempfile::tempdir()?;
    let bag = dir.path().join("full.mcap");
    let bag_s = bag.to_str().context("path")?;
    let port = free_port()?;
    const LIMIT_KIB: u64 = 3072;
    let mut cmd = Command::new("bash");
    cmd.args([
        "-c",
        &format!("trap '' XFSZ; ulimit -f {LIMIT_KIB}; exec \"$0\" \"$@\""),
        BIN,
        "bag",
        "record",
        "-o",
        bag_s,
        "--listen",
        &endpoint(port),
        "--max-chunk-age-ms",
        "50",
    ]);
    let mut rec = Proc::spawn_command(cmd)?;
    rec.wait_for_stderr("recording to", STARTUP).await?;
    let node = open_node("test_disk_full_pub", Some(port), None).await?;
    let points = node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10)).await?;
    wait_matched(|| points.is_matched(), "points").await?;
    // 64 KiB clouds, each with its index in every byte: ≈ 48 fit under the limit
    let payload = |i: u32| {
        let mut c = cloud(i);
        c.data = vec![i as u8; 64 * 1024];
        encode(&c)
    };
    let mut sent = 0u32;
    for i in 0..200u32 {
        if rec.child.try_wait()?.is_some() {
            break;
        }
        if points.publish_encoded(payload(i)).await.is_err() {
            break;
        }
        sent += 1;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    node.close().await?;
    rec.signal("INT").ok();
    let out = rec.finish(STARTUP).await?;
    ensure!(!out.status.success(), "a recorder whose disk filled exited 0:\n{}\n{}", out.stdout, out.stderr);
    let error = out.stderr.lines().rev().find(|l| l.contains("error")).unwrap_or("");
    ensure!(
        error.contains(bag_s) && (error.contains("File too large") || error.contains("No space")),
        "the error does not name the bag and the cause:\n{}",
        out.stderr
    );
    no_panic("record", &out.stderr)?;
    let size = std::fs::metadata(&bag)?.len();
    ensure!(size <= LIMIT_KIB * 1024, "bag of {size} bytes beyond the limit");
    let fit = (LIMIT_KIB * 1024 / (64 * 1024 + 1024)) as u32;
    ensure!(sent >= fit, "only {sent} clouds sent before the recorder stopped: the limit was not reached");

    // what was written is a damaged bag: the strict reader says so, --recover takes every
    // complete chunk, and each recovered message is exactly a published one
    let strict = run_coax(&["bag", "info", bag_s])?;
    ensure!(!strict.status.success(), "a bag cut by a full disk passed the strict reader");
    let opts = coax_bag::ReadOptions { mode: coax_bag::OpenMode::Recover, ..Default::default() };
    let r = coax_bag::BagReader::open_with(&bag, &opts).context("recovering the bag")?;
    let mut recovered = 0u32;
    for m in r.messages(&coax_bag::MessageFilter::default()) {
        let m = m?;
        let c: PointCloud2 = decode(&m.data)?;
        ensure!(c.data.len() == 64 * 1024, "message {recovered}: {} data bytes", c.data.len());
        let i = u32::from(c.data[0]);
        ensure!(m.data[..] == payload(i)[..], "message {recovered} differs from cloud {i}");
        recovered += 1;
    }
    // 50 ms chunks of ≈ 5 clouds: all but the chunk being written when the limit hit (and what
    // was still queued) are complete
    ensure!(
        recovered + 12 >= fit && recovered <= fit,
        "recovered {recovered} of the ≈ {fit} clouds that fit"
    );
    println!(
        "disk full after {size} bytes: {sent} clouds sent, {recovered} recovered; error: {}",
        out.stderr.lines().last().unwrap_or("")
    );
    Ok(())
}

/// One recording of `n` 1 MiB images published at `hz`, by a recorder whose disk is `limit`
/// (`--max-write-mib-s`) with `--queue-depth` `depth`: (image index of each message in the bag by
/// its sequence number, the recorder's stdout, the bag's loss metadata).
async fn record_images(
    n: u32,
    hz: f64,
    limit: Option<&str>,
    depth: &str,
    direct_io: bool,
) -> Result<(BTreeMap<u32, u32>, String, BTreeMap<String, String>)> {
    // under target/, not /tmp: an older tmpfs /tmp has no O_DIRECT
    let dir = tempfile::tempdir_in(env!("CARGO_TARGET_TMPDIR"))?;
    let bag = dir.path().join("slow.mcap");
    let port = free_port()?;
    let ep = endpoint(port);
    let mut args =
        vec!["bag", "record", topics::DEPTH_IMAGE, "-o", bag.to_str().context("path")?, "--listen", &ep];
    args.extend(["--queue-depth", depth]);
    if let Some(l) = limit {
        args.extend(["--max-write-mib-s", l]);
    }
    if direct_io {
        args.push("--direct-io");
    }
    let mut rec = Proc::spawn(&args)?;
    rec.wait_for_stderr("recording to", STARTUP).await?;
    let node = open_node("test_slow_disk_pub", Some(port), None).await?;
    let images = node.publisher::<Image>(topics::DEPTH_IMAGE, Qos::reliable(10)).await?;
    wait_matched(|| images.is_matched(), "images").await?;
    tokio::time::sleep(Duration::from_millis(300)).await;
    // 512 × 1024 mono16: 1 MiB of data, every byte the image's index
    let payload = |i: u32| {
        let mut im = mono16(i);
        (im.width, im.height, im.step) = (512, 1024, 1024);
        im.data = vec![i as u8; 1024 * 1024];
        encode(&im)
    };
    let t0 = tokio::time::Instant::now();
    for i in 0..n {
        tokio::time::sleep_until(t0 + Duration::from_secs_f64(f64::from(i) / hz)).await;
        images.publish_encoded(payload(i)).await?;
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    rec.signal("INT")?;
    let out = rec.finish(Duration::from_secs(60)).await?;
    node.close().await?;
    ensure!(out.status.success(), "the recorder failed:\n{}\n{}", out.stdout, out.stderr);
    let mut in_bag = BTreeMap::new();
    let r = coax_bag::BagReader::open(&bag).context("the bag")?;
    for m in r.messages(&coax_bag::MessageFilter::default()) {
        let m = m?;
        let im: Image = decode(&m.data)?;
        let i = u32::from(im.data[0]);
        ensure!(m.data[..] == payload(i)[..], "bag message with sequence {} is not image {i}", m.sequence);
        ensure!(in_bag.insert(m.sequence, i).is_none(), "sequence {} twice in the bag", m.sequence);
    }
    // the loss metadata, read with the mcap crate's own reader
    let bytes = std::fs::read(&bag)?;
    let summary = mcap::read::Summary::read(&bytes)?.context("no summary")?;
    let loss = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i))
        .collect::<Result<Vec<_>, _>>()?
        .into_iter()
        .find(|m| m.name == coax_bag_recorder::LOSS_METADATA)
        .context("no loss metadata in the bag")?;
    Ok((in_bag, out.stdout, loss.metadata))
}

/// Finding 4's class, end to end: a recorder whose disk cannot keep up (its writes paced to
/// 10 MiB/s, for a 50 MiB/s stream) loses frames, and every frame it lost is one it counted:
/// published = in the bag + missing, with the missing count the same in its summary and in the
/// bag's loss metadata, and the bag's own sequence numbers (against the 1..=N published) agreeing.
/// The same stream on the disk as it is loses nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn r14_a_slow_disk_loses_frames_and_counts_every_one() -> Result<()> {
    let _serial = SERIAL.lock().await;
    const N: u32 = 100;
    let topic = topics::DEPTH_IMAGE;
    let (bag, stdout, loss) = record_images(N, 50.0, None, "64", false).await?;
    ensure!(bag.len() == N as usize, "the disk as it is: {} of {N} images in the bag\n{stdout}", bag.len());
    ensure!(loss[&format!("{topic}/missing")] == "0", "{loss:?}");
    ensure!(stdout.contains("dropped 0 samples; the bag is missing 0 messages"), "{stdout}");

    let (bag, stdout, loss) = record_images(N, 50.0, Some("10"), "4", false).await?;
    let in_bag = bag.len() as u32;
    // the published sequence numbers are 1..=N, image i with sequence i + 1
    for (seq, i) in &bag {
        ensure!(*seq == i + 1, "sequence {seq} holds image {i}");
    }
    let absent = (1..=N).filter(|s| !bag.contains_key(s)).count() as u32;
    let missing: u32 = loss[&format!("{topic}/missing")].parse()?;
    // 2 s at 10 MiB/s takes ≈ 20 of the 100 images, plus what the queues hold at the stop
    ensure!(in_bag < 60, "{in_bag} of {N} images in the bag: the paced disk kept up?\n{stdout}");
    ensure!(
        in_bag + missing == N && absent == missing,
        "{in_bag} in the bag + {missing} counted missing ≠ {N} published ({absent} absent by sequence)\n{stdout}"
    );
    ensure!(
        stdout.contains(&format!("dropped {missing} samples; the bag is missing {missing} messages")),
        "the summary does not state the same loss:\n{stdout}"
    );
    ensure!(
        bag.contains_key(&1) && bag.contains_key(&N),
        "the first or last image is missing: loss at the ends is not counted by sequence gaps\n{stdout}"
    );
    ensure!(stdout.contains("writes paced to 10 MiB/s"), "{stdout}");
    println!(
        "paced disk: {in_bag} of {N} images in the bag, {missing} counted missing, {absent} absent by sequence"
    );

    // past the page cache (--direct-io, where the test's filesystem has O_DIRECT): the same
    // stream, every image kept, the bag as readable (the reader and the mcap crate above)
    match record_images(N, 50.0, None, "64", true).await {
        Ok((bag, stdout, loss)) => {
            ensure!(bag.len() == N as usize, "--direct-io: {} of {N} images in the bag\n{stdout}", bag.len());
            ensure!(loss[&format!("{topic}/missing")] == "0", "{loss:?}");
        }
        Err(e) if format!("{e:#}").contains("does not support O_DIRECT") => {
            eprintln!("SKIPPED --direct-io: {e:#}");
        }
        Err(e) => return Err(e),
    }
    Ok(())
}
