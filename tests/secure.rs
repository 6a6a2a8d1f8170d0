//! The secure profile (issue 14, "Secured transport") end to end: certificates made in the test
//! by `coax certs init`, a `coax launch --secure` of the simulated sensor, and
//! (a) clients without a certificate of its CA (none, another CA's, plain TCP) cannot connect,
//!     while the same client with the `consumer` certificate can;
//! (b) an independent consumer (Python eclipse-zenoh, `consumer` certificate) receives clouds but
//!     nothing of the internal topics, and its `LensCommand`s never reach the lens (the lens's own
//!     counters in `/diagnostics` count only the authorised commands), and the session that
//!     refused them says so in its `/diagnostics` (`transport_refused_by_acl_from`, a WARN);
//! (c) an authorised sender's (`coax` certificate) out-of-range command is refused by the lens,
//!     with the reason in its `/diagnostics`, while its in-range command moves the lens;
//! (d) across hosts (two network namespaces): certificates made with `--host` carry the sensor's
//!     address, a consumer on the other host gets clouds over TLS with the name check on, and a
//!     launch on an address its certificates do not name is refused before it starts.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use coax_msgs::coax_msgs::{LensCommand, LensState};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::topics;
use coax_wire::{CommonArgs, Node, Qos, TopicType};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod support;
use support::{Launch, TwoHosts, calibration, coax, python, whole_machine, ws};

fn certs_init(dir: &Path) {
    certs_init_for(dir, &[]);
}

