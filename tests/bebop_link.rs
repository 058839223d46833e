//! Whole-system tests of the Bebop 2 link on loopback: the `Bebop2` driver
//! against the emulator flying the simulator's `SimDrone`, over real TCP and
//! UDP sockets in real time, with and without injected faults.
//!
//! Each test waits for conditions with a generous overall limit (a hang
//! fails the test) and checks what the drone did, never how fast it was.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::net::IpAddr;
use std::time::{Duration, Instant};

use skyframe_bebop::driver::{Bebop2, Bebop2Config};
use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions};
use skyframe_bebop::faults::LinkFaults;
use skyframe_bebop::session::LinkState;
use skyframe_mission::DynamicsParams;
use skyframe_msgs::Tick;
use skyframe_msgs::link::{DroneCommand, DroneLink, FlyingState, PilotCommand, Telemetry};
use skyframe_sim::{Scene, SimDrone};

const LOOPBACK: [u8; 4] = [127, 0, 0, 1];

fn emulator(faults: LinkFaults, dynamics: DynamicsParams) -> Emulator {
    let world = SimDrone::new(Scene::builtin("three-people").unwrap(), dynamics, 5).unwrap();
    Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from(LOOPBACK),
            discovery_port: 0,
            c2d_port: 0,
            faults,
            seed: 11,
            ..EmulatorOptions::default()
        },
        None,
    )
    .unwrap()
}

fn driver_config(emulator: &Emulator) -> Bebop2Config {
    Bebop2Config {
        address: "127.0.0.1".into(),
        discovery_port: emulator.discovery_port(),
        d2c_port: 0,
        bind_address: "127.0.0.1".into(),
        video: false,
        ..Bebop2Config::default()
    }
}

/// A 30 Hz loop on the real clock, as the daemon runs it.
struct Pilot {
    link: Bebop2,
    start: Instant,
    index: u64,
    telemetry: Option<Telemetry>,
    /// Every telemetry sample polled, in order.
    samples: Vec<Telemetry>,
}

impl Pilot {
    fn new(link: Bebop2) -> Self {
        Self {
            link,
            start: Instant::now(),
            index: 0,
            telemetry: None,
            samples: Vec::new(),
        }
    }

    fn tick(&mut self, commands: &[DroneCommand]) {
        self.index += 1;
        let tick = Tick::at_index(self.index);
        let due = self.start + Duration::from_nanos(tick.t_ns);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        for command in commands {
            self.link.send(tick, *command).unwrap();
        }
        if let Some(t) = self.link.poll(tick).unwrap().telemetry {
            self.telemetry = Some(t);
            self.samples.push(t);
        }
    }

    /// Tick with `commands` until `done` holds; panics after `limit_s`.
    fn until(
        &mut self,
        what: &str,
        limit_s: u64,
        commands: &[DroneCommand],
        mut done: impl FnMut(&Self) -> bool,
    ) {
        let limit = Instant::now() + Duration::from_secs(limit_s);
        while !done(self) {
            assert!(Instant::now() < limit, "gave up waiting for {what}");
            self.tick(commands);
        }
    }

    fn state(&self) -> Option<FlyingState> {
        self.telemetry.map(|t| t.flying_state)
    }

    fn airborne(&self) -> bool {
        matches!(
            self.state(),
            Some(FlyingState::Hovering | FlyingState::Flying)
        )
    }
}

const HOVER: DroneCommand = DroneCommand::Pilot(PilotCommand::HOVER);
const FORWARD: DroneCommand = DroneCommand::Pilot(PilotCommand {
    roll_pct: 0,
    pitch_pct: 40,
    yaw_pct: 0,
    gaz_pct: 0,
    flag: 1,
});

