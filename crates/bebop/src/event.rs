//! Drone→controller ARCommands the daemon receives (decode) and the emulator
//! sends (encode).
//!
//! Contract: ids, argument order and types are those of arsdk-xml
//! `legacy-branch` as listed in docs/bebop-wire.md §3.4 (the XML lists the rest). Any
//! `(project, class, command)` not modelled here decodes to
//! [`Event::Unknown`] without looking at its arguments, so newer firmware
//! messages are skipped (the caller still acks their frame). A known message
//! with bad arguments (truncated, trailing bytes, unknown enum value,
//! non-finite float, bad string) is a [`DecodeError`]. Events on the NON_ACK
//! class travel on buffer 127 as DATA, all others on 126 as DATA_WITH_ACK.

use skyframe_msgs::link::FlyingState;

use crate::frame::buffer;
use crate::wire::{
    CommandId, DecodeError, EncodeError, Message, Reader, put_enum, put_f32, put_f64, put_string,
    wire_enum,
};

wire_enum! {
    /// `PilotingState.AlertStateChanged.state`.
    AlertState {
        None = 0,
        User = 1,
        CutOut = 2,
        CriticalBattery = 3,
        LowBattery = 4,
        TooMuchAngle = 5,
    }
}

wire_enum! {
    /// `MediaRecordState.PictureStateChangedV2.state`.
    PictureState {
        Ready = 0,
        Busy = 1,
        NotAvailable = 2,
    }
}

wire_enum! {
    /// `MediaRecordState.PictureStateChangedV2.error`.
    PictureStateError {
        Ok = 0,
        Unknown = 1,
        CameraKo = 2,
        MemoryFull = 3,
        LowBattery = 4,
    }
}

wire_enum! {
    /// `MediaRecordEvent.PictureEventChanged.event`.
    PictureEvent {
        Taken = 0,
        Failed = 1,
    }
}

wire_enum! {
    /// `MediaRecordEvent.PictureEventChanged.error`.
    PictureEventError {
        Ok = 0,
        Unknown = 1,
        Busy = 2,
        NotAvailable = 3,
        MemoryFull = 4,
        LowBattery = 5,
    }
}

wire_enum! {
    /// `MediaStreamingState.VideoEnableChanged.enabled`.
    VideoEnableState {
        Enabled = 0,
        Disabled = 1,
        Error = 2,
    }
}

wire_enum! {
    /// `NetworkEvent.Disconnection.cause`.
    DisconnectionCause {
        OffButton = 0,
        Unknown = 1,
    }
}

/// `FlyingStateChanged.state` on the wire; the numbering is that of
/// [`FlyingState`].
pub fn flying_state_from_wire(value: i32) -> Option<FlyingState> {
    Some(match value {
        0 => FlyingState::Landed,
        1 => FlyingState::TakingOff,
        2 => FlyingState::Hovering,
        3 => FlyingState::Flying,
        4 => FlyingState::Landing,
        5 => FlyingState::Emergency,
        6 => FlyingState::UserTakeOff,
        7 => FlyingState::MotorRamping,
        8 => FlyingState::EmergencyLanding,
        _ => return None,
    })
}

/// A setting's `current, min, max` as its `*Changed` event reports it, in
/// the setting's unit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SettingRange {
    pub current: f32,
    pub min: f32,
    pub max: f32,
}

