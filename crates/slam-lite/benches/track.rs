//! Pose updates per second on one 856×480 frame of the synthetic room:
//! the marker alone (`MarkerLocator::locate`), VO alone
//! (`VisualOdometry::process` against an initialised map, marker not
//! passed), and the whole `PoseTracker::track` (marker + VO + filter) on a
//! BGR frame with the marker in view: before VO has initialised (marker
//! searched every frame), and with VO good and the marker searched every
//! third frame. The local bundle adjustment a keyframe runs: `ba::bundle_adjust`
//! alone on a problem of the size the VO test path gives (9 keyframes, 5
//! free, 1800 observations), and a whole 41-frame VO pass with and without
//! it (marker fixes located beforehand), whose difference over the pass's
//! keyframes is the adjustment's share. Run:
//! `cargo bench -p skyframe-slam-lite --bench track -- --warm-up-time 1 --measurement-time 3`.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::core::Mat;
use opencv::imgproc;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_slam_lite::ba::{self, BaObservation, BaPose, BaSettings, Intrinsics};
use skyframe_slam_lite::nalgebra::{
    Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use skyframe_slam_lite::synthetic::{RoomScene, look_at};
use skyframe_slam_lite::{
    CameraModel, MarkerConfig, MarkerLocator, PoseTracker, PoseTrackerConfig, VisualOdometry,
    VoConfig,
};

/// The VO test path: along +x, 1.6 m from the marker's row, looking across and down.
fn path_pose(s_m: f64) -> Isometry3<f64> {
    let eye = Point3::new(-0.9 + s_m, -1.6, 1.3 + 0.1 * (s_m * 2.0).sin());
    let yaw = 0.25 * (s_m * 1.7).sin();
    let target = eye + Vector3::new(yaw.sin(), yaw.cos(), -0.75);
    look_at(eye, target, 3.0 * (s_m * 2.3).sin())
}

fn bench_track(c: &mut Criterion) {
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).expect("scene");
    let frames: Vec<Mat> = (0..=20)
        .map(|i| {
            scene
                .render(&camera, &path_pose(f64::from(i) * 0.04), 0.8, 3.0, &mut rng)
                .expect("render")
        })
        .collect();
    let locator = MarkerLocator::new(marker.clone(), camera).expect("locator");
    let mut vo = VisualOdometry::new(VoConfig::default(), camera).expect("vo");
    for frame in &frames[..20] {
        let fix = locator
            .locate(frame)
            .expect("locate")
            .map(|f| f.world_from_camera);
        vo.process(frame, fix, None).expect("vo");
    }
    assert!(vo.is_tracking(), "VO must be initialised before the bench");
    let last = &frames[20];
    assert!(locator.locate(last).expect("locate").is_some());

    c.bench_function("marker_only_locate_856x480", |b| {
        b.iter(|| locator.locate(last).expect("locate"))
    });
    c.bench_function("vo_only_process_856x480", |b| {
        b.iter(|| vo.process(last, None, None).expect("vo"))
    });

    let mut bgr = Mat::default();
    imgproc::cvt_color(last, &mut bgr, imgproc::COLOR_GRAY2BGR, 0).expect("bgr");
    let mut tracker =
        PoseTracker::new(PoseTrackerConfig::default(), camera, marker).expect("tracker");
    let mut t_ns = 0u64;
    c.bench_function("tracker_track_bgr_856x480", |b| {
        b.iter(|| {
            t_ns += 33_333_333;
            tracker.track(t_ns, &bgr).expect("track")
        })
    });
}

/// The tracker once VO is good, searching the marker on every third frame
/// (`marker_search_interval_frames = 3`).
fn bench_track_vo_good(c: &mut Criterion) {
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).expect("scene");
    let config = PoseTrackerConfig {
        marker_search_interval_frames: 3,
        ..PoseTrackerConfig::default()
    };
    let mut tracker = PoseTracker::new(config, camera, marker).expect("tracker");
    let mut t_ns = 0u64;
    let mut last = Mat::default();
    for i in 0..=20 {
        let gray = scene
            .render(&camera, &path_pose(f64::from(i) * 0.04), 0.8, 3.0, &mut rng)
            .expect("render");
        imgproc::cvt_color(&gray, &mut last, imgproc::COLOR_GRAY2BGR, 0).expect("bgr");
        t_ns += 33_333_333;
        tracker.track(t_ns, &last).expect("track");
    }
    c.bench_function("tracker_track_bgr_856x480_vo_good_marker_every_3rd", |b| {
        b.iter(|| {
            t_ns += 33_333_333;
            tracker.track(t_ns, &last).expect("track")
        })
    });
}

