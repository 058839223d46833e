//! `MissionStep` on hand-made inputs and on a `SimDrone` in lockstep.

use super::*;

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
