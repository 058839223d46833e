//! The pose's own uncertainty (`PoseEstimate::position_sigma_m`) against the
//! geofence, at the controller's interface: the MPC plans against the
//! geofence shrunk by k·σ, a hold or a return aims inside that fence, the
//! breach rules and their brake still compare the estimate with the geofence
//! itself, a σ above `max_position_sigma_m` (or not a number ≥ 0) is a lost
//! pose, and σ = 0 plans exactly as the geofence alone did. The closed-loop
//! flights with a biased pose are in `closed_loop_tests.rs`.

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_msgs::Tick;
use skyframe_msgs::link::{FlyingState, PilotCommand, Telemetry};

use crate::mpc::{Mpc, MpcRequest, MpcState};
use crate::{
    Aabb, ControlConfig, ControlInputs, Controller, Fallback, FlightState, MissionEvent,
    PoseEstimate, Reason, Subject, Trigger, pcmd,
};

const MS: u64 = 1_000_000;

/// A pose, telemetry, link and detections all fresh at `tick` (also the
/// controller's own tests' inputs).
pub(crate) fn inputs<'a>(
    tick: Tick,
    pose: PoseEstimate,
    subjects: &'a [Subject],
) -> ControlInputs<'a> {
    ControlInputs {
        pose: Some(PoseEstimate {
            t_ns: tick.t_ns,
            ..pose
        }),
        target_world_m: Some([0.0, 0.0, 1.2]),
        subjects,
        framing: None,
        detections_t_ns: Some(tick.t_ns),
        link_last_rx_t_ns: Some(tick.t_ns),
        camera_pose_t_ns: Some(tick.t_ns),
        camera_pose_tracking: true,
        telemetry: Some(Telemetry {
            t_ns: tick.t_ns,
            flying_state: if tick.index == 0 {
                FlyingState::Landed
            } else {
                FlyingState::Hovering
            },
            battery_pct: 90,
            ..Default::default()
        }),
        mission: if tick.index == 0 {
            MissionEvent::Start
        } else {
            MissionEvent::None
        },
        mission_abort: false,
        photo_framed: true,
        sigterm: false,
    }
}

fn pose_at(position_world_m: [f64; 3], position_sigma_m: f64) -> PoseEstimate {
    PoseEstimate {
        position_world_m,
        tracking: true,
        position_sigma_m,
        ..Default::default()
    }
}

/// Ticks 0 (take-off) and 1 (airborne: Search) at `pose`.
fn searching(cfg: ControlConfig, pose: PoseEstimate) -> Controller {
    let mut c = Controller::new(cfg).unwrap();
    for i in 0..2 {
        let t = Tick::at_index(i);
        c.step(t, &inputs(t, pose, &[]));
    }
    assert_eq!(c.state(), FlightState::Search);
    c
}

/// The geofence shrunk by `inward_m` on every side, written out from the config.
fn shrunk(cfg: &ControlConfig, inward_m: f64) -> Aabb {
    Aabb {
        min_m: [0, 1, 2].map(|i| cfg.search_box.min_m[i] - cfg.geofence_margin_m + inward_m),
        max_m: [0, 1, 2].map(|i| cfg.search_box.max_m[i] + cfg.geofence_margin_m - inward_m),
    }
}

fn assert_box_near(a: Aabb, b: Aabb) {
    for i in 0..3 {
        assert!((a.min_m[i] - b.min_m[i]).abs() < 1e-12, "{a:?} vs {b:?}");
        assert!((a.max_m[i] - b.max_m[i]).abs() < 1e-12, "{a:?} vs {b:?}");
    }
}

