//! The launcher's own view of the running sensor: a consumer on the bus like any other. It
//! prints a status line once a second (rate per topic, exposure → cloud latency, the nodes'
//! states, and for a static simulated scene the depth error against the simulator's truth),
//! publishes the launch's node table on `/diagnostics`, and at the end writes what people look
//! at: the colour-mapped depth PNG, the RGB PNG and the cloud as PLY.

use super::supervisor::NodeTable;
use anyhow::{Context, Result};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::sensor_msgs::{Image, PointCloud2};
use coax_msgs::topics;
use coax_wire::diag::{Latency, RateMeter, Status};
use coax_wire::{Node, Qos, Shutdown, system_time_ns};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// Accuracy of a depth image against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    /// fraction of surface pixels with depth
    pub valid: f64,
    /// median |relative error| of those
    pub median_rel: f64,
    /// fraction of surface pixels wrong by more than 5 %
    pub wrong5: f64,
}

/// Accuracy of `depth` (NIR resolution) against `truth`.
pub fn accuracy(depth: &[f32], truth: &[f32]) -> Accuracy {
    let mut rel = Vec::new();
    let mut considered = 0usize;
    for (z, t) in depth.iter().zip(truth) {
        if !t.is_finite() {
            continue;
        }
        considered += 1;
        if z.is_finite() {
            rel.push(((z - t) / t).abs());
        }
    }
    let wrong = rel.iter().filter(|r| **r > 0.05).count();
    let valid = rel.len() as f64 / considered.max(1) as f64;
    let mid = rel.len() / 2;
    // the element a full sort would put at `mid`, in linear time (half a million pixels)
    let median_rel =
        if rel.is_empty() { f64::NAN } else { f64::from(*rel.select_nth_unstable_by(mid, f32::total_cmp).1) };
    Accuracy { valid, median_rel, wrong5: wrong as f64 / considered.max(1) as f64 }
}

/// Accuracy of a depth image against the truth, when both are there and the image is `32FC1`.
fn score(depth: Option<&Image>, truth: Option<&[f32]>) -> Option<Accuracy> {
    let v = coax_msgs::image::float32_values(depth?).ok()?;
    Some(accuracy(&v, truth?))
}

/// What the monitor saw, for the summary and the files.
#[derive(Debug, Default)]
pub struct Seen {
    /// the last depth image
    pub depth: Option<Image>,
    /// the last RGB image
    pub color: Option<Image>,
    /// the last cloud
    pub points: Option<PointCloud2>,
    /// clouds received
    pub clouds: u64,
    /// depth images received
    pub depths: u64,
    /// exposure → cloud latency over the whole run
    pub latency: Latency,
    /// accuracy against the truth of the newest depth image at each status tick, and of the last
    pub accuracy: Vec<Accuracy>,
}

