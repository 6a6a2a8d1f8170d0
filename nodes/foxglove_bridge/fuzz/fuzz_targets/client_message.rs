//! Client messages through the bridge engine: lines of the input are text messages (a line
//! starting with `#` is sent as binary), fed in order to one client of an engine with a few
//! channels; nothing may panic, and every frame handed out is a well-formed messageData.
#![no_main]

use coax_foxglove_bridge::protocol::{self, MESSAGE_DATA_HEADER_LEN};
use coax_foxglove_bridge::{Bridge, TopicSpec};
use libfuzzer_sys::fuzz_target;
use std::sync::Arc;

fuzz_target!(|data: &[u8]| {
    let _ = protocol::parse_client_text(&String::from_utf8_lossy(data));
    let mut b = Bridge::new("fuzz", "s", Default::default());
    for t in ["/a", "/b", "/c"] {
        let spec = TopicSpec { topic: t.into(), type_name: "std_msgs/msg/Header".into(), schema_text: String::new() };
        let _ = b.add_topic(spec);
    }
    let (c, _) = b.connect("fuzz");
    let (other, _) = b.connect("other");
    for (i, line) in data.split(|&x| x == b'\n').enumerate() {
        if let Some(bin) = line.strip_prefix(b"#") {
            b.client_binary(c, bin);
        } else {
            b.client_text(c, &String::from_utf8_lossy(line));
        }
        match i % 4 {
            0 => {
                b.publish(1 + (i as u32 % 3), i as u64, Arc::new(vec![i as u8; 3]));
            }
            1 => {
                if let Some(f) = b.next_frame(c) {
                    assert!(f.len() == MESSAGE_DATA_HEADER_LEN + 3 && f[0] == protocol::OPCODE_MESSAGE_DATA);
                }
            }
            2 if i % 16 == 2 => {
                b.remove_topic("/b");
            }
            _ => {}
        }
    }
    b.disconnect(c);
    b.disconnect(other);
    // with every client gone, nothing is received any more
    assert!(b.channels().all(|(_, subscribers, _)| subscribers == 0));
});
