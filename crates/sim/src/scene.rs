//! Scenes: the simulated world a mission flies in, read from TOML.
//!
//! Contract: a scene file (`config/scenes/*.toml`, format in `docs/sim.md`)
//! names standing people (floor position, height, width), the marker and
//! optional further markers (`[[extra_markers]]`, a marker map), the search box, the reference composition (a preset name or an inline table in
//! the reference format), the detector's geometry and noise, an optional
//! expected subject count and optional viewpoint-search settings. Parsing is
//! strict (`deny_unknown_fields`) and validation rejects, with an error naming
//! the field: no subjects, non-finite or out-of-range numbers, two markers
//! with one id, and a subject inside the search box or closer to it than
//! `keep_out_m`. Pure: the caller
//! reads files; built-in scenes are compiled in.

use crate::telemetry::TelemetryErrors;
use serde::{Deserialize, Serialize};
use skyframe_composition::Reference;
use skyframe_pso::SearchBox;
use skyframe_viewpoint::SearchConfig;

/// Why a scene was rejected.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("scene TOML, line {line} column {column}: {message}")]
    Parse {
        line: usize,
        column: usize,
        message: String,
    },
    #[error("scene has no subjects: `people` must list at least one person")]
    NoSubjects,
    #[error("scene field `{field}` = {value} is not finite")]
    NonFinite { field: String, value: f64 },
    #[error("scene field `{field}` = {value} is out of range: {reason}")]
    OutOfRange {
        field: String,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "scene field `people[{index}]` stands {distance_m:.2} m from the search box, inside the \
         keep-out margin of {keep_out_m:.2} m (subjects must stand outside the box)"
    )]
    SubjectInBox {
        index: usize,
        distance_m: f64,
        keep_out_m: f64,
    },
    #[error(
        "scene field `{field}` = {id}: marker id {id} is already used by another marker \
         (every marker of a scene needs its own id)"
    )]
    DuplicateMarkerId { field: String, id: u32 },
    #[error("scene field `search_box`: {0}")]
    SearchBox(#[source] skyframe_pso::PsoError),
    #[error("scene field `reference`: {0}")]
    Reference(#[source] skyframe_composition::CompositionError),
    #[error("scene field `reference`: inline table could not be re-encoded: {0}")]
    ReferenceEncode(#[from] toml::ser::Error),
    #[error("unknown built-in scene `{0}` (built-in: three-people, five-people)")]
    UnknownBuiltin(String),
}

/// One standing person as written in a scene file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Person {
    /// Floor position (x, y) of the person's axis, world frame, m.
    pub position_m: [f64; 2],
    pub height_m: f64,
    /// Shoulder width: the detector model's vertical cylinder of this
    /// diameter, which the rendered figure stays inside.
    pub width_m: f64,
}

/// An ArUco marker (OpenCV DICT_4X4_50). By default flat on the floor,
/// face up; with `height_m` and `tilt_deg` a board of its own, e.g. upright
/// on the back wall (`tilt_deg = 90`: face towards the world's −y at yaw 0,
/// printed top up). Its pose is `world_from_marker` =
/// translation(x, y, height) · Rz(yaw) · Rx(tilt), in OpenCV's marker frame
/// (x right, y up the printed marker, z out of its face).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Marker {
    /// Id in DICT_4X4_50 (`render::ARUCO_4X4_50_BITS`).
    pub id: u32,
    /// Position (x, y) of the marker's centre, world frame, m.
    pub position_m: [f64; 2],
    /// Height of the marker's centre above the floor, m.
    pub height_m: f64,
    /// Heading of the marker's x axis, + from world x towards world y.
    pub yaw_deg: f64,
    /// Rotation about the marker's x axis after the yaw: 0 face up, 90 upright.
    pub tilt_deg: f64,
    /// Side of the black square (border included), m.
    pub size_m: f64,
}

impl Marker {
    /// Whether the floor carries the marker (face up at height 0); any other
    /// marker is a board of its own in front of what lies behind it.
    pub fn on_floor(&self) -> bool {
        self.height_m == 0.0 && self.tilt_deg == 0.0
    }

