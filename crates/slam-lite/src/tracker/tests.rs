use super::*;
use crate::synthetic::{RoomScene, look_at};
use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const FRAME_NS: u64 = 33_333_333;

pub(super) fn blank(camera: &CameraModel) -> Mat {
    Mat::new_rows_cols_with_default(
        camera.height_px as i32,
        camera.width_px as i32,
        core::CV_8UC3,
        core::Scalar::all(128.0),
    )
    .unwrap()
}

/// A pose's position sigma, its largest axis, m.
pub(super) fn position_sigma_m(pose: &TrackedPose) -> f64 {
    pose.covariance_diag[..3]
        .iter()
        .fold(0.0_f64, |a, &v| a.max(v))
        .sqrt()
}

pub(super) fn bgr(gray: &Mat) -> Mat {
    let mut out = Mat::default();
    imgproc::cvt_color(gray, &mut out, imgproc::COLOR_GRAY2BGR, 0).unwrap();
    out
}

/// Still, at the body's height, with its roll and pitch (telemetry pitch
/// is + nose up, the body's euler pitch + nose down).
fn attitude_telemetry(t_ns: u64, world_from_body: &Isometry3<f64>) -> TelemetryMsg {
    let (roll, pitch, _) = world_from_body.rotation.euler_angles();
    TelemetryMsg {
        roll_rad: roll as f32,
        pitch_rad: -pitch as f32,
        ..hover_telemetry(t_ns, world_from_body.translation.z as f32)
    }
}

fn hover_telemetry(t_ns: u64, altitude_m: f32) -> TelemetryMsg {
    TelemetryMsg {
        altitude_m,
        flying_state: 2,
        ..TelemetryMsg::measured_at(t_ns)
    }
}