/// Watch the bus on `node` until `stop`; prints the status line unless `quiet`.
pub async fn watch(
    node: Node,
    table: NodeTable,
    truth: Option<Arc<[f32]>>,
    quiet: bool,
    mut stop: Shutdown,
) -> Result<Seen> {
    let mut diags = node.subscriber::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::reliable(64)).await?;
    let mut points = node.subscriber::<PointCloud2>(topics::POINTS, Qos::reliable(2)).await?;
    // Only the last cloud is written out, and the latency needs only the stamp: the others are
    // never decoded (at 70 clouds/s of 8.9 MB the copies were a fifth of a core). The last one's
    // bytes are copied into one reused buffer rather than its sample kept, which would hold a
    // buffer of the merger's shared-memory pool until the next cloud. The depth error is scored
    // once a status tick, not per image (a median over half a million pixels).
    let mut last_cloud = Vec::<u8>::new();
    let mut bad_clouds = 0u64;
    let mut depth_scored = true;
    let mut depth = node.subscriber::<Image>(topics::DEPTH_IMAGE, Qos::reliable(2)).await?;
    let mut color = node.subscriber::<Image>(topics::CAMERA_COLOR, Qos::reliable(2)).await?;
    let diag_pub = node.publisher::<DiagnosticArray>(topics::DIAGNOSTICS, Qos::default()).await?;
    let drops = node.watch_drops();
    let mut every = tokio::time::interval(Duration::from_secs(1));
    let (mut r_points, mut r_depth) = (RateMeter::new(3.0), RateMeter::new(3.0));
    let mut recent = Latency::default();
    let mut node_diag: BTreeMap<String, (u8, BTreeMap<String, String>)> = BTreeMap::new();
    let mut seen = Seen::default();
    loop {
        tokio::select! {
            _ = stop.wait() => break,
            r = diags.recv() => {
                let Ok(d) = r else { break };
                for s in d.msg.status {
                    let kv = s.values.into_iter().map(|k| (k.key, k.value)).collect();
                    node_diag.insert(s.name, (s.level.0, kv));
                }
            }
            r = points.recv_undecoded() => {
                let Ok(p) = r else { break };
                let now = system_time_ns();
                match p.leading_header() {
                    Ok(h) => {
                        let lat = now - h.stamp.as_nanos() as i64;
                        recent.add(lat);
                        seen.latency.add(lat);
                        r_points.tick(now);
                        seen.clouds += 1;
                        p.copy_payload_into(&mut last_cloud);
                    }
                    Err(e) => {
                        bad_clouds += 1;
                        if bad_clouds == 1 {
                            eprintln!("[launch] a /coax/points sample is not a PointCloud2: {e} (not counted)");
                        }
                    }
                }
            }
            r = depth.recv() => {
                let Ok(d) = r else { break };
                r_depth.tick(system_time_ns());
                seen.depths += 1;
                seen.depth = Some(d.msg);
                depth_scored = false;
            }
            r = color.recv() => {
                let Ok(c) = r else { break };
                seen.color = Some(c.msg);
            }
            _ = every.tick() => {
                if !depth_scored {
                    seen.accuracy.extend(score(seen.depth.as_ref(), truth.as_deref()));
                    depth_scored = true;
                }
                let now = system_time_ns();
                let nodes = table.lock().map(|t| t.clone()).unwrap_or_default();
                let mut s = Status::new("launch", "").transport(&drops.latest());
                for n in &nodes {
                    s = s.kv(&format!("{}_state", n.name), n.state).kv(&format!("{}_respawns", n.name), n.respawns);
                    if let Some(e) = &n.last_exit {
                        s = s.kv(&format!("{}_last_exit", n.name), e);
                    }
                    if n.state != "running" {
                        s = s.warn(format!("{} is {}", n.name, n.state));
                    } else if n.respawns > 0 {
                        s = s.warn(format!("{} was respawned {} times (last: {})", n.name, n.respawns, n.last_exit.clone().unwrap_or_default()));
                    }
                }
                diag_pub.publish(&s.array(now.max(0) as u64)).await?;
                if !quiet {
                    let kv = |node: &str, key: &str| {
                        node_diag
                            .get(&format!("coax: {node}"))
                            .and_then(|(_, m)| m.get(key).cloned())
                            .filter(|v| v != "NaN")
                            .unwrap_or_else(|| "–".into())
                    };
                    let up = nodes.iter().filter(|n| n.state == "running").count();
                    let acc = seen.accuracy.last().map_or_else(String::new, |a| {
                        format!(" | valid {:.1} % median err {:.2} % wrong>5 % {:.2} %", a.valid * 100.0, a.median_rel * 100.0, a.wrong5 * 100.0)
                    });
                    let lat = if recent.is_empty() {
                        "– (no cloud this second)".to_owned()
                    } else {
                        format!("p50 {:.0} ms p99 {:.0} ms", recent.quantile_ms(0.5), recent.quantile_ms(0.99))
                    };
                    println!(
                        "[status] raw {} Hz | estimator in {} out {} ({} ms/estimate) | depth {:.1} Hz | points {:.1} Hz | exposure→cloud {lat}{acc} | nodes {up}/{}",
                        kv("camera_grabber", "raw_rate_hz"),
                        kv("depth_estimator", "frames_in"),
                        kv("depth_estimator", "estimates_out"),
                        kv("depth_estimator", "estimate_step_ms_median"),
                        r_depth.hz(now),
                        r_points.hz(now),
                        nodes.len()
                    );
                    recent.clear();
                }
            }
        }
    }
    if !depth_scored {
        seen.accuracy.extend(score(seen.depth.as_ref(), truth.as_deref()));
    }
    if !last_cloud.is_empty() {
        match coax_msgs::decode::<PointCloud2>(&last_cloud) {
            Ok(c) => seen.points = Some(c),
            Err(e) => eprintln!("[launch] the last cloud does not decode, points.ply not written: {e}"),
        }
    }
    diags.close().await?;
    points.close().await?;
    depth.close().await?;
    color.close().await?;
    diag_pub.close().await?;
    node.close().await?;
    Ok(seen)
}

