//! Search configuration: the method, the box, the budgets, and each method's tuning knobs.
//!
//! Contract: every struct here is `serde(deny_unknown_fields, default)`, so a TOML `[search]`
//! section may give any subset of keys and a misspelt key is an error. Deserialising does not
//! validate numbers; [`SearchConfig::validate`] does (and [`crate::Search::new`] calls it), so a
//! NaN or an out-of-range value is a typed error naming the key, never a panic later.

use std::str::FromStr;

use serde::{Deserialize, Serialize};
use skyframe_pso::SearchBox;

use crate::error::{ViewpointError, check_finite};
use crate::people::DetectorGeometry;
use crate::subject_map::MapTuning;

/// Which search Algorithm 1 runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// The paper's search, as faithful to its text as it allows (`docs/viewpoint.md`).
    Paper,
    /// skyframe's own search: fitted GP, cost-aware expected improvement, robust stop.
    Skyframe,
}

impl FromStr for Method {
    type Err = ViewpointError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "skyframe" => Ok(Self::Skyframe),
            other => Err(ViewpointError::UnknownMethod {
                value: other.to_owned(),
            }),
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Paper => "paper",
            Self::Skyframe => "skyframe",
        })
    }
}

/// Everything a [`crate::Search`] needs besides its seed. `Default` is the paper's box with the
/// `skyframe` method.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// Which search to run.
    pub method: Method,
    /// Where the drone may observe, metres in the world frame.
    pub search_box: SearchBox,
    /// Stop (reason `budget`) after this many observations, ≥ 1.
    pub max_observations: usize,
    /// Stop (reason `timeout`) once this many seconds have passed since the search began
    /// (paper: 120 s).
    pub timeout_s: f64,
    /// An observation must be made within this distance of the target, metres (paper: 0.1 m).
    pub arrival_radius_m: f64,
    /// Observations of the `paper` method's random start before the model steers (paper: 6),
    /// ≥ 1. (`skyframe` has its own, `skyframe.design_points`.)
    pub initial_observations: usize,
    /// Where the drone is when the search begins, metres (e.g. after climbing into the box);
    /// `skyframe` orders its start design and prices its first leg from here. Default: the
    /// centre of the box's floor face.
    pub start_position_m: Option<[f64; 3]>,
    /// Knobs of the `paper` method.
    pub paper: PaperTuning,
    /// Knobs of the `skyframe` method.
    pub skyframe: SkyframeTuning,
    /// Knobs of the `skyframe` method's model of D^c from the detections (`[search.model]`).
    pub model: ModelTuning,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            method: Method::Skyframe,
            search_box: SearchBox::paper(),
            max_observations: 60,
            timeout_s: 120.0,
            arrival_radius_m: 0.1,
            initial_observations: 6,
            start_position_m: None,
            paper: PaperTuning::default(),
            skyframe: SkyframeTuning::default(),
            model: ModelTuning::default(),
        }
    }
}

/// The model-based search's knobs (`crate::model`). The flight costs, the log offset, the
/// stop rule and the recommendation's κ are the `skyframe` method's own.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelTuning {
    /// The subject map's measurement model (`[search.model.map]`).
    pub map: MapTuning,
    /// The detector's occlusion and visibility rule the prediction applies
    /// (`[search.model.detector]`).
    pub detector: DetectorGeometry,
    /// Draws of the subject map that give the prediction's uncertainty, in [2, 256].
    pub samples: usize,
    /// Nodes per axis of the coarse candidate grid, each in [2, 64].
    pub grid: [usize; 3],
    /// Candidates refined by pattern search (the best by mean, and as many by bound), ≥ 1.
    pub refine_starts: usize,
    /// Grid nodes, ranked by the lower confidence bound, that join the candidates, ≥ 1.
    pub top_candidates: usize,
    /// Prior variance of the residual ln D^c − prediction (0.01: ±10 % at 1σ; the centre
    /// of the weak prior once the data choose it), > 0.
    pub residual_signal_variance: f64,
    /// Its RBF length scale, in fractions of each side of the box, > 0.
    pub residual_length_scale: f64,
    /// Noise variance of a single frame's ln D^c, > 0.
    pub frame_noise_variance: f64,
    /// Added to the noise of an observation whose box count differs from the predicted one
    /// when it has fewer than 3 frames (a missed person or a false positive), ≥ 0.
    pub mismatch_noise_variance: f64,
    /// Floor of an observation's noise variance in ln units, > 0.
    pub min_noise_variance: f64,
    /// Residuals (ln observed − ln predicted) are clipped to ± this, > 0.
    pub residual_cap: f64,
    /// The recommendation must stay good this far along each axis, m (≥ 0).
    pub hold_margin_m: f64,
    /// Model-guided steps before the stop rule may fire, ≥ 1.
    pub min_model_steps: usize,
    /// Threads that share a step's predictions, in [1, 16]; the results do not depend on
    /// it (each prediction is a pure function, collected in order).
    pub threads: usize,
}

