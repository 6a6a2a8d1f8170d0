//! Render benchmark: one full 2048×1088 raw frame of the 5-object scene (issue 3 target
//! ≤ 20 ms on one core). `cargo bench -p coax-sim`.
//!
//! `render_raw_frame/five_objects` is the steady state of a static scene with a settled lens
//! (ray cast, camera blur and per-pixel grating amplitudes cached, as in the live pipeline);
//! `capture_cycle_frame/five_objects` is the mean frame of a capture cycle (lens switches
//! included); each `…_noiseless_cached` keeps each state's noiseless projector term as well (the live
//! camera's setting), so a frame costs the noise and the ADC; `first_frame/five_objects` adds the ray cast and the layered camera blur of one
//! sub-range (what a moving scene pays every frame).
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use coax_sim::{Scene, SensorConfig, Simulator};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

fn load() -> (SensorConfig, Scene) {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config");
    let cfg = SensorConfig::from_toml_file(format!("{root}/sensor.toml")).expect("sensor.toml");
    let scene = Scene::from_toml_file(format!("{root}/scenes/five_objects.toml")).expect("scene");
    (cfg, scene)
}

fn bench_render(c: &mut Criterion) {
    let (cfg, scene) = load();
    let mut sim = Simulator::new(cfg.clone(), scene.clone(), 1).expect("sim");
    // Warm the caches of all three sub-ranges.
    for s in 0..3 {
        sim.render_raw_frame(s, s as u16, 0, 0.0).expect("render");
    }
    // The same simulator with the noiseless-frame cache (what the live camera runs).
    let mut cached = Simulator::new(cfg.clone(), scene.clone(), 1).expect("sim");
    cached.set_noiseless_cache_mib(64);
    // Steady state: middle sub-range, settled lens, phase shifts cycling at 170 Hz.
    for (name, sim) in [("five_objects", &mut sim), ("five_objects_noiseless_cached", &mut cached)] {
        let mut k = 0u32;
        c.bench_function(&format!("render_raw_frame/{name}"), |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                let f =
                    sim.render_raw_frame(1, 1, (k % 5) as u8, 1.0 + f64::from(k) / 170.0).expect("render");
                black_box(f.raw_mosaic[12345])
            });
        });
    }
    // A capture cycle (coax sim capture): 3 sub-ranges × (dark + 5 shifts); the first frame
    // after each lens switch is unsettled and rebuilds the per-pixel amplitude cache.
    let plan = coax_sim::capture_plan(&cfg, 1, coax_sim::PlanOptions::default()).expect("plan");
    for (name, sim) in [("five_objects", &mut sim), ("five_objects_noiseless_cached", &mut cached)] {
        let (mut i, mut t0) = (0usize, 100.0);
        c.bench_function(&format!("capture_cycle_frame/{name}"), |b| {
            b.iter(|| {
                let p = plan[i % plan.len()];
                if i.is_multiple_of(plan.len()) {
                    t0 += 1.0;
                }
                i += 1;
                let f = sim
                    .render_raw_frame(p.subrange_index, p.pattern_id, p.pattern_shift, t0 + p.time_s)
                    .expect("render");
                black_box(f.raw_mosaic[12345])
            });
        });
    }
    let mut group = c.benchmark_group("first_frame");
    group.sample_size(10);
    group.bench_function("five_objects", |b| {
        b.iter(|| {
            let mut sim = Simulator::new(cfg.clone(), scene.clone(), 1).expect("sim");
            black_box(sim.render_raw_frame(1, 1, 0, 0.0).expect("render").raw_mosaic[7])
        });
    });
    group.finish();
}

criterion_group!(benches, bench_render);
criterion_main!(benches);
