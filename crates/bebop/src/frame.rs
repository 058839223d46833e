//! ARNetworkAL frames: the 7-byte-header envelope of every Bebop 2 datagram.
//!
//! Contract (docs/bebop-wire.md §2.1–2.6): a frame is `type u8, buffer id u8,
//! seq u8, size u32 LE` (size counts the 7 header bytes) followed by
//! `size − 7` payload bytes; one UDP datagram holds several frames back to
//! back. [`frames`] walks a datagram and never panics: a size below 7, above
//! the ARNetworkAL limit or past the end of the datagram ends the walk with an error (the SDK discards the
//! rest of such a datagram), an unknown frame type is reported for that frame
//! and the walk goes on past it. A DATA_WITH_ACK frame on buffer N is
//! acknowledged by an ACK frame on buffer N + 128 whose 1-byte payload is the
//! acknowledged seq ([`ack_for`]); ack sequence counters are the caller's.

use thiserror::Error;

/// Header length in bytes.
pub const HEADER_LEN: usize = 7;
/// Largest payload ARNetworkAL carries in one frame (65535 − 8 − 7, doc §2.1).
pub const MAX_PAYLOAD_LEN: usize = 65535 - 8 - HEADER_LEN;

/// Buffer ids of the Bebop 2 network configuration (doc §2.4).
pub mod buffer {
    /// Ping, both directions, DATA.
    pub const PING: u8 = 0;
    /// Pong (echo of a ping's payload), both directions, DATA.
    pub const PONG: u8 = 1;
    /// Controller→drone commands that are never acked (PCMD, camera), DATA.
    pub const C2D_NON_ACK: u8 = 10;
    /// Controller→drone ordinary commands, DATA_WITH_ACK.
    pub const C2D_ACK: u8 = 11;
    /// Controller→drone Emergency only, DATA_WITH_ACK, retried forever.
    pub const C2D_EMERGENCY: u8 = 12;
    /// Drone→controller events that must be acked, DATA_WITH_ACK.
    pub const D2C_EVENT: u8 = 126;
    /// Drone→controller periodic states (attitude, speed, …), DATA.
    pub const D2C_NAVDATA: u8 = 127;
    /// An ACK for buffer N travels on buffer N + `ACK_OFFSET`.
    pub const ACK_OFFSET: u8 = 128;
}

/// ARNetworkAL frame type (doc §2.2).
#[repr(u8)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FrameType {
    Ack = 1,
    Data = 2,
    DataLowLatency = 3,
    DataWithAck = 4,
}

impl FrameType {
    pub const ALL: [Self; 4] = [
        Self::Ack,
        Self::Data,
        Self::DataLowLatency,
        Self::DataWithAck,
    ];

    pub const fn from_wire(value: u8) -> Option<Self> {
        match value {
            1 => Some(Self::Ack),
            2 => Some(Self::Data),
            3 => Some(Self::DataLowLatency),
            4 => Some(Self::DataWithAck),
            _ => None,
        }
    }
}

/// Why a datagram could not be (fully) split into frames.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("{remaining} bytes left at offset {offset}, fewer than a 7-byte frame header")]
    TruncatedHeader { offset: usize, remaining: usize },
    #[error("frame at offset {offset}: size field {size} is below the 7-byte header")]
    SizeTooSmall { offset: usize, size: u32 },
    #[error("frame at offset {offset}: size field {size} exceeds the {remaining} bytes left")]
    SizePastEnd {
        offset: usize,
        size: u32,
        remaining: usize,
    },
    #[error("frame at offset {offset}: size field {size} exceeds the {max}-byte frame limit", max = HEADER_LEN + MAX_PAYLOAD_LEN)]
    SizeTooLarge { offset: usize, size: u32 },
    #[error("frame at offset {offset}: unknown frame type {frame_type}")]
    UnknownType { offset: usize, frame_type: u8 },
    #[error("payload of {len} bytes exceeds the {MAX_PAYLOAD_LEN}-byte frame limit")]
    PayloadTooLarge { len: usize },
}

/// One ARNetworkAL frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub frame_type: FrameType,
    pub buffer_id: u8,
    /// Per-(direction, buffer) sequence number.
    pub seq: u8,
    pub payload: Vec<u8>,
}

impl Frame {
    /// Whether the receiver must answer this frame with [`ack_for`].
    pub fn needs_ack(&self) -> bool {
        self.frame_type == FrameType::DataWithAck
    }

