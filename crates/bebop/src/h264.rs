//! H.264 in process with Cisco's OpenH264 (the `openh264` crate builds it
//! from source with cc; no system package, no subprocess).
//!
//! Contract:
//! - [`H264Decoder::decode`] takes one access unit in Annex-B form (as
//!   [`crate::rtp::Depacketizer`] emits it) and returns the picture as an
//!   8-bit BGR [`CameraFrame`] stamped with the capture time the caller
//!   passes. The decoder applies the SPS frame cropping itself; a picture
//!   still larger than the configured size (856×480 for the Bebop 2, whose
//!   coded picture is 864 wide, protocol doc §4.1) is cut to its top-left
//!   part, which is where SPS cropping keeps the picture. An access unit
//!   with no picture (parameter sets only) returns `Ok(None)`.
//! - Error concealment is on (OpenH264's slice copy across IDRs). A picture
//!   that lost slices is held back (`Ok(None)`), but the pictures after it
//!   still come out, what their damaged reference lacks filled from earlier
//!   pictures, and count in [`H264Decoder::concealed_frames`] until the next
//!   IDR; without concealment they would all be refused. A picture that
//!   lost slices is held back whether OpenH264 reports it with state 0 or
//!   with `dsDataErrorConcealed` alone (at 856×480 it mostly does the
//!   latter). Input that yields no picture with any other state is
//!   [`CodecError::Decode`], never a panic. (The `openh264` crate's own
//!   `decode` turns every non-zero decoding state into an error and so drops
//!   concealed pictures; this module makes the same call itself and keeps
//!   them.)
//! - [`H264Encoder::encode`] (the emulator's side) turns a BGR
//!   [`CameraFrame`] into one access unit's NAL units, without start codes,
//!   ready for [`crate::rtp::Packetizer`]: constrained baseline, bit-rate
//!   controlled, an IDR with SPS and PPS every `idr_interval_frames`, never
//!   a skipped frame, and slices of at most `max_slice_bytes` so that a lost
//!   datagram costs one slice, not the picture. Frames of a bad shape are
//!   refused with an error naming the field.

use openh264::OpenH264API;
use openh264::decoder::{Decoder, DecoderConfig};
use openh264::encoder::{
    BitRate, Encoder, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, RateControlMode,
    UsageType,
};
use openh264::formats::{BgrSliceU8, YUVBuffer, YUVSource};
use openh264_sys2::{
    DECODER_OPTION_ERROR_CON_IDC, ERROR_CON_IDC, ERROR_CON_SLICE_COPY_CROSS_IDR, SBufferInfo,
    dsDataErrorConcealed,
};
use skyframe_msgs::link::CameraFrame;
use thiserror::Error;

use crate::rtp::annex_b_nal_units;

/// The Bebop 2 stream's picture size after cropping (protocol doc §4.1).
pub const BEBOP_WIDTH_PX: u32 = 856;
pub const BEBOP_HEIGHT_PX: u32 = 480;

/// OpenH264's largest picture (level 5.2).
const MAX_LONG_SIDE_PX: u32 = 3840;
const MAX_SHORT_SIDE_PX: u32 = 2160;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum CodecError {
    #[error("OpenH264 could not be set up: {reason}")]
    Init { reason: String },
    #[error("H.264 decoder refused the access unit: {reason}")]
    Decode { reason: String },
    #[error("H.264 encoder failed: {reason}")]
    Encode { reason: String },
    #[error(
        "frame width_px × height_px = {width_px} × {height_px} must be even, non-zero and at most 3840 × 2160"
    )]
    FrameSize { width_px: u32, height_px: u32 },
    #[error("frame bgr holds {actual_bytes} bytes, width_px × height_px × 3 = {expected_bytes}")]
    FrameBytes {
        expected_bytes: u64,
        actual_bytes: u64,
    },
    #[error(
        "output size max_width_px × max_height_px = {max_width_px} × {max_height_px} must be non-zero"
    )]
    OutputSize {
        max_width_px: u32,
        max_height_px: u32,
    },
    #[error("encoder setting {field} = {value} is out of range ({expected})")]
    Setting {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
}

/// Decodes Annex-B access units into BGR frames; see the module doc.
pub struct H264Decoder {
    decoder: Decoder,
    max_width_px: u32,
    max_height_px: u32,
    concealed_frames: u64,
}

impl std::fmt::Debug for H264Decoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Decoder")
            .field("max_width_px", &self.max_width_px)
            .field("max_height_px", &self.max_height_px)
            .finish_non_exhaustive()
    }
}

