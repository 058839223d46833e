//! The photo comes home (issue #21): the `Bebop2` driver against the
//! emulator on loopback, over the real protocol and a real FTP server (the
//! emulator's libunftp media store), in real time.
//!
//! What each test asserts, once, never retried: a PictureV2 brings the
//! emulator's JPEG to the controller's folder byte for byte (the delay from
//! `PictureEventChanged` to the file on disk is printed, not asserted); an
//! FTP server that is down, a full store (`memoryFull`) and a file that
//! vanished each end in their own typed error with a message that says so,
//! and the link flies on (a take-off after the failure is obeyed);
//! `skyframe fetch-photos --config FILE` later downloads what the flight
//! left on the drone, fails with one clear line while the store is down,
//! and fetches nothing twice. Each wait has a generous overall limit (a
//! hang fails the test).

#![allow(clippy::disallowed_methods, clippy::unwrap_used, clippy::expect_used)] // tests, benches and examples own their files, sockets and clocks, and fail loudly

use std::io::Write;
use std::net::IpAddr;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use skyframe_bebop::driver::{Bebop2, Bebop2Config};
use skyframe_bebop::emulator_media::{MediaFault, MediaOptions};
use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions};
use skyframe_bebop::media::{MediaClient, MediaConfig, MediaError, PhotoReport, sha256_hex};
use skyframe_bebop::session::LinkState;
use skyframe_mission::DynamicsParams;
use skyframe_msgs::Tick;
use skyframe_msgs::link::{DroneCommand, DroneLink, FlyingState};
use skyframe_sim::{Scene, SimDrone};

fn emulator(fault: MediaFault, video: bool) -> Emulator {
    let mut world = SimDrone::new(
        Scene::builtin("three-people").unwrap(),
        DynamicsParams::default(),
        5,
    )
    .unwrap();
    world.set_deferred_rendering(true);
    Emulator::start(
        world,
        &EmulatorOptions {
            bind: IpAddr::from([127, 0, 0, 1]),
            discovery_port: 0,
            c2d_port: 0,
            seed: 3,
            media: Some(MediaOptions {
                fault,
                ..MediaOptions::default()
            }),
            ..EmulatorOptions::default()
        },
        video.then_some(SimDrone::set_frame_output as fn(&mut SimDrone, bool)),
    )
    .unwrap()
}

fn driver(emulator: &Emulator, photos: &Path, video: bool, download: bool) -> Bebop2 {
    Bebop2::connect(&Bebop2Config {
        address: "127.0.0.1".into(),
        discovery_port: emulator.discovery_port(),
        d2c_port: 0,
        bind_address: "127.0.0.1".into(),
        video,
        video_port: 0,
        media: MediaConfig {
            download,
            local_dir: photos.display().to_string(),
            ..MediaConfig::default()
        },
        ..Bebop2Config::default()
    })
    .unwrap()
}

/// Wait (polling the link at 30 Hz, as the loop does) until `done`.
fn until(link: &mut Bebop2, what: &str, limit_s: u64, mut done: impl FnMut(&mut Bebop2) -> bool) {
    let start = Instant::now();
    let mut index = 0;
    while !done(link) {
        assert!(
            start.elapsed() < Duration::from_secs(limit_s),
            "gave up waiting for {what}"
        );
        index += 1;
        link.poll(Tick::at_index(index)).unwrap();
        std::thread::sleep(Duration::from_millis(33));
    }
}

/// Take one photo; the driver's report of it.
fn take_photo(link: &mut Bebop2) -> PhotoReport {
    until(link, "the start-up sequence", 20, |l| l.startup_complete());
    link.send(Tick::at_index(1), DroneCommand::TakePhoto)
        .unwrap();
    let mut reports = Vec::new();
    until(link, "the photo's report", 30, |l| {
        reports.extend(l.take_photo_reports());
        !reports.is_empty()
    });
    assert_eq!(reports.len(), 1, "one photo, one report: {reports:?}");
    reports.pop().unwrap()
}

