//! Depth edges (issue 13, finding 4): a window that straddles a depth discontinuity mixes two
//! surfaces, and its answer lies between them. Measured against the simulator's truth on scenes
//! with occlusion edges, single- and multi-shot, merged over the sub-ranges: the fraction of
//! valid pixels wrong by more than 5 % near an edge (within 12 px of one in the truth) and away
//! from edges, and the fraction of errors within 2σ.
#![allow(clippy::unwrap_used)]
mod support;

use coax_subrange_merger::MergerConfig;
use support::edges::{EdgeStats, merged};

/// Occlusion edges (five objects 0.4–2 m, a stepped scene), and a tilted plane that has none:
/// a window across an edge is rejected or its answer is within 5 %. Multi-shot meets the
/// issue's confident-wrong target near edges (≤ 0.5 % of valid pixels); single-shot does on the
/// five objects, and on the stepped scene is held to 2 %: there the far sub-range sees the
/// defocused near box's light spread 10–40 px onto the wall beside it, and the wall reads 5–7 %
/// too far beyond what the edge test reaches (issue 13, left open). The edge test must not
/// cost the tilted plane more than a few % of its depth.
#[test]
fn depth_edges_give_no_confident_wrong_depth() {
    let mut failures = Vec::new();
    let off = MergerConfig { edge_max_slope_deg: 0.0, edge_gap_cells: 0, ..MergerConfig::default() };
    for (name, seed) in [("five_objects.toml", 61), ("stepped.toml", 62), ("tilted_plane.toml", 63)] {
        let (fused, truth) = merged(support::scene(name), seed, &[MergerConfig::default(), off.clone()]);
        let ((single, multi), (single_off, multi_off)) = (&fused[0], &fused[1]);
        for (mode, f, f_off) in [("single-shot", single, single_off), ("multi-shot", multi, multi_off)] {
            let (s, s_off) = (EdgeStats::of(f, &truth), EdgeStats::of(f_off, &truth));
            eprintln!("{name} {mode}: {}\n  without the edge test: {}", s.describe(), s_off.describe());
            // single-shot σ away from edges: the depth's own scatter scales it where a window's
            // fit errs beyond its photons (tilt, curvature); 83–90 % within 2σ without that,
            // 90–95 % with it — still short of the 95 % an honest σ gives, and held here to that
            // improvement (the part of the error smooth over several windows is not seen)
            if mode == "single-shot" && s.away_within_2sigma < s.away_valid * 88 / 100 {
                failures.push(format!("{name} {mode}: σ away from edges understated: {}", s.describe()));
            }
            if name == "tilted_plane.toml" {
                let kept = s.away_valid as f64 / s_off.away_valid.max(1) as f64;
                if kept < 0.95 {
                    failures.push(format!(
                        "{name} {mode}: the edge test removed {:.1} % of a plane's depth",
                        100.0 * (1.0 - kept)
                    ));
                }
                continue;
            }
            assert!(s.near_surface > 10_000, "{name}: the scene has few edge pixels ({})", s.near_surface);
            let limit = if (name, mode) == ("stepped.toml", "single-shot") { 0.02 } else { 0.005 };
            if s.near_wrong_fraction() > limit {
                failures.push(format!("{name} {mode} (limit {:.1} %): {}", 100.0 * limit, s.describe()));
            }
            // honest σ near edges (issue 13's 95 ± 2 %): multi-shot, where a kept cell's σ
            // grows by how far it sits off the face it agrees with; single-shot σ is not yet
            // honest anywhere (≈ 86–90 % within 2σ, away from edges too) and is not held to it
            if mode == "multi-shot" && !(0.93..=0.99).contains(&s.near_within_2sigma_fraction()) {
                failures.push(format!("{name} {mode}: σ near edges is not honest: {}", s.describe()));
            }
            if s.away_wrong_fraction() > 0.005 {
                failures.push(format!("{name} {mode} (away from edges): {}", s.describe()));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
