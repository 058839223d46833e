//! slam-lite on the video the emulator streams, without sockets or a clock:
//! a true flight path is rendered at 15 Hz (three-people), encoded as the
//! emulator does (OpenH264, 1200-byte slices, an IDR every 5 pictures),
//! packetized into RTP, each datagram dropped with a seeded probability,
//! depacketized and decoded as the daemon does (damage map included), and
//! tracked with the daemon's bebop_run slam settings and 5 Hz telemetry
//! (dropped with the same probability). Every pose is compared with the
//! truth at its own time, in units of its own sigma: deterministic, so a
//! wrong fix can be found frame by frame.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use skyframe_bebop::h264::{EncoderSettings, H264Decoder, H264Encoder};
use skyframe_bebop::rtp::{Depacketizer, GapPolicy, PAYLOAD_TYPE_H264, Packetizer};
use skyframe_msgs::TelemetryMsg;
use skyframe_msgs::link::FlyingState;
use skyframe_sim::Scene;
use skyframe_sim::camera::{CameraPose, Intrinsics};
use skyframe_slam_lite::PoseSource;

mod common;
use common::marker_map_tracker;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One true state of the drone.
#[derive(Debug, Clone, Copy)]
struct TrueState {
    t_s: f64,
    position_m: [f64; 3],
    velocity_m_s: [f64; 3],
    yaw_rad: f64,
}

/// One tracked pose against the truth at its time.
#[derive(Debug, Clone, Copy)]
struct Compared {
    t_s: f64,
    source: PoseSource,
    state: skyframe_msgs::TrackingState,
    error_m: f64,
    sigma_m: f64,
    position_m: [f64; 3],
    truth_m: [f64; 3],
    /// The pose's yaw less the true yaw, degrees.
    yaw_error_deg: f64,
    damaged_mbs: u32,
    used_fixes: u64,
}

