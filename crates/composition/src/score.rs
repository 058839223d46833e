//! D^c of one frame: detection boxes → subject Gaussians → (VB clustering when
//! there are many subjects) → mixture P → KL(P‖Q) to the reference Q, plus a
//! penalty for subjects lost at the frame edges.
//!
//! Contract: `score_frame` is a pure, deterministic function (VB is seeded by
//! `ScoreConfig::vb_seed`); it returns a finite `dc` for every valid input or a
//! typed error naming the offending field; it never panics. The mapping and
//! the penalty are documented in docs/composition.md:
//!
//! * box (u0, v0, u1, v1), clipped to the frame → mean at its centre,
//!   Σ = diag((w / 2s)², (h / 2s)²) with s = `sigmas_per_half_extent`
//!   (default 2: the box edges sit at ±2σ);
//! * lost fraction ℓ_i = max(1 − visible area / box area, `edge_touch_loss` if
//!   the visible box lies within `edge_margin_px` of a frame border), 1 for a
//!   box with nothing usable inside the frame;
//! * penalty = `lost_subject_penalty` · (Σ_i ℓ_i + max(0, expected − boxes));
//! * each vanished subject (no visible part, or expected without a box) also
//!   joins P as a phantom: the mean subject Gaussian at the frame corner
//!   farthest from the reference's centre, so that losing a badly placed
//!   subject cannot lower the KL term;
//! * D^c = KL(P‖Q) + penalty; with no visible subject, D^c = penalty alone
//!   (or `NoSubjects` when that is 0).

use nalgebra::{Matrix2, Vector2};

use crate::error::{CompositionError, finite, in_range};
use crate::gaussian::{Gaussian2, Gmm2, ImageSize, MAX_ABS_COORD_PX, PixelBox};
use crate::kl::{KlMethod, kl_divergence};
use crate::reference::Reference;
use crate::vb::{VbOptions, fit_vb_gmm};

/// How subjects are weighted in the mixture P.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoxWeighting {
    /// Every subject weighs the same.
    #[default]
    Equal,
    /// Weight ∝ visible box area (floored at 1e-9 of the largest, so that no
    /// weight vanishes).
    Area,
}

/// Everything `score_frame` needs besides the boxes, image and reference.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScoreConfig {
    /// Box half-extent in standard deviations: w/2 = s·σ_u (default 2.0).
    pub sigmas_per_half_extent: f64,
    pub weighting: BoxWeighting,
    pub kl: KlMethod,
    /// VB clustering runs from this many visible subjects on (default 4, the paper's).
    pub vb_min_subjects: usize,
    /// Seed of the VB initialisation.
    pub vb_seed: u64,
    /// VB options; `vb.prior.cov0_px2 = None` means: the mean subject
    /// covariance scaled by `vb_cluster_scale`².
    pub vb: VbOptions,
    /// A-priori cluster spread in subject standard deviations (default 2: a
    /// cluster is expected to spread like one box, ±2σ of a subject).
    pub vb_cluster_scale: f64,
    /// Subjects known to be in the scene; the ones without a box are lost.
    pub expected_subjects: Option<usize>,
    /// A visible box closer than this to a frame border counts as cut by it.
    pub edge_margin_px: f64,
    /// Lost fraction assumed for a box touching the border (its true extent is unknown).
    pub edge_touch_loss: f64,
    /// Penalty in nats per whole lost subject.
    pub lost_subject_penalty: f64,
    /// Smallest accepted box side, px; smaller boxes are degenerate.
    pub min_box_size_px: f64,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        Self {
            sigmas_per_half_extent: 2.0,
            weighting: BoxWeighting::Equal,
            kl: KlMethod::Variational,
            vb_min_subjects: 4,
            vb_seed: 0,
            vb: VbOptions::default(),
            vb_cluster_scale: 2.0,
            expected_subjects: None,
            edge_margin_px: 1.0,
            edge_touch_loss: 0.5,
            lost_subject_penalty: 4.0,
            min_box_size_px: 1.0,
        }
    }
}

