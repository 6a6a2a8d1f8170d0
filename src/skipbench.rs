//! The benchmark behind `coax bench skip`: what skipping what a scene does not need buys, each
//! skip on against off. Sub-range scheduling on a near-only, a far-only and a full-range scene
//! (merged depth rate, valid fraction and error against the simulator's truth), and the
//! consumer-driven skip (the merger's CPU with and without a subscriber on the cloud). Every
//! run is a sim launch (each node its own process) measured from this process.

use anyhow::{Context, Result, bail};
use coax_msgs::sensor_msgs::{Image, PointCloud2};
use coax_msgs::topics;
use coax_wire::{CommonArgs, Node, Qos};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One measured run.
#[derive(Debug, Clone, PartialEq)]
pub struct SkipRow {
    /// scene name
    pub scene: String,
    /// sub-range scheduling on
    pub schedule: bool,
    /// a subscriber on `/coax/points`
    pub points_subscribed: bool,
    /// merged depth images per second
    pub depth_hz: f64,
    /// valid fraction of the surface (truth in 0.3–2.2 m), mean over images
    pub valid: f64,
    /// median |z − truth| / truth over valid pixels, mean over images
    pub median_rel_error: f64,
    /// the merger's CPU, % of one core
    pub merger_cpu_pct: f64,
}

/// What the runs share.
#[derive(Debug, Clone)]
pub struct SkipConfig {
    /// this executable
    pub coax_exe: PathBuf,
    /// zenoh endpoint of the launches
    pub endpoint: String,
    /// measured seconds per run (after the first depth image and a warm-up)
    pub seconds: f64,
    /// warm-up after the first depth image, s
    pub warmup_s: f64,
    /// launch files, scenes, logs, skip.md
    pub out: PathBuf,
}

/// The scenes: their TOML (a plane inside one sub-range, or the five objects over all three).
fn scenes(out: &Path) -> Result<Vec<(String, PathBuf)>> {
    let plane = |name: &str, z_m: f64| -> Result<(String, PathBuf)> {
        let p = out.join(format!("{name}.toml"));
        std::fs::write(
            &p,
            format!(
                "# written by `coax bench skip`\nname = \"{name}\"\n\n[[objects]]\nkind = \"plane\"\n\
                 position_m = [0.0, 0.0, {z_m}]\n[objects.material]\nnir_albedo = 0.8\nrgb_albedo = [0.7, 0.7, 0.7]\n"
            ),
        )
        .with_context(|| format!("cannot write {}", p.display()))?;
        Ok((name.to_owned(), p))
    };
    Ok(vec![
        plane("near_only_0.4m", 0.4)?,
        plane("far_only_1.5m", 1.5)?,
        ("full_range_five_objects".to_owned(), PathBuf::from("config/scenes/five_objects.toml")),
    ])
}

fn launch_file(cfg: &SkipConfig, scene: &Path, schedule: bool) -> String {
    format!(
        r#"# written by `coax bench skip`
[launch]
name = "bench_skip"
endpoint = "{endpoint}"
respawn = false

[prepare]
sim_calibration = {{ sensor = "config/sensor.toml", out = "out" }}

[[node]]
name = "lens_controller"
params_file = "config/lens_controller.toml"

[[node]]
name = "pattern_projector"
params_file = "config/pattern_projector.toml"
params = ["frame_rate_hz=15"]

[[node]]
name = "camera_grabber"
params_file = "config/camera_grabber.toml"
params = ["scene={scene}"]

[[node]]
name = "depth_estimator"
params_file = "config/depth_estimator.toml"

[[node]]
name = "subrange_merger"
params_file = "config/subrange_merger.toml"
params = ["schedule.enabled={schedule}"]
"#,
        endpoint = cfg.endpoint,
        scene = scene.display(),
    )
}

