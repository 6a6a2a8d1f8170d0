//! The live sensor as its users run it: `coax launch` of the simulated sensor with a robot
//! consumer (Rust, coax_wire) and an AR-headset consumer (Python eclipse-zenoh + rosbags, no
//! Coax code) checking clouds against the simulator's truth, a node killed with SIGKILL and
//! respawned, a clean SIGINT stop; and `launch/replay.toml`'s shape (a bag feeding the estimator
//! and merger, recorded by the bag_recorder node) reproducing `coax depth` bit for bit.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use coax_msgs::sensor_msgs::{Image, PointCloud2};
use coax_msgs::topics;
use coax_wire::{CommonArgs, Node, Qos};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod support;
use support::{Launch, TwoHosts, calibration, coax, python, whole_machine, ws};

fn cloud_z_against_truth(cloud: &PointCloud2, truth: &[f32]) -> (usize, f64) {
    assert_eq!((cloud.width, cloud.height, cloud.point_step), (1024, 544, 16));
    let names: Vec<&str> = cloud.fields.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["x", "y", "z", "rgb"]);
    let mut rel = Vec::new();
    for (p, t) in cloud.data.chunks_exact(16).zip(truth) {
        let z = f32::from_le_bytes([p[8], p[9], p[10], p[11]]);
        if z.is_finite() && t.is_finite() {
            rel.push(f64::from(((z - t) / t).abs()));
        }
    }
    rel.sort_by(f64::total_cmp);
    let n = rel.len();
    (n, rel.get(n / 2).copied().unwrap_or(f64::NAN))
}

