//! The pose tracker the daemon's slam-lite node runs: one call per camera
//! frame gives the body's world pose at camera rate, its covariance and a
//! tracking state.
//!
//! ```text
//! let mut tracker = PoseTracker::new(PoseTrackerConfig::default(), camera, MarkerConfig::default())?;
//! tracker.push_telemetry(&telemetry_msg)?;      // whenever a TelemetryMsg arrives (~5 Hz)
//! let pose = tracker.track(frame_t_ns, &bgr)?;  // every frame, 8-bit BGR (or gray), camera size
//! publish(pose.to_msg());                        // skyframe_msgs::Pose
//! ```
//!
//! Contract: pure and deterministic. Time is the caller's `t_ns` (the
//! frame's capture time, the telemetry sample's `t_ns`, on the loop clock);
//! the tracker reads no clock and holds no RNG, so the same calls give
//! bit-identical poses. Telemetry is queued and applied, in time order, by
//! the first `track` whose frame time is at or after the sample; telemetry
//! older than the filter's time is applied at the filter's time. At most
//! [`MAX_QUEUED_TELEMETRY`] samples wait; older ones are dropped first.
//! The camera's tilt is the mount's (`CameraModel::tilt_down_deg`) less the
//! gimbal tilt the telemetry reports at the frame's capture time; a frame
//! within [`CAMERA_TILT_TIMING_MS`] of a reported change gives no
//! measurement (its tilt is not known), only the dead-reckoned pose.
//!
//! Each frame: the markers of the marker map are searched (while the
//! previous frame's VO pose was good, only every
//! `marker_search_interval_frames`-th frame); each fix seen, checked
//! (reprojection, distance, view angle, tilt and yaw against the
//! telemetry, then the filter's gate), enters the fusion filter
//! ([`crate::fusion`]) as a pose or, a far marker whose rotation is its weak
//! part or one in damaged macroblocks, as a landmark, with noise from its
//! geometry (and, damaged, from the concealment). Visual odometry (ORB
//! outside the damaged macroblocks, [`crate::vo`]) tracks its map,
//! re-anchored whenever a fix was used, and its pose enters the filter when
//! no fix did, after the queued telemetry. A VO pose whose innovation
//! against the filter is beyond `vision_gate_chi2` is rejected (after
//! `vo_max_rejections` in a row VO rebuilds its map from the filter's
//! pose); one whose horizontal path disagrees with the telemetry's dead
//! reckoning ([`crate::fusion::DeadReckoning`]) since its map began or over
//! its last seconds drops the map and puts the position back on the dead
//! reckoning from the map's start. An accepted one counts its drift,
//! `vo_drift_fraction` of the path since the marker anchored it, the sigma
//! of what its map stands on (the filter's after that marker fix, or the
//! pose a new map was built on) and the most its path has exceeded the
//! dead reckoning's error by, in its noise and as a floor under the
//! filter's position sigma. Between fixes the filter dead-reckons on the
//! telemetry velocity and its covariance grows; [`PoseTracker::predict_pose`]
//! gives that pose when no frame comes. State, the worse of two rules:
//! `Tracking` while the position sigma is at most `tracking_sigma_m` and a
//! marker fix or an accepted good VO pose (≥ `vo.good_inliers` PnP inliers)
//! is at most `degraded_after_ms` old; `Degraded` beyond either, or while VO
//! is weak; `Lost` before the first fix, when the sigma exceeds
//! `lost_sigma_m`, or when nothing good came for `lost_after_ms` (the pose
//! must then not be flown on). A pose's time is its frame's capture time, or
//! the filter's time if a prediction already went past it.

use std::collections::VecDeque;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat};
use opencv::imgproc;
use opencv::prelude::*;
use serde::Deserialize;
use skyframe_msgs::link::Telemetry;
use skyframe_msgs::{DamagedMacroblocks, Pose, TelemetryMsg, TrackingState};

use crate::error::OpenCvContext;
use crate::fusion::{
    DeadReckoning, FusionFilter, FusionNoise, MarkerLandmark, TelemetrySample, VisionMeasurement,
    VisionUpdate,
};
use crate::vo::{VisualOdometry, VoConfig, VoQuality};
use crate::{CameraModel, MarkerConfig, MarkerLocator, SlamError};

/// Telemetry samples waiting for a frame; the oldest go first beyond this.
pub const MAX_QUEUED_TELEMETRY: usize = 64;

const NS_PER_MS: u64 = 1_000_000;

mod config;
mod motion;
pub use config::PoseTrackerConfig;
use motion::{MotionCheck, MotionFrom};

/// What the pose of one frame rests on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSource {
    /// The marker was in view.
    Marker,
    /// Visual odometry gave the pose (marker out of view).
    VisualOdometry,
    /// Neither: the filter's prediction from telemetry (dead reckoning).
    Prediction,
}

/// The tracker's answer for one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedPose {
    /// The frame's capture time.
    pub t_ns: u64,
    /// Body (x forward, y left, z up) into world (marker origin, z up), metres.
    pub world_from_body: Isometry3<f64>,
    /// x, y, z in m², roll, pitch, yaw in rad².
    pub covariance_diag: [f64; 6],
    pub state: TrackingState,
    pub source: PoseSource,
    /// PnP inliers of this frame's VO pose (0 when VO gave none).
    pub vo_inliers: u32,
    /// VO gave a pose that disagreed with the filter and was not used.
    pub vo_rejected: bool,
    /// The marker was found but its fix disagreed with the filter or the
    /// telemetry attitude and was not used.
    pub marker_rejected: bool,
}