impl ScoreConfig {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), CompositionError> {
        in_range(
            || "sigmas_per_half_extent".into(),
            self.sigmas_per_half_extent,
            0.5,
            10.0,
        )?;
        in_range(|| "edge_margin_px".into(), self.edge_margin_px, 0.0, 1e6)?;
        in_range(|| "edge_touch_loss".into(), self.edge_touch_loss, 0.0, 1.0)?;
        in_range(
            || "lost_subject_penalty".into(),
            self.lost_subject_penalty,
            0.0,
            1e6,
        )?;
        in_range(|| "min_box_size_px".into(), self.min_box_size_px, 0.1, 1e6)?;
        in_range(
            || "vb_cluster_scale".into(),
            self.vb_cluster_scale,
            0.1,
            100.0,
        )?;
        if let Some(n) = self.expected_subjects
            && n > 1_000_000
        {
            return Err(CompositionError::InvalidParameter {
                field: "expected_subjects".into(),
                reason: format!("{n} is above 1000000"),
            });
        }
        self.kl.validate()
    }
}

/// The score of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameScore {
    /// D^c = kl + edge_penalty.
    pub dc: f64,
    /// KL(P‖Q) by the configured method (0 when no subject is visible).
    pub kl: f64,
    /// The lost-subject penalty, nats.
    pub edge_penalty: f64,
    /// Lost subjects counted by the penalty: Σ ℓ_i + missing ones.
    pub lost_subjects: f64,
    /// P, the subject mixture scored (after VB when used; empty when no subject is visible).
    pub mixture: Gmm2,
    /// True when VB clustering built the mixture.
    pub used_vb: bool,
    /// Boxes with a usable part inside the frame.
    pub subjects_seen: usize,
    /// Vanished subjects (boxes wholly outside, expected ones without a box)
    /// scored as phantom components: the last `phantom_subjects` components of `mixture`.
    pub phantom_subjects: usize,
}

/// One box after validation and clipping.
struct Subject {
    mean: Vector2<f64>,
    cov: Matrix2<f64>,
    area_px2: f64,
}

/// The subjects of one frame, fitted: what `score_frame` compares with the reference.
struct Fitted {
    subjects: Vec<Subject>,
    weights: Vec<f64>,
    /// P's components (after VB when used), phantoms not yet added.
    components: Vec<Gaussian2>,
    used_vb: bool,
    /// Σ ℓ_i + missing subjects.
    lost: f64,
    /// Boxes wholly outside plus expected subjects without a box.
    vanished: usize,
}

fn fit_subjects(
    boxes: &[PixelBox],
    image: ImageSize,
    config: &ScoreConfig,
) -> Result<Fitted, CompositionError> {
    image.validate()?;
    config.validate()?;
    let mut subjects = Vec::with_capacity(boxes.len());
    let mut lost = 0.0;
    // Subjects with no visible part: boxes wholly outside, and expected ones without a box.
    let mut vanished = 0;
    for (i, b) in boxes.iter().enumerate() {
        let (subject, loss) = clip_box(i, b, image, config)?;
        lost += loss;
        match subject {
            Some(s) => subjects.push(s),
            None => vanished += 1,
        }
    }
    if let Some(expected) = config.expected_subjects {
        let missing = expected.saturating_sub(boxes.len());
        lost += missing as f64;
        vanished += missing;
    }
    let weights = subject_weights(&subjects, config.weighting);
    let used_vb = !subjects.is_empty() && subjects.len() >= config.vb_min_subjects.max(1);
    let components = if used_vb {
        clustered(&subjects, &weights, config)?
    } else {
        subjects
            .iter()
            .zip(&weights)
            .map(|(s, w)| to_gaussian(*w, &s.mean, &s.cov))
            .collect()
    };
    Ok(Fitted {
        subjects,
        weights,
        components,
        used_vb,
        lost,
        vanished,
    })
}

/// The subject mixture P of a frame's visible boxes, as `score_frame` fits
/// it (VB for `vb_min_subjects` or more), normalised to the frame: the
/// composition of a photo, usable as the reference to fly for.
/// Errors with `NoSubjects` when no box has a visible part.
pub fn reference_from_boxes(
    name: &str,
    boxes: &[PixelBox],
    image: ImageSize,
    config: &ScoreConfig,
) -> Result<Reference, CompositionError> {
    let fitted = fit_subjects(boxes, image, config)?;
    if fitted.components.is_empty() {
        return Err(CompositionError::NoSubjects);
    }
    let mixture = Gmm2::new_named(fitted.components, "subject mixture")?;
    Reference::from_pixels(name, &mixture, image)
}