/// The thin-link streams of a running sim launch, decoded by an independent Python consumer
/// (eclipse-zenoh, rosbags, Pillow) and compared with the uncompressed products of the same stamp.
#[test]
fn sim_launch_serves_compressed_and_decimated_streams() {
    let _machine = whole_machine();
    calibration();
    let endpoint = "tcp/127.0.0.1:7483";
    let out = tempfile::tempdir().unwrap();
    let launch = Launch::start(&[
        "launch/sim.toml",
        "--endpoint",
        endpoint,
        "--quiet",
        "--no-foxglove",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(launch.wait_for("[launch] launch/sim.toml", Duration::from_secs(60)), "{}", launch.text());
    let check = Command::new(python())
        .args([ws().join("tests/python/zenoh_streams_check.py").to_str().unwrap(), "--connect", endpoint])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success() && stdout.contains("all checks passed"),
        "{stdout}\n{}\n{}",
        String::from_utf8_lossy(&check.stderr),
        launch.text()
    );
    println!("{stdout}");
}

#[test]
fn sim_launch_serves_robot_and_headset_consumers_survives_sigkill_and_stops_on_sigint() {
    let _machine = whole_machine();
    calibration();
    let endpoint = "tcp/127.0.0.1:7481";
    let out = tempfile::tempdir().unwrap();
    let launch = Launch::start(&[
        "launch/sim.toml",
        "--endpoint",
        endpoint,
        "--viewer-port",
        "0",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(launch.wait_for("[launch] launch/sim.toml", Duration::from_secs(60)), "{}", launch.text());

    // AR headset: Python, no Coax code
    let headset = Command::new(python())
        .args([
            ws().join("tests/python/zenoh_headset_sub.py").to_str().unwrap(),
            "--connect",
            endpoint,
            "--clouds",
            "2",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();

    // robot: a Rust subscriber in another process than the sensor nodes
    let truth = {
        let sensor = coax_sim::SensorConfig::from_toml_file(ws().join("config/sensor.toml")).unwrap();
        let scene = coax_sim::Scene::from_toml_file(ws().join("config/scenes/five_objects.toml")).unwrap();
        coax_sim::Simulator::new(sensor, scene, 0).unwrap().truth_depth_m(0.0).to_vec()
    };
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    // the robot takes clouds until one merges every sub-range (the first cycle after a start may
    // hold only the sub-ranges visited since), up to `clouds`
    let robot = |wait: Duration, clouds: usize| {
        rt.block_on(async {
            let args = CommonArgs { connect: vec![endpoint.to_owned()], ..CommonArgs::default() };
            let node = Node::open("robot", &args).await.unwrap();
            let mut points = node.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(2)).await.unwrap();
            let mut color = node.subscriber::<Image>(topics::CAMERA_COLOR, Qos::reliable(2)).await.unwrap();
            let img = tokio::time::timeout(wait, color.recv()).await.expect("no RGB in time").unwrap();
            let mut best = (0, f64::NAN);
            for _ in 0..clouds {
                let cloud =
                    tokio::time::timeout(wait, points.recv()).await.expect("no cloud in time").unwrap();
                let c = cloud_z_against_truth(&cloud.msg, &truth);
                if c.0 > best.0 {
                    best = c;
                }
                if best.0 > 350_000 {
                    break;
                }
            }
            node.close().await.unwrap();
            (best, img.msg)
        })
    };
    let ((n, median), img) = robot(Duration::from_secs(120), 12);
    // a full cycle gives depth on most of the 557 k pixels (the first cycles after a start, or
    // one that skipped a sub-range, fewer); depth within 1 % of the truth
    assert!(n > 200_000, "at best {n} points with depth");
    assert!(median < 0.01, "median |z − truth| / truth = {median}");
    assert_eq!((img.encoding.as_str(), img.width, img.height), ("rgb8", 1024, 544));

    // `coax topic` sees the graph and the rates, as `ros2 topic` would
    let list = coax().args(["topic", "list", "--connect", endpoint]).output().unwrap();
    let list = String::from_utf8_lossy(&list.stdout).to_string();
    assert!(list.contains("/coax/points [sensor_msgs/msg/PointCloud2] 1 publisher(s)"), "{list}");
    assert!(list.contains("/coax/camera/raw [coax_msgs/msg/RawFrame] 1 publisher(s)"), "{list}");
    let hz = coax()
        .args(["topic", "hz", "/coax/projector/state", "--duration", "3", "--connect", endpoint])
        .output()
        .unwrap();
    let hz = String::from_utf8_lossy(&hz.stdout).to_string();
    assert!(
        hz.contains("/coax/projector/state:") && hz.contains("publisher(s), 0 lost in sequence gaps"),
        "{hz}"
    );

    // SIGKILL the estimator: respawned, consumers see a gap, not a crash
    let pgrep = Command::new("pgrep")
        .args(["-f", &format!("node depth_estimator --connect {endpoint}")])
        .output()
        .unwrap();
    let pid =
        String::from_utf8_lossy(&pgrep.stdout).lines().next().map(str::to_owned).expect("estimator pid");
    assert!(Command::new("kill").args(["-KILL", &pid]).status().unwrap().success());
    assert!(
        launch.wait_for("depth_estimator exited (signal 9); respawning", Duration::from_secs(10)),
        "{}",
        launch.text()
    );
    let ((n, median), _) = robot(Duration::from_secs(120), 12);
    assert!(n > 200_000 && median < 0.01, "after the respawn: {n} points, median error {median}");

    let headset = headset.wait_with_output().unwrap();
    let report: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&headset.stdout).lines().last().unwrap()).unwrap();
    assert!(headset.status.success(), "{report}");
    let c = &report["cloud"];
    assert_eq!(
        (c["width"].as_u64(), c["height"].as_u64(), c["frame_id"].as_str()),
        (Some(1024), Some(544), Some("coax_optical_frame"))
    );
    // five objects between 0.4 and 2.0 m
    assert!(c["z_q05"].as_f64().unwrap() > 0.35 && c["z_q95"].as_f64().unwrap() < 2.1, "{report}");
    assert!(report["images"].as_u64().unwrap() >= 1, "{report}");

    let mut launch = launch;
    launch.signal("-INT");
    let (code, text) = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "{text}");
    for node in
        ["lens_controller", "pattern_projector", "camera_grabber", "depth_estimator", "subrange_merger"]
    {
        assert!(text.contains(&format!("[launch] {node}: exit 0")), "{node} did not stop cleanly:\n{text}");
    }
    for f in ["depth.png", "rgb.png", "points.ply"] {
        assert!(out.path().join(f).exists(), "{f} missing");
    }
}

/// The live sensor in the tools people look with: an independent Foxglove WebSocket client
/// (Python `websockets`, written from the protocol spec) decodes a PointCloud2, a depth Image,
/// `/tf_static` and CameraInfo with the schemas the bridge advertised; headless Chromium loads the
/// viewer page from the same port, draws the cloud with WebGL, and its depth view, read back
/// through an independent Turbo table, shows the simulator's true depth.
#[test]
fn sim_launch_serves_foxglove_clients_and_the_browser_viewer() {
    let _machine = whole_machine();
    calibration();
    let endpoint = "tcp/127.0.0.1:7485";
    let out = tempfile::tempdir().unwrap();
    let launch = Launch::start(&[
        "launch/sim.toml",
        "--endpoint",
        endpoint,
        "--viewer-port",
        "0",
        "--out",
        out.path().to_str().unwrap(),
    ]);
    assert!(launch.wait_for("viewer: http://", Duration::from_secs(90)), "{}", launch.text());
    let text = launch.text();
    let url = text
        .split("viewer: ")
        .nth(1)
        .and_then(|t| t.split_whitespace().next())
        .map(str::to_owned)
        .expect("the bridge logs its URL");
    let ws_url = url.replace("http://", "ws://").trim_end_matches('/').to_owned();

    let check = Command::new(python())
        .args([ws().join("tests/python/foxglove_ws_check.py").to_str().unwrap(), "--url", &ws_url])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success() && stdout.contains("all checks passed"),
        "{stdout}\n{}\n{}",
        String::from_utf8_lossy(&check.stderr),
        launch.text()
    );
    let report: serde_json::Value = serde_json::from_str(stdout.lines().next().unwrap()).unwrap();
    let c = &report["cloud"];
    assert_eq!((c["width"].as_u64(), c["height"].as_u64()), (Some(1024), Some(544)), "{report}");
    // five objects between 0.4 and 2.0 m
    assert!(c["z_q05"].as_f64().unwrap() > 0.35 && c["z_q95"].as_f64().unwrap() < 2.1, "{report}");
    println!("foxglove client: {report}");

    // a second bridge, outside the launch (as on a headset's LAN side), serving HTTPS/WSS with a
    // certificate it made at start: the client checks it is the one whose fingerprint was logged
    let mut tls_bridge = coax()
        .args([
            "node",
            "foxglove_bridge",
            "--connect",
            endpoint,
            "-p",
            "port=0",
            "-p",
            "tls_self_signed=true",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let log = Arc::new(Mutex::new(String::new()));
    for s in [
        Box::new(tls_bridge.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
        Box::new(tls_bridge.stderr.take().unwrap()),
    ] {
        let log = log.clone();
        std::thread::spawn(move || {
            for l in BufReader::new(s).lines().map_while(Result::ok) {
                log.lock().unwrap().push_str(&(l + "\n"));
            }
        });
    }
    let t0 = Instant::now();
    while !log.lock().unwrap().contains("viewer: https://") && t0.elapsed() < Duration::from_secs(30) {
        std::thread::sleep(Duration::from_millis(100));
    }
    let text = log.lock().unwrap().clone();
    let after =
        |what: &str| text.split(what).nth(1).and_then(|t| t.split([' ', ')']).next()).map(str::to_owned);
    let (Some(https), Some(fingerprint)) = (after("viewer: "), after("SHA-256 ")) else {
        let _ = tls_bridge.kill();
        panic!("the TLS bridge did not log its URL and fingerprint:\n{text}");
    };
    let wss = https.replace("https://", "wss://").trim_end_matches('/').to_owned();
    let check = Command::new(python())
        .args([
            ws().join("tests/python/foxglove_ws_check.py").to_str().unwrap(),
            "--url",
            &wss,
            "--tls-fingerprint",
            &fingerprint,
        ])
        .output()
        .unwrap();
    let _ = Command::new("kill").args(["-INT", &tls_bridge.id().to_string()]).status();
    let status = tls_bridge.wait().unwrap();
    let stdout = String::from_utf8_lossy(&check.stdout);
    assert!(
        check.status.success()
            && stdout.contains("all checks passed")
            && stdout.contains("TLS certificate is the one"),
        "{stdout}\n{}\n{}",
        String::from_utf8_lossy(&check.stderr),
        log.lock().unwrap()
    );
    assert!(status.success(), "the TLS bridge did not stop cleanly on SIGINT: {status}");

    let shot = out.path().join("viewer.png");
    let view = Command::new(python())
        .args([
            ws().join("tests/python/viewer_check.py").to_str().unwrap(),
            "--url",
            &url,
            "--screenshot",
            shot.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&view.stdout);
    assert!(view.status.success(), "{stdout}\n{}\n{}", String::from_utf8_lossy(&view.stderr), launch.text());
    let v: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let frames = |k: &str, when: &str| v[when]["frames"][k].as_u64().unwrap();
    for k in ["points", "depth", "rgb", "diagnostics"] {
        assert!(frames(k, "later") > frames(k, "first"), "{k} did not update: {}", v["later"]);
    }
    assert!(v["later"]["errors"].as_array().unwrap().is_empty(), "page errors: {}", v["later"]);
    let nodes = v["later"]["nodes"].to_string();
    for n in ["lens_controller", "camera_grabber", "depth_estimator", "subrange_merger"] {
        assert!(nodes.contains(n), "{n} missing from the node table: {nodes}");
    }
    // the cloud is drawn: in WebGL's buffer and on the screenshot
    assert!(v["gl_drawn_fraction"].as_f64().unwrap() > 0.01, "{}", v["gl_drawn_fraction"]);
    assert!(
        v["screenshot_cloud_drawn_fraction"].as_f64().unwrap() > 0.01,
        "{}",
        v["screenshot_cloud_drawn_fraction"]
    );

    // the depth view shows the truth where the scene has a surface (away from its edges)
    let sensor = coax_sim::SensorConfig::from_toml_file(ws().join("config/sensor.toml")).unwrap();
    let scene = coax_sim::Scene::from_toml_file(ws().join("config/scenes/five_objects.toml")).unwrap();
    let truth = coax_sim::Simulator::new(sensor, scene, 0).unwrap().truth_depth_m(0.0).to_vec();
    let (w, h) = (1024usize, 544usize);
    assert_eq!(
        (v["depth_view"]["width"].as_u64(), v["depth_view"]["height"].as_u64()),
        (Some(1024), Some(544))
    );
    let flat = |u: usize, vv: usize| {
        let z0 = truth[vv * w + u];
        z0.is_finite()
            && (vv.saturating_sub(6)..(vv + 7).min(h)).all(|y| {
                (u.saturating_sub(6)..(u + 7).min(w)).all(|x| (truth[y * w + x] - z0).abs() < 0.02 * z0)
            })
    };
    let (mut shown, mut surface, mut errors, mut grey) = (0usize, 0usize, Vec::new(), 0usize);
    for s in v["samples"].as_array().unwrap() {
        let (u, vv) = (s[0].as_u64().unwrap() as usize, s[1].as_u64().unwrap() as usize);
        if !flat(u, vv) || !(0.3..=2.2).contains(&truth[vv * w + u]) {
            continue;
        }
        surface += 1;
        if let Some(z) = s[2].as_f64() {
            shown += 1;
            errors.push((z - f64::from(truth[vv * w + u])).abs());
        } else if s[2].as_str() == Some("invalid") {
            grey += 1;
        }
    }
    errors.sort_by(f64::total_cmp);
    let q = |p: f64| errors[((errors.len() - 1) as f64 * p) as usize];
    println!(
        "viewer: {shown}/{surface} surface samples shown with depth, |error| median {:.4} m, p90 {:.4} m",
        q(0.5),
        q(0.9)
    );
    // the estimator keeps ≈ 85 % of pixels within ≈ 0.3 % (5 mm at 2 m); one colour step of
    // the bar is 7.5 mm, so a shown depth is off by its error plus up to 3.7 mm of rounding
    assert!(
        surface > 200 && shown as f64 > 0.7 * surface as f64,
        "{shown}/{surface} shown ({grey} grey: no depth; the rest not a colour of the map)\n{}",
        launch.text()
    );
    assert!(q(0.5) < 0.008 && q(0.9) < 0.03, "median {} p90 {}", q(0.5), q(0.9));

    let mut launch = launch;
    launch.signal("-INT");
    let (code, text) = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("[launch] foxglove_bridge: exit 0"), "{text}");
}

fn depth_images(bag: &Path) -> Vec<Vec<u8>> {
    let r = coax_bag::BagReader::open(bag).unwrap();
    let f = coax_bag::MessageFilter { topics: vec![topics::DEPTH_IMAGE.into()], ..Default::default() };
    r.messages(&f).map(|m| m.unwrap().data.to_vec()).collect()
}

#[test]
fn replay_launch_reproduces_coax_depth_bit_for_bit() {
    let _machine = whole_machine();
    let cal = calibration();
    let dir = tempfile::tempdir().unwrap();
    let cap = dir.path().join("cap.mcap");
    let s = coax()
        .args([
            "sim",
            "capture",
            "--scene",
            "config/scenes/stepped.toml",
            "--cycles",
            "2",
            "--epoch-ns",
            "1700000000000000000",
            "-o",
        ])
        .arg(&cap)
        .status()
        .unwrap();
    assert!(s.success());
    let offline = dir.path().join("offline.mcap");
    let s =
        coax().args(["depth", "-i"]).arg(&cap).arg("-c").arg(&cal).arg("-o").arg(&offline).status().unwrap();
    assert!(s.success());
    let live = dir.path().join("live.mcap");
    let file = dir.path().join("replay.toml");
    std::fs::write(
        &file,
        format!(
            r#"[launch]
name = "replay_test"
endpoint = "tcp/127.0.0.1:7482"
respawn = false

[[node]]
name = "bag_recorder"
args = ["-o", "{live}", "/coax/depth/image"]

[[node]]
name = "depth_estimator"
params_file = "config/depth_estimator.toml"
params = ["calibration={cal}"]

[[node]]
name = "subrange_merger"

[[node]]
name = "camera_grabber"
params = ["source=bag", "bag={cap}", "bag_rate=0"]
"#,
            live = live.display(),
            cal = cal.display(),
            cap = cap.display()
        ),
    )
    .unwrap();
    let launch = Launch::start(&[file.to_str().unwrap(), "--quiet", "--out", dir.path().to_str().unwrap()]);
    assert!(launch.wait_for("the source has ended", Duration::from_secs(120)), "{}", launch.text());
    // the last estimate and merge follow the last frame
    let want = depth_images(&offline);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60)
        && !launch.text().contains(&format!("{} depth images received", want.len()))
    {
        std::thread::sleep(Duration::from_millis(500));
        if t0.elapsed() > Duration::from_secs(8) {
            break;
        }
    }
    let mut launch = launch;
    launch.signal("-TERM");
    let (code, text) = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "{text}");
    let got = depth_images(&live);
    assert!(!want.is_empty());
    assert_eq!(
        got.len(),
        want.len(),
        "depth images: replay {} vs coax depth {}\n{text}",
        got.len(),
        want.len()
    );
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(g == w, "depth image {i} differs between the replay launch and coax depth");
    }
}

