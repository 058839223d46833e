//! The failsafe contract (`docs/failsafe.md`), rule by rule, against a
//! synthetic 30 Hz clock (after PX4's `failsafe_test.cpp`): each test puts
//! the machine in a state, injects the fault at a known time, advances the
//! clock tick by tick and checks the state, the commanded action and that the
//! rule acted neither before its threshold nor later than one tick after it.

use skyframe_msgs::Tick;
use skyframe_msgs::link::{DroneCommand, FlyingState};

use crate::config::FailsafeConfig;
use crate::failsafe::{
    Action, Failsafe, FailsafeInputs, FailsafeOutput, FlightState, MissionEvent, Preflight, Reason,
    Trigger,
};

const MS: u64 = 1_000_000;

struct Harness {
    fs: Failsafe,
    cfg: FailsafeConfig,
    index: u64,
    inp: FailsafeInputs,
    link_alive: bool,
    perception_alive: bool,
    camera_alive: bool,
    /// The live camera's pose is `Tracking`.
    camera_tracking: bool,
}

impl Harness {
    fn idle() -> Self {
        let cfg = FailsafeConfig::default();
        Self {
            fs: Failsafe::new(cfg),
            cfg,
            index: 0,
            inp: FailsafeInputs {
                flying_state: FlyingState::Landed,
                battery_pct: Some(90),
                pose_ok: true,
                ..Default::default()
            },
            link_alive: true,
            perception_alive: true,
            camera_alive: true,
            camera_tracking: true,
        }
    }

    /// Started, taken off and in Search.
    fn searching() -> Self {
        let mut h = Self::idle();
        h.inp.mission = MissionEvent::Start;
        assert_eq!(h.tick().state, FlightState::TakeOff);
        h.inp.flying_state = FlyingState::Hovering;
        let out = h.tick();
        assert_eq!(out.state, FlightState::Search);
        assert_eq!(out.reason, Some(Reason::Airborne));
        h
    }

    fn now(&self) -> u64 {
        Tick::at_index(self.index).t_ns
    }

    fn tick(&mut self) -> FailsafeOutput {
        let now = self.now();
        if self.link_alive {
            self.inp.link_last_rx_t_ns = Some(now);
        }
        if self.perception_alive {
            self.inp.detections_t_ns = Some(now);
        }
        if self.camera_alive {
            self.inp.camera_pose_t_ns = Some(now);
            self.inp.camera_pose_tracking = self.camera_tracking;
        }
        let out = self.fs.step(now, &self.inp);
        self.inp.mission = MissionEvent::None;
        self.index += 1;
        out
    }

    /// Tick until the state changes (or `limit_ns` passes); the time and output
    /// of the tick that changed it.
    fn until_change(&mut self, limit_ns: u64) -> (u64, FailsafeOutput) {
        let from = self.fs.state();
        while self.now() <= limit_ns {
            let t = self.now();
            let out = self.tick();
            if out.state != from {
                return (t, out);
            }
        }
        panic!("still {from:?} at {limit_ns} ns");
    }

    /// The rule must act at the first tick at or after `deadline_ns`.
    fn expect_at(
        &mut self,
        deadline_ns: u64,
        state: FlightState,
        why: Reason,
    ) -> (u64, FailsafeOutput) {
        let (t, out) = self.until_change(deadline_ns + 10 * Tick::PERIOD_NS);
        assert!(
            t >= deadline_ns,
            "acted early: at {t} ns, deadline {deadline_ns} ns"
        );
        assert!(
            t < deadline_ns + Tick::PERIOD_NS,
            "acted late: at {t} ns, deadline {deadline_ns} ns"
        );
        assert_eq!(out.state, state);
        assert_eq!(out.reason, Some(why));
        (t, out)
    }

    /// The rule must act on this very tick.
    fn expect_now(&mut self, state: FlightState, why: Reason) -> FailsafeOutput {
        let out = self.tick();
        assert_eq!(out.state, state);
        assert_eq!(out.reason, Some(why));
        out
    }

    fn run_for(&mut self, dur_ns: u64) -> FailsafeOutput {
        let end = self.now() + dur_ns;
        let mut out = self.tick();
        while self.now() < end {
            out = self.tick();
        }
        out
    }
}