/// Streams `path` (one state per picture, 15 Hz) through the lossy video
/// link into the tracker; returns every pose compared with the truth.
fn track_lossy(path: &[TrueState], loss: f64, seed: u64) -> Vec<Compared> {
    let scene = Scene::builtin("three-people").unwrap();
    let mut tracker = marker_map_tracker(&scene);
    let mut encoder = H264Encoder::new(EncoderSettings {
        idr_interval_frames: 5,
        ..EncoderSettings::default()
    })
    .unwrap();
    let mut packetizer = Packetizer::new(0x4152_5353, PAYLOAD_TYPE_H264, 1400, 0).unwrap();
    let mut depacketizer = Depacketizer::new(GapPolicy::KeepIntactSlices, PAYLOAD_TYPE_H264);
    let mut decoder = H264Decoder::bebop().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth_at = |t_s: f64| -> ([f64; 3], f64) {
        let i = path
            .partition_point(|s| s.t_s < t_s)
            .clamp(1, path.len() - 1);
        let (a, b) = (path[i - 1], path[i]);
        let w = ((t_s - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0);
        (
            std::array::from_fn(|k| a.position_m[k] + (b.position_m[k] - a.position_m[k]) * w),
            a.yaw_rad + (b.yaw_rad - a.yaw_rad) * w,
        )
    };
    let mut compared = Vec::new();
    let mut capture_ns_of = std::collections::HashMap::new();
    for (k, state) in path.iter().enumerate() {
        let t_ns = (state.t_s * 1e9) as u64;
        if k % 3 == 0 && !rng.random_bool(loss) {
            tracker
                .push_telemetry(&TelemetryMsg {
                    yaw_rad: state.yaw_rad as f32,
                    velocity_world_m_s: state.velocity_m_s.map(|v| v as f32),
                    altitude_m: state.position_m[2] as f32,
                    flying_state: FlyingState::Flying as u8,
                    battery_pct: 80,
                    ..TelemetryMsg::measured_at(t_ns)
                })
                .unwrap();
        }
        let pose = CameraPose {
            position_world_m: state.position_m,
            yaw_rad: state.yaw_rad,
            tilt_rad: 0.0,
        };
        let picture = encoder
            .encode(&skyframe_sim::render::render(
                &scene,
                &pose,
                &Intrinsics::BEBOP2,
                t_ns,
            ))
            .unwrap();
        let mut datagrams = Vec::new();
        let timestamp = skyframe_bebop::rtp::rtp_timestamp_from_ns(t_ns);
        capture_ns_of.insert(u64::from(timestamp), t_ns);
        packetizer.packetize(
            picture.nal_units.iter().map(Vec::as_slice),
            timestamp,
            &mut datagrams,
        );
        let mut units = Vec::new();
        for datagram in &datagrams {
            if !rng.random_bool(loss) {
                units.extend(depacketizer.push(datagram, t_ns).access_units);
            }
        }
        for unit in units.iter().filter(|u| u.has_picture) {
            let capture_ns = capture_ns_of[&unit.timestamp_90khz];
            let Ok(Some(decoded)) = decoder.decode_access_unit(unit, capture_ns) else {
                continue;
            };
            let frame = decoded.frame;
            let image =
                skyframe_perception::Frame::from_bgr(frame.width_px, frame.height_px, &frame.bgr)
                    .unwrap();
            let before = tracker.counts();
            let tracked = tracker
                .track_damaged(frame.t_ns, image.mat(), &frame.damaged_mbs)
                .unwrap();
            let after = tracker.counts();
            let t_s = tracked.t_ns as f64 / 1e9;
            let (truth_m, truth_yaw_rad) = truth_at(t_s);
            let position_m = tracked.translation_m();
            let sigma_m = tracked.covariance_diag[..3]
                .iter()
                .fold(0.0f64, |a, &v| a.max(v))
                .sqrt();
            compared.push(Compared {
                t_s,
                source: tracked.source,
                state: tracked.state,
                error_m: (position_m[0] - truth_m[0]).hypot(position_m[1] - truth_m[1]),
                sigma_m,
                position_m,
                truth_m,
                yaw_error_deg: {
                    let [x, y, z, w] = tracked.rotation_xyzw();
                    let yaw = skyframe_slam_lite::nalgebra::UnitQuaternion::from_quaternion(
                        skyframe_slam_lite::nalgebra::Quaternion::new(w, x, y, z),
                    )
                    .euler_angles()
                    .2;
                    let d = yaw - truth_yaw_rad;
                    d.sin().atan2(d.cos()).to_degrees()
                },
                damaged_mbs: frame.damaged_mbs.count(),
                used_fixes: after.used_pose + after.used_landmark
                    - before.used_pose
                    - before.used_landmark,
            });
        }
    }
    compared
}

/// A path read from a bebop_run pose trace (columns t_s, …, true x y z,
/// true v xyz, true yaw), resampled at 15 Hz.
fn path_from_trace(text: &str) -> Vec<TrueState> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (t, x, vx, yaw) = (
        column("t_s"),
        column("true_x_m"),
        column("true_vx_m_s"),
        column("true_yaw_deg"),
    );
    let samples: Vec<TrueState> = lines
        .filter_map(|line| {
            let f: Vec<&str> = line.split(',').collect();
            let num = |i: usize| f.get(i)?.parse::<f64>().ok();
            Some(TrueState {
                t_s: num(t)?,
                position_m: [num(x)?, num(x + 1)?, num(x + 2)?],
                velocity_m_s: [num(vx)?, num(vx + 1)?, num(vx + 2)?],
                yaw_rad: num(yaw)?.to_radians(),
            })
        })
        .collect();
    let start = samples[0].t_s;
    let mut out = Vec::new();
    let mut k = 0;
    loop {
        let t_s = start + k as f64 / 15.0;
        let i = samples.partition_point(|s| s.t_s < t_s);
        if i >= samples.len() {
            break out;
        }
        out.push(TrueState {
            t_s: t_s - start + 1.0,
            ..samples[i]
        });
        k += 1;
    }
}

fn summary(compared: &[Compared]) {
    for source in [
        PoseSource::Marker,
        PoseSource::VisualOdometry,
        PoseSource::Prediction,
    ] {
        let mut errors: Vec<(f64, f64)> = compared
            .iter()
            .filter(|c| c.source == source && c.state != skyframe_msgs::TrackingState::Lost)
            .map(|c| (c.error_m, c.error_m / c.sigma_m))
            .collect();
        if errors.is_empty() {
            continue;
        }
        errors.sort_by(|a, b| a.0.total_cmp(&b.0));
        let beyond = errors.iter().filter(|e| e.1 > 3.0).count();
        println!(
            "{source:?}: {} poses, error median {:.3} m, max {:.3} m, {beyond} beyond 3 sigma",
            errors.len(),
            errors[errors.len() / 2].0,
            errors[errors.len() - 1].0,
        );
    }
}

