//! The slam-lite node: camera frames and telemetry in, the body's [`Pose`]
//! out.
//!
//! Contract: a tracking thread owns a `slam_lite::PoseTracker` (marker
//! anchoring, ORB visual odometry and the telemetry filter). The node thread
//! takes every telemetry sample and every frame from the bus without waiting
//! for it and hands them over in a one-frame slot: when a frame is still
//! waiting because the tracker is busy, the new frame replaces it (the newest
//! wins) and the drop is counted and logged; telemetry is never dropped (the
//! tracker applies it in time order at the first frame at or after it). Each
//! tracked frame gives one `Pose` with that frame's `t_ns`, the filter's
//! covariance and its tracking state (`Tracking`, `Degraded`, or `Lost` —
//! before the first fix and when nothing good came for `lost_after_ms`; the
//! loop must not fly on a Lost pose). A frame the tracker cannot use (wrong
//! size for the camera model) is counted, logged and answered `Lost`; a
//! telemetry sample it refuses (non-finite) is logged and skipped.

use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;

use skyframe_msgs::{DamagedMacroblocks, NodeStatus, Pose, TelemetryMsg, TrackingState, topics};
use skyframe_perception::Frame;
use skyframe_slam_lite::{CameraModel, MarkerConfig, PoseTracker, PoseTrackerConfig};

use super::{BesideLoop, NodeCounters, NodeRunError, NodeThread, SlamSection};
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

/// What the node thread hands to the tracking thread.
#[derive(Default)]
struct Slot {
    /// Capture time, damaged macroblocks, the frame.
    frame: Option<(u64, DamagedMacroblocks, Frame)>,
    telemetry: Vec<TelemetryMsg>,
    dropped_frames: u64,
    stop: bool,
}

type Shared = Arc<(Mutex<Slot>, Condvar)>;

fn lock(shared: &Shared) -> MutexGuard<'_, Slot> {
    // Only plain assignments happen under the lock, so a slot whose holder
    // panicked is still consistent.
    shared
        .0
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// One tracked frame: its pose, or why it could not be tracked.
struct Tracked {
    t_ns: u64,
    pose: Result<Pose, skyframe_slam_lite::SlamError>,
}

/// Without a tracked frame for this long, a telemetry sample gets a
/// dead-reckoned pose of its own: frames come every 66–200 ms when the video
/// is well, and the controller holds on a pose older than its
/// `pose_timeout_ms` (500 ms by default), which lost or late video would
/// otherwise cause while telemetry still tells where the drone goes.
pub const PREDICTION_AFTER_MS: u64 = 150;

