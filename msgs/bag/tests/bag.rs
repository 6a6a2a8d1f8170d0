//! Integration tests of the bag crate: round trip, summary, ros2-profile golden checks against
//! the independent `mcap` crate reader, recovery after truncation and after a real kill -9,
//! corruption errors naming offsets, garbage never panicking, recorder and player engines.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Cursor;
use std::path::Path;

use coax_bag::{
    BagError, BagReader, BagWriter, ChannelSpec, Compression, DamageKind, IndexSource, MessageFilter,
    OpenMode, QosProfile, ReadOptions, WriterOptions, offered_qos_profiles_yaml,
};
// The engines of the recorder and player nodes, tested here on the bags this file writes.
use coax_bag_player::{PlayOptions, plan};
use coax_bag_recorder::{Recorder, Sample};
use coax_msgs::sensor_msgs::{Image, PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{RosMessage, encode};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const T0_NS: u64 = 1_700_000_000_000_000_000;

fn image_msg(i: u64, rng: &mut Pcg64, bytes: usize) -> Vec<u8> {
    let data: Vec<u8> = (0..bytes).map(|_| rng.random()).collect();
    encode(&Image {
        header: Header::new(T0_NS + i, "coax_optical_frame"),
        height: 1,
        width: bytes as u32,
        encoding: "mono8".into(),
        is_bigendian: 0,
        step: bytes as u32,
        data,
    })
}

fn cloud_msg(i: u64) -> Vec<u8> {
    let n = 3usize;
    let mut data = Vec::new();
    for p in 0..n {
        for c in 0..3 {
            data.extend_from_slice(&((p * 3 + c) as f32 + i as f32).to_le_bytes());
        }
    }
    encode(&PointCloud2 {
        header: Header::new(T0_NS + i, "coax_optical_frame"),
        height: 1,
        width: n as u32,
        fields: ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(k, name)| PointField { name: (*name).into(), offset: 4 * k as u32, datatype: 7, count: 1 })
            .collect(),
        is_bigendian: false,
        point_step: 12,
        row_step: 12 * n as u32,
        data,
        is_dense: true,
    })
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

/// One written message as the test remembers it.
#[derive(Debug, Clone, PartialEq)]
struct Expect {
    topic: String,
    log_ns: u64,
    seq: u32,
    payload: Vec<u8>,
}

/// Writes `n` image messages (100 ms apart) interleaved with clouds every 4th step.
fn write_bag(path: &Path, n: u64, img_bytes: usize, opts: WriterOptions) -> Vec<Expect> {
    let mut rng = Pcg64::seed_from_u64(7);
    let mut w = BagWriter::create(path, opts).unwrap();
    let img = w.add_channel(&spec::<Image>("/coax/camera/nir/image_raw")).unwrap();
    let pts = w.add_channel(&spec::<PointCloud2>("/coax/points")).unwrap();
    let mut out = Vec::new();
    for i in 0..n {
        let t = T0_NS + i * 100_000_000;
        let p = image_msg(i, &mut rng, img_bytes);
        w.write(img, i as u32 + 1, t, t - 5, &p).unwrap();
        out.push(Expect {
            topic: "/coax/camera/nir/image_raw".into(),
            log_ns: t,
            seq: i as u32 + 1,
            payload: p,
        });
        if i.is_multiple_of(4) {
            let p = cloud_msg(i);
            let t2 = t + 1_000;
            w.write(pts, (i / 4) as u32 + 1, t2, t2, &p).unwrap();
            out.push(Expect {
                topic: "/coax/points".into(),
                log_ns: t2,
                seq: (i / 4) as u32 + 1,
                payload: p,
            });
        }
    }
    w.finish().unwrap();
    out
}

fn read_all(r: &BagReader, f: &MessageFilter) -> Result<Vec<Expect>, BagError> {
    r.messages(f)
        .map(|m| {
            m.map(|m| Expect {
                topic: m.channel.topic.clone(),
                log_ns: m.log_time_ns,
                seq: m.sequence,
                payload: m.data.to_vec(),
            })
        })
        .collect()
}

fn small_chunks() -> WriterOptions {
    WriterOptions { chunk_size_bytes: 8 * 1024, ..WriterOptions::default() }
}

#[test]
fn round_trip_preserves_every_message_in_order() {
    for compression in [
        Compression::None,
        Compression::Zstd { level: 1, threads: 0 },
        Compression::Zstd { level: -3, threads: 2 },
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rt.mcap");
        let written = write_bag(&path, 40, 3000, WriterOptions { compression, ..small_chunks() });
        let r = BagReader::open(&path).unwrap();
        let got = read_all(&r, &MessageFilter::default()).unwrap();
        assert_eq!(got, written, "{compression:?}");
        let ch: Vec<_> = r.channels().collect();
        assert_eq!(ch.len(), 2);
        let img = ch.iter().find(|c| c.topic.ends_with("image_raw")).unwrap();
        assert_eq!(img.type_name, "sensor_msgs/msg/Image");
        assert_eq!(img.schema_text, Image::type_info().schema_text);
        assert_eq!(img.type_hash.as_deref(), Some(Image::type_info().type_hash.as_str()));
    }
}

#[test]
fn summary_gives_counts_rates_and_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.mcap");
    write_bag(&path, 41, 3000, small_chunks());
    let r = BagReader::open(&path).unwrap();
    let info = r.info();
    assert_eq!(info.index_source, IndexSource::Summary);
    assert!(!info.recovered);
    assert_eq!(info.profile, "ros2");
    assert_eq!(info.library, format!("coax {}", env!("CARGO_PKG_VERSION")));
    assert_eq!(info.message_count, 41 + 11);
    assert_eq!(info.start_ns, Some(T0_NS));
    // The last message is the cloud written 1 µs after image 40.
    assert_eq!(info.end_ns, Some(T0_NS + 40 * 100_000_000 + 1_000));
    assert_eq!(info.duration_ns, 4_000_001_000);
    assert_eq!(info.compression, vec!["zstd".to_string()]);
    assert_eq!(info.file_size_bytes, std::fs::metadata(&path).unwrap().len());
    let img = info.topics.iter().find(|t| t.topic.ends_with("image_raw")).unwrap();
    assert_eq!(img.message_count, 41);
    assert!((img.rate_hz.unwrap() - 10.0).abs() < 1e-9, "{:?}", img.rate_hz);
    let pts = info.topics.iter().find(|t| t.topic == "/coax/points").unwrap();
    assert_eq!(pts.message_count, 11);
    assert_eq!(pts.first_ns, Some(T0_NS + 1_000));
    assert_eq!(pts.last_ns, Some(T0_NS + 40 * 100_000_000 + 1_000));
    assert!((pts.rate_hz.unwrap() - 2.5).abs() < 1e-9);
    // The same numbers from an independent reader of the summary.
    let bytes = std::fs::read(&path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    assert_eq!(info.chunk_count, s.chunk_indexes.len() as u64);
    assert!(info.chunk_count > 10, "small chunks expected, got {}", info.chunk_count);
    // A linear scan of the same file must agree with the summary.
    let scanned =
        BagReader::open_with(&path, &ReadOptions { mode: OpenMode::Recover, ..ReadOptions::default() })
            .unwrap()
            .info();
    assert_eq!(scanned.index_source, IndexSource::LinearScan);
    assert_eq!(scanned.topics, info.topics);
    assert_eq!(scanned.chunk_count, info.chunk_count);
    assert_eq!(scanned.recovery.unwrap().stopped_at, None);
}

#[test]
fn uncompressed_option_writes_plain_chunks() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("n.mcap");
    write_bag(&path, 8, 1000, WriterOptions { compression: Compression::None, ..small_chunks() });
    let info = BagReader::open(&path).unwrap().info();
    assert_eq!(info.compression, vec![String::new()]);
}