/// Every drone→controller message the daemon uses.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// `common.NetworkEvent.Disconnection` (0,1,0): the drone is going away.
    Disconnection { cause: DisconnectionCause },
    /// `common.SettingsState.AllSettingsChanged` (0,3,0): end of AllSettings.
    AllSettingsChanged,
    /// `common.CommonState.AllStatesChanged` (0,5,0): end of AllStates.
    AllStatesChanged,
    /// `common.CommonState.BatteryStateChanged` (0,5,1), NON_ACK.
    BatteryStateChanged { percent: u8 },
    /// `common.CommonState.CurrentDateChanged` (0,5,4).
    CurrentDateChanged { date: String },
    /// `common.CommonState.CurrentTimeChanged` (0,5,5).
    CurrentTimeChanged { time: String },
    /// `ardrone3.MediaRecordEvent.PictureEventChanged` (1,3,0).
    PictureEventChanged {
        event: PictureEvent,
        error: PictureEventError,
    },
    /// `ardrone3.PilotingState.FlatTrimChanged` (1,4,0).
    FlatTrimChanged,
    /// `ardrone3.PilotingState.FlyingStateChanged` (1,4,1).
    FlyingStateChanged { state: FlyingState },
    /// `ardrone3.PilotingState.AlertStateChanged` (1,4,2).
    AlertStateChanged { state: AlertState },
    /// `ardrone3.PilotingState.PositionChanged` (1,4,4), NON_ACK; GPS, 500.0
    /// = not available.
    PositionChanged {
        latitude_deg: f64,
        longitude_deg: f64,
        altitude_m: f64,
    },
    /// `ardrone3.PilotingState.SpeedChanged` (1,4,5), NON_ACK; north, east,
    /// down.
    SpeedChanged {
        speed_north_m_s: f32,
        speed_east_m_s: f32,
        speed_down_m_s: f32,
    },
    /// `ardrone3.PilotingState.AttitudeChanged` (1,4,6), NON_ACK.
    AttitudeChanged {
        roll_rad: f32,
        pitch_rad: f32,
        yaw_rad: f32,
    },
    /// `ardrone3.PilotingState.AltitudeChanged` (1,4,8), NON_ACK; above the
    /// take-off point.
    AltitudeChanged { altitude_m: f64 },
    /// `ardrone3.PilotingSettingsState.MaxAltitudeChanged` (1,6,0).
    MaxAltitudeChanged { range_m: SettingRange },
    /// `ardrone3.PilotingSettingsState.MaxTiltChanged` (1,6,1).
    MaxTiltChanged { range_deg: SettingRange },
    /// `ardrone3.MediaRecordState.PictureStateChangedV2` (1,8,2).
    PictureStateChangedV2 {
        state: PictureState,
        error: PictureStateError,
    },
    /// `ardrone3.SpeedSettingsState.MaxVerticalSpeedChanged` (1,12,0).
    MaxVerticalSpeedChanged { range_m_s: SettingRange },
    /// `ardrone3.SpeedSettingsState.MaxRotationSpeedChanged` (1,12,1).
    MaxRotationSpeedChanged { range_deg_s: SettingRange },
    /// `ardrone3.MediaStreamingState.VideoEnableChanged` (1,22,0).
    VideoEnableChanged { state: VideoEnableState },
    /// `ardrone3.MediaStreamingState.VideoStreamModeChanged` (1,22,1).
    VideoStreamModeChanged {
        mode: crate::command::VideoStreamMode,
    },
    /// `ardrone3.CameraState.OrientationV2` (1,25,2), NON_ACK, degrees.
    CameraOrientationV2 { tilt_deg: f32, pan_deg: f32 },
    /// A message this codec does not model; skip it (and ack its frame).
    Unknown {
        project: u8,
        class: u8,
        command: u16,
    },
}

/// The wire id of every event this codec models, written once: [`Event::id`] and
/// [`Event::decode`] both read them (doc §4).
pub mod ids {
    use crate::wire::CommandId;

