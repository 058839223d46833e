//! Where the subjects stand, estimated from what the camera saw: every frame's person boxes
//! with the camera's pose locate people in 3-D.
//!
//! Contract:
//! - one box is one measurement of a standing person (a vertical cylinder, `people`): its
//!   bottom edge's centre back-projected onto the floor (z = 0) is the near rim of the
//!   person's base, so the axis lies one radius further along the horizontal ray; the radius
//!   comes from the box width at that depth (a box cut by one side of the image keeps its
//!   inner edge, whose ray grazes the cylinder: the axis lies [`ASSUMED_RADIUS_M`] further
//!   towards the cut side, with that radius's spread in the covariance); the top edge's ray
//!   at the axis' distance (± the radius, the rim point that tops the box) gives the
//!   height. A box whose bottom, or both sides, touch the image border within [`EDGE_PX`]
//!   places no one (its feet or both edges are cut off); a box whose top touches it gives
//!   no height. Boxes whose feet lie at or above
//!   the horizon, further than [`MAX_RANGE_M`], or whose radius is outside
//!   `[min_radius_m, max_radius_m]` (a merged group is wider) are skipped.
//! - each measurement carries a covariance from the box-edge noise
//!   (`box_edge_sigma_px` + `box_edge_sigma_fraction` · box size), propagated through the
//!   ray geometry (depth along the ray, bearing across it); measurements are fused per
//!   subject in information form (their errors are independent frame to frame), and the
//!   reported uncertainty adds `systematic_sigma_m` (what the cylinder model misses).
//! - association: within one frame, boxes are matched greedily (closest pair first) to
//!   subjects within the [`GATE_CHI2`] Mahalanobis gate of their combined floor covariance
//!   and [`GATE_M`] on the floor; an unmatched box starts a new subject. Two subjects
//!   within the gate of each other are one person whose first boxes landed apart (depth
//!   noise grows with range): they are merged. So are a measurement and a subject, or two
//!   subjects, whose cylinders overlap by more than [`OVERLAP_FRACTION`] of their radii:
//!   no two people stand that close, and a late camera pose shifts a frame's boxes by more
//!   than their pixel noise.
//! - a subject counts its hits and its chances: frames in which, had the detector seen it,
//!   its box would have placed it — in the image clear of the border by twice the edge
//!   noise, neither merged into
//!   nor hiding behind the confirmed subjects nearer the camera (the detector's occlusion
//!   rule, [`crate::people::occlude`]). It is confirmed while hits ≥ half its chances, so a
//!   one-frame false positive fades, a person missed once stays, and a person hidden
//!   behind another from most viewpoints is not dropped for it. A subject placed by fewer
//!   than [`MIN_HIT_SHARE`] of the best-seen subject's frames is not confirmed either: a
//!   false positive that landed where no later frame can refute it (hidden behind the
//!   group) fades as the real people keep being seen.
//! - at most [`MAX_SUBJECTS`] subjects are kept. Pure and deterministic.

use serde::{Deserialize, Serialize};

use crate::camera::{CameraPose, Intrinsics};
use crate::people::{DetectorGeometry, StandingPerson, occlude, person_box};

/// Feet further than this (horizontally) from the camera are not trusted, m.
pub const MAX_RANGE_M: f64 = 15.0;
/// A measurement never belongs to a subject further than this on the floor, m.
pub const GATE_M: f64 = 1.2;
/// … and belongs to it only within this squared Mahalanobis distance (χ², 2 degrees of
/// freedom, 99 %) of their combined floor covariance.
pub const GATE_CHI2: f64 = 9.21;
/// The radius assumed for a person whose box a border cut, and its standard deviation, m.
const ASSUMED_RADIUS_M: f64 = 0.22;
const ASSUMED_RADIUS_SIGMA_M: f64 = 0.06;
/// Two cylinders whose axes are closer than this fraction of their radii's sum overlap
/// far more than two people can stand: they are one person, whatever the covariances say
/// (a late or biased camera pose shifts a whole frame's boxes by more than their pixel
/// noise, and the fused tracks grow too confident to gate it).
const OVERLAP_FRACTION: f64 = 0.8;
/// A predicted box must clear the image border by this many standard deviations of the
/// detector's edge noise to count as a chance (the noise can push a box onto the border,
/// where it places no one).
const CHANCE_MARGIN_SIGMAS: f64 = 2.0;
/// At most this many subjects are kept.
pub const MAX_SUBJECTS: usize = 32;
/// Boxes within this many pixels of the image border are cut off by it.
pub const EDGE_PX: f64 = 1.5;
/// A subject placed by fewer frames than this share of the best-seen subject's is a false
/// positive that happened to land where it cannot be checked (hidden behind the group, or
/// out of view from where the drone went since).
const MIN_HIT_SHARE: f64 = 0.1;
/// The height assumed before a subject's head was seen, m, and its standard deviation.
const DEFAULT_HEIGHT_M: f64 = 1.7;
const DEFAULT_HEIGHT_SIGMA_M: f64 = 0.15;

