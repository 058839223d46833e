//! Simulated sensors: the person detector and the marker-based pose.
//!
//! Contract:
//! - `project_people` gives each person's true, unclipped image box: the
//!   person is a vertical cylinder (floor disc of the person's width, up to the
//!   person's height), sampled on its top and bottom rims; a person any part
//!   of whose outline is behind the camera's near plane is not projected.
//! - `detect` turns those boxes into detections, in this fixed order:
//!   occlusion (nearest first: a box covered by nearer ones by at least
//!   `occlusion_merge_fraction` of its area is merged into the nearest
//!   occluder, from `occlusion_drop_fraction` it is dropped), visibility (less
//!   than `min_visible_fraction` of the box inside the image: not detected),
//!   then, with noise on, a miss with `miss_probability`, Gaussian jitter of
//!   each edge (σ = `edge_jitter_px` + `edge_jitter_fraction` · box size), then
//!   clipping to the image (slivers under `MIN_BOX_SIDE_PX` dropped), and at most one false positive per frame with
//!   `false_positive_rate`. With noise off the result is exact and draws
//!   nothing from the RNG. Track ids are the person's index + 1 (0 for false
//!   positives); boxes come out in person order, false positives last.
//! - `marker_pose` is the true pose plus white Gaussian noise.
//!   All randomness comes from the caller's `ChaCha8Rng`, in a fixed order.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use skyframe_msgs::{DetectionBox, Detections, MAX_DETECTIONS};

use skyframe_viewpoint::people::{StandingPerson, clip_box, occlude, person_box, visible_fraction};

use crate::camera::{CameraPose, Intrinsics};
use crate::scene::{DetectorConfig, NoiseConfig, Person};
use skyframe_mission::observer::PoseSample;

pub use skyframe_viewpoint::people::MIN_BOX_SIDE_PX;

/// A person's true image box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonView {
    /// Index into the scene's people.
    pub index: usize,
    /// [u0, v0, u1, v1], unclipped, pixels.
    pub box_px: [f64; 4],
    /// Horizontal distance from the camera to the person's axis, m.
    pub distance_m: f64,
}

/// True boxes of every person in front of the camera, in person order.
pub fn project_people(
    people: &[Person],
    pose: &CameraPose,
    intrinsics: &Intrinsics,
) -> Vec<PersonView> {
    people
        .iter()
        .enumerate()
        .filter_map(|(index, person)| {
            let standing = StandingPerson {
                floor_m: person.position_m,
                radius_m: 0.5 * person.width_m,
                height_m: person.height_m,
            };
            let box_px = person_box(&standing, pose, intrinsics)?;
            let dx = person.position_m[0] - pose.position_world_m[0];
            let dy = person.position_m[1] - pose.position_world_m[1];
            Some(PersonView {
                index,
                box_px,
                distance_m: dx.hypot(dy),
            })
        })
        .collect()
}

/// A probability usable by `random_bool` whatever the (unvalidated) config says.
fn probability(p: f64) -> f64 {
    if p.is_finite() {
        p.clamp(0.0, 1.0)
    } else {
        0.0
    }
}

