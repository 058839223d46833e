//! VO phase 3: the map kept up: local bundle adjustment and triangulation of new landmarks.

use super::*;

impl VisualOdometry {
    /// Local bundle adjustment of the map after a new keyframe: the newest
    /// `ba_window_keyframes` keyframes seen by the map's landmarks are free,
    /// older keyframes' observations take part with their poses fixed. If
    /// fewer than two keyframes would be fixed, the oldest free ones are
    /// fixed too: a monocular map is free in rotation, translation and
    /// scale, and two fixed poses pin all seven. Keyframes whose pose came
    /// from the marker are free too: the marker's rotation error (0.2–0.35°
    /// at 2 m) is several times the ~0.1° of a pixel of noise, and fixing
    /// them bent the map (drift 8.4 % instead of 2.3 % on the worst
    /// texture). Two rounds, as in ORB-SLAM: observations the first leaves
    /// beyond `ransac_reprojection_px` sit out the second and then leave the
    /// map, with landmarks left with fewer than two observations. Returns
    /// the newest keyframe's refined `world_from_camera`.
    pub(super) fn local_bundle_adjustment(
        &self,
        map: &mut LandmarkMap,
        newest_keyframe: u64,
    ) -> Option<Isometry3<f64>> {
        if self.config.ba_window_keyframes == 0 || self.config.ba_max_iterations == 0 {
            return None;
        }
        // Keyframe id → camera_from_world, in id order.
        let mut keyframes: BTreeMap<u64, Isometry3<f64>> = BTreeMap::new();
        for o in map.seen.iter().flatten() {
            keyframes.entry(o.keyframe).or_insert(o.camera_from_world);
        }
        let window = self.config.ba_window_keyframes as usize;
        let count = keyframes.len();
        let mut poses: Vec<ba::BaPose> = keyframes
            .values()
            .enumerate()
            .map(|(index, &camera_from_world)| ba::BaPose {
                camera_from_world,
                fixed: index + window < count,
            })
            .collect();
        let mut fixed = poses.iter().filter(|p| p.fixed).count();
        for pose in &mut poses {
            if fixed >= 2 {
                break;
            }
            if !pose.fixed {
                pose.fixed = true;
                fixed += 1;
            }
        }
        let index_of: BTreeMap<u64, usize> = keyframes
            .keys()
            .enumerate()
            .map(|(index, &id)| (id, index))
            .collect();
        let intrinsics = ba::Intrinsics {
            fx_px: self.k[(0, 0)],
            fy_px: self.k[(1, 1)],
            cx_px: self.k[(0, 2)],
            cy_px: self.k[(1, 2)],
        };
        let max_error_px = self.config.ransac_reprojection_px;
        let is_inlier = |poses: &[ba::BaPose], points: &[Point3<f64>], o: &ba::BaObservation| {
            ba::reprojection_error_px(
                &intrinsics,
                &poses[o.pose].camera_from_world,
                &points[o.point],
                &o.observed_px,
                MIN_DEPTH_M,
            )
            .is_some_and(|error_px| error_px <= max_error_px)
        };
        // (observation, index in its landmark's `seen`)
        let mut observations: Vec<(ba::BaObservation, usize)> = Vec::new();
        for (point, seen) in map.seen.iter().enumerate() {
            for (slot, o) in seen.iter().enumerate() {
                if let Some(&pose) = index_of.get(&o.keyframe) {
                    let observed_px = nalgebra::Vector2::new(o.point_px.x, o.point_px.y);
                    observations.push((
                        ba::BaObservation {
                            pose,
                            point,
                            observed_px,
                        },
                        slot,
                    ));
                }
            }
        }
        // The observations the first round leaves beyond the RANSAC
        // threshold are wrong matches and sit out the second.
        let first_iterations = self.config.ba_max_iterations.div_ceil(2);
        for (round, iterations) in [
            first_iterations,
            self.config.ba_max_iterations - first_iterations,
        ]
        .into_iter()
        .enumerate()
        {
            if round > 0 {
                observations.retain(|(o, _)| is_inlier(&poses, &map.points_world_m, o));
            }
            let settings = ba::BaSettings {
                max_iterations: iterations,
                huber_px: self.config.ba_huber_px,
                min_depth_m: MIN_DEPTH_M,
            };
            let used: Vec<ba::BaObservation> = observations.iter().map(|&(o, _)| o).collect();
            ba::bundle_adjust(
                &intrinsics,
                &mut poses,
                &mut map.points_world_m,
                &used,
                &settings,
            );
        }
        for o in map.seen.iter_mut().flatten() {
            if let Some(&index) = index_of.get(&o.keyframe) {
                o.camera_from_world = poses[index].camera_from_world;
            }
        }
        for older in &mut map.older_keyframes {
            if let Some(&index) = index_of.get(&older.id) {
                older.world_from_camera = poses[index].camera_from_world.inverse();
            }
        }
        // Outlier observations leave the map, and landmarks left with fewer
        // than two observations with them.
        let mut outliers: Vec<Vec<usize>> = vec![Vec::new(); map.seen.len()];
        for (o, slot) in &observations {
            if !is_inlier(&poses, &map.points_world_m, o) {
                outliers[o.point].push(*slot);
            }
        }
        let seen = std::mem::take(&mut map.seen);
        let points = std::mem::take(&mut map.points_world_m);
        let descriptors = std::mem::take(&mut map.descriptors);
        for (((mut seen, point), descriptor), bad) in
            seen.into_iter().zip(points).zip(descriptors).zip(&outliers)
        {
            let mut slot = 0;
            seen.retain(|_| {
                slot += 1;
                !bad.contains(&(slot - 1))
            });
            if seen.len() >= 2 {
                map.seen.push(seen);
                map.points_world_m.push(point);
                map.descriptors.push(descriptor);
            }
        }
        let newest = *index_of.get(&newest_keyframe)?;
        Some(poses[newest].camera_from_world.inverse())
    }

