//! `skyframe sim`: flies a simulated photo mission (or, with `--runs`, the
//! planners' comparison) and writes its results. Formats and outputs are
//! documented in docs/sim.md; this module only parses, flies the missions
//! with the daemon's loop on the simulated clock (`skyframe_runtime::daemon`:
//! one mission recorded to `DIR/flight.mcap` by the same recorder `skyframe
//! run` uses, or `--runs` unrecorded) and writes files.

use std::path::{Path, PathBuf};

use super::plots;
use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use skyframe_mission::MissionSpec;
use skyframe_mission::scorer::Scorer;
use skyframe_mission::{ExpectedSubjects, PlannerKind};
use skyframe_runtime::config::{BackendSection, DaemonConfig, MissionSection, RuntimeSection};
use skyframe_runtime::daemon::{FlyOptions, fly_sim, run_mission};
use skyframe_sim::camera::Intrinsics;
use skyframe_sim::faults::FaultSchedule;
use skyframe_sim::link::Faults;
use skyframe_sim::mission::{MissionReport, mission_plan};
use skyframe_sim::report::{Runs, Summary, compare};
use skyframe_sim::study::{Arm, objective_study, random_scene, random_scene_seed, random_scenes};
use skyframe_sim::truth::{TRUTH_DIMS, TruthGrid, scene_scorer};
use skyframe_sim::{MissionConfig, Scene, SimLinkKind, SimPose};

/// A camera frame goes into the recording every this many ticks (1 s).
const RECORD_FRAME_EVERY_TICKS: u64 = 30;

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// A built-in scene (three-people, five-people), a scene TOML file, or `random`: the
    /// seeded random scene of --seed (with --runs: a new random scene per seed).
    #[arg(long, value_name = "NAME|FILE|random", default_value = "three-people")]
    scene: String,
    /// The viewpoint planner: paper, skyframe, pso (PSO alone), grid (the paper's 4x2x2 grid)
    /// or gp-ei (generic GP expected improvement). One mission: skyframe when absent; with
    /// --runs: all of them when absent.
    #[arg(long, value_name = "METHOD")]
    method: Option<String>,
    /// Faults to inject: none, random (drawn from each mission's seed) or a fault schedule TOML file.
    #[arg(long, value_name = "none|random|FILE", default_value = "none")]
    faults: String,
    /// Seed of the sensor noise and the planner (with --runs: the first seed).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory.
    #[arg(long, value_name = "DIR", default_value = "out/sim")]
    out: PathBuf,
    /// Compare paper, pso, grid and skyframe (or only --method) over N seeds instead of flying one mission.
    #[arg(long, value_name = "N")]
    runs: Option<u64>,
    /// Threads for --runs.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// With --runs: the viewpoint benchmark instead of missions — each planner alone on the
    /// scene's objective (single frames, 1 m/s + 3 s per observation, docs/viewpoint.md),
    /// skyframe with and without the boxes.
    #[arg(long, requires = "runs")]
    objective: bool,
    /// With --objective: single-frame detector noise on (the scene's) or off.
    #[arg(
        long,
        value_name = "on|off",
        default_value = "on",
        requires = "objective"
    )]
    noise: String,
    /// How many people the photo should show: counted from the detections on the way
    /// into the box (as on a real flight), or the scene's true head count (an oracle, to
    /// measure what counting costs).
    #[arg(long, value_name = "detections|scene", default_value = "detections")]
    expected_subjects: String,
    /// Fly for this reference instead of the scene's: a preset name or a reference TOML
    /// file (e.g. written by `skyframe reference --from-photo`).
    #[arg(long, value_name = "NAME|FILE")]
    reference: Option<String>,
    /// The pose the loop flies on: modelled (the marker pose's model: the truth with the
    /// scene's pose noise and that noise as its covariance) or slam (slam-lite on the
    /// rendered frames, 10 Hz, 267 ms late as the Bebop's video; slower: each mission
    /// renders and tracks its frames).
    #[arg(long, value_name = "modelled|slam", default_value = "modelled")]
    pose: String,
    /// The link between the simulated drone and the loop: drone (the pose at 10 Hz, 267 ms
    /// after capture as the Bebop's video; telemetry and commands a tick late; the position
    /// loop tuned for a late pose, as on a real flight) or exact (every sample within its
    /// tick: kinder than any drone, for debugging).
    #[arg(long, value_name = "drone|exact", default_value = "drone")]
    link: String,
    /// Serve the live view (Foxglove WebSocket) on IP:PORT, e.g. 127.0.0.1:8765; the mission
    /// is then paced in real time.
    #[arg(long, value_name = "ADDR", conflicts_with = "runs")]
    live: Option<String>,
}

