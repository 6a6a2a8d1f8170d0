//! Sustained record throughput versus the raw write speed of the same disk, in one run.
//!
//! Cases (all end with fsync, so page-cache speed does not flatter anyone):
//! - `disk_raw`: one `File::write_all` of the same payload bytes, concatenated, + fsync.
//! - `bag/<compression>`: `BagWriter` with the recorder's chunking, then `finish` + fsync.
//!
//! Payloads: `coax_msgs/RawFrame` 2048×1088 mono16 (≈4.46 MB) with realistic content — a smooth
//! scene with shot-like noise in the low bits, 10-bit samples — because zstd on zeros would be
//! meaningless; and ≈200 B PointCloud2 messages. Files go to `$COAX_BENCH_DIR` (default: the
//! system temp dir); point it at the recording disk to measure that disk.
//!
//! Run: `cargo bench -p coax-bag --bench record`. Messages/s = MB/s ÷ message size (printed).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use coax_bag::{BagWriter, ChannelSpec, Compression, QosProfile, WriterOptions};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::sensor_msgs::{Image, PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{RosMessage, encode};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

const W: usize = 2048;
const H: usize = 1088;
const FRAMES_PER_ITER: usize = 24;
const SMALL_PER_ITER: usize = 20_000;

fn raw_frame(i: u64, rng: &mut Pcg64) -> Vec<u8> {
    let mut data = Vec::with_capacity(W * H * 2);
    for y in 0..H {
        for x in 0..W {
            // Smooth scene (vignetted gradient + stripes like a projected pattern) plus
            // noise of a few LSBs: roughly what a 10-bit sensor delivers.
            let base = 300.0
                + 250.0 * ((x as f32 * 0.01 + i as f32 * 0.3).sin() * 0.5 + 0.5)
                + 150.0 * (y as f32 / H as f32);
            let noise: f32 = (rng.random::<f32>() + rng.random::<f32>() - 1.0) * 24.0;
            let v = (base + noise).clamp(0.0, 1023.0) as u16;
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    encode(&RawFrame {
        header: Header::new(1_700_000_000_000_000_000 + i, "coax_optical_frame"),
        sequence: i,
        subrange: 0,
        lens_power_dpt: 2.0,
        lens_settled: true,
        pattern_id: 3,
        pattern_shift: 1,
        exposure_us: 800.0,
        mosaic: "RGBN".into(),
        bit_depth: 10,
        image: Image {
            header: Header::new(1_700_000_000_000_000_000 + i, "coax_optical_frame"),
            height: H as u32,
            width: W as u32,
            encoding: "mono16".into(),
            is_bigendian: 0,
            step: (W * 2) as u32,
            data,
        },
    })
}

fn small_msg(i: u64, rng: &mut Pcg64) -> Vec<u8> {
    let data: Vec<u8> = (0..12 * 10).map(|_| rng.random()).collect();
    encode(&PointCloud2 {
        header: Header::new(1_700_000_000_000_000_000 + i, "coax_optical_frame"),
        height: 1,
        width: 10,
        fields: ["x", "y", "z"]
            .iter()
            .enumerate()
            .map(|(k, c)| PointField { name: (*c).into(), offset: 4 * k as u32, datatype: 7, count: 1 })
            .collect(),
        is_bigendian: false,
        point_step: 12,
        row_step: 120,
        data,
        is_dense: true,
    })
}

fn bench_dir() -> PathBuf {
    std::env::var_os("COAX_BENCH_DIR").map(PathBuf::from).unwrap_or_else(std::env::temp_dir)
}

/// The same bytes the bag gets, concatenated, so the baseline is the disk and not syscalls.
fn concat(payloads: &[Vec<u8>], count: usize) -> Vec<u8> {
    (0..count).flat_map(|i| payloads[i % payloads.len()].iter().copied()).collect()
}

fn write_raw(path: &Path, bytes: &[u8]) {
    let mut f = File::create(path).unwrap();
    f.write_all(bytes).unwrap();
    f.sync_all().unwrap();
}

fn write_bag<M: RosMessage>(
    path: &Path,
    payloads: &[Vec<u8>],
    count: usize,
    compression: Compression,
    period_ns: u64,
) {
    let mut w = BagWriter::create(path, WriterOptions { compression, ..WriterOptions::default() }).unwrap();
    let ti = M::type_info();
    let ch = w
        .add_channel(&ChannelSpec {
            topic: "/coax/bench".into(),
            type_name: ti.ros_name.into(),
            schema_text: ti.schema_text.clone(),
            type_hash: Some(ti.type_hash.clone()),
            qos: vec![QosProfile::sensor_data()],
        })
        .unwrap();
    for i in 0..count {
        let t = 1_700_000_000_000_000_000 + i as u64 * period_ns;
        w.write(ch, i as u32, t, t, &payloads[i % payloads.len()]).unwrap();
    }
    let buf = w.finish().unwrap();
    buf.into_inner().unwrap().sync_all().unwrap();
}

fn cases() -> Vec<(&'static str, Compression)> {
    vec![
        ("none", Compression::None),
        ("zstd-fast3_t2", Compression::Zstd { level: -3, threads: 2 }),
        ("zstd1_t0", Compression::Zstd { level: 1, threads: 0 }),
        ("zstd1_t2", Compression::Zstd { level: 1, threads: 2 }),
        ("zstd3_t2", Compression::Zstd { level: 3, threads: 2 }),
    ]
}

fn bench(c: &mut Criterion) {
    let dir = tempfile::tempdir_in(bench_dir()).unwrap();
    let mut rng = Pcg64::seed_from_u64(42);
    // 4 distinct frames, cycled: keeps generation out of the timing without letting zstd
    // see identical consecutive frames (its window is far smaller than a frame anyway).
    let frames: Vec<Vec<u8>> = (0..4).map(|i| raw_frame(i, &mut rng)).collect();
    let frame_bytes = frames[0].len();
    let small: Vec<Vec<u8>> = (0..1024).map(|i| small_msg(i, &mut rng)).collect();
    let small_bytes = small.iter().map(Vec::len).sum::<usize>() / small.len();
    eprintln!("frame payload {frame_bytes} B, small payload {small_bytes} B, dir {}", dir.path().display());
    // Compression ratio of the frame content, for the record.
    let z = zstd::bulk::compress(&frames[0], 1).unwrap();
    eprintln!("zstd level 1 ratio on one frame: {:.2}", frame_bytes as f64 / z.len() as f64);

    let mut g = c.benchmark_group("frames_4.5MB");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(8))
        .throughput(Throughput::Bytes((frame_bytes * FRAMES_PER_ITER) as u64));
    let p = dir.path().join("frames");
    let raw = concat(&frames, FRAMES_PER_ITER);
    g.bench_function("disk_raw", |b| b.iter(|| write_raw(&p, &raw)));
    for (name, comp) in cases() {
        g.bench_with_input(BenchmarkId::new("bag", name), &comp, |b, &comp| {
            b.iter(|| write_bag::<RawFrame>(&p, &frames, FRAMES_PER_ITER, comp, 5_880_000))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("small_200B");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .throughput(Throughput::Bytes((small_bytes * SMALL_PER_ITER) as u64));
    let p = dir.path().join("small");
    let raw = concat(&small, SMALL_PER_ITER);
    g.bench_function("disk_raw", |b| b.iter(|| write_raw(&p, &raw)));
    for (name, comp) in cases() {
        g.bench_with_input(BenchmarkId::new("bag", name), &comp, |b, &comp| {
            b.iter(|| write_bag::<PointCloud2>(&p, &small, SMALL_PER_ITER, comp, 100_000))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
