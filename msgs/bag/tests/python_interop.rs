//! Interop with independent implementations (issue 2, "Bags"):
//! - bags written by Coax are decoded by the Python `mcap` reader (CRCs validated,
//!   `mcap_ros2` decoding from the schemas in the file) and by `rosbags` AnyReader;
//! - bags written by the Python `mcap` Writer and by rosbags' rosbag2 Writer (MCAP storage)
//!   are read and played by Coax.
//!
//! The interpreter is `$COAX_PYTHON`, else `<workspace>/.venv/bin/python` (created by
//! `tests/run.sh`). Without one the tests fail: an interop test that silently passes proves
//! nothing.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

use coax_bag::{BagReader, BagWriter, ChannelSpec, Compression, MessageFilter, QosProfile, WriterOptions};
use coax_bag_player::{PlayOptions, plan};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::sensor_msgs::{Image, PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{RosMessage, decode, encode};
use serde_json::{Value, json};
use sha2::{Digest, Sha256};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> PathBuf {
    if let Ok(p) = std::env::var("COAX_PYTHON") {
        let p = PathBuf::from(p);
        assert!(p.exists(), "COAX_PYTHON={} does not exist", p.display());
        return p;
    }
    let p = workspace().join(".venv/bin/python");
    assert!(
        p.exists(),
        "no Python for the interop tests: {} is missing. Run tests/run.sh (it creates the venv \
         with tests/python/requirements.txt) or set COAX_PYTHON to an interpreter that has \
         mcap, mcap-ros2-support, rosbags and numpy",
        p.display()
    );
    p
}

fn run_py(args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(python()).args(args).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "python {:?} failed ({}):\n{stdout}\n{stderr}", args, out.status);
    stdout
}

fn sha(b: &[u8]) -> String {
    Sha256::digest(b).iter().map(|x| format!("{x:02x}")).collect()
}

fn spec<M: RosMessage>(topic: &str) -> ChannelSpec {
    let ti = M::type_info();
    ChannelSpec {
        topic: topic.into(),
        type_name: ti.ros_name.into(),
        schema_text: ti.schema_text.clone(),
        type_hash: Some(ti.type_hash.clone()),
        qos: vec![QosProfile::default()],
    }
}

const T0_NS: u64 = 1_700_000_000_000_000_000;

