//! Scenes: analytic objects and depth maps in the camera's optical frame, ray cast per NIR pixel.
//!
//! Frame: `coax_optical_frame` — origin at the stop, x right, y down, z forward (metres). A pixel
//! ray is `t·(x_n, y_n, 1)` with `x_n = (u + 0.5 − cx)/fx`, so the ray parameter at a hit *is*
//! the depth z along the optical axis. Objects compose with occlusion (nearest hit wins).
//!
//! Each object has a pose (position + XYZ Euler rotation, applied as `Rz·Ry·Rx`), an optional
//! linear motion (`pose(t) = pose0 + t·rate`), and a material with separate visible (RGB) and NIR
//! albedo, optionally modulated by a solid texture in the object's local coordinates (so it
//! sticks to the surface when the object moves).
//!
//! TOML schema (`config/scenes/*.toml`): see `flat_1m.toml` and [`ObjectDesc`]. Parse errors and
//! validation errors name the file, the line and the field.

use crate::error::{Result, SimError, spanned_error, toml_error};
use glam::{DMat3, DVec3};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// Surface texture (multiplies albedo by `1 + contrast·t(p)`, `t ∈ [−1, 1]`, then clamps to [0, 1]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Texture {
    /// `cos(2π x/period)` along local x (and the mean with y when `crossed`).
    Sine {
        /// Period (m).
        period_m: f64,
        /// Contrast.
        contrast: f64,
        /// Also along local y.
        crossed: bool,
    },
    /// 3-D checker of cell size `period_m/2` (±1).
    Checker {
        /// Period of the checker (two cells).
        period_m: f64,
        /// Contrast.
        contrast: f64,
    },
    /// Trilinear value noise on a lattice of `period_m`, deterministic in `seed`.
    Noise {
        /// Lattice spacing.
        period_m: f64,
        /// Contrast.
        contrast: f64,
        /// Seed.
        seed: u64,
    },
}

/// Which albedo channels a texture modulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TextureChannels {
    /// NIR and RGB.
    #[default]
    Both,
    /// NIR only (invisible ink: RGB gives no hint).
    Nir,
    /// RGB only.
    Rgb,
}

/// Surface reflectance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// NIR (810 nm) albedo 0..1.
    pub nir_albedo: f64,
    /// Visible albedo per channel 0..1.
    pub rgb_albedo: [f64; 3],
    /// Optional texture.
    pub texture: Option<Texture>,
    /// Channels the texture applies to.
    pub texture_channels: TextureChannels,
}

impl Material {
    /// Uniform grey matte material.
    pub fn matte(albedo: f64) -> Self {
        Self {
            nir_albedo: albedo,
            rgb_albedo: [albedo; 3],
            texture: None,
            texture_channels: TextureChannels::Both,
        }
    }
}

fn hash3(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    // splitmix64 of the lattice coordinates: deterministic, platform-independent.
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

impl Texture {
    /// Texture value in [−1, 1] at a local point.
    pub fn value(&self, p: DVec3) -> f64 {
        use std::f64::consts::TAU;
        match *self {
            Texture::Sine { period_m, crossed, .. } => {
                let a = (TAU * p.x / period_m).cos();
                if crossed { 0.5 * (a + (TAU * p.y / period_m).cos()) } else { a }
            }
            Texture::Checker { period_m, .. } => {
                let c = 2.0 / period_m;
                let s = (p.x * c).floor() + (p.y * c).floor() + (p.z * c).floor();
                if (s as i64).rem_euclid(2) == 0 { 1.0 } else { -1.0 }
            }
            Texture::Noise { period_m, seed, .. } => {
                let q = p / period_m;
                let (i, f) = (q.floor(), q - q.floor());
                let s = f * f * (DVec3::splat(3.0) - 2.0 * f); // smoothstep
                let (x, y, z) = (i.x as i64, i.y as i64, i.z as i64);
                let l = |a: f64, b: f64, t: f64| a + t * (b - a);
                let c = |dx, dy, dz| hash3(seed, x + dx, y + dy, z + dz);
                let x00 = l(c(0, 0, 0), c(1, 0, 0), s.x);
                let x10 = l(c(0, 1, 0), c(1, 1, 0), s.x);
                let x01 = l(c(0, 0, 1), c(1, 0, 1), s.x);
                let x11 = l(c(0, 1, 1), c(1, 1, 1), s.x);
                l(l(x00, x10, s.y), l(x01, x11, s.y), s.z)
            }
        }
    }

    fn contrast(&self) -> f64 {
        match *self {
            Texture::Sine { contrast, .. }
            | Texture::Checker { contrast, .. }
            | Texture::Noise { contrast, .. } => contrast,
        }
    }
}

/// A rigid pose: `world = rotation · local + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position (m).
    pub position_m: DVec3,
    /// XYZ Euler angles (deg), applied as Rz·Ry·Rx.
    pub rotation_deg: DVec3,
}

