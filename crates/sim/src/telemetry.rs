//! The simulated drone's telemetry errors: how a Bebop 2's 5 Hz samples
//! differ from the world's truth.
//!
//! Contract: [`TelemetryErrors`] holds the figures (every one a standard
//! deviation of white Gaussian noise on one value of one sample, or a random
//! walk's growth: its increments over `dt` have the standard deviation
//! `figure · √dt`). [`TelemetryErrorModel`] applies them to each sample
//! `SimDrone` takes, drawing from a `ChaCha8Rng` seeded by the caller: the
//! error processes advance on the samples' own timestamps and take the same
//! ten draws for every sample, in a fixed order, so a zero figure or the
//! flying state never shifts another value's draws, and the same seed and
//! samples give the same telemetry. [`TelemetryErrors::EXACT`] sends the
//! truth bit for bit. The defaults model a Bebop 2 indoors; they are
//! assumptions, not Parrot figures (docs/sim.md, "Telemetry").

use std::time::Duration;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use skyframe_msgs::link::{FlyingState, Telemetry};

/// The figures of the telemetry errors (`[noise.telemetry]` in a scene).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryErrors {
    /// Noise on each velocity axis (north, east, down), m/s.
    pub velocity_noise_sigma_m_s: f64,
    /// Random walk of the velocity bias on each horizontal axis, m/s/√s.
    pub velocity_bias_walk_m_s_per_sqrt_s: f64,
    /// The bias stays within ±this, m/s (it starts at 0).
    pub velocity_bias_limit_m_s: f64,
    /// Noise on the altitude, m.
    pub altitude_noise_sigma_m: f64,
    /// Noise on roll, pitch and yaw, degrees.
    pub attitude_noise_sigma_deg: f64,
    /// The drone's heading reference minus the world's at the start, degrees
    /// (world convention: + counter-clockwise seen from above; the NED yaw on
    /// the wire gets the opposite sign). Yaw and velocity are both reported
    /// in that rotated frame.
    pub yaw_offset_initial_deg: f64,
    /// Random walk of that offset, degrees/√s.
    pub yaw_offset_walk_deg_per_sqrt_s: f64,
}

impl TelemetryErrors {
    /// No errors: the drone sends the world's truth.
    pub const EXACT: Self = Self {
        velocity_noise_sigma_m_s: 0.0,
        velocity_bias_walk_m_s_per_sqrt_s: 0.0,
        velocity_bias_limit_m_s: 0.0,
        altitude_noise_sigma_m: 0.0,
        attitude_noise_sigma_deg: 0.0,
        yaw_offset_initial_deg: 0.0,
        yaw_offset_walk_deg_per_sqrt_s: 0.0,
    };

    /// Every figure finite and ≥ 0, the angles within a turn (an error of
    /// more than a turn means nothing, and keeps the yaw arithmetic finite).
    pub fn validate(&self) -> Result<(), TelemetryErrorsError> {
        let check = |field, value: f64, ok: bool, reason| {
            if ok {
                Ok(())
            } else {
                Err(TelemetryErrorsError {
                    field,
                    value,
                    reason,
                })
            }
        };
        for (field, value) in [
            ("velocity_noise_sigma_m_s", self.velocity_noise_sigma_m_s),
            (
                "velocity_bias_walk_m_s_per_sqrt_s",
                self.velocity_bias_walk_m_s_per_sqrt_s,
            ),
            ("velocity_bias_limit_m_s", self.velocity_bias_limit_m_s),
            ("altitude_noise_sigma_m", self.altitude_noise_sigma_m),
        ] {
            check(
                field,
                value,
                value.is_finite() && value >= 0.0,
                "must be a finite number >= 0",
            )?;
        }
        for (field, value) in [
            ("attitude_noise_sigma_deg", self.attitude_noise_sigma_deg),
            (
                "yaw_offset_walk_deg_per_sqrt_s",
                self.yaw_offset_walk_deg_per_sqrt_s,
            ),
        ] {
            check(
                field,
                value,
                value.is_finite() && (0.0..=360.0).contains(&value),
                "must be a finite number of degrees in 0..=360",
            )?;
        }
        let value = self.yaw_offset_initial_deg;
        check(
            "yaw_offset_initial_deg",
            value,
            value.is_finite() && (-180.0..=180.0).contains(&value),
            "must be a finite number of degrees in -180..=180",
        )
    }
}

impl Default for TelemetryErrors {
    fn default() -> Self {
        Self {
            velocity_noise_sigma_m_s: 0.05,
            velocity_bias_walk_m_s_per_sqrt_s: 0.005,
            velocity_bias_limit_m_s: 0.05,
            altitude_noise_sigma_m: 0.02,
            attitude_noise_sigma_deg: 0.5,
            yaw_offset_initial_deg: 0.0,
            yaw_offset_walk_deg_per_sqrt_s: 0.1,
        }
    }
}

