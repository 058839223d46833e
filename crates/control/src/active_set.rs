//! Dense strictly convex QP by the dual active-set method of Goldfarb and
//! Idnani ("A numerically stable dual method for solving strictly convex
//! quadratic programs", Math. Programming 27, 1983), written from the paper.
//!
//! Contract: minimise `½uᵀHu + gᵀu` subject to `n_iᵀu ≥ b_i` for every
//! constraint `i` of a [`Constraints`] set, `H` symmetric positive definite
//! and given once as a [`Factor`]. The method starts at the unconstrained
//! minimum `−H⁻¹g` and adds one violated constraint at a time; every iterate
//! is the minimum over its active set with non-negative multipliers (dual
//! feasible), so the first primal-feasible iterate is the optimum. It returns
//! the minimiser, the active constraints and their multipliers (the `λ ≥ 0` of
//! `Hu + g = Σ λ_i n_i`), or an error: the constraints are infeasible, the
//! step budget ran out, or the numbers stopped being finite. Deterministic:
//! the same inputs give bit-identical outputs. No allocation after the
//! [`Workspace`] has grown to the problem's size.
//!
//! Numerics (paper §3): `J` with `J Jᵀ = H⁻¹` starts as `L⁻ᵀ` (`H = LLᵀ`) and
//! `Jᵀ N_A = [R; 0]` with `R` upper triangular is kept for the active normals
//! `N_A`; adding or dropping a constraint updates both by Givens rotations.

/// Violation below which a constraint counts as met.
pub const FEASIBILITY_TOL: f64 = 1e-9;
/// A new normal whose part outside the active span is below this fraction of
/// its length counts as linearly dependent on the active normals.
const DEPENDENCE_TOL: f64 = 1e-10;

/// The constraints `n_iᵀu ≥ b_i` as the solver sees them.
pub trait Constraints {
    /// Number of constraints.
    fn count(&self) -> usize;
    /// `s_i = n_iᵀu − b_i` for every constraint (negative: violated).
    fn slacks(&mut self, u: &[f64], s: &mut [f64]);
    /// The normal `n_i`, written into `normal` (length of `u`).
    fn normal(&self, i: usize, normal: &mut [f64]);
}

/// The inverse Cholesky factor `L⁻ᵀ` of the Hessian, column-major.
#[derive(Debug, Clone)]
pub struct Factor {
    n: usize,
    l_inv_t: Vec<f64>,
}

impl Factor {
    /// Factor a symmetric matrix given column-major (`n × n`); `None` unless it
    /// is numerically positive definite.
    pub fn new(n: usize, h_col_major: &[f64]) -> Option<Self> {
        if h_col_major.len() != n * n || h_col_major.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let h = nalgebra::DMatrix::from_column_slice(n, n, h_col_major);
        let l = h.cholesky()?.unpack();
        let l_inv_t = l
            .transpose()
            .solve_upper_triangular(&nalgebra::DMatrix::identity(n, n))?;
        let l_inv_t = l_inv_t.as_slice().to_vec();
        l_inv_t
            .iter()
            .all(|v| v.is_finite())
            .then_some(Self { n, l_inv_t })
    }

    /// Number of variables.
    pub fn n(&self) -> usize {
        self.n
    }
}

/// Why no optimum came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ActiveSetError {
    #[error("constraint {constraint} cannot be met together with the active set")]
    Infeasible { constraint: usize },
    #[error("no optimum after {steps} active-set steps")]
    StepLimit { steps: u32 },
    #[error("the iterate stopped being finite")]
    NonFinite,
    #[error("gradient has {got} entries, the factor {want}")]
    Dimension { got: usize, want: usize },
}

/// The optimum found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Outcome {
    /// Add/drop steps taken (one per pass of the paper's step 2).
    pub steps: u32,
}

/// Buffers re-used between solves; the minimiser and the active set of the
/// last successful solve are read from here.
#[derive(Debug, Clone, Default)]
pub struct Workspace {
    /// The minimiser.
    pub u: Vec<f64>,
    /// Active constraint indices, in the order they entered.
    pub active: Vec<usize>,
    /// Their multipliers, same order.
    pub multipliers: Vec<f64>,
    j: Vec<f64>,
    r: Vec<f64>,
    d: Vec<f64>,
    z: Vec<f64>,
    dual_step: Vec<f64>,
    normal: Vec<f64>,
    slacks: Vec<f64>,
    is_active: Vec<bool>,
}

