//! The thin-link encoders against independent decoders: `tests/python/compressed_check.py`
//! decodes every stream with rosbags (CDR), Pillow (PNG, JPEG) and its own RVL decoder written
//! from the published algorithm, and compares each with the uncompressed 32FC1 / rgb8 image.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use coax_compress::{DepthCodec, compressed_depth, jpeg_rgb, png16_depth};
use coax_msgs::encode;
use coax_msgs::image::{float32, rgb8};
use coax_msgs::std_msgs::Header;
use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn python() -> PathBuf {
    std::env::var("COAX_PYTHON").map(PathBuf::from).unwrap_or_else(|_| workspace().join(".venv/bin/python"))
}

#[test]
fn python_decoders_read_every_stream_back() {
    let (w, h) = (173u32, 61u32);
    // surfaces at 0.3–3 m, holes, and the values the quantizer clips: negative, beyond 65.535 m
    let depth: Vec<f32> = (0..w * h)
        .map(|i| {
            let (u, v) = ((i % w) as f32, (i / w) as f32);
            match i % 97 {
                0 => f32::NAN,
                1 => -0.5,
                2 => 70.0,
                3 => 0.0004,
                _ if u < 60.0 => 0.3 + 0.01 * v + 0.0003 * u,
                _ if (u - 120.0).hypot(v - 30.0) < 20.0 => 0.8 + 0.00123 * u,
                _ => 3.0 - 0.001 * v,
            }
        })
        .collect();
    let rgb: Vec<u8> = (0..w * h * 3)
        .map(|i| {
            let p = i / 3;
            let (u, v, c) = (p % w, p / w, i % 3);
            (u + 2 * v + 50 * c).min(255) as u8
        })
        .collect();
    let header = Header::new(1_700_000_000_123_456_789, "coax_optical_frame");
    let dir = tempfile::tempdir().unwrap();
    let put =
        |name: &str, bytes: Vec<u8>| std::fs::write(dir.path().join(format!("{name}.cdr")), bytes).unwrap();
    put("depth", encode(&float32(header.clone(), w, h, &depth)));
    let color = rgb8(header.clone(), w, h, rgb);
    put("color", encode(&color));
    put(
        "compressed_depth_png",
        encode(&compressed_depth(header.clone(), w, h, &depth, DepthCodec::Png { level: 1 }).unwrap()),
    );
    put(
        "compressed_depth_rvl",
        encode(&compressed_depth(header.clone(), w, h, &depth, DepthCodec::Rvl).unwrap()),
    );
    put("depth_png", encode(&png16_depth(header.clone(), w, h, &depth, 6).unwrap()));
    put("color_jpeg", encode(&jpeg_rgb(&color, 90).unwrap()));
    let out = Command::new(python())
        .arg(workspace().join("tests/python/compressed_check.py"))
        .arg(dir.path())
        .output()
        .expect("run the Python checker (tests/run.sh creates .venv)");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.contains("all checks passed"),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!("{stdout}");
}
