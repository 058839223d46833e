//! The camera renderer: a simple but recognisable 856×480 frame.
//!
//! Contract: ray-casts, per pixel centre, a floor with the scene's ArUco
//! markers on it (every marker of `Scene::markers`; OpenCV DICT_4X4_50: a
//! one-cell black border around the id's 4×4 bits, a one-cell white quiet
//! zone; the printed marker's top towards the marker's +y, as OpenCV draws
//! it) and, for each raised or tilted marker, the same marker as a board of
//! its own (the nearest surface along the ray wins), a back wall behind the people, and
//! each person as a shaded figure facing −y (legs, torso, arms, neck and
//! head, see [`hit_figure`]; inside the cylinder of the person's width up to
//! their height, the detector model's), lit by one fixed light. Floor and wall carry a fixed,
//! non-repeating texture (hashed value noise in three octaves, 0.8 m, 0.27 m
//! and 0.09 m cells, sharpened into blobs), so that visual odometry finds
//! distinct corners wherever the camera looks; an octave whose cells would
//! be under a few pixels where the ray hits fades to its mean, so far and
//! grazing surfaces do not alias. The texture depends only on the surface
//! point, never on the camera, so every view of a spot agrees.
//! Output: 8-bit BGR, row-major, top-left origin. Deterministic and pure; it
//! costs a few tens of milliseconds, so callers render only when they need a
//! picture (photos, logs, perception tests), never for the detector model.

use skyframe_msgs::link::CameraFrame;

use crate::camera::{CameraPose, Intrinsics, dot, rotate_world_from_camera};
use crate::scene::{Marker, Person, Scene};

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
const SHOES: [f64; 3] = [30.0, 28.0, 26.0];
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
    render_with(scene, pose, intrinsics, t_ns, true)
}

/// [`render`], optionally without skipping the people whose pixel box a
/// pixel is outside of (the tests check that the skip changes nothing).
fn render_with(
    scene: &Scene,
    pose: &CameraPose,
    intrinsics: &Intrinsics,
    t_ns: u64,
    cull_people: bool,
) -> CameraFrame {
    let (w, h) = (intrinsics.width_px, intrinsics.height_px);
    let mut bgr = Vec::with_capacity(w as usize * h as usize * 3);
    let wall_y_m = back_wall_y_m(&scene.people);
    let wall_texture_from_z_m =
        scene.people.iter().map(|p| p.height_m).fold(0.0, f64::max) + WALL_TEXTURE_ABOVE_HEADS_M;
    let light = normalize([-0.4, -0.7, 0.6]);
    let o = pose.position_world_m;
    let people_px: Vec<Option<[f64; 4]>> = scene
        .people
        .iter()
        .map(|person| {
            if cull_people {
                person_bounds_px(person, pose, intrinsics)
            } else {
                None
            }
        })
        .collect();
    // Per frame, not per pixel: the camera's axes and the floor markers'
    // yaw (both cost a sin_cos each).
    let axes_world = pose.axes_world();
    let floor_markers: Vec<FloorMarker> = scene
        .markers()
        .filter(|m| m.on_floor())
        .map(|marker| {
            let (sin_yaw, cos_yaw) = marker.yaw_deg.to_radians().sin_cos();
            FloorMarker {
                marker,
                sin_yaw,
                cos_yaw,
            }
        })
        .collect();
    let boards: Vec<Board> = scene
        .markers()
        .filter(|m| !m.on_floor())
        .map(|marker| {
            let (axes_world, centre_world_m) = marker.world_from_marker();
            Board {
                marker,
                axes_world,
                centre_world_m,
            }
        })
        .collect();
    let frame = Frame {
        scene,
        floor_markers,
        boards,
        o,
        wall_y_m,
        wall_texture_from_z_m,
        light,
        fx_px: intrinsics.fx_px,
    };
    for v in 0..h {
        for u in 0..w {
            let (u_px, v_px) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
            // Bit i: person i may cover this pixel.
            let candidates = people_px
                .iter()
                .enumerate()
                .filter(|(_, b)| {
                    b.is_none_or(|b| u_px >= b[0] && u_px <= b[2] && v_px >= b[1] && v_px <= b[3])
                })
                .fold(0u64, |bits, (i, _)| {
                    bits | 1u64.checked_shl(i as u32).unwrap_or(0)
                });
            let d_cam = intrinsics.ray_camera(u_px, v_px);
            let d = rotate_world_from_camera(&axes_world, d_cam);
            let rgb = shade_ray(&frame, d, candidates);
            bgr.extend([rgb[2], rgb[1], rgb[0]].map(|c| c.clamp(0.0, 255.0) as u8));
        }
    }
    CameraFrame {
        t_ns,
        width_px: w,
        height_px: h,
        bgr,
        damaged_mbs: Default::default(),
    }
}