impl H264Decoder {
    /// A decoder whose output is at most `max_width_px × max_height_px`.
    pub fn new(max_width_px: u32, max_height_px: u32) -> Result<Self, CodecError> {
        if max_width_px == 0 || max_height_px == 0 {
            return Err(CodecError::OutputSize {
                max_width_px,
                max_height_px,
            });
        }
        let mut decoder =
            Decoder::with_api_config(OpenH264API::from_source(), DecoderConfig::new()).map_err(
                |e| CodecError::Init {
                    reason: e.to_string(),
                },
            )?;
        let mut idc: ERROR_CON_IDC = ERROR_CON_SLICE_COPY_CROSS_IDR;
        // SAFETY: SetOption(ERROR_CON_IDC) reads one int through the
        // pointer, which points at `idc` for the whole call; error
        // concealment is a documented option, not one the crate relies on.
        let status = unsafe {
            decoder
                .raw_api()
                .set_option(DECODER_OPTION_ERROR_CON_IDC, (&raw mut idc).cast())
        };
        if status != 0 {
            return Err(CodecError::Init {
                reason: format!("enabling error concealment returned {status}"),
            });
        }
        Ok(Self {
            decoder,
            max_width_px,
            max_height_px,
            concealed_frames: 0,
        })
    }

    /// A decoder for the Bebop 2 stream, 856×480.
    pub fn bebop() -> Result<Self, CodecError> {
        Self::new(BEBOP_WIDTH_PX, BEBOP_HEIGHT_PX)
    }

    /// Pictures that came out with errors concealed (a lost slice in them or
    /// in a picture they reference).
    pub fn concealed_frames(&self) -> u64 {
        self.concealed_frames
    }

    /// Decodes one access unit; the frame gets `capture_ns` as its time.
    pub fn decode(
        &mut self,
        annex_b: &[u8],
        capture_ns: u64,
    ) -> Result<Option<CameraFrame>, CodecError> {
        let len = i32::try_from(annex_b.len()).map_err(|_| CodecError::Decode {
            reason: format!("access unit of {} bytes is over 2 GiB", annex_b.len()),
        })?;
        let mut planes = [std::ptr::null_mut::<u8>(); 3];
        let mut info = SBufferInfo::default();
        // SAFETY: the source pointer and length describe `annex_b`, which
        // outlives the call; `planes` and `info` are the out-parameters
        // DecodeFrameNoDelay fills. This is the call the crate's own
        // `decode` makes.
        let state = unsafe {
            self.decoder.raw_api().decode_frame_no_delay(
                annex_b.as_ptr(),
                len,
                planes.as_mut_ptr(),
                &raw mut info,
            )
        };
        if info.iBufferStatus != 1 || planes.iter().any(|p| p.is_null()) {
            // `dsDataErrorConcealed` alone: the decoder took the damaged
            // picture in and concealed it, and holds it back like a
            // picture that lost slices; the pictures after it decode.
            // (Refusing it sent the receiver to wait for an IDR, and under
            // 20 % loss an IDR of ~20 slices is itself almost never intact:
            // 123 of 453 frames decoded in tests/bebop_run.rs.)
            return if state == 0 || state == dsDataErrorConcealed {
                Ok(None)
            } else {
                Err(CodecError::Decode {
                    reason: format!("decoding state {state:#x}, no picture"),
                })
            };
        }
        // SAFETY: with iBufferStatus 1 the union holds the system-memory
        // buffer description (the only output mode this decoder has).
        let picture = unsafe { info.UsrData.sSystemBuffer };
        let (Ok(width), Ok(height), Ok(stride_y), Ok(stride_uv)) = (
            usize::try_from(picture.iWidth),
            usize::try_from(picture.iHeight),
            usize::try_from(picture.iStride[0]),
            usize::try_from(picture.iStride[1]),
        ) else {
            return Err(CodecError::Decode {
                reason: format!(
                    "picture {} × {} with strides {:?}",
                    picture.iWidth, picture.iHeight, picture.iStride
                ),
            });
        };
        if width == 0 || height == 0 || stride_y < width || stride_uv < width.div_ceil(2) {
            return Err(CodecError::Decode {
                reason: format!("picture {width} × {height} with strides {stride_y}, {stride_uv}"),
            });
        }
        // SAFETY: OpenH264 hands out I420 planes of height × stride (Y) and
        // ⌈height/2⌉ × stride (U, V) bytes that stay valid until the next
        // decode call; they are copied out before this function returns.
        let (y, u, v) = unsafe {
            let chroma_len = height.div_ceil(2) * stride_uv;
            (
                std::slice::from_raw_parts(planes[0], height * stride_y),
                std::slice::from_raw_parts(planes[1], chroma_len),
                std::slice::from_raw_parts(planes[2], chroma_len),
            )
        };
        if state != 0 {
            self.concealed_frames += 1;
        }
        let out_width = width.min(self.max_width_px as usize);
        let out_height = height.min(self.max_height_px as usize);
        let mut bgr = vec![0u8; out_width * out_height * 3];
        for (row, out) in bgr.chunks_exact_mut(out_width * 3).enumerate() {
            let y_row = &y[row * stride_y..][..out_width];
            let u_row = &u[row / 2 * stride_uv..];
            let v_row = &v[row / 2 * stride_uv..];
            for (x, px) in out.chunks_exact_mut(3).enumerate() {
                px.copy_from_slice(&bgr_from_yuv(y_row[x], u_row[x / 2], v_row[x / 2]));
            }
        }
        // Both sides are ≤ the u32 maxima they were clamped to.
        Ok(Some(CameraFrame {
            t_ns: capture_ns,
            width_px: out_width as u32,
            height_px: out_height as u32,
            bgr,
        }))
    }
}

