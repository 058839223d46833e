//! A synthetic test scene with a known ground truth: an ArUco marker on a
//! randomly textured floor (the world's z = 0 plane), seen by a pinhole
//! camera at a given `world_from_camera`. The view is the floor texture
//! warped by the plane's homography H = K·[r1 r2 t]·A (A maps texture pixels
//! to floor metres), rendered at 2× and area-averaged down, then blurred and
//! given Gaussian noise from the caller's seeded RNG. Distortion is not
//! rendered, and a plane homography cannot tell in front from behind: image
//! rows above the horizon show the floor mirrored, so keep the horizon out of
//! view when the picture matters. [`RoomScene`] adds four textured walls
//! around a floor with the same marker, rendered plane by plane with a
//! polygon mask per plane, so every pixel shows the surface its ray really
//! hits; it is the scene for the visual-odometry tests. Used by this crate's
//! tests and benches and by the binary's tests.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat, Rect, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{aruco, imgcodecs, imgproc};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::OpenCvContext;
use crate::{CameraModel, MarkerConfig, SlamError};

/// A square floor texture centred on the world origin with the marker on it.
pub struct FloorScene {
    texture: Mat,
    metres_per_px: f64,
    /// The world origin in the texture, pixel-edge coordinates (u, v).
    origin_px: [f64; 2],
}

