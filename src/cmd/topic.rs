//! `coax topic list|info|hz|echo`: a quick look at what is on the wire, the way `ros2 topic`
//! works — the graph from the rmw_zenoh liveliness tokens, rates and sequence gaps from the
//! samples' attachments, and known message types decoded.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use coax_msgs::{RosMessage, decode};
use coax_wire::diag::GapCounter;
use coax_wire::liveliness::{EntityKind, GraphEntity, parse_entity_token};
use coax_wire::{CommonArgs, Node, Qos};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// `coax topic` subcommands.
#[derive(Debug, Subcommand)]
pub enum TopicCommand {
    /// Topics on the graph with their types and publisher/subscriber counts.
    List(GraphArgs),
    /// One topic's type, publishers and subscribers (node, QoS).
    Info(TopicArgs),
    /// Message rate, bandwidth and sequence gaps of a topic.
    Hz(HzArgs),
    /// Print a topic's messages (large arrays summarized).
    Echo(EchoArgs),
}

/// Arguments of `list`.
#[derive(Debug, Args)]
pub struct GraphArgs {
    /// How long to wait for the graph's answers, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub wait_s: f64,
    #[command(flatten)]
    /// zenoh arguments
    pub common: CommonArgs,
}

/// Arguments naming a topic.
#[derive(Debug, Args)]
pub struct TopicArgs {
    /// Topic name, e.g. /coax/points.
    pub topic: String,
    /// How long to wait for the graph's answers, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub wait_s: f64,
    #[command(flatten)]
    /// zenoh arguments
    pub common: CommonArgs,
}

/// Arguments of `hz`.
#[derive(Debug, Args)]
pub struct HzArgs {
    /// Topic name.
    pub topic: String,
    /// Stop after this many seconds [default: until Ctrl-C].
    #[arg(long = "duration", value_name = "S")]
    pub duration_s: Option<f64>,
    #[command(flatten)]
    /// zenoh arguments
    pub common: CommonArgs,
}

/// Arguments of `echo`.
#[derive(Debug, Args)]
pub struct EchoArgs {
    /// Topic name.
    pub topic: String,
    /// Print one message and exit.
    #[arg(long)]
    pub once: bool,
    #[command(flatten)]
    /// zenoh arguments
    pub common: CommonArgs,
}

/// Run a topic subcommand.
pub fn run(c: TopicCommand) -> Result<()> {
    crate::runtime()?.block_on(async move {
        match c {
            TopicCommand::List(a) => list(a).await,
            TopicCommand::Info(a) => info(a).await,
            TopicCommand::Hz(a) => hz(a).await,
            TopicCommand::Echo(a) => echo(a).await,
        }
    })
}

