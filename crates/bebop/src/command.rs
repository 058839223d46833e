//! Controller→drone ARCommands the daemon sends (encode) and the emulator
//! receives (decode).
//!
//! Contract: ids, argument order and types are those of arsdk-xml
//! `legacy-branch` as listed in docs/bebop-wire.md §3.4 (the XML lists the rest). Each
//! command knows its buffer (§3.3): `NON_ACK` → buffer 10 as DATA,
//! `HIGH_PRIO` (Emergency) → buffer 12, everything else → buffer 11, both as
//! DATA_WITH_ACK. Decoding rejects truncated payloads, trailing bytes, unknown
//! enum values and non-finite floats with a [`DecodeError`]; commands this
//! codec does not model give [`DecodeError::UnknownCommand`].

use skyframe_msgs::link::PilotCommand;

use crate::frame::buffer;
use crate::wire::{
    CommandId, DecodeError, EncodeError, Message, Reader, put_enum, put_f32, put_string, wire_enum,
};

wire_enum! {
    /// `MediaStreaming.VideoStreamMode.mode`.
    VideoStreamMode {
        LowLatency = 0,
        HighReliability = 1,
        HighReliabilityLowFramerate = 2,
    }
}

/// `ardrone3.Piloting.PCMD` arguments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pcmd {
    /// true: apply roll and pitch; false: ignore them (yaw, gaz still apply).
    pub use_roll_pitch: bool,
    /// % of MaxTilt, + = roll right.
    pub roll_pct: i8,
    /// % of MaxTilt, + = nose down = forward.
    pub pitch_pct: i8,
    /// % of MaxRotationSpeed, + = clockwise.
    pub yaw_pct: i8,
    /// % of MaxVerticalSpeed, + = up.
    pub gaz_pct: i8,
    /// Low 24 bits: timestamp in ms; high 8 bits: sequence number.
    pub timestamp_and_seq: u32,
}

impl Pcmd {
    /// Build the PCMD for a loop command, clamping each axis to [−100, 100]
    /// as the doc asks of senders (§3.4). `timestamp_and_seq` comes from
    /// [`Pcmd::pack_timestamp`] or is 0, which the drone accepts.
    pub fn from_pilot(command: PilotCommand, timestamp_and_seq: u32) -> Self {
        let clamp = |pct: i8| pct.clamp(-100, 100);
        Self {
            use_roll_pitch: command.flag != 0,
            roll_pct: clamp(command.roll_pct),
            pitch_pct: clamp(command.pitch_pct),
            yaw_pct: clamp(command.yaw_pct),
            gaz_pct: clamp(command.gaz_pct),
            timestamp_and_seq,
        }
    }

    /// Pack a millisecond timestamp (wrapped to 24 bits) and an 8-bit
    /// sequence number into `timestampAndSeqNum`.
    pub const fn pack_timestamp(timestamp_ms: u32, seq: u8) -> u32 {
        (timestamp_ms & 0x00ff_ffff) | ((seq as u32) << 24)
    }
}

impl From<PilotCommand> for Pcmd {
    fn from(command: PilotCommand) -> Self {
        Self::from_pilot(command, 0)
    }
}

