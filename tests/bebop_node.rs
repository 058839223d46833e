//! A second third-party Bebop 2 client flies the emulator: node-bebop 0.6.0
//! from npm (installed by `scripts/setup.sh` under
//! `~/.cache/skyframe/node`), unmodified, runs
//! `tests/bebop/node_bebop_flight.js` against the emulator on loopback.
//! node-bebop reads only the first frame of each datagram, so this also
//! checks that the emulator sends one frame per datagram.

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::net::{IpAddr, UdpSocket};
use std::path::PathBuf;
use std::process::Command;

use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions};
use skyframe_mission::DynamicsParams;
use skyframe_msgs::link::FlyingState;
use skyframe_sim::{Scene, SimDrone};

fn node_path() -> PathBuf {
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_default();
    home.join(".cache/skyframe/node/node_modules")
}

#[test]
fn node_bebop_takes_off_flies_and_lands_on_the_emulator() {
    let modules = node_path();
    assert!(
        modules.join("node-bebop").is_dir(),
        "node-bebop is not installed in {}: run scripts/setup.sh",
        modules.display()
    );
    let world = SimDrone::new(
        Scene::builtin("three-people").unwrap(),
        DynamicsParams::default(),
        6,
    )
    .unwrap();
    let emu = Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from([127, 0, 0, 1]),
            discovery_port: 0,
            c2d_port: 0,
            ..EmulatorOptions::default()
        },
        None,
    )
    .unwrap();
    // node-bebop announces the port it binds, so it needs a real one.
    let d2c_port = UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .unwrap()
        .port();
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/bebop/node_bebop_flight.js"
    );
    let output = Command::new("node")
        .arg(script)
        .args([
            emu.discovery_port().to_string(),
            emu.c2d_port().to_string(),
            d2c_port.to_string(),
        ])
        .env("NODE_PATH", &modules)
        .output()
        .expect("node runs");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{}", stdout.trim());
    assert!(
        output.status.success(),
        "node-bebop flight failed ({}):\n{stdout}\n{}\nemulator: {:?}",
        output.status,
        String::from_utf8_lossy(&output.stderr),
        emu.status()
    );
    let status = emu.status();
    assert!(
        status.drone.takeoffs >= 1 && status.drone.landings >= 1,
        "{status:?}"
    );
    assert!(
        status.drone.pcmds_in > 40,
        "node-bebop's 40 Hz PCMD arrived"
    );
    assert_eq!(status.drone.emergencies, 0);
    assert_eq!(
        status.drone.telemetry.map(|t| t.flying_state),
        Some(FlyingState::Landed)
    );
    emu.stop().unwrap();
}
