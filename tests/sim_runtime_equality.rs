//! One loop for `skyframe sim` and `skyframe run`: both fly the daemon's
//! loop runner with the simulated backend (`daemon::fly_sim`), so what this
//! guards is the way in. For the same scene and seed, `skyframe run` on a
//! daemon config (`[mission]`, `[backend] scene`) produces exactly the
//! per-tick outputs of the mission `skyframe sim --runs` builds from the
//! scene (`MissionConfig::for_scene`, `run_mission`), and `skyframe sim
//! --out` records a `flight.mcap` that replays bit for bit.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;
use std::sync::atomic::{AtomicU64, Ordering};

use skyframe_mission::PlannerKind;
use skyframe_recorder::{RecordingReader, channels};
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::daemon::{FlyOptions, fly, run_mission};
use skyframe_runtime::mission::MissionOutputs;
use skyframe_sim::{MissionConfig, Scene};

fn unique_instance(tag: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!(
        "test-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

/// Every tick's recorded outputs, decoded with the recorder's exact encoding.
fn recorded_outputs(path: &Path) -> Vec<MissionOutputs> {
    RecordingReader::open(path)
        .expect("open")
        .map(|message| message.expect("message"))
        .filter(|message| &*message.channel.topic == channels::LOOP_OUTPUTS)
        .map(|message| message.decode_exact().expect("decode"))
        .collect()
}

/// The outputs of the mission `skyframe sim --runs` flies, the first
/// `max_ticks` of them (all when it lands sooner).
fn lockstep_outputs(
    scene: &str,
    planner: PlannerKind,
    seed: u64,
    max_ticks: u64,
) -> Vec<MissionOutputs> {
    let scene = Scene::builtin(scene).expect("scene");
    let mut config = MissionConfig::for_scene(&scene, planner, seed);
    config.render_photo = false;
    let outputs = Rc::new(RefCell::new(Vec::new()));
    let seen = Rc::clone(&outputs);
    run_mission(
        &scene,
        &config,
        Some(Box::new(move |_, o: &MissionOutputs| {
            seen.borrow_mut().push(o.clone())
        })),
    )
    .expect("mission");
    let mut outputs = outputs.take();
    outputs.truncate(max_ticks as usize);
    outputs
}

fn daemon_outputs(
    scene: &str,
    planner: PlannerKind,
    seed: u64,
    max_ticks: u64,
) -> Vec<MissionOutputs> {
    let text = format!(
        "[runtime]\ninstance = \"{}\"\n[mission]\nseed = {seed}\nplanner = \"{}\"\n[backend]\nscene = \"{scene}\"\nframe_every_ticks = 0\n",
        unique_instance("equality"),
        planner.name()
    );
    let config = DaemonConfig::from_toml_str(&text).expect("config");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("flight.mcap");
    fly(
        &config,
        &FlyOptions {
            record: Some(path.clone()),
            max_ticks: Some(max_ticks),
            ..FlyOptions::default()
        },
    )
    .expect("fly");
    recorded_outputs(&path)
}

fn assert_same(lockstep: &[MissionOutputs], daemon: &[MissionOutputs]) {
    assert_eq!(lockstep.len(), daemon.len(), "tick counts differ");
    for (k, (a, b)) in lockstep.iter().zip(daemon).enumerate() {
        // Debug prints every float in its shortest round-trip form: equal
        // strings are equal bits.
        assert_eq!(format!("{a:?}"), format!("{b:?}"), "tick {k} differs");
    }
}

#[test]
fn a_whole_mission_has_the_same_outputs_in_the_daemon_and_in_lockstep() {
    let lockstep = lockstep_outputs("three-people", PlannerKind::Skyframe, 7, u64::MAX);
    let last = lockstep.last().expect("ticks");
    assert!(last.finished, "the lockstep mission landed");
    assert!(last.observations > 0);
    let daemon = daemon_outputs("three-people", PlannerKind::Skyframe, 7, u64::MAX);
    assert_same(&lockstep, &daemon);
}

#[test]
fn another_scene_and_planner_agree_tick_for_tick() {
    let ticks = 600;
    let lockstep = lockstep_outputs("five-people", PlannerKind::Grid, 3, ticks);
    assert_eq!(lockstep.len() as u64, ticks);
    assert!(
        lockstep.iter().any(|o| o.frame_dc.is_some()),
        "it saw people"
    );
    assert_same(
        &lockstep,
        &daemon_outputs("five-people", PlannerKind::Grid, 3, ticks),
    );
}

#[test]
fn skyframe_sim_out_records_a_flight_that_replays_bit_for_bit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(["sim", "--seed", "2", "--out"])
        .arg(dir.path())
        .output()
        .expect("skyframe sim runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mcap = dir.path().join("flight.mcap");
    let outputs = recorded_outputs(&mcap);
    assert!(outputs.last().expect("ticks").finished);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(
        summary["observations"].as_array().expect("array").len() as u32,
        outputs.last().expect("ticks").observations
    );
    let replay = std::process::Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(["replay", "--check"])
        .arg(&mcap)
        .output()
        .expect("skyframe replay runs");
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
}
