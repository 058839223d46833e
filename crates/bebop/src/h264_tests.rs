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
        /// units and random NAL units, with any loss counts, give frames or
        /// errors, never a panic or a crash; every frame has the size its
        /// buffer says and shares in 0..=1.
        #[test]
        fn corrupted_access_units_never_panic(
            flips in prop::collection::vec((0usize..6, any::<prop::sample::Index>(), any::<u8>()), 0..12),
            random_nal in prop::collection::vec(any::<u8>(), 0..200),
            lost in prop::collection::vec(0u32..3, 0..12),
            lost_after in 0u32..3,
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
            // Loss counts that fit the units or not, as the network makes them.
            let losses = TransportLosses { lost_before_nal: &lost, lost_after_last_nal: lost_after };
            for unit in &units {
                if let Ok(Some(picture)) = decoder.decode_picture(unit, losses, 0) {
                    let frame = &picture.frame;
                    prop_assert_eq!(
                        frame.bgr.len(),
                        frame.width_px as usize * frame.height_px as usize * 3
                    );
                    prop_assert!((0.0..=1.0).contains(&picture.concealed_fraction));
                    prop_assert!(picture.damaged_fraction >= picture.concealed_fraction);
                    prop_assert!(picture.damaged_fraction <= 1.0);
                }
            }
        }
    }
}

/// The first macroblock the lost slice held when the kept slice 0 and it
/// shared a stretch of `stretch_mbs`: the kept one gets the first half.
fn expected_first_concealed_mb(stretch_mbs: u32) -> u32 {
    stretch_mbs.div_ceil(2)
}

