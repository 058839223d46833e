//! What the whole-system tests share: slam-lite set up as
//! `tests/bebop_run.rs` configures the daemon for the three-people scene.

use skyframe_sim::Scene;
use skyframe_slam_lite::PoseTracker;

/// slam-lite's tracker as the daemon flies the emulated scene
/// (`skyframe emulate --write-config`'s `[slam]`: the scene's whole marker map,
/// the reach and VO weight it writes).
pub fn marker_map_tracker(scene: &Scene) -> PoseTracker {
    use skyframe_runtime::config::DaemonConfig;
    use skyframe_slam_lite::CameraModel;
    let table = skyframe_runtime::emulated::emulated_flight_table(scene, "127.0.0.1", 44444)
        .expect("the emulated flight config");
    let config = DaemonConfig::from_toml_str(&table.to_string()).expect("it parses");
    PoseTracker::with_markers(
        config.slam.tracker,
        CameraModel::BEBOP2_STREAM,
        config.slam.markers,
    )
    .unwrap()
}
