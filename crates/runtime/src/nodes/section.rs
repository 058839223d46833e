//! The `[perception]` and `[slam]` config tables.
//!
//! Contract: unknown keys are rejected (the detector's own keys by the
//! detector's config type), every number is checked, and every problem is
//! returned with its table and key. Files a table names (YOLO cfg and
//! weights, cascades, the camera file) are read when the node starts, not
//! here, so a recording's config parses on a machine without them. A table
//! renders back (for the recording's resolved config) as the keys it was
//! given; omitted keys are the defaults documented in config/skyframe.toml.

use serde::{Deserialize, Serialize};
use skyframe_perception::DetectorConfig;
use skyframe_slam_lite::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use skyframe_slam_lite::{ArucoDictionary, CameraModel, MarkerConfig, PoseTrackerConfig};

use super::NodeRunError;

/// Where an enabled node runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RunAs {
    /// A thread of `skyframe run`.
    #[default]
    Thread,
    /// Its own process, `skyframe node NAME`, started separately.
    Process,
}

fn take<T: for<'de> Deserialize<'de>>(
    table: &mut toml::Table,
    section: &str,
    key: &str,
    default: T,
    errors: &mut Vec<String>,
) -> T {
    match table.remove(key) {
        None => default,
        Some(value) => value.try_into().unwrap_or_else(|error: toml::de::Error| {
            errors.push(format!("[{section}] {key}: {}", error.message().trim()));
            default
        }),
    }
}

fn as_table(section: &str, value: &toml::Value) -> Result<toml::Table, Vec<String>> {
    value
        .as_table()
        .cloned()
        .ok_or_else(|| vec![format!("[{section}] must be a table")])
}

/// `[perception]`: the person detector node.
#[derive(Debug, Clone, PartialEq)]
pub struct PerceptionSection {
    /// Run the node; with the sim backend the loop then flies on its
    /// detections of the rendered frames instead of the simulator's model.
    pub enabled: bool,
    pub run_as: RunAs,
    /// Keep person ids across frames (IoU tracker, default settings).
    pub track: bool,
    /// `detector = "hog" | "yolo" | "cascade"` and that detector's keys.
    pub detector: DetectorConfig,
    given: toml::Table,
}

impl Default for PerceptionSection {
    fn default() -> Self {
        Self {
            enabled: false,
            run_as: RunAs::Thread,
            track: true,
            detector: DetectorConfig::default(),
            given: toml::Table::new(),
        }
    }
}

impl PerceptionSection {
    /// Parses the table; all problems at once.
    pub fn from_value(value: &toml::Value) -> Result<Self, Vec<String>> {
        let given = as_table("perception", value)?;
        let mut rest = given.clone();
        let mut errors = Vec::new();
        let enabled = take(&mut rest, "perception", "enabled", false, &mut errors);
        let run_as = take(
            &mut rest,
            "perception",
            "run_as",
            RunAs::Thread,
            &mut errors,
        );
        let track = take(&mut rest, "perception", "track", true, &mut errors);
        rest.entry("detector")
            .or_insert_with(|| toml::Value::String("hog".into()));
        let detector = match toml::Value::Table(rest).try_into::<DetectorConfig>() {
            Ok(detector) => Some(detector),
            Err(error) => {
                errors.push(format!("[perception]: {}", error.message().trim()));
                None
            }
        };
        match detector {
            Some(detector) if errors.is_empty() => Ok(Self {
                enabled,
                run_as,
                track,
                detector,
                given,
            }),
            _ => Err(errors),
        }
    }
}

impl Serialize for PerceptionSection {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.given.serialize(serializer)
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct SlamKeys {
    enabled: bool,
    run_as: RunAs,
    camera: String,
    dictionary: String,
    marker_id: i32,
    marker_size_m: f64,
    marker_position_m: [f64; 3],
    marker_yaw_deg: f64,
    marker_tilt_deg: f64,
    extra_markers: Vec<ExtraMarkerKeys>,
    tracker: PoseTrackerConfig,
}

/// `[[slam.extra_markers]]`: more markers of the same dictionary (a marker
/// map), placed like the first.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExtraMarkerKeys {
    id: i32,
    size_m: f64,
    position_m: [f64; 3],
    #[serde(default)]
    yaw_deg: f64,
    #[serde(default)]
    tilt_deg: f64,
}

