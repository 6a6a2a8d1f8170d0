//! The host-side reply parser on arbitrary bytes: no panic; the same results whether the bytes
//! come whole, in pieces or one at a time; never more than a frame held back; and every reply
//! it accepts re-encodes to a frame that parses back to the same reply.
#![no_main]

use coax_lens_protocol::{MAX_FRAME_LEN, ParseError, Reply, ReplyKind, ReplyParser, parse_replies};
use libfuzzer_sys::fuzz_target;

type Event = Result<Reply, ParseError<ReplyKind>>;

fn drain(p: &mut ReplyParser, out: &mut Vec<Event>) {
    while let Some(e) = p.poll() {
        out.push(e);
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&seed, bytes)) = data.split_first() else { return };

    let whole = parse_replies(bytes);

    // Pieces of 1..=16 bytes, sizes drawn from the seed.
    let mut p = ReplyParser::new();
    let mut pieces = Vec::new();
    let mut rest = bytes;
    let mut s = u32::from(seed) | 1;
    while !rest.is_empty() {
        s = s.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let n = (((s >> 16) % 16) as usize + 1).min(rest.len());
        let (a, b) = rest.split_at(n);
        p.feed(a);
        drain(&mut p, &mut pieces);
        assert!(p.pending().len() < MAX_FRAME_LEN, "held back {} bytes", p.pending().len());
        rest = b;
    }
    p.end_of_input();
    drain(&mut p, &mut pieces);
    assert_eq!(pieces, whole, "split changed the result");

    let mut p = ReplyParser::new();
    let mut single = Vec::new();
    for &b in bytes {
        if let Some(e) = p.push(b) {
            single.push(e);
        }
        drain(&mut p, &mut single);
    }
    p.end_of_input();
    drain(&mut p, &mut single);
    assert_eq!(single, whole, "byte-by-byte changed the result");

    for reply in whole.iter().filter_map(|e| e.as_ref().ok()) {
        let frame = reply.encode();
        assert_eq!(parse_replies(&frame), vec![Ok(*reply)], "{reply:?} does not round-trip");
    }
});