/// The simulated detector on one frame.
pub fn detect(
    views: &[PersonView],
    intrinsics: &Intrinsics,
    detector: &DetectorConfig,
    noise: &NoiseConfig,
    rng: &mut ChaCha8Rng,
    t_ns: u64,
) -> Detections {
    let width = f64::from(intrinsics.width_px);
    let height = f64::from(intrinsics.height_px);

    // Occlusion, nearest first (the viewpoint model's rule).
    let boxes: Vec<[f64; 4]> = views.iter().map(|v| v.box_px).collect();
    let distances: Vec<f64> = views.iter().map(|v| v.distance_m).collect();
    let seen = occlude(&boxes, &distances, detector);

    let mut out = Detections {
        t_ns,
        image_width_px: intrinsics.width_px,
        image_height_px: intrinsics.height_px,
        ..Default::default()
    };
    let mut push = |b: [f64; 4], confidence: f32, track_id: u32| {
        let n = out.count as usize;
        if n < MAX_DETECTIONS {
            out.boxes[n] = DetectionBox {
                u0_px: b[0] as f32,
                v0_px: b[1] as f32,
                u1_px: b[2] as f32,
                v1_px: b[3] as f32,
                confidence,
                track_id,
            };
            out.count += 1;
        }
    };
    for (i, view) in views.iter().enumerate() {
        let Some(b) = seen[i] else { continue };
        let visible = visible_fraction(b, intrinsics);
        if visible < detector.min_visible_fraction {
            continue;
        }
        let mut b = b;
        let mut confidence = 0.9_f32;
        if noise.enabled {
            let missed = rng.random_bool(probability(noise.miss_probability));
            let size = [b[2] - b[0], b[3] - b[1], b[2] - b[0], b[3] - b[1]];
            let jitter: [f64; 4] = std::array::from_fn(|k| {
                let z: f64 = rng.sample(StandardNormal);
                z * (noise.edge_jitter_px + noise.edge_jitter_fraction * size[k])
            });
            let c: f64 = rng.random_range(0.6..0.99);
            if missed {
                continue;
            }
            b = std::array::from_fn(|k| b[k] + jitter[k]);
            // Jitter never turns a box inside out.
            if b[2] < b[0] + 1.0 {
                let mid = 0.5 * (b[0] + b[2]);
                b[0] = mid - 0.5;
                b[2] = mid + 0.5;
            }
            if b[3] < b[1] + 1.0 {
                let mid = 0.5 * (b[1] + b[3]);
                b[1] = mid - 0.5;
                b[3] = mid + 0.5;
            }
            confidence = c as f32;
        }
        // A sliver at the border is no detection (and no degenerate Gaussian downstream).
        let Some(clipped) = clip_box(b, intrinsics) else {
            continue;
        };
        push(clipped, confidence, view.index as u32 + 1);
    }
    if noise.enabled && rng.random_bool(probability(noise.false_positive_rate)) {
        let w: f64 = rng.random_range(30.0..120.0);
        let aspect: f64 = rng.random_range(1.5..3.0);
        let h = (w * aspect).min(height);
        let u0: f64 = rng.random_range(0.0..(width - w));
        let v0: f64 = rng.random_range(0.0..(height - h).max(1.0));
        let c: f64 = rng.random_range(0.3..0.6);
        push([u0, v0, u0 + w, (v0 + h).min(height)], c as f32, 0);
    }
    out
}

