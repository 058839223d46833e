//! The mission's brain (`skyframe_mission`) against the simulated world: the
//! observer on the airframe model, the subject tracker on a scene's people, the
//! mission step on a `SimDrone`. The brain's own tests, on hand-made inputs,
//! are in its crate.

use skyframe_mission::camera::{CameraPose, Intrinsics};
use skyframe_mission::observer::{Observer, PoseSample};
use skyframe_mission::step::MissionStep;
use skyframe_mission::subjects::{CONFIRM_HITS, SubjectTracker, foot_estimate};
use skyframe_msgs::LoopInputs;
use skyframe_msgs::link::{DroneLink, FlyingState, PilotCommand};
use skyframe_msgs::{DroneCommandMsg, TelemetryMsg, Tick, TrackingState};

use crate::SimDrone;
use crate::dynamics::Dynamics;
use crate::link::pose_message;
use crate::mission::{MissionConfig, mission_plan};
use crate::scene::{PoseSigma, Scene};
use crate::truth::true_detections;
use skyframe_mission::DynamicsParams;
use skyframe_mission::MissionSpec;
use skyframe_mission::PlannerKind;

fn camera(x: f64, y: f64, z: f64, yaw_rad: f64) -> CameraPose {
    CameraPose {
        position_world_m: [x, y, z],
        yaw_rad,
        tilt_rad: 0.0,
    }
}

/// slam-lite publishes a frame's time as `Lost`, then the same time as
/// `Tracking` once a marker fix lands on it: the second is taken. Before
/// it the controller is given no pose (the observer's estimate is a guess
/// at the origin, inside the fence, and would arm it).
#[test]
fn a_tracking_pose_at_a_lost_pose_s_time_is_taken() {
    let scene = Scene::builtin("three-people").unwrap();
    let config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
    let mut step =
        MissionStep::new(MissionSpec::from_plan(&mission_plan(&scene, &config))).unwrap();
    let mut pose = pose_message(
        &PoseSample {
            t_ns: 0,
            position_m: [0.0, -1.2, 1.0],
            yaw_rad: 0.0,
        },
        PoseSigma::EXACT,
    );
    pose.tracking_state = TrackingState::Lost as u8;
    let mut inputs = LoopInputs {
        tick: Tick::at_index(0),
        pose: Some(pose),
        ..LoopInputs::default()
    };
    let out = step.step(&inputs).unwrap();
    assert_eq!(
        out.estimate_position_m, [0.0; 3],
        "a lost pose is not taken"
    );
    assert!(!step.observer().is_initialised());
    pose.tracking_state = TrackingState::Tracking as u8;
    inputs.tick = Tick::at_index(1);
    inputs.pose = Some(pose);
    let out = step.step(&inputs).unwrap();
    assert_eq!(out.estimate_position_m, [0.0, -1.2, 1.0]);
}

/// One lockstep tick's inputs: the previous tick's commands sent to
/// `drone`, the drone polled at tick `index`, and its telemetry, pose (its x
/// moved by `offset_x_m`) and detections held in `held` for the step.
fn feed(
    drone: &mut SimDrone,
    held: &mut LoopInputs,
    previous: &mut Vec<DroneCommandMsg>,
    index: u64,
    offset_x_m: f64,
) {
    let tick = Tick::at_index(index);
    if index > 0 {
        for message in previous.drain(..) {
            if let Some(command) = message.command().unwrap() {
                drone.send(Tick::at_index(index - 1), command).unwrap();
            }
        }
    }
    let polled = drone.poll(tick).unwrap();
    if let Some(telemetry) = polled.telemetry {
        held.telemetry = Some(TelemetryMsg::from(telemetry));
    }
    if let Some(mut pose) = drone.take_pose() {
        pose.position_m[0] += offset_x_m;
        held.pose = Some(pose_message(&pose, PoseSigma::EXACT));
    }
    if let Some(detections) = drone.take_detections() {
        held.detections = Some(detections);
    }
    held.tick = tick;
}

