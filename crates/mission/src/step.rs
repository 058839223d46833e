//! The photo mission as one pure per-tick state machine, shared by
//! `skyframe sim` (lockstep, [`crate::mission::run_mission`]) and
//! `skyframe run` (the daemon's loop logic, `runtime::mission::MissionLogic`),
//! flown by the control crate's [`Controller`] (MPC, geofence, keep-out, yaw
//! servo, failsafe state machine).
//!
//! Contract: [`MissionStep`] is built from a [`MissionSpec`] — only what a real
//! flight knows before take-off (search box, take-off/home point, reference
//! composition and scorer settings, camera intrinsics, the airframe model,
//! the control config, planner and its seed) — and each tick
//! [`MissionStep::step`] maps exactly what the loop sees ([`MissionInputs`]:
//! the newest telemetry, pose and detections, each held across ticks with its
//! own `t_ns`, and the stop request) to the tick's [`MissionOutputs`] (the
//! drone commands and diagnostics). A sample is used once, on the first tick it
//! appears (by its own `t_ns`). No clock, no I/O, no scene: the same spec and
//! inputs give the same outputs bit for bit.
//!
//! Each tick: the state observer folds in the new samples; new detections are
//! scored (D^c), give the framing measurement for the yaw servo (the subject
//! mixture's centre against the reference's horizontal centre; the vertical
//! framing is left to the search over z, so the camera is not tilted) and
//! feed the keep-out subject tracker ([`crate::subjects`]); the controller
//! steps with the search's current target. Mission events: `Start` until the
//! controller leaves `Idle`; once it searches, fly to the entry point (the
//! take-off spot clamped into the box, at mid height), where the search clock
//! starts; then the planner's targets: when the controller reports `settled`
//! in `Search` and the newest frame's horizontal framing error is within
//! [`OBSERVE_FRAMING_PX`] (the yaw servo has stopped turning), collect `frames_per_observation` frames of D^c and the mean
//! estimated position and observe (re-settle if the mean drifted past
//! 0.9 × the arrival radius, or if the controller left `Search`); when the
//! planner is done, `SearchConverged` with its recommendation as the target
//! (the controller frames, shoots — its `TakePhoto` — and, on `PhotoTaken`
//! the tick after, returns home and lands). A stop request is the
//! controller's SIGTERM; `max_mission_s`, or a planner with nothing to try,
//! is an operator abort (land). The mission is finished once the controller is
//! back in `Idle` after flying, or may exit on the ground after a stop.
//!
//! Re-anchoring: when the pose's position sigma passes [`REANCHOR_AT`] of
//! the controller's `max_position_sigma_m` while searching (dead reckoning
//! and VO drift between marker fixes), the search pauses (an observation
//! being collected is dropped) and the drone flies back to where the pose
//! was last anchored (sigma at most [`ANCHORED_AT`] of the limit, which only
//! a marker fix gives: the marker was in view there; the entry point before
//! any such place), at
//! the box's lowest height (a floor marker is in a level camera's view from
//! closer the lower it flies), and the search resumes once
//! the sigma is down to [`REANCHORED_AT`] of that limit. Without it the pose
//! would pass the limit and the failsafe would land the drone mid-search.
//! The simulator's modelled pose has sigma 0, so it never re-anchors.

use serde::{Deserialize, Serialize};
use skyframe_composition::{CompositionError, Gmm2, Reference};
use skyframe_control::{
    ConfigError, ControlConfig, ControlInputs, Controller, FlightState, FramingMeasurement,
    MissionEvent, PoseEstimate as ControlPose, Preflight, Reason, Subject,
};
use skyframe_msgs::link::{DroneCommand, PilotCommand, Telemetry};
use skyframe_msgs::{
    Detections, DroneCommandMsg, MissionPhase, Pose, TelemetryMsg, Tick, TrackingState,
};
use skyframe_viewpoint::{
    CompositionContext, FrameView, Observation, ObservationRecord, Outcome, SearchConfig,
    ViewpointError,
};