impl Pose {
    fn matrix(&self) -> DMat3 {
        let r = self.rotation_deg * (std::f64::consts::PI / 180.0);
        DMat3::from_rotation_z(r.z) * DMat3::from_rotation_y(r.y) * DMat3::from_rotation_x(r.x)
    }
}

/// Linear motion of a pose.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    /// Velocity (m/s).
    pub velocity_m_per_s: DVec3,
    /// Euler-angle rates (deg/s).
    pub angular_velocity_deg_per_s: DVec3,
}

/// A depth map in the camera frame (z along the axis, any resolution, sampled nearest).
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width of the maps.
    pub width: usize,
    /// Height of the maps.
    pub height: usize,
    /// Depth (m), NaN where 0 in the PNG.
    pub depth_m: Vec<f32>,
    /// RGB albedo 0..1.
    pub rgb: Vec<[f32; 3]>,
    /// NIR albedo 0..1.
    pub nir: Vec<f32>,
}

/// Geometry of an object in its local frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// The local z = 0 plane, normal +z; `half_size_m = None` means unbounded.
    Plane {
        /// Half extent along local x and y.
        half_size_m: Option<[f64; 2]>,
    },
    /// Axis-aligned box centred at the origin.
    Box {
        /// Half extents.
        half_size_m: DVec3,
    },
    /// Sphere centred at the origin.
    Sphere {
        /// Radius.
        radius_m: f64,
    },
    /// Capped cylinder along local z, centred at the origin.
    Cylinder {
        /// Radius.
        radius_m: f64,
        /// Half length.
        half_length_m: f64,
    },
    /// Depth map in the camera frame (ignores pose and motion).
    DepthMap(Box<DepthMap>),
}

/// One object.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// Geometry.
    pub shape: Shape,
    /// Pose at t = 0.
    pub pose: Pose,
    /// Optional motion.
    pub motion: Option<Motion>,
    /// Material.
    pub material: Material,
}

/// A scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Name.
    pub name: String,
    /// Objects.
    pub objects: Vec<SceneObject>,
}

/// What the ray cast found for every NIR pixel (row-major, NIR resolution).
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSample {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Depth along the optical axis (m), NaN = no surface.
    pub depth_m: Vec<f32>,
    /// NIR albedo (0 where no surface).
    pub nir_albedo: Vec<f32>,
    /// RGB albedo.
    pub rgb_albedo: Vec<[f32; 3]>,
    /// cos(angle between ray and surface normal), for co-axial illumination.
    pub cos_incidence: Vec<f32>,
}

struct Hit {
    t: f64,
    local: DVec3,
    normal_local: DVec3,
}

impl Shape {
    /// Nearest hit with t > 0 of the local ray `o + t·d`.
    fn intersect(&self, o: DVec3, d: DVec3) -> Option<Hit> {
        const EPS: f64 = 1e-9;
        match self {
            Shape::Plane { half_size_m } => {
                if d.z.abs() < EPS {
                    return None;
                }
                let t = -o.z / d.z;
                let p = o + t * d;
                let inside = half_size_m.is_none_or(|h| p.x.abs() <= h[0] && p.y.abs() <= h[1]);
                (t > EPS && inside).then_some(Hit { t, local: p, normal_local: DVec3::Z })
            }
            Shape::Sphere { radius_m } => {
                let b = o.dot(d);
                let c = o.length_squared() - radius_m * radius_m;
                let a = d.length_squared();
                let disc = b * b - a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let t = [(-b - sq) / a, (-b + sq) / a].into_iter().find(|&t| t > EPS)?;
                let p = o + t * d;
                Some(Hit { t, local: p, normal_local: p / *radius_m })
            }
            Shape::Box { half_size_m: h } => {
                let inv = DVec3::ONE / d;
                let t0 = (-*h - o) * inv;
                let t1 = (*h - o) * inv;
                let tmin = t0.min(t1);
                let tmax = t0.max(t1);
                let t_near = tmin.max_element();
                let t_far = tmax.min_element();
                if t_near > t_far || t_far < EPS {
                    return None;
                }
                let t = if t_near > EPS { t_near } else { t_far };
                let p = o + t * d;
                // Face normal: the axis where the hit lies on the box surface.
                let q = p / *h;
                let a = q.abs();
                let normal_local = if a.x >= a.y && a.x >= a.z {
                    DVec3::X * q.x.signum()
                } else if a.y >= a.z {
                    DVec3::Y * q.y.signum()
                } else {
                    DVec3::Z * q.z.signum()
                };
                Some(Hit { t, local: p, normal_local })
            }
            Shape::Cylinder { radius_m, half_length_m } => {
                let mut best: Option<Hit> = None;
                let mut consider = |h: Hit| {
                    if h.t > EPS && best.as_ref().is_none_or(|b| h.t < b.t) {
                        best = Some(h);
                    }
                };
                let a = d.x * d.x + d.y * d.y;
                if a > EPS * EPS {
                    let b = o.x * d.x + o.y * d.y;
                    let c = o.x * o.x + o.y * o.y - radius_m * radius_m;
                    let disc = b * b - a * c;
                    if disc >= 0.0 {
                        for t in [(-b - disc.sqrt()) / a, (-b + disc.sqrt()) / a] {
                            let p = o + t * d;
                            if p.z.abs() <= *half_length_m {
                                consider(Hit {
                                    t,
                                    local: p,
                                    normal_local: DVec3::new(p.x, p.y, 0.0) / *radius_m,
                                });
                            }
                        }
                    }
                }
                if d.z.abs() > EPS {
                    for zc in [-*half_length_m, *half_length_m] {
                        let t = (zc - o.z) / d.z;
                        let p = o + t * d;
                        if p.x * p.x + p.y * p.y <= radius_m * radius_m {
                            consider(Hit { t, local: p, normal_local: DVec3::Z * zc.signum() });
                        }
                    }
                }
                best
            }
            Shape::DepthMap(_) => None, // handled per pixel in `Scene::sample`
        }
    }
}

