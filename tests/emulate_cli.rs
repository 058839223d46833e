//! `skyframe emulate --write-config`: the config that flies the emulator as a
//! real drone names the port the emulator really listens on, and parses as a
//! drone flight with the scene's room and no scene.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::Command;

use skyframe_runtime::config::{BackendKind, DaemonConfig};
use skyframe_sim::Scene;

#[test]
fn emulate_writes_the_config_that_flies_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("emulated.toml");
    let output = Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(["emulate", "--discovery-port", "0", "--c2d-port", "0"])
        .args(["--duration-s", "1", "--no-video", "--write-config"])
        .arg(&path)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stderr}");
    assert!(
        stderr.contains("fly it with `skyframe run --config"),
        "{stderr}"
    );
    let config = DaemonConfig::from_toml_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(config.backend.kind, BackendKind::Bebop);
    assert_eq!(config.backend.bebop.address, "127.0.0.1");
    let port = config.backend.bebop.discovery_port;
    assert!(
        stderr.contains(&format!("TCP {port} (handshake)")),
        "the written port {port} is the one served: {stderr}"
    );
    let scene = Scene::builtin("three-people").unwrap();
    let spec = config.mission_spec().unwrap();
    assert_eq!(spec.takeoff_m, scene.takeoff.position_m);
    assert_eq!(spec.search.search_box, scene.search_box);
    // The scene's whole marker map, in the scene's order: the floor marker, then
    // the take-off marker and the wall marker as three-people.toml lists them.
    let ids: Vec<i32> = config.slam.markers.iter().map(|m| m.id).collect();
    let scene_ids: Vec<i32> = scene.markers().map(|m| m.id as i32).collect();
    assert_eq!(ids, scene_ids);
    assert_eq!(ids, [0, 2, 1]);
}
