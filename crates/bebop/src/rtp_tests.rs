//! Hand-built packets per RFC 6184, and properties of the packetizer and
//! depacketizer together.

use super::*;
use proptest::prelude::*;

const SSRC: u32 = BEBOP_SSRC;
const PT: u8 = PAYLOAD_TYPE_H264;

fn packet(seq: u16, ts: u32, marker: bool, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    write_header(&mut out, marker, PT, seq, ts, SSRC);
    out.extend_from_slice(payload);
    out
}

fn annex_b(nals: &[&[u8]]) -> Vec<u8> {
    let mut out = Vec::new();
    for nal in nals {
        out.extend_from_slice(&START_CODE);
        out.extend_from_slice(nal);
    }
    out
}

// NAL headers: F=0, NRI=3, types 7 (SPS), 8 (PPS), 5 (IDR), NRI=2 type 1.
const SPS: &[u8] = &[0x67, 0x42, 0xc0, 0x1e, 0xda, 0x01];
const PPS: &[u8] = &[0x68, 0xce, 0x3c, 0x80];
const IDR: &[u8] = &[0x65, 0x88, 0x84, 0x00, 0x33, 0xff, 0x10, 0x20, 0x30];
const P_SLICE: &[u8] = &[0x41, 0x9a, 0x02, 0x03];

fn stap_a(nals: &[&[u8]]) -> Vec<u8> {
    let mut payload = vec![0x78]; // F=0, NRI=3, type 24
    for nal in nals {
        payload.extend_from_slice(&(nal.len() as u16).to_be_bytes());
        payload.extend_from_slice(nal);
    }
    payload
}

/// FU-A fragments of `nal`, split after the NAL header at the given points.
fn fu_a(nal: &[u8], cuts: &[usize]) -> Vec<Vec<u8>> {
    let indicator = nal[0] & 0xe0 | 28;
    let body = &nal[1..];
    let mut bounds = vec![0];
    bounds.extend_from_slice(cuts);
    bounds.push(body.len());
    let n = bounds.len() - 1;
    (0..n)
        .map(|k| {
            let mut header = nal[0] & 0x1f;
            if k == 0 {
                header |= 0x80;
            }
            if k == n - 1 {
                header |= 0x40;
            }
            let mut p = vec![indicator, header];
            p.extend_from_slice(&body[bounds[k]..bounds[k + 1]]);
            p
        })
        .collect()
}

/// An IDR access unit: SPS+PPS in a STAP-A, the IDR slice in three FU-As.
fn idr_packets(first_seq: u16, ts: u32) -> Vec<Vec<u8>> {
    let mut out = vec![packet(first_seq, ts, false, &stap_a(&[SPS, PPS]))];
    let frags = fu_a(IDR, &[3, 5]);
    let n = frags.len();
    for (k, frag) in frags.iter().enumerate() {
        out.push(packet(
            first_seq.wrapping_add(1 + k as u16),
            ts,
            k + 1 == n,
            frag,
        ));
    }
    out
}

fn push_all(d: &mut Depacketizer, packets: &[Vec<u8>]) -> Vec<AccessUnit> {
    let mut units = Vec::new();
    for (k, p) in packets.iter().enumerate() {
        let pushed = d.push(p, 1_000 * k as u64);
        assert_eq!(pushed.error, None);
        units.extend(pushed.access_units);
    }
    units
}

#[test]
fn stap_a_and_fu_a_reassemble_into_one_idr_access_unit() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let units = push_all(&mut d, &idr_packets(10, 9000));
    assert_eq!(units.len(), 1);
    let au = &units[0];
    assert_eq!(au.annex_b, annex_b(&[SPS, PPS, IDR]));
    assert!(au.is_idr && au.has_picture);
    assert_eq!(au.timestamp_90khz, 9000);
    assert_eq!((au.first_arrival_ns, au.last_arrival_ns), (0, 3_000));
    assert!(!d.waiting_for_idr());
}