/// A conservative pixel box [u0, v0, u1, v1] around `person` (the
/// projection of its bounding box's corners, 2 px wider), or `None` when a
/// corner is behind the near plane and the box cannot be trusted.
fn person_bounds_px(
    person: &Person,
    pose: &CameraPose,
    intrinsics: &Intrinsics,
) -> Option<[f64; 4]> {
    let axes =
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]].map(|e| pose.world_from_camera_dir(e));
    let r = 0.5 * person.width_m;
    let mut bounds = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for corner in 0..8 {
        let p = [
            person.position_m[0] + if corner & 1 == 0 { -r } else { r },
            person.position_m[1] + if corner & 2 == 0 { -r } else { r },
            if corner & 4 == 0 {
                0.0
            } else {
                person.height_m
            },
        ];
        let rel = [
            p[0] - pose.position_world_m[0],
            p[1] - pose.position_world_m[1],
            p[2] - pose.position_world_m[2],
        ];
        let [u, v] = intrinsics.project(axes.map(|axis| dot(rel, axis)))?;
        bounds = [
            bounds[0].min(u),
            bounds[1].min(v),
            bounds[2].max(u),
            bounds[3].max(v),
        ];
    }
    Some([
        bounds[0] - 2.0,
        bounds[1] - 2.0,
        bounds[2] + 2.0,
        bounds[3] + 2.0,
    ])
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    a.map(|x| x / n)
}

fn scale(c: [f64; 3], k: f64) -> [f64; 3] {
    c.map(|x| x * k)
}

/// Noise octaves: (cell side in m, weight, lattice offset).
const OCTAVES: [(f64, f64, usize); 3] = [(0.32, 0.4, 11), (0.1, 0.35, 53), (0.03, 0.25, 97)];
/// An octave fades out below this many pixels per cell ...
const OCTAVE_FADE_START_PX: f64 = 4.0;
/// ... and is gone (its mean, 0) at this many.
const OCTAVE_FADE_END_PX: f64 = 2.0;
/// Surfaces of the noise field (each has its own lattice).
const FLOOR_SURFACE: usize = 0;
const WALL_SURFACE: usize = 131;

/// Side of the lattice value table; the noise repeats after this many
/// cells (7.7 m for the finest octave, 82 m for the coarsest), and the
/// octaves' sum does not repeat inside any room the scenes describe.
const LATTICE_SIDE: usize = 256;

/// SplitMix64's finaliser: a well-mixed 64-bit hash of `z`.
const fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The lattice's values in [−1, 1], fixed at compile time (a table lookup
/// is several times cheaper per pixel than hashing).
static LATTICE: [f32; LATTICE_SIDE * LATTICE_SIDE] = {
    let mut table = [0.0f32; LATTICE_SIDE * LATTICE_SIDE];
    let mut i = 0;
    while i < table.len() {
        // The top 24 bits as a uniform value in [−1, 1).
        table[i] = (splitmix64(i as u64) >> 40) as f32 / (1u32 << 23) as f32 - 1.0;
        i += 1;
    }
    table
};

/// `x.floor()` as an integer without a libm call (baseline x86-64 has no
/// rounding instruction); saturates far outside any scene.
fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    i - i64::from((i as f64) > x)
}

/// Value noise in [−1, 1] on a unit lattice, smoothstep-interpolated;
/// `offset` shifts the lattice so surfaces and octaves differ.
fn value_noise(x: f64, y: f64, offset: usize) -> f64 {
    let (ix, iy) = (floor_i64(x), floor_i64(y));
    let (fx, fy) = (ix as f64, iy as f64);
    // Wrapping into the table is the intended repetition.
    let (ix, iy) = (
        (ix as usize).wrapping_add(offset),
        (iy as usize).wrapping_add(offset.wrapping_mul(7)),
    );
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let mask = LATTICE_SIDE - 1;
    let value = |i: usize, j: usize| f64::from(LATTICE[(j & mask) * LATTICE_SIDE + (i & mask)]);
    let (i1, j1) = (ix.wrapping_add(1), iy.wrapping_add(1));
    let top = value(ix, iy) + sx * (value(i1, iy) - value(ix, iy));
    let bottom = value(ix, j1) + sx * (value(i1, j1) - value(ix, j1));
    top + sy * (bottom - top)
}

