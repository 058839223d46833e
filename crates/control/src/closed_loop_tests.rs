//! Closed-loop tests: the controller flying a test-only copy of the
//! simulator's airframe equations (yaw-frame tilt lags, `g·tan(tilt) − k·v`,
//! vertical-speed and yaw-rate lags), integrated at 1 ms with the PCMD held
//! for each 30 Hz tick, with random world-frame gust accelerations.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_msgs::Tick;
use skyframe_msgs::link::{FlyingState, PilotCommand, Telemetry};

use crate::config::{ControlConfig, DroneLimits};
use crate::{ControlInputs, Controller, FlightState, MissionEvent, PoseEstimate, Subject};

/// The simulator's airframe, re-written from the equations in the brief.
#[derive(Debug, Clone, Copy)]
struct Airframe {
    pos: [f64; 3],
    vel: [f64; 3],
    yaw: f64,
    yaw_rate: f64,
    tilt_fwd: f64,
    tilt_right: f64,
}

impl Airframe {
    fn hovering_at(pos: [f64; 3], yaw: f64) -> Self {
        Self {
            pos,
            vel: [0.0; 3],
            yaw,
            yaw_rate: 0.0,
            tilt_fwd: 0.0,
            tilt_right: 0.0,
        }
    }

    /// Advance `dt_s` under `cmd` and a world-frame gust acceleration.
    fn advance(&mut self, cmd: PilotCommand, lim: &DroneLimits, gust: [f64; 2], dt_s: f64) {
        let (tau_tilt, k_drag, tau_z, tau_yaw, g) = (0.2, 0.6, 0.3, 0.2, 9.81);
        let max_tilt = lim.max_tilt_deg.to_radians();
        let (want_fwd, want_right) = if cmd.flag == 1 {
            (
                f64::from(cmd.pitch_pct) / 100.0 * max_tilt,
                f64::from(cmd.roll_pct) / 100.0 * max_tilt,
            )
        } else {
            (0.0, 0.0)
        };
        let want_vz = f64::from(cmd.gaz_pct) / 100.0 * lim.max_vertical_speed_m_s;
        let want_yaw_rate =
            -f64::from(cmd.yaw_pct) / 100.0 * lim.max_rotation_speed_deg_s.to_radians();
        let h = 1e-3;
        let steps = (dt_s / h).round() as usize;
        for _ in 0..steps {
            self.tilt_fwd += (want_fwd - self.tilt_fwd) * h / tau_tilt;
            self.tilt_right += (want_right - self.tilt_right) * h / tau_tilt;
            self.yaw_rate += (want_yaw_rate - self.yaw_rate) * h / tau_yaw;
            self.yaw += self.yaw_rate * h;
            let (s, c) = self.yaw.sin_cos();
            // Body x forward = (c, s); right = −(body y) = (s, −c).
            let a_fwd = g * self.tilt_fwd.tan();
            let a_right = g * self.tilt_right.tan();
            let ax = c * a_fwd + s * a_right - k_drag * self.vel[0] + gust[0];
            let ay = s * a_fwd - c * a_right - k_drag * self.vel[1] + gust[1];
            let az = (want_vz - self.vel[2]) / tau_z;
            self.vel[0] += ax * h;
            self.vel[1] += ay * h;
            self.vel[2] += az * h;
            for i in 0..3 {
                self.pos[i] += self.vel[i] * h;
            }
        }
    }
}

fn subjects() -> [Subject; 3] {
    // Three people just outside the long side of the paper's search box; their
    // keep-out circles (radius + 0.5 m) reach into the fence.
    [
        Subject {
            floor_position_m: [-0.9, 1.45],
            radius_m: 0.25,
        },
        Subject {
            floor_position_m: [0.0, 1.55],
            radius_m: 0.25,
        },
        Subject {
            floor_position_m: [0.9, 1.45],
            radius_m: 0.25,
        },
    ]
}

