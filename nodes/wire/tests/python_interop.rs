//! Interop with an independent client: Python `eclipse-zenoh` 1.10 + `rosbags`, the kind of code an
//! AR headset app runs, with no ROS installation and no Coax code.
//!
//! - Coax → Python: an organized PointCloud2 (x, y, z, rgb float32, with NaN points) published by a
//!   Coax node is received by `tests/python/zenoh_points_sub.py`, decoded by rosbags and checked
//!   point by point, together with its 33-byte attachment and the node's `NN`/`MP` graph tokens.
//! - Python → Coax: `tests/python/zenoh_lens_command_pub.py` publishes `coax_msgs/msg/LensCommand`
//!   serialized by rosbags (type registered from the .msg file) with an rmw_zenoh attachment; the
//!   Coax typed subscriber receives, decodes and checks it.
//!
//! The interpreter is `$COAX_PYTHON`, else `<workspace>/.venv/bin/python`. Without one the tests
//! fail (never skip): `tests/run.sh` creates the venv.
#![allow(clippy::unwrap_used)] // tests: a panic is the failure report

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use coax_msgs::coax_msgs::LensCommand;
use coax_msgs::sensor_msgs::{PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics;
use coax_wire::{CommonArgs, Node, Qos};

/// Generous: the Python side imports numpy and rosbags before it subscribes.
const TIMEOUT: Duration = Duration::from_secs(60);

macro_rules! t {
    ($fut:expr) => {
        tokio::time::timeout(TIMEOUT, $fut).await.expect(concat!("timed out: ", stringify!($fut)))
    };
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("COAX_PYTHON") {
        let p = PathBuf::from(p);
        assert!(
            p.exists(),
            "COAX_PYTHON={} does not exist; run tests/run.sh to create the test venv",
            p.display()
        );
        return p;
    }
    let venv = workspace().join(".venv/bin/python");
    assert!(
        venv.exists(),
        "no Python for the interop tests: set COAX_PYTHON or run tests/run.sh, which creates {} \
         with tests/python/requirements.txt (eclipse-zenoh 1.10.2, rosbags 0.11.9, numpy)",
        venv.display()
    );
    venv
}

fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// A Python script with its stdout delivered line by line and its stderr collected.
struct Script {
    child: std::process::Child,
    stdout: mpsc::Receiver<String>,
    stderr: Option<std::thread::JoinHandle<String>>,
    lines: Vec<String>,
}

impl Script {
    fn spawn(name: &str, args: &[String]) -> Self {
        let path = workspace().join("tests/python").join(name);
        let mut child = Command::new(python())
            .arg(&path)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", path.display()));
        let out = child.stdout.take().unwrap();
        let mut err = child.stderr.take().unwrap();
        let (tx, stdout) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr = Some(std::thread::spawn(move || {
            let mut s = String::new();
            let _ = err.read_to_string(&mut s);
            s
        }));
        Self { child, stdout, stderr, lines: Vec::new() }
    }

    /// Block until a line equal to `want` arrives (or fail with everything the script said).
    fn wait_line(&mut self, want: &str) {
        let deadline = Instant::now() + TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match tokio::task::block_in_place(|| self.stdout.recv_timeout(left)) {
                Ok(line) if line == want => return,
                Ok(line) => self.lines.push(line),
                Err(_) => {
                    let (status, out, err) = self.finish_now();
                    panic!(
                        "script never printed {want:?} (status {status:?})\nstdout:\n{out}\nstderr:\n{err}"
                    );
                }
            }
        }
    }

    fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }

    fn finish_now(&mut self) -> (Option<ExitStatus>, String, String) {
        let _ = self.child.kill();
        self.collect()
    }

    /// Wait for exit (bounded), then return status, stdout and stderr.
    fn collect(&mut self) -> (Option<ExitStatus>, String, String) {
        let deadline = Instant::now() + TIMEOUT;
        let status = loop {
            match self.child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
                _ => {
                    let _ = self.child.kill();
                    break self.child.wait().ok();
                }
            }
        };
        self.lines.extend(self.stdout.try_iter());
        let err = self.stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
        (status, self.lines.join("\n"), err)
    }

    /// Wait for a successful exit and return the last stdout line parsed as JSON.
    fn success_json(&mut self) -> serde_json::Value {
        let (status, out, err) = tokio::task::block_in_place(|| self.collect());
        assert!(
            status.is_some_and(|s| s.success()),
            "script failed (status {status:?})\nstdout:\n{out}\nstderr:\n{err}"
        );
        let last = out.lines().last().unwrap_or_default();
        serde_json::from_str(last)
            .unwrap_or_else(|e| panic!("last stdout line is not JSON ({e}): {last}\nstderr:\n{err}"))
    }
}

