//! Runtime benches: iceoryx2 publish → receive latency (same process, two
//! threads, event-free busy read), replay speed of a recorded lockstep
//! mission (loop only), the loop's compute per tick, and one camera frame
//! to JPEG as the recorder and the live view encode it.
//!
//! Run: `cargo bench --bench runtime -- --warm-up-time 1 --measurement-time 3`.
//! Each bench also prints its percentiles (criterion reports means).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use skyframe_msgs::LoopInputs;
use skyframe_msgs::{Pose, topics};
use skyframe_recorder::RecordingReader;
use skyframe_runtime::bus::Bus;
use skyframe_runtime::config::DaemonConfig;
use skyframe_runtime::daemon::{FlyOptions, fly};
use skyframe_runtime::logic::LoopLogic;
use skyframe_runtime::mission::MissionLogic;
use skyframe_runtime::replay::ReplaySource;

fn instance(tag: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!(
        "bench-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

fn percentiles(label: &str, mut values_ns: Vec<f64>) {
    values_ns.sort_by(f64::total_cmp);
    let at = |p: f64| {
        values_ns
            [((p / 100.0 * values_ns.len() as f64).ceil() as usize).clamp(1, values_ns.len()) - 1]
    };
    println!(
        "{label}: n {}  p50 {:.1} µs  p99 {:.1} µs  max {:.1} µs",
        values_ns.len(),
        at(50.0) * 1e-3,
        at(99.0) * 1e-3,
        at(100.0) * 1e-3
    );
}

/// One pose published, received by a subscriber on the same thread: the
/// shared-memory path without a wake-up.
fn publish_receive(c: &mut Criterion) {
    let bus = Bus::new(&instance("latency"), "bench").expect("bus");
    let publisher = bus.publisher::<Pose>(topics::POSE).expect("publisher");
    let mut subscriber = bus.queue::<Pose>(topics::POSE).expect("subscriber");
    let mut samples = Vec::with_capacity(20_000);
    for k in 0..20_000_u64 {
        let start = Instant::now();
        publisher
            .publish(Pose {
                t_ns: k,
                ..Default::default()
            })
            .expect("publish");
        let got = subscriber.drain().expect("drain");
        samples.push(start.elapsed().as_nanos() as f64);
        assert_eq!(got.len(), 1);
    }
    percentiles("iceoryx2 publish→receive (Pose, same thread)", samples);
    c.bench_function("iceoryx2 publish→receive Pose", |b| {
        let mut k = 0_u64;
        b.iter(|| {
            k += 1;
            publisher
                .publish(Pose {
                    t_ns: k,
                    ..Default::default()
                })
                .expect("publish");
            black_box(subscriber.drain().expect("drain"));
        })
    });
}

/// Across threads: the subscriber spins on `drain` (as the loop reads at its
/// deadline, there is no wake-up in the path).
fn cross_thread_latency() {
    let name = instance("xthread");
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let (result_tx, result_rx) = std::sync::mpsc::channel();
    let sub_name = name.clone();
    // One origin for both threads (Instant is monotonic and Send).
    let origin = Instant::now();
    let subscriber = std::thread::spawn(move || {
        let bus = Bus::new(&sub_name, "sub").expect("bus");
        let mut poses = bus.queue::<Pose>(topics::POSE).expect("subscriber");
        ready_tx.send(()).expect("ready");
        let mut latencies = Vec::new();
        while latencies.len() < 2_000 {
            for pose in poses.drain().expect("drain") {
                // t_ns carries the send time on the shared origin below.
                let now = origin.elapsed().as_nanos() as u64;
                latencies.push(now.saturating_sub(pose.t_ns) as f64);
            }
        }
        result_tx.send(latencies).expect("send");
    });
    ready_rx.recv().expect("ready");
    let bus = Bus::new(&name, "pub").expect("bus");
    let publisher = bus.publisher::<Pose>(topics::POSE).expect("publisher");
    for _ in 0..2_000 {
        publisher
            .publish(Pose {
                t_ns: origin.elapsed().as_nanos() as u64,
                ..Default::default()
            })
            .expect("publish");
        std::thread::sleep(Duration::from_micros(500));
    }
    let latencies = result_rx.recv().expect("latencies");
    subscriber.join().expect("join");
    percentiles(
        "iceoryx2 publish→receive (Pose, other thread, spinning reader)",
        latencies,
    );
}

fn recorded_mission() -> (tempfile::TempDir, std::path::PathBuf, DaemonConfig) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bench.mcap");
    let text = format!(
        "[runtime]\ninstance = \"{}\"\n[mission]\nseed = 5\n[backend]\nframe_every_ticks = 0\n",
        instance("replay")
    );
    let config = DaemonConfig::from_toml_str(&text).expect("config");
    fly(
        &config,
        &FlyOptions {
            record: Some(path.clone()),
            max_ticks: Some(1800),
            ..FlyOptions::default()
        },
    )
    .expect("fly");
    (dir, path, config)
}

fn replay_speed(c: &mut Criterion) {
    let (_dir, path, config) = recorded_mission();
    let replay_once = || {
        let source =
            ReplaySource::new(RecordingReader::open(&path).expect("open")).expect("source");
        let mut logic = MissionLogic::new(config.mission_spec().expect("mission")).expect("logic");
        let report = source.replay(&mut logic, |_| {}).expect("replay");
        assert!(report.first_mismatch.is_none());
        report.ticks
    };
    let start = Instant::now();
    let ticks = replay_once();
    let elapsed = start.elapsed().as_secs_f64();
    println!(
        "replay: {ticks} ticks ({:.0} s of flight) in {:.3} s = {:.0}x real time",
        ticks as f64 / 30.0,
        elapsed,
        ticks as f64 / 30.0 / elapsed
    );
    let mut group = c.benchmark_group("replay");
    group.sample_size(10);
    group.bench_function("60 s mission, check every tick", |b| {
        b.iter(|| black_box(replay_once()))
    });
    group.finish();
}

fn loop_compute(c: &mut Criterion) {
    let (_dir, path, config) = recorded_mission();
    let inputs: Vec<LoopInputs> = RecordingReader::open(&path)
        .expect("open")
        .map(|m| m.expect("message"))
        .filter(|m| &*m.channel.topic == skyframe_recorder::channels::LOOP_INPUTS)
        .map(|m| m.decode_exact().expect("inputs"))
        .collect();
    let spec = config.mission_spec().expect("mission");
    let mut logic = MissionLogic::new(spec.clone()).expect("logic");
    let mut per_tick = Vec::with_capacity(inputs.len());
    for tick in &inputs {
        let start = Instant::now();
        black_box(logic.step(tick).expect("step"));
        per_tick.push(start.elapsed().as_nanos() as f64);
    }
    percentiles(
        "loop compute per tick (composition → viewpoint → control)",
        per_tick,
    );
    let mut group = c.benchmark_group("loop");
    group.sample_size(10);
    group.bench_function("60 s mission, all ticks", |b| {
        b.iter(|| {
            let mut logic = MissionLogic::new(spec.clone()).expect("logic");
            for tick in &inputs {
                black_box(logic.step(tick).expect("step"));
            }
        })
    });
    group.finish();
}

/// A rendered 856×480 three-people frame to JPEG at the shipped
/// `jpeg_quality` (the recorder's and the live view's one encoding).
fn frame_jpeg(c: &mut Criterion) {
    let scene = skyframe_sim::Scene::builtin("three-people").expect("scene");
    let pose = skyframe_sim::camera::CameraPose {
        position_world_m: [0.0, -0.75, 1.2],
        yaw_rad: std::f64::consts::FRAC_PI_2,
        tilt_rad: 0.0,
    };
    let k = skyframe_sim::camera::Intrinsics::BEBOP2;
    let frame = skyframe_sim::render::render(&scene, &pose, &k, 0);
    let quality = skyframe_runtime::config::DaemonConfig::default()
        .recorder
        .jpeg_quality;
    c.bench_function("camera frame 856x480 to JPEG", |b| {
        b.iter(|| {
            skyframe_recorder::view::encode_jpeg(
                frame.width_px,
                frame.height_px,
                black_box(&frame.bgr),
                quality,
            )
            .expect("jpeg")
        })
    });
}

fn all(c: &mut Criterion) {
    publish_receive(c);
    cross_thread_latency();
    replay_speed(c);
    loop_compute(c);
    frame_jpeg(c);
}

criterion_group!(benches, all);
criterion_main!(benches);
