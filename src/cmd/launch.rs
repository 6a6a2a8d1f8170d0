//! `coax launch FILE` and `coax node NAME`: the command-line side of `crate::launch`.

use crate::launch::LaunchFile;
use crate::launch::monitor::{watch, write_outputs};
use crate::launch::shm::{PoolSize, SHM_DIR, auto_pool_mib, fit_pools, free_mib, parse_pool, pool_advice};
use crate::launch::supervisor::{NodeRun, run_in_process, run_processes};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use coax_wire::{Node, Shutdown};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

/// `coax launch`.
#[derive(Debug, Args)]
pub struct LaunchArgs {
    /// Launch file (TOML), e.g. launch/sim.toml.
    #[arg(value_name = "FILE.toml", default_value = "launch/sim.toml")]
    pub file: PathBuf,
    /// All nodes in this process on one zenoh session (for embedded use) instead of one
    /// process each.
    #[arg(long)]
    pub in_process: bool,
    /// Stop after this many seconds [default: run until SIGINT/SIGTERM].
    #[arg(long = "duration", value_name = "S")]
    pub duration_s: Option<f64>,
    /// Where the depth PNG, RGB PNG and cloud PLY go at the end.
    #[arg(long, default_value = "out")]
    pub out: PathBuf,
    /// No status line.
    #[arg(long)]
    pub quiet: bool,
    /// Listen on this zenoh endpoint instead of the launch file's.
    #[arg(long, value_name = "ENDPOINT")]
    pub endpoint: Option<String>,
    /// Shared-memory pool of each node process in MiB instead of the launch file's
    /// `shm_pool_mib` (0 = off: large messages go over TCP loopback), or `auto`: sized from the
    /// sensor config's streams (a multi-shot set of raw frames and the next, or three clouds).
    #[arg(long, value_name = "MIB|auto", value_parser = parse_pool)]
    pub shm_pool_mib: Option<PoolSize>,
    /// Run the foxglove_bridge (Foxglove WebSocket + viewer page) even if the launch file
    /// does not list it (it takes config/foxglove_bridge.toml).
    #[arg(long, conflicts_with = "no_foxglove")]
    pub foxglove: bool,
    /// Leave the foxglove_bridge out even if the launch file lists it.
    #[arg(long)]
    pub no_foxglove: bool,
    /// TCP port of the foxglove_bridge's page and WebSocket instead of its params file's
    /// (0 = any free port; the log names the URL).
    #[arg(long, value_name = "PORT")]
    pub viewer_port: Option<u16>,
    /// The secure profile: mutual TLS on every link and zenoh access control, with the
    /// certificates of DIR (`coax certs init DIR`). The endpoint becomes tls/ (loopback) and
    /// shared memory stays off.
    #[arg(long, value_name = "DIR")]
    pub secure: Option<PathBuf>,
}

/// The launch file's settings under `--secure DIR`: every certificate and config present, the
/// endpoint on `tls/` (a launch file's `tcp/` endpoint is taken over as `tls/` on the same address
/// and port), no shared memory (outside TLS and the ACL).
fn secure_launch(f: &mut LaunchFile, dir: &std::path::Path, endpoint_flag: bool) -> Result<PathBuf> {
    let hub = crate::secure::require(dir, crate::secure::CLI)?;
    for n in &f.nodes {
        crate::secure::require(dir, &n.name)?;
    }
    if !endpoint_flag && let Some(rest) = f.launch.endpoint.strip_prefix("tcp/") {
        f.launch.endpoint = format!("tls/{rest}");
    }
    if !f.launch.endpoint.starts_with("tls/") {
        anyhow::bail!(
            "--secure: the endpoint {} must be a tls/ endpoint, e.g. tls/127.0.0.1:7447",
            f.launch.endpoint
        );
    }
    crate::secure::check_endpoint_named(dir, &f.launch.endpoint)?;
    if f.launch.pool_mib() > 0 {
        anyhow::bail!(
            "--secure: shared memory ({} MiB) bypasses TLS and the access control; leave it at 0",
            f.launch.pool_mib()
        );
    }
    let dir = std::fs::canonicalize(dir).with_context(|| format!("cannot resolve {}", dir.display()))?;
    f.launch.secure_dir = Some(dir);
    Ok(hub)
}

/// The hub's session config: a router on `endpoint`, plain or with the secure profile's `coax`
/// certificate and access control.
fn hub_config(endpoint: &str, secure: Option<&std::path::Path>) -> Result<zenoh::Config> {
    let Some(path) = secure else {
        return Ok(coax_wire::args::hub_config(endpoint)?);
    };
    let mut cfg = zenoh::Config::from_file(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let listen = serde_json::Value::from(vec![endpoint.to_owned()]).to_string();
    for (key, value) in
        [("mode", "\"router\"".to_owned()), ("listen/endpoints", listen), ("connect/endpoints", "[]".into())]
    {
        cfg.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("{}: {key} = {value}: {e}", path.display()))?;
    }
    Ok(cfg)
}