/// The surface texture at plane coordinates (a, b) m, in [−1, 1]: the
/// octaves' weighted sum, each octave faded by how many pixels its cell
/// covers (`footprint_m` is one pixel's size on the surface), then
/// sharpened so blobs have edges a corner detector can use.
fn surface_texture(a_m: f64, b_m: f64, footprint_m: f64, surface: usize) -> f64 {
    let mut sum = 0.0;
    for (cell_m, weight, offset) in OCTAVES {
        let cell_px = cell_m / footprint_m;
        let fade = ((cell_px - OCTAVE_FADE_END_PX) / (OCTAVE_FADE_START_PX - OCTAVE_FADE_END_PX))
            .clamp(0.0, 1.0);
        if fade > 0.0 {
            sum += fade * weight * value_noise(a_m / cell_m, b_m / cell_m, surface + offset);
        }
    }
    (2.0 * sum).clamp(-1.0, 1.0)
}

/// One pixel's size, m, where a ray of direction `d` (camera z = 1) hits a
/// plane at depth `t` with `cos_incidence` between the ray and the normal:
/// the geometric mean of the across and the along (stretched) size.
fn footprint_m(t: f64, d: [f64; 3], cos_incidence: f64, fx_px: f64) -> f64 {
    t * dot(d, d).sqrt() / fx_px / cos_incidence.abs().max(1e-3).sqrt()
}

/// A marker on the floor with its yaw's sine and cosine.
struct FloorMarker<'a> {
    marker: &'a Marker,
    sin_yaw: f64,
    cos_yaw: f64,
}

/// A raised or tilted marker with its `world_from_marker` axes and centre.
struct Board<'a> {
    marker: &'a Marker,
    axes_world: [[f64; 3]; 3],
    centre_world_m: [f64; 3],
}

/// What every ray of one frame shares, computed once per frame.
struct Frame<'a> {
    scene: &'a Scene,
    floor_markers: Vec<FloorMarker<'a>>,
    boards: Vec<Board<'a>>,
    /// The optical centre (world), m.
    o: [f64; 3],
    /// The back wall's plane, and the height its texture starts at, m.
    wall_y_m: f64,
    wall_texture_from_z_m: f64,
    /// Unit direction towards the light (world).
    light: [f64; 3],
    fx_px: f64,
}

/// The colour (RGB) seen along world direction `d`; `people_bits` marks
/// the people that may cover the pixel (bit i: person i).
fn shade_ray(frame: &Frame, d: [f64; 3], people_bits: u64) -> [f64; 3] {
    let Frame {
        scene,
        ref floor_markers,
        ref boards,
        o,
        wall_y_m,
        wall_texture_from_z_m,
        light,
        fx_px,
    } = *frame;
    let mut best_t = f64::INFINITY;
    let mut colour = [200.0, 205.0, 215.0];
    // Floor.
    if d[2] < 0.0 {
        let t = -o[2] / d[2];
        if t > 0.0 && t < best_t {
            best_t = t;
            let cos_incidence = d[2] / dot(d, d).sqrt();
            let footprint = footprint_m(t, d, cos_incidence, fx_px);
            colour = floor_colour(
                scene,
                floor_markers,
                o[0] + t * d[0],
                o[1] + t * d[1],
                footprint,
            );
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
            let base = if z < 0.12 {
                [120.0, 110.0, 100.0]
            } else {
                [205.0, 200.0, 190.0]
            };
            let cos_incidence = d[1] / dot(d, d).sqrt();
            let footprint = footprint_m(t, d, cos_incidence, fx_px);
            // Plain behind the people, textured above their heads.
            let weight = ramp(
                z,
                wall_texture_from_z_m,
                wall_texture_from_z_m + TEXTURE_RAMP_M,
            );
            colour = if weight > 0.0 {
                let texture = surface_texture(o[0] + t * d[0], z, footprint, WALL_SURFACE);
                scale(base, 1.0 + weight * WALL_CONTRAST * texture)
            } else {
                base
            };
        }
    }
    for board in boards {
        if let Some((t, marker)) = marker_board_hit(board, o, d)
            && t < best_t
        {
            best_t = t;
            colour = marker;
        }
    }
    for (index, person) in scene.people.iter().enumerate() {
        // Persons past the 64th are always tested.
        if index < 64 && people_bits & (1 << index) == 0 {
            continue;
        }
        if let Some((t, n, part)) = hit_figure(person, o, d)
            && t < best_t
        {
            best_t = t;
            let base = match part {
                Part::Shirt => SHIRTS[index % SHIRTS.len()],
                Part::Trousers => TROUSERS,
                Part::Shoes => SHOES,
                Part::Skin => SKIN,
            };
            colour = scale(base, 0.35 + 0.65 * dot(n, light).max(0.0));
        }
    }
    colour
}

