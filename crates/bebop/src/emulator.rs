//! The drone side of a Bebop 2 session, flying any [`DroneLink`] world.
//!
//! Contract: pure — time is injected as a `Duration` since the emulator
//! started (it never goes backwards) and the world advances to exactly that
//! time; no socket, no clock, no sleep. The caller feeds each datagram from
//! the controller to [`DroneCore::on_datagram`], calls [`DroneCore::step`]
//! at least every 33 ms and at [`DroneCore::next_deadline`], and sends the
//! returned datagrams (one frame each, so clients that read only the first
//! frame of a datagram, like node-bebop, miss nothing) to the controller.
//!
//! Protocol (doc §1.4, §2, §3): every DATA_WITH_ACK frame is acked, duplicates
//! included, unknown commands too; ACK frames on buffers below 128 (pyparrot
//! acks our ACKs) are ignored; pings are ponged and the drone pings every
//! `ping_period_ms`; its own events go on the stop-and-wait buffer 126
//! (150 ms × 5) and navdata on 127. AllSettings / AllStates answer with every
//! setting / state this codec models, then AllSettingsChanged /
//! AllStatesChanged. Telemetry from the world (5 Hz on `SimDrone`) becomes
//! Attitude, Speed, Altitude and Position (500 = no GPS) on 127; flying state
//! and alerts are sent on change. Frames of the world's z-up world frame
//! become the drone's north-east-down: north = x, east = −y, down = −z,
//! yaw_ned = −yaw_world (roll and pitch keep their sign).
//!
//! Real-drone behaviour it reproduces (doc §6.2): no PCMD for
//! `pcmd_hold_ms` → the drone hovers on its own (a hover PCMD to the world);
//! nothing from the controller for `controller_gone_ms` → controller gone:
//! keep hovering (no GPS indoors, so no return-home); at or below
//! `auto_land_battery_pct` in the air the drone lands by itself. Emergency is
//! obeyed when the controller sends it, never raised here.
//!
//! Video: with a camera switch, `VideoEnable(1)` turns the world's camera on
//! and [`DroneCore::take_frame`] hands out its newest frame for the server to
//! encode and stream; `VideoEnable(0)` turns it off again. A world that
//! defers its rendering ([`DroneLink::take_deferred_frame`]) hands out a
//! [`StreamFrame::Deferred`], which the server renders on its video thread.
//!
//! Telemetry: the drone sends the world's samples as they are; their errors
//! are the world's (`SimDrone` carries the Bebop's, `skyframe_sim::telemetry`).

use std::time::Duration;

use skyframe_msgs::Tick;
use skyframe_msgs::link::{
    CameraFrame, DroneCommand, DroneLink, FlyingState, PilotCommand, Telemetry,
};

use crate::command::{Command, VideoStreamMode};
use crate::event::{
    AlertState, Event, PictureEvent, PictureEventError, PictureState, PictureStateError,
    SettingRange, VideoEnableState,
};
use crate::frame::{Frame, FrameType, ack_for, buffer, frames};
use crate::transport::{AckChannel, AckOutcome, DuplicateFilter, SeqCounters};
use crate::wire::DecodeError;
use crate::wire::Message;

/// Behaviour thresholds of the emulated drone.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DroneConfig {
    /// No PCMD for this long: hover.
    pub pcmd_hold_ms: u64,
    /// Nothing from the controller for this long: it is gone.
    pub controller_gone_ms: u64,
    pub ping_period_ms: u64,
    pub ack_timeout_ms: u64,
    pub ack_retries: u32,
    /// Alerts at these battery levels.
    pub low_battery_pct: u8,
    pub critical_battery_pct: u8,
    /// The drone lands by itself at or below this.
    pub auto_land_battery_pct: u8,
    /// With a camera: stream at most one frame per this interval, ms (0 =
    /// every camera frame, the real drone's 30 fps). Rendering a frame
    /// costs tens of milliseconds of CPU; tests that fly the whole daemon
    /// on one machine stream 15 fps so its nodes keep up.
    pub video_frame_interval_ms: u64,
    /// An IDR (with SPS and PPS) every this many streamed frames. Each
    /// lost slice damages the pictures after it until the next IDR, so a
    /// lossy link decodes more with a shorter interval (docs/bebop.md).
    pub video_idr_interval_frames: u32,
}

