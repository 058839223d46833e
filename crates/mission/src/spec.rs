//! What a mission is told before take-off.
//!
//! Contract: a [`MissionPlan`] is what the user states for a flight (a mission
//! file's facts, or a simulated scene's): planner and seed, the search box and
//! budgets, the take-off spot, the reference, how many people the photo should
//! show, the airframe and how late the pose is. [`MissionSpec::from_plan`]
//! derives the rest (the camera, the planner's seed, the controller's config)
//! the same way for every flight, simulated or real. Pure values.

use serde::{Deserialize, Serialize};
use skyframe_composition::Reference;
use skyframe_control::ControlConfig;
use skyframe_viewpoint::SearchConfig;

use crate::airframe::DynamicsParams;
use crate::camera::Intrinsics;
use crate::planner::PlannerKind;

/// How many people the photo should show: the scorer counts the missing ones
/// as lost (`expected_subjects` of the composition crate's `ScoreConfig`).
/// Written `"detections"` or a number in a mission file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExpectedSubjects {
    /// As many as the detections show at the search's entry point (the
    /// median box count of a few frames there): the people the camera sees
    /// from the box. With none after [`crate::step::SUBJECTS_WAIT_S`] the
    /// mission lands without a search.
    #[default]
    FromDetections,
    /// A number the user states (1 to [`MAX_EXPECTED_SUBJECTS`]).
    Count(usize),
}

/// The most people a mission file may name.
pub const MAX_EXPECTED_SUBJECTS: usize = 64;

const EXPECTED_SUBJECTS_RULE: &str = "\"detections\" or a number of people from 1 to 64";

impl Serialize for ExpectedSubjects {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::FromDetections => serializer.serialize_str("detections"),
            Self::Count(n) => serializer.serialize_u64(*n as u64),
        }
    }
}

impl<'de> Deserialize<'de> for ExpectedSubjects {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = ExpectedSubjects;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "expected_subjects: {EXPECTED_SUBJECTS_RULE}")
            }

            fn visit_str<E: serde::de::Error>(self, word: &str) -> Result<Self::Value, E> {
                if word == "detections" {
                    Ok(ExpectedSubjects::FromDetections)
                } else {
                    Err(E::custom(format!(
                        "expected_subjects = {word:?}: must be {EXPECTED_SUBJECTS_RULE}"
                    )))
                }
            }

            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<Self::Value, E> {
                match usize::try_from(n) {
                    Ok(n) if (1..=MAX_EXPECTED_SUBJECTS).contains(&n) => {
                        Ok(ExpectedSubjects::Count(n))
                    }
                    _ => Err(E::custom(format!(
                        "expected_subjects = {n}: must be {EXPECTED_SUBJECTS_RULE}"
                    ))),
                }
            }

            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<Self::Value, E> {
                self.visit_i64(i64::try_from(n).unwrap_or(i64::MAX))
            }

            fn visit_f64<E: serde::de::Error>(self, n: f64) -> Result<Self::Value, E> {
                Err(E::custom(format!(
                    "expected_subjects = {n}: must be {EXPECTED_SUBJECTS_RULE}"
                )))
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

/// What the user states for one flight.
#[derive(Debug, Clone)]
pub struct MissionPlan {
    pub planner: PlannerKind,
    /// The planner's seed (a simulated flight also seeds its world with it).
    pub seed: u64,
    /// Budgets, tuning and the search box (`search.search_box`).
    pub search: SearchConfig,
    /// Where the drone takes off (floor x, y in the marker's world), m.
    pub takeoff_m: [f64; 2],
    pub reference: Reference,
    pub expected_subjects: ExpectedSubjects,
    /// The airframe model the observer predicts with and the limits come from.
    pub airframe: DynamicsParams,
    /// How the position loop is tuned for how late the pose is.
    pub tuning: ControlTuning,
    /// The drone lands after this much mission time, s.
    pub max_mission_s: f64,
}

impl MissionSpec {
    /// The spec of a plan: the Bebop 2 stream's camera, a planner seed
    /// independent of the world's, and the controller configured for the
    /// box, the take-off spot, the airframe and the tuning ([`control_config`]).
    pub fn from_plan(plan: &MissionPlan) -> Self {
        let intrinsics = Intrinsics::BEBOP2;
        Self {
            planner: plan.planner,
            planner_seed: plan
                .seed
                .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                .wrapping_add(1),
            takeoff_m: plan.takeoff_m,
            reference: plan.reference.clone(),
            expected_subjects: plan.expected_subjects,
            control: control_config(
                &plan.search,
                plan.takeoff_m,
                &plan.airframe,
                &intrinsics,
                plan.tuning,
            ),
            search: plan.search.clone(),
            intrinsics,
            airframe: plan.airframe,
            max_mission_s: plan.max_mission_s,
        }
    }
}

/// Everything the mission knows before take-off.
#[derive(Debug, Clone)]
pub struct MissionSpec {
    pub planner: PlannerKind,
    pub planner_seed: u64,
    /// Budgets, tuning and the search box (`search.search_box`).
    pub search: SearchConfig,
    /// Where the drone takes off (floor x, y), m.
    pub takeoff_m: [f64; 2],
    /// The user's reference composition.
    pub reference: Reference,
    /// How many subjects the photo should show (the scorer penalises missing ones).
    pub expected_subjects: ExpectedSubjects,
    pub intrinsics: Intrinsics,
    /// The airframe model the state observer predicts with.
    pub airframe: DynamicsParams,
    /// The controller's config (its search box, home, limits and airframe).
    pub control: ControlConfig,
    /// The drone lands after this much mission time, s.
    pub max_mission_s: f64,
}

/// How the position loop is tuned, for how late the pose is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControlTuning {
    /// The pose within the tick (the simulator's): `ControlConfig`'s MPC
    /// weights and disturbance gain.
    #[default]
    Fresh,
    /// A pose 0.1–0.5 s late, with telemetry and commands ~0.1 s late (a
    /// video pose from slam-lite, as over the Bebop's link): a softer
    /// position weight, more damping and a slow disturbance estimate. On
    /// the fresh tuning, the lockstep mission on `mission::LinkTiming::BEBOP`
    /// circled at full tilt and never settled, as the emulator flights did
    /// (docs/sim.md, "Late pose"); the fresh tuning is kept where it can be,
    /// since this one searches more slowly (40 missions: 13 % median gap
    /// instead of 7 %).
    LatePose,
}

