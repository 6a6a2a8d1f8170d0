//! One GigE Vision camera: connect (control privilege, heartbeat, GenICam XML), the SFNC
//! features by name, and streaming with its packet counts.
//!
//! The camera is an owned value with no borrow on the stream, so a node can keep it in a
//! struct: streaming is the same sequence as telegenic's `Acquisition` guard (open the GVSP
//! channel and subscribe first so the first frame is not lost, `TLParamsLocked = 1`,
//! `AcquisitionStart`; on stop `AcquisitionStop`, `TLParamsLocked = 0`, close the channel), kept
//! here as state instead of a guard borrowing the camera.

use crate::counters::FrameCounters;
use crate::error::{GigeError, Result};
use crate::features::{GainFeature, SfncFeatures};
use std::net::{IpAddr, Ipv4Addr};
use std::sync::Arc;
use std::time::Duration;
use telegenic::{
    FrameChannel, GenICamera, GenicamError, PacketSize, ResendPolicy, SocketOption, StreamChannel,
    StreamConfig, StreamStats,
};

pub use telegenic::{Frame, FrameStatus, PixelFormat};

/// How to reach and run a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct GigeConfig {
    /// the camera's IPv4 address (from discovery or config)
    pub address: Ipv4Addr,
    /// written to the camera's heartbeat-timeout register at connect; the control worker
    /// reads the privilege register every third of it, so the camera keeps us in control
    pub heartbeat_timeout_ms: u32,
    /// per-try GVCP acknowledge timeout
    pub gvcp_timeout_ms: u64,
    /// GVCP retries after the first try
    pub gvcp_retries: u8,
    /// receive buffer asked for the GVSP socket. On loopback a whole frame arrives in one
    /// burst, so the buffer must hold a frame; Linux caps it at `net.core.rmem_max` unless the
    /// process has CAP_NET_ADMIN
    pub stream_recv_buffer_bytes: usize,
    /// frame buffers in the pool (frames arriving while all are held are dropped and counted)
    pub frame_buffers: usize,
    /// GVSP packet size on the wire, bytes (IP + UDP included); `None` negotiates the largest
    /// the link carries
    pub packet_size_bytes: Option<u16>,
    /// ask the camera to resend missing packets
    pub resend: bool,
}

impl GigeConfig {
    /// Defaults for a camera at `address`: 3 s heartbeat, 200 ms × 3 tries, 8 MiB receive
    /// buffer, 8 frame buffers, packet size negotiated, resends on.
    pub fn new(address: Ipv4Addr) -> Self {
        Self {
            address,
            heartbeat_timeout_ms: 3000,
            gvcp_timeout_ms: 200,
            gvcp_retries: 2,
            stream_recv_buffer_bytes: 8 << 20,
            frame_buffers: 8,
            packet_size_bytes: None,
            resend: true,
        }
    }
}

/// Who the camera says it is (its DeviceControl strings; empty where it has none).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Identity {
    /// DeviceVendorName
    pub vendor: String,
    /// DeviceModelName
    pub model: String,
    /// DeviceSerialNumber, or DeviceID on GigE Vision 1.x cameras
    pub serial: String,
}

/// How the camera starts an exposure.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Trigger {
    /// free running at the camera's frame rate (`TriggerMode = Off`)
    FreeRun,
    /// one frame per [`GigeCamera::software_trigger`] (`TriggerSource = Software`)
    Software,
    /// one frame per edge on this line (`TriggerSource = Line1` …; §4: the projector's TRIG_OUT)
    Line(String),
}

struct Streaming {
    // dropping the channel closes it on the device (SCP := 0)
    channel: StreamChannel,
    frames: FrameChannel,
    payload_bytes: usize,
}

/// A connected GigE Vision camera.
pub struct GigeCamera {
    cfg: GigeConfig,
    cam: GenICamera,
    features: SfncFeatures,
    stream: Option<Streaming>,
    counters: FrameCounters,
}

impl std::fmt::Debug for GigeCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GigeCamera")
            .field("address", &self.cfg.address)
            .field("connected", &self.cam.is_connected())
            .field("streaming", &self.stream.is_some())
            .finish()
    }
}

