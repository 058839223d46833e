//! Whole-binary test of `skyframe locate`: renders the default marker on a
//! textured floor from a known camera pose (slam-lite's synthetic scene),
//! writes it as PNG, runs the binary and checks its JSON lines.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::Command;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_slam_lite::nalgebra::{Point3, Quaternion, UnitQuaternion};
use skyframe_slam_lite::synthetic::{FloorScene, look_at, write_image};
use skyframe_slam_lite::{CameraModel, MarkerConfig};

#[test]
fn locate_json_reports_the_rendered_camera_pose_and_per_image_errors() {
    let dir = tempfile::tempdir().unwrap();
    let marker = MarkerConfig::default();
    let camera = CameraModel::BEBOP2_STREAM;
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let scene = FloorScene::new(&marker, 4.0, 0.20 / 120.0, &mut rng).unwrap();
    let truth = look_at(
        Point3::new(-1.2, -0.4, 1.0),
        Point3::new(0.0, 0.0, 0.0),
        4.0,
    );
    let view = scene.render(&camera, &truth, 0.6, 2.0, &mut rng).unwrap();
    let image = dir.path().join("view.png");
    write_image(&image, &view).unwrap();
    let missing = dir.path().join("missing.png");

    let output = Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .arg("locate")
        .arg(&image)
        .arg(&missing)
        .arg("--json")
        .output()
        .unwrap();
    // The unreadable image makes the exit status 1, after both lines.
    assert_eq!(output.status.code(), Some(1));
    let stdout = String::from_utf8(output.stdout).unwrap();
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .map(|line| serde_json::from_str(line).unwrap())
        .collect();
    assert_eq!(lines.len(), 2, "{stdout}");

    let found = &lines[0];
    assert_eq!(found["image"], image.display().to_string());
    assert_eq!(found["found"], true);
    let t = &found["world_from_camera"]["translation_m"];
    let position: Vec<f64> = (0..3).map(|i| t[i].as_f64().unwrap()).collect();
    let error_m =
        ((position[0] + 1.2).powi(2) + (position[1] + 0.4).powi(2) + (position[2] - 1.0).powi(2))
            .sqrt();
    assert!(error_m < 0.03, "{position:?}");
    let q = &found["world_from_camera"]["rotation_xyzw"];
    let q: Vec<f64> = (0..4).map(|i| q[i].as_f64().unwrap()).collect();
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(q[3], q[0], q[1], q[2]));
    assert!(rotation.angle_to(&truth.rotation).to_degrees() < 1.0);

    let failed = &lines[1];
    assert_eq!(failed["found"], false);
    assert!(failed["error"].as_str().unwrap().contains("missing.png"));
    let stderr = String::from_utf8(output.stderr).unwrap();
    assert!(stderr.contains("1 of 2 images"), "{stderr}");
}

#[test]
fn locate_rejects_bad_options_with_a_clear_error() {
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_skyframe"))
            .arg("locate")
            .args(args)
            .output()
            .unwrap()
    };
    let unknown = run(&["x.png", "--dictionary", "DICT_9X9_1"]);
    assert!(!unknown.status.success());
    assert!(String::from_utf8_lossy(&unknown.stderr).contains("DICT_9X9_1"));
    let bad_id = run(&["x.png", "--marker-id", "50"]);
    assert!(String::from_utf8_lossy(&bad_id.stderr).contains("marker id 50"));
    let bad_size = run(&["x.png", "--marker-size-m", "NaN"]);
    assert!(String::from_utf8_lossy(&bad_size.stderr).contains("size_m"));
}
