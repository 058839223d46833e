//! A whole photo mission in lockstep on the 30 Hz tick grid: the driver of
//! [`MissionStep`] over a [`SimDrone`].
//!
//! Contract: [`run_mission`] owns the simulated drone and, each tick `k`, does
//! what `skyframe run`'s loop does with the simulator node: the drone applies
//! the commands of tick `k−1`'s outputs (sent at tick `k−1`'s time), advances
//! its world to tick `k`, and its newest telemetry, pose and detections
//! (held across ticks, as the loop's topics hold them) are handed to
//! [`MissionStep::step`]. So the per-tick outputs equal the daemon's for the
//! same scene and seed. The mission logic itself is `skyframe_mission::step`; this
//! module adds only the truth a simulator knows (the true path, the true pose
//! at the photo and its noise-free D^c) and the report. No wall clock: the
//! same scene, planner, config and seed give the same report bit for bit.

use std::ops::ControlFlow;

use skyframe_composition::{CompositionError, Gmm2};
use skyframe_control::{Subject, min_subject_distance};
use skyframe_msgs::link::{CameraFrame, DroneCommand};
use skyframe_msgs::{Detections, DroneCommandMsg, Tick, UnknownCommandKind};
use skyframe_viewpoint::{
    CompositionMap, ObservationRecord, Outcome, SearchConfig, SubjectEstimate,
};

use crate::drone::{SimDrone, SimError};
use crate::dynamics::DroneState;
use crate::faults::FaultSchedule;
use crate::link::{Faults, LinkError, LinkTiming, SimLink};
use crate::scene::Scene;
use crate::truth::{FenceWatch, PoseHonesty, true_dc};
use skyframe_mission::spec::{ControlTuning, ExpectedSubjects, MissionPlan, MissionSpec};
use skyframe_mission::step::{MissionOutputs, MissionStep, StateChange, StepError};
use skyframe_mission::{DynamicsParams, PlannerKind};
use skyframe_msgs::LoopInputs;

