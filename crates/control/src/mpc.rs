//! Position MPC: one quadratic program per tick, solved exactly by a fast
//! dense active-set path when it can be certified, else by clarabel.
//!
//! Contract (`docs/control.md` §2 writes the maths out):
//! - Decision vector `z = [u₀ … u_{N−1} | x₁ … x_N | σ₁ … σ_N | τ₁ … τ_N]`: per stage the
//!   command (world tilt x, world tilt y in rad, vertical speed m/s), the
//!   predicted state (p_x, v_x, θ_x, p_y, v_y, θ_y, p_z, v_z) and two slacks
//!   (horizontal rows, vertical fence rows).
//! - Hard constraints: the dynamics of [`DiscreteModel`] and the command
//!   limits (|tilt| ≤ max tilt, |w| ≤ max vertical speed). Soft constraints
//!   (exact penalty on the stage's slack): the geofence shrunk by the
//!   tightening, |v_x|,|v_y| ≤ max speed, and per subject the half-space
//!   `n·(p − c) ≥ r + keep_out + tightening`, `n` the unit direction from the
//!   subject to the stage's linearisation point (the previous plan shifted by
//!   one tick, else the current position). Every such half-space lies outside
//!   the keep-out circle, so a plan with zero slack never enters it.
//! - One clarabel solver is kept per problem structure (number of subjects)
//!   and re-used through `update_q` / `update_A` / `update_b`; the structure
//!   changes only when the subject count does, which rebuilds it.
//! - Fast path (§2.6): the states are affine in the inputs, so with every
//!   slack at zero the problem condenses to a dense strictly convex QP in the
//!   3N inputs with a constant Hessian (factored once in [`Mpc::new`]). It is
//!   solved by the Goldfarb–Idnani dual method ([`crate::active_set`]) and its
//!   optimum is accepted only if it is provably the optimum of this tick's soft
//!   QP too: per stage the multipliers of the horizontal rows, and those of the
//!   vertical fence rows, each sum to at most `slack_linear`. Otherwise (hard
//!   QP infeasible, step cap, certificate failed) clarabel solves the soft QP
//!   as before. [`MpcPlan::solver`] says which path answered.
//! - No clock: the report carries iteration counts, never times.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

use crate::active_set::{ActiveSetError, Constraints, Factor, Workspace};
use crate::config::{Aabb, ControlConfig, MpcConfig};
use crate::model::{DiscreteModel, lqr_terminal_xy, lqr_terminal_z};

/// A person as the controller sees them: a vertical cylinder standing on the
/// floor at `floor_position_m` (world x, y) with radius `radius_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subject {
    pub floor_position_m: [f64; 2],
    pub radius_m: f64,
}

/// The MPC's initial state, world frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MpcState {
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// Current tilt expressed along world x and y, rad.
    pub tilt_world_rad: [f64; 2],
}

/// One tick's problem.
#[derive(Debug, Clone, Copy)]
pub struct MpcRequest<'a> {
    pub state: MpcState,
    pub target_m: [f64; 3],
    /// The command applied last tick (world tilt x, y rad; vertical speed m/s),
    /// the reference of the input-rate cost.
    pub previous_command: [f64; 3],
    pub subjects: &'a [Subject],
    /// The geofence before tightening.
    pub fence: Aabb,
    /// Estimated unmodelled acceleration (world x, y, z), m/s², held over the horizon.
    pub disturbance_m_s2: [f64; 3],
    /// Horizontal speed limit per world axis for this plan
    /// (`ControlConfig::max_speed_m_s`: lower for an uncertain pose).
    pub max_speed_m_s: f64,
}

/// The first command of the solved plan and what the solver reported.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcPlan {
    /// World tilt x, world tilt y (rad), vertical speed (m/s).
    pub command: [f64; 3],
    /// Which path solved this tick's QP, with its iteration count.
    pub solver: MpcSolver,
    /// Largest soft-constraint slack in the plan; > 0 means the plan predicts
    /// a constraint cannot be met (m or m/s).
    pub max_slack: f64,
    /// Predicted positions of stages 1..=N.
    pub predicted_positions_m: Vec<[f64; 3]>,
}

