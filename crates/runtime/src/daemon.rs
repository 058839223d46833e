//! `skyframe run` as a library call: a config in, a flown (and recorded)
//! mission out.
//!
//! Contract: builds the backend the config names (`sim`, or `bebop`: the
//! Bebop 2 driver, real time only), the mission logic,
//! the recorder thread and the loop on one bus instance, and runs them on the
//! real clock (the daemon) or the simulated one (lockstep, same outputs).
//! The perception and slam-lite nodes the config enables as threads start
//! first (at normal priority, before the loop thread may turn real-time) and
//! stop after the loop; the sim then leaves their topics to them.
//! The recorder thread runs when there is a file to write or a live view to
//! feed ([`FlyOptions::live`], started by the caller so its address is known
//! before take-off); on the real clock the live view measures its frame
//! latency on the loop's own clock.

use std::path::PathBuf;

use skyframe_msgs::Tick;

use crate::bebop_backend::{BebopBackend, BebopBackendError};
use crate::bus::{Bus, BusError};
use crate::clock::{Clock, RealClock, SimClock};
use crate::config::{ConfigErrors, DaemonConfig};
use crate::live::LiveHandle;
use crate::logic::FlightOutcome;
use crate::mission::{MissionLogic, MissionOutputs, SimBackend, SimBackendError};
use crate::node::Node;
use crate::nodes::{NodeRunError, start_threads};
use crate::notify::Systemd;
use crate::photos::{PhotoLog, PhotoRecord};
use crate::record::{FlightRecorder, RecordError, RecordSettings};
use crate::runner::{LoopRunner, RunError, RunOptions, RunSummary, StopHandle};
use skyframe_mission::step::StepError;

