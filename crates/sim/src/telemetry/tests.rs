//! The telemetry error model against its figures, on synthetic samples.

use super::*;
use proptest::prelude::*;

const SAMPLE_NS: u64 = 200_000_000;

/// A flying drone's true sample at `t_ns`, changing with time.
fn truth_at(t_ns: u64) -> Telemetry {
    let t_s = t_ns as f32 * 1e-9;
    Telemetry {
        flying_state: FlyingState::Flying,
        roll_rad: 0.05 * t_s.sin(),
        pitch_rad: -0.04 * t_s.cos(),
        yaw_rad: 0.3 * t_s.sin(),
        velocity_world_m_s: [0.6 * t_s.cos(), -0.4 * t_s.sin(), 0.1],
        altitude_m: 1.2 + 0.1 * t_s.sin(),
        camera_tilt_deg: 0.0,
        battery_pct: 80,
        ..Telemetry::measured_at(t_ns)
    }
}

fn model(errors: TelemetryErrors, seed: u64) -> TelemetryErrorModel {
    TelemetryErrorModel::new(errors, seed).unwrap()
}

/// `n` samples at 5 Hz through the model: (truth, sent).
fn run(errors: TelemetryErrors, seed: u64, n: u64) -> Vec<(Telemetry, Telemetry)> {
    let mut m = model(errors, seed);
    (0..n)
        .map(|k| {
            let truth = truth_at(k * SAMPLE_NS);
            (truth, m.apply(&truth))
        })
        .collect()
}

