//! The photo mission as a loop logic.
//!
//! Contract: [`MissionLogic`] is a thin adapter: the mission itself is
//! `skyframe_mission::step::MissionStep`, built from a `MissionSpec`, stepped
//! on the loop's [`LoopInputs`] snapshot; this module only adds the
//! recording's [`TickView`] ([`MissionView`]), the log's events and the
//! run's one-line outcome ([`flight_outcome`]).

use skyframe_control::failsafe::Trigger;
use skyframe_control::{FlightState, Reason};
use skyframe_mission::MissionSpec;
use skyframe_mission::step::{MissionStep, StepError};
use skyframe_msgs::{DroneCommandMsg, MissionPhase, Tick};
use skyframe_recorder::view;

pub use skyframe_mission::step::MissionOutputs;

use crate::logic::{FlightOutcome, LoopLogic, LoopOutput, PhotoFacts, SceneView, TickView};
use skyframe_msgs::LoopInputs;

impl LoopOutput for MissionOutputs {
    fn commands(&self) -> &[DroneCommandMsg] {
        &self.commands
    }

    fn phase(&self) -> MissionPhase {
        self.mission_phase()
    }

    fn finished(&self) -> bool {
        self.finished
    }
}

fn gaussians(mixture: &skyframe_composition::Gmm2) -> Vec<view::Gaussian2> {
    mixture
        .components()
        .iter()
        .map(|c| view::Gaussian2 {
            mean_px: c.mean_px,
            cov_px2: [c.cov_px2[0][0], c.cov_px2[0][1], c.cov_px2[1][1]],
            weight: c.weight,
        })
        .collect()
}

/// What a mission tick looks like to a person (the recording's overlays and
/// search scene).
#[derive(Debug, Default)]
pub struct MissionView {
    /// Observations when the search scene was last sent.
    sent_observations: Option<u32>,
}

impl MissionView {
    /// The view of `step` after the tick that gave `outputs`. The search scene
    /// is sent on the first tick and when an observation was added, not every
    /// tick: it is a thousand cubes.
    pub fn view(&mut self, step: &MissionStep, tick: Tick, outputs: &MissionOutputs) -> TickView {
        let reference = step
            .scorer()
            .reference_pixels()
            .map(|gmm| gaussians(&gmm))
            .unwrap_or_default();
        let changed = self.sent_observations != Some(outputs.observations);
        let scene = (changed || tick.index == 0).then(|| scene_view(step, outputs));
        self.sent_observations = Some(outputs.observations);
        TickView {
            subjects: step.last_mixture().map(gaussians).unwrap_or_default(),
            reference,
            score_dc: outputs.frame_dc,
            label: format!("{:?}", outputs.mission_phase()),
            scene,
        }
    }
}

fn scene_view(step: &MissionStep, outputs: &MissionOutputs) -> SceneView {
    let search_box = step.spec().search.search_box;
    let mut map_cells = Vec::new();
    if let Some(map) = step.planner().map() {
        let dims = map.dims;
        let size_m: [f64; 3] = std::array::from_fn(|k| {
            (search_box.max_m[k] - search_box.min_m[k]) / (dims[k].max(2) - 1) as f64
        });
        map_cells = map
            .nodes()
            .into_iter()
            .zip(&map.values)
            .map(|(center_m, &value)| view::MapCell {
                center_m,
                size_m,
                value,
            })
            .collect();
    }
    SceneView {
        box_min_m: search_box.min_m,
        box_max_m: search_box.max_m,
        map: map_cells,
        observations: step
            .observations()
            .iter()
            .map(|o| view::Observation {
                position_m: o.position_m,
                dc: o.dc,
            })
            .collect(),
        target_m: outputs.setpoint_m,
    }
}

/// The mission as a loop logic.
pub struct MissionLogic {
    step: MissionStep,
    view: MissionView,
    /// How many of the mission's state changes [`LoopLogic::events`] told.
    state_changes_told: usize,
    /// The newest tick's time and pose input, to say why a pose was not usable.
    last_tick_t_ns: u64,
    last_pose: Option<skyframe_msgs::Pose>,
    /// Whether the log last said the mission is re-anchoring.
    reanchoring_told: bool,
}

impl MissionLogic {
    /// The mission of `spec`.
    pub fn new(spec: MissionSpec) -> Result<Self, StepError> {
        Ok(Self {
            step: MissionStep::new(spec)?,
            view: MissionView::default(),
            state_changes_told: 0,
            last_tick_t_ns: 0,
            last_pose: None,
            reanchoring_told: false,
        })
    }

    /// The mission state machine (its planner, outcome, status).
    pub fn mission(&self) -> &MissionStep {
        &self.step
    }
}

impl LoopLogic for MissionLogic {
    type Outputs = MissionOutputs;
    type Error = StepError;

