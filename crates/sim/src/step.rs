//! The photo mission as one pure per-tick state machine, shared by
//! `skyframe sim` (lockstep, [`crate::mission::run_mission`]) and
//! `skyframe run` (the daemon's loop logic, `runtime::mission::MissionLogic`).
//!
//! Contract: [`MissionStep`] is built from a [`MissionSpec`] — only what a real
//! flight knows before take-off (search box, take-off/home point, reference
//! composition and scorer settings, camera intrinsics, the airframe model,
//! planner and its seed) — and each tick [`MissionStep::step`] maps exactly what
//! the loop sees ([`MissionInputs`]: the newest telemetry, pose and detections,
//! each held across ticks with its own `t_ns`, and the stop request) to the
//! tick's [`MissionOutputs`] (the drone commands and diagnostics). A sample is
//! used once, on the first tick it appears (by its `t_ns`). No clock, no I/O,
//! no scene: the same spec and inputs give the same outputs bit for bit.
//!
//! The mission: send `TakeOff` on tick 0; once hovering, fly to the entry point
//! (the take-off spot clamped into the box, at mid height), where the search
//! clock starts; run the planner: fly to each target facing the subjects'
//! centroid, and once settled (within half the arrival radius, slower than
//! 0.1 m/s, yaw within 3°) collect `frames_per_observation` frames of D^c and
//! the mean estimated position, and observe (re-settle if the mean drifted
//! past 0.9 × the arrival radius); when the planner is done, fly to its
//! recommendation, turn until the subject mixture's horizontal centre matches
//! the reference's (5 frames within 4 px, or `framing_timeout_s`), take the
//! photo and land. A stop request or `max_mission_s` lands at once.

use serde::{Deserialize, Serialize};
use skyframe_composition::{CompositionError, Gmm2, Reference};
use skyframe_msgs::link::{DroneCommand, FlyingState, PilotCommand, Telemetry};
use skyframe_msgs::{
    Detections, DroneCommandMsg, MissionPhase, Pose, TelemetryMsg, Tick, TrackingState,
};
use skyframe_viewpoint::{Observation, ObservationRecord, Outcome, SearchConfig, ViewpointError};

use crate::autopilot::{Estimate, Observer, PdController, PositionController, Setpoint};
use crate::camera::Intrinsics;
use crate::dynamics::{DynamicsParams, wrap_angle};
use crate::planner::{self, Planner, PlannerKind};
use crate::sensors::PoseEstimate;
use crate::truth::Scorer;