impl Default for SlamKeys {
    fn default() -> Self {
        Self {
            enabled: false,
            run_as: RunAs::Thread,
            camera: String::new(),
            dictionary: ArucoDictionary::DEFAULT.name().into(),
            marker_id: 0,
            marker_size_m: 0.20,
            marker_position_m: [0.0; 3],
            marker_yaw_deg: 0.0,
            marker_tilt_deg: 0.0,
            extra_markers: Vec::new(),
            tracker: PoseTrackerConfig::default(),
        }
    }
}

impl ExtraMarkerKeys {
    /// world_from_marker = translation · Rz(yaw) · Rx(tilt).
    fn marker_config(&self, dictionary: ArucoDictionary) -> MarkerConfig {
        let [x, y, z] = self.position_m;
        MarkerConfig {
            dictionary,
            id: self.id,
            size_m: self.size_m,
            world_from_marker: Isometry3::from_parts(
                Translation3::new(x, y, z),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_deg.to_radians())
                    * UnitQuaternion::from_axis_angle(
                        &Vector3::x_axis(),
                        self.tilt_deg.to_radians(),
                    ),
            ),
        }
    }
}

/// Every problem of one marker's placement; `field` prefixes the key names
/// (`[slam] marker_` or `[slam.extra_markers][i] `).
fn check_marker_placement(
    field: &str,
    marker: &ExtraMarkerKeys,
    dictionary: Option<ArucoDictionary>,
    errors: &mut Vec<String>,
) {
    if let Some(dictionary) = dictionary
        && !(0..dictionary.size()).contains(&marker.id)
    {
        errors.push(format!(
            "{field}id = {}: {} has ids 0..{}",
            marker.id,
            dictionary.name(),
            dictionary.size()
        ));
    }
    if !(marker.size_m.is_finite() && marker.size_m > 0.0) {
        errors.push(format!(
            "{field}size_m = {}: must be a positive number of metres",
            marker.size_m
        ));
    }
    if marker.position_m.iter().any(|v| !v.is_finite()) {
        errors.push(format!(
            "{field}position_m = {:?}: must be finite metres",
            marker.position_m
        ));
    }
    if !marker.yaw_deg.is_finite() {
        errors.push(format!(
            "{field}yaw_deg = {}: must be finite degrees",
            marker.yaw_deg
        ));
    }
    if !(marker.tilt_deg.is_finite() && (-90.0..=90.0).contains(&marker.tilt_deg)) {
        errors.push(format!(
            "{field}tilt_deg = {}: must be degrees in [-90, 90] (0 face up on the floor, 90 upright)",
            marker.tilt_deg
        ));
    }
}

/// `[slam]`: the marker-anchored pose node.
#[derive(Debug, Clone, PartialEq)]
pub struct SlamSection {
    /// Run the node; with the sim backend the loop then flies on its pose
    /// of the rendered frames instead of the simulator's model.
    pub enabled: bool,
    pub run_as: RunAs,
    /// A camera TOML file (docs/slam-lite.md); empty: the Bebop 2 stream.
    pub camera: String,
    /// The marker map: `marker_*` first, then `[[slam.extra_markers]]`.
    pub markers: Vec<MarkerConfig>,
    /// `[slam.tracker]`: filter noise, state timeouts, `[slam.tracker.vo]`.
    pub tracker: PoseTrackerConfig,
    given: toml::Table,
}

impl Default for SlamSection {
    fn default() -> Self {
        Self {
            enabled: false,
            run_as: RunAs::Thread,
            camera: String::new(),
            markers: vec![MarkerConfig::default()],
            tracker: PoseTrackerConfig::default(),
            given: toml::Table::new(),
        }
    }
}

