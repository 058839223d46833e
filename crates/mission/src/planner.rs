//! The viewpoint planners a mission can fly: the viewpoint crate's searches
//! (`paper`, `skyframe`), the paper's two baselines and a generic GP-EI.
//!
//! Contract: every planner is an ask/tell state machine behind [`Planner`]:
//! `next_target` until done, `observe` with the frames seen while hovering
//! there, `check_time` every tick between observations (the mission's step calls it
//! while flying to a target and collecting there). The baselines:
//! - `pso`: PSO alone — a classic swarm (the pso crate's eqs. 18a, b) whose
//!   particles are flown to one by one and observed once each (the mean of
//!   `frames_per_observation` frames, 1 by default); after the last particle of
//!   an iteration the swarm moves. It recommends the best single observation
//!   (its target) and ends at the timeout or the observation budget.
//! - `grid`: the paper's 4×2×2 corner-inclusive grid over the box, flown in a
//!   serpentine order, each node observed once; it recommends the best node.
//! - `gp-ei`: generic Bayesian optimisation, the black-box optimiser a practitioner would
//!   reach for: the viewpoint crate's GP search with D^c modelled as it is (no log, no
//!   clipping, the prior at the observations' median), plain expected improvement (flight
//!   priced at 1000 m/s, i.e. not at all), one frame per observation, the same
//!   recommendation, and no stop rule: it ends at the timeout or the budget.
//!
//! `skyframe` is model-based when it is given a composition context (what the mission
//! scores against): it then predicts D^c from the subjects its detections locate.
//!
//! Deterministic for a seed.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use skyframe_pso::{SearchBox, Swarm, SwarmConfig};
use skyframe_viewpoint::{
    CompositionContext, CompositionMap, Method, Observation, ObservationRecord, Outcome, Search,
    SearchConfig, SearchStatus, StopReason, SubjectEstimate, ViewpointError,
};

/// Which planner a mission flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerKind {
    Paper,
    Skyframe,
    Pso,
    Grid,
    GpEi,
}

impl PlannerKind {
    pub const ALL: [Self; 5] = [
        Self::Paper,
        Self::Pso,
        Self::Grid,
        Self::GpEi,
        Self::Skyframe,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Skyframe => "skyframe",
            Self::Pso => "pso",
            Self::Grid => "grid",
            Self::GpEi => "gp-ei",
        }
    }
}

impl std::fmt::Display for PlannerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// An unknown planner name.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("unknown method `{0}` (expected paper, skyframe, pso, grid or gp-ei)")]
pub struct UnknownPlanner(pub String);

impl std::str::FromStr for PlannerKind {
    type Err = UnknownPlanner;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "paper" => Ok(Self::Paper),
            "skyframe" => Ok(Self::Skyframe),
            "pso" => Ok(Self::Pso),
            "grid" => Ok(Self::Grid),
            "gp-ei" => Ok(Self::GpEi),
            other => Err(UnknownPlanner(other.to_owned())),
        }
    }
}

/// An ask/tell viewpoint planner.
pub trait Planner {
    /// Where to observe next; `None` once done.
    fn next_target(&mut self) -> Option<[f64; 3]>;
    /// Frames to collect per observation.
    fn frames_per_observation(&self) -> usize;
    fn observe(&mut self, observation: Observation) -> Result<(), ViewpointError>;
    /// Lets a timeout fire; `t_s` is seconds since the search began.
    fn check_time(&mut self, t_s: f64);
    /// The result once done.
    fn outcome(&self) -> Option<Outcome>;
    /// Every observation made, as the planner reduced it.
    fn history(&self) -> Vec<ObservationRecord>;
    /// The planner's composition map, if it has a model.
    fn map(&self) -> Option<CompositionMap>;
    /// The subjects the planner located from its detections (model-based `skyframe` only).
    fn subjects(&self) -> Vec<SubjectEstimate> {
        Vec::new()
    }
}