/// Golden check with the `mcap` crate's own reader: what the ros2 profile requires.
#[test]
fn file_follows_ros2_profile() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.mcap");
    write_bag(&path, 4, 100, WriterOptions::default());
    let bytes = std::fs::read(&path).unwrap();
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
    assert_eq!(&bytes[bytes.len() - 8..], b"\x89MCAP0\r\n");
    let mut header = None;
    let mut schemas = Vec::new();
    let mut channels = Vec::new();
    for rec in mcap::read::ChunkFlattener::new(&bytes).unwrap() {
        match rec.unwrap() {
            mcap::records::Record::Header(h) => header = Some(h),
            mcap::records::Record::Schema { header, data } => schemas.push((header, data.into_owned())),
            mcap::records::Record::Channel(c) => channels.push(c),
            _ => {}
        }
    }
    let header = header.unwrap();
    assert_eq!(header.profile, "ros2");
    assert_eq!(header.library, format!("coax {}", env!("CARGO_PKG_VERSION")));
    assert!(!schemas.is_empty());
    for (h, data) in &schemas {
        assert_eq!(h.encoding, "ros2msg");
        let text = std::str::from_utf8(data).unwrap();
        match h.name.as_str() {
            "sensor_msgs/msg/Image" => assert_eq!(text, Image::type_info().schema_text),
            "sensor_msgs/msg/PointCloud2" => {
                assert_eq!(text, PointCloud2::type_info().schema_text);
                assert!(text.contains("\nMSG: std_msgs/Header\n"), "{text}");
            }
            other => panic!("unexpected schema {other}"),
        }
    }
    // Channel records appear in the data section and again in the summary.
    channels.sort_by_key(|c| c.id);
    channels.dedup_by_key(|c| c.id);
    assert_eq!(channels.len(), 2);
    for c in &channels {
        assert_eq!(c.message_encoding, "cdr");
        assert_eq!(
            c.metadata.get("offered_qos_profiles").unwrap(),
            &offered_qos_profiles_yaml(&[QosProfile::default()])
        );
        let want = if c.topic == "/coax/points" {
            PointCloud2::type_info().type_hash.clone()
        } else {
            Image::type_info().type_hash.clone()
        };
        assert!(want.starts_with("RIHS01_"));
        assert_eq!(c.metadata.get("topic_type_hash").unwrap(), &want);
    }
    // Payloads are the CDR bytes as given (encapsulation header first).
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        assert_eq!(&m.unwrap().data[..4], &[0, 1, 0, 0]);
    }
}

/// Chunk records of a finished file, from the independent reader: (end offset, messages).
fn chunk_ends(bytes: &[u8]) -> Vec<(u64, u64)> {
    let s = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut v: Vec<(u64, u64)> = s
        .chunk_indexes
        .iter()
        .map(|ci| {
            let n = s.stream_chunk(bytes, ci).unwrap().count() as u64;
            (ci.chunk_start_offset + ci.chunk_length, n)
        })
        .collect();
    v.sort();
    v
}

fn recover(path: &Path) -> BagReader {
    BagReader::open_with(path, &ReadOptions { mode: OpenMode::Recover, ..ReadOptions::default() }).unwrap()
}

#[test]
fn truncation_at_many_offsets_recovers_every_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full.mcap");
    let written = write_bag(&full, 60, 2500, small_chunks());
    let bytes = std::fs::read(&full).unwrap();
    let ends = chunk_ends(&bytes);
    assert!(ends.len() >= 15);
    let mut cuts: Vec<usize> = (0..bytes.len()).step_by(613).collect();
    for &(e, _) in &ends {
        cuts.extend([e as usize - 1, e as usize, e as usize + 1]);
    }
    cuts.extend((bytes.len() - 120)..bytes.len());
    let cut_path = dir.path().join("cut.mcap");
    for cut in cuts {
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        // Strict refuses with an offset-naming error, never a panic.
        let e = BagReader::open(&cut_path).unwrap_err();
        let off = e.offset().unwrap_or_else(|| panic!("cut {cut}: {e}"));
        assert!(off <= cut as u64, "cut {cut}: offset {off} beyond file: {e}");
        if cut < 8 + 9 {
            continue; // not even a header: recovery has nothing to stand on
        }
        let r = recover(&cut_path);
        let expected_chunks = ends.iter().filter(|(e, _)| *e <= cut as u64).count();
        let expected_msgs: u64 = ends.iter().filter(|(e, _)| *e <= cut as u64).map(|x| x.1).sum();
        let info = r.info();
        assert!(info.recovered);
        assert_eq!(info.chunk_count as usize, expected_chunks, "cut {cut}");
        assert_eq!(info.message_count, expected_msgs, "cut {cut}");
        let rep = info.recovery.unwrap();
        let stop = rep.stopped_at.unwrap_or_else(|| panic!("cut {cut} reported complete"));
        assert!(stop.offset <= cut as u64, "cut {cut}: {stop:?}");
        // The messages recovered are exactly the first ones written.
        let got = read_all(&r, &MessageFilter::default()).unwrap();
        assert_eq!(got.len() as u64, expected_msgs);
        assert_eq!(got[..], written[..got.len()], "cut {cut}");
        // Auto falls back to the same recovery.
        let auto =
            BagReader::open_with(&cut_path, &ReadOptions { mode: OpenMode::Auto, ..ReadOptions::default() })
                .unwrap();
        assert_eq!(auto.info().message_count, expected_msgs);
    }
}