impl Default for ModelTuning {
    fn default() -> Self {
        Self {
            map: MapTuning::default(),
            detector: DetectorGeometry::default(),
            samples: 16,
            grid: [13, 7, 6],
            refine_starts: 3,
            top_candidates: 24,
            residual_signal_variance: 0.01,
            residual_length_scale: 0.3,
            frame_noise_variance: 0.01,
            mismatch_noise_variance: 1.0,
            min_noise_variance: 1e-4,
            residual_cap: 0.5,
            hold_margin_m: 0.05,
            min_model_steps: 1,
            threads: 2,
        }
    }
}

impl ModelTuning {
    /// Checks every number; the error names the first offending key.
    pub fn validate(&self) -> Result<(), ViewpointError> {
        in_range("model.samples", self.samples, 2, 256)?;
        for n in self.grid {
            in_range("model.grid", n, 2, 64)?;
        }
        in_range("model.refine_starts", self.refine_starts, 1, 64)?;
        in_range("model.top_candidates", self.top_candidates, 1, 4096)?;
        in_range("model.min_model_steps", self.min_model_steps, 1, 1000)?;
        in_range("model.threads", self.threads, 1, 16)?;
        positive(
            "model.residual_signal_variance",
            self.residual_signal_variance,
        )?;
        positive("model.residual_length_scale", self.residual_length_scale)?;
        positive("model.frame_noise_variance", self.frame_noise_variance)?;
        non_negative(
            "model.mismatch_noise_variance",
            self.mismatch_noise_variance,
        )?;
        positive("model.min_noise_variance", self.min_noise_variance)?;
        positive("model.residual_cap", self.residual_cap)?;
        non_negative("model.hold_margin_m", self.hold_margin_m)?;
        let m = &self.map;
        non_negative("model.map.box_edge_sigma_px", m.box_edge_sigma_px)?;
        non_negative(
            "model.map.box_edge_sigma_fraction",
            m.box_edge_sigma_fraction,
        )?;
        non_negative("model.map.systematic_sigma_m", m.systematic_sigma_m)?;
        if m.box_edge_sigma_px + m.box_edge_sigma_fraction <= 0.0 {
            return Err(ViewpointError::InvalidConfig {
                field: "model.map.box_edge_sigma_px",
                value: m.box_edge_sigma_px,
                reason: "box-edge noise must not be zero (with box_edge_sigma_fraction)",
            });
        }
        ordered_positive("model.map.min_radius_m", [m.min_radius_m, m.max_radius_m])?;
        let d = &self.detector;
        for (field, v) in [
            (
                "model.detector.occlusion_merge_fraction",
                d.occlusion_merge_fraction,
            ),
            (
                "model.detector.occlusion_drop_fraction",
                d.occlusion_drop_fraction,
            ),
            (
                "model.detector.min_visible_fraction",
                d.min_visible_fraction,
            ),
        ] {
            non_negative(field, v)?;
            if v > 1.0 {
                return Err(ViewpointError::InvalidConfig {
                    field,
                    value: v,
                    reason: "must be <= 1",
                });
            }
        }
        Ok(())
    }
}

