//! The perception and slam-lite nodes on their threads, over iceoryx2: real
//! rendered frames in, detections and poses out; a stuck detector that the
//! loop ticks past; stale frames dropped and counted. Each test has its own
//! instance name, so tests never hear each other.
//!
//! OpenCV's HOG people detector finds few of the sim renderer's people
//! (13 %, crates/runtime/tests/rendered_people.rs); the Haar full-body
//! cascade finds most, so the sim-frame tests use it. The default HOG node is tested on real people
//! (opencv-doc photographs) against HOG run directly on the same frames.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::time::Duration;

use opencv::core::Mat;
use opencv::imgproc;
use opencv::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use skyframe_msgs::LoopInputs;
use skyframe_msgs::{
    CameraFrameHeader, Detections, DroneCommandMsg, MissionPhase, NodeStatus, Pose, TelemetryMsg,
    Tick, TrackingState, topics,
};
use skyframe_perception::{
    CascadeConfig, Detection, Detector, Frame, PerceptionError, eval::match_frame,
};
use skyframe_runtime::bus::{Bus, FramePublisher, Latest};
use skyframe_runtime::clock::SimClock;
use skyframe_runtime::logic::{LoopLogic, LoopOutput};
use skyframe_runtime::node::{Node, NodeError};
use skyframe_runtime::nodes::{NodeThread, PerceptionNode, SlamNode};
use skyframe_runtime::notify::Systemd;
use skyframe_runtime::runner::{LoopRunner, RunOptions};
use skyframe_sim::Scene;
use skyframe_sim::camera::{CameraPose, Intrinsics};
use skyframe_slam_lite::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use skyframe_slam_lite::synthetic::FloorScene;
use skyframe_slam_lite::{CameraModel, MarkerConfig, PoseTrackerConfig};