/// The path that produced a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpcSolver {
    /// The condensed hard QP by the dual active-set method, certified optimal
    /// for the soft QP; `iterations` counts its add/drop steps.
    ActiveSet { iterations: u32 },
    /// clarabel on the full soft QP; `iterations` are interior-point
    /// iterations, `why` says why the fast path did not answer.
    Clarabel { iterations: u32, why: FastPathMiss },
}

impl MpcSolver {
    /// The iterations of whichever path answered.
    pub fn iterations(&self) -> u32 {
        match *self {
            Self::ActiveSet { iterations } | Self::Clarabel { iterations, .. } => iterations,
        }
    }
}

/// Why the active-set path handed the tick to clarabel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FastPathMiss {
    /// [`SolverPolicy::ClarabelOnly`].
    Forced,
    /// The Hessian did not factor (cannot happen for a validated config).
    NoFactor,
    /// The constraints cannot all hold with zero slack.
    HardInfeasible,
    /// The active-set step cap was reached.
    StepLimit,
    /// The iterate stopped being finite (absurdly large inputs).
    NonFinite,
    /// The hard optimum is not the soft optimum: some stage's multipliers sum
    /// above `slack_linear`, so a slack pays off.
    SlackPaysOff,
}

/// Which paths [`Mpc::solve`] may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverPolicy {
    /// The active-set path first, clarabel when it cannot certify.
    #[default]
    Auto,
    /// clarabel only (the reference the fast path is tested and benched against).
    ClarabelOnly,
}

/// Why no plan came out.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MpcError {
    #[error("mpc request field {field} is not finite")]
    NonFinite { field: &'static str },
    #[error("mpc request speed limit {max_speed_m_s} m/s is not positive")]
    SpeedLimit { max_speed_m_s: f64 },
    #[error("clarabel setup failed: {0}")]
    Setup(String),
    #[error("clarabel data update failed: {0}")]
    Update(String),
    #[error("clarabel stopped with status {status} after {iterations} iterations")]
    NotSolved { status: String, iterations: u32 },
}

const NU: usize = 3;
const NX: usize = 8;

mod condensed;
use condensed::{Condensed, FastBuffers, HardProblem, HardRow, RowKind, sym_upper_mul_add};

/// The MPC and its cached solver.
pub struct Mpc {
    cfg: MpcConfig,
    model: DiscreteModel,
    max_tilt_rad: f64,
    max_vz_m_s: f64,
    terminal_xy: Matrix3<f64>,
    terminal_z: Matrix2<f64>,
    p: CscMatrix<f64>,
    solver: Option<(usize, DefaultSolver<f64>)>,
    /// Last plan's predicted horizontal positions, for the linearisation.
    last_plan_xy: Vec<[f64; 2]>,
    /// Solver rebuilds so far (structure changes), for diagnostics and tests.
    pub rebuilds: u64,
    policy: SolverPolicy,
    /// clarabel's gap and feasibility tolerance (1e-6; tests tighten it to
    /// compare the two paths well below the flight tolerance).
    clarabel_tol: f64,
    /// The condensed problem's constant parts; `None` if the Hessian did not factor.
    condensed: Option<Condensed>,
    fast_buffers: FastBuffers,
}

