//! skyframe-slam-lite: the marker-anchored camera pose of the paper's §III.
//!
//! Contract: given a grayscale or BGR frame and a [`CameraModel`], a
//! [`MarkerLocator`] finds the ArUco marker of the configured dictionary and id
//! and returns `world_from_camera` (and `world_from_body` through the
//! camera-to-body extrinsics) from the marker's known world pose, or `None`
//! when the marker is not in view. Frames: world = origin at the marker on the
//! floor, z up; camera = OpenCV's (x right, y down, z forward); body = x
//! forward, y left, z up. The crate reads no clock; the only randomness is
//! the caller's seeded RNG in [`synthetic`]. ORB visual odometry and the
//! telemetry fusion filter of issue 7 are not implemented (docs/slam-lite.md).

mod camera;
mod error;
pub mod fusion;
mod marker;
pub mod synthetic;
mod tracker;
pub mod vo;

pub use camera::CameraModel;
pub use error::SlamError;
pub use marker::{ArucoDictionary, MarkerConfig, MarkerFix, MarkerLocator, read_image};
/// Re-exported so callers build poses with the same nalgebra version.
pub use nalgebra;
pub use skyframe_msgs::TrackingState;
pub use tracker::{MAX_QUEUED_TELEMETRY, PoseSource, PoseTracker, PoseTrackerConfig, TrackedPose};
pub use vo::{DetectedFrame, VisualOdometry, VoConfig, VoOutput, VoQuality};
