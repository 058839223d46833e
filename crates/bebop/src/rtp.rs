//! RTP (RFC 3550) carrying H.264 (RFC 6184, packetization mode 1), pure: no
//! sockets, no clock.
//!
//! Contract (docs/bebop-wire.md §4.1):
//! - [`RtpPacket::parse`] reads one datagram: version 2, CSRC list and the
//!   header extension (X bit) skipped, padding (P bit) removed. Any datagram,
//!   however malformed, yields a typed [`RtpError`], never a panic.
//! - [`Depacketizer`] turns packets into H.264 access units in Annex-B form
//!   (each NAL unit behind a `00 00 00 01` start code), ready for a decoder.
//!   It reads single NAL unit packets (types 1–23), STAP-A (24) and FU-A
//!   (28); STAP-B, MTAP and FU-B belong to the interleaved mode the Bebop
//!   does not use and are refused. An access unit ends at the packet whose
//!   marker bit is set, or, if that packet never came, where the RTP
//!   timestamp changes.
//! - **Loss policy.** Sequence numbers are tracked per stream (SSRC). A
//!   packet that arrives up to [`MAX_MISORDER`] behind the expected number is
//!   a duplicate or came too late and is dropped; any other jump forward is
//!   a loss. An access unit that lost a packet is dropped whole (a decoder
//!   fed half a picture shows garbage); after a gap both the access unit in
//!   progress and the one the next packet belongs to count as damaged, since
//!   the lost packets may have begun it. What follows is set by
//!   [`GapPolicy`]: `WaitForIdr` (the default) drops every further picture
//!   until an IDR picture restarts the reference chain, which the emulator
//!   sends every second; `DropAccessUnit` feeds the next pictures to the
//!   decoder anyway, for streams that refresh with intra slices instead of
//!   IDRs; `KeepIntactSlices` drops only the NAL units that lost a packet
//!   and passes the rest of the picture on (marked `is_partial`, with the
//!   packets lost before each NAL unit kept and after the last one in
//!   `lost_before_nal` and `lost_after_last_nal`), for a decoder that
//!   conceals missing slices and a stream cut in slices of one datagram
//!   each (the emulator's). Access units with only parameter sets (SPS, PPS, SEI) are always
//!   passed on, and the stream starts in the waiting state (nothing decodes
//!   before the first IDR). The access unit in which a stream is first
//!   heard (or restarts: new SSRC, sequence jump backwards) is kept only if
//!   it begins with an access unit delimiter or an SPS, which H.264
//!   §7.4.1.2.3 puts first: its earlier packets may have been sent before we
//!   listened.
//! - **Capture time.** RTP timestamps (90 kHz, wrapping every 13.3 h) are
//!   unwrapped to 64 bits. [`CaptureClock`] maps them onto the caller's clock
//!   as `media time + offset`, where the offset is the smallest
//!   `arrival − media time` seen (the fastest picture's transit defines
//!   zero), allowed to creep up by [`CaptureClock::DRIFT_PPM`] so that clock
//!   drift between drone and controller is followed. A capture time is never
//!   later than its picture's first datagram arrived. The estimate cannot see
//!   the drone's encode time or the fastest transit, so an age computed from
//!   it is a lower bound of the true age — unless the stream's shortest
//!   capture-to-arrival latency is known: [`CaptureClock::with_min_latency_ns`]
//!   takes the fastest picture as that late, not as captured on arrival.
//! - [`Packetizer`] is the sender side (the emulator): NAL units that fit
//!   in the payload size are sent as single NAL packets, runs of small ones
//!   (SPS + PPS) aggregated into STAP-A, larger ones split into FU-A
//!   fragments; the last packet of each access unit carries the marker bit.

use thiserror::Error;

/// RTP header length without CSRCs and extension.
pub const HEADER_LEN: usize = 12;
/// RTP clock rate for video (RFC 6184 §8.2.1), Hz.
pub const CLOCK_RATE_HZ: u64 = 90_000;
/// Dynamic payload type the Bebop 2 uses (docs/bebop-wire.md §4.1).
pub const PAYLOAD_TYPE_H264: u8 = 96;
/// The Bebop 2's sender SSRC, "ARSS" (docs/bebop-wire.md §4.1).
pub const BEBOP_SSRC: u32 = 0x4152_5353;
/// Default RTP payload size limit: below a 1500-byte Ethernet MTU after the
/// IP, UDP and RTP headers.
pub const DEFAULT_MAX_PAYLOAD_LEN: usize = 1400;
/// Packets at most this many sequence numbers behind the expected one are
/// late or duplicate and dropped; further back counts as a restart (RFC 3550
/// appendix A.1 uses the same bound).
pub const MAX_MISORDER: u16 = 100;

