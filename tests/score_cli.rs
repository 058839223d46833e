//! Whole-binary tests of `skyframe score`: good input in text and JSON, the
//! input's own reference, and bad input (malformed JSON, NaN, unknown keys,
//! negative sizes, unknown references) exiting non-zero with a one-line reason.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::PathBuf;
use std::process::{Command, Output};

fn skyframe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .output()
        .expect("the skyframe binary runs")
}

fn data(name: &str) -> String {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
        .display()
        .to_string()
}

/// Writes `text` to a fresh file in the target's temporary directory.
fn input(name: &str, text: &str) -> String {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("score_cli");
    std::fs::create_dir_all(&dir).expect("temporary directory");
    let path = dir.join(name);
    std::fs::write(&path, text).expect("temporary file");
    path.display().to_string()
}

/// Asserts a failure with exactly one line on stderr that mentions `needle`.
fn assert_fails_with(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "should fail; stderr: {stderr}");
    assert_eq!(
        stderr.lines().count(),
        1,
        "one-line reason expected: {stderr}"
    );
    assert!(stderr.contains(needle), "`{needle}` not in: {stderr}");
    assert!(output.stdout.is_empty(), "nothing on stdout on failure");
}

fn json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("stdout is one JSON object")
}

#[test]
fn scores_two_people_in_text() {
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        "rule-of-thirds-2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("D^c = "), "{text}");
    assert!(text.contains("rule-of-thirds-2"), "{text}");
    assert!(text.contains("mean (425.0, 475.0)"), "{text}");
}

#[test]
fn json_output_has_dc_and_the_mixture() {
    let out = skyframe(&["score", "--boxes", &data("two_people.json"), "--json"]);
    let v = json(&out);
    let dc = v["dc"].as_f64().expect("dc is a number");
    let kl = v["kl"].as_f64().expect("kl is a number");
    assert_eq!(dc, kl + v["edge_penalty"].as_f64().expect("edge_penalty"));
    assert!(
        dc > 0.0 && dc < 0.1,
        "two people near the third points: {dc}"
    );
    assert_eq!(v["used_vb"], false);
    assert_eq!(v["reference_name"], "rule-of-thirds-2");
    let mixture = v["mixture"].as_array().expect("mixture is an array");
    assert_eq!(mixture.len(), 2);
    // Box [330, 290, 520, 660]: centre (425, 475), σ = (190/4, 370/4).
    assert_eq!(mixture[0]["mean"], serde_json::json!([425.0, 475.0]));
    assert_eq!(mixture[0]["weight"], 0.5);
    assert_eq!(mixture[0]["cov"][0][0], 47.5 * 47.5);
    assert_eq!(v["reference"].as_array().map(Vec::len), Some(2));
}

#[test]
fn the_inputs_reference_overrides_the_flag_and_round_trips() {
    // Score the default output's mixture as the reference: a perfect match.
    let first = json(&skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--json",
    ]));
    let with_reference = serde_json::json!({
        "image": [1280, 720],
        "boxes": [[330, 290, 520, 660], [770, 310, 950, 670]],
        "reference": first["mixture"],
    });
    let path = input("self_reference.json", &with_reference.to_string());
    let v = json(&skyframe(&[
        "score",
        "--boxes",
        &path,
        "--reference",
        "centred",
        "--json",
    ]));
    assert!(v["dc"].as_f64().expect("dc").abs() < 1e-9, "{v}");
    assert_eq!(v["reference_name"], "input reference");
}

#[test]
fn kl_methods_by_name() {
    for method in [
        "variational",
        "matching",
        "unscented",
        "product",
        "durrieu-lower",
        "durrieu-upper",
        "monte-carlo:2000:1",
        "image-quadrature:32",
    ] {
        let v = json(&skyframe(&[
            "score",
            "--boxes",
            &data("two_people.json"),
            "--kl",
            method,
            "--json",
        ]));
        assert!(v["dc"].as_f64().expect("dc").is_finite(), "{method}: {v}");
    }
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--kl",
        "closed-form",
    ]);
    assert_fails_with(&out, "single Gaussians");
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--kl",
        "magic",
    ]);
    assert_fails_with(&out, "kl method `magic` is unknown");
}

#[test]
fn a_reference_file_is_accepted() {
    let toml = "name = \"left\"\n[[component]]\nmean = [0.3, 0.6]\nstd = [0.05, 0.12]\n";
    let path = input("left.toml", toml);
    let v = json(&skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        &path,
        "--json",
    ]));
    assert_eq!(v["reference_name"], "left");
    let v = json(&skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        "centered",
        "--json",
    ]));
    assert_eq!(v["reference_name"], "centred");
}

