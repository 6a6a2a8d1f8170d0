//! The simulated LD4 + EL-16-40-TC: what the firmware answers to each request, and the lens it
//! drives, with first-order optical dynamics and a thermal model.
//!
//! Model (every number is a [`SimLensConfig`] field, defaults for the 5D lens):
//! - The lens's steady focal power is `P(I, T) = P0 + k·I + c·(T − T_ref)`: linear in the
//!   current `I` (k = 0.01 dpt/mA, so ±250 mA spans −2 … +3 dpt around P0 = 0.5 dpt) and
//!   drifting with temperature (c = −0.02 dpt/°C). No public source gives the coefficients
//!   (hardware.md §1.7); they are model parameters, not facts about the lens.
//! - The optical power follows `P(I, T)` with a first-order lag, time constant 5 ms: 63 % of a
//!   step after 5 ms, within 1 % after 23 ms, 0.7 % after 25 ms (the "≈ 5 ms response, ≈ 25 ms
//!   settling" of §1.7).
//! - The lens temperature relaxes to `ambient + h·I²` with a 60 s time constant (self-heating).
//! - Current mode (`D`): the current is what was commanded; the focal power drifts with the
//!   temperature. Focal-power mode (`C`): the firmware picks the current that gives the set
//!   point at the measured temperature, clamped to the current limits; outside the user's
//!   temperature limits it compensates only up to the nearest limit, so the power drifts.
//! - The guaranteed focal-power range for a temperature window is the intersection, over the
//!   window, of what the current limits can reach, and of the lens's specified range
//!   (−2 … +3 dpt): a wider window gives a narrower range, as the LD4 documents.
//! - The firmware reports in `PrDA` what it knows: the set point in mode `C`, its estimate
//!   `P(I, T)` in the other modes. The membrane's lag is invisible to it (the LD4 has no optical
//!   sensor); [`SimLens::optical_power_dpt`] is the truth a camera would see.

use std::time::Duration;

use coax_lens_protocol::{
    CurrentLimit, CurrentScale, ErrorCode, FirmwareType, FirmwareVersion, FocalPowerEncoding, OperatingMode,
    RangeReport, Reply, Request, Status, VersionForm, encoding,
};

use crate::error::{Error, Result};

/// The optical part of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct OpticsModel {
    /// focal power at zero current and the reference temperature
    pub power_at_zero_current_dpt: f64,
    /// focal power per mA
    pub dpt_per_ma: f64,
    /// focal power drift per °C
    pub dpt_per_celsius: f64,
    /// reference temperature of the two above
    pub reference_c: f64,
    /// first-order time constant of the membrane
    pub time_constant: Duration,
    /// the lens's specified focal-power range (min, max)
    pub spec_range_dpt: (f64, f64),
}

impl Default for OpticsModel {
    fn default() -> Self {
        Self {
            power_at_zero_current_dpt: 0.5,
            dpt_per_ma: 0.01,
            dpt_per_celsius: -0.02,
            reference_c: 25.0,
            time_constant: Duration::from_millis(5),
            spec_range_dpt: (-2.0, 3.0),
        }
    }
}

/// The thermal part of the model.
#[derive(Debug, Clone, PartialEq)]
pub struct ThermalModel {
    /// surrounding temperature
    pub ambient_c: f64,
    /// steady self-heating per mA² of current
    pub heating_c_per_ma2: f64,
    /// first-order time constant
    pub time_constant: Duration,
    /// the product's specified operating range (min, max)
    pub spec_c: (f64, f64),
}

impl Default for ThermalModel {
    fn default() -> Self {
        Self {
            ambient_c: 25.0,
            heating_c_per_ma2: 1.6e-4,
            time_constant: Duration::from_secs(60),
            spec_c: (-20.0, 65.0),
        }
    }
}

