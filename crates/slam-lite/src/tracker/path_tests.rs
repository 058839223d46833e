use super::tests::{bgr, blank, position_sigma_m};
use super::*;
use crate::synthetic::{RoomScene, look_at};
use crate::vo::tests::path_pose;
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FRAME_NS: u64 = 33_333_333;

/// The VO path tests' room (seeded), the camera fixed to the airframe
/// (the views pitch the body to see the floor) and a tracker that
/// leaves the marker from 2.2 m.
fn path_setup() -> (CameraModel, RoomScene, PoseTracker, ChaCha8Rng) {
    let camera = CameraModel {
        stabilised: false,
        ..CameraModel::BEBOP2_STREAM
    };
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
    let config = PoseTrackerConfig {
        marker_max_distance_m: 2.2,
        ..PoseTrackerConfig::default()
    };
    let tracker = PoseTracker::new(config, camera, marker).unwrap();
    (camera, scene, tracker, rng)
}

/// Frame `frame` of a path test, at arclength `s_m`: its time, the
/// camera's and the body's true poses; the true path's telemetry is
/// pushed on every sixth frame (5 Hz). `previous_world_from_camera` is
/// the camera's pose a frame before, and becomes this one's.
fn path_frame(
    tracker: &mut PoseTracker,
    camera: &CameraModel,
    frame: u64,
    s_m: f64,
    previous_world_from_camera: &mut Isometry3<f64>,
) -> (u64, Isometry3<f64>, Isometry3<f64>) {
    let t_ns = frame * FRAME_NS;
    let world_from_camera = path_pose(s_m);
    let world_from_body = world_from_camera * camera.body_from_camera().inverse();
    if frame.is_multiple_of(6) {
        let msg = path_telemetry(
            t_ns,
            &world_from_camera,
            previous_world_from_camera,
            &world_from_body,
        );
        tracker.push_telemetry(&msg).unwrap();
    }
    *previous_world_from_camera = world_from_camera;
    (t_ns, world_from_camera, world_from_body)
}

/// Telemetry of the true path at `t_ns`: the world velocity from the
/// camera's last frame step (heading frame = world frame here), the
/// body's height and attitude.
fn path_telemetry(
    t_ns: u64,
    world_from_camera: &Isometry3<f64>,
    previous_world_from_camera: &Isometry3<f64>,
    world_from_body: &Isometry3<f64>,
) -> TelemetryMsg {
    let velocity = (world_from_camera.translation.vector
        - previous_world_from_camera.translation.vector)
        / (FRAME_NS as f64 / 1e9);
    let (roll, pitch, yaw) = world_from_body.rotation.euler_angles();
    TelemetryMsg {
        roll_rad: roll as f32,
        pitch_rad: -pitch as f32,
        yaw_rad: yaw as f32,
        velocity_world_m_s: [velocity.x as f32, velocity.y as f32, velocity.z as f32],
        altitude_m: world_from_body.translation.z as f32,
        flying_state: 3,
        ..TelemetryMsg::measured_at(t_ns)
    }
}

/// The frame's picture while `live` (kept in `frozen`), else the last
/// live one again: a stalled or concealed stream.
fn freeze_after(live: bool, frozen: &mut Option<Mat>, render: impl FnOnce() -> Mat) -> Mat {
    if live || frozen.is_none() {
        let image = render();
        *frozen = Some(image.clone());
        image
    } else {
        frozen.clone().unwrap()
    }
}

