//! Video path costs at the Bebop 2's 856×480: RFC 6184 packetize +
//! depacketize of one picture, and OpenH264 decoding to BGR (issue 5 target:
//! datagram-to-decoded-frame p50 ≤ 30 ms; see examples/video_latency.rs for
//! the loopback measurement).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use skyframe_bebop::h264::{EncoderSettings, H264Decoder, H264Encoder, test_pattern};
use skyframe_bebop::rtp::{
    BEBOP_SSRC, DEFAULT_MAX_PAYLOAD_LEN, Depacketizer, GapPolicy, PAYLOAD_TYPE_H264, Packetizer,
    START_CODE,
};
use std::hint::black_box;

const GOP: u32 = 30;

/// One 30-frame GOP (IDR + 29 P) of moving test pictures, as NAL units.
fn encoded_gop() -> Vec<Vec<Vec<u8>>> {
    let mut encoder = H264Encoder::new(EncoderSettings {
        // One slice per picture, as the documented figures were taken.
        max_slice_bytes: None,
        ..EncoderSettings::default()
    })
    .expect("encoder");
    (0..GOP)
        .map(|i| {
            let picture = encoder
                .encode(&test_pattern(856, 480, i, u64::from(i) * 33_333_333))
                .expect("encodes");
            assert_eq!(picture.is_idr, i == 0);
            picture.nal_units
        })
        .collect()
}

fn annex_b(nals: &[Vec<u8>]) -> Vec<u8> {
    nals.iter()
        .flat_map(|nal| START_CODE.iter().chain(nal.iter()).copied())
        .collect()
}

fn video(c: &mut Criterion) {
    let gop = encoded_gop();
    let idr_bytes: usize = gop[0].iter().map(Vec::len).sum();
    let p_bytes: usize = gop[1].iter().map(Vec::len).sum();
    eprintln!("856x480 IDR {idr_bytes} B, first P {p_bytes} B");

    let mut packetizer =
        Packetizer::new(BEBOP_SSRC, PAYLOAD_TYPE_H264, DEFAULT_MAX_PAYLOAD_LEN, 0).expect("valid");
    let mut depacketizer = Depacketizer::new(GapPolicy::DropAccessUnit, PAYLOAD_TYPE_H264);
    let mut ts = 0u32;
    let mut datagrams = Vec::new();
    c.bench_function("rtp_packetize_depacketize_856x480_idr", |b| {
        b.iter(|| {
            ts = ts.wrapping_add(3000);
            datagrams.clear();
            packetizer.packetize(gop[0].iter().map(Vec::as_slice), ts, &mut datagrams);
            let mut units = 0;
            for datagram in &datagrams {
                units += depacketizer.push(black_box(datagram), 0).access_units.len();
            }
            assert_eq!(units, 1);
        })
    });

    let idr = annex_b(&gop[0]);
    let stream: Vec<Vec<u8>> = gop.iter().map(|nals| annex_b(nals)).collect();
    let mut decoder = H264Decoder::bebop().expect("decoder");
    let mut group = c.benchmark_group("h264_decode_856x480");
    group.sample_size(20);
    group.bench_function("idr", |b| {
        b.iter(|| {
            decoder
                .decode(black_box(&idr), 0)
                .expect("decodes")
                .expect("a frame")
        })
    });
    group.throughput(Throughput::Elements(u64::from(GOP)));
    group.bench_function("gop30_per_frame", |b| {
        b.iter(|| {
            for unit in &stream {
                black_box(decoder.decode(unit, 0).expect("decodes").expect("a frame"));
            }
        })
    });
    group.finish();

    let mut encoder = H264Encoder::new(EncoderSettings {
        // One slice per picture, as the documented figures were taken.
        max_slice_bytes: None,
        ..EncoderSettings::default()
    })
    .expect("encoder");
    let pictures: Vec<_> = (0..GOP).map(|i| test_pattern(856, 480, i, 0)).collect();
    let mut i = 0;
    let mut group = c.benchmark_group("h264_encode_856x480");
    group.sample_size(20);
    group.bench_function("frame", |b| {
        b.iter(|| {
            i += 1;
            black_box(
                encoder
                    .encode(&pictures[i % pictures.len()])
                    .expect("encodes"),
            )
        })
    });
    group.finish();
}

criterion_group!(benches, video);
criterion_main!(benches);