impl SceneObject {
    fn pose_at(&self, time_s: f64) -> Pose {
        match self.motion {
            Some(m) => Pose {
                position_m: self.pose.position_m + time_s * m.velocity_m_per_s,
                rotation_deg: self.pose.rotation_deg + time_s * m.angular_velocity_deg_per_s,
            },
            None => self.pose,
        }
    }
}

fn textured(base: f64, tex: f64, contrast: f64, on: bool) -> f32 {
    if on { (base * (1.0 + contrast * tex)).clamp(0.0, 1.0) as f32 } else { base as f32 }
}

impl Scene {
    /// True when no object moves (the ray cast can be cached for all times).
    pub fn is_static(&self) -> bool {
        self.objects.iter().all(|o| {
            o.motion.is_none_or(|m| {
                m.velocity_m_per_s == DVec3::ZERO && m.angular_velocity_deg_per_s == DVec3::ZERO
            })
        })
    }

    /// A flat matte target perpendicular to the axis (calibration).
    pub fn flat_target(distance_m: f64, reflectance: f64) -> Self {
        Self {
            name: format!("flat_{distance_m:.3}m"),
            objects: vec![SceneObject {
                shape: Shape::Plane { half_size_m: None },
                pose: Pose { position_m: DVec3::new(0.0, 0.0, distance_m), rotation_deg: DVec3::ZERO },
                motion: None,
                material: Material::matte(reflectance),
            }],
        }
    }

    /// Ray cast every NIR pixel of a `width × height` pinhole camera at time `time_s`.
    pub fn sample(&self, width: usize, height: usize, intrinsics: [f64; 4], time_s: f64) -> SceneSample {
        let [fx, fy, cx, cy] = intrinsics;
        let n = width * height;
        let mut out = SceneSample {
            width,
            height,
            depth_m: vec![f32::NAN; n],
            nir_albedo: vec![0.0; n],
            rgb_albedo: vec![[0.0; 3]; n],
            cos_incidence: vec![1.0; n],
        };
        // Per-object transforms once per call.
        let xf: Vec<(DMat3, DVec3)> = self
            .objects
            .iter()
            .map(|o| {
                let p = o.pose_at(time_s);
                let r = p.matrix();
                (r, p.position_m)
            })
            .collect();
        for v in 0..height {
            let yn = (v as f64 + 0.5 - cy) / fy;
            for u in 0..width {
                let xn = (u as f64 + 0.5 - cx) / fx;
                let d = DVec3::new(xn, yn, 1.0);
                let i = v * width + u;
                let mut best_t = f64::INFINITY;
                for (obj, (r, t0)) in self.objects.iter().zip(&xf) {
                    let m = &obj.material;
                    if let Shape::DepthMap(map) = &obj.shape {
                        let mu = (u * map.width / width).min(map.width - 1);
                        let mv = (v * map.height / height).min(map.height - 1);
                        let j = mv * map.width + mu;
                        let z = f64::from(map.depth_m[j]);
                        if z.is_finite() && z > 0.0 && z < best_t {
                            best_t = z;
                            out.depth_m[i] = z as f32;
                            out.nir_albedo[i] = (f64::from(map.nir[j]) * m.nir_albedo) as f32;
                            let c = map.rgb[j];
                            out.rgb_albedo[i] = [
                                (f64::from(c[0]) * m.rgb_albedo[0]) as f32,
                                (f64::from(c[1]) * m.rgb_albedo[1]) as f32,
                                (f64::from(c[2]) * m.rgb_albedo[2]) as f32,
                            ];
                            out.cos_incidence[i] = (1.0 / d.length()) as f32;
                        }
                        continue;
                    }
                    let rt = r.transpose();
                    let o_l = rt * (-*t0);
                    let d_l = rt * d;
                    let Some(hit) = obj.shape.intersect(o_l, d_l) else {
                        continue;
                    };
                    if hit.t >= best_t {
                        continue;
                    }
                    best_t = hit.t;
                    out.depth_m[i] = hit.t as f32;
                    let n_w = *r * hit.normal_local;
                    out.cos_incidence[i] = (n_w.dot(d).abs() / d.length()) as f32;
                    let (tex, c) = m.texture.map_or((0.0, 0.0), |t| (t.value(hit.local), t.contrast()));
                    let nir_on = m.texture_channels != TextureChannels::Rgb;
                    let rgb_on = m.texture_channels != TextureChannels::Nir;
                    out.nir_albedo[i] = textured(m.nir_albedo, tex, c, nir_on);
                    out.rgb_albedo[i] = [
                        textured(m.rgb_albedo[0], tex, c, rgb_on),
                        textured(m.rgb_albedo[1], tex, c, rgb_on),
                        textured(m.rgb_albedo[2], tex, c, rgb_on),
                    ];
                }
            }
        }
        out
    }

