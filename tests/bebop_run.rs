//! `skyframe run` on the Bebop backend against the emulator, on loopback:
//! the whole daemon (loop, mission, perception and slam-lite nodes on the
//! decoded video, the Bebop 2 driver) flies the emulated drone over the
//! real protocol, and the flight must end with the drone on the ground and
//! no Emergency — also with 20 % packet loss and across a link cut.
//!
//! The two flights run one after the other (they share the machine's
//! cores with the video encoder, the decoder and the nodes).

use std::io::Write;
use std::net::IpAddr;
use std::process::{Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions, EmulatorStatus};
use skyframe_bebop::faults::Faults;
use skyframe_msgs::link::FlyingState;
use skyframe_sim::{DynamicsParams, Scene, SimDrone};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Fly `skyframe run` against an emulator with `faults`; the emulator's
/// status once the daemon exited, and the daemon's stdout.
fn fly(name: &str, faults: Faults) -> (EmulatorStatus, String) {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let world = SimDrone::new(
        Scene::builtin("three-people").unwrap(),
        DynamicsParams::default(),
        2,
    )
    .unwrap();
    let emu = Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from([127, 0, 0, 1]),
            discovery_port: 0,
            c2d_port: 0,
            faults,
            seed: 4,
            ..EmulatorOptions::default()
        },
        Some(SimDrone::set_frame_output),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bebop.toml");
    let text = format!(
        r#"
[runtime]
instance = "bebop-{name}-{pid}"
stop_grace_s = 20.0
[backend]
kind = "bebop"
scene = "three-people"
max_mission_s = 40.0
[backend.bebop]
address = "127.0.0.1"
discovery_port = {port}
d2c_port = 0
bind_address = "127.0.0.1"
video_port = 0
[perception]
enabled = true
detector = "cascade"
path = "/usr/share/opencv4/haarcascades/haarcascade_fullbody.xml"
[slam]
enabled = true
"#,
        pid = std::process::id(),
        port = emu.discovery_port()
    );
    std::fs::File::create(&config)
        .and_then(|mut f| f.write_all(text.as_bytes()))
        .unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(["run", "--config"])
        .arg(&config)
        .args(["--max-ticks", "2700"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let limit = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > limit {
            let _ = child.kill();
            panic!("skyframe run did not finish");
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let mut stdout = String::new();
    if let Some(mut out) = child.stdout.take() {
        use std::io::Read;
        let _ = out.read_to_string(&mut stdout);
    }
    assert!(status.success(), "skyframe run failed: {status}\n{stdout}");
    // Let the last telemetry sample reach the status.
    std::thread::sleep(Duration::from_millis(500));
    let status = emu.status();
    emu.stop().unwrap();
    (status, stdout)
}

fn assert_ended_safely(status: &EmulatorStatus, stdout: &str) {
    let drone = &status.drone;
    println!("{}", stdout.trim());
    println!(
        "emulator: take-offs {}, landings {}, PCMDs {}, video frames {}, dropped datagrams {}",
        drone.takeoffs,
        drone.landings,
        drone.pcmds_in,
        status.video_frames_sent,
        status.datagrams_dropped
    );
    assert!(drone.takeoffs >= 1, "the daemon took off: {status:?}");
    assert!(drone.landings >= 1, "the daemon landed: {status:?}");
    assert_eq!(
        drone.telemetry.map(|t| t.flying_state),
        Some(FlyingState::Landed),
        "{status:?}"
    );
    assert_eq!(drone.emergencies, 0);
    assert!(status.video_frames_sent > 0, "the nodes had video");
    assert!(
        stdout.contains("final phase Done"),
        "the mission saw the landing: {stdout}"
    );
}

#[test]
fn skyframe_run_flies_the_emulator_and_lands_also_with_loss() {
    let (status, stdout) = fly("clean", Faults::default());
    assert_ended_safely(&status, &stdout);
    let (status, stdout) = fly(
        "lossy",
        Faults {
            loss_pct: 20.0,
            ..Faults::default()
        },
    );
    assert_ended_safely(&status, &stdout);
    assert!(status.datagrams_dropped > 0);
}

#[test]
fn skyframe_run_ends_safely_across_a_link_cut() {
    let (status, stdout) = fly(
        "cut",
        Faults {
            // During the climb: the mission is airborne from about 1 s.
            cut_at_s: Some(2.0),
            cut_for_s: Some(6.0),
            ..Faults::default()
        },
    );
    assert_ended_safely(&status, &stdout);
    assert!(
        status.drone.airborne_hover_holds >= 1,
        "the drone hovered on its own during the cut: {status:?}"
    );
    // A cut while the mission lands: the drone's Landed event is given up
    // during the outage; the driver asks AllStates again when it is back.
    let (status, stdout) = fly(
        "cut-landing",
        Faults {
            cut_at_s: Some(4.5),
            cut_for_s: Some(6.0),
            ..Faults::default()
        },
    );
    assert_ended_safely(&status, &stdout);
}