/// Take off, fly forward, land; returns the largest forward speed seen.
fn take_off_fly_land(p: &mut Pilot) -> f32 {
    p.until("the start-up sequence", 20, &[HOVER], |p| {
        p.link.startup_complete()
    });
    p.until("landed telemetry", 20, &[HOVER], |p| {
        p.state() == Some(FlyingState::Landed)
    });
    p.tick(&[DroneCommand::TakeOff, HOVER]);
    p.until("hovering after take-off", 30, &[HOVER], Pilot::airborne);
    let mut fastest = 0.0f32;
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        p.tick(&[FORWARD]);
        if let Some(t) = p.telemetry {
            let [vx, vy, _] = t.velocity_world_m_s;
            fastest = fastest.max(vx.hypot(vy));
        }
    }
    p.tick(&[DroneCommand::Land, HOVER]);
    p.until("landed", 30, &[HOVER], |p| {
        p.state() == Some(FlyingState::Landed)
    });
    fastest
}

#[test]
fn driver_takes_off_flies_and_lands_on_the_emulator() {
    let emu = emulator(LinkFaults::default(), DynamicsParams::default());
    let link = Bebop2::connect(&driver_config(&emu)).unwrap();
    let mut p = Pilot::new(link);
    let fastest = take_off_fly_land(&mut p);
    assert!(fastest > 0.3, "PCMD moved the drone: {fastest} m/s");
    let status = emu.status();
    assert_eq!(status.sessions, 1);
    assert!(status.drone.takeoffs >= 1 && status.drone.landings >= 1);
    assert_eq!(status.drone.emergencies, 0);
    assert!(status.drone.pcmds_in > 100, "{}", status.drone.pcmds_in);
    let stats = p.link.stats();
    assert_eq!(stats.bad_frames + stats.bad_payloads, 0, "{stats:?}");
    assert!(p.link.rtt().is_some());
    emu.stop().unwrap();
}

#[test]
fn the_flight_survives_twenty_percent_packet_loss() {
    let faults = LinkFaults {
        loss_pct: 20.0,
        duplicate_pct: 5.0,
        reorder_pct: 5.0,
        reorder_extra_ms: 30,
        delay_ms: 5,
        ..LinkFaults::default()
    };
    let emu = emulator(faults, DynamicsParams::default());
    let link = Bebop2::connect(&driver_config(&emu)).unwrap();
    let mut p = Pilot::new(link);
    let fastest = take_off_fly_land(&mut p);
    assert!(fastest > 0.3, "{fastest} m/s");
    let stats = p.link.stats();
    assert!(stats.resends > 0, "losses were retried: {stats:?}");
    let status = emu.status();
    assert!(status.datagrams_dropped > 0);
    assert!(status.drone.duplicates > 0, "duplicates were filtered");
    // Attitude, speed and altitude come in their own datagrams: a lost one
    // leaves its field held, with its own older time, while the others move on.
    let mut samples_holding_a_field = 0;
    for pair in p.samples.windows(2) {
        let (before, after) = (pair[0], pair[1]);
        let times = |t: &Telemetry| [t.attitude_t_ns, t.velocity_t_ns, t.altitude_t_ns];
        assert!(
            times(&after).iter().all(|&t_ns| t_ns <= after.t_ns),
            "{after:?}"
        );
        // A held field keeps its time exactly; a changed value has a new one.
        if after.velocity_world_m_s != before.velocity_world_m_s {
            assert!(
                after.velocity_t_ns > before.velocity_t_ns,
                "{before:?} {after:?}"
            );
        }
        if after.altitude_m != before.altitude_m {
            assert!(
                after.altitude_t_ns > before.altitude_t_ns,
                "{before:?} {after:?}"
            );
        }
        let held = times(&after)
            .iter()
            .zip(times(&before))
            .filter(|&(&t_after, t_before)| t_after == t_before)
            .count();
        if (1..3).contains(&held) {
            samples_holding_a_field += 1;
        }
    }
    // About half the samples at 20 % loss; none would be one in 10¹¹ over 40.
    assert!(
        samples_holding_a_field > 0,
        "no sample held a field over {} samples",
        p.samples.len()
    );
    println!(
        "{samples_holding_a_field} of {} samples held one or two fields",
        p.samples.len()
    );
    assert_eq!(status.drone.emergencies, 0);
    emu.stop().unwrap();
}