#[derive(Debug, thiserror::Error)]
pub enum FlyError {
    #[error(transparent)]
    Config(#[from] ConfigErrors),
    #[error(transparent)]
    Mission(#[from] StepError),
    #[error(transparent)]
    Backend(#[from] SimBackendError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Run(#[from] RunError),
    #[error(transparent)]
    Realtime(#[from] crate::realtime::RealtimeError),
    #[error(transparent)]
    Nodes(#[from] NodeRunError),
    #[error(
        "lockstep flies on the simulator's models only: the perception and slam nodes run beside the loop in real time (set [perception] and [slam] enabled = false, or drop --lockstep)"
    )]
    LockstepWithNodes,
    #[error(transparent)]
    Bebop(#[from] BebopBackendError),
    #[error("a real drone flies in real time only: drop --lockstep for [backend] kind = \"bebop\"")]
    LockstepWithDrone,
}

/// How to fly.
#[derive(Debug, Clone, Default)]
pub struct FlyOptions {
    pub record: Option<PathBuf>,
    /// Real time (the daemon) or lockstep.
    pub real_time: bool,
    /// Notify systemd (READY, WATCHDOG).
    pub systemd: bool,
    pub max_ticks: Option<u64>,
    /// Requests the landing and stop from outside, when set.
    pub stop: Option<StopHandle>,
    /// Keep ticking after the mission finished (for timing measurements).
    pub run_past_finish: bool,
    /// Feed this live view (started by the caller, e.g. from `[live] address`).
    pub live: Option<LiveHandle>,
}

/// Flies the config's mission; returns what the loop did.
pub fn fly(config: &DaemonConfig, options: &FlyOptions) -> Result<RunSummary, FlyError> {
    let instance = &config.runtime.instance;
    let logic = MissionLogic::new(config.mission_spec()?)?;
    if !options.real_time && (config.perception.enabled || config.slam.enabled) {
        return Err(FlyError::LockstepWithNodes);
    }
    let photos = PhotoLog::default();
    let backend: Box<dyn Node> = if config.backend.kind == crate::config::BackendKind::Bebop {
        if !options.real_time {
            return Err(FlyError::LockstepWithDrone);
        }
        let mut bebop = config.backend.bebop.clone();
        bebop.media.local_dir =
            crate::photos::photos_dir(&bebop.media.local_dir, options.record.as_deref())
                .to_string_lossy()
                .into_owned();
        Box::new(BebopBackend::connect(instance, &bebop, photos.clone())?)
    } else {
        let sim = config.sim_mission()?;
        let backend = SimBackend::new(
            instance,
            sim.scene,
            &sim.mission,
            config.backend.frame_every_ticks,
        )?
        .replaced_by_nodes(config.perception.enabled, config.slam.enabled);
        Box::new(if options.real_time {
            backend.render_beside_the_loop(instance)?
        } else {
            backend
        })
    };
    // The recording pins the search tuning actually used (the scene's or the
    // defaults when the config has none), so a replay does not depend on
    // defaults that may change.
    let resolved = DaemonConfig {
        search: Some(logic.mission().spec().search.clone()),
        ..config.clone()
    };
    let recorder = if options.record.is_some() || options.live.is_some() {
        Some(FlightRecorder::<MissionOutputs>::start_with(
            options.record.as_deref(),
            &config.recorder.options(),
            &resolved.resolved_toml()?,
            RecordSettings {
                frames_instance: (config.backend.frame_every_ticks > 0).then(|| instance.clone()),
                live: options.live.as_ref().map(LiveHandle::feed),
            },
        )?)
    } else {
        None
    };
    let systemd = if options.systemd {
        Systemd::from_env()
    } else {
        Systemd::without_watchdog()
    };
    let run = RunOptions {
        max_ticks: options.max_ticks,
        // Whole seconds of grace at 30 Hz, rounded up.
        stop_grace_ticks: (config.runtime.stop_grace_s * Tick::RATE_HZ as f64).ceil() as u64,
        watch_signals: options.real_time,
        run_past_finish: options.run_past_finish,
    };
    // Before the loop thread turns SCHED_FIFO: threads inherit the policy.
    let nodes = start_threads(instance, &config.perception, &config.slam)?;
    if options.real_time {
        crate::realtime::set_fifo_priority(config.runtime.realtime_priority)?;
    }
    let bus = Bus::new(instance, "loop")?;
    let summary = if options.real_time {
        let clock = RealClock::new();
        if let Some(live) = &options.live {
            live.flight_clock(&clock);
        }
        run_with(clock, bus, backend, logic, recorder, systemd, &run, options)
    } else {
        run_with(
            SimClock::new(),
            bus,
            backend,
            logic,
            recorder,
            systemd,
            &run,
            options,
        )
    };
    let summary = summary.map(|mut summary| {
        summary.photos = photos.records();
        write_photo_metadata(&summary.photos, summary.outcome.as_ref());
        summary
    });
    for node in nodes {
        let name = node.name();
        let status = node.stop()?;
        tracing::info!(
            node = name,
            frames_received = status.frames_received,
            results_published = status.results_published,
            frames_dropped = status.frames_dropped,
            frame_errors = status.frame_errors,
            "node finished"
        );
    }
    summary
}

/// Writes each saved photo's metadata file (the mission's facts with the
/// download's); a failed write is logged, the records stay as they were.
fn write_photo_metadata(records: &[PhotoRecord], outcome: Option<&FlightOutcome>) {
    let facts = outcome.and_then(|o| o.photo.as_ref());
    for record in records {
        let Ok(stored) = &record.result else { continue };
        for photo in stored {
            match crate::photos::write_metadata(photo, record.event_to_saved_ms, facts) {
                Ok(path) => tracing::info!(path = %path.display(), "photo metadata written"),
                Err(error) => {
                    tracing::error!(photo = %photo.path.display(), %error, "photo metadata not written")
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)] // one call site, each argument a different part
fn run_with<C: Clock>(
    clock: C,
    bus: Bus,
    backend: Box<dyn Node>,
    logic: MissionLogic,
    recorder: Option<FlightRecorder<MissionOutputs>>,
    systemd: Systemd,
    run: &RunOptions,
    options: &FlyOptions,
) -> Result<RunSummary, FlyError> {
    let mut runner = LoopRunner::new(clock, bus, vec![backend], logic, recorder, systemd)?;
    if let Some(stop) = &options.stop {
        runner = runner.set_stop_handle(stop.clone());
    }
    Ok(runner.run(run)?)
}
