//! Golden vectors: the reference bytes of docs/bebop-wire.md §2.10 (produced or
//! decoded by pyparrot 1.5.20), decoded and re-encoded by this codec.

use skyframe_msgs::link::{FlyingState, PilotCommand};

use crate::command::{Command, Pcmd};
use crate::event::Event;
use crate::frame::{Frame, FrameType, ack_for, frames};
use crate::wire::Message;

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|b| u8::from_str_radix(b, 16).unwrap())
        .collect()
}

fn single_frame(bytes: &[u8]) -> Frame {
    let mut all: Vec<_> = frames(bytes).collect();
    assert_eq!(all.len(), 1, "{all:?}");
    all.remove(0).unwrap()
}

/// The command encodes to exactly `bytes` as a frame with `seq`, and `bytes`
/// decode back to it.
fn command_golden(bytes: &str, seq: u8, command: Command) {
    let bytes = hex(bytes);
    assert_eq!(command.to_frame(seq).unwrap().encode().unwrap(), bytes);
    let frame = single_frame(&bytes);
    assert_eq!(frame.frame_type, command.frame_type());
    assert_eq!(frame.buffer_id, command.buffer_id());
    assert_eq!(frame.seq, seq);
    assert_eq!(Command::decode(&frame.payload).unwrap(), command);
}

fn event_golden(bytes: &str, seq: u8, event: Event) {
    let bytes = hex(bytes);
    let frame = single_frame(&bytes);
    assert_eq!(frame.seq, seq);
    assert_eq!(Event::decode(&frame.payload).unwrap(), event);
    assert_eq!(event.to_frame(seq).unwrap().encode().unwrap(), bytes);
}

#[test]
fn pcmd_datagram() {
    let pilot = PilotCommand {
        roll_pct: 10,
        pitch_pct: -20,
        yaw_pct: 30,
        gaz_pct: -40,
        flag: 1,
    };
    command_golden(
        "02 0a 01 14 00 00 00 01 00 02 00 01 0a ec 1e d8 00 00 00 00",
        1,
        Command::Pcmd(Pcmd::from(pilot)),
    );
}

#[test]
fn piloting_commands() {
    command_golden("04 0b 01 0b 00 00 00 01 00 01 00", 1, Command::TakeOff);
    command_golden("04 0b 02 0b 00 00 00 01 00 03 00", 2, Command::Landing);
    command_golden("04 0b 03 0b 00 00 00 01 00 00 00", 3, Command::FlatTrim);
    command_golden("04 0c 01 0b 00 00 00 01 00 04 00", 1, Command::Emergency);
    // pyparrot sends Emergency as DATA_LOW_LATENCY; the payload is the same.
    let frame = single_frame(&hex("03 0c 01 0b 00 00 00 01 00 04 00"));
    assert_eq!(frame.frame_type, FrameType::DataLowLatency);
    assert_eq!(Command::decode(&frame.payload).unwrap(), Command::Emergency);
}

#[test]
fn session_settings_media_commands() {
    command_golden("04 0b 04 0b 00 00 00 00 04 00 00", 4, Command::AllStates);
    command_golden("04 0b 0b 0b 00 00 00 00 02 00 00", 11, Command::AllSettings);
    command_golden(
        "04 0b 05 0c 00 00 00 01 15 00 00 01",
        5,
        Command::VideoEnable { enable: true },
    );
    command_golden(
        "04 0b 07 0f 00 00 00 01 02 01 00 00 00 70 41",
        7,
        Command::MaxTilt { current_deg: 15.0 },
    );
    command_golden(
        "04 0b 0d 0f 00 00 00 01 0b 00 00 00 00 c0 3f",
        13,
        Command::MaxVerticalSpeed { current_m_s: 1.5 },
    );
    command_golden(
        "04 0b 08 0b 00 00 00 01 07 02 00",
        8,
        Command::TakePictureV2,
    );
    command_golden(
        "02 0a 02 13 00 00 00 01 01 01 00 00 00 f0 c1 00 00 00 00",
        2,
        Command::CameraOrientationV2 {
            tilt_deg: -30.0,
            pan_deg: 0.0,
        },
    );
    command_golden(
        "04 0b 09 16 00 00 00 00 04 01 00 32 30 32 34 2d 30 35 2d 30 31 00",
        9,
        Command::CurrentDate {
            date: "2024-05-01".into(),
        },
    );
}

#[test]
fn flying_state_changed_and_its_ack() {
    let bytes = "04 7e 2a 0f 00 00 00 01 04 01 00 02 00 00 00";
    event_golden(
        bytes,
        42,
        Event::FlyingStateChanged {
            state: FlyingState::Hovering,
        },
    );
    let frame = single_frame(&hex(bytes));
    assert!(frame.needs_ack());
    let ack = ack_for(&frame, 1).unwrap();
    assert_eq!(ack.encode().unwrap(), hex("01 fe 01 08 00 00 00 2a"));
}

#[test]
fn drone_ack_of_our_command() {
    let ack = single_frame(&hex("01 8b 01 08 00 00 00 01"));
    assert_eq!(ack.frame_type, FrameType::Ack);
    assert!(!ack.needs_ack());
    assert_eq!(ack.acknowledged(), Some((11, 1)));
}

#[test]
fn navdata_events() {
    event_golden(
        "02 7f 0a 0c 00 00 00 00 05 01 00 57",
        10,
        Event::BatteryStateChanged { percent: 87 },
    );
    event_golden(
        "02 7f 0b 13 00 00 00 01 04 08 00 00 00 00 00 00 00 f4 3f",
        11,
        Event::AltitudeChanged { altitude_m: 1.25 },
    );
}

#[test]
fn ping_pong_frames() {
    let ping = single_frame(&hex("02 00 07 0f 00 00 00 0c 00 00 00 4e 46 05 00"));
    assert_eq!(
        (ping.frame_type, ping.buffer_id, ping.seq),
        (FrameType::Data, 0, 7)
    );
    assert!(!ping.needs_ack());
    let pong = Frame {
        buffer_id: crate::frame::buffer::PONG,
        seq: 1,
        ..ping
    };
    assert_eq!(
        pong.encode().unwrap(),
        hex("02 01 01 0f 00 00 00 0c 00 00 00 4e 46 05 00")
    );
}

#[test]
fn mixed_datagram_pcmd_ack_pong() {
    // One datagram with several frames back to back (doc §2.3).
    let datagram = hex(
        "02 0a 01 14 00 00 00 01 00 02 00 01 0a ec 1e d8 00 00 00 00 \
         01 fe 01 08 00 00 00 2a \
         02 01 01 0f 00 00 00 0c 00 00 00 4e 46 05 00",
    );
    let all: Vec<Frame> = frames(&datagram).map(Result::unwrap).collect();
    assert_eq!(all.len(), 3);
    assert_eq!(
        (all[0].buffer_id, all[1].buffer_id, all[2].buffer_id),
        (10, 254, 1)
    );
    assert_eq!(all[1].acknowledged(), Some((126, 42)));
    assert!(matches!(
        Command::decode(&all[0].payload),
        Ok(Command::Pcmd(Pcmd {
            roll_pct: 10,
            gaz_pct: -40,
            ..
        }))
    ));
}
