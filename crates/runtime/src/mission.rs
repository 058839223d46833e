//! The photo mission as a loop logic, and the simulated drone as a node.
//!
//! Contract: [`MissionLogic`] is a thin adapter: the mission itself is
//! `skyframe_mission::step::MissionStep`, the same per-tick state machine the
//! lockstep `skyframe sim` drives, built from the same `MissionSpec`, on the
//! same [`LoopInputs`] snapshot; this module only adds the recording's [`TickView`]
//! ([`MissionView`], shared with `skyframe sim --out`). [`SimBackend`] is the
//! `SimDrone` behind the bus: each tick it applies the commands the loop
//! published on the previous tick, advances the world to the tick and
//! publishes telemetry, pose, detections and (every `frame_every_ticks`) a
//! rendered camera frame — the order `sim::mission::run_mission` follows, so
//! both give the same loop outputs for the same scene and seed.

use skyframe_control::failsafe::Trigger;
use skyframe_control::{FlightState, Reason};
use skyframe_mission::MissionSpec;
use skyframe_mission::step::{MissionStep, StepError};
use skyframe_msgs::link::DroneLink;
use skyframe_msgs::{
    CameraFrameHeader, Detections, DroneCommandMsg, MissionPhase, Pose, TelemetryMsg, Tick, topics,
};
use skyframe_recorder::view;
use skyframe_sim::link::{LinkError, SimLink};
use skyframe_sim::{MissionConfig, Scene, SimDrone};

pub use skyframe_mission::step::MissionOutputs;

use crate::bus::{Bus, BusError, FramePublisher, TopicPublisher};
use crate::logic::{FlightOutcome, LoopLogic, LoopOutput, PhotoFacts, SceneView, TickView};
use crate::node::{Node, NodeError};
use skyframe_msgs::LoopInputs;

impl LoopOutput for MissionOutputs {
    fn commands(&self) -> &[DroneCommandMsg] {
        &self.commands
    }

    fn phase(&self) -> MissionPhase {
        self.mission_phase()
    }

    fn finished(&self) -> bool {
        self.finished
    }
}

fn gaussians(mixture: &skyframe_composition::Gmm2) -> Vec<view::Gaussian2> {
    mixture
        .components()
        .iter()
        .map(|c| view::Gaussian2 {
            mean_px: c.mean_px,
            cov_px2: [c.cov_px2[0][0], c.cov_px2[0][1], c.cov_px2[1][1]],
            weight: c.weight,
        })
        .collect()
}

/// What a mission tick looks like to a person (the recording's overlays and
/// search scene).
#[derive(Debug, Default)]
pub struct MissionView {
    /// Observations when the search scene was last sent.
    sent_observations: Option<u32>,
}

impl MissionView {
    /// The view of `step` after the tick that gave `outputs`. The search scene
    /// is sent on the first tick and when an observation was added, not every
    /// tick: it is a thousand cubes.
    pub fn view(&mut self, step: &MissionStep, tick: Tick, outputs: &MissionOutputs) -> TickView {
        let reference = step
            .scorer()
            .reference_pixels()
            .map(|gmm| gaussians(&gmm))
            .unwrap_or_default();
        let changed = self.sent_observations != Some(outputs.observations);
        let scene = (changed || tick.index == 0).then(|| scene_view(step, outputs));
        self.sent_observations = Some(outputs.observations);
        TickView {
            subjects: step.last_mixture().map(gaussians).unwrap_or_default(),
            reference,
            score_dc: outputs.frame_dc,
            label: format!("{:?}", outputs.mission_phase()),
            scene,
        }
    }
}

fn scene_view(step: &MissionStep, outputs: &MissionOutputs) -> SceneView {
    let search_box = step.spec().search.search_box;
    let mut map_cells = Vec::new();
    if let Some(map) = step.planner().map() {
        let dims = map.dims;
        let size_m: [f64; 3] = std::array::from_fn(|k| {
            (search_box.max_m[k] - search_box.min_m[k]) / (dims[k].max(2) - 1) as f64
        });
        map_cells = map
            .nodes()
            .into_iter()
            .zip(&map.values)
            .map(|(center_m, &value)| view::MapCell {
                center_m,
                size_m,
                value,
            })
            .collect();
    }
    SceneView {
        box_min_m: search_box.min_m,
        box_max_m: search_box.max_m,
        map: map_cells,
        observations: step
            .observations()
            .iter()
            .map(|o| view::Observation {
                position_m: o.position_m,
                dc: o.dc,
            })
            .collect(),
        target_m: outputs.setpoint_m,
    }
}

