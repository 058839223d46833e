//! Round trips through real files: exact loop channels, metadata, Foxglove
//! channels, a writer killed before `finish`, and cut or damaged bytes.

#![allow(clippy::disallowed_methods)] // tests, benches and examples own their files, sockets and clocks

use std::path::Path;

use proptest::prelude::*;
use serde::{Deserialize, Serialize};

use crate::view::{Frames, Gaussian2, LogLevel, MapCell, Observation, Overlay, Rigid, SearchScene};
use crate::{
    Compression, ReadError, Recorder, RecorderOptions, RecordingReader, channels, metadata,
};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Inputs {
    tick: u64,
    values: Vec<f64>,
    flag: Option<u8>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Outputs {
    command: [i8; 4],
    score: f64,
}

/// Values whose bits a decimal round trip could lose or that JSON cannot hold.
fn awkward_floats(k: u64) -> Vec<f64> {
    vec![
        0.1 + k as f64 * 1e-17,
        -0.0,
        f64::MIN_POSITIVE / 3.0,
        f64::from_bits(0x7FF8_0000_0000_0042),
        f64::INFINITY,
        (k as f64).sqrt() * std::f64::consts::PI,
    ]
}

fn sample(k: u64) -> (Inputs, Outputs) {
    (
        Inputs {
            tick: k,
            values: awkward_floats(k),
            flag: k.is_multiple_of(3).then_some(k as u8),
        },
        Outputs {
            command: [k as i8, (k as i8).wrapping_neg(), 3, 4],
            score: 1.0 / (k as f64 + 0.7),
        },
    )
}

fn options(compression: Compression) -> RecorderOptions {
    RecorderOptions {
        compression,
        chunk_size_bytes: 4096,
        jpeg_quality: 75,
    }
}

fn write_ticks(path: &Path, ticks: u64, compression: Compression) -> Recorder {
    let mut recorder =
        Recorder::create(path, &options(compression), "[runtime]\ninstance = \"t\"\n")
            .expect("create");
    for k in 0..ticks {
        let (inputs, outputs) = sample(k);
        recorder
            .write_loop_tick(k * 33_333_333, &inputs, &outputs)
            .expect("tick");
    }
    recorder
}

/// The loop ticks of a reader, until its first error.
fn read_ticks<R: std::io::Read>(
    reader: &mut RecordingReader<R>,
) -> (Vec<(Inputs, Outputs)>, Option<ReadError>) {
    let mut inputs = Vec::new();
    let mut outputs = Vec::new();
    for message in reader.by_ref() {
        let message = match message {
            Ok(message) => message,
            Err(error) => return (pair(inputs, outputs), Some(error)),
        };
        match &*message.channel.topic {
            channels::LOOP_INPUTS => inputs.push(message.decode_exact::<Inputs>().expect("inputs")),
            channels::LOOP_OUTPUTS => {
                outputs.push(message.decode_exact::<Outputs>().expect("outputs"))
            }
            _ => {}
        }
    }
    (pair(inputs, outputs), None)
}

fn pair(inputs: Vec<Inputs>, outputs: Vec<Outputs>) -> Vec<(Inputs, Outputs)> {
    inputs.into_iter().zip(outputs).collect()
}

fn bits(values: &[f64]) -> Vec<u64> {
    values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn loop_channels_round_trip_bit_for_bit() {
    for compression in [Compression::Zstd, Compression::Lz4, Compression::None] {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("flight.mcap");
        write_ticks(&path, 200, compression)
            .finish()
            .expect("finish");
        let mut reader = RecordingReader::open(&path).expect("open");
        let (ticks, error) = read_ticks(&mut reader);
        assert!(error.is_none(), "{error:?}");
        assert_eq!(ticks.len(), 200);
        for (k, (inputs, outputs)) in ticks.iter().enumerate() {
            let (expected_inputs, expected_outputs) = sample(k as u64);
            // NaN != NaN, so compare the floats' bits.
            assert_eq!(bits(&inputs.values), bits(&expected_inputs.values));
            assert_eq!(
                (inputs.tick, inputs.flag),
                (expected_inputs.tick, expected_inputs.flag)
            );
            assert_eq!(outputs, &expected_outputs);
        }
        let config = &reader.metadata()[metadata::CONFIG];
        assert_eq!(config["toml"], "[runtime]\ninstance = \"t\"\n");
        assert_eq!(
            reader.metadata()[metadata::RECORDING]["loop_format_version"],
            crate::LOOP_FORMAT_VERSION
        );
    }
}

#[test]
fn foxglove_channels_carry_their_schema_names() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("flight.mcap");
    let mut recorder = write_ticks(&path, 3, Compression::Zstd);
    let (w, h) = (32_u32, 24_u32);
    let bgr: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
    recorder.write_camera_frame(5, w, h, &bgr).expect("frame");
    let boxes = [skyframe_msgs::DetectionBox {
        u0_px: 1.0,
        v0_px: 2.0,
        u1_px: 10.0,
        v1_px: 20.0,
        confidence: 0.9,
        track_id: 1,
    }];
    let subject = Gaussian2 {
        mean_px: [5.0, 5.0],
        cov_px2: [4.0, 1.0, 2.0],
        weight: 1.0,
    };
    recorder
        .write_annotations(&Overlay {
            t_ns: 5,
            boxes: &boxes,
            subjects: &[subject],
            reference: &[subject],
            score_dc: Some(0.25),
            label: "searching",
        })
        .expect("annotations");
    let identity = Rigid {
        translation_m: [0.0; 3],
        rotation_xyzw: [0.0, 0.0, 0.0, 1.0],
    };
    recorder
        .write_transforms(&Frames {
            t_ns: 5,
            world_from_body: identity,
            body_from_camera: identity,
        })
        .expect("tf");
    recorder
        .write_scene(&SearchScene {
            t_ns: 5,
            box_min_m: [-1.5, -0.75, 0.8],
            box_max_m: [1.5, 0.75, 1.8],
            map: &[MapCell {
                center_m: [0.0, 0.0, 1.0],
                size_m: [0.3, 0.15, 0.1],
                value: 0.7,
            }],
            observations: &[Observation {
                position_m: [0.1, 0.2, 1.1],
                dc: 0.4,
            }],
            target_m: Some([0.0, 0.0, 1.2]),
        })
        .expect("scene");
    recorder
        .write_log(6, LogLevel::Warning, "loop", "deadline missed")
        .expect("log");
    assert!(matches!(
        recorder.write_camera_frame(7, w, h, &bgr[1..]),
        Err(crate::WriteError::View(
            crate::EncodeError::FrameSize { .. }
        ))
    ));
    recorder.finish().expect("finish");

    let mut seen = std::collections::BTreeMap::new();
    for message in RecordingReader::open(&path).expect("open") {
        let message = message.expect("message");
        seen.insert(
            message.channel.topic.to_string(),
            message.channel.schema_name.clone(),
        );
        if &*message.channel.topic == channels::CAMERA_IMAGE {
            use prost::Message;
            let image =
                foxglove::messages::CompressedImage::decode(&message.data[..]).expect("decode");
            assert_eq!(image.format, "jpeg");
            let decoded = image::load_from_memory(&image.data).expect("jpeg");
            assert_eq!((decoded.width(), decoded.height()), (w, h));
        }
    }
    let schema = |topic: &str| seen.get(topic).cloned().flatten();
    assert_eq!(
        schema(channels::CAMERA_IMAGE).as_deref(),
        Some("foxglove.CompressedImage")
    );
    assert_eq!(
        schema(channels::CAMERA_ANNOTATIONS).as_deref(),
        Some("foxglove.ImageAnnotations")
    );
    assert_eq!(
        schema(channels::TRANSFORMS).as_deref(),
        Some("foxglove.FrameTransforms")
    );
    assert_eq!(
        schema(channels::SCENE).as_deref(),
        Some("foxglove.SceneUpdate")
    );
    assert_eq!(schema(channels::LOG).as_deref(), Some("foxglove.Log"));
    assert_eq!(schema(channels::LOOP_INPUTS), None);
}

#[test]
fn a_writer_that_never_finished_leaves_its_complete_chunks() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("killed.mcap");
    let recorder = write_ticks(&path, 500, Compression::Zstd);
    // As a SIGKILL would: no finish, no Drop (whose finish would write the
    // summary); the bytes written so far stay in the file.
    std::mem::forget(recorder);
    let mut reader = RecordingReader::open(&path).expect("open");
    let (ticks, error) = read_ticks(&mut reader);
    let file_len = std::fs::metadata(&path).expect("len").len();
    match error {
        Some(ReadError::Truncated { offset, .. }) => assert_eq!(offset, file_len),
        other => panic!("expected a truncation error, got {other:?}"),
    }
    // 4 KiB chunks: all but the last, unwritten, chunk's ticks are there,
    // and they are exactly the first ones written.
    assert!(ticks.len() > 400 && ticks.len() < 500, "{}", ticks.len());
    for (k, (inputs, _)) in ticks.iter().enumerate() {
        assert_eq!(inputs.tick, k as u64);
    }
    assert!(reader.metadata().contains_key(metadata::CONFIG));
}

