//! skyframe-slam-lite: the drone's world pose for the paper's §III — an
//! ArUco marker anchoring the world frame and the metric scale, ORB visual
//! odometry between marker sightings, and an EKF with the Bebop 2 telemetry.
//!
//! Contract: [`PoseTracker::track`] takes one camera frame (8-bit BGR or
//! gray, the [`CameraModel`]'s size) and its capture time, and returns the
//! body's `world_from_body` with a covariance diagonal and a
//! [`TrackingState`] ([`TrackedPose::to_msg`] gives the `skyframe_msgs::Pose`);
//! [`PoseTracker::push_telemetry`] queues telemetry. [`MarkerLocator`] alone
//! gives `world_from_camera` from the marker, [`VisualOdometry`] the VO
//! pose, [`fusion::FusionFilter`] the filter. Frames: world = origin at the
//! marker on the floor, z up; camera = OpenCV's (x right, y down, z
//! forward); body = x forward, y left, z up. The crate reads no clock and
//! owns no RNG (only [`synthetic`] takes the caller's seeded RNG): the same
//! inputs give bit-identical outputs. docs/slam-lite.md has the details and
//! the measured accuracy.

pub mod ba;
mod camera;
mod error;
pub mod fusion;
mod marker;
pub mod sheet;
pub mod synthetic;
mod tracker;
pub mod vo;

pub use camera::CameraModel;
pub use error::SlamError;
pub use marker::{ArucoDictionary, MarkerConfig, MarkerFix, MarkerLocator, read_image};
/// Re-exported so callers build poses with the same nalgebra version.
pub use nalgebra;
pub use skyframe_msgs::TrackingState;
pub use tracker::{
    MAX_QUEUED_TELEMETRY, PoseSource, PoseTracker, PoseTrackerConfig, TrackedPose, TrackerCounts,
};
pub use vo::{DetectedFrame, VisualOdometry, VoConfig, VoOutput, VoQuality};
