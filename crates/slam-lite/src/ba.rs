//! Local bundle adjustment: camera poses and world points refined jointly
//! by Levenberg–Marquardt on a robust (Huber) reprojection cost.
//!
//! Contract: [`bundle_adjust`] takes pinhole intrinsics (ideal pixels, no
//! distortion), `camera_from_world` poses each free or fixed, world points,
//! and (pose, point, observed pixel) observations; it moves the free poses
//! and the points to lower the cost and never raises it (a step that does
//! not lower it is undone). Observations whose point lies behind (or within
//! `min_depth_m` of) their camera, or whose numbers are not finite, are
//! left out from the start; a point with no usable observation or a
//! singular normal block stays where it is. Non-finite input never panics:
//! it is left out or the problem is returned untouched. Pure and
//! sequential, so the same problem gives bit-identical results.
//!
//! Structure: each observation's 2×6 pose and 2×3 point Jacobians build
//! the normal equations `[U W; Wᵀ V]`; the point blocks `V` are 3×3 and
//! block-diagonal, so the Schur complement `S = U − W V⁻¹ Wᵀ` leaves a dense
//! 6F×6F system in the F free poses (F is the window, a handful), solved
//! by Cholesky, and the point steps follow by back-substitution.
//! Marquardt damping scales each normal block's diagonal by `1 + λ`.
//! Pose update on the left: `camera_from_world ← exp(δθ, δt) · camera_from_world`.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Matrix3x6, Matrix6, Matrix6x3, Point3,
    Translation3, UnitQuaternion, Vector2, Vector3, Vector6,
};

