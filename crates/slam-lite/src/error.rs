//! The crate's one error type; every message names the field, file or
//! OpenCV call that failed.

/// Everything slam-lite can fail on.
#[derive(Debug, thiserror::Error)]
pub enum SlamError {
    #[error("camera file: {0}")]
    CameraToml(#[from] toml::de::Error),
    #[error("camera field `{field}` must be {expected}, got {value}")]
    InvalidCameraField {
        field: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("unknown ArUco dictionary `{0}` (expected a name such as DICT_4X4_50)")]
    UnknownDictionary(String),
    #[error("marker id {id} is not in {dictionary}, which has ids 0..{size}")]
    MarkerIdOutOfRange {
        id: i32,
        dictionary: &'static str,
        size: i32,
    },
    #[error("marker size_m must be finite and > 0, got {0}")]
    InvalidMarkerSize(f64),
    #[error("no markers given: a marker map needs at least one")]
    NoMarkers,
    #[error("marker map mixes dictionaries {first} and {other}: all its markers must share one")]
    MixedMarkerDictionaries {
        first: &'static str,
        other: &'static str,
    },
    #[error("marker id {0} appears twice in the marker map")]
    DuplicateMarkerId(i32),
    #[error(
        "image is {width_px}x{height_px} px but the camera model is {camera_width_px}x{camera_height_px} px"
    )]
    ImageSizeMismatch {
        width_px: i32,
        height_px: i32,
        camera_width_px: u32,
        camera_height_px: u32,
    },
    #[error("image must have 1 or 3 channels of 8 bits, got type {0}")]
    UnsupportedImageType(i32),
    #[error("cannot read image {path}: {reason}")]
    ImageRead { path: String, reason: String },
    #[error("cannot write image {path}: {reason}")]
    ImageWrite { path: String, reason: String },
    #[error("marker sheet `{field}` must be {expected}, got {value}")]
    InvalidSheetSetting {
        field: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("synthetic scene `{field}` must be {expected}, got {value}")]
    InvalidSceneSetting {
        field: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("tracker config `{field}` must be {expected}, got {value}")]
    InvalidTrackerField {
        field: &'static str,
        expected: &'static str,
        value: f64,
    },
    #[error("telemetry field `{field}` must be finite, got {value}")]
    InvalidTelemetry { field: &'static str, value: f64 },
    #[error("OpenCV {call}: {source}")]
    OpenCv {
        call: &'static str,
        #[source]
        source: opencv::Error,
    },
}

/// Attaches the name of the OpenCV call to its error.
pub(crate) trait OpenCvContext<T> {
    fn call(self, call: &'static str) -> Result<T, SlamError>;
}

impl<T> OpenCvContext<T> for opencv::Result<T> {
    fn call(self, call: &'static str) -> Result<T, SlamError> {
        self.map_err(|source| SlamError::OpenCv { call, source })
    }
}
