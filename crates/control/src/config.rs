//! Controller configuration: the drone's configured maxima, the identified
//! airframe model, MPC weights and limits, the geofence, settling, the visual
//! servo and the failsafe timings.
//!
//! Contract: every struct deserialises with `deny_unknown_fields` and fills
//! missing keys from its `Default`; [`ControlConfig::validate`] rejects NaN,
//! infinities, empty boxes and out-of-range values with a [`ConfigError`]
//! naming the offending field. Nothing here panics on untrusted input.

use serde::{Deserialize, Serialize};

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("control.{field} = {value} is invalid: {reason}")]
    Invalid {
        field: String,
        value: f64,
        reason: &'static str,
    },
}

fn check(field: &str, value: f64, ok: bool, reason: &'static str) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            field: field.to_string(),
            value,
            reason,
        })
    }
}

fn positive(field: &str, value: f64) -> Result<(), ConfigError> {
    check(field, value, value > 0.0, "must be finite and > 0")
}

fn non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    check(field, value, value >= 0.0, "must be finite and >= 0")
}

/// The drone's configured maxima: a PCMD percentage is a fraction of these
/// (`docs/bebop-wire.md` §6.1, §7.2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DroneLimits {
    pub max_tilt_deg: f64,
    pub max_vertical_speed_m_s: f64,
    pub max_rotation_speed_deg_s: f64,
}

impl Default for DroneLimits {
    fn default() -> Self {
        Self {
            max_tilt_deg: 15.0,
            max_vertical_speed_m_s: 1.0,
            max_rotation_speed_deg_s: 100.0,
        }
    }
}

/// The airframe model the MPC is identified from (the simulator's
/// `DynamicsParams` use the same equations; `docs/control.md` §1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AirframeModel {
    pub tau_tilt_s: f64,
    pub k_drag_per_s: f64,
    pub tau_z_s: f64,
    pub tau_yaw_s: f64,
    pub gravity_m_s2: f64,
    /// The drone flies its newest PCMD this long after the link goes
    /// quiet, then hovers on its own, s (the Bebop's "very short period").
    pub pcmd_hold_s: f64,
    /// Its own hover holds the spot where it began: braking, 1/s, and
    /// stiffness, 1/s² (the simulator's `DynamicsParams`).
    pub hover_brake_per_s: f64,
    pub hover_stiffness_per_s2: f64,
}

impl Default for AirframeModel {
    fn default() -> Self {
        Self {
            tau_tilt_s: 0.2,
            k_drag_per_s: 0.6,
            tau_z_s: 0.3,
            tau_yaw_s: 0.2,
            gravity_m_s2: 9.81,
            pcmd_hold_s: 0.5,
            hover_brake_per_s: 4.0,
            hover_stiffness_per_s2: 4.0,
        }
    }
}

/// An axis-aligned box in the world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Aabb {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl Aabb {
    /// The box grown by `margin_m` on every side.
    pub fn inflated(&self, margin_m: f64) -> Self {
        Self {
            min_m: self.min_m.map(|v| v - margin_m),
            max_m: self.max_m.map(|v| v + margin_m),
        }
    }

    /// The nearest point of the box to `p` (`p` itself when inside).
    pub fn clamp(&self, p: [f64; 3]) -> [f64; 3] {
        [0, 1, 2].map(|i| p[i].clamp(self.min_m[i], self.max_m[i]))
    }

    /// How far `p` lies outside the box (Euclidean), 0 inside.
    pub fn excursion_m(&self, p: [f64; 3]) -> f64 {
        let c = self.clamp(p);
        ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt()
    }

    /// The smallest box containing this one and `p`.
    pub fn including(&self, p: [f64; 3]) -> Self {
        Self {
            min_m: [0, 1, 2].map(|i| self.min_m[i].min(p[i])),
            max_m: [0, 1, 2].map(|i| self.max_m[i].max(p[i])),
        }
    }

    fn validate(&self, name: &str) -> Result<(), ConfigError> {
        for i in 0..3 {
            check(
                &format!("{name}.min_m[{i}]"),
                self.min_m[i],
                true,
                "must be finite",
            )?;
            check(
                &format!("{name}.max_m[{i}]"),
                self.max_m[i],
                self.max_m[i] > self.min_m[i],
                "must be finite and greater than min_m",
            )?;
        }
        Ok(())
    }
}

