//! Whole-binary tests of `skyframe score IMAGE|VIDEO`: photos and footage of
//! people from Debian's opencv-doc (installed by scripts/setup.sh), a tiny
//! hand-built YOLO network, the annotated outputs, and bad input exiting
//! non-zero with a reason. The media path is checked against the `--boxes`
//! path: the same boxes must give the same D^c.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use skyframe_perception::darknet::{self, ConvWeights, DarknetCfg};
use skyframe_perception::{Frame, VideoReader};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn skyframe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(args)
        .output()
        .expect("the skyframe binary runs")
}

fn temp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("perception_score_cli");
    std::fs::create_dir_all(&dir).expect("temporary directory");
    dir.join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 test paths")
}

fn ok_json(output: &Output) -> serde_json::Value {
    assert!(
        output.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("one JSON object")
}

/// The last stderr line is the CLI's reason and mentions `needle`.
fn assert_fails_with(output: &Output, needle: &str) {
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "should fail; stderr: {stderr}");
    let last = stderr.lines().last().unwrap_or_default();
    assert!(last.contains(needle), "`{needle}` not in: {stderr}");
}

#[test]
fn a_photo_scores_like_its_boxes() {
    let photo = format!("{DATA}/basketball1.png");
    let text = skyframe(&["score", &photo]);
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(
        text.status.success(),
        "{}",
        String::from_utf8_lossy(&text.stderr)
    );
    assert!(
        stdout.contains("person 1: box") && stdout.contains("D^c = "),
        "{stdout}"
    );

    let json = ok_json(&skyframe(&[
        "score",
        &photo,
        "--json",
        "--reference",
        "centered",
    ]));
    assert_eq!(json["detector"], "hog");
    assert_eq!(
        (json["width_px"].as_f64(), json["height_px"].as_f64()),
        (Some(640.0), Some(480.0))
    );
    let people = json["people"].as_array().expect("people");
    assert!(!people.is_empty());
    // The left player stands in x 35–160: HOG must find him.
    assert!(people.iter().any(|p| {
        let b = &p["box"];
        let cx = (b[0].as_f64().unwrap() + b[2].as_f64().unwrap()) / 2.0;
        (35.0..160.0).contains(&cx)
    }));

    // The same boxes through `--boxes` give the same D^c, bit for bit.
    let boxes: Vec<serde_json::Value> = people.iter().map(|p| p["box"].clone()).collect();
    let file = temp("basketball1_boxes.json");
    std::fs::write(
        &file,
        serde_json::json!({ "image": [640, 480], "boxes": boxes }).to_string(),
    )
    .unwrap();
    let by_boxes = ok_json(&skyframe(&[
        "score",
        "--boxes",
        s(&file),
        "--json",
        "--reference",
        "centered",
    ]));
    assert_eq!(by_boxes["dc"], json["dc"]);
    assert_eq!(by_boxes["mixture"], json["mixture"]);
}

