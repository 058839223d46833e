//! The mission and failsafe state machine.
//!
//! Contract: `docs/failsafe.md` is the written timing contract; every rule
//! there is a branch here and a test below. The machine is driven by the
//! tick's injected time only (no clock): a condition is evaluated on every
//! tick, so a rule acts on the first tick at or after its threshold, i.e. at
//! most one tick period (33.3 ms at 30 Hz) after the threshold's deadline.
//! Rules are checked in a fixed priority order (the table's order); the first
//! that applies decides the tick. Land and Emergency are absorbing until the
//! drone reports it has landed.

use skyframe_msgs::link::{DroneCommand, FlyingState};

use crate::config::FailsafeConfig;

/// The controller's flight state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FlightState {
    /// On the ground, motors off, waiting for a mission.
    #[default]
    Idle,
    TakeOff,
    /// Flying to the viewpoint search's targets.
    Search,
    /// At the chosen viewpoint, centring the subjects.
    Frame,
    /// Taking the photo.
    Shoot,
    /// Flying home (clamped into the search box) to land there.
    Return,
    Land,
    /// Holding position (or attitude, without a pose) until the cause clears.
    Hold,
    /// The drone cut its motors; nothing to command until it reports landed.
    Emergency,
}

/// The failsafe triggers of the contract (displayed as a person reads them).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Trigger {
    #[error("link degraded")]
    LinkDegraded,
    #[error("link lost")]
    LinkLost,
    #[error("pose lost")]
    PoseLost,
    #[error("perception stalled")]
    PerceptionStalled,
    #[error("battery low")]
    BatteryLow,
    #[error("battery critical")]
    BatteryCritical,
    #[error("geofence breached")]
    GeofenceBreach,
    /// The mission gave up without its photo (no people seen, nothing left to
    /// try, its time cap): it lands where it is. Not an operator's command.
    #[error("the mission gave up")]
    MissionAbort,
    #[error("asked to stop (SIGTERM)")]
    Sigterm,
    /// The drone reported its emergency state (motors cut).
    #[error("the drone reported an emergency")]
    DroneEmergency,
}

/// A pre-flight check that kept the drone on the ground (M0), in the
/// order they are checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Preflight {
    #[error("no telemetry from the drone (is the link up?)")]
    NoLink,
    #[error("the drone does not report that it is landed")]
    NotLanded,
    #[error("no battery level from the drone, or it is at or below the low threshold")]
    Battery,
    #[error(
        "no pose from the camera (is the video streaming, and the [slam] node enabled?): \
         the drone does not take off blind"
    )]
    NoCameraPose,
    #[error(
        "the pose from the camera is not tracking (is the take-off marker in view, upright and \
         lit?): the drone takes off only where it knows where it is"
    )]
    PoseNotTracking,
    #[error(
        "the drone stands outside the geofence's footprint: it takes off only from under the \
         fence (search box + geofence_margin_m); move it, or the mission's take-off spot and box"
    )]
    OutsideFence,
    #[error("the mission gave up or a stop was asked for")]
    Aborted,
}

/// Every pre-flight check's result, as evaluated on the tick the mission
/// took off or gave up on the ground (`true`: passed). The checks run in
/// this order; the first failure names [`Preflight`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PreflightChecks {
    /// Telemetry arrives (the link is up).
    pub link: bool,
    /// The drone reports that it is landed.
    pub landed: bool,
    /// A battery level above the low threshold.
    pub battery: bool,
    /// A fresh camera pose of any tracking state (the camera and the pose
    /// source run).
    pub camera_pose: bool,
    /// That pose is `Tracking` (a marker in view localises the take-off spot).
    pub pose_tracking: bool,
    /// The pose stands under the fence (inside its footprint).
    pub in_fence: bool,
    /// No abort or stop asked for.
    pub no_abort: bool,
}

impl PreflightChecks {
    /// (name, passed) in the order the checks run.
    pub fn named(&self) -> [(&'static str, bool); 7] {
        [
            ("link", self.link),
            ("landed", self.landed),
            ("battery", self.battery),
            ("camera pose", self.camera_pose),
            ("pose tracking", self.pose_tracking),
            ("in fence", self.in_fence),
            ("no abort", self.no_abort),
        ]
    }

    /// The names of the checks that failed, in the order they run.
    pub fn failed(&self) -> Vec<&'static str> {
        self.named()
            .into_iter()
            .filter(|(_, passed)| !passed)
            .map(|(name, _)| name)
            .collect()
    }
}

