//! Frame sources and writers on real files: round trips through PNG, JPEG and
//! AVI, and every kind of bad input the issue names, each a typed error.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::path::PathBuf;

use proptest::prelude::*;
use skyframe_msgs::link::CameraFrame;
use skyframe_perception::{
    CascadeConfig, CascadeDetector, Detector, Frame, HogConfig, HogDetector, PerceptionError,
    VideoReader, VideoWriter,
};

fn temp_dir(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("skyframe-perception-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A deterministic test pattern: every byte depends on its position.
fn pattern(w: u32, h: u32) -> Vec<u8> {
    (0..w * h * 3)
        .map(|i| ((i * 7 + i / 3) % 251) as u8)
        .collect()
}

#[test]
fn from_bgr_keeps_the_bytes_and_checks_sizes() {
    let bytes = pattern(5, 3);
    let f = Frame::from_bgr(5, 3, &bytes).unwrap();
    assert_eq!((f.width_px(), f.height_px()), (5, 3));
    assert_eq!(f.bgr_bytes().unwrap(), bytes.as_slice());

    let camera = CameraFrame {
        t_ns: 7,
        width_px: 5,
        height_px: 3,
        bgr: bytes.clone(),
        damaged_mbs: Default::default(),
    };
    assert_eq!(
        Frame::from_camera_frame(&camera)
            .unwrap()
            .bgr_bytes()
            .unwrap(),
        bytes.as_slice()
    );

    assert!(matches!(
        Frame::from_bgr(5, 3, &bytes[1..]),
        Err(PerceptionError::FrameBytes {
            expected_bytes: 45,
            actual_bytes: 44,
            ..
        })
    ));
    assert!(matches!(
        Frame::from_bgr(0, 3, &[]),
        Err(PerceptionError::FrameSize { .. })
    ));
    assert!(matches!(
        Frame::from_bgr(1 << 16, 1, &[]),
        Err(PerceptionError::FrameSize { .. })
    ));
    // u32::MAX² · 3 would overflow a 32-bit product; the check is in u64.
    assert!(matches!(
        Frame::from_bgr(u32::MAX, u32::MAX, &[]),
        Err(PerceptionError::FrameSize { .. })
    ));
}

#[test]
fn resize_and_crop() {
    let bytes = pattern(8, 6);
    let f = Frame::from_bgr(8, 6, &bytes).unwrap();
    let c = f.cropped(2, 1, 3, 4).unwrap();
    assert_eq!((c.width_px(), c.height_px()), (3, 4));
    let b = c.bgr_bytes().unwrap();
    // Row 0 of the crop is row 1 of the frame from column 2 on.
    assert_eq!(&b[..9], &bytes[(8 + 2) * 3..(8 + 5) * 3]);
    assert!(matches!(
        f.cropped(6, 0, 3, 1),
        Err(PerceptionError::Config { field: "crop", .. })
    ));
    assert!(matches!(
        f.cropped(0, 0, 0, 1),
        Err(PerceptionError::FrameSize { .. })
    ));
    // Doubling a constant image keeps it constant.
    let grey = Frame::from_bgr(4, 4, &[77; 48])
        .unwrap()
        .resized(8, 8)
        .unwrap();
    assert_eq!((grey.width_px(), grey.height_px()), (8, 8));
    assert!(grey.bgr_bytes().unwrap().iter().all(|&v| v == 77));
}

#[test]
fn png_is_lossless_and_jpeg_close() {
    let dir = temp_dir("codecs");
    let bytes = pattern(40, 30);
    let f = Frame::from_bgr(40, 30, &bytes).unwrap();
    let png = dir.join("a.png");
    f.write_image(&png).unwrap();
    assert_eq!(
        Frame::read_image(&png).unwrap().bgr_bytes().unwrap(),
        bytes.as_slice()
    );

    // A smooth image survives JPEG within a few levels.
    let smooth: Vec<u8> = (0..40 * 30 * 3).map(|i| ((i / 3) % 40 * 4) as u8).collect();
    let jpg = dir.join("a.jpg");
    Frame::from_bgr(40, 30, &smooth)
        .unwrap()
        .write_image(&jpg)
        .unwrap();
    let back = Frame::read_image(&jpg).unwrap();
    let worst = back
        .bgr_bytes()
        .unwrap()
        .iter()
        .zip(&smooth)
        .map(|(a, b)| a.abs_diff(*b))
        .max()
        .unwrap();
    assert!(worst < 40, "JPEG error {worst}");
    assert!(matches!(
        f.write_image(&dir.join("a.unknown")),
        Err(PerceptionError::ImageEncode { .. })
    ));
    assert!(matches!(
        f.write_image(&dir.join("noext")),
        Err(PerceptionError::ImageEncode { .. })
    ));
}

#[test]
fn bad_images_are_typed_errors() {
    let dir = temp_dir("bad-images");
    assert!(matches!(
        Frame::read_image(&dir.join("missing.png")),
        Err(PerceptionError::Io { .. })
    ));
    let text = dir.join("text.jpg");
    std::fs::write(&text, "not an image").unwrap();
    assert!(matches!(
        Frame::read_image(&text),
        Err(PerceptionError::ImageDecode { .. })
    ));
    let empty = dir.join("empty.png");
    std::fs::write(&empty, []).unwrap();
    assert!(matches!(
        Frame::read_image(&empty),
        Err(PerceptionError::ImageDecode { .. })
    ));

    // A PNG cut in half: libpng may decode the top and pad, or fail; either way no panic.
    let png = dir.join("whole.png");
    Frame::from_bgr(64, 64, &pattern(64, 64))
        .unwrap()
        .write_image(&png)
        .unwrap();
    let whole = std::fs::read(&png).unwrap();
    for cut in [8, 33, whole.len() / 2] {
        match Frame::decode(&whole[..cut]) {
            Ok(f) => assert_eq!((f.width_px(), f.height_px()), (64, 64)),
            Err(e) => assert!(matches!(e, PerceptionError::ImageBytesDecode), "{e:?}"),
        }
    }
    // Random bytes behind a PNG signature.
    let mut junk = whole[..8].to_vec();
    junk.extend((0..500u32).map(|i| (i * 97 % 256) as u8));
    assert!(Frame::decode(&junk).is_err());
}

#[test]
fn video_round_trip_and_bad_videos() {
    let dir = temp_dir("video");
    let path = dir.join("clip.avi");
    let mut w = VideoWriter::create(&path, 10.0, 64, 48).unwrap();
    for i in 0..7u8 {
        let frame = Frame::from_bgr(64, 48, &vec![i * 30; 64 * 48 * 3]).unwrap();
        w.write(&frame).unwrap();
    }
    assert!(matches!(
        w.write(&Frame::from_bgr(32, 48, &vec![0; 32 * 48 * 3]).unwrap()),
        Err(PerceptionError::VideoFrameSize {
            width_px: 32,
            expected_width_px: 64,
            ..
        })
    ));
    w.finish().unwrap();

    let mut r = VideoReader::open(&path).unwrap();
    assert!((r.fps() - 10.0).abs() < 1e-6);
    let mut means = Vec::new();
    while let Some(f) = r.next_frame().unwrap() {
        assert_eq!((f.width_px(), f.height_px()), (64, 48));
        let b = f.bgr_bytes().unwrap();
        means.push(b.iter().map(|&v| f64::from(v)).sum::<f64>() / b.len() as f64);
    }
    assert_eq!(means.len(), 7);
    for (i, m) in means.iter().enumerate() {
        assert!((m - 30.0 * i as f64).abs() < 4.0, "frame {i}: mean {m}");
    }

    assert!(matches!(
        VideoReader::open(&dir.join("missing.avi")),
        Err(PerceptionError::Io { .. })
    ));
    let empty = dir.join("empty.avi");
    std::fs::write(&empty, []).unwrap();
    let text = dir.join("text.mp4");
    std::fs::write(&text, "definitely not a video").unwrap();
    for p in [&empty, &text] {
        match VideoReader::open(p) {
            Err(PerceptionError::VideoOpen { .. } | PerceptionError::EmptyVideo { .. }) => {}
            Err(other) => panic!("{p:?}: {other:?}"),
            Ok(_) => panic!("{p:?} opened"),
        }
    }
    // A valid container with no frames.
    let none = dir.join("none.avi");
    VideoWriter::create(&none, 10.0, 64, 48)
        .unwrap()
        .finish()
        .unwrap();
    match VideoReader::open(&none) {
        Err(PerceptionError::EmptyVideo { .. } | PerceptionError::VideoOpen { .. }) => {}
        Err(other) => panic!("{other:?}"),
        Ok(_) => panic!("an empty video opened"),
    }

    assert!(matches!(
        VideoWriter::create(&dir.join("x.gif"), 10.0, 64, 48),
        Err(PerceptionError::VideoCreate { .. })
    ));
    assert!(matches!(
        VideoWriter::create(&dir.join("x.avi"), f64::NAN, 64, 48),
        Err(PerceptionError::Config {
            field: "video.fps",
            ..
        })
    ));
}

#[test]
fn detectors_reject_bad_settings_and_files() {
    for config in [
        HogConfig {
            win_stride_px: 5,
            ..HogConfig::default()
        },
        HogConfig {
            scale_step: 1.0,
            ..HogConfig::default()
        },
        HogConfig {
            resize_factor: f64::INFINITY,
            ..HogConfig::default()
        },
        HogConfig {
            hit_threshold: f64::NAN,
            ..HogConfig::default()
        },
    ] {
        assert!(
            matches!(
                HogDetector::new(config),
                Err(PerceptionError::Config { .. })
            ),
            "{config:?}"
        );
    }
    let dir = temp_dir("cascade");
    assert!(matches!(
        CascadeDetector::new(CascadeConfig::with_path(dir.join("missing.xml"))),
        Err(PerceptionError::Io { .. })
    ));
    let junk = dir.join("junk.xml");
    std::fs::write(
        &junk,
        "<?xml version=\"1.0\"?><opencv_storage></opencv_storage>",
    )
    .unwrap();
    assert!(matches!(
        CascadeDetector::new(CascadeConfig::with_path(&junk)),
        Err(PerceptionError::Cascade { .. })
    ));
    let bad = CascadeConfig {
        scale_factor: 0.9,
        ..CascadeConfig::default()
    };
    assert!(matches!(
        CascadeDetector::new(bad),
        Err(PerceptionError::Config { .. })
    ));
}

#[test]
fn detectors_handle_tiny_and_blank_frames() {
    let mut detectors: Vec<Box<dyn Detector>> = vec![
        Box::new(HogDetector::new(HogConfig::default()).unwrap()),
        Box::new(CascadeDetector::new(CascadeConfig::default()).unwrap()),
    ];
    for d in &mut detectors {
        for (w, h) in [(1, 1), (10, 300), (300, 10), (200, 200)] {
            let f = Frame::from_bgr(w, h, &vec![128; (w * h * 3) as usize]).unwrap();
            assert!(d.detect(&f).unwrap().is_empty(), "{} on {w}×{h}", d.name());
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn decoding_arbitrary_bytes_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..2000), png_head in any::<bool>()) {
        let mut data = if png_head { b"\x89PNG\r\n\x1a\n".to_vec() } else { Vec::new() };
        data.extend(bytes);
        if let Ok(f) = Frame::decode(&data) {
            prop_assert!(f.width_px() >= 1 && f.height_px() >= 1);
        }
    }

    #[test]
    fn from_bgr_accepts_exactly_the_right_length(w in 0u32..40, h in 0u32..40, extra in -3i64..3) {
        let len = (i64::from(w) * i64::from(h) * 3 + extra).max(0) as usize;
        let result = Frame::from_bgr(w, h, &vec![9; len]);
        prop_assert_eq!(result.is_ok(), w > 0 && h > 0 && len as u64 == u64::from(w * h * 3));
    }
}