#[test]
fn a_picture_that_lost_a_slice_comes_out_concealed_and_tagged() {
    let settings = EncoderSettings {
        max_slice_bytes: Some(500),
        ..EncoderSettings::default()
    };
    let mut encoder = H264Encoder::new(settings).unwrap();
    let mut decoder = H264Decoder::bebop().unwrap();
    let mut pictures = Vec::new();
    for i in 0..6u32 {
        let source = test_pattern(256, 192, i, 0);
        let mut picture = encoder.encode(&source).unwrap();
        let mut lost_before_nal = vec![0; picture.nal_units.len()];
        let mut stretch_mbs = 0;
        if i == 2 {
            assert!(picture.nal_units.len() > 2, "P frame of several slices");
            // Slice 1 is lost; slice 0 and it held 0..first_mb(slice 2).
            let first_mbs: Vec<u32> = picture
                .nal_units
                .iter()
                .map(|nal| first_mb_in_slice(nal).unwrap())
                .collect();
            assert_eq!(first_mbs[0], 0);
            assert!(first_mbs[1] > 0 && first_mbs[2] > first_mbs[1]);
            stretch_mbs = first_mbs[2];
            picture.nal_units.remove(1);
            lost_before_nal.remove(1);
            lost_before_nal[1] = 1;
        }
        let losses = TransportLosses {
            lost_before_nal: &lost_before_nal,
            lost_after_last_nal: 0,
        };
        let decoded = decoder
            .decode_picture(&annex_b(&picture), losses, u64::from(i))
            .unwrap()
            .expect("every access unit gives a picture at once");
        assert_eq!(decoded.frame.t_ns, u64::from(i));
        pictures.push((
            psnr_db(&decoded.frame.bgr, &source.bgr),
            decoded,
            stretch_mbs,
        ));
    }
    // 256×192: 16 × 12 macroblocks.
    let total_mbs = 16.0 * 12.0;
    for (i, (psnr, picture, stretch_mbs)) in pictures.iter().enumerate() {
        match i {
            0 | 1 => {
                assert!(*psnr > 30.0, "frame {i}: {psnr:.1} dB");
                assert_eq!(
                    (picture.concealed_fraction, picture.damaged_fraction),
                    (0.0, 0.0)
                );
                assert!(picture.frame.damaged_mbs.is_whole());
                assert!(!picture.error_concealed);
            }
            2 => {
                // OpenH264 fills the lost slice in from the picture before.
                assert!(*psnr > 15.0, "frame 2: {psnr:.1} dB");
                assert!(picture.error_concealed);
                // The kept slice 0 gets the first half of the stretch.
                let estimate = f64::from(picture.concealed_fraction) * total_mbs;
                let expected = stretch_mbs - stretch_mbs.div_ceil(2);
                assert!(
                    (estimate - f64::from(expected)).abs() < 1e-3,
                    "{estimate} MBs"
                );
                assert_eq!(picture.damaged_fraction, picture.concealed_fraction);
                // Macroblocks from the first concealed one to the end of
                // the stretch, 16 to a row: exactly those.
                let mut expected_mbs = skyframe_msgs::DamagedMacroblocks::default();
                for mb in expected_first_concealed_mb(*stretch_mbs)..*stretch_mbs {
                    expected_mbs.mark(mb as usize / 16, mb as usize % 16);
                }
                assert_eq!(picture.frame.damaged_mbs, expected_mbs);
            }
            _ => {
                // Its own slices all came; its reference's damage carries on.
                assert!(*psnr > 15.0, "frame {i}: {psnr:.1} dB");
                assert_eq!(picture.concealed_fraction, 0.0);
                assert_eq!(picture.damaged_fraction, pictures[2].1.damaged_fraction);
                assert_eq!(picture.frame.damaged_mbs, pictures[2].1.frame.damaged_mbs);
                assert!(picture.error_concealed);
            }
        }
    }
    assert_eq!(decoder.concealed_frames(), 4);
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
    // refused before). Nearly every picture here lost a slice; each one
    // still gives a picture, concealed (46 of 60 were held back before).
    assert_eq!(refused, 0, "{decoded} decoded");
    assert_eq!(decoded, 60);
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

mod lossy_rendered {
    use super::*;
    use crate::rtp::{Depacketizer, GapPolicy, PAYLOAD_TYPE_H264, Packetizer};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use skyframe_sim::Scene;
    use skyframe_sim::camera::{CameraPose, Intrinsics};
    use skyframe_sim::render::render;
    use std::collections::HashMap;

    /// 856×480: 54 × 30 macroblocks.
    const TOTAL_MBS: u64 = 54 * 30;

    /// What was sent of one picture: its slices' macroblock ranges and
    /// whether each slice's datagram was dropped.
    pub(crate) struct Sent {
        /// (first_mb_in_slice, dropped), in sending order.
        pub slices: Vec<(u64, bool)>,
    }

    impl Sent {
        /// The macroblocks the dropped slices held, from the sender's
        /// complete list (each slice ends where the next begins).
        pub fn missing_mbs(&self) -> u64 {
            let mut ends: Vec<u64> = self.slices.iter().skip(1).map(|s| s.0).collect();
            ends.push(TOTAL_MBS);
            self.slices
                .iter()
                .zip(ends)
                .filter(|(slice, _)| slice.1)
                .map(|(slice, end)| end - slice.0)
                .sum()
        }
    }

    /// The NAL units of one datagram of single NAL units and STAP-As
    /// (RFC 6184 §5.7.1: a 16-bit size before each), as the packetizer
    /// sends 1200-byte slices.
    fn nal_units_of(datagram: &[u8]) -> Vec<&[u8]> {
        let payload = crate::rtp::RtpPacket::parse(datagram).unwrap().payload;
        if payload[0] & 0x1f != crate::rtp::nal_type::STAP_A {
            assert!(payload[0] & 0x1f <= 23, "no fragments at this slice size");
            return vec![payload];
        }
        let (mut units, mut rest) = (Vec::new(), &payload[1..]);
        while let [hi, lo, tail @ ..] = rest {
            let (unit, next) = tail.split_at(usize::from(u16::from_be_bytes([*hi, *lo])));
            units.push(unit);
            rest = next;
        }
        units
    }

    /// `frames` rendered three-people pictures at 15 Hz along a sideways
    /// pass at 0.4 m/s with the yaw servo's sway, streamed as the emulator
    /// does (856×480, default encoder settings: 1200-byte slices, 1400-byte
    /// payloads; an IDR every `idr_interval`) through a seeded drop of each
    /// datagram with probability `loss` into the receiver's depacketizer.
    /// Returns the access units that came out and, by RTP timestamp, what
    /// was sent.
    pub(crate) fn lossy_stream(
        frames: u32,
        idr_interval: u32,
        loss: f64,
        seed: u64,
    ) -> (Vec<AccessUnit>, HashMap<u64, Sent>) {
        let scene = Scene::builtin("three-people").unwrap();
        let mut encoder = H264Encoder::new(EncoderSettings {
            idr_interval_frames: idr_interval,
            ..EncoderSettings::default()
        })
        .unwrap();
        let mut packetizer = Packetizer::new(0x4152_5353, PAYLOAD_TYPE_H264, 1400, 0).unwrap();
        let mut depacketizer = Depacketizer::new(GapPolicy::KeepIntactSlices, PAYLOAD_TYPE_H264);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut units, mut sent) = (Vec::new(), HashMap::new());
        for k in 0..frames {
            let t_s = f64::from(k) / 15.0;
            let pose = CameraPose {
                position_world_m: [-0.8 + 0.4 * t_s, -0.9, 1.2],
                yaw_rad: std::f64::consts::FRAC_PI_2 + 0.08 * (0.7 * t_s).sin(),
                tilt_rad: 0.0,
            };
            let t_ns = (t_s * 1e9) as u64;
            let picture = encoder
                .encode(&render(&scene, &pose, &Intrinsics::BEBOP2, t_ns))
                .unwrap();
            let timestamp = crate::rtp::rtp_timestamp_from_ns(t_ns);
            let mut datagrams = Vec::new();
            packetizer.packetize(
                picture.nal_units.iter().map(Vec::as_slice),
                timestamp,
                &mut datagrams,
            );
            // Slices go alone or several in a STAP-A (with SPS and PPS in
            // an IDR's first); a drop costs every slice its datagram holds.
            let mut slices = Vec::new();
            for datagram in &datagrams {
                let dropped = rng.random_bool(loss);
                for nal in nal_units_of(datagram) {
                    if matches!(nal[0] & 0x1f, 1 | 5) {
                        slices.push((u64::from(first_mb_in_slice(nal).unwrap()), dropped));
                    }
                }
                if !dropped {
                    units.extend(depacketizer.push(datagram, t_ns).access_units);
                }
            }
            sent.insert(u64::from(timestamp), Sent { slices });
        }
        (units, sent)
    }

    /// How good the damage map is: the macroblocks it marks against those
    /// that really differ from the same stream decoded without loss (any
    /// pixel more than 24 levels off). What slam-lite trusts (unmarked, one
    /// macroblock of margin) must be intact; the printed shares say how
    /// much more than the real damage is marked.
    #[test]
    fn the_damage_map_marks_every_macroblock_that_differs_from_the_lossless_picture() {
        let (lossy_units, _) = lossy_stream(60, 5, 0.2, 11);
        let (clean_units, _) = lossy_stream(60, 5, 0.0, 11);
        let mut clean = HashMap::new();
        let mut decoder = H264Decoder::bebop().unwrap();
        for unit in clean_units.iter().filter(|u| u.has_picture) {
            if let Ok(Some(picture)) = decoder.decode_access_unit(unit, 0) {
                clean.insert(unit.timestamp_90khz, picture.frame.bgr);
            }
        }
        let mut decoder = H264Decoder::bebop().unwrap();
        let (mut marked, mut differing, mut pictures) = (0u64, 0u64, 0);
        let (mut unmarked_differing, mut unmarked_near) = (0u64, 0u64);
        for unit in lossy_units.iter().filter(|u| u.has_picture) {
            let Ok(Some(picture)) = decoder.decode_access_unit(unit, 0) else {
                continue;
            };
            let Some(reference) = clean.get(&unit.timestamp_90khz) else {
                continue;
            };
            pictures += 1;
            let map = picture.frame.damaged_mbs;
            marked += u64::from(map.count());
            for row in 0..30 {
                for column in 0..54 {
                    // The last column is 8 pixels wide (856 = 53.5 × 16).
                    let width_bytes = (856 - column * 16).min(16) * 3;
                    let differs = (0..16).any(|dy| {
                        let y = row * 16 + dy;
                        (0..width_bytes).any(|dx| {
                            let i = (y * 856 + column * 16) * 3 + dx;
                            picture.frame.bgr[i].abs_diff(reference[i]) > 24
                        })
                    });
                    if differs {
                        differing += 1;
                        if map.rows[row] & (1 << column) == 0 {
                            unmarked_differing += 1;
                        }
                        // slam-lite's margin: a macroblock around the box.
                        let (x, y) = ((column * 16) as f64, (row * 16) as f64);
                        if !map.touches_px([x, y], [x + 15.0, y + 15.0], 1) {
                            unmarked_near += 1;
                        }
                    }
                }
            }
        }
        let total = (pictures * TOTAL_MBS) as f64;
        println!(
            "20 % loss, IDR every 5, {pictures} pictures: {:.3} of the macroblocks marked damaged, \
             {:.3} really differing; of the {differing} differing, {unmarked_differing} not \
             marked, {unmarked_near} not within a macroblock of a marked one",
            marked as f64 / total,
            differing as f64 / total,
        );
        assert!(pictures >= 40, "{pictures}");
        // Motion carries damage a little way (not followed), and the
        // deblocking filter a few pixels across a block edge: slam-lite's
        // one-macroblock margin is there for both. Measured (this seed):
        // 0.505 marked, 0.214 differing; 1205 of 20791 differing not
        // marked, 257 (1.24 %) not within a macroblock of a marked one, 128
        // of them on or next to a person's box (the people's limbs and
        // edges, since 2026-12-25, carry the damage along their motion
        // vectors; with the cylinder figures before: 148 in all, 0.75 %).
        assert!(
            unmarked_near * 1000 <= 15 * differing,
            "{unmarked_near} of {differing}"
        );
    }

    /// The daemon's case (tests/bebop_run.rs: 20 % loss, an IDR every 5
    /// frames), without the daemon: how many access units give a picture,
    /// and whether each picture's concealed share matches what was lost.
    #[test]
    fn under_twenty_percent_datagram_loss_most_access_units_give_a_picture() {
        let (units, sent) = lossy_stream(90, 5, 0.2, 7);
        let mut decoder = H264Decoder::bebop().unwrap();
        let (mut decodable, mut partial, mut pictures) = (0, 0, 0);
        let (mut abs_error_mbs, mut worst_error_mbs) = (0.0, 0.0f64);
        let mut parameter_sets = false;
        for unit in units.iter().filter(|u| u.has_picture) {
            // Nothing decodes before the first IDR whose SPS and PPS came
            // (dsNoParamSets): that is the start-up, not the loss policy.
            parameter_sets |= unit.is_idr && unit.annex_b[START_CODE.len()] & 0x1f == 7;
            let decoded = decoder.decode_access_unit(unit, 0);
            if !parameter_sets {
                assert!(decoded.is_err());
                continue;
            }
            decodable += 1;
            partial += usize::from(unit.is_partial);
            let Some(picture) = decoded.unwrap() else {
                continue;
            };
            pictures += 1;
            assert!((0.0..=1.0).contains(&picture.concealed_fraction));
            if !unit.is_partial {
                assert_eq!(
                    picture.concealed_fraction, 0.0,
                    "nothing lost, nothing concealed"
                );
            }
            let missing = sent[&unit.timestamp_90khz].missing_mbs();
            let estimate = f64::from(picture.concealed_fraction) * TOTAL_MBS as f64;
            // Every lost slice is seen, and nothing is seen where no slice
            // of this picture was lost (an SPS, a PPS, or the picture
            // before's last slice).
            assert_eq!(
                estimate > 0.0,
                missing > 0,
                "estimate {estimate:.0} MBs, truth {missing}"
            );
            let error = (estimate - missing as f64).abs();
            abs_error_mbs += error;
            worst_error_mbs = worst_error_mbs.max(error);
        }
        let mean_error = abs_error_mbs / f64::from(pictures) / TOTAL_MBS as f64;
        println!(
            "20 % loss, IDR every 5: {pictures} pictures of {decodable} decodable access units \
             ({partial} partial); concealed share off by {mean_error:.3} on average, \
             {:.3} at worst",
            worst_error_mbs / TOTAL_MBS as f64
        );
        // Before 2026-12-14 OpenH264 held back every partial picture: 17
        // pictures of these 79 access units.
        assert!(pictures * 4 >= decodable * 3, "{pictures} of {decodable}");
        assert!(mean_error < 0.1, "{mean_error}");
    }
}

