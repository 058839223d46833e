//! The `skyframe` method: Bayesian optimisation of D^c built for a drone that hovers and
//! sees many noisy frames at each viewpoint.
//!
//! Contract (the reasons are in `docs/viewpoint.md`):
//! - model: a GP over box-normalised coordinates (each axis mapped to [0, 1]) of
//!   ln(D^c + offset) (D^c itself if an observation is ≤ −offset), clipped above a quantile
//!   of the observations and standardised; each observation carries its own noise variance
//!   from its frames' spread (observations with one frame share the fitted noise, except a
//!   likely detector miss: see `outlier_z`); the prior
//!   mean is a quantile of the observations (the worst by default); hyperparameters fitted
//!   by bounded multi-start log marginal likelihood, warm-started from the previous fit;
//! - single frames: one that reads more than `outlier_z` predictive σ worse than the previous
//!   model predicted is measured once more first; after each fit, a single frame more than
//!   `outlier_z` leave-one-out σ worse than the others predict gets `outlier_noise_variance`
//!   and the fit is repeated until no new one is found;
//! - next target: the maximiser of expected improvement per second of flight + hover,
//!   found by the swarm on the surrogate, warm-started from the best grid nodes;
//! - stop: the largest probability that any viewpoint beats the current best estimate by a
//!   relative margin stays below `stop_probability` for `stop_patience` consecutive steps;
//! - recommendation: the minimiser of posterior mean + κ·std, so it stays where the model is
//!   confident — never the single lowest noisy sample.

use rand_chacha::ChaCha8Rng;
use skyframe_gp::{Gp, HyperBounds, Prediction, PriorMean, RbfKernel};
use skyframe_pso::{SearchBox, Swarm, SwarmConfig};

use crate::acquisition::{expected_improvement, probability_of_improvement};
use crate::config::SkyframeTuning;
use crate::design::distance_m;
use crate::error::ViewpointError;
use crate::map::{CompositionMap, MAP_DIMS, MapQuantity};
use crate::search::ObservationRecord;

/// Observations needed before the hyperparameters are fitted rather than left at the start
/// values (fewer cannot tell a length scale from noise).
const MIN_POINTS_TO_FIT: usize = 3;

/// Start kernel in normalised units: unit signal variance, a third of the box.
fn start_kernel() -> RbfKernel {
    RbfKernel::isotropic(1.0, 0.3)
}
const START_NOISE_VARIANCE: f64 = 0.01;

/// Observations closer than this measured the same viewpoint (the arrival radius's order).
const REMEASURE_RADIUS_M: f64 = 0.1;

/// The `q`-quantile (nearest rank) of `values`; `values` is non-empty (`refit` is only
/// called with observations).
fn quantile(values: &[f64], q: f64) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let k = ((sorted.len().saturating_sub(1)) as f64 * q).round() as usize;
    sorted.get(k).or(sorted.last()).copied().unwrap_or(0.0)
}

/// The fitted surrogate of one step.
#[derive(Debug, Clone)]
pub(crate) struct SkyModel {
    gp: Gp,
    search_box: SearchBox,
    extent_m: [f64; 3],
    /// Whether the targets are ln(D^c + offset) rather than D^c.
    log: bool,
    offset: f64,
    /// Mean and standard deviation of the (transformed) targets.
    y_mean: f64,
    y_scale: f64,
    /// Smallest standardised posterior mean over the observed points (+inf without data).
    incumbent_z: f64,
    /// The cap the targets were clipped to (model units; +inf without a cap).
    y_cap: f64,
}

