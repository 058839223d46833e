//! The loop's logic as a pure step: an input snapshot in, outputs out.
//!
//! Contract: [`LoopLogic::step`] sees nothing but the [`LoopInputs`] it is
//! given (and its own state, built from the config and a seed), so feeding a
//! recording's snapshots back through a freshly built logic reproduces every
//! output bit for bit. The runtime hosts it live; replay hosts it offline.

use std::fmt::Debug;

use serde::{Serialize, de::DeserializeOwned};
use skyframe_msgs::{DroneCommandMsg, LoopInputs, MissionPhase};
use skyframe_recorder::view::{Gaussian2, MapCell, Observation};

/// What every logic's outputs must expose to the runtime.
pub trait LoopOutput {
    /// The commands for the drone link this tick, in order.
    fn commands(&self) -> &[DroneCommandMsg];
    /// The phase, for the loop status.
    fn phase(&self) -> MissionPhase;
    /// True once the mission is over and the drone is down: the runtime stops.
    fn finished(&self) -> bool;
}

/// What a tick looks like to a person, for the recording (not part of the
/// exact outputs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TickView {
    pub subjects: Vec<Gaussian2>,
    pub reference: Vec<Gaussian2>,
    pub score_dc: Option<f64>,
    pub label: String,
    /// The search scene, when it changed this tick.
    pub scene: Option<SceneView>,
}

/// The search as a 3D scene.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneView {
    pub box_min_m: [f64; 3],
    pub box_max_m: [f64; 3],
    pub map: Vec<MapCell>,
    pub observations: Vec<Observation>,
    pub target_m: Option<[f64; 3]>,
}

/// The deterministic loop: composition → viewpoint → control, one tick at a
/// time.
pub trait LoopLogic {
    type Outputs: LoopOutput + Serialize + DeserializeOwned + PartialEq + Debug;
    type Error: std::error::Error + Send + Sync + 'static;

    fn step(&mut self, inputs: &LoopInputs) -> Result<Self::Outputs, Self::Error>;

    /// The tick as a person would look at it; empty by default.
    fn view(&mut self, _inputs: &LoopInputs, _outputs: &Self::Outputs) -> TickView {
        TickView::default()
    }

    /// What changed in the flight this tick that a person should read in the
    /// log (a flight-state change and its reason), each event once; none by
    /// default. Not part of the exact outputs.
    fn events(&mut self) -> Vec<String> {
        Vec::new()
    }

    /// How the run ended, for the person who started it (photo taken or
    /// not, and why); none by default.
    fn outcome(&self) -> Option<FlightOutcome> {
        None
    }
}

/// How a run ended: one line a person understands.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightOutcome {
    pub photo_taken: bool,
    /// e.g. `photo taken at 41.2 s at (-0.50, -0.05, 1.40) m; landed at home
    /// at 49.8 s`, or `take-off refused, the drone stayed on the ground: …`.
    pub line: String,
    /// What the mission knew when it took the photo (for the photo's
    /// metadata file); `None` without a photo.
    pub photo: Option<PhotoFacts>,
}

/// The mission's facts about its photo.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhotoFacts {
    /// When the photo was ordered, mission seconds (loop clock).
    pub mission_time_s: f64,
    /// The viewpoint it was taken from (the search's recommendation, flown
    /// to), world metres.
    pub viewpoint_m: Option<[f64; 3]>,
    /// The model's D^c estimate there (`None` before any observation).
    pub dc: Option<f64>,
    /// The reference composition's name.
    pub reference: String,
}
