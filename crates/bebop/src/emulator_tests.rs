//! Drone-side tests with a scripted world and a simulated clock.

use std::convert::Infallible;

use super::*;
use proptest::prelude::*;
use skyframe_msgs::link::LinkInputs;

const MS: Duration = Duration::from_millis(1);

#[derive(Default)]
struct ScriptedWorld {
    commands: Vec<(u64, DroneCommand)>,
    next_telemetry: Option<Telemetry>,
}

impl DroneLink for ScriptedWorld {
    type Error = Infallible;

    fn send(&mut self, tick: Tick, command: DroneCommand) -> Result<(), Infallible> {
        self.commands.push((tick.t_ns, command));
        Ok(())
    }

    fn poll(&mut self, _tick: Tick) -> Result<LinkInputs, Infallible> {
        Ok(LinkInputs {
            telemetry: self.next_telemetry.take(),
            ..LinkInputs::default()
        })
    }
}

fn core_with(config: DroneConfig) -> DroneCore<ScriptedWorld> {
    let mut core = DroneCore::new(ScriptedWorld::default(), config, None, 7).unwrap();
    core.new_session(Duration::ZERO);
    core
}

fn core() -> DroneCore<ScriptedWorld> {
    core_with(DroneConfig::default())
}

fn command(command: &Command, seq: u8) -> Vec<u8> {
    command.to_frame(seq).unwrap().encode().unwrap()
}

fn decoded(datagrams: &[Vec<u8>]) -> Vec<Frame> {
    datagrams
        .iter()
        .flat_map(|d| {
            assert_eq!(
                frames(d).count(),
                1,
                "one frame per datagram (node-bebop reads only the first)"
            );
            frames(d).map(|f| f.unwrap())
        })
        .collect()
}

fn events_on(frames: &[Frame], buffer_id: u8) -> Vec<(u8, Event)> {
    frames
        .iter()
        .filter(|f| f.buffer_id == buffer_id && f.frame_type != FrameType::Ack)
        .map(|f| (f.seq, Event::decode(&f.payload).unwrap()))
        .collect()
}

#[test]
fn take_off_is_acked_applied_once_and_its_duplicate_acked_again() {
    let mut c = core();
    let take_off = [0x04, 0x0b, 0x01, 0x0b, 0, 0, 0, 0x01, 0x00, 0x01, 0x00];
    c.on_datagram(MS, &take_off).unwrap();
    c.on_datagram(2 * MS, &take_off).unwrap();
    let out = c.step(3 * MS).unwrap();
    // Doc §2.10: the drone's ACK for buffer 11 seq 1.
    assert!(out.contains(&vec![0x01, 0x8b, 0x01, 0x08, 0, 0, 0, 0x01]));
    assert!(out.contains(&vec![0x01, 0x8b, 0x02, 0x08, 0, 0, 0, 0x01]));
    let take_offs = c
        .world()
        .commands
        .iter()
        .filter(|(_, cmd)| *cmd == DroneCommand::TakeOff)
        .count();
    assert_eq!(take_offs, 1);
    assert_eq!(c.status().duplicates, 1);
}

#[test]
fn acks_of_acks_and_unknown_commands_are_harmless() {
    let mut c = core();
    // pyparrot acks the drone's ACK on buffer 11 (type 1).
    c.on_datagram(MS, &[0x01, 0x0b, 0x01, 0x08, 0, 0, 0, 0x01])
        .unwrap();
    // moveBy (1,0,7) is not modelled: still acked.
    let move_by = [
        0x04, 0x0b, 0x06, 0x1b, 0, 0, 0, 0x01, 0x00, 0x07, 0x00, 0x00, 0x00, 0x80, 0x3f, 0, 0, 0,
        0, 0, 0, 0, 0xbf, 0, 0, 0x80, 0x3e,
    ];
    c.on_datagram(2 * MS, &move_by).unwrap();
    let out = c.step(3 * MS).unwrap();
    assert!(out.contains(&vec![0x01, 0x8b, 0x01, 0x08, 0, 0, 0, 0x06]));
    assert_eq!(c.status().unknown_commands, 1);
    assert!(c.world().commands.is_empty());
}

