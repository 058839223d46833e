//! Whole-loop tests of the runtime: iceoryx2 between two threads, lockstep
//! missions recorded twice (byte-identical outputs), record == replay, a
//! replay that must fail naming its tick and field, and bad configs.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use skyframe_msgs::LoopInputs;
use skyframe_msgs::{DroneCommandMsg, MissionPhase, Pose, Tick, topics};
use skyframe_recorder::{RecordingReader, channels};
use skyframe_runtime::bus::Bus;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::daemon::{FlyOptions, fly};
use skyframe_runtime::logic::LoopLogic;
use skyframe_runtime::mission::{MissionLogic, MissionOutputs};
use skyframe_runtime::replay::ReplaySource;

/// A name no other test (or test process) uses at the same time.
fn unique_instance(tag: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!(
        "test-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

#[test]
fn iceoryx2_carries_samples_between_threads_without_cross_talk() {
    let instance = unique_instance("pubsub");
    let other = unique_instance("pubsub-other");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
    let subscriber_instance = instance.clone();
    let subscriber = std::thread::spawn(move || {
        let bus = Bus::new(&subscriber_instance, "sub").expect("bus");
        let mut pose = bus.subscriber::<Pose>(topics::POSE).expect("subscriber");
        let mut commands = bus
            .queue::<DroneCommandMsg>(topics::COMMAND)
            .expect("queue");
        ready_tx.send(()).expect("ready");
        done_rx.recv().expect("done");
        (
            pose.newest().expect("newest"),
            commands.drain().expect("drain"),
        )
    });
    ready_rx.recv().expect("subscriber ready");
    let bus = Bus::new(&instance, "pub").expect("bus");
    let stranger = Bus::new(&other, "pub").expect("bus");
    let poses = bus.publisher::<Pose>(topics::POSE).expect("publisher");
    let commands = bus
        .publisher::<DroneCommandMsg>(topics::COMMAND)
        .expect("publisher");
    let stranger_poses = stranger.publisher::<Pose>(topics::POSE).expect("publisher");
    for k in 1..=3_u64 {
        poses
            .publish(Pose {
                t_ns: k,
                world_from_body_translation_m: [k as f64, 0.5, 1.25],
                ..Default::default()
            })
            .expect("publish");
        commands.publish(DroneCommandMsg::none(k)).expect("publish");
    }
    stranger_poses
        .publish(Pose {
            t_ns: 99,
            ..Default::default()
        })
        .expect("publish");
    done_tx.send(()).expect("done");
    let (newest, drained) = subscriber.join().expect("join");
    let newest = newest.expect("a pose arrived");
    // The newest of this instance, never the other instance's.
    assert_eq!(newest.t_ns, 3);
    assert_eq!(newest.world_from_body_translation_m, [3.0, 0.5, 1.25]);
    assert_eq!(
        drained.iter().map(|c| c.t_ns).collect::<Vec<_>>(),
        vec![1, 2, 3]
    );
}

fn test_config(instance: &str) -> DaemonConfig {
    let text = format!(
        "[runtime]\ninstance = \"{instance}\"\n[mission]\nseed = 7\nplanner = \"skyframe\"\n[backend]\nscene = \"three-people\"\nframe_every_ticks = 0\n"
    );
    DaemonConfig::from_toml_str(&text).expect("config")
}

/// Every tick's recorded output bytes.
fn output_bytes(path: &Path) -> Vec<Vec<u8>> {
    RecordingReader::open(path)
        .expect("open")
        .map(|message| message.expect("message"))
        .filter(|message| &*message.channel.topic == channels::LOOP_OUTPUTS)
        .map(|message| message.data)
        .collect()
}

const TICKS: u64 = 450;

#[test]
fn lockstep_recordings_are_identical_and_replay_bit_for_bit() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut recordings = Vec::new();
    for run in 0..2 {
        let config = test_config(&unique_instance("lockstep"));
        let path = dir.path().join(format!("run{run}.mcap"));
        let summary = fly(
            &config,
            &FlyOptions {
                record: Some(path.clone()),
                max_ticks: Some(TICKS),
                ..FlyOptions::default()
            },
        )
        .expect("fly");
        assert_eq!(summary.ticks, TICKS);
        assert_eq!(summary.deadline_misses, 0, "a simulated clock never misses");
        recordings.push(path);
    }
    let first = output_bytes(&recordings[0]);
    assert_eq!(first.len() as u64, TICKS);
    assert_eq!(
        first,
        output_bytes(&recordings[1]),
        "two runs of one seed differ"
    );

    // The mission got somewhere in 15 s: it took off and is searching, or
    // has already taken its photo (the three-people search takes 10 s) —
    // never idle, failsafe or still on the ground.
    let last: MissionOutputs = postcard_decode(first.last().expect("ticks"));
    assert!(
        matches!(
            MissionPhase::from_code(last.phase),
            Some(
                MissionPhase::Climbing
                    | MissionPhase::Searching
                    | MissionPhase::Framing
                    | MissionPhase::TakingPhoto
                    | MissionPhase::Landing
                    | MissionPhase::Done
            )
        ),
        "phase {}",
        last.phase
    );

    // record == replay: a fresh logic from the recording's own config.
    let source =
        ReplaySource::new(RecordingReader::open(&recordings[0]).expect("open")).expect("source");
    let config = DaemonConfig::from_toml_str(source.config_toml()).expect("recorded config");
    let mut logic = MissionLogic::new(config.mission_spec().expect("mission")).expect("logic");
    let mut seen = 0;
    let report = source.replay(&mut logic, |_| seen += 1).expect("replay");
    assert_eq!(report.first_mismatch, None);
    assert_eq!((report.ticks, seen), (TICKS, TICKS));
}

fn postcard_decode(bytes: &[u8]) -> MissionOutputs {
    // The recorder's exact encoding, read back through its own reader type.
    skyframe_recorder::reader::RecordedMessage {
        channel: std::sync::Arc::new(skyframe_recorder::reader::ChannelInfo {
            topic: channels::LOOP_OUTPUTS.into(),
            message_encoding: channels::LOOP_ENCODING.into(),
            schema_name: None,
            metadata: Default::default(),
        }),
        sequence: 0,
        log_time_ns: 0,
        data: bytes.to_vec(),
    }
    .decode_exact()
    .expect("decode")
}

/// The mission logic with one output nudged from a given tick on, as a
/// changed algorithm would.
struct Nudged {
    inner: MissionLogic,
    from_tick: u64,
}

impl LoopLogic for Nudged {
    type Outputs = MissionOutputs;
    type Error = <MissionLogic as LoopLogic>::Error;

    fn step(&mut self, inputs: &LoopInputs) -> Result<MissionOutputs, Self::Error> {
        let mut outputs = self.inner.step(inputs)?;
        if inputs.tick.index >= self.from_tick {
            outputs.estimate_yaw_rad = f64::from_bits(outputs.estimate_yaw_rad.to_bits() ^ 1);
        }
        Ok(outputs)
    }
}

#[test]
fn replay_names_the_first_differing_tick_and_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = test_config(&unique_instance("mismatch"));
    let path = dir.path().join("flight.mcap");
    fly(
        &config,
        &FlyOptions {
            record: Some(path.clone()),
            max_ticks: Some(120),
            ..FlyOptions::default()
        },
    )
    .expect("fly");
    let source = ReplaySource::new(RecordingReader::open(&path).expect("open")).expect("source");
    let mut logic = Nudged {
        inner: MissionLogic::new(config.mission_spec().expect("mission")).expect("logic"),
        from_tick: 77,
    };
    let report = source.replay(&mut logic, |_| {}).expect("replay");
    let mismatch = report.first_mismatch.expect("a mismatch");
    assert_eq!(mismatch.tick, 77);
    assert_eq!(mismatch.t_ns, Tick::at_index(77).t_ns);
    assert_eq!(mismatch.field, "estimate_yaw_rad");
    assert_ne!(mismatch.recorded, mismatch.replayed);
    assert_eq!(report.ticks, 78);
}

#[test]
fn a_stop_request_lands_and_ends_the_loop() {
    let config = test_config(&unique_instance("stop"));
    let stop = skyframe_runtime::runner::StopHandle::default();
    stop.request_stop();
    let summary = fly(
        &config,
        &FlyOptions {
            max_ticks: Some(30 * 60),
            stop: Some(stop),
            ..FlyOptions::default()
        },
    )
    .expect("fly");
    assert!(summary.stop_requested);
    assert!(summary.finished, "landed and done: {summary:?}");
    assert_eq!(summary.final_phase, MissionPhase::Done);
    assert!(summary.ticks < 30 * 60);
}
