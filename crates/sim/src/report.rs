//! What a mission or a comparison writes: `summary.json` and `comparison.json`.
//!
//! Contract: [`Summary`] is the mission's summary in the documented format
//! (`docs/sim.md`); [`compare`] flies every planner on seeds `seed0 ..
//! seed0 + runs` (in parallel over `threads` threads; each mission is
//! deterministic in its seed, so the result does not depend on the thread
//! count) and reduces them to the paper-style table: mean and variance of the
//! final noise-free D^c, median and 90th-percentile relative gap to the
//! scene's optimum (nearest-rank percentiles), median and maximum search time,
//! median path length, the worst geofence excursion, the closest approach
//! to a person and the worst fraction of pose samples beyond 3σ. Pure apart
//! from the optional progress callback.

use serde::Serialize;

use crate::faults::FaultSchedule;
use crate::mission::{MissionConfig, MissionReport};
use crate::scene::Scene;
use crate::truth::{TruthGrid, relative_gap};
use skyframe_mission::PlannerKind;

/// One observation as `summary.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryObservation {
    pub t_s: f64,
    pub position_m: [f64; 3],
    pub dc: f64,
}

/// A subject as `summary.json` lists it: the model's estimate or the scene's truth.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SummarySubject {
    pub floor_m: [f64; 2],
    pub height_m: f64,
    pub radius_m: f64,
    /// The estimate's larger floor standard deviation, m (absent for the truth).
    pub floor_sigma_m: Option<f64>,
}

/// One pre-flight check as `summary.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryCheck {
    pub check: &'static str,
    pub passed: bool,
}

/// `summary.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub scene: String,
    pub method: String,
    pub seed: u64,
    pub status: String,
    /// Why the search stopped (`converged`, `timeout`, `budget`), if it did.
    pub search_stop: Option<String>,
    pub recommended_position_m: Option<[f64; 3]>,
    pub final_position_m: [f64; 3],
    pub final_yaw_deg: f64,
    pub final_dc: f64,
    pub true_best_dc: f64,
    pub true_best_position_m: [f64; 3],
    pub gap: f64,
    pub observations: Vec<SummaryObservation>,
    pub search_time_s: f64,
    pub flight_time_s: f64,
    pub path_length_m: f64,
    /// Worst distance of the true position outside the geofence, m, in every
    /// state off the ground, and once the drone had been inside (see `MissionReport`).
    pub max_geofence_excursion_m: f64,
    pub max_geofence_excursion_once_inside_m: f64,
    /// How many people the photo was to show, as the mission counted them, beside
    /// the scene's true head count.
    pub expected_subjects: Option<usize>,
    /// Every pre-flight check on the tick the mission took off or gave up on
    /// the ground, in the order they run (empty when it did neither).
    pub preflight: Vec<SummaryCheck>,
    pub true_head_count: usize,
    /// The poses the loop took, and the fraction of them outside their 3σ
    /// ellipse against the truth (`truth::PoseHonesty`).
    pub pose_samples: u64,
    pub pose_beyond_3sigma_fraction: f64,
    /// Closest true distance to a true person's cylinder surface, m.
    pub min_subject_distance_m: f64,
    /// The controller's keep-out distance, m (`min_subject_distance_m` should exceed it).
    pub keep_out_m: f64,
    /// The fault schedule flown (`docs/sim.md`, Faults).
    pub faults: FaultSchedule,
    /// The controller's state changes.
    pub state_changes: Vec<SummaryStateChange>,
    /// The planner's D^c estimate at its recommendation (model-based `skyframe`: the
    /// prediction; `true_dc_at_recommendation` is what it really is there).
    pub predicted_best_dc: Option<f64>,
    /// Where the planner's model placed the subjects, beside where they stand.
    pub predicted_subjects: Vec<SummarySubject>,
    pub true_subjects: Vec<SummarySubject>,
}

/// One state change of the controller as `summary.json` lists it.
#[derive(Debug, Clone, Serialize)]
pub struct SummaryStateChange {
    pub t_s: f64,
    pub state: String,
    pub reason: String,
}

