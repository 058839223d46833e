//! The recorder thread: the loop hands it each tick's exact snapshot and
//! outputs; it writes them, and what people look at, to the MCAP file.
//!
//! Contract: the loop never waits for the disk unless `QUEUE_TICKS` ticks are
//! already queued (then it blocks: a loop snapshot is never dropped, and
//! memory stays bounded). Camera frames are taken from the bus by the recorder
//! thread itself as they arrive (it looks every poll interval, 2 ms, between
//! ticks), the newest one each time, and dropped rather than queued. The
//! nodes' status topics are not queued either: each tick the thread takes the newest
//! `NodeStatus` of perception and of slam-lite and writes it, at the tick's
//! time, when it differs from the last one written for that node (the
//! counters only grow, so a status skipped in between loses nothing): at most
//! one message per node per tick, none while nothing changes. They are not
//! part of the loop's snapshot (the loop does not read them), so replay
//! ignores them.
//!
//! The same thread feeds the live view ([`RecordSettings::live`]): each view
//! message is encoded once and both written to the file and offered to the
//! live queue, which never blocks (newest wins, `skyframe_recorder::live`).
//! With a live view and no file, the thread runs the same way and only the
//! file is missing.

use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::thread::JoinHandle;

use serde::Serialize;
use skyframe_msgs::{NodeStatus, topics};
use skyframe_recorder::live::LiveFeed;
use skyframe_recorder::view::{Frames, LogLevel, Overlay, Rigid, SearchScene};
use skyframe_recorder::{
    EncodeError, NodeKind, Recorder, RecorderOptions, ViewMessage, WriteError,
};

use crate::bus::{Bus, BusError, FrameSubscriber, Latest};
use crate::logic::TickView;
use crate::nodes::POLL_INTERVAL;
use skyframe_msgs::LoopInputs;

/// Ticks queued for the recorder thread before the loop waits for it.
const QUEUE_TICKS: usize = 256;

