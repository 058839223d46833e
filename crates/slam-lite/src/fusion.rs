//! The fusion filter: an extended Kalman filter over the body's world
//! position, world velocity and the yaw offset between the drone's own
//! heading reference and the marker's world frame, fed by Bebop 2 telemetry
//! (world velocity, altitude, attitude at ~5 Hz) and by vision poses (marker
//! or visual odometry). Contract: pure and deterministic — time is the
//! caller's `t_ns`, nothing reads a clock, the same calls give bit-identical
//! states. Time never runs backwards inside the filter: a sample stamped
//! before the filter's time is applied at the filter's time.
//!
//! State `x = [p_x, p_y, p_z, v_x, v_y, v_z, δ]` (world metres, m/s, rad).
//! The world yaw of the body is `ψ = ψ_tel + δ`, where `ψ_tel` is the newest
//! telemetry yaw turned on at the rate between the two newest samples (0
//! before any telemetry), with a variance that grows with the sample's age;
//! so a vision yaw measures δ and the
//! telemetry velocity (in the drone's heading frame) is `R_z(−δ) v`. Roll and
//! pitch are not estimated: they come from the newest telemetry, or from the
//! newest vision pose while no telemetry has arrived.
//!
//! Telemetry fields carry their own times; each is measured only when its
//! time has moved on (a field held from an earlier sample is not new).
//!
//! Process model: horizontally, while the telemetry attitude is fresh, the
//! acceleration its tilt asks for minus the airframe's drag
//! (`g·tan(tilt) − drag_per_s·v`); otherwise, and vertically, constant
//! velocity; white acceleration noise of spectral density
//! `accel_noise_m_s2²` on top, δ a random walk. Beside the state,
//! the filter integrates the telemetry's own velocity ([`DeadReckoning`]),
//! which no vision measurement moves, for the tracker to check VO's motion
//! against.

use nalgebra::{SMatrix, SVector, UnitQuaternion, Vector3};

type State = SVector<f64, 7>;
type Cov = SMatrix<f64, 7, 7>;

const NS_PER_S: f64 = 1e9;
/// The state index of δ, the heading offset.
const HEADING_OFFSET: usize = 6;

/// A first estimate of δ is unknown within ±π.
const INITIAL_YAW_OFFSET_VAR_RAD2: f64 = std::f64::consts::PI * std::f64::consts::PI;
/// The telemetry yaw is turned on at its last rate for at most this long,
/// and a rate is only taken from samples at most this far apart, s.
const MAX_YAW_EXTRAPOLATION_S: f64 = 0.6;
/// A rate beyond this between two samples is taken as this (the Bebop 2's
/// rotation speed setting tops out at 200°/s), rad/s.
const MAX_YAW_RATE_RAD_S: f64 = 3.5;
/// How much older a telemetry sample may be than its stamp: the Bebop's
/// attitude carries no time, so it is stamped on arrival, s.
const TELEMETRY_STAMP_LAG_S: f64 = 0.1;
/// A telemetry sample this old still gives the dead reckoning its velocity
/// at `telemetry_velocity_sigma_m_s`; beyond it the acceleration noise
/// counts too, s.
const DEAD_RECKONING_FRESH_S: f64 = 0.4;
/// The most a drone accelerates horizontally, m/s²: the Bebop 2 at its
/// default 15° maximum tilt gives g·tan 15° ≈ 2.6. Between two velocity
/// samples the dead reckoning cannot see a change of speed faster than it.
const MAX_HORIZONTAL_ACCEL_M_S2: f64 = 3.0;
/// The Bebop sends its speed at 5 Hz: a sample's own noise is held this
/// long in the dead reckoning, s.
const TELEMETRY_INTERVAL_S: f64 = 0.2;
/// Before any position measurement the filter knows nothing of where it is.
const INITIAL_POSITION_VAR_M2: f64 = 100.0;
const INITIAL_VELOCITY_VAR_M2_S2: f64 = 4.0;