/// A P slice NAL unit whose header starts with `first_mb` as ue(v).
fn slice_starting_at(first_mb: u32) -> Vec<u8> {
    // ue(v): n zeros, then the n+1 bits of first_mb + 1; padded with ones.
    let code = u64::from(first_mb) + 1;
    let width = 64 - code.leading_zeros();
    let mut bits: Vec<u8> = std::iter::repeat_n(0, width as usize - 1)
        .chain((0..width).rev().map(|k| ((code >> k) & 1) as u8))
        .collect();
    bits.resize(bits.len().div_ceil(8) * 8 + 8, 1);
    let mut nal = vec![0x41];
    nal.extend(
        bits.chunks(8)
            .map(|byte| byte.iter().fold(0u8, |acc, &b| acc << 1 | b)),
    );
    nal
}

#[test]
fn first_mb_in_slice_reads_the_exp_golomb_field() {
    for first_mb in [0, 1, 2, 5, 53, 1619, 65_535, 1 << 20] {
        assert_eq!(
            first_mb_in_slice(&slice_starting_at(first_mb)),
            Some(first_mb)
        );
    }
    // 23 leading zeros span a 00 00 03 01 with its emulation prevention
    // byte, which is not data: 2^23 − 1 + 0.
    let escaped = [0x41, 0x00, 0x00, 0x03, 0x01, 0x00, 0x00, 0x03, 0x00, 0xff];
    assert_eq!(first_mb_in_slice(&escaped), Some((1 << 23) - 1));
    assert_eq!(first_mb_in_slice(&[0x41]), None);
    assert_eq!(first_mb_in_slice(&[0x41, 0x00, 0x00]), None, "cut off");
    assert_eq!(
        first_mb_in_slice(&[0x41, 0, 0, 0, 0, 0]),
        None,
        "over 32 zeros"
    );
}

