//! The viewpoint benchmark nobody can tune to one scene: seeded random scenes, and the
//! search alone on a scene's objective (no flight dynamics), as `skyframe plan` would be
//! driven by a caller.
//!
//! Contract:
//! - [`random_scene`]: 2–6 standing people (heights 1.50–1.90 m, shoulder widths
//!   0.36–0.54 m) in a slanted, jittered row 2.3–4.3 m in front of the paper's box, spaced
//!   0.55–1.5 m, at least 0.5 m apart; the reference a preset for that many people
//!   (`thirds-row-3`, `diagonal-3` or `centred` for 3; `rule-of-thirds-2`,
//!   `golden-ratio-2` or `centred` otherwise); markers and take-off of the built-in
//!   scenes. The same seed gives the same scene.
//! - [`run_objective`]: one search on a scene's objective. An observation at x is one frame
//!   from the camera at x facing the subjects' centroid (camera level): the detector model's
//!   boxes (noise-free or with the scene's noise, seeded) scored by the scene's scorer; a
//!   frame nobody can be scored in counts every subject lost. Time: 1 m/s flight from the
//!   previous point (the entry point, the take-off spot clamped into the box at mid height,
//!   first) plus 3 s per observation. The planner gets the frame's boxes and heading only
//!   when `with_boxes`. The gap is the noise-free D^c at the recommendation (same heading
//!   rule) against the truth grid's optimum.
//!   Deterministic for a scene, method, config and seed.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use skyframe_composition::CompositionError;
use skyframe_viewpoint::{
    CompositionContext, FrameView, Observation, SearchConfig, ViewpointError,
};

use crate::camera::{CameraPose, Intrinsics};
use crate::report::percentile;
use crate::scene::{
    BoxSpec, Marker, NoiseConfig, Person, ReferenceSpec, Scene, SceneError, SceneFile,
};
use crate::sensors::{detect, project_people};
use crate::truth::{TruthGrid, relative_gap, scene_scorer, true_dc};
use skyframe_mission::planner::{self, PlannerKind};
use skyframe_mission::scorer::Scorer;

/// Cruise speed of the benchmark's flight model, m/s.
pub const TRAVEL_SPEED_M_S: f64 = 1.0;
/// Settling and observing at a viewpoint, s.
pub const OBSERVATION_S: f64 = 3.0;
/// The budget of observations a search gets in the benchmark (its timeout still applies).
pub const MAX_OBSERVATIONS: usize = 60;

/// A seeded random scene (see the module contract).
pub fn random_scene(seed: u64) -> Result<Scene, SceneError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5CE7_E5EE_D000_0000);
    let n: usize = rng.random_range(2..=6);
    let spacing_m: f64 = rng.random_range(0.55..1.5);
    let centre_x: f64 = rng.random_range(-1.0..1.0);
    let centre_y: f64 = rng.random_range(2.8..3.8);
    let slope: f64 = rng.random_range(-0.3..0.3);
    let mut people: Vec<Person> = Vec::with_capacity(n);
    let mut attempts = 0;
    while people.len() < n && attempts < 1000 {
        attempts += 1;
        let i = people.len() as f64 - 0.5 * (n as f64 - 1.0);
        let x = centre_x + i * spacing_m + rng.random_range(-0.15..0.15);
        let y = centre_y + slope * (x - centre_x) + rng.random_range(-0.3..0.3);
        let candidate = Person {
            position_m: [x, y.clamp(2.3, 4.3)],
            height_m: rng.random_range(1.5..1.9),
            width_m: rng.random_range(0.36..0.54),
        };
        let clear = people.iter().all(|p| {
            (p.position_m[0] - candidate.position_m[0])
                .hypot(p.position_m[1] - candidate.position_m[1])
                >= 0.5
        });
        if clear {
            people.push(candidate);
        }
    }
    let presets: &[&str] = if people.len() == 3 {
        &["thirds-row-3", "diagonal-3", "centred"]
    } else {
        &["rule-of-thirds-2", "golden-ratio-2", "centred"]
    };
    let reference = presets[rng.random_range(0..presets.len())];
    // Markers, take-off and detector of the built-in three-people scene; its
    // wall marker (the one behind its people) on this scene's own back wall
    // (5 cm before it, as there), which stands wherever the rearmost person
    // puts it; its take-off marker where it stands.
    let base = Scene::builtin("three-people")?;
    let base_rear_y_m = base
        .people
        .iter()
        .map(|p| p.position_m[1])
        .fold(f64::NEG_INFINITY, f64::max);
    let wall_y_m = crate::render::back_wall_y_m(&people);
    let extra_markers = base
        .extra_markers
        .iter()
        .map(|m| {
            if m.position_m[1] > base_rear_y_m {
                Marker {
                    position_m: [m.position_m[0], wall_y_m - 0.05],
                    ..*m
                }
            } else {
                *m
            }
        })
        .collect();
    Scene::from_file(SceneFile {
        name: format!("random-{seed}"),
        description: format!("{} people, reference {reference}", people.len()),
        people,
        marker: base.marker,
        extra_markers,
        takeoff: base.takeoff,
        search_box: BoxSpec {
            min_m: base.search_box.min_m,
            max_m: base.search_box.max_m,
        },
        keep_out_m: 0.5,
        reference: ReferenceSpec::Preset(reference.to_owned()),
        expected_subjects: None,
        detector: base.detector,
        noise: NoiseConfig::default(),
        search: None,
    })
}