#[test]
fn pyparrots_low_latency_emergency_is_obeyed_without_an_ack() {
    let mut c = core();
    // Doc §2.10: pyparrot sends Emergency as type 3 on buffer 12.
    c.on_datagram(
        MS,
        &[0x03, 0x0c, 0x01, 0x0b, 0, 0, 0, 0x01, 0x00, 0x04, 0x00],
    )
    .unwrap();
    let out = c.step(2 * MS).unwrap();
    assert!(out.iter().all(|d| d[0] != 0x01), "type 3 asks for no ACK");
    assert_eq!(
        c.world().commands,
        vec![(1_000_000, DroneCommand::Emergency)]
    );
    assert_eq!(c.status().emergencies, 1);
}

#[test]
fn all_settings_and_all_states_end_with_their_changed_event() {
    let mut c = core();
    c.on_datagram(MS, &command(&Command::AllSettings, 1))
        .unwrap();
    c.on_datagram(MS, &command(&Command::AllStates, 2)).unwrap();
    let mut got = Vec::new();
    let mut t = 2 * MS;
    for _ in 0..40 {
        let frames = decoded(&c.step(t).unwrap());
        for (seq, event) in events_on(&frames, buffer::D2C_EVENT) {
            got.push(event);
            let ack = Frame {
                frame_type: FrameType::Ack,
                buffer_id: buffer::D2C_EVENT + buffer::ACK_OFFSET,
                seq: 1,
                payload: vec![seq],
            };
            c.on_datagram(t, &ack.encode().unwrap()).unwrap();
        }
        t += MS;
    }
    let settings_end = got
        .iter()
        .position(|e| *e == Event::AllSettingsChanged)
        .unwrap();
    let states_end = got
        .iter()
        .position(|e| *e == Event::AllStatesChanged)
        .unwrap();
    assert!(
        got[..settings_end]
            .iter()
            .any(|e| matches!(e, Event::MaxTiltChanged { range_deg } if range_deg.current == 15.0))
    );
    assert!(settings_end < states_end);
    assert!(
        got[settings_end..states_end].contains(&Event::FlyingStateChanged {
            state: FlyingState::Landed
        })
    );
}

#[test]
fn without_pcmd_the_drone_hovers_on_its_own() {
    let mut c = core();
    let pcmd = Command::Pcmd(crate::command::Pcmd {
        use_roll_pitch: true,
        pitch_pct: 40,
        ..Default::default()
    });
    c.on_datagram(Duration::ZERO, &command(&pcmd, 1)).unwrap();
    c.step(499 * MS).unwrap();
    assert!(!c.status().holding_hover);
    c.step(500 * MS).unwrap();
    assert!(c.status().holding_hover);
    assert_eq!(
        c.world().commands.last(),
        Some(&(500_000_000, DroneCommand::Pilot(PilotCommand::HOVER)))
    );
    c.step(6000 * MS).unwrap();
    assert!(!c.status().controller_present, "5 s of silence");
    assert!(c.step(6100 * MS).unwrap().is_empty(), "nobody to talk to");
}

#[test]
fn telemetry_becomes_navdata_in_north_east_down() {
    // Exact telemetry, so the frame conversion alone decides the values.
    let mut c = core_with(DroneConfig {
        telemetry_errors: TelemetryErrors::EXACT,
        ..DroneConfig::default()
    });
    c.world_mut().next_telemetry = Some(Telemetry {
        flying_state: FlyingState::Flying,
        roll_rad: 0.1,
        pitch_rad: -0.2,
        yaw_rad: 0.5,
        velocity_world_m_s: [1.0, 2.0, 3.0],
        altitude_m: 1.25,
        camera_tilt_deg: 0.0,
        battery_pct: 87,
        ..Telemetry::measured_at(0)
    });
    let frames = decoded(&c.step(MS).unwrap());
    let navdata: Vec<Event> = events_on(&frames, buffer::D2C_NAVDATA)
        .into_iter()
        .map(|(_, e)| e)
        .collect();
    assert!(navdata.contains(&Event::AttitudeChanged {
        roll_rad: 0.1,
        pitch_rad: -0.2,
        yaw_rad: -0.5
    }));
    assert!(navdata.contains(&Event::SpeedChanged {
        speed_north_m_s: 1.0,
        speed_east_m_s: -2.0,
        speed_down_m_s: -3.0
    }));
    assert!(navdata.contains(&Event::AltitudeChanged { altitude_m: 1.25 }));
    assert!(navdata.contains(&Event::BatteryStateChanged { percent: 87 }));
    let first_event = events_on(&frames, buffer::D2C_EVENT);
    assert_eq!(
        first_event,
        vec![(
            1,
            Event::FlyingStateChanged {
                state: FlyingState::Flying
            }
        )]
    );
}

