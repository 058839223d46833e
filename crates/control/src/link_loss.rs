//! What the drone does if this tick's command is the last one it gets.
//!
//! A Bebop keeps flying its newest PCMD for `airframe.pcmd_hold_s` after
//! the link goes quiet, then hovers on its own: its firmware holds the spot
//! where the hover began (tilt `atan((−k_p·Δx − k_v·v)/g)`, clamped to the
//! maximum tilt; `hover_stiffness_per_s2`, `hover_brake_per_s`). The MPC
//! plans as if every command arrives; on a lossy link a command may be the
//! last for half a second, and at speed towards a wall that carried the
//! drone 0.3 m past the fence (docs/sim.md, 200 missions with faults).
//!
//! Contract: pure. [`limit_for_link_loss`] predicts, per horizontal world
//! axis on the controller's linear model (with the disturbance estimate),
//! the hold of a command and then the firmware's hover for
//! [`BRAKE_HORIZON_S`]; a command whose prediction leaves `fence` is moved
//! towards full tilt away from the wall it crosses, in quarters, to the
//! first that stays inside (full tilt away when none does). A command that
//! stays inside is returned as it is, bit for bit.

use crate::config::{Aabb, AirframeModel};
use crate::model::DiscreteModel;
use crate::mpc::MpcState;

/// How long the predicted firmware hover runs after the hold, s: the hover
/// hold (k_p = k_v = 4) settles within about 2 s.
pub const BRAKE_HORIZON_S: f64 = 2.5;

/// How far outside `[min_m, max_m]` axis `axis` goes while the drone holds
/// `command_rad` and then hovers on its own, m (0 when it stays inside).
fn excursion_after_hold_m(
    model: &DiscreteModel,
    airframe: &AirframeModel,
    max_tilt_rad: f64,
    mut x: [f64; 3],
    command_rad: f64,
    disturbance_m_s2: f64,
    (min_m, max_m): (f64, f64),
) -> f64 {
    let outside = |p: f64| (min_m - p).max(p - max_m).max(0.0);
    let ticks = |s: f64| (s / model.dt_s).ceil() as usize;
    let mut worst_m: f64 = 0.0;
    for _ in 0..ticks(airframe.pcmd_hold_s) {
        x = model.step_xy(x, command_rad, disturbance_m_s2);
        worst_m = worst_m.max(outside(x[0]));
    }
    let anchor_m = x[0];
    for _ in 0..ticks(BRAKE_HORIZON_S) {
        let accel_m_s2 = -airframe.hover_stiffness_per_s2 * (x[0] - anchor_m)
            - airframe.hover_brake_per_s * x[1];
        let hover_rad = (accel_m_s2 / airframe.gravity_m_s2)
            .atan()
            .clamp(-max_tilt_rad, max_tilt_rad);
        x = model.step_xy(x, hover_rad, disturbance_m_s2);
        worst_m = worst_m.max(outside(x[0]));
    }
    worst_m
}

/// The horizontal world tilt command (rad) to send: `command_rad`, unless
/// the drone would leave `fence` should it be the last one (see the module
/// contract). The second value says whether it was changed.
pub fn limit_for_link_loss(
    model: &DiscreteModel,
    airframe: &AirframeModel,
    max_tilt_rad: f64,
    state: &MpcState,
    command_rad: [f64; 2],
    disturbance_m_s2: [f64; 3],
    fence: &Aabb,
) -> ([f64; 2], bool) {
    let mut out = command_rad;
    let mut changed = false;
    for axis in 0..2 {
        let x = [
            state.position_m[axis],
            state.velocity_m_s[axis],
            state.tilt_world_rad[axis],
        ];
        let walls = (fence.min_m[axis], fence.max_m[axis]);
        let excursion = |u: f64| {
            excursion_after_hold_m(
                model,
                airframe,
                max_tilt_rad,
                x,
                u,
                disturbance_m_s2[axis],
                walls,
            )
        };
        let u = command_rad[axis];
        if excursion(u) == 0.0 {
            continue;
        }
        // Away from the wall the hold would cross: the nearer one.
        let away_rad = if x[0] - walls.0 < walls.1 - x[0] {
            max_tilt_rad
        } else {
            -max_tilt_rad
        };
        out[axis] = [0.25, 0.5, 0.75]
            .into_iter()
            .map(|s| u + s * (away_rad - u))
            .find(|&v| excursion(v) == 0.0)
            .unwrap_or(away_rad);
        changed = true;
    }
    (out, changed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (DiscreteModel, AirframeModel, f64, Aabb) {
        let airframe = AirframeModel::default();
        let model = DiscreteModel::new(&airframe, 1.0 / 30.0);
        let fence = Aabb {
            min_m: [-1.0, -1.0, 0.5],
            max_m: [1.0, 1.0, 2.0],
        };
        (model, airframe, 15f64.to_radians(), fence)
    }

    fn state(position_m: [f64; 2], velocity_m_s: [f64; 2]) -> MpcState {
        MpcState {
            position_m: [position_m[0], position_m[1], 1.0],
            velocity_m_s: [velocity_m_s[0], velocity_m_s[1], 0.0],
            tilt_world_rad: [0.0; 2],
        }
    }

    /// Full tilt towards a wall 0.3 m away at 1 m/s: held for 0.5 s it
    /// crosses; the limited command's hold and hover stay inside, and a
    /// command in the middle of the box is left alone.
    #[test]
    fn a_command_that_would_carry_the_drone_out_if_it_were_the_last_is_limited() {
        let (model, airframe, max_tilt, fence) = setup();
        let near = state([0.0, -0.7], [0.0, -1.0]);
        let toward = [0.0, -max_tilt];
        let held = |u: f64, s: &MpcState| {
            excursion_after_hold_m(
                &model,
                &airframe,
                max_tilt,
                [s.position_m[1], s.velocity_m_s[1], s.tilt_world_rad[1]],
                u,
                0.0,
                (fence.min_m[1], fence.max_m[1]),
            )
        };
        assert!(held(toward[1], &near) > 0.2, "{}", held(toward[1], &near));
        let (limited, changed) =
            limit_for_link_loss(&model, &airframe, max_tilt, &near, toward, [0.0; 3], &fence);
        assert!(changed);
        assert!(limited[1] > toward[1], "{limited:?}");
        assert_eq!(limited[0], 0.0, "the other axis is left alone");
        let centre = state([0.0, 0.0], [0.3, 0.0]);
        let command = [0.05, -0.02];
        assert_eq!(
            limit_for_link_loss(
                &model, &airframe, max_tilt, &centre, command, [0.0; 3], &fence
            ),
            (command, false)
        );
    }

    /// Where even full tilt away cannot keep it inside (too fast, too
    /// close), the command is full tilt away.
    #[test]
    fn past_saving_the_command_is_full_tilt_away() {
        let (model, airframe, max_tilt, fence) = setup();
        let s = state([0.9, 0.0], [2.0, 0.0]);
        let (limited, changed) = limit_for_link_loss(
            &model,
            &airframe,
            max_tilt,
            &s,
            [0.1, 0.0],
            [0.0; 3],
            &fence,
        );
        assert!(changed);
        assert_eq!(limited[0], -max_tilt);
    }
}
