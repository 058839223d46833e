//! `skyframe node perception` and `skyframe node slam` as separate
//! processes: each joins the test's bus instance (given by `--instance`,
//! overriding the config), answers the frames the test publishes (people in
//! rendered sim frames; the marker in a slam-lite floor render), publishes
//! its status, and exits cleanly on SIGTERM with a summary. Bad invocations
//! fail before joining any bus, naming what is wrong.
//!
//! The detector is the Haar full-body cascade: OpenCV's HOG finds few of
//! the sim renderer's people (see crates/runtime/tests/rendered_people.rs).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use skyframe_msgs::{CameraFrameHeader, Detections, NodeStatus, topics};
use skyframe_perception::Detection;
use skyframe_perception::eval::match_frame;
use skyframe_runtime::bus::{Bus, Latest};
use skyframe_sim::Scene;
use skyframe_sim::camera::{CameraPose, Intrinsics};

fn skyframe() -> Command {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
}

fn write_config(dir: &Path, perception: &str) -> std::path::PathBuf {
    write_table(dir, "perception", perception)
}

fn write_table(dir: &Path, name: &str, table: &str) -> std::path::PathBuf {
    let path = dir.join("skyframe.toml");
    let text = format!("[runtime]\ninstance = \"not-the-test-instance\"\n[{name}]\n{table}\n");
    std::fs::write(&path, text).expect("write config");
    path
}

const CASCADE: &str =
    "detector = \"cascade\"\npath = \"/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml\"";

fn boxes(detections: &Detections) -> Vec<Detection> {
    detections.boxes().iter().map(Detection::from).collect()
}

fn stderr_of(child: &mut Child) -> String {
    let mut text = String::new();
    if let Some(stderr) = child.stderr.as_mut() {
        let _ = stderr.read_to_string(&mut text);
    }
    text
}

#[test]
fn a_perception_process_serves_the_test_instance_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_config(
        dir.path(),
        &format!("enabled = true\nrun_as = \"process\"\n{CASCADE}"),
    );
    let instance = format!("test-node-process-{}", std::process::id());
    let mut child = skyframe()
        .args(["node", "perception", "--config"])
        .arg(&config)
        .args(["--instance", &instance])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start skyframe node");

    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut detections: Latest<Detections> = bus.subscriber(topics::DETECTIONS).expect("sub");
    let mut status: Latest<NodeStatus> = bus.subscriber(topics::PERCEPTION_STATUS).expect("sub");
    let scene = Scene::builtin("three-people").expect("scene");
    let pose = CameraPose {
        position_world_m: [0.0, 0.0, 1.2],
        yaw_rad: std::f64::consts::FRAC_PI_2,
        tilt_rad: 0.0,
    };
    let truth = skyframe_sim::truth::true_detections(&scene, &Intrinsics::BEBOP2, &pose);

    // The process needs a moment to start; history is off, so keep sending
    // (each frame with a new capture time) until a result comes back. The
    // bound only turns a hang into a failure.
    let mut found = None;
    for k in 1..=1200_u64 {
        if let Some(exit) = child.try_wait().expect("poll child") {
            panic!(
                "skyframe node exited early ({exit}): {}",
                stderr_of(&mut child)
            );
        }
        let frame = skyframe_sim::render::render(&scene, &pose, &Intrinsics::BEBOP2, k);
        frames
            .publish(
                CameraFrameHeader {
                    t_ns: k,
                    width_px: frame.width_px,
                    height_px: frame.height_px,
                    damaged_mbs: Default::default(),
                },
                &frame.bgr,
            )
            .expect("publish");
        std::thread::sleep(Duration::from_millis(100));
        if let Some(d) = detections.newest().expect("receive") {
            found = Some((k, d));
            break;
        }
    }
    let (sent, found) = found.expect("no detections from the node process");
    assert!(
        (1..=sent).contains(&found.t_ns),
        "detections carry the capture time of a frame sent ({} of 1..={sent})",
        found.t_ns
    );
    let counts = match_frame(&boxes(&truth), &boxes(&found));
    assert_eq!((counts.found, counts.false_positives), (3, 0), "{found:?}");
    let node_status = status
        .newest()
        .expect("receive")
        .expect("the node publishes its status");
    assert!(node_status.results_published >= 1, "{node_status:?}");
    assert_eq!(node_status.frame_errors, 0);

    let stdout = stop_and_summary(child);
    assert!(
        stdout.contains(&format!("perception on instance {instance}:"))
            && stdout.contains("results published"),
        "{stdout}"
    );
}

