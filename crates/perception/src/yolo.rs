//! YOLOv3 (Darknet) through OpenCV's dnn module — the paper's detector.
//! The cfg is parsed first and the weights file's size checked against it
//! (OpenCV itself loads truncated or mismatched weights without a word).
//! Each frame is resized to the network input (no crop), RGB, scaled to
//! [0, 1]. Unless both input sides are configured, the input follows the
//! frame's aspect ratio (the short side rounded to a multiple of 32), so an
//! 856×480 frame goes in as 416×224 rather than squashed into 416×416: the
//! same horizontal resolution for about half the work. Every `[yolo]` output row is `cx, cy, w, h` (fractions of the
//! input), objectness, then per-class probabilities already multiplied by
//! objectness. The person column above `confidence_threshold` is kept, then
//! OpenCV's `NMSBoxes` removes overlaps above `nms_iou_threshold`.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Rect2d, Scalar, Size, Vector};
use opencv::dnn;
use opencv::prelude::*;
use serde::Deserialize;

use crate::darknet::{self, DarknetCfg};
use crate::detection::{self, Detection, Detector};
use crate::error::{CvContext, PerceptionError};
use crate::frame::Frame;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YoloConfig {
    pub cfg_path: PathBuf,
    pub weights_path: PathBuf,
    /// Network input size; multiples of 32. With both set the input is
    /// exactly that; with one set the other follows the frame's aspect; with
    /// neither the long side is the cfg's larger `[net]` side and the short
    /// side follows the frame's aspect.
    #[serde(default)]
    pub input_width_px: Option<u32>,
    #[serde(default)]
    pub input_height_px: Option<u32>,
    /// Class index of "person" (0 in COCO, which YOLOv3 is trained on).
    #[serde(default)]
    pub person_class: usize,
    #[serde(default = "default_confidence")]
    pub confidence_threshold: f32,
    #[serde(default = "default_nms")]
    pub nms_iou_threshold: f32,
}

fn default_confidence() -> f32 {
    0.5
}

fn default_nms() -> f32 {
    0.4
}

impl YoloConfig {
    pub fn new(cfg_path: impl Into<PathBuf>, weights_path: impl Into<PathBuf>) -> Self {
        Self {
            cfg_path: cfg_path.into(),
            weights_path: weights_path.into(),
            input_width_px: None,
            input_height_px: None,
            person_class: 0,
            confidence_threshold: default_confidence(),
            nms_iou_threshold: default_nms(),
        }
    }

    fn validate(&self) -> Result<(), PerceptionError> {
        let unit = |field: &'static str, v: f32| {
            if v.is_finite() && (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(PerceptionError::Config {
                    field,
                    value: v.to_string(),
                    reason: "must lie in [0, 1]",
                })
            }
        };
        unit("yolo.confidence_threshold", self.confidence_threshold)?;
        unit("yolo.nms_iou_threshold", self.nms_iou_threshold)?;
        for (field, v) in [
            ("yolo.input_width_px", self.input_width_px),
            ("yolo.input_height_px", self.input_height_px),
        ] {
            if let Some(v) = v
                && (v == 0 || !v.is_multiple_of(32) || v > MAX_INPUT_SIDE_PX)
            {
                return Err(PerceptionError::Config {
                    field,
                    value: v.to_string(),
                    reason: "must be a positive multiple of 32, at most 4096",
                });
            }
        }
        Ok(())
    }
}

pub struct YoloDetector {
    net: dnn::Net,
    out_names: Vector<String>,
    input_width_px: Option<u32>,
    input_height_px: Option<u32>,
    /// The cfg's larger `[net]` side, px.
    cfg_long_side_px: u32,
    person_class: usize,
    confidence_threshold: f32,
    nms_iou_threshold: f32,
}

impl YoloDetector {
    /// Parses the cfg, checks the weights against it, loads the network.
    pub fn new(config: &YoloConfig) -> Result<Self, PerceptionError> {
        config.validate()?;
        let cfg = DarknetCfg::read(&config.cfg_path)?;
        darknet::validate_weights(&cfg, &config.cfg_path, &config.weights_path)?;
        let classes = cfg.classes.ok_or_else(|| PerceptionError::DarknetCfg {
            path: config.cfg_path.clone(),
            line: 1,
            reason: "no [yolo] or [region] layer, so no detections to decode".to_owned(),
        })?;
        if config.person_class >= classes {
            return Err(PerceptionError::PersonClass {
                person_class: config.person_class,
                classes,
            });
        }
        // OpenCV's binding takes the weights path as &str (the cfg path as OsStr).
        let weights = utf8(&config.weights_path)?;
        let mut net = dnn::read_net_from_darknet(&config.cfg_path, weights)
            .cv("loading a darknet network")?;
        net.set_preferable_backend(dnn::DNN_BACKEND_OPENCV)
            .cv("choosing the dnn backend")?;
        net.set_preferable_target(dnn::DNN_TARGET_CPU)
            .cv("choosing the dnn target")?;
        let out_names = net
            .get_unconnected_out_layers_names()
            .cv("listing output layers")?;
        Ok(Self {
            net,
            out_names,
            input_width_px: config.input_width_px,
            input_height_px: config.input_height_px,
            // Darknet accepted the cfg, so its sides are small positive numbers.
            cfg_long_side_px: u32::try_from(cfg.input_width_px.max(cfg.input_height_px))
                .unwrap_or(u32::MAX)
                .clamp(32, MAX_INPUT_SIDE_PX),
            person_class: config.person_class,
            confidence_threshold: config.confidence_threshold,
            nms_iou_threshold: config.nms_iou_threshold,
        })
    }