impl GigeCamera {
    /// Connect: take the control privilege, start the heartbeat, fetch and parse the GenICam
    /// XML (zipped or plain, from the device's first URL), and resolve the SFNC features.
    pub fn connect(cfg: GigeConfig) -> Result<Self> {
        let mut tcfg = telegenic::gige::GigeConfig::new(IpAddr::V4(cfg.address));
        tcfg.heartbeat_timeout_ms = cfg.heartbeat_timeout_ms;
        tcfg.gvcp_timeout = Duration::from_millis(cfg.gvcp_timeout_ms);
        tcfg.retries = cfg.gvcp_retries;
        let mut cam = GenICamera::with_config(tcfg);
        let addr = IpAddr::V4(cfg.address);
        cam.connect().map_err(|error| GigeError::Camera { addr, error })?;
        let features = SfncFeatures::resolve(&cam);
        let this = Self { cfg, cam, features, stream: None, counters: FrameCounters::default() };
        this.require(this.features.image_format, "image format", "Width, Height, PixelFormat, PayloadSize")?;
        this.require(this.features.acquisition, "acquisition", "AcquisitionStart, AcquisitionStop")?;
        Ok(this)
    }

    /// Connect again after the link was lost (camera restarted, cable pulled). A stream that
    /// was running is not restarted: call [`start_stream`](Self::start_stream) again.
    pub fn reconnect(&mut self) -> Result<()> {
        self.stream = None;
        self.cam.disconnect(Duration::from_millis(200));
        let addr = self.addr();
        self.cam.connect().map_err(|error| GigeError::Camera { addr, error })?;
        self.features = SfncFeatures::resolve(&self.cam);
        Ok(())
    }

    /// Whether the control link is up (the heartbeat holds the privilege).
    pub fn is_connected(&self) -> bool {
        self.cam.is_connected()
    }

    /// The camera's address.
    pub fn addr(&self) -> IpAddr {
        IpAddr::V4(self.cfg.address)
    }

    /// The config it was opened with.
    pub fn config(&self) -> &GigeConfig {
        &self.cfg
    }

    /// The SFNC names resolved at connect.
    pub fn features(&self) -> &SfncFeatures {
        &self.features
    }

    /// The telegenic camera underneath, for features Coax does not wrap.
    pub fn genicam(&mut self) -> &mut GenICamera {
        &mut self.cam
    }

    fn err(&self, error: GenicamError) -> GigeError {
        GigeError::Camera { addr: self.addr(), error }
    }

    fn require(&self, present: bool, role: &'static str, names: &str) -> Result<()> {
        if present {
            Ok(())
        } else {
            Err(GigeError::MissingFeature { addr: self.addr(), role, names: names.into() })
        }
    }

    fn string_or_empty(&mut self, name: &str) -> String {
        if self.cam.has_feature(name) { self.cam.get_string(name).unwrap_or_default() } else { String::new() }
    }

    /// Vendor, model and serial as the camera reports them.
    pub fn identity(&mut self) -> Identity {
        let serial = match self.string_or_empty("DeviceSerialNumber") {
            s if s.is_empty() => self.string_or_empty("DeviceID"),
            s => s,
        };
        Identity {
            vendor: self.string_or_empty("DeviceVendorName"),
            model: self.string_or_empty("DeviceModelName"),
            serial,
        }
    }

    fn get_int(&mut self, name: &str) -> Result<i64> {
        self.cam.get_integer(name).map_err(|e| self.err(e))
    }

    fn to_u32(&self, name: &str, v: i64) -> Result<u32> {
        u32::try_from(v).map_err(|_| GigeError::Request {
            addr: self.addr(),
            message: format!("{name} reads {v}, not a size"),
        })
    }

    /// Image width, pixels.
    pub fn width_px(&mut self) -> Result<u32> {
        let v = self.get_int("Width")?;
        self.to_u32("Width", v)
    }

    /// Image height, pixels.
    pub fn height_px(&mut self) -> Result<u32> {
        let v = self.get_int("Height")?;
        self.to_u32("Height", v)
    }

    /// Bytes one frame's payload takes (`PayloadSize`).
    pub fn payload_size_bytes(&mut self) -> Result<usize> {
        let v = self.get_int("PayloadSize")?;
        usize::try_from(v)
            .map_err(|_| GigeError::Request { addr: self.addr(), message: format!("PayloadSize reads {v}") })
    }

    /// Set the image size (not while streaming: the camera locks it), range- and
    /// increment-checked against the camera's own limits; returns the size read back.
    pub fn set_size_px(&mut self, width_px: u32, height_px: u32) -> Result<(u32, u32)> {
        self.not_streaming("change the image size")?;
        for (name, v) in [("Width", width_px), ("Height", height_px)] {
            let (min, max) = self.cam.integer_bounds(name).map_err(|e| self.err(e))?;
            let inc = self.cam.integer_increment(name).unwrap_or(1).max(1);
            let v = i64::from(v);
            if v < min || v > max || (v - min) % inc != 0 {
                return Err(GigeError::Request {
                    addr: self.addr(),
                    message: format!("{name} {v} px is outside {min}..={max} px in steps of {inc}"),
                });
            }
            self.cam.set_integer(name, v).map_err(|e| self.err(e))?;
        }
        Ok((self.width_px()?, self.height_px()?))
    }

