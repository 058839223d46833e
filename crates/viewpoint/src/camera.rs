//! The Bebop 2 front camera: a pinhole with the stream's calibration, shared by the
//! viewpoint model (what a candidate viewpoint would see) and the simulator.
//!
//! Contract: the camera sits at the drone's position and looks along body x,
//! turned by the drone's yaw and by a virtual tilt (+ up) about body y. The
//! Bebop 2 stream is electronically stabilised, so roll and pitch of the
//! airframe do not move the picture; only yaw and the virtual tilt do. Camera
//! coordinates are OpenCV's: x right, y down, z forward (optical axis). Pixels:
//! origin top-left, u right, v down. Pure functions, no I/O.

/// Points closer than this in front of the lens are not projected.
pub const NEAR_PLANE_M: f64 = 0.05;

/// Pinhole intrinsics of the streamed image (no distortion: the Bebop 2's
/// rectified stream has coefficients near zero).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width_px: u32,
    pub height_px: u32,
    pub fx_px: f64,
    pub fy_px: f64,
    pub cx_px: f64,
    pub cy_px: f64,
}

impl Intrinsics {
    /// The Bebop 2 stream (856×480) as calibrated by bebop_autonomy.
    pub const BEBOP2: Self = {
        let k = skyframe_msgs::BEBOP2_STREAM_CAMERA;
        Self {
            width_px: k.width_px,
            height_px: k.height_px,
            fx_px: k.fx_px,
            fy_px: k.fy_px,
            cx_px: k.cx_px,
            cy_px: k.cy_px,
        }
    };

    /// Pixel of a point in camera coordinates, or `None` behind the near plane.
    #[inline]
    pub fn project(&self, p_camera: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = p_camera;
        if z <= NEAR_PLANE_M {
            return None;
        }
        Some([
            self.fx_px * x / z + self.cx_px,
            self.fy_px * y / z + self.cy_px,
        ])
    }

    /// The (unnormalised) direction in camera coordinates through pixel (u, v).
    #[inline]
    pub fn ray_camera(&self, u_px: f64, v_px: f64) -> [f64; 3] {
        [
            (u_px - self.cx_px) / self.fx_px,
            (v_px - self.cy_px) / self.fy_px,
            1.0,
        ]
    }

    /// Horizontal field of view, radians.
    pub fn hfov_rad(&self) -> f64 {
        2.0 * (0.5 * f64::from(self.width_px) / self.fx_px).atan()
    }
}

/// Where the camera is and where it looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Optical centre in the world frame (origin on the floor at the marker, z up).
    pub position_world_m: [f64; 3],
    /// Heading of body x, radians, + from world x towards world y.
    pub yaw_rad: f64,
    /// Virtual tilt of the optical axis above the horizontal, radians (+ up).
    pub tilt_rad: f64,
}

impl CameraPose {
    /// Unit vectors of the camera axes (x right, y down, z forward) in the world frame.
    /// The camera's x, y and z axes in world coordinates (the columns of
    /// the `world_from_camera` rotation); [`rotate_world_from_camera`]
    /// applies them, for callers that turn many rays by one pose.
    pub fn axes_world(&self) -> [[f64; 3]; 3] {
        let (sy, cy) = self.yaw_rad.sin_cos();
        let (st, ct) = self.tilt_rad.sin_cos();
        let forward = [cy, sy, 0.0];
        let left = [-sy, cy, 0.0];
        // Optical axis: forward tilted up by `tilt`; image "down" is perpendicular to it.
        let z_axis = [ct * forward[0], ct * forward[1], st];
        let y_axis = [st * forward[0], st * forward[1], -ct];
        let x_axis = [-left[0], -left[1], -left[2]];
        [x_axis, y_axis, z_axis]
    }

    /// Camera coordinates of a world point (`camera_from_world` applied to it).
    pub fn camera_from_world(&self, p_world_m: [f64; 3]) -> [f64; 3] {
        let d = sub(p_world_m, self.position_world_m);
        let axes = self.axes_world();
        [dot(axes[0], d), dot(axes[1], d), dot(axes[2], d)]
    }