/// Issue 14, finding 6: Ctrl-C on `coax run` ends the capture early but still finishes its
/// outputs (a bag with its summary, the cloud's PLY) and exits 0.
#[test]
fn coax_run_finishes_its_outputs_on_sigint() {
    let _machine = whole_machine();
    let cal = calibration();
    let dir = tempfile::tempdir().unwrap();
    let mut child = coax()
        .args(["run", "--cycles", "40", "--no-publish", "--calibration"])
        .arg(&cal)
        .arg("--out")
        .arg(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for l in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let mut text = String::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(180) && !text.contains("cycle 0:") {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(200)) {
            text.push_str(&l);
            text.push('\n');
        }
    }
    assert!(text.contains("cycle 0:"), "no cycle within 180 s:\n{text}");
    let s = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(s.success());
    let t0 = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "coax run did not stop within 60 s of SIGINT:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    while let Ok(l) = rx.recv_timeout(Duration::from_secs(2)) {
        text.push_str(&l);
        text.push('\n');
    }
    assert!(status.success(), "{status}:\n{text}");
    assert!(text.contains("SIGINT: stopping after"), "{text}");
    assert!(text.contains("done:"), "{text}");
    // the strict reader needs the summary a finished bag has
    let bag = coax_bag::BagReader::open(dir.path().join("run.mcap")).unwrap();
    assert!(bag.info().message_count > 0);
    assert!(std::fs::metadata(dir.path().join("points.ply")).unwrap().len() > 1000);
}

