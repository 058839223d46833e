//! The condensed QP's building blocks (`docs/control.md` §2.6): Γ by its Markov
//! parameters, the factored Hessian, the hard constraint rows of the active-set fast
//! path and its per-tick buffers.

use super::*;

/// `y += P x` for a symmetric matrix stored as its upper triangle.
pub(super) fn sym_upper_mul_add(p: &CscMatrix<f64>, x: &[f64], y: &mut [f64]) {
    for col in 0..p.n {
        for idx in p.colptr[col]..p.colptr[col + 1] {
            let (row, v) = (p.rowval[idx], p.nzval[idx]);
            y[row] += v * x[col];
            if row != col {
                y[col] += v * x[row];
            }
        }
    }
}

/// The condensed problem's constant parts (`docs/control.md` §2.6): Γ (by
/// its Markov parameters) and the factored Hessian `H = MᵀPM`.
pub(super) struct Condensed {
    pub(super) markov: Markov,
    pub(super) factor: Factor,
    /// Active-set step cap before clarabel takes over.
    pub(super) max_steps: u32,
}

impl Condensed {
    pub(super) fn new(model: &DiscreteModel, n: usize, p: &CscMatrix<f64>) -> Option<Self> {
        let markov = Markov::new(model, n);
        let nu = NU * n;
        // Column c of H = MᵀPM, M = [I; Γ; 0; 0] (u onto the decision vector
        // at zero slack), with the same sparse products as the per-tick gradient.
        let mut h = vec![0.0; nu * nu];
        let zeros = vec![0.0; NX * n];
        let mut unit = vec![0.0; nu];
        let mut column = Vec::new();
        let mut z = vec![0.0; p.n];
        let mut pz = vec![0.0; p.n];
        for c in 0..nu {
            unit[c] = 1.0;
            markov.trajectory(&zeros, &unit, &mut column);
            unit[c] = 0.0;
            z.fill(0.0);
            z[c] = 1.0;
            z[nu..nu + NX * n].copy_from_slice(&column);
            pz.fill(0.0);
            sym_upper_mul_add(p, &z, &mut pz);
            let h_col = &mut h[c * nu..(c + 1) * nu];
            h_col.copy_from_slice(&pz[..nu]);
            markov.add_gamma_t(&pz[nu..nu + NX * n], h_col);
        }
        // Symmetric up to rounding; use the exact mean.
        for r in 0..nu {
            for c in r + 1..nu {
                let mean = 0.5 * (h[c * nu + r] + h[r * nu + c]);
                h[c * nu + r] = mean;
                h[r * nu + c] = mean;
            }
        }
        Some(Self {
            markov,
            factor: Factor::new(nu, &h)?,
            // Every step adds or drops one of at most nu independent normals;
            // a few drops per addition is generous.
            max_steps: u32::try_from(4 * nu).unwrap_or(u32::MAX),
        })
    }
}

/// The Markov parameters `A^m B`, m = 0..N−1, per horizontal axis and
/// vertically: the model is time-invariant, so Γ is block Toeplitz and these
/// define it.
pub(super) struct Markov {
    pub(super) xy: Vec<Vector3<f64>>,
    pub(super) z: Vec<Vector2<f64>>,
}

impl Markov {
    pub(super) fn new(model: &DiscreteModel, n: usize) -> Self {
        let (mut xy, mut z) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let (mut gxy, mut gz) = (model.b_xy, model.b_z);
        for _ in 0..n {
            xy.push(gxy);
            z.push(gz);
            gxy = model.a_xy * gxy;
            gz = model.a_z * gz;
        }
        Self { xy, z }
    }

    /// `out = x̄ + Γu`: stage k's state j at `8(k−1)+j`.
    pub(super) fn trajectory(&self, x_bar: &[f64], u: &[f64], out: &mut Vec<f64>) {
        out.clear();
        out.extend_from_slice(x_bar);
        let n = self.xy.len();
        for k in 1..=n {
            let base = NX * (k - 1);
            for j in 0..k {
                let (gxy, gz) = (&self.xy[k - 1 - j], &self.z[k - 1 - j]);
                for axis in 0..2 {
                    let uj = u[NU * j + axis];
                    for c in 0..3 {
                        out[base + 3 * axis + c] += gxy[c] * uj;
                    }
                }
                let w = u[NU * j + 2];
                out[base + 6] += gz[0] * w;
                out[base + 7] += gz[1] * w;
            }
        }
    }

