//! The belief of one model-based step (see the parent module's contract): a mixture over
//! hypotheses of the subject map — the map's mean and each of its sampled draws — each a
//! GP whose prior mean is that map's prediction and whose covariance is a smooth residual
//! plus a constant offset. All hypotheses share one kernel, so one dense Cholesky over the
//! observations serves them all; the observations weigh each hypothesis by its marginal
//! likelihood.
//!
//! Why a mixture and not one GP with the samples' covariance: a subject map's error makes
//! D^c jump one way only — a draw that puts a person a few centimetres further out loses
//! them at the frame's edge, and D^c rises by the lost-subject penalty, never falls by it.
//! A Gaussian with the samples' variance would read that one-sided risk as an equal
//! chance of a far better composition, and the search would chase it. Under the mixture a
//! candidate is better than the recommendation only in the hypotheses that say so, each
//! with its GP's own residual uncertainty.

use nalgebra::DMatrix;

use crate::acquisition::{expected_improvement, normal_cdf};

/// Prior variance of the constant offset between model and observations, ln units².
const OFFSET_VARIANCE: f64 = 0.25;

/// A point of the belief: where, the mean map's prediction, and each draw's deviation
/// from it (empty: every hypothesis predicts `mean`).
#[derive(Debug, Clone)]
pub(super) struct GpPoint {
    pub(super) unit: [f64; 3],
    pub(super) mean: f64,
    pub(super) deviations: Vec<f64>,
}

impl GpPoint {
    /// The prior mean of hypothesis `h` (0: the mean map; h ≥ 1: draw h − 1).
    fn prior_mean(&self, h: usize) -> f64 {
        match h.checked_sub(1).and_then(|s| self.deviations.get(s)) {
            Some(d) => self.mean + d,
            None => self.mean,
        }
    }
}

/// The mixture belief of one step over the observations (see the module contract).
#[derive(Debug, Clone)]
pub(super) struct Posterior {
    points: Vec<GpPoint>,
    /// Cholesky factor of K + N, shared by every hypothesis.
    chol: nalgebra::Cholesky<f64, nalgebra::Dyn>,
    /// α_h = (K + N)⁻¹ (y − m_h(X)), one column per hypothesis.
    alphas: DMatrix<f64>,
    /// Posterior weight of each hypothesis (sum 1).
    weights: Vec<f64>,
    pub(super) residual_variance: f64,
    pub(super) length_scale: f64,
}

/// The belief on a set of candidates: each hypothesis's means and the shared residual
/// covariance.
#[derive(Debug, Clone)]
pub(super) struct Joint {
    weights: Vec<f64>,
    /// Hypotheses × candidates.
    means: DMatrix<f64>,
    cov: DMatrix<f64>,
}

impl Joint {
    /// The mixture's mean at candidate `i`.
    pub(super) fn mean(&self, i: usize) -> f64 {
        self.weights
            .iter()
            .enumerate()
            .map(|(h, w)| w * self.means[(h, i)])
            .sum()
    }

    /// The mixture's standard deviation at candidate `i`: the residual's and the spread of
    /// the hypotheses' means.
    pub(super) fn std(&self, i: usize) -> f64 {
        let mean = self.mean(i);
        let spread: f64 = self
            .weights
            .iter()
            .enumerate()
            .map(|(h, w)| w * (self.means[(h, i)] - mean).powi(2))
            .sum();
        (self.cov[(i, i)].max(0.0) + spread).sqrt()
    }

    /// P(f_i − f_r < `goal`): the probability that candidate `i` is below candidate `r` by
    /// more than −`goal` (ln units), on the pair's joint belief.
    pub(super) fn probability_below(&self, i: usize, r: usize, goal: f64) -> f64 {
        let var = self.cov[(i, i)] + self.cov[(r, r)] - 2.0 * self.cov[(i, r)];
        let sd = var.max(1e-12).sqrt();
        self.weights
            .iter()
            .enumerate()
            .map(|(h, w)| w * normal_cdf((goal - (self.means[(h, i)] - self.means[(h, r)])) / sd))
            .sum()
    }

    /// The expected improvement of candidate `i` below `incumbent`.
    pub(super) fn expected_improvement(&self, i: usize, incumbent: f64) -> f64 {
        let sd = self.cov[(i, i)].max(0.0).sqrt();
        self.weights
            .iter()
            .enumerate()
            .map(|(h, w)| w * expected_improvement(self.means[(h, i)], sd, incumbent))
            .sum()
    }
}

impl Posterior {
    fn kernel(residual_variance: f64, length_scale: f64, a: &GpPoint, b: &GpPoint) -> f64 {
        let d2: f64 = (0..3).map(|k| (a.unit[k] - b.unit[k]).powi(2)).sum();
        residual_variance * (-0.5 * d2 / (length_scale * length_scale)).exp() + OFFSET_VARIANCE
    }