struct RunResult {
    settle_time_s: Option<f64>,
    final_error_m: f64,
    max_fence_excursion_m: f64,
    /// Smallest (distance to a subject's cylinder − keep-out) seen.
    min_keep_out_margin_m: f64,
    fallbacks: usize,
    /// Most interior-point iterations of a tick clarabel solved.
    max_iterations: u32,
    /// Worst distance a plan's predicted position lay beyond the fence the
    /// MPC should plan against (geofence − k·σ − tightening, computed here
    /// from the config), over plans without slack.
    max_plan_violation_m: f64,
    /// Plans that carried slack (the model predicted a violation).
    plans_with_slack: usize,
    /// The pose the controller saw last.
    final_estimate_m: [f64; 3],
    /// Fastest true horizontal speed along a world axis.
    max_axis_speed_m_s: f64,
}

/// The error of the pose the controller sees: white noise (the simulator's
/// marker pose has 0.02 m; its velocity comes from telemetry and a model), a
/// constant position bias (estimate − truth), and the standard deviation the
/// pose reports.
#[derive(Debug, Clone, Copy)]
struct PoseNoise {
    pos_m: f64,
    vel_m_s: f64,
    bias_m: [f64; 3],
    sigma_m: f64,
}

const NO_NOISE: PoseNoise = PoseNoise {
    pos_m: 0.0,
    vel_m_s: 0.0,
    bias_m: [0.0; 3],
    sigma_m: 0.0,
};

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample(rand_distr::StandardNormal)
}

/// The gusts of a run, world-frame accelerations.
#[derive(Debug, Clone, Copy)]
enum Gust {
    /// Uniform in ±m/s² per axis, re-drawn every 0.5 s.
    Random(f64),
    Constant([f64; 2]),
}

