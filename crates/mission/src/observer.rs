//! The mission's state observer.
//!
//! Contract: [`Observer`] fuses the 30 Hz marker pose (position, yaw) with the
//! 5 Hz telemetry (velocity, attitude) and a prediction from the commanded
//! tilt and yaw rate through the documented dynamics model between telemetry
//! samples (the heading too: a late frame's heading is then known apart from
//! now's); the
//! control crate's controller flies on its estimate. A pose more than
//! [`FRESH_POSE_NS`] old at the tick it is blended in at is compared with
//! the estimate the observer held at the pose's time (its own past, kept
//! for [`HISTORY_TICKS`] ticks by [`Observer::remember`]), and the
//! difference corrects the estimate now and that past alike; a pose older
//! than that past is moved on by the estimated velocity for its age. The
//! simulator's poses, sampled within the tick, are used as they are. Pure.
//!
//! The telemetry's velocity is in the drone's own heading frame (the Bebop's
//! north-east-up from its magnetometer), which differs from the world (the
//! marker's) by a constant heading offset: the observer learns it, low-pass,
//! from each pose whose time is within [`HEADING_PAIR_NS`] of a telemetry
//! sample (world yaw minus the telemetry's yaw), and turns the telemetry
//! velocity by it. In the simulator the offset is 0 plus the pose's yaw noise.

use skyframe_msgs::link::{PilotCommand, Telemetry};

use crate::airframe::{DynamicsParams, wrap_angle};

/// A pose estimate as the marker-based localiser would give it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub t_ns: u64,
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
}

/// The mission's estimate of the drone's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimate {
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    pub yaw_rad: f64,
    /// Predicted tilts (forward, right), radians.
    pub tilt_rad: [f64; 2],
}

impl Estimate {
    pub fn speed_m_s(&self) -> f64 {
        let v = self.velocity_m_s;
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }
}

/// A pose and a telemetry sample this close in time pair for the heading
/// offset (the drone turns up to 100°/s, so a wider pair would measure its
/// turn).
pub const HEADING_PAIR_NS: u64 = 50_000_000;
/// Weight of one pair's offset against the learnt one.
const HEADING_GAIN: f64 = 0.05;
/// Poses at most this old when blended in are taken as current: the loop
/// ticks every 33 ms and the simulator's camera samples within a tick; the
/// Bebop's video poses are 150–250 ms old.
pub const FRESH_POSE_NS: u64 = 50_000_000;

/// How many ticks of its own past the observer keeps for late poses
/// (2.1 s at 30 Hz; the Bebop's video poses are 0.1–0.5 s old).
pub const HISTORY_TICKS: usize = 64;

/// Pose + telemetry + model prediction.
#[derive(Debug, Clone)]
pub struct Observer {
    model: DynamicsParams,
    estimate: Estimate,
    initialised: bool,
    /// Weight of a new pose sample against the prediction.
    pose_gain: f64,
    /// Where the predicted firmware hover hold began, while it holds.
    hover_anchor_m: Option<[f64; 2]>,
    /// World yaw minus telemetry yaw, once a pose and a sample have paired.
    heading_offset_rad: Option<f64>,
    /// The newest telemetry attitude's time and yaw.
    last_telemetry: Option<(u64, f64)>,
    /// The newest telemetry velocity's time.
    last_velocity_ns: Option<u64>,
    /// The estimate's position and yaw at the last ticks, oldest first.
    history: std::collections::VecDeque<(u64, [f64; 3], f64)>,
    /// The predicted yaw rate, rad/s, + counter-clockwise seen from above.
    yaw_rate_rad_s: f64,
}

impl Observer {
    pub fn new(model: DynamicsParams) -> Self {
        Self {
            model,
            estimate: Estimate::default(),
            initialised: false,
            pose_gain: 0.3,
            hover_anchor_m: None,
            heading_offset_rad: None,
            last_telemetry: None,
            last_velocity_ns: None,
            history: std::collections::VecDeque::with_capacity(HISTORY_TICKS),
            yaw_rate_rad_s: 0.0,
        }
    }