/// The mission as a loop logic.
pub struct MissionLogic {
    step: MissionStep,
    view: MissionView,
    /// How many of the mission's state changes [`LoopLogic::events`] told.
    state_changes_told: usize,
    /// The newest tick's time and pose input, to say why a pose was not usable.
    last_tick_t_ns: u64,
    last_pose: Option<skyframe_msgs::Pose>,
    /// Whether the log last said the mission is re-anchoring.
    reanchoring_told: bool,
}

impl MissionLogic {
    /// The mission of `spec`.
    pub fn new(spec: MissionSpec) -> Result<Self, StepError> {
        Ok(Self {
            step: MissionStep::new(spec)?,
            view: MissionView::default(),
            state_changes_told: 0,
            last_tick_t_ns: 0,
            last_pose: None,
            reanchoring_told: false,
        })
    }

    /// The mission state machine (its planner, outcome, status).
    pub fn mission(&self) -> &MissionStep {
        &self.step
    }
}

impl LoopLogic for MissionLogic {
    type Outputs = MissionOutputs;
    type Error = StepError;

    fn step(&mut self, inputs: &LoopInputs) -> Result<MissionOutputs, StepError> {
        self.last_tick_t_ns = inputs.tick.t_ns;
        self.last_pose = inputs.pose;
        self.step.step(inputs)
    }

    fn view(&mut self, inputs: &LoopInputs, outputs: &MissionOutputs) -> TickView {
        self.view.view(&self.step, inputs.tick, outputs)
    }

    fn outcome(&self) -> Option<FlightOutcome> {
        Some(flight_outcome(
            &self.step,
            self.last_tick_t_ns as f64 * 1e-9,
        ))
    }

    fn events(&mut self) -> Vec<String> {
        let changes = self.step.state_changes();
        let new = changes.get(self.state_changes_told..).unwrap_or_default();
        self.state_changes_told = changes.len();
        // What the pose was when the state changed: a pose hold says whether
        // it was stale, lost or too uncertain.
        let pose = match &self.last_pose {
            None => "no pose yet".to_string(),
            Some(pose) => {
                let sigma_m = pose.covariance_diag[..3]
                    .iter()
                    .fold(0.0_f64, |a, &v| a.max(v))
                    .sqrt();
                format!(
                    "pose {:?}, {} ms old, sigma {sigma_m:.2} m",
                    pose.tracking(),
                    self.last_tick_t_ns.saturating_sub(pose.t_ns) / 1_000_000
                )
            }
        };
        let mut events: Vec<String> = new
            .iter()
            .map(|change| {
                format!(
                    "flight state {:?} ({:?}) at {:.2} s; {pose}",
                    change.state, change.reason, change.t_s
                )
            })
            .collect();
        let reanchoring = self.step.reanchoring();
        if reanchoring != self.reanchoring_told {
            self.reanchoring_told = reanchoring;
            events.push(if reanchoring {
                format!("search paused: flying back to the marker to re-anchor the pose; {pose}")
            } else {
                format!("search resumed: pose re-anchored; {pose}")
            });
        }
        events
    }
}

