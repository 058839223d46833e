//! The 30 Hz loop scheduler.
//!
//! Contract, each tick `k` (never skipped, so a late tick is the same tick):
//! 1. wait for the absolute deadline `k / 30 s` on the [`Clock`];
//! 2. step the backend node (the drone's link: the Bebop driver or the
//!    simulated drone; in simulation it is the only thing replaced);
//! 3. read the newest sample of every input topic into a [`LoopInputs`]
//!    snapshot, run the [`LoopLogic`], publish its command and a
//!    [`LoopStatus`];
//! 4. hand the exact snapshot and outputs to the recorder thread;
//! 5. feed the systemd watchdog.
//!
//! A tick whose work ends after the next tick's deadline is a deadline miss:
//! counted, logged (tracing and the recording) and published in the status.
//! A stop request (SIGTERM, or [`StopHandle`]) is an input like any other:
//! the logic sees `stop_requested` and lands; the loop ends when the logic
//! says it is finished, or `stop_grace_ticks` after the request.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use skyframe_msgs::{DroneCommandMsg, LoopStatus, MissionPhase, Tick, topics};

use crate::bus::{Bus, BusError, Latest, TopicPublisher};
use crate::clock::Clock;
use crate::logic::{FlightOutcome, LoopLogic, LoopOutput};
use crate::node::{Node, NodeError};
use crate::notify::Systemd;
use crate::record::{FlightRecorder, RecordError};
use skyframe_msgs::LoopInputs;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Node(#[from] NodeError),
    #[error("loop logic failed at tick {tick}: {source}")]
    Logic {
        tick: u64,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error(transparent)]
    Record(#[from] RecordError),
}

/// Asks a running loop to stop (land first), from any thread.
#[derive(Debug, Clone, Default)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    pub fn request_stop(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    pub fn is_requested(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// How the loop runs.
#[derive(Debug, Clone, PartialEq)]
pub struct RunOptions {
    /// Stop after this many ticks (`None`: until the logic finishes).
    pub max_ticks: Option<u64>,
    /// Ticks the logic gets to land after a stop request.
    pub stop_grace_ticks: u64,
    /// Check SIGTERM/SIGINT through iceoryx2 each tick.
    pub watch_signals: bool,
    /// Keep ticking after the logic finished, up to `max_ticks` (timing
    /// measurements).
    pub run_past_finish: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            max_ticks: None,
            stop_grace_ticks: 30 * Tick::RATE_HZ,
            watch_signals: true,
            run_past_finish: false,
        }
    }
}

/// What a run did.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    pub ticks: u64,
    pub deadline_misses: u64,
    pub final_phase: MissionPhase,
    pub finished: bool,
    pub stop_requested: bool,
    /// The logic's [`LoopLogic::outcome`] at the end.
    pub outcome: Option<FlightOutcome>,
    /// Clock time at each tick's wake, ns since start (for jitter figures).
    pub wake_ns: Vec<u64>,
    /// Loop-logic compute time of each tick, ns.
    pub compute_ns: Vec<u64>,
    /// The photos the drone's media store gave (Bebop backend; empty on the
    /// simulator), with their metadata files written.
    pub photos: Vec<crate::photos::PhotoRecord>,
}

/// A tick observer: sees each tick's inputs and outputs after the logic ran
/// (tests and studies; it cannot change the flight).
pub type TickObserver<O> = Box<dyn FnMut(&LoopInputs, &O)>;

/// A finished run with the parts it ran: the logic (its mission state) and
/// the backend (on the simulator, the flight's truth).
pub struct Finished<L, B> {
    pub summary: RunSummary,
    pub logic: L,
    pub backend: B,
}

/// One loop: its clock, the backend node stepped before the logic, and the logic.
pub struct LoopRunner<L: LoopLogic, C: Clock, B: Node = Box<dyn Node>> {
    clock: C,
    bus: Bus,
    backend: B,
    logic: L,
    detections: Latest<skyframe_msgs::Detections>,
    pose: Latest<skyframe_msgs::Pose>,
    telemetry: Latest<skyframe_msgs::TelemetryMsg>,
    command: TopicPublisher<DroneCommandMsg>,
    status: TopicPublisher<LoopStatus>,
    recorder: Option<FlightRecorder<L::Outputs>>,
    systemd: Systemd,
    stop: StopHandle,
    observer: Option<TickObserver<L::Outputs>>,
}

