//! The stream benchmark behind `coax bench streams`: what each product costs a consumer on the
//! wire and to decode. A sim launch runs; this process subscribes to one topic at a time (so an
//! on-demand stream is computed only while it is measured, as in use) and records, per topic,
//! messages per second, bytes per message and per second, exposure → received latency, and the
//! time this process needs to turn a message back into pixels or points (CDR decode plus the
//! image codec) — beside the full-rate raw product each stream stands in for.

use anyhow::{Context, Result, bail};
use coax_msgs::sensor_msgs::{CompressedImage, Image, PointCloud2};
use coax_msgs::{decode, topics};
use coax_wire::{CommonArgs, Node, Qos, system_time_ns};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// What the benchmark runs against.
#[derive(Debug, Clone)]
pub struct StreamsConfig {
    /// the `coax` executable
    pub coax_exe: PathBuf,
    /// the launch file (a sim launch: it publishes every product)
    pub launch_file: PathBuf,
    /// its zenoh endpoint
    pub endpoint: String,
    /// seconds measured per topic
    pub seconds: f64,
    /// log, launch outputs and `streams.md`
    pub out: PathBuf,
}

/// How a topic's messages are decoded by the consumer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Decode {
    /// `32FC1` Image → metres
    DepthF32,
    /// `rgb8` Image → bytes
    Rgb8,
    /// PointCloud2 → xyz
    Cloud,
    /// compressedDepth (PNG or RVL after the 12-byte header) → millimetres
    CompressedDepth,
    /// 16-bit PNG CompressedImage → millimetres
    Png16,
    /// JPEG CompressedImage → rgb8
    Jpeg,
}

/// One measured topic.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamRow {
    /// topic
    pub topic: String,
    /// the raw product it stands in for (itself for raw products)
    pub raw_of: String,
    /// messages per second received
    pub msgs_per_s: f64,
    /// median payload bytes per message
    pub bytes_per_msg: f64,
    /// payload bytes per second
    pub bytes_per_s: f64,
    /// exposure (header stamp) → received, median and p99, ms
    pub latency_ms: (f64, f64),
    /// median consumer decode time per message, ms
    pub decode_ms: f64,
    /// messages received
    pub messages: usize,
}

const TOPICS: &[(&str, &str, Decode)] = &[
    (topics::DEPTH_IMAGE, topics::DEPTH_IMAGE, Decode::DepthF32),
    (topics::DEPTH_COMPRESSED_DEPTH, topics::DEPTH_IMAGE, Decode::CompressedDepth),
    (topics::DEPTH_COMPRESSED, topics::DEPTH_IMAGE, Decode::Png16),
    (topics::POINTS, topics::POINTS, Decode::Cloud),
    (topics::POINTS_DECIMATED, topics::POINTS, Decode::Cloud),
    (topics::CAMERA_COLOR, topics::CAMERA_COLOR, Decode::Rgb8),
    (topics::CAMERA_COLOR_COMPRESSED, topics::CAMERA_COLOR, Decode::Jpeg),
];