/// Fly from `drone`'s state to `target` for `duration_s` under `gust`, with
/// `noise` on the pose the controller sees.
fn fly(
    cfg: &ControlConfig,
    mut drone: Airframe,
    target: [f64; 3],
    duration_s: f64,
    gust_model: Gust,
    noise: PoseNoise,
    rng: &mut ChaCha8Rng,
) -> RunResult {
    let mut ctl = Controller::new(*cfg).unwrap();
    let subjects = subjects();
    let fence = ctl.geofence();
    // The box the plans must keep to, written out from the config.
    let inward_m = cfg.mpc.tightening_m + cfg.geofence_sigma_factor * noise.sigma_m;
    let plan_lo = [0, 1, 2].map(|i| cfg.search_box.min_m[i] - cfg.geofence_margin_m + inward_m);
    let plan_hi = [0, 1, 2].map(|i| cfg.search_box.max_m[i] + cfg.geofence_margin_m - inward_m);
    let ticks = (duration_s * Tick::RATE_HZ as f64) as u64;
    let mut gust = match gust_model {
        Gust::Random(_) => [0.0; 2],
        Gust::Constant(g) => g,
    };
    let mut res = RunResult {
        settle_time_s: None,
        final_error_m: f64::INFINITY,
        max_fence_excursion_m: 0.0,
        min_keep_out_margin_m: f64::INFINITY,
        fallbacks: 0,
        max_iterations: 0,
        max_plan_violation_m: 0.0,
        plans_with_slack: 0,
        final_estimate_m: drone.pos,
        max_axis_speed_m_s: 0.0,
    };
    for i in 0..ticks {
        let tick = Tick::at_index(i);
        if let Gust::Random(max) = gust_model
            && i % 15 == 0
        {
            gust = [rng.random_range(-max..=max), rng.random_range(-max..=max)];
        }
        let flying_state = if i == 0 {
            FlyingState::Landed
        } else {
            FlyingState::Hovering
        };
        let pose = PoseEstimate {
            t_ns: tick.t_ns,
            position_world_m: [0, 1, 2]
                .map(|k| drone.pos[k] + noise.bias_m[k] + noise.pos_m * normal(rng)),
            velocity_world_m_s: [0, 1, 2].map(|k| drone.vel[k] + noise.vel_m_s * normal(rng)),
            yaw_rad: drone.yaw,
            tracking: true,
            position_sigma_m: noise.sigma_m,
        };
        res.final_estimate_m = pose.position_world_m;
        let inputs = ControlInputs {
            pose: Some(pose),
            target_world_m: Some(target),
            subjects: &subjects,
            framing: None,
            detections_t_ns: Some(tick.t_ns),
            link_last_rx_t_ns: Some(tick.t_ns),
            camera_pose_t_ns: Some(tick.t_ns),
            camera_pose_tracking: true,
            telemetry: Some(Telemetry {
                t_ns: tick.t_ns,
                flying_state,
                battery_pct: 90,
                ..Default::default()
            }),
            mission: if i == 0 {
                MissionEvent::Start
            } else {
                MissionEvent::None
            },
            mission_abort: false,
            photo_framed: true,
            sigterm: false,
        };
        let out = ctl.step(tick, &inputs);
        if i >= 2 {
            assert_eq!(out.state, FlightState::Search, "tick {i}: {:?}", out.reason);
        }
        if out.diagnostics.fallback.is_some() {
            res.fallbacks += 1;
        }
        // Interior-point iterations only: the active-set path has its own cap.
        if let Some(crate::MpcSolver::Clarabel { iterations, .. }) = out.diagnostics.mpc_solver {
            res.max_iterations = res.max_iterations.max(iterations);
        }
        match out.diagnostics.mpc_max_slack {
            Some(slack) if slack > 0.0 => res.plans_with_slack += 1,
            Some(_) => {
                for p in &out.diagnostics.mpc_predicted_positions_m {
                    for k in 0..3 {
                        let beyond = (plan_lo[k] - p[k]).max(p[k] - plan_hi[k]);
                        res.max_plan_violation_m = res.max_plan_violation_m.max(beyond);
                    }
                }
            }
            None => {}
        }
        if out.settled && res.settle_time_s.is_none() {
            res.settle_time_s = Some(tick.t_s());
        }
        // Apply the command for one tick, checking the constraints on the way.
        let period_s = 1.0 / Tick::RATE_HZ as f64;
        for _ in 0..4 {
            drone.advance(out.pilot, &cfg.limits, gust, period_s / 4.0);
            res.max_fence_excursion_m = res.max_fence_excursion_m.max(fence.excursion_m(drone.pos));
            res.max_axis_speed_m_s = res
                .max_axis_speed_m_s
                .max(drone.vel[0].abs())
                .max(drone.vel[1].abs());
            let d = crate::min_subject_distance(drone.pos, &subjects).unwrap();
            res.min_keep_out_margin_m = res.min_keep_out_margin_m.min(d - cfg.mpc.keep_out_m);
        }
    }
    let t = cfg.search_box.clamp(target);
    res.final_error_m = crate::dist3(drone.pos, t);
    res
}

#[test]
fn reaches_a_target_two_metres_away_and_settles() {
    let cfg = ControlConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // Along x, diagonally, and with a climb; facing different ways.
    let cases = [
        ([-1.0, 0.0, 1.2], 0.0, [1.0, 0.0, 1.2]),
        ([1.0, 0.5, 1.0], 2.0, [-0.7, -0.5, 1.0]),
        ([0.0, -0.6, 0.9], -1.0, [0.0, 0.6, 1.7]),
    ];
    for (start, yaw, target) in cases {
        let d = crate::dist3(start, target);
        assert!(d >= 1.2, "{d}");
        let r = fly(
            &cfg,
            Airframe::hovering_at(start, yaw),
            target,
            8.0,
            Gust::Constant([0.0; 2]),
            NO_NOISE,
            &mut rng,
        );
        let t = r.settle_time_s.expect("never settled");
        println!("{d:.2} m from {start:?} to {target:?}: settled after {t:.2} s");
        assert!(t < 6.0, "settled after {t} s from {start:?} to {target:?}");
        assert!(
            r.final_error_m <= cfg.settle.radius_m,
            "{}",
            r.final_error_m
        );
        assert_eq!(r.fallbacks, 0);
        assert!(r.max_fence_excursion_m == 0.0);
        assert!(r.min_keep_out_margin_m >= 0.0);
    }
}

