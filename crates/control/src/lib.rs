//! Flight control for skyframe: position MPC (condensed active set, clarabel
//! fallback) with geofence and keep-out around people, yaw visual servo, PCMD
//! mapping, and the mission / failsafe state machine.
//!
//! Contract: pure and deterministic. [`Controller::step`] takes the tick (its
//! injected time) and plain inputs and returns the pilot command, the flight
//! state, the settled flag and diagnostics; it reads no clock, does no I/O and
//! never panics on untrusted input (non-finite numbers make the input
//! unusable, which the failsafe handles; so does a pose whose position sigma
//! is above `max_position_sigma_m`). The MPC plans against the geofence shrunk
//! by `geofence_sigma_factor` × the pose's sigma, so the true position, not
//! only the estimate, stays inside; at sigma 0 that is the geofence itself,
//! bit for bit. Solve times are not measured here,
//! only iteration counts. `docs/control.md` describes the controller,
//! `docs/failsafe.md` the timing contract.

pub mod active_set;
pub mod config;
pub mod failsafe;
pub mod link_loss;
pub mod model;
pub mod mpc;
pub mod pcmd;
pub mod servo;

#[cfg(test)]
mod closed_loop_tests;
#[cfg(test)]
mod failsafe_tests;
#[cfg(test)]
mod sigma_tests;

use skyframe_msgs::Tick;
use skyframe_msgs::link::{DroneCommand, FlyingState, PilotCommand, Telemetry};

pub use config::{Aabb, ConfigError, ControlConfig};
pub use failsafe::{
    Action, FlightState, MissionEvent, Preflight, PreflightChecks, Reason, Trigger,
};
pub use mpc::{FastPathMiss, MpcError, MpcSolver, Subject};
pub use servo::FramingMeasurement;

use failsafe::{Failsafe, FailsafeInputs};
use mpc::{Mpc, MpcRequest, MpcState};
use pcmd::WorldCommand;
use servo::Servo;

/// The pose estimate (slam-lite or the simulator's marker pose), world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseEstimate {
    /// When the pose was valid, on the loop clock.
    pub t_ns: u64,
    pub position_world_m: [f64; 3],
    pub velocity_world_m_s: [f64; 3],
    /// Heading of body x, + from world x towards world y, rad.
    pub yaw_rad: f64,
    /// The estimator is tracking (false: the numbers are not to be used).
    pub tracking: bool,
    /// Standard deviation of `position_world_m`, the largest of the x, y and z
    /// ones, m; 0 = exact. Negative, non-finite, or above
    /// `ControlConfig::max_position_sigma_m` makes the pose unusable.
    pub position_sigma_m: f64,
}

impl PoseEstimate {
    fn is_finite(&self) -> bool {
        self.position_world_m
            .iter()
            .chain(&self.velocity_world_m_s)
            .chain([&self.yaw_rad, &self.position_sigma_m])
            .all(|v| v.is_finite())
    }
}

/// What the loop hands the controller on each tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct ControlInputs<'a> {
    pub pose: Option<PoseEstimate>,
    /// The viewpoint search's current target (Search, Frame), world m.
    pub target_world_m: Option<[f64; 3]>,
    pub subjects: &'a [Subject],
    /// The newest framing measurement from the detections.
    pub framing: Option<FramingMeasurement>,
    /// Capture time of the newest detection frame (with or without people).
    pub detections_t_ns: Option<u64>,
    /// Time anything was last received from the drone.
    pub link_last_rx_t_ns: Option<u64>,
    /// The newest pose message's time, whatever its tracking state (the
    /// pre-flight check: the camera and the pose source run).
    pub camera_pose_t_ns: Option<u64>,
    /// The newest pose message's tracking state is `Tracking` (the
    /// pre-flight check: the take-off spot is localised).
    pub camera_pose_tracking: bool,
    /// The newest telemetry sample (flying state, battery).
    pub telemetry: Option<Telemetry>,
    pub mission: MissionEvent,
    /// The mission gave up without its photo: land where it is
    /// ([`failsafe::Trigger::MissionAbort`]).
    pub mission_abort: bool,
    pub sigterm: bool,
    /// The mission has chosen the photo's framing and sees the subjects on
    /// it: Frame → Shoot waits for this as well as the servo's own
    /// tolerance (a caller that leaves the framing to the servo passes true).
    pub photo_framed: bool,
}

