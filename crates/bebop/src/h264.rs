//! H.264 in process with Cisco's OpenH264 (the `openh264` crate builds it
//! from source with cc; no system package, no subprocess).
//!
//! Contract:
//! - [`H264Decoder::decode`] takes one access unit in Annex-B form (as
//!   [`crate::rtp::Depacketizer`] emits it) and returns the picture as an
//!   8-bit BGR [`CameraFrame`] stamped with the capture time the caller
//!   passes. The decoder applies the SPS frame cropping itself; a picture
//!   still larger than the configured size (856×480 for the Bebop 2, whose
//!   coded picture is 864 wide, docs/bebop-wire.md §4.1) is cut to its top-left
//!   part, which is where SPS cropping keeps the picture. An access unit
//!   with no picture (parameter sets only) returns `Ok(None)`.
//!   [`H264Decoder::decode_access_unit`] does the same and also says how
//!   much of the picture is concealment.
//! - Error concealment is on (OpenH264's slice copy with motion vectors
//!   from the neighbours, across IDRs). Every access unit that holds a
//!   slice gives its picture at once, whatever slices it lost: the missing
//!   macroblocks are filled from the previous picture. Each
//!   [`DecodedPicture`] says how much of it that is: `concealed_fraction`
//!   (its own lost slices, from `first_mb_in_slice` of the slices that came
//!   and where the RTP gaps fell, see [`concealed_spans`]; exactly 0 when
//!   nothing of it was lost) and `damaged_fraction` (the same, plus what
//!   its intact P macroblocks inherit from concealed ones since the last
//!   IDR). Pictures that OpenH264 reports concealed, here or in a
//!   reference, count in [`H264Decoder::concealed_frames`]. Input that
//!   yields no picture with a state other than 0 or `dsDataErrorConcealed`
//!   is [`CodecError::Decode`], never a panic. (The `openh264` crate's own
//!   `decode` turns every non-zero decoding state into an error, and its
//!   `DecodeFrameNoDelay` call holds back every picture that lost a slice;
//!   this module calls `DecodeFrame2` itself with an access unit delimiter
//!   after the picture, see [`H264Decoder::decode_picture`].)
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
    DECODER_OPTION_ERROR_CON_IDC, ERROR_CON_IDC, ERROR_CON_SLICE_MV_COPY_CROSS_IDR, SBufferInfo,
    dsDataErrorConcealed,
};
use skyframe_msgs::DamagedMacroblocks;
use skyframe_msgs::link::CameraFrame;
use thiserror::Error;

use crate::rtp::{AccessUnit, START_CODE, annex_b_nal_units, nal_type};

/// The Bebop 2 stream's picture size after cropping (docs/bebop-wire.md §4.1).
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

/// An access unit delimiter (H.264 §7.3.2.4, any primary picture type):
/// appended to every access unit so that OpenH264 finishes the picture in
/// the same call, concealing what it lacks (see
/// [`H264Decoder::decode_picture`]).
const ACCESS_UNIT_DELIMITER: [u8; 2] = [nal_type::AUD, 0xf0];

/// A macroblock is 16×16 luma pixels.
const MB_SIDE_PX: usize = 16;

/// What the transport lost around an access unit's NAL units, as
/// [`AccessUnit::lost_before_nal`] and [`AccessUnit::lost_after_last_nal`]
/// tell it: one count per NAL unit of the Annex-B input, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TransportLosses<'a> {
    pub lost_before_nal: &'a [u32],
    pub lost_after_last_nal: u32,
}

impl<'a> TransportLosses<'a> {
    /// Nothing known to be lost, whatever the NAL units.
    pub const NONE: TransportLosses<'static> = TransportLosses {
        lost_before_nal: &[],
        lost_after_last_nal: 0,
    };

    pub fn of(access_unit: &'a AccessUnit) -> Self {
        Self {
            lost_before_nal: &access_unit.lost_before_nal,
            lost_after_last_nal: access_unit.lost_after_last_nal,
        }
    }
}

/// One decoded picture and how much of it is concealment.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedPicture {
    pub frame: CameraFrame,
    /// Share of this picture's macroblocks whose slices were lost in
    /// transit and that OpenH264 filled in (moved by its neighbours' motion
    /// from the previous picture), in 0..=1; exactly 0 when every slice
    /// arrived. An estimate where a kept slice and lost ones share a
    /// stretch of macroblocks (see [`concealed_spans`]).
    pub concealed_fraction: f32,
    /// Share of macroblocks concealed here or, where this picture's
    /// slices arrived, in the pictures it is predicted from back to the
    /// last IDR: a P macroblock predicted from a concealed one carries the
    /// error on. In 0..=1 and never below `concealed_fraction`. Position
    /// for position: the motion that moves damage around is not followed.
    pub damaged_fraction: f32,
    /// OpenH264 reported concealment in this picture or in one it is
    /// predicted from (until an IDR that lost nothing).
    pub error_concealed: bool,
}

