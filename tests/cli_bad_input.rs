//! Whole-binary tests of flags that used to panic on an extreme value: each is
//! now rejected with a one-line reason naming the flag and its range, before
//! anything is flown or replayed.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::{Command, Output};

fn skyframe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("the skyframe binary runs")
}

/// Asserts a failure, not a panic, with one line on stderr that contains every `needle`.
fn assert_fails_with(output: &Output, needles: &[&str]) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "should fail; stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "panicked: {stderr}");
    assert_eq!(
        stderr.lines().count(),
        1,
        "one-line reason expected: {stderr}"
    );
    for needle in needles {
        assert!(stderr.contains(needle), "{needle:?} not in: {stderr}");
    }
}

#[test]
fn replay_rejects_a_speed_outside_its_range() {
    // 1e-300 overflowed `Duration::from_secs_f64` at the second tick of a real recording.
    for speed in ["1e-300", "1e300"] {
        let output = skyframe(&["replay", "recordings/three-people.mcap", "--speed", speed]);
        assert_fails_with(&output, &["--speed", "[1e-6, 1e6]"]);
    }
}

#[test]
fn run_rejects_a_measure_jitter_outside_its_range() {
    // u64::MAX seconds overflowed the tick count (seconds × 30) after the config loaded.
    let output = skyframe(&[
        "run",
        "--config",
        "config/skyframe.toml",
        "--measure-jitter",
        &u64::MAX.to_string(),
    ]);
    assert_fails_with(&output, &["--measure-jitter", "1..=86400"]);
}

#[test]
fn sim_rejects_an_unknown_link() {
    let output = skyframe(&[
        "sim",
        "--link",
        "wifi",
        "--out",
        env!("CARGO_TARGET_TMPDIR"),
    ]);
    assert_fails_with(&output, &["--link", "drone", "exact"]);
}

#[test]
fn sim_rejects_an_unknown_pose_source() {
    let output = skyframe(&["sim", "--pose", "gps", "--out", env!("CARGO_TARGET_TMPDIR")]);
    assert_fails_with(&output, &["--pose", "modelled", "slam"]);
}