impl SlamSection {
    /// Parses and checks the table; all problems at once.
    pub fn from_value(value: &toml::Value) -> Result<Self, Vec<String>> {
        let given = as_table("slam", value)?;
        let keys: SlamKeys =
            toml::Value::Table(given.clone())
                .try_into()
                .map_err(|error: toml::de::Error| {
                    vec![format!("[slam]: {}", error.message().trim())]
                })?;
        let mut errors = Vec::new();
        let dictionary = keys
            .dictionary
            .parse::<ArucoDictionary>()
            .map_err(|error| errors.push(format!("[slam] dictionary: {error}")))
            .ok();
        let first = ExtraMarkerKeys {
            id: keys.marker_id,
            size_m: keys.marker_size_m,
            position_m: keys.marker_position_m,
            yaw_deg: keys.marker_yaw_deg,
            tilt_deg: keys.marker_tilt_deg,
        };
        let mut placements = vec![("[slam] marker_".to_string(), first)];
        for (index, extra) in keys.extra_markers.iter().enumerate() {
            placements.push((format!("[slam.extra_markers][{index}] "), extra.clone()));
        }
        for (index, (field, placement)) in placements.iter().enumerate() {
            check_marker_placement(field, placement, dictionary, &mut errors);
            if placements[..index]
                .iter()
                .any(|(_, m)| m.id == placement.id)
            {
                errors.push(format!(
                    "{field}id = {}: the marker map has this id twice",
                    placement.id
                ));
            }
        }
        if let Err(error) = keys.tracker.validate() {
            errors.push(format!("[slam.tracker]: {error}"));
        }
        match dictionary {
            Some(dictionary) if errors.is_empty() => Ok(Self {
                enabled: keys.enabled,
                run_as: keys.run_as,
                camera: keys.camera,
                markers: placements
                    .iter()
                    .map(|(_, placement)| placement.marker_config(dictionary))
                    .collect(),
                tracker: keys.tracker,
                given,
            }),
            _ => Err(errors),
        }
    }

    /// The camera the node sees through: the `camera` file, or the Bebop 2
    /// stream when it is empty.
    #[expect(
        clippy::disallowed_methods,
        reason = "a node reads the camera file its config names"
    )]
    pub fn camera_model(&self) -> Result<CameraModel, NodeRunError> {
        if self.camera.is_empty() {
            return Ok(CameraModel::BEBOP2_STREAM);
        }
        let camera_error = |reason: String| NodeRunError::Camera {
            path: self.camera.clone(),
            reason,
        };
        let text = std::fs::read_to_string(&self.camera)
            .map_err(|error| camera_error(error.to_string()))?;
        CameraModel::from_toml_str(&text).map_err(|error| camera_error(error.to_string()))
    }
}

impl Serialize for SlamSection {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.given.serialize(serializer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skyframe_perception::HogConfig;

    fn value(text: &str) -> toml::Value {
        toml::Value::Table(text.parse::<toml::Table>().expect("toml"))
    }

    #[test]
    fn an_empty_perception_table_is_a_disabled_default_hog() {
        let section = PerceptionSection::from_value(&value("")).expect("parse");
        assert!(!section.enabled && section.track);
        assert_eq!(section.run_as, RunAs::Thread);
        assert_eq!(section.detector, DetectorConfig::Hog(HogConfig::default()));
    }

    #[test]
    fn perception_detector_keys_go_to_the_detector() {
        let text = "enabled = true\nrun_as = \"process\"\ntrack = false\ndetector = \"hog\"\nresize_factor = 1.0\n";
        let section = PerceptionSection::from_value(&value(text)).expect("parse");
        assert!(section.enabled && !section.track);
        assert_eq!(section.run_as, RunAs::Process);
        assert_eq!(
            section.detector,
            DetectorConfig::Hog(HogConfig {
                resize_factor: 1.0,
                ..HogConfig::default()
            })
        );
        // The resolved config renders the same keys back.
        let text = toml::to_string(&section).expect("render");
        assert_eq!(
            PerceptionSection::from_value(&value(&text)).expect("again"),
            section
        );
    }

    #[test]
    fn perception_errors_are_all_listed_by_key() {
        let text = "enabled = 3\nrun_as = \"fork\"\nresize_factr = 1.0\n";
        let errors = PerceptionSection::from_value(&value(text)).expect_err("bad");
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 3, "{joined}");
        for key in ["enabled", "run_as", "resize_factr"] {
            assert!(joined.contains(key), "{key} missing from {joined}");
        }
        let errors = PerceptionSection::from_value(&value("detector = \"sift\"")).expect_err("bad");
        assert!(errors[0].contains("sift"), "{errors:?}");
    }