/// The writer still open = what `kill -9` leaves: closed chunks are on file, the open one is not.
#[test]
fn unfinished_writer_leaves_closed_chunks_readable() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let mut w = BagWriter::create(
        &path,
        WriterOptions {
            chunk_size_bytes: 1 << 30, // only the age limit closes chunks here
            max_chunk_age_ns: 1_000_000_000,
            compression: Compression::Zstd { level: 1, threads: 0 },
        },
    )
    .unwrap();
    let ch = w.add_channel(&spec::<PointCloud2>("/coax/points")).unwrap();
    // 25 messages at 10 Hz: chunks close at t = 1.0 s and 2.0 s; 0.4 s stay open.
    for i in 0..25u64 {
        w.write(ch, i as u32 + 1, T0_NS + i * 100_000_000, 0, &cloud_msg(i)).unwrap();
    }
    assert_eq!(w.stats().chunks_closed, 2);
    let snapshot = std::fs::read(&path).unwrap();
    let cut = dir.path().join("killed.mcap");
    std::fs::write(&cut, &snapshot).unwrap();
    let r = recover(&cut);
    let info = r.info();
    assert_eq!(info.chunk_count, 2);
    assert_eq!(info.message_count, 20);
    let seqs: Vec<u32> = r.messages(&MessageFilter::default()).map(|m| m.unwrap().sequence).collect();
    assert_eq!(seqs, (1..=20).collect::<Vec<_>>());
    // The timer path closes a chunk on a quiet topic.
    assert!(!w.flush_if_older(T0_NS + 2_500_000_000).unwrap());
    assert!(w.flush_if_older(T0_NS + 3_000_000_000).unwrap());
    let r = {
        std::fs::write(&cut, std::fs::read(&path).unwrap()).unwrap();
        recover(&cut)
    };
    assert_eq!(r.info().message_count, 25);
    w.finish().unwrap();
    assert_eq!(BagReader::open(&path).unwrap().info().message_count, 25);
}

const CHILD_ENV: &str = "COAX_BAG_KILL9_CHILD_PATH";

/// Helper run as a child process by `real_kill9_leaves_recoverable_file`; writes until killed.
/// Without the env variable it is a no-op (it is not a test of its own).
#[test]
fn kill9_child_writer_helper() {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        return;
    };
    let mut w =
        BagWriter::create(&path, WriterOptions { chunk_size_bytes: 64 * 1024, ..WriterOptions::default() })
            .unwrap();
    let ch = w.add_channel(&spec::<PointCloud2>("/coax/points")).unwrap();
    let mut i = 0u64;
    loop {
        w.write(ch, i as u32 + 1, T0_NS + i * 1_000_000, 0, &cloud_msg(i)).unwrap();
        i += 1;
        if i.is_multiple_of(1000) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
}

#[test]
fn real_kill9_leaves_recoverable_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("k.mcap");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "kill9_child_writer_helper", "--nocapture"])
        .env(CHILD_ENV, &path)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    while std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) < 2_000_000 {
        assert!(std::time::Instant::now() < deadline, "child wrote too little");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on unix
    child.wait().unwrap();
    let e = BagReader::open(&path).unwrap_err();
    assert!(matches!(e, BagError::Truncated { .. } | BagError::Corrupt { .. }), "{e}");
    let r = recover(&path);
    let info = r.info();
    assert!(info.chunk_count >= 2, "{info}");
    let rep = info.recovery.clone().unwrap();
    assert!(rep.stopped_at.is_some());
    assert!(rep.damage.is_empty(), "{rep:?}");
    let seqs: Vec<u32> = r.messages(&MessageFilter::default()).map(|m| m.unwrap().sequence).collect();
    assert_eq!(seqs.len() as u64, info.message_count);
    assert_eq!(seqs, (1..=seqs.len() as u32).collect::<Vec<_>>());
}

#[test]
fn corrupted_bytes_name_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("c.mcap");
    let written = write_bag(&full, 30, 2000, small_chunks());
    let bytes = std::fs::read(&full).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let bad = dir.path().join("bad.mcap");

    // Bad magic.
    let mut b = bytes.clone();
    b[1] = b'X';
    std::fs::write(&bad, &b).unwrap();
    match BagReader::open(&bad).unwrap_err() {
        BagError::Corrupt { offset: 0, reason } => assert!(reason.contains("not an MCAP")),
        e => panic!("{e}"),
    }

    // A byte inside a zstd chunk: the summary opens, reading that chunk fails at its offset.
    let ci = &s.chunk_indexes[3];
    let chunk3_msgs = s.stream_chunk(&bytes, ci).unwrap().count();
    let mut b = bytes.clone();
    let mid = (ci.chunk_start_offset + ci.chunk_length / 2) as usize;
    b[mid] ^= 0x5a;
    std::fs::write(&bad, &b).unwrap();
    let r = BagReader::open(&bad).unwrap();
    let e = read_all(&r, &MessageFilter::default()).unwrap_err();
    assert_eq!(e.offset(), Some(ci.chunk_start_offset), "{e}");
    // Recovery skips just that chunk and keeps the rest.
    let r = recover(&bad);
    let rep = r.recovery().unwrap().clone();
    assert_eq!(rep.damage.len(), 1, "{rep:?}");
    assert_eq!(rep.damage[0].offset, ci.chunk_start_offset);
    assert!(
        matches!(rep.damage[0].kind, DamageKind::CrcMismatch | DamageKind::Malformed),
        "{:?}",
        rep.damage[0]
    );
    // resumed at the next chunk (the damaged chunk's Message Index records are no use)
    assert_eq!(rep.damage[0].resumed_at, Some(s.chunk_indexes[4].chunk_start_offset));
    assert_eq!(rep.stopped_at, None);
    let got = read_all(&r, &MessageFilter::default()).unwrap();
    assert_eq!(got.len(), written.len() - chunk3_msgs);
    assert!(got.iter().all(|m| written.contains(m)));

    // A byte in the summary: CRC mismatch reported at the summary start.
    let footer = mcap::read::footer(&bytes).unwrap();
    let mut b = bytes.clone();
    b[footer.summary_start as usize + 20] ^= 0xff;
    std::fs::write(&bad, &b).unwrap();
    match BagReader::open(&bad).unwrap_err() {
        BagError::CrcMismatch { offset, what, .. } => {
            assert_eq!(offset, footer.summary_start);
            assert_eq!(what, "summary");
        }
        e => panic!("{e}"),
    }

    // A chunk length field overwritten with the unfinished-chunk placeholder in a file cut at
    // the summary: recovery names it and resumes at the next chunk.
    let mut b = bytes[..footer.summary_start as usize].to_vec();
    let at = s.chunk_indexes[2].chunk_start_offset as usize;
    b[at + 1..at + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    std::fs::write(&bad, &b).unwrap();
    let r = recover(&bad);
    let rep = r.recovery().unwrap().clone();
    assert_eq!(rep.damage.len(), 1, "{rep:?}");
    assert_eq!(rep.damage[0].offset, at as u64);
    assert_eq!(rep.damage[0].kind, DamageKind::CorruptLength, "{:?}", rep.damage[0]);
    assert_eq!(rep.damage[0].resumed_at, Some(s.chunk_indexes[3].chunk_start_offset));
    assert_eq!(rep.stopped_at.unwrap().kind, DamageKind::Truncated);
    assert_eq!(r.info().chunk_count as usize, s.chunk_indexes.len() - 1);
}

