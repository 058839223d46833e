//! The MCAP writer: one file, chunked and indexed, exact loop channels plus
//! Foxglove's well-known schemas and the nodes' status as JSON.
//!
//! Contract: `Recorder::create` writes the header and the metadata first, so
//! even a file cut after its first chunk carries the config. Chunks are built
//! in memory (bounded by `chunk_size_bytes`) and written whole
//! (`disable_seeking`), so after a kill the file ends at a record boundary: the
//! last complete chunk and its indexes. `finish` writes the summary and the
//! footer; a recorder dropped without `finish` still tries to (mcap's `Drop`),
//! ignoring errors, which is why callers should call `finish`.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;

use serde::Serialize;

use skyframe_msgs::NodeStatus;

use crate::message::{EncodeError, ViewMessage, ViewTopic};
use crate::{LOOP_FORMAT_VERSION, channels, json, metadata, view};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    #[default]
    Zstd,
    Lz4,
    None,
}

/// How the recorder writes.
#[derive(Debug, Clone, PartialEq)]
pub struct RecorderOptions {
    pub compression: Compression,
    /// A chunk is written once its uncompressed messages reach this size;
    /// bounds both memory and what a kill can lose.
    pub chunk_size_bytes: u64,
    /// JPEG quality of recorded camera frames, 1–100.
    pub jpeg_quality: u8,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size_bytes: 1024 * 1024,
            jpeg_quality: 80,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create recording {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("cannot write MCAP record for channel `{channel}`: {source}")]
    Mcap {
        channel: &'static str,
        source: mcap::McapError,
    },
    #[error("cannot encode the `{channel}` message: {reason}")]
    Encode {
        channel: &'static str,
        reason: String,
    },
    #[error("recorder option `jpeg_quality` must be in 1..=100, got {0}")]
    JpegQuality(u8),
    #[error("recorder option `chunk_size_bytes` must be at least 1024, got {0}")]
    ChunkSize(u64),
    #[error(transparent)]
    View(#[from] EncodeError),
}

/// A node beside the loop whose status the recording holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeKind {
    Perception,
    Slam,
}

impl NodeKind {
    /// Its status channel in the recording.
    pub fn status_channel(self) -> &'static str {
        match self {
            Self::Perception => channels::PERCEPTION_STATUS,
            Self::Slam => channels::SLAM_STATUS,
        }
    }
}

/// One channel: its id and the next sequence number.
struct ChannelSlot {
    id: u16,
    sequence: u32,
}

/// Writes one flight into one MCAP file.
pub struct Recorder {
    writer: mcap::Writer<File>,
    jpeg_quality: u8,
    loop_inputs: ChannelSlot,
    loop_outputs: ChannelSlot,
    /// The view channels, indexed by [`ViewTopic::index`].
    view: Vec<ChannelSlot>,
    perception_status: ChannelSlot,
    slam_status: ChannelSlot,
}