/// Why the state changed on this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    Trigger(Trigger),
    MissionStart,
    /// The pre-flight checks did not pass within `preflight_timeout_ms`:
    /// the mission ends on the ground.
    PreflightFailed(Preflight),
    Airborne,
    TakeOffTimeout,
    SearchConverged,
    Framed,
    FrameTimeout,
    PhotoTaken,
    ShootTimeout,
    Home,
    Landed,
    /// A hold's causes stayed clear for `recovery_ms`.
    Recovered,
}

/// A mission event from the loop (the operator or the viewpoint search).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MissionEvent {
    #[default]
    None,
    /// The operator starts a mission.
    Start,
    /// The viewpoint search has converged on its target.
    SearchConverged,
    /// The drone delivered the photo.
    PhotoTaken,
}

/// What the flight code must do this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Motors off (Idle, or Emergency after the drone cut them): hover PCMD.
    Ground,
    /// Automatic take-off in progress: hover PCMD.
    TakeOff,
    /// Fly to the loop's target with the visual servo on.
    FlyToTarget,
    /// Stay at the last target with the visual servo on (Shoot).
    HoldTarget,
    /// Position hold where the hold began.
    HoldPosition,
    /// No usable pose: zero PCMD with flag 0, the drone's own hover.
    HoverAttitude,
    ReturnHome,
    /// Landing: zero PCMD (the Bebop cancels a landing on positive gaz).
    Land,
}

/// Everything the machine looks at on one tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FailsafeInputs {
    /// Newest datagram/telemetry received from the drone.
    pub link_last_rx_t_ns: Option<u64>,
    pub flying_state: FlyingState,
    pub battery_pct: Option<u8>,
    /// Whether this tick's pose is usable (fresh, tracking, finite).
    pub pose_ok: bool,
    /// The newest pose message's time from the pose source, whatever its
    /// tracking state (the pre-flight check: the camera and the pose node
    /// are running).
    pub camera_pose_t_ns: Option<u64>,
    /// The newest pose message's tracking state is `Tracking`.
    pub camera_pose_tracking: bool,
    /// Capture time of the newest detection frame.
    pub detections_t_ns: Option<u64>,
    /// Distance outside the geofence, when the fence is armed and the pose known.
    pub geofence_excursion_m: Option<f64>,
    /// The pose's horizontal position lies outside the geofence's footprint (the
    /// pre-flight check: a drone takes off only from under its fence).
    pub outside_fence_footprint: bool,
    /// The drone is settled at the current target (Frame, Return).
    pub settled: bool,
    /// The subjects are framed within tolerance (Frame).
    pub framed: bool,
    /// The mission gave up without its photo (see [`Trigger::MissionAbort`]).
    pub mission_abort: bool,
    pub sigterm: bool,
    pub mission: MissionEvent,
}

/// The machine's decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FailsafeOutput {
    pub state: FlightState,
    pub action: Action,
    /// A one-shot command to send this tick (TakeOff, Land, TakePhoto).
    pub command: Option<DroneCommand>,
    /// Set on the tick the state changed.
    pub reason: Option<Reason>,
    /// SIGTERM received and the drone is on the ground: the daemon may exit.
    pub ready_to_exit: bool,
    /// The pre-flight check that kept the mission on the ground, once it
    /// has given up (the mission is over).
    pub preflight_failed: Option<Preflight>,
}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Failsafe {
    cfg: FailsafeConfig,
    state: FlightState,
    /// The mission state a Hold returns to.
    resume: FlightState,
    entered_t_ns: u64,
    last_sent_t_ns: Option<u64>,
    pose_bad_since_t_ns: Option<u64>,
    hold_clear_since_t_ns: Option<u64>,
    /// Start of the current perception watch (entry into a mission state).
    perception_watch_t_ns: u64,
    /// When the mission start was first asked for while `Idle`.
    start_asked_t_ns: Option<u64>,
    preflight_failed: Option<Preflight>,
    /// The checks on the tick the mission took off or gave up.
    preflight: Option<PreflightChecks>,
}