#[test]
fn m1_start_takes_off_and_resends_until_the_drone_moves() {
    let mut h = Harness::idle();
    assert_eq!(h.tick().action, Action::Ground);
    h.inp.mission = MissionEvent::Start;
    let t_entry = h.now();
    let out = h.expect_now(FlightState::TakeOff, Reason::MissionStart);
    assert_eq!(out.command, Some(DroneCommand::TakeOff));
    assert_eq!(out.action, Action::TakeOff);
    // Still landed: re-sent every resend_ms, not on every tick.
    let mut sent = vec![];
    for _ in 0..65 {
        let t = h.now();
        if h.tick().command == Some(DroneCommand::TakeOff) {
            sent.push(t);
        }
    }
    assert_eq!(sent.len(), 2, "{sent:?}");
    let due = t_entry + h.cfg.resend_ms * MS;
    assert!(
        sent[0] >= due && sent[0] < due + Tick::PERIOD_NS,
        "{sent:?}"
    );
    h.inp.flying_state = FlyingState::TakingOff;
    assert_eq!(h.run_for(2_000 * MS).command, None);
}

#[test]
fn m1_start_is_refused_when_unhealthy() {
    let cases: [fn(&mut Harness); 8] = [
        |h| h.inp.outside_fence_footprint = true,
        |h| h.inp.battery_pct = Some(15),
        |h| h.inp.battery_pct = None,
        |h| h.inp.mission_abort = true,
        |h| h.inp.sigterm = true,
        |h| h.link_alive = false,
        |h| h.camera_alive = false,
        |h| h.inp.flying_state = FlyingState::Hovering,
    ];
    for make_unhealthy in cases {
        let mut h = Harness::idle();
        h.inp.link_last_rx_t_ns = Some(0);
        make_unhealthy(&mut h);
        h.run_for(1_500 * MS);
        h.inp.mission = MissionEvent::Start;
        assert_eq!(h.tick().state, FlightState::Idle);
    }
}

/// M0: without a pose from the camera (a drone that streams no video, the
/// pose node off) the mission waits on the ground for
/// `preflight_timeout_ms`, then gives up there, saying why; a pose that
/// comes in time lets it take off.
#[test]
fn m0_no_camera_pose_keeps_the_drone_on_the_ground_then_gives_up() {
    let mut h = Harness::idle();
    h.camera_alive = false;
    let t0 = h.now();
    let timeout_ns = h.cfg.preflight_timeout_ms * MS;
    let mut gave_up = None;
    while h.now() <= t0 + timeout_ns + Tick::PERIOD_NS {
        let t = h.now();
        h.inp.mission = MissionEvent::Start;
        let out = h.tick();
        assert_eq!(out.state, FlightState::Idle);
        assert_eq!(out.command, None, "no take-off sent");
        if gave_up.is_none() && out.preflight_failed.is_some() {
            assert_eq!(
                out.reason,
                Some(Reason::PreflightFailed(Preflight::NoCameraPose))
            );
            gave_up = Some(t);
        }
    }
    let t = gave_up.expect("the pre-flight check gave up");
    assert!(
        t >= t0 + timeout_ns && t < t0 + timeout_ns + Tick::PERIOD_NS,
        "{t}"
    );
    // The record names every check: only the camera pose failed.
    let checks = h.fs.preflight().expect("the checks are recorded");
    assert_eq!(
        checks.named().map(|(name, passed)| (name, passed)),
        [
            ("link", true),
            ("landed", true),
            ("battery", true),
            ("camera pose", false),
            ("pose tracking", false),
            ("in fence", true),
            ("no abort", true),
        ]
    );
    // Once given up, a pose coming after does not take off.
    h.camera_alive = true;
    h.inp.mission = MissionEvent::Start;
    assert_eq!(h.tick().state, FlightState::Idle);

    // A tracking pose that comes before the timeout does.
    let mut h = Harness::idle();
    h.camera_alive = false;
    h.inp.mission = MissionEvent::Start;
    assert_eq!(h.tick().state, FlightState::Idle);
    h.camera_alive = true;
    h.inp.mission = MissionEvent::Start;
    assert_eq!(h.fs.preflight(), None, "nothing decided yet");
    h.expect_now(FlightState::TakeOff, Reason::MissionStart);
    let checks = h.fs.preflight().expect("recorded at take-off");
    assert!(
        checks.named().iter().all(|(_, passed)| *passed),
        "{checks:?}"
    );
}