/// Rotate columns `a < b` of the column-major `n`-row matrix `m` by the Givens
/// pair (c, s): `m_a ← c·m_a + s·m_b`, `m_b ← −s·m_a + c·m_b`.
fn rotate_columns(m: &mut [f64], n: usize, a: usize, b: usize, c: f64, s: f64) {
    let (left, right) = m.split_at_mut(b * n);
    let col_a = &mut left[a * n..(a + 1) * n];
    let col_b = &mut right[..n];
    for (x, y) in col_a.iter_mut().zip(col_b.iter_mut()) {
        let (xa, yb) = (*x, *y);
        *x = c * xa + s * yb;
        *y = -s * xa + c * yb;
    }
}

/// Givens pair mapping `(a, b)` onto `(hypot(a, b), 0)`.
fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    let h = a.hypot(b);
    if h == 0.0 {
        (1.0, 0.0, 0.0)
    } else {
        (a / h, b / h, h)
    }
}

impl Workspace {
    fn resize(&mut self, n: usize, m: usize) {
        self.u.resize(n, 0.0);
        self.j.resize(n * n, 0.0);
        self.r.resize(n * n, 0.0);
        self.d.resize(n, 0.0);
        self.z.resize(n, 0.0);
        self.dual_step.resize(n, 0.0);
        self.normal.resize(n, 0.0);
        self.slacks.resize(m, 0.0);
        self.is_active.clear();
        self.is_active.resize(m, false);
        self.active.clear();
        self.multipliers.clear();
    }

    /// Append the constraint whose `d = Jᵀn` is in `self.d`: rotate `d`'s tail
    /// onto entry `q` and store `d[..=q]` as R's new column.
    fn add(&mut self, n: usize, constraint: usize, multiplier: f64) {
        let q = self.active.len();
        for i in (q + 1..n).rev() {
            let (c, s, h) = givens(self.d[i - 1], self.d[i]);
            if s != 0.0 {
                self.d[i - 1] = h;
                self.d[i] = 0.0;
                rotate_columns(&mut self.j, n, i - 1, i, c, s);
            }
        }
        self.r[q * n..q * n + q + 1].copy_from_slice(&self.d[..=q]);
        self.active.push(constraint);
        self.multipliers.push(multiplier);
        self.is_active[constraint] = true;
    }

    /// Remove active entry `l`: shift R's later columns left and restore the
    /// triangle (rotations on rows l.., applied to J's columns alike).
    fn drop_active(&mut self, n: usize, l: usize) {
        let q = self.active.len();
        self.is_active[self.active[l]] = false;
        self.active.remove(l);
        self.multipliers.remove(l);
        for col in l..q - 1 {
            let (dst, src) = self.r.split_at_mut((col + 1) * n);
            dst[col * n..col * n + col + 2].copy_from_slice(&src[..col + 2]);
        }
        for col in l..q - 1 {
            let (c, s, h) = givens(self.r[col * n + col], self.r[col * n + col + 1]);
            self.r[col * n + col] = h;
            self.r[col * n + col + 1] = 0.0;
            for k in col + 1..q - 1 {
                let (x, y) = (self.r[k * n + col], self.r[k * n + col + 1]);
                self.r[k * n + col] = c * x + s * y;
                self.r[k * n + col + 1] = -s * x + c * y;
            }
            if s != 0.0 {
                rotate_columns(&mut self.j, n, col, col + 1, c, s);
            }
        }
    }

