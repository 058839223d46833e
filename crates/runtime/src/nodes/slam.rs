//! The slam-lite node: camera frames and telemetry in, the body's [`Pose`]
//! out.
//!
//! Contract: every telemetry sample on the bus is handed to a
//! `slam_lite::PoseTracker` (marker anchoring, ORB visual odometry and the
//! telemetry filter), which applies it in time order at the first frame at or
//! after it; every frame the node takes gives one `Pose` with that frame's
//! `t_ns`, the filter's covariance and its tracking state (`Tracking`,
//! `Degraded`, or `Lost` — before the first fix and when nothing good came
//! for `lost_after_ms`; the loop must not fly on a Lost pose). A frame the
//! tracker cannot use (wrong size for the camera model) is counted, logged
//! and answered `Lost`, as is a telemetry sample it refuses (non-finite)
//! logged and skipped. The node works on the newest frame: a frame that
//! arrives while one is processed overwrites any older waiting one in the
//! one-frame subscriber buffer (iceoryx2 safe overflow), so it never falls
//! behind.

use skyframe_msgs::{Pose, TelemetryMsg, TrackingState, topics};
use skyframe_perception::Frame;
use skyframe_slam_lite::{CameraModel, MarkerConfig, PoseTracker, PoseTrackerConfig};

use super::{
    BesideLoop, NodeCounters, NodeRunError, NodeStatus, NodeThread, SLAM_STATUS_TOPIC, SlamSection,
};
use crate::bus::{Bus, FrameSubscriber, Queue, TopicPublisher};

/// The answer for a frame that could not be tracked at all.
pub fn lost_pose(t_ns: u64) -> Pose {
    Pose {
        t_ns,
        world_from_body_rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
        tracking_state: TrackingState::Lost as u8,
        ..Pose::default()
    }
}

/// Slam-lite on one instance's bus.
pub struct SlamNode {
    bus: Bus,
    frames: FrameSubscriber,
    telemetry: Queue<TelemetryMsg>,
    pose: TopicPublisher<Pose>,
    tracker: PoseTracker,
}

impl SlamNode {
    /// Joins `instance`'s bus (on this thread: the tracker's OpenCV objects
    /// stay on it too); returns the node and its status publisher.
    pub fn new(
        instance: &str,
        tracker: PoseTrackerConfig,
        marker: MarkerConfig,
        camera: CameraModel,
    ) -> Result<(Self, TopicPublisher<NodeStatus>), NodeRunError> {
        let tracker = PoseTracker::new(tracker, camera, marker)?;
        let bus = Bus::new(instance, "slam")?;
        let node = Self {
            frames: bus.frame_subscriber()?,
            telemetry: bus.queue(topics::TELEMETRY)?,
            pose: bus.publisher(topics::POSE)?,
            tracker,
            bus,
        };
        let status = node.bus.publisher(SLAM_STATUS_TOPIC)?;
        Ok((node, status))
    }

    /// The node on its own thread.
    pub fn spawn(
        instance: &str,
        tracker: PoseTrackerConfig,
        marker: MarkerConfig,
        camera: CameraModel,
    ) -> Result<NodeThread, NodeRunError> {
        let instance = instance.to_string();
        NodeThread::spawn("slam", move || {
            Self::new(&instance, tracker, marker, camera)
        })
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
        Self::spawn(
            instance,
            section.tracker,
            section.marker.clone(),
            section.camera_model()?,
        )
    }

    fn track(
        &mut self,
        t_ns: u64,
        frame: Result<Frame, NodeRunError>,
    ) -> Result<Pose, NodeRunError> {
        Ok(self.tracker.track(t_ns, frame?.mat())?.to_msg())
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
        let mut busy = false;
        for sample in self.telemetry.drain()? {
            busy = true;
            if let Err(error) = self.tracker.push_telemetry(&sample) {
                tracing::warn!(t_ns = sample.t_ns, %error, "slam: telemetry skipped");
            }
        }
        let Some((header, bgr)) = self.frames.take_newest()? else {
            return Ok(busy);
        };
        counters.received(header.t_ns);
        let frame = Frame::from_bgr(header.width_px, header.height_px, &bgr).map_err(Into::into);
        let message = self.track(header.t_ns, frame).unwrap_or_else(|error| {
            counters.frame_error();
            tracing::warn!(t_ns = header.t_ns, %error, "slam: unusable frame");
            lost_pose(header.t_ns)
        });
        self.pose.publish(message)?;
        counters.published();
        Ok(true)
    }
}
