//! Tests of the MPC's fast path against clarabel on the same problems: the
//! condensed rows equal the full QP's rows, both paths give the same optimum
//! on random realistic problems, the fallback answers when the hard QP is
//! infeasible, and no finite input panics or yields NaN.

use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// A random but realistic tick: a pose inside or near the fence, moving,
/// tilted up to beyond the limit, a target in the box, people near the path,
/// a disturbance; and a previous plan near the straight line to the target
/// for half of them.
struct Case {
    state: MpcState,
    target_m: [f64; 3],
    previous_command: [f64; 3],
    subjects: Vec<Subject>,
    disturbance_m_s2: [f64; 3],
    last_plan_xy: Vec<[f64; 2]>,
}

fn random_case(rng: &mut ChaCha8Rng, cfg: &ControlConfig) -> Case {
    let fence = cfg.geofence();
    let sb = cfg.search_box;
    let n = cfg.mpc.horizon_steps;
    let max_tilt = cfg.limits.max_tilt_deg.to_radians();
    let inner = fence.inflated(-0.1);
    let pos = [0, 1, 2].map(|i| rng.random_range(inner.min_m[i]..inner.max_m[i]));
    let target = [0, 1, 2].map(|i| rng.random_range(sb.min_m[i]..sb.max_m[i]));
    let mut subjects = Vec::new();
    for _ in 0..rng.random_range(0..4usize) {
        // On the segment from the pose to the target, pushed sideways.
        let f: f64 = rng.random_range(0.2..1.0);
        let side = [rng.random_range(-0.8..0.8), rng.random_range(-0.8..0.8)];
        let c = [0, 1].map(|i| pos[i] + f * (target[i] - pos[i]) + side[i]);
        let radius_m = rng.random_range(0.15..0.3);
        let need = radius_m + cfg.mpc.keep_out_m + cfg.mpc.tightening_m;
        // Keep the pose itself outside the keep-out (those cases are tested apart).
        if (pos[0] - c[0]).hypot(pos[1] - c[1]) > need + 0.05 {
            subjects.push(Subject {
                floor_position_m: c,
                radius_m,
            });
        }
    }
    let last_plan_xy = if rng.random_bool(0.5) {
        (1..=n)
            .map(|k| {
                let f = k as f64 / n as f64 * 0.3;
                [0, 1].map(|i| pos[i] + f * (target[i] - pos[i]) + rng.random_range(-0.02..0.02))
            })
            .collect()
    } else {
        Vec::new()
    };
    Case {
        state: MpcState {
            position_m: pos,
            velocity_m_s: [
                // Up to just under the 1 m/s limit: faster is infeasible
                // from the first stage on (tested apart).
                rng.random_range(-0.95..0.95),
                rng.random_range(-0.95..0.95),
                rng.random_range(-0.8..0.8),
            ],
            tilt_world_rad: [0, 1].map(|_| rng.random_range(-1.2 * max_tilt..1.2 * max_tilt)),
        },
        target_m: target,
        previous_command: [
            rng.random_range(-max_tilt..max_tilt),
            rng.random_range(-max_tilt..max_tilt),
            rng.random_range(-1.0..1.0),
        ],
        subjects,
        disturbance_m_s2: [0, 1, 2].map(|_| rng.random_range(-1.5..1.5)),
        last_plan_xy,
    }
}

fn request<'a>(case: &'a Case, fence: Aabb) -> MpcRequest<'a> {
    MpcRequest {
        state: case.state,
        target_m: case.target_m,
        previous_command: case.previous_command,
        subjects: &case.subjects,
        fence,
        disturbance_m_s2: case.disturbance_m_s2,
        max_speed_m_s: MpcConfig::default().max_speed_m_s,
    }
}

