//! `skyframe plan` end to end: the binary driven over stdin/stdout with an analytic
//! objective, and its failure modes (malformed lines, bad observations, early EOF, bad
//! config) each ending with a non-zero exit and a one-line reason.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};

use serde_json::{Value, json};

const OPTIMUM: [f64; 3] = [0.4, -0.2, 1.2];

/// A smooth single-basin D^c with its minimum 0.5 at `OPTIMUM`.
fn objective(p: [f64; 3]) -> f64 {
    let w = [0.9, 0.6, 0.5];
    let r2: f64 = (0..3).map(|d| ((p[d] - OPTIMUM[d]) / w[d]).powi(2)).sum();
    0.5 + 2.0 * (1.0 - (-0.5 * r2).exp())
}

fn repo_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(rel)
}

fn plan(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .arg("plan")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn skyframe plan")
}

fn as_point(v: &Value) -> [f64; 3] {
    let a = v.as_array().expect("a JSON array");
    assert_eq!(a.len(), 3, "{v}");
    std::array::from_fn(|i| a[i].as_f64().expect("a number"))
}

/// Answers every ask with the tell object `tell(ask)` until `done` (at most 500 asks);
/// returns the done object and the asks.
fn converse_lines(
    args: &[&str],
    tell: &mut dyn FnMut([f64; 3]) -> Value,
) -> (Value, Vec<[f64; 3]>) {
    let mut child = plan(args);
    let mut stdin = child.stdin.take().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut asks = Vec::new();
    let done = loop {
        let mut line = String::new();
        if stdout.read_line(&mut line).unwrap() == 0 {
            break None;
        }
        let msg: Value = serde_json::from_str(&line).expect("one JSON object per line");
        if let Some(done) = msg.get("done") {
            break Some(done.clone());
        }
        let ask = as_point(&msg["ask"]);
        asks.push(ask);
        writeln!(stdin, "{}", json!({ "tell": tell(ask) })).unwrap();
        stdin.flush().unwrap();
        if asks.len() >= 500 {
            break None;
        }
    };
    drop(stdin);
    let status = child.wait().unwrap();
    let done = done.expect("the planner ended without done (or never finished)");
    assert!(status.success());
    (done, asks)
}

/// Answers every ask with `dc(ask)`, 2.5 s apart, until `done`.
fn converse(args: &[&str], dc: &dyn Fn([f64; 3]) -> Value) -> (Value, Vec<[f64; 3]>) {
    let mut t_s = 0.0;
    converse_lines(args, &mut |ask| {
        t_s += 2.5;
        json!({"position": ask, "dc": dc(ask), "t_s": t_s})
    })
}