/// MPC weight on the horizontal position error for a late pose (10 fresh).
pub const LATE_POSE_WEIGHT_POSITION_XY: f64 = 2.0;
/// MPC weight on the velocity for a late pose (1 fresh).
pub const LATE_POSE_WEIGHT_VELOCITY: f64 = 4.0;
/// The disturbance estimate's gain for a late pose (0.15 fresh): fed by
/// one-tick velocity errors, which late telemetry makes large and
/// systematic, a fast estimate turns into phantom forces.
pub const LATE_POSE_DISTURBANCE_GAIN: f64 = 0.05;

/// The controller's config for a search box, take-off spot, airframe,
/// camera and tuning: the box is the search box, home is the entry point
/// (take-off spot at the box's mid height; the controller clamps it into the
/// box), the limits, the model and the hover hold are the airframe's, the
/// servo uses the camera's focal lengths and the mission's tighter deadband
/// and framed tolerance, the MPC weights follow `tuning`; everything else is
/// `ControlConfig::default()`.
pub fn control_config(
    search: &SearchConfig,
    takeoff_m: [f64; 2],
    airframe: &DynamicsParams,
    intrinsics: &Intrinsics,
    tuning: ControlTuning,
) -> ControlConfig {
    let mut config = ControlConfig::default();
    let search_box = search.search_box;
    config.search_box = skyframe_control::Aabb {
        min_m: search_box.min_m,
        max_m: search_box.max_m,
    };
    config.failsafe.home_m = [takeoff_m[0], takeoff_m[1], search_box.center_m()[2]];
    config.limits.max_tilt_deg = airframe.max_tilt_deg;
    config.limits.max_vertical_speed_m_s = airframe.max_vertical_speed_m_s;
    config.limits.max_rotation_speed_deg_s = airframe.max_rotation_speed_deg_s;
    config.airframe.tau_tilt_s = airframe.tau_tilt_s;
    config.airframe.k_drag_per_s = airframe.k_drag_per_s;
    config.airframe.tau_z_s = airframe.tau_z_s;
    config.airframe.tau_yaw_s = airframe.tau_yaw_s;
    config.airframe.gravity_m_s2 = airframe.gravity_m_s2;
    config.airframe.hover_brake_per_s = airframe.hover_brake_per_s;
    config.airframe.hover_stiffness_per_s2 = airframe.hover_stiffness_per_s2;
    config.servo.fx_px = intrinsics.fx_px;
    config.servo.fy_px = intrinsics.fy_px;
    // D^c punishes a horizontal offset: centre the subjects to a few pixels
    // (the detector's edge jitter is ~2 px) before the photo.
    config.servo.yaw_deadband_px = YAW_DEADBAND_PX;
    config.servo.framed_tolerance_px = FRAMED_TOLERANCE_PX;
    if tuning == ControlTuning::LatePose {
        config.mpc.weight_position_xy = LATE_POSE_WEIGHT_POSITION_XY;
        config.mpc.weight_velocity = LATE_POSE_WEIGHT_VELOCITY;
        config.mpc.disturbance_gain = LATE_POSE_DISTURBANCE_GAIN;
    }
    config
}

/// The mission's yaw-servo deadband, px (the control crate's default is 8).
pub const YAW_DEADBAND_PX: f64 = 3.0;
/// The mission's "framed" tolerance for the photo, px (the default is 20).
pub const FRAMED_TOLERANCE_PX: f64 = 6.0;

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    struct Table {
        expected_subjects: ExpectedSubjects,
    }

    #[test]
    fn expected_subjects_reads_detections_or_a_count_and_names_what_is_wrong() {
        let parse = |text: &str| toml::from_str::<Table>(text).map(|t| t.expected_subjects);
        assert_eq!(
            parse("expected_subjects = \"detections\"").unwrap(),
            ExpectedSubjects::FromDetections
        );
        assert_eq!(
            parse("expected_subjects = 4").unwrap(),
            ExpectedSubjects::Count(4)
        );
        for bad in ["0", "65", "-1", "\"all\"", "2.5"] {
            let error = parse(&format!("expected_subjects = {bad}")).unwrap_err();
            assert!(
                error.message().contains("expected_subjects")
                    && error.message().contains("\"detections\" or a number"),
                "{bad}: {}",
                error.message()
            );
        }
        for value in [ExpectedSubjects::FromDetections, ExpectedSubjects::Count(3)] {
            let text = toml::to_string(&Table {
                expected_subjects: value,
            })
            .unwrap();
            assert_eq!(parse(&text).unwrap(), value, "{text}");
        }
    }
}