/// The KKT conditions of the last fast solve, checked on the full QP's data
/// (P, q) rather than the factored Hessian: stationarity
/// `Mᵀ(P z + q) = Σ λ_i n_i` at `z = (u, x̄ + Γu, 0, 0)`, λ ≥ 0, active rows
/// met with equality, every row met.
fn assert_fast_kkt(mpc: &Mpc, req: &MpcRequest) {
    let buf = &mpc.fast_buffers;
    let markov = &mpc.condensed.as_ref().unwrap().markov;
    let n = mpc.n();
    let nu = NU * n;
    let ws = &buf.workspace;
    let mut x = Vec::new();
    markov.trajectory(&buf.x_bar, &ws.u, &mut x);
    let mut z = vec![0.0; mpc.n_vars()];
    z[..nu].copy_from_slice(&ws.u);
    z[nu..nu + NX * n].copy_from_slice(&x);
    let mut v = mpc.build_q(req.target_m, req.previous_command);
    sym_upper_mul_add(&mpc.p, &z, &mut v);
    let mut residual = v[..nu].to_vec();
    markov.add_gamma_t(&v[nu..nu + NX * n], &mut residual);
    let scale = residual.iter().fold(1.0f64, |m, r| m.max(r.abs()));
    let mut problem = HardProblem {
        markov,
        rows: &buf.rows,
        x_bar: &buf.x_bar,
        trajectory: &mut Vec::new(),
    };
    let mut normal = vec![0.0; nu];
    for (&i, &lambda) in ws.active.iter().zip(&ws.multipliers) {
        assert!(lambda >= -1e-9, "multiplier {lambda}");
        problem.normal(i, &mut normal);
        for (r, nv) in residual.iter_mut().zip(&normal) {
            *r -= lambda * nv;
        }
    }
    for r in &residual {
        assert!(
            r.abs() < 1e-9 * scale,
            "stationarity residual {r} (scale {scale})"
        );
    }
    let mut s = vec![0.0; buf.rows.len()];
    problem.slacks(&ws.u, &mut s);
    for (i, si) in s.iter().enumerate() {
        assert!(*si >= -1e-9, "row {i} violated by {si}");
    }
    for &i in &ws.active {
        assert!(s[i].abs() < 1e-9, "active row {i} has slack {}", s[i]);
    }
}

/// The soft QP's objective `½zᵀPz + qᵀz` at the last fast solve (zero slack)
/// and at clarabel's solution of the same problem.
fn objectives(mpc: &mut Mpc, req: &MpcRequest) -> (f64, f64) {
    let n = mpc.n();
    let nu = NU * n;
    let mut fast = vec![0.0; mpc.n_vars()];
    fast[..nu].copy_from_slice(&mpc.fast_buffers.workspace.u);
    fast[nu..nu + NX * n].copy_from_slice(&mpc.fast_buffers.trajectory);
    let normals = mpc.keep_out_normals(req);
    mpc.solve_clarabel(req, &normals, FastPathMiss::Forced)
        .unwrap();
    let reference = mpc.solver.as_ref().unwrap().1.solution.x.clone();
    let q = mpc.build_q(req.target_m, req.previous_command);
    let objective = |z: &[f64]| {
        let mut pz = vec![0.0; z.len()];
        sym_upper_mul_add(&mpc.p, z, &mut pz);
        z.iter()
            .zip(&pz)
            .zip(&q)
            .map(|((zi, pzi), qi)| 0.5 * zi * pzi + qi * zi)
            .sum::<f64>()
    };
    (objective(&fast), objective(&reference))
}

/// Both paths on the same problem (same linearisation), without touching the
/// kept plan.
fn both(mpc: &mut Mpc, req: &MpcRequest) -> (Result<MpcPlan, FastPathMiss>, MpcPlan) {
    let normals = mpc.keep_out_normals(req);
    let fast = mpc.solve_active_set(req, &normals);
    let reference = mpc
        .solve_clarabel(req, &normals, FastPathMiss::Forced)
        .expect("clarabel solves every soft QP");
    (fast, reference)
}