    /// World direction of a camera-frame direction (`world_from_camera` rotation).
    pub fn world_from_camera_dir(&self, d_camera: [f64; 3]) -> [f64; 3] {
        rotate_world_from_camera(&self.axes_world(), d_camera)
    }
}

/// World direction of a camera-frame direction, by the camera axes of
/// [`CameraPose::axes_world`].
#[inline]
pub fn rotate_world_from_camera(axes_world: &[[f64; 3]; 3], d_camera: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| {
        axes_world[0][i] * d_camera[0]
            + axes_world[1][i] * d_camera[1]
            + axes_world[2][i] * d_camera[2]
    })
}

/// a − b.
#[inline]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// a · b.
#[inline]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_ahead_projects_to_the_principal_point() {
        let pose = CameraPose {
            position_world_m: [1.0, 2.0, 1.5],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            tilt_rad: 0.0,
        };
        // Looking along +y: a point 3 m further in y at the same height.
        let p = pose.camera_from_world([1.0, 5.0, 1.5]);
        assert!((p[2] - 3.0).abs() < 1e-12 && p[0].abs() < 1e-12 && p[1].abs() < 1e-12);
        let uv = Intrinsics::BEBOP2.project(p).unwrap();
        assert!((uv[0] - 427.33).abs() < 1e-9 && (uv[1] - 240.23).abs() < 1e-9);
    }

    #[test]
    fn a_known_point_projects_where_the_pinhole_formula_says() {
        // Yaw 0 looks along +x; body left is +y, so a point at world y = -0.5 is
        // 0.5 m to the right; 0.2 m below the camera it is 0.2 m down.
        let pose = CameraPose {
            position_world_m: [0.0, 0.0, 1.0],
            yaw_rad: 0.0,
            tilt_rad: 0.0,
        };
        let p = pose.camera_from_world([4.0, -0.5, 0.8]);
        let uv = Intrinsics::BEBOP2.project(p).unwrap();
        let expected_u = 537.29 * 0.5 / 4.0 + 427.33;
        let expected_v = 527.00 * 0.2 / 4.0 + 240.23;
        assert!((uv[0] - expected_u).abs() < 1e-9, "{uv:?}");
        assert!((uv[1] - expected_v).abs() < 1e-9, "{uv:?}");
    }

    #[test]
    fn tilting_up_moves_a_level_point_down_in_the_image() {
        let level = CameraPose {
            position_world_m: [0.0, 0.0, 1.0],
            yaw_rad: 0.0,
            tilt_rad: 0.0,
        };
        let tilted = CameraPose {
            tilt_rad: 10f64.to_radians(),
            ..level
        };
        let point = [3.0, 0.0, 1.0];
        let v_tilted = Intrinsics::BEBOP2
            .project(tilted.camera_from_world(point))
            .unwrap()[1];
        let expected = 240.23 + 527.00 * 10f64.to_radians().tan();
        assert!((v_tilted - expected).abs() < 1e-9);
        assert!(
            Intrinsics::BEBOP2
                .project(level.camera_from_world([-3.0, 0.0, 1.0]))
                .is_none()
        );
    }

    #[test]
    fn rays_round_trip_through_the_pose() {
        let pose = CameraPose {
            position_world_m: [0.3, -0.2, 1.2],
            yaw_rad: 1.1,
            tilt_rad: -0.2,
        };
        let d_cam = Intrinsics::BEBOP2.ray_camera(100.0, 400.0);
        let d_world = pose.world_from_camera_dir(d_cam);
        let p_world = [
            pose.position_world_m[0] + 2.0 * d_world[0],
            pose.position_world_m[1] + 2.0 * d_world[1],
            pose.position_world_m[2] + 2.0 * d_world[2],
        ];
        let uv = Intrinsics::BEBOP2
            .project(pose.camera_from_world(p_world))
            .unwrap();
        assert!((uv[0] - 100.0).abs() < 1e-9 && (uv[1] - 400.0).abs() < 1e-9);
        assert!((Intrinsics::BEBOP2.hfov_rad().to_degrees() - 77.1).abs() < 0.2);
    }
}
