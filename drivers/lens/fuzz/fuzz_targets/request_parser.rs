//! The device-side request parser (the simulated LD4's) on arbitrary bytes: no panic, split
//! invariance, bounded pending bytes, and every request it accepts round-trips.
#![no_main]

use coax_lens_protocol::{MAX_FRAME_LEN, RequestParser, parse_requests};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Some((&seed, bytes)) = data.split_first() else { return };
    let whole = parse_requests(bytes);

    let mut p = RequestParser::new();
    let mut pieces = Vec::new();
    let step = usize::from(seed % 13) + 1;
    for chunk in bytes.chunks(step) {
        p.feed(chunk);
        while let Some(e) = p.poll() {
            pieces.push(e);
        }
        assert!(p.pending().len() < MAX_FRAME_LEN);
    }
    assert_eq!(pieces, whole);

    for request in whole.iter().filter_map(|e| e.as_ref().ok()) {
        assert_eq!(parse_requests(&request.encode()), vec![Ok(*request)]);
    }
});
