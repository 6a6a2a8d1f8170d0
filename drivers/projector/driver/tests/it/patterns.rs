//! Pattern rendering and layout against the sensor config: planes packed G, R, B; the bank's
//! flash layout; the LUT's buffer swaps; the diamond rows' half-column offset; the grating's
//! period on the DMD from the optics (f, anamorphic factor), not from the renderer.

use coax_projector::patterns::{DmdMapping, PatternBank, Slot, render_images, render_shift};
use coax_projector::protocol::LedSelect;
use coax_sim::SensorConfig;

fn sensor() -> SensorConfig {
    SensorConfig::from_toml_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../config/sensor.toml")).unwrap()
}

#[test]
fn bank_packs_each_pattern_three_shifts_per_image() {
    let s = sensor();
    let bank = PatternBank::from_sensor(&s, 2).unwrap();
    let first = &bank.patterns[0];
    let slots: Vec<(u8, u8)> = first.slots.iter().map(|x| (x.image, x.plane)).collect();
    assert_eq!(slots, [(2, 0), (2, 1), (2, 2), (3, 0), (3, 1)]);
    assert_eq!(bank.patterns[1].slots[0], Slot { image: 4, plane: 0 }, "a pattern starts a fresh image");
    let expected: usize = s.patterns.iter().map(|p| usize::from(p.shift_count).div_ceil(3)).sum();
    assert_eq!(usize::from(bank.image_count), expected);
    assert!(bank.by_name("sine_middle").is_some());
    // Dark, then the five shifts: swaps where the image changes, the dark frame unlit.
    let frames: Vec<Option<Slot>> =
        std::iter::once(None).chain(first.slots.iter().copied().map(Some)).collect();
    let (lut, images) = bank.sequence(&frames, LedSelect::BLUE);
    assert_eq!(images, [2, 3]);
    let swaps: Vec<bool> = lut.iter().map(|e| e.buffer_swap).collect();
    assert_eq!(swaps, [true, false, false, false, true, false]);
    assert_eq!(lut[0].leds, LedSelect::NONE);
    assert!(lut[1..].iter().all(|e| e.leds == LedSelect::BLUE && e.bit_depth == 8));
}

#[test]
fn rendered_images_hold_the_shifts_in_their_planes() {
    let s = sensor();
    let map = DmdMapping::from_sensor(&s).unwrap();
    let bank = PatternBank::from_sensor(&s, 0).unwrap();
    let images = render_images(&s, &map, &bank.patterns[0]).unwrap();
    assert_eq!(images.len(), 2);
    let (idx, img) = &images[1];
    assert_eq!(*idx, 1);
    assert_eq!(img.planes[0], render_shift(&s, &map, 0, 3).unwrap());
    assert!(img.planes[2].iter().all(|&v| v == 0), "the unused plane is dark");
    let rgb = images[0].1.to_rgb();
    assert_eq!(rgb.len(), 3 * 912 * 1140);
    let g0 = render_shift(&s, &map, 0, 0).unwrap();
    let r1 = render_shift(&s, &map, 0, 1).unwrap();
    assert_eq!((rgb[0], rgb[1]), (r1[0], g0[0]), "R holds plane 1, G plane 0");
    assert!(render_shift(&s, &map, 0, 5).is_err(), "shift 5 of 5");
}

/// Along a DMD row the E grating (E along columns in config/sensor.toml) must run at
/// f_e · a · (column spacing) / f cycles per column: count mean crossings over the row and
/// compare with the optics.
#[test]
fn the_e_grating_has_the_optics_period_on_the_diamond_array() {
    let s = sensor();
    let map = DmdMapping::from_sensor(&s).unwrap();
    let p = s.pattern(0).unwrap();
    let img = render_shift(&s, &map, 0, 0).unwrap();
    let row: Vec<f64> = img[..912].iter().map(|&v| f64::from(v)).collect();
    let mean = row.iter().sum::<f64>() / row.len() as f64;
    let crossings = row.windows(2).filter(|w| (w[0] - mean) * (w[1] - mean) < 0.0).count();
    let width_m = 912.0 * 10.75e-6;
    let expected = 2.0 * p.e_cpr * map.e_magnification * width_m / map.focal_length_m;
    assert!((crossings as f64 - expected).abs() <= 2.0, "{crossings} crossings, optics say {expected:.1}");
    // The diamond layout, computed here: mirror (c, r) sits at x = (c + ½·(r odd) + ½ − 456) ·
    // 10.75 µm, y = (r + ½ − 570) · 5.37 µm; the E angle is a·x/f, the O angle y/f.
    for (c, r) in [(0usize, 0usize), (100, 1), (455, 569), (911, 1139), (300, 777)] {
        let x = (c as f64 + if r % 2 == 1 { 0.5 } else { 0.0 } + 0.5 - 456.0) * 10.75e-6;
        let y = (r as f64 + 0.5 - 570.0) * 5.37e-6;
        let v = p.value_at_angle(map.e_magnification * x / map.focal_length_m, y / map.focal_length_m, 0);
        let expected = (v * 127.5).round().clamp(0.0, 255.0) as u8;
        assert_eq!(img[r * 912 + c], expected, "mirror ({c}, {r})");
    }
}