    /// For an ACK frame, the `(data buffer id, seq)` it acknowledges; `None`
    /// for any other frame or a malformed ACK.
    pub fn acknowledged(&self) -> Option<(u8, u8)> {
        if self.frame_type != FrameType::Ack {
            return None;
        }
        let data_buffer = self.buffer_id.checked_sub(buffer::ACK_OFFSET)?;
        match self.payload.as_slice() {
            [seq] => Some((data_buffer, *seq)),
            _ => None,
        }
    }

    /// Size of this frame on the wire, header included.
    pub fn wire_len(&self) -> usize {
        HEADER_LEN + self.payload.len()
    }

    /// Append this frame to `out` (a datagram under construction).
    pub fn encode_into(&self, out: &mut Vec<u8>) -> Result<(), FrameError> {
        if self.payload.len() > MAX_PAYLOAD_LEN {
            return Err(FrameError::PayloadTooLarge {
                len: self.payload.len(),
            });
        }
        // Bounded by MAX_PAYLOAD_LEN + 7 < u32::MAX, checked just above.
        let size = self.wire_len() as u32;
        out.reserve(self.wire_len());
        out.extend_from_slice(&[self.frame_type as u8, self.buffer_id, self.seq]);
        out.extend_from_slice(&size.to_le_bytes());
        out.extend_from_slice(&self.payload);
        Ok(())
    }

    /// This frame alone as a datagram.
    pub fn encode(&self) -> Result<Vec<u8>, FrameError> {
        let mut out = Vec::with_capacity(self.wire_len());
        self.encode_into(&mut out)?;
        Ok(out)
    }
}

/// Several frames as one datagram, in order.
pub fn encode_datagram<'a>(
    frames: impl IntoIterator<Item = &'a Frame>,
) -> Result<Vec<u8>, FrameError> {
    let mut out = Vec::new();
    for frame in frames {
        frame.encode_into(&mut out)?;
    }
    Ok(out)
}

/// The ACK that answers `frame`, sent with the ack buffer's own `ack_seq`;
/// `None` if `frame` asks for no ACK or sits on a buffer (≥ 128) whose ACK id
/// would not exist.
pub fn ack_for(frame: &Frame, ack_seq: u8) -> Option<Frame> {
    if !frame.needs_ack() || frame.buffer_id >= buffer::ACK_OFFSET {
        return None;
    }
    Some(Frame {
        frame_type: FrameType::Ack,
        buffer_id: frame.buffer_id + buffer::ACK_OFFSET,
        seq: ack_seq,
        payload: vec![frame.seq],
    })
}

/// Walk the frames of one datagram.
pub fn frames(datagram: &[u8]) -> Frames<'_> {
    Frames {
        datagram,
        offset: 0,
        done: false,
    }
}

/// Iterator over the frames of a datagram; see [`frames`].
#[derive(Debug, Clone)]
pub struct Frames<'a> {
    datagram: &'a [u8],
    offset: usize,
    done: bool,
}

