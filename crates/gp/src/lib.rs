//! Gaussian-process regression of a scalar (the composition value D^c) over 3D positions,
//! paper §V.A, eqs. (5)–(16).
//!
//! Contract:
//! - RBF kernel k(a, b) = σ_f² exp(−½ Σ_d ((a_d − b_d)/ℓ_d)²) plus per-observation noise on
//!   the diagonal; a prior mean that is zero, a constant, or the sample mean of the targets.
//! - [`Gp::push`] appends one row to the Cholesky factor L of K + diag(σ²) in O(n²); it never
//!   refactorises. A push that would make the matrix non-positive-definite (e.g. a duplicate
//!   point with zero noise) returns [`GpError::NotPositiveDefinite`] and leaves the model as
//!   it was.
//! - Predictions are of the latent function: the variance k(x*,x*) − kᵀ(K + σ²I)⁻¹k (eq. 16 with
//!   the sign the paper misprints) has no observation noise added and is clamped to ≥ 0.
//! - [`Gp::predict_batch`] builds the cross-covariance block once per chunk of points and does
//!   one triangular solve (faer, sequential) for all of them.
//! - [`Gp::fit_hyperparameters`] maximises the log marginal likelihood over log-hyperparameters
//!   inside bounds from several seeded starts; it is deterministic for a seed.
//! - NaN/inf inputs are typed errors naming the field; nothing here panics on finite input.
//!
//! The maths and every interpretation are written down in `docs/gp-pso.md`.

mod cached;
mod fit;
mod simd;

pub use cached::CachedPredictions;
pub use fit::{FitReport, HyperBounds};

use faer::{MatMut, MatRef, Par};
use serde::{Deserialize, Serialize};

/// Errors from building, updating or fitting a GP.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// A number that must be finite was NaN or infinite.
    #[error("{field} must be finite, got {value}")]
    NonFinite {
        /// Name of the offending field, e.g. `x[2]`.
        field: String,
        /// The value received.
        value: f64,
    },
    /// A parameter outside its valid range.
    #[error("{field} = {value} is invalid: {reason}")]
    InvalidParameter {
        /// Name of the offending field.
        field: String,
        /// The value received.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// The covariance matrix stopped being positive definite when observation `index` was
    /// added: its Cholesky pivot was `pivot` (≤ a tiny fraction of the diagonal). Typical cause:
    /// a repeated input with zero (or tiny) noise variance.
    #[error(
        "covariance not positive definite at observation {index} (pivot {pivot:e}); \
         repeated inputs need noise_variance > 0"
    )]
    NotPositiveDefinite {
        /// Index the failing observation would have had.
        index: usize,
        /// The Schur complement found there.
        pivot: f64,
    },
    /// A hyperparameter bound pair that is not `0 < lo <= hi`, finite.
    #[error("bounds {field} = ({lo}, {hi}) are invalid: need finite 0 < lo <= hi")]
    InvalidBounds {
        /// Name of the offending bound.
        field: &'static str,
        /// Lower bound given.
        lo: f64,
        /// Upper bound given.
        hi: f64,
    },
    /// Hyperparameter fitting needs at least one observation.
    #[error("cannot fit hyperparameters without observations")]
    NoData,
    /// Every start of the hyperparameter fit hit a non-positive-definite covariance.
    #[error("no start of the hyperparameter fit gave a positive-definite covariance")]
    NoFeasibleStart,
}

fn check_finite(field: impl FnOnce() -> String, value: f64) -> Result<(), GpError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(GpError::NonFinite {
            field: field(),
            value,
        })
    }
}

fn check_positive(field: &str, value: f64) -> Result<(), GpError> {
    check_finite(|| field.to_owned(), value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(GpError::InvalidParameter {
            field: field.to_owned(),
            value,
            reason: "must be > 0",
        })
    }
}

fn check_noise(field: &str, value: f64) -> Result<(), GpError> {
    check_finite(|| field.to_owned(), value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(GpError::InvalidParameter {
            field: field.to_owned(),
            value,
            reason: "must be >= 0",
        })
    }
}

/// Squared-exponential (RBF) kernel with one length scale per world axis:
/// k(a, b) = σ_f² exp(−½ Σ_d ((a_d − b_d)/ℓ_d)²).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RbfKernel {
    /// σ_f², the prior variance of the latent function (units of D^c squared).
    pub signal_variance: f64,
    /// ℓ_x, ℓ_y, ℓ_z in metres.
    pub length_scales_m: [f64; 3],
}

