//! Recordings as other tools and crashes see them: Python's `mcap` package
//! (an independent implementation, installed by scripts/setup.sh) reads a
//! `skyframe run` recording and decodes its Foxglove channels, and, for a
//! run with the perception and slam nodes as threads, their status channels
//! (JSON checked against the schema in the file); a daemon killed with
//! SIGKILL mid-flight leaves a file readable up to its last complete chunk;
//! bad configs are rejected listing every error.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use skyframe_msgs::{NodeStatus, Tick};
use skyframe_recorder::{ReadError, RecordingReader, channels};

fn skyframe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
}

fn unique_instance(tag: &str) -> String {
    format!("test-{tag}-{}", std::process::id())
}

fn write_config(dir: &std::path::Path, instance: &str, extra: &str) -> std::path::PathBuf {
    let path = dir.join("skyframe.toml");
    std::fs::write(
        &path,
        format!(
            "[runtime]\ninstance = \"{instance}\"\n[mission]\nseed = 3\n[backend]\nscene = \"three-people\"\nframe_every_ticks = 10\n[recorder]\nchunk_size_bytes = 16384\n{extra}"
        ),
    )
    .expect("write config");
    path
}

/// `skyframe run --lockstep --config CONFIG`, to its end.
fn run_lockstep(config: &std::path::Path) -> std::process::Output {
    skyframe()
        .args(["run", "--lockstep", "--config"])
        .arg(config)
        .output()
        .expect("run skyframe")
}

/// A whole lockstep mission ends with its outcome line: the photo, where,
/// and the landing at home; exit 0.
#[test]
fn a_whole_run_ends_with_its_photo_and_exit_0() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), &unique_instance("outcome"), "");
    let output = run_lockstep(&config);
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let last = stdout.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("photo taken at ") && last.contains(" m; landed at home at "),
        "{stdout}"
    );
}

/// A mission that gives up says so as the mission's doing, not as a
/// failsafe's or an operator's: with `[mission] max_mission_s = 8` (this
/// test is about that cap) the search is cut short, the drone lands where it
/// is, and the run says why there is no photo and exits 3.
#[test]
fn a_mission_that_gives_up_says_why_and_exits_3() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), &unique_instance("gives-up"), "");
    let text = std::fs::read_to_string(&config).expect("read config");
    std::fs::write(
        &config,
        text.replacen("seed = 3\n", "seed = 3\nmax_mission_s = 8.0\n", 1),
    )
    .expect("write config");
    let output = run_lockstep(&config);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains(
            "skyframe: no photo (timeout); the mission gave up at 8.0 s and landed where it was, down at "
        ),
        "{stderr}"
    );
    assert!(
        !stderr.contains("operator") && !stderr.contains("landed by the failsafe"),
        "{stderr}"
    );
}

/// A run `--max-ticks` stopped before its photo: it says so and exits 3
/// (no photo), and nothing else went wrong.
fn assert_cut_short(output: &std::process::Output) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("skyframe: no photo; ") && stderr.contains("the run stopped at"),
        "{stderr}"
    );
}