#[test]
fn condensed_rows_and_trajectory_match_the_full_qp() {
    let cfg = ControlConfig::default();
    let mpc = Mpc::new(&cfg);
    let cond = mpc.condensed.as_ref().unwrap();
    let n = mpc.n();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..20 {
        let case = random_case(&mut rng, &cfg);
        let req = request(&case, cfg.geofence());
        let normals = mpc.keep_out_normals(&req);
        let (a, b, _) = mpc.build_constraints(&req, &normals);
        let mut x_bar = Vec::new();
        mpc.free_response(&req, &mut x_bar);
        let max_tilt = cfg.limits.max_tilt_deg.to_radians();
        let u: Vec<f64> = (0..NU * n)
            .map(|_| rng.random_range(-max_tilt..max_tilt))
            .collect();
        let mut x = Vec::new();
        cond.markov.trajectory(&x_bar, &u, &mut x);
        let mut z = vec![0.0; mpc.n_vars()];
        z[..NU * n].copy_from_slice(&u);
        z[NU * n..(NU + NX) * n].copy_from_slice(&x);
        // A z − b row by row from the CSC.
        let mut az = vec![0.0; a.m];
        for (col, zc) in z.iter().enumerate() {
            for idx in a.colptr[col]..a.colptr[col + 1] {
                az[a.rowval[idx]] += a.nzval[idx] * zc;
            }
        }
        let n_eq = NX * n;
        for r in 0..n_eq {
            assert!((az[r] - b[r]).abs() < 1e-12, "dynamics row {r}");
        }
        let mut rows = Vec::new();
        mpc.hard_rows(&req, &normals, &mut rows);
        // Clarabel's inequality rows: bounds, 2N slack signs, then the soft rows.
        let full: Vec<usize> = (n_eq..n_eq + 6 * n).chain(n_eq + 8 * n..a.m).collect();
        assert_eq!(full.len(), rows.len());
        for (row, &r) in rows.iter().zip(&full) {
            let want = az[r] - b[r];
            let got = row.kind.value(&u, &x) - row.rhs;
            assert!((want - got).abs() < 1e-12, "row {r}: {want} vs {got}");
        }
        // Each normal is −∂a/∂u: check it by finite differences of the slack.
        let mut problem = HardProblem {
            markov: &cond.markov,
            rows: &rows,
            x_bar: &x_bar,
            trajectory: &mut Vec::new(),
        };
        let mut s0 = vec![0.0; rows.len()];
        problem.slacks(&u, &mut s0);
        let mut normal = vec![0.0; NU * n];
        let mut s1 = vec![0.0; rows.len()];
        for i in [0, 7, rows.len() / 2, rows.len() - 1] {
            problem.normal(i, &mut normal);
            let dir: Vec<f64> = (0..NU * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let moved: Vec<f64> = u.iter().zip(&dir).map(|(a, d)| a + d).collect();
            problem.slacks(&moved, &mut s1);
            let want: f64 = normal.iter().zip(&dir).map(|(a, d)| a * d).sum();
            assert!((s1[i] - s0[i] - want).abs() < 1e-10, "normal {i}");
        }
    }
}

#[test]
fn fast_path_equals_clarabel_on_random_problems() {
    let (fast, _, _) = compare_on_random_problems(&ControlConfig::default(), 42, 200, 1e-6);
    assert!(fast >= 100, "only {fast} of 200 fast");
}

#[test]
fn certificate_rejects_exactly_when_slack_pays_off() {
    // A cheap slack (ρ_lin = 20 instead of 10⁴) makes the soft optimum leave
    // the hard one on many ticks: every accepted plan must still be
    // clarabel's optimum, and the rejected ones must carry slack.
    let mut cfg = ControlConfig::default();
    cfg.mpc.slack_linear = 20.0;
    cfg.validate().unwrap();
    let (fast, _, slack_pays) = compare_on_random_problems(&cfg, 43, 200, 1e-6);
    assert!(
        fast >= 40 && slack_pays >= 20,
        "{fast} fast, {slack_pays} slack"
    );
}

#[test]
fn other_horizons_agree() {
    // The longer horizon's objective is flatter: clarabel (at 10⁻¹⁰) stops up
    // to 6·10⁻⁶ away in the inputs there, with a higher objective than the
    // fast path's (checked in the comparison).
    for (steps, problems, tol) in [(2, 100, 1e-6), (7, 100, 1e-6), (35, 30, 2e-5)] {
        let mut cfg = ControlConfig::default();
        cfg.mpc.horizon_steps = steps;
        cfg.validate().unwrap();
        let (fast, _, _) = compare_on_random_problems(&cfg, 44, problems, tol);
        assert!(
            fast >= problems / 4,
            "N = {steps}: {fast} of {problems} fast"
        );
    }
}

/// Both paths on `total` random problems; returns how many the fast path
/// solved, how many were hard-infeasible and how many failed the certificate.
fn compare_on_random_problems(
    cfg: &ControlConfig,
    seed: u64,
    total: usize,
    tol: f64,
) -> (usize, usize, usize) {
    let cfg = *cfg;
    let mut mpc = Mpc::new(&cfg);
    mpc.clarabel_tol = 1e-10;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut fast_count, mut worst) = (0, 0.0f64);
    let (mut infeasible, mut slack_pays) = (0, 0);
    for i in 0..total {
        let case = random_case(&mut rng, &cfg);
        mpc.last_plan_xy = case.last_plan_xy.clone();
        let req = request(&case, cfg.geofence());
        let (fast, reference) = both(&mut mpc, &req);
        match fast {
            Ok(plan) => {
                fast_count += 1;
                assert_fast_kkt(&mpc, &req);
                assert!(matches!(plan.solver, MpcSolver::ActiveSet { .. }));
                assert_eq!(plan.max_slack, 0.0);
                let mut diff = (0..3)
                    .map(|j| (plan.command[j] - reference.command[j]).abs())
                    .fold(0.0, f64::max);
                for (p, q) in plan
                    .predicted_positions_m
                    .iter()
                    .zip(&reference.predicted_positions_m)
                {
                    diff = (0..3).map(|j| (p[j] - q[j]).abs()).fold(diff, f64::max);
                }
                worst = worst.max(diff);
                // Where they differ at all, the fast optimum is no worse.
                let (fast_obj, ref_obj) = objectives(&mut mpc, &req);
                assert!(
                    fast_obj <= ref_obj + 1e-10 * (1.0 + ref_obj.abs()),
                    "case {i}: objective {fast_obj} vs clarabel's {ref_obj}"
                );
                assert!(diff < tol, "case {i}: paths differ by {diff}");
            }
            // The soft optimum needs slack: clarabel's plan shows it.
            Err(FastPathMiss::HardInfeasible) => {
                infeasible += 1;
                assert!(reference.max_slack > 1e-6, "case {i}");
            }
            Err(FastPathMiss::SlackPaysOff) => {
                slack_pays += 1;
                assert!(reference.max_slack > 1e-9, "case {i}");
            }
            Err(e) => panic!("case {i}: unexpected miss {e:?}"),
        }
    }
    println!(
        "fast path {fast_count}/{total} (hard infeasible {infeasible}, slack pays off {slack_pays}), \
         worst difference {worst:.2e}"
    );
    (fast_count, infeasible, slack_pays)
}