impl Mpc {
    /// Build the MPC for a validated configuration.
    pub fn new(config: &ControlConfig) -> Self {
        let cfg = config.mpc;
        let dt_s = 1.0 / skyframe_msgs::Tick::RATE_HZ as f64;
        let model = DiscreteModel::new(&config.airframe, dt_s);
        let terminal_xy = lqr_terminal_xy(
            &model,
            Matrix3::from_diagonal(&Vector3::new(
                cfg.weight_position_xy,
                cfg.weight_velocity,
                0.0,
            )),
            cfg.weight_input,
        );
        let terminal_z = lqr_terminal_z(
            &model,
            Matrix2::from_diagonal(&Vector2::new(cfg.weight_position_z, cfg.weight_velocity)),
            cfg.weight_input,
        );
        let mut mpc = Self {
            cfg,
            model,
            max_tilt_rad: config.limits.max_tilt_deg.to_radians(),
            max_vz_m_s: config.limits.max_vertical_speed_m_s,
            terminal_xy,
            terminal_z,
            p: CscMatrix::zeros((0, 0)),
            solver: None,
            last_plan_xy: Vec::new(),
            rebuilds: 0,
            policy: SolverPolicy::Auto,
            clarabel_tol: 1e-6,
            condensed: None,
            fast_buffers: FastBuffers::default(),
        };
        mpc.p = mpc.build_p();
        mpc.condensed = Condensed::new(&mpc.model, mpc.n(), &mpc.p);
        mpc
    }

    /// Choose which paths [`Mpc::solve`] may use (default [`SolverPolicy::Auto`]).
    pub fn set_solver_policy(&mut self, policy: SolverPolicy) {
        self.policy = policy;
    }

    /// The prediction model (one tick).
    pub fn model(&self) -> &DiscreteModel {
        &self.model
    }

    /// Forget the previous plan (after a fallback, a hold on attitude, a jump).
    pub fn reset_plan(&mut self) {
        self.last_plan_xy.clear();
    }

    fn n(&self) -> usize {
        self.cfg.horizon_steps
    }
    fn iu(&self, k: usize, i: usize) -> usize {
        NU * k + i
    }
    /// Column of state component `j` at stage `k` (1-based stage).
    fn ix(&self, k: usize, j: usize) -> usize {
        NU * self.n() + NX * (k - 1) + j
    }
    /// Slack of stage `k`'s horizontal constraints (fence x/y, speed, keep-out).
    fn is(&self, k: usize) -> usize {
        (NU + NX) * self.n() + (k - 1)
    }
    /// Slack of stage `k`'s vertical fence rows: a separate variable keeps the
    /// vertical chain decoupled from the horizontal one in the KKT system.
    fn iz_slack(&self, k: usize) -> usize {
        (NU + NX + 1) * self.n() + (k - 1)
    }
    fn n_vars(&self) -> usize {
        (NU + NX + 2) * self.n()
    }

    /// The constant Hessian (upper triangle).
    fn build_p(&self) -> CscMatrix<f64> {
        let n = self.n();
        let c = &self.cfg;
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut put = |r: usize, col: usize, v: f64| {
            let (r, col) = if r <= col { (r, col) } else { (col, r) };
            rows.push(r);
            cols.push(col);
            vals.push(v);
        };
        for k in 0..n {
            for i in 0..NU {
                let rate_terms = if k + 1 < n { 2.0 } else { 1.0 };
                put(
                    self.iu(k, i),
                    self.iu(k, i),
                    c.weight_input + rate_terms * c.weight_input_rate,
                );
                if k + 1 < n {
                    put(self.iu(k, i), self.iu(k + 1, i), -c.weight_input_rate);
                }
            }
        }
        for k in 1..=n {
            if k < n {
                for axis in 0..2 {
                    put(
                        self.ix(k, 3 * axis),
                        self.ix(k, 3 * axis),
                        c.weight_position_xy,
                    );
                    put(
                        self.ix(k, 3 * axis + 1),
                        self.ix(k, 3 * axis + 1),
                        c.weight_velocity,
                    );
                }
                put(self.ix(k, 6), self.ix(k, 6), c.weight_position_z);
                put(self.ix(k, 7), self.ix(k, 7), c.weight_velocity);
            } else {
                for axis in 0..2 {
                    for a in 0..3 {
                        for b in a..3 {
                            put(
                                self.ix(k, 3 * axis + a),
                                self.ix(k, 3 * axis + b),
                                self.terminal_xy[(a, b)],
                            );
                        }
                    }
                }
                for a in 0..2 {
                    for b in a..2 {
                        put(
                            self.ix(k, 6 + a),
                            self.ix(k, 6 + b),
                            self.terminal_z[(a, b)],
                        );
                    }
                }
            }
            put(self.is(k), self.is(k), c.slack_quadratic);
            put(self.iz_slack(k), self.iz_slack(k), c.slack_quadratic);
        }
        let nv = self.n_vars();
        CscMatrix::new_from_triplets(nv, nv, rows, cols, vals)
    }

