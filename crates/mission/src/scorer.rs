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
        let mut curve = [0.0; FRAMINGS];
        for (value, offset_px) in curve.iter_mut().zip(FRAMING_OFFSETS_PX) {
            let (_, boxes) = self.turned(detections, reference_u_px + offset_px - measured_u_px);
            *value = score_frame(&boxes, self.image, &self.reference, &self.config)
                .ok()?
                .dc;
        }
        Some(curve)
    }

    /// The frame as the yaw servo would frame it: the camera turned until
    /// the subjects' centre, now at `measured_u_px`, sits at `target_u_px`
    /// (the exact turn of [`Scorer::framing_curve`], repeated from the turned
    /// boxes' own centre, since the sides move more than the middle, until
    /// it is within [`FRAMED_WITHIN_PX`]). Returns the turn (rad, +
    /// counter-clockwise seen from above: the content moves right), the
    /// turned boxes and their score; `None` when they cannot be scored.
    pub fn framed(
        &self,
        detections: &Detections,
        measured_u_px: f64,
        target_u_px: f64,
    ) -> Option<(f64, Vec<PixelBox>, FrameScore)> {
        let mut shift_px = target_u_px - measured_u_px;
        let mut turns = 0;
        loop {
            let (turn_rad, boxes) = self.turned(detections, shift_px);
            let score = score_frame(&boxes, self.image, &self.reference, &self.config).ok()?;
            let centre_u_px = mixture_centre_px(&score.mixture, score.phantom_subjects)?[0];
            let miss_px = target_u_px - centre_u_px;
            turns += 1;
            if miss_px.abs() <= FRAMED_WITHIN_PX || turns == FRAMED_TURNS {
                return Some((turn_rad, boxes, score));
            }
            shift_px += miss_px;
        }
    }

    /// The frame's boxes seen by the camera turned until the image's centre
    /// column moves `shift_px` (positive: right), and that turn, rad.
    fn turned(&self, detections: &Detections, shift_px: f64) -> (f64, Vec<PixelBox>) {
        let k = &self.intrinsics;
        let turn_rad = (shift_px / k.fx_px).atan();
        let boxes = detections
            .corners_px()
            .iter()
            .filter_map(|&b| turned_box(b, k, turn_rad))
            .collect();
        (turn_rad, boxes)
    }
}

/// How close [`Scorer::framed`] puts the subjects' centre to the target, px.
pub const FRAMED_WITHIN_PX: f64 = 0.1;

/// The most turns [`Scorer::framed`] makes (each shrinks the miss ~20 times).
const FRAMED_TURNS: usize = 4;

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
/// [`PhotoFraming`]), or `None` to keep it.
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

/// Frames, captured at the photo's viewpoint after the framing last moved,
/// whose mean horizontal error says the servo has framed the photo.
pub const FRAMED_FRAMES: usize = 3;

/// The largest mean horizontal error of those frames, px (the single-frame
/// centre jitters by ~3 px; 1 px of the Bebop 2 stream is ~0.1° of yaw, and
/// D^c grows ~10 % a degree off its best heading).
pub const FRAMED_MEAN_PX: f64 = 3.0;

/// The photo's horizontal framing while the controller frames it (see
/// `MissionStep`'s module contract): the framing offset chosen from the
/// curves of frames captured once the drone settled at the photo's
/// viewpoint, and whether the servo has framed it.
#[derive(Debug, Clone, Default)]
pub(crate) struct PhotoFraming {
    /// Capture times from this one on saw the drone settled at the viewpoint.
    from_ns: Option<u64>,
    curves: Vec<FramingCurve>,
    /// How far right of the reference's centre the subjects' centre should sit, px.
    offset_px: f64,
    /// Horizontal errors of the newest frames since the offset last moved, px.
    errors_px: Vec<f64>,
}

impl PhotoFraming {
    /// The drone has settled at the photo's viewpoint at `t_ns` (the first
    /// call counts).
    pub(crate) fn settled(&mut self, t_ns: u64) {
        self.from_ns.get_or_insert(t_ns);
    }

