//! Criterion benchmarks of the thin-link encoders on one frame of the sensor's size (1024 × 544):
//! compressedDepth PNG (levels 1 and 6) and RVL, the Foxglove 16-bit PNG, and JPEG of the RGB
//! image, each against the raw product's bytes. The depth map is smooth surfaces at 0.5–2 m with
//! 10 % of the pixels missing (what the five-object scene looks like); the RGB image is shaded
//! with mild noise. Each bench prints its output size once (bytes per frame; the time per frame is
//! criterion's).

use coax_compress::{DepthCodec, compressed_depth, jpeg_rgb, png16_depth};
use coax_msgs::image::rgb8;
use coax_msgs::std_msgs::Header;
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

const W: usize = 1024;
const H: usize = 544;

fn depth_frame() -> Vec<f32> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut noise = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    (0..W * H)
        .map(|i| {
            let (u, v) = ((i % W) as f32, (i / W) as f32);
            let n = noise();
            if n < 0.1 {
                f32::NAN
            } else if (u - 300.0).hypot(v - 270.0) < 120.0 {
                0.6 + 0.0004 * v + 0.002 * n
            } else if u > 600.0 && u < 900.0 {
                1.1 + 0.0002 * u + 0.003 * n
            } else {
                1.9 + 0.0001 * v + 0.004 * n
            }
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let depth = depth_frame();
    let header = || Header::new(0, "coax_optical_frame");
    let raw_depth_bytes = W * H * 4;
    let cases = [
        ("compressed_depth_png_level1", Some(DepthCodec::Png { level: 1 })),
        ("compressed_depth_png_level6", Some(DepthCodec::Png { level: 6 })),
        ("compressed_depth_rvl", Some(DepthCodec::Rvl)),
        ("depth_png16_level1", None),
    ];
    for (name, codec) in cases {
        let run = || match codec {
            Some(codec) => compressed_depth(header(), W as u32, H as u32, black_box(&depth), codec),
            None => png16_depth(header(), W as u32, H as u32, black_box(&depth), 1),
        };
        let bytes = run().map(|m| m.data.len()).unwrap_or(0);
        println!(
            "{name}: {bytes} bytes per frame (32FC1 image: {raw_depth_bytes} bytes, ratio {:.1})",
            raw_depth_bytes as f64 / bytes.max(1) as f64
        );
        c.bench_function(name, |b| b.iter(run));
    }
    let rgb: Vec<u8> = (0..W * H * 3)
        .map(|i| {
            let p = i / 3;
            let (u, v) = (p % W, p / W);
            ((u / 4 + v / 3 + (i % 3) * 40 + (p * 2_654_435_761) % 7) % 256) as u8
        })
        .collect();
    let img = rgb8(header(), W as u32, H as u32, rgb);
    for q in [60u8, 80, 95] {
        let name = format!("jpeg_rgb_quality{q}");
        let bytes = jpeg_rgb(&img, q).map(|m| m.data.len()).unwrap_or(0);
        println!("{name}: {bytes} bytes per frame (rgb8 image: {} bytes)", W * H * 3);
        c.bench_function(&name, |b| b.iter(|| jpeg_rgb(black_box(&img), q)));
    }
}

criterion_group!(encode, benches);
criterion_main!(encode);
