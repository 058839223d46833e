//! The model-based `skyframe` search: D^c is not a black box. The detections of every
//! observation, with the camera's pose, locate the subjects ([`crate::subject_map`]); from
//! that map the composition at any candidate viewpoint is *predicted* — the subjects
//! projected through the camera at the heading the drone would take there, the detector's
//! occlusion and visibility rule applied, scored by the same composition code — and a GP on
//! the residual between observed and predicted ln D^c learns what the model misses.
//!
//! Contract (reasons in `docs/viewpoint.md`):
//! - prediction: m(x) = ln(D^c_pred(x) + offset) at the subject map's mean, at the heading
//!   of the rule that fits the observed headings best ([`HeadingRule`]: the group's box
//!   centre at a learned column, as the yaw servo frames; or facing the subjects' floor
//!   centroid, turned by a learned angle); `samples` draws of the map (floor positions and
//!   heights from their covariances, drawn once per step from the search's RNG) give its
//!   uncertainty;
//! - belief: a mixture of GPs, one per hypothesis of the map (its mean and each draw), with
//!   prior mean that map's prediction and the shared covariance k = σ_r²·RBF(ℓ,
//!   box-normalised) + σ_c² (a constant offset between model and observations), weighted
//!   by marginal likelihood (`posterior`); σ_r² and the single-frame noise are chosen by
//!   the mixture's marginal likelihood (with a weak prior) on a small grid once 3
//!   observations exist;
//! - an observation's value is ln(median D^c + offset) of its frames with the most common
//!   box count (the detector's usual output there); with fewer than 3 frames and a count
//!   other than the predicted one (a missed person, a false positive) it gets
//!   `mismatch_noise_variance` more noise;
//! - candidates: the `grid` nodes screened by the lower confidence bound of the belief at
//!   the mean map's prediction, the best refined by pattern search on the mean, plus the observed
//!   points (clamped into the box); on them the full belief;
//! - recommendation: argmin μ + κσ over the candidates — the model's confident best, never a
//!   lucky frame; next target: the largest expected improvement below μ(recommendation) per
//!   second of flight and hover;
//! - stop: the largest probability, over the candidates, that D^c there is more than
//!   `stop_margin` below the recommendation's, computed on the pair's joint belief,
//!   is below `stop_probability`.

use std::collections::HashMap;
use std::sync::{Mutex, PoisonError};

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use skyframe_composition::{ImageSize, PixelBox, Reference, ScoreConfig, score_frame};
use skyframe_pso::SearchBox;

mod posterior;

use posterior::{GpPoint, Posterior};

use crate::acquisition::normal_cdf;
use crate::camera::{CameraPose, Intrinsics};
use crate::config::{ModelTuning, SkyframeTuning};
use crate::design::distance_m;
use crate::error::ViewpointError;
use crate::map::{CompositionMap, MAP_DIMS, MapQuantity};
use crate::people::{StandingPerson, person_box, visible_boxes};
use crate::robust::reduce_median;
use crate::search::FrameView;
use crate::skyframe::StepDiagnostics;
use crate::subject_map::{SubjectEstimate, SubjectMap};

/// What the model needs to score a predicted frame the way the caller scores real ones.
#[derive(Debug, Clone, PartialEq)]
pub struct CompositionContext {
    /// The reference composition the caller scores against.
    pub reference: Reference,
    /// The camera the boxes are measured in.
    pub intrinsics: Intrinsics,
    /// The caller's scoring settings; `expected_subjects = None`: as many as the map holds.
    pub score: ScoreConfig,
}

/// Heading iterations of the framing rule (each shrinks the error many times over).
const HEADING_ITERATIONS: usize = 3;
/// The grids the marginal likelihood chooses the residual and frame-noise variances on.
const RESIDUAL_VARIANCES: [f64; 7] = [1e-4, 3e-4, 0.001, 0.003, 0.01, 0.03, 0.1];
const FRAME_NOISE_VARIANCES: [f64; 6] = [1e-4, 1e-3, 0.01, 0.03, 0.1, 0.3];
/// Observations this close to a point measure the same viewpoint, m.
const REMEASURE_RADIUS_M: f64 = 0.05;
/// Observations needed before those variances are chosen by the data.
const MIN_POINTS_TO_FIT: usize = 3;

