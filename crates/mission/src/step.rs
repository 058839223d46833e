//! The photo mission as one pure per-tick state machine: the daemon's loop
//! logic (`runtime::mission::MissionLogic`), which `skyframe run` flies in
//! real time and `skyframe sim` in lockstep (`runtime::daemon::fly_sim`),
//! flown by the control crate's [`Controller`] (MPC, geofence, keep-out, yaw
//! servo, failsafe state machine).
//!
//! Contract: [`MissionStep`] is built from a [`MissionSpec`] — only what a real
//! flight knows before take-off (search box, take-off/home point, reference
//! composition and scorer settings, camera intrinsics, the airframe model,
//! the control config, planner and its seed) — and each tick
//! [`MissionStep::step`] maps exactly what the loop sees ([`LoopInputs`]:
//! the newest telemetry, pose and detections, each held across ticks with its
//! own `t_ns`, and the stop request) to the tick's [`MissionOutputs`] (the
//! drone commands and diagnostics). A sample is used once, on the first tick it
//! appears (by its own `t_ns`). No clock, no I/O, no scene: the same spec and
//! inputs give the same outputs bit for bit.
//!
//! Each tick: the state observer folds in the new samples; new detections are
//! seen from where the drone was when their frame was captured (the
//! observer's remembered estimate at the frame's `t_ns`: the video is ~0.3 s
//! late on a real flight), scored (D^c), give the framing measurement for the
//! yaw servo (the subject mixture's centre, moved by the turn the camera has
//! made since the frame, against the reference's horizontal centre; only frames
//! with the usual box count, [`UsualCount`]; the vertical
//! framing is left to the search over z, so the camera is not tilted) and
//! feed the keep-out subject tracker ([`crate::subjects`]); the controller
//! steps with the search's current target. Mission events: `Start` until the
//! controller leaves `Idle`; once it searches, fly to the entry point (the
//! take-off spot clamped into the box, at mid height), where the people the
//! photo should show are counted when the spec leaves that to the detections
//! (`ExpectedSubjects::FromDetections`: the median box count of
//! [`COUNT_FRAMES`] frames there; the scorer and planner are built for that
//! count, waiting up to
//! [`SUBJECTS_WAIT_S`] for a first one, else the mission lands with status
//! "no people seen") and the search clock starts; then the planner's targets: when the controller reports `settled`
//! in `Search` and the newest frame's horizontal framing error is within
//! [`OBSERVE_FRAMING_PX`] (the yaw servo has stopped turning), collect `frames_per_observation` frames captured
//! from then on (a late frame from before saw the drone still settling), each as the servo
//! would frame it ([`Scorer::framed`]: its boxes turned until the subjects' centre is on
//! the reference's; the planner gets those boxes and D^c, at the frame's heading plus the
//! turn), and the mean estimated position at their capture, and observe (re-settle if the mean drifted past
//! 0.9 × the arrival radius, or if the controller left `Search`); when the
//! planner is done, `SearchConverged` with its recommendation as the target
//! (the controller frames, shoots — its `TakePhoto` — and, on `PhotoTaken`
//! the tick after, returns home and lands). A stop request is the
//! controller's SIGTERM; `max_mission_s`, or a planner with nothing to try,
//! is a mission abort (land where it is). The mission is finished once the controller is
//! back in `Idle` after flying, or may exit on the ground after a stop.
//!
//! The photo's framing: the yaw servo puts the subjects' mixture centre on
//! the reference's (`desired_center_px`), which is the best heading when the
//! group is laid out like the reference but not in general (five people
//! whose mixture clusters unlike the reference's: D^c halves 20 px off it).
//! So while the controller frames the photo, each new frame is also scored
//! as the camera would see it turned to every offset in
//! [`FRAMING_OFFSETS_PX`](crate::scorer::FRAMING_OFFSETS_PX) (`Scorer::framing_curve`, an exact yaw rotation
//! of the boxes), and the servo's target moves by the offset whose D^c, held
//! over its neighbours, is lower than the current framing's by more than
//! [`FRAMING_MARGIN`](crate::scorer::FRAMING_MARGIN) and by [`FRAMING_SIGNIFICANCE`](crate::scorer::FRAMING_SIGNIFICANCE) standard errors of the
//! newest frames' paired gains (at least [`FRAMING_MIN_FRAMES`](crate::scorer::FRAMING_MIN_FRAMES) of them).
//! Only frames captured once the controller reported the drone settled in
//! `Frame` count, and the photo waits ([`PhotoFraming::ready`], the
//! controller's `photo_framed`) until [`FRAMING_FRAMES`](crate::scorer::FRAMING_FRAMES) of them chose the framing and
//! the newest [`FRAMED_FRAMES`](crate::scorer::FRAMED_FRAMES) since it last moved sit on it within
//! [`FRAMED_MEAN_PX`](crate::scorer::FRAMED_MEAN_PX) on average (the controller's 8 s frame timeout still
//! bounds it). The search's observations are all made at the plain framing (offset 0).
//!
//! Re-anchoring: when the pose's position sigma passes [`REANCHOR_AT`] of
//! the controller's `max_position_sigma_m` while searching (dead reckoning
//! and VO drift between marker fixes), the search pauses (an observation
//! being collected is dropped) and the drone flies back to where the pose
//! was last anchored (sigma at most [`ANCHORED_AT`] of the limit, which only
//! a marker fix gives; the entry point before any such place), at the box's
//! lowest height (a floor marker is in a level camera's view from closer the
//! lower it flies); the search resumes once the sigma is down to
//! [`REANCHORED_AT`] of that limit. Without it the failsafe would land the
//! drone mid-search. The simulator's modelled pose (σ 2 cm) never re-anchors.