#[test]
fn skyframe_converges_near_the_optimum() {
    let (done, asks) = converse(&["--seed", "3"], &|p| {
        let f = objective(p);
        json!([f, f * 1.02, f * 0.98, f * 1.01, 5.0 * f])
    });
    let best = as_point(&done["best"]);
    let dist = (0..3)
        .map(|d| (best[d] - OPTIMUM[d]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        dist < 0.2,
        "best {best:?} is {dist} m from the optimum after {} asks",
        asks.len()
    );
    let best_dc = done["best_dc"].as_f64().unwrap();
    assert!((best_dc - objective(best)).abs() < 0.05, "{done}");
    assert_eq!(done["reason"], "converged", "{done}");
    assert_eq!(done["observations"].as_u64().unwrap() as usize, asks.len());
}

#[test]
fn paper_method_with_scalar_dc_stops_on_the_budget() {
    let (done, asks) = converse(
        &[
            "--method",
            "paper",
            "--max-observations",
            "9",
            "--seed",
            "1",
        ],
        &|p| json!(objective(p)),
    );
    assert_eq!(asks.len(), 9);
    assert_eq!(done["reason"], "budget", "{done}");
    let b = as_point(&done["best"]);
    assert!(
        (-1.5..=1.5).contains(&b[0])
            && (-0.75..=0.75).contains(&b[1])
            && (0.8..=1.8).contains(&b[2])
    );
}

#[test]
fn the_same_seed_gives_the_same_conversation() {
    let run = || {
        converse(&["--seed", "11", "--max-observations", "10"], &|p| {
            json!([objective(p), objective(p)])
        })
    };
    let (a, asks_a) = run();
    let (b, asks_b) = run();
    assert_eq!(asks_a, asks_b);
    assert_eq!(a, b);
}

/// Feeds `lines` after the first ask and returns (exit success, stderr).
fn fail_with(args: &[&str], lines: &[String]) -> (bool, String) {
    let mut child = plan(args);
    let mut stdin = child.stdin.take().unwrap();
    for line in lines {
        // The process may already have exited; a broken pipe is part of the test.
        let _ = writeln!(stdin, "{line}");
    }
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    (out.status.success(), String::from_utf8(out.stderr).unwrap())
}

fn first_ask(args: &[&str]) -> [f64; 3] {
    let mut child = plan(args);
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    as_point(&serde_json::from_str::<Value>(&line).unwrap()["ask"])
}

#[test]
fn malformed_lines_fail_with_a_one_line_reason() {
    let ask = first_ask(&[]);
    let cases = [
        ("not json".to_owned(), "line 1"),
        (
            r#"{"tell":{"position":[0,0],"dc":1,"t_s":0}}"#.to_owned(),
            "line 1",
        ),
        (
            json!({"tell": {"position": ask, "dc": 1.0}}).to_string(),
            "t_s",
        ),
        (
            json!({"tell": {"position": ask, "dc": 1.0, "t_s": 1.0, "extra": 2}}).to_string(),
            "extra",
        ),
        (json!({"ask": ask}).to_string(), "line 1"),
        (
            json!({"tell": {"position": ask, "dc": [], "t_s": 1.0}}).to_string(),
            "dc_frames is empty",
        ),
        (
            json!({"tell": {"position": [ask[0] + 1.0, ask[1], ask[2]], "dc": 1.0, "t_s": 1.0}})
                .to_string(),
            "arrival_radius_m",
        ),
        (
            json!({"tell": {"position": ask, "dc": 1.0, "t_s": -1.0}}).to_string(),
            "t_s",
        ),
    ];
    for (line, needle) in cases {
        let (ok, stderr) = fail_with(&[], std::slice::from_ref(&line));
        assert!(!ok, "{line} was accepted");
        assert!(
            stderr.contains(needle),
            "{line}: stderr {stderr:?} lacks {needle:?}"
        );
        assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr:?}");
    }
}

#[test]
fn eof_before_done_is_an_error() {
    let (ok, stderr) = fail_with(&[], &[]);
    assert!(!ok);
    assert!(
        stderr.contains("stdin closed before the search finished"),
        "{stderr}"
    );
}