impl TrackedPose {
    pub fn translation_m(&self) -> [f64; 3] {
        let t = self.world_from_body.translation.vector;
        [t.x, t.y, t.z]
    }

    pub fn rotation_xyzw(&self) -> [f64; 4] {
        let q = self.world_from_body.rotation.quaternion();
        [q.i, q.j, q.k, q.w]
    }

    /// The `skyframe_msgs::Pose` the node publishes.
    pub fn to_msg(&self) -> Pose {
        Pose {
            t_ns: self.t_ns,
            world_from_body_translation_m: self.translation_m(),
            world_from_body_rotation_xyzw: self.rotation_xyzw(),
            covariance_diag: self.covariance_diag,
            tracking_state: self.state as u8,
            _reserved: [0; 7],
        }
    }
}

/// The pitch a landmark's level frame can be off by because the telemetry
/// attitude is sampled at 5 Hz and held (a Bebop braking or accelerating
/// pitches up to its max tilt within that time), rad: 0.1 rad ≈ 6°. Only
/// for a camera fixed to the airframe: a stabilised picture is level.
const LANDMARK_PITCH_LAG_SIGMA_RAD: f64 = 0.1;

/// A damaged marker fix's range is known no better than this fraction of it:
/// concealment mixes two pictures' blocks into its outline (one was 0.7 m off).
const DAMAGED_RANGE_FRACTION: f64 = 0.2;

/// How a marker fix entered the filter.
#[derive(Debug, Clone, Copy, PartialEq)]
enum MarkerUse {
    /// As a landmark: the bearing and range of its centre.
    Landmark,
    /// As a full pose (no telemetry yet, or the heading still unknown).
    Pose,
    /// Not at all: its NIS was above the gate.
    Refused,
    /// Not at all: its rotation disagreed with the telemetry's.
    Inconsistent,
    /// Not at all: it touches damaged macroblocks and cannot enter as a
    /// landmark (no position, heading or telemetry attitude yet).
    Damaged,
}

/// What became of the frames, the marker detections and VO's motion
/// checks since the tracker was made, for the post-flight log: every marker
/// detection lands in exactly one of its counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TrackerCounts {
    /// Frames given to `track`, those searched for markers, and those not
    /// used because the camera tilted about when they were taken.
    pub frames: u64,
    pub searched_frames: u64,
    pub frames_tilting: u64,
    /// Detections too oblique, too far or too badly reprojected to use.
    pub ignored_geometry: u64,
    /// Detections touching macroblocks that lost video packets damaged.
    pub ignored_damaged: u64,
    /// Detections whose attitude disagreed with the telemetry's.
    pub rejected_attitude: u64,
    /// Detections gated out by the filter (NIS above the gate).
    pub rejected_gate: u64,
    /// Detections fused as a full pose, and as a landmark.
    pub used_pose: u64,
    pub used_landmark: u64,
    /// Of the landmarks, those touching damaged macroblocks (with
    /// `marker_damaged_corner_sigma_px` of corner noise).
    pub used_damaged: u64,
    /// VO poses whose motion disagreed with the telemetry's dead reckoning.
    pub vo_rejected_motion: u64,
}

/// Marker + visual odometry + telemetry fusion for one camera.
pub struct PoseTracker {
    config: PoseTrackerConfig,
    camera: CameraModel,
    locator: MarkerLocator,
    vo: VisualOdometry,
    filter: FusionFilter,
    queued_telemetry: VecDeque<TelemetrySample>,
    last_good_fix_ns: Option<u64>,
    /// Frames since the last marker search, and whether the last frame's
    /// VO pose was good (only then may a search be skipped).
    frames_since_marker_search: u32,
    last_vo_good: bool,
    /// Path VO has flown since the marker last anchored it, m, and its
    /// previous body position (None right after an anchoring or a reset).
    vo_path_m: f64,
    last_vo_position_m: Option<Vector3<f64>>,
    /// The position sigma of what VO's map stands on, m: the filter's right
    /// after the marker anchored it, or the filter's pose a new map was
    /// built from. Every pose of that map carries it: its error is the
    /// anchor's, not new information.
    vo_anchor_sigma_m: f64,
    vo_rejections_in_row: u32,
    /// Where VO's motion is checked from (see [`PoseTracker::vo_motion_check`]):
    /// its map's start (or the marker's last anchoring) first, then points
    /// of its last [`VO_MOTION_WINDOW_NS`], one per [`VO_MOTION_SAMPLE_NS`].
    vo_motion_from: VecDeque<MotionFrom>,
    /// The most VO's path has exceeded the dead reckoning's error by since
    /// those points began, m: a floor under the sigma while this map holds
    /// the pose (one of the two is that far off, and later poses of the
    /// same map do not make it less so).
    vo_motion_excess_m: f64,
    counts: TrackerCounts,
    /// The camera model's tilt: the mount's, with the gimbal at 0.
    mount_tilt_down_deg: f64,
    /// The reported gimbal tilt's changes, (t_ns, degrees + up), in time
    /// order, at most [`MAX_CAMERA_TILT_CHANGES`]; 0 before the first.
    camera_tilt_changes: VecDeque<(u64, f64)>,
}

/// Reported camera-tilt changes kept (a few seconds of servo steps).
const MAX_CAMERA_TILT_CHANGES: usize = 64;

/// How far a reported camera-tilt change may be from when the picture
/// really tilted: the report's own latency, and 25 ms more for each lost
/// repeat of the command or of its report.
pub const CAMERA_TILT_TIMING_MS: u64 = 100;