/// A simulated mission whose pose sigma the test sets: above 2/3 of the
/// controller's limit the search pauses and flies back to where the pose
/// was last well anchored, at the box's lowest height; at 1/3 it resumes.
#[test]
fn an_uncertain_pose_pauses_the_search_for_a_flight_back_to_the_anchor() {
    let scene = Scene::builtin("three-people").unwrap();
    let config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
    let mut drone = SimDrone::new(scene.clone(), config.dynamics, config.seed).unwrap();
    let mut step =
        MissionStep::new(MissionSpec::from_plan(&mission_plan(&scene, &config))).unwrap();
    let limit_m = step.controller().config().max_position_sigma_m;
    let min_z_m = scene.search_box.min_m[2];
    let mut held = LoopInputs::default();
    let mut previous: Vec<DroneCommandMsg> = Vec::new();
    let mut sigma_m = 0.0_f64;
    let mut pause: Option<(u64, u32, [f64; 3])> = None;
    let mut resumed_with: Option<u32> = None;
    let mut final_observations = 0;
    for index in 0..(120 * Tick::RATE_HZ) {
        feed(&mut drone, &mut held, &mut previous, index, 0.0);
        // The sigma the test sets holds from the next tick on, whether
        // or not a new frame came (the frame and tick grids drift).
        if let Some(message) = held.pose.as_mut() {
            message.covariance_diag[..3].fill(sigma_m * sigma_m);
        }
        let out = step.step(&held).unwrap();
        previous = out.commands.clone();
        final_observations = out.observations;
        match (pause, resumed_with) {
            (None, _) if out.observations >= 1 && !step.reanchoring() => {
                // The pose grows uncertain mid-search (after the first
                // observation: the search may stop after its second).
                sigma_m = 0.7 * limit_m;
                pause = Some((index, out.observations, out.estimate_position_m));
            }
            (Some((at, observations, anchor_m)), None)
                if index > at && index <= at + 4 * Tick::RATE_HZ =>
            {
                assert!(step.reanchoring(), "tick {index}");
                assert_eq!(
                    out.observations, observations,
                    "no observation while paused"
                );
                let target_m = step.controller().config().search_box.clamp([
                    anchor_m[0],
                    anchor_m[1],
                    min_z_m,
                ]);
                assert_eq!(out.setpoint_m, Some(target_m), "tick {index}");
                if index == at + 4 * Tick::RATE_HZ {
                    // A marker fix: well anchored again.
                    sigma_m = 0.3 * limit_m;
                }
            }
            (Some((at, observations, _)), None) if index > at => {
                if !step.reanchoring() {
                    resumed_with = Some(observations);
                }
                assert!(
                    index <= at + 5 * Tick::RATE_HZ,
                    "still re-anchoring after the fix"
                );
            }
            _ => {}
        }
        if out.finished {
            break;
        }
    }
    let (_, paused_observations, _) = pause.expect("the search paused");
    assert!(resumed_with.is_some(), "the search resumed");
    assert!(
        final_observations > paused_observations,
        "the search went on after re-anchoring: {final_observations}"
    );
    assert!(step.outcome().is_some(), "the search converged");
}

#[test]
fn the_observer_tracks_the_prediction_between_telemetry_samples() {
    let params = DynamicsParams::default();
    let mut d = Dynamics::new(params, [0.0, 0.0], 0.0).unwrap();
    d.take_off();
    while d.state().flying_state != FlyingState::Hovering {
        d.step();
    }
    let mut o = Observer::new(params);
    o.update_pose(
        &PoseSample {
            t_ns: 0,
            position_m: d.state().position_m,
            yaw_rad: 0.0,
        },
        0,
    );
    let cmd = PilotCommand {
        pitch_pct: 50,
        flag: 1,
        ..PilotCommand::HOVER
    };
    d.set_pilot(cmd);
    for _ in 0..30 {
        o.predict(cmd, 1.0 / 30.0);
        for _ in 0..33 {
            d.step();
        }
    }
    // One second of open-loop prediction, ~1 ms of timing skew per tick.
    let v_true = d.state().velocity_m_s[0];
    let v_est = o.estimate().velocity_m_s[0];
    assert!(
        (v_true - v_est).abs() < 0.05 * v_true.abs(),
        "{v_true} vs {v_est}"
    );
}

