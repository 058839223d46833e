//! The `skyframe run` config that flies `skyframe emulate`'s scene as a real
//! drone: `skyframe emulate --write-config FILE` writes it, and the
//! whole-system emulator tests fly it.
//!
//! Contract: [`emulated_flight_table`] gives the room exactly as a user with a
//! real Bebop 2 would write it for that scene — `[mission]` (take-off spot,
//! reference preset; the people counted from the detections), `[search]`
//! (the scene's settings and box), `[slam]` (the scene's whole marker map) —
//! plus the drone's address and discovery port, and the perception and
//! slam-lite nodes on the video. It is checked by parsing it as a
//! [`DaemonConfig`]. The scene itself is never named: the daemon flies the
//! room, the emulator owns the world.

use skyframe_composition::Reference;
use skyframe_sim::Scene;
use toml::{Table, Value};

use crate::config::{ConfigErrors, DaemonConfig};

/// The full-body cascade Debian's OpenCV ships: it finds the renderer's
/// people (HOG finds none of them, docs/perception.md).
pub const FULL_BODY_CASCADE: &str = "/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml";

/// Why a scene cannot be written as a flight config.
#[derive(Debug, thiserror::Error)]
pub enum EmulatedConfigError {
    #[error(
        "the scene's reference is an inline table, not a preset: write it to a reference TOML file and name that file in [mission] reference"
    )]
    InlineReference,
    #[error("the written config does not parse (a bug): {0}")]
    Invalid(#[from] ConfigErrors),
    #[error("cannot encode the scene's [search] settings: {0}")]
    Search(#[from] toml::ser::Error),
}

fn float(v: f64) -> Value {
    Value::Float(v)
}

fn floats(v: &[f64]) -> Value {
    Value::Array(v.iter().copied().map(float).collect())
}

fn entries(entries: Vec<(&str, Value)>) -> Table {
    entries
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect()
}

fn table(items: Vec<(&str, Value)>) -> Value {
    Value::Table(entries(items))
}

/// The farthest a marker can be seen from in the scene: from the take-off
/// spot or any corner of the box to the farthest marker, plus a metre,
/// rounded up (slam-lite ignores fixes beyond `marker_max_distance_m`).
fn marker_max_distance_m(scene: &Scene) -> f64 {
    let b = scene.search_box;
    let mut from: Vec<[f64; 3]> = vec![[
        scene.takeoff.position_m[0],
        scene.takeoff.position_m[1],
        0.0,
    ]];
    for i in 0..8 {
        from.push(std::array::from_fn(|k| {
            if i & (1 << k) == 0 {
                b.min_m[k]
            } else {
                b.max_m[k]
            }
        }));
    }
    let farthest = scene
        .markers()
        .flat_map(|m| {
            let at = [m.position_m[0], m.position_m[1], m.height_m];
            from.iter()
                .map(move |p| (0..3).map(|k| (p[k] - at[k]).powi(2)).sum::<f64>().sqrt())
        })
        .fold(0.0_f64, f64::max);
    (farthest + 1.0).ceil()
}

/// The `[slam]` table of `scene`'s room as a user would write it: the whole
/// marker map, slam-lite on, and its tracker settings for the emulator's video.
pub fn slam_table(scene: &Scene) -> Table {
    let marker = &scene.marker;
    let extra_markers: Vec<Value> = scene
        .extra_markers
        .iter()
        .map(|m| {
            table(vec![
                ("id", Value::Integer(i64::from(m.id))),
                ("size_m", float(m.size_m)),
                (
                    "position_m",
                    floats(&[m.position_m[0], m.position_m[1], m.height_m]),
                ),
                ("yaw_deg", float(m.yaw_deg)),
                ("tilt_deg", float(m.tilt_deg)),
            ])
        })
        .collect();
    let mut slam = vec![
        ("enabled", Value::Boolean(true)),
        ("marker_id", Value::Integer(i64::from(marker.id))),
        ("marker_size_m", float(marker.size_m)),
        (
            "marker_position_m",
            floats(&[marker.position_m[0], marker.position_m[1], marker.height_m]),
        ),
        ("marker_yaw_deg", float(marker.yaw_deg)),
        ("marker_tilt_deg", float(marker.tilt_deg)),
        (
            "tracker",
            table(vec![
                ("marker_max_distance_m", float(marker_max_distance_m(scene))),
                // On one machine with the emulator, slam-lite gets 5-10 frames
                // a second and live VO drifts far beyond its modelled 3 % per
                // metre: weighted ~17x less, the telemetry's dead reckoning
                // leads between marker fixes (docs/bebop.md).
                ("vo_position_sigma_m", float(0.5)),
            ]),
        ),
    ];
    if !extra_markers.is_empty() {
        slam.push(("extra_markers", Value::Array(extra_markers)));
    }
    entries(slam)
}

/// The flight config of `scene` for an emulator at `address:discovery_port`
/// (module contract), as a TOML table the caller may extend before writing.
pub fn emulated_flight_table(
    scene: &Scene,
    address: &str,
    discovery_port: u16,
) -> Result<Table, EmulatedConfigError> {
    let reference = Reference::preset_names()
        .iter()
        .find(|name| Reference::preset(name).is_ok_and(|r| r == scene.reference))
        .ok_or(EmulatedConfigError::InlineReference)?;
    let mut search = match &scene.search {
        Some(search) => Value::try_from(search)?,
        None => Value::Table(Table::new()),
    };
    if let Value::Table(search) = &mut search {
        search.insert(
            "search_box".into(),
            table(vec![
                ("min_m", floats(&scene.search_box.min_m)),
                ("max_m", floats(&scene.search_box.max_m)),
            ]),
        );
    }
    let slam = slam_table(scene);
    let config = entries(vec![
        (
            "mission",
            table(vec![
                ("takeoff_m", floats(&scene.takeoff.position_m)),
                ("reference", Value::String((*reference).into())),
                ("expected_subjects", Value::String("detections".into())),
            ]),
        ),
        (
            "backend",
            table(vec![
                ("kind", Value::String("bebop".into())),
                (
                    "bebop",
                    table(vec![
                        ("address", Value::String(address.into())),
                        ("discovery_port", Value::Integer(i64::from(discovery_port))),
                        // The emulator's shortest capture-to-send on two loaded
                        // cores (41-67 ms measured, docs/bebop.md "Capture time").
                        ("video_min_latency_ms", Value::Integer(50)),
                    ]),
                ),
            ]),
        ),
        ("search", search),
        (
            "perception",
            table(vec![
                ("enabled", Value::Boolean(true)),
                ("detector", Value::String("cascade".into())),
                ("path", Value::String(FULL_BODY_CASCADE.into())),
                // The people are over 200 px tall from the box: smaller
                // windows and fine scale steps only cost slam-lite's time.
                ("scale_factor", float(1.25)),
                ("min_width_px", Value::Integer(40)),
                ("min_height_px", Value::Integer(120)),
            ]),
        ),
        ("slam", Value::Table(slam)),
    ]);
    DaemonConfig::from_toml_str(&config.to_string())?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::BackendKind;

    #[test]
    fn every_built_in_scene_becomes_a_flight_config_with_its_room() {
        for name in Scene::builtin_names() {
            let scene = Scene::builtin(name).unwrap();
            let table = emulated_flight_table(&scene, "127.0.0.1", 44444).unwrap();
            let config = DaemonConfig::from_toml_str(&table.to_string()).unwrap();
            assert_eq!(config.backend.kind, BackendKind::Bebop);
            assert_eq!(config.backend.scene, None, "{name}: no scene for a drone");
            let spec = config.mission_spec().unwrap();
            assert_eq!(spec.takeoff_m, scene.takeoff.position_m, "{name}");
            assert_eq!(spec.reference, scene.reference, "{name}");
            assert_eq!(spec.search.search_box, scene.search_box, "{name}");
            assert_eq!(config.slam.markers.len(), scene.markers().count(), "{name}");
            // Every marker within the tracker's reach from anywhere in the box.
            assert!(config.slam.tracker.marker_max_distance_m >= 2.0, "{name}");
        }
    }
}