/// Why a mission could not run at all.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Step(#[from] StepError),
    #[error("composition: {0}")]
    Composition(#[from] CompositionError),
    #[error(transparent)]
    Command(#[from] UnknownCommandKind),
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// How a mission is flown.
#[derive(Debug, Clone)]
pub struct MissionConfig {
    pub planner: PlannerKind,
    pub seed: u64,
    /// Budgets and tuning; the method is set from `planner`, the box from the scene.
    pub search: SearchConfig,
    pub dynamics: DynamicsParams,
    /// The mission lands (status `timeout`) after this much simulated time.
    pub max_mission_s: f64,
    /// The faults injected between the drone and the mission step.
    pub faults: Faults,
    /// Render the photo (costly; whole-system tests may skip it).
    pub render_photo: bool,
    /// Render a camera frame every this many ticks for the tick callback
    /// (0: never; rendering does not change the mission).
    pub frame_every_ticks: u64,
    /// When the mission step sees the drone's samples and the drone its
    /// commands (the simulator's link is immediate; the Bebop's is not).
    pub link_timing: LinkTiming,
    /// How the controller is tuned: for a pose within the tick, or for a
    /// late one (`spec::ControlTuning`).
    pub tuning: ControlTuning,
    /// Tell the mission the scene's true head count as the people its photo
    /// should show (an oracle for benchmarks); by default it counts them from
    /// its detections, as on a real flight.
    pub oracle_head_count: bool,
}

/// After `max_mission_s` the mission lands; the driver gives up this much later.
pub const LANDING_GRACE_S: f64 = 30.0;

/// What a simulated flight is told before take-off: the scene's box,
/// take-off spot and reference, and the config's planner, seed, budgets,
/// airframe and tuning. The people the photo should show are counted from the
/// detections, unless the config hands the mission the scene's true head count.
pub fn mission_plan(scene: &Scene, config: &MissionConfig) -> MissionPlan {
    let mut search = config.search.clone();
    search.search_box = scene.search_box;
    MissionPlan {
        planner: config.planner,
        seed: config.seed,
        search,
        takeoff_m: scene.takeoff.position_m,
        reference: scene.reference.clone(),
        expected_subjects: if config.oracle_head_count {
            ExpectedSubjects::Count(scene.expected_subjects)
        } else {
            ExpectedSubjects::FromDetections
        },
        airframe: config.dynamics,
        tuning: config.tuning,
        max_mission_s: config.max_mission_s,
    }
}

impl MissionConfig {
    /// The defaults for a scene: its `[search]` settings or the viewpoint crate's defaults.
    pub fn for_scene(scene: &Scene, planner: PlannerKind, seed: u64) -> Self {
        let mut search = scene.search.clone().unwrap_or_default();
        search.search_box = scene.search_box;
        Self {
            planner,
            seed,
            search,
            dynamics: DynamicsParams::default(),
            max_mission_s: 300.0,
            faults: Faults::None,
            render_photo: true,
            frame_every_ticks: 0,
            link_timing: LinkTiming::FRESH,
            tuning: ControlTuning::Fresh,
            oracle_head_count: false,
        }
    }
}

/// One sample of the true flight path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub t_s: f64,
    pub position_m: [f64; 3],
}

/// The photo and what was seen in it.
#[derive(Debug, Clone)]
pub struct Photo {
    pub frame: Option<CameraFrame>,
    pub detections: Detections,
    /// The subject mixture of the photo's detections (None if nothing scorable).
    pub mixture: Option<Gmm2>,
    /// The photo's D^c from its (noisy) detections.
    pub observed_dc: Option<f64>,
}

/// Everything a mission produced.
#[derive(Debug, Clone)]
pub struct MissionReport {
    pub scene: String,
    pub planner: PlannerKind,
    pub seed: u64,
    /// `ok`, or what went wrong (`timeout`, `no recommendation`).
    pub status: String,
    pub outcome: Option<Outcome>,
    /// True pose when the photo was taken.
    pub final_position_m: [f64; 3],
    pub final_yaw_rad: f64,
    /// Noise-free D^c at that pose.
    pub final_dc: f64,
    pub observations: Vec<ObservationRecord>,
    pub search_time_s: f64,
    /// From the take-off command until landed (or the end of the mission).
    pub flight_time_s: f64,
    pub path_length_m: f64,
    pub path: Vec<PathPoint>,
    pub map: Option<CompositionMap>,
    /// Where the planner's model placed the subjects (model-based `skyframe`; empty otherwise).
    pub predicted_subjects: Vec<SubjectEstimate>,
    pub photo: Option<Photo>,
    pub ticks: u64,
    /// The fault schedule flown.
    pub faults: FaultSchedule,
    /// Worst distance of the true position outside the controller's geofence,
    /// m, over every tick off the ground, as [`FenceWatch`] counts it.
    pub max_geofence_excursion_m: f64,
    /// The same after the drone had been inside the fence (before that it
    /// climbs in from a take-off spot outside, on the firmware's take-off).
    pub max_geofence_excursion_once_inside_m: f64,
    /// How many people the photo was to show (counted from the detections,
    /// or the scene's head count when the config hands it over); `None` when
    /// the mission never counted them.
    pub expected_subjects: Option<usize>,
    /// Closest horizontal distance from the true position to a true person's
    /// cylinder surface, m, over every tick.
    pub min_subject_distance_m: f64,
    /// The controller's keep-out distance, m.
    pub keep_out_m: f64,
    /// Every pose the loop took against the true position at its capture
    /// time, with the covariance it carried.
    pub pose_honesty: PoseHonesty,
    /// The controller's state changes, with their reasons.
    pub state_changes: Vec<StateChange>,
    /// Every pre-flight check on the tick the mission took off or gave up.
    pub preflight: Option<skyframe_control::PreflightChecks>,
}

/// One tick of a lockstep mission, for the tick callback.
pub struct TickRecord<'a> {
    pub inputs: &'a LoopInputs,
    pub outputs: &'a MissionOutputs,
    pub step: &'a MissionStep,
    /// The true state after the tick's world advance.
    pub truth: &'a DroneState,
    /// The camera frame rendered this tick (`frame_every_ticks`).
    pub frame: Option<&'a CameraFrame>,
}