/// The tracking thread: waits for a frame or telemetry, applies the
/// telemetry, tracks the frame (or, when frames are late, publishes the
/// dead-reckoned pose at the newest telemetry), sends the pose.
fn track_frames(mut tracker: PoseTracker, shared: &Shared, results: &Sender<Tracked>) {
    // What the last tracked frame rested on, so each change is logged once.
    let mut last_basis = None;
    let mut last_output_ns: Option<u64> = None;
    let (mut marker_rejections, mut vo_rejections) = (0u64, 0u64);
    loop {
        let (frame, telemetry) = {
            let mut slot = lock(shared);
            loop {
                if slot.stop {
                    let c = tracker.counts();
                    tracing::info!(
                        "slam: closing: {} frames tracked ({} searched for markers, {} not used: \
                         the camera tilted then); marker \
                         detections: {} used as a pose, {} as a landmark ({} of them in damaged \
                         macroblocks), {} gated out, {} against the telemetry's attitude, {} in \
                         damaged macroblocks and unused, {} too far, \
                         oblique or badly reprojected; {} VO poses refused on their motion against \
                         the telemetry's; {} frames dropped for newer ones",
                        c.frames,
                        c.searched_frames,
                        c.frames_tilting,
                        c.used_pose,
                        c.used_landmark,
                        c.used_damaged,
                        c.rejected_gate,
                        c.rejected_attitude,
                        c.ignored_damaged,
                        c.ignored_geometry,
                        c.vo_rejected_motion,
                        slot.dropped_frames,
                    );
                    return;
                }
                if slot.frame.is_some() || !slot.telemetry.is_empty() {
                    break (slot.frame.take(), std::mem::take(&mut slot.telemetry));
                }
                slot = shared.1.wait(slot).unwrap_or_else(|p| p.into_inner());
            }
        };
        for sample in &telemetry {
            if let Err(error) = tracker.push_telemetry(sample) {
                tracing::warn!(t_ns = sample.t_ns, %error, "slam: telemetry skipped");
            }
        }
        let frame_t_ns = frame.as_ref().map(|(t_ns, _, _)| *t_ns);
        let tracked = match frame {
            Some((t_ns, damaged_mbs, frame)) => {
                tracker.track_damaged(t_ns, frame.mat(), &damaged_mbs)
            }
            None => {
                let newest_ns = telemetry.iter().map(|sample| sample.t_ns).max();
                // Before the first tracked frame there is nothing to predict.
                match newest_ns.filter(|&t| {
                    last_output_ns.is_some_and(|last| {
                        t > last.saturating_add(PREDICTION_AFTER_MS * 1_000_000)
                    })
                }) {
                    Some(t_ns) => Ok(tracker.predict_pose(t_ns)),
                    None => continue,
                }
            }
        };
        let t_ns = match &tracked {
            Ok(tracked) => tracked.t_ns,
            Err(_) => frame_t_ns.unwrap_or(0),
        };
        let pose = tracked.map(|tracked| {
            // The first rejection and then every 50th, so the log stays readable.
            for (rejected, count, what) in [
                (tracked.marker_rejected, &mut marker_rejections, "marker fix"),
                (tracked.vo_rejected, &mut vo_rejections, "VO pose"),
            ] {
                if rejected {
                    *count += 1;
                    if *count == 1 || count.is_multiple_of(50) {
                        tracing::info!(
                            t_ns = tracked.t_ns,
                            rejections = *count,
                            "slam: {what} disagrees with the filter: not used"
                        );
                    }
                }
            }
            let [x, y, z] = tracked.translation_m();
            let sigma_m = tracked.covariance_diag[..3]
                .iter()
                .fold(0.0_f64, |a, &v| a.max(v))
                .sqrt();
            // Every frame's pose, for diagnosing a flight (RUST_LOG=...slam=debug).
            tracing::debug!(
                t_ns = tracked.t_ns,
                state = ?tracked.state,
                source = ?tracked.source,
                vo_inliers = tracked.vo_inliers,
                vo_rejected = tracked.vo_rejected,
                marker_rejected = tracked.marker_rejected,
                "slam: pose ({x:.3}, {y:.3}, {z:.3}) m, sigma {sigma_m:.3} m"
            );
            let basis = (tracked.state, tracked.source);
            if last_basis != Some(basis) {
                tracing::info!(
                    t_ns = tracked.t_ns,
                    state = ?tracked.state,
                    source = ?tracked.source,
                    vo_inliers = tracked.vo_inliers,
                    "slam: pose now {:?} from {:?} at ({x:.2}, {y:.2}, {z:.2}) m, sigma {sigma_m:.2} m",
                    tracked.state,
                    tracked.source,
                );
                last_basis = Some(basis);
            }
            tracked.to_msg()
        });
        last_output_ns = Some(last_output_ns.map_or(t_ns, |last| last.max(t_ns)));
        if results.send(Tracked { t_ns, pose }).is_err() {
            return; // The node is gone.
        }
    }
}

/// Slam-lite on one instance's bus.
pub struct SlamNode {
    bus: Bus,
    frames: FrameSubscriber,
    telemetry: Queue<TelemetryMsg>,
    pose: TopicPublisher<Pose>,
    shared: Shared,
    results: Receiver<Tracked>,
    thread: Option<JoinHandle<()>>,
}