/// What a ray hit of a person, for its colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Part {
    Shirt,
    Trousers,
    Shoes,
    Skin,
}

/// The figure's proportions: heights as fractions of the person's height,
/// horizontal sizes as fractions of their shoulder width (the whole figure
/// stays inside the `width_m` square around its axis, which
/// [`person_bounds_px`] culls by). Roughly an adult's: shoulders at 0.82,
/// the crotch at 0.47, hands at 0.47 of the height; arms hanging against
/// the torso, two legs a little apart (feet wider than hips), a neck under
/// an ellipsoid head. A plain cylinder had no silhouette a people detector
/// knows: OpenCV's full-body cascade found 14 % of the people, HOG none;
/// this figure 76 % and 13 % (docs/sim.md "Renderer", where the legs'
/// spread is weighed).
const SHOULDER_Z: f64 = 0.82;
const CROTCH_Z: f64 = 0.47;
const HAND_Z: f64 = 0.47;
const SHOE_Z: f64 = 0.035;
const WAIST_Z: f64 = 0.53;
const ARM_R: f64 = 0.1;
const TORSO_RX: f64 = 0.3;
const TORSO_RY: f64 = 0.28;
const LEG_R: f64 = 0.14;
const LEG_X: f64 = 0.16;
const NECK_R: f64 = 0.1;
const FOOT_X: f64 = 0.2;
const HEAD_RX: f64 = 0.2;

/// The nearest hit of world ray `o + t d` (t > 0) on `person`'s figure:
/// (t, unit normal, part). The person faces the world's −y (the search
/// box's side; the back wall is behind them at +y).
fn hit_figure(person: &Person, o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3], Part)> {
    let (h, w) = (person.height_m, person.width_m);
    let [px, py] = person.position_m;
    let head_r = 0.115 * h / 1.7;
    let shoulder_z = SHOULDER_Z * h;
    let arm_r = ARM_R * w;
    let arm_x = 0.5 * w - arm_r;
    let mut best: Option<(f64, [f64; 3], Part)> = None;
    let mut take = |hit: Option<(f64, [f64; 3])>, part: Part| {
        if let Some((t, n)) = hit
            && best.is_none_or(|b| t < b.0)
        {
            best = Some((t, n, part));
        }
    };
    // Torso (waist to shoulders, with its flat top), trousers below the waist.
    let torso = column(
        o,
        d,
        [px, py],
        [TORSO_RX * w, TORSO_RY * w],
        CROTCH_Z * h - 0.02 * h,
        shoulder_z,
    );
    let waist_z = WAIST_Z * h;
    take(
        torso.filter(|&(t, _)| o[2] + t * d[2] >= waist_z),
        Part::Shirt,
    );
    take(
        torso.filter(|&(t, _)| o[2] + t * d[2] < waist_z),
        Part::Trousers,
    );
    // Neck, head.
    take(
        column(
            o,
            d,
            [px, py],
            [NECK_R * w; 2],
            shoulder_z,
            h - 1.6 * head_r,
        ),
        Part::Skin,
    );
    take(
        ellipsoid(
            o,
            d,
            [px, py, h - head_r],
            [HEAD_RX * w, HEAD_RX * w, head_r],
        ),
        Part::Skin,
    );
    for side in [-1.0, 1.0] {
        // An arm: a sleeve from the shoulder (a ball) down to the hand (a ball).
        let x = px + side * arm_x;
        let hand_z = HAND_Z * h + arm_r;
        let top_z = shoulder_z - arm_r;
        take(
            column(o, d, [x, py], [arm_r; 2], hand_z, top_z),
            Part::Shirt,
        );
        take(sphere(o, d, [x, py, top_z], arm_r), Part::Shirt);
        take(sphere(o, d, [x, py, hand_z], arm_r), Part::Skin);
        // A leg, hip to ankle, the feet apart; its shoe at the bottom.
        let hip = [px + side * LEG_X * w, py, CROTCH_Z * h];
        let ankle = [px + side * FOOT_X * w, py, LEG_R * w];
        let leg = capsule(o, d, hip, ankle, LEG_R * w);
        let shoe_z = SHOE_Z * h + LEG_R * w;
        take(
            leg.filter(|&(t, _)| o[2] + t * d[2] >= shoe_z),
            Part::Trousers,
        );
        take(leg.filter(|&(t, _)| o[2] + t * d[2] < shoe_z), Part::Shoes);
    }
    best
}