/// Everything about the simulated device.
#[derive(Debug, Clone, PartialEq)]
pub struct SimLensConfig {
    /// `H` reply
    pub firmware_type: u8,
    /// `V` reply
    pub firmware_version: FirmwareVersion,
    /// which `V` request form the firmware answers (`None`: both); the real one is `[?]`
    pub version_form: Option<VersionForm>,
    /// `X` reply
    pub serial_number: [u8; 8],
    /// `IR` reply
    pub device_id: [u8; 8],
    /// `CrMA` value, mA
    pub max_current_ma: f64,
    /// software current limits (lower, upper) as current codes
    pub current_limits_raw: (i16, i16),
    /// reply to a request with a bad CRC: `Some(code)` → `E code`, `None` → old firmware's `N`
    pub crc_error_code: Option<Vec<u8>>,
    /// lens optics
    pub optics: OpticsModel,
    /// lens temperature
    pub thermal: ThermalModel,
}

impl Default for SimLensConfig {
    fn default() -> Self {
        Self {
            firmware_type: b'F',
            firmware_version: FirmwareVersion { major: 3, minor: 10, build: 2, revision: 0 },
            version_form: None,
            serial_number: *b"SIM00001",
            device_id: *b"LD4SIM01",
            max_current_ma: 292.84,
            current_limits_raw: (-4095, 4095),
            crc_error_code: Some(b"1".to_vec()),
            optics: OpticsModel::default(),
            thermal: ThermalModel::default(),
        }
    }
}

/// The simulated LD4 and its lens, stepped by the caller's clock.
#[derive(Debug, Clone)]
pub struct SimLens {
    cfg: SimLensConfig,
    encoding: FocalPowerEncoding,
    scale: CurrentScale,
    mode: OperatingMode,
    /// current through the lens, mA
    current_ma: f64,
    /// mode-C set point (raw, firmware encoding)
    set_point_raw: i16,
    /// user temperature limits (min, max), °C
    temperature_limits_c: Option<(f64, f64)>,
    temperature_c: f64,
    optical_dpt: f64,
    last: Duration,
}

impl SimLens {
    /// A device just powered on at `now`: current mode, zero current, at ambient temperature,
    /// the membrane at rest.
    ///
    /// A firmware type without a documented encoding is simulated with the plain one (×200).
    pub fn new(cfg: SimLensConfig, now: Duration) -> Result<Self> {
        let encoding =
            FirmwareType(cfg.firmware_type).focal_power_encoding().unwrap_or(FocalPowerEncoding::Plain);
        let scale = CurrentScale::new(cfg.max_current_ma).ok_or_else(|| Error::InvalidInput {
            what: format!("simulated maximum current {} mA must be positive", cfg.max_current_ma),
        })?;
        let (lo, hi) = cfg.current_limits_raw;
        if lo > hi || lo.unsigned_abs() > 4095 || hi.unsigned_abs() > 4095 {
            return Err(Error::InvalidInput {
                what: format!("simulated current limits {lo} … {hi} must be ordered and within ±4095"),
            });
        }
        if cfg.optics.dpt_per_ma == 0.0 || !cfg.optics.dpt_per_ma.is_finite() {
            return Err(Error::InvalidInput {
                what: "simulated lens gain (dpt per mA) must be non-zero".into(),
            });
        }
        let temperature_c = cfg.thermal.ambient_c;
        let mut lens = Self {
            cfg,
            encoding,
            scale,
            mode: OperatingMode::Current,
            current_ma: 0.0,
            set_point_raw: 0,
            temperature_limits_c: None,
            temperature_c,
            optical_dpt: 0.0,
            last: now,
        };
        lens.optical_dpt = lens.steady_power(0.0, temperature_c);
        Ok(lens)
    }

    /// The configuration.
    pub fn config(&self) -> &SimLensConfig {
        &self.cfg
    }

    /// Power cycle at `now` (a USB unplug and replug): firmware state back to power-on; the lens
    /// keeps its temperature, and its membrane relaxes from where it was.
    pub fn power_cycle(&mut self, now: Duration) {
        self.advance(now);
        self.mode = OperatingMode::Current;
        self.current_ma = 0.0;
        self.set_point_raw = 0;
        self.temperature_limits_c = None;
    }

    fn steady_power(&self, current_ma: f64, temperature_c: f64) -> f64 {
        let o = &self.cfg.optics;
        o.power_at_zero_current_dpt
            + o.dpt_per_ma * current_ma
            + o.dpt_per_celsius * (temperature_c - o.reference_c)
    }

