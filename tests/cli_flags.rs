//! No flag is accepted and ignored (issue 14, finding 5): `--config FILE` used to be accepted by
//! `coax bag play`, `coax bag record` and `coax run` (through the shared node arguments) and read
//! by none of them, so a missing file or a misspelt key still gave exit 0. Now it is a usage error
//! (exit 2) that names the flag, before anything runs.
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn issue14_config_is_not_accepted_where_nothing_reads_it() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec.mcap");
    let (rec, out) = (rec.to_str().unwrap(), dir.path().to_str().unwrap());
    let runs: [&[&str]; 3] = [
        &["bag", "play", "missing.mcap", "--config", "missing.toml"],
        &["bag", "record", "-o", rec, "--duration", "0.2", "--config", "missing.toml"],
        &["run", "--cycles", "1", "--no-publish", "--out", out, "--config", "missing.toml"],
    ];
    for args in runs {
        let o = Command::new(env!("CARGO_BIN_EXE_coax"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args(args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "coax {args:?}: {stderr}");
        assert!(stderr.contains("--config"), "coax {args:?}: {stderr}");
    }
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none(), "nothing was written");
}