fn certs_init_for(dir: &Path, hosts: &[&str]) {
    let mut c = coax();
    c.args(["certs", "init", dir.to_str().unwrap()]);
    for h in hosts {
        c.args(["--host", h]);
    }
    let out = c.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// Messages refused by access control from the `consumer` certificate, summed over every
/// session's latest `/diagnostics` status (`transport_refused_by_acl_from`: "consumer: 3 put").
fn refused_from_consumer(diags: &[DiagnosticArray]) -> u64 {
    let mut latest = std::collections::BTreeMap::new();
    for s in diags.iter().flat_map(|d| d.status.iter()) {
        latest.insert(s.name.clone(), s);
    }
    latest
        .values()
        .filter_map(|s| s.values.iter().find(|kv| kv.key == "transport_refused_by_acl_from"))
        .flat_map(|kv| kv.value.split("; ").map(str::to_owned).collect::<Vec<_>>())
        .filter_map(|part| part.strip_prefix("consumer: ").map(str::to_owned))
        .flat_map(|kinds| kinds.split(", ").map(str::to_owned).collect::<Vec<_>>())
        .filter_map(|k| k.strip_suffix(" put").and_then(|n| n.parse::<u64>().ok()))
        .sum()
}

/// A loopback port nobody listens on now (the launch binds it a moment later).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A client-mode session config that gives up after one connection attempt round.
fn client_config(base: Option<&Path>, endpoint: &str) -> zenoh::Config {
    let mut c = match base {
        Some(p) => zenoh::Config::from_file(p).unwrap(),
        None => zenoh::Config::default(),
    };
    for (k, v) in [
        ("mode", "\"client\"".to_owned()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", serde_json::json!([endpoint]).to_string()),
        ("connect/timeout_ms", "3000".into()),
        ("connect/exit_on_failure", "true".into()),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    c
}

/// The value of `key` in the lens controller's latest diagnostics among `diags`.
fn lens_value(diags: &[DiagnosticArray], key: &str) -> Option<String> {
    diags
        .iter()
        .rev()
        .flat_map(|d| d.status.iter())
        .find(|s| s.name == "coax: lens_controller")
        .and_then(|s| s.values.iter().find(|kv| kv.key == key))
        .map(|kv| kv.value.clone())
}

#[test]
fn certs_init_refuses_to_overwrite_and_keeps_keys_private() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("certs");
    certs_init(&dir);
    let mode = |p: PathBuf| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
    for name in ["ca", "lens_controller", "camera_grabber", "coax", "consumer"] {
        assert_eq!(mode(dir.join(format!("{name}.key"))), 0o600, "{name}.key");
    }
    let ca = std::fs::read(dir.join("ca.pem")).unwrap();
    let again = coax().args(["certs", "init", dir.to_str().unwrap()]).output().unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"), "{again:?}");
    assert_eq!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
    let forced = coax().args(["certs", "init", "--force", dir.to_str().unwrap()]).output().unwrap();
    assert!(forced.status.success(), "{forced:?}");
    assert_ne!(std::fs::read(dir.join("ca.pem")).unwrap(), ca);
}

#[test]
fn secure_launch_admits_only_certificates_of_its_ca_and_enforces_the_acl() {
    let _machine = whole_machine();
    let tmp = tempfile::tempdir().unwrap();
    let certs = tmp.path().join("certs");
    let other_ca = tmp.path().join("other");
    certs_init(&certs);
    certs_init(&other_ca);
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let out = tmp.path().join("out");
    // --duration only bounds a hung test: the test stops the launch itself (SIGINT)
    let mut launch = Launch::start(&[
        "launch/sim.toml",
        "--secure",
        certs.to_str().unwrap(),
        "--endpoint",
        &endpoint,
        "--quiet",
        "--viewer-port",
        "0",
        "--duration",
        "240",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(launch.wait_for("secure: mutual TLS", Duration::from_secs(180)), "{}", launch.text());
    let consumer_cfg = certs.join("zenoh/consumer.json5");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();

    // (a) no certificate, another CA's certificate, plain TCP: no session; the consumer's: one
    rt.block_on(async {
        let mut no_cert = client_config(None, &endpoint);
        let ca = serde_json::json!(certs.join("ca.pem").to_str().unwrap()).to_string();
        no_cert.insert_json5("transport/link/tls/root_ca_certificate", &ca).unwrap();
        assert!(zenoh::open(no_cert).await.is_err(), "a client without a certificate connected");
        let foreign = client_config(Some(&other_ca.join("zenoh/consumer.json5")), &endpoint);
        assert!(zenoh::open(foreign).await.is_err(), "a certificate of another CA connected");
        let plain = client_config(None, &format!("tcp/127.0.0.1:{port}"));
        assert!(zenoh::open(plain).await.is_err(), "a plain TCP client connected to the TLS endpoint");
        let admitted = zenoh::open(client_config(Some(&consumer_cfg), &endpoint)).await;
        assert!(admitted.is_ok(), "the consumer certificate must connect: {:?}", admitted.err());
        admitted.unwrap().close().await.unwrap();
    });

    // an authorised observer and sender: the CLI's certificate (a sensor subject)
    let states: Arc<Mutex<Vec<LensState>>> = Arc::default();
    let diags: Arc<Mutex<Vec<DiagnosticArray>>> = Arc::default();
    let (observer, commands) = rt.block_on(async {
        let args = CommonArgs {
            zenoh_config: Some(certs.join("zenoh/coax.json5")),
            connect: vec![endpoint.clone()],
            ..CommonArgs::default()
        };
        let node = Node::open("secure_test_observer", &args).await.unwrap();
        let mut state_sub =
            node.subscriber::<LensState>(topics::LENS_STATE, Qos::reliable(1000)).await.unwrap();
        let mut diag_sub =
            node.subscriber::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::reliable(100)).await.unwrap();
        let commands = node.publisher::<LensCommand>(topics::LENS_COMMAND, Qos::reliable(10)).await.unwrap();
        let s = states.clone();
        tokio::spawn(async move {
            while let Ok(r) = state_sub.recv().await {
                s.lock().unwrap().push(r.msg);
            }
        });
        let d = diags.clone();
        tokio::spawn(async move {
            while let Ok(r) = diag_sub.recv().await {
                d.lock().unwrap().push(r.msg);
            }
        });
        (node, commands)
    });
    let wait_until = |what: &str, f: &dyn Fn() -> bool| {
        let t0 = Instant::now();
        while !f() {
            assert!(t0.elapsed() < Duration::from_secs(60), "{what}: not within 60 s\n{}", launch.text());
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    wait_until("the observer sees the lens state", &|| !states.lock().unwrap().is_empty());
    wait_until("the observer sees the lens diagnostics", &|| {
        lens_value(&diags.lock().unwrap(), "commands_accepted").is_some()
    });

    // (b) the consumer: clouds yes, internal topics no, its lens commands dropped
    let consumer_power_dpt = 2.375; // in range (-2..=3 dpt) and no sub-range's preset
    let lens_key = coax_wire::names::topic_key(0, topics::LENS_COMMAND, &TopicType::of::<LensCommand>());
    let run = Command::new(python())
        .args([
            ws().join("tests/python/zenoh_secure_consumer.py").to_str().unwrap(),
            "--config",
            consumer_cfg.to_str().unwrap(),
            "--connect",
            &endpoint,
            "--clouds",
            "2",
            "--lens-key",
            &lens_key,
            "--msg-file",
            ws().join("msgs/ros2/coax_msgs/msg/LensCommand.msg").to_str().unwrap(),
            "--power-dpt",
            &consumer_power_dpt.to_string(),
            "--count",
            "3",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "consumer: {stdout}\n{}\n{}",
        String::from_utf8_lossy(&run.stderr),
        launch.text()
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    println!("consumer: {report}");
    assert!(report["clouds"].as_u64().unwrap() >= 2, "{report}");
    assert!(report["last_cloud_bytes"].as_u64().unwrap() > 1024 * 544 * 16, "{report}");
    for internal in ["lens_state", "raw_frames", "everything"] {
        assert_eq!(report["internal"][internal], 0, "the consumer read {internal}: {report}");
    }
    assert_eq!(report["sent"], 3, "{report}");
    // it knew of the lens's subscriber, so its zenoh did send the commands: the sensor dropped them
    assert_eq!(report["matched"], true, "the consumer's commands were never sent: {report}");
    // ... and the session that dropped them says so
    wait_until("the access control's refusal of the consumer's commands in /diagnostics", &|| {
        refused_from_consumer(&diags.lock().unwrap()) >= 3
    });
    let warned = diags.lock().unwrap().iter().flat_map(|d| d.status.iter()).any(|s| {
        s.level == coax_msgs::diagnostic_msgs::DiagnosticStatus::WARN
            && s.message.contains("access control refused")
            && s.message.contains("consumer: ")
    });
    assert!(warned, "no WARN status for the access control's refusal");
    let mut shown = std::collections::BTreeMap::new();
    for s in diags.lock().unwrap().iter().flat_map(|d| d.status.iter()) {
        if let Some(kv) = s.values.iter().find(|kv| kv.key == "transport_refused_by_acl_from") {
            shown.insert(s.name.clone(), kv.value.clone());
        }
    }
    println!("transport_refused_by_acl_from in /diagnostics (latest per status): {shown:?}");
    // exactly the puts it sent, counted once (by the session whose access control refused them)
    assert_eq!(refused_from_consumer(&diags.lock().unwrap()), 3, "{shown:?}");
    println!(
        "access control refusals in /diagnostics: {} puts from consumer",
        refused_from_consumer(&diags.lock().unwrap())
    );

    // (c) the authorised sender: out of range refused with a reason, then in range applied
    rt.block_on(async {
        let t0 = Instant::now();
        while !commands.is_matched() {
            assert!(t0.elapsed() < Duration::from_secs(30), "the lens's command subscriber never matched");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let out_of_range =
            LensCommand { action: LensCommand::ACTION_SET_POWER, power_dpt: 7.5, ..Default::default() };
        commands.publish(&out_of_range).await.unwrap();
    });
    wait_until("the out-of-range command is refused in /diagnostics", &|| {
        lens_value(&diags.lock().unwrap(), "commands_refused").as_deref() == Some("1")
    });
    let reason = lens_value(&diags.lock().unwrap(), "last_refusal").unwrap_or_default();
    println!("lens_controller refused the authorised out-of-range command: {reason}");
    assert!(reason.contains("7.5") && reason.contains("-2") && reason.contains('3'), "reason: {reason:?}");
    let warned = diags.lock().unwrap().iter().flat_map(|d| d.status.iter()).any(|s| {
        s.name == "coax: lens_controller"
            && s.level == coax_msgs::diagnostic_msgs::DiagnosticStatus::WARN
            && s.message.contains("refused a lens command")
    });
    assert!(warned, "no WARN status for the refusal");
    assert!(
        !states.lock().unwrap().iter().any(|s| s.commanded_power_dpt == 7.5),
        "the lens was commanded to the out-of-range power"
    );
    assert!(
        !states.lock().unwrap().iter().any(|s| s.commanded_power_dpt == consumer_power_dpt),
        "the consumer's command moved the lens"
    );
    rt.block_on(async {
        let in_range = LensCommand {
            action: LensCommand::ACTION_SET_POWER,
            power_dpt: consumer_power_dpt,
            ..Default::default()
        };
        commands.publish(&in_range).await.unwrap();
    });
    // positive control: the same command as the consumer's, from an authorised sender, applies
    wait_until("the authorised in-range command moves the lens", &|| {
        states
            .lock()
            .unwrap()
            .iter()
            .any(|s| s.commanded_power_dpt == consumer_power_dpt && s.subrange == 255)
    });
    // the lens's own count: the authorised ones only (the consumer's three never arrived)
    diags.lock().unwrap().clear();
    wait_until("a lens diagnostics report after the authorised command", &|| {
        lens_value(&diags.lock().unwrap(), "commands_accepted").is_some_and(|v| v != "0")
    });
    let d = diags.lock().unwrap().clone();
    assert_eq!(lens_value(&d, "commands_accepted").as_deref(), Some("1"), "accepted: {d:?}");
    assert_eq!(lens_value(&d, "commands_refused").as_deref(), Some("1"), "refused: {d:?}");
    assert_eq!(lens_value(&d, "lens_commands_received").as_deref(), Some("2"), "received: {d:?}");

    rt.block_on(async {
        commands.close().await.unwrap();
        observer.close().await.unwrap();
    });
    let (code, text) = launch.stop();
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("clouds") && !text.contains("nodes that did not stop cleanly"), "{text}");
}

#[test]
fn secure_launch_refuses_plain_endpoints_shared_memory_and_missing_certificates() {
    let tmp = tempfile::tempdir().unwrap();
    let certs = tmp.path().join("certs");
    let refused = |args: &[&str], why: &str| {
        let out = coax().arg("launch").args(args).args(["--duration", "1"]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(why), "{args:?}: expected {why:?}, got\n{err}");
    };
    let dir = certs.to_str().unwrap();
    refused(&["launch/sim.toml", "--secure", dir], "missing; make the directory with `coax certs init");
    certs_init(&certs);
    refused(
        &["launch/sim.toml", "--secure", dir, "--endpoint", "tcp/127.0.0.1:7599"],
        "must be a tls/ endpoint",
    );
    refused(
        &["launch/sim.toml", "--secure", dir, "--shm-pool-mib", "64"],
        "shared memory (64 MiB) bypasses TLS",
    );
    refused(
        &["launch/sim.toml", "--secure", dir, "--endpoint", "tls/10.231.9.9:7599"],
        "the endpoint's host 10.231.9.9 is not a name of the certificates",
    );
    std::fs::remove_file(certs.join("depth_estimator.key")).unwrap();
    refused(&["launch/sim.toml", "--secure", dir], "depth_estimator.key: missing");
}

/// (d) The secure profile across hosts: the sensor in one network namespace, a consumer (Python
/// eclipse-zenoh, `consumer` certificate) in another, over the veth link. The certificates are
/// made with `--host` the sensor's address, so the TLS name check stays on across the link.
#[test]
fn secure_launch_across_hosts_with_certificates_naming_the_sensor_host() {
    let _machine = whole_machine();
    let Some(hosts) = TwoHosts::new("cs", 1) else { return };
    calibration();
    let tmp = tempfile::tempdir().unwrap();
    let certs = tmp.path().join("certs");
    certs_init_for(&certs, &[&hosts.sensor_addr]);
    let endpoint = format!("tls/{}:7447", hosts.sensor_addr);
    let out = tmp.path().join("out");
    let mut cmd = hosts.on_sensor(Path::new(env!("CARGO_BIN_EXE_coax")));
    cmd.args(["launch", "launch/sim.toml", "--secure", certs.to_str().unwrap(), "--endpoint", &endpoint])
        .args(["--no-foxglove", "--quiet", "--duration", "240", "--out", out.to_str().unwrap()]);
    let mut launch = Launch::start_command(cmd);
    assert!(launch.wait_for("secure: mutual TLS", Duration::from_secs(180)), "{}", launch.text());
    let lens_key = coax_wire::names::topic_key(0, topics::LENS_COMMAND, &TopicType::of::<LensCommand>());
    let run = hosts
        .on_headset(&python())
        .arg(ws().join("tests/python/zenoh_secure_consumer.py"))
        .args(["--config", certs.join("zenoh/consumer.json5").to_str().unwrap(), "--connect", &endpoint])
        .args(["--clouds", "2", "--lens-key", &lens_key, "--power-dpt", "2.375", "--count", "1"])
        .args(["--msg-file", ws().join("msgs/ros2/coax_msgs/msg/LensCommand.msg").to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "consumer on the other host: {stdout}\n{}\n{}",
        String::from_utf8_lossy(&run.stderr),
        launch.text()
    );
    let report: serde_json::Value = serde_json::from_str(stdout.trim().lines().last().unwrap()).unwrap();
    println!("consumer in {} over {endpoint}: {report}", hosts.headset);
    assert!(report["clouds"].as_u64().unwrap() >= 2, "{report}");
    assert!(report["last_cloud_bytes"].as_u64().unwrap() > 1024 * 544 * 16, "{report}");
    for internal in ["lens_state", "raw_frames", "everything"] {
        assert_eq!(report["internal"][internal], 0, "the consumer read {internal}: {report}");
    }
    let (code, text) = launch.stop();
    assert_eq!(code, 0, "{text}");
    assert!(!text.contains("nodes that did not stop cleanly"), "{text}");
    drop(hosts);
}
