//! Haar and LBP cascade classifiers (Viola–Jones) from Debian's `opencv-data`
//! (`/usr/share/opencv4/{haarcascades,lbpcascades}`). The default is the
//! full-body Haar cascade; the upper-body one suits people seen from close.
//! Confidence is the number of raw hits merged into each box.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Rect, Size, Vector};
use opencv::imgproc;
use opencv::objdetect::CascadeClassifier;
use opencv::prelude::*;
use serde::Deserialize;

use crate::detection::{self, Detection, Detector};
use crate::error::{CvContext, PerceptionError};
use crate::frame::Frame;

/// Where Debian's `opencv-data` puts the cascades.
pub const HAAR_DIR: &str = "/usr/share/opencv4/haarcascades";
pub const LBP_DIR: &str = "/usr/share/opencv4/lbpcascades";

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CascadeConfig {
    /// A cascade XML file, e.g. `/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml`.
    pub path: PathBuf,
    /// Ratio between pyramid levels (> 1).
    #[serde(default = "default_scale_factor")]
    pub scale_factor: f64,
    /// Raw hits a box needs to be kept.
    #[serde(default = "default_min_neighbors")]
    pub min_neighbors: u32,
    /// Smallest object searched, pixels (0 = the cascade's own window).
    #[serde(default)]
    pub min_width_px: u32,
    #[serde(default)]
    pub min_height_px: u32,
}

fn default_scale_factor() -> f64 {
    1.1
}

fn default_min_neighbors() -> u32 {
    3
}

impl Default for CascadeConfig {
    fn default() -> Self {
        Self::with_path(Path::new(HAAR_DIR).join("haarcascade_fullbody.xml"))
    }
}

impl CascadeConfig {
    pub fn with_path(path: impl Into<PathBuf>) -> Self {
        Self {
            path: path.into(),
            scale_factor: default_scale_factor(),
            min_neighbors: default_min_neighbors(),
            min_width_px: 0,
            min_height_px: 0,
        }
    }

    fn validate(&self) -> Result<(), PerceptionError> {
        if !(self.scale_factor.is_finite() && self.scale_factor > 1.0 && self.scale_factor <= 4.0) {
            return Err(PerceptionError::Config {
                field: "cascade.scale_factor",
                value: self.scale_factor.to_string(),
                reason: "must lie in (1, 4]",
            });
        }
        for (field, v) in [
            ("cascade.min_neighbors", self.min_neighbors),
            ("cascade.min_width_px", self.min_width_px),
            ("cascade.min_height_px", self.min_height_px),
        ] {
            if v > 1 << 15 {
                return Err(PerceptionError::Config {
                    field,
                    value: v.to_string(),
                    reason: "must be at most 32768",
                });
            }
        }
        Ok(())
    }
}

pub struct CascadeDetector {
    config: CascadeConfig,
    classifier: CascadeClassifier,
    gray: Mat,
}

impl CascadeDetector {
    #[expect(
        clippy::disallowed_methods,
        reason = "the model loaders read the files the user names"
    )]
    pub fn new(config: CascadeConfig) -> Result<Self, PerceptionError> {
        config.validate()?;
        std::fs::metadata(&config.path).map_err(|source| PerceptionError::Io {
            path: config.path.clone(),
            source,
        })?;
        let path = config
            .path
            .to_str()
            .ok_or_else(|| PerceptionError::NonUtf8Path {
                path: config.path.clone(),
            })?;
        // OpenCV throws on some malformed XML and returns an empty classifier on others.
        let classifier = CascadeClassifier::new(path).map_err(|_| PerceptionError::Cascade {
            path: config.path.clone(),
        })?;
        if classifier.empty().cv("checking a cascade")? {
            return Err(PerceptionError::Cascade { path: config.path });
        }
        Ok(Self {
            config,
            classifier,
            gray: Mat::default(),
        })
    }
}

impl Detector for CascadeDetector {
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        imgproc::cvt_color(frame.mat(), &mut self.gray, imgproc::COLOR_BGR2GRAY, 0)
            .cv("converting to gray")?;
        let mut equalized = Mat::default();
        imgproc::equalize_hist(&self.gray, &mut equalized).cv("equalising the histogram")?;
        let mut rects = Vector::<Rect>::new();
        let mut hits = Vector::<i32>::new();
        // validate() bounds these by 2^15, so the casts are lossless.
        let min_size = Size::new(
            self.config.min_width_px as i32,
            self.config.min_height_px as i32,
        );
        self.classifier
            .detect_multi_scale2(
                &equalized,
                &mut rects,
                &mut hits,
                self.config.scale_factor,
                self.config.min_neighbors as i32,
                0,
                min_size,
                Size::new(0, 0),
            )
            .cv("running the cascade")?;
        let detections = rects
            .iter()
            .zip(hits.iter())
            .map(|(r, n)| Detection::from_rect(r, f64::from(n)))
            .collect();
        Ok(detection::finish(detections, frame))
    }

    fn name(&self) -> &'static str {
        "cascade"
    }
}