/// The estimator's knobs (`[search.model]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapTuning {
    /// Box-edge noise of the detector: σ = `box_edge_sigma_px` + `box_edge_sigma_fraction` ·
    /// the box's size along that axis, px.
    pub box_edge_sigma_px: f64,
    pub box_edge_sigma_fraction: f64,
    /// Error of the cylinder model itself (person shape, stance), added to every subject's
    /// position and height standard deviation, m.
    pub systematic_sigma_m: f64,
    /// Plausible person radii, m (a merged group's box is wider than `max_radius_m`).
    pub min_radius_m: f64,
    pub max_radius_m: f64,
}

impl Default for MapTuning {
    fn default() -> Self {
        Self {
            box_edge_sigma_px: 2.0,
            box_edge_sigma_fraction: 0.03,
            systematic_sigma_m: 0.05,
            min_radius_m: 0.08,
            max_radius_m: 0.45,
        }
    }
}

/// One subject as the map knows it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SubjectEstimate {
    /// The cylinder at the estimate's mean.
    pub person: StandingPerson,
    /// Covariance of the floor position (xx, xy, yy), m².
    pub floor_covariance_m2: [f64; 3],
    /// Standard deviation of the height, m.
    pub height_sigma_m: f64,
    /// Frames whose boxes placed this subject.
    pub hits: u32,
    /// Frames from whose pose its box would have been in view.
    pub chances: u32,
}

impl SubjectEstimate {
    /// The larger standard deviation of the floor position, m.
    pub fn floor_sigma_m(&self) -> f64 {
        let [a, b, c] = self.floor_covariance_m2;
        let half_trace = 0.5 * (a + c);
        let det = (a * c - b * b).max(0.0);
        (half_trace + (half_trace * half_trace - det).max(0.0).sqrt())
            .max(0.0)
            .sqrt()
    }
}

/// One box's measurement of a person.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Measurement {
    floor_m: [f64; 2],
    /// Floor covariance (xx, xy, yy), m².
    cov_m2: [f64; 3],
    /// The radius the box width gave (`None`: a side was cut by the border).
    radius_m: Option<f64>,
    /// Height and its variance, when the top edge is in the image.
    height: Option<(f64, f64)>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    /// Information matrix (xx, xy, yy) and vector of the floor position.
    info: [f64; 3],
    info_vec: [f64; 2],
    /// Inverse-variance sums of the height.
    height_info: f64,
    height_info_sum: f64,
    radius_sum_m: f64,
    radius_count: u32,
    hits: u32,
    chances: u32,
}

impl Track {
    fn new(m: &Measurement) -> Self {
        let mut t = Self {
            info: [0.0; 3],
            info_vec: [0.0; 2],
            height_info: 0.0,
            height_info_sum: 0.0,
            radius_sum_m: 0.0,
            radius_count: 0,
            hits: 0,
            chances: 1,
        };
        t.add(m);
        t
    }

    fn add(&mut self, m: &Measurement) {
        let [a, b, c] = m.cov_m2;
        let det = a * c - b * b;
        if det > 0.0 {
            let inv = [c / det, -b / det, a / det];
            for (sum, add) in self.info.iter_mut().zip(inv) {
                *sum += add;
            }
            self.info_vec[0] += inv[0] * m.floor_m[0] + inv[1] * m.floor_m[1];
            self.info_vec[1] += inv[1] * m.floor_m[0] + inv[2] * m.floor_m[1];
        }
        if let Some((h, var)) = m.height
            && var > 0.0
        {
            self.height_info += 1.0 / var;
            self.height_info_sum += h / var;
        }
        if let Some(r) = m.radius_m {
            self.radius_sum_m += r;
            self.radius_count += 1;
        }
        self.hits += 1;
    }

    /// Hits ≥ half the chances and ≥ [`MIN_HIT_SHARE`] of `max_hits`.
    fn confirmed(&self, max_hits: u32) -> bool {
        2 * u64::from(self.hits) >= u64::from(self.chances)
            && f64::from(self.hits) >= MIN_HIT_SHARE * f64::from(max_hits)
    }