/// M0: a pose that runs but is not `Tracking` (the marker out of view on
/// the ground) keeps the drone there, named as its own check; once the pose
/// tracks, it takes off.
#[test]
fn m0_a_pose_not_tracking_keeps_the_drone_on_the_ground() {
    let mut h = Harness::idle();
    h.camera_tracking = false;
    let t0 = h.now();
    let timeout_ns = h.cfg.preflight_timeout_ms * MS;
    while h.now() < t0 + timeout_ns {
        h.inp.mission = MissionEvent::Start;
        let out = h.tick();
        assert_eq!(out.state, FlightState::Idle);
        assert_eq!(out.command, None, "no take-off sent");
        assert_eq!(
            out.preflight_failed, None,
            "not given up before the timeout"
        );
    }
    h.inp.mission = MissionEvent::Start;
    let out = h.tick();
    assert_eq!(
        out.reason,
        Some(Reason::PreflightFailed(Preflight::PoseNotTracking))
    );
    let checks = h.fs.preflight().expect("the checks are recorded");
    assert_eq!(checks.failed(), ["pose tracking"]);

    // Tracking before the timeout: it takes off.
    let mut h = Harness::idle();
    h.camera_tracking = false;
    h.inp.mission = MissionEvent::Start;
    assert_eq!(h.tick().state, FlightState::Idle);
    h.camera_tracking = true;
    h.inp.mission = MissionEvent::Start;
    h.expect_now(FlightState::TakeOff, Reason::MissionStart);
}

#[test]
fn m2_takeoff_timeout_lands() {
    let mut h = Harness::idle();
    h.inp.mission = MissionEvent::Start;
    let t0 = h.now();
    h.tick();
    let (_, out) = h.expect_at(
        t0 + h.cfg.takeoff_timeout_ms * MS,
        FlightState::Land,
        Reason::TakeOffTimeout,
    );
    // Still on the ground: nothing to land, back to Idle on the next tick.
    assert_eq!(out.command, None);
    h.expect_now(FlightState::Idle, Reason::Landed);
    // If the drone did get up meanwhile, Land is sent.
    let mut h = Harness::idle();
    h.inp.mission = MissionEvent::Start;
    let t0 = h.now();
    h.tick();
    h.inp.flying_state = FlyingState::MotorRamping;
    let (_, out) = h.expect_at(
        t0 + h.cfg.takeoff_timeout_ms * MS,
        FlightState::Land,
        Reason::TakeOffTimeout,
    );
    assert_eq!(out.command, Some(DroneCommand::Land));
}

#[test]
fn m3_to_m6_full_mission() {
    let mut h = Harness::searching();
    assert_eq!(h.tick().action, Action::FlyToTarget);
    h.inp.mission = MissionEvent::SearchConverged;
    h.expect_now(FlightState::Frame, Reason::SearchConverged);
    h.inp.settled = true;
    h.inp.framed = true;
    let out = h.expect_now(FlightState::Shoot, Reason::Framed);
    assert_eq!(out.command, Some(DroneCommand::TakePhoto));
    assert_eq!(out.action, Action::HoldTarget);
    assert_eq!(h.tick().command, None, "the photo is asked for once");
    h.inp.mission = MissionEvent::PhotoTaken;
    let out = h.expect_now(FlightState::Return, Reason::PhotoTaken);
    assert_eq!(out.action, Action::ReturnHome);
    let out = h.expect_now(FlightState::Land, Reason::Home);
    assert_eq!(out.command, Some(DroneCommand::Land));
    assert_eq!(out.action, Action::Land);
    h.inp.flying_state = FlyingState::Landing;
    assert_eq!(h.run_for(3_000 * MS).command, None);
    h.inp.flying_state = FlyingState::Landed;
    let out = h.expect_now(FlightState::Idle, Reason::Landed);
    assert_eq!(out.action, Action::Ground);
}

#[test]
fn m4_frame_and_m5_shoot_time_out() {
    let mut h = Harness::searching();
    h.inp.mission = MissionEvent::SearchConverged;
    let t0 = h.now();
    h.tick();
    let (t1, _) = h.expect_at(
        t0 + h.cfg.frame_timeout_ms * MS,
        FlightState::Shoot,
        Reason::FrameTimeout,
    );
    h.expect_at(
        t1 + h.cfg.shoot_timeout_ms * MS,
        FlightState::Return,
        Reason::ShootTimeout,
    );
}

#[test]
fn r0_drone_emergency_stops_commanding_until_landed() {
    let mut h = Harness::searching();
    h.inp.flying_state = FlyingState::Emergency;
    let out = h.expect_now(
        FlightState::Emergency,
        Reason::Trigger(Trigger::DroneEmergency),
    );
    assert_eq!((out.action, out.command), (Action::Ground, None));
    // Nothing else moves it, not even a critical battery or an abort.
    h.inp.battery_pct = Some(1);
    h.inp.mission_abort = true;
    assert_eq!(h.run_for(2_000 * MS).state, FlightState::Emergency);
    h.inp.flying_state = FlyingState::Landed;
    h.expect_now(FlightState::Idle, Reason::Landed);
}