#[test]
fn malformed_or_invalid_reference_toml_fails_with_one_line() {
    let path = input(
        "broken.toml",
        "name = \"x\"\n[[component]\nmean = [0.5, 0.5]\n",
    );
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        &path,
    ]);
    assert_fails_with(&out, "reference TOML");
    let path = input(
        "unknown_key.toml",
        "name = \"x\"\n[[component]]\nmean = [0.5, 0.5]\nstd = [0.1, 0.1]\nsize = 2\n",
    );
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        &path,
    ]);
    assert_fails_with(&out, "unknown field `size`");
    let path = input(
        "nan.toml",
        "name = \"x\"\n[[component]]\nmean = [nan, 0.5]\nstd = [0.1, 0.1]\n",
    );
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        &path,
    ]);
    assert_fails_with(&out, "component[0].mean[0]");
}

#[test]
fn malformed_json_fails_with_one_line() {
    let path = input(
        "malformed.json",
        "{\"image\": [640, 480], \"boxes\": [[1, 2, 3, 4]",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "parsing boxes file",
    );
}

#[test]
fn nan_fails_with_one_line() {
    let path = input(
        "nan.json",
        "{\"image\": [640, 480], \"boxes\": [[NaN, 2, 30, 40]]}",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "parsing boxes file",
    );
    // Out-of-range numbers do not become infinities either.
    let path = input(
        "inf.json",
        "{\"image\": [640, 480], \"boxes\": [[1e999, 2, 30, 40]]}",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "parsing boxes file",
    );
}

#[test]
fn unknown_keys_fail_with_one_line() {
    let path = input(
        "unknown.json",
        "{\"image\": [640, 480], \"boxes\": [[1, 2, 30, 40]], \"colour\": 3}",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "unknown field `colour`",
    );
    let path = input(
        "unknown_component_key.json",
        "{\"image\": [640, 480], \"boxes\": [[1, 2, 30, 40]], \
         \"reference\": [{\"weight\": 1, \"mean\": [3, 4], \"cov\": [[1, 0], [0, 1]], \"std\": 2}]}",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "unknown field `std`",
    );
}

#[test]
fn bad_geometry_names_the_field() {
    let path = input(
        "negative.json",
        "{\"image\": [640, 480], \"boxes\": [[50, 2, 30, 40]]}",
    );
    assert_fails_with(&skyframe(&["score", "--boxes", &path]), "boxes[0].width");
    let path = input(
        "zero.json",
        "{\"image\": [640, 480], \"boxes\": [[5, 2, 30, 2]]}",
    );
    assert_fails_with(&skyframe(&["score", "--boxes", &path]), "boxes[0].height");
    let path = input(
        "image.json",
        "{\"image\": [0, 480], \"boxes\": [[5, 2, 30, 20]]}",
    );
    assert_fails_with(&skyframe(&["score", "--boxes", &path]), "image.width_px");
    let path = input(
        "singular_reference.json",
        "{\"image\": [640, 480], \"boxes\": [[5, 2, 30, 20]], \
         \"reference\": [{\"weight\": 1, \"mean\": [300, 200], \"cov\": [[4, 2], [2, 1]]}]}",
    );
    assert_fails_with(
        &skyframe(&["score", "--boxes", &path]),
        "reference[0].cov_px2",
    );
    let path = input("empty.json", "{\"image\": [640, 480], \"boxes\": []}");
    assert_fails_with(&skyframe(&["score", "--boxes", &path]), "boxes is empty");
}

#[test]
fn an_empty_frame_with_expected_subjects_scores_the_penalty() {
    let path = input(
        "expected.json",
        "{\"image\": [640, 480], \"boxes\": [], \"expected_subjects\": 2}",
    );
    let v = json(&skyframe(&["score", "--boxes", &path, "--json"]));
    assert_eq!(v["dc"], 8.0);
    assert_eq!(v["mixture"], serde_json::json!([]));
}

#[test]
fn unknown_reference_and_missing_file_fail_with_one_line() {
    let out = skyframe(&[
        "score",
        "--boxes",
        &data("two_people.json"),
        "--reference",
        "nope",
    ]);
    assert_fails_with(&out, "not a preset");
    let out = skyframe(&["score", "--boxes", "/nonexistent/boxes.json"]);
    assert_fails_with(&out, "reading boxes file");
}