    fn current_limits_ma(&self) -> (f64, f64) {
        let (lo, hi) = self.cfg.current_limits_raw;
        (self.scale.ma_from_raw(lo), self.scale.ma_from_raw(hi))
    }

    fn set_point_dpt(&self) -> f64 {
        self.encoding.dpt_from_raw(self.set_point_raw)
    }

    /// The mode-C controller: the current that gives the set point at temperature `t`
    /// (compensating only up to the nearest user limit), unclamped.
    fn controller_current_ma(&self, t: f64) -> f64 {
        let o = &self.cfg.optics;
        let t_comp = match self.temperature_limits_c {
            Some((lo, hi)) => t.clamp(lo, hi),
            None => t,
        };
        (self.set_point_dpt() - o.power_at_zero_current_dpt - o.dpt_per_celsius * (t_comp - o.reference_c))
            / o.dpt_per_ma
    }

    fn applied_current_ma(&self, t: f64) -> f64 {
        let (lo, hi) = self.current_limits_ma();
        match self.mode {
            OperatingMode::FocalPower => self.controller_current_ma(t).clamp(lo, hi),
            _ => self.current_ma.clamp(lo, hi),
        }
    }

    /// Steps the model to `now` (never backwards).
    pub fn advance(&mut self, now: Duration) {
        let Some(mut dt) = now.checked_sub(self.last) else { return };
        self.last = now;
        // Substeps short against the thermal time constant; the optics are exact within each.
        let max_step = self.cfg.thermal.time_constant.mul_f64(0.005).max(Duration::from_micros(100));
        while !dt.is_zero() {
            let h = dt.min(max_step);
            dt -= h;
            let t = self.temperature_c;
            let current = self.applied_current_ma(t);
            if self.mode == OperatingMode::FocalPower {
                self.current_ma = current;
            }
            let th = &self.cfg.thermal;
            let t_eq = th.ambient_c + th.heating_c_per_ma2 * current * current;
            self.temperature_c = t_eq + (t - t_eq) * decay(h, th.time_constant);
            let target = self.steady_power(current, t);
            self.optical_dpt = target + (self.optical_dpt - target) * decay(h, self.cfg.optics.time_constant);
        }
    }

    /// The focal power the lens has at `now`: the truth a camera would see.
    pub fn optical_power_dpt(&mut self, now: Duration) -> f64 {
        self.advance(now);
        self.optical_dpt
    }

    /// The focal power the lens settles at with the present current and temperature.
    pub fn steady_power_dpt(&mut self, now: Duration) -> f64 {
        self.advance(now);
        let t = self.temperature_c;
        self.steady_power(self.applied_current_ma(t), t)
    }

    /// The lens temperature at `now`.
    pub fn temperature_c(&mut self, now: Duration) -> f64 {
        self.advance(now);
        self.temperature_c
    }

    /// Changes the surrounding temperature from `now` on.
    pub fn set_ambient_c(&mut self, now: Duration, ambient_c: f64) {
        self.advance(now);
        self.cfg.thermal.ambient_c = ambient_c;
    }

    /// Sets the lens temperature at `now` directly (a test's shortcut past the thermal lag).
    pub fn set_temperature_c(&mut self, now: Duration, celsius: f64) {
        self.advance(now);
        self.temperature_c = celsius;
    }

    /// The operating mode.
    pub fn mode(&self) -> OperatingMode {
        self.mode
    }

    /// Current through the lens at `now`, mA.
    pub fn current_ma(&mut self, now: Duration) -> f64 {
        self.advance(now);
        self.applied_current_ma(self.temperature_c)
    }

    /// The focal-power range guaranteed over the user's temperature window (or at the present
    /// temperature if none was set): (min, max) dpt.
    pub fn guaranteed_range_dpt(&self) -> (f64, f64) {
        let (i_lo, i_hi) = self.current_limits_ma();
        let (t_lo, t_hi) = self.temperature_limits_c.unwrap_or((self.temperature_c, self.temperature_c));
        let reach_lo = self.steady_power(i_lo, t_lo).max(self.steady_power(i_lo, t_hi));
        let reach_hi = self.steady_power(i_hi, t_lo).min(self.steady_power(i_hi, t_hi));
        let (spec_lo, spec_hi) = self.cfg.optics.spec_range_dpt;
        (reach_lo.max(spec_lo), reach_hi.min(spec_hi))
    }

