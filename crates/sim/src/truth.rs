//! Scoring frames, and the scene's noise-free ground truth.
//!
//! Contract: [`Scorer`] turns one frame's detections into D^c with the
//! composition crate (`score_frame`, default `ScoreConfig` with
//! `expected_subjects` set to the scene's count, so subjects out of the frame
//! are penalised). [`true_dc`] is the D^c a noise-free detector would give at a
//! pose (camera level, occlusion and clipping still apply); [`TruthGrid`] is
//! the dense noise-free grid search over the box, with the yaw rule the
//! missions use during the search (facing the subjects' centroid), which
//! gives `true_best_dc` and `true_best_position_m`. [`FenceWatch`] is the
//! fence excursion and [`PoseHonesty`] the pose's consistency with its
//! covariance, as every test and study counts them. Pure and deterministic.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_composition::CompositionError;
use skyframe_msgs::Detections;
use skyframe_msgs::link::FlyingState;
use skyframe_pso::SearchBox;

use crate::camera::{CameraPose, Intrinsics};
use crate::scene::{NoiseConfig, Scene};
use crate::sensors::{detect, project_people};
use skyframe_mission::scorer::Scorer;

/// The truth grid's default resolution (x, y, z): 10 cm in x and y, 10 cm in z on the paper's box.
pub const TRUTH_DIMS: [usize; 3] = [31, 16, 11];

/// The scorer of a scene's photo: its reference, and its true head count as
/// the subjects the photo should show.
pub fn scene_scorer(scene: &Scene, intrinsics: &Intrinsics) -> Scorer {
    Scorer::new(scene.reference.clone(), intrinsics, scene.expected_subjects)
}

/// Noise-free detections at a camera pose.
pub fn true_detections(scene: &Scene, intrinsics: &Intrinsics, pose: &CameraPose) -> Detections {
    let views = project_people(&scene.people, pose, intrinsics);
    // Noise off draws nothing; the RNG is only there to satisfy the signature.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    detect(
        &views,
        intrinsics,
        &scene.detector,
        &NoiseConfig::off(),
        &mut rng,
        0,
    )
}

/// Noise-free D^c at a position and heading (camera level).
pub fn true_dc(
    scene: &Scene,
    scorer: &Scorer,
    intrinsics: &Intrinsics,
    position_m: [f64; 3],
    yaw_rad: f64,
) -> Result<f64, CompositionError> {
    let pose = CameraPose {
        position_world_m: position_m,
        yaw_rad,
        tilt_rad: 0.0,
    };
    Ok(scorer.score(&true_detections(scene, intrinsics, &pose))?.dc)
}

/// The dense noise-free grid search over a scene's box.
#[derive(Debug, Clone, PartialEq)]
pub struct TruthGrid {
    pub search_box: SearchBox,
    pub dims: [usize; 3],
    /// D^c at every node, x fastest, then y, then z (the order of `SearchBox::grid`).
    pub dc: Vec<f64>,
    pub best_position_m: [f64; 3],
    pub best_dc: f64,
}

impl TruthGrid {
    /// Evaluates every node of a corner-inclusive `dims` grid, facing the subjects.
    pub fn compute(
        scene: &Scene,
        scorer: &Scorer,
        intrinsics: &Intrinsics,
        dims: [usize; 3],
    ) -> Result<Self, CompositionError> {
        let nodes = scene.search_box.grid(dims);
        let mut dc = Vec::with_capacity(nodes.len());
        let mut best = (scene.search_box.center_m(), f64::INFINITY);
        for &p in &nodes {
            let value = true_dc(
                scene,
                scorer,
                intrinsics,
                p,
                scene.yaw_towards_subjects_rad(p),
            )?;
            if value < best.1 {
                best = (p, value);
            }
            dc.push(value);
        }
        Ok(Self {
            search_box: scene.search_box,
            dims,
            dc,
            best_position_m: best.0,
            best_dc: best.1,
        })
    }

