//! Decoding is total: truncated, oversized-length, trailing-byte and garbage payloads return a
//! typed error (never a panic), and a corrupt length prefix cannot make the decoder allocate more
//! than the payload can hold.
#![allow(clippy::unwrap_used)]

use coax_msgs::coax_msgs::{LensCommand, RawFrame, SubrangeSchedule};
use coax_msgs::diagnostic_msgs::DiagnosticArray;
use coax_msgs::sensor_msgs::{CameraInfo, Image, PointCloud2, PointField};
use coax_msgs::std_msgs::Header;
use coax_msgs::{CdrError, RosMessage, decode, encode};
use proptest::prelude::*;

fn cloud() -> PointCloud2 {
    PointCloud2 {
        header: Header::new(1_000_000_123, "coax_optical_frame"),
        height: 1,
        width: 2,
        fields: ["x", "y", "z", "rgb"]
            .iter()
            .enumerate()
            .map(|(i, n)| PointField {
                name: (*n).into(),
                offset: 4 * i as u32,
                datatype: PointField::FLOAT32,
                count: 1,
            })
            .collect(),
        is_bigendian: false,
        point_step: 16,
        row_step: 32,
        data: (0..32).collect(),
        is_dense: true,
    }
}

fn raw_frame() -> RawFrame {
    RawFrame {
        header: Header::new(5, "coax_optical_frame"),
        sequence: 9,
        subrange: 1,
        lens_power_dpt: 0.5,
        lens_settled: true,
        pattern_id: 3,
        pattern_shift: 1,
        exposure_us: 1000.0,
        mosaic: "RGBN".into(),
        bit_depth: 12,
        image: coax_msgs::image::mono16(
            Header::new(5, "coax_optical_frame"),
            4,
            2,
            &[1, 2, 3, 4, 5, 6, 7, 8],
        ),
    }
}

fn every_prefix_fails<M: RosMessage>(msg: &M) {
    let bytes = encode(msg);
    for cut in 0..bytes.len() {
        let err = decode::<M>(&bytes[..cut]).expect_err("a strict prefix must not decode");
        match err {
            CdrError::MissingHeader { .. }
            | CdrError::Truncated { .. }
            | CdrError::LengthTooLarge { .. }
            | CdrError::BadString { .. } => {}
            other => panic!("{}: prefix {cut}: unexpected error {other}", M::ROS_NAME),
        }
    }
    assert_eq!(&decode::<M>(&bytes).unwrap(), msg);
}

#[test]
fn truncated_payloads_are_errors() {
    every_prefix_fails(&cloud());
    every_prefix_fails(&raw_frame());
    every_prefix_fails(&CameraInfo { d: vec![1.0, 2.0], ..Default::default() });
    every_prefix_fails(&LensCommand { subrange: 2, power_dpt: 0.5, ..Default::default() });
    every_prefix_fails(&SubrangeSchedule {
        subranges: vec![1, 2],
        occupancy: vec![0.5],
        ..Default::default()
    });
}

#[test]
fn trailing_bytes_are_an_error() {
    let mut bytes = encode(&cloud());
    bytes.extend_from_slice(&[0xde, 0xad, 0xbe, 0xef, 0x01]);
    let err = decode::<PointCloud2>(&bytes).unwrap_err();
    assert!(matches!(err, CdrError::TrailingBytes { extra: 5, .. }), "{err}");
    assert!(err.to_string().contains("trailing"), "{err}");
}

