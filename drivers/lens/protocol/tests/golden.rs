//! Golden vectors: the frames of hardware.md §1.9, computed with CRC-16/ARC and (where marked ✔
//! there) matching frames hard-coded in working open-source drivers. A failing vector means the
//! encoding changed, which is a protocol bug, not a reason to update the vector.
#![allow(clippy::unwrap_used)]

use coax_lens_protocol::{
    CurrentLimit, CurrentScale, FirmwareVersion, FocalPowerEncoding, OperatingMode, RangeReport, Reply,
    Request, Status, VersionForm, crc16, encoding, parse_replies, parse_requests,
};

/// (request, full frame) from hardware.md §1.9.
#[rustfmt::skip]
fn section_1_9_requests() -> Vec<(Request, &'static [u8])> {
    let t = |c: f64| encoding::raw_from_celsius(c).unwrap();
    vec![
        // ✔ Micro-Manager
        (Request::GetCurrent, &[0x41, 0x72, 0x00, 0x00, 0xB4, 0x27]),
        // ✔ luckygg SetModeCurrent / SetModeFocalPower
        (Request::SetMode(OperatingMode::Current), &[0x4D, 0x77, 0x44, 0x41, 0x54, 0x46]),
        (Request::SetMode(OperatingMode::FocalPower), &[0x4D, 0x77, 0x43, 0x41, 0x56, 0x76]),
        // ✔ luckygg SendTemperatureLimit: 35 °C / 20 °C
        (Request::SetTemperatureLimits { max: t(35.0), min: t(20.0) },
            &[0x50, 0x77, 0x54, 0x41, 0x02, 0x30, 0x01, 0x40, 0x32, 0x37]),
        (Request::LensTemperature, &[0x54, 0x43, 0x41, 0xB0, 0xD0]),
        (Request::GetMode, &[0x4D, 0x4D, 0x41, 0x65, 0x77]),
        (Request::FirmwareType, &[0x48, 0x00, 0x36]),
        (Request::SerialNumber, &[0x58, 0x01, 0xFA]),
        (Request::MaxCurrent, &[0x43, 0x72, 0x4D, 0x41, 0x00, 0x00, 0x71, 0x80]),
        (Request::GetFocalPower, &[0x50, 0x72, 0x44, 0x41, 0x00, 0x00, 0x00, 0x00, 0x64, 0x70]),
        // Aw ±100 mA with x = ±1398 at 292.84 mA (the table's x, truncated from 1398.7)
        (Request::SetCurrent(1398), &[0x41, 0x77, 0x05, 0x76, 0x26, 0x90]),
        (Request::SetCurrent(-1398), &[0x41, 0x77, 0xFA, 0x8A, 0x67, 0x21]),
        // +1.5 dpt on type F (raw 300)
        (Request::SetFocalPower(300), &[0x50, 0x77, 0x44, 0x41, 0x01, 0x2C, 0x00, 0x00, 0xF1, 0x45]),
        (Request::SetTemperatureLimits { max: t(40.0), min: t(20.0) },
            &[0x50, 0x77, 0x54, 0x41, 0x02, 0x80, 0x01, 0x40, 0x33, 0xD0]),
    ]
}

#[test]
fn section_1_9_frames_encode_exactly() {
    for (request, frame) in section_1_9_requests() {
        assert_eq!(&request.encode()[..], frame, "{request:?}");
    }
}

#[test]
fn section_1_9_frames_parse_back_on_the_device_side() {
    for (request, frame) in section_1_9_requests() {
        assert_eq!(parse_requests(frame), vec![Ok(request)], "{frame:02X?}");
    }
}

#[test]
fn section_1_9_frames_have_zero_crc_residue() {
    for (_, frame) in section_1_9_requests() {
        assert_eq!(crc16(frame), 0, "{frame:02X?}");
    }
    // ✔ luckygg GetTemperature, the old firmware's `TA`: no request of ours, but its CRC is.
    assert_eq!(crc16(&[0x54, 0x41, 0xFE, 0xF0]), 0);
    assert_eq!(coax_lens_protocol::crc16_bytes(b"TA"), [0xFE, 0xF0]);
}

#[test]
fn crc_check_value() {
    assert_eq!(crc16(b"123456789"), 0xBB3D);
}

