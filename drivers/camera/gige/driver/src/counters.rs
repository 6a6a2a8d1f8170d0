//! What the stream lost, counted from the frames themselves: frames whose block id was skipped,
//! frames that arrived with holes, and the packets those holes stand for.
//!
//! telegenic's own `StreamStats::missing_packets` counts every packet from a frame's first hole
//! to its end (one early hole in a 180-packet frame counts as up to 179), so it overstates
//! scattered loss; the counts here come from the bytes that did not arrive.

/// Bytes of IP (20) + UDP (8) + the standard GVSP header (8) in every GVSP packet: a packet of
/// `packet_size` bytes on the wire carries `packet_size - 36` payload bytes.
pub const GVSP_OVERHEAD_BYTES: u16 = 20 + 8 + 8;

/// Frames between block id `prev` and `next` that never arrived. GigE Vision 1.x block ids are
/// 16 bits and skip 0 when they wrap (65535 → 1); 64-bit (extended) ids do not wrap in
/// practice. `None`: `next` is not after `prev` (a duplicate or a frame out of order).
pub fn frames_skipped(prev: u64, next: u64) -> Option<u64> {
    if next > prev {
        return Some(next - prev - 1);
    }
    if prev <= 0xFFFF && next >= 1 && next < prev {
        // wrapped: prev+1 ..= 65535, then 1 .. next
        let skipped = (0xFFFF - prev) + (next - 1);
        // a "wrap" of more than half the id space is a late frame, not a wrap
        return (skipped < 0x8000).then_some(skipped);
    }
    None
}

/// Running counts of one stream.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameCounters {
    /// frames with every byte
    pub complete_frames: u64,
    /// frames delivered with holes (or timed out part-way)
    pub incomplete_frames: u64,
    /// block ids skipped between delivered frames
    pub missing_frames: u64,
    /// frames whose id was not after the previous one's
    pub out_of_order_frames: u64,
    /// payload bytes that did not arrive in incomplete frames
    pub missing_bytes: u64,
    /// packets those bytes stand for (a short last packet counts whole)
    pub missing_packets: u64,
    last_id: Option<u64>,
}

impl FrameCounters {
    /// Count one delivered frame: its block id, whether it is complete, and how many of the
    /// `expected_bytes` it holds, with packets of `packet_size` bytes on the wire.
    pub fn record(
        &mut self,
        frame_id: u64,
        complete: bool,
        received_bytes: usize,
        expected_bytes: usize,
        packet_size: u16,
    ) {
        match self.last_id.map(|prev| frames_skipped(prev, frame_id)) {
            // saturating: the counters run for a node's lifetime and must never panic
            Some(Some(n)) => self.missing_frames = self.missing_frames.saturating_add(n),
            Some(None) => self.out_of_order_frames = self.out_of_order_frames.saturating_add(1),
            None => {}
        }
        if self.last_id.is_none_or(|prev| frames_skipped(prev, frame_id).is_some()) {
            self.last_id = Some(frame_id);
        }
        if complete {
            self.complete_frames = self.complete_frames.saturating_add(1);
            return;
        }
        self.incomplete_frames = self.incomplete_frames.saturating_add(1);
        let missing = expected_bytes.saturating_sub(received_bytes) as u64;
        self.missing_bytes = self.missing_bytes.saturating_add(missing);
        let per_packet = u64::from(packet_size.saturating_sub(GVSP_OVERHEAD_BYTES).max(1));
        self.missing_packets = self.missing_packets.saturating_add(missing.div_ceil(per_packet));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consecutive_ids_skip_nothing() {
        assert_eq!(frames_skipped(65401, 65402), Some(0));
        assert_eq!(frames_skipped(1, 5), Some(3));
    }

    #[test]
    fn sixteen_bit_ids_wrap_past_zero() {
        assert_eq!(frames_skipped(65535, 1), Some(0));
        assert_eq!(frames_skipped(65534, 2), Some(2));
    }

    #[test]
    fn a_repeated_or_late_id_is_not_a_gap() {
        assert_eq!(frames_skipped(10, 10), None);
        assert_eq!(frames_skipped(10, 9), None);
        assert_eq!(frames_skipped(100_000, 5), None);
    }

    #[test]
    fn missing_bytes_become_packets() {
        let mut c = FrameCounters::default();
        // 1500-byte packets carry 1464 bytes; 3 packets of a 512×512 Mono8 frame lost
        c.record(7, false, 262_144 - 3 * 1464, 262_144, 1500);
        c.record(8, true, 262_144, 262_144, 1500);
        c.record(11, true, 262_144, 262_144, 1500);
        c.record(11, true, 262_144, 262_144, 1500);
        assert_eq!(
            (
                c.complete_frames,
                c.incomplete_frames,
                c.missing_bytes,
                c.missing_packets,
                c.missing_frames,
                c.out_of_order_frames
            ),
            (3, 1, 3 * 1464, 3, 2, 1)
        );
    }
}