    /// Solve the QP with gradient `g`; at most `max_steps` add/drop steps.
    /// On success the minimiser, the active set and its multipliers are in
    /// `self.u`, `self.active`, `self.multipliers`.
    pub fn solve(
        &mut self,
        factor: &Factor,
        g: &[f64],
        constraints: &mut impl Constraints,
        max_steps: u32,
    ) -> Result<Outcome, ActiveSetError> {
        let n = factor.n;
        if g.len() != n {
            return Err(ActiveSetError::Dimension {
                got: g.len(),
                want: n,
            });
        }
        let m = constraints.count();
        self.resize(n, m);
        self.j.copy_from_slice(&factor.l_inv_t);
        // Unconstrained minimum u = −J Jᵀ g.
        for c in 0..n {
            self.d[c] = dot(&self.j[c * n..(c + 1) * n], g);
        }
        self.u.fill(0.0);
        for c in 0..n {
            axpy(-self.d[c], &self.j[c * n..(c + 1) * n], &mut self.u);
        }
        let mut steps = 0u32;
        loop {
            if self.u.iter().any(|v| !v.is_finite()) {
                return Err(ActiveSetError::NonFinite);
            }
            constraints.slacks(&self.u, &mut self.slacks);
            // The most violated inactive constraint (the first on ties).
            let mut worst = -FEASIBILITY_TOL;
            let mut chosen = None;
            for (i, &s) in self.slacks.iter().enumerate() {
                if s.is_nan() {
                    return Err(ActiveSetError::NonFinite);
                }
                if s < worst && !self.is_active[i] {
                    worst = s;
                    chosen = Some(i);
                }
            }
            let Some(p) = chosen else {
                return if self.multipliers.iter().all(|v| v.is_finite()) {
                    Ok(Outcome { steps })
                } else {
                    Err(ActiveSetError::NonFinite)
                };
            };
            constraints.normal(p, &mut self.normal);
            let mut slack_p = worst;
            let mut multiplier_p = 0.0;
            loop {
                steps += 1;
                if steps > max_steps {
                    return Err(ActiveSetError::StepLimit { steps: max_steps });
                }
                let q = self.active.len();
                for c in 0..n {
                    self.d[c] = dot(&self.j[c * n..(c + 1) * n], &self.normal);
                }
                // Primal step z = J₂d₂ (in the null space of the active normals)
                // and dual step r = R⁻¹d₁.
                self.z.fill(0.0);
                for c in q..n {
                    axpy(self.d[c], &self.j[c * n..(c + 1) * n], &mut self.z);
                }
                for i in (0..q).rev() {
                    let mut v = self.d[i];
                    for k in i + 1..q {
                        v -= self.r[k * n + i] * self.dual_step[k];
                    }
                    self.dual_step[i] = v / self.r[i * n + i];
                }
                // Partial step: the largest t keeping every multiplier ≥ 0.
                let mut t_dual = f64::INFINITY;
                let mut leaving = None;
                for k in 0..q {
                    if self.dual_step[k] > 0.0 {
                        let t = self.multipliers[k] / self.dual_step[k];
                        if t < t_dual {
                            t_dual = t;
                            leaving = Some(k);
                        }
                    }
                }
                // Full step: the t making constraint p active; zᵀn = |d₂|².
                let d2_sq: f64 = self.d[q..n].iter().map(|v| v * v).sum();
                let d_sq: f64 = self.d.iter().map(|v| v * v).sum();
                let independent = d2_sq > DEPENDENCE_TOL * DEPENDENCE_TOL * d_sq;
                let t_primal = if independent {
                    -slack_p / d2_sq
                } else {
                    f64::INFINITY
                };
                let t = t_dual.min(t_primal);
                if !t.is_finite() {
                    return Err(ActiveSetError::Infeasible { constraint: p });
                }
                for k in 0..q {
                    self.multipliers[k] -= t * self.dual_step[k];
                }
                multiplier_p += t;
                if independent {
                    axpy(t, &self.z, &mut self.u);
                    slack_p += t * d2_sq;
                }
                match leaving {
                    Some(l) if t_dual < t_primal => self.drop_active(n, l),
                    _ => {
                        self.add(n, p, multiplier_p);
                        break;
                    }
                }
            }
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn axpy(alpha: f64, x: &[f64], y: &mut [f64]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Dense rows `n_iᵀu ≥ b_i`.
    struct Rows {
        normals: Vec<Vec<f64>>,
        b: Vec<f64>,
    }

    impl Constraints for Rows {
        fn count(&self) -> usize {
            self.b.len()
        }
        fn slacks(&mut self, u: &[f64], s: &mut [f64]) {
            for (i, si) in s.iter_mut().enumerate() {
                *si = dot(&self.normals[i], u) - self.b[i];
            }
        }
        fn normal(&self, i: usize, normal: &mut [f64]) {
            normal.copy_from_slice(&self.normals[i]);
        }
    }

    fn spd(n: usize, seed: &[f64]) -> Vec<f64> {
        // H = MᵀM + I from a seeded square M.
        let m = nalgebra::DMatrix::from_fn(n, n, |i, j| seed[(i * n + j) % seed.len()]);
        let h = m.transpose() * &m + nalgebra::DMatrix::identity(n, n);
        h.as_slice().to_vec()
    }

    /// KKT residuals of a claimed optimum: stationarity, feasibility,
    /// multiplier signs and complementarity.
    fn check_kkt(h: &[f64], g: &[f64], rows: &mut Rows, ws: &Workspace) {
        let n = g.len();
        let mut grad: Vec<f64> = (0..n)
            .map(|i| g[i] + (0..n).map(|j| h[j * n + i] * ws.u[j]).sum::<f64>())
            .collect();
        for (&i, &l) in ws.active.iter().zip(&ws.multipliers) {
            assert!(l >= -1e-9, "multiplier {l}");
            axpy(-l, &rows.normals[i], &mut grad);
        }
        for v in grad {
            assert!(v.abs() < 1e-7, "stationarity {v}");
        }
        let mut s = vec![0.0; rows.count()];
        rows.slacks(&ws.u, &mut s);
        for (i, si) in s.iter().enumerate() {
            assert!(*si >= -1e-8, "row {i} violated by {si}");
            if ws.active.contains(&i) {
                assert!(si.abs() < 1e-8, "active row {i} has slack {si}");
            }
        }
    }

    #[test]
    fn unconstrained_minimum_without_violations() {
        let h = [2.0, 0.0, 0.0, 4.0];
        let f = Factor::new(2, &h).unwrap();
        let mut rows = Rows {
            normals: vec![vec![1.0, 0.0]],
            b: vec![-10.0],
        };
        let mut ws = Workspace::default();
        let out = ws.solve(&f, &[-2.0, 4.0], &mut rows, 10).unwrap();
        assert_eq!(out.steps, 0);
        assert!((ws.u[0] - 1.0).abs() < 1e-14 && (ws.u[1] + 1.0).abs() < 1e-14);
        assert!(ws.active.is_empty());
    }

    #[test]
    fn textbook_example() {
        // Nocedal & Wright example 16.4: min (x−1)² + (y−2.5)² over five
        // half-planes; optimum (1.4, 1.7) with constraint 0 active, λ = 0.8.
        let f = Factor::new(2, &[2.0, 0.0, 0.0, 2.0]).unwrap();
        let mut rows = Rows {
            normals: vec![
                vec![1.0, -2.0],
                vec![-1.0, -2.0],
                vec![-1.0, 2.0],
                vec![1.0, 0.0],
                vec![0.0, 1.0],
            ],
            b: vec![-2.0, -6.0, -2.0, 0.0, 0.0],
        };
        let mut ws = Workspace::default();
        ws.solve(&f, &[-2.0, -5.0], &mut rows, 10).unwrap();
        assert!((ws.u[0] - 1.4).abs() < 1e-12 && (ws.u[1] - 1.7).abs() < 1e-12);
        assert_eq!(ws.active, vec![0]);
        assert!((ws.multipliers[0] - 0.8).abs() < 1e-12);
    }

    #[test]
    fn infeasible_is_reported() {
        let f = Factor::new(1, &[1.0]).unwrap();
        let mut rows = Rows {
            normals: vec![vec![1.0], vec![-1.0]],
            b: vec![1.0, 0.0],
        };
        let mut ws = Workspace::default();
        let e = ws.solve(&f, &[0.0], &mut rows, 10).unwrap_err();
        assert!(matches!(e, ActiveSetError::Infeasible { .. }), "{e:?}");
    }

    #[test]
    fn step_limit_is_reported() {
        let f = Factor::new(2, &[1.0, 0.0, 0.0, 1.0]).unwrap();
        let mut rows = Rows {
            normals: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
            b: vec![1.0, 1.0],
        };
        let mut ws = Workspace::default();
        assert_eq!(
            ws.solve(&f, &[0.0, 0.0], &mut rows, 1).unwrap_err(),
            ActiveSetError::StepLimit { steps: 1 }
        );
        ws.solve(&f, &[0.0, 0.0], &mut rows, 2).unwrap();
    }

    #[test]
    fn not_positive_definite_has_no_factor() {
        assert!(Factor::new(2, &[1.0, 2.0, 2.0, 1.0]).is_none());
        assert!(Factor::new(1, &[f64::NAN]).is_none());
        assert!(Factor::new(2, &[1.0]).is_none());
    }

    proptest! {
        /// Random problems that are feasible by construction (every row holds
        /// at a known point with margin) satisfy the KKT conditions; redundant
        /// copies of rows exercise the dependence test and the drops.
        #[test]
        fn random_feasible_problems_meet_kkt(
            n in 1usize..7,
            seed in proptest::collection::vec(-1.0f64..1.0, 49),
            g in proptest::collection::vec(-5.0f64..5.0, 7),
            raw in proptest::collection::vec(
                (proptest::collection::vec(-1.0f64..1.0, 7), 0.0f64..1.0), 1..16),
            feasible_point in proptest::collection::vec(-1.0f64..1.0, 7),
        ) {
            let h = spd(n, &seed);
            let f = Factor::new(n, &h).unwrap();
            let mut normals = Vec::new();
            let mut b = Vec::new();
            for (row, margin) in &raw {
                let nrm = row[..n].to_vec();
                let at = dot(&nrm, &feasible_point[..n]);
                normals.push(nrm.clone());
                b.push(at - margin);
                // An exact duplicate: linearly dependent on the first.
                normals.push(nrm);
                b.push(at - margin);
            }
            let mut rows = Rows { normals, b };
            let mut ws = Workspace::default();
            ws.solve(&f, &g[..n], &mut rows, 1000).unwrap();
            check_kkt(&h, &g[..n], &mut rows, &ws);
        }
    }
}
