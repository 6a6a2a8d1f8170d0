//! Exploratory probe (ignored): q and residual per shift and distance for one sub-range.
#![allow(clippy::unwrap_used)]
mod support;

use coax_depth::{Calibration, Estimator, EstimatorConfig};
use coax_sim::{Scene, Simulator};
use std::sync::Arc;

#[test]
#[ignore]
fn q_probe() {
    let path = support::workspace().join("target/probe-cal.json");
    let cal = match Calibration::load(&path) {
        Ok(c) => Arc::new(c),
        Err(_) => {
            let c = support::default_calibration();
            c.save(&path).unwrap();
            c
        }
    };
    let sensor = support::sensor();
    let sub: usize = std::env::var("SUB").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    let pid = sensor.subranges[sub].pattern_id;
    let mut est = Estimator::new(cal.clone(), EstimatorConfig::default()).unwrap();
    let pc = cal.pattern(sub as u8, pid).unwrap();
    for sh in &pc.shifts {
        eprintln!(
            "shift {} x: a {:.6} b {:.6} phi0 {:.3} amp {:.1} | y: a {:.6} b {:.6} phi0 {:.3} amp {:.1}",
            sh.shift,
            sh.grating_x.alpha_cpp,
            sh.grating_x.beta_cpp,
            sh.grating_x.phi0_rad,
            sh.grating_x.amplitude_dn,
            sh.grating_y.alpha_cpp,
            sh.grating_y.beta_cpp,
            sh.grating_y.phi0_rad,
            sh.grating_y.amplitude_dn
        );
    }
    let (vo, ve) = sensor.nominal_foci_dpt(sub).unwrap();
    eprintln!("foci: o {:.3} m e {:.3} m", 1.0 / vo, 1.0 / ve);
    for i in 0..18 {
        let v = 1.0 / 0.3 + (1.0 / 2.2 - 1.0 / 0.3) * i as f64 / 17.0;
        let d = 1.0 / v;
        let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(d, 0.8), 7).unwrap();
        let mut line = format!("d {d:.3}:");
        for k in 0..pc.shifts.len() as u8 {
            let f = sim.render_raw_frame(sub, pid, k, 0.0).unwrap();
            let raw = support::to_raw_frame(&f, sub as u8, 1);
            let (g, fits) = est.cell_fits(&raw, 32).unwrap();
            // centre cell
            let c = fits[(g.rows() / 2) * g.cols() + g.cols() / 2].unwrap();
            line += &format!(
                " [q {:+.3} ax {:6.1} ay {:6.1} dc {:6.1} res {:7.1}]",
                c.q(),
                c.a_x,
                c.a_y,
                c.dc,
                c.residual_var
            );
        }
        eprintln!("{line}");
    }
}