impl RbfKernel {
    /// The same length scale on all three axes.
    pub fn isotropic(signal_variance: f64, length_scale_m: f64) -> Self {
        Self {
            signal_variance,
            length_scales_m: [length_scale_m; 3],
        }
    }

    /// Checks that σ_f² and every ℓ_d are finite and > 0.
    pub fn validate(&self) -> Result<(), GpError> {
        check_positive("signal_variance", self.signal_variance)?;
        for (d, &l) in self.length_scales_m.iter().enumerate() {
            check_positive(&format!("length_scales_m[{d}]"), l)?;
        }
        Ok(())
    }

    /// k(a, b).
    pub fn eval(&self, a: [f64; 3], b: [f64; 3]) -> f64 {
        let s: f64 = (0..3)
            .map(|d| ((a[d] - b[d]) / self.length_scales_m[d]).powi(2))
            .sum();
        self.signal_variance * (-0.5 * s).exp()
    }
}

/// The GP's prior mean m(x), a constant in every case.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub enum PriorMean {
    /// m = 0 (the paper's choice).
    Zero,
    /// m = the given constant.
    Constant(f64),
    /// m = the mean of the targets observed so far (0 with no data), recomputed on every push;
    /// it enters predictions and the likelihood exactly like a constant mean:
    /// μ(x*) = m + k*ᵀ(K + σ²I)⁻¹(y − m·1).
    SampleMean,
}

/// Posterior of the latent function at one point.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct Prediction {
    /// Posterior mean μ(x*) (§V.A).
    pub mean: f64,
    /// Posterior variance of the latent function, eq. (16) with `−`, clamped ≥ 0; no
    /// observation noise included.
    pub variance: f64,
}

impl Prediction {
    /// √variance.
    pub fn std_dev(&self) -> f64 {
        self.variance.sqrt()
    }
}

/// Number of test points whose cross-covariance columns are solved together in
/// `predict_batch`; 64 columns × 100 observations = 51 kB stays in L2.
const PREDICT_CHUNK: usize = 64;

/// What `predict` answers for a non-finite point.
const NAN_PREDICTION: Prediction = Prediction {
    mean: f64::NAN,
    variance: f64::NAN,
};

/// A pivot below this fraction of its diagonal entry is treated as loss of positive
/// definiteness: beyond it the factor would amplify rounding by > 10⁶.
const PIVOT_RELATIVE_TOL: f64 = 1e-12;

/// v ← L⁻¹ v for the leading `v.len()` × `v.len()` block of the column-major lower factor
/// `chol` (leading dimension `ld`), column by column so every inner loop runs over contiguous
/// memory.
fn forward_substitute(chol: &[f64], ld: usize, v: &mut [f64]) {
    let n = v.len();
    for j in 0..n {
        let col = &chol[j * ld..j * ld + n];
        let vj = v[j] / col[j];
        v[j] = vj;
        for (vi, &lij) in v[j + 1..].iter_mut().zip(&col[j + 1..]) {
            *vi -= lij * vj;
        }
    }
}

/// Gaussian-process regression model with an incrementally updated Cholesky factor.
#[derive(Debug, Clone)]
pub struct Gp {
    kernel: RbfKernel,
    noise_variance: f64,
    prior_mean: PriorMean,
    inputs: Vec<[f64; 3]>,
    targets: Vec<f64>,
    /// Per-observation noise variance given to `push_with_noise`; `None` = the model's.
    obs_noise: Vec<Option<f64>>,
    /// Inputs divided by the length scales, one vector per axis (SoA for the kernel loops).
    scaled: [Vec<f64>; 3],
    /// Lower Cholesky factor L of K + diag(σ²), column-major with leading dimension `ld`;
    /// entries above the diagonal and beyond `len` are zero.
    chol: Vec<f64>,
    ld: usize,
    /// L⁻¹ y and L⁻¹ 1, extended by one entry per push.
    z_y: Vec<f64>,
    z_one: Vec<f64>,
    /// L⁻¹ (y − m·1) for the current prior mean value m.
    w: Vec<f64>,
    mean_value: f64,
    /// Σ ln L_ii = ½ ln det(K + diag(σ²)).
    half_log_det: f64,
    /// Forward-substitution scratch for `push`.
    scratch: Vec<f64>,
}

