//! ARNetwork transport rules shared by both ends of a session: sequence
//! counters, the duplicate window, and stop-and-wait acknowledged sending.
//!
//! Contract (docs/bebop-wire.md §2.5–2.7): every (direction, buffer) pair has its
//! own 8-bit counter, incremented *before* each new frame (the first frame
//! carries seq 1), a retransmission reuses its seq. A receiver accepts the
//! first frame of a buffer, then a frame whose `seq − last` (plus 256 when
//! below −10) is positive; `0` is a retransmission and `−10..0` is old, both
//! dropped. An acknowledged buffer has at most one frame in flight; it is
//! resent every `ack_timeout` and given up after `retries` resends unless it
//! retries forever. Pure: time is passed in as a `Duration` since an epoch the
//! caller owns; nothing here reads a clock or touches a socket.

use std::collections::VecDeque;
use std::time::Duration;

use crate::frame::{Frame, FrameType};

/// Per-buffer outgoing sequence counters.
#[derive(Debug, Clone)]
pub struct SeqCounters {
    next: [u8; 256],
}

impl Default for SeqCounters {
    fn default() -> Self {
        Self { next: [0; 256] }
    }
}

impl SeqCounters {
    /// The seq for the next new frame on `buffer_id` (incremented first).
    pub fn next(&mut self, buffer_id: u8) -> u8 {
        let slot = &mut self.next[usize::from(buffer_id)];
        *slot = slot.wrapping_add(1);
        *slot
    }
}

/// The SDK receiver's acceptance rule, per buffer.
#[derive(Debug, Clone)]
pub struct DuplicateFilter {
    last: [Option<u8>; 256],
}

impl Default for DuplicateFilter {
    fn default() -> Self {
        Self { last: [None; 256] }
    }
}

impl DuplicateFilter {
    /// Whether a frame with `seq` on `buffer_id` is new; remembers it if so.
    pub fn accept(&mut self, buffer_id: u8, seq: u8) -> bool {
        let slot = &mut self.last[usize::from(buffer_id)];
        let accepted = match *slot {
            None => true,
            Some(last) => {
                let mut delta = i32::from(seq) - i32::from(last);
                if delta < -10 {
                    delta += 256;
                }
                delta > 0
            }
        };
        if accepted {
            *slot = Some(seq);
        }
        accepted
    }
}

/// What an acknowledged buffer did on one step.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum AckOutcome {
    /// A new frame to put on the wire.
    Send(Frame),
    /// A retransmission (same seq) of the frame in flight.
    Resend(Frame),
    /// The frame in flight was given up after its retries (POP policy).
    GaveUp { seq: u8 },
}

#[derive(Debug, Clone)]
struct InFlight {
    frame: Frame,
    sent_at: Duration,
    resends: u32,
    forever: bool,
}

/// One stop-and-wait DATA_WITH_ACK buffer.
#[derive(Debug, Clone)]
pub struct AckChannel {
    buffer_id: u8,
    ack_timeout: Duration,
    retries: u32,
    queue: VecDeque<(Vec<u8>, bool)>,
    in_flight: Option<InFlight>,
}

impl AckChannel {
    /// A buffer that resends every `ack_timeout`, at most `retries` times
    /// (payloads queued with `forever` resend until acked).
    pub fn new(buffer_id: u8, ack_timeout: Duration, retries: u32) -> Self {
        Self {
            buffer_id,
            ack_timeout,
            retries,
            queue: VecDeque::new(),
            in_flight: None,
        }
    }

    /// Queue one ARCommands payload.
    pub fn push(&mut self, payload: Vec<u8>, forever: bool) {
        self.queue.push_back((payload, forever));
    }

    /// Frames waiting, the one in flight included.
    pub fn pending(&self) -> usize {
        self.queue.len() + usize::from(self.in_flight.is_some())
    }

    /// An ACK for `seq` arrived; true when it matched the frame in flight.
    pub fn acked(&mut self, seq: u8) -> bool {
        match &self.in_flight {
            Some(flight) if flight.frame.seq == seq => {
                self.in_flight = None;
                true
            }
            _ => false,
        }
    }

    /// When this buffer next wants to act, if it waits for anything.
    pub fn deadline(&self) -> Option<Duration> {
        match &self.in_flight {
            Some(flight) => Some(flight.sent_at + self.ack_timeout),
            None if !self.queue.is_empty() => Some(Duration::ZERO),
            None => None,
        }
    }