impl Default for Aabb {
    /// The paper's search box (Experiments): x∈[−1.5,1.5], y∈[−0.75,0.75], z∈[0.8,1.8] m.
    fn default() -> Self {
        Self {
            min_m: [-1.5, -0.75, 0.8],
            max_m: [1.5, 0.75, 1.8],
        }
    }
}

/// Position MPC weights and limits (`docs/control.md` §2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MpcConfig {
    /// Stages of the horizon, each one loop tick long.
    pub horizon_steps: usize,
    /// Horizontal speed limit per world axis.
    pub max_speed_m_s: f64,
    /// Distance kept from every subject's cylinder (added to its radius).
    pub keep_out_m: f64,
    /// Constraint tightening: the MPC keeps this much further from the fence
    /// and the keep-out than required, to absorb gusts between ticks.
    pub tightening_m: f64,
    pub weight_position_xy: f64,
    pub weight_position_z: f64,
    pub weight_velocity: f64,
    /// Cost on commanded tilt (per rad²) and vertical-speed command (per (m/s)²).
    pub weight_input: f64,
    /// Cost on the change of command between stages: the smooth approach.
    pub weight_input_rate: f64,
    /// Exact-penalty weights of the soft state constraints' slack.
    pub slack_linear: f64,
    pub slack_quadratic: f64,
    /// Interior-point iterations before the solve is given up.
    pub max_iterations: u32,
    /// Fraction of the one-tick velocity prediction error folded into the
    /// disturbance estimate each tick (0 turns the estimator off).
    pub disturbance_gain: f64,
    /// Bound on each component of the disturbance estimate.
    pub max_disturbance_m_s2: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon_steps: 20,
            max_speed_m_s: 1.0,
            keep_out_m: 0.5,
            tightening_m: 0.15,
            weight_position_xy: 10.0,
            weight_position_z: 10.0,
            weight_velocity: 1.0,
            weight_input: 1.0,
            weight_input_rate: 30.0,
            slack_linear: 1.0e4,
            slack_quadratic: 1.0e4,
            max_iterations: 50,
            disturbance_gain: 0.15,
            max_disturbance_m_s2: 3.0,
        }
    }
}

/// When a target counts as reached (Algorithm 1 observes only then).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    pub radius_m: f64,
    pub max_speed_m_s: f64,
    /// Consecutive ticks both must hold.
    pub hold_ticks: u32,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.1,
            max_speed_m_s: 0.1,
            hold_ticks: 3,
        }
    }
}

/// Yaw visual servo and camera-tilt framing (`docs/control.md` §3).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServoConfig {
    /// Camera focal lengths (Bebop 2 stream calibration).
    pub fx_px: f64,
    pub fy_px: f64,
    /// Yaw rate per radian of bearing error.
    pub yaw_gain_per_s: f64,
    /// No yaw command while the horizontal error is below this.
    pub yaw_deadband_px: f64,
    pub max_yaw_rate_deg_s: f64,
    /// Fraction of the vertical bearing error corrected per new detection frame.
    pub tilt_gain: f64,
    pub tilt_deadband_px: f64,
    pub camera_tilt_min_deg: f64,
    pub camera_tilt_max_deg: f64,
    /// A framing measurement older than this is not acted on.
    pub max_age_ms: u64,
    /// Frame → Shoot once both pixel errors are below this (and settled).
    pub framed_tolerance_px: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            fx_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.fx_px,
            fy_px: skyframe_msgs::BEBOP2_STREAM_CAMERA.fy_px,
            yaw_gain_per_s: 1.5,
            yaw_deadband_px: 8.0,
            max_yaw_rate_deg_s: 45.0,
            tilt_gain: 0.5,
            tilt_deadband_px: 8.0,
            camera_tilt_min_deg: -83.0,
            camera_tilt_max_deg: 17.0,
            max_age_ms: 500,
            framed_tolerance_px: 20.0,
        }
    }
}

