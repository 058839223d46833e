//! Encoder → decoder round trips on test pictures, checked by PSNR against
//! the source, and the cropping rule.

use super::*;
use crate::rtp::START_CODE;

/// Peak signal-to-noise ratio of two 8-bit images of the same size, dB.
pub(crate) fn psnr_db(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let sse: f64 = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
        .sum();
    let mse = sse / a.len() as f64;
    10.0 * (255.0f64 * 255.0 / mse.max(1e-12)).log10()
}

fn annex_b(picture: &EncodedPicture) -> Vec<u8> {
    let mut out = Vec::new();
    for nal in &picture.nal_units {
        out.extend_from_slice(&START_CODE);
        out.extend_from_slice(nal);
    }
    out
}

#[test]
fn encode_then_decode_856x480_matches_the_source() {
    let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    for index in 0..8 {
        let source = test_pattern(856, 480, index, u64::from(index) * 33_333_333);
        let picture = encoder.encode(&source).unwrap();
        assert_eq!(picture.is_idr, index == 0, "frame {index}");
        let types: Vec<u8> = picture.nal_units.iter().map(|n| n[0] & 0x1f).collect();
        if index == 0 {
            assert_eq!(types[..2], [7, 8], "SPS, PPS first");
            assert!(
                types[2..].iter().all(|&t| t == 5),
                "then IDR slices: {types:?}"
            );
            assert!(types.len() > 3, "856×480 takes several 1200-byte slices");
        } else {
            assert!(types.iter().all(|&t| t == 1), "P slices: {types:?}");
        }
        for nal in &picture.nal_units {
            assert!(
                nal.len() <= crate::rtp::DEFAULT_MAX_PAYLOAD_LEN,
                "slice of {} B",
                nal.len()
            );
        }
        let frame = decoder
            .decode(&annex_b(&picture), 1234 + u64::from(index))
            .unwrap()
            .expect("a complete access unit decodes at once");
        assert_eq!((frame.width_px, frame.height_px), (856, 480));
        assert_eq!(frame.t_ns, 1234 + u64::from(index));
        let psnr = psnr_db(&frame.bgr, &source.bgr);
        assert!(psnr > 30.0, "frame {index}: PSNR {psnr:.1} dB");
    }
}

#[test]
fn a_larger_coded_picture_is_cut_to_its_top_left_856x480() {
    // 864×480 is the Bebop's coded width; pretend its SPS had no cropping.
    let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let source = test_pattern(864, 496, 0, 0);
    let frame = decoder
        .decode(&annex_b(&encoder.encode(&source).unwrap()), 0)
        .unwrap()
        .unwrap();
    assert_eq!((frame.width_px, frame.height_px), (856, 480));
    let top_left: Vec<u8> = source
        .bgr
        .chunks_exact(864 * 3)
        .take(480)
        .flat_map(|row| row[..856 * 3].iter().copied())
        .collect();
    let psnr = psnr_db(&frame.bgr, &top_left);
    assert!(psnr > 30.0, "PSNR {psnr:.1} dB");
}

#[test]
fn parameter_sets_alone_give_no_frame_and_garbage_no_panic() {
    let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
    let picture = encoder.encode(&test_pattern(64, 48, 0, 0)).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let mut headers = Vec::new();
    for nal in &picture.nal_units[..2] {
        headers.extend_from_slice(&START_CODE);
        headers.extend_from_slice(nal);
    }
    assert_eq!(decoder.decode(&headers, 0).unwrap(), None);
    let mut garbage = START_CODE.to_vec();
    garbage.extend_from_slice(&[0x65, 0xff, 0x00, 0x13, 0x77, 0x01]);
    let mut decoder = H264Decoder::bebop().unwrap();
    assert!(matches!(
        decoder.decode(&garbage, 0),
        Err(CodecError::Decode { .. }) | Ok(None)
    ));
}

#[test]
fn the_encoder_refuses_bad_frames_and_settings() {
    let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
    let mut odd = test_pattern(64, 48, 0, 0);
    odd.width_px = 63;
    assert_eq!(
        encoder.encode(&odd),
        Err(CodecError::FrameSize {
            width_px: 63,
            height_px: 48
        })
    );
    let mut short = test_pattern(64, 48, 0, 0);
    short.bgr.pop();
    assert_eq!(
        encoder.encode(&short),
        Err(CodecError::FrameBytes {
            expected_bytes: 64 * 48 * 3,
            actual_bytes: 64 * 48 * 3 - 1
        })
    );
    let nan = EncoderSettings {
        frame_rate_hz: f32::NAN,
        ..EncoderSettings::default()
    };
    assert!(matches!(
        H264Encoder::new(nan),
        Err(CodecError::Setting {
            field: "frame_rate_hz",
            ..
        })
    ));
    assert!(matches!(
        H264Decoder::new(0, 480),
        Err(CodecError::OutputSize {
            max_width_px: 0,
            ..
        })
    ));
}

#[test]
fn force_idr_makes_the_next_picture_an_idr() {
    let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
    let kinds: Vec<bool> = (0..4)
        .map(|i| {
            if i == 2 {
                encoder.force_idr();
            }
            encoder.encode(&test_pattern(64, 48, i, 0)).unwrap().is_idr
        })
        .collect();
    assert_eq!(kinds, [true, false, true, false]);
}

mod corrupt {
    use super::*;
    use proptest::prelude::*;
    use std::sync::OnceLock;