    pub const DISCONNECTION: CommandId = CommandId::new(0, 1, 0);
    pub const ALL_SETTINGS_CHANGED: CommandId = CommandId::new(0, 3, 0);
    pub const ALL_STATES_CHANGED: CommandId = CommandId::new(0, 5, 0);
    pub const BATTERY_STATE_CHANGED: CommandId = CommandId::new(0, 5, 1);
    pub const CURRENT_DATE_CHANGED: CommandId = CommandId::new(0, 5, 4);
    pub const CURRENT_TIME_CHANGED: CommandId = CommandId::new(0, 5, 5);
    pub const PICTURE_EVENT_CHANGED: CommandId = CommandId::new(1, 3, 0);
    pub const FLAT_TRIM_CHANGED: CommandId = CommandId::new(1, 4, 0);
    pub const FLYING_STATE_CHANGED: CommandId = CommandId::new(1, 4, 1);
    pub const ALERT_STATE_CHANGED: CommandId = CommandId::new(1, 4, 2);
    pub const POSITION_CHANGED: CommandId = CommandId::new(1, 4, 4);
    pub const SPEED_CHANGED: CommandId = CommandId::new(1, 4, 5);
    pub const ATTITUDE_CHANGED: CommandId = CommandId::new(1, 4, 6);
    pub const ALTITUDE_CHANGED: CommandId = CommandId::new(1, 4, 8);
    pub const MAX_ALTITUDE_CHANGED: CommandId = CommandId::new(1, 6, 0);
    pub const MAX_TILT_CHANGED: CommandId = CommandId::new(1, 6, 1);
    pub const PICTURE_STATE_CHANGED_V2: CommandId = CommandId::new(1, 8, 2);
    pub const MAX_VERTICAL_SPEED_CHANGED: CommandId = CommandId::new(1, 12, 0);
    pub const MAX_ROTATION_SPEED_CHANGED: CommandId = CommandId::new(1, 12, 1);
    pub const VIDEO_ENABLE_CHANGED: CommandId = CommandId::new(1, 22, 0);
    pub const VIDEO_STREAM_MODE_CHANGED: CommandId = CommandId::new(1, 22, 1);
    pub const CAMERA_ORIENTATION_V2: CommandId = CommandId::new(1, 25, 2);
}

