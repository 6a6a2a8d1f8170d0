//! Shared memory for a launch's large messages: each node's pool (a size, or sized from the
//! sensor's streams), what a pool lacks for them, and whether `/dev/shm` can hold the pools.

use serde::Deserialize;
use std::path::Path;

/// `shm_pool_mib` in a launch file or on the command line: a size, or sized from the streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoolSize {
    /// this many MiB (0: off, large messages go over TCP loopback)
    Mib(u32),
    /// from the sensor's raw frame and cloud sizes ([`auto_pool_mib`])
    Auto,
}

impl Default for PoolSize {
    fn default() -> Self {
        Self::Mib(0)
    }
}

/// Parse `--shm-pool-mib`: a size in MiB or `auto`.
pub fn parse_pool(s: &str) -> Result<PoolSize, String> {
    match s {
        "auto" => Ok(PoolSize::Auto),
        n => n
            .parse()
            .map(PoolSize::Mib)
            .map_err(|_| format!("{n:?}: expected a size in MiB (0 = off) or \"auto\"")),
    }
}

impl<'de> Deserialize<'de> for PoolSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = PoolSize;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a size in MiB (0 = off) or \"auto\"")
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<PoolSize, E> {
                u32::try_from(v)
                    .map(PoolSize::Mib)
                    .map_err(|_| E::custom(format!("{v}: expected 0 (off) to 16384 MiB or \"auto\"")))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<PoolSize, E> {
                u32::try_from(v)
                    .map(PoolSize::Mib)
                    .map_err(|_| E::custom(format!("{v}: expected 0 (off) to 16384 MiB or \"auto\"")))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PoolSize, E> {
                match v {
                    "auto" => Ok(PoolSize::Auto),
                    _ => Err(E::custom(format!("{v:?}: expected a size in MiB (0 = off) or \"auto\""))),
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// The sensor's two large messages, bytes: the raw frame (16-bit mosaic) and the cloud (16 bytes
/// a NIR pixel).
pub fn large_message_bytes(camera: &coax_sim::config::CameraConfig) -> (u64, u64) {
    let raw = (camera.raw_width_px * camera.raw_height_px * 2) as u64;
    let cloud =
        (camera.nir_width_px() * camera.nir_height_px() * coax_subrange_merger::cloud::POINT_STEP) as u64;
    (raw, cloud)
}

/// The pool that holds what the sensor's subscribers keep of its two large streams: the
/// estimator keeps a visit's frames (a dark frame and the most shifts of any pattern) while the
/// next one arrives, so that many raw frames plus one; a cloud subscriber one behind, so three
/// clouds. The larger of the two, rounded up to 8 MiB.
pub fn auto_pool_mib(sensor: &coax_sim::SensorConfig) -> (u32, String) {
    let (raw, cloud) = large_message_bytes(&sensor.sensor);
    let shifts = sensor.patterns.iter().map(|p| u64::from(p.shift_count)).max().unwrap_or(1);
    let raws = shifts + 2;
    let need = (raws * raw).max(3 * cloud);
    let mib = (need.div_ceil(8 << 20) * 8) as u32;
    let why = format!(
        "{mib} MiB a node, sized from the sensor's streams: {raws} raw frames of {:.2} MB (a visit's set and the \
         next) or 3 clouds of {:.2} MB",
        raw as f64 / 1e6,
        cloud as f64 / 1e6
    );
    (mib, why)
}

/// What a shared-memory pool of `pool_mib` (0: off) lacks for the sensor's two largest streams,
/// the raw frame (16-bit mosaic) and the cloud (16 bytes a NIR pixel): below two of a message,
/// zenoh copies them onto the link (the nodes then say so in `/diagnostics`; this says it before
/// anything starts).
pub fn pool_advice(pool_mib: u32, camera: &coax_sim::config::CameraConfig) -> Option<String> {
    if pool_mib == 0 {
        return None;
    }
    let (raw, cloud) = large_message_bytes(camera);
    let pool = u64::from(pool_mib) << 20;
    let (raws, clouds) = (pool / raw.max(1), pool / cloud.max(1));
    (raws < 2 || clouds < 2).then(|| {
        format!(
            "the {pool_mib} MiB shared-memory pool holds {raws} raw frames ({:.2} MB) and {clouds} clouds ({:.2} MB): \
             below two, they are copied onto the link; give at least {} MiB",
            raw as f64 / 1e6,
            cloud as f64 / 1e6,
            coax_wire::diag::PoolFit::least_mib(raw.max(cloud))
        )
    })
}

/// Where POSIX shared memory lives on Linux (zenoh's pools are files there).
pub const SHM_DIR: &str = "/dev/shm";

/// Free space of the file system at `dir`, MiB (`None` where it cannot be read).
pub fn free_mib(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut stat = std::mem::MaybeUninit::<libc::statvfs>::uninit();
    // SAFETY: `path` is NUL-terminated and outlives the call; statvfs writes `stat` only, and
    // it is read only after statvfs reported success.
    #[allow(unsafe_code)]
    let stat = unsafe {
        if libc::statvfs(path.as_ptr(), stat.as_mut_ptr()) != 0 {
            return None;
        }
        stat.assume_init()
    };
    Some((stat.f_bavail as u64).saturating_mul(stat.f_frsize as u64) >> 20)
}

/// The pool each of `processes` node processes gets when `free_mib` of shared memory is free:
/// the pool asked for when they all fit, else 0 (TCP loopback) with the reason to print. A pool
/// larger than the space is not a slower pool but a crash: the kernel raises SIGBUS when a
/// process touches a page that tmpfs cannot back (a container's default `/dev/shm` is 64 MiB).
pub fn fit_pools(pool_mib: u32, processes: usize, free_mib: Option<u64>) -> (u32, Option<String>) {
    if pool_mib == 0 || processes == 0 {
        return (pool_mib, None);
    }
    let need = u64::from(pool_mib) * processes as u64;
    match free_mib {
        Some(free) if free >= need => (pool_mib, None),
        Some(free) => (
            0,
            Some(format!(
                "shared memory OFF, large messages go over TCP loopback (slower): {SHM_DIR} has {free} MiB free, \
                 {processes} node processes × {pool_mib} MiB need {need} MiB (in a container: --shm-size={}m or \
                 more; --shm-pool-mib 0 silences this)",
                need.div_ceil(64) * 64
            )),
        ),
        None => (
            0,
            Some(format!(
                "shared memory OFF, large messages go over TCP loopback (slower): the free space of {SHM_DIR} cannot \
                 be read, and {processes} node processes × {pool_mib} MiB need {need} MiB"
            )),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pool_too_small_for_two_clouds_is_named_before_the_launch() {
        let camera = coax_sim::config::CameraConfig::default(); // 2048 × 1088: 4.46 MB raw, 8.91 MB cloud
        let advice = pool_advice(8, &camera).expect("8 MiB holds no cloud");
        assert!(
            advice.contains("1 raw frames") && advice.contains("0 clouds") && advice.contains("18 MiB"),
            "{advice}"
        );
        assert!(pool_advice(16, &camera).is_some(), "16 MiB holds one cloud");
        assert_eq!(pool_advice(18, &camera), None, "18 MiB holds two");
        assert_eq!(pool_advice(0, &camera), None, "off");
    }

    #[test]
    fn auto_sizes_the_pool_for_a_visit_of_raw_frames_and_three_clouds() {
        let sensor = coax_sim::SensorConfig::from_toml_file(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/config/sensor.toml"
        ))
        .expect("config/sensor.toml");
        let (mib, why) = auto_pool_mib(&sensor);
        // 2048 × 1088 × 2 B = 4 456 448 B a raw frame; the default patterns have 5 shifts, so
        // 7 of them (dark + 5 + the next) = 31.2 MB; 1024 × 544 × 16 B = 8 912 896 B a cloud,
        // 3 of them = 26.7 MB; 31 195 136 B is 29.75 MiB, rounded up to 32
        assert_eq!(mib, 32, "{why}");
        assert_eq!(pool_advice(mib, &sensor.sensor), None);
        assert_eq!(parse_pool("auto"), Ok(PoolSize::Auto));
        assert_eq!(parse_pool("24"), Ok(PoolSize::Mib(24)));
        assert!(parse_pool("big").is_err_and(|e| e.contains("\"auto\"")));
    }

    #[test]
    fn pools_that_do_not_fit_in_dev_shm_fall_back_to_tcp_and_say_why() {
        // a container's default 64 MiB against six processes of 32 MiB
        let (mib, why) = fit_pools(32, 6, Some(64));
        let why = why.expect("a reason");
        assert_eq!(mib, 0);
        assert!(
            why.contains("64 MiB free") && why.contains("192 MiB") && why.contains("--shm-size=192m"),
            "{why}"
        );
        assert_eq!(fit_pools(32, 6, Some(192)), (32, None), "exactly enough");
        assert_eq!(fit_pools(32, 6, Some(24_000)), (32, None));
        assert!(fit_pools(32, 6, None).1.is_some_and(|w| w.contains("cannot be read")));
        assert_eq!(fit_pools(0, 6, Some(0)), (0, None), "off needs no space");
    }

    #[test]
    fn the_free_space_of_dev_shm_is_read() {
        // an independent reading: df's available 1K-blocks of the same file system
        let out =
            std::process::Command::new("df").args(["-k", "--output=avail", SHM_DIR]).output().expect("df");
        let text = String::from_utf8_lossy(&out.stdout);
        let df_kib: u64 = text.lines().nth(1).expect("df line").trim().parse().expect("df number");
        let ours = free_mib(Path::new(SHM_DIR)).expect("statvfs of /dev/shm");
        assert!(ours.abs_diff(df_kib >> 10) <= 64, "statvfs {ours} MiB, df {} MiB", df_kib >> 10);
        assert_eq!(free_mib(Path::new("/no/such/dir")), None);
    }
}
