//! The sensor's patterns on the DMD: each phase shift rendered as an 8-bit image of the
//! 912×1140 diamond mirror array (coax-sim's `Pattern::render_dmd`, the same code the simulator
//! projects with), packed three to a 24-bit flash image, and the LUT that shows them.
//!
//! Packing follows TI's 8-bit pattern numbering: pattern 0 is the G plane, 1 the R plane, 2 the
//! B plane of a 24-bit image (hardware.md §2.4). A pattern's shifts are packed in order, three per
//! image, a pattern starting on a fresh image; the bank's images occupy flash from
//! `first_image` on. Which images the flash holds is the firmware's business: writing them to
//! flash (TI's firmware builder or the bootloader's PROG_MODE) is not part of Coax.

use coax_projector_protocol::{DMD_COLUMNS, DMD_ROWS, LedSelect, LutEntry, TriggerType};
use coax_sim::SensorConfig;
use coax_sim::pattern::DmdLayout;

use crate::error::{Error, Result};

/// Where one phase shift lives in flash.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slot {
    /// flash-image index
    pub image: u8,
    /// 8-bit plane in the image (0 G, 1 R, 2 B)
    pub plane: u8,
}

/// One pattern of the bank: its shifts' slots.
#[derive(Debug, Clone, PartialEq)]
pub struct BankPattern {
    /// pattern id in the sensor config
    pub pattern_id: u16,
    /// its name
    pub name: String,
    /// one slot per shift
    pub slots: Vec<Slot>,
}

/// The sensor's patterns laid out in flash images.
#[derive(Debug, Clone, PartialEq)]
pub struct PatternBank {
    /// the patterns, in config order
    pub patterns: Vec<BankPattern>,
    /// flash images used
    pub image_count: u8,
    /// first flash-image index
    pub first_image: u8,
}

/// How the patterns map onto the DMD, from the sensor config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmdMapping {
    /// the mirror array
    pub layout: DmdLayout,
    /// projection focal length (DMD height → projected angle), m
    pub focal_length_m: f64,
    /// the E meridian's anamorphic magnification, pre-compensated on the DMD
    pub e_magnification: f64,
    /// the E meridian runs along DMD columns (x)
    pub e_axis_columns: bool,
}

impl DmdMapping {
    /// From the sensor config: the DMD layout, the projection lens, the anamorphic factor and
    /// the E meridian's axis (the DMD is co-axial with the sensor, so its axes are the sensor's).
    pub fn from_sensor(sensor: &SensorConfig) -> Result<Self> {
        if sensor.dmd.columns != DMD_COLUMNS || sensor.dmd.rows != DMD_ROWS {
            return Err(Error::InvalidInput {
                what: format!(
                    "dmd {}×{} in the sensor config; the DLPC350 shows {DMD_COLUMNS}×{DMD_ROWS} in pattern mode",
                    sensor.dmd.columns, sensor.dmd.rows
                ),
            });
        }
        Ok(Self {
            layout: sensor.dmd,
            focal_length_m: 1.0 / sensor.optics.projection_power_dpt,
            e_magnification: sensor.anamorphic_factor(),
            e_axis_columns: matches!(sensor.optics.extraordinary_axis, coax_sim::config::Axis::X),
        })
    }
}

impl PatternBank {
    /// Lays out every pattern of the sensor config from flash image `first_image` on.
    pub fn from_sensor(sensor: &SensorConfig, first_image: u8) -> Result<Self> {
        let mut image = usize::from(first_image);
        let mut patterns = Vec::new();
        for (id, p) in sensor.patterns.iter().enumerate() {
            let slots = (0..usize::from(p.shift_count))
                .map(|k| Slot { image: (image + k / 3) as u8, plane: (k % 3) as u8 })
                .collect();
            image += usize::from(p.shift_count).div_ceil(3);
            patterns.push(BankPattern { pattern_id: id as u16, name: p.name.clone(), slots });
        }
        let image_count = image - usize::from(first_image);
        if image > 255 {
            return Err(Error::InvalidInput {
                what: format!(
                    "the patterns need {image_count} flash images from {first_image}: beyond index 255"
                ),
            });
        }
        Ok(Self { patterns, image_count: image_count as u8, first_image })
    }