impl Event {
    /// Decode one ARCommands payload.
    pub fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let (id, args) = CommandId::split(payload)?;
        let mut r = Reader::new(args);
        let range = |r: &mut Reader<'_>| -> Result<SettingRange, DecodeError> {
            Ok(SettingRange {
                current: r.f32("current")?,
                min: r.f32("min")?,
                max: r.f32("max")?,
            })
        };
        let (event, name) = match id {
            ids::DISCONNECTION => (
                Self::Disconnection {
                    cause: r.enumeration("cause", DisconnectionCause::from_wire)?,
                },
                "Disconnection",
            ),
            ids::ALL_SETTINGS_CHANGED => (Self::AllSettingsChanged, "AllSettingsChanged"),
            ids::ALL_STATES_CHANGED => (Self::AllStatesChanged, "AllStatesChanged"),
            ids::BATTERY_STATE_CHANGED => (
                Self::BatteryStateChanged {
                    percent: r.u8("percent")?,
                },
                "BatteryStateChanged",
            ),
            ids::CURRENT_DATE_CHANGED => (
                Self::CurrentDateChanged {
                    date: r.string("date")?,
                },
                "CurrentDateChanged",
            ),
            ids::CURRENT_TIME_CHANGED => (
                Self::CurrentTimeChanged {
                    time: r.string("time")?,
                },
                "CurrentTimeChanged",
            ),
            ids::PICTURE_EVENT_CHANGED => (
                Self::PictureEventChanged {
                    event: r.enumeration("event", PictureEvent::from_wire)?,
                    error: r.enumeration("error", PictureEventError::from_wire)?,
                },
                "PictureEventChanged",
            ),
            ids::FLAT_TRIM_CHANGED => (Self::FlatTrimChanged, "FlatTrimChanged"),
            ids::FLYING_STATE_CHANGED => (
                Self::FlyingStateChanged {
                    state: r.enumeration("state", flying_state_from_wire)?,
                },
                "FlyingStateChanged",
            ),
            ids::ALERT_STATE_CHANGED => (
                Self::AlertStateChanged {
                    state: r.enumeration("state", AlertState::from_wire)?,
                },
                "AlertStateChanged",
            ),
            ids::POSITION_CHANGED => (
                Self::PositionChanged {
                    latitude_deg: r.f64("latitude")?,
                    longitude_deg: r.f64("longitude")?,
                    altitude_m: r.f64("altitude")?,
                },
                "PositionChanged",
            ),
            ids::SPEED_CHANGED => (
                Self::SpeedChanged {
                    speed_north_m_s: r.f32("speedX")?,
                    speed_east_m_s: r.f32("speedY")?,
                    speed_down_m_s: r.f32("speedZ")?,
                },
                "SpeedChanged",
            ),
            ids::ATTITUDE_CHANGED => (
                Self::AttitudeChanged {
                    roll_rad: r.f32("roll")?,
                    pitch_rad: r.f32("pitch")?,
                    yaw_rad: r.f32("yaw")?,
                },
                "AttitudeChanged",
            ),
            ids::ALTITUDE_CHANGED => (
                Self::AltitudeChanged {
                    altitude_m: r.f64("altitude")?,
                },
                "AltitudeChanged",
            ),
            ids::MAX_ALTITUDE_CHANGED => (
                Self::MaxAltitudeChanged {
                    range_m: range(&mut r)?,
                },
                "MaxAltitudeChanged",
            ),
            ids::MAX_TILT_CHANGED => (
                Self::MaxTiltChanged {
                    range_deg: range(&mut r)?,
                },
                "MaxTiltChanged",
            ),
            ids::PICTURE_STATE_CHANGED_V2 => (
                Self::PictureStateChangedV2 {
                    state: r.enumeration("state", PictureState::from_wire)?,
                    error: r.enumeration("error", PictureStateError::from_wire)?,
                },
                "PictureStateChangedV2",
            ),
            ids::MAX_VERTICAL_SPEED_CHANGED => (
                Self::MaxVerticalSpeedChanged {
                    range_m_s: range(&mut r)?,
                },
                "MaxVerticalSpeedChanged",
            ),
            ids::MAX_ROTATION_SPEED_CHANGED => (
                Self::MaxRotationSpeedChanged {
                    range_deg_s: range(&mut r)?,
                },
                "MaxRotationSpeedChanged",
            ),
            ids::VIDEO_ENABLE_CHANGED => (
                Self::VideoEnableChanged {
                    state: r.enumeration("enabled", VideoEnableState::from_wire)?,
                },
                "VideoEnableChanged",
            ),
            ids::VIDEO_STREAM_MODE_CHANGED => (
                Self::VideoStreamModeChanged {
                    mode: r.enumeration("mode", crate::command::VideoStreamMode::from_wire)?,
                },
                "VideoStreamModeChanged",
            ),
            ids::CAMERA_ORIENTATION_V2 => (
                Self::CameraOrientationV2 {
                    tilt_deg: r.f32("tilt")?,
                    pan_deg: r.f32("pan")?,
                },
                "CameraState.OrientationV2",
            ),
            _ => {
                return Ok(Self::Unknown {
                    project: id.project,
                    class: id.class,
                    command: id.command,
                });
            }
        };
        r.finish(name)?;
        Ok(event)
    }
}

