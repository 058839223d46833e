//! The controller side of a Bebop 2 session as a pure state machine.
//!
//! Contract: time is injected (`now`, a `Duration` since an epoch the caller
//! owns and never moves backwards); the machine reads no clock, opens no
//! socket and never sleeps. The caller feeds every received datagram to
//! [`Session::on_datagram`], calls [`Session::poll`] at or after
//! [`Session::next_deadline`] and puts the returned datagrams on the wire.
//!
//! What it does (docs/bebop-wire.md §1.4, §2.5–2.9, §6):
//! - start-up: CurrentDate, CurrentTime, AllSettings, AllStates, in that order
//!   on the stop-and-wait buffer 11;
//! - acknowledged commands on 11 (150 ms × 5, then given up, except the
//!   `timeout="RETRY"` ones) and Emergency on 12 (resent until acked);
//! - every DATA_WITH_ACK frame from the drone is acked, duplicates included;
//!   the duplicate window drops repeats before they are decoded;
//! - pings every `ping_period_ms` (their pongs give the round trip) and a
//!   pong for each ping of the drone;
//! - a PCMD every `pcmd_period_ms` (40 Hz) carrying the newest pilot
//!   command, or hover when that command is older than `pilot_timeout_ms`;
//! - the link watchdog: `Connected`, `Degraded` after `link_degraded_ms`
//!   without a well-formed frame, `Lost` after `link_lost_ms`.
//!
//! Failsafe contract (docs/bebop.md): while the link is not `Connected`, and
//! for `resume_after_ms` after it is again, the PCMD is hover (and after a
//! `Lost` spell AllStates is asked again, as events may have been lost, and
//! so it is when a take-off's or landing's end state has not come 3 s after
//! the command, every 3 s, at most 5 times: the drone gives a state event up
//! after five resends); when the
//! battery turns critical (≤ `battery_critical_pct`, or the drone's
//! critical-battery alert) in the air, the session lands once by itself and
//! refuses take-off from then on; Emergency is sent only when the caller
//! asks for it. Untrusted bytes never panic: malformed frames and payloads
//! are counted in [`SessionStats`] and skipped.

use std::time::Duration;

use skyframe_msgs::link::{FlyingState, PilotCommand};

use crate::command::{Command, Pcmd};
use crate::event::{AlertState, Event};
use crate::frame::{Frame, FrameType, MAX_PAYLOAD_LEN, ack_for, buffer, frames};
use crate::transport::{AckChannel, AckOutcome, DuplicateFilter, SeqCounters};
use crate::wire::EncodeError;
use crate::wire::Message;

/// How often one session asks AllStates again for a missing state.
const MAX_ALL_STATES_REASKS: u32 = 5;
/// A take-off or landing whose end state has not come this long after
/// it was asked for (or after the last ask) asks AllStates again ...
const STATE_CHECK_AFTER: Duration = Duration::from_secs(3);
/// ... at most this many times per command.
const MAX_STATE_CHECKS: u32 = 5;

/// The flying state a take-off or a landing ends in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EndState {
    /// Hovering or Flying.
    Airborne,
    Landed,
}

/// A take-off or landing sent whose end state the drone has not reported
/// (a Bebop gives a state event up after five resends, so at 20 % loss
/// about one in 15 000 is lost for good): when to ask AllStates, and how
/// many asks are left.
#[derive(Debug, Clone, Copy)]
struct AwaitedState {
    end: EndState,
    next_ask: Duration,
    asks_left: u32,
}

/// The session's timing and failsafe thresholds (`[backend.bebop]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionConfig {
    /// PCMD period (the SDK's 25 ms = 40 Hz).
    pub pcmd_period_ms: u64,
    /// A pilot command older than this is replaced by hover.
    pub pilot_timeout_ms: u64,
    /// Resend an unacknowledged frame after this long.
    pub ack_timeout_ms: u64,
    /// Resends before an ordinary command is given up.
    pub ack_retries: u32,
    /// Ping period; pongs keep the watchdog fed when nothing else arrives.
    pub ping_period_ms: u64,
    /// No well-formed frame for this long: `Degraded`.
    pub link_degraded_ms: u64,
    /// No well-formed frame for this long: `Lost`.
    pub link_lost_ms: u64,
    /// After the link is `Connected` again, hover this long before the
    /// loop's pilot commands pass again.
    pub resume_after_ms: u64,
    /// Battery at or below this is critical: land, refuse take-off.
    pub battery_critical_pct: u8,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            pcmd_period_ms: 25,
            pilot_timeout_ms: 200,
            ack_timeout_ms: 150,
            ack_retries: 5,
            ping_period_ms: 100,
            link_degraded_ms: 250,
            link_lost_ms: 500,
            resume_after_ms: 1000,
            battery_critical_pct: 10,
        }
    }
}