fn open_all_modes_and_read(path: &Path) {
    for mode in [OpenMode::Strict, OpenMode::Recover, OpenMode::Auto] {
        let opts = ReadOptions { mode, max_chunk_bytes: 16 << 20 };
        match BagReader::open_with(path, &opts) {
            Ok(r) => {
                let _ = r.info().to_string();
                for m in r.messages(&MessageFilter::default()) {
                    if let Err(e) = m {
                        assert!(e.offset().is_some(), "{e}");
                        break;
                    }
                }
            }
            Err(e) => assert!(e.offset().is_some(), "{e}"),
        }
    }
}

mod proptests {
    use super::*;
    use proptest::prelude::*;

    fn small_bag() -> Vec<u8> {
        let mut w = BagWriter::new(Cursor::new(Vec::new()), "mem", small_chunks()).unwrap();
        let ch = w.add_channel(&spec::<PointCloud2>("/coax/points")).unwrap();
        for i in 0..40u64 {
            w.write(ch, i as u32, T0_NS + i, T0_NS + i, &cloud_msg(i)).unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn garbage_never_panics(tail in proptest::collection::vec(any::<u8>(), 0..4096),
                                with_magic in any::<bool>()) {
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("g.mcap");
            let mut b = if with_magic { b"\x89MCAP0\r\n".to_vec() } else { Vec::new() };
            b.extend_from_slice(&tail);
            std::fs::write(&p, &b).unwrap();
            open_all_modes_and_read(&p);
        }

        #[test]
        fn mutated_bags_never_panic(flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
                                    cut in any::<prop::sample::Index>()) {
            let mut b = small_bag();
            for (i, v) in flips {
                let k = i.index(b.len());
                b[k] = v;
            }
            let keep = cut.index(b.len() + 1).max(b.len() / 2);
            b.truncate(keep);
            let dir = tempfile::tempdir().unwrap();
            let p = dir.path().join("m.mcap");
            std::fs::write(&p, &b).unwrap();
            open_all_modes_and_read(&p);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// issue 14 (finding 3, "Bags"): recovery past damage, errors that say what is wrong, verify

/// Where the chunks of a finished bag are and what they hold, from the independent `mcap`
/// crate reader (not ours).
struct Layout {
    /// Per chunk in file order: record byte range and its messages.
    chunks: Vec<(std::ops::Range<usize>, Vec<Expect>)>,
    /// Channel id → index of the chunk holding its Channel record.
    defined_in: std::collections::BTreeMap<u16, usize>,
    /// Topic → channel id.
    channel_of: std::collections::BTreeMap<String, u16>,
    summary_start: usize,
}

fn layout(bytes: &[u8]) -> Layout {
    let s = mcap::Summary::read(bytes).unwrap().unwrap();
    let mut cis = s.chunk_indexes.clone();
    cis.sort_by_key(|c| c.chunk_start_offset);
    let chunks = cis
        .iter()
        .map(|ci| {
            let msgs = s
                .stream_chunk(bytes, ci)
                .unwrap()
                .map(|m| {
                    let m = m.unwrap();
                    Expect {
                        topic: m.channel.topic.clone(),
                        log_ns: m.log_time,
                        seq: m.sequence,
                        payload: m.data.to_vec(),
                    }
                })
                .collect();
            let start = ci.chunk_start_offset as usize;
            (start..start + ci.chunk_length as usize, msgs)
        })
        .collect();
    let mut defined_in = std::collections::BTreeMap::new();
    let mut i = 0;
    for rec in mcap::read::LinearReader::new(bytes).unwrap() {
        if let mcap::records::Record::Chunk { header, data } = rec.unwrap() {
            for r in mcap::read::ChunkReader::new(header, &data).unwrap() {
                if let mcap::records::Record::Channel(c) = r.unwrap() {
                    defined_in.entry(c.id).or_insert(i);
                }
            }
            i += 1;
        }
    }
    assert_eq!(i, cis.len());
    let channel_of = s.channels.values().map(|c| (c.topic.clone(), c.id)).collect();
    let summary_start = mcap::read::footer(bytes).unwrap().summary_start as usize;
    Layout { chunks, defined_in, channel_of, summary_start }
}

fn recover_all(path: &Path) -> (BagReader, Vec<Expect>) {
    let r = recover(path);
    let got = read_all(&r, &MessageFilter::default()).unwrap();
    (r, got)
}

/// Finding 3a: one zeroed chunk in the middle no longer stops `--recover`; the chunks after
/// it are found again (the summary's chunk index locates them).
#[test]
fn r14_zeroed_chunk_in_the_middle_loses_only_that_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("z.mcap");
    let written = write_bag(&path, 60, 2500, small_chunks());
    let orig = std::fs::read(&path).unwrap();
    let l = layout(&orig);
    let mid = l.chunks.len() / 2;
    let (range, lost) = l.chunks[mid].clone();
    let mut b = orig.clone();
    b[range.clone()].fill(0);
    std::fs::write(&path, &b).unwrap();
    let (r, got) = recover_all(&path);
    let want: Vec<Expect> = written.iter().filter(|m| !lost.contains(m)).cloned().collect();
    assert!(want.len() >= 41, "{} messages after the damage", want.len());
    assert_eq!(got, want);
    let rep = r.recovery().unwrap();
    assert_eq!(rep.stopped_at, None, "{rep:?}");
    assert_eq!(rep.damage.len(), 1, "{rep:?}");
    assert_eq!(rep.damage[0].offset, range.start as u64);
    assert_eq!(rep.damage[0].kind, DamageKind::BadOpcode);
    assert_eq!(rep.damage[0].resumed_at, Some(l.chunks[mid + 1].0.start as u64));
    assert!(rep.summary_used);
    assert_eq!(rep.chunks_recovered as usize, l.chunks.len() - 1);
    // The same without the summary (file cut before it): the byte scan finds the next chunk.
    std::fs::write(&path, &b[..l.summary_start]).unwrap();
    let (r, got) = recover_all(&path);
    assert_eq!(got, want);
    let rep = r.recovery().unwrap();
    assert!(!rep.summary_used);
    assert_eq!(rep.damage[0].resumed_at, Some(l.chunks[mid + 1].0.start as u64));
    assert_eq!(rep.stopped_at.as_ref().unwrap().kind, DamageKind::Truncated);
}

/// Finding 3b: a zeroed magic does not stop recovery; with the first chunk (which holds the
/// Channel records) zeroed too, the summary's copies name the channels.
#[test]
fn r14_zeroed_magic_and_first_chunk_still_recover_every_intact_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.mcap");
    let written = write_bag(&path, 40, 2500, small_chunks());
    let orig = std::fs::read(&path).unwrap();
    let l = layout(&orig);
    assert!(l.defined_in.values().all(|&i| i == 0), "{:?}", l.defined_in);
    let mut b = orig.clone();
    b[..8].fill(0);
    std::fs::write(&path, &b).unwrap();
    match BagReader::open(&path).unwrap_err() {
        BagError::Corrupt { offset: 0, reason } => assert!(reason.contains("not an MCAP"), "{reason}"),
        e => panic!("{e}"),
    }
    let (r, got) = recover_all(&path);
    assert_eq!(got, written, "all {} messages", written.len());
    let rep = r.recovery().unwrap();
    assert_eq!(rep.damage.len(), 1);
    assert_eq!((rep.damage[0].offset, rep.damage[0].kind), (0, DamageKind::BadMagic));
    assert_eq!(r.profile(), "ros2");

    // first chunk gone as well
    b[l.chunks[0].0.clone()].fill(0);
    std::fs::write(&path, &b).unwrap();
    let (r, got) = recover_all(&path);
    let want: Vec<Expect> = written.iter().filter(|m| !l.chunks[0].1.contains(m)).cloned().collect();
    assert_eq!(got, want);
    assert_eq!(r.recovery().unwrap().messages_orphaned, 0);
    // and the summary gone too: the later chunks are intact but nothing names their channels;
    // their messages are counted, not returned and not silently lost
    let mut c = b.clone();
    c[l.summary_start..].fill(0);
    std::fs::write(&path, &c).unwrap();
    let (r, got) = recover_all(&path);
    assert!(got.is_empty());
    let rep = r.recovery().unwrap();
    assert_eq!(rep.messages_orphaned as usize, want.len(), "{rep:?}");
    assert!(rep.damage.iter().any(|d| d.kind == DamageKind::UnknownChannel));
}

/// Finding 3c: a damaged length field is reported as a corrupt length at the record's offset,
/// not as "bag truncated … claims 11936128518288058223 bytes".
#[test]
fn r14_corrupt_length_is_named_with_its_offset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("l.mcap");
    let written = write_bag(&path, 30, 2000, small_chunks());
    let orig = std::fs::read(&path).unwrap();
    let l = layout(&orig);
    let at = l.chunks[2].0.start;
    let mut b = orig.clone();
    b[at + 1..at + 9].copy_from_slice(&11936128518288058223u64.to_le_bytes());
    std::fs::write(&path, &b).unwrap();
    // The summary opens; reading the chunk names the length.
    let r = BagReader::open(&path).unwrap();
    let e = read_all(&r, &MessageFilter::default()).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, BagError::CorruptLength { offset, .. } if offset == at as u64), "{e}");
    assert!(text.contains(&format!("byte offset {at}")) && text.contains("corrupt length"), "{text}");
    assert!(!text.contains("truncated"), "{text}");
    // In a file cut right after that chunk (no end magic, nothing valid after it): still a
    // corrupt length, as the value is above any record size the reader accepts.
    std::fs::write(&path, &b[..l.chunks[3].0.start]).unwrap();
    let r = recover(&path);
    let stop = r.recovery().unwrap().stopped_at.clone().unwrap();
    assert_eq!((stop.offset, stop.kind), (at as u64, DamageKind::CorruptLength), "{stop:?}");
    assert!(stop.reason.contains("reader limit"), "{}", stop.reason);
    // Recovery names it and goes on.
    std::fs::write(&path, &b).unwrap();
    let (r, got) = recover_all(&path);
    let want: Vec<Expect> = written.iter().filter(|m| !l.chunks[2].1.contains(m)).cloned().collect();
    assert_eq!(got, want);
    let d = &r.recovery().unwrap().damage;
    assert_eq!(d.len(), 1, "{d:?}");
    assert_eq!((d[0].offset, d[0].kind), (at as u64, DamageKind::CorruptLength));
    // A length that still fits the file but disagrees with the chunk's own fields.
    let mut c = orig.clone();
    let len = u64::from_le_bytes(c[at + 1..at + 9].try_into().unwrap());
    c[at + 1..at + 9].copy_from_slice(&(len + 3).to_le_bytes());
    std::fs::write(&path, &c).unwrap();
    let (r, got) = recover_all(&path);
    assert_eq!(got, want);
    let d = &r.recovery().unwrap().damage;
    assert_eq!((d[0].offset, d[0].kind), (at as u64, DamageKind::CorruptLength), "{d:?}");
    assert!(d[0].reason.contains("fields need"), "{}", d[0].reason);
}

