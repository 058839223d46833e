//! The sim renderer's ArUco marker against OpenCV: its bits are OpenCV's
//! DICT_4X4_50 (every id, cell by cell, against `drawMarker`), and
//! slam-lite's `MarkerLocator` on a rendered sim frame finds the scene's
//! marker id at the sim camera's true pose (the sim's camera frame and
//! slam-lite's are both OpenCV's: x right, y down, z forward); the slam node
//! on sim frames along a path inside the three-people search box tracks the
//! sim's true pose.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use opencv::aruco;
use opencv::core::{self, Mat};
use opencv::prelude::*;
use skyframe_msgs::{CameraFrameHeader, Pose, TelemetryMsg, Tick, TrackingState, topics};
use skyframe_runtime::bus::{Bus, Latest};
use skyframe_runtime::nodes::SlamNode;
use skyframe_sim::Scene;
use skyframe_sim::camera::{CameraPose, Intrinsics};
use skyframe_sim::render::{ARUCO_4X4_50_BITS, render};
use skyframe_slam_lite::nalgebra::{
    Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use skyframe_slam_lite::{
    ArucoDictionary, CameraModel, MarkerConfig, MarkerLocator, PoseTrackerConfig,
};

/// OpenCV's inner 4×4 bits of `id`, row-major, top-left cell in the MSB.
fn opencv_bits(dictionary: &core::Ptr<aruco::Dictionary>, id: i32) -> u16 {
    // One pixel per cell: 4 bits and a one-cell border on each side.
    let mut image = Mat::default();
    aruco::draw_marker(dictionary, id, 6, &mut image, 1).expect("drawMarker");
    let mut bits = 0u16;
    for row in 0..6 {
        for col in 0..6 {
            let value = *image.at_2d::<u8>(row, col).expect("pixel");
            let inner = (1..=4).contains(&row) && (1..=4).contains(&col);
            if !inner {
                assert_eq!(value, 0, "id {id}: border cell ({row}, {col}) not black");
            } else if value > 127 {
                bits |= 1 << (15 - ((row - 1) * 4 + (col - 1)));
            }
        }
    }
    bits
}

#[test]
fn sim_marker_bits_are_opencv_dict_4x4_50() {
    let dictionary = ArucoDictionary::DEFAULT.load().expect("dictionary");
    assert_eq!(ArucoDictionary::DEFAULT.size(), 50);
    let opencv: Vec<u16> = (0..50).map(|id| opencv_bits(&dictionary, id)).collect();
    let table: Vec<String> = opencv.iter().map(|b| format!("0x{b:04x}")).collect();
    assert_eq!(
        ARUCO_4X4_50_BITS.to_vec(),
        opencv,
        "OpenCV's table: [{}]",
        table.join(", ")
    );
}

/// `world_from_camera` (OpenCV camera axes) of a sim camera pose.
fn world_from_camera(pose: &CameraPose) -> Isometry3<f64> {
    let column = |axis: [f64; 3]| Vector3::from(pose.world_from_camera_dir(axis));
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        column([1.0, 0.0, 0.0]),
        column([0.0, 1.0, 0.0]),
        column([0.0, 0.0, 1.0]),
    ]));
    let [x, y, z] = pose.position_world_m;
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

fn bgr_mat(frame: &skyframe_msgs::link::CameraFrame) -> Mat {
    let flat = Mat::from_slice(&frame.bgr).expect("mat");
    flat.reshape(3, frame.height_px as i32)
        .expect("reshape")
        .try_clone()
        .expect("clone")
}

#[test]
fn marker_locator_finds_the_sim_marker_at_the_sim_camera_pose() {
    let scene = Scene::builtin("three-people").expect("scene");
    let k = Intrinsics::BEBOP2;
    let marker = marker_config(&scene.marker);
    let mut worst = (0.0f64, 0.0f64);
    // Views from the part of the search box that sees the marker, level and
    // tilted, looking along +y and turned a little.
    for (position, yaw_deg, tilt_deg) in [
        ([0.0, -0.5, 0.9], 90.0, 0.0),
        ([-0.8, 0.0, 0.8], 80.0, 0.0),
        ([0.6, -0.75, 1.1], 100.0, 0.0),
        ([0.0, 0.5, 1.5], 90.0, -20.0),
    ] {
        let pose = CameraPose {
            position_world_m: position,
            yaw_rad: f64::to_radians(yaw_deg),
            tilt_rad: f64::to_radians(tilt_deg),
        };
        let camera = CameraModel {
            tilt_down_deg: -tilt_deg,
            ..CameraModel::BEBOP2_STREAM
        };
        let locator = MarkerLocator::new(marker.clone(), camera).expect("locator");
        let frame = render(&scene, &pose, &k, 0);
        let fix = locator
            .locate(&bgr_mat(&frame))
            .expect("locate")
            .unwrap_or_else(|| panic!("no marker {} seen from {position:?}", marker.id));
        let truth = world_from_camera(&pose);
        let error_m = (fix.world_from_camera.translation.vector - truth.translation.vector).norm();
        let error_deg = fix
            .world_from_camera
            .rotation
            .angle_to(&truth.rotation)
            .to_degrees();
        eprintln!(
            "view {position:?} yaw {yaw_deg} tilt {tilt_deg}: position error {:.1} cm, \
             rotation error {error_deg:.2} deg, reprojection {:.2} px",
            100.0 * error_m,
            fix.reprojection_rms_px
        );
        worst = (worst.0.max(error_m), worst.1.max(error_deg));
        // The body pose undoes the camera's extrinsics: level, the sim's yaw.
        let body_yaw = fix.world_from_body.rotation.euler_angles().2;
        assert!(
            (body_yaw - pose.yaw_rad).abs().to_degrees() < 1.0,
            "body yaw {body_yaw}"
        );
    }
    eprintln!("worst: {:.1} cm, {:.2} deg", 100.0 * worst.0, worst.1);
    assert!(worst.0 < 0.05, "worst position error {} m", worst.0);
    assert!(worst.1 < 1.0, "worst rotation error {} deg", worst.1);
}