/// The true pose plus white Gaussian noise (exact with noise off).
pub fn marker_pose(
    true_position_m: [f64; 3],
    true_yaw_rad: f64,
    noise: &NoiseConfig,
    rng: &mut ChaCha8Rng,
    t_ns: u64,
) -> PoseSample {
    if !noise.enabled {
        return PoseSample {
            t_ns,
            position_m: true_position_m,
            yaw_rad: true_yaw_rad,
        };
    }
    let n: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
    PoseSample {
        t_ns,
        position_m: std::array::from_fn(|d| {
            true_position_m[d] + noise.pose_position_sigma_m * n[d]
        }),
        yaw_rad: true_yaw_rad + noise.pose_yaw_sigma_deg.to_radians() * n[3],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn person(x: f64, y: f64) -> Person {
        Person {
            position_m: [x, y],
            height_m: 1.7,
            width_m: 0.4,
        }
    }

    fn facing_y(x: f64) -> CameraPose {
        CameraPose {
            position_world_m: [x, 0.0, 1.2],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            tilt_rad: 0.0,
        }
    }

    #[test]
    fn a_person_ahead_projects_to_the_expected_box() {
        let k = Intrinsics::BEBOP2;
        let views = project_people(&[person(0.0, 3.0)], &facing_y(0.0), &k);
        assert_eq!(views.len(), 1);
        let b = views[0].box_px;
        // Top of the head at the near rim (depth 2.8 m), 0.5 m above the camera.
        let v_top = k.cy_px - k.fy_px * 0.5 / 2.8;
        let v_bottom = k.cy_px + k.fy_px * 1.2 / 2.8;
        assert!(
            (b[1] - v_top).abs() < 1e-9 && (b[3] - v_bottom).abs() < 1e-9,
            "{b:?}"
        );
        // Symmetric about the principal point, about width·fx/depth wide.
        assert!(((b[0] + b[2]) * 0.5 - k.cx_px).abs() < 1e-9);
        let w = b[2] - b[0];
        assert!((w - 0.4 * k.fx_px / 3.0).abs() < 5.0, "{w}");
        assert!((views[0].distance_m - 3.0).abs() < 1e-12);
    }

    #[test]
    fn people_behind_the_camera_are_not_projected() {
        let views = project_people(
            &[person(0.0, -3.0), person(0.0, 3.0)],
            &facing_y(0.0),
            &Intrinsics::BEBOP2,
        );
        assert_eq!(views.len(), 1);
        assert_eq!(views[0].index, 1);
    }

    fn exact(views: &[PersonView]) -> Detections {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        detect(
            views,
            &Intrinsics::BEBOP2,
            &DetectorConfig::default(),
            &NoiseConfig::off(),
            &mut rng,
            7,
        )
    }

    #[test]
    fn detections_are_clipped_at_the_frame_edges() {
        let k = Intrinsics::BEBOP2;
        // Half the box beyond the right edge: detected, clipped to the image.
        let views = [PersonView {
            index: 0,
            box_px: [800.0, 100.0, 900.0, 400.0],
            distance_m: 3.0,
        }];
        let d = exact(&views);
        assert_eq!(d.count, 1);
        let b = d.boxes()[0];
        assert_eq!(
            (b.u0_px, b.u1_px, b.v0_px, b.v1_px),
            (800.0, k.width_px as f32, 100.0, 400.0)
        );
        assert_eq!(b.track_id, 1);
        // Only 10 % inside: not detected; fully outside: not detected.
        let views = [
            PersonView {
                index: 0,
                box_px: [846.0, 100.0, 946.0, 400.0],
                distance_m: 3.0,
            },
            PersonView {
                index: 1,
                box_px: [-300.0, 100.0, -200.0, 400.0],
                distance_m: 3.0,
            },
        ];
        assert_eq!(exact(&views).count, 0);
    }

    #[test]
    fn occluded_people_are_merged_or_dropped() {
        let near = PersonView {
            index: 0,
            box_px: [100.0, 100.0, 200.0, 400.0],
            distance_m: 2.0,
        };
        // 50 % covered: merged into the nearer box.
        let half = PersonView {
            index: 1,
            box_px: [150.0, 100.0, 250.0, 400.0],
            distance_m: 3.0,
        };
        let d = exact(&[near, half]);
        assert_eq!(d.count, 1);
        assert_eq!((d.boxes()[0].u0_px, d.boxes()[0].u1_px), (100.0, 250.0));
        // 90 % covered: dropped, the nearer box unchanged.
        let hidden = PersonView {
            index: 1,
            box_px: [110.0, 100.0, 210.0, 400.0],
            distance_m: 3.0,
        };
        let d = exact(&[near, hidden]);
        assert_eq!(d.count, 1);
        assert_eq!((d.boxes()[0].u0_px, d.boxes()[0].u1_px), (100.0, 200.0));
        // 10 % covered: both seen.
        let apart = PersonView {
            index: 1,
            box_px: [190.0, 100.0, 290.0, 400.0],
            distance_m: 3.0,
        };
        assert_eq!(exact(&[near, apart]).count, 2);
    }

    #[test]
    fn noise_is_seeded_and_bounded() {
        let views = [PersonView {
            index: 0,
            box_px: [300.0, 100.0, 400.0, 400.0],
            distance_m: 3.0,
        }];
        let noise = NoiseConfig {
            miss_probability: 0.2,
            false_positive_rate: 0.3,
            ..NoiseConfig::default()
        };
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..500)
                .map(|i| {
                    detect(
                        &views,
                        &Intrinsics::BEBOP2,
                        &DetectorConfig::default(),
                        &noise,
                        &mut rng,
                        i,
                    )
                })
                .collect::<Vec<_>>()
        };
        let a = run(3);
        assert_eq!(a, run(3));
        let misses = a
            .iter()
            .filter(|d| !d.boxes().iter().any(|b| b.track_id == 1))
            .count();
        let fps = a
            .iter()
            .filter(|d| d.boxes().iter().any(|b| b.track_id == 0))
            .count();
        assert!(
            (60..=140).contains(&misses),
            "{misses} misses of 500 at p = 0.2"
        );
        assert!(
            (110..=190).contains(&fps),
            "{fps} false positives of 500 at p = 0.3"
        );
        for d in &a {
            for b in d.boxes() {
                assert!(b.u0_px < b.u1_px && b.v0_px < b.v1_px);
                assert!(b.u0_px >= 0.0 && b.u1_px <= 856.0 && b.v0_px >= 0.0 && b.v1_px <= 480.0);
            }
        }
        // The jitter's spread is near the configured σ = 2 + 0.03·100 = 5 px on u0.
        let u0: Vec<f64> = a
            .iter()
            .flat_map(|d| {
                d.boxes()
                    .iter()
                    .filter(|b| b.track_id == 1)
                    .map(|b| f64::from(b.u0_px))
            })
            .collect();
        let mean = u0.iter().sum::<f64>() / u0.len() as f64;
        let sd = (u0.iter().map(|u| (u - mean).powi(2)).sum::<f64>() / u0.len() as f64).sqrt();
        assert!((sd - 5.0).abs() < 0.8, "σ(u0) = {sd}");
    }

    #[test]
    fn pose_noise_is_exact_when_off() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let p = marker_pose([1.0, 2.0, 3.0], 0.5, &NoiseConfig::off(), &mut rng, 9);
        assert_eq!((p.position_m, p.yaw_rad, p.t_ns), ([1.0, 2.0, 3.0], 0.5, 9));
        let q = marker_pose([1.0, 2.0, 3.0], 0.5, &NoiseConfig::default(), &mut rng, 9);
        assert!(q.position_m != [1.0, 2.0, 3.0] && (q.position_m[0] - 1.0).abs() < 0.2);
    }

    proptest::proptest! {
        #[test]
        fn detections_always_lie_inside_the_image(
            boxes in proptest::collection::vec((-2000.0..2000.0f64, -2000.0..2000.0f64, 0.0..1500.0f64, 0.0..1500.0f64, 0.1..20.0f64), 0..8),
            seed in 0u64..1000,
        ) {
            let views: Vec<PersonView> = boxes
                .iter()
                .enumerate()
                .map(|(index, &(u, v, w, h, distance_m))| PersonView { index, box_px: [u, v, u + w, v + h], distance_m })
                .collect();
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let noise = NoiseConfig { false_positive_rate: 0.5, ..NoiseConfig::default() };
            let d = detect(&views, &Intrinsics::BEBOP2, &DetectorConfig::default(), &noise, &mut rng, 0);
            proptest::prop_assert!(d.count as usize <= views.len() + 1);
            for b in d.boxes() {
                proptest::prop_assert!(b.u0_px >= 0.0 && b.v0_px >= 0.0 && b.u1_px <= 856.0 && b.v1_px <= 480.0);
                proptest::prop_assert!(b.u1_px - b.u0_px >= 2.0 && b.v1_px - b.v0_px >= 2.0);
            }
        }
    }
}