/// `body_from_camera` of the forward camera: optical z forward = body x,
/// optical x right = −body y, optical y down = −body z.
pub const BODY_FROM_CAMERA: Rigid = Rigid {
    translation_m: [0.09, 0.0, 0.0],
    rotation_xyzw: [-0.5, 0.5, -0.5, 0.5],
};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("recording failed: {0}")]
    Write(#[from] WriteError),
    #[error("recording failed: {0}")]
    Bus(#[from] BusError),
    #[error("recording failed: {0}")]
    Encode(#[from] EncodeError),
    #[error("the recorder thread stopped unexpectedly")]
    ThreadGone,
}

enum Item<O> {
    Tick {
        inputs: Box<LoopInputs>,
        outputs: O,
        view: TickView,
    },
    Log {
        t_ns: u64,
        level: LogLevel,
        text: String,
    },
}

/// What the recorder thread records besides the loop channels.
#[derive(Debug, Clone)]
pub struct RecordSettings {
    /// Record the camera frames published on this instance's bus, and the
    /// status of the nodes beside the loop (which need frames to run).
    pub frames_instance: Option<String>,
    /// Offer the view messages to this live view too.
    pub live: Option<LiveFeed>,
}

/// A handle to the recorder thread.
pub struct FlightRecorder<O> {
    sender: Option<SyncSender<Item<O>>>,
    thread: Option<JoinHandle<Result<(), RecordError>>>,
}

impl<O: Serialize + Send + 'static> FlightRecorder<O> {
    /// Creates the file (errors come back at once) and starts the thread.
    pub fn start(
        path: &Path,
        options: &RecorderOptions,
        resolved_config_toml: &str,
        settings: RecordSettings,
    ) -> Result<Self, RecordError> {
        Self::start_with(Some(path), options, resolved_config_toml, settings)
    }

    /// As [`Self::start`], with the file optional (a live view alone).
    pub fn start_with(
        path: Option<&Path>,
        options: &RecorderOptions,
        resolved_config_toml: &str,
        settings: RecordSettings,
    ) -> Result<Self, RecordError> {
        let recorder = match path {
            Some(path) => Some(Recorder::create(path, options, resolved_config_toml)?),
            None => None,
        };
        let outlets = Outlets {
            recorder,
            live: settings.live.clone(),
            jpeg_quality: options.jpeg_quality,
        };
        let (sender, receiver) = sync_channel(QUEUE_TICKS);
        let thread = std::thread::Builder::new()
            .name("skyframe-recorder".into())
            .spawn(move || record_thread(outlets, receiver, settings))
            .map_err(|_| RecordError::ThreadGone)?;
        Ok(Self {
            sender: Some(sender),
            thread: Some(thread),
        })
    }

    fn send(&mut self, item: Item<O>) -> Result<(), RecordError> {
        let sent = self.sender.as_ref().map(|sender| sender.send(item).is_ok());
        if sent == Some(true) {
            return Ok(());
        }
        // The thread ended early: its error says why.
        Err(self.join().err().unwrap_or(RecordError::ThreadGone))
    }

    /// Queues one tick.
    pub fn tick(
        &mut self,
        inputs: LoopInputs,
        outputs: O,
        view: TickView,
    ) -> Result<(), RecordError> {
        self.send(Item::Tick {
            inputs: Box::new(inputs),
            outputs,
            view,
        })
    }

    /// Queues a log line.
    pub fn log(&mut self, t_ns: u64, level: LogLevel, text: &str) -> Result<(), RecordError> {
        self.send(Item::Log {
            t_ns,
            level,
            text: text.to_string(),
        })
    }

    fn join(&mut self) -> Result<(), RecordError> {
        self.sender = None;
        match self.thread.take() {
            Some(thread) => thread.join().map_err(|_| RecordError::ThreadGone)?,
            None => Ok(()),
        }
    }

    /// Writes what is queued, then the summary and footer.
    pub fn finish(mut self) -> Result<(), RecordError> {
        self.join()
    }
}

impl<O> Drop for FlightRecorder<O> {
    fn drop(&mut self) {
        // Closing the queue lets the thread finish the file.
        self.sender = None;
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Where the recorder thread's messages go: the file, the live view, or both.
struct Outlets {
    recorder: Option<Recorder>,
    live: Option<LiveFeed>,
    jpeg_quality: u8,
}

impl Outlets {
    /// Writes and offers one view message, encoded once.
    fn view(&mut self, message: Result<ViewMessage, EncodeError>) -> Result<(), RecordError> {
        let message = message?;
        if let Some(recorder) = &mut self.recorder {
            recorder.write_view(&message)?;
        }
        if let Some(live) = &self.live {
            live.offer(message);
        }
        Ok(())
    }

    fn finish(self) -> Result<(), RecordError> {
        match self.recorder {
            Some(recorder) => Ok(recorder.finish()?),
            None => Ok(()),
        }
    }
}

fn record_thread<O: Serialize>(
    mut outlets: Outlets,
    receiver: Receiver<Item<O>>,
    settings: RecordSettings,
) -> Result<(), RecordError> {
    // The thread's own bus node lives as long as its subscriber.
    let bus = match &settings.frames_instance {
        Some(instance) => Some(Bus::new(instance, "recorder")?),
        None => None,
    };
    let mut frames = match &bus {
        Some(bus) => Some(bus.frame_subscriber()?),
        None => None,
    };
    let mut statuses = match &bus {
        Some(bus) => vec![
            NodeStatusFeed::new(bus, NodeKind::Perception, topics::PERCEPTION_STATUS)?,
            NodeStatusFeed::new(bus, NodeKind::Slam, topics::SLAM_STATUS)?,
        ],
        None => Vec::new(),
    };
    let mut last_pose_ns = None;
    let mut last_detections_ns = None;
    loop {
        // With frames to record, the thread also wakes every poll interval to take a new
        // one as it arrives (the live view's latency), not only when the next tick comes.
        let item = if frames.is_some() {
            match receiver.recv_timeout(POLL_INTERVAL) {
                Ok(item) => Some(item),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => break,
            }
        } else {
            match receiver.recv() {
                Ok(item) => Some(item),
                Err(_) => break,
            }
        };
        if let Some(frames) = &mut frames {
            take_frame(frames, &mut outlets)?;
        }
        let Some(item) = item else { continue };
        match item {
            Item::Log { t_ns, level, text } => {
                outlets.view(ViewMessage::log(t_ns, level, "loop", &text))?;
            }
            Item::Tick {
                inputs,
                outputs,
                view,
            } => {
                let t_ns = inputs.tick.t_ns;
                if let Some(recorder) = &mut outlets.recorder {
                    recorder.write_loop_tick(t_ns, &*inputs, &outputs)?;
                }
                if let Some(pose) = inputs.pose.filter(|pose| last_pose_ns != Some(pose.t_ns)) {
                    last_pose_ns = Some(pose.t_ns);
                    outlets.view(ViewMessage::transforms(&Frames {
                        t_ns: pose.t_ns,
                        world_from_body: Rigid {
                            translation_m: pose.world_from_body_translation_m,
                            rotation_xyzw: pose.world_from_body_rotation_xyzw,
                        },
                        body_from_camera: BODY_FROM_CAMERA,
                    }))?;
                }
                if let Some(detections) = inputs
                    .detections
                    .filter(|d| last_detections_ns != Some(d.t_ns))
                {
                    last_detections_ns = Some(detections.t_ns);
                    outlets.view(ViewMessage::annotations(&Overlay {
                        t_ns: detections.t_ns,
                        boxes: detections.boxes(),
                        subjects: &view.subjects,
                        reference: &view.reference,
                        score_dc: view.score_dc,
                        label: &view.label,
                    }))?;
                }
                if let Some(scene) = &view.scene {
                    outlets.view(ViewMessage::scene(&SearchScene {
                        t_ns,
                        box_min_m: scene.box_min_m,
                        box_max_m: scene.box_max_m,
                        map: &scene.map,
                        observations: &scene.observations,
                        target_m: scene.target_m,
                    }))?;
                }
                if let Some(recorder) = &mut outlets.recorder {
                    for feed in &mut statuses {
                        feed.record_change(recorder, t_ns)?;
                    }
                }
            }
        }
    }
    outlets.finish()
}

/// Writes and offers the newest camera frame on the bus, if one arrived since the last call
/// (older ones are dropped, never queued).
fn take_frame(frames: &mut FrameSubscriber, outlets: &mut Outlets) -> Result<(), RecordError> {
    let Some((header, bgr)) = frames.take_newest()? else {
        return Ok(());
    };
    let taken_ns = outlets.live.as_ref().and_then(LiveFeed::now_ns);
    let message = ViewMessage::camera_frame(
        header.t_ns,
        header.width_px,
        header.height_px,
        &bgr,
        outlets.jpeg_quality,
    )?;
    if let Some(recorder) = &mut outlets.recorder {
        recorder.write_view(&message)?;
    }
    if let Some(live) = &outlets.live {
        live.offer_taken(message, taken_ns);
    }
    Ok(())
}

/// One node's status topic and the last status written for it.
struct NodeStatusFeed {
    node: NodeKind,
    subscriber: Latest<NodeStatus>,
    written: Option<NodeStatus>,
}

impl NodeStatusFeed {
    fn new(bus: &Bus, node: NodeKind, topic: &str) -> Result<Self, BusError> {
        Ok(Self {
            node,
            subscriber: bus.subscriber(topic)?,
            written: None,
        })
    }

    /// Writes the newest status at `t_ns` if it changed since the last one.
    fn record_change(&mut self, recorder: &mut Recorder, t_ns: u64) -> Result<(), RecordError> {
        if let Some(status) = self.subscriber.newest()?
            && self.written != Some(status)
        {
            recorder.write_node_status(self.node, t_ns, &status)?;
            self.written = Some(status);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use skyframe_msgs::Tick;
    use skyframe_recorder::{RecordingReader, channels};

    use super::*;

    fn status(frames_received: u64) -> NodeStatus {
        NodeStatus {
            t_ns: frames_received * 100_000_000,
            frames_received,
            results_published: frames_received / 2,
            frames_dropped: frames_received / 3,
            frame_errors: 0,
        }
    }

    #[test]
    fn the_newest_status_is_written_once_per_change() {
        let instance = format!("test-record-status-{}", std::process::id());
        let bus = Bus::new(&instance, "test").expect("bus");
        let publisher = bus
            .publisher::<NodeStatus>(topics::PERCEPTION_STATUS)
            .expect("publisher");
        let mut feed = NodeStatusFeed::new(&bus, NodeKind::Perception, topics::PERCEPTION_STATUS)
            .expect("feed");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("status.mcap");
        let mut recorder =
            Recorder::create(&path, &RecorderOptions::default(), "").expect("create");

        // Per tick: the statuses published before it.
        let published: [&[u64]; 6] = [&[], &[1, 2], &[], &[2], &[3], &[4, 5, 6]];
        for (index, frames) in published.iter().enumerate() {
            for &frames_received in *frames {
                publisher.publish(status(frames_received)).expect("publish");
            }
            let t_ns = Tick::at_index(index as u64).t_ns;
            feed.record_change(&mut recorder, t_ns).expect("record");
        }
        recorder.finish().expect("finish");

        let mut recorded = Vec::new();
        for message in RecordingReader::open(&path).expect("open") {
            let message = message.expect("message");
            if &*message.channel.topic == channels::PERCEPTION_STATUS {
                let value: NodeStatus = serde_json::from_slice(&message.data).expect("json");
                recorded.push((message.log_time_ns, value));
            }
        }
        // Tick 1 writes the newer of two, ticks 2 and 3 see nothing new (3
        // republishes the same status), tick 5 the newest of three.
        let expected = vec![
            (Tick::at_index(1).t_ns, status(2)),
            (Tick::at_index(4).t_ns, status(3)),
            (Tick::at_index(5).t_ns, status(6)),
        ];
        assert_eq!(recorded, expected);
    }
}