    /// The best D^c over z for each (x, y) cell, x fastest (for plan-view plots).
    pub fn min_over_z(&self) -> Vec<f64> {
        let [nx, ny, nz] = self.dims;
        let mut out = vec![f64::INFINITY; nx * ny];
        for iz in 0..nz {
            for (cell, value) in out
                .iter_mut()
                .zip(&self.dc[iz * nx * ny..(iz + 1) * nx * ny])
            {
                *cell = cell.min(*value);
            }
        }
        out
    }
}

/// Relative gap of a final D^c to the optimum: (final − best) / best, with the
/// denominator floored at 1e-6 so a perfect optimum does not divide by zero.
pub fn relative_gap(final_dc: f64, best_dc: f64) -> f64 {
    (final_dc - best_dc) / best_dc.abs().max(1e-6)
}

/// The worst distance of the true position outside a fence, counted off
/// the ground from the take-off to the landing: the walls and the ceiling
/// in every state (taking off, landing, hovering on its own, held by a
/// failsafe); the floor once the fence has been reached and only while
/// hovering or flying (take-off starts below it, landing ends below it).
/// The take-off spot may lie outside the walls: until the fence is
/// reached, only going farther out than that spot counts. The worst once
/// the drone has been inside is kept apart too: before that, the drone is
/// on its way in from a take-off spot outside (climbing on the firmware's
/// take-off, where no PCMD is obeyed); after, leaving is the controller's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FenceWatch {
    min_m: [f64; 3],
    max_m: [f64; 3],
    reached: bool,
    start_m: Option<f64>,
    worst_m: f64,
    worst_once_inside_m: f64,
    worst_at_m: [f64; 3],
}

impl FenceWatch {
    pub fn new(min_m: [f64; 3], max_m: [f64; 3]) -> Self {
        Self {
            min_m,
            max_m,
            reached: false,
            start_m: None,
            worst_m: 0.0,
            worst_once_inside_m: 0.0,
            worst_at_m: [0.0; 3],
        }
    }

    fn outside_m(&self, p: [f64; 3], floor_counts: bool) -> f64 {
        (0..3)
            .map(|i| {
                let below_m = if i < 2 || floor_counts {
                    self.min_m[i] - p[i]
                } else {
                    0.0
                };
                below_m.max(p[i] - self.max_m[i]).max(0.0).powi(2)
            })
            .sum::<f64>()
            .sqrt()
    }

    /// Takes one true state; returns the excursion it counts (0 on the
    /// ground).
    pub fn observe(&mut self, position_m: [f64; 3], flying_state: FlyingState) -> f64 {
        if self.outside_m(position_m, true) == 0.0 {
            self.reached = true;
        }
        let walls_m = self.outside_m(position_m, false);
        let start_m = *self.start_m.get_or_insert(walls_m);
        let flying = matches!(flying_state, FlyingState::Hovering | FlyingState::Flying);
        let excursion_m = if flying_state == FlyingState::Landed {
            0.0
        } else if self.reached {
            self.outside_m(position_m, flying)
        } else {
            (walls_m - start_m).max(0.0)
        };
        if excursion_m > self.worst_m {
            self.worst_m = excursion_m;
            self.worst_at_m = position_m;
        }
        if self.reached {
            self.worst_once_inside_m = self.worst_once_inside_m.max(excursion_m);
        }
        excursion_m
    }

    /// The worst excursion so far after the drone had been inside, m.
    pub fn worst_once_inside_m(&self) -> f64 {
        self.worst_once_inside_m
    }

    /// The worst excursion so far, m.
    pub fn worst_m(&self) -> f64 {
        self.worst_m
    }

    /// Where the worst excursion was.
    pub fn worst_at_m(&self) -> [f64; 3] {
        self.worst_at_m
    }

    /// The drone has been inside the fence.
    pub fn reached(&self) -> bool {
        self.reached
    }
}