/// A [`SessionConfig`] value that cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SessionConfigError {
    #[error("`{field}` must be positive")]
    Zero { field: &'static str },
    #[error("`link_degraded_ms` ({degraded_ms}) must be below `link_lost_ms` ({lost_ms})")]
    DegradedNotBeforeLost { degraded_ms: u64, lost_ms: u64 },
    #[error("`battery_critical_pct` = {value} must be at most 100")]
    BatteryPct { value: u8 },
}

impl SessionConfig {
    pub fn validate(&self) -> Result<(), SessionConfigError> {
        for (field, value) in [
            ("pcmd_period_ms", self.pcmd_period_ms),
            ("pilot_timeout_ms", self.pilot_timeout_ms),
            ("ack_timeout_ms", self.ack_timeout_ms),
            ("ping_period_ms", self.ping_period_ms),
            ("link_degraded_ms", self.link_degraded_ms),
            ("link_lost_ms", self.link_lost_ms),
        ] {
            if value == 0 {
                return Err(SessionConfigError::Zero { field });
            }
        }
        if self.link_degraded_ms >= self.link_lost_ms {
            return Err(SessionConfigError::DegradedNotBeforeLost {
                degraded_ms: self.link_degraded_ms,
                lost_ms: self.link_lost_ms,
            });
        }
        if self.battery_critical_pct > 100 {
            return Err(SessionConfigError::BatteryPct {
                value: self.battery_critical_pct,
            });
        }
        Ok(())
    }
}

/// The link watchdog's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum LinkState {
    Connected,
    Degraded,
    Lost,
}

/// The start-up sequence's local date (`%Y-%m-%d`) and time (`T%H%M%S%z`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Startup {
    pub date: String,
    pub time: String,
}

/// Why [`Session::send`] did not queue a command.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error("command payload of {len} bytes exceeds the frame limit")]
    TooLarge { len: usize },
    #[error("take-off refused: the battery is critical")]
    TakeOffRefused,
}

/// Counters for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SessionStats {
    pub datagrams_in: u64,
    pub frames_in: u64,
    pub bad_frames: u64,
    pub bad_payloads: u64,
    pub unknown_events: u64,
    pub duplicates: u64,
    pub acks_matched: u64,
    pub frames_out: u64,
    pub resends: u64,
    pub commands_given_up: u64,
    pub pcmds_sent: u64,
    pub hover_pcmds_sent: u64,
    pub failsafe_landings: u64,
    /// AllStates asked because a take-off's or landing's end state did not
    /// come ([`STATE_CHECK_AFTER`]).
    pub state_checks: u64,
}

/// The controller side of one connection.
#[derive(Debug, Clone)]
pub struct Session {
    pcmd_period: Duration,
    pilot_timeout: Duration,
    ping_period: Duration,
    link_degraded: Duration,
    link_lost: Duration,
    resume_after: Duration,
    battery_critical_pct: u8,
    seqs: SeqCounters,
    dups: DuplicateFilter,
    ack_channel: AckChannel,
    emergency_channel: AckChannel,
    outbox: Vec<Frame>,
    last_rx: Duration,
    link: LinkState,
    link_changes: Vec<(Duration, LinkState)>,
    pilot: Option<(PilotCommand, Duration)>,
    pilot_hold_until: Duration,
    next_pcmd: Duration,
    pcmd_counter: u8,
    camera: Option<(Command, u8)>,
    next_ping: Duration,
    ping_out: Option<(Vec<u8>, Duration)>,
    rtt: Option<Duration>,
    flying_state: Option<FlyingState>,
    battery_pct: Option<u8>,
    battery_critical: bool,
    settings_done: bool,
    states_done: bool,
    /// AllStates asked again because its answer lacked a state.
    all_states_reasked: u32,
    awaited_state: Option<AwaitedState>,
    events: Vec<(Duration, Event)>,
    stats: SessionStats,
}