/// Tilt changes below this leave a frame usable, degrees.
const CAMERA_TILT_TOLERANCE_DEG: f64 = 0.2;

impl PoseTracker {
    /// A tracker anchored on one marker.
    pub fn new(
        config: PoseTrackerConfig,
        camera: CameraModel,
        marker: MarkerConfig,
    ) -> Result<Self, SlamError> {
        Self::with_markers(config, camera, vec![marker])
    }

    /// A tracker anchored on a marker map (see [`MarkerLocator::with_markers`]).
    pub fn with_markers(
        config: PoseTrackerConfig,
        camera: CameraModel,
        markers: Vec<MarkerConfig>,
    ) -> Result<Self, SlamError> {
        config.validate()?;
        let locator = MarkerLocator::with_markers(markers, camera)?;
        let vo = VisualOdometry::new(config.vo, camera)?;
        let filter = FusionFilter::new(FusionNoise {
            accel_noise_m_s2: config.accel_noise_m_s2,
            drag_per_s: config.drag_per_s,
            yaw_offset_noise_rad_s: config.yaw_offset_noise_rad_s,
            telemetry_velocity_sigma_m_s: config.telemetry_velocity_sigma_m_s,
            telemetry_velocity_bias_m_s: config.telemetry_velocity_bias_m_s,
            telemetry_altitude_sigma_m: config.telemetry_altitude_sigma_m,
            telemetry_attitude_sigma_rad: config.telemetry_attitude_sigma_rad,
            telemetry_yaw_rate_sigma_rad_s: config.telemetry_yaw_rate_sigma_rad_s,
        });
        Ok(PoseTracker {
            config,
            camera,
            locator,
            vo,
            filter,
            queued_telemetry: VecDeque::new(),
            last_good_fix_ns: None,
            frames_since_marker_search: 0,
            last_vo_good: false,
            vo_path_m: 0.0,
            vo_anchor_sigma_m: 0.0,
            last_vo_position_m: None,
            vo_rejections_in_row: 0,
            vo_motion_from: VecDeque::new(),
            vo_motion_excess_m: 0.0,
            counts: TrackerCounts::default(),
            mount_tilt_down_deg: camera.tilt_down_deg,
            camera_tilt_changes: VecDeque::new(),
        })
    }

    pub fn config(&self) -> &PoseTrackerConfig {
        &self.config
    }