impl Recorder {
    /// Creates `path` and writes the header and metadata: the resolved config
    /// (as TOML text) and the recording's format version.
    #[expect(
        clippy::disallowed_methods,
        reason = "the recorder owns the MCAP files"
    )]
    pub fn create(
        path: &Path,
        options: &RecorderOptions,
        resolved_config_toml: &str,
    ) -> Result<Self, WriteError> {
        if !(1..=100).contains(&options.jpeg_quality) {
            return Err(WriteError::JpegQuality(options.jpeg_quality));
        }
        if options.chunk_size_bytes < 1024 {
            return Err(WriteError::ChunkSize(options.chunk_size_bytes));
        }
        let file = File::create(path).map_err(|source| WriteError::Create {
            path: path.display().to_string(),
            source,
        })?;
        let compression = match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let mcap_err = |channel| move |source| WriteError::Mcap { channel, source };
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("skyframe-recorder ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(options.chunk_size_bytes))
            // Whole chunks only: a kill never leaves half a chunk on disk.
            .disable_seeking(true)
            .create(file)
            .map_err(mcap_err("header"))?;

        writer
            .write_metadata(&mcap::records::Metadata {
                name: metadata::RECORDING.into(),
                metadata: BTreeMap::from([
                    ("loop_format_version".into(), LOOP_FORMAT_VERSION.into()),
                    (
                        "writer".into(),
                        concat!("skyframe ", env!("CARGO_PKG_VERSION")).into(),
                    ),
                ]),
            })
            .map_err(mcap_err("metadata"))?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: metadata::CONFIG.into(),
                metadata: BTreeMap::from([("toml".into(), resolved_config_toml.into())]),
            })
            .map_err(mcap_err("metadata"))?;

        let loop_meta =
            BTreeMap::from([("loop_format_version".into(), LOOP_FORMAT_VERSION.into())]);
        let mut loop_channel = |topic: &'static str| -> Result<ChannelSlot, WriteError> {
            let id = writer
                .add_channel(0, topic, channels::LOOP_ENCODING, &loop_meta)
                .map_err(mcap_err(topic))?;
            Ok(ChannelSlot { id, sequence: 0 })
        };
        let loop_inputs = loop_channel(channels::LOOP_INPUTS)?;
        let loop_outputs = loop_channel(channels::LOOP_OUTPUTS)?;

        let view = ViewTopic::ALL
            .into_iter()
            .map(|topic| view_channel(&mut writer, topic))
            .collect::<Result<Vec<_>, _>>()?;
        let status_schema = json::node_status_schema().to_string();
        let status_schema_id = writer
            .add_schema(
                json::NODE_STATUS_SCHEMA_NAME,
                json::SCHEMA_ENCODING,
                status_schema.as_bytes(),
            )
            .map_err(mcap_err("schema"))?;
        let mut status_channel = |topic: &'static str| -> Result<ChannelSlot, WriteError> {
            let id = writer
                .add_channel(
                    status_schema_id,
                    topic,
                    json::MESSAGE_ENCODING,
                    &BTreeMap::new(),
                )
                .map_err(mcap_err(topic))?;
            Ok(ChannelSlot { id, sequence: 0 })
        };
        let perception_status = status_channel(channels::PERCEPTION_STATUS)?;
        let slam_status = status_channel(channels::SLAM_STATUS)?;

        Ok(Self {
            writer,
            jpeg_quality: options.jpeg_quality,
            loop_inputs,
            loop_outputs,
            view,
            perception_status,
            slam_status,
        })
    }

    /// Records one tick: the exact input snapshot the loop used and the
    /// outputs it produced, both at the tick's time.
    pub fn write_loop_tick<I: Serialize, O: Serialize>(
        &mut self,
        t_ns: u64,
        inputs: &I,
        outputs: &O,
    ) -> Result<(), WriteError> {
        let input_bytes = encode_exact(channels::LOOP_INPUTS, inputs)?;
        let output_bytes = encode_exact(channels::LOOP_OUTPUTS, outputs)?;
        write_message(
            &mut self.writer,
            &mut self.loop_inputs,
            channels::LOOP_INPUTS,
            t_ns,
            &input_bytes,
        )?;
        write_message(
            &mut self.writer,
            &mut self.loop_outputs,
            channels::LOOP_OUTPUTS,
            t_ns,
            &output_bytes,
        )
    }

    /// JPEG quality of the camera frames it records.
    pub fn jpeg_quality(&self) -> u8 {
        self.jpeg_quality
    }

    /// Records one encoded view message ([`ViewMessage`]: the bytes the
    /// live view sends too).
    pub fn write_view(&mut self, message: &ViewMessage) -> Result<(), WriteError> {
        let slot = &mut self.view[message.topic.index()];
        write_message(
            &mut self.writer,
            slot,
            message.topic.topic(),
            message.t_ns,
            &message.data,
        )
    }

    /// Records a BGR camera frame as a JPEG `foxglove.CompressedImage`.
    pub fn write_camera_frame(
        &mut self,
        t_ns: u64,
        width_px: u32,
        height_px: u32,
        bgr: &[u8],
    ) -> Result<(), WriteError> {
        let message = ViewMessage::camera_frame(t_ns, width_px, height_px, bgr, self.jpeg_quality)?;
        self.write_view(&message)
    }

    /// Records the image overlay: detections, the subject mixture's
    /// ellipses, the reference's ellipses and the score.
    pub fn write_annotations(&mut self, overlay: &view::Overlay<'_>) -> Result<(), WriteError> {
        self.write_view(&ViewMessage::annotations(overlay)?)
    }

    /// Records world → body → camera.
    pub fn write_transforms(&mut self, frames: &view::Frames) -> Result<(), WriteError> {
        self.write_view(&ViewMessage::transforms(frames)?)
    }

    /// Records the composition map, the observations and the target.
    pub fn write_scene(&mut self, scene: &view::SearchScene<'_>) -> Result<(), WriteError> {
        self.write_view(&ViewMessage::scene(scene)?)
    }

    /// Records a log line.
    pub fn write_log(
        &mut self,
        t_ns: u64,
        level: view::LogLevel,
        name: &str,
        text: &str,
    ) -> Result<(), WriteError> {
        self.write_view(&ViewMessage::log(t_ns, level, name, text)?)
    }

    /// Records a node's status as JSON at `t_ns` (the tick it was read at).
    pub fn write_node_status(
        &mut self,
        node: NodeKind,
        t_ns: u64,
        status: &NodeStatus,
    ) -> Result<(), WriteError> {
        let channel = node.status_channel();
        let data = json::node_status_message(status).map_err(|error| WriteError::Encode {
            channel,
            reason: error.to_string(),
        })?;
        let slot = match node {
            NodeKind::Perception => &mut self.perception_status,
            NodeKind::Slam => &mut self.slam_status,
        };
        write_message(&mut self.writer, slot, channel, t_ns, &data)
    }

    /// Writes the last chunk, the summary and the footer.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.writer
            .finish()
            .map(|_summary| ())
            .map_err(|source| WriteError::Mcap {
                channel: "summary",
                source,
            })
    }
}

fn view_channel(
    writer: &mut mcap::Writer<File>,
    view: ViewTopic,
) -> Result<ChannelSlot, WriteError> {
    let topic = view.topic();
    let mcap_err = |source| WriteError::Mcap {
        channel: topic,
        source,
    };
    let schema_id = match view.schema() {
        Some(schema) => writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)
            .map_err(mcap_err)?,
        None => 0,
    };
    let id = writer
        .add_channel(schema_id, topic, &view.message_encoding(), &BTreeMap::new())
        .map_err(mcap_err)?;
    Ok(ChannelSlot { id, sequence: 0 })
}

fn write_message(
    writer: &mut mcap::Writer<File>,
    slot: &mut ChannelSlot,
    channel: &'static str,
    t_ns: u64,
    data: &[u8],
) -> Result<(), WriteError> {
    let header = mcap::records::MessageHeader {
        channel_id: slot.id,
        sequence: slot.sequence,
        log_time: t_ns,
        publish_time: t_ns,
    };
    slot.sequence = slot.sequence.wrapping_add(1);
    writer
        .write_to_known_channel(&header, data)
        .map_err(|source| WriteError::Mcap { channel, source })
}

/// The exact encoding of the loop channels.
fn encode_exact<T: Serialize>(channel: &'static str, value: &T) -> Result<Vec<u8>, WriteError> {
    postcard::to_stdvec(value).map_err(|error| WriteError::Encode {
        channel,
        reason: error.to_string(),
    })
}