/// Finding 3d: an empty file is an error in every mode that does not suggest recovery.
#[test]
fn r14_empty_file_does_not_suggest_recovery() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.mcap");
    std::fs::write(&path, b"").unwrap();
    for mode in [OpenMode::Strict, OpenMode::Recover, OpenMode::Auto] {
        let e = BagReader::open_with(&path, &ReadOptions { mode, ..ReadOptions::default() }).unwrap_err();
        assert!(matches!(e, BagError::Empty { .. }), "{mode:?}: {e}");
        let text = e.to_string();
        assert!(text.contains("empty (0 bytes)") && !text.contains("recovery"), "{text}");
    }
    assert!(matches!(coax_bag::verify(&path, &ReadOptions::default()), Err(BagError::Empty { .. })));
    // A file that is not MCAP at all: recovery finds nothing and says so.
    std::fs::write(&path, b"definitely not a bag, just some text of reasonable length").unwrap();
    let e = BagReader::open_with(&path, &ReadOptions { mode: OpenMode::Recover, ..ReadOptions::default() })
        .unwrap_err();
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
}

/// Truncated and CRC errors keep their kinds apart (the third kind the issue names).
#[test]
fn r14_truncation_and_crc_mismatch_are_told_apart() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("k.mcap");
    write_bag(&path, 30, 2000, WriterOptions { compression: Compression::None, ..small_chunks() });
    let orig = std::fs::read(&path).unwrap();
    let l = layout(&orig);
    let (range, _) = l.chunks[1].clone();
    // a payload byte of an uncompressed chunk: decodes, but the CRC differs
    let mut b = orig.clone();
    b[range.end - 5] ^= 0x01;
    std::fs::write(&path, &b).unwrap();
    let r = BagReader::open(&path).unwrap();
    let e = read_all(&r, &MessageFilter::default()).unwrap_err();
    assert!(
        matches!(e, BagError::CrcMismatch { offset, what: "chunk", .. } if offset == range.start as u64),
        "{e}"
    );
    // cut inside that chunk: truncated at its offset
    std::fs::write(&path, &orig[..range.end - 5]).unwrap();
    let r = recover(&path);
    let stop = r.recovery().unwrap().stopped_at.clone().unwrap();
    assert_eq!((stop.offset, stop.kind), (range.start as u64, DamageKind::Truncated), "{stop:?}");
    assert!(stop.reason.contains("claims") && stop.reason.contains("remain"), "{}", stop.reason);
}