    /// Keeps the estimate as it is at `now_ns` (after the tick's
    /// prediction), for poses that arrive late.
    pub fn remember(&mut self, now_ns: u64) {
        // Before the first pose the estimate is no one's past.
        if !self.initialised
            || self
                .history
                .back()
                .is_some_and(|&(t_ns, ..)| t_ns >= now_ns)
        {
            return;
        }
        if self.history.len() == HISTORY_TICKS {
            self.history.pop_front();
        }
        let e = &self.estimate;
        self.history.push_back((now_ns, e.position_m, e.yaw_rad));
    }

    /// The position and yaw the estimate had at `t_ns` (what a late pose is
    /// compared with, and what a frame captured then was seen from): the
    /// remembered past, linear between ticks; the newest remembered after
    /// it; `None` before the remembered past (or before the first pose).
    pub fn position_and_yaw_at(&self, t_ns: u64) -> Option<([f64; 3], f64)> {
        let first = self.history.front()?;
        if t_ns < first.0 {
            return None;
        }
        let after = match self.history.iter().position(|&(t, ..)| t >= t_ns) {
            Some(0) => return Some((first.1, first.2)),
            Some(after) => after,
            None => return self.history.back().map(|&(_, p, yaw)| (p, yaw)),
        };
        let (t0, p0, yaw0) = self.history[after - 1];
        let (t1, p1, yaw1) = self.history[after];
        let a = (t_ns - t0) as f64 / (t1 - t0) as f64;
        Some((
            std::array::from_fn(|axis| p0[axis] + a * (p1[axis] - p0[axis])),
            yaw0 + a * wrap_angle(yaw1 - yaw0),
        ))
    }

    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    /// Whether a pose has set the estimate (before that it is the origin).
    pub fn is_initialised(&self) -> bool {
        self.initialised
    }

    /// Predicts `dt_s` ahead under `command`.
    pub fn predict(&mut self, command: PilotCommand, dt_s: f64) {
        let p = &self.model;
        let e = &mut self.estimate;
        let max_tilt = p.max_tilt_deg.to_radians();
        let (fwd_cmd, right_cmd) = if command.flag != 0 {
            (
                f64::from(command.pitch_pct) / 100.0 * max_tilt,
                f64::from(command.roll_pct) / 100.0 * max_tilt,
            )
        } else {
            // The firmware's hover hold, as the airframe model flies it.
            let anchor = *self
                .hover_anchor_m
                .get_or_insert([e.position_m[0], e.position_m[1]]);
            let drift = [e.position_m[0] - anchor[0], e.position_m[1] - anchor[1]];
            p.hover_hold_tilt_rad(e.yaw_rad, e.velocity_m_s, drift)
        };
        if command.flag != 0 {
            self.hover_anchor_m = None;
        }
        let lag = 1.0 - (-dt_s / p.tau_tilt_s).exp();
        e.tilt_rad[0] += (fwd_cmd - e.tilt_rad[0]) * lag;
        e.tilt_rad[1] += (right_cmd - e.tilt_rad[1]) * lag;
        let (sy, cy) = e.yaw_rad.sin_cos();
        let a_fwd = p.gravity_m_s2 * e.tilt_rad[0].tan();
        let a_left = -p.gravity_m_s2 * e.tilt_rad[1].tan();
        let ax = cy * a_fwd - sy * a_left - p.k_drag_per_s * e.velocity_m_s[0];
        let ay = sy * a_fwd + cy * a_left - p.k_drag_per_s * e.velocity_m_s[1];
        e.velocity_m_s[0] += ax * dt_s;
        e.velocity_m_s[1] += ay * dt_s;
        let vz_cmd = f64::from(command.gaz_pct) / 100.0 * p.max_vertical_speed_m_s;
        e.velocity_m_s[2] += (vz_cmd - e.velocity_m_s[2]) * (1.0 - (-dt_s / p.tau_z_s).exp());
        for axis in 0..3 {
            e.position_m[axis] += e.velocity_m_s[axis] * dt_s;
        }
        // The yaw rate follows the command through the airframe's lag (PCMD
        // yaw + is clockwise seen from above, the world yaw + is
        // counter-clockwise): without it the heading is the late pose's,
        // and a frame's capture heading cannot be told from now's.
        let yaw_rate_cmd_rad_s = -f64::from(command.yaw_pct.clamp(-100, 100)) / 100.0
            * p.max_rotation_speed_deg_s.to_radians();
        self.yaw_rate_rad_s +=
            (yaw_rate_cmd_rad_s - self.yaw_rate_rad_s) * (1.0 - (-dt_s / p.tau_yaw_s).exp());
        e.yaw_rad = wrap_angle(e.yaw_rad + self.yaw_rate_rad_s * dt_s);
    }