    fn build_q(&self, target_m: [f64; 3], previous_command: [f64; 3]) -> Vec<f64> {
        let n = self.n();
        let c = &self.cfg;
        let mut q = vec![0.0; self.n_vars()];
        for i in 0..NU {
            q[self.iu(0, i)] = -c.weight_input_rate * previous_command[i];
        }
        for k in 1..=n {
            if k < n {
                for axis in 0..2 {
                    q[self.ix(k, 3 * axis)] = -c.weight_position_xy * target_m[axis];
                }
                q[self.ix(k, 6)] = -c.weight_position_z * target_m[2];
            } else {
                for axis in 0..2 {
                    for a in 0..3 {
                        q[self.ix(k, 3 * axis + a)] = -self.terminal_xy[(a, 0)] * target_m[axis];
                    }
                }
                for a in 0..2 {
                    q[self.ix(k, 6 + a)] = -self.terminal_z[(a, 0)] * target_m[2];
                }
            }
            q[self.is(k)] = c.slack_linear;
            q[self.iz_slack(k)] = c.slack_linear;
        }
        q
    }

    /// Unit normals of every (stage, subject) keep-out half-space.
    fn keep_out_normals(&self, req: &MpcRequest) -> Vec<[f64; 2]> {
        let n = self.n();
        let here = [req.state.position_m[0], req.state.position_m[1]];
        // The previous plan is trusted only when it starts near where we are.
        let plan_ok = self.last_plan_xy.len() == n && {
            let p = self.last_plan_xy[0];
            (p[0] - here[0]).hypot(p[1] - here[1]) < 0.5
        };
        let mut normals = Vec::with_capacity(n * req.subjects.len());
        for k in 1..=n {
            let lin = if plan_ok {
                self.last_plan_xy[k.min(n - 1)]
            } else {
                here
            };
            for s in req.subjects {
                let c = s.floor_position_m;
                let candidates = [lin, here];
                let mut normal = [1.0, 0.0];
                for p in candidates {
                    let d = [p[0] - c[0], p[1] - c[1]];
                    let len = d[0].hypot(d[1]);
                    if len > 1e-6 {
                        normal = [d[0] / len, d[1] / len];
                        break;
                    }
                }
                normals.push(normal);
            }
        }
        normals
    }