/// Decode like a consumer would; returns the header stamp (ns).
fn consume(how: Decode, payload: &[u8]) -> Result<u64> {
    let stamp = match how {
        Decode::DepthF32 => {
            let m: Image = decode(payload)?;
            std::hint::black_box(coax_msgs::image::float32_values(&m)?);
            m.header.stamp.as_nanos()
        }
        Decode::Rgb8 => {
            let m: Image = decode(payload)?;
            std::hint::black_box(coax_msgs::image::rgb8_bytes(&m)?);
            m.header.stamp.as_nanos()
        }
        Decode::Cloud => {
            let m: PointCloud2 = decode(payload)?;
            let step = m.point_step as usize;
            if step < 12 {
                bail!("point_step {step} < 12");
            }
            let xyz: Vec<[f32; 3]> = m
                .data
                .chunks_exact(step)
                .map(|p| {
                    let f = |o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
                    [f(0), f(4), f(8)]
                })
                .collect();
            std::hint::black_box(xyz);
            m.header.stamp.as_nanos()
        }
        Decode::CompressedDepth | Decode::Png16 | Decode::Jpeg => {
            let m: CompressedImage = decode(payload)?;
            let data = if how == Decode::CompressedDepth {
                m.data
                    .get(coax_compress::CONFIG_HEADER_BYTES..)
                    .context("compressedDepth without its header")?
            } else {
                &m.data[..]
            };
            if m.format.ends_with("rvl") {
                let cols = u32::from_le_bytes(data.get(0..4).context("RVL size")?.try_into()?) as usize;
                let rows = u32::from_le_bytes(data.get(4..8).context("RVL size")?.try_into()?) as usize;
                std::hint::black_box(coax_compress::rvl::decode(&data[8..], cols * rows)?);
            } else {
                std::hint::black_box(image::load_from_memory(data).context("image codec")?);
            }
            m.header.stamp.as_nanos()
        }
    };
    Ok(stamp)
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

async fn measure(cfg: &StreamsConfig) -> Result<Vec<StreamRow>> {
    let args = CommonArgs { connect: vec![cfg.endpoint.clone()], ..CommonArgs::default() };
    let node = Node::open("coax_bench_streams", &args).await.context("cannot open the zenoh session")?;
    let domain = node.domain_id();
    let mut rows = Vec::new();
    for &(topic, raw_of, how) in TOPICS {
        let key = format!("{domain}/{}/*/*", topic.trim_start_matches('/'));
        let mut sub = node.raw_subscriber(&key, Qos::sensor_data()).await?;
        // the first message after subscribing: the publisher has seen the subscriber and an
        // on-demand stream is being computed
        tokio::time::timeout(Duration::from_secs(60), sub.recv())
            .await
            .with_context(|| format!("no message on {topic} within 60 s"))??;
        let (mut sizes, mut lat_ms, mut dec_ms) = (Vec::new(), Vec::new(), Vec::new());
        let t0 = Instant::now();
        let window = Duration::from_secs_f64(cfg.seconds);
        while t0.elapsed() < window {
            let Ok(s) = tokio::time::timeout(window.saturating_sub(t0.elapsed()), sub.recv()).await else {
                break;
            };
            let s = s?;
            let recv_ns = system_time_ns();
            let d0 = Instant::now();
            let stamp = consume(how, &s.payload).with_context(|| format!("decoding {topic}"))?;
            dec_ms.push(d0.elapsed().as_secs_f64() * 1e3);
            lat_ms.push((recv_ns - stamp as i64) as f64 / 1e6);
            sizes.push(s.payload.len() as f64);
        }
        let wall = t0.elapsed().as_secs_f64();
        let n = sizes.len();
        let total: f64 = sizes.iter().sum();
        rows.push(StreamRow {
            topic: topic.to_owned(),
            raw_of: raw_of.to_owned(),
            msgs_per_s: n as f64 / wall,
            bytes_per_msg: quantile(&mut sizes, 0.5),
            bytes_per_s: total / wall,
            latency_ms: (quantile(&mut lat_ms.clone(), 0.5), quantile(&mut lat_ms, 0.99)),
            decode_ms: quantile(&mut dec_ms, 0.5),
            messages: n,
        });
        sub.close().await?;
        // let the publisher notice the subscriber is gone before the next topic is measured
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    node.close().await?;
    Ok(rows)
}

/// Launch, measure every topic from this process, stop the launch.
pub fn run(rt: &tokio::runtime::Runtime, cfg: &StreamsConfig) -> Result<Vec<StreamRow>> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("cannot create {}", cfg.out.display()))?;
    let log_path = cfg.out.join("launch.log");
    let log =
        std::fs::File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let mut child = Command::new(&cfg.coax_exe)
        .arg("launch")
        .arg(&cfg.launch_file)
        .args(["--quiet", "--no-foxglove", "--endpoint", &cfg.endpoint, "--out"])
        .arg(cfg.out.join("out"))
        .stdout(Stdio::from(log.try_clone()?))
        .stderr(Stdio::from(log))
        .spawn()
        .with_context(|| format!("cannot start {}", cfg.coax_exe.display()))?;
    let rows = rt.block_on(measure(cfg));
    let _ = Command::new("kill").args(["-INT", &child.id().to_string()]).status();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(30) && matches!(child.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = child.kill();
    let _ = child.wait();
    rows.with_context(|| format!("launch log: {}", log_path.display()))
}

/// The Markdown table of a run.
pub fn table(cfg: &StreamsConfig, rows: &[StreamRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# coax bench streams\n\n{} on {}, {:.0} s per topic, one topic subscribed at a time; \
         latency = header stamp (exposure) → received by this process; decode = this process turning \
         the message back into pixels or points (CDR + codec), median.\n",
        cfg.launch_file.display(),
        cfg.endpoint,
        cfg.seconds
    );
    let _ = writeln!(
        s,
        "| topic | msgs/s | bytes/msg | kB/s | of the raw product | latency p50 / p99 ms | decode ms |\n|---|---|---|---|---|---|---|"
    );
    for r in rows {
        let raw = rows.iter().find(|x| x.topic == r.raw_of);
        let of_raw = match raw {
            Some(x) if x.topic != r.topic && x.bytes_per_msg > 0.0 => {
                format!("{:.1} % of {}", 100.0 * r.bytes_per_msg / x.bytes_per_msg, x.topic)
            }
            _ => "raw".to_owned(),
        };
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.0} | {:.0} | {of_raw} | {:.0} / {:.0} | {:.2} |",
            r.topic,
            r.msgs_per_s,
            r.bytes_per_msg,
            r.bytes_per_s / 1e3,
            r.latency_ms.0,
            r.latency_ms.1,
            r.decode_ms
        );
    }
    s
}