/// The seed of a random scene's name (`random-SEED`, as [`random_scene`] names it), so a
/// recording of a random scene can be replayed by its name.
pub fn random_scene_seed(name: &str) -> Option<u64> {
    name.strip_prefix("random-")?.parse().ok()
}

/// Why a benchmark run could not be made.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Viewpoint(#[from] ViewpointError),
    #[error("composition: {0}")]
    Composition(#[from] CompositionError),
    #[error(transparent)]
    Scene(#[from] SceneError),
}

/// One search on a scene's objective.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectiveRun {
    pub scene: String,
    pub method: String,
    pub with_boxes: bool,
    pub noise: bool,
    pub seed: u64,
    pub reason: String,
    pub observations: usize,
    pub search_time_s: f64,
    pub best_position_m: [f64; 3],
    /// The planner's estimate of D^c there.
    pub predicted_dc: f64,
    /// The noise-free D^c there.
    pub true_dc: f64,
    pub true_best_dc: f64,
    pub gap: f64,
}

/// The objective of a scene: one frame's D^c and boxes at a position.
pub struct Objective<'a> {
    scene: &'a Scene,
    scorer: Scorer,
    intrinsics: Intrinsics,
    noise: NoiseConfig,
}

impl<'a> Objective<'a> {
    pub fn new(scene: &'a Scene, noise: bool) -> Self {
        let intrinsics = Intrinsics::BEBOP2;
        Self {
            scene,
            scorer: scene_scorer(scene, &intrinsics),
            intrinsics,
            noise: if noise {
                scene.noise
            } else {
                NoiseConfig::off()
            },
        }
    }

    /// What the planner scores against.
    pub fn context(&self) -> CompositionContext {
        CompositionContext {
            reference: self.scorer.reference().clone(),
            intrinsics: self.intrinsics,
            score: self.scorer.config().clone(),
        }
    }

    /// One frame at `p` facing the subjects: its D^c and what the camera saw.
    pub fn frame(&self, p: [f64; 3], rng: &mut ChaCha8Rng) -> (f64, FrameView) {
        let pose = CameraPose {
            position_world_m: p,
            yaw_rad: self.scene.yaw_towards_subjects_rad(p),
            tilt_rad: 0.0,
        };
        let views = project_people(&self.scene.people, &pose, &self.intrinsics);
        let detections = detect(
            &views,
            &self.intrinsics,
            &self.scene.detector,
            &self.noise,
            rng,
            0,
        );
        let boxes: Vec<[f64; 4]> = detections.corners_px();
        let dc = self.scorer.score(&detections).map_or_else(
            |_| self.scorer.config().lost_subject_penalty * self.scene.expected_subjects as f64,
            |s| s.dc,
        );
        (
            dc,
            FrameView {
                yaw_rad: pose.yaw_rad,
                tilt_rad: 0.0,
                boxes_px: boxes,
            },
        )
    }

    /// The noise-free D^c at `p`, facing the subjects.
    pub fn true_dc(&self, p: [f64; 3]) -> Result<f64, CompositionError> {
        true_dc(
            self.scene,
            &self.scorer,
            &self.intrinsics,
            p,
            self.scene.yaw_towards_subjects_rad(p),
        )
    }
}

/// The entry point of a scene: the take-off spot clamped into the box at mid height.
pub fn entry_m(scene: &Scene) -> [f64; 3] {
    let b = scene.search_box;
    b.clamp([
        scene.takeoff.position_m[0],
        scene.takeoff.position_m[1],
        b.center_m()[2],
    ])
}

