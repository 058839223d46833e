//! Viewpoint search steps: one black-box `skyframe` step at 20 observations — GP refit with
//! hyperparameter fitting, acquisition on the grid and by the swarm, next target — target
//! ≤ 10 ms; one `paper` step at 20 observations (GP push, eq. 17 map on the 10×10×10 grid,
//! eq. 19 step); the map export; one model-based `skyframe` step at 30 single-frame
//! observations with boxes on the three-people scene (subject map, prediction on the
//! candidate grid with the map's samples, the joint GP, next target) — target ≤ 50 ms; and
//! the prediction of one candidate viewpoint.
//!
//! Before the timings it prints the viewpoint benchmark (`skyframe_sim::study`, the table
//! `skyframe sim --runs N --scene random --objective` prints): every planner on
//! `SKYFRAME_STUDY_SCENES` (default 100) random scenes, noise-free and single-frame noisy.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_sim::Scene;
use skyframe_sim::study::{Arm, Objective, objective_study, random_scenes};
use skyframe_viewpoint::synthetic::NoisyBasin;
use skyframe_viewpoint::{Method, Observation, Search, SearchBox, SearchConfig};

/// A search that has taken `n - 1` observations of a noisy basin, and the `n`-th
/// observation ready to be told. Its stop rules are disabled so the step is a full one.
fn search_at(method: Method, n: usize) -> (Search, Observation) {
    let mut config = SearchConfig {
        method,
        max_observations: 1000,
        timeout_s: 1e9,
        ..SearchConfig::default()
    };
    config.skyframe.min_model_steps = 1000;
    config.paper.converge_count = 1000;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let objective = NoisyBasin::random(&SearchBox::paper(), &mut rng);
    let mut search = Search::new(config, 7).expect("valid config");
    let frames = search.frames_per_observation();
    let observation = |search: &mut Search, i: usize, rng: &mut ChaCha8Rng| {
        let target = search.next_target().expect("still searching");
        Observation {
            position_m: target,
            dc_frames: (0..frames).map(|_| objective.frame(target, rng)).collect(),
            t_s: i as f64,
            views: Vec::new(),
        }
    };
    for i in 0..n - 1 {
        let o = observation(&mut search, i, &mut rng);
        search.observe(o).expect("valid observation");
    }
    let last = observation(&mut search, n, &mut rng);
    (search, last)
}

/// One observation folded into a copy of `search`, then its next target.
fn bench_step(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    search: &Search,
    observation: &Observation,
) {
    group.bench_function(name, |b| {
        b.iter_batched(
            || (search.clone(), observation.clone()),
            |(mut s, o)| {
                s.observe(o).expect("valid observation");
                black_box(s.next_target())
            },
            BatchSize::SmallInput,
        )
    });
}

fn bench_steps(c: &mut Criterion) {
    let mut group = c.benchmark_group("viewpoint");
    group.sample_size(30);
    for (name, method) in [
        ("skyframe_step_20", Method::Skyframe),
        ("paper_step_20", Method::Paper),
    ] {
        let (search, observation) = search_at(method, 20);
        bench_step(&mut group, name, &search, &observation);
    }
    let (search, _) = search_at(Method::Skyframe, 20);
    group.bench_function("skyframe_map_20", |b| b.iter(|| black_box(search.map())));

    // Three people score by the direct mixture, five by the VB clustering (the costlier).
    for (name, scene) in [
        ("model_step_30", "three-people"),
        ("model_step_30_five", "five-people"),
    ] {
        let (search, observation) = model_search_at(scene, 30);
        bench_step(&mut group, name, &search, &observation);
    }
    group.finish();
}

/// A model-based search on a built-in scene's noisy objective that has taken `n - 1`
/// single-frame observations with boxes (stop rule off), and the `n`-th one.
fn model_search_at(scene: &str, n: usize) -> (Search, Observation) {
    let scene = Scene::builtin(scene).expect("built-in scene");
    let objective = Objective::new(&scene, true);
    let mut config = SearchConfig {
        search_box: scene.search_box,
        max_observations: 1000,
        timeout_s: 1e9,
        ..SearchConfig::default()
    };
    config.model.min_model_steps = 1000;
    let mut search =
        Search::with_context(config, Some(objective.context()), 7).expect("valid config");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut observation = |search: &mut Search, i: usize| {
        let target = search.next_target().expect("still searching");
        let (dc, view) = objective.frame(target, &mut rng);
        Observation {
            position_m: target,
            dc_frames: vec![dc],
            t_s: i as f64,
            views: vec![view],
        }
    };
    for i in 0..n - 1 {
        let o = observation(&mut search, i);
        search.observe(o).expect("valid observation");
    }
    let last = observation(&mut search, n);
    (search, last)
}

/// The benchmark table, printed once before the timings.
fn print_study(_: &mut Criterion) {
    let scenes: usize = std::env::var("SKYFRAME_STUDY_SCENES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(100);
    if scenes == 0 {
        return;
    }
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let set = random_scenes(1, scenes, threads).expect("random scenes");
    for noise in [false, true] {
        let study = objective_study(
            &set,
            &Arm::all(),
            &SearchConfig::default(),
            noise,
            1,
            threads,
            &|_, _| {},
        )
        .expect("benchmark");
        print!("{}", study.table());
    }
}

criterion_group!(benches, print_study, bench_steps);
criterion_main!(benches);