    /// The learnt heading offset (world yaw minus telemetry yaw), rad.
    pub fn heading_offset_rad(&self) -> Option<f64> {
        self.heading_offset_rad
    }

    /// Blends in a marker pose, taken at `pose.t_ns`, at `now_ns`: a pose
    /// from a frame some time ago is first moved on by the estimated
    /// velocity for that time. Blending it in as it was would hold the
    /// estimate that far behind the drone; with the Bebop's video a pose is
    /// 0.15–0.25 s old, and at 1 m/s the controller's corrections on the
    /// lagging estimate swung the drone ±0.45 m around home (emulator).
    pub fn update_pose(&mut self, pose: &PoseSample, now_ns: u64) {
        if let Some((t_ns, telemetry_yaw_rad)) = self.last_telemetry
            && pose.t_ns.abs_diff(t_ns) <= HEADING_PAIR_NS
        {
            let measured = wrap_angle(pose.yaw_rad - telemetry_yaw_rad);
            self.heading_offset_rad = Some(match self.heading_offset_rad {
                None => measured,
                Some(offset) => wrap_angle(offset + HEADING_GAIN * wrap_angle(measured - offset)),
            });
        }
        let e = &mut self.estimate;
        if !self.initialised {
            e.position_m = pose.position_m;
            e.yaw_rad = pose.yaw_rad;
            self.initialised = true;
            return;
        }
        let k = self.pose_gain;
        let age_ns = now_ns.saturating_sub(pose.t_ns);
        if age_ns > FRESH_POSE_NS
            && let Some((then_m, then_yaw_rad)) = self.position_and_yaw_at(pose.t_ns)
        {
            // The estimate was off by this much at the pose's time, and
            // (the model being linear in the position) is still: correct
            // the past as well, or the next late pose is compared with an
            // uncorrected past and the correction counted twice.
            let correction_m: [f64; 3] =
                std::array::from_fn(|axis| k * (pose.position_m[axis] - then_m[axis]));
            let correction_rad = k * wrap_angle(pose.yaw_rad - then_yaw_rad);
            let e = &mut self.estimate;
            let past = self.history.iter_mut().map(|(_, p, yaw)| (p, yaw));
            for (position_m, yaw_rad) in
                std::iter::once((&mut e.position_m, &mut e.yaw_rad)).chain(past)
            {
                for (value_m, by_m) in position_m.iter_mut().zip(correction_m) {
                    *value_m += by_m;
                }
                *yaw_rad = wrap_angle(*yaw_rad + correction_rad);
            }
            return;
        }
        let e = &mut self.estimate;
        let age_s = age_ns as f64 * 1e-9;
        for axis in 0..3 {
            // A pose within a tick and a half (the simulator's, sampled with
            // the tick's camera frame) is used exactly as it is.
            let now_m = if age_ns > FRESH_POSE_NS {
                pose.position_m[axis] + e.velocity_m_s[axis] * age_s
            } else {
                pose.position_m[axis]
            };
            e.position_m[axis] += k * (now_m - e.position_m[axis]);
        }
        e.yaw_rad += k * wrap_angle(pose.yaw_rad - e.yaw_rad);
    }

