//! The example frames of hardware.md §2.6 as golden vectors, and hand-built replies.
//!
//! Each expected frame is written out from the table (header: flags, sequence, length LE;
//! then CMD3, CMD2, data), zero-padded to 64 bytes here, not by the code under test. A failing
//! vector means the wire format changed, not that the vector needs updating.
#![allow(clippy::unwrap_used)]

use coax_projector_protocol::{
    Command, DisplayMode, ExposurePeriod, LedCurrent, LedEnable, LedSelect, LutEntry, Mailbox, PatternConfig,
    PatternSource, REPORT_LEN, Reply, Request, SequenceCommand, TriggerMode, TriggerType, Value,
    parse_replies,
};

fn padded(prefix: &[u8]) -> Vec<u8> {
    let mut v = prefix.to_vec();
    v.resize(REPORT_LEN, 0);
    v
}

fn one_report(r: &Request) -> Vec<u8> {
    let reports = r.encode(0).unwrap();
    assert_eq!(reports.len(), 1, "{r:?} takes one report");
    reports[0].to_vec()
}

#[rustfmt::skip]
#[test]
fn hardware_md_2_6_example_frames() {
    let cases: Vec<(Request, &[u8])> = vec![
        (Request::Set(Value::DisplayMode(DisplayMode::Pattern)), &[0x40, 0x00, 0x03, 0x00, 0x1B, 0x1A, 0x01]),
        (Request::Get(Command::DisplayMode), &[0xC0, 0x00, 0x02, 0x00, 0x1B, 0x1A]),
        (Request::Set(Value::PatternSource(PatternSource::Flash)), &[0x40, 0x00, 0x03, 0x00, 0x22, 0x1A, 0x03]),
        (Request::Set(Value::TriggerMode(TriggerMode::Trigger)), &[0x40, 0x00, 0x03, 0x00, 0x23, 0x1A, 0x01]),
        (
            Request::Set(Value::ExposurePeriod(ExposurePeriod { exposure_us: 10_000, period_us: 10_000 })),
            &[0x40, 0x00, 0x0A, 0x00, 0x29, 0x1A, 0x10, 0x27, 0x00, 0x00, 0x10, 0x27, 0x00, 0x00],
        ),
        (
            Request::Set(Value::PatternConfig(PatternConfig { lut_entries: 3, repeat: true, trig_out2_every: 3, image_entries: 1 })),
            &[0x40, 0x00, 0x06, 0x00, 0x31, 0x1A, 0x02, 0x01, 0x02, 0x00],
        ),
        (Request::Set(Value::Mailbox(Mailbox::PatternLut)), &[0x40, 0x00, 0x03, 0x00, 0x33, 0x1A, 0x02]),
        (Request::StartValidation, &[0x40, 0x00, 0x03, 0x00, 0x1A, 0x1A, 0x00]),
        (Request::Get(Command::LutValid), &[0xC0, 0x00, 0x02, 0x00, 0x1A, 0x1A]),
        (Request::Set(Value::Sequence(SequenceCommand::Start)), &[0x40, 0x00, 0x03, 0x00, 0x24, 0x1A, 0x02]),
        (
            Request::Set(Value::LedEnable(LedEnable { blue: true, ..LedEnable::default() })),
            &[0x40, 0x00, 0x03, 0x00, 0x07, 0x1A, 0x04],
        ),
        (
            Request::Set(Value::LedCurrent(LedCurrent { red: 0xFF, green: 0xFF, blue: 0x9B })),
            &[0x40, 0x00, 0x05, 0x00, 0x01, 0x0B, 0xFF, 0xFF, 0x9B],
        ),
        (Request::Get(Command::StatusHw), &[0xC0, 0x00, 0x02, 0x00, 0x0A, 0x1A]),
    ];
    for (request, expected) in cases {
        assert_eq!(one_report(&request), padded(expected), "{request:?}");
    }
}

/// §2.6: three 8-bit blue patterns, the first externally triggered with a buffer swap.
#[rustfmt::skip]
#[test]
fn hardware_md_2_6_pattern_lut_frame() {
    let blue = LedSelect::BLUE;
    let lut = [
        LutEntry::eight_bit(TriggerType::ExternalPositive, 0, blue, true),
        LutEntry::eight_bit(TriggerType::Continue, 1, blue, false),
        LutEntry::eight_bit(TriggerType::Continue, 2, blue, false),
    ];
    let data = LutEntry::lut_bytes(&lut).unwrap();
    assert_eq!(
        one_report(&Request::MailboxData(data)),
        padded(&[0x40, 0x00, 0x0B, 0x00, 0x34, 0x1A, 0x01, 0x48, 0x04, 0x07, 0x48, 0x00, 0x0B, 0x48, 0x00])
    );
}