fn ms(v: u64) -> u64 {
    v.saturating_mul(1_000_000)
}

impl Failsafe {
    pub fn new(cfg: FailsafeConfig) -> Self {
        Self {
            cfg,
            state: FlightState::Idle,
            resume: FlightState::Search,
            entered_t_ns: 0,
            last_sent_t_ns: None,
            pose_bad_since_t_ns: None,
            hold_clear_since_t_ns: None,
            perception_watch_t_ns: 0,
            start_asked_t_ns: None,
            preflight_failed: None,
            preflight: None,
        }
    }

    /// Every pre-flight check's result on the tick the mission took off or
    /// gave up on the ground; `None` before either.
    pub fn preflight(&self) -> Option<PreflightChecks> {
        self.preflight
    }

    pub fn state(&self) -> FlightState {
        self.state
    }

    fn enter(&mut self, now: u64, state: FlightState) {
        let mission = |s| {
            matches!(
                s,
                FlightState::Search | FlightState::Frame | FlightState::Shoot
            )
        };
        if mission(state) && !(self.state == FlightState::Hold || mission(self.state)) {
            self.perception_watch_t_ns = now;
        }
        if state == FlightState::Hold {
            self.hold_clear_since_t_ns = None;
        }
        self.state = state;
        self.entered_t_ns = now;
        self.last_sent_t_ns = None;
    }

    fn since_entry(&self, now: u64) -> u64 {
        now.saturating_sub(self.entered_t_ns)
    }