    /// `out += Γᵀ v` for `v` over the states.
    pub(super) fn add_gamma_t(&self, v: &[f64], out: &mut [f64]) {
        let n = self.xy.len();
        for j in 0..n {
            for k in j + 1..=n {
                let base = NX * (k - 1);
                let (gxy, gz) = (&self.xy[k - 1 - j], &self.z[k - 1 - j]);
                for axis in 0..2 {
                    out[NU * j + axis] +=
                        (0..3).map(|c| gxy[c] * v[base + 3 * axis + c]).sum::<f64>();
                }
                out[NU * j + 2] += gz[0] * v[base + 6] + gz[1] * v[base + 7];
            }
        }
    }

    /// `out += coef · ∂(state j of stage k)/∂u`, one row of Γ.
    pub(super) fn add_state_row(&self, k: usize, j: usize, coef: f64, out: &mut [f64]) {
        for (i, slot) in (0..k).map(|i| (i, k - 1 - i)) {
            let (axis, g) = if j < 6 {
                (j / 3, self.xy[slot][j % 3])
            } else {
                (2, self.z[slot][j - 6])
            };
            out[NU * i + axis] += coef * g;
        }
    }
}

/// A row `a(z) ≤ rhs` of the hard QP; `a` reads the inputs and the
/// trajectory `x̄ + Γu`.
#[derive(Debug, Clone, Copy)]
pub(super) struct HardRow {
    pub(super) kind: RowKind,
    pub(super) rhs: f64,
}

#[derive(Debug, Clone, Copy)]
pub(super) enum RowKind {
    /// `sign · u` of input `i` at stage `k` (0-based): a hard bound.
    Input { k: usize, i: usize, sign: f64 },
    /// `sign · x` of state `j` at stage `k` (1-based): fence or speed, soft.
    State { k: usize, j: usize, sign: f64 },
    /// `−normal · (p_x, p_y)` at stage `k` (1-based): keep-out, soft.
    KeepOut { k: usize, normal: [f64; 2] },
}

impl RowKind {
    /// The slack this row shares in the soft QP: `2(k−1)` for σ_k, `2(k−1)+1`
    /// for τ_k (the vertical fence rows), `None` for hard rows.
    pub(super) fn slack_slot(&self) -> Option<usize> {
        match *self {
            Self::Input { .. } => None,
            Self::State { k, j, .. } => Some(2 * (k - 1) + usize::from(j == 6)),
            Self::KeepOut { k, .. } => Some(2 * (k - 1)),
        }
    }

    pub(super) fn value(&self, u: &[f64], x: &[f64]) -> f64 {
        match *self {
            Self::Input { k, i, sign } => sign * u[NU * k + i],
            Self::State { k, j, sign } => sign * x[NX * (k - 1) + j],
            Self::KeepOut { k, normal } => {
                -normal[0] * x[NX * (k - 1)] - normal[1] * x[NX * (k - 1) + 3]
            }
        }
    }
}

/// The hard QP in the active-set solver's form `n_iᵀu ≥ b_i`:
/// `s_i = rhs_i − a_i(z)`, `n_i = −∂a_i/∂u`.
pub(super) struct HardProblem<'a> {
    pub(super) markov: &'a Markov,
    pub(super) rows: &'a [HardRow],
    pub(super) x_bar: &'a [f64],
    pub(super) trajectory: &'a mut Vec<f64>,
}

impl Constraints for HardProblem<'_> {
    fn count(&self) -> usize {
        self.rows.len()
    }

    fn slacks(&mut self, u: &[f64], s: &mut [f64]) {
        self.markov.trajectory(self.x_bar, u, self.trajectory);
        for (row, si) in self.rows.iter().zip(s.iter_mut()) {
            *si = row.rhs - row.kind.value(u, self.trajectory);
        }
    }

    fn normal(&self, i: usize, normal: &mut [f64]) {
        normal.fill(0.0);
        match self.rows[i].kind {
            RowKind::Input { k, i, sign } => normal[NU * k + i] = -sign,
            RowKind::State { k, j, sign } => self.markov.add_state_row(k, j, -sign, normal),
            RowKind::KeepOut { k, normal: nrm } => {
                self.markov.add_state_row(k, 0, nrm[0], normal);
                self.markov.add_state_row(k, 3, nrm[1], normal);
            }
        }
    }
}

/// Per-tick buffers of the fast path, kept to avoid re-allocation.
#[derive(Default)]
pub(super) struct FastBuffers {
    pub(super) workspace: Workspace,
    pub(super) rows: Vec<HardRow>,
    pub(super) x_bar: Vec<f64>,
    pub(super) trajectory: Vec<f64>,
    pub(super) offset: Vec<f64>,
    pub(super) gradient_full: Vec<f64>,
    pub(super) gradient: Vec<f64>,
    pub(super) stage_sums: Vec<f64>,
}