/// Write `depth.png` (Turbo over 0.3–2.2 m with its colour bar), `rgb.png` and `points.ply` into `out`.
pub fn write_outputs(seen: &Seen, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut written = Vec::new();
    if let Some(d) = &seen.depth {
        let v = coax_msgs::image::float32_values(d)?;
        let p = out.join("depth.png");
        let map = coax_subrange_merger::preview::depth_colormap(
            &v,
            d.width as usize,
            d.height as usize,
            (0.3, 2.2),
        );
        crate::plot::with_depth_bar(&map, (0.3, 2.2))
            .save(&p)
            .with_context(|| format!("cannot write {}", p.display()))?;
        written.push(p);
    }
    if let Some(c) = &seen.color {
        let rgb = coax_subrange_merger::preview::rgb_for_viewing(&coax_msgs::image::rgb8_bytes(c)?);
        let p = out.join("rgb.png");
        image::RgbImage::from_raw(c.width, c.height, rgb)
            .context("RGB image size")?
            .save(&p)
            .with_context(|| format!("cannot write {}", p.display()))?;
        written.push(p);
    }
    if let Some(pc) = &seen.points {
        let p = out.join("points.ply");
        coax_subrange_merger::preview::write_ply(&p, pc)
            .with_context(|| format!("cannot write {}", p.display()))?;
        written.push(p);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accuracy_counts_surface_pixels_and_takes_the_sorted_median() {
        // truth 1 m everywhere but one pixel without a surface; depths off by 0, 1, 2, 10 % and one hole
        let truth = [1.0, 1.0, 1.0, 1.0, 1.0, f32::NAN];
        let depth = [1.0, 1.01, 0.98, 1.1, f32::NAN, 0.5];
        let a = accuracy(&depth, &truth);
        assert_eq!(a.valid, 4.0 / 5.0);
        assert_eq!(a.wrong5, 1.0 / 5.0);
        // |errors| 0, 0.01, 0.02, 0.1: element 2 of the sorted four
        assert!((a.median_rel - 0.02).abs() < 1e-6, "{a:?}");
        assert!(accuracy(&[f32::NAN], &[1.0]).median_rel.is_nan());

        // the linear-time median is the element a full sort puts at len / 2 (the oracle)
        let mut x = 12345u32;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x as f32 / u32::MAX as f32
        };
        let truth: Vec<f32> = (0..1001).map(|_| 0.3 + 2.0 * next()).collect();
        let depth: Vec<f32> = truth.iter().map(|t| t * (0.9 + 0.2 * next())).collect();
        let mut rel: Vec<f32> = depth.iter().zip(&truth).map(|(z, t)| ((z - t) / t).abs()).collect();
        rel.sort_by(f32::total_cmp);
        assert_eq!(accuracy(&depth, &truth).median_rel, f64::from(rel[rel.len() / 2]));
    }
}