#[test]
fn fu_a_rebuilds_the_nal_header_from_indicator_and_fu_header() {
    // F=1 and NRI=1 in the indicator, type 1 in the FU header (RFC 6184 §5.8).
    let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
    let mut packets = idr_packets(1, 0);
    packets.push(packet(5, 3000, false, &[0x80 | 0x20 | 28, 0x80 | 1, 0xaa]));
    packets.push(packet(6, 3000, true, &[0x80 | 0x20 | 28, 0x40 | 1, 0xbb]));
    let units = push_all(&mut d, &packets);
    assert_eq!(units[1].annex_b, [0, 0, 0, 1, 0x80 | 0x20 | 1, 0xaa, 0xbb]);
}

#[test]
fn single_nal_packets_then_p_frames_decode_in_order() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let packets = [
        packet(100, 0, false, SPS),
        packet(101, 0, false, PPS),
        packet(102, 0, true, IDR),
        packet(103, 3000, true, P_SLICE),
    ];
    let units = push_all(&mut d, &packets);
    assert_eq!(units.len(), 2);
    assert_eq!(units[0].annex_b, annex_b(&[SPS, PPS, IDR]));
    assert_eq!(units[1].annex_b, annex_b(&[P_SLICE]));
    assert!(!units[1].is_idr && units[1].has_picture);
    assert_eq!(units[1].timestamp_90khz, 3000);
}

#[test]
fn p_frames_before_the_first_idr_are_dropped() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let mut packets = vec![packet(1, 0, true, &stap_a(&[SPS, PPS]))];
    packets.push(packet(2, 3000, true, P_SLICE));
    packets.extend(idr_packets(3, 6000));
    let units = push_all(&mut d, &packets);
    assert_eq!(units.len(), 2);
    assert!(!units[0].has_picture);
    assert!(units[1].is_idr);
    assert_eq!(d.stats().dropped_waiting_idr, 1);
}

#[test]
fn parameter_sets_alone_pass_while_waiting_for_an_idr() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let units = push_all(&mut d, &[packet(1, 0, true, &stap_a(&[SPS, PPS]))]);
    assert_eq!(units.len(), 1);
    assert!(!units[0].has_picture);
    assert!(d.waiting_for_idr());
}

#[test]
fn a_lost_fragment_drops_the_picture_and_waits_for_the_next_idr() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let mut packets = idr_packets(1, 0); // seq 1..=4
    packets.remove(2); // lose the middle FU-A fragment
    packets.push(packet(5, 3000, true, P_SLICE));
    packets.extend(idr_packets(6, 6000));
    let units = push_all(&mut d, &packets);
    assert_eq!(units.len(), 1, "only the second IDR survives");
    assert_eq!(units[0].timestamp_90khz, 6000);
    let s = d.stats();
    assert_eq!(s.lost_packets, 1);
    assert_eq!(s.dropped_damaged, 1);
    assert_eq!(s.dropped_waiting_idr, 1);
}

#[test]
fn drop_access_unit_policy_keeps_going_after_a_gap() {
    let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
    let mut packets = idr_packets(1, 0);
    packets.push(packet(5, 3000, true, P_SLICE));
    // seq 6 (a P frame at 6000) is lost: the frame at 9000 is damaged too,
    // because the lost packet might have begun it; 12000 goes through.
    packets.push(packet(7, 9000, true, P_SLICE));
    packets.push(packet(8, 12000, true, P_SLICE));
    let units = push_all(&mut d, &packets);
    let stamps: Vec<u64> = units.iter().map(|u| u.timestamp_90khz).collect();
    assert_eq!(stamps, [0, 3000, 12000]);
    assert!(!d.waiting_for_idr());
}