    fn status(&self) -> Status {
        let t = self.temperature_c;
        let mut s = 0;
        match self.temperature_limits_c {
            Some((lo, hi)) if t < lo || t > hi => s |= Status::TEMPERATURE_OUTSIDE_LIMITS,
            Some(_) => {}
            None => s |= Status::NO_TEMPERATURE_LIMITS,
        }
        let (spec_lo, spec_hi) = self.cfg.thermal.spec_c;
        if t < spec_lo || t > spec_hi {
            s |= Status::TEMPERATURE_OUTSIDE_SPEC;
        }
        if self.mode == OperatingMode::FocalPower {
            let (lo, hi) = self.guaranteed_range_dpt();
            let sp = self.set_point_dpt();
            if sp < lo || sp > hi {
                s |= Status::FOCAL_POWER_OUTSIDE_GUARANTEED;
            }
            let (i_lo, i_hi) = self.current_limits_ma();
            let wanted = self.controller_current_ma(t);
            if wanted < i_lo || wanted > i_hi {
                s |= Status::CANNOT_REACH_TARGET;
            }
        }
        Status(s)
    }

    fn range_report(&self) -> RangeReport {
        let (lo, hi) = self.guaranteed_range_dpt();
        // Rounded inwards, so that both reported ends are inside the range.
        let enc = self.encoding;
        let mut max = enc.raw_from_dpt(hi).unwrap_or(i16::MAX);
        if enc.dpt_from_raw(max) > hi + 1e-9 {
            max = max.saturating_sub(1);
        }
        let mut min = enc.raw_from_dpt(lo).unwrap_or(i16::MIN);
        if enc.dpt_from_raw(min) < lo - 1e-9 {
            min = min.saturating_add(1);
        }
        RangeReport { status: self.status(), max, min }
    }

    fn estimate_raw(&self) -> i16 {
        let t = self.temperature_c;
        let p = self.steady_power(self.applied_current_ma(t), t);
        self.encoding.raw_from_dpt(p).unwrap_or(if p > 0.0 { i16::MAX } else { i16::MIN })
    }

    /// The reply the firmware sends to a request with a bad CRC.
    pub fn crc_error_reply(&self) -> Reply {
        match self.cfg.crc_error_code.as_deref().and_then(ErrorCode::new) {
            Some(code) => Reply::DeviceError(code),
            None => Reply::LegacyCrcError,
        }
    }