/// Runs tests/mcap_reader.py on `recording`; its JSON report.
fn python_report(recording: &std::path::Path) -> serde_json::Value {
    let output = Command::new("python3")
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/mcap_reader.py"))
        .arg(recording)
        .output()
        .expect("python3 (scripts/setup.sh installs the mcap package)");
    assert!(
        output.status.success(),
        "python reader failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("json")
}

/// `skyframe replay --check` on `recording` passes all `ticks`.
fn assert_replays(recording: &std::path::Path, ticks: u64) {
    let replay = skyframe()
        .args(["replay", "--check"])
        .arg(recording)
        .output()
        .expect("replay");
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let stdout = String::from_utf8_lossy(&replay.stdout);
    assert!(
        stdout.contains(&format!("replayed {ticks} ticks")),
        "{stdout}"
    );
}

#[test]
fn python_mcap_reads_the_foxglove_channels() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), &unique_instance("python"), "");
    let recording = dir.path().join("flight.mcap");
    let output = skyframe()
        .args(["run", "--lockstep", "--max-ticks", "300", "--config"])
        .arg(&config)
        .arg("--record")
        .arg(&recording)
        .output()
        .expect("run skyframe");
    assert_cut_short(&output);
    // The summary beside the recording says what the run did.
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("flight-summary.json")).expect("summary"),
    )
    .expect("summary json");
    assert_eq!(summary["ticks"], 300, "{summary}");
    assert_eq!(summary["photo_taken"], false, "{summary}");
    assert_eq!(summary["photos"], serde_json::json!([]), "{summary}");
    assert!(
        summary["outcome"]
            .as_str()
            .is_some_and(|o| o.contains("the run stopped at")),
        "{summary}"
    );
    assert!(
        String::from_utf8_lossy(&output.stdout).contains("summary: "),
        "{output:?}"
    );

    let report = python_report(&recording);
    let channel = |topic: &str| report["channels"][topic].clone();
    for (topic, schema) in [
        (channels::CAMERA_IMAGE, "foxglove.CompressedImage"),
        (channels::CAMERA_ANNOTATIONS, "foxglove.ImageAnnotations"),
        (channels::TRANSFORMS, "foxglove.FrameTransforms"),
        (channels::SCENE, "foxglove.SceneUpdate"),
        (channels::LOG, "foxglove.Log"),
    ] {
        assert_eq!(channel(topic)["schema"], schema, "{topic}: {report}");
        assert!(
            channel(topic)["count"].as_u64().unwrap_or(0) > 0,
            "{topic}: {report}"
        );
    }
    assert_eq!(channel(channels::CAMERA_IMAGE)["fields"]["format"], "jpeg");
    assert_eq!(channel(channels::CAMERA_IMAGE)["fields"]["jpeg"], "ffd8");
    assert_eq!(
        channel(channels::TRANSFORMS)["fields"]["frames"],
        serde_json::json!([["world", "body"], ["body", "camera"]])
    );
    assert_eq!(channel(channels::LOOP_INPUTS)["count"], 300);
    assert_eq!(channel(channels::LOOP_OUTPUTS)["count"], 300);
    assert_eq!(
        report["metadata"],
        serde_json::json!(["skyframe.config", "skyframe.recording"])
    );
    // No node ran in lockstep: their status channels are declared, empty.
    for topic in [channels::PERCEPTION_STATUS, channels::SLAM_STATUS] {
        assert_eq!(channel(topic)["schema"], "skyframe.NodeStatus", "{report}");
        assert_eq!(channel(topic)["count"], 0, "{report}");
    }

    // And skyframe's own replay agrees with the file.
    assert_replays(&recording, 300);
}

