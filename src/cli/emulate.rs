//! `skyframe emulate [--bind 127.0.0.1] [--scene NAME] [--loss-pct P]
//! [--delay-ms D] [--duplicate-pct P] [--reorder-pct P] [--cut-at-s T]
//! [--cut-for-s D] [--seed N] [--no-video] [--video-frame-interval-ms MS]
//! [--idr-interval-frames N] [--exact-telemetry] [--duration-s S]
//! [--write-config FILE] [--ftp-port P] [--media-dir DIR] [--media-fault F]
//! [--no-media]`: a Bebop 2 emulator, and the config that flies it.
//!
//! Serves the drone side of the real protocol (TCP 44444 handshake, UDP
//! 54321, RTP H.264 video to the controller's stream port) for the
//! simulator's `SimDrone` in the scene, in real time, with the injected
//! faults and the scene's telemetry errors (by default a Bebop 2's indoors,
//! `skyframe_sim::telemetry`; none with `--exact-telemetry`); any Bebop 2 client (skyframe's driver, pyparrot,
//! node-bebop) can connect. Each PictureV2 stores the newest streamed frame
//! as a JPEG in the media folder (`--media-dir`, else a fresh temp folder),
//! served over anonymous FTP on `--ftp-port` (0: any free port), the port
//! the handshake reply names as `c2d_user_port`; `--media-fault` injects a
//! full store, a vanished file or a dead FTP server.
//! Prints one status line a second on stderr; runs until killed,
//! or for `--duration-s`. The protocol and the failsafe behaviour are in
//! docs/bebop.md.

use std::net::IpAddr;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use skyframe_bebop::emulator::{DroneConfig, DroneConfigError};
use skyframe_bebop::emulator_media::{MediaFault, MediaOptions};
use skyframe_bebop::emulator_server::{Emulator, EmulatorOptions};
use skyframe_bebop::faults::LinkFaults;
use skyframe_bebop::handshake::{DEFAULT_C2D_PORT, DISCOVERY_PORT};
use skyframe_mission::DynamicsParams;
use skyframe_runtime::emulated::emulated_flight_table;
use skyframe_sim::telemetry::TelemetryErrors;
use skyframe_sim::{Scene, SimDrone};

#[derive(Debug, Args)]
pub struct EmulateArgs {
    /// Address to serve on (keep 127.0.0.1 unless a real client elsewhere needs it).
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// A built-in scene name or a scene TOML file.
    #[arg(long, default_value = "three-people")]
    scene: String,
    /// TCP discovery port (0: any free port, printed at start).
    #[arg(long, default_value_t = DISCOVERY_PORT)]
    discovery_port: u16,
    /// The drone's UDP port announced in the handshake (0: any free port).
    #[arg(long, default_value_t = DEFAULT_C2D_PORT)]
    c2d_port: u16,
    /// Chance that a datagram is lost, % (each direction, video too).
    #[arg(long, default_value_t = 0.0)]
    loss_pct: f64,
    /// Added one-way delay of the control link, ms.
    #[arg(long, default_value_t = 0)]
    delay_ms: u64,
    /// Chance that a control datagram arrives twice, %.
    #[arg(long, default_value_t = 0.0)]
    duplicate_pct: f64,
    /// Chance that a control datagram is held back by --reorder-extra-ms, %.
    #[arg(long, default_value_t = 0.0)]
    reorder_pct: f64,
    #[arg(long, default_value_t = 30)]
    reorder_extra_ms: u64,
    /// Cut the link (nothing passes, no handshake) at this time, s after start.
    #[arg(long)]
    cut_at_s: Option<f64>,
    /// Length of the cut, s (default: for good).
    #[arg(long, requires = "cut_at_s")]
    cut_for_s: Option<f64>,
    /// Seeds the fault draws, the telemetry errors and the simulator's sensor noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Do not stream video.
    #[arg(long)]
    no_video: bool,
    /// Stream at most one frame per this interval, ms (default 0: every
    /// camera frame, 30 fps; 66: 15 fps; at most 60000).
    #[arg(long)]
    video_frame_interval_ms: Option<u64>,
    /// An IDR picture (with SPS and PPS) every this many streamed frames
    /// (default 30; at least 1).
    #[arg(long)]
    idr_interval_frames: Option<u32>,
    /// Send the simulator's exact telemetry (no velocity, altitude or
    /// attitude errors, no yaw offset).
    #[arg(long)]
    exact_telemetry: bool,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Write the `skyframe run --config` file that flies this emulator as a real drone:
    /// the scene's room (take-off spot, reference, box, marker map), this address and
    /// port, the perception and slam-lite nodes on the video.
    #[arg(long, value_name = "FILE")]
    write_config: Option<std::path::PathBuf>,
    /// The media store's FTP port (0: any free port; announced in the handshake).
    #[arg(long, default_value_t = 0)]
    ftp_port: u16,
    /// The FTP root of the media store (default: a fresh folder under the temp dir).
    #[arg(long)]
    media_dir: Option<std::path::PathBuf>,
    /// A media-store fault: none, memory-full, file-vanishes, ftp-down.
    #[arg(long, default_value = "none", value_parser = parse_media_fault)]
    media_fault: MediaFault,
    /// No media store: photos are reported taken and stored nowhere.
    #[arg(long)]
    no_media: bool,
}

