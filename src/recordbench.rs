//! The recording benchmark behind `coax bench record`: `coax bag record` of raw camera frames at
//! the sensor's rate, once with the disk as it is and once per `--write-limits` bandwidth (the
//! recorder's `--max-write-mib-s`, a disk that takes only so many MiB/s). This process publishes
//! the capture's raw frame (4.5 MB) at `--rate-hz` with sequence numbers 1..=N; a child
//! `coax bag record` takes them; then the bag is read back and three counts are set side by side:
//! what was published, what the bag holds (by its messages' sequence numbers), and what the
//! recorder says is missing (its summary and the bag's loss metadata). The recording loses
//! nothing when the disk keeps up, and when it does not, every frame not in the bag is one the
//! recorder counted: published = in bag + counted missing, exactly.

use anyhow::{Context, Result, bail};
use coax_bag::{BagReader, MessageFilter};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::topics;
use coax_wire::{CommonArgs, Node, Qos, TopicType};
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What every run shares.
#[derive(Debug, Clone)]
pub struct RecordBenchConfig {
    /// the `coax` executable (this one)
    pub coax_exe: PathBuf,
    /// the capture whose first raw frame is published
    pub capture: PathBuf,
    /// frames per second published
    pub rate_hz: f64,
    /// seconds published per run
    pub seconds: f64,
    /// zenoh endpoint this process listens on
    pub endpoint: String,
    /// shared-memory pool of the publisher and the recorder, MiB (0 = TCP loopback)
    pub shm_pool_mib: u32,
    /// the recorder's `--queue-depth`
    pub queue_depth: u32,
    /// bags (deleted after reading unless kept), logs and `record.md`
    pub out: PathBuf,
    /// keep the bags
    pub keep_bags: bool,
}

/// How the recorder writes in one run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum DiskMode {
    /// through the page cache, the disk as it is
    AsIs,
    /// through the page cache, writes paced to this many MiB/s (`--max-write-mib-s`)
    Paced(f64),
    /// `--direct-io`: past the page cache
    Direct,
}

impl DiskMode {
    fn label(self) -> String {
        match self {
            Self::AsIs => "as is".into(),
            Self::Paced(l) => format!("paced to {l} MiB/s"),
            Self::Direct => "as is, --direct-io".into(),
        }
    }

    fn file_tag(self) -> String {
        match self {
            Self::AsIs => "disk".into(),
            Self::Paced(l) => format!("{l}mibs"),
            Self::Direct => "direct".into(),
        }
    }
}

/// One run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RecordRow {
    /// how the recorder wrote
    pub disk: DiskMode,
    /// frames published (sequence numbers 1..=published)
    pub published: u64,
    /// achieved publish rate, Hz
    pub published_hz: f64,
    /// frames in the bag, read back
    pub in_bag: u64,
    /// sequence numbers of 1..=published absent from the bag
    pub absent_by_sequence: u64,
    /// what the recorder says the bag is missing (its summary; the same count is in the bag's
    /// loss metadata)
    pub recorder_missing: u64,
    /// samples the recorder's queues dropped (its summary)
    pub recorder_dropped: u64,
    /// published − in bag − recorder_missing: frames lost without being counted (0 = exact)
    pub unaccounted: i64,
    /// bag bytes over the publishing time, MiB/s (the drain after the stop, at most twice the
    /// queue depth in frames, is in the bytes but not the time)
    pub written_mib_s: f64,
    /// recorder CPU, % of one core
    pub recorder_cpu_pct: f64,
    /// bytes per frame on the wire
    pub frame_bytes: usize,
}

