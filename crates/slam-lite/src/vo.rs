//! ORB visual odometry in the marker's world frame, metric.
//!
//! Contract: [`VisualOdometry::process`] takes one 8-bit gray frame (the
//! camera's size; [`VisualOdometry::process_damaged`] also the macroblocks
//! lost packets damaged, where no feature is taken), the marker's
//! `world_from_camera` if the marker is in view,
//! and the fusion filter's `world_from_camera` if the filter still knows
//! where it is; it returns this frame's `world_from_camera` from PnP against
//! its landmark map, or none. Deterministic: OpenCV's RANSAC loops seed
//! their own fixed RNG, nothing reads a clock.
//!
//! Steps (OpenCV 4.6 features2d + calib3d):
//! - ORB keypoints and descriptors on each frame; keypoints undistorted to
//!   ideal pixels, so everything after uses K alone.
//! - Matching: brute-force Hamming, 2 nearest neighbours, Lowe's ratio test,
//!   and at most one query per train descriptor (the closest).
//! - Initialisation: a first keyframe at an anchor pose (the marker, or the
//!   filter); once a later frame has `init_min_parallax_px` median parallax
//!   and an anchor `init_min_baseline_m` away, `findEssentialMat` (RANSAC) +
//!   `recoverPose` give the rotation and the direction of motion, the
//!   anchors' baseline the metric scale, and the matches are triangulated
//!   into world landmarks.
//! - Tracking: `solvePnPRansac` of the frame's keypoints matched to the
//!   landmarks, then `solvePnPRefineLM` on the inliers.
//! - Keyframes: when the camera is `keyframe_distance_m` from the keyframe
//!   or fewer than `keyframe_min_inliers` landmarks are tracked, this
//!   frame's features that are not landmarks yet are matched against the
//!   last four keyframes (oldest first: widest baseline)
//!   and triangulated (checked for depth, reprojection and ray angle), and
//!   each tracked landmark is re-triangulated (DLT) from all its keyframe
//!   observations (the first and the newest, up to 8); the map becomes this
//!   frame's tracked landmarks plus the new ones. Then a local bundle
//!   adjustment ([`crate::ba`]) refines the newest `ba_window_keyframes`
//!   keyframe poses and the map's landmarks, and drops the observations
//!   (and landmarks) it finds to be outliers.
//! - Metric scale and re-anchoring: whenever the marker is in view while
//!   tracking, the map is rescaled about the initial keyframe if the marker
//!   baseline from it has grown (the longest one sets the scale), then moved
//!   rigidly so that the pose equals the marker's, which removes the drift
//!   accumulated without it.
//! - Failure: a frame with fewer than `min_inliers` PnP inliers (counted
//!   again under the refined pose), or whose pose jumps more than
//!   `max_step_m`, gives no pose; after `reinit_after_failures` failed
//!   frames in a row the map is dropped and initialisation restarts at the
//!   anchor.

use std::collections::{BTreeMap, HashSet};

use nalgebra::{Isometry3, Matrix3, Matrix3x4, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, DMatch, KeyPoint, Mat, Point2d, Point3d, Vector};
use opencv::prelude::*;
use opencv::{calib3d, features2d};
use serde::Deserialize;

use crate::ba;
use crate::error::OpenCvContext;
use crate::{CameraModel, SlamError};
use skyframe_msgs::DamagedMacroblocks;

/// ORB's detection mask for a picture of `size`: empty (everywhere) for a
/// whole picture, else 0 on every damaged macroblock (the last row and
/// column of the map stand for all beyond them) and 255 elsewhere.
fn damage_mask(size: core::Size, damaged_mbs: &DamagedMacroblocks) -> Result<Mat, SlamError> {
    if damaged_mbs.is_whole() {
        return Ok(Mat::default());
    }
    let mut mask = Mat::new_rows_cols_with_default(
        size.height,
        size.width,
        core::CV_8UC1,
        core::Scalar::all(255.0),
    )
    .call("Mat::new_rows_cols_with_default")?;
    let side = DamagedMacroblocks::SIDE_PX as i32;
    for (row, bits) in damaged_mbs.rows.iter().enumerate() {
        for column in (0..DamagedMacroblocks::MAX_COLUMNS).filter(|c| bits & (1 << c) != 0) {
            // Both below 64: they fit an i32.
            let (x, y) = (column as i32 * side, row as i32 * side);
            let last_row = row == DamagedMacroblocks::MAX_ROWS - 1;
            let last_column = column == DamagedMacroblocks::MAX_COLUMNS - 1;
            let width = if last_column { size.width - x } else { side };
            let height = if last_row { size.height - y } else { side };
            let rect = core::Rect::new(x, y, width, height)
                & core::Rect::new(0, 0, size.width, size.height);
            if rect.width > 0 && rect.height > 0 {
                let mut block = Mat::roi_mut(&mut mask, rect).call("Mat::roi_mut")?;
                block
                    .set_to_def(&core::Scalar::all(0.0))
                    .call("Mat::set_to")?;
            }
        }
    }
    Ok(mask)
}