/// Failsafe thresholds and deadlines (`docs/failsafe.md` is the contract).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FailsafeConfig {
    pub link_degraded_ms: u64,
    pub link_lost_ms: u64,
    pub pose_timeout_ms: u64,
    pub pose_lost_land_ms: u64,
    pub perception_stall_ms: u64,
    pub perception_stall_return_ms: u64,
    pub battery_low_pct: u8,
    pub battery_critical_pct: u8,
    /// Beyond the fence by this much: land instead of returning.
    pub geofence_land_excursion_m: f64,
    /// A hold ends once its causes have been clear this long.
    pub recovery_ms: u64,
    pub takeoff_timeout_ms: u64,
    /// A mission start waits this long for the pre-flight checks to pass
    /// (`Preflight`), then gives up on the ground.
    pub preflight_timeout_ms: u64,
    /// The pre-flight checks want a pose from the camera at most this old
    /// (the video and the pose node are running), and that pose `Tracking`.
    pub preflight_pose_age_ms: u64,
    pub frame_timeout_ms: u64,
    pub shoot_timeout_ms: u64,
    /// TakeOff / Land are re-sent this often until the drone's state confirms.
    pub resend_ms: u64,
    /// Where Return flies (clamped into the search box) before landing.
    pub home_m: [f64; 3],
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        Self {
            link_degraded_ms: 1_000,
            link_lost_ms: 5_000,
            pose_timeout_ms: 500,
            pose_lost_land_ms: 3_000,
            perception_stall_ms: 2_000,
            perception_stall_return_ms: 10_000,
            battery_low_pct: 20,
            battery_critical_pct: 10,
            geofence_land_excursion_m: 0.5,
            recovery_ms: 1_000,
            takeoff_timeout_ms: 10_000,
            preflight_timeout_ms: 15_000,
            preflight_pose_age_ms: 1_000,
            frame_timeout_ms: 8_000,
            shoot_timeout_ms: 3_000,
            resend_ms: 1_000,
            home_m: [0.0, 0.0, 1.0],
        }
    }
}

/// Everything the controller needs to know before the first tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    pub limits: DroneLimits,
    pub airframe: AirframeModel,
    /// The viewpoint search box; the fence is this plus `geofence_margin_m`.
    pub search_box: Aabb,
    pub geofence_margin_m: f64,
    /// The MPC plans against the fence shrunk by this many of the pose's
    /// position standard deviations, so the true position, not only the
    /// estimate, stays inside (2: ≈ 97.7 % per wall for a Gaussian error).
    pub geofence_sigma_factor: f64,
    /// A pose whose position standard deviation is above this is not usable
    /// (the failsafe's pose-lost rules take over).
    pub max_position_sigma_m: f64,
    /// Up to this position standard deviation the MPC may fly at
    /// `mpc.max_speed_m_s`; above it the limit falls linearly to
    /// `speed_at_max_sigma_m_s` at `max_position_sigma_m`. A dead-reckoned
    /// pose lags a manoeuvre by its telemetry's age, so its error grows with
    /// the speed and the acceleration flown on it.
    pub full_speed_sigma_m: f64,
    /// The horizontal speed limit per world axis at `max_position_sigma_m`.
    pub speed_at_max_sigma_m_s: f64,
    pub mpc: MpcConfig,
    pub settle: SettleConfig,
    pub servo: ServoConfig,
    pub failsafe: FailsafeConfig,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            limits: DroneLimits::default(),
            airframe: AirframeModel::default(),
            search_box: Aabb::default(),
            geofence_margin_m: 0.3,
            geofence_sigma_factor: 2.0,
            // The paper's fence is 1.6 m tall: 0.15 m tightening plus
            // 2 × 0.3 m leaves 0.1 m of it to fly in (2 × 0.35 m would leave none).
            max_position_sigma_m: 0.3,
            // Below slam-lite's tracking_sigma_m (0.15 m): on the Bebop
            // emulator at 20 % loss, poses at σ 0.15–0.3 m were up to 4σ
            // off, and 0.4 m/s at the limit still left the fence once.
            full_speed_sigma_m: 0.1,
            speed_at_max_sigma_m_s: 0.25,
            mpc: MpcConfig::default(),
            settle: SettleConfig::default(),
            servo: ServoConfig::default(),
            failsafe: FailsafeConfig::default(),
        }
    }
}

