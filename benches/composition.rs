//! Composition benches: every KL method on a 3-vs-3 mixture, D^c of a frame of
//! 5 subjects (VB clustering + variational KL; target ≤ 50 µs), and VB alone
//! for 5 and 20 subjects.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_composition::{
    Gaussian2, Gmm2, ImageSize, KlMethod, PixelBox, Reference, ScoreConfig, VbOptions, fit_vb_gmm,
    kl_divergence, score_frame,
};

const IMAGE: ImageSize = ImageSize {
    width_px: 1280.0,
    height_px: 720.0,
};

fn gauss(weight: f64, mean: [f64; 2], cov: [[f64; 2]; 2]) -> Gaussian2 {
    Gaussian2 {
        weight,
        mean_px: mean,
        cov_px2: cov,
    }
}

fn three_vs_three() -> (Gmm2, Gmm2) {
    let p = Gmm2::new(vec![
        gauss(1.0, [300.0, 450.0], [[900.0, 100.0], [100.0, 8000.0]]),
        gauss(2.0, [640.0, 470.0], [[700.0, 0.0], [0.0, 9000.0]]),
        gauss(1.0, [950.0, 430.0], [[1200.0, -200.0], [-200.0, 7000.0]]),
    ])
    .expect("valid mixture");
    let q = Reference::preset("thirds-row-3")
        .and_then(|r| r.to_pixels(IMAGE))
        .expect("preset");
    (p, q)
}

fn bench_kl(c: &mut Criterion) {
    let (p, q) = three_vs_three();
    let methods = [
        KlMethod::Variational,
        KlMethod::Matching,
        KlMethod::Unscented,
        KlMethod::Product,
        KlMethod::DurrieuLower,
        KlMethod::DurrieuUpper,
        KlMethod::MonteCarlo {
            samples: 1000,
            seed: 1,
        },
        KlMethod::ImageQuadrature {
            image: IMAGE,
            cells_per_axis: 64,
        },
    ];
    let mut group = c.benchmark_group("kl_3v3");
    for method in methods {
        group.bench_function(method.name(), |b| {
            b.iter(|| kl_divergence(black_box(&p), black_box(&q), &method))
        });
    }
    let p1 = Gmm2::new(vec![p.components()[0]]).expect("valid");
    let q1 = Gmm2::new(vec![q.components()[0]]).expect("valid");
    group.bench_function("closed-form (1v1)", |b| {
        b.iter(|| kl_divergence(black_box(&p1), black_box(&q1), &KlMethod::ClosedForm))
    });
    group.finish();
}

/// Five people: three standing together on the left, two on the right.
fn five_boxes() -> Vec<PixelBox> {
    [
        [300.0, 300.0, 380.0, 620.0],
        [385.0, 310.0, 465.0, 630.0],
        [470.0, 290.0, 550.0, 610.0],
        [820.0, 300.0, 900.0, 620.0],
        [905.0, 320.0, 985.0, 640.0],
    ]
    .iter()
    .map(|b| PixelBox::from(*b))
    .collect()
}

fn bench_score(c: &mut Criterion) {
    let boxes = five_boxes();
    let reference = Reference::preset("rule-of-thirds-2").expect("preset");
    let config = ScoreConfig::default();
    c.bench_function("score_frame 5 subjects (VB + variational)", |b| {
        b.iter(|| score_frame(black_box(&boxes), IMAGE, &reference, &config))
    });
}

fn bench_vb(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let twenty: Vec<[f64; 2]> = (0..20)
        .map(|i| {
            let group = (i % 4) as f64;
            [
                200.0 + 250.0 * group + rng.random_range(-40.0..40.0),
                450.0 + rng.random_range(-30.0..30.0),
            ]
        })
        .collect();
    let five: Vec<[f64; 2]> = five_boxes()
        .iter()
        .map(|b| [0.5 * (b.u0_px + b.u1_px), 0.5 * (b.v0_px + b.v1_px)])
        .collect();
    let options = VbOptions::default();
    let mut group = c.benchmark_group("vb");
    group.bench_function("5 subjects", |b| {
        b.iter(|| fit_vb_gmm(black_box(&five), &options, 0))
    });
    group.bench_function("20 subjects", |b| {
        b.iter(|| fit_vb_gmm(black_box(&twenty), &options, 0))
    });
    group.finish();
}

criterion_group!(benches, bench_kl, bench_score, bench_vb);
criterion_main!(benches);
