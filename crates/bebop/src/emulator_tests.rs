//! Drone-side tests with a scripted world and a simulated clock.

use std::convert::Infallible;

use super::*;
use proptest::prelude::*;
use skyframe_msgs::link::LinkInputs;

const MS: Duration = Duration::from_millis(1);

#[derive(Default)]
struct ScriptedWorld {
    commands: Vec<(u64, DroneCommand)>,
    next_telemetry: Option<Telemetry>,
}

impl DroneLink for ScriptedWorld {
    type Error = Infallible;

    fn send(&mut self, tick: Tick, command: DroneCommand) -> Result<(), Infallible> {
        self.commands.push((tick.t_ns, command));
        Ok(())
    }

    fn poll(&mut self, _tick: Tick) -> Result<LinkInputs, Infallible> {
        Ok(LinkInputs {
            telemetry: self.next_telemetry.take(),
            ..LinkInputs::default()
        })
    }
}

fn core_with(config: DroneConfig) -> DroneCore<ScriptedWorld> {
    let mut core = DroneCore::new(ScriptedWorld::default(), config, None).unwrap();
    core.new_session(Duration::ZERO);
    core
}

fn core() -> DroneCore<ScriptedWorld> {
    core_with(DroneConfig::default())
}

fn command(command: &Command, seq: u8) -> Vec<u8> {
    command.to_frame(seq).unwrap().encode().unwrap()
}

fn decoded(datagrams: &[Vec<u8>]) -> Vec<Frame> {
    datagrams
        .iter()
        .flat_map(|d| {
            assert_eq!(
                frames(d).count(),
                1,
                "one frame per datagram (node-bebop reads only the first)"
            );
            frames(d).map(|f| f.unwrap())
        })
        .collect()
}

fn events_on(frames: &[Frame], buffer_id: u8) -> Vec<(u8, Event)> {
    frames
        .iter()
        .filter(|f| f.buffer_id == buffer_id && f.frame_type != FrameType::Ack)
        .map(|f| (f.seq, Event::decode(&f.payload).unwrap()))
        .collect()
}

#[test]
fn take_off_is_acked_applied_once_and_its_duplicate_acked_again() {
    let mut c = core();
    let take_off = [0x04, 0x0b, 0x01, 0x0b, 0, 0, 0, 0x01, 0x00, 0x01, 0x00];
    c.on_datagram(MS, &take_off).unwrap();
    c.on_datagram(2 * MS, &take_off).unwrap();
    let out = c.step(3 * MS).unwrap();
    // Doc §2.10: the drone's ACK for buffer 11 seq 1.
    assert!(out.contains(&vec![0x01, 0x8b, 0x01, 0x08, 0, 0, 0, 0x01]));
    assert!(out.contains(&vec![0x01, 0x8b, 0x02, 0x08, 0, 0, 0, 0x01]));
    let take_offs = c
        .world()
        .commands
        .iter()
        .filter(|(_, cmd)| *cmd == DroneCommand::TakeOff)
        .count();
    assert_eq!(take_offs, 1);
    assert_eq!(c.status().duplicates, 1);
}

#[test]
fn acks_of_acks_and_unknown_commands_are_harmless() {
    let mut c = core();
    // pyparrot acks the drone's ACK on buffer 11 (type 1).
    c.on_datagram(MS, &[0x01, 0x0b, 0x01, 0x08, 0, 0, 0, 0x01])
        .unwrap();
    // moveBy (1,0,7) is not modelled: still acked.
    let move_by = [
        0x04, 0x0b, 0x06, 0x1b, 0, 0, 0, 0x01, 0x00, 0x07, 0x00, 0x00, 0x00, 0x80, 0x3f, 0, 0, 0,
        0, 0, 0, 0, 0xbf, 0, 0, 0x80, 0x3e,
    ];
    c.on_datagram(2 * MS, &move_by).unwrap();
    let out = c.step(3 * MS).unwrap();
    assert!(out.contains(&vec![0x01, 0x8b, 0x01, 0x08, 0, 0, 0, 0x06]));
    assert_eq!(c.status().unknown_commands, 1);
    assert!(c.world().commands.is_empty());
}

