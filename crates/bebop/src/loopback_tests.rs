//! Controller session against the drone core over a seeded faulty link, on
//! a simulated clock: the whole protocol without sockets, deterministic.

use std::collections::BTreeMap;
use std::convert::Infallible;
use std::time::Duration;

use proptest::prelude::*;
use skyframe_msgs::Tick;
use skyframe_msgs::link::{DroneCommand, DroneLink, FlyingState, LinkInputs, Telemetry};

use crate::command::Command;
use crate::emulator::{DroneConfig, DroneCore};
use crate::faults::{Direction, FaultInjector, LinkFaults};
use crate::session::{Session, SessionConfig, Startup};

const MS: Duration = Duration::from_millis(1);

/// A drone that takes off and lands at once and reports at 5 Hz.
#[derive(Default)]
struct Toy {
    state: FlyingState,
    next_report_ns: u64,
    emergencies: u32,
}

impl DroneLink for Toy {
    type Error = Infallible;

    fn send(&mut self, _tick: Tick, command: DroneCommand) -> Result<(), Infallible> {
        match command {
            DroneCommand::TakeOff if self.state == FlyingState::Landed => {
                self.state = FlyingState::Hovering;
            }
            DroneCommand::Land => self.state = FlyingState::Landed,
            DroneCommand::Emergency => self.emergencies += 1,
            _ => {}
        }
        Ok(())
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, Infallible> {
        let telemetry = (tick.t_ns >= self.next_report_ns).then(|| {
            self.next_report_ns = tick.t_ns + 200_000_000;
            Telemetry {
                t_ns: tick.t_ns,
                flying_state: self.state,
                battery_pct: 90,
                ..Telemetry::default()
            }
        });
        Ok(LinkInputs {
            telemetry,
            ..LinkInputs::default()
        })
    }
}

/// Fly take-off at 1 s and landing at 4 s over the faulty link until 8 s;
/// the session, the drone, and what the session believes at the end.
fn fly(faults: LinkFaults, seed: u64) -> (Session, DroneCore<Toy>) {
    let startup = Startup {
        date: "2026-12-13".into(),
        time: "T200000+0000".into(),
    };
    let mut session = Session::new(&SessionConfig::default(), &startup, Duration::ZERO).unwrap();
    let mut drone = DroneCore::new(Toy::default(), DroneConfig::default(), None).unwrap();
    drone.new_session(Duration::ZERO);
    let mut air = FaultInjector::new(faults, seed).unwrap();
    // Keyed by (arrival, order): the datagrams on their way.
    let mut to_drone: BTreeMap<(Duration, u64), Vec<u8>> = BTreeMap::new();
    let mut to_controller: BTreeMap<(Duration, u64), Vec<u8>> = BTreeMap::new();
    let mut order = 0u64;
    let mut t = Duration::ZERO;
    while t < 8000 * MS {
        if t == 1000 * MS {
            session.send(t, Command::TakeOff).unwrap();
        }
        if t == 4000 * MS {
            session.send(t, Command::Landing).unwrap();
        }
        while let Some(entry) = to_drone.first_entry() {
            if entry.key().0 > t {
                break;
            }
            drone.on_datagram(t, &entry.remove()).unwrap();
        }
        while let Some(entry) = to_controller.first_entry() {
            if entry.key().0 > t {
                break;
            }
            session.on_datagram(t, &entry.remove());
        }
        for datagram in session.poll(t) {
            for at in air.route(t, Direction::ToDrone) {
                order += 1;
                to_drone.insert((at, order), datagram.clone());
            }
        }
        for datagram in drone.step(t).unwrap() {
            for at in air.route(t, Direction::ToController) {
                order += 1;
                to_controller.insert((at, order), datagram.clone());
            }
        }
        t += MS;
    }
    (session, drone)
}

#[test]
fn a_clean_link_flies_exactly() {
    let (session, drone) = fly(LinkFaults::default(), 1);
    let status = drone.status();
    assert_eq!((status.takeoffs, status.landings), (1, 1));
    assert_eq!(status.duplicates, 0);
    assert_eq!(session.stats().resends, 0);
    assert!(session.startup_complete());
    assert_eq!(session.flying_state(), Some(FlyingState::Landed));
    // 8 s at 40 Hz.
    assert_eq!(status.pcmds_in, 320);
}

#[test]
fn the_same_seed_gives_the_same_flight() {
    let faults = LinkFaults {
        loss_pct: 20.0,
        duplicate_pct: 5.0,
        reorder_pct: 5.0,
        reorder_extra_ms: 30,
        delay_ms: 3,
        ..LinkFaults::default()
    };
    let (a, da) = fly(faults, 9);
    let (b, db) = fly(faults, 9);
    assert_eq!(a.stats(), b.stats());
    assert_eq!(da.status(), db.status());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(12))]

    /// Under loss, duplication and reordering every acknowledged command
    /// still gets through exactly once and the controller ends up knowing
    /// the drone landed; nothing raises an Emergency. The drone gives an
    /// event up after five resends, as a Bebop does, so all six copies of
    /// its `Landed` can be lost (one CI run drew such a case: seed
    /// 16395150506646428977 at 16.3 % loss); the session then asks
    /// AllStates again 3 s after the landing
    /// (`an_end_state_given_up_by_the_drone_is_asked_for_again`).
    #[test]
    fn lossy_links_still_fly_take_off_and_landing(
        seed in any::<u64>(),
        loss_pct in 0.0f64..25.0,
        duplicate_pct in 0.0f64..10.0,
        reorder_pct in 0.0f64..10.0,
    ) {
        let faults = LinkFaults {
            loss_pct,
            duplicate_pct,
            reorder_pct,
            reorder_extra_ms: 20,
            delay_ms: 2,
            ..LinkFaults::default()
        };
        let (session, drone) = fly(faults, seed);
        let status = drone.status();
        prop_assert_eq!(status.takeoffs, 1, "the duplicate window let one through");
        prop_assert_eq!(status.landings, 1);
        prop_assert_eq!(status.emergencies, 0);
        prop_assert_eq!(drone.world().emergencies, 0);
        prop_assert_eq!(session.flying_state(), Some(FlyingState::Landed));
        prop_assert!(session.startup_complete());
    }
}
