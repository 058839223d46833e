//! The people-facing messages, encoded once: what the MCAP writer stores and
//! the live server sends are the same bytes.
//!
//! Contract: a [`ViewMessage`] is one message of one Foxglove channel
//! ([`ViewTopic`]: its topic, schema and message encoding), already encoded
//! (protobuf), at the loop-clock time `t_ns` it describes. Building one is a
//! pure conversion ([`crate::view`]) plus the encoding; no I/O.

use foxglove::{Encode, Schema};

use crate::{channels, view};

/// One Foxglove well-known channel of the recording (and of the live view).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViewTopic {
    CameraImage,
    Annotations,
    Transforms,
    Scene,
    Log,
}

impl ViewTopic {
    /// Every view channel, in the order the recording declares them.
    pub const ALL: [Self; 5] = [
        Self::CameraImage,
        Self::Annotations,
        Self::Transforms,
        Self::Scene,
        Self::Log,
    ];

    /// Its topic name ([`channels`]).
    pub fn topic(self) -> &'static str {
        match self {
            Self::CameraImage => channels::CAMERA_IMAGE,
            Self::Annotations => channels::CAMERA_ANNOTATIONS,
            Self::Transforms => channels::TRANSFORMS,
            Self::Scene => channels::SCENE,
            Self::Log => channels::LOG,
        }
    }

    /// The view channel of a topic name, if it is one.
    pub fn from_topic(topic: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|view| view.topic() == topic)
    }

    /// Its position in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The Foxglove schema of its messages.
    pub fn schema(self) -> Option<Schema> {
        use foxglove::messages::{
            CompressedImage, FrameTransforms, ImageAnnotations, Log, SceneUpdate,
        };
        match self {
            Self::CameraImage => CompressedImage::get_schema(),
            Self::Annotations => ImageAnnotations::get_schema(),
            Self::Transforms => FrameTransforms::get_schema(),
            Self::Scene => SceneUpdate::get_schema(),
            Self::Log => Log::get_schema(),
        }
    }

    /// The message encoding (`protobuf` for every well-known schema).
    pub fn message_encoding(self) -> String {
        use foxglove::messages::{
            CompressedImage, FrameTransforms, ImageAnnotations, Log, SceneUpdate,
        };
        match self {
            Self::CameraImage => CompressedImage::get_message_encoding(),
            Self::Annotations => ImageAnnotations::get_message_encoding(),
            Self::Transforms => FrameTransforms::get_message_encoding(),
            Self::Scene => SceneUpdate::get_message_encoding(),
            Self::Log => Log::get_message_encoding(),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EncodeError {
    #[error(
        "camera frame is {width_px}x{height_px} but carries {bytes} bytes (BGR needs {expected})"
    )]
    FrameSize {
        width_px: u32,
        height_px: u32,
        bytes: usize,
        expected: usize,
    },
    #[error("cannot encode the `{channel}` message: {reason}")]
    Encode {
        channel: &'static str,
        reason: String,
    },
}

/// One encoded message of a view channel.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewMessage {
    pub topic: ViewTopic,
    /// Loop-clock time of what it shows (the MCAP log time).
    pub t_ns: u64,
    /// The protobuf bytes.
    pub data: Vec<u8>,
}

impl ViewMessage {
    fn encoded<M: Encode>(topic: ViewTopic, t_ns: u64, message: &M) -> Result<Self, EncodeError> {
        let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(0));
        message
            .encode(&mut data)
            .map_err(|error| EncodeError::Encode {
                channel: topic.topic(),
                reason: error.to_string(),
            })?;
        Ok(Self { topic, t_ns, data })
    }

    /// A BGR camera frame as a JPEG `foxglove.CompressedImage` of `jpeg_quality` (1–100).
    pub fn camera_frame(
        t_ns: u64,
        width_px: u32,
        height_px: u32,
        bgr: &[u8],
        jpeg_quality: u8,
    ) -> Result<Self, EncodeError> {
        let expected = (width_px as usize) * (height_px as usize) * 3;
        if bgr.len() != expected || expected == 0 {
            return Err(EncodeError::FrameSize {
                width_px,
                height_px,
                bytes: bgr.len(),
                expected,
            });
        }
        let jpeg = view::encode_jpeg(width_px, height_px, bgr, jpeg_quality).map_err(|error| {
            EncodeError::Encode {
                channel: channels::CAMERA_IMAGE,
                reason: error.to_string(),
            }
        })?;
        let message = foxglove::messages::CompressedImage {
            timestamp: Some(view::timestamp(t_ns)),
            frame_id: view::CAMERA_FRAME_ID.into(),
            data: jpeg.into(),
            format: "jpeg".into(),
        };
        Self::encoded(ViewTopic::CameraImage, t_ns, &message)
    }

    /// Detections, the subject mixture's ellipses, the reference's and the score.
    pub fn annotations(overlay: &view::Overlay<'_>) -> Result<Self, EncodeError> {
        Self::encoded(
            ViewTopic::Annotations,
            overlay.t_ns,
            &view::image_annotations(overlay),
        )
    }

    /// world → body → camera.
    pub fn transforms(frames: &view::Frames) -> Result<Self, EncodeError> {
        Self::encoded(
            ViewTopic::Transforms,
            frames.t_ns,
            &view::frame_transforms(frames),
        )
    }

    /// The composition map, the observations and the target.
    pub fn scene(scene: &view::SearchScene<'_>) -> Result<Self, EncodeError> {
        Self::encoded(ViewTopic::Scene, scene.t_ns, &view::scene_update(scene))
    }

    /// A log line.
    pub fn log(
        t_ns: u64,
        level: view::LogLevel,
        name: &str,
        text: &str,
    ) -> Result<Self, EncodeError> {
        let message = foxglove::messages::Log {
            timestamp: Some(view::timestamp(t_ns)),
            level: level.foxglove_code(),
            message: text.into(),
            name: name.into(),
            file: String::new(),
            line: 0,
        };
        Self::encoded(ViewTopic::Log, t_ns, &message)
    }
}