/// Scores `boxes` of an image of size `image` against `reference`.
pub fn score_frame(
    boxes: &[PixelBox],
    image: ImageSize,
    reference: &Reference,
    config: &ScoreConfig,
) -> Result<FrameScore, CompositionError> {
    let Fitted {
        subjects,
        weights,
        mut components,
        used_vb,
        lost,
        vanished,
    } = fit_subjects(boxes, image, config)?;
    let edge_penalty = config.lost_subject_penalty * lost;
    let subjects_seen = subjects.len();
    if subjects.is_empty() {
        if lost > 0.0 {
            return Ok(FrameScore {
                dc: edge_penalty,
                kl: 0.0,
                edge_penalty,
                lost_subjects: lost,
                mixture: Gmm2::empty(),
                used_vb: false,
                subjects_seen,
                phantom_subjects: 0,
            });
        }
        return Err(CompositionError::NoSubjects);
    }
    let q = reference.to_pixels(image)?;
    if vanished > 0 {
        let phantom = to_gaussian(
            weights.iter().sum::<f64>() / weights.len() as f64,
            &worst_corner(&q, image),
            &mean_covariance(&subjects),
        );
        components.extend(std::iter::repeat_n(phantom, vanished));
    }
    let mixture = Gmm2::new_named(components, "subject mixture")?;
    let kl = kl_divergence(&mixture, &q, &config.kl)?;
    let dc = finite(|| "dc".into(), kl + edge_penalty)?;
    Ok(FrameScore {
        dc,
        kl,
        edge_penalty,
        lost_subjects: lost,
        mixture,
        used_vb,
        subjects_seen,
        phantom_subjects: vanished,
    })
}

/// The frame corner farthest from the reference's weighted mean: a vanished
/// subject is scored as if it stood there, at least as far from the reference's
/// centre as any point of the frame.
fn worst_corner(q: &Gmm2, image: ImageSize) -> Vector2<f64> {
    let centre = q
        .components()
        .iter()
        .map(|g| Vector2::new(g.mean_px[0], g.mean_px[1]) * g.weight)
        .sum::<Vector2<f64>>();
    let (w, h) = (image.width_px, image.height_px);
    [
        Vector2::new(0.0, 0.0),
        Vector2::new(w, 0.0),
        Vector2::new(0.0, h),
        Vector2::new(w, h),
    ]
    .into_iter()
    .fold(Vector2::new(0.0, 0.0), |best, corner| {
        if (corner - centre).norm_squared() > (best - centre).norm_squared() {
            corner
        } else {
            best
        }
    })
}

/// The mean of the subjects' covariances.
fn mean_covariance(subjects: &[Subject]) -> Matrix2<f64> {
    subjects.iter().map(|s| s.cov).sum::<Matrix2<f64>>() / subjects.len().max(1) as f64
}

/// Validates box `i`, clips it to the frame and returns its Gaussian (if a
/// usable part is visible) with its lost fraction ℓ_i.
fn clip_box(
    i: usize,
    b: &PixelBox,
    image: ImageSize,
    config: &ScoreConfig,
) -> Result<(Option<Subject>, f64), CompositionError> {
    let field = |what: &str| format!("boxes[{i}].{what}");
    for (value, name) in [
        (b.u0_px, "u0_px"),
        (b.v0_px, "v0_px"),
        (b.u1_px, "u1_px"),
        (b.v1_px, "v1_px"),
    ] {
        in_range(|| field(name), value, -MAX_ABS_COORD_PX, MAX_ABS_COORD_PX)?;
    }
    for (extent, name) in [(b.width_px(), "width"), (b.height_px(), "height")] {
        if extent < 0.0 {
            return Err(CompositionError::NegativeSize {
                field: field(name),
                value: extent,
            });
        }
        if extent < config.min_box_size_px {
            return Err(CompositionError::DegenerateBox {
                field: field(name),
                value: extent,
                min: config.min_box_size_px,
            });
        }
    }
    let u0 = b.u0_px.clamp(0.0, image.width_px);
    let u1 = b.u1_px.clamp(0.0, image.width_px);
    let v0 = b.v0_px.clamp(0.0, image.height_px);
    let v1 = b.v1_px.clamp(0.0, image.height_px);
    let (w, h) = (u1 - u0, v1 - v0);
    if w < config.min_box_size_px || h < config.min_box_size_px {
        // Nothing usable inside the frame: the whole subject is lost.
        return Ok((None, 1.0));
    }
    let area = w * h;
    let outside = 1.0 - area / (b.width_px() * b.height_px());
    let m = config.edge_margin_px;
    let touches = u0 <= m || v0 <= m || u1 >= image.width_px - m || v1 >= image.height_px - m;
    let touch_loss = if touches { config.edge_touch_loss } else { 0.0 };
    let s2 = 2.0 * config.sigmas_per_half_extent;
    let subject = Subject {
        mean: Vector2::new(0.5 * (u0 + u1), 0.5 * (v0 + v1)),
        cov: Matrix2::new((w / s2).powi(2), 0.0, 0.0, (h / s2).powi(2)),
        area_px2: area,
    };
    Ok((Some(subject), outside.max(touch_loss).clamp(0.0, 1.0)))
}

