//! The LD4 status byte (in the `MwCA` and `PwTA` replies).
//!
//! Bit meanings come from one driver (LidkeLab `displayError`, hardware.md §1.6, `[1]`/`[?]`); they
//! are decoded for reporting only, and no decision of the driver rests on them alone.

/// The status byte, with one accessor per documented bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct Status(pub u8);

impl Status {
    /// Bit 7: the lens temperature is outside the user's temperature limits.
    pub const TEMPERATURE_OUTSIDE_LIMITS: u8 = 1 << 7;
    /// Bit 6: the focal power is outside the guaranteed range.
    pub const FOCAL_POWER_OUTSIDE_GUARANTEED: u8 = 1 << 6;
    /// Bit 5: the temperature is outside the product specification.
    pub const TEMPERATURE_OUTSIDE_SPEC: u8 = 1 << 5;
    /// Bit 4: focal-power inversion.
    pub const FOCAL_POWER_INVERSION: u8 = 1 << 4;
    /// Bit 3: the requested focal power (or position) cannot be reached.
    pub const CANNOT_REACH_TARGET: u8 = 1 << 3;
    /// Bit 2: no temperature limits have been received.
    pub const NO_TEMPERATURE_LIMITS: u8 = 1 << 2;
    /// Bit 1: no EEPROM, or a faulty one.
    pub const EEPROM_FAULT: u8 = 1 << 1;
    /// Bit 0: not all hardware is available.
    pub const HARDWARE_MISSING: u8 = 1 << 0;

    const NAMES: [(u8, &'static str); 8] = [
        (Self::TEMPERATURE_OUTSIDE_LIMITS, "temperature outside the user limits"),
        (Self::FOCAL_POWER_OUTSIDE_GUARANTEED, "focal power outside the guaranteed range"),
        (Self::TEMPERATURE_OUTSIDE_SPEC, "temperature outside the product specification"),
        (Self::FOCAL_POWER_INVERSION, "focal-power inversion"),
        (Self::CANNOT_REACH_TARGET, "cannot reach the requested focal power"),
        (Self::NO_TEMPERATURE_LIMITS, "no temperature limits received"),
        (Self::EEPROM_FAULT, "no or faulty EEPROM"),
        (Self::HARDWARE_MISSING, "not all hardware available"),
    ];

    /// Whether `bit` (one of the constants) is set.
    pub fn has(self, bit: u8) -> bool {
        self.0 & bit != 0
    }

    /// No bit set.
    pub fn is_ok(self) -> bool {
        self.0 == 0
    }

    /// The set bits' descriptions, most significant first.
    pub fn describe(self) -> Vec<&'static str> {
        Self::NAMES.iter().filter(|(bit, _)| self.has(*bit)).map(|(_, name)| *name).collect()
    }
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_ok() {
            write!(f, "ok")
        } else {
            write!(f, "{:#04x} ({})", self.0, self.describe().join(", "))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bits_are_named_msb_first() {
        let s = Status(Status::TEMPERATURE_OUTSIDE_LIMITS | Status::HARDWARE_MISSING);
        assert_eq!(s.describe(), ["temperature outside the user limits", "not all hardware available"]);
        assert!(s.has(Status::TEMPERATURE_OUTSIDE_LIMITS));
        assert!(!s.has(Status::EEPROM_FAULT));
        assert!(Status(0).is_ok());
        assert_eq!(Status(0).to_string(), "ok");
        assert_eq!(Status(0x04).to_string(), "0x04 (no temperature limits received)");
    }
}