/// The longest `video_frame_interval_ms` accepted: one frame a minute is
/// already no video stream (`--no-video` is the way to stream none).
pub const MAX_VIDEO_FRAME_INTERVAL_MS: u64 = 60_000;

impl DroneConfig {
    pub fn validate(&self) -> Result<(), DroneConfigError> {
        if self.video_frame_interval_ms > MAX_VIDEO_FRAME_INTERVAL_MS {
            return Err(DroneConfigError::FrameInterval {
                value: self.video_frame_interval_ms,
            });
        }
        if self.video_idr_interval_frames == 0 {
            return Err(DroneConfigError::IdrInterval);
        }
        Ok(())
    }
}

/// A [`DroneConfig`] value out of range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DroneConfigError {
    #[error(
        "`video_frame_interval_ms` = {value} must be at most {MAX_VIDEO_FRAME_INTERVAL_MS} (0 = every camera frame)"
    )]
    FrameInterval { value: u64 },
    #[error("`video_idr_interval_frames` = 0 must be at least 1")]
    IdrInterval,
}

impl Default for DroneConfig {
    fn default() -> Self {
        Self {
            pcmd_hold_ms: 500,
            controller_gone_ms: 5000,
            ping_period_ms: 500,
            ack_timeout_ms: 150,
            ack_retries: 5,
            low_battery_pct: 20,
            critical_battery_pct: 10,
            auto_land_battery_pct: 5,
            video_frame_interval_ms: 0,
            video_idr_interval_frames: 30,
        }
    }
}

/// Why the emulated drone stopped.
#[derive(Debug, thiserror::Error)]
pub enum DroneError {
    #[error("the emulated world failed: {0}")]
    World(Box<dyn std::error::Error + Send + Sync>),
    #[error("drone config: {0}")]
    Config(#[from] DroneConfigError),
}

/// Counters and the state a test or the CLI can watch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DroneStatus {
    pub t: Duration,
    /// The world's newest sample, as the drone sends it.
    pub telemetry: Option<Telemetry>,
    /// A controller is talking to the drone (heard within `controller_gone_ms`).
    pub controller_present: bool,
    /// The drone hovers on its own because PCMD stopped.
    pub holding_hover: bool,
    /// Times it began to hover on its own while in the air.
    pub airborne_hover_holds: u64,
    pub video_enabled: bool,
    pub datagrams_in: u64,
    pub commands_in: u64,
    pub pcmds_in: u64,
    pub unknown_commands: u64,
    pub bad_frames: u64,
    pub duplicates: u64,
    pub takeoffs: u64,
    pub landings: u64,
    pub emergencies: u64,
    pub auto_landings: u64,
    pub photos: u64,
    /// Camera-tilt commands (OrientationV2) applied, repeats included.
    pub camera_tilts: u64,
}

/// Switches the world's camera on or off (`SimDrone::set_frame_output`).
pub type CameraSwitch<W> = fn(&mut W, bool);

/// A camera frame for the video stream: rendered by the world in its poll,
/// or left by it to be rendered where the caller likes
/// ([`DroneLink::take_deferred_frame`]).
pub enum StreamFrame {
    Rendered(Box<CameraFrame>),
    Deferred(skyframe_msgs::link::DeferredFrame),
}

impl StreamFrame {
    /// The picture (rendering it now if it was left unrendered).
    pub fn into_frame(self) -> CameraFrame {
        match self {
            StreamFrame::Rendered(frame) => *frame,
            StreamFrame::Deferred(render) => render(),
        }
    }
}

