//! Where the people stand, as the drone itself can know it: from its
//! detections and its pose estimate, never from the scene.
//!
//! Contract: [`foot_estimate`] back-projects a person box's bottom centre (the
//! feet) through the camera pose onto the floor (z = 0) and sizes the person
//! from the box width at that depth; the box bottom is the near rim of the
//! person's base, so the axis lies one radius further along the horizontal
//! ray. Boxes touching the image's bottom or side edges are skipped (their
//! feet or width are cut off), as are feet at or above the horizon or beyond
//! [`MAX_RANGE_M`], views from below [`MIN_CAMERA_HEIGHT_M`] (take-off) and
//! radii outside [`RADIUS_RANGE_M`]. [`SubjectTracker`] merges the estimates of successive
//! frames into tracks (nearest track within [`GATE_M`], running mean over at
//! most [`MEAN_WINDOW`] frames) and reports a track as a keep-out subject once
//! [`CONFIRM_HITS`] frames have seen it, so a one-frame false positive never
//! becomes an obstacle. At most [`MAX_TRACKS`] tracks are kept. Pure and
//! deterministic.

use skyframe_control::Subject;
use skyframe_msgs::{DetectionBox, Detections};

use crate::camera::{CameraPose, Intrinsics};

/// Feet further than this from the camera are not trusted, m.
pub const MAX_RANGE_M: f64 = 15.0;
/// An estimate this close to a track (floor distance) belongs to it, m.
pub const GATE_M: f64 = 0.6;
/// Frames a track needs before it is a keep-out subject.
pub const CONFIRM_HITS: u32 = 5;
/// A track's position is the mean of at most this many recent estimates.
pub const MEAN_WINDOW: u32 = 30;
/// At most this many tracks are kept.
pub const MAX_TRACKS: usize = 32;
/// Below this camera height the feet sit too close to the horizon to place, m
/// (during take-off a pixel of box jitter moves them by metres).
pub const MIN_CAMERA_HEIGHT_M: f64 = 0.5;
/// Radii outside this range are not a person, m.
pub const RADIUS_RANGE_M: (f64, f64) = (0.05, 1.5);
/// Boxes within this many pixels of the image border are cut off.
const EDGE_PX: f64 = 1.5;

/// The floor position of a person's axis (x, y) and the person's radius, m,
/// from one box seen from `camera`.
pub fn foot_estimate(
    intrinsics: &Intrinsics,
    camera: &CameraPose,
    detection: &DetectionBox,
) -> Option<([f64; 2], f64)> {
    let [u0, v0, u1, v1] = [
        detection.u0_px,
        detection.v0_px,
        detection.u1_px,
        detection.v1_px,
    ]
    .map(f64::from);
    if ![u0, v0, u1, v1].iter().all(|v| v.is_finite()) || u1 <= u0 || v1 <= v0 {
        return None;
    }
    let width_px = f64::from(intrinsics.width_px);
    let height_px = f64::from(intrinsics.height_px);
    if v1 >= height_px - EDGE_PX || u0 <= EDGE_PX || u1 >= width_px - EDGE_PX {
        return None;
    }
    // A camera ray with unit depth: world point = camera + depth · direction.
    let ray = intrinsics.ray_camera(0.5 * (u0 + u1), v1);
    let direction = camera.world_from_camera_dir(ray);
    let height_m = camera.position_world_m[2];
    if direction[2] >= -1e-6 || !(height_m.is_finite() && height_m >= MIN_CAMERA_HEIGHT_M) {
        return None;
    }
    let depth_m = height_m / -direction[2];
    let near = [
        camera.position_world_m[0] + depth_m * direction[0],
        camera.position_world_m[1] + depth_m * direction[1],
    ];
    let dx = near[0] - camera.position_world_m[0];
    let dy = near[1] - camera.position_world_m[1];
    let range_m = dx.hypot(dy);
    if !(range_m.is_finite() && range_m > 1e-6 && range_m <= MAX_RANGE_M) {
        return None;
    }
    let radius_m = 0.5 * (u1 - u0) * depth_m / intrinsics.fx_px;
    if !(RADIUS_RANGE_M.0..=RADIUS_RANGE_M.1).contains(&radius_m) {
        return None;
    }
    Some((
        [
            near[0] + radius_m * dx / range_m,
            near[1] + radius_m * dy / range_m,
        ],
        radius_m,
    ))
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    floor_m: [f64; 2],
    radius_m: f64,
    hits: u32,
}