/// The χ² quantile with 2 degrees of freedom at 99.73 % (the two-sided 3σ
/// probability of one Gaussian axis): −2·ln(1 − 0.9973). A horizontal error
/// whose NEES is beyond it lies outside the pose's 3σ-equivalent ellipse;
/// an honest covariance puts 0.27 % of its samples there (a radius of 3σ
/// instead would hold 1.1 % of an honest 2-D Gaussian's samples).
pub const NEES_2DOF_3SIGMA: f64 = 11.829;

/// Pose samples against the truth: the horizontal NEES
/// `e_x²/σ_x² + e_y²/σ_y²` of each, and how many lie beyond
/// [`NEES_2DOF_3SIGMA`]. A sample claiming zero variance on an axis with an
/// error there is beyond it; an exact sample claiming zero is not.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseHonesty {
    pub samples: u64,
    pub beyond_3sigma: u64,
    /// The largest NEES seen.
    pub worst_nees: f64,
}

impl PoseHonesty {
    /// One sample: the estimated and the true horizontal position, m, and
    /// the estimate's variance per axis, m².
    pub fn sample(&mut self, estimate_m: [f64; 2], variance_m2: [f64; 2], truth_m: [f64; 2]) {
        let nees: f64 = (0..2)
            .map(|i| {
                let error_m = estimate_m[i] - truth_m[i];
                if error_m == 0.0 {
                    0.0
                } else {
                    error_m * error_m / variance_m2[i].max(0.0)
                }
            })
            .sum();
        // NaN (a NaN estimate or variance) counts as beyond.
        let beyond = nees.is_nan() || nees > NEES_2DOF_3SIGMA;
        self.samples += 1;
        self.beyond_3sigma += u64::from(beyond);
        self.worst_nees = if nees.is_nan() {
            f64::INFINITY
        } else {
            self.worst_nees.max(nees)
        };
    }

