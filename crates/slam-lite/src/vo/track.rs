//! VO phase 2: a frame tracked against the map (PnP against its landmarks; a run of failures starts a new map).

use super::*;

impl VisualOdometry {
    pub(super) fn track(
        &mut self,
        map: LandmarkMap,
        keyframe: Keyframe,
        previous_world_from_camera: Isometry3<f64>,
        features: Features,
        marker_world_from_camera: Option<Isometry3<f64>>,
        anchor: Option<Isometry3<f64>>,
    ) -> Result<(VoState, VoOutput), SlamError> {
        let Some((mut world_from_camera, inlier_pairs)) =
            self.locate_in_map(&map, &features, &previous_world_from_camera)?
        else {
            self.failures += 1;
            // One bad frame keeps the map (the marker, if in view, carries
            // the pose meanwhile); a run of them means it is gone.
            let state = if self.failures >= self.config.reinit_after_failures {
                self.failures = 0;
                self.start(features, anchor, marker_world_from_camera.is_some())
            } else {
                VoState::Tracking {
                    map,
                    keyframe,
                    world_from_camera: previous_world_from_camera,
                }
            };
            return Ok((state, VoOutput::FAILED));
        };
        self.failures = 0;
        let mut map = map;
        let mut keyframe = keyframe;
        if let Some(marker) = marker_world_from_camera {
            world_from_camera =
                self.anchor_to_marker(&mut map, &mut keyframe, world_from_camera, marker);
        }
        let inliers = inlier_pairs.len() as u32;
        let moved_m = (world_from_camera.translation.vector
            - keyframe.world_from_camera.translation.vector)
            .norm();
        if moved_m >= self.config.keyframe_distance_m
            || (inliers < self.config.keyframe_min_inliers
                && moved_m >= self.config.keyframe_min_baseline_m)
        {
            let mut skip: HashSet<usize> = inlier_pairs.iter().map(|&(query, _)| query).collect();
            // Oldest first: the widest baselines get the features first.
            let mut new: Vec<(Point3<f64>, usize, usize, &Keyframe)> = Vec::new();
            for earlier in map.older_keyframes.iter().chain(std::iter::once(&keyframe)) {
                let matches =
                    self.match_descriptors(&features.descriptors, &earlier.features.descriptors)?;
                let found =
                    self.triangulate(earlier, &features, &world_from_camera, &matches, &skip)?;
                for (point, query, train) in found {
                    skip.insert(query);
                    new.push((point, query, train, earlier));
                }
            }
            let capacity = inlier_pairs.len() + new.len();
            let mut next = LandmarkMap {
                points_world_m: Vec::with_capacity(capacity),
                descriptors: Vec::with_capacity(capacity),
                seen: Vec::with_capacity(capacity),
                older_keyframes: Vec::new(),
            };
            let current_from_world = world_from_camera.inverse();
            let current_id = self.keyframe_id();
            let current_from_marker = marker_world_from_camera.is_some();
            for &(query, landmark) in &inlier_pairs {
                let mut seen = std::mem::take(&mut map.seen[landmark]);
                if seen.len() >= MAX_OBSERVATIONS {
                    seen.remove(1);
                }
                seen.push(Observation {
                    point_px: features.points_px[query],
                    camera_from_world: current_from_world,
                    keyframe: current_id,
                });
                let point = self
                    .triangulate_views(&seen)
                    .unwrap_or(map.points_world_m[landmark]);
                next.points_world_m.push(point);
                next.descriptors.push(features.descriptors[query]);
                next.seen.push(seen);
            }
            for &(point, query, train, earlier) in &new {
                next.points_world_m.push(point);
                next.descriptors.push(features.descriptors[query]);
                next.seen.push(vec![
                    Observation {
                        point_px: earlier.features.points_px[train],
                        camera_from_world: earlier.world_from_camera.inverse(),
                        keyframe: earlier.id,
                    },
                    Observation {
                        point_px: features.points_px[query],
                        camera_from_world: current_from_world,
                        keyframe: current_id,
                    },
                ]);
            }
            // `new` borrows the keyframes it pairs with; they move next.
            drop(new);
            next.older_keyframes = std::mem::take(&mut map.older_keyframes);
            next.older_keyframes.push(keyframe);
            if next.older_keyframes.len() > OLDER_KEYFRAMES {
                next.older_keyframes.remove(0);
            }
            map = next;
            if let Some(refined) = self.local_bundle_adjustment(&mut map, current_id) {
                world_from_camera = refined;
            }
            keyframe = Keyframe {
                id: current_id,
                features,
                world_from_camera,
                from_marker: current_from_marker,
            };
        }
        let output = VoOutput {
            world_from_camera: Some(world_from_camera),
            quality: self.quality(inliers),
            inliers,
        };
        Ok((
            VoState::Tracking {
                map,
                keyframe,
                world_from_camera,
            },
            output,
        ))
    }

