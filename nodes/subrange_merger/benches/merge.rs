//! Criterion benchmarks: fusing three sub-range maps at the estimator's cell resolution (stride 4
//! on the 1024 × 544 NIR grid), expanding the fused map to the published NIR-resolution depth and
//! σ images, and building the organized XYZRGB cloud, against a plain copy of the cloud's bytes
//! (the bandwidth floor). `merge_and_cloud_total` is everything the merger does per output.

use coax_msgs::coax_msgs::SubrangeDepth;
use coax_msgs::image::float32;
use coax_msgs::std_msgs::Header;
use coax_subrange_merger::{Merger, MergerConfig, PinholeModel, points_from_fused};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn benches(c: &mut Criterion) {
    let (w, h, stride) = (1024usize, 544usize, 4usize);
    let (cols, rows) = (w / stride, h / stride);
    let mut merger = Merger::new(MergerConfig::default());
    let mut no_edge_test = Merger::new(MergerConfig { edge_max_slope_deg: 0.0, ..MergerConfig::default() });
    for s in 0..3u8 {
        // Overlapping coverage: each sub-range holds depth on 60 % of the cells, NaN elsewhere.
        let depth: Vec<f32> = (0..cols * rows)
            .map(|i| {
                if (i / 7 + usize::from(s) * 3) % 5 < 3 {
                    0.5 + 0.5 * f32::from(s) + (i % cols) as f32 * 1e-4
                } else {
                    f32::NAN
                }
            })
            .collect();
        let sigma = vec![0.002 * (1.0 + f32::from(s)); cols * rows];
        let geometry = (w as u32, h as u32, stride as u16);
        let map =
            SubrangeDepth::from_cells(Header::new(0, "coax_optical_frame"), s, geometry, &depth, &sigma);
        merger.push(&map).expect("push");
        no_edge_test.push(&map).expect("push");
    }
    let rgb = vec![128u8; w * h * 3];
    let fused = merger.fuse().expect("fuse");
    let header = || Header::new(0, "coax_optical_frame");
    // the sub-ranges interleave every 7 cells at 0.5, 1.0 and 1.5 m: edges everywhere, the edge
    // test's worst case
    c.bench_function("fuse_3_subranges_cells", |b| b.iter(|| black_box(&merger).fuse()));
    c.bench_function("fuse_3_subranges_cells_without_edge_test", |b| {
        b.iter(|| black_box(&no_edge_test).fuse())
    });
    c.bench_function("depth_and_sigma_images", |b| {
        b.iter(|| {
            let f = black_box(&fused);
            (f.depth_msg(header()), f.sigma_msg(header()))
        })
    });
    c.bench_function("cloud_xyzrgb_organized", |b| {
        b.iter(|| points_from_fused(header(), black_box(&fused), &rgb, &PinholeModel::CONTRACT_V1))
    });
    c.bench_function("merge_and_cloud_total", |b| {
        b.iter(|| {
            let f = black_box(&merger).fuse().expect("fuse");
            let (d, s) = (f.depth_msg(header()), f.sigma_msg(header()));
            let p = points_from_fused(header(), &f, &rgb, &PinholeModel::CONTRACT_V1);
            (d, s, p)
        })
    });
    c.bench_function("depth_image_via_f32_plane", |b| {
        b.iter(|| float32(header(), w as u32, h as u32, &black_box(&fused).depth_image()))
    });
    let bytes = vec![1u8; w * h * 16];
    c.bench_function("memory_copy_cloud_bytes", |b| b.iter(|| black_box(&bytes).clone()));
}

criterion_group!(merge, benches);
criterion_main!(merge);
