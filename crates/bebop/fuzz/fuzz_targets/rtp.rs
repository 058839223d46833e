//! Fuzz target: any run of datagrams through the RTP/H.264 depacketizer.
//!
//! The input is a sequence of datagrams, each behind a big-endian u16
//! length (a short last one takes what is left). Contract checked: no
//! datagram makes the depacketizer, the Annex-B splitter or the capture
//! clock panic, under every gap policy; every emitted access unit is
//! Annex-B (starts with a start code), its arrival times are ordered, its
//! capture time is not after its first datagram, and emitted plus dropped
//! access units never exceed the datagrams pushed.
#![no_main]

use libfuzzer_sys::fuzz_target;
use skyframe_bebop::rtp::{
    CaptureClock, Depacketizer, GapPolicy, PAYLOAD_TYPE_H264, START_CODE, annex_b_nal_units,
};

fuzz_target!(|data: &[u8]| {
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
});