/// The short soak (issue 14): the live pipeline (looping bag source → estimator → merger, each
/// its own process) at a rate it sustains, for 30 s in intervals of 10 s: no raw frame lost,
/// clouds in every interval, and resident memory that does not grow (the full 10-minute soak is
/// `coax bench live --variants tcp --no-floor --seconds 600 --snapshot-s 30`).
#[test]
fn short_soak_loses_nothing_and_holds_its_memory() {
    let _machine = whole_machine();
    calibration();
    let out = ws().join("target/soak-test");
    let run = coax()
        .args([
            "bench",
            "live",
            "--variants",
            "tcp",
            "--no-floor",
            "--seconds",
            "30",
            "--warmup-s",
            "5",
            "--rate-hz",
            "30",
            "--snapshot-s",
            "10",
            "--endpoint",
            "tcp/127.0.0.1:7487",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("live-single.json")).unwrap()).unwrap();
    let r = &rows[0];
    println!("{}", String::from_utf8_lossy(&run.stdout));
    assert_eq!(r["raw_frames_lost"].as_u64(), Some(0), "{r}");
    let snaps = r["snapshots"].as_array().unwrap();
    assert!(snaps.len() >= 2, "{r}");
    for s in snaps {
        assert!(s["clouds_hz"].as_f64().unwrap() > 0.0, "an interval without clouds: {s}");
        assert_eq!(s["raw_frames_lost"].as_u64(), Some(0), "{s}");
    }
    let rss = |s: &serde_json::Value| s["rss_mib"].as_f64().unwrap();
    let (first, last) = (rss(&snaps[0]), rss(snaps.last().unwrap()));
    assert!(first > 50.0, "the processes' memory was not read: {first} MiB");
    assert!(last <= first * 1.25 + 64.0, "resident memory grew from {first:.0} to {last:.0} MiB");
}