impl SkyModel {
    fn unit(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|d| (p[d] - self.search_box.min_m[d]) / self.extent_m[d])
    }

    fn predict_z(&self, p: [f64; 3]) -> (f64, f64) {
        let pr = self.gp.predict(self.unit(p));
        (pr.mean, pr.variance.max(0.0).sqrt())
    }

    fn predict_z_batch(&self, points_m: &[[f64; 3]], out: &mut Vec<Prediction>) {
        let unit: Vec<[f64; 3]> = points_m.iter().map(|p| self.unit(*p)).collect();
        self.gp.predict_batch(&unit, out);
    }

    /// Standardised units → the model's units (ln(D^c + offset) or D^c).
    fn to_model_units(&self, z: f64) -> f64 {
        self.y_mean + self.y_scale * z
    }

    /// Standardised units → D^c (for the log model: the median of the log-normal).
    fn to_dc(&self, z: f64) -> f64 {
        let y = self.to_model_units(z);
        if self.log { y.exp() - self.offset } else { y }
    }

    /// A standard deviation in standardised units at standardised mean `z` → D^c units
    /// (delta method for the log model).
    fn std_to_dc(&self, z: f64, std_z: f64) -> f64 {
        let std = self.y_scale * std_z;
        if self.log {
            std * self.to_model_units(z).exp()
        } else {
            std
        }
    }

    /// The model's best estimate of D^c over the observed points.
    pub(crate) fn incumbent_dc(&self) -> f64 {
        self.to_dc(self.incumbent_z)
    }
}

/// The stop statistic of one model-guided `skyframe` step.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepDiagnostics {
    /// The largest probability, over the grid nodes and the next target, that D^c there is
    /// below the best estimate by more than `stop_margin` (relative).
    pub max_probability_of_improvement: f64,
    /// Whether the model worked in log units at this step.
    pub log_units: bool,
    /// Consecutive steps with that probability below `stop_probability`.
    pub quiet_steps: usize,
    /// The model's best D^c estimate over the observed points.
    pub incumbent_dc: f64,
}

/// The skyframe method's state between observations.
#[derive(Debug, Clone)]
pub(crate) struct SkyframeEngine {
    tuning: SkyframeTuning,
    search_box: SearchBox,
    grid: Vec<[f64; 3]>,
    /// The latest fitted hyperparameters (normalised units), the next fit's warm start.
    kernel: RbfKernel,
    noise_variance: f64,
    model: Option<SkyModel>,
    /// Consecutive steps whose stop statistic was below `stop_probability`.
    quiet_steps: usize,
    model_steps: usize,
    diagnostics: Option<StepDiagnostics>,
    /// A surprising single frame to measure once more before the model steers on.
    remeasure_m: Option<[f64; 3]>,
}

impl SkyframeEngine {
    pub(crate) fn new(tuning: &SkyframeTuning, search_box: &SearchBox) -> Self {
        Self {
            tuning: tuning.clone(),
            search_box: *search_box,
            grid: search_box.grid(MAP_DIMS),
            kernel: start_kernel(),
            noise_variance: START_NOISE_VARIANCE,
            model: None,
            quiet_steps: 0,
            model_steps: 0,
            diagnostics: None,
            remeasure_m: None,
        }
    }

