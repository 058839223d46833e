//! The slam-lite node: camera frames in, the body's [`Pose`] out.
//!
//! Contract: every frame the node takes gives one `Pose` with that frame's
//! `t_ns`: `Tracking` with `world_from_body` from the ArUco marker when the
//! configured marker is in view, else `Lost` (translation 0, identity
//! rotation, covariance 0: meaningless, and the loop must not fly on it). A
//! frame that cannot be processed (wrong size for the camera model) is
//! counted, logged and also answered `Lost`. The node works on the newest
//! frame: a frame that arrives while one is processed overwrites any older
//! waiting one in the one-frame subscriber buffer (iceoryx2 safe overflow),
//! so it never falls behind. Covariance of a marker pose, from the pixel
//! error e = max(corner RMS, 0.5 px) of a marker of side s at distance d with
//! focal length f: position σ = d²·e/(f·s) (the depth error, the largest, on
//! every axis), attitude σ = d·e/(f·s).

use skyframe_msgs::{CameraFrameHeader, Pose, TrackingState, topics};
use skyframe_perception::Frame;
use skyframe_slam_lite::{CameraModel, MarkerConfig, MarkerFix, MarkerLocator};

use super::{
    BesideLoop, NodeCounters, NodeRunError, NodeStatus, NodeThread, SLAM_STATUS_TOPIC, SlamSection,
};
use crate::bus::{Bus, FrameSubscriber, TopicPublisher};

/// Corner errors below this are not believed (the pose error measured on
/// synthetic views in docs/slam-lite.md corresponds to about half a pixel).
const MIN_PIXEL_ERROR_PX: f64 = 0.5;

/// The `Pose` of a frame: from the marker fix, or `Lost` without one.
pub fn marker_pose_message(
    t_ns: u64,
    fix: Option<&MarkerFix>,
    camera: &CameraModel,
    marker_size_m: f64,
) -> Pose {
    let Some(fix) = fix else {
        return Pose {
            t_ns,
            world_from_body_rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
            tracking_state: TrackingState::Lost as u8,
            ..Pose::default()
        };
    };
    let t = fix.world_from_body.translation.vector;
    let q = fix.world_from_body.rotation.quaternion();
    let distance_m = fix.camera_from_marker.translation.vector.norm();
    let focal_px = 0.5 * (camera.fx_px + camera.fy_px);
    let error_px = fix.reprojection_rms_px.max(MIN_PIXEL_ERROR_PX);
    let attitude_sigma_rad = distance_m * error_px / (focal_px * marker_size_m);
    let position_sigma_m = distance_m * attitude_sigma_rad;
    let position_var = position_sigma_m * position_sigma_m;
    let attitude_var = attitude_sigma_rad * attitude_sigma_rad;
    Pose {
        t_ns,
        world_from_body_translation_m: [t.x, t.y, t.z],
        world_from_body_rotation_xyzw: [q.i, q.j, q.k, q.w],
        covariance_diag: [
            position_var,
            position_var,
            position_var,
            attitude_var,
            attitude_var,
            attitude_var,
        ],
        tracking_state: TrackingState::Tracking as u8,
        _reserved: [0; 7],
    }
}

/// Slam-lite on one instance's bus.
pub struct SlamNode {
    bus: Bus,
    frames: FrameSubscriber,
    pose: TopicPublisher<Pose>,
    locator: MarkerLocator,
}

impl SlamNode {
    /// Joins `instance`'s bus (on this thread: the marker detector's OpenCV
    /// objects stay on it too); returns the node and its status publisher.
    pub fn new(
        instance: &str,
        marker: MarkerConfig,
        camera: CameraModel,
    ) -> Result<(Self, TopicPublisher<NodeStatus>), NodeRunError> {
        let locator = MarkerLocator::new(marker, camera)?;
        let bus = Bus::new(instance, "slam")?;
        let node = Self {
            frames: bus.frame_subscriber()?,
            pose: bus.publisher(topics::POSE)?,
            locator,
            bus,
        };
        let status = node.bus.publisher(SLAM_STATUS_TOPIC)?;
        Ok((node, status))
    }

    /// The node on its own thread.
    pub fn spawn(
        instance: &str,
        marker: MarkerConfig,
        camera: CameraModel,
    ) -> Result<NodeThread, NodeRunError> {
        let instance = instance.to_string();
        NodeThread::spawn("slam", move || Self::new(&instance, marker, camera))
    }

    /// The node `[slam]` describes, on its own thread (the camera file is
    /// read here).
    pub fn spawn_from_config(
        instance: &str,
        section: &SlamSection,
    ) -> Result<NodeThread, NodeRunError> {
        if !section.enabled {
            return Err(NodeRunError::NotEnabled { node: "slam" });
        }
        Self::spawn(instance, section.marker.clone(), section.camera_model()?)
    }

    fn locate(
        &self,
        header: &CameraFrameHeader,
        bgr: &[u8],
    ) -> Result<Option<MarkerFix>, NodeRunError> {
        let frame = Frame::from_bgr(header.width_px, header.height_px, bgr)?;
        Ok(self.locator.locate(frame.mat())?)
    }
}

impl BesideLoop for SlamNode {
    fn name(&self) -> &'static str {
        "slam"
    }

    fn bus(&self) -> &Bus {
        &self.bus
    }

    fn poll(&mut self, counters: &NodeCounters) -> Result<bool, NodeRunError> {
        let Some((header, bgr)) = self.frames.take_newest()? else {
            return Ok(false);
        };
        counters.received(header.t_ns);
        let fix = self.locate(&header, &bgr).unwrap_or_else(|error| {
            counters.frame_error();
            tracing::warn!(t_ns = header.t_ns, %error, "slam: unusable frame");
            None
        });
        let message = marker_pose_message(
            header.t_ns,
            fix.as_ref(),
            self.locator.camera(),
            self.locator.config().size_m,
        );
        self.pose.publish(message)?;
        counters.published();
        Ok(true)
    }
}
