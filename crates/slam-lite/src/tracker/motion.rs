//! VO's motion against the telemetry's dead reckoning: the check a VO pose
//! passes before it enters the filter, and the points of its map's path it
//! is checked from (see `PoseTracker::vo_motion_check`).

use super::*;

/// VO's horizontal motion against the telemetry's dead reckoning is refused
/// beyond this normalised squared difference (the 99.7 % point of χ²₂, as
/// `vision_gate_chi2` is of χ²₃).
const VO_MOTION_GATE_CHI2: f64 = 11.6;

/// VO's noise from one pose of a map to another, m, its drift counted
/// apart (`vo_drift_fraction`): the motion check's, whatever weight
/// `vo_position_sigma_m` gives VO's poses in the filter (a flight that
/// weighs VO down must not blind the check).
const VO_RELATIVE_SIGMA_M: f64 = 0.03;
/// VO's motion is checked against the dead reckoning from the map's start
/// and from points of its recent path, one at most this often, ns ...
const VO_MOTION_SAMPLE_NS: u64 = 250 * NS_PER_MS;
/// ... where the telemetry's newest velocity is at most this old, s ...
const VO_MOTION_FRESH_SAMPLE_S: f64 = 0.05;
/// ... at least this old (but the map's start), ns ...
const VO_MOTION_MIN_WINDOW_NS: u64 = 500 * NS_PER_MS;
/// ... and kept this long, ns: a window that began before a change of speed
/// carries the held telemetry's lag at that change for good, and a short
/// one shows a map that under-reports slow flight sooner.
const VO_MOTION_WINDOW_NS: u64 = 4_000 * NS_PER_MS;

/// A point VO's motion is checked from: when, VO's body position, and the
/// telemetry's dead reckoning then (the map's start carries the sigma of
/// what the map stands on, `PoseTracker::vo_anchor_sigma_m`).
#[derive(Debug, Clone, Copy)]
pub(super) struct MotionFrom {
    pub(super) t_ns: u64,
    /// VO's position then (its path is checked from it).
    pub(super) position_m: Vector3<f64>,
    /// The filter's position then, before that VO pose entered it: where
    /// the dead reckoning restarts from when VO's path is refused (a new
    /// map's first pose can be far off and still pass the gate at the map's
    /// large sigma: on rendered lossy video 1.1 m, tests/lossy_video_slam.rs).
    pub(super) filter_position_m: Vector3<f64>,
    pub(super) dead_reckoning: DeadReckoning,
}

/// What [`PoseTracker::vo_motion_check`] found.
#[derive(Debug, Clone, Copy)]
pub(super) enum MotionCheck {
    /// Within the gate over every window; by how much VO's path exceeds
    /// the dead reckoning's own error over the worst of them, m (a floor
    /// under the sigma: one of the two is that far off).
    Agrees { excess_m: f64 },
    /// VO's path left the telemetry's: where the dead reckoning from VO's
    /// map start puts the body (x, y), and that position's sigma.
    Disagrees {
        dead_reckoned_m: [f64; 2],
        sigma_m: f64,
    },
}

