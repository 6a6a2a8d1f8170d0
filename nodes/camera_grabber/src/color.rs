//! Which exposures give the RGB image, and its conversion. RGB comes from the projector-dark
//! frame of each cycle, where no NIR pattern leaks into the colour channels; a sequence without
//! dark frames gives it from the first frame of each sub-range visit instead. One image per
//! visit at most: RGB at the raw-frame rate would be 280 MB/s that nobody needs.

use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::mosaic::{ColorScale, MosaicError, RawMosaic};
use coax_msgs::sensor_msgs::Image;

/// Picks the frames the RGB image is made from.
#[derive(Debug, Clone, Default)]
pub struct ColorPicker {
    seen_dark: bool,
    last_subrange: Option<u8>,
}

impl ColorPicker {
    /// Whether `frame` gives the RGB image.
    pub fn picks(&mut self, frame: &RawFrame) -> bool {
        let new_visit = self.last_subrange != Some(frame.subrange);
        self.last_subrange = Some(frame.subrange);
        if frame.pattern_id == RawFrame::PATTERN_DARK {
            self.seen_dark = true;
            return true;
        }
        !self.seen_dark && new_visit
    }

    /// The RGB image of `frame` when it is picked (its header is the frame's).
    pub fn color_image(
        &mut self,
        frame: &RawFrame,
        scale: &ColorScale,
    ) -> Result<Option<Image>, MosaicError> {
        if !self.picks(frame) {
            return Ok(None);
        }
        Ok(Some(RawMosaic::from_raw_frame(frame)?.color_image(frame.header.clone(), scale)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(subrange: u8, pattern_id: u16) -> RawFrame {
        RawFrame { subrange, pattern_id, ..RawFrame::default() }
    }

    #[test]
    fn dark_frames_give_rgb_and_without_them_each_visit_does_once() {
        let mut p = ColorPicker::default();
        let picks: Vec<bool> =
            [(0, 0), (0, 0), (1, 0), (1, 0), (0, 0)].iter().map(|&(s, id)| p.picks(&frame(s, id))).collect();
        assert_eq!(picks, [true, false, true, false, true], "no dark frames: first frame of each visit");
        let d = RawFrame::PATTERN_DARK;
        let picks: Vec<bool> =
            [(1, d), (1, 0), (2, 0), (2, d), (0, 0)].iter().map(|&(s, id)| p.picks(&frame(s, id))).collect();
        assert_eq!(picks, [true, false, false, true, false], "once dark frames come, only they");
    }
}
