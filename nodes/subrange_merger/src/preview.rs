//! What people look at: colour-mapped depth PNGs (side by side with the RGB image) and the cloud
//! as an ASCII PLY. Written from the products the merger already built, never recomputed.

use coax_msgs::sensor_msgs::PointCloud2;
use std::io::Write as _;
use std::path::Path;

/// Depth over `range_m` in Turbo (near = blue, far = red; [`coax_compress::colormap`], the map
/// the browser viewer uses too), grey = no depth.
pub fn depth_colormap(depth: &[f32], w: usize, h: usize, range_m: (f32, f32)) -> image::RgbImage {
    let mut img = image::RgbImage::new(w as u32, h as u32);
    for (i, &z) in depth.iter().enumerate().take(w * h) {
        let c = coax_compress::colormap::depth_rgb(z, range_m);
        img.put_pixel((i % w) as u32, (i / w) as u32, image::Rgb(c));
    }
    img
}

/// Depth (colour-mapped over `range_m`) and, when `rgb` holds `w × h × 3` bytes, the RGB image
/// beside it.
pub fn depth_rgb_preview(
    depth: &[f32],
    rgb: Option<&[u8]>,
    w: usize,
    h: usize,
    range_m: (f32, f32),
) -> image::RgbImage {
    let d = depth_colormap(depth, w, h, range_m);
    let Some(rgb) = rgb.filter(|c| c.len() == w * h * 3) else { return d };
    let rgb = &rgb_for_viewing(rgb);
    let mut img = image::RgbImage::new(2 * w as u32, h as u32);
    for (x, y, px) in d.enumerate_pixels() {
        img.put_pixel(x, y, *px);
        let i = (y as usize * w + x as usize) * 3;
        img.put_pixel(w as u32 + x, y, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
    }
    img
}

/// An `rgb8` image balanced and exposed for a person to look at (the published RGB stays as
/// the camera took it): grey-world white balance (each channel's mean to the grey mean, gains
/// within 0.5–2, so a scene that really is one colour is not turned grey), then one gain so
/// that the 99th percentile of luminance sits at 235 (at most 8×: a dim scene becomes visible,
/// a black frame stays black, nothing already bright is pushed into clipping).
pub fn rgb_for_viewing(rgb: &[u8]) -> Vec<u8> {
    let n = rgb.len() / 3;
    if n == 0 {
        return rgb.to_vec();
    }
    let mut sum = [0f64; 3];
    for px in rgb.chunks_exact(3) {
        for c in 0..3 {
            sum[c] += f64::from(px[c]);
        }
    }
    let mean = sum.map(|s| s / n as f64);
    let grey = (mean[0] + mean[1] + mean[2]) / 3.0;
    if grey < 0.5 {
        return rgb.to_vec();
    }
    let wb = mean.map(|m| if m > 0.0 { (grey / m).clamp(0.5, 2.0) } else { 1.0 });
    let mut hist = [0usize; 256];
    for px in rgb.chunks_exact(3) {
        let y = 0.2126 * f64::from(px[0]) * wb[0]
            + 0.7152 * f64::from(px[1]) * wb[1]
            + 0.0722 * f64::from(px[2]) * wb[2];
        hist[(y.round() as usize).min(255)] += 1;
    }
    let (mut seen, mut p99) = (0usize, 255usize);
    for (level, &count) in hist.iter().enumerate() {
        seen += count;
        if seen as f64 >= 0.99 * n as f64 {
            p99 = level;
            break;
        }
    }
    let exposure = (235.0 / (p99.max(1) as f64)).clamp(1.0, 8.0);
    rgb.chunks_exact(3)
        .flat_map(|px| {
            (0..3).map(move |c| (f64::from(px[c]) * wb[c] * exposure).round().clamp(0.0, 255.0) as u8)
        })
        .collect()
}

/// ASCII PLY of the points of an organized x, y, z, rgb float32 cloud that have depth.
pub fn write_ply(path: &Path, c: &PointCloud2) -> std::io::Result<()> {
    let step = c.point_step as usize;
    if step < 16 {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("point_step {step} is too small for x, y, z, rgb float32"),
        ));
    }
    let f32_at = |p: &[u8], o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
    let pts: Vec<&[u8]> = c.data.chunks_exact(step).filter(|p| f32_at(p, 8).is_finite()).collect();
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        f,
        "ply\nformat ascii 1.0\ncomment coax cloud in coax_optical_frame (z forward, x right, y down), metres\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        pts.len()
    )?;
    for p in pts {
        let rgb = f32_at(p, 12).to_bits();
        writeln!(
            f,
            "{:.5} {:.5} {:.5} {} {} {}",
            f32_at(p, 0),
            f32_at(p, 4),
            f32_at(p, 8),
            (rgb >> 16) & 255,
            (rgb >> 8) & 255,
            rgb & 255
        )?;
    }
    f.into_inner().map_err(|e| e.into_error())?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::rgb_for_viewing;

    #[test]
    fn a_dim_tinted_frame_comes_out_neutral_and_visible() {
        // a grey card under dim, warm light: R > G > B, everything below 50 (within the 8× gain)
        let px = [48u8, 32, 16];
        let rgb: Vec<u8> = std::iter::repeat_n(px, 100).flatten().collect();
        let out = rgb_for_viewing(&rgb);
        let (r, g, b) = (out[0], out[1], out[2]);
        assert!(r.abs_diff(g) <= 2 && g.abs_diff(b) <= 2, "not neutral: {r} {g} {b}");
        assert!((200..=240).contains(&g), "not exposed for viewing: {g}");
    }

    #[test]
    fn bright_frames_and_black_frames_are_left_alone() {
        // neutral and already exposed (99th percentile at 240): nothing to do
        let bright: Vec<u8> = (0..300).map(|i| (i / 3 % 5 * 10 + 200) as u8).collect();
        assert_eq!(rgb_for_viewing(&bright), bright, "a bright neutral frame was changed");
        let black = vec![0u8; 300];
        assert_eq!(rgb_for_viewing(&black), black);
    }
}
