//! `skyframe run` as a library call: a config in, a flown (and recorded)
//! mission out.
//!
//! Contract: builds the backend the config names (`sim`, or `bebop`: the
//! Bebop 2 driver, real time only), the mission logic,
//! the recorder thread and the loop on one bus instance, and runs them on the
//! real clock (the daemon) or the simulated one (lockstep, same outputs).
//! This is the one driver of a mission: `skyframe sim` (one mission or
//! `--runs`) flies [`fly_sim`] / [`run_mission`] on the simulated clock,
//! where the simulated backend is the only part replaced.
//! The perception and slam-lite nodes the config enables as threads start
//! first (at normal priority, before the loop thread may turn real-time) and
//! stop after the loop; the sim then leaves their topics to them.
//! The recorder thread runs when there is a file to write or a live view to
//! feed ([`FlyOptions::live`], started by the caller so its address is known
//! before take-off); on the real clock the live view measures its frame
//! latency on the loop's own clock.

use std::path::PathBuf;

use skyframe_msgs::Tick;

use skyframe_composition::CompositionError;
use skyframe_mission::MissionSpec;
use skyframe_mission::step::StepError;
use skyframe_sim::link::LinkTiming;
use skyframe_sim::mission::{LANDING_GRACE_S, mission_plan};
use skyframe_sim::{MissionConfig, MissionReport, Scene, SimPose};

use crate::bebop_backend::{BebopBackend, BebopBackendError};
use crate::bus::{Bus, BusError};
use crate::clock::{Clock, PacedClock, RealClock, SimClock};
use crate::config::{BackendKind, ConfigErrors, DaemonConfig};
use crate::live::LiveHandle;
use crate::logic::FlightOutcome;
use crate::mission::{MissionLogic, MissionOutputs};
use crate::node::Node;
use crate::nodes::{NodeRunError, start_threads};
use crate::notify::Systemd;
use crate::photos::{PhotoLog, PhotoRecord};
use crate::record::{FlightRecorder, RecordError, RecordSettings};
use crate::runner::{
    Finished, LoopRunner, RunError, RunOptions, RunSummary, StopHandle, TickObserver,
};
use crate::sim_backend::{SimBackend, SimBackendError};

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
    #[error("the flight's true D^c: {0}")]
    TrueDc(#[from] CompositionError),
    #[error(
        "[backend] pose = \"slam\" runs slam-lite inside the lockstep tick: add --lockstep, or in real time enable [slam] (the slam node)"
    )]
    SlamPoseInRealTime,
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
    /// Lockstep paced in real time (a simulated flight watched live): the
    /// loop waits for each deadline on the real clock, everything else is
    /// lockstep's (frames rendered in the tick, no deadline misses).
    pub paced: bool,
}

/// Flies the config's mission; returns what the loop did.
pub fn fly(config: &DaemonConfig, options: &FlyOptions) -> Result<RunSummary, FlyError> {
    match config.backend.kind {
        BackendKind::Bebop => fly_bebop(config, options),
        BackendKind::Sim => {
            // The scene is loaded once, for the world and the spec alike.
            let sim = config.sim_mission()?;
            let spec = config.sim_mission_spec(&sim);
            Ok(fly_sim(config, &sim.scene, &sim.mission, spec, options, None)?.summary)
        }
    }
}

/// A simulated flight: what the loop did and what the simulator measured.
#[derive(Debug, Clone)]
pub struct SimFlown {
    pub summary: RunSummary,
    pub report: MissionReport,
}

/// Flies `spec` in the simulated world of `scene` as `mission` says (seed,
/// faults, link timing, frames), with the daemon's loop, recorder and live
/// view as `config` and `options` set them up; `observer` sees every tick.
/// In lockstep without a tick limit the run gives up `LANDING_GRACE_S` after
/// the mission's `max_mission_s` (status `timeout`).
pub fn fly_sim(
    config: &DaemonConfig,
    scene: &Scene,
    mission: &MissionConfig,
    spec: MissionSpec,
    options: &FlyOptions,
    observer: Option<TickObserver<MissionOutputs>>,
) -> Result<SimFlown, FlyError> {
    let logic = MissionLogic::new(spec)?;
    if !options.real_time && (config.perception.enabled || config.slam.enabled) {
        return Err(FlyError::LockstepWithNodes);
    }
    let instance = &config.runtime.instance;
    let fence = logic.mission().controller().geofence();
    let backend = SimBackend::new(instance, scene.clone(), mission, fence)?
        .replaced_by_nodes(config.perception.enabled, config.slam.enabled);
    let backend = match (mission.pose, options.real_time) {
        (SimPose::Modelled, true) => backend.render_beside_the_loop(instance)?,
        (SimPose::Modelled, false) => backend,
        (SimPose::Slam, true) => return Err(FlyError::SlamPoseInRealTime),
        // The room's marker map as a user would write it (`emulated`), and
        // the Bebop link's video-pose latency.
        (SimPose::Slam, false) => {
            backend.with_slam_pose(&scene_slam(scene)?, LinkTiming::BEBOP.pose_delay_ticks)?
        }
    };
    let max_ticks = match options.max_ticks {
        None if !options.real_time => Some(lockstep_tick_limit(mission.max_mission_s)),
        limit => limit,
    };
    let finished = run_loop(
        config,
        logic,
        backend,
        mission.frame_every_ticks,
        options,
        max_ticks,
        observer,
    )?;
    let report = finished.backend.flight().report(
        finished.logic.mission(),
        finished.summary.ticks,
        !finished.summary.finished,
    )?;
    Ok(SimFlown {
        summary: finished.summary,
        report,
    })
}