/// Seeded runs `seeds`, each 3 s: start anywhere in the box at least the
/// tightening away from every keep-out circle, a target 2 m away in a random
/// horizontal direction (beyond the box where it points outwards; the
/// controller clamps it into the box, so the drone is driven against the
/// fence and the keep-out), gusts up to 1 m/s² per axis, pose noise 0.01 m
/// and 0.02 m/s (1σ per axis). The constraints are checked on the true state.
fn gusty_runs(seeds: std::ops::Range<u64>) -> (f64, f64) {
    let cfg = ControlConfig::default();
    let box_ = cfg.search_box;
    let subjects = subjects();
    let mut worst_excursion: f64 = 0.0;
    let mut min_margin = f64::INFINITY;
    for seed in seeds.clone() {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = loop {
            let p = [0, 1, 2].map(|i| rng.random_range(box_.min_m[i]..box_.max_m[i]));
            let d = crate::min_subject_distance(p, &subjects).unwrap();
            if d >= cfg.mpc.keep_out_m + cfg.mpc.tightening_m {
                break p;
            }
        };
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let target = [start[0] + 2.0 * a.cos(), start[1] + 2.0 * a.sin(), start[2]];
        let yaw = rng.random_range(-3.0..3.0);
        let noise = PoseNoise {
            pos_m: 0.01,
            vel_m_s: 0.02,
            ..NO_NOISE
        };
        let r = fly(
            &cfg,
            Airframe::hovering_at(start, yaw),
            target,
            3.0,
            Gust::Random(1.0),
            noise,
            &mut rng,
        );
        assert_eq!(r.fallbacks, 0, "seed {seed}");
        assert!(r.max_iterations <= cfg.mpc.max_iterations, "seed {seed}");
        worst_excursion = worst_excursion.max(r.max_fence_excursion_m);
        min_margin = min_margin.min(r.min_keep_out_margin_m);
        assert!(
            r.max_fence_excursion_m <= 0.1,
            "seed {seed}: {} m outside the fence",
            r.max_fence_excursion_m
        );
        assert!(
            r.min_keep_out_margin_m >= 0.0,
            "seed {seed}: {} m inside a keep-out",
            -r.min_keep_out_margin_m
        );
    }
    println!(
        "gusty runs {seeds:?}: worst geofence excursion {worst_excursion:.4} m, \
         min distance to the keep-out boundary {min_margin:.4} m"
    );
    (worst_excursion, min_margin)
}

// 200 seeded runs in four tests, so the test harness spreads them over the cores.
#[test]
fn gusty_runs_0_to_50() {
    gusty_runs(0..50);
}
#[test]
fn gusty_runs_50_to_100() {
    gusty_runs(50..100);
}
#[test]
fn gusty_runs_100_to_150() {
    gusty_runs(100..150);
}
#[test]
fn gusty_runs_150_to_200() {
    gusty_runs(150..200);
}

#[test]
fn brakes_at_the_fence_against_a_steady_outward_push() {
    // Flying at the speed limit towards the +x wall, 0.6 m from the fence,
    // with a steady 1 m/s² push outwards and the target on the box wall.
    let cfg = ControlConfig::default();
    let fence = cfg.geofence();
    for (yaw, vel_y) in [(0.0, 0.0), (1.5, 0.5), (-2.5, -0.5)] {
        let mut drone = Airframe::hovering_at([fence.max_m[0] - 0.6, 0.0, 1.2], yaw);
        drone.vel = [cfg.mpc.max_speed_m_s, vel_y, 0.0];
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let r = fly(
            &cfg,
            drone,
            [5.0, 0.0, 1.2],
            4.0,
            Gust::Constant([1.0, 0.0]),
            NO_NOISE,
            &mut rng,
        );
        println!(
            "outward push, yaw {yaw}: fence excursion {:.4} m, final error {:.3} m",
            r.max_fence_excursion_m, r.final_error_m
        );
        assert!(
            r.max_fence_excursion_m <= 0.1,
            "{}",
            r.max_fence_excursion_m
        );
        assert_eq!(r.fallbacks, 0);
        // The disturbance estimate removes the offset the push would leave.
        assert!(r.final_error_m < 0.1, "{}", r.final_error_m);
    }
    // Without the estimate the same push leaves the drone short of its target.
    let mut no_estimate = cfg;
    no_estimate.mpc.disturbance_gain = 0.0;
    let mut drone = Airframe::hovering_at([fence.max_m[0] - 0.6, 0.0, 1.2], 0.0);
    drone.vel = [cfg.mpc.max_speed_m_s, 0.0, 0.0];
    let r = fly(
        &no_estimate,
        drone,
        [5.0, 0.0, 1.2],
        4.0,
        Gust::Constant([1.0, 0.0]),
        NO_NOISE,
        &mut ChaCha8Rng::seed_from_u64(7),
    );
    println!("without the estimate: final error {:.3} m", r.final_error_m);
    assert!(r.final_error_m > 0.1, "{}", r.final_error_m);
}