/// What the observations say beyond the GP's fit.
struct Evidence {
    /// Where an observation was worse than predicted by more than the residual cap.
    cliffs: Vec<[f64; 3]>,
    /// Per observation: its box count differed from the predicted one (one or two frames),
    /// so it carries the mismatch noise.
    mismatched: Vec<bool>,
}

/// How the drone turns at a viewpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
enum HeadingRule {
    /// The group's mean box centre at this column, px (the yaw servo's framing).
    Framing { u_px: f64 },
    /// Facing the subjects' floor centroid, turned by this angle, rad (+ to the left).
    Centroid { offset_rad: f64 },
}

/// One observation as the model keeps it.
#[derive(Debug, Clone, PartialEq)]
struct ModelRecord {
    position_m: [f64; 3],
    dc_frames: Vec<f64>,
    /// Box count of each frame, when the caller paired every frame with its boxes.
    counts: Option<Vec<usize>>,
    /// The median heading of its frames and the median column of their group's box
    /// centre, when a frame saw someone.
    heading: Option<(f64, f64)>,
}

/// One candidate's belief, ln units.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Belief {
    position_m: [f64; 3],
    mean: f64,
    std: f64,
}

/// The state of the model-based search between observations.
#[derive(Debug, Clone)]
pub(crate) struct ModelEngine {
    context: CompositionContext,
    tuning: ModelTuning,
    costs: SkyframeTuning,
    search_box: SearchBox,
    map: SubjectMap,
    records: Vec<ModelRecord>,
    tilt_rad: f64,
    /// The latest step's posterior, map mean and heading rule (for `map`).
    fit: Option<(Posterior, Vec<StandingPerson>, HeadingRule)>,
    /// The latest step's recommendation.
    recommendation: Option<Belief>,
    model_steps: usize,
    quiet: bool,
    diagnostics: Option<StepDiagnostics>,
}

fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    values.get(values.len() / 2).copied()
}

/// Items per thread below which a thread costs more than it saves: single predictions, and
/// pattern searches (dozens of predictions each).
const PREDICTIONS_PER_THREAD: usize = 16;
const SEARCHES_PER_THREAD: usize = 1;

/// `f` over `items` on up to `threads` scoped threads, at least `per_thread` items each, in
/// order: the same result as a sequential map whatever the thread count (each call is pure).
fn par_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    per_thread: usize,
    f: &(dyn Fn(&T) -> R + Sync),
) -> Vec<R> {
    let threads = threads.min(items.len() / per_thread.max(1)).max(1);
    if threads == 1 {
        return items.iter().map(f).collect();
    }
    let chunk = items.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = items
            .chunks(chunk)
            .map(|part| scope.spawn(move || part.iter().map(f).collect::<Vec<R>>()))
            .collect();
        let mut out = Vec::with_capacity(items.len());
        for handle in handles {
            match handle.join() {
                Ok(part) => out.extend(part),
                // A panicking prediction is a bug; surface it where it happened.
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        out
    })
}

