//! The daemon's config: the `[runtime]`, `[mission]`, `[backend]`,
//! `[recorder]` and `[live]` tables of `skyframe.toml`, the `[perception]` and `[slam]` node
//! tables ([`crate::nodes`]), plus the `[search]` table the viewpoint crate
//! defines.
//!
//! A flight's mission is `[mission]` (planner, seed, take-off spot, reference,
//! how many people), `[search]` (the box and budgets) and `[slam]`'s marker
//! map: with `[backend] kind = "bebop"` nothing else, and no scene is read.
//! With `kind = "sim"` the scene is the simulated world: it places the people
//! and the drone, and gives the take-off spot, the reference and the box where
//! `[mission]` leaves them out (a `[mission]` take-off spot also moves the
//! simulated drone there).
//!
//! Contract: every table rejects unknown keys; every number is checked; all
//! errors of a file are collected and returned together, each naming its key.
//! Other top-level tables belong to other parts of skyframe and are left to
//! them. `resolved_toml` renders the config actually used, for the recording.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use skyframe_composition::Reference;
use skyframe_mission::spec::ControlTuning;
use skyframe_mission::{DynamicsParams, ExpectedSubjects, MissionPlan, MissionSpec, PlannerKind};
use skyframe_recorder::{Compression, RecorderOptions};
use skyframe_sim::mission::mission_plan;
use skyframe_sim::{MissionConfig, Scene, SimLinkKind, SimPose};
use skyframe_viewpoint::SearchConfig;

use crate::bus::valid_instance;
use crate::nodes::{PerceptionSection, SlamSection};

/// `[runtime]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeSection {
    /// The iceoryx2 namespace: services are `skyframe/<instance>/<topic>`.
    pub instance: String,
    /// After SIGTERM the loop lands; it exits at the latest this much later.
    pub stop_grace_s: f64,
    /// 0: normal scheduling; 1-99: the loop thread runs `SCHED_FIFO` at this
    /// priority (needs root, CAP_SYS_NICE or LimitRTPRIO).
    pub realtime_priority: u8,
}

impl Default for RuntimeSection {
    fn default() -> Self {
        Self {
            instance: "default".into(),
            stop_grace_s: 30.0,
            realtime_priority: 0,
        }
    }
}

/// `[mission]`: what the user tells a flight (module contract).
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSection {
    /// `paper`, `skyframe`, `pso`, `grid` or `gp-ei`.
    pub planner: String,
    /// The planner's seed (with the sim backend also the simulated sensors').
    pub seed: u64,
    /// The mission is abandoned (the drone lands) after this long, s.
    pub max_mission_s: f64,
    /// Where the drone stands for take-off: floor x, y in the marker's world, m
    /// (kind `bebop`: required; `sim`: the scene's when absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub takeoff_m: Option<[f64; 2]>,
    /// The reference composition: a preset name or a reference TOML file
    /// (kind `bebop`: required; `sim`: the scene's when absent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// How many people the photo should show: `"detections"` (counted on the
    /// way into the box) or a number.
    pub expected_subjects: ExpectedSubjects,
}

impl Default for MissionSection {
    fn default() -> Self {
        Self {
            planner: "skyframe".into(),
            seed: 1,
            max_mission_s: 300.0,
            takeoff_m: None,
            reference: None,
            expected_subjects: ExpectedSubjects::FromDetections,
        }
    }
}

impl MissionSection {
    /// Every problem of the table, each naming its key.
    fn check(&self, kind: BackendKind, errors: &mut Vec<String>) {
        if let Err(error) = self.planner.parse::<PlannerKind>() {
            errors.push(format!("[mission] planner: {error}"));
        }
        if !(self.max_mission_s.is_finite() && self.max_mission_s > 0.0) {
            errors.push(format!(
                "[mission] max_mission_s = {}: must be a positive number of seconds",
                self.max_mission_s
            ));
        }
        match self.takeoff_m {
            Some(xy) if xy.iter().any(|v| !v.is_finite() || v.abs() > MAX_WORLD_M) => {
                errors.push(format!(
                    "[mission] takeoff_m = {xy:?}: must be two finite metres within {MAX_WORLD_M} m of the marker"
                ));
            }
            None if kind == BackendKind::Bebop => errors.push(
                "[mission] takeoff_m: required with [backend] kind = \"bebop\": where the drone stands for take-off, floor x, y in metres from the marker".into(),
            ),
            _ => {}
        }
        match &self.reference {
            Some(name) => {
                if let Err(error) = load_reference(name) {
                    errors.push(format!("[mission] reference = {name:?}: {error}"));
                }
            }
            None if kind == BackendKind::Bebop => errors.push(format!(
                "[mission] reference: required with [backend] kind = \"bebop\": a preset ({}) or a reference TOML file",
                Reference::preset_names().join(", ")
            )),
            None => {}
        }
    }
}