/// Run a launch.
pub fn launch(a: LaunchArgs) -> Result<()> {
    let mut f = LaunchFile::load(&a.file)?;
    if let Some(e) = &a.endpoint {
        f.launch.endpoint = e.clone();
    }
    let pool_from_file = a.shm_pool_mib.is_none();
    match a.shm_pool_mib.unwrap_or(f.launch.shm_pool_mib) {
        PoolSize::Mib(mib) => f.launch.shm_pool_mib = PoolSize::Mib(mib),
        PoolSize::Auto => {
            let path = f
                .prepare
                .sim_calibration
                .as_ref()
                .map_or_else(|| std::path::PathBuf::from("config/sensor.toml"), |c| c.sensor.clone());
            let sensor = coax_sim::SensorConfig::from_toml_file(&path)
                .with_context(|| format!("--shm-pool-mib auto sizes the pool from {}", path.display()))?;
            let (mib, why) = auto_pool_mib(&sensor);
            if a.secure.is_some() && pool_from_file {
                // the launch file's default; an explicit --shm-pool-mib with --secure is refused below
                eprintln!(
                    "coax: launch: shared memory off: it would bypass TLS and the access control of --secure"
                );
                f.launch.shm_pool_mib = PoolSize::Mib(0);
            } else {
                eprintln!("coax: launch: shared memory: {why}");
                f.launch.shm_pool_mib = PoolSize::Mib(mib);
            }
        }
    }
    crate::launch::file::choose_bridge(&mut f, a.foxglove, a.no_foxglove, a.viewer_port)?;
    let secure_hub = match &a.secure {
        Some(dir) => Some(secure_launch(&mut f, dir, a.endpoint.is_some())?),
        None => None,
    };
    let pool_mib = f.launch.pool_mib();
    if pool_mib > 16 * 1024 {
        anyhow::bail!("--shm-pool-mib {pool_mib}: expected 0 (off) to 16384 MiB");
    }
    if !a.in_process {
        let (fitted, why) = fit_pools(pool_mib, f.nodes.len(), free_mib(std::path::Path::new(SHM_DIR)));
        if let Some(why) = why {
            eprintln!("coax: launch: WARNING: {why}");
        }
        f.launch.shm_pool_mib = PoolSize::Mib(fitted);
    }
    if let Some(d) = a.duration_s
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration {d}: expected a positive number of seconds");
    }
    if let Some(c) = &f.prepare.sim_calibration {
        let sensor = coax_sim::SensorConfig::from_toml_file(&c.sensor)?;
        if let Some(advice) = pool_advice(f.launch.pool_mib(), &sensor.sensor) {
            eprintln!("coax: launch: {advice}");
        }
        crate::simcal::sim_calibration(None, &c.sensor, &sensor, &c.out, c.seed)?;
    }
    let truth = match (&f.status.truth_sensor, &f.status.truth_scene) {
        (Some(sensor), Some(scene)) => {
            let sensor = coax_sim::SensorConfig::from_toml_file(sensor)?;
            let scene = coax_sim::Scene::from_toml_file(scene)?;
            if scene.is_static() {
                let mut sim = coax_sim::Simulator::new(sensor, scene, 0)?;
                Some(sim.truth_depth_m(0.0))
            } else {
                None
            }
        }
        _ => None,
    };
    crate::runtime()?.block_on(async move {
        let (trigger, stop) = Shutdown::pair();
        let mut signals = coax_wire::StopSignals::install().context("cannot handle SIGINT/SIGTERM")?;
        let hub = hub_config(&f.launch.endpoint, secure_hub.as_deref())?;
        let session_node = Node::open_with_config(&format!("{}_launch", f.launch.name), "/", f.launch.domain_id, hub)
            .await
            .with_context(|| format!("cannot listen on {} (another launch running?)", f.launch.endpoint))?;
        let table = Arc::new(Mutex::new(
            f.nodes
                .iter()
                .map(|n| NodeRun { name: n.name.clone(), pid: None, state: "starting", respawns: 0, last_exit: None })
                .collect::<Vec<_>>(),
        ));
        println!(
            "[launch] {}: {} nodes ({}) on zenoh {} (domain {}{}); SIGINT/SIGTERM stops",
            a.file.display(),
            f.nodes.len(),
            if a.in_process { "in this process" } else { "one process each" },
            f.launch.endpoint,
            f.launch.domain_id,
            match &f.launch.secure_dir {
                Some(d) => format!(", secure: mutual TLS + access control, certificates {}", d.display()),
                None => String::new(),
            }
        );
        let monitor_node = Node::on_session("launch_monitor", "/", f.launch.domain_id, session_node.session().clone()).await?;
        let monitor = tokio::spawn(watch(monitor_node, table.clone(), truth, a.quiet, stop.clone()));
        let nodes = {
            let f = f.clone();
            let table = table.clone();
            let stop = stop.clone();
            let session = session_node.session().clone();
            let in_process = a.in_process;
            tokio::spawn(async move {
                if in_process { run_in_process(&f, session, table, stop).await } else { run_processes(&f, table, stop).await }
            })
        };
        let why = tokio::select! {
            s = signals.recv() => s.to_string(),
            _ = async { match a.duration_s { Some(d) => tokio::time::sleep(std::time::Duration::from_secs_f64(d)).await, None => std::future::pending().await } } => "--duration reached".to_string(),
        };
        println!("[launch] {why}: stopping the nodes");
        trigger.trigger();
        let exits = nodes.await.context("launcher task")??;
        let seen = monitor.await.context("monitor task")??;
        session_node.close().await?;
        for (name, how) in &exits {
            println!("[launch] {name}: {how}");
        }
        let written = write_outputs(&seen, &a.out)?;
        let acc = seen.accuracy.last().map_or_else(String::new, |x| {
            format!("; last depth image {:.1} % valid, median error {:.2} %, wrong > 5 %: {:.2} %", x.valid * 100.0, x.median_rel * 100.0, x.wrong5 * 100.0)
        });
        println!(
            "[launch] {} clouds, {} depth images received; exposure → cloud p50 {:.1} ms, p99 {:.1} ms{acc}",
            seen.clouds,
            seen.depths,
            seen.latency.quantile_ms(0.5),
            seen.latency.quantile_ms(0.99)
        );
        for p in written {
            println!("[launch] wrote {}", p.display());
        }
        let failed: Vec<&String> = exits.iter().filter(|(_, how)| how != "exit 0").map(|(n, _)| n).collect();
        if !failed.is_empty() {
            anyhow::bail!("nodes that did not stop cleanly: {failed:?}");
        }
        Ok(())
    })
}

