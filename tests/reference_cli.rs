//! Whole-binary tests of `skyframe reference --from-photo`: on Debian's
//! opencv-doc photos of people (installed by scripts/setup.sh) the written
//! reference reads back, the photo scores D^c ≤ 0.01 against it through
//! `skyframe score`, the preview is drawn; a photo without a person and a
//! missing photo fail with a reason and write nothing.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::Path;
use std::process::{Command, Output};

use skyframe_composition::Reference;
use skyframe_perception::Frame;

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn skyframe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .output()
        .expect("the skyframe binary runs")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn a_photo_scores_zero_against_its_own_reference() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["basketball1", "basketball2"] {
        let photo = format!("{DATA}/{name}.png");
        let out = dir.path().join(format!("{name}.toml"));
        let preview = dir.path().join(format!("{name}-preview.png"));
        let made = skyframe(&[
            "reference",
            "--from-photo",
            &photo,
            "--out",
            s(&out),
            "--preview",
            s(&preview),
        ]);
        let stdout = String::from_utf8_lossy(&made.stdout);
        assert!(
            made.status.success(),
            "{}",
            String::from_utf8_lossy(&made.stderr)
        );
        assert!(stdout.contains(&format!("reference `{name}`")), "{stdout}");

        let reference = Reference::from_toml_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(reference.name(), name);
        assert!(
            reference
                .description()
                .contains("found by the hog detector"),
            "{}",
            reference.description()
        );
        // The one player HOG finds stands left of centre (x 20–176 of 640).
        let first = reference.components()[0];
        assert!((0.1..0.2).contains(&first.mean_frac[0]), "{first:?}");

        let scored = skyframe(&["score", &photo, "--reference", s(&out), "--json"]);
        assert!(
            scored.status.success(),
            "{}",
            String::from_utf8_lossy(&scored.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&scored.stdout).unwrap();
        let dc = json["dc"].as_f64().unwrap();
        println!("{name}: D^c against its own reference {dc:.6}");
        assert!(dc <= 0.01, "{name}: D^c {dc}");

        let drawn = Frame::read_image(&preview).unwrap();
        assert_eq!((drawn.width_px(), drawn.height_px()), (640, 480));
    }
}

#[test]
fn no_person_and_no_photo_fail_and_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r.toml");
    // HOG finds no standing person in the close-up of a footballer.
    let none = skyframe(&[
        "reference",
        "--from-photo",
        &format!("{DATA}/messi5.jpg"),
        "--out",
        s(&out),
    ]);
    let stderr = String::from_utf8_lossy(&none.stderr);
    assert!(!none.status.success());
    assert!(stderr.contains("no person detected"), "{stderr}");
    assert!(!out.exists());

    let missing = skyframe(&[
        "reference",
        "--from-photo",
        "/nonexistent/photo.png",
        "--out",
        s(&out),
    ]);
    let stderr = String::from_utf8_lossy(&missing.stderr);
    assert!(!missing.status.success());
    assert!(stderr.contains("/nonexistent/photo.png"), "{stderr}");
    assert!(!out.exists());
}