/// The Annex-B start code put before every NAL unit of an access unit.
pub const START_CODE: [u8; 4] = [0, 0, 0, 1];

/// NAL unit types used here (H.264 Table 7-1, RFC 6184 Table 1).
pub mod nal_type {
    pub const NON_IDR_SLICE: u8 = 1;
    pub const IDR_SLICE: u8 = 5;
    pub const SEI: u8 = 6;
    pub const SPS: u8 = 7;
    pub const PPS: u8 = 8;
    pub const AUD: u8 = 9;
    pub const STAP_A: u8 = 24;
    pub const STAP_B: u8 = 25;
    pub const MTAP16: u8 = 26;
    pub const MTAP24: u8 = 27;
    pub const FU_A: u8 = 28;
    pub const FU_B: u8 = 29;
}

/// Why a datagram or its H.264 payload was refused.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum RtpError {
    #[error("RTP datagram of {len} bytes is shorter than the {HEADER_LEN}-byte header")]
    TooShort { len: usize },
    #[error("RTP version field is {version}, expected 2")]
    Version { version: u8 },
    #[error("RTP CSRC list of {csrc_count} entries runs past the {len}-byte datagram")]
    CsrcTruncated { csrc_count: u8, len: usize },
    #[error("RTP header extension runs past the {len}-byte datagram")]
    ExtensionTruncated { len: usize },
    #[error("RTP padding count {padding} exceeds the {available}-byte payload")]
    Padding { padding: u8, available: usize },
    #[error("RTP payload is empty")]
    EmptyPayload,
    #[error("H.264 NAL unit type {nal_type} is not allowed in packetization mode 1")]
    UnsupportedNalType { nal_type: u8 },
    #[error("STAP-A aggregation unit size {size} at offset {offset} runs past the payload")]
    StapTruncated { offset: usize, size: usize },
    #[error("STAP-A aggregation unit at offset {offset} is empty")]
    StapEmptyUnit { offset: usize },
    #[error("FU-A payload of {len} bytes has no FU header")]
    FuTruncated { len: usize },
    #[error("FU-A fragment header has both start and end bits set")]
    FuStartAndEnd,
    #[error("FU-A fragment without its start fragment")]
    FuWithoutStart,
    #[error("FU-A fragment of type {nal_type} continues a fragment of type {expected}")]
    FuTypeMismatch { nal_type: u8, expected: u8 },
}

/// One parsed RTP packet, borrowing the datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtpPacket<'a> {
    pub marker: bool,
    pub payload_type: u8,
    pub sequence: u16,
    pub timestamp: u32,
    pub ssrc: u32,
    /// The payload without CSRCs, extension and padding.
    pub payload: &'a [u8],
}

impl<'a> RtpPacket<'a> {
    /// Parses one datagram (RFC 3550 §5.1).
    pub fn parse(datagram: &'a [u8]) -> Result<Self, RtpError> {
        let len = datagram.len();
        let Some(header) = datagram.first_chunk::<HEADER_LEN>() else {
            return Err(RtpError::TooShort { len });
        };
        let version = header[0] >> 6;
        if version != 2 {
            return Err(RtpError::Version { version });
        }
        let has_padding = header[0] & 0x20 != 0;
        let has_extension = header[0] & 0x10 != 0;
        let csrc_count = header[0] & 0x0f;
        let mut offset = HEADER_LEN + 4 * usize::from(csrc_count);
        if offset > len {
            return Err(RtpError::CsrcTruncated { csrc_count, len });
        }
        if has_extension {
            // 16-bit profile, 16-bit length in 32-bit words, then the words.
            let Some(ext) = datagram.get(offset..offset + 4) else {
                return Err(RtpError::ExtensionTruncated { len });
            };
            let words = usize::from(u16::from_be_bytes([ext[2], ext[3]]));
            offset += 4 + 4 * words;
            if offset > len {
                return Err(RtpError::ExtensionTruncated { len });
            }
        }
        let mut end = len;
        if has_padding {
            // The last byte counts the padding bytes, itself included.
            let padding = datagram[len - 1];
            let available = len - offset;
            if padding == 0 || usize::from(padding) > available {
                return Err(RtpError::Padding { padding, available });
            }
            end -= usize::from(padding);
        }
        let payload = &datagram[offset..end];
        if payload.is_empty() {
            return Err(RtpError::EmptyPayload);
        }
        Ok(Self {
            marker: header[1] & 0x80 != 0,
            payload_type: header[1] & 0x7f,
            sequence: u16::from_be_bytes([header[2], header[3]]),
            timestamp: u32::from_be_bytes([header[4], header[5], header[6], header[7]]),
            ssrc: u32::from_be_bytes([header[8], header[9], header[10], header[11]]),
            payload,
        })
    }
}