    /// Handles one well-formed request at `now`; `None` where the firmware stays silent (set
    /// commands, and the `V` form this firmware does not answer).
    pub fn handle(&mut self, now: Duration, request: Request) -> Option<Reply> {
        self.advance(now);
        let reply = match request {
            Request::Handshake => {
                // The handshake resets the lens current to zero (hardware.md §1.2).
                self.mode = OperatingMode::Current;
                self.current_ma = 0.0;
                Reply::Ready
            }
            Request::FirmwareType => Reply::FirmwareType(self.cfg.firmware_type),
            Request::FirmwareVersion(form) => {
                if self.cfg.version_form.is_some_and(|f| f != form) {
                    return None;
                }
                Reply::FirmwareVersion(self.cfg.firmware_version)
            }
            Request::SerialNumber => Reply::SerialNumber(self.cfg.serial_number),
            Request::DeviceId => Reply::DeviceId(self.cfg.device_id),
            Request::MaxCurrent => {
                Reply::MaxCurrent(encoding::raw_from_max_current_ma(self.scale.max_ma()).unwrap_or(i16::MAX))
            }
            Request::GetCurrentLimit(limit) => Reply::CurrentLimit {
                limit,
                raw: match limit {
                    CurrentLimit::Lower => self.cfg.current_limits_raw.0,
                    CurrentLimit::Upper => self.cfg.current_limits_raw.1,
                },
            },
            Request::SetCurrent(raw) => {
                // The controller owns the current in focal-power mode; `Aw` counts in the others.
                if self.mode != OperatingMode::FocalPower {
                    let (lo, hi) = self.current_limits_ma();
                    self.current_ma = self.scale.ma_from_raw(raw).clamp(lo, hi);
                }
                return None;
            }
            Request::GetCurrent => {
                let ma = self.applied_current_ma(self.temperature_c);
                Reply::Current(self.scale.raw_from_ma(ma).unwrap_or(if ma > 0.0 { 4095 } else { -4095 }))
            }
            Request::SetMode(mode) => {
                if mode == OperatingMode::FocalPower && self.mode != OperatingMode::FocalPower {
                    // Bumpless: the set point starts at the power the lens has now.
                    self.set_point_raw = self.estimate_raw();
                }
                if mode != OperatingMode::FocalPower && self.mode == OperatingMode::FocalPower {
                    self.current_ma = self.applied_current_ma(self.temperature_c);
                }
                self.mode = mode;
                match mode {
                    OperatingMode::FocalPower => Reply::FocalPowerMode(self.range_report()),
                    other => Reply::ModeSet(other),
                }
            }
            Request::GetMode => Reply::ActiveMode(self.mode.code()),
            Request::SetFocalPower(raw) => {
                self.set_point_raw = raw;
                return None;
            }
            Request::GetFocalPower => Reply::FocalPower(match self.mode {
                OperatingMode::FocalPower => self.set_point_raw,
                _ => self.estimate_raw(),
            }),
            Request::SetTemperatureLimits { max, min } => {
                let (a, b) = (encoding::celsius_from_raw(min), encoding::celsius_from_raw(max));
                self.temperature_limits_c = Some((a.min(b), a.max(b)));
                Reply::TemperatureLimits(self.range_report())
            }
            Request::LensTemperature => {
                Reply::LensTemperature(encoding::raw_from_celsius(self.temperature_c).unwrap_or(i16::MAX))
            }
        };
        Some(reply)
    }
}

