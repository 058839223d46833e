//! Simulated missions flown by the daemon's loop in lockstep
//! (`daemon::run_mission`: the loop runner on the simulated clock with the
//! simulated backend): completion inside the box, the pre-flight fence
//! check, counting the people, the Bebop's late link and its tuning,
//! slam-lite's pose on the rendered frames (`SimPose::Slam`), and `--runs`'
//! independence from its thread count.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::cell::RefCell;
use std::rc::Rc;

use skyframe_mission::PlannerKind;
use skyframe_mission::spec::ControlTuning;
use skyframe_runtime::daemon::run_mission;
use skyframe_runtime::mission::MissionOutputs;
use skyframe_sim::camera::Intrinsics;
use skyframe_sim::link::LinkTiming;
use skyframe_sim::report::{Runs, compare};
use skyframe_sim::truth::{TruthGrid, scene_scorer};
use skyframe_sim::{MissionConfig, MissionReport, Scene, SimPose};

#[test]
fn a_skyframe_mission_on_three_people_completes() {
    let scene = Scene::builtin("three-people").unwrap();
    let mut config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
    config.render_photo = false;
    let report = run_mission(&scene, &config, None).unwrap();
    eprintln!(
        "status {} outcome {:?} final {:?} dc {} obs {} search {} flight {} path {}",
        report.status,
        report.outcome,
        report.final_position_m,
        report.final_dc,
        report.observations.len(),
        report.search_time_s,
        report.flight_time_s,
        report.path_length_m
    );
    assert_eq!(report.status, "ok");
    assert!(
        scene.search_box.contains(report.final_position_m) || {
            let c = scene.search_box.clamp(report.final_position_m);
            (0..3)
                .map(|k| (c[k] - report.final_position_m[k]).powi(2))
                .sum::<f64>()
                .sqrt()
                < 0.1
        }
    );
}

/// A drone standing outside its fence's footprint never takes off: the pre-flight
/// check `in fence` keeps it on the ground (every other check passes), so the
/// mission ends without a flight.
#[test]
fn a_takeoff_spot_outside_the_fence_keeps_the_drone_on_the_ground() {
    let mut scene = Scene::builtin("three-people").unwrap();
    // 0.4 m behind the box: 0.1 m beyond the fence (geofence_margin_m 0.3).
    scene.takeoff.position_m = [0.0, scene.search_box.min_m[1] - 0.4];
    let mut config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
    config.render_photo = false;
    let report = run_mission(&scene, &config, None).unwrap();
    let checks = report.preflight.expect("the checks are recorded");
    assert_eq!(
        checks.named(),
        [
            ("link", true),
            ("landed", true),
            ("battery", true),
            ("camera pose", true),
            ("pose tracking", true),
            ("in fence", false),
            ("no abort", true),
        ]
    );
    assert_eq!(report.status, "preflight failed");
    assert!(report.photo.is_none());
    // The true path never left the floor.
    assert!(
        report.path.iter().all(|p| p.position_m[2] < 0.01),
        "{:?}",
        report
            .path
            .iter()
            .map(|p| p.position_m[2])
            .fold(0.0, f64::max)
    );
}

/// The worst horizontal estimate error while airborne and the ticks the
/// drone flew faster than 0.5 m/s.
fn fly(
    scene: &Scene,
    seed: u64,
    timing: LinkTiming,
    tuning: ControlTuning,
    max_mission_s: f64,
) -> (MissionReport, f64, u32) {
    let mut config = MissionConfig::for_scene(scene, PlannerKind::Skyframe, seed);
    config.render_photo = false;
    config.max_mission_s = max_mission_s;
    config.link_timing = timing;
    config.tuning = tuning;
    let estimates = Rc::new(RefCell::new(Vec::new()));
    let seen = Rc::clone(&estimates);
    let report = run_mission(
        scene,
        &config,
        Some(Box::new(move |_, o: &MissionOutputs| {
            seen.borrow_mut().push(o.estimate_position_m)
        })),
    )
    .unwrap();
    // The true path has one point per tick, as the outputs.
    let estimates = estimates.take();
    assert_eq!(estimates.len(), report.path.len());
    let (mut worst_error_m, mut fast_ticks) = (0.0_f64, 0);
    for (e, truth) in estimates.iter().zip(&report.path) {
        let (t, v) = (truth.position_m, truth.velocity_m_s);
        if t[2] > 0.5 {
            worst_error_m = worst_error_m.max((e[0] - t[0]).hypot(e[1] - t[1]));
            if v[0].hypot(v[1]) > 0.5 {
                fast_ticks += 1;
            }
        }
    }
    (report, worst_error_m, fast_ticks)
}