#[test]
fn verify_passes_a_clean_bag_and_names_every_damaged_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("v.mcap");
    let written = write_bag(&path, 40, 2500, small_chunks());
    let orig = std::fs::read(&path).unwrap();
    let l = layout(&orig);
    let rep = coax_bag::verify(&path, &ReadOptions::default()).unwrap();
    assert!(rep.is_ok(), "{rep}");
    assert_eq!(rep.chunks.len(), l.chunks.len());
    assert!(rep.chunks.iter().all(|c| c.crc_checked && c.problem.is_none()));
    assert_eq!(rep.messages_intact as usize, written.len());
    assert_eq!(rep.data_section_crc, coax_bag::CrcCheck::Matched);
    assert_eq!(rep.summary, coax_bag::SummaryState::Intact);
    assert!(rep.complete);
    assert!(rep.to_string().contains("Result:      OK"), "{rep}");

    // Two damaged chunks: `info` reads the summary and does not see them, verify does.
    let mut b = orig.clone();
    for k in [1, 4] {
        let r = &l.chunks[k].0;
        b[r.start + r.len() / 2] ^= 0x40;
    }
    std::fs::write(&path, &b).unwrap();
    let info = BagReader::open(&path).unwrap().info();
    assert_eq!(info.message_count as usize, written.len());
    let rep = coax_bag::verify(&path, &ReadOptions::default()).unwrap();
    assert!(!rep.is_ok());
    let bad: Vec<u64> = rep.chunks.iter().filter(|c| c.problem.is_some()).map(|c| c.offset).collect();
    assert_eq!(bad, vec![l.chunks[1].0.start as u64, l.chunks[4].0.start as u64], "{rep}");
    assert_eq!(rep.chunks_intact as usize, l.chunks.len() - 2);
    let lost = l.chunks[1].1.len() + l.chunks[4].1.len();
    assert_eq!(rep.messages_intact as usize, written.len() - lost);
    assert_eq!(rep.data_section_crc, coax_bag::CrcCheck::NotChecked);
    assert!(rep.to_string().contains(&format!("Problem:     byte {}", l.chunks[1].0.start)), "{rep}");

    // A Message Index entry pointing nowhere: chunks are fine, the index and data CRC are not.
    let mut c = orig.clone();
    let mi = l.chunks[2].0.end; // the chunk's first Message Index record
    assert_eq!(c[mi], 0x07);
    let entry_offset = mi + 9 + 2 + 4 + 8;
    c[entry_offset] ^= 0x01;
    std::fs::write(&path, &c).unwrap();
    let rep = coax_bag::verify(&path, &ReadOptions::default()).unwrap();
    assert!(rep.chunks.iter().all(|c| c.problem.is_none()), "{rep}");
    let kinds: Vec<DamageKind> = rep.problems.iter().map(|p| p.kind).collect();
    assert!(kinds.contains(&DamageKind::IndexMismatch), "{rep}");
    assert!(kinds.contains(&DamageKind::CrcMismatch), "{rep}");
    assert_eq!(rep.data_section_crc, coax_bag::CrcCheck::Mismatch);

    // A flipped summary byte.
    let mut c = orig.clone();
    c[l.summary_start + 30] ^= 0x08;
    std::fs::write(&path, &c).unwrap();
    let rep = coax_bag::verify(&path, &ReadOptions::default()).unwrap();
    assert_eq!(rep.summary, coax_bag::SummaryState::Damaged);
    assert_eq!(rep.problems[0].offset, l.summary_start as u64, "{rep}");
    assert_eq!(rep.problems[0].kind, DamageKind::CrcMismatch);
}

/// One way of damaging a file.
#[derive(Debug, Clone)]
enum Mutation {
    Zero {
        at: usize,
        len: usize,
    },
    Flip {
        at: usize,
        xor: u8,
    },
    Truncate {
        len: usize,
    },
    /// A chunk's length field overwritten with a random value.
    ChunkLength {
        chunk: usize,
        value: u64,
    },
    /// One whole chunk record zeroed.
    ZeroChunk {
        chunk: usize,
    },
}

fn random_mutation(rng: &mut Pcg64, len: usize, l: &Layout) -> Mutation {
    let n = l.chunks.len();
    match rng.random_range(0..100) {
        0..30 => {
            let z = match rng.random_range(0..3) {
                0 => rng.random_range(1..16),
                1 => rng.random_range(16..512),
                _ => rng.random_range(512..8192),
            };
            Mutation::Zero { at: rng.random_range(0..len), len: z }
        }
        30..60 => Mutation::Flip { at: rng.random_range(0..len), xor: rng.random_range(1..=255) },
        60..70 => Mutation::Truncate { len: rng.random_range(0..len) },
        70..80 => Mutation::ChunkLength {
            chunk: rng.random_range(0..n),
            value: match rng.random_range(0..3) {
                0 => rng.random(),
                1 => u64::MAX,
                _ => rng.random_range(0..1 << 20),
            },
        },
        80..88 => Mutation::Zero { at: 0, len: 8 },
        _ => Mutation::ZeroChunk { chunk: rng.random_range(0..n) },
    }
}

fn apply(b: &mut Vec<u8>, m: &Mutation, l: &Layout) {
    match *m {
        Mutation::Zero { at, len } => {
            let end = (at + len).min(b.len());
            if at < end {
                b[at..end].fill(0);
            }
        }
        Mutation::Flip { at, xor } => {
            if at < b.len() {
                b[at] ^= xor;
            }
        }
        Mutation::Truncate { len } => b.truncate(len.min(b.len())),
        Mutation::ChunkLength { chunk, value } => {
            let at = l.chunks[chunk].0.start + 1;
            if at + 8 <= b.len() {
                b[at..at + 8].copy_from_slice(&value.to_le_bytes());
            }
        }
        Mutation::ZeroChunk { chunk } => {
            let r = l.chunks[chunk].0.clone();
            let end = r.end.min(b.len());
            if r.start < end {
                b[r.start..end].fill(0);
            }
        }
    }
}