/// Why the MPC's plan was not used this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum Fallback {
    /// The pose is outside the geofence: brake and head for the nearest point inside.
    OutsideFence,
    /// The QP was not solved; same braking command.
    Solver(MpcError),
    /// A position action without a usable pose: attitude hover.
    NoPose,
}

/// Numbers for logs and tests.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Diagnostics {
    /// Iterations of this tick's solve: active-set steps or interior-point
    /// iterations, whichever path `mpc_solver` names.
    pub mpc_iterations: Option<u32>,
    /// The path that solved this tick's QP.
    pub mpc_solver: Option<MpcSolver>,
    /// Largest soft-constraint slack of the plan (0 when every constraint is met).
    pub mpc_max_slack: Option<f64>,
    pub fallback: Option<Fallback>,
    /// Solver (re)builds so far; a rebuild happens when the subject count changes.
    pub solver_rebuilds: u64,
    /// The position target the MPC aimed at this tick.
    pub position_target_m: Option<[f64; 3]>,
    /// Distance outside the geofence (0 inside), when the pose is usable.
    pub geofence_excursion_m: Option<f64>,
    /// The fence the MPC planned against this tick, before its tightening:
    /// the geofence shrunk by `geofence_sigma_factor` × the pose's sigma
    /// (widened to the pose before the fence is armed).
    pub mpc_fence: Option<Aabb>,
    /// The plan's predicted positions of stages 1..=N, world m (empty
    /// without a plan).
    pub mpc_predicted_positions_m: Vec<[f64; 3]>,
    /// Horizontal distance from the drone to the nearest subject's cylinder surface.
    pub min_subject_distance_m: Option<f64>,
    /// The command in world terms before PCMD rounding.
    pub world_command: WorldCommand,
    /// The disturbance estimate the MPC used, m/s².
    pub disturbance_m_s2: [f64; 3],
    /// The MPC's tilt was limited so that, held as the last command, it
    /// would not carry the drone out of the fence (`link_loss`).
    pub link_loss_limited: bool,
}

/// The controller's decision for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct ControlOutput {
    /// Send every tick.
    pub pilot: PilotCommand,
    /// A one-shot command for this tick (TakeOff, Land, TakePhoto).
    pub command: Option<DroneCommand>,
    /// A new camera tilt to send, degrees, + up.
    pub camera_tilt_deg: Option<f64>,
    pub state: FlightState,
    /// Set on the tick the state changed.
    pub reason: Option<Reason>,
    /// Settled at the current position target (what Algorithm 1 waits for).
    pub settled: bool,
    /// SIGTERM received and on the ground: the daemon may exit.
    pub ready_to_exit: bool,
    /// The pre-flight check that kept the mission on the ground, once it
    /// gave up (the mission is over).
    pub preflight_failed: Option<Preflight>,
    pub diagnostics: Diagnostics,
}

/// The flight controller. One per flight.
pub struct Controller {
    cfg: ControlConfig,
    fence: Aabb,
    mpc: Mpc,
    servo: Servo,
    failsafe: Failsafe,
    last_tick_t_ns: Option<u64>,
    /// Estimated tilt (forward, right), rad: the lag model run on our own commands.
    tilt_body_rad: [f64; 2],
    /// The body tilt commanded last tick.
    tilt_cmd_body_rad: [f64; 2],
    /// Last command in world terms, for the input-rate cost.
    prev_world_command: [f64; 3],
    /// Estimated unmodelled acceleration, world frame, m/s².
    disturbance_m_s2: [f64; 3],
    /// The velocity the model predicted for the next tick: (its time, value).
    predicted_velocity: Option<(u64, [f64; 3])>,
    fence_armed: bool,
    hold_point_m: Option<[f64; 3]>,
    /// Home as the return flies to it, kept while it stays reachable.
    home_target_m: Option<[f64; 3]>,
    last_fly_target_m: Option<[f64; 3]>,
    settle_target_m: Option<[f64; 3]>,
    settled_ticks: u32,
    settled: bool,
}