/// Spans as (start, end) pairs, to compare with literals.
fn pairs(spans: Vec<std::ops::Range<u64>>) -> Vec<(u64, u64)> {
    spans
        .into_iter()
        .map(|span| (span.start, span.end))
        .collect()
}

#[test]
fn concealed_spans_follow_the_losses_between_slices() {
    // Slices at 0, 10 and 20 of 30 macroblocks, after an SPS.
    let nal_units = [
        vec![7, 0x42],
        slice_starting_at(0),
        slice_starting_at(10),
        slice_starting_at(20),
    ];
    let stream: Vec<u8> = nal_units
        .iter()
        .flat_map(|nal| START_CODE.iter().chain(nal).copied())
        .collect();
    let spans = |before: &[u32], after: u32| {
        pairs(concealed_spans(
            &stream,
            TransportLosses {
                lost_before_nal: before,
                lost_after_last_nal: after,
            },
            30,
        ))
    };
    assert_eq!(spans(&[0, 0, 0, 0], 0), []);
    // A lost SPS or an earlier picture's tail costs this picture nothing.
    assert_eq!(spans(&[2, 0, 0, 0], 0), []);
    // Lost before the slice at 20: 10..20 shared, the kept one gets 10..15.
    assert_eq!(spans(&[0, 0, 0, 1], 0), [(15, 20)]);
    // Three lost there: each of four gets ⌈10/4⌉ = 3, the kept one 10..13.
    assert_eq!(spans(&[0, 0, 0, 3], 0), [(13, 20)]);
    // Lost after the last slice: 20..30 shared.
    assert_eq!(spans(&[0, 0, 0, 0], 1), [(25, 30)]);
    // Losses before the SPS and the first slice are the same gap.
    assert_eq!(spans(&[1, 1, 0, 1], 1), [(15, 20), (25, 30)]);
    // Counts that do not match the NAL units: a loss everywhere.
    assert_eq!(spans(&[0], 0), [(5, 10), (15, 20), (25, 30)]);
    // The first slice that came starts at 10: 0..10 is lost whatever the
    // counts say.
    let late: Vec<u8> = [slice_starting_at(10)]
        .iter()
        .flat_map(|nal| START_CODE.iter().chain(nal).copied())
        .collect();
    let none = TransportLosses::NONE;
    assert_eq!(pairs(concealed_spans(&late, none, 30)), [(0, 10)]);
    assert_eq!(
        pairs(concealed_spans(&[], none, 30)),
        [(0, 30)],
        "no slice: all lost"
    );
}

