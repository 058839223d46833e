//! The simulated drone as the loop's backend node.
//!
//! Contract: [`SimBackend`] is the simulator behind the bus — the only part
//! of a flight the simulator replaces (the loop runner, the mission logic
//! and the recorder are the daemon's). Each tick it hands the commands the
//! loop published on the previous tick to its [`SimFlight`] (the link's
//! faults and delays, the world's advance to the tick, the flight's truth
//! kept), then publishes the telemetry, pose and detections that arrived
//! and (every `frame_every_ticks`) a rendered camera frame. In lockstep the
//! frames are rendered inside the tick; in real time beside the loop
//! ([`SimBackend::render_beside_the_loop`]). After the run, its
//! [`SimBackend::flight`] makes the flight's `MissionReport`.

use skyframe_control::Aabb;
use std::collections::VecDeque;

use skyframe_msgs::link::{CameraFrame, DroneLink};
use skyframe_msgs::{Detections, DroneCommandMsg, Pose, TelemetryMsg, Tick, topics};
use skyframe_perception::Frame;
use skyframe_sim::link::LinkError;
use skyframe_sim::{MissionConfig, Scene, SimFlight};
use skyframe_slam_lite::PoseTracker;

use crate::bus::{Bus, BusError, FramePublisher, TopicPublisher};
use crate::node::{Node, NodeError};
use crate::nodes::{SlamSection, lost_pose};

/// The simulated drone behind the bus.
pub struct SimBackend {
    /// The drone behind its link, with the flight's truth.
    flight: SimFlight,
    /// Kept alive for the ports below.
    _bus: Bus,
    commands: crate::bus::Queue<DroneCommandMsg>,
    telemetry: TopicPublisher<TelemetryMsg>,
    pose: TopicPublisher<Pose>,
    detections: TopicPublisher<Detections>,
    frames: Option<(FramePublisher, u64)>,
    /// Renders the frames beside the loop, in real time (see
    /// [`SimBackend::render_beside_the_loop`]).
    renderer: Option<Renderer>,
    /// Publish the modelled detections / pose; off for the topic a
    /// perception / slam-lite node fills from the rendered frames.
    modelled_detections: bool,
    modelled_pose: bool,
    /// slam-lite on the rendered frames, inside the tick (`SimPose::Slam`).
    slam: Option<LockstepSlam>,
}

/// slam-lite run inside the tick on the frames the simulator renders for
/// it: the loop's pose in lockstep as a real flight gets it from the video.
struct LockstepSlam {
    tracker: PoseTracker,
    /// Each tracked pose reaches the loop this many ticks after its frame.
    delay_ticks: u64,
    in_flight: VecDeque<(u64, Pose)>,
}

/// slam-lite tracks a frame every this many ticks (10 Hz: the Bebop's video
/// reaches the tracker at 5–13 frames a second on the emulator, docs/bebop.md).
pub const SLAM_FRAME_EVERY_TICKS: u64 = 3;

impl SimBackend {
    /// The drone of `scene` flown as `config` says, on `instance`'s bus;
    /// renders a frame every `config.frame_every_ticks` ticks (0: never);
    /// `fence` is the controller's geofence the true path is watched against.
    pub fn new(
        instance: &str,
        scene: Scene,
        config: &MissionConfig,
        fence: Aabb,
    ) -> Result<Self, SimBackendError> {
        let frame_every_ticks = config.frame_every_ticks;
        let flight = SimFlight::new(scene, config, fence)?;
        let bus = Bus::new(instance, "sim")?;
        let frames = if frame_every_ticks > 0 {
            Some((bus.frame_publisher()?, frame_every_ticks))
        } else {
            None
        };
        Ok(Self {
            flight,
            commands: bus.queue(topics::COMMAND)?,
            telemetry: bus.publisher(topics::TELEMETRY)?,
            pose: bus.publisher(topics::POSE)?,
            detections: bus.publisher(topics::DETECTIONS)?,
            frames,
            renderer: None,
            _bus: bus,
            modelled_detections: true,
            modelled_pose: true,
            slam: None,
        })
    }

    /// Renders the camera frames on a thread of their own instead of inside
    /// the tick, as the emulator's video thread does (a rendered frame took
    /// the 30 Hz loop past its deadline: 77 misses in 600 ticks on two
    /// cores at `frame_every_ticks = 3`). Each frame is the picture the tick
    /// would have rendered, with its time; a frame not yet rendered when the
    /// next comes is dropped for it (newest wins). For real time only: in
    /// lockstep the frames stay in the tick, so the recording gets each.
    pub fn render_beside_the_loop(mut self, instance: &str) -> Result<Self, SimBackendError> {
        if self.frames.is_some() {
            self.flight.drone_mut().set_deferred_rendering(true);
            self.renderer = Some(Renderer::start(instance)?);
        }
        Ok(self)
    }