    /// `world_from_marker` as a rotation matrix (columns: the marker's x, y
    /// and z axes in the world) and the centre, m.
    pub fn world_from_marker(&self) -> ([[f64; 3]; 3], [f64; 3]) {
        let (sy, cy) = self.yaw_deg.to_radians().sin_cos();
        let (st, ct) = self.tilt_deg.to_radians().sin_cos();
        let x_axis = [cy, sy, 0.0];
        let y_axis = [-sy * ct, cy * ct, st];
        let z_axis = [sy * st, -cy * st, ct];
        (
            [x_axis, y_axis, z_axis],
            [self.position_m[0], self.position_m[1], self.height_m],
        )
    }
}

impl Default for Marker {
    fn default() -> Self {
        Self {
            id: 0,
            position_m: [0.0, 0.0],
            height_m: 0.0,
            yaw_deg: 0.0,
            tilt_deg: 0.0,
            size_m: 0.3,
        }
    }
}

/// Where the drone waits before take-off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Takeoff {
    pub position_m: [f64; 2],
    /// Initial heading, + from world x towards world y.
    pub yaw_deg: f64,
}

impl Default for Takeoff {
    fn default() -> Self {
        Self {
            position_m: [0.0, 0.0],
            yaw_deg: 90.0,
        }
    }
}

/// The search box as written in a scene file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl Default for BoxSpec {
    fn default() -> Self {
        let paper = SearchBox::paper();
        Self {
            min_m: paper.min_m,
            max_m: paper.max_m,
        }
    }
}

/// The reference composition: a preset name or an inline reference table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ReferenceSpec {
    Preset(String),
    Inline(toml::Table),
}

/// Geometric detector effects, applied with and without noise: the viewpoint model's
/// occlusion and visibility rule (`skyframe_viewpoint::people`).
pub use skyframe_viewpoint::people::DetectorGeometry as DetectorConfig;

/// Random sensor noise. `enabled = false` gives the noise-free sensors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub enabled: bool,
    /// Gaussian jitter of each box edge: σ = edge_jitter_px + edge_jitter_fraction · box size.
    pub edge_jitter_px: f64,
    pub edge_jitter_fraction: f64,
    /// Probability that a visible person is missed in a frame.
    pub miss_probability: f64,
    /// Probability of one false-positive box in a frame.
    pub false_positive_rate: f64,
    /// Marker-based pose noise (white, per frame).
    pub pose_position_sigma_m: f64,
    pub pose_yaw_sigma_deg: f64,
    /// The telemetry's errors (`[noise.telemetry]`), applied while `enabled`.
    pub telemetry: TelemetryErrors,
}

impl NoiseConfig {
    /// The errors the telemetry carries: `telemetry`, or none with the
    /// noise off.
    pub fn telemetry_errors(&self) -> TelemetryErrors {
        if self.enabled {
            self.telemetry
        } else {
            TelemetryErrors::EXACT
        }
    }

    /// The standard deviations of the modelled marker pose: what its
    /// message's covariance says (zero with the noise off, where the pose
    /// is exact).
    pub fn pose_sigma(&self) -> PoseSigma {
        if self.enabled {
            PoseSigma {
                position_m: self.pose_position_sigma_m,
                yaw_rad: self.pose_yaw_sigma_deg.to_radians(),
            }
        } else {
            PoseSigma::EXACT
        }
    }
}

/// The standard deviations a pose message carries: position per axis, m,
/// and rotation per axis, rad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSigma {
    pub position_m: f64,
    pub yaw_rad: f64,
}

impl PoseSigma {
    pub const EXACT: Self = Self {
        position_m: 0.0,
        yaw_rad: 0.0,
    };
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            edge_jitter_px: 2.0,
            edge_jitter_fraction: 0.03,
            miss_probability: 0.05,
            false_positive_rate: 0.02,
            pose_position_sigma_m: 0.02,
            pose_yaw_sigma_deg: 0.5,
            telemetry: TelemetryErrors::default(),
        }
    }
}