    /// Advance one tick at time `now_ns`.
    pub fn step(&mut self, now_ns: u64, inp: &FailsafeInputs) -> FailsafeOutput {
        let now = now_ns;
        let c = self.cfg;
        let mut reason = None;

        // Derived conditions.
        let link_age = inp.link_last_rx_t_ns.map(|t| now.saturating_sub(t));
        let link_lost = link_age.is_none_or(|a| a >= ms(c.link_lost_ms));
        let link_degraded = link_age.is_none_or(|a| a >= ms(c.link_degraded_ms));
        // The loss is counted from the end of the take-off: on the ground a
        // floor marker is seen edge-on (and ignored), and the climb is what
        // brings it into view; counted from the start, a drone that had no
        // fix before reaching the top of its climb was landed at once.
        if inp.pose_ok || matches!(self.state, FlightState::Idle | FlightState::TakeOff) {
            self.pose_bad_since_t_ns = None;
        } else if self.pose_bad_since_t_ns.is_none() {
            self.pose_bad_since_t_ns = Some(now);
        }
        let pose_bad_for = self.pose_bad_since_t_ns.map(|t| now.saturating_sub(t));
        let pose_lost = pose_bad_for.is_some();
        let pose_lost_long = pose_bad_for.is_some_and(|d| d >= ms(c.pose_lost_land_ms));
        let perception_ref = inp.detections_t_ns.map_or(self.perception_watch_t_ns, |t| {
            t.max(self.perception_watch_t_ns)
        });
        let stall_age = now.saturating_sub(perception_ref);
        let battery = inp.battery_pct;
        let battery_critical = battery.is_some_and(|b| b <= c.battery_critical_pct);
        let battery_low = battery.is_some_and(|b| b <= c.battery_low_pct);
        let excursion = inp.geofence_excursion_m.unwrap_or(0.0);
        let airborne_state = !matches!(
            self.state,
            FlightState::Idle | FlightState::Emergency | FlightState::Land
        );
        let mission_like = |s: FlightState| {
            matches!(
                s,
                FlightState::Search | FlightState::Frame | FlightState::Shoot
            )
        };
        let watching_perception = mission_like(self.state)
            || (self.state == FlightState::Hold && mission_like(self.resume));

        // R0: the drone cut its motors.
        if inp.flying_state == FlyingState::Emergency && self.state != FlightState::Emergency {
            self.enter(now, FlightState::Emergency);
            reason = Some(Reason::Trigger(Trigger::DroneEmergency));
        } else if airborne_state {
            // Land rules (R1–R6), highest priority first.
            let land = if battery_critical {
                Some(Trigger::BatteryCritical)
            } else if inp.sigterm {
                Some(Trigger::Sigterm)
            } else if inp.mission_abort {
                Some(Trigger::MissionAbort)
            } else if link_lost {
                Some(Trigger::LinkLost)
            } else if self.state != FlightState::TakeOff && excursion >= c.geofence_land_excursion_m
            {
                Some(Trigger::GeofenceBreach)
            } else if self.state != FlightState::TakeOff && pose_lost_long {
                Some(Trigger::PoseLost)
            } else {
                None
            };
            if let Some(t) = land {
                self.enter(now, FlightState::Land);
                reason = Some(Reason::Trigger(t));
            } else if self.state == FlightState::TakeOff {
                if matches!(
                    inp.flying_state,
                    FlyingState::Hovering | FlyingState::Flying
                ) {
                    self.enter(now, FlightState::Search);
                    reason = Some(Reason::Airborne);
                } else if self.since_entry(now) >= ms(c.takeoff_timeout_ms) {
                    self.enter(now, FlightState::Land);
                    reason = Some(Reason::TakeOffTimeout);
                }
            } else {
                // Return rules (R7–R9); Return itself is not re-entered.
                let returning = self.state == FlightState::Return
                    || (self.state == FlightState::Hold && self.resume == FlightState::Return);
                let go_home = if returning {
                    None
                } else if battery_low {
                    Some(Trigger::BatteryLow)
                } else if excursion > 0.0 {
                    Some(Trigger::GeofenceBreach)
                } else if watching_perception && stall_age >= ms(c.perception_stall_return_ms) {
                    Some(Trigger::PerceptionStalled)
                } else {
                    None
                };
                if let Some(t) = go_home {
                    self.enter(now, FlightState::Return);
                    reason = Some(Reason::Trigger(t));
                } else {
                    // Hold rules (R10–R12).
                    let hold = if pose_lost {
                        Some(Trigger::PoseLost)
                    } else if link_degraded && self.state != FlightState::Return {
                        Some(Trigger::LinkDegraded)
                    } else if watching_perception && stall_age >= ms(c.perception_stall_ms) {
                        Some(Trigger::PerceptionStalled)
                    } else {
                        None
                    };
                    match (self.state, hold) {
                        (FlightState::Hold, Some(_)) => self.hold_clear_since_t_ns = None,
                        (FlightState::Hold, None) => {
                            let since = *self.hold_clear_since_t_ns.get_or_insert(now);
                            if now.saturating_sub(since) >= ms(c.recovery_ms) {
                                let back = self.resume;
                                self.enter(now, back);
                                reason = Some(Reason::Recovered);
                            }
                        }
                        (s, Some(t)) => {
                            self.resume = s;
                            self.enter(now, FlightState::Hold);
                            reason = Some(Reason::Trigger(t));
                        }
                        (_, None) => reason = self.mission_step(now, inp),
                    }
                }
            }
        } else if self.state == FlightState::Idle {
            reason =
                self.preflight_step(now, inp, link_degraded, battery.is_some() && !battery_low);
        } else if inp.flying_state == FlyingState::Landed {
            // Land or Emergency, and the drone is down.
            self.enter(now, FlightState::Idle);
            reason = Some(Reason::Landed);
        }

        let command = self.one_shot_command(now, inp);

        FailsafeOutput {
            state: self.state,
            action: self.action(pose_lost),
            command,
            reason,
            ready_to_exit: inp.sigterm && self.state == FlightState::Idle,
            preflight_failed: self.preflight_failed,
        }
    }

