//! Scoring one frame's detections against the reference.
//!
//! Contract: [`Scorer`] turns one frame's detections into D^c with the
//! composition crate (`score_frame`, default `ScoreConfig` with
//! `expected_subjects` set, so subjects out of the frame are penalised),
//! and scores the same frame as the camera would see it turned a little in
//! yaw ([`Scorer::framing_curve`]: where the photo's heading is chosen);
//! [`best_framing`] chooses that heading from the newest frames' curves, and
//! [`mixture_centre_px`] / [`turned_column_px`] say where the subjects'
//! centre is in the image, and where a turned camera sees a column.
//! Pure and deterministic.

use skyframe_composition::{
    CompositionError, FrameScore, Gmm2, ImageSize, PixelBox, Reference, ScoreConfig, score_frame,
};
use skyframe_msgs::Detections;
use skyframe_viewpoint::camera::Intrinsics;

/// How many framings [`FRAMING_OFFSETS_PX`] holds.
const FRAMINGS: usize = 31;

/// D^c at each of [`FRAMING_OFFSETS_PX`] (see [`Scorer::framing_curve`]).
pub type FramingCurve = [f64; FRAMINGS];

/// The horizontal framings [`Scorer::framing_curve`] tries, px: how far the
/// subjects' centre sits right of the reference's centre, −60 to 60 in 4 px
/// steps (about ±6.5° of yaw on the Bebop 2 stream).
pub const FRAMING_OFFSETS_PX: [f64; FRAMINGS] = {
    let mut offsets = [0.0; FRAMINGS];
    let mut i = 0;
    while i < FRAMINGS {
        offsets[i] = (i as f64 - 15.0) * 4.0;
        i += 1;
    }
    offsets
};

/// Scores frames against the user's reference.
#[derive(Debug, Clone)]
pub struct Scorer {
    reference: Reference,
    image: ImageSize,
    config: ScoreConfig,
    intrinsics: Intrinsics,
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
            intrinsics: *intrinsics,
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

    /// D^c of this frame at each of [`FRAMING_OFFSETS_PX`]: the boxes as the
    /// camera would see them turned in yaw until the subjects' centre, now at
    /// `measured_u_px`, sits that far right of `reference_u_px` (the yaw
    /// servo's target moved by the offset). The turn is an exact rotation of
    /// the level pinhole camera about its vertical axis (points off the
    /// centre column move more than the centre, and rise or sink a little);
    /// boxes are clipped to the image (a box cut by the frame's edge is
    /// scored as the detector would see it) and dropped when nothing is
    /// left. `None` when the frame cannot be scored.
    pub fn framing_curve(
        &self,
        detections: &Detections,
        measured_u_px: f64,
        reference_u_px: f64,
    ) -> Option<FramingCurve> {
        let k = &self.intrinsics;
        let corners = detections.corners_px();
        let mut curve = [0.0; FRAMINGS];
        for (value, offset_px) in curve.iter_mut().zip(FRAMING_OFFSETS_PX) {
            let shift_px = reference_u_px + offset_px - measured_u_px;
            let turn_rad = (shift_px / k.fx_px).atan();
            let boxes: Vec<PixelBox> = corners
                .iter()
                .filter_map(|&b| turned_box(b, k, turn_rad))
                .collect();
            *value = score_frame(&boxes, self.image, &self.reference, &self.config)
                .ok()?
                .dc;
        }
        Some(curve)
    }
}

/// Box `[u0, v0, u1, v1]` seen by the camera turned by `turn_rad` about its
/// vertical axis (positive: the content moves right), clipped to the image;
/// `None` when less than a pixel of it is left in view.
fn turned_box(b: [f64; 4], k: &Intrinsics, turn_rad: f64) -> Option<PixelBox> {
    let (sin, cos) = turn_rad.sin_cos();
    let mut u = [f64::INFINITY, f64::NEG_INFINITY];
    let mut v = [f64::INFINITY, f64::NEG_INFINITY];
    for (cu, cv) in [(b[0], b[1]), (b[2], b[1]), (b[0], b[3]), (b[2], b[3])] {
        let x = (cu - k.cx_px) / k.fx_px;
        let y = (cv - k.cy_px) / k.fy_px;
        let depth = cos - x * sin;
        if depth <= 1e-3 {
            return None;
        }
        let tu = k.cx_px + k.fx_px * (x * cos + sin) / depth;
        let tv = k.cy_px + k.fy_px * y / depth;
        u = [u[0].min(tu), u[1].max(tu)];
        v = [v[0].min(tv), v[1].max(tv)];
    }
    let (w, h) = (f64::from(k.width_px), f64::from(k.height_px));
    let clipped = PixelBox {
        u0_px: u[0].clamp(0.0, w),
        v0_px: v[0].clamp(0.0, h),
        u1_px: u[1].clamp(0.0, w),
        v1_px: v[1].clamp(0.0, h),
    };
    (clipped.u1_px - clipped.u0_px >= 1.0 && clipped.v1_px - clipped.v0_px >= 1.0)
        .then_some(clipped)
}