    /// Folds another track of the same person in: information adds; the frames in which
    /// both were seen or could have been count once.
    fn absorb(&mut self, other: &Track) {
        for (a, b) in self.info.iter_mut().zip(other.info) {
            *a += b;
        }
        for (a, b) in self.info_vec.iter_mut().zip(other.info_vec) {
            *a += b;
        }
        self.height_info += other.height_info;
        self.height_info_sum += other.height_info_sum;
        self.radius_sum_m += other.radius_sum_m;
        self.radius_count = self.radius_count.saturating_add(other.radius_count);
        self.hits = self.hits.saturating_add(other.hits);
        self.chances = self.chances.max(other.chances).max(self.hits);
    }

    fn covariance_m2(&self) -> [f64; 3] {
        let [a, b, c] = self.info;
        let det = a * c - b * b;
        if det > 0.0 {
            [c / det, -b / det, a / det]
        } else {
            [1e6, 0.0, 1e6]
        }
    }

    fn floor_m(&self) -> [f64; 2] {
        let [a, b, c] = self.covariance_m2();
        [
            a * self.info_vec[0] + b * self.info_vec[1],
            b * self.info_vec[0] + c * self.info_vec[1],
        ]
    }

    fn person(&self) -> StandingPerson {
        StandingPerson {
            floor_m: self.floor_m(),
            radius_m: if self.radius_count > 0 {
                self.radius_sum_m / f64::from(self.radius_count)
            } else {
                ASSUMED_RADIUS_M
            },
            height_m: if self.height_info > 0.0 {
                self.height_info_sum / self.height_info
            } else {
                DEFAULT_HEIGHT_M
            },
        }
    }
}

/// The subjects seen so far (see the module contract).
#[derive(Debug, Clone)]
pub struct SubjectMap {
    intrinsics: Intrinsics,
    tuning: MapTuning,
    detector: DetectorGeometry,
    tracks: Vec<Track>,
    frames: u32,
}

impl SubjectMap {
    pub fn new(intrinsics: Intrinsics, tuning: MapTuning, detector: DetectorGeometry) -> Self {
        Self {
            intrinsics,
            tuning,
            detector,
            tracks: Vec::new(),
            frames: 0,
        }
    }

    /// The most frames any subject was placed by.
    fn max_hits(&self) -> u32 {
        self.tracks.iter().map(|t| t.hits).max().unwrap_or(0)
    }

    /// Frames folded in so far.
    pub fn frames(&self) -> u32 {
        self.frames
    }