    /// Refits the surrogate to all observations so far.
    pub(crate) fn refit(
        &mut self,
        records: &[ObservationRecord],
        rng: &mut ChaCha8Rng,
    ) -> Result<(), ViewpointError> {
        // Model ln(D^c + offset) when every value allows it: D^c is a KL divergence (≥ 0)
        // whose bad viewpoints sit on cliffs (subjects cut off), and in log units an
        // improvement is a relative one, the measure of the gap to the optimum.
        let offset = self.tuning.log_offset;
        let log = self.tuning.log_transform && records.iter().all(|r| r.dc + offset > 0.0);
        let forward = |dc: f64| if log { (dc + offset).ln() } else { dc };
        // Delta method: var(ln(X + c)) ≈ var(X)/(X + c)².
        let forward_var = |dc: f64, v: f64| if log { v / (dc + offset).powi(2) } else { v };
        let mut ys: Vec<f64> = records.iter().map(|r| forward(r.dc)).collect();
        // Only the good end of the landscape matters: values above the cap quantile are
        // clipped to it, so the cliffs where subjects leave the frame do not force a short
        // length scale on the whole box.
        let y_cap = if self.tuning.cap_quantile < 1.0 {
            quantile(&ys, self.tuning.cap_quantile)
        } else {
            f64::INFINITY
        };
        for y in &mut ys {
            *y = y.min(y_cap);
        }
        self.remeasure_m = self.surprise(records, log, &forward);
        let n = ys.len() as f64;
        let y_mean = ys.iter().sum::<f64>() / n;
        let y_var = ys.iter().map(|y| (y - y_mean).powi(2)).sum::<f64>() / n;
        // With no spread yet (one point, or identical values) any positive scale works.
        let y_scale = if y_var.sqrt() > 1e-12 * (1.0 + y_mean.abs()) {
            y_var.sqrt()
        } else {
            1.0
        };
        let extent_m = self.search_box.extent_m();
        let unit = |p: [f64; 3]| -> [f64; 3] {
            std::array::from_fn(|d| (p[d] - self.search_box.min_m[d]) / extent_m[d])
        };
        // The prior mean: a quantile of the observations (1 = the worst seen, 0.5 = median).
        let prior =
            PriorMean::Constant((quantile(&ys, self.tuning.prior_quantile) - y_mean) / y_scale);
        let t = &self.tuning;
        // `outlier[i]`: record i's single frame is refitted as a likely detector miss.
        let build =
            |kernel: RbfKernel, noise: f64, outlier: &[bool]| -> Result<Gp, ViewpointError> {
                let mut gp = Gp::new(kernel, noise, prior)?;
                for ((r, y), &miss) in records.iter().zip(&ys).zip(outlier) {
                    let z = (y - y_mean) / y_scale;
                    match r.dc_variance.filter(|_| t.frame_noise) {
                        Some(v) => gp.push_with_noise(
                            unit(r.position_m),
                            z,
                            (forward_var(r.dc, v) / (y_scale * y_scale)).max(t.min_noise_variance),
                        )?,
                        None if miss => {
                            gp.push_with_noise(unit(r.position_m), z, t.outlier_noise_variance)?
                        }
                        None => gp.push(unit(r.position_m), z)?,
                    }
                }
                Ok(gp)
            };
        let bounds = HyperBounds {
            signal_variance: (t.signal_variance_bounds[0], t.signal_variance_bounds[1]),
            length_scale_m: (t.length_scale_bounds[0], t.length_scale_bounds[1]),
            noise_variance: (t.noise_variance_bounds[0], t.noise_variance_bounds[1]),
            isotropic: true,
        };
        let clean = vec![false; records.len()];
        let mut gp = build(self.kernel, self.noise_variance, &clean)?;
        if records.len() >= MIN_POINTS_TO_FIT {
            gp.fit_hyperparameters(&bounds, t.fit_starts, rng)?;
            if t.outlier_z > 0.0 {
                // Flags only accumulate, so this ends; each round refits without the misses
                // found so far, whose noise had inflated the fit and hidden the others.
                let mut outlier = clean;
                for _ in 0..records.len() {
                    let mut grew = false;
                    for (((flag, p), r), z) in outlier
                        .iter_mut()
                        .zip(gp.leave_one_out())
                        .zip(records)
                        .zip(gp.targets())
                    {
                        if !*flag
                            && r.dc_variance.filter(|_| t.frame_noise).is_none()
                            && z - p.mean > t.outlier_z * p.variance.sqrt()
                        {
                            *flag = true;
                            grew = true;
                        }
                    }
                    if !grew {
                        break;
                    }
                    gp = build(gp.kernel(), gp.noise_variance(), &outlier)?;
                    gp.fit_hyperparameters(&bounds, t.fit_starts, rng)?;
                }
            }
            self.kernel = gp.kernel();
            self.noise_variance = gp.noise_variance();
        }
        let mut model = SkyModel {
            gp,
            search_box: self.search_box,
            extent_m,
            log,
            offset,
            y_mean,
            y_scale,
            incumbent_z: f64::INFINITY,
            y_cap,
        };
        model.incumbent_z = records
            .iter()
            .map(|r| model.predict_z(r.position_m).0)
            .fold(f64::INFINITY, f64::min);
        self.model = Some(model);
        Ok(())
    }

    /// The newest observation's position if it is a single frame (no spread of its own)
    /// more than `outlier_z` predictive standard deviations worse than the previous model
    /// predicted, and nothing was measured near it yet: one frame cannot tell a missed person
    /// from a bad viewpoint, a second one can (the leave-one-out test then flags the miss).
    fn surprise(
        &self,
        records: &[ObservationRecord],
        log: bool,
        forward: &dyn Fn(f64) -> f64,
    ) -> Option<[f64; 3]> {
        let t = &self.tuning;
        let (newest, earlier) = records.split_last()?;
        let model = self.model.as_ref()?;
        if t.outlier_z <= 0.0
            || newest.dc_variance.filter(|_| t.frame_noise).is_some()
            || model.log != log
        {
            return None;
        }
        let near = earlier
            .iter()
            .any(|r| distance_m(r.position_m, newest.position_m) < REMEASURE_RADIUS_M);
        let (mean, std) = model.predict_z(newest.position_m);
        let z = (forward(newest.dc).min(model.y_cap) - model.y_mean) / model.y_scale;
        let spread = (std * std + model.gp.noise_variance()).sqrt();
        (!near && z - mean > t.outlier_z * spread).then_some(newest.position_m)
    }