#[test]
fn a_node_the_config_does_not_hand_to_a_process_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (table, expected) in [
        ("enabled = true", "run_as = \"process\""),
        (
            "enabled = true\nrun_as = \"process\"\ndetector = \"cascade\"\npath = \"/no/such.xml\"",
            "/no/such.xml",
        ),
        (
            "enabled = true\nrun_as = \"process\"\nwin_stride = 8",
            "win_stride",
        ),
    ] {
        let config = write_config(dir.path(), table);
        let output = skyframe()
            .args(["node", "perception", "--config"])
            .arg(&config)
            .output()
            .expect("run");
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert_eq!(output.status.code(), Some(1), "{table}: {stderr}");
        assert!(stderr.contains(expected), "{table}: {stderr}");
    }
    let output = skyframe()
        .args(["node", "mapping", "--config", "x.toml"])
        .output()
        .expect("run");
    assert_eq!(output.status.code(), Some(2), "clap rejects unknown names");
}

fn stop_and_summary(child: Child) -> String {
    let killed = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    let output = child.wait_with_output().expect("wait");
    assert!(
        output.status.success(),
        "exit {}: {}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

#[test]
fn a_slam_process_reports_the_marker_pose_on_the_test_instance() {
    use rand::SeedableRng;
    use skyframe_msgs::{Pose, TrackingState};
    use skyframe_slam_lite::nalgebra::Point3;
    use skyframe_slam_lite::synthetic::{FloorScene, look_at, write_image};
    use skyframe_slam_lite::{CameraModel, MarkerConfig};

    let dir = tempfile::tempdir().expect("tempdir");
    let config = write_table(dir.path(), "slam", "enabled = true\nrun_as = \"process\"");
    let instance = format!("test-node-slam-{}", std::process::id());
    let mut child = skyframe()
        .args(["node", "slam", "--config"])
        .arg(&config)
        .args(["--instance", &instance])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start skyframe node");

    // A view of the marker from 2 m, as a BGR frame (through a PNG, which
    // reads back as BGR).
    let camera = CameraModel::BEBOP2_STREAM;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let marker = MarkerConfig::default();
    let scene = FloorScene::new(&marker, 4.0, 1.0 / 600.0, &mut rng).expect("scene");
    let world_from_camera = look_at(Point3::new(0.3, -1.3, 1.5), Point3::new(0.0, 0.0, 0.0), 0.0);
    let gray = scene
        .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
        .expect("render");
    let png = dir.path().join("view.png");
    write_image(&png, &gray).expect("png");
    let frame = skyframe_perception::Frame::read_image(&png).expect("read");
    let bgr = frame.bgr_bytes().expect("bytes").to_vec();
    let expected = world_from_camera * camera.body_from_camera().inverse();

    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut poses: Latest<Pose> = bus.subscriber(topics::POSE).expect("sub");
    let mut found = None;
    // The camera holds still; each frame gets a new capture time, 33 ms on.
    for k in 1..=1200_u64 {
        if let Some(exit) = child.try_wait().expect("poll child") {
            panic!(
                "skyframe node exited early ({exit}): {}",
                stderr_of(&mut child)
            );
        }
        frames
            .publish(
                CameraFrameHeader {
                    t_ns: k * 33_333_333,
                    width_px: 856,
                    height_px: 480,
                    damaged_mbs: Default::default(),
                },
                &bgr,
            )
            .expect("publish");
        std::thread::sleep(Duration::from_millis(50));
        if let Some(pose) = poses.newest().expect("receive") {
            found = Some(pose);
            break;
        }
    }
    let pose = found.expect("no pose from the node process");
    assert_eq!(pose.tracking(), Some(TrackingState::Tracking), "{pose:?}");
    let t = expected.translation.vector;
    let error_m = (0..3)
        .map(|i| (pose.world_from_body_translation_m[i] - t[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(error_m < 0.03, "position off by {error_m} m: {pose:?}");
    let stdout = stop_and_summary(child);
    assert!(
        stdout.contains(&format!("slam on instance {instance}:")),
        "{stdout}"
    );
}