    /// Leaves the detections and/or the pose topic to the perception and
    /// slam-lite nodes. The models still run, so the drone's random streams
    /// stay those of the lockstep mission.
    pub fn replaced_by_nodes(mut self, detections: bool, pose: bool) -> Self {
        self.modelled_detections = !detections;
        self.modelled_pose = !pose;
        self
    }

    /// The loop's pose from slam-lite on the rendered frames (a frame every
    /// [`SLAM_FRAME_EVERY_TICKS`]), tracked inside the tick with `section`'s
    /// marker map and tracker settings, each pose handed over `delay_ticks`
    /// after its frame; the modelled pose is no longer published. Lockstep
    /// only: in real time the slam node does this beside the loop.
    pub fn with_slam_pose(
        mut self,
        section: &SlamSection,
        delay_ticks: u64,
    ) -> Result<Self, SimBackendError> {
        let camera = section
            .camera_model()
            .map_err(|error| SimBackendError::Slam(error.to_string()))?;
        let tracker = PoseTracker::with_markers(section.tracker, camera, section.markers.clone())
            .map_err(|error| SimBackendError::Slam(error.to_string()))?;
        self.modelled_pose = false;
        self.slam = Some(LockstepSlam {
            tracker,
            delay_ticks,
            in_flight: VecDeque::new(),
        });
        Ok(self)
    }