impl Drop for Script {
    fn drop(&mut self) {
        // never leave a Python process behind when an assertion fails
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn listen_args(port: u16, domain_id: u32) -> CommonArgs {
    CommonArgs {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        domain_id: Some(domain_id),
        ..CommonArgs::default()
    }
}

const ROWS: u32 = 3;
const COLS: u32 = 4;

fn is_hole(row: u32, col: u32) -> bool {
    (row, col) == (0, 1) || (row, col) == (2, 3)
}

fn point(row: u32, col: u32) -> ([f32; 3], u32) {
    let i = (row * COLS + col) as f32;
    let xyz = if is_hole(row, col) {
        [f32::NAN; 3]
    } else {
        [0.25 * col as f32 - 0.5, 0.125 * row as f32, 1.0 + 0.5 * i]
    };
    let rgb = (80 * row) << 16 | (60 * col) << 8 | 200;
    (xyz, rgb)
}

/// Organized 3×4 cloud, fields x, y, z, rgb (PCL packed colour) as float32, NaN = no point.
fn cloud() -> PointCloud2 {
    let fields = ["x", "y", "z", "rgb"]
        .iter()
        .enumerate()
        .map(|(i, n)| PointField {
            name: (*n).into(),
            offset: 4 * i as u32,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect();
    let mut data = Vec::new();
    for row in 0..ROWS {
        for col in 0..COLS {
            let (xyz, rgb) = point(row, col);
            for v in xyz {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&f32::from_bits(rgb).to_le_bytes());
        }
    }
    PointCloud2 {
        header: Header::new(1_712_345_678_901_234_567, topics::FRAME_OPTICAL),
        height: ROWS,
        width: COLS,
        fields,
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * COLS,
        data,
        is_dense: false,
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn python_subscriber_receives_coax_pointcloud2() {
    const DOMAIN: u32 = 51;
    const SOURCE_TS_NS: i64 = 1_712_345_678_999_000_000;
    let port = free_port();
    let node = t!(Node::open("coax_points", &listen_args(port, DOMAIN))).unwrap();
    let publisher = t!(node.publisher::<PointCloud2>(topics::POINTS, Qos::reliable(10))).unwrap();
    let msg = cloud();

    let points: Vec<serde_json::Value> = (0..ROWS)
        .flat_map(|row| (0..COLS).map(move |col| (row, col)))
        .map(|(row, col)| {
            let ([x, y, z], rgb) = point(row, col);
            let f =
                |v: f32| if v.is_nan() { serde_json::Value::Null } else { serde_json::json!(f64::from(v)) };
            serde_json::json!({ "row": row, "col": col, "x": f(x), "y": f(y), "z": f(z), "rgb_u32": rgb })
        })
        .collect();
    let expect = serde_json::json!({
        "frame_id": topics::FRAME_OPTICAL,
        "stamp_sec": msg.header.stamp.sec,
        "stamp_nanosec": msg.header.stamp.nanosec,
        "height": ROWS, "width": COLS, "point_step": 16, "row_step": 16 * COLS,
        "is_dense": false, "is_bigendian": false,
        "fields": msg.fields.iter().map(|f| serde_json::json!({"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count})).collect::<Vec<_>>(),
        "nan_points": 2,
        "points": points,
        "source_timestamp_ns": SOURCE_TS_NS,
        "gid_hex": hex(&publisher.raw().gid()),
        "tokens": [node.liveliness_token(), publisher.raw().liveliness_token()],
    });

    let mut script = Script::spawn(
        "zenoh_points_sub.py",
        &[
            "--connect".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--key".into(),
            publisher.raw().key_expr().to_owned(),
            "--domain".into(),
            DOMAIN.to_string(),
            "--expect".into(),
            expect.to_string(),
        ],
    );
    script.wait_line("READY");
    let deadline = Instant::now() + TIMEOUT;
    while !publisher.is_matched() {
        assert!(Instant::now() < deadline && !script.exited(), "Python subscriber never matched");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // keep publishing until the script has what it needs (it takes the first sample it gets)
    while !script.exited() && Instant::now() < deadline {
        t!(publisher.publish_at(&msg, SOURCE_TS_NS)).unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let report = script.success_json();
    assert_eq!(report["failures"], serde_json::json!([]));
    assert_eq!(report["attachment"]["sequence_number"], 1, "first sample after matching has seq 1: {report}");
    assert_eq!(report["payload_len"], coax_msgs::encode(&msg).len());

    t!(publisher.close()).unwrap();
    t!(node.close()).unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn coax_subscriber_receives_python_lens_command() {
    const DOMAIN: u32 = 52;
    const STAMP_NS: i64 = 1_712_000_000_000_000_000;
    const COUNT: i64 = 3;
    let gid: [u8; 16] = core::array::from_fn(|i| 0xC0 + i as u8);
    let port = free_port();
    let node = t!(Node::open("lens_controller", &listen_args(port, DOMAIN))).unwrap();
    let mut sub = t!(node.subscriber::<LensCommand>(topics::LENS_COMMAND, Qos::reliable(10))).unwrap();

    let mut script = Script::spawn(
        "zenoh_lens_command_pub.py",
        &[
            "--connect".into(),
            format!("tcp/127.0.0.1:{port}"),
            "--key".into(),
            sub.key_expr().to_owned(),
            "--msg-file".into(),
            workspace().join("msgs/ros2/coax_msgs/msg/LensCommand.msg").display().to_string(),
            "--gid-hex".into(),
            hex(&gid),
            "--frame-id".into(),
            topics::FRAME_LINK.into(),
            "--stamp-ns".into(),
            STAMP_NS.to_string(),
            "--action".into(),
            LensCommand::ACTION_SET_POWER.to_string(),
            "--subrange".into(),
            "0".into(),
            "--power-dpt".into(),
            "1.25".into(),
            "--count".into(),
            COUNT.to_string(),
        ],
    );

    let mut received = Vec::new();
    for seq in 1..=COUNT {
        let got = t!(sub.recv()).unwrap();
        let stamp_ns = STAMP_NS + seq;
        let want = LensCommand {
            header: Header::new(stamp_ns as u64, topics::FRAME_LINK),
            action: LensCommand::ACTION_SET_POWER,
            subrange: 0,
            power_dpt: 1.25 * seq as f64,
        };
        assert_eq!(got.msg, want);
        assert_eq!(got.attachment.sequence_number, seq);
        assert_eq!(got.attachment.source_timestamp_ns, stamp_ns);
        assert_eq!(got.attachment.source_gid, gid);
        received.push(got.msg);
    }
    let report = script.success_json();
    // rosbags' RIHS01 for the .msg equals the hash Coax put in the key (the script checks the key)
    assert_eq!(report["rihs01"], sub.key_expr().rsplit('/').next().unwrap());
    // byte identity: Coax re-encodes each received command to exactly rosbags' bytes
    let sent = report["sent"].as_array().unwrap();
    assert_eq!(sent.len(), COUNT as usize);
    for (msg, s) in received.iter().zip(sent) {
        assert_eq!(hex(&coax_msgs::encode(msg)), s["cdr_hex"].as_str().unwrap());
    }
    let c = sub.counters();
    assert_eq!((c.received, c.dropped()), (COUNT as u64, 0));

    t!(sub.close()).unwrap();
    t!(node.close()).unwrap();
}
