//! The tracker's knobs: filter noise, vision weights and state timeouts, each validated by name.

use super::*;

/// Filter noise, vision weights and state timeouts. Every field has a
/// default (`PoseTrackerConfig::default()`); TOML/serde input rejects unknown
/// keys, and [`PoseTrackerConfig::validate`] rejects non-finite or
/// non-positive numbers by field name.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PoseTrackerConfig {
    /// White acceleration noise of the motion model, m/s²: what the
    /// telemetry's attitude does not explain (constant velocity without it).
    pub accel_noise_m_s2: f64,
    /// The airframe's linear drag, 1/s (`ControlConfig`'s `k_drag_per_s`):
    /// with the attitude it gives the acceleration between velocity samples.
    pub drag_per_s: f64,
    /// Random walk of the telemetry-to-world yaw offset, rad/√s.
    pub yaw_offset_noise_rad_s: f64,
    /// Each telemetry velocity sample's noise, m/s.
    pub telemetry_velocity_sigma_m_s: f64,
    /// The part of the telemetry velocity's error that persists (the
    /// Bebop's optical-flow bias), m/s: the dead reckoning VO's motion is
    /// checked against drifts by it per second.
    pub telemetry_velocity_bias_m_s: f64,
    pub telemetry_altitude_sigma_m: f64,
    /// Roll, pitch and yaw noise of the Bebop's attitude, rad.
    pub telemetry_attitude_sigma_rad: f64,
    /// Between samples the telemetry yaw is turned on at its last rate;
    /// that rate may change by this much unseen, rad/s.
    pub telemetry_yaw_rate_sigma_rad_s: f64,
    pub marker_position_sigma_m: f64,
    pub marker_yaw_sigma_rad: f64,
    /// Corner noise of a marker detection, px: a fix's noise follows from it
    /// and the geometry (range, side, tilt; see `apply_marker_fix`), on top
    /// of `marker_position_sigma_m` and `marker_yaw_sigma_rad`.
    pub marker_corner_sigma_px: f64,
    /// Corner noise of a detection that touches macroblocks lost video
    /// packets damaged, px: such a fix enters only as a landmark (bearing and
    /// range), with this noise; 0 ignores them. Concealment copies an older
    /// picture's blocks into the marker: its centre moves by the camera's
    /// motion in between (0.5 m/s for two frames at 3 m, or a 10°/s turn,
    /// is about 5 px).
    pub marker_damaged_corner_sigma_px: f64,
    /// Marker fixes seen more obliquely than this (line of sight against the
    /// face normal) are ignored: edge-on, as a floor marker from a drone on
    /// the ground, the planar pose is meaningless, degrees.
    pub marker_max_view_angle_deg: f64,
    /// Marker fixes whose corner reprojection RMS is above this are ignored, px.
    pub marker_max_reprojection_px: f64,
    /// Marker fixes from farther than this are ignored (their noise would
    /// move the VO map at every re-anchoring), m.
    pub marker_max_distance_m: f64,
    /// While VO is good, search the marker on every n-th frame only (1 =
    /// every frame). The search is about half of a frame's cost.
    pub marker_search_interval_frames: u32,
    /// A good VO pose's position noise, m (weak poses count 4× this).
    pub vo_position_sigma_m: f64,
    pub vo_yaw_sigma_rad: f64,
    /// VO's position error grows by this fraction of the path it flew since
    /// the marker last anchored it (measured offline 1.1–2.5 %, more when
    /// the camera turns fast). It adds to a VO pose's noise and is a floor
    /// under the filter's position sigma while only VO holds the pose: VO's
    /// drift is correlated, so repeated VO poses must not average it away.
    pub vo_drift_fraction: f64,
    /// Marker fixes whose normalised innovation squared (position or the
    /// landmark's offset, 3 dof) against the filter is above this are not
    /// used, also while Lost (25: beyond the 99.99 % point; a wrong fix — the
    /// planar pose's mirror solution, a concealed video slice, a marker seen
    /// edge-on — can be metres off).
    pub marker_gate_chi2: f64,
    /// Marker fixes whose body roll or pitch differs from the telemetry's by
    /// more than this are not used (the mirror solution of a far, oblique
    /// marker tilts the body), degrees.
    pub marker_max_tilt_error_deg: f64,
    /// Once the heading is known (its sigma under a third of this), marker
    /// fixes whose yaw differs from the filter's by more than this are not
    /// used: a wrong heading turns every telemetry velocity, and the
    /// controller's corrections on it fly the drone away, degrees.
    pub marker_max_yaw_error_deg: f64,
    /// VO poses whose normalised innovation squared against the filter's
    /// prediction (position, 3 dof) is above this are rejected
    /// (14.2 = the 99.7 % point of χ²₃).
    pub vision_gate_chi2: f64,
    /// After this many rejected VO poses in a row VO's map is dropped and
    /// rebuilt from the filter's pose.
    pub vo_max_rejections: u32,
    /// Tracking needs the filter's position sigma (largest axis) at most this, m.
    pub tracking_sigma_m: f64,
    /// Above this position sigma the pose is Lost, m.
    pub lost_sigma_m: f64,
    /// Tracking → Degraded after this long without a good fix, ms.
    pub degraded_after_ms: u64,
    /// → Lost after this long without a good fix however small the sigma,
    /// ms (a bound on dead reckoning on telemetry alone).
    pub lost_after_ms: u64,
    pub vo: VoConfig,
}