/// One search of `method` on `scene`'s objective (see the module contract). `config` gives
/// the budgets and tuning (its box is replaced by the scene's).
pub fn run_objective(
    scene: &Scene,
    truth: &TruthGrid,
    method: PlannerKind,
    config: &SearchConfig,
    with_boxes: bool,
    noise: bool,
    seed: u64,
) -> Result<ObjectiveRun, StudyError> {
    let objective = Objective::new(scene, noise);
    let mut config = config.clone();
    config.search_box = scene.search_box;
    config.max_observations = config.max_observations.min(MAX_OBSERVATIONS);
    let start_m = entry_m(scene);
    config.start_position_m = Some(start_m);
    let context = with_boxes.then(|| objective.context());
    let mut planner = planner::build(method, &config, seed, context)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(0x2545_F491_4F6C_DD1D));
    let (mut position, mut t_s) = (start_m, 0.0);
    while let Some(target) = planner.next_target() {
        t_s += distance(position, target) / TRAVEL_SPEED_M_S + OBSERVATION_S;
        position = target;
        let (dc, view) = objective.frame(target, &mut rng);
        planner.observe(Observation {
            position_m: target,
            dc_frames: vec![dc],
            t_s,
            views: if with_boxes { vec![view] } else { Vec::new() },
        })?;
        planner.check_time(t_s);
    }
    let outcome = planner.outcome();
    let (best, predicted, reason, observations) = match outcome {
        Some(o) => (
            o.best_position_m,
            o.best_dc,
            o.reason.to_string(),
            o.observations,
        ),
        None => (scene.search_box.center_m(), f64::NAN, "none".to_owned(), 0),
    };
    let final_dc = objective.true_dc(best)?;
    Ok(ObjectiveRun {
        scene: scene.name.clone(),
        method: method.name().to_owned(),
        with_boxes,
        noise,
        seed,
        reason,
        observations,
        search_time_s: t_s,
        best_position_m: best,
        predicted_dc: predicted,
        true_dc: final_dc,
        true_best_dc: truth.best_dc,
        gap: relative_gap(final_dc, truth.best_dc),
    })
}

/// One line of the benchmark: a planner, whether it sees the boxes, and its timeout.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Arm {
    pub method: PlannerKind,
    pub with_boxes: bool,
    pub timeout_s: f64,
}

impl Arm {
    /// The arm's name in tables: the method, `+boxes` when it sees them.
    pub fn name(&self) -> String {
        if self.with_boxes {
            format!("{}+boxes", self.method)
        } else {
            self.method.name().to_owned()
        }
    }

    /// The benchmark's arms: `skyframe` with the boxes at its own 120 s cap, and every
    /// black-box planner (`skyframe` without boxes among them) given 40 s, except `paper`
    /// at its own 120 s cap and `grid`, which flies its 16 nodes.
    pub fn all() -> Vec<Arm> {
        let arm = |method, with_boxes, timeout_s| Arm {
            method,
            with_boxes,
            timeout_s,
        };
        vec![
            arm(PlannerKind::Skyframe, true, 120.0),
            arm(PlannerKind::Skyframe, false, 40.0),
            arm(PlannerKind::GpEi, false, 40.0),
            arm(PlannerKind::Pso, false, 40.0),
            arm(PlannerKind::Grid, false, 120.0),
            arm(PlannerKind::Paper, false, 120.0),
        ]
    }
}

/// One arm's figures over the benchmark's scenes.
#[derive(Debug, Clone, Serialize)]
pub struct ArmStats {
    pub arm: String,
    pub runs: usize,
    pub median_gap: f64,
    pub p90_gap: f64,
    pub median_search_time_s: f64,
    pub median_observations: f64,
    pub converged: usize,
    /// Of the runs that stopped by the stop rule, the share whose recommendation no
    /// viewpoint beats by the stop margin (true optimum ≥ (1 − margin) · true D^c there).
    pub stop_calibration: Option<f64>,
}

/// The benchmark's result.
#[derive(Debug, Clone, Serialize)]
pub struct ObjectiveStudy {
    pub noise: bool,
    pub scenes: usize,
    pub arms: Vec<ArmStats>,
    pub runs: Vec<ObjectiveRun>,
}

