//! The sim renderer's people are people to OpenCV: the Haar full-body
//! cascade the simulated and emulated flights detect with finds most of the
//! people the detector model says are visible, from viewpoints across the
//! search box, on the built-in scenes and seeded random ones.
//!
//! Measured while writing this (docs/sim.md, "The camera"): on 8 scenes × 18
//! views the cascade found 441 of 582 people (76 %; the plain cylinder
//! figures before: 83, 14 %) with 36 false positives in 144 frames; OpenCV's
//! HOG, the daemon's default for real photos, 78 (13 %; before: 1).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use skyframe_perception::{
    CascadeConfig, CascadeDetector, Detection, Detector, Frame, eval::match_frame,
};
use skyframe_sim::Scene;
use skyframe_sim::camera::{CameraPose, Intrinsics};

/// The detector model's boxes of the people it says are visible.
fn labels(scene: &Scene, pose: &CameraPose) -> Vec<Detection> {
    skyframe_sim::truth::true_detections(scene, &Intrinsics::BEBOP2, pose)
        .boxes()
        .iter()
        .map(Detection::from)
        .collect()
}

/// Viewpoints across the search box (3 × 3 × 2, inset from its walls), each
/// facing the group as the yaw servo would.
fn views(scene: &Scene) -> Vec<CameraPose> {
    let b = scene.search_box;
    let at = |axis: usize, f: f64| b.min_m[axis] + (b.max_m[axis] - b.min_m[axis]) * f;
    let mut poses = Vec::new();
    for fx in [0.1, 0.5, 0.9] {
        for fy in [0.1, 0.5, 0.9] {
            for fz in [0.2, 0.8] {
                let p = [at(0, fx), at(1, fy), at(2, fz)];
                poses.push(CameraPose {
                    position_world_m: p,
                    yaw_rad: scene.yaw_towards_subjects_rad(p),
                    tilt_rad: 0.0,
                });
            }
        }
    }
    poses
}

#[test]
fn the_full_body_cascade_finds_most_rendered_people() {
    let mut cascade = CascadeDetector::new(CascadeConfig {
        path: format!(
            "{}/haarcascade_fullbody.xml",
            skyframe_perception::cascade::HAAR_DIR
        )
        .into(),
        ..CascadeConfig::default()
    })
    .unwrap();
    let mut scenes = vec![
        Scene::builtin("three-people").unwrap(),
        Scene::builtin("five-people").unwrap(),
    ];
    for seed in 1..=4 {
        scenes.push(skyframe_sim::study::random_scene(seed).unwrap());
    }
    let (mut people, mut found, mut false_positives, mut frames) = (0, 0, 0, 0);
    for scene in &scenes {
        let (mut scene_people, mut scene_found) = (0, 0);
        for pose in views(scene) {
            let rendered = skyframe_sim::render::render(scene, &pose, &Intrinsics::BEBOP2, 0);
            let frame = Frame::from_camera_frame(&rendered).unwrap();
            let counts = match_frame(&labels(scene, &pose), &cascade.detect(&frame).unwrap());
            scene_people += counts.people;
            scene_found += counts.found;
            false_positives += counts.false_positives;
            frames += 1;
        }
        eprintln!("{}: found {scene_found} of {scene_people}", scene.name);
        // Every scene, not only the sum: a figure the cascade misses from
        // most of one scene's views would leave its missions blind (five
        // people standing close, partly hiding each other, are the hardest:
        // 46 of 88).
        assert!(
            scene_found * 10 >= 4 * scene_people,
            "{}: found {scene_found} of {scene_people}",
            scene.name
        );
        people += scene_people;
        found += scene_found;
    }
    eprintln!(
        "all: found {found} of {people}, {false_positives} false positives in {frames} frames"
    );
    assert!(
        found * 100 >= 65 * people,
        "found {found} of {people} rendered people"
    );
    assert!(
        false_positives * 2 <= frames,
        "{false_positives} false positives in {frames} frames"
    );
}