#[test]
fn marker_then_blank_frames_degrade_then_lose_then_recover() {
    // Fixed to the airframe: the views pitch the body to see the floor.
    let camera = CameraModel {
        stabilised: false,
        ..CameraModel::BEBOP2_STREAM
    };
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let scene = RoomScene::new(&marker, 6.0, 2.5, 0.004, &mut rng).unwrap();
    let world_from_camera = look_at(Point3::new(0.3, -1.5, 1.3), Point3::origin(), 0.0);
    let truth_body = world_from_camera * camera.body_from_camera().inverse();
    let view = bgr(&scene
        .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
        .unwrap());
    let config = PoseTrackerConfig::default();
    let mut tracker = PoseTracker::new(config, camera, marker).unwrap();
    let mut states = Vec::new();
    let frame = std::cell::Cell::new(0u64);
    let step = |tracker: &mut PoseTracker, image: &Mat| {
        let t_ns = frame.get() * FRAME_NS;
        if frame.get().is_multiple_of(6) {
            tracker
                .push_telemetry(&attitude_telemetry(t_ns, &truth_body))
                .unwrap();
        }
        frame.set(frame.get() + 1);
        tracker.track(t_ns, image).unwrap()
    };
    let mut last = None;
    for _ in 0..10 {
        let pose = step(&mut tracker, &view);
        assert_eq!(pose.source, PoseSource::Marker);
        states.push(pose.state);
        last = Some(pose);
    }
    let pose = last.unwrap();
    assert_eq!(pose.state, TrackingState::Tracking);
    let error_m = (pose.world_from_body.translation.vector - truth_body.translation.vector).norm();
    let yaw_error = (pose.world_from_body.rotation.euler_angles().2
        - truth_body.rotation.euler_angles().2)
        .abs();
    eprintln!(
        "marker-anchored body error {error_m:.4} m, yaw {:.3} deg",
        yaw_error.to_degrees()
    );
    assert!(error_m < 0.03, "{error_m}");
    assert!(yaw_error < 1f64.to_radians(), "{yaw_error}");
    // The message carries the same numbers.
    let msg = pose.to_msg();
    assert_eq!(msg.t_ns, pose.t_ns);
    assert_eq!(msg.tracking(), Some(TrackingState::Tracking));
    assert_eq!(msg.world_from_body_translation_m, pose.translation_m());
    assert!((msg.yaw_rad() - pose.world_from_body.rotation.euler_angles().2).abs() < 1e-9);
    assert!(
        msg.covariance_diag
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    );

    // Blank frames: the filter dead-reckons on the hover telemetry and its
    // sigma grows. Tracking up to 300 ms, then Degraded, then Lost once
    // the sigma passes `lost_sigma_m` (well before `lost_after_ms`).
    let blank = blank(&camera);
    let blank_start_ns = frame.get() * FRAME_NS;
    let mut saw = Vec::new();
    let mut lost_at = None;
    for _ in 0..900 {
        let pose = step(&mut tracker, &blank);
        assert_eq!(pose.source, PoseSource::Prediction);
        let age_ms = (pose.t_ns - (blank_start_ns - FRAME_NS)) / NS_PER_MS;
        let sigma_m = position_sigma_m(&pose);
        let expected = if sigma_m > config.lost_sigma_m || age_ms > config.lost_after_ms {
            TrackingState::Lost
        } else if age_ms > config.degraded_after_ms || sigma_m > config.tracking_sigma_m {
            TrackingState::Degraded
        } else {
            TrackingState::Tracking
        };
        assert_eq!(pose.state, expected, "at {age_ms} ms, sigma {sigma_m} m");
        if saw.last() != Some(&pose.state) {
            saw.push(pose.state);
        }
        if pose.state == TrackingState::Lost {
            lost_at = Some((age_ms, sigma_m));
            break;
        }
    }
    let (lost_ms, lost_sigma_m) = lost_at.expect("dead reckoning ends Lost");
    eprintln!(
        "dead reckoning on hover telemetry: Lost after {lost_ms} ms at sigma {lost_sigma_m:.3} m"
    );
    assert!(
        lost_ms > 2000 && lost_ms < config.lost_after_ms,
        "{lost_ms}"
    );
    assert_eq!(
        saw,
        [
            TrackingState::Tracking,
            TrackingState::Degraded,
            TrackingState::Lost
        ]
    );
    // The marker comes back: tracking again at once, on the marker's pose.
    let pose = step(&mut tracker, &view);
    assert_eq!(pose.state, TrackingState::Tracking);
    assert_eq!(pose.source, PoseSource::Marker);
    let error_m = (pose.world_from_body.translation.vector - truth_body.translation.vector).norm();
    assert!(error_m < 0.03, "{error_m}");

    // No frames for a while: predictions on the telemetry keep the pose
    // fresh, their sigma grows, and a late frame after them is stamped
    // no earlier than the newest prediction.
    let mut last = pose;
    for k in 1..=10u64 {
        let t_ns = last.t_ns + 200 * NS_PER_MS;
        tracker
            .push_telemetry(&attitude_telemetry(t_ns, &truth_body))
            .unwrap();
        let predicted = tracker.predict_pose(t_ns);
        assert_eq!(predicted.t_ns, t_ns);
        assert_eq!(predicted.source, PoseSource::Prediction);
        assert!(
            predicted.covariance_diag[0] > last.covariance_diag[0],
            "prediction {k}"
        );
        let error_m =
            (predicted.world_from_body.translation.vector - truth_body.translation.vector).norm();
        // The body is pitched 40° to see the floor, which a flying drone
        // could not hold still: the motion model reads that tilt as
        // acceleration, which each zero-velocity sample takes back, and
        // the predictions drift by about 5 mm per sample.
        assert!(error_m < 0.08, "prediction {k}: {error_m}");
        last = predicted;
    }
    assert_eq!(last.state, TrackingState::Degraded);
    let late = tracker.track(last.t_ns - 100 * NS_PER_MS, &view).unwrap();
    assert_eq!(late.t_ns, last.t_ns);
    assert_eq!(late.source, PoseSource::Marker);
}