/// The pose's own uncertainty (issue #5): the estimate is biased 0.45 m
/// inwards on every axis (the true drone is further out than the pose says)
/// and reports σ = 0.25 m; the target lies far beyond the box corner. With the
/// fence shrunk by 2σ the true position stays inside the geofence, and the
/// estimate stops at the shrunk fence's edge (after the tightening); without
/// the shrink (factor 0) the same flight leaves the fence.
#[test]
fn the_true_position_stays_inside_when_the_pose_is_off_by_its_sigma() {
    let cfg = ControlConfig::default();
    let sigma_m = 0.25;
    let outward = [1.0, -1.0, 1.0];
    let noise = PoseNoise {
        bias_m: outward.map(|s| -0.45 * s),
        sigma_m,
        ..NO_NOISE
    };
    let target = [5.0, -5.0, 5.0];
    let start = Airframe::hovering_at([0.0, -0.2, 1.7], 0.4);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // The same 8 s flight for both configurations, drawing on one noise stream.
    let mut fly_with = |cfg: &ControlConfig| {
        fly(
            cfg,
            start,
            target,
            8.0,
            Gust::Constant([0.0; 2]),
            noise,
            &mut rng,
        )
    };
    let r = fly_with(&cfg);
    println!(
        "σ {sigma_m} m, bias 0.45 m: true excursion {:.4} m, estimate at {:?}, \
         plan violation {:.2e} m, {} plans with slack",
        r.max_fence_excursion_m, r.final_estimate_m, r.max_plan_violation_m, r.plans_with_slack
    );
    assert_eq!(r.max_fence_excursion_m, 0.0);
    assert_eq!(r.fallbacks, 0);
    assert_eq!(r.plans_with_slack, 0);
    assert!(r.max_plan_violation_m <= 1e-6, "{}", r.max_plan_violation_m);
    // Approached to the edge of the shrunk fence (after the tightening), not beyond.
    let inward_m = cfg.mpc.tightening_m + cfg.geofence_sigma_factor * sigma_m;
    let fence = cfg.geofence();
    let edge = [
        fence.max_m[0] - inward_m,
        fence.min_m[1] + inward_m,
        fence.max_m[2] - inward_m,
    ];
    for k in 0..3 {
        let short_m = (edge[k] - r.final_estimate_m[k]) * outward[k];
        assert!(
            (-1e-3..0.02).contains(&short_m),
            "axis {k}: estimate {} against the edge {}",
            r.final_estimate_m[k],
            edge[k]
        );
    }

    let mut no_shrink = cfg;
    no_shrink.geofence_sigma_factor = 0.0;
    let r = fly_with(&no_shrink);
    println!(
        "without the shrink: true excursion {:.4} m",
        r.max_fence_excursion_m
    );
    // The estimate stops 0.45 m short of the true position at the box wall
    // (the target is clamped into the box): 0.15 m beyond the fence per axis.
    assert!(r.max_fence_excursion_m > 0.2, "{}", r.max_fence_excursion_m);
}