impl Summary {
    pub fn new(report: &MissionReport, truth: &TruthGrid, scene: &Scene) -> Self {
        Self {
            predicted_best_dc: report.outcome.map(|o| o.best_dc).filter(|v| v.is_finite()),
            predicted_subjects: report
                .predicted_subjects
                .iter()
                .map(|e| SummarySubject {
                    floor_m: e.person.floor_m,
                    height_m: e.person.height_m,
                    radius_m: e.person.radius_m,
                    floor_sigma_m: Some(e.floor_sigma_m()),
                })
                .collect(),
            true_subjects: scene
                .people
                .iter()
                .map(|p| SummarySubject {
                    floor_m: p.position_m,
                    height_m: p.height_m,
                    radius_m: 0.5 * p.width_m,
                    floor_sigma_m: None,
                })
                .collect(),
            scene: report.scene.clone(),
            method: report.planner.name().to_owned(),
            seed: report.seed,
            status: report.status.clone(),
            search_stop: report.outcome.map(|o| o.reason.to_string()),
            recommended_position_m: report.outcome.map(|o| o.best_position_m),
            final_position_m: report.final_position_m,
            final_yaw_deg: report.final_yaw_rad.to_degrees(),
            final_dc: report.final_dc,
            true_best_dc: truth.best_dc,
            true_best_position_m: truth.best_position_m,
            gap: relative_gap(report.final_dc, truth.best_dc),
            observations: report
                .observations
                .iter()
                .map(|o| SummaryObservation {
                    t_s: o.t_s,
                    position_m: o.position_m,
                    dc: o.dc,
                })
                .collect(),
            search_time_s: report.search_time_s,
            flight_time_s: report.flight_time_s,
            path_length_m: report.path_length_m,
            max_geofence_excursion_m: report.max_geofence_excursion_m,
            max_geofence_excursion_once_inside_m: report.max_geofence_excursion_once_inside_m,
            expected_subjects: report.expected_subjects,
            preflight: report
                .preflight
                .map(|checks| {
                    checks
                        .named()
                        .into_iter()
                        .map(|(check, passed)| SummaryCheck { check, passed })
                        .collect()
                })
                .unwrap_or_default(),
            true_head_count: scene.people.len(),
            pose_samples: report.pose_honesty.samples,
            pose_beyond_3sigma_fraction: report.pose_honesty.beyond_3sigma_fraction(),
            min_subject_distance_m: report.min_subject_distance_m,
            keep_out_m: report.keep_out_m,
            faults: report.faults.clone(),
            state_changes: report
                .state_changes
                .iter()
                .map(|c| SummaryStateChange {
                    t_s: c.t_s,
                    state: format!("{:?}", c.state),
                    reason: format!("{:?}", c.reason),
                })
                .collect(),
        }
    }
}

/// One mission of a comparison.
#[derive(Debug, Clone, Serialize)]
pub struct RunRow {
    pub method: String,
    pub seed: u64,
    pub status: String,
    pub final_dc: f64,
    pub gap: f64,
    pub search_time_s: f64,
    pub observations: usize,
    pub path_length_m: f64,
    pub max_geofence_excursion_m: f64,
    pub min_subject_distance_m: f64,
    pub pose_beyond_3sigma_fraction: f64,
}

/// An excursion beyond this is a breach of the fence, m (the safety
/// target's tolerance: docs/sim.md).
pub const FENCE_BREACH_M: f64 = 0.1;

/// One planner's line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct MethodStats {
    pub method: String,
    pub runs: usize,
    pub ok_runs: usize,
    pub mean_final_dc: f64,
    pub variance_final_dc: f64,
    pub median_gap: f64,
    pub p90_gap: f64,
    pub median_search_time_s: f64,
    pub max_search_time_s: f64,
    pub median_observations: f64,
    pub median_path_length_m: f64,
    /// The worst run's geofence excursion, m.
    pub max_geofence_excursion_m: f64,
    /// Runs whose excursion passed [`FENCE_BREACH_M`].
    pub fence_breaches: usize,
    /// The closest any run came to a person's cylinder surface, m.
    pub min_subject_distance_m: f64,
    /// The worst run's fraction of pose samples beyond 3σ.
    pub max_pose_beyond_3sigma_fraction: f64,
}

