//! PSO benches (issue 2, item 10): a 30-particle × 30-iteration minimisation of a cheap
//! function over the paper's box, and one eq. (19) step.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_pso::{SearchBox, SingleDroneStep, SwarmConfig, minimize};

fn benches(c: &mut Criterion) {
    let search_box = SearchBox::paper();
    let config = SwarmConfig {
        particles: 30,
        ..SwarmConfig::default()
    };
    c.bench_function("pso/minimize_30x30_sphere", |b| {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        b.iter(|| {
            let mut f =
                |p: [f64; 3]| (p[0] - 0.3).powi(2) + (p[1] + 0.2).powi(2) + (p[2] - 1.1).powi(2);
            black_box(minimize(&mut f, search_box, config, 30, &mut rng))
        })
    });
    let step = SingleDroneStep::paper();
    c.bench_function("pso/eq19_step", |b| {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        b.iter(|| {
            let rho = SingleDroneStep::sample_rho(&mut rng);
            black_box(step.next_point(black_box([0.1, 0.2, 1.3]), black_box(0.4), rho))
        })
    });
}

criterion_group!(pso_benches, benches);
criterion_main!(pso_benches);