/// Times the SDK re-sends a camera orientation on consecutive PCMD ticks.
const CAMERA_REPEATS: u8 = 10;

fn ms(value: u64) -> Duration {
    Duration::from_millis(value)
}

fn airborne(state: Option<FlyingState>) -> bool {
    matches!(
        state,
        Some(
            FlyingState::TakingOff
                | FlyingState::Hovering
                | FlyingState::Flying
                | FlyingState::UserTakeOff
                | FlyingState::MotorRamping
        )
    )
}

impl Session {
    /// A session that starts at `now`, right after the handshake (which
    /// counts as hearing from the drone). `config` must be valid.
    pub fn new(
        config: &SessionConfig,
        startup: &Startup,
        now: Duration,
    ) -> Result<Self, SessionError> {
        let mut session = Self {
            pcmd_period: ms(config.pcmd_period_ms),
            pilot_timeout: ms(config.pilot_timeout_ms),
            ping_period: ms(config.ping_period_ms),
            link_degraded: ms(config.link_degraded_ms),
            link_lost: ms(config.link_lost_ms),
            resume_after: ms(config.resume_after_ms),
            battery_critical_pct: config.battery_critical_pct,
            seqs: SeqCounters::default(),
            dups: DuplicateFilter::default(),
            ack_channel: AckChannel::new(
                buffer::C2D_ACK,
                ms(config.ack_timeout_ms),
                config.ack_retries,
            ),
            emergency_channel: AckChannel::new(
                buffer::C2D_EMERGENCY,
                ms(config.ack_timeout_ms),
                config.ack_retries,
            ),
            outbox: Vec::new(),
            last_rx: now,
            link: LinkState::Connected,
            link_changes: Vec::new(),
            pilot: None,
            pilot_hold_until: now,
            next_pcmd: now,
            pcmd_counter: 0,
            camera: None,
            next_ping: now,
            ping_out: None,
            rtt: None,
            flying_state: None,
            battery_pct: None,
            battery_critical: false,
            settings_done: false,
            states_done: false,
            all_states_reasked: 0,
            awaited_state: None,
            events: Vec::new(),
            stats: SessionStats::default(),
        };
        for command in [
            Command::CurrentDate {
                date: startup.date.clone(),
            },
            Command::CurrentTime {
                time: startup.time.clone(),
            },
            Command::AllSettings,
            Command::AllStates,
        ] {
            session.queue(command)?;
        }
        Ok(session)
    }

    /// Pilot commands pass only from `t` on (hover before): used after a
    /// reconnection, so a new session also waits until the link is proven.
    pub fn hold_pilot_until(&mut self, t: Duration) {
        self.pilot_hold_until = self.pilot_hold_until.max(t);
    }

    /// Queue a command: PCMD replaces the pilot command, camera orientation
    /// goes out on the next PCMD ticks, everything else on its ack buffer.
    pub fn send(&mut self, now: Duration, command: Command) -> Result<(), SessionError> {
        match command {
            Command::Pcmd(pcmd) => {
                self.set_pilot(
                    now,
                    PilotCommand {
                        roll_pct: pcmd.roll_pct,
                        pitch_pct: pcmd.pitch_pct,
                        yaw_pct: pcmd.yaw_pct,
                        gaz_pct: pcmd.gaz_pct,
                        flag: u8::from(pcmd.use_roll_pitch),
                    },
                );
                Ok(())
            }
            Command::CameraOrientationV2 { .. } => {
                command.encode()?;
                self.camera = Some((command, CAMERA_REPEATS));
                Ok(())
            }
            Command::TakeOff if self.battery_critical => Err(SessionError::TakeOffRefused),
            Command::TakeOff => {
                self.await_state(now, EndState::Airborne);
                self.queue(Command::TakeOff)
            }
            Command::Landing => {
                // Positive gaz cancels a landing (doc §6.2): centre the sticks.
                self.set_pilot(now, PilotCommand::HOVER);
                self.await_state(now, EndState::Landed);
                self.queue(Command::Landing)
            }
            other => self.queue(other),
        }
    }