impl Message for Event {
    fn id(&self) -> CommandId {
        match self {
            Self::Disconnection { .. } => ids::DISCONNECTION,
            Self::AllSettingsChanged => ids::ALL_SETTINGS_CHANGED,
            Self::AllStatesChanged => ids::ALL_STATES_CHANGED,
            Self::BatteryStateChanged { .. } => ids::BATTERY_STATE_CHANGED,
            Self::CurrentDateChanged { .. } => ids::CURRENT_DATE_CHANGED,
            Self::CurrentTimeChanged { .. } => ids::CURRENT_TIME_CHANGED,
            Self::PictureEventChanged { .. } => ids::PICTURE_EVENT_CHANGED,
            Self::FlatTrimChanged => ids::FLAT_TRIM_CHANGED,
            Self::FlyingStateChanged { .. } => ids::FLYING_STATE_CHANGED,
            Self::AlertStateChanged { .. } => ids::ALERT_STATE_CHANGED,
            Self::PositionChanged { .. } => ids::POSITION_CHANGED,
            Self::SpeedChanged { .. } => ids::SPEED_CHANGED,
            Self::AttitudeChanged { .. } => ids::ATTITUDE_CHANGED,
            Self::AltitudeChanged { .. } => ids::ALTITUDE_CHANGED,
            Self::MaxAltitudeChanged { .. } => ids::MAX_ALTITUDE_CHANGED,
            Self::MaxTiltChanged { .. } => ids::MAX_TILT_CHANGED,
            Self::PictureStateChangedV2 { .. } => ids::PICTURE_STATE_CHANGED_V2,
            Self::MaxVerticalSpeedChanged { .. } => ids::MAX_VERTICAL_SPEED_CHANGED,
            Self::MaxRotationSpeedChanged { .. } => ids::MAX_ROTATION_SPEED_CHANGED,
            Self::VideoEnableChanged { .. } => ids::VIDEO_ENABLE_CHANGED,
            Self::VideoStreamModeChanged { .. } => ids::VIDEO_STREAM_MODE_CHANGED,
            Self::CameraOrientationV2 { .. } => ids::CAMERA_ORIENTATION_V2,
            Self::Unknown {
                project,
                class,
                command,
            } => CommandId::new(*project, *class, *command),
        }
    }

    /// The d2c buffer this event travels on (doc §3.3).
    fn buffer_id(&self) -> u8 {
        match self {
            Self::BatteryStateChanged { .. }
            | Self::PositionChanged { .. }
            | Self::SpeedChanged { .. }
            | Self::AttitudeChanged { .. }
            | Self::AltitudeChanged { .. }
            | Self::CameraOrientationV2 { .. } => buffer::D2C_NAVDATA,
            _ => buffer::D2C_EVENT,
        }
    }

    fn acknowledged(&self) -> bool {
        self.buffer_id() != buffer::D2C_NAVDATA
    }