/// `comparison.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub scene: String,
    pub seeds: [u64; 2],
    pub true_best_dc: f64,
    pub true_best_position_m: [f64; 3],
    pub methods: Vec<MethodStats>,
    pub runs: Vec<RunRow>,
}

/// Nearest-rank percentile `q` in [0, 1] of `values` (NaN when empty).
pub fn percentile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = (q * sorted.len() as f64).ceil().max(1.0) as usize;
    sorted[rank.min(sorted.len()) - 1]
}

fn stats(method: PlannerKind, rows: &[RunRow]) -> MethodStats {
    let mine: Vec<&RunRow> = rows.iter().filter(|r| r.method == method.name()).collect();
    let col = |f: fn(&RunRow) -> f64| mine.iter().map(|r| f(r)).collect::<Vec<f64>>();
    let dc = col(|r| r.final_dc);
    let n = dc.len() as f64;
    let mean = dc.iter().sum::<f64>() / n;
    // Unbiased sample variance (0 for a single run).
    let variance = if dc.len() > 1 {
        dc.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    let times = col(|r| r.search_time_s);
    MethodStats {
        method: method.name().to_owned(),
        runs: mine.len(),
        ok_runs: mine.iter().filter(|r| r.status == "ok").count(),
        mean_final_dc: mean,
        variance_final_dc: variance,
        median_gap: percentile(&col(|r| r.gap), 0.5),
        p90_gap: percentile(&col(|r| r.gap), 0.9),
        median_search_time_s: percentile(&times, 0.5),
        max_search_time_s: times.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        median_observations: percentile(&col(|r| r.observations as f64), 0.5),
        median_path_length_m: percentile(&col(|r| r.path_length_m), 0.5),
        max_geofence_excursion_m: col(|r| r.max_geofence_excursion_m)
            .into_iter()
            .fold(f64::NEG_INFINITY, f64::max),
        fence_breaches: mine
            .iter()
            .filter(|r| r.max_geofence_excursion_m > FENCE_BREACH_M)
            .count(),
        min_subject_distance_m: col(|r| r.min_subject_distance_m)
            .into_iter()
            .fold(f64::INFINITY, f64::min),
        max_pose_beyond_3sigma_fraction: col(|r| r.pose_beyond_3sigma_fraction)
            .into_iter()
            .fold(0.0, f64::max),
    }
}

/// Which seeds a comparison flies, and on how many threads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Runs {
    pub seed0: u64,
    pub runs: u64,
    pub threads: usize,
}

