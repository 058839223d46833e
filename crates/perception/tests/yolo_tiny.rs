//! End to end through OpenCV's darknet loader and this crate's decoder, on a
//! tiny network whose weights are built by hand so that known pixels give
//! known detections.
//!
//! The network: 64×64 input → 8×8 max-pool (an 8×8 grid of cells, each the
//! brightest pixel of its block) → a 1×1 convolution to 7 channels → a
//! `[yolo]` layer with one 24×24 anchor and 2 classes. The convolution makes
//! the box offsets 0 (so each box is centred on its cell and anchor-sized),
//! objectness = σ(20·(R+G+B) − 10), class 0 ("person") = σ(20·G − 10) and
//! class 1 = σ(20·R − 10): a green patch is a person, a red one is not.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::{Path, PathBuf};

use skyframe_perception::darknet::{self, ConvWeights, DarknetCfg};
use skyframe_perception::{Detector, Frame, PerceptionError, YoloConfig, YoloDetector};

const CFG: &str = "[net]
width=64
height=64
channels=3

[maxpool]
size=8
stride=8
padding=0

[convolutional]
filters=7
size=1
stride=1
pad=0
activation=linear

[yolo]
mask=0
anchors=24,24
classes=2
num=1
";

/// A fresh directory for one test's files.
fn temp_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("skyframe-perception-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn weights(cfg: &DarknetCfg) -> Vec<u8> {
    // Input channels after blobFromImage(swapRB): 0 = R, 1 = G, 2 = B.
    let mut kernel = vec![0.0f32; 7 * 3];
    let mut biases = vec![0.0f32; 7];
    kernel[4 * 3..4 * 3 + 3].copy_from_slice(&[20.0, 20.0, 20.0]);
    biases[4] = -10.0;
    kernel[5 * 3 + 1] = 20.0;
    biases[5] = -10.0;
    kernel[6 * 3] = 20.0;
    biases[6] = -10.0;
    darknet::encode_weights(
        cfg,
        &[ConvWeights {
            biases,
            batch_norm: None,
            kernel,
        }],
    )
    .unwrap()
}

fn write_model(name: &str) -> (PathBuf, PathBuf) {
    let dir = temp_dir(name);
    let cfg_path = dir.join("tiny.cfg");
    let weights_path = dir.join("tiny.weights");
    std::fs::write(&cfg_path, CFG).unwrap();
    let cfg = DarknetCfg::parse(CFG, &cfg_path).unwrap();
    std::fs::write(&weights_path, weights(&cfg)).unwrap();
    (cfg_path, weights_path)
}

/// A black `w×h` frame with BGR patches `(u0, v0, u1, v1, [b, g, r])`.
fn frame_with(w: u32, h: u32, patches: &[(u32, u32, u32, u32, [u8; 3])]) -> Frame {
    let mut bytes = vec![0u8; (w * h * 3) as usize];
    for &(u0, v0, u1, v1, bgr) in patches {
        for v in v0..v1 {
            for u in u0..u1 {
                let i = ((v * w + u) * 3) as usize;
                bytes[i..i + 3].copy_from_slice(&bgr);
            }
        }
    }
    Frame::from_bgr(w, h, &bytes).unwrap()
}

fn detector(name: &str) -> YoloDetector {
    let (cfg, weights) = write_model(name);
    YoloDetector::new(&YoloConfig::new(cfg, weights)).unwrap()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

fn corners(d: &skyframe_perception::Detection) -> [f64; 4] {
    [d.u0_px, d.v0_px, d.u1_px, d.v1_px]
}

fn assert_close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-5, "{a} != {b}");
}

#[test]
fn a_green_patch_is_one_person_at_its_cell() {
    let mut d = detector("green");
    // 128×128 frame: cells are 16 px; the patch fills cell (2, 3). Its box is
    // centred on the cell, (40, 56), and anchor-sized, 24/64 · 128 = 48 px.
    let found = d
        .detect(&frame_with(128, 128, &[(32, 48, 48, 64, [0, 255, 0])]))
        .unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(corners(&found[0]), [16.0, 32.0, 64.0, 80.0]);
    // objectness σ(20·1 − 10) times class probability σ(20·1 − 10).
    assert_close(found[0].confidence, sigmoid(10.0) * sigmoid(10.0));
}

#[test]
fn other_classes_and_dark_frames_give_nothing() {
    let mut d = detector("classes");
    assert!(d.detect(&frame_with(128, 128, &[])).unwrap().is_empty());
    // Red is class 1, not a person: only the green patch is reported.
    let found = d
        .detect(&frame_with(
            128,
            128,
            &[(0, 0, 16, 16, [0, 0, 255]), (96, 96, 112, 112, [0, 255, 0])],
        ))
        .unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(corners(&found[0]), [80.0, 80.0, 128.0, 128.0]);
}