/// Two hosts (issue 12): the sensor's nodes in one network namespace, a headset consumer (Python
/// eclipse-zenoh, no Coax code) in another, joined by a veth pair and a zenoh TCP endpoint on it —
/// what a robot and a headset on a LAN are. Skipped, saying why, where namespaces are not
/// permitted (they need root or CAP_SYS_ADMIN).
#[test]
fn two_hosts_sensor_and_headset_in_separate_network_namespaces() {
    let _machine = whole_machine();
    let Some(hosts) = TwoHosts::new("cx", 0) else { return };
    calibration();
    let out = tempfile::tempdir().unwrap();
    let mut cmd = hosts.on_sensor(Path::new(env!("CARGO_BIN_EXE_coax")));
    cmd.args([
        "launch",
        "launch/sim.toml",
        "--endpoint",
        "tcp/10.231.0.1:7447",
        "--no-foxglove",
        "--quiet",
        "--out",
    ])
    .arg(out.path());
    let launch = Launch::start_command(cmd);
    assert!(launch.wait_for("[launch] launch/sim.toml", Duration::from_secs(60)), "{}", launch.text());
    let headset_run = hosts
        .on_headset(&python())
        .arg(ws().join("tests/python/zenoh_headset_sub.py"))
        .args(["--connect", "tcp/10.231.0.1:7447", "--clouds", "2"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&headset_run.stdout);
    assert!(
        headset_run.status.success(),
        "{stdout}\n{}\n{}",
        String::from_utf8_lossy(&headset_run.stderr),
        launch.text()
    );
    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap()).unwrap();
    let c = &report["cloud"];
    assert_eq!((c["width"].as_u64(), c["height"].as_u64()), (Some(1024), Some(544)), "{report}");
    assert!(c["z_q05"].as_f64().unwrap() > 0.35 && c["z_q95"].as_f64().unwrap() < 2.1, "{report}");
    // the headset's namespace has no route to the sensor's loopback: what it got came over the veth link
    println!("two hosts: headset in {} got {report}", hosts.headset);
    let mut launch = launch;
    launch.signal("-INT");
    let (code, text) = launch.wait(Duration::from_secs(60));
    assert_eq!(code, 0, "{text}");
    drop(hosts);
}