/// On the first Search tick the controller's whole MPC request is known from
/// outside (no tilt, no previous command, no disturbance estimate, no previous
/// plan), so its plan can be recomputed with a fresh MPC. With σ = 0 that is
/// the request against the geofence itself, as before σ existed, and the
/// command, plan and solver agree bit for bit; with σ > 0 the fence the
/// controller used is the geofence shrunk by k·σ.
#[test]
fn sigma_zero_plans_exactly_against_the_geofence() {
    let cfg = ControlConfig::default();
    let b = cfg.search_box;
    // Inside the fence shrunk for σ = 0.2, so the fence is armed at both σ.
    let inner = shrunk(&cfg, cfg.geofence_sigma_factor * 0.2);
    for seed in 0..12 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let subjects: Vec<Subject> = (0..rng.random_range(0..4))
            .map(|_| Subject {
                floor_position_m: [rng.random_range(-2.0..2.0), rng.random_range(-1.5..1.5)],
                radius_m: rng.random_range(0.1..0.4),
            })
            .collect();
        let position = [0, 1, 2].map(|i| rng.random_range(inner.min_m[i]..inner.max_m[i]));
        let velocity = [0, 1, 2].map(|_| rng.random_range(-0.8..0.8));
        let yaw = rng.random_range(-3.0..3.0);
        let target = [0, 1, 2].map(|i| rng.random_range(b.min_m[i] - 1.0..b.max_m[i] + 1.0));
        for sigma_m in [0.0, 0.2] {
            let pose = PoseEstimate {
                velocity_world_m_s: velocity,
                yaw_rad: yaw,
                ..pose_at(position, sigma_m)
            };
            let mut c = Controller::new(cfg).unwrap();
            let mut out = None;
            for i in 0..2 {
                let t = Tick::at_index(i);
                let mut inp = inputs(t, pose, &subjects);
                inp.target_world_m = Some(target);
                out = Some(c.step(t, &inp));
            }
            let d = out.unwrap().diagnostics;
            let fence = d.mpc_fence.expect("a plan");
            if sigma_m == 0.0 {
                assert_eq!(fence, cfg.geofence(), "seed {seed}");
            } else {
                assert_box_near(fence, shrunk(&cfg, cfg.geofence_sigma_factor * sigma_m));
            }
            let state = MpcState {
                position_m: position,
                velocity_m_s: velocity,
                tilt_world_rad: pcmd::body_to_world_tilt(yaw, [0.0; 2]),
            };
            let model = *Mpc::new(&cfg).model();
            let plan = Mpc::new(&cfg)
                .solve(&MpcRequest {
                    state,
                    target_m: b.clamp(target),
                    previous_command: [0.0; 3],
                    subjects: &subjects,
                    fence,
                    disturbance_m_s2: [0.0; 3],
                    max_speed_m_s: cfg.max_speed_m_s(sigma_m),
                })
                .unwrap();
            // The plan's tilt, limited as the last command may need
            // (`link_loss`; the fence is armed from the first tick here).
            let ([x, y], limited) = crate::link_loss::limit_for_link_loss(
                &model,
                &cfg.airframe,
                cfg.limits.max_tilt_deg.to_radians(),
                &state,
                [plan.command[0], plan.command[1]],
                [0.0; 3],
                &fence,
            );
            assert_eq!(limited, d.link_loss_limited, "seed {seed}, σ {sigma_m}");
            let w = d.world_command;
            assert_eq!(
                [
                    w.tilt_world_rad[0],
                    w.tilt_world_rad[1],
                    w.vertical_speed_m_s
                ],
                [x, y, plan.command[2]],
                "seed {seed}, σ {sigma_m}"
            );
            assert_eq!(d.mpc_predicted_positions_m, plan.predicted_positions_m);
            assert_eq!(d.mpc_solver, Some(plan.solver));
            assert_eq!(d.mpc_max_slack, Some(plan.max_slack));
        }
    }
}