impl NoiseConfig {
    /// Noise-free sensors.
    pub fn off() -> Self {
        Self {
            enabled: false,
            ..Self::default()
        }
    }
}

/// A scene file, exactly as written.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub people: Vec<Person>,
    #[serde(default)]
    pub marker: Marker,
    /// Further markers (`[[extra_markers]]`); with `marker`, the scene's marker map.
    #[serde(default)]
    pub extra_markers: Vec<Marker>,
    #[serde(default)]
    pub takeoff: Takeoff,
    #[serde(default)]
    pub search_box: BoxSpec,
    /// Subjects must stand at least this far outside the search box, m.
    #[serde(default = "default_keep_out_m")]
    pub keep_out_m: f64,
    pub reference: ReferenceSpec,
    /// How many subjects the photo should show; the number of people when absent.
    #[serde(default)]
    pub expected_subjects: Option<usize>,
    #[serde(default)]
    pub detector: DetectorConfig,
    #[serde(default)]
    pub noise: NoiseConfig,
    /// Viewpoint-search settings (`[search]`, the viewpoint crate's `SearchConfig`);
    /// its search box is always replaced by the scene's.
    #[serde(default)]
    pub search: Option<SearchConfig>,
}

fn default_keep_out_m() -> f64 {
    0.5
}

/// A validated scene.
#[derive(Debug, Clone)]
pub struct Scene {
    pub name: String,
    pub people: Vec<Person>,
    pub marker: Marker,
    /// Further markers; [`Scene::markers`] gives all of them.
    pub extra_markers: Vec<Marker>,
    pub takeoff: Takeoff,
    pub search_box: SearchBox,
    pub reference: Reference,
    pub expected_subjects: usize,
    pub detector: DetectorConfig,
    pub noise: NoiseConfig,
    /// Search settings from the scene, box already set to `search_box`.
    pub search: Option<SearchConfig>,
}

/// Built-in scenes: (name, TOML text).
const BUILTIN: [(&str, &str); 2] = [
    (
        "three-people",
        include_str!("../../../config/scenes/three-people.toml"),
    ),
    (
        "five-people",
        include_str!("../../../config/scenes/five-people.toml"),
    ),
];

