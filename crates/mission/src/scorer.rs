//! Scoring one frame's detections against the reference.
//!
//! Contract: [`Scorer`] turns one frame's detections into D^c with the
//! composition crate (`score_frame`, default `ScoreConfig` with
//! `expected_subjects` set, so subjects out of the frame are penalised).
//! Pure and deterministic.

use skyframe_composition::{
    CompositionError, FrameScore, Gmm2, ImageSize, PixelBox, Reference, ScoreConfig, score_frame,
};
use skyframe_msgs::Detections;
use skyframe_viewpoint::camera::Intrinsics;

/// Scores frames against the user's reference.
#[derive(Debug, Clone)]
pub struct Scorer {
    reference: Reference,
    image: ImageSize,
    config: ScoreConfig,
}

impl Scorer {
    /// The scorer a mission builds from what it knows: the reference, the
    /// camera and how many subjects the photo should show.
    pub fn new(reference: Reference, intrinsics: &Intrinsics, expected_subjects: usize) -> Self {
        Self {
            reference,
            image: ImageSize {
                width_px: f64::from(intrinsics.width_px),
                height_px: f64::from(intrinsics.height_px),
            },
            config: ScoreConfig {
                expected_subjects: Some(expected_subjects),
                ..ScoreConfig::default()
            },
        }
    }

    /// The scoring settings.
    pub fn config(&self) -> &ScoreConfig {
        &self.config
    }

    pub fn image(&self) -> ImageSize {
        self.image
    }

    pub fn reference(&self) -> &Reference {
        &self.reference
    }

    /// The reference mixture in this image's pixels.
    pub fn reference_pixels(&self) -> Result<Gmm2, CompositionError> {
        self.reference.to_pixels(self.image)
    }

    /// D^c and the subject mixture of one frame's detections.
    pub fn score(&self, detections: &Detections) -> Result<FrameScore, CompositionError> {
        let boxes: Vec<PixelBox> = detections
            .corners_px()
            .into_iter()
            .map(PixelBox::from)
            .collect();
        score_frame(&boxes, self.image, &self.reference, &self.config)
    }
}
