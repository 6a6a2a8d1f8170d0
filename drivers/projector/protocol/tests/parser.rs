//! The byte-fed parsers: round trips for every request and reply value, input fed byte by byte
//! and in random splits, garbage between reports, and arbitrary bytes.
#![allow(clippy::unwrap_used)]

use coax_projector_protocol::{
    Command, DisplayMode, ExposurePeriod, Flags, HwStatus, InputSource, LedCurrent, LedEnable, LedSelect,
    LutEntry, Mailbox, MainStatus, PatternConfig, PatternSource, PowerMode, REPORT_LEN, Reply, ReplyParser,
    Request, RequestParser, SequenceCommand, SysStatus, TriggerMode, TriggerType, ValidationStatus, Value,
    Version, VersionNumber, parse_replies, parse_requests,
};
use proptest::prelude::*;

fn pick<T: Copy + std::fmt::Debug + 'static>(all: &'static [T]) -> impl Strategy<Value = T> {
    proptest::sample::select(all.to_vec())
}

fn version_number() -> impl Strategy<Value = VersionNumber> {
    (any::<u8>(), any::<u8>(), any::<u16>()).prop_map(|(major, minor, patch)| VersionNumber {
        major,
        minor,
        patch,
    })
}

fn values() -> impl Strategy<Value = Value> {
    prop_oneof![
        pick(PowerMode::ALL).prop_map(Value::PowerMode),
        (version_number(), version_number(), version_number(), version_number()).prop_map(|(a, b, c, d)| {
            Value::Version(Version { app: a, api: b, sw_config: c, seq_config: d })
        }),
        any::<[u8; 3]>().prop_map(|[red, green, blue]| Value::LedCurrent(LedCurrent { red, green, blue })),
        (pick(InputSource::ALL), 0u8..=5)
            .prop_map(|(source, port_width)| Value::InputSource { source, port_width }),
        (any::<bool>(), any::<bool>(), any::<bool>(), any::<bool>()).prop_map(
            |(red, green, blue, sequencer)| { Value::LedEnable(LedEnable { red, green, blue, sequencer }) }
        ),
        any::<u8>().prop_map(|b| Value::HwStatus(HwStatus(b))),
        any::<u8>().prop_map(|b| Value::SysStatus(SysStatus(b))),
        any::<u8>().prop_map(|b| Value::MainStatus(MainStatus(b))),
        any::<u8>().prop_map(|b| Value::Validation(ValidationStatus(b))),
        pick(DisplayMode::ALL).prop_map(Value::DisplayMode),
        pick(PatternSource::ALL).prop_map(Value::PatternSource),
        pick(TriggerMode::ALL).prop_map(Value::TriggerMode),
        pick(SequenceCommand::ALL).prop_map(Value::Sequence),
        (any::<u32>(), any::<u32>()).prop_map(|(exposure_us, period_us)| Value::ExposurePeriod(
            ExposurePeriod { exposure_us, period_us }
        )),
        (1usize..=128, any::<bool>(), 1usize..=256, 1usize..=64).prop_map(|(l, repeat, t, i)| {
            Value::PatternConfig(PatternConfig {
                lut_entries: l,
                repeat,
                trig_out2_every: t,
                image_entries: i,
            })
        }),
        (0u8..=127).prop_map(Value::MailboxAddress),
        pick(Mailbox::ALL).prop_map(Value::Mailbox),
        any::<u8>().prop_map(Value::FlashImageCount),
    ]
}

fn lut_entry() -> impl Strategy<Value = LutEntry> {
    (0u8..4, 0u8..=0x3F, 1u8..=8, 0u8..8, any::<[bool; 4]>()).prop_map(|(t, pattern, bit_depth, leds, b)| {
        LutEntry {
            trigger: [
                TriggerType::Internal,
                TriggerType::ExternalPositive,
                TriggerType::ExternalNegative,
                TriggerType::Continue,
            ][usize::from(t)],
            pattern,
            bit_depth,
            leds: LedSelect(leds),
            invert: b[0],
            black_fill: b[1],
            buffer_swap: b[2],
            trig_out_prev: b[3],
        }
    })
}

