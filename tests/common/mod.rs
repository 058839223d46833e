//! What the whole-system tests share: slam-lite set up as
//! `tests/bebop_run.rs` configures the daemon for the three-people scene.

use skyframe_sim::Scene;
use skyframe_slam_lite::PoseTracker;

/// slam-lite's config for one of a sim scene's markers (floor or board).
pub fn marker_config(m: &skyframe_sim::scene::Marker) -> skyframe_slam_lite::MarkerConfig {
    use skyframe_slam_lite::nalgebra::{
        Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
    };
    let (axes, centre) = m.world_from_marker();
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        Vector3::from(axes[0]),
        Vector3::from(axes[1]),
        Vector3::from(axes[2]),
    ]));
    skyframe_slam_lite::MarkerConfig {
        id: m.id as i32,
        size_m: m.size_m,
        world_from_marker: Isometry3::from_parts(
            Translation3::new(centre[0], centre[1], centre[2]),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ),
        ..skyframe_slam_lite::MarkerConfig::default()
    }
}

/// slam-lite's tracker as `tests/bebop_run.rs` configures the daemon's flights: the
/// scene's whole marker map, `marker_max_distance_m = 8`,
/// `vo_position_sigma_m = 0.5`.
pub fn marker_map_tracker(scene: &Scene) -> PoseTracker {
    use skyframe_slam_lite::{CameraModel, MarkerConfig, PoseTrackerConfig};
    let markers: Vec<MarkerConfig> = scene.markers().map(marker_config).collect();
    let config = PoseTrackerConfig {
        marker_max_distance_m: 8.0,
        vo_position_sigma_m: 0.5,
        ..PoseTrackerConfig::default()
    };
    PoseTracker::with_markers(config, CameraModel::BEBOP2_STREAM, markers).unwrap()
}
