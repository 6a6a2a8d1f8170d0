//! The bag source against a bag written here: in order once, or looped from memory with fresh
//! stamps and sequence numbers.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use coax_bag::{BagWriter, WriterOptions};
use coax_camera::BagSource;
use coax_camera::bag_source::restamp;
use coax_msgs::coax_msgs::RawFrame;
use coax_msgs::std_msgs::Header;
use coax_msgs::{encode, topics};

fn frame(i: u64) -> RawFrame {
    let mut f = RawFrame {
        header: Header::new(1_700_000_000_000_000_000 + i * 5_000_000, "coax_optical_frame"),
        sequence: 100 + i,
        subrange: (i % 3) as u8,
        pattern_shift: i as u8,
        ..RawFrame::default()
    };
    f.image.width = 2;
    f.image.height = 2;
    f.image.encoding = "mono16".into();
    f.image.step = 4;
    f.image.data = vec![i as u8; 8];
    f
}

fn bag(n: u64) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frames.mcap");
    let mut w = BagWriter::create(&path, WriterOptions::default()).unwrap();
    let ch = w.add_typed::<RawFrame>(topics::CAMERA_RAW).unwrap();
    for i in 0..n {
        let f = frame(i);
        let t = f.header.stamp.as_nanos();
        w.write(ch, i as u32, t, t, &encode(&f)).unwrap();
    }
    w.finish().unwrap();
    (dir, path)
}

#[test]
fn plays_once_in_order_then_ends() {
    let (_dir, path) = bag(3);
    let mut s = BagSource::open(&path, false).unwrap();
    assert_eq!(s.raw_frame_count(), 3);
    for i in 0..3 {
        assert_eq!(s.next_frame().unwrap().unwrap(), frame(i));
    }
    assert!(s.next_frame().is_none());
}

#[test]
fn loops_from_memory_and_restamps() {
    let (_dir, path) = bag(3);
    let mut s = BagSource::open_looping(&path, false).unwrap();
    for i in 0..10u64 {
        let mut f = s.next_frame().expect("a looping source does not end").unwrap();
        assert_eq!(f, frame(i % 3), "pass {} frame {}", i / 3, i % 3);
        restamp(&mut f, 42_000_000_123, 7 + i);
        assert_eq!(
            (f.header.stamp.as_nanos(), f.image.header.stamp.as_nanos(), f.sequence),
            (42_000_000_123, 42_000_000_123, 7 + i)
        );
        assert_eq!(f.subrange, (i % 3) as u8, "what the frame shows is kept");
    }
}
