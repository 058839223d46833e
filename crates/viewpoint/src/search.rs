//! The search state machine (Algorithm 1), shared by both methods.
//!
//! Contract:
//! - ask/tell: [`Search::next_target`] says where to observe (idempotent until
//!   [`Search::observe`]); `observe` takes the position actually reached (within the arrival
//!   radius of the target), the D^c of every frame seen while hovering there and the time.
//! - The first targets are the start design (`initial_observations` random points for
//!   `paper`, `skyframe.design_points` space-filling ones for `skyframe`); after that the method's
//!   model chooses. All model work of a step (fit, map or acquisition, next target) happens
//!   inside `observe`, so the RNG is consumed in a fixed order and a seed fixes the whole
//!   sequence of targets, bit for bit.
//! - Stop reasons are checked after each observation in the order converged, timeout,
//!   budget; [`Search::check_time`] lets the timeout fire between observations.
//! - Bad input (NaN, no frames, time running backwards, observing off target, observing after
//!   the end) is a typed error and leaves the search unchanged.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::config::{Method, SearchConfig};
use crate::design::{distance_m, maximin_latin_hypercube};
use crate::error::{ViewpointError, check_finite};
use crate::map::CompositionMap;
use crate::model::{CompositionContext, ModelEngine};
use crate::paper::PaperEngine;
use crate::robust::{mean, reduce_median};
use crate::skyframe::{SkyframeEngine, StepDiagnostics};
use crate::subject_map::SubjectEstimate;

/// What the caller saw while hovering at a target.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    /// The position actually reached, metres, world frame.
    pub position_m: [f64; 3],
    /// The D^c of every frame seen while hovering there (≥ 1 value, all finite).
    pub dc_frames: Vec<f64>,
    /// Seconds since the search began.
    pub t_s: f64,
    /// What the camera saw while hovering: one entry per frame (ideally one per
    /// `dc_frames` value, in the same order, so the model can tell a frame with a missed
    /// person from the viewpoint's usual view). Used by the `skyframe` method of a search
    /// built with a [`CompositionContext`]; ignored otherwise. Empty: black-box.
    #[serde(default)]
    pub views: Vec<FrameView>,
}

/// One frame's camera heading and person boxes; the camera sits at the observation's
/// position.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct FrameView {
    /// Heading of the optical axis, radians, + from world x towards world y.
    pub yaw_rad: f64,
    /// Tilt of the optical axis above the horizontal, radians (+ up).
    pub tilt_rad: f64,
    /// Person boxes [u0, v0, u1, v1], pixels of the context's camera (origin top-left).
    pub boxes_px: Vec<[f64; 4]>,
}

/// At most this many frame views per observation, and boxes per frame.
pub const MAX_VIEWS: usize = 1024;
pub const MAX_BOXES: usize = 64;

/// One accepted observation as the search uses it.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct ObservationRecord {
    /// Where it was made, metres.
    pub position_m: [f64; 3],
    /// The frames reduced to one value: their mean for `paper`, their median for `skyframe`.
    pub dc: f64,
    /// The estimated variance of `dc` from the frames' spread (`skyframe` with ≥ 2 frames).
    pub dc_variance: Option<f64>,
    /// Seconds since the search began.
    pub t_s: f64,
}

/// Why a search ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum StopReason {
    /// The method's own stop rule fired.
    Converged,
    /// `timeout_s` passed.
    Timeout,
    /// `max_observations` were made.
    Budget,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Converged => "converged",
            Self::Timeout => "timeout",
            Self::Budget => "budget",
        })
    }
}

/// The result of a finished search.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct Outcome {
    /// The recommended viewpoint, metres.
    pub best_position_m: [f64; 3],
    /// The model's estimate of D^c there (not one lucky sample); NaN if the search ended
    /// before any observation.
    pub best_dc: f64,
    /// Why the search ended.
    pub reason: StopReason,
    /// Observations made.
    pub observations: usize,
}

/// Where the search is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SearchStatus {
    /// Still asking for observations.
    Searching,
    /// Finished; no more targets.
    Done(Outcome),
}