#[test]
fn r1_battery_critical_lands_within_one_tick() {
    let mut h = Harness::searching();
    h.inp.battery_pct = Some(h.cfg.battery_critical_pct);
    let out = h.expect_now(FlightState::Land, Reason::Trigger(Trigger::BatteryCritical));
    assert_eq!(out.command, Some(DroneCommand::Land));
}

#[test]
fn r2_sigterm_lands_then_allows_exit() {
    let mut h = Harness::searching();
    h.inp.sigterm = true;
    let out = h.expect_now(FlightState::Land, Reason::Trigger(Trigger::Sigterm));
    assert!(!out.ready_to_exit);
    h.inp.flying_state = FlyingState::Landed;
    let out = h.expect_now(FlightState::Idle, Reason::Landed);
    assert!(out.ready_to_exit);
    // On the ground already: exit at once.
    let mut g = Harness::idle();
    g.inp.sigterm = true;
    assert!(g.tick().ready_to_exit);
}

#[test]
fn r3_mission_abort_lands_from_every_flying_state() {
    for prepare in [
        (|_h: &mut Harness| {}) as fn(&mut Harness),
        |h| {
            h.inp.mission = MissionEvent::SearchConverged;
            h.tick();
        },
        |h| {
            h.inp.pose_ok = false;
            h.tick();
        },
        |h| {
            h.inp.battery_pct = Some(15);
            h.tick();
        },
    ] {
        let mut h = Harness::searching();
        prepare(&mut h);
        h.inp.mission_abort = true;
        h.expect_now(FlightState::Land, Reason::Trigger(Trigger::MissionAbort));
    }
    // During take-off too.
    let mut h = Harness::idle();
    h.inp.mission = MissionEvent::Start;
    h.tick();
    h.inp.mission_abort = true;
    h.expect_now(FlightState::Land, Reason::Trigger(Trigger::MissionAbort));
}

#[test]
fn r4_link_lost_lands_at_its_deadline() {
    let mut h = Harness::searching();
    let last_rx = h.now();
    h.tick();
    h.link_alive = false;
    // First degraded → Hold at last_rx + link_degraded_ms …
    let (_, out) = h.expect_at(
        last_rx + h.cfg.link_degraded_ms * MS,
        FlightState::Hold,
        Reason::Trigger(Trigger::LinkDegraded),
    );
    assert_eq!(out.action, Action::HoldPosition);
    // … then lost → Land at last_rx + link_lost_ms.
    let (_, out) = h.expect_at(
        last_rx + h.cfg.link_lost_ms * MS,
        FlightState::Land,
        Reason::Trigger(Trigger::LinkLost),
    );
    assert_eq!(out.command, Some(DroneCommand::Land));
    // Land is re-sent while the drone has not started landing.
    let mut resent = 0;
    for _ in 0..(3 * Tick::RATE_HZ) {
        if h.tick().command == Some(DroneCommand::Land) {
            resent += 1;
        }
    }
    assert_eq!(resent, 3);
}

#[test]
fn r5_far_geofence_breach_lands() {
    let mut h = Harness::searching();
    h.inp.geofence_excursion_m = Some(h.cfg.geofence_land_excursion_m);
    h.expect_now(FlightState::Land, Reason::Trigger(Trigger::GeofenceBreach));
}

#[test]
fn r6_pose_lost_holds_attitude_then_lands() {
    let mut h = Harness::searching();
    h.inp.pose_ok = false;
    let t0 = h.now();
    let out = h.expect_now(FlightState::Hold, Reason::Trigger(Trigger::PoseLost));
    assert_eq!(out.action, Action::HoverAttitude);
    h.expect_at(
        t0 + h.cfg.pose_lost_land_ms * MS,
        FlightState::Land,
        Reason::Trigger(Trigger::PoseLost),
    );
}

/// No pose on the ground and through a long climb (a floor marker is seen
/// edge-on from the ground): the loss counts from the end of the take-off,
/// so the drone has `pose_lost_land_ms` at the top of its climb to find the
/// marker before it lands.
#[test]
fn r6_pose_loss_counts_from_the_end_of_the_take_off() {
    let mut h = Harness::idle();
    h.inp.pose_ok = false;
    h.run_for(1_000 * MS);
    h.inp.mission = MissionEvent::Start;
    h.expect_now(FlightState::TakeOff, Reason::MissionStart);
    h.inp.flying_state = FlyingState::TakingOff;
    h.run_for(4_000 * MS);
    assert_eq!(h.fs.state(), FlightState::TakeOff);
    h.inp.flying_state = FlyingState::Hovering;
    h.expect_now(FlightState::Search, Reason::Airborne);
    let t0 = h.now();
    h.expect_now(FlightState::Hold, Reason::Trigger(Trigger::PoseLost));
    h.expect_at(
        t0 + h.cfg.pose_lost_land_ms * MS,
        FlightState::Land,
        Reason::Trigger(Trigger::PoseLost),
    );
}

