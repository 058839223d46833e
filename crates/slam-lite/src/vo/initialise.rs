//! VO phase 1: the two-view initialisation of a map (essential matrix, triangulation, scale from the anchor).

use super::*;

/// `findEssentialMat`'s RANSAC stops here (OpenCV's default is 1000): at
/// the 40 % inliers of a hard initialisation (the emulator's take-off, the
/// marker in view) 1000 iterations took up to 570 ms a frame, long enough
/// for the pose to go stale; 200 take a fifth of that and still draw a
/// clean sample with probability 0.8, and a failed frame is tried again
/// with the next one.
const INIT_RANSAC_MAX_ITERATIONS: i32 = 200;

impl VisualOdometry {
    pub(super) fn initialise(
        &mut self,
        keyframe: Keyframe,
        features: Features,
        marker_world_from_camera: Option<Isometry3<f64>>,
        anchor: Option<Isometry3<f64>>,
    ) -> Result<(VoState, VoOutput), SlamError> {
        let matches =
            self.match_descriptors(&features.descriptors, &keyframe.features.descriptors)?;
        let min_matches = 2 * self.config.min_inliers as usize;
        if matches.len() < min_matches {
            // The keyframe is out of sight: start again from this frame.
            return Ok((
                self.start(features, anchor, marker_world_from_camera.is_some()),
                VoOutput::FAILED,
            ));
        }
        let Some(world_from_camera_anchor) = anchor else {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        };
        let baseline_m = (world_from_camera_anchor.translation.vector
            - keyframe.world_from_camera.translation.vector)
            .norm();
        let median_parallax_px = median_parallax_px(&features, &keyframe, &matches);
        if median_parallax_px < self.config.init_min_parallax_px
            || baseline_m < self.config.init_min_baseline_m
        {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        }
        let Some((r_mat, t_mat, mask)) = self.relative_pose(&keyframe, &features, &matches)? else {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        };
        let world_from_camera = match marker_world_from_camera {
            // With the marker at both ends its two metric poses are the
            // relative pose: on a floor-dominated view the essential matrix
            // is near its planar degeneracy (measured: 11.7° wrong rotation
            // at initialisation on the room test path), so it only picks the
            // inlier matches then.
            Some(marker) if keyframe.from_marker => marker,
            _ => {
                let rotation = matrix3(&r_mat)?;
                let direction = vector3(&t_mat)?;
                // recoverPose: x_current = R x_keyframe + t, with |t| = 1.
                let current_from_keyframe = Isometry3::from_parts(
                    Translation3::from(direction * baseline_m),
                    UnitQuaternion::from_matrix(&rotation),
                );
                keyframe.world_from_camera * current_from_keyframe.inverse()
            }
        };
        let mask_bytes = mask.data_bytes().call("Mat::data_bytes(mask)")?;
        let inlier_matches: Vec<(usize, usize)> = matches
            .iter()
            .zip(mask_bytes.iter())
            .filter(|&(_, &inlier)| inlier != 0)
            .map(|(&pair, _)| pair)
            .collect();
        let landmarks = self.triangulate(
            &keyframe,
            &features,
            &world_from_camera,
            &inlier_matches,
            &HashSet::new(),
        )?;
        if landmarks.len() < min_matches {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        }
        let current_id = self.keyframe_id();
        let current_from_marker = marker_world_from_camera.is_some();
        let map = initial_map(
            &keyframe,
            &features,
            &world_from_camera,
            &landmarks,
            current_id,
        );
        let inliers = landmarks.len() as u32;
        self.failures = 0;
        self.scale_anchor =
            (keyframe.from_marker && marker_world_from_camera.is_some()).then(|| {
                let centre = Point3::from(keyframe.world_from_camera.translation.vector);
                ScaleAnchor {
                    world_m: centre,
                    map_m: centre,
                    baseline_m,
                }
            });
        let output = VoOutput {
            world_from_camera: Some(world_from_camera),
            quality: self.quality(inliers),
            inliers,
        };
        Ok((
            VoState::Tracking {
                map,
                keyframe: Keyframe {
                    id: current_id,
                    features,
                    world_from_camera,
                    from_marker: current_from_marker,
                },
                world_from_camera,
            },
            output,
        ))
    }

