//! The camera renderer: a simple but recognisable 856×480 frame.
//!
//! Contract: ray-casts, per pixel centre, a checkered floor (0.5 m tiles) with
//! the scene's ArUco marker on it (OpenCV DICT_4X4_50: a one-cell black
//! border around the id's 4×4 bits, a one-cell white quiet zone; the
//! printed marker's top towards the marker's +y, as OpenCV draws it), a
//! back wall behind the people, and each person as a shaded figure (a
//! cylinder body of the person's width with darker legs and a coloured shirt,
//! a head sphere at the top of the person's height), lit by one fixed light.
//! Output: 8-bit BGR, row-major, top-left origin. Deterministic and pure; it
//! costs a few tens of milliseconds, so callers render only when they need a
//! picture (photos, logs, perception tests), never for the detector model.

use skyframe_msgs::link::CameraFrame;

use crate::camera::{CameraPose, Intrinsics, dot};
use crate::scene::Scene;

/// Shirt colours (RGB) by person index.
const SHIRTS: [[f64; 3]; 6] = [
    [200.0, 60.0, 50.0],
    [50.0, 110.0, 200.0],
    [60.0, 160.0, 80.0],
    [220.0, 170.0, 40.0],
    [150.0, 70.0, 170.0],
    [40.0, 170.0, 170.0],
];
const TROUSERS: [f64; 3] = [45.0, 50.0, 70.0];
const SKIN: [f64; 3] = [225.0, 180.0, 150.0];
/// OpenCV's DICT_4X4_50 by id: each marker's inner 4×4 bits, row-major from
/// the printed marker's top-left cell in the most significant bit (1 =
/// white) — `bytesList` rotation 0 of `getPredefinedDictionary(DICT_4X4_50)`,
/// checked cell by cell against OpenCV's `drawMarker` in
/// crates/runtime/tests/sim_marker.rs.
pub const ARUCO_4X4_50_BITS: [u16; 50] = [
    0xb532, 0x0f9a, 0x332d, 0x9946, 0x549e, 0x79cd, 0x9e2e, 0xc4f2, 0xfeda, 0xcf56, 0xf991, 0x11a7,
    0x0eb7, 0x2a0f, 0x24b1, 0x263e, 0x4665, 0x6600, 0x6c5e, 0x76af, 0x868b, 0xb02b, 0xccd5, 0xdd82,
    0xfe47, 0x9471, 0xace4, 0xa554, 0x2123, 0x346f, 0x4415, 0x57b2, 0x9ecf, 0xf0cb, 0x08ae, 0x0929,
    0x1875, 0x04ff, 0x0df6, 0x1c5a, 0x1718, 0x2a28, 0x328c, 0x38b2, 0x24e8, 0x2eeb, 0x2d3f, 0x4b64,
    0x502e, 0x5013,
];

/// Renders what the camera at `pose` sees of `scene`.
pub fn render(scene: &Scene, pose: &CameraPose, intrinsics: &Intrinsics, t_ns: u64) -> CameraFrame {
    let (w, h) = (intrinsics.width_px, intrinsics.height_px);
    let mut bgr = Vec::with_capacity(w as usize * h as usize * 3);
    let wall_y_m = scene
        .people
        .iter()
        .map(|p| p.position_m[1])
        .fold(f64::NEG_INFINITY, f64::max)
        + 2.0;
    let light = normalize([-0.4, -0.7, 0.6]);
    let o = pose.position_world_m;
    for v in 0..h {
        for u in 0..w {
            let d_cam = intrinsics.ray_camera(f64::from(u) + 0.5, f64::from(v) + 0.5);
            let d = pose.world_from_camera_dir(d_cam);
            let rgb = shade_ray(scene, o, d, wall_y_m, light);
            bgr.extend([rgb[2], rgb[1], rgb[0]].map(|c| c.clamp(0.0, 255.0) as u8));
        }
    }
    CameraFrame {
        t_ns,
        width_px: w,
        height_px: h,
        bgr,
    }
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|x| x / n)
}

fn scale(c: [f64; 3], k: f64) -> [f64; 3] {
    c.map(|x| x * k)
}