async fn measure(
    cfg: &SkipConfig,
    truth: &[f32],
    points: bool,
    launch_pid: u32,
) -> Result<(f64, f64, f64, f64)> {
    let args = CommonArgs { connect: vec![cfg.endpoint.clone()], ..CommonArgs::default() };
    let node = Node::open("coax_bench_skip", &args).await.context("cannot open the zenoh session")?;
    let mut depth = node.subscriber::<Image>(topics::DEPTH_IMAGE, Qos::reliable(4)).await?;
    let mut cloud = if points {
        Some(node.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(2)).await?)
    } else {
        None
    };
    tokio::time::timeout(Duration::from_secs(180), depth.recv())
        .await
        .context("no depth image within 180 s of the launch")??;
    let warm = Instant::now() + Duration::from_secs_f64(cfg.warmup_s);
    while Instant::now() < warm {
        tokio::select! {
            r = depth.recv() => { r?; }
            r = async { match &mut cloud { Some(c) => c.recv().await.map(|_| ()), None => std::future::pending().await } } => { r?; }
        }
    }
    let ticks0 = crate::livebench::tree_ticks(launch_pid);
    let t0 = Instant::now();
    let window = Duration::from_secs_f64(cfg.seconds);
    let (mut n, mut valid_sum, mut err_sum) = (0usize, 0.0, 0.0);
    while t0.elapsed() < window {
        let left = window.saturating_sub(t0.elapsed());
        tokio::select! {
            r = tokio::time::timeout(left, depth.recv()) => {
                let Ok(r) = r else { break };
                let img = r?.msg;
                let z = coax_msgs::image::float32_values(&img)?;
                if z.len() != truth.len() {
                    bail!("depth image of {} pixels, truth of {}", z.len(), truth.len());
                }
                let (mut surface, mut rel) = (0usize, Vec::new());
                for (&d, &t) in z.iter().zip(truth) {
                    if !(0.3..=2.2).contains(&t) {
                        continue;
                    }
                    surface += 1;
                    if d.is_finite() {
                        rel.push((f64::from(d) - f64::from(t)).abs() / f64::from(t));
                    }
                }
                valid_sum += rel.len() as f64 / surface.max(1) as f64;
                if !rel.is_empty() {
                    rel.sort_by(f64::total_cmp);
                    err_sum += rel[rel.len() / 2];
                }
                n += 1;
            }
            r = async { match &mut cloud { Some(c) => c.recv().await.map(|_| ()), None => std::future::pending().await } } => { r?; }
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    let cpu = crate::livebench::cpu_between(&ticks0, &crate::livebench::tree_ticks(launch_pid), wall);
    let merger = cpu.iter().find(|c| c.name == "subrange_merger").map_or(f64::NAN, |c| c.cpu_pct);
    depth.close().await?;
    if let Some(c) = cloud {
        c.close().await?;
    }
    node.close().await?;
    let k = n.max(1) as f64;
    Ok((n as f64 / wall, valid_sum / k, err_sum / k, merger))
}

/// Every run: scenes × schedule on/off, and on the full-range scene the cloud subscribed.
pub fn run(rt: &tokio::runtime::Runtime, cfg: &SkipConfig) -> Result<Vec<SkipRow>> {
    std::fs::create_dir_all(&cfg.out).with_context(|| format!("cannot create {}", cfg.out.display()))?;
    let sensor = coax_sim::SensorConfig::from_toml_file("config/sensor.toml")?;
    let mut rows = Vec::new();
    for (name, scene_path) in scenes(&cfg.out)? {
        let scene = coax_sim::Scene::from_toml_file(&scene_path)?;
        let truth = coax_sim::Simulator::new(sensor.clone(), scene, 0)?.truth_depth_m(0.0).to_vec();
        let mut runs = vec![(true, false), (false, false)];
        if name.starts_with("full_range") {
            runs.push((true, true));
        }
        for (schedule, points) in runs {
            let tag = format!("{name}-schedule_{schedule}-points_{points}");
            eprintln!("coax bench skip: {tag} …");
            let file = cfg.out.join(format!("launch-{tag}.toml"));
            std::fs::write(&file, launch_file(cfg, &scene_path, schedule))
                .with_context(|| format!("cannot write {}", file.display()))?;
            let log_path = cfg.out.join(format!("launch-{tag}.log"));
            let log = std::fs::File::create(&log_path)?;
            let mut child = Command::new(&cfg.coax_exe)
                .arg("launch")
                .arg(&file)
                .args(["--quiet", "--out"])
                .arg(cfg.out.join(format!("out-{tag}")))
                .stdout(Stdio::from(log.try_clone()?))
                .stderr(Stdio::from(log))
                .spawn()
                .with_context(|| format!("cannot start {}", cfg.coax_exe.display()))?;
            let measured = rt.block_on(measure(cfg, &truth, points, child.id()));
            crate::livebench::kill_tree(&mut child);
            let (depth_hz, valid, median_rel_error, merger_cpu_pct) =
                measured.with_context(|| format!("{tag} (log: {})", log_path.display()))?;
            rows.push(SkipRow {
                scene: name.clone(),
                schedule,
                points_subscribed: points,
                depth_hz,
                valid,
                median_rel_error,
                merger_cpu_pct,
            });
        }
    }
    Ok(rows)
}

/// The Markdown table.
pub fn table(cfg: &SkipConfig, rows: &[SkipRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# coax bench skip\n\nsim launch (15 frame slots/s), {:.0} s measured after {:.0} s warm-up per run; \
         valid = share of the surface (truth 0.3–2.2 m) with depth; error = median |z − truth| / truth\n",
        cfg.seconds, cfg.warmup_s
    );
    let _ = writeln!(
        s,
        "| scene | scheduling | /coax/points subscribed | depth images/s | valid % | median error % | merger CPU % |\n|---|---|---|---|---|---|---|"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2} | {:.1} | {:.3} | {:.0} |",
            r.scene,
            if r.schedule { "on" } else { "off" },
            if r.points_subscribed { "yes" } else { "no" },
            r.depth_hz,
            100.0 * r.valid,
            100.0 * r.median_rel_error,
            r.merger_cpu_pct
        );
    }
    s
}
