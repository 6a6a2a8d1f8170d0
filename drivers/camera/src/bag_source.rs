//! The bag source: RawFrames from an MCAP file (capture contract v1), in recorded order. A
//! reader thread decodes ahead into a short queue, so a 4.5 MB frame is read while the previous
//! one is being estimated, and memory stays bounded whatever the bag's size.

use crate::{Camera, CameraError, Exposure, Intrinsics};
use coax_bag::{BagReader, MessageFilter, OpenMode, ReadOptions};
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::topics;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// What the reader thread sends.
type Item = Result<RawFrame, CameraError>;

/// RawFrames from a bag.
#[derive(Debug)]
pub struct BagSource {
    path: PathBuf,
    rx: Receiver<Item>,
    raw_frames: u64,
    intrinsics: Option<Intrinsics>,
}

impl BagSource {
    /// Open `path` (with `recover`, a bag without a summary, e.g. from a killed recording, is
    /// read as far as its complete chunks go). Fails when the bag holds no RawFrames.
    pub fn open(path: &Path, recover: bool) -> Result<Self, CameraError> {
        let opts = ReadOptions {
            mode: if recover { OpenMode::Recover } else { OpenMode::Auto },
            ..ReadOptions::default()
        };
        let bag_err = |source| CameraError::Bag { path: path.to_path_buf(), source };
        let reader = BagReader::open_with(path, &opts).map_err(bag_err)?;
        let raw_frames = reader
            .info()
            .topics
            .iter()
            .filter(|t| t.topic == topics::CAMERA_RAW)
            .map(|t| t.message_count)
            .sum();
        if raw_frames == 0 {
            return Err(CameraError::Request(format!(
                "{} holds no {} messages",
                path.display(),
                topics::CAMERA_RAW
            )));
        }
        let (tx, rx) = sync_channel(2);
        let p = path.to_path_buf();
        std::thread::Builder::new()
            .name("bag-source".into())
            .spawn(move || read_frames(&reader, &p, &tx))
            .map_err(|e| CameraError::Request(format!("cannot start the bag reader thread: {e}")))?;
        Ok(Self { path: path.to_path_buf(), rx, raw_frames, intrinsics: None })
    }

    /// RawFrames the bag's index announces.
    pub fn raw_frame_count(&self) -> u64 {
        self.raw_frames
    }

    /// Use these intrinsics for CameraInfo (a bag's frames do not carry them; the calibration
    /// does).
    pub fn with_intrinsics(mut self, intrinsics: Intrinsics) -> Self {
        self.intrinsics = Some(intrinsics);
        self
    }

    /// The next recorded frame, `None` at the end. A damaged record ends the source with its
    /// error; an undecodable frame is an error for that frame only.
    pub fn next_frame(&mut self) -> Option<Result<RawFrame, CameraError>> {
        self.rx.recv().ok()
    }
}

fn read_frames(reader: &BagReader, path: &Path, tx: &SyncSender<Item>) {
    let filter = MessageFilter { topics: vec![topics::CAMERA_RAW.to_owned()], ..MessageFilter::default() };
    for m in reader.messages(&filter) {
        let item = match m {
            Ok(m) => coax_msgs::decode::<RawFrame>(&m.data).map_err(|source| CameraError::Decode {
                path: path.to_path_buf(),
                topic: m.channel.topic.clone(),
                log_time_ns: m.log_time_ns,
                source,
            }),
            Err(source) => {
                // a damaged record: report it and stop (what follows cannot be trusted to be in order)
                let _ = tx.send(Err(CameraError::Bag { path: path.to_path_buf(), source }));
                return;
            }
        };
        if tx.send(item).is_err() {
            return; // the source was dropped
        }
    }
}

impl Camera for BagSource {
    /// The exposure request is ignored: a bag replays what was recorded.
    fn capture(&mut self, _exposure: &Exposure) -> Result<Option<RawFrame>, CameraError> {
        self.next_frame().transpose()
    }

    fn intrinsics(&self) -> Option<Intrinsics> {
        self.intrinsics
    }

    fn hardware_id(&self) -> String {
        format!("bag:{}", self.path.display())
    }
}