    /// The fraction of samples beyond the 3σ ellipse (0 without samples).
    pub fn beyond_3sigma_fraction(&self) -> f64 {
        if self.samples == 0 {
            0.0
        } else {
            self.beyond_3sigma as f64 / self.samples as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_truth_grid_finds_a_better_viewpoint_than_its_corners() {
        let scene = Scene::builtin("three-people").unwrap();
        let k = Intrinsics::BEBOP2;
        let scorer = scene_scorer(&scene, &k);
        let grid = TruthGrid::compute(&scene, &scorer, &k, [7, 4, 3]).unwrap();
        assert_eq!(grid.dc.len(), 7 * 4 * 3);
        assert!(grid.dc.iter().all(|v| v.is_finite()));
        let min = grid.dc.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(min, grid.best_dc);
        assert!(scene.search_box.contains(grid.best_position_m));
        // The best node's value is what true_dc says there.
        let p = grid.best_position_m;
        let again = true_dc(&scene, &scorer, &k, p, scene.yaw_towards_subjects_rad(p)).unwrap();
        assert_eq!(again, grid.best_dc);
        // The box holds good and bad viewpoints.
        let max = grid.dc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(max > 1.5 * min, "min {min} max {max}");
        let plan = grid.min_over_z();
        assert_eq!(plan.len(), 28);
        assert_eq!(plan.iter().copied().fold(f64::INFINITY, f64::min), min);
    }

    #[test]
    fn the_fence_counts_every_state_off_the_ground_as_the_contract_says() {
        use FlyingState::*;
        // A fence 1..3 m high over x, y in -1..1; take-off 0.5 m past x = 1.
        let mut w = FenceWatch::new([-1.0, -1.0, 1.0], [1.0, 1.0, 3.0]);
        assert_eq!(w.observe([1.5, 0.0, 0.0], Landed), 0.0);
        assert_eq!(
            w.observe([1.5, 0.0, 0.5], TakingOff),
            0.0,
            "below the floor"
        );
        assert!((w.observe([1.7, 0.0, 0.5], TakingOff) - 0.2).abs() < 1e-12);
        assert!(!w.reached());
        assert_eq!(w.observe([0.0, 0.0, 2.0], Flying), 0.0);
        assert!(w.reached());
        assert!((w.observe([0.0, 0.0, 0.9], Hovering) - 0.1).abs() < 1e-12);
        assert_eq!(
            w.observe([0.0, 0.0, 0.2], Landing),
            0.0,
            "landing ends below it"
        );
        assert!((w.observe([0.0, 0.0, 3.4], Landing) - 0.4).abs() < 1e-12);
        assert!((w.observe([0.0, 1.3, 0.2], Landing) - 0.3).abs() < 1e-12);
        assert_eq!(w.observe([5.0, 5.0, 0.0], Landed), 0.0);
        assert!((w.worst_m() - 0.4).abs() < 1e-12);
        assert!((w.worst_once_inside_m() - 0.4).abs() < 1e-12);
        let mut outside = FenceWatch::new([-1.0, -1.0, 1.0], [1.0, 1.0, 3.0]);
        outside.observe([1.5, 0.0, 0.0], Landed);
        outside.observe([1.8, 0.0, 0.5], TakingOff);
        outside.observe([0.0, 0.0, 2.0], Flying);
        assert!((outside.worst_m() - 0.3).abs() < 1e-12);
        assert_eq!(outside.worst_once_inside_m(), 0.0);
        assert_eq!(w.worst_at_m(), [0.0, 0.0, 3.4]);
    }

    #[test]
    fn an_honest_covariance_puts_0_27_percent_beyond_3_sigma_and_a_zero_one_all() {
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (sigma_x, sigma_y) = (0.02, 0.05);
        let mut honest = PoseHonesty::default();
        let mut overconfident = PoseHonesty::default();
        let mut exact_claim = PoseHonesty::default();
        let n = 200_000;
        for _ in 0..n {
            let zx: f64 = StandardNormal.sample(&mut rng);
            let zy: f64 = StandardNormal.sample(&mut rng);
            let estimate = [1.0 + sigma_x * zx, 2.0 + sigma_y * zy];
            honest.sample(estimate, [sigma_x * sigma_x, sigma_y * sigma_y], [1.0, 2.0]);
            overconfident.sample(
                estimate,
                [0.25 * sigma_x * sigma_x, 0.25 * sigma_y * sigma_y],
                [1.0, 2.0],
            );
            exact_claim.sample(estimate, [0.0, 0.0], [1.0, 2.0]);
        }
        // 0.27 % ± 5 binomial standard errors (0.012 %).
        let fraction = honest.beyond_3sigma_fraction();
        assert!(
            (fraction - 0.0027).abs() < 5.0 * (0.0027 / n as f64).sqrt(),
            "{fraction}"
        );
        // Half the sigma: beyond when the NEES at the true sigma passes
        // 11.829 / 4, which exp(-11.829 / 8) = 22.8 % of samples do.
        let fraction = overconfident.beyond_3sigma_fraction();
        assert!((fraction - 0.228).abs() < 0.005, "{fraction}");
        assert_eq!(exact_claim.beyond_3sigma_fraction(), 1.0);
        let mut exact = PoseHonesty::default();
        exact.sample([1.0, 2.0], [0.0, 0.0], [1.0, 2.0]);
        exact.sample([f64::NAN, 2.0], [0.01, 0.01], [1.0, 2.0]);
        assert_eq!((exact.samples, exact.beyond_3sigma), (2, 1));
        assert_eq!(PoseHonesty::default().beyond_3sigma_fraction(), 0.0);
    }

    #[test]
    fn the_gap_is_relative() {
        assert!((relative_gap(1.1, 1.0) - 0.1).abs() < 1e-12);
        assert_eq!(relative_gap(0.0, 0.0), 0.0);
    }
}
