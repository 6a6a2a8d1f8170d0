//! A GVSP datagram from the network (what the stream socket reads): the packet header and an
//! image leader never panic, and an accepted packet's data lies inside the datagram.
#![no_main]

use coax_gige::telegenic::gige::proto::gvsp;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Some(p) = gvsp::GvspView::parse(data) {
        assert!(p.data.len() <= data.len());
        let _ = gvsp::ImageLeader::parse(p.data);
    }
    let _ = gvsp::ImageLeader::parse(data);
});