/// The `paper` method's constants. The defaults are the paper's where it gives them
/// (eqs. 17 and 19, Algorithm 1) and our documented choices where it does not (the GP's
/// scale and hyperparameters, the input of eq. 19, the recommendation).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct PaperTuning {
    /// Model D^c standardised by the observations so far, (D^c − mean)/std (`true`): the
    /// prior mean is the data's mean and `signal_variance`, `noise_variance` and
    /// `map_variance_floor` are in units of the data's variance, so m/σ² of eq. (17) is
    /// negative where D^c is predicted below average. `false`: raw D^c under a zero prior
    /// mean, eq. (15) read literally (an unvisited viewpoint is predicted at D^c = 0, better
    /// than anything observed).
    pub standardise: bool,
    /// With `standardise`, evaluate eq. (17) on the posterior mean and variance in D^c units
    /// (mean·std + data mean, variance·std²; `true`: m > 0 wherever D^c is, so m/σ² trades a
    /// low predicted D^c against a high uncertainty) instead of in the standardised units
    /// (`false`: m < 0 below the data's mean, where a small σ² makes M larger).
    pub map_in_dc_units: bool,
    /// GP signal variance σ_f², in the targets' units (data variances when standardised,
    /// (D^c)² when raw) — not given by the paper; our choice 1.0.
    pub signal_variance: f64,
    /// GP RBF length scale, metres — not given by the paper; our choice 0.3 m (measured).
    pub length_scale_m: f64,
    /// GP observation noise variance σ_e², in the targets' units — not given by the paper;
    /// our choice 0.01.
    pub noise_variance: f64,
    /// α_M of eq. (17) (paper: 0.1).
    pub map_alpha: f64,
    /// β_M of eq. (17) (paper: 10).
    pub map_beta: f64,
    /// Floor on the GP variance in m/σ² of eq. (17), targets' units, so the ratio stays finite.
    pub map_variance_floor: f64,
    /// C of eq. (19), metres (paper: 0.5).
    pub step_c_m: f64,
    /// α of eq. (19) (paper: 10).
    pub step_alpha: f64,
    /// β of eq. (19) (paper: 0.5).
    pub step_beta: f64,
    /// Feed the sigmoid of eq. (19) with the GP's posterior mean of D^c at g (`true`) instead
    /// of the map value M(g) ∈ (0, 1) (`false`).
    pub step_from_mean_dc: bool,
    /// Consecutive in-band observations that end the search (paper: 5), ≥ 1.
    pub converge_count: usize,
    /// Half-width of the band in predictive standard deviations (paper: 1).
    pub band_sigmas: f64,
    /// Whether the band's σ includes the observation noise σ_e² (the spread of an
    /// observation) or only the latent variance of eq. (16).
    pub band_includes_noise: bool,
    /// Recommend the observed viewpoint with the lowest GP posterior mean of D^c (`true`: where
    /// the drone has seen the best composition, judged by the model rather than by one noisy
    /// sample) instead of g, the argmax of the final map, possibly never observed (`false`).
    pub recommend_observed: bool,
}

impl Default for PaperTuning {
    fn default() -> Self {
        Self {
            standardise: true,
            map_in_dc_units: true,
            signal_variance: 1.0,
            length_scale_m: 0.3,
            noise_variance: 0.01,
            map_alpha: 0.1,
            map_beta: 10.0,
            map_variance_floor: 1e-9,
            step_c_m: 0.5,
            step_alpha: 10.0,
            step_beta: 0.5,
            step_from_mean_dc: false,
            converge_count: 5,
            band_sigmas: 1.0,
            band_includes_noise: true,
            recommend_observed: true,
        }
    }
}

