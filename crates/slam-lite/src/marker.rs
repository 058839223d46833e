//! Marker anchoring: detect the ArUco markers of a known dictionary, ids and
//! side lengths (a marker map: one marker or several, one detection pass per
//! frame), estimate each one's pose in the camera with IPPE-square, and chain
//! it with that marker's known world pose into `world_from_camera` and
//! `world_from_body`. Marker frame (OpenCV 4.6 aruco, CCW-centre pattern):
//! origin at the marker's centre, x to the right of the printed marker, y to
//! its top, z out of its face. A marker lying face up on the floor at the
//! world origin with its axes along the world's has `world_from_marker = I`.

use std::path::Path;
use std::str::FromStr;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use opencv::aruco::{self, PREDEFINED_DICTIONARY_NAME as Dict};
use opencv::core::{self, Mat, Point2f, Point3f, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgcodecs, imgproc};

use crate::error::OpenCvContext;
use crate::{CameraModel, SlamError};

/// An OpenCV 4.6 predefined ArUco dictionary, by its OpenCV name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ArucoDictionary {
    name: &'static str,
    value: Dict,
    size: i32,
}

const DICTIONARIES: &[(&str, Dict, i32)] = &[
    ("DICT_4X4_50", Dict::DICT_4X4_50, 50),
    ("DICT_4X4_100", Dict::DICT_4X4_100, 100),
    ("DICT_4X4_250", Dict::DICT_4X4_250, 250),
    ("DICT_4X4_1000", Dict::DICT_4X4_1000, 1000),
    ("DICT_5X5_50", Dict::DICT_5X5_50, 50),
    ("DICT_5X5_100", Dict::DICT_5X5_100, 100),
    ("DICT_5X5_250", Dict::DICT_5X5_250, 250),
    ("DICT_5X5_1000", Dict::DICT_5X5_1000, 1000),
    ("DICT_6X6_50", Dict::DICT_6X6_50, 50),
    ("DICT_6X6_100", Dict::DICT_6X6_100, 100),
    ("DICT_6X6_250", Dict::DICT_6X6_250, 250),
    ("DICT_6X6_1000", Dict::DICT_6X6_1000, 1000),
    ("DICT_7X7_50", Dict::DICT_7X7_50, 50),
    ("DICT_7X7_100", Dict::DICT_7X7_100, 100),
    ("DICT_7X7_250", Dict::DICT_7X7_250, 250),
    ("DICT_7X7_1000", Dict::DICT_7X7_1000, 1000),
    ("DICT_ARUCO_ORIGINAL", Dict::DICT_ARUCO_ORIGINAL, 1024),
    ("DICT_APRILTAG_16h5", Dict::DICT_APRILTAG_16h5, 30),
    ("DICT_APRILTAG_25h9", Dict::DICT_APRILTAG_25h9, 35),
    ("DICT_APRILTAG_36h10", Dict::DICT_APRILTAG_36h10, 2320),
    ("DICT_APRILTAG_36h11", Dict::DICT_APRILTAG_36h11, 587),
];

impl ArucoDictionary {
    /// DICT_4X4_50, the default of `skyframe locate`.
    pub const DEFAULT: ArucoDictionary = ArucoDictionary {
        name: "DICT_4X4_50",
        value: Dict::DICT_4X4_50,
        size: 50,
    };

    pub fn name(&self) -> &'static str {
        self.name
    }

    /// How many marker ids it holds (valid ids are 0..size).
    pub fn size(&self) -> i32 {
        self.size
    }

    /// The OpenCV dictionary object.
    pub fn load(&self) -> Result<core::Ptr<aruco::Dictionary>, SlamError> {
        aruco::get_predefined_dictionary(self.value).call("aruco::getPredefinedDictionary")
    }
}

impl FromStr for ArucoDictionary {
    type Err = SlamError;

    /// Accepts the OpenCV name, case-insensitively, with or without `DICT_`.
    fn from_str(text: &str) -> Result<Self, SlamError> {
        let wanted = text.trim().to_ascii_uppercase();
        let wanted = wanted.strip_prefix("DICT_").unwrap_or(&wanted);
        DICTIONARIES
            .iter()
            .find(|(name, _, _)| name[5..].eq_ignore_ascii_case(wanted))
            .map(|&(name, value, size)| ArucoDictionary { name, value, size })
            .ok_or_else(|| SlamError::UnknownDictionary(text.to_owned()))
    }
}