/// Runs every arm on every scene (scene k with seed `seed0 + k`) on `threads` threads.
/// `stop_margin` is the margin the calibration figure checks.
pub fn objective_study(
    scenes: &[(Scene, TruthGrid)],
    arms: &[Arm],
    config: &SearchConfig,
    noise: bool,
    seed0: u64,
    threads: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<ObjectiveStudy, StudyError> {
    let jobs: Vec<(usize, usize)> = (0..arms.len())
        .flat_map(|a| (0..scenes.len()).map(move |k| (a, k)))
        .collect();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let run = |&(a, k): &(usize, usize)| {
        let arm = arms[a];
        let (scene, truth) = &scenes[k];
        let config = SearchConfig {
            timeout_s: arm.timeout_s,
            ..config.clone()
        };
        let row = run_objective(
            scene,
            truth,
            arm.method,
            &config,
            arm.with_boxes,
            noise,
            seed0 + k as u64,
        );
        progress(
            done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1,
            jobs.len(),
        );
        row
    };
    let rows = parallel_map(&jobs, threads, &run);
    let mut runs = Vec::with_capacity(rows.len());
    for (row, &(a, _)) in rows.into_iter().zip(&jobs) {
        let mut row = row?;
        row.method = arms[a].name();
        runs.push(row);
    }
    let margin = config.skyframe.stop_margin;
    let arms = arms
        .iter()
        .map(|arm| {
            let name = arm.name();
            let mine: Vec<&ObjectiveRun> = runs.iter().filter(|r| r.method == name).collect();
            let col = |f: fn(&ObjectiveRun) -> f64| mine.iter().map(|r| f(r)).collect::<Vec<_>>();
            let converged: Vec<&&ObjectiveRun> =
                mine.iter().filter(|r| r.reason == "converged").collect();
            let held = converged
                .iter()
                .filter(|r| r.true_best_dc >= (1.0 - margin) * r.true_dc)
                .count();
            ArmStats {
                arm: name,
                runs: mine.len(),
                median_gap: percentile(&col(|r| r.gap), 0.5),
                p90_gap: percentile(&col(|r| r.gap), 0.9),
                median_search_time_s: percentile(&col(|r| r.search_time_s), 0.5),
                median_observations: percentile(&col(|r| r.observations as f64), 0.5),
                converged: converged.len(),
                stop_calibration: (!converged.is_empty())
                    .then(|| held as f64 / converged.len() as f64),
            }
        })
        .collect();
    Ok(ObjectiveStudy {
        noise,
        scenes: scenes.len(),
        arms,
        runs,
    })
}

impl ObjectiveStudy {
    /// The table as text, one line per arm.
    pub fn table(&self) -> String {
        let mut out = format!(
            "objective benchmark, {} scenes, {}: gap = (true D^c at the recommendation - optimum) / optimum\n",
            self.scenes,
            if self.noise {
                "single-frame noisy observations"
            } else {
                "noise-free observations"
            }
        );
        out += &format!(
            "{:<16} {:>11} {:>9} {:>13} {:>13} {:>10} {:>12}\n",
            "method",
            "median gap",
            "p90 gap",
            "median time",
            "median obs",
            "converged",
            "stop holds"
        );
        for a in &self.arms {
            out += &format!(
                "{:<16} {:>10.1}% {:>8.1}% {:>11.1} s {:>13.0} {:>10} {:>12}\n",
                a.arm,
                100.0 * a.median_gap,
                100.0 * a.p90_gap,
                a.median_search_time_s,
                a.median_observations,
                a.converged,
                a.stop_calibration
                    .map_or("-".to_owned(), |c| format!("{:.0} %", 100.0 * c)),
            );
        }
        out
    }
}

/// `f` over `items` on `threads` scoped threads (thread t takes items t, t + threads, …),
/// results in item order.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: &(dyn Fn(&T) -> R + Sync),
) -> Vec<R> {
    let threads = threads.clamp(1, items.len().max(1));
    let mut slots: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                scope.spawn(move || {
                    (t..items.len())
                        .step_by(threads)
                        .map(|i| (i, f(&items[i])))
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for handle in handles {
            // A panic in `f` is a bug; re-raise it on the caller's thread.
            let rows = handle
                .join()
                .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
            for (i, row) in rows {
                slots[i] = Some(row);
            }
        }
    });
    slots.into_iter().flatten().collect()
}

/// The scenes and truth grids of seeds `seed0..seed0 + n`.
pub fn random_scenes(
    seed0: u64,
    n: usize,
    threads: usize,
) -> Result<Vec<(Scene, TruthGrid)>, StudyError> {
    let seeds: Vec<u64> = (seed0..seed0 + n as u64).collect();
    parallel_map(&seeds, threads, &|&seed| -> Result<
        (Scene, TruthGrid),
        StudyError,
    > {
        let scene = random_scene(seed)?;
        let intrinsics = Intrinsics::BEBOP2;
        let scorer = scene_scorer(&scene, &intrinsics);
        let truth = TruthGrid::compute(&scene, &scorer, &intrinsics, crate::truth::TRUTH_DIMS)?;
        Ok((scene, truth))
    })
    .into_iter()
    .collect()
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_scenes_are_seeded_valid_and_varied() {
        let a = random_scene(7).unwrap();
        let b = random_scene(7).unwrap();
        assert_eq!(a.people, b.people);
        let counts: std::collections::BTreeSet<usize> = (0..40)
            .map(|s| random_scene(s).unwrap().people.len())
            .collect();
        assert_eq!(counts.into_iter().collect::<Vec<_>>(), vec![2, 3, 4, 5, 6]);
        for s in 0..40 {
            let scene = random_scene(s).unwrap();
            for p in &scene.people {
                assert!(p.position_m[1] > scene.search_box.max_m[1] + 1.0, "{p:?}");
            }
        }
    }
}
