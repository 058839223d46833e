//! Encoded test pictures → RTP over loopback UDP → decoded frames.

#![allow(clippy::disallowed_methods)] // tests, benches and examples own their files, sockets and clocks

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

/// Six 856×480 frames in 500-byte slices over loopback, frame 2 without
/// its second datagram (some of its slices), each taken before the next is
/// sent: what the receiver offered of each, its stats, and the sources.
fn stream_losing_part_of_frame_2(
    config: VideoReceiverConfig,
) -> (Vec<Option<DecodedPicture>>, VideoStats, Vec<CameraFrame>) {
    let receiver = VideoReceiver::spawn(config, clock()).unwrap();
    let sender_config = VideoSenderConfig {
        encoder: EncoderSettings {
            max_slice_bytes: Some(500),
            ..EncoderSettings::default()
        },
        ..VideoSenderConfig::default()
    };
    let mut sender = VideoSender::new(receiver.local_addr(), sender_config).unwrap();
    let sources: Vec<CameraFrame> = (0..6)
        .map(|i| test_pattern(856, 480, i, u64::from(i) * 33_333_333))
        .collect();
    let mut offered = Vec::new();
    for (i, source) in sources.iter().enumerate() {
        let frame = sender.packetize_frame(source).unwrap();
        assert!(
            frame.datagrams.len() > 1,
            "frame {i}: slices in several datagrams"
        );
        for (k, datagram) in frame.datagrams.iter().enumerate() {
            if !(i == 2 && k == 1) {
                sender.send_datagram(datagram).unwrap();
            }
        }
        wait_for(&receiver, |s| s.frames_decoded > i as u64);
        offered.push(receiver.latest_picture());
    }
    (offered, receiver.stats(), sources)
}

#[test]
fn with_intact_slices_every_picture_comes_out_tagged_with_its_concealed_share() {
    let config = VideoReceiverConfig {
        max_concealed_fraction: 1.0,
        ..loopback_config()
    };
    let (offered, stats, sources) = stream_losing_part_of_frame_2(config);
    // Under WaitForIdr only frames 0 and 1 would decode (the next IDR is
    // frame 30); until 2026-12-14 frame 2 was held back.
    assert_eq!(stats.frames_decoded, 6);
    assert_eq!((stats.frames_partial, stats.dropped_concealed), (1, 0));
    assert_eq!(stats.frames_concealed, 4, "frame 2 and the three after it");
    assert_eq!(stats.depacketizer.lost_packets, 1);
    assert_eq!(stats.depacketizer.partial_access_units, 1);
    assert_eq!(stats.decode_errors, 0);
    for (i, (picture, source)) in offered.iter().zip(&sources).enumerate() {
        let picture = picture.as_ref().expect("every picture offered");
        let psnr = psnr_db(&picture.frame.bgr, &source.bgr);
        let own = picture.concealed_fraction;
        if i == 2 {
            assert!(psnr > 15.0, "frame 2: PSNR {psnr:.1} dB");
            assert!(own > 0.0 && own < 1.0, "{own}");
        } else {
            assert!(
                psnr > if i < 2 { 30.0 } else { 15.0 },
                "frame {i}: PSNR {psnr:.1} dB"
            );
            assert_eq!(own, 0.0, "frame {i} lost nothing");
        }
        // Frames 3–5 are predicted from frame 2's concealed part.
        let inherited = if i >= 2 {
            offered[2].as_ref().unwrap().concealed_fraction
        } else {
            0.0
        };
        assert_eq!(picture.damaged_fraction, inherited, "frame {i}");
    }
}

#[test]
fn a_picture_concealed_over_the_limit_is_decoded_but_not_offered() {
    let config = VideoReceiverConfig {
        max_concealed_fraction: 0.0,
        ..loopback_config()
    };
    let (offered, stats, _) = stream_losing_part_of_frame_2(config);
    assert_eq!(stats.frames_decoded, 6);
    assert_eq!((stats.frames_partial, stats.dropped_concealed), (1, 1));
    let got: Vec<bool> = offered.iter().map(Option::is_some).collect();
    assert_eq!(got, [true, true, false, true, true, true]);
    assert_eq!(stats.frames_taken, 5);
    // A limit on inherited damage drops frame 2 and those after it.
    let config = VideoReceiverConfig {
        max_damaged_fraction: 0.0,
        ..loopback_config()
    };
    let (offered, stats, _) = stream_losing_part_of_frame_2(config);
    let got: Vec<bool> = offered.iter().map(Option::is_some).collect();
    assert_eq!(got, [true, true, false, false, false, false]);
    assert_eq!(stats.dropped_concealed, 4);
}

#[test]
fn a_limit_outside_zero_to_one_is_refused_naming_its_field() {
    for (value, damaged) in [(f32::NAN, false), (1.5, false), (-0.1, true)] {
        let config = if damaged {
            VideoReceiverConfig {
                max_damaged_fraction: value,
                ..loopback_config()
            }
        } else {
            VideoReceiverConfig {
                max_concealed_fraction: value,
                ..loopback_config()
            }
        };
        match VideoReceiver::spawn(config, clock()) {
            Err(VideoError::Fraction { field, .. }) => assert_eq!(
                field,
                if damaged {
                    "max_damaged_fraction"
                } else {
                    "max_concealed_fraction"
                }
            ),
            other => panic!("expected a fraction error, got {other:?}"),
        }
    }
}
