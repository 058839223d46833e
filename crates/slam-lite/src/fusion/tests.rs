use super::*;

const NOISE: FusionNoise = FusionNoise {
    accel_noise_m_s2: 1.0,
    drag_per_s: 0.6,
    yaw_offset_noise_rad_s: 0.005,
    telemetry_velocity_sigma_m_s: 0.05,
    telemetry_velocity_bias_m_s: 0.02,
    telemetry_altitude_sigma_m: 0.05,
    telemetry_attitude_sigma_rad: 0.02,
    telemetry_yaw_rate_sigma_rad_s: 0.1,
};

fn vision(position: [f64; 3], yaw_rad: f64) -> VisionMeasurement {
    VisionMeasurement {
        position_m: Vector3::from(position),
        rotation: UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_rad),
        position_sigma_m: 0.01,
        yaw_sigma_rad: 0.01,
    }
}

/// A wall marker 6 m ahead at 2.6 m seen from `body_m` with world yaw
/// `yaw_rad`: its centre from the body in the level frame.
fn wall_landmark(body_m: [f64; 3], yaw_rad: f64, sigma_m: f64) -> MarkerLandmark {
    let marker_world_m = Vector3::new(0.0, 6.0, 2.6);
    let offset_world = marker_world_m - Vector3::from(body_m);
    let level = UnitQuaternion::from_euler_angles(0.0, 0.0, -yaw_rad) * offset_world;
    MarkerLandmark {
        marker_world_m,
        marker_from_body_level_m: level,
        offset_covariance_m2: SMatrix::<f64, 3, 3>::identity() * sigma_m.powi(2),
    }
}

#[test]
fn a_marker_landmark_moves_the_position_and_is_gated() {
    let yaw = std::f64::consts::FRAC_PI_2;
    let mut filter = FusionFilter::new(NOISE);
    filter.update_telemetry(&telemetry(0, yaw, [0.0; 3], 1.0));
    // The heading known to 0.01 rad, the position only to 0.3 m.
    filter.update_vision(
        0,
        &VisionMeasurement {
            position_sigma_m: 0.3,
            ..vision([0.0, 0.0, 1.0], yaw)
        },
    );
    let sigma_before = filter.position_sigma_m();
    // The truth is 0.1 m to the right of the estimate (world +x).
    let truth_m = [0.1, 0.0, 1.0];
    let mut update = VisionUpdate {
        nis: 0.0,
        applied: false,
    };
    for i in 1..=10u64 {
        filter.update_telemetry(&telemetry(i * 100_000_000, yaw, [0.0; 3], 1.0));
        update = filter.update_marker_landmark_gated(
            i * 100_000_000,
            &wall_landmark(truth_m, yaw, 0.02),
            25.0,
        );
        assert!(update.applied, "{update:?}");
    }
    let p = filter.position_m();
    assert!((p.x - 0.1).abs() < 0.03 && p.y.abs() < 0.02, "{p}");
    assert!(filter.position_sigma_m() < sigma_before, "{filter:?}");
    assert!(update.nis < 3.0, "{update:?}");
    // A landmark 2 m off is refused by the gate and changes nothing
    // beyond the prediction to its time.
    filter.predict(1_100_000_000);
    let before = filter.position_m();
    let far = filter.update_marker_landmark_gated(
        1_100_000_000,
        &wall_landmark([2.1, 0.0, 1.0], yaw, 0.02),
        25.0,
    );
    assert!(!far.applied && far.nis > 25.0, "{far:?}");
    assert_eq!(filter.position_m(), before);
}