impl FloorScene {
    /// A `floor_side_m` square floor at `metres_per_px`, random grey blobs,
    /// the marker of `marker` (face up at the origin, axes along the world's)
    /// inside a white quiet zone of one marker cell.
    pub fn new(
        marker: &MarkerConfig,
        floor_side_m: f64,
        metres_per_px: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, SlamError> {
        let invalid = |field, value| SlamError::InvalidSceneSetting {
            field,
            expected: "finite and > 0",
            value,
        };
        for (field, value) in [
            ("floor_side_m", floor_side_m),
            ("metres_per_px", metres_per_px),
            ("marker.size_m", marker.size_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(invalid(field, value));
            }
        }
        // The floor must hold the marker with its quiet zone and stay a sane texture size.
        let side = floor_side_m / metres_per_px;
        if !(side <= 16384.0
            && floor_side_m >= 2.0 * marker.size_m
            && marker.size_m / metres_per_px >= 12.0)
        {
            return Err(SlamError::InvalidSceneSetting {
                field: "floor_side_m / metres_per_px",
                expected: "at most 16384 px, at least twice the marker, marker >= 12 px",
                value: side,
            });
        }
        let side_px = side.round() as i32;
        let coarse_side = (side_px / 24).max(2);
        let mut coarse = Mat::new_rows_cols_with_default(
            coarse_side,
            coarse_side,
            core::CV_8UC1,
            Scalar::all(0.0),
        )
        .call("Mat::new_rows_cols_with_default")?;
        for byte in coarse.data_bytes_mut().call("Mat::data_bytes_mut")? {
            *byte = rng.random_range(40..=215);
        }
        let mut texture = Mat::default();
        imgproc::resize(
            &coarse,
            &mut texture,
            Size::new(side_px, side_px),
            0.0,
            0.0,
            imgproc::INTER_CUBIC,
        )
        .call("imgproc::resize")?;
        draw_marker_at_centre(&mut texture, marker, metres_per_px)?;
        let centre = f64::from(side_px / 2);
        Ok(FloorScene {
            texture,
            metres_per_px,
            origin_px: [centre, centre],
        })
    }

    /// An 8-bit grey image (a printed sheet) lying face up on a grey floor:
    /// `metres_per_px` its print scale, `origin_px` the point (pixel-edge
    /// coordinates) that lies on the world origin, its top towards +y.
    pub fn from_texture(
        texture: Mat,
        metres_per_px: f64,
        origin_px: [f64; 2],
    ) -> Result<Self, SlamError> {
        if !(metres_per_px.is_finite() && metres_per_px > 0.0) {
            return Err(SlamError::InvalidSceneSetting {
                field: "metres_per_px",
                expected: "finite and > 0",
                value: metres_per_px,
            });
        }
        if texture.typ() != core::CV_8UC1 {
            return Err(SlamError::UnsupportedImageType(texture.typ()));
        }
        Ok(FloorScene {
            texture,
            metres_per_px,
            origin_px,
        })
    }

    /// Texture pixel (u, v) → floor point (x, y) in metres: image up is world +y,
    /// so the printed marker's top faces +y and its frame equals the world's.
    /// The origin is the pixel-edge point `origin_px` (for [`FloorScene::new`]
    /// edge c = side/2: the marker square spans [c − m/2, c + m/2) in pixel edges).
    fn world_from_texture(&self) -> Matrix3<f64> {
        let s = self.metres_per_px;
        let [cu, cv] = self.origin_px;
        // Pixel centre u sits at edge coordinate u + 0.5.
        Matrix3::new(
            s,
            0.0,
            (0.5 - cu) * s,
            0.0,
            -s,
            (cv - 0.5) * s,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The camera's 8-bit grey view, with Gaussian blur of `blur_sigma_px`
    /// (0 = none) and additive noise of `noise_sigma` grey levels.
    pub fn render(
        &self,
        camera: &CameraModel,
        world_from_camera: &Isometry3<f64>,
        blur_sigma_px: f64,
        noise_sigma: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Mat, SlamError> {
        check_sensor_settings(blur_sigma_px, noise_sigma)?;
        let camera_from_world = world_from_camera.inverse();
        let r = camera_from_world.rotation.to_rotation_matrix();
        let t = camera_from_world.translation.vector;
        let plane = Matrix3::from_columns(&[
            r.matrix().column(0).into_owned(),
            r.matrix().column(1).into_owned(),
            t,
        ]);
        let k2 = supersampled_camera_matrix(camera);
        let h = k2 * plane * self.world_from_texture();
        let rows: [[f64; 3]; 3] = [
            [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
            [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
            [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
        ];
        let h_mat = Mat::from_slice_2d(&rows).call("Mat::from_slice_2d(H)")?;
        let mut big = Mat::default();
        imgproc::warp_perspective(
            &self.texture,
            &mut big,
            &h_mat,
            Size::new(2 * camera.width_px as i32, 2 * camera.height_px as i32),
            imgproc::INTER_LINEAR,
            core::BORDER_CONSTANT,
            Scalar::all(128.0),
        )
        .call("imgproc::warpPerspective")?;
        finish_view(&big, camera, blur_sigma_px, noise_sigma, rng)
    }
}

/// Draws `marker` (with a white quiet zone of one cell) centred on a square
/// texture of `metres_per_px`, its top towards texture row 0.
fn draw_marker_at_centre(
    texture: &mut Mat,
    marker: &MarkerConfig,
    metres_per_px: f64,
) -> Result<(), SlamError> {
    let side_px = texture.cols();
    let marker_px = (marker.size_m / metres_per_px).round() as i32;
    // A 4x4 marker with its 1-bit border is 6 cells wide.
    let cell_px = marker_px / 6;
    let centre_px = side_px / 2;
    let quiet = marker_px + 2 * cell_px;
    imgproc::rectangle(
        texture,
        Rect::new(centre_px - quiet / 2, centre_px - quiet / 2, quiet, quiet),
        Scalar::all(255.0),
        imgproc::FILLED,
        imgproc::LINE_8,
        0,
    )
    .call("imgproc::rectangle")?;
    let mut marker_image = Mat::default();
    aruco::draw_marker(
        &marker.dictionary.load()?,
        marker.id,
        marker_px,
        &mut marker_image,
        1,
    )
    .call("aruco::drawMarker")?;
    let mut roi = Mat::roi_mut(
        texture,
        Rect::new(
            centre_px - marker_px / 2,
            centre_px - marker_px / 2,
            marker_px,
            marker_px,
        ),
    )
    .call("Mat::roi_mut")?;
    marker_image.copy_to(&mut roi).call("Mat::copy_to")?;
    Ok(())
}

/// Random grey blobs at two scales, 8-bit: ~24 px blobs for large-scale
/// shading and ~5 px ones for the corners ORB needs at image scale.
fn two_scale_texture(
    width_px: i32,
    height_px: i32,
    rng: &mut ChaCha8Rng,
) -> Result<Mat, SlamError> {
    let mut layers = Vec::with_capacity(2);
    for cell_px in [24, 5] {
        let mut coarse = Mat::new_rows_cols_with_default(
            (height_px / cell_px).max(2),
            (width_px / cell_px).max(2),
            core::CV_8UC1,
            Scalar::all(0.0),
        )
        .call("Mat::new_rows_cols_with_default")?;
        for byte in coarse.data_bytes_mut().call("Mat::data_bytes_mut")? {
            *byte = rng.random_range(30..=225);
        }
        let mut layer = Mat::default();
        imgproc::resize(
            &coarse,
            &mut layer,
            Size::new(width_px, height_px),
            0.0,
            0.0,
            imgproc::INTER_CUBIC,
        )
        .call("imgproc::resize")?;
        layers.push(layer);
    }
    let mut texture = Mat::default();
    core::add_weighted(&layers[0], 0.5, &layers[1], 0.5, 0.0, &mut texture, -1)
        .call("core::addWeighted")?;
    Ok(texture)
}

/// One textured rectangle of the room: texture pixel (u, v) lands at
/// `origin_m + u·u_axis_m + v·v_axis_m` in the world.
struct TexturedPlane {
    texture: Mat,
    origin_m: Vector3<f64>,
    u_axis_m: Vector3<f64>,
    v_axis_m: Vector3<f64>,
}

impl TexturedPlane {
    fn corners_m(&self) -> [Vector3<f64>; 4] {
        let u = self.u_axis_m * f64::from(self.texture.cols());
        let v = self.v_axis_m * f64::from(self.texture.rows());
        [
            self.origin_m,
            self.origin_m + u,
            self.origin_m + u + v,
            self.origin_m + v,
        ]
    }
}

/// A closed square room centred on the world origin: the floor (z = 0) with
/// the marker at the origin exactly as [`FloorScene`] draws it, and four
/// textured walls; no ceiling (shown mid-grey). Each image pixel shows the
/// one surface its ray hits (a convex room seen from inside needs no depth
/// test), so unlike [`FloorScene`] there is no mirrored floor above the horizon.
pub struct RoomScene {
    planes: Vec<TexturedPlane>,
}

impl RoomScene {
    /// A room `side_m` × `side_m` with walls `height_m` tall, textures at
    /// `metres_per_px`.
    pub fn new(
        marker: &MarkerConfig,
        side_m: f64,
        height_m: f64,
        metres_per_px: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Self, SlamError> {
        for (field, value) in [
            ("side_m", side_m),
            ("height_m", height_m),
            ("metres_per_px", metres_per_px),
            ("marker.size_m", marker.size_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SlamError::InvalidSceneSetting {
                    field,
                    expected: "finite and > 0",
                    value,
                });
            }
        }
        let side = side_m / metres_per_px;
        let tall = height_m / metres_per_px;
        if !(side <= 8192.0
            && (2.0..=8192.0).contains(&tall)
            && side_m >= 2.0 * marker.size_m
            && marker.size_m / metres_per_px >= 12.0)
        {
            return Err(SlamError::InvalidSceneSetting {
                field: "side_m / metres_per_px",
                expected: "at most 8192 px, at least twice the marker, marker >= 12 px",
                value: side,
            });
        }
        let side_px = side.round() as i32;
        let tall_px = tall.round() as i32;
        let s = metres_per_px;
        let mut floor = two_scale_texture(side_px, side_px, rng)?;
        draw_marker_at_centre(&mut floor, marker, metres_per_px)?;
        // The same texture-to-floor map as FloorScene::world_from_texture.
        let c = f64::from(side_px / 2);
        let mut planes = vec![TexturedPlane {
            texture: floor,
            origin_m: Vector3::new((0.5 - c) * s, (c - 0.5) * s, 0.0),
            u_axis_m: Vector3::new(s, 0.0, 0.0),
            v_axis_m: Vector3::new(0.0, -s, 0.0),
        }];
        let half = f64::from(side_px) * s / 2.0;
        let top = f64::from(tall_px) * s;
        let down = Vector3::new(0.0, 0.0, -s);
        let walls = [
            (Vector3::new(-half, half, top), Vector3::new(s, 0.0, 0.0)),
            (Vector3::new(half, -half, top), Vector3::new(-s, 0.0, 0.0)),
            (Vector3::new(half, half, top), Vector3::new(0.0, -s, 0.0)),
            (Vector3::new(-half, -half, top), Vector3::new(0.0, s, 0.0)),
        ];
        for (origin_m, u_axis_m) in walls {
            planes.push(TexturedPlane {
                texture: two_scale_texture(side_px, tall_px, rng)?,
                origin_m,
                u_axis_m,
                v_axis_m: down,
            });
        }
        Ok(RoomScene { planes })
    }

    /// The camera's 8-bit grey view (camera inside the room), with Gaussian
    /// blur of `blur_sigma_px` (0 = none) and additive noise of
    /// `noise_sigma` grey levels, rendered at 2× and area-averaged.
    pub fn render(
        &self,
        camera: &CameraModel,
        world_from_camera: &Isometry3<f64>,
        blur_sigma_px: f64,
        noise_sigma: f64,
        rng: &mut ChaCha8Rng,
    ) -> Result<Mat, SlamError> {
        check_sensor_settings(blur_sigma_px, noise_sigma)?;
        let k2 = supersampled_camera_matrix(camera);
        let size2 = Size::new(2 * camera.width_px as i32, 2 * camera.height_px as i32);
        let mut big = Mat::new_size_with_default(size2, core::CV_8UC1, Scalar::all(128.0))
            .call("Mat::new_size_with_default")?;
        let camera_from_world = world_from_camera.inverse();
        let r = camera_from_world.rotation.to_rotation_matrix().into_inner();
        let t = camera_from_world.translation.vector;
        for plane in &self.planes {
            let corners_camera: Vec<Vector3<f64>> = plane
                .corners_m()
                .iter()
                .map(|corner| r * corner + t)
                .collect();
            let clipped = clip_in_front(&corners_camera, NEAR_M);
            if clipped.len() < 3 {
                continue;
            }
            // Polygon vertices with 4 fractional bits for fill_convex_poly.
            let polygon: Vector<core::Point> = clipped
                .iter()
                .map(|p| {
                    let q = k2 * p;
                    let scale = 16.0 / q.z;
                    let clamp = |v: f64| v.clamp(-1e8, 1e8).round() as i32;
                    core::Point::new(clamp(q.x * scale), clamp(q.y * scale))
                })
                .collect();
            let mut mask = Mat::new_size_with_default(size2, core::CV_8UC1, Scalar::all(0.0))
                .call("Mat::new_size_with_default")?;
            imgproc::fill_convex_poly(&mut mask, &polygon, Scalar::all(255.0), imgproc::LINE_8, 4)
                .call("imgproc::fillConvexPoly")?;
            if core::count_non_zero(&mask).call("core::countNonZero")? == 0 {
                continue;
            }
            let plane_to_camera = Matrix3::from_columns(&[
                r * plane.u_axis_m,
                r * plane.v_axis_m,
                r * plane.origin_m + t,
            ]);
            let h = k2 * plane_to_camera;
            let rows: [[f64; 3]; 3] = [
                [h[(0, 0)], h[(0, 1)], h[(0, 2)]],
                [h[(1, 0)], h[(1, 1)], h[(1, 2)]],
                [h[(2, 0)], h[(2, 1)], h[(2, 2)]],
            ];
            let h_mat = Mat::from_slice_2d(&rows).call("Mat::from_slice_2d(H)")?;
            let mut warped = Mat::default();
            imgproc::warp_perspective(
                &plane.texture,
                &mut warped,
                &h_mat,
                size2,
                imgproc::INTER_LINEAR,
                core::BORDER_REPLICATE,
                Scalar::all(128.0),
            )
            .call("imgproc::warpPerspective")?;
            warped
                .copy_to_masked(&mut big, &mask)
                .call("Mat::copy_to_masked")?;
        }
        finish_view(&big, camera, blur_sigma_px, noise_sigma, rng)
    }
}

/// Polygon clipping distance in front of the camera, m.
const NEAR_M: f64 = 0.01;

/// Sutherland–Hodgman: the part of a camera-frame polygon with z ≥ `near_m`.
fn clip_in_front(polygon: &[Vector3<f64>], near_m: f64) -> Vec<Vector3<f64>> {
    let mut out = Vec::with_capacity(polygon.len() + 2);
    for (i, &a) in polygon.iter().enumerate() {
        let b = polygon[(i + 1) % polygon.len()];
        let (a_in, b_in) = (a.z >= near_m, b.z >= near_m);
        if a_in {
            out.push(a);
        }
        if a_in != b_in {
            let f = (near_m - a.z) / (b.z - a.z);
            out.push(a + (b - a) * f);
        }
    }
    out
}

fn check_sensor_settings(blur_sigma_px: f64, noise_sigma: f64) -> Result<(), SlamError> {
    for (field, value) in [
        ("blur_sigma_px", blur_sigma_px),
        ("noise_sigma", noise_sigma),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(SlamError::InvalidSceneSetting {
                field,
                expected: "finite and >= 0",
                value,
            });
        }
    }
    Ok(())
}

/// K of the 2× image: pixel centres of the 2× image average into the 1×
/// ones, x₁ = (x₂ − 0.5)/2.
fn supersampled_camera_matrix(camera: &CameraModel) -> Matrix3<f64> {
    let k = camera.camera_matrix();
    Matrix3::new(
        2.0 * k[(0, 0)],
        0.0,
        2.0 * k[(0, 2)] + 0.5,
        0.0,
        2.0 * k[(1, 1)],
        2.0 * k[(1, 2)] + 0.5,
        0.0,
        0.0,
        1.0,
    )
}

/// Area-averages the 2× image down, then blur and noise.
fn finish_view(
    big: &Mat,
    camera: &CameraModel,
    blur_sigma_px: f64,
    noise_sigma: f64,
    rng: &mut ChaCha8Rng,
) -> Result<Mat, SlamError> {
    let mut view = Mat::default();
    imgproc::resize(
        big,
        &mut view,
        Size::new(camera.width_px as i32, camera.height_px as i32),
        0.0,
        0.0,
        imgproc::INTER_AREA,
    )
    .call("imgproc::resize")?;
    if blur_sigma_px > 0.0 {
        let mut blurred = Mat::default();
        imgproc::gaussian_blur_def(&view, &mut blurred, Size::new(0, 0), blur_sigma_px)
            .call("imgproc::GaussianBlur")?;
        view = blurred;
    }
    if noise_sigma > 0.0 {
        let normal = Normal::new(0.0, noise_sigma).map_err(|_| SlamError::InvalidSceneSetting {
            field: "noise_sigma",
            expected: "finite and >= 0",
            value: noise_sigma,
        })?;
        for byte in view.data_bytes_mut().call("Mat::data_bytes_mut")? {
            let noisy = f64::from(*byte) + normal.sample(rng);
            *byte = noisy.round().clamp(0.0, 255.0) as u8;
        }
    }
    Ok(view)
}

/// A camera at `eye_m` looking at `target_m` (OpenCV frame: z forward, x right,
/// y down, image up towards world +z), then rolled by `roll_deg` about its axis.
pub fn look_at(eye_m: Point3<f64>, target_m: Point3<f64>, roll_deg: f64) -> Isometry3<f64> {
    let z = (target_m - eye_m).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
    Isometry3::from_parts(
        eye_m.coords.into(),
        UnitQuaternion::from_rotation_matrix(&rotation) * roll,
    )
}

/// Writes an image (format from the extension), for tests of the binary.
pub fn write_image(path: &Path, image: &Mat) -> Result<(), SlamError> {
    let write_error = |reason: String| SlamError::ImageWrite {
        path: path.display().to_string(),
        reason,
    };
    let text = path
        .to_str()
        .ok_or_else(|| write_error("path is not UTF-8".to_owned()))?;
    let written =
        imgcodecs::imwrite(text, image, &Vector::new()).map_err(|e| write_error(e.to_string()))?;
    if written {
        Ok(())
    } else {
        Err(write_error("imwrite wrote nothing".to_owned()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn bad_scene_settings_are_errors_naming_the_field() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let marker = MarkerConfig::default();
        for (side, per_px, field) in [
            (f64::NAN, 0.002, "floor_side_m"),
            (4.0, 0.0, "metres_per_px"),
            (4.0, 1e-6, "floor_side_m / metres_per_px"),
        ] {
            match FloorScene::new(&marker, side, per_px, &mut rng) {
                Err(SlamError::InvalidSceneSetting { field: got, .. }) => assert_eq!(got, field),
                Err(other) => panic!("{other}"),
                Ok(_) => panic!("accepted {side} {per_px}"),
            }
        }
        let scene = FloorScene::new(&marker, 1.0, 0.005, &mut rng).unwrap();
        let pose = look_at(Point3::new(0.0, -1.0, 1.0), Point3::origin(), 0.0);
        let camera = CameraModel::BEBOP2_STREAM;
        assert!(matches!(
            scene.render(&camera, &pose, 0.0, f64::NAN, &mut rng),
            Err(SlamError::InvalidSceneSetting {
                field: "noise_sigma",
                ..
            })
        ));
    }

    #[test]
    fn same_seed_renders_identical_images() {
        let render = || {
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let scene = FloorScene::new(&MarkerConfig::default(), 2.0, 0.004, &mut rng).unwrap();
            let pose = look_at(Point3::new(1.0, 1.0, 1.5), Point3::origin(), 0.0);
            let view = scene
                .render(&CameraModel::BEBOP2_STREAM, &pose, 0.8, 3.0, &mut rng)
                .unwrap();
            view.data_bytes().unwrap().to_vec()
        };
        assert_eq!(render(), render());
    }
}