/// The `skyframe` method's knobs (see `docs/viewpoint.md` for what each does and how the
/// defaults were tuned).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkyframeTuning {
    /// Frames the caller should collect while hovering at each target (15 = 0.5 s at 30 Hz), ≥ 1.
    pub frames_per_observation: usize,
    /// Points of the space-filling start design before the model steers, ≥ 1.
    pub design_points: usize,
    /// Fraction of each side of the box the start design keeps free at both ends, ∈ [0, 0.5).
    pub design_margin: f64,
    /// Starts of the hyperparameter fit, ≥ 1: the first is the previous fit (warm start), the
    /// others log-uniform in the bounds.
    pub fit_starts: usize,
    /// Bounds of the RBF length scale, in fractions of the box's side on each axis
    /// (the GP works in box-normalised coordinates).
    pub length_scale_bounds: [f64; 2],
    /// Give each observation its own noise variance from its frames' spread (`true`), or
    /// let every observation share the fitted noise variance (`false`), which also absorbs
    /// what frames cannot show (pose error, observation-to-observation changes).
    pub frame_noise: bool,
    /// Bounds of the signal variance, in units of the variance of the observations (in the
    /// model's units, see `log_transform`).
    pub signal_variance_bounds: [f64; 2],
    /// Bounds of the extra (global) noise variance, same units.
    pub noise_variance_bounds: [f64; 2],
    /// Floor on one observation's noise variance, same units.
    pub min_noise_variance: f64,
    /// Particles of the swarm that maximises the acquisition, ≥ 1.
    pub swarm_particles: usize,
    /// Iterations of that swarm, ≥ 1.
    pub swarm_iterations: usize,
    /// Swarm particles warm-started on the best nodes of the 10×10×10 grid.
    pub warm_start_nodes: usize,
    /// Cruise speed used to price flight distance, metres per second (> 0).
    pub travel_speed_m_s: f64,
    /// Fixed cost of one observation (settling + hovering), seconds (> 0).
    pub observation_overhead_s: f64,
    /// Model ln(D^c + `log_offset`) instead of D^c (used only while every observation is
    /// above −`log_offset`; D^c, a KL divergence, always is).
    pub log_transform: bool,
    /// The offset of the log transform, D^c units (> 0).
    pub log_offset: f64,
    /// Observations above this quantile of all observations (in the model's units) are
    /// clipped to it before fitting, ∈ (0, 1]; 1 = no clipping.
    pub cap_quantile: f64,
    /// Stop when no viewpoint is likely to beat the best estimate by this relative margin
    /// (0.03 = 3 % lower D^c), ∈ [0, 1) ...
    pub stop_margin: f64,
    /// ... i.e. when the largest such probability anywhere is below this, ∈ (0, 1) ...
    pub stop_probability: f64,
    /// ... for this many consecutive steps, ≥ 1.
    pub stop_patience: usize,
    /// Model-guided observations required before the stop rule may fire.
    pub min_model_steps: usize,
    /// The recommendation minimises mean + `recommend_kappa`·std of the posterior, so it
    /// stays where the model is confident (≥ 0).
    pub recommend_kappa: f64,
    /// Prior mean of the GP where nothing was observed, as a quantile of the observations
    /// so far, ∈ [0, 1]: 1 = the worst seen (unvisited viewpoints are assumed poor until
    /// seen, which stops the search from touring every corner), 0.5 = their median.
    pub prior_quantile: f64,
    /// A single-frame observation (no spread of its own) more than `outlier_z` predictive
    /// standard deviations *worse* than the model predicted is measured once more; one more
    /// than `outlier_z` leave-one-out standard deviations worse than the others predict is
    /// taken for a detector miss and refitted with `outlier_noise_variance`. One-sided: a
    /// missed person raises D^c, almost nothing lowers it. 0 = off (≥ 0).
    pub outlier_z: f64,
    /// The noise variance of a likely miss, in units of the observations' variance (> 0).
    pub outlier_noise_variance: f64,
}

