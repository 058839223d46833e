//! `MissionStep` on hand-made inputs and on a `SimDrone` in lockstep.

use super::*;

fn pose_with(covariance_diag: [f64; 6]) -> Pose {
    Pose {
        covariance_diag,
        ..Default::default()
    }
}

/// slam-lite publishes a frame's time as `Lost`, then the same time as
/// `Tracking` once a marker fix lands on it: the second is taken. Before
/// it the controller is given no pose (the observer's estimate is a guess
/// at the origin, inside the fence, and would arm it).
#[test]
fn a_tracking_pose_at_a_lost_pose_s_time_is_taken() {
    use crate::mission::{MissionConfig, mission_spec, pose_message};
    let scene = crate::Scene::builtin("three-people").unwrap();
    let config = MissionConfig::for_scene(&scene, crate::planner::PlannerKind::Skyframe, 1);
    let mut step = MissionStep::new(mission_spec(&scene, &config)).unwrap();
    let mut pose = pose_message(
        &PoseEstimate {
            t_ns: 0,
            position_m: [0.0, -1.2, 1.0],
            yaw_rad: 0.0,
        },
        crate::scene::PoseSigma::EXACT,
    );
    pose.tracking_state = TrackingState::Lost as u8;
    let mut inputs = MissionInputs {
        tick: Tick::at_index(0),
        pose: Some(pose),
        ..MissionInputs::default()
    };
    let out = step.step(&inputs).unwrap();
    assert_eq!(
        out.estimate_position_m, [0.0; 3],
        "a lost pose is not taken"
    );
    assert!(!step.observer.is_initialised());
    pose.tracking_state = TrackingState::Tracking as u8;
    inputs.tick = Tick::at_index(1);
    inputs.pose = Some(pose);
    let out = step.step(&inputs).unwrap();
    assert_eq!(out.estimate_position_m, [0.0, -1.2, 1.0]);
}

/// A simulated mission whose pose sigma the test sets: above 2/3 of the
/// controller's limit the search pauses and flies back to where the pose
/// was last well anchored, at the box's lowest height; at 1/3 it resumes.
#[test]
fn an_uncertain_pose_pauses_the_search_for_a_flight_back_to_the_anchor() {
    use crate::mission::{MissionConfig, mission_spec, pose_message};
    use crate::{Scene, SimDrone};
    use skyframe_msgs::link::DroneLink;

    let scene = Scene::builtin("three-people").unwrap();
    let config = MissionConfig::for_scene(&scene, crate::planner::PlannerKind::Skyframe, 1);
    let mut drone = SimDrone::new(scene.clone(), config.dynamics, config.seed).unwrap();
    let mut step = MissionStep::new(mission_spec(&scene, &config)).unwrap();
    let limit_m = step.controller().config().max_position_sigma_m;
    let min_z_m = scene.search_box.min_m[2];
    let mut held = MissionInputs::default();
    let mut previous: Vec<DroneCommandMsg> = Vec::new();
    let mut sigma_m = 0.0_f64;
    let mut pause: Option<(u64, u32, [f64; 3])> = None;
    let mut resumed_with: Option<u32> = None;
    let mut final_observations = 0;
    for index in 0..(120 * Tick::RATE_HZ) {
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
        if let Some(pose) = drone.take_pose() {
            held.pose = Some(pose_message(&pose, crate::scene::PoseSigma::EXACT));
        }
        // The sigma the test sets holds from the next tick on, whether
        // or not a new frame came (the frame and tick grids drift).
        if let Some(message) = held.pose.as_mut() {
            message.covariance_diag[..3].fill(sigma_m * sigma_m);
        }
        if let Some(detections) = drone.take_detections() {
            held.detections = Some(detections);
        }
        held.tick = tick;
        let out = step.step(&held).unwrap();
        previous = out.commands.clone();
        final_observations = out.observations;
        match (pause, resumed_with) {
            (None, _) if out.observations >= 2 && !step.reanchoring() => {
                // The pose grows uncertain mid-search.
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
fn position_sigma_is_the_largest_position_standard_deviation() {
    // The simulator's marker pose: exactly 0, so the controller flies as before.
    let exact = position_sigma_m(&pose_with([0.0; 6]));
    assert_eq!(exact.to_bits(), 0.0f64.to_bits());
    let sigma = position_sigma_m(&pose_with([0.01, 0.0625, 0.0225, 9.0, 9.0, 9.0]));
    assert!((sigma - 0.25).abs() < 1e-15, "{sigma}");
    // The rotation variances do not enter.
    let sigma = position_sigma_m(&pose_with([0.0, 0.0, 0.0, f64::NAN, -1.0, 0.0]));
    assert_eq!(sigma, 0.0);
    for bad in [f64::NAN, -1e-9, f64::INFINITY, f64::NEG_INFINITY] {
        for axis in 0..3 {
            let mut diag = [0.01; 6];
            diag[axis] = bad;
            assert!(
                position_sigma_m(&pose_with(diag)).is_nan(),
                "{bad} at {axis}"
            );
        }
    }
}