/// Out along the VO test path until the marker is far out of use, and
/// back: VO carries the pose in between, the marker re-anchors it on return.
#[test]
fn vo_carries_the_pose_without_the_marker_and_the_marker_re_anchors_it() {
    let (camera, scene, mut tracker, mut rng) = path_setup();
    let body_from_camera = camera.body_from_camera();
    let step_m = 0.05;
    let out_steps = 56;
    let arclength: Vec<f64> = (0..=out_steps)
        .chain((0..out_steps).rev())
        .map(|i| f64::from(i) * step_m)
        .collect();
    let mut vo_frames = 0;
    let mut worst_vo_error_m: f64 = 0.0;
    let mut returned = None;
    let mut previous_source = None;
    let mut previous_truth = path_pose(0.0);
    let mut path_since_marker_m = 0.0;
    let mut previous_body_m = (previous_truth * body_from_camera.inverse())
        .translation
        .vector;
    for (frame, &s_m) in arclength.iter().enumerate() {
        let (t_ns, world_from_camera, truth) = path_frame(
            &mut tracker,
            &camera,
            frame as u64,
            s_m,
            &mut previous_truth,
        );
        let image = scene
            .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
            .unwrap();
        let pose = tracker.track(t_ns, &image).unwrap();
        let error_m = (pose.world_from_body.translation.vector - truth.translation.vector).norm();
        if pose.source == PoseSource::Marker {
            path_since_marker_m = 0.0;
        } else {
            path_since_marker_m += (truth.translation.vector - previous_body_m).norm();
        }
        previous_body_m = truth.translation.vector;
        if pose.source == PoseSource::VisualOdometry {
            vo_frames += 1;
            worst_vo_error_m = worst_vo_error_m.max(error_m);
            // VO's drift is a floor under the reported sigma (its path
            // is close to the true one).
            let sigma_m = pose.covariance_diag[0].max(pose.covariance_diag[1]).sqrt();
            let floor_m =
                0.9 * PoseTrackerConfig::default().vo_drift_fraction * path_since_marker_m;
            assert!(
                sigma_m >= floor_m,
                "frame {frame}: sigma {sigma_m} < {floor_m}"
            );
            assert_ne!(pose.state, TrackingState::Lost, "frame {frame}");
        }
        if frame > out_steps as usize
            && pose.source == PoseSource::Marker
            && previous_source == Some(PoseSource::VisualOdometry)
        {
            returned = Some((frame, error_m, pose));
        }
        previous_source = Some(pose.source);
    }
    let (frame, error_m, pose) = returned.expect("the marker came back into use");
    eprintln!(
        "{vo_frames} VO frames, worst fused error without the marker {worst_vo_error_m:.4} m; \
         marker back at frame {frame}: error {error_m:.4} m"
    );
    assert!(vo_frames >= 40, "{vo_frames}");
    assert!(worst_vo_error_m < 0.15, "{worst_vo_error_m}");
    assert!(error_m < 0.03, "{error_m}");
    assert_eq!(pose.state, TrackingState::Tracking);
}