/// ORB descriptors are 256 bits.
const DESCRIPTOR_BYTES: usize = 32;
/// Keyframe observations kept per landmark for its re-triangulation.
const MAX_OBSERVATIONS: usize = 8;
/// ORB's pyramid: each level 1.2× smaller.
const ORB_SCALE_FACTOR: f64 = 1.2;
/// Keyframes before the newest that new landmarks are triangulated against.
const OLDER_KEYFRAMES: usize = 3;
/// Landmarks nearer than this to a camera are triangulation noise, m.
const MIN_DEPTH_M: f64 = 0.05;

/// Visual-odometry settings (serde: unknown keys rejected, every field defaulted).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoConfig {
    /// ORB keypoints kept per frame.
    pub max_features: u32,
    /// ORB pyramid levels (scale 1.2 between levels).
    pub pyramid_levels: u32,
    /// FAST corner threshold of ORB, grey levels.
    pub fast_threshold: u32,
    /// Lowe's ratio: best / second-best Hamming distance must be below this.
    pub match_ratio: f64,
    /// PnP RANSAC inlier threshold, px.
    pub ransac_reprojection_px: f64,
    /// Fewer PnP inliers than this: no pose.
    pub min_inliers: u32,
    /// At least this many inliers: a good pose (else weak, the tracker degrades).
    pub good_inliers: u32,
    /// A new keyframe once the camera is this far from the keyframe, m.
    pub keyframe_distance_m: f64,
    /// Or once fewer landmarks than this are tracked, if the camera is at
    /// least `keyframe_min_baseline_m` from the keyframe (triangulation
    /// needs a baseline).
    pub keyframe_min_inliers: u32,
    pub keyframe_min_baseline_m: f64,
    /// A PnP pose farther than this from the previous VO pose is a wrong
    /// solution and is rejected, m.
    pub max_step_m: f64,
    pub init_min_parallax_px: f64,
    pub init_min_baseline_m: f64,
    /// Triangulated rays must meet at this angle or more, degrees.
    pub min_triangulation_angle_deg: f64,
    pub reinit_after_failures: u32,
    /// Local bundle adjustment at each keyframe over the newest this many
    /// keyframes (older ones held fixed); 0 = off.
    pub ba_window_keyframes: u32,
    /// Levenberg–Marquardt iterations of one adjustment.
    pub ba_max_iterations: u32,
    /// Reprojection residuals beyond this count linearly (Huber), px.
    pub ba_huber_px: f64,
}

impl Default for VoConfig {
    fn default() -> Self {
        VoConfig {
            max_features: 1000,
            pyramid_levels: 4,
            fast_threshold: 12,
            match_ratio: 0.8,
            ransac_reprojection_px: 2.0,
            min_inliers: 20,
            good_inliers: 50,
            keyframe_distance_m: 0.25,
            keyframe_min_inliers: 150,
            keyframe_min_baseline_m: 0.08,
            max_step_m: 0.5,
            init_min_parallax_px: 20.0,
            init_min_baseline_m: 0.3,
            min_triangulation_angle_deg: 3.0,
            reinit_after_failures: 15,
            ba_window_keyframes: 5,
            ba_max_iterations: 10,
            ba_huber_px: 1.5,
        }
    }
}

