//! The flight's brain: what a photo mission decides, tick by tick, from what the
//! drone reports.
//!
//! Contract: pure and deterministic — no clock (time is the loop's `Tick`), no I/O,
//! no scene: everything the mission knows before take-off is its [`MissionSpec`],
//! and every random draw comes from a `ChaCha8Rng` seeded by it. The daemon (on a
//! real or simulated drone) and the lockstep simulator drive the same
//! [`MissionStep`]. Modules:
//! - [`step`]: the photo mission as a per-tick state machine (`MissionStep`, flown by the
//!   control crate's `Controller`);
//! - [`observer`]: the state observer the controller flies on (pose, telemetry, commanded tilt and yaw);
//! - [`subjects`]: the keep-out subjects estimated from detections (feet back-projected onto the floor);
//! - [`planner`]: the viewpoint planners (`paper`, `skyframe`, PSO alone, the paper's grid, GP-EI);
//! - [`spec`]: what a mission is told before take-off (`MissionPlan` → `MissionSpec`);
//! - [`scorer`]: one frame's D^c against the reference, as seen and as the yaw servo would
//!   frame it, and the photo's framing choice;
//! - [`airframe`]: the airframe model's parameters (the Bebop 2's settings and time constants).

pub mod airframe;
pub mod observer;
pub mod planner;
pub mod scorer;
pub mod spec;
pub mod step;
pub mod subjects;

/// The camera model lives with the viewpoint model that predicts what a viewpoint sees.
pub use skyframe_viewpoint::camera;

pub use airframe::DynamicsParams;
pub use planner::PlannerKind;
pub use spec::{ExpectedSubjects, MissionPlan, MissionSpec};
pub use step::{MissionOutputs, MissionStep};
