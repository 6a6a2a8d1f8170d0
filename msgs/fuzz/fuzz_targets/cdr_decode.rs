//! CDR decoding of every message type on arbitrary bytes (the first byte picks the type): no
//! panic, and whatever decodes re-encodes to bytes that decode and re-encode to the same bytes.
#![no_main]

use coax_msgs::coax_msgs::{
    CalibrationTarget, LensCommand, LensState, PatternState, RawFrame, SubrangeDepth, SubrangeSchedule,
};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::sensor_msgs::{CameraInfo, CompressedImage, Image, PointCloud2};
use coax_msgs::std_msgs::Header;
use coax_msgs::tf2_msgs::TFMessage;
use coax_msgs::{RosMessage, decode, encode};
use libfuzzer_sys::fuzz_target;

fn check<M: RosMessage>(bytes: &[u8]) {
    let Ok(m) = decode::<M>(bytes) else { return };
    let once = encode(&m);
    let again = decode::<M>(&once).unwrap_or_else(|e| panic!("{}: re-encoded bytes do not decode: {e}", M::ROS_NAME));
    assert_eq!(encode(&again), once, "{}: encode ∘ decode is not stable", M::ROS_NAME);
}

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else { return };
    match which % 16 {
        0 => check::<Header>(bytes),
        1 => check::<Image>(bytes),
        2 => check::<PointCloud2>(bytes),
        3 => check::<CameraInfo>(bytes),
        4 => check::<CompressedImage>(bytes),
        5 => check::<DiagnosticArray>(bytes),
        6 => check::<TFMessage>(bytes),
        7 => check::<RawFrame>(bytes),
        8 => check::<CalibrationTarget>(bytes),
        9 => check::<LensState>(bytes),
        10 => check::<LensCommand>(bytes),
        11 => check::<PatternState>(bytes),
        12 => check::<SubrangeDepth>(bytes),
        13 => check::<SubrangeSchedule>(bytes),
        _ => {
            // any type: the decoders must also refuse each other's payloads cleanly
            check::<RawFrame>(bytes);
            check::<SubrangeDepth>(bytes);
            check::<DiagnosticArray>(bytes);
        }
    }
});
