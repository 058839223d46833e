//! Tests of the GP against independent dense computations (nalgebra, faer), finite
//! differences, and properties on random input.

use super::*;
use crate::fit::{lml_and_gradient, unpack};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

fn random_point(r: &mut ChaCha8Rng) -> [f64; 3] {
    let u: [f64; 3] = std::array::from_fn(|_| r.random());
    [-1.5 + 3.0 * u[0], -0.75 + 1.5 * u[1], 0.8 + u[2]]
}

fn test_fn(p: [f64; 3]) -> f64 {
    2.0 + (2.0 * p[0]).sin() + p[1] * p[1] - 0.5 * p[2]
}

/// A GP with `n` observations of `test_fn`; every third one with its own noise.
fn sample_gp(n: usize, prior: PriorMean, seed: u64) -> Gp {
    let kernel = RbfKernel {
        signal_variance: 1.7,
        length_scales_m: [0.6, 0.4, 0.5],
    };
    let mut gp = Gp::new(kernel, 0.01, prior).unwrap();
    let mut r = rng(seed);
    for i in 0..n {
        let x = random_point(&mut r);
        if i % 3 == 2 {
            gp.push_with_noise(x, test_fn(x), 0.05).unwrap();
        } else {
            gp.push(x, test_fn(x)).unwrap();
        }
    }
    gp
}

struct Dense {
    mean: Vec<f64>,
    var: Vec<f64>,
    lml: f64,
}

/// Textbook dense GP with nalgebra: K + diag σ², Cholesky, solves.
fn dense(gp: &Gp, xs: &[[f64; 3]]) -> Dense {
    let n = gp.len();
    let k = gp.kernel();
    let noise: Vec<f64> = gp.observation_noise().collect();
    let x = gp.inputs();
    let kmat = DMatrix::from_fn(n, n, |i, j| {
        k.eval(x[i], x[j]) + if i == j { noise[i] } else { 0.0 }
    });
    let chol = kmat.clone().cholesky().unwrap();
    let m = match gp.prior_mean() {
        PriorMean::Zero => 0.0,
        PriorMean::Constant(c) => c,
        PriorMean::SampleMean => gp.targets().iter().sum::<f64>() / n as f64,
    };
    let r = DVector::from_iterator(n, gp.targets().iter().map(|y| y - m));
    let alpha = chol.solve(&r);
    let mut mean = Vec::new();
    let mut var = Vec::new();
    for &p in xs {
        let ks = DVector::from_iterator(n, x.iter().map(|&xi| k.eval(xi, p)));
        mean.push(m + ks.dot(&alpha));
        var.push(k.signal_variance - ks.dot(&chol.solve(&ks)));
    }
    let log_det = kmat.determinant().ln();
    let lml =
        -0.5 * r.dot(&alpha) - 0.5 * log_det - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    Dense { mean, var, lml }
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-300)
}

#[test]
fn matches_dense_solve_after_incremental_pushes() {
    for prior in [
        PriorMean::Zero,
        PriorMean::Constant(1.5),
        PriorMean::SampleMean,
    ] {
        let gp = sample_gp(25, prior, 7);
        let mut r = rng(99);
        let xs: Vec<[f64; 3]> = (0..40).map(|_| random_point(&mut r)).collect();
        let d = dense(&gp, &xs);
        for (i, &p) in xs.iter().enumerate() {
            let pr = gp.predict(p);
            assert!(
                rel_close(pr.mean, d.mean[i], 1e-9),
                "{prior:?} mean {} vs {}",
                pr.mean,
                d.mean[i]
            );
            assert!(
                rel_close(pr.variance, d.var[i], 1e-9),
                "{prior:?} var {} vs {}",
                pr.variance,
                d.var[i]
            );
        }
        let lml = gp.log_marginal_likelihood();
        assert!(
            rel_close(lml, d.lml, 1e-9),
            "{prior:?} lml {lml} vs {}",
            d.lml
        );
    }
}