#[test]
fn r7_battery_low_returns_once() {
    let mut h = Harness::searching();
    h.inp.battery_pct = Some(h.cfg.battery_low_pct);
    let out = h.expect_now(FlightState::Return, Reason::Trigger(Trigger::BatteryLow));
    assert_eq!(out.action, Action::ReturnHome);
    // Not re-entered, and a pose loss on the way holds then resumes Return
    // without flapping.
    assert_eq!(h.run_for(1_000 * MS).reason, None);
    h.inp.pose_ok = false;
    h.expect_now(FlightState::Hold, Reason::Trigger(Trigger::PoseLost));
    for _ in 0..20 {
        assert_eq!(h.tick().state, FlightState::Hold);
    }
    h.inp.pose_ok = true;
    let t_ok = h.now();
    h.expect_at(
        t_ok + h.cfg.recovery_ms * MS,
        FlightState::Return,
        Reason::Recovered,
    );
}

#[test]
fn r8_geofence_breach_returns() {
    let mut h = Harness::searching();
    h.inp.geofence_excursion_m = Some(0.02);
    h.expect_now(
        FlightState::Return,
        Reason::Trigger(Trigger::GeofenceBreach),
    );
}

#[test]
fn r9_and_r12_perception_stall_holds_then_returns() {
    let mut h = Harness::searching();
    let last = h.now();
    h.tick();
    h.perception_alive = false;
    let (_, out) = h.expect_at(
        last + h.cfg.perception_stall_ms * MS,
        FlightState::Hold,
        Reason::Trigger(Trigger::PerceptionStalled),
    );
    assert_eq!(out.action, Action::HoldPosition);
    h.expect_at(
        last + h.cfg.perception_stall_return_ms * MS,
        FlightState::Return,
        Reason::Trigger(Trigger::PerceptionStalled),
    );
    // Returning does not need perception.
    assert_eq!(h.run_for(15_000 * MS).state, FlightState::Return);
}

#[test]
fn r10_to_r12_holds_recover_after_recovery_time() {
    type Fault = fn(&mut Harness, bool);
    let faults: [(Fault, Trigger); 3] = [
        (|h, on| h.inp.pose_ok = !on, Trigger::PoseLost),
        (|h, on| h.link_alive = !on, Trigger::LinkDegraded),
        (|h, on| h.perception_alive = !on, Trigger::PerceptionStalled),
    ];
    for (fault, trigger) in faults {
        let mut h = Harness::searching();
        h.inp.mission = MissionEvent::SearchConverged;
        h.tick();
        fault(&mut h, true);
        let (_, out) = h.until_change(h.now() + 3_000 * MS);
        assert_eq!(out.state, FlightState::Hold);
        assert_eq!(out.reason, Some(Reason::Trigger(trigger)));
        h.run_for(500 * MS);
        fault(&mut h, false);
        let t_ok = h.now();
        h.expect_at(
            t_ok + h.cfg.recovery_ms * MS,
            FlightState::Frame,
            Reason::Recovered,
        );
    }
}

#[test]
fn priorities_follow_the_table() {
    // Several faults at once: the highest rule decides.
    let mut h = Harness::searching();
    h.inp.pose_ok = false;
    h.inp.battery_pct = Some(15);
    h.inp.geofence_excursion_m = Some(0.05);
    h.expect_now(FlightState::Return, Reason::Trigger(Trigger::BatteryLow));

    let mut h = Harness::searching();
    h.inp.battery_pct = Some(5);
    h.inp.sigterm = true;
    h.inp.mission_abort = true;
    h.expect_now(FlightState::Land, Reason::Trigger(Trigger::BatteryCritical));

    let mut h = Harness::searching();
    h.inp.geofence_excursion_m = Some(1.0);
    h.inp.battery_pct = Some(15);
    h.expect_now(FlightState::Land, Reason::Trigger(Trigger::GeofenceBreach));
}

#[test]
fn land_is_absorbing_until_landed() {
    let mut h = Harness::searching();
    h.inp.mission_abort = true;
    h.tick();
    h.inp.mission_abort = false;
    h.inp.mission = MissionEvent::Start;
    h.inp.geofence_excursion_m = Some(2.0);
    h.inp.pose_ok = false;
    assert_eq!(h.run_for(5_000 * MS).state, FlightState::Land);
}