fn wrap(angle: f64) -> f64 {
    (angle + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// One step's predictions, each computed once and looked up by the exact bits of its
/// position. A prediction is a pure function of the step's maps, heading rule and the
/// position, so a value looked up here is bit for bit the one a fresh prediction would
/// give; the step's phases (the records' fit, the screening, the pattern searches, the hold
/// rule, the candidates' belief) probe many of the same viewpoints, and a five-person
/// prediction clusters by variational Bayes (tens of microseconds each).
struct Predictions<'a> {
    engine: &'a ModelEngine,
    /// The map's mean.
    people: &'a [StandingPerson],
    /// The map's draws.
    maps: &'a [Vec<StandingPerson>],
    rule: HeadingRule,
    /// The mean map's ln-prediction and box count.
    means: Mutex<HashMap<[u64; 3], (f64, usize)>>,
    /// Each draw's deviation from the mean map's prediction.
    deviations: Mutex<HashMap<[u64; 3], Vec<f64>>>,
}

impl<'a> Predictions<'a> {
    fn new(
        engine: &'a ModelEngine,
        people: &'a [StandingPerson],
        maps: &'a [Vec<StandingPerson>],
        rule: HeadingRule,
    ) -> Self {
        Self {
            engine,
            people,
            maps,
            rule,
            means: Mutex::new(HashMap::new()),
            deviations: Mutex::new(HashMap::new()),
        }
    }

    /// The mean map's prediction at `p` and its box count.
    fn mean(&self, p: [f64; 3]) -> (f64, usize) {
        let key = p.map(f64::to_bits);
        // A poisoned lock only means another prediction panicked, which resumes that panic
        // in `par_map`; the cached values themselves are complete.
        if let Some(v) = self
            .means
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&key)
        {
            return *v;
        }
        let v = self.engine.predict(self.people, p, self.rule);
        self.means
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(key, v);
        v
    }

    /// A GP point at `p` on the mean map only (every hypothesis predicts its mean).
    fn mean_point(&self, p: [f64; 3]) -> GpPoint {
        GpPoint {
            unit: self.engine.unit(p),
            mean: self.mean(p).0,
            deviations: Vec::new(),
        }
    }

    /// A GP point at `p` with every draw's deviation, and the mean map's box count.
    fn point(&self, p: [f64; 3]) -> (GpPoint, usize) {
        let (mean, count) = self.mean(p);
        let key = p.map(f64::to_bits);
        let cached = self
            .deviations
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .get(&key)
            .cloned();
        let deviations = cached.unwrap_or_else(|| {
            let deviations: Vec<f64> = self
                .maps
                .iter()
                .map(|m| self.engine.predict(m, p, self.rule).0 - mean)
                .collect();
            self.deviations
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .insert(key, deviations.clone());
            deviations
        });
        (
            GpPoint {
                unit: self.engine.unit(p),
                mean,
                deviations,
            },
            count,
        )
    }
}

impl ModelEngine {
    pub(crate) fn new(
        context: CompositionContext,
        tuning: &ModelTuning,
        costs: &SkyframeTuning,
        search_box: &SearchBox,
    ) -> Self {
        Self {
            map: SubjectMap::new(context.intrinsics, tuning.map, tuning.detector),
            context,
            tuning: tuning.clone(),
            costs: costs.clone(),
            search_box: *search_box,
            records: Vec::new(),
            tilt_rad: 0.0,
            fit: None,
            recommendation: None,
            model_steps: 0,
            quiet: false,
            diagnostics: None,
        }
    }

    /// Folds an observation's frames into the subject map and keeps its D^c.
    pub(crate) fn add(&mut self, position_m: [f64; 3], dc_frames: &[f64], views: &[FrameView]) {
        let mut yaws = Vec::new();
        let mut columns = Vec::new();
        for view in views {
            let camera = CameraPose {
                position_world_m: position_m,
                yaw_rad: view.yaw_rad,
                tilt_rad: view.tilt_rad,
            };
            self.map.update(&camera, &view.boxes_px);
            if !view.boxes_px.is_empty() {
                let n = view.boxes_px.len() as f64;
                columns.push(
                    view.boxes_px
                        .iter()
                        .map(|b| 0.5 * (b[0] + b[2]))
                        .sum::<f64>()
                        / n,
                );
                yaws.push(view.yaw_rad);
            }
            self.tilt_rad = view.tilt_rad;
        }
        let counts = (views.len() == dc_frames.len() && !views.is_empty())
            .then(|| views.iter().map(|v| v.boxes_px.len()).collect());
        let heading = median(&mut yaws).zip(median(&mut columns));
        self.records.push(ModelRecord {
            position_m,
            dc_frames: dc_frames.to_vec(),
            counts,
            heading,
        });
    }

    /// The subjects the map holds.
    pub(crate) fn subjects(&self) -> Vec<SubjectEstimate> {
        self.map.subjects()
    }

    /// The camera image's width and height, px.
    pub(crate) fn image_px(&self) -> (f64, f64) {
        (
            f64::from(self.context.intrinsics.width_px),
            f64::from(self.context.intrinsics.height_px),
        )
    }

    /// Whether the map holds everyone the photo should show (at least one subject): a
    /// model missing a subject would predict a lost one everywhere, so until then the
    /// black-box search looks on.
    pub(crate) fn active(&self) -> bool {
        let held = self.map.subjects().len();
        held >= self.context.score.expected_subjects.unwrap_or(1).max(1)
    }

