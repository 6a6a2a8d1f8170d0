//! The contract-v1 bag writer (DESIGN.md §5): RawFrames on `/coax/camera/raw`, optionally the
//! rgb8 image and camera info of each frame, and CalibrationTarget markers, with log time =
//! publish time = header stamp so the bag replays in sensor time. `coax sim capture` and
//! `coax sim calibration` record through it.
//!
//! Uncompressed: zstd is far slower than the camera for 4.5 MB frames.

use crate::frames::{calibration_target, sim_color_scale};
use crate::{CameraError, Intrinsics};
use coax_bag::{BagWriter, ChannelId, Compression, WriterOptions};
use coax_msgs::coax_msgs::{CalibrationTarget, RawFrame};
use coax_msgs::mosaic::RawMosaic;
use coax_msgs::sensor_msgs::{CameraInfo, Image};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics::{CALIBRATION_TARGET, CAMERA_COLOR, CAMERA_INFO, CAMERA_RAW, FRAME_OPTICAL};
use coax_msgs::{encode, encode_with_capacity};
use coax_sim::SensorConfig;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// A contract-v1 bag under construction.
pub struct ContractBagWriter {
    writer: BagWriter<BufWriter<File>>,
    path: PathBuf,
    raw: ChannelId,
    /// (color image, camera info), when recording them
    images: Option<(ChannelId, ChannelId)>,
    target: Option<ChannelId>,
    raw_frames: u64,
    messages: u32,
    first_ns: Option<u64>,
    last_ns: u64,
}

impl std::fmt::Debug for ContractBagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ContractBagWriter").field("path", &self.path).finish_non_exhaustive()
    }
}

/// What a finished bag holds.
#[derive(Debug, Clone, PartialEq)]
pub struct BagSummary {
    /// the bag
    pub path: PathBuf,
    /// RawFrames written
    pub raw_frames: u64,
    /// messages written
    pub messages: u32,
    /// file size
    pub bytes: u64,
    /// last minus first stamp, seconds
    pub duration_s: f64,
}

impl ContractBagWriter {
    /// Create `path` with the RawFrame channel, plus the colour image and camera info channels
    /// (`images`) and the calibration-target channel (`targets`).
    pub fn create(path: &Path, images: bool, targets: bool) -> Result<Self, CameraError> {
        let bag = |source| CameraError::Bag { path: path.to_path_buf(), source };
        let opts = WriterOptions { compression: Compression::None, ..WriterOptions::default() };
        let mut writer = BagWriter::create(path, opts).map_err(bag)?;
        let target = if targets {
            Some(writer.add_typed::<CalibrationTarget>(CALIBRATION_TARGET).map_err(bag)?)
        } else {
            None
        };
        let raw = writer.add_typed::<RawFrame>(CAMERA_RAW).map_err(bag)?;
        let images = if images {
            Some((
                writer.add_typed::<Image>(CAMERA_COLOR).map_err(bag)?,
                writer.add_typed::<CameraInfo>(CAMERA_INFO).map_err(bag)?,
            ))
        } else {
            None
        };
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            raw,
            images,
            target,
            raw_frames: 0,
            messages: 0,
            first_ns: None,
            last_ns: 0,
        })
    }

    fn put(
        &mut self,
        ch: ChannelId,
        sequence: u32,
        stamp_ns: u64,
        payload: &[u8],
    ) -> Result<(), CameraError> {
        self.writer
            .write(ch, sequence, stamp_ns, stamp_ns, payload)
            .map_err(|source| CameraError::Bag { path: self.path.clone(), source })?;
        self.messages += 1;
        self.first_ns.get_or_insert(stamp_ns);
        self.last_ns = stamp_ns;
        Ok(())
    }

    /// Write one RawFrame (and, when the bag records images, its colour image under the
    /// simulated camera's colour scale and the camera info of `intrinsics`).
    pub fn write_frame(
        &mut self,
        msg: &RawFrame,
        cfg: &SensorConfig,
        intrinsics: &Intrinsics,
    ) -> Result<(), CameraError> {
        let stamp = msg.header.stamp.as_nanos();
        // MCAP sequences are u32; the RawFrame carries the full u64 counter.
        let seq = msg.sequence as u32;
        let payload = encode_with_capacity(msg, msg.image.data.len() + 512);
        self.put(self.raw, seq, stamp, &payload)?;
        if let Some((color, info)) = self.images {
            let header = Header::new(stamp, FRAME_OPTICAL);
            let scale = sim_color_scale(cfg, f64::from(msg.exposure_us));
            let img = RawMosaic::from_raw_frame(msg)?.color_image(header.clone(), &scale);
            self.put(color, seq, stamp, &encode_with_capacity(&img, img.data.len() + 256))?;
            self.put(info, seq, stamp, &encode(&intrinsics.camera_info(header)))?;
        }
        self.raw_frames += 1;
        Ok(())
    }

    /// Write a CalibrationTarget marker (the bag must have been created with `targets`).
    pub fn write_target(
        &mut self,
        index: u32,
        distance_m: f64,
        reflectance: f32,
        stamp_ns: u64,
    ) -> Result<(), CameraError> {
        let ch = self
            .target
            .ok_or_else(|| CameraError::Request("this bag has no calibration-target channel".into()))?;
        let msg = calibration_target(distance_m, reflectance, stamp_ns);
        self.put(ch, index, stamp_ns, &encode(&msg))
    }

    /// Finish the file (summary section, footer).
    pub fn finish(self) -> Result<BagSummary, CameraError> {
        let duration_s = self.first_ns.map_or(0.0, |f| (self.last_ns - f) as f64 * 1e-9);
        let path = self.path;
        self.writer.finish().map_err(|source| CameraError::Bag { path: path.clone(), source })?;
        let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        Ok(BagSummary { path, raw_frames: self.raw_frames, messages: self.messages, bytes, duration_s })
    }
}