    /// One box's measurement, or `None` when the box cannot place a person.
    fn measure(&self, camera: &CameraPose, b: [f64; 4]) -> Option<Measurement> {
        let k = &self.intrinsics;
        let [u0, v0, u1, v1] = b;
        if !b.iter().all(|v| v.is_finite()) || u1 <= u0 || v1 <= v0 {
            return None;
        }
        let width_px = f64::from(k.width_px);
        let height_px = f64::from(k.height_px);
        let (cut_left, cut_right) = (u0 <= EDGE_PX, u1 >= width_px - EDGE_PX);
        if v1 >= height_px - EDGE_PX || (cut_left && cut_right) {
            return None;
        }
        // A box cut at one side keeps its inner edge: the ray through it grazes the
        // cylinder, whose axis lies an (assumed) radius further towards the cut side.
        let cut = cut_left || cut_right;
        let cam = camera.position_world_m;
        let uc = if cut_left {
            u1
        } else if cut_right {
            u0
        } else {
            0.5 * (u0 + u1)
        };
        let foot_dir = camera.world_from_camera_dir(k.ray_camera(uc, v1));
        if foot_dir[2] >= -1e-6 || !(cam[2].is_finite() && cam[2] > 0.0) {
            return None;
        }
        let t = cam[2] / -foot_dir[2];
        let near = [cam[0] + t * foot_dir[0], cam[1] + t * foot_dir[1]];
        let (dx, dy) = (near[0] - cam[0], near[1] - cam[1]);
        let range_m = dx.hypot(dy);
        if !(range_m.is_finite() && range_m > 1e-6 && range_m <= MAX_RANGE_M) {
            return None;
        }
        let depth_m = t * (k.ray_camera(uc, v1)[2]);
        let measured_radius_m = (!cut).then(|| 0.5 * (u1 - u0) * depth_m / k.fx_px);
        if let Some(r) = measured_radius_m
            && !(self.tuning.min_radius_m..=self.tuning.max_radius_m).contains(&r)
        {
            return None;
        }
        let radius_m = measured_radius_m.unwrap_or(ASSUMED_RADIUS_M);
        let (ux, uy) = (dx / range_m, dy / range_m);
        let axis_range_m = range_m + radius_m;
        // Towards the cut side across the ray: the camera's left (−u) is the ray turned
        // anticlockwise seen from above.
        let side = if cut_left {
            1.0
        } else if cut_right {
            -1.0
        } else {
            0.0
        };
        let mut floor_m = [
            cam[0] + axis_range_m * ux - side * radius_m * uy,
            cam[1] + axis_range_m * uy + side * radius_m * ux,
        ];
        if cut {
            // Off the optical axis the grazing ray and the lowest rim point part ways:
            // solve for the axis whose cylinder's box has this inner edge and bottom.
            floor_m = self.solve_cut_axis(camera, floor_m, radius_m, cut_left, uc, v1)?;
        }
        // Pixel noise through the ray geometry: the foot's depth changes with v1 as
        // d(range)/dθ = (range² + h²)/h per radian of depression; across the ray the bearing
        // changes with u by range per radian.
        let sigma =
            |size: f64| self.tuning.box_edge_sigma_px + self.tuning.box_edge_sigma_fraction * size;
        let sigma_v = sigma(v1 - v0);
        let sigma_u = sigma(u1 - u0) / std::f64::consts::SQRT_2;
        let h = cam[2];
        let sigma_along = (range_m * range_m + h * h) / h * sigma_v / k.fy_px;
        let sigma_across = axis_range_m * sigma_u / k.fx_px;
        // An assumed radius adds its own spread along and across the ray.
        let radius_var = if cut {
            ASSUMED_RADIUS_SIGMA_M.powi(2)
        } else {
            0.0
        };
        let (sa2, sc2) = (
            sigma_along * sigma_along + radius_var,
            sigma_across * sigma_across + radius_var,
        );
        let cov_m2 = [
            sa2 * ux * ux + sc2 * uy * uy,
            (sa2 - sc2) * ux * uy,
            sa2 * uy * uy + sc2 * ux * ux,
        ];
        let height = (v0 > EDGE_PX).then(|| {
            let top_dir = camera.world_from_camera_dir(k.ray_camera(uc, v0));
            let horizontal = top_dir[0].hypot(top_dir[1]);
            let slope = top_dir[2] / horizontal.max(1e-9);
            // The rim point that tops the box: the near one when looking up at the head,
            // the far one when looking down on it.
            let rim_range_m = if slope > 0.0 {
                axis_range_m - radius_m
            } else {
                axis_range_m + radius_m
            };
            let height_m = h + rim_range_m * slope;
            let sigma_h = rim_range_m * sigma(v1 - v0) / k.fy_px + slope.abs() * sigma_along;
            (height_m, sigma_h * sigma_h)
        });
        Some(Measurement {
            floor_m,
            cov_m2,
            radius_m: measured_radius_m,
            height: height.filter(|(h, _)| (0.3..=2.5).contains(h)),
        })
    }

    /// The floor position of a cylinder of `radius_m` whose box from `camera` has its
    /// inner edge at column `u_px` (the right edge when `cut_left`) and its bottom at row
    /// `v_px`: Newton's method on the box from `guess_m`, `None` if it does not settle.
    fn solve_cut_axis(
        &self,
        camera: &CameraPose,
        guess_m: [f64; 2],
        radius_m: f64,
        cut_left: bool,
        u_px: f64,
        v_px: f64,
    ) -> Option<[f64; 2]> {
        let k = &self.intrinsics;
        let residual = |floor_m: [f64; 2]| -> Option<[f64; 2]> {
            let person = StandingPerson {
                floor_m,
                radius_m,
                height_m: DEFAULT_HEIGHT_M,
            };
            let b = person_box(&person, camera, k)?;
            let inner = if cut_left { b[2] } else { b[0] };
            Some([inner - u_px, b[3] - v_px])
        };
        const STEP_M: f64 = 0.01;
        let mut a = guess_m;
        for _ in 0..8 {
            let r = residual(a)?;
            if r[0].abs() < 0.05 && r[1].abs() < 0.05 {
                return Some(a);
            }
            let rx = residual([a[0] + STEP_M, a[1]])?;
            let ry = residual([a[0], a[1] + STEP_M])?;
            let j = [
                [(rx[0] - r[0]) / STEP_M, (ry[0] - r[0]) / STEP_M],
                [(rx[1] - r[1]) / STEP_M, (ry[1] - r[1]) / STEP_M],
            ];
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            if !(det.is_finite() && det.abs() > 1e-9) {
                return None;
            }
            let dx = (j[1][1] * r[0] - j[0][1] * r[1]) / det;
            let dy = (-j[1][0] * r[0] + j[0][0] * r[1]) / det;
            // At most half a metre a step: far from the guess the box model has no say.
            let scale = (0.5 / dx.hypot(dy)).min(1.0);
            a = [a[0] - scale * dx, a[1] - scale * dy];
        }
        let r = residual(a)?;
        (r[0].abs() < 0.5 && r[1].abs() < 0.5).then_some(a)
    }