#[test]
fn hold_point_and_home_aim_inside_the_shrunk_fence() {
    let cfg = ControlConfig::default();
    let sigma_m = 0.2;
    // Inside the geofence (x ≤ 1.8), outside the shrunk one after the
    // tightening (x ≤ 1.8 − 0.4 − 0.15 = 1.25).
    let pose = pose_at([1.6, 0.0, 1.2], sigma_m);
    let reachable = shrunk(
        &cfg,
        cfg.mpc.tightening_m + cfg.geofence_sigma_factor * sigma_m,
    );

    // A degraded link holds position (R11): at the hold's start, clamped.
    let mut c = searching(cfg, pose);
    let last_rx = Tick::at_index(1).t_ns;
    let mut out = None;
    for i in 2..40 {
        let t = Tick::at_index(i);
        let mut inp = inputs(t, pose, &[]);
        inp.link_last_rx_t_ns = Some(last_rx);
        let o = c.step(t, &inp);
        assert_eq!(o.diagnostics.fallback, None, "tick {i}");
        if o.state == FlightState::Hold {
            out = Some(o);
            break;
        }
    }
    let out = out.expect("a hold");
    assert_eq!(out.reason, Some(Reason::Trigger(Trigger::LinkDegraded)));
    let hold = out.diagnostics.position_target_m.unwrap();
    assert!((hold[0] - reachable.max_m[0]).abs() < 1e-12, "{hold:?}");
    assert_eq!([hold[1], hold[2]], [0.0, 1.2]);

    // Battery low returns home, [0, 0, 1.0]: its z is below the shrunk
    // fence's floor (0.5 + 0.4 + 0.15 = 1.05).
    for (sigma_m, home_z) in [(0.0, 1.0), (sigma_m, reachable.min_m[2])] {
        let mut c = searching(cfg, pose_at([0.0, 0.0, 1.2], sigma_m));
        let t = Tick::at_index(2);
        let mut inp = inputs(t, pose_at([0.0, 0.0, 1.2], sigma_m), &[]);
        if let Some(tel) = inp.telemetry.as_mut() {
            tel.battery_pct = cfg.failsafe.battery_low_pct;
        }
        let out = c.step(t, &inp);
        assert_eq!(out.state, FlightState::Return);
        let target = out.diagnostics.position_target_m.unwrap();
        assert_eq!([target[0], target[1]], [0.0, 0.0]);
        assert!(
            (target[2] - home_z).abs() < 1e-12,
            "σ {sigma_m}: {target:?}"
        );
    }
}

/// A return whose pose's sigma changes every tick keeps one home target (the
/// shrunk fence moves it by centimetres, and a moving target would restart
/// the settling forever), settles there and lands; a sigma that moves the
/// clamped home by more than the settle radius moves the target.
#[test]
fn the_return_keeps_its_home_while_the_sigma_wobbles_and_lands() {
    let cfg = ControlConfig::default();
    let home_pose = |sigma_m: f64| pose_at(cfg.failsafe.home_m, sigma_m);
    let mut c = searching(cfg, home_pose(0.1));
    let mut targets = Vec::new();
    let mut landed_at = None;
    for i in 2..200u64 {
        let t = Tick::at_index(i);
        // 0.08..0.12 m: the shrunk fence's floor moves by ±4 cm per tick.
        let sigma_m = 0.1 + 0.02 * if i % 2 == 0 { 1.0 } else { -1.0 };
        let mut inp = inputs(t, home_pose(sigma_m), &[]);
        if let Some(tel) = inp.telemetry.as_mut() {
            tel.battery_pct = cfg.failsafe.battery_low_pct;
        }
        let out = c.step(t, &inp);
        if out.state == FlightState::Return {
            targets.push(out.diagnostics.position_target_m.unwrap());
        }
        if out.state == FlightState::Land {
            landed_at = Some(i);
            break;
        }
    }
    assert!(!targets.is_empty());
    assert!(targets.iter().all(|t| *t == targets[0]), "{targets:?}");
    assert_eq!(
        c.state(),
        FlightState::Land,
        "settled and landed (tick {landed_at:?})"
    );
    // A sigma jump that moves the clamped home by more than the radius: at
    // σ 0.28 the shrunk floor is 0.5 + 0.15 + 0.56 = 1.21 m, home's 1.0 m
    // moves up 0.21 m (radius 0.1 m).
    let far = 0.28;
    let mut c = searching(cfg, home_pose(0.0));
    let mut step = |i: u64, sigma_m: f64| {
        let t = Tick::at_index(i);
        let mut inp = inputs(t, home_pose(sigma_m), &[]);
        if let Some(tel) = inp.telemetry.as_mut() {
            tel.battery_pct = cfg.failsafe.battery_low_pct;
        }
        c.step(t, &inp).diagnostics.position_target_m.unwrap()
    };
    let first = step(2, 0.0);
    let moved = step(3, far);
    assert!(
        moved[2] > first[2] + cfg.settle.radius_m,
        "{first:?} -> {moved:?}"
    );
}