/// How the mission in `step` ended, as of `now_s`: the photo (when and
/// where) or why there was none, and how the drone came down.
pub fn flight_outcome(step: &MissionStep, now_s: f64) -> FlightOutcome {
    if let Some(check) = step.preflight_failed() {
        return FlightOutcome {
            photo_taken: false,
            line: format!("take-off refused, the drone stayed on the ground: {check}"),
            photo: None,
        };
    }
    let changes = step.state_changes();
    let landing = changes.iter().find(|c| c.state == FlightState::Land);
    let landed = changes
        .iter()
        .find(|c| c.state == FlightState::Idle && c.reason == Reason::Landed);
    let down = match (landing, landed) {
        (Some(land), Some(idle)) => match land.reason {
            Reason::Home => format!("landed at home at {:.1} s", idle.t_s),
            // Not a failsafe: the mission itself ended the flight (the status says why).
            Reason::Trigger(Trigger::MissionAbort) => format!(
                "the mission gave up at {:.1} s and landed where it was, down at {:.1} s",
                land.t_s, idle.t_s
            ),
            Reason::Trigger(why) => format!(
                "landed by the failsafe ({why}, at {:.1} s), down at {:.1} s",
                land.t_s, idle.t_s
            ),
            other => format!("landed ({other:?}) at {:.1} s", idle.t_s),
        },
        (Some(land), None) => format!(
            "landing since {:.1} s ({:?}) when the run stopped at {now_s:.1} s",
            land.t_s, land.reason
        ),
        (None, _) if changes.iter().any(|c| c.reason == Reason::Airborne) => format!(
            "still in the air ({:?}) when the run stopped at {now_s:.1} s",
            step.controller().state()
        ),
        (None, _) => format!("the run stopped at {now_s:.1} s before take-off"),
    };
    let photo = changes.iter().find(|c| c.reason == Reason::PhotoTaken);
    match (photo, step.photo_detections()) {
        (Some(shot), Some(_)) => {
            let at = step
                .outcome()
                .map(|o| {
                    let [x, y, z] = o.best_position_m;
                    format!(" at ({x:.2}, {y:.2}, {z:.2}) m")
                })
                .unwrap_or_default();
            let search = step.outcome();
            FlightOutcome {
                photo_taken: true,
                line: format!("photo taken at {:.1} s{at}; {down}", shot.t_s),
                photo: Some(PhotoFacts {
                    mission_time_s: shot.t_s,
                    viewpoint_m: search.map(|o| o.best_position_m),
                    dc: search.map(|o| o.best_dc).filter(|dc| dc.is_finite()),
                    reference: step.spec().reference.name().to_string(),
                }),
            }
        }
        _ => FlightOutcome {
            photo_taken: false,
            line: match step.status() {
                "ok" => format!("no photo; {down}"),
                status => format!("no photo ({status}); {down}"),
            },
            photo: None,
        },
    }
}

/// The simulated drone behind the bus.
pub struct SimBackend {
    drone: SimDrone,
    /// The same link the lockstep driver flies (its faults and delays).
    link: SimLink,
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
}

impl SimBackend {
    /// The drone of `scene` with `seed`, on `instance`'s bus; renders a frame
    /// every `frame_every_ticks` ticks (0: never).
    pub fn new(
        instance: &str,
        scene: Scene,
        config: &MissionConfig,
        frame_every_ticks: u64,
    ) -> Result<Self, SimBackendError> {
        let link = SimLink::new(
            config.faults.schedule(config.seed),
            config.link_timing,
            scene.noise.pose_sigma(),
            config.render_photo,
        );
        let drone = SimDrone::new(scene, config.dynamics, config.seed)?;
        let bus = Bus::new(instance, "sim")?;
        let frames = if frame_every_ticks > 0 {
            Some((bus.frame_publisher()?, frame_every_ticks))
        } else {
            None
        };
        Ok(Self {
            drone,
            link,
            commands: bus.queue(topics::COMMAND)?,
            telemetry: bus.publisher(topics::TELEMETRY)?,
            pose: bus.publisher(topics::POSE)?,
            detections: bus.publisher(topics::DETECTIONS)?,
            frames,
            renderer: None,
            _bus: bus,
            modelled_detections: true,
            modelled_pose: true,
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
            self.drone.set_deferred_rendering(true);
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
}

impl SimBackend {
    fn step_inner(&mut self, tick: Tick) -> Result<(), SimBackendError> {
        if let Some((_, every)) = &self.frames {
            self.drone
                .set_frame_output(tick.index.is_multiple_of(*every));
        }
        // The loop's commands of the previous tick, through the link.
        let commands = self.commands.drain()?;
        let (inputs, arrivals) = self.link.tick(&mut self.drone, tick, commands)?;
        if let Some(renderer) = &self.renderer
            && let Some(job) = self.drone.take_deferred_frame()
        {
            renderer.hand(job)?;
        }
        if let Some(telemetry) = arrivals.telemetry {
            self.telemetry.publish(telemetry)?;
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
        if let (Some(frame), Some((publisher, _))) = (inputs.frame, &self.frames) {
            publisher.publish(
                CameraFrameHeader {
                    t_ns: frame.t_ns,
                    width_px: frame.width_px,
                    height_px: frame.height_px,
                    damaged_mbs: frame.damaged_mbs,
                },
                &frame.bgr,
            )?;
        }
        Ok(())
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
                    let frame = job();
                    let header = CameraFrameHeader {
                        t_ns: frame.t_ns,
                        width_px: frame.width_px,
                        height_px: frame.height_px,
                        damaged_mbs: frame.damaged_mbs,
                    };
                    if let Err(error) = publisher.publish(header, &frame.bgr) {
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