/// `exp(−h/τ)`; 0 for a zero time constant (an instantaneous response).
fn decay(h: Duration, tau: Duration) -> f64 {
    if tau.is_zero() { 0.0 } else { (-h.as_secs_f64() / tau.as_secs_f64()).exp() }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    fn focal_power_mode(lens: &mut SimLens, now: Duration) {
        let max = encoding::raw_from_celsius(40.0).unwrap();
        let min = encoding::raw_from_celsius(20.0).unwrap();
        lens.handle(now, Request::SetTemperatureLimits { max, min }).unwrap();
        lens.handle(now, Request::SetMode(OperatingMode::FocalPower)).unwrap();
    }

    #[test]
    fn a_step_settles_like_a_first_order_lag() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        focal_power_mode(&mut lens, Duration::ZERO);
        let start = lens.optical_power_dpt(Duration::ZERO);
        lens.handle(Duration::ZERO, Request::SetFocalPower(400)); // +2 dpt
        let step = 2.0 - start;
        let at = |lens: &mut SimLens, ms: u64| (lens.optical_power_dpt(MS * ms as u32) - start) / step;
        let r5 = at(&mut lens, 5);
        assert!((r5 - (1.0 - (-1.0f64).exp())).abs() < 1e-3, "63 % after one time constant: {r5}");
        let r25 = at(&mut lens, 25);
        assert!(r25 > 0.99 && r25 < 1.0, "within 1 % after 25 ms: {r25}");
        let r100 = at(&mut lens, 100);
        assert!((r100 - 1.0).abs() < 1e-6, "{r100}");
    }

    #[test]
    fn firmware_reports_the_set_point_while_the_membrane_lags() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        focal_power_mode(&mut lens, Duration::ZERO);
        lens.handle(Duration::ZERO, Request::SetFocalPower(-300));
        assert_eq!(lens.handle(MS, Request::GetFocalPower), Some(Reply::FocalPower(-300)));
        assert!((lens.optical_power_dpt(MS) + 1.5).abs() > 0.5, "still moving after 1 ms");
    }

    #[test]
    fn current_mode_drifts_with_temperature_and_focal_power_mode_compensates() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        // Current mode, 100 mA: the power follows the temperature.
        let x = CurrentScale::new(292.84).unwrap().raw_from_ma(100.0).unwrap();
        lens.handle(Duration::ZERO, Request::SetCurrent(x));
        let t0 = Duration::from_secs(1);
        let cold = lens.optical_power_dpt(t0);
        lens.set_temperature_c(t0, 35.0);
        let warm = lens.optical_power_dpt(t0 + Duration::from_millis(100));
        assert!((warm - cold - (-0.02 * 10.0)).abs() < 0.02, "drift {}", warm - cold);

        // Focal-power mode within the limits: the same temperature change costs nothing.
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        focal_power_mode(&mut lens, Duration::ZERO);
        lens.handle(Duration::ZERO, Request::SetFocalPower(200)); // +1 dpt
        let before = lens.optical_power_dpt(t0);
        lens.set_temperature_c(t0, 35.0);
        let after = lens.optical_power_dpt(t0 + Duration::from_millis(100));
        assert!((before - 1.0).abs() < 1e-6 && (after - 1.0).abs() < 1e-6, "{before} {after}");

        // Beyond the 40 °C limit it compensates only up to 40 °C: 5 °C of drift remain.
        lens.set_temperature_c(t0 + Duration::from_millis(100), 45.0);
        let hot = lens.optical_power_dpt(t0 + Duration::from_millis(200));
        assert!((hot - (1.0 - 0.02 * 5.0)).abs() < 1e-3, "{hot}");
        let Some(Reply::FocalPowerMode(r)) = lens.handle(t0, Request::SetMode(OperatingMode::FocalPower))
        else {
            panic!()
        };
        assert!(r.status.has(Status::TEMPERATURE_OUTSIDE_LIMITS), "{}", r.status);
    }

    #[test]
    fn a_wider_temperature_window_narrows_the_guaranteed_range() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        let range = |lens: &mut SimLens, lo: f64, hi: f64| {
            let req = Request::SetTemperatureLimits {
                max: encoding::raw_from_celsius(hi).unwrap(),
                min: encoding::raw_from_celsius(lo).unwrap(),
            };
            match lens.handle(Duration::ZERO, req) {
                Some(Reply::TemperatureLimits(r)) => (f64::from(r.min) / 200.0, f64::from(r.max) / 200.0),
                other => panic!("{other:?}"),
            }
        };
        let narrow = range(&mut lens, 20.0, 40.0);
        let wide = range(&mut lens, -20.0, 65.0);
        assert_eq!(narrow, (-2.0, 3.0), "the lens's own range limits a narrow window");
        assert!(wide.0 > narrow.0 && wide.1 < narrow.1, "{wide:?} inside {narrow:?}");
    }

    #[test]
    fn self_heating_raises_the_temperature_slowly() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        let x = CurrentScale::new(292.84).unwrap().raw_from_ma(250.0).unwrap();
        lens.handle(Duration::ZERO, Request::SetCurrent(x));
        let t1 = lens.temperature_c(Duration::from_secs(1));
        let t600 = lens.temperature_c(Duration::from_secs(600));
        let rise = 1.6e-4 * 250.0 * 250.0;
        assert!(t1 - 25.0 < 0.05 * rise, "{t1}");
        assert!((t600 - 25.0 - rise).abs() < 0.01 * rise, "{t600}");
    }

    #[test]
    fn handshake_resets_the_current() {
        let mut lens = SimLens::new(SimLensConfig::default(), Duration::ZERO).unwrap();
        lens.handle(Duration::ZERO, Request::SetCurrent(1000));
        assert_eq!(lens.handle(MS, Request::GetCurrent), Some(Reply::Current(1000)));
        assert_eq!(lens.handle(MS, Request::Handshake), Some(Reply::Ready));
        assert_eq!(lens.handle(MS, Request::GetCurrent), Some(Reply::Current(0)));
    }

    #[test]
    fn only_the_configured_version_form_is_answered() {
        let cfg = SimLensConfig { version_form: Some(VersionForm::Short), ..SimLensConfig::default() };
        let mut lens = SimLens::new(cfg, Duration::ZERO).unwrap();
        assert_eq!(lens.handle(MS, Request::FirmwareVersion(VersionForm::WithZero)), None);
        assert!(matches!(
            lens.handle(MS, Request::FirmwareVersion(VersionForm::Short)),
            Some(Reply::FirmwareVersion(_))
        ));
    }
}