impl Default for PoseTrackerConfig {
    fn default() -> Self {
        PoseTrackerConfig {
            accel_noise_m_s2: 1.0,
            drag_per_s: 0.6,
            yaw_offset_noise_rad_s: 0.005,
            telemetry_velocity_sigma_m_s: 0.1,
            telemetry_velocity_bias_m_s: 0.05,
            telemetry_altitude_sigma_m: 0.1,
            telemetry_attitude_sigma_rad: 0.02,
            telemetry_yaw_rate_sigma_rad_s: 0.1,
            marker_position_sigma_m: 0.02,
            marker_yaw_sigma_rad: 0.01,
            marker_corner_sigma_px: 0.5,
            marker_damaged_corner_sigma_px: 5.0,
            marker_max_view_angle_deg: 80.0,
            marker_max_reprojection_px: 2.0,
            marker_max_distance_m: 2.5,
            marker_search_interval_frames: 1,
            vo_position_sigma_m: 0.03,
            vo_yaw_sigma_rad: 0.01,
            vo_drift_fraction: 0.03,
            vision_gate_chi2: 14.2,
            marker_gate_chi2: 25.0,
            marker_max_tilt_error_deg: 10.0,
            marker_max_yaw_error_deg: 15.0,
            vo_max_rejections: 3,
            tracking_sigma_m: 0.15,
            lost_sigma_m: 0.35,
            degraded_after_ms: 300,
            lost_after_ms: 20_000,
            vo: VoConfig::default(),
        }
    }
}

impl PoseTrackerConfig {
    pub fn validate(&self) -> Result<(), SlamError> {
        let positive = [
            ("accel_noise_m_s2", self.accel_noise_m_s2),
            ("drag_per_s", self.drag_per_s),
            ("yaw_offset_noise_rad_s", self.yaw_offset_noise_rad_s),
            (
                "telemetry_velocity_sigma_m_s",
                self.telemetry_velocity_sigma_m_s,
            ),
            (
                "telemetry_velocity_bias_m_s",
                self.telemetry_velocity_bias_m_s,
            ),
            (
                "telemetry_altitude_sigma_m",
                self.telemetry_altitude_sigma_m,
            ),
            (
                "telemetry_attitude_sigma_rad",
                self.telemetry_attitude_sigma_rad,
            ),
            (
                "telemetry_yaw_rate_sigma_rad_s",
                self.telemetry_yaw_rate_sigma_rad_s,
            ),
            ("marker_position_sigma_m", self.marker_position_sigma_m),
            ("marker_yaw_sigma_rad", self.marker_yaw_sigma_rad),
            ("marker_corner_sigma_px", self.marker_corner_sigma_px),
            ("marker_max_view_angle_deg", self.marker_max_view_angle_deg),
            (
                "marker_max_reprojection_px",
                self.marker_max_reprojection_px,
            ),
            ("vo_position_sigma_m", self.vo_position_sigma_m),
            ("vo_yaw_sigma_rad", self.vo_yaw_sigma_rad),
            ("vision_gate_chi2", self.vision_gate_chi2),
            ("marker_gate_chi2", self.marker_gate_chi2),
            ("marker_max_tilt_error_deg", self.marker_max_tilt_error_deg),
            ("marker_max_yaw_error_deg", self.marker_max_yaw_error_deg),
            ("tracking_sigma_m", self.tracking_sigma_m),
            ("lost_sigma_m", self.lost_sigma_m),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(SlamError::InvalidTrackerField {
                    field,
                    expected: "finite and > 0",
                    value,
                });
            }
        }
        if !(1..=1000).contains(&self.marker_search_interval_frames) {
            return Err(SlamError::InvalidTrackerField {
                field: "marker_search_interval_frames",
                expected: "in 1..=1000",
                value: f64::from(self.marker_search_interval_frames),
            });
        }
        let damaged_px = self.marker_damaged_corner_sigma_px;
        if !(damaged_px.is_finite() && damaged_px >= 0.0) {
            return Err(SlamError::InvalidTrackerField {
                field: "marker_damaged_corner_sigma_px",
                expected: "finite and >= 0 (0: damaged fixes ignored)",
                value: damaged_px,
            });
        }
        if !(self.vo_drift_fraction.is_finite() && (0.0..=1.0).contains(&self.vo_drift_fraction)) {
            return Err(SlamError::InvalidTrackerField {
                field: "vo_drift_fraction",
                expected: "in 0..=1",
                value: self.vo_drift_fraction,
            });
        }
        if self.marker_max_view_angle_deg > 90.0 {
            return Err(SlamError::InvalidTrackerField {
                field: "marker_max_view_angle_deg",
                expected: "in (0, 90] degrees",
                value: self.marker_max_view_angle_deg,
            });
        }
        if self.vo_max_rejections == 0 {
            return Err(SlamError::InvalidTrackerField {
                field: "vo_max_rejections",
                expected: ">= 1",
                value: 0.0,
            });
        }
        if self.lost_sigma_m < self.tracking_sigma_m {
            return Err(SlamError::InvalidTrackerField {
                field: "lost_sigma_m",
                expected: ">= tracking_sigma_m",
                value: self.lost_sigma_m,
            });
        }
        if self.lost_after_ms < self.degraded_after_ms {
            return Err(SlamError::InvalidTrackerField {
                field: "lost_after_ms",
                expected: ">= degraded_after_ms",
                value: self.lost_after_ms as f64,
            });
        }
        self.vo.validate()
    }
}