impl Gp {
    /// An empty model. `noise_variance` (σ_n², ≥ 0) is added to the diagonal for every
    /// observation pushed with [`Gp::push`].
    pub fn new(
        kernel: RbfKernel,
        noise_variance: f64,
        prior_mean: PriorMean,
    ) -> Result<Self, GpError> {
        kernel.validate()?;
        check_noise("noise_variance", noise_variance)?;
        if let PriorMean::Constant(c) = prior_mean {
            check_finite(|| "prior_mean".to_owned(), c)?;
        }
        let mut gp = Self {
            kernel,
            noise_variance,
            prior_mean,
            inputs: Vec::new(),
            targets: Vec::new(),
            obs_noise: Vec::new(),
            scaled: [Vec::new(), Vec::new(), Vec::new()],
            chol: Vec::new(),
            ld: 0,
            z_y: Vec::new(),
            z_one: Vec::new(),
            w: Vec::new(),
            mean_value: 0.0,
            half_log_det: 0.0,
            scratch: Vec::new(),
        };
        gp.mean_value = gp.current_mean_value();
        Ok(gp)
    }

    /// Adds observation (x, y) with the model's noise variance; O(n²).
    pub fn push(&mut self, x: [f64; 3], y: f64) -> Result<(), GpError> {
        self.push_inner(x, y, None)
    }

    /// Adds observation (x, y) whose own noise variance replaces the model's on its diagonal
    /// entry (heteroscedastic noise); it is kept fixed by hyperparameter fitting.
    pub fn push_with_noise(
        &mut self,
        x: [f64; 3],
        y: f64,
        noise_variance: f64,
    ) -> Result<(), GpError> {
        check_noise("noise_variance", noise_variance)?;
        self.push_inner(x, y, Some(noise_variance))
    }

    fn push_inner(&mut self, x: [f64; 3], y: f64, noise: Option<f64>) -> Result<(), GpError> {
        for (d, &v) in x.iter().enumerate() {
            check_finite(|| format!("x[{d}]"), v)?;
        }
        check_finite(|| "y".to_owned(), y)?;
        let n = self.inputs.len();
        let sx = self.scale(x);
        let sf2 = self.kernel.signal_variance;

        // l = L⁻¹ k(X, x).
        self.scratch.clear();
        self.scratch.resize(n, 0.0);
        let scaled = [
            &self.scaled[0][..],
            &self.scaled[1][..],
            &self.scaled[2][..],
        ];
        simd::fill_kernel_column(scaled, sx, &mut self.scratch);
        for k in &mut self.scratch {
            *k *= sf2;
        }
        forward_substitute(&self.chol, self.ld, &mut self.scratch);
        let diag = sf2 + noise.unwrap_or(self.noise_variance);
        let pivot = diag - self.scratch.iter().map(|v| v * v).sum::<f64>();
        // Written so that a NaN pivot is rejected too.
        if pivot.is_nan() || pivot <= PIVOT_RELATIVE_TOL * diag {
            return Err(GpError::NotPositiveDefinite { index: n, pivot });
        }
        let l_nn = pivot.sqrt();

        self.reserve_factor(n + 1);
        for j in 0..n {
            self.chol[j * self.ld + n] = self.scratch[j];
        }
        self.chol[n * self.ld + n] = l_nn;
        let dot = |a: &[f64]| a.iter().zip(&self.scratch).map(|(p, q)| p * q).sum::<f64>();
        let zy = (y - dot(&self.z_y)) / l_nn;
        let z1 = (1.0 - dot(&self.z_one)) / l_nn;
        self.z_y.push(zy);
        self.z_one.push(z1);
        self.half_log_det += l_nn.ln();
        self.inputs.push(x);
        self.targets.push(y);
        self.obs_noise.push(noise);
        for (axis, v) in self.scaled.iter_mut().zip(sx) {
            axis.push(v);
        }
        self.mean_value = self.current_mean_value();
        self.refresh_w();
        Ok(())
    }

    /// Makes room for an `n × n` factor, doubling the leading dimension when it grows.
    fn reserve_factor(&mut self, n: usize) {
        if n <= self.ld {
            return;
        }
        let new_ld = n.max(2 * self.ld).max(16);
        let mut grown = vec![0.0; new_ld * new_ld];
        let old_n = self.inputs.len();
        for j in 0..old_n {
            grown[j * new_ld..j * new_ld + old_n]
                .copy_from_slice(&self.chol[j * self.ld..j * self.ld + old_n]);
        }
        self.chol = grown;
        self.ld = new_ld;
    }

