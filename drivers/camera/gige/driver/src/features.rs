//! The SFNC features Coax needs, found by name in the device's own GenICam XML at connect —
//! never assumed. Where SFNC has renamed a feature, both names are tried (GigE Vision 1.x
//! cameras, and aravis's emulator, say `ExposureTimeAbs` and `GainRaw`; SFNC 2 says
//! `ExposureTime` and `Gain`).

use telegenic::{GenICamera, NodeKind};

/// Exposure time names, newest first. Both are Float nodes in microseconds by SFNC; a camera
/// that only has the integer `ExposureTimeRaw` (device ticks) is refused rather than guessed.
pub const EXPOSURE_NAMES: [&str; 2] = ["ExposureTime", "ExposureTimeAbs"];
/// Gain names, newest first: `Gain` (Float, dB by SFNC) or `GainRaw` (Integer, device units).
pub const GAIN_NAMES: [&str; 2] = ["Gain", "GainRaw"];

/// How the gain feature reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GainFeature {
    /// a Float node in dB (SFNC `Gain`)
    Db(String),
    /// an Integer node in device units (`GainRaw`)
    Raw(String),
}

/// The features of one camera Coax drives, by the names that camera uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SfncFeatures {
    /// Float exposure time, µs
    pub exposure: Option<String>,
    /// gain, if the camera has one
    pub gain: Option<GainFeature>,
    /// whether Width/Height/PixelFormat/PayloadSize exist (required to stream)
    pub image_format: bool,
    /// whether AcquisitionStart/AcquisitionStop exist (required to stream)
    pub acquisition: bool,
    /// whether TriggerMode and TriggerSource exist (TriggerSelector optional)
    pub trigger: bool,
    /// whether TriggerSelector exists
    pub trigger_selector: bool,
    /// whether TriggerSoftware exists
    pub trigger_software: bool,
}

impl SfncFeatures {
    /// Resolve the names on a connected camera.
    pub fn resolve(cam: &GenICamera) -> Self {
        let is = |name: &str, kind: NodeKind| cam.has_feature(name) && cam.node_kind(name).ok() == Some(kind);
        let exposure = EXPOSURE_NAMES.iter().find(|n| is(n, NodeKind::Float)).map(|n| (*n).to_string());
        let gain = if is(GAIN_NAMES[0], NodeKind::Float) {
            Some(GainFeature::Db(GAIN_NAMES[0].into()))
        } else if is(GAIN_NAMES[1], NodeKind::Integer) {
            Some(GainFeature::Raw(GAIN_NAMES[1].into()))
        } else {
            None
        };
        Self {
            exposure,
            gain,
            image_format: is("Width", NodeKind::Integer)
                && is("Height", NodeKind::Integer)
                && is("PixelFormat", NodeKind::Enumeration)
                && cam.has_feature("PayloadSize"),
            acquisition: is("AcquisitionStart", NodeKind::Command)
                && is("AcquisitionStop", NodeKind::Command),
            trigger: is("TriggerMode", NodeKind::Enumeration) && is("TriggerSource", NodeKind::Enumeration),
            trigger_selector: is("TriggerSelector", NodeKind::Enumeration),
            trigger_software: is("TriggerSoftware", NodeKind::Command),
        }
    }
}