use crate::airframe::DynamicsParams;
use crate::camera::{CameraPose, Intrinsics};
use crate::observer::PoseEstimate;
use crate::observer::{Estimate, Observer};
use crate::planner::{self, Planner, PlannerKind};
use crate::scorer::Scorer;
use crate::subjects::SubjectTracker;

/// Why a mission step failed.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error("viewpoint search: {0}")]
    Viewpoint(#[from] ViewpointError),
    #[error("composition: {0}")]
    Composition(#[from] CompositionError),
    #[error(transparent)]
    Telemetry(#[from] skyframe_msgs::UnknownFlyingState),
    #[error(transparent)]
    Control(#[from] ConfigError),
}

/// Everything the mission knows before take-off.
#[derive(Debug, Clone)]
pub struct MissionSpec {
    pub planner: PlannerKind,
    pub planner_seed: u64,
    /// Budgets, tuning and the search box (`search.search_box`).
    pub search: SearchConfig,
    /// Where the drone takes off (floor x, y), m.
    pub takeoff_m: [f64; 2],
    /// The user's reference composition.
    pub reference: Reference,
    /// How many subjects the photo should show (the scorer penalises missing ones).
    pub expected_subjects: usize,
    pub intrinsics: Intrinsics,
    /// The airframe model the state observer predicts with.
    pub airframe: DynamicsParams,
    /// The controller's config (its search box, home, limits and airframe).
    pub control: ControlConfig,
    /// The drone lands after this much mission time, s.
    pub max_mission_s: f64,
}

/// How the position loop is tuned, for how late the pose is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlTuning {
    /// The pose within the tick (the simulator's): `ControlConfig`'s MPC
    /// weights and disturbance gain.
    #[default]
    Fresh,
    /// A pose 0.1–0.5 s late, with telemetry and commands ~0.1 s late (a
    /// video pose from slam-lite, as over the Bebop's link): a softer
    /// position weight, more damping and a slow disturbance estimate. On
    /// the fresh tuning, the lockstep mission on `mission::LinkTiming::BEBOP`
    /// circled at full tilt and never settled, as the emulator flights did
    /// (docs/sim.md, "Late pose"); the fresh tuning is kept where it can be,
    /// since this one searches more slowly (40 missions: 13 % median gap
    /// instead of 7 %).
    LatePose,
}

/// MPC weight on the horizontal position error for a late pose (10 fresh).
pub const LATE_POSE_WEIGHT_POSITION_XY: f64 = 2.0;
/// MPC weight on the velocity for a late pose (1 fresh).
pub const LATE_POSE_WEIGHT_VELOCITY: f64 = 4.0;
/// The disturbance estimate's gain for a late pose (0.15 fresh): fed by
/// one-tick velocity errors, which late telemetry makes large and
/// systematic, a fast estimate turns into phantom forces.
pub const LATE_POSE_DISTURBANCE_GAIN: f64 = 0.05;

/// The controller's config for a search box, take-off spot, airframe,
/// camera and tuning: the box is the search box, home is the entry point
/// (take-off spot at the box's mid height; the controller clamps it into the
/// box), the limits, the model and the hover hold are the airframe's, the
/// servo uses the camera's focal lengths and the mission's tighter deadband
/// and framed tolerance, the MPC weights follow `tuning`; everything else is
/// `ControlConfig::default()`.
pub fn control_config(
    search: &SearchConfig,
    takeoff_m: [f64; 2],
    airframe: &DynamicsParams,
    intrinsics: &Intrinsics,
    tuning: ControlTuning,
) -> ControlConfig {
    let mut config = ControlConfig::default();
    let search_box = search.search_box;
    config.search_box = skyframe_control::Aabb {
        min_m: search_box.min_m,
        max_m: search_box.max_m,
    };
    config.failsafe.home_m = [takeoff_m[0], takeoff_m[1], search_box.center_m()[2]];
    config.limits.max_tilt_deg = airframe.max_tilt_deg;
    config.limits.max_vertical_speed_m_s = airframe.max_vertical_speed_m_s;
    config.limits.max_rotation_speed_deg_s = airframe.max_rotation_speed_deg_s;
    config.airframe.tau_tilt_s = airframe.tau_tilt_s;
    config.airframe.k_drag_per_s = airframe.k_drag_per_s;
    config.airframe.tau_z_s = airframe.tau_z_s;
    config.airframe.tau_yaw_s = airframe.tau_yaw_s;
    config.airframe.gravity_m_s2 = airframe.gravity_m_s2;
    config.airframe.hover_brake_per_s = airframe.hover_brake_per_s;
    config.airframe.hover_stiffness_per_s2 = airframe.hover_stiffness_per_s2;
    config.servo.fx_px = intrinsics.fx_px;
    config.servo.fy_px = intrinsics.fy_px;
    // D^c punishes a horizontal offset: centre the subjects to a few pixels
    // (the detector's edge jitter is ~2 px) before the photo.
    config.servo.yaw_deadband_px = YAW_DEADBAND_PX;
    config.servo.framed_tolerance_px = FRAMED_TOLERANCE_PX;
    if tuning == ControlTuning::LatePose {
        config.mpc.weight_position_xy = LATE_POSE_WEIGHT_POSITION_XY;
        config.mpc.weight_velocity = LATE_POSE_WEIGHT_VELOCITY;
        config.mpc.disturbance_gain = LATE_POSE_DISTURBANCE_GAIN;
    }
    config
}

/// The mission's yaw-servo deadband, px (the control crate's default is 8).
pub const YAW_DEADBAND_PX: f64 = 3.0;
/// The mission's "framed" tolerance for the photo, px (the default is 20).
pub const FRAMED_TOLERANCE_PX: f64 = 6.0;
/// An observation starts only once the newest frame's horizontal framing
/// error is within this, px (≈ 1° of yaw).
pub const OBSERVE_FRAMING_PX: f64 = 10.0;

/// Exactly what one tick of the loop sees.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MissionInputs {
    pub tick: Tick,
    pub detections: Option<Detections>,
    pub pose: Option<Pose>,
    pub telemetry: Option<TelemetryMsg>,
    pub stop_requested: bool,
}

/// One tick's exact outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionOutputs {
    /// Commands for the drone, in order: a one-shot command (take-off, land,
    /// photo) when there is one, then the PCMD (every tick).
    pub commands: Vec<DroneCommandMsg>,
    /// A [`MissionPhase`] code.
    pub phase: u8,
    /// The controller's [`FlightState`], as `FlightState as u8` (declaration order).
    pub flight_state: u8,
    /// The position target the controller aimed at, m.
    pub setpoint_m: Option<[f64; 3]>,
    /// The yaw servo's rate command, rad/s (+ counter-clockwise).
    pub yaw_rate_rad_s: f64,
    /// Solver iterations of this tick's MPC solve: active-set steps on the
    /// fast path, interior-point iterations when clarabel solved it
    /// (`control::MpcSolver`).
    pub mpc_iterations: Option<u32>,
    /// The observer's estimate after this tick's inputs.
    pub estimate_position_m: [f64; 3],
    pub estimate_yaw_rad: f64,
    /// The keep-out subjects estimated from the detections: floor x, y and radius, m.
    pub subjects_m: Vec<[f64; 3]>,
    /// D^c of this tick's new detections, when there were any and they scored.
    pub frame_dc: Option<f64>,
    pub observations: u32,
    /// The search's recommendation, once it has one.
    pub best_position_m: Option<[f64; 3]>,
    pub finished: bool,
}