/// Appends a 12-byte RTP header (no CSRC, no extension, no padding).
pub fn write_header(
    out: &mut Vec<u8>,
    marker: bool,
    payload_type: u8,
    sequence: u16,
    timestamp: u32,
    ssrc: u32,
) {
    out.push(0x80);
    out.push(u8::from(marker) << 7 | (payload_type & 0x7f));
    out.extend_from_slice(&sequence.to_be_bytes());
    out.extend_from_slice(&timestamp.to_be_bytes());
    out.extend_from_slice(&ssrc.to_be_bytes());
}

/// What the depacketizer does after a lost packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum GapPolicy {
    /// Drop every picture until the next IDR picture.
    #[default]
    WaitForIdr,
    /// Drop only the damaged access unit and go on with the next one.
    DropAccessUnit,
    /// Drop only the NAL units that lost a packet and pass the rest of the
    /// picture on, for a decoder that conceals missing slices. Meant for
    /// streams cut in slices that fit one datagram each.
    KeepIntactSlices,
}

/// One complete H.264 access unit (one picture) in Annex-B form.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessUnit {
    /// The NAL units, each behind [`START_CODE`].
    pub annex_b: Vec<u8>,
    /// The RTP timestamp, unwrapped to 64 bits (90 kHz ticks).
    pub timestamp_90khz: u64,
    /// Holds an IDR slice (type 5): decoding can start here.
    pub is_idr: bool,
    /// NAL units of it were lost (only under `KeepIntactSlices`).
    pub is_partial: bool,
    /// Where it lost them, one entry per NAL unit of `annex_b` in order:
    /// the packets lost (and NAL units cut out) between that NAL unit and
    /// the one before it in this access unit; for the first, since the
    /// previous access unit's last packet. A count is an upper estimate of
    /// the NAL units missing there: a lost packet may have held a fragment
    /// or an aggregate. All zero unless `is_partial`.
    pub lost_before_nal: Vec<u32>,
    /// The same after the last NAL unit (its marker packet never came, or
    /// its last NAL unit was cut out). A gap between two access units that
    /// no marker closed counts in both, since either may have lost it.
    pub lost_after_last_nal: u32,
    /// Holds at least one slice (types 1–5); false for parameter sets alone.
    pub has_picture: bool,
    /// Caller's clock when the first and the last datagram of this access
    /// unit arrived, ns.
    pub first_arrival_ns: u64,
    pub last_arrival_ns: u64,
}

/// Counters of a [`Depacketizer`], all since it was created.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DepacketizerStats {
    /// Datagrams pushed.
    pub packets: u64,
    /// Datagrams that did not parse, or whose H.264 payload was refused.
    pub malformed: u64,
    /// Sequence numbers skipped (packets lost or still to come).
    pub lost_packets: u64,
    /// Packets dropped as duplicates or too late.
    pub late_or_duplicate: u64,
    /// Packets from an unexpected payload type, ignored.
    pub wrong_payload_type: u64,
    /// Sender restarts (new SSRC or a sequence jump backwards).
    pub restarts: u64,
    pub access_units: u64,
    /// Access units dropped because a packet of theirs was lost or refused.
    pub dropped_damaged: u64,
    /// Access units dropped while waiting for an IDR picture.
    pub dropped_waiting_idr: u64,
    /// The access unit a stream was first heard in, dropped because it did
    /// not begin with an access unit delimiter or an SPS.
    pub dropped_partial_start: u64,
    /// Under `KeepIntactSlices`: NAL units cut out because a packet of
    /// theirs was lost, and access units passed on with something missing.
    pub dropped_nal_units: u64,
    pub partial_access_units: u64,
}

/// Reassembles access units from RTP packets; see the module doc.
#[derive(Debug, Clone)]
pub struct Depacketizer {
    policy: GapPolicy,
    payload_type: u8,
    stream: Option<StreamState>,
    waiting_for_idr: bool,
    current: Option<Assembly>,
    stats: DepacketizerStats,
}