    /// The network input size for a frame of `width_px` × `height_px`.
    pub fn input_size_px(&self, width_px: u32, height_px: u32) -> (u32, u32) {
        let (fw, fh) = (f64::from(width_px.max(1)), f64::from(height_px.max(1)));
        match (self.input_width_px, self.input_height_px) {
            (Some(w), Some(h)) => (w, h),
            (Some(w), None) => (w, multiple_of_32(f64::from(w) * fh / fw)),
            (None, Some(h)) => (multiple_of_32(f64::from(h) * fw / fh), h),
            (None, None) => {
                let long = self.cfg_long_side_px;
                if fw >= fh {
                    (long, multiple_of_32(f64::from(long) * fh / fw))
                } else {
                    (multiple_of_32(f64::from(long) * fw / fh), long)
                }
            }
        }
    }

    /// Runs the network and returns the raw output matrices (rows × (5 + classes)).
    fn forward(&mut self, frame: &Frame) -> Result<Vector<Mat>, PerceptionError> {
        let (w, h) = self.input_size_px(frame.width_px(), frame.height_px());
        // Both sides are at most MAX_INPUT_SIDE_PX, so they fit an i32.
        let input = Size::new(w as i32, h as i32);
        let blob = dnn::blob_from_image(
            frame.mat(),
            1.0 / 255.0,
            input,
            Scalar::all(0.0),
            true,
            false,
            opencv::core::CV_32F,
        )
        .cv("making the network input")?;
        self.net
            .set_input(&blob, "", 1.0, Scalar::all(0.0))
            .cv("setting the network input")?;
        let mut outs = Vector::<Mat>::new();
        self.net
            .forward(&mut outs, &self.out_names)
            .cv("running the network")?;
        Ok(outs)
    }
}

/// Largest network input side accepted, px.
const MAX_INPUT_SIDE_PX: u32 = 4096;

/// The nearest multiple of 32 to `side_px`, in 32..=MAX_INPUT_SIDE_PX.
fn multiple_of_32(side_px: f64) -> u32 {
    // Clamped before the cast, so the cast is exact.
    ((side_px / 32.0)
        .round()
        .clamp(1.0, f64::from(MAX_INPUT_SIDE_PX / 32)) as u32)
        * 32
}

fn utf8(path: &Path) -> Result<&str, PerceptionError> {
    path.to_str().ok_or_else(|| PerceptionError::NonUtf8Path {
        path: path.to_owned(),
    })
}

impl Detector for YoloDetector {
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError> {
        let outs = self.forward(frame)?;
        let (w, h) = (f64::from(frame.width_px()), f64::from(frame.height_px()));
        let column = 5 + self.person_class as i32;
        let mut boxes = Vector::<Rect2d>::new();
        let mut scores = Vector::<f32>::new();
        for out in outs.iter() {
            if out.cols() < column + 1 {
                return Err(PerceptionError::YoloOutput { cols: out.cols() });
            }
            for row in 0..out.rows() {
                let score = *out.at_2d::<f32>(row, column).cv("reading network output")?;
                if !(score >= self.confidence_threshold && score > 0.0) {
                    continue;
                }
                let r = out.at_row::<f32>(row).cv("reading network output")?;
                let (cx, cy, bw, bh) = (
                    f64::from(r[0]) * w,
                    f64::from(r[1]) * h,
                    f64::from(r[2]) * w,
                    f64::from(r[3]) * h,
                );
                boxes.push(Rect2d::new(cx - bw / 2.0, cy - bh / 2.0, bw, bh));
                scores.push(score);
            }
        }
        let mut keep = Vector::<i32>::new();
        dnn::nms_boxes_f64(
            &boxes,
            &scores,
            self.confidence_threshold,
            self.nms_iou_threshold,
            &mut keep,
            1.0,
            0,
        )
        .cv("non-maximum suppression")?;
        let mut detections = Vec::with_capacity(keep.len());
        for i in keep.iter() {
            // NMSBoxes returns indices into `boxes`.
            let i = i as usize;
            let (b, s) = (
                boxes.get(i).cv("reading a box")?,
                scores.get(i).cv("reading a score")?,
            );
            detections.push(Detection {
                u0_px: b.x,
                v0_px: b.y,
                u1_px: b.x + b.width,
                v1_px: b.y + b.height,
                confidence: f64::from(s),
            });
        }
        Ok(detection::finish(detections, frame))
    }

    fn name(&self) -> &'static str {
        "yolo"
    }
}