/// The nearest hit (t > 0, unit normal) of ray `o + t d` on the upright
/// elliptic column of semi-axes `r_m` around `centre_m` from `z0_m` to
/// `z1_m`, with its flat top (no one looks at the bottom).
fn column(
    o: [f64; 3],
    d: [f64; 3],
    centre_m: [f64; 2],
    r_m: [f64; 2],
    z0_m: f64,
    z1_m: f64,
) -> Option<(f64, [f64; 3])> {
    // In the column's unit-circle coordinates: (x/rx)² + (y/ry)² = 1.
    let ox = (o[0] - centre_m[0]) / r_m[0];
    let oy = (o[1] - centre_m[1]) / r_m[1];
    let dx = d[0] / r_m[0];
    let dy = d[1] / r_m[1];
    let mut best = None;
    let a = dx * dx + dy * dy;
    if a > 1e-12 {
        let b = ox * dx + oy * dy;
        let c = ox * ox + oy * oy - 1.0;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o[2] + t * d[2];
            if t > 0.0 && (z0_m..=z1_m).contains(&z) {
                let n = normalize([(ox + t * dx) / r_m[0], (oy + t * dy) / r_m[1], 0.0]);
                best = Some((t, n));
            }
        }
    }
    if d[2] < 0.0 {
        let t = (z1_m - o[2]) / d[2];
        let x = ox + t * dx;
        let y = oy + t * dy;
        if t > 0.0 && x * x + y * y <= 1.0 && best.is_none_or(|(tb, _)| t < tb) {
            best = Some((t, [0.0, 0.0, 1.0]));
        }
    }
    best
}

/// The nearest hit (t > 0, unit normal) of ray `o + t d` on the capsule
/// of radius `r_m` around the segment from `a_m` to `b_m`.
fn capsule(
    o: [f64; 3],
    d: [f64; 3],
    a_m: [f64; 3],
    b_m: [f64; 3],
    r_m: f64,
) -> Option<(f64, [f64; 3])> {
    let sub = |p: [f64; 3], q: [f64; 3]| [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
    let ba = sub(b_m, a_m);
    let oa = sub(o, a_m);
    let baba = dot(ba, ba);
    let bard = dot(ba, d);
    let baoa = dot(ba, oa);
    let rdoa = dot(d, oa);
    let oaoa = dot(oa, oa);
    let dd = dot(d, d);
    // The infinite cylinder around the axis, then the caps.
    let a = baba * dd - bard * bard;
    let b = baba * rdoa - baoa * bard;
    let c = baba * oaoa - baoa * baoa - r_m * r_m * baba;
    let mut best = None;
    if a > 1e-12 {
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let y = baoa + t * bard;
            if t > 0.0 && y > 0.0 && y < baba {
                let p = [oa[0] + t * d[0], oa[1] + t * d[1], oa[2] + t * d[2]];
                let k = y / baba;
                best = Some((t, normalize(sub(p, ba.map(|x| x * k)))));
            }
        }
    }
    for end in [a_m, b_m] {
        if let Some(hit) = sphere(o, d, end, r_m)
            && best.is_none_or(|(tb, _)| hit.0 < tb)
        {
            best = Some(hit);
        }
    }
    best
}

/// The nearest hit (t > 0, unit normal) of ray `o + t d` on the
/// axis-aligned ellipsoid of semi-axes `r_m` around `centre_m`.
fn ellipsoid(
    o: [f64; 3],
    d: [f64; 3],
    centre_m: [f64; 3],
    r_m: [f64; 3],
) -> Option<(f64, [f64; 3])> {
    // A unit sphere in the ellipsoid's scaled coordinates; t is the same.
    let os: [f64; 3] = std::array::from_fn(|k| (o[k] - centre_m[k]) / r_m[k]);
    let ds: [f64; 3] = std::array::from_fn(|k| d[k] / r_m[k]);
    let (t, n) = sphere(os, ds, [0.0; 3], 1.0)?;
    Some((t, normalize(std::array::from_fn(|k| n[k] / r_m[k]))))
}