    /// The frame's PnP pose moved onto the marker's, and the map with it:
    /// first the metric scale from the longest marker baseline since the
    /// initial keyframe (better than the initial one's), then the map moved
    /// so that this frame's pose is `marker`'s; returns `marker`.
    fn anchor_to_marker(
        &mut self,
        map: &mut LandmarkMap,
        keyframe: &mut Keyframe,
        mut world_from_camera: Isometry3<f64>,
        marker: Isometry3<f64>,
    ) -> Isometry3<f64> {
        // Metric scale: the longest marker baseline from the initial
        // keyframe so far fixes it better than the initial one did.
        if let Some(anchor) = &mut self.scale_anchor {
            let baseline_world_m = (marker.translation.vector - anchor.world_m.coords).norm();
            let baseline_map_m =
                (world_from_camera.translation.vector - anchor.map_m.coords).norm();
            if baseline_world_m > anchor.baseline_m && baseline_map_m > MIN_DEPTH_M {
                let scale = baseline_world_m / baseline_map_m;
                let centre = anchor.map_m;
                let about = |p: Point3<f64>| centre + (p - centre) * scale;
                let pose = |world_from_camera: Isometry3<f64>| {
                    let t = about(Point3::from(world_from_camera.translation.vector));
                    Isometry3::from_parts(t.coords.into(), world_from_camera.rotation)
                };
                transform_map(map, keyframe, about, pose);
                world_from_camera = pose(world_from_camera);
                anchor.baseline_m = baseline_world_m;
            }
        }
        // Re-anchor: move the map so that this frame's pose is the marker's.
        let correction = marker * world_from_camera.inverse();
        transform_map(map, keyframe, |p| correction * p, |pose| correction * pose);
        if let Some(anchor) = &mut self.scale_anchor {
            anchor.map_m = correction * anchor.map_m;
        }
        marker
    }

    /// PnP of the frame against the map: the pose and the (query keypoint,
    /// landmark) inlier pairs, or `None` below `min_inliers`.
    pub(super) fn locate_in_map(
        &mut self,
        map: &LandmarkMap,
        features: &Features,
        previous_world_from_camera: &Isometry3<f64>,
    ) -> Result<Option<PnpFix>, SlamError> {
        let min_inliers = self.config.min_inliers as usize;
        if map.descriptors.len() < min_inliers || features.descriptors.len() < min_inliers {
            return Ok(None);
        }
        let matches = self.match_descriptors(&features.descriptors, &map.descriptors)?;
        if matches.len() < min_inliers {
            return Ok(None);
        }
        let object: Vector<Point3d> = matches
            .iter()
            .map(|&(_, landmark)| {
                let p = map.points_world_m[landmark];
                Point3d::new(p.x, p.y, p.z)
            })
            .collect();
        let image: Vector<Point2d> = matches
            .iter()
            .map(|&(query, _)| features.points_px[query])
            .collect();
        // Start from the previous pose: between frames the camera moves little.
        let camera_from_world = previous_world_from_camera.inverse();
        let mut rvec = pose_vector(&camera_from_world.rotation.scaled_axis())?;
        let mut tvec = pose_vector(&camera_from_world.translation.vector)?;
        let mut inlier_indices = Vector::<i32>::new();
        let no_distortion = Mat::default();
        let found = calib3d::solve_pnp_ransac(
            &object,
            &image,
            &self.camera_matrix,
            &no_distortion,
            &mut rvec,
            &mut tvec,
            true,
            100,
            self.config.ransac_reprojection_px as f32,
            0.99,
            &mut inlier_indices,
            calib3d::SOLVEPNP_ITERATIVE,
        )
        .call("calib3d::solvePnPRansac")?;
        if !found || inlier_indices.len() < min_inliers {
            return Ok(None);
        }
        let inlier_object: Vector<Point3d> = inlier_indices
            .iter()
            .filter_map(|i| object.get(i as usize).ok())
            .collect();
        let inlier_image: Vector<Point2d> = inlier_indices
            .iter()
            .filter_map(|i| image.get(i as usize).ok())
            .collect();
        calib3d::solve_pnp_refine_lm_def(
            &inlier_object,
            &inlier_image,
            &self.camera_matrix,
            &no_distortion,
            &mut rvec,
            &mut tvec,
        )
        .call("calib3d::solvePnPRefineLM")?;
        let r = vector3(&rvec)?;
        let t = vector3(&tvec)?;
        if !(r.iter().chain(t.iter()).all(|v| v.is_finite())) {
            return Ok(None);
        }
        let camera_from_world =
            Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(r));
        // RANSAC's inliers must still fit the refined pose: a wrong
        // refinement must not keep their count.
        let max_error_px = self.config.ransac_reprojection_px;
        let pairs: Vec<(usize, usize)> = inlier_indices
            .iter()
            .filter_map(|i| {
                let i = usize::try_from(i).ok()?;
                let (pair, p, observed) =
                    (*matches.get(i)?, object.get(i).ok()?, image.get(i).ok()?);
                let c = camera_from_world * Point3::new(p.x, p.y, p.z);
                if !c.z.is_finite() || c.z < MIN_DEPTH_M {
                    return None;
                }
                let u = self.k[(0, 0)] * c.x / c.z + self.k[(0, 2)];
                let v = self.k[(1, 1)] * c.y / c.z + self.k[(1, 2)];
                (((u - observed.x).powi(2) + (v - observed.y).powi(2)).sqrt() <= max_error_px)
                    .then_some(pair)
            })
            .collect();
        if pairs.len() < min_inliers {
            return Ok(None);
        }
        let world_from_camera = camera_from_world.inverse();
        let step_m = (world_from_camera.translation.vector
            - previous_world_from_camera.translation.vector)
            .norm();
        if step_m > self.config.max_step_m {
            return Ok(None);
        }
        Ok(Some((world_from_camera, pairs)))
    }
}
