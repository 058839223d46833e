//! A photo mission in the simulated world: how it is flown
//! ([`MissionConfig`], [`mission_plan`]), the drone behind its link with the
//! flight's truth kept ([`SimFlight`]), and what the flight produced
//! ([`MissionReport`]).
//!
//! Contract: the loop that flies a simulated mission is the daemon's
//! (`skyframe_runtime::sim_flight`: its loop runner on the simulated clock
//! with the simulated backend, which owns a [`SimFlight`]); nothing here
//! steps the mission. Each tick `k` the backend hands [`SimFlight::tick`]
//! the loop's commands of tick `k−1`: the link delivers them, the world
//! advances to `k`, and the flight keeps what only a simulator knows (the
//! true path, fence excursion and distance to the people, each pose against
//! the truth at its capture, the true pose when the photo was ordered). At
//! the end [`SimFlight::report`] joins that truth with the mission step's
//! results and the photo's noise-free D^c. No wall clock: the same scene,
//! config and seed give the same report bit for bit.

use skyframe_composition::{CompositionError, Gmm2};
use skyframe_control::{Aabb, Subject, min_subject_distance};
use skyframe_msgs::link::{CameraFrame, DroneCommand, LinkInputs};
use skyframe_msgs::{Detections, DroneCommandMsg, Pose, Tick, TrackingState};
use skyframe_viewpoint::{
    CompositionMap, ObservationRecord, Outcome, SearchConfig, SubjectEstimate,
};

use crate::drone::{SimDrone, SimError};
use crate::faults::FaultSchedule;
use crate::link::{Arrivals, Faults, LinkError, LinkTiming, SimLink, SimLinkKind};
use crate::scene::Scene;
use crate::truth::{FenceWatch, PoseHonesty, true_dc};
use skyframe_mission::spec::{ControlTuning, ExpectedSubjects, MissionPlan};
use skyframe_mission::step::{MissionStep, StateChange};
use skyframe_mission::{DynamicsParams, PlannerKind};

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
    /// Render a camera frame every this many ticks (0: never; rendering
    /// does not change the mission).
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
    /// Where the loop's pose comes from.
    pub pose: SimPose,
}

/// The pose a simulated flight flies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SimPose {
    /// The marker pose's model: the truth with the scene's pose noise, and
    /// that noise as its covariance (`link::pose_message`).
    #[default]
    Modelled,
    /// slam-lite on the rendered frames, as on a real flight (the backend
    /// runs it; the simulator renders the frames it needs).
    Slam,
}

impl std::str::FromStr for SimPose {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "modelled" => Ok(Self::Modelled),
            "slam" => Ok(Self::Slam),
            other => Err(format!("{other:?}: must be `modelled` or `slam`")),
        }
    }
}

/// After `max_mission_s` the mission lands; a lockstep run gives up this much later.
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
    /// Flies on `pose`, with the position loop tuned for it ([`tuning_for`]).
    pub fn with_pose(mut self, pose: SimPose) -> Self {
        self.pose = pose;
        self.tuning = tuning_for(pose, self.link_timing);
        self
    }

    /// Flies on `link`, with the position loop tuned for it ([`tuning_for`]).
    pub fn with_link(mut self, link: SimLinkKind) -> Self {
        self.link_timing = link.timing();
        self.tuning = tuning_for(self.pose, self.link_timing);
        self
    }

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
            link_timing: LinkTiming::DRONE,
            tuning: tuning_for(SimPose::Modelled, LinkTiming::DRONE),
            oracle_head_count: false,
            pose: SimPose::Modelled,
        }
    }
}

/// The position loop's tuning for a flight: for a late pose whenever the
/// pose is late — slam-lite's (a video latency after its frame) or the
/// modelled one on any link but the fresh one — for a fresh one only on
/// `LinkTiming::FRESH` (docs/sim.md, "Late pose").
pub fn tuning_for(pose: SimPose, timing: LinkTiming) -> ControlTuning {
    if pose == SimPose::Modelled && timing == LinkTiming::FRESH {
        ControlTuning::Fresh
    } else {
        ControlTuning::LatePose
    }
}