/// The emulated drone: protocol state plus the world it flies.
pub struct DroneCore<W> {
    world: W,
    camera: Option<CameraSwitch<W>>,
    frame: Option<StreamFrame>,
    config: DroneConfig,
    seqs: SeqCounters,
    dups: DuplicateFilter,
    events: AckChannel,
    outbox: Vec<Frame>,
    last_rx: Option<Duration>,
    last_pcmd: Option<Duration>,
    /// When the newest camera frame was taken from the world.
    last_frame_at: Option<Duration>,
    next_ping: Duration,
    flying_state: Option<FlyingState>,
    battery_pct: Option<u8>,
    alert: AlertState,
    max_altitude_m: SettingRange,
    max_tilt_deg: SettingRange,
    max_vertical_speed_m_s: SettingRange,
    max_rotation_speed_deg_s: SettingRange,
    camera_tilt_deg: f32,
    stream_mode: VideoStreamMode,
    status: DroneStatus,
    /// A media store stores each photo before it is reported taken.
    media_store: bool,
    /// PictureV2s waiting for the media store.
    photo_requests: u32,
}

fn ms(value: u64) -> Duration {
    Duration::from_millis(value)
}

/// The world's tick at `t` (30 Hz index, exact nanoseconds).
fn tick(t: Duration) -> Tick {
    let t_ns = u64::try_from(t.as_nanos()).unwrap_or(u64::MAX);
    Tick {
        index: t_ns / (1_000_000_000 / Tick::RATE_HZ),
        t_ns,
    }
}

fn airborne(state: Option<FlyingState>) -> bool {
    matches!(
        state,
        Some(FlyingState::TakingOff | FlyingState::Hovering | FlyingState::Flying)
    )
}

impl<W: DroneLink> DroneCore<W> {
    /// A drone flying `world`; with `camera`, the world renders frames only
    /// while the controller has the video stream enabled. A config out of
    /// range is refused.
    pub fn new(
        world: W,
        config: DroneConfig,
        camera: Option<CameraSwitch<W>>,
    ) -> Result<Self, DroneError> {
        config.validate()?;
        Ok(Self {
            world,
            camera,
            frame: None,
            config,
            seqs: SeqCounters::default(),
            dups: DuplicateFilter::default(),
            events: AckChannel::new(
                buffer::D2C_EVENT,
                ms(config.ack_timeout_ms),
                config.ack_retries,
            ),
            outbox: Vec::new(),
            last_rx: None,
            last_pcmd: None,
            last_frame_at: None,
            next_ping: Duration::ZERO,
            flying_state: None,
            battery_pct: None,
            alert: AlertState::None,
            // The doc's suggested emulator envelope (§7.2).
            max_altitude_m: SettingRange {
                current: 30.0,
                min: 0.5,
                max: 150.0,
            },
            max_tilt_deg: SettingRange {
                current: 15.0,
                min: 5.0,
                max: 35.0,
            },
            max_vertical_speed_m_s: SettingRange {
                current: 1.0,
                min: 0.5,
                max: 6.0,
            },
            max_rotation_speed_deg_s: SettingRange {
                current: 100.0,
                min: 10.0,
                max: 200.0,
            },
            camera_tilt_deg: 0.0,
            stream_mode: VideoStreamMode::LowLatency,
            status: DroneStatus::default(),
            media_store: false,
            photo_requests: 0,
        })
    }

    pub fn world(&self) -> &W {
        &self.world
    }

    pub fn world_mut(&mut self) -> &mut W {
        &mut self.world
    }

    pub fn status(&self) -> DroneStatus {
        self.status
    }

    /// With a media store, a PictureV2 answers `busy` at once and waits for
    /// [`DroneCore::photo_stored`] before `taken` (or `failed`) and `ready`,
    /// as the drone reports a photo taken once its file is written; without
    /// one (the default) the three events follow at once.
    pub fn set_media_store(&mut self, on: bool) {
        self.media_store = on;
    }