#[test]
fn the_feet_of_the_built_in_scenes_land_near_the_true_axes() {
    let k = Intrinsics::BEBOP2;
    for name in Scene::builtin_names() {
        let scene = Scene::builtin(name).unwrap();
        // Low, from the back of the box, facing the people: every foot in view.
        let cam = camera(
            0.0,
            -0.75,
            0.8,
            scene.yaw_towards_subjects_rad([0.0, -0.75, 0.8]),
        );
        let mut tracker = SubjectTracker::new(k);
        for _ in 0..CONFIRM_HITS {
            tracker.update(&cam, &true_detections(&scene, &k, &cam));
        }
        let subjects = tracker.subjects();
        assert!(!subjects.is_empty(), "{name}");
        for s in &subjects {
            // Each estimate belongs to a person (occluded pairs merge into one box).
            let nearest = scene
                .people
                .iter()
                .map(|p| {
                    (p.position_m[0] - s.floor_position_m[0])
                        .hypot(p.position_m[1] - s.floor_position_m[1])
                })
                .fold(f64::INFINITY, f64::min);
            assert!(
                nearest < 0.45,
                "{name}: {s:?} is {nearest} m from every person"
            );
            assert!(s.radius_m > 0.1 && s.radius_m < 0.6, "{name}: {s:?}");
        }
    }
}

#[test]
fn a_single_unmerged_person_is_placed_within_ten_centimetres() {
    let k = Intrinsics::BEBOP2;
    let mut scene = Scene::builtin("three-people").unwrap();
    scene.people.truncate(1);
    let p = scene.people[0];
    let cam = camera(p.position_m[0] + 0.3, -0.5, 0.9, 0.0);
    let cam = CameraPose {
        yaw_rad: (p.position_m[1] - cam.position_world_m[1])
            .atan2(p.position_m[0] - cam.position_world_m[0]),
        ..cam
    };
    let d = true_detections(&scene, &k, &cam);
    let (floor_m, radius_m) = foot_estimate(&k, &cam, &d.boxes()[0]).expect("estimate");
    let error = (floor_m[0] - p.position_m[0]).hypot(floor_m[1] - p.position_m[1]);
    assert!(error < 0.1, "{floor_m:?} vs {:?}", p.position_m);
    assert!((radius_m - 0.5 * p.width_m).abs() < 0.05, "{radius_m}");
}

/// The search's timeout holds between observations: a pose that jumps by
/// ±0.2 m every 0.8 s (the drone never settles within the arrival
/// radius, as on a lossy emulator flight) ends the search at its timeout,
/// not at the mission's cap, and the mission goes on to frame its photo.
/// The timeout is shortened to 20 s for the test (it is what it is about).
#[test]
fn a_target_the_drone_cannot_settle_at_ends_the_search_at_its_timeout() {
    let scene = Scene::builtin("three-people").unwrap();
    let config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
    let mut drone = SimDrone::new(scene.clone(), config.dynamics, config.seed).unwrap();
    let mut spec = MissionSpec::from_plan(&mission_plan(&scene, &config));
    let timeout_s = 20.0;
    spec.search.timeout_s = timeout_s;
    let mut step = MissionStep::new(spec).unwrap();
    let mut held = LoopInputs::default();
    let mut previous: Vec<DroneCommandMsg> = Vec::new();
    let mut jitter_m = 0.0_f64;
    let mut framed_at_s = None;
    for index in 0..(90 * Tick::RATE_HZ) {
        let tick = Tick::at_index(index);
        // Jumps every 0.8 s: more than the observer smooths away.
        let sign = if (index / 24) % 2 == 0 { 1.0 } else { -1.0 };
        feed(&mut drone, &mut held, &mut previous, index, sign * jitter_m);
        let out = step.step(&held).unwrap();
        previous = out.commands.clone();
        if step.search_time_s(tick.t_s()) > 0.0 && jitter_m == 0.0 {
            // From the search's start (the people are counted).
            jitter_m = 0.2;
        }
        if framed_at_s.is_none()
            && step.controller().state() == skyframe_control::FlightState::Frame
        {
            framed_at_s = Some(tick.t_s());
        }
        if out.finished {
            break;
        }
    }
    let outcome = step.outcome().expect("the search ended");
    assert_eq!(outcome.reason, skyframe_viewpoint::StopReason::Timeout);
    let search_s = step.search_time_s(f64::NAN);
    assert!(
        (timeout_s..timeout_s + 0.05).contains(&search_s),
        "the search ran {search_s} s"
    );
    assert!(framed_at_s.is_some(), "the mission went on to frame");
}