impl MissionOutputs {
    /// The phase, [`MissionPhase::Failsafe`] for an unknown code.
    pub fn mission_phase(&self) -> MissionPhase {
        MissionPhase::from_code(self.phase).unwrap_or(MissionPhase::Failsafe)
    }
}

/// Where the search stands.
#[derive(Debug, Clone)]
enum SearchPhase {
    Enter,
    Fly {
        target_m: [f64; 3],
    },
    Collect {
        target_m: [f64; 3],
        dc_frames: Vec<f64>,
        /// Each frame's boxes and heading, in `dc_frames`' order.
        views: Vec<FrameView>,
        positions: Vec<[f64; 3]>,
    },
    Converged,
}

/// The subject mixture's centre (u, v), phantoms left out.
pub fn mixture_centre_px(mixture: &Gmm2, phantoms: usize) -> Option<[f64; 2]> {
    let comps = mixture.components();
    let real = &comps[..comps.len().saturating_sub(phantoms)];
    let w: f64 = real.iter().map(|c| c.weight).sum();
    (w > 0.0).then(|| [0, 1].map(|k| real.iter().map(|c| c.weight * c.mean_px[k]).sum::<f64>() / w))
}

/// A frame's boxes and the camera heading they were seen at, for the planner's model.
fn frame_view(detections: &Detections, estimate: &Estimate) -> FrameView {
    FrameView {
        yaw_rad: estimate.yaw_rad,
        tilt_rad: 0.0,
        boxes_px: detections.corners_px(),
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

/// The pose's position standard deviation for the controller, m: the square
/// root of the largest of its x, y, z variances (`covariance_diag[0..3]`,
/// m²). NaN — an unusable pose to the controller — when one of them is
/// negative or not finite.
fn position_sigma_m(pose: &Pose) -> f64 {
    let variances_m2 = &pose.covariance_diag[..3];
    if variances_m2.iter().all(|v| v.is_finite() && *v >= 0.0) {
        variances_m2.iter().copied().fold(0.0, f64::max).sqrt()
    } else {
        f64::NAN
    }
}

/// The pose unless slam-lite calls it lost.
fn not_lost(pose: Option<Pose>) -> Option<Pose> {
    pose.filter(|p| p.tracking() != Some(TrackingState::Lost))
}

/// The sample if it is newer than the last one seen (by its own `t_ns`).
fn fresh<T: Copy>(
    sample: Option<T>,
    t_ns: impl Fn(&T) -> u64,
    last: &mut Option<u64>,
) -> Option<T> {
    let sample = sample?;
    let t = t_ns(&sample);
    if *last == Some(t) {
        return None;
    }
    *last = Some(t);
    Some(sample)
}

/// Why the mission ended the way it did (see [`MissionStep::status`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Ending {
    Normal,
    NoRecommendation,
    TimedOut,
    Stopped,
    /// The pre-flight checks kept the drone on the ground.
    PreflightFailed(Preflight),
}

/// A state change of the controller, for the report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateChange {
    pub t_s: f64,
    pub state: FlightState,
    pub reason: Reason,
}