/// A [`TelemetryErrors`] figure out of range.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("`{field}` = {value} {reason}")]
pub struct TelemetryErrorsError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

/// The RNG stream of the telemetry errors (`SimDrone`'s detector and pose
/// noise take 1 and 2 of the same seed).
const TELEMETRY_ERRORS_STREAM: u64 = 3;

/// The state of the error processes of [`TelemetryErrors`].
#[derive(Debug, Clone)]
pub struct TelemetryErrorModel {
    errors: TelemetryErrors,
    rng: ChaCha8Rng,
    last_t_ns: Option<u64>,
    /// In the drone's heading frame (x, y), m/s.
    velocity_bias_m_s: [f64; 2],
    /// The drone's yaw minus the world's, rad, in (−π, π].
    yaw_offset_rad: f64,
}

/// `angle_rad` wrapped into (−π, π].
fn wrap_angle_rad(angle_rad: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let wrapped = angle_rad.rem_euclid(TAU);
    if wrapped > PI { wrapped - TAU } else { wrapped }
}

impl TelemetryErrorModel {
    /// The error processes at their start; figures out of range are refused.
    pub fn new(errors: TelemetryErrors, seed: u64) -> Result<Self, TelemetryErrorsError> {
        errors.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(TELEMETRY_ERRORS_STREAM);
        Ok(Self {
            errors,
            rng,
            last_t_ns: None,
            velocity_bias_m_s: [0.0; 2],
            yaw_offset_rad: wrap_angle_rad(errors.yaw_offset_initial_deg.to_radians()),
        })
    }

    /// `truth` as the drone reports it (world axes, z up, like `truth`).
    /// Landed, the speed and the altitude are sent exact (the estimator
    /// does not fly; the world says 0), the attitude with its errors.
    pub fn apply(&mut self, truth: &Telemetry) -> Telemetry {
        let e = self.errors;
        // A sample stamped before the previous one advances nothing.
        let dt_s = self.last_t_ns.map_or(0.0, |last| {
            Duration::from_nanos(truth.t_ns.saturating_sub(last)).as_secs_f64()
        });
        self.last_t_ns = Some(self.last_t_ns.map_or(truth.t_ns, |t| t.max(truth.t_ns)));
        let [nx, ny, nz, bx, by, na, nroll, npitch, nyaw, wyaw]: [f64; 10] =
            std::array::from_fn(|_| self.rng.sample(StandardNormal));
        let sqrt_dt = dt_s.sqrt();
        let limit = e.velocity_bias_limit_m_s;
        for (bias, z) in self.velocity_bias_m_s.iter_mut().zip([bx, by]) {
            // The bias is finite before the step and the clamp keeps it so,
            // even when an extreme walk figure overflows the increment.
            *bias =
                (*bias + e.velocity_bias_walk_m_s_per_sqrt_s * sqrt_dt * z).clamp(-limit, limit);
        }
        // At most a turn per √s (validated) over at most u64::MAX ns: finite.
        self.yaw_offset_rad = wrap_angle_rad(
            self.yaw_offset_rad + e.yaw_offset_walk_deg_per_sqrt_s.to_radians() * sqrt_dt * wyaw,
        );
        let attitude_sigma_rad = e.attitude_noise_sigma_deg.to_radians();
        let mut sent = *truth;
        sent.roll_rad = (f64::from(truth.roll_rad) + attitude_sigma_rad * nroll) as f32;
        sent.pitch_rad = (f64::from(truth.pitch_rad) + attitude_sigma_rad * npitch) as f32;
        let yaw_rad = f64::from(truth.yaw_rad) + self.yaw_offset_rad + attitude_sigma_rad * nyaw;
        sent.yaw_rad = yaw_rad as f32;
        // Wrapped only when outside ±π in f32, so a zero error sends the
        // world's yaw bit for bit.
        if sent.yaw_rad.abs() > std::f32::consts::PI {
            sent.yaw_rad = wrap_angle_rad(yaw_rad) as f32;
        }
        if truth.flying_state != FlyingState::Landed {
            // The drone measures its body velocity and turns it into its
            // heading frame with its own yaw: R(offset) · v_world.
            let [vx, vy, vz] = truth.velocity_world_m_s.map(f64::from);
            let (sin, cos) = self.yaw_offset_rad.sin_cos();
            let [bias_x, bias_y] = self.velocity_bias_m_s;
            let sigma = e.velocity_noise_sigma_m_s;
            sent.velocity_world_m_s = [
                (cos * vx - sin * vy + bias_x + sigma * nx) as f32,
                (sin * vx + cos * vy + bias_y + sigma * ny) as f32,
                (vz + sigma * nz) as f32,
            ];
            sent.altitude_m = (f64::from(truth.altitude_m) + e.altitude_noise_sigma_m * na) as f32;
        }
        sent
    }
}

#[cfg(test)]
mod tests;