impl Default for SkyframeTuning {
    fn default() -> Self {
        Self {
            frames_per_observation: 15,
            design_points: 4,
            design_margin: 0.1,
            fit_starts: 2,
            length_scale_bounds: [0.1, 2.0],
            frame_noise: true,
            signal_variance_bounds: [0.05, 20.0],
            noise_variance_bounds: [1e-6, 0.5],
            min_noise_variance: 1e-6,
            swarm_particles: 16,
            swarm_iterations: 12,
            warm_start_nodes: 6,
            travel_speed_m_s: 0.5,
            observation_overhead_s: 2.0,
            log_transform: true,
            log_offset: 0.01,
            cap_quantile: 0.7,
            stop_margin: 0.03,
            stop_probability: 0.1,
            stop_patience: 1,
            min_model_steps: 3,
            recommend_kappa: 1.0,
            prior_quantile: 1.0,
            outlier_z: 1.0,
            outlier_noise_variance: 3.0,
        }
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), ViewpointError> {
    check_finite(|| field.to_owned(), value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(ViewpointError::InvalidConfig {
            field,
            value,
            reason: "must be > 0",
        })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), ViewpointError> {
    check_finite(|| field.to_owned(), value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(ViewpointError::InvalidConfig {
            field,
            value,
            reason: "must be >= 0",
        })
    }
}

fn at_least_one(field: &'static str, value: usize) -> Result<(), ViewpointError> {
    if value >= 1 {
        Ok(())
    } else {
        Err(ViewpointError::InvalidConfig {
            field,
            value: value as f64,
            reason: "must be >= 1",
        })
    }
}

/// A count in `lo..=hi`. The upper bounds of the counts that size an allocation or bound a
/// loop are far above any sane use; they exist so a typo'd or hostile config is an error
/// naming the key, not an out-of-memory abort or a search that never returns.
fn in_range(field: &'static str, value: usize, lo: usize, hi: usize) -> Result<(), ViewpointError> {
    if (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ViewpointError::InvalidConfig {
            field,
            value: value as f64,
            reason: "is outside its allowed range (see docs/viewpoint.md)",
        })
    }
}

fn ordered_positive(field: &'static str, bounds: [f64; 2]) -> Result<(), ViewpointError> {
    positive(field, bounds[0])?;
    positive(field, bounds[1])?;
    if bounds[0] <= bounds[1] {
        Ok(())
    } else {
        Err(ViewpointError::InvalidConfig {
            field,
            value: bounds[0],
            reason: "lower bound must not exceed the upper bound",
        })
    }
}

impl SearchConfig {
    /// The configured start position, or the centre of the box's floor face.
    pub fn start_m(&self) -> [f64; 3] {
        self.start_position_m.unwrap_or_else(|| {
            let c = self.search_box.center_m();
            [c[0], c[1], self.search_box.min_m[2]]
        })
    }