/// The `gp-ei` baseline's settings over `config` (see the module docs).
pub fn gp_ei_config(config: &SearchConfig) -> SearchConfig {
    let mut c = config.clone();
    c.method = Method::Skyframe;
    let t = &mut c.skyframe;
    t.frames_per_observation = 1;
    t.log_transform = false;
    t.cap_quantile = 1.0;
    t.prior_quantile = 0.5;
    t.outlier_z = 0.0;
    t.travel_speed_m_s = 1000.0;
    // No stop rule: probabilities are never below 1e-300 of anything that counts.
    t.stop_probability = f64::MIN_POSITIVE;
    c
}

/// Builds the planner `kind` over `config.search_box` with `seed`. `config`
/// supplies the budgets and, for the viewpoint searches, everything else; its
/// method is set from `kind`. `context` (the reference, camera and scoring the
/// mission uses) makes `skyframe` model-based; the other planners ignore it.
pub fn build(
    kind: PlannerKind,
    config: &SearchConfig,
    seed: u64,
    context: Option<CompositionContext>,
) -> Result<Box<dyn Planner + Send>, ViewpointError> {
    Ok(match kind {
        PlannerKind::Paper => {
            let config = SearchConfig {
                method: Method::Paper,
                ..config.clone()
            };
            Box::new(Search::new(config, seed)?)
        }
        PlannerKind::Skyframe => {
            let config = SearchConfig {
                method: Method::Skyframe,
                ..config.clone()
            };
            Box::new(Search::with_context(config, context, seed)?)
        }
        PlannerKind::GpEi => Box::new(Search::new(gp_ei_config(config), seed)?),
        PlannerKind::Pso => Box::new(PsoPlanner::new(config, seed)?),
        PlannerKind::Grid => Box::new(GridPlanner::new(config)),
    })
}

impl Planner for Search {
    fn next_target(&mut self) -> Option<[f64; 3]> {
        Search::next_target(self)
    }

    fn frames_per_observation(&self) -> usize {
        Search::frames_per_observation(self)
    }

    fn observe(&mut self, observation: Observation) -> Result<(), ViewpointError> {
        Search::observe(self, observation)
    }

    fn check_time(&mut self, t_s: f64) {
        Search::check_time(self, t_s);
    }

    fn outcome(&self) -> Option<Outcome> {
        match self.status() {
            SearchStatus::Searching => None,
            SearchStatus::Done(outcome) => Some(*outcome),
        }
    }

    fn history(&self) -> Vec<ObservationRecord> {
        Search::history(self).to_vec()
    }

    fn map(&self) -> Option<CompositionMap> {
        Some(Search::map(self))
    }

    fn subjects(&self) -> Vec<SubjectEstimate> {
        Search::subjects(self)
    }
}

fn mean(values: &[f64]) -> f64 {
    values.iter().sum::<f64>() / values.len() as f64
}

fn record(observation: &Observation) -> ObservationRecord {
    ObservationRecord {
        position_m: observation.position_m,
        dc: mean(&observation.dc_frames),
        dc_variance: None,
        t_s: observation.t_s,
    }
}

fn check(observation: &Observation) -> Result<(), ViewpointError> {
    if observation.dc_frames.is_empty() {
        return Err(ViewpointError::NoFrames);
    }
    Ok(())
}

/// Shared bookkeeping of the baselines: history, best, end.
#[derive(Debug, Clone)]
struct Baseline {
    timeout_s: f64,
    max_observations: usize,
    records: Vec<ObservationRecord>,
    /// The target each observation was made for (what the baselines recommend: a
    /// node of the box, not the slightly off position actually reached).
    targets: Vec<[f64; 3]>,
    done: Option<Outcome>,
}

impl Baseline {
    fn new(config: &SearchConfig) -> Self {
        Self {
            timeout_s: config.timeout_s,
            max_observations: config.max_observations,
            records: Vec::new(),
            targets: Vec::new(),
            done: None,
        }
    }

    fn finish(&mut self, reason: StopReason, fallback_m: [f64; 3]) {
        if self.done.is_some() {
            return;
        }
        let best = self
            .records
            .iter()
            .zip(&self.targets)
            .min_by(|a, b| a.0.dc.total_cmp(&b.0.dc))
            .map_or((fallback_m, f64::NAN), |(r, &target)| (target, r.dc));
        self.done = Some(Outcome {
            best_position_m: best.0,
            best_dc: best.1,
            reason,
            observations: self.records.len(),
        });
    }