    /// Whether subject `j`'s box, had the detector seen it from `camera`, would have placed
    /// it: inside the image clear of the border and untouched by the occlusion rule among
    /// the confirmed subjects.
    fn measurable(&self, camera: &CameraPose, j: usize, confirmed: &[bool]) -> bool {
        let k = &self.intrinsics;
        let mut boxes = Vec::new();
        let mut distances = Vec::new();
        let mut slot = None;
        for (i, track) in self.tracks.iter().enumerate() {
            if i != j && !confirmed[i] {
                continue;
            }
            let person = track.person();
            let Some(b) = person_box(&person, camera, k) else {
                if i == j {
                    return false;
                }
                continue;
            };
            if i == j {
                slot = Some(boxes.len());
            }
            boxes.push(b);
            distances.push(
                (person.floor_m[0] - camera.position_world_m[0])
                    .hypot(person.floor_m[1] - camera.position_world_m[1]),
            );
        }
        let Some(slot) = slot else { return false };
        let own = boxes[slot];
        let margin = |size: f64| {
            EDGE_PX
                + CHANCE_MARGIN_SIGMAS
                    * (self.tuning.box_edge_sigma_px + self.tuning.box_edge_sigma_fraction * size)
        };
        let (w, h) = (own[2] - own[0], own[3] - own[1]);
        let inside = own[0] > margin(w)
            && own[2] < f64::from(k.width_px) - margin(w)
            && own[3] < f64::from(k.height_px) - margin(h)
            && own[3] > 0.0;
        // Seen unmerged: its slot kept its own box, and no nearer box swallowed it.
        let seen = occlude(&boxes, &distances, &self.detector);
        inside && seen[slot] == Some(own)
    }