/// A drone turning at 0.3 rad/s with telemetry at 5 Hz: between samples
/// the heading is turned on at that rate, and a marker's true yaw seen
/// there leaves δ where it was (held, the yaw lagged 0.045 rad at
/// 150 ms and the fix pulled δ most of the way to it).
#[test]
fn between_telemetry_samples_a_turning_heading_is_turned_on() {
    let rate_rad_s = 0.3;
    let mut filter = FusionFilter::new(NOISE);
    filter.update_telemetry(&telemetry(0, 0.0, [0.0; 3], 1.0));
    filter.update_vision(0, &vision([0.0, 0.0, 1.0], 0.0));
    for i in 1..=5u64 {
        let t_ns = i * 200_000_000;
        let yaw = rate_rad_s * t_ns as f64 / 1e9;
        filter.update_telemetry(&telemetry(t_ns, yaw, [0.0; 3], 1.0));
        filter.update_vision(t_ns, &vision([0.0, 0.0, 1.0], yaw));
    }
    let delta_before = filter.x[6];
    assert!(delta_before.abs() < 0.005, "{delta_before}");
    let t_ns = 1_150_000_000;
    let true_yaw = rate_rad_s * 1.15;
    filter.predict(t_ns);
    let (_, _, yaw) = filter.rotation().euler_angles();
    assert!((yaw - true_yaw).abs() < 1e-6, "{yaw} against {true_yaw}");
    filter.update_vision(t_ns, &vision([0.0, 0.0, 1.0], true_yaw));
    assert!((filter.x[6] - delta_before).abs() < 0.005, "{filter:?}");
    // And the turned-on part counts in the heading's variance.
    let held_var = NOISE.telemetry_attitude_sigma_rad.powi(2) + filter.p[(6, 6)];
    assert!(filter.covariance_diag(0.0)[5] > held_var, "{filter:?}");
    // A sample a second after the one before gives no rate.
    filter.update_telemetry(&telemetry(2_150_000_000, 0.5, [0.0; 3], 1.0));
    filter.predict(2_300_000_000);
    let (_, _, yaw) = filter.rotation().euler_angles();
    assert!((yaw - 0.5 - filter.x[6]).abs() < 1e-9, "{yaw}");
}