/// Decodes Annex-B access units into BGR frames; see the module doc.
pub struct H264Decoder {
    decoder: Decoder,
    max_width_px: u32,
    max_height_px: u32,
    concealed_frames: u64,
    /// The access unit with the delimiter appended, reused between calls.
    input: Vec<u8>,
    /// Per macroblock of the last picture: concealed there or in what it
    /// was predicted from (see [`DecodedPicture::damaged_fraction`]).
    damaged: Vec<bool>,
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
        let mut idc: ERROR_CON_IDC = ERROR_CON_SLICE_MV_COPY_CROSS_IDR;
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
            input: Vec::new(),
            damaged: Vec::new(),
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
    /// Nothing is known to be lost (see [`Self::decode_picture`]).
    pub fn decode(
        &mut self,
        annex_b: &[u8],
        capture_ns: u64,
    ) -> Result<Option<CameraFrame>, CodecError> {
        Ok(self
            .decode_picture(annex_b, TransportLosses::NONE, capture_ns)?
            .map(|picture| picture.frame))
    }

    /// Decodes an access unit from [`crate::rtp::Depacketizer`], with its
    /// losses.
    pub fn decode_access_unit(
        &mut self,
        access_unit: &AccessUnit,
        capture_ns: u64,
    ) -> Result<Option<DecodedPicture>, CodecError> {
        self.decode_picture(
            &access_unit.annex_b,
            TransportLosses::of(access_unit),
            capture_ns,
        )
    }

