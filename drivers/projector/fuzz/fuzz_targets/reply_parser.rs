//! The host-side DLPC350 reply parser on arbitrary bytes: no panic; the same results whether the
//! bytes come whole, in pieces or one at a time; never more than one message held back; and
//! every reply it accepts re-encodes to reports that parse back to the same reply.
#![no_main]

use coax_projector_protocol::{MAX_MESSAGE_LEN, ParseError, REPORT_LEN, Reply, ReplyParser, parse_replies};
use libfuzzer_sys::fuzz_target;

type Event = Result<Reply, ParseError>;

fn drain(p: &mut ReplyParser, out: &mut Vec<Event>) {
    while let Some(e) = p.poll() {
        out.push(e);
    }
}

fn finish(p: &mut ReplyParser, out: &mut Vec<Event>) {
    loop {
        drain(p, out);
        match p.end_of_input() {
            Some(e) => out.push(Err(e)),
            None => return,
        }
    }
}

/// A message of at most 512 bytes takes at most 8 reports plus padding.
const MAX_HELD: usize = MAX_MESSAGE_LEN.div_ceil(REPORT_LEN) * REPORT_LEN;

fuzz_target!(|data: &[u8]| {
    let Some((&seed, bytes)) = data.split_first() else { return };
    let whole = parse_replies(bytes);

    let mut p = ReplyParser::new();
    let mut pieces = Vec::new();
    let mut rest = bytes;
    let mut s = u32::from(seed) | 1;
    while !rest.is_empty() {
        s = s.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let n = (((s >> 16) % 80) as usize + 1).min(rest.len());
        let (a, b) = rest.split_at(n);
        p.feed(a);
        drain(&mut p, &mut pieces);
        assert!(p.pending().len() < MAX_HELD, "held back {} bytes", p.pending().len());
        rest = b;
    }
    finish(&mut p, &mut pieces);
    assert_eq!(pieces, whole, "split changed the result");

    let mut p = ReplyParser::new();
    let mut single = Vec::new();
    for &b in bytes {
        if let Some(e) = p.push(b) {
            single.push(e);
        }
        drain(&mut p, &mut single);
    }
    finish(&mut p, &mut single);
    assert_eq!(single, whole, "byte-by-byte changed the result");

    for reply in whole.iter().filter_map(|e| e.as_ref().ok()) {
        let again = parse_replies(&reply.encode_bytes());
        assert_eq!(again, vec![Ok(reply.clone())], "{reply:?} does not round-trip");
        let _ = reply.read_data();
        let _ = reply.check_ack();
    }
});
