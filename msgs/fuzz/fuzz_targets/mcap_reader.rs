//! The MCAP reader on arbitrary files, strict and recovering: no panic, no unbounded
//! allocation (chunks over 16 MiB are refused); every message it yields belongs to a channel it
//! announced; `verify` runs to an answer.
#![no_main]

use coax_bag::{BagReader, MessageFilter, OpenMode, ReadOptions};
use libfuzzer_sys::fuzz_target;
use std::io::Write;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("coax-fuzz-mcap-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("input.mcap");
    let Ok(mut f) = std::fs::File::create(&path) else { return };
    if f.write_all(data).is_err() {
        return;
    }
    drop(f);
    for mode in [OpenMode::Strict, OpenMode::Recover] {
        let opts = ReadOptions { mode, max_chunk_bytes: 1 << 24 };
        let Ok(r) = BagReader::open_with(&path, &opts) else { continue };
        let channels: Vec<u16> = r.channels().map(|c| c.id).collect();
        for m in r.messages(&MessageFilter::default()).take(10_000) {
            match m {
                Ok(m) => assert!(channels.contains(&m.channel.id), "a message on an unannounced channel"),
                Err(_) => break,
            }
        }
        let _ = r.info();
    }
    let _ = coax_bag::verify(&path, &ReadOptions { mode: OpenMode::Recover, max_chunk_bytes: 1 << 24 });
});
