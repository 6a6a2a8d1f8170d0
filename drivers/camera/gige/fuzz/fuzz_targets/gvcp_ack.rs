//! A GVCP acknowledge from the network (what the control channel and discovery read): the ack
//! header, and the discovery identity block behind a DISCOVERY_ACK, never panic; an accepted
//! ack's payload lies inside the datagram and is no longer than its length field says.
#![no_main]

use coax_gige::telegenic::gige::proto::{bootstrap::DeviceInfo, gvcp};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Some(ack) = gvcp::Ack::parse(data) {
        assert!(ack.payload.len() + 8 <= data.len());
        let _ = DeviceInfo::parse(ack.payload);
    }
    // the device side too: the emulator and a camera parse the same headers
    if let Some(cmd) = gvcp::Cmd::parse(data) {
        assert!(cmd.payload.len() + 8 <= data.len());
    }
    let _ = DeviceInfo::parse(data);
});