/// Limited-range BT.601 YCbCr to BGR, in 8.8 fixed point: the matrix
/// OpenH264's encoder and the `openh264` crate's converters use (1.164,
/// 1.596, −0.392, −0.813, 2.017).
fn bgr_from_yuv(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 298 * (i32::from(y) - 16) + 128;
    let d = i32::from(u) - 128;
    let e = i32::from(v) - 128;
    // clamp keeps each value in 0..=255, so the casts are lossless.
    let channel = |value: i32| (value >> 8).clamp(0, 255) as u8;
    [
        channel(c + 516 * d),
        channel(c - 100 * d - 208 * e),
        channel(c + 409 * e),
    ]
}

/// Encoder settings for the emulator's stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderSettings {
    /// Target bit rate, bit/s (the Bebop 2 streams about 2–3 Mbit/s).
    pub bitrate_bps: u32,
    /// Frame rate the rate control plans for, Hz.
    pub frame_rate_hz: f32,
    /// An IDR (with SPS and PPS) every this many frames; it ends whatever
    /// a loss broke.
    pub idr_interval_frames: u32,
    /// Cut each picture into slices (NAL units) of at most about this many
    /// bytes; `None` for one slice per picture. Below the RTP payload size,
    /// a lost datagram costs one slice.
    pub max_slice_bytes: Option<u32>,
}

impl Default for EncoderSettings {
    fn default() -> Self {
        Self {
            bitrate_bps: 2_500_000,
            frame_rate_hz: 30.0,
            idr_interval_frames: 30,
            max_slice_bytes: Some(DEFAULT_MAX_SLICE_BYTES),
        }
    }
}

/// The default slice size limit: with the NAL header and OpenH264's margin
/// it stays under the 1400-byte RTP payload.
pub const DEFAULT_MAX_SLICE_BYTES: u32 = 1200;

impl EncoderSettings {
    fn validate(&self) -> Result<(), CodecError> {
        if !(10_000..=50_000_000).contains(&self.bitrate_bps) {
            return Err(CodecError::Setting {
                field: "bitrate_bps",
                value: f64::from(self.bitrate_bps),
                expected: "10000..=50000000",
            });
        }
        if !(self.frame_rate_hz.is_finite() && (1.0..=120.0).contains(&self.frame_rate_hz)) {
            return Err(CodecError::Setting {
                field: "frame_rate_hz",
                value: f64::from(self.frame_rate_hz),
                expected: "finite, 1..=120",
            });
        }
        if self.idr_interval_frames == 0 {
            return Err(CodecError::Setting {
                field: "idr_interval_frames",
                value: 0.0,
                expected: ">= 1",
            });
        }
        // OpenH264 refuses to encode with limits of 400 bytes and below
        // (measured at 256×192 and 856×480); 500 works.
        if let Some(bytes) = self.max_slice_bytes
            && !(500..=65_000).contains(&bytes)
        {
            return Err(CodecError::Setting {
                field: "max_slice_bytes",
                value: f64::from(bytes),
                expected: "500..=65000",
            });
        }
        Ok(())
    }
}

/// One encoded picture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedPicture {
    /// NAL units without start codes, in decoding order.
    pub nal_units: Vec<Vec<u8>>,
    pub is_idr: bool,
}

/// Encodes BGR frames to H.264; see the module doc.
pub struct H264Encoder {
    encoder: Encoder,
    yuv: Option<YUVBuffer>,
    force_idr: bool,
}