/// After a failed photo the link still flies: a take-off is obeyed.
fn assert_link_flies_on(link: &mut Bebop2, emulator: &Emulator) {
    assert_eq!(link.link_state(), LinkState::Connected);
    link.send(Tick::at_index(2), DroneCommand::TakeOff).unwrap();
    until(link, "the take-off after the failed photo", 20, |l| {
        matches!(
            l.latest_telemetry().map(|t| t.flying_state),
            Some(FlyingState::TakingOff | FlyingState::Hovering | FlyingState::Flying)
        )
    });
    assert_eq!(emulator.status().drone.takeoffs, 1);
}

#[test]
fn a_photo_comes_home_with_the_bytes_the_emulator_stored() {
    let emu = emulator(MediaFault::None, true);
    let home = tempfile::tempdir().unwrap();
    let mut link = driver(&emu, home.path(), true, true);
    // A streamed frame first: the photo is the camera's picture.
    until(&mut link, "a streamed video frame", 30, |_| {
        emu.status().video_frames_sent > 0
    });
    let report = take_photo(&mut link);
    let stored = report.result.unwrap();
    assert_eq!(stored.len(), 1);
    let photo = &stored[0];
    let status = emu.status();
    assert_eq!(status.photos_stored, vec![photo.name.clone()]);
    let on_drone = std::fs::read(status.media_folder.unwrap().join(&photo.name)).unwrap();
    let at_home = std::fs::read(home.path().join(&photo.name)).unwrap();
    assert_eq!(at_home, on_drone, "the bytes the emulator stored");
    assert_eq!(photo.bytes, on_drone.len() as u64);
    assert_eq!(photo.sha256, sha256_hex(&on_drone));
    assert_eq!(&at_home[..2], &[0xFF, 0xD8], "a JPEG");
    assert!(photo.name.starts_with("Bebop_2_") && photo.name.ends_with(".jpg"));
    println!(
        "photo {} ({} bytes) on disk {:.1} ms after PictureEventChanged",
        photo.name, photo.bytes, report.elapsed_ms
    );
}

#[test]
fn ftp_down_is_a_connect_error_and_the_link_flies_on() {
    let emu = emulator(MediaFault::FtpDown, false);
    let home = tempfile::tempdir().unwrap();
    let mut link = driver(&emu, home.path(), false, true);
    let report = take_photo(&mut link);
    let error = report.result.unwrap_err();
    assert!(matches!(error, MediaError::Connect { .. }), "{error:?}");
    assert!(
        error
            .to_string()
            .starts_with("cannot connect to the drone's media store (FTP 127.0.0.1:"),
        "{error}"
    );
    println!(
        "ftp down: {error} ({:.1} ms after the event)",
        report.elapsed_ms
    );
    assert_link_flies_on(&mut link, &emu);
}

#[test]
fn a_full_store_is_memory_full_and_the_link_flies_on() {
    let emu = emulator(MediaFault::MemoryFull, false);
    let home = tempfile::tempdir().unwrap();
    let mut link = driver(&emu, home.path(), false, true);
    let error = take_photo(&mut link).result.unwrap_err();
    assert!(matches!(error, MediaError::StoreFull), "{error:?}");
    assert!(error.to_string().contains("storage is full (memoryFull)"));
    assert_eq!(emu.status().photo_failures, 1);
    assert!(emu.status().photos_stored.is_empty());
    assert_eq!(std::fs::read_dir(home.path()).unwrap().count(), 0);
    assert_link_flies_on(&mut link, &emu);
}

