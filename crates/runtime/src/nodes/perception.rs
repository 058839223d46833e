//! The perception node: camera frames in, [`Detections`] out.
//!
//! Contract: each new frame on the camera topic goes to a
//! [`DetectionWorker`] (its detector thread) without waiting; when the
//! detector is still busy and a frame is already waiting, the newer frame
//! replaces it (the newest wins; the worker logs the drop and the node
//! counts it). Each finished frame is published as one `Detections` with that
//! frame's own `t_ns` and size (no people: `count = 0`), at most
//! [`MAX_DETECTIONS`] boxes, the surest first. Confidences are the
//! detector's own scale (docs/perception.md).

use skyframe_msgs::{
    CameraFrameHeader, DetectionBox, Detections, MAX_DETECTIONS, NodeStatus, topics,
};
use skyframe_perception::{
    DetectionWorker, Detector, Frame, IouTracker, Submitted, Track, TrackerConfig,
};

use super::{BesideLoop, NodeCounters, NodeRunError, NodeThread, PerceptionSection};
use crate::bus::{Bus, FrameSubscriber, TopicPublisher};

/// The `Detections` message of one frame's tracks.
pub fn detections_message(header: &CameraFrameHeader, tracks: &[Track]) -> Detections {
    let mut message = Detections {
        t_ns: header.t_ns,
        image_width_px: header.width_px,
        image_height_px: header.height_px,
        ..Detections::default()
    };
    for (slot, track) in message.boxes.iter_mut().zip(tracks) {
        let d = &track.detection;
        *slot = DetectionBox {
            u0_px: d.u0_px as f32,
            v0_px: d.v0_px as f32,
            u1_px: d.u1_px as f32,
            v1_px: d.v1_px as f32,
            confidence: d.confidence as f32,
            // Ids count up from 1; 4 billion people is beyond any flight.
            track_id: u32::try_from(track.id).unwrap_or(u32::MAX),
        };
    }
    // At most MAX_DETECTIONS (32), so the cast is lossless.
    message.count = tracks.len().min(MAX_DETECTIONS) as u32;
    message
}

/// Perception on one instance's bus.
pub struct PerceptionNode {
    bus: Bus,
    frames: FrameSubscriber,
    detections: TopicPublisher<Detections>,
    worker: DetectionWorker,
    /// Headers of frames handed to the worker and not yet answered, oldest
    /// first (at most two: one being detected, one waiting).
    in_flight: Vec<CameraFrameHeader>,
}

impl PerceptionNode {
    /// Joins `instance`'s bus (on this thread) and starts the detector
    /// thread; returns the node and its status publisher.
    pub fn new(
        instance: &str,
        detector: Box<dyn Detector>,
        tracker: Option<IouTracker>,
    ) -> Result<(Self, TopicPublisher<NodeStatus>), NodeRunError> {
        let bus = Bus::new(instance, "perception")?;
        let node = Self {
            frames: bus.frame_subscriber()?,
            detections: bus.publisher(topics::DETECTIONS)?,
            worker: DetectionWorker::spawn(detector, tracker)?,
            in_flight: Vec::new(),
            bus,
        };
        let status = node.bus.publisher(topics::PERCEPTION_STATUS)?;
        Ok((node, status))
    }

    /// The node on its own thread, with `detector` (built by the caller).
    pub fn spawn(
        instance: &str,
        detector: Box<dyn Detector>,
        tracker: Option<IouTracker>,
    ) -> Result<NodeThread, NodeRunError> {
        let instance = instance.to_string();
        NodeThread::spawn("perception", move || {
            Self::new(&instance, detector, tracker)
        })
    }

    /// The detector and tracker `[perception]` asks for (model files are
    /// loaded here).
    pub fn from_config(
        section: &PerceptionSection,
    ) -> Result<(Box<dyn Detector>, Option<IouTracker>), NodeRunError> {
        let detector = section.detector.build()?;
        let tracker = if section.track {
            Some(IouTracker::new(TrackerConfig::default())?)
        } else {
            None
        };
        Ok((detector, tracker))
    }

    /// The node `[perception]` describes, on its own thread.
    pub fn spawn_from_config(
        instance: &str,
        section: &PerceptionSection,
    ) -> Result<NodeThread, NodeRunError> {
        if !section.enabled {
            return Err(NodeRunError::NotEnabled { node: "perception" });
        }
        let (detector, tracker) = Self::from_config(section)?;
        Self::spawn(instance, detector, tracker)
    }
}

impl BesideLoop for PerceptionNode {
    fn name(&self) -> &'static str {
        "perception"
    }

    fn bus(&self) -> &Bus {
        &self.bus
    }

    fn poll(&mut self, counters: &NodeCounters) -> Result<bool, NodeRunError> {
        let mut busy = false;
        if let Some((header, bgr)) = self.frames.take_newest()? {
            busy = true;
            counters.received(header.t_ns);
            match Frame::from_bgr(header.width_px, header.height_px, &bgr) {
                Ok(frame) => {
                    if let Submitted::ReplacedStale { dropped_t_ns } =
                        self.worker.submit(header.t_ns, frame)
                    {
                        self.in_flight.retain(|h| h.t_ns != dropped_t_ns);
                    }
                    self.in_flight.push(header);
                    counters.set_dropped(self.worker.dropped_frames());
                }
                Err(error) => {
                    counters.frame_error();
                    tracing::warn!(t_ns = header.t_ns, %error, "perception: unusable frame");
                }
            }
        }
        for finished in self.worker.try_results() {
            busy = true;
            let Some(at) = self.in_flight.iter().position(|h| h.t_ns == finished.t_ns) else {
                continue; // Not a frame this node submitted.
            };
            let header = self.in_flight.remove(at);
            match finished.result {
                Ok(tracks) => {
                    self.detections
                        .publish(detections_message(&header, &tracks))?;
                    counters.published();
                }
                Err(error) => {
                    counters.frame_error();
                    tracing::warn!(t_ns = header.t_ns, %error, "perception: detection failed");
                }
            }
        }
        Ok(busy)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyframe_perception::Detection;

    fn track(id: u64, u0_px: f64) -> Track {
        Track {
            id,
            detection: Detection {
                u0_px,
                v0_px: 2.0,
                u1_px: u0_px + 10.0,
                v1_px: 30.5,
                confidence: 1.25,
            },
            age_frames: 0,
        }
    }

    #[test]
    fn a_message_keeps_the_frame_time_size_and_the_surest_32_boxes() {
        let header = CameraFrameHeader {
            t_ns: 123,
            width_px: 856,
            height_px: 480,
            damaged_mbs: Default::default(),
        };
        let tracks: Vec<Track> = (0..40).map(|k| track(k + 1, k as f64)).collect();
        let message = detections_message(&header, &tracks);
        assert_eq!(
            (
                message.t_ns,
                message.image_width_px,
                message.image_height_px
            ),
            (123, 856, 480)
        );
        assert_eq!(message.boxes().len(), MAX_DETECTIONS);
        let last = message.boxes()[31];
        assert_eq!(
            (
                last.u0_px,
                last.v0_px,
                last.u1_px,
                last.v1_px,
                last.confidence,
                last.track_id
            ),
            (31.0, 2.0, 41.0, 30.5, 1.25, 32)
        );
        assert_eq!(detections_message(&header, &[]).count, 0);
    }
}