fn subject_weights(subjects: &[Subject], weighting: BoxWeighting) -> Vec<f64> {
    match weighting {
        BoxWeighting::Equal => vec![1.0; subjects.len()],
        BoxWeighting::Area => {
            let largest = subjects.iter().map(|s| s.area_px2).fold(0.0, f64::max);
            subjects
                .iter()
                .map(|s| (s.area_px2 / largest).max(1e-9))
                .collect()
        }
    }
}

/// VB on the subject centres, then per cluster k the moment-matched Gaussian of
/// its members (responsibility × subject weight):
/// W_k = Σ r_nk w_n, μ_k = Σ r_nk w_n μ_n / W_k,
/// Σ_k = Σ r_nk w_n (Σ_n + (μ_n − μ_k)(μ_n − μ_k)ᵀ) / W_k.
fn clustered(
    subjects: &[Subject],
    weights: &[f64],
    config: &ScoreConfig,
) -> Result<Vec<Gaussian2>, CompositionError> {
    let centres: Vec<[f64; 2]> = subjects.iter().map(|s| [s.mean[0], s.mean[1]]).collect();
    let mut options = config.vb;
    if options.prior.cov0_px2.is_none() {
        let scale2 = config.vb_cluster_scale * config.vb_cluster_scale;
        let mean_cov = mean_covariance(subjects) * scale2;
        options.prior.cov0_px2 = Some([
            [mean_cov[(0, 0)], mean_cov[(0, 1)]],
            [mean_cov[(1, 0)], mean_cov[(1, 1)]],
        ]);
    }
    let fit = fit_vb_gmm(&centres, &options, config.vb_seed)?;
    let total_weight: f64 = weights.iter().sum();
    let mut components = Vec::with_capacity(fit.components.len());
    for k in 0..fit.components.len() {
        let mut w_k = 0.0;
        let mut mean = Vector2::zeros();
        for ((s, w), r) in subjects.iter().zip(weights).zip(&fit.responsibilities) {
            w_k += r[k] * w;
            mean += s.mean * (r[k] * w);
        }
        // A cluster holding a negligible share of the weight adds nothing to P.
        if w_k < 1e-9 * total_weight {
            continue;
        }
        mean /= w_k;
        let mut cov = Matrix2::zeros();
        for ((s, w), r) in subjects.iter().zip(weights).zip(&fit.responsibilities) {
            let d = s.mean - mean;
            cov += (s.cov + d * d.transpose()) * (r[k] * w);
        }
        cov /= w_k;
        components.push(to_gaussian(w_k, &mean, &cov));
    }
    Ok(components)
}