#[test]
fn oversized_length_prefix_is_rejected_before_allocating() {
    // Image: header(8 stamp + 4 len + "cam\0") then height, width, encoding...; find the data
    // count (last u32 before the data) and claim 4 GiB.
    let img = Image {
        data: vec![1, 2, 3, 4],
        step: 4,
        width: 4,
        height: 1,
        encoding: "mono8".into(),
        ..Default::default()
    };
    let mut bytes = encode(&img);
    let count_at = bytes.len() - 4 - 4;
    assert_eq!(&bytes[count_at..count_at + 4], &4u32.to_le_bytes());
    bytes[count_at..count_at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let err = decode::<Image>(&bytes).unwrap_err();
    match err {
        CdrError::LengthTooLarge { count, offset, remaining, .. } => {
            assert_eq!(count, u64::from(u32::MAX));
            assert_eq!(offset, count_at);
            assert_eq!(remaining, 4);
        }
        other => panic!("unexpected {other}"),
    }
    // A sequence of structs: 1e9 PointFields claimed in a ~200-byte payload. The count sits after
    // the header (stamp 8, frame_id 4 + 19 → padded to 32) and height/width: payload offset 40.
    let mut bytes = encode(&cloud());
    let count_at = 4 + 40;
    assert_eq!(&bytes[count_at..count_at + 4], &4u32.to_le_bytes());
    bytes[count_at..count_at + 4].copy_from_slice(&1_000_000_000u32.to_le_bytes());
    let err = decode::<PointCloud2>(&bytes).unwrap_err();
    assert!(matches!(err, CdrError::LengthTooLarge { count: 1_000_000_000, offset: 44, .. }), "{err}");
}

#[test]
fn wrong_encapsulation_and_bad_values() {
    let mut bytes = encode(&cloud());
    bytes[1] = 0x00; // CDR big endian
    assert!(matches!(decode::<PointCloud2>(&bytes), Err(CdrError::UnsupportedEncapsulation { .. })));
    assert!(matches!(decode::<PointCloud2>(&[0, 1]), Err(CdrError::MissingHeader { len: 2 })));
    // is_dense (the last byte) = 7 is not a bool
    let mut bytes = encode(&cloud());
    let last = bytes.len() - 1;
    bytes[last] = 7;
    assert!(matches!(decode::<PointCloud2>(&bytes), Err(CdrError::InvalidBool { value: 7, .. })));
    // a string without its NUL
    let mut bytes = encode(&Header::new(0, "ab"));
    let n = bytes.len();
    bytes[n - 1] = b'c';
    assert!(matches!(decode::<Header>(&bytes), Err(CdrError::BadString { .. })));
    // invalid UTF-8 in a string
    let mut bytes = encode(&Header::new(0, "ab"));
    bytes[n - 3] = 0xff;
    assert!(matches!(decode::<Header>(&bytes), Err(CdrError::InvalidUtf8 { .. })));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Random bytes after a valid header never panic any decoder.
    #[test]
    fn garbage_never_panics(body in proptest::collection::vec(any::<u8>(), 0..400)) {
        let mut bytes = vec![0, 1, 0, 0];
        bytes.extend_from_slice(&body);
        let _ = decode::<PointCloud2>(&bytes);
        let _ = decode::<RawFrame>(&bytes);
        let _ = decode::<CameraInfo>(&bytes);
        let _ = decode::<DiagnosticArray>(&bytes);
        let _ = decode::<SubrangeSchedule>(&bytes);
    }

    /// Flipping any byte of a valid message gives a value or an error, never a panic.
    #[test]
    fn mutated_messages_never_panic(pos in 0usize..200, value in any::<u8>()) {
        let mut bytes = encode(&cloud());
        let pos = pos % bytes.len();
        bytes[pos] = value;
        let _ = decode::<PointCloud2>(&bytes);
    }

    /// Encode → decode is the identity for arbitrary field values.
    #[test]
    fn round_trip(frame in "[a-z_]{0,17}", sec in any::<i32>(), nsec in any::<u32>(),
                  data in proptest::collection::vec(any::<u8>(), 0..64), d in proptest::collection::vec(-1e3f64..1e3, 0..6),
                  power in -5.0f64..5.0, sub in any::<u8>()) {
        let h = coax_msgs::std_msgs::Header { stamp: coax_msgs::builtin_interfaces::Time { sec, nanosec: nsec }, frame_id: frame };
        let img = Image { header: h.clone(), height: 1, width: data.len() as u32, encoding: "mono8".into(), is_bigendian: 0, step: data.len() as u32, data };
        prop_assert_eq!(decode::<Image>(&encode(&img)).unwrap(), img);
        let ci = CameraInfo { header: h.clone(), d, ..Default::default() };
        prop_assert_eq!(decode::<CameraInfo>(&encode(&ci)).unwrap(), ci);
        let cmd = LensCommand { header: h, action: sub % 4, subrange: sub, power_dpt: power };
        prop_assert_eq!(decode::<LensCommand>(&encode(&cmd)).unwrap(), cmd);
    }
}