use serde::{Deserialize, Serialize};
use skyframe_composition::{CompositionError, Gmm2};
use skyframe_control::{
    ConfigError, ControlInputs, ControlOutput, Controller, FlightState, FramingMeasurement,
    MissionEvent, PoseEstimate as ControlPose, Preflight, Reason, Subject,
};
use skyframe_msgs::link::{DroneCommand, PilotCommand, Telemetry};
use skyframe_msgs::{
    Detections, DroneCommandMsg, LoopInputs, MissionPhase, Pose, TelemetryMsg, Tick, TrackingState,
};
use skyframe_viewpoint::{
    CompositionContext, FrameView, Observation, ObservationRecord, Outcome, ViewpointError,
};

use crate::camera::CameraPose;
use crate::observer::{Estimate, Observer, PoseSample};
use crate::planner::{self, Planner};
use crate::scorer::{PhotoFraming, Scorer, UsualCount, mixture_centre_px, turned_column_px};
use crate::spec::{ExpectedSubjects, MissionSpec};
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

/// How long the mission waits at the entry point for the people to count
/// (`ExpectedSubjects::FromDetections`) before it lands without a search, s.
pub const SUBJECTS_WAIT_S: f64 = 10.0;

/// Frames whose median box count is the people the photo should show.
pub const COUNT_FRAMES: usize = 9;

/// The scorer and the planner of a mission whose photo should show
/// `expected` people, the search entering at `entry_m`.
fn brain(
    spec: &MissionSpec,
    entry_m: [f64; 3],
    expected: usize,
) -> Result<(Scorer, Box<dyn Planner + Send>), StepError> {
    let scorer = Scorer::new(spec.reference.clone(), &spec.intrinsics, expected);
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
    Ok((scorer, planner))
}

/// An observation starts only once the newest frame's horizontal framing
/// error is within this, px (≈ 1° of yaw).
pub const OBSERVE_FRAMING_PX: f64 = 10.0;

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
        /// Frames captured before this (the video is late) saw the drone
        /// still settling.
        from_ns: u64,
        dc_frames: Vec<f64>,
        /// Each frame's boxes and heading, in `dc_frames`' order.
        views: Vec<FrameView>,
        positions: Vec<[f64; 3]>,
    },
    Converged,
}

/// One frame as the yaw servo would frame it (module contract): its D^c
/// and what the planner keeps of it, with where it was seen from. A frame
/// the servo does not frame on (an unusual box count, no subjects) is kept
/// as seen: the model values an observation by its frames with the most
/// common box count, which leaves such a frame out.
#[derive(Debug, Clone)]
struct SeenFrame {
    dc: f64,
    view: FrameView,
    /// The frame's capture time.
    t_ns: u64,
    /// The estimated position at capture.
    position_m: [f64; 3],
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
    /// `ExpectedSubjects::FromDetections` and nobody confirmed at the entry point.
    NoSubjects,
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
    /// How many people the photo should show, once known (module contract).
    subjects_counted: Option<usize>,
    /// When the mission began counting people at the entry point.
    subjects_wait_t0_s: Option<f64>,
    /// The box count of each frame seen there.
    box_counts: Vec<usize>,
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
    /// The photo's horizontal framing (module contract).
    photo_framing: PhotoFraming,
    /// Which frames the yaw servo frames on.
    usual_count: UsualCount,
    /// The newest frame's subject mixture (for views).
    last_mixture: Option<Gmm2>,
    /// The detections the photo was taken on.
    photo_detections: Option<Detections>,
    state_changes: Vec<StateChange>,
}