#[test]
fn keep_intact_slices_drops_only_the_nal_unit_that_lost_a_packet() {
    let mut d = Depacketizer::new(GapPolicy::KeepIntactSlices, PT);
    let slice_a: &[u8] = &[0x41, 0x9a, 0x01];
    let slice_b: &[u8] = &[0x41, 0x9a, 0x02];
    let mut packets = idr_packets(1, 0); // seq 1..=4
    // A P frame of three slices: A alone (seq 5), B as FU-A (6, 7, 8),
    // the P_SLICE alone (9, marker). The middle fragment 7 is lost.
    packets.push(packet(5, 3000, false, slice_a));
    let frags = fu_a(slice_b, &[1]);
    packets.push(packet(6, 3000, false, &frags[0]));
    packets.push(packet(8, 3000, false, &frags[1]));
    packets.push(packet(9, 3000, true, P_SLICE));
    // The next frame loses its first packet (10) but not its second (11).
    packets.push(packet(11, 6000, true, P_SLICE));
    let mut units = Vec::new();
    for (k, p) in packets.iter().enumerate() {
        units.extend(d.push(p, k as u64).access_units);
    }
    let stamps: Vec<u64> = units.iter().map(|u| u.timestamp_90khz).collect();
    assert_eq!(stamps, [0, 3000, 6000]);
    assert!(!units[0].is_partial);
    assert_eq!(units[1].annex_b, annex_b(&[slice_a, P_SLICE]));
    assert!(units[1].is_partial && units[1].has_picture && !units[1].is_idr);
    assert_eq!(units[2].annex_b, annex_b(&[P_SLICE]));
    assert!(units[2].is_partial);
    // Where: nothing before the IDR's units or slice A; slice B (one lost
    // fragment, its other fragments refused) before the last P_SLICE; the
    // lost first packet of the third frame before its only slice.
    assert_eq!(units[0].lost_before_nal, [0, 0, 0]);
    assert_eq!(units[1].lost_before_nal, [0, 1]);
    assert_eq!(units[2].lost_before_nal, [1]);
    assert!(units.iter().all(|u| u.lost_after_last_nal == 0));
    let s = d.stats();
    assert_eq!(
        (s.lost_packets, s.dropped_nal_units, s.partial_access_units),
        (2, 1, 2)
    );
    assert_eq!(s.dropped_damaged, 0);
}

#[test]
fn keep_intact_slices_counts_a_lost_marker_packet_in_both_access_units() {
    let mut d = Depacketizer::new(GapPolicy::KeepIntactSlices, PT);
    let slice_a: &[u8] = &[0x41, 0x9a, 0x01];
    let mut packets = idr_packets(1, 0); // seq 1..=4
    // A P frame of two slices whose second (the marker, seq 6) is lost;
    // the next frame's only slice (seq 7) ends the first one.
    packets.push(packet(5, 3000, false, slice_a));
    packets.push(packet(7, 6000, true, P_SLICE));
    let units = push_all_lenient(&mut d, &packets);
    let stamps: Vec<u64> = units.iter().map(|u| u.timestamp_90khz).collect();
    assert_eq!(stamps, [0, 3000, 6000]);
    // Either frame may have lost seq 6: both say so.
    assert_eq!(
        (
            units[1].lost_before_nal.as_slice(),
            units[1].lost_after_last_nal
        ),
        (&[0][..], 1)
    );
    assert_eq!(
        (
            units[2].lost_before_nal.as_slice(),
            units[2].lost_after_last_nal
        ),
        (&[1][..], 0)
    );
    assert!(units[1].is_partial && units[2].is_partial);
}

#[test]
fn keep_intact_slices_does_not_call_a_picture_idr_when_its_idr_slice_was_lost() {
    let mut d = Depacketizer::new(GapPolicy::KeepIntactSlices, PT);
    let mut packets = idr_packets(1, 0);
    packets.remove(2); // the IDR's middle fragment: only SPS and PPS remain
    let units = push_all_lenient(&mut d, &packets);
    assert_eq!(units.len(), 1);
    assert_eq!(units[0].annex_b, annex_b(&[SPS, PPS]));
    assert!(!units[0].is_idr && !units[0].has_picture && units[0].is_partial);
    // The IDR slice, cut out after the two kept units, is one loss.
    assert_eq!(units[0].lost_before_nal, [0, 0]);
    assert_eq!(units[0].lost_after_last_nal, 1);
    assert!(d.waiting_for_idr());
}

