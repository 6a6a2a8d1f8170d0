//! The output bag of `coax depth` and `coax run`: per merged cycle the depth, σ, cloud, RGB and
//! camera-info messages the merger and grabber already built, written as they are (encoded
//! once, never rebuilt), plus `/tf_static` once.

use crate::pipeline::CycleOutput;
use anyhow::{Context, Result};
use coax_bag::{BagWriter, ChannelId, Compression, WriterOptions};
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2};
use coax_msgs::std_msgs::Header;
use coax_msgs::topics;
use coax_subrange_merger::PinholeModel;
use std::path::{Path, PathBuf};

/// Channels of the output bag.
struct Channels {
    depth: ChannelId,
    sigma: ChannelId,
    points: ChannelId,
    color: ChannelId,
    info: ChannelId,
}

/// A bag of merged products.
pub struct OutputBag {
    writer: BagWriter<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    ch: Channels,
    seq: u32,
}

impl OutputBag {
    /// Create `path` with the product channels.
    pub fn create(path: &Path) -> Result<Self> {
        // Depth and clouds are float data that zstd barely shrinks; level 1 keeps up.
        let opts = WriterOptions {
            compression: Compression::Zstd { level: 1, threads: 0 },
            ..WriterOptions::default()
        };
        let cannot = || format!("cannot create {}", path.display());
        let mut writer = BagWriter::create(path, opts).with_context(cannot)?;
        let ch = Channels {
            depth: writer.add_typed::<Image>(topics::DEPTH_IMAGE).with_context(cannot)?,
            sigma: writer.add_typed::<Image>(topics::DEPTH_SIGMA).with_context(cannot)?,
            points: writer.add_typed::<PointCloud2>(topics::POINTS).with_context(cannot)?,
            color: writer.add_typed::<Image>(topics::CAMERA_COLOR).with_context(cannot)?,
            info: writer.add_typed::<CameraInfo>(topics::CAMERA_INFO).with_context(cannot)?,
        };
        Ok(Self { writer, path: path.to_path_buf(), ch, seq: 0 })
    }

    /// Write the products of one merged cycle (those that were built) and its camera info.
    pub fn write_cycle(&mut self, c: &CycleOutput, model: &PinholeModel) -> Result<()> {
        self.seq += 1;
        let t = c.merged.stamp_ns();
        let m = &c.merged;
        let info =
            model.camera_info(Header::new(t, topics::FRAME_OPTICAL), c.width() as u32, c.height() as u32);
        let payloads = [
            (self.ch.depth, m.depth.as_ref().map(coax_msgs::encode)),
            (self.ch.sigma, m.sigma.as_ref().map(coax_msgs::encode)),
            (self.ch.points, m.points.as_ref().map(coax_msgs::encode)),
            (self.ch.color, c.merged.color.as_ref().map(coax_msgs::encode)),
            (self.ch.info, Some(coax_msgs::encode(&info))),
        ];
        for (ch, p) in payloads {
            if let Some(p) = p {
                self.writer
                    .write(ch, self.seq, t, t, &p)
                    .with_context(|| format!("cannot write to {}", self.path.display()))?;
            }
        }
        Ok(())
    }

    /// Finish the file (summary and index) and sync it to disk.
    pub fn finish(self) -> Result<()> {
        let w = self.writer.finish().with_context(|| format!("cannot finish {}", self.path.display()))?;
        w.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        Ok(())
    }
}