#[derive(Debug, Clone, Copy)]
struct StreamState {
    ssrc: u32,
    next_sequence: u16,
    last_timestamp: u32,
    last_timestamp_90khz: u64,
}

#[derive(Debug, Clone)]
struct Assembly {
    annex_b: Vec<u8>,
    timestamp: u32,
    timestamp_90khz: u64,
    damaged: bool,
    /// Under `KeepIntactSlices` damage drops only the NAL unit it hit.
    keep_intact: bool,
    /// Something was lost (under `keep_intact`, where that is not fatal).
    lost_parts: bool,
    dropped_nal_units: u64,
    /// Begun by the first packet heard from this stream: earlier packets of
    /// it may have been sent before we listened.
    unverified_start: bool,
    /// The type of each NAL unit in `annex_b`, in order.
    nal_types: Vec<u8>,
    /// Losses before each NAL unit, and those since the last one.
    lost_before_nal: Vec<u32>,
    pending_lost: u32,
    /// The type of the FU-A NAL unit being reassembled, if one is open, and
    /// where it starts in `annex_b` (its start code).
    open_fu: Option<u8>,
    open_fu_start: usize,
    first_arrival_ns: u64,
    last_arrival_ns: u64,
}

/// The result of pushing one datagram: the access units it finished, in
/// order (two when it both closed one that lacked its marker and carried a
/// whole marked one), and the reason it was refused, if it was.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Pushed {
    pub access_units: Vec<AccessUnit>,
    pub error: Option<RtpError>,
}

impl Depacketizer {
    /// A depacketizer for payload type `payload_type` (96 on the Bebop).
    pub fn new(policy: GapPolicy, payload_type: u8) -> Self {
        Self {
            policy,
            payload_type,
            stream: None,
            waiting_for_idr: true,
            current: None,
            stats: DepacketizerStats::default(),
        }
    }

    pub fn stats(&self) -> DepacketizerStats {
        self.stats
    }

    /// Whether pictures are being dropped until the next IDR.
    pub fn waiting_for_idr(&self) -> bool {
        self.waiting_for_idr
    }

    /// Drop pictures until the next IDR, e.g. after the consumer itself had
    /// to discard an access unit. Has no effect under `DropAccessUnit`.
    pub fn require_idr(&mut self) {
        if self.policy == GapPolicy::WaitForIdr {
            self.waiting_for_idr = true;
        }
    }

    /// Feeds one datagram that arrived at `arrival_ns` (caller's clock).
    pub fn push(&mut self, datagram: &[u8], arrival_ns: u64) -> Pushed {
        self.stats.packets += 1;
        let packet = match RtpPacket::parse(datagram) {
            Ok(packet) => packet,
            Err(error) => {
                // The sequence number it used will show up as a gap.
                self.stats.malformed += 1;
                return Pushed {
                    access_units: Vec::new(),
                    error: Some(error),
                };
            }
        };
        if packet.payload_type != self.payload_type {
            self.stats.wrong_payload_type += 1;
            return Pushed::default();
        }
        let (timestamp_90khz, lost, start) = match self.track_sequence(&packet) {
            Sequence::Drop => return Pushed::default(),
            Sequence::Start(ts) => (ts, 0, true),
            Sequence::InOrder(ts) => (ts, 0, false),
            Sequence::Gap(ts, lost) => (ts, lost, false),
        };
        let gap = lost > 0;
        let mut access_units = Vec::new();
        if gap && let Some(current) = &mut self.current {
            current.pending_lost = current.pending_lost.saturating_add(u32::from(lost));
            current.damage();
        }
        if let Some(current) = &self.current
            && current.timestamp != packet.timestamp
        {
            // The marker packet of the previous access unit never came.
            access_units.extend(self.finish());
        }
        let keep_intact = self.policy == GapPolicy::KeepIntactSlices;
        let fresh = self.current.is_none();
        let current = self.current.get_or_insert_with(|| {
            Assembly::new(&packet, timestamp_90khz, arrival_ns, keep_intact)
        });
        // The lost packets may have begun this packet's access unit (under
        // keep_intact that only costs what they carried).
        if gap {
            current.damaged |= !keep_intact;
            current.lost_parts = true;
            if fresh {
                current.pending_lost = u32::from(lost);
            }
        }
        current.unverified_start |= start;
        current.last_arrival_ns = arrival_ns;
        let error = current.append(packet.payload).err();
        if let Some(error) = &error {
            self.stats.malformed += 1;
            // What the refused packet carried is lost, unless it continued
            // a unit already counted: cut out, or begun by lost packets.
            if *error != RtpError::FuWithoutStart {
                current.pending_lost = current.pending_lost.saturating_add(1);
            }
            current.damage();
        }
        if packet.marker {
            access_units.extend(self.finish());
        }
        Pushed {
            access_units,
            error,
        }
    }