/// A dead-reckoned pose lags a manoeuvre, so an uncertain one is flown
/// slower: at σ = 0.29 m the MPC's limit is 0.29 m/s, and the same 1.8 m
/// flight that passes 0.8 m/s on an exact pose keeps under 0.34 m/s.
#[test]
fn an_uncertain_pose_is_flown_slower() {
    let cfg = ControlConfig::default();
    let start = Airframe::hovering_at([-0.9, 0.0, 1.3], 0.0);
    let target = [0.9, 0.0, 1.3];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut peak_at = |sigma_m: f64| {
        let noise = PoseNoise {
            sigma_m,
            ..NO_NOISE
        };
        let r = fly(
            &cfg,
            start,
            target,
            8.0,
            Gust::Constant([0.0; 2]),
            noise,
            &mut rng,
        );
        println!(
            "σ {sigma_m} m: limit {:.2} m/s, peak {:.3} m/s, final error {:.3} m",
            cfg.max_speed_m_s(sigma_m),
            r.max_axis_speed_m_s,
            r.final_error_m
        );
        assert_eq!(r.fallbacks, 0);
        assert_eq!(r.max_fence_excursion_m, 0.0);
        assert!(
            r.final_error_m <= cfg.settle.radius_m,
            "σ {sigma_m}: {}",
            r.final_error_m
        );
        r.max_axis_speed_m_s
    };
    assert!(peak_at(0.0) > 0.8);
    let limit_m_s = cfg.max_speed_m_s(0.29);
    assert!((limit_m_s - 0.2875).abs() < 1e-9, "{limit_m_s}");
    assert!(peak_at(0.29) <= limit_m_s + 0.05);
}

/// The gusty runs with a pose that reports σ = 0.15 m and is off by up to
/// 0.3 m (a bias drawn per run, |bias| ≤ 2σ per axis): every plan keeps to
/// the shrunk fence and the true position to the geofence.
#[test]
fn gusty_runs_with_a_biased_uncertain_pose_stay_inside() {
    let cfg = ControlConfig::default();
    let sigma_m = 0.15;
    let box_ = cfg.search_box;
    let subjects = subjects();
    let mut worst: f64 = 0.0;
    let mut worst_plan: f64 = 0.0;
    for seed in 0..30 {
        let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
        let bias_m = [0, 1, 2].map(|_| rng.random_range(-2.0 * sigma_m..=2.0 * sigma_m));
        // Start inside the box shrunk as the MPC sees it, clear of the keep-outs.
        let start = loop {
            let p = [0, 1, 2].map(|i| {
                let inset = (cfg.geofence_sigma_factor * sigma_m - cfg.geofence_margin_m
                    + cfg.mpc.tightening_m)
                    .max(0.0)
                    + 2.0 * sigma_m;
                rng.random_range(box_.min_m[i] + inset..box_.max_m[i] - inset)
            });
            let d = crate::min_subject_distance(p, &subjects).unwrap();
            if d >= cfg.mpc.keep_out_m + cfg.mpc.tightening_m + 2.0 * sigma_m {
                break p;
            }
        };
        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let target = [
            start[0] + 2.0 * a.cos(),
            start[1] + 2.0 * a.sin(),
            start[2] + 1.0,
        ];
        let noise = PoseNoise {
            pos_m: 0.01,
            vel_m_s: 0.02,
            bias_m,
            sigma_m,
        };
        let yaw = rng.random_range(-3.0..3.0);
        let r = fly(
            &cfg,
            Airframe::hovering_at(start, yaw),
            target,
            3.0,
            Gust::Random(1.0),
            noise,
            &mut rng,
        );
        assert_eq!(r.fallbacks, 0, "seed {seed}");
        assert!(
            r.max_plan_violation_m <= 1e-6,
            "seed {seed}: a plan {} m beyond the shrunk fence",
            r.max_plan_violation_m
        );
        assert!(
            r.max_fence_excursion_m <= 0.05,
            "seed {seed}: {} m outside the fence",
            r.max_fence_excursion_m
        );
        worst = worst.max(r.max_fence_excursion_m);
        worst_plan = worst_plan.max(r.max_plan_violation_m);
    }
    println!(
        "biased σ-pose gusty runs: worst true excursion {worst:.4} m, \
         worst plan violation {worst_plan:.2e} m"
    );
}