impl ControlConfig {
    /// The geofence: the search box plus the margin.
    pub fn geofence(&self) -> Aabb {
        self.search_box.inflated(self.geofence_margin_m)
    }

    /// The fence the MPC plans against for a pose whose position standard
    /// deviation is `position_sigma_m`: the geofence shrunk by
    /// `geofence_sigma_factor × position_sigma_m` on every side (before the
    /// MPC's own tightening). Exactly the geofence at σ = 0.
    pub fn planning_fence(&self, position_sigma_m: f64) -> Aabb {
        let shrink_m = self.geofence_sigma_factor * position_sigma_m;
        if shrink_m > 0.0 {
            self.geofence().inflated(-shrink_m)
        } else {
            // No −0.0 arithmetic: a pose without uncertainty flies bit for bit as before.
            self.geofence()
        }
    }

    /// The MPC's horizontal speed limit (per world axis) for a pose whose
    /// position standard deviation is `position_sigma_m` (see
    /// `full_speed_sigma_m`). Exactly `mpc.max_speed_m_s` up to
    /// `full_speed_sigma_m`, so a pose without uncertainty flies bit for bit
    /// as before.
    pub fn max_speed_m_s(&self, position_sigma_m: f64) -> f64 {
        let full_m_s = self.mpc.max_speed_m_s;
        if position_sigma_m <= self.full_speed_sigma_m {
            return full_m_s;
        }
        // A non-finite sigma (an unusable pose) gets the slowest limit.
        let fraction = ((position_sigma_m - self.full_speed_sigma_m)
            / (self.max_position_sigma_m - self.full_speed_sigma_m))
            .min(1.0);
        full_m_s + fraction * (self.speed_at_max_sigma_m_s.min(full_m_s) - full_m_s)
    }