    /// Parse a scene from TOML text. `path` names the source in errors and is the base for
    /// relative PNG paths of depth-map objects.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self> {
        let desc: SceneDesc = toml::from_str(text).map_err(|e| toml_error(path, text, &e))?;
        let ctx = Ctx { path, text };
        let base = path.parent().unwrap_or(Path::new("."));
        let mut objects = Vec::with_capacity(desc.objects.len());
        for (i, od) in desc.objects.into_iter().enumerate() {
            objects.push(od.build(i, &ctx, base)?);
        }
        Ok(Self {
            name: desc
                .name
                .unwrap_or_else(|| path.file_stem().map_or_else(String::new, |s| s.to_string_lossy().into())),
            objects,
        })
    }

    /// Read a scene TOML file.
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?;
        Self::from_toml_str(&text, path)
    }
}

// ---------------------------------------------------------------------------------------------
// TOML description. Values that need semantic checks are `Spanned` so errors can point at them.

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneDesc {
    name: Option<String>,
    #[allow(dead_code)]
    description: Option<String>,
    #[serde(default)]
    objects: Vec<ObjectDesc>,
}

/// Kinds of scene object in TOML.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    /// `size_m = [w, h]` optional (unbounded without).
    Plane,
    /// `size_m = [x, y, z]` required.
    Box,
    /// `radius_m` required.
    Sphere,
    /// `radius_m`, `length_m` required.
    Cylinder,
    /// `depth_png` (16-bit, mm, 0 = none) and `albedo_png` (8-bit RGB) required.
    DepthMap,
}