/// Frames whose mean framing curve ([`Scorer::framing_curve`]) chooses the
/// photo's horizontal framing while the drone frames it.
pub const FRAMING_FRAMES: usize = 5;

/// Offsets on either side of a framing whose worst mean D^c is its value
/// (2 steps: ±8 px).
pub const FRAMING_HOLD_STEPS: usize = 2;

/// The relative gain in that value a new framing needs over the current one.
pub const FRAMING_MARGIN: f64 = 0.03;

/// How many standard errors of the frames' paired gains that gain must be.
pub const FRAMING_SIGNIFICANCE: f64 = 2.0;

/// Frames before the framing may move off the current one.
pub const FRAMING_MIN_FRAMES: usize = 3;

/// The framing offset the `curves` favour over `current_px` (see
/// `MissionStep::choose_framing`), or `None` to keep it.
pub(crate) fn best_framing(curves: &[FramingCurve], current_px: f64) -> Option<f64> {
    let last = FRAMING_OFFSETS_PX.len() - 1;
    // Each frame's curve held over its neighbours: an offset is worth the worst of them.
    let held: Vec<Vec<f64>> = curves
        .iter()
        .map(|c| {
            (0..=last)
                .map(|i| {
                    c[i.saturating_sub(FRAMING_HOLD_STEPS)..=(i + FRAMING_HOLD_STEPS).min(last)]
                        .iter()
                        .fold(f64::NEG_INFINITY, |a, &v| a.max(v))
                })
                .collect()
        })
        .collect();
    if held.len() < FRAMING_MIN_FRAMES {
        return None;
    }
    let n = held.len() as f64;
    let mean = |i: usize| held.iter().map(|h| h[i]).sum::<f64>() / n;
    let mut best: Option<(f64, usize)> = None;
    for (i, offset_px) in FRAMING_OFFSETS_PX.iter().enumerate() {
        let dc = mean(i);
        let better = match best {
            None => dc.is_finite(),
            Some((best_dc, j)) => {
                dc < best_dc || (dc == best_dc && offset_px.abs() < FRAMING_OFFSETS_PX[j].abs())
            }
        };
        if better {
            best = Some((dc, i));
        }
    }
    // Only a finite value is ever the best.
    let (_, best_i) = best?;
    let current = FRAMING_OFFSETS_PX.iter().position(|&o| o == current_px)?;
    // The gain, frame by frame (paired): large against the current framing's value and
    // consistent across the frames, or single-frame noise would choose the framing.
    let gains: Vec<f64> = held.iter().map(|h| h[current] - h[best_i]).collect();
    let gain = gains.iter().sum::<f64>() / n;
    let spread = (gains.iter().map(|g| (g - gain).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    (gain > FRAMING_MARGIN * mean(current) && gain > FRAMING_SIGNIFICANCE * spread / n.sqrt())
        .then_some(FRAMING_OFFSETS_PX[best_i])
}

/// The subject mixture's centre (u, v), phantoms left out.
pub fn mixture_centre_px(mixture: &Gmm2, phantoms: usize) -> Option<[f64; 2]> {
    let comps = mixture.components();
    let real = &comps[..comps.len().saturating_sub(phantoms)];
    let w: f64 = real.iter().map(|c| c.weight).sum();
    (w > 0.0).then(|| [0, 1].map(|k| real.iter().map(|c| c.weight * c.mean_px[k]).sum::<f64>() / w))
}

/// The image column at which a level camera that has turned by
/// `turned_rad` (+ counter-clockwise seen from above) since it saw a point
/// at column `u_px` sees it now: its bearing from the optical axis grows by
/// the turn (a left turn moves the world right in the image). Exact for a
/// pure rotation about the vertical through the optical centre.
pub(crate) fn turned_column_px(u_px: f64, turned_rad: f64, intrinsics: &Intrinsics) -> f64 {
    let bearing_rad = ((u_px - intrinsics.cx_px) / intrinsics.fx_px).atan() + turned_rad;
    // Beyond ±90° the point is behind the camera; the servo only needs the side.
    let bearing_rad = bearing_rad.clamp(-1.5, 1.5);
    intrinsics.cx_px + intrinsics.fx_px * bearing_rad.tan()
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics::BEBOP2;

    #[test]
    fn a_turn_moves_the_centre_column_by_its_shift_and_the_sides_by_the_same_bearing() {
        let shift_px: f64 = 20.0;
        let turn_rad = (shift_px / K.fx_px).atan();
        let centre = [K.cx_px - 5.0, 200.0, K.cx_px + 5.0, 300.0];
        let moved = turned_box(centre, &K, turn_rad).unwrap();
        let mid = 0.5 * (moved.u0_px + moved.u1_px);
        assert!((mid - (K.cx_px + shift_px)).abs() < 0.05, "{mid}");
        // A box at the side keeps its bearing change: every ray turns by the same angle.
        let side = [700.0, 200.0, 710.0, 300.0];
        let moved = turned_box(side, &K, turn_rad).unwrap();
        let bearing = |u: f64| ((u - K.cx_px) / K.fx_px).atan();
        let turned = bearing(moved.u0_px) - bearing(700.0);
        assert!((turned - turn_rad).abs() < 1e-3, "{turned} vs {turn_rad}");
        // ... and more pixels than at the centre (the pinhole's tangent).
        assert!(moved.u0_px - 700.0 > shift_px + 1.0, "{}", moved.u0_px);
        // Turning back restores the box.
        let back = turned_box(
            [moved.u0_px, moved.v0_px, moved.u1_px, moved.v1_px],
            &K,
            -turn_rad,
        )
        .unwrap();
        for (a, b) in [back.u0_px, back.v0_px, back.u1_px, back.v1_px]
            .iter()
            .zip(side)
        {
            assert!((a - b).abs() < 0.5, "{a} vs {b}");
        }
    }

    #[test]
    fn a_box_turned_out_of_view_is_dropped_and_one_cut_by_the_edge_is_clipped() {
        let near_right = [830.0, 100.0, 850.0, 400.0];
        let turn = |px: f64| (px / K.fx_px).atan();
        assert!(turned_box(near_right, &K, turn(60.0)).is_none());
        let cut = turned_box(near_right, &K, turn(10.0)).unwrap();
        assert_eq!(cut.u1_px, f64::from(K.width_px));
        assert!(cut.u0_px < cut.u1_px);
    }

    #[test]
    fn the_framing_curve_is_the_frame_s_own_score_at_the_servo_s_framing() {
        use skyframe_composition::Reference;
        let scorer = Scorer::new(Reference::preset("thirds-row-3").unwrap(), &K, 3);
        let mut detections = Detections {
            image_width_px: K.width_px,
            image_height_px: K.height_px,
            count: 3,
            ..Detections::default()
        };
        for (slot, u) in detections.boxes.iter_mut().zip([250.0_f32, 420.0, 590.0]) {
            slot.u0_px = u - 30.0;
            slot.v0_px = 150.0;
            slot.u1_px = u + 30.0;
            slot.v1_px = 400.0;
            slot.confidence = 1.0;
        }
        let plain = scorer.score(&detections).unwrap().dc;
        // With the subjects' centre already where the servo puts it, offset 0 is this frame.
        let centre_u = 420.0;
        let curve = scorer
            .framing_curve(&detections, centre_u, centre_u)
            .unwrap();
        let zero = FRAMING_OFFSETS_PX.iter().position(|&o| o == 0.0).unwrap();
        assert!(
            (curve[zero] - plain).abs() < 1e-9 * plain.max(1.0),
            "{} vs {plain}",
            curve[zero]
        );
        assert!(curve.iter().all(|v| v.is_finite()));
    }
}