/// The mutation test: real bags, corrupted at random places (seeded), opened in every
/// mode. Every chunk whose bytes are untouched must come back whole in recovery — all of its
/// messages — unless nothing intact names its channels, in which case its messages are
/// counted as orphaned; nothing that was not written may come back; `verify` must flag every
/// changed file and pass every intact chunk; nothing may panic. Soak runs:
/// `COAX_BAG_MUTATION_SEED=N COAX_BAG_MUTATION_TRIALS=M` (default seed 14, 200 trials per bag).
#[test]
fn r14_mutation_every_intact_chunk_is_recovered() {
    let env = |k: &str, d: u64| std::env::var(k).ok().and_then(|v| v.parse().ok()).unwrap_or(d);
    let seed = env("COAX_BAG_MUTATION_SEED", 14);
    let trials_per_bag = env("COAX_BAG_MUTATION_TRIALS", 200) as usize;
    let dir = tempfile::tempdir().unwrap();
    let configs = [
        ("zstd, 8 KiB chunks", 60, 2500, small_chunks()),
        (
            "uncompressed, 8 KiB chunks",
            60,
            2500,
            WriterOptions { compression: Compression::None, ..small_chunks() },
        ),
        ("zstd, 2 KiB chunks", 80, 700, WriterOptions { chunk_size_bytes: 2048, ..WriterOptions::default() }),
    ];
    let mut rng = Pcg64::seed_from_u64(seed);
    let (mut files, mut intact_chunks, mut expected_msgs, mut recovered_msgs, mut orphaned) = (0, 0, 0, 0, 0);
    let (mut damaged_chunks, mut changed_files) = (0, 0);
    for (name, n, img, opts) in configs {
        let src = dir.path().join("src.mcap");
        let written = write_bag(&src, n, img, opts);
        let orig = std::fs::read(&src).unwrap();
        let l = layout(&orig);
        assert!(l.chunks.len() >= 10, "{name}: {} chunks", l.chunks.len());
        let mut all: Vec<&Expect> = written.iter().collect();
        all.sort_by_key(|m| (m.log_ns, m.topic.clone()));
        for trial in 0..trials_per_bag {
            let mut b = orig.clone();
            let muts: Vec<Mutation> =
                (0..rng.random_range(1..=3)).map(|_| random_mutation(&mut rng, orig.len(), &l)).collect();
            for m in &muts {
                apply(&mut b, m, &l);
            }
            let what = format!("{name}, seed {seed}, trial {trial}: {muts:?}");
            let path = dir.path().join(format!("t{trial}.mcap"));
            std::fs::write(&path, &b).unwrap();
            let untouched = |r: &std::ops::Range<usize>| r.end <= b.len() && b[r.clone()] == orig[r.clone()];
            let summary_intact = b.len() == orig.len() && untouched(&(l.summary_start..orig.len() - 8));
            let named = |topic: &str| {
                let id = l.channel_of[topic];
                summary_intact || untouched(&l.chunks[l.defined_in[&id]].0)
            };
            let outcome = std::panic::catch_unwind(|| {
                // strict and auto: an error naming an offset, or a reader
                open_all_modes_and_read(&path);
                let r = BagReader::open_with(
                    &path,
                    &ReadOptions { mode: OpenMode::Recover, ..ReadOptions::default() },
                );
                let verify = coax_bag::verify(&path, &ReadOptions::default());
                (
                    r.map(|r| {
                        let got = read_all(&r, &MessageFilter::default());
                        (r.recovery().cloned(), got)
                    }),
                    verify,
                )
            });
            let (r, verify) = match outcome {
                Ok(o) => o,
                Err(_) => {
                    let keep = std::env::temp_dir().join("coax_mutation_panic.mcap");
                    std::fs::write(&keep, &b).unwrap();
                    panic!("{what}: panicked; file kept at {}", keep.display());
                }
            };
            files += 1;
            let must: Vec<&Expect> = l
                .chunks
                .iter()
                .filter(|(r, _)| untouched(r))
                .flat_map(|(_, m)| m.iter())
                .filter(|m| named(&m.topic))
                .collect();
            let intact_total: usize =
                l.chunks.iter().filter(|(r, _)| untouched(r)).map(|(_, m)| m.len()).sum();
            intact_chunks += l.chunks.iter().filter(|(r, _)| untouched(r)).count();
            damaged_chunks += l.chunks.iter().filter(|(r, _)| !untouched(r)).count();
            expected_msgs += must.len();
            match r {
                Ok((rep, got)) => {
                    let got = got.unwrap_or_else(|e| panic!("{what}: reading recovered messages: {e}"));
                    let rep = rep.unwrap();
                    for m in &must {
                        assert!(
                            got.contains(m),
                            "{what}: lost {} seq {} of an intact chunk; {rep:?}",
                            m.topic,
                            m.seq
                        );
                    }
                    for g in &got {
                        assert!(
                            written.contains(g),
                            "{what}: recovered a message that was never written: {g:?}"
                        );
                    }
                    let mut uniq = got.clone();
                    uniq.dedup();
                    assert_eq!(uniq.len(), got.len(), "{what}: duplicates");
                    assert!(got.windows(2).all(|w| w[0].log_ns <= w[1].log_ns), "{what}: out of order");
                    assert!(
                        got.len() as u64 + rep.messages_orphaned >= intact_total as u64,
                        "{what}: {} returned + {} orphaned < {intact_total} in intact chunks",
                        got.len(),
                        rep.messages_orphaned
                    );
                    assert_eq!(rep.messages_recovered as usize, got.len(), "{what}");
                    recovered_msgs += got.len();
                    orphaned += rep.messages_orphaned as usize;
                }
                // Recovery may refuse only a file in which nothing of MCAP is left.
                Err(e) => assert!(must.is_empty() && intact_total == 0, "{what}: recovery failed: {e}"),
            }
            let rep = verify.unwrap_or_else(|e| panic!("{what}: verify failed: {e}"));
            if b != orig {
                changed_files += 1;
                assert!(!rep.is_ok(), "{what}: verify passed a changed file");
            } else {
                assert!(rep.is_ok(), "{what}: verify failed an unchanged file: {rep}");
            }
            for (r, _) in l.chunks.iter().filter(|(r, _)| untouched(r)) {
                let c = rep.chunks.iter().find(|c| c.offset == r.start as u64);
                assert!(
                    c.is_some_and(|c| c.problem.is_none() && c.crc_checked),
                    "{what}: verify does not pass the intact chunk at {}: {c:?}",
                    r.start
                );
            }
            std::fs::remove_file(&path).unwrap();
        }
    }
    eprintln!(
        "mutation test (seed {seed}): {files} corrupted files ({changed_files} changed), {intact_chunks} intact and \
         {damaged_chunks} damaged chunks; {expected_msgs} messages of intact chunks on named channels, \
         {recovered_msgs} messages recovered in all, {orphaned} counted as orphaned"
    );
    assert!(expected_msgs > 50 * trials_per_bag && damaged_chunks > 2 * trials_per_bag, "too little covered");
}