    /// Ends the run at the timeout; the baselines share one timeout rule.
    fn check_time(&mut self, t_s: f64, fallback_m: [f64; 3]) {
        if t_s.is_finite() && t_s >= self.timeout_s {
            self.finish(StopReason::Timeout, fallback_m);
        }
    }

    fn push(&mut self, observation: &Observation, target_m: [f64; 3], fallback_m: [f64; 3]) {
        self.records.push(record(observation));
        self.targets.push(target_m);
        if self.records.len() >= self.max_observations {
            self.finish(StopReason::Budget, fallback_m);
        }
    }
}

/// PSO alone, flown on noisy observations.
#[derive(Debug, Clone)]
pub struct PsoPlanner {
    swarm: Swarm,
    rng: ChaCha8Rng,
    /// Index of the particle to observe next in this iteration.
    next_particle: usize,
    /// The values observed this iteration, one per particle so far.
    values: Vec<f64>,
    frames: usize,
    search_box: SearchBox,
    base: Baseline,
}

/// Particles of the PSO-alone baseline.
pub const PSO_PARTICLES: usize = 6;

impl PsoPlanner {
    pub fn new(config: &SearchConfig, seed: u64) -> Result<Self, ViewpointError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let swarm_config = SwarmConfig {
            particles: PSO_PARTICLES,
            ..SwarmConfig::default()
        };
        let swarm = Swarm::new(config.search_box, swarm_config, &mut rng)
            .map_err(ViewpointError::SearchBox)?;
        Ok(Self {
            swarm,
            rng,
            next_particle: 0,
            values: Vec::with_capacity(PSO_PARTICLES),
            frames: 1,
            search_box: config.search_box,
            base: Baseline::new(config),
        })
    }
}

impl Planner for PsoPlanner {
    fn next_target(&mut self) -> Option<[f64; 3]> {
        if self.base.done.is_some() {
            return None;
        }
        self.swarm.positions().get(self.next_particle).copied()
    }

    fn frames_per_observation(&self) -> usize {
        self.frames
    }

    fn observe(&mut self, observation: Observation) -> Result<(), ViewpointError> {
        if self.base.done.is_some() {
            return Err(ViewpointError::AlreadyDone);
        }
        check(&observation)?;
        self.values.push(mean(&observation.dc_frames));
        let target = (self.swarm.positions().get(self.next_particle).copied())
            .unwrap_or(observation.position_m);
        self.base
            .push(&observation, target, self.search_box.center_m());
        self.next_particle += 1;
        if self.next_particle == self.swarm.positions().len() {
            // The swarm evaluates its particles in order: hand it what was observed.
            let values = std::mem::take(&mut self.values);
            let mut k = 0;
            self.swarm.step(
                &mut |_| {
                    let v = values.get(k).copied().unwrap_or(f64::INFINITY);
                    k += 1;
                    v
                },
                &mut self.rng,
            );
            self.next_particle = 0;
        }
        Ok(())
    }

    fn check_time(&mut self, t_s: f64) {
        self.base.check_time(t_s, self.search_box.center_m());
    }

    fn outcome(&self) -> Option<Outcome> {
        self.base.done
    }

    fn history(&self) -> Vec<ObservationRecord> {
        self.base.records.clone()
    }

    fn map(&self) -> Option<CompositionMap> {
        None
    }
}

/// The paper's 4×2×2 full-range grid.
#[derive(Debug, Clone)]
pub struct GridPlanner {
    nodes: Vec<[f64; 3]>,
    search_box: SearchBox,
    base: Baseline,
}

/// The paper's grid resolution.
pub const PAPER_GRID: [usize; 3] = [4, 2, 2];

impl GridPlanner {
    pub fn new(config: &SearchConfig) -> Self {
        let [nx, ny, nz] = PAPER_GRID;
        let grid = config.search_box.grid(PAPER_GRID);
        // Serpentine: x forth and back along each row, rows back and forth in each layer.
        let mut nodes = Vec::with_capacity(grid.len());
        for iz in 0..nz {
            for jy in 0..ny {
                let iy = if iz % 2 == 0 { jy } else { ny - 1 - jy };
                for jx in 0..nx {
                    let row = iz * ny + jy;
                    let ix = if row % 2 == 0 { jx } else { nx - 1 - jx };
                    nodes.push(grid[ix + nx * (iy + ny * iz)]);
                }
            }
        }
        let mut base = Baseline::new(config);
        base.max_observations = base.max_observations.min(nodes.len());
        Self {
            nodes,
            search_box: config.search_box,
            base,
        }
    }
}