    fn track_sequence(&mut self, packet: &RtpPacket<'_>) -> Sequence {
        let Some(stream) = &mut self.stream else {
            self.stream = Some(StreamState {
                ssrc: packet.ssrc,
                next_sequence: packet.sequence.wrapping_add(1),
                last_timestamp: packet.timestamp,
                last_timestamp_90khz: u64::from(packet.timestamp),
            });
            return Sequence::Start(u64::from(packet.timestamp));
        };
        let behind = stream.next_sequence.wrapping_sub(packet.sequence);
        let restart = packet.ssrc != stream.ssrc || (behind > MAX_MISORDER && behind < 0x8000);
        if restart {
            self.stats.restarts += 1;
            self.stream = None;
            if let Some(current) = &mut self.current {
                current.damaged = true;
            }
            self.require_idr();
            return self.track_sequence(packet);
        }
        if behind != 0 && behind <= MAX_MISORDER {
            self.stats.late_or_duplicate += 1;
            return Sequence::Drop;
        }
        let lost = packet.sequence.wrapping_sub(stream.next_sequence);
        stream.next_sequence = packet.sequence.wrapping_add(1);
        // Unwrap the 32-bit timestamp: a step is taken as signed, so either
        // direction within ±2^31 ticks (6.6 h) is followed.
        let step = i64::from(packet.timestamp.wrapping_sub(stream.last_timestamp) as i32);
        let unwrapped = stream.last_timestamp_90khz.saturating_add_signed(step);
        stream.last_timestamp = packet.timestamp;
        stream.last_timestamp_90khz = unwrapped;
        if lost == 0 {
            Sequence::InOrder(unwrapped)
        } else {
            self.stats.lost_packets += u64::from(lost);
            self.require_idr();
            Sequence::Gap(unwrapped, lost)
        }
    }

    /// Closes the access unit being assembled and decides whether to emit it.
    fn finish(&mut self) -> Option<AccessUnit> {
        let mut assembly = self.current.take()?;
        if assembly.open_fu.is_some() {
            // Its end fragment never came.
            assembly.damage();
        }
        self.stats.dropped_nal_units += assembly.dropped_nal_units;
        if assembly.damaged {
            self.stats.dropped_damaged += 1;
            self.require_idr();
            return None;
        }
        if assembly.annex_b.is_empty() {
            if assembly.lost_parts {
                self.stats.dropped_damaged += 1;
            }
            return None;
        }
        let has_picture = assembly
            .nal_types
            .iter()
            .any(|t| (nal_type::NON_IDR_SLICE..=nal_type::IDR_SLICE).contains(t));
        let is_idr = assembly.nal_types.contains(&nal_type::IDR_SLICE);
        let first_type = assembly.annex_b.get(START_CODE.len()).map(|h| h & 0x1f);
        if assembly.unverified_start && !matches!(first_type, Some(nal_type::AUD | nal_type::SPS)) {
            self.stats.dropped_partial_start += 1;
            return None;
        }
        if has_picture && self.waiting_for_idr {
            if !is_idr {
                self.stats.dropped_waiting_idr += 1;
                return None;
            }
            self.waiting_for_idr = false;
        }
        self.stats.access_units += 1;
        self.stats.partial_access_units += u64::from(assembly.lost_parts);
        Some(AccessUnit {
            annex_b: assembly.annex_b,
            timestamp_90khz: assembly.timestamp_90khz,
            is_idr,
            is_partial: assembly.lost_parts,
            lost_before_nal: assembly.lost_before_nal,
            lost_after_last_nal: assembly.pending_lost,
            has_picture,
            first_arrival_ns: assembly.first_arrival_ns,
            last_arrival_ns: assembly.last_arrival_ns,
        })
    }
}

enum Sequence {
    /// The first packet of a stream (or of a restarted one).
    Start(u64),
    InOrder(u64),
    /// With the count of sequence numbers skipped (at least 1).
    Gap(u64, u16),
    Drop,
}

