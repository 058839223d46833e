//! Detectors on real photographs and footage of people that ship in Debian's
//! `opencv-doc` package (installed by scripts/setup.sh), scored against the
//! hand-labelled boxes in tests/data/perception/people_ground_truth.json.
//! Run with `--nocapture` to see the figures docs/perception.md reports.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::{Path, PathBuf};

use skyframe_perception::eval::{self, MatchCounts};
use skyframe_perception::{
    CascadeConfig, CascadeDetector, Detection, Detector, Frame, HogConfig, HogDetector, IouTracker,
    TrackerConfig, VideoReader,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

struct Item {
    name: String,
    frame: Frame,
    people: Vec<Detection>,
}

fn video_frames(path: &Path, first: u64, count: usize) -> Vec<Frame> {
    let mut reader = VideoReader::open(path)
        .unwrap_or_else(|e| panic!("{e} (scripts/setup.sh installs opencv-doc, which ships it)"));
    let mut frames = Vec::new();
    let mut index = 0;
    while let Some(frame) = reader.next_frame().unwrap() {
        if index >= first {
            frames.push(frame);
            if frames.len() == count {
                break;
            }
        }
        index += 1;
    }
    assert_eq!(frames.len(), count, "{path:?} is shorter than expected");
    frames
}

fn labelled() -> Vec<Item> {
    let text =
        std::fs::read_to_string(repo().join("tests/data/perception/people_ground_truth.json"))
            .unwrap();
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    let root = PathBuf::from(json["root"].as_str().unwrap());
    json["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|item| {
            let file = item["file"].as_str().unwrap();
            let path = root.join(file);
            let (name, frame) = match item["frame"].as_u64() {
                Some(index) => (
                    format!("{file}#{index}"),
                    video_frames(&path, index, 1).remove(0),
                ),
                None => (
                    file.to_owned(),
                    Frame::read_image(&path).unwrap_or_else(|e| {
                        panic!("{e} (scripts/setup.sh installs opencv-doc, which ships it)")
                    }),
                ),
            };
            let people = item["people"]
                .as_array()
                .unwrap()
                .iter()
                .map(|b| {
                    let b: Vec<f64> = b
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap())
                        .collect();
                    Detection {
                        u0_px: b[0],
                        v0_px: b[1],
                        u1_px: b[2],
                        v1_px: b[3],
                        confidence: 0.0,
                    }
                })
                .collect();
            Item {
                name,
                frame,
                people,
            }
        })
        .collect()
}

fn score(detector: &mut dyn Detector, items: &[Item], label: &str) -> MatchCounts {
    let mut total = MatchCounts::default();
    for item in items {
        let found = detector.detect(&item.frame).unwrap();
        let m = eval::match_frame(&item.people, &found);
        eprintln!(
            "{label:>24} {:>16}: {}/{} found, {} false positives",
            item.name, m.found, m.people, m.false_positives
        );
        total.add(m);
    }
    eprintln!(
        "{label:>24} TOTAL: {}/{} found (recall {:.2}), {} false positives",
        total.found,
        total.people,
        total.recall(),
        total.false_positives
    );
    total
}

#[test]
fn hog_finds_most_labelled_people_with_few_false_positives() {
    let items = labelled();
    assert_eq!(items.iter().map(|i| i.people.len()).sum::<usize>(), 31);

    let tuned = score(
        &mut HogDetector::new(HogConfig::default()).unwrap(),
        &items,
        "hog default",
    );
    // Measured 25/31 with 2 false positives (see docs/perception.md).
    assert!(tuned.found >= 23, "{tuned:?}");
    assert!(tuned.false_positives <= 4, "{tuned:?}");

    // OpenCV's own defaults, for comparison: people under 128 px are missed.
    let library = HogConfig {
        padding_px: 0,
        scale_step: 1.05,
        resize_factor: 1.0,
        grayscale: false,
        ..HogConfig::default()
    };
    let plain = score(
        &mut HogDetector::new(library).unwrap(),
        &items,
        "hog opencv defaults",
    );
    assert!(plain.found < tuned.found, "{plain:?} vs {tuned:?}");
}

/// The full-body Haar cascade (the daemon's detector on the simulator's
/// and the emulator's frames) on the same labelled people: measured 15 of
/// 31 with no false positive (2026-12-24); the upper-body cascade, for
/// comparison, 3 with 13 false positives — it is not a person detector
/// for a drone's view of whole people.
#[test]
fn the_full_body_cascade_finds_half_the_labelled_people_without_false_positives() {
    let items = labelled();
    let haar = Path::new(skyframe_perception::cascade::HAAR_DIR);
    let run = |file: &str| {
        let mut d = CascadeDetector::new(CascadeConfig::with_path(haar.join(file))).unwrap();
        score(&mut d, &items, file)
    };
    let full = run("haarcascade_fullbody.xml");
    let upper = run("haarcascade_upperbody.xml");
    assert!(full.found >= 13, "{full:?}");
    assert!(full.false_positives <= 2, "{full:?}");
    assert!(upper.found < full.found, "{upper:?} vs {full:?}");
}

#[test]
fn tracker_keeps_ids_on_real_footage() {
    // vtest.avi frames 600–619: people walk a few pixels a frame.
    let frames = video_frames(
        Path::new("/usr/share/doc/opencv-doc/examples/data/vtest.avi"),
        600,
        20,
    );
    let mut hog = HogDetector::new(HogConfig::default()).unwrap();
    let mut tracker = IouTracker::new(TrackerConfig::default()).unwrap();
    let mut longest = 0;
    let mut detections = 0;
    let mut ids = std::collections::BTreeSet::new();
    for frame in &frames {
        let tracks = tracker.update(&hog.detect(frame).unwrap());
        detections += tracks.len();
        for t in &tracks {
            ids.insert(t.id);
            longest = longest.max(t.age_frames);
        }
    }
    eprintln!(
        "{detections} detections in 20 frames, {} distinct ids, longest run {longest} frames",
        ids.len()
    );
    // Without tracking every detection would be its own id.
    assert!(longest >= 15, "longest track {longest}");
    assert!(
        ids.len() * 3 <= detections,
        "{} ids for {detections} detections",
        ids.len()
    );
}