/// The rig's trigger path in simulation (issue 15, hardware.md §4): the projector's edges start
/// the simulated camera's exposures on the camera's own clock and counter, 5 % of the edges are
/// missed, 5 % are followed by a spurious one and 3 % of the frames are lost on the link; the
/// grabber ties frames to the projector's states by time. Depth against the simulator's truth
/// is what says the labels are right (a frame with another shift's or sub-range's label ruins
/// its cycle), and `/diagnostics` must count the faults it was given.
#[test]
fn sim_line_trigger_ties_frames_through_missed_spurious_and_lost_edges() {
    let _machine = whole_machine();
    calibration();
    let dir = tempfile::tempdir().unwrap();
    let endpoint = "tcp/127.0.0.1:7491";
    let file = dir.path().join("line.toml");
    std::fs::write(
        &file,
        format!(
            r#"[launch]
name = "sim_line"
endpoint = "{endpoint}"
respawn = false

[prepare]
sim_calibration = {{ sensor = "config/sensor.toml", out = "out" }}

[status]
truth_sensor = "config/sensor.toml"
truth_scene = "config/scenes/five_objects.toml"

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
params = ["sim_trigger=line", "sim_line_missed_ratio=0.05", "sim_line_spurious_ratio=0.05", "sim_line_lost_ratio=0.03"]

[[node]]
name = "depth_estimator"
params_file = "config/depth_estimator.toml"

[[node]]
name = "subrange_merger"
params_file = "config/subrange_merger.toml"
"#
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let mut launch = Launch::start(&[
        file.to_str().unwrap(),
        "--duration",
        "30",
        "--no-foxglove",
        "--out",
        out.to_str().unwrap(),
    ]);
    let started = format!("[launch] {}", file.display());
    assert!(launch.wait_for(&started, Duration::from_secs(60)), "{}", launch.text());
    std::thread::sleep(Duration::from_secs(15));
    // as gige_launch reads them: `timeout` ends the echo after 3 s of messages
    let diag = Command::new("timeout")
        .args(["3", env!("CARGO_BIN_EXE_coax"), "topic", "echo", "/diagnostics", "--connect", endpoint])
        .output()
        .unwrap();
    let diag = String::from_utf8_lossy(&diag.stdout).to_string();
    // the RGB image comes from each visit's dark frame, which only its tie identifies
    let rgb = coax()
        .args(["topic", "hz", topics::CAMERA_COLOR, "--duration", "4", "--connect", endpoint])
        .output()
        .unwrap();
    let rgb = String::from_utf8_lossy(&rgb.stdout).to_string();
    let (code, text) = launch.wait(Duration::from_secs(90));
    assert_eq!(code, 0, "{text}");
    // the newest value of each counter the grabber reported
    let value = |key: &str| -> Option<String> {
        let at = diag.rfind(&format!("key: \"{key}\""))?;
        diag[at..].split("value: \"").nth(1)?.split('"').next().map(str::to_owned)
    };
    let count = |key: &str| value(key).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    println!(
        "sync: locked {:?}, matched {}, missed {}, lost {}, spurious {}, max error {:?} µs",
        value("sync_locked"),
        count("sync_matched"),
        count("sync_missing_no_frame"),
        count("sync_missing_lost_on_link"),
        count("sync_extra_no_trigger"),
        value("sync_max_error_us")
    );
    assert_eq!(value("sync_locked").as_deref(), Some("true"), "{diag}");
    assert!(count("sync_matched") > 100, "{diag}");
    assert!(count("sync_missing_no_frame") > 0 && count("sync_missing_lost_on_link") > 0, "{diag}");
    assert!(count("sync_extra_no_trigger") > 0, "{diag}");
    assert!(diag.contains("frames without a projector state (spurious edges)"), "{diag}");
    let rgb_hz: Vec<f64> =
        rgb.lines().filter_map(|l| l.split(": ").nth(1)?.split(" Hz").next()?.trim().parse().ok()).collect();
    println!("RGB images: {rgb_hz:?} Hz");
    assert!(rgb_hz.iter().any(|&hz| hz >= 1.0), "no RGB image a visit from the tied dark frames: {rgb}");
    // "[launch] … last depth image 81.1 % valid, median error 0.25 %, wrong > 5 %: 0.01 %"
    let last = text.lines().rfind(|l| l.contains("last depth image")).unwrap_or_else(|| panic!("{text}"));
    let number_after = |tag: &str| -> f64 {
        last.split(tag).nth(1).and_then(|t| t.trim().split(' ').next()?.parse().ok()).unwrap_or(f64::NAN)
    };
    let (median, wrong) = (number_after("median error"), number_after("wrong > 5 %:"));
    let valid: f64 =
        last.split(" % valid").next().and_then(|t| t.rsplit(' ').next()?.parse().ok()).unwrap_or(f64::NAN);
    println!("{last}");
    assert!(valid > 60.0 && median < 0.6 && wrong < 0.5, "{last}");
}