    fn centroid_bearing_rad(people: &[StandingPerson], p: [f64; 3]) -> f64 {
        let n = people.len().max(1) as f64;
        let c = people.iter().fold([0.0, 0.0], |acc, s| {
            [acc[0] + s.floor_m[0] / n, acc[1] + s.floor_m[1] / n]
        });
        (c[1] - p[1]).atan2(c[0] - p[0])
    }

    /// The heading rule that fits the observed headings best (the framing rule while
    /// they cannot tell the two apart).
    fn heading_rule(&self, people: &[StandingPerson]) -> HeadingRule {
        let seen: Vec<([f64; 3], f64, f64)> = self
            .records
            .iter()
            .filter_map(|r| r.heading.map(|(yaw, u)| (r.position_m, yaw, u)))
            .collect();
        let mut columns: Vec<f64> = seen.iter().map(|s| s.2).collect();
        let framing = HeadingRule::Framing {
            u_px: median(&mut columns).unwrap_or(self.context.intrinsics.cx_px),
        };
        if seen.len() < 2 {
            return framing;
        }
        let (sin, cos) = seen.iter().fold((0.0, 0.0), |(s, c), (p, yaw, _)| {
            let d = wrap(yaw - Self::centroid_bearing_rad(people, *p));
            (s + d.sin(), c + d.cos())
        });
        let centroid = HeadingRule::Centroid {
            offset_rad: sin.atan2(cos),
        };
        let error = |rule: HeadingRule| -> f64 {
            seen.iter()
                .map(|(p, yaw, _)| wrap(self.heading_rad(people, *p, rule) - yaw).powi(2))
                .sum()
        };
        if error(centroid) < error(framing) {
            centroid
        } else {
            framing
        }
    }

    /// The heading the drone takes at `p` under `rule`.
    fn heading_rad(&self, people: &[StandingPerson], p: [f64; 3], rule: HeadingRule) -> f64 {
        let bearing = Self::centroid_bearing_rad(people, p);
        let target_u_px = match rule {
            HeadingRule::Centroid { offset_rad } => return bearing + offset_rad,
            HeadingRule::Framing { u_px } => u_px,
        };
        let k = &self.context.intrinsics;
        let mut yaw = bearing;
        let target_angle = ((target_u_px - k.cx_px) / k.fx_px).atan();
        for _ in 0..HEADING_ITERATIONS {
            let pose = CameraPose {
                position_world_m: p,
                yaw_rad: yaw,
                tilt_rad: self.tilt_rad,
            };
            let (mut sum, mut count) = (0.0, 0.0);
            for person in people {
                if let Some(b) = person_box(person, &pose, k) {
                    sum += 0.5 * (b[0] + b[2]);
                    count += 1.0;
                }
            }
            if count == 0.0 {
                break;
            }
            let angle = ((sum / count - k.cx_px) / k.fx_px).atan();
            // + yaw turns the view left, which moves the subjects right in the image.
            yaw -= target_angle - angle;
        }
        yaw
    }

    /// ln(D^c + offset) and the box count predicted at `p` for `people`.
    fn predict(&self, people: &[StandingPerson], p: [f64; 3], rule: HeadingRule) -> (f64, usize) {
        let k = &self.context.intrinsics;
        let pose = CameraPose {
            position_world_m: p,
            yaw_rad: self.heading_rad(people, p, rule),
            tilt_rad: self.tilt_rad,
        };
        let boxes: Vec<PixelBox> = visible_boxes(people, &pose, k, &self.tuning.detector)
            .into_iter()
            .map(PixelBox::from)
            .collect();
        let expected = self.context.score.expected_subjects.unwrap_or(people.len());
        let config = ScoreConfig {
            expected_subjects: Some(expected),
            ..self.context.score.clone()
        };
        let image = ImageSize {
            width_px: f64::from(k.width_px),
            height_px: f64::from(k.height_px),
        };
        // A frame the composition cannot score shows nobody usable: every subject is lost.
        let lost = config.lost_subject_penalty * expected.max(1) as f64;
        let dc = score_frame(&boxes, image, &self.context.reference, &config)
            .map(|s| s.dc)
            .unwrap_or(lost);
        // The variational KL approximation can dip a little below 0; D^c itself cannot.
        ((dc.max(0.0) + self.costs.log_offset).ln(), boxes.len())
    }