    /// The drone behind its link, with the flight's truth (its report).
    pub fn flight(&self) -> &SimFlight {
        &self.flight
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimBackendError {
    #[error(transparent)]
    Sim(#[from] skyframe_sim::SimError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error("cannot start the render thread: {0}")]
    RenderThread(std::io::Error),
    #[error("the render thread failed: {0}")]
    Render(String),
    #[error("slam-lite on the rendered frames: {0}")]
    Slam(String),
}

impl SimBackend {
    fn step_inner(&mut self, tick: Tick) -> Result<(), SimBackendError> {
        let published_frame = self
            .frames
            .as_ref()
            .is_some_and(|(_, every)| tick.index.is_multiple_of(*every));
        let slam_frame = self.slam.is_some() && tick.index.is_multiple_of(SLAM_FRAME_EVERY_TICKS);
        if self.frames.is_some() || self.slam.is_some() {
            self.flight
                .drone_mut()
                .set_frame_output(published_frame || slam_frame);
        }
        // The loop's commands of the previous tick, through the link.
        let commands = self.commands.drain()?;
        let (inputs, arrivals) = self.flight.tick(tick, commands)?;
        if let Some(renderer) = &self.renderer
            && let Some(job) = self.flight.drone_mut().take_deferred_frame()
        {
            renderer.hand(job)?;
        }
        if let Some(telemetry) = arrivals.telemetry {
            self.telemetry.publish(telemetry)?;
        }
        if let Some(slam) = &mut self.slam {
            for pose in slam.step(
                tick,
                arrivals.telemetry.as_ref(),
                inputs.frame.as_ref().filter(|_| slam_frame),
            )? {
                self.flight.sample_pose(&pose);
                self.pose.publish(pose)?;
            }
        }
        if let Some((pose, _)) = arrivals.pose
            && self.modelled_pose
        {
            self.pose.publish(pose)?;
        }
        if let Some(detections) = arrivals.detections
            && self.modelled_detections
        {
            self.detections.publish(detections)?;
        }
        if let (Some(frame), Some((publisher, _)), true) =
            (inputs.frame, &self.frames, published_frame)
        {
            publisher.publish_frame(&frame)?;
        }
        Ok(())
    }
}

impl LockstepSlam {
    /// Tick `tick`: the telemetry that arrived, then the frame (when one was
    /// rendered for slam-lite) tracked; returns the poses due now. A frame
    /// the tracker cannot use is answered `Lost`, as the slam node does.
    fn step(
        &mut self,
        tick: Tick,
        telemetry: Option<&TelemetryMsg>,
        frame: Option<&CameraFrame>,
    ) -> Result<Vec<Pose>, SimBackendError> {
        if let Some(sample) = telemetry
            && let Err(error) = self.tracker.push_telemetry(sample)
        {
            tracing::warn!(t_ns = sample.t_ns, %error, "slam: telemetry skipped");
        }
        if let Some(frame) = frame {
            let image = Frame::from_camera_frame(frame)
                .map_err(|error| SimBackendError::Slam(error.to_string()))?;
            let pose = match self
                .tracker
                .track_damaged(frame.t_ns, image.mat(), &frame.damaged_mbs)
            {
                Ok(tracked) => tracked.to_msg(),
                Err(error) => {
                    tracing::warn!(t_ns = frame.t_ns, %error, "slam: frame not tracked");
                    lost_pose(frame.t_ns)
                }
            };
            self.in_flight
                .push_back((tick.index + self.delay_ticks, pose));
        }
        let mut due = Vec::new();
        while let Some(&(at, pose)) = self.in_flight.front()
            && at <= tick.index
        {
            due.push(pose);
            self.in_flight.pop_front();
        }
        Ok(due)
    }
}

impl Node for SimBackend {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn step(&mut self, tick: Tick) -> Result<(), NodeError> {
        self.step_inner(tick)
            .map_err(|error| NodeError::new("sim", "step", error))
    }

    fn stop(&mut self) -> Result<(), NodeError> {
        match self.renderer.take() {
            Some(renderer) => renderer
                .stop()
                .map_err(|error| NodeError::new("sim", "stop the renderer", error)),
            None => Ok(()),
        }
    }
}

/// The newest frame waiting to be rendered, and whether to stop.
#[derive(Default)]
struct RenderSlot {
    job: Option<skyframe_msgs::link::DeferredFrame>,
    stop: bool,
    /// Frames dropped for a newer one before they were rendered.
    dropped: u64,
    /// The thread ended with this error (it stops taking frames).
    failed: Option<String>,
}

/// The render thread of [`SimBackend::render_beside_the_loop`]: it owns its
/// own bus port and frame publisher, renders the newest frame handed to it
/// and publishes it.
struct Renderer {
    slot: std::sync::Arc<(std::sync::Mutex<RenderSlot>, std::sync::Condvar)>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Renderer {
    fn start(instance: &str) -> Result<Self, SimBackendError> {
        let slot = std::sync::Arc::new((
            std::sync::Mutex::new(RenderSlot::default()),
            std::sync::Condvar::new(),
        ));
        let shared = std::sync::Arc::clone(&slot);
        let instance = instance.to_string();
        // iceoryx2 ports stay on the thread that made them.
        let (started_tx, started_rx) = std::sync::mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("sim-render".into())
            .spawn(move || {
                let ports = Bus::new(&instance, "sim-render")
                    .and_then(|bus| bus.frame_publisher().map(|publisher| (bus, publisher)));
                let (_bus, publisher) = match ports {
                    Ok(ports) => {
                        let _ = started_tx.send(Ok(()));
                        ports
                    }
                    Err(error) => {
                        let _ = started_tx.send(Err(error));
                        return;
                    }
                };
                let (lock, ready) = &*shared;
                loop {
                    let job = {
                        let mut slot = lock.lock().unwrap_or_else(|p| p.into_inner());
                        while slot.job.is_none() && !slot.stop {
                            slot = ready.wait(slot).unwrap_or_else(|p| p.into_inner());
                        }
                        if slot.stop {
                            return;
                        }
                        slot.job.take()
                    };
                    let Some(job) = job else { continue };
                    if let Err(error) = publisher.publish_frame(&job()) {
                        let mut slot = lock.lock().unwrap_or_else(|p| p.into_inner());
                        slot.failed = Some(error.to_string());
                        return;
                    }
                }
            })
            .map_err(SimBackendError::RenderThread)?;
        match started_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(error)) => return Err(error.into()),
            Err(_) => return Err(SimBackendError::Render("the render thread ended".into())),
        }
        Ok(Self {
            slot,
            thread: Some(thread),
        })
    }

    /// Hands the tick's frame over, dropping one still waiting.
    fn hand(&self, job: skyframe_msgs::link::DeferredFrame) -> Result<(), SimBackendError> {
        let (lock, ready) = &*self.slot;
        let mut slot = lock.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(error) = &slot.failed {
            return Err(SimBackendError::Render(error.clone()));
        }
        if slot.job.replace(job).is_some() {
            slot.dropped += 1;
        }
        ready.notify_one();
        Ok(())
    }

    fn stop(mut self) -> Result<(), SimBackendError> {
        let (lock, ready) = &*self.slot;
        {
            let mut slot = lock.lock().unwrap_or_else(|p| p.into_inner());
            slot.stop = true;
            ready.notify_one();
        }
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            return Err(SimBackendError::Render("the render thread panicked".into()));
        }
        let slot = lock.lock().unwrap_or_else(|p| p.into_inner());
        tracing::info!(
            dropped = slot.dropped,
            "sim renderer stopped (frames dropped for newer ones)"
        );
        match &slot.failed {
            Some(error) => Err(SimBackendError::Render(error.clone())),
            None => Ok(()),
        }
    }
}