#[test]
fn the_drone_lands_itself_on_an_empty_battery_and_alerts_before() {
    let mut c = core();
    let sample = |battery_pct| Telemetry {
        flying_state: FlyingState::Hovering,
        battery_pct,
        ..Telemetry::default()
    };
    c.world_mut().next_telemetry = Some(sample(9));
    c.step(MS).unwrap();
    assert_eq!(c.status().auto_landings, 0);
    c.world_mut().next_telemetry = Some(sample(5));
    c.step(2 * MS).unwrap();
    assert_eq!(c.status().auto_landings, 1);
    assert_eq!(
        c.world().commands.last(),
        Some(&(2_000_000, DroneCommand::Land))
    );
    assert_eq!(c.status().emergencies, 0, "never an Emergency by itself");
}

proptest! {
    #[test]
    fn arbitrary_datagrams_never_panic(
        datagrams in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..80), 1..20),
    ) {
        let mut c = core();
        for (i, d) in datagrams.iter().enumerate() {
            let t = MS * (10 * i as u32);
            c.on_datagram(t, d).unwrap();
            c.step(t).unwrap();
        }
    }
}

/// A camera that yields a frame at every 30 Hz frame time, when switched on.
#[derive(Default)]
struct Camera {
    on: bool,
    next_frame: u64,
    rendered: Vec<u64>,
}

impl DroneLink for Camera {
    type Error = Infallible;

    fn send(&mut self, _tick: Tick, _command: DroneCommand) -> Result<(), Infallible> {
        Ok(())
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, Infallible> {
        let mut newest = None;
        while self.next_frame * 1_000_000_000 / 30 <= tick.t_ns {
            newest = Some(self.next_frame);
            self.next_frame += 1;
        }
        let frame = newest.filter(|_| self.on).map(|k| {
            self.rendered.push(k);
            skyframe_msgs::link::CameraFrame {
                t_ns: k * 1_000_000_000 / 30,
                width_px: 2,
                height_px: 2,
                bgr: vec![0; 12],
                damaged_mbs: Default::default(),
            }
        });
        Ok(LinkInputs {
            frame,
            ..LinkInputs::default()
        })
    }
}

#[test]
fn the_video_frame_interval_renders_every_other_frame_at_66_ms() {
    for (interval_ms, expected) in [(0, 61), (66, 31)] {
        let config = DroneConfig {
            video_frame_interval_ms: interval_ms,
            ..DroneConfig::default()
        };
        let mut c = DroneCore::new(
            Camera::default(),
            config,
            Some(|w: &mut Camera, on| w.on = on),
            1,
        )
        .unwrap();
        c.new_session(Duration::ZERO);
        let enable = Command::VideoEnable { enable: true };
        c.on_datagram(Duration::ZERO, &command(&enable, 1)).unwrap();
        // The radio thread steps every few milliseconds.
        let mut taken = 0;
        for step in 1..=(2000 / 4) {
            c.step(4 * step * MS).unwrap();
            taken += usize::from(c.take_frame().is_some());
        }
        let rendered = &c.world().rendered;
        assert_eq!(rendered.len(), taken);
        assert!(
            (expected - 1..=expected).contains(&taken),
            "interval {interval_ms} ms: {taken} frames in 2 s: {rendered:?}"
        );
        if interval_ms > 0 {
            assert!(
                rendered.windows(2).all(|w| w[1] - w[0] == 2),
                "{rendered:?}"
            );
        }
    }
}

// ---- Telemetry errors ----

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

/// A world that takes a sample on an absolute 200 ms grid (the newest one is
/// returned by the next poll), like `SimDrone`.
#[derive(Default)]
struct Sampler {
    next_ns: u64,
}

impl DroneLink for Sampler {
    type Error = Infallible;