impl VoConfig {
    pub fn validate(&self) -> Result<(), SlamError> {
        let invalid = |field, expected, value| SlamError::InvalidTrackerField {
            field,
            expected,
            value,
        };
        let counts = [
            ("vo.max_features", self.max_features),
            ("vo.pyramid_levels", self.pyramid_levels),
            ("vo.min_inliers", self.min_inliers),
            ("vo.good_inliers", self.good_inliers),
            ("vo.keyframe_min_inliers", self.keyframe_min_inliers),
        ];
        if self.ba_window_keyframes > 64 {
            return Err(invalid(
                "vo.ba_window_keyframes",
                "in 0..=64",
                f64::from(self.ba_window_keyframes),
            ));
        }
        if self.ba_max_iterations > 1000 {
            return Err(invalid(
                "vo.ba_max_iterations",
                "in 0..=1000",
                f64::from(self.ba_max_iterations),
            ));
        }
        for (field, value) in counts {
            if value == 0 || value > 100_000 {
                return Err(invalid(field, "in 1..=100000", f64::from(value)));
            }
        }
        if self.fast_threshold > 255 {
            return Err(invalid(
                "vo.fast_threshold",
                "<= 255",
                f64::from(self.fast_threshold),
            ));
        }
        if self.min_inliers < 6 {
            return Err(invalid(
                "vo.min_inliers",
                ">= 6 (PnP RANSAC needs a sample and support)",
                f64::from(self.min_inliers),
            ));
        }
        if self.good_inliers < self.min_inliers {
            return Err(invalid(
                "vo.good_inliers",
                ">= vo.min_inliers",
                f64::from(self.good_inliers),
            ));
        }
        if !(self.match_ratio.is_finite() && self.match_ratio > 0.0 && self.match_ratio <= 1.0) {
            return Err(invalid("vo.match_ratio", "in (0, 1]", self.match_ratio));
        }
        let positive = [
            ("vo.ransac_reprojection_px", self.ransac_reprojection_px),
            ("vo.keyframe_distance_m", self.keyframe_distance_m),
            ("vo.keyframe_min_baseline_m", self.keyframe_min_baseline_m),
            ("vo.max_step_m", self.max_step_m),
            ("vo.init_min_baseline_m", self.init_min_baseline_m),
            (
                "vo.min_triangulation_angle_deg",
                self.min_triangulation_angle_deg,
            ),
            ("vo.ba_huber_px", self.ba_huber_px),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, "finite and > 0", value));
            }
        }
        if !(self.init_min_parallax_px.is_finite() && self.init_min_parallax_px >= 0.0) {
            return Err(invalid(
                "vo.init_min_parallax_px",
                "finite and >= 0",
                self.init_min_parallax_px,
            ));
        }
        Ok(())
    }
}

/// How much one frame's VO pose can be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoQuality {
    /// At least `good_inliers` PnP inliers.
    Good,
    /// Between `min_inliers` and `good_inliers`.
    Weak,
    /// No pose this frame (initialising, too few features or inliers).
    Failed,
}

/// One frame's VO answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoOutput {
    pub world_from_camera: Option<Isometry3<f64>>,
    pub quality: VoQuality,
    pub inliers: u32,
}

impl VoOutput {
    const FAILED: VoOutput = VoOutput {
        world_from_camera: None,
        quality: VoQuality::Failed,
        inliers: 0,
    };
}

/// Moves every landmark with `point` and every camera pose in the map
/// with `pose` (a `world_from_camera` map).
fn transform_map(
    map: &mut LandmarkMap,
    keyframe: &mut Keyframe,
    point: impl Fn(Point3<f64>) -> Point3<f64>,
    pose: impl Fn(Isometry3<f64>) -> Isometry3<f64>,
) {
    for p in &mut map.points_world_m {
        *p = point(*p);
    }
    for seen in map.seen.iter_mut().flatten() {
        seen.camera_from_world = pose(seen.camera_from_world.inverse()).inverse();
    }
    keyframe.world_from_camera = pose(keyframe.world_from_camera);
    for older in &mut map.older_keyframes {
        older.world_from_camera = pose(older.world_from_camera);
    }
}

/// The initial keyframe's marker position, in the world and in the map
/// (which re-anchoring moves), and the longest marker baseline from it
/// that has set the map's scale.
#[derive(Debug, Clone, Copy)]
struct ScaleAnchor {
    world_m: Point3<f64>,
    map_m: Point3<f64>,
    baseline_m: f64,
}

/// A PnP pose and its (query keypoint, landmark) inlier pairs.
type PnpFix = (Isometry3<f64>, Vec<(usize, usize)>);

/// One frame's ORB features, ready for [`VisualOdometry::process_frame`].
pub struct DetectedFrame(Features);

/// One frame's features (ideal pixels) and descriptors.
struct Features {
    points_px: Vec<Point2d>,
    descriptors: Vec<[u8; DESCRIPTOR_BYTES]>,
}

struct Keyframe {
    id: u64,
    features: Features,
    world_from_camera: Isometry3<f64>,
    /// Whether `world_from_camera` came from the marker (else from the filter or PnP).
    from_marker: bool,
}

