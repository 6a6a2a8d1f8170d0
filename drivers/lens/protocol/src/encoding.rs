//! Physical values ↔ the integers on the wire (hardware.md §1.5).
//!
//! All multi-byte integers of the LD4 protocol are big-endian `i16`. The protocol types in
//! [`crate::Request`] and [`crate::Reply`] carry these raw integers; this module converts them
//! to and from diopters, °C and mA. Conversions that can fail (a value that does not fit the
//! 16-bit field, NaN) return [`EncodeError`], never a silently saturated value.

use crate::error::EncodeError;

/// Focal-power resolution of the LD4: one raw step is 1/200 dpt.
pub const DPT_PER_RAW: f64 = 1.0 / 200.0;

/// Temperature resolution: one raw step is 1/16 °C (0.0625 °C).
pub const CELSIUS_PER_RAW: f64 = 1.0 / 16.0;

/// Full scale of the current field: ±4096 is ±`I_max`. Drivers disagree on 4095 vs 4096
/// (hardware.md §1.5); scaling by 4096 and refusing |x| > 4095 satisfies both.
pub const CURRENT_FULL_SCALE: f64 = 4096.0;

/// Largest current code accepted (see [`CURRENT_FULL_SCALE`]).
pub const CURRENT_RAW_LIMIT: i16 = 4095;

/// The firmware type letter returned by the `H` command (`A`, `B`, `C`, `E`, `F`, …).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FirmwareType(pub u8);

impl FirmwareType {
    /// How this firmware encodes focal power, or `None` for a type no public source documents
    /// (the driver then needs an explicit override rather than a guess).
    pub fn focal_power_encoding(self) -> Option<FocalPowerEncoding> {
        match self.0 {
            b'A' => Some(FocalPowerEncoding::OffsetFive),
            b'B' | b'C' | b'E' | b'F' => Some(FocalPowerEncoding::Plain),
            _ => None,
        }
    }

    /// The letter as a `char` (non-ASCII bytes show as U+FFFD).
    pub fn as_char(self) -> char {
        if self.0.is_ascii() { char::from(self.0) } else { char::REPLACEMENT_CHARACTER }
    }
}

impl std::fmt::Display for FirmwareType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_ascii_graphic() {
            write!(f, "{}", char::from(self.0))
        } else {
            write!(f, "{:#04x}", self.0)
        }
    }
}

/// The focal-power encoding, which depends on the firmware type (hardware.md §1.5, `[2+]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FocalPowerEncoding {
    /// Firmware type A: `raw = (dpt + 5) × 200`.
    OffsetFive,
    /// Firmware types B, C, E, F: `raw = dpt × 200`.
    Plain,
}

impl FocalPowerEncoding {
    fn offset_dpt(self) -> f64 {
        match self {
            FocalPowerEncoding::OffsetFive => 5.0,
            FocalPowerEncoding::Plain => 0.0,
        }
    }

    /// Diopters from the raw focal-power field.
    pub fn dpt_from_raw(self, raw: i16) -> f64 {
        f64::from(raw) * DPT_PER_RAW - self.offset_dpt()
    }

    /// The raw focal-power field nearest to `dpt`.
    pub fn raw_from_dpt(self, dpt: f64) -> Result<i16, EncodeError> {
        to_i16((dpt + self.offset_dpt()) / DPT_PER_RAW, "focal power", dpt, "dpt", |r| self.dpt_from_raw(r))
    }

    /// `dpt` rounded to what the wire can carry (a multiple of 1/200 dpt).
    pub fn quantize_dpt(self, dpt: f64) -> Result<f64, EncodeError> {
        Ok(self.dpt_from_raw(self.raw_from_dpt(dpt)?))
    }
}

/// °C from the raw temperature field (`TCA` reply, temperature limits).
pub fn celsius_from_raw(raw: i16) -> f64 {
    f64::from(raw) * CELSIUS_PER_RAW
}