/// The LUT word built bit by bit as TI's `lutWord` shifts do (§2.4), against the encoder.
#[test]
fn lut_word_matches_the_bit_layout() {
    let e = LutEntry {
        trigger: TriggerType::ExternalNegative,
        pattern: 23,
        bit_depth: 1,
        leds: LedSelect(5),
        invert: true,
        black_fill: false,
        buffer_swap: true,
        trig_out_prev: true,
    };
    let expected: u32 = 2 | (23 << 2) | (1 << 8) | (5 << 12) | (1 << 16) | (1 << 18) | (1 << 19);
    assert_eq!(e.word().unwrap(), expected);
    assert_eq!(LutEntry::from_bytes(e.to_bytes().unwrap()), e);
}

/// A message longer than one report: header plus 60 bytes first, then raw continuation
/// (§2.2). 128 entries × 3 bytes = 384 data bytes + 2 command bytes = length 386.
#[test]
fn a_full_lut_spans_reports_without_repeating_the_header() {
    let lut: Vec<LutEntry> = (0..128)
        .map(|i| LutEntry::eight_bit(TriggerType::Internal, (i % 3) as u8, LedSelect::RED, i % 3 == 0))
        .collect();
    let data = LutEntry::lut_bytes(&lut).unwrap();
    let reports = Request::MailboxData(data.clone()).encode(7).unwrap();
    assert_eq!(reports.len(), (4 + 386usize).div_ceil(64));
    assert_eq!(&reports[0][..6], &[0x40, 7, 0x82, 0x01, 0x34, 0x1A]);
    assert_eq!(&reports[0][6..], &data[..58]);
    assert_eq!(&reports[1][..], &data[58..122]);
    let all = reports.concat();
    assert_eq!(&all[6..6 + 384], &data[..]);
    assert!(all[6 + 384..].iter().all(|&b| b == 0), "padding is zero");
    assert!(LutEntry::lut_bytes(&vec![lut[0]; 129]).is_err(), "129 entries refused");
}

/// Replies built by hand: a 1-byte read reply (data straight after the header), a 16-byte
/// GET_VERSION reply, a write ACK, a NACK.
#[rustfmt::skip]
#[test]
fn replies_built_by_hand_parse() {
    let status = padded(&[0xC0, 0x00, 0x01, 0x00, 0x81]);
    let r = parse_replies(&status);
    assert_eq!(r.len(), 1);
    let reply = r[0].as_ref().unwrap();
    assert_eq!(reply.read_data().unwrap(), &[0x81]);
    assert_eq!(Value::decode(Command::LutValid, reply.read_data().unwrap()).unwrap(),
               Value::Validation(coax_projector_protocol::ValidationStatus(0x81)));

    // app 3.0.0 (0x03000000), api 2.1.7, sw 1.0.0, seq 0.0.1
    let version = padded(&[0xC0, 0x00, 0x10, 0x00,
        0x00, 0x00, 0x00, 0x03,  0x07, 0x00, 0x01, 0x02,  0x00, 0x00, 0x00, 0x01,  0x01, 0x00, 0x00, 0x00]);
    let r = parse_replies(&version);
    let Value::Version(v) = Value::decode(Command::Version, r[0].as_ref().unwrap().read_data().unwrap()).unwrap() else {
        panic!("not a version");
    };
    assert_eq!(v.to_string(), "app 3.0.0, API 2.1.7, sw config 1.0.0, seq config 0.0.1");

    let ack = padded(&[0x40, 0x05, 0x02, 0x00, 0x24, 0x1A]);
    let r = parse_replies(&ack);
    assert_eq!(r[0].as_ref().unwrap(), &Reply::ack(5, Command::Sequence));
    assert!(r[0].as_ref().unwrap().check_ack().is_ok());

    let nack = padded(&[0x60, 0x05, 0x00, 0x00]);
    let r = parse_replies(&nack);
    assert!(r[0].as_ref().unwrap().check_ack().is_err());
    let empty_read = padded(&[0xC0, 0x00, 0x00, 0x00]);
    assert!(parse_replies(&empty_read)[0].as_ref().unwrap().read_data().is_err(), "length 0 read fails");
}

#[test]
fn the_230_us_rule() {
    let ep = |e, p| ExposurePeriod { exposure_us: e, period_us: p };
    assert!(ep(10_000, 10_000).check().is_ok(), "exposure = period");
    assert!(ep(9_770, 10_000).check().is_ok(), "230 µs gap");
    let err = ep(9_771, 10_000).check().unwrap_err();
    assert!(err.contains("230"), "{err}");
    assert!(ep(10_001, 10_000).check().is_err(), "exposure above period");
    assert!(ep(0, 0).check().is_err());
}

#[test]
fn read_only_and_unreadable_requests_are_refused() {
    assert!(Request::Set(Value::HwStatus(coax_projector_protocol::HwStatus(1))).encode(0).is_err());
    assert!(Request::Get(Command::MailboxData).encode(0).is_err());
    assert!(Request::Get(Command::SoftwareReset).encode(0).is_err());
    let too_long = Request::MailboxData(vec![0; 507]);
    assert!(too_long.encode(0).is_err(), "507 data bytes exceed the 512-byte message");
    assert!(Request::MailboxData(vec![0; 506]).encode(0).is_ok());
}