/// Re-anchor above this fraction of `control.max_position_sigma_m`.
pub const REANCHOR_AT: f64 = 0.5;
/// Resume the search at or below this fraction of it.
pub const REANCHORED_AT: f64 = 1.0 / 3.0;
/// A pose this well known (a fraction of the limit) has just had a marker
/// fix: where the drone is then is a place to come back to for another.
pub const ANCHORED_AT: f64 = 1.0 / 6.0;

/// The mission state machine (see the module contract).
pub struct MissionStep {
    spec: MissionSpec,
    scorer: Scorer,
    reference_u_px: f64,
    entry_m: [f64; 3],
    planner: Box<dyn Planner + Send>,
    controller: Controller,
    observer: Observer,
    tracker: SubjectTracker,
    frames_needed: usize,
    search: SearchPhase,
    /// Flying back to the entry point for a marker fix (module contract).
    reanchoring: bool,
    /// Where the estimate last was while the pose was well anchored.
    anchored_at_m: Option<[f64; 3]>,
    /// The PCMD sent last tick (the observer predicts with it).
    command: PilotCommand,
    launched: bool,
    photo_requested: bool,
    search_t0_s: Option<f64>,
    search_end_s: Option<f64>,
    outcome: Option<Outcome>,
    best_m: Option<[f64; 3]>,
    ending: Ending,
    last_telemetry_ns: Option<u64>,
    last_pose_ns: Option<u64>,
    last_detections_ns: Option<u64>,
    framing: Option<FramingMeasurement>,
    /// The newest frame's subject mixture (for views).
    last_mixture: Option<Gmm2>,
    /// The detections the photo was taken on.
    photo_detections: Option<Detections>,
    state_changes: Vec<StateChange>,
}