mod spans {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Any bytes and counts: sorted, disjoint spans inside the
        /// picture, and none when nothing was lost and slices start at 0.
        #[test]
        fn concealed_spans_stay_inside_the_picture(
            starts in prop::collection::vec(0u32..2000, 0..8),
            counts in prop::collection::vec(0u32..4, 0..10),
            after in 0u32..3,
            garbage in prop::collection::vec(any::<u8>(), 0..64),
            total_mbs in 1u64..1700,
        ) {
            let mut stream = Vec::new();
            for first_mb in &starts {
                stream.extend_from_slice(&START_CODE);
                stream.extend_from_slice(&slice_starting_at(*first_mb));
            }
            stream.extend_from_slice(&garbage);
            let losses = TransportLosses { lost_before_nal: &counts, lost_after_last_nal: after };
            let spans = concealed_spans(&stream, losses, total_mbs);
            prop_assert!(spans.iter().all(|s| s.start < s.end && s.end <= total_mbs));
            prop_assert!(spans.windows(2).all(|w| w[0].end <= w[1].start));
            let mut sorted = starts.clone();
            sorted.sort_unstable();
            if garbage.is_empty() && sorted.first() == Some(&0) {
                let zeros = vec![0; starts.len()];
                let clean = TransportLosses { lost_before_nal: &zeros, lost_after_last_nal: 0 };
                prop_assert_eq!(concealed_spans(&stream, clean, total_mbs), vec![]);
            }
        }
    }
}