impl Scene {
    /// Names of the compiled-in scenes.
    pub fn builtin_names() -> impl Iterator<Item = &'static str> {
        BUILTIN.iter().map(|(name, _)| *name)
    }

    /// A compiled-in scene by name.
    pub fn builtin(name: &str) -> Result<Self, SceneError> {
        let (_, text) = BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| SceneError::UnknownBuiltin(name.to_owned()))?;
        Self::from_toml_str(text)
    }

    /// Parses and validates a scene file's text.
    pub fn from_toml_str(text: &str) -> Result<Self, SceneError> {
        let file: SceneFile = toml::from_str(text).map_err(|e| {
            // One line: toml's own Display quotes the source over several lines.
            let offset = e.span().map_or(0, |span| span.start.min(text.len()));
            let before = text.get(..offset).unwrap_or_default();
            SceneError::Parse {
                line: before.matches('\n').count() + 1,
                column: before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1,
                message: e.message().replace('\n', " "),
            }
        })?;
        Self::from_file(file)
    }

    /// Validates a parsed scene file.
    pub fn from_file(file: SceneFile) -> Result<Self, SceneError> {
        if file.people.is_empty() {
            return Err(SceneError::NoSubjects);
        }
        let search_box = SearchBox::new(file.search_box.min_m, file.search_box.max_m)
            .map_err(SceneError::SearchBox)?;
        if search_box.min_m[2] < 0.2 {
            return out_of_range(
                "search_box.min_m[2]",
                search_box.min_m[2],
                "must be >= 0.2 m (above the floor)",
            );
        }
        finite_non_negative("keep_out_m", file.keep_out_m)?;
        for (i, person) in file.people.iter().enumerate() {
            for (d, &v) in person.position_m.iter().enumerate() {
                finite(&format!("people[{i}].position_m[{d}]"), v)?;
            }
            finite(&format!("people[{i}].height_m"), person.height_m)?;
            finite(&format!("people[{i}].width_m"), person.width_m)?;
            if !(0.3..=2.5).contains(&person.height_m) {
                return out_of_range(
                    &format!("people[{i}].height_m"),
                    person.height_m,
                    "must be in [0.3, 2.5] m",
                );
            }
            if !(0.1..=1.5).contains(&person.width_m) {
                return out_of_range(
                    &format!("people[{i}].width_m"),
                    person.width_m,
                    "must be in [0.1, 1.5] m",
                );
            }
            let distance_m = box_distance_xy(&search_box, person.position_m) - 0.5 * person.width_m;
            if distance_m < file.keep_out_m {
                return Err(SceneError::SubjectInBox {
                    index: i,
                    distance_m: distance_m.max(0.0),
                    keep_out_m: file.keep_out_m,
                });
            }
        }
        validate_marker("marker", &file.marker)?;
        for (i, marker) in file.extra_markers.iter().enumerate() {
            validate_marker(&format!("extra_markers[{i}]"), marker)?;
            let mut earlier = std::iter::once(&file.marker).chain(&file.extra_markers[..i]);
            if earlier.any(|m| m.id == marker.id) {
                return Err(SceneError::DuplicateMarkerId {
                    field: format!("extra_markers[{i}].id"),
                    id: marker.id,
                });
            }
        }
        for (d, &v) in file.takeoff.position_m.iter().enumerate() {
            finite(&format!("takeoff.position_m[{d}]"), v)?;
        }
        finite("takeoff.yaw_deg", file.takeoff.yaw_deg)?;
        validate_detector(&file.detector)?;
        validate_noise(&file.noise)?;
        let expected_subjects = file.expected_subjects.unwrap_or(file.people.len());
        if expected_subjects == 0 || expected_subjects > skyframe_msgs::MAX_DETECTIONS {
            return out_of_range(
                "expected_subjects",
                expected_subjects as f64,
                "must be in [1, 32]",
            );
        }
        if file.people.len() > skyframe_msgs::MAX_DETECTIONS {
            return out_of_range("people", file.people.len() as f64, "at most 32 people");
        }
        let reference = match &file.reference {
            ReferenceSpec::Preset(name) => {
                Reference::preset(name).map_err(SceneError::Reference)?
            }
            ReferenceSpec::Inline(table) => {
                let text = toml::to_string(table)?;
                Reference::from_toml_str(&text).map_err(SceneError::Reference)?
            }
        };
        let search = file.search.map(|mut config| {
            config.search_box = search_box;
            config
        });
        Ok(Self {
            name: file.name,
            people: file.people,
            marker: file.marker,
            extra_markers: file.extra_markers,
            takeoff: file.takeoff,
            search_box,
            reference,
            expected_subjects,
            detector: file.detector,
            noise: file.noise,
            search,
        })
    }

    /// Every marker of the scene: `marker` first, then `extra_markers` in file order.
    pub fn markers(&self) -> impl Iterator<Item = &Marker> {
        std::iter::once(&self.marker).chain(&self.extra_markers)
    }

    /// The centroid of the people's floor positions (the yaw rule aims at it).
    pub fn subjects_centroid_m(&self) -> [f64; 2] {
        let n = self.people.len() as f64;
        let sum = self.people.iter().fold([0.0, 0.0], |acc, p| {
            [acc[0] + p.position_m[0], acc[1] + p.position_m[1]]
        });
        [sum[0] / n, sum[1] / n]
    }

    /// The heading from `position_m` towards the subjects' centroid.
    pub fn yaw_towards_subjects_rad(&self, position_m: [f64; 3]) -> f64 {
        let c = self.subjects_centroid_m();
        (c[1] - position_m[1]).atan2(c[0] - position_m[0])
    }
}

/// Horizontal distance from a point to the box's footprint (0 inside).
fn box_distance_xy(search_box: &SearchBox, p: [f64; 2]) -> f64 {
    let dx = (search_box.min_m[0] - p[0])
        .max(p[0] - search_box.max_m[0])
        .max(0.0);
    let dy = (search_box.min_m[1] - p[1])
        .max(p[1] - search_box.max_m[1])
        .max(0.0);
    dx.hypot(dy)
}