/// One simulated mission in lockstep, unrecorded: what `skyframe sim --runs`
/// flies, each on a bus instance of its own (`observer` sees every tick).
pub fn run_mission(
    scene: &Scene,
    mission: &MissionConfig,
    observer: Option<TickObserver<MissionOutputs>>,
) -> Result<MissionReport, FlyError> {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let config = DaemonConfig {
        runtime: crate::config::RuntimeSection {
            instance: format!(
                "lockstep-{}-{}",
                std::process::id(),
                NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
            ),
            ..crate::config::RuntimeSection::default()
        },
        ..DaemonConfig::default()
    };
    let spec = MissionSpec::from_plan(&mission_plan(scene, mission));
    Ok(fly_sim(
        &config,
        scene,
        mission,
        spec,
        &FlyOptions::default(),
        observer,
    )?
    .report)
}

/// The `[slam]` section of `scene`'s room (`emulated::slam_table`).
fn scene_slam(scene: &Scene) -> Result<crate::nodes::SlamSection, FlyError> {
    let mut table = toml::Table::new();
    table.insert(
        "slam".into(),
        toml::Value::Table(crate::emulated::slam_table(scene)),
    );
    Ok(DaemonConfig::from_toml_str(&table.to_string())?.slam)
}

/// The tick count of a lockstep run that gives up at `max_mission_s +
/// LANDING_GRACE_S`: it steps every tick up to the first at or past it.
fn lockstep_tick_limit(max_mission_s: f64) -> u64 {
    let limit_s = max_mission_s + LANDING_GRACE_S;
    // Saturating float-to-int: a huge limit is "never".
    let mut index = (limit_s * Tick::RATE_HZ as f64).ceil().max(0.0) as u64;
    while index > 0 && Tick::at_index(index - 1).t_s() >= limit_s {
        index -= 1;
    }
    while Tick::at_index(index).t_s() < limit_s {
        index += 1;
    }
    index.saturating_add(1)
}

fn fly_bebop(config: &DaemonConfig, options: &FlyOptions) -> Result<RunSummary, FlyError> {
    if !options.real_time {
        return Err(FlyError::LockstepWithDrone);
    }
    let logic = MissionLogic::new(config.mission_spec()?)?;
    let photos = PhotoLog::default();
    let mut bebop = config.backend.bebop.clone();
    bebop.media.local_dir =
        crate::photos::photos_dir(&bebop.media.local_dir, options.record.as_deref())
            .to_string_lossy()
            .into_owned();
    let backend = BebopBackend::connect(&config.runtime.instance, &bebop, photos.clone())?;
    let finished = run_loop(
        config,
        logic,
        backend,
        config.backend.frame_every_ticks,
        options,
        options.max_ticks,
        None,
    )?;
    let mut summary = finished.summary;
    summary.photos = photos.records();
    write_photo_metadata(&summary.photos, summary.outcome.as_ref());
    Ok(summary)
}

/// The loop of a flight, on the clock `options` names: the recorder and the
/// live view, the perception and slam-lite threads the config enables
/// (started before the loop thread may turn real-time, stopped after it),
/// and `backend` stepped before `logic` each tick.
fn run_loop<B: Node>(
    config: &DaemonConfig,
    logic: MissionLogic,
    backend: B,
    frame_every_ticks: u64,
    options: &FlyOptions,
    max_ticks: Option<u64>,
    observer: Option<TickObserver<MissionOutputs>>,
) -> Result<Finished<MissionLogic, B>, FlyError> {
    let instance = &config.runtime.instance;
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
                frames_instance: (frame_every_ticks > 0).then(|| instance.clone()),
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
        max_ticks,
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
    let parts = Parts {
        bus,
        backend,
        logic,
        recorder,
        systemd,
        observer,
    };
    let finished = if options.real_time {
        let clock = RealClock::new();
        if let Some(live) = &options.live {
            live.flight_clock(&clock);
        }
        parts.run(clock, &run, options)
    } else if options.paced {
        let clock = PacedClock::new();
        if let Some(live) = &options.live {
            live.flight_clock(clock.real());
        }
        parts.run(clock, &run, options)
    } else {
        parts.run(SimClock::new(), &run, options)
    };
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
    finished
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

/// What a loop is made of, before its clock is chosen.
struct Parts<B> {
    bus: Bus,
    backend: B,
    logic: MissionLogic,
    recorder: Option<FlightRecorder<MissionOutputs>>,
    systemd: Systemd,
    observer: Option<TickObserver<MissionOutputs>>,
}

impl<B: Node> Parts<B> {
    fn run<C: Clock>(
        self,
        clock: C,
        run: &RunOptions,
        options: &FlyOptions,
    ) -> Result<Finished<MissionLogic, B>, FlyError> {
        let mut runner = LoopRunner::new(
            clock,
            self.bus,
            self.backend,
            self.logic,
            self.recorder,
            self.systemd,
        )?;
        if let Some(stop) = &options.stop {
            runner = runner.set_stop_handle(stop.clone());
        }
        if let Some(observer) = self.observer {
            runner = runner.observe(observer);
        }
        Ok(runner.run_parts(run)?)
    }
}
