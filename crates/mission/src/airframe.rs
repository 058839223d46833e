//! The airframe model the mission's brain predicts with, and the simulator flies.
//!
//! Contract: [`DynamicsParams`] are the Bebop 2's flight settings and time
//! constants (the equations are `skyframe_sim::dynamics`'s and docs/sim.md's);
//! [`DynamicsParams::validate`] names the first bad field. Pure values.

use serde::{Deserialize, Serialize};

/// Errors from invalid dynamics parameters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    #[error("dynamics.{field} = {value} is invalid: {reason}")]
    Invalid {
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
}

/// The airframe model's parameters. Defaults are the Bebop 2 settings a
/// skyframe flight uses (`docs/bebop-wire.md` §7: MaxTilt 15°, MaxVerticalSpeed
/// 1 m/s, MaxRotationSpeed 100 °/s) and time constants of a small quadcopter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsParams {
    pub max_tilt_deg: f64,
    pub tau_tilt_s: f64,
    pub k_drag_per_s: f64,
    pub max_vertical_speed_m_s: f64,
    pub tau_z_s: f64,
    pub max_rotation_speed_deg_s: f64,
    pub tau_yaw_s: f64,
    pub gravity_m_s2: f64,
    /// Height the automatic take-off climbs to.
    pub takeoff_altitude_m: f64,
    /// Duration of the automatic take-off climb (a smooth-step height profile).
    pub takeoff_duration_s: f64,
    pub landing_speed_m_s: f64,
    /// The firmware's hover hold under `flag == 0`, 1/s: the braking
    /// deceleration per m/s of horizontal speed.
    pub hover_brake_per_s: f64,
    /// The firmware's hover hold, 1/s²: the restoring deceleration per m of
    /// drift from the spot where the hover began.
    pub hover_stiffness_per_s2: f64,
    /// 100 % over a 25 min flight (the Bebop 2's endurance): 0.0667 %/s.
    pub battery_drain_pct_per_s: f64,
    /// Internal integration step, nanoseconds (1 ms by default).
    pub step_ns: u64,
}

impl Default for DynamicsParams {
    fn default() -> Self {
        Self {
            max_tilt_deg: 15.0,
            tau_tilt_s: 0.2,
            k_drag_per_s: 0.6,
            max_vertical_speed_m_s: 1.0,
            tau_z_s: 0.3,
            max_rotation_speed_deg_s: 100.0,
            tau_yaw_s: 0.2,
            gravity_m_s2: 9.81,
            takeoff_altitude_m: 1.0,
            takeoff_duration_s: 2.0,
            landing_speed_m_s: 0.5,
            hover_brake_per_s: 4.0,
            hover_stiffness_per_s2: 4.0,
            battery_drain_pct_per_s: 100.0 / (25.0 * 60.0),
            step_ns: 1_000_000,
        }
    }
}

impl DynamicsParams {
    /// Every field finite and positive (tilt below 45°, step between 0.1 and 20 ms).
    pub fn validate(&self) -> Result<(), DynamicsError> {
        let fields = [
            ("max_tilt_deg", self.max_tilt_deg),
            ("tau_tilt_s", self.tau_tilt_s),
            ("k_drag_per_s", self.k_drag_per_s),
            ("max_vertical_speed_m_s", self.max_vertical_speed_m_s),
            ("tau_z_s", self.tau_z_s),
            ("max_rotation_speed_deg_s", self.max_rotation_speed_deg_s),
            ("tau_yaw_s", self.tau_yaw_s),
            ("gravity_m_s2", self.gravity_m_s2),
            ("takeoff_altitude_m", self.takeoff_altitude_m),
            ("takeoff_duration_s", self.takeoff_duration_s),
            ("landing_speed_m_s", self.landing_speed_m_s),
            ("hover_brake_per_s", self.hover_brake_per_s),
            ("hover_stiffness_per_s2", self.hover_stiffness_per_s2),
        ];
        for (field, value) in fields {
            if !value.is_finite() || value <= 0.0 {
                return Err(DynamicsError::Invalid {
                    field,
                    value,
                    reason: "must be finite and > 0",
                });
            }
        }
        if self.max_tilt_deg >= 45.0 {
            return Err(DynamicsError::Invalid {
                field: "max_tilt_deg",
                value: self.max_tilt_deg,
                reason: "must be below 45",
            });
        }
        if !self.battery_drain_pct_per_s.is_finite() || self.battery_drain_pct_per_s < 0.0 {
            return Err(DynamicsError::Invalid {
                field: "battery_drain_pct_per_s",
                value: self.battery_drain_pct_per_s,
                reason: "must be finite and >= 0",
            });
        }
        if !(100_000..=20_000_000).contains(&self.step_ns) {
            return Err(DynamicsError::Invalid {
                field: "step_ns",
                value: self.step_ns as f64,
                reason: "must be between 100000 and 20000000",
            });
        }
        Ok(())
    }

    /// The tilts (forward, right), radians, the firmware's hover hold
    /// commands under `flag == 0` at `yaw_rad`, with `velocity_world_m_s` and
    /// the horizontal drift `drift_world_m` from the spot the hover began.
    pub fn hover_hold_tilt_rad(
        &self,
        yaw_rad: f64,
        velocity_world_m_s: [f64; 3],
        drift_world_m: [f64; 2],
    ) -> (f64, f64) {
        let (sy, cy) = yaw_rad.sin_cos();
        let ax = -self.hover_stiffness_per_s2 * drift_world_m[0]
            - self.hover_brake_per_s * velocity_world_m_s[0];
        let ay = -self.hover_stiffness_per_s2 * drift_world_m[1]
            - self.hover_brake_per_s * velocity_world_m_s[1];
        let a_fwd = cy * ax + sy * ay;
        let a_left = -sy * ax + cy * ay;
        let max_tilt = self.max_tilt_deg.to_radians();
        let g = self.gravity_m_s2;
        // Forward acceleration is g·tan(t_fwd); left is −g·tan(t_right).
        (
            (a_fwd / g).atan().clamp(-max_tilt, max_tilt),
            (-a_left / g).atan().clamp(-max_tilt, max_tilt),
        )
    }

    /// Terminal horizontal speed at full tilt, m/s: g·tan(max_tilt)/k_drag.
    pub fn terminal_speed_m_s(&self) -> f64 {
        self.gravity_m_s2 * self.max_tilt_deg.to_radians().tan() / self.k_drag_per_s
    }
}

/// An angle wrapped into (−π, π].
pub fn wrap_angle(angle_rad: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let wrapped = angle_rad - two_pi * (angle_rad / two_pi).round();
    if wrapped <= -std::f64::consts::PI {
        wrapped + two_pi
    } else {
        wrapped
    }
}
