//! The byte-fed parsers: round trips for every request and reply, input fed byte by byte and in
//! random splits, garbage and corruption between frames, and arbitrary bytes.
#![allow(clippy::unwrap_used)]

use coax_lens_protocol::{
    CurrentLimit, ErrorCode, FirmwareVersion, MAX_FRAME_LEN, OperatingMode, ParseError, RangeReport, Reply,
    ReplyKind, ReplyParser, Request, RequestParser, Status, VersionForm, parse_replies, parse_requests,
};
use proptest::prelude::*;

fn modes() -> impl Strategy<Value = OperatingMode> {
    proptest::sample::select(OperatingMode::ALL.to_vec())
}

fn limits() -> impl Strategy<Value = CurrentLimit> {
    prop_oneof![Just(CurrentLimit::Upper), Just(CurrentLimit::Lower)]
}

fn requests() -> impl Strategy<Value = Request> {
    prop_oneof![
        Just(Request::Handshake),
        Just(Request::FirmwareType),
        Just(Request::FirmwareVersion(VersionForm::Short)),
        Just(Request::FirmwareVersion(VersionForm::WithZero)),
        Just(Request::SerialNumber),
        Just(Request::DeviceId),
        Just(Request::MaxCurrent),
        limits().prop_map(Request::GetCurrentLimit),
        any::<i16>().prop_map(Request::SetCurrent),
        Just(Request::GetCurrent),
        modes().prop_map(Request::SetMode),
        Just(Request::GetMode),
        any::<i16>().prop_map(Request::SetFocalPower),
        Just(Request::GetFocalPower),
        (any::<i16>(), any::<i16>()).prop_map(|(max, min)| Request::SetTemperatureLimits { max, min }),
        Just(Request::LensTemperature),
    ]
}

fn range_reports() -> impl Strategy<Value = RangeReport> {
    (any::<u8>(), any::<i16>(), any::<i16>()).prop_map(|(s, max, min)| RangeReport {
        status: Status(s),
        max,
        min,
    })
}

/// Every reply value that has a frame of its own (`ModeSet(FocalPower)` is sent as
/// `FocalPowerMode`, so it is left out of the identity round trip).
fn replies() -> impl Strategy<Value = Reply> {
    prop_oneof![
        Just(Reply::Ready),
        any::<u8>().prop_map(Reply::FirmwareType),
        (any::<u8>(), any::<u8>(), any::<u16>(), any::<u16>()).prop_map(|(major, minor, build, revision)| {
            Reply::FirmwareVersion(FirmwareVersion { major, minor, build, revision })
        }),
        any::<[u8; 8]>().prop_map(Reply::SerialNumber),
        any::<[u8; 8]>().prop_map(Reply::DeviceId),
        any::<i16>().prop_map(Reply::MaxCurrent),
        (limits(), any::<i16>()).prop_map(|(limit, raw)| Reply::CurrentLimit { limit, raw }),
        any::<i16>().prop_map(Reply::Current),
        modes()
            .prop_filter("sent as FocalPowerMode", |m| *m != OperatingMode::FocalPower)
            .prop_map(Reply::ModeSet),
        range_reports().prop_map(Reply::FocalPowerMode),
        any::<u8>().prop_map(Reply::ActiveMode),
        any::<i16>().prop_map(Reply::FocalPower),
        range_reports().prop_map(Reply::TemperatureLimits),
        any::<i16>().prop_map(Reply::LensTemperature),
        Just(Reply::LegacyCrcError),
        proptest::collection::vec(any::<u8>(), 0..=7)
            .prop_map(|c| Reply::DeviceError(ErrorCode::new(&c).unwrap())),
    ]
}

/// Bytes that start no reply, so garbage made of them cannot hide or fake a frame.
fn non_lead_bytes() -> impl Strategy<Value = u8> {
    any::<u8>().prop_filter("not a reply lead byte", |b| !b"RNEHVXAICMPT".contains(b))
}

fn concat(replies: &[Reply]) -> Vec<u8> {
    replies.iter().flat_map(|r| r.encode().to_vec()).collect()
}