    /// Resend on timeout, give up, or start the next queued frame.
    pub fn poll(&mut self, now: Duration, seqs: &mut SeqCounters, out: &mut Vec<AckOutcome>) {
        if let Some(flight) = &mut self.in_flight {
            if now < flight.sent_at + self.ack_timeout {
                return;
            }
            if flight.forever || flight.resends < self.retries {
                flight.resends += 1;
                flight.sent_at = now;
                out.push(AckOutcome::Resend(flight.frame.clone()));
                return;
            }
            out.push(AckOutcome::GaveUp {
                seq: flight.frame.seq,
            });
            self.in_flight = None;
        }
        if let Some((payload, forever)) = self.queue.pop_front() {
            let frame = Frame {
                frame_type: FrameType::DataWithAck,
                buffer_id: self.buffer_id,
                seq: seqs.next(self.buffer_id),
                payload,
            };
            out.push(AckOutcome::Send(frame.clone()));
            self.in_flight = Some(InFlight {
                frame,
                sent_at: now,
                resends: 0,
                forever,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn first_frame_has_seq_one_and_counters_are_per_buffer() {
        let mut seqs = SeqCounters::default();
        assert_eq!(seqs.next(11), 1);
        assert_eq!(seqs.next(11), 2);
        assert_eq!(seqs.next(10), 1);
        for _ in 0..253 {
            seqs.next(11);
        }
        assert_eq!(seqs.next(11), 0, "wraps 255 -> 0");
    }

    #[test]
    fn duplicate_window_follows_the_sdk_rule() {
        let mut filter = DuplicateFilter::default();
        assert!(filter.accept(126, 200), "first frame is accepted");
        assert!(!filter.accept(126, 200), "same seq is a retransmission");
        assert!(!filter.accept(126, 195), "within 10 below is old");
        assert!(!filter.accept(126, 190), "exactly 10 below is old");
        assert!(
            filter.accept(126, 189),
            "11 below counts as wrapped forward"
        );
        assert!(filter.accept(126, 190));
        assert!(filter.accept(127, 190), "buffers are independent");
        let mut wrap = DuplicateFilter::default();
        assert!(wrap.accept(126, 254));
        assert!(wrap.accept(126, 1), "wrap 254 -> 1 is new");
        assert!(!wrap.accept(126, 0), "then 0 is old");
        assert!(!wrap.accept(126, 1), "a repeat after the wrap");
    }

    #[test]
    fn ack_channel_resends_five_times_then_gives_up() {
        let mut seqs = SeqCounters::default();
        let mut channel = AckChannel::new(11, 150 * MS, 5);
        channel.push(vec![1, 0, 1, 0], false);
        let mut out = Vec::new();
        channel.poll(Duration::ZERO, &mut seqs, &mut out);
        let mut sends = 0;
        let mut t = Duration::ZERO;
        let mut gave_up = None;
        while gave_up.is_none() {
            for outcome in out.drain(..) {
                match outcome {
                    AckOutcome::Send(frame) | AckOutcome::Resend(frame) => {
                        assert_eq!(frame.seq, 1, "a resend keeps its seq");
                        sends += 1;
                    }
                    AckOutcome::GaveUp { seq } => gave_up = Some((seq, t)),
                }
            }
            t += MS;
            channel.poll(t, &mut seqs, &mut out);
        }
        assert_eq!(sends, 6, "first send plus five resends");
        assert_eq!(gave_up, Some((1, 6 * 150 * MS)));
        assert_eq!(channel.pending(), 0);
    }

    #[test]
    fn forever_frames_never_give_up_and_an_ack_releases_the_next() {
        let mut seqs = SeqCounters::default();
        let mut channel = AckChannel::new(12, 150 * MS, 5);
        channel.push(vec![1, 0, 4, 0], true);
        channel.push(vec![1, 0, 3, 0], false);
        let mut out = Vec::new();
        for step in 0..100u32 {
            channel.poll(step * 150 * MS, &mut seqs, &mut out);
        }
        assert_eq!(out.len(), 100, "one send per timeout, no give-up");
        assert!(matches!(&out[0], AckOutcome::Send(f) if f.seq == 1));
        assert!(
            out[1..]
                .iter()
                .all(|o| matches!(o, AckOutcome::Resend(f) if f.seq == 1))
        );
        assert!(!channel.acked(2), "a wrong seq is ignored");
        assert!(channel.acked(1));
        out.clear();
        channel.poll(100 * 150 * MS, &mut seqs, &mut out);
        assert!(matches!(&out[..], [AckOutcome::Send(f)] if f.seq == 2));
    }

    proptest! {
        #[test]
        fn a_frame_is_accepted_once(seqs in proptest::collection::vec(any::<u8>(), 1..200)) {
            let mut filter = DuplicateFilter::default();
            for seq in seqs {
                let first = filter.accept(3, seq);
                prop_assert!(!filter.accept(3, seq), "seq {} accepted twice in a row", seq);
                let _ = first;
            }
        }
    }
}