fn finite(field: &str, value: f64) -> Result<(), SceneError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(SceneError::NonFinite {
            field: field.to_owned(),
            value,
        })
    }
}

fn finite_non_negative(field: &str, value: f64) -> Result<(), SceneError> {
    finite(field, value)?;
    if value < 0.0 {
        return out_of_range(field, value, "must be >= 0");
    }
    Ok(())
}

fn probability(field: &str, value: f64) -> Result<(), SceneError> {
    finite(field, value)?;
    if !(0.0..=1.0).contains(&value) {
        return out_of_range(field, value, "must be in [0, 1]");
    }
    Ok(())
}

fn out_of_range<T>(field: &str, value: f64, reason: &'static str) -> Result<T, SceneError> {
    Err(SceneError::OutOfRange {
        field: field.to_owned(),
        value,
        reason,
    })
}

/// Checks one marker; `prefix` names it in errors (`marker`, `extra_markers[1]`).
fn validate_marker(prefix: &str, marker: &Marker) -> Result<(), SceneError> {
    if marker.id as usize >= crate::render::ARUCO_4X4_50_BITS.len() {
        return out_of_range(
            &format!("{prefix}.id"),
            f64::from(marker.id),
            "DICT_4X4_50 has ids 0..49",
        );
    }
    for (d, &v) in marker.position_m.iter().enumerate() {
        finite(&format!("{prefix}.position_m[{d}]"), v)?;
    }
    finite(&format!("{prefix}.yaw_deg"), marker.yaw_deg)?;
    finite_non_negative(&format!("{prefix}.height_m"), marker.height_m)?;
    let tilt_field = format!("{prefix}.tilt_deg");
    finite(&tilt_field, marker.tilt_deg)?;
    if !(-90.0..=90.0).contains(&marker.tilt_deg) {
        return out_of_range(
            &tilt_field,
            marker.tilt_deg,
            "must be in [-90, 90] degrees (0 face up, 90 upright)",
        );
    }
    let size_field = format!("{prefix}.size_m");
    finite(&size_field, marker.size_m)?;
    if !(0.05..=2.0).contains(&marker.size_m) {
        return out_of_range(&size_field, marker.size_m, "must be in [0.05, 2] m");
    }
    Ok(())
}

fn validate_detector(d: &DetectorConfig) -> Result<(), SceneError> {
    probability(
        "detector.occlusion_merge_fraction",
        d.occlusion_merge_fraction,
    )?;
    probability(
        "detector.occlusion_drop_fraction",
        d.occlusion_drop_fraction,
    )?;
    probability("detector.min_visible_fraction", d.min_visible_fraction)?;
    if d.occlusion_drop_fraction < d.occlusion_merge_fraction {
        return out_of_range(
            "detector.occlusion_drop_fraction",
            d.occlusion_drop_fraction,
            "must be >= detector.occlusion_merge_fraction",
        );
    }
    Ok(())
}