fn sample<'a>(topic: &'a str, payload: &'a [u8], t: u64, seq: i64) -> Sample<'a> {
    let ti = PointCloud2::type_info();
    Sample {
        topic,
        type_name: ti.ros_name,
        type_hash: Some(&ti.type_hash),
        schema_text: &ti.schema_text,
        payload,
        recv_time_ns: t,
        source_time_ns: t - 10,
        sequence: seq,
        publisher_gid: [1; 16],
    }
}

#[test]
fn recorder_creates_channels_on_first_sight() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.mcap");
    let mut rec = Recorder::new(BagWriter::create(&path, WriterOptions::default()).unwrap());
    rec.set_topic_qos("/b", QosProfile::sensor_data());
    let p = cloud_msg(1);
    for i in 0..10u64 {
        if i != 4 {
            // sequence number 5 of /a never arrives
            rec.record(&sample("/a", &p, T0_NS + i * 1000, i as i64 + 1)).unwrap();
        }
        if i.is_multiple_of(2) {
            rec.record(&sample("/b", &p, T0_NS + i * 1000 + 1, i as i64 / 2 + 1)).unwrap();
        }
    }
    // Same topic, different type: a second channel, not mislabelled data.
    let img = image_msg(0, &mut Pcg64::seed_from_u64(1), 10);
    let ti = Image::type_info();
    rec.record(&Sample {
        type_name: ti.ros_name,
        type_hash: Some(&ti.type_hash),
        schema_text: &ti.schema_text,
        publisher_gid: [2; 16],
        ..sample("/a", &img, T0_NS + 20_000, 99)
    })
    .unwrap();
    let a = &rec.counters()["/a"];
    assert_eq!(
        (a.messages, a.missing, a.publishers),
        (10, 1, 2),
        "a second publisher's first sample is no gap"
    );
    assert_eq!((rec.counters()["/b"].messages, rec.counters()["/b"].missing), (5, 0));
    assert!(!rec.tick(T0_NS + 30_000).unwrap());
    rec.finish([("note".to_string(), "kept".to_string())].into()).unwrap();
    // the bag states its loss in a Metadata record, read here with the mcap crate's own reader
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::read::Summary::read(&bytes).unwrap().unwrap();
    let loss: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|i| mcap::read::metadata(&bytes, i).unwrap())
        .filter(|m| m.name == coax_bag_recorder::LOSS_METADATA)
        .collect();
    assert_eq!(loss.len(), 1);
    assert_eq!(loss[0].metadata["/a/missing"], "1");
    assert_eq!(loss[0].metadata["/a/messages"], "10");
    assert_eq!(loss[0].metadata["/b/missing"], "0");
    assert_eq!(loss[0].metadata["note"], "kept");
    let r = BagReader::open(&path).unwrap();
    let info = r.info();
    assert_eq!(info.topics.len(), 3);
    assert_eq!(info.message_count, 15);
    let b = r.channels().find(|c| c.topic == "/b").unwrap();
    assert!(b.metadata["offered_qos_profiles"].contains("best_effort"));
    let first = r.messages(&MessageFilter::default()).next().unwrap().unwrap();
    assert_eq!(first.publish_time_ns, T0_NS - 10);
    assert_eq!(first.sequence, 1);
    let types: Vec<_> =
        info.topics.iter().filter(|t| t.topic == "/a").map(|t| t.type_name.as_str()).collect();
    assert!(types.contains(&"sensor_msgs/msg/Image") && types.contains(&"sensor_msgs/msg/PointCloud2"));
}

#[test]
fn player_plans_relative_timing_windows_and_loops() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("play.mcap");
    let written = write_bag(&path, 20, 100, small_chunks());
    let r = BagReader::open(&path).unwrap();

    // rate 2: delays are bag offsets halved.
    let ev: Vec<_> =
        plan(&r, &PlayOptions { rate: 2.0, ..PlayOptions::default() }).unwrap().map(|e| e.unwrap()).collect();
    assert_eq!(ev.len(), written.len());
    for (e, w) in ev.iter().zip(&written) {
        assert_eq!(e.delay_ns, (w.log_ns - T0_NS) / 2);
        assert_eq!(e.topic(), w.topic);
        assert_eq!(&e.payload[..], &w.payload[..]);
        assert!(e.type_hash().unwrap().starts_with("RIHS01_"));
    }

    // start 0.5 s, duration 0.3 s, images only: messages at 0.5..=0.8 s, delays from 0.
    let ev: Vec<_> = plan(
        &r,
        &PlayOptions {
            topics: vec!["/coax/camera/nir/image_raw".into()],
            start_s: 0.5,
            duration_s: Some(0.3),
            ..PlayOptions::default()
        },
    )
    .unwrap()
    .map(|e| e.unwrap())
    .collect();
    let d: Vec<u64> = ev.iter().map(|e| e.delay_ns).collect();
    assert_eq!(d, vec![0, 100_000_000, 200_000_000, 300_000_000]);
    assert_eq!(ev[0].log_time_ns, T0_NS + 500_000_000);
    assert!(ev.iter().all(|e| e.type_name() == "sensor_msgs/msg/Image"));

    // loop: second pass continues one mean gap after the first pass ends.
    let ev: Vec<_> = plan(
        &r,
        &PlayOptions {
            topics: vec!["/coax/camera/nir/image_raw".into()],
            loop_playback: true,
            ..PlayOptions::default()
        },
    )
    .unwrap()
    .take(45)
    .map(|e| e.unwrap())
    .collect();
    assert_eq!(ev[19].delay_ns, 1_900_000_000);
    assert_eq!(ev[20].iteration, 1);
    assert_eq!(ev[20].delay_ns, 2_000_000_000);
    assert_eq!(ev[44].iteration, 2);
    assert_eq!(ev[44].delay_ns, 4_000_000_000 + 400_000_000);

    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        let e = plan(&r, &PlayOptions { rate: bad, ..PlayOptions::default() });
        assert!(matches!(e, Err(BagError::InvalidOption { name: "rate", .. })));
    }
    // An empty window ends (even with loop) instead of spinning.
    let mut p =
        plan(&r, &PlayOptions { start_s: 100.0, loop_playback: true, ..PlayOptions::default() }).unwrap();
    assert!(p.next().is_none());
}