    /// The PictureV2s since the last call that the media store is to store.
    pub fn take_photo_requests(&mut self) -> u32 {
        std::mem::take(&mut self.photo_requests)
    }

    /// The media store's answer to one photo request: `taken` and `ready`,
    /// or `failed` with `error` (e.g. `memoryFull`) and `ready`.
    pub fn photo_stored(&mut self, result: Result<(), PictureEventError>) {
        let (event, error, state_error) = match result {
            Ok(()) => (
                PictureEvent::Taken,
                PictureEventError::Ok,
                PictureStateError::Ok,
            ),
            Err(PictureEventError::MemoryFull) => (
                PictureEvent::Failed,
                PictureEventError::MemoryFull,
                PictureStateError::MemoryFull,
            ),
            Err(error) => (PictureEvent::Failed, error, PictureStateError::Unknown),
        };
        self.event(Event::PictureEventChanged { event, error });
        self.event(Event::PictureStateChangedV2 {
            state: PictureState::Ready,
            error: state_error,
        });
    }

    /// A new controller completed the handshake at `now`: fresh counters,
    /// duplicate window and event queue (the SDK makes a new manager per
    /// connection); the world flies on.
    pub fn new_session(&mut self, now: Duration) {
        self.seqs = SeqCounters::default();
        self.dups = DuplicateFilter::default();
        self.events = AckChannel::new(
            buffer::D2C_EVENT,
            ms(self.config.ack_timeout_ms),
            self.config.ack_retries,
        );
        self.outbox.clear();
        self.last_rx = Some(now);
        self.next_ping = now;
        self.status.controller_present = true;
    }

    fn world_send(&mut self, now: Duration, command: DroneCommand) -> Result<(), DroneError> {
        self.world
            .send(tick(now), command)
            .map_err(|error| DroneError::World(Box::new(error)))
    }

    /// Take in one datagram from the controller.
    pub fn on_datagram(&mut self, now: Duration, datagram: &[u8]) -> Result<(), DroneError> {
        self.status.datagrams_in += 1;
        let mut any_good = false;
        for frame in frames(datagram) {
            match frame {
                Ok(frame) => {
                    any_good = true;
                    self.on_frame(now, frame)?;
                }
                Err(_) => self.status.bad_frames += 1,
            }
        }
        if any_good {
            self.last_rx = Some(now);
            self.status.controller_present = true;
        }
        Ok(())
    }

    fn on_frame(&mut self, now: Duration, frame: Frame) -> Result<(), DroneError> {
        if frame.frame_type == FrameType::Ack {
            // pyparrot acks our ACKs on buffer 11 (doc §2.6): only ACKs for
            // our event buffer count.
            if let Some((buffer::D2C_EVENT, seq)) = frame.acknowledged() {
                self.events.acked(seq);
            }
            return Ok(());
        }
        match frame.buffer_id {
            buffer::PING => {
                let seq = self.seqs.next(buffer::PONG);
                self.outbox.push(Frame {
                    frame_type: FrameType::Data,
                    buffer_id: buffer::PONG,
                    seq,
                    payload: frame.payload,
                });
                Ok(())
            }
            buffer::PONG => Ok(()),
            buffer_id => {
                if let Some(ack) = ack_for(&frame, 0) {
                    let seq = self.seqs.next(ack.buffer_id);
                    self.outbox.push(Frame { seq, ..ack });
                }
                if !self.dups.accept(buffer_id, frame.seq) {
                    self.status.duplicates += 1;
                    return Ok(());
                }
                match Command::decode(&frame.payload) {
                    Ok(command) => self.apply(now, command),
                    Err(DecodeError::UnknownCommand { .. }) => {
                        self.status.unknown_commands += 1;
                        Ok(())
                    }
                    Err(_) => {
                        self.status.bad_frames += 1;
                        Ok(())
                    }
                }
            }
        }
    }