/// The scene of `arg` for `seed` (`random`: the seeded random scene).
fn scene_for(arg: &str, seed: u64) -> anyhow::Result<Scene> {
    if arg == "random" {
        return random_scene(seed).with_context(|| format!("random scene {seed}"));
    }
    load_scene(arg)
}

fn load_scene(arg: &str) -> anyhow::Result<Scene> {
    if let Some(seed) = random_scene_seed(arg) {
        return random_scene(seed).with_context(|| format!("random scene {seed}"));
    }
    if Scene::builtin_names().any(|name| name == arg) {
        return Scene::builtin(arg).with_context(|| format!("built-in scene {arg}"));
    }
    let path = Path::new(arg);
    if !path.exists() {
        let names: Vec<&str> = Scene::builtin_names().collect();
        bail!(
            "scene `{arg}` is neither a built-in scene ({}) nor a file",
            names.join(", ")
        );
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading scene {}", path.display()))?;
    Scene::from_toml_str(&text).with_context(|| format!("scene {}", path.display()))
}

/// `--faults`: none, random, or a schedule file.
fn load_faults(arg: &str) -> anyhow::Result<Faults> {
    Ok(match arg {
        "none" => Faults::None,
        "random" => Faults::Random,
        path => {
            let text = std::fs::read_to_string(path).with_context(|| {
                format!("--faults {path}: neither none, random nor a readable file")
            })?;
            Faults::Schedule(
                FaultSchedule::from_toml_str(&text).with_context(|| format!("--faults {path}"))?,
            )
        }
    })
}

/// Progress on stderr (indicatif): a spinner with what is being done, a bar
/// once the work counts itself; drawn only on a terminal, silent in pipes and CI.
struct Progress {
    bar: ProgressBar,
}

impl Progress {
    fn new() -> Self {
        let bar = ProgressBar::new_spinner();
        bar.set_style(
            ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        bar.enable_steady_tick(std::time::Duration::from_millis(120));
        Self { bar }
    }

    fn line(&self, text: &str) {
        self.bar.set_message(text.to_owned());
    }

    /// `done` of `total` items of `what` (missions, searches).
    fn count(&self, what: &str, done: usize, total: usize) {
        if self.bar.length() != Some(total as u64) {
            self.bar.set_style(
                ProgressStyle::with_template(
                    "[{elapsed_precise}] {bar:30} {pos}/{len} {msg} (ETA {eta})",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            self.bar.set_length(total as u64);
            self.bar.set_message(what.to_owned());
        }
        self.bar.set_position(done as u64);
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Flies the mission in lockstep (the daemon's loop on the simulated clock
/// with the simulated backend) and records every tick to `path` with the
/// daemon's flight recorder. The recording's config names `scene_arg` (and
/// `reference`, when given instead of the scene's), so `skyframe replay`
/// rebuilds the same mission logic from it.
fn fly_recorded(
    scene_arg: &str,
    reference: Option<&str>,
    scene: &Scene,
    config: &MissionConfig,
    path: &Path,
    live: Option<&skyframe_runtime::live::LiveView>,
) -> anyhow::Result<MissionReport> {
    let daemon = DaemonConfig {
        runtime: RuntimeSection {
            // The camera frames travel to the recorder thread over this process's own bus.
            instance: format!("sim-{}", std::process::id()),
            ..RuntimeSection::default()
        },
        mission: MissionSection {
            planner: config.planner.name().into(),
            seed: config.seed,
            max_mission_s: config.max_mission_s,
            reference: reference.map(str::to_owned),
            expected_subjects: if config.oracle_head_count {
                ExpectedSubjects::Count(scene.expected_subjects)
            } else {
                ExpectedSubjects::FromDetections
            },
            ..MissionSection::default()
        },
        backend: BackendSection {
            kind: skyframe_runtime::config::BackendKind::Sim,
            scene: Some(scene_arg.into()),
            frame_every_ticks: config.frame_every_ticks,
            pose: config.pose,
            link: SimLinkKind::from_timing(config.link_timing).context(
                "a recording's config names the drone's or the exact link, not another timing",
            )?,
            ..BackendSection::default()
        },
        search: Some(config.search.clone()),
        ..DaemonConfig::default()
    };
    let options = FlyOptions {
        record: Some(path.to_path_buf()),
        live: live.map(|live| live.handle()),
        // Watched live, the lockstep mission is paced on a real clock (its
        // outputs do not change: the loop never reads the clock).
        paced: live.is_some(),
        ..FlyOptions::default()
    };
    let spec = MissionSpec::from_plan(&mission_plan(scene, config));
    let flown = fly_sim(&daemon, scene, config, spec, &options, None)
        .with_context(|| format!("flying the mission, recorded to {}", path.display()))?;
    Ok(flown.report)
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let mut scene = scene_for(&args.scene, args.seed)?;
    if let Some(spec) = &args.reference {
        if args.scene == "random" && args.runs.is_some() {
            bail!(
                "--reference with --scene random --runs: each random scene has its own \
                 reference; name a scene file or a built-in scene instead"
            );
        }
        scene.reference = super::score::load_reference(spec)?;
    }
    let method: Option<PlannerKind> = args
        .method
        .as_deref()
        .map(str::parse)
        .transpose()
        .context("--method")?;
    let planner = method.unwrap_or(PlannerKind::Skyframe);
    let faults = load_faults(&args.faults)?;
    let pose: SimPose = args
        .pose
        .parse()
        .map_err(|error| anyhow::anyhow!("--pose {error}"))?;
    let link: SimLinkKind = args
        .link
        .parse()
        .map_err(|error| anyhow::anyhow!("--link {error}"))?;
    let oracle_head_count = match args.expected_subjects.as_str() {
        "detections" => false,
        "scene" => true,
        other => anyhow::bail!("--expected-subjects {other:?}: must be `detections` or `scene`"),
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating output directory {}", args.out.display()))?;
    let progress = Progress::new();
    let intrinsics = Intrinsics::BEBOP2;
    let scorer = scene_scorer(&scene, &intrinsics);
    progress.line(&format!(
        "skyframe sim: computing the true optimum of {}",
        scene.name
    ));
    let common = Common {
        args: &args,
        scene: &scene,
        scorer: &scorer,
        method,
        planner,
        faults,
        oracle_head_count,
        pose,
        link,
        progress: &progress,
    };
    match args.runs {
        Some(runs) => run_many(&common, runs),
        None => fly_one(&common),
    }
}

/// What every form of `sim` shares, parsed once by [`run`].
struct Common<'a> {
    args: &'a SimArgs,
    scene: &'a Scene,
    scorer: &'a Scorer,
    method: Option<PlannerKind>,
    planner: PlannerKind,
    faults: Faults,
    oracle_head_count: bool,
    pose: SimPose,
    link: SimLinkKind,
    progress: &'a Progress,
}

/// `--runs N`: the planners' comparison over N seeds (or, with
/// `--objective`, the viewpoint benchmark).
fn run_many(c: &Common<'_>, runs: u64) -> anyhow::Result<()> {
    let Common {
        args,
        scene,
        scorer,
        method,
        planner,
        progress,
        ..
    } = *c;
    let intrinsics = Intrinsics::BEBOP2;
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    let count = usize::try_from(runs).context("--runs")?;
    let scenes = if args.scene == "random" {
        progress.line(&format!(
            "skyframe sim: {runs} random scenes and their true optima"
        ));
        random_scenes(args.seed, count, args.threads).context("random scenes")?
    } else {
        let truth = TruthGrid::compute(scene, scorer, &intrinsics, TRUTH_DIMS)
            .context("computing the scene's noise-free optimum")?;
        vec![(scene.clone(), truth)]
    };
    if args.objective {
        return run_objective(c, &scenes, count);
    }
    let mut base = MissionConfig::for_scene(scene, planner, args.seed)
        .with_pose(c.pose)
        .with_link(c.link);
    base.faults = c.faults.clone();
    base.oracle_head_count = c.oracle_head_count;
    let methods: Vec<PlannerKind> = match method {
        Some(m) => vec![m],
        None => PlannerKind::ALL.to_vec(),
    };
    let show = |done: usize, total: usize| {
        progress.count("missions", done, total);
    };
    let comparison = compare(
        &scenes,
        &base,
        &methods,
        Runs {
            seed0: args.seed,
            runs,
            threads: args.threads,
        },
        &|scene, config| run_mission(scene, config, None),
        &show,
    )
    .context("comparison")?;
    progress.finish();
    let path = super::write_json(&args.out, "comparison.json", &comparison)?;
    print!("{}", comparison.table());
    println!("wrote {}", path.display());
    Ok(())
}

/// `--objective`: each planner alone on the scenes' objectives.
fn run_objective(
    c: &Common<'_>,
    scenes: &[(Scene, TruthGrid)],
    count: usize,
) -> anyhow::Result<()> {
    let Common {
        args,
        scene,
        method,
        progress,
        ..
    } = *c;
    let noise = match args.noise.as_str() {
        "on" => true,
        "off" => false,
        other => bail!("--noise must be on or off, got {other:?}"),
    };
    let mut config = scene.search.clone().unwrap_or_default();
    config.search_box = scene.search_box;
    let arms: Vec<Arm> = Arm::all()
        .into_iter()
        .filter(|a| method.is_none_or(|m| m == a.method))
        .collect();
    // One scene: every run on it; random: one scene per run.
    let scenes: Vec<_> = (0..count)
        .map(|k| scenes[k % scenes.len()].clone())
        .collect();
    let show = |done: usize, total: usize| {
        progress.count("searches", done, total);
    };
    let study = objective_study(
        &scenes,
        &arms,
        &config,
        noise,
        args.seed,
        args.threads,
        &show,
    )
    .context("objective benchmark")?;
    progress.finish();
    let path = super::write_json(&args.out, "objective.json", &study)?;
    print!("{}", study.table());
    println!("wrote {}", path.display());
    Ok(())
}

/// One mission, recorded, with its summary and pictures.
fn fly_one(c: &Common<'_>) -> anyhow::Result<()> {
    let Common {
        args,
        scene,
        scorer,
        planner,
        progress,
        oracle_head_count,
        ..
    } = *c;
    let intrinsics = Intrinsics::BEBOP2;
    let truth = TruthGrid::compute(scene, scorer, &intrinsics, TRUTH_DIMS)
        .context("computing the scene's noise-free optimum")?;
    progress.line(&format!(
        "skyframe sim: flying {} with {planner}, seed {}",
        scene.name, args.seed
    ));
    let mut config = MissionConfig::for_scene(scene, planner, args.seed)
        .with_pose(c.pose)
        .with_link(c.link);
    config.faults = c.faults.clone();
    config.oracle_head_count = oracle_head_count;
    config.frame_every_ticks = RECORD_FRAME_EVERY_TICKS;
    let flight_path = args.out.join("flight.mcap");
    // A random scene is recorded by its seeded name, so `replay` finds it again.
    let scene_arg = if args.scene == "random" {
        scene.name.clone()
    } else {
        args.scene.clone()
    };
    let live = match &args.live {
        Some(address) => Some(super::live::start(address, "--live")?),
        None => None,
    };
    let report = fly_recorded(
        &scene_arg,
        args.reference.as_deref(),
        scene,
        &config,
        &flight_path,
        live.as_ref(),
    );
    if let Some(live) = live {
        super::live::stop(live);
    }
    let report = report?;
    progress.finish();
    let summary = Summary::new(&report, &truth, scene);
    let summary_path = super::write_json(&args.out, "summary.json", &summary)?;

    let map_path = args.out.join("map.png");
    plots::write_map(
        &map_path,
        report.map.as_ref(),
        &truth,
        &report.observations,
        report.outcome.map(|o| o.best_position_m),
    )?;
    let trajectory_path = args.out.join("trajectory.png");
    plots::write_trajectory(
        &trajectory_path,
        scene,
        &report.path,
        &report.observations,
        report.final_position_m,
    )?;
    let photo_path = args.out.join("photo.png");
    let plain_photo_path = args.out.join("photo-plain.png");
    let photo = report
        .photo
        .as_ref()
        .and_then(|p| p.frame.as_ref().map(|f| (p, f)));
    match photo {
        Some((photo, frame)) => {
            let reference = scorer.reference_pixels().context("reference in pixels")?;
            plots::write_photo(
                &photo_path,
                frame,
                &photo.detections,
                photo.mixture.as_ref(),
                &reference,
            )?;
            plots::write_plain_photo(&plain_photo_path, frame)?;
        }
        None => eprintln!(
            "skyframe sim: no photo was taken (status {})",
            report.status
        ),
    }

    println!(
        "{}: {} with {planner}, seed {}: final D^c {:.4} (true optimum {:.4}, gap {:.1} %), \
         {} observations, search {:.1} s, flight {:.1} s, path {:.1} m, \
         geofence excursion {:.3} m, closest to a person {:.3} m (keep-out {:.2} m)",
        summary.status,
        scene.name,
        args.seed,
        summary.final_dc,
        summary.true_best_dc,
        100.0 * summary.gap,
        summary.observations.len(),
        summary.search_time_s,
        summary.flight_time_s,
        summary.path_length_m,
        summary.max_geofence_excursion_m,
        summary.min_subject_distance_m,
        summary.keep_out_m
    );
    println!(
        "wrote {}, {}",
        summary_path.display(),
        flight_path.display()
    );
    println!(
        "pictures: {}, {}",
        map_path.display(),
        trajectory_path.display()
    );
    if photo.is_some() {
        println!(
            "photo: {} (as taken: {})",
            photo_path.display(),
            plain_photo_path.display()
        );
    }
    if summary.status != "ok" {
        bail!("mission ended with status {}", summary.status);
    }
    Ok(())
}
