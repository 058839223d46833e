//! Frame sources: an owned 8-bit BGR image (`Frame`) built from image files,
//! encoded bytes, raw BGR buffers (simulator and Bebop frames) or video files,
//! and the writers for annotated images and videos. Every bad input — missing
//! or corrupt files, empty videos, sizes that do not match the buffer — is a
//! `PerceptionError`, never a panic.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Size, Vec3b, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc, videoio};

use crate::error::{CvContext, PerceptionError};

/// The largest width or height accepted: OpenCV indexes with `i32`, and no
/// camera this daemon meets comes close.
pub const MAX_SIDE_PX: u32 = 1 << 15;

/// An owned, continuous 8-bit 3-channel image in BGR order (OpenCV's layout).
#[derive(Debug)]
pub struct Frame {
    bgr: Mat,
}

impl Clone for Frame {
    fn clone(&self) -> Self {
        // `Mat::clone` is a deep copy; it only fails when memory runs out,
        // where a panic is the right answer.
        Self {
            bgr: self.bgr.clone(),
        }
    }
}

fn check_size(width_px: u64, height_px: u64) -> Result<(), PerceptionError> {
    let ok = |side: u64| (1..=u64::from(MAX_SIDE_PX)).contains(&side);
    if ok(width_px) && ok(height_px) {
        Ok(())
    } else {
        Err(PerceptionError::FrameSize {
            width_px,
            height_px,
            max_px: MAX_SIDE_PX,
        })
    }
}

impl Frame {
    /// Copies a tightly packed BGR buffer (row-major, 3 bytes a pixel, no
    /// padding), as the simulator and the Bebop decoder hand them over.
    pub fn from_bgr(width_px: u32, height_px: u32, bgr: &[u8]) -> Result<Self, PerceptionError> {
        check_size(u64::from(width_px), u64::from(height_px))?;
        let expected_bytes = u64::from(width_px) * u64::from(height_px) * 3;
        if bgr.len() as u64 != expected_bytes {
            return Err(PerceptionError::FrameBytes {
                width_px,
                height_px,
                expected_bytes,
                actual_bytes: bgr.len() as u64,
            });
        }
        // check_size bounds both sides by 2^15, so the casts are lossless.
        let view = Mat::new_rows_cols_with_bytes::<Vec3b>(height_px as i32, width_px as i32, bgr)
            .cv("wrapping a BGR buffer")?;
        let bgr = view.try_clone().cv("copying a BGR buffer")?;
        Ok(Self { bgr })
    }

    /// A frame from the drone link (simulator or Bebop).
    pub fn from_camera_frame(
        frame: &skyframe_msgs::link::CameraFrame,
    ) -> Result<Self, PerceptionError> {
        Self::from_bgr(frame.width_px, frame.height_px, &frame.bgr)
    }