    fn event(&mut self, event: Event) {
        // Every event this core builds has finite arguments and no interior
        // NUL, so encoding cannot fail.
        let Ok(payload) = event.encode() else {
            return;
        };
        if event.frame_type() == FrameType::DataWithAck {
            let forever = matches!(event, Event::AllSettingsChanged | Event::AllStatesChanged);
            self.events.push(payload, forever);
        } else {
            let seq = self.seqs.next(buffer::D2C_NAVDATA);
            self.outbox.push(Frame {
                frame_type: FrameType::Data,
                buffer_id: buffer::D2C_NAVDATA,
                seq,
                payload,
            });
        }
    }

    fn apply(&mut self, now: Duration, command: Command) -> Result<(), DroneError> {
        self.status.commands_in += 1;
        match command {
            Command::Pcmd(pcmd) => {
                self.status.pcmds_in += 1;
                self.last_pcmd = Some(now);
                self.status.holding_hover = false;
                self.world_send(
                    now,
                    DroneCommand::Pilot(PilotCommand {
                        roll_pct: pcmd.roll_pct,
                        pitch_pct: pcmd.pitch_pct,
                        yaw_pct: pcmd.yaw_pct,
                        gaz_pct: pcmd.gaz_pct,
                        flag: u8::from(pcmd.use_roll_pitch),
                    }),
                )?;
            }
            Command::TakeOff => {
                self.status.takeoffs += 1;
                self.world_send(now, DroneCommand::TakeOff)?;
            }
            Command::Landing => {
                self.status.landings += 1;
                self.world_send(now, DroneCommand::Land)?;
            }
            Command::Emergency => {
                self.status.emergencies += 1;
                self.world_send(now, DroneCommand::Emergency)?;
            }
            Command::FlatTrim => self.event(Event::FlatTrimChanged),
            Command::CameraOrientationV2 { tilt_deg, .. } => {
                // The Bebop 2's virtual gimbal limits (doc §7.1).
                self.camera_tilt_deg = tilt_deg.clamp(-83.0, 17.0);
                self.status.camera_tilts += 1;
                self.world_send(
                    now,
                    DroneCommand::CameraTilt {
                        tilt_deg: self.camera_tilt_deg,
                    },
                )?;
                self.event(Event::CameraOrientationV2 {
                    tilt_deg: self.camera_tilt_deg,
                    pan_deg: 0.0,
                });
            }
            Command::TakePictureV2 => {
                self.status.photos += 1;
                self.world_send(now, DroneCommand::TakePhoto)?;
                self.event(Event::PictureStateChangedV2 {
                    state: PictureState::Busy,
                    error: PictureStateError::Ok,
                });
                if self.media_store {
                    self.photo_requests += 1;
                } else {
                    self.photo_stored(Ok(()));
                }
            }
            Command::MaxAltitude { current_m } => {
                set_current(&mut self.max_altitude_m, current_m);
                self.event(Event::MaxAltitudeChanged {
                    range_m: self.max_altitude_m,
                });
            }
            Command::MaxTilt { current_deg } => {
                set_current(&mut self.max_tilt_deg, current_deg);
                self.event(Event::MaxTiltChanged {
                    range_deg: self.max_tilt_deg,
                });
            }
            Command::MaxVerticalSpeed { current_m_s } => {
                set_current(&mut self.max_vertical_speed_m_s, current_m_s);
                self.event(Event::MaxVerticalSpeedChanged {
                    range_m_s: self.max_vertical_speed_m_s,
                });
            }
            Command::MaxRotationSpeed { current_deg_s } => {
                set_current(&mut self.max_rotation_speed_deg_s, current_deg_s);
                self.event(Event::MaxRotationSpeedChanged {
                    range_deg_s: self.max_rotation_speed_deg_s,
                });
            }
            Command::VideoEnable { enable } => {
                self.status.video_enabled = enable;
                if let Some(switch) = self.camera {
                    switch(&mut self.world, enable);
                }
                self.event(Event::VideoEnableChanged {
                    state: self.video_state(),
                });
            }
            Command::VideoStreamMode { mode } => {
                self.stream_mode = mode;
                self.event(Event::VideoStreamModeChanged { mode });
            }
            Command::AllSettings => {
                for event in [
                    Event::MaxAltitudeChanged {
                        range_m: self.max_altitude_m,
                    },
                    Event::MaxTiltChanged {
                        range_deg: self.max_tilt_deg,
                    },
                    Event::MaxVerticalSpeedChanged {
                        range_m_s: self.max_vertical_speed_m_s,
                    },
                    Event::MaxRotationSpeedChanged {
                        range_deg_s: self.max_rotation_speed_deg_s,
                    },
                    Event::VideoStreamModeChanged {
                        mode: self.stream_mode,
                    },
                    Event::AllSettingsChanged,
                ] {
                    self.event(event);
                }
            }
            Command::AllStates => {
                let state = self.flying_state.unwrap_or_default();
                self.event(Event::BatteryStateChanged {
                    percent: self.battery_pct.unwrap_or(100),
                });
                for event in [
                    Event::FlyingStateChanged { state },
                    Event::AlertStateChanged { state: self.alert },
                    Event::VideoEnableChanged {
                        state: self.video_state(),
                    },
                    Event::CameraOrientationV2 {
                        tilt_deg: self.camera_tilt_deg,
                        pan_deg: 0.0,
                    },
                    Event::AllStatesChanged,
                ] {
                    self.event(event);
                }
            }
            Command::CurrentDate { date } => self.event(Event::CurrentDateChanged { date }),
            Command::CurrentTime { time } => self.event(Event::CurrentTimeChanged { time }),
        }
        Ok(())
    }