#[test]
fn pyparrots_low_latency_emergency_is_obeyed_without_an_ack() {
    let mut c = core();
    // Doc §2.10: pyparrot sends Emergency as type 3 on buffer 12.
    c.on_datagram(
        MS,
        &[0x03, 0x0c, 0x01, 0x0b, 0, 0, 0, 0x01, 0x00, 0x04, 0x00],
    )
    .unwrap();
    let out = c.step(2 * MS).unwrap();
    assert!(out.iter().all(|d| d[0] != 0x01), "type 3 asks for no ACK");
    assert_eq!(
        c.world().commands,
        vec![(1_000_000, DroneCommand::Emergency)]
    );
    assert_eq!(c.status().emergencies, 1);
}

#[test]
fn all_settings_and_all_states_end_with_their_changed_event() {
    let mut c = core();
    c.on_datagram(MS, &command(&Command::AllSettings, 1))
        .unwrap();
    c.on_datagram(MS, &command(&Command::AllStates, 2)).unwrap();
    let mut got = Vec::new();
    let mut t = 2 * MS;
    for _ in 0..40 {
        let frames = decoded(&c.step(t).unwrap());
        for (seq, event) in events_on(&frames, buffer::D2C_EVENT) {
            got.push(event);
            let ack = Frame {
                frame_type: FrameType::Ack,
                buffer_id: buffer::D2C_EVENT + buffer::ACK_OFFSET,
                seq: 1,
                payload: vec![seq],
            };
            c.on_datagram(t, &ack.encode().unwrap()).unwrap();
        }
        t += MS;
    }
    let settings_end = got
        .iter()
        .position(|e| *e == Event::AllSettingsChanged)
        .unwrap();
    let states_end = got
        .iter()
        .position(|e| *e == Event::AllStatesChanged)
        .unwrap();
    assert!(
        got[..settings_end]
            .iter()
            .any(|e| matches!(e, Event::MaxTiltChanged { range_deg } if range_deg.current == 15.0))
    );
    assert!(settings_end < states_end);
    assert!(
        got[settings_end..states_end].contains(&Event::FlyingStateChanged {
            state: FlyingState::Landed
        })
    );
}

#[test]
fn without_pcmd_the_drone_hovers_on_its_own() {
    let mut c = core();
    let pcmd = Command::Pcmd(crate::command::Pcmd {
        use_roll_pitch: true,
        pitch_pct: 40,
        ..Default::default()
    });
    c.on_datagram(Duration::ZERO, &command(&pcmd, 1)).unwrap();
    c.step(499 * MS).unwrap();
    assert!(!c.status().holding_hover);
    c.step(500 * MS).unwrap();
    assert!(c.status().holding_hover);
    assert_eq!(
        c.world().commands.last(),
        Some(&(500_000_000, DroneCommand::Pilot(PilotCommand::HOVER)))
    );
    c.step(6000 * MS).unwrap();
    assert!(!c.status().controller_present, "5 s of silence");
    assert!(c.step(6100 * MS).unwrap().is_empty(), "nobody to talk to");
}

#[test]
fn telemetry_becomes_navdata_in_north_east_down() {
    // The drone sends the world's sample as it is: the frame conversion
    // alone decides the values.
    let mut c = core();
    c.world_mut().next_telemetry = Some(Telemetry {
        flying_state: FlyingState::Flying,
        roll_rad: 0.1,
        pitch_rad: -0.2,
        yaw_rad: 0.5,
        velocity_world_m_s: [1.0, 2.0, 3.0],
        altitude_m: 1.25,
        camera_tilt_deg: 0.0,
        battery_pct: 87,
        ..Telemetry::measured_at(0)
    });
    let frames = decoded(&c.step(MS).unwrap());
    let navdata: Vec<Event> = events_on(&frames, buffer::D2C_NAVDATA)
        .into_iter()
        .map(|(_, e)| e)
        .collect();
    assert!(navdata.contains(&Event::AttitudeChanged {
        roll_rad: 0.1,
        pitch_rad: -0.2,
        yaw_rad: -0.5
    }));
    assert!(navdata.contains(&Event::SpeedChanged {
        speed_north_m_s: 1.0,
        speed_east_m_s: -2.0,
        speed_down_m_s: -3.0
    }));
    assert!(navdata.contains(&Event::AltitudeChanged { altitude_m: 1.25 }));
    assert!(navdata.contains(&Event::BatteryStateChanged { percent: 87 }));
    let first_event = events_on(&frames, buffer::D2C_EVENT);
    assert_eq!(
        first_event,
        vec![(
            1,
            Event::FlyingStateChanged {
                state: FlyingState::Flying
            }
        )]
    );
}

