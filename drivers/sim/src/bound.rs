//! The shot-noise (Cramér–Rao) bound on depth precision for a fronto-parallel plane, from the
//! simulator's optics and noise settings: the floor that estimator accuracy is judged against
//! (DESIGN.md §1, optics.md §4). Independent of any estimator.
//!
//! Model over an `n × n` window: c + A_E cos φ_x + A_O cos φ_y (known phase; the E grating runs
//! along sensor x with `extraordinary_axis = "x"`), Poisson and read noise per pixel, averaged
//! over window phase positions; σ_q from the Fisher information, σ_z = σ_q / |dq/dV| · z² with
//! dq/dV of the analytic transfer functions. Vignetting is ignored: use it on the central field.

use crate::config::SensorConfig;
use crate::error::Result;
use crate::render::Simulator;
use crate::scene::Scene;
use std::f64::consts::TAU;

/// σ_z bound (metres) for a plane at `z_m` of NIR albedo `albedo` in sub-range `sub`.
pub fn depth_sigma_bound_m(
    sensor: &SensorConfig,
    sub: usize,
    z_m: f64,
    albedo: f64,
    n: usize,
) -> Result<f64> {
    let mut sim = Simulator::new(sensor.clone(), Scene::flat_target(z_m, albedo), 1)?;
    let pid = sensor.subranges.get(sub).map_or(0, |s| s.pattern_id);
    let (vo, ve) = sensor.nominal_foci_dpt(sub)?;
    let pattern = sim.pattern(pid)?;
    // One NIR pixel subtends 1/f radians.
    let pitch_rad = 1.0 / sensor.sensor.fx_px;
    let period_o_px = 1.0 / (pattern.o_cpr * pitch_rad);
    let period_e_px = 1.0 / (pattern.e_cpr * pitch_rad);
    let s_e = sensor.illumination.projector_mean_e * albedo;
    let amb = sensor.illumination.ambient_nir_e;
    let read2 = sensor.sensor.read_noise_e.powi(2);
    let mut amps = |v: f64| -> Result<(f64, f64)> {
        let t = sim.component_transfer(pid, v, vo, ve)?;
        Ok((s_e * t[0], s_e * t[1]))
    };
    let q = |(ao, ae): (f64, f64)| (ae - ao) / (ae + ao);
    let v = 1.0 / z_m;
    let h = 1e-4;
    let dq_dv = (q(amps(v + h)?) - q(amps(v - h)?)) / (2.0 * h);
    let (ao, ae) = amps(v)?;
    let offsets = 6;
    let mut var_q_sum = 0.0;
    for oi in 0..offsets {
        for oj in 0..offsets {
            let (p0x, p0y) = (TAU * oi as f64 / offsets as f64, TAU * oj as f64 / offsets as f64);
            let mut f = [[0.0f64; 3]; 3];
            for y in 0..n {
                for x in 0..n {
                    let cx = (TAU * x as f64 / period_e_px + p0x).cos();
                    let cy = (TAU * y as f64 / period_o_px + p0y).cos();
                    let mu = s_e + amb + ae * cx + ao * cy;
                    let var = mu.max(1.0) + read2;
                    let g = [1.0, cx, cy];
                    for (a, row) in f.iter_mut().enumerate() {
                        for (b, e) in row.iter_mut().enumerate() {
                            *e += g[a] * g[b] / var;
                        }
                    }
                }
            }
            let cov = invert3(&f);
            let sum = ae + ao;
            let grad = [0.0, 2.0 * ao / (sum * sum), -2.0 * ae / (sum * sum)];
            let mut vq = 0.0;
            for a in 0..3 {
                for b in 0..3 {
                    vq += grad[a] * cov[a][b] * grad[b];
                }
            }
            var_q_sum += vq;
        }
    }
    let sigma_q = (var_q_sum / (offsets * offsets) as f64).sqrt();
    Ok(sigma_q / dq_dv.abs() * z_m * z_m)
}

fn invert3(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let mut r = [[0.0; 3]; 3];
    for (i, row) in r.iter_mut().enumerate() {
        for (j, e) in row.iter_mut().enumerate() {
            let (a, b) = ((j + 1) % 3, (j + 2) % 3);
            let (c, d) = ((i + 1) % 3, (i + 2) % 3);
            *e = (m[a][c] * m[b][d] - m[a][d] * m[b][c]) / det;
        }
    }
    r
}