fn push_all_lenient(d: &mut Depacketizer, packets: &[Vec<u8>]) -> Vec<AccessUnit> {
    packets
        .iter()
        .flat_map(|p| d.push(p, 0).access_units)
        .collect()
}

#[test]
fn a_lost_marker_packet_is_found_by_the_timestamp_change() {
    let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
    let mut packets = idr_packets(1, 0);
    // A P frame in two FU-As (seq 5, 6) whose marker packet 6 is lost.
    packets.extend(
        fu_a(P_SLICE, &[1])
            .into_iter()
            .take(1)
            .map(|f| packet(5, 3000, false, &f)),
    );
    packets.push(packet(7, 6000, true, P_SLICE));
    packets.push(packet(8, 9000, true, P_SLICE));
    let units = push_all(&mut d, &packets);
    let stamps: Vec<u64> = units.iter().map(|u| u.timestamp_90khz).collect();
    assert_eq!(stamps, [0, 9000]);
    assert_eq!(d.stats().dropped_damaged, 2);
}

#[test]
fn a_missing_marker_without_loss_still_ends_the_access_unit() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let packets = [
        packet(1, 0, false, SPS),
        packet(2, 0, false, IDR),
        packet(3, 3000, true, P_SLICE),
    ];
    let mut units = Vec::new();
    for (k, p) in packets.iter().enumerate() {
        units.extend(d.push(p, k as u64).access_units);
    }
    let stamps: Vec<u64> = units.iter().map(|u| u.timestamp_90khz).collect();
    assert_eq!(stamps, [0, 3000]);
}

#[test]
fn duplicates_and_late_packets_are_dropped_without_damage() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let packets = idr_packets(1, 0);
    let mut units = Vec::new();
    for p in [
        &packets[0],
        &packets[0],
        &packets[1],
        &packets[2],
        &packets[1],
        &packets[3],
    ] {
        units.extend(d.push(p, 0).access_units);
    }
    assert_eq!(units.len(), 1);
    assert_eq!(units[0].annex_b, annex_b(&[SPS, PPS, IDR]));
    assert_eq!(d.stats().late_or_duplicate, 2);
    assert_eq!(d.stats().lost_packets, 0);
}

#[test]
fn sequence_and_timestamp_wrap_around() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let ts0 = u32::MAX - 1000;
    let mut packets = idr_packets(65534, ts0); // seqs 65534, 65535, 0, 1
    packets.push(packet(2, ts0.wrapping_add(3000), true, P_SLICE));
    let units = push_all(&mut d, &packets);
    assert_eq!(units.len(), 2);
    assert_eq!(d.stats().lost_packets, 0);
    assert_eq!(units[1].timestamp_90khz, u64::from(ts0) + 3000);
}

#[test]
fn a_new_ssrc_restarts_the_stream() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let mut units = push_all(&mut d, &idr_packets(1, 0));
    let mut other = Vec::new();
    write_header(&mut other, true, PT, 500, 0, SSRC + 1);
    other.extend_from_slice(P_SLICE);
    units.extend(d.push(&other, 0).access_units);
    assert_eq!(
        units.len(),
        1,
        "the P frame of the new sender waits for an IDR"
    );
    assert_eq!(d.stats().restarts, 1);
}

#[test]
fn other_payload_types_are_ignored() {
    let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
    let mut rtcp_like = Vec::new();
    write_header(&mut rtcp_like, true, 97, 1, 0, SSRC);
    rtcp_like.extend_from_slice(IDR);
    assert!(d.push(&rtcp_like, 0).access_units.is_empty());
    assert_eq!(d.stats().wrong_payload_type, 1);
}

