//! The pinhole camera model (intrinsics, OpenCV distortion) and the
//! camera-to-body extrinsics with the camera tilt. Parsed from TOML with
//! unknown keys and non-finite numbers rejected, naming the field.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::SlamError;

/// Intrinsics of the images it is used on, and where the camera sits on the body.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraModel {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
    /// OpenCV's (k1, k2, p1, p2, k3).
    #[serde(default)]
    pub distortion: [f64; 5],
    /// Optical axis below the body's x axis, degrees (0 = looking straight ahead,
    /// 90 = looking straight down).
    #[serde(default)]
    pub tilt_down_deg: f64,
    /// The camera's optical centre in the body frame (x forward, y left, z up), metres.
    #[serde(default)]
    pub body_from_camera_translation_m: [f64; 3],
    /// The picture is stabilised in roll and pitch (the Bebop 2 stream's
    /// default `VideoStabilizationMode`, roll_pitch): it turns with the body's
    /// yaw and the virtual tilt only, so the "body" of `body_from_camera` is
    /// the level heading frame, not the tilted airframe. `false` for a camera
    /// fixed to the airframe.
    #[serde(default = "stabilised_by_default")]
    pub stabilised: bool,
}

/// The Bebop 2 streams a stabilised picture unless told otherwise.
fn stabilised_by_default() -> bool {
    true
}

impl CameraModel {
    /// The Bebop 2 video stream (856×480), no distortion, camera level,
    /// stabilised in roll and pitch.
    pub const BEBOP2_STREAM: CameraModel = CameraModel {
        width_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.width_px,
        height_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.height_px,
        fx_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.fx_px,
        fy_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.fy_px,
        cx_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.cx_px,
        cy_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.cy_px,
        distortion: [0.0; 5],
        tilt_down_deg: 0.0,
        body_from_camera_translation_m: [0.0; 3],
        stabilised: true,
    };

    /// Parses and validates a camera TOML file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, SlamError> {
        let camera: CameraModel = toml::from_str(text)?;
        camera.validate()?;
        Ok(camera)
    }

    /// Rejects sizes of 0, non-positive focal lengths and any non-finite number.
    pub fn validate(&self) -> Result<(), SlamError> {
        let invalid = |field, expected, value| SlamError::InvalidCameraField {
            field,
            expected,
            value,
        };
        if self.width_px == 0 {
            return Err(invalid("width_px", "> 0", 0.0));
        }
        if self.height_px == 0 {
            return Err(invalid("height_px", "> 0", 0.0));
        }
        for (field, value) in [("fx_px", self.fx_px), ("fy_px", self.fy_px)] {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, "finite and > 0", value));
            }
        }
        let finite = [
            ("cx_px", self.cx_px),
            ("cy_px", self.cy_px),
            ("tilt_down_deg", self.tilt_down_deg),
        ];
        for (field, value) in finite {
            if !value.is_finite() {
                return Err(invalid(field, "finite", value));
            }
        }
        if let Some(&value) = self.distortion.iter().find(|v| !v.is_finite()) {
            return Err(invalid("distortion", "finite", value));
        }
        if let Some(&value) = self
            .body_from_camera_translation_m
            .iter()
            .find(|v| !v.is_finite())
        {
            return Err(invalid("body_from_camera_translation_m", "finite", value));
        }
        Ok(())
    }

    /// K, the matrix that maps camera-frame rays to pixels.
    pub fn camera_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx_px, 0.0, self.cx_px, 0.0, self.fy_px, self.cy_px, 0.0, 0.0, 1.0,
        )
    }

    /// Maps camera coordinates (x right, y down, z forward) into the body frame
    /// (x forward, y left, z up). With tilt θ down, the optical axis is
    /// (cos θ, 0, −sin θ) in the body, image right is −y, and image down is
    /// their cross product (−sin θ, 0, −cos θ).
    pub fn body_from_camera(&self) -> Isometry3<f64> {
        let (sin_t, cos_t) = self.tilt_down_deg.to_radians().sin_cos();
        let x_cam = Vector3::new(0.0, -1.0, 0.0);
        let y_cam = Vector3::new(-sin_t, 0.0, -cos_t);
        let z_cam = Vector3::new(cos_t, 0.0, -sin_t);
        let rotation =
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_cam, y_cam, z_cam]));
        let [x, y, z] = self.body_from_camera_translation_m;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_rotation_matrix(&rotation),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_camera_looks_along_body_x_with_image_down_along_minus_z() {
        let body_from_camera = CameraModel::BEBOP2_STREAM.body_from_camera();
        let forward = body_from_camera.rotation * Vector3::z();
        let down = body_from_camera.rotation * Vector3::y();
        let right = body_from_camera.rotation * Vector3::x();
        assert!((forward - Vector3::x()).norm() < 1e-12);
        assert!((down + Vector3::z()).norm() < 1e-12);
        assert!((right + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn tilt_of_90_degrees_looks_straight_down() {
        let camera = CameraModel {
            tilt_down_deg: 90.0,
            body_from_camera_translation_m: [0.1, 0.0, -0.02],
            ..CameraModel::BEBOP2_STREAM
        };
        let body_from_camera = camera.body_from_camera();
        let forward = body_from_camera.rotation * Vector3::z();
        assert!((forward + Vector3::z()).norm() < 1e-12);
        // Image "up" (−y) then points along the body's forward axis.
        let up = body_from_camera.rotation * -Vector3::y();
        assert!((up - Vector3::x()).norm() < 1e-12);
        let centre = body_from_camera * nalgebra::Point3::origin();
        assert!((centre.coords - Vector3::new(0.1, 0.0, -0.02)).norm() < 1e-12);
    }

    #[test]
    fn toml_rejects_unknown_keys_and_non_finite_numbers() {
        let good = "width_px = 856\nheight_px = 480\nfx_px = 537.29\nfy_px = 527.0\ncx_px = 427.33\ncy_px = 240.23\n";
        let camera = CameraModel::from_toml_str(good).unwrap();
        assert_eq!(camera, CameraModel::BEBOP2_STREAM);
        let unknown = format!("{good}focal = 3.0\n");
        assert!(
            CameraModel::from_toml_str(&unknown)
                .unwrap_err()
                .to_string()
                .contains("focal")
        );
        let nan = good.replace("fx_px = 537.29", "fx_px = nan");
        let message = CameraModel::from_toml_str(&nan).unwrap_err().to_string();
        assert!(message.contains("fx_px"), "{message}");
        let inf_tilt = format!("{good}tilt_down_deg = inf\n");
        let message = CameraModel::from_toml_str(&inf_tilt)
            .unwrap_err()
            .to_string();
        assert!(message.contains("tilt_down_deg"), "{message}");
    }

    proptest::proptest! {
        #[test]
        fn parsing_arbitrary_text_never_panics(text in "\\PC{0,200}") {
            let _ = CameraModel::from_toml_str(&text);
        }

        #[test]
        fn body_from_camera_is_a_proper_rotation(tilt in -180.0f64..180.0) {
            let camera = CameraModel { tilt_down_deg: tilt, ..CameraModel::BEBOP2_STREAM };
            let rotation = camera.body_from_camera().rotation.to_rotation_matrix();
            let m = rotation.matrix();
            proptest::prop_assert!((m.determinant() - 1.0).abs() < 1e-9);
            proptest::prop_assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-9);
        }
    }
}