    /// Checks every number; the error names the first offending key.
    pub fn validate(&self) -> Result<(), ViewpointError> {
        self.search_box
            .validate()
            .map_err(ViewpointError::SearchBox)?;
        // The GP is cubic in the observations, and a flight makes well under 100.
        in_range("max_observations", self.max_observations, 1, 10_000)?;
        // Collected up front as the paper's random design (the paper: 6).
        in_range("initial_observations", self.initial_observations, 1, 1000)?;
        positive("timeout_s", self.timeout_s)?;
        positive("arrival_radius_m", self.arrival_radius_m)?;
        if let Some(p) = self.start_position_m {
            for (d, &x) in p.iter().enumerate() {
                check_finite(|| format!("start_position_m[{d}]"), x)?;
            }
        }
        self.paper.validate()?;
        self.skyframe.validate()?;
        self.model.validate()
    }
}

impl PaperTuning {
    /// Checks every number; the error names the first offending key.
    pub fn validate(&self) -> Result<(), ViewpointError> {
        positive("paper.signal_variance", self.signal_variance)?;
        positive("paper.length_scale_m", self.length_scale_m)?;
        positive("paper.noise_variance", self.noise_variance)?;
        check_finite(|| "paper.map_alpha".to_owned(), self.map_alpha)?;
        check_finite(|| "paper.map_beta".to_owned(), self.map_beta)?;
        positive("paper.map_variance_floor", self.map_variance_floor)?;
        non_negative("paper.step_c_m", self.step_c_m)?;
        check_finite(|| "paper.step_alpha".to_owned(), self.step_alpha)?;
        check_finite(|| "paper.step_beta".to_owned(), self.step_beta)?;
        at_least_one("paper.converge_count", self.converge_count)?;
        positive("paper.band_sigmas", self.band_sigmas)
    }
}

impl SkyframeTuning {
    /// Checks every number; the error names the first offending key.
    pub fn validate(&self) -> Result<(), ViewpointError> {
        // Frames are buffered per observation; 1000 is 33 s of hover at 30 Hz (default 15).
        in_range(
            "skyframe.frames_per_observation",
            self.frames_per_observation,
            1,
            1000,
        )?;
        // The maximin design is quadratic in its points (default 4).
        in_range("skyframe.design_points", self.design_points, 1, 1000)?;
        non_negative("skyframe.design_margin", self.design_margin)?;
        if self.design_margin >= 0.5 {
            return Err(ViewpointError::InvalidConfig {
                field: "skyframe.design_margin",
                value: self.design_margin,
                reason: "must be < 0.5",
            });
        }
        // Each start is a whole hyperparameter optimisation (default 2).
        in_range("skyframe.fit_starts", self.fit_starts, 1, 1000)?;
        ordered_positive("skyframe.length_scale_bounds", self.length_scale_bounds)?;
        ordered_positive(
            "skyframe.signal_variance_bounds",
            self.signal_variance_bounds,
        )?;
        ordered_positive("skyframe.noise_variance_bounds", self.noise_variance_bounds)?;
        positive("skyframe.min_noise_variance", self.min_noise_variance)?;
        // The swarm allocates its particles and steps them every iteration (defaults 16, 12).
        in_range("skyframe.swarm_particles", self.swarm_particles, 1, 10_000)?;
        in_range(
            "skyframe.swarm_iterations",
            self.swarm_iterations,
            1,
            10_000,
        )?;
        positive("skyframe.travel_speed_m_s", self.travel_speed_m_s)?;
        positive(
            "skyframe.observation_overhead_s",
            self.observation_overhead_s,
        )?;
        positive("skyframe.log_offset", self.log_offset)?;
        positive("skyframe.cap_quantile", self.cap_quantile)?;
        if self.cap_quantile > 1.0 {
            return Err(ViewpointError::InvalidConfig {
                field: "skyframe.cap_quantile",
                value: self.cap_quantile,
                reason: "must be <= 1",
            });
        }
        non_negative("skyframe.stop_margin", self.stop_margin)?;
        if self.stop_margin >= 1.0 {
            return Err(ViewpointError::InvalidConfig {
                field: "skyframe.stop_margin",
                value: self.stop_margin,
                reason: "must be < 1",
            });
        }
        positive("skyframe.stop_probability", self.stop_probability)?;
        if self.stop_probability >= 1.0 {
            return Err(ViewpointError::InvalidConfig {
                field: "skyframe.stop_probability",
                value: self.stop_probability,
                reason: "must be < 1",
            });
        }
        at_least_one("skyframe.stop_patience", self.stop_patience)?;
        non_negative("skyframe.recommend_kappa", self.recommend_kappa)?;
        non_negative("skyframe.prior_quantile", self.prior_quantile)?;
        non_negative("skyframe.outlier_z", self.outlier_z)?;
        positive(
            "skyframe.outlier_noise_variance",
            self.outlier_noise_variance,
        )?;
        if self.prior_quantile > 1.0 {
            return Err(ViewpointError::InvalidConfig {
                field: "skyframe.prior_quantile",
                value: self.prior_quantile,
                reason: "must be <= 1",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huge_counts_are_errors_naming_the_key() {
        type Set = fn(&mut SearchConfig, usize);
        let cases: [(&str, usize, Set); 7] = [
            ("max_observations", 10_000, |c, n| c.max_observations = n),
            ("initial_observations", 1000, |c, n| {
                c.initial_observations = n
            }),
            ("skyframe.frames_per_observation", 1000, |c, n| {
                c.skyframe.frames_per_observation = n
            }),
            ("skyframe.design_points", 1000, |c, n| {
                c.skyframe.design_points = n
            }),
            ("skyframe.fit_starts", 1000, |c, n| {
                c.skyframe.fit_starts = n
            }),
            ("skyframe.swarm_particles", 10_000, |c, n| {
                c.skyframe.swarm_particles = n
            }),
            ("skyframe.swarm_iterations", 10_000, |c, n| {
                c.skyframe.swarm_iterations = n
            }),
        ];
        for (key, max, set) in cases {
            let mut c = SearchConfig::default();
            set(&mut c, max);
            c.validate()
                .unwrap_or_else(|e| panic!("{key} = {max} is allowed: {e}"));
            for n in [0, max + 1, usize::MAX] {
                let mut c = SearchConfig::default();
                set(&mut c, n);
                let e = c.validate().unwrap_err().to_string();
                assert!(e.starts_with(&format!("{key} = ")), "{key} = {n}: {e}");
            }
        }
    }
}