#[test]
fn interpolates_with_tiny_noise_and_recovers_prior_far_away() {
    let mut gp = Gp::new(
        RbfKernel::isotropic(2.0, 0.3),
        1e-10,
        PriorMean::Constant(5.0),
    )
    .unwrap();
    gp.push([0.0, 0.0, 1.0], 7.0).unwrap();
    gp.push([0.5, 0.0, 1.0], 3.0).unwrap();
    let p = gp.predict([0.0, 0.0, 1.0]);
    assert!((p.mean - 7.0).abs() < 1e-6 && p.variance < 1e-6, "{p:?}");
    let far = gp.predict([50.0, 0.0, 1.0]);
    assert_eq!(far.mean, 5.0);
    assert_eq!(far.variance, 2.0);
    // The variance sign of eq. (16): observing reduces the variance below σ_f².
    assert!(gp.predict([0.25, 0.0, 1.0]).variance < 2.0);
}

#[test]
fn incremental_cholesky_equals_batch_factorisation() {
    let gp = sample_gp(40, PriorMean::Zero, 3);
    let n = gp.len();
    let k = gp.kernel();
    let noise: Vec<f64> = gp.observation_noise().collect();
    let x = gp.inputs();
    let kmat = faer::Mat::<f64>::from_fn(n, n, |i, j| {
        k.eval(x[i], x[j]) + if i == j { noise[i] } else { 0.0 }
    });
    let batch = kmat.llt(faer::Side::Lower).unwrap();
    let lb = batch.L();
    let li = gp.cholesky_factor();
    for j in 0..n {
        for i in 0..n {
            let expect = if i >= j { lb[(i, j)] } else { 0.0 };
            assert!(
                (li[(i, j)] - expect).abs() < 1e-12,
                "L[{i},{j}] {} vs {expect}",
                li[(i, j)]
            );
        }
    }
    // Refactorising with the same hyperparameters reproduces the same factor.
    let mut again = gp.clone();
    again
        .set_hyperparameters(gp.kernel(), gp.noise_variance())
        .unwrap();
    assert_eq!(
        again.log_marginal_likelihood().to_bits(),
        gp.log_marginal_likelihood().to_bits()
    );
}

#[test]
fn predict_batch_equals_predict() {
    let mut r = rng(5);
    let xs: Vec<[f64; 3]> = (0..150).map(|_| random_point(&mut r)).collect();
    let mut out = vec![Prediction {
        mean: 9.0,
        variance: 9.0,
    }];
    for n in [0, 1, 13, 70] {
        let gp = sample_gp(n, PriorMean::SampleMean, 11);
        gp.predict_batch(&xs, &mut out);
        assert_eq!(out.len(), xs.len());
        for (p, &x) in out.iter().zip(&xs) {
            let q = gp.predict(x);
            assert!(rel_close(p.mean, q.mean, 1e-12), "n={n} {p:?} {q:?}");
            assert!(
                (p.variance - q.variance).abs() <= 1e-12 * gp.kernel().signal_variance,
                "n={n} {p:?} {q:?}"
            );
        }
    }
    let gp = sample_gp(5, PriorMean::Zero, 1);
    gp.predict_batch(&[], &mut out);
    assert!(out.is_empty());
}

#[test]
fn lml_from_factor_matches_dense_evaluator() {
    let gp = sample_gp(20, PriorMean::SampleMean, 2);
    let k = gp.kernel();
    let theta = [
        k.signal_variance.ln(),
        k.length_scales_m[0].ln(),
        k.length_scales_m[1].ln(),
        k.length_scales_m[2].ln(),
        gp.noise_variance().ln(),
    ];
    let (lml, _) = lml_and_gradient(&gp, &theta, false).unwrap();
    assert!(rel_close(lml, gp.log_marginal_likelihood(), 1e-10));
    assert_eq!(
        Gp::new(k, 0.1, PriorMean::Zero)
            .unwrap()
            .log_marginal_likelihood(),
        0.0
    );
}