    /// Queues a telemetry sample from the bus. Non-finite numbers are
    /// rejected with the field's name and the sample is not used.
    pub fn push_telemetry(&mut self, telemetry: &TelemetryMsg) -> Result<(), SlamError> {
        let fields = [
            ("roll_rad", telemetry.roll_rad),
            ("pitch_rad", telemetry.pitch_rad),
            ("yaw_rad", telemetry.yaw_rad),
            ("velocity_world_m_s[0]", telemetry.velocity_world_m_s[0]),
            ("velocity_world_m_s[1]", telemetry.velocity_world_m_s[1]),
            ("velocity_world_m_s[2]", telemetry.velocity_world_m_s[2]),
            ("altitude_m", telemetry.altitude_m),
            ("camera_tilt_deg", telemetry.camera_tilt_deg),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(SlamError::InvalidTelemetry {
                    field,
                    value: f64::from(value),
                });
            }
        }
        let [vx, vy, vz] = telemetry.velocity_world_m_s.map(f64::from);
        let sample = TelemetrySample {
            t_ns: telemetry.t_ns,
            // A field's time is at most the sample's (the link's promise;
            // a sender that breaks it must not move a field ahead).
            attitude_t_ns: telemetry.attitude_t_ns.min(telemetry.t_ns),
            velocity_t_ns: telemetry.velocity_t_ns.min(telemetry.t_ns),
            altitude_t_ns: telemetry.altitude_t_ns.min(telemetry.t_ns),
            roll_rad: f64::from(telemetry.roll_rad),
            pitch_rad: f64::from(telemetry.pitch_rad),
            yaw_rad: f64::from(telemetry.yaw_rad),
            velocity_m_s: Vector3::new(vx, vy, vz),
            altitude_m: f64::from(telemetry.altitude_m),
        };
        let tilt_deg = f64::from(telemetry.camera_tilt_deg);
        if (tilt_deg - self.camera_tilt_at(telemetry.t_ns)).abs() > f64::EPSILON {
            let at = self
                .camera_tilt_changes
                .partition_point(|&(t_ns, _)| t_ns <= telemetry.t_ns);
            self.camera_tilt_changes
                .insert(at, (telemetry.t_ns, tilt_deg));
            if self.camera_tilt_changes.len() > MAX_CAMERA_TILT_CHANGES {
                self.camera_tilt_changes.pop_front();
            }
        }
        // Keep the queue in time order; equal stamps keep arrival order.
        let at = self
            .queued_telemetry
            .partition_point(|queued| queued.t_ns <= sample.t_ns);
        self.queued_telemetry.insert(at, sample);
        if self.queued_telemetry.len() > MAX_QUEUED_TELEMETRY {
            self.queued_telemetry.pop_front();
        }
        Ok(())
    }

    /// The camera tilt reported at or before `t_ns`, degrees + up.
    fn camera_tilt_at(&self, t_ns: u64) -> f64 {
        let at = self
            .camera_tilt_changes
            .partition_point(|&(t, _)| t <= t_ns);
        at.checked_sub(1)
            .and_then(|i| self.camera_tilt_changes.get(i))
            .map_or(0.0, |&(_, tilt_deg)| tilt_deg)
    }

    /// Whether the camera may have tilted by more than the tolerance within
    /// [`CAMERA_TILT_TIMING_MS`] of `t_ns`: the picture's tilt is then not
    /// known.
    fn camera_tilting_near(&self, t_ns: u64) -> bool {
        let window_ns = CAMERA_TILT_TIMING_MS * 1_000_000;
        let mut before_deg = 0.0;
        self.camera_tilt_changes.iter().any(|&(t, tilt_deg)| {
            let moved = (tilt_deg - before_deg).abs() > CAMERA_TILT_TOLERANCE_DEG;
            before_deg = tilt_deg;
            moved && t.abs_diff(t_ns) <= window_ns
        })
    }

    /// What became of the frames, marker detections and VO motion checks so far.
    pub fn counts(&self) -> TrackerCounts {
        self.counts
    }

    /// [`Self::push_telemetry`] for the link's value type.
    pub fn push_link_telemetry(&mut self, telemetry: &Telemetry) -> Result<(), SlamError> {
        self.push_telemetry(&TelemetryMsg::from(*telemetry))
    }

    /// The pose for the frame captured at `t_ns` (8-bit BGR or gray, the
    /// camera's size). Errors: wrong image size or type, an OpenCV failure.
    pub fn track(&mut self, t_ns: u64, image: &Mat) -> Result<TrackedPose, SlamError> {
        self.track_damaged(t_ns, image, &DamagedMacroblocks::default())
    }

    /// [`Self::track`] on a picture of which lost video packets damaged the
    /// macroblocks in `damaged_mbs` (`CameraFrameHeader::damaged_mbs`). A
    /// marker whose corners' bounding box, with a macroblock of margin,
    /// touches a damaged macroblock enters only as a landmark (or not at all
    /// when `marker_damaged_corner_sigma_px` is 0): concealment copies an older
    /// picture's blocks into it, and such a fix was seen 0.7 m off in range. Its
    /// corners come from edge fits along the whole outline, so the whole box counts.
    pub fn track_damaged(
        &mut self,
        t_ns: u64,
        image: &Mat,
        damaged_mbs: &DamagedMacroblocks,
    ) -> Result<TrackedPose, SlamError> {
        let gray = to_gray(image)?;
        self.counts.frames += 1;
        // The camera may be tilted (a servo, an operator): fixes and VO
        // poses need the tilt the picture was taken with. Near a change that is not known,
        // and the frame gives no measurement.
        if self.camera_tilting_near(t_ns) {
            self.counts.frames_tilting += 1;
            return Ok(self.predict_pose(t_ns));
        }
        let tilt_down_deg = self.mount_tilt_down_deg - self.camera_tilt_at(t_ns);
        self.camera.tilt_down_deg = tilt_down_deg;
        self.locator.set_camera_tilt_down_deg(tilt_down_deg);
        // OpenCV already spreads ORB and the marker search over both cores
        // (parallel_for_); running the two side by side measured no faster
        // (docs/slam-lite.md, bench).
        self.frames_since_marker_search = self.frames_since_marker_search.saturating_add(1);
        let search = !self.last_vo_good
            || self.frames_since_marker_search >= self.config.marker_search_interval_frames;
        let fixes = if search {
            self.usable_fixes(&gray, damaged_mbs)?
        } else {
            Vec::new()
        };
        self.apply_telemetry_until(t_ns);
        let found_marker = !fixes.is_empty();
        let body_from_camera = self.camera.body_from_camera();
        // Each marker seen is checked and fused in turn; VO's map is anchored
        // where the fixes put the camera.
        let marker_anchor = self.fuse_marker_fixes(t_ns, &fixes);
        let marker_rejected = found_marker && marker_anchor.is_none();
        // Otherwise VO is seeded from the filter while it still knows where
        // it is (a dead-reckoned keyframe), never from a lost pose.
        let prior_world_from_camera = (self.filter.has_position()
            && self.state_at(t_ns) != TrackingState::Lost)
            .then(|| self.filter_world_from_camera());
        let vo_was_tracking = self.vo.is_tracking();
        let vo =
            self.vo
                .process_damaged(&gray, damaged_mbs, marker_anchor, prior_world_from_camera)?;
        self.last_vo_good = vo.quality == VoQuality::Good;
        let (source, weak, vo_rejected) = if marker_anchor.is_some() {
            self.reanchor_vo(t_ns, &vo, &body_from_camera);
            (PoseSource::Marker, false, false)
        } else if let Some(world_from_camera) = vo.world_from_camera {
            self.fuse_vo(
                t_ns,
                &vo,
                world_from_camera,
                vo_was_tracking,
                &body_from_camera,
            )
        } else {
            (PoseSource::Prediction, false, false)
        };
        let mut state = self.state_at(t_ns);
        if weak && state == TrackingState::Tracking {
            state = TrackingState::Degraded;
        }
        let attitude_var = match source {
            PoseSource::Marker => self.config.marker_yaw_sigma_rad.powi(2),
            _ => self.config.vo_yaw_sigma_rad.powi(2),
        };
        Ok(TrackedPose {
            t_ns: self.filter.t_ns().map_or(t_ns, |f| f.max(t_ns)),
            world_from_body: self.filter_world_from_body(),
            covariance_diag: self.filter.covariance_diag(attitude_var),
            state,
            source,
            vo_inliers: vo.inliers,
            vo_rejected,
            marker_rejected,
        })
    }

    /// The marker fixes of `gray` this frame may use, each with whether it touches damaged
    /// macroblocks: usable geometry, the best-measured first. A damaged one is kept only
    /// while `marker_damaged_corner_sigma_px` is set (it may then enter as a landmark).
    fn usable_fixes(
        &mut self,
        gray: &Mat,
        damaged_mbs: &DamagedMacroblocks,
    ) -> Result<Vec<(crate::MarkerFix, bool)>, SlamError> {
        self.frames_since_marker_search = 0;
        self.counts.searched_frames += 1;
        let found = self.locator.locate_all(gray)?;
        let min_view_cos = self.config.marker_max_view_angle_deg.to_radians().cos();
        let damaged_usable = self.config.marker_damaged_corner_sigma_px > 0.0;
        let counts = &mut self.counts;
        let mut fixes: Vec<(crate::MarkerFix, bool)> = found
            .into_iter()
            .filter_map(|fix| {
                let usable_geometry = fix.reprojection_rms_px
                    <= self.config.marker_max_reprojection_px
                    && fix.camera_from_marker.translation.vector.norm()
                        <= self.config.marker_max_distance_m
                    && view_cos(&fix) >= min_view_cos;
                if !usable_geometry {
                    counts.ignored_geometry += 1;
                    return None;
                }
                let damaged = touches_damage(&fix, damaged_mbs);
                if damaged && !damaged_usable {
                    counts.ignored_damaged += 1;
                    return None;
                }
                Some((fix, damaged))
            })
            .collect();
        // The best-measured fix first (an intact one before a damaged one): it anchors,
        // and the gate then holds the others to it.
        fixes.sort_by(|(a, a_damaged), (b, b_damaged)| {
            a_damaged.cmp(b_damaged).then(
                self.marker_rotation_sigma_rad(a)
                    .total_cmp(&self.marker_rotation_sigma_rad(b)),
            )
        });
        Ok(fixes)
    }

    /// Checks and fuses each fix in turn; the pose VO's map is anchored to: the first fix's
    /// own pose that entered the filter as a pose, else the fused pose if one entered as a
    /// landmark (a far marker's rotation, and so its pose, can be decimetres off).
    fn fuse_marker_fixes(
        &mut self,
        t_ns: u64,
        fixes: &[(crate::MarkerFix, bool)],
    ) -> Option<Isometry3<f64>> {
        let mut pose_anchor = None;
        let mut landmark_used = false;
        for (fix, damaged) in fixes {
            match self.apply_marker_fix(t_ns, fix, *damaged) {
                MarkerUse::Inconsistent => self.counts.rejected_attitude += 1,
                MarkerUse::Refused => self.counts.rejected_gate += 1,
                MarkerUse::Damaged => self.counts.ignored_damaged += 1,
                MarkerUse::Pose => {
                    self.counts.used_pose += 1;
                    pose_anchor = pose_anchor.or(Some(fix.world_from_camera));
                }
                MarkerUse::Landmark => {
                    self.counts.used_landmark += 1;
                    self.counts.used_damaged += u64::from(*damaged);
                    landmark_used = true;
                }
            }
        }
        pose_anchor.or_else(|| landmark_used.then(|| self.filter_world_from_camera()))
    }

    /// A marker re-anchored VO's map this frame: its drift and motion check start again.
    fn reanchor_vo(
        &mut self,
        t_ns: u64,
        vo: &crate::vo::VoOutput,
        body_from_camera: &Isometry3<f64>,
    ) {
        self.last_good_fix_ns = Some(t_ns);
        // The marker re-anchored VO's map: its drift starts again.
        self.vo_path_m = 0.0;
        self.vo_anchor_sigma_m = self.filter.position_sigma_m();
        self.last_vo_position_m = vo
            .world_from_camera
            .map(|w| (w * body_from_camera.inverse()).translation.vector);
        self.restart_vo_motion();
        if let Some(position_m) = self.last_vo_position_m {
            self.vo_motion_from.push_back(MotionFrom {
                t_ns,
                position_m,
                filter_position_m: self.filter.position_m(),
                dead_reckoning: self.filter.dead_reckoning(),
            });
        }
        self.vo_rejections_in_row = 0;
    }

    /// Fuses VO's pose (no marker this frame): gated, checked against the telemetry's
    /// motion, its sigma grown with the path since the anchor. Returns the pose's source,
    /// whether the fix was weak, and whether VO was rejected.
    fn fuse_vo(
        &mut self,
        t_ns: u64,
        vo: &crate::vo::VoOutput,
        world_from_camera: Isometry3<f64>,
        vo_was_tracking: bool,
        body_from_camera: &Isometry3<f64>,
    ) -> (PoseSource, bool, bool) {
        let mut source = PoseSource::Prediction;
        let mut weak = false;
        let mut vo_rejected = false;
        let world_from_body = world_from_camera * body_from_camera.inverse();
        let position_m = world_from_body.translation.vector;
        let path_m = self.vo_path_m
            + self
                .last_vo_position_m
                .map_or(0.0, |last| (position_m - last).norm());
        let drift_m = self.config.vo_drift_fraction * path_m;
        // Weak VO still informs the filter, with less weight.
        let scale = if vo.quality == VoQuality::Good {
            1.0
        } else {
            4.0
        };
        self.filter.predict(t_ns);
        if !vo_was_tracking || self.vo_motion_from.is_empty() {
            // A new map: its motion is checked from here, and it stands
            // on the filter's pose, as uncertain as that is.
            self.vo_anchor_sigma_m = self.filter.position_sigma_m();
            self.restart_vo_motion();
            self.vo_motion_from.push_back(MotionFrom {
                t_ns,
                position_m,
                filter_position_m: self.filter.position_m(),
                dead_reckoning: self.filter.dead_reckoning(),
            });
        }
        // Without the anchor's sigma a map built from a dead-reckoned
        // pose 0.4 m off at sigma 0.25 m shrank the sigma to 0.15 m and
        // held the error: 7.6 sigmas on the emulator at 20 % loss.
        let anchor_m = self.vo_anchor_sigma_m;
        let position_sigma_m = (scale * self.config.vo_position_sigma_m + drift_m).hypot(anchor_m);
        let motion = self.vo_motion_check(&position_m);
        let update = if let MotionCheck::Disagrees {
            dead_reckoned_m,
            sigma_m,
        } = motion
        {
            // The map's poses since it began pulled the filter along
            // its wrong path: that pull goes too. From the map's start
            // the telemetry's path is the best left, at its own sigma.
            self.counts.vo_rejected_motion += 1;
            self.filter
                .reset_horizontal_position(dead_reckoned_m, sigma_m);
            self.vo.reset();
            self.last_vo_position_m = None;
            self.restart_vo_motion();
            self.vo_rejections_in_row = 0;
            VisionUpdate {
                nis: f64::INFINITY,
                applied: false,
            }
        } else if self.filter.has_telemetry() {
            // With telemetry the heading is the drone's: VO gives position only.
            self.filter.update_position_gated(
                t_ns,
                &position_m,
                position_sigma_m,
                self.config.vision_gate_chi2,
            )
        } else {
            self.filter.update_vision_gated(
                t_ns,
                &VisionMeasurement {
                    position_m,
                    rotation: world_from_body.rotation,
                    position_sigma_m,
                    yaw_sigma_rad: scale * self.config.vo_yaw_sigma_rad,
                },
                self.config.vision_gate_chi2,
            )
        };
        if update.applied {
            self.vo_path_m = path_m;
            self.last_vo_position_m = Some(position_m);
            self.vo_rejections_in_row = 0;
            if let MotionCheck::Agrees { excess_m } = motion {
                self.vo_motion_excess_m = self.vo_motion_excess_m.max(excess_m);
            }
            let excess_m = self.vo_motion_excess_m;
            self.filter.floor_position_variance(
                drift_m * drift_m + anchor_m * anchor_m + excess_m * excess_m,
            );
            self.record_vo_motion(t_ns, position_m);
            if vo.quality == VoQuality::Good {
                self.last_good_fix_ns = Some(t_ns);
            } else {
                weak = true;
            }
            source = PoseSource::VisualOdometry;
        } else if matches!(motion, MotionCheck::Disagrees { .. }) {
            vo_rejected = true;
        } else {
            vo_rejected = true;
            self.vo_rejections_in_row += 1;
            if self.vo_rejections_in_row >= self.config.vo_max_rejections {
                // The map disagrees with telemetry and the filter: a new
                // one is built from the filter's pose.
                self.vo.reset();
                self.last_vo_position_m = None;
                self.restart_vo_motion();
                self.vo_rejections_in_row = 0;
            }
        }
        (source, weak, vo_rejected)
    }

    /// A marker fix's rotation agrees with the telemetry's roll and pitch
    /// and, once the heading is known, its yaw (when there is telemetry).
    /// Asked of landmarks too, though they do not use the rotation: a
    /// rotation that far off means corners that far off, and the centre's
    /// range comes from the same corners. Without the check for landmarks
    /// (tried on the emulator, 6 clean photo missions) none took its photo
    /// and the pose was up to 11.6 sigmas off.
    fn marker_fix_is_consistent(&self, fix: &crate::MarkerFix) -> bool {
        if self.filter.has_telemetry() {
            let (fix_roll, fix_pitch, _) = fix.world_from_body.rotation.euler_angles();
            let (roll, pitch, _) = self.picture_rotation().euler_angles();
            let tolerance_rad = self.config.marker_max_tilt_error_deg.to_radians();
            if (fix_roll - roll).abs() > tolerance_rad || (fix_pitch - pitch).abs() > tolerance_rad
            {
                return false;
            }
            let yaw_tolerance_rad = self.config.marker_max_yaw_error_deg.to_radians();
            // Known: the offset δ, whatever the turned-on telemetry yaw's
            // error in a turn (at most a few degrees, within the tolerance).
            let yaw_sigma_rad = self.filter.yaw_offset_sigma_rad();
            if self.filter.has_position() && yaw_sigma_rad < yaw_tolerance_rad / 3.0 {
                let (_, _, fix_yaw) = fix.world_from_body.rotation.euler_angles();
                let (_, _, yaw) = self.filter.rotation().euler_angles();
                if crate::fusion::wrap_angle(fix_yaw - yaw).abs() > yaw_tolerance_rad {
                    return false;
                }
            }
        }
        true
    }

    /// The body-yaw error of a fix's rotation from its geometry (see
    /// [`Self::apply_marker_fix`]), rad; ∞ for a fix of an unknown marker.
    fn marker_rotation_sigma_rad(&self, fix: &crate::MarkerFix) -> f64 {
        let Some(marker) = self.locator.markers().get(fix.marker_index) else {
            return f64::INFINITY;
        };
        let side_m = marker.size_m;
        let range_m = fix.camera_from_marker.translation.vector.norm();
        let normal_world = marker.world_from_marker.rotation * Vector3::z();
        let cos_tilt = normal_world.z.abs().min(1.0);
        let sin_tilt = (1.0 - cos_tilt * cos_tilt).sqrt();
        let in_plane_rad =
            self.config.marker_corner_sigma_px * range_m / (self.camera.fx_px * side_m);
        in_plane_rad * (cos_tilt + sin_tilt * range_m / side_m)
    }

    /// Fuses a marker fix, as a landmark or as a pose; refused when its
    /// rotation disagrees with the telemetry
    /// ([`Self::marker_fix_is_consistent`]) or its NIS is above
    /// `marker_gate_chi2`.
    ///
    /// Noise from the geometry, with σ = `marker_corner_sigma_px` of corner
    /// noise, range d, side s and focal length f: the centre's range is
    /// known to d²σ/(f·s), its bearing to d·σ/f; the marker's rotation about
    /// its own normal to d·σ/(f·s), but about an axis in its face (nearly
    /// fronto-parallel, the planar pose's ambiguity) only to that times d/s.
    /// The body's yaw error mixes the two by the marker's tilt. As a pose,
    /// the fix's position is off by that rotation error times the range. As
    /// a landmark ([`crate::fusion::MarkerLandmark`]: once there is
    /// telemetry and the heading is known), it is off by the telemetry
    /// attitude's error times the range; the fix enters the way it is off
    /// less (a near floor marker as a pose, a far wall marker as a landmark).
    /// A `damaged` fix enters only as a landmark, with `marker_damaged_corner_sigma_px`
    /// and [`DAMAGED_RANGE_FRACTION`]: its outline mixes two pictures' blocks.
    fn apply_marker_fix(&mut self, t_ns: u64, fix: &crate::MarkerFix, damaged: bool) -> MarkerUse {
        if !self.marker_fix_is_consistent(fix) {
            return MarkerUse::Inconsistent;
        }
        let corner_sigma_px = if damaged {
            self.config.marker_damaged_corner_sigma_px
        } else {
            self.config.marker_corner_sigma_px
        };
        let focal_px = self.camera.fx_px;
        let Some(marker) = self.locator.markers().get(fix.marker_index) else {
            return MarkerUse::Refused;
        };
        let side_m = marker.size_m;
        let range_m = fix.camera_from_marker.translation.vector.norm();
        let geometric_yaw_sigma_rad = self.marker_rotation_sigma_rad(fix);
        let yaw_sigma_rad = self.config.marker_yaw_sigma_rad + geometric_yaw_sigma_rad;
        // Also while Lost: the grown covariance opens the gate by itself,
        // and a wild fix (a marker seen edge-on from the ground put a drone
        // 7 m away) must not be taken because the pose is uncertain.
        let gate_chi2 = self.config.marker_gate_chi2;
        // The landmark's model is linearised in the heading: it needs the
        // heading within the yaw check's tolerance.
        let heading_known =
            self.filter.yaw_offset_sigma_rad() < self.config.marker_max_yaw_error_deg.to_radians();
        // A stabilised picture is level whatever the airframe's attitude.
        let level_from_body = if self.camera.stabilised {
            self.filter.has_telemetry().then(UnitQuaternion::identity)
        } else {
            self.filter.level_from_body()
        };
        // The landmark's bearing error is the telemetry attitude's (and the
        // corners'), the pose's is its rotation's: use the better one.
        let bearing_sigma_rad =
            corner_sigma_px / focal_px + self.config.telemetry_attitude_sigma_rad;
        let landmark_is_better = damaged || geometric_yaw_sigma_rad > bearing_sigma_rad;
        let landmark_possible = self.filter.has_position() && heading_known;
        if damaged && !(landmark_possible && level_from_body.is_some()) {
            return MarkerUse::Damaged;
        }
        let (update, used_as) = match level_from_body {
            Some(level_from_body) if landmark_possible && landmark_is_better => {
                let body_from_camera = self.camera.body_from_camera();
                let marker_camera_m = fix.camera_from_marker.translation.vector;
                let marker_body_m = body_from_camera * nalgebra::Point3::from(marker_camera_m);
                let level_from_camera = level_from_body * body_from_camera.rotation;
                let base_m = self.config.marker_position_sigma_m;
                let mut range_sigma_m =
                    base_m + range_m * range_m * corner_sigma_px / (focal_px * side_m);
                if damaged {
                    range_sigma_m = range_sigma_m.max(DAMAGED_RANGE_FRACTION * range_m);
                }
                let bearing_sigma_m = base_m + range_m * bearing_sigma_rad;
                let camera_covariance = nalgebra::Matrix3::from_diagonal(&Vector3::new(
                    bearing_sigma_m.powi(2),
                    bearing_sigma_m.powi(2),
                    range_sigma_m.powi(2),
                ));
                let rotation = level_from_camera.to_rotation_matrix();
                let mut offset_covariance_m2 =
                    rotation.matrix() * camera_covariance * rotation.matrix().transpose();
                // The level frame is the newest telemetry's pitch, up to a
                // 5 Hz sample old: a braking drone pitches several degrees
                // in that time, and each degree moves a marker 7 m away by
                // 12 cm in height (on the emulator the pose's height jumped
                // 0.4 m). Telemetry's altitude measures height better.
                if !self.camera.stabilised {
                    offset_covariance_m2[(2, 2)] +=
                        (range_m * LANDMARK_PITCH_LAG_SIGMA_RAD).powi(2);
                }
                let update = self.filter.update_marker_landmark_gated(
                    t_ns,
                    &MarkerLandmark {
                        marker_world_m: marker.world_from_marker.translation.vector,
                        marker_from_body_level_m: level_from_body * marker_body_m.coords,
                        offset_covariance_m2,
                    },
                    gate_chi2,
                );
                (update, MarkerUse::Landmark)
            }
            _ => {
                let update = self.filter.update_vision_gated(
                    t_ns,
                    &VisionMeasurement {
                        position_m: fix.world_from_body.translation.vector,
                        rotation: fix.world_from_body.rotation,
                        position_sigma_m: self.config.marker_position_sigma_m
                            + range_m * geometric_yaw_sigma_rad,
                        yaw_sigma_rad,
                    },
                    gate_chi2,
                );
                (update, MarkerUse::Pose)
            }
        };
        if update.applied {
            used_as
        } else {
            MarkerUse::Refused
        }
    }

    /// The dead-reckoned pose at `t_ns` without a frame (the queued
    /// telemetry up to `t_ns` applied): for when frames are late or lost,
    /// so the pose stays fresh with its honestly growing covariance.
    pub fn predict_pose(&mut self, t_ns: u64) -> TrackedPose {
        self.apply_telemetry_until(t_ns);
        let t_ns = self.filter.t_ns().map_or(t_ns, |f| f.max(t_ns));
        TrackedPose {
            t_ns,
            world_from_body: self.filter_world_from_body(),
            covariance_diag: self
                .filter
                .covariance_diag(self.config.vo_yaw_sigma_rad.powi(2)),
            state: self.state_at(t_ns),
            source: PoseSource::Prediction,
            vo_inliers: 0,
            vo_rejected: false,
            marker_rejected: false,
        }
    }

    /// Applies the queued telemetry stamped at or before `t_ns`, then
    /// predicts the filter to `t_ns`.
    fn apply_telemetry_until(&mut self, t_ns: u64) {
        while let Some(sample) = self
            .queued_telemetry
            .front()
            .filter(|sample| sample.t_ns <= t_ns)
            .copied()
        {
            self.queued_telemetry.pop_front();
            self.filter.update_telemetry(&sample);
        }
        self.filter.predict(t_ns);
    }

    fn filter_world_from_body(&self) -> Isometry3<f64> {
        let p = self.filter.position_m();
        Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), self.filter.rotation())
    }

    /// The rotation of the frame the picture is taken in (the "body" of
    /// `body_from_camera`): the filter's heading alone for a stabilised
    /// picture, the airframe's whole attitude otherwise.
    fn picture_rotation(&self) -> UnitQuaternion<f64> {
        let rotation = self.filter.rotation();
        if self.camera.stabilised {
            UnitQuaternion::from_euler_angles(0.0, 0.0, rotation.euler_angles().2)
        } else {
            rotation
        }
    }

    /// Where the filter puts the camera.
    fn filter_world_from_camera(&self) -> Isometry3<f64> {
        let p = self.filter.position_m();
        Isometry3::from_parts(Translation3::new(p.x, p.y, p.z), self.picture_rotation())
            * self.camera.body_from_camera()
    }

    /// The state from the filter's position sigma and the age of the
    /// newest good fix: the worse of the two rules.
    fn state_at(&self, t_ns: u64) -> TrackingState {
        let Some(last_ns) = self.last_good_fix_ns else {
            return TrackingState::Lost;
        };
        let age_ns = t_ns.saturating_sub(last_ns);
        let sigma_m = self.filter.position_sigma_m();
        if age_ns > self.config.lost_after_ms.saturating_mul(NS_PER_MS)
            // A NaN sigma is lost too.
            || sigma_m.is_nan()
            || sigma_m > self.config.lost_sigma_m
        {
            TrackingState::Lost
        } else if age_ns > self.config.degraded_after_ms.saturating_mul(NS_PER_MS)
            || sigma_m > self.config.tracking_sigma_m
        {
            TrackingState::Degraded
        } else {
            TrackingState::Tracking
        }
    }
}

