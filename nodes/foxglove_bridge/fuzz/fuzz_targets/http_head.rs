//! HTTP request heads as a client sends them: delimiting, parsing and the response never panic.
#![no_main]

use coax_foxglove_bridge::http;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    match http::head_len(data) {
        Ok(Some(n)) => match http::parse_head(&data[..n]) {
            Ok(h) => {
                let _ = h.is_websocket_upgrade();
                let r = http::respond(&h);
                assert!(r.starts_with(b"HTTP/1.1 "));
            }
            Err(e) => {
                let _ = http::bad_request(&e);
            }
        },
        Ok(None) => assert!(data.len() < http::MAX_HEAD_LEN),
        Err(_) => {}
    }
});
