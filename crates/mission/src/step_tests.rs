//! `MissionStep` on hand-made inputs and on a `SimDrone` in lockstep.

use super::*;
use crate::camera::Intrinsics;
use crate::scorer::{FRAMING_OFFSETS_PX, FramingCurve, best_framing};

fn pose_with(covariance_diag: [f64; 6]) -> Pose {
    Pose {
        covariance_diag,
        ..Default::default()
    }
}

#[test]
fn position_sigma_is_the_largest_position_standard_deviation() {
    // The simulator's marker pose: exactly 0, so the controller flies as before.
    let exact = position_sigma_m(&pose_with([0.0; 6]));
    assert_eq!(exact.to_bits(), 0.0f64.to_bits());
    let sigma = position_sigma_m(&pose_with([0.01, 0.0625, 0.0225, 9.0, 9.0, 9.0]));
    assert!((sigma - 0.25).abs() < 1e-15, "{sigma}");
    // The rotation variances do not enter.
    let sigma = position_sigma_m(&pose_with([0.0, 0.0, 0.0, f64::NAN, -1.0, 0.0]));
    assert_eq!(sigma, 0.0);
    for bad in [f64::NAN, -1e-9, f64::INFINITY, f64::NEG_INFINITY] {
        for axis in 0..3 {
            let mut diag = [0.01; 6];
            diag[axis] = bad;
            assert!(
                position_sigma_m(&pose_with(diag)).is_nan(),
                "{bad} at {axis}"
            );
        }
    }
}

/// A framing curve: `base` everywhere, `dip` lower at the offsets within 8 px of `at_px`.
fn dipped_curve(base: f64, dip: f64, at_px: f64) -> FramingCurve {
    FRAMING_OFFSETS_PX.map(|o| {
        if (o - at_px).abs() <= 8.0 {
            base - dip
        } else {
            base
        }
    })
}

#[test]
fn the_framing_moves_only_for_a_clear_gain_that_every_frame_shows() {
    // A wide, consistent dip at +20 px: taken once three frames show it.
    let consistent = [dipped_curve(0.5, 0.2, 20.0); 3];
    assert_eq!(
        best_framing(&consistent[..2], 0.0),
        None,
        "two frames are too few"
    );
    assert_eq!(best_framing(&consistent, 0.0), Some(20.0));
    // The same mean gain from one frame in three: noise, not a better framing.
    let noisy = [
        dipped_curve(0.5, 0.6, 20.0),
        dipped_curve(0.5, 0.0, 20.0),
        dipped_curve(0.5, 0.0, 20.0),
    ];
    assert_eq!(best_framing(&noisy, 0.0), None);
    // A gain below the 3 % margin does not move it.
    let small = [dipped_curve(0.5, 0.01, 20.0); 5];
    assert_eq!(best_framing(&small, 0.0), None);
    // A dip one offset wide is a cliff's edge: held over its neighbours it is no gain.
    let narrow = [FRAMING_OFFSETS_PX.map(|o| if o == 20.0 { 0.1 } else { 0.5 }); 5];
    assert_eq!(best_framing(&narrow, 0.0), None);
}

#[test]
fn a_turned_camera_sees_a_column_where_projection_puts_it() {
    let k = Intrinsics::BEBOP2;
    let seen_from = |yaw_rad: f64| CameraPose {
        position_world_m: [0.3, -0.4, 1.2],
        yaw_rad,
        tilt_rad: 0.0,
    };
    // Points at the camera's height (the servo's row) left, ahead and right.
    for point_m in [[-1.0, 3.0, 1.2], [0.3, 2.5, 1.2], [1.6, 2.0, 1.2]] {
        for (yaw0_rad, yaw1_rad) in [(1.5, 1.7), (1.5, 1.3), (1.2, 1.25), (1.9, 1.45)] {
            let column_at = |yaw_rad: f64| {
                k.project(seen_from(yaw_rad).camera_from_world(point_m))
                    .map(|p| p[0])
            };
            let (Some(u0_px), Some(u1_px)) = (column_at(yaw0_rad), column_at(yaw1_rad)) else {
                continue;
            };
            let predicted_px = turned_column_px(u0_px, yaw1_rad - yaw0_rad, &k);
            assert!(
                (predicted_px - u1_px).abs() < 1e-6,
                "{point_m:?} {yaw0_rad}→{yaw1_rad}: {predicted_px} against {u1_px}"
            );
        }
    }
    // No turn, no move.
    assert_eq!(turned_column_px(300.0, 0.0, &k), 300.0);
}
