//! Exploratory probe (ignored): prints calibration and flat-plane error statistics.
#![allow(clippy::unwrap_used, clippy::needless_range_loop, clippy::type_complexity)]
mod support;

use coax_depth::{Estimator, EstimatorConfig};
use coax_sim::{Scene, Simulator};

#[test]
#[ignore]
fn probe() {
    let t = std::time::Instant::now();
    let path = support::workspace().join("target/probe-cal.json");
    let cal = match coax_depth::Calibration::load(&path) {
        Ok(c) if std::env::var("RECAL").is_err() => std::sync::Arc::new(c),
        _ => {
            let c = support::default_calibration();
            c.save(&path).unwrap();
            c
        }
    };
    eprintln!("calibration took {:?}; noise {:?}", t.elapsed(), cal.noise);
    for s in &cal.subranges {
        for p in &s.patterns {
            let ok = p.curves.iter().filter(|c| c.is_some()).count();
            let c = p.curves[p.curves.len() / 2 + p.zones_x / 2].as_ref().unwrap();
            eprintln!(
                "sub {} pat {} zones {}/{} range {:?} ord {} periods {:.2} {:.2} q [{:.3},{:.3}] knots {}",
                s.subrange,
                p.pattern_id,
                ok,
                p.curves.len(),
                p.depth_range_m,
                p.ordinary_grating,
                p.shifts[0].grating_x.period_px(),
                p.shifts[0].grating_y.period_px(),
                c.q_min,
                c.q_max,
                c.q_knots.len()
            );
        }
    }
    let sensor = support::sensor();
    let window = std::env::var("WINDOW").ok().and_then(|s| s.parse().ok()).unwrap_or(16);
    let mut est =
        Estimator::new(cal.clone(), EstimatorConfig { window_px: window, ..EstimatorConfig::default() })
            .unwrap();
    for &d in &[0.35, 0.45, 0.6, 0.8, 1.0, 1.4, 2.0] {
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(d, 0.8), 7).unwrap();
        for sub in 0..3usize {
            let pid = sensor.subranges[sub].pattern_id;
            // Command the lens and wait for it to settle before the exposure.
            let t0 = sub as f64;
            sim.command_lens(sub, t0).unwrap();
            let f = sim.render_raw_frame(sub, pid, 0, t0 + 0.05).unwrap();
            assert!(f.lens_settled);
            let raw = support::to_raw_frame(&f, sub as u8, 1);
            let t = std::time::Instant::now();
            let r = est.estimate(&raw).unwrap();
            let dt = t.elapsed();
            let errs: Vec<f64> = r.depth_m.iter().filter(|z| z.is_finite()).map(|&z| z as f64 - d).collect();
            let n = errs.len().max(1) as f64;
            let mean = errs.iter().sum::<f64>() / n;
            let sd = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
            let sig: Vec<f64> = r.sigma_m.iter().filter(|z| z.is_finite()).map(|&z| z as f64).collect();
            let msig = sig.iter().sum::<f64>() / sig.len().max(1) as f64;
            // z-scores and per-zone (64x68 px blocks) bias spread
            let (w, h) = (r.width, r.height);
            let mut zs = Vec::new();
            let mut zone_bias: Vec<(f64, usize)> = vec![(0.0, 0); 128];
            for y in 0..h {
                for x in 0..w {
                    let (z, sg) = (r.depth_m[y * w + x], r.sigma_m[y * w + x]);
                    if z.is_finite() {
                        zs.push((z as f64 - d) / sg as f64);
                        let zi = (y * 8 / h) * 16 + x * 16 / w;
                        zone_bias[zi].0 += z as f64 - d;
                        zone_bias[zi].1 += 1;
                    }
                }
            }
            let zn = zs.len().max(1) as f64;
            let zm = zs.iter().sum::<f64>() / zn;
            let zsd = (zs.iter().map(|e| (e - zm).powi(2)).sum::<f64>() / zn).sqrt();
            let zb: Vec<f64> =
                zone_bias.iter().filter(|b| b.1 > 100).map(|b| b.0 / b.1 as f64 * 1e3).collect();
            let zbm = zb.iter().sum::<f64>() / zb.len().max(1) as f64;
            let zbsd = (zb.iter().map(|e| (e - zbm).powi(2)).sum::<f64>() / zb.len().max(1) as f64).sqrt();
            eprintln!(
                "    z-score mean {zm:+.2} sd {zsd:.2}; zone-bias sd {zbsd:.2} mm (max {:.2})",
                zb.iter().fold(0.0f64, |a, b| a.max(b.abs()))
            );
            eprintln!(
                "d {d} sub {sub}: valid {:.3} bias {:+.2}mm sd {:.2}mm mean σ {:.2}mm  ({:?}) rejects {:?}",
                r.valid_pixels as f64 / (r.width * r.height) as f64,
                mean * 1e3,
                sd * 1e3,
                msig * 1e3,
                dt,
                est.last_rejects
            );
        }
    }
}
