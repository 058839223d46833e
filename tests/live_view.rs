//! The live view as an independent client sees it: tests/live_client.py
//! (Python's `websockets`, installed by scripts/setup.sh) connects to the
//! Foxglove WebSocket server of `skyframe replay --live` and of the
//! real-time daemon (`[live] address`), subscribes to the camera image, the
//! annotations and the transforms, decodes every message with the schema the
//! server advertised and finds each one, equal, at the same log time in the
//! MCAP file (read with Python's `mcap` package).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::io::{BufRead, BufReader, Read};
use std::path::Path;
use std::process::{Child, Command, Stdio};

use skyframe_recorder::channels;

const TOPICS: [&str; 3] = [
    channels::CAMERA_IMAGE,
    channels::CAMERA_ANNOTATIONS,
    channels::TRANSFORMS,
];

fn skyframe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
}

/// Reads `child`'s stderr up to the live view's URL line; the rest of
/// stderr is collected by a thread (returned) so the child never blocks.
fn live_url(child: &mut Child) -> (String, std::thread::JoinHandle<String>) {
    let mut stderr = BufReader::new(child.stderr.take().expect("stderr piped"));
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        let read = stderr.read_line(&mut line).expect("read stderr");
        assert!(read > 0, "no live view URL before the end: {seen}");
        seen.push_str(&line);
        if let Some(at) = line.find("ws://") {
            let url = line[at..].split_whitespace().next().unwrap_or_default();
            let rest = std::thread::spawn(move || {
                let mut rest = String::new();
                let _ = stderr.read_to_string(&mut rest);
                rest
            });
            return (url.to_string(), rest);
        }
    }
}

/// Runs the client against `url` until the server closes; its report.
fn watch(url: &str, recording: &Path) -> serde_json::Value {
    let output = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/live_client.py"))
        .arg(url)
        .arg(recording)
        .args(TOPICS)
        .output()
        .expect("python3 (scripts/setup.sh installs websockets and mcap)");
    assert!(
        output.status.success(),
        "live client failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("json report")
}

/// The report's claims: the Foxglove schemas, every received message equal
/// to the recording's at its log time, frames JPEGs of the camera's size in
/// the camera frame, transforms world → body → camera.
fn assert_report(report: &serde_json::Value) {
    let schemas = [
        (channels::CAMERA_IMAGE, "foxglove.CompressedImage"),
        (channels::CAMERA_ANNOTATIONS, "foxglove.ImageAnnotations"),
        (channels::TRANSFORMS, "foxglove.FrameTransforms"),
    ];
    for (topic, schema) in schemas {
        let channel = &report["channels"][topic];
        assert_eq!(channel["schema"], schema, "{topic}");
        assert_eq!(channel["encoding"], "protobuf", "{topic}");
        let entry = &report["topics"][topic];
        let received = entry["received"].as_u64().expect("count");
        println!(
            "{topic}: {received} received, {} equal to the recording",
            entry["matched"]
        );
        assert!(received > 0, "{topic}: nothing received");
        assert_eq!(entry["matched"], entry["received"], "{topic}: {entry}");
        assert_eq!(entry["mismatched"], serde_json::json!([]), "{topic}");
    }
    for image in report["topics"][channels::CAMERA_IMAGE]["facts"]
        .as_array()
        .expect("facts")
    {
        // The simulator renders 856×480 frames (skyframe_sim::render).
        assert_eq!(
            image,
            &serde_json::json!({"format": "jpeg", "frame_id": "camera", "size_px": [856, 480]})
        );
    }
    for tf in report["topics"][channels::TRANSFORMS]["facts"]
        .as_array()
        .expect("facts")
    {
        assert_eq!(
            tf,
            &serde_json::json!({"frames": [["world", "body"], ["body", "camera"]]})
        );
    }
}

/// `skyframe replay --live` serves the recording's own messages, and the
/// replay still checks bit for bit.
#[test]
fn replay_live_serves_the_recordings_messages() {
    let recording = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/recordings/three-people.mcap"
    ));
    let mut replay = skyframe()
        .args(["replay", "--check", "--speed", "4", "--live", "127.0.0.1:0"])
        .arg(recording)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn replay");
    let (url, rest) = live_url(&mut replay);
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let report = watch(&url, recording);
    let mut stdout = String::new();
    replay
        .stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("stdout");
    let status = replay.wait().expect("replay exits");
    let stderr = rest.join().expect("stderr");
    assert!(status.success(), "{stdout}{stderr}");
    println!("{stdout}");
    assert!(
        stdout.contains("every output matches bit for bit"),
        "{stdout}"
    );
    assert_report(&report);
}

/// The real-time daemon with `[live] address` serves what it records, and
/// says how late its frames went out.
#[test]
fn the_daemon_serves_what_it_records() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("skyframe.toml");
    std::fs::write(
        &config,
        format!(
            "[runtime]\ninstance = \"test-live-{}\"\n[mission]\nseed = 3\n[backend]\nscene = \"three-people\"\nframe_every_ticks = 10\n[live]\naddress = \"127.0.0.1:0\"\n",
            std::process::id()
        ),
    )
    .expect("write config");
    let recording = dir.path().join("flight.mcap");
    let mut run = skyframe()
        .args(["run", "--measure-jitter", "6", "--config"])
        .arg(&config)
        .arg("--record")
        .arg(&recording)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn run");
    let (url, rest) = live_url(&mut run);
    // The server closes after the recording is finished, so the client
    // compares with the whole file.
    let report = watch(&url, &recording);
    let mut stdout = String::new();
    run.stdout
        .take()
        .expect("stdout")
        .read_to_string(&mut stdout)
        .expect("stdout");
    let status = run.wait().expect("run exits");
    let stderr = rest.join().expect("stderr");
    assert!(status.success(), "{stdout}{stderr}");
    println!("{stdout}");
    assert!(
        stdout.contains("live frame latency capture -> send: p50"),
        "{stdout}"
    );
    assert_report(&report);
}