    /// The inputs divided by the length scales, per axis.
    fn scaled_refs(&self) -> [&[f64]; 3] {
        [&self.scaled[0], &self.scaled[1], &self.scaled[2]]
    }

    /// A point divided by the length scales.
    fn scale(&self, x: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|d| x[d] / self.kernel.length_scales_m[d])
    }

    fn current_mean_value(&self) -> f64 {
        match self.prior_mean {
            PriorMean::Zero => 0.0,
            PriorMean::Constant(c) => c,
            PriorMean::SampleMean if self.targets.is_empty() => 0.0,
            PriorMean::SampleMean => self.targets.iter().sum::<f64>() / self.targets.len() as f64,
        }
    }

    fn refresh_w(&mut self) {
        let m = self.mean_value;
        self.w.clear();
        self.w
            .extend(self.z_y.iter().zip(&self.z_one).map(|(zy, z1)| zy - m * z1));
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.inputs.len()
    }

    /// Whether there are no observations.
    pub fn is_empty(&self) -> bool {
        self.inputs.is_empty()
    }

    /// Observed positions, metres, in push order.
    pub fn inputs(&self) -> &[[f64; 3]] {
        &self.inputs
    }

    /// Observed values, in push order.
    pub fn targets(&self) -> &[f64] {
        &self.targets
    }

    /// The noise variance on each observation's diagonal entry, in push order.
    pub fn observation_noise(&self) -> impl Iterator<Item = f64> + '_ {
        self.obs_noise
            .iter()
            .map(|v| v.unwrap_or(self.noise_variance))
    }

    /// The kernel in use.
    pub fn kernel(&self) -> RbfKernel {
        self.kernel
    }

    /// The model's noise variance σ_n².
    pub fn noise_variance(&self) -> f64 {
        self.noise_variance
    }

    /// The prior mean setting.
    pub fn prior_mean(&self) -> PriorMean {
        self.prior_mean
    }

    /// The prior mean's current value m (for `SampleMean`: the mean of the targets).
    pub fn prior_mean_value(&self) -> f64 {
        self.mean_value
    }

    /// The lower Cholesky factor L of K + diag(σ²) (n × n).
    pub fn cholesky_factor(&self) -> MatRef<'_, f64> {
        let n = self.len();
        if n == 0 {
            return MatRef::from_column_major_slice(&[], 0, 0);
        }
        MatRef::from_column_major_slice_with_stride(
            &self.chol[..(n - 1) * self.ld + n],
            n,
            n,
            self.ld,
        )
    }

    /// Replaces the kernel and noise variance and refactorises once (O(n³)). On error the
    /// model is unchanged.
    pub fn set_hyperparameters(
        &mut self,
        kernel: RbfKernel,
        noise_variance: f64,
    ) -> Result<(), GpError> {
        let mut fresh = Gp::new(kernel, noise_variance, self.prior_mean)?;
        for ((&x, &y), &noise) in self.inputs.iter().zip(&self.targets).zip(&self.obs_noise) {
            fresh.push_inner(x, y, noise)?;
        }
        *self = fresh;
        Ok(())
    }

    /// Posterior mean and latent variance at `x`; O(n²). With no data: the prior (m, σ_f²).
    /// A non-finite `x` gives a NaN mean and variance (the only NaN output).
    pub fn predict(&self, x: [f64; 3]) -> Prediction {
        if !x.iter().all(|v| v.is_finite()) {
            return NAN_PREDICTION;
        }
        let n = self.len();
        let sf2 = self.kernel.signal_variance;
        let mut v = vec![0.0; n];
        simd::fill_kernel_column(self.scaled_refs(), self.scale(x), &mut v);
        forward_substitute(&self.chol, self.ld, &mut v);
        self.finish(&v, sf2)
    }

    /// Mean and variance from e = L⁻¹ k*/σ_f² (the kernel column without its σ_f² factor).
    fn finish(&self, e: &[f64], sf2: f64) -> Prediction {
        let (mut dot_w, mut norm2) = (0.0, 0.0);
        for (ei, wi) in e.iter().zip(&self.w) {
            dot_w += ei * wi;
            norm2 += ei * ei;
        }
        let variance = sf2 - sf2 * sf2 * norm2;
        Prediction {
            mean: self.mean_value + sf2 * dot_w,
            // `max` maps a NaN variance to 0; keep NaN visible for non-finite inputs instead.
            variance: if variance < 0.0 { 0.0 } else { variance },
        }
    }

    /// [`Gp::predict`] for every point of `xs`, written to `out` (cleared first). Per chunk of
    /// points it fills the n × chunk block K*ᵀ once and solves L V = K*ᵀ for all columns in one
    /// faer triangular solve; the only allocation is that block (plus `out`'s growth).
    pub fn predict_batch(&self, xs: &[[f64; 3]], out: &mut Vec<Prediction>) {
        out.clear();
        out.reserve(xs.len());
        let n = self.len();
        let sf2 = self.kernel.signal_variance;
        let finite = |p: &[f64; 3]| p.iter().all(|v| v.is_finite());
        if n == 0 {
            out.extend(xs.iter().map(|p| {
                if finite(p) {
                    Prediction {
                        mean: self.mean_value,
                        variance: sf2,
                    }
                } else {
                    NAN_PREDICTION
                }
            }));
            return;
        }
        let l = self.cholesky_factor();
        let chunk = PREDICT_CHUNK.min(xs.len());
        let mut block = vec![0.0; n * chunk];
        let mut scaled_pts = [[0.0; 3]; PREDICT_CHUNK];
        for pts in xs.chunks(PREDICT_CHUNK) {
            let c = pts.len();
            let block = &mut block[..n * c];
            // Non-finite points get a NaN prediction; a zero stand-in keeps their column finite.
            for (s, p) in scaled_pts.iter_mut().zip(pts) {
                *s = if finite(p) { self.scale(*p) } else { [0.0; 3] };
            }
            simd::fill_kernel_block(self.scaled_refs(), &scaled_pts[..c], block);
            faer::linalg::triangular_solve::solve_lower_triangular_in_place(
                l,
                MatMut::from_column_major_slice_mut(block, n, c),
                Par::Seq,
            );
            out.extend(block.chunks_exact(n).zip(pts).map(|(e, p)| {
                if finite(p) {
                    self.finish(e, sf2)
                } else {
                    NAN_PREDICTION
                }
            }));
        }
    }

    /// Leave-one-out predictions of the observed values, in push order: for observation i,
    /// the mean and variance of y_i predicted from all the others (noise included), with the
    /// hyperparameters and the prior mean's value held as they are. Closed form from
    /// A = (K + diag σ²)⁻¹: mean y_i − (A(y − m))_i / A_ii, variance 1 / A_ii (Rasmussen &
    /// Williams 2006, eqs. 5.10–5.12); O(n³) once.
    pub fn leave_one_out(&self) -> Vec<Prediction> {
        let n = self.len();
        if n == 0 {
            return Vec::new();
        }
        // X = L⁻¹, so A = XᵀX: A_ii = Σ_k X_ki² and A(y − m) = Xᵀ w.
        let mut inverse = vec![0.0; n * n];
        for i in 0..n {
            inverse[i * n + i] = 1.0;
        }
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            self.cholesky_factor(),
            MatMut::from_column_major_slice_mut(&mut inverse, n, n),
            Par::Seq,
        );
        inverse
            .chunks_exact(n)
            .zip(&self.targets)
            .map(|(column, &y)| {
                let a_ii: f64 = column.iter().map(|v| v * v).sum();
                let alpha_i: f64 = column.iter().zip(&self.w).map(|(x, w)| x * w).sum();
                Prediction {
                    mean: y - alpha_i / a_ii,
                    variance: 1.0 / a_ii,
                }
            })
            .collect()
    }

    /// ln p(y | X, θ) = −½ (y − m)ᵀ(K + diag σ²)⁻¹(y − m) − ½ ln det(K + diag σ²) − (n/2) ln 2π,
    /// from the current factor in O(n). Zero with no data.
    pub fn log_marginal_likelihood(&self) -> f64 {
        let n = self.len() as f64;
        let quad: f64 = self.w.iter().map(|v| v * v).sum();
        -0.5 * quad - self.half_log_det - 0.5 * n * (2.0 * std::f64::consts::PI).ln()
    }
}

#[cfg(test)]
mod tests;