#[test]
fn physical_values_give_the_section_1_9_raw_fields() {
    assert_eq!(FocalPowerEncoding::Plain.raw_from_dpt(1.5).unwrap(), 300);
    assert_eq!(encoding::raw_from_celsius(35.0).unwrap(), 0x0230);
    assert_eq!(encoding::raw_from_celsius(20.0).unwrap(), 0x0140);
    assert_eq!(encoding::raw_from_celsius(40.0).unwrap(), 0x0280);
    let scale = CurrentScale::new(292.84).unwrap();
    // The vector's code is one below the rounded one; both are ~100 mA.
    assert!((scale.ma_from_raw(1398) - 100.0).abs() < 0.1);
    assert!((scale.ma_from_raw(-1398) + 100.0).abs() < 0.1);
}

#[test]
fn handshake_is_plain_text_without_crc() {
    assert_eq!(&Request::Handshake.encode()[..], b"Start");
    assert_eq!(&Reply::Ready.encode()[..], b"Ready\r\n");
    assert_eq!(parse_replies(b"Ready\r\n"), vec![Ok(Reply::Ready)]);
    assert_eq!(parse_replies(b"N\r\n"), vec![Ok(Reply::LegacyCrcError)]);
}

/// Replies as the device sends them, built by hand from the §1.4 layouts (payload, CRC low byte
/// first, CR LF), so the reply encoder is checked against the table and not against itself.
#[test]
fn reply_layouts_of_section_1_4() {
    fn frame(payload: &[u8]) -> Vec<u8> {
        let mut f = payload.to_vec();
        f.extend_from_slice(&crc16(payload).to_le_bytes());
        f.extend_from_slice(b"\r\n");
        f
    }
    #[rustfmt::skip]
    let cases: Vec<(Vec<u8>, Reply)> = vec![
        (frame(b"HF"), Reply::FirmwareType(b'F')),
        (frame(&[b'V', 1, 5, 0x01, 0x02, 0x00, 0x07]),
            Reply::FirmwareVersion(FirmwareVersion { major: 1, minor: 5, build: 0x0102, revision: 7 })),
        (frame(b"XAB123456"), Reply::SerialNumber(*b"AB123456")),
        (frame(b"IREL-16-40"), Reply::DeviceId(*b"EL-16-40")),
        (frame(&[b'C', b'M', b'A', 0x72, 0x64]), Reply::MaxCurrent(29284)),
        (frame(&[b'C', b'U', b'A', 0x0F, 0xFF]), Reply::CurrentLimit { limit: CurrentLimit::Upper, raw: 4095 }),
        (frame(&[b'C', b'L', b'A', 0xF0, 0x01]), Reply::CurrentLimit { limit: CurrentLimit::Lower, raw: -4095 }),
        (frame(&[b'A', 0xFA, 0x8A]), Reply::Current(-1398)),
        (frame(b"MDA"), Reply::ModeSet(OperatingMode::Current)),
        (frame(&[b'M', b'C', b'A', 0x00, 0x02, 0x58, 0xFE, 0x70]),
            Reply::FocalPowerMode(RangeReport { status: Status(0), max: 600, min: -400 })),
        (frame(&[b'M', b'M', b'A', 5]), Reply::ActiveMode(5)),
        (frame(&[b'P', b'D', 0x01, 0x2C]), Reply::FocalPower(300)),
        (frame(&[b'P', b'T', 0x80, 0x02, 0x58, 0xFE, 0x70]),
            Reply::TemperatureLimits(RangeReport { status: Status(0x80), max: 600, min: -400 })),
        (frame(&[b'T', b'C', b'A', 0x01, 0x90]), Reply::LensTemperature(400)),
        (frame(b"E1"), Reply::DeviceError(coax_lens_protocol::ErrorCode::new(b"1").unwrap())),
    ];
    for (bytes, reply) in cases {
        assert_eq!(&reply.encode()[..], &bytes[..], "{reply:?}");
        assert_eq!(parse_replies(&bytes), vec![Ok(reply)], "{bytes:02X?}");
    }
}

#[test]
fn every_request_expects_the_documented_reply() {
    use coax_lens_protocol::ReplyKind as K;
    assert_eq!(Request::SetFocalPower(0).expected_reply(), None);
    assert_eq!(Request::SetCurrent(0).expected_reply(), None);
    assert_eq!(Request::GetFocalPower.expected_reply(), Some(K::FocalPower));
    assert_eq!(
        Request::SetMode(OperatingMode::FocalPower).expected_reply(),
        Some(K::ModeSet(OperatingMode::FocalPower))
    );
    assert_eq!(
        Reply::FocalPowerMode(RangeReport { status: Status(0), max: 0, min: 0 }).kind(),
        K::ModeSet(OperatingMode::FocalPower)
    );
    assert_eq!(Request::FirmwareVersion(VersionForm::WithZero).expected_reply(), Some(K::FirmwareVersion));
}