impl Assembly {
    fn new(
        packet: &RtpPacket<'_>,
        timestamp_90khz: u64,
        arrival_ns: u64,
        keep_intact: bool,
    ) -> Self {
        Self {
            annex_b: Vec::new(),
            timestamp: packet.timestamp,
            timestamp_90khz,
            damaged: false,
            keep_intact,
            lost_parts: false,
            dropped_nal_units: 0,
            unverified_start: false,
            nal_types: Vec::new(),
            lost_before_nal: Vec::new(),
            pending_lost: 0,
            open_fu: None,
            open_fu_start: 0,
            first_arrival_ns: arrival_ns,
            last_arrival_ns: arrival_ns,
        }
    }

    /// Something of this access unit is lost or broken: all of it, or under
    /// `keep_intact` only the NAL unit being reassembled. The caller has
    /// counted the packets lost; at least one unit is missing after the
    /// last kept one.
    fn damage(&mut self) {
        if self.keep_intact {
            self.lost_parts = true;
            if self.open_fu.take().is_some() {
                // The open unit is always the last one; the losses before
                // it now lie after the kept ones, and the loss that cut it
                // (a lost fragment) is already counted.
                self.annex_b.truncate(self.open_fu_start);
                self.nal_types.pop();
                let before = self.lost_before_nal.pop().unwrap_or(0);
                self.pending_lost = self.pending_lost.saturating_add(before);
                self.dropped_nal_units += 1;
            }
            self.pending_lost = self.pending_lost.max(1);
        } else {
            // The whole unit goes; later fragments may still append to it.
            self.damaged = true;
        }
    }

    fn push_nal(&mut self, nal: &[u8]) {
        self.annex_b.extend_from_slice(&START_CODE);
        self.annex_b.extend_from_slice(nal);
        self.nal_types.push(nal[0] & 0x1f);
        self.lost_before_nal
            .push(std::mem::take(&mut self.pending_lost));
    }

    /// Appends one RTP payload (RFC 6184 §5.6–5.8).
    fn append(&mut self, payload: &[u8]) -> Result<(), RtpError> {
        // RtpPacket::parse refuses empty payloads.
        let Some((&indicator, rest)) = payload.split_first() else {
            return Err(RtpError::EmptyPayload);
        };
        let nal_type = indicator & 0x1f;
        if nal_type != nal_type::FU_A && self.open_fu.is_some() {
            // The end fragment was lost; the open NAL unit is incomplete.
            self.damage();
        }
        match nal_type {
            1..=23 => {
                self.push_nal(payload);
                Ok(())
            }
            nal_type::STAP_A => self.append_stap_a(rest),
            nal_type::FU_A => self.append_fu_a(indicator, rest),
            _ => Err(RtpError::UnsupportedNalType { nal_type }),
        }
    }

    fn append_stap_a(&mut self, mut units: &[u8]) -> Result<(), RtpError> {
        let mut offset = 1;
        while !units.is_empty() {
            let Some((size, rest)) = units.split_first_chunk::<2>() else {
                return Err(RtpError::StapTruncated { offset, size: 0 });
            };
            let size = usize::from(u16::from_be_bytes(*size));
            if size == 0 {
                return Err(RtpError::StapEmptyUnit { offset });
            }
            let Some(nal) = rest.get(..size) else {
                return Err(RtpError::StapTruncated { offset, size });
            };
            self.push_nal(nal);
            units = &rest[size..];
            offset += 2 + size;
        }
        Ok(())
    }

    fn append_fu_a(&mut self, indicator: u8, rest: &[u8]) -> Result<(), RtpError> {
        let Some((&fu_header, fragment)) = rest.split_first() else {
            return Err(RtpError::FuTruncated {
                len: rest.len() + 1,
            });
        };
        let start = fu_header & 0x80 != 0;
        let end = fu_header & 0x40 != 0;
        let nal_type = fu_header & 0x1f;
        if start && end {
            return Err(RtpError::FuStartAndEnd);
        }
        if start {
            if self.open_fu.is_some() {
                self.damage();
            }
            // The NAL header is rebuilt from the indicator's F and NRI bits
            // and the FU header's type (RFC 6184 §5.8).
            self.open_fu_start = self.annex_b.len();
            self.annex_b.extend_from_slice(&START_CODE);
            self.annex_b.push(indicator & 0xe0 | nal_type);
            self.annex_b.extend_from_slice(fragment);
            self.nal_types.push(nal_type);
            self.lost_before_nal
                .push(std::mem::take(&mut self.pending_lost));
            self.open_fu = Some(nal_type);
        } else {
            let Some(expected) = self.open_fu else {
                return Err(RtpError::FuWithoutStart);
            };
            if expected != nal_type {
                // The caller damages the unit, which drops the open one.
                return Err(RtpError::FuTypeMismatch { nal_type, expected });
            }
            self.annex_b.extend_from_slice(fragment);
        }
        if end {
            self.open_fu = None;
        }
        Ok(())
    }
}