impl PoseTracker {
    /// Whether VO's motion since [`Self::vo_motion_from`] agrees with the
    /// telemetry's dead reckoning over the same time (the filter predicted
    /// to this frame): the normalised squared difference of the two
    /// horizontal paths at most [`VO_MOTION_GATE_CHI2`], with the dead
    /// reckoning's error (its bias and white noise, δ's sigma turning the
    /// path, a held sample's lag), VO's relative noise
    /// ([`VO_RELATIVE_SIGMA_M`] at both ends) and its drift along the path. VO's absolute gate cannot
    /// see a map that holds still or under-reports the motion while the
    /// drone flies (an initialisation on a lagging dead-reckoned baseline,
    /// concealed video): its poses stay within the filter's growing sigma,
    /// and each pulls the estimate back. On the Bebop emulator at 20 % loss
    /// VO held a pose still, at 150–250 inliers, while the drone flew 0.8 m
    /// (6 sigmas); in another flight a map under-reported 0.2 m/s for 14 s
    /// and the drone flew 1.1 m past the fence at 7 sigmas. When they
    /// disagree, also where the dead reckoning from the filter's position at
    /// VO's starting point puts the body, at that point's sigma and the dead
    /// reckoning's.
    /// Agrees without telemetry (no independent motion to check against).
    pub(super) fn vo_motion_check(&self, position_m: &Vector3<f64>) -> MotionCheck {
        let Some(start) = self.vo_motion_from.front().copied() else {
            return MotionCheck::Agrees { excess_m: 0.0 };
        };
        if !self.filter.has_telemetry() {
            return MotionCheck::Agrees { excess_m: 0.0 };
        }
        let now = self.filter.dead_reckoning();
        let heading_sigma_rad = self.filter.yaw_offset_sigma_rad();
        let mut excess_m: f64 = 0.0;
        let t_ns = self.filter.t_ns().unwrap_or(start.t_ns);
        for (index, from) in self.vo_motion_from.iter().enumerate() {
            // A short window sees VO's frame-to-frame noise, not its map.
            if index > 0 && from.t_ns.saturating_add(VO_MOTION_MIN_WINDOW_NS) > t_ns {
                continue;
            }
            let dead_reckoned_path_m = now.displacement_m - from.dead_reckoning.displacement_m;
            let vo_path_m = position_m - from.position_m;
            let mismatch_m = vo_path_m - dead_reckoned_path_m;
            let dead_reckoning_sigma_m =
                now.horizontal_sigma_since_m(&from.dead_reckoning, heading_sigma_rad);
            let variance_m2 = dead_reckoning_sigma_m.powi(2)
                + 2.0 * VO_RELATIVE_SIGMA_M.powi(2)
                + (self.config.vo_drift_fraction * vo_path_m.norm()).powi(2);
            // Horizontal only: the telemetry's altitude measures the height
            // directly, and a height sway is what a held vertical speed
            // follows worst.
            let mismatch_m2 = mismatch_m.x.powi(2) + mismatch_m.y.powi(2);
            if mismatch_m2 / variance_m2 > VO_MOTION_GATE_CHI2 {
                let dead_reckoned_m = start.filter_position_m
                    + (now.displacement_m - start.dead_reckoning.displacement_m);
                let since_start_m =
                    now.horizontal_sigma_since_m(&start.dead_reckoning, heading_sigma_rad);
                return MotionCheck::Disagrees {
                    dead_reckoned_m: [dead_reckoned_m.x, dead_reckoned_m.y],
                    // The map stands on its anchor, as uncertain as that was.
                    sigma_m: self.vo_anchor_sigma_m.hypot(since_start_m),
                };
            }
            excess_m = excess_m.max((mismatch_m2 - variance_m2).max(0.0).sqrt());
        }
        MotionCheck::Agrees { excess_m }
    }

    /// Forgets where VO's motion was checked from, and what it found: for a
    /// new map or an anchoring.
    pub(super) fn restart_vo_motion(&mut self) {
        self.vo_motion_from.clear();
        self.vo_motion_excess_m = 0.0;
    }

    /// Keeps a point of VO's path to check its motion from: one per
    /// [`VO_MOTION_SAMPLE_NS`], on a frame right after a velocity sample,
    /// those older than [`VO_MOTION_WINDOW_NS`] dropped (the map's start
    /// stays).
    pub(super) fn record_vo_motion(&mut self, t_ns: u64, position_m: Vector3<f64>) {
        let Some(newest) = self.vo_motion_from.back() else {
            return;
        };
        let dead_reckoning = self.filter.dead_reckoning();
        // Right after a velocity sample the dead reckoning has no change
        // of speed left unseen: a window starts best there.
        if t_ns >= newest.t_ns.saturating_add(VO_MOTION_SAMPLE_NS)
            && dead_reckoning.sample_age_s <= VO_MOTION_FRESH_SAMPLE_S
        {
            self.vo_motion_from.push_back(MotionFrom {
                t_ns,
                position_m,
                filter_position_m: self.filter.position_m(),
                dead_reckoning,
            });
        }
        while self.vo_motion_from.len() > 1
            && self.vo_motion_from[1]
                .t_ns
                .saturating_add(VO_MOTION_WINDOW_NS)
                < t_ns
        {
            self.vo_motion_from.remove(1);
        }
    }
}