    /// Reject anything the controller could not fly with.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.validate_airframe()?;
        self.validate_fence_and_mpc()?;
        self.validate_servo()?;
        self.validate_failsafe()
    }

    /// The tilt, speed and airframe limits.
    fn validate_airframe(&self) -> Result<(), ConfigError> {
        let l = &self.limits;
        check(
            "limits.max_tilt_deg",
            l.max_tilt_deg,
            l.max_tilt_deg > 0.0 && l.max_tilt_deg < 45.0,
            "must be in (0, 45)",
        )?;
        positive("limits.max_vertical_speed_m_s", l.max_vertical_speed_m_s)?;
        positive(
            "limits.max_rotation_speed_deg_s",
            l.max_rotation_speed_deg_s,
        )?;
        let a = &self.airframe;
        positive("airframe.tau_tilt_s", a.tau_tilt_s)?;
        positive("airframe.k_drag_per_s", a.k_drag_per_s)?;
        positive("airframe.tau_z_s", a.tau_z_s)?;
        positive("airframe.tau_yaw_s", a.tau_yaw_s)?;
        positive("airframe.gravity_m_s2", a.gravity_m_s2)?;
        positive("airframe.pcmd_hold_s", a.pcmd_hold_s)?;
        positive("airframe.hover_brake_per_s", a.hover_brake_per_s)?;
        positive("airframe.hover_stiffness_per_s2", a.hover_stiffness_per_s2)?;
        Ok(())
    }

    /// The box, the fence, the MPC and the σ-driven limits.
    fn validate_fence_and_mpc(&self) -> Result<(), ConfigError> {
        self.search_box.validate("search_box")?;
        non_negative("geofence_margin_m", self.geofence_margin_m)?;
        let m = &self.mpc;
        check(
            "mpc.horizon_steps",
            m.horizon_steps as f64,
            (2..=200).contains(&m.horizon_steps),
            "must be in [2, 200]",
        )?;
        positive("mpc.max_speed_m_s", m.max_speed_m_s)?;
        non_negative("mpc.keep_out_m", m.keep_out_m)?;
        non_negative("mpc.tightening_m", m.tightening_m)?;
        check(
            "mpc.tightening_m",
            m.tightening_m,
            m.tightening_m <= self.geofence_margin_m,
            "must not exceed geofence_margin_m",
        )?;
        positive("mpc.weight_position_xy", m.weight_position_xy)?;
        positive("mpc.weight_position_z", m.weight_position_z)?;
        non_negative("mpc.weight_velocity", m.weight_velocity)?;
        positive("mpc.weight_input", m.weight_input)?;
        non_negative("mpc.weight_input_rate", m.weight_input_rate)?;
        positive("mpc.slack_linear", m.slack_linear)?;
        positive("mpc.slack_quadratic", m.slack_quadratic)?;
        check(
            "mpc.max_iterations",
            f64::from(m.max_iterations),
            m.max_iterations >= 5,
            "must be at least 5",
        )?;
        check(
            "mpc.disturbance_gain",
            m.disturbance_gain,
            (0.0..=1.0).contains(&m.disturbance_gain),
            "must be in [0, 1]",
        )?;
        non_negative("mpc.max_disturbance_m_s2", m.max_disturbance_m_s2)?;
        non_negative("geofence_sigma_factor", self.geofence_sigma_factor)?;
        positive("max_position_sigma_m", self.max_position_sigma_m)?;
        check(
            "full_speed_sigma_m",
            self.full_speed_sigma_m,
            self.full_speed_sigma_m >= 0.0 && self.full_speed_sigma_m < self.max_position_sigma_m,
            "must be in [0, max_position_sigma_m)",
        )?;
        check(
            "speed_at_max_sigma_m_s",
            self.speed_at_max_sigma_m_s,
            self.speed_at_max_sigma_m_s > 0.0 && self.speed_at_max_sigma_m_s <= m.max_speed_m_s,
            "must be in (0, mpc.max_speed_m_s]",
        )?;
        // The MPC's fence at the largest usable sigma, after its tightening,
        // must keep some room on every axis; a smaller sigma only widens it.
        let fence = self.planning_fence(self.max_position_sigma_m);
        for i in 0..3 {
            let lo = fence.min_m[i] + m.tightening_m;
            let hi = fence.max_m[i] - m.tightening_m;
            check(
                "geofence_sigma_factor",
                self.geofence_sigma_factor,
                hi > lo,
                "geofence_sigma_factor × max_position_sigma_m + mpc.tightening_m, taken off \
                 each side of the fence (search_box + geofence_margin_m), must leave room on every axis",
            )?;
        }
        Ok(())
    }

    /// The settle rule and the framing servo.
    fn validate_servo(&self) -> Result<(), ConfigError> {
        let s = &self.settle;
        positive("settle.radius_m", s.radius_m)?;
        positive("settle.max_speed_m_s", s.max_speed_m_s)?;
        let v = &self.servo;
        positive("servo.fx_px", v.fx_px)?;
        positive("servo.fy_px", v.fy_px)?;
        non_negative("servo.yaw_gain_per_s", v.yaw_gain_per_s)?;
        non_negative("servo.yaw_deadband_px", v.yaw_deadband_px)?;
        positive("servo.max_yaw_rate_deg_s", v.max_yaw_rate_deg_s)?;
        check(
            "servo.tilt_gain",
            v.tilt_gain,
            (0.0..=1.0).contains(&v.tilt_gain),
            "must be in [0, 1]",
        )?;
        non_negative("servo.tilt_deadband_px", v.tilt_deadband_px)?;
        check(
            "servo.camera_tilt_max_deg",
            v.camera_tilt_max_deg,
            v.camera_tilt_min_deg.is_finite() && v.camera_tilt_max_deg > v.camera_tilt_min_deg,
            "must be finite and greater than camera_tilt_min_deg",
        )?;
        positive("servo.framed_tolerance_px", v.framed_tolerance_px)?;
        Ok(())
    }

    /// The failsafe's times, thresholds and home.
    fn validate_failsafe(&self) -> Result<(), ConfigError> {
        let f = &self.failsafe;
        check(
            "failsafe.link_lost_ms",
            f.link_lost_ms as f64,
            f.link_lost_ms > f.link_degraded_ms && f.link_degraded_ms > 0,
            "must exceed link_degraded_ms (> 0)",
        )?;
        check(
            "failsafe.pose_lost_land_ms",
            f.pose_lost_land_ms as f64,
            f.pose_lost_land_ms > 0 && f.pose_timeout_ms > 0,
            "pose_timeout_ms and pose_lost_land_ms must be > 0",
        )?;
        check(
            "failsafe.perception_stall_return_ms",
            f.perception_stall_return_ms as f64,
            f.perception_stall_return_ms > f.perception_stall_ms && f.perception_stall_ms > 0,
            "must exceed perception_stall_ms (> 0)",
        )?;
        check(
            "failsafe.battery_low_pct",
            f64::from(f.battery_low_pct),
            f.battery_low_pct > f.battery_critical_pct && f.battery_low_pct <= 100,
            "must be in (battery_critical_pct, 100]",
        )?;
        positive(
            "failsafe.geofence_land_excursion_m",
            f.geofence_land_excursion_m,
        )?;
        check(
            "failsafe.resend_ms",
            f.resend_ms as f64,
            f.resend_ms > 0,
            "must be > 0",
        )?;
        for i in 0..3 {
            check(
                &format!("failsafe.home_m[{i}]"),
                f.home_m[i],
                true,
                "must be finite",
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        ControlConfig::default().validate().unwrap();
    }

    #[test]
    fn nan_and_bad_ranges_name_the_field() {
        let mut c = ControlConfig::default();
        c.mpc.max_speed_m_s = f64::NAN;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("mpc.max_speed_m_s"), "{e}");

        let mut c = ControlConfig::default();
        c.search_box.max_m[1] = c.search_box.min_m[1];
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("search_box.max_m[1]"), "{e}");

        let mut c = ControlConfig::default();
        c.failsafe.battery_low_pct = 5;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("failsafe.battery_low_pct"), "{e}");
    }

    #[test]
    fn the_speed_limit_falls_with_the_pose_sigma() {
        let c = ControlConfig::default();
        let full = c.mpc.max_speed_m_s;
        for sigma_m in [0.0, 0.1, c.full_speed_sigma_m] {
            assert_eq!(
                c.max_speed_m_s(sigma_m).to_bits(),
                full.to_bits(),
                "{sigma_m}"
            );
        }
        let mid = 0.5 * (c.full_speed_sigma_m + c.max_position_sigma_m);
        assert!((c.max_speed_m_s(mid) - 0.5 * (full + c.speed_at_max_sigma_m_s)).abs() < 1e-12);
        for sigma_m in [c.max_position_sigma_m, 1.0, f64::INFINITY, f64::NAN] {
            assert_eq!(
                c.max_speed_m_s(sigma_m),
                c.speed_at_max_sigma_m_s,
                "{sigma_m}"
            );
        }
        for (full_sigma, slow, field) in [
            (-0.1, 0.4, "control.full_speed_sigma_m"),
            (0.3, 0.4, "control.full_speed_sigma_m"),
            (f64::NAN, 0.4, "control.full_speed_sigma_m"),
            (0.15, 0.0, "control.speed_at_max_sigma_m_s"),
            (0.15, 1.5, "control.speed_at_max_sigma_m_s"),
            (0.15, f64::NAN, "control.speed_at_max_sigma_m_s"),
        ] {
            let c = ControlConfig {
                full_speed_sigma_m: full_sigma,
                speed_at_max_sigma_m_s: slow,
                ..ControlConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{e}");
        }
    }

    #[test]
    fn sigma_keys_are_validated_by_name() {
        for (factor, max, field) in [
            (f64::NAN, 0.3, "control.geofence_sigma_factor"),
            (-0.5, 0.3, "control.geofence_sigma_factor"),
            (f64::INFINITY, 0.3, "control.geofence_sigma_factor"),
            (2.0, 0.0, "control.max_position_sigma_m"),
            (2.0, -0.1, "control.max_position_sigma_m"),
            (2.0, f64::NAN, "control.max_position_sigma_m"),
            // 0.15 + 2 × 0.35 = 0.85 m off each side of the 1.6 m tall fence.
            (2.0, 0.35, "control.geofence_sigma_factor = 2 "),
        ] {
            let c = ControlConfig {
                geofence_sigma_factor: factor,
                max_position_sigma_m: max,
                ..Default::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(field), "{factor} × {max}: {e}");
        }
        // Room left on every axis, however little: valid; none: not.
        let mut c = ControlConfig {
            max_position_sigma_m: 0.324,
            ..Default::default()
        };
        c.validate().unwrap();
        c.max_position_sigma_m = 0.326;
        assert!(c.validate().is_err());
        // A factor of 0 turns the shrink off: any limit fits.
        c.geofence_sigma_factor = 0.0;
        c.max_position_sigma_m = 10.0;
        c.validate().unwrap();
        assert_eq!(c.planning_fence(5.0), c.geofence());
        // The check is against this config's box: a flat box leaves no room at the default.
        let mut c = ControlConfig::default();
        c.search_box.max_m[2] = c.search_box.min_m[2] + 0.1;
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("control.geofence_sigma_factor"), "{e}");
    }

    #[test]
    fn planning_fence_shrinks_by_the_factor_times_sigma() {
        let c = ControlConfig::default();
        assert_eq!(c.planning_fence(0.0), c.geofence());
        let f = c.planning_fence(0.25);
        for i in 0..3 {
            assert!((f.min_m[i] - (c.geofence().min_m[i] + 0.5)).abs() < 1e-12);
            assert!((f.max_m[i] - (c.geofence().max_m[i] - 0.5)).abs() < 1e-12);
        }
    }

    #[test]
    fn toml_rejects_unknown_keys_and_fills_defaults() {
        let c: ControlConfig = toml::from_str("[mpc]\nmax_speed_m_s = 0.5\n").unwrap();
        assert_eq!(c.mpc.max_speed_m_s, 0.5);
        assert_eq!(c.mpc.horizon_steps, 20);
        assert!(toml::from_str::<ControlConfig>("[mpc]\nmax_sped = 0.5\n").is_err());
        let c: ControlConfig =
            toml::from_str("geofence_sigma_factor = 1.5\nmax_position_sigma_m = 0.25\n").unwrap();
        assert_eq!(
            (c.geofence_sigma_factor, c.max_position_sigma_m),
            (1.5, 0.25)
        );
        assert_eq!(c.geofence_margin_m, 0.3);
        assert!(toml::from_str::<ControlConfig>("geofence_sigma = 1.5\n").is_err());
        let c: ControlConfig = toml::from_str("").unwrap();
        assert_eq!(
            (c.geofence_sigma_factor, c.max_position_sigma_m),
            (2.0, 0.3)
        );
    }

    #[test]
    fn box_geometry() {
        let b = Aabb::default();
        assert_eq!(b.excursion_m([0.0, 0.0, 1.0]), 0.0);
        assert!((b.excursion_m([1.8, 1.15, 1.0]) - 0.5).abs() < 1e-12);
        let f = b.inflated(0.3);
        assert_eq!(f.min_m, [-1.8, -1.05, 0.5]);
        let g = b.including([0.0, 0.0, 0.0]);
        assert_eq!(g.min_m[2], 0.0);
    }
}