#[test]
fn closed_loop_sequence_agrees_tick_by_tick() {
    // A flight on the model against three people, the fast path flying;
    // every tick the same problem also goes to clarabel.
    let cfg = ControlConfig::default();
    let mut mpc = Mpc::new(&cfg);
    let subjects = [
        Subject {
            floor_position_m: [-0.9, 1.45],
            radius_m: 0.25,
        },
        Subject {
            floor_position_m: [0.0, 1.55],
            radius_m: 0.25,
        },
    ];
    let mut state = MpcState {
        position_m: [1.0, -0.5, 1.0],
        ..Default::default()
    };
    mpc.clarabel_tol = 1e-10;
    let mut prev = [0.0; 3];
    let mut fast_ticks = 0;
    for tick in 0..120 {
        let target = if tick < 60 {
            [-1.4, 0.75, 1.7]
        } else {
            [0.0, 0.75, 0.9]
        };
        let req = MpcRequest {
            state,
            target_m: target,
            previous_command: prev,
            subjects: &subjects,
            fence: cfg.geofence(),
            disturbance_m_s2: [0.3, -0.2, 0.1],
            max_speed_m_s: MpcConfig::default().max_speed_m_s,
        };
        let (fast, reference) = both(&mut mpc, &req);
        let plan = mpc.solve(&req).unwrap();
        if let Ok(f) = fast {
            fast_ticks += 1;
            assert_eq!(plan, f, "solve uses the fast plan when certified");
            for j in 0..3 {
                assert!(
                    (f.command[j] - reference.command[j]).abs() < 1e-6,
                    "tick {tick}"
                );
            }
        } else {
            assert_eq!(plan.command, reference.command);
        }
        state = mpc
            .model()
            .step_state(&state, plan.command, [0.3, 0.3, 0.1]);
        prev = plan.command;
    }
    assert!(fast_ticks >= 60, "{fast_ticks} fast ticks of 120");
}