/// Noise figures of the filter (all standard deviations), and the one
/// airframe figure its prediction needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusionNoise {
    pub accel_noise_m_s2: f64,
    /// The airframe's linear drag, 1/s: while the telemetry's attitude is
    /// fresh the horizontal acceleration is `g·tan(tilt) − drag·v`.
    pub drag_per_s: f64,
    pub yaw_offset_noise_rad_s: f64,
    /// Each velocity sample's own noise, m/s.
    pub telemetry_velocity_sigma_m_s: f64,
    /// The part of the velocity's error that persists from sample to
    /// sample (the drone's optical-flow bias), m/s: the dead reckoning's
    /// error grows by it per second.
    pub telemetry_velocity_bias_m_s: f64,
    pub telemetry_altitude_sigma_m: f64,
    pub telemetry_attitude_sigma_rad: f64,
    /// How far the telemetry yaw's rate may change from one sample to the
    /// next, unmodelled, rad/s: the turned-on yaw's error grows by it times
    /// the sample's age (see `telemetry_yaw_var_rad2`).
    pub telemetry_yaw_rate_sigma_rad_s: f64,
}

/// One telemetry sample as the filter uses it (already checked finite).
/// Its attitude, velocity and altitude each carry the time they arrived
/// (the Bebop sends them apart, and loss holds one while another is new):
/// the filter takes each only when its time has moved on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetrySample {
    /// When the newest field arrived.
    pub t_ns: u64,
    pub attitude_t_ns: u64,
    pub velocity_t_ns: u64,
    pub altitude_t_ns: u64,
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub yaw_rad: f64,
    /// In the drone's own heading frame (x along its yaw-zero direction, z up).
    pub velocity_m_s: Vector3<f64>,
    /// Height above take-off, which the world frame puts at z = 0 (the floor).
    pub altitude_m: f64,
}

/// A vision pose of the body with its standard deviations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionMeasurement {
    pub position_m: Vector3<f64>,
    pub rotation: UnitQuaternion<f64>,
    pub position_sigma_m: f64,
    pub yaw_sigma_rad: f64,
}

/// The marker seen as a landmark: where its centre lies from the body, in
/// the body's level frame (the body frame turned by the telemetry's roll
/// and pitch: x forward and level, z up), with the covariance of that
/// offset. A far marker's offset (its centre's bearing and range) is far
/// better known than its rotation, from which a full marker pose takes the
/// body's position: there a yaw error of θ moves the body by θ times the
/// range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerLandmark {
    /// The marker's centre in the world, m.
    pub marker_world_m: Vector3<f64>,
    /// The marker's centre from the body, level frame, m.
    pub marker_from_body_level_m: Vector3<f64>,
    /// Covariance of `marker_from_body_level_m`, m².
    pub offset_covariance_m2: SMatrix<f64, 3, 3>,
}

/// What [`FusionFilter::update_vision_gated`] did with a vision pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionUpdate {
    /// Normalised innovation squared against the prediction (∞ when the
    /// innovation covariance could not be inverted).
    pub nis: f64,
    pub applied: bool,
}

/// The telemetry's own dead reckoning, which no vision measurement moves:
/// the newest telemetry velocity, turned into the world by δ, integrated
/// over the filter's predictions. Two of them, taken at two times, give the
/// path the telemetry says the drone flew in between, to check a vision
/// source's motion against (see `PoseTracker`'s VO motion check).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeadReckoning {
    /// The integrated displacement, m (from wherever the filter started).
    pub displacement_m: Vector3<f64>,
    /// The correlated part of its error, m, which adds up linearly: the
    /// velocity's bias (`telemetry_velocity_bias_m_s` per second), plus the
    /// acceleration noise times a lost sample's age.
    pub sigma_m: f64,
    /// The white part of its error, m²: each sample's own noise
    /// (`telemetry_velocity_sigma_m_s`) held for a sample interval, so it
    /// grows with the square root of the time.
    pub white_variance_m2: f64,
    /// The newest sample's velocity in the world, m/s, and how old that
    /// sample was at the filter's time, s.
    pub velocity_m_s: Vector3<f64>,
    pub sample_age_s: f64,
}

impl DeadReckoning {
    /// The standard deviation of the horizontal path from `from` to
    /// `self` (per axis): the growth of its correlated and white errors, a
    /// heading error of `heading_sigma_rad` turning the path, the lag of a
    /// held, late-stamped sample behind a change of velocity — a sample is
    /// `TELEMETRY_STAMP_LAG_S` older than its stamp and is held up to its
    /// age, so the path lags the true one by about that time times the
    /// velocity change in between — and, at each end, a change since the
    /// newest sample that no sample has shown yet (at most
    /// `MAX_HORIZONTAL_ACCEL_M_S2` over that time).
    pub fn horizontal_sigma_since_m(&self, from: &DeadReckoning, heading_sigma_rad: f64) -> f64 {
        let lag_s = TELEMETRY_STAMP_LAG_S + self.sample_age_s.max(from.sample_age_s);
        let change_m_s = self.velocity_m_s - from.velocity_m_s;
        let lag_m = lag_s * change_m_s.x.hypot(change_m_s.y);
        let path_m = self.displacement_m - from.displacement_m;
        let turned_m = heading_sigma_rad * path_m.x.hypot(path_m.y);
        // At each end the velocity may have changed since its sample, unseen.
        let unseen_m = |d: &DeadReckoning| {
            0.5 * MAX_HORIZONTAL_ACCEL_M_S2 * (TELEMETRY_STAMP_LAG_S + d.sample_age_s).powi(2)
        };
        ((self.sigma_m - from.sigma_m).powi(2)
            + (self.white_variance_m2 - from.white_variance_m2).max(0.0)
            + lag_m * lag_m
            + turned_m * turned_m
            + unseen_m(self).powi(2)
            + unseen_m(from).powi(2))
        .sqrt()
    }
}