/// Every controller→drone message the daemon uses.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// `ardrone3.Piloting.FlatTrim` (1,0,0).
    FlatTrim,
    /// `ardrone3.Piloting.TakeOff` (1,0,1).
    TakeOff,
    /// `ardrone3.Piloting.PCMD` (1,0,2), NON_ACK.
    Pcmd(Pcmd),
    /// `ardrone3.Piloting.Landing` (1,0,3).
    Landing,
    /// `ardrone3.Piloting.Emergency` (1,0,4), HIGH_PRIO: cuts the motors.
    Emergency,
    /// `ardrone3.Camera.OrientationV2` (1,1,1), NON_ACK, degrees.
    CameraOrientationV2 { tilt_deg: f32, pan_deg: f32 },
    /// `ardrone3.PilotingSettings.MaxAltitude` (1,2,0).
    MaxAltitude { current_m: f32 },
    /// `ardrone3.PilotingSettings.MaxTilt` (1,2,1).
    MaxTilt { current_deg: f32 },
    /// `ardrone3.MediaRecord.PictureV2` (1,7,2): take a photo.
    TakePictureV2,
    /// `ardrone3.SpeedSettings.MaxVerticalSpeed` (1,11,0).
    MaxVerticalSpeed { current_m_s: f32 },
    /// `ardrone3.SpeedSettings.MaxRotationSpeed` (1,11,1), yaw.
    MaxRotationSpeed { current_deg_s: f32 },
    /// `ardrone3.MediaStreaming.VideoEnable` (1,21,0).
    VideoEnable { enable: bool },
    /// `ardrone3.MediaStreaming.VideoStreamMode` (1,21,1).
    VideoStreamMode { mode: VideoStreamMode },
    /// `common.Settings.AllSettings` (0,2,0).
    AllSettings,
    /// `common.Common.AllStates` (0,4,0).
    AllStates,
    /// `common.Common.CurrentDate` (0,4,1), e.g. `2024-05-01`.
    CurrentDate { date: String },
    /// `common.Common.CurrentTime` (0,4,2), e.g. `T153000+0200`.
    CurrentTime { time: String },
}

impl From<PilotCommand> for Command {
    fn from(command: PilotCommand) -> Self {
        Self::Pcmd(command.into())
    }
}

/// The wire id of every command this codec models, written once: [`Command::id`] and
/// [`Command::decode`] both read them (doc §4).
pub mod ids {
    use crate::wire::CommandId;

    pub const FLAT_TRIM: CommandId = CommandId::new(1, 0, 0);
    pub const TAKE_OFF: CommandId = CommandId::new(1, 0, 1);
    pub const PCMD: CommandId = CommandId::new(1, 0, 2);
    pub const LANDING: CommandId = CommandId::new(1, 0, 3);
    pub const EMERGENCY: CommandId = CommandId::new(1, 0, 4);
    pub const CAMERA_ORIENTATION_V2: CommandId = CommandId::new(1, 1, 1);
    pub const MAX_ALTITUDE: CommandId = CommandId::new(1, 2, 0);
    pub const MAX_TILT: CommandId = CommandId::new(1, 2, 1);
    pub const TAKE_PICTURE_V2: CommandId = CommandId::new(1, 7, 2);
    pub const MAX_VERTICAL_SPEED: CommandId = CommandId::new(1, 11, 0);
    pub const MAX_ROTATION_SPEED: CommandId = CommandId::new(1, 11, 1);
    pub const VIDEO_ENABLE: CommandId = CommandId::new(1, 21, 0);
    pub const VIDEO_STREAM_MODE: CommandId = CommandId::new(1, 21, 1);
    pub const ALL_SETTINGS: CommandId = CommandId::new(0, 2, 0);
    pub const ALL_STATES: CommandId = CommandId::new(0, 4, 0);
    pub const CURRENT_DATE: CommandId = CommandId::new(0, 4, 1);
    pub const CURRENT_TIME: CommandId = CommandId::new(0, 4, 2);
}

impl Command {
    /// Whether the XML marks it `timeout="RETRY"`: keep resending past the
    /// 5 retries until acked (doc §2.7).
    pub fn retries_forever(&self) -> bool {
        matches!(self, Self::AllSettings | Self::AllStates | Self::Emergency)
    }

