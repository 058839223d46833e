//! Flight recordings: one MCAP file per flight, and the reader replay uses.
//!
//! Contract:
//! - This is the only crate that knows `mcap` and `foxglove`. It knows nothing
//!   of the loop's logic: the loop's input snapshots and outputs are any serde
//!   types, stored exactly (postcard: integers as varints, floats as their 8
//!   little-endian IEEE bytes), so every `f64` reads back bit for bit.
//! - The file is chunked (zstd by default) and indexed. A chunk is built in
//!   memory, at most `chunk_size_bytes` before it is written whole, so memory
//!   stays bounded and a writer killed mid-flight leaves a file that is readable
//!   up to its last complete chunk.
//! - For people, the same file carries Foxglove's well-known schemas
//!   ([`channels`] lists the topics), the nodes' status as self-describing
//!   JSON ([`json`]) and the resolved config as MCAP metadata.
//! - Reading never panics on a truncated or corrupt file: it returns a
//!   [`ReadError`] that says at which byte, in which record, reading broke.

pub mod json;
pub mod live;
pub mod message;
pub mod reader;
pub mod view;
pub mod writer;

pub use message::{EncodeError, ViewMessage, ViewTopic};
pub use reader::{ReadError, RecordedMessage, RecordingReader};
pub use writer::{Compression, NodeKind, Recorder, RecorderOptions, WriteError};

/// The format version of the exact loop channels; a reader refuses others.
/// 2: telemetry carries the time of each of its fields.
pub const LOOP_FORMAT_VERSION: &str = "2";

/// Topic names in the recording.
pub mod channels {
    /// The loop's exact input snapshot of each tick (postcard).
    pub const LOOP_INPUTS: &str = "/skyframe/loop/inputs";
    /// The loop's exact outputs of each tick (postcard).
    pub const LOOP_OUTPUTS: &str = "/skyframe/loop/outputs";
    /// Camera frames as `foxglove.CompressedImage` (JPEG).
    pub const CAMERA_IMAGE: &str = "/camera/image/compressed";
    /// Detections, subject ellipses, reference and score as `foxglove.ImageAnnotations`.
    pub const CAMERA_ANNOTATIONS: &str = "/camera/annotations";
    /// world → body → camera as `foxglove.FrameTransforms`.
    pub const TRANSFORMS: &str = "/tf";
    /// The composition map, observations and target as `foxglove.SceneUpdate`.
    pub const SCENE: &str = "/search/scene";
    /// Log lines as `foxglove.Log`.
    pub const LOG: &str = "/log";
    /// The perception node's `NodeStatus` as JSON (`skyframe.NodeStatus`).
    pub const PERCEPTION_STATUS: &str = "/perception/status";
    /// The slam-lite node's `NodeStatus` as JSON (`skyframe.NodeStatus`).
    pub const SLAM_STATUS: &str = "/slam/status";

    /// The message encoding of the exact loop channels.
    pub const LOOP_ENCODING: &str = "skyframe-postcard";
}

/// Names of the MCAP metadata records the recorder writes.
pub mod metadata {
    /// `{ "toml": <the resolved config as TOML> }`.
    pub const CONFIG: &str = "skyframe.config";
    /// `{ "loop_format_version": .., "writer": .. }`.
    pub const RECORDING: &str = "skyframe.recording";
}

#[cfg(test)]
mod tests;