/// The breach rules compare the estimate with the geofence itself: a pose
/// inside the geofence but outside the shrunk fence is flown back in by the
/// MPC (no breach); a pose beyond the geofence brakes towards the shrunk
/// fence (after the tightening).
#[test]
fn breach_uses_the_geofence_and_the_brake_aims_inside_the_shrunk_fence() {
    let cfg = ControlConfig::default();
    let sigma_m = 0.2;
    let mut c = searching(cfg, pose_at([1.0, 0.0, 1.2], sigma_m));
    let t = Tick::at_index(2);
    let out = c.step(t, &inputs(t, pose_at([1.7, 0.0, 1.2], sigma_m), &[]));
    assert_eq!(out.state, FlightState::Search);
    assert_eq!(out.reason, None);
    assert_eq!(out.diagnostics.fallback, None);
    assert_eq!(out.diagnostics.geofence_excursion_m, Some(0.0));
    // Facing +x, back inwards is nose up.
    assert!(out.pilot.pitch_pct < 0, "{:?}", out.pilot);

    let t = Tick::at_index(3);
    let out = c.step(t, &inputs(t, pose_at([1.85, 0.0, 1.2], sigma_m), &[]));
    assert_eq!(out.state, FlightState::Return);
    assert_eq!(out.reason, Some(Reason::Trigger(Trigger::GeofenceBreach)));
    assert_eq!(out.diagnostics.fallback, Some(Fallback::OutsideFence));
    assert!((out.diagnostics.geofence_excursion_m.unwrap() - 0.05).abs() < 1e-12);
    // The brake: 0.3 rad/m towards x = 1.8 − 0.4 − 0.15 = 1.25 (no velocity).
    let want = 0.3 * (1.25 - 1.85);
    let got = out.diagnostics.world_command.tilt_world_rad[0];
    assert!((got - want).abs() < 1e-12, "{got} vs {want}");
}

/// A take-off spot under the geofence's edge (inside its footprint, as the
/// pre-flight check wants it; below the fence): an estimate that strays in and
/// out of the geofence by less than k·σ does not arm the fence, so its strays
/// are no breach; once it is inside the shrunk fence the fence is armed and
/// the next excursion is one.
#[test]
fn the_fence_arms_only_inside_the_shrunk_fence() {
    let cfg = ControlConfig::default();
    let sigma_m = 0.1;
    let edge_x = cfg.geofence().max_m[0];
    let mut c = searching(cfg, pose_at([edge_x - 0.05, 0.0, 0.0], sigma_m));
    let strays = [-0.05, 0.1, -0.15, 0.05, -0.1, 0.15];
    for (i, dx) in strays.into_iter().enumerate() {
        let t = Tick::at_index(2 + i as u64);
        let out = c.step(
            t,
            &inputs(t, pose_at([edge_x + dx, 0.0, 1.2], sigma_m), &[]),
        );
        assert_eq!(out.state, FlightState::Search, "stray {dx} m");
        assert_ne!(out.diagnostics.fallback, Some(Fallback::OutsideFence));
    }
    let inside_x = edge_x - cfg.geofence_sigma_factor * sigma_m - 0.01;
    let t = Tick::at_index(8);
    let out = c.step(t, &inputs(t, pose_at([inside_x, 0.0, 1.2], sigma_m), &[]));
    assert_eq!(out.state, FlightState::Search);
    let t = Tick::at_index(9);
    let out = c.step(
        t,
        &inputs(t, pose_at([edge_x + 0.05, 0.0, 1.2], sigma_m), &[]),
    );
    assert_eq!(out.state, FlightState::Return);
    assert_eq!(out.reason, Some(Reason::Trigger(Trigger::GeofenceBreach)));
}