    /// The current frame's pose relative to the keyframe from the matches:
    /// the essential matrix (RANSAC) and `recoverPose`, as rotation,
    /// unit-length translation and the inlier mask; `None` when either
    /// finds too little.
    fn relative_pose(
        &self,
        keyframe: &Keyframe,
        features: &Features,
        matches: &[(usize, usize)],
    ) -> Result<Option<(Mat, Mat, Mat)>, SlamError> {
        let points_keyframe: Vector<Point2d> = matches
            .iter()
            .map(|&(_, train)| keyframe.features.points_px[train])
            .collect();
        let points_current: Vector<Point2d> = matches
            .iter()
            .map(|&(query, _)| features.points_px[query])
            .collect();
        let mut mask = Mat::default();
        let essential = calib3d::find_essential_mat(
            &points_keyframe,
            &points_current,
            &self.camera_matrix,
            calib3d::RANSAC,
            0.999,
            1.0,
            INIT_RANSAC_MAX_ITERATIONS,
            &mut mask,
        )
        .call("calib3d::findEssentialMat")?;
        if essential.rows() < 3 || essential.cols() != 3 {
            return Ok(None);
        }
        // Several solutions come stacked; the first is RANSAC's best.
        let essential = essential
            .row_range(&core::Range::new(0, 3).call("Range")?)
            .call("Mat::row_range")?
            .try_clone()
            .call("Mat::try_clone")?;
        let mut r_mat = Mat::default();
        let mut t_mat = Mat::default();
        let good = calib3d::recover_pose_estimated(
            &essential,
            &points_keyframe,
            &points_current,
            &self.camera_matrix,
            &mut r_mat,
            &mut t_mat,
            &mut mask,
        )
        .call("calib3d::recoverPose")?;
        if (good as u32) < self.config.min_inliers {
            return Ok(None);
        }
        Ok(Some((r_mat, t_mat, mask)))
    }
}

/// The median image distance between matched points of the two views, px.
fn median_parallax_px(features: &Features, keyframe: &Keyframe, matches: &[(usize, usize)]) -> f64 {
    let mut parallax_px: Vec<f64> = matches
        .iter()
        .map(|&(query, train)| {
            let a = features.points_px[query];
            let b = keyframe.features.points_px[train];
            ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt()
        })
        .collect();
    parallax_px.sort_by(f64::total_cmp);
    parallax_px[parallax_px.len() / 2]
}

/// The first map: each triangulated landmark with its descriptor from the
/// current frame, seen from the keyframe and from the current frame (`current_id`).
fn initial_map(
    keyframe: &Keyframe,
    features: &Features,
    world_from_camera: &Isometry3<f64>,
    landmarks: &[(Point3<f64>, usize, usize)],
    current_id: u64,
) -> LandmarkMap {
    let keyframe_from_world = keyframe.world_from_camera.inverse();
    LandmarkMap {
        points_world_m: landmarks.iter().map(|&(p, _, _)| p).collect(),
        descriptors: landmarks
            .iter()
            .map(|&(_, query, _)| features.descriptors[query])
            .collect(),
        seen: landmarks
            .iter()
            .map(|&(_, query, train)| {
                vec![
                    Observation {
                        point_px: keyframe.features.points_px[train],
                        camera_from_world: keyframe_from_world,
                        keyframe: keyframe.id,
                    },
                    Observation {
                        point_px: features.points_px[query],
                        camera_from_world: world_from_camera.inverse(),
                        keyframe: current_id,
                    },
                ]
            })
            .collect(),
        older_keyframes: Vec::new(),
    }
}