    /// Six 128×96 access units (IDR + 5 P), encoded once.
    fn stream() -> &'static [Vec<u8>] {
        static STREAM: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
        STREAM.get_or_init(|| {
            let mut encoder = H264Encoder::new(EncoderSettings::default()).unwrap();
            (0..6)
                .map(|i| annex_b(&encoder.encode(&test_pattern(128, 96, i, 0)).unwrap()))
                .collect()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// Bytes from the network reach the C decoder: corrupted access
        /// units and random NAL units give frames or errors, never a panic
        /// or a crash, and every frame has the size its buffer says.
        #[test]
        fn corrupted_access_units_never_panic(
            flips in prop::collection::vec((0usize..6, any::<prop::sample::Index>(), any::<u8>()), 0..12),
            random_nal in prop::collection::vec(any::<u8>(), 0..200),
        ) {
            let mut units: Vec<Vec<u8>> = stream().to_vec();
            for (unit, at, xor) in flips {
                let len = units[unit].len();
                // Keep the first start code so that the unit stays Annex-B.
                let at = START_CODE.len() + at.index(len - START_CODE.len());
                units[unit][at] ^= xor;
            }
            let mut extra = START_CODE.to_vec();
            extra.extend_from_slice(&random_nal);
            units.insert(3, extra);
            let mut decoder = H264Decoder::bebop().unwrap();
            for unit in &units {
                if let Ok(Some(frame)) = decoder.decode(unit, 0) {
                    prop_assert_eq!(
                        frame.bgr.len(),
                        frame.width_px as usize * frame.height_px as usize * 3
                    );
                }
            }
        }
    }
}

#[test]
fn after_a_picture_lost_a_slice_decoding_goes_on_with_concealment() {
    let settings = EncoderSettings {
        max_slice_bytes: Some(500),
        ..EncoderSettings::default()
    };
    let mut encoder = H264Encoder::new(settings).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let mut psnrs = Vec::new();
    for i in 0..6u32 {
        let source = test_pattern(256, 192, i, 0);
        let mut picture = encoder.encode(&source).unwrap();
        if i == 2 {
            assert!(picture.nal_units.len() > 2, "P frame of several slices");
            picture.nal_units.remove(1);
        }
        let decoded = decoder.decode(&annex_b(&picture), u64::from(i)).unwrap();
        psnrs.push(decoded.map(|frame| psnr_db(&frame.bgr, &source.bgr)));
    }
    // OpenH264 keeps the incomplete picture back, then decodes every later
    // one, concealing what the damaged reference lacks, instead of refusing
    // them all until the next IDR.
    assert!(
        psnrs[..2].iter().all(|p| p.is_some_and(|p| p > 30.0)),
        "{psnrs:?}"
    );
    assert_eq!(psnrs[2], None);
    assert!(
        psnrs[3..].iter().all(|p| p.is_some_and(|p| p > 15.0)),
        "{psnrs:?}"
    );
    assert_eq!(decoder.concealed_frames(), 3);
}

#[test]
fn under_twenty_percent_slice_loss_no_access_unit_is_refused() {
    // 856x480 in slices of one datagram each, as the emulator streams it;
    // every slice (SPS and PPS kept) lost with probability 0.2 from a
    // fixed sequence (a multiplicative hash of the slice's index).
    let mut encoder = H264Encoder::new(EncoderSettings {
        idr_interval_frames: 5,
        ..EncoderSettings::default()
    })
    .unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let (mut refused, mut decoded, mut slice) = (0, 0, 0u64);
    for i in 0..60u32 {
        let source = test_pattern(856, 480, i, 0);
        let mut picture = encoder.encode(&source).unwrap();
        picture.nal_units.retain(|nal| {
            let kind = nal.first().map_or(0, |b| b & 0x1f);
            slice += 1;
            let draw = slice.wrapping_mul(0x9e37_79b9_7f4a_7c15) >> 54;
            !matches!(kind, 1 | 5) || draw >= 205 // 205 / 1024 = 0.2
        });
        match decoder.decode(&annex_b(&picture), u64::from(i)) {
            Ok(Some(_)) => decoded += 1,
            Ok(None) => {}
            Err(_) => refused += 1,
        }
    }
    // Refused pictures sent the receiver to wait for an IDR (58 of 60 were
    // refused before). Nearly every picture here lost a slice, and
    // OpenH264 holds such a picture back even when it concealed it.
    assert_eq!(refused, 0, "{decoded} decoded");
}

#[test]
fn after_an_idr_lost_a_slice_the_next_pictures_still_decode() {
    let settings = EncoderSettings {
        max_slice_bytes: Some(500),
        ..EncoderSettings::default()
    };
    let mut encoder = H264Encoder::new(settings).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let mut outcomes = Vec::new();
    for i in 0..8u32 {
        let source = test_pattern(256, 192, i, 0);
        let mut picture = encoder.encode(&source).unwrap();
        if i == 0 {
            assert!(picture.is_idr);
            // SPS, PPS, then the IDR's slices: lose one of them.
            assert!(picture.nal_units.len() > 4, "IDR of several slices");
            picture.nal_units.remove(3);
        }
        outcomes.push(
            decoder
                .decode(&annex_b(&picture), u64::from(i))
                .map(|frame| frame.map(|f| psnr_db(&f.bgr, &source.bgr))),
        );
    }
    assert!(
        outcomes.iter().all(Result::is_ok),
        "no access unit refused: {outcomes:?}"
    );
    let decoded = outcomes
        .iter()
        .filter(|o| matches!(o, Ok(Some(p)) if *p > 15.0))
        .count();
    assert!(decoded >= 6, "{outcomes:?}");
}