/// Writes a bag with Image, PointCloud2 and RawFrame topics and returns the expectation JSON
/// for `bag_read_check.py`.
fn write_coax_bag(path: &Path, compression: Compression) -> Value {
    let mut w = BagWriter::create(
        path,
        WriterOptions { chunk_size_bytes: 16 * 1024, compression, ..WriterOptions::default() },
    )
    .unwrap();
    let img_ch = w.add_channel(&spec::<Image>("/coax/camera/nir/image_raw")).unwrap();
    let pts_ch = w.add_channel(&spec::<PointCloud2>("/coax/points")).unwrap();
    let raw_ch = w.add_channel(&spec::<RawFrame>("/coax/camera/raw")).unwrap();
    let (mut imgs, mut clouds, mut raws) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..12u64 {
        let t = T0_NS + i * 33_000_000;
        let data: Vec<u8> = (0..64 * 48u32).map(|k| (k * 7 + i as u32 * 13) as u8).collect();
        let img = Image {
            header: Header::new(t, "coax_optical_frame"),
            height: 48,
            width: 64,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: 64,
            data: data.clone(),
        };
        w.write(img_ch, i as u32 + 1, t, t, &encode(&img)).unwrap();
        imgs.push(json!({"header.frame_id": "coax_optical_frame", "width": 64,
                         "header.stamp.nanosec": (t % 1_000_000_000) as u32,
                         "data": {"sha256": sha(&data)}}));
        let n = 1 + i as usize; // odd and even lengths
        let mut pdata = Vec::new();
        for k in 0..3 * n {
            pdata.extend_from_slice(&(k as f32 * 0.5 - i as f32).to_le_bytes());
        }
        let pc = PointCloud2 {
            header: Header::new(t + 1000, &format!("f{}", "x".repeat(i as usize))),
            height: 1,
            width: n as u32,
            fields: ["x", "y", "z"]
                .iter()
                .enumerate()
                .map(|(k, c)| PointField { name: (*c).into(), offset: 4 * k as u32, datatype: 7, count: 1 })
                .collect(),
            is_bigendian: false,
            point_step: 12,
            row_step: 12 * n as u32,
            data: pdata.clone(),
            is_dense: true,
        };
        w.write(pts_ch, i as u32 + 1, t + 1000, t, &encode(&pc)).unwrap();
        clouds.push(json!({"header.frame_id": format!("f{}", "x".repeat(i as usize)),
                           "width": n, "fields.2.name": "z", "data": {"sha256": sha(&pdata)}}));
        if i.is_multiple_of(3) {
            let mosaic: Vec<u8> = (0..16 * 8 * 2u32).map(|k| (k ^ i as u32) as u8).collect();
            let rf = RawFrame {
                header: Header::new(t, "coax_optical_frame"),
                sequence: i,
                subrange: (i % 4) as u8,
                lens_power_dpt: 1.25 * i as f64,
                lens_settled: i.is_multiple_of(2),
                pattern_id: if i == 0 { RawFrame::PATTERN_DARK } else { i as u16 },
                pattern_shift: 1,
                exposure_us: 500.0,
                mosaic: "RGBN".into(),
                bit_depth: 10,
                image: Image {
                    header: Header::new(t, "coax_optical_frame"),
                    height: 8,
                    width: 16,
                    encoding: "mono16".into(),
                    is_bigendian: 0,
                    step: 32,
                    data: mosaic.clone(),
                },
            };
            w.write(raw_ch, i as u32 / 3 + 1, t + 2000, t, &encode(&rf)).unwrap();
            raws.push(json!({"sequence": i, "lens_power_dpt": 1.25 * i as f64,
                             "pattern_id": rf.pattern_id, "mosaic": "RGBN",
                             "image.encoding": "mono16", "image.data": {"sha256": sha(&mosaic)}}));
        }
    }
    w.finish().unwrap();
    json!({
        "profile": "ros2",
        "total": imgs.len() + clouds.len() + raws.len(),
        "topics": {
            "/coax/camera/nir/image_raw": {"type": "sensor_msgs/msg/Image", "count": imgs.len(),
                "type_hash": Image::type_info().type_hash, "messages": imgs},
            "/coax/points": {"type": "sensor_msgs/msg/PointCloud2", "count": clouds.len(),
                "type_hash": PointCloud2::type_info().type_hash, "messages": clouds},
            "/coax/camera/raw": {"type": "coax_msgs/msg/RawFrame", "count": raws.len(),
                "type_hash": RawFrame::type_info().type_hash, "messages": raws},
        }
    })
}

#[test]
fn python_readers_decode_coax_bags() {
    let dir = tempfile::tempdir().unwrap();
    let script = workspace().join("tests/python/bag_read_check.py");
    let msg_dir = workspace().join("msgs/ros2/coax_msgs/msg");
    for (name, compression) in
        [("zstd", Compression::Zstd { level: 1, threads: 0 }), ("none", Compression::None)]
    {
        let bag = dir.path().join(format!("coax_{name}.mcap"));
        let expect = write_coax_bag(&bag, compression);
        let expect_path = dir.path().join(format!("expect_{name}.json"));
        std::fs::write(&expect_path, serde_json::to_string_pretty(&expect).unwrap()).unwrap();
        let out = run_py(&[
            script.as_os_str(),
            bag.as_os_str(),
            "--expect".as_ref(),
            expect_path.as_os_str(),
            "--msg-dir".as_ref(),
            msg_dir.as_os_str(),
        ]);
        assert!(out.contains("all checks passed"), "{out}");
        assert!(out.contains("rosbags: read 28 messages on 3 topics"), "{out}");
    }
}