    /// One model-guided step from `current_m`: the next target. Updates the stop statistic.
    pub(crate) fn plan(
        &mut self,
        current_m: [f64; 3],
        records: &[ObservationRecord],
        rng: &mut ChaCha8Rng,
    ) -> Result<[f64; 3], ViewpointError> {
        let Some(model) = &self.model else {
            // `Search` refits before every plan, so a model exists here.
            return Ok(self.search_box.center_m());
        };
        if let Some(seen_m) = self.remeasure_m.take() {
            // An observation may lie just outside the box (within the arrival radius).
            return Ok(self.search_box.clamp(seen_m));
        }
        let t = &self.tuning;
        let cost_s =
            |p: [f64; 3]| t.observation_overhead_s + distance_m(p, current_m) / t.travel_speed_m_s;
        let incumbent = model.incumbent_z;
        let mut predictions = Vec::with_capacity(self.grid.len());
        model.predict_z_batch(&self.grid, &mut predictions);
        let grid_ei: Vec<f64> = predictions
            .iter()
            .map(|p| expected_improvement(p.mean, p.variance.max(0.0).sqrt(), incumbent))
            .collect();
        let mut ranked: Vec<(usize, f64)> = grid_ei
            .iter()
            .enumerate()
            .map(|(i, ei)| (i, ei / cost_s(self.grid[i])))
            .collect();
        // Best first; ties broken by index so the order is deterministic.
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));

        let config = SwarmConfig {
            particles: t.swarm_particles,
            ..SwarmConfig::default()
        };
        let mut swarm =
            Swarm::new(self.search_box, config, rng).map_err(ViewpointError::SearchBox)?;
        for (slot, (node, _)) in ranked
            .iter()
            .take(t.warm_start_nodes.min(t.swarm_particles))
            .enumerate()
        {
            swarm
                .seed_particle(slot, self.grid[*node])
                .map_err(ViewpointError::SearchBox)?;
        }
        let mut objective = |p: [f64; 3]| {
            let (mean, std) = model.predict_z(p);
            -expected_improvement(mean, std, incumbent) / cost_s(p)
        };
        for _ in 0..t.swarm_iterations {
            swarm.step(&mut objective, rng);
        }
        let (swarm_best, swarm_value) = swarm.best();
        // The swarm's best is never worse than its seeds; fall back to the best node if the
        // acquisition was flat zero everywhere it looked.
        let target_m = if swarm_value.is_finite() && swarm_value < 0.0 {
            swarm_best
        } else {
            ranked
                .first()
                .map_or(self.search_box.center_m(), |(i, _)| self.grid[*i])
        };
        // The stop statistic: the largest probability, over the grid nodes and the target,
        // that D^c there beats the best estimate by the relative margin.
        let margin_z = if model.log {
            -(1.0 - t.stop_margin).ln() / model.y_scale
        } else {
            t.stop_margin * model.incumbent_dc().abs() / model.y_scale
        };
        let goal = incumbent - margin_z;
        let (mean, std) = model.predict_z(target_m);
        let max_pi = predictions
            .iter()
            .map(|p| probability_of_improvement(p.mean, p.variance.max(0.0).sqrt(), goal))
            .fold(probability_of_improvement(mean, std, goal), f64::max);
        let incumbent_dc = model.incumbent_dc();
        self.model_steps += 1;
        if max_pi < t.stop_probability {
            self.quiet_steps += 1;
        } else {
            self.quiet_steps = 0;
        }
        self.diagnostics = Some(StepDiagnostics {
            max_probability_of_improvement: max_pi,
            log_units: model.log,
            quiet_steps: self.quiet_steps,
            incumbent_dc,
        });
        if self.quiet_steps > 0 && !self.converged() {
            // The model thinks it is done: confirm at the viewpoint it would recommend. That
            // observation sharpens the estimate where the photo will be taken, and the drone
            // is already there when the search ends.
            if let Some((p, _)) = self.recommend(records, rng)? {
                return Ok(p);
            }
        }
        Ok(target_m)
    }

    pub(crate) fn diagnostics(&self) -> Option<StepDiagnostics> {
        self.diagnostics
    }

    /// Whether the stop rule holds after the latest [`Self::plan`].
    pub(crate) fn converged(&self) -> bool {
        self.model_steps >= self.tuning.min_model_steps
            && self.quiet_steps >= self.tuning.stop_patience
    }

    /// The minimiser of mean + κ·std (swarm seeded on the observed points and the best grid
    /// nodes) and the posterior mean D^c there. `None` without a model.
    pub(crate) fn recommend(
        &self,
        records: &[ObservationRecord],
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<([f64; 3], f64)>, ViewpointError> {
        let Some(model) = &self.model else {
            return Ok(None);
        };
        let kappa = self.tuning.recommend_kappa;
        let score = |p: [f64; 3]| {
            let (mean, std) = model.predict_z(p);
            mean + kappa * std
        };
        let mut seeds: Vec<([f64; 3], f64)> = records
            .iter()
            .map(|r| (r.position_m, score(r.position_m)))
            .collect();
        let mut predictions = Vec::with_capacity(self.grid.len());
        model.predict_z_batch(&self.grid, &mut predictions);
        seeds.extend(
            self.grid
                .iter()
                .zip(&predictions)
                .map(|(p, pr)| (*p, pr.mean + kappa * pr.variance.max(0.0).sqrt())),
        );
        seeds.sort_by(|a, b| a.1.total_cmp(&b.1));
        let t = &self.tuning;
        let config = SwarmConfig {
            particles: t.swarm_particles,
            ..SwarmConfig::default()
        };
        let mut swarm =
            Swarm::new(self.search_box, config, rng).map_err(ViewpointError::SearchBox)?;
        for (slot, (p, _)) in seeds
            .iter()
            .take(t.warm_start_nodes.min(t.swarm_particles))
            .enumerate()
        {
            swarm
                .seed_particle(slot, *p)
                .map_err(ViewpointError::SearchBox)?;
        }
        let mut objective = score;
        for _ in 0..t.swarm_iterations {
            swarm.step(&mut objective, rng);
        }
        let (swarm_best, swarm_score) = swarm.best();
        // Observed points may sit just outside the box (within the arrival radius), where the
        // swarm cannot go; keep the best seed if it stays ahead.
        let best = match seeds.first() {
            Some((p, s)) if *s < swarm_score => *p,
            _ => swarm_best,
        };
        Ok(Some((best, model.to_dc(model.predict_z(best).0))))
    }

    /// The probability-of-improvement map; uniform 1 before any observation.
    pub(crate) fn map(&self) -> CompositionMap {
        let n = self.grid.len();
        let Some(model) = &self.model else {
            return CompositionMap {
                search_box: self.search_box,
                dims: MAP_DIMS,
                quantity: MapQuantity::ProbabilityOfImprovement,
                values: vec![1.0; n],
                mean_dc: vec![0.0; n],
                std_dc: vec![self.kernel.signal_variance.sqrt(); n],
            };
        };
        let mut predictions = Vec::with_capacity(n);
        model.predict_z_batch(&self.grid, &mut predictions);
        CompositionMap {
            search_box: self.search_box,
            dims: MAP_DIMS,
            quantity: MapQuantity::ProbabilityOfImprovement,
            values: predictions
                .iter()
                .map(|p| {
                    probability_of_improvement(
                        p.mean,
                        p.variance.max(0.0).sqrt(),
                        model.incumbent_z,
                    )
                })
                .collect(),
            mean_dc: predictions.iter().map(|p| model.to_dc(p.mean)).collect(),
            std_dc: predictions
                .iter()
                .map(|p| model.std_to_dc(p.mean, p.variance.max(0.0).sqrt()))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::quantile;

    #[test]
    fn quantile_is_nearest_rank() {
        let v = [5.0, 1.0, 4.0, 2.0, 3.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 0.5), 3.0);
        assert_eq!(quantile(&v, 0.7), 4.0);
        assert_eq!(quantile(&v, 1.0), 5.0);
        assert_eq!(quantile(&[2.5], 0.3), 2.5);
    }
}
