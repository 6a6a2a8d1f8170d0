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
        Self::open_with(path, recover, false)
    }

    /// As [`BagSource::open`]; with `looping`, the bag's RawFrames are loaded into memory once
    /// (at most [`MAX_LOOP_BYTES`]) and replayed from the start whenever the end is reached, a
    /// source that never ends (the live-rate benchmark: frames cost one copy, as from a camera's
    /// DMA buffer, and no disk or decode time). Give the frames fresh stamps with
    /// [`restamp`] as they are published.
    pub fn open_looping(path: &Path, recover: bool) -> Result<Self, CameraError> {
        Self::open_with(path, recover, true)
    }

    fn open_with(path: &Path, recover: bool, looping: bool) -> Result<Self, CameraError> {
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
            .spawn(move || {
                if looping {
                    loop_frames(&reader, &p, &tx);
                } else {
                    read_frames(&reader, &p, &tx);
                }
            })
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

/// The most a looping source loads into memory: a few cycles of 4.5 MB frames is what a
/// benchmark needs; a bigger bag is refused rather than swapping the machine.
pub const MAX_LOOP_BYTES: u64 = 2 << 30;

/// Give a replayed frame the stamp and sequence number of a fresh exposure: mid-exposure `now`,
/// the camera's counter `sequence`.
pub fn restamp(frame: &mut RawFrame, now_ns: u64, sequence: u64) {
    frame.header.stamp = coax_msgs::builtin_interfaces::Time::from_nanos(now_ns);
    frame.image.header.stamp = frame.header.stamp.clone();
    frame.sequence = sequence;
}

fn loop_frames(reader: &BagReader, path: &Path, tx: &SyncSender<Item>) {
    let (mut frames, mut bytes, mut failure) = (Vec::new(), 0u64, None);
    // the size is checked as the frames load, so an oversized bag is refused before it fills memory
    for_each_frame(reader, path, |item| match item {
        Ok(f) => {
            bytes += f.image.data.len() as u64;
            frames.push(f);
            bytes <= MAX_LOOP_BYTES
        }
        Err(e) => {
            failure = Some(e);
            false
        }
    });
    if bytes > MAX_LOOP_BYTES {
        failure = Some(CameraError::Request(format!(
            "{}: its RawFrames exceed {} MiB, too many to loop from memory; use a shorter bag",
            path.display(),
            MAX_LOOP_BYTES >> 20
        )));
    }
    if let Some(e) = failure {
        let _ = tx.send(Err(e));
        return;
    }
    loop {
        for f in &frames {
            if tx.send(Ok(f.clone())).is_err() {
                return;
            }
        }
    }
}

fn read_frames(reader: &BagReader, path: &Path, tx: &SyncSender<Item>) {
    for_each_frame(reader, path, |item| tx.send(item).is_ok());
}

/// Hand each RawFrame (or the error that ends the bag) to `take` until it returns false.
fn for_each_frame(reader: &BagReader, path: &Path, mut take: impl FnMut(Item) -> bool) {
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
                take(Err(CameraError::Bag { path: path.to_path_buf(), source }));
                return;
            }
        };
        if !take(item) {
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
