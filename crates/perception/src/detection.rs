//! What every detector returns: person boxes in image pixels (origin top-left,
//! u right, v down) with a confidence, and the `Detector` trait the backends
//! implement. Box geometry here is pure arithmetic, without OpenCV.

use crate::error::PerceptionError;
use crate::frame::Frame;

/// One detected person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Left edge, pixels.
    pub u0_px: f64,
    /// Top edge, pixels.
    pub v0_px: f64,
    /// Right edge (exclusive), pixels; `u1_px >= u0_px`.
    pub u1_px: f64,
    /// Bottom edge (exclusive), pixels; `v1_px >= v0_px`.
    pub v1_px: f64,
    /// Higher is surer. Its scale depends on the backend: YOLO gives a
    /// probability in [0, 1]; HOG the SVM margin (about 0–3, 0 at the
    /// decision boundary); cascades the number of merged raw hits.
    pub confidence: f64,
}

impl From<&skyframe_msgs::DetectionBox> for Detection {
    /// A box as the bus carries it (f32), back in this crate's f64.
    fn from(b: &skyframe_msgs::DetectionBox) -> Self {
        Self {
            u0_px: f64::from(b.u0_px),
            v0_px: f64::from(b.v0_px),
            u1_px: f64::from(b.u1_px),
            v1_px: f64::from(b.v1_px),
            confidence: f64::from(b.confidence),
        }
    }
}

impl Detection {
    pub fn width_px(&self) -> f64 {
        self.u1_px - self.u0_px
    }

    pub fn height_px(&self) -> f64 {
        self.v1_px - self.v0_px
    }

    pub fn area_px2(&self) -> f64 {
        self.width_px().max(0.0) * self.height_px().max(0.0)
    }

    /// Intersection over union of the two boxes; 0 when either is empty.
    pub fn iou(&self, other: &Detection) -> f64 {
        let iw = (self.u1_px.min(other.u1_px) - self.u0_px.max(other.u0_px)).max(0.0);
        let ih = (self.v1_px.min(other.v1_px) - self.v0_px.max(other.v0_px)).max(0.0);
        let inter = iw * ih;
        let union = self.area_px2() + other.area_px2() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// The box clipped to an image of the given size.
    pub fn clipped(&self, width_px: f64, height_px: f64) -> Detection {
        let u0_px = self.u0_px.clamp(0.0, width_px);
        let v0_px = self.v0_px.clamp(0.0, height_px);
        Detection {
            u0_px,
            v0_px,
            u1_px: self.u1_px.clamp(u0_px, width_px),
            v1_px: self.v1_px.clamp(v0_px, height_px),
            confidence: self.confidence,
        }
    }

    pub(crate) fn from_rect(rect: opencv::core::Rect, confidence: f64) -> Detection {
        Detection {
            u0_px: f64::from(rect.x),
            v0_px: f64::from(rect.y),
            u1_px: f64::from(rect.x) + f64::from(rect.width),
            v1_px: f64::from(rect.y) + f64::from(rect.height),
            confidence,
        }
    }
}

/// A person detector. Implementations keep their loaded model and scratch
/// buffers, hence `&mut self`.
pub trait Detector: Send {
    /// The people in `frame`, boxes clipped to the frame, highest confidence first.
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>, PerceptionError>;

    /// A short name for logs ("hog", "yolo", "cascade").
    fn name(&self) -> &'static str;
}

/// Clips every box to the frame, drops empty ones and sorts by confidence,
/// descending (ties by position, so the order is deterministic).
pub(crate) fn finish(mut detections: Vec<Detection>, frame: &Frame) -> Vec<Detection> {
    let (w, h) = (f64::from(frame.width_px()), f64::from(frame.height_px()));
    detections = detections
        .into_iter()
        .map(|d| d.clipped(w, h))
        .filter(|d| d.area_px2() > 0.0)
        .collect();
    detections.sort_by(|a, b| {
        b.confidence
            .total_cmp(&a.confidence)
            .then(a.u0_px.total_cmp(&b.u0_px))
            .then(a.v0_px.total_cmp(&b.v0_px))
    });
    detections
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn b(u0: f64, v0: f64, u1: f64, v1: f64) -> Detection {
        Detection {
            u0_px: u0,
            v0_px: v0,
            u1_px: u1,
            v1_px: v1,
            confidence: 1.0,
        }
    }

    #[test]
    fn iou_of_known_boxes() {
        // 10×10 boxes shifted by 5: intersection 50, union 150.
        assert!((b(0.0, 0.0, 10.0, 10.0).iou(&b(5.0, 0.0, 15.0, 10.0)) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(b(0.0, 0.0, 10.0, 10.0).iou(&b(20.0, 0.0, 30.0, 10.0)), 0.0);
        assert_eq!(b(0.0, 0.0, 0.0, 0.0).iou(&b(0.0, 0.0, 0.0, 0.0)), 0.0);
    }

    #[test]
    fn clipping_keeps_boxes_inside() {
        let c = b(-5.0, 3.0, 120.0, 90.0).clipped(100.0, 50.0);
        assert_eq!(
            (c.u0_px, c.v0_px, c.u1_px, c.v1_px),
            (0.0, 3.0, 100.0, 50.0)
        );
    }

    proptest! {
        #[test]
        fn iou_is_symmetric_and_bounded(a in prop::array::uniform4(-1e3f64..1e3), c in prop::array::uniform4(-1e3f64..1e3)) {
            let p = b(a[0].min(a[1]), a[2].min(a[3]), a[0].max(a[1]), a[2].max(a[3]));
            let q = b(c[0].min(c[1]), c[2].min(c[3]), c[0].max(c[1]), c[2].max(c[3]));
            let iou = p.iou(&q);
            prop_assert!((0.0..=1.0 + 1e-12).contains(&iou));
            prop_assert!((iou - q.iou(&p)).abs() < 1e-12);
        }
    }
}
