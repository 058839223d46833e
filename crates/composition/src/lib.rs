//! skyframe-composition: the photographic-composition value D^c of the paper
//! (Yokomatsu & Sekiyama 2022, §IV). Detection boxes become 2D Gaussians in
//! pixels, the group a mixture P (clustered by variational Bayes when there
//! are 4 or more subjects); D^c is KL(P‖Q) to a reference mixture Q, plus a
//! penalty for subjects lost at the frame edges.
//!
//! Contract: pure functions of plain values — no I/O, no clock; randomness only
//! from seeds the caller passes; every untrusted number is validated into a
//! typed [`CompositionError`] naming its field; no panics. See
//! docs/composition.md for the mapping, formulas, file format and citations.

mod error;
mod gaussian;
mod kl;
mod reference;
mod score;
mod vb;

pub use error::CompositionError;
pub use gaussian::{
    Gaussian2, Gmm2, ImageSize, MAX_ABS_COORD_PX, MAX_IMAGE_SIDE_PX, MAX_VARIANCE_PX2,
    MIN_VARIANCE_PX2, PixelBox,
};
pub use kl::{
    DEFAULT_MONTE_CARLO_SAMPLES, DEFAULT_QUADRATURE_CELLS, KL_METHOD_NAMES, KlMethod,
    MAX_MONTE_CARLO_SAMPLES, MAX_QUADRATURE_CELLS, kl_divergence,
};
pub use reference::{Reference, ReferenceComponent};
pub use score::{BoxWeighting, FrameScore, ScoreConfig, reference_from_boxes, score_frame};
pub use vb::{MAX_COMPONENTS, VbComponent, VbGmm, VbOptions, VbPrior, fit_vb_gmm};