fn shade_ray(scene: &Scene, o: [f64; 3], d: [f64; 3], wall_y_m: f64, light: [f64; 3]) -> [f64; 3] {
    let mut best_t = f64::INFINITY;
    let mut colour = [200.0, 205.0, 215.0];
    // Floor.
    if d[2] < 0.0 {
        let t = -o[2] / d[2];
        if t > 0.0 && t < best_t {
            best_t = t;
            colour = floor_colour(scene, o[0] + t * d[0], o[1] + t * d[1]);
            // Fade with distance so the horizon reads as depth.
            let fade = (1.0 / (1.0 + 0.04 * t)).clamp(0.5, 1.0);
            colour = scale(colour, fade);
        }
    }
    // Back wall.
    if d[1] > 0.0 {
        let t = (wall_y_m - o[1]) / d[1];
        let z = o[2] + t * d[2];
        if t > 0.0 && t < best_t && z >= 0.0 {
            best_t = t;
            colour = if z < 0.12 {
                [120.0, 110.0, 100.0]
            } else if z > 2.8 {
                [235.0, 235.0, 230.0]
            } else {
                [205.0, 200.0, 190.0]
            };
        }
    }
    for (index, person) in scene.people.iter().enumerate() {
        let r = 0.5 * person.width_m;
        let head_r = 0.115 * person.height_m / 1.7;
        let head_c = [
            person.position_m[0],
            person.position_m[1],
            person.height_m - head_r,
        ];
        let body_top = person.height_m - 2.0 * head_r;
        // Body cylinder: |o_xy + t d_xy − c_xy|² = r².
        let ox = o[0] - person.position_m[0];
        let oy = o[1] - person.position_m[1];
        let a = d[0] * d[0] + d[1] * d[1];
        if a > 1e-12 {
            let b = ox * d[0] + oy * d[1];
            let c = ox * ox + oy * oy - r * r;
            let disc = b * b - a * c;
            if disc >= 0.0 {
                let t = (-b - disc.sqrt()) / a;
                let z = o[2] + t * d[2];
                if t > 0.0 && t < best_t && (0.0..=body_top).contains(&z) {
                    best_t = t;
                    let n = normalize([ox + t * d[0], oy + t * d[1], 0.0]);
                    let base = if z < 0.47 * person.height_m {
                        TROUSERS
                    } else {
                        SHIRTS[index % SHIRTS.len()]
                    };
                    colour = scale(base, 0.35 + 0.65 * dot(n, light).max(0.0));
                }
            }
        }
        // Shoulders: the cylinder's top cap.
        if d[2] < 0.0 {
            let t = (body_top - o[2]) / d[2];
            let x = ox + t * d[0];
            let y = oy + t * d[1];
            if t > 0.0 && t < best_t && x * x + y * y <= r * r {
                best_t = t;
                colour = scale(SHIRTS[index % SHIRTS.len()], 0.35 + 0.65 * light[2]);
            }
        }
        // Head sphere.
        let oc = [o[0] - head_c[0], o[1] - head_c[1], o[2] - head_c[2]];
        let a = dot(d, d);
        let b = dot(oc, d);
        let c = dot(oc, oc) - head_r * head_r;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > 0.0 && t < best_t {
                best_t = t;
                let n = normalize([oc[0] + t * d[0], oc[1] + t * d[1], oc[2] + t * d[2]]);
                colour = scale(SKIN, 0.4 + 0.6 * dot(n, light).max(0.0));
            }
        }
    }
    colour
}

fn floor_colour(scene: &Scene, x: f64, y: f64) -> [f64; 3] {
    let m = &scene.marker;
    let (s, c) = m.yaw_deg.to_radians().sin_cos();
    let dx = x - m.position_m[0];
    let dy = y - m.position_m[1];
    // Marker frame coordinates, origin at the marker's centre.
    let mx = c * dx + s * dy;
    let my = -s * dx + c * dy;
    let half = 0.5 * m.size_m;
    let cell = m.size_m / 6.0;
    if mx.abs() <= half && my.abs() <= half {
        let col = ((mx + half) / cell).floor().clamp(0.0, 5.0) as u32;
        let row = ((half - my) / cell).floor().clamp(0.0, 5.0) as u32;
        let white = if (1..=4).contains(&col) && (1..=4).contains(&row) {
            let bit = (row - 1) * 4 + (col - 1);
            // `Scene` validation keeps the id inside the table.
            ARUCO_4X4_50_BITS
                .get(m.id as usize)
                .is_some_and(|bits| bits >> (15 - bit) & 1 == 1)
        } else {
            false
        };
        return if white { [245.0; 3] } else { [15.0; 3] };
    }
    if mx.abs() <= half + cell && my.abs() <= half + cell {
        return [245.0; 3];
    }
    let tile = ((x / 0.5).floor() + (y / 0.5).floor()) as i64;
    if tile.rem_euclid(2) == 0 {
        [170.0, 150.0, 120.0]
    } else {
        [150.0, 130.0, 100.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensors::project_people;

    #[test]
    fn people_appear_inside_their_projected_boxes() {
        let scene = Scene::builtin("three-people").unwrap();
        let k = Intrinsics::BEBOP2;
        let pose = CameraPose {
            position_world_m: [0.0, 0.0, 1.2],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            tilt_rad: 0.0,
        };
        let frame = render(&scene, &pose, &k, 5);
        assert_eq!(frame.bgr.len(), 856 * 480 * 3);
        assert_eq!(frame.t_ns, 5);
        let pixel = |u: u32, v: u32| {
            let i = ((v * k.width_px + u) * 3) as usize;
            [frame.bgr[i], frame.bgr[i + 1], frame.bgr[i + 2]]
        };
        for view in project_people(&scene.people, &pose, &k) {
            let b = view.box_px;
            // The shirt at the box's centre column, 40 % down from the top.
            let u = ((b[0] + b[2]) / 2.0) as u32;
            let v = (b[1] + 0.4 * (b[3] - b[1])) as u32;
            let shirt = SHIRTS[view.index];
            let [bl, g, r] = pixel(u, v).map(f64::from);
            // Shaded, so a scaled copy of the shirt colour: its channel order holds.
            let ratio_rg = (r + 1.0) / (g + 1.0);
            let expected_rg = (shirt[0] + 1.0) / (shirt[1] + 1.0);
            assert!(
                (ratio_rg / expected_rg - 1.0).abs() < 0.25,
                "person {} at ({u},{v}): {r},{g},{bl}",
                view.index
            );
            // Just outside the box: not this person's shirt.
            let outside = pixel((b[2] + 3.0) as u32, v);
            assert_ne!(outside, pixel(u, v));
        }
    }
}