    /// The pixel format's GenICam entry name ("Mono8", "BayerRG8" …).
    pub fn pixel_format(&mut self) -> Result<String> {
        self.cam.get_enum("PixelFormat").map_err(|e| self.err(e))
    }

    /// The pixel formats the camera offers.
    pub fn pixel_formats(&mut self) -> Result<Vec<String>> {
        self.cam.enum_entries("PixelFormat").map_err(|e| self.err(e))
    }

    /// Set the pixel format by entry name (not while streaming); returns the name read back.
    pub fn set_pixel_format(&mut self, name: &str) -> Result<String> {
        self.not_streaming("change the pixel format")?;
        self.cam.set_enum("PixelFormat", name).map_err(|e| self.err(e))?;
        self.pixel_format()
    }

    fn exposure_name(&self) -> Result<String> {
        self.features.exposure.clone().ok_or_else(|| GigeError::MissingFeature {
            addr: self.addr(),
            role: "exposure time",
            names: crate::features::EXPOSURE_NAMES.join(", "),
        })
    }

    /// Exposure time, µs.
    pub fn exposure_us(&mut self) -> Result<f64> {
        let name = self.exposure_name()?;
        self.cam.get_float(&name).map_err(|e| self.err(e))
    }

    /// The exposure range the camera accepts, µs.
    pub fn exposure_range_us(&mut self) -> Result<(f64, f64)> {
        let name = self.exposure_name()?;
        self.cam.float_bounds(&name).map_err(|e| self.err(e))
    }

    /// Set the exposure time (refused outside the camera's range, with the range in the
    /// message); returns the value read back, µs (cameras round to their line time).
    pub fn set_exposure_us(&mut self, exposure_us: f64) -> Result<f64> {
        let name = self.exposure_name()?;
        let (min, max) = self.exposure_range_us()?;
        if !(min..=max).contains(&exposure_us) {
            return Err(GigeError::Request {
                addr: self.addr(),
                message: format!("exposure {exposure_us} µs is outside {min}..={max} µs ({name})"),
            });
        }
        self.cam.set_float(&name, exposure_us).map_err(|e| self.err(e))?;
        self.exposure_us()
    }

    /// Gain: dB for SFNC `Gain`, device units for `GainRaw` (which one: [`SfncFeatures::gain`]).
    pub fn gain(&mut self) -> Result<f64> {
        match self.features.gain.clone() {
            Some(GainFeature::Db(n)) => self.cam.get_float(&n).map_err(|e| self.err(e)),
            Some(GainFeature::Raw(n)) => self.get_int(&n).map(|v| v as f64),
            None => Err(self.no_gain()),
        }
    }

    /// Set the gain in the unit of [`gain`](Self::gain); returns the value read back.
    pub fn set_gain(&mut self, gain: f64) -> Result<f64> {
        match self.features.gain.clone() {
            Some(GainFeature::Db(n)) => self.cam.set_float(&n, gain).map_err(|e| self.err(e))?,
            Some(GainFeature::Raw(n)) => {
                if gain.fract() != 0.0 {
                    return Err(GigeError::Request {
                        addr: self.addr(),
                        message: format!("{n} takes integers, not {gain}"),
                    });
                }
                self.cam.set_integer(&n, gain as i64).map_err(|e| self.err(e))?
            }
            None => return Err(self.no_gain()),
        }
        self.gain()
    }

    fn no_gain(&self) -> GigeError {
        GigeError::MissingFeature {
            addr: self.addr(),
            role: "gain",
            names: crate::features::GAIN_NAMES.join(", "),
        }
    }

    /// Set how frames are triggered. With a selector, the FrameStart trigger is the one set
    /// (SFNC; the camera's other triggers are left as they are).
    pub fn set_trigger(&mut self, trigger: &Trigger) -> Result<()> {
        self.require(self.features.trigger, "trigger", "TriggerMode, TriggerSource")?;
        if self.features.trigger_selector {
            self.cam.set_enum("TriggerSelector", "FrameStart").map_err(|e| self.err(e))?;
        }
        let source = match trigger {
            Trigger::FreeRun => None,
            Trigger::Software => Some("Software"),
            Trigger::Line(line) => Some(line.as_str()),
        };
        match source {
            None => self.cam.set_enum("TriggerMode", "Off").map_err(|e| self.err(e)),
            Some(s) => {
                self.cam.set_enum("TriggerSource", s).map_err(|e| self.err(e))?;
                self.cam.set_enum("TriggerMode", "On").map_err(|e| self.err(e))
            }
        }
    }