impl std::fmt::Debug for H264Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("H264Encoder").finish_non_exhaustive()
    }
}

impl H264Encoder {
    pub fn new(settings: EncoderSettings) -> Result<Self, CodecError> {
        settings.validate()?;
        let mut config = EncoderConfig::new()
            .usage_type(UsageType::CameraVideoRealTime)
            .rate_control_mode(RateControlMode::Bitrate)
            .bitrate(BitRate::from_bps(settings.bitrate_bps))
            .max_frame_rate(FrameRate::from_hz(settings.frame_rate_hz))
            .intra_frame_period(IntraFramePeriod::from_num_frames(
                settings.idr_interval_frames,
            ))
            // A skipped frame would leave a gap in the stream for nothing.
            .skip_frames(false);
        if let Some(bytes) = settings.max_slice_bytes {
            config = config.max_slice_len(bytes);
        }
        let encoder =
            Encoder::with_api_config(OpenH264API::from_source(), config).map_err(|e| {
                CodecError::Init {
                    reason: e.to_string(),
                }
            })?;
        Ok(Self {
            encoder,
            yuv: None,
            force_idr: false,
        })
    }

    /// Makes the next picture an IDR (e.g. when a receiver joins).
    pub fn force_idr(&mut self) {
        self.force_idr = true;
    }

    pub fn encode(&mut self, frame: &CameraFrame) -> Result<EncodedPicture, CodecError> {
        let (width_px, height_px) = (frame.width_px, frame.height_px);
        let long = width_px.max(height_px);
        let short = width_px.min(height_px);
        if short == 0
            || long > MAX_LONG_SIDE_PX
            || short > MAX_SHORT_SIDE_PX
            || width_px % 2 != 0
            || height_px % 2 != 0
        {
            return Err(CodecError::FrameSize {
                width_px,
                height_px,
            });
        }
        let expected_bytes = u64::from(width_px) * u64::from(height_px) * 3;
        if frame.bgr.len() as u64 != expected_bytes {
            return Err(CodecError::FrameBytes {
                expected_bytes,
                actual_bytes: frame.bgr.len() as u64,
            });
        }
        let dims = (width_px as usize, height_px as usize);
        let yuv = match &mut self.yuv {
            Some(yuv) if yuv.dimensions() == dims => yuv,
            slot => slot.insert(YUVBuffer::new(dims.0, dims.1)),
        };
        // Both sides are even and the buffer is w × h × 3, checked above,
        // which is all read_rgb asserts.
        yuv.read_rgb(BgrSliceU8::new(&frame.bgr, dims));
        if self.force_idr {
            self.encoder.force_intra_frame();
            self.force_idr = false;
        }
        let bitstream = self.encoder.encode(&*yuv).map_err(|e| CodecError::Encode {
            reason: e.to_string(),
        })?;
        let is_idr = bitstream.frame_type() == FrameType::IDR;
        let annex_b = bitstream.to_vec();
        Ok(EncodedPicture {
            nal_units: annex_b_nal_units(&annex_b)
                .into_iter()
                .map(<[u8]>::to_vec)
                .collect(),
            is_idr,
        })
    }
}

/// A moving test picture (gradient, a bar, a disc, fine stripes) for the
/// emulator when it has nothing to render, the benches and the tests.
/// Picture `index` moves everything by a few pixels; `t_ns` is its time.
pub fn test_pattern(width_px: u32, height_px: u32, index: u32, t_ns: u64) -> CameraFrame {
    let (w, h) = (width_px as usize, height_px as usize);
    let shift = index as usize * 4;
    let (disc_x, disc_y) = ((shift * 3) % w.max(1), h / 2);
    let radius2 = (h / 6).pow(2);
    let mut bgr = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let mut px = [
                (x * 255 / w.max(1)) as u8,
                (y * 255 / h.max(1)) as u8,
                ((x + y + shift) % 256) as u8 / 2 + 64,
            ];
            if (x + shift) % w.max(1) < w / 8 {
                px = [40, 200, 230];
            }
            let (dx, dy) = (x.abs_diff(disc_x), y.abs_diff(disc_y));
            if dx * dx + dy * dy < radius2 {
                px = [220, 60, 30];
            }
            if y > h * 7 / 8 && (x / 4) % 2 == 0 {
                px = [250, 250, 250];
            }
            bgr.extend_from_slice(&px);
        }
    }
    CameraFrame {
        t_ns,
        width_px,
        height_px,
        bgr,
    }
}

#[cfg(test)]
#[path = "h264_tests.rs"]
pub(crate) mod tests;