#[derive(Debug, Clone)]
enum Engine {
    Paper(Box<PaperEngine>),
    /// The black-box search, and the model-based one when the search has a composition
    /// context: the model steers once its subject map holds someone.
    Skyframe(Box<SkyframeEngine>, Option<Box<ModelEngine>>),
}

/// Algorithm 1 as an ask/tell state machine. See the module docs for the contract.
#[derive(Debug, Clone)]
pub struct Search {
    config: SearchConfig,
    rng: ChaCha8Rng,
    engine: Engine,
    design: Vec<[f64; 3]>,
    records: Vec<ObservationRecord>,
    /// The target the next observation must be made at; `None` once done.
    pending_m: Option<[f64; 3]>,
    last_t_s: f64,
    status: SearchStatus,
}

impl Search {
    /// A black-box search with a validated `config`; `seed` fixes every random choice.
    pub fn new(config: SearchConfig, seed: u64) -> Result<Self, ViewpointError> {
        Self::with_context(config, None, seed)
    }

    /// A search that, with `context` and the `skyframe` method, predicts D^c from the
    /// subjects its observations' detections locate (`crate::model`).
    pub fn with_context(
        config: SearchConfig,
        context: Option<CompositionContext>,
        seed: u64,
    ) -> Result<Self, ViewpointError> {
        config.validate()?;
        if let Some(c) = &context {
            c.score
                .validate()
                .map_err(|e| ViewpointError::Context(e.to_string()))?;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let search_box = config.search_box;
        let (engine, design) = match config.method {
            Method::Paper => {
                let design = (0..config.initial_observations)
                    .map(|_| search_box.sample_uniform(&mut rng))
                    .collect();
                (
                    Engine::Paper(Box::new(PaperEngine::new(&config.paper, &search_box)?)),
                    design,
                )
            }
            Method::Skyframe => {
                let design = maximin_latin_hypercube(
                    &search_box,
                    config.skyframe.design_points,
                    config.skyframe.design_margin,
                    config.start_m(),
                    &mut rng,
                );
                let model = context.map(|c| {
                    Box::new(ModelEngine::new(
                        c,
                        &config.model,
                        &config.skyframe,
                        &search_box,
                    ))
                });
                (
                    Engine::Skyframe(
                        Box::new(SkyframeEngine::new(&config.skyframe, &search_box)),
                        model,
                    ),
                    design,
                )
            }
        };
        let pending_m = design.first().copied();
        Ok(Self {
            config,
            rng,
            engine,
            design,
            records: Vec::new(),
            pending_m,
            last_t_s: 0.0,
            status: SearchStatus::Searching,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &SearchConfig {
        &self.config
    }

    /// Where to fly and observe next; `None` once done. Idempotent until [`Self::observe`].
    pub fn next_target(&mut self) -> Option<[f64; 3]> {
        match self.status {
            SearchStatus::Searching => self.pending_m,
            SearchStatus::Done(_) => None,
        }
    }

    /// How many frames the caller should collect while hovering at each target: 1 for
    /// `paper` (the paper observes once), `skyframe.frames_per_observation` for `skyframe`.
    pub fn frames_per_observation(&self) -> usize {
        match self.config.method {
            Method::Paper => 1,
            Method::Skyframe => self.config.skyframe.frames_per_observation,
        }
    }

    /// The observations accepted so far, in order.
    pub fn history(&self) -> &[ObservationRecord] {
        &self.records
    }

    /// The `skyframe` stop statistic after the latest model-guided step (`None` for `paper`
    /// and before the first such step), for logs and tuning.
    pub fn diagnostics(&self) -> Option<StepDiagnostics> {
        match &self.engine {
            Engine::Paper(_) => None,
            Engine::Skyframe(_, Some(m)) if m.active() => m.diagnostics(),
            Engine::Skyframe(e, _) => e.diagnostics(),
        }
    }

    /// The current state.
    pub fn status(&self) -> &SearchStatus {
        &self.status
    }

    /// The current map on the 10×10×10 grid of the box.
    pub fn map(&self) -> CompositionMap {
        match &self.engine {
            Engine::Paper(e) => e.map(&self.config.search_box),
            Engine::Skyframe(e, model) => model
                .as_ref()
                .filter(|m| m.active())
                .and_then(|m| m.map())
                .unwrap_or_else(|| e.map()),
        }
    }

    /// The subjects the model has located (empty for a black-box search).
    pub fn subjects(&self) -> Vec<SubjectEstimate> {
        match &self.engine {
            Engine::Skyframe(_, Some(m)) => m.subjects(),
            _ => Vec::new(),
        }
    }

    /// Lets the timeout fire between observations; `t_s` is seconds since the search began.
    /// A non-finite `t_s` is ignored.
    pub fn check_time(&mut self, t_s: f64) {
        if matches!(self.status, SearchStatus::Searching)
            && t_s.is_finite()
            && t_s >= self.config.timeout_s
        {
            self.finish(StopReason::Timeout);
        }
    }

    fn validate(
        &self,
        observation: &Observation,
        target_m: [f64; 3],
    ) -> Result<(), ViewpointError> {
        for (d, &x) in observation.position_m.iter().enumerate() {
            check_finite(|| format!("position_m[{d}]"), x)?;
        }
        if observation.dc_frames.is_empty() {
            return Err(ViewpointError::NoFrames);
        }
        for (i, &v) in observation.dc_frames.iter().enumerate() {
            check_finite(|| format!("dc_frames[{i}]"), v)?;
        }
        check_finite(|| "t_s".to_owned(), observation.t_s)?;
        self.validate_views(&observation.views)?;
        if observation.t_s < self.last_t_s {
            return Err(ViewpointError::TimeWentBackwards {
                t_s: observation.t_s,
                previous_s: self.last_t_s,
            });
        }
        let distance = distance_m(observation.position_m, target_m);
        if distance > self.config.arrival_radius_m {
            return Err(ViewpointError::NotAtTarget {
                distance_m: distance,
                target_m,
                arrival_radius_m: self.config.arrival_radius_m,
            });
        }
        Ok(())
    }

    fn validate_views(&self, views: &[FrameView]) -> Result<(), ViewpointError> {
        let invalid =
            |field: String, reason: String| Err(ViewpointError::InvalidView { field, reason });
        if views.len() > MAX_VIEWS {
            return invalid(
                "views".into(),
                format!("{} frames, at most {MAX_VIEWS}", views.len()),
            );
        }
        let (width, height) = match &self.engine {
            Engine::Skyframe(_, Some(m)) => m.image_px(),
            // Without a model the boxes are not used; any finite ordered box is accepted.
            _ => (f64::INFINITY, f64::INFINITY),
        };
        for (i, view) in views.iter().enumerate() {
            check_finite(|| format!("views[{i}].yaw_rad"), view.yaw_rad)?;
            check_finite(|| format!("views[{i}].tilt_rad"), view.tilt_rad)?;
            if view.tilt_rad.abs() >= std::f64::consts::FRAC_PI_2 {
                return invalid(
                    format!("views[{i}].tilt_rad"),
                    format!("{} is not within ±90°", view.tilt_rad),
                );
            }
            if view.boxes_px.len() > MAX_BOXES {
                return invalid(
                    format!("views[{i}].boxes_px"),
                    format!("{} boxes, at most {MAX_BOXES}", view.boxes_px.len()),
                );
            }
            for (j, b) in view.boxes_px.iter().enumerate() {
                let field = || format!("views[{i}].boxes_px[{j}]");
                for (k, &v) in b.iter().enumerate() {
                    check_finite(|| format!("views[{i}].boxes_px[{j}][{k}]"), v)?;
                }
                if b[2] <= b[0] || b[3] <= b[1] {
                    return invalid(
                        field(),
                        format!("{b:?} is inverted or empty (need u0 < u1, v0 < v1)"),
                    );
                }
                // Half a pixel of slack for rounding at the border.
                if b[0] < -0.5 || b[1] < -0.5 || b[2] > width + 0.5 || b[3] > height + 0.5 {
                    return invalid(
                        field(),
                        format!("{b:?} lies outside the {width}×{height} image"),
                    );
                }
            }
        }
        Ok(())
    }

    /// Takes one observation made at the current target, updates the model, checks the stop
    /// rules and, if still searching, chooses the next target. On error nothing changes.
    pub fn observe(&mut self, observation: Observation) -> Result<(), ViewpointError> {
        let (SearchStatus::Searching, Some(target_m)) = (self.status, self.pending_m) else {
            return Err(ViewpointError::AlreadyDone);
        };
        self.validate(&observation, target_m)?;
        let record = match self.config.method {
            Method::Paper => ObservationRecord {
                position_m: observation.position_m,
                dc: mean(&observation.dc_frames),
                dc_variance: None,
                t_s: observation.t_s,
            },
            Method::Skyframe => {
                let reduced = reduce_median(&observation.dc_frames);
                ObservationRecord {
                    position_m: observation.position_m,
                    dc: reduced.median,
                    dc_variance: reduced.median_variance,
                    t_s: observation.t_s,
                }
            }
        };
        // Work on copies so an error (a GP that rejects the data) leaves `self` untouched.
        let mut engine = self.engine.clone();
        let mut rng = self.rng.clone();
        let mut records = self.records.clone();
        let model_guided = records.len() >= self.design.len();
        records.push(record);
        let search_box = self.config.search_box;
        let next_m = match &mut engine {
            Engine::Paper(e) => {
                if model_guided {
                    e.record_band(record.position_m, record.dc);
                }
                e.add(record.position_m, record.dc)?;
                if records.len() < self.design.len() {
                    self.design[records.len()]
                } else {
                    e.propose(&search_box, &mut rng)
                }
            }
            Engine::Skyframe(e, model) => {
                if let Some(m) = model.as_mut() {
                    m.add(
                        record.position_m,
                        &observation.dc_frames,
                        &observation.views,
                    );
                }
                match model.as_mut().filter(|m| m.active()) {
                    Some(m) => m.plan(record.position_m, &mut rng)?,
                    None => {
                        e.refit(&records, &mut rng)?;
                        if records.len() < self.design.len() {
                            self.design[records.len()]
                        } else {
                            e.plan(record.position_m, &records, &mut rng)?
                        }
                    }
                }
            }
        };
        let converged = match &engine {
            Engine::Paper(e) => e.converged(),
            Engine::Skyframe(_, Some(m)) if m.active() => m.converged(),
            Engine::Skyframe(e, _) => e.converged(),
        };
        self.engine = engine;
        self.rng = rng;
        self.records = records;
        self.last_t_s = record.t_s;
        self.pending_m = Some(next_m);
        if converged {
            self.finish(StopReason::Converged);
        } else if record.t_s >= self.config.timeout_s {
            self.finish(StopReason::Timeout);
        } else if self.records.len() >= self.config.max_observations {
            self.finish(StopReason::Budget);
        }
        Ok(())
    }

    fn finish(&mut self, reason: StopReason) {
        let recommendation = match &self.engine {
            Engine::Paper(e) => {
                (!self.records.is_empty()).then(|| e.recommend(&self.config.search_box))
            }
            // The recommendation swarm fails only on an invalid swarm config, which
            // `SearchConfig::validate` excludes; the fallback below then applies.
            Engine::Skyframe(_, Some(m)) if m.active() => m.recommend(),
            Engine::Skyframe(e, _) => e.recommend(&self.records, &mut self.rng).ok().flatten(),
        };
        let (best_position_m, best_dc) =
            recommendation.unwrap_or((self.config.search_box.center_m(), f64::NAN));
        self.pending_m = None;
        self.status = SearchStatus::Done(Outcome {
            best_position_m,
            best_dc,
            reason,
            observations: self.records.len(),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{FlightModel, NoisyBasin, fly};
    use proptest::prelude::*;
    use skyframe_pso::SearchBox;

    fn config(method: Method) -> SearchConfig {
        SearchConfig {
            method,
            ..SearchConfig::default()
        }
    }

    /// Observes `f` at every target until done or `limit` observations, 1 s apart.
    fn drive(search: &mut Search, limit: usize, f: &dyn Fn([f64; 3]) -> Vec<f64>) -> Vec<[f64; 3]> {
        let mut targets = Vec::new();
        for i in 0..limit {
            let Some(t) = search.next_target() else { break };
            targets.push(t);
            search
                .observe(Observation {
                    position_m: t,
                    dc_frames: f(t),
                    t_s: i as f64 + 1.0,
                    views: Vec::new(),
                })
                .unwrap();
        }
        targets
    }

    fn bowl(p: [f64; 3]) -> f64 {
        0.2 + (p[0] - 0.5).powi(2) + (p[1] + 0.2).powi(2) + (p[2] - 1.3).powi(2)
    }

    #[test]
    fn first_targets_are_the_start_design_inside_the_box() {
        for method in [Method::Paper, Method::Skyframe] {
            let mut s = Search::new(config(method), 4).unwrap();
            let design = s.design.clone();
            let n = match method {
                Method::Paper => 6,
                Method::Skyframe => 4,
            };
            assert_eq!(design.len(), n);
            let targets = drive(&mut s, n, &|p| vec![bowl(p)]);
            assert_eq!(targets, design, "{method}");
            assert!(targets.iter().all(|t| SearchBox::paper().contains(*t)));
            assert_eq!(s.history().len(), n);
            assert_eq!(*s.status(), SearchStatus::Searching);
            // The next target comes from the model and is inside the box too.
            let next = s.next_target().unwrap();
            assert!(SearchBox::paper().contains(next));
        }
    }

    #[test]
    fn next_target_is_idempotent() {
        let mut s = Search::new(config(Method::Skyframe), 1).unwrap();
        drive(&mut s, 7, &|p| vec![bowl(p)]);
        let a = s.next_target();
        assert_eq!(a, s.next_target());
    }

    #[test]
    fn same_seed_gives_bit_identical_targets() {
        for method in [Method::Paper, Method::Skyframe] {
            let run = |seed| {
                let mut s = Search::new(config(method), seed).unwrap();
                let t = drive(&mut s, 12, &|p| {
                    vec![bowl(p), bowl(p) * 1.01, bowl(p) * 0.98]
                });
                (t, *s.status())
            };
            let (a, sa) = run(9);
            let (b, sb) = run(9);
            let (c, _) = run(10);
            let bits =
                |v: &[[f64; 3]]| -> Vec<u64> { v.iter().flatten().map(|x| x.to_bits()).collect() };
            assert_eq!(bits(&a), bits(&b), "{method}");
            assert_eq!(sa, sb);
            assert_ne!(bits(&a), bits(&c), "{method}: another seed must differ");
        }
    }

    #[test]
    fn paper_converges_after_five_in_band_observations() {
        // A constant objective equal to the zero prior mean is always inside the band, so
        // observations 7..=11 are in band and the 11th ends the search.
        let mut s = Search::new(config(Method::Paper), 2).unwrap();
        let targets = drive(&mut s, 40, &|_| vec![0.0]);
        assert_eq!(targets.len(), 11);
        match s.status() {
            SearchStatus::Done(o) => {
                assert_eq!(o.reason, StopReason::Converged);
                assert_eq!(o.observations, 11);
                assert!(o.best_dc.abs() < 1e-9);
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(s.next_target(), None);
    }

    #[test]
    fn paper_streak_resets_on_an_out_of_band_observation() {
        let mut s = Search::new(config(Method::Paper), 2).unwrap();
        // 6 start observations at 0, then 4 in band, one far outside, then 4 in band.
        let mut values = vec![0.0; 10];
        values.push(50.0);
        values.extend([0.0; 4]);
        for (i, v) in values.iter().enumerate() {
            let t = s.next_target().unwrap();
            s.observe(Observation {
                position_m: t,
                dc_frames: vec![*v],
                t_s: i as f64,
                views: Vec::new(),
            })
            .unwrap();
        }
        assert_eq!(
            *s.status(),
            SearchStatus::Searching,
            "4 after the reset are not 5"
        );
    }

    #[test]
    fn timeout_fires_from_check_time_and_from_an_observation() {
        let mut s = Search::new(config(Method::Skyframe), 3).unwrap();
        drive(&mut s, 3, &|p| vec![bowl(p)]);
        s.check_time(119.9);
        assert_eq!(*s.status(), SearchStatus::Searching);
        s.check_time(f64::NAN);
        assert_eq!(*s.status(), SearchStatus::Searching);
        s.check_time(120.0);
        let SearchStatus::Done(o) = *s.status() else {
            panic!()
        };
        assert_eq!(o.reason, StopReason::Timeout);
        assert_eq!(o.observations, 3);
        assert!(o.best_dc.is_finite());
        assert!(matches!(
            s.observe(Observation {
                position_m: [0.0, 0.0, 1.0],
                dc_frames: vec![1.0],
                t_s: 121.0,
                views: Vec::new()
            }),
            Err(ViewpointError::AlreadyDone)
        ));

        let mut s = Search::new(config(Method::Paper), 3).unwrap();
        let t = s.next_target().unwrap();
        s.observe(Observation {
            position_m: t,
            dc_frames: vec![1.0],
            t_s: 130.0,
            views: Vec::new(),
        })
        .unwrap();
        let SearchStatus::Done(o) = *s.status() else {
            panic!()
        };
        assert_eq!(o.reason, StopReason::Timeout);
    }

    #[test]
    fn timeout_before_any_observation_recommends_the_centre() {
        let mut s = Search::new(config(Method::Paper), 3).unwrap();
        s.check_time(500.0);
        let SearchStatus::Done(o) = *s.status() else {
            panic!()
        };
        assert_eq!(o.observations, 0);
        assert_eq!(o.best_position_m, SearchBox::paper().center_m());
        assert!(o.best_dc.is_nan());
    }

    #[test]
    fn budget_stops_at_max_observations() {
        for method in [Method::Paper, Method::Skyframe] {
            let mut c = config(method);
            c.max_observations = 8;
            let mut s = Search::new(c, 5).unwrap();
            // A rugged objective so neither stop rule fires first.
            let targets = drive(&mut s, 100, &|p| {
                vec![(37.0 * p[0]).sin() * 3.0 + (23.0 * p[1] * p[2]).cos()]
            });
            assert_eq!(targets.len(), 8, "{method}");
            let SearchStatus::Done(o) = *s.status() else {
                panic!()
            };
            assert_eq!(o.reason, StopReason::Budget);
            assert_eq!(o.observations, 8);
        }
    }

    #[test]
    fn bad_observations_are_typed_errors_and_change_nothing() {
        let mut s = Search::new(config(Method::Skyframe), 6).unwrap();
        let t = s.next_target().unwrap();
        let obs = |position_m, dc_frames, t_s| Observation {
            position_m,
            dc_frames,
            t_s,
            views: Vec::new(),
        };
        let e = s.observe(obs(t, vec![1.0, f64::NAN], 1.0)).unwrap_err();
        assert!(
            matches!(&e, ViewpointError::NonFinite { field, .. } if field == "dc_frames[1]"),
            "{e}"
        );
        let e = s
            .observe(obs([t[0], f64::INFINITY, t[2]], vec![1.0], 1.0))
            .unwrap_err();
        assert!(e.to_string().contains("position_m[1]"), "{e}");
        let e = s.observe(obs(t, vec![], 1.0)).unwrap_err();
        assert!(matches!(e, ViewpointError::NoFrames));
        let e = s.observe(obs(t, vec![1.0], f64::NAN)).unwrap_err();
        assert!(e.to_string().contains("t_s"), "{e}");
        let e = s
            .observe(obs([t[0] + 0.2, t[1], t[2]], vec![1.0], 1.0))
            .unwrap_err();
        assert!(matches!(e, ViewpointError::NotAtTarget { .. }), "{e}");
        assert!(s.history().is_empty());
        assert_eq!(s.next_target(), Some(t));
        // Within the radius is fine; then time may not run backwards.
        s.observe(obs([t[0] + 0.05, t[1], t[2]], vec![1.0], 5.0))
            .unwrap();
        let t2 = s.next_target().unwrap();
        let e = s.observe(obs(t2, vec![1.0], 4.0)).unwrap_err();
        assert!(matches!(e, ViewpointError::TimeWentBackwards { .. }), "{e}");
        assert_eq!(s.history().len(), 1);
    }

    #[test]
    fn invalid_configs_name_the_field() {
        let c = SearchConfig {
            timeout_s: f64::NAN,
            ..SearchConfig::default()
        };
        assert!(
            Search::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("timeout_s")
        );
        let mut c = SearchConfig::default();
        c.search_box.min_m[2] = 5.0;
        assert!(
            Search::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("search_box")
        );
        let mut c = SearchConfig::default();
        c.skyframe.length_scale_bounds = [1.0, 0.5];
        assert!(
            Search::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("skyframe.length_scale_bounds")
        );
        let mut c = SearchConfig::default();
        c.skyframe.prior_quantile = 1.5;
        assert!(
            Search::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("skyframe.prior_quantile")
        );
        let c = SearchConfig {
            initial_observations: 0,
            ..SearchConfig::default()
        };
        assert!(
            Search::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("initial_observations")
        );
    }

    #[test]
    fn config_parses_from_partial_toml_and_rejects_unknown_keys() {
        let c: SearchConfig =
            toml::from_str("method = \"paper\"\n[skyframe]\nstop_patience = 3\n").unwrap();
        assert_eq!(c.method, Method::Paper);
        assert_eq!(c.skyframe.stop_patience, 3);
        assert_eq!(c.max_observations, SearchConfig::default().max_observations);
        let e = toml::from_str::<SearchConfig>("metod = \"paper\"\n").unwrap_err();
        assert!(e.to_string().contains("metod"), "{e}");
        let e = toml::from_str::<SearchConfig>("[skyframe]\nstop_patiance = 3\n").unwrap_err();
        assert!(e.to_string().contains("stop_patiance"), "{e}");
        assert!("skyframe".parse::<Method>().is_ok());
        assert!(matches!(
            "sky".parse::<Method>(),
            Err(ViewpointError::UnknownMethod { .. })
        ));
    }

    #[test]
    fn frames_per_observation_by_method() {
        assert_eq!(
            Search::new(config(Method::Paper), 0)
                .unwrap()
                .frames_per_observation(),
            1
        );
        let s = Search::new(config(Method::Skyframe), 0).unwrap();
        assert_eq!(
            s.frames_per_observation(),
            SearchConfig::default().skyframe.frames_per_observation
        );
    }

    #[test]
    fn map_has_the_grid_shape_for_both_methods() {
        for method in [Method::Paper, Method::Skyframe] {
            let mut s = Search::new(config(method), 8).unwrap();
            for stage in 0..2 {
                let m = s.map();
                assert_eq!(m.dims, [10, 10, 10]);
                assert_eq!(m.values.len(), 1000);
                assert_eq!(m.mean_dc.len(), 1000);
                assert_eq!(m.std_dc.len(), 1000);
                assert_eq!(m.z_marginal().len(), 100);
                assert!(
                    m.values
                        .iter()
                        .all(|v| v.is_finite() && (0.0..=1.0).contains(v))
                );
                assert!(m.std_dc.iter().all(|v| v.is_finite() && *v >= 0.0));
                assert!(SearchBox::paper().contains(m.argmax()));
                if stage == 0 {
                    drive(&mut s, 8, &|p| vec![bowl(p), bowl(p) + 0.01]);
                }
            }
        }
    }

    #[test]
    fn paper_map_is_eq17_of_the_gp() {
        let mut s = Search::new(config(Method::Paper), 8).unwrap();
        drive(&mut s, 7, &|p| vec![bowl(p)]);
        let m = s.map();
        for i in [0, 123, 999] {
            let var = m.std_dc[i].powi(2);
            let expected = 1.0 / (1.0 + (0.1 * (m.mean_dc[i] / var.max(1e-9) - 10.0)).exp());
            assert!((m.values[i] - expected).abs() < 1e-9);
        }
    }

    #[test]
    fn skyframe_median_resists_outlier_frames() {
        let mut s = Search::new(config(Method::Skyframe), 8).unwrap();
        drive(&mut s, 6, &|p| {
            let mut f = vec![bowl(p); 15];
            f[2] = 40.0;
            f[9] = 55.0;
            f
        });
        for r in s.history() {
            assert!((r.dc - bowl(r.position_m)).abs() < 1e-12);
        }
    }

    #[test]
    fn skyframe_finds_a_smooth_optimum_without_noise() {
        let mut s = Search::new(config(Method::Skyframe), 12).unwrap();
        drive(&mut s, 60, &|p| vec![bowl(p); 3]);
        let SearchStatus::Done(o) = *s.status() else {
            panic!("not done")
        };
        let d = distance_m(o.best_position_m, [0.5, -0.2, 1.3]);
        assert!(d < 0.15, "{o:?} is {d} m off");
        assert!((o.best_dc - bowl(o.best_position_m)).abs() < 0.02, "{o:?}");
    }

    /// A single frame far worse than the model predicted (a missed person) is measured once
    /// more before the search moves on, and the miss does not push the answer away.
    #[test]
    fn skyframe_measures_a_surprising_single_frame_again() {
        let mut c = config(Method::Skyframe);
        c.skyframe.frames_per_observation = 1;
        let mut s = Search::new(c.clone(), 12).unwrap();
        // The second model-guided observation reads 20 times its D^c.
        let missed = c.skyframe.design_points + 1;
        let count = std::cell::Cell::new(0);
        let targets = drive(&mut s, 60, &|p| {
            count.set(count.get() + 1);
            let factor = if count.get() == missed + 1 { 20.0 } else { 1.0 };
            vec![factor * bowl(p)]
        });
        assert_eq!(targets[missed + 1], targets[missed], "{targets:?}");
        let SearchStatus::Done(o) = *s.status() else {
            panic!("not done")
        };
        let d = distance_m(o.best_position_m, [0.5, -0.2, 1.3]);
        assert!(d < 0.15, "{o:?} is {d} m off");
    }

    /// The point: on a noisy scene with outlier frames, `skyframe` ends closer to the
    /// optimum and sooner than `paper`, in the median over 20 seeds.
    #[test]
    fn skyframe_beats_paper_on_the_noisy_basin() {
        let flight = FlightModel::default();
        let start = [0.0, 0.0, 0.8];
        let mut gaps = [Vec::new(), Vec::new()];
        let mut times = [Vec::new(), Vec::new()];
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(1000 + seed);
            let objective = NoisyBasin::random(&SearchBox::paper(), &mut rng);
            for (k, method) in [Method::Paper, Method::Skyframe].into_iter().enumerate() {
                let mut s = Search::new(config(method), seed).unwrap();
                let mut noise = ChaCha8Rng::seed_from_u64(seed);
                let r = fly(&mut s, &objective, &flight, start, &mut noise).unwrap();
                gaps[k].push(r.gap);
                times[k].push(r.search_time_s);
            }
        }
        let median = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            0.5 * (v[9] + v[10])
        };
        let (pg, sg) = (median(&mut gaps[0]), median(&mut gaps[1]));
        let (pt, st) = (median(&mut times[0]), median(&mut times[1]));
        assert!(sg < pg, "median gap skyframe {sg} vs paper {pg}");
        // The target, on this stand-in for the simulator.
        assert!(sg <= 0.05, "median gap skyframe {sg}");
        assert!(st < pt, "median time skyframe {st} s vs paper {pt} s");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(24))]
        /// Any finite frames keep the search consistent: targets in the box, finite maps.
        #[test]
        fn finite_input_never_breaks_the_search(
            seed in 0u64..1000,
            skyframe in any::<bool>(),
            values in proptest::collection::vec(-1e3f64..1e3, 9),
        ) {
            let method = if skyframe { Method::Skyframe } else { Method::Paper };
            let mut s = Search::new(config(method), seed).unwrap();
            for (i, v) in values.iter().enumerate() {
                let Some(t) = s.next_target() else { break };
                prop_assert!(SearchBox::paper().contains(t));
                s.observe(Observation { position_m: t, dc_frames: vec![*v, v * 0.5], t_s: i as f64, views: Vec::new()  }).unwrap();
            }
            let m = s.map();
            prop_assert!(m.values.iter().all(|v| v.is_finite()));
            prop_assert!(m.mean_dc.iter().all(|v| v.is_finite()));
        }
    }
}