/// Which marker anchors the world, and where it lies in it.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerConfig {
    pub dictionary: ArucoDictionary,
    pub id: i32,
    /// Side of the black square, metres.
    pub size_m: f64,
    pub world_from_marker: Isometry3<f64>,
}

impl Default for MarkerConfig {
    /// DICT_4X4_50 id 0, 0.20 m, face up at the world origin.
    fn default() -> Self {
        MarkerConfig {
            dictionary: ArucoDictionary::DEFAULT,
            id: 0,
            size_m: 0.20,
            world_from_marker: Isometry3::identity(),
        }
    }
}

/// One marker-based pose.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerFix {
    /// Which of the locator's markers ([`MarkerLocator::markers`]) it is.
    pub marker_index: usize,
    pub world_from_camera: Isometry3<f64>,
    pub world_from_body: Isometry3<f64>,
    pub camera_from_marker: Isometry3<f64>,
    /// Detected corners (marker's top-left, top-right, bottom-right, bottom-left), pixels.
    pub corners_px: [[f64; 2]; 4],
    /// RMS distance between the detected corners and the pose's reprojection, pixels.
    pub reprojection_rms_px: f64,
}

/// Finds the configured markers in frames of one camera.
pub struct MarkerLocator {
    /// Non-empty, one dictionary, distinct ids.
    markers: Vec<MarkerConfig>,
    camera: CameraModel,
    dictionary: core::Ptr<aruco::Dictionary>,
    /// Corner refinement off: finds the marker in the whole frame.
    coarse: core::Ptr<aruco::DetectorParameters>,
    /// AprilTag corner refinement, run only on a crop around the marker.
    detector: core::Ptr<aruco::DetectorParameters>,
    camera_matrix: Mat,
    distortion: Mat,
}

impl MarkerLocator {
    /// A locator for one marker.
    pub fn new(config: MarkerConfig, camera: CameraModel) -> Result<Self, SlamError> {
        Self::with_markers(vec![config], camera)
    }

    /// A locator for a marker map: every marker of one dictionary, each id
    /// once.
    pub fn with_markers(
        markers: Vec<MarkerConfig>,
        camera: CameraModel,
    ) -> Result<Self, SlamError> {
        camera.validate()?;
        let Some(first) = markers.first() else {
            return Err(SlamError::NoMarkers);
        };
        let dictionary_kind = first.dictionary;
        for (index, config) in markers.iter().enumerate() {
            if !(config.size_m.is_finite() && config.size_m > 0.0) {
                return Err(SlamError::InvalidMarkerSize(config.size_m));
            }
            if !(0..config.dictionary.size()).contains(&config.id) {
                return Err(SlamError::MarkerIdOutOfRange {
                    id: config.id,
                    dictionary: config.dictionary.name(),
                    size: config.dictionary.size(),
                });
            }
            if config.dictionary != dictionary_kind {
                return Err(SlamError::MixedMarkerDictionaries {
                    first: dictionary_kind.name(),
                    other: config.dictionary.name(),
                });
            }
            if markers[..index].iter().any(|m| m.id == config.id) {
                return Err(SlamError::DuplicateMarkerId(config.id));
            }
        }
        let dictionary = dictionary_kind.load()?;
        let mut detector =
            aruco::DetectorParameters::create().call("aruco::DetectorParameters::create")?;
        // Corners from AprilTag-style quad line fits. Measured on the 2 m test
        // views (blur σ 0.8 px): SUBPIX biases every pose ~1.3–2.4 cm too far
        // (worst 2.65 cm with a 3 px half-window; OpenCV's default window of 5
        // snaps to inner-bit corners and flips one pose), CONTOUR 5.9 cm,
        // APRILTAG 1.7 cm. See docs/slam-lite.md.
        detector.set_corner_refinement_method(aruco::CORNER_REFINE_APRILTAG);
        // AprilTag refinement costs tens of ms on a whole 856×480 frame; a
        // detection without refinement finds the marker first, and the
        // refinement then runs on a crop around it (same corners, see
        // `refined_corners`).
        let mut coarse =
            aruco::DetectorParameters::create().call("aruco::DetectorParameters::create")?;
        coarse.set_corner_refinement_method(aruco::CORNER_REFINE_NONE);
        let k = camera.camera_matrix();
        let rows: [[f64; 3]; 3] = [
            [k[(0, 0)], k[(0, 1)], k[(0, 2)]],
            [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
            [k[(2, 0)], k[(2, 1)], k[(2, 2)]],
        ];
        let camera_matrix = Mat::from_slice_2d(&rows).call("Mat::from_slice_2d(K)")?;
        let distortion =
            Mat::from_slice_2d(&[camera.distortion]).call("Mat::from_slice_2d(distortion)")?;
        Ok(MarkerLocator {
            markers,
            camera,
            dictionary,
            coarse,
            detector,
            camera_matrix,
            distortion,
        })
    }

    /// The first marker (the only one of a locator made by [`Self::new`]).
    pub fn config(&self) -> &MarkerConfig {
        // `with_markers` refuses an empty map.
        &self.markers[0]
    }

    pub fn markers(&self) -> &[MarkerConfig] {
        &self.markers
    }

    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }

    /// Tilts the camera the fixes' body poses are computed with (the
    /// framing servo moves it; the intrinsics stay).
    pub fn set_camera_tilt_down_deg(&mut self, tilt_down_deg: f64) {
        self.camera.tilt_down_deg = tilt_down_deg;
    }

    /// The pose from the first configured marker seen in `image` (8-bit gray
    /// or BGR, the camera's size), or `None` if none is detected.
    pub fn locate(&self, image: &Mat) -> Result<Option<MarkerFix>, SlamError> {
        Ok(self.locate_all(image)?.into_iter().next())
    }

    /// One pose per configured marker detected in `image`, in the order of
    /// [`Self::markers`]. If an id appears more than once, its first
    /// detection is used.
    pub fn locate_all(&self, image: &Mat) -> Result<Vec<MarkerFix>, SlamError> {
        let size = image.size().call("Mat::size")?;
        if size.width != self.camera.width_px as i32 || size.height != self.camera.height_px as i32
        {
            return Err(SlamError::ImageSizeMismatch {
                width_px: size.width,
                height_px: size.height,
                camera_width_px: self.camera.width_px,
                camera_height_px: self.camera.height_px,
            });
        }
        let gray = match image.typ() {
            core::CV_8UC1 => image.clone(),
            core::CV_8UC3 => {
                let mut gray = Mat::default();
                imgproc::cvt_color(image, &mut gray, imgproc::COLOR_BGR2GRAY, 0)
                    .call("imgproc::cvtColor")?;
                gray
            }
            other => return Err(SlamError::UnsupportedImageType(other)),
        };
        let (corners, ids) = self.detect(&gray, &self.coarse)?;
        let mut fixes = Vec::new();
        for (marker_index, config) in self.markers.iter().enumerate() {
            let Some(index) = ids.iter().position(|id| id == config.id) else {
                continue;
            };
            let coarse = corners.get(index).call("corners.get")?;
            if let Some(refined) = self.refined_corners(&gray, &coarse, config.id)? {
                fixes.push(self.fix(marker_index, config, &refined)?);
            }
        }
        Ok(fixes)
    }