#[test]
fn the_drone_lands_itself_on_an_empty_battery_and_alerts_before() {
    let mut c = core();
    let sample = |battery_pct| Telemetry {
        flying_state: FlyingState::Hovering,
        battery_pct,
        ..Telemetry::default()
    };
    c.world_mut().next_telemetry = Some(sample(9));
    c.step(MS).unwrap();
    assert_eq!(c.status().auto_landings, 0);
    c.world_mut().next_telemetry = Some(sample(5));
    c.step(2 * MS).unwrap();
    assert_eq!(c.status().auto_landings, 1);
    assert_eq!(
        c.world().commands.last(),
        Some(&(2_000_000, DroneCommand::Land))
    );
    assert_eq!(c.status().emergencies, 0, "never an Emergency by itself");
}

proptest! {
    #[test]
    fn arbitrary_datagrams_never_panic(
        datagrams in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..80), 1..20),
    ) {
        let mut c = core();
        for (i, d) in datagrams.iter().enumerate() {
            let t = MS * (10 * i as u32);
            c.on_datagram(t, d).unwrap();
            c.step(t).unwrap();
        }
    }
}

/// A camera that yields a frame at every 30 Hz frame time, when switched on.
#[derive(Default)]
struct Camera {
    on: bool,
    next_frame: u64,
    rendered: Vec<u64>,
}

impl DroneLink for Camera {
    type Error = Infallible;

    fn send(&mut self, _tick: Tick, _command: DroneCommand) -> Result<(), Infallible> {
        Ok(())
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, Infallible> {
        let mut newest = None;
        while self.next_frame * 1_000_000_000 / 30 <= tick.t_ns {
            newest = Some(self.next_frame);
            self.next_frame += 1;
        }
        let frame = newest.filter(|_| self.on).map(|k| {
            self.rendered.push(k);
            skyframe_msgs::link::CameraFrame {
                t_ns: k * 1_000_000_000 / 30,
                width_px: 2,
                height_px: 2,
                bgr: vec![0; 12],
                damaged_mbs: Default::default(),
            }
        });
        Ok(LinkInputs {
            frame,
            ..LinkInputs::default()
        })
    }
}

#[test]
fn the_video_frame_interval_renders_every_other_frame_at_66_ms() {
    for (interval_ms, expected) in [(0, 61), (66, 31)] {
        let config = DroneConfig {
            video_frame_interval_ms: interval_ms,
            ..DroneConfig::default()
        };
        let mut c = DroneCore::new(
            Camera::default(),
            config,
            Some(|w: &mut Camera, on| w.on = on),
        )
        .unwrap();
        c.new_session(Duration::ZERO);
        let enable = Command::VideoEnable { enable: true };
        c.on_datagram(Duration::ZERO, &command(&enable, 1)).unwrap();
        // The radio thread steps every few milliseconds.
        let mut taken = 0;
        for step in 1..=(2000 / 4) {
            c.step(4 * step * MS).unwrap();
            taken += usize::from(c.take_frame().is_some());
        }
        let rendered = &c.world().rendered;
        assert_eq!(rendered.len(), taken);
        assert!(
            (expected - 1..=expected).contains(&taken),
            "interval {interval_ms} ms: {taken} frames in 2 s: {rendered:?}"
        );
        if interval_ms > 0 {
            assert!(
                rendered.windows(2).all(|w| w[1] - w[0] == 2),
                "{rendered:?}"
            );
        }
    }
}

#[test]
fn the_video_settings_are_checked() {
    for (config, name) in [
        (
            DroneConfig {
                video_idr_interval_frames: 0,
                ..DroneConfig::default()
            },
            "video_idr_interval_frames",
        ),
        (
            DroneConfig {
                video_frame_interval_ms: MAX_VIDEO_FRAME_INTERVAL_MS + 1,
                ..DroneConfig::default()
            },
            "video_frame_interval_ms",
        ),
    ] {
        let error = config.validate().unwrap_err();
        assert!(error.to_string().contains(&format!("`{name}`")), "{error}");
    }
    let longest = DroneConfig {
        video_frame_interval_ms: MAX_VIDEO_FRAME_INTERVAL_MS,
        video_idr_interval_frames: 1,
        ..DroneConfig::default()
    };
    assert_eq!(longest.validate(), Ok(()));
}