    /// Watches for `end` after a take-off or landing sent at `now`.
    fn await_state(&mut self, now: Duration, end: EndState) {
        self.awaited_state = Some(AwaitedState {
            end,
            next_ask: now + STATE_CHECK_AFTER,
            asks_left: MAX_STATE_CHECKS,
        });
    }

    /// The newest pilot command, stamped `now`.
    pub fn set_pilot(&mut self, now: Duration, pilot: PilotCommand) {
        self.pilot = Some((pilot, now));
    }

    fn queue(&mut self, command: Command) -> Result<(), SessionError> {
        let payload = command.encode()?;
        if payload.len() > MAX_PAYLOAD_LEN {
            return Err(SessionError::TooLarge { len: payload.len() });
        }
        let forever = command.retries_forever();
        if command.buffer_id() == buffer::C2D_EMERGENCY {
            self.emergency_channel.push(payload, forever);
        } else {
            self.ack_channel.push(payload, forever);
        }
        Ok(())
    }

    /// Take in one datagram from the drone.
    pub fn on_datagram(&mut self, now: Duration, datagram: &[u8]) {
        self.stats.datagrams_in += 1;
        let mut any_good = false;
        for frame in frames(datagram) {
            match frame {
                Ok(frame) => {
                    any_good = true;
                    self.stats.frames_in += 1;
                    self.on_frame(now, frame);
                }
                Err(_) => self.stats.bad_frames += 1,
            }
        }
        if any_good {
            self.last_rx = self.last_rx.max(now);
        }
        self.update_link(now);
    }