fn parse_media_fault(text: &str) -> Result<MediaFault, String> {
    match text {
        "none" => Ok(MediaFault::None),
        "memory-full" => Ok(MediaFault::MemoryFull),
        "file-vanishes" => Ok(MediaFault::FileVanishes),
        "ftp-down" => Ok(MediaFault::FtpDown),
        other => Err(format!(
            "{other:?} is not a media fault (none, memory-full, file-vanishes, ftp-down)"
        )),
    }
}

/// The drone's settings from the flags, checked (an error names the flag).
fn drone_config(args: &EmulateArgs) -> Result<DroneConfig> {
    let defaults = DroneConfig::default();
    let drone = DroneConfig {
        video_frame_interval_ms: args
            .video_frame_interval_ms
            .unwrap_or(defaults.video_frame_interval_ms),
        video_idr_interval_frames: args
            .idr_interval_frames
            .unwrap_or(defaults.video_idr_interval_frames),
        ..defaults
    };
    if let Err(error) = drone.validate() {
        let flag = match error {
            DroneConfigError::FrameInterval { .. } => "--video-frame-interval-ms",
            DroneConfigError::IdrInterval => "--idr-interval-frames",
        };
        return Err(anyhow::Error::new(error).context(flag));
    }
    Ok(drone)
}

/// The world the drone flies: the scene, with exact telemetry on
/// `--exact-telemetry`.
fn world_scene(args: &EmulateArgs) -> Result<Scene> {
    let mut scene = skyframe_runtime::config::load_scene(&args.scene)
        .map_err(anyhow::Error::msg)
        .with_context(|| format!("--scene {:?}", args.scene))?;
    if args.exact_telemetry {
        scene.noise.telemetry = TelemetryErrors::EXACT;
    }
    Ok(scene)
}