    /// Mission progress (M1–M6) when no failsafe rule applies.
    /// Pre-flight (M0, M1), while `Idle`: the first check that fails keeps
    /// the drone on the ground; after `preflight_timeout_ms` the mission
    /// gives up there. Records the checks on the tick it decides.
    fn preflight_step(
        &mut self,
        now: u64,
        inp: &FailsafeInputs,
        link_degraded: bool,
        battery_ok: bool,
    ) -> Option<Reason> {
        let c = self.cfg;
        let camera_pose_fresh = inp
            .camera_pose_t_ns
            .is_some_and(|t| now.saturating_sub(t) <= ms(c.preflight_pose_age_ms));
        let checks = PreflightChecks {
            link: !link_degraded,
            landed: inp.flying_state == FlyingState::Landed,
            battery: battery_ok,
            camera_pose: camera_pose_fresh,
            pose_tracking: camera_pose_fresh && inp.camera_pose_tracking,
            in_fence: !inp.outside_fence_footprint,
            no_abort: !(inp.mission_abort || inp.sigterm),
        };
        let failed = if !checks.link {
            Some(Preflight::NoLink)
        } else if !checks.landed {
            Some(Preflight::NotLanded)
        } else if !checks.battery {
            Some(Preflight::Battery)
        } else if !checks.camera_pose {
            Some(Preflight::NoCameraPose)
        } else if !checks.pose_tracking {
            Some(Preflight::PoseNotTracking)
        } else if !checks.in_fence {
            Some(Preflight::OutsideFence)
        } else if !checks.no_abort {
            Some(Preflight::Aborted)
        } else {
            None
        };
        if inp.mission != MissionEvent::Start || self.preflight_failed.is_some() {
            return None;
        }
        let asked = *self.start_asked_t_ns.get_or_insert(now);
        match failed {
            None => {
                self.enter(now, FlightState::TakeOff);
                self.preflight.get_or_insert(checks);
                Some(Reason::MissionStart)
            }
            Some(check) if now.saturating_sub(asked) >= ms(c.preflight_timeout_ms) => {
                self.preflight_failed = Some(check);
                self.preflight.get_or_insert(checks);
                Some(Reason::PreflightFailed(check))
            }
            Some(_) => None,
        }
    }

    /// What the controller does in the current state.
    fn action(&self, pose_lost: bool) -> Action {
        match self.state {
            FlightState::Idle | FlightState::Emergency => Action::Ground,
            FlightState::TakeOff => Action::TakeOff,
            FlightState::Search | FlightState::Frame => Action::FlyToTarget,
            FlightState::Shoot => Action::HoldTarget,
            FlightState::Return => Action::ReturnHome,
            FlightState::Land => Action::Land,
            FlightState::Hold if pose_lost => Action::HoverAttitude,
            FlightState::Hold => Action::HoldPosition,
        }
    }

    /// The one-shot command of this tick (TakeOff, Land, TakePhoto), re-sent
    /// every `resend_ms` until the drone's state confirms it.
    fn one_shot_command(&mut self, now: u64, inp: &FailsafeInputs) -> Option<DroneCommand> {
        let resend_due = self
            .last_sent_t_ns
            .is_none_or(|t| now.saturating_sub(t) >= ms(self.cfg.resend_ms));
        let command = match self.state {
            FlightState::TakeOff if inp.flying_state == FlyingState::Landed && resend_due => {
                Some(DroneCommand::TakeOff)
            }
            FlightState::Land
                if !matches!(inp.flying_state, FlyingState::Landing | FlyingState::Landed)
                    && resend_due =>
            {
                Some(DroneCommand::Land)
            }
            FlightState::Shoot if self.last_sent_t_ns.is_none() => Some(DroneCommand::TakePhoto),
            _ => None,
        };
        if command.is_some() {
            self.last_sent_t_ns = Some(now);
        }
        command
    }

    fn mission_step(&mut self, now: u64, inp: &FailsafeInputs) -> Option<Reason> {
        let c = self.cfg;
        let (next, reason) = match self.state {
            FlightState::Search if inp.mission == MissionEvent::SearchConverged => {
                (FlightState::Frame, Reason::SearchConverged)
            }
            FlightState::Frame if inp.settled && inp.framed => (FlightState::Shoot, Reason::Framed),
            FlightState::Frame if self.since_entry(now) >= ms(c.frame_timeout_ms) => {
                (FlightState::Shoot, Reason::FrameTimeout)
            }
            FlightState::Shoot if inp.mission == MissionEvent::PhotoTaken => {
                (FlightState::Return, Reason::PhotoTaken)
            }
            FlightState::Shoot if self.since_entry(now) >= ms(c.shoot_timeout_ms) => {
                (FlightState::Return, Reason::ShootTimeout)
            }
            FlightState::Return if inp.settled => (FlightState::Land, Reason::Home),
            _ => return None,
        };
        self.enter(now, next);
        Some(reason)
    }
}