/// Waits (yielding the CPU) for the node's pose of the frame at `t_ns`. The
/// bound only turns a hang into a failure; nothing asserts how long it took.
fn wait_pose(poses: &mut Latest<Pose>, t_ns: u64) -> Pose {
    for _ in 0..60_000 {
        if let Some(pose) = poses.newest().expect("receive").filter(|p| p.t_ns == t_ns) {
            return pose;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    panic!("gave up waiting for the pose of frame {t_ns}");
}

#[test]
fn slam_node_tracks_sim_frames_along_a_path_in_the_search_box() {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let instance = format!(
        "test-sim-marker-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    );
    let scene = Scene::builtin("three-people").expect("scene");
    let marker = marker_config(&scene.marker);
    // The marker is 2.9-3.4 m away on this path: the default 2.5 m bound is
    // for the 0.20 m default marker; the scene's 0.45 m one is as many pixels
    // wide at 2.25 times that distance.
    let tracker = PoseTrackerConfig {
        marker_max_distance_m: 4.5,
        ..PoseTrackerConfig::default()
    };
    let node = SlamNode::spawn(&instance, tracker, vec![marker], CameraModel::BEBOP2_STREAM)
        .expect("node");
    let bus = Bus::new(&instance, "test").expect("bus");
    let frames = bus.frame_publisher().expect("frames");
    let telemetry = bus
        .publisher::<TelemetryMsg>(topics::TELEMETRY)
        .expect("telemetry");
    let mut poses: Latest<Pose> = bus.subscriber(topics::POSE).expect("sub");

    // 2 s at 30 Hz inside the search box, level, facing the people (+y):
    // 0.3 m/s along +x while climbing 0.1 m/s.
    let velocity_m_s = [0.3, 0.0, 0.1];
    let start_m = [-0.3, -0.5, 0.9];
    let yaw_rad = std::f64::consts::FRAC_PI_2;
    let frame_count = 60u64;
    let mut errors_m = Vec::new();
    for k in 0..frame_count {
        let tick = Tick::at_index(k);
        let position_m: [f64; 3] =
            std::array::from_fn(|i| start_m[i] + velocity_m_s[i] * tick.t_s());
        if k % 6 == 0 {
            // Bebop telemetry at 5 Hz: attitude, world velocity, altitude.
            telemetry
                .publish(TelemetryMsg {
                    yaw_rad: yaw_rad as f32,
                    velocity_world_m_s: velocity_m_s.map(|v| v as f32),
                    altitude_m: position_m[2] as f32,
                    flying_state: skyframe_msgs::link::FlyingState::Flying as u8,
                    battery_pct: 80,
                    ..TelemetryMsg::measured_at(tick.t_ns)
                })
                .expect("publish telemetry");
        }
        let camera_pose = CameraPose {
            position_world_m: position_m,
            yaw_rad,
            tilt_rad: 0.0,
        };
        let frame = render(&scene, &camera_pose, &Intrinsics::BEBOP2, tick.t_ns);
        frames
            .publish(
                CameraFrameHeader {
                    t_ns: tick.t_ns,
                    width_px: frame.width_px,
                    height_px: frame.height_px,
                    damaged_mbs: Default::default(),
                },
                &frame.bgr,
            )
            .expect("publish frame");
        let pose = wait_pose(&mut poses, tick.t_ns);
        if pose.tracking() != Some(TrackingState::Tracking) {
            eprintln!("frame {k}: {:?}", pose.tracking());
            continue;
        }
        let error_m = (0..3)
            .map(|i| (pose.world_from_body_translation_m[i] - position_m[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        errors_m.push(error_m);
    }
    errors_m.sort_by(f64::total_cmp);
    let within = errors_m.iter().filter(|&&e| e < 0.05).count();
    let median_m = errors_m
        .get(errors_m.len() / 2)
        .copied()
        .unwrap_or(f64::NAN);
    let worst_m = errors_m.last().copied().unwrap_or(f64::NAN);
    eprintln!(
        "{} of {frame_count} frames Tracking, {within} within 5 cm; position error \
         median {:.1} cm, worst {:.1} cm",
        errors_m.len(),
        100.0 * median_m,
        100.0 * worst_m
    );
    assert!(
        within * 10 >= frame_count as usize * 9,
        "{within} of {frame_count} frames Tracking within 5 cm"
    );
    assert!(worst_m < 0.10, "worst Tracking position error {worst_m} m");
    let done = node.stop().expect("stop");
    assert_eq!(done.results_published, frame_count);
}

/// slam-lite's config for one sim scene marker (floor or board).
fn marker_config(m: &skyframe_sim::scene::Marker) -> MarkerConfig {
    let (axes, centre) = m.world_from_marker();
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::from(axes[0]),
        Vector3::from(axes[1]),
        Vector3::from(axes[2]),
    ]));
    MarkerConfig {
        id: m.id as i32,
        size_m: m.size_m,
        world_from_marker: Isometry3::from_parts(
            Translation3::new(centre[0], centre[1], centre[2]),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
        ..MarkerConfig::default()
    }
}

/// three-people's wall marker from 45 views over the whole search box
/// (level, facing the people): seen from 44 (the 45th, low at (0.75, 0.75,
/// 0.8) m, has the middle person's head against the quiet zone's lower
/// edge; with the plain cylinder figures before 2026-12-25 all 45 saw
/// it), its centre's bearing and
/// range good to a few centimetres (measured worst 4.5 cm), while the full
/// pose from it is off by decimetres (worst 56.3 cm) (a far, nearly fronto-parallel marker's rotation is its weak
/// part) — why slam-lite fuses such a fix as a landmark (docs/slam-lite.md).
#[test]
fn the_wall_marker_is_seen_from_the_whole_box_and_its_centre_is_what_it_measures_well() {
    let scene = Scene::builtin("three-people").expect("scene");
    let markers: Vec<MarkerConfig> = scene.markers().map(marker_config).collect();
    // The wall marker is id 1 (the take-off marker, id 2, is upright too).
    let wall_index = scene
        .markers()
        .position(|m| m.id == 1 && !m.on_floor())
        .expect("three-people has a wall marker");
    let k = Intrinsics::BEBOP2;
    let locator =
        MarkerLocator::with_markers(markers.clone(), CameraModel::BEBOP2_STREAM).expect("locator");
    let wall = &markers[wall_index];
    let (mut seen, mut total) = (0, 0);
    let (mut worst_centre_m, mut worst_pose_m) = (0.0f64, 0.0f64);
    let b = scene.search_box;
    for fx in [0.0, 0.25, 0.5, 0.75, 1.0] {
        for fy in [0.0, 0.5, 1.0] {
            for fz in [0.0, 0.5, 1.0] {
                total += 1;
                let position = [
                    b.min_m[0] + fx * (b.max_m[0] - b.min_m[0]),
                    b.min_m[1] + fy * (b.max_m[1] - b.min_m[1]),
                    b.min_m[2] + fz * (b.max_m[2] - b.min_m[2]),
                ];
                let pose = CameraPose {
                    position_world_m: position,
                    yaw_rad: scene.yaw_towards_subjects_rad(position),
                    tilt_rad: 0.0,
                };
                let frame = render(&scene, &pose, &k, 0);
                let fixes = locator.locate_all(&bgr_mat(&frame)).expect("locate");
                let Some(fix) = fixes.iter().find(|f| f.marker_index == wall_index) else {
                    eprintln!("{position:?}: wall marker not seen");
                    continue;
                };
                seen += 1;
                let truth = world_from_camera(&pose);
                // The centre in the camera, from the truth, against the fix's.
                let centre_camera_m = truth.inverse()
                    * skyframe_slam_lite::nalgebra::Point3::from(
                        wall.world_from_marker.translation.vector,
                    );
                let centre_error_m =
                    (fix.camera_from_marker.translation.vector - centre_camera_m.coords).norm();
                let pose_error_m =
                    (fix.world_from_camera.translation.vector - truth.translation.vector).norm();
                worst_centre_m = worst_centre_m.max(centre_error_m);
                worst_pose_m = worst_pose_m.max(pose_error_m);
            }
        }
    }
    eprintln!(
        "wall marker seen from {seen} of {total} views; worst centre error {:.1} cm, \
         worst pose position error {:.1} cm",
        100.0 * worst_centre_m,
        100.0 * worst_pose_m
    );
    assert!(seen + 1 >= total, "seen from {seen} of {total}");
    assert!(worst_centre_m < 0.08, "centre off by {worst_centre_m} m");
    assert!(
        worst_pose_m > 3.0 * worst_centre_m,
        "the pose ({worst_pose_m} m) should be far worse than the centre ({worst_centre_m} m)"
    );
}