/// `solve` on a hard-infeasible tick returns clarabel's answer, identical to
/// a clarabel-only MPC's.
fn assert_falls_back(req: &MpcRequest) {
    let cfg = ControlConfig::default();
    let mut auto = Mpc::new(&cfg);
    let mut reference = Mpc::new(&cfg);
    reference.set_solver_policy(SolverPolicy::ClarabelOnly);
    let plan = auto.solve(req).unwrap();
    let want = reference.solve(req).unwrap();
    assert_eq!(
        plan.solver,
        MpcSolver::Clarabel {
            iterations: want.solver.iterations(),
            why: FastPathMiss::HardInfeasible
        }
    );
    assert_eq!(plan.command, want.command);
    assert_eq!(plan.predicted_positions_m, want.predicted_positions_m);
    assert!(plan.max_slack > 1e-3, "{}", plan.max_slack);
    assert_eq!(auto.last_plan_xy.len(), cfg.mpc.horizon_steps);
}

#[test]
fn outside_the_fence_falls_back_to_clarabel() {
    let cfg = ControlConfig::default();
    let fence = cfg.geofence();
    let req = MpcRequest {
        state: MpcState {
            position_m: [fence.max_m[0] + 0.2, 0.0, 1.2],
            velocity_m_s: [0.5, 0.0, 0.0],
            ..Default::default()
        },
        target_m: [0.0, 0.0, 1.2],
        previous_command: [0.0; 3],
        subjects: &[],
        fence,
        disturbance_m_s2: [0.0; 3],
        max_speed_m_s: MpcConfig::default().max_speed_m_s,
    };
    assert_falls_back(&req);
}

#[test]
fn inside_a_keep_out_falls_back_to_clarabel() {
    let cfg = ControlConfig::default();
    let subjects = [Subject {
        floor_position_m: [0.3, 0.0],
        radius_m: 0.25,
    }];
    let req = MpcRequest {
        state: MpcState {
            position_m: [0.0, 0.0, 1.2],
            velocity_m_s: [0.4, 0.0, 0.0],
            ..Default::default()
        },
        target_m: [1.0, 0.0, 1.2],
        previous_command: [0.0; 3],
        subjects: &subjects,
        fence: cfg.geofence(),
        disturbance_m_s2: [0.0; 3],
        max_speed_m_s: MpcConfig::default().max_speed_m_s,
    };
    assert_falls_back(&req);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    /// Any finite request, however absurd, gives a finite plan or an error.
    #[test]
    fn finite_input_never_panics_or_gives_nan(
        pos in proptest::array::uniform3(-1e6f64..1e6),
        vel in proptest::array::uniform3(-1e3f64..1e3),
        tilt in proptest::array::uniform2(-3.0f64..3.0),
        target in proptest::array::uniform3(-1e6f64..1e6),
        prev in proptest::array::uniform3(-10.0f64..10.0),
        dist in proptest::array::uniform3(-100.0f64..100.0),
        people in proptest::collection::vec(
            (proptest::array::uniform2(-5.0f64..5.0), 0.0f64..2.0), 0..4),
        near in proptest::bool::ANY,
    ) {
        let cfg = ControlConfig::default();
        let mut mpc = Mpc::new(&cfg);
        let subjects: Vec<Subject> = people
            .iter()
            .map(|&(c, r)| Subject { floor_position_m: c, radius_m: r })
            .collect();
        // Half the cases near the box, where the fast path mostly answers.
        let scale = if near { 1e-6 } else { 1.0 };
        let req = MpcRequest {
            state: MpcState {
                position_m: pos.map(|v| v * scale),
                velocity_m_s: vel.map(|v| v * scale),
                tilt_world_rad: tilt,
            },
            target_m: target.map(|v| v * scale),
            previous_command: prev,
            subjects: &subjects,
            fence: cfg.geofence(),
            disturbance_m_s2: dist,
            max_speed_m_s: MpcConfig::default().max_speed_m_s,
        };
        for _ in 0..2 {
            if let Ok(plan) = mpc.solve(&req) {
                prop_assert!(plan.command.iter().all(|v| v.is_finite()));
                prop_assert!(plan.max_slack.is_finite());
                prop_assert!(plan
                    .predicted_positions_m
                    .iter()
                    .flatten()
                    .all(|v| v.is_finite()));
            }
        }
    }
}