impl<L, C, B> LoopRunner<L, C, B>
where
    L: LoopLogic,
    L::Outputs: Send + 'static,
    C: Clock,
    B: Node,
{
    /// Wires the loop onto `bus` (created on this thread).
    pub fn new(
        clock: C,
        bus: Bus,
        backend: B,
        logic: L,
        recorder: Option<FlightRecorder<L::Outputs>>,
        systemd: Systemd,
    ) -> Result<Self, RunError> {
        Ok(Self {
            detections: bus.subscriber(topics::DETECTIONS)?,
            pose: bus.subscriber(topics::POSE)?,
            telemetry: bus.subscriber(topics::TELEMETRY)?,
            command: bus.publisher(topics::COMMAND)?,
            status: bus.publisher(topics::LOOP_STATUS)?,
            clock,
            bus,
            backend,
            logic,
            recorder,
            systemd,
            stop: StopHandle::default(),
            observer: None,
        })
    }

    /// Calls `observer` after every tick's logic step.
    pub fn observe(mut self, observer: TickObserver<L::Outputs>) -> Self {
        self.observer = Some(observer);
        self
    }

    /// A handle that requests a landing and stop from another thread.
    pub fn stop_handle(&self) -> StopHandle {
        self.stop.clone()
    }

    /// Uses `stop` (made elsewhere) as this loop's stop handle.
    pub fn set_stop_handle(mut self, stop: StopHandle) -> Self {
        self.stop = stop;
        self
    }

    /// Runs to the end; stops the backend and finishes the recording
    /// whatever happened.
    pub fn run(self, options: &RunOptions) -> Result<RunSummary, RunError> {
        self.run_parts(options).map(|finished| finished.summary)
    }

    /// [`LoopRunner::run`], handing back the logic and the backend.
    pub fn run_parts(mut self, options: &RunOptions) -> Result<Finished<L, B>, RunError> {
        let result = self.run_ticks(options);
        if let Err(error) = self.backend.stop() {
            tracing::error!(%error, "backend stop failed");
        }
        self.systemd.stopping();
        let finish = self.recorder.take().map(FlightRecorder::finish);
        let summary = result?;
        if let Some(finish) = finish {
            finish?;
        }
        Ok(Finished {
            summary,
            logic: self.logic,
            backend: self.backend,
        })
    }

    fn run_ticks(&mut self, options: &RunOptions) -> Result<RunSummary, RunError> {
        self.backend.start()?;
        let real_time = self.clock.is_real_time();
        self.systemd.ready("link up, loop running");
        let mut summary = RunSummary {
            ticks: 0,
            deadline_misses: 0,
            final_phase: MissionPhase::Idle,
            finished: false,
            stop_requested: false,
            outcome: None,
            wake_ns: Vec::new(),
            compute_ns: Vec::new(),
            photos: Vec::new(),
        };
        let mut stop_tick: Option<u64> = None;
        let mut last_phase = None;
        for index in 0.. {
            if options.max_ticks.is_some_and(|max| index >= max) {
                break;
            }
            let tick = Tick::at_index(index);
            let wake = self.clock.wait_for(tick);
            summary.wake_ns.push(tick.t_ns + wake.late_ns);

            let signalled = options.watch_signals && self.bus.termination_requested();
            if (signalled || self.stop.is_requested()) && stop_tick.is_none() {
                tracing::warn!(tick = index, "stop requested: landing");
                stop_tick = Some(index);
            }

            self.backend.step(tick)?;

            let inputs = LoopInputs {
                tick,
                detections: self.detections.newest()?,
                pose: self.pose.newest()?,
                telemetry: self.telemetry.newest()?,
                stop_requested: stop_tick.is_some(),
            };
            let compute_start_ns = self.clock.now_ns();
            let outputs = self.logic.step(&inputs).map_err(|source| RunError::Logic {
                tick: index,
                source: Box::new(source),
            })?;
            let compute_ns = self.clock.now_ns().saturating_sub(compute_start_ns);
            summary.compute_ns.push(compute_ns);
            for command in outputs.commands() {
                self.command.publish(*command)?;
            }
            if let Some(observer) = &mut self.observer {
                observer(&inputs, &outputs);
            }
            for event in self.logic.events() {
                tracing::info!(tick = index, "{event}");
                if let Some(recorder) = &mut self.recorder {
                    recorder.log(tick.t_ns, skyframe_recorder::view::LogLevel::Info, &event)?;
                }
            }
            let phase = outputs.phase();
            let finished = outputs.finished();
            if last_phase != Some(phase) {
                tracing::info!(tick = index, ?phase, "phase");
                if let Some(recorder) = &mut self.recorder {
                    recorder.log(
                        tick.t_ns,
                        skyframe_recorder::view::LogLevel::Info,
                        &format!("phase {phase:?}"),
                    )?;
                }
                last_phase = Some(phase);
            }
            if let Some(recorder) = &mut self.recorder {
                let view = self.logic.view(&inputs, &outputs);
                recorder.tick(inputs, outputs, view)?;
            }

            // The tick's work must end before the next deadline.
            let end_ns = self.clock.now_ns();
            let next_deadline_ns = Tick::at_index(index + 1).t_ns;
            if real_time && end_ns > next_deadline_ns {
                summary.deadline_misses += 1;
                let late_ms = (end_ns - next_deadline_ns) as f64 * 1e-6;
                tracing::warn!(
                    tick = index,
                    late_ms,
                    misses = summary.deadline_misses,
                    "deadline missed"
                );
                if let Some(recorder) = &mut self.recorder {
                    recorder.log(
                        tick.t_ns,
                        skyframe_recorder::view::LogLevel::Warning,
                        &format!("tick {index} missed its deadline by {late_ms:.3} ms"),
                    )?;
                }
            }
            self.status.publish(LoopStatus {
                t_ns: tick.t_ns,
                tick_index: index,
                deadline_misses: summary.deadline_misses,
                wake_late_ns: wake.late_ns,
                compute_ns,
                phase: phase as u8,
                _reserved: [0; 7],
            })?;
            self.systemd.tick(end_ns);

            summary.ticks = index + 1;
            summary.final_phase = phase;
            summary.stop_requested = stop_tick.is_some();
            if finished {
                summary.finished = true;
                if !(options.run_past_finish && options.max_ticks.is_some()) {
                    break;
                }
            }
            if stop_tick.is_some_and(|at| index >= at + options.stop_grace_ticks) {
                tracing::error!(
                    tick = index,
                    "not landed within the stop grace period; exiting"
                );
                break;
            }
        }
        summary.outcome = self.logic.outcome();
        Ok(summary)
    }
}