    /// Constraint matrix, right-hand side and cones.
    fn build_constraints(
        &self,
        req: &MpcRequest,
        normals: &[[f64; 2]],
    ) -> (CscMatrix<f64>, Vec<f64>, Vec<SupportedConeT<f64>>) {
        let n = self.n();
        let ns = req.subjects.len();
        let (mut rows, mut cols, mut vals) = (Vec::new(), Vec::new(), Vec::new());
        let mut b = Vec::new();
        let mut row = 0usize;
        let mut put = |r: usize, c: usize, v: f64| {
            rows.push(r);
            cols.push(c);
            vals.push(v);
        };
        let x0 = &req.state;
        let x0_axis = |axis: usize| -> Vector3<f64> {
            Vector3::new(
                x0.position_m[axis],
                x0.velocity_m_s[axis],
                x0.tilt_world_rad[axis],
            )
        };
        let d = req.disturbance_m_s2;
        // Dynamics: x_k − A x_{k−1} − B u_{k−1} = E d.
        for k in 1..=n {
            for (axis, &d_axis) in d.iter().enumerate().take(2) {
                let ed = self.model.e_xy * d_axis;
                let ax0 = self.model.a_xy * x0_axis(axis) + ed;
                for j in 0..3 {
                    put(row, self.ix(k, 3 * axis + j), 1.0);
                    if k > 1 {
                        for l in j..3 {
                            put(row, self.ix(k - 1, 3 * axis + l), -self.model.a_xy[(j, l)]);
                        }
                        b.push(ed[j]);
                    } else {
                        b.push(ax0[j]);
                    }
                    put(row, self.iu(k - 1, axis), -self.model.b_xy[j]);
                    row += 1;
                }
            }
            let ez = self.model.e_z * d[2];
            let az0 = self.model.a_z * Vector2::new(x0.position_m[2], x0.velocity_m_s[2]) + ez;
            for j in 0..2 {
                put(row, self.ix(k, 6 + j), 1.0);
                if k > 1 {
                    for l in j..2 {
                        put(row, self.ix(k - 1, 6 + l), -self.model.a_z[(j, l)]);
                    }
                    b.push(ez[j]);
                } else {
                    b.push(az0[j]);
                }
                put(row, self.iu(k - 1, 2), -self.model.b_z[j]);
                row += 1;
            }
        }
        let n_eq = row;
        // Command limits.
        let u_max = [self.max_tilt_rad, self.max_tilt_rad, self.max_vz_m_s];
        for k in 0..n {
            for (i, &lim) in u_max.iter().enumerate() {
                for sign in [1.0, -1.0] {
                    put(row, self.iu(k, i), sign);
                    b.push(lim);
                    row += 1;
                }
            }
        }
        // Slack non-negative.
        for k in 1..=n {
            for col in [self.is(k), self.iz_slack(k)] {
                put(row, col, -1.0);
                b.push(0.0);
                row += 1;
            }
        }
        // Soft state constraints.
        let t = self.cfg.tightening_m;
        let lo = req.fence.min_m.map(|v| v + t);
        let hi = req.fence.max_m.map(|v| v - t);
        let pos_col = [0, 3, 6];
        for k in 1..=n {
            for i in 0..3 {
                let slack = if i == 2 { self.iz_slack(k) } else { self.is(k) };
                put(row, self.ix(k, pos_col[i]), 1.0);
                put(row, slack, -1.0);
                b.push(hi[i]);
                row += 1;
                put(row, self.ix(k, pos_col[i]), -1.0);
                put(row, slack, -1.0);
                b.push(-lo[i]);
                row += 1;
            }
            for vel_col in [1, 4] {
                for sign in [1.0, -1.0] {
                    put(row, self.ix(k, vel_col), sign);
                    put(row, self.is(k), -1.0);
                    b.push(req.max_speed_m_s);
                    row += 1;
                }
            }
            for (j, s) in req.subjects.iter().enumerate() {
                let nrm = normals[(k - 1) * ns + j];
                let c = s.floor_position_m;
                let r = s.radius_m + self.cfg.keep_out_m + t;
                put(row, self.ix(k, 0), -nrm[0]);
                put(row, self.ix(k, 3), -nrm[1]);
                put(row, self.is(k), -1.0);
                b.push(-(r + nrm[0] * c[0] + nrm[1] * c[1]));
                row += 1;
            }
        }
        let cones = vec![
            SupportedConeT::ZeroConeT(n_eq),
            SupportedConeT::NonnegativeConeT(row - n_eq),
        ];
        let a = CscMatrix::new_from_triplets(row, self.n_vars(), rows, cols, vals);
        (a, b, cones)
    }

    fn settings(&self) -> Result<DefaultSettings<f64>, MpcError> {
        DefaultSettingsBuilder::default()
            .verbose(false)
            .presolve_enable(false)
            .input_sparse_dropzeros(false)
            .max_iter(self.cfg.max_iterations)
            // Centimetre-level plans need far less than the 1e-8 defaults.
            .tol_gap_abs(self.clarabel_tol)
            .tol_gap_rel(self.clarabel_tol)
            .tol_feas(self.clarabel_tol)
            .tol_ktratio(10.0 * self.clarabel_tol)
            .iterative_refinement_reltol(1e-10)
            .iterative_refinement_abstol(1e-10)
            .iterative_refinement_max_iter(3)
            .build()
            .map_err(|e| MpcError::Setup(e.to_string()))
    }