#[test]
fn nms_keeps_the_surer_of_two_overlapping_boxes() {
    // Neighbouring cells: boxes 24 wide, 8 apart in network pixels, IoU 0.5.
    // The dimmer patch (G = 0.6) scores σ(2)² ≈ 0.776.
    let frame = frame_with(
        128,
        128,
        &[(32, 48, 48, 64, [0, 255, 0]), (48, 48, 64, 64, [0, 153, 0])],
    );
    let (cfg, weights) = write_model("nms");
    let mut config = YoloConfig::new(cfg, weights);
    let mut d = YoloDetector::new(&config).unwrap();
    let found = d.detect(&frame).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(corners(&found[0]), [16.0, 32.0, 64.0, 80.0]);

    config.nms_iou_threshold = 0.6;
    let found = YoloDetector::new(&config).unwrap().detect(&frame).unwrap();
    assert_eq!(found.len(), 2, "{found:?}");
    assert_eq!(corners(&found[1]), [32.0, 32.0, 80.0, 80.0]);
    assert_close(found[1].confidence, sigmoid(2.0) * sigmoid(2.0));

    // Above the dim box's confidence, only the bright one is left.
    config.confidence_threshold = 0.8;
    let found = YoloDetector::new(&config).unwrap().detect(&frame).unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
}

#[test]
fn boxes_scale_to_non_square_frames_and_are_clipped() {
    // Both sides set: the frame is squashed into 64×64, as darknet does.
    let (cfg, weights) = write_model("aspect");
    let mut config = YoloConfig::new(cfg, weights);
    config.input_width_px = Some(64);
    config.input_height_px = Some(64);
    let mut d = YoloDetector::new(&config).unwrap();
    assert_eq!(d.input_size_px(256, 128), (64, 64));
    // 256×128: cells 32×16 px; cell (5, 1) → centre (176, 24), box 96×48.
    let found = d
        .detect(&frame_with(256, 128, &[(160, 16, 192, 32, [0, 255, 0])]))
        .unwrap();
    assert_eq!(corners(&found[0]), [128.0, 0.0, 224.0, 48.0]);
    // Corner cell (7, 7): centre (240, 120), the box pokes out and is clipped.
    let found = d
        .detect(&frame_with(256, 128, &[(224, 112, 256, 128, [0, 255, 0])]))
        .unwrap();
    assert_eq!(corners(&found[0]), [192.0, 96.0, 256.0, 128.0]);
}

#[test]
fn default_input_follows_the_frame_aspect() {
    let mut d = detector("follow");
    // The cfg's 64 is the long side; the short side is the nearest multiple of 32.
    assert_eq!(d.input_size_px(256, 128), (64, 32));
    assert_eq!(d.input_size_px(128, 256), (32, 64));
    assert_eq!(d.input_size_px(856, 480), (64, 32));
    assert_eq!(d.input_size_px(1000, 2), (64, 32));
    // 256×128 into 64×32: an 8×4 grid of 32×32-px cells; the 24-px anchor is
    // 96×96 frame px. Cell (5, 0) → centre (176, 16), clipped at the top.
    let found = d
        .detect(&frame_with(256, 128, &[(160, 8, 192, 24, [0, 255, 0])]))
        .unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(corners(&found[0]), [128.0, 0.0, 224.0, 64.0]);
    // Corner cell (7, 3): centre (240, 112), clipped right and bottom.
    let found = d
        .detect(&frame_with(256, 128, &[(224, 100, 256, 124, [0, 255, 0])]))
        .unwrap();
    assert_eq!(corners(&found[0]), [192.0, 64.0, 256.0, 128.0]);

    // One side set: the other follows the frame.
    let (cfg, weights) = write_model("follow-one");
    let mut config = YoloConfig::new(cfg, weights);
    config.input_width_px = Some(128);
    let d = YoloDetector::new(&config).unwrap();
    assert_eq!(d.input_size_px(856, 480), (128, 64));
    assert_eq!(d.input_size_px(480, 856), (128, 224));
}

#[test]
fn input_size_is_configurable() {
    let (cfg, weights) = write_model("input");
    let mut config = YoloConfig::new(cfg, weights);
    config.input_width_px = Some(128);
    config.input_height_px = Some(128);
    let mut d = YoloDetector::new(&config).unwrap();
    // Network at 128×128: a 16×16 grid of 8-px cells over a 128×128 frame, and
    // the 24-px anchor is now 24 frame pixels. Cell (4, 6) → centre (36, 52).
    let found = d
        .detect(&frame_with(128, 128, &[(32, 48, 40, 56, [0, 255, 0])]))
        .unwrap();
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(corners(&found[0]), [24.0, 40.0, 48.0, 64.0]);
}