impl Planner for GridPlanner {
    fn next_target(&mut self) -> Option<[f64; 3]> {
        if self.base.done.is_some() {
            return None;
        }
        self.nodes.get(self.base.records.len()).copied()
    }

    fn frames_per_observation(&self) -> usize {
        1
    }

    fn observe(&mut self, observation: Observation) -> Result<(), ViewpointError> {
        if self.base.done.is_some() {
            return Err(ViewpointError::AlreadyDone);
        }
        check(&observation)?;
        let target =
            (self.nodes.get(self.base.records.len()).copied()).unwrap_or(observation.position_m);
        self.base
            .push(&observation, target, self.search_box.center_m());
        Ok(())
    }

    fn check_time(&mut self, t_s: f64) {
        self.base.check_time(t_s, self.search_box.center_m());
    }

    fn outcome(&self) -> Option<Outcome> {
        self.base.done
    }

    fn history(&self) -> Vec<ObservationRecord> {
        self.base.records.clone()
    }

    fn map(&self) -> Option<CompositionMap> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(p: [f64; 3], dc: f64, t_s: f64) -> Observation {
        Observation {
            position_m: p,
            dc_frames: vec![dc],
            t_s,
            views: Vec::new(),
        }
    }

    #[test]
    fn the_grid_visits_all_sixteen_nodes_once_and_picks_the_best() {
        let config = SearchConfig::default();
        let mut grid = GridPlanner::new(&config);
        let mut seen = Vec::new();
        let mut t = 0.0;
        while let Some(p) = grid.next_target() {
            let dc = (p[0] - 0.5).abs() + (p[1] + 0.75).abs() + (p[2] - 1.8).abs();
            grid.observe(obs(p, dc, t)).unwrap();
            seen.push(p);
            t += 1.0;
        }
        assert_eq!(seen.len(), 16);
        let mut sorted = seen.clone();
        sorted.sort_by(|a, b| a.partial_cmp(b).unwrap());
        sorted.dedup();
        assert_eq!(sorted.len(), 16);
        // Consecutive nodes are neighbours (serpentine): never more than one box side apart.
        for w in seen.windows(2) {
            let d: f64 = (0..3)
                .map(|k| (w[0][k] - w[1][k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(d <= 1.5 + 1e-9, "{w:?}");
        }
        let outcome = grid.outcome().unwrap();
        assert_eq!(outcome.reason, StopReason::Budget);
        assert_eq!(outcome.best_position_m, [0.5, -0.75, 1.8]);
    }

    #[test]
    fn pso_alone_moves_its_swarm_after_each_round_and_stops_at_the_timeout() {
        let config = SearchConfig::default();
        let mut pso = PsoPlanner::new(&config, 3).unwrap();
        let first: Vec<[f64; 3]> = (0..PSO_PARTICLES)
            .map(|i| {
                let p = pso.next_target().unwrap();
                pso.observe(obs(p, p[0].abs(), i as f64)).unwrap();
                p
            })
            .collect();
        let next = pso.next_target().unwrap();
        assert!(!first.contains(&next), "the swarm moved");
        pso.check_time(119.0);
        assert!(pso.outcome().is_none());
        pso.check_time(120.0);
        let outcome = pso.outcome().unwrap();
        assert_eq!(outcome.reason, StopReason::Timeout);
        let best = first
            .iter()
            .copied()
            .min_by(|a, b| a[0].abs().total_cmp(&b[0].abs()))
            .unwrap();
        assert_eq!(outcome.best_position_m, best);
        assert!(pso.next_target().is_none());
    }

    #[test]
    fn names_round_trip() {
        for kind in PlannerKind::ALL {
            assert_eq!(kind.name().parse::<PlannerKind>().unwrap(), kind);
        }
        assert!("gp".parse::<PlannerKind>().is_err());
    }
}
