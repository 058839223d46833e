//! What people see: skyframe values turned into Foxglove's well-known
//! messages (image annotations, transforms, scene entities, log levels) and
//! camera frames into JPEG.
//!
//! Contract: pure conversions, no I/O. Frames: `world` (origin on the floor at
//! the marker, z up), `body` (the drone: x forward, y left, z up) and `camera`
//! (optical: x right, y down, z forward). Image coordinates are pixels, origin
//! top-left.

use foxglove::messages::{
    CircleAnnotation, Color, CubePrimitive, FrameTransform, FrameTransforms, ImageAnnotations,
    Point2, PointsAnnotation, Pose, Quaternion, SceneEntity, SceneUpdate, SpherePrimitive,
    TextAnnotation, Timestamp, Vector3, points_annotation,
};
use skyframe_msgs::DetectionBox;

pub const WORLD_FRAME_ID: &str = "world";
pub const BODY_FRAME_ID: &str = "body";
pub const CAMERA_FRAME_ID: &str = "camera";

/// A loop-clock time as a Foxglove timestamp (the loop clock starts at 0, so
/// these read as seconds since the flight began).
pub fn timestamp(t_ns: u64) -> Timestamp {
    // Saturate rather than wrap: u32 seconds cover 136 years of flight.
    let sec = u32::try_from(t_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (t_ns % 1_000_000_000) as u32)
}

/// Why a frame could not become a JPEG.
#[derive(Debug, thiserror::Error)]
pub enum JpegError {
    #[error("a {width_px}×{height_px} px frame is larger than JPEG's 65535 px a side")]
    TooLarge { width_px: u32, height_px: u32 },
    #[error("JPEG encoding: {0}")]
    Encode(#[from] jpeg_encoder::EncodingError),
}

/// A BGR frame (row-major, `width_px * height_px * 3` bytes, checked by the
/// caller) as a baseline JPEG of the given quality (chroma 4:2:0 below
/// quality 90).
pub fn encode_jpeg(
    width_px: u32,
    height_px: u32,
    bgr: &[u8],
    quality: u8,
) -> Result<Vec<u8>, JpegError> {
    let (Ok(width), Ok(height)) = (u16::try_from(width_px), u16::try_from(height_px)) else {
        return Err(JpegError::TooLarge {
            width_px,
            height_px,
        });
    };
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, quality).encode(
        bgr,
        width,
        height,
        jpeg_encoder::ColorType::Bgr,
    )?;
    Ok(jpeg)
}

/// A 2D Gaussian in image pixels: a subject of the mixture, or of the
/// reference composition.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gaussian2 {
    pub mean_px: [f64; 2],
    /// Covariance entries xx, xy, yy, px².
    pub cov_px2: [f64; 3],
    pub weight: f64,
}

/// The image overlay of one tick.
#[derive(Debug, Clone, Copy)]
pub struct Overlay<'a> {
    pub t_ns: u64,
    pub boxes: &'a [DetectionBox],
    pub subjects: &'a [Gaussian2],
    pub reference: &'a [Gaussian2],
    /// D^c = KL(subjects ‖ reference), when it could be computed.
    pub score_dc: Option<f64>,
    /// A short line of state, drawn top-left (e.g. the mission phase).
    pub label: &'a str,
}

/// A rigid transform `parent_from_child`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub translation_m: [f64; 3],
    /// Unit quaternion [x, y, z, w].
    pub rotation_xyzw: [f64; 4],
}

/// The transforms of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frames {
    pub t_ns: u64,
    pub world_from_body: Rigid,
    pub body_from_camera: Rigid,
}

/// One cell of the composition map (paper eq. 17), value in [0, 1], 1 best.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapCell {
    pub center_m: [f64; 3],
    pub size_m: [f64; 3],
    pub value: f64,
}

/// A place the drone observed D^c.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    pub position_m: [f64; 3],
    pub dc: f64,
}

/// The search as a 3D scene.
#[derive(Debug, Clone, Copy)]
pub struct SearchScene<'a> {
    pub t_ns: u64,
    pub box_min_m: [f64; 3],
    pub box_max_m: [f64; 3],
    pub map: &'a [MapCell],
    pub observations: &'a [Observation],
    pub target_m: Option<[f64; 3]>,
}

/// Log severity, as Foxglove numbers it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Debug,
    Info,
    Warning,
    Error,
}

impl LogLevel {
    pub fn foxglove_code(self) -> i32 {
        use foxglove::messages::log::Level;
        match self {
            Self::Debug => Level::Debug as i32,
            Self::Info => Level::Info as i32,
            Self::Warning => Level::Warning as i32,
            Self::Error => Level::Error as i32,
        }
    }
}

const DETECTION_COLOR: Color = Color {
    r: 0.1,
    g: 0.9,
    b: 0.2,
    a: 1.0,
};
const SUBJECT_COLOR: Color = Color {
    r: 1.0,
    g: 0.6,
    b: 0.0,
    a: 1.0,
};
const REFERENCE_COLOR: Color = Color {
    r: 0.2,
    g: 0.5,
    b: 1.0,
    a: 1.0,
};
const TEXT_COLOR: Color = Color {
    r: 1.0,
    g: 1.0,
    b: 1.0,
    a: 1.0,
};
const TEXT_BACKGROUND: Color = Color {
    r: 0.0,
    g: 0.0,
    b: 0.0,
    a: 0.6,
};