/// Tracks of the people seen so far (see the module contract).
#[derive(Debug, Clone)]
pub struct SubjectTracker {
    intrinsics: Intrinsics,
    tracks: Vec<Track>,
}

impl SubjectTracker {
    pub fn new(intrinsics: Intrinsics) -> Self {
        Self {
            intrinsics,
            tracks: Vec::new(),
        }
    }

    /// Folds one frame's detections, seen from `camera`, into the tracks.
    pub fn update(&mut self, camera: &CameraPose, detections: &Detections) {
        for detection in detections.boxes() {
            let Some((floor_m, radius_m)) = foot_estimate(&self.intrinsics, camera, detection)
            else {
                continue;
            };
            let nearest = self
                .tracks
                .iter()
                .enumerate()
                .map(|(i, t)| {
                    let d = (t.floor_m[0] - floor_m[0]).hypot(t.floor_m[1] - floor_m[1]);
                    (d, i)
                })
                .filter(|(d, _)| *d <= GATE_M)
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .map(|(_, i)| i);
            let full = self.tracks.len() >= MAX_TRACKS;
            match nearest.and_then(|i| self.tracks.get_mut(i)) {
                Some(track) => {
                    track.hits = track.hits.saturating_add(1);
                    let k = 1.0 / f64::from(track.hits.min(MEAN_WINDOW));
                    for (mean, new) in track.floor_m.iter_mut().zip(floor_m) {
                        *mean += k * (new - *mean);
                    }
                    track.radius_m += k * (radius_m - track.radius_m);
                }
                None if !full => self.tracks.push(Track {
                    floor_m,
                    radius_m,
                    hits: 1,
                }),
                None => {}
            }
        }
    }

    /// The confirmed tracks as the controller's keep-out subjects.
    pub fn subjects(&self) -> Vec<Subject> {
        self.tracks
            .iter()
            .filter(|t| t.hits >= CONFIRM_HITS)
            .map(|t| Subject {
                floor_position_m: t.floor_m,
                radius_m: t.radius_m,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(x: f64, y: f64, z: f64, yaw_rad: f64) -> CameraPose {
        CameraPose {
            position_world_m: [x, y, z],
            yaw_rad,
            tilt_rad: 0.0,
        }
    }

    #[test]
    fn cut_off_boxes_and_one_frame_ghosts_are_not_subjects() {
        let k = Intrinsics::BEBOP2;
        let cam = camera(0.0, 0.0, 1.2, std::f64::consts::FRAC_PI_2);
        let cut = DetectionBox {
            u0_px: 300.0,
            v0_px: 100.0,
            u1_px: 360.0,
            v1_px: 480.0,
            confidence: 1.0,
            track_id: 0,
        };
        assert_eq!(foot_estimate(&k, &cam, &cut), None);
        let above_horizon = DetectionBox {
            v1_px: 200.0,
            ..cut
        };
        assert_eq!(foot_estimate(&k, &cam, &above_horizon), None);
        let ghost = DetectionBox {
            v1_px: 400.0,
            ..cut
        };
        let mut tracker = SubjectTracker::new(k);
        let mut frame = Detections::default();
        frame.boxes[0] = ghost;
        frame.count = 1;
        for _ in 0..CONFIRM_HITS - 1 {
            tracker.update(&cam, &frame);
        }
        assert!(tracker.subjects().is_empty());
        tracker.update(&cam, &frame);
        assert_eq!(tracker.subjects().len(), 1);
    }
}
