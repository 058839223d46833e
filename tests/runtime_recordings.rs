//! The committed recordings under recordings/: each reads to its end, its
//! snapshots drive today's loop logic without error, and — the determinism
//! check — today's logic reproduces its outputs bit for bit. When an
//! algorithm change is intended, regenerate with the command in the
//! recording's .toml and commit the new file.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::Command;

#[test]
fn committed_recordings_replay_bit_for_bit() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/recordings");
    let mut checked = 0;
    for entry in std::fs::read_dir(dir).expect("recordings/") {
        let path = entry.expect("entry").path();
        if path.extension().is_none_or(|e| e != "mcap") {
            continue;
        }
        assert!(
            std::fs::metadata(&path).expect("size").len() <= 5 * 1024 * 1024,
            "{} is over 5 MB",
            path.display()
        );
        let output = Command::new(env!("CARGO_BIN_EXE_skyframe"))
            .args(["replay", "--check"])
            .arg(&path)
            .output()
            .expect("run skyframe replay");
        assert!(
            output.status.success(),
            "{} no longer replays bit for bit (regenerate it with the command in its .toml if the change is intended): {}",
            path.display(),
            String::from_utf8_lossy(&output.stderr)
        );
        checked += 1;
    }
    assert!(checked >= 1, "no recording under recordings/");
}
