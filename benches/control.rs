//! Position MPC solve time at the default 20-step horizon (the target:
//! p99 ≤ 3 ms). Criterion reports the mean/median; a plain measuring loop
//! below prints the median and p99 over a closed-loop sequence of problems,
//! for clarabel alone (the reference) and for the default path (condensed
//! active set, clarabel only when it cannot certify), with the fraction of
//! problems the fast path solved.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use skyframe_control::ControlConfig;
use skyframe_control::mpc::{Mpc, MpcRequest, MpcSolver, MpcState, SolverPolicy, Subject};

const SUBJECTS: [Subject; 3] = [
    Subject {
        floor_position_m: [-0.9, 1.45],
        radius_m: 0.25,
    },
    Subject {
        floor_position_m: [0.0, 1.55],
        radius_m: 0.25,
    },
    Subject {
        floor_position_m: [0.9, 1.45],
        radius_m: 0.25,
    },
];

/// States of a closed-loop flight on the MPC's own model between four targets.
fn flight(cfg: &ControlConfig) -> Vec<(MpcState, [f64; 3], [f64; 3])> {
    let mut mpc = Mpc::new(cfg);
    let targets = [
        [1.2, 0.6, 1.5],
        [-1.2, -0.6, 0.9],
        [0.0, 0.7, 1.2],
        [1.4, -0.7, 1.7],
    ];
    let mut state = MpcState {
        position_m: [0.0, 0.0, 1.0],
        ..Default::default()
    };
    let mut prev = [0.0; 3];
    let mut out = Vec::new();
    for target in targets {
        for _ in 0..90 {
            out.push((state, target, prev));
            let plan = mpc
                .solve(&MpcRequest {
                    state,
                    target_m: target,
                    previous_command: prev,
                    subjects: &SUBJECTS,
                    fence: cfg.geofence(),
                    disturbance_m_s2: [0.0; 3],
                    max_speed_m_s: cfg.mpc.max_speed_m_s,
                })
                .expect("bench flight solves");
            state = mpc.model().step_state(&state, plan.command, [0.0; 3]);
            prev = plan.command;
        }
    }
    out
}

fn request(cfg: &ControlConfig, p: &(MpcState, [f64; 3], [f64; 3])) -> MpcRequest<'static> {
    MpcRequest {
        state: p.0,
        target_m: p.1,
        previous_command: p.2,
        subjects: &SUBJECTS,
        fence: cfg.geofence(),
        disturbance_m_s2: [0.0; 3],
        max_speed_m_s: cfg.mpc.max_speed_m_s,
    }
}

fn bench(c: &mut Criterion) {
    let cfg = ControlConfig::default();
    let problems = flight(&cfg);

    // Plain measuring loop: every problem of the flight, three times over.
    // The solver keeps no warm start, so the three solves of a problem do
    // the same work; the best of the three filters out preemption by other
    // processes on a shared machine, the raw samples include it.
    let mut mpc = Mpc::new(&cfg);
    mpc.set_solver_policy(SolverPolicy::ClarabelOnly);
    let reps = 3;
    let mut times_us: Vec<f64> = Vec::new();
    let mut best_us = vec![f64::INFINITY; problems.len()];
    let mut iterations: Vec<u32> = Vec::new();
    for _ in 0..reps {
        for (k, p) in problems.iter().enumerate() {
            let t0 = Instant::now();
            let plan = mpc.solve(&request(&cfg, p)).expect("solves");
            let us = t0.elapsed().as_secs_f64() * 1e6;
            times_us.push(us);
            best_us[k] = best_us[k].min(us);
            iterations.push(plan.solver.iterations());
        }
    }
    times_us.sort_by(f64::total_cmp);
    best_us.sort_by(f64::total_cmp);
    iterations.sort_unstable();
    let q = |v: &[f64], f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    println!(
        "mpc 20-step solve, clarabel only (reused solver, update_q/A/b, 3 subjects): n={} median {:.0} us, p99 {:.0} us, max {:.0} us; \
         per-problem best of {reps}: median {:.0} us, p99 {:.0} us; IPM iterations median {} max {}",
        times_us.len(),
        q(&times_us, 0.5),
        q(&times_us, 0.99),
        times_us[times_us.len() - 1],
        q(&best_us, 0.5),
        q(&best_us, 0.99),
        iterations[iterations.len() / 2],
        iterations[iterations.len() - 1]
    );
    let mut fast = Mpc::new(&cfg);
    let mut fast_times_us: Vec<f64> = Vec::new();
    let mut fast_best_us = vec![f64::INFINITY; problems.len()];
    let mut steps: Vec<u32> = Vec::new();
    let mut fast_solved = 0usize;
    for _ in 0..reps {
        for (k, p) in problems.iter().enumerate() {
            let t0 = Instant::now();
            let plan = fast.solve(&request(&cfg, p)).expect("solves");
            let us = t0.elapsed().as_secs_f64() * 1e6;
            fast_times_us.push(us);
            fast_best_us[k] = fast_best_us[k].min(us);
            if let MpcSolver::ActiveSet { iterations } = plan.solver {
                fast_solved += 1;
                steps.push(iterations);
            }
        }
    }
    fast_times_us.sort_by(f64::total_cmp);
    fast_best_us.sort_by(f64::total_cmp);
    steps.sort_unstable();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    println!(
        "mpc 20-step solve, default path (condensed active set, clarabel fallback): n={} mean {:.1} us, \
         median {:.1} us, p99 {:.1} us, max {:.0} us; per-problem best of {reps}: median {:.1} us, p99 {:.1} us; \
         fast path solved {}/{} ({:.1} %), active-set steps median {} max {}; clarabel mean {:.0} us",
        fast_times_us.len(),
        mean(&fast_times_us),
        q(&fast_times_us, 0.5),
        q(&fast_times_us, 0.99),
        fast_times_us[fast_times_us.len() - 1],
        q(&fast_best_us, 0.5),
        q(&fast_best_us, 0.99),
        fast_solved,
        fast_times_us.len(),
        100.0 * fast_solved as f64 / fast_times_us.len() as f64,
        steps.get(steps.len() / 2).copied().unwrap_or(0),
        steps.last().copied().unwrap_or(0),
        mean(&times_us)
    );
    let mut rebuild_us: Vec<f64> = problems
        .iter()
        .map(|p| {
            let t0 = Instant::now();
            let mut fresh = Mpc::new(&cfg);
            fresh.set_solver_policy(SolverPolicy::ClarabelOnly);
            black_box(fresh.solve(&request(&cfg, p)).expect("solves"));
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    rebuild_us.sort_by(f64::total_cmp);
    println!(
        "mpc 20-step build + solve, clarabel only (new solver every tick): n={} median {:.0} us, p99 {:.0} us",
        rebuild_us.len(),
        q(&rebuild_us, 0.5),
        q(&rebuild_us, 0.99)
    );

    let mut g = c.benchmark_group("control");
    g.sample_size(30);
    let mut i = 0;
    g.bench_function("mpc_solve_20_steps_reused", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(mpc.solve(&request(&cfg, &problems[i])).expect("solves"))
        })
    });
    g.bench_function("mpc_solve_20_steps_default_path", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            black_box(fast.solve(&request(&cfg, &problems[i])).expect("solves"))
        })
    });
    g.bench_function("mpc_build_and_solve_20_steps", |b| {
        b.iter(|| {
            i = (i + 1) % problems.len();
            let mut fresh = Mpc::new(&cfg);
            fresh.set_solver_policy(SolverPolicy::ClarabelOnly);
            black_box(fresh.solve(&request(&cfg, &problems[i])).expect("solves"))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