/// The Bebop's video pose alone (10 Hz, 267 ms late): the mission takes
/// its photo inside the fence on the fresh tuning, and the observer's
/// estimate stays within 10 cm of the truth, 6.8 cm on average over the
/// seeds' worst (it compares each late pose with its own past; moving
/// the pose on by the velocity for its age instead: 7.9–9.5 cm, 8.7 cm
/// on average, and the test's 7.5 cm fails).
#[test]
fn a_mission_on_the_bebop_s_late_video_pose_takes_its_photo_inside_the_fence() {
    let scene = Scene::builtin("three-people").unwrap();
    let timing = LinkTiming {
        telemetry_delay_ticks: 0,
        command_delay_ticks: 0,
        detection_delay_ticks: 0,
        ..LinkTiming::BEBOP
    };
    let mut total_error_m = 0.0;
    for seed in 1..=3 {
        let (report, worst_error_m, _) = fly(&scene, seed, timing, ControlTuning::Fresh, 90.0);
        assert_eq!(
            report.status, "ok",
            "seed {seed}: {:?}",
            report.state_changes
        );
        assert_eq!(report.max_geofence_excursion_m, 0.0, "seed {seed}");
        assert!(
            worst_error_m < 0.1,
            "seed {seed}: estimate {worst_error_m} m off"
        );
        total_error_m += worst_error_m;
    }
    let mean_m = total_error_m / 3.0;
    assert!(mean_m < 0.075, "mean worst estimate error {mean_m} m");
}

/// The whole Bebop link (late pose, telemetry and commands) and a pose
/// 5 cm noisy: on the fresh tuning the drone circles at full tilt and
/// never settles (seed 1 timed out, over 0.5 m/s on 2649 of its ~2700
/// airborne ticks); on the late-pose tuning each seed takes its photo,
/// lands at home and never leaves the fence. The mission gets 200 s: on this
/// pose and the telemetry's errors the model-based search took 120 s (its
/// cap), 90.3 s and 120 s on seeds 1–3, and the flight 151.1 s, 104.9 s and
/// 133.3 s (with exact telemetry: 91.6 s, 33.0 s, 120 s; 102.5 s, 43.3 s,
/// 135.3 s).
#[test]
fn on_the_whole_bebop_link_the_late_pose_tuning_takes_the_photo_and_lands() {
    let mut scene = Scene::builtin("three-people").unwrap();
    scene.noise.pose_position_sigma_m = 0.05;
    for seed in 1..=3 {
        let (report, _, fast_ticks) = fly(
            &scene,
            seed,
            LinkTiming::BEBOP,
            ControlTuning::LatePose,
            200.0,
        );
        assert_eq!(
            report.status, "ok",
            "seed {seed}: {:?}",
            report.state_changes
        );
        assert_eq!(report.max_geofence_excursion_m, 0.0, "seed {seed}");
        let landed_home = report.state_changes.iter().any(|c| {
            c.state == skyframe_control::FlightState::Land
                && c.reason == skyframe_control::Reason::Home
        });
        assert!(landed_home, "seed {seed}: {:?}", report.state_changes);
        assert!(fast_ticks < 600, "seed {seed}: {fast_ticks} fast ticks");
    }
}

/// `ExpectedSubjects::FromDetections`, the default: the mission counts the
/// people at the box's entry point, and the count is the scene's head count on
/// the built-in scenes (three in a row; five, two of them close).
#[test]
fn the_people_are_counted_from_the_detections_on_the_way_in() {
    for name in ["three-people", "five-people"] {
        let scene = Scene::builtin(name).unwrap();
        let config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
        assert!(!config.oracle_head_count, "the default counts");
        let report = run_mission(&scene, &config, None).unwrap();
        assert_eq!(report.expected_subjects, Some(scene.people.len()), "{name}");
        assert_eq!(report.status, "ok", "{name}");
    }
}

/// Nobody in front of the camera: no search on an empty room, the drone lands.
#[test]
fn with_nobody_to_count_the_mission_lands_without_a_search() {
    let mut scene = Scene::builtin("three-people").unwrap();
    scene.people.clear();
    let config = MissionConfig {
        render_photo: false,
        ..MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1)
    };
    let report = run_mission(&scene, &config, None).unwrap();
    assert_eq!(report.status, "no people seen");
    assert_eq!(report.expected_subjects, None);
    assert!(report.photo.is_none() && report.observations.is_empty());
    let landed = report.path.last().unwrap();
    assert!(landed.position_m[2] < 0.05, "on the ground: {landed:?}");
}

