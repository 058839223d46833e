//! Pose updates per second on one 856×480 frame of the synthetic room:
//! the marker alone (`MarkerLocator::locate`), VO alone
//! (`VisualOdometry::process` against an initialised map, marker not
//! passed), and the whole `PoseTracker::track` (marker + VO + filter) on a
//! BGR frame with the marker in view: before VO has initialised (marker
//! searched every frame), and with VO good and the marker searched every
//! third frame. Run:
//! `cargo bench -p skyframe-slam-lite --bench track -- --warm-up-time 1 --measurement-time 3`.

use criterion::{Criterion, criterion_group, criterion_main};
use opencv::core::Mat;
use opencv::imgproc;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_slam_lite::nalgebra::{Isometry3, Point3, Vector3};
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

criterion_group!(benches, bench_track, bench_track_vo_good);
criterion_main!(benches);