/// `coax node NAME …`: one node as this process (what `coax launch` starts).
#[derive(Debug, Subcommand)]
pub enum NodeCommand {
    /// The lens controller.
    #[command(name = "lens_controller")]
    LensController(coax_lens_controller::run::Args),
    /// The pattern projector (the timing master).
    #[command(name = "pattern_projector")]
    PatternProjector(coax_pattern_projector::run::Args),
    /// The camera grabber.
    #[command(name = "camera_grabber")]
    CameraGrabber(coax_camera_grabber::run::Args),
    /// The depth estimator.
    #[command(name = "depth_estimator")]
    DepthEstimator(coax_depth_estimator::run::Args),
    /// The sub-range merger.
    #[command(name = "subrange_merger")]
    SubrangeMerger(coax_subrange_merger::run::Args),
    /// The bag recorder (as `coax bag record`).
    #[command(name = "bag_recorder")]
    BagRecorder(coax_bag_recorder::run::RecordArgs),
    /// The bag player (as `coax bag play`).
    #[command(name = "bag_player")]
    BagPlayer(coax_bag_player::run::PlayArgs),
    /// The Foxglove WebSocket bridge and viewer page.
    #[command(name = "foxglove_bridge")]
    FoxgloveBridge(coax_foxglove_bridge::run::Args),
}

/// Run one node.
pub fn node(c: NodeCommand) -> Result<()> {
    let rt = crate::runtime()?;
    match c {
        NodeCommand::LensController(a) => rt.block_on(coax_lens_controller::run::main(a)),
        NodeCommand::PatternProjector(a) => rt.block_on(coax_pattern_projector::run::main(a)),
        NodeCommand::CameraGrabber(a) => rt.block_on(coax_camera_grabber::run::main(a)),
        NodeCommand::DepthEstimator(a) => rt.block_on(coax_depth_estimator::run::main(a)),
        NodeCommand::SubrangeMerger(a) => rt.block_on(coax_subrange_merger::run::main(a)),
        NodeCommand::BagRecorder(a) => rt.block_on(coax_bag_recorder::run::record(a)),
        NodeCommand::BagPlayer(a) => rt.block_on(coax_bag_player::run::play(a)),
        NodeCommand::FoxgloveBridge(a) => rt.block_on(coax_foxglove_bridge::run::main(a)),
    }
}