/// The nearest hit (t > 0, unit normal) of ray `o + t d` on a sphere.
fn sphere(o: [f64; 3], d: [f64; 3], centre_m: [f64; 3], r_m: f64) -> Option<(f64, [f64; 3])> {
    let oc = [o[0] - centre_m[0], o[1] - centre_m[1], o[2] - centre_m[2]];
    let a = dot(d, d);
    let b = dot(oc, d);
    let c = dot(oc, oc) - r_m * r_m;
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t > 0.0).then(|| {
        (
            t,
            normalize([oc[0] + t * d[0], oc[1] + t * d[1], oc[2] + t * d[2]]),
        )
    })
}

/// 0 below `from`, 1 above `to`, smoothstep between.
fn ramp(x: f64, from: f64, to: f64) -> f64 {
    let s = ((x - from) / (to - from)).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// The texture stays off the surfaces right around the people: OpenCV's
/// Haar full-body cascade (the detector the sim flights use) finds none of
/// three-people's people in front of a textured wall or on a textured floor
/// (measured, docs/sim.md). The wall is textured from this far above the
/// tallest head ...
const WALL_TEXTURE_ABOVE_HEADS_M: f64 = 0.5;
/// ... the floor from this far outside each person's cylinder ...
const FLOOR_TEXTURE_CLEARANCE_M: f64 = 0.6;
/// ... both reaching full contrast over this distance.
const TEXTURE_RAMP_M: f64 = 0.4;
/// Where the back wall stands: two metres behind the rearmost person, m
/// (world y). A marker on it must stand in front of this plane.
pub fn back_wall_y_m(people: &[Person]) -> f64 {
    people
        .iter()
        .map(|p| p.position_m[1])
        .fold(f64::NEG_INFINITY, f64::max)
        + 2.0
}

/// Relative brightness swing of the wall and the floor texture.
const WALL_CONTRAST: f64 = 0.45;
const FLOOR_CONTRAST: f64 = 0.6;
const FLOOR_BASE: [f64; 3] = [160.0, 140.0, 110.0];

/// The colour of the marker (with its quiet zone) at (`mx`, `my`) in the
/// marker's frame, m from its centre; `None` outside the quiet zone.
fn marker_colour(m: &Marker, mx: f64, my: f64) -> Option<[f64; 3]> {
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
        return Some(if white { [245.0; 3] } else { [15.0; 3] });
    }
    if mx.abs() <= half + cell && my.abs() <= half + cell {
        return Some([245.0; 3]);
    }
    None
}

/// Where the ray `o + t·d` meets a marker that is a board of its own: the
/// ray parameter and the colour there, if it hits the board.
fn marker_board_hit(board: &Board, o: [f64; 3], d: [f64; 3]) -> Option<(f64, [f64; 3])> {
    let [x_axis, y_axis, normal] = board.axes_world;
    let centre = board.centre_world_m;
    let denom = dot(d, normal);
    if denom.abs() < 1e-12 {
        return None;
    }
    let to_centre = [centre[0] - o[0], centre[1] - o[1], centre[2] - o[2]];
    let t = dot(to_centre, normal) / denom;
    if t <= 0.0 {
        return None;
    }
    let from_centre = [
        o[0] + t * d[0] - centre[0],
        o[1] + t * d[1] - centre[1],
        o[2] + t * d[2] - centre[2],
    ];
    marker_colour(
        board.marker,
        dot(from_centre, x_axis),
        dot(from_centre, y_axis),
    )
    .map(|c| (t, c))
}

