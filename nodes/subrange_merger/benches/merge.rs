//! Criterion benchmarks: fusing three sub-range maps and building the organized XYZRGB cloud at
//! NIR resolution (1024 × 544), against a plain copy of the same bytes (the bandwidth floor).

use coax_merge::{DepthMap, Merger, MergerConfig, PinholeModel, points_from_depth};
use coax_msgs::std_msgs::Header;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let (w, h) = (1024usize, 544usize);
    let mut merger = Merger::new(MergerConfig::default());
    for s in 0..3u8 {
        // Overlapping coverage: each sub-range holds depth on 60 % of the pixels, NaN elsewhere.
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                if (i / 7 + usize::from(s) * 3) % 5 < 3 {
                    0.5 + 0.5 * f32::from(s) + (i % w) as f32 * 1e-4
                } else {
                    f32::NAN
                }
            })
            .collect();
        let sigma = vec![0.002 * (1.0 + f32::from(s)); w * h];
        merger
            .push(DepthMap { subrange: s, stamp_ns: 0, width: w, height: h, depth_m: depth, sigma_m: sigma })
            .expect("push");
    }
    let rgb = vec![128u8; w * h * 3];
    let fused = merger.fuse().expect("fuse");
    c.bench_function("fuse_3_subranges", |b| b.iter(|| black_box(&merger).fuse()));
    c.bench_function("cloud_xyzrgb_organized", |b| {
        b.iter(|| {
            points_from_depth(
                Header::new(0, "coax_optical_frame"),
                black_box(&fused.depth_m),
                &rgb,
                w,
                h,
                &PinholeModel::CONTRACT_V1,
            )
        })
    });
    let bytes = vec![1u8; w * h * 16];
    c.bench_function("memory_copy_cloud_bytes", |b| b.iter(|| black_box(&bytes).clone()));
}

criterion_group!(merge, benches);
criterion_main!(merge);