/// The filter.
#[derive(Debug, Clone)]
pub struct FusionFilter {
    noise: FusionNoise,
    t_ns: Option<u64>,
    x: State,
    p: Cov,
    /// Newest telemetry attitude, if any.
    telemetry: Option<TelemetrySample>,
    /// The telemetry yaw's rate between the two newest samples, rad/s.
    telemetry_yaw_rate_rad_s: f64,
    /// Roll and pitch of the newest vision pose, used until telemetry arrives.
    vision_roll_pitch_rad: Option<(f64, f64)>,
    /// Whether a position measurement has been applied yet.
    has_position: bool,
    dead_reckoning: DeadReckoning,
}

impl FusionFilter {
    pub fn new(noise: FusionNoise) -> Self {
        let mut p = Cov::zeros();
        for i in 0..3 {
            p[(i, i)] = INITIAL_POSITION_VAR_M2;
            p[(i + 3, i + 3)] = INITIAL_VELOCITY_VAR_M2_S2;
        }
        p[(6, 6)] = INITIAL_YAW_OFFSET_VAR_RAD2;
        FusionFilter {
            noise,
            t_ns: None,
            x: State::zeros(),
            p,
            telemetry: None,
            telemetry_yaw_rate_rad_s: 0.0,
            vision_roll_pitch_rad: None,
            has_position: false,
            dead_reckoning: DeadReckoning::default(),
        }
    }

    /// Whether any vision pose has anchored the position yet.
    pub fn has_position(&self) -> bool {
        self.has_position
    }