/// The video freezes (the same picture again and again, as a stalled
/// or concealed stream gives) while the telemetry says the drone flies
/// on at 1.5 m/s: VO's map holds its pose still, and only its motion
/// against the telemetry's dead reckoning shows it. Its poses are
/// refused, and the estimate follows the telemetry. (Without the check,
/// a 1 m freeze at 0.5 m/s left the estimate behind at `Tracking`,
/// 1.05 m off at a sigma of 0.025 m.) The slow version is the test
/// after this one.
#[test]
fn a_vo_map_that_holds_still_while_the_telemetry_flies_is_refused() {
    let (camera, scene, mut tracker, mut rng) = path_setup();
    // 0.05 m per frame (1.5 m/s) along the path: out (VO takes over
    // from the marker), then on with the picture frozen.
    let flown_steps = 50;
    let frozen_steps = 30;
    let step_m = 0.05;
    let mut frozen_image = None;
    let mut previous_truth = path_pose(0.0);
    let (mut vo_before, mut refused_frozen, mut used_frozen) = (0, 0, 0);
    let mut last = None;
    for frame in 0..flown_steps + frozen_steps {
        let (t_ns, world_from_camera, truth) = path_frame(
            &mut tracker,
            &camera,
            frame as u64,
            f64::from(frame) * step_m,
            &mut previous_truth,
        );
        let image = freeze_after(frame < flown_steps, &mut frozen_image, || {
            scene
                .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
                .unwrap()
        });
        let pose = tracker.track(t_ns, &image).unwrap();
        if frame < flown_steps {
            if pose.source == PoseSource::VisualOdometry {
                vo_before += 1;
            }
        } else if pose.vo_rejected {
            refused_frozen += 1;
        } else if pose.source == PoseSource::VisualOdometry {
            used_frozen += 1;
        }
        let error_m = (pose.world_from_body.translation.vector - truth.translation.vector).norm();
        last = Some((error_m, pose, tracker.counts().vo_rejected_motion));
    }
    let (error_m, pose, motion_refusals) = last.unwrap();
    let sigma_m = position_sigma_m(&pose);
    eprintln!(
        "{vo_before} VO poses before the freeze; frozen: {used_frozen} used, \
         {refused_frozen} refused ({motion_refusals} on their motion); after {:.2} m frozen: \
         error {error_m:.3} m at sigma {sigma_m:.3} m, {:?}",
        f64::from(frozen_steps) * step_m,
        pose.state
    );
    assert!(
        vo_before >= 10,
        "VO carried the pose before the freeze: {vo_before}"
    );
    // One refusal undoes the map; a frozen picture builds no new one.
    assert!(motion_refusals >= 1, "{motion_refusals}");
    assert!(used_frozen <= 15, "{used_frozen} frozen VO poses used");
    assert!(
        error_m < 3.0 * sigma_m,
        "error {error_m} m at sigma {sigma_m} m"
    );
    assert!(error_m < 0.3, "{error_m}");
}

/// The slow version of the freeze above, as a lossy Bebop flight showed
/// it: VO's map holds still while the drone creeps on at 0.2 m/s for 10 s
/// (the controller, flying on the held estimate, pushed the real drone
/// 1.1 m past the fence at 7 sigmas). Each frame's step is far inside
/// every gate; only the path since the map began shows it, against the
/// dead reckoning's bias and white noise. Once refused, the estimate goes
/// back to where the telemetry's path from the map's start puts it, and
/// at every frame of the freeze the error stays within 3 sigmas.
#[test]
fn a_vo_map_that_holds_still_while_the_drone_creeps_on_is_refused_and_undone() {
    let (camera, scene, mut tracker, mut rng) = path_setup();
    let flown_steps = 50;
    let frozen_steps = 300;
    let fast_step_m = 0.05;
    let slow_step_m = 0.2 * FRAME_NS as f64 / 1e9;
    let mut frozen_image = None;
    let mut previous_truth = path_pose(0.0);
    let mut worst = (0.0_f64, 0.0_f64, 0.0_f64); // (error / sigma, error, sigma)
    let mut last = None;
    for frame in 0..flown_steps + frozen_steps {
        let s_m = if frame < flown_steps {
            f64::from(frame) * fast_step_m
        } else {
            f64::from(flown_steps) * fast_step_m + f64::from(frame - flown_steps) * slow_step_m
        };
        let (t_ns, world_from_camera, truth) = path_frame(
            &mut tracker,
            &camera,
            frame as u64,
            s_m,
            &mut previous_truth,
        );
        let image = freeze_after(frame < flown_steps, &mut frozen_image, || {
            scene
                .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
                .unwrap()
        });
        let pose = tracker.track(t_ns, &image).unwrap();
        let error = pose.world_from_body.translation.vector - truth.translation.vector;
        let error_m = error.x.hypot(error.y);
        let sigma_m = position_sigma_m(&pose);
        if frame >= flown_steps && error_m / sigma_m > worst.0 {
            worst = (error_m / sigma_m, error_m, sigma_m);
        }
        last = Some((error_m, sigma_m));
    }
    let (error_m, sigma_m) = last.unwrap();
    let motion_refusals = tracker.counts().vo_rejected_motion;
    eprintln!(
        "{motion_refusals} poses refused on their motion; worst {:.2} sigmas ({:.3} m at {:.3} m); \
         after {:.1} m frozen: error {error_m:.3} m at sigma {sigma_m:.3} m",
        worst.0,
        worst.1,
        worst.2,
        f64::from(frozen_steps) * slow_step_m
    );
    assert!(motion_refusals >= 1, "{motion_refusals}");
    assert!(worst.0 < 3.0, "worst {worst:?}");
    assert!(error_m < 0.5, "{error_m}");
}