    fn on_frame(&mut self, now: Duration, frame: Frame) {
        if frame.frame_type == FrameType::Ack {
            if let Some((data_buffer, seq)) = frame.acknowledged() {
                let matched = match data_buffer {
                    buffer::C2D_ACK => self.ack_channel.acked(seq),
                    buffer::C2D_EMERGENCY => self.emergency_channel.acked(seq),
                    _ => false,
                };
                self.stats.acks_matched += u64::from(matched);
            }
            return;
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
            }
            buffer::PONG => {
                if let Some((payload, sent_at)) = &self.ping_out
                    && *payload == frame.payload
                {
                    self.rtt = Some(now.saturating_sub(*sent_at));
                    self.ping_out = None;
                }
            }
            buffer_id => {
                if let Some(ack) = ack_for(&frame, 0) {
                    // The ack buffer's own counter, then the ACK even for a
                    // duplicate so the drone stops resending (doc §2.6).
                    let seq = self.seqs.next(ack.buffer_id);
                    self.outbox.push(Frame { seq, ..ack });
                }
                if !self.dups.accept(buffer_id, frame.seq) {
                    self.stats.duplicates += 1;
                    return;
                }
                match Event::decode(&frame.payload) {
                    Ok(Event::Unknown { .. }) => self.stats.unknown_events += 1,
                    Ok(event) => self.on_event(now, event),
                    Err(_) => self.stats.bad_payloads += 1,
                }
            }
        }
    }

    fn on_event(&mut self, now: Duration, event: Event) {
        match &event {
            Event::FlyingStateChanged { state } => {
                self.flying_state = Some(*state);
                let end = match state {
                    FlyingState::Hovering | FlyingState::Flying => Some(EndState::Airborne),
                    FlyingState::Landed => Some(EndState::Landed),
                    _ => None,
                };
                if self.awaited_state.is_some_and(|a| Some(a.end) == end) {
                    self.awaited_state = None;
                }
            }
            Event::BatteryStateChanged { percent } => {
                self.battery_pct = Some(*percent);
                if *percent <= self.battery_critical_pct {
                    self.battery_critical = true;
                }
            }
            Event::AlertStateChanged {
                state: AlertState::CriticalBattery,
            } => self.battery_critical = true,
            Event::AllSettingsChanged => self.settings_done = true,
            Event::AllStatesChanged => {
                self.states_done = true;
                // The drone gives a state event up after its retries, while
                // AllStatesChanged is resent until acked: under loss it can
                // arrive without the battery before it (measured: 1 of 3
                // sessions at 20 % loss), and an unknown battery keeps the
                // loop on the ground. Ask again, a bounded number of times.
                if (self.battery_pct.is_none() || self.flying_state.is_none())
                    && self.all_states_reasked < MAX_ALL_STATES_REASKS
                {
                    self.all_states_reasked += 1;
                    // AllStates has a fixed 4-byte payload: queueing cannot fail.
                    let _ = self.queue(Command::AllStates);
                }
            }
            _ => {}
        }
        self.events.push((now, event));
        self.battery_failsafe(now);
    }

    fn battery_failsafe(&mut self, now: Duration) {
        if self.battery_critical && airborne(self.flying_state) && !self.landing_queued() {
            self.stats.failsafe_landings += 1;
            self.set_pilot(now, PilotCommand::HOVER);
            self.await_state(now, EndState::Landed);
            // Landing encodes to a fixed 4-byte payload, so it cannot fail.
            let _ = self.queue(Command::Landing);
        }
    }

    /// Whether the failsafe landing was already issued: once per session
    /// (take-off is refused afterwards, and the loop's own Land commands
    /// still pass).
    fn landing_queued(&self) -> bool {
        self.stats.failsafe_landings > 0
    }

    fn update_link(&mut self, now: Duration) {
        let silent = now.saturating_sub(self.last_rx);
        let state = if silent >= self.link_lost {
            LinkState::Lost
        } else if silent >= self.link_degraded {
            LinkState::Degraded
        } else {
            LinkState::Connected
        };
        if state != self.link {
            if state == LinkState::Connected {
                self.hold_pilot_until(now + self.resume_after);
                if self.link == LinkState::Lost {
                    // State events sent during the outage were given up by
                    // the drone: ask for all of them again. AllStates has a
                    // fixed 4-byte payload, so queueing cannot fail.
                    let _ = self.queue(Command::AllStates);
                }
            }
            self.link = state;
            self.link_changes.push((now, state));
        }
    }

    /// The PCMD to send at `now`: the pilot command if it is fresh, the link
    /// has been healthy long enough and the battery is not critical; hover
    /// otherwise.
    pub fn effective_pilot(&self, now: Duration) -> PilotCommand {
        if self.link != LinkState::Connected || now < self.pilot_hold_until || self.battery_critical
        {
            return PilotCommand::HOVER;
        }
        match self.pilot {
            Some((pilot, at)) if now.saturating_sub(at) <= self.pilot_timeout => pilot,
            _ => PilotCommand::HOVER,
        }
    }

    /// Everything due at `now`, one frame per datagram.
    pub fn poll(&mut self, now: Duration) -> Vec<Vec<u8>> {
        self.update_link(now);
        if let Some(awaited) = self.awaited_state.as_mut()
            && now >= awaited.next_ask
        {
            // The end state's event may have been given up by the drone:
            // ask for every state again. AllStates has a fixed 4-byte
            // payload, so queueing cannot fail.
            awaited.asks_left = awaited.asks_left.saturating_sub(1);
            awaited.next_ask = now + STATE_CHECK_AFTER;
            if awaited.asks_left == 0 {
                self.awaited_state = None;
            }
            self.stats.state_checks += 1;
            let _ = self.queue(Command::AllStates);
        }
        let mut out: Vec<Frame> = std::mem::take(&mut self.outbox);
        let mut outcomes = Vec::new();
        self.emergency_channel
            .poll(now, &mut self.seqs, &mut outcomes);
        self.ack_channel.poll(now, &mut self.seqs, &mut outcomes);
        for outcome in outcomes {
            match outcome {
                AckOutcome::Send(frame) => out.push(frame),
                AckOutcome::Resend(frame) => {
                    self.stats.resends += 1;
                    out.push(frame);
                }
                AckOutcome::GaveUp { .. } => self.stats.commands_given_up += 1,
            }
        }
        if now >= self.next_pcmd {
            let pilot = self.effective_pilot(now);
            self.pcmd_counter = self.pcmd_counter.wrapping_add(1);
            // The 24-bit ms timestamp wraps, as the XML defines it.
            let timestamp_ms = (now.as_millis() & 0x00ff_ffff) as u32;
            let pcmd =
                Pcmd::from_pilot(pilot, Pcmd::pack_timestamp(timestamp_ms, self.pcmd_counter));
            self.push_non_ack(&Command::Pcmd(pcmd), &mut out);
            self.stats.pcmds_sent += 1;
            self.stats.hover_pcmds_sent += u64::from(pilot == PilotCommand::HOVER);
            if let Some((command, left)) = self.camera.take() {
                self.push_non_ack(&command, &mut out);
                if left > 1 {
                    self.camera = Some((command, left - 1));
                }
            }
            self.next_pcmd += self.pcmd_period;
            if self.next_pcmd <= now {
                self.next_pcmd = now + self.pcmd_period;
            }
        }
        if now >= self.next_ping {
            let mut payload = Vec::with_capacity(16);
            payload.extend_from_slice(&now.as_secs().to_le_bytes());
            payload.extend_from_slice(&u64::from(now.subsec_nanos()).to_le_bytes());
            out.push(Frame {
                frame_type: FrameType::Data,
                buffer_id: buffer::PING,
                seq: self.seqs.next(buffer::PING),
                payload: payload.clone(),
            });
            self.ping_out = Some((payload, now));
            self.next_ping = now + self.ping_period;
        }
        self.stats.frames_out += out.len() as u64;
        out.iter().filter_map(|frame| frame.encode().ok()).collect()
    }

    fn push_non_ack(&mut self, command: &Command, out: &mut Vec<Frame>) {
        // PCMD and camera orientation are fixed-size and checked finite when
        // queued, so encoding cannot fail here.
        if let Ok(payload) = command.encode() {
            out.push(Frame {
                frame_type: FrameType::Data,
                buffer_id: buffer::C2D_NON_ACK,
                seq: self.seqs.next(buffer::C2D_NON_ACK),
                payload,
            });
        }
    }

    /// When [`Session::poll`] next has something to do.
    pub fn next_deadline(&self) -> Duration {
        let mut deadline = self.next_pcmd.min(self.next_ping);
        if !self.outbox.is_empty() {
            deadline = Duration::ZERO;
        }
        for channel in [&self.ack_channel, &self.emergency_channel] {
            if let Some(t) = channel.deadline() {
                deadline = deadline.min(t);
            }
        }
        let watchdog = match self.link {
            LinkState::Connected => Some(self.last_rx + self.link_degraded),
            LinkState::Degraded => Some(self.last_rx + self.link_lost),
            LinkState::Lost => None,
        };
        if let Some(t) = watchdog {
            deadline = deadline.min(t);
        }
        if let Some(awaited) = self.awaited_state {
            deadline = deadline.min(awaited.next_ask);
        }
        deadline
    }

    pub fn link_state(&self) -> LinkState {
        self.link
    }

    /// Link state changes since the last call, with the `now` that saw them.
    pub fn take_link_changes(&mut self) -> Vec<(Duration, LinkState)> {
        std::mem::take(&mut self.link_changes)
    }

    /// Decoded events since the last call, with their arrival time.
    pub fn take_events(&mut self) -> Vec<(Duration, Event)> {
        std::mem::take(&mut self.events)
    }

    /// When the last well-formed frame arrived.
    pub fn last_rx(&self) -> Duration {
        self.last_rx
    }

    /// The newest ping round trip.
    pub fn rtt(&self) -> Option<Duration> {
        self.rtt
    }

    pub fn flying_state(&self) -> Option<FlyingState> {
        self.flying_state
    }

    pub fn battery_critical(&self) -> bool {
        self.battery_critical
    }

    /// AllSettingsChanged and AllStatesChanged have both arrived.
    pub fn startup_complete(&self) -> bool {
        self.settings_done && self.states_done
    }

    /// Acknowledged commands not yet acked or given up.
    pub fn pending_commands(&self) -> usize {
        self.ack_channel.pending() + self.emergency_channel.pending()
    }

    pub fn stats(&self) -> SessionStats {
        self.stats
    }
}

#[cfg(test)]
#[path = "session_tests.rs"]
mod tests;