/// The raw temperature field nearest to `celsius`.
pub fn raw_from_celsius(celsius: f64) -> Result<i16, EncodeError> {
    to_i16(celsius / CELSIUS_PER_RAW, "temperature", celsius, "°C", celsius_from_raw)
}

/// Maximum output current in mA from the `CrMA` field (hundredths of a mA, typically 29284).
pub fn max_current_ma_from_raw(raw: i16) -> f64 {
    f64::from(raw) / 100.0
}

/// The `CrMA` field for a maximum output current in mA.
pub fn raw_from_max_current_ma(ma: f64) -> Result<i16, EncodeError> {
    to_i16(ma * 100.0, "maximum current", ma, "mA", max_current_ma_from_raw)
}

/// Converts between mA and the current code (`Aw`/`Ar`, software current limits), given the
/// driver's maximum output current `I_max` (from `CrMA`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurrentScale {
    max_ma: f64,
}

impl CurrentScale {
    /// A scale for `I_max = max_ma`; `None` unless `max_ma` is finite and positive.
    pub fn new(max_ma: f64) -> Option<Self> {
        (max_ma.is_finite() && max_ma > 0.0).then_some(Self { max_ma })
    }

    /// `I_max` in mA.
    pub fn max_ma(self) -> f64 {
        self.max_ma
    }

    /// mA from a current code.
    pub fn ma_from_raw(self, raw: i16) -> f64 {
        f64::from(raw) / CURRENT_FULL_SCALE * self.max_ma
    }

    /// The current code nearest to `ma`; refused beyond ±[`CURRENT_RAW_LIMIT`].
    pub fn raw_from_ma(self, ma: f64) -> Result<i16, EncodeError> {
        let raw =
            to_i16(ma / self.max_ma * CURRENT_FULL_SCALE, "current", ma, "mA", |r| self.ma_from_raw(r))?;
        if raw.unsigned_abs() > CURRENT_RAW_LIMIT.unsigned_abs() {
            let limit = self.ma_from_raw(CURRENT_RAW_LIMIT);
            return Err(EncodeError::OutOfField {
                quantity: "current",
                value: ma,
                unit: "mA",
                min: -limit,
                max: limit,
            });
        }
        Ok(raw)
    }
}