/// Splits an Annex-B byte stream into its NAL units (start codes of three or
/// four bytes removed). Bytes before the first start code are skipped; empty
/// units are not returned.
pub fn annex_b_nal_units(stream: &[u8]) -> Vec<&[u8]> {
    let mut units = Vec::new();
    let mut begin: Option<usize> = None;
    let mut i = 0;
    while i + 3 <= stream.len() {
        if stream[i..i + 3] == [0, 0, 1] {
            if let Some(begin) = begin {
                units.push(trim_trailing_zeros(&stream[begin..i]));
            }
            i += 3;
            begin = Some(i);
        } else {
            i += 1;
        }
    }
    if let Some(begin) = begin {
        units.push(trim_trailing_zeros(&stream[begin..]));
    }
    units.retain(|unit| !unit.is_empty());
    units
}

/// A four-byte start code leaves its leading zero on the previous unit;
/// a NAL unit never ends in a zero byte (H.264 §7.4.1, trailing bits).
fn trim_trailing_zeros(unit: &[u8]) -> &[u8] {
    let end = unit
        .iter()
        .rposition(|&b| b != 0)
        .map_or(0, |last| last + 1);
    &unit[..end]
}

/// Why a packetizer could not be built.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PacketizerError {
    #[error("max_payload_len {max_payload_len} is outside 3..=65507 bytes")]
    MaxPayloadLen { max_payload_len: usize },
    #[error("payload_type {payload_type} is outside 0..=127")]
    PayloadType { payload_type: u8 },
}

/// Sender-side RFC 6184 packetizer; see the module doc.
#[derive(Debug, Clone)]
pub struct Packetizer {
    ssrc: u32,
    payload_type: u8,
    max_payload_len: usize,
    next_sequence: u16,
}

impl Packetizer {
    /// `max_payload_len` bounds the RTP payload (header excluded); at least
    /// 3 bytes (an FU-A needs two header bytes and one of data).
    pub fn new(
        ssrc: u32,
        payload_type: u8,
        max_payload_len: usize,
        first_sequence: u16,
    ) -> Result<Self, PacketizerError> {
        // 65 507 bytes is the largest UDP payload over IPv4 (65 535 − 20 IP
        // − 8 UDP), and the 12-byte RTP header is part of it.
        if !(3..=65_507 - HEADER_LEN).contains(&max_payload_len) {
            return Err(PacketizerError::MaxPayloadLen { max_payload_len });
        }
        if payload_type > 127 {
            return Err(PacketizerError::PayloadType { payload_type });
        }
        Ok(Self {
            ssrc,
            payload_type,
            max_payload_len,
            next_sequence: first_sequence,
        })
    }