#[test]
fn tiny_and_odd_frames_do_not_panic() {
    let mut d = detector("odd");
    for (w, h) in [(1, 1), (3, 1000), (1000, 2)] {
        let frame = frame_with(w, h, &[]);
        assert!(d.detect(&frame).unwrap().is_empty());
    }
}

fn err(config: &YoloConfig) -> PerceptionError {
    match YoloDetector::new(config) {
        Ok(_) => panic!("{config:?} loaded"),
        Err(e) => e,
    }
}

#[test]
fn bad_model_files_are_typed_errors() {
    let (cfg, weights) = write_model("bad");
    let dir = cfg.parent().unwrap().to_owned();
    let good = std::fs::read(&weights).unwrap();
    let expected = good.len() as u64;
    assert_eq!(expected, 20 + 4 * (7 + 7 * 3));

    // Truncated (OpenCV alone would load it) and overlong weights.
    for len in [good.len() / 2, good.len() - 4, 10, 0] {
        let path = dir.join(format!("cut{len}.weights"));
        std::fs::write(&path, &good[..len]).unwrap();
        match err(&YoloConfig::new(&cfg, &path)) {
            PerceptionError::WeightsSize {
                expected_bytes,
                actual_bytes,
                ..
            } => assert_eq!((expected_bytes, actual_bytes), (expected, len as u64)),
            other => panic!("{other:?}"),
        }
    }
    let long = dir.join("long.weights");
    std::fs::write(&long, [good.as_slice(), &[0u8; 4]].concat()).unwrap();
    assert!(matches!(
        err(&YoloConfig::new(&cfg, &long)),
        PerceptionError::WeightsSize { .. }
    ));

    // Weights of another network: 8 filters instead of 7.
    let other_cfg = CFG
        .replace("filters=7", "filters=8")
        .replace("classes=2", "classes=3");
    let other_cfg_path = dir.join("other.cfg");
    std::fs::write(&other_cfg_path, &other_cfg).unwrap();
    assert!(matches!(
        err(&YoloConfig::new(&other_cfg_path, &weights)),
        PerceptionError::WeightsSize { .. }
    ));

    assert!(matches!(
        err(&YoloConfig::new(dir.join("missing.cfg"), &weights)),
        PerceptionError::Io { .. }
    ));
    assert!(matches!(
        err(&YoloConfig::new(&cfg, dir.join("missing.weights"))),
        PerceptionError::Io { .. }
    ));

    let garbage = dir.join("garbage.cfg");
    std::fs::write(&garbage, "this is not a cfg\n").unwrap();
    assert!(matches!(
        err(&YoloConfig::new(&garbage, &weights)),
        PerceptionError::DarknetCfg { line: 1, .. }
    ));
    let no_yolo = dir.join("no_yolo.cfg");
    std::fs::write(&no_yolo, CFG.split("[yolo]").next().unwrap()).unwrap();
    assert!(matches!(
        err(&YoloConfig::new(&no_yolo, &weights)),
        PerceptionError::DarknetCfg { .. }
    ));

    let mut config = YoloConfig::new(&cfg, &weights);
    config.person_class = 2;
    assert!(matches!(
        err(&config),
        PerceptionError::PersonClass {
            person_class: 2,
            classes: 2
        }
    ));
    for (w, c, n) in [
        (Some(100), 0.5, 0.4),
        (Some(0), 0.5, 0.4),
        (None, f32::NAN, 0.4),
        (None, 0.5, 1.5),
    ] {
        let mut config = YoloConfig::new(&cfg, &weights);
        config.input_width_px = w;
        config.confidence_threshold = c;
        config.nms_iou_threshold = n;
        assert!(
            matches!(err(&config), PerceptionError::Config { .. }),
            "{config:?}"
        );
    }
}

#[test]
fn yolov3_tiny_layout_parses_to_the_published_size() {
    // The published yolov3-tiny.weights is 35,434,956 bytes: a 20-byte header
    // and 8,858,734 float32 parameters.
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/perception/yolov3-tiny.cfg");
    let cfg = DarknetCfg::read(&path).unwrap();
    assert_eq!(cfg.parameter_count(), 8_858_734);
    assert_eq!(cfg.classes, Some(80));
    assert_eq!(cfg.convolutions.len(), 13);
}