/// World landmarks and the descriptor each was last seen with.
struct LandmarkMap {
    points_world_m: Vec<Point3<f64>>,
    descriptors: Vec<[u8; DESCRIPTOR_BYTES]>,
    /// Where each landmark was seen at keyframes (the first, then the
    /// newest up to [`MAX_OBSERVATIONS`]): at each keyframe it is
    /// re-triangulated from all of them.
    seen: Vec<Vec<Observation>>,
    /// The keyframes before the newest, oldest first, at most
    /// [`OLDER_KEYFRAMES`]: new landmarks are triangulated against them too,
    /// for wider baselines than the newest keyframe's alone.
    older_keyframes: Vec<Keyframe>,
}

#[derive(Debug, Clone, Copy)]
struct Observation {
    point_px: Point2d,
    /// The keyframe's pose; every observation of one keyframe holds the
    /// same copy (map moves and bundle adjustment update them all).
    camera_from_world: Isometry3<f64>,
    keyframe: u64,
}

enum VoState {
    Empty,
    Initialising(Keyframe),
    Tracking {
        map: LandmarkMap,
        keyframe: Keyframe,
        world_from_camera: Isometry3<f64>,
    },
}

/// The odometry of one camera.
pub struct VisualOdometry {
    config: VoConfig,
    camera: CameraModel,
    k: Matrix3<f64>,
    camera_matrix: Mat,
    distortion: Mat,
    undistort: bool,
    orb: core::Ptr<features2d::ORB>,
    matcher: core::Ptr<features2d::BFMatcher>,
    state: VoState,
    failures: u32,
    scale_anchor: Option<ScaleAnchor>,
    next_keyframe_id: u64,
}