    /// Solve this tick's problem; on success the plan is kept for the next
    /// tick's linearisation.
    pub fn solve(&mut self, req: &MpcRequest) -> Result<MpcPlan, MpcError> {
        check_request(req)?;
        let normals = self.keep_out_normals(req);
        let fast = match self.policy {
            SolverPolicy::Auto => self.solve_active_set(req, &normals),
            SolverPolicy::ClarabelOnly => Err(FastPathMiss::Forced),
        };
        let plan = match fast {
            Ok(plan) => plan,
            Err(miss) => self.solve_clarabel(req, &normals, miss)?,
        };
        self.last_plan_xy = plan
            .predicted_positions_m
            .iter()
            .map(|p| [p[0], p[1]])
            .collect();
        Ok(plan)
    }

    /// The soft QP by clarabel (the reference path); `miss` is why the fast
    /// path did not answer.
    fn solve_clarabel(
        &mut self,
        req: &MpcRequest,
        normals: &[[f64; 2]],
        miss: FastPathMiss,
    ) -> Result<MpcPlan, MpcError> {
        let ns = req.subjects.len();
        let q = self.build_q(req.target_m, req.previous_command);
        let (a, b, cones) = self.build_constraints(req, normals);
        let reuse = matches!(&self.solver, Some((count, _)) if *count == ns);
        if reuse {
            if let Some((_, solver)) = self.solver.as_mut() {
                let updated = solver
                    .update_q(&q)
                    .and_then(|()| solver.update_A(&a))
                    .and_then(|()| solver.update_b(&b));
                if let Err(e) = updated {
                    // Half-updated data must not be solved again: rebuild next tick.
                    self.solver = None;
                    return Err(MpcError::Update(e.to_string()));
                }
            }
        } else {
            let solver = DefaultSolver::new(&self.p, &q, &a, &b, &cones, self.settings()?)
                .map_err(|e| MpcError::Setup(e.to_string()))?;
            self.solver = Some((ns, solver));
            self.rebuilds += 1;
        }
        let Some((_, solver)) = self.solver.as_mut() else {
            return Err(MpcError::Setup("no solver".into()));
        };
        solver.solve();
        let status = solver.solution.status;
        let iterations = solver.info.iterations;
        if !matches!(status, SolverStatus::Solved | SolverStatus::AlmostSolved) {
            self.last_plan_xy.clear();
            return Err(MpcError::NotSolved {
                status: format!("{status:?}"),
                iterations,
            });
        }
        let x = solver.solution.x.clone();
        if x.iter().any(|v| !v.is_finite()) {
            self.last_plan_xy.clear();
            return Err(MpcError::NotSolved {
                status: "non-finite solution".into(),
                iterations,
            });
        }
        let n = self.n();
        let u_max = [self.max_tilt_rad, self.max_tilt_rad, self.max_vz_m_s];
        // The IPM satisfies the bounds to its tolerance; clamp the rest off.
        let command = [0, 1, 2].map(|i| x[self.iu(0, i)].clamp(-u_max[i], u_max[i]));
        let predicted_positions_m: Vec<[f64; 3]> = (1..=n)
            .map(|k| [x[self.ix(k, 0)], x[self.ix(k, 3)], x[self.ix(k, 6)]])
            .collect();
        let max_slack = (1..=n)
            .flat_map(|k| [x[self.is(k)], x[self.iz_slack(k)]])
            .fold(0.0, f64::max);
        Ok(MpcPlan {
            command,
            solver: MpcSolver::Clarabel {
                iterations,
                why: miss,
            },
            max_slack,
            predicted_positions_m,
        })
    }

    /// The fast path (`docs/control.md` §2.6): the condensed hard QP by the
    /// dual active-set method, accepted only with the soft-optimality
    /// certificate.
    fn solve_active_set(
        &mut self,
        req: &MpcRequest,
        normals: &[[f64; 2]],
    ) -> Result<MpcPlan, FastPathMiss> {
        let mut buffers = std::mem::take(&mut self.fast_buffers);
        let result = self.active_set_with(req, normals, &mut buffers);
        self.fast_buffers = buffers;
        result
    }