#[test]
fn a_run_with_node_threads_records_their_status() {
    const TICKS: u64 = 120;
    const FRAME_EVERY_TICKS: u64 = 10;
    let dir = tempfile::tempdir().expect("tempdir");
    // The Haar cascade finds the sim's people (HOG does not); the slam node
    // runs on its defaults (it need not find the marker to count frames).
    let config = write_config(
        dir.path(),
        &unique_instance("status"),
        "[perception]\nenabled = true\ndetector = \"cascade\"\npath = \"/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml\"\n[slam]\nenabled = true\n",
    );
    let recording = dir.path().join("flight.mcap");
    let output = skyframe()
        .args(["run", "--max-ticks", &TICKS.to_string(), "--config"])
        .arg(&config)
        .arg("--record")
        .arg(&recording)
        .output()
        .expect("run skyframe");
    assert_cut_short(&output);
    // The sim renders a frame on ticks 0, 10, 20, ...
    let frames_rendered = TICKS.div_ceil(FRAME_EVERY_TICKS);
    let last_tick_ns = Tick::at_index(TICKS - 1).t_ns;

    let report = python_report(&recording);
    for topic in [channels::PERCEPTION_STATUS, channels::SLAM_STATUS] {
        let channel = &report["channels"][topic];
        assert_eq!(
            channel["schema"], "skyframe.NodeStatus",
            "{topic}: {report}"
        );
        assert_eq!(channel["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(channel["encoding"], "json", "{topic}");
        assert!(
            channel["count"].as_u64().unwrap_or(0) > 0,
            "{topic}: {report}"
        );
        assert_eq!(channel["fields"]["counters_nondecreasing"], true, "{topic}");
        assert_eq!(channel["fields"]["log_times_increasing"], true, "{topic}");
        let last = &channel["fields"]["last"];
        let count = |name: &str| last[name].as_u64().expect(name);
        let received = count("frames_received");
        assert!(
            (1..=frames_rendered).contains(&received),
            "{topic}: {received} of {frames_rendered} frames: {last}"
        );
        if topic == channels::PERCEPTION_STATUS {
            // Every result or drop was a frame received (some may be in flight).
            assert!(
                count("results_published") + count("frames_dropped") <= received,
                "{topic}: {last}"
            );
        } else {
            // slam-lite also publishes a dead-reckoned pose at a telemetry
            // sample when its last pose is older than
            // `nodes::slam::PREDICTION_AFTER_MS` (frames here come at 3 Hz).
            assert!(count("results_published") >= 1, "{topic}: {last}");
        }
        assert_eq!(count("frame_errors"), 0, "{topic}: {last}");
        assert!(
            (1..=last_tick_ns).contains(&count("t_ns")),
            "{topic}: {last}"
        );
    }

    // skyframe's own reader: each status sits at a tick's time, at most one
    // per tick and node, and differs from the one before.
    let mut tick_times = std::collections::BTreeSet::new();
    let mut statuses: std::collections::BTreeMap<String, Vec<(u64, NodeStatus)>> =
        Default::default();
    for message in RecordingReader::open(&recording).expect("open") {
        let message = message.expect("message");
        match &*message.channel.topic {
            channels::LOOP_INPUTS => {
                tick_times.insert(message.log_time_ns);
            }
            topic @ (channels::PERCEPTION_STATUS | channels::SLAM_STATUS) => {
                let status: NodeStatus = serde_json::from_slice(&message.data).expect("status");
                statuses
                    .entry(topic.to_string())
                    .or_default()
                    .push((message.log_time_ns, status));
            }
            _ => {}
        }
    }
    assert_eq!(tick_times.len() as u64, TICKS);
    assert_eq!(statuses.len(), 2, "{statuses:?}");
    for (topic, recorded) in &statuses {
        for pair in recorded.windows(2) {
            let ((t0, s0), (t1, s1)) = (pair[0], pair[1]);
            assert!(t0 < t1, "{topic}: two statuses at {t0}, {t1}");
            assert_ne!(s0, s1, "{topic}: an unchanged status written twice");
            assert!(s1.frames_received >= s0.frames_received, "{topic}");
        }
        for (t_ns, _) in recorded {
            assert!(
                tick_times.contains(t_ns),
                "{topic}: {t_ns} is no tick's time"
            );
        }
    }

    // The status channels are not part of the loop's snapshot: the
    // recording replays bit for bit.
    assert_replays(&recording, TICKS);
}

#[test]
fn a_killed_daemon_leaves_a_readable_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(dir.path(), &unique_instance("kill"), "");
    let recording = dir.path().join("killed.mcap");
    let mut child = skyframe()
        .args(["run", "--config"])
        .arg(&config)
        .arg("--record")
        .arg(&recording)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn skyframe run");
    // Real time: wait until a few chunks are on disk, then SIGKILL.
    let started = Instant::now();
    while std::fs::metadata(&recording).map(|m| m.len()).unwrap_or(0) < 100_000 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "recording never grew"
        );
        assert!(
            child.try_wait().expect("wait").is_none(),
            "daemon exited early"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("reap");

    let mut ticks = Vec::new();
    let mut end = None;
    for message in RecordingReader::open(&recording).expect("open") {
        match message {
            Ok(message) if &*message.channel.topic == channels::LOOP_INPUTS => {
                let inputs: skyframe_msgs::LoopInputs = message.decode_exact().expect("inputs");
                ticks.push(inputs.tick.index);
            }
            Ok(_) => {}
            Err(error) => {
                end = Some(error);
                break;
            }
        }
    }
    assert!(matches!(end, Some(ReadError::Truncated { .. })), "{end:?}");
    assert!(!ticks.is_empty());
    assert_eq!(
        ticks,
        (0..ticks.len() as u64).collect::<Vec<_>>(),
        "ticks are a gapless prefix"
    );

    // Replay says where it broke and fails.
    let replay = skyframe()
        .args(["replay", "--check"])
        .arg(&recording)
        .output()
        .expect("replay");
    assert!(!replay.status.success());
    let stderr = String::from_utf8_lossy(&replay.stderr);
    assert!(
        stderr.contains("truncated") && stderr.contains("byte"),
        "{stderr}"
    );
}

#[test]
fn bad_configs_are_rejected_with_every_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(
        dir.path(),
        "bad name",
        "jpeg_quality = 0\n[search]\nmax_observations = 0\n",
    );
    let output = skyframe()
        .args(["run", "--lockstep", "--config"])
        .arg(&config)
        .output()
        .expect("run");
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    for needle in ["instance", "jpeg_quality", "[search]", "3 config error(s)"] {
        assert!(stderr.contains(needle), "{needle} missing from: {stderr}");
    }
}
