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
    let mut img = image::RgbImage::new(2 * w as u32, h as u32);
    for (x, y, px) in d.enumerate_pixels() {
        img.put_pixel(x, y, *px);
        let i = (y as usize * w + x as usize) * 3;
        img.put_pixel(w as u32 + x, y, image::Rgb([rgb[i], rgb[i + 1], rgb[i + 2]]));
    }
    img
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
