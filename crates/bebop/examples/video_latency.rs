//! Measures the video link on loopback: 856×480 test pictures encoded at
//! 30 fps, sent as RTP to a `VideoReceiver`, and the datagram-to-decoded-frame
//! latency (arrival of a picture's last datagram → BGR frame in the slot).
//!
//! `cargo run -p skyframe-bebop --example video_latency [-- FRAMES [LOSS_PCT
//! [IDR_INTERVAL [keep-slices|wait-idr|drop-au]]]]` (defaults: 300 frames =
//! 10 s, no loss, an IDR every 30 frames, `KeepIntactSlices`; the two other
//! policies send one slice per picture, as they drop whole pictures). With a loss, each datagram is
//! dropped with that probability (seeded, so runs repeat) to show how many
//! pictures survive under each gap policy. Prints the receiver's summaries
//! over the last 256 frames and the sender's encode time.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use skyframe_bebop::h264::{EncoderSettings, test_pattern};
use skyframe_bebop::rtp::GapPolicy;
use skyframe_bebop::video::{VideoReceiver, VideoReceiverConfig, VideoSender, VideoSenderConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let frames: u32 = match args.first() {
        Some(arg) => arg.parse().map_err(|e| format!("FRAMES {arg:?}: {e}"))?,
        None => 300,
    };
    let loss_pct: f64 = match args.get(1) {
        Some(arg) => arg.parse().map_err(|e| format!("LOSS_PCT {arg:?}: {e}"))?,
        None => 0.0,
    };
    if !(0.0..=100.0).contains(&loss_pct) {
        return Err(format!("LOSS_PCT {loss_pct} is outside 0..=100").into());
    }
    let idr_interval_frames: u32 = match args.get(2) {
        Some(arg) => arg
            .parse()
            .map_err(|e| format!("IDR_INTERVAL {arg:?}: {e}"))?,
        None => 30,
    };
    let gap_policy = match args.get(3).map(String::as_str) {
        None | Some("keep-slices") => GapPolicy::KeepIntactSlices,
        Some("wait-idr") => GapPolicy::WaitForIdr,
        Some("drop-au") => GapPolicy::DropAccessUnit,
        Some(other) => {
            return Err(format!("policy {other:?}: keep-slices, wait-idr or drop-au").into());
        }
    };
    let max_slice_bytes = match gap_policy {
        GapPolicy::KeepIntactSlices => EncoderSettings::default().max_slice_bytes,
        GapPolicy::WaitForIdr | GapPolicy::DropAccessUnit => None,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let start = Instant::now();
    let now_ns = Arc::new(move || u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX));
    let receiver = VideoReceiver::spawn(
        VideoReceiverConfig {
            bind: "127.0.0.1".parse()?,
            port: 0,
            gap_policy,
            ..VideoReceiverConfig::default()
        },
        now_ns,
    )?;
    let mut sender = VideoSender::new(
        receiver.local_addr(),
        VideoSenderConfig {
            bind: "127.0.0.1:0".parse()?,
            encoder: EncoderSettings {
                idr_interval_frames,
                max_slice_bytes,
                ..EncoderSettings::default()
            },
            ..VideoSenderConfig::default()
        },
    )?;
    // Rendering is not what is measured: render a cycle of pictures first.
    let pictures: Vec<_> = (0..60).map(|i| test_pattern(856, 480, i, 0)).collect();
    let period = Duration::from_nanos(33_333_333);
    let mut encode_ns = Vec::new();
    let mut datagrams = 0usize;
    let mut bytes = 0usize;
    let t0 = Instant::now();
    for i in 0..frames {
        let due = t0 + period * i;
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let mut frame = pictures[i as usize % pictures.len()].clone();
        frame.t_ns = u64::from(i) * 33_333_333;
        let before = Instant::now();
        let packetized = sender.packetize_frame(&frame)?;
        encode_ns.push(before.elapsed().as_nanos() as u64);
        for datagram in &packetized.datagrams {
            if !rng.random_bool(loss_pct / 100.0) {
                sender.send_datagram(datagram)?;
            }
        }
        datagrams += packetized.datagrams.len();
        bytes += packetized.datagrams.iter().map(Vec::len).sum::<usize>();
        // The driver polls the newest frame at about the loop rate.
        receiver.latest();
    }
    std::thread::sleep(Duration::from_millis(200));
    let stats = receiver.stats();
    encode_ns.sort_unstable();
    let ms = |ns: u64| ns as f64 / 1e6;
    println!("loss {loss_pct} %, IDR every {idr_interval_frames} frames, {gap_policy:?}");
    println!(
        "frames sent {frames}, datagrams {datagrams}, {:.0} kbit/s",
        bytes as f64 * 8.0 / (f64::from(frames) / 30.0) / 1e3
    );
    println!(
        "receiver: datagrams {}, frames decoded {} (concealed {}), taken {}, dropped stale {}, dropped decoder-busy {}, decode errors {}, lost packets {}",
        stats.datagrams,
        stats.frames_decoded,
        stats.frames_concealed,
        stats.frames_taken,
        stats.dropped_stale,
        stats.dropped_decoder_busy,
        stats.decode_errors,
        stats.depacketizer.lost_packets
    );
    let l = stats.datagram_to_frame;
    println!(
        "datagram-to-frame over the last {} frames: p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms",
        l.count,
        ms(l.p50_ns),
        ms(l.p90_ns),
        ms(l.max_ns)
    );
    let a = stats.age;
    println!(
        "frame age (lower bound): p50 {:.2} ms, p90 {:.2} ms, max {:.2} ms",
        ms(a.p50_ns),
        ms(a.p90_ns),
        ms(a.max_ns)
    );
    println!(
        "encode + packetize (sender): p50 {:.2} ms, p90 {:.2} ms",
        ms(encode_ns[encode_ns.len() / 2]),
        ms(encode_ns[encode_ns.len() * 9 / 10])
    );
    Ok(())
}