#[test]
fn out_writes_an_annotated_copy() {
    let photo = format!("{DATA}/basketball1.png");
    let out = temp("basketball1_annotated.png");
    let _ = std::fs::remove_file(&out);
    let run = skyframe(&["score", &photo, "--out", s(&out)]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let original = Frame::read_image(Path::new(&photo)).unwrap();
    let annotated = Frame::read_image(&out).unwrap();
    assert_eq!(
        (annotated.width_px(), annotated.height_px()),
        (original.width_px(), original.height_px())
    );
    let changed = original
        .bgr_bytes()
        .unwrap()
        .iter()
        .zip(annotated.bgr_bytes().unwrap())
        .filter(|(a, b)| a != b)
        .count();
    // Boxes, ellipses and text touch thousands of pixels, not the whole image.
    assert!(
        changed > 2_000 && changed < 640 * 480 * 3 / 2,
        "{changed} bytes changed"
    );
}

#[test]
fn a_video_scores_every_nth_frame_and_names_the_best() {
    let video = format!("{DATA}/vtest.avi");
    let out = temp("vtest_annotated.avi");
    let json = ok_json(&skyframe(&[
        "score",
        &video,
        "--every",
        "200",
        "--json",
        "--out",
        s(&out),
    ]));
    let frames = json["frames"].as_array().expect("frames");
    let indices: Vec<u64> = frames
        .iter()
        .map(|f| f["index"].as_u64().unwrap())
        .collect();
    assert_eq!(indices, vec![0, 200, 400, 600]);
    // The best frame is the lowest D^c among frames with people.
    let best = frames
        .iter()
        .filter(|f| !f["people"].as_array().unwrap().is_empty())
        .min_by(|a, b| {
            a["dc"]
                .as_f64()
                .unwrap()
                .total_cmp(&b["dc"].as_f64().unwrap())
        })
        .expect("people in vtest.avi");
    assert_eq!(json["best_frame"], best["index"]);
    assert_eq!(json["best_dc"], best["dc"]);
    // Tracked people carry ids.
    assert!(frames[0]["people"][0]["id"].as_u64().is_some());

    let mut reader = VideoReader::open(&out).unwrap();
    let mut n = 0;
    while let Some(f) = reader.next_frame().unwrap() {
        assert_eq!((f.width_px(), f.height_px()), (768, 576));
        n += 1;
    }
    assert_eq!(n, 4);

    let text = skyframe(&["score", &video, "--every", "400"]);
    let stdout = String::from_utf8_lossy(&text.stdout);
    assert!(text.status.success());
    assert_eq!(
        stdout.lines().filter(|l| l.starts_with("frame ")).count(),
        2,
        "{stdout}"
    );
    assert!(
        stdout.lines().last().unwrap().starts_with("best frame: "),
        "{stdout}"
    );
}

/// The tiny network of crates/perception/tests/yolo_tiny.rs: a green 16×16
/// patch in a 128×128 image is a person with box (16, 32)–(64, 80).
fn tiny_yolo() -> (PathBuf, PathBuf) {
    let cfg_text = "[net]\nwidth=64\nheight=64\nchannels=3\n\n[maxpool]\nsize=8\nstride=8\npadding=0\n\n\
                    [convolutional]\nfilters=7\nsize=1\nstride=1\npad=0\nactivation=linear\n\n\
                    [yolo]\nmask=0\nanchors=24,24\nclasses=2\nnum=1\n";
    let cfg_path = temp("tiny.cfg");
    std::fs::write(&cfg_path, cfg_text).unwrap();
    let cfg = DarknetCfg::parse(cfg_text, &cfg_path).unwrap();
    let mut kernel = vec![0.0f32; 21];
    let mut biases = vec![0.0f32; 7];
    kernel[12..15].copy_from_slice(&[20.0; 3]);
    kernel[16] = 20.0;
    kernel[18] = 20.0;
    biases[4..7].copy_from_slice(&[-10.0; 3]);
    let bytes = darknet::encode_weights(
        &cfg,
        &[ConvWeights {
            biases,
            batch_norm: None,
            kernel,
        }],
    )
    .unwrap();
    let weights_path = temp("tiny.weights");
    std::fs::write(&weights_path, bytes).unwrap();
    (cfg_path, weights_path)
}

#[test]
fn yolo_detector_through_the_cli() {
    let (cfg, weights) = tiny_yolo();
    let mut bgr = vec![0u8; 128 * 128 * 3];
    for v in 48..64 {
        for u in 32..48 {
            bgr[(v * 128 + u) * 3 + 1] = 255;
        }
    }
    let image = temp("green.png");
    Frame::from_bgr(128, 128, &bgr)
        .unwrap()
        .write_image(&image)
        .unwrap();
    let json = ok_json(&skyframe(&[
        "score",
        s(&image),
        "--detector",
        "yolo",
        "--yolo-cfg",
        s(&cfg),
        "--yolo-weights",
        s(&weights),
        "--json",
    ]));
    assert_eq!(json["detector"], "yolo");
    assert_eq!(json["people"].as_array().unwrap().len(), 1);
    assert_eq!(
        json["people"][0]["box"],
        serde_json::json!([16.0, 32.0, 64.0, 80.0])
    );

    // Truncated weights are refused before OpenCV sees them.
    let cut = temp("tiny_cut.weights");
    let full = std::fs::read(&weights).unwrap();
    std::fs::write(&cut, &full[..full.len() - 8]).unwrap();
    let run = skyframe(&[
        "score",
        s(&image),
        "--detector",
        "yolo",
        "--yolo-cfg",
        s(&cfg),
        "--yolo-weights",
        s(&cut),
    ]);
    assert_fails_with(&run, "truncated");
}

#[test]
fn cascade_detector_through_the_cli() {
    let json = ok_json(&skyframe(&[
        "score",
        &format!("{DATA}/vtest.avi"),
        "--every",
        "400",
        "--detector",
        "cascade",
        "--json",
    ]));
    assert_eq!(json["detector"], "cascade");
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    // vtest.avi's pedestrians: the full-body cascade finds people in both
    // frames (measured 2 and 2), each box upright and inside the
    // 768x576 picture, and the frame scores.
    for frame in frames {
        let people = frame["people"].as_array().unwrap();
        assert!(!people.is_empty(), "{frame}");
        for person in people {
            let b: Vec<f64> = person["box"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            let (width, height) = (b[2] - b[0], b[3] - b[1]);
            assert!(width > 0.0 && height > width, "{person}");
            assert!(
                b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= 768.0 && b[3] <= 576.0,
                "{person}"
            );
        }
        assert!(frame["dc"].as_f64().unwrap().is_finite(), "{frame}");
    }
    let missing = temp("missing.xml");
    assert_fails_with(
        &skyframe(&[
            "score",
            &format!("{DATA}/basketball1.png"),
            "--detector",
            "cascade",
            "--cascade",
            s(&missing),
        ]),
        "cannot read",
    );
}

#[test]
fn bad_media_fail_with_a_reason() {
    let missing = temp("missing.png");
    assert_fails_with(&skyframe(&["score", s(&missing)]), "cannot read");

    let corrupt = temp("corrupt.jpg");
    std::fs::write(&corrupt, b"\xff\xd8\xff\xe0 this is not really a JPEG").unwrap();
    assert_fails_with(&skyframe(&["score", s(&corrupt)]), "not a decodable image");

    let empty = temp("empty.avi");
    std::fs::write(&empty, b"").unwrap();
    let run = skyframe(&["score", s(&empty)]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("skyframe: reading video"));

    let out_bad = temp("annotated.unknown");
    assert_fails_with(
        &skyframe(&[
            "score",
            &format!("{DATA}/basketball1.png"),
            "--out",
            s(&out_bad),
        ]),
        "writing annotated image",
    );

    // Argument errors are clap's (exit status 2).
    let both = skyframe(&["score", "--boxes", "x.json", "photo.png"]);
    assert_eq!(both.status.code(), Some(2));
    let no_model = skyframe(&["score", "photo.png", "--detector", "yolo"]);
    assert_eq!(no_model.status.code(), Some(2));
    let out_without_input = skyframe(&["score", "--boxes", "x.json", "--out", "y.png"]);
    assert_eq!(out_without_input.status.code(), Some(2));
}