/// The picture goes blank for a second while the drone flies on past
/// the marker's reach (VO loses its map, the filter dead-reckons), then
/// comes back: VO builds a new map on the dead-reckoned pose, and that
/// map's poses keep the sigma the pose had, never shrinking it below
/// (they measure the map, not where it stands in the world).
#[test]
fn a_vo_map_built_on_a_dead_reckoned_pose_keeps_that_pose_s_sigma() {
    let (camera, scene, mut tracker, mut rng) = path_setup();
    let blank_image = blank(&camera);
    let (flown_steps, blank_steps, after_steps) = (40, 60, 60);
    let step_m = 0.03;
    let mut previous_truth = path_pose(0.0);
    let mut last_dead_reckoned_sigma_m = None;
    let (mut new_map_poses, mut lowest_new_map_sigma_m) = (0, f64::INFINITY);
    for frame in 0..flown_steps + blank_steps + after_steps {
        let (t_ns, world_from_camera, _) = path_frame(
            &mut tracker,
            &camera,
            frame as u64,
            f64::from(frame) * step_m,
            &mut previous_truth,
        );
        let blanked = (flown_steps..flown_steps + blank_steps).contains(&frame);
        let image = if blanked {
            blank_image.clone()
        } else {
            scene
                .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
                .unwrap()
        };
        let pose = tracker.track(t_ns, &image).unwrap();
        if blanked {
            last_dead_reckoned_sigma_m = Some(position_sigma_m(&pose));
        } else if frame >= flown_steps + blank_steps && pose.source == PoseSource::VisualOdometry {
            new_map_poses += 1;
            lowest_new_map_sigma_m = lowest_new_map_sigma_m.min(position_sigma_m(&pose));
        }
    }
    let dead_reckoned_m = last_dead_reckoned_sigma_m.unwrap();
    eprintln!(
        "sigma {dead_reckoned_m:.3} m after the blank; {new_map_poses} poses of the new map, \
         lowest sigma {lowest_new_map_sigma_m:.3} m"
    );
    assert!(new_map_poses >= 10, "{new_map_poses}");
    assert!(dead_reckoned_m > 0.1, "{dead_reckoned_m}");
    assert!(
        lowest_new_map_sigma_m >= dead_reckoned_m,
        "the new map shrank the sigma from {dead_reckoned_m} to {lowest_new_map_sigma_m}"
    );
}

/// With `marker_search_interval_frames = 3` and VO good, the marker
/// is searched on every third frame only; VO carries the others.
#[test]
fn marker_search_interval_skips_searches_while_vo_is_good() {
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
    let config = PoseTrackerConfig {
        marker_search_interval_frames: 3,
        ..PoseTrackerConfig::default()
    };
    let mut tracker = PoseTracker::new(config, camera, marker).unwrap();
    let body_from_camera = camera.body_from_camera();
    let mut sources = Vec::new();
    for i in 0..24u32 {
        let world_from_camera = path_pose(f64::from(i) * 0.04);
        let image = scene
            .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
            .unwrap();
        let pose = tracker.track(u64::from(i) * FRAME_NS, &image).unwrap();
        let truth = world_from_camera * body_from_camera.inverse();
        let error_m = (pose.world_from_body.translation.vector - truth.translation.vector).norm();
        assert!(error_m < 0.03, "frame {i}: {error_m}");
        assert_ne!(pose.state, TrackingState::Lost, "frame {i}");
        sources.push(pose.source);
    }
    let first_vo = sources
        .iter()
        .position(|s| *s == PoseSource::VisualOdometry)
        .expect("VO takes over between searches");
    // From then on: never more than two VO frames between marker frames.
    let longest_vo_run = sources[first_vo..]
        .split(|s| *s == PoseSource::Marker)
        .map(<[PoseSource]>::len)
        .max()
        .unwrap_or(0);
    assert_eq!(longest_vo_run, 2, "{sources:?}");
}