    /// Advances the state to `t_ns` (no-op for an earlier time).
    pub fn predict(&mut self, t_ns: u64) {
        let Some(from_ns) = self.t_ns else {
            self.t_ns = Some(t_ns);
            return;
        };
        if t_ns <= from_ns {
            return;
        }
        let dt = (t_ns - from_ns) as f64 / NS_PER_S;
        self.t_ns = Some(t_ns);
        if let Some(sample) = self.telemetry {
            let world_velocity_m_s = self.world_from_heading() * sample.velocity_m_s;
            // Samples come every 0.2 s; one older than two of those (lost
            // ones) may be a manoeuvre behind: its age beyond that counts.
            let stale_s = (from_ns.saturating_sub(sample.velocity_t_ns) as f64 / NS_PER_S
                + 0.5 * dt
                - DEAD_RECKONING_FRESH_S)
                .clamp(0.0, 1.0);
            let d = &mut self.dead_reckoning;
            d.velocity_m_s = world_velocity_m_s;
            d.sample_age_s = t_ns.saturating_sub(sample.velocity_t_ns) as f64 / NS_PER_S;
            d.displacement_m += world_velocity_m_s * dt;
            d.sigma_m += (self.noise.telemetry_velocity_bias_m_s
                + self.noise.accel_noise_m_s2 * stale_s)
                * dt;
            d.white_variance_m2 +=
                self.noise.telemetry_velocity_sigma_m_s.powi(2) * TELEMETRY_INTERVAL_S * dt;
        }
        let mut f = Cov::identity();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
        }
        let mut input = State::zeros();
        if let Some(accel_m_s2) = self.tilt_acceleration_m_s2(from_ns) {
            // Exact over dt for v̇ = a − k·v (a held): the attitude says where
            // the drone accelerates between velocity samples, which the
            // Bebop sends at 5 Hz and a lossy link thins out.
            let k = self.noise.drag_per_s;
            let decay = (-k * dt).exp();
            let gain_s = (1.0 - decay) / k;
            for i in 0..2 {
                f[(i, i + 3)] = gain_s;
                f[(i + 3, i + 3)] = decay;
                input[i] = accel_m_s2[i] / k * (dt - gain_s);
                input[i + 3] = accel_m_s2[i] * gain_s;
            }
        }
        self.x = f * self.x + input;
        // Discrete white-acceleration noise per axis: q·[dt³/3 dt²/2; dt²/2 dt].
        let q_a = self.noise.accel_noise_m_s2.powi(2);
        let mut q = Cov::zeros();
        for i in 0..3 {
            q[(i, i)] = q_a * dt.powi(3) / 3.0;
            q[(i, i + 3)] = q_a * dt.powi(2) / 2.0;
            q[(i + 3, i)] = q_a * dt.powi(2) / 2.0;
            q[(i + 3, i + 3)] = q_a * dt;
        }
        q[(6, 6)] = self.noise.yaw_offset_noise_rad_s.powi(2) * dt;
        self.p = f * self.p * f.transpose() + q;
    }

    /// Applies one telemetry sample: its velocity and altitude, and keeps
    /// its attitude for the output.
    pub fn update_telemetry(&mut self, sample: &TelemetrySample) {
        self.predict(sample.t_ns);
        let previous = self.telemetry;
        let is_new = |time: fn(&TelemetrySample) -> u64| {
            previous.is_none_or(|previous| time(sample) > time(&previous))
        };
        let attitude_is_new = is_new(|t| t.attitude_t_ns);
        let velocity_is_new = is_new(|t| t.velocity_t_ns);
        let altitude_is_new = is_new(|t| t.altitude_t_ns);
        // δ is the constant offset between the two heading references, so a
        // new telemetry yaw turns ψ with it and leaves δ alone. But before
        // the first one the telemetry yaw counted as 0, so a vision yaw put
        // the whole world yaw into δ: the first sample's yaw comes out of δ
        // again, or ψ would jump by it (on the emulator a take-off fix
        // before any telemetry left the heading 90° off, and the wall
        // marker then placed the drone 7 m to its side).
        if previous.is_none() && self.vision_roll_pitch_rad.is_some() {
            self.x[6] = wrap_angle(self.x[6] - sample.yaw_rad);
        }
        if attitude_is_new {
            self.telemetry_yaw_rate_rad_s = match previous {
                Some(previous) => {
                    let dt_s = (sample.attitude_t_ns - previous.attitude_t_ns) as f64 / NS_PER_S;
                    if dt_s <= MAX_YAW_EXTRAPOLATION_S {
                        (wrap_angle(sample.yaw_rad - previous.yaw_rad) / dt_s)
                            .clamp(-MAX_YAW_RATE_RAD_S, MAX_YAW_RATE_RAD_S)
                    } else {
                        0.0
                    }
                }
                None => 0.0,
            };
        }
        // A held field keeps its own time, so its age stays honest.
        self.telemetry = Some(*sample);
        if velocity_is_new {
            self.update_telemetry_velocity(sample);
        }
        if altitude_is_new {
            self.update_telemetry_altitude(sample);
        }
    }

    /// The velocity measurement, `sample_age` older than the filter: its
    /// noise grows by the acceleration noise over that age (the state has
    /// no acceleration to take it back with).
    fn update_telemetry_velocity(&mut self, sample: &TelemetrySample) {
        let age_s = self
            .t_ns
            .map_or(0, |t| t.saturating_sub(sample.velocity_t_ns)) as f64
            / NS_PER_S;
        self.dead_reckoning.velocity_m_s = self.world_from_heading() * sample.velocity_m_s;
        self.dead_reckoning.sample_age_s = age_s;
        let (s, c) = self.x[6].sin_cos();
        let (vx, vy) = (self.x[3], self.x[4]);
        // h(x) = R_z(−δ) v
        let predicted = Vector3::new(c * vx + s * vy, -s * vx + c * vy, self.x[5]);
        let mut h = SMatrix::<f64, 3, 7>::zeros();
        h[(0, 3)] = c;
        h[(0, 4)] = s;
        h[(1, 3)] = -s;
        h[(1, 4)] = c;
        h[(2, 5)] = 1.0;
        h[(0, 6)] = -s * vx + c * vy;
        h[(1, 6)] = -c * vx - s * vy;
        let r = SMatrix::<f64, 3, 3>::identity()
            * (self.noise.telemetry_velocity_sigma_m_s.powi(2)
                + self.noise.accel_noise_m_s2.powi(2) * age_s);
        self.update(sample.velocity_m_s - predicted, &h, &r);
    }

    /// The altitude measurement, taken back to its own time along the
    /// filter's vertical velocity: `h(x) = p_z − v_z·age`.
    fn update_telemetry_altitude(&mut self, sample: &TelemetrySample) {
        let age_s = self
            .t_ns
            .map_or(0, |t| t.saturating_sub(sample.altitude_t_ns)) as f64
            / NS_PER_S;
        let mut h_alt = SMatrix::<f64, 1, 7>::zeros();
        h_alt[(0, 2)] = 1.0;
        h_alt[(0, 5)] = -age_s;
        let r_alt = SMatrix::<f64, 1, 1>::new(self.noise.telemetry_altitude_sigma_m.powi(2));
        let innovation =
            SVector::<f64, 1>::new(sample.altitude_m - (self.x[2] - self.x[5] * age_s));
        self.update(innovation, &h_alt, &r_alt);
    }

    /// Applies a vision pose of the body at `t_ns`.
    pub fn update_vision(&mut self, t_ns: u64, vision: &VisionMeasurement) {
        self.update_vision_gated(t_ns, vision, f64::INFINITY);
    }

    /// Applies a vision pose of the body at `t_ns` unless its normalised
    /// innovation squared (position, 3 degrees of freedom) against
    /// the prediction is above `gate_chi2`; returns that NIS and whether the
    /// pose was applied. A pose before any position is always applied.
    pub fn update_vision_gated(
        &mut self,
        t_ns: u64,
        vision: &VisionMeasurement,
        gate_chi2: f64,
    ) -> VisionUpdate {
        self.predict(t_ns);
        let (roll, pitch, yaw) = vision.rotation.euler_angles();
        let reference_yaw = self.telemetry_yaw_rad();
        let mut h = SMatrix::<f64, 4, 7>::zeros();
        for i in 0..3 {
            h[(i, i)] = 1.0;
        }
        h[(3, 6)] = 1.0;
        let mut r = SMatrix::<f64, 4, 4>::identity() * vision.position_sigma_m.powi(2);
        // The yaw measures δ against the telemetry's (turned-on) yaw: both err.
        r[(3, 3)] = vision.yaw_sigma_rad.powi(2) + self.telemetry_yaw_var_rad2();
        let innovation = SVector::<f64, 4>::new(
            vision.position_m.x - self.x[0],
            vision.position_m.y - self.x[1],
            vision.position_m.z - self.x[2],
            wrap_angle(yaw - reference_yaw - self.x[6]),
        );
        // The gate looks at position only: without telemetry the filter does
        // not model yaw rate, so a turning drone's yaw innovation is large
        // even for a good pose.
        let s_position = self.p.fixed_view::<3, 3>(0, 0) + r.fixed_view::<3, 3>(0, 0);
        let position_innovation = innovation.fixed_rows::<3>(0);
        let nis = s_position.try_inverse().map_or(f64::INFINITY, |s_inv| {
            (position_innovation.transpose() * s_inv * position_innovation)[0]
        });
        let applied = !self.has_position || nis <= gate_chi2;
        if applied {
            self.vision_roll_pitch_rad = Some((roll, pitch));
            self.update(innovation, &h, &r);
            self.has_position = true;
        }
        VisionUpdate { nis, applied }
    }

    /// Applies a vision position (isotropic noise `sigma_m`) at `t_ns`
    /// without its rotation, unless its NIS against the prediction is above
    /// `gate_chi2`: for visual odometry while telemetry gives the heading —
    /// the drone's own yaw is far steadier than a VO map's, and a VO yaw
    /// error pulled into δ would turn every telemetry velocity after it.
    pub fn update_position_gated(
        &mut self,
        t_ns: u64,
        position_m: &Vector3<f64>,
        sigma_m: f64,
        gate_chi2: f64,
    ) -> VisionUpdate {
        self.predict(t_ns);
        let nis = self.position_nis(position_m, sigma_m);
        let applied = !self.has_position || nis <= gate_chi2;
        if applied {
            let mut h = SMatrix::<f64, 3, 7>::zeros();
            for i in 0..3 {
                h[(i, i)] = 1.0;
            }
            let r = SMatrix::<f64, 3, 3>::identity() * sigma_m.powi(2);
            let innovation = position_m - self.position_m();
            self.update(innovation, &h, &r);
            self.has_position = true;
        }
        VisionUpdate { nis, applied }
    }

    /// Applies a marker seen as a landmark at `t_ns`: h(x) = R_z(ψ)ᵀ(m − p)
    /// with ψ = ψ_tel + δ, a measurement of the position only. The heading
    /// is not moved by it (a "consider" state, [`Self::update_considering`]):
    /// a landmark's bearing error, explained as a heading error, would turn
    /// every telemetry velocity after it, and the controller's corrections on
    /// such an estimate fly the drone away (a lossy emulator flight went 4 m
    /// past the fence that way); δ is learnt from marker poses. But δ's
    /// uncertainty is in the Jacobian (J = ∂h/∂δ) and so in the covariance:
    /// δ is a bias, the same at every landmark, and added to each update's
    /// noise as if new each time it was averaged away — five-people on
    /// slam-lite's pose flew 0.2–0.38 m off across the room at a claimed
    /// 0.08 m (42 % of its poses beyond 3 sigma) on a heading 3° off, seen
    /// through the wall marker 6 m away. The telemetry yaw's own
    /// (per-sample) error stays in the noise. Refused when its NIS (3 dof) against the
    /// prediction is above `gate_chi2`. Needs telemetry (the level frame is
    /// the telemetry's roll and pitch).
    pub fn update_marker_landmark_gated(
        &mut self,
        t_ns: u64,
        landmark: &MarkerLandmark,
        gate_chi2: f64,
    ) -> VisionUpdate {
        self.predict(t_ns);
        let psi = self.telemetry_yaw_rad() + self.x[6];
        let (s, c) = psi.sin_cos();
        let offset_world = landmark.marker_world_m - self.position_m();
        let (ox, oy) = (offset_world.x, offset_world.y);
        // R_z(ψ)ᵀ·o and its derivatives by p and δ.
        let predicted = Vector3::new(c * ox + s * oy, -s * ox + c * oy, offset_world.z);
        let mut h = SMatrix::<f64, 3, 7>::zeros();
        h[(0, 0)] = -c;
        h[(0, 1)] = -s;
        h[(1, 0)] = s;
        h[(1, 1)] = -c;
        h[(2, 2)] = -1.0;
        let by_heading = Vector3::new(-s * ox + c * oy, -c * ox - s * oy, 0.0);
        h[(0, 6)] = by_heading.x;
        h[(1, 6)] = by_heading.y;
        let r = landmark.offset_covariance_m2
            + by_heading * by_heading.transpose() * self.telemetry_yaw_var_rad2();
        let innovation = landmark.marker_from_body_level_m - predicted;
        let s_innovation = h * self.p * h.transpose() + r;
        let nis = s_innovation.try_inverse().map_or(f64::INFINITY, |s_inv| {
            (innovation.transpose() * s_inv * innovation)[0]
        });
        let applied = !self.has_position || nis <= gate_chi2;
        if applied {
            self.update_considering(innovation, &h, &r, HEADING_OFFSET);
            self.has_position = true;
        }
        VisionUpdate { nis, applied }
    }

    /// The telemetry's yaw at the filter's time: the newest sample's, turned
    /// on at the rate between the two newest for at most
    /// [`MAX_YAW_EXTRAPOLATION_S`] (0 before any telemetry). Samples come at
    /// 5 Hz, fewer under loss: held, a drone turning at 15°/s was 3–6° off
    /// by the next one, and a marker 6.6 m away put it 0.47 m off.
    fn telemetry_yaw_rad(&self) -> f64 {
        self.telemetry
            .zip(self.telemetry_turn_s())
            .map_or(0.0, |(sample, turn_s)| {
                sample.yaw_rad + self.telemetry_yaw_rate_rad_s * turn_s
            })
    }

    /// How long the newest telemetry sample's yaw is turned on at the
    /// filter's time, s: its age, at most [`MAX_YAW_EXTRAPOLATION_S`]
    /// (`None` before any telemetry).
    fn telemetry_turn_s(&self) -> Option<f64> {
        let sample = self.telemetry?;
        Some(
            self.t_ns
                .map_or(0.0, |t| {
                    t.saturating_sub(sample.attitude_t_ns) as f64 / NS_PER_S
                })
                .min(MAX_YAW_EXTRAPOLATION_S),
        )
    }

    /// The variance of [`Self::telemetry_yaw_rad`], rad²: the attitude's
    /// noise, and the turned-on part's error, which grows with the age of
    /// the sample by `telemetry_yaw_rate_sigma_rad_s` and by half the rate
    /// (a rate from two samples is itself that far off in a turn that
    /// starts or ends), the age counted from [`TELEMETRY_STAMP_LAG_S`]
    /// before the stamp since a sample stamped on arrival is that much
    /// older. Without it a marker fix seen in a turn taught δ the held
    /// yaw's error (5° at 0.5° of sigma), and every far landmark after it
    /// put the drone 0.3 m off at over 3 sigmas.
    fn telemetry_yaw_var_rad2(&self) -> f64 {
        let Some(turn_s) = self.telemetry_turn_s() else {
            return 0.0;
        };
        let age_s = turn_s + TELEMETRY_STAMP_LAG_S;
        let turned_sigma_rad = age_s
            * (self.noise.telemetry_yaw_rate_sigma_rad_s
                + 0.5 * self.telemetry_yaw_rate_rad_s.abs());
        self.noise.telemetry_attitude_sigma_rad.powi(2) + turned_sigma_rad.powi(2)
    }

    /// The horizontal world acceleration the telemetry's attitude (at most
    /// [`MAX_YAW_EXTRAPOLATION_S`] old at `t_ns`) asks of the airframe, m/s²:
    /// forward `g·tan(−pitch)`, left `−g·tan(roll)`, turned by the world yaw.
    /// `None` without a fresh attitude: the model is then constant velocity.
    /// (δ's effect on it is left out of the Jacobian: at a tilt of 15° a yaw
    /// error of 0.1 rad moves the acceleration by 0.26 m/s².)
    fn tilt_acceleration_m_s2(&self, t_ns: u64) -> Option<[f64; 2]> {
        const GRAVITY_M_S2: f64 = 9.81;
        let sample = self.telemetry?;
        let age_s = t_ns.saturating_sub(sample.attitude_t_ns) as f64 / NS_PER_S;
        if age_s > MAX_YAW_EXTRAPOLATION_S || self.noise.drag_per_s <= 0.0 {
            return None;
        }
        let forward = -GRAVITY_M_S2 * sample.pitch_rad.tan();
        let left = -GRAVITY_M_S2 * sample.roll_rad.tan();
        let (s, c) = (self.telemetry_yaw_rad() + self.x[6]).sin_cos();
        Some([c * forward - s * left, s * forward + c * left])
    }

    /// The body's rotation by the telemetry's roll and pitch alone (body →
    /// level frame), once telemetry has come.
    pub fn level_from_body(&self) -> Option<UnitQuaternion<f64>> {
        self.telemetry
            .map(|t| UnitQuaternion::from_euler_angles(t.roll_rad, -t.pitch_rad, 0.0))
    }

    /// The yaw offset's standard deviation, rad.
    pub fn yaw_offset_sigma_rad(&self) -> f64 {
        self.p[(6, 6)].sqrt()
    }

    /// Raises the position variances to at least `variance_m2` each (for a
    /// source whose errors are correlated over time, which repeated updates
    /// would otherwise average away). Raising a diagonal keeps P positive
    /// semi-definite.
    pub fn floor_position_variance(&mut self, variance_m2: f64) {
        if !(variance_m2.is_finite() && variance_m2 > 0.0) {
            return;
        }
        for i in 0..3 {
            self.p[(i, i)] = self.p[(i, i)].max(variance_m2);
        }
    }

    /// Puts the horizontal position at `position_m` (x, y) with standard
    /// deviation `sigma_m` on each axis, forgetting what the filter knew of
    /// it: for when the measurements that placed it are found wrong (a VO
    /// map whose motion left the telemetry's), so their pull must go too.
    /// Height, velocity and δ are kept; their correlation with x and y is
    /// dropped. A non-finite or non-positive `sigma_m` changes nothing.
    pub fn reset_horizontal_position(&mut self, position_m: [f64; 2], sigma_m: f64) {
        if !(sigma_m.is_finite() && sigma_m > 0.0 && position_m.iter().all(|v| v.is_finite())) {
            return;
        }
        for (i, &value_m) in position_m.iter().enumerate() {
            self.x[i] = value_m;
            for j in 0..7 {
                self.p[(i, j)] = 0.0;
                self.p[(j, i)] = 0.0;
            }
            self.p[(i, i)] = sigma_m * sigma_m;
        }
    }

    /// The normalised innovation squared of a position measurement with
    /// isotropic noise `sigma_m` against the current state (no prediction;
    /// ∞ when it cannot be computed).
    pub fn position_nis(&self, position_m: &Vector3<f64>, sigma_m: f64) -> f64 {
        let s =
            self.p.fixed_view::<3, 3>(0, 0) + SMatrix::<f64, 3, 3>::identity() * sigma_m.powi(2);
        let innovation = position_m - self.position_m();
        s.try_inverse().map_or(f64::INFINITY, |s_inv| {
            (innovation.transpose() * s_inv * innovation)[0]
        })
    }

    /// The turn from the drone's own heading frame into the world (δ).
    fn world_from_heading(&self) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.x[6])
    }

    /// The telemetry's dead reckoning up to the filter's time.
    pub fn dead_reckoning(&self) -> DeadReckoning {
        self.dead_reckoning
    }

    /// Whether telemetry (the drone's own attitude) has arrived.
    pub fn has_telemetry(&self) -> bool {
        self.telemetry.is_some()
    }

    /// The filter's time, once it has one.
    pub fn t_ns(&self) -> Option<u64> {
        self.t_ns
    }

    /// The largest position standard deviation (x, y or z), m.
    pub fn position_sigma_m(&self) -> f64 {
        self.p[(0, 0)]
            .max(self.p[(1, 1)])
            .max(self.p[(2, 2)])
            .sqrt()
    }

    fn update<const M: usize>(
        &mut self,
        innovation: SVector<f64, M>,
        h: &SMatrix<f64, M, 7>,
        r: &SMatrix<f64, M, M>,
    ) {
        let s = h * self.p * h.transpose() + r;
        // S is a covariance plus a positive-definite R, so it is invertible;
        // a non-invertible S can only come from non-finite input, which the
        // tracker rejects before it gets here — skip such an update.
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k = self.p * h.transpose() * s_inv;
        self.x += k * innovation;
        self.x[6] = wrap_angle(self.x[6]);
        // Joseph form keeps P symmetric and positive semi-definite.
        let i_kh = Cov::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
    }

    /// [`Self::update`] with state `consider` left where it is (a Schmidt
    /// "consider" update): its gain row is zero, so the measurement never
    /// moves it, while its variance and correlations still shape the other
    /// states' gain and, through the Joseph form (exact for any gain), the
    /// covariance.
    fn update_considering<const M: usize>(
        &mut self,
        innovation: SVector<f64, M>,
        h: &SMatrix<f64, M, 7>,
        r: &SMatrix<f64, M, M>,
        consider: usize,
    ) {
        let s = h * self.p * h.transpose() + r;
        // As in `update`: only non-finite input makes S singular.
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let mut k = self.p * h.transpose() * s_inv;
        k.row_mut(consider).fill(0.0);
        self.x += k * innovation;
        let i_kh = Cov::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
    }

    pub fn position_m(&self) -> Vector3<f64> {
        Vector3::new(self.x[0], self.x[1], self.x[2])
    }

    pub fn velocity_m_s(&self) -> Vector3<f64> {
        Vector3::new(self.x[3], self.x[4], self.x[5])
    }

    /// The body's world rotation: roll and pitch from telemetry (or the last
    /// vision pose), yaw ψ_tel + δ. Body frame x forward, y left, z up;
    /// roll + is right wing down (about +x) and pitch + is nose up, which is a
    /// negative turn about the body's +y (left) axis.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        let yaw = wrap_angle(self.telemetry_yaw_rad() + self.x[6]);
        let (roll, pitch) = match (self.telemetry, self.vision_roll_pitch_rad) {
            (Some(t), _) => (t.roll_rad, -t.pitch_rad),
            (None, Some(rp)) => rp,
            (None, None) => (0.0, 0.0),
        };
        UnitQuaternion::from_euler_angles(roll, pitch, yaw)
    }

    /// Covariance diagonal: x, y, z (m²), roll, pitch, yaw (rad²).
    pub fn covariance_diag(&self, attitude_var_rad2: f64) -> [f64; 6] {
        let yaw_var = self.p[(6, 6)] + self.telemetry_yaw_var_rad2();
        let roll_pitch_var = if self.telemetry.is_some() {
            self.noise.telemetry_attitude_sigma_rad.powi(2)
        } else {
            attitude_var_rad2
        };
        [
            self.p[(0, 0)],
            self.p[(1, 1)],
            self.p[(2, 2)],
            roll_pitch_var,
            roll_pitch_var,
            yaw_var,
        ]
    }
}

/// The angle in (−π, π].
pub(crate) fn wrap_angle(angle_rad: f64) -> f64 {
    let wrapped = angle_rad.rem_euclid(std::f64::consts::TAU);
    if wrapped > std::f64::consts::PI {
        wrapped - std::f64::consts::TAU
    } else {
        wrapped
    }
}

#[cfg(test)]
mod tests;
