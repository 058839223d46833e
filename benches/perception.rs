//! Perception benches on 856×480 frames (the Bebop 2's stream size): the
//! default HOG people detector and OpenCV's library defaults (target ≥ 8 fps
//! on 2 cores), a YOLOv3-tiny-layout Darknet network with generated weights
//! at 416 and 320 px input (target ≥ 10 fps), and the full-body Haar cascade.
//! The frame is vtest.avi frame 600 from Debian's opencv-doc (pedestrians),
//! enlarged to 856 px wide and cropped to 480 rows.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;
use std::path::{Path, PathBuf};

use criterion::{Criterion, criterion_group, criterion_main};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_perception::darknet::{self, ConvWeights, DarknetCfg};
use skyframe_perception::{
    CascadeConfig, CascadeDetector, Detector, Frame, HogConfig, HogDetector, VideoReader,
    YoloConfig, YoloDetector,
};

fn bench_frame() -> Frame {
    let path = Path::new("/usr/share/doc/opencv-doc/examples/data/vtest.avi");
    let mut reader =
        VideoReader::open(path).expect("vtest.avi from opencv-doc (scripts/setup.sh installs it)");
    let mut frame = None;
    for _ in 0..=600 {
        frame = reader.next_frame().expect("decodable video");
    }
    let frame = frame.expect("vtest.avi has 795 frames");
    // 768×576 → 856×642, then the middle 480 rows.
    frame
        .resized(856, 642)
        .and_then(|f| f.cropped(0, 81, 856, 480))
        .expect("valid sizes")
}

/// yolov3-tiny.cfg with seeded random weights, written to a temp dir.
fn yolov3_tiny_files() -> (PathBuf, PathBuf) {
    let cfg_path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/perception/yolov3-tiny.cfg");
    let cfg = DarknetCfg::read(&cfg_path).expect("the committed cfg parses");
    let mut rng = ChaCha8Rng::seed_from_u64(416);
    let layers: Vec<ConvWeights> = cfg
        .convolutions
        .iter()
        .map(|c| {
            // He-like scale keeps activations from exploding through 13 layers.
            let fan_in = (c.in_channels / c.groups * c.size * c.size) as f32;
            let scale = (2.0 / fan_in).sqrt();
            ConvWeights {
                biases: (0..c.filters)
                    .map(|_| rng.random_range(-0.1f32..0.1))
                    .collect(),
                batch_norm: c.batch_normalize.then(|| {
                    (
                        vec![1.0; c.filters],
                        vec![0.0; c.filters],
                        vec![1.0; c.filters],
                    )
                }),
                kernel: (0..c.kernel_len())
                    .map(|_| rng.random_range(-scale..scale))
                    .collect(),
            }
        })
        .collect();
    let bytes = darknet::encode_weights(&cfg, &layers).expect("shapes from the cfg");
    let dir =
        std::env::temp_dir().join(format!("skyframe-bench-perception-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let weights_path = dir.join("yolov3-tiny-random.weights");
    std::fs::write(&weights_path, bytes).expect("write weights");
    (cfg_path, weights_path)
}

fn bench_detectors(c: &mut Criterion) {
    let frame = bench_frame();
    let mut group = c.benchmark_group("perception_856x480");
    group.sample_size(10);

    let mut hog = HogDetector::new(HogConfig::default()).expect("default HOG");
    group.bench_function("hog_default", |b| {
        b.iter(|| black_box(hog.detect(&frame).expect("hog")))
    });
    let library = HogConfig {
        padding_px: 0,
        scale_step: 1.05,
        resize_factor: 1.0,
        grayscale: false,
        ..HogConfig::default()
    };
    let mut hog_lib = HogDetector::new(library).expect("library HOG");
    group.bench_function("hog_opencv_defaults", |b| {
        b.iter(|| black_box(hog_lib.detect(&frame).expect("hog")))
    });
    let fast = HogConfig {
        resize_factor: 1.0,
        ..HogConfig::default()
    };
    let mut hog_fast = HogDetector::new(fast).expect("fast HOG");
    group.bench_function("hog_gray_s1.1_x1.0", |b| {
        b.iter(|| black_box(hog_fast.detect(&frame).expect("hog")))
    });

    let (cfg, weights) = yolov3_tiny_files();
    // The default follows the frame's aspect (416×224 for 856×480); the
    // square inputs are darknet's own squashing, for comparison.
    for (name, side) in [
        ("yolov3_tiny_default_416x224", None),
        ("yolov3_tiny_416x416", Some(416u32)),
        ("yolov3_tiny_320x320", Some(320)),
    ] {
        let mut config = YoloConfig::new(&cfg, &weights);
        config.input_width_px = side;
        config.input_height_px = side;
        let mut yolo = YoloDetector::new(&config).expect("generated yolov3-tiny loads");
        group.bench_function(name, |b| {
            b.iter(|| black_box(yolo.detect(&frame).expect("yolo")))
        });
    }

    let mut cascade =
        CascadeDetector::new(CascadeConfig::default()).expect("opencv-data full-body cascade");
    group.bench_function("haar_fullbody", |b| {
        b.iter(|| black_box(cascade.detect(&frame).expect("cascade")))
    });
    let upper = CascadeConfig::with_path(
        Path::new(skyframe_perception::cascade::HAAR_DIR).join("haarcascade_upperbody.xml"),
    );
    let mut cascade_upper = CascadeDetector::new(upper).expect("opencv-data upper-body cascade");
    group.bench_function("haar_upperbody", |b| {
        b.iter(|| black_box(cascade_upper.detect(&frame).expect("cascade")))
    });
    group.finish();
}

criterion_group!(benches, bench_detectors);
criterion_main!(benches);