fn validate_noise(n: &NoiseConfig) -> Result<(), SceneError> {
    finite_non_negative("noise.edge_jitter_px", n.edge_jitter_px)?;
    finite_non_negative("noise.edge_jitter_fraction", n.edge_jitter_fraction)?;
    probability("noise.miss_probability", n.miss_probability)?;
    probability("noise.false_positive_rate", n.false_positive_rate)?;
    finite_non_negative("noise.pose_position_sigma_m", n.pose_position_sigma_m)?;
    finite_non_negative("noise.pose_yaw_sigma_deg", n.pose_yaw_sigma_deg)?;
    n.telemetry.validate().map_err(|e| SceneError::OutOfRange {
        field: format!("noise.telemetry.{}", e.field),
        value: e.value,
        reason: e.reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
name = "t"
reference = "thirds-row-3"
[[people]]
position_m = [0.0, 3.0]
height_m = 1.7
width_m = 0.45
"#;

    #[test]
    fn telemetry_errors_are_read_and_checked_with_their_field() {
        let text = format!("{MINIMAL}\n[noise.telemetry]\nvelocity_noise_sigma_m_s = 0.1\n");
        let scene = Scene::from_toml_str(&text).unwrap();
        assert_eq!(scene.noise.telemetry.velocity_noise_sigma_m_s, 0.1);
        assert_eq!(
            scene.noise.telemetry.altitude_noise_sigma_m,
            TelemetryErrors::default().altitude_noise_sigma_m
        );
        let bad = format!("{MINIMAL}\n[noise.telemetry]\nyaw_offset_initial_deg = 200.0\n");
        let error = Scene::from_toml_str(&bad).unwrap_err().to_string();
        assert!(
            error.contains("`noise.telemetry.yaw_offset_initial_deg` = 200"),
            "{error}"
        );
    }

    #[test]
    fn built_in_scenes_load() {
        for name in Scene::builtin_names() {
            let scene = Scene::builtin(name).unwrap();
            assert_eq!(scene.name, name);
            assert_eq!(scene.expected_subjects, scene.people.len());
        }
        assert!(matches!(
            Scene::builtin("nope"),
            Err(SceneError::UnknownBuiltin(_))
        ));
    }

    #[test]
    fn a_minimal_scene_gets_the_defaults() {
        let scene = Scene::from_toml_str(MINIMAL).unwrap();
        assert_eq!(scene.search_box, SearchBox::paper());
        assert_eq!(scene.noise, NoiseConfig::default());
        assert!(
            (scene.yaw_towards_subjects_rad([0.0, 0.0, 1.0]) - std::f64::consts::FRAC_PI_2).abs()
                < 1e-12
        );
    }

    #[test]
    fn marker_ids_outside_dict_4x4_50_are_rejected() {
        let ok = format!("{MINIMAL}[marker]\nid = 49\n");
        assert_eq!(Scene::from_toml_str(&ok).unwrap().marker.id, 49);
        let bad = format!("{MINIMAL}[marker]\nid = 50\n");
        let err = Scene::from_toml_str(&bad).unwrap_err();
        assert!(err.to_string().contains("marker.id"), "{err}");
    }

    const WALL_MARKER: &str = "[[extra_markers]]\nid = 1\nposition_m = [-0.65, 5.85]\n\
        height_m = 2.6\ntilt_deg = 90.0\nsize_m = 0.7\n";

    #[test]
    fn an_extra_marker_parses_and_follows_the_marker() {
        let text = format!("{MINIMAL}{WALL_MARKER}[[extra_markers]]\nid = 7\n");
        let scene = Scene::from_toml_str(&text).unwrap();
        let wall = Marker {
            id: 1,
            position_m: [-0.65, 5.85],
            height_m: 2.6,
            yaw_deg: 0.0,
            tilt_deg: 90.0,
            size_m: 0.7,
        };
        let unset = Marker {
            id: 7,
            ..Marker::default()
        };
        assert_eq!(scene.extra_markers, vec![wall, unset]);
        let all: Vec<Marker> = scene.markers().copied().collect();
        assert_eq!(all, vec![Marker::default(), wall, unset]);
        assert!(!wall.on_floor());
        // No `[[extra_markers]]`: the marker alone.
        let alone = Scene::from_toml_str(MINIMAL).unwrap();
        assert_eq!(alone.markers().count(), 1);
    }

    #[test]
    fn a_marker_id_used_twice_is_rejected_with_the_id() {
        // The default `[marker]` has id 0.
        let text = format!("{MINIMAL}{}", WALL_MARKER.replace("id = 1", "id = 0"));
        let err = Scene::from_toml_str(&text).unwrap_err();
        assert!(
            matches!(&err, SceneError::DuplicateMarkerId { id: 0, field } if field == "extra_markers[0].id"),
            "{err}"
        );
        assert!(err.to_string().contains("marker id 0"), "{err}");
        // Two extra markers with one id.
        let text = format!("{MINIMAL}[marker]\nid = 3\n{WALL_MARKER}[[extra_markers]]\nid = 1\n");
        let err = Scene::from_toml_str(&text).unwrap_err();
        assert!(
            matches!(&err, SceneError::DuplicateMarkerId { id: 1, field } if field == "extra_markers[1].id"),
            "{err}"
        );
        assert!(err.to_string().contains("marker id 1"), "{err}");
    }

    #[test]
    fn an_extra_marker_is_validated_by_its_own_field_names() {
        let tilted = format!("{MINIMAL}{}", WALL_MARKER.replace("90.0", "95.0"));
        let err = Scene::from_toml_str(&tilted).unwrap_err();
        assert!(
            matches!(&err, SceneError::OutOfRange { field, value, .. }
                if field == "extra_markers[0].tilt_deg" && *value == 95.0),
            "{err}"
        );
        let second = format!("{MINIMAL}{WALL_MARKER}[[extra_markers]]\nid = 2\nsize_m = 3.0\n");
        let err = Scene::from_toml_str(&second).unwrap_err();
        assert!(err.to_string().contains("extra_markers[1].size_m"), "{err}");
        let nan = format!("{MINIMAL}{}", WALL_MARKER.replace("2.6", "nan"));
        let err = Scene::from_toml_str(&nan).unwrap_err();
        assert!(
            err.to_string().contains("extra_markers[0].height_m"),
            "{err}"
        );
        let id = format!("{MINIMAL}{}", WALL_MARKER.replace("id = 1", "id = 50"));
        let err = Scene::from_toml_str(&id).unwrap_err();
        assert!(err.to_string().contains("extra_markers[0].id"), "{err}");
    }

    #[test]
    fn no_subjects_is_rejected() {
        let text = "name = \"t\"\nreference = \"centred\"\npeople = []\n";
        let err = Scene::from_toml_str(text).unwrap_err();
        assert!(matches!(err, SceneError::NoSubjects), "{err}");
    }

    #[test]
    fn a_subject_inside_the_box_or_its_margin_is_rejected() {
        let inside = MINIMAL.replace("[0.0, 3.0]", "[0.5, 0.2]");
        let err = Scene::from_toml_str(&inside).unwrap_err();
        assert!(
            matches!(err, SceneError::SubjectInBox { index: 0, .. }),
            "{err}"
        );
        // 0.75 + 0.3 m: the body edge is 0.075 m from the box, inside the 0.5 m margin.
        let close = MINIMAL.replace("[0.0, 3.0]", "[0.0, 1.05]");
        let err = Scene::from_toml_str(&close).unwrap_err();
        assert!(err.to_string().contains("people[0]"), "{err}");
    }

    #[test]
    fn unknown_keys_and_nan_are_rejected_by_name() {
        let unknown = format!("{MINIMAL}colour = \"red\"\n");
        let err = Scene::from_toml_str(&unknown).unwrap_err();
        assert!(err.to_string().contains("colour"), "{err}");
        let nan = MINIMAL.replace("height_m = 1.7", "height_m = nan");
        let err = Scene::from_toml_str(&nan).unwrap_err();
        assert!(err.to_string().contains("people[0].height_m"), "{err}");
        let noise = format!("{MINIMAL}[noise]\nmiss_probability = 1.5\n");
        let err = Scene::from_toml_str(&noise).unwrap_err();
        assert!(err.to_string().contains("noise.miss_probability"), "{err}");
    }

    proptest::proptest! {
        #[test]
        fn any_text_or_numbers_give_a_scene_or_an_error(
            text in ".{0,200}",
            x in proptest::num::f64::ANY,
            h in proptest::num::f64::ANY,
            w in proptest::num::f64::ANY,
        ) {
            let _ = Scene::from_toml_str(&text);
            let numbers = MINIMAL
                .replace("[0.0, 3.0]", &format!("[{x:?}, 3.0]"))
                .replace("1.7", &format!("{h:?}"))
                .replace("0.45", &format!("{w:?}"));
            if let Ok(scene) = Scene::from_toml_str(&numbers) {
                let p = scene.people[0];
                proptest::prop_assert!(p.position_m[0].is_finite() && p.height_m.is_finite() && p.width_m.is_finite());
            }
        }
    }
}