/// One `[[objects]]` table. Keys: `kind`, `position_m = [x,y,z]`, `rotation_deg = [rx,ry,rz]`,
/// `size_m`, `radius_m`, `length_m`, `depth_png`, `albedo_png`, `nir_from_rgb` (NIR albedo =
/// luminance × `nir_albedo`), `[objects.material]`, `[objects.motion]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectDesc {
    kind: Spanned<ObjectKind>,
    #[serde(default)]
    position_m: Option<Spanned<[Spanned<f64>; 3]>>,
    #[serde(default)]
    rotation_deg: Option<Spanned<[Spanned<f64>; 3]>>,
    #[serde(default)]
    size_m: Option<Spanned<Vec<Spanned<f64>>>>,
    #[serde(default)]
    radius_m: Option<Spanned<f64>>,
    #[serde(default)]
    length_m: Option<Spanned<f64>>,
    #[serde(default)]
    depth_png: Option<Spanned<String>>,
    #[serde(default)]
    albedo_png: Option<Spanned<String>>,
    #[serde(default)]
    material: Option<MaterialDesc>,
    #[serde(default)]
    motion: Option<MotionDesc>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MaterialDesc {
    #[serde(default)]
    nir_albedo: Option<Spanned<f64>>,
    #[serde(default)]
    rgb_albedo: Option<Spanned<[Spanned<f64>; 3]>>,
    #[serde(default)]
    texture: Option<TextureDesc>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum TextureKind {
    Sine,
    Checker,
    Noise,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct TextureDesc {
    kind: TextureKind,
    period_m: Spanned<f64>,
    contrast: Spanned<f64>,
    #[serde(default)]
    crossed: bool,
    #[serde(default)]
    seed: u64,
    #[serde(default)]
    channels: TextureChannels,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MotionDesc {
    #[serde(default)]
    velocity_m_per_s: Option<Spanned<[Spanned<f64>; 3]>>,
    #[serde(default)]
    angular_velocity_deg_per_s: Option<Spanned<[Spanned<f64>; 3]>>,
}

struct Ctx<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Ctx<'_> {
    fn err(&self, span: std::ops::Range<usize>, field: String, msg: impl Into<String>) -> SimError {
        spanned_error(self.path, self.text, span, field, msg)
    }

    fn positive(&self, v: &Spanned<f64>, field: String) -> Result<f64> {
        let x = *v.get_ref();
        if x.is_finite() && x > 0.0 {
            Ok(x)
        } else {
            Err(self.err(v.span(), field, format!("must be a finite number > 0, got {x}")))
        }
    }

    /// A vector of finite numbers (positions, angles, rates: any sign), `default` when absent.
    fn finite3(
        &self,
        v: Option<&Spanned<[Spanned<f64>; 3]>>,
        field: &str,
        default: [f64; 3],
    ) -> Result<DVec3> {
        let Some(v) = v else { return Ok(DVec3::from_array(default)) };
        let mut out = [0.0; 3];
        for (i, (o, x)) in out.iter_mut().zip(v.get_ref()).enumerate() {
            *o = *x.get_ref();
            if !o.is_finite() {
                return Err(self.err(
                    x.span(),
                    format!("{field}[{i}]"),
                    format!("must be a finite number, got {o}"),
                ));
            }
        }
        Ok(DVec3::from_array(out))
    }

    /// `len` sizes, each finite and > 0 (`shape` says what the list is, for a wrong length).
    fn sizes(
        &self,
        v: &Spanned<Vec<Spanned<f64>>>,
        field: &str,
        len: usize,
        shape: &str,
    ) -> Result<Vec<f64>> {
        if v.get_ref().len() != len {
            return Err(self.err(
                v.span(),
                field.to_owned(),
                format!("needs {shape}, got {} numbers", v.get_ref().len()),
            ));
        }
        v.get_ref().iter().enumerate().map(|(i, x)| self.positive(x, format!("{field}[{i}]"))).collect()
    }

    fn unit(&self, v: &Spanned<f64>, field: String) -> Result<f64> {
        let x = *v.get_ref();
        if (0.0..=1.0).contains(&x) {
            Ok(x)
        } else {
            Err(self.err(v.span(), field, format!("must be in [0, 1], got {x}")))
        }
    }
}

fn read_png(path: &Path) -> Result<image::DynamicImage> {
    image::ImageReader::open(path)
        .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?
        .decode()
        .map_err(|e| SimError::Image { path: path.to_path_buf(), message: e.to_string() })
}

impl ObjectDesc {
    fn build(self, index: usize, ctx: &Ctx<'_>, base: &Path) -> Result<SceneObject> {
        let f = |name: &str| format!("objects[{index}].{name}");
        let kind = *self.kind.get_ref();
        let kind_span = self.kind.span();
        let need = |name: &str| {
            ctx.err(kind_span.clone(), f(name), format!("required for kind = \"{}\"", kind_name(kind)))
        };
        let shape = match kind {
            ObjectKind::Plane => {
                let half_size_m = match &self.size_m {
                    None => None,
                    Some(s) => {
                        let v = ctx.sizes(s, &f("size_m"), 2, "[width, height] for a plane")?;
                        Some([v[0] / 2.0, v[1] / 2.0])
                    }
                };
                Shape::Plane { half_size_m }
            }
            ObjectKind::Box => {
                let s = self.size_m.as_ref().ok_or_else(|| need("size_m"))?;
                let v = ctx.sizes(s, &f("size_m"), 3, "[x, y, z] for a box")?;
                Shape::Box { half_size_m: DVec3::new(v[0], v[1], v[2]) / 2.0 }
            }
            ObjectKind::Sphere => {
                let r = self.radius_m.as_ref().ok_or_else(|| need("radius_m"))?;
                Shape::Sphere { radius_m: ctx.positive(r, f("radius_m"))? }
            }
            ObjectKind::Cylinder => {
                let r = self.radius_m.as_ref().ok_or_else(|| need("radius_m"))?;
                let l = self.length_m.as_ref().ok_or_else(|| need("length_m"))?;
                Shape::Cylinder {
                    radius_m: ctx.positive(r, f("radius_m"))?,
                    half_length_m: ctx.positive(l, f("length_m"))? / 2.0,
                }
            }
            ObjectKind::DepthMap => {
                let dp = self.depth_png.as_ref().ok_or_else(|| need("depth_png"))?;
                let ap = self.albedo_png.as_ref().ok_or_else(|| need("albedo_png"))?;
                let resolve = |s: &Spanned<String>| -> PathBuf { base.join(s.get_ref()) };
                let depth =
                    read_png(&resolve(dp)).map_err(|e| ctx.err(dp.span(), f("depth_png"), e.to_string()))?;
                let albedo =
                    read_png(&resolve(ap)).map_err(|e| ctx.err(ap.span(), f("albedo_png"), e.to_string()))?;
                let depth = depth.to_luma16();
                let albedo = albedo.to_rgb8();
                if depth.dimensions() != albedo.dimensions() || depth.width() == 0 {
                    return Err(ctx.err(
                        ap.span(),
                        f("albedo_png"),
                        format!(
                            "albedo is {:?} but depth is {:?}; they must match",
                            albedo.dimensions(),
                            depth.dimensions()
                        ),
                    ));
                }
                let (w, h) = depth.dimensions();
                let depth_m = depth
                    .pixels()
                    .map(|p| if p.0[0] == 0 { f32::NAN } else { f32::from(p.0[0]) * 1e-3 })
                    .collect();
                let rgb: Vec<[f32; 3]> = albedo.pixels().map(|p| p.0.map(|c| f32::from(c) / 255.0)).collect();
                let nir = rgb.iter().map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]).collect();
                Shape::DepthMap(Box::new(DepthMap {
                    width: w as usize,
                    height: h as usize,
                    depth_m,
                    rgb,
                    nir,
                }))
            }
        };
        // Depth-map albedo is multiplied by the material (default 1).
        let default_albedo = if kind == ObjectKind::DepthMap { 1.0 } else { 0.5 };
        let mut material = Material::matte(default_albedo);
        if let Some(md) = &self.material {
            if let Some(a) = &md.nir_albedo {
                material.nir_albedo = ctx.unit(a, f("material.nir_albedo"))?;
            }
            if let Some(a) = &md.rgb_albedo {
                for (i, (c, x)) in material.rgb_albedo.iter_mut().zip(a.get_ref()).enumerate() {
                    *c = ctx.unit(x, f(&format!("material.rgb_albedo[{i}]")))?;
                }
            } else if md.nir_albedo.is_some() {
                material.rgb_albedo = [material.nir_albedo; 3];
            }
            if let Some(t) = &md.texture {
                let period_m = ctx.positive(&t.period_m, f("material.texture.period_m"))?;
                let contrast = ctx.unit(&t.contrast, f("material.texture.contrast"))?;
                material.texture_channels = t.channels;
                material.texture = Some(match t.kind {
                    TextureKind::Sine => Texture::Sine { period_m, contrast, crossed: t.crossed },
                    TextureKind::Checker => Texture::Checker { period_m, contrast },
                    TextureKind::Noise => Texture::Noise { period_m, contrast, seed: t.seed },
                });
            }
        }
        let motion = match &self.motion {
            None => None,
            Some(m) => Some(Motion {
                velocity_m_per_s: ctx.finite3(
                    m.velocity_m_per_s.as_ref(),
                    &f("motion.velocity_m_per_s"),
                    [0.0; 3],
                )?,
                angular_velocity_deg_per_s: ctx.finite3(
                    m.angular_velocity_deg_per_s.as_ref(),
                    &f("motion.angular_velocity_deg_per_s"),
                    [0.0; 3],
                )?,
            }),
        };
        let pose = Pose {
            position_m: ctx.finite3(self.position_m.as_ref(), &f("position_m"), [0.0, 0.0, 1.0])?,
            rotation_deg: ctx.finite3(self.rotation_deg.as_ref(), &f("rotation_deg"), [0.0; 3])?,
        };
        Ok(SceneObject { shape, pose, motion, material })
    }
}