    /// Squared Mahalanobis distance between a floor point with covariance `cov_m2` and a
    /// track's estimate: their covariances add, each with the systematic error (the
    /// cylinder model's and the camera pose's, shared by all boxes of a frame, so fusing
    /// frames does not shrink it).
    fn mahalanobis2(&self, track: &Track, floor_m: [f64; 2], cov_m2: [f64; 3]) -> f64 {
        let sys2 = 2.0 * self.tuning.systematic_sigma_m.powi(2);
        let t = track.covariance_m2();
        let f = track.floor_m();
        let (a, b, c) = (
            t[0] + cov_m2[0] + sys2,
            t[1] + cov_m2[1],
            t[2] + cov_m2[2] + sys2,
        );
        let det = a * c - b * b;
        let (dx, dy) = (floor_m[0] - f[0], floor_m[1] - f[1]);
        if det <= 0.0 {
            return f64::INFINITY;
        }
        (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
    }

    /// The floor distance between `track` and a point with covariance `cov_m2` and radius
    /// `radius_m`, when they are one person (see the contract): within the Mahalanobis gate
    /// or overlapping, and within [`GATE_M`].
    fn same_person(
        &self,
        track: &Track,
        floor_m: [f64; 2],
        cov_m2: [f64; 3],
        radius_m: f64,
    ) -> Option<f64> {
        let f = track.floor_m();
        let d = (f[0] - floor_m[0]).hypot(f[1] - floor_m[1]);
        let overlap = d < OVERLAP_FRACTION * (track.person().radius_m + radius_m);
        ((overlap || self.mahalanobis2(track, floor_m, cov_m2) <= GATE_CHI2) && d <= GATE_M)
            .then_some(d)
    }

    /// Folds one frame's boxes, seen from `camera`, into the map.
    pub fn update(&mut self, camera: &CameraPose, boxes: &[[f64; 4]]) {
        self.frames = self.frames.saturating_add(1);
        let max_hits = self.max_hits();
        let confirmed: Vec<bool> = self.tracks.iter().map(|t| t.confirmed(max_hits)).collect();
        let chances: Vec<bool> = (0..self.tracks.len())
            .map(|j| self.measurable(camera, j, &confirmed))
            .collect();
        for (track, chance) in self.tracks.iter_mut().zip(chances) {
            if chance {
                track.chances = track.chances.saturating_add(1);
            }
        }
        let measurements: Vec<Measurement> = boxes
            .iter()
            .filter_map(|b| self.measure(camera, *b))
            .collect();
        // Greedy association, closest pair first; one box per subject per frame.
        let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
        for (i, m) in measurements.iter().enumerate() {
            for (j, t) in self.tracks.iter().enumerate() {
                // Ranked by floor distance: by Mahalanobis distance a young, uncertain
                // track would win the boxes of an established one and split the person.
                let radius_m = m.radius_m.unwrap_or(ASSUMED_RADIUS_M);
                if let Some(d) = self.same_person(t, m.floor_m, m.cov_m2, radius_m) {
                    pairs.push((d, i, j));
                }
            }
        }
        pairs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut box_used = vec![false; measurements.len()];
        let mut track_used = vec![false; self.tracks.len()];
        for (_, i, j) in pairs {
            if box_used[i] || track_used[j] {
                continue;
            }
            box_used[i] = true;
            track_used[j] = true;
            self.tracks[j].add(&measurements[i]);
        }
        for (m, used) in measurements.iter().zip(box_used) {
            if !used && self.tracks.len() < MAX_SUBJECTS {
                self.tracks.push(Track::new(m));
            }
        }
        self.merge_duplicates();
    }

    /// Merges subjects within the gate of each other, older first (see the contract).
    fn merge_duplicates(&mut self) {
        let mut i = 0;
        while i < self.tracks.len() {
            let mut j = i + 1;
            while j < self.tracks.len() {
                let (a, b) = (&self.tracks[i], &self.tracks[j]);
                let b_person = b.person();
                if self
                    .same_person(a, b_person.floor_m, b.covariance_m2(), b_person.radius_m)
                    .is_some()
                {
                    let b = self.tracks.remove(j);
                    self.tracks[i].absorb(&b);
                } else {
                    j += 1;
                }
            }
            i += 1;
        }
    }

    /// The confirmed subjects (hits ≥ half their chances), in the order first seen.
    pub fn subjects(&self) -> Vec<SubjectEstimate> {
        let sys2 = self.tuning.systematic_sigma_m.powi(2);
        self.tracks
            .iter()
            .filter(|t| t.confirmed(self.max_hits()))
            .map(|t| {
                let [a, b, c] = t.covariance_m2();
                SubjectEstimate {
                    person: t.person(),
                    floor_covariance_m2: [a + sys2, b, c + sys2],
                    height_sigma_m: if t.height_info > 0.0 {
                        (1.0 / t.height_info + sys2).sqrt()
                    } else {
                        DEFAULT_HEIGHT_SIGMA_M
                    },
                    hits: t.hits,
                    chances: t.chances,
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::people::{DetectorGeometry, visible_boxes};

    fn camera(x: f64, y: f64, z: f64, yaw_rad: f64) -> CameraPose {
        CameraPose {
            position_world_m: [x, y, z],
            yaw_rad,
            tilt_rad: 0.0,
        }
    }

    fn row() -> Vec<StandingPerson> {
        vec![
            StandingPerson {
                floor_m: [-1.4, 3.9],
                radius_m: 0.225,
                height_m: 1.75,
            },
            StandingPerson {
                floor_m: [0.1, 3.6],
                radius_m: 0.21,
                height_m: 1.62,
            },
            StandingPerson {
                floor_m: [1.5, 3.3],
                radius_m: 0.225,
                height_m: 1.70,
            },
        ]
    }

    #[test]
    fn noise_free_boxes_place_each_person_within_a_few_centimetres() {
        let k = Intrinsics::BEBOP2;
        let people = row();
        let mut map = SubjectMap::new(k, MapTuning::default(), DetectorGeometry::default());
        let cam = camera(0.0, -0.5, 1.0, std::f64::consts::FRAC_PI_2);
        map.update(
            &cam,
            &visible_boxes(&people, &cam, &k, &DetectorGeometry::default()),
        );
        let subjects = map.subjects();
        assert_eq!(subjects.len(), 3);
        for (s, p) in subjects.iter().zip(&people) {
            let d = (s.person.floor_m[0] - p.floor_m[0]).hypot(s.person.floor_m[1] - p.floor_m[1]);
            assert!(d < 0.08, "{s:?} vs {p:?}: {d} m");
            assert!(
                (s.person.height_m - p.height_m).abs() < 0.08,
                "{s:?} vs {p:?}"
            );
            // The reported uncertainty covers the error.
            assert!(d < 3.0 * s.floor_sigma_m() + 0.02, "{s:?}: {d} m");
        }
    }

    #[test]
    fn a_one_frame_ghost_fades_and_a_person_missed_once_stays() {
        let k = Intrinsics::BEBOP2;
        let people = row();
        let g = DetectorGeometry::default();
        let mut map = SubjectMap::new(k, MapTuning::default(), DetectorGeometry::default());
        let cam = camera(0.0, -0.5, 1.0, std::f64::consts::FRAC_PI_2);
        let mut boxes = visible_boxes(&people, &cam, &k, &g);
        // A ghost person box far from everyone, in the first frame only.
        boxes.push([60.0, 150.0, 100.0, 300.0]);
        map.update(&cam, &boxes);
        assert_eq!(map.subjects().len(), 4);
        for _ in 0..2 {
            map.update(&cam, &visible_boxes(&people, &cam, &k, &g));
        }
        assert_eq!(map.subjects().len(), 3, "{:?}", map.subjects());
        // The middle person missed in one frame out of four stays.
        let mut missed = visible_boxes(&people, &cam, &k, &g);
        missed.remove(1);
        map.update(&cam, &missed);
        assert_eq!(map.subjects().len(), 3);
    }

    /// The detector's box-edge noise, σ = 2 px + 3 % of the box's size, on every edge.
    fn jitter(boxes: &[[f64; 4]], rng: &mut rand_chacha::ChaCha8Rng) -> Vec<[f64; 4]> {
        use rand::RngExt;
        boxes
            .iter()
            .map(|b| {
                let (w, h) = (b[2] - b[0], b[3] - b[1]);
                let mut n = |size: f64| -> f64 {
                    let z: f64 = rng.sample(rand_distr::StandardNormal);
                    z * (2.0 + 0.03 * size)
                };
                [b[0] + n(w), b[1] + n(h), b[2] + n(w), b[3] + n(h)]
            })
            .collect()
    }

    #[test]
    fn noisy_boxes_of_a_row_seen_from_a_path_stay_one_subject_per_person() {
        use rand::SeedableRng;
        let k = Intrinsics::BEBOP2;
        let people = row();
        let g = DetectorGeometry::default();
        // Depth noise at 4 m is ~0.25 m a frame: the gate must follow the ray's covariance.
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut map = SubjectMap::new(k, MapTuning::default(), g);
            for i in 0..12 {
                let x = -1.0 + 2.0 * f64::from(i) / 11.0;
                let cam = camera(x, -0.5, 1.2, std::f64::consts::FRAC_PI_2 + 0.1 * (0.5 - x));
                map.update(
                    &cam,
                    &jitter(&visible_boxes(&people, &cam, &k, &g), &mut rng),
                );
            }
            let subjects = map.subjects();
            assert_eq!(subjects.len(), 3, "seed {seed}: {subjects:?}");
            for p in &people {
                let d = subjects
                    .iter()
                    .map(|s| {
                        (s.person.floor_m[0] - p.floor_m[0])
                            .hypot(s.person.floor_m[1] - p.floor_m[1])
                    })
                    .fold(f64::INFINITY, f64::min);
                assert!(d < 0.25, "seed {seed}: {p:?} placed {d} m off");
            }
        }
    }

    #[test]
    fn frames_seen_from_a_late_camera_pose_stay_one_subject_per_person() {
        use rand::{RngExt, SeedableRng};
        let k = Intrinsics::BEBOP2;
        let people = row();
        let g = DetectorGeometry::default();
        // Hovering at five viewpoints, 15 frames each, with the pose the map is told off
        // by up to ±6 cm per viewpoint (a video pose a quarter second late while the
        // drone settles): every box of the viewpoint shifts together.
        for seed in 0..20 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut map = SubjectMap::new(k, MapTuning::default(), g);
            for i in 0..5 {
                let x = -1.0 + 0.5 * f64::from(i);
                let truth = camera(x, -0.5, 1.2, std::f64::consts::FRAC_PI_2 + 0.1 * (0.5 - x));
                let mut told = truth;
                told.position_world_m[0] += rng.random_range(-0.06..0.06);
                told.position_world_m[1] += rng.random_range(-0.06..0.06);
                for _ in 0..15 {
                    let boxes = jitter(&visible_boxes(&people, &truth, &k, &g), &mut rng);
                    map.update(&told, &boxes);
                }
            }
            let subjects = map.subjects();
            assert_eq!(subjects.len(), 3, "seed {seed}: {subjects:?}");
        }
    }

    #[test]
    fn a_person_hidden_behind_another_from_most_viewpoints_stays() {
        let k = Intrinsics::BEBOP2;
        let g = DetectorGeometry::default();
        let front = StandingPerson {
            floor_m: [0.0, 3.0],
            radius_m: 0.22,
            height_m: 1.7,
        };
        let back = StandingPerson {
            floor_m: [0.6, 4.2],
            radius_m: 0.22,
            height_m: 1.6,
        };
        let people = [front, back];
        let mut map = SubjectMap::new(k, MapTuning::default(), g);
        // Seen apart once, from the side …
        let side = camera(1.2, -0.5, 1.2, (4.1f64).atan2(-0.9));
        assert_eq!(visible_boxes(&people, &side, &k, &g).len(), 2);
        map.update(&side, &visible_boxes(&people, &side, &k, &g));
        // … then five times from where the front person hides (or swallows) the back one.
        let behind = camera(-1.75, -0.5, 1.2, (3.5f64).atan2(1.75));
        assert_eq!(visible_boxes(&people, &behind, &k, &g).len(), 1);
        for _ in 0..5 {
            map.update(&behind, &visible_boxes(&people, &behind, &k, &g));
        }
        assert_eq!(map.subjects().len(), 2, "{:?}", map.subjects());
    }

    #[test]
    fn a_ghost_where_it_cannot_be_checked_fades_as_the_others_are_seen_again() {
        let k = Intrinsics::BEBOP2;
        let people = row();
        let g = DetectorGeometry::default();
        let mut map = SubjectMap::new(k, MapTuning::default(), g);
        let cam = camera(0.0, -0.5, 1.0, std::f64::consts::FRAC_PI_2);
        // A false positive inside the right-hand person's box: it back-projects far behind
        // them, where a real person would be hidden from here, so no frame can refute it.
        let mut boxes = visible_boxes(&people, &cam, &k, &g);
        boxes.push([600.0, 150.0, 640.0, 300.0]);
        map.update(&cam, &boxes);
        assert_eq!(map.subjects().len(), 4);
        for _ in 0..9 {
            map.update(&cam, &visible_boxes(&people, &cam, &k, &g));
        }
        assert_eq!(
            map.subjects().len(),
            4,
            "seen once in ten frames is a tenth"
        );
        map.update(&cam, &visible_boxes(&people, &cam, &k, &g));
        assert_eq!(map.subjects().len(), 3, "{:?}", map.subjects());
    }

    #[test]
    fn cut_off_and_degenerate_boxes_place_no_one() {
        let k = Intrinsics::BEBOP2;
        let mut map = SubjectMap::new(k, MapTuning::default(), DetectorGeometry::default());
        let cam = camera(0.0, -0.5, 1.0, std::f64::consts::FRAC_PI_2);
        map.update(
            &cam,
            &[
                // Cut at both sides, and at the bottom (feet unseen).
                [0.0, 100.0, 856.0, 300.0],
                [100.0, 100.0, 150.0, 480.0],
                [300.0, 100.0, 290.0, 300.0],
                [f64::NAN, 0.0, 1.0, 1.0],
                // Feet above the horizon.
                [400.0, 50.0, 430.0, 120.0],
            ],
        );
        assert!(map.subjects().is_empty());
    }

    #[test]
    fn a_person_cut_by_the_image_side_is_placed_from_the_inner_edge() {
        let k = Intrinsics::BEBOP2;
        let g = DetectorGeometry::default();
        for (x, cut_left) in [(-3.2, true), (3.2, false)] {
            let person = StandingPerson {
                floor_m: [x, 3.6],
                radius_m: 0.25,
                height_m: 1.7,
            };
            let cam = camera(0.0, -0.5, 1.2, std::f64::consts::FRAC_PI_2);
            let boxes = visible_boxes(&[person], &cam, &k, &g);
            assert_eq!(boxes.len(), 1);
            let cut = if cut_left {
                boxes[0][0] <= EDGE_PX
            } else {
                boxes[0][2] >= f64::from(k.width_px) - EDGE_PX
            };
            assert!(cut, "{boxes:?}");
            let mut map = SubjectMap::new(k, MapTuning::default(), g);
            map.update(&cam, &boxes);
            let subjects = map.subjects();
            assert_eq!(subjects.len(), 1, "{boxes:?}");
            let s = subjects[0];
            let d = (s.person.floor_m[0] - x).hypot(s.person.floor_m[1] - 3.6);
            // The radius is assumed (0.22 m against 0.25 m): a few centimetres off, within
            // the reported uncertainty.
            assert!(d < 0.1, "{s:?}: {d} m");
            assert!(d < 3.0 * s.floor_sigma_m(), "{s:?}: {d} m");
        }
    }
}