impl Controller {
    /// A controller for a validated configuration.
    pub fn new(config: ControlConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            fence: config.geofence(),
            mpc: Mpc::new(&config),
            servo: Servo::new(config.servo),
            failsafe: Failsafe::new(config.failsafe),
            cfg: config,
            last_tick_t_ns: None,
            tilt_body_rad: [0.0; 2],
            tilt_cmd_body_rad: [0.0; 2],
            prev_world_command: [0.0; 3],
            disturbance_m_s2: [0.0; 3],
            predicted_velocity: None,
            fence_armed: false,
            hold_point_m: None,
            home_target_m: None,
            last_fly_target_m: None,
            settle_target_m: None,
            settled_ticks: 0,
            settled: false,
        })
    }

    pub fn config(&self) -> &ControlConfig {
        &self.cfg
    }

    /// The geofence (search box plus margin).
    pub fn geofence(&self) -> Aabb {
        self.fence
    }

    pub fn state(&self) -> FlightState {
        self.failsafe.state()
    }

    /// The pre-flight checks on the tick the mission took off or gave up
    /// ([`PreflightChecks`]); `None` before either.
    pub fn preflight(&self) -> Option<PreflightChecks> {
        self.failsafe.preflight()
    }

    fn usable_pose(&self, now: u64, pose: Option<PoseEstimate>) -> Option<PoseEstimate> {
        let timeout = self.cfg.failsafe.pose_timeout_ms.saturating_mul(1_000_000);
        pose.filter(|p| {
            p.tracking
                && p.is_finite()
                && (0.0..=self.cfg.max_position_sigma_m).contains(&p.position_sigma_m)
                && now.saturating_sub(p.t_ns) < timeout
        })
    }

    /// One tick of the loop.
    pub fn step(&mut self, tick: Tick, inputs: &ControlInputs) -> ControlOutput {
        let now = tick.t_ns;
        self.advance_tilt(now);

        let pose = self.usable_pose(now, inputs.pose);
        let subjects: Vec<Subject> = inputs
            .subjects
            .iter()
            .copied()
            .filter(|s| {
                s.floor_position_m.iter().all(|v| v.is_finite())
                    && s.radius_m.is_finite()
                    && s.radius_m >= 0.0
            })
            .collect();
        let excursion = pose.map(|p| self.fence.excursion_m(p.position_world_m));
        // The MPC keeps the estimate k·σ inside the geofence, so the true
        // position stays inside with that confidence; the breach rules
        // compare the estimate with the geofence itself.
        let planning_fence =
            pose.map_or(self.fence, |p| self.cfg.planning_fence(p.position_sigma_m));
        // Armed once the estimate is as far inside as the MPC keeps it (k·σ;
        // the geofence itself at σ = 0). Armed on the geofence itself, an
        // estimate of a take-off spot just outside it that strayed in by
        // noise armed the fence and its next stray out was a breach.
        if let Some(p) = pose
            && planning_fence.excursion_m(p.position_world_m) == 0.0
        {
            self.fence_armed = true;
        }
        // Where a hold, a return or a brake may aim: the MPC's fence after its tightening.
        let reachable = planning_fence.inflated(-self.cfg.mpc.tightening_m);
        let framing = inputs.framing.as_ref();
        let telemetry = inputs.telemetry;
        let fs_in = FailsafeInputs {
            link_last_rx_t_ns: inputs.link_last_rx_t_ns,
            flying_state: telemetry.map_or(FlyingState::Landed, |t| t.flying_state),
            battery_pct: telemetry.map(|t| t.battery_pct),
            pose_ok: pose.is_some(),
            camera_pose_t_ns: inputs.camera_pose_t_ns,
            camera_pose_tracking: inputs.camera_pose_tracking,
            detections_t_ns: inputs.detections_t_ns,
            geofence_excursion_m: if self.fence_armed { excursion } else { None },
            outside_fence_footprint: pose.is_some_and(|p| {
                let [x, y, _] = p.position_world_m;
                let (lo, hi) = (self.fence.min_m, self.fence.max_m);
                !(lo[0] <= x && x <= hi[0] && lo[1] <= y && y <= hi[1])
            }),
            settled: self.settled,
            framed: inputs.photo_framed && self.servo.is_framed(now, framing),
            mission_abort: inputs.mission_abort,
            sigterm: inputs.sigterm,
            mission: inputs.mission,
        };
        let decision = self.failsafe.step(now, &fs_in);

        // The position target of this tick's action.
        let valid_target = inputs
            .target_world_m
            .filter(|t| t.iter().all(|v| v.is_finite()))
            .map(|t| self.cfg.search_box.clamp(t));
        if decision.action != Action::HoldPosition {
            self.hold_point_m = None;
        }
        if decision.action != Action::ReturnHome {
            self.home_target_m = None;
        }
        let here = pose.map(|p| p.position_world_m);
        let target = self.action_target(decision.action, valid_target, here, &reachable);
        let servo_on = matches!(decision.action, Action::FlyToTarget | Action::HoldTarget);

        let mut diagnostics = Diagnostics {
            solver_rebuilds: self.mpc.rebuilds,
            position_target_m: target,
            geofence_excursion_m: excursion,
            min_subject_distance_m: here.and_then(|p| min_subject_distance(p, &subjects)),
            ..Default::default()
        };

        if matches!(decision.action, Action::Ground | Action::TakeOff) {
            self.disturbance_m_s2 = [0.0; 3];
        }
        if let (Some(p), Some((t_pred, v_pred))) = (pose, self.predicted_velocity.take())
            && t_pred == now
        {
            self.update_disturbance(p.velocity_world_m_s, v_pred);
        }
        diagnostics.disturbance_m_s2 = self.disturbance_m_s2;

        let mut world = WorldCommand::default();
        let mut attitude_hover = true;
        if let (Some(target), Some(p)) = (target, pose) {
            attitude_hover = false;
            let cmd = self.position_command(
                &p,
                target,
                &subjects,
                excursion,
                planning_fence,
                reachable,
                &mut diagnostics,
            );
            diagnostics.solver_rebuilds = self.mpc.rebuilds;
            world.tilt_world_rad = [cmd[0], cmd[1]];
            world.vertical_speed_m_s = cmd[2];
            if servo_on {
                world.yaw_rate_rad_s = self.servo.yaw_rate_rad_s(now, framing);
            }
        } else if target.is_some() {
            diagnostics.fallback = Some(Fallback::NoPose);
        }
        if diagnostics.fallback.is_some() || attitude_hover {
            self.mpc.reset_plan();
        }

        let camera_tilt_deg = if servo_on {
            self.servo.update_camera_tilt(now, framing)
        } else {
            None
        };

        let pilot = self.pilot_command(now, attitude_hover, pose, &world);
        diagnostics.world_command = world;

        self.update_settled(target, pose);

        ControlOutput {
            pilot,
            command: decision.command,
            camera_tilt_deg,
            state: decision.state,
            reason: decision.reason,
            settled: self.settled,
            ready_to_exit: decision.ready_to_exit,
            preflight_failed: decision.preflight_failed,
            diagnostics,
        }
    }

    /// The drone followed last tick's command since then: advance the tilt estimate.
    fn advance_tilt(&mut self, now: u64) {
        let dt_s = self
            .last_tick_t_ns
            .map_or(0.0, |t| now.saturating_sub(t) as f64 * 1e-9);
        self.last_tick_t_ns = Some(now);
        let decay = (-dt_s / self.cfg.airframe.tau_tilt_s).exp();
        for i in 0..2 {
            self.tilt_body_rad[i] = self.tilt_cmd_body_rad[i]
                + (self.tilt_body_rad[i] - self.tilt_cmd_body_rad[i]) * decay;
        }
    }

    /// The position target of this tick's action (`None`: no position control).
    fn action_target(
        &mut self,
        action: Action,
        valid_target: Option<[f64; 3]>,
        here: Option<[f64; 3]>,
        reachable: &Aabb,
    ) -> Option<[f64; 3]> {
        match action {
            Action::FlyToTarget => {
                let t = valid_target.or(self.last_fly_target_m).or(here);
                self.last_fly_target_m = t;
                t
            }
            Action::HoldTarget => self.last_fly_target_m.or(here),
            Action::HoldPosition => {
                if self.hold_point_m.is_none() {
                    self.hold_point_m = here.map(|p| reachable.clamp(p));
                }
                self.hold_point_m
            }
            Action::ReturnHome => {
                // Home clamped into the fence shrunk by the pose's sigma,
                // which changes every tick: kept unless it has left that
                // fence by more than the settle radius, since a moving
                // target restarts the settling and the return would never
                // end.
                let home = reachable.clamp(self.cfg.search_box.clamp(self.cfg.failsafe.home_m));
                let kept = self
                    .home_target_m
                    .filter(|kept| dist3(*kept, home) <= self.cfg.settle.radius_m);
                self.home_target_m = Some(kept.unwrap_or(home));
                self.home_target_m
            }
            Action::Ground | Action::TakeOff | Action::HoverAttitude | Action::Land => None,
        }
    }

    /// The world command (tilt x, tilt y, vertical speed) towards `target` from pose
    /// `p`: the MPC's, limited for a lost link, or the brake outside the fence or when
    /// the solver fails (recorded in `diagnostics`).
    #[allow(clippy::too_many_arguments)] // one tick's facts, each needed once
    fn position_command(
        &mut self,
        p: &PoseEstimate,
        target: [f64; 3],
        subjects: &[Subject],
        excursion: Option<f64>,
        planning_fence: Aabb,
        reachable: Aabb,
        diagnostics: &mut Diagnostics,
    ) -> [f64; 3] {
        let tilt_world = pcmd::body_to_world_tilt(p.yaw_rad, self.tilt_body_rad);
        if self.fence_armed && excursion.is_some_and(|e| e > 0.0) {
            diagnostics.fallback = Some(Fallback::OutsideFence);
            self.brake_command(p, &reachable)
        } else {
            // Before the fence is armed (climbing in after take-off) the
            // fence is widened to hold the current position, so the QP stays feasible.
            let t = self.cfg.mpc.tightening_m + 1e-3;
            let fence = if self.fence_armed {
                planning_fence
            } else {
                let q = p.position_world_m;
                planning_fence
                    .including([q[0] - t, q[1] - t, q[2] - t])
                    .including([q[0] + t, q[1] + t, q[2] + t])
            };
            diagnostics.mpc_fence = Some(fence);
            let req = MpcRequest {
                state: MpcState {
                    position_m: p.position_world_m,
                    velocity_m_s: p.velocity_world_m_s,
                    tilt_world_rad: tilt_world,
                },
                target_m: target,
                previous_command: self.prev_world_command,
                subjects,
                fence,
                disturbance_m_s2: self.disturbance_m_s2,
                max_speed_m_s: self.cfg.max_speed_m_s(p.position_sigma_m),
            };
            match self.mpc.solve(&req) {
                Ok(plan) => {
                    diagnostics.mpc_iterations = Some(plan.solver.iterations());
                    diagnostics.mpc_solver = Some(plan.solver);
                    diagnostics.mpc_max_slack = Some(plan.max_slack);
                    diagnostics.mpc_predicted_positions_m = plan.predicted_positions_m;
                    let mut command = plan.command;
                    if self.fence_armed {
                        let ([x, y], limited) = link_loss::limit_for_link_loss(
                            self.mpc.model(),
                            &self.cfg.airframe,
                            self.cfg.limits.max_tilt_deg.to_radians(),
                            &req.state,
                            [command[0], command[1]],
                            self.disturbance_m_s2,
                            &fence,
                        );
                        command[0] = x;
                        command[1] = y;
                        diagnostics.link_loss_limited = limited;
                    }
                    command
                }
                Err(e) => {
                    diagnostics.fallback = Some(Fallback::Solver(e));
                    self.brake_command(p, &reachable)
                }
            }
        }
    }

    /// The pilot command for `world` (hover when `attitude_hover`), and the state the
    /// next tick's tilt and disturbance estimates start from.
    fn pilot_command(
        &mut self,
        now: u64,
        attitude_hover: bool,
        pose: Option<PoseEstimate>,
        world: &WorldCommand,
    ) -> PilotCommand {
        if attitude_hover {
            self.tilt_cmd_body_rad = [0.0; 2];
            self.prev_world_command = [0.0; 3];
            PilotCommand::HOVER
        } else {
            let yaw = pose.map_or(0.0, |p| p.yaw_rad);
            let mapped = pcmd::map(&self.cfg.limits, yaw, world);
            self.tilt_cmd_body_rad = mapped.tilt_body_rad;
            let tw = pcmd::body_to_world_tilt(yaw, mapped.tilt_body_rad);
            self.prev_world_command = [
                tw[0],
                tw[1],
                f64::from(mapped.pilot.gaz_pct) / 100.0 * self.cfg.limits.max_vertical_speed_m_s,
            ];
            if let Some(p) = pose {
                self.predicted_velocity = Some((
                    now.saturating_add(Tick::PERIOD_NS),
                    self.predict_velocity(&p, self.prev_world_command),
                ));
            }
            mapped.pilot
        }
    }

    /// The model's velocity one tick ahead from pose `p` under `command`.
    fn predict_velocity(&self, p: &PoseEstimate, command: [f64; 3]) -> [f64; 3] {
        let m = self.mpc.model();
        let tilt = pcmd::body_to_world_tilt(p.yaw_rad, self.tilt_body_rad);
        let d = self.disturbance_m_s2;
        let v = p.velocity_world_m_s;
        let q = p.position_world_m;
        let x = m.step_xy([q[0], v[0], tilt[0]], command[0], d[0]);
        let y = m.step_xy([q[1], v[1], tilt[1]], command[1], d[1]);
        let z = m.step_z([q[2], v[2]], command[2], d[2]);
        [x[1], y[1], z[1]]
    }

    /// Fold the one-tick velocity prediction error into the disturbance
    /// estimate: the error is `E_v·(d − d̂)`, E_v the disturbance's effect on
    /// velocity over one tick.
    fn update_disturbance(&mut self, measured: [f64; 3], predicted: [f64; 3]) {
        let m = self.mpc.model();
        let e_v = [m.e_xy[1], m.e_xy[1], m.e_z[1]];
        let gain = self.cfg.mpc.disturbance_gain;
        let max = self.cfg.mpc.max_disturbance_m_s2;
        for i in 0..3 {
            let step = gain * (measured[i] - predicted[i]) / e_v[i];
            self.disturbance_m_s2[i] = (self.disturbance_m_s2[i] + step).clamp(-max, max);
        }
    }

    /// Brake and head for the nearest point of `inner` (the MPC's fence after
    /// its tightening): a proportional command on the position error and the velocity.
    fn brake_command(&self, p: &PoseEstimate, inner: &Aabb) -> [f64; 3] {
        const KP_RAD_PER_M: f64 = 0.3;
        const KV_RAD_PER_M_S: f64 = 0.3;
        const KZ_PER_S: f64 = 1.0;
        let goal = inner.clamp(p.position_world_m);
        let max_tilt = self.cfg.limits.max_tilt_deg.to_radians();
        let max_vz = self.cfg.limits.max_vertical_speed_m_s;
        let tilt = |i: usize| {
            (KP_RAD_PER_M * (goal[i] - p.position_world_m[i])
                - KV_RAD_PER_M_S * p.velocity_world_m_s[i])
                .clamp(-max_tilt, max_tilt)
        };
        [
            tilt(0),
            tilt(1),
            (KZ_PER_S * (goal[2] - p.position_world_m[2])).clamp(-max_vz, max_vz),
        ]
    }

    fn update_settled(&mut self, target: Option<[f64; 3]>, pose: Option<PoseEstimate>) {
        if target != self.settle_target_m {
            self.settle_target_m = target;
            self.settled_ticks = 0;
        }
        let near = match (target, pose) {
            (Some(t), Some(p)) => {
                let d = dist3(t, p.position_world_m);
                let v = p.velocity_world_m_s;
                let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                d <= self.cfg.settle.radius_m && speed <= self.cfg.settle.max_speed_m_s
            }
            _ => false,
        };
        self.settled_ticks = if near {
            self.settled_ticks.saturating_add(1)
        } else {
            0
        };
        self.settled = self.settled_ticks >= self.cfg.settle.hold_ticks.max(1);
    }
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Horizontal distance from `p` to the nearest subject's cylinder surface.
pub fn min_subject_distance(p: [f64; 3], subjects: &[Subject]) -> Option<f64> {
    subjects
        .iter()
        .map(|s| (p[0] - s.floor_position_m[0]).hypot(p[1] - s.floor_position_m[1]) - s.radius_m)
        .reduce(f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn flying_inputs(tick: Tick, pos: [f64; 3], subjects: &[Subject]) -> ControlInputs<'_> {
        crate::sigma_tests::inputs(
            tick,
            PoseEstimate {
                t_ns: tick.t_ns,
                position_world_m: pos,
                velocity_world_m_s: [0.0; 3],
                yaw_rad: 0.0,
                tracking: true,
                position_sigma_m: 0.0,
            },
            subjects,
        )
    }

    #[test]
    fn outside_the_fence_brakes_towards_the_inside_and_returns() {
        let mut c = Controller::new(ControlConfig::default()).unwrap();
        for i in 0..3 {
            c.step(
                Tick::at_index(i),
                &flying_inputs(Tick::at_index(i), [0.0, 0.0, 1.2], &[]),
            );
        }
        // A jump to 0.2 m beyond the +x wall of the fence (max x 1.8).
        let t = Tick::at_index(3);
        let out = c.step(t, &flying_inputs(t, [2.0, 0.0, 1.2], &[]));
        assert_eq!(out.state, FlightState::Return);
        assert_eq!(out.reason, Some(Reason::Trigger(Trigger::GeofenceBreach)));
        assert_eq!(out.diagnostics.fallback, Some(Fallback::OutsideFence));
        assert!((out.diagnostics.geofence_excursion_m.unwrap() - 0.2).abs() < 1e-12);
        // Facing +x, heading back means pitching backwards (nose up).
        assert!(
            out.pilot.pitch_pct < 0 && out.pilot.flag == 1,
            "{:?}",
            out.pilot
        );
    }

    #[test]
    fn nan_pose_is_a_lost_pose() {
        let mut c = Controller::new(ControlConfig::default()).unwrap();
        for i in 0..3 {
            c.step(
                Tick::at_index(i),
                &flying_inputs(Tick::at_index(i), [0.0, 0.0, 1.2], &[]),
            );
        }
        let t = Tick::at_index(3);
        let out = c.step(t, &flying_inputs(t, [f64::NAN, 0.0, 1.2], &[]));
        assert_eq!(out.state, FlightState::Hold);
        assert_eq!(out.pilot, PilotCommand::HOVER);
        assert_eq!(out.diagnostics.geofence_excursion_m, None);
    }

    #[test]
    fn yaw_servo_turns_clockwise_towards_subjects_on_the_right() {
        let mut c = Controller::new(ControlConfig::default()).unwrap();
        let mut out = None;
        for i in 0..4 {
            let t = Tick::at_index(i);
            let mut inp = flying_inputs(t, [0.0, 0.0, 1.2], &[]);
            inp.framing = Some(FramingMeasurement {
                t_ns: t.t_ns,
                desired_center_px: [428.0, 240.0],
                measured_center_px: [528.0, 300.0],
            });
            out = Some(c.step(t, &inp));
        }
        let out = out.unwrap();
        assert!(out.pilot.yaw_pct > 0, "{:?}", out.pilot);
        assert!(out.camera_tilt_deg.is_some_and(|t| t < 0.0));
    }

    #[test]
    fn settles_only_after_hold_ticks_near_the_target() {
        let cfg = ControlConfig::default();
        let mut c = Controller::new(cfg).unwrap();
        let mut settled_at = None;
        for i in 0..10 {
            let t = Tick::at_index(i);
            let out = c.step(t, &flying_inputs(t, [0.05, 0.0, 1.2], &[]));
            if out.settled && settled_at.is_none() {
                settled_at = Some(i);
            }
        }
        // Search starts at tick 1 (take-off confirmed); hold_ticks later it is settled.
        assert_eq!(settled_at, Some(u64::from(cfg.settle.hold_ticks)));
        let t = Tick::at_index(10);
        assert!(!c.step(t, &flying_inputs(t, [0.3, 0.0, 1.2], &[])).settled);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn never_panics_and_is_deterministic(
            xs in proptest::collection::vec((-5.0f64..5.0, -3.0f64..3.0, -1.0f64..4.0, -2.0f64..2.0), 1..12),
            nan_at in 0usize..12,
            battery in 0u8..=100,
        ) {
            let subjects = [Subject { floor_position_m: [0.0, 1.5], radius_m: 0.3 }];
            let run = || {
                let mut c = Controller::new(ControlConfig::default()).unwrap();
                let mut outs = Vec::new();
                for (i, &(x, y, z, v)) in xs.iter().enumerate() {
                    let t = Tick::at_index(i as u64);
                    let mut inp = flying_inputs(t, [x, y, z], &subjects);
                    if let Some(p) = inp.pose.as_mut() {
                        p.velocity_world_m_s = [v, -v, 0.1 * v];
                        if i == nan_at { p.velocity_world_m_s[1] = f64::NAN; }
                    }
                    if let Some(tel) = inp.telemetry.as_mut() { tel.battery_pct = battery; }
                    outs.push(c.step(t, &inp));
                }
                outs
            };
            let a = run();
            for o in &a {
                for v in [o.pilot.roll_pct, o.pilot.pitch_pct, o.pilot.yaw_pct, o.pilot.gaz_pct] {
                    prop_assert!((-100..=100).contains(&v));
                }
            }
            prop_assert_eq!(a, run());
        }
    }
}