/// Why a mission step failed.
#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error("viewpoint search: {0}")]
    Viewpoint(#[from] ViewpointError),
    #[error("composition: {0}")]
    Composition(#[from] CompositionError),
    #[error(transparent)]
    Telemetry(#[from] skyframe_msgs::UnknownFlyingState),
}

/// Everything the mission knows before take-off.
#[derive(Debug, Clone)]
pub struct MissionSpec {
    pub planner: PlannerKind,
    pub planner_seed: u64,
    /// Budgets, tuning and the search box (`search.search_box`).
    pub search: SearchConfig,
    /// Where the drone takes off and comes home to (floor x, y), m.
    pub takeoff_m: [f64; 2],
    /// The user's reference composition.
    pub reference: Reference,
    /// How many subjects the photo should show (the scorer penalises missing ones).
    pub expected_subjects: usize,
    pub intrinsics: Intrinsics,
    /// The airframe model the state observer predicts with.
    pub airframe: DynamicsParams,
    /// The floor point the drone faces while searching, m (the subjects' centroid).
    pub facing_point_m: [f64; 2],
    /// The drone lands after this much mission time, s.
    pub max_mission_s: f64,
    pub framing_timeout_s: f64,
}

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
    /// Commands for the drone, in order (at most a few per tick).
    pub commands: Vec<DroneCommandMsg>,
    /// A [`MissionPhase`] code.
    pub phase: u8,
    /// Where the controller is steering, m.
    pub setpoint_m: Option<[f64; 3]>,
    pub setpoint_yaw_rad: Option<f64>,
    /// The observer's estimate after this tick's inputs.
    pub estimate_position_m: [f64; 3],
    pub estimate_yaw_rad: f64,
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

#[derive(Debug, Clone)]
enum Phase {
    TakeOff,
    Enter,
    Fly {
        target_m: [f64; 3],
    },
    Collect {
        target_m: [f64; 3],
        dc_frames: Vec<f64>,
        positions: Vec<[f64; 3]>,
    },
    GoToBest {
        best_m: [f64; 3],
    },
    Frame {
        best_m: [f64; 3],
        yaw_rad: f64,
        started_s: f64,
        good_frames: usize,
    },
    Land,
    Done,
}

impl Phase {
    fn code(&self) -> MissionPhase {
        match self {
            Self::TakeOff => MissionPhase::TakingOff,
            Self::Enter => MissionPhase::Climbing,
            Self::Fly { .. } | Self::Collect { .. } => MissionPhase::Searching,
            Self::GoToBest { .. } | Self::Frame { .. } => MissionPhase::Framing,
            Self::Land => MissionPhase::Landing,
            Self::Done => MissionPhase::Done,
        }
    }
}

/// The subject mixture's horizontal centre, phantoms left out.
pub fn mixture_centre_u(mixture: &Gmm2, phantoms: usize) -> Option<f64> {
    let comps = mixture.components();
    let real = &comps[..comps.len().saturating_sub(phantoms)];
    let w: f64 = real.iter().map(|c| c.weight).sum();
    (w > 0.0).then(|| real.iter().map(|c| c.weight * c.mean_px[0]).sum::<f64>() / w)
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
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
}

/// The mission state machine (see the module contract).
pub struct MissionStep {
    spec: MissionSpec,
    scorer: Scorer,
    reference_u_px: f64,
    entry_m: [f64; 3],
    planner: Box<dyn Planner + Send>,
    controller: PdController,
    observer: Observer,
    frames_needed: usize,
    phase: Phase,
    command: PilotCommand,
    flying_state: FlyingState,
    search_t0_s: Option<f64>,
    search_end_s: Option<f64>,
    outcome: Option<Outcome>,
    best_m: Option<[f64; 3]>,
    ending: Ending,
    last_telemetry_ns: Option<u64>,
    last_pose_ns: Option<u64>,
    last_detections_ns: Option<u64>,
    /// The newest frame's subject mixture (for views).
    last_mixture: Option<Gmm2>,
    /// The detections the photo was taken on.
    photo_detections: Option<Detections>,
}

impl MissionStep {
    pub fn new(spec: MissionSpec) -> Result<Self, StepError> {
        let scorer = Scorer::with_reference(
            spec.reference.clone(),
            &spec.intrinsics,
            spec.expected_subjects,
        );
        let reference_u_px = {
            let reference = scorer.reference_pixels()?;
            mixture_centre_u(&reference, 0).unwrap_or(spec.intrinsics.cx_px)
        };
        let search_box = spec.search.search_box;
        let entry_m = search_box.clamp([
            spec.takeoff_m[0],
            spec.takeoff_m[1],
            search_box.center_m()[2],
        ]);
        let mut search_config = spec.search.clone();
        search_config.start_position_m = Some(entry_m);
        let planner = planner::build(spec.planner, &search_config, spec.planner_seed)?;
        let frames_needed = planner.frames_per_observation().max(1);
        Ok(Self {
            scorer,
            reference_u_px,
            entry_m,
            planner,
            controller: PdController::new(spec.airframe),
            observer: Observer::new(spec.airframe),
            frames_needed,
            phase: Phase::TakeOff,
            command: PilotCommand::HOVER,
            flying_state: FlyingState::Landed,
            search_t0_s: None,
            search_end_s: None,
            outcome: None,
            best_m: None,
            ending: Ending::Normal,
            last_telemetry_ns: None,
            last_pose_ns: None,
            last_detections_ns: None,
            last_mixture: None,
            photo_detections: None,
            spec,
        })
    }

    pub fn spec(&self) -> &MissionSpec {
        &self.spec
    }

    pub fn scorer(&self) -> &Scorer {
        &self.scorer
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

    /// `ok`, `no recommendation`, `timeout` (landed at `max_mission_s`) or
    /// `stopped` (a stop request), as `summary.json` reports it.
    pub fn status(&self) -> &'static str {
        match self.ending {
            Ending::Normal => "ok",
            Ending::NoRecommendation => "no recommendation",
            Ending::TimedOut => "timeout",
            Ending::Stopped => "stopped",
        }
    }

    fn finish_search(&mut self, t_s: f64) -> Option<[f64; 3]> {
        let done = self.planner.outcome()?;
        self.outcome = Some(done);
        self.search_end_s = Some(t_s);
        let best_m = self.spec.search.search_box.clamp(done.best_position_m);
        self.best_m = Some(best_m);
        Some(best_m)
    }

    /// One tick (see the module contract).
    pub fn step(&mut self, inputs: &MissionInputs) -> Result<MissionOutputs, StepError> {
        let tick = inputs.tick;
        let t_s = tick.t_s();
        let dt_s = 1.0 / Tick::RATE_HZ as f64;
        let mut commands = Vec::new();
        if tick.index == 0 {
            commands.push(DroneCommandMsg::new(tick.t_ns, DroneCommand::TakeOff));
        }
        self.observer
            .predict(self.command, if tick.index == 0 { 0.0 } else { dt_s });
        if let Some(message) = fresh(
            inputs.telemetry,
            |t: &TelemetryMsg| t.t_ns,
            &mut self.last_telemetry_ns,
        ) {
            let telemetry = Telemetry::try_from(message)?;
            self.observer.update_telemetry(&telemetry);
            self.flying_state = telemetry.flying_state;
        }
        if let Some(pose) = fresh(inputs.pose, |p: &Pose| p.t_ns, &mut self.last_pose_ns)
            && pose.tracking() != Some(TrackingState::Lost)
        {
            self.observer.update_pose(&PoseEstimate {
                t_ns: pose.t_ns,
                position_m: pose.world_from_body_translation_m,
                yaw_rad: pose.yaw_rad(),
            });
        }
        let detections: Option<Detections> = fresh(
            inputs.detections,
            |d: &Detections| d.t_ns,
            &mut self.last_detections_ns,
        );
        let estimate: Estimate = *self.observer.estimate();

        if self.search_t0_s.is_some() && self.best_m.is_none() {
            let t0 = self.search_t0_s.unwrap_or(t_s);
            self.planner.check_time(t_s - t0);
            if let Some(best_m) = self.finish_search(t_s) {
                self.phase = Phase::GoToBest { best_m };
            }
        }

        let facing_point = self.spec.facing_point_m;
        let facing = |p: [f64; 3]| (facing_point[1] - p[1]).atan2(facing_point[0] - p[0]);
        let settle_radius_m = 0.5 * self.spec.search.arrival_radius_m;
        let settled = |target: [f64; 3], yaw: f64| {
            distance(target, estimate.position_m) < settle_radius_m
                && estimate.speed_m_s() < 0.1
                && wrap_angle(yaw - estimate.yaw_rad).abs() < 3f64.to_radians()
        };
        let mut frame_dc = None;
        if let Some(d) = &detections
            && let Ok(score) = self.scorer.score(d)
        {
            frame_dc = Some(score.dc);
            self.last_mixture = Some(score.mixture);
        }
        let mut setpoint: Option<Setpoint> = None;
        let mut next_phase: Option<Phase> = None;
        let timed_out = t_s >= self.spec.max_mission_s;
        let entry_m = self.entry_m;
        let must_land = (inputs.stop_requested || timed_out)
            && !matches!(self.phase, Phase::Land | Phase::Done);
        if must_land {
            self.ending = if inputs.stop_requested {
                Ending::Stopped
            } else {
                Ending::TimedOut
            };
        }
        let mut observed = None;
        match &mut self.phase {
            _ if must_land => {
                next_phase = Some(Phase::Land);
            }
            Phase::TakeOff => {
                if self.flying_state == FlyingState::Hovering {
                    next_phase = Some(Phase::Enter);
                }
            }
            Phase::Enter => {
                setpoint = Some(Setpoint {
                    position_m: entry_m,
                    yaw_rad: facing(entry_m),
                });
                if distance(entry_m, estimate.position_m) < 0.15 {
                    self.search_t0_s = Some(t_s);
                    next_phase = Some(match self.planner.next_target() {
                        Some(target_m) => Phase::Fly { target_m },
                        None => {
                            self.ending = Ending::NoRecommendation;
                            Phase::Land
                        }
                    });
                }
            }
            Phase::Fly { target_m } => {
                let target = *target_m;
                let yaw = facing(target);
                setpoint = Some(Setpoint {
                    position_m: target,
                    yaw_rad: yaw,
                });
                if settled(target, yaw) {
                    next_phase = Some(Phase::Collect {
                        target_m: target,
                        dc_frames: Vec::with_capacity(self.frames_needed),
                        positions: Vec::with_capacity(self.frames_needed),
                    });
                }
            }
            Phase::Collect {
                target_m,
                dc_frames,
                positions,
            } => {
                let target = *target_m;
                setpoint = Some(Setpoint {
                    position_m: target,
                    yaw_rad: facing(target),
                });
                if let Some(d) = &detections {
                    dc_frames.push(self.scorer.score(d)?.dc);
                    positions.push(estimate.position_m);
                }
                if dc_frames.len() >= self.frames_needed {
                    let n = positions.len() as f64;
                    let mean_m: [f64; 3] =
                        std::array::from_fn(|k| positions.iter().map(|p| p[k]).sum::<f64>() / n);
                    if distance(mean_m, target) <= 0.9 * self.spec.search.arrival_radius_m {
                        observed = Some((mean_m, std::mem::take(dc_frames)));
                    } else {
                        // Drifted while hovering: settle again.
                        next_phase = Some(Phase::Fly { target_m: target });
                    }
                }
            }
            Phase::GoToBest { best_m } => {
                let best = *best_m;
                let yaw = facing(best);
                setpoint = Some(Setpoint {
                    position_m: best,
                    yaw_rad: yaw,
                });
                if settled(best, yaw) {
                    next_phase = Some(Phase::Frame {
                        best_m: best,
                        yaw_rad: yaw,
                        started_s: t_s,
                        good_frames: 0,
                    });
                }
            }
            Phase::Frame {
                best_m,
                yaw_rad,
                started_s,
                good_frames,
            } => {
                if let Some(d) = &detections {
                    let score = self.scorer.score(d)?;
                    if let Some(u) = mixture_centre_u(&score.mixture, score.phantom_subjects) {
                        let error_px = u - self.reference_u_px;
                        // Subjects right of where the reference wants them: turn right (yaw −).
                        *yaw_rad =
                            estimate.yaw_rad - 0.7 * (error_px / self.spec.intrinsics.fx_px).atan();
                        *good_frames = if error_px.abs() < 4.0 {
                            *good_frames + 1
                        } else {
                            0
                        };
                    }
                }
                setpoint = Some(Setpoint {
                    position_m: *best_m,
                    yaw_rad: *yaw_rad,
                });
                if *good_frames >= 5 || t_s - *started_s >= self.spec.framing_timeout_s {
                    commands.push(DroneCommandMsg::new(tick.t_ns, DroneCommand::TakePhoto));
                    self.photo_detections = Some(inputs.detections.unwrap_or_default());
                    next_phase = Some(Phase::Land);
                }
            }
            Phase::Land => {
                if self.flying_state == FlyingState::Landed && tick.index > 0 {
                    next_phase = Some(Phase::Done);
                }
            }
            Phase::Done => {}
        }
        if let Some((mean_m, dc_frames)) = observed {
            let t0 = self.search_t0_s.unwrap_or(t_s);
            self.planner.observe(Observation {
                position_m: mean_m,
                dc_frames,
                t_s: t_s - t0,
            })?;
            if let Some(best_m) = self.finish_search(t_s) {
                next_phase = Some(Phase::GoToBest { best_m });
            } else if let Some(next) = self.planner.next_target() {
                next_phase = Some(Phase::Fly { target_m: next });
            }
        }
        if let Some(next) = next_phase {
            if matches!(next, Phase::Land) {
                self.command = PilotCommand::HOVER;
                setpoint = None;
                commands.push(DroneCommandMsg::new(tick.t_ns, DroneCommand::Land));
            }
            self.phase = next;
        }
        if let Some(sp) = setpoint {
            self.command = self.controller.command(&estimate, &sp);
            commands.push(DroneCommandMsg::new(
                tick.t_ns,
                DroneCommand::Pilot(self.command),
            ));
        }
        Ok(MissionOutputs {
            commands,
            phase: self.phase.code() as u8,
            setpoint_m: setpoint.map(|sp| sp.position_m),
            setpoint_yaw_rad: setpoint.map(|sp| sp.yaw_rad),
            estimate_position_m: estimate.position_m,
            estimate_yaw_rad: estimate.yaw_rad,
            frame_dc,
            observations: self.planner.history().len() as u32,
            best_position_m: self.best_m,
            finished: matches!(self.phase, Phase::Done),
        })
    }
}