/// The checker must reject a wrong expectation (guards against a checker that always passes).
#[test]
fn python_checker_rejects_wrong_expectations() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("c.mcap");
    write_coax_bag(&bag, Compression::None);
    let script = workspace().join("tests/python/bag_read_check.py");
    let out = Command::new(python())
        .arg(&script)
        .arg(&bag)
        .args(["--topic", "/coax/points:sensor_msgs/msg/PointCloud2:13"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("has 12 messages, expected 13"), "{err}");
}

#[test]
fn coax_reads_bags_from_python_writers() {
    let dir = tempfile::tempdir().unwrap();
    let script = workspace().join("tests/python/bag_write_fixture.py");
    run_py(&[script.as_os_str(), dir.path().as_os_str()]);
    let manifest: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("manifest.json")).unwrap()).unwrap();
    for (writer, expect_compression) in [("python_mcap", "zstd"), ("rosbags", "")] {
        let m = &manifest[writer];
        let path = dir.path().join(m["file"].as_str().unwrap());
        let r = BagReader::open(&path).unwrap_or_else(|e| panic!("{writer}: {e}"));
        if writer == "rosbags" {
            // The rosbag2 directory opens too.
            let d = BagReader::open(path.parent().unwrap()).unwrap();
            assert_eq!(d.info().message_count, r.info().message_count);
        }
        let info = r.info();
        assert_eq!(info.profile, "ros2", "{writer}");
        assert_eq!(info.compression, vec![expect_compression.to_string()], "{writer}");
        let topics = m["topics"].as_object().unwrap();
        assert_eq!(info.topics.len(), topics.len(), "{writer}");
        for (topic, t) in topics {
            let ti = info.topics.iter().find(|x| &x.topic == topic).unwrap();
            assert_eq!(ti.type_name, t["type"].as_str().unwrap(), "{writer} {topic}");
            assert_eq!(ti.schema_encoding, "ros2msg");
            assert_eq!(ti.message_encoding, "cdr");
            assert_eq!(ti.type_hash, None, "{writer}: these writers store no topic_type_hash");
            let want = t["messages"].as_array().unwrap();
            assert_eq!(ti.message_count, want.len() as u64);
            let got: Vec<_> = r
                .messages(&MessageFilter { topics: vec![topic.clone()], ..MessageFilter::default() })
                .map(|m| m.unwrap())
                .collect();
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(want) {
                assert_eq!(g.log_time_ns, w["log_time_ns"].as_u64().unwrap());
                assert_eq!(g.sequence as u64, w["sequence"].as_u64().unwrap());
                assert_eq!(sha(&g.data), w["sha256"].as_str().unwrap(), "{writer} {topic}");
                let (frame_id, width) = match ti.type_name.as_str() {
                    "sensor_msgs/msg/PointCloud2" => {
                        let pc = decode::<PointCloud2>(&g.data).unwrap();
                        (pc.header.frame_id, pc.width)
                    }
                    _ => {
                        let im = decode::<Image>(&g.data).unwrap();
                        (im.header.frame_id, im.width)
                    }
                };
                assert_eq!(frame_id, w["header.frame_id"].as_str().unwrap());
                assert_eq!(width as u64, w["width"].as_u64().unwrap());
            }
        }
        // Play accepts it: every message, relative timing from the first one.
        let ev: Vec<_> = plan(&r, &PlayOptions::default()).unwrap().map(|e| e.unwrap()).collect();
        assert_eq!(ev.len() as u64, info.message_count);
        assert_eq!(ev[0].delay_ns, 0);
        let t0 = ev[0].log_time_ns;
        assert!(ev.iter().all(|e| e.delay_ns == e.log_time_ns - t0));
    }
}
