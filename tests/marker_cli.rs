//! Whole-binary test of `skyframe marker`: the sheet it writes, laid on a
//! floor at its print scale and rendered from a known camera pose
//! (slam-lite's synthetic scene), is found by `skyframe locate` at that
//! pose; the PNG says its resolution; bad settings fail with a reason.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::process::Command;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use skyframe_slam_lite::nalgebra::Point3;
use skyframe_slam_lite::synthetic::{FloorScene, look_at, write_image};
use skyframe_slam_lite::{CameraModel, read_image};

fn skyframe(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .output()
        .unwrap()
}

/// The pHYs chunk of a PNG: (pixels per unit x, y, unit).
fn phys(png: &[u8]) -> Option<(u32, u32, u8)> {
    let at = png.windows(4).position(|w| w == b"pHYs")? + 4;
    let word = |i: usize| u32::from_be_bytes(png[at + i..at + i + 4].try_into().unwrap());
    Some((word(0), word(4), png[at + 8]))
}

#[test]
fn the_printed_marker_is_found_where_the_camera_sees_it() {
    let dir = tempfile::tempdir().unwrap();
    let sheet = dir.path().join("marker.png");
    let dpi = 150.0;
    let out = skyframe(&[
        "marker",
        "--dictionary",
        "DICT_4X4_50",
        "--id",
        "0",
        "--size-m",
        "0.20",
        "--dpi",
        "150",
        "--out",
        sheet.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("200.0 mm black square") && stdout.contains("fits A3 paper"),
        "{stdout}"
    );

    // The file says its print resolution: 150 DPI = 5906 pixels per metre.
    let bytes = std::fs::read(&sheet).unwrap();
    assert_eq!(phys(&bytes), Some((5906, 5906, 1)));

    // The sheet on the floor, its centre on the world origin, at print scale.
    // The marker sits in the sheet's centre: the IHDR's width and height, halved.
    let (width_px, height_px) = (
        u32::from_be_bytes(bytes[16..20].try_into().unwrap()),
        u32::from_be_bytes(bytes[20..24].try_into().unwrap()),
    );
    let origin = [f64::from(width_px) / 2.0, f64::from(height_px) / 2.0];
    let texture = read_image(&sheet).unwrap();
    let floor = FloorScene::from_texture(texture, 0.0254 / dpi, origin).unwrap();
    let camera = CameraModel::BEBOP2_STREAM;
    let truth = look_at(
        Point3::new(0.9, -1.1, 1.3),
        Point3::new(0.0, 0.0, 0.0),
        -3.0,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let view = floor.render(&camera, &truth, 0.6, 2.0, &mut rng).unwrap();
    let image = dir.path().join("view.png");
    write_image(&image, &view).unwrap();

    let located = skyframe(&[
        "locate",
        image.to_str().unwrap(),
        "--marker-size-m",
        "0.20",
        "--json",
    ]);
    assert!(
        located.status.success(),
        "{}",
        String::from_utf8_lossy(&located.stderr)
    );
    let line: serde_json::Value = serde_json::from_slice(&located.stdout).unwrap();
    assert_eq!(line["found"], true, "{line}");
    let t = &line["world_from_camera"]["translation_m"];
    let position: Vec<f64> = (0..3).map(|i| t[i].as_f64().unwrap()).collect();
    let error_m =
        ((position[0] - 0.9).powi(2) + (position[1] + 1.1).powi(2) + (position[2] - 1.3).powi(2))
            .sqrt();
    println!(
        "located at {position:?}, {:.1} mm from the truth",
        error_m * 1000.0
    );
    assert!(error_m < 0.03, "{position:?}");
}

#[test]
fn bad_marker_settings_fail_with_a_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.png");
    let out = out.to_str().unwrap();
    for (args, needle) in [
        (vec!["--id", "50"], "id"),
        (vec!["--size-m", "0"], "size_m"),
        (vec!["--dpi", "1e9"], "dpi"),
        (vec!["--dictionary", "DICT_9X9_1"], "DICT_9X9_1"),
    ] {
        let mut all = vec!["marker", "--out", out];
        all.extend(args);
        let result = skyframe(&all);
        let stderr = String::from_utf8_lossy(&result.stderr);
        assert!(!result.status.success(), "{all:?} should fail");
        assert!(stderr.contains(needle), "`{needle}` not in {stderr}");
    }
    assert!(!std::path::Path::new(out).exists());
}