/// A σ above `max_position_sigma_m` is a lost pose: hold attitude (hover
/// PCMD, flag 0) at once, land `pose_lost_land_ms` after the first such
/// tick. σ exactly at the limit is still usable.
#[test]
fn a_too_uncertain_pose_holds_attitude_then_lands() {
    let cfg = ControlConfig::default();
    let max = cfg.max_position_sigma_m;
    let here = [0.0, 0.0, 1.2];
    let mut c = searching(cfg, pose_at(here, 0.0));
    for i in 2..10 {
        let t = Tick::at_index(i);
        let out = c.step(t, &inputs(t, pose_at(here, max), &[]));
        assert_eq!(out.state, FlightState::Search, "tick {i}");
        assert_ne!(out.pilot, PilotCommand::HOVER);
    }
    let t0 = Tick::at_index(10);
    let out = c.step(t0, &inputs(t0, pose_at(here, max * 1.01), &[]));
    assert_eq!(out.state, FlightState::Hold);
    assert_eq!(out.reason, Some(Reason::Trigger(Trigger::PoseLost)));
    assert_eq!(out.pilot, PilotCommand::HOVER);
    assert_eq!(out.diagnostics.geofence_excursion_m, None);
    let deadline = t0.t_ns + cfg.failsafe.pose_lost_land_ms * MS;
    let mut i = 11;
    let landed_at = loop {
        let t = Tick::at_index(i);
        let out = c.step(t, &inputs(t, pose_at(here, max * 1.01), &[]));
        if out.state != FlightState::Hold {
            assert_eq!(out.state, FlightState::Land);
            assert_eq!(out.reason, Some(Reason::Trigger(Trigger::PoseLost)));
            break t.t_ns;
        }
        assert_eq!(out.pilot, PilotCommand::HOVER, "tick {i}");
        i += 1;
        assert!(i < 200, "never landed");
    };
    assert!(landed_at >= deadline && landed_at < deadline + Tick::PERIOD_NS);
}

#[test]
fn a_sigma_that_is_not_a_number_at_least_zero_is_a_lost_pose() {
    for sigma_m in [f64::NAN, -0.01, f64::INFINITY, f64::NEG_INFINITY] {
        let mut c = searching(ControlConfig::default(), pose_at([0.0, 0.0, 1.2], 0.0));
        let t = Tick::at_index(2);
        let out = c.step(t, &inputs(t, pose_at([0.0, 0.0, 1.2], sigma_m), &[]));
        assert_eq!(out.state, FlightState::Hold, "σ {sigma_m}");
        assert_eq!(out.pilot, PilotCommand::HOVER);
    }
}

fn any_sigma() -> impl Strategy<Value = f64> {
    prop_oneof![
        0.0f64..0.35,
        -1.0e6f64..1.0e6,
        Just(0.0),
        Just(-0.0),
        Just(f64::MIN_POSITIVE),
        Just(f64::MAX),
        Just(f64::NAN),
        Just(f64::INFINITY),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// No σ panics or gives a non-finite command or plan; the same inputs
    /// give the same outputs.
    #[test]
    fn no_sigma_panics_or_gives_nan(
        steps in proptest::collection::vec(
            ((-3.0f64..3.0, -2.0f64..2.0, 0.0f64..3.0), -1.5f64..1.5, any_sigma()),
            1..12,
        ),
    ) {
        let subjects = [Subject { floor_position_m: [0.0, 1.5], radius_m: 0.3 }];
        let run = || {
            let mut c = Controller::new(ControlConfig::default()).unwrap();
            steps
                .iter()
                .enumerate()
                .map(|(i, &((x, y, z), v, sigma_m))| {
                    let t = Tick::at_index(i as u64);
                    let pose = PoseEstimate {
                        velocity_world_m_s: [v, -v, 0.2 * v],
                        ..pose_at([x, y, z], sigma_m)
                    };
                    c.step(t, &inputs(t, pose, &subjects))
                })
                .collect::<Vec<_>>()
        };
        let a = run();
        for o in &a {
            let w = o.diagnostics.world_command;
            prop_assert!(w.tilt_world_rad.iter().all(|v| v.is_finite()));
            prop_assert!(w.vertical_speed_m_s.is_finite() && w.yaw_rate_rad_s.is_finite());
            prop_assert!(o.diagnostics.mpc_predicted_positions_m.iter().flatten().all(|v| v.is_finite()));
            if let Some(f) = o.diagnostics.mpc_fence {
                for i in 0..3 {
                    prop_assert!(f.min_m[i] < f.max_m[i], "{:?}", f);
                }
            }
            for v in [o.pilot.roll_pct, o.pilot.pitch_pct, o.pilot.yaw_pct, o.pilot.gaz_pct] {
                prop_assert!((-100..=100).contains(&v));
            }
        }
        prop_assert_eq!(a, run());
    }
}