/// Pinhole intrinsics in pixels.
#[derive(Debug, Clone, Copy)]
pub struct Intrinsics {
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Intrinsics {
    /// The pinhole part of a camera model (its distortion is undone before
    /// observations reach the adjustment).
    pub const fn of(camera: &crate::camera::CameraModel) -> Self {
        Self {
            fx_px: camera.fx_px,
            fy_px: camera.fy_px,
            cx_px: camera.cx_px,
            cy_px: camera.cy_px,
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct BaPose {
    pub camera_from_world: Isometry3<f64>,
    pub fixed: bool,
}

#[derive(Debug, Clone, Copy)]
pub struct BaObservation {
    pub pose: usize,
    pub point: usize,
    pub observed_px: Vector2<f64>,
}

#[derive(Debug, Clone, Copy)]
pub struct BaSettings {
    pub max_iterations: u32,
    /// Residuals beyond this norm count linearly (Huber), px.
    pub huber_px: f64,
    pub min_depth_m: f64,
}

/// What one adjustment did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaReport {
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: u32,
    pub observations_used: usize,
}

fn huber_cost(squared_px2: f64, delta_px: f64) -> f64 {
    if squared_px2 <= delta_px * delta_px {
        squared_px2
    } else {
        2.0 * delta_px * squared_px2.sqrt() - delta_px * delta_px
    }
}

/// The IRLS weight of the Huber cost at this residual norm.
fn huber_weight(norm_px: f64, delta_px: f64) -> f64 {
    if norm_px <= delta_px {
        1.0
    } else {
        delta_px / norm_px
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The reprojection residual (projected − observed) and the point in the
/// camera, or `None` if the point is not safely in front.
fn residual(
    k: &Intrinsics,
    camera_from_world: &Isometry3<f64>,
    point: &Point3<f64>,
    observed_px: &Vector2<f64>,
    min_depth_m: f64,
) -> Option<(Vector2<f64>, Point3<f64>)> {
    let p = camera_from_world * point;
    if !(p.z.is_finite() && p.z >= min_depth_m && p.x.is_finite() && p.y.is_finite()) {
        return None;
    }
    let u = k.fx_px * p.x / p.z + k.cx_px;
    let v = k.fy_px * p.y / p.z + k.cy_px;
    let r = Vector2::new(u - observed_px.x, v - observed_px.y);
    r.iter().all(|x| x.is_finite()).then_some((r, p))
}

/// The reprojection error of one observation, px, or `None` if the point
/// is not safely in front of the camera.
pub fn reprojection_error_px(
    k: &Intrinsics,
    camera_from_world: &Isometry3<f64>,
    point: &Point3<f64>,
    observed_px: &Vector2<f64>,
    min_depth_m: f64,
) -> Option<f64> {
    residual(k, camera_from_world, point, observed_px, min_depth_m).map(|(r, _)| r.norm())
}

/// The robust cost of the used observations, or `None` if one of them is no
/// longer in front of its camera (the step is then rejected).
fn total_cost(
    k: &Intrinsics,
    poses: &[BaPose],
    points: &[Point3<f64>],
    observations: &[BaObservation],
    settings: &BaSettings,
) -> Option<f64> {
    let mut cost = 0.0;
    for o in observations {
        let (r, _) = residual(
            k,
            &poses[o.pose].camera_from_world,
            &points[o.point],
            &o.observed_px,
            settings.min_depth_m,
        )?;
        cost += huber_cost(r.norm_squared(), settings.huber_px);
    }
    Some(cost)
}

/// The Gauss–Newton blocks of one iteration: per free pose U and its gradient, per point
/// V and its gradient, per observation the pose–point block W (zero for a fixed pose).
struct NormalEquations {
    u_blocks: Vec<Matrix6<f64>>,
    g_pose: Vec<Vector6<f64>>,
    v_blocks: Vec<Matrix3<f64>>,
    g_point: Vec<Vector3<f64>>,
    w_blocks: Vec<Matrix6x3<f64>>,
}

/// The Huber-weighted normal equations at the current estimate.
fn normal_equations(
    k: &Intrinsics,
    poses: &[BaPose],
    points: &[Point3<f64>],
    used: &[BaObservation],
    block_of_pose: &[Option<usize>],
    free_count: usize,
    settings: &BaSettings,
) -> NormalEquations {
    let mut u_blocks = vec![Matrix6::<f64>::zeros(); free_count];
    let mut g_pose = vec![Vector6::<f64>::zeros(); free_count];
    let mut v_blocks = vec![Matrix3::<f64>::zeros(); points.len()];
    let mut g_point = vec![Vector3::<f64>::zeros(); points.len()];
    let mut w_blocks = vec![Matrix6x3::<f64>::zeros(); used.len()];
    for (index, o) in used.iter().enumerate() {
        let pose = &poses[o.pose].camera_from_world;
        let Some((r, p)) = residual(
            k,
            pose,
            &points[o.point],
            &o.observed_px,
            settings.min_depth_m,
        ) else {
            continue;
        };
        let weight = huber_weight(r.norm(), settings.huber_px);
        let inv_z = 1.0 / p.z;
        let d_proj = Matrix2x3::new(
            k.fx_px * inv_z,
            0.0,
            -k.fx_px * p.x * inv_z * inv_z,
            0.0,
            k.fy_px * inv_z,
            -k.fy_px * p.y * inv_z * inv_z,
        );
        let j_point = d_proj * pose.rotation.to_rotation_matrix().matrix();
        v_blocks[o.point] += weight * j_point.transpose() * j_point;
        g_point[o.point] += weight * j_point.transpose() * r;
        if let Some(block) = block_of_pose[o.pose] {
            let mut d_pose = Matrix3x6::<f64>::zeros();
            d_pose
                .fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&(-skew(&p.coords)));
            d_pose
                .fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&Matrix3::identity());
            let j_pose = d_proj * d_pose;
            u_blocks[block] += weight * j_pose.transpose() * j_pose;
            g_pose[block] += weight * j_pose.transpose() * r;
            w_blocks[index] = weight * j_pose.transpose() * j_point;
        }
    }
    NormalEquations {
        u_blocks,
        g_pose,
        v_blocks,
        g_point,
        w_blocks,
    }
}

/// The reduced camera system (S, b) of S δc = −b: the damped pose blocks with the points
/// eliminated by their Schur complement (a point without an inverse stays out).
fn reduced_camera_system(
    eq: &NormalEquations,
    v_inverse: &[Option<Matrix3<f64>>],
    observations_of_point: &[Vec<usize>],
    used: &[BaObservation],
    block_of_pose: &[Option<usize>],
    lambda: f64,
) -> (DMatrix<f64>, DVector<f64>) {
    let dim = 6 * eq.u_blocks.len();
    let mut s = DMatrix::<f64>::zeros(dim, dim);
    let mut b = DVector::<f64>::zeros(dim);
    for (block, (u, g)) in eq.u_blocks.iter().zip(&eq.g_pose).enumerate() {
        let mut damped = *u;
        for d in 0..6 {
            damped[(d, d)] += lambda * u[(d, d)] + 1e-12;
        }
        s.fixed_view_mut::<6, 6>(6 * block, 6 * block)
            .copy_from(&damped);
        b.fixed_rows_mut::<6>(6 * block).copy_from(g);
    }
    for (point, indices) in observations_of_point.iter().enumerate() {
        let Some(v_inv) = v_inverse[point] else {
            continue;
        };
        for &a in indices {
            let Some(block_a) = block_of_pose[used[a].pose] else {
                continue;
            };
            let wv = eq.w_blocks[a] * v_inv;
            let mut rows = b.fixed_rows_mut::<6>(6 * block_a);
            rows -= wv * eq.g_point[point];
            for &c in indices {
                let Some(block_c) = block_of_pose[used[c].pose] else {
                    continue;
                };
                let mut view = s.fixed_view_mut::<6, 6>(6 * block_a, 6 * block_c);
                view -= wv * eq.w_blocks[c].transpose();
            }
        }
    }
    (s, b)
}

/// The poses and points one step `delta_pose` away: each free pose moved by its twist, each
/// point by back-substitution.
#[allow(clippy::too_many_arguments)] // the blocks of one iteration, each needed once
fn candidate_step(
    poses: &[BaPose],
    points: &[Point3<f64>],
    delta_pose: &DVector<f64>,
    block_of_pose: &[Option<usize>],
    eq: &NormalEquations,
    v_inverse: &[Option<Matrix3<f64>>],
    observations_of_point: &[Vec<usize>],
    used: &[BaObservation],
) -> (Vec<BaPose>, Vec<Point3<f64>>) {
    let mut candidate_poses = poses.to_vec();
    for (i, block) in block_of_pose.iter().enumerate() {
        let Some(block) = block else { continue };
        let xi = delta_pose.fixed_rows::<6>(6 * block);
        let step = nalgebra::Isometry3::from_parts(
            Translation3::new(xi[3], xi[4], xi[5]),
            UnitQuaternion::from_scaled_axis(Vector3::new(xi[0], xi[1], xi[2])),
        );
        candidate_poses[i].camera_from_world = step * poses[i].camera_from_world;
    }
    let mut candidate_points = points.to_vec();
    for (point, indices) in observations_of_point.iter().enumerate() {
        let Some(v_inv) = v_inverse[point] else {
            continue;
        };
        let mut rhs = eq.g_point[point];
        for &a in indices {
            if let Some(block) = block_of_pose[used[a].pose] {
                rhs += eq.w_blocks[a].transpose() * delta_pose.fixed_rows::<6>(6 * block);
            }
        }
        candidate_points[point] = points[point] - v_inv * rhs;
    }
    (candidate_poses, candidate_points)
}

/// Refines the free poses and the points in place; see the module doc.
pub fn bundle_adjust(
    k: &Intrinsics,
    poses: &mut [BaPose],
    points: &mut [Point3<f64>],
    observations: &[BaObservation],
    settings: &BaSettings,
) -> BaReport {
    let finite_pose = |p: &BaPose| {
        p.camera_from_world
            .translation
            .vector
            .iter()
            .all(|v| v.is_finite())
            && p.camera_from_world
                .rotation
                .coords
                .iter()
                .all(|v| v.is_finite())
    };
    // Only observations usable at the start take part.
    let used: Vec<BaObservation> = observations
        .iter()
        .copied()
        .filter(|o| {
            o.pose < poses.len()
                && o.point < points.len()
                && finite_pose(&poses[o.pose])
                && residual(
                    k,
                    &poses[o.pose].camera_from_world,
                    &points[o.point],
                    &o.observed_px,
                    settings.min_depth_m,
                )
                .is_some()
        })
        .collect();
    // Free poses get consecutive block indices in the reduced system.
    let mut block_of_pose: Vec<Option<usize>> = vec![None; poses.len()];
    let mut free_count = 0;
    for (i, pose) in poses.iter().enumerate() {
        if !pose.fixed && used.iter().any(|o| o.pose == i) {
            block_of_pose[i] = Some(free_count);
            free_count += 1;
        }
    }
    let mut observations_of_point: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
    for (index, o) in used.iter().enumerate() {
        observations_of_point[o.point].push(index);
    }
    let initial_cost = total_cost(k, poses, points, &used, settings).unwrap_or(f64::NAN);
    let mut report = BaReport {
        initial_cost,
        final_cost: initial_cost,
        iterations: 0,
        observations_used: used.len(),
    };
    if used.is_empty() || !initial_cost.is_finite() || !settings.huber_px.is_finite() {
        return report;
    }
    let mut cost = initial_cost;
    let mut lambda = 1e-3;
    let dim = 6 * free_count;
    while report.iterations < settings.max_iterations {
        report.iterations += 1;
        let eq = normal_equations(
            k,
            poses,
            points,
            &used,
            &block_of_pose,
            free_count,
            settings,
        );
        // Damped point blocks and their inverses (None: the point stays).
        let v_inverse: Vec<Option<Matrix3<f64>>> = eq
            .v_blocks
            .iter()
            .map(|v| {
                let mut damped = *v;
                for d in 0..3 {
                    damped[(d, d)] += lambda * v[(d, d)] + 1e-12;
                }
                damped
                    .cholesky()
                    .map(|c| c.inverse())
                    .filter(|inv| inv.iter().all(|x| x.is_finite()))
            })
            .collect();
        // Reduced camera system S δc = −b.
        let (s, b) = reduced_camera_system(
            &eq,
            &v_inverse,
            &observations_of_point,
            &used,
            &block_of_pose,
            lambda,
        );
        let delta_pose = if dim == 0 {
            DVector::zeros(0)
        } else {
            match s.cholesky() {
                Some(c) => -c.solve(&b),
                None => {
                    lambda *= 10.0;
                    continue;
                }
            }
        };
        // Candidate: poses then points by back-substitution.
        let (candidate_poses, candidate_points) = candidate_step(
            poses,
            points,
            &delta_pose,
            &block_of_pose,
            &eq,
            &v_inverse,
            &observations_of_point,
            &used,
        );
        let candidate_cost = total_cost(k, &candidate_poses, &candidate_points, &used, settings);
        match candidate_cost {
            Some(new_cost) if new_cost.is_finite() && new_cost < cost => {
                let relative = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                poses.copy_from_slice(&candidate_poses);
                points.copy_from_slice(&candidate_points);
                cost = new_cost;
                lambda = (lambda / 3.0).max(1e-9);
                if relative < 1e-6 {
                    break;
                }
            }
            _ => {
                lambda *= 4.0;
                if lambda > 1e8 {
                    break;
                }
            }
        }
    }
    report.final_cost = cost;
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const K: Intrinsics = Intrinsics::of(&crate::camera::CameraModel::BEBOP2_STREAM);
    const SETTINGS: BaSettings = BaSettings {
        max_iterations: 20,
        huber_px: 1.5,
        min_depth_m: 0.05,
    };

    /// Cameras along +x at z = 0 looking along +z; points 2–4 m ahead.
    fn scene() -> (Vec<Isometry3<f64>>, Vec<Point3<f64>>) {
        let world_from_cameras: Vec<Isometry3<f64>> = (0..5)
            .map(|i| {
                Isometry3::from_parts(
                    Translation3::new(0.2 * f64::from(i), 0.05 * f64::from(i % 2), 0.0),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.03 * f64::from(i), 0.0)),
                )
            })
            .collect();
        let points = (0..120)
            .map(|j| {
                let j = f64::from(j);
                Point3::new(
                    -1.0 + (j * 0.37) % 2.8,
                    -0.8 + (j * 0.53) % 1.6,
                    2.0 + (j * 0.71) % 2.0,
                )
            })
            .collect();
        (world_from_cameras, points)
    }

    fn project(pose: &Isometry3<f64>, point: &Point3<f64>) -> Vector2<f64> {
        let p = pose * point;
        Vector2::new(K.fx_px * p.x / p.z + K.cx_px, K.fy_px * p.y / p.z + K.cy_px)
    }

    /// Exact observations, then the free poses and the points perturbed:
    /// the adjustment brings them back (the two fixed poses fix the gauge,
    /// scale included).
    #[test]
    fn perturbed_poses_and_points_converge_to_the_truth() {
        let (world_from_cameras, truth_points) = scene();
        let truth: Vec<Isometry3<f64>> = world_from_cameras.iter().map(|p| p.inverse()).collect();
        let mut observations = Vec::new();
        for (i, pose) in truth.iter().enumerate() {
            for (j, point) in truth_points.iter().enumerate() {
                observations.push(BaObservation {
                    pose: i,
                    point: j,
                    observed_px: project(pose, point),
                });
            }
        }
        // One gross outlier: Huber keeps it from pulling the solution far.
        observations[7].observed_px += Vector2::new(40.0, -25.0);
        let mut poses: Vec<BaPose> = truth
            .iter()
            .enumerate()
            .map(|(i, pose)| {
                let nudge = Isometry3::from_parts(
                    Translation3::new(0.02, -0.015, 0.03),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.008, 0.005)),
                );
                BaPose {
                    camera_from_world: if i < 2 { *pose } else { nudge * pose },
                    fixed: i < 2,
                }
            })
            .collect();
        let mut points: Vec<Point3<f64>> = truth_points
            .iter()
            .enumerate()
            .map(|(j, p)| p + Vector3::new(0.01, -0.02, 0.03) * (((j % 5) as f64) - 2.0))
            .collect();
        let report = bundle_adjust(&K, &mut poses, &mut points, &observations, &SETTINGS);
        // What is left is (about) the outlier's own Huber cost.
        let outlier_cost = huber_cost(Vector2::new(40.0, -25.0).norm_squared(), SETTINGS.huber_px);
        assert!(report.final_cost < outlier_cost + 1.0, "{report:?}");
        assert!(report.initial_cost > 50.0 * outlier_cost, "{report:?}");
        for (pose, expected) in poses.iter().zip(&truth) {
            let translation_error = (pose.camera_from_world.inverse().translation.vector
                - expected.inverse().translation.vector)
                .norm();
            let rotation_error = pose.camera_from_world.rotation.angle_to(&expected.rotation);
            assert!(translation_error < 2e-3, "{translation_error}");
            assert!(rotation_error < 2e-4, "{rotation_error}");
        }
        // Point 7 carries the outlier.
        for (j, (point, expected)) in points.iter().zip(&truth_points).enumerate() {
            if j == 7 {
                continue;
            }
            assert!((point - expected).norm() < 5e-3, "{point} {expected}");
        }
    }

    #[test]
    fn degenerate_and_all_outlier_problems_are_safe() {
        let (world_from_cameras, truth_points) = scene();
        let pose = BaPose {
            camera_from_world: world_from_cameras[0].inverse(),
            fixed: false,
        };
        // No observations.
        let mut poses = vec![pose];
        let mut points = truth_points.clone();
        let report = bundle_adjust(&K, &mut poses, &mut points, &[], &SETTINGS);
        assert_eq!(report.observations_used, 0);
        assert_eq!(points, truth_points);
        // A point behind the camera and a NaN point: left out.
        let mut points = vec![Point3::new(0.0, 0.0, -2.0), Point3::new(f64::NAN, 0.0, 2.0)];
        let observations = [
            BaObservation {
                pose: 0,
                point: 0,
                observed_px: Vector2::new(400.0, 200.0),
            },
            BaObservation {
                pose: 0,
                point: 1,
                observed_px: Vector2::new(400.0, 200.0),
            },
            BaObservation {
                pose: 3,
                point: 9,
                observed_px: Vector2::new(400.0, 200.0),
            },
        ];
        let before = poses[0].camera_from_world;
        let report = bundle_adjust(&K, &mut poses, &mut points, &observations, &SETTINGS);
        assert_eq!(report.observations_used, 0);
        assert_eq!(poses[0].camera_from_world, before);
        assert_eq!(points[0], Point3::new(0.0, 0.0, -2.0));
        // Every observation an outlier (tens of px off, one NaN pixel): no
        // panic, the NaN one left out, the cost does not rise, all finite.
        let (world_from_cameras, truth_points) = scene();
        let mut poses: Vec<BaPose> = world_from_cameras
            .iter()
            .enumerate()
            .map(|(i, p)| BaPose {
                camera_from_world: p.inverse(),
                fixed: i == 0,
            })
            .collect();
        let mut observations = Vec::new();
        for (i, pose) in world_from_cameras.iter().enumerate() {
            for (j, point) in truth_points.iter().enumerate() {
                let k = (i * 31 + j * 17) as f64;
                observations.push(BaObservation {
                    pose: i,
                    point: j,
                    observed_px: project(&pose.inverse(), point)
                        + Vector2::new(60.0 * (k * 0.7).sin(), 45.0 * (k * 1.3).cos()),
                });
            }
        }
        observations[3].observed_px.x = f64::NAN;
        let mut points = truth_points.clone();
        let report = bundle_adjust(&K, &mut poses, &mut points, &observations, &SETTINGS);
        assert_eq!(report.observations_used, observations.len() - 1);
        assert!(report.final_cost <= report.initial_cost, "{report:?}");
        assert!(
            points
                .iter()
                .all(|p| p.coords.iter().all(|v| v.is_finite()))
        );
        assert!(poses.iter().all(|p| {
            p.camera_from_world
                .translation
                .vector
                .iter()
                .all(|v| v.is_finite())
        }));
    }

    proptest! {
        /// Random noisy problems: the cost never rises, everything stays
        /// finite, and a second run gives the same bits.
        #[test]
        fn cost_never_rises_and_results_are_finite_and_repeatable(
            noise in proptest::collection::vec(-3.0f64..3.0, 2 * 5 * 120),
            nudge in proptest::collection::vec(-0.05f64..0.05, 6),
            fixed_count in 0usize..3,
        ) {
            let (world_from_cameras, truth_points) = scene();
            let mut observations = Vec::new();
            for (i, pose) in world_from_cameras.iter().enumerate() {
                for (j, point) in truth_points.iter().enumerate() {
                    let n = 2 * (i * truth_points.len() + j);
                    observations.push(BaObservation {
                        pose: i,
                        point: j,
                        observed_px: project(&pose.inverse(), point)
                            + Vector2::new(noise[n], noise[n + 1]),
                    });
                }
            }
            let step = Isometry3::from_parts(
                Translation3::new(nudge[0], nudge[1], nudge[2]),
                UnitQuaternion::from_scaled_axis(Vector3::new(nudge[3], nudge[4], nudge[5]) * 0.2),
            );
            let start: Vec<BaPose> = world_from_cameras
                .iter()
                .enumerate()
                .map(|(i, p)| BaPose {
                    camera_from_world: if i < fixed_count { p.inverse() } else { step * p.inverse() },
                    fixed: i < fixed_count,
                })
                .collect();
            let run = || {
                let mut poses = start.clone();
                let mut points = truth_points.clone();
                let report = bundle_adjust(&K, &mut poses, &mut points, &observations, &SETTINGS);
                (poses, points, report)
            };
            let (poses, points, report) = run();
            prop_assert!(report.final_cost <= report.initial_cost);
            prop_assert!(report.final_cost.is_finite());
            prop_assert!(points.iter().all(|p| p.coords.iter().all(|v| v.is_finite())));
            prop_assert!(poses.iter().all(|p| p.camera_from_world.translation.vector.iter().all(|v| v.is_finite())));
            let (poses_again, points_again, _) = run();
            prop_assert_eq!(points, points_again);
            prop_assert!(poses.iter().zip(&poses_again).all(|(a, b)| a.camera_from_world == b.camera_from_world));
        }
    }
}