    /// Back to the plain framing (offset 0), as every observation is made.
    pub(crate) fn reset(&mut self) {
        *self = Self::default();
    }

    pub(crate) fn offset_px(&self) -> f64 {
        self.offset_px
    }

    /// A frame captured at `t_ns` saw the drone settled at the viewpoint.
    fn seen_settled(&self, t_ns: u64) -> bool {
        self.from_ns.is_some_and(|from| t_ns >= from)
    }

    /// A frame captured at `t_ns` with this framing `curve`: it joins the
    /// newest [`FRAMING_FRAMES`] when the drone was settled, and the offset
    /// moves where [`best_framing`] says.
    pub(crate) fn add_curve(&mut self, t_ns: u64, curve: Option<FramingCurve>) {
        if !self.seen_settled(t_ns) {
            return;
        }
        if let Some(curve) = curve {
            if self.curves.len() == FRAMING_FRAMES {
                self.curves.remove(0);
            }
            self.curves.push(curve);
        }
        if let Some(offset_px) = best_framing(&self.curves, self.offset_px)
            && offset_px != self.offset_px
        {
            self.offset_px = offset_px;
            self.errors_px.clear();
        }
    }

    /// The servo's horizontal error on the frame captured at `t_ns`, px.
    pub(crate) fn add_error(&mut self, t_ns: u64, error_px: f64) {
        if !self.seen_settled(t_ns) {
            return;
        }
        if self.errors_px.len() == FRAMED_FRAMES {
            self.errors_px.remove(0);
        }
        self.errors_px.push(error_px);
    }

    /// The framing is chosen (curves of [`FRAMING_FRAMES`] settled frames)
    /// and the newest [`FRAMED_FRAMES`] since it last moved are on it within
    /// [`FRAMED_MEAN_PX`] on average.
    pub(crate) fn ready(&self) -> bool {
        let n = self.errors_px.len();
        self.curves.len() == FRAMING_FRAMES
            && n == FRAMED_FRAMES
            && (self.errors_px.iter().sum::<f64>() / n as f64).abs() <= FRAMED_MEAN_PX
    }
}

/// Frames whose box counts say which count is the detector's usual one.
pub const USUAL_COUNT_FRAMES: usize = 9;

/// The newest frames' box counts: a frame that missed a person (or boxed one
/// twice) has its subjects' centre ~100 px off the group's, so the yaw servo
/// frames only on frames with the usual count; a count that persists (a
/// person out of view from here) becomes the usual one, so the servo never
/// waits for a group it cannot see.
#[derive(Debug, Clone, Default)]
pub(crate) struct UsualCount {
    counts: Vec<u32>,
}

impl UsualCount {
    /// Adds a frame's box count; whether it is the most common of the
    /// newest [`USUAL_COUNT_FRAMES`] (the larger on ties).
    pub(crate) fn push(&mut self, count: u32) -> bool {
        if self.counts.len() == USUAL_COUNT_FRAMES {
            self.counts.remove(0);
        }
        self.counts.push(count);
        let times = |c: u32| self.counts.iter().filter(|&&k| k == c).count();
        let usual = self
            .counts
            .iter()
            .copied()
            .max_by_key(|&c| (times(c), c))
            .unwrap_or(count);
        count == usual
    }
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
        let detections = three_boxes([250.0, 420.0, 590.0]);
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

    fn three_boxes(centres_u_px: [f32; 3]) -> Detections {
        let mut detections = Detections {
            image_width_px: K.width_px,
            image_height_px: K.height_px,
            count: 3,
            ..Detections::default()
        };
        for (slot, u) in detections.boxes.iter_mut().zip(centres_u_px) {
            slot.u0_px = u - 30.0;
            slot.v0_px = 150.0;
            slot.u1_px = u + 30.0;
            slot.v1_px = 400.0;
            slot.confidence = 1.0;
        }
        detections
    }