/// Points on a Gaussian's 1σ ellipse, closed by `LineLoop`.
pub fn ellipse_points(gaussian: &Gaussian2, points: usize) -> Vec<Point2> {
    let [xx, xy, yy] = gaussian.cov_px2;
    let half_trace = 0.5 * (xx + yy);
    let radius = (0.25 * (xx - yy) * (xx - yy) + xy * xy).sqrt();
    // A covariance rounded to slightly indefinite still draws (as a line).
    let sigma_major = (half_trace + radius).max(0.0).sqrt();
    let sigma_minor = (half_trace - radius).max(0.0).sqrt();
    let angle = 0.5 * (2.0 * xy).atan2(xx - yy);
    let (sin_a, cos_a) = angle.sin_cos();
    (0..points)
        .map(|i| {
            let t = std::f64::consts::TAU * i as f64 / points as f64;
            let (u, v) = (sigma_major * t.cos(), sigma_minor * t.sin());
            Point2 {
                x: gaussian.mean_px[0] + cos_a * u - sin_a * v,
                y: gaussian.mean_px[1] + sin_a * u + cos_a * v,
            }
        })
        .collect()
}

fn polyline(
    t_ns: u64,
    kind: points_annotation::Type,
    points: Vec<Point2>,
    color: Color,
    thickness: f64,
) -> PointsAnnotation {
    PointsAnnotation {
        timestamp: Some(timestamp(t_ns)),
        r#type: kind as i32,
        points,
        outline_color: Some(color),
        outline_colors: Vec::new(),
        fill_color: None,
        thickness,
        metadata: Vec::new(),
    }
}

/// Detections as boxes, subjects and reference as 1σ ellipses with their
/// means as circles, and a text line with the label and D^c.
pub fn image_annotations(overlay: &Overlay<'_>) -> ImageAnnotations {
    let t_ns = overlay.t_ns;
    let mut points = Vec::new();
    let mut circles = Vec::new();
    for detection in overlay.boxes {
        let (u0, v0) = (f64::from(detection.u0_px), f64::from(detection.v0_px));
        let (u1, v1) = (f64::from(detection.u1_px), f64::from(detection.v1_px));
        let corners = vec![
            Point2 { x: u0, y: v0 },
            Point2 { x: u1, y: v0 },
            Point2 { x: u1, y: v1 },
            Point2 { x: u0, y: v1 },
        ];
        points.push(polyline(
            t_ns,
            points_annotation::Type::LineLoop,
            corners,
            DETECTION_COLOR,
            2.0,
        ));
    }
    for (gaussians, color) in [
        (overlay.subjects, SUBJECT_COLOR),
        (overlay.reference, REFERENCE_COLOR),
    ] {
        for gaussian in gaussians {
            points.push(polyline(
                t_ns,
                points_annotation::Type::LineLoop,
                ellipse_points(gaussian, 48),
                color,
                2.0,
            ));
            circles.push(CircleAnnotation {
                timestamp: Some(timestamp(t_ns)),
                position: Some(Point2 {
                    x: gaussian.mean_px[0],
                    y: gaussian.mean_px[1],
                }),
                diameter: 6.0,
                thickness: 2.0,
                fill_color: Some(color),
                outline_color: Some(color),
                metadata: Vec::new(),
            });
        }
    }
    let score = match overlay.score_dc {
        Some(dc) => format!("D^c = {dc:.4}"),
        None => "D^c = -".to_string(),
    };
    let texts = vec![TextAnnotation {
        timestamp: Some(timestamp(t_ns)),
        position: Some(Point2 { x: 8.0, y: 20.0 }),
        text: format!("{}  {score}", overlay.label),
        font_size: 16.0,
        text_color: Some(TEXT_COLOR),
        background_color: Some(TEXT_BACKGROUND),
        metadata: Vec::new(),
    }];
    ImageAnnotations {
        timestamp: Some(timestamp(t_ns)),
        circles,
        points,
        texts,
        metadata: Vec::new(),
    }
}