    /// Packetizes one access unit given as NAL units without start codes
    /// (empty ones are skipped), appending one datagram per packet to `out`.
    pub fn packetize<'n>(
        &mut self,
        nal_units: impl IntoIterator<Item = &'n [u8]>,
        timestamp: u32,
        out: &mut Vec<Vec<u8>>,
    ) {
        let nals: Vec<&[u8]> = nal_units.into_iter().filter(|n| !n.is_empty()).collect();
        let first_packet = out.len();
        let mut i = 0;
        while i < nals.len() {
            let nal = nals[i];
            if nal.len() > self.max_payload_len {
                self.fu_a(nal, timestamp, out);
                i += 1;
                continue;
            }
            // Take as many following small units as fit in one STAP-A.
            let mut stap_len = 1 + 2 + nal.len();
            let mut j = i + 1;
            while j < nals.len() && stap_len + 2 + nals[j].len() <= self.max_payload_len {
                stap_len += 2 + nals[j].len();
                j += 1;
            }
            if j - i >= 2 {
                let group = &nals[i..j];
                let mut payload = Vec::with_capacity(stap_len);
                let forbidden = group.iter().fold(0, |f, n| f | (n[0] & 0x80));
                let nri = group.iter().map(|n| n[0] & 0x60).max().unwrap_or(0);
                payload.push(forbidden | nri | nal_type::STAP_A);
                for unit in group {
                    // Each unit is ≤ max_payload_len ≤ 65495, so it fits in u16.
                    payload.extend_from_slice(&(unit.len() as u16).to_be_bytes());
                    payload.extend_from_slice(unit);
                }
                self.emit(&[&payload], timestamp, out);
                i = j;
            } else {
                self.emit(&[nal], timestamp, out);
                i += 1;
            }
        }
        if let Some(last) = out.get_mut(first_packet..).and_then(|p| p.last_mut()) {
            last[1] |= 0x80;
        }
    }

    fn fu_a(&mut self, nal: &[u8], timestamp: u32, out: &mut Vec<Vec<u8>>) {
        let indicator = nal[0] & 0xe0 | nal_type::FU_A;
        let nal_type = nal[0] & 0x1f;
        let chunk_len = self.max_payload_len - 2;
        let chunks = nal[1..].chunks(chunk_len);
        let count = chunks.len();
        for (k, chunk) in chunks.enumerate() {
            let mut fu_header = nal_type;
            if k == 0 {
                fu_header |= 0x80;
            }
            if k + 1 == count {
                fu_header |= 0x40;
            }
            self.emit(&[&[indicator, fu_header], chunk], timestamp, out);
        }
    }

    fn emit(&mut self, parts: &[&[u8]], timestamp: u32, out: &mut Vec<Vec<u8>>) {
        let len: usize = parts.iter().map(|p| p.len()).sum();
        let mut datagram = Vec::with_capacity(HEADER_LEN + len);
        write_header(
            &mut datagram,
            false,
            self.payload_type,
            self.next_sequence,
            timestamp,
            self.ssrc,
        );
        for part in parts {
            datagram.extend_from_slice(part);
        }
        self.next_sequence = self.next_sequence.wrapping_add(1);
        out.push(datagram);
    }
}

/// Converts a time in ns to a 32-bit 90 kHz RTP timestamp (wrapping).
pub fn rtp_timestamp_from_ns(t_ns: u64) -> u32 {
    // Wrapping to 32 bits is what RTP does (RFC 3550 §5.1).
    (u128::from(t_ns) * u128::from(CLOCK_RATE_HZ) / 1_000_000_000) as u32
}

/// Maps unwrapped RTP timestamps onto the receiver's clock; see the module
/// doc for the estimate and its bias.
#[derive(Debug, Clone, Default)]
pub struct CaptureClock {
    /// (arrival − media time) of the estimate, ns, and the arrival it was
    /// taken at.
    offset: Option<(i128, u64)>,
    /// The fastest picture's capture-to-arrival latency, ns.
    min_latency_ns: u64,
}

impl CaptureClock {
    /// How fast the offset may rise when no faster picture comes: 1000 ppm,
    /// ten times a typical crystal's tolerance.
    pub const DRIFT_PPM: i128 = 1000;

    pub fn new() -> Self {
        Self::default()
    }

    /// A clock for a stream whose fastest picture arrives this long after
    /// its capture (the drone's shortest render + encode + transit).
    pub fn with_min_latency_ns(min_latency_ns: u64) -> Self {
        Self {
            min_latency_ns,
            ..Self::default()
        }
    }

    /// Takes a picture whose first datagram arrived at `arrival_ns` and
    /// returns its capture time on the same clock, ns.
    pub fn capture_ns(&mut self, timestamp_90khz: u64, arrival_ns: u64) -> u64 {
        let media_ns = i128::from(timestamp_90khz) * 1_000_000_000 / i128::from(CLOCK_RATE_HZ);
        let sample = i128::from(arrival_ns) - media_ns;
        let offset = match self.offset {
            Some((offset, at_ns)) => {
                let elapsed_ns = i128::from(arrival_ns.saturating_sub(at_ns));
                let crept = offset + elapsed_ns * Self::DRIFT_PPM / 1_000_000;
                if sample <= crept {
                    self.offset = Some((sample, arrival_ns));
                    sample
                } else {
                    crept
                }
            }
            None => {
                self.offset = Some((sample, arrival_ns));
                sample
            }
        };
        // offset ≤ sample, so capture ≤ arrival; clamp at 0 for a clock
        // that starts after the drone's.
        let capture_ns = media_ns + offset - i128::from(self.min_latency_ns);
        u64::try_from(capture_ns.max(0)).unwrap_or(u64::MAX)
    }
}

#[cfg(test)]
#[path = "rtp_tests.rs"]
mod tests;