    fn video_state(&self) -> VideoEnableState {
        if self.status.video_enabled {
            VideoEnableState::Enabled
        } else {
            VideoEnableState::Disabled
        }
    }

    /// Advance the world to `now`, apply the drone's own rules, and return
    /// the datagrams due for the controller.
    pub fn step(&mut self, now: Duration) -> Result<Vec<Vec<u8>>, DroneError> {
        let present = self
            .last_rx
            .is_some_and(|t| now.saturating_sub(t) < ms(self.config.controller_gone_ms));
        self.status.controller_present = present;
        let pcmd_stale = self
            .last_pcmd
            .is_some_and(|t| now.saturating_sub(t) >= ms(self.config.pcmd_hold_ms));
        if pcmd_stale && !self.status.holding_hover {
            // The drone keeps the last PCMD only briefly (doc §6.2).
            self.status.holding_hover = true;
            if airborne(self.flying_state) {
                self.status.airborne_hover_holds += 1;
            }
            self.world_send(now, DroneCommand::Pilot(PilotCommand::HOVER))?;
        }
        if let Some(switch) = self.camera
            && self.status.video_enabled
        {
            // Camera frames come every 33.3 ms: switch the camera on within
            // half a frame of the next one due, off otherwise (a frame that
            // passes while it is off is never rendered).
            let due = self.last_frame_at.is_none_or(|at| {
                now + Duration::from_micros(16_667) >= at + ms(self.config.video_frame_interval_ms)
            });
            switch(&mut self.world, due);
        }
        let inputs = self
            .world
            .poll(tick(now))
            .map_err(|error| DroneError::World(Box::new(error)))?;
        if let Some(telemetry) = inputs.telemetry {
            self.on_telemetry(now, telemetry)?;
        }
        let frame = match (inputs.frame, self.world.take_deferred_frame()) {
            (Some(frame), _) => Some(StreamFrame::Rendered(Box::new(frame))),
            (None, deferred) => deferred.map(StreamFrame::Deferred),
        };
        if self.status.video_enabled && frame.is_some() {
            self.frame = frame;
            self.last_frame_at = Some(now);
        }
        self.status.t = now;
        let mut out = std::mem::take(&mut self.outbox);
        if present {
            let mut outcomes = Vec::new();
            self.events.poll(now, &mut self.seqs, &mut outcomes);
            for outcome in outcomes {
                if let AckOutcome::Send(frame) | AckOutcome::Resend(frame) = outcome {
                    out.push(frame);
                }
            }
            if now >= self.next_ping {
                let secs = u32::try_from(now.as_secs()).unwrap_or(u32::MAX);
                let mut payload = secs.to_le_bytes().to_vec();
                payload.extend_from_slice(&now.subsec_nanos().to_le_bytes());
                out.push(Frame {
                    frame_type: FrameType::Data,
                    buffer_id: buffer::PING,
                    seq: self.seqs.next(buffer::PING),
                    payload,
                });
                self.next_ping = now + ms(self.config.ping_period_ms);
            }
        } else {
            // Nobody listens: queued events wait for the next controller.
            out.clear();
        }
        Ok(out.iter().filter_map(|frame| frame.encode().ok()).collect())
    }