/// Whether a fix's corners' bounding box, one macroblock of margin on every
/// side, touches a damaged macroblock.
fn touches_damage(fix: &crate::MarkerFix, damaged_mbs: &DamagedMacroblocks) -> bool {
    let (min_px, max_px) = fix.corners_px.iter().fold(
        ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]),
        |(min, max), c| {
            (
                [min[0].min(c[0]), min[1].min(c[1])],
                [max[0].max(c[0]), max[1].max(c[1])],
            )
        },
    );
    damaged_mbs.touches_px(min_px, max_px, 1)
}

/// The cosine of the angle between a fix's line of sight and its marker's
/// face normal (1 seen square-on, 0 edge-on).
fn view_cos(fix: &crate::MarkerFix) -> f64 {
    let to_marker = fix.camera_from_marker.translation.vector;
    let normal = fix.camera_from_marker.rotation * Vector3::z();
    let range_m = to_marker.norm();
    if range_m > 0.0 {
        (normal.dot(&to_marker) / range_m).abs()
    } else {
        0.0
    }
}

/// 8-bit gray from 8-bit gray or BGR.
pub(crate) fn to_gray(image: &Mat) -> Result<Mat, SlamError> {
    match image.typ() {
        core::CV_8UC1 => Ok(image.clone()),
        core::CV_8UC3 => {
            let mut gray = Mat::default();
            imgproc::cvt_color(image, &mut gray, imgproc::COLOR_BGR2GRAY, 0)
                .call("imgproc::cvtColor")?;
            Ok(gray)
        }
        other => Err(SlamError::UnsupportedImageType(other)),
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod path_tests;