    /// Decode one ARCommands payload.
    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let (id, args) = CommandId::split(payload)?;
        let mut r = Reader::new(args);
        let (command, name) = match id {
            ids::FLAT_TRIM => (Self::FlatTrim, "FlatTrim"),
            ids::TAKE_OFF => (Self::TakeOff, "TakeOff"),
            ids::PCMD => (
                Self::Pcmd(Pcmd {
                    use_roll_pitch: r.bool("flag")?,
                    roll_pct: r.i8("roll")?,
                    pitch_pct: r.i8("pitch")?,
                    yaw_pct: r.i8("yaw")?,
                    gaz_pct: r.i8("gaz")?,
                    timestamp_and_seq: r.u32("timestampAndSeqNum")?,
                }),
                "PCMD",
            ),
            ids::LANDING => (Self::Landing, "Landing"),
            ids::EMERGENCY => (Self::Emergency, "Emergency"),
            ids::CAMERA_ORIENTATION_V2 => (
                Self::CameraOrientationV2 {
                    tilt_deg: r.f32("tilt")?,
                    pan_deg: r.f32("pan")?,
                },
                "Camera.OrientationV2",
            ),
            ids::MAX_ALTITUDE => (
                Self::MaxAltitude {
                    current_m: r.f32("current")?,
                },
                "MaxAltitude",
            ),
            ids::MAX_TILT => (
                Self::MaxTilt {
                    current_deg: r.f32("current")?,
                },
                "MaxTilt",
            ),
            ids::TAKE_PICTURE_V2 => (Self::TakePictureV2, "PictureV2"),
            ids::MAX_VERTICAL_SPEED => (
                Self::MaxVerticalSpeed {
                    current_m_s: r.f32("current")?,
                },
                "MaxVerticalSpeed",
            ),
            ids::MAX_ROTATION_SPEED => (
                Self::MaxRotationSpeed {
                    current_deg_s: r.f32("current")?,
                },
                "MaxRotationSpeed",
            ),
            ids::VIDEO_ENABLE => (
                Self::VideoEnable {
                    enable: r.bool("enable")?,
                },
                "VideoEnable",
            ),
            ids::VIDEO_STREAM_MODE => (
                Self::VideoStreamMode {
                    mode: r.enumeration("mode", VideoStreamMode::from_wire)?,
                },
                "VideoStreamMode",
            ),
            ids::ALL_SETTINGS => (Self::AllSettings, "AllSettings"),
            ids::ALL_STATES => (Self::AllStates, "AllStates"),
            ids::CURRENT_DATE => (
                Self::CurrentDate {
                    date: r.string("date")?,
                },
                "CurrentDate",
            ),
            ids::CURRENT_TIME => (
                Self::CurrentTime {
                    time: r.string("time")?,
                },
                "CurrentTime",
            ),
            _ => {
                return Err(DecodeError::UnknownCommand {
                    project: id.project,
                    class: id.class,
                    command: id.command,
                });
            }
        };
        r.finish(name)?;
        Ok(command)
    }
}

impl Message for Command {
    fn id(&self) -> CommandId {
        match self {
            Self::FlatTrim => ids::FLAT_TRIM,
            Self::TakeOff => ids::TAKE_OFF,
            Self::Pcmd(_) => ids::PCMD,
            Self::Landing => ids::LANDING,
            Self::Emergency => ids::EMERGENCY,
            Self::CameraOrientationV2 { .. } => ids::CAMERA_ORIENTATION_V2,
            Self::MaxAltitude { .. } => ids::MAX_ALTITUDE,
            Self::MaxTilt { .. } => ids::MAX_TILT,
            Self::TakePictureV2 => ids::TAKE_PICTURE_V2,
            Self::MaxVerticalSpeed { .. } => ids::MAX_VERTICAL_SPEED,
            Self::MaxRotationSpeed { .. } => ids::MAX_ROTATION_SPEED,
            Self::VideoEnable { .. } => ids::VIDEO_ENABLE,
            Self::VideoStreamMode { .. } => ids::VIDEO_STREAM_MODE,
            Self::AllSettings => ids::ALL_SETTINGS,
            Self::AllStates => ids::ALL_STATES,
            Self::CurrentDate { .. } => ids::CURRENT_DATE,
            Self::CurrentTime { .. } => ids::CURRENT_TIME,
        }
    }

    /// The c2d buffer this command travels on (doc §3.3).
    fn buffer_id(&self) -> u8 {
        match self {
            Self::Pcmd(_) | Self::CameraOrientationV2 { .. } => buffer::C2D_NON_ACK,
            Self::Emergency => buffer::C2D_EMERGENCY,
            _ => buffer::C2D_ACK,
        }
    }