#[test]
fn header_with_csrcs_extension_and_padding_parses() {
    let mut datagram = vec![0x80 | 0x20 | 0x10 | 2, 0x80 | PT];
    datagram.extend_from_slice(&7u16.to_be_bytes());
    datagram.extend_from_slice(&1234u32.to_be_bytes());
    datagram.extend_from_slice(&SSRC.to_be_bytes());
    datagram.extend_from_slice(&[1, 1, 1, 1, 2, 2, 2, 2]); // two CSRCs
    datagram.extend_from_slice(&[0xbe, 0xde, 0, 1, 9, 9, 9, 9]); // one-word extension
    datagram.extend_from_slice(P_SLICE);
    datagram.extend_from_slice(&[0, 0, 3]); // three bytes of padding
    let p = RtpPacket::parse(&datagram).unwrap();
    assert!(p.marker);
    assert_eq!(
        (p.payload_type, p.sequence, p.timestamp, p.ssrc),
        (PT, 7, 1234, SSRC)
    );
    assert_eq!(p.payload, P_SLICE);
}

#[test]
fn malformed_headers_name_the_problem() {
    let ok = packet(1, 0, true, P_SLICE);
    assert_eq!(
        RtpPacket::parse(&ok[..11]),
        Err(RtpError::TooShort { len: 11 })
    );
    let mut v1 = ok.clone();
    v1[0] = 0x40;
    assert_eq!(RtpPacket::parse(&v1), Err(RtpError::Version { version: 1 }));
    let mut csrc = ok[..12].to_vec();
    csrc[0] |= 2;
    assert_eq!(
        RtpPacket::parse(&csrc),
        Err(RtpError::CsrcTruncated {
            csrc_count: 2,
            len: 12
        })
    );
    let mut ext = ok[..12].to_vec();
    ext[0] |= 0x10;
    ext.extend_from_slice(&[0, 0, 0, 5]);
    assert_eq!(
        RtpPacket::parse(&ext),
        Err(RtpError::ExtensionTruncated { len: 16 })
    );
    let mut pad = ok.clone();
    pad[0] |= 0x20;
    *pad.last_mut().unwrap() = 200;
    assert_eq!(
        RtpPacket::parse(&pad),
        Err(RtpError::Padding {
            padding: 200,
            available: 4
        })
    );
    assert_eq!(RtpPacket::parse(&ok[..12]), Err(RtpError::EmptyPayload));
}

#[test]
fn malformed_h264_payloads_name_the_problem_and_damage_the_picture() {
    let cases: [(&[u8], RtpError); 7] = [
        (&[0x79, 1, 2], RtpError::UnsupportedNalType { nal_type: 25 }),
        (&[0x78, 0], RtpError::StapTruncated { offset: 1, size: 0 }),
        (
            &[0x78, 0, 9, 1],
            RtpError::StapTruncated { offset: 1, size: 9 },
        ),
        (&[0x78, 0, 0], RtpError::StapEmptyUnit { offset: 1 }),
        (&[0x7c], RtpError::FuTruncated { len: 1 }),
        (&[0x7c, 0xc5, 1], RtpError::FuStartAndEnd),
        (&[0x7c, 0x45, 1], RtpError::FuWithoutStart),
    ];
    for (payload, expected) in cases {
        let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
        let pushed = d.push(&packet(1, 0, true, payload), 0);
        assert_eq!(pushed.error, Some(expected));
        assert!(pushed.access_units.is_empty(), "{payload:?} must not emit");
        assert_eq!(d.stats().malformed, 1);
    }
    let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
    d.push(&packet(1, 0, false, &[0x7c, 0x85, 1]), 0);
    let pushed = d.push(&packet(2, 0, true, &[0x7c, 0x41, 2]), 0);
    assert_eq!(
        pushed.error,
        Some(RtpError::FuTypeMismatch {
            nal_type: 1,
            expected: 5
        })
    );
}

#[test]
fn annex_b_split_handles_three_and_four_byte_start_codes() {
    let stream = [
        0xff, 0, 0, 0, 1, 0x67, 1, 0, 0, 1, 0x68, 2, 0, 0, 0, 1, 0, 0, 1, 0x65, 3,
    ];
    let units = annex_b_nal_units(&stream);
    assert_eq!(units, [&[0x67, 1][..], &[0x68, 2], &[0x65, 3]]);
}