fn floor_colour(
    scene: &Scene,
    floor_markers: &[FloorMarker],
    x: f64,
    y: f64,
    footprint_m: f64,
) -> [f64; 3] {
    // Overlapping floor markers: the first in `Scene::markers` order shows.
    for &FloorMarker {
        marker: m,
        sin_yaw: s,
        cos_yaw: c,
    } in floor_markers
    {
        let dx = x - m.position_m[0];
        let dy = y - m.position_m[1];
        // Marker frame coordinates, origin at the marker's centre.
        let mx = c * dx + s * dy;
        let my = -s * dx + c * dy;
        if let Some(colour) = marker_colour(m, mx, my) {
            return colour;
        }
    }
    let clearance_m = scene
        .people
        .iter()
        .map(|p| {
            ((x - p.position_m[0]).powi(2) + (y - p.position_m[1]).powi(2)).sqrt() - 0.5 * p.width_m
        })
        .fold(f64::INFINITY, f64::min);
    let weight = ramp(
        clearance_m,
        FLOOR_TEXTURE_CLEARANCE_M,
        FLOOR_TEXTURE_CLEARANCE_M + TEXTURE_RAMP_M,
    );
    if weight > 0.0 {
        scale(
            FLOOR_BASE,
            1.0 + weight * FLOOR_CONTRAST * surface_texture(x, y, footprint_m, FLOOR_SURFACE),
        )
    } else {
        FLOOR_BASE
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

    /// The grey level OpenCV prints at (`mx`, `my`) m from the centre of a
    /// marker of side `size_m` whose inner bits are `rows` (top row first,
    /// '1' white), counting the quiet zone; `None` outside it.
    fn printed_grey(rows: [&str; 4], size_m: f64, mx: f64, my: f64) -> Option<u8> {
        let cell_m = size_m / 6.0;
        // Cell column and row from the quiet zone's top-left cell (0) on.
        let col = ((mx + 4.0 * cell_m) / cell_m).floor() as i64;
        let row = ((4.0 * cell_m - my) / cell_m).floor() as i64;
        match (col, row) {
            (c, r) if !(0..8).contains(&c) || !(0..8).contains(&r) => None,
            (0 | 7, _) | (_, 0 | 7) => Some(245),
            (1 | 6, _) | (_, 1 | 6) => Some(15),
            (c, r) => Some(if rows[r as usize - 2].as_bytes()[c as usize - 2] == b'1' {
                245
            } else {
                15
            }),
        }
    }

    #[test]
    fn board_markers_show_their_cells_and_the_nearest_one_wins() {
        // A person off to the side; the floor marker (id 0) out of view under the camera.
        let head = "name = \"t\"\nreference = \"thirds-row-3\"\n\
            [[people]]\nposition_m = [2.5, 4.0]\nheight_m = 1.7\nwidth_m = 0.45\n";
        let far_board = "[[extra_markers]]\nid = 1\nposition_m = [0.0, 3.0]\nheight_m = 1.2\n\
            tilt_deg = 90.0\nsize_m = 0.5\n";
        // DICT_4X4_50 id 1 (0x0f9a) and id 2 (0x332d), rows top first.
        let id1 = ["0000", "1111", "1001", "1010"];
        let id2 = ["0011", "0011", "0010", "1101"];
        let k = Intrinsics::BEBOP2;
        let pose = CameraPose {
            position_world_m: [0.0, 0.0, 1.2],
            yaw_rad: std::f64::consts::FRAC_PI_2,
            tilt_rad: 0.0,
        };
        // Facing the camera, level with it: marker point (mx, my) at depth
        // `depth_m` is world (mx, depth_m, 1.2 + my), camera (mx, −my, depth_m).
        let pixel_of = |frame: &CameraFrame, mx: f64, my: f64, depth_m: f64| {
            let u = (k.cx_px + k.fx_px * mx / depth_m).floor() as u32;
            let v = (k.cy_px - k.fy_px * my / depth_m).floor() as u32;
            let i = ((v * k.width_px + u) * 3) as usize;
            [frame.bgr[i], frame.bgr[i + 1], frame.bgr[i + 2]]
        };
        let cell_m = 0.5 / 6.0;
        // Sample points at the cell centres of the 8×8 cells (quiet zone included).
        let centres: Vec<f64> = (0..8).map(|i| (f64::from(i) - 3.5) * cell_m).collect();

        let scene = Scene::from_toml_str(&format!("{head}{far_board}")).unwrap();
        let frame = render(&scene, &pose, &k, 0);
        let mut dark_and_light = [0, 0];
        for &mx in &centres {
            for &my in &centres {
                let grey = printed_grey(id1, 0.5, mx, my).unwrap();
                assert_eq!(
                    pixel_of(&frame, mx, my, 3.0),
                    [grey; 3],
                    "cell at ({mx}, {my})"
                );
                dark_and_light[usize::from(grey == 245)] += 1;
            }
        }
        assert!(
            dark_and_light[0] > 20 && dark_and_light[1] > 20,
            "{dark_and_light:?}"
        );
        // The top-left border cell is dark, the quiet zone left of it light.
        assert_eq!(pixel_of(&frame, -2.5 * cell_m, 2.5 * cell_m, 3.0), [15; 3]);
        assert_eq!(pixel_of(&frame, -3.5 * cell_m, 2.5 * cell_m, 3.0), [245; 3]);
        // Beside the board: the plain wall (bgr of [205, 200, 190]) behind it.
        assert_eq!(pixel_of(&frame, 0.6, 0.0, 3.0), [190, 200, 205]);

        // A smaller board in front of the first one hides its middle,
        // though it is listed first (nearest wins, not last drawn).
        let nearer = format!(
            "{head}[[extra_markers]]\nid = 2\nposition_m = [0.0, 2.0]\nheight_m = 1.2\n\
             tilt_deg = 90.0\nsize_m = 0.2\n{far_board}"
        );
        let frame = render(&Scene::from_toml_str(&nearer).unwrap(), &pose, &k, 0);
        let mut differ = 0;
        for &mx in &centres {
            for &my in &centres {
                // The far marker's cell centre, and where its ray meets the near board.
                let (near_mx, near_my) = (mx * 2.0 / 3.0, my * 2.0 / 3.0);
                let far = printed_grey(id1, 0.5, mx, my).unwrap();
                let expected = printed_grey(id2, 0.2, near_mx, near_my).unwrap_or(far);
                // Only where the point is over 0.1 near cell (≥ 0.9 px) from
                // the near board's cell edges, so the pixel's cell is unambiguous.
                let near_cell_m = 0.2 / 6.0;
                let clear = |x: f64| ((x / near_cell_m).fract().abs() - 0.5).abs() < 0.4;
                if clear(near_mx) && clear(near_my) {
                    differ += usize::from(expected != far);
                    assert_eq!(
                        pixel_of(&frame, mx, my, 3.0),
                        [expected; 3],
                        "cell at ({mx}, {my})"
                    );
                }
            }
        }
        assert!(differ > 5, "{differ}");
    }

    #[test]
    fn skipping_people_outside_their_pixel_boxes_changes_no_pixel() {
        let scene = Scene::builtin("three-people").unwrap();
        let k = Intrinsics::BEBOP2;
        let person = scene.people[1].position_m;
        for (position_world_m, yaw_rad) in [
            ([0.0, 0.0, 1.2], std::f64::consts::FRAC_PI_2),
            ([-1.5, 0.75, 1.8], 1.2),
            // Beside a person: some of its box corners are behind the camera.
            ([person[0] + 0.3, person[1], 1.0], 0.0),
        ] {
            let pose = CameraPose {
                position_world_m,
                yaw_rad,
                tilt_rad: 0.0,
            };
            let culled = render_with(&scene, &pose, &k, 0, true);
            let full = render_with(&scene, &pose, &k, 0, false);
            assert!(culled.bgr == full.bgr, "view from {position_world_m:?}");
        }
    }

    #[test]
    fn the_texture_is_deterministic_does_not_repeat_and_fades_when_too_fine() {
        let fine_m = 0.002;
        let samples: Vec<(f64, f64)> = (0..400)
            .map(|i| (-3.0 + 0.0137 * f64::from(i), 1.0 + 0.0071 * f64::from(i)))
            .collect();
        let at = |x: f64, y: f64| surface_texture(x, y, fine_m, FLOOR_SURFACE);
        for &(x, y) in &samples {
            let value = at(x, y);
            assert_eq!(value.to_bits(), at(x, y).to_bits());
            assert!((-1.0..=1.0).contains(&value), "{value} at ({x}, {y})");
        }
        // The old floor repeated every 0.5 m (1 m for a colour); the
        // texture at a shift of 0.5, 1 or 2 m is unrelated: mean absolute
        // difference near that of independent values, not near 0.
        let spread = samples.iter().map(|&(x, y)| at(x, y).abs()).sum::<f64>() / 400.0;
        for shift_m in [0.5, 1.0, 2.0] {
            let diff = samples
                .iter()
                .map(|&(x, y)| (at(x, y) - at(x + shift_m, y)).abs())
                .sum::<f64>()
                / 400.0;
            assert!(diff > 0.5 * spread, "shift {shift_m} m: {diff} vs {spread}");
        }
        // The wall's lattice differs from the floor's.
        let wall_diff = samples
            .iter()
            .map(|&(x, y)| (at(x, y) - surface_texture(x, y, fine_m, WALL_SURFACE)).abs())
            .sum::<f64>()
            / 400.0;
        assert!(wall_diff > 0.5 * spread);
        // A pixel larger than every octave's cells sees their mean: flat.
        assert_eq!(surface_texture(0.3, 0.7, 1.0, FLOOR_SURFACE), 0.0);
    }
}
