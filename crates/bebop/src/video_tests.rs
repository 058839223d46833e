//! Encoded test pictures → RTP over loopback UDP → decoded frames.

use super::*;
use crate::h264::test_pattern;
use crate::h264::tests::psnr_db;
use std::time::Instant;

fn loopback_config() -> VideoReceiverConfig {
    VideoReceiverConfig {
        bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
        port: 0,
        ..VideoReceiverConfig::default()
    }
}

fn clock() -> NowNs {
    let start = Instant::now();
    Arc::new(move || start.elapsed().as_nanos() as u64)
}

/// Waits (a liveness bound, not a timing check) until `done` holds.
fn wait_for(receiver: &VideoReceiver, done: impl Fn(&VideoStats) -> bool) -> VideoStats {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let stats = receiver.stats();
        if done(&stats) || Instant::now() > deadline {
            return stats;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn frames_sent_over_loopback_decode_to_the_source_pictures() {
    let now_ns = clock();
    let receiver = VideoReceiver::spawn(loopback_config(), Arc::clone(&now_ns)).unwrap();
    let mut sender = VideoSender::new(
        receiver.local_addr(),
        VideoSenderConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..VideoSenderConfig::default()
        },
    )
    .unwrap();
    let sources: Vec<CameraFrame> = (0..6)
        .map(|i| test_pattern(856, 480, i, 1_000_000_000 + u64::from(i) * 33_333_333))
        .collect();
    let mut taken = Vec::new();
    for (i, source) in sources.iter().enumerate() {
        let sent = sender.send_frame(source).unwrap();
        assert_eq!(sent.is_idr, i == 0);
        assert!(sent.datagrams > 1, "856×480 needs FU-A fragments");
        // Take each frame before sending the next, as the driver's poll does.
        wait_for(&receiver, |s| s.frames_decoded > i as u64);
        taken.push(receiver.latest().expect("frame decoded"));
    }
    let stats = receiver.stats();
    assert_eq!(stats.frames_decoded, 6);
    assert_eq!(stats.frames_taken, 6);
    assert_eq!((stats.dropped_stale, stats.decode_errors), (0, 0));
    assert_eq!(stats.depacketizer.lost_packets, 0);
    assert_eq!(stats.datagram_to_frame.count, 6);
    for (k, (frame, source)) in taken.iter().zip(&sources).enumerate() {
        assert_eq!((frame.width_px, frame.height_px), (856, 480));
        let psnr = psnr_db(&frame.bgr, &source.bgr);
        assert!(psnr > 30.0, "frame {k}: PSNR {psnr:.1} dB");
    }
    // Capture times follow the RTP timestamps' order and never lie ahead.
    assert!(taken.windows(2).all(|pair| pair[0].t_ns < pair[1].t_ns));
    assert!(taken.iter().all(|f| f.t_ns <= now_ns()));
}

#[test]
fn an_untaken_frame_is_replaced_and_counted_stale() {
    let receiver = VideoReceiver::spawn(loopback_config(), clock()).unwrap();
    let mut sender = VideoSender::new(receiver.local_addr(), VideoSenderConfig::default()).unwrap();
    let sources: Vec<CameraFrame> = (0..4)
        .map(|i| test_pattern(128, 96, i, u64::from(i) * 33_333_333))
        .collect();
    for source in &sources {
        sender.send_frame(source).unwrap();
    }
    let stats = wait_for(&receiver, |s| s.frames_decoded == 4);
    assert_eq!(stats.frames_decoded, 4);
    assert_eq!(stats.dropped_stale, 3);
    let newest = receiver.latest().unwrap();
    assert!(psnr_db(&newest.bgr, &sources[3].bgr) > 30.0);
    assert_eq!(receiver.latest(), None, "a frame is taken once");
}

#[test]
fn a_lost_datagram_skips_pictures_until_the_next_idr() {
    let wait_for_idr = VideoReceiverConfig {
        gap_policy: GapPolicy::WaitForIdr,
        ..loopback_config()
    };
    let receiver = VideoReceiver::spawn(wait_for_idr, clock()).unwrap();
    let config = VideoSenderConfig {
        encoder: EncoderSettings {
            idr_interval_frames: 4,
            max_slice_bytes: None,
            ..EncoderSettings::default()
        },
        // Small payloads: every picture spans several datagrams.
        max_payload_len: 100,
        ..VideoSenderConfig::default()
    };
    let mut sender = VideoSender::new(receiver.local_addr(), config).unwrap();
    // Frames 0..8: IDRs at 0 and 4. Frame 2 loses its first datagram, so
    // 2 and 3 are lost, and 4 (IDR) onwards decode again.
    for i in 0..8u32 {
        let frame = sender
            .packetize_frame(&test_pattern(256, 192, i, u64::from(i) * 33_333_333))
            .unwrap();
        assert_eq!(frame.is_idr, i % 4 == 0, "frame {i}");
        assert!(frame.datagrams.len() > 1, "frame {i}");
        for (k, datagram) in frame.datagrams.iter().enumerate() {
            if !(i == 2 && k == 0) {
                sender.send_datagram(datagram).unwrap();
            }
        }
        // Let the receiver drain each burst: the socket buffer is the
        // system default (about 90 small loopback datagrams).
        std::thread::sleep(Duration::from_millis(10));
    }
    let stats = wait_for(&receiver, |s| s.frames_decoded == 6);
    assert_eq!(stats.frames_decoded, 6);
    assert_eq!(stats.depacketizer.lost_packets, 1);
    assert_eq!(stats.depacketizer.dropped_damaged, 1);
    assert_eq!(stats.depacketizer.dropped_waiting_idr, 1);
    assert_eq!(stats.decode_errors, 0);
}

#[test]
fn binding_a_port_in_use_is_an_error_naming_the_address() {
    let first = VideoReceiver::spawn(loopback_config(), clock()).unwrap();
    let taken = VideoReceiverConfig {
        port: first.local_addr().port(),
        ..loopback_config()
    };
    match VideoReceiver::spawn(taken, clock()) {
        Err(VideoError::Bind { addr, .. }) => assert_eq!(addr, first.local_addr()),
        other => panic!("expected a bind error, got {other:?}"),
    }
}

#[test]
fn with_intact_slices_pictures_keep_coming_after_a_lost_datagram() {
    let receiver = VideoReceiver::spawn(loopback_config(), clock()).unwrap();
    let config = VideoSenderConfig {
        encoder: EncoderSettings {
            max_slice_bytes: Some(500),
            ..EncoderSettings::default()
        },
        ..VideoSenderConfig::default()
    };
    let mut sender = VideoSender::new(receiver.local_addr(), config).unwrap();
    let sources: Vec<CameraFrame> = (0..6)
        .map(|i| test_pattern(856, 480, i, u64::from(i) * 33_333_333))
        .collect();
    for (i, source) in sources.iter().enumerate() {
        let frame = sender.packetize_frame(source).unwrap();
        assert!(
            frame.datagrams.len() > 1,
            "frame {i}: slices in several datagrams"
        );
        for (k, datagram) in frame.datagrams.iter().enumerate() {
            // Frame 2 loses its second datagram: some of its slices.
            if !(i == 2 && k == 1) {
                sender.send_datagram(datagram).unwrap();
            }
        }
        // Let the receiver drain each burst (default socket buffer).
        std::thread::sleep(Duration::from_millis(10));
    }
    // Under WaitForIdr only frames 0 and 1 would decode (the next IDR is
    // frame 30); here frame 2 is held back and 3–5 come out concealed.
    let stats = wait_for(&receiver, |s| s.frames_decoded >= 5);
    assert_eq!(stats.frames_decoded, 5);
    assert_eq!(stats.frames_concealed, 3);
    assert_eq!(stats.depacketizer.lost_packets, 1);
    assert_eq!(stats.depacketizer.partial_access_units, 1);
    assert_eq!(stats.decode_errors, 0);
    let newest = receiver.latest().unwrap();
    let psnr = psnr_db(&newest.bgr, &sources[5].bgr);
    assert!(psnr > 15.0, "PSNR {psnr:.1} dB");
}