#[test]
fn packetizer_aggregates_small_units_and_fragments_large_ones() {
    let mut p = Packetizer::new(SSRC, PT, 8, 40).unwrap();
    let mut out = Vec::new();
    p.packetize([SPS, PPS, IDR], 90, &mut out);
    // SPS (6) + PPS (4) do not fit one 8-byte STAP-A (1+2+6+2+4 = 15), so
    // each goes alone; the 9-byte IDR becomes FU-As of 6 data bytes.
    let payloads: Vec<&[u8]> = out.iter().map(|d| &d[HEADER_LEN..]).collect();
    assert_eq!(payloads[0], SPS);
    assert_eq!(payloads[1], PPS);
    assert_eq!(
        payloads[2],
        [0x7c, 0x85, 0x88, 0x84, 0x00, 0x33, 0xff, 0x10]
    );
    assert_eq!(payloads[3], [0x7c, 0x45, 0x20, 0x30]);
    let markers: Vec<bool> = out.iter().map(|d| d[1] & 0x80 != 0).collect();
    assert_eq!(markers, [false, false, false, true]);
    let seqs: Vec<u16> = out
        .iter()
        .map(|d| u16::from_be_bytes([d[2], d[3]]))
        .collect();
    assert_eq!(seqs, [40, 41, 42, 43]);

    let mut p = Packetizer::new(SSRC, PT, DEFAULT_MAX_PAYLOAD_LEN, 0).unwrap();
    out.clear();
    p.packetize([SPS, PPS, IDR], 90, &mut out);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0][HEADER_LEN], 0x78, "one STAP-A with NRI 3");
    assert_eq!(out[0][1], 0x80 | PT);
}

#[test]
fn packetizer_refuses_bad_settings() {
    assert_eq!(
        Packetizer::new(SSRC, PT, 2, 0).unwrap_err(),
        PacketizerError::MaxPayloadLen { max_payload_len: 2 }
    );
    assert_eq!(
        Packetizer::new(SSRC, 128, 1400, 0).unwrap_err(),
        PacketizerError::PayloadType { payload_type: 128 }
    );
}

#[test]
fn capture_clock_takes_the_fastest_transit_and_never_passes_arrival() {
    let mut clock = CaptureClock::new();
    // Media time 0, 33.3 ms, 66.7 ms … (3000 ticks); transit 9, 5, 7, 5 ms.
    let transit_ms = [9u64, 5, 7, 5];
    let mut captures = Vec::new();
    for (k, t) in transit_ms.iter().enumerate() {
        let media_ns = k as u64 * 33_333_333;
        let arrival = 1_000_000_000 + media_ns + t * 1_000_000;
        let capture = clock.capture_ns(k as u64 * 3000, arrival);
        assert!(capture <= arrival);
        captures.push(capture);
    }
    // After the 5 ms picture the offset is 1 s + 5 ms; the first one had to
    // use its own 9 ms transit.
    assert_eq!(captures[0], 1_009_000_000);
    assert_eq!(captures[1], 1_000_000_000 + 33_333_333 + 5_000_000);
    // Picture 2 (transit 7 ms) uses the 5 ms offset plus 1000 ppm of the
    // 35.3 ms since: 35 µs.
    let crept = (2 * 33_333_333 + 7_000_000 - (33_333_333 + 5_000_000)) / 1000;
    assert_eq!(captures[2], 1_000_000_000 + 66_666_666 + 5_000_000 + crept);
}

/// With the stream's shortest latency known, every capture time is that
/// much earlier than without it.
#[test]
fn capture_clock_takes_the_fastest_picture_as_late_as_the_known_minimum_latency() {
    let mut plain = CaptureClock::new();
    let mut known = CaptureClock::with_min_latency_ns(50_000_000);
    for (k, transit_ms) in [120u64, 60, 90, 60, 200].into_iter().enumerate() {
        let media_ns = k as u64 * 66_666_666;
        let arrival = 1_000_000_000 + media_ns + transit_ms * 1_000_000;
        let without = plain.capture_ns(k as u64 * 6000, arrival);
        let with = known.capture_ns(k as u64 * 6000, arrival);
        assert_eq!(without - with, 50_000_000, "picture {k}");
    }
}

