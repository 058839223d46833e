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
//!   and an anchor `init_min_baseline_m` away, `findEssentialMat` (RANSAC,
//!   at most 200 iterations) + `recoverPose` give the inlier matches, the
//!   rotation and the direction of motion, the anchors' baseline the metric
//!   scale (with the marker in view in both frames, the marker's pose is
//!   the current pose), and the inliers are triangulated into world
//!   landmarks.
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

mod features;
mod initialise;
mod mapping;
mod track;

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

    fn quality(&self, inliers: u32) -> VoQuality {
        if inliers >= self.config.good_inliers {
            VoQuality::Good
        } else if inliers >= self.config.min_inliers {
            VoQuality::Weak
        } else {
            VoQuality::Failed
        }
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
pub(crate) mod tests;

#[cfg(test)]
mod render_consistency_tests;

#[cfg(test)]
mod damage_mask_tests;