    #[test]
    fn slam_defaults_are_the_locate_defaults() {
        let section = SlamSection::from_value(&value("")).expect("parse");
        assert_eq!(section, SlamSection::default());
        assert_eq!(
            section.camera_model().expect("camera"),
            CameraModel::BEBOP2_STREAM
        );
    }

    #[test]
    fn slam_marker_placement_becomes_world_from_marker() {
        let text = "marker_position_m = [1.0, 2.0, 0.0]\nmarker_yaw_deg = 90.0\nmarker_id = 7\n\
                    [tracker]\nlost_after_ms = 5000\n";
        let section = SlamSection::from_value(&value(text)).expect("parse");
        assert_eq!(section.tracker.lost_after_ms, 5000);
        let p = section.markers[0].world_from_marker
            * skyframe_slam_lite::nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!(
            (p.x - 1.0).abs() < 1e-12 && (p.y - 3.0).abs() < 1e-12,
            "{p}"
        );
        assert_eq!(section.markers[0].id, 7);
        // Upright on a wall at yaw 0: the face (marker z) towards −y, the
        // printed top (marker y) up.
        let text = "marker_position_m = [0.0, 5.0, 2.5]\nmarker_tilt_deg = 90.0\n";
        let section = SlamSection::from_value(&value(text)).expect("parse");
        let world_from_marker = section.markers[0].world_from_marker;
        let face = world_from_marker * skyframe_slam_lite::nalgebra::Point3::new(0.0, 0.0, 1.0);
        let top = world_from_marker * skyframe_slam_lite::nalgebra::Point3::new(0.0, 1.0, 0.0);
        assert!(
            (face - skyframe_slam_lite::nalgebra::Point3::new(0.0, 4.0, 2.5)).norm() < 1e-12,
            "{face}"
        );
        assert!(
            (top - skyframe_slam_lite::nalgebra::Point3::new(0.0, 5.0, 3.5)).norm() < 1e-12,
            "{top}"
        );
        let error = SlamSection::from_value(&value("marker_tilt_deg = 120.0\n")).unwrap_err();
        assert!(
            format!("{error:?}").contains("marker_tilt_deg"),
            "{error:?}"
        );
    }