/// A marker fix that disagrees with the telemetry's tilt, with the
/// known heading, or one far from where the filter knows the drone is,
/// is not used.
#[test]
fn inconsistent_marker_fixes_are_rejected() {
    // Fixed to the airframe: the views pitch the body to see the floor.
    let camera = CameraModel {
        stabilised: false,
        ..CameraModel::BEBOP2_STREAM
    };
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let scene = RoomScene::new(&marker, 6.0, 2.5, 0.004, &mut rng).unwrap();
    let near = look_at(Point3::new(0.3, -1.5, 1.3), Point3::origin(), 0.0);
    let far = look_at(Point3::new(-1.2, -1.2, 1.3), Point3::origin(), 0.0);
    let body = |w: &Isometry3<f64>| *w * camera.body_from_camera().inverse();
    let near_view = bgr(&scene.render(&camera, &near, 0.8, 3.0, &mut rng).unwrap());
    let far_view = bgr(&scene.render(&camera, &far, 0.8, 3.0, &mut rng).unwrap());

    // Telemetry says level; the view's body is pitched ~40° down.
    let mut tracker =
        PoseTracker::new(PoseTrackerConfig::default(), camera, marker.clone()).unwrap();
    tracker.push_telemetry(&hover_telemetry(0, 1.3)).unwrap();
    let pose = tracker.track(0, &near_view).unwrap();
    assert!(pose.marker_rejected);
    assert_ne!(pose.source, PoseSource::Marker);
    assert_eq!(pose.state, TrackingState::Lost);

    // Consistent tilt: used; then a jump of 1.5 m with still telemetry: not.
    let mut tracker = PoseTracker::new(PoseTrackerConfig::default(), camera, marker).unwrap();
    for k in 0..6u64 {
        let t_ns = k * FRAME_NS;
        tracker
            .push_telemetry(&attitude_telemetry(t_ns, &body(&near)))
            .unwrap();
        let pose = tracker.track(t_ns, &near_view).unwrap();
        assert_eq!(pose.source, PoseSource::Marker, "frame {k}");
        assert!(!pose.marker_rejected);
    }
    // The drone's heading turns 30° (telemetry) while the marker says it
    // did not: the fix is not used.
    let t_ns = 6 * FRAME_NS;
    let still = attitude_telemetry(t_ns, &body(&near));
    let turned = TelemetryMsg {
        yaw_rad: still.yaw_rad + 30f32.to_radians(),
        ..still
    };
    tracker.push_telemetry(&turned).unwrap();
    let pose = tracker.track(t_ns, &near_view).unwrap();
    assert!(pose.marker_rejected, "yaw: {pose:?}");
    let t_ns = 7 * FRAME_NS;
    tracker
        .push_telemetry(&attitude_telemetry(t_ns, &body(&far)))
        .unwrap();
    let pose = tracker.track(t_ns, &far_view).unwrap();
    assert!(pose.marker_rejected, "{pose:?}");
    let error_m = (pose.world_from_body.translation.vector - body(&near).translation.vector).norm();
    assert!(error_m < 0.1, "the estimate stayed: {error_m} m");
}