    fn unit(&self, p: [f64; 3]) -> [f64; 3] {
        let e = self.search_box.extent_m();
        std::array::from_fn(|d| (p[d] - self.search_box.min_m[d]) / e[d])
    }

    /// Each observation's value and noise (without the frame noise of single frames, which
    /// is chosen with the residual variance): (y, noise of multi-frame medians, mismatch).
    fn observation_values(&self, predicted_counts: &[usize]) -> Vec<(f64, Option<f64>, f64)> {
        let t = &self.tuning;
        let offset = self.costs.log_offset;
        self.records
            .iter()
            .zip(predicted_counts)
            .map(|(r, &predicted)| {
                // The frames of the most common box count: the detector's usual output there.
                let (frames, count) = match &r.counts {
                    Some(counts) => {
                        let mut modal = (0usize, 0usize);
                        for &c in counts {
                            let n = counts.iter().filter(|&&x| x == c).count();
                            if n > modal.1 || (n == modal.1 && c == predicted) {
                                modal = (c, n);
                            }
                        }
                        let frames: Vec<f64> = r
                            .dc_frames
                            .iter()
                            .zip(counts)
                            .filter(|(_, c)| **c == modal.0)
                            .map(|(d, _)| *d)
                            .collect();
                        (frames, Some(modal.0))
                    }
                    None => (r.dc_frames.clone(), None),
                };
                let reduced = reduce_median(&frames);
                let level = reduced.median.max(0.0) + offset;
                let noise = reduced
                    .median_variance
                    .map(|v| (v / (level * level)).max(t.min_noise_variance));
                let mismatch = if count.is_some_and(|c| c != predicted) && frames.len() < 3 {
                    t.mismatch_noise_variance
                } else {
                    0.0
                };
                (level.ln(), noise, mismatch)
            })
            .collect()
    }

    /// The joint GP on the observations, its variances chosen by marginal likelihood, and
    /// what the observations say beyond it.
    fn posterior(
        &self,
        predictions: &Predictions,
    ) -> Result<(Posterior, Evidence), ViewpointError> {
        let t = &self.tuning;
        let (points, counts): (Vec<GpPoint>, Vec<usize>) =
            par_map(&self.records, t.threads, PREDICTIONS_PER_THREAD, &|r| {
                predictions.point(r.position_m)
            })
            .into_iter()
            .unzip();
        let values = self.observation_values(&counts);
        // A residual beyond the cap is a cliff the model misplaced by centimetres (a subject
        // leaving the frame) or a detector failure: it says "worse here", not how much.
        let cap = t.residual_cap;
        let cliffs: Vec<[f64; 3]> = self
            .records
            .iter()
            .zip(&values)
            .zip(&points)
            // One frame with another box count than predicted cannot tell a missed person
            // from a cliff; it is weighted down (the mismatch noise) but marks no cliff.
            .filter(|((_, v), p)| v.0 - p.mean > cap && v.2 == 0.0)
            .map(|((r, _), _)| r.position_m)
            .collect();
        let ys: Vec<f64> = values
            .iter()
            .zip(&points)
            .map(|(v, p)| p.mean + (v.0 - p.mean).clamp(-cap, cap))
            .collect();
        let noise_with = |frame_noise: f64| -> Vec<f64> {
            values
                .iter()
                .map(|(_, noise, mismatch)| {
                    noise.unwrap_or(frame_noise).max(t.min_noise_variance) + mismatch
                })
                .collect()
        };
        let mut choices = vec![(t.residual_signal_variance, t.frame_noise_variance)];
        if self.records.len() >= MIN_POINTS_TO_FIT {
            choices = RESIDUAL_VARIANCES
                .iter()
                .flat_map(|&r| FRAME_NOISE_VARIANCES.iter().map(move |&n| (r, n)))
                .collect();
        }
        let mut best: Option<(Posterior, f64)> = None;
        for (residual_variance, frame_noise) in choices {
            let Some((posterior, lml)) = Posterior::new(
                points.clone(),
                &ys,
                &noise_with(frame_noise),
                residual_variance,
                t.residual_length_scale,
            ) else {
                continue;
            };
            // A weak log-normal prior keeps a handful of points from choosing extremes.
            let prior = -0.5
                * ((residual_variance / t.residual_signal_variance).ln() / 1.5).powi(2)
                - 0.5 * ((frame_noise / t.frame_noise_variance).ln() / 2.0).powi(2);
            if best.as_ref().is_none_or(|(_, score)| lml + prior > *score) {
                best = Some((posterior, lml + prior));
            }
        }
        let mismatched = values.iter().map(|v| v.2 > 0.0).collect();
        best.map(|(p, _)| (p, Evidence { cliffs, mismatched }))
            .ok_or(ViewpointError::NoCandidates)
    }