    /// Reads and decodes an image file (anything OpenCV's imgcodecs reads:
    /// JPEG, PNG, BMP, …). Grey and 4-channel images are converted to BGR.
    #[expect(
        clippy::disallowed_methods,
        reason = "the image loaders read and write the files the user names"
    )]
    pub fn read_image(path: &Path) -> Result<Self, PerceptionError> {
        let bytes = std::fs::read(path).map_err(|source| PerceptionError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::decode(&bytes).map_err(|error| match error {
            PerceptionError::ImageBytesDecode => PerceptionError::ImageDecode {
                path: path.to_owned(),
            },
            other => other,
        })
    }

    /// Decodes encoded image bytes (JPEG, PNG, …).
    pub fn decode(bytes: &[u8]) -> Result<Self, PerceptionError> {
        if bytes.is_empty() {
            return Err(PerceptionError::ImageBytesDecode);
        }
        let buf = Mat::from_slice(bytes).cv("wrapping encoded image bytes")?;
        let bgr = imgcodecs::imdecode(&buf, imgcodecs::IMREAD_COLOR).cv("decoding an image")?;
        if bgr.empty() {
            return Err(PerceptionError::ImageBytesDecode);
        }
        Self::from_mat(bgr)
    }

    /// Takes ownership of an 8-bit BGR `Mat` (as decoders and video readers
    /// produce), checking its type and size.
    pub fn from_mat(bgr: Mat) -> Result<Self, PerceptionError> {
        if bgr.typ() != opencv::core::CV_8UC3 {
            return Err(PerceptionError::Config {
                field: "frame.type",
                value: bgr.typ().to_string(),
                reason: "frames must be 8-bit, 3-channel BGR (CV_8UC3)",
            });
        }
        check_size(bgr.cols().max(0) as u64, bgr.rows().max(0) as u64)?;
        let bgr = if bgr.is_continuous() {
            bgr
        } else {
            bgr.try_clone().cv("copying a frame")?
        };
        Ok(Self { bgr })
    }

    pub fn width_px(&self) -> u32 {
        // Sizes were checked to lie in 1..=MAX_SIDE_PX on construction.
        self.bgr.cols() as u32
    }

    pub fn height_px(&self) -> u32 {
        self.bgr.rows() as u32
    }

    /// The BGR pixels as an OpenCV matrix (rows = height).
    pub fn mat(&self) -> &Mat {
        &self.bgr
    }

    pub(crate) fn mat_mut(&mut self) -> &mut Mat {
        &mut self.bgr
    }

    /// The packed BGR bytes, row-major (the layout `from_bgr` takes).
    pub fn bgr_bytes(&self) -> Result<&[u8], PerceptionError> {
        self.bgr.data_bytes().cv("reading frame bytes")
    }

    /// A copy resized to `width_px`×`height_px` (area averaging when
    /// shrinking, bilinear when enlarging).
    pub fn resized(&self, width_px: u32, height_px: u32) -> Result<Frame, PerceptionError> {
        check_size(u64::from(width_px), u64::from(height_px))?;
        let interpolation = if u64::from(width_px) * u64::from(height_px)
            < u64::from(self.width_px()) * u64::from(self.height_px())
        {
            imgproc::INTER_AREA
        } else {
            imgproc::INTER_LINEAR
        };
        let mut out = Mat::default();
        // check_size bounds both sides by 2^15, so the casts are lossless.
        let size = Size::new(width_px as i32, height_px as i32);
        imgproc::resize(&self.bgr, &mut out, size, 0.0, 0.0, interpolation)
            .cv("resizing a frame")?;
        Frame::from_mat(out)
    }

    /// A copy of the `width_px`×`height_px` region whose top-left pixel is
    /// (`u0_px`, `v0_px`); the region must lie inside the frame.
    pub fn cropped(
        &self,
        u0_px: u32,
        v0_px: u32,
        width_px: u32,
        height_px: u32,
    ) -> Result<Frame, PerceptionError> {
        check_size(u64::from(width_px), u64::from(height_px))?;
        let fits =
            |start: u32, len: u32, side: u32| u64::from(start) + u64::from(len) <= u64::from(side);
        if !(fits(u0_px, width_px, self.width_px()) && fits(v0_px, height_px, self.height_px())) {
            return Err(PerceptionError::Config {
                field: "crop",
                value: format!("{width_px}×{height_px} at ({u0_px}, {v0_px})"),
                reason: "the region must lie inside the frame",
            });
        }
        // Inside the frame, so every value is below 2^15.
        let rect = opencv::core::Rect::new(
            u0_px as i32,
            v0_px as i32,
            width_px as i32,
            height_px as i32,
        );
        let roi = Mat::roi(&self.bgr, rect).cv("cropping a frame")?;
        Frame::from_mat(roi.try_clone().cv("copying a crop")?)
    }

    /// Encodes the frame by `path`'s extension (`.png`, `.jpg`, …) and writes it.
    #[expect(
        clippy::disallowed_methods,
        reason = "the image loaders read and write the files the user names"
    )]
    pub fn write_image(&self, path: &Path) -> Result<(), PerceptionError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| format!(".{e}"))
            .ok_or_else(|| PerceptionError::ImageEncode {
                path: path.to_owned(),
            })?;
        let mut buf = Vector::<u8>::new();
        // imencode throws on an unknown extension; both outcomes are the same error here.
        let encoded =
            imgcodecs::imencode(&ext, &self.bgr, &mut buf, &Vector::new()).unwrap_or(false);
        if !encoded {
            return Err(PerceptionError::ImageEncode {
                path: path.to_owned(),
            });
        }
        std::fs::write(path, buf.as_slice()).map_err(|source| PerceptionError::Io {
            path: path.to_owned(),
            source,
        })
    }
}

/// Frames of a video file, in order, decoded by OpenCV's videoio through
/// FFmpeg (asked for by name: the GStreamer fallback only adds log noise).
pub struct VideoReader {
    path: PathBuf,
    capture: videoio::VideoCapture,
    /// The first frame, read on open to tell an empty video from a good one.
    pending: Option<Frame>,
    fps: f64,
}