fn transform(t_ns: u64, parent: &str, child: &str, rigid: &Rigid) -> FrameTransform {
    let [x, y, z] = rigid.translation_m;
    let [qx, qy, qz, qw] = rigid.rotation_xyzw;
    FrameTransform {
        timestamp: Some(timestamp(t_ns)),
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: Some(Vector3 { x, y, z }),
        rotation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

/// world → body → camera.
pub fn frame_transforms(frames: &Frames) -> FrameTransforms {
    FrameTransforms {
        transforms: vec![
            transform(
                frames.t_ns,
                WORLD_FRAME_ID,
                BODY_FRAME_ID,
                &frames.world_from_body,
            ),
            transform(
                frames.t_ns,
                BODY_FRAME_ID,
                CAMERA_FRAME_ID,
                &frames.body_from_camera,
            ),
        ],
    }
}

fn at(position_m: [f64; 3]) -> Option<Pose> {
    let [x, y, z] = position_m;
    Some(Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

/// The search box as a translucent cube, the map's cells coloured from red
/// (poor) to green (good) with opacity growing with the value, the
/// observations as spheres sized by their score, and the target.
pub fn scene_update(scene: &SearchScene<'_>) -> SceneUpdate {
    let t_ns = scene.t_ns;
    let center = |min: [f64; 3], max: [f64; 3]| std::array::from_fn(|i| 0.5 * (min[i] + max[i]));
    let size = |min: [f64; 3], max: [f64; 3]| std::array::from_fn::<f64, 3, _>(|i| max[i] - min[i]);
    let vector = |[x, y, z]: [f64; 3]| Some(Vector3 { x, y, z });
    let entity = |id: &str| SceneEntity {
        timestamp: Some(timestamp(t_ns)),
        frame_id: WORLD_FRAME_ID.into(),
        id: id.into(),
        ..Default::default()
    };

    let mut search_box = entity("search_box");
    search_box.cubes.push(CubePrimitive {
        pose: at(center(scene.box_min_m, scene.box_max_m)),
        size: vector(size(scene.box_min_m, scene.box_max_m)),
        color: Some(Color {
            r: 0.6,
            g: 0.6,
            b: 0.6,
            a: 0.15,
        }),
    });

    let mut map = entity("composition_map");
    map.cubes = scene
        .map
        .iter()
        .map(|cell| {
            let value = if cell.value.is_finite() {
                cell.value.clamp(0.0, 1.0)
            } else {
                0.0
            };
            CubePrimitive {
                pose: at(cell.center_m),
                size: vector(cell.size_m),
                color: Some(Color {
                    r: 1.0 - value,
                    g: value,
                    b: 0.1,
                    a: 0.05 + 0.5 * value,
                }),
            }
        })
        .collect();

    let mut observations = entity("observations");
    observations.spheres = scene
        .observations
        .iter()
        .map(|observation| {
            // Lower D^c is better: a good observation is a big sphere.
            let diameter_m = 0.05 + 0.15 / (1.0 + observation.dc.max(0.0));
            SpherePrimitive {
                pose: at(observation.position_m),
                size: vector([diameter_m; 3]),
                color: Some(Color {
                    r: 1.0,
                    g: 1.0,
                    b: 1.0,
                    a: 0.9,
                }),
            }
        })
        .collect();

    let mut entities = vec![search_box, map, observations];
    if let Some(target_m) = scene.target_m {
        let mut target = entity("target");
        target.spheres.push(SpherePrimitive {
            pose: at(target_m),
            size: vector([0.12; 3]),
            color: Some(Color {
                r: 0.1,
                g: 0.4,
                b: 1.0,
                a: 1.0,
            }),
        });
        entities.push(target);
    }
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_of_an_axis_aligned_gaussian_hits_its_sigmas() {
        let gaussian = Gaussian2 {
            mean_px: [100.0, 50.0],
            cov_px2: [16.0, 0.0, 4.0],
            weight: 1.0,
        };
        let points = ellipse_points(&gaussian, 4);
        // t = 0 and t = π/2: the major (x, σ=4) and minor (y, σ=2) semi-axes.
        assert!((points[0].x - 104.0).abs() < 1e-9 && (points[0].y - 50.0).abs() < 1e-9);
        assert!((points[1].x - 100.0).abs() < 1e-9 && (points[1].y - 52.0).abs() < 1e-9);
    }

    #[test]
    fn rotated_ellipse_points_lie_on_the_mahalanobis_unit_circle() {
        let gaussian = Gaussian2 {
            mean_px: [10.0, -3.0],
            cov_px2: [9.0, 2.5, 4.0],
            weight: 1.0,
        };
        let [a, b, c] = gaussian.cov_px2;
        let det = a * c - b * b;
        for p in ellipse_points(&gaussian, 17) {
            let (dx, dy) = (p.x - 10.0, p.y + 3.0);
            // (d^T Σ^-1 d) with Σ^-1 = [[c, -b], [-b, a]] / det.
            let mahalanobis2 = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det;
            assert!((mahalanobis2 - 1.0).abs() < 1e-9, "{mahalanobis2}");
        }
    }

    #[test]
    fn timestamps_split_seconds_and_nanoseconds() {
        let t = timestamp(3_000_000_007);
        assert_eq!((t.sec(), t.nsec()), (3, 7));
        assert_eq!(timestamp(u64::MAX).sec(), u32::MAX);
    }

    #[test]
    fn jpeg_decodes_to_the_frame_size() {
        let (w, h) = (16_u32, 8_u32);
        let bgr = vec![200_u8; (w * h * 3) as usize];
        let jpeg = encode_jpeg(w, h, &bgr, 80).expect("encode");
        assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
        let decoded =
            image::load_from_memory_with_format(&jpeg, image::ImageFormat::Jpeg).expect("decode");
        assert_eq!((decoded.width(), decoded.height()), (w, h));
    }
}