#[test]
fn bad_options_are_rejected() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.mcap");
    let bad_quality = RecorderOptions {
        jpeg_quality: 0,
        ..RecorderOptions::default()
    };
    assert!(matches!(
        Recorder::create(&path, &bad_quality, ""),
        Err(crate::WriteError::JpegQuality(0))
    ));
    let bad_chunk = RecorderOptions {
        chunk_size_bytes: 10,
        ..RecorderOptions::default()
    };
    assert!(matches!(
        Recorder::create(&path, &bad_chunk, ""),
        Err(crate::WriteError::ChunkSize(10))
    ));
    let missing = dir.path().join("no/such/dir/x.mcap");
    assert!(matches!(
        Recorder::create(&missing, &RecorderOptions::default(), ""),
        Err(crate::WriteError::Create { .. })
    ));
}

fn recording_bytes() -> (Vec<u8>, Vec<(Inputs, Outputs)>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("flight.mcap");
    write_ticks(&path, 120, Compression::Zstd)
        .finish()
        .expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let (ticks, error) = read_ticks(&mut RecordingReader::new(&bytes[..]));
    assert!(error.is_none());
    (bytes, ticks)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn a_cut_file_gives_a_prefix_then_an_error(cut_fraction in 0.0_f64..1.0) {
        let (bytes, full) = recording_bytes();
        let cut = ((bytes.len() as f64) * cut_fraction) as usize;
        let (ticks, error) = read_ticks(&mut RecordingReader::new(&bytes[..cut]));
        prop_assert!(ticks.len() <= full.len());
        for (got, expected) in ticks.iter().zip(&full) {
            prop_assert_eq!(got.0.tick, expected.0.tick);
        }
        match error {
            Some(ReadError::Truncated { offset, .. }) => prop_assert_eq!(offset, cut as u64),
            Some(ReadError::Corrupt { offset, .. }) => prop_assert!(offset <= cut as u64),
            other => prop_assert!(false, "cut at {} of {}: {:?}", cut, bytes.len(), other),
        }
    }

    #[test]
    fn flipped_bytes_never_panic(flips in proptest::collection::vec((0.0_f64..1.0, 1_u8..=255), 1..4)) {
        let (mut bytes, full) = recording_bytes();
        for (position, mask) in &flips {
            let index = ((bytes.len() as f64) * position) as usize;
            bytes[index] ^= mask;
        }
        // Whatever the damage, reading ends (with or without an error) and
        // never yields more ticks than were written.
        let mut reader = RecordingReader::new(&bytes[..]);
        let mut messages = 0_usize;
        for message in reader.by_ref() {
            match message {
                Ok(_) => messages += 1,
                Err(error) => {
                    prop_assert!(!error.to_string().is_empty());
                    break;
                }
            }
        }
        prop_assert!(messages <= 2 * full.len());
    }
}