    fn active_set_with(
        &self,
        req: &MpcRequest,
        normals: &[[f64; 2]],
        buf: &mut FastBuffers,
    ) -> Result<MpcPlan, FastPathMiss> {
        let Some(cond) = &self.condensed else {
            return Err(FastPathMiss::NoFactor);
        };
        let n = self.n();
        let nu = NU * n;
        self.free_response(req, &mut buf.x_bar);
        // g = Mᵀ(P m + q) with z = M u + m, m = (0, x̄, 0, 0): the soft QP's
        // objective at zero slack, up to a constant.
        let q = self.build_q(req.target_m, req.previous_command);
        buf.offset.clear();
        buf.offset.resize(self.n_vars(), 0.0);
        buf.offset[nu..nu + NX * n].copy_from_slice(&buf.x_bar);
        buf.gradient_full.clear();
        buf.gradient_full.extend_from_slice(&q);
        sym_upper_mul_add(&self.p, &buf.offset, &mut buf.gradient_full);
        buf.gradient.clear();
        buf.gradient.extend_from_slice(&buf.gradient_full[..nu]);
        cond.markov
            .add_gamma_t(&buf.gradient_full[nu..nu + NX * n], &mut buf.gradient);
        self.hard_rows(req, normals, &mut buf.rows);
        let mut problem = HardProblem {
            markov: &cond.markov,
            rows: &buf.rows,
            x_bar: &buf.x_bar,
            trajectory: &mut buf.trajectory,
        };
        let outcome = buf
            .workspace
            .solve(&cond.factor, &buf.gradient, &mut problem, cond.max_steps)
            .map_err(|e| match e {
                ActiveSetError::Infeasible { .. } => FastPathMiss::HardInfeasible,
                ActiveSetError::StepLimit { .. } => FastPathMiss::StepLimit,
                // Dimension cannot occur (g is built at the factor's size);
                // it is mapped, not unwrapped.
                ActiveSetError::NonFinite | ActiveSetError::Dimension { .. } => {
                    FastPathMiss::NonFinite
                }
            })?;
        // Certificate: with σ = τ = 0 the soft QP's KKT conditions hold iff
        // each stage's slack multiplier ν = slack_linear − Σλ is ≥ 0.
        buf.stage_sums.clear();
        buf.stage_sums.resize(2 * n, 0.0);
        let ws = &buf.workspace;
        for (&row, &lambda) in ws.active.iter().zip(&ws.multipliers) {
            if let Some(slot) = buf.rows[row].kind.slack_slot() {
                buf.stage_sums[slot] += lambda;
            }
        }
        if buf
            .stage_sums
            .iter()
            .any(|&sum| sum > self.cfg.slack_linear)
        {
            return Err(FastPathMiss::SlackPaysOff);
        }
        cond.markov
            .trajectory(&buf.x_bar, &ws.u, &mut buf.trajectory);
        let x = &buf.trajectory;
        if x.iter().any(|v| !v.is_finite()) {
            return Err(FastPathMiss::NonFinite);
        }
        let u_max = [self.max_tilt_rad, self.max_tilt_rad, self.max_vz_m_s];
        // Bounds hold to FEASIBILITY_TOL; clamp the rest off.
        let command = [0, 1, 2].map(|i| ws.u[i].clamp(-u_max[i], u_max[i]));
        let predicted_positions_m = (0..n)
            .map(|k| [x[NX * k], x[NX * k + 3], x[NX * k + 6]])
            .collect();
        Ok(MpcPlan {
            command,
            solver: MpcSolver::ActiveSet {
                iterations: outcome.steps,
            },
            max_slack: 0.0,
            predicted_positions_m,
        })
    }