async fn graph(node: &Node, wait_s: f64) -> Result<Vec<GraphEntity>> {
    // the session needs a moment to hear the other peers' declarations
    tokio::time::sleep(Duration::from_secs_f64(wait_s.clamp(0.05, 30.0))).await;
    let key = format!("{}/{}/**", coax_wire::liveliness::ADMIN_SPACE, node.domain_id());
    let replies = node
        .session()
        .liveliness()
        .get(key.as_str())
        .timeout(Duration::from_secs_f64(wait_s.clamp(0.05, 30.0)))
        .await
        .map_err(|e| anyhow::anyhow!("liveliness query {key}: {e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result()
            && let Some(e) = parse_entity_token(sample.key_expr().as_str())
        {
            out.push(e);
        }
    }
    Ok(out)
}

async fn list(a: GraphArgs) -> Result<()> {
    let node = Node::open("coax_topic", &a.common).await.context("cannot open the zenoh session")?;
    let entities = graph(&node, a.wait_s).await?;
    let mut topics: BTreeMap<(String, String), (usize, usize)> = BTreeMap::new();
    for e in entities.iter().filter(|e| e.node != "coax_topic") {
        let c = topics.entry((e.topic.clone(), e.dds_type.clone())).or_default();
        match e.kind {
            EntityKind::Publisher => c.0 += 1,
            _ => c.1 += 1,
        }
    }
    for ((topic, ty), (p, s)) in &topics {
        println!("{topic} [{}] {p} publisher(s), {s} subscriber(s)", ros_type(ty));
    }
    if topics.is_empty() {
        println!("no topics (is a launch running? connect with --connect tcp/127.0.0.1:7447)");
    }
    node.close().await?;
    Ok(())
}

/// `sensor_msgs::msg::dds_::Image_` → `sensor_msgs/msg/Image`.
fn ros_type(dds: &str) -> String {
    dds.replace("::dds_::", "::").trim_end_matches('_').replace("::", "/")
}

async fn info(a: TopicArgs) -> Result<()> {
    let node = Node::open("coax_topic", &a.common).await.context("cannot open the zenoh session")?;
    let fqn = node.resolve_topic(&a.topic)?;
    let entities: Vec<GraphEntity> =
        graph(&node, a.wait_s).await?.into_iter().filter(|e| e.topic == fqn).collect();
    if entities.is_empty() {
        bail!("no publisher or subscriber of {fqn} on the graph");
    }
    println!("Topic: {fqn}\nType: {} ({})", ros_type(&entities[0].dds_type), entities[0].type_hash);
    for (kind, label) in [(EntityKind::Publisher, "Publishers"), (EntityKind::Subscription, "Subscribers")] {
        let list: Vec<&GraphEntity> = entities.iter().filter(|e| e.kind == kind).collect();
        println!("{label}: {}", list.len());
        for e in list {
            println!(
                "  {}{} (QoS {})",
                if e.namespace == "/" { "/".to_owned() } else { format!("{}/", e.namespace) },
                e.node,
                e.qos
            );
        }
    }
    node.close().await?;
    Ok(())
}

async fn hz(a: HzArgs) -> Result<()> {
    let node = Node::open("coax_topic", &a.common).await.context("cannot open the zenoh session")?;
    let fqn = node.resolve_topic(&a.topic)?;
    let key = format!("{}/{}/*/*", node.domain_id(), fqn.trim_start_matches('/'));
    let mut sub = node.raw_subscriber(&key, Qos::reliable(1000)).await?;
    let mut signals = coax_wire::StopSignals::install()?;
    let t_end = a.duration_s.map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut gaps = GapCounter::default();
    let (mut n, mut bytes, mut window) = (0u64, 0u64, Instant::now());
    let mut every = tokio::time::interval(Duration::from_secs(1));
    every.tick().await;
    loop {
        tokio::select! {
            _ = signals.recv() => break,
            r = sub.recv() => {
                let Ok(s) = r else { break };
                n += 1;
                bytes += s.payload.len() as u64;
                gaps.observe(s.attachment.source_gid, s.attachment.sequence_number);
            }
            _ = every.tick() => {
                let dt = window.elapsed().as_secs_f64();
                println!(
                    "{fqn}: {:.2} Hz, {:.2} MB/s, {} publisher(s), {} lost in sequence gaps, {} dropped here",
                    n as f64 / dt,
                    bytes as f64 / dt / 1e6,
                    gaps.publishers(),
                    gaps.lost(),
                    sub.counters().dropped()
                );
                (n, bytes, window) = (0, 0, Instant::now());
                if t_end.is_some_and(|t| Instant::now() >= t) {
                    break;
                }
            }
        }
    }
    sub.close().await?;
    node.close().await?;
    Ok(())
}

fn summarize(type_name: &str, payload: &[u8]) -> Result<String> {
    use coax_msgs::coax_msgs::*;
    use coax_msgs::diagnostic_msgs::DiagnosticArray;
    use coax_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2};
    use coax_msgs::tf2_msgs::TFMessage;
    fn full<M: RosMessage + std::fmt::Debug>(p: &[u8]) -> Result<String> {
        Ok(format!("{:#?}", decode::<M>(p)?))
    }
    let img = |i: &Image| {
        format!(
            "header {:?}, {}x{} {} step {}, {} bytes",
            i.header,
            i.width,
            i.height,
            i.encoding,
            i.step,
            i.data.len()
        )
    };
    Ok(match type_name {
        "sensor_msgs/msg/Image" => img(&decode::<Image>(payload)?),
        "sensor_msgs/msg/CompressedImage" => {
            let c = decode::<CompressedImage>(payload)?;
            format!("header {:?}, format {:?}, {} bytes", c.header, c.format, c.data.len())
        }
        "sensor_msgs/msg/PointCloud2" => {
            let c = decode::<PointCloud2>(payload)?;
            let fields: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
            format!(
                "header {:?}, {}x{} points, fields {fields:?}, point_step {}, dense {}",
                c.header, c.width, c.height, c.point_step, c.is_dense
            )
        }
        "coax_msgs/msg/RawFrame" => {
            let f = decode::<RawFrame>(payload)?;
            format!(
                "header {:?}, sequence {}, sub-range {}, lens {:.4} D settled {}, pattern {} shift {}, exposure {} µs, {} {}-bit, image {}",
                f.header,
                f.sequence,
                f.subrange,
                f.lens_power_dpt,
                f.lens_settled,
                f.pattern_id,
                f.pattern_shift,
                f.exposure_us,
                f.mosaic,
                f.bit_depth,
                img(&f.image)
            )
        }
        "coax_msgs/msg/SubrangeDepth" => {
            let d = decode::<SubrangeDepth>(payload)?;
            format!(
                "header {:?}, sub-range {} ({:.3} D), frames {}–{} ({} shots), {:.3}–{:.3} m, {} valid / {} signal pixels, {}x{} cells of {} px",
                d.header,
                d.subrange,
                d.lens_power_dpt,
                d.first_sequence,
                d.last_sequence,
                d.shot_count,
                d.min_depth_m,
                d.max_depth_m,
                d.valid_pixels,
                d.signal_pixels,
                d.cols(),
                d.rows(),
                d.cell_px
            )
        }
        "coax_msgs/msg/LensState" => full::<LensState>(payload)?,
        "coax_msgs/msg/LensCommand" => full::<LensCommand>(payload)?,
        "coax_msgs/msg/PatternState" => full::<PatternState>(payload)?,
        "coax_msgs/msg/SubrangeSchedule" => full::<SubrangeSchedule>(payload)?,
        "coax_msgs/msg/CalibrationTarget" => full::<CalibrationTarget>(payload)?,
        "sensor_msgs/msg/CameraInfo" => full::<CameraInfo>(payload)?,
        "diagnostic_msgs/msg/DiagnosticArray" => full::<DiagnosticArray>(payload)?,
        "tf2_msgs/msg/TFMessage" => full::<TFMessage>(payload)?,
        other => format!("{} bytes of {other} (a type coax does not decode)", payload.len()),
    })
}

async fn echo(a: EchoArgs) -> Result<()> {
    let node = Node::open("coax_topic", &a.common).await.context("cannot open the zenoh session")?;
    let fqn = node.resolve_topic(&a.topic)?;
    let key = format!("{}/{}/*/*", node.domain_id(), fqn.trim_start_matches('/'));
    let mut sub = node.raw_subscriber(&key, Qos::reliable(10)).await?;
    let mut signals = coax_wire::StopSignals::install()?;
    loop {
        tokio::select! {
            _ = signals.recv() => break,
            r = sub.recv() => {
                let Ok(s) = r else { break };
                let text = summarize(&s.key.topic_type.ros_name, &s.payload)
                    .unwrap_or_else(|e| format!("undecodable {}: {e}", s.key.topic_type.ros_name));
                println!("--- {} #{}\n{text}", s.key.topic, s.attachment.sequence_number);
                if a.once {
                    break;
                }
            }
        }
    }
    sub.close().await?;
    node.close().await?;
    Ok(())
}