    fn on_telemetry(&mut self, now: Duration, t: Telemetry) -> Result<(), DroneError> {
        self.status.telemetry = Some(t);
        if self.flying_state != Some(t.flying_state) {
            self.flying_state = Some(t.flying_state);
            self.event(Event::FlyingStateChanged {
                state: t.flying_state,
            });
        }
        if self.battery_pct != Some(t.battery_pct) {
            self.battery_pct = Some(t.battery_pct);
            self.event(Event::BatteryStateChanged {
                percent: t.battery_pct,
            });
        }
        let alert = if t.battery_pct <= self.config.critical_battery_pct {
            AlertState::CriticalBattery
        } else if t.battery_pct <= self.config.low_battery_pct {
            AlertState::LowBattery
        } else {
            AlertState::None
        };
        if alert != self.alert {
            self.alert = alert;
            self.event(Event::AlertStateChanged { state: alert });
        }
        if t.battery_pct <= self.config.auto_land_battery_pct && airborne(self.flying_state) {
            self.status.auto_landings += 1;
            self.world_send(now, DroneCommand::Land)?;
        }
        let finite = |v: f32| if v.is_finite() { v } else { 0.0 };
        self.event(Event::AttitudeChanged {
            roll_rad: finite(t.roll_rad),
            pitch_rad: finite(t.pitch_rad),
            yaw_rad: finite(-t.yaw_rad),
        });
        let [vx, vy, vz] = t.velocity_world_m_s.map(finite);
        self.event(Event::SpeedChanged {
            speed_north_m_s: vx,
            speed_east_m_s: -vy,
            speed_down_m_s: -vz,
        });
        self.event(Event::AltitudeChanged {
            altitude_m: f64::from(finite(t.altitude_m)),
        });
        self.event(Event::PositionChanged {
            latitude_deg: 500.0,
            longitude_deg: 500.0,
            altitude_m: 500.0,
        });
        Ok(())
    }

    /// The newest camera frame since the last call, while video is enabled.
    pub fn take_frame(&mut self) -> Option<StreamFrame> {
        self.frame.take()
    }

    /// When [`DroneCore::step`] next has protocol work to do (`MAX`: none
    /// while no controller listens).
    pub fn next_deadline(&self) -> Duration {
        if !self.status.controller_present {
            return Duration::MAX;
        }
        let mut deadline = self.next_ping;
        if !self.outbox.is_empty() {
            deadline = Duration::ZERO;
        }
        if let Some(t) = self.events.deadline() {
            deadline = deadline.min(t);
        }
        deadline
    }
}

fn set_current(range: &mut SettingRange, value: f32) {
    range.current = value.clamp(range.min, range.max);
}

#[cfg(test)]
#[path = "emulator_tests.rs"]
mod tests;