/// The farthest a take-off spot may be from the marker, m (an indoor room).
pub const MAX_WORLD_M: f64 = 100.0;

/// Which drone the loop flies (`[backend] kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// The simulator.
    #[default]
    Sim,
    /// A Bebop 2, or `skyframe emulate`, over its real protocol.
    Bebop,
}

/// `[backend]`: which drone the loop flies.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackendSection {
    /// `sim` (the simulator) or `bebop` (a Bebop 2, or `skyframe emulate`,
    /// over its real protocol: pose and detections come from the slam and
    /// perception nodes, the mission from `[mission]` and `[search]`).
    pub kind: BackendKind,
    /// The simulated world (kind `sim` only): a built-in scene name or a
    /// scene TOML file; `three-people` when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<String>,
    /// Render and record a camera frame every this many ticks (0: never).
    pub frame_every_ticks: u64,
    /// The simulated flight's pose (kind `sim`, lockstep): `modelled` (the
    /// marker pose's model) or `slam` (slam-lite on the rendered frames,
    /// inside the tick).
    pub pose: SimPose,
    /// The simulated link (kind `sim`): `drone` (the pose a video latency
    /// late, telemetry and commands a tick late, as on a real flight) or
    /// `exact` (every sample within its tick; kinder than any drone).
    pub link: SimLinkKind,
    /// `[backend.bebop]`: the drone's address, ports and link thresholds
    /// (kind `bebop`; defaults for the real drone at 192.168.42.1).
    pub bebop: skyframe_bebop::driver::Bebop2Config,
}

impl Default for BackendSection {
    fn default() -> Self {
        Self {
            kind: BackendKind::Sim,
            scene: None,
            frame_every_ticks: 15,
            pose: SimPose::Modelled,
            link: SimLinkKind::Drone,
            bebop: skyframe_bebop::driver::Bebop2Config::default(),
        }
    }
}

/// `[recorder]`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderSection {
    /// Where `skyframe run` writes its MCAP file when no `--record` is given;
    /// empty: no recording.
    pub path: String,
    pub compression: Compression,
    pub chunk_size_bytes: u64,
    pub jpeg_quality: u8,
}

impl Default for RecorderSection {
    fn default() -> Self {
        let options = RecorderOptions::default();
        Self {
            path: String::new(),
            compression: options.compression,
            chunk_size_bytes: options.chunk_size_bytes,
            jpeg_quality: options.jpeg_quality,
        }
    }
}

impl RecorderSection {
    pub fn options(&self) -> RecorderOptions {
        RecorderOptions {
            compression: self.compression,
            chunk_size_bytes: self.chunk_size_bytes,
            jpeg_quality: self.jpeg_quality,
        }
    }
}

/// `[live]`: the live view over the Foxglove WebSocket protocol
/// (`skyframe_recorder::live`, docs/runtime.md "Live view").
#[derive(Debug, Clone, PartialEq, Eq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveSection {
    /// `IP:PORT` to serve on (e.g. `127.0.0.1:8765`); empty: no live view.
    pub address: String,
}

impl LiveSection {
    /// The address to serve on, when the live view is on.
    pub fn socket_addr(&self) -> Option<std::net::SocketAddr> {
        // Checked by `from_toml_str`.
        skyframe_recorder::live::parse_address(&self.address).ok()
    }

    fn is_off(&self) -> bool {
        self.address.is_empty()
    }
}

/// The tables the daemon reads.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct DaemonConfig {
    pub runtime: RuntimeSection,
    pub mission: MissionSection,
    pub backend: BackendSection,
    pub recorder: RecorderSection,
    /// Not stored in recordings while off (they stay as they were).
    #[serde(skip_serializing_if = "LiveSection::is_off")]
    pub live: LiveSection,
    pub perception: PerceptionSection,
    pub slam: SlamSection,
    pub search: Option<SearchConfig>,
}