#[test]
fn node_status_channels_are_named_after_their_topics() {
    use skyframe_msgs::topics;
    assert_eq!(
        crate::NodeKind::Perception.status_channel(),
        format!("/{}", topics::PERCEPTION_STATUS)
    );
    assert_eq!(
        crate::NodeKind::Slam.status_channel(),
        format!("/{}", topics::SLAM_STATUS)
    );
}

#[test]
fn node_status_channels_are_self_describing_json() {
    use skyframe_msgs::NodeStatus;

    use crate::NodeKind;

    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("flight.mcap");
    let mut recorder = write_ticks(&path, 3, Compression::Zstd);
    let status = |k: u64| NodeStatus {
        t_ns: k * 100_000_000,
        frames_received: 3 * k,
        results_published: 2 * k,
        frames_dropped: k,
        frame_errors: u64::MAX - k,
    };
    let written: Vec<(NodeKind, u64, NodeStatus)> = (0..5)
        .map(|k| (NodeKind::Perception, k * 33_333_333, status(k)))
        .chain([(NodeKind::Slam, 66_666_666, status(9))])
        .collect();
    for (node, t_ns, value) in &written {
        recorder
            .write_node_status(*node, *t_ns, value)
            .expect("status");
    }
    recorder.finish().expect("finish");

    // Through the mcap crate directly: the schema itself is in the file.
    let bytes = std::fs::read(&path).expect("read");
    let mut read = Vec::new();
    for message in mcap::MessageStream::new(&bytes).expect("stream") {
        let message = message.expect("message");
        let topic = message.channel.topic.as_str();
        if topic != channels::PERCEPTION_STATUS && topic != channels::SLAM_STATUS {
            continue;
        }
        assert_eq!(message.channel.message_encoding, "json");
        let schema = message.channel.schema.as_ref().expect("a schema");
        assert_eq!(schema.name, "skyframe.NodeStatus");
        assert_eq!(schema.encoding, "jsonschema");
        let schema: serde_json::Value = serde_json::from_slice(&schema.data).expect("schema json");
        let object: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&message.data).expect("message json");
        for name in schema["required"].as_array().expect("required") {
            let name = name.as_str().expect("name");
            assert!(object[name].is_u64(), "{name} in {object:?}");
        }
        assert_eq!(
            object.len(),
            schema["properties"].as_object().expect("properties").len()
        );
        let field = |name: &str| object[name].as_u64().expect("u64");
        read.push((
            topic.to_string(),
            message.log_time,
            NodeStatus {
                t_ns: field("t_ns"),
                frames_received: field("frames_received"),
                results_published: field("results_published"),
                frames_dropped: field("frames_dropped"),
                frame_errors: field("frame_errors"),
            },
        ));
    }
    let expected: Vec<(String, u64, NodeStatus)> = written
        .iter()
        .map(|(node, t_ns, value)| (node.status_channel().to_string(), *t_ns, *value))
        .collect();
    assert_eq!(read, expected);

    // skyframe's own reader sees the schema name and passes them through.
    let mut names = std::collections::BTreeMap::new();
    for message in RecordingReader::open(&path).expect("open") {
        let message = message.expect("message");
        names.insert(
            message.channel.topic.to_string(),
            message.channel.schema_name.clone(),
        );
    }
    for topic in [channels::PERCEPTION_STATUS, channels::SLAM_STATUS] {
        assert_eq!(
            names.get(topic).cloned().flatten().as_deref(),
            Some("skyframe.NodeStatus")
        );
    }
}