#[test]
fn lml_gradient_matches_finite_differences() {
    let gp = sample_gp(18, PriorMean::SampleMean, 4);
    for (isotropic, theta) in [
        (false, vec![0.3, -0.7, -0.2, -1.1, -3.0]),
        (true, vec![-0.4, -0.5, -2.5]),
    ] {
        let (_, grad) = lml_and_gradient(&gp, &theta, isotropic).unwrap();
        for k in 0..theta.len() {
            let h = 1e-5;
            let mut tp = theta.clone();
            let mut tm = theta.clone();
            tp[k] += h;
            tm[k] -= h;
            let fd = (lml_and_gradient(&gp, &tp, isotropic).unwrap().0
                - lml_and_gradient(&gp, &tm, isotropic).unwrap().0)
                / (2.0 * h);
            assert!(
                (grad[k] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "iso={isotropic} k={k}: analytic {} fd {fd}",
                grad[k]
            );
        }
    }
}

fn in_bounds(v: f64, b: (f64, f64)) -> bool {
    v >= b.0 && v <= b.1
}

#[test]
fn fit_improves_lml_stays_in_bounds_and_is_deterministic() {
    for isotropic in [false, true] {
        let mut gp = sample_gp(30, PriorMean::SampleMean, 8);
        // Start far from a good fit, inside the bounds.
        gp.set_hyperparameters(RbfKernel::isotropic(20.0, 3.0), 1.0)
            .unwrap();
        let before = gp.log_marginal_likelihood();
        let bounds = HyperBounds {
            isotropic,
            ..HyperBounds::default()
        };
        let mut a = gp.clone();
        let rep = a.fit_hyperparameters(&bounds, 4, &mut rng(1)).unwrap();
        assert!(
            rep.log_marginal_likelihood > before + 1.0,
            "{before} -> {rep:?}"
        );
        assert_eq!(rep.log_marginal_likelihood, a.log_marginal_likelihood());
        assert_eq!(rep.kernel, a.kernel());
        assert!(in_bounds(
            rep.kernel.signal_variance,
            bounds.signal_variance
        ));
        assert!(
            rep.kernel
                .length_scales_m
                .iter()
                .all(|&l| in_bounds(l, bounds.length_scale_m))
        );
        assert!(in_bounds(rep.noise_variance, bounds.noise_variance));
        if isotropic {
            let l = rep.kernel.length_scales_m;
            assert!(l[0] == l[1] && l[1] == l[2]);
        }
        // The fitted model still predicts the data well.
        let x = gp.inputs()[3];
        assert!((a.predict(x).mean - test_fn(x)).abs() < 0.2);
        // Same seed, same start: bit-identical result.
        let mut b = gp.clone();
        let rep_b = b.fit_hyperparameters(&bounds, 4, &mut rng(1)).unwrap();
        assert_eq!(
            rep_b.log_marginal_likelihood.to_bits(),
            rep.log_marginal_likelihood.to_bits()
        );
        assert_eq!(rep_b.kernel, rep.kernel);
        assert_eq!(rep_b.evaluations, rep.evaluations);
    }
}

#[test]
fn fit_from_good_start_never_worsens() {
    let mut gp = sample_gp(20, PriorMean::Zero, 12);
    let bounds = HyperBounds::default();
    gp.fit_hyperparameters(&bounds, 1, &mut rng(0)).unwrap();
    let first = gp.log_marginal_likelihood();
    // Refitting from the optimum (start 0) cannot lose likelihood.
    let rep = gp.fit_hyperparameters(&bounds, 3, &mut rng(2)).unwrap();
    assert!(rep.log_marginal_likelihood >= first - 1e-9 * first.abs());
}

#[test]
fn fit_keeps_per_observation_noise() {
    let mut gp = Gp::new(RbfKernel::isotropic(1.0, 0.5), 0.1, PriorMean::Zero).unwrap();
    gp.push_with_noise([0.0, 0.0, 1.0], 1.0, 0.3).unwrap();
    gp.push([1.0, 0.0, 1.0], 2.0).unwrap();
    gp.push([0.0, 0.5, 1.2], 0.5).unwrap();
    gp.fit_hyperparameters(&HyperBounds::default(), 2, &mut rng(3))
        .unwrap();
    let noise: Vec<f64> = gp.observation_noise().collect();
    assert_eq!(noise[0], 0.3);
    assert_eq!(noise[1], gp.noise_variance());
}

#[test]
fn bad_input_is_a_typed_error_naming_the_field() {
    let k = RbfKernel::isotropic(1.0, 0.5);
    let mut gp = Gp::new(k, 0.0, PriorMean::Zero).unwrap();
    let e = gp.push([0.0, f64::NAN, 1.0], 1.0).unwrap_err();
    assert!(e.to_string().contains("x[1]"), "{e}");
    let e = gp.push([0.0, 0.0, 1.0], f64::INFINITY).unwrap_err();
    assert!(e.to_string().contains("y "), "{e}");
    let e = gp.push_with_noise([0.0; 3], 1.0, -1.0).unwrap_err();
    assert!(e.to_string().contains("noise_variance"), "{e}");
    assert!(gp.is_empty());
    let e = Gp::new(RbfKernel::isotropic(-1.0, 0.5), 0.1, PriorMean::Zero).unwrap_err();
    assert!(e.to_string().contains("signal_variance"), "{e}");
    let e = Gp::new(
        RbfKernel {
            signal_variance: 1.0,
            length_scales_m: [1.0, 0.0, 1.0],
        },
        0.1,
        PriorMean::Zero,
    )
    .unwrap_err();
    assert!(e.to_string().contains("length_scales_m[1]"), "{e}");
    let e = Gp::new(k, f64::NAN, PriorMean::Zero).unwrap_err();
    assert!(e.to_string().contains("noise_variance"), "{e}");
    let e = Gp::new(k, 0.1, PriorMean::Constant(f64::NAN)).unwrap_err();
    assert!(e.to_string().contains("prior_mean"), "{e}");

    // A duplicate with zero noise: typed error, model unchanged.
    gp.push([0.1, 0.2, 1.0], 1.0).unwrap();
    let before = gp.predict([0.3, 0.2, 1.0]);
    let e = gp.push([0.1, 0.2, 1.0], 2.0).unwrap_err();
    assert!(
        matches!(e, GpError::NotPositiveDefinite { index: 1, .. }),
        "{e}"
    );
    assert_eq!(gp.len(), 1);
    assert_eq!(gp.predict([0.3, 0.2, 1.0]), before);
    // With noise the duplicate is fine.
    gp.push_with_noise([0.1, 0.2, 1.0], 2.0, 0.01).unwrap();

    let mut empty = Gp::new(k, 0.1, PriorMean::Zero).unwrap();
    assert_eq!(
        empty.fit_hyperparameters(&HyperBounds::default(), 2, &mut rng(0)),
        Err(GpError::NoData)
    );
    let bad = HyperBounds {
        length_scale_m: (1.0, 0.5),
        ..HyperBounds::default()
    };
    let e = gp.fit_hyperparameters(&bad, 2, &mut rng(0)).unwrap_err();
    assert!(e.to_string().contains("length_scale_m"), "{e}");
    let e = gp
        .fit_hyperparameters(&HyperBounds::default(), 0, &mut rng(0))
        .unwrap_err();
    assert!(e.to_string().contains("starts"), "{e}");
    let parsed: Result<HyperBounds, _> = serde_json::from_str(r#"{"isotropic": true, "extra": 1}"#);
    assert!(parsed.is_err());
}

#[test]
fn unpack_inverts_pack_layout() {
    let (k, n) = unpack(
        &[0.0, 1.0_f64.ln(), 2.0_f64.ln(), 3.0_f64.ln(), 0.5_f64.ln()],
        false,
    );
    assert_eq!(k.signal_variance, 1.0);
    assert!((k.length_scales_m[2] - 3.0).abs() < 1e-15 && (n - 0.5).abs() < 1e-15);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn random_finite_input_gives_finite_bounded_predictions(
        points in prop::collection::vec(
            (prop::array::uniform3(-5.0f64..5.0), -100.0f64..100.0, 1e-6f64..1.0), 0..25),
        queries in prop::collection::vec(prop::array::uniform3(-10.0f64..10.0), 1..20),
        sf2 in 1e-3f64..1e3,
        ls in prop::array::uniform3(1e-2f64..10.0),
        noise in 0.0f64..1.0,
        prior in prop_oneof![Just(PriorMean::Zero), Just(PriorMean::SampleMean), (-10.0f64..10.0).prop_map(PriorMean::Constant)],
    ) {
        let kernel = RbfKernel { signal_variance: sf2, length_scales_m: ls };
        let mut gp = Gp::new(kernel, noise, prior).unwrap();
        for &(x, y, nv) in &points {
            // Rejection (near-duplicates with tiny noise) is allowed; a panic or NaN is not.
            let _ = if nv < 1e-3 { gp.push(x, y) } else { gp.push_with_noise(x, y, nv) };
        }
        let mut out = Vec::new();
        gp.predict_batch(&queries, &mut out);
        for (p, &q) in out.iter().zip(&queries) {
            let single = gp.predict(q);
            for pr in [*p, single] {
                prop_assert!(pr.mean.is_finite());
                prop_assert!(pr.variance.is_finite());
                prop_assert!(pr.variance >= 0.0 && pr.variance <= sf2 * (1.0 + 1e-12));
            }
        }
        prop_assert!(gp.log_marginal_likelihood().is_finite());
    }
}

#[test]
fn one_observation_by_hand() {
    // n = 1: μ = m + k*(y − m)/(σ_f² + σ_n²), σ² = σ_f² − k*²/(σ_f² + σ_n²).
    let kernel = RbfKernel {
        signal_variance: 2.0,
        length_scales_m: [0.5, 1.0, 2.0],
    };
    let mut gp = Gp::new(kernel, 0.5, PriorMean::Constant(1.0)).unwrap();
    gp.push([0.0, 0.0, 1.0], 3.0).unwrap();
    // d² = (0.5/0.5)² + (1/1)² + (0/2)² = 2 → k* = 2 e⁻¹.
    let ks = 2.0 * (-1.0f64).exp();
    let p = gp.predict([0.5, 1.0, 1.0]);
    assert!((p.mean - (1.0 + ks * 2.0 / 2.5)).abs() < 1e-14, "{p:?}");
    assert!((p.variance - (2.0 - ks * ks / 2.5)).abs() < 1e-14, "{p:?}");
    let lml = -0.5 * 4.0 / 2.5 - 0.5 * 2.5f64.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln();
    assert!((gp.log_marginal_likelihood() - lml).abs() < 1e-14);
}

#[test]
fn non_finite_query_points_give_nan_and_leave_others_alone() {
    let gp = sample_gp(10, PriorMean::Zero, 6);
    let xs = [
        [0.1, 0.2, 1.0],
        [f64::NAN, 0.0, 1.0],
        [0.3, f64::INFINITY, 1.2],
        [-0.4, 0.1, 1.5],
    ];
    let mut out = Vec::new();
    gp.predict_batch(&xs, &mut out);
    assert!(out[1].mean.is_nan() && out[1].variance.is_nan());
    assert!(out[2].mean.is_nan() && out[2].variance.is_nan());
    for i in [0, 3] {
        let q = gp.predict(xs[i]);
        assert!(
            rel_close(out[i].mean, q.mean, 1e-12) && rel_close(out[i].variance, q.variance, 1e-12)
        );
    }
    assert!(gp.predict(xs[1]).mean.is_nan());
    let empty = Gp::new(gp.kernel(), 0.1, PriorMean::Zero).unwrap();
    empty.predict_batch(&xs, &mut out);
    assert!(out[1].mean.is_nan() && out[0].variance == gp.kernel().signal_variance);
}

#[test]
fn cached_predictions_track_pushes_refits_and_other_models() {
    let mut r = rng(21);
    let points: Vec<[f64; 3]> = (0..90).map(|_| random_point(&mut r)).collect();
    let mut cache = CachedPredictions::new(points.clone()).unwrap();
    let mut gp = Gp::new(RbfKernel::isotropic(1.3, 0.5), 0.02, PriorMean::SampleMean).unwrap();
    let (mut got, mut want) = (Vec::new(), Vec::new());
    let check = |got: &[Prediction], want: &[Prediction]| {
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g.mean - w.mean).abs() <= 1e-10 * (1.0 + w.mean.abs()),
                "{g:?} {w:?}"
            );
            assert!((g.variance - w.variance).abs() <= 1e-10, "{g:?} {w:?}");
        }
        assert_eq!(got.len(), want.len());
    };
    // Empty model, then one push at a time (the incremental path).
    for i in 0..25 {
        cache.predict_all(&gp, &mut got);
        gp.predict_batch(&points, &mut want);
        check(&got, &want);
        let x = random_point(&mut r);
        if i % 4 == 3 {
            gp.push_with_noise(x, test_fn(x), 0.1).unwrap();
        } else {
            gp.push(x, test_fn(x)).unwrap();
        }
    }
    // Several pushes between syncs.
    for _ in 0..3 {
        let x = random_point(&mut r);
        gp.push(x, test_fn(x)).unwrap();
    }
    cache.predict_all(&gp, &mut got);
    gp.predict_batch(&points, &mut want);
    check(&got, &want);
    // A refit changes the factor: the cache rebuilds.
    gp.fit_hyperparameters(&HyperBounds::default(), 2, &mut rng(4))
        .unwrap();
    cache.predict_all(&gp, &mut got);
    gp.predict_batch(&points, &mut want);
    check(&got, &want);
    // A different model with the same inputs but other targets: rebuilds too.
    let mut other = Gp::new(gp.kernel(), gp.noise_variance(), PriorMean::SampleMean).unwrap();
    let noise: Vec<f64> = gp.observation_noise().collect();
    for (i, &x) in gp.inputs().iter().enumerate() {
        other.push_with_noise(x, -test_fn(x), noise[i]).unwrap();
    }
    cache.predict_all(&other, &mut got);
    other.predict_batch(&points, &mut want);
    check(&got, &want);
    assert_eq!(cache.points(), &points[..]);
    // A clone with reserved room continues incrementally and still agrees.
    let mut clone = cache.clone();
    clone.reserve(2);
    let x = random_point(&mut r);
    other.push(x, 0.5).unwrap();
    clone.predict_all(&other, &mut got);
    other.predict_batch(&points, &mut want);
    check(&got, &want);
    let e = CachedPredictions::new(vec![[0.0; 3], [0.0, f64::NAN, 0.0]]).unwrap_err();
    assert!(e.to_string().contains("points[1][1]"), "{e}");
}

#[test]
fn leave_one_out_equals_the_model_without_that_observation() {
    let gp = sample_gp(12, PriorMean::Constant(1.5), 21);
    let loo = gp.leave_one_out();
    assert_eq!(loo.len(), gp.len());
    let noise: Vec<f64> = gp.observation_noise().collect();
    for i in 0..gp.len() {
        let mut without = Gp::new(gp.kernel(), gp.noise_variance(), gp.prior_mean()).unwrap();
        for j in (0..gp.len()).filter(|&j| j != i) {
            without
                .push_with_noise(gp.inputs()[j], gp.targets()[j], noise[j])
                .unwrap();
        }
        let p = without.predict(gp.inputs()[i]);
        assert!(
            rel_close(loo[i].mean, p.mean, 1e-8),
            "{i}: {loo:?} vs {p:?}"
        );
        assert!(
            rel_close(loo[i].variance, p.variance + noise[i], 1e-8),
            "{i}: {} vs {}",
            loo[i].variance,
            p.variance + noise[i]
        );
    }
    assert!(
        Gp::new(gp.kernel(), 0.01, PriorMean::Zero)
            .unwrap()
            .leave_one_out()
            .is_empty()
    );
}