fn kind_name(k: ObjectKind) -> &'static str {
    match k {
        ObjectKind::Plane => "plane",
        ObjectKind::Box => "box",
        ObjectKind::Sphere => "sphere",
        ObjectKind::Cylinder => "cylinder",
        ObjectKind::DepthMap => "depth_map",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: [f64; 4] = [1762.5, 1762.5, 512.0, 272.0];

    fn parse(text: &str) -> Result<Scene> {
        Scene::from_toml_str(text, Path::new("scenes/bad.toml"))
    }

    #[test]
    fn flat_plane_depth_is_constant_and_sphere_occludes() {
        let text = r#"
name = "t"
[[objects]]
kind = "plane"
position_m = [0.0, 0.0, 1.5]
[[objects]]
kind = "sphere"
position_m = [0.0, 0.0, 1.0]
radius_m = 0.1
[objects.material]
nir_albedo = 0.3
"#;
        let s = parse(text).expect("valid");
        let out = s.sample(1024, 544, K, 0.0);
        // Corner pixel sees the plane at exactly 1.5 m (z along the axis, not range).
        assert!((out.depth_m[0] - 1.5).abs() < 1e-6);
        // The sphere's front pole sits on the axis at z = 0.9: pixel (511/512, 271/272) is
        // ~0.28 mrad off axis, so depth ≈ 0.9 + r(1 − cos) ≈ 0.9.
        let c = 272 * 1024 + 512;
        assert!((out.depth_m[c] - 0.9).abs() < 1e-4, "{}", out.depth_m[c]);
        assert!((out.nir_albedo[c] - 0.3).abs() < 1e-6);
        assert!((out.cos_incidence[c] - 1.0).abs() < 1e-4);
        // Sphere silhouette radius in pixels: angular radius asin(r/d) with d = 1.0 m.
        let ang = (0.1f64 / 1.0).asin();
        let r_px = (ang.tan() * 1762.5) as usize;
        let row = &out.depth_m[272 * 1024..273 * 1024];
        assert!(row[512 + r_px - 3] < 1.2 && row[512 + r_px + 3] > 1.4);
    }

    #[test]
    fn tilted_plane_depth_is_linear_in_rows() {
        // Plane through (0,0,1) rotated 30° about x: z = 1 + tan(30°)·y  for the y-down frame
        // with the rotated normal (0, −sin, cos); along the ray y = z·yn → z = 1/(1 − tan·yn).
        let text = "[[objects]]\nkind = \"plane\"\nposition_m = [0, 0, 1]\nrotation_deg = [30, 0, 0]\n";
        let s = parse(text).expect("valid");
        let out = s.sample(1024, 544, K, 0.0);
        let t = 30f64.to_radians().tan();
        for v in [0usize, 100, 272, 500] {
            let yn = (v as f64 + 0.5 - 272.0) / 1762.5;
            let expect = 1.0 / (1.0 - t * yn);
            let got = f64::from(out.depth_m[v * 1024 + 300]);
            assert!((got - expect).abs() < 1e-5, "row {v}: {got} vs {expect}");
        }
    }

    #[test]
    fn box_and_cylinder_front_faces() {
        let text = r#"
[[objects]]
kind = "box"
position_m = [0, 0, 0.8]
size_m = [0.2, 0.2, 0.1]
[[objects]]
kind = "cylinder"
position_m = [0.3, 0, 1.2]
rotation_deg = [90, 0, 0]
radius_m = 0.05
length_m = 0.3
"#;
        let out = parse(text).expect("valid").sample(1024, 544, K, 0.0);
        assert!((out.depth_m[272 * 1024 + 512] - 0.75).abs() < 1e-6);
        // Cylinder axis vertical (local z → world −y… rotated 90° about x), front at z = 1.15.
        let u = (512.0 + 0.3 / 1.15 * 1762.5) as usize;
        let z = out.depth_m[272 * 1024 + u];
        assert!((z - 1.15).abs() < 2e-3, "{z}");
    }

    #[test]
    fn moving_object_changes_with_time() {
        let text = "[[objects]]\nkind = \"plane\"\nposition_m = [0, 0, 1]\n[objects.motion]\nvelocity_m_per_s = [0, 0, 0.5]\n";
        let s = parse(text).expect("valid");
        assert!(!s.is_static());
        let a = s.sample(64, 34, [110.0, 110.0, 32.0, 17.0], 0.0);
        let b = s.sample(64, 34, [110.0, 110.0, 32.0, 17.0], 0.2);
        assert!((a.depth_m[0] - 1.0).abs() < 1e-6 && (b.depth_m[0] - 1.1).abs() < 1e-6);
    }

    fn location(e: &SimError) -> (usize, String) {
        match e {
            SimError::Toml { location, .. } => (location.line, location.field.clone()),
            other => panic!("expected a TOML error, got {other}"),
        }
    }

    #[test]
    fn errors_name_file_line_and_field() {
        // Unknown key.
        let e = parse("[[objects]]\nkind = \"sphere\"\nradius = 0.1\n").expect_err("unknown");
        assert!(e.to_string().starts_with("scenes/bad.toml:3:"), "{e}");
        assert_eq!(location(&e), (3, "objects[0].radius".into()));
        // Wrong type.
        let e = parse("[[objects]]\nkind = \"sphere\"\n\nradius_m = \"big\"\n").expect_err("type");
        assert_eq!(location(&e), (4, "objects[0].radius_m".into()));
        // Not a number (issue 14: NaN and infinity pass `x < 0` style checks).
        let e = parse("[[objects]]\nkind = \"sphere\"\nradius_m = nan\n").expect_err("nan radius");
        assert_eq!(location(&e), (3, "objects[0].radius_m".into()));
        let e = parse("[[objects]]\nkind = \"plane\"\nposition_m = [0, inf, 1]\n").expect_err("inf position");
        assert_eq!(location(&e), (3, "objects[0].position_m[1]".into()));
        let e = parse("[[objects]]\nkind = \"box\"\nsize_m = [0.1, 0.2, -0.3]\n").expect_err("negative size");
        assert_eq!(location(&e), (3, "objects[0].size_m[2]".into()));
        assert!(e.to_string().starts_with("scenes/bad.toml:3:21: field `objects[0].size_m[2]`"), "{e}");
        // Semantic: negative radius, second object.
        let text = "[[objects]]\nkind = \"plane\"\n[[objects]]\nkind = \"sphere\"\nradius_m = -1.0\n";
        let e = parse(text).expect_err("negative");
        assert_eq!(location(&e), (5, "objects[1].radius_m".into()));
        assert!(e.to_string().contains("> 0"), "{e}");
        // Missing required field is reported at the object's kind line.
        let e = parse("[[objects]]\nkind = \"box\"\n").expect_err("missing size");
        assert_eq!(location(&e), (2, "objects[0].size_m".into()));
        // Unknown kind.
        let e = parse("[[objects]]\nkind = \"torus\"\n").expect_err("kind");
        assert_eq!(location(&e).0, 2);
        // Albedo out of range in a nested table.
        let text = "[[objects]]\nkind = \"plane\"\n[objects.material]\nnir_albedo = 1.5\n";
        let e = parse(text).expect_err("albedo");
        assert_eq!(location(&e), (4, "objects[0].material.nir_albedo".into()));
    }

    #[test]
    fn textures_are_bounded_and_deterministic() {
        let n = Texture::Noise { period_m: 0.01, contrast: 1.0, seed: 7 };
        let mut lo: f64 = 1.0;
        let mut hi: f64 = -1.0;
        for i in 0..2000 {
            let p = DVec3::new(f64::from(i) * 1.3e-3, f64::from(i % 17) * 2.1e-3, 0.0);
            let v = n.value(p);
            lo = lo.min(v);
            hi = hi.max(v);
            assert_eq!(v, n.value(p));
        }
        assert!(lo >= -1.0 && hi <= 1.0 && hi - lo > 0.8, "{lo}..{hi}");
        let c = Texture::Checker { period_m: 0.02, contrast: 1.0 };
        assert_eq!(c.value(DVec3::new(0.005, 0.005, 0.0)), 1.0);
        assert_eq!(c.value(DVec3::new(0.015, 0.005, 0.0)), -1.0);
    }

    /// The tiny depth-map scene's PNGs: a 64×34 map (sampled nearest onto the 1024×544 grid) of
    /// a floor-like ramp from 1.6 m (top) to 0.7 m (bottom) with a raised block at 0.9 m in the
    /// middle and a hole (no surface) in the top-left corner; RGB albedo is a colour checker.
    fn write_tiny_depthmap(dir: &Path) {
        let (w, h) = (64u32, 34u32);
        let depth = image::ImageBuffer::from_fn(w, h, |x, y| {
            let z_m = if x < 8 && y < 6 {
                0.0
            } else if (24..40).contains(&x) && (12..24).contains(&y) {
                0.9
            } else {
                1.6 - 0.9 * f64::from(y) / f64::from(h - 1)
            };
            image::Luma([(z_m * 1000.0).round() as u16])
        });
        depth.save(dir.join("tiny_depthmap_depth.png")).expect("write depth png");
        let albedo = image::ImageBuffer::from_fn(w, h, |x, y| {
            let c = ((x / 8) + (y / 8)) % 3;
            image::Rgb(match c {
                0 => [200u8, 60, 60],
                1 => [60, 200, 60],
                _ => [60, 60, 200],
            })
        });
        albedo.save(dir.join("tiny_depthmap_albedo.png")).expect("write albedo png");
    }

    /// Regenerate the checked-in PNGs: `REGENERATE=1 cargo test --release -p coax-sim
    /// regenerate_tiny_depthmap -- --ignored`.
    #[test]
    #[ignore = "writes into config/scenes; run with REGENERATE=1"]
    fn regenerate_tiny_depthmap() {
        if std::env::var_os("REGENERATE").is_some() {
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenes");
            write_tiny_depthmap(&dir);
        }
    }

    #[test]
    fn depth_map_scene_composes_with_objects() {
        let dir = tempfile::tempdir().expect("tempdir");
        write_tiny_depthmap(dir.path());
        let text = r#"
[[objects]]
kind = "depth_map"
depth_png = "tiny_depthmap_depth.png"
albedo_png = "tiny_depthmap_albedo.png"
[[objects]]
kind = "sphere"
position_m = [0.0, 0.0, 0.5]
radius_m = 0.02
"#;
        let path = dir.path().join("dm.toml");
        let s = Scene::from_toml_str(text, &path).expect("depth-map scene");
        let out = s.sample(1024, 544, K, 0.0);
        // Hole → NaN; block → 0.9 m; ramp bottom row → 0.7 m; the sphere occludes the block.
        assert!(out.depth_m[0].is_nan());
        assert!((out.depth_m[543 * 1024 + 100] - 0.7).abs() < 1e-6);
        assert!((out.depth_m[320 * 1024 + 420] - 0.9).abs() < 1e-6);
        assert!(out.depth_m[272 * 1024 + 512] < 0.5);
        // RGB albedo comes from the PNG (cell (0,0) of the checker is red).
        let i = 10 * 1024 + 200; // map pixel (12, 0): checker cell (1, 0) → green
        assert!((out.rgb_albedo[i][1] - 200.0 / 255.0).abs() < 1e-6);
        // A missing PNG names the file, line and field.
        let bad = text.replace("tiny_depthmap_albedo.png", "missing.png");
        let e = Scene::from_toml_str(&bad, &path).expect_err("missing file");
        assert_eq!(location(&e), (5, "objects[0].albedo_png".into()));
    }

    #[test]
    fn checked_in_scenes_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenes");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).expect("config/scenes exists") {
            let p = entry.expect("dir entry").path();
            if p.extension().is_some_and(|e| e == "toml") {
                let s = Scene::from_toml_file(&p).unwrap_or_else(|e| panic!("{e}"));
                assert!(!s.objects.is_empty(), "{}", p.display());
                n += 1;
            }
        }
        assert!(n >= 10, "only {n} scenes");
        let five = Scene::from_toml_file(dir.join("five_objects.toml")).expect("five");
        assert_eq!(five.objects.len(), 5);
    }
}