    fn send(&mut self, _tick: Tick, _command: DroneCommand) -> Result<(), Infallible> {
        Ok(())
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, Infallible> {
        let mut telemetry = None;
        while self.next_ns <= tick.t_ns {
            telemetry = Some(truth_at(self.next_ns));
            self.next_ns += SAMPLE_NS;
        }
        Ok(LinkInputs {
            telemetry,
            ..LinkInputs::default()
        })
    }
}

/// The navdata a drone with `seed` sends in 3 s, stepped every `step`.
fn navdata(seed: u64, step: Duration) -> Vec<Event> {
    let mut c = DroneCore::new(Sampler::default(), DroneConfig::default(), None, seed).unwrap();
    c.new_session(Duration::ZERO);
    let mut got = Vec::new();
    let end = Duration::from_secs(3);
    let mut t = Duration::ZERO;
    while t <= end {
        let frames = decoded(&c.step(t).unwrap());
        got.extend(
            events_on(&frames, buffer::D2C_NAVDATA)
                .into_iter()
                .map(|(_, e)| e)
                .filter(|e| {
                    matches!(
                        e,
                        Event::AttitudeChanged { .. }
                            | Event::SpeedChanged { .. }
                            | Event::AltitudeChanged { .. }
                    )
                }),
        );
        // The last step at the end exactly, so both schedules poll its sample.
        t = if t < end {
            (t + step).min(end)
        } else {
            t + step
        };
    }
    got
}

#[test]
fn the_telemetry_does_not_depend_on_when_the_drone_is_stepped() {
    let every_4_ms = navdata(5, 4 * MS);
    assert_eq!(every_4_ms.len(), 3 * 16, "16 samples in 3 s, 3 events each");
    assert_eq!(every_4_ms, navdata(5, 33 * MS));
    assert_ne!(every_4_ms, navdata(6, 4 * MS));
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
fn the_default_errors_reach_the_wire() {
    let mut c = core();
    let truth = truth_at(0);
    c.world_mut().next_telemetry = Some(truth);
    let frames = decoded(&c.step(MS).unwrap());
    let speed = events_on(&frames, buffer::D2C_NAVDATA)
        .into_iter()
        .find_map(|(_, e)| match e {
            Event::SpeedChanged {
                speed_north_m_s, ..
            } => Some(speed_north_m_s),
            _ => None,
        })
        .unwrap();
    assert_ne!(speed, truth.velocity_world_m_s[0]);
    assert!((speed - truth.velocity_world_m_s[0]).abs() < 0.5);
    assert_eq!(
        c.status().telemetry,
        Some(truth),
        "the status keeps the truth"
    );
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
            let config = DroneConfig {
                telemetry_errors: errors,
                ..DroneConfig::default()
            };
            let Err(error) = DroneCore::new(ScriptedWorld::default(), config, None, 1) else {
                panic!("{name} = {value} accepted");
            };
            assert!(
                error.to_string().contains(&format!("`{name}`")),
                "{name} = {value}: {error}"
            );
        }
    }
}

#[test]
fn the_video_settings_are_checked() {
    for (config, name) in [
        (
            DroneConfig {
                video_idr_interval_frames: 0,
                ..DroneConfig::default()
            },
            "video_idr_interval_frames",
        ),
        (
            DroneConfig {
                video_frame_interval_ms: MAX_VIDEO_FRAME_INTERVAL_MS + 1,
                ..DroneConfig::default()
            },
            "video_frame_interval_ms",
        ),
    ] {
        let error = config.validate().unwrap_err();
        assert!(error.to_string().contains(&format!("`{name}`")), "{error}");
    }
    let longest = DroneConfig {
        video_frame_interval_ms: MAX_VIDEO_FRAME_INTERVAL_MS,
        video_idr_interval_frames: 1,
        ..DroneConfig::default()
    };
    assert_eq!(longest.validate(), Ok(()));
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