/// Rounds `scaled` to the nearest `i16`, refusing NaN and values beyond the field; `from_raw`
/// maps a raw value back to the physical unit, to name the representable range in the error.
fn to_i16(
    scaled: f64,
    quantity: &'static str,
    value: f64,
    unit: &'static str,
    from_raw: impl Fn(i16) -> f64,
) -> Result<i16, EncodeError> {
    if !scaled.is_finite() {
        return Err(EncodeError::NotFinite { quantity, unit });
    }
    let rounded = scaled.round();
    if rounded < f64::from(i16::MIN) || rounded > f64::from(i16::MAX) {
        let (a, b) = (from_raw(i16::MIN), from_raw(i16::MAX));
        return Err(EncodeError::OutOfField { quantity, value, unit, min: a.min(b), max: a.max(b) });
    }
    // In range and integral, so the cast is exact.
    Ok(rounded as i16)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn firmware_types_map_to_their_documented_encodings() {
        assert_eq!(FirmwareType(b'A').focal_power_encoding(), Some(FocalPowerEncoding::OffsetFive));
        for t in [b'B', b'C', b'E', b'F'] {
            assert_eq!(FirmwareType(t).focal_power_encoding(), Some(FocalPowerEncoding::Plain));
        }
        assert_eq!(FirmwareType(b'D').focal_power_encoding(), None);
        assert_eq!(FirmwareType(b'Z').focal_power_encoding(), None);
    }

    #[test]
    fn focal_power_encodings() {
        // hardware.md §1.9: +1.5 dpt on type F is raw 300 (0x012C).
        assert_eq!(FocalPowerEncoding::Plain.raw_from_dpt(1.5).unwrap(), 300);
        // Type A adds 5 dpt before scaling: +1.5 dpt is (1.5 + 5) × 200 = 1300.
        assert_eq!(FocalPowerEncoding::OffsetFive.raw_from_dpt(1.5).unwrap(), 1300);
        assert_eq!(FocalPowerEncoding::OffsetFive.dpt_from_raw(1300), 1.5);
        assert_eq!(FocalPowerEncoding::Plain.dpt_from_raw(-400), -2.0);
        assert_eq!(FocalPowerEncoding::OffsetFive.raw_from_dpt(-5.0).unwrap(), 0);
    }

    #[test]
    fn focal_power_refuses_nan_and_overflow() {
        assert!(matches!(
            FocalPowerEncoding::Plain.raw_from_dpt(f64::NAN),
            Err(EncodeError::NotFinite { .. })
        ));
        let err = FocalPowerEncoding::Plain.raw_from_dpt(200.0).unwrap_err();
        match err {
            EncodeError::OutOfField { min, max, .. } => {
                assert!((max - 163.835).abs() < 1e-9, "{max}");
                assert!((min + 163.84).abs() < 1e-9, "{min}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn temperature_encoding() {
        assert_eq!(raw_from_celsius(35.0).unwrap(), 0x0230);
        assert_eq!(raw_from_celsius(20.0).unwrap(), 0x0140);
        assert_eq!(raw_from_celsius(40.0).unwrap(), 0x0280);
        assert_eq!(celsius_from_raw(0x0230), 35.0);
        assert_eq!(celsius_from_raw(-16), -1.0);
    }

    #[test]
    fn current_scale() {
        let s = CurrentScale::new(292.84).unwrap();
        assert_eq!(max_current_ma_from_raw(29284), 292.84);
        // round(100 / 292.84 × 4096) = round(1398.71) = 1399; the §1.9 vector's x = 1398 is
        // the truncated value some drivers send. Both are within one code (0.07 mA).
        assert_eq!(s.raw_from_ma(100.0).unwrap(), 1399);
        assert!((s.ma_from_raw(1398) - 100.0).abs() < 0.08);
        assert_eq!(s.raw_from_ma(-100.0).unwrap(), -1399);
        // 4095 is the largest code, 4096 (the nominal full scale) is refused.
        assert_eq!(s.raw_from_ma(s.ma_from_raw(4095)).unwrap(), 4095);
        assert!(matches!(s.raw_from_ma(292.84), Err(EncodeError::OutOfField { .. })));
        assert!(CurrentScale::new(0.0).is_none());
        assert!(CurrentScale::new(f64::NAN).is_none());
    }

    mod proptests {
        use super::*;
        use proptest::prelude::*;

        fn encodings() -> impl Strategy<Value = FocalPowerEncoding> {
            prop_oneof![Just(FocalPowerEncoding::OffsetFive), Just(FocalPowerEncoding::Plain)]
        }

        proptest! {
            #[test]
            fn raw_dpt_round_trip(enc in encodings(), raw in any::<i16>()) {
                let dpt = enc.dpt_from_raw(raw);
                prop_assert_eq!(enc.raw_from_dpt(dpt).unwrap(), raw);
            }

            #[test]
            fn quantization_error_is_at_most_half_a_step(enc in encodings(), dpt in -100.0f64..100.0) {
                let q = enc.quantize_dpt(dpt).unwrap();
                prop_assert!((q - dpt).abs() <= DPT_PER_RAW / 2.0 + 1e-12);
            }

            #[test]
            fn celsius_round_trip(raw in any::<i16>()) {
                prop_assert_eq!(raw_from_celsius(celsius_from_raw(raw)).unwrap(), raw);
            }

            #[test]
            fn current_round_trip(max_ma in 100.0f64..400.0, raw in -4095i16..=4095) {
                let s = CurrentScale::new(max_ma).unwrap();
                prop_assert_eq!(s.raw_from_ma(s.ma_from_raw(raw)).unwrap(), raw);
            }
        }
    }
}