    fn write_args(&self, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        if let Self::Unknown {
            project,
            class,
            command,
        } = *self
        {
            return Err(EncodeError::UnknownEvent {
                project,
                class,
                command,
            });
        }
        match self {
            Self::AllSettingsChanged | Self::AllStatesChanged | Self::FlatTrimChanged => {}
            Self::Disconnection { cause } => put_enum(out, cause.to_wire()),
            Self::BatteryStateChanged { percent } => out.push(*percent),
            Self::CurrentDateChanged { date } => put_string(out, "date", date)?,
            Self::CurrentTimeChanged { time } => put_string(out, "time", time)?,
            Self::PictureEventChanged { event, error } => {
                put_enum(out, event.to_wire());
                put_enum(out, error.to_wire());
            }
            Self::FlyingStateChanged { state } => put_enum(out, *state as i32),
            Self::AlertStateChanged { state } => put_enum(out, state.to_wire()),
            Self::PositionChanged {
                latitude_deg,
                longitude_deg,
                altitude_m,
            } => {
                put_f64(out, "latitude", *latitude_deg)?;
                put_f64(out, "longitude", *longitude_deg)?;
                put_f64(out, "altitude", *altitude_m)?;
            }
            Self::SpeedChanged {
                speed_north_m_s,
                speed_east_m_s,
                speed_down_m_s,
            } => {
                put_f32(out, "speedX", *speed_north_m_s)?;
                put_f32(out, "speedY", *speed_east_m_s)?;
                put_f32(out, "speedZ", *speed_down_m_s)?;
            }
            Self::AttitudeChanged {
                roll_rad,
                pitch_rad,
                yaw_rad,
            } => {
                put_f32(out, "roll", *roll_rad)?;
                put_f32(out, "pitch", *pitch_rad)?;
                put_f32(out, "yaw", *yaw_rad)?;
            }
            Self::AltitudeChanged { altitude_m } => put_f64(out, "altitude", *altitude_m)?,
            Self::MaxAltitudeChanged { range_m: range }
            | Self::MaxTiltChanged { range_deg: range }
            | Self::MaxVerticalSpeedChanged { range_m_s: range }
            | Self::MaxRotationSpeedChanged { range_deg_s: range } => {
                put_f32(out, "current", range.current)?;
                put_f32(out, "min", range.min)?;
                put_f32(out, "max", range.max)?;
            }
            Self::PictureStateChangedV2 { state, error } => {
                put_enum(out, state.to_wire());
                put_enum(out, error.to_wire());
            }
            Self::VideoEnableChanged { state } => put_enum(out, state.to_wire()),
            Self::VideoStreamModeChanged { mode } => put_enum(out, mode.to_wire()),
            Self::CameraOrientationV2 { tilt_deg, pan_deg } => {
                put_f32(out, "tilt", *tilt_deg)?;
                put_f32(out, "pan", *pan_deg)?;
            }
            // Refused before the header was written.
            Self::Unknown { .. } => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::command::VideoStreamMode;
    use crate::command::tests::{finite_f32, nul_free_string};
    use crate::frame::FrameType;
    use proptest::prelude::*;

    const FLYING_STATES: [FlyingState; 9] = [
        FlyingState::Landed,
        FlyingState::TakingOff,
        FlyingState::Hovering,
        FlyingState::Flying,
        FlyingState::Landing,
        FlyingState::Emergency,
        FlyingState::UserTakeOff,
        FlyingState::MotorRamping,
        FlyingState::EmergencyLanding,
    ];

    fn finite_f64() -> impl Strategy<Value = f64> {
        any::<f64>().prop_filter("finite", |v| v.is_finite())
    }

    fn arb_range() -> impl Strategy<Value = SettingRange> {
        (finite_f32(), finite_f32(), finite_f32()).prop_map(|(current, min, max)| SettingRange {
            current,
            min,
            max,
        })
    }

    fn arb_event() -> impl Strategy<Value = Event> {
        prop_oneof![
            prop::sample::select(DisconnectionCause::ALL)
                .prop_map(|cause| Event::Disconnection { cause }),
            Just(Event::AllSettingsChanged),
            Just(Event::AllStatesChanged),
            any::<u8>().prop_map(|percent| Event::BatteryStateChanged { percent }),
            nul_free_string().prop_map(|date| Event::CurrentDateChanged { date }),
            nul_free_string().prop_map(|time| Event::CurrentTimeChanged { time }),
            (
                prop::sample::select(PictureEvent::ALL),
                prop::sample::select(PictureEventError::ALL)
            )
                .prop_map(|(event, error)| Event::PictureEventChanged { event, error }),
            Just(Event::FlatTrimChanged),
            prop::sample::select(FLYING_STATES.to_vec())
                .prop_map(|state| Event::FlyingStateChanged { state }),
            prop::sample::select(AlertState::ALL)
                .prop_map(|state| Event::AlertStateChanged { state }),
            (finite_f64(), finite_f64(), finite_f64()).prop_map(|(a, b, c)| {
                Event::PositionChanged {
                    latitude_deg: a,
                    longitude_deg: b,
                    altitude_m: c,
                }
            }),
            (finite_f32(), finite_f32(), finite_f32()).prop_map(|(a, b, c)| Event::SpeedChanged {
                speed_north_m_s: a,
                speed_east_m_s: b,
                speed_down_m_s: c,
            }),
            (finite_f32(), finite_f32(), finite_f32()).prop_map(|(a, b, c)| {
                Event::AttitudeChanged {
                    roll_rad: a,
                    pitch_rad: b,
                    yaw_rad: c,
                }
            }),
            finite_f64().prop_map(|altitude_m| Event::AltitudeChanged { altitude_m }),
            arb_range().prop_map(|range_m| Event::MaxAltitudeChanged { range_m }),
            arb_range().prop_map(|range_deg| Event::MaxTiltChanged { range_deg }),
            (
                prop::sample::select(PictureState::ALL),
                prop::sample::select(PictureStateError::ALL)
            )
                .prop_map(|(state, error)| Event::PictureStateChangedV2 { state, error }),
            arb_range().prop_map(|range_m_s| Event::MaxVerticalSpeedChanged { range_m_s }),
            arb_range().prop_map(|range_deg_s| Event::MaxRotationSpeedChanged { range_deg_s }),
            prop::sample::select(VideoEnableState::ALL)
                .prop_map(|state| Event::VideoEnableChanged { state }),
            prop::sample::select(VideoStreamMode::ALL)
                .prop_map(|mode| Event::VideoStreamModeChanged { mode }),
            (finite_f32(), finite_f32())
                .prop_map(|(tilt_deg, pan_deg)| Event::CameraOrientationV2 { tilt_deg, pan_deg }),
        ]
    }

    #[test]
    fn flying_state_numbering_matches_msgs() {
        for state in FLYING_STATES {
            assert_eq!(flying_state_from_wire(state as i32), Some(state));
        }
        assert_eq!(flying_state_from_wire(9), None);
        assert_eq!(flying_state_from_wire(-1), None);
    }

    #[test]
    fn unknown_ids_skip_their_arguments() {
        // PilotingState.GpsLocationChanged (1,4,9): not modelled.
        let payload = [1, 4, 9, 0, 1, 2, 3, 4, 5];
        assert_eq!(
            Event::decode(&payload),
            Ok(Event::Unknown {
                project: 1,
                class: 4,
                command: 9
            })
        );
        assert_eq!(
            Event::Unknown {
                project: 1,
                class: 4,
                command: 9
            }
            .encode(),
            Err(EncodeError::UnknownEvent {
                project: 1,
                class: 4,
                command: 9
            })
        );
    }

    #[test]
    fn known_ids_with_bad_arguments_are_errors() {
        assert_eq!(
            Event::decode(&[1, 4, 1, 0, 9, 0, 0, 0]),
            Err(DecodeError::UnknownEnumValue {
                field: "state",
                value: 9
            })
        );
        assert_eq!(
            Event::decode(&[1, 4, 8, 0, 0, 0, 0, 0]),
            Err(DecodeError::Truncated { field: "altitude" })
        );
        let mut nan_speed = vec![1, 4, 5, 0];
        nan_speed.extend_from_slice(&0.5f32.to_le_bytes());
        nan_speed.extend_from_slice(&f32::NAN.to_le_bytes());
        nan_speed.extend_from_slice(&0.5f32.to_le_bytes());
        assert_eq!(
            Event::decode(&nan_speed),
            Err(DecodeError::NonFinite { field: "speedY" })
        );
    }

    #[test]
    fn buffers_follow_the_xml_class() {
        let alt = Event::AltitudeChanged { altitude_m: 1.0 };
        assert_eq!(alt.buffer_id(), buffer::D2C_NAVDATA);
        assert_eq!(alt.frame_type(), FrameType::Data);
        let fs = Event::FlyingStateChanged {
            state: FlyingState::Hovering,
        };
        assert_eq!(fs.buffer_id(), buffer::D2C_EVENT);
        assert!(fs.to_frame(1).unwrap().needs_ack());
    }

    proptest! {
        #[test]
        fn decode_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..64)) {
            let _ = Event::decode(&bytes);
        }

        #[test]
        fn decode_of_any_datagram_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
            for frame in crate::frame::frames(&bytes).flatten() {
                let _ = Event::decode(&frame.payload);
                let _ = crate::command::Command::decode(&frame.payload);
            }
        }

        #[test]
        fn round_trip(event in arb_event(), seq in any::<u8>()) {
            let payload = event.encode().unwrap();
            prop_assert_eq!(Event::decode(&payload).unwrap(), event.clone());
            let frame = event.to_frame(seq).unwrap();
            let back: Vec<_> = crate::frame::frames(&frame.encode().unwrap()).collect();
            prop_assert_eq!(back, vec![Ok(frame)]);
        }
    }
}
