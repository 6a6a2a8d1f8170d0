//! Streaming: frames of the size and pixel format set, consecutive frame ids, and the packet
//! counters — first on a clean loopback, then with the emulator dropping GVSP packets.

use super::common::{Emulator, connect, emulator_lock};
use coax_gige::{FrameCounters, FrameStatus, GigeCamera, PixelFormat, StreamStats, frames_skipped};
use std::time::Duration;

const FRAMES: usize = 12;

/// Take `FRAMES` frames; returns the complete ones' ids and the final counters.
fn grab(
    cam: &mut GigeCamera,
    width: u32,
    height: u32,
    format: PixelFormat,
    bytes_per_px: usize,
) -> anyhow::Result<(Vec<u64>, usize, StreamStats, FrameCounters)> {
    cam.start_stream()?;
    println!("packet size {:?} bytes", cam.packet_size_bytes());
    let (mut ids, mut incomplete) = (Vec::new(), 0);
    for _ in 0..FRAMES {
        let f = cam.next_frame(Duration::from_secs(3))?;
        if f.status != FrameStatus::Complete {
            incomplete += 1;
            println!(
                "frame {} {:?} ({} of {} bytes)",
                f.frame_id,
                f.status,
                f.received_size,
                width as usize * height as usize * bytes_per_px
            );
            continue;
        }
        assert_eq!((f.width, f.height), (width, height));
        assert_eq!(f.pixel_format, format);
        assert_eq!(f.data().len(), width as usize * height as usize * bytes_per_px);
        ids.push(f.frame_id);
    }
    let counters = cam.frame_counters();
    let stats = cam.stop_stream()?.expect("was streaming");
    Ok((ids, incomplete, stats, counters))
}

fn report(what: &str, ids: &[u64], incomplete: usize, s: &StreamStats, c: &FrameCounters) {
    println!("{what}: counted from the frames: {c:?}");
    println!(
        "{what}: {} complete frames (ids {:?}), {incomplete} incomplete; packets {}, packets after a first hole {}, \
         resend requests {}, resent packets {}, failed frames {}, timed-out frames {}, missing frames {}, socket drops {}",
        ids.len(),
        ids,
        s.packets,
        s.missing_packets,
        s.resend_requests,
        s.resent_packets,
        s.failed_frames,
        s.timed_out_frames,
        s.missing_frames,
        s.socket_drops
    );
}

#[test]
fn streams_frames_of_the_size_and_format_set() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    let _emu = Emulator::start()?;
    let mut cam = connect()?;
    cam.set_size_px(320, 240)?;
    cam.set_pixel_format("Mono8")?;
    let (ids, incomplete, stats, counters) = grab(&mut cam, 320, 240, PixelFormat::MONO8, 1)?;
    report("Mono8 320×240", &ids, incomplete, &stats, &counters);
    assert!(ids.len() >= 10, "{} complete frames of {FRAMES}", ids.len());
    // block ids count up (16-bit, wrapping past 0); a gap is a frame the camera sent and we lost
    let gaps: Vec<_> = ids.windows(2).map(|w| frames_skipped(w[0], w[1])).collect();
    assert!(gaps.iter().all(Option::is_some), "ids out of order: {ids:?}");
    println!("frame-id gaps: {gaps:?}");
    assert_eq!(counters.complete_frames as usize, ids.len());

    // a second format on the same connection: 16-bit pixels, another size
    cam.set_size_px(256, 128)?;
    cam.set_pixel_format("Mono16")?;
    let (ids, incomplete, stats, counters) = grab(&mut cam, 256, 128, PixelFormat::MONO16, 2)?;
    report("Mono16 256×128", &ids, incomplete, &stats, &counters);
    assert!(ids.len() >= 10, "{} complete frames of {FRAMES}", ids.len());
    cam.close(Duration::from_millis(500))?;
    Ok(())
}

#[test]
fn lost_packets_are_counted_and_flagged() -> anyhow::Result<()> {
    let _turn = emulator_lock();
    // the emulator drops 20 of every 1000 GVSP packets
    let _emu = Emulator::start_with(&["-r", "20"])?;
    let mut cam = connect()?;
    cam.set_size_px(512, 512)?;
    cam.set_pixel_format("Mono8")?;
    let (ids, incomplete, stats, counters) = grab(&mut cam, 512, 512, PixelFormat::MONO8, 1)?;
    report("Mono8 512×512, 2 % GVSP loss", &ids, incomplete, &stats, &counters);
    // The loss is random: its counters are reported, not asserted; frames must still arrive,
    // either complete after resends or flagged incomplete — never passed off as complete.
    assert_eq!(ids.len() + incomplete, FRAMES);
    assert_eq!(counters.incomplete_frames as usize, incomplete);
    assert!(incomplete == 0 || counters.missing_packets > 0, "{counters:?}");
    // The emulator's GVCP capability register (0x0934) is 0: it does not offer packet resend,
    // so the driver must not ask for it.
    assert_eq!(stats.resend_requests, 0);
    cam.close(Duration::from_millis(500))?;
    Ok(())
}