#[test]
fn a_vanished_file_is_a_clear_error_and_the_link_flies_on() {
    let emu = emulator(MediaFault::FileVanishes, false);
    let home = tempfile::tempdir().unwrap();
    let mut link = driver(&emu, home.path(), false, true);
    let error = take_photo(&mut link).result.unwrap_err();
    // Listed before and after the photo: nothing new, after every try.
    assert!(
        matches!(error, MediaError::NoNewPhoto { attempts: 3, .. }),
        "{error:?}"
    );
    assert_eq!(
        error.to_string(),
        "no new photo in the drone's media folder internal_000/Bebop_2/media after 3 tries"
    );
    // A file asked for by name that is not there is its own error.
    let ftp = ([127, 0, 0, 1], emu.status().media_ftp_port.unwrap()).into();
    let client = MediaClient::new(ftp, MediaConfig::default()).unwrap();
    let missing = client.fetch(&emu.status().photos_stored[0]).unwrap_err();
    assert!(
        matches!(missing, MediaError::FileMissing { .. }),
        "{missing:?}"
    );
    assert!(
        missing.to_string().starts_with("the photo Bebop_2_"),
        "{missing}"
    );
    assert_link_flies_on(&mut link, &emu);
}

/// A `skyframe run` config for the emulator, its photos in `photos`, the
/// media store on `ftp_port`.
fn fetch_config(dir: &Path, emu: &Emulator, ftp_port: u16, photos: &Path) -> std::path::PathBuf {
    let mut table = skyframe_runtime::emulated::emulated_flight_table(
        &Scene::builtin("three-people").unwrap(),
        "127.0.0.1",
        emu.discovery_port(),
    )
    .unwrap();
    let media: toml::Table = format!(
        "ftp_port = {ftp_port}\nlocal_dir = \"{}\"\nretry_wait_ms = 100\n",
        photos.display()
    )
    .parse()
    .unwrap();
    let bebop = table["backend"]["bebop"]
        .as_table()
        .cloned()
        .unwrap_or_default();
    let mut bebop = bebop;
    bebop.insert("media".into(), toml::Value::Table(media));
    table
        .get_mut("backend")
        .unwrap()
        .as_table_mut()
        .unwrap()
        .insert("bebop".into(), toml::Value::Table(bebop));
    let path = dir.join(format!("fetch-{ftp_port}.toml"));
    std::fs::File::create(&path)
        .and_then(|mut f| f.write_all(table.to_string().as_bytes()))
        .unwrap();
    path
}

fn fetch_photos(config: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_skyframe"))
        .args(["fetch-photos", "--config"])
        .arg(config)
        .output()
        .unwrap()
}

#[test]
fn fetch_photos_gets_what_the_flight_left_on_the_drone() {
    let emu = emulator(MediaFault::None, false);
    let dir = tempfile::tempdir().unwrap();
    let home = dir.path().join("photos");
    // The flight did not download (as when the Wi-Fi was gone then).
    let mut link = driver(&emu, &home, false, false);
    until(&mut link, "the start-up sequence", 20, |l| {
        l.startup_complete()
    });
    link.send(Tick::at_index(1), DroneCommand::TakePhoto)
        .unwrap();
    until(&mut link, "the photo on the drone", 20, |_| {
        !emu.status().photos_stored.is_empty()
    });
    let name = emu.status().photos_stored[0].clone();

    // With the store unreachable: one clear line, exit 1.
    let closed = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let down = fetch_photos(&fetch_config(dir.path(), &emu, closed, &home));
    let stderr = String::from_utf8_lossy(&down.stderr);
    assert_eq!(down.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("cannot connect to the drone's media store"),
        "{stderr}"
    );

    let config = fetch_config(
        dir.path(),
        &emu,
        emu.status().media_ftp_port.unwrap(),
        &home,
    );
    let first = fetch_photos(&config);
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(
        first.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&first.stderr)
    );
    assert!(
        stdout.contains(&format!("fetched {}", home.join(&name).display())),
        "{stdout}"
    );
    assert!(stdout.contains("1 new photo(s)"), "{stdout}");
    let on_drone = std::fs::read(emu.status().media_folder.unwrap().join(&name)).unwrap();
    assert_eq!(std::fs::read(home.join(&name)).unwrap(), on_drone);
    println!("{}", stdout.trim());

    let again = fetch_photos(&config);
    let stdout = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success());
    assert!(stdout.contains("0 new photo(s)"), "nothing twice: {stdout}");
}