#[test]
fn capture_clock_follows_a_slow_drift_upwards() {
    let mut clock = CaptureClock::new();
    // The drone's clock runs 200 ppm slow, so transit seems to grow by 20 ms
    // over 100 s; transit alternates between 4 and 10 ms.
    let mut last_lag_ns = 0;
    for k in 0..3000u64 {
        let media_ns = k * 33_333_333;
        let transit_ns = if k % 2 == 0 { 4_000_000 } else { 10_000_000 };
        let arrival = media_ns + media_ns / 5000 + transit_ns;
        let capture = clock.capture_ns(k * 3000, arrival);
        last_lag_ns = arrival - capture;
    }
    // The last (slow) picture is seen 6 ms behind the fast one before it,
    // less the 1000 ppm creep over the 39 ms between them; a fixed minimum
    // would put it 26 ms behind by now.
    assert!(
        (5_950_000..6_000_000).contains(&last_lag_ns),
        "lag {last_lag_ns} ns"
    );
}

#[test]
fn rtp_timestamp_from_ns_is_90_khz_and_wraps() {
    assert_eq!(rtp_timestamp_from_ns(1_000_000_000), 90_000);
    assert_eq!(rtp_timestamp_from_ns(33_333_334), 3000);
    let wrap_ns = (1u128 << 32) * 1_000_000_000 / 90_000;
    assert_eq!(rtp_timestamp_from_ns(wrap_ns as u64 + 11_112), 1);
}

fn arb_nal() -> impl Strategy<Value = Vec<u8>> {
    // A NAL header with a slice, IDR, PPS or SEI type, then a body. SPS only
    // comes first in an access unit (see `arb_access_unit`), as H.264 orders.
    (
        prop::sample::select(vec![0x41u8, 0x65, 0x68, 0x06]),
        prop::collection::vec(1u8..=255, 0..3000),
    )
        .prop_map(|(header, mut body)| {
            body.insert(0, header);
            body
        })
}

