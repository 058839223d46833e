//! Issue 5 item 3: which in-process H.264 decoder for the Bebop 2 video.
//!
//! The same stream — 60 moving 856×480 test pictures (`skyframe_bebop`'s
//! `test_pattern`) encoded by OpenH264 at 2.5 Mbit/s, constrained baseline,
//! an IDR every 30 frames, written as an Annex-B file — is decoded to 8-bit
//! BGR by both candidates:
//! - OpenCV 4.6's FFmpeg backend (`VideoCapture` on the file, `CAP_FFMPEG`:
//!   the only in-process path 4.6 offers; it reads files, URLs and pipes,
//!   not memory buffers), per `read()`; and the cost of opening the stream
//!   and getting its first frame (FFmpeg probes the stream first);
//! - OpenH264 (`skyframe_bebop::h264::H264Decoder`), per access unit.
//!
//! Before the criterion groups, a live measurement: the stream is written
//! into a FIFO at 30 fps (10 s) while `VideoCapture` reads the FIFO, and each
//! frame's latency from its access unit being written to `read()` returning
//! it is printed (what a live Bebop stream fed to OpenCV would see: FFmpeg's
//! probing, its parser waiting for the next access unit, frame threading).
//! Run: `cargo bench -p skyframe-perception --bench h264_decode -- --warm-up-time 1 --measurement-time 3`.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::hint::black_box;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group};
use opencv::core::Mat;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use skyframe_bebop::h264::{EncoderSettings, H264Decoder, H264Encoder, test_pattern};
use skyframe_bebop::rtp::START_CODE;

const FRAMES: u32 = 60;
const LIVE_FRAMES: u32 = 300;

/// The encoded stream: one Annex-B access unit per picture.
fn encoded_stream(frames: u32) -> Vec<Vec<u8>> {
    let mut encoder = H264Encoder::new(EncoderSettings {
        // One slice per picture, as the documented figures were taken.
        max_slice_bytes: None,
        ..EncoderSettings::default()
    })
    .expect("encoder");
    (0..frames)
        .map(|i| {
            let picture = encoder
                .encode(&test_pattern(856, 480, i, u64::from(i) * 33_333_333))
                .expect("encodes");
            picture
                .nal_units
                .iter()
                .flat_map(|nal| START_CODE.iter().chain(nal.iter()).copied())
                .collect()
        })
        .collect()
}

fn write_stream(units: &[Vec<u8>]) -> PathBuf {
    let path =
        std::env::temp_dir().join(format!("skyframe-h264-bench-{}.h264", std::process::id()));
    std::fs::write(&path, units.concat()).expect("temp dir is writable");
    path
}

fn open(path: &std::path::Path) -> VideoCapture {
    let capture =
        VideoCapture::from_file(path.to_str().expect("utf-8 temp path"), videoio::CAP_FFMPEG)
            .expect("OpenCV opens the file");
    assert!(
        capture.is_opened().expect("is_opened"),
        "FFmpeg backend opens an Annex-B file"
    );
    capture
}

/// Percentile `q` (0–100) of sorted durations, ms.
fn percentile_ms(sorted: &[Duration], q: usize) -> f64 {
    sorted[(sorted.len() - 1) * q / 100].as_secs_f64() * 1e3
}