pub fn run(args: EmulateArgs) -> Result<()> {
    let scene = world_scene(&args)?;
    let scene_for_config = scene.clone();
    let mut world = SimDrone::new(scene, DynamicsParams::default(), args.seed)
        .context("cannot build the simulated drone")?;
    // Frames are rendered on the video thread: rendering on the radio
    // thread held the telemetry and the commands back 40-70 ms a frame.
    world.set_deferred_rendering(true);
    let faults = LinkFaults {
        loss_pct: args.loss_pct,
        delay_ms: args.delay_ms,
        duplicate_pct: args.duplicate_pct,
        reorder_pct: args.reorder_pct,
        reorder_extra_ms: args.reorder_extra_ms,
        cut_at_s: args.cut_at_s,
        cut_for_s: args.cut_for_s,
    };
    let duration = match args.duration_s {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(s) => bail!("--duration-s {s}: must be a positive number of seconds"),
        None => None,
    };
    let options = EmulatorOptions {
        bind: args.bind,
        discovery_port: args.discovery_port,
        c2d_port: args.c2d_port,
        drone: drone_config(&args)?,
        faults,
        seed: args.seed,
        media: (!args.no_media).then(|| MediaOptions {
            root: args.media_dir.clone(),
            ftp_port: args.ftp_port,
            fault: args.media_fault,
        }),
    };
    let camera = (!args.no_video).then_some(SimDrone::set_frame_output as fn(&mut SimDrone, bool));
    let emulator = Emulator::start(world, &options, camera).context("cannot start the emulator")?;
    eprintln!(
        "emulating a Bebop 2 on {}: TCP {} (handshake), UDP {} (commands), video {}",
        args.bind,
        emulator.discovery_port(),
        emulator.c2d_port(),
        if args.no_video { "off" } else { "on request" }
    );
    let status = emulator.status();
    if let (Some(port), Some(folder)) = (status.media_ftp_port, &status.media_folder) {
        eprintln!(
            "photos: FTP {}:{port} (anonymous), stored in {}",
            args.bind,
            folder.display()
        );
    }
    if let Some(path) = &args.write_config {
        // A client on this machine reaches a wildcard bind on loopback.
        let address = if args.bind.is_unspecified() {
            "127.0.0.1".to_string()
        } else {
            args.bind.to_string()
        };
        let table = emulated_flight_table(&scene_for_config, &address, emulator.discovery_port())
            .with_context(|| format!("--write-config {}", path.display()))?;
        let text = format!(
            "# `skyframe run --config {}` flies the emulator of `skyframe emulate --scene {}`\n\
             # on {address}:{} as a real Bebop 2: the room as a user would write it for a real\n\
             # flight (docs/runtime.md, \"The mission file\"); every other key takes its default.\n\n{table}",
            path.display(),
            args.scene,
            emulator.discovery_port(),
        );
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
        eprintln!(
            "wrote {}: fly it with `skyframe run --config {}`",
            path.display(),
            path.display()
        );
    }
    let start = Instant::now();
    while emulator.running() && duration.is_none_or(|d| start.elapsed() < d) {
        std::thread::sleep(Duration::from_secs(1));
        let status = emulator.status();
        let drone = status.drone;
        let (state, altitude_m, battery_pct) = drone
            .telemetry
            .map(|t| (format!("{:?}", t.flying_state), t.altitude_m, t.battery_pct))
            .unwrap_or_else(|| ("-".into(), 0.0, 100));
        eprintln!(
            "t={:6.1}s {state:<9} alt={altitude_m:4.2}m battery={battery_pct:3}% controller={} pcmd={} hover-on-own={} cut={} video-frames={} dropped={}",
            drone.t.as_secs_f64(),
            status
                .controller
                .map_or_else(|| "none".to_string(), |c| c.to_string()),
            drone.pcmds_in,
            drone.holding_hover,
            status.cut_active,
            status.video_frames_sent,
            status.datagrams_dropped,
        );
    }
    emulator.stop().context("the emulator stopped")
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: EmulateArgs,
    }

    fn config(flags: &[&str]) -> Result<DroneConfig> {
        let cli = Cli::try_parse_from(std::iter::once("emulate").chain(flags.iter().copied()))?;
        drone_config(&cli.args)
    }

    #[test]
    fn the_video_flags_reach_the_drone_and_exact_telemetry_the_world() {
        let defaults = DroneConfig::default();
        assert_eq!(config(&[]).unwrap(), defaults);
        let set = config(&[
            "--video-frame-interval-ms",
            "66",
            "--idr-interval-frames",
            "5",
            "--exact-telemetry",
        ])
        .unwrap();
        assert_eq!(set.video_frame_interval_ms, 66);
        assert_eq!(set.video_idr_interval_frames, 5);
        let scene = |flags: &[&str]| {
            let cli = Cli::try_parse_from(std::iter::once("emulate").chain(flags.iter().copied()))
                .unwrap();
            world_scene(&cli.args).unwrap()
        };
        assert_eq!(
            scene(&["--exact-telemetry"]).noise.telemetry_errors(),
            TelemetryErrors::EXACT
        );
        assert_eq!(
            scene(&[]).noise.telemetry_errors(),
            TelemetryErrors::default()
        );
    }

    #[test]
    fn bad_video_flags_are_refused_with_the_flags_name() {
        for (flags, flag) in [
            (["--idr-interval-frames", "0"], "--idr-interval-frames"),
            (
                ["--video-frame-interval-ms", "60001"],
                "--video-frame-interval-ms",
            ),
        ] {
            let error = format!("{:#}", config(&flags).unwrap_err());
            assert!(error.starts_with(flag), "{error}");
        }
        assert!(config(&["--idr-interval-frames", "-1"]).is_err());
    }
}