impl SlamNode {
    /// Joins `instance`'s bus (on this thread) and starts the tracking
    /// thread (the tracker's OpenCV objects are built and stay on it);
    /// returns the node and its status publisher.
    pub fn new(
        instance: &str,
        tracker: PoseTrackerConfig,
        markers: Vec<MarkerConfig>,
        camera: CameraModel,
    ) -> Result<(Self, TopicPublisher<NodeStatus>), NodeRunError> {
        let bus = Bus::new(instance, "slam")?;
        let frames = bus.frame_subscriber()?;
        let telemetry = bus.queue(topics::TELEMETRY)?;
        let pose = bus.publisher(topics::POSE)?;
        let status = bus.publisher(topics::SLAM_STATUS)?;
        let shared: Shared = Arc::new((Mutex::new(Slot::default()), Condvar::new()));
        let (results_tx, results) = mpsc::channel();
        let (ready_tx, ready_rx) = mpsc::sync_channel(1);
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("slam-tracker".into())
            .spawn(
                move || match PoseTracker::with_markers(tracker, camera, markers) {
                    Ok(tracker) => {
                        // The receiver waits for this one message.
                        let _ = ready_tx.send(Ok(()));
                        track_frames(tracker, &thread_shared, &results_tx);
                    }
                    Err(error) => {
                        let _ = ready_tx.send(Err(error));
                    }
                },
            )
            .map_err(|source| NodeRunError::Spawn {
                node: "slam",
                source,
            })?;
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(error)) => {
                let _ = thread.join();
                return Err(error.into());
            }
            Err(mpsc::RecvError) => {
                let _ = thread.join();
                return Err(NodeRunError::Panicked { node: "slam" });
            }
        }
        let node = Self {
            bus,
            frames,
            telemetry,
            pose,
            shared,
            results,
            thread: Some(thread),
        };
        Ok((node, status))
    }

    /// The node on its own thread.
    pub fn spawn(
        instance: &str,
        tracker: PoseTrackerConfig,
        markers: Vec<MarkerConfig>,
        camera: CameraModel,
    ) -> Result<NodeThread, NodeRunError> {
        let instance = instance.to_string();
        NodeThread::spawn("slam", move || {
            Self::new(&instance, tracker, markers, camera)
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
            section.markers.clone(),
            section.camera_model()?,
        )
    }
}

impl Drop for SlamNode {
    fn drop(&mut self) {
        lock(&self.shared).stop = true;
        self.shared.1.notify_one();
        if let Some(thread) = self.thread.take() {
            // A tracking thread that panicked has nothing left to clean up.
            let _ = thread.join();
        }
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
        let telemetry = self.telemetry.drain()?;
        let mut busy = !telemetry.is_empty();
        let frame = match self.frames.take_newest()? {
            None => None,
            Some((header, bgr)) => {
                busy = true;
                counters.received(header.t_ns);
                match Frame::from_bgr(header.width_px, header.height_px, &bgr) {
                    Ok(frame) => Some((header.t_ns, header.damaged_mbs, frame)),
                    Err(error) => {
                        counters.frame_error();
                        tracing::warn!(t_ns = header.t_ns, %error, "slam: unusable frame");
                        self.pose.publish(lost_pose(header.t_ns))?;
                        counters.published();
                        None
                    }
                }
            }
        };
        if busy {
            let mut slot = lock(&self.shared);
            slot.telemetry.extend(telemetry);
            if let Some(frame) = frame
                && let Some((dropped_t_ns, _, _)) = slot.frame.replace(frame)
            {
                slot.dropped_frames += 1;
                let dropped = slot.dropped_frames;
                // The first drop and then every 100th, so the log stays readable.
                if dropped == 1 || dropped.is_multiple_of(100) {
                    tracing::warn!(
                        dropped_frames = dropped,
                        dropped_t_ns,
                        "slam is behind: dropped a stale frame, the newest wins"
                    );
                }
            }
            counters.set_dropped(slot.dropped_frames);
            drop(slot);
            self.shared.1.notify_one();
        }
        for tracked in self.results.try_iter() {
            busy = true;
            let message = tracked.pose.unwrap_or_else(|error| {
                counters.frame_error();
                tracing::warn!(t_ns = tracked.t_ns, %error, "slam: frame not tracked");
                lost_pose(tracked.t_ns)
            });
            self.pose.publish(message)?;
            counters.published();
        }
        Ok(busy)
    }
}
