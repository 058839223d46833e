use super::*;
use crate::synthetic::{RoomScene, look_at};
use crate::{MarkerConfig, MarkerLocator};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The camera's true pose `s_m` along a path along +x at ~1.3 m height,
/// 1.6 m from the marker's row, looking across the room and down, with a
/// gentle yaw, height and roll sway; the marker is in view for about the
/// first 1.5 m.
pub(crate) fn path_pose(s_m: f64) -> Isometry3<f64> {
    let eye = Point3::new(-0.9 + s_m, -1.6, 1.3 + 0.1 * (s_m * 2.0).sin());
    let yaw = 0.25 * (s_m * 1.7).sin();
    let target = eye + Vector3::new(yaw.sin(), yaw.cos(), -0.75);
    look_at(eye, target, 3.0 * (s_m * 2.3).sin())
}

/// Runs VO along the path with the marker used for the first 1.2 m
/// only; returns (error at the end, path length since the last
/// marker frame, max error) in metres.
fn drift_run_with(seed: u64, config: VoConfig) -> (f64, f64, f64) {
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
    let locator = MarkerLocator::new(marker, camera).unwrap();
    let mut vo = VisualOdometry::new(config, camera).unwrap();
    let step_m = 0.04;
    let steps = 118;
    const MARKER_PATH_M: f64 = 1.2;
    let mut last_marker_step = 0;
    let mut end_error = f64::NAN;
    let mut max_error: f64 = 0.0;
    for i in 0..=steps {
        let truth = path_pose(i as f64 * step_m);
        let image = scene.render(&camera, &truth, 0.8, 3.0, &mut rng).unwrap();
        // The marker anchors the first MARKER_PATH_M, then is ignored.
        let fix = if i as f64 * step_m <= MARKER_PATH_M {
            locator.locate(&image).unwrap().map(|f| f.world_from_camera)
        } else {
            None
        };
        if fix.is_some() {
            last_marker_step = i;
        }
        let marker_gone = i as f64 * step_m > MARKER_PATH_M;
        let out = vo.process(&image, fix, None).unwrap();
        if let Some(pose) = out.world_from_camera {
            let error = (pose.translation.vector - truth.translation.vector).norm();
            end_error = if i == steps { error } else { f64::NAN };
            if marker_gone {
                max_error = max_error.max(error);
            }
        }
    }
    let travelled_m: f64 = (last_marker_step..steps)
        .map(|i| {
            (path_pose((i + 1) as f64 * step_m).translation.vector
                - path_pose(i as f64 * step_m).translation.vector)
                .norm()
        })
        .sum();
    (end_error, travelled_m, max_error)
}

fn drift_run(seed: u64) -> (f64, f64, f64) {
    drift_run_with(seed, VoConfig::default())
}

/// VO alone over 1.2 m (the marker for the first 0.6 m): two runs give
/// bit-identical poses, and they differ from a run without the bundle
/// adjustment (so it ran and moved them).
#[test]
fn vo_poses_with_bundle_adjustment_are_bit_identical_across_runs() {
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
    let locator = MarkerLocator::new(marker, camera).unwrap();
    let frames: Vec<(Mat, Option<Isometry3<f64>>)> = (0..30u32)
        .map(|i| {
            let s_m = f64::from(i) * 0.04;
            let image = scene
                .render(&camera, &path_pose(s_m), 0.8, 3.0, &mut rng)
                .unwrap();
            let fix = (s_m <= 0.6)
                .then(|| locator.locate(&image).unwrap().map(|f| f.world_from_camera))
                .flatten();
            (image, fix)
        })
        .collect();
    let run = |config: VoConfig| {
        let mut vo = VisualOdometry::new(config, camera).unwrap();
        frames
            .iter()
            .map(|(image, fix)| vo.process(image, *fix, None).unwrap())
            .collect::<Vec<_>>()
    };
    let first = run(VoConfig::default());
    assert!(
        first[20..]
            .iter()
            .all(|out| out.world_from_camera.is_some()),
        "{first:?}"
    );
    assert_eq!(first, run(VoConfig::default()));
    let without = run(VoConfig {
        ba_window_keyframes: 0,
        ..VoConfig::default()
    });
    assert_ne!(first, without);
}

/// The target: 5 % of the distance, on every one of the five
/// room textures (seeds 11-15; docs/slam-lite.md has the figures).
#[test]
fn vo_drift_over_3m_without_the_marker_within_5_percent() {
    let runs: Vec<(u64, f64, f64, f64)> = [11, 12, 13, 14, 15]
        .into_iter()
        .map(|seed| {
            let (end_error_m, travelled_m, max_error_m) = drift_run(seed);
            eprintln!(
                "seed {seed}: VO without the marker: {travelled_m:.2} m travelled, end error {end_error_m:.4} m = {:.2} %, max {max_error_m:.4} m",
                100.0 * end_error_m / travelled_m
            );
            (seed, end_error_m, travelled_m, max_error_m)
        })
        .collect();
    for (seed, end_error_m, travelled_m, _) in runs {
        assert!(travelled_m >= 3.0, "seed {seed}: {travelled_m}");
        assert!(
            end_error_m <= 0.05 * travelled_m,
            "seed {seed}: {end_error_m} over {travelled_m}"
        );
    }
}