    /// Decodes one access unit, whatever slices of it arrived, and tags
    /// the picture with the share of it that `losses` say was concealed.
    pub fn decode_picture(
        &mut self,
        annex_b: &[u8],
        losses: TransportLosses<'_>,
        capture_ns: u64,
    ) -> Result<Option<DecodedPicture>, CodecError> {
        // The delimiter ends the picture inside this call: OpenH264 then
        // conceals the slices it lacks and outputs it. DecodeFrameNoDelay
        // does not: its flush call finds the picture incomplete and keeps
        // it back, to conceal it when the next picture starts, and then
        // wipes that output with its own (welsDecoderExt.cpp,
        // DecodeFrameNoDelay and DecodeFrameConstruction's "no-delay
        // decoding, wait for new slice"). At 20 % datagram loss that held
        // back four pictures in five.
        self.input.clear();
        self.input.extend_from_slice(annex_b);
        self.input.extend_from_slice(&START_CODE);
        self.input.extend_from_slice(&ACCESS_UNIT_DELIMITER);
        let len = i32::try_from(self.input.len()).map_err(|_| CodecError::Decode {
            reason: format!("access unit of {} bytes is over 2 GiB", annex_b.len()),
        })?;
        let mut planes = [std::ptr::null_mut::<u8>(); 3];
        let mut info = SBufferInfo::default();
        // SAFETY: the source pointer and length describe `self.input`,
        // which is not touched until the call returns; `planes` and `info`
        // are the out-parameters DecodeFrame2 fills.
        let state = unsafe {
            self.decoder.raw_api().decode_frame2(
                self.input.as_ptr(),
                len,
                planes.as_mut_ptr(),
                &raw mut info,
            )
        };
        if info.iBufferStatus != 1 || planes.iter().any(|p| p.is_null()) {
            // No picture: parameter sets alone (state 0), or a picture
            // OpenH264 took in and concealed without output
            // (`dsDataErrorConcealed` alone). Refusing the latter sent the
            // receiver to wait for an IDR, which under 20 % loss is itself
            // rarely intact.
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
        // The cropping OpenH264 applied is under a macroblock a side.
        let total_mbs = width.div_ceil(MB_SIDE_PX) * height.div_ceil(MB_SIDE_PX);
        let nal_units = annex_b_nal_units(annex_b);
        let concealed = spans_of(&nal_units, losses, total_mbs as u64);
        let is_idr = nal_units
            .iter()
            .any(|nal| nal[0] & 0x1f == nal_type::IDR_SLICE);
        if is_idr || self.damaged.len() != total_mbs {
            // An IDR's slices that arrived reference nothing before it.
            self.damaged.clear();
            self.damaged.resize(total_mbs, false);
        }
        let mut concealed_mbs = 0;
        for span in &concealed {
            // Spans lie within 0..total_mbs (a usize).
            self.damaged[span.start as usize..span.end as usize].fill(true);
            concealed_mbs += span.end - span.start;
        }
        let damaged_count = self.damaged.iter().filter(|&&d| d).count();
        let mbs_per_row = width.div_ceil(MB_SIDE_PX).max(1);
        let mut damaged_mbs = DamagedMacroblocks::default();
        for (mb, _) in self.damaged.iter().enumerate().filter(|(_, d)| **d) {
            damaged_mbs.mark(mb / mbs_per_row, mb % mbs_per_row);
        }
        // Both sides are ≤ the u32 maxima they were clamped to.
        Ok(Some(DecodedPicture {
            frame: CameraFrame {
                t_ns: capture_ns,
                width_px: out_width as u32,
                height_px: out_height as u32,
                bgr,
                damaged_mbs,
            },
            concealed_fraction: (concealed_mbs as f64 / total_mbs as f64) as f32,
            damaged_fraction: (damaged_count as f64 / total_mbs as f64) as f32,
            error_concealed: state != 0,
        }))
    }
}

/// The macroblocks of a picture of `total_mbs` that its lost slices held,
/// as sorted, disjoint ranges of macroblock addresses, from the slices
/// that arrived in `annex_b` (each one's `first_mb_in_slice`) and where
/// `losses` put the gaps:
/// - before the first slice that arrived, every macroblock is missing;
/// - between two slices with no loss in between, none is;
/// - between a slice and the next one (or the picture's end) with `k`
///   packets lost in between, the stretch is shared by the kept slice and
///   up to `k` lost ones, whose sizes are unknown. The estimate gives each
///   an equal share (OpenH264 cuts slices by bytes, so they are alike in
///   size, not in macroblocks): the kept slice keeps the first
///   ⌈stretch/(k+1)⌉ macroblocks, at least its own first one, and the rest
///   counts as missing.
///
/// Slices are taken in macroblock order. When `losses` is not
/// [`TransportLosses::NONE`] and does not have one entry per NAL unit
/// (input that split differently from how it was assembled), a loss is
/// assumed before every NAL unit and after the last.
/// Nothing is missing when nothing was lost and the first slice starts at
/// macroblock 0; everything is when no slice header parses.
pub fn concealed_spans(
    annex_b: &[u8],
    losses: TransportLosses<'_>,
    total_mbs: u64,
) -> Vec<std::ops::Range<u64>> {
    spans_of(&annex_b_nal_units(annex_b), losses, total_mbs)
}

/// [`concealed_spans`] of an access unit already split into NAL units.
fn spans_of(
    nal_units: &[&[u8]],
    losses: TransportLosses<'_>,
    total_mbs: u64,
) -> Vec<std::ops::Range<u64>> {
    let aligned =
        losses == TransportLosses::NONE || losses.lost_before_nal.len() == nal_units.len();
    let mut slices: Vec<(u64, u32)> = Vec::new();
    let mut lost = 0u32;
    for (k, nal) in nal_units.iter().enumerate() {
        let before = match losses.lost_before_nal.get(k) {
            Some(&count) if aligned => count,
            _ => u32::from(!aligned),
        };
        lost = lost.saturating_add(before);
        let kind = nal[0] & 0x1f;
        if !(nal_type::NON_IDR_SLICE..=nal_type::IDR_SLICE).contains(&kind) {
            continue;
        }
        // A slice whose header does not parse is left out, like a lost one.
        if let Some(first_mb) = first_mb_in_slice(nal) {
            slices.push((u64::from(first_mb).min(total_mbs), lost));
            lost = 0;
        }
    }
    let after = if aligned {
        losses.lost_after_last_nal
    } else {
        1
    };
    slices.push((total_mbs, lost.saturating_add(after)));
    slices.sort_by_key(|&(first_mb, _)| first_mb);
    let mut spans = Vec::new();
    let mut push = |span: std::ops::Range<u64>| {
        if !span.is_empty() {
            spans.push(span);
        }
    };
    // The picture's end closes the last stretch, with the losses after it.
    push(0..slices[0].0);
    for pair in slices.windows(2) {
        let ((start, _), (end, lost)) = (pair[0], pair[1]);
        if lost > 0 {
            let kept = (end - start).div_ceil(u64::from(lost) + 1);
            push(start + kept..end);
        }
    }
    spans
}

/// `first_mb_in_slice`, the first field of a slice header (H.264 §7.3.3),
/// from a slice NAL unit (header byte first), or `None` if it is cut off
/// or over 2³² − 2.
pub fn first_mb_in_slice(nal: &[u8]) -> Option<u32> {
    // The RBSP after the NAL header byte, emulation prevention removed
    // (§7.4.1: a 0x03 after two zero bytes is not data).
    let mut zeros = 0;
    let rbsp = nal.iter().skip(1).filter(move |&&byte| {
        let keep = !(zeros >= 2 && byte == 3);
        zeros = if byte == 0 && keep { zeros + 1 } else { 0 };
        keep
    });
    let mut bits = rbsp.flat_map(|&byte| (0..8).rev().map(move |k| (byte >> k) & 1));
    // ue(v) (§9.1): n leading zeros, a one, then n bits; value 2^n − 1 + bits.
    let mut leading = 0u32;
    while bits.next()? == 0 {
        leading += 1;
        if leading > 31 {
            return None;
        }
    }
    let mut suffix = 0u64;
    for _ in 0..leading {
        suffix = suffix << 1 | u64::from(bits.next()?);
    }
    u32::try_from((1u64 << leading) - 1 + suffix).ok()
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
        damaged_mbs: DamagedMacroblocks::default(),
    }
}

#[cfg(test)]
#[path = "h264_tests.rs"]
pub(crate) mod tests;