fn requests() -> impl Strategy<Value = Request> {
    prop_oneof![
        values().prop_filter("settable", |v| v.settable()).prop_map(Request::Set),
        proptest::collection::vec(lut_entry(), 1..=128)
            .prop_map(|l| Request::MailboxData(LutEntry::lut_bytes(&l).unwrap())),
        Just(Request::StartValidation),
        Just(Request::SoftwareReset),
        pick(&Command::ALL).prop_filter("readable", |c| c.readable()).prop_map(Request::Get),
    ]
}

fn replies() -> impl Strategy<Value = Reply> {
    prop_oneof![
        (any::<u8>(), proptest::collection::vec(any::<u8>(), 1..=300)).prop_map(|(s, d)| Reply::data(s, &d)),
        (any::<u8>(), pick(&Command::ALL)).prop_map(|(s, c)| Reply::ack(s, c)),
        (any::<u8>(), any::<bool>()).prop_map(|(s, r)| Reply::nack(s, r)),
    ]
}

/// Cuts `bytes` at the given points (each taken modulo the length).
fn split(bytes: &[u8], cuts: &[usize]) -> Vec<Vec<u8>> {
    let mut at: Vec<usize> = cuts.iter().map(|c| c % (bytes.len() + 1)).collect();
    at.push(0);
    at.push(bytes.len());
    at.sort_unstable();
    at.windows(2).map(|w| bytes[w[0]..w[1]].to_vec()).collect()
}

/// Bytes that cannot be a flags byte (a reserved bit set), so garbage made of them cannot hide
/// or fake a report.
fn non_flags_bytes() -> impl Strategy<Value = u8> {
    any::<u8>().prop_filter("not a flags byte", |b| Flags::from_byte(*b).is_none())
}

