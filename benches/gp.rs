//! GP benches (issue 2, item 10): one observation push plus a 1000-point mean-and-variance
//! prediction at 100 observations (target ≤ 1 ms), fresh and with `CachedPredictions`;
//! batched prediction over the 10×10×10 grid at 10/50/100 observations; a single-point
//! prediction at 100; a hyperparameter fit at 30.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_gp::{CachedPredictions, Gp, HyperBounds, PriorMean, RbfKernel};
use skyframe_pso::SearchBox;

fn objective(p: [f64; 3]) -> f64 {
    2.0 + (2.0 * p[0]).sin() + p[1] * p[1] - 0.5 * p[2]
}

/// A GP with `n` noisy observations of `objective` at uniform points of the paper's box.
fn gp_with(n: usize, rng: &mut ChaCha8Rng) -> Gp {
    let kernel = RbfKernel {
        signal_variance: 1.5,
        length_scales_m: [0.6, 0.4, 0.5],
    };
    let mut gp = Gp::new(kernel, 0.01, PriorMean::SampleMean).expect("valid hyperparameters");
    let b = SearchBox::paper();
    for _ in 0..n {
        let x = b.sample_uniform(rng);
        let noise: f64 = rng.random();
        gp.push(x, objective(x) + 0.1 * (noise - 0.5))
            .expect("distinct random points with noise stay positive definite");
    }
    gp
}

fn benches(c: &mut Criterion) {
    let grid = SearchBox::paper().grid([10, 10, 10]);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::with_capacity(grid.len());

    let base = gp_with(99, &mut rng);
    let next = SearchBox::paper().sample_uniform(&mut rng);
    c.bench_function("gp/push_and_predict_1000_at_100", |b| {
        b.iter_batched_ref(
            || base.clone(),
            |gp| {
                gp.push(next, objective(next)).expect("positive definite");
                gp.predict_batch(&grid, &mut out);
                black_box(&out);
            },
            BatchSize::SmallInput,
        )
    });

    // The same work with the grid's predictions kept incrementally (O(n·m) per push). The
    // clone holds exactly its rows; `reserve` gives it the room a long-lived cache has.
    let mut cache = CachedPredictions::new(grid.clone()).expect("finite grid");
    cache.predict_all(&base, &mut out);
    c.bench_function("gp/push_and_cached_grid_1000_at_100", |b| {
        b.iter_batched_ref(
            || {
                let mut cache = cache.clone();
                cache.reserve(1);
                (base.clone(), cache)
            },
            |(gp, cache)| {
                gp.push(next, objective(next)).expect("positive definite");
                cache.predict_all(gp, &mut out);
                black_box(&out);
            },
            BatchSize::SmallInput,
        )
    });

    for n in [10, 50, 100] {
        let gp = gp_with(n, &mut rng);
        c.bench_function(&format!("gp/predict_batch_1000_at_{n}"), |b| {
            b.iter(|| {
                gp.predict_batch(black_box(&grid), &mut out);
                black_box(&out);
            })
        });
    }

    let gp = gp_with(100, &mut rng);
    c.bench_function("gp/predict_1_at_100", |b| {
        b.iter(|| black_box(gp.predict(black_box([0.1, -0.2, 1.3]))))
    });
    let base = gp_with(99, &mut rng);
    c.bench_function("gp/push_at_100", |b| {
        b.iter_batched_ref(
            || base.clone(),
            |gp| gp.push(black_box(next), 1.0).expect("positive definite"),
            BatchSize::SmallInput,
        )
    });

    let base = gp_with(30, &mut rng);
    let bounds = HyperBounds::default();
    let mut group = c.benchmark_group("gp");
    group.sample_size(20);
    group.bench_function("fit_hyperparameters_at_30_4_starts", |b| {
        b.iter_batched_ref(
            || (base.clone(), ChaCha8Rng::seed_from_u64(3)),
            |(gp, r)| black_box(gp.fit_hyperparameters(&bounds, 4, r).expect("feasible")),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(gp_benches, benches);
criterion_main!(gp_benches);