/// Run one recording, the recorder writing as `disk` says.
pub fn run_one(rt: &tokio::runtime::Runtime, cfg: &RecordBenchConfig, disk: DiskMode) -> Result<RecordRow> {
    let frame = crate::livebench::first_raw_frame(&cfg.capture)?;
    let payload = coax_msgs::encode(&frame);
    let label = disk.file_tag();
    let bag = cfg.out.join(format!("raw-{label}.mcap"));
    let log = cfg.out.join(format!("record-{label}.log"));
    let log_file = std::fs::File::create(&log).with_context(|| format!("cannot create {}", log.display()))?;
    let mut cmd = Command::new(&cfg.coax_exe);
    cmd.args(["bag", "record", topics::CAMERA_RAW, "--force", "-o"])
        .arg(&bag)
        .args(["--connect", &cfg.endpoint, "--shm-pool-mib", &cfg.shm_pool_mib.to_string()])
        .args(["--queue-depth", &cfg.queue_depth.to_string()]);
    match disk {
        DiskMode::AsIs => {}
        DiskMode::Paced(l) => {
            cmd.args(["--max-write-mib-s", &l.to_string()]);
        }
        DiskMode::Direct => {
            cmd.arg("--direct-io");
        }
    }
    let child =
        cmd.stdout(Stdio::piped()).stderr(log_file).spawn().context("cannot start coax bag record")?;
    let pid = child.id();
    let run = rt.block_on(async {
        let args = CommonArgs {
            listen: vec![cfg.endpoint.clone()],
            shm_pool_mib: Some(cfg.shm_pool_mib),
            ..CommonArgs::default()
        };
        let node = Node::open("bench_record", &args).await.context("cannot open the zenoh session")?;
        let qos = Qos { history: coax_wire::History::KeepAll, ..Qos::default() };
        let publisher = node.raw_publisher(topics::CAMERA_RAW, TopicType::of::<RawFrame>(), qos).await?;
        let t0 = Instant::now();
        while !publisher.is_matched() {
            if t0.elapsed() > Duration::from_secs(30) {
                bail!("the recorder did not subscribe within 30 s (its log: {})", log.display());
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        // the recorder's subscription is declared before its first sample can arrive
        tokio::time::sleep(Duration::from_millis(300)).await;
        let ticks0 = crate::livebench::tree_ticks(pid);
        let period = Duration::from_secs_f64(1.0 / cfg.rate_hz);
        let total = (cfg.seconds * cfg.rate_hz).round().max(1.0) as u64;
        let t0 = tokio::time::Instant::now();
        for i in 0..total {
            tokio::time::sleep_until(t0 + period.mul_f64(i as f64)).await;
            publisher.publish_encoded(payload.clone()).await?;
        }
        let publish_s = t0.elapsed().as_secs_f64();
        let ticks1 = crate::livebench::tree_ticks(pid);
        tokio::time::sleep(Duration::from_millis(500)).await;
        let cpu = crate::livebench::cpu_between(&ticks0, &ticks1, publish_s);
        // a stop writes what the recorder had received and queued (it drains before finishing)
        let _ = Command::new("kill").args(["-INT", &pid.to_string()]).status();
        let out = tokio::task::spawn_blocking(move || child.wait_with_output()).await??;
        publisher.close().await?;
        node.close().await?;
        if !out.status.success() {
            bail!("coax bag record failed ({}); its log: {}", out.status, log.display());
        }
        let cpu_pct = cpu.iter().map(|p| p.cpu_pct).sum::<f64>();
        Ok::<_, anyhow::Error>((
            total,
            publish_s,
            (cpu_pct, String::from_utf8_lossy(&out.stdout).into_owned()),
        ))
    });
    let (published, publish_s, cpu_ticks) = match run {
        Ok(r) => r,
        Err(e) => {
            // a failed run must not leave the recorder writing gigabytes behind it
            let _ = Command::new("kill").args(["-KILL", &pid.to_string()]).status();
            return Err(e);
        }
    };
    let (recorder_cpu_pct, summary) = cpu_ticks;
    let (recorder_dropped, recorder_missing) = parse_summary(&summary)
        .with_context(|| format!("coax bag record's summary has no loss line: {summary}"))?;

    let reader = BagReader::open(&bag).with_context(|| format!("cannot read back {}", bag.display()))?;
    let mut sequences = BTreeSet::new();
    let filter = MessageFilter { topics: vec![topics::CAMERA_RAW.to_owned()], ..MessageFilter::default() };
    for m in reader.messages(&filter) {
        let m = m.with_context(|| format!("reading {}", bag.display()))?;
        if m.data.len() != payload.len() {
            bail!("a recorded frame has {} bytes, {} were published", m.data.len(), payload.len());
        }
        if !sequences.insert(m.sequence) {
            bail!("frame {} is in the bag twice", m.sequence);
        }
    }
    let in_bag = sequences.len() as u64;
    if let Some(&s) = sequences.iter().find(|&&s| s == 0 || u64::from(s) > published) {
        bail!("the bag holds sequence number {s}, outside the published 1..={published}");
    }
    let bag_bytes = std::fs::metadata(&bag).map(|m| m.len()).unwrap_or(0);
    if !cfg.keep_bags {
        std::fs::remove_file(&bag).with_context(|| format!("cannot remove {}", bag.display()))?;
    }
    Ok(RecordRow {
        disk,
        published,
        published_hz: if publish_s > 0.0 { published as f64 / publish_s } else { 0.0 },
        in_bag,
        absent_by_sequence: published - in_bag,
        recorder_missing,
        recorder_dropped,
        unaccounted: published as i64 - in_bag as i64 - recorder_missing as i64,
        written_mib_s: bag_bytes as f64 / publish_s.max(1e-9) / (1024.0 * 1024.0),
        recorder_cpu_pct,
        frame_bytes: payload.len(),
    })
}

/// The disk's own floor for the recording: `bytes` written in `chunk`-sized writes to a new file
/// in `dir` by this process, nothing else done (the page cache as a recording meets it, no
/// fsync); MiB/s. Whether the disk keeps up with a stream is read against this, in the same run.
pub fn disk_floor_mib_s(dir: &std::path::Path, bytes: u64, chunk: usize) -> Result<f64> {
    use std::io::Write as _;
    let path = dir.join("disk-floor.tmp");
    let buf = vec![0x5au8; chunk.max(1)];
    let t0 = Instant::now();
    let mut f = std::fs::File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut written = 0u64;
    while written < bytes {
        f.write_all(&buf).with_context(|| format!("cannot write {}", path.display()))?;
        written += buf.len() as u64;
    }
    drop(f);
    let s = t0.elapsed().as_secs_f64();
    std::fs::remove_file(&path).with_context(|| format!("cannot remove {}", path.display()))?;
    Ok(written as f64 / s.max(1e-9) / (1024.0 * 1024.0))
}

/// (dropped, missing) from the recorder's last summary line, "dropped D samples; the bag is
/// missing M messages (…)".
pub fn parse_summary(text: &str) -> Option<(u64, u64)> {
    let line = text.lines().rev().find(|l| l.starts_with("dropped "))?;
    let mut words = line.split_whitespace();
    let dropped = words.nth(1)?.parse().ok()?;
    let missing = line.split("is missing ").nth(1)?.split_whitespace().next()?.parse().ok()?;
    Some((dropped, missing))
}

/// The table of a run (Markdown).
pub fn table(cfg: &RecordBenchConfig, rows: &[RecordRow], disk_floor_mib_s: (f64, f64)) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# coax bench record: `coax bag record {}` at {} Hz for {} s ({}, recorder --queue-depth {})\n",
        topics::CAMERA_RAW,
        cfg.rate_hz,
        cfg.seconds,
        if cfg.shm_pool_mib > 0 {
            format!("shared memory {} MiB", cfg.shm_pool_mib)
        } else {
            "TCP loopback".into()
        },
        cfg.queue_depth
    );
    let _ = writeln!(
        s,
        "| disk | published | publish Hz | in bag | absent (by sequence) | recorder: missing | recorder: dropped | unaccounted | written MiB/s | recorder CPU % |"
    );
    let _ = writeln!(s, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {:.1} | {} | {} | {} | {} | {} | {:.0} | {:.0} |",
            r.disk.label(),
            r.published,
            r.published_hz,
            r.in_bag,
            r.absent_by_sequence,
            r.recorder_missing,
            r.recorder_dropped,
            r.unaccounted,
            r.written_mib_s,
            r.recorder_cpu_pct
        );
    }
    let frame_bytes = rows.first().map_or(0, |r| r.frame_bytes);
    let stream_mib_s = cfg.rate_hz * frame_bytes as f64 / (1024.0 * 1024.0);
    let _ = writeln!(
        s,
        "\nthe stream: {stream_mib_s:.0} MiB/s; the disk's floor in this run (plain writes of 2 GiB in \
         frame-sized pieces to a new file beside the bags, no fsync, one thread doing nothing else): \
         {:.0} MiB/s before the recordings, {:.0} MiB/s after them.",
        disk_floor_mib_s.0, disk_floor_mib_s.1
    );
    let _ = writeln!(
        s,
        "\nframes of {} bytes; `absent` is counted from the bag's own sequence numbers against the \
         published 1..=N; `unaccounted` = published − in bag − recorder: missing (0: every frame not \
         in the bag is counted by the recorder). A paced disk is the recorder's --max-write-mib-s \
         (its writer blocks in write, as on a slow disk); the page cache makes the unpaced disk a \
         memory-speed disk while it has room.",
        frame_bytes
    );
    s
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_recorders_loss_line_is_parsed() {
        let text = "recorded 10 messages (…) to x in 1.0 s; stopped by SIGINT\n  /coax/camera/raw: 10 messages, 5 bytes, 3 missing (sequence gaps)\ndropped 3 samples; the bag is missing 3 messages (sequence gaps, stored in its coax_recording_loss metadata)\n";
        assert_eq!(parse_summary(text), Some((3, 3)));
        assert_eq!(parse_summary("nothing"), None);
    }
}
