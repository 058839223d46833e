//! Whole-system tests of simulated photo missions: the `skyframe sim` binary
//! and the lockstep mission (`skyframe_runtime::daemon::run_mission`) end to end, in lockstep (no wall clock, no
//! timing thresholds), with and without injected faults; the recorded
//! `flight.mcap` agrees with `summary.json`.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::{Path, PathBuf};
use std::process::Command;

use skyframe_mission::PlannerKind;
use skyframe_runtime::daemon::run_mission;
use skyframe_sim::{MissionConfig, Scene};

fn out_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("sim_missions")
        .join(name);
    // A leftover from an earlier run must not satisfy this one.
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `skyframe` that must succeed (its stderr in the failure message).
fn skyframe_ok(args: &[&str]) -> std::process::Output {
    let out = skyframe(args);
    assert!(
        out.status.success(),
        "skyframe {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn skyframe(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .output()
        .expect("the skyframe binary runs")
}

#[test]
fn the_same_scene_and_seed_give_byte_identical_results() {
    let a = out_dir("determinism_a");
    let b = out_dir("determinism_b");
    for dir in [&a, &b] {
        let out = skyframe_ok(&[
            "sim",
            "--scene",
            "three-people",
            "--seed",
            "7",
            "--out",
            dir.to_str().unwrap(),
        ]);
        // Piped: no progress line on stderr.
        assert!(!String::from_utf8_lossy(&out.stderr).contains('\r'));
    }
    let summary_a = std::fs::read(a.join("summary.json")).unwrap();
    assert_eq!(summary_a, std::fs::read(b.join("summary.json")).unwrap());
    for picture in ["map.png", "trajectory.png", "photo.png"] {
        let bytes = std::fs::read(a.join(picture)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{picture}");
        assert_eq!(bytes, std::fs::read(b.join(picture)).unwrap(), "{picture}");
    }
    let summary: serde_json::Value = serde_json::from_slice(&summary_a).unwrap();
    assert_eq!(summary["scene"], "three-people");
    assert_eq!(summary["method"], "skyframe");
    assert_eq!(summary["seed"], 7);
    assert_eq!(summary["status"], "ok");
    // It took off: every pre-flight check is listed, each passed.
    let checks = summary["preflight"].as_array().unwrap();
    assert_eq!(checks.len(), 7, "{checks:?}");
    assert!(checks.iter().all(|c| c["passed"] == true), "{checks:?}");
    assert_eq!(checks[3]["check"], "camera pose");
    assert_eq!(checks[4]["check"], "pose tracking");
    assert_eq!(checks[5]["check"], "in fence");
    for key in [
        "final_dc",
        "true_best_dc",
        "gap",
        "search_time_s",
        "flight_time_s",
        "path_length_m",
    ] {
        assert!(summary[key].as_f64().unwrap().is_finite(), "{key}");
    }
    assert_eq!(summary["final_position_m"].as_array().unwrap().len(), 3);
    assert_eq!(summary["true_best_position_m"].as_array().unwrap().len(), 3);
    let observations = summary["observations"].as_array().unwrap();
    assert!(!observations.is_empty());
    for o in observations {
        assert!(o["t_s"].is_f64() && o["dc"].is_f64() && o["position_m"].is_array());
    }
    // The gap is what the documented formula gives from the two D^c values.
    let (f, t) = (
        summary["final_dc"].as_f64().unwrap(),
        summary["true_best_dc"].as_f64().unwrap(),
    );
    assert!((summary["gap"].as_f64().unwrap() - (f - t) / t).abs() < 1e-12);
    // A different seed flies a different mission.
    let c = out_dir("determinism_c");
    let out = skyframe_ok(&["sim", "--seed", "8", "--out", c.to_str().unwrap()]);
    assert!(out.status.success());
    assert_ne!(summary_a, std::fs::read(c.join("summary.json")).unwrap());
}

#[test]
fn a_mission_on_each_built_in_scene_completes_inside_the_box() {
    for name in Scene::builtin_names() {
        let scene = Scene::builtin(name).unwrap();
        // paper and pso fly the same mission step to their 120 s timeout: the
        // planners' own tests cover them, this one the missions.
        for planner in [PlannerKind::Grid, PlannerKind::Skyframe] {
            let mut config = MissionConfig::for_scene(&scene, planner, 3);
            config.render_photo = false;
            let report = run_mission(&scene, &config, None).unwrap();
            assert_eq!(report.status, "ok", "{name} with {planner}");
            let outcome = report.outcome.expect("the search finished");
            assert!(
                scene.search_box.contains(outcome.best_position_m),
                "{name} {planner}"
            );
            // The photo is taken where the drone settled: within the arrival radius of the box.
            let clamped = scene.search_box.clamp(report.final_position_m);
            let outside: f64 = (0..3)
                .map(|k| (clamped[k] - report.final_position_m[k]).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                outside < 0.1,
                "{name} {planner}: {:?}",
                report.final_position_m
            );
            // skyframe's photo is well composed: within 25 % of the
            // scene's noise-free optimum where the product meets it on
            // nine runs in ten (three-people: p90 4.4 % over 20 seeds,
            // docs/viewpoint.md §Measured). Five-people does not (p90
            // 43 %: its VB-clustered D^c changes by tens of percent with a
            // degree of heading), so its gap is a measured rate, printed
            // here like the grid's, the paper's baseline.
            let intrinsics = skyframe_sim::camera::Intrinsics::BEBOP2;
            let scorer = skyframe_sim::truth::scene_scorer(&scene, &intrinsics);
            let truth = skyframe_sim::truth::TruthGrid::compute(
                &scene,
                &scorer,
                &intrinsics,
                skyframe_sim::truth::TRUTH_DIMS,
            )
            .unwrap();
            let gap = skyframe_sim::truth::relative_gap(report.final_dc, truth.best_dc);
            println!("{name} with {planner}: gap {:.1} %", 100.0 * gap);
            if planner == PlannerKind::Skyframe && name != "five-people" {
                assert!(gap <= 0.25, "{name} with {planner}: gap {gap}");
            }
            assert!(
                report.search_time_s > 0.0
                    && report.search_time_s <= config.search.timeout_s + 20.0
            );
            assert!(report.flight_time_s > report.search_time_s);
            assert!(report.photo.is_some());
        }
    }
}

#[test]
fn bad_scene_files_are_rejected_with_clear_errors() {
    let dir = out_dir("bad_scenes");
    let person = "[[people]]\nposition_m = [0.0, 3.0]\nheight_m = 1.7\nwidth_m = 0.45\n";
    let cases = [
        (
            "no_subjects",
            "name = \"x\"\nreference = \"centred\"\npeople = []\n".to_owned(),
            "no subjects",
        ),
        (
            "inside_box",
            format!(
                "name = \"x\"\nreference = \"centred\"\n{}",
                person.replace("[0.0, 3.0]", "[0.2, 0.1]")
            ),
            "people[0]",
        ),
        (
            "unknown_key",
            format!("name = \"x\"\nreference = \"centred\"\nlighting = 3\n{person}"),
            "lighting",
        ),
        (
            "nan",
            format!(
                "name = \"x\"\nreference = \"centred\"\n{}",
                person.replace("1.7", "nan")
            ),
            "people[0].height_m",
        ),
        (
            "bad_reference",
            format!("name = \"x\"\nreference = \"no-such-preset\"\n{person}"),
            "reference",
        ),
    ];
    for (name, text, expected) in cases {
        let path = dir.join(format!("{name}.toml"));
        std::fs::write(&path, &text).unwrap();
        let out = skyframe(&[
            "sim",
            "--scene",
            path.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ]);
        assert!(!out.status.success(), "{name} was accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expected), "{name}: {stderr}");
        assert_eq!(
            stderr.trim_end().lines().count(),
            1,
            "{name}: one line: {stderr}"
        );
        assert!(Scene::from_toml_str(&text).is_err(), "{name}");
    }
    let out = skyframe(&["sim", "--scene", "no-such-scene"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("three-people"));
    let out = skyframe(&["sim", "--method", "random"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("random"));
    let out = skyframe(&["sim", "--reference", "/nonexistent/look.toml"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/look.toml"));
    let out = skyframe(&[
        "sim",
        "--scene",
        "random",
        "--runs",
        "2",
        "--reference",
        "centred",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("each random scene"));
}

#[test]
fn the_comparison_tabulates_every_planner() {
    let dir = out_dir("comparison");
    let out = skyframe(&[
        "sim",
        "--runs",
        "2",
        "--seed",
        "5",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    // stderr is a pipe here: the progress bar stays off it.
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains('\r') && !stderr.contains('\u{1b}'),
        "progress drawn into a pipe: {stderr:?}"
    );
    for method in ["paper", "pso", "grid", "gp-ei", "skyframe"] {
        assert!(
            table.lines().any(|l| l.starts_with(method)),
            "{method} in {table}"
        );
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("comparison.json")).unwrap()).unwrap();
    assert_eq!(json["seeds"], serde_json::json!([5, 6]));
    let methods = json["methods"].as_array().unwrap();
    assert_eq!(methods.len(), 5);
    for m in methods {
        assert_eq!(m["runs"], 2);
        let p50 = m["median_gap"].as_f64().unwrap();
        let p90 = m["p90_gap"].as_f64().unwrap();
        assert!(p50 <= p90, "{m}");
        assert!(
            m["median_search_time_s"].as_f64().unwrap() <= m["max_search_time_s"].as_f64().unwrap()
        );
    }
    assert_eq!(json["runs"].as_array().unwrap().len(), 10);
}

#[test]
fn a_random_scene_mission_locates_its_people_and_replays_by_its_name() {
    let dir = out_dir("random_scene");
    skyframe_ok(&[
        "sim",
        "--scene",
        "random",
        "--seed",
        "4",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["scene"], "random-4");
    let truth = summary["true_subjects"].as_array().unwrap();
    let predicted = summary["predicted_subjects"].as_array().unwrap();
    assert_eq!(predicted.len(), truth.len(), "{summary}");
    let floor = |v: &serde_json::Value| [0, 1].map(|k| v["floor_m"][k].as_f64().unwrap());
    for p in predicted {
        let nearest = truth
            .iter()
            .map(|t| {
                let (a, b) = (floor(p), floor(t));
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 0.3, "{p} is {nearest} m from every person");
    }
    skyframe_ok(&[
        "replay",
        "--check",
        dir.join("flight.mcap").to_str().unwrap(),
    ]);
}

#[test]
fn the_objective_benchmark_tabulates_every_arm_whatever_the_thread_count() {
    let run = |threads: &str| {
        let dir = out_dir(&format!("objective_{threads}"));
        let out = skyframe_ok(&[
            "sim",
            "--runs",
            "3",
            "--scene",
            "random",
            "--objective",
            "--noise",
            "off",
            "--threads",
            threads,
            "--out",
            dir.to_str().unwrap(),
        ]);
        (
            String::from_utf8_lossy(&out.stdout).into_owned(),
            std::fs::read(dir.join("objective.json")).unwrap(),
        )
    };
    let (table, json) = run("1");
    for arm in [
        "skyframe+boxes",
        "skyframe",
        "gp-ei",
        "pso",
        "grid",
        "paper",
    ] {
        assert!(
            table
                .lines()
                .any(|l| l.split_whitespace().next() == Some(arm)),
            "{arm} in {table}"
        );
    }
    let study: serde_json::Value = serde_json::from_slice(&json).unwrap();
    assert_eq!(study["arms"].as_array().unwrap().len(), 6);
    assert_eq!(study["runs"].as_array().unwrap().len(), 18);
    for r in study["runs"].as_array().unwrap() {
        assert!(r["gap"].as_f64().unwrap() >= -0.5, "{r}");
    }
    assert_eq!(json, run("2").1);
}

/// The control crate's geofence of a scene: its box plus the default 0.3 m margin.
fn geofence(scene: &Scene) -> skyframe_control::Aabb {
    skyframe_control::Aabb {
        min_m: scene.search_box.min_m,
        max_m: scene.search_box.max_m,
    }
    .inflated(skyframe_control::ControlConfig::default().geofence_margin_m)
}

#[test]
fn a_mission_with_random_faults_keeps_its_limits_and_its_recording_agrees() {
    use skyframe_msgs::LoopInputs;
    use skyframe_recorder::{RecordingReader, channels};
    use skyframe_runtime::mission::MissionOutputs;
    use skyframe_sim::truth::FenceWatch;

    let dir = out_dir("random_faults");
    skyframe_ok(&[
        "sim",
        "--faults",
        "random",
        "--seed",
        "4",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    let faults = &summary["faults"];
    assert_eq!(faults["packet_loss"].as_array().unwrap().len(), 2);
    assert_eq!(faults["gust"].as_array().unwrap().len(), 3);
    // Every state off the ground counts (take-off and landing included);
    // once the drone has been inside the fence, it stays inside.
    let summary_excursion = summary["max_geofence_excursion_m"].as_f64().unwrap();
    let summary_once_inside = summary["max_geofence_excursion_once_inside_m"]
        .as_f64()
        .unwrap();
    let summary_distance = summary["min_subject_distance_m"].as_f64().unwrap();
    let keep_out = summary["keep_out_m"].as_f64().unwrap();
    println!(
        "fence excursion {summary_excursion:.3} m in every state, {summary_once_inside:.3} m once inside"
    );
    assert!(summary_once_inside <= 0.1, "{summary_once_inside}");
    // The pose the loop flew on is honest against the truth: an honest
    // covariance puts 0.27 % outside its 3σ ellipse; one claiming too
    // little (or zero, as the simulator's did) far more.
    let pose_samples = summary["pose_samples"].as_u64().unwrap();
    let beyond = summary["pose_beyond_3sigma_fraction"].as_f64().unwrap();
    println!(
        "poses beyond 3 sigma: {:.2} % of {pose_samples}",
        100.0 * beyond
    );
    // Enough samples that 1 % is a few of them (the search now ends in
    // about 10 s: 409 samples on this seed).
    assert!(pose_samples > 300, "{pose_samples}");
    assert!(beyond <= 0.01, "{beyond}");
    assert!(
        summary_distance > keep_out,
        "{summary_distance} vs {keep_out}"
    );

    // The recording's poses (what the drone's localiser said, tick by tick)
    // give the same figures within the pose noise (σ 0.02 m) and the staleness
    // of a pose held through a pose loss.
    let scene = Scene::builtin("three-people").unwrap();
    let fence = geofence(&scene);
    let subjects: Vec<skyframe_control::Subject> = scene
        .people
        .iter()
        .map(|p| skyframe_control::Subject {
            floor_position_m: p.position_m,
            radius_m: 0.5 * p.width_m,
        })
        .collect();
    let mut inputs: Vec<LoopInputs> = Vec::new();
    let mut outputs: Vec<MissionOutputs> = Vec::new();
    for message in RecordingReader::open(&dir.join("flight.mcap")).unwrap() {
        let message = message.unwrap();
        if &*message.channel.topic == channels::LOOP_INPUTS {
            inputs.push(message.decode_exact().unwrap());
        } else if &*message.channel.topic == channels::LOOP_OUTPUTS {
            outputs.push(message.decode_exact().unwrap());
        }
    }
    assert_eq!(inputs.len(), outputs.len());
    assert!(outputs.last().unwrap().finished);
    // The fence as the summary counts it, on the recorded poses and the
    // flying state the recorded telemetry gave.
    let mut watch = FenceWatch::new(fence.min_m, fence.max_m);
    let mut distance = f64::INFINITY;
    for i in &inputs {
        let (Some(pose), Some(telemetry)) = (i.pose, i.telemetry) else {
            continue;
        };
        let flying_state = skyframe_msgs::link::Telemetry::try_from(telemetry)
            .unwrap()
            .flying_state;
        let p = pose.world_from_body_translation_m;
        watch.observe(p, flying_state);
        distance = distance.min(skyframe_control::min_subject_distance(p, &subjects).unwrap());
    }
    let excursion = watch.worst_m();
    assert!(
        (excursion - summary_excursion).abs() <= 0.1,
        "recorded {excursion} vs summary {summary_excursion}"
    );
    assert!(
        (distance - summary_distance).abs() <= 0.1,
        "recorded {distance} vs summary {summary_distance}"
    );
    // A pose loss while the mission flew reached the controller: it held
    // and recovered. (The random windows span the whole mission cap; a
    // mission may land before any of them.)
    let changes = summary["state_changes"].as_array().unwrap();
    let at = |state: &str| {
        changes
            .iter()
            .find(|c| c["state"] == state)
            .and_then(|c| c["t_s"].as_f64())
    };
    let (searching_s, landing_s) = (at("Search").unwrap(), at("Land").unwrap());
    let pose_lost_in_flight = faults["pose_loss"].as_array().unwrap().iter().any(|w| {
        let start_s = w["start_s"].as_f64().unwrap();
        (searching_s..landing_s).contains(&start_s)
    });
    println!("pose lost in flight: {pose_lost_in_flight}; {changes:?}");
    if pose_lost_in_flight {
        assert!(changes.iter().any(|c| c["state"] == "Hold"), "{changes:?}");
        assert!(changes.iter().any(|c| c["reason"] == "Recovered"));
    }
}

#[test]
fn a_long_pose_loss_from_a_fault_file_lands_the_drone() {
    let dir = out_dir("pose_loss");
    let faults = dir.join("faults.toml");
    std::fs::write(&faults, "[[pose_loss]]\nstart_s = 8.0\nduration_s = 5.0\n").unwrap();
    let out = skyframe(&[
        "sim",
        "--faults",
        faults.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    // No photo: the mission ends with an error status, after writing its summary.
    assert!(!out.status.success());
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["status"], "no photo");
    let changes: Vec<(f64, String, String)> = summary["state_changes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["t_s"].as_f64().unwrap(),
                c["state"].as_str().unwrap().to_owned(),
                c["reason"].as_str().unwrap().to_owned(),
            )
        })
        .collect();
    // Hold once the pose is 0.5 s stale, land 3 s after it became unusable
    // (docs/failsafe.md R10, R6), each within a tick of its deadline.
    let hold = changes.iter().find(|c| c.1 == "Hold").expect("a hold");
    assert_eq!(hold.2, "Trigger(PoseLost)");
    assert!(hold.0 > 8.0 && hold.0 <= 8.0 + 0.5 + 0.07, "{hold:?}");
    let land = changes.iter().find(|c| c.1 == "Land").expect("a landing");
    assert_eq!(land.2, "Trigger(PoseLost)");
    assert!(
        land.0 >= hold.0 + 3.0 - 1e-9 && land.0 <= hold.0 + 3.0 + 0.07,
        "{land:?} after {hold:?}"
    );
    assert_eq!(changes.last().unwrap().1, "Idle");

    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[[gust]]\nstart_s = 1.0\nduration_s = 1.0\nacceleration_m_s2 = [nan, 0.0]\n",
    )
    .unwrap();
    let out = skyframe(&[
        "sim",
        "--faults",
        bad.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("gust[0].acceleration_m_s2[0]"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