impl MissionStep {
    pub fn new(spec: MissionSpec) -> Result<Self, StepError> {
        let scorer = Scorer::new(
            spec.reference.clone(),
            &spec.intrinsics,
            spec.expected_subjects,
        );
        let reference_u_px = {
            let reference = scorer.reference_pixels()?;
            mixture_centre_px(&reference, 0).map_or(spec.intrinsics.cx_px, |c| c[0])
        };
        let search_box = spec.search.search_box;
        let entry_m = search_box.clamp([
            spec.takeoff_m[0],
            spec.takeoff_m[1],
            search_box.center_m()[2],
        ]);
        let mut search_config = spec.search.clone();
        search_config.start_position_m = Some(entry_m);
        // The model-based search scores what it predicts exactly as the mission scores
        // what it sees.
        let context = CompositionContext {
            reference: spec.reference.clone(),
            intrinsics: spec.intrinsics,
            score: scorer.config().clone(),
        };
        let planner = planner::build(
            spec.planner,
            &search_config,
            spec.planner_seed,
            Some(context),
        )?;
        let frames_needed = planner.frames_per_observation().max(1);
        Ok(Self {
            scorer,
            reference_u_px,
            entry_m,
            planner,
            controller: Controller::new(spec.control)?,
            observer: Observer::new(spec.airframe),
            tracker: SubjectTracker::new(spec.intrinsics),
            frames_needed,
            search: SearchPhase::Enter,
            reanchoring: false,
            anchored_at_m: None,
            command: PilotCommand::HOVER,
            launched: false,
            photo_requested: false,
            search_t0_s: None,
            search_end_s: None,
            outcome: None,
            best_m: None,
            ending: Ending::Normal,
            last_telemetry_ns: None,
            last_pose_ns: None,
            last_detections_ns: None,
            framing: None,
            last_mixture: None,
            photo_detections: None,
            state_changes: Vec::new(),
            spec,
        })
    }

    pub fn spec(&self) -> &MissionSpec {
        &self.spec
    }

    /// The state observer the controller flies on.
    pub fn observer(&self) -> &Observer {
        &self.observer
    }

    pub fn scorer(&self) -> &Scorer {
        &self.scorer
    }

    /// The controller (its geofence and state).
    pub fn controller(&self) -> &Controller {
        &self.controller
    }

    /// The planner (its history and map).
    pub fn planner(&self) -> &dyn Planner {
        self.planner.as_ref()
    }

    /// The planner's result, once it stopped.
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// Every observation the planner made.
    pub fn observations(&self) -> Vec<ObservationRecord> {
        self.planner.history()
    }

    /// Every state change of the controller, with its reason.
    /// Whether the drone is flying back to the marker for a fix.
    pub fn reanchoring(&self) -> bool {
        self.reanchoring
    }

    pub fn state_changes(&self) -> &[StateChange] {
        &self.state_changes
    }

    /// Search time: from the search start to the planner's stop, or to `now_s`
    /// while it runs (0 before it started).
    pub fn search_time_s(&self, now_s: f64) -> f64 {
        match self.search_t0_s {
            Some(t0) => self.search_end_s.unwrap_or(now_s) - t0,
            None => 0.0,
        }
    }

    /// The subject mixture of the newest scored frame.
    pub fn last_mixture(&self) -> Option<&Gmm2> {
        self.last_mixture.as_ref()
    }

    /// The detections of the tick the photo was taken on.
    pub fn photo_detections(&self) -> Option<&Detections> {
        self.photo_detections.as_ref()
    }