    fn acknowledged(&self) -> bool {
        self.buffer_id() != buffer::C2D_NON_ACK
    }

    fn write_args(&self, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        match self {
            Self::FlatTrim
            | Self::TakeOff
            | Self::Landing
            | Self::Emergency
            | Self::TakePictureV2
            | Self::AllSettings
            | Self::AllStates => {}
            Self::Pcmd(p) => {
                out.push(u8::from(p.use_roll_pitch));
                out.extend_from_slice(&[
                    p.roll_pct.to_le_bytes()[0],
                    p.pitch_pct.to_le_bytes()[0],
                    p.yaw_pct.to_le_bytes()[0],
                    p.gaz_pct.to_le_bytes()[0],
                ]);
                out.extend_from_slice(&p.timestamp_and_seq.to_le_bytes());
            }
            Self::CameraOrientationV2 { tilt_deg, pan_deg } => {
                put_f32(out, "tilt", *tilt_deg)?;
                put_f32(out, "pan", *pan_deg)?;
            }
            Self::MaxAltitude { current_m: v }
            | Self::MaxTilt { current_deg: v }
            | Self::MaxVerticalSpeed { current_m_s: v }
            | Self::MaxRotationSpeed { current_deg_s: v } => put_f32(out, "current", *v)?,
            Self::VideoEnable { enable } => out.push(u8::from(*enable)),
            Self::VideoStreamMode { mode } => put_enum(out, mode.to_wire()),
            Self::CurrentDate { date } => put_string(out, "date", date)?,
            Self::CurrentTime { time } => put_string(out, "time", time)?,
        }
        Ok(())
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::frame::FrameType;
    use proptest::prelude::*;

    pub(crate) fn finite_f32() -> impl Strategy<Value = f32> {
        any::<f32>().prop_filter("finite", |v| v.is_finite())
    }

    pub(crate) fn nul_free_string() -> impl Strategy<Value = String> {
        prop::collection::vec(any::<char>().prop_filter("no NUL", |c| *c != '\0'), 0..12)
            .prop_map(String::from_iter)
    }

    fn arb_pcmd() -> impl Strategy<Value = Pcmd> {
        (any::<bool>(), any::<[i8; 4]>(), any::<u32>()).prop_map(|(flag, [r, p, y, g], ts)| Pcmd {
            use_roll_pitch: flag,
            roll_pct: r,
            pitch_pct: p,
            yaw_pct: y,
            gaz_pct: g,
            timestamp_and_seq: ts,
        })
    }

    pub(crate) fn arb_command() -> impl Strategy<Value = Command> {
        prop_oneof![
            Just(Command::FlatTrim),
            Just(Command::TakeOff),
            arb_pcmd().prop_map(Command::Pcmd),
            Just(Command::Landing),
            Just(Command::Emergency),
            (finite_f32(), finite_f32())
                .prop_map(|(tilt_deg, pan_deg)| Command::CameraOrientationV2 { tilt_deg, pan_deg }),
            finite_f32().prop_map(|current_m| Command::MaxAltitude { current_m }),
            finite_f32().prop_map(|current_deg| Command::MaxTilt { current_deg }),
            Just(Command::TakePictureV2),
            finite_f32().prop_map(|current_m_s| Command::MaxVerticalSpeed { current_m_s }),
            finite_f32().prop_map(|current_deg_s| Command::MaxRotationSpeed { current_deg_s }),
            any::<bool>().prop_map(|enable| Command::VideoEnable { enable }),
            prop::sample::select(VideoStreamMode::ALL)
                .prop_map(|mode| Command::VideoStreamMode { mode }),
            Just(Command::AllSettings),
            Just(Command::AllStates),
            nul_free_string().prop_map(|date| Command::CurrentDate { date }),
            nul_free_string().prop_map(|time| Command::CurrentTime { time }),
        ]
    }

    #[test]
    fn pilot_command_maps_to_clamped_pcmd() {
        let pilot = PilotCommand {
            roll_pct: -128,
            pitch_pct: 127,
            yaw_pct: 30,
            gaz_pct: -40,
            flag: 7,
        };
        let cmd = Command::from(pilot);
        assert_eq!(
            cmd,
            Command::Pcmd(Pcmd {
                use_roll_pitch: true,
                roll_pct: -100,
                pitch_pct: 100,
                yaw_pct: 30,
                gaz_pct: -40,
                timestamp_and_seq: 0,
            })
        );
        assert_eq!(Pcmd::from(PilotCommand::HOVER), Pcmd::default());
        assert_eq!(cmd.buffer_id(), buffer::C2D_NON_ACK);
        assert_eq!(cmd.frame_type(), FrameType::Data);
    }

    #[test]
    fn timestamp_packing() {
        assert_eq!(Pcmd::pack_timestamp(0x0123_4567, 0xab), 0xab23_4567);
        assert_eq!(Pcmd::pack_timestamp(5, 0), 5);
    }

    #[test]
    fn buffers_follow_the_xml_class() {
        assert_eq!(Command::Emergency.buffer_id(), buffer::C2D_EMERGENCY);
        assert_eq!(Command::Emergency.frame_type(), FrameType::DataWithAck);
        assert_eq!(Command::TakeOff.buffer_id(), buffer::C2D_ACK);
        assert!(Command::AllStates.retries_forever());
        assert!(!Command::TakeOff.retries_forever());
    }

    #[test]
    fn encode_errors_leave_the_buffer_untouched() {
        let mut out = vec![9];
        let bad = Command::CurrentDate {
            date: "20\u{0}24".into(),
        };
        assert_eq!(
            bad.encode_into(&mut out),
            Err(EncodeError::InteriorNul { field: "date" })
        );
        assert_eq!(
            Command::MaxTilt {
                current_deg: f32::NAN
            }
            .encode_into(&mut out),
            Err(EncodeError::NonFinite { field: "current" })
        );
        assert_eq!(out, vec![9]);
    }

    #[test]
    fn decode_rejects_bad_arguments() {
        assert_eq!(
            Command::decode(&[1, 0, 2, 0, 1, 0, 10]),
            Err(DecodeError::Truncated { field: "yaw" })
        );
        assert_eq!(
            Command::decode(&[1, 0, 1, 0, 0]),
            Err(DecodeError::TrailingBytes {
                message: "TakeOff",
                count: 1
            })
        );
        assert_eq!(
            Command::decode(&[1, 21, 1, 0, 3, 0, 0, 0]),
            Err(DecodeError::UnknownEnumValue {
                field: "mode",
                value: 3
            })
        );
        assert_eq!(
            Command::decode(&[1, 0, 7, 0]),
            Err(DecodeError::UnknownCommand {
                project: 1,
                class: 0,
                command: 7
            })
        );
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..48)) {
            let _ = Command::decode(&bytes);
        }

        #[test]
        fn round_trip(cmd in arb_command(), seq in any::<u8>()) {
            let payload = cmd.encode().unwrap();
            prop_assert_eq!(Command::decode(&payload).unwrap(), cmd.clone());
            let frame = cmd.to_frame(seq).unwrap();
            let datagram = frame.encode().unwrap();
            let back: Vec<_> = crate::frame::frames(&datagram).collect();
            prop_assert_eq!(back, vec![Ok(frame)]);
        }

        #[test]
        fn pcmd_from_pilot_is_always_in_range(r in any::<i8>(), p in any::<i8>(), y in any::<i8>(), g in any::<i8>(), flag in any::<u8>()) {
            let pcmd = Pcmd::from_pilot(PilotCommand { roll_pct: r, pitch_pct: p, yaw_pct: y, gaz_pct: g, flag }, 0);
            for v in [pcmd.roll_pct, pcmd.pitch_pct, pcmd.yaw_pct, pcmd.gaz_pct] {
                prop_assert!((-100..=100).contains(&v));
            }
            prop_assert_eq!(pcmd.use_roll_pitch, flag != 0);
            prop_assert_eq!(pcmd.roll_pct, r.clamp(-100, 100));
        }
    }
}