impl VisualOdometry {
    pub fn new(config: VoConfig, camera: CameraModel) -> Result<Self, SlamError> {
        config.validate()?;
        camera.validate()?;
        let k = camera.camera_matrix();
        let rows: [[f64; 3]; 3] = [
            [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
            [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
            [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
        ];
        let camera_matrix = Mat::from_slice_2d(&rows).call("Mat::from_slice_2d(K)")?;
        let distortion =
            Mat::from_slice_2d(&[camera.distortion]).call("Mat::from_slice_2d(distortion)")?;
        // validate() bounds every count to 100000, so these casts are exact.
        let orb = features2d::ORB::create(
            config.max_features as i32,
            ORB_SCALE_FACTOR as f32,
            config.pyramid_levels as i32,
            31,
            0,
            2,
            features2d::ORB_ScoreType::HARRIS_SCORE,
            31,
            config.fast_threshold as i32,
        )
        .call("features2d::ORB::create")?;
        let matcher =
            features2d::BFMatcher::create(core::NORM_HAMMING, false).call("BFMatcher::create")?;
        Ok(VisualOdometry {
            config,
            camera,
            k,
            camera_matrix,
            distortion,
            undistort: camera.distortion.iter().any(|&d| d != 0.0),
            orb,
            matcher,
            state: VoState::Empty,
            failures: 0,
            scale_anchor: None,
            next_keyframe_id: 0,
        })
    }

    /// Drops the map (and the marker's scale anchor): the next frames
    /// initialise a new one, anchored by the marker or the caller's prior.
    /// For a map the caller found inconsistent with its other sensors.
    pub fn reset(&mut self) {
        self.state = VoState::Empty;
        self.failures = 0;
        self.scale_anchor = None;
    }

    /// Whether a landmark map is being tracked.
    pub fn is_tracking(&self) -> bool {
        matches!(self.state, VoState::Tracking { .. })
    }

    /// One frame. `marker_world_from_camera`: the marker's pose of this
    /// frame, if in view; `prior_world_from_camera`: the filter's, if it
    /// still knows. Either anchors an initialisation; the marker also
    /// re-anchors a tracked map.
    pub fn process(
        &mut self,
        gray: &Mat,
        marker_world_from_camera: Option<Isometry3<f64>>,
        prior_world_from_camera: Option<Isometry3<f64>>,
    ) -> Result<VoOutput, SlamError> {
        self.process_damaged(
            gray,
            &DamagedMacroblocks::default(),
            marker_world_from_camera,
            prior_world_from_camera,
        )
    }

    /// [`Self::process`] on a picture of which lost video packets damaged
    /// `damaged_mbs`: no feature is taken from a damaged macroblock.
    pub fn process_damaged(
        &mut self,
        gray: &Mat,
        damaged_mbs: &DamagedMacroblocks,
        marker_world_from_camera: Option<Isometry3<f64>>,
        prior_world_from_camera: Option<Isometry3<f64>>,
    ) -> Result<VoOutput, SlamError> {
        let frame = self.detect_frame_damaged(gray, damaged_mbs)?;
        self.process_frame(frame, marker_world_from_camera, prior_world_from_camera)
    }

    /// The first half of [`Self::process`]: ORB on the frame.
    pub fn detect_frame(&mut self, gray: &Mat) -> Result<DetectedFrame, SlamError> {
        self.detect_frame_damaged(gray, &DamagedMacroblocks::default())
    }

    /// ORB on the frame outside its damaged macroblocks. Concealment fills
    /// them with an older picture's blocks, whose features match the map
    /// where the camera was then: on the lossy emulator path VO poses came
    /// up to 0.7 m off at a sigma of 0.14 m with them.
    pub fn detect_frame_damaged(
        &mut self,
        gray: &Mat,
        damaged_mbs: &DamagedMacroblocks,
    ) -> Result<DetectedFrame, SlamError> {
        let size = gray.size().call("Mat::size")?;
        if size.width != self.camera.width_px as i32 || size.height != self.camera.height_px as i32
        {
            return Err(SlamError::ImageSizeMismatch {
                width_px: size.width,
                height_px: size.height,
                camera_width_px: self.camera.width_px,
                camera_height_px: self.camera.height_px,
            });
        }
        if gray.typ() != core::CV_8UC1 {
            return Err(SlamError::UnsupportedImageType(gray.typ()));
        }
        let mask = damage_mask(size, damaged_mbs)?;
        self.detect(gray, &mask).map(DetectedFrame)
    }

    /// The second half of [`Self::process`], on a frame from [`Self::detect_frame`].
    pub fn process_frame(
        &mut self,
        frame: DetectedFrame,
        marker_world_from_camera: Option<Isometry3<f64>>,
        prior_world_from_camera: Option<Isometry3<f64>>,
    ) -> Result<VoOutput, SlamError> {
        let DetectedFrame(features) = frame;
        let anchor = marker_world_from_camera.or(prior_world_from_camera);
        let state = std::mem::replace(&mut self.state, VoState::Empty);
        let (state, output) = match state {
            VoState::Empty => (
                self.start(features, anchor, marker_world_from_camera.is_some()),
                VoOutput::FAILED,
            ),
            VoState::Initialising(keyframe) => {
                self.initialise(keyframe, features, marker_world_from_camera, anchor)?
            }
            VoState::Tracking {
                map,
                keyframe,
                world_from_camera,
            } => self.track(
                map,
                keyframe,
                world_from_camera,
                features,
                marker_world_from_camera,
                anchor,
            )?,
        };
        self.state = state;
        Ok(output)
    }

    fn keyframe_id(&mut self) -> u64 {
        let id = self.next_keyframe_id;
        self.next_keyframe_id = self.next_keyframe_id.wrapping_add(1);
        id
    }

    fn start(
        &mut self,
        features: Features,
        anchor: Option<Isometry3<f64>>,
        from_marker: bool,
    ) -> VoState {
        match anchor {
            Some(world_from_camera) if !features.points_px.is_empty() => {
                VoState::Initialising(Keyframe {
                    id: self.keyframe_id(),
                    features,
                    world_from_camera,
                    from_marker,
                })
            }
            _ => VoState::Empty,
        }
    }

    fn initialise(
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
        let mut parallax_px: Vec<f64> = matches
            .iter()
            .map(|&(query, train)| {
                let a = features.points_px[query];
                let b = keyframe.features.points_px[train];
                ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt()
            })
            .collect();
        parallax_px.sort_by(f64::total_cmp);
        let median_parallax_px = parallax_px[parallax_px.len() / 2];
        if median_parallax_px < self.config.init_min_parallax_px
            || baseline_m < self.config.init_min_baseline_m
        {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        }
        let points_keyframe: Vector<Point2d> = matches
            .iter()
            .map(|&(_, train)| keyframe.features.points_px[train])
            .collect();
        let points_current: Vector<Point2d> = matches
            .iter()
            .map(|&(query, _)| features.points_px[query])
            .collect();
        let mut mask = Mat::default();
        let essential = calib3d::find_essential_mat_matrix(
            &points_keyframe,
            &points_current,
            &self.camera_matrix,
            calib3d::RANSAC,
            0.999,
            1.0,
            &mut mask,
        )
        .call("calib3d::findEssentialMat")?;
        if essential.rows() < 3 || essential.cols() != 3 {
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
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
            return Ok((VoState::Initialising(keyframe), VoOutput::FAILED));
        }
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
        let keyframe_from_world = keyframe.world_from_camera.inverse();
        let current_id = self.keyframe_id();
        let current_from_marker = marker_world_from_camera.is_some();
        let map = LandmarkMap {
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
        };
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

    fn track(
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
                    transform_map(&mut map, &mut keyframe, about, pose);
                    world_from_camera = pose(world_from_camera);
                    anchor.baseline_m = baseline_world_m;
                }
            }
            // Re-anchor: move the map so that this frame's pose is the marker's.
            let correction = marker * world_from_camera.inverse();
            transform_map(
                &mut map,
                &mut keyframe,
                |p| correction * p,
                |pose| correction * pose,
            );
            if let Some(anchor) = &mut self.scale_anchor {
                anchor.map_m = correction * anchor.map_m;
            }
            world_from_camera = marker;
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
    fn local_bundle_adjustment(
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

    fn quality(&self, inliers: u32) -> VoQuality {
        if inliers >= self.config.good_inliers {
            VoQuality::Good
        } else if inliers >= self.config.min_inliers {
            VoQuality::Weak
        } else {
            VoQuality::Failed
        }
    }

    /// PnP of the frame against the map: the pose and the (query keypoint,
    /// landmark) inlier pairs, or `None` below `min_inliers`.
    fn locate_in_map(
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

    /// ORB on the frame, keypoints in ideal (undistorted) pixels.
    /// ORB where `mask` is non-zero (an empty mask: everywhere).
    fn detect(&mut self, gray: &Mat, mask: &Mat) -> Result<Features, SlamError> {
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
    fn match_descriptors(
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

    /// Linear (DLT) triangulation of one landmark from its keyframe
    /// observations, kept only if in front of every camera and within the
    /// RANSAC threshold of every observation, with the first and the last
    /// rays at least the minimum angle apart.
    fn triangulate_views(&self, seen: &[Observation]) -> Option<Point3<f64>> {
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
    fn triangulate(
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

/// A 3×1 Mat for rvec/tvec.
fn pose_vector(v: &Vector3<f64>) -> Result<Mat, SlamError> {
    Mat::from_slice(&[v.x, v.y, v.z])
        .call("Mat::from_slice(pose vector)")?
        .try_clone()
        .call("Mat::try_clone")
}

fn vector3(mat: &Mat) -> Result<Vector3<f64>, SlamError> {
    let mut out = Vector3::zeros();
    for i in 0..3 {
        out[i] = *mat.at::<f64>(i as i32).call("Mat::at<f64>(vector)")?;
    }
    Ok(out)
}

fn matrix3(mat: &Mat) -> Result<Matrix3<f64>, SlamError> {
    let mut out = Matrix3::zeros();
    for row in 0..3 {
        for col in 0..3 {
            out[(row, col)] = *mat
                .at_2d::<f64>(row as i32, col as i32)
                .call("Mat::at_2d<f64>(matrix)")?;
        }
    }
    Ok(out)
}
#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::synthetic::{RoomScene, look_at};
    use crate::{MarkerConfig, MarkerLocator};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The camera's true pose `s_m` along a path along +x at ~1.3 m height,
    /// 1.6 m from the marker's row, looking across the room and down, with a
    /// gentle yaw, height and roll sway; the marker is in view for about the
    /// first 1.5 m.
    pub(crate) fn path_pose(s_m: f64) -> Isometry3<f64> {
        let eye = Point3::new(-0.9 + s_m, -1.6, 1.3 + 0.1 * (s_m * 2.0).sin());
        let yaw = 0.25 * (s_m * 1.7).sin();
        let target = eye + Vector3::new(yaw.sin(), yaw.cos(), -0.75);
        look_at(eye, target, 3.0 * (s_m * 2.3).sin())
    }

    /// Runs VO along the path with the marker used for the first 1.2 m
    /// only; returns (error at the end, path length since the last
    /// marker frame, max error) in metres.
    fn drift_run_with(seed: u64, config: VoConfig) -> (f64, f64, f64) {
        let camera = CameraModel::BEBOP2_STREAM;
        let marker = MarkerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
        let locator = MarkerLocator::new(marker, camera).unwrap();
        let mut vo = VisualOdometry::new(config, camera).unwrap();
        let step_m = 0.04;
        let steps = 118;
        const MARKER_PATH_M: f64 = 1.2;
        let mut last_marker_step = 0;
        let mut end_error = f64::NAN;
        let mut max_error: f64 = 0.0;
        for i in 0..=steps {
            let truth = path_pose(i as f64 * step_m);
            let image = scene.render(&camera, &truth, 0.8, 3.0, &mut rng).unwrap();
            // The marker anchors the first MARKER_PATH_M, then is ignored.
            let fix = if i as f64 * step_m <= MARKER_PATH_M {
                locator.locate(&image).unwrap().map(|f| f.world_from_camera)
            } else {
                None
            };
            if fix.is_some() {
                last_marker_step = i;
            }
            let marker_gone = i as f64 * step_m > MARKER_PATH_M;
            let out = vo.process(&image, fix, None).unwrap();
            if let Some(pose) = out.world_from_camera {
                let error = (pose.translation.vector - truth.translation.vector).norm();
                end_error = if i == steps { error } else { f64::NAN };
                if marker_gone {
                    max_error = max_error.max(error);
                }
            }
        }
        let travelled_m: f64 = (last_marker_step..steps)
            .map(|i| {
                (path_pose((i + 1) as f64 * step_m).translation.vector
                    - path_pose(i as f64 * step_m).translation.vector)
                    .norm()
            })
            .sum();
        (end_error, travelled_m, max_error)
    }

    fn drift_run(seed: u64) -> (f64, f64, f64) {
        drift_run_with(seed, VoConfig::default())
    }

    /// VO alone over 1.2 m (the marker for the first 0.6 m): two runs give
    /// bit-identical poses, and they differ from a run without the bundle
    /// adjustment (so it ran and moved them).
    #[test]
    fn vo_poses_with_bundle_adjustment_are_bit_identical_across_runs() {
        let camera = CameraModel::BEBOP2_STREAM;
        let marker = MarkerConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let scene = RoomScene::new(&marker, 10.0, 3.0, 0.004, &mut rng).unwrap();
        let locator = MarkerLocator::new(marker, camera).unwrap();
        let frames: Vec<(Mat, Option<Isometry3<f64>>)> = (0..30u32)
            .map(|i| {
                let s_m = f64::from(i) * 0.04;
                let image = scene
                    .render(&camera, &path_pose(s_m), 0.8, 3.0, &mut rng)
                    .unwrap();
                let fix = (s_m <= 0.6)
                    .then(|| locator.locate(&image).unwrap().map(|f| f.world_from_camera))
                    .flatten();
                (image, fix)
            })
            .collect();
        let run = |config: VoConfig| {
            let mut vo = VisualOdometry::new(config, camera).unwrap();
            frames
                .iter()
                .map(|(image, fix)| vo.process(image, *fix, None).unwrap())
                .collect::<Vec<_>>()
        };
        let first = run(VoConfig::default());
        assert!(
            first[20..]
                .iter()
                .all(|out| out.world_from_camera.is_some()),
            "{first:?}"
        );
        assert_eq!(first, run(VoConfig::default()));
        let without = run(VoConfig {
            ba_window_keyframes: 0,
            ..VoConfig::default()
        });
        assert_ne!(first, without);
    }

    /// The target: 5 % of the distance, on every one of the five
    /// room textures (seeds 11-15; docs/slam-lite.md has the figures).
    #[test]
    fn vo_drift_over_3m_without_the_marker_within_5_percent() {
        let runs: Vec<(u64, f64, f64, f64)> = [11, 12, 13, 14, 15]
            .into_iter()
            .map(|seed| {
                let (end_error_m, travelled_m, max_error_m) = drift_run(seed);
                eprintln!(
                    "seed {seed}: VO without the marker: {travelled_m:.2} m travelled, end error {end_error_m:.4} m = {:.2} %, max {max_error_m:.4} m",
                    100.0 * end_error_m / travelled_m
                );
                (seed, end_error_m, travelled_m, max_error_m)
            })
            .collect();
        for (seed, end_error_m, travelled_m, _) in runs {
            assert!(travelled_m >= 3.0, "seed {seed}: {travelled_m}");
            assert!(
                end_error_m <= 0.05 * travelled_m,
                "seed {seed}: {end_error_m} over {travelled_m}"
            );
        }
    }
}

#[cfg(test)]
mod render_consistency_tests {
    use super::*;
    use crate::MarkerConfig;
    use crate::synthetic::RoomScene;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn ray_cast(world_from_camera: &Isometry3<f64>, k: &Matrix3<f64>, px: Point2d) -> Point3<f64> {
        let dir_c = Vector3::new(
            (px.x - k[(0, 2)]) / k[(0, 0)],
            (px.y - k[(1, 2)]) / k[(1, 1)],
            1.0,
        );
        let dir = world_from_camera.rotation * dir_c;
        let o = world_from_camera.translation.vector;
        let mut best = f64::INFINITY;
        for (axis, value) in [(2usize, 0.0), (0, 4.0), (0, -4.0), (1, 4.0), (1, -4.0)] {
            if dir[axis].abs() < 1e-12 {
                continue;
            }
            let t = (value - o[axis]) / dir[axis];
            if t > 0.0 && t < best {
                best = t;
            }
        }
        Point3::from(o + dir * best)
    }

    /// Matched ORB keypoints of two RoomScene views agree with the scene's
    /// own geometry (ray cast onto the floor and walls): no bias, so the
    /// VO drift figures measure VO, not the renderer.
    #[test]
    fn matched_keypoints_agree_with_ray_cast_geometry() {
        let camera = CameraModel::BEBOP2_STREAM;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let scene = RoomScene::new(&MarkerConfig::default(), 8.0, 3.0, 0.004, &mut rng).unwrap();
        let mut vo = VisualOdometry::new(VoConfig::default(), camera).unwrap();
        let a = super::tests::path_pose(0.5);
        let b = super::tests::path_pose(0.75);
        for (blur, noise) in [(0.0, 0.0), (0.8, 3.0)] {
            let ia = scene.render(&camera, &a, blur, noise, &mut rng).unwrap();
            let ib = scene.render(&camera, &b, blur, noise, &mut rng).unwrap();
            let fa = vo.detect(&ia, &Mat::default()).unwrap();
            let fb = vo.detect(&ib, &Mat::default()).unwrap();
            let matches = vo
                .match_descriptors(&fb.descriptors, &fa.descriptors)
                .unwrap();
            let k = vo.k;
            let mut sum = (0.0, 0.0);
            let mut n = 0.0;
            let mut sq = 0.0;
            for &(q, t) in &matches {
                let p = ray_cast(&a, &k, fa.points_px[t]);
                let pc = b.inverse() * p;
                let u = k[(0, 0)] * pc.x / pc.z + k[(0, 2)];
                let v = k[(1, 1)] * pc.y / pc.z + k[(1, 2)];
                let (dx, dy) = (fb.points_px[q].x - u, fb.points_px[q].y - v);
                if dx.abs() < 5.0 && dy.abs() < 5.0 {
                    sum.0 += dx;
                    sum.1 += dy;
                    n += 1.0;
                    sq += dx * dx + dy * dy;
                }
            }
            let (mean_x, mean_y, rms) = (sum.0 / n, sum.1 / n, (sq / n).sqrt());
            eprintln!(
                "blur {blur}: {} matches, {n} within 5 px, mean ({mean_x:.3}, {mean_y:.3}) px, rms {rms:.3} px",
                matches.len()
            );
            assert!(n > 200.0, "{n}");
            assert!(
                mean_x.abs() < 0.1 && mean_y.abs() < 0.1,
                "{mean_x} {mean_y}"
            );
            assert!(rms < 1.5, "{rms}");
        }
    }
}

#[cfg(test)]
mod damage_mask_tests {
    use super::*;
    use crate::MarkerConfig;
    use crate::synthetic::RoomScene;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// No feature comes from a damaged macroblock, the last row and column
    /// of the map standing for all beyond; a whole picture is unmasked.
    #[test]
    fn features_avoid_damaged_macroblocks() {
        let camera = CameraModel::BEBOP2_STREAM;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let scene = RoomScene::new(&MarkerConfig::default(), 8.0, 3.0, 0.004, &mut rng).unwrap();
        let image = scene
            .render(&camera, &super::tests::path_pose(0.5), 0.0, 0.0, &mut rng)
            .unwrap();
        let mut vo = VisualOdometry::new(VoConfig::default(), camera).unwrap();
        let whole = vo.detect_frame(&image).unwrap().0.points_px.len();
        // The left half (columns 0-26 of 54) and the bottom row (29).
        let mut damaged = DamagedMacroblocks::default();
        for row in 0..30 {
            for column in 0..27 {
                damaged.mark(row, column);
            }
        }
        for column in 0..54 {
            damaged.mark(29, column);
        }
        let DetectedFrame(features) = vo.detect_frame_damaged(&image, &damaged).unwrap();
        assert!(whole > 200 && !features.points_px.is_empty(), "{whole}");
        // Undistorted points move by a few pixels at most.
        for p in &features.points_px {
            assert!(p.x >= 27.0 * 16.0 - 4.0 && p.y < 29.0 * 16.0 + 4.0, "{p:?}");
        }
        // Folded: on a picture wider than the map, its last column (63)
        // stands for every column beyond.
        let mut edges = DamagedMacroblocks::default();
        for row in 0..32 {
            edges.mark(row, 63);
            edges.mark(row, 0);
        }
        let mask = damage_mask(core::Size::new(1100, 600), &edges).unwrap();
        assert_eq!(core::count_non_zero(&mask).unwrap(), (1008 - 16) * 600);
        assert!(
            damage_mask(core::Size::new(856, 480), &DamagedMacroblocks::default())
                .unwrap()
                .empty()
        );
    }
}