    /// Fire one software trigger (`TriggerSoftware`).
    pub fn software_trigger(&mut self) -> Result<()> {
        self.require(self.features.trigger_software, "software trigger", "TriggerSoftware")?;
        self.cam.execute("TriggerSoftware").map_err(|e| self.err(e))
    }

    fn not_streaming(&self, what: &str) -> Result<()> {
        match self.stream {
            Some(_) => Err(GigeError::Request {
                addr: self.addr(),
                message: format!("cannot {what} while streaming"),
            }),
            None => Ok(()),
        }
    }

    /// Whether a stream is running.
    pub fn is_streaming(&self) -> bool {
        self.stream.is_some()
    }

    /// Open the GVSP channel (stream destination, packet size) and start acquisition.
    pub fn start_stream(&mut self) -> Result<()> {
        if self.stream.is_some() {
            return Ok(());
        }
        let payload_bytes = self.payload_size_bytes()?;
        let mut scfg = StreamConfig::new();
        scfg.payload_size = Some(payload_bytes);
        scfg.n_buffers = self.cfg.frame_buffers.max(1);
        scfg.packet_size = self.cfg.packet_size_bytes.map_or(PacketSize::Auto, PacketSize::Fixed);
        scfg.resend = if self.cfg.resend { ResendPolicy::Always } else { ResendPolicy::Never };
        scfg.stream_socket = vec![SocketOption::RecvBuffer(self.cfg.stream_recv_buffer_bytes)];
        let channel = self.cam.transport().open_stream(scfg).map_err(|e| self.err(e.into()))?;
        // subscribe before AcquisitionStart, so the first frame has somewhere to go
        let frames = channel.subscribe(self.cfg.frame_buffers.max(1));
        if let Err(e) = self.cam.set_integer("TLParamsLocked", 1) {
            // GigE Vision 1.x cameras may not have it; the SFNC makes it optional
            tracing::debug!("TLParamsLocked not set: {e}");
        }
        if let Err(e) = self.cam.execute("AcquisitionStart") {
            let _ = self.cam.set_integer("TLParamsLocked", 0);
            return Err(self.err(e));
        }
        self.stream = Some(Streaming { channel, frames, payload_bytes });
        self.counters = FrameCounters::default();
        Ok(())
    }

    /// The next complete or incomplete frame (check [`Frame::status`]), waiting up to `timeout`.
    pub fn next_frame(&mut self, timeout: Duration) -> Result<Arc<Frame>> {
        let Some(s) = &self.stream else {
            return Err(GigeError::Request { addr: self.addr(), message: "not streaming".into() });
        };
        let Some(f) = s.frames.wait_for(timeout) else {
            return Err(GigeError::FrameTimeout {
                addr: self.addr(),
                timeout_ms: u64::try_from(timeout.as_millis()).unwrap_or(u64::MAX),
            });
        };
        let complete = f.status == FrameStatus::Complete;
        self.counters.record(f.frame_id, complete, f.received_size, s.payload_bytes, s.channel.packet_size());
        Ok(f)
    }

    /// What the running (or last) stream lost, counted from the frames delivered so far.
    pub fn frame_counters(&self) -> FrameCounters {
        self.counters
    }

    /// Counters of the running stream (packets, missing packets, resends, incomplete frames).
    pub fn stream_stats(&self) -> Option<StreamStats> {
        self.stream.as_ref().map(|s| s.channel.stats())
    }

    /// The negotiated GVSP packet size of the running stream, bytes.
    pub fn packet_size_bytes(&self) -> Option<u16> {
        self.stream.as_ref().map(|s| s.channel.packet_size())
    }

    /// Stop acquisition and close the channel; returns the final stream counters.
    pub fn stop_stream(&mut self) -> Result<Option<StreamStats>> {
        let Some(s) = self.stream.take() else { return Ok(None) };
        let stats = s.channel.stats();
        let stop = self.cam.execute("AcquisitionStop");
        if let Err(e) = self.cam.set_integer("TLParamsLocked", 0) {
            tracing::debug!("TLParamsLocked not cleared: {e}");
        }
        drop(s);
        stop.map_err(|e| self.err(e))?;
        Ok(Some(stats))
    }

    /// Stop streaming and give the control privilege back, waiting up to `deadline`.
    pub fn close(mut self, deadline: Duration) -> Result<()> {
        let r = self.stop_stream().map(|_| ());
        self.cam.disconnect(deadline);
        r
    }
}

impl Drop for GigeCamera {
    fn drop(&mut self) {
        if self.stream.is_some()
            && let Err(e) = self.stop_stream()
        {
            tracing::warn!("AcquisitionStop on drop failed: {e}");
        }
    }
}