/// Feeds `bytes` in the pieces given by `cuts` (sorted offsets), draining after every piece.
fn feed_in_pieces(bytes: &[u8], cuts: &[usize]) -> Vec<Result<Reply, ParseError<ReplyKind>>> {
    let mut parser = ReplyParser::new();
    let mut out = Vec::new();
    let mut from = 0;
    for &cut in cuts.iter().chain(std::iter::once(&bytes.len())) {
        let cut = cut.clamp(from, bytes.len());
        parser.feed(&bytes[from..cut]);
        out.extend(std::iter::from_fn(|| parser.poll()));
        from = cut;
    }
    parser.end_of_input();
    out.extend(std::iter::from_fn(|| parser.poll()));
    out
}

fn feed_byte_by_byte(bytes: &[u8]) -> Vec<Result<Reply, ParseError<ReplyKind>>> {
    let mut parser = ReplyParser::new();
    let mut out = Vec::new();
    for &b in bytes {
        out.extend(parser.push(b));
        out.extend(std::iter::from_fn(|| parser.poll()));
        assert!(parser.pending().len() < MAX_FRAME_LEN, "pending {:?}", parser.pending());
    }
    parser.end_of_input();
    out.extend(std::iter::from_fn(|| parser.poll()));
    out
}

fn cuts(len: usize) -> impl Strategy<Value = Vec<usize>> {
    proptest::collection::vec(0..=len, 0..12).prop_map(|mut v| {
        v.sort_unstable();
        v
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn request_round_trip(request in requests()) {
        prop_assert_eq!(parse_requests(&request.encode()), vec![Ok(request)]);
    }

    #[test]
    fn reply_round_trip(reply in replies()) {
        prop_assert_eq!(parse_replies(&reply.encode()), vec![Ok(reply)]);
    }

    #[test]
    fn replies_fed_byte_by_byte(replies in proptest::collection::vec(replies(), 0..8)) {
        let bytes = concat(&replies);
        let expected: Vec<_> = replies.iter().copied().map(Ok).collect();
        prop_assert_eq!(feed_byte_by_byte(&bytes), expected);
    }

    #[test]
    fn replies_fed_in_random_splits(
        (replies, cuts) in proptest::collection::vec(replies(), 0..8)
            .prop_flat_map(|r| { let n = concat(&r).len(); (Just(r), cuts(n)) })
    ) {
        let bytes = concat(&replies);
        let expected: Vec<_> = replies.iter().copied().map(Ok).collect();
        prop_assert_eq!(feed_in_pieces(&bytes, &cuts), expected);
    }

    /// Any bytes at all: the results do not depend on the split, nothing panics, and no more
    /// than one frame's worth of bytes is ever held back.
    #[test]
    fn arbitrary_bytes_are_split_invariant(
        (bytes, cuts) in proptest::collection::vec(any::<u8>(), 0..256)
            .prop_flat_map(|b| { let n = b.len(); (Just(b), cuts(n)) })
    ) {
        let whole = feed_in_pieces(&bytes, &[]);
        prop_assert_eq!(feed_in_pieces(&bytes, &cuts), whole.clone());
        prop_assert_eq!(feed_byte_by_byte(&bytes), whole);
    }

    /// Garbage before, between and after frames: every frame still comes out, in order.
    #[test]
    fn frames_survive_garbage_between_them(
        frames in proptest::collection::vec(
            (proptest::collection::vec(non_lead_bytes(), 0..6), replies()), 1..6),
        tail in proptest::collection::vec(non_lead_bytes(), 0..6),
    ) {
        let mut bytes = Vec::new();
        for (garbage, reply) in &frames {
            bytes.extend_from_slice(garbage);
            bytes.extend_from_slice(&reply.encode());
        }
        bytes.extend_from_slice(&tail);
        let got: Vec<Reply> = feed_byte_by_byte(&bytes).into_iter().filter_map(Result::ok).collect();
        let want: Vec<Reply> = frames.iter().map(|(_, r)| *r).collect();
        prop_assert_eq!(got, want);
    }

    /// One flipped bit in one frame: that frame is rejected, every other frame still comes out
    /// in order. The only extra replies possible are the two without a CRC (`N\r\n`, `Ready\r\n`),
    /// which a flipped byte followed by CR LF can spell.
    #[test]
    fn a_corrupted_frame_costs_only_itself(
        others in proptest::collection::vec(replies(), 0..6),
        victim_reply in replies().prop_filter("has a CRC", |r| !matches!(r, Reply::Ready | Reply::LegacyCrcError)),
        which in any::<proptest::sample::Index>(),
        bit in any::<proptest::sample::Index>(),
    ) {
        let victim = which.index(others.len() + 1);
        let mut replies = others;
        replies.insert(victim, victim_reply);
        let mut bytes = Vec::new();
        let mut victim_range = 0..0;
        for (i, r) in replies.iter().enumerate() {
            let f = r.encode();
            if i == victim {
                victim_range = bytes.len()..bytes.len() + f.len();
            }
            bytes.extend_from_slice(&f);
        }
        let bit = bit.index(victim_range.len() * 8);
        bytes[victim_range.start + bit / 8] ^= 1 << (bit % 8);

        let got: Vec<Reply> = feed_byte_by_byte(&bytes).into_iter().filter_map(Result::ok).collect();
        let mut want = replies.clone();
        want.remove(victim);
        // `want` must be a subsequence of `got`, and the rest of `got` CRC-less literals.
        let mut w = want.iter().peekable();
        for r in &got {
            if w.peek() == Some(&r) {
                w.next();
            } else {
                prop_assert!(matches!(r, Reply::LegacyCrcError | Reply::Ready), "spurious {:?} in {:?}", r, got);
            }
        }
        prop_assert!(w.next().is_none(), "lost frames: got {:?}, want {:?}", got, want);
    }

    #[test]
    fn requests_fed_in_random_splits(
        (requests, cuts) in proptest::collection::vec(requests(), 0..8).prop_flat_map(|r| {
            let n: usize = r.iter().map(|q| q.encode().len()).sum();
            (Just(r), cuts(n))
        })
    ) {
        let bytes: Vec<u8> = requests.iter().flat_map(|r| r.encode().to_vec()).collect();
        let mut parser = RequestParser::new();
        let mut got = Vec::new();
        let mut from = 0;
        for &cut in cuts.iter().chain(std::iter::once(&bytes.len())) {
            parser.feed(&bytes[from..cut]);
            got.extend(std::iter::from_fn(|| parser.poll()));
            from = cut;
        }
        let want: Vec<_> = requests.iter().copied().map(Ok).collect();
        prop_assert_eq!(got, want);
        prop_assert!(parser.pending().is_empty());
    }

    #[test]
    fn request_parser_survives_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..256)) {
        let mut parser = RequestParser::new();
        for &b in &bytes {
            let _ = parser.push(b);
            while parser.poll().is_some() {}
            prop_assert!(parser.pending().len() < MAX_FRAME_LEN);
        }
    }
}

#[test]
fn crc_error_names_the_reply_kind() {
    let mut bytes = Reply::FocalPower(300).encode().to_vec();
    bytes[4] ^= 0x01; // CRC low byte
    let out = parse_replies(&bytes);
    assert!(matches!(out[0], Err(ParseError::Crc { kind: ReplyKind::FocalPower, .. })), "{out:?}");
    assert!(out.iter().all(Result::is_err));
}

#[test]
fn bad_terminator_is_reported() {
    let mut bytes = Reply::Current(7).encode().to_vec();
    let n = bytes.len();
    bytes[n - 1] = b'X';
    let out = parse_replies(&bytes);
    assert_eq!(out[0], Err(ParseError::BadTerminator { kind: ReplyKind::Current, got: [b'\r', b'X'] }));
}

#[test]
fn reply_containing_cr_lf_in_its_value_is_not_cut_there() {
    // A current code of 0x0D0A puts CR LF inside the payload; the length, not the CR LF, ends it.
    let reply = Reply::Current(0x0D0A);
    let bytes = reply.encode();
    assert_eq!(&bytes[1..3], b"\r\n");
    assert_eq!(feed_byte_by_byte(&bytes), vec![Ok(reply)]);
}
