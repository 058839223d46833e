//! The fuzz targets' contracts as functions (`fuzz/fuzz_targets/*.rs` call
//! them under libFuzzer; `cargo test` runs them on the seeds in
//! `fuzz/seeds/`, their mutations and random inputs, so `make test` checks
//! every contract without a nightly toolchain). Each panics when its
//! contract is broken: that is what a fuzzer and a test look for.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    reason = "test oracles: a broken contract must panic"
)]

use crate::rtp::{
    CaptureClock, Depacketizer, GapPolicy, PAYLOAD_TYPE_H264, START_CODE, annex_b_nal_units,
};
use crate::wire::Message;
use crate::{Command, Event, ack_for, frames};

/// Any datagram bytes through the whole codec: splitting a datagram into
/// frames, decoding every payload as an event and as a command, and
/// building acks never panic; frames stay inside the datagram; whatever
/// decodes re-encodes and decodes to the same value (bool flags and
/// unknown events excepted by construction: encode normalises the former
/// and refuses the latter).
pub fn datagram(datagram: &[u8]) {
    let mut consumed = 0usize;
    for frame in frames(datagram).flatten() {
        consumed += frame.wire_len();
        assert!(consumed <= datagram.len());
        let re_encoded = frame.encode().expect("a decoded frame fits the size limit");
        assert_eq!(frames(&re_encoded).next(), Some(Ok(frame.clone())));
        if frame.needs_ack() && frame.buffer_id < 128 {
            let ack = ack_for(&frame, 0).expect("data-with-ack below 128 has an ack");
            assert_eq!(ack.acknowledged(), Some((frame.buffer_id, frame.seq)));
        }
        if let Ok(event) = Event::decode(&frame.payload)
            && let Ok(bytes) = event.encode()
        {
            assert_eq!(Event::decode(&bytes), Ok(event));
        }
        if let Ok(command) = Command::decode(&frame.payload) {
            let bytes = command.encode().expect("a decoded command re-encodes");
            assert_eq!(Command::decode(&bytes), Ok(command));
        }
    }
}

/// Any run of datagrams through the RTP/H.264 depacketizer. The input is a
/// sequence of datagrams, each behind a big-endian u16 length (a short
/// last one takes what is left). No datagram makes the depacketizer, the
/// Annex-B splitter or the capture clock panic, under every gap policy;
/// every emitted access unit is Annex-B (starts with a start code), its
/// arrival times are ordered, its capture time is not after its first
/// datagram, and emitted plus dropped access units never exceed the
/// datagrams pushed.
pub fn rtp_stream(data: &[u8]) {
    let mut datagrams = Vec::new();
    let mut rest = data;
    while let Some((len, tail)) = rest.split_first_chunk::<2>() {
        let len = usize::from(u16::from_be_bytes(*len)).min(tail.len());
        datagrams.push(&tail[..len]);
        rest = &tail[len..];
    }
    for policy in [
        GapPolicy::WaitForIdr,
        GapPolicy::DropAccessUnit,
        GapPolicy::KeepIntactSlices,
    ] {
        let mut depacketizer = Depacketizer::new(policy, PAYLOAD_TYPE_H264);
        let mut clock = CaptureClock::new();
        let mut emitted = 0u64;
        for (k, datagram) in datagrams.iter().enumerate() {
            let arrival_ns = k as u64 * 1_000_000;
            for unit in depacketizer.push(datagram, arrival_ns).access_units {
                emitted += 1;
                assert!(unit.annex_b.starts_with(&START_CODE));
                assert!(unit.first_arrival_ns <= unit.last_arrival_ns);
                assert!(unit.is_idr <= unit.has_picture);
                let capture_ns = clock.capture_ns(unit.timestamp_90khz, unit.first_arrival_ns);
                assert!(capture_ns <= unit.first_arrival_ns);
                let _ = annex_b_nal_units(&unit.annex_b);
            }
        }
        let stats = depacketizer.stats();
        assert_eq!(stats.access_units, emitted);
        assert!(stats.access_units + stats.dropped_damaged <= stats.packets + 1);
        assert_eq!(stats.packets, datagrams.len() as u64);
    }
    let _ = annex_b_nal_units(data);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::disallowed_methods)] // the seeds are files

    use super::*;
    use proptest::prelude::*;

    fn seeds(target: &str) -> Vec<Vec<u8>> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fuzz/seeds")
            .join(target);
        let mut seeds: Vec<Vec<u8>> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|entry| std::fs::read(entry.unwrap().path()).unwrap())
            .collect();
        seeds.sort();
        assert!(!seeds.is_empty(), "{dir:?}");
        seeds
    }

    /// Every seed, and every one-bit flip and truncation of it.
    fn seeds_and_mutations(target: &str) -> Vec<Vec<u8>> {
        let mut all = Vec::new();
        for seed in seeds(target) {
            for bit in 0..seed.len() * 8 {
                let mut flipped = seed.clone();
                flipped[bit / 8] ^= 1 << (bit % 8);
                all.push(flipped);
            }
            for len in 0..seed.len() {
                all.push(seed[..len].to_vec());
            }
            all.push(seed);
        }
        all
    }

    #[test]
    fn the_codec_contract_holds_on_every_seed_and_its_mutations() {
        for input in seeds_and_mutations("decode") {
            datagram(&input);
        }
    }

    #[test]
    fn the_rtp_contract_holds_on_every_seed_and_its_mutations() {
        for input in seeds_and_mutations("rtp") {
            rtp_stream(&input);
        }
    }

    proptest! {
        #[test]
        fn the_contracts_hold_on_random_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..2048)) {
            datagram(&bytes);
            rtp_stream(&bytes);
        }
    }
}