/// The loss-detection latency is printed for the docs (`--nocapture`).
#[test]
fn a_link_cut_makes_the_drone_hover_and_the_flight_ends_with_a_landing() {
    let cut_at_s = 8.0;
    let faults = LinkFaults {
        cut_at_s: Some(cut_at_s),
        cut_for_s: Some(2.0),
        ..LinkFaults::default()
    };
    let emu = emulator(faults, DynamicsParams::default());
    let link = Bebop2::connect(&driver_config(&emu)).unwrap();
    let mut p = Pilot::new(link);
    p.until("start-up", 20, &[HOVER], |p| p.link.startup_complete());
    p.tick(&[DroneCommand::TakeOff, HOVER]);
    p.until("hovering", 30, &[HOVER], Pilot::airborne);
    let cut = emu.started() + Duration::from_secs_f64(cut_at_s);
    assert!(Instant::now() < cut, "airborne before the cut");
    // The loop keeps asking for forward flight through the cut.
    p.until("the cut", 30, &[FORWARD], |_| Instant::now() >= cut);
    p.until("the driver to see the link lost", 10, &[FORWARD], |p| {
        p.link.link_state() == LinkState::Lost
    });
    let lost_at = p
        .link
        .link_changes()
        .iter()
        .find(|(at, state)| *state == LinkState::Lost && *at >= cut)
        .map(|(at, _)| *at)
        .unwrap();
    println!(
        "link loss detected {:.0} ms after the cut (link_lost_ms = {})",
        lost_at.duration_since(cut).as_secs_f64() * 1e3,
        driver_config(&emu).link.link_lost_ms
    );
    p.until("the drone to hover on its own", 10, &[FORWARD], |_| {
        emu.status().drone.holding_hover
    });
    let during = emu.status().drone.telemetry.unwrap();
    assert!(matches!(
        during.flying_state,
        FlyingState::Hovering | FlyingState::Flying
    ));
    p.until("the link to come back", 20, &[FORWARD], |p| {
        p.link.link_state() == LinkState::Connected
    });
    p.tick(&[DroneCommand::Land, HOVER]);
    p.until("landed", 30, &[HOVER], |p| {
        p.state() == Some(FlyingState::Landed)
    });
    let status = emu.status();
    assert_eq!(status.drone.emergencies, 0);
    assert_eq!(status.drone.auto_landings, 0);
    assert!(status.drone.airborne_hover_holds >= 1);
    emu.stop().unwrap();
}

#[test]
fn a_permanent_cut_ends_with_the_drone_landing_itself() {
    // A fast-draining battery stands in for the rest of a real flight.
    let dynamics = DynamicsParams {
        battery_drain_pct_per_s: 8.0,
        ..DynamicsParams::default()
    };
    let faults = LinkFaults {
        cut_at_s: Some(5.0),
        cut_for_s: None,
        ..LinkFaults::default()
    };
    let emu = emulator(faults, dynamics);
    let link = Bebop2::connect(&Bebop2Config {
        reconnect_after_ms: 1000,
        ..driver_config(&emu)
    })
    .unwrap();
    let mut p = Pilot::new(link);
    p.until("start-up", 20, &[HOVER], |p| p.link.startup_complete());
    p.tick(&[DroneCommand::TakeOff, HOVER]);
    p.until("hovering", 30, &[HOVER], Pilot::airborne);
    p.until("the drone to land by itself", 40, &[FORWARD], |_| {
        emu.status()
            .drone
            .telemetry
            .is_some_and(|t| t.flying_state == FlyingState::Landed)
    });
    let status = emu.status();
    assert!(status.drone.holding_hover, "it hovered once PCMD stopped");
    assert_eq!(status.drone.auto_landings, 1);
    assert_eq!(status.drone.emergencies, 0);
    assert!(
        status.refused_handshakes > 0,
        "the driver tried to reconnect"
    );
    assert_eq!(p.link.link_state(), LinkState::Lost);
    assert_eq!(p.link.sessions(), 1);
    emu.stop().unwrap();
}

