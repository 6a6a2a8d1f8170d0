//! The camera_grabber node's logic: which exposures give the RGB image, and the RGB, NIR and
//! camera-info products of a RawFrame. No zenoh and no clock of its own.
#![forbid(unsafe_code)]

pub mod color;

pub use color::ColorPicker;