#[test]
fn a_marker_landmark_leaves_the_heading_alone_and_counts_its_uncertainty() {
    // Heading from a pose with δ known to ~6°: a landmark seen 3° to the
    // left of where the estimate expects it moves the position, not δ,
    // and its NIS is small because the heading's 6° at 6 m (0.6 m)
    // covers the 0.3 m it is off.
    let mut filter = FusionFilter::new(NOISE);
    filter.update_telemetry(&telemetry(0, 0.0, [0.0; 3], 1.0));
    filter.update_vision(
        0,
        &VisionMeasurement {
            yaw_sigma_rad: 0.1,
            ..vision([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2)
        },
    );
    let delta_before = filter.x[6];
    let turned = wall_landmark([0.0, 0.0, 1.0], std::f64::consts::FRAC_PI_2 + 0.05, 0.01);
    let update = filter.update_marker_landmark_gated(1, &turned, 25.0);
    assert!(update.applied && update.nis < 1.0, "{update:?}");
    assert_eq!(filter.x[6], delta_before, "δ moved");
}

fn telemetry(t_ns: u64, yaw_rad: f64, velocity: [f64; 3], altitude_m: f64) -> TelemetrySample {
    TelemetrySample {
        t_ns,
        attitude_t_ns: t_ns,
        velocity_t_ns: t_ns,
        altitude_t_ns: t_ns,
        roll_rad: 0.0,
        pitch_rad: 0.0,
        yaw_rad,
        velocity_m_s: Vector3::from(velocity),
        altitude_m,
    }
}

/// A sample whose velocity is held from an earlier one (its message was
/// lost, the attitude's came) is not a new velocity measurement: the
/// velocity follows the new attitude's tilt instead of being pinned to
/// the held value, and a new velocity sample is then taken.
#[test]
fn a_held_velocity_is_not_measured_again_and_the_tilt_drives_the_prediction() {
    let mut filter = FusionFilter::new(NOISE);
    filter.update_vision(0, &vision([0.0, 0.0, 1.0], 0.0));
    filter.update_telemetry(&telemetry(0, 0.0, [0.0; 3], 1.0));
    let variance_after_sample = filter.covariance_diag(0.0)[0];
    // Pitched 5° forward (nose down) from 0.2 s; the velocity stays the
    // one measured at t = 0.
    let pitch_rad = -5f64.to_radians();
    for k in 1..=3u64 {
        let t_ns = k * 200_000_000;
        filter.update_telemetry(&TelemetrySample {
            velocity_t_ns: 0,
            pitch_rad,
            ..telemetry(t_ns, 0.0, [0.0; 3], 1.0)
        });
        assert_eq!(filter.telemetry.map(|t| t.velocity_t_ns), Some(0));
    }
    // v̇ = g·tan 5° − 0.6·v from 0.2 s: 0.41 m/s at 0.6 s.
    let accel = 9.81 * 5f64.to_radians().tan();
    let expected = accel * (1.0 - (-0.6f64 * 0.4).exp()) / 0.6;
    let vx = filter.velocity_m_s().x;
    assert!((vx - expected).abs() < 1e-9, "{vx} against {expected}");
    assert!(filter.covariance_diag(0.0)[0] > variance_after_sample);
    // A new velocity sample is measured.
    filter.update_telemetry(&TelemetrySample {
        pitch_rad,
        ..telemetry(800_000_000, 0.0, [0.7, 0.0, 0.0], 1.0)
    });
    assert!((filter.velocity_m_s().x - 0.7).abs() < 0.1);
}

#[test]
fn yaw_offset_and_velocity_frame_are_learnt_from_vision_and_telemetry() {
    // The drone's heading reference is 0.5 rad behind the world's: its yaw
    // reads 0.3 where the world yaw is 0.8, and its velocity (1, 0) in its
    // own frame is (cos 0.5, sin 0.5) in the world.
    let offset = 0.5_f64;
    let world_velocity = Vector3::new(offset.cos(), offset.sin(), 0.0);
    let mut filter = FusionFilter::new(NOISE);
    let mut t_ns = 0;
    for step in 0..60u64 {
        t_ns = step * 33_333_333;
        let position = world_velocity * (t_ns as f64 / 1e9) + Vector3::new(0.0, 0.0, 1.0);
        if step.is_multiple_of(6) {
            // Steady flight: tilted against the drag, k·v along the
            // velocity, 0.3 rad right of the nose (world yaw 0.8).
            let (forward, left) = (
                NOISE.drag_per_s * (-0.3f64).cos(),
                NOISE.drag_per_s * (-0.3f64).sin(),
            );
            filter.update_telemetry(&TelemetrySample {
                pitch_rad: (-forward / 9.81).atan(),
                roll_rad: (-left / 9.81).atan(),
                ..telemetry(t_ns, 0.3, [1.0, 0.0, 0.0], 1.0)
            });
        }
        if step < 30 {
            filter.update_vision(t_ns, &vision(position.into(), 0.3 + offset));
        }
    }
    filter.predict(t_ns);
    let (_, _, yaw) = filter.rotation().euler_angles();
    assert!((yaw - 0.8).abs() < 0.02, "yaw {yaw}");
    // After 1 s without vision the position comes from the telemetry velocity.
    let truth = world_velocity * (t_ns as f64 / 1e9) + Vector3::new(0.0, 0.0, 1.0);
    let error = (filter.position_m() - truth).norm();
    assert!(error < 0.05, "dead-reckoning error {error}");
    assert!((filter.velocity_m_s() - world_velocity).norm() < 0.05);
}

#[test]
fn covariance_grows_without_vision_and_shrinks_with_it() {
    let mut filter = FusionFilter::new(NOISE);
    filter.update_vision(0, &vision([1.0, 2.0, 1.5], 0.0));
    let anchored = filter.covariance_diag(0.0)[0];
    assert!(anchored < 0.01 * 0.01 * 1.01, "{anchored}");
    filter.predict(2_000_000_000);
    let drifted = filter.covariance_diag(0.0)[0];
    assert!(drifted > 10.0 * anchored, "{drifted} vs {anchored}");
    filter.update_vision(2_000_000_000, &vision([1.0, 2.0, 1.5], 0.0));
    assert!(filter.covariance_diag(0.0)[0] < anchored * 1.01);
    // An earlier time is a no-op, not a rewind.
    let before = filter.position_m();
    filter.predict(1);
    assert_eq!(filter.position_m(), before);
}

#[test]
fn vision_yaw_near_pi_wraps() {
    let mut filter = FusionFilter::new(NOISE);
    for step in 0..10 {
        let yaw = if step % 2 == 0 { 3.13 } else { -3.13 };
        filter.update_vision(step * 1_000_000, &vision([0.0; 3], yaw));
    }
    let (_, _, yaw) = filter.rotation().euler_angles();
    assert!(yaw.abs() > 3.1, "yaw {yaw} should stay near ±π");
}

#[test]
fn the_gate_rejects_a_pose_far_from_the_prediction_and_keeps_the_state() {
    let mut filter = FusionFilter::new(NOISE);
    // Anchored at (1, 2, 1.2) and hovering: telemetry says still.
    for step in 0..10u64 {
        let t_ns = step * 100_000_000;
        filter.update_telemetry(&telemetry(t_ns, 0.0, [0.0; 3], 1.2));
        filter.update_vision(t_ns, &vision([1.0, 2.0, 1.2], 0.0));
    }
    filter.predict(1_000_000_000);
    let before = filter.clone();
    let sigma_m = filter.position_sigma_m();
    // An independent NIS for a 0.5 m jump in x: 0.5² / (P_xx + R).
    let p_xx = filter.covariance_diag(0.0)[0];
    let expected_nis = 0.25 / (p_xx + 0.01f64.powi(2));
    let far = filter.update_vision_gated(1_000_000_000, &vision([1.5, 2.0, 1.2], 0.0), 14.2);
    assert!(!far.applied);
    assert!(
        (far.nis - expected_nis).abs() < 1e-6 * expected_nis,
        "{} vs {expected_nis}",
        far.nis
    );
    assert_eq!(filter.position_m(), before.position_m());
    assert!(filter.position_sigma_m() >= sigma_m);
    // A pose within its noise passes and moves the estimate towards it.
    let near = filter.update_vision_gated(1_000_000_000, &vision([1.01, 2.0, 1.2], 0.0), 14.2);
    assert!(near.applied, "nis {}", near.nis);
    assert!(filter.position_m().x > 1.0);
}

#[test]
fn the_position_variance_floor_only_raises() {
    let mut filter = FusionFilter::new(NOISE);
    filter.update_vision(0, &vision([0.0; 3], 0.0));
    let before = filter.covariance_diag(0.0);
    filter.floor_position_variance(0.04);
    let after = filter.covariance_diag(0.0);
    for i in 0..3 {
        assert_eq!(after[i], before[i].max(0.04));
    }
    assert!((filter.position_sigma_m() - 0.2).abs() < 1e-12);
    filter.floor_position_variance(f64::NAN);
    filter.floor_position_variance(0.0001);
    assert_eq!(filter.covariance_diag(0.0), after);
}

#[test]
fn wrap_angle_is_in_range() {
    for angle in [-10.0, -std::f64::consts::PI, 0.0, 3.2, 100.0] {
        let wrapped = wrap_angle(angle);
        assert!(wrapped > -std::f64::consts::PI - 1e-12 && wrapped <= std::f64::consts::PI);
        assert!(
            ((angle - wrapped) / std::f64::consts::TAU).fract().abs() < 1e-9
                || ((angle - wrapped) / std::f64::consts::TAU).fract().abs() > 1.0 - 1e-9
        );
    }
}

proptest::proptest! {
    #[test]
    fn finite_inputs_give_finite_states(
        steps in proptest::collection::vec(
            (0u64..500_000_000, -10.0f64..10.0, -3.5f64..3.5, -5.0f64..5.0, 0u8..3),
            1..40,
        ),
    ) {
        let mut filter = FusionFilter::new(NOISE);
        let mut t_ns = 0;
        for (dt, position, yaw, velocity, kind) in steps {
            t_ns += dt;
            match kind {
                0 => filter.update_telemetry(&telemetry(t_ns, yaw, [velocity, -velocity, 0.1], position.abs())),
                1 => filter.update_vision(t_ns, &vision([position, -position, 1.0], yaw)),
                _ => filter.predict(t_ns),
            }
            let q = filter.rotation();
            proptest::prop_assert!(filter.position_m().iter().all(|v| v.is_finite()));
            proptest::prop_assert!(q.coords.iter().all(|v| v.is_finite()));
            proptest::prop_assert!(filter.covariance_diag(0.01).iter().all(|v| v.is_finite() && *v >= 0.0));
        }
    }
}

/// A vision pose before any telemetry puts the whole world yaw into δ
/// (the telemetry yaw counts as 0 until it comes); the first telemetry
/// sample must not turn the heading by its own yaw. Before the fix a
/// take-off fix at 90° and a first sample at 90° gave 180°.
#[test]
fn the_first_telemetry_yaw_does_not_turn_a_heading_learnt_before_it() {
    let world_yaw = std::f64::consts::FRAC_PI_2;
    let mut filter = FusionFilter::new(NOISE);
    filter.update_vision(0, &vision([0.0, -1.2, 0.1], world_yaw));
    let yaw_of = |filter: &FusionFilter| filter.rotation().euler_angles().2;
    assert!((yaw_of(&filter) - world_yaw).abs() < 0.02);
    // The drone's own heading reference is 30° from the world's.
    let offset = 30f64.to_radians();
    filter.update_telemetry(&telemetry(10_000_000, world_yaw - offset, [0.0; 3], 0.1));
    assert!(
        (yaw_of(&filter) - world_yaw).abs() < 0.02,
        "heading {:.1}°",
        yaw_of(&filter).to_degrees()
    );
    // And it turns with the telemetry from then on.
    filter.update_telemetry(&telemetry(
        200_000_000,
        world_yaw - offset + 0.2,
        [0.0; 3],
        0.1,
    ));
    assert!((yaw_of(&filter) - (world_yaw + 0.2)).abs() < 0.03);
}