/// Every problem of one config file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{} config error(s):\n  {}", .0.len(), .0.join("\n  "))]
pub struct ConfigErrors(pub Vec<String>);

/// The parsed scene and mission of a config.
pub struct SimMission {
    pub scene: Scene,
    pub mission: MissionConfig,
}

fn section<T: for<'de> Deserialize<'de> + Default>(
    table: &toml::Table,
    name: &str,
    errors: &mut Vec<String>,
) -> Option<T> {
    match table.get(name) {
        None => Some(T::default()),
        Some(value) => match value.clone().try_into::<T>() {
            Ok(parsed) => Some(parsed),
            Err(error) => {
                errors.push(format!("[{name}]: {}", error.message().trim()));
                None
            }
        },
    }
}

/// A node table, parsed by its own `parse` (all its errors at once).
fn node_section<T: Default>(
    table: &toml::Table,
    name: &str,
    parse: fn(&toml::Value) -> Result<T, Vec<String>>,
    errors: &mut Vec<String>,
) -> Option<T> {
    match table.get(name) {
        None => Some(T::default()),
        Some(value) => parse(value).map_err(|found| errors.extend(found)).ok(),
    }
}

impl DaemonConfig {
    /// Parses and checks `text`; all errors at once.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigErrors> {
        let table: toml::Table = text.parse().map_err(|error: toml::de::Error| {
            ConfigErrors(vec![error.to_string().trim().to_string()])
        })?;
        let mut errors = Vec::new();
        let runtime = section::<RuntimeSection>(&table, "runtime", &mut errors);
        let mission = section::<MissionSection>(&table, "mission", &mut errors);
        let backend = section::<BackendSection>(&table, "backend", &mut errors);
        let recorder = section::<RecorderSection>(&table, "recorder", &mut errors);
        let live = section::<LiveSection>(&table, "live", &mut errors);
        let perception = node_section(
            &table,
            "perception",
            PerceptionSection::from_value,
            &mut errors,
        );
        let slam = node_section(&table, "slam", SlamSection::from_value, &mut errors);
        let search = match table.get("search") {
            None => Some(None),
            Some(value) => match value.clone().try_into::<SearchConfig>() {
                Ok(search) => match search.validate() {
                    Ok(()) => Some(Some(search)),
                    Err(error) => {
                        errors.push(format!("[search]: {error}"));
                        None
                    }
                },
                Err(error) => {
                    errors.push(format!("[search]: {}", error.message().trim()));
                    None
                }
            },
        };
        if let Some(runtime) = &runtime {
            if !valid_instance(&runtime.instance) {
                errors.push(format!(
                    "[runtime] instance = {:?}: must be 1-64 characters of A-Z a-z 0-9 _ -",
                    runtime.instance
                ));
            }
            if runtime.realtime_priority > 99 {
                errors.push(format!(
                    "[runtime] realtime_priority = {}: must be 0 (off) or 1-99",
                    runtime.realtime_priority
                ));
            }
            if !(runtime.stop_grace_s.is_finite() && runtime.stop_grace_s > 0.0) {
                errors.push(format!(
                    "[runtime] stop_grace_s = {}: must be a positive number of seconds",
                    runtime.stop_grace_s
                ));
            }
        }
        if let Some(backend) = &backend {
            if let Err(error) = backend.bebop.validate() {
                errors.push(error.to_string());
            }
            match (&backend.scene, backend.kind) {
                (Some(scene), BackendKind::Sim) => {
                    if let Err(error) = load_scene(scene) {
                        errors.push(format!("[backend] scene = {scene:?}: {error}"));
                    }
                }
                (Some(_), BackendKind::Bebop) => errors.push(
                    "[backend] scene: a real drone flies in the real room, not a scene: leave scene out with kind = \"bebop\" (the mission is [mission] and [search])".into(),
                ),
                (None, _) => {}
            }
            if let Some(mission) = &mission {
                mission.check(backend.kind, &mut errors);
            }
        }
        if let Some(recorder) = &recorder {
            if !(1..=100).contains(&recorder.jpeg_quality) {
                errors.push(format!(
                    "[recorder] jpeg_quality = {}: must be in 1..=100",
                    recorder.jpeg_quality
                ));
            }
            if recorder.chunk_size_bytes < 1024 {
                errors.push(format!(
                    "[recorder] chunk_size_bytes = {}: must be at least 1024",
                    recorder.chunk_size_bytes
                ));
            }
        }
        if let Some(live) = &live
            && !live.is_off()
            && let Err(error) = skyframe_recorder::live::parse_address(&live.address)
        {
            errors.push(format!("[live] address: {error}"));
        }
        if let Some(backend) = &backend
            && backend.kind == BackendKind::Bebop
            && backend.link != SimLinkKind::Drone
        {
            errors.push(
                "[backend] link: the simulator's link, for kind = \"sim\" only (a Bebop's link is the drone's)".into(),
            );
        }
        if let (Some(backend), Some(slam)) = (&backend, &slam)
            && backend.pose == SimPose::Slam
        {
            if backend.kind == BackendKind::Bebop {
                errors.push(
                    "[backend] pose = \"slam\": the simulator's pose source, for kind = \"sim\" only (a Bebop's pose comes from [slam])".into(),
                );
            } else if slam.enabled {
                errors.push(
                    "[backend] pose = \"slam\" runs slam-lite inside the lockstep tick; with [slam] enabled = true the slam node gives the pose: choose one".into(),
                );
            }
        }
        if let (Some(backend), Some(perception), Some(slam)) = (&backend, &perception, &slam) {
            for (name, enabled) in [("perception", perception.enabled), ("slam", slam.enabled)] {
                if enabled && backend.kind == BackendKind::Sim && backend.frame_every_ticks == 0 {
                    errors.push(format!(
                        "[{name}] enabled = true: the node needs camera frames, set [backend] frame_every_ticks > 0"
                    ));
                }
            }
        }
        match (
            runtime, mission, backend, recorder, live, perception, slam, search,
        ) {
            (
                Some(runtime),
                Some(mission),
                Some(backend),
                Some(recorder),
                Some(live),
                Some(perception),
                Some(slam),
                Some(search),
            ) if errors.is_empty() => Ok(Self {
                runtime,
                mission,
                backend,
                recorder,
                live,
                perception,
                slam,
                search,
            }),
            _ => Err(ConfigErrors(errors)),
        }
    }

    /// The config as used, as TOML (stored in recordings).
    pub fn resolved_toml(&self) -> Result<String, ConfigErrors> {
        toml::to_string(self).map_err(|error| {
            ConfigErrors(vec![format!("cannot render the resolved config: {error}")])
        })
    }

    /// The sim backend's world (the scene, with `[mission]`'s take-off spot
    /// and reference put into it) and its mission config.
    pub fn sim_mission(&self) -> Result<SimMission, ConfigErrors> {
        let name = self.backend.scene.as_deref().unwrap_or(DEFAULT_SCENE);
        let mut scene = load_scene(name)
            .map_err(|error| ConfigErrors(vec![format!("[backend] scene: {error}")]))?;
        if let Some(takeoff_m) = self.mission.takeoff_m {
            scene.takeoff.position_m = takeoff_m;
        }
        if let Some(reference) = &self.mission.reference {
            scene.reference = load_reference(reference)
                .map_err(|error| ConfigErrors(vec![format!("[mission] reference: {error}")]))?;
        }
        let mut mission = MissionConfig::for_scene(&scene, self.planner()?, self.mission.seed);
        if let Some(search) = &self.search {
            mission.search = search.clone();
            mission.search.search_box = scene.search_box;
        }
        mission.max_mission_s = self.mission.max_mission_s;
        mission.render_photo = self.backend.frame_every_ticks > 0;
        mission.frame_every_ticks = self.backend.frame_every_ticks;
        mission = mission
            .with_pose(self.backend.pose)
            .with_link(self.backend.link);
        mission.tuning = self.tuning();
        Ok(SimMission { scene, mission })
    }

    /// What the flight is told before take-off: from `[mission]` and
    /// `[search]` alone for a real drone, through the scene for the sim.
    pub fn mission_spec(&self) -> Result<MissionSpec, ConfigErrors> {
        let mut plan = match self.backend.kind {
            BackendKind::Sim => return Ok(self.sim_mission_spec(&self.sim_mission()?)),
            BackendKind::Bebop => {
                let missing = |key: &str| {
                    ConfigErrors(vec![format!(
                        "[mission] {key}: required with [backend] kind = \"bebop\""
                    )])
                };
                let reference = self
                    .mission
                    .reference
                    .as_deref()
                    .ok_or_else(|| missing("reference"))?;
                MissionPlan {
                    planner: self.planner()?,
                    seed: self.mission.seed,
                    search: self.search.clone().unwrap_or_default(),
                    takeoff_m: self.mission.takeoff_m.ok_or_else(|| missing("takeoff_m"))?,
                    reference: load_reference(reference).map_err(|error| {
                        ConfigErrors(vec![format!("[mission] reference: {error}")])
                    })?,
                    expected_subjects: self.mission.expected_subjects,
                    airframe: DynamicsParams::default(),
                    tuning: self.tuning(),
                    max_mission_s: self.mission.max_mission_s,
                }
            }
        };
        plan.expected_subjects = self.mission.expected_subjects;
        Ok(MissionSpec::from_plan(&plan))
    }

    /// The spec of the simulated flight `sim` (this config's
    /// [`Self::sim_mission`]): the scene's plan, with `[mission]
    /// expected_subjects`.
    pub fn sim_mission_spec(&self, sim: &SimMission) -> MissionSpec {
        let mut plan = mission_plan(&sim.scene, &sim.mission);
        plan.expected_subjects = self.mission.expected_subjects;
        MissionSpec::from_plan(&plan)
    }

    fn planner(&self) -> Result<PlannerKind, ConfigErrors> {
        self.mission
            .planner
            .parse::<PlannerKind>()
            .map_err(|error| ConfigErrors(vec![format!("[mission] planner: {error}")]))
    }

    /// slam-lite's pose comes from the video, 0.1–0.5 s late, and so does the
    /// simulated pose on the drone's link: the position loop is tuned for it
    /// (docs/sim.md, "Late pose").
    fn tuning(&self) -> ControlTuning {
        if self.slam.enabled {
            ControlTuning::LatePose
        } else {
            skyframe_sim::tuning_for(self.backend.pose, self.backend.link.timing())
        }
    }

    /// The recording path: `--record` wins, then `[recorder] path`.
    pub fn record_path(&self, cli: Option<PathBuf>) -> Option<PathBuf> {
        cli.or_else(|| (!self.recorder.path.is_empty()).then(|| PathBuf::from(&self.recorder.path)))
    }
}

