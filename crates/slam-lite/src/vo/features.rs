//! ORB features of a frame and their matching against the map.

use super::*;

impl VisualOdometry {
    /// ORB on the frame, keypoints in ideal (undistorted) pixels.
    /// ORB where `mask` is non-zero (an empty mask: everywhere).
    pub(super) fn detect(&mut self, gray: &Mat, mask: &Mat) -> Result<Features, SlamError> {
        let mut keypoints = Vector::<KeyPoint>::new();
        let mut descriptors = Mat::default();
        self.orb
            .detect_and_compute_def(gray, mask, &mut keypoints, &mut descriptors)
            .call("ORB::detectAndCompute")?;
        // ORB scales a level-L keypoint by s = 1.2^L, but level pixel p
        // covers full-resolution (p + 0.5)·s − 0.5: add the 0.5·(s − 1)
        // (0.1 px at level 1, 0.36 px at level 3) it leaves out.
        let mut points_px: Vec<Point2d> = keypoints
            .iter()
            .map(|k| {
                let shift = 0.5 * (ORB_SCALE_FACTOR.powi(k.octave()) - 1.0);
                Point2d::new(f64::from(k.pt().x) + shift, f64::from(k.pt().y) + shift)
            })
            .collect();
        if self.undistort && !points_px.is_empty() {
            let distorted: Vector<Point2d> = points_px.iter().copied().collect();
            let mut ideal = Vector::<Point2d>::new();
            calib3d::undistort_points(
                &distorted,
                &mut ideal,
                &self.camera_matrix,
                &self.distortion,
                &core::no_array(),
                &self.camera_matrix,
            )
            .call("calib3d::undistortPoints")?;
            points_px = ideal.to_vec();
        }
        let bytes = if points_px.is_empty() {
            &[][..]
        } else {
            descriptors
                .data_bytes()
                .call("Mat::data_bytes(descriptors)")?
        };
        let descriptors: Vec<[u8; DESCRIPTOR_BYTES]> = bytes
            .chunks_exact(DESCRIPTOR_BYTES)
            .filter_map(|row| row.try_into().ok())
            .collect();
        points_px.truncate(descriptors.len());
        Ok(Features {
            points_px,
            descriptors,
        })
    }

    /// (query, train) index pairs passing the ratio test, one query per train.
    pub(super) fn match_descriptors(
        &self,
        query: &[[u8; DESCRIPTOR_BYTES]],
        train: &[[u8; DESCRIPTOR_BYTES]],
    ) -> Result<Vec<(usize, usize)>, SlamError> {
        if query.len() < 2 || train.len() < 2 {
            return Ok(Vec::new());
        }
        let query_mat = Mat::from_slice_2d(query).call("Mat::from_slice_2d(query)")?;
        let train_mat = Mat::from_slice_2d(train).call("Mat::from_slice_2d(train)")?;
        let mut knn = Vector::<Vector<DMatch>>::new();
        self.matcher
            .knn_train_match_def(&query_mat, &train_mat, &mut knn, 2)
            .call("BFMatcher::knnMatch")?;
        // best[train] = (distance, query)
        let mut best: Vec<Option<(f32, usize)>> = vec![None; train.len()];
        for pair in &knn {
            let (Ok(first), Ok(second)) = (pair.get(0), pair.get(1)) else {
                continue;
            };
            if f64::from(first.distance) >= self.config.match_ratio * f64::from(second.distance) {
                continue;
            }
            let (query_index, train_index) = (first.query_idx as usize, first.train_idx as usize);
            let Some(slot) = best.get_mut(train_index) else {
                continue;
            };
            if slot.is_none_or(|(distance, _)| first.distance < distance) {
                *slot = Some((first.distance, query_index));
            }
        }
        Ok(best
            .iter()
            .enumerate()
            .filter_map(|(train_index, slot)| {
                slot.map(|(_, query_index)| (query_index, train_index))
            })
            .collect())
    }
}