    /// Linear (DLT) triangulation of one landmark from its keyframe
    /// observations, kept only if in front of every camera and within the
    /// RANSAC threshold of every observation, with the first and the last
    /// rays at least the minimum angle apart.
    pub(super) fn triangulate_views(&self, seen: &[Observation]) -> Option<Point3<f64>> {
        let (first, last) = (seen.first()?, seen.last()?);
        if seen.len() < 2 {
            return None;
        }
        let mut design = nalgebra::DMatrix::<f64>::zeros(2 * seen.len(), 4);
        for (row, observation) in seen.iter().enumerate() {
            let p: Matrix3x4<f64> = self.k
                * observation
                    .camera_from_world
                    .to_matrix()
                    .fixed_view::<3, 4>(0, 0);
            design.set_row(2 * row, &(p.row(2) * observation.point_px.x - p.row(0)));
            design.set_row(2 * row + 1, &(p.row(2) * observation.point_px.y - p.row(1)));
        }
        let svd = design.svd(false, true);
        let v_t = svd.v_t?;
        let smallest = (0..svd.singular_values.len())
            .min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]))?;
        let h = v_t.row(smallest);
        if h[3].abs() < 1e-12 {
            return None;
        }
        let point = Point3::new(h[0] / h[3], h[1] / h[3], h[2] / h[3]);
        for observation in seen {
            let p = observation.camera_from_world * point;
            if !p.z.is_finite() || p.z < MIN_DEPTH_M {
                return None;
            }
            let u = self.k[(0, 0)] * p.x / p.z + self.k[(0, 2)];
            let v = self.k[(1, 1)] * p.y / p.z + self.k[(1, 2)];
            let error_px = ((u - observation.point_px.x).powi(2)
                + (v - observation.point_px.y).powi(2))
            .sqrt();
            if error_px > self.config.ransac_reprojection_px {
                return None;
            }
        }
        // The rays in world axes (the rotation part of world_from_camera).
        let ray = |o: &Observation| {
            o.camera_from_world.rotation.inverse()
                * (o.camera_from_world * point).coords.normalize()
        };
        let min_cos = self.config.min_triangulation_angle_deg.to_radians().cos();
        (ray(first).dot(&ray(last)) <= min_cos).then_some(point)
    }

    /// Triangulates (query in `features`, train in the keyframe) matches
    /// whose query is not in `skip`; keeps points in front of both cameras,
    /// within the RANSAC threshold of both observations, and seen under at
    /// least the minimum ray angle. Returns (world point, query index).
    pub(super) fn triangulate(
        &self,
        keyframe: &Keyframe,
        features: &Features,
        world_from_camera: &Isometry3<f64>,
        matches: &[(usize, usize)],
        skip: &HashSet<usize>,
    ) -> Result<Vec<(Point3<f64>, usize, usize)>, SlamError> {
        let candidates: Vec<(usize, usize)> = matches
            .iter()
            .copied()
            .filter(|(query, _)| !skip.contains(query))
            .collect();
        if candidates.is_empty() {
            return Ok(Vec::new());
        }
        let keyframe_from_world = keyframe.world_from_camera.inverse();
        let current_from_world = world_from_camera.inverse();
        let projection = |camera_from_world: &Isometry3<f64>| -> Result<Mat, SlamError> {
            let m: Matrix3x4<f64> = self.k * camera_from_world.to_matrix().fixed_view::<3, 4>(0, 0);
            let rows: [[f64; 4]; 3] = [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)], m[(0, 3)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)], m[(1, 3)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)], m[(2, 3)]],
            ];
            Mat::from_slice_2d(&rows).call("Mat::from_slice_2d(P)")
        };
        let p_keyframe = projection(&keyframe_from_world)?;
        let p_current = projection(&current_from_world)?;
        let points_keyframe: Vector<Point2d> = candidates
            .iter()
            .map(|&(_, train)| keyframe.features.points_px[train])
            .collect();
        let points_current: Vector<Point2d> = candidates
            .iter()
            .map(|&(query, _)| features.points_px[query])
            .collect();
        let mut homogeneous = Mat::default();
        calib3d::triangulate_points(
            &p_keyframe,
            &p_current,
            &points_keyframe,
            &points_current,
            &mut homogeneous,
        )
        .call("calib3d::triangulatePoints")?;
        let min_cos = self.config.min_triangulation_angle_deg.to_radians().cos();
        let max_error_px = self.config.ransac_reprojection_px;
        let keyframe_centre = Point3::from(keyframe.world_from_camera.translation.vector);
        let current_centre = Point3::from(world_from_camera.translation.vector);
        let mut out = Vec::new();
        for (column, &(query, train)) in candidates.iter().enumerate() {
            let column = column as i32;
            // Points in f64 give a CV_64F result.
            let w = *homogeneous.at_2d::<f64>(3, column).call("Mat::at_2d")?;
            if w.abs() < 1e-12 {
                continue;
            }
            let mut xyz = [0.0; 3];
            for (row, slot) in xyz.iter_mut().enumerate() {
                *slot = *homogeneous
                    .at_2d::<f64>(row as i32, column)
                    .call("Mat::at_2d")?
                    / w;
            }
            let point = Point3::new(xyz[0], xyz[1], xyz[2]);
            if !xyz.iter().all(|v| v.is_finite()) {
                continue;
            }
            let observations = [
                (&keyframe_from_world, keyframe.features.points_px[train]),
                (&current_from_world, features.points_px[query]),
            ];
            let consistent = observations.iter().all(|(camera_from_world, observed)| {
                let p = *camera_from_world * point;
                if p.z < MIN_DEPTH_M {
                    return false;
                }
                let u = self.k[(0, 0)] * p.x / p.z + self.k[(0, 2)];
                let v = self.k[(1, 1)] * p.y / p.z + self.k[(1, 2)];
                ((u - observed.x).powi(2) + (v - observed.y).powi(2)).sqrt() <= max_error_px
            });
            let ray_a = (point - keyframe_centre).normalize();
            let ray_b = (point - current_centre).normalize();
            if consistent && ray_a.dot(&ray_b) <= min_cos {
                out.push((point, query, train));
            }
        }
        Ok(out)
    }
}
