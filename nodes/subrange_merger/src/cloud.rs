//! Organized XYZRGB point clouds from depth (REP-103 optical frame: z forward, x right, y down,
//! origin at the stop), coloured from the co-registered RGB channel.

use coax_msgs::sensor_msgs::{PointCloud2, PointField};
use coax_msgs::std_msgs::Header;

/// Pinhole model of the NIR/RGB grid (pixel centres at u + 0.5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PinholeModel {
    /// focal length, pixels
    pub fx_px: f64,
    /// focal length, pixels
    pub fy_px: f64,
    /// principal point, pixels
    pub cx_px: f64,
    /// principal point, pixels
    pub cy_px: f64,
}

impl PinholeModel {
    /// Contract v1 (DESIGN.md §5): f = 19.387 mm at 11 µm → 1762.5 px, principal point (512, 272).
    pub const CONTRACT_V1: Self = Self { fx_px: 1762.5, fy_px: 1762.5, cx_px: 512.0, cy_px: 272.0 };
}

/// Bytes per point: x, y, z, rgb as float32.
pub const POINT_STEP: usize = 16;

/// Pack 8-bit RGB the way PCL and RViz read an `rgb` float32 field (0x00RRGGBB bits).
pub fn pack_rgb(r: u8, g: u8, b: u8) -> f32 {
    f32::from_bits((u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b))
}

/// Scalar reference: organized cloud (height × width), NaN x/y/z where depth is NaN.
pub fn points_from_depth(
    header: Header,
    depth_m: &[f32],
    rgb: &[u8],
    width: usize,
    height: usize,
    model: &PinholeModel,
) -> PointCloud2 {
    assert_eq!(depth_m.len(), width * height, "depth size");
    assert_eq!(rgb.len(), width * height * 3, "rgb size");
    let mut data = vec![0u8; width * height * POINT_STEP];
    let inv_fx = (1.0 / model.fx_px) as f32;
    let inv_fy = (1.0 / model.fy_px) as f32;
    // Per-column and per-row ray slopes, computed once.
    let xs: Vec<f32> = (0..width).map(|u| ((u as f64 + 0.5 - model.cx_px) as f32) * inv_fx).collect();
    let ys: Vec<f32> = (0..height).map(|v| ((v as f64 + 0.5 - model.cy_px) as f32) * inv_fy).collect();
    for (v, (row_out, (row_z, row_rgb))) in data
        .chunks_exact_mut(width * POINT_STEP)
        .zip(depth_m.chunks_exact(width).zip(rgb.chunks_exact(width * 3)))
        .enumerate()
    {
        let ry = ys[v];
        for (u, (p, (&z, c))) in
            row_out.chunks_exact_mut(POINT_STEP).zip(row_z.iter().zip(row_rgb.chunks_exact(3))).enumerate()
        {
            let (x, y, zz) =
                if z.is_finite() { (xs[u] * z, ry * z, z) } else { (f32::NAN, f32::NAN, f32::NAN) };
            p[0..4].copy_from_slice(&x.to_le_bytes());
            p[4..8].copy_from_slice(&y.to_le_bytes());
            p[8..12].copy_from_slice(&zz.to_le_bytes());
            p[12..16].copy_from_slice(&pack_rgb(c[0], c[1], c[2]).to_le_bytes());
        }
    }
    let field = |name: &str, offset: u32| PointField {
        name: name.into(),
        offset,
        datatype: PointField::FLOAT32,
        count: 1,
    };
    PointCloud2 {
        header,
        height: height as u32,
        width: width as u32,
        fields: vec![field("x", 0), field("y", 4), field("z", 8), field("rgb", 12)],
        is_bigendian: false,
        point_step: POINT_STEP as u32,
        row_step: (width * POINT_STEP) as u32,
        data,
        is_dense: false,
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn principal_ray_and_corner_points() {
        let m = PinholeModel { fx_px: 100.0, fy_px: 100.0, cx_px: 1.5, cy_px: 0.5 };
        let depth = [2.0, 1.0, f32::NAN];
        let rgb = [255, 0, 0, 0, 255, 0, 1, 2, 3];
        let c = points_from_depth(Header::new(0, "coax_optical_frame"), &depth, &rgb, 3, 1, &m);
        let f =
            |i: usize, o: usize| f32::from_le_bytes(c.data[i * 16 + o..i * 16 + o + 4].try_into().unwrap());
        // pixel 1 centre (1.5, 0.5) is the principal point: on the optical axis
        assert_eq!((f(1, 0), f(1, 4), f(1, 8)), (0.0, 0.0, 1.0));
        // pixel 0 centre x = 0.5: one pixel left → x = −z/fx
        assert!((f(0, 0) + 0.02).abs() < 1e-7 && f(0, 8) == 2.0);
        assert!(f(2, 0).is_nan() && f(2, 8).is_nan());
        assert_eq!(f(0, 12).to_bits(), 0x00ff0000);
        assert_eq!(c.row_step, 48);
        assert!(!c.is_dense);
    }
}