/// One sample of the true flight path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    pub t_s: f64,
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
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
    /// Mission time at the last tick: landed, or where the run ended.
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

/// The simulated drone behind its link, with the truth of its flight kept
/// (module contract): what the daemon's simulated backend flies.
pub struct SimFlight {
    drone: SimDrone,
    link: SimLink,
    scene: Scene,
    planner: PlannerKind,
    seed: u64,
    fence_watch: FenceWatch,
    true_subjects: Vec<Subject>,
    min_subject_distance_m: f64,
    pose_honesty: PoseHonesty,
    path: Vec<PathPoint>,
    path_length_m: f64,
    photo_frame: Option<CameraFrame>,
    /// The true pose when the loop ordered the photo.
    photo_pose: Option<([f64; 3], f64)>,
    /// Which poses are checked against the truth: the link's modelled ones,
    /// or those handed to [`SimFlight::sample_pose`].
    pose: SimPose,
}

impl SimFlight {
    /// The drone of `scene` flown as `config` says (seed, airframe, faults,
    /// link timing, photo rendering); `fence` is the controller's geofence,
    /// against which the true path is watched.
    pub fn new(scene: Scene, config: &MissionConfig, fence: Aabb) -> Result<Self, SimError> {
        let link = SimLink::new(
            config.faults.schedule(config.seed),
            config.link_timing,
            scene.noise.pose_sigma(),
            config.render_photo,
        );
        let true_subjects = scene
            .people
            .iter()
            .map(|p| Subject {
                floor_position_m: p.position_m,
                radius_m: 0.5 * p.width_m,
            })
            .collect();
        Ok(Self {
            drone: SimDrone::new(scene.clone(), config.dynamics, config.seed)?,
            link,
            scene,
            planner: config.planner,
            seed: config.seed,
            fence_watch: FenceWatch::new(fence.min_m, fence.max_m),
            true_subjects,
            min_subject_distance_m: f64::INFINITY,
            pose_honesty: PoseHonesty::default(),
            path: Vec::new(),
            path_length_m: 0.0,
            photo_frame: None,
            photo_pose: None,
            pose: config.pose,
        })
    }

    /// The drone (frame output, deferred rendering).
    pub fn drone_mut(&mut self) -> &mut SimDrone {
        &mut self.drone
    }

    /// Tick `tick`: `commands` (the loop's outputs of the previous tick)
    /// enter the link, the world advances to `tick` ([`SimLink::tick`]), and
    /// the truth is kept: the true pose when a `TakePhoto` was ordered (the
    /// pose the previous tick's outputs saw), then after the advance the
    /// path, the fence, the closest person and each arriving pose against
    /// the truth at its capture.
    pub fn tick(
        &mut self,
        tick: Tick,
        commands: Vec<DroneCommandMsg>,
    ) -> Result<(LinkInputs, Arrivals), LinkError> {
        let photo_ordered = commands
            .iter()
            .any(|c| matches!(c.command(), Ok(Some(DroneCommand::TakePhoto))));
        if photo_ordered && self.photo_pose.is_none() {
            let truth = self.drone.truth();
            self.photo_pose = Some((truth.position_m, truth.yaw_rad));
        }
        let (polled, arrivals) = self.link.tick(&mut self.drone, tick, commands)?;
        if let Some((pose, truth_m)) = &arrivals.pose
            && self.pose == SimPose::Modelled
        {
            let p = pose.world_from_body_translation_m;
            self.pose_honesty.sample(
                [p[0], p[1]],
                [pose.covariance_diag[0], pose.covariance_diag[1]],
                [truth_m[0], truth_m[1]],
            );
        }
        if let Some(photo) = &polled.photo {
            self.photo_frame = Some(photo.clone());
        }
        let truth = *self.drone.truth();
        if let Some(last) = self.path.last().map(|p| p.position_m) {
            self.path_length_m += (0..3)
                .map(|k| (truth.position_m[k] - last[k]).powi(2))
                .sum::<f64>()
                .sqrt();
        }
        self.path.push(PathPoint {
            t_s: tick.t_s(),
            position_m: truth.position_m,
            velocity_m_s: truth.velocity_m_s,
        });
        self.fence_watch
            .observe(truth.position_m, truth.flying_state);
        if let Some(d) = min_subject_distance(truth.position_m, &self.true_subjects) {
            self.min_subject_distance_m = self.min_subject_distance_m.min(d);
        }
        Ok((polled, arrivals))
    }