/// The Bebop's picture is stabilised: while the airframe pitches and
/// rolls (accelerating), the picture stays level, and the marker fixes
/// are used. A tracker that took the camera as fixed to the airframe
/// refuses them against the telemetry's attitude.
#[test]
fn a_stabilised_picture_is_used_whatever_the_airframe_s_attitude() {
    let camera = CameraModel {
        tilt_down_deg: 40.0,
        ..CameraModel::BEBOP2_STREAM
    };
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let scene = RoomScene::new(&marker, 6.0, 2.5, 0.004, &mut rng).unwrap();
    // Level, 1.5 m from the floor marker and facing it.
    let body_m = Vector3::new(0.3_f64, -1.5, 1.3);
    let yaw_rad = (-body_m.y).atan2(-body_m.x);
    let world_from_level_body = Isometry3::from_parts(
        Translation3::from(body_m),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
    );
    let view = bgr(&scene
        .render(
            &camera,
            &(world_from_level_body * camera.body_from_camera()),
            0.8,
            3.0,
            &mut rng,
        )
        .unwrap());
    // The airframe pitched 12° nose down and rolled 8°.
    let manoeuvre = |t_ns: u64| TelemetryMsg {
        roll_rad: 8f32.to_radians(),
        pitch_rad: -12f32.to_radians(),
        yaw_rad: yaw_rad as f32,
        ..hover_telemetry(t_ns, 1.3)
    };
    let fly = |camera: CameraModel| {
        let mut tracker =
            PoseTracker::new(PoseTrackerConfig::default(), camera, marker.clone()).unwrap();
        (0..6u64)
            .map(|k| {
                let t_ns = k * FRAME_NS;
                tracker.push_telemetry(&manoeuvre(t_ns)).unwrap();
                tracker.track(t_ns, &view).unwrap()
            })
            .collect::<Vec<_>>()
    };
    for (k, pose) in fly(camera).iter().enumerate() {
        assert_eq!(pose.source, PoseSource::Marker, "frame {k}: {pose:?}");
        let error_m = (pose.world_from_body.translation.vector - body_m).norm();
        assert!(error_m < 0.05, "frame {k}: {error_m} m off");
        // The pose's attitude is the airframe's (the telemetry's).
        let (roll, pitch, _) = pose.world_from_body.rotation.euler_angles();
        assert!(
            (roll - 8f64.to_radians()).abs() < 1e-3 && (pitch - 12f64.to_radians()).abs() < 1e-3
        );
    }
    let rigid = fly(CameraModel {
        stabilised: false,
        ..camera
    });
    // The first fix places the drone (no position yet to check it
    // against is no reason to refuse it); the check is of the rotation,
    // which is there from the first frame.
    assert!(rigid.iter().all(|p| p.marker_rejected), "{rigid:?}");
}

#[test]
fn a_marker_fix_is_refused_only_where_the_damage_is() {
    // Corners 99..161 px across, 40..90 px down: macroblock columns
    // 6..=10 and rows 2..=5, with the margin columns 5..=11, rows 1..=6.
    let fix = crate::MarkerFix {
        marker_index: 0,
        world_from_camera: Isometry3::identity(),
        world_from_body: Isometry3::identity(),
        camera_from_marker: Isometry3::identity(),
        corners_px: [[100.0, 40.0], [160.0, 41.0], [161.0, 90.0], [99.0, 89.0]],
        reprojection_rms_px: 0.1,
    };
    let damaged = |cells: &[(usize, usize)]| {
        let mut d = DamagedMacroblocks::default();
        for &(row, column) in cells {
            d.mark(row, column);
        }
        d
    };
    assert!(!touches_damage(&fix, &DamagedMacroblocks::default()));
    // The same rows far to the side, and rows beyond the margin.
    assert!(!touches_damage(
        &fix,
        &damaged(&[(3, 0), (3, 4), (3, 12), (4, 40), (0, 8), (7, 8)])
    ));
    for row in 1..=6 {
        for column in 5..=11 {
            assert!(
                touches_damage(&fix, &damaged(&[(row, column)])),
                "{row}, {column}"
            );
        }
    }
}

#[test]
fn before_any_fix_the_state_is_lost() {
    let camera = CameraModel::BEBOP2_STREAM;
    let mut tracker = PoseTracker::new(
        PoseTrackerConfig::default(),
        camera,
        MarkerConfig::default(),
    )
    .unwrap();
    tracker.push_telemetry(&hover_telemetry(0, 1.0)).unwrap();
    let pose = tracker.track(FRAME_NS, &blank(&camera)).unwrap();
    assert_eq!(pose.state, TrackingState::Lost);
    assert_eq!(pose.to_msg().tracking(), Some(TrackingState::Lost));
}