fn unique_instance(tag: &str) -> String {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!(
        "test-{tag}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

/// Waits (yielding the CPU) until `ready` gives a value. The bound only
/// turns a hang into a failure; no test asserts how long anything took.
fn wait_for<T>(what: &str, mut ready: impl FnMut() -> Option<T>) -> T {
    for _ in 0..60_000 {
        if let Some(value) = ready() {
            return value;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("gave up waiting for {what}");
}

fn sim_view(t_ns: u64) -> (skyframe_msgs::link::CameraFrame, Detections) {
    let scene = Scene::builtin("three-people").expect("scene");
    let pose = CameraPose {
        position_world_m: [0.0, 0.0, 1.2],
        yaw_rad: std::f64::consts::FRAC_PI_2,
        tilt_rad: 0.0,
    };
    let frame = skyframe_sim::render::render(&scene, &pose, &Intrinsics::BEBOP2, t_ns);
    let truth = skyframe_sim::truth::true_detections(&scene, &Intrinsics::BEBOP2, &pose);
    (frame, truth)
}

fn publish(frames: &FramePublisher, t_ns: u64, width_px: u32, height_px: u32, bgr: &[u8]) {
    frames
        .publish(
            CameraFrameHeader {
                t_ns,
                width_px,
                height_px,
                damaged_mbs: Default::default(),
            },
            bgr,
        )
        .expect("publish frame");
}

fn boxes(detections: &Detections) -> Vec<Detection> {
    detections.boxes().iter().map(Detection::from).collect()
}

#[test]
fn perception_thread_finds_the_people_in_a_rendered_sim_frame() {
    let instance = unique_instance("perception");
    let detector = skyframe_perception::DetectorConfig::Cascade(CascadeConfig {
        path: format!(
            "{}/haarcascade_fullbody.xml",
            skyframe_perception::cascade::HAAR_DIR
        )
        .into(),
        scale_factor: 1.1,
        min_neighbors: 3,
        min_width_px: 0,
        min_height_px: 0,
    })
    .build()
    .expect("cascade");
    let node = PerceptionNode::spawn(&instance, detector, None).expect("node");

    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut detections: Latest<Detections> = bus.subscriber(topics::DETECTIONS).expect("sub");
    let mut status: Latest<NodeStatus> = bus.subscriber(topics::PERCEPTION_STATUS).expect("sub");
    let t_ns = 5 * Tick::PERIOD_NS;
    let (frame, truth) = sim_view(t_ns);
    publish(&frames, t_ns, frame.width_px, frame.height_px, &frame.bgr);

    let found = wait_for("detections", || detections.newest().expect("receive"));
    assert_eq!(found.t_ns, t_ns, "the frame's own capture time");
    assert_eq!((found.image_width_px, found.image_height_px), (856, 480));
    let labels = boxes(&truth);
    assert_eq!(labels.len(), 3);
    let counts = match_frame(&labels, &boxes(&found));
    assert_eq!(
        (counts.found, counts.false_positives),
        (3, 0),
        "truth {labels:?}\nfound {:?}",
        boxes(&found)
    );
    let published = wait_for("status", || {
        status
            .newest()
            .expect("receive")
            .filter(|s| s.results_published == 1)
    });
    assert_eq!(
        (
            published.t_ns,
            published.frames_received,
            published.frames_dropped
        ),
        (t_ns, 1, 0)
    );
    let last = node.stop().expect("stop");
    assert_eq!(last, published);
}

fn gray_to_bgr(gray: &Mat) -> Vec<u8> {
    let mut bgr = Mat::default();
    imgproc::cvt_color_def(gray, &mut bgr, imgproc::COLOR_GRAY2BGR).expect("cvt");
    bgr.data_bytes().expect("bytes").to_vec()
}

/// A level Bebop 2 at `position_m` heading `yaw_rad` (body x forward, z up).
fn level_body(position_m: [f64; 3], yaw_rad: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(position_m[0], position_m[1], position_m[2]),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
    )
}

fn wait_pose(poses: &mut Latest<Pose>, t_ns: u64) -> Pose {
    wait_for("pose", || {
        poses.newest().expect("receive").filter(|p| p.t_ns == t_ns)
    })
}

#[test]
fn slam_thread_tracks_a_flight_past_the_marker_then_degrades_and_is_lost_on_blank_frames() {
    let instance = unique_instance("slam");
    // The camera tilted 43° down, as the Bebop's virtual tilt would be to
    // keep the marker in view from 1.6 m away at 1.5 m height.
    let camera = CameraModel {
        tilt_down_deg: 43.0,
        ..CameraModel::BEBOP2_STREAM
    };
    let marker = MarkerConfig::default();
    let tracker = PoseTrackerConfig::default();
    let node = SlamNode::spawn(&instance, tracker, vec![marker.clone()], camera).expect("node");
    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let telemetry = bus
        .publisher::<TelemetryMsg>(topics::TELEMETRY)
        .expect("telemetry");
    let mut poses: Latest<Pose> = bus.subscriber(topics::POSE).expect("sub");

    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let scene = FloorScene::new(&marker, 4.0, 1.0 / 600.0, &mut rng).expect("scene");
    // 15 frames at 30 Hz, flying +x at 0.3 m/s, facing the marker (+y).
    let speed_m_s = 0.3;
    let yaw_rad = std::f64::consts::FRAC_PI_2;
    let body_at = |k: u64| {
        level_body(
            [-0.1 + speed_m_s * Tick::at_index(k).t_s(), -1.6, 1.5],
            yaw_rad,
        )
    };
    // Bebop telemetry at 5 Hz: attitude, world velocity, altitude.
    let publish_telemetry = |t_ns: u64| {
        telemetry
            .publish(TelemetryMsg {
                yaw_rad: yaw_rad as f32,
                velocity_world_m_s: [speed_m_s as f32, 0.0, 0.0],
                altitude_m: 1.5,
                flying_state: skyframe_msgs::link::FlyingState::Flying as u8,
                battery_pct: 80,
                ..TelemetryMsg::measured_at(t_ns)
            })
            .expect("publish telemetry");
    };
    let last = 15;
    for k in 0..=last {
        let t_ns = Tick::at_index(k).t_ns;
        if k % 6 == 0 {
            publish_telemetry(t_ns);
        }
        let world_from_camera = body_at(k) * camera.body_from_camera();
        let gray = scene
            .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
            .expect("render");
        publish(&frames, t_ns, 856, 480, &gray_to_bgr(&gray));
        let pose = wait_pose(&mut poses, t_ns);
        assert_eq!(pose.tracking(), Some(TrackingState::Tracking), "frame {k}");
        let truth = body_at(k);
        let t = truth.translation.vector;
        let error_m = (0..3)
            .map(|i| (pose.world_from_body_translation_m[i] - t[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        let [x, y, z, w] = pose.world_from_body_rotation_xyzw;
        let rotation = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let angle_deg = rotation.angle_to(&truth.rotation).to_degrees();
        assert!(error_m < 0.03, "frame {k}: position off by {error_m} m");
        assert!(
            angle_deg < 1.0,
            "frame {k}: rotation off by {angle_deg} deg"
        );
        let sigma_m = pose.covariance_diag[0].sqrt();
        assert!(
            sigma_m > 0.0 && sigma_m < 0.1,
            "frame {k}: sigma {sigma_m} m"
        );
    }

    // Video stops while telemetry goes on: each sample more than
    // PREDICTION_AFTER_MS after the last pose gets a dead-reckoned pose of
    // its own, at the sample's time, on the telemetry's path.
    let last_ns = Tick::at_index(last).t_ns;
    let mut predictions = 0;
    for dt_ms in [200u64, 400] {
        let t_ns = last_ns + dt_ms * 1_000_000;
        publish_telemetry(t_ns);
        let pose = wait_pose(&mut poses, t_ns);
        predictions += 1;
        let expected_x_m = -0.1 + speed_m_s * (t_ns as f64 * 1e-9);
        assert!(
            (pose.world_from_body_translation_m[0] - expected_x_m).abs() < 0.05,
            "{:?} vs x {expected_x_m}",
            pose.world_from_body_translation_m
        );
        assert_ne!(pose.tracking(), Some(TrackingState::Lost));
    }

    // Blank frames: no marker, nothing for visual odometry. Half a second
    // after the last fix the pose is dead reckoning (Degraded); after the
    // tracker's lost_after_ms it is Lost.
    let blank = vec![128u8; 856 * 480 * 3];
    let degraded_t_ns = last_ns + 500_000_000;
    publish(&frames, degraded_t_ns, 856, 480, &blank);
    let degraded = wait_pose(&mut poses, degraded_t_ns);
    assert_eq!(degraded.tracking(), Some(TrackingState::Degraded));
    let lost_t_ns = last_ns + (tracker.lost_after_ms + 100) * 1_000_000;
    publish(&frames, lost_t_ns, 856, 480, &blank);
    let lost = wait_pose(&mut poses, lost_t_ns);
    assert_eq!(lost.tracking(), Some(TrackingState::Lost));
    // A frame of the wrong size is answered Lost and counted as an error.
    let small_t_ns = lost_t_ns + 1;
    publish(&frames, small_t_ns, 4, 2, &[0u8; 24]);
    let lost = wait_pose(&mut poses, small_t_ns);
    assert_eq!(lost.tracking(), Some(TrackingState::Lost));
    let mut status: Latest<NodeStatus> = bus.subscriber(topics::SLAM_STATUS).expect("sub");
    let done = node.stop().expect("stop");
    let frames_sent = last + 1 + 3;
    assert_eq!(
        (
            done.frames_received,
            done.results_published,
            done.frame_errors
        ),
        (frames_sent, frames_sent + predictions, 1)
    );
    // Statuses published before this subscriber existed are not kept.
    assert_eq!(status.newest().expect("receive"), None);
}

/// Holds each frame until the test lets it go, and reports which frame
/// (by its first byte) it started on.
struct Gated {
    started: SyncSender<u8>,
    go: Receiver<()>,
}

impl Detector for Gated {
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        let tag = frame.bgr_bytes()?[0];
        let _ = self.started.send(tag);
        let _ = self.go.recv();
        Ok(vec![Detection {
            u0_px: 0.0,
            v0_px: 0.0,
            u1_px: 2.0,
            v1_px: 2.0,
            confidence: f64::from(tag),
        }])
    }

    fn name(&self) -> &'static str {
        "gated"
    }
}

/// A drone link stand-in: publishes one 4×4 frame a tick, its first byte
/// the tick index (mod 256), its time the tick's.
struct FrameEveryTick {
    frames: FramePublisher,
    _bus: Bus,
}

impl Node for FrameEveryTick {
    fn name(&self) -> &'static str {
        "frames"
    }

    fn step(&mut self, tick: Tick) -> Result<(), NodeError> {
        let bgr = [(tick.index % 256) as u8; 48];
        self.frames
            .publish(
                CameraFrameHeader {
                    t_ns: tick.t_ns,
                    width_px: 4,
                    height_px: 4,
                    damaged_mbs: Default::default(),
                },
                &bgr,
            )
            .map_err(|error| NodeError::new("frames", "publish", error))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Seen {
    detections_t_ns: Option<u64>,
}

impl LoopOutput for Seen {
    fn commands(&self) -> &[DroneCommandMsg] {
        &[]
    }

    fn phase(&self) -> MissionPhase {
        MissionPhase::Idle
    }

    fn finished(&self) -> bool {
        false
    }
}

/// Counts its ticks and remembers the newest detections it saw.
struct Counting {
    ticks: u64,
    seen_detections: u64,
}

impl LoopLogic for Counting {
    type Outputs = Seen;
    type Error = std::convert::Infallible;

    fn step(&mut self, inputs: &LoopInputs) -> Result<Seen, Self::Error> {
        self.ticks += 1;
        self.seen_detections += u64::from(inputs.detections.is_some());
        Ok(Seen {
            detections_t_ns: inputs.detections.map(|d| d.t_ns),
        })
    }
}

#[test]
fn the_loop_ticks_on_while_perception_is_stuck_and_stale_frames_are_counted() {
    let instance = unique_instance("stuck");
    let (started_tx, started) = mpsc::sync_channel(256);
    let (go, go_rx) = mpsc::channel();
    let node: NodeThread = PerceptionNode::spawn(
        &instance,
        Box::new(Gated {
            started: started_tx,
            go: go_rx,
        }),
        None,
    )
    .expect("node");

    let frames_bus = Bus::new(&instance, "frames").expect("bus");
    let link = FrameEveryTick {
        frames: frames_bus.frame_publisher().expect("frames"),
        _bus: frames_bus,
    };
    let loop_bus = Bus::new(&instance, "loop").expect("bus");
    let runner = LoopRunner::new(
        SimClock::new(),
        loop_bus,
        link,
        Counting {
            ticks: 0,
            seen_detections: 0,
        },
        None,
        Systemd::without_watchdog(),
    )
    .expect("runner");
    const TICKS: u64 = 300;
    let summary = runner
        .run(&RunOptions {
            max_ticks: Some(TICKS),
            watch_signals: false,
            ..RunOptions::default()
        })
        .expect("run");
    // Every tick ran although the detector never finished a frame.
    assert_eq!(summary.ticks, TICKS);
    let first = started.recv().expect("the detector took a frame");
    // The subscriber keeps the newest frame, so the node ends up with the
    // last tick's, whatever it skipped on the way.
    let last_tick_ns = Tick::at_index(TICKS - 1).t_ns;
    wait_for("the last tick's frame", || {
        (node.status().t_ns == last_tick_ns).then_some(())
    });
    let stuck = node.status();
    assert_eq!(stuck.results_published, 0);

    // Three more frames, each taken before the next is sent, while the
    // detector is still stuck on the first.
    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut status: Latest<NodeStatus> = bus.subscriber(topics::PERCEPTION_STATUS).expect("sub");
    for (k, tag) in [250u8, 251, 252].into_iter().enumerate() {
        publish(&frames, last_tick_ns + 1 + k as u64, 4, 4, &[tag; 48]);
        let want = stuck.frames_received + k as u64 + 1;
        wait_for("the frame taken", || {
            (node.status().frames_received == want).then_some(())
        });
    }
    let received = stuck.frames_received + 3;
    go.send(()).expect("release the first frame");
    // The newest frame waited behind the stuck one; it is detected next.
    assert_eq!(started.recv().expect("the waiting frame"), 252);
    assert_ne!(first, 252);
    go.send(()).expect("release it");
    let done = wait_for("results", || {
        status
            .newest()
            .expect("receive")
            .filter(|s| s.results_published == 2)
    });
    // One frame was being detected and one waited: every other frame
    // received meanwhile replaced the waiting one and was dropped.
    assert_eq!(done.frames_received, received);
    assert_eq!(done.frames_dropped, received - 2);
    assert_eq!(done.t_ns, last_tick_ns + 3);
    let last = node.stop().expect("stop");
    assert_eq!(last, done);
}

fn perception_config(instance: &str) -> skyframe_runtime::config::DaemonConfig {
    let text = format!(
        "[runtime]\ninstance = \"{instance}\"\n[backend]\nframe_every_ticks = 5\n\
         [perception]\nenabled = true\ndetector = \"cascade\"\n\
         path = \"/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml\"\n"
    );
    skyframe_runtime::config::DaemonConfig::from_toml_str(&text).expect("config")
}

#[test]
fn with_perception_enabled_the_daemon_flies_on_the_node_not_the_sim_model() {
    use skyframe_runtime::daemon::{FlyOptions, fly};
    let instance = unique_instance("fly");
    let config = perception_config(&instance);
    let (ready_tx, ready_rx) = mpsc::channel();
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let listener_instance = instance.clone();
    // Hears every Detections on the daemon's bus.
    let listener = std::thread::spawn(move || {
        let bus = Bus::new(&listener_instance, "listener").expect("bus");
        let mut detections = bus.queue::<Detections>(topics::DETECTIONS).expect("queue");
        ready_tx.send(()).expect("ready");
        let mut heard = Vec::new();
        loop {
            let done = done_rx.try_recv().is_ok();
            heard.extend(detections.drain().expect("drain"));
            if done {
                return heard;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    ready_rx.recv().expect("listener ready");
    let summary = fly(
        &config,
        &FlyOptions {
            real_time: true,
            max_ticks: Some(150),
            ..FlyOptions::default()
        },
    )
    .expect("fly");
    assert_eq!(summary.ticks, 150);
    done_tx.send(()).expect("done");
    let heard = listener.join().expect("listener");
    // The simulator's model would publish a frame's detections every tick
    // (30 Hz) with confidences like 0.9; the node publishes at most once per
    // rendered frame (every 5th tick), with the cascade's whole-number
    // confidences (merged hits).
    assert!(!heard.is_empty(), "the node published nothing");
    for pair in heard.windows(2) {
        assert!(
            pair[1].t_ns >= pair[0].t_ns + 4 * Tick::PERIOD_NS,
            "two results {} and {} ns are closer than the rendered frames",
            pair[0].t_ns,
            pair[1].t_ns
        );
    }
    for d in &heard {
        assert_eq!((d.image_width_px, d.image_height_px), (856, 480));
        assert!(
            d.boxes().iter().all(|b| b.confidence.fract() == 0.0),
            "{d:?}"
        );
    }
}

#[test]
fn lockstep_refuses_to_fly_on_nodes() {
    use skyframe_runtime::daemon::{FlyError, FlyOptions, fly};
    let config = perception_config(&unique_instance("lockstep"));
    let error = fly(&config, &FlyOptions::default()).expect_err("lockstep with a node");
    assert!(matches!(error, FlyError::LockstepWithNodes), "{error}");
}

#[test]
fn slam_frames_are_answered_or_counted_as_dropped_newest_first() {
    let instance = unique_instance("slam-drops");
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let node = SlamNode::spawn(
        &instance,
        PoseTrackerConfig::default(),
        vec![marker.clone()],
        camera,
    )
    .expect("node");
    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut poses = bus.queue::<Pose>(topics::POSE).expect("queue");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let scene = FloorScene::new(&marker, 4.0, 1.0 / 600.0, &mut rng).expect("scene");
    let world_from_camera = skyframe_slam_lite::synthetic::look_at(
        skyframe_slam_lite::nalgebra::Point3::new(0.0, -1.2, 1.5),
        skyframe_slam_lite::nalgebra::Point3::new(0.0, 0.1, 0.0),
        0.0,
    );
    let bgr = gray_to_bgr(
        &scene
            .render(&camera, &world_from_camera, 0.8, 3.0, &mut rng)
            .expect("render"),
    );
    // Each frame is sent once the node has taken the one before, as fast as
    // that goes: the tracker (marker, ORB) falls behind and frames wait.
    const FRAMES: u64 = 40;
    let mut heard = Vec::new();
    for k in 1..=FRAMES {
        publish(&frames, k * Tick::PERIOD_NS, 856, 480, &bgr);
        wait_for("the frame taken", || {
            heard.extend(poses.drain().expect("drain"));
            (node.status().frames_received == k).then_some(())
        });
    }
    let settled = wait_for("every frame answered or dropped", || {
        heard.extend(poses.drain().expect("drain"));
        let s = node.status();
        (s.results_published + s.frames_dropped == FRAMES).then_some(s)
    });
    // The last frame is never dropped: nothing newer replaced it.
    wait_for("the last pose", || {
        heard.extend(poses.drain().expect("drain"));
        heard
            .last()
            .filter(|p| p.t_ns == FRAMES * Tick::PERIOD_NS)
            .map(|_| ())
    });
    eprintln!("slam: {settled:?}");
    assert_eq!(settled.frame_errors, 0);
    assert_eq!(heard.len() as u64, settled.results_published);
    assert!(heard.windows(2).all(|w| w[0].t_ns < w[1].t_ns), "in order");
    assert!(
        heard
            .iter()
            .all(|p| p.tracking() == Some(TrackingState::Tracking))
    );
    node.stop().expect("stop");
}

/// The labelled people of one opencv-doc image (tests/data/perception).
fn labelled(file: &str) -> (std::path::PathBuf, Vec<Detection>) {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/perception/people_ground_truth.json"
    );
    let text = std::fs::read_to_string(path).expect("ground truth");
    let json: serde_json::Value = serde_json::from_str(&text).expect("json");
    let root = json["root"].as_str().expect("root");
    let item = json["items"]
        .as_array()
        .expect("items")
        .iter()
        .find(|item| item["file"] == file)
        .expect("labelled file");
    let people = item["people"]
        .as_array()
        .expect("people")
        .iter()
        .map(|b| {
            let v: Vec<f64> = b
                .as_array()
                .expect("box")
                .iter()
                .map(|x| x.as_f64().expect("number"))
                .collect();
            Detection {
                u0_px: v[0],
                v0_px: v[1],
                u1_px: v[2],
                v1_px: v[3],
                confidence: 1.0,
            }
        })
        .collect();
    (std::path::Path::new(root).join(file), people)
}

#[test]
fn the_default_hog_node_finds_real_people_exactly_as_hog_does() {
    let instance = unique_instance("hog");
    let mut section = skyframe_runtime::nodes::PerceptionSection::default();
    section.enabled = true;
    let node = PerceptionNode::spawn_from_config(&instance, &section).expect("node");
    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let mut detections: Latest<Detections> = bus.subscriber(topics::DETECTIONS).expect("sub");
    let mut hog = skyframe_perception::HogDetector::new(skyframe_perception::HogConfig::default())
        .expect("hog");
    let mut found_total = 0;
    for (k, file) in ["basketball1.png", "basketball2.png"]
        .into_iter()
        .enumerate()
    {
        let (path, people) = labelled(file);
        let frame = Frame::read_image(&path).expect("opencv-doc image");
        let (w, h) = (frame.width_px(), frame.height_px());
        let t_ns = k as u64 + 1;
        publish(&frames, t_ns, w, h, frame.bgr_bytes().expect("bytes"));
        let published = wait_for("detections", || {
            detections
                .newest()
                .expect("receive")
                .filter(|d| d.t_ns == t_ns)
        });
        // The same boxes as HOG on the frame itself (through f32).
        let direct = hog.detect(&frame).expect("detect");
        let direct_f32: Vec<[f32; 5]> = direct
            .iter()
            .map(|d| [d.u0_px, d.v0_px, d.u1_px, d.v1_px, d.confidence].map(|x| x as f32))
            .collect();
        let sent: Vec<[f32; 5]> = published
            .boxes()
            .iter()
            .map(|b| [b.u0_px, b.v0_px, b.u1_px, b.v1_px, b.confidence])
            .collect();
        assert_eq!(sent, direct_f32, "{file}");
        let counts = match_frame(&people, &boxes(&published));
        eprintln!("{file}: {counts:?}");
        found_total += counts.found;
    }
    // docs/perception.md: the default HOG finds 1 of 2 in each of these.
    assert!(found_total >= 2, "found {found_total} of 4");
    node.stop().expect("stop");
}