    /// Takes velocity (turned into the world by the heading offset, once
    /// known) and attitude from a telemetry sample, each only when it is
    /// newer than the last one taken: a sample whose velocity was held
    /// from an earlier one (its own message lost) leaves the predicted
    /// velocity alone. Taking the held value as new pinned the estimate to
    /// a velocity 0.6 s old while the drone sped up to 1 m/s, and the
    /// controller flew it 0.135 m past the fence (emulator, 20 % loss).
    pub fn update_telemetry(&mut self, telemetry: &Telemetry) {
        let attitude_is_new = self
            .last_telemetry
            .is_none_or(|(t_ns, _)| telemetry.attitude_t_ns > t_ns);
        if attitude_is_new {
            self.last_telemetry = Some((telemetry.attitude_t_ns, f64::from(telemetry.yaw_rad)));
            self.estimate.tilt_rad = [
                -f64::from(telemetry.pitch_rad),
                f64::from(telemetry.roll_rad),
            ];
        }
        if self
            .last_velocity_ns
            .is_none_or(|t_ns| telemetry.velocity_t_ns > t_ns)
        {
            self.last_velocity_ns = Some(telemetry.velocity_t_ns);
            let [vx, vy, vz] = telemetry.velocity_world_m_s.map(f64::from);
            let (sin, cos) = self.heading_offset_rad.unwrap_or(0.0).sin_cos();
            self.estimate.velocity_m_s = [cos * vx - sin * vy, sin * vx + cos * vy, vz];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An observer that has taken one pose, at time 0, 1 m up at `yaw_rad`.
    fn observer_posed_at(yaw_rad: f64) -> Observer {
        let mut o = Observer::new(DynamicsParams::default());
        o.update_pose(
            &PoseSample {
                t_ns: 0,
                position_m: [0.0, 0.0, 1.0],
                yaw_rad,
            },
            0,
        );
        o
    }

    #[test]
    fn an_old_pose_is_moved_on_by_the_velocity_before_it_is_blended_in() {
        // The x the observer holds after a pose at x = 1.0 taken at 1 s is
        // blended in at `now_ns`, the drone at 1 m/s along x; nothing
        // remembered of the past (`remember` never called).
        let blended_at = |now_ns: u64| {
            let mut o = Observer::new(DynamicsParams::default());
            let pose = |t_ns: u64, x: f64| PoseSample {
                t_ns,
                position_m: [x, 0.0, 1.0],
                yaw_rad: 0.0,
            };
            o.update_pose(&pose(0, 0.0), 0);
            o.update_telemetry(&Telemetry {
                velocity_world_m_s: [1.0, 0.0, 0.0],
                ..Telemetry::measured_at(1_000_000_000)
            });
            o.update_pose(&pose(1_000_000_000, 1.0), now_ns);
            o.estimate().position_m[0]
        };
        let gain = 0.3;
        // 0.2 s old: it is at 1.2 now.
        let x = blended_at(1_200_000_000);
        assert!((x - gain * 1.2).abs() < 1e-12, "{x}");
        // Within FRESH_POSE_NS of its time: used as it is.
        assert_eq!(blended_at(1_000_000_000 + FRESH_POSE_NS), gain * 1.0);
    }

    /// A late pose corrects by how far the estimate was off at the pose's
    /// own time, even when the drone has sped up since; the past is
    /// corrected with the present, so the same pose again corrects by less.
    #[test]
    fn a_late_pose_is_compared_with_the_estimate_at_its_own_time() {
        let tick_ns = 33_333_333u64;
        let mut o = observer_posed_at(0.0);
        let level = PilotCommand {
            flag: 1,
            ..PilotCommand::HOVER
        };
        o.remember(0);
        for k in 1..=24u64 {
            if k == 15 {
                // Still until 0.5 s, then 1 m/s along x.
                o.update_telemetry(&Telemetry {
                    velocity_world_m_s: [1.0, 0.0, 0.0],
                    ..Telemetry::measured_at(k * tick_ns)
                });
            }
            o.predict(level, 1.0 / 30.0);
            o.remember(k * tick_ns);
        }
        let now_ns = 24 * tick_ns;
        let before_m = o.estimate().position_m[0];
        assert!(before_m > 0.2, "moving: {before_m}");
        // Taken at 0.4 s, when the estimate was still at x = 0: 0.1 m off.
        let late = PoseSample {
            t_ns: 12 * tick_ns,
            position_m: [0.1, 0.0, 1.0],
            yaw_rad: 0.0,
        };
        o.update_pose(&late, now_ns);
        let gain = 0.3;
        let moved_m = o.estimate().position_m[0] - before_m;
        assert!((moved_m - gain * 0.1).abs() < 1e-12, "{moved_m}");
        let again_before_m = o.estimate().position_m[0];
        o.update_pose(&late, now_ns);
        let moved_m = o.estimate().position_m[0] - again_before_m;
        assert!(
            (moved_m - gain * (0.1 - gain * 0.1)).abs() < 1e-12,
            "{moved_m}"
        );
    }

    /// Before its first pose the observer's estimate is a guess (the
    /// origin): a late pose is never compared with it. On the emulator, the
    /// first poses after a climb without a marker fix were, and the
    /// estimate was thrown 0.35 m.
    #[test]
    fn a_late_pose_is_not_compared_with_the_estimate_from_before_the_first_pose() {
        let tick_ns = 33_333_333u64;
        let mut o = Observer::new(DynamicsParams::default());
        let level = PilotCommand {
            flag: 1,
            ..PilotCommand::HOVER
        };
        for k in 0..=30u64 {
            o.predict(level, 1.0 / 30.0);
            o.remember(k * tick_ns);
        }
        let pose = |t_ns: u64| PoseSample {
            t_ns,
            position_m: [0.0, -1.2, 1.0],
            yaw_rad: 0.0,
        };
        o.update_pose(&pose(27 * tick_ns), 30 * tick_ns);
        o.predict(level, 1.0 / 30.0);
        o.remember(31 * tick_ns);
        // Taken before the first one arrived; the drone is still.
        o.update_pose(&pose(28 * tick_ns), 31 * tick_ns);
        let y = o.estimate().position_m[1];
        assert!((y + 1.2).abs() < 1e-9, "{y}");
    }

    /// The drone's heading reference is 40° off the world's: the observer
    /// learns the offset from poses paired with telemetry and turns the
    /// telemetry velocity into the world.
    #[test]
    fn the_telemetry_velocity_is_turned_by_the_learnt_heading_offset() {
        let offset = 40f64.to_radians();
        let mut o = Observer::new(DynamicsParams::default());
        let world_yaw = 1.2_f64;
        let world_velocity = [0.3, -0.4, 0.1];
        // The drone's frame is the world turned by the offset.
        let (s, c) = (-offset).sin_cos();
        let in_drone_frame = [
            c * world_velocity[0] - s * world_velocity[1],
            s * world_velocity[0] + c * world_velocity[1],
            world_velocity[2],
        ];
        for k in 0..5u64 {
            let t_ns = k * 200_000_000;
            o.update_telemetry(&Telemetry {
                yaw_rad: wrap_angle(world_yaw - offset) as f32,
                velocity_world_m_s: in_drone_frame.map(|v| v as f32),
                ..Telemetry::measured_at(t_ns)
            });
            o.update_pose(
                &PoseSample {
                    t_ns: t_ns + 10_000_000,
                    position_m: [0.0, 0.0, 1.0],
                    yaw_rad: world_yaw,
                },
                t_ns + 10_000_000,
            );
        }
        let learnt = o.heading_offset_rad().unwrap();
        assert!((learnt - offset).abs() < 1e-6, "{learnt}");
        o.update_telemetry(&Telemetry {
            yaw_rad: wrap_angle(world_yaw - offset) as f32,
            velocity_world_m_s: in_drone_frame.map(|v| v as f32),
            ..Telemetry::measured_at(1_000_000_000)
        });
        let v = o.estimate().velocity_m_s;
        for axis in 0..3 {
            assert!((v[axis] - world_velocity[axis]).abs() < 1e-6, "{v:?}");
        }
        // A pose far in time from the newest sample does not pair.
        o.update_pose(
            &PoseSample {
                t_ns: 2_000_000_000,
                position_m: [0.0, 0.0, 1.0],
                yaw_rad: world_yaw + 1.0,
            },
            2_000_000_000,
        );
        assert_eq!(o.heading_offset_rad(), Some(learnt));
    }

    /// A sample whose velocity is held from an earlier one (its message was
    /// lost, the attitude's came) keeps the predicted velocity; a new
    /// velocity replaces it.
    #[test]
    fn a_held_telemetry_velocity_is_not_taken_again() {
        let mut o = Observer::new(DynamicsParams::default());
        o.update_telemetry(&Telemetry::measured_at(0));
        let forward = PilotCommand {
            pitch_pct: 50,
            flag: 1,
            ..PilotCommand::HOVER
        };
        for _ in 0..12 {
            o.predict(forward, 1.0 / 30.0);
        }
        let predicted_m_s = o.estimate().velocity_m_s;
        assert!(predicted_m_s[0] > 0.2, "{predicted_m_s:?}");
        // The attitude is new, the velocity (still 0) is the one from t = 0.
        o.update_telemetry(&Telemetry {
            t_ns: 400_000_000,
            attitude_t_ns: 400_000_000,
            ..Telemetry::measured_at(0)
        });
        assert_eq!(o.estimate().velocity_m_s, predicted_m_s);
        o.update_telemetry(&Telemetry {
            velocity_world_m_s: [0.8, 0.0, 0.0],
            ..Telemetry::measured_at(600_000_000)
        });
        assert_eq!(o.estimate().velocity_m_s, [0.8_f32 as f64, 0.0, 0.0]);
    }

    #[test]
    fn the_heading_follows_the_yaw_command_so_a_frame_s_heading_is_remembered() {
        let model = DynamicsParams::default();
        let mut observer = observer_posed_at(1.0);
        // PCMD yaw −20 %: counter-clockwise at 20 % of the rotation speed, through the lag.
        let command = PilotCommand {
            flag: 0,
            yaw_pct: -20,
            ..PilotCommand::HOVER
        };
        let dt_s = 1.0 / 30.0;
        for tick in 1..=30_u64 {
            observer.predict(command, dt_s);
            observer.remember(tick * 33_333_333);
        }
        let rate_rad_s = 0.2 * model.max_rotation_speed_deg_s.to_radians();
        // One second at the rate, less what the lag lost: rate · (1 − τ(1 − e^(−1/τ))).
        let tau_s = model.tau_yaw_s;
        let expected_rad = 1.0 + rate_rad_s * (1.0 - tau_s * (1.0 - (-1.0 / tau_s).exp()));
        let yaw_rad = observer.estimate().yaw_rad;
        assert!(
            (yaw_rad - expected_rad).abs() < 0.01,
            "{yaw_rad} vs {expected_rad}"
        );
        // Half a second back the heading was a turn behind.
        let (_, then_rad) = observer.position_and_yaw_at(15 * 33_333_333).unwrap();
        assert!(
            yaw_rad - then_rad > 0.4 * rate_rad_s,
            "{then_rad} → {yaw_rad}"
        );
    }
}