impl Iterator for Frames<'_> {
    type Item = Result<Frame, FrameError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let offset = self.offset;
        let rest = self.datagram.get(offset..).unwrap_or_default();
        if rest.is_empty() {
            self.done = true;
            return None;
        }
        let Some((header, _)) = rest.split_first_chunk::<HEADER_LEN>() else {
            self.done = true;
            return Some(Err(FrameError::TruncatedHeader {
                offset,
                remaining: rest.len(),
            }));
        };
        let size = u32::from_le_bytes([header[3], header[4], header[5], header[6]]);
        if (size as usize) < HEADER_LEN {
            self.done = true;
            return Some(Err(FrameError::SizeTooSmall { offset, size }));
        }
        if size as usize > HEADER_LEN + MAX_PAYLOAD_LEN {
            self.done = true;
            return Some(Err(FrameError::SizeTooLarge { offset, size }));
        }
        let Some(bytes) = rest.get(..size as usize) else {
            self.done = true;
            return Some(Err(FrameError::SizePastEnd {
                offset,
                size,
                remaining: rest.len(),
            }));
        };
        self.offset = offset + bytes.len();
        let Some(frame_type) = FrameType::from_wire(header[0]) else {
            return Some(Err(FrameError::UnknownType {
                offset,
                frame_type: header[0],
            }));
        };
        Some(Ok(Frame {
            frame_type,
            buffer_id: header[1],
            seq: header[2],
            payload: bytes[HEADER_LEN..].to_vec(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn data(buffer_id: u8, seq: u8, payload: &[u8]) -> Frame {
        Frame {
            frame_type: FrameType::DataWithAck,
            buffer_id,
            seq,
            payload: payload.to_vec(),
        }
    }

    #[test]
    fn several_frames_in_one_datagram() {
        let a = data(11, 1, &[1, 0, 1, 0]);
        let b = Frame {
            frame_type: FrameType::Ack,
            buffer_id: 254,
            seq: 3,
            payload: vec![42],
        };
        let bytes = encode_datagram([&a, &b]).unwrap();
        assert_eq!(bytes.len(), 11 + 8);
        let got: Vec<_> = frames(&bytes).collect();
        assert_eq!(got, vec![Ok(a), Ok(b)]);
    }

    #[test]
    fn size_field_is_validated() {
        // size 6 < header
        let bytes = [2, 10, 1, 6, 0, 0, 0, 9, 9];
        assert_eq!(
            frames(&bytes).collect::<Vec<_>>(),
            vec![Err(FrameError::SizeTooSmall { offset: 0, size: 6 })]
        );
        // announces 12 bytes, 9 present
        let bytes = [2, 10, 1, 12, 0, 0, 0, 9, 9];
        assert_eq!(
            frames(&bytes).collect::<Vec<_>>(),
            vec![Err(FrameError::SizePastEnd {
                offset: 0,
                size: 12,
                remaining: 9
            })]
        );
        // beyond what ARNetworkAL can carry
        let bytes = [2, 10, 1, 0xff, 0xff, 0, 0, 9];
        assert_eq!(
            frames(&bytes).collect::<Vec<_>>(),
            vec![Err(FrameError::SizeTooLarge {
                offset: 0,
                size: 0xffff
            })]
        );
        // a good frame, then 3 stray bytes
        let mut bytes = data(11, 1, &[7]).encode().unwrap();
        bytes.extend_from_slice(&[1, 2, 3]);
        let got: Vec<_> = frames(&bytes).collect();
        assert_eq!(got.len(), 2);
        assert_eq!(got[0], Ok(data(11, 1, &[7])));
        assert_eq!(
            got[1],
            Err(FrameError::TruncatedHeader {
                offset: 8,
                remaining: 3
            })
        );
    }

    #[test]
    fn unknown_type_is_reported_and_skipped() {
        let mut bytes = vec![9, 10, 1, 8, 0, 0, 0, 5];
        data(11, 2, &[]).encode_into(&mut bytes).unwrap();
        let got: Vec<_> = frames(&bytes).collect();
        assert_eq!(
            got,
            vec![
                Err(FrameError::UnknownType {
                    offset: 0,
                    frame_type: 9
                }),
                Ok(data(11, 2, &[]))
            ]
        );
    }

    #[test]
    fn ack_rule() {
        let f = data(126, 42, &[1, 4, 1, 0, 2, 0, 0, 0]);
        assert!(f.needs_ack());
        let ack = ack_for(&f, 7).unwrap();
        assert_eq!(ack.buffer_id, 254);
        assert_eq!(ack.seq, 7);
        assert_eq!(ack.payload, vec![42]);
        assert_eq!(ack.acknowledged(), Some((126, 42)));
        assert!(!ack.needs_ack());
        assert_eq!(ack_for(&ack, 0), None);
        let nav = Frame {
            frame_type: FrameType::Data,
            ..f.clone()
        };
        assert!(!nav.needs_ack());
        assert_eq!(ack_for(&nav, 0), None);
        assert_eq!(ack_for(&data(200, 1, &[]), 0), None);
    }

    #[test]
    fn oversized_payload_is_refused() {
        let f = data(11, 1, &vec![0; MAX_PAYLOAD_LEN + 1]);
        assert_eq!(
            f.encode(),
            Err(FrameError::PayloadTooLarge {
                len: MAX_PAYLOAD_LEN + 1
            })
        );
    }

    fn arb_frame() -> impl Strategy<Value = Frame> {
        (
            prop::sample::select(FrameType::ALL.to_vec()),
            any::<u8>(),
            any::<u8>(),
            prop::collection::vec(any::<u8>(), 0..64),
        )
            .prop_map(|(frame_type, buffer_id, seq, payload)| Frame {
                frame_type,
                buffer_id,
                seq,
                payload,
            })
    }

    proptest! {
        #[test]
        fn any_bytes_never_panic_and_frames_stay_in_bounds(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
            let mut consumed = 0usize;
            for item in frames(&bytes) {
                if let Ok(frame) = item {
                    consumed += frame.wire_len();
                }
                prop_assert!(consumed <= bytes.len());
            }
        }

        #[test]
        fn datagram_round_trip(list in prop::collection::vec(arb_frame(), 0..6)) {
            let bytes = encode_datagram(&list).unwrap();
            prop_assert_eq!(bytes.len(), list.iter().map(Frame::wire_len).sum::<usize>());
            let back: Result<Vec<_>, _> = frames(&bytes).collect();
            prop_assert_eq!(back.unwrap(), list);
        }
    }
}