/// `--runs` on one thread or two: the same comparison, rows in job order.
#[test]
fn the_comparison_does_not_depend_on_the_thread_count() {
    let scene = Scene::builtin("three-people").unwrap();
    let k = Intrinsics::BEBOP2;
    let truth = TruthGrid::compute(&scene, &scene_scorer(&scene, &k), &k, [7, 4, 3]).unwrap();
    let mut base = MissionConfig::for_scene(&scene, PlannerKind::Grid, 0);
    // Short missions (they land at the cap): determinism, not results, is under test.
    base.max_mission_s = 12.0;
    let methods = [PlannerKind::Grid, PlannerKind::Skyframe];
    let run = |threads| {
        let runs = Runs {
            seed0: 4,
            runs: 3,
            threads,
        };
        let scenes = [(scene.clone(), truth.clone())];
        let fly = |scene: &Scene, config: &MissionConfig| run_mission(scene, config, None);
        let c = compare(&scenes, &base, &methods, runs, &fly, &|_, _| {}).unwrap();
        serde_json::to_string(&c).unwrap()
    };
    let one = run(1);
    assert_eq!(one, run(2));
    let c: serde_json::Value = serde_json::from_str(&one).unwrap();
    assert_eq!(c["runs"].as_array().unwrap().len(), 6);
    // Rows come in job order: methods in the order given, seeds ascending.
    assert_eq!(c["runs"][0]["method"], "grid");
    assert_eq!(c["runs"][3]["method"], "skyframe");
    assert_eq!(c["runs"][5]["seed"], 6);
}

/// `--pose slam`: slam-lite tracks the rendered frames inside the lockstep
/// tick (the scene's marker map, 10 Hz, handed over 267 ms late). The
/// mission takes its photo inside the fence on that pose, the pose is honest
/// against the truth at each frame's capture (at most 1 % of its samples
/// beyond 3 sigma, #20's target), and the same seed flies the same mission
/// tick for tick.
#[test]
fn a_mission_on_slam_lite_s_pose_is_honest_and_flies_the_same_twice() {
    let scene = Scene::builtin("three-people").unwrap();
    let mut config =
        MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 2).with_pose(SimPose::Slam);
    config.render_photo = false;
    let fly = || {
        let outputs = Rc::new(RefCell::new(Vec::new()));
        let seen = Rc::clone(&outputs);
        let report = run_mission(
            &scene,
            &config,
            Some(Box::new(move |_, o: &MissionOutputs| {
                seen.borrow_mut().push(format!("{o:?}"))
            })),
        )
        .unwrap();
        (report, outputs.take())
    };
    let (report, outputs) = fly();
    assert_eq!(report.status, "ok", "{:?}", report.state_changes);
    assert_eq!(report.max_geofence_excursion_m, 0.0);
    assert!(report.min_subject_distance_m > report.keep_out_m);
    let honesty = report.pose_honesty;
    // A pose every 3 ticks over the whole flight.
    assert!(
        honesty.samples as usize > report.path.len() / 4,
        "{} poses in {} ticks",
        honesty.samples,
        report.path.len()
    );
    assert!(
        honesty.beyond_3sigma_fraction() <= 0.01,
        "{} of {} beyond 3 sigma",
        honesty.beyond_3sigma,
        honesty.samples
    );
    let (again, outputs_again) = fly();
    assert_eq!(outputs, outputs_again, "the same mission twice");
    assert_eq!(report.final_dc.to_bits(), again.final_dc.to_bits());
}

/// `--pose slam` with the drone set down facing away from every marker: the
/// camera and slam-lite run (a pose arrives) but it is not `Tracking`, so the
/// pre-flight check `pose tracking` keeps the drone on the ground (#20: no
/// take-off without a Tracking pose). Facing the take-off marker, the same
/// scene takes off (the test above).
#[test]
fn with_the_markers_out_of_view_at_take_off_the_drone_stays_on_the_ground() {
    let mut scene = Scene::builtin("three-people").unwrap();
    scene.takeoff.yaw_deg = -90.0;
    let mut config =
        MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 2).with_pose(SimPose::Slam);
    config.render_photo = false;
    let report = run_mission(&scene, &config, None).unwrap();
    let checks = report.preflight.expect("the checks are recorded");
    assert_eq!(checks.failed(), ["pose tracking"], "{checks:?}");
    assert_eq!(report.status, "preflight failed");
    assert!(report.photo.is_none());
    let top_m = report
        .path
        .iter()
        .map(|p| p.position_m[2])
        .fold(0.0, f64::max);
    assert!(top_m < 0.01, "the drone left the floor: {top_m} m");
}
