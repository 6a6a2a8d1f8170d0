//! The 24-bit pattern-LUT entry, sent as 3 bytes little-endian (hardware.md §2.4).
//!
//! | bits | field |
//! |---|---|
//! | 1:0 | trigger type |
//! | 7:2 | pattern number (8-bit: 0 = G, 1 = R, 2 = B plane of the 24-bit image; 1-bit: 0–23) |
//! | 11:8 | bit depth 1–8 |
//! | 14:12 | LED select (bit 0 red, 1 green, 2 blue) |
//! | 16 | invert |
//! | 17 | black fill after the pattern |
//! | 18 | buffer swap (first pattern of a new 24-bit image) |
//! | 19 | TRIG_OUT_1 continues from the previous pattern |

use crate::error::EncodeError;

/// How a LUT entry starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TriggerType {
    /// 0: the internal timer (frame period).
    Internal,
    /// 1: TRIG_IN_1 rising edge.
    ExternalPositive,
    /// 2: TRIG_IN_1 falling edge.
    ExternalNegative,
    /// 3: no trigger, continue from the previous pattern.
    Continue,
}

impl TriggerType {
    /// The 2-bit code.
    pub fn code(self) -> u8 {
        match self {
            TriggerType::Internal => 0,
            TriggerType::ExternalPositive => 1,
            TriggerType::ExternalNegative => 2,
            TriggerType::Continue => 3,
        }
    }

    fn from_code(code: u8) -> Self {
        match code & 3 {
            0 => TriggerType::Internal,
            1 => TriggerType::ExternalPositive,
            2 => TriggerType::ExternalNegative,
            _ => TriggerType::Continue,
        }
    }
}

/// Which LEDs a pattern lights: bit 0 red, bit 1 green, bit 2 blue. The DLP4500NIR board's NIR
/// emitter sits on one of the three channels; which one depends on the board (hardware.md §2.8,
/// `[?]`), so the driver takes it from its configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct LedSelect(pub u8);

impl LedSelect {
    /// No LED (a dark pattern that still triggers the camera).
    pub const NONE: LedSelect = LedSelect(0);
    /// Red.
    pub const RED: LedSelect = LedSelect(1);
    /// Green.
    pub const GREEN: LedSelect = LedSelect(2);
    /// Blue.
    pub const BLUE: LedSelect = LedSelect(4);
}

/// One pattern-LUT entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LutEntry {
    /// how it starts
    pub trigger: TriggerType,
    /// pattern number inside the 24-bit image (0–63; 0x3F = no pattern)
    pub pattern: u8,
    /// bit depth 1–8
    pub bit_depth: u8,
    /// LEDs lit
    pub leds: LedSelect,
    /// invert the pattern
    pub invert: bool,
    /// black fill after the pattern
    pub black_fill: bool,
    /// load the next 24-bit image before this pattern
    pub buffer_swap: bool,
    /// TRIG_OUT_1 stays high from the previous pattern
    pub trig_out_prev: bool,
}

impl LutEntry {
    /// Pattern number meaning "no pattern".
    pub const NO_PATTERN: u8 = 0x3F;

    /// An 8-bit pattern: plane `plane` (0 G, 1 R, 2 B) of the current image.
    pub fn eight_bit(trigger: TriggerType, plane: u8, leds: LedSelect, buffer_swap: bool) -> Self {
        Self {
            trigger,
            pattern: plane,
            bit_depth: 8,
            leds,
            invert: false,
            black_fill: false,
            buffer_swap,
            trig_out_prev: false,
        }
    }

    /// The 24-bit word; refuses fields that do not fit.
    pub fn word(&self) -> Result<u32, EncodeError> {
        if self.pattern > 0x3F {
            return Err(EncodeError::OutOfField {
                field: "LUT pattern number",
                value: self.pattern.into(),
                max: 0x3F,
            });
        }
        if !(1..=8).contains(&self.bit_depth) {
            return Err(EncodeError::BitDepth(self.bit_depth));
        }
        if self.leds.0 > 7 {
            return Err(EncodeError::OutOfField {
                field: "LUT LED select",
                value: self.leds.0.into(),
                max: 7,
            });
        }
        Ok(u32::from(self.trigger.code())
            | u32::from(self.pattern) << 2
            | u32::from(self.bit_depth) << 8
            | u32::from(self.leds.0) << 12
            | u32::from(self.invert) << 16
            | u32::from(self.black_fill) << 17
            | u32::from(self.buffer_swap) << 18
            | u32::from(self.trig_out_prev) << 19)
    }

    /// The 3 bytes sent in MBOX_DATA.
    pub fn to_bytes(&self) -> Result<[u8; 3], EncodeError> {
        let [a, b, c, _] = self.word()?.to_le_bytes();
        Ok([a, b, c])
    }

    /// From the 3 bytes. Every field decodes (a bit depth of 0 or above 8 is kept as it is, for
    /// validation to refuse, as the controller does).
    pub fn from_bytes(b: [u8; 3]) -> Self {
        let w = u32::from_le_bytes([b[0], b[1], b[2], 0]);
        let bit = |n: u32| w >> n & 1 == 1;
        Self {
            trigger: TriggerType::from_code((w & 3) as u8),
            pattern: (w >> 2 & 0x3F) as u8,
            bit_depth: (w >> 8 & 0xF) as u8,
            leds: LedSelect((w >> 12 & 7) as u8),
            invert: bit(16),
            black_fill: bit(17),
            buffer_swap: bit(18),
            trig_out_prev: bit(19),
        }
    }

    /// MBOX_DATA bytes for a whole LUT.
    pub fn lut_bytes(entries: &[LutEntry]) -> Result<Vec<u8>, EncodeError> {
        if entries.len() > crate::MAX_PATTERN_LUT_ENTRIES {
            return Err(EncodeError::TooLong {
                what: "pattern LUT",
                len: entries.len(),
                max: crate::MAX_PATTERN_LUT_ENTRIES,
            });
        }
        let mut out = Vec::with_capacity(3 * entries.len());
        for e in entries {
            out.extend_from_slice(&e.to_bytes()?);
        }
        Ok(out)
    }
}