/// A turning pass through the search box: a Lissajous figure in x and y
/// (up to 0.6 m/s), a slow height swell, and the heading swinging 60–95°
/// (up to 16°/s) as the mission's yaw does when it frames the people, one
/// state per 15 Hz picture.
fn turning_path(duration_s: f64) -> Vec<TrueState> {
    let frames = (duration_s * 15.0) as usize;
    (0..frames)
        .map(|k| {
            let t_s = 1.0 + k as f64 / 15.0;
            TrueState {
                t_s,
                position_m: [
                    1.0 * (0.9 * t_s).sin(),
                    -0.5 + 0.5 * (1.3 * t_s).sin(),
                    1.2 + 0.2 * (0.3 * t_s).sin(),
                ],
                velocity_m_s: [
                    0.9 * (0.9 * t_s).cos(),
                    0.65 * (1.3 * t_s).cos(),
                    0.06 * (0.3 * t_s).cos(),
                ],
                yaw_rad: (75.0 + 20.0 * (1.4 * t_s).sin()).to_radians(),
            }
        })
        .collect()
}

/// The pose's sigma must stay honest through 20 % datagram loss while the
/// drone turns: a far landmark (the wall marker, 5–7 m) seen with a heading
/// a few degrees off moves the pose by decimetres. Before the telemetry yaw
/// was turned on between samples, with its error counted, this path gave 33
/// poses beyond 3 sigma and a worst error of 0.56 m; after, none and 0.23 m;
/// with VO's features kept out of damaged macroblocks as well, 0.15 m. On
/// the rendered figures of 2026-12-25 a new VO map's first pose, 1.1 m off,
/// anchored the dead-reckoning reset: 19 beyond and 1.127 m, until the reset
/// dead-reckoned from the filter's position instead: none and 0.247 m.
#[test]
fn slam_pose_stays_honest_through_lossy_video_while_turning() {
    let compared = track_lossy(&turning_path(30.0), 0.2, 4);
    summary(&compared);
    let usable: Vec<&Compared> = compared
        .iter()
        .filter(|c| c.state != skyframe_msgs::TrackingState::Lost)
        .collect();
    let beyond = usable
        .iter()
        .filter(|c| c.error_m > 3.0 * c.sigma_m)
        .count();
    let worst_m = usable.iter().map(|c| c.error_m).fold(0.0, f64::max);
    assert!(usable.len() >= 250, "{} usable poses", usable.len());
    assert!(
        beyond * 100 <= usable.len(),
        "{beyond} of {} poses beyond 3 sigma",
        usable.len()
    );
    assert!(worst_m < 0.35, "worst horizontal error {worst_m:.3} m");
}

#[test]
#[ignore = "a diagnosis: set SKYFRAME_TRUTH_CSV to a bebop_run pose trace"]
fn slam_on_a_recorded_path_through_lossy_video() {
    let csv = std::env::var("SKYFRAME_TRUTH_CSV").unwrap();
    let path = path_from_trace(&std::fs::read_to_string(csv).unwrap());
    let loss: f64 = std::env::var("SKYFRAME_LOSS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.2);
    let compared = track_lossy(&path, loss, 4);
    for c in &compared {
        println!(
            "{:7.3} {:?} {:?} err {:.3} sig {:.3} z {:.1} yaw_err {:.1} dmg {} fixes {} pose ({:.2}, {:.2}, {:.2}) true ({:.2}, {:.2}, {:.2})",
            c.t_s,
            c.state,
            c.source,
            c.error_m,
            c.sigma_m,
            c.error_m / c.sigma_m,
            c.yaw_error_deg,
            c.damaged_mbs,
            c.used_fixes,
            c.position_m[0],
            c.position_m[1],
            c.position_m[2],
            c.truth_m[0],
            c.truth_m[1],
            c.truth_m[2],
        );
    }
    summary(&compared);
}