fn mean_and_sd(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

/// Checks that `values` look like draws with standard deviation `sigma` and
/// mean `mean`: within 5 standard errors of each (for Gaussian draws the
/// sample mean has the standard error σ/√n, the sample standard deviation
/// about σ/√(2(n−1))).
fn assert_gaussian(what: &str, values: &[f64], mean: f64, sigma: f64) {
    let n = values.len() as f64;
    let (got_mean, got_sd) = mean_and_sd(values);
    let mean_tol = 5.0 * sigma / n.sqrt();
    let sd_tol = 5.0 * sigma / (2.0 * (n - 1.0)).sqrt();
    assert!(
        (got_mean - mean).abs() < mean_tol,
        "{what}: mean {got_mean} vs {mean} (tolerance {mean_tol})"
    );
    assert!(
        (got_sd - sigma).abs() < sd_tol,
        "{what}: sd {got_sd} vs {sigma} (tolerance {sd_tol})"
    );
}

fn only(change: impl FnOnce(&mut TelemetryErrors)) -> TelemetryErrors {
    let mut errors = TelemetryErrors::EXACT;
    change(&mut errors);
    errors
}

#[test]
fn the_same_seed_gives_the_same_telemetry_and_another_seed_other() {
    let errors = TelemetryErrors::default();
    let a = run(errors, 11, 500);
    assert_eq!(a, run(errors, 11, 500));
    let b = run(errors, 12, 500);
    let differing = a.iter().zip(&b).filter(|(x, y)| x.1 != y.1).count();
    assert_eq!(differing, 500, "every sample has its own draws");
}

#[test]
fn velocity_noise_has_the_configured_mean_and_deviation() {
    let sigma = 0.05;
    let samples = run(only(|e| e.velocity_noise_sigma_m_s = sigma), 21, 20_000);
    for axis in 0..3 {
        let errors: Vec<f64> = samples
            .iter()
            .map(|(truth, sent)| {
                f64::from(sent.velocity_world_m_s[axis]) - f64::from(truth.velocity_world_m_s[axis])
            })
            .collect();
        assert_gaussian(&format!("velocity axis {axis}"), &errors, 0.0, sigma);
    }
}

#[test]
fn the_velocity_bias_walks_at_its_rate_and_stays_within_its_limit() {
    let walk = 0.005;
    // Unlimited, the bias is the velocity error and its steps over 0.2 s
    // have the walk's deviation walk·√0.2; the vertical axis has none.
    let samples = run(
        only(|e| {
            e.velocity_bias_walk_m_s_per_sqrt_s = walk;
            e.velocity_bias_limit_m_s = 1e9;
        }),
        22,
        20_000,
    );
    let error = |(truth, sent): &(Telemetry, Telemetry), axis: usize| {
        f64::from(sent.velocity_world_m_s[axis]) - f64::from(truth.velocity_world_m_s[axis])
    };
    for axis in 0..2 {
        let steps: Vec<f64> = samples
            .windows(2)
            .map(|w| error(&w[1], axis) - error(&w[0], axis))
            .collect();
        assert_gaussian(
            &format!("bias steps, axis {axis}"),
            &steps,
            0.0,
            walk * 0.2f64.sqrt(),
        );
    }
    assert!(samples.iter().all(|s| error(s, 2) == 0.0));
    // Limited: a fast walk spends its time at the limit, never beyond.
    let limit = 0.05;
    let samples = run(
        only(|e| {
            e.velocity_bias_walk_m_s_per_sqrt_s = 0.1;
            e.velocity_bias_limit_m_s = limit;
        }),
        23,
        5_000,
    );
    // The f32 the drone sends rounds by far less than 1e-6 m/s.
    let worst = samples
        .iter()
        .flat_map(|s| [error(s, 0).abs(), error(s, 1).abs()])
        .fold(0.0, f64::max);
    assert!(worst <= limit + 1e-6, "bias {worst} beyond {limit}");
    assert!(worst >= limit - 1e-6, "the walk reached its limit: {worst}");
}

#[test]
fn altitude_and_attitude_noise_have_the_configured_deviation() {
    let samples = run(
        only(|e| {
            e.altitude_noise_sigma_m = 0.02;
            e.attitude_noise_sigma_deg = 0.5;
        }),
        24,
        20_000,
    );
    let column = |f: fn(&Telemetry) -> f32| -> Vec<f64> {
        samples
            .iter()
            .map(|(truth, sent)| f64::from(f(sent)) - f64::from(f(truth)))
            .collect()
    };
    assert_gaussian("altitude", &column(|t| t.altitude_m), 0.0, 0.02);
    let sigma_rad = 0.5f64.to_radians();
    assert_gaussian("roll", &column(|t| t.roll_rad), 0.0, sigma_rad);
    assert_gaussian("pitch", &column(|t| t.pitch_rad), 0.0, sigma_rad);
    assert_gaussian("yaw", &column(|t| t.yaw_rad), 0.0, sigma_rad);
}

#[test]
fn the_yaw_offset_starts_where_configured_drifts_and_rotates_the_velocity() {
    let initial_deg = 30.0;
    let walk_deg = 0.1;
    let samples = run(
        only(|e| {
            e.yaw_offset_initial_deg = initial_deg;
            e.yaw_offset_walk_deg_per_sqrt_s = walk_deg;
        }),
        25,
        20_000,
    );
    let offsets: Vec<f64> = samples
        .iter()
        .map(|(truth, sent)| wrap_angle_rad(f64::from(sent.yaw_rad) - f64::from(truth.yaw_rad)))
        .collect();
    // The first sample has had no time to drift.
    assert!((offsets[0] - initial_deg.to_radians()).abs() < 1e-6);
    let steps: Vec<f64> = offsets.windows(2).map(|w| w[1] - w[0]).collect();
    assert_gaussian(
        "yaw offset steps",
        &steps,
        0.0,
        walk_deg.to_radians() * 0.2f64.sqrt(),
    );
    // The velocity is reported in the same rotated frame: R(offset) · v.
    for ((truth, sent), offset) in samples.iter().zip(&offsets) {
        let [vx, vy, vz] = truth.velocity_world_m_s.map(f64::from);
        let (sin, cos) = offset.sin_cos();
        let expected = [cos * vx - sin * vy, sin * vx + cos * vy, vz];
        for (got, want) in sent.velocity_world_m_s.iter().zip(expected) {
            assert!(
                (f64::from(*got) - want).abs() < 1e-5,
                "{sent:?} vs {expected:?}"
            );
        }
    }
}

#[test]
fn landed_the_speed_and_altitude_are_exact_and_the_attitude_is_not() {
    let mut m = model(TelemetryErrors::default(), 26);
    for k in 0..50 {
        let truth = Telemetry {
            flying_state: FlyingState::Landed,
            ..truth_at(k * SAMPLE_NS)
        };
        let sent = m.apply(&truth);
        assert_eq!(sent.velocity_world_m_s, truth.velocity_world_m_s);
        assert_eq!(sent.altitude_m, truth.altitude_m);
        assert_ne!(sent.roll_rad, truth.roll_rad);
    }
}

#[test]
fn each_bad_figure_is_refused_with_its_name() {
    type Set = fn(&mut TelemetryErrors, f64);
    let fields: [(&str, Set); 7] = [
        ("velocity_noise_sigma_m_s", |e, v| {
            e.velocity_noise_sigma_m_s = v
        }),
        ("velocity_bias_walk_m_s_per_sqrt_s", |e, v| {
            e.velocity_bias_walk_m_s_per_sqrt_s = v
        }),
        ("velocity_bias_limit_m_s", |e, v| {
            e.velocity_bias_limit_m_s = v
        }),
        ("altitude_noise_sigma_m", |e, v| {
            e.altitude_noise_sigma_m = v
        }),
        ("attitude_noise_sigma_deg", |e, v| {
            e.attitude_noise_sigma_deg = v
        }),
        ("yaw_offset_initial_deg", |e, v| {
            e.yaw_offset_initial_deg = v
        }),
        ("yaw_offset_walk_deg_per_sqrt_s", |e, v| {
            e.yaw_offset_walk_deg_per_sqrt_s = v
        }),
    ];
    for (name, set) in fields {
        let bad_values: &[f64] = if name == "yaw_offset_initial_deg" {
            &[f64::NAN, f64::INFINITY, -181.0, 181.0]
        } else if name.contains("_deg") {
            &[f64::NAN, f64::INFINITY, -0.1, 361.0]
        } else {
            &[f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.1]
        };
        for &value in bad_values {
            let mut errors = TelemetryErrors::default();
            set(&mut errors, value);
            let Err(error) = TelemetryErrorModel::new(errors, 1) else {
                panic!("{name} = {value} accepted");
            };
            assert!(
                error.to_string().contains(&format!("`{name}`")),
                "{name} = {value}: {error}"
            );
        }
    }
}

fn any_truth() -> impl Strategy<Value = Telemetry> {
    use std::f32::consts::PI;
    (
        any::<u64>(),
        proptest::sample::select(vec![
            FlyingState::Landed,
            FlyingState::TakingOff,
            FlyingState::Hovering,
            FlyingState::Flying,
            FlyingState::Landing,
            FlyingState::Emergency,
        ]),
        (-PI..=PI, -PI..=PI, -PI..=PI),
        (-50f32..50.0, -50f32..50.0, -50f32..50.0),
        -10f32..200.0,
    )
        .prop_map(
            |(t_ns, state, (roll, pitch, yaw), (vx, vy, vz), altitude)| Telemetry {
                flying_state: state,
                roll_rad: roll,
                pitch_rad: pitch,
                yaw_rad: yaw,
                velocity_world_m_s: [vx, vy, vz],
                altitude_m: altitude,
                camera_tilt_deg: 0.0,
                battery_pct: 50,
                ..Telemetry::measured_at(t_ns)
            },
        )
}

fn metric_figure() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..10.0, 0.0..1e300, Just(f64::MAX)]
}

