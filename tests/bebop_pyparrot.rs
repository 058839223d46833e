//! A third-party Bebop 2 client flies the emulator: pyparrot 1.5.20 from
//! PyPI (installed by `scripts/setup.sh`), unmodified, runs
//! `tests/bebop/pyparrot_flight.py` against the emulator on loopback. It
//! needs the fixed ports pyparrot uses (TCP 44444, UDP 43210) free.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::net::IpAddr;
use std::process::Command;

use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions};
use skyframe_mission::DynamicsParams;
use skyframe_msgs::link::FlyingState;
use skyframe_sim::{Scene, SimDrone};

#[test]
fn pyparrot_takes_off_flies_and_lands_on_the_emulator() {
    let available = Command::new("python3")
        .args(["-c", "import pyparrot.Bebop"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        available,
        "pyparrot is not installed: run scripts/setup.sh (it installs pyparrot==1.5.20)"
    );
    let world = SimDrone::new(
        Scene::builtin("three-people").unwrap(),
        DynamicsParams::default(),
        3,
    )
    .unwrap();
    let emu = Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from([127, 0, 0, 1]),
            c2d_port: 0,
            ..EmulatorOptions::default()
        },
        None,
    )
    .unwrap();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/bebop/pyparrot_flight.py"
    );
    let output = Command::new("python3")
        .arg(script)
        .output()
        .expect("python3 runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let summary: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("pyparrot:"))
        .collect();
    println!("{}", summary.join("\n"));
    assert!(
        output.status.success(),
        "pyparrot flight failed ({}):\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    let status = emu.status();
    assert_eq!(status.sessions, 1);
    assert!(status.drone.takeoffs >= 1, "{status:?}");
    assert!(status.drone.landings >= 1, "{status:?}");
    assert!(status.drone.pcmds_in > 0, "fly_direct sent PCMD");
    assert_eq!(status.drone.emergencies, 0);
    assert_eq!(
        status.drone.telemetry.map(|t| t.flying_state),
        Some(FlyingState::Landed)
    );
    emu.stop().unwrap();
}