    /// The pattern with this id.
    pub fn pattern(&self, pattern_id: u16) -> Option<&BankPattern> {
        self.patterns.iter().find(|p| p.pattern_id == pattern_id)
    }

    /// The pattern with this name.
    pub fn by_name(&self, name: &str) -> Option<&BankPattern> {
        self.patterns.iter().find(|p| p.name == name)
    }

    /// The LUT and image list that show `frames` in order, each an internally timed 8-bit
    /// pattern lit by `leds`; `None` is a dark frame (no LED, still a trigger for the camera).
    /// A buffer swap is set wherever the image changes.
    pub fn sequence(&self, frames: &[Option<Slot>], leds: LedSelect) -> (Vec<LutEntry>, Vec<u8>) {
        let mut lut = Vec::with_capacity(frames.len());
        let mut images: Vec<u8> = Vec::new();
        for f in frames {
            let (slot, leds) = match f {
                Some(s) => (*s, leds),
                // A dark frame shows the current image with every LED off.
                None => (
                    images
                        .last()
                        .map_or(Slot { image: self.first_image, plane: 0 }, |&i| Slot { image: i, plane: 0 }),
                    LedSelect::NONE,
                ),
            };
            let swap = images.last() != Some(&slot.image);
            if swap {
                images.push(slot.image);
            }
            lut.push(LutEntry::eight_bit(TriggerType::Internal, slot.plane, leds, swap));
        }
        (lut, images)
    }
}

/// One 24-bit flash image: three 8-bit DMD planes (G, R, B), each row-major 1140 × 912.
#[derive(Debug, Clone, PartialEq)]
pub struct FlashImage {
    /// planes 0 (G), 1 (R), 2 (B); an unused plane is dark
    pub planes: [Vec<u8>; 3],
}

impl FlashImage {
    /// Interleaved RGB bytes (R = plane 1, G = plane 0, B = plane 2), the layout an image file
    /// for TI's firmware builder holds.
    pub fn to_rgb(&self) -> Vec<u8> {
        let [g, r, b] = &self.planes;
        let mut out = Vec::with_capacity(3 * g.len());
        for i in 0..g.len() {
            out.extend_from_slice(&[r[i], g[i], b[i]]);
        }
        out
    }
}

/// Renders shift `shift` of pattern `pattern_id` for the DMD (8 bits per mirror).
pub fn render_shift(sensor: &SensorConfig, map: &DmdMapping, pattern_id: u16, shift: u8) -> Result<Vec<u8>> {
    let p = sensor
        .pattern(pattern_id)
        .map_err(|e| Error::InvalidInput { what: format!("pattern {pattern_id}: {e}") })?;
    if shift >= p.shift_count {
        return Err(Error::InvalidInput {
            what: format!("pattern {pattern_id} has {} shifts, not {}", p.shift_count, u32::from(shift) + 1),
        });
    }
    Ok(p.render_dmd(&map.layout, shift, map.focal_length_m, map.e_magnification, map.e_axis_columns))
}

/// The flash images of one bank pattern, rendered.
pub fn render_images(
    sensor: &SensorConfig,
    map: &DmdMapping,
    pattern: &BankPattern,
) -> Result<Vec<(u8, FlashImage)>> {
    let n = map.layout.columns * map.layout.rows;
    let mut out: Vec<(u8, FlashImage)> = Vec::new();
    for (shift, slot) in pattern.slots.iter().enumerate() {
        let plane = render_shift(sensor, map, pattern.pattern_id, shift as u8)?;
        if out.last().is_none_or(|(i, _)| *i != slot.image) {
            out.push((slot.image, FlashImage { planes: [vec![0; n], vec![0; n], vec![0; n]] }));
        }
        if let Some((_, img)) = out.last_mut() {
            img.planes[usize::from(slot.plane)] = plane;
        }
    }
    Ok(out)
}