#[test]
fn bad_config_telemetry_and_images_are_typed_errors() {
    let camera = CameraModel::BEBOP2_STREAM;
    let config = PoseTrackerConfig {
        vo_position_sigma_m: f64::NAN,
        ..PoseTrackerConfig::default()
    };
    let message = PoseTracker::new(config, camera, MarkerConfig::default())
        .err()
        .unwrap()
        .to_string();
    assert!(message.contains("vo_position_sigma_m"), "{message}");
    let config = PoseTrackerConfig {
        lost_after_ms: 10,
        ..PoseTrackerConfig::default()
    };
    assert!(matches!(
        PoseTracker::new(config, camera, MarkerConfig::default()),
        Err(SlamError::InvalidTrackerField {
            field: "lost_after_ms",
            ..
        })
    ));
    for value in [-1.0, f64::NAN, f64::INFINITY] {
        let config = PoseTrackerConfig {
            marker_damaged_corner_sigma_px: value,
            ..PoseTrackerConfig::default()
        };
        assert!(matches!(
            PoseTracker::new(config, camera, MarkerConfig::default()),
            Err(SlamError::InvalidTrackerField {
                field: "marker_damaged_corner_sigma_px",
                ..
            })
        ));
    }
    let vo = VoConfig {
        match_ratio: 1.5,
        ..VoConfig::default()
    };
    let config = PoseTrackerConfig {
        vo,
        ..PoseTrackerConfig::default()
    };
    assert!(matches!(
        PoseTracker::new(config, camera, MarkerConfig::default()),
        Err(SlamError::InvalidTrackerField {
            field: "vo.match_ratio",
            ..
        })
    ));
    // serde rejects unknown keys, here in the nested vo table.
    let toml_error = toml::from_str::<PoseTrackerConfig>("[vo]\nmax_feature = 5\n")
        .unwrap_err()
        .to_string();
    assert!(toml_error.contains("max_feature"), "{toml_error}");
    let parsed: PoseTrackerConfig = toml::from_str("lost_after_ms = 3000\n").unwrap();
    assert_eq!(parsed.lost_after_ms, 3000);
    assert_eq!(parsed.vo, VoConfig::default());

    let mut tracker = PoseTracker::new(
        PoseTrackerConfig::default(),
        camera,
        MarkerConfig::default(),
    )
    .unwrap();
    let bad = TelemetryMsg {
        velocity_world_m_s: [0.0, f32::NAN, 0.0],
        ..Default::default()
    };
    match tracker.push_telemetry(&bad) {
        Err(SlamError::InvalidTelemetry { field, .. }) => {
            assert_eq!(field, "velocity_world_m_s[1]")
        }
        other => panic!("{other:?}"),
    }
    let small =
        Mat::new_rows_cols_with_default(10, 10, core::CV_8UC3, core::Scalar::all(0.0)).unwrap();
    assert!(matches!(
        tracker.track(0, &small),
        Err(SlamError::ImageSizeMismatch { .. })
    ));
    let float =
        Mat::new_rows_cols_with_default(480, 856, core::CV_32FC1, core::Scalar::all(0.0)).unwrap();
    assert!(matches!(
        tracker.track(0, &float),
        Err(SlamError::UnsupportedImageType(_))
    ));
}

#[test]
fn telemetry_queue_is_bounded_and_time_ordered() {
    let camera = CameraModel::BEBOP2_STREAM;
    let mut tracker = PoseTracker::new(
        PoseTrackerConfig::default(),
        camera,
        MarkerConfig::default(),
    )
    .unwrap();
    for i in (0..100u64).rev() {
        tracker
            .push_telemetry(&hover_telemetry(i * 1000, 1.0))
            .unwrap();
    }
    assert_eq!(tracker.queued_telemetry.len(), MAX_QUEUED_TELEMETRY);
    let stamps: Vec<u64> = tracker.queued_telemetry.iter().map(|s| s.t_ns).collect();
    assert!(stamps.windows(2).all(|w| w[0] <= w[1]));
    tracker.track(50_000, &blank(&camera)).unwrap();
    assert!(tracker.queued_telemetry.iter().all(|s| s.t_ns > 50_000));
}