    /// The belief on `points` with values `ys` and noise `noise`, and its log marginal
    /// likelihood (the mixture's, up to a constant), or `None` if the kernel matrix is not
    /// positive definite (it always is with positive noise).
    pub(super) fn new(
        points: Vec<GpPoint>,
        ys: &[f64],
        noise: &[f64],
        residual_variance: f64,
        length_scale: f64,
    ) -> Option<(Self, f64)> {
        let n = points.len();
        let k = DMatrix::from_fn(n, n, |i, j| {
            Self::kernel(residual_variance, length_scale, &points[i], &points[j])
                + if i == j { noise[i] } else { 0.0 }
        });
        let chol = k.cholesky()?;
        let hypotheses = 1 + points.iter().map(|p| p.deviations.len()).min().unwrap_or(0);
        let residuals = DMatrix::from_fn(n, hypotheses, |i, h| ys[i] - points[i].prior_mean(h));
        let alphas = chol.solve(&residuals);
        let log_det: f64 = chol.l().diagonal().iter().map(|d| 2.0 * d.ln()).sum();
        let lmls: Vec<f64> = (0..hypotheses)
            .map(|h| -0.5 * residuals.column(h).dot(&alphas.column(h)) - 0.5 * log_det)
            .collect();
        let best = lmls.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let unnormalised: Vec<f64> = lmls.iter().map(|l| (l - best).exp()).collect();
        let total: f64 = unnormalised.iter().sum();
        let weights = unnormalised.iter().map(|u| u / total).collect();
        let lml = best + (total / hypotheses as f64).ln();
        Some((
            Self {
                points,
                chol,
                alphas,
                weights,
                residual_variance,
                length_scale,
            },
            lml,
        ))
    }

    fn cross(&self, ps: &[GpPoint]) -> DMatrix<f64> {
        DMatrix::from_fn(self.points.len(), ps.len(), |i, j| {
            Self::kernel(
                self.residual_variance,
                self.length_scale,
                &self.points[i],
                &ps[j],
            )
        })
    }

    /// The belief on `ps`.
    pub(super) fn joint(&self, ps: &[GpPoint]) -> Joint {
        let cross = self.cross(ps);
        let corrections = cross.transpose() * &self.alphas;
        let means = DMatrix::from_fn(self.weights.len(), ps.len(), |h, j| {
            ps[j].prior_mean(h) + corrections[(j, h)]
        });
        let solved = self.chol.solve(&cross);
        let prior = DMatrix::from_fn(ps.len(), ps.len(), |i, j| {
            Self::kernel(self.residual_variance, self.length_scale, &ps[i], &ps[j])
        });
        Joint {
            weights: self.weights.clone(),
            means,
            cov: prior - cross.transpose() * solved,
        }
    }

    /// The mixture's mean and standard deviation at one point.
    pub(super) fn marginal(&self, p: &GpPoint) -> (f64, f64) {
        let joint = self.joint(std::slice::from_ref(p));
        (joint.mean(0), joint.std(0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(x: f64, mean: f64, deviations: Vec<f64>) -> GpPoint {
        GpPoint {
            unit: [x, 0.5, 0.5],
            mean,
            deviations,
        }
    }

    #[test]
    fn observations_choose_the_hypothesis_that_explains_them() {
        // At x = 0.2 and 0.8 the mean map predicts 0 and 1, draw 1 predicts 0 and 0, draw 2
        // 0 and 2. Observed: 0 and 0. The constant offset cannot reconcile a shape.
        let points = vec![
            point(0.2, 0.0, vec![0.0, 0.0]),
            point(0.8, 1.0, vec![-1.0, 1.0]),
        ];
        let (posterior, _) = Posterior::new(points, &[0.0, 0.0], &[1e-4; 2], 0.01, 0.3).unwrap();
        assert!(posterior.weights[1] > 0.99, "{:?}", posterior.weights);
        let (mean, std) = posterior.marginal(&point(0.8, 1.0, vec![-1.0, 1.0]));
        assert!(mean.abs() < 0.01 && std < 0.02, "{mean} {std}");
    }

    #[test]
    fn a_one_sided_risk_is_no_chance_of_a_better_composition() {
        // No observation near x = 0.9, where half the draws lose a subject (+2) and the
        // others agree with the mean map's 1.0; the candidate at x = 0.1 is observed at 0.9.
        let far = |x| point(x, 1.0, vec![0.0, 2.0, 0.0, 2.0]);
        let observed = point(0.1, 0.9, vec![0.0; 4]);
        let (posterior, _) =
            Posterior::new(vec![observed.clone()], &[0.9], &[1e-4], 1e-4, 0.1).unwrap();
        let joint = posterior.joint(&[far(0.9), observed]);
        // The far point is worse under every hypothesis: it cannot be 3 % better.
        let p = joint.probability_below(0, 1, (0.97f64).ln());
        assert!(p < 1e-3, "{p}");
        // Its spread still says the model is unsure there.
        assert!(joint.std(0) > 0.5, "{}", joint.std(0));
    }
}
