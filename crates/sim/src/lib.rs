//! The simulated Bebop 2: the world the brain flies in, and what a simulated flight measures.
//!
//! Contract: everything here is deterministic — the same scene, parameters and
//! seed give the same mission bit for bit — and reads no wall clock: time is
//! the loop's `Tick`, and every random draw comes from a `ChaCha8Rng` seeded by
//! the caller. Modules:
//! - [`dynamics`]: the airframe's response to PCMD (the model `docs/sim.md` documents);
//! - [`camera`]: the Bebop 2 stream's pinhole camera with a virtual tilt (the viewpoint crate's);
//! - [`scene`]: TOML scenes (people, marker, search box, reference, noise), validated;
//! - [`sensors`]: the person detector model and the marker-based pose;
//! - [`telemetry`]: the Bebop's telemetry errors (bias, noise, yaw offset) on the 5 Hz samples;
//! - [`render`]: a recognisable 856×480 camera frame, rendered only on demand;
//! - [`drone`]: `SimDrone`, the `DroneLink` implementation;
//! - [`faults`]: fault schedules (packet loss, detection drop-outs, pose loss, gusts);
//! - [`link`]: the link between the drone and the loop (faults and delays);
//! - [`truth`]: the scene's noise-free detections and optimum, the fence and pose checks;
//! - [`mission`]: a simulated mission's config, the drone behind its link with the flight's
//!   truth kept (`SimFlight`, owned by the daemon's simulated backend), and its report;
//! - [`report`]: `summary.json` and the planners' comparison table;
//! - [`study`]: seeded random scenes and the search alone on a scene's objective (the benchmark).
//!
//! The pictures of a mission (`map.png`, …) are drawn by the binary (`src/cli/plots.rs`).

pub mod drone;
pub mod dynamics;
pub mod faults;
pub mod link;
pub mod mission;
pub mod render;
pub mod report;
pub mod scene;
pub mod sensors;
pub mod study;
pub mod telemetry;
pub mod truth;

#[cfg(test)]
mod brain_tests;

/// The camera model lives with the viewpoint model that predicts what a viewpoint sees.
pub use skyframe_viewpoint::camera;

pub use drone::{SimDrone, SimError};
pub use dynamics::{DroneState, Dynamics};
pub use link::SimLinkKind;
pub use mission::{MissionConfig, MissionReport, SimFlight, SimPose, tuning_for};
pub use scene::{Scene, SceneError};
