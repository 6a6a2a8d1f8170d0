//! A device description as read from the camera's first URL: zipped or plain, it must parse or
//! be refused, never panic (the XML is the camera's, not ours).
#![no_main]

use coax_gige::telegenic::genicam;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = genicam::parse_xml(text);
    }
    if let Ok(unzipped) = genicam::unzip(data)
        && let Ok(text) = std::str::from_utf8(&unzipped)
    {
        let _ = genicam::parse_xml(text);
    }
});