    /// `ok`, `no recommendation`, `timeout` (landed at `max_mission_s`),
    /// `stopped` (a stop request) or `preflight failed` (never took off),
    /// as `summary.json` reports it.
    pub fn status(&self) -> &'static str {
        match self.ending {
            Ending::Normal => "ok",
            Ending::NoRecommendation => "no recommendation",
            Ending::TimedOut => "timeout",
            Ending::Stopped => "stopped",
            Ending::PreflightFailed(_) => "preflight failed",
        }
    }

    /// The pre-flight check that kept the drone on the ground, when one did.
    pub fn preflight_failed(&self) -> Option<Preflight> {
        match self.ending {
            Ending::PreflightFailed(check) => Some(check),
            _ => None,
        }
    }

    fn finish_search(&mut self, t_s: f64) {
        if let Some(done) = self.planner.outcome() {
            self.outcome = Some(done);
            self.search_end_s = Some(t_s);
            self.best_m = Some(self.spec.search.search_box.clamp(done.best_position_m));
            self.search = SearchPhase::Converged;
        }
    }

    /// Folds in this tick's new samples; returns the new detections, if any.
    fn read_inputs(&mut self, inputs: &MissionInputs) -> Result<Option<Detections>, StepError> {
        let dt_s = if inputs.tick.index == 0 {
            0.0
        } else {
            1.0 / Tick::RATE_HZ as f64
        };
        self.observer.predict(self.command, dt_s);
        self.observer.remember(inputs.tick.t_ns);
        if let Some(message) = fresh(
            inputs.telemetry,
            |t: &TelemetryMsg| t.t_ns,
            &mut self.last_telemetry_ns,
        ) {
            self.observer
                .update_telemetry(&Telemetry::try_from(message)?);
        }
        // A lost pose is not taken, and not marked as seen either: slam-lite
        // republishes a frame's time as `Tracking` once a fix lands on it.
        if let Some(pose) = fresh(
            not_lost(inputs.pose),
            |p: &Pose| p.t_ns,
            &mut self.last_pose_ns,
        ) {
            self.observer.update_pose(
                &PoseEstimate {
                    t_ns: pose.t_ns,
                    position_m: pose.world_from_body_translation_m,
                    yaw_rad: pose.yaw_rad(),
                },
                inputs.tick.t_ns,
            );
        }
        Ok(fresh(
            inputs.detections,
            |d: &Detections| d.t_ns,
            &mut self.last_detections_ns,
        ))
    }

    /// D^c, the framing measurement and the subject tracks from new detections.
    fn perceive(
        &mut self,
        detections: &Detections,
        estimate: &Estimate,
        pose_ok: bool,
    ) -> Option<f64> {
        if pose_ok {
            let camera = CameraPose {
                position_world_m: estimate.position_m,
                yaw_rad: estimate.yaw_rad,
                tilt_rad: 0.0,
            };
            self.tracker.update(&camera, detections);
        }
        let score = self.scorer.score(detections).ok()?;
        if let Some(centre) = mixture_centre_px(&score.mixture, score.phantom_subjects) {
            self.framing = Some(FramingMeasurement {
                t_ns: detections.t_ns,
                // The search owns the vertical composition (z): no tilt servo.
                desired_center_px: [self.reference_u_px, centre[1]],
                measured_center_px: centre,
            });
        }
        let dc = score.dc;
        self.last_mixture = Some(score.mixture);
        Some(dc)
    }

    /// One tick (see the module contract).
    pub fn step(&mut self, inputs: &MissionInputs) -> Result<MissionOutputs, StepError> {
        let tick = inputs.tick;
        let t_s = tick.t_s();
        let new_detections = self.read_inputs(inputs)?;
        let estimate: Estimate = *self.observer.estimate();
        // Until the observer has taken a pose its estimate is a guess at the
        // origin, which the controller must not fly on (nor arm the fence on).
        let pose = not_lost(inputs.pose).filter(|_| self.observer.is_initialised());
        let frame_dc = match &new_detections {
            Some(d) => self
                .perceive(d, &estimate, pose.is_some())
                .map(|dc| (dc, frame_view(d, &estimate))),
            None => None,
        };

        if self.search_t0_s.is_some() && self.outcome.is_none() {
            let t0 = self.search_t0_s.unwrap_or(t_s);
            self.planner.check_time(t_s - t0);
            self.finish_search(t_s);
        }
        let state = self.controller.state();
        if let Some(sigma_m) = pose.map(|p| position_sigma_m(&p)) {
            let limit_m = self.spec.control.max_position_sigma_m;
            if !self.reanchoring
                && state == FlightState::Search
                && !matches!(self.search, SearchPhase::Enter)
                && sigma_m > REANCHOR_AT * limit_m
            {
                self.reanchoring = true;
                if let SearchPhase::Collect { target_m, .. } = self.search {
                    self.search = SearchPhase::Fly { target_m };
                }
            } else if sigma_m <= REANCHORED_AT * limit_m {
                self.reanchoring = false;
            }
            if sigma_m <= ANCHORED_AT * limit_m && state == FlightState::Search {
                self.anchored_at_m = Some(estimate.position_m);
            }
        }
        let target = match &self.search {
            _ if self.reanchoring => {
                // At the box's lowest height: the level camera sees a floor
                // marker from closer the lower it flies.
                let [x, y, _] = self.anchored_at_m.unwrap_or(self.entry_m);
                Some([x, y, self.spec.search.search_box.min_m[2]])
            }
            SearchPhase::Enter => Some(self.entry_m),
            SearchPhase::Fly { target_m } | SearchPhase::Collect { target_m, .. } => {
                Some(*target_m)
            }
            SearchPhase::Converged => self.best_m,
        };
        let mission = if !self.launched && state == FlightState::Idle {
            MissionEvent::Start
        } else if state == FlightState::Search
            && !self.reanchoring
            && matches!(self.search, SearchPhase::Converged)
        {
            MissionEvent::SearchConverged
        } else if state == FlightState::Shoot && self.photo_requested {
            MissionEvent::PhotoTaken
        } else {
            MissionEvent::None
        };
        if t_s >= self.spec.max_mission_s && self.ending == Ending::Normal {
            self.ending = Ending::TimedOut;
        }
        if inputs.stop_requested && self.ending == Ending::Normal {
            self.ending = Ending::Stopped;
        }
        let telemetry = match inputs.telemetry {
            Some(message) => Some(Telemetry::try_from(message)?),
            None => None,
        };
        let subjects: Vec<Subject> = self.tracker.subjects();
        let out = self.controller.step(
            tick,
            &ControlInputs {
                pose: pose.map(|p| ControlPose {
                    t_ns: p.t_ns,
                    position_world_m: estimate.position_m,
                    velocity_world_m_s: estimate.velocity_m_s,
                    yaw_rad: estimate.yaw_rad,
                    tracking: true,
                    position_sigma_m: position_sigma_m(&p),
                }),
                target_world_m: target,
                subjects: &subjects,
                framing: self.framing,
                detections_t_ns: inputs.detections.map(|d| d.t_ns),
                link_last_rx_t_ns: inputs.telemetry.map(|t| t.t_ns),
                camera_pose_t_ns: inputs.pose.map(|p| p.t_ns),
                telemetry,
                mission,
                operator_abort: matches!(self.ending, Ending::TimedOut | Ending::NoRecommendation),
                sigterm: inputs.stop_requested,
            },
        );
        if let Some(reason) = out.reason {
            self.state_changes.push(StateChange {
                t_s,
                state: out.state,
                reason,
            });
        }
        if out.state != FlightState::Idle {
            self.launched = true;
        }
        let mut commands = Vec::with_capacity(2);
        if let Some(command) = out.command {
            if command == DroneCommand::TakePhoto && !self.photo_requested {
                self.photo_requested = true;
                self.photo_detections = Some(inputs.detections.unwrap_or_default());
            }
            commands.push(DroneCommandMsg::new(tick.t_ns, command));
        }
        commands.push(DroneCommandMsg::new(
            tick.t_ns,
            DroneCommand::Pilot(out.pilot),
        ));
        self.command = out.pilot;

        // Settling at the entry point while re-anchoring is no observation.
        let in_search = out.state == FlightState::Search && !self.reanchoring;
        let mut observed = None;
        match &mut self.search {
            SearchPhase::Enter => {
                if in_search && distance(self.entry_m, estimate.position_m) < 0.15 {
                    self.search_t0_s = Some(t_s);
                    self.search = match self.planner.next_target() {
                        Some(target_m) => SearchPhase::Fly { target_m },
                        None => {
                            self.ending = Ending::NoRecommendation;
                            SearchPhase::Converged
                        }
                    };
                }
            }
            SearchPhase::Fly { target_m } => {
                // Settled in position, and the yaw servo done turning: an
                // observation's D^c is the view of a position, not of a turn.
                let turned = self.framing.is_none_or(|f| {
                    (f.measured_center_px[0] - f.desired_center_px[0]).abs() <= OBSERVE_FRAMING_PX
                });
                if in_search && out.settled && turned {
                    self.search = SearchPhase::Collect {
                        target_m: *target_m,
                        dc_frames: Vec::with_capacity(self.frames_needed),
                        views: Vec::with_capacity(self.frames_needed),
                        positions: Vec::with_capacity(self.frames_needed),
                    };
                }
            }
            SearchPhase::Collect {
                target_m,
                dc_frames,
                views,
                positions,
            } => {
                let target_m = *target_m;
                if !in_search {
                    // A hold interrupted the observation: settle again.
                    self.search = SearchPhase::Fly { target_m };
                } else {
                    if let Some((dc, view)) = &frame_dc {
                        dc_frames.push(*dc);
                        views.push(view.clone());
                        positions.push(estimate.position_m);
                    }
                    if dc_frames.len() >= self.frames_needed {
                        let n = positions.len() as f64;
                        let mean_m: [f64; 3] = std::array::from_fn(|k| {
                            positions.iter().map(|p| p[k]).sum::<f64>() / n
                        });
                        if distance(mean_m, target_m) <= 0.9 * self.spec.search.arrival_radius_m {
                            observed =
                                Some((mean_m, std::mem::take(dc_frames), std::mem::take(views)));
                        } else {
                            // Drifted while hovering: settle again.
                            self.search = SearchPhase::Fly { target_m };
                        }
                    }
                }
            }
            SearchPhase::Converged => {}
        }
        if let Some((mean_m, dc_frames, views)) = observed {
            let t0 = self.search_t0_s.unwrap_or(t_s);
            self.planner.observe(Observation {
                position_m: mean_m,
                dc_frames,
                t_s: t_s - t0,
                views,
            })?;
            self.finish_search(t_s);
            if self.outcome.is_none()
                && let Some(next) = self.planner.next_target()
            {
                self.search = SearchPhase::Fly { target_m: next };
            }
        }

        if let Some(check) = out.preflight_failed {
            self.ending = Ending::PreflightFailed(check);
        }
        let finished = out.ready_to_exit
            || out.preflight_failed.is_some()
            || (self.launched && out.state == FlightState::Idle);
        let phase = match out.state {
            FlightState::Idle if finished => MissionPhase::Done,
            FlightState::Idle => MissionPhase::Idle,
            FlightState::TakeOff => MissionPhase::TakingOff,
            FlightState::Search if matches!(self.search, SearchPhase::Enter) => {
                MissionPhase::Climbing
            }
            FlightState::Search => MissionPhase::Searching,
            FlightState::Frame => MissionPhase::Framing,
            FlightState::Shoot => MissionPhase::TakingPhoto,
            FlightState::Return | FlightState::Land => MissionPhase::Landing,
            FlightState::Hold | FlightState::Emergency => MissionPhase::Failsafe,
        };
        Ok(MissionOutputs {
            commands,
            phase: phase as u8,
            flight_state: out.state as u8,
            setpoint_m: out.diagnostics.position_target_m,
            yaw_rate_rad_s: out.diagnostics.world_command.yaw_rate_rad_s,
            mpc_iterations: out.diagnostics.mpc_iterations,
            estimate_position_m: estimate.position_m,
            estimate_yaw_rad: estimate.yaw_rad,
            subjects_m: subjects
                .iter()
                .map(|s| [s.floor_position_m[0], s.floor_position_m[1], s.radius_m])
                .collect(),
            frame_dc: frame_dc.map(|(dc, _)| dc),
            observations: self.planner.history().len() as u32,
            best_position_m: self.best_m,
            finished,
        })
    }
}

#[cfg(test)]
#[path = "step_tests.rs"]
mod tests;