#[test]
fn config_file_is_read_and_checked() {
    let repo_config = repo_path("config/skyframe.toml");
    // The shipped config spells out exactly the built-in defaults.
    let text = std::fs::read_to_string(&repo_config).unwrap();
    let table: toml::Table = toml::from_str(&text).unwrap();
    let search: skyframe_viewpoint::SearchConfig = table["search"].clone().try_into().unwrap();
    assert_eq!(search, skyframe_viewpoint::SearchConfig::default());

    let dir = std::env::temp_dir().join(format!("skyframe-plan-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // Other top-level tables belong to other parts of skyframe and are ignored.
    let other = dir.join("other.toml");
    std::fs::write(&other, format!("{text}\n[camera]\nfx = 537.29\n")).unwrap();
    let (done, asks) = converse(
        &[
            "--config",
            other.to_str().unwrap(),
            "--max-observations",
            "7",
        ],
        &|p| json!(objective(p)),
    );
    assert_eq!(asks.len(), 7);
    assert_eq!(done["reason"], "budget");

    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[search]\nmax_observatons = 3\n").unwrap();
    let (ok, stderr) = fail_with(&["--config", bad.to_str().unwrap()], &[]);
    assert!(!ok);
    assert!(stderr.contains("max_observatons"), "{stderr}");

    let invalid = dir.join("invalid.toml");
    std::fs::write(&invalid, "[search]\ntimeout_s = -1.0\n").unwrap();
    let (ok, stderr) = fail_with(&["--config", invalid.to_str().unwrap()], &[]);
    assert!(!ok);
    assert!(stderr.contains("timeout_s"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();

    let (ok, stderr) = fail_with(&["--method", "random"], &[]);
    assert!(!ok);
    assert!(stderr.contains("paper"), "{stderr}");
}

/// Like `converse`, with the benchmark's flight model for the time (1 m/s and 3 s per
/// observation from the box's floor-face centre); every tell is `tell(ask, t_s)`.
fn converse_with(args: &[&str], tell: &mut dyn FnMut([f64; 3], f64) -> Value) -> (Value, usize) {
    let (mut t_s, mut position) = (0.0, [0.0, -0.75, 0.8]);
    let (done, asks) = converse_lines(args, &mut |ask| {
        let d: f64 = (0..3)
            .map(|k| (ask[k] - position[k]).powi(2))
            .sum::<f64>()
            .sqrt();
        t_s += d + 3.0;
        position = ask;
        tell(ask, t_s)
    });
    (done, asks.len())
}

/// A tell line of the three-people scene's noise-free objective, with what the camera saw.
fn scene_tell(objective: &skyframe_sim::study::Objective, ask: [f64; 3], t_s: f64) -> Value {
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    let (dc, view) = objective.frame(ask, &mut rng);
    json!({
        "position": ask,
        "dc": dc,
        "t_s": t_s,
        "camera": {"forward_xy": [view.yaw_rad.cos(), view.yaw_rad.sin()], "pitch_deg": 0.0},
        "image": [856, 480],
        "boxes": view.boxes_px,
    })
}

#[test]
fn boxes_make_the_search_model_based_and_it_finds_the_scene_s_optimum_fast() {
    use skyframe_sim::camera::Intrinsics;
    use skyframe_sim::truth::{TRUTH_DIMS, TruthGrid, scene_scorer};
    let scene = skyframe_sim::Scene::builtin("three-people").unwrap();
    let objective = skyframe_sim::study::Objective::new(&scene, false);
    let k = Intrinsics::BEBOP2;
    let truth = TruthGrid::compute(&scene, &scene_scorer(&scene, &k), &k, TRUTH_DIMS).unwrap();
    let args = [
        "--reference",
        "thirds-row-3",
        "--expected-subjects",
        "3",
        "--seed",
        "2",
    ];
    let (done, asks) = converse_with(&args, &mut |ask, t_s| scene_tell(&objective, ask, t_s));
    let best = as_point(&done["best"]);
    let gap = (objective.true_dc(best).unwrap() - truth.best_dc) / truth.best_dc;
    assert!(gap <= 0.03, "gap {gap} after {asks} observations: {done}");
    assert_eq!(done["reason"], "converged", "{done}");
    // The black-box search on the same objective, without the boxes.
    let (blind, blind_asks) = converse_with(&args, &mut |ask, t_s| {
        let mut tell = scene_tell(&objective, ask, t_s);
        let map = tell.as_object_mut().unwrap();
        for key in ["camera", "image", "boxes"] {
            map.remove(key);
        }
        tell
    });
    let blind_gap =
        (objective.true_dc(as_point(&blind["best"])).unwrap() - truth.best_dc) / truth.best_dc;
    assert!(
        gap <= blind_gap && asks <= blind_asks,
        "with boxes: gap {gap}, {asks} observations; without: gap {blind_gap}, {blind_asks}"
    );
}

#[test]
fn bad_boxes_and_cameras_fail_with_a_one_line_reason_naming_the_field() {
    let ask = first_ask(&[]);
    let camera = json!({"forward_xy": [0.0, 1.0], "pitch_deg": 0.0});
    let tell = |extra: Value| {
        let mut t = json!({"position": ask, "dc": 1.0, "t_s": 1.0});
        for (k, v) in extra.as_object().unwrap() {
            t[k] = v.clone();
        }
        json!({ "tell": t }).to_string()
    };
    let cases = [
        (
            tell(json!({"camera": camera, "image": [856, 480], "boxes": [[300, 100, 200, 300]]})),
            "boxes[0]",
        ),
        (
            tell(
                json!({"camera": camera, "image": [856, 480], "boxes": [[10, 10, 50, 90], [800, 100, 900, 300]]}),
            ),
            "boxes[1]",
        ),
        (
            tell(json!({"camera": {"forward_xy": [0.0, 0.0]}, "image": [856, 480], "boxes": []})),
            "camera.forward_xy",
        ),
        (tell(json!({"boxes": [[10, 10, 50, 90]]})), "camera"),
        (
            tell(json!({"camera": camera, "image": [640, 480], "boxes": []})),
            "image",
        ),
        (tell(json!({"camera": camera, "boxes": []})), "image"),
        (
            tell(json!({"camera": camera, "image": [856, 480], "boxes": [[10, 10, 50]]})),
            "line 1",
        ),
        (
            format!(
                r#"{{"tell":{{"position":{},"dc":1.0,"t_s":1.0,"camera":{camera},"image":[856,480],"boxes":[[1e999,0,5,5]]}}}}"#,
                json!(ask)
            ),
            "line 1",
        ),
    ];
    for (line, needle) in cases {
        let (ok, stderr) = fail_with(&[], std::slice::from_ref(&line));
        assert!(!ok, "{line} was accepted");
        assert!(
            stderr.contains(needle),
            "{line}: stderr {stderr:?} lacks {needle:?}"
        );
        assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr:?}");
    }
}