    /// `samples` draws of the map.
    fn sample_maps(
        &self,
        subjects: &[SubjectEstimate],
        rng: &mut ChaCha8Rng,
    ) -> Vec<Vec<StandingPerson>> {
        (0..self.tuning.samples)
            .map(|_| {
                subjects
                    .iter()
                    .map(|s| {
                        let [a, b, c] = s.floor_covariance_m2;
                        // 2×2 Cholesky of a positive-definite covariance (diagonal floored).
                        let l11 = a.max(1e-12).sqrt();
                        let l21 = b / l11;
                        let l22 = (c - l21 * l21).max(1e-12).sqrt();
                        let z1: f64 = rng.sample(StandardNormal);
                        let z2: f64 = rng.sample(StandardNormal);
                        let zh: f64 = rng.sample(StandardNormal);
                        StandingPerson {
                            floor_m: [
                                s.person.floor_m[0] + l11 * z1,
                                s.person.floor_m[1] + l21 * z1 + l22 * z2,
                            ],
                            radius_m: s.person.radius_m,
                            height_m: (s.person.height_m + s.height_sigma_m * zh).clamp(0.3, 2.5),
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// The step's candidates: the grid screened on the belief at the mean map's prediction,
    /// the best by mean and by lower bound refined by pattern search, the best by bound, the
    /// previous recommendation and the observed points, without duplicates.
    fn candidates(&self, predictions: &Predictions, posterior: &Posterior) -> Vec<[f64; 3]> {
        let t = &self.tuning;
        // Screening: the grid nodes on the belief at the mean map's prediction.
        let grid = self.search_box.grid(t.grid);
        let screened: Vec<(usize, f64, f64)> =
            par_map(&grid, t.threads, PREDICTIONS_PER_THREAD, &|p| {
                posterior.marginal(&predictions.mean_point(*p))
            })
            .into_iter()
            .enumerate()
            .map(|(i, (mean, std))| (i, mean, mean - std))
            .collect();
        let mut by_mean = screened.clone();
        by_mean.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let mut by_bound = screened;
        by_bound.sort_by(|a, b| a.2.total_cmp(&b.2).then(a.0.cmp(&b.0)));
        let extent = self.search_box.extent_m();
        let spacing: [f64; 3] = std::array::from_fn(|d| extent[d] / (t.grid[d].max(2) - 1) as f64);
        let mean_at = |p: [f64; 3]| posterior.marginal(&predictions.mean_point(p)).0;
        let starts: Vec<[f64; 3]> = by_mean
            .iter()
            .take(t.refine_starts)
            .chain(by_bound.iter().take(t.refine_starts))
            .map(|&(i, _, _)| grid[i])
            .collect();
        let mut candidates: Vec<[f64; 3]> =
            par_map(&starts, t.threads, SEARCHES_PER_THREAD, &|s| {
                self.refine(*s, spacing, &|p, _| mean_at(p))
            });
        // The recommendation must hold ± `hold_margin_m` (its rule, in `plan`): the best mean
        // is often on a cliff's edge, and the best viewpoint that holds lies a few
        // centimetres inside it. Refined from the best mean's optimum; a probe stops at the
        // first neighbour no better than the best so far.
        let hold_at = |p: [f64; 3], bound: f64| {
            let mut worst = mean_at(p);
            for q in self.hold_neighbours(p) {
                if worst >= bound {
                    break;
                }
                worst = worst.max(mean_at(q));
            }
            worst
        };
        if let Some(&start) = candidates.first() {
            let held = self.refine(start, spacing, &hold_at);
            candidates.push(held);
        }
        candidates.extend(by_bound.iter().take(t.top_candidates).map(|c| grid[c.0]));
        if let Some(r) = &self.recommendation {
            candidates.push(r.position_m);
        }
        candidates.extend(
            self.records
                .iter()
                .map(|r| self.search_box.clamp(r.position_m)),
        );
        let mut unique: Vec<[f64; 3]> = Vec::with_capacity(candidates.len());
        for c in candidates {
            if unique.iter().all(|u| distance_m(*u, c) > 1e-6) {
                unique.push(c);
            }
        }
        unique
    }

    /// One step: refits, recommends, updates the stop statistic and returns the next target.
    pub(crate) fn plan(
        &mut self,
        current_m: [f64; 3],
        rng: &mut ChaCha8Rng,
    ) -> Result<[f64; 3], ViewpointError> {
        let subjects = self.map.subjects();
        let people: Vec<StandingPerson> = subjects.iter().map(|s| s.person).collect();
        let maps = self.sample_maps(&subjects, rng);
        let rule = self.heading_rule(&people);
        let predictions = Predictions::new(self, &people, &maps, rule);
        let (posterior, evidence) = self.posterior(&predictions)?;
        let cliffs = &evidence.cliffs;
        let t = &self.tuning;

        let unique = self.candidates(&predictions, &posterior);
        let mean_at = |p: [f64; 3]| posterior.marginal(&predictions.mean_point(p)).0;

        // The joint posterior on the candidates.
        let points: Vec<GpPoint> = par_map(&unique, t.threads, PREDICTIONS_PER_THREAD, &|p| {
            predictions.point(*p).0
        });
        let joint = posterior.joint(&points);
        let beliefs: Vec<Belief> = unique
            .iter()
            .enumerate()
            .map(|(i, p)| Belief {
                position_m: *p,
                mean: joint.mean(i),
                std: joint.std(i),
            })
            .collect();
        // The recommendation: the best μ + κσ that stays good `hold_margin_m` around it (the
        // drone holds a hover to about that), so it never sits on a cliff's edge.
        let kappa = self.costs.recommend_kappa;
        let mut ranked: Vec<(usize, f64)> = beliefs
            .iter()
            .enumerate()
            .map(|(i, b)| (i, b.mean + kappa * b.std))
            .collect();
        ranked.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let robust = |(i, score): (usize, f64)| -> (usize, f64) {
            let p = beliefs[i].position_m;
            let worst = self
                .hold_neighbours(p)
                .into_iter()
                .map(mean_at)
                .fold(score, f64::max);
            (i, worst)
        };
        // Nor next to a viewpoint seen far worse than the model predicted (a misplaced cliff).
        let clear = |i: usize| {
            cliffs
                .iter()
                .all(|c| distance_m(*c, beliefs[i].position_m) > 2.0 * t.hold_margin_m)
        };
        let clear_count = ranked.iter().filter(|r| clear(r.0)).count();
        let (rec_index, _) = ranked
            .iter()
            .filter(|r| clear_count == 0 || clear(r.0))
            .take(t.refine_starts.max(1) * 2)
            .map(|&r| robust(r))
            .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
            .ok_or(ViewpointError::NoCandidates)?;
        let rec = beliefs[rec_index];

        // The stop statistic on the joint posterior of each candidate and the recommendation.
        let goal = (1.0 - self.costs.stop_margin).ln();
        let max_p = beliefs
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != rec_index)
            .map(|(i, _)| joint.probability_below(i, rec_index, goal))
            .fold(0.0, f64::max);
        self.model_steps += 1;
        // The photo is taken where the search has looked: an unmeasured recommendation is a
        // prediction, however confident, not an answer.
        let seen = self
            .records
            .iter()
            .any(|r| distance_m(r.position_m, rec.position_m) <= 2.0 * t.hold_margin_m);
        self.quiet = seen && max_p < self.costs.stop_probability;
        self.diagnostics = Some(StepDiagnostics {
            max_probability_of_improvement: max_p,
            log_units: true,
            quiet_steps: usize::from(self.quiet),
            incumbent_dc: rec.mean.exp() - self.costs.log_offset,
        });

        // The next target: expected improvement below the recommendation per second.
        let c = &self.costs;
        let cost_s =
            |p: [f64; 3]| c.observation_overhead_s + distance_m(p, current_m) / c.travel_speed_m_s;
        let target = beliefs
            .iter()
            .enumerate()
            .map(|(i, b)| {
                (
                    b.position_m,
                    joint.expected_improvement(i, rec.mean) / cost_s(b.position_m),
                )
            })
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(rec.position_m, |(p, _)| p);
        // A search that would only measure its recommendation a third time has nothing left
        // to learn elsewhere: it is done. A frame with another box count than predicted is
        // weighted down to almost nothing (the mismatch noise), so it is no measurement here:
        // counting it stopped searches on one lucky frame beside a mismatched one.
        let near = |p: [f64; 3]| {
            self.records
                .iter()
                .zip(&evidence.mismatched)
                .filter(|(r, mismatched)| {
                    !**mismatched && distance_m(r.position_m, p) <= REMEASURE_RADIUS_M
                })
                .count()
        };
        if self.model_steps >= 2
            && distance_m(target, rec.position_m) <= REMEASURE_RADIUS_M
            && near(rec.position_m) >= 2
        {
            self.quiet = true;
        }
        self.recommendation = Some(rec);
        self.fit = Some((posterior, people, rule));
        Ok(self.search_box.clamp(target))
    }

    /// The six points ± `hold_margin_m` along each axis from `p`, clamped into the box: where
    /// a drone holding a hover at `p` may be.
    fn hold_neighbours(&self, p: [f64; 3]) -> [[f64; 3]; 6] {
        std::array::from_fn(|k| {
            let mut q = p;
            q[k / 2] += if k % 2 == 0 { -1.0 } else { 1.0 } * self.tuning.hold_margin_m;
            self.search_box.clamp(q)
        })
    }

    /// Pattern search on `value` from `start`: steps of half, a quarter and an eighth of the
    /// grid spacing along each axis, moving while it improves. `value(p, bound)` may stop
    /// early and return anything ≥ `bound` once it knows the value there is no lower.
    fn refine(
        &self,
        start: [f64; 3],
        spacing: [f64; 3],
        value: &dyn Fn([f64; 3], f64) -> f64,
    ) -> [f64; 3] {
        let mut best = (start, value(start, f64::INFINITY));
        for scale in [0.5, 0.25, 0.125] {
            for _ in 0..8 {
                let mut improved = false;
                for d in 0..3 {
                    for sign in [-1.0, 1.0] {
                        let mut p = best.0;
                        p[d] += sign * scale * spacing[d];
                        let p = self.search_box.clamp(p);
                        let v = value(p, best.1);
                        if v < best.1 {
                            best = (p, v);
                            improved = true;
                        }
                    }
                }
                if !improved {
                    break;
                }
            }
        }
        best.0
    }

    pub(crate) fn converged(&self) -> bool {
        self.model_steps >= self.tuning.min_model_steps && self.quiet
    }

    pub(crate) fn diagnostics(&self) -> Option<StepDiagnostics> {
        self.diagnostics
    }

    /// The latest recommendation and its predicted D^c.
    pub(crate) fn recommend(&self) -> Option<([f64; 3], f64)> {
        self.recommendation
            .map(|r| (r.position_m, r.mean.exp() - self.costs.log_offset))
    }

    /// The predicted D^c on the 10×10×10 grid (the belief at the mean map's prediction, and
    /// its standard deviation by the delta method) and the probability of beating the
    /// recommendation there.
    pub(crate) fn map(&self) -> Option<CompositionMap> {
        let (posterior, people, rule) = self.fit.as_ref()?;
        let rec = self.recommendation?;
        let offset = self.costs.log_offset;
        let predictions = Predictions::new(self, people, &[], *rule);
        let beliefs: Vec<(f64, f64)> = self
            .search_box
            .grid(MAP_DIMS)
            .iter()
            .map(|p| posterior.marginal(&predictions.mean_point(*p)))
            .collect();
        Some(CompositionMap {
            search_box: self.search_box,
            dims: MAP_DIMS,
            quantity: MapQuantity::ProbabilityOfImprovement,
            values: beliefs
                .iter()
                .map(|(m, s)| normal_cdf((rec.mean - m) / s.max(1e-12)))
                .collect(),
            mean_dc: beliefs.iter().map(|(m, _)| m.exp() - offset).collect(),
            std_dc: beliefs.iter().map(|(m, s)| s * m.exp()).collect(),
        })
    }
}

#[cfg(test)]
mod tests;