proptest! {
    #[test]
    fn every_value_round_trips(v in values()) {
        let bytes = v.to_bytes().unwrap();
        prop_assert_eq!(Some(bytes.len()), v.command().read_len());
        prop_assert_eq!(Value::decode(v.command(), &bytes).unwrap(), v);
    }

    #[test]
    fn every_lut_entry_round_trips(e in lut_entry()) {
        prop_assert_eq!(LutEntry::from_bytes(e.to_bytes().unwrap()), e);
    }

    /// The device-side parser gives back each request, whatever the split.
    #[test]
    fn requests_round_trip_in_random_splits(
        rs in proptest::collection::vec(requests(), 1..6),
        cuts in proptest::collection::vec(any::<usize>(), 0..12),
        seq in any::<u8>(),
    ) {
        let bytes: Vec<u8> = rs.iter().flat_map(|r| r.encode(seq).unwrap().concat()).collect();
        prop_assert_eq!(bytes.len() % REPORT_LEN, 0);
        let mut p = RequestParser::new();
        let mut got = Vec::new();
        for piece in split(&bytes, &cuts) {
            p.feed(&piece);
            while let Some(f) = p.poll() {
                got.push(Request::decode(&f.unwrap()).unwrap());
            }
        }
        prop_assert!(p.pending().is_empty());
        prop_assert_eq!(got, rs);
    }

    /// The host-side parser gives back each reply fed whole, byte by byte or in random splits.
    #[test]
    fn replies_round_trip_whole_bytewise_and_in_random_splits(
        rs in proptest::collection::vec(replies(), 1..6),
        cuts in proptest::collection::vec(any::<usize>(), 0..12),
    ) {
        let bytes: Vec<u8> = rs.iter().flat_map(|r| r.encode_bytes()).collect();
        let whole: Vec<Reply> = parse_replies(&bytes).into_iter().map(|r| r.unwrap()).collect();
        prop_assert_eq!(&whole, &rs);
        let mut p = ReplyParser::new();
        let mut bytewise = Vec::new();
        for &b in &bytes {
            if let Some(r) = p.push(b) {
                bytewise.push(r.unwrap());
            }
        }
        prop_assert_eq!(&bytewise, &rs);
        let mut p = ReplyParser::new();
        let mut pieces = Vec::new();
        for piece in split(&bytes, &cuts) {
            p.feed(&piece);
            while let Some(r) = p.poll() {
                pieces.push(r.unwrap());
            }
        }
        prop_assert_eq!(&pieces, &rs);
    }

    /// Garbage before and between replies is dropped byte by byte, with an error per byte, and
    /// every reply behind it is still found.
    #[test]
    fn garbage_between_replies_is_skipped(
        rs in proptest::collection::vec(replies(), 1..4),
        junk in proptest::collection::vec(proptest::collection::vec(non_flags_bytes(), 0..70), 4),
    ) {
        let mut bytes = Vec::new();
        for (r, j) in rs.iter().zip(&junk) {
            bytes.extend_from_slice(j);
            bytes.extend(r.encode_bytes());
        }
        let out = parse_replies(&bytes);
        let ok: Vec<Reply> = out.iter().filter_map(|r| r.as_ref().ok().cloned()).collect();
        prop_assert_eq!(ok, rs.clone());
        let errors = out.iter().filter(|r| r.is_err()).count();
        prop_assert_eq!(errors, junk.iter().take(rs.len()).map(Vec::len).sum::<usize>());
    }

    /// Arbitrary bytes: no panic, the same result in any split, nothing held back after the end.
    #[test]
    fn arbitrary_bytes_parse_the_same_in_any_split(
        bytes in proptest::collection::vec(any::<u8>(), 0..400),
        cuts in proptest::collection::vec(any::<usize>(), 0..12),
    ) {
        let whole = parse_replies(&bytes);
        let mut p = ReplyParser::new();
        let mut pieces = Vec::new();
        for piece in split(&bytes, &cuts) {
            p.feed(&piece);
            while let Some(r) = p.poll() {
                pieces.push(r);
            }
        }
        loop {
            while let Some(r) = p.poll() {
                pieces.push(r);
            }
            match p.end_of_input() {
                Some(e) => pieces.push(Err(e)),
                None => break,
            }
        }
        prop_assert_eq!(pieces, whole);
        let _ = parse_requests(&bytes);
    }
}

/// A report cut off mid-way is held back (a 64-byte report is the unit), reported as cut off
/// when the input ends, and a parser cleared after it (as the driver clears it before every
/// request) finds the next reply. Interrupt transfers deliver whole reports, so on the USB link
/// a cut-off report means a lost transfer, not a shifted stream.
#[test]
fn a_cut_off_report_is_held_then_reported_and_clearing_resynchronises() {
    let first = Reply::data(0, &[0x02]).encode_bytes();
    let second = Reply::data(0, &[0x01]).encode_bytes();
    let mut p = ReplyParser::new();
    p.feed(&first[..20]);
    assert_eq!(p.poll(), None);
    assert_eq!(p.pending().len(), 20);
    assert_eq!(p.end_of_input(), Some(coax_projector_protocol::ParseError::Truncated(20)));
    p.clear();
    p.feed(&second);
    assert_eq!(p.poll().unwrap().unwrap().data, vec![0x01]);
    assert!(p.pending().is_empty());
    // Flags with a reserved bit, and a length beyond the 512-byte message, are refused at once.
    assert_eq!(parse_replies(&[0x08])[0], Err(coax_projector_protocol::ParseError::BadFlags(0x08)));
    let mut long = vec![0xC0, 0, 0xFD, 0x01];
    long.resize(64, 0);
    assert!(matches!(
        parse_replies(&long)[0],
        Err(coax_projector_protocol::ParseError::BadLength { len: 509, .. })
    ));
}