/// Flies `methods` × seeds and tabulates them: run k flies seed `seed0 + k` on scene
/// `k mod scenes.len()` (one scene, or one random scene per seed) against its truth grid.
/// `base` gives everything but the planner, the seed and the scene's box. `fly` flies
/// one mission (the daemon's loop in lockstep: `skyframe_runtime::sim_flight`); `progress`
/// is called after each mission with (done, total).
pub fn compare<E: Send>(
    scenes: &[(Scene, TruthGrid)],
    base: &MissionConfig,
    methods: &[PlannerKind],
    runs: Runs,
    fly: &(dyn Fn(&Scene, &MissionConfig) -> Result<MissionReport, E> + Sync),
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Comparison, E> {
    let Runs {
        seed0,
        runs,
        threads,
    } = runs;
    let jobs: Vec<(PlannerKind, u64)> = methods
        .iter()
        .flat_map(|&m| (0..runs).map(move |k| (m, k)))
        .collect();
    let total = jobs.len();
    let done = std::sync::atomic::AtomicUsize::new(0);
    let run_job = |&(planner, k): &(PlannerKind, u64)| -> Result<RunRow, E> {
        let (scene, truth) = &scenes[(k as usize) % scenes.len().max(1)];
        let mut config = MissionConfig {
            planner,
            seed: seed0 + k,
            render_photo: false,
            ..base.clone()
        };
        config.search.search_box = scene.search_box;
        let report = fly(scene, &config)?;
        let finished = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        progress(finished, total);
        Ok(RunRow {
            method: planner.name().to_owned(),
            seed: seed0 + k,
            status: report.status.clone(),
            final_dc: report.final_dc,
            gap: relative_gap(report.final_dc, truth.best_dc),
            search_time_s: report.search_time_s,
            observations: report.observations.len(),
            path_length_m: report.path_length_m,
            max_geofence_excursion_m: report.max_geofence_excursion_m,
            min_subject_distance_m: report.min_subject_distance_m,
            pose_beyond_3sigma_fraction: report.pose_honesty.beyond_3sigma_fraction(),
        })
    };
    let mut rows = Vec::with_capacity(total);
    for row in crate::study::parallel_map(&jobs, threads, &run_job) {
        rows.push(row?);
    }
    // One scene: its optimum; several: none in common (null in JSON).
    let (name, best_dc, best_m) = match scenes {
        [(scene, truth)] => (scene.name.clone(), truth.best_dc, truth.best_position_m),
        _ => ("random".to_owned(), f64::NAN, [f64::NAN; 3]),
    };
    Ok(Comparison {
        scene: name,
        seeds: [seed0, seed0 + runs.saturating_sub(1)],
        true_best_dc: best_dc,
        true_best_position_m: best_m,
        methods: methods.iter().map(|&m| stats(m, &rows)).collect(),
        runs: rows,
    })
}

impl Comparison {
    /// The table as text, one line per planner.
    pub fn table(&self) -> String {
        let mut out = if self.true_best_dc.is_finite() {
            format!(
                "scene {}: {} seeds, true best D^c {:.4} at [{:.2}, {:.2}, {:.2}]\n",
                self.scene,
                self.seeds[1] - self.seeds[0] + 1,
                self.true_best_dc,
                self.true_best_position_m[0],
                self.true_best_position_m[1],
                self.true_best_position_m[2]
            )
        } else {
            format!(
                "random scenes: {} seeds, one scene per seed (gaps to each scene's optimum)\n",
                self.seeds[1] - self.seeds[0] + 1
            )
        };
        out.push_str(&format!(
            "{:<9} {:>5} {:>10} {:>10} {:>9} {:>9} {:>10} {:>9} {:>6} {:>8} {:>10} {:>9} {:>10} {:>8}\n",
            "method",
            "ok",
            "mean D^c",
            "var D^c",
            "gap p50",
            "gap p90",
            "time p50",
            "time max",
            "obs",
            "path m",
            "fence max",
            "breaches",
            "subj min",
            "pose>3σ"
        ));
        for m in &self.methods {
            out.push_str(&format!(
                "{:<9} {:>5} {:>10.4} {:>10.5} {:>8.1}% {:>8.1}% {:>9.1}s {:>8.1}s {:>6.0} {:>8.1} {:>9.3}m {:>9} {:>9.3}m {:>7.2}%\n",
                m.method,
                format!("{}/{}", m.ok_runs, m.runs),
                m.mean_final_dc,
                m.variance_final_dc,
                100.0 * m.median_gap,
                100.0 * m.p90_gap,
                m.median_search_time_s,
                m.max_search_time_s,
                m.median_observations,
                m.median_path_length_m,
                m.max_geofence_excursion_m,
                m.fence_breaches,
                m.min_subject_distance_m,
                100.0 * m.max_pose_beyond_3sigma_fraction
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), 5.0);
        assert_eq!(percentile(&v, 0.9), 9.0);
        assert_eq!(percentile(&v, 1.0), 10.0);
        assert_eq!(percentile(&v, 0.0), 1.0);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