    /// Checks a pose the loop got from elsewhere (slam-lite on the frames)
    /// against the true position at its capture tick; a `Lost` pose, or
    /// one from no tick flown yet, is not an estimate and is skipped.
    pub fn sample_pose(&mut self, pose: &Pose) {
        if pose.tracking() == Some(TrackingState::Lost) {
            return;
        }
        let index = (u128::from(pose.t_ns) * u128::from(Tick::RATE_HZ) / 1_000_000_000) as usize;
        let Some(truth) = self.path.get(index).filter(|p| {
            Tick::at_index(index as u64).t_ns == pose.t_ns
                && p.position_m.iter().all(|v| v.is_finite())
        }) else {
            return;
        };
        let p = pose.world_from_body_translation_m;
        self.pose_honesty.sample(
            [p[0], p[1]],
            [pose.covariance_diag[0], pose.covariance_diag[1]],
            [truth.position_m[0], truth.position_m[1]],
        );
    }

    /// The report of the flight `step` flew over `ticks` ticks; `cut_short`
    /// when the run ended before the mission finished (the driver gave up,
    /// or a tick limit): its status is then `timeout`.
    pub fn report(
        &self,
        step: &MissionStep,
        ticks: u64,
        cut_short: bool,
    ) -> Result<MissionReport, CompositionError> {
        let end_s = Tick::at_index(ticks.saturating_sub(1)).t_s();
        let mut status = if cut_short {
            "timeout".to_owned()
        } else {
            step.status().to_owned()
        };
        let photo = step.photo_detections().map(|detections| {
            let score = step.scorer().score(detections).ok();
            Photo {
                frame: self.photo_frame.clone(),
                detections: *detections,
                mixture: score.as_ref().map(|s| s.mixture.clone()),
                observed_dc: score.map(|s| s.dc),
            }
        });
        if status == "ok" && photo.is_none() {
            status = "no photo".into();
        }
        let (final_position_m, final_yaw_rad) = self.photo_pose.unwrap_or_else(|| {
            let s = self.drone.truth();
            (s.position_m, s.yaw_rad)
        });
        let final_dc = true_dc(
            &self.scene,
            step.scorer(),
            self.drone.intrinsics(),
            final_position_m,
            final_yaw_rad,
        )?;
        Ok(MissionReport {
            scene: self.scene.name.clone(),
            planner: self.planner,
            seed: self.seed,
            status,
            outcome: step.outcome(),
            final_position_m,
            final_yaw_rad,
            final_dc,
            observations: step.observations(),
            search_time_s: step.search_time_s(end_s),
            flight_time_s: end_s,
            path_length_m: self.path_length_m,
            path: self.path.clone(),
            map: step.planner().map(),
            predicted_subjects: step.planner().subjects(),
            photo,
            ticks,
            faults: self.link.faults().clone(),
            max_geofence_excursion_m: self.fence_watch.worst_m(),
            max_geofence_excursion_once_inside_m: self.fence_watch.worst_once_inside_m(),
            expected_subjects: step.expected_subjects(),
            preflight: step.controller().preflight(),
            pose_honesty: self.pose_honesty,
            min_subject_distance_m: self.min_subject_distance_m,
            keep_out_m: step.controller().config().mpc.keep_out_m,
            state_changes: step.state_changes().to_vec(),
        })
    }
}