fn angle_figure() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), Just(360.0), 0.0..=360.0]
}

proptest! {
    #[test]
    fn exact_errors_send_the_truth_bit_for_bit(
        truths in proptest::collection::vec(any_truth(), 1..30),
        seed in any::<u64>(),
    ) {
        let mut m = model(TelemetryErrors::EXACT, seed);
        for truth in truths {
            let sent = m.apply(&truth);
            prop_assert_eq!(sent.roll_rad.to_bits(), truth.roll_rad.to_bits());
            prop_assert_eq!(sent.pitch_rad.to_bits(), truth.pitch_rad.to_bits());
            prop_assert_eq!(sent.yaw_rad.to_bits(), truth.yaw_rad.to_bits());
            prop_assert_eq!(sent, truth);
        }
    }

    #[test]
    fn extreme_figures_never_give_nan_or_panic(
        (noise, walk, limit, altitude) in (metric_figure(), metric_figure(), metric_figure(), metric_figure()),
        (attitude, yaw_walk) in (angle_figure(), angle_figure()),
        yaw_initial in -180.0f64..=180.0,
        truths in proptest::collection::vec(any_truth(), 1..30),
        seed in any::<u64>(),
    ) {
        let errors = TelemetryErrors {
            velocity_noise_sigma_m_s: noise,
            velocity_bias_walk_m_s_per_sqrt_s: walk,
            velocity_bias_limit_m_s: limit,
            altitude_noise_sigma_m: altitude,
            attitude_noise_sigma_deg: attitude,
            yaw_offset_initial_deg: yaw_initial,
            yaw_offset_walk_deg_per_sqrt_s: yaw_walk,
        };
        let mut m = model(errors, seed);
        for truth in truths {
            let sent = m.apply(&truth);
            let values = [
                sent.roll_rad,
                sent.pitch_rad,
                sent.yaw_rad,
                sent.altitude_m,
                sent.velocity_world_m_s[0],
                sent.velocity_world_m_s[1],
                sent.velocity_world_m_s[2],
            ];
            prop_assert!(values.iter().all(|v| !v.is_nan()), "{:?}", sent);
            prop_assert!(sent.yaw_rad.abs() <= std::f32::consts::PI, "{}", sent.yaw_rad);
            prop_assert!(m.velocity_bias_m_s.iter().all(|b| b.abs() <= limit));
        }
    }
}