    /// The pose from one marker's detected corners.
    fn fix(
        &self,
        marker_index: usize,
        config: &MarkerConfig,
        marker_corners: &Vector<Point2f>,
    ) -> Result<MarkerFix, SlamError> {
        // solvePnP on our own corner model (the same CCW-centre pattern that
        // aruco::estimatePoseSingleMarkers uses), IPPE-square then an LM polish.
        let half = (config.size_m / 2.0) as f32;
        let object: Vector<Point3f> = marker_corners_m(half)
            .iter()
            .map(|p| Point3f::new(p.x, p.y, p.z))
            .collect();
        let mut rvec_mat = Mat::default();
        let mut tvec_mat = Mat::default();
        calib3d::solve_pnp(
            &object,
            marker_corners,
            &self.camera_matrix,
            &self.distortion,
            &mut rvec_mat,
            &mut tvec_mat,
            false,
            calib3d::SOLVEPNP_IPPE_SQUARE,
        )
        .call("calib3d::solvePnP")?;
        calib3d::solve_pnp_refine_lm_def(
            &object,
            marker_corners,
            &self.camera_matrix,
            &self.distortion,
            &mut rvec_mat,
            &mut tvec_mat,
        )
        .call("calib3d::solvePnPRefineLM")?;
        let rvec = vec3(&rvec_mat)?;
        let tvec = vec3(&tvec_mat)?;
        // OpenCV's rvec is the rotation axis scaled by the angle (Rodrigues).
        let camera_from_marker = Isometry3::from_parts(
            Translation3::new(tvec[0], tvec[1], tvec[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(rvec[0], rvec[1], rvec[2])),
        );
        let reprojection_rms_px =
            self.reprojection_rms_px(&object, marker_corners, &rvec, &tvec)?;
        let world_from_camera = world_from_camera(&config.world_from_marker, &camera_from_marker);
        let mut corners_px = [[0.0; 2]; 4];
        for (slot, corner) in corners_px.iter_mut().zip(marker_corners.iter()) {
            *slot = [f64::from(corner.x), f64::from(corner.y)];
        }
        Ok(MarkerFix {
            marker_index,
            world_from_camera,
            world_from_body: world_from_camera * self.camera.body_from_camera().inverse(),
            camera_from_marker,
            corners_px,
            reprojection_rms_px,
        })
    }

    /// Every marker of the dictionary in `gray` with `parameters`: corners and ids.
    fn detect(
        &self,
        gray: &Mat,
        parameters: &core::Ptr<aruco::DetectorParameters>,
    ) -> Result<(Vector<Vector<Point2f>>, Vector<i32>), SlamError> {
        let mut corners = Vector::<Vector<Point2f>>::new();
        let mut ids = Vector::<i32>::new();
        let mut rejected = Vector::<Vector<Point2f>>::new();
        aruco::detect_markers(
            gray,
            &self.dictionary,
            &mut corners,
            &mut ids,
            parameters,
            &mut rejected,
        )
        .call("aruco::detectMarkers")?;
        Ok((corners, ids))
    }

    /// Marker `id`'s corners in `gray` with `parameters`, if detected.
    fn find(
        &self,
        gray: &Mat,
        parameters: &core::Ptr<aruco::DetectorParameters>,
        id: i32,
    ) -> Result<Option<Vector<Point2f>>, SlamError> {
        let (corners, ids) = self.detect(gray, parameters)?;
        let Some(index) = ids.iter().position(|found| found == id) else {
            return Ok(None);
        };
        corners.get(index).call("corners.get").map(Some)
    }

    /// AprilTag-refined corners, detected again in a crop around the coarse
    /// ones (half a marker side of margin, at least 24 px); on the whole
    /// frame if the crop loses the marker.
    fn refined_corners(
        &self,
        gray: &Mat,
        coarse: &Vector<Point2f>,
        id: i32,
    ) -> Result<Option<Vector<Point2f>>, SlamError> {
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
        for corner in coarse {
            min_x = min_x.min(corner.x);
            min_y = min_y.min(corner.y);
            max_x = max_x.max(corner.x);
            max_y = max_y.max(corner.y);
        }
        let margin = (0.5 * (max_x - min_x).max(max_y - min_y)).max(24.0);
        let x0 = ((min_x - margin).floor() as i32).max(0);
        let y0 = ((min_y - margin).floor() as i32).max(0);
        let x1 = ((max_x + margin).ceil() as i32).min(gray.cols());
        let y1 = ((max_y + margin).ceil() as i32).min(gray.rows());
        if x1 - x0 >= 16 && y1 - y0 >= 16 {
            let crop = Mat::roi(gray, core::Rect::new(x0, y0, x1 - x0, y1 - y0))
                .call("Mat::roi")?
                .try_clone()
                .call("Mat::try_clone")?;
            if let Some(corners) = self.find(&crop, &self.detector, id)? {
                let (dx, dy) = (x0 as f32, y0 as f32);
                return Ok(Some(
                    corners
                        .iter()
                        .map(|c| Point2f::new(c.x + dx, c.y + dy))
                        .collect(),
                ));
            }
        }
        self.find(gray, &self.detector, id)
    }

    fn reprojection_rms_px(
        &self,
        object: &Vector<Point3f>,
        detected: &Vector<Point2f>,
        rvec: &core::Vec3d,
        tvec: &core::Vec3d,
    ) -> Result<f64, SlamError> {
        let mut projected = Vector::<Point2f>::new();
        let rvec_data = [rvec[0], rvec[1], rvec[2]];
        let tvec_data = [tvec[0], tvec[1], tvec[2]];
        let rvec_mat = Mat::from_slice(&rvec_data).call("Mat::from_slice(rvec)")?;
        let tvec_mat = Mat::from_slice(&tvec_data).call("Mat::from_slice(tvec)")?;
        calib3d::project_points_def(
            object,
            &rvec_mat,
            &tvec_mat,
            &self.camera_matrix,
            &self.distortion,
            &mut projected,
        )
        .call("calib3d::projectPoints")?;
        let sum_sq: f64 = detected
            .iter()
            .zip(projected.iter())
            .map(|(d, p)| f64::from((d.x - p.x).powi(2) + (d.y - p.y).powi(2)))
            .sum();
        Ok((sum_sq / 4.0).sqrt())
    }
}

/// A 3×1 CV_64F Mat (rvec, tvec) as an OpenCV Vec3d.
fn vec3(mat: &Mat) -> Result<core::Vec3d, SlamError> {
    let mut out = [0.0; 3];
    for (i, slot) in out.iter_mut().enumerate() {
        *slot = *mat.at::<f64>(i as i32).call("Mat::at<f64>(pose vector)")?;
    }
    Ok(core::Vec3d::from(out))
}

/// The marker's corners in its own frame (OpenCV's CCW-centre pattern order:
/// top-left, top-right, bottom-right, bottom-left), metres.
pub(crate) fn marker_corners_m(half_side_m: f32) -> [Point3<f32>; 4] {
    let h = half_side_m;
    [
        Point3::new(-h, h, 0.0),
        Point3::new(h, h, 0.0),
        Point3::new(h, -h, 0.0),
        Point3::new(-h, -h, 0.0),
    ]
}

/// Eqs. (1)–(2) as implemented (docs/slam-lite.md): the rotation
/// R_wc = R_wm · R_cmᵀ and the camera centre t_wc = R_wm · (−R_cmᵀ t_cm) + t_wm.
pub(crate) fn world_from_camera(
    world_from_marker: &Isometry3<f64>,
    camera_from_marker: &Isometry3<f64>,
) -> Isometry3<f64> {
    world_from_marker * camera_from_marker.inverse()
}

/// Reads an image file as 8-bit grayscale.
pub fn read_image(path: &Path) -> Result<Mat, SlamError> {
    let read_error = |reason: String| SlamError::ImageRead {
        path: path.display().to_string(),
        reason,
    };
    let path_text = path
        .to_str()
        .ok_or_else(|| read_error("path is not UTF-8".to_owned()))?;
    if !path.is_file() {
        return Err(read_error("no such file".to_owned()));
    }
    let image = imgcodecs::imread(path_text, imgcodecs::IMREAD_GRAYSCALE)
        .map_err(|e| read_error(e.to_string()))?;
    if image.empty() {
        return Err(read_error("not a decodable image".to_owned()));
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{FloorScene, look_at};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// 120 px across the marker: 20 px cells.
    const METRES_PER_PX: f64 = 0.20 / 120.0;

    fn errors(estimated: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
        let translation_m = (estimated.translation.vector - truth.translation.vector).norm();
        let rotation_deg = estimated.rotation.angle_to(&truth.rotation).to_degrees();
        (translation_m, rotation_deg)
    }

    /// Camera poses 2 m from the marker centre, looking roughly at it from
    /// several sides and heights, with some roll and an off-centre target.
    fn poses_at_2m() -> Vec<Isometry3<f64>> {
        let mut poses = Vec::new();
        for (i, azimuth_deg) in [0.0f64, 70.0, 160.0, 250.0, 320.0].into_iter().enumerate() {
            let elevation_deg = [35.0f64, 50.0, 42.0, 60.0, 30.0][i];
            let (sa, ca) = azimuth_deg.to_radians().sin_cos();
            let (se, ce) = elevation_deg.to_radians().sin_cos();
            let eye = Point3::new(2.0 * ce * ca, 2.0 * ce * sa, 2.0 * se);
            let target = Point3::new(0.15 * sa, -0.1 * ca, 0.0);
            poses.push(look_at(eye, target, [0.0, 8.0, -5.0, 3.0, -10.0][i]));
        }
        poses
    }

    #[test]
    fn eq_1_2_match_a_hand_computed_pose() {
        // Marker 1 m ahead of a camera looking straight down from 1 m height:
        // camera z = world −z, camera x = world +x, so camera y = world −y.
        let camera_from_marker = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let world_from_marker = Isometry3::translation(0.5, 0.0, 0.0);
        let pose = world_from_camera(&world_from_marker, &camera_from_marker);
        // Marker centre sits at camera (0.1, −0.2, 1): the camera is at
        // marker (−0.1, −0.2, 1), i.e. world (0.4, −0.2, 1).
        assert!((pose.translation.vector - Vector3::new(0.4, -0.2, 1.0)).norm() < 1e-12);
        assert!((pose.rotation * Vector3::z() + Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn marker_pose_at_2m_within_target_on_noisy_blurred_views() {
        let config = MarkerConfig::default();
        let camera = CameraModel::BEBOP2_STREAM;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let scene = FloorScene::new(&config, 4.0, METRES_PER_PX, &mut rng).unwrap();
        let locator = MarkerLocator::new(config, camera).unwrap();
        let mut worst = (0.0f64, 0.0f64);
        for truth in poses_at_2m() {
            let view = scene.render(&camera, &truth, 0.8, 3.0, &mut rng).unwrap();
            let fix = locator.locate(&view).unwrap().expect("marker in view");
            let (dt, dr) = errors(&fix.world_from_camera, &truth);
            eprintln!(
                "camera at {:?}: error {:.4} m, {:.3} deg, reprojection {:.3} px",
                truth.translation.vector.as_slice(),
                dt,
                dr,
                fix.reprojection_rms_px
            );
            worst = (worst.0.max(dt), worst.1.max(dr));
        }
        eprintln!("worst: {:.4} m, {:.3} deg", worst.0, worst.1);
        // Measured with blur σ 0.8 px and noise σ 3: worst 0.0172 m, 0.345°.
        assert!(worst.0 <= 0.02, "translation error {} m", worst.0);
        assert!(worst.1 <= 0.5, "rotation error {} deg", worst.1);
    }

    #[test]
    fn body_pose_undoes_the_camera_tilt() {
        let config = MarkerConfig::default();
        let camera = CameraModel {
            tilt_down_deg: 30.0,
            body_from_camera_translation_m: [0.09, 0.0, 0.0],
            ..CameraModel::BEBOP2_STREAM
        };
        // A level body at 1 m, 1.7 m behind the marker, yawed slightly.
        let world_from_body_truth = Isometry3::from_parts(
            Translation3::new(-1.7, 0.1, 1.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.05),
        );
        let truth_camera = world_from_body_truth * camera.body_from_camera();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let scene = FloorScene::new(&config, 4.0, METRES_PER_PX, &mut rng).unwrap();
        let view = scene
            .render(&camera, &truth_camera, 0.8, 3.0, &mut rng)
            .unwrap();
        let locator = MarkerLocator::new(config, camera).unwrap();
        let fix = locator.locate(&view).unwrap().expect("marker in view");
        let (dt, dr) = errors(&fix.world_from_body, &world_from_body_truth);
        assert!(dt < 0.03 && dr < 1.5, "{dt} m, {dr} deg");
        // The body is level: its z axis is the world's.
        let body_up = fix.world_from_body.rotation * Vector3::z();
        assert!(body_up.z > 0.999, "{body_up:?}");
    }

    #[test]
    fn no_marker_and_wrong_id_give_none() {
        let camera = CameraModel::BEBOP2_STREAM;
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let scene =
            FloorScene::new(&MarkerConfig::default(), 4.0, METRES_PER_PX, &mut rng).unwrap();
        let view = scene
            .render(&camera, &poses_at_2m()[0], 0.8, 3.0, &mut rng)
            .unwrap();
        let other_id = MarkerConfig {
            id: 1,
            ..MarkerConfig::default()
        };
        assert!(
            MarkerLocator::new(other_id, camera)
                .unwrap()
                .locate(&view)
                .unwrap()
                .is_none()
        );
        // In a marker map the seen marker is found by its index, the unseen
        // one is left out.
        let map = MarkerLocator::with_markers(
            vec![
                MarkerConfig {
                    id: 1,
                    ..MarkerConfig::default()
                },
                MarkerConfig::default(),
            ],
            camera,
        )
        .unwrap();
        let fixes = map.locate_all(&view).unwrap();
        assert_eq!(fixes.len(), 1);
        assert_eq!(fixes[0].marker_index, 1);
        let single = MarkerLocator::new(MarkerConfig::default(), camera)
            .unwrap()
            .locate(&view)
            .unwrap()
            .unwrap();
        assert_eq!(
            fixes[0].world_from_camera, single.world_from_camera,
            "the same corners, the same pose"
        );
        let away = look_at(Point3::new(0.0, 0.0, 1.5), Point3::new(5.0, 5.0, 1.0), 0.0);
        let empty = scene.render(&camera, &away, 0.8, 3.0, &mut rng).unwrap();
        let locator = MarkerLocator::new(MarkerConfig::default(), camera).unwrap();
        assert!(locator.locate(&empty).unwrap().is_none());
    }

    #[test]
    fn rejects_bad_config_and_mismatched_images() {
        let camera = CameraModel::BEBOP2_STREAM;
        let bad_id = MarkerConfig {
            id: 50,
            ..MarkerConfig::default()
        };
        assert!(matches!(
            MarkerLocator::new(bad_id, camera),
            Err(SlamError::MarkerIdOutOfRange { id: 50, .. })
        ));
        let bad_size = MarkerConfig {
            size_m: f64::NAN,
            ..MarkerConfig::default()
        };
        assert!(matches!(
            MarkerLocator::new(bad_size, camera),
            Err(SlamError::InvalidMarkerSize(_))
        ));
        assert!(matches!(
            MarkerLocator::with_markers(Vec::new(), camera),
            Err(SlamError::NoMarkers)
        ));
        let twice = vec![MarkerConfig::default(), MarkerConfig::default()];
        assert!(matches!(
            MarkerLocator::with_markers(twice, camera),
            Err(SlamError::DuplicateMarkerId(0))
        ));
        let other_dictionary = MarkerConfig {
            id: 1,
            dictionary: "DICT_5X5_50".parse().unwrap(),
            ..MarkerConfig::default()
        };
        assert!(matches!(
            MarkerLocator::with_markers(vec![MarkerConfig::default(), other_dictionary], camera),
            Err(SlamError::MixedMarkerDictionaries { .. })
        ));
        let locator = MarkerLocator::new(MarkerConfig::default(), camera).unwrap();
        let small =
            Mat::new_rows_cols_with_default(100, 100, core::CV_8UC1, core::Scalar::all(0.0))
                .unwrap();
        assert!(matches!(
            locator.locate(&small),
            Err(SlamError::ImageSizeMismatch { width_px: 100, .. })
        ));
        assert!(matches!(
            read_image(Path::new("/nonexistent/frame.png")),
            Err(SlamError::ImageRead { .. })
        ));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(24))]
        /// Any camera pose over the floor, any blur and noise: no panic, and a
        /// fix, when there is one, is finite with the camera above the floor.
        #[test]
        fn random_views_give_none_or_a_finite_pose(
            x in -2.5f64..2.5, y in -2.5f64..2.5, z in 0.3f64..3.0,
            aim_x in -1.0f64..1.0, aim_y in -1.0f64..1.0, roll in -30.0f64..30.0,
            blur in 0.0f64..2.0, noise in 0.0f64..10.0, seed in 0u64..1000,
        ) {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let camera = CameraModel::BEBOP2_STREAM;
            let scene = FloorScene::new(&MarkerConfig::default(), 6.0, 0.004, &mut rng).unwrap();
            let pose = look_at(Point3::new(x, y, z), Point3::new(aim_x, aim_y, 0.0), roll);
            let view = scene.render(&camera, &pose, blur, noise, &mut rng).unwrap();
            let locator = MarkerLocator::new(MarkerConfig::default(), camera).unwrap();
            if let Some(fix) = locator.locate(&view).unwrap() {
                let t = fix.world_from_camera.translation.vector;
                proptest::prop_assert!(t.iter().all(|v| v.is_finite()));
                proptest::prop_assert!(fix.reprojection_rms_px.is_finite());
                proptest::prop_assert!(t.z > 0.0, "camera below the floor: {t:?}");
            }
        }
    }

    #[test]
    fn dictionary_names_parse() {
        assert_eq!(
            "DICT_4X4_50".parse::<ArucoDictionary>().unwrap(),
            ArucoDictionary::DEFAULT
        );
        assert_eq!(
            "4x4_50".parse::<ArucoDictionary>().unwrap(),
            ArucoDictionary::DEFAULT
        );
        assert_eq!(
            "dict_apriltag_36h11"
                .parse::<ArucoDictionary>()
                .unwrap()
                .size(),
            587
        );
        assert!(matches!(
            "DICT_9X9_50".parse::<ArucoDictionary>(),
            Err(SlamError::UnknownDictionary(_))
        ));
    }
}