/// 9 keyframes 0.24 m apart along x looking along +z (the 4 oldest fixed),
/// 450 points 2–5 m ahead each seen by 4 consecutive keyframes with
/// ±0.8 px of deterministic noise, the free poses nudged by 1 cm / 0.3°.
fn bench_bundle_adjustment(c: &mut Criterion) {
    let k = Intrinsics::of(&CameraModel::BEBOP2_STREAM);
    let truth: Vec<Isometry3<f64>> = (0..9)
        .map(|i| {
            Isometry3::from_parts(
                Translation3::new(0.24 * f64::from(i), 0.0, 0.0),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.02 * f64::from(i), 0.0)),
            )
            .inverse()
        })
        .collect();
    let mut points = Vec::new();
    let mut observations = Vec::new();
    for j in 0..450usize {
        let f = j as f64;
        let first = j % 6;
        let point = Point3::new(
            0.24 * first as f64 - 1.2 + (f * 0.37) % 2.4,
            -0.9 + (f * 0.53) % 1.8,
            2.0 + (f * 0.71) % 3.0,
        );
        for (n, pose) in truth.iter().enumerate().skip(first).take(4) {
            let p = pose * point;
            let noise = 0.8 * ((f * 12.9898 + n as f64 * 78.233).sin() * 43_758.545).fract();
            observations.push(BaObservation {
                pose: n,
                point: j,
                observed_px: Vector2::new(
                    k.fx_px * p.x / p.z + k.cx_px + noise,
                    k.fy_px * p.y / p.z + k.cy_px - noise,
                ),
            });
        }
        points.push(point);
    }
    let nudge = Isometry3::from_parts(
        Translation3::new(0.01, -0.005, 0.008),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.003, -0.004, 0.002)),
    );
    let poses: Vec<BaPose> = truth
        .iter()
        .enumerate()
        .map(|(i, pose)| BaPose {
            camera_from_world: if i < 4 { *pose } else { nudge * pose },
            fixed: i < 4,
        })
        .collect();
    let settings = BaSettings {
        max_iterations: VoConfig::default().ba_max_iterations,
        huber_px: VoConfig::default().ba_huber_px,
        min_depth_m: 0.05,
    };
    c.bench_function("ba_bundle_adjust_9_keyframes_1800_observations", |b| {
        b.iter(|| {
            let mut poses = poses.clone();
            let mut points = points.clone();
            ba::bundle_adjust(&k, &mut poses, &mut points, &observations, &settings)
        })
    });

    // A whole VO pass, marker for the first 1.2 m, with and without BA.
    let camera = CameraModel::BEBOP2_STREAM;
    let marker = MarkerConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).expect("scene");
    let locator = MarkerLocator::new(marker, camera).expect("locator");
    let frames: Vec<(Mat, Option<Isometry3<f64>>)> = (0..=40)
        .map(|i| {
            let s_m = f64::from(i) * 0.04;
            let frame = scene
                .render(&camera, &path_pose(s_m), 0.8, 3.0, &mut rng)
                .expect("render");
            let fix = if s_m <= 1.2 {
                locator
                    .locate(&frame)
                    .expect("locate")
                    .map(|f| f.world_from_camera)
            } else {
                None
            };
            (frame, fix)
        })
        .collect();
    let mut group = c.benchmark_group("vo_pass_41_frames");
    group.sample_size(10);
    for (name, window) in [
        ("ba_on", VoConfig::default().ba_window_keyframes),
        ("ba_off", 0),
    ] {
        let config = VoConfig {
            ba_window_keyframes: window,
            ..VoConfig::default()
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut vo = VisualOdometry::new(config, camera).expect("vo");
                for (frame, fix) in &frames {
                    vo.process(frame, *fix, None).expect("vo");
                }
                vo.is_tracking()
            })
        });
    }
    group.finish();
}

criterion_group!(
    benches,
    bench_track,
    bench_track_vo_good,
    bench_bundle_adjustment
);
criterion_main!(benches);