    #[test]
    fn a_framed_frame_has_the_subjects_centre_on_the_servo_s_target() {
        use skyframe_composition::Reference;
        let scorer = Scorer::new(Reference::preset("thirds-row-3").unwrap(), &K, 3);
        let reference_u_px = mixture_centre_px(&scorer.reference_pixels().unwrap(), 0).unwrap()[0];
        // The group 37 px right of the reference's centre: the servo turns right (clockwise).
        let detections = three_boxes([290.0, 460.0, 630.0]);
        let score = scorer.score(&detections).unwrap();
        let measured_u_px = mixture_centre_px(&score.mixture, score.phantom_subjects).unwrap()[0];
        let (turn_rad, boxes, framed) = scorer
            .framed(&detections, measured_u_px, reference_u_px)
            .unwrap();
        assert!(turn_rad < 0.0, "{turn_rad}");
        let centre_u_px = mixture_centre_px(&framed.mixture, framed.phantom_subjects).unwrap()[0];
        assert!(
            (centre_u_px - reference_u_px).abs() <= FRAMED_WITHIN_PX,
            "{centre_u_px} against {reference_u_px}"
        );
        assert_eq!(boxes.len(), 3);
        // One turn of the framing curve's size leaves the centre px off: the sides move more.
        let (_, once) = scorer.turned(&detections, reference_u_px - measured_u_px);
        let once = score_frame(&once, scorer.image, &scorer.reference, &scorer.config).unwrap();
        let once_u_px = mixture_centre_px(&once.mixture, once.phantom_subjects).unwrap()[0];
        assert!((once_u_px - reference_u_px).abs() > 1.0, "{once_u_px}");
        assert!(framed.dc < score.dc, "{} vs {}", framed.dc, score.dc);
    }

    #[test]
    fn the_photo_is_framed_only_on_settled_frames_that_sit_on_the_chosen_framing() {
        let flat = [0.5; FRAMINGS];
        let mut framing = PhotoFraming::default();
        // Before the drone settled at the viewpoint nothing counts.
        for t_ns in 0..10 {
            framing.add_curve(t_ns, Some(flat));
            framing.add_error(t_ns, 0.0);
        }
        assert!(!framing.ready());
        framing.settled(100);
        framing.settled(200);
        for t_ns in 100..100 + FRAMING_FRAMES as u64 - 1 {
            framing.add_curve(t_ns, Some(flat));
            framing.add_error(t_ns, 0.0);
        }
        assert!(!framing.ready(), "one curve short");
        framing.add_curve(150, Some(flat));
        assert!(framing.ready());
        // The newest frames' mean error decides, not the newest frame's.
        framing.add_error(151, 8.0);
        framing.add_error(152, 8.0);
        assert!(!framing.ready(), "mean 5.3 px");
        framing.add_error(153, -4.0);
        framing.add_error(154, 0.0);
        assert!(framing.ready(), "mean 1.3 px");
        // A clearly better framing moves the target: the errors start again.
        let dipped = FRAMING_OFFSETS_PX.map(|o| if (o - 20.0).abs() <= 8.0 { 0.3 } else { 0.5 });
        for t_ns in 160..160 + FRAMING_FRAMES as u64 {
            framing.add_curve(t_ns, Some(dipped));
        }
        assert_eq!(framing.offset_px(), 20.0);
        assert!(!framing.ready());
        framing.reset();
        assert_eq!(framing.offset_px(), 0.0);
    }

    #[test]
    fn a_passing_miss_is_not_the_usual_count_but_a_lasting_one_becomes_it() {
        let mut usual = UsualCount::default();
        for _ in 0..6 {
            assert!(usual.push(3));
        }
        assert!(!usual.push(2), "one miss among threes");
        assert!(!usual.push(4), "one extra box");
        // A person out of view from here: after a few frames two is the usual count.
        let twos: Vec<bool> = (0..USUAL_COUNT_FRAMES).map(|_| usual.push(2)).collect();
        assert!(
            !twos[0] && !twos[1] && twos[USUAL_COUNT_FRAMES - 1],
            "{twos:?}"
        );
        // Ties go to the larger count.
        let mut tied = UsualCount::default();
        assert!(tied.push(2));
        assert!(tied.push(3));
    }
}