/// An access unit that begins with an SPS, then 0–3 other units; the very
/// first one of a stream also holds an IDR slice so that decoding starts.
fn arb_access_units(max_units: usize) -> impl Strategy<Value = Vec<Vec<Vec<u8>>>> {
    prop::collection::vec(
        (
            prop::collection::vec(1u8..=255, 1..40),
            prop::collection::vec(arb_nal(), 0..4),
        ),
        1..max_units,
    )
    .prop_map(|units| {
        units
            .into_iter()
            .enumerate()
            .map(|(k, (mut sps, rest))| {
                sps.insert(0, 0x67);
                let mut nals = vec![sps];
                if k == 0 {
                    nals.push(IDR.to_vec());
                }
                nals.extend(rest);
                nals
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn arbitrary_datagrams_never_panic(datagrams in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..64), 0..40)) {
        let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
        for (k, datagram) in datagrams.iter().enumerate() {
            let _ = d.push(datagram, k as u64);
        }
        let _ = datagrams.iter().map(|d| annex_b_nal_units(d).len()).sum::<usize>();
    }

    #[test]
    fn rtp_shaped_garbage_never_panics(
        payloads in prop::collection::vec((any::<u16>(), any::<bool>(), prop::collection::vec(any::<u8>(), 1..40)), 0..40),
    ) {
        // Valid headers with random payloads reach the H.264 parsing.
        let mut d = Depacketizer::new(GapPolicy::WaitForIdr, PT);
        for (seq, marker, payload) in &payloads {
            let _ = d.push(&packet(*seq, u32::from(*seq / 4), *marker, payload), 0);
        }
    }

    #[test]
    fn packetize_then_depacketize_round_trips(
        units in arb_access_units(6),
        max_payload_len in 3usize..1500,
        first_seq in any::<u16>(),
        first_ts in any::<u32>(),
    ) {
        let mut p = Packetizer::new(SSRC, PT, max_payload_len, first_seq).unwrap();
        let mut d = Depacketizer::new(GapPolicy::DropAccessUnit, PT);
        for (k, nals) in units.iter().enumerate() {
            let ts = first_ts.wrapping_add(3000 * k as u32);
            let mut out = Vec::new();
            p.packetize(nals.iter().map(Vec::as_slice), ts, &mut out);
            let mut got = Vec::new();
            for datagram in &out {
                prop_assert!(datagram.len() <= HEADER_LEN + max_payload_len);
                let pushed = d.push(datagram, 0);
                prop_assert_eq!(pushed.error, None);
                got.extend(pushed.access_units);
            }
            prop_assert_eq!(got.len(), 1);
            let expected: Vec<&[u8]> = nals.iter().map(Vec::as_slice).collect();
            prop_assert_eq!(&got[0].annex_b, &annex_b(&expected));
            prop_assert_eq!(got[0].timestamp_90khz, u64::from(first_ts) + 3000 * k as u64);
        }
        prop_assert_eq!(d.stats().lost_packets, 0);
    }

    #[test]
    fn under_loss_every_emitted_access_unit_is_intact(
        units in arb_access_units(12),
        max_payload_len in 3usize..600,
        keep in prop::collection::vec(prop::bool::weighted(0.85), 400),
        policy in prop::sample::select(vec![GapPolicy::WaitForIdr, GapPolicy::DropAccessUnit]),
    ) {
        let mut p = Packetizer::new(SSRC, PT, max_payload_len, 65_000).unwrap();
        let mut d = Depacketizer::new(policy, PT);
        let mut sent = std::collections::HashMap::new();
        let mut k_packet = 0;
        for (k, nals) in units.iter().enumerate() {
            let ts = 3000 * k as u32;
            let expected: Vec<&[u8]> = nals.iter().map(Vec::as_slice).collect();
            sent.insert(u64::from(ts), annex_b(&expected));
            let mut out = Vec::new();
            p.packetize(expected.iter().copied(), ts, &mut out);
            for datagram in &out {
                let kept = keep.get(k_packet).copied().unwrap_or(true);
                k_packet += 1;
                if !kept {
                    continue;
                }
                for au in d.push(datagram, 0).access_units {
                    prop_assert_eq!(Some(&au.annex_b), sent.get(&au.timestamp_90khz));
                }
            }
        }
    }

    #[test]
    fn keeping_intact_slices_under_loss_emits_only_sent_nal_units_in_order(
        units in arb_access_units(12),
        max_payload_len in 3usize..600,
        keep in prop::collection::vec(prop::bool::weighted(0.85), 400),
    ) {
        let mut p = Packetizer::new(SSRC, PT, max_payload_len, 65_000).unwrap();
        let mut d = Depacketizer::new(GapPolicy::KeepIntactSlices, PT);
        let mut sent = std::collections::HashMap::new();
        let mut k_packet = 0;
        for (k, nals) in units.iter().enumerate() {
            let ts = 3000 * k as u32;
            sent.insert(u64::from(ts), nals.clone());
            let mut out = Vec::new();
            p.packetize(nals.iter().map(Vec::as_slice), ts, &mut out);
            for datagram in &out {
                let kept = keep.get(k_packet).copied().unwrap_or(true);
                k_packet += 1;
                if !kept {
                    continue;
                }
                for au in d.push(datagram, 0).access_units {
                    // Bodies hold no zero byte, so the split is exact.
                    let got = annex_b_nal_units(&au.annex_b);
                    // One loss count per NAL unit, and a loss counted
                    // exactly when something is missing.
                    prop_assert_eq!(au.lost_before_nal.len(), got.len());
                    let counted = au.lost_before_nal.iter().any(|&n| n > 0) || au.lost_after_last_nal > 0;
                    prop_assert_eq!(counted, au.is_partial);
                    let expected = &sent[&au.timestamp_90khz];
                    let mut rest = expected.iter();
                    for nal in got {
                        prop_assert!(rest.any(|e| e.as_slice() == nal), "NAL not sent, or out of order");
                    }
                }
            }
        }
    }
}