#[test]
fn a_critical_battery_makes_the_driver_land_and_refuse_take_off() {
    let dynamics = DynamicsParams {
        battery_drain_pct_per_s: 12.0,
        ..DynamicsParams::default()
    };
    let emu = emulator(LinkFaults::default(), dynamics);
    let link = Bebop2::connect(&driver_config(&emu)).unwrap();
    let mut p = Pilot::new(link);
    p.until("start-up", 20, &[HOVER], |p| p.link.startup_complete());
    p.tick(&[DroneCommand::TakeOff, HOVER]);
    p.until("hovering", 30, &[HOVER], Pilot::airborne);
    // The loop keeps flying; the driver lands on its own at 10 %.
    p.until("landed on the battery failsafe", 40, &[FORWARD], |p| {
        p.state() == Some(FlyingState::Landed)
    });
    assert_eq!(p.link.stats().failsafe_landings, 1);
    assert!(
        emu.status().drone.landings >= 1,
        "the driver's Landing arrived"
    );
    p.tick(&[DroneCommand::TakeOff]);
    p.until("the refusal", 5, &[HOVER], |p| {
        p.link.refused_commands() == 1
    });
    let status = emu.status();
    assert_eq!(status.drone.takeoffs, 1, "the second take-off never left");
    assert_eq!(status.drone.auto_landings, 0, "the driver landed first");
    assert_eq!(status.drone.emergencies, 0);
    emu.stop().unwrap();
}

#[test]
fn emergency_is_sent_only_when_asked_and_cuts_the_motors() {
    let emu = emulator(LinkFaults::default(), DynamicsParams::default());
    let link = Bebop2::connect(&driver_config(&emu)).unwrap();
    let mut p = Pilot::new(link);
    p.until("start-up", 20, &[HOVER], |p| p.link.startup_complete());
    p.tick(&[DroneCommand::TakeOff, HOVER]);
    p.until("hovering", 30, &[HOVER], Pilot::airborne);
    assert_eq!(emu.status().drone.emergencies, 0);
    p.tick(&[DroneCommand::Emergency]);
    p.until("the emergency state", 10, &[HOVER], |p| {
        p.state() == Some(FlyingState::Emergency)
    });
    assert_eq!(emu.status().drone.emergencies, 1);
    emu.stop().unwrap();
}

#[test]
fn camera_frames_stream_from_the_emulated_world_to_the_driver() {
    let world = SimDrone::new(
        Scene::builtin("three-people").unwrap(),
        DynamicsParams::default(),
        5,
    )
    .unwrap();
    let emu = Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from(LOOPBACK),
            discovery_port: 0,
            c2d_port: 0,
            ..EmulatorOptions::default()
        },
        Some(SimDrone::set_frame_output),
    )
    .unwrap();
    let link = Bebop2::connect(&Bebop2Config {
        video: true,
        video_port: 0,
        ..driver_config(&emu)
    })
    .unwrap();
    let mut p = Pilot::new(link);
    let limit = Instant::now() + Duration::from_secs(60);
    let frame = loop {
        assert!(Instant::now() < limit, "no frame arrived");
        p.index += 1;
        let tick = Tick::at_index(p.index);
        std::thread::sleep(
            (p.start + Duration::from_nanos(tick.t_ns)).saturating_duration_since(Instant::now()),
        );
        p.link.send(tick, HOVER).unwrap();
        if let Some(frame) = p.link.poll(tick).unwrap().frame {
            assert!(frame.t_ns <= tick.t_ns, "captured before it was polled");
            break frame;
        }
    };
    assert_eq!((frame.width_px, frame.height_px), (856, 480));
    assert_eq!(frame.bgr.len(), 856 * 480 * 3);
    let mean = frame.bgr.iter().map(|&b| f64::from(b)).sum::<f64>() / frame.bgr.len() as f64;
    let spread = frame
        .bgr
        .iter()
        .map(|&b| (f64::from(b) - mean).powi(2))
        .sum::<f64>()
        / frame.bgr.len() as f64;
    assert!(spread.sqrt() > 5.0, "a rendered scene, not a flat picture");
    assert!(emu.status().drone.video_enabled);
    assert!(emu.status().video_frames_sent > 0);
    let stats = p.link.video_stats().unwrap();
    println!("video: {stats:?}");
    emu.stop().unwrap();
}