    /// The states with every input zero, `x̄` (stage k's state j at `8(k−1)+j`).
    fn free_response(&self, req: &MpcRequest, out: &mut Vec<f64>) {
        let s = &req.state;
        let d = req.disturbance_m_s2;
        let mut axes = [0, 1].map(|a| [s.position_m[a], s.velocity_m_s[a], s.tilt_world_rad[a]]);
        let mut vertical = [s.position_m[2], s.velocity_m_s[2]];
        out.clear();
        for _ in 0..self.n() {
            for (a, x) in axes.iter_mut().enumerate() {
                *x = self.model.step_xy(*x, 0.0, d[a]);
                out.extend_from_slice(x);
            }
            vertical = self.model.step_z(vertical, 0.0, d[2]);
            out.extend_from_slice(&vertical);
        }
    }

    /// The hard QP's rows, in the order of [`Mpc::build_constraints`]'s
    /// inequality rows without the slack signs, each `a(z) ≤ rhs` with
    /// `rhs` its `b` entry.
    fn hard_rows(&self, req: &MpcRequest, normals: &[[f64; 2]], rows: &mut Vec<HardRow>) {
        let n = self.n();
        let ns = req.subjects.len();
        rows.clear();
        let u_max = [self.max_tilt_rad, self.max_tilt_rad, self.max_vz_m_s];
        for k in 0..n {
            for (i, &lim) in u_max.iter().enumerate() {
                for sign in [1.0, -1.0] {
                    rows.push(HardRow {
                        kind: RowKind::Input { k, i, sign },
                        rhs: lim,
                    });
                }
            }
        }
        let t = self.cfg.tightening_m;
        let lo = req.fence.min_m.map(|v| v + t);
        let hi = req.fence.max_m.map(|v| v - t);
        let pos_col = [0, 3, 6];
        for k in 1..=n {
            for i in 0..3 {
                let j = pos_col[i];
                rows.push(HardRow {
                    kind: RowKind::State { k, j, sign: 1.0 },
                    rhs: hi[i],
                });
                rows.push(HardRow {
                    kind: RowKind::State { k, j, sign: -1.0 },
                    rhs: -lo[i],
                });
            }
            for j in [1, 4] {
                for sign in [1.0, -1.0] {
                    rows.push(HardRow {
                        kind: RowKind::State { k, j, sign },
                        rhs: req.max_speed_m_s,
                    });
                }
            }
            for (jx, s) in req.subjects.iter().enumerate() {
                let normal = normals[(k - 1) * ns + jx];
                let c = s.floor_position_m;
                let r = s.radius_m + self.cfg.keep_out_m + t;
                rows.push(HardRow {
                    kind: RowKind::KeepOut { k, normal },
                    rhs: -(r + normal[0] * c[0] + normal[1] * c[1]),
                });
            }
        }
    }
}

fn check_request(req: &MpcRequest) -> Result<(), MpcError> {
    let s = &req.state;
    let groups: [(&'static str, &[f64]); 8] = [
        ("disturbance_m_s2", &req.disturbance_m_s2),
        ("max_speed_m_s", &[req.max_speed_m_s]),
        ("state.position_m", &s.position_m),
        ("state.velocity_m_s", &s.velocity_m_s),
        ("state.tilt_world_rad", &s.tilt_world_rad),
        ("target_m", &req.target_m),
        ("previous_command", &req.previous_command),
        ("fence", &[req.fence.min_m, req.fence.max_m].concat()),
    ];
    for (field, values) in groups {
        if values.iter().any(|v| !v.is_finite()) {
            return Err(MpcError::NonFinite { field });
        }
    }
    for s in req.subjects {
        if !(s.floor_position_m.iter().all(|v| v.is_finite()) && s.radius_m.is_finite()) {
            return Err(MpcError::NonFinite { field: "subjects" });
        }
    }
    if req.max_speed_m_s <= 0.0 {
        return Err(MpcError::SpeedLimit {
            max_speed_m_s: req.max_speed_m_s,
        });
    }
    Ok(())
}

#[cfg(test)]
#[path = "mpc_fast_tests.rs"]
mod fast_tests;

#[cfg(test)]
#[path = "mpc_tests.rs"]
mod tests;