impl MissionStep {
    pub fn new(spec: MissionSpec) -> Result<Self, StepError> {
        let search_box = spec.search.search_box;
        let entry_m = search_box.clamp([
            spec.takeoff_m[0],
            spec.takeoff_m[1],
            search_box.center_m()[2],
        ]);
        let subjects_counted = match spec.expected_subjects {
            ExpectedSubjects::Count(n) => Some(n),
            ExpectedSubjects::FromDetections => None,
        };
        // Until the people are counted, the scorer (framing on the way in) counts one.
        let (scorer, planner) = brain(&spec, entry_m, subjects_counted.unwrap_or(1))?;
        let reference_u_px = {
            let reference = scorer.reference_pixels()?;
            mixture_centre_px(&reference, 0).map_or(spec.intrinsics.cx_px, |c| c[0])
        };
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
            subjects_counted,
            subjects_wait_t0_s: None,
            box_counts: Vec::new(),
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
            photo_framing: PhotoFraming::default(),
            usual_count: UsualCount::default(),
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
            Ending::NoSubjects => "no people seen",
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

    /// Whether the people the photo should show are counted, counting them
    /// now when they come from the detections: the median box count of the
    /// [`COUNT_FRAMES`] frames `frame` brings at the entry point (robust to a
    /// ghost or a miss in a frame), with the scorer and planner rebuilt for it
    /// (no observation has been made yet). With a median of none after
    /// [`SUBJECTS_WAIT_S`] there the mission ends without a search.
    fn count_subjects(&mut self, t_s: f64, frame: Option<&Detections>) -> Result<bool, StepError> {
        if self.subjects_counted.is_some() {
            return Ok(true);
        }
        let t0 = *self.subjects_wait_t0_s.get_or_insert(t_s);
        if let Some(frame) = frame {
            self.box_counts.push(frame.boxes().len());
        }
        let recent = &self.box_counts[self.box_counts.len().saturating_sub(COUNT_FRAMES)..];
        let seen = if recent.len() < COUNT_FRAMES {
            0
        } else {
            let mut sorted = recent.to_vec();
            sorted.sort_unstable();
            sorted[(COUNT_FRAMES - 1) / 2]
        };
        if seen == 0 {
            if t_s - t0 >= SUBJECTS_WAIT_S {
                self.ending = Ending::NoSubjects;
                self.search = SearchPhase::Converged;
            }
            return Ok(false);
        }
        let (scorer, planner) = brain(&self.spec, self.entry_m, seen)?;
        self.scorer = scorer;
        self.planner = planner;
        self.subjects_counted = Some(seen);
        Ok(true)
    }

    /// How many people the photo should show, once counted.
    pub fn expected_subjects(&self) -> Option<usize> {
        self.subjects_counted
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
    fn read_inputs(&mut self, inputs: &LoopInputs) -> Result<Option<Detections>, StepError> {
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
                &PoseSample {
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

    /// D^c, the framing measurement and the subject tracks from new
    /// detections, seen from `seen_from` (the estimate when their frame was
    /// captured); `yaw_now_rad` is the heading now. Returns the frame's own
    /// D^c and, when its subjects' centre is known, the frame as the yaw
    /// servo would frame it (module contract: what an observation keeps).
    fn perceive(
        &mut self,
        detections: &Detections,
        seen_from: &Estimate,
        yaw_now_rad: f64,
        pose_ok: bool,
    ) -> Option<(f64, Option<(f64, FrameView)>)> {
        if pose_ok {
            let camera = CameraPose {
                position_world_m: seen_from.position_m,
                yaw_rad: seen_from.yaw_rad,
                tilt_rad: 0.0,
            };
            self.tracker.update(&camera, detections);
        }
        let score = self.scorer.score(detections).ok()?;
        let mut framed = None;
        let usual_count = self.usual_count.push(detections.count);
        if let Some(centre) =
            mixture_centre_px(&score.mixture, score.phantom_subjects).filter(|_| usual_count)
        {
            self.choose_framing(detections, centre[0]);
            // Where the centre is now: the camera has turned since the frame
            // (a yaw servo on a late measurement alone overshoots).
            let turned_u_px = turned_column_px(
                centre[0],
                yaw_now_rad - seen_from.yaw_rad,
                &self.spec.intrinsics,
            );
            let desired_u_px = self.reference_u_px + self.photo_framing.offset_px();
            if self.controller.state() == FlightState::Frame {
                self.photo_framing
                    .add_error(detections.t_ns, turned_u_px - desired_u_px);
            }
            self.framing = Some(FramingMeasurement {
                t_ns: detections.t_ns,
                // The search owns the vertical composition (z): no tilt servo.
                desired_center_px: [desired_u_px, centre[1]],
                measured_center_px: [turned_u_px, centre[1]],
            });
            framed = self
                .scorer
                .framed(detections, centre[0], self.reference_u_px)
                .map(|(turn_rad, boxes, framed_score)| {
                    let view = FrameView {
                        yaw_rad: seen_from.yaw_rad + turn_rad,
                        tilt_rad: 0.0,
                        boxes_px: boxes
                            .iter()
                            .map(|b| [b.u0_px, b.v0_px, b.u1_px, b.v1_px])
                            .collect(),
                    };
                    (framed_score.dc, view)
                });
        }
        let dc = score.dc;
        self.last_mixture = Some(score.mixture);
        Some((dc, framed))
    }

    /// The photo's horizontal framing (module contract): while the controller
    /// frames the photo, each new frame's framing curve feeds the
    /// [`PhotoFraming`]; kept while shooting; the plain framing (offset 0)
    /// otherwise, so every observation of the search is made at it.
    fn choose_framing(&mut self, detections: &Detections, measured_u_px: f64) {
        if self.controller.state() == FlightState::Frame {
            let curve = self
                .scorer
                .framing_curve(detections, measured_u_px, self.reference_u_px);
            self.photo_framing.add_curve(detections.t_ns, curve);
        }
    }

    /// Re-anchoring (module contract): pause the search when the pose's sigma
    /// passes [`REANCHOR_AT`] of the limit, resume at [`REANCHORED_AT`], and
    /// remember where the pose was last well anchored.
    fn track_anchoring(&mut self, pose: Option<&Pose>, state: FlightState, estimate: &Estimate) {
        if let Some(sigma_m) = pose.map(position_sigma_m) {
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
    }

    /// The position the controller aims at this tick.
    fn target(&self) -> Option<[f64; 3]> {
        match &self.search {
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
        }
    }

    /// The mission's event for the controller in flight state `state`.
    fn mission_event(&self, state: FlightState) -> MissionEvent {
        if !self.launched && state == FlightState::Idle {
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
        }
    }

    /// The tick's commands: the controller's one-shot command (the photo
    /// remembers the detections it is taken on), then the PCMD.
    fn commands(
        &mut self,
        tick: Tick,
        out: &ControlOutput,
        inputs: &LoopInputs,
    ) -> Vec<DroneCommandMsg> {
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
        commands
    }

    /// The search's progress this tick: count the people and start at the
    /// entry point, settle, collect an observation's frames, observe, and
    /// take the planner's next target (module contract).
    fn advance_search(
        &mut self,
        tick: Tick,
        estimate: &Estimate,
        out: &ControlOutput,
        frame: Option<&SeenFrame>,
        new_detections: Option<&Detections>,
    ) -> Result<(), StepError> {
        let t_s = tick.t_s();
        // Settling at the entry point while re-anchoring is no observation.
        let in_search = out.state == FlightState::Search && !self.reanchoring;
        let mut observed = None;
        match &mut self.search {
            SearchPhase::Enter => {
                if in_search
                    && distance(self.entry_m, estimate.position_m) < 0.15
                    && self.count_subjects(t_s, new_detections)?
                {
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
                        from_ns: tick.t_ns,
                        dc_frames: Vec::with_capacity(self.frames_needed),
                        views: Vec::with_capacity(self.frames_needed),
                        positions: Vec::with_capacity(self.frames_needed),
                    };
                }
            }
            SearchPhase::Collect {
                target_m,
                from_ns,
                dc_frames,
                views,
                positions,
            } => {
                let target_m = *target_m;
                if !in_search {
                    // A hold interrupted the observation: settle again.
                    self.search = SearchPhase::Fly { target_m };
                } else {
                    if let Some(seen) = frame.filter(|seen| seen.t_ns >= *from_ns) {
                        dc_frames.push(seen.dc);
                        views.push(seen.view.clone());
                        positions.push(seen.position_m);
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
        } else if let (Some(t0), SearchPhase::Fly { .. } | SearchPhase::Collect { .. }) =
            (self.search_t0_s, &self.search)
        {
            // The timeout holds between observations too (a target the drone could not
            // settle at kept a lossy emulator flight searching to the mission's cap).
            self.planner.check_time(t_s - t0);
            self.finish_search(t_s);
        }
        Ok(())
    }

    /// The phase the loop reports for flight state `state`.
    fn phase(&self, state: FlightState, finished: bool) -> MissionPhase {
        match state {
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
        }
    }

    /// One tick (see the module contract).
    pub fn step(&mut self, inputs: &LoopInputs) -> Result<MissionOutputs, StepError> {
        let tick = inputs.tick;
        let t_s = tick.t_s();
        let new_detections = self.read_inputs(inputs)?;
        let estimate: Estimate = *self.observer.estimate();
        // Until the observer has taken a pose its estimate is a guess at the
        // origin, which the controller must not fly on (nor arm the fence on).
        let pose = not_lost(inputs.pose).filter(|_| self.observer.is_initialised());
        let perceived = match &new_detections {
            Some(d) => {
                // The frame was seen from where the drone was when it was
                // captured (the video is ~0.3 s late on a real flight).
                let seen_from = self.observer.position_and_yaw_at(d.t_ns).map_or(
                    estimate,
                    |(position_m, yaw_rad)| Estimate {
                        position_m,
                        yaw_rad,
                        ..estimate
                    },
                );
                self.perceive(d, &seen_from, estimate.yaw_rad, pose.is_some())
                    .map(|(dc, framed)| {
                        let (framed_dc, view) =
                            framed.unwrap_or_else(|| (dc, frame_view(d, &seen_from)));
                        (
                            dc,
                            SeenFrame {
                                dc: framed_dc,
                                view,
                                t_ns: d.t_ns,
                                position_m: seen_from.position_m,
                            },
                        )
                    })
            }
            None => None,
        };
        let (frame_dc, seen) = perceived.unzip();

        if self.search_t0_s.is_some() && self.outcome.is_none() {
            let t0 = self.search_t0_s.unwrap_or(t_s);
            self.planner.check_time(t_s - t0);
            self.finish_search(t_s);
        }
        let state = self.controller.state();
        self.track_anchoring(pose.as_ref(), state, &estimate);
        let target = self.target();
        let mission = self.mission_event(state);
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
                camera_pose_tracking: inputs
                    .pose
                    .is_some_and(|p| p.tracking() == Some(TrackingState::Tracking)),
                telemetry,
                mission,
                mission_abort: matches!(
                    self.ending,
                    Ending::TimedOut | Ending::NoRecommendation | Ending::NoSubjects
                ),
                sigterm: inputs.stop_requested,
                photo_framed: self.photo_framing.ready(),
            },
        );
        match out.state {
            FlightState::Frame if out.settled => self.photo_framing.settled(tick.t_ns),
            FlightState::Frame | FlightState::Shoot => {}
            _ => self.photo_framing.reset(),
        }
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
        let commands = self.commands(tick, &out, inputs);

        self.advance_search(
            tick,
            &estimate,
            &out,
            seen.as_ref(),
            new_detections.as_ref(),
        )?;

        if let Some(check) = out.preflight_failed {
            self.ending = Ending::PreflightFailed(check);
        }
        let finished = out.ready_to_exit
            || out.preflight_failed.is_some()
            || (self.launched && out.state == FlightState::Idle);
        let phase = self.phase(out.state, finished);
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
            frame_dc,
            observations: self.planner.history().len() as u32,
            best_position_m: self.best_m,
            finished,
        })
    }
}

#[cfg(test)]
#[path = "step_tests.rs"]
mod tests;