#[test]
fn the_same_inputs_give_bit_identical_poses() {
    let run = || {
        let camera = CameraModel::BEBOP2_STREAM;
        let marker = MarkerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let scene = RoomScene::new(&marker, 8.0, 3.0, 0.004, &mut rng).unwrap();
        let mut tracker = PoseTracker::new(PoseTrackerConfig::default(), camera, marker).unwrap();
        (0..16u32)
            .map(|i| {
                let image = scene
                    .render(&camera, &path_pose(f64::from(i) * 0.04), 0.8, 3.0, &mut rng)
                    .unwrap();
                tracker
                    .track(u64::from(i) * FRAME_NS, &image)
                    .unwrap()
                    .to_msg()
            })
            .collect::<Vec<_>>()
    };
    let first = run();
    assert!(
        first
            .iter()
            .any(|pose| pose.tracking() == Some(TrackingState::Tracking))
    );
    assert_eq!(first, run());
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(12))]

    /// Random frames (noise, uniform, or the room from a random pose),
    /// random finite telemetry and random times never panic, and every
    /// pose is finite with non-negative variances.
    #[test]
    fn random_frames_and_telemetry_give_finite_poses(
        seed in 0u64..1000,
        steps in proptest::collection::vec((0u8..3, 0u64..200_000_000, -3.0f32..3.0, -2.0f32..2.0), 1..6),
    ) {
        let camera = CameraModel::BEBOP2_STREAM;
        let marker = MarkerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scene = RoomScene::new(&marker, 6.0, 2.5, 0.006, &mut rng).unwrap();
        let mut tracker = PoseTracker::new(PoseTrackerConfig::default(), camera, marker).unwrap();
        let mut t_ns = 0;
        for (kind, dt, angle, speed) in steps {
            t_ns += dt;
            let telemetry = TelemetryMsg {
                roll_rad: angle / 10.0,
                pitch_rad: -angle / 10.0,
                yaw_rad: angle,
                velocity_world_m_s: [speed, -speed, speed / 4.0],
                altitude_m: speed.abs(),
                ..TelemetryMsg::measured_at(t_ns)
            };
            tracker.push_telemetry(&telemetry).unwrap();
            let image = match kind {
                0 => blank(&camera),
                1 => {
                    let eye = Point3::new(f64::from(speed), f64::from(angle) / 2.0, 1.0 + f64::from(speed.abs()) / 2.0);
                    let target = Point3::new(f64::from(angle).sin(), f64::from(angle).cos(), 0.0);
                    bgr(&scene.render(&camera, &look_at(eye, target, 0.0), 0.8, 3.0, &mut rng).unwrap())
                }
                _ => {
                    let mut noise = Mat::new_rows_cols_with_default(480, 856, core::CV_8UC1, core::Scalar::all(0.0)).unwrap();
                    for byte in noise.data_bytes_mut().unwrap() {
                        *byte = rand::RngExt::random(&mut rng);
                    }
                    noise
                }
            };
            let pose = tracker.track(t_ns, &image).unwrap();
            let msg = pose.to_msg();
            proptest::prop_assert!(msg.world_from_body_translation_m.iter().all(|v| v.is_finite()));
            proptest::prop_assert!(msg.world_from_body_rotation_xyzw.iter().all(|v| v.is_finite()));
            proptest::prop_assert!(msg.covariance_diag.iter().all(|v| v.is_finite() && *v >= 0.0));
            proptest::prop_assert!(msg.tracking().is_some());
        }
    }
}