impl VideoReader {
    /// Opens a video; fails if the file is missing, not a video, or has no frames.
    #[expect(
        clippy::disallowed_methods,
        reason = "the image loaders read and write the files the user names"
    )]
    pub fn open(path: &Path) -> Result<Self, PerceptionError> {
        // videoio reports a missing file only as "not opened"; say which it is.
        std::fs::metadata(path).map_err(|source| PerceptionError::Io {
            path: path.to_owned(),
            source,
        })?;
        let capture =
            videoio::VideoCapture::from_file(path, videoio::CAP_FFMPEG).cv("opening a video")?;
        if !capture.is_opened().cv("opening a video")? {
            return Err(PerceptionError::VideoOpen {
                path: path.to_owned(),
            });
        }
        let fps = capture
            .get(videoio::CAP_PROP_FPS)
            .cv("reading the frame rate")?;
        let mut reader = Self {
            path: path.to_owned(),
            capture,
            pending: None,
            fps: if fps.is_finite() && fps > 0.0 {
                fps
            } else {
                0.0
            },
        };
        reader.pending = reader.read_next()?;
        if reader.pending.is_none() {
            return Err(PerceptionError::EmptyVideo {
                path: path.to_owned(),
            });
        }
        Ok(reader)
    }

    /// The container's frame rate, or 0 when it does not say.
    pub fn fps(&self) -> f64 {
        self.fps
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn read_next(&mut self) -> Result<Option<Frame>, PerceptionError> {
        let mut mat = Mat::default();
        let got = self.capture.read(&mut mat).cv("reading a video frame")?;
        if !got || mat.empty() {
            return Ok(None);
        }
        Frame::from_mat(mat).map(Some)
    }

    /// The next frame, or `None` at the end of the video.
    pub fn next_frame(&mut self) -> Result<Option<Frame>, PerceptionError> {
        match self.pending.take() {
            Some(frame) => Ok(Some(frame)),
            None => self.read_next(),
        }
    }
}

/// Writes frames of one size to a video file (`.avi`: Motion-JPEG, `.mp4`: MPEG-4 part 2).
pub struct VideoWriter {
    writer: videoio::VideoWriter,
    width_px: u32,
    height_px: u32,
}

impl VideoWriter {
    pub fn create(
        path: &Path,
        fps: f64,
        width_px: u32,
        height_px: u32,
    ) -> Result<Self, PerceptionError> {
        check_size(u64::from(width_px), u64::from(height_px))?;
        if !(fps.is_finite() && fps > 0.0) {
            return Err(PerceptionError::Config {
                field: "video.fps",
                value: fps.to_string(),
                reason: "must be a positive, finite frame rate",
            });
        }
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        let codec = match ext.as_deref() {
            Some("avi") => ['M', 'J', 'P', 'G'],
            Some("mp4") | Some("m4v") => ['m', 'p', '4', 'v'],
            _ => {
                return Err(PerceptionError::VideoCreate {
                    path: path.to_owned(),
                });
            }
        };
        let fourcc = videoio::VideoWriter::fourcc(codec[0], codec[1], codec[2], codec[3])
            .cv("making a fourcc")?;
        // check_size bounds both sides, so the casts are lossless.
        let size = Size::new(width_px as i32, height_px as i32);
        let writer = videoio::VideoWriter::new(path, fourcc, fps, size, true)
            .cv("creating a video writer")?;
        if !writer.is_opened().cv("creating a video writer")? {
            return Err(PerceptionError::VideoCreate {
                path: path.to_owned(),
            });
        }
        Ok(Self {
            writer,
            width_px,
            height_px,
        })
    }

    pub fn write(&mut self, frame: &Frame) -> Result<(), PerceptionError> {
        if (frame.width_px(), frame.height_px()) != (self.width_px, self.height_px) {
            return Err(PerceptionError::VideoFrameSize {
                width_px: frame.width_px(),
                height_px: frame.height_px(),
                expected_width_px: self.width_px,
                expected_height_px: self.height_px,
            });
        }
        self.writer.write(frame.mat()).cv("writing a video frame")
    }

    /// Flushes and closes the file (dropping the writer does the same, silently).
    pub fn finish(mut self) -> Result<(), PerceptionError> {
        self.writer.release().cv("closing a video file")
    }
}