/// Runs one mission.
pub fn run_mission(scene: &Scene, config: &MissionConfig) -> Result<MissionReport, MissionError> {
    run_mission_with(scene, config, &mut |_| ControlFlow::Continue(()))
}

/// Runs one mission, calling `on_tick` after every tick's step; the mission
/// ends early when it returns `Break`.
pub fn run_mission_with(
    scene: &Scene,
    config: &MissionConfig,
    on_tick: &mut dyn FnMut(&TickRecord) -> ControlFlow<()>,
) -> Result<MissionReport, MissionError> {
    let mut drone = SimDrone::new(scene.clone(), config.dynamics, config.seed)?;
    let intrinsics = *drone.intrinsics();
    let mut step = MissionStep::new(MissionSpec::from_plan(&mission_plan(scene, config)))?;
    let faults = config.faults.schedule(config.seed);
    let mut link = SimLink::new(
        faults.clone(),
        config.link_timing,
        scene.noise.pose_sigma(),
        config.render_photo,
    );
    let fence = step.controller().geofence();
    let mut fence_watch = FenceWatch::new(fence.min_m, fence.max_m);
    let keep_out_m = step.controller().config().mpc.keep_out_m;
    let true_subjects: Vec<Subject> = scene
        .people
        .iter()
        .map(|p| Subject {
            floor_position_m: p.position_m,
            radius_m: 0.5 * p.width_m,
        })
        .collect();
    let mut min_subject_distance_m = f64::INFINITY;
    let mut held = LoopInputs::default();
    let mut previous: Vec<DroneCommandMsg> = Vec::new();
    let mut photo_frame: Option<CameraFrame> = None;
    let mut final_pose: Option<([f64; 3], f64)> = None;
    let mut landed_s: Option<f64> = None;
    let mut gave_up = false;
    let mut path: Vec<PathPoint> = Vec::new();
    let mut path_length_m = 0.0;
    let mut index: u64 = 0;
    let mut pose_honesty = PoseHonesty::default();
    loop {
        let tick = Tick::at_index(index);
        let t_s = tick.t_s();
        if config.frame_every_ticks > 0 {
            drone.set_frame_output(index.is_multiple_of(config.frame_every_ticks));
        }
        let (polled, arrivals) = link.tick(&mut drone, tick, std::mem::take(&mut previous))?;
        if let Some(telemetry) = arrivals.telemetry {
            held.telemetry = Some(telemetry);
        }
        if let Some((pose, truth_m)) = arrivals.pose {
            let p = pose.world_from_body_translation_m;
            pose_honesty.sample(
                [p[0], p[1]],
                [pose.covariance_diag[0], pose.covariance_diag[1]],
                [truth_m[0], truth_m[1]],
            );
            held.pose = Some(pose);
        }
        if let Some(detections) = arrivals.detections {
            held.detections = Some(detections);
        }
        if polled.photo.is_some() {
            photo_frame = polled.photo;
        }
        held.tick = tick;
        let truth = *drone.truth();
        if let Some(last) = path.last().map(|p: &PathPoint| p.position_m) {
            path_length_m += (0..3)
                .map(|k| (truth.position_m[k] - last[k]).powi(2))
                .sum::<f64>()
                .sqrt();
        }
        path.push(PathPoint {
            t_s,
            position_m: truth.position_m,
        });

        let outputs = step.step(&held)?;
        fence_watch.observe(truth.position_m, truth.flying_state);
        if let Some(d) = min_subject_distance(truth.position_m, &true_subjects) {
            min_subject_distance_m = min_subject_distance_m.min(d);
        }
        let photo_now = outputs
            .commands
            .iter()
            .any(|c| matches!(c.command(), Ok(Some(DroneCommand::TakePhoto))));
        if photo_now && final_pose.is_none() {
            final_pose = Some((truth.position_m, truth.yaw_rad));
        }
        let flow = on_tick(&TickRecord {
            inputs: &held,
            outputs: &outputs,
            step: &step,
            truth: &truth,
            frame: polled.frame.as_ref(),
        });
        if outputs.finished {
            landed_s = Some(t_s);
            break;
        }
        if flow.is_break() {
            break;
        }
        if t_s >= config.max_mission_s + LANDING_GRACE_S {
            gave_up = true;
            break;
        }
        previous = outputs.commands;
        index += 1;
    }
    let end_s = Tick::at_index(index).t_s();
    let mut status = if gave_up {
        "timeout".to_owned()
    } else {
        step.status().to_owned()
    };
    let photo = step.photo_detections().map(|detections| {
        let score = step.scorer().score(detections).ok();
        Photo {
            frame: photo_frame,
            detections: *detections,
            mixture: score.as_ref().map(|s| s.mixture.clone()),
            observed_dc: score.map(|s| s.dc),
        }
    });
    if status == "ok" && photo.is_none() {
        status = "no photo".into();
    }
    let (final_position_m, final_yaw_rad) = final_pose.unwrap_or_else(|| {
        let s = drone.truth();
        (s.position_m, s.yaw_rad)
    });
    let final_dc = true_dc(
        scene,
        step.scorer(),
        &intrinsics,
        final_position_m,
        final_yaw_rad,
    )?;
    Ok(MissionReport {
        scene: scene.name.clone(),
        planner: config.planner,
        seed: config.seed,
        status,
        outcome: step.outcome(),
        final_position_m,
        final_yaw_rad,
        final_dc,
        observations: step.observations(),
        search_time_s: step.search_time_s(end_s),
        flight_time_s: landed_s.unwrap_or(end_s),
        path_length_m,
        path,
        map: step.planner().map(),
        predicted_subjects: step.planner().subjects(),
        photo,
        ticks: index + 1,
        faults,
        max_geofence_excursion_m: fence_watch.worst_m(),
        max_geofence_excursion_once_inside_m: fence_watch.worst_once_inside_m(),
        expected_subjects: step.expected_subjects(),
        preflight: step.controller().preflight(),
        pose_honesty,
        min_subject_distance_m,
        keep_out_m,
        state_changes: step.state_changes().to_vec(),
    })
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_skyframe_mission_on_three_people_completes() {
        let scene = Scene::builtin("three-people").unwrap();
        let mut config = MissionConfig::for_scene(&scene, PlannerKind::Skyframe, 1);
        config.render_photo = false;
        let report = run_mission(&scene, &config).unwrap();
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
        let report = run_mission(&scene, &config).unwrap();
        let checks = report.preflight.expect("the checks are recorded");
        assert_eq!(
            checks.named(),
            [
                ("link", true),
                ("landed", true),
                ("battery", true),
                ("camera pose", true),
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
}

#[cfg(test)]
mod link_timing_tests {
    use super::*;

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
        let (mut worst_error_m, mut fast_ticks) = (0.0_f64, 0);
        let report = run_mission_with(scene, &config, &mut |r| {
            let (e, t, v) = (
                r.outputs.estimate_position_m,
                r.truth.position_m,
                r.truth.velocity_m_s,
            );
            if t[2] > 0.5 {
                worst_error_m = worst_error_m.max((e[0] - t[0]).hypot(e[1] - t[1]));
                if v[0].hypot(v[1]) > 0.5 {
                    fast_ticks += 1;
                }
            }
            ControlFlow::Continue(())
        })
        .unwrap();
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
}