    #[test]
    fn extra_markers_make_a_marker_map_and_are_checked_by_index() {
        let text = "marker_size_m = 0.45\n\
                    [[extra_markers]]\nid = 1\nsize_m = 0.7\nposition_m = [-0.65, 5.85, 2.6]\ntilt_deg = 90.0\n";
        let section = SlamSection::from_value(&value(text)).expect("parse");
        assert_eq!(section.markers.len(), 2);
        assert_eq!((section.markers[0].id, section.markers[1].id), (0, 1));
        assert_eq!(section.markers[1].size_m, 0.7);
        let centre = section.markers[1].world_from_marker.translation.vector;
        assert_eq!([centre.x, centre.y, centre.z], [-0.65, 5.85, 2.6]);
        let text = "[[extra_markers]]\nid = 0\nsize_m = 0.7\nposition_m = [0.0, 1.0, 2.0]\n\
                    [[extra_markers]]\nid = 2\nsize_m = -1.0\nposition_m = [0.0, 1.0, 2.0]\ntilt_deg = 100.0\n";
        let errors = SlamSection::from_value(&value(text)).expect_err("bad");
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 3, "{joined}");
        assert!(
            joined.contains("[slam.extra_markers][0] id = 0: the marker map has this id twice"),
            "{joined}"
        );
        assert!(
            joined.contains("[slam.extra_markers][1] size_m"),
            "{joined}"
        );
        assert!(
            joined.contains("[slam.extra_markers][1] tilt_deg"),
            "{joined}"
        );
        let errors = SlamSection::from_value(&value("[[extra_markers]]\nid = 1\nsize_m = 0.5\nposition_m = [0.0, 1.0, 2.0]\nheight_m = 1.0\n")).expect_err("unknown key");
        assert!(errors[0].contains("height_m"), "{errors:?}");
    }

    #[test]
    fn slam_errors_are_all_listed_by_key() {
        let text = "marker_id = 50\nmarker_size_m = nan\nmarker_yaw_deg = inf\n";
        let errors = SlamSection::from_value(&value(text)).expect_err("bad");
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 3, "{joined}");
        for key in ["marker_id", "marker_size_m", "marker_yaw_deg"] {
            assert!(joined.contains(key), "{key} missing from {joined}");
        }
        let errors =
            SlamSection::from_value(&value("dictionary = \"DICT_9X9\"\nmarker_size = 1.0"))
                .expect_err("bad");
        assert!(errors[0].contains("marker_size"), "{errors:?}");
        let errors = SlamSection::from_value(&value("dictionary = \"DICT_9X9\"")).expect_err("bad");
        assert!(errors[0].contains("DICT_9X9"), "{errors:?}");
        let errors = SlamSection::from_value(&value("[tracker]\naccel_noise_m_s2 = -1.0\n"))
            .expect_err("bad");
        assert!(errors[0].contains("accel_noise_m_s2"), "{errors:?}");
        let errors =
            SlamSection::from_value(&value("[tracker]\nlost_after = 5\n")).expect_err("bad");
        assert!(errors[0].contains("lost_after"), "{errors:?}");
    }

    #[test]
    fn the_shipped_config_documents_the_defaults() {
        let shipped: toml::Table = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/skyframe.toml"
        ))
        .parse()
        .expect("config/skyframe.toml");
        let perception =
            PerceptionSection::from_value(&shipped["perception"]).expect("[perception]");
        let default = PerceptionSection::default();
        assert_eq!(
            (
                perception.enabled,
                perception.run_as,
                perception.track,
                &perception.detector
            ),
            (
                default.enabled,
                default.run_as,
                default.track,
                &default.detector
            )
        );
        let slam = SlamSection::from_value(&shipped["slam"]).expect("[slam]");
        let default = SlamSection::default();
        assert_eq!(
            (
                slam.enabled,
                slam.run_as,
                &slam.camera,
                &slam.markers,
                slam.tracker
            ),
            (
                default.enabled,
                default.run_as,
                &default.camera,
                &default.markers,
                default.tracker
            )
        );
    }

    /// A value of any TOML kind, incl. non-finite floats.
    fn any_value() -> impl proptest::strategy::Strategy<Value = toml::Value> {
        use proptest::prelude::*;
        prop_oneof![
            any::<bool>().prop_map(toml::Value::Boolean),
            any::<i64>().prop_map(toml::Value::Integer),
            any::<f64>().prop_map(toml::Value::Float),
            prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(-0.0)]
                .prop_map(toml::Value::Float),
            "[a-z_0-9]{0,12}".prop_map(toml::Value::String),
            proptest::collection::vec(any::<f64>(), 0..4)
                .prop_map(|v| toml::Value::Array(v.into_iter().map(toml::Value::Float).collect())),
        ]
    }

    const KEYS: [&str; 12] = [
        "enabled",
        "run_as",
        "track",
        "detector",
        "resize_factor",
        "camera",
        "dictionary",
        "marker_id",
        "marker_size_m",
        "marker_position_m",
        "marker_yaw_deg",
        "tracker",
    ];

    proptest::proptest! {
        /// Any mix of known keys with values of any kind: a section or a
        /// list of errors, never a panic, and an accepted marker is finite.
        #[test]
        fn node_tables_never_panic_on_any_values(
            entries in proptest::collection::vec((0..KEYS.len(), any_value()), 0..8)
        ) {
            let table: toml::Table = entries
                .into_iter()
                .map(|(k, v)| (KEYS[k].to_string(), v))
                .collect();
            let value = toml::Value::Table(table);
            if let Err(errors) = PerceptionSection::from_value(&value) {
                proptest::prop_assert!(!errors.is_empty());
            }
            match SlamSection::from_value(&value) {
                Ok(slam) => {
                    proptest::prop_assert!(slam.markers.iter().all(|m| m.size_m.is_finite() && m.size_m > 0.0));
                    proptest::prop_assert!(slam.markers.iter().all(|m| m.world_from_marker.translation.vector.iter().all(|v| v.is_finite())));
                }
                Err(errors) => proptest::prop_assert!(!errors.is_empty()),
            }
        }
    }

    #[test]
    fn a_missing_camera_file_is_named() {
        let section =
            SlamSection::from_value(&value("camera = \"/no/such/camera.toml\"")).expect("parse");
        let error = section.camera_model().expect_err("missing").to_string();
        assert!(error.contains("/no/such/camera.toml"), "{error}");
    }
}