fn live_fifo_latency() {
    use std::io::Write;
    let units = encoded_stream(LIVE_FRAMES);
    let fifo = std::env::temp_dir().join(format!("skyframe-h264-fifo-{}.h264", std::process::id()));
    let _ = std::fs::remove_file(&fifo);
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo runs");
    assert!(made.success(), "mkfifo {}", fifo.display());
    let writer = {
        let fifo = fifo.clone();
        std::thread::spawn(move || {
            // Blocks until the reader opens the FIFO.
            let mut pipe = std::fs::OpenOptions::new()
                .write(true)
                .open(&fifo)
                .expect("open FIFO");
            let t0 = Instant::now();
            let mut written = Vec::with_capacity(units.len());
            for (k, unit) in units.iter().enumerate() {
                let due = t0 + Duration::from_nanos(33_333_333) * k as u32;
                if let Some(wait) = due.checked_duration_since(Instant::now()) {
                    std::thread::sleep(wait);
                }
                pipe.write_all(unit).expect("write FIFO");
                written.push(Instant::now());
            }
            written
        })
    };
    let opened_at = Instant::now();
    let mut capture = open(&fifo);
    let open_time = opened_at.elapsed();
    let mut frame = Mat::default();
    let mut read_at = Vec::new();
    while capture.read(&mut frame).expect("read") {
        read_at.push(Instant::now());
    }
    let written = writer.join().expect("writer thread");
    let _ = std::fs::remove_file(&fifo);
    // FFmpeg may skip pictures at the start (before it has the parameter
    // sets) but never later on a pipe, and it flushes every picture at the
    // end: the last frame read is the last access unit written.
    let skipped = written.len().saturating_sub(read_at.len());
    let latencies: Vec<Duration> = read_at
        .iter()
        .zip(&written[skipped..])
        .map(|(r, w)| r.saturating_duration_since(*w))
        .collect();
    let steady_from = latencies.len() / 2;
    let mut steady: Vec<Duration> = latencies[steady_from..].to_vec();
    steady.sort_unstable();
    eprintln!(
        "opencv_ffmpeg live FIFO 856x480 @30 fps: open {:.0} ms, {} of {} frames read ({skipped} skipped at the start); first frame {:.0} ms after its write; \
         second half: p50 {:.1} ms, p90 {:.1} ms, max {:.1} ms (write of access unit k -> read() returns frame k)",
        open_time.as_secs_f64() * 1e3,
        read_at.len(),
        written.len(),
        latencies
            .first()
            .map_or(f64::NAN, |d| d.as_secs_f64() * 1e3),
        percentile_ms(&steady, 50),
        percentile_ms(&steady, 90),
        percentile_ms(&steady, 100),
    );
}

fn h264_decode(c: &mut Criterion) {
    let units = encoded_stream(FRAMES);
    let path = write_stream(&units);

    let mut group = c.benchmark_group("h264_decode_856x480_bgr");
    group.sample_size(20);
    group.bench_function("opencv_ffmpeg_read", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut frame = Mat::default();
            let mut capture = open(&path);
            for _ in 0..iters {
                let start = Instant::now();
                let mut got = capture.read(&mut frame).expect("read");
                total += start.elapsed();
                if !got {
                    // End of the file: reopen outside the timed part.
                    capture = open(&path);
                    let start = Instant::now();
                    got = capture.read(&mut frame).expect("read");
                    total += start.elapsed();
                }
                assert!(got);
                assert_eq!(
                    (frame.cols(), frame.rows()),
                    (856, 480),
                    "FFmpeg applies SPS cropping"
                );
            }
            total
        })
    });
    group.bench_function("openh264_decode", |b| {
        let mut decoder = H264Decoder::bebop().expect("decoder");
        let mut next = 0;
        b.iter(|| {
            let frame = decoder
                .decode(black_box(&units[next]), 0)
                .expect("decodes")
                .expect("a frame");
            next = (next + 1) % units.len();
            black_box(frame)
        })
    });
    group.bench_function("opencv_ffmpeg_open_and_first_frame", |b| {
        let mut frame = Mat::default();
        b.iter(|| {
            let mut capture = open(&path);
            assert!(capture.read(&mut frame).expect("read"));
            black_box(frame.rows())
        })
    });
    group.finish();
    let _ = std::fs::remove_file(&path);
}

criterion_group!(benches, h264_decode);

fn main() {
    // `cargo test --all-targets` runs this binary without `--bench`: the
    // 15-second live measurement is for `cargo bench` only.
    if std::env::args().any(|arg| arg == "--bench") {
        live_fifo_latency();
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