    fn step(&mut self, inputs: &LoopInputs) -> Result<MissionOutputs, StepError> {
        self.last_tick_t_ns = inputs.tick.t_ns;
        self.last_pose = inputs.pose;
        self.step.step(inputs)
    }

    fn view(&mut self, inputs: &LoopInputs, outputs: &MissionOutputs) -> TickView {
        self.view.view(&self.step, inputs.tick, outputs)
    }

    fn outcome(&self) -> Option<FlightOutcome> {
        Some(flight_outcome(
            &self.step,
            self.last_tick_t_ns as f64 * 1e-9,
        ))
    }

    fn events(&mut self) -> Vec<String> {
        let changes = self.step.state_changes();
        let new = changes.get(self.state_changes_told..).unwrap_or_default();
        self.state_changes_told = changes.len();
        // What the pose was when the state changed: a pose hold says whether
        // it was stale, lost or too uncertain.
        let pose = match &self.last_pose {
            None => "no pose yet".to_string(),
            Some(pose) => {
                let sigma_m = pose.covariance_diag[..3]
                    .iter()
                    .fold(0.0_f64, |a, &v| a.max(v))
                    .sqrt();
                format!(
                    "pose {:?}, {} ms old, sigma {sigma_m:.2} m",
                    pose.tracking(),
                    self.last_tick_t_ns.saturating_sub(pose.t_ns) / 1_000_000
                )
            }
        };
        let mut events: Vec<String> = new
            .iter()
            .map(|change| {
                format!(
                    "flight state {:?} ({:?}) at {:.2} s; {pose}",
                    change.state, change.reason, change.t_s
                )
            })
            .collect();
        let reanchoring = self.step.reanchoring();
        if reanchoring != self.reanchoring_told {
            self.reanchoring_told = reanchoring;
            events.push(if reanchoring {
                format!("search paused: flying back to the marker to re-anchor the pose; {pose}")
            } else {
                format!("search resumed: pose re-anchored; {pose}")
            });
        }
        events
    }
}

/// How the mission in `step` ended, as of `now_s`: the photo (when and
/// where) or why there was none, and how the drone came down.
pub fn flight_outcome(step: &MissionStep, now_s: f64) -> FlightOutcome {
    if let Some(check) = step.preflight_failed() {
        return FlightOutcome {
            photo_taken: false,
            line: format!("take-off refused, the drone stayed on the ground: {check}"),
            photo: None,
        };
    }
    let changes = step.state_changes();
    let landing = changes.iter().find(|c| c.state == FlightState::Land);
    let landed = changes
        .iter()
        .find(|c| c.state == FlightState::Idle && c.reason == Reason::Landed);
    let down = match (landing, landed) {
        (Some(land), Some(idle)) => match land.reason {
            Reason::Home => format!("landed at home at {:.1} s", idle.t_s),
            // Not a failsafe: the mission itself ended the flight (the status says why).
            Reason::Trigger(Trigger::MissionAbort) => format!(
                "the mission gave up at {:.1} s and landed where it was, down at {:.1} s",
                land.t_s, idle.t_s
            ),
            Reason::Trigger(why) => format!(
                "landed by the failsafe ({why}, at {:.1} s), down at {:.1} s",
                land.t_s, idle.t_s
            ),
            other => format!("landed ({other:?}) at {:.1} s", idle.t_s),
        },
        (Some(land), None) => format!(
            "landing since {:.1} s ({:?}) when the run stopped at {now_s:.1} s",
            land.t_s, land.reason
        ),
        (None, _) if changes.iter().any(|c| c.reason == Reason::Airborne) => format!(
            "still in the air ({:?}) when the run stopped at {now_s:.1} s",
            step.controller().state()
        ),
        (None, _) => format!("the run stopped at {now_s:.1} s before take-off"),
    };
    let photo = changes.iter().find(|c| c.reason == Reason::PhotoTaken);
    match (photo, step.photo_detections()) {
        (Some(shot), Some(_)) => {
            let at = step
                .outcome()
                .map(|o| {
                    let [x, y, z] = o.best_position_m;
                    format!(" at ({x:.2}, {y:.2}, {z:.2}) m")
                })
                .unwrap_or_default();
            let search = step.outcome();
            FlightOutcome {
                photo_taken: true,
                line: format!("photo taken at {:.1} s{at}; {down}", shot.t_s),
                photo: Some(PhotoFacts {
                    mission_time_s: shot.t_s,
                    viewpoint_m: search.map(|o| o.best_position_m),
                    dc: search.map(|o| o.best_dc).filter(|dc| dc.is_finite()),
                    reference: step.spec().reference.name().to_string(),
                }),
            }
        }
        _ => FlightOutcome {
            photo_taken: false,
            line: match step.status() {
                "ok" => format!("no photo; {down}"),
                status => format!("no photo ({status}); {down}"),
            },
            photo: None,
        },
    }
}