/// The sim backend's world when `[backend] scene` is absent.
pub const DEFAULT_SCENE: &str = "three-people";

/// A reference preset by name (or alias), or a reference TOML file: the one
/// reading of a `reference` every command shares.
#[expect(
    clippy::disallowed_methods,
    reason = "the daemon reads the files its config names"
)]
pub fn load_reference(name_or_path: &str) -> Result<Reference, String> {
    match Reference::preset(name_or_path) {
        Ok(reference) => return Ok(reference),
        Err(skyframe_composition::CompositionError::UnknownPreset { .. }) => {}
        Err(error) => return Err(error.to_string()),
    }
    let text = std::fs::read_to_string(name_or_path).map_err(|error| {
        format!(
            "not a preset ({}) and not readable as a file: {error}",
            Reference::preset_names().join(", ")
        )
    })?;
    Reference::from_toml_str(&text).map_err(|error| error.to_string())
}

/// A built-in scene by name, or a scene file.
#[expect(
    clippy::disallowed_methods,
    reason = "the daemon reads the config file it is started with"
)]
pub fn load_scene(name_or_path: &str) -> Result<Scene, String> {
    if let Some(seed) = skyframe_sim::study::random_scene_seed(name_or_path) {
        return skyframe_sim::study::random_scene(seed).map_err(|error| error.to_string());
    }
    if Scene::builtin_names().any(|name| name == name_or_path) {
        return Scene::builtin(name_or_path).map_err(|error| error.to_string());
    }
    let text = std::fs::read_to_string(name_or_path)
        .map_err(|error| format!("not a built-in scene and not readable as a file: {error}"))?;
    Scene::from_toml_str(&text).map_err(|error| error.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_parse_and_resolve() {
        let config = DaemonConfig::from_toml_str("").expect("empty is all defaults");
        assert_eq!(config.runtime.instance, "default");
        let again = DaemonConfig::from_toml_str(&config.resolved_toml().expect("render"))
            .expect("round trip");
        assert_eq!(again, config);
    }

    #[test]
    fn the_live_address_is_off_by_default_and_checked() {
        let off = DaemonConfig::from_toml_str("").expect("defaults");
        assert_eq!(off.live.socket_addr(), None);
        assert!(!off.resolved_toml().expect("render").contains("[live]"));

        let on = DaemonConfig::from_toml_str("[live]\naddress = \"127.0.0.1:8765\"\n")
            .expect("loopback");
        assert_eq!(
            on.live.socket_addr(),
            Some(std::net::SocketAddr::from(([127, 0, 0, 1], 8765)))
        );
        let again =
            DaemonConfig::from_toml_str(&on.resolved_toml().expect("render")).expect("round trip");
        assert_eq!(again, on);

        let errors = DaemonConfig::from_toml_str("[live]\naddress = \"localhost\"\n")
            .expect_err("not IP:PORT")
            .0;
        assert_eq!(errors.len(), 1, "{errors:?}");
        assert!(
            errors[0].starts_with("[live] address") && errors[0].contains("\"localhost\""),
            "{}",
            errors[0]
        );
    }

    #[test]
    fn a_pinned_search_config_round_trips() {
        let config = DaemonConfig {
            search: Some(SearchConfig::default()),
            ..DaemonConfig::default()
        };
        let text = config.resolved_toml().expect("render");
        assert_eq!(DaemonConfig::from_toml_str(&text).expect("parse"), config);
    }

    #[test]
    fn an_unknown_backend_kind_names_the_two_there_are() {
        let errors = DaemonConfig::from_toml_str("[backend]\nkind = \"drone\"\n")
            .expect_err("bad")
            .0;
        let joined = errors.join("\n");
        assert!(
            joined.contains("drone") && joined.contains("sim") && joined.contains("bebop"),
            "{joined}"
        );
    }

    #[test]
    fn every_error_is_listed() {
        let text = r#"
            [runtime]
            instance = "has space"
            stop_grace_s = -1.0
            [mission]
            planner = "random"
            [backend]
            scene = "no-such-scene"
            [recorder]
            jpeg_quality = 0
            chunk_size_bytes = 5
        "#;
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        let joined = errors.join("\n");
        for key in [
            "instance",
            "stop_grace_s",
            "planner",
            "scene",
            "jpeg_quality",
            "chunk_size_bytes",
        ] {
            assert!(joined.contains(key), "{key} missing from:\n{joined}");
        }
        assert_eq!(errors.len(), 6, "{joined}");
    }

    #[test]
    fn the_slam_pose_of_the_simulator_is_refused_where_it_cannot_run() {
        let bebop = "[mission]\ntakeoff_m = [0.0, -0.75]\nreference = \"triangle\"\n[backend]\nkind = \"bebop\"\npose = \"slam\"\n";
        let errors = DaemonConfig::from_toml_str(bebop).expect_err("bebop").0;
        assert!(
            errors
                .iter()
                .any(|e| e.contains("[backend] pose") && e.contains("kind = \"sim\" only")),
            "{errors:?}"
        );
        let both = "[backend]\npose = \"slam\"\n[slam]\nenabled = true\n";
        let errors = DaemonConfig::from_toml_str(both).expect_err("both").0;
        assert!(
            errors
                .iter()
                .any(|e| e.contains("[backend] pose") && e.contains("choose one")),
            "{errors:?}"
        );
        let sim = DaemonConfig::from_toml_str("[backend]\npose = \"slam\"\n").expect("sim");
        let mission = sim.sim_mission().expect("mission").mission;
        assert_eq!(mission.pose, SimPose::Slam);
        assert_eq!(
            mission.tuning,
            skyframe_mission::spec::ControlTuning::LatePose
        );
    }

    #[test]
    fn the_simulated_link_is_the_drone_s_unless_asked_and_the_tuning_follows_it() {
        use skyframe_mission::spec::ControlTuning;
        use skyframe_sim::link::LinkTiming;
        let mission = DaemonConfig::from_toml_str("")
            .expect("defaults")
            .sim_mission()
            .expect("mission")
            .mission;
        assert_eq!(
            (mission.link_timing, mission.tuning),
            (LinkTiming::DRONE, ControlTuning::LatePose)
        );
        let exact = DaemonConfig::from_toml_str("[backend]\nlink = \"exact\"\n")
            .expect("exact")
            .sim_mission()
            .expect("mission")
            .mission;
        assert_eq!(
            (exact.link_timing, exact.tuning),
            (LinkTiming::FRESH, ControlTuning::Fresh)
        );
        let bebop = "[mission]\ntakeoff_m = [0.0, -0.75]\nreference = \"triangle\"\n[backend]\nkind = \"bebop\"\nlink = \"exact\"\n";
        let errors = DaemonConfig::from_toml_str(bebop).expect_err("bebop").0;
        assert!(
            errors
                .iter()
                .any(|e| e.contains("[backend] link") && e.contains("kind = \"sim\" only")),
            "{errors:?}"
        );
        let unknown = DaemonConfig::from_toml_str("[backend]\nlink = \"wifi\"\n");
        assert!(
            unknown.is_err_and(|e| e
                .0
                .iter()
                .any(|e| e.contains("wifi") && e.contains("exact"))),
            "an unknown link is an error naming it and the choices"
        );
    }

    #[test]
    fn node_tables_are_checked_with_the_rest() {
        let text = "[backend]\nframe_every_ticks = 0\n[perception]\nenabled = true\nscale_stepp = 1.2\n[slam]\nenabled = true\nmarker_size_m = -1.0\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 2, "{joined}");
        assert!(
            joined.contains("scale_stepp") && joined.contains("marker_size_m"),
            "{joined}"
        );
        let text = "[backend]\nframe_every_ticks = 0\n[perception]\nenabled = true\n[slam]\nenabled = true\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("no frames").0;
        assert_eq!(errors.len(), 2, "{errors:?}");
        assert!(
            errors.iter().all(|e| e.contains("frame_every_ticks")),
            "{errors:?}"
        );
        let text = "[perception]\nenabled = true\ndetector = \"cascade\"\npath = \"x.xml\"\n[slam]\nenabled = true\nmarker_id = 3\n";
        let config = DaemonConfig::from_toml_str(text).expect("valid");
        let again = DaemonConfig::from_toml_str(&config.resolved_toml().expect("render"))
            .expect("round trip");
        assert_eq!(again, config);
    }

    #[test]
    fn the_bebop_backend_parses_and_names_bad_link_keys() {
        let text = "[mission]\ntakeoff_m = [0.0, -1.2]\nreference = \"centred\"\n[backend]\nkind = \"bebop\"\n[backend.bebop]\naddress = \"127.0.0.1\"\ndiscovery_port = 4444\n[backend.bebop.link]\nlink_lost_ms = 800\n";
        let config = DaemonConfig::from_toml_str(text).expect("valid");
        assert_eq!(config.backend.kind, BackendKind::Bebop);
        assert_eq!(config.backend.bebop.address, "127.0.0.1");
        assert_eq!(config.backend.bebop.discovery_port, 4444);
        assert_eq!(config.backend.bebop.link.link_lost_ms, 800);
        assert_eq!(
            config.backend.bebop.d2c_port, 43210,
            "defaults fill the rest"
        );
        let again = DaemonConfig::from_toml_str(&config.resolved_toml().expect("render"))
            .expect("round trip");
        assert_eq!(again, config);
        let bad = "[backend]\nkind = \"bebop\"\n[backend.bebop.link]\nlink_degraded_ms = 900\n";
        let errors = DaemonConfig::from_toml_str(bad)
            .expect_err("degraded after lost")
            .0;
        assert!(errors[0].contains("link_degraded_ms"), "{errors:?}");
        let typo = "[backend.bebop]\nadress = \"x\"\n";
        let errors = DaemonConfig::from_toml_str(typo)
            .expect_err("unknown key")
            .0;
        assert!(errors[0].contains("adress"), "{errors:?}");
    }

    #[test]
    fn the_shipped_config_documents_the_bebop_defaults() {
        let text = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/skyframe.toml"
        ));
        let config = DaemonConfig::from_toml_str(text).expect("config/skyframe.toml");
        assert_eq!(
            config.backend.bebop,
            skyframe_bebop::driver::Bebop2Config::default()
        );
    }

    #[test]
    fn a_real_flight_s_mission_comes_from_the_mission_file_alone() {
        let text = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/missions/bebop-room.toml"
        ));
        let config = DaemonConfig::from_toml_str(text).expect("config/missions/bebop-room.toml");
        assert_eq!(config.backend.kind, BackendKind::Bebop);
        let spec = config.mission_spec().expect("spec");
        assert_eq!(spec.takeoff_m, [0.0, -1.0]);
        assert_eq!(spec.reference, Reference::preset("thirds-row-3").unwrap());
        assert_eq!(spec.expected_subjects, ExpectedSubjects::FromDetections);
        assert_eq!(spec.search.search_box.min_m, [-1.5, -1.0, 0.8]);
        // The video pose is late: the position loop is tuned for it.
        assert_eq!(
            spec.control.mpc.weight_position_xy,
            skyframe_mission::spec::LATE_POSE_WEIGHT_POSITION_XY
        );
        // A scene named for a real drone is refused, not silently used.
        let with_scene = text.replace(
            "kind = \"bebop\"",
            "kind = \"bebop\"\nscene = \"three-people\"",
        );
        let errors = DaemonConfig::from_toml_str(&with_scene)
            .expect_err("scene")
            .0;
        assert!(
            errors.len() == 1 && errors[0].contains("[backend] scene"),
            "{errors:?}"
        );
    }

    #[test]
    fn a_real_flight_without_its_room_names_every_missing_key() {
        let text = "[mission]\nexpected_subjects = 0\n[backend]\nkind = \"bebop\"\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        assert!(
            errors.len() == 1 && errors[0].contains("expected_subjects = 0"),
            "{errors:?}"
        );
        let text = "[backend]\nkind = \"bebop\"\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 2, "{joined}");
        assert!(
            joined.contains("[mission] takeoff_m: required")
                && joined.contains("[mission] reference: required"),
            "{joined}"
        );
        let text = "[mission]\ntakeoff_m = [0.0, nan]\nreference = \"nope\"\nplanner = \"x\"\nmax_mission_s = 0.0\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        let joined = errors.join("\n");
        assert_eq!(errors.len(), 4, "{joined}");
        for key in [
            "takeoff_m",
            "reference = \"nope\"",
            "planner",
            "max_mission_s",
        ] {
            assert!(joined.contains(key), "{key} missing from:\n{joined}");
        }
        let text = "[mission]\nexpected_subjects = \"some\"\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        assert!(errors[0].contains("\"detections\""), "{errors:?}");
    }

    #[test]
    fn a_sim_flight_s_mission_file_moves_the_drone_and_sets_the_reference() {
        let text =
            "[mission]\ntakeoff_m = [0.5, -1.0]\nreference = \"centred\"\nexpected_subjects = 3\n";
        let config = DaemonConfig::from_toml_str(text).expect("valid");
        let sim = config.sim_mission().expect("sim");
        assert_eq!(sim.scene.takeoff.position_m, [0.5, -1.0]);
        assert_eq!(sim.scene.reference, Reference::preset("centred").unwrap());
        let spec = config.mission_spec().expect("spec");
        assert_eq!(spec.takeoff_m, [0.5, -1.0]);
        assert_eq!(spec.expected_subjects, ExpectedSubjects::Count(3));
        let again = DaemonConfig::from_toml_str(&config.resolved_toml().expect("render"))
            .expect("round trip");
        assert_eq!(again, config);
    }

    #[test]
    fn unknown_keys_are_rejected_per_table() {
        let text = "[runtime]\ninstanse = \"x\"\n[recorder]\ncompression = \"gzip\"\n";
        let errors = DaemonConfig::from_toml_str(text).expect_err("bad").0;
        assert_eq!(errors.len(), 2, "{errors:?}");
        assert!(
            errors[0].contains("[runtime]") && errors[0].contains("instanse"),
            "{errors:?}"
        );
        assert!(
            errors[1].contains("[recorder]") && errors[1].contains("gzip"),
            "{errors:?}"
        );
    }
}