fn to_gaussian(weight: f64, mean: &Vector2<f64>, cov: &Matrix2<f64>) -> Gaussian2 {
    Gaussian2 {
        weight,
        mean_px: [mean[0], mean[1]],
        // Symmetric by construction; copy one off-diagonal term to keep it exactly so.
        cov_px2: [[cov[(0, 0)], cov[(0, 1)]], [cov[(0, 1)], cov[(1, 1)]]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const IMAGE: ImageSize = ImageSize {
        width_px: 1200.0,
        height_px: 900.0,
    };

    fn bx(u0: f64, v0: f64, u1: f64, v1: f64) -> PixelBox {
        PixelBox {
            u0_px: u0,
            v0_px: v0,
            u1_px: u1,
            v1_px: v1,
        }
    }

    fn thirds() -> Reference {
        Reference::preset("rule-of-thirds-2").unwrap()
    }

    /// A box whose Gaussian is exactly the rule-of-thirds component at (fx, 2/3).
    fn box_on_thirds(fx: f64) -> PixelBox {
        // σ_u = 0.04·1200 = 48 px → w = 4σ = 192; σ_v = 0.125·900 = 112.5 → h = 450.
        let (cu, cv) = (fx * 1200.0, 600.0);
        bx(cu - 96.0, cv - 225.0, cu + 96.0, cv + 225.0)
    }

    #[test]
    fn box_maps_to_gaussian_with_edges_at_two_sigma() {
        let score = score_frame(
            &[bx(100.0, 200.0, 180.0, 400.0)],
            IMAGE,
            &thirds(),
            &ScoreConfig::default(),
        )
        .unwrap();
        let g = score.mixture.components()[0];
        assert_eq!(g.mean_px, [140.0, 300.0]);
        assert_eq!(g.cov_px2, [[400.0, 0.0], [0.0, 2500.0]]);
        assert_eq!(score.edge_penalty, 0.0);
        assert!(!score.used_vb);
    }

    #[test]
    fn perfect_composition_scores_zero() {
        let boxes = [box_on_thirds(1.0 / 3.0), box_on_thirds(2.0 / 3.0)];
        let s = score_frame(&boxes, IMAGE, &thirds(), &ScoreConfig::default()).unwrap();
        assert!(s.dc.abs() < 1e-9, "{}", s.dc);
        // Moving one subject off its third point makes it worse.
        let moved = [box_on_thirds(1.0 / 3.0), box_on_thirds(0.55)];
        let worse = score_frame(&moved, IMAGE, &thirds(), &ScoreConfig::default()).unwrap();
        assert!(worse.dc > 0.5, "{}", worse.dc);
    }

    #[test]
    fn single_subject_against_single_reference_is_the_closed_form() {
        let centred = Reference::preset("centred").unwrap();
        let b = bx(500.0, 300.0, 700.0, 700.0);
        let s = score_frame(&[b], IMAGE, &centred, &ScoreConfig::default()).unwrap();
        // P = N((600, 500), diag(50², 100²)); Q = N((600, 450), diag(72², 135²)).
        let (pa, pc, qa, qc) = (2500.0f64, 10000.0f64, 72.0f64 * 72.0, 135.0f64 * 135.0);
        let expected = 0.5 * (pa / qa + pc / qc + 2500.0 / qc - 2.0 + (qa * qc / (pa * pc)).ln());
        assert!((s.kl - expected).abs() < 1e-9, "{} vs {expected}", s.kl);
    }

    #[test]
    fn cutting_subjects_out_never_helps() {
        let config = ScoreConfig {
            expected_subjects: Some(2),
            ..ScoreConfig::default()
        };
        let inside = [box_on_thirds(1.0 / 3.0), bx(1000.0, 375.0, 1150.0, 825.0)];
        let full = score_frame(&inside, IMAGE, &thirds(), &config).unwrap();
        // The same second subject half outside the right border.
        let cut = [box_on_thirds(1.0 / 3.0), bx(1125.0, 375.0, 1275.0, 825.0)];
        let clipped = score_frame(&cut, IMAGE, &thirds(), &config).unwrap();
        assert!(clipped.edge_penalty > 0.0);
        assert!((clipped.lost_subjects - 0.5).abs() < 1e-12);
        // A detector that lost it completely.
        let gone = score_frame(&inside[..1], IMAGE, &thirds(), &config).unwrap();
        assert!((gone.lost_subjects - 1.0).abs() < 1e-12);
        assert_eq!((gone.phantom_subjects, gone.mixture.len()), (1, 2));
        // Reference centre (600, 600): the farthest corner is the top-left one.
        assert_eq!(gone.mixture.components()[1].mean_px, [0.0, 0.0]);
        assert!(full.dc < clipped.dc, "{} vs {}", full.dc, clipped.dc);
        assert!(full.dc < gone.dc, "{} vs {}", full.dc, gone.dc);
        // A detector's clipped box, ending at the border: assumed half lost.
        let touching = [box_on_thirds(1.0 / 3.0), bx(1125.0, 375.0, 1200.0, 825.0)];
        let t = score_frame(&touching, IMAGE, &thirds(), &config).unwrap();
        assert!((t.lost_subjects - 0.5).abs() < 1e-12);
        assert!((t.edge_penalty - 2.0).abs() < 1e-12);
    }

    #[test]
    fn empty_frames() {
        let e = score_frame(&[], IMAGE, &thirds(), &ScoreConfig::default()).unwrap_err();
        assert_eq!(e, CompositionError::NoSubjects);
        let config = ScoreConfig {
            expected_subjects: Some(3),
            ..ScoreConfig::default()
        };
        let s = score_frame(&[], IMAGE, &thirds(), &config).unwrap();
        assert_eq!(s.dc, 12.0);
        assert_eq!(s.kl, 0.0);
        assert!(s.mixture.is_empty());
        // A box entirely outside the frame is a lost subject.
        let outside = [bx(-300.0, 10.0, -100.0, 200.0)];
        let s = score_frame(&outside, IMAGE, &thirds(), &ScoreConfig::default()).unwrap();
        assert_eq!((s.dc, s.subjects_seen), (4.0, 0));
    }

    #[test]
    fn bad_boxes_name_the_field() {
        let config = ScoreConfig::default();
        let run = |b: PixelBox| score_frame(&[box_on_thirds(0.5), b], IMAGE, &thirds(), &config);
        let e = run(bx(f64::NAN, 0.0, 10.0, 10.0)).unwrap_err();
        assert!(e.to_string().contains("boxes[1].u0_px"), "{e}");
        let e = run(bx(0.0, 0.0, 10.0, f64::INFINITY)).unwrap_err();
        assert!(e.to_string().contains("boxes[1].v1_px"), "{e}");
        let e = run(bx(50.0, 0.0, 10.0, 10.0)).unwrap_err();
        assert!(matches!(e, CompositionError::NegativeSize { .. }), "{e}");
        assert!(e.to_string().contains("boxes[1].width"), "{e}");
        let e = run(bx(10.0, 20.0, 30.0, 20.0)).unwrap_err();
        assert!(matches!(e, CompositionError::DegenerateBox { .. }), "{e}");
        assert!(e.to_string().contains("boxes[1].height"), "{e}");
        let bad_image = ImageSize {
            width_px: -5.0,
            height_px: 10.0,
        };
        let e = score_frame(&[box_on_thirds(0.5)], bad_image, &thirds(), &config).unwrap_err();
        assert!(e.to_string().contains("image.width_px"), "{e}");
    }

    #[test]
    fn vb_merges_a_tight_group_and_covers_its_members() {
        // Two groups of people: three side by side on the left, two on the right.
        let boxes = [
            bx(300.0, 400.0, 380.0, 800.0),
            bx(385.0, 400.0, 465.0, 800.0),
            bx(470.0, 400.0, 550.0, 800.0),
            bx(900.0, 400.0, 980.0, 800.0),
            bx(985.0, 400.0, 1065.0, 800.0),
        ];
        let s = score_frame(&boxes, IMAGE, &thirds(), &ScoreConfig::default()).unwrap();
        assert!(s.used_vb);
        assert_eq!(s.subjects_seen, 5);
        let mut c: Vec<Gaussian2> = s.mixture.components().to_vec();
        c.sort_by(|a, b| a.mean_px[0].total_cmp(&b.mean_px[0]));
        assert_eq!(c.len(), 2, "{c:?}");
        // Moment matching: the left cluster's mean is its members' mean, its
        // variance their variance plus the spread of their centres.
        assert!((c[0].weight - 0.6).abs() < 1e-6);
        assert!((c[0].mean_px[0] - 425.0).abs() < 1e-6);
        let spread = (85.0f64 * 85.0 * 2.0) / 3.0;
        assert!(
            (c[0].cov_px2[0][0] - (400.0 + spread)).abs() < 1e-3,
            "{:?}",
            c[0]
        );
        assert!((c[0].cov_px2[1][1] - 10000.0).abs() < 1e-3);
        assert!((c[1].mean_px[0] - 982.5).abs() < 1e-6);
        // Deterministic.
        let again = score_frame(&boxes, IMAGE, &thirds(), &ScoreConfig::default()).unwrap();
        assert_eq!(s, again);
    }

    #[test]
    fn area_weighting_favours_big_boxes() {
        let boxes = [
            bx(100.0, 100.0, 200.0, 300.0),
            bx(600.0, 100.0, 900.0, 700.0),
        ];
        let config = ScoreConfig {
            weighting: BoxWeighting::Area,
            ..ScoreConfig::default()
        };
        let s = score_frame(&boxes, IMAGE, &thirds(), &config).unwrap();
        let w: Vec<f64> = s.mixture.components().iter().map(|c| c.weight).collect();
        assert!(
            (w[0] - 0.1).abs() < 1e-12 && (w[1] - 0.9).abs() < 1e-12,
            "{w:?}"
        );
    }

    #[test]
    fn config_deserialises_and_rejects_unknown_keys() {
        let config: ScoreConfig = toml::from_str(
            "sigmas_per_half_extent = 3.0\nkl = \"product\"\nexpected_subjects = 2\nweighting = \"area\"\n",
        )
        .unwrap();
        assert_eq!(config.kl, KlMethod::Product);
        assert_eq!(config.weighting, BoxWeighting::Area);
        assert_eq!(config.expected_subjects, Some(2));
        let mc: ScoreConfig =
            toml::from_str("kl = { monte-carlo = { samples = 10, seed = 2 } }\n").unwrap();
        assert_eq!(
            mc.kl,
            KlMethod::MonteCarlo {
                samples: 10,
                seed: 2
            }
        );
        assert!(toml::from_str::<ScoreConfig>("sigmas = 3.0\n").is_err());
        let bad = ScoreConfig {
            sigmas_per_half_extent: f64::NAN,
            ..ScoreConfig::default()
        };
        let e = bad.validate().unwrap_err();
        assert!(e.to_string().contains("sigmas_per_half_extent"), "{e}");
    }

    fn arb_box() -> impl Strategy<Value = PixelBox> {
        (
            -500.0f64..1700.0,
            -500.0f64..1400.0,
            1.0f64..900.0,
            1.0f64..900.0,
        )
            .prop_map(|(u, v, w, h)| bx(u, v, u + w, v + h))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]

        #[test]
        fn score_is_finite_for_random_boxes(
            boxes in prop::collection::vec(arb_box(), 0..9),
            expected in prop::option::of(0usize..10),
            area in any::<bool>(),
            preset in 0usize..5,
            seed in any::<u64>(),
        ) {
            let config = ScoreConfig {
                expected_subjects: expected,
                weighting: if area { BoxWeighting::Area } else { BoxWeighting::Equal },
                vb_seed: seed,
                ..ScoreConfig::default()
            };
            let reference = Reference::preset(Reference::preset_names()[preset]).unwrap();
            match score_frame(&boxes, IMAGE, &reference, &config) {
                Ok(s) => {
                    prop_assert!(s.dc.is_finite() && s.kl.is_finite());
                    prop_assert!(s.edge_penalty >= 0.0);
                    prop_assert!((s.dc - s.kl - s.edge_penalty).abs() <= 1e-9 * s.dc.abs().max(1.0));
                }
                Err(e) => prop_assert_eq!(e, CompositionError::NoSubjects),
            }
        }

        #[test]
        fn score_never_panics_on_arbitrary_numbers(
            coords in prop::collection::vec(prop::array::uniform4(any::<f64>()), 0..6),
            w in any::<f64>(),
            h in any::<f64>(),
        ) {
            let boxes: Vec<PixelBox> = coords.iter().map(|c| bx(c[0], c[1], c[2], c[3])).collect();
            let image = ImageSize { width_px: w, height_px: h };
            if let Ok(s) = score_frame(&boxes, image, &thirds(), &ScoreConfig::default()) {
                prop_assert!(s.dc.is_finite());
            }
        }
    }
}
