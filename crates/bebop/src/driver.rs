//! `Bebop2`: the real-drone [`DroneLink`], a thin socket and thread shell
//! around the pure [`Session`].
//!
//! Contract: [`Bebop2::connect`] does the TCP handshake (§1.2), binds the
//! controller's UDP port (the configured `d2c_port`, or any free one when it
//! is 0, and announces the port it got) and starts one timer thread that owns
//! the session: it waits for a datagram until the session's next deadline,
//! feeds it in, polls, and sends what is due — so PCMD leaves at 40 Hz from
//! this thread however the loop is scheduled, always carrying the loop's
//! newest pilot command (hover when it is older than 200 ms). The thread's
//! `now` is a monotonic `Instant` since connect, the only clock read here.
//! When the link has been `Lost` for `reconnect_after_ms`, the thread redoes
//! the handshake (every `reconnect_after_ms` until it succeeds) and starts a
//! fresh session whose pilot commands are held at hover for
//! `resume_after_ms`. `send` and `poll` never block on the network: they
//! exchange values with the thread under a mutex held for microseconds.
//! With `video` on (the default in builds with the `video` feature), a
//! [`crate::video::VideoReceiver`] is bound before the handshake, its port is
//! offered as `arstream2_client_stream_port`, the session asks for
//! `VideoStreamMode(low_latency)` and `VideoEnable(1)` after its start-up
//! sequence, and `poll` returns the newest decoded frame with its capture
//! time moved onto the loop clock. With `media.download` on (the default), a
//! [`crate::media::PhotoWorker`] thread lists the drone's media folder at
//! connect and downloads each photo the drone reports taken
//! (`PictureEventChanged`) over FTP into `media.local_dir`; its outcomes
//! come from [`Bebop2::take_photo_reports`], not from `poll`, so the loop's
//! inputs stay what they were (`LinkInputs::photo` is always `None`).

use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use skyframe_msgs::Tick;
#[cfg(feature = "video")]
use skyframe_msgs::link::CameraFrame;
use skyframe_msgs::link::{DroneCommand, DroneLink, LinkInputs, PilotCommand, Telemetry};

use crate::command::Command;
use crate::event::Event;
use crate::handshake::{
    DEFAULT_D2C_PORT, DISCOVERY_PORT, HandshakeError, HandshakeReply, HandshakeRequest,
    reply_complete,
};
use crate::media::{MediaClient, MediaConfig, MediaError, PhotoReport, PhotoWorker, PictureEvents};
use crate::session::{
    LinkState, Session, SessionConfig, SessionConfigError, SessionError, SessionStats, Startup,
};

/// Where the drone is and how to talk to it (`[backend.bebop]`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bebop2Config {
    /// The drone's address (its own Wi-Fi access point: 192.168.42.1).
    pub address: String,
    /// TCP discovery port.
    pub discovery_port: u16,
    /// Local UDP port the drone sends to; 0 = any free port.
    pub d2c_port: u16,
    /// Local address the UDP socket binds.
    pub bind_address: String,
    pub handshake_timeout_ms: u64,
    /// Redo the handshake after the link has been lost this long.
    pub reconnect_after_ms: u64,
    /// Receive the camera stream (RTP H.264) and deliver decoded frames.
    pub video: bool,
    /// Local RTP port offered in the handshake; 0 = any free port.
    pub video_port: u16,
    /// Pictures more than this share concealed after packet loss are not
    /// delivered (`video::VideoReceiverConfig::max_concealed_fraction`).
    pub video_max_concealed_fraction: f32,
    /// Pictures more than this share damaged, their own concealment and
    /// what they inherit from damaged references, are not delivered
    /// (`video::VideoReceiverConfig::max_damaged_fraction`; 1 = off).
    pub video_max_damaged_fraction: f32,
    /// The stream's shortest capture-to-arrival latency, ms: every frame's
    /// capture time is taken this much before the fastest picture's arrival
    /// pattern says (`video::VideoReceiverConfig::min_latency_ms`; 0 = not
    /// known, capture times are then late by the drone's render and encode
    /// time). Measure it for the drone; the emulator's is 40–70 ms on two
    /// loaded cores (`EmulatorStatus::video_capture_to_send_min_ns`).
    pub video_min_latency_ms: u32,
    /// Session timing and failsafe thresholds.
    pub link: SessionConfig,
    /// The photos: FTP download from the drone's media store.
    pub media: MediaConfig,
}

impl Default for Bebop2Config {
    fn default() -> Self {
        Self {
            address: "192.168.42.1".into(),
            discovery_port: DISCOVERY_PORT,
            d2c_port: DEFAULT_D2C_PORT,
            bind_address: "0.0.0.0".into(),
            handshake_timeout_ms: 5000,
            reconnect_after_ms: 5000,
            video: cfg!(feature = "video"),
            video_port: crate::handshake::CLIENT_STREAM_PORT,
            // video::DEFAULT_MAX_CONCEALED_FRACTION (that module is behind
            // the `video` feature; a test keeps the two equal).
            video_max_concealed_fraction: 0.5,
            video_max_damaged_fraction: 1.0,
            video_min_latency_ms: 0,
            link: SessionConfig::default(),
            media: MediaConfig::default(),
        }
    }
}

impl Bebop2Config {
    pub fn validate(&self) -> Result<(), DriverError> {
        self.link.validate()?;
        self.media.validate()?;
        for (field, value) in [
            ("handshake_timeout_ms", self.handshake_timeout_ms),
            ("reconnect_after_ms", self.reconnect_after_ms),
        ] {
            if value == 0 {
                return Err(DriverError::Config {
                    field,
                    reason: "must be positive".into(),
                });
            }
        }
        if self.video && !cfg!(feature = "video") {
            return Err(DriverError::Config {
                field: "video",
                reason: "this build has no video (feature `video` off)".into(),
            });
        }
        for (field, value) in [
            (
                "video_max_concealed_fraction",
                self.video_max_concealed_fraction,
            ),
            (
                "video_max_damaged_fraction",
                self.video_max_damaged_fraction,
            ),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(DriverError::Config {
                    field,
                    reason: format!("{value} is not a share in [0, 1]"),
                });
            }
        }
        if self.discovery_port == 0 {
            return Err(DriverError::Config {
                field: "discovery_port",
                reason: "must be a port (1-65535)".into(),
            });
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("[backend.bebop] {field}: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("[backend.bebop] link: {0}")]
    Link(#[from] SessionConfigError),
    #[error("cannot resolve drone address {address:?}: {reason}")]
    Resolve { address: String, reason: String },
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("handshake with {address}: {source}")]
    Handshake {
        address: SocketAddr,
        #[source]
        source: HandshakeError,
    },
    #[error("handshake with {address}: no complete reply within the timeout")]
    HandshakeTimeout { address: SocketAddr },
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Media(#[from] MediaError),
    #[error("camera tilt {tilt_deg} is not finite")]
    NonFiniteTilt { tilt_deg: f32 },
    #[error("the session thread stopped: {reason}")]
    Stopped { reason: String },
    #[cfg(feature = "video")]
    #[error(transparent)]
    Video(#[from] crate::video::VideoError),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> DriverError {
    let what = what.into();
    move |source| DriverError::Io { what, source }
}

/// Resolve `address:port` to one socket address.
fn resolve(address: &str, port: u16) -> Result<SocketAddr, DriverError> {
    let error = |reason: String| DriverError::Resolve {
        address: address.to_string(),
        reason,
    };
    (address, port)
        .to_socket_addrs()
        .map_err(|e| error(e.to_string()))?
        .next()
        .ok_or_else(|| error("no address".into()))
}

/// One TCP handshake: request out, reply (up to its NUL) in.
#[expect(
    clippy::disallowed_methods,
    reason = "the Bebop driver owns the drone's link: its sockets and the wall-clock times it stamps on it"
)]
pub fn handshake(
    drone: SocketAddr,
    request: &HandshakeRequest,
    timeout: Duration,
) -> Result<HandshakeReply, DriverError> {
    let mut stream = TcpStream::connect_timeout(&drone, timeout)
        .map_err(io(format!("TCP connect to {drone}")))?;
    stream
        .set_read_timeout(Some(timeout))
        .map_err(io("TCP read timeout"))?;
    let request = request
        .to_bytes()
        .map_err(|source| DriverError::Handshake {
            address: drone,
            source,
        })?;
    stream
        .write_all(&request)
        .map_err(io(format!("handshake request to {drone}")))?;
    let mut reply = Vec::new();
    let mut chunk = [0u8; 512];
    let deadline = Instant::now() + timeout;
    while !reply_complete(&reply) {
        if Instant::now() >= deadline || reply.len() > 64 * 1024 {
            return Err(DriverError::HandshakeTimeout { address: drone });
        }
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => reply.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::Interrupted) => {}
            Err(e) => return Err(io(format!("handshake reply from {drone}"))(e)),
        }
    }
    HandshakeReply::parse(&reply).map_err(|source| DriverError::Handshake {
        address: drone,
        source,
    })
}

/// The start-up date and time in UTC (`%Y-%m-%d`, `T%H%M%S+0000`) for
/// seconds since the Unix epoch.
pub fn utc_startup(unix_s: u64) -> Startup {
    let days = unix_s / 86_400;
    let secs = unix_s % 86_400;
    // Days to the civil date (proleptic Gregorian), H. Hinnant's algorithm.
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    Startup {
        date: format!("{year:04}-{month:02}-{day:02}"),
        time: format!(
            "T{:02}{:02}{:02}+0000",
            secs / 3600,
            (secs / 60) % 60,
            secs % 60
        ),
    }
}

/// Ask for the low-latency stream, then start it (after the start-up
/// sequence on the same stop-and-wait buffer).
fn start_video(session: &mut Session, now: Duration) -> Result<(), SessionError> {
    session.send(
        now,
        Command::VideoStreamMode {
            mode: crate::command::VideoStreamMode::LowLatency,
        },
    )?;
    session.send(now, Command::VideoEnable { enable: true })
}

/// The newest values of each telemetry field and when they last arrived:
/// any field (`updated`), and the attitude, velocity and altitude each, as
/// the Bebop sends them in separate messages that a lossy link loses apart.
#[derive(Debug, Clone, Copy, Default)]
struct TelemetryState {
    sample: Telemetry,
    updated: Option<Instant>,
    attitude_updated: Option<Instant>,
    velocity_updated: Option<Instant>,
    altitude_updated: Option<Instant>,
}

impl TelemetryState {
    /// Whether the loop may be given this state: not before the drone's
    /// attitude has arrived once. Until then its yaw reads 0, a heading
    /// the pose filter takes as measured: on the emulator a take-off fix
    /// learnt the world yaw against it, the real yaw then turned the
    /// estimate 90° off, and the wall marker placed the drone 7 m to its
    /// side. (A velocity or altitude not yet come reads 0, which on the
    /// ground is what it is.)
    fn publishable(&self) -> bool {
        self.updated.is_some() && self.attitude_updated.is_some()
    }
}

/// What the loop and the timer thread exchange.
#[derive(Debug, Default)]
struct Shared {
    commands: Vec<Command>,
    pilot: Option<(PilotCommand, Instant)>,
    telemetry: TelemetryState,
    telemetry_fresh: bool,
    link: Option<LinkState>,
    link_changes: Vec<(Instant, LinkState)>,
    stats: SessionStats,
    sessions: u32,
    refused: u32,
    rtt: Option<Duration>,
    startup_complete: bool,
    stopped: Option<String>,
}

/// The Bebop 2 over its real protocol.
pub struct Bebop2 {
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    local_port: u16,
    /// Each telemetry arrival (any field, attitude, velocity, altitude) as
    /// last moved onto the loop clock: a held field keeps the time it was
    /// given, to the nanosecond, however the loop's tick jitters.
    telemetry_stamps: [Option<(Instant, u64)>; 4],
    photos: Option<PhotoWorker>,
    #[cfg(feature = "video")]
    epoch: Instant,
    #[cfg(feature = "video")]
    video: Option<crate::video::VideoReceiver>,
}

/// `arrival` on the loop clock at `tick`: moved back from the tick by its
/// age the first time it is seen, the same time after that (`stamp` keeps
/// it), and a new arrival never at or before the previous one's time.
fn stamp_on_loop_clock(
    stamp: &mut Option<(Instant, u64)>,
    arrival: Option<Instant>,
    tick: Tick,
) -> u64 {
    let Some(at) = arrival else {
        return tick.t_ns;
    };
    match *stamp {
        Some((seen, t_ns)) if seen == at => t_ns,
        previous => {
            let age_ns = u64::try_from(at.elapsed().as_nanos()).unwrap_or(u64::MAX);
            let mut t_ns = tick.t_ns.saturating_sub(age_ns);
            if let Some((_, previous_ns)) = previous {
                t_ns = t_ns.max(previous_ns.saturating_add(1));
            }
            *stamp = Some((at, t_ns));
            t_ns
        }
    }
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic in the other holder cannot leave `Shared` half-written in a
    // way that matters (plain values), so a poisoned lock is still usable.
    shared
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Bebop2 {
    /// Connect with the wall-clock date and time for the start-up sequence.
    #[expect(
        clippy::disallowed_methods,
        reason = "the Bebop driver owns the drone's link: its sockets and the wall-clock times it stamps on it"
    )]
    pub fn connect(config: &Bebop2Config) -> Result<Self, DriverError> {
        let unix_s = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        Self::connect_with(config, utc_startup(unix_s))
    }

    /// Connect, sending `startup` as the drone's date and time.
    #[expect(
        clippy::disallowed_methods,
        reason = "the Bebop driver owns the drone's link: its sockets and the wall-clock times it stamps on it"
    )]
    pub fn connect_with(config: &Bebop2Config, startup: Startup) -> Result<Self, DriverError> {
        config.validate()?;
        let drone_ip: IpAddr = resolve(&config.address, config.discovery_port)?.ip();
        let discovery = SocketAddr::new(drone_ip, config.discovery_port);
        let bind = resolve(&config.bind_address, config.d2c_port)?;
        let socket = UdpSocket::bind(bind).map_err(io(format!("bind UDP {bind}")))?;
        let local_port = socket.local_addr().map_err(io("UDP local address"))?.port();
        let epoch = Instant::now();
        // Open the video socket before the drone can start streaming, so
        // the first SPS/PPS are not missed (doc §4.1).
        #[cfg(feature = "video")]
        let video = if config.video {
            let now_ns: crate::video::NowNs =
                Arc::new(move || u64::try_from(epoch.elapsed().as_nanos()).unwrap_or(u64::MAX));
            Some(crate::video::VideoReceiver::spawn(
                crate::video::VideoReceiverConfig {
                    bind: bind.ip(),
                    port: config.video_port,
                    max_concealed_fraction: config.video_max_concealed_fraction,
                    max_damaged_fraction: config.video_max_damaged_fraction,
                    min_latency_ms: config.video_min_latency_ms,
                    ..crate::video::VideoReceiverConfig::default()
                },
                now_ns,
            )?)
        } else {
            None
        };
        #[cfg(feature = "video")]
        let stream_port = video.as_ref().map(|v| v.local_addr().port());
        #[cfg(not(feature = "video"))]
        let stream_port = None;
        let request = HandshakeRequest::skyframe(local_port, stream_port);
        let timeout = Duration::from_millis(config.handshake_timeout_ms);
        let reply = handshake(discovery, &request, timeout)?;
        let photos = if config.media.download {
            let ftp = SocketAddr::new(drone_ip, config.media.port(reply.user_port));
            let dir = match config.media.local_dir.as_str() {
                "" => PathBuf::from("photos"),
                dir => PathBuf::from(dir),
            };
            let client = MediaClient::new(ftp, config.media.clone())?;
            Some(PhotoWorker::spawn(client, dir).map_err(io("spawn the photo thread"))?)
        } else {
            None
        };
        let mut session = Session::new(&config.link, &startup, epoch.elapsed())?;
        if stream_port.is_some() {
            start_video(&mut session, epoch.elapsed())?;
        }
        let shared = Arc::new(Mutex::new(Shared {
            sessions: 1,
            ..Shared::default()
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let mut timer = Timer {
            config: config.clone(),
            startup,
            socket,
            drone: SocketAddr::new(drone_ip, reply.c2d_port),
            discovery,
            request,
            epoch,
            session,
            shared: Arc::clone(&shared),
            stop: Arc::clone(&stop),
            reconnect: None,
            next_reconnect: None,
            photos: photos.as_ref().and_then(PhotoWorker::events),
        };
        let thread = std::thread::Builder::new()
            .name("bebop-session".into())
            .spawn(move || timer.run())
            .map_err(io("spawn the session thread"))?;
        Ok(Self {
            shared,
            stop,
            thread: Some(thread),
            local_port,
            telemetry_stamps: [None; 4],
            photos,
            #[cfg(feature = "video")]
            epoch,
            #[cfg(feature = "video")]
            video,
        })
    }

    /// The video receiver's counters and latency summaries, when video is on.
    #[cfg(feature = "video")]
    pub fn video_stats(&self) -> Option<crate::video::VideoStats> {
        self.video.as_ref().map(|v| v.stats())
    }

    /// The UDP port the drone sends to.
    pub fn local_port(&self) -> u16 {
        self.local_port
    }

    /// The watchdog's verdict now.
    pub fn link_state(&self) -> LinkState {
        lock(&self.shared).link.unwrap_or(LinkState::Connected)
    }

    /// Every link state change so far, with the instant the thread saw it.
    pub fn link_changes(&self) -> Vec<(Instant, LinkState)> {
        lock(&self.shared).link_changes.clone()
    }

    pub fn stats(&self) -> SessionStats {
        lock(&self.shared).stats
    }

    /// Sessions started (1 + successful reconnections).
    pub fn sessions(&self) -> u32 {
        lock(&self.shared).sessions
    }

    /// Commands the session refused (take-off on a critical battery).
    pub fn refused_commands(&self) -> u32 {
        lock(&self.shared).refused
    }

    pub fn rtt(&self) -> Option<Duration> {
        lock(&self.shared).rtt
    }

    /// AllSettingsChanged and AllStatesChanged arrived on this session.
    pub fn startup_complete(&self) -> bool {
        lock(&self.shared).startup_complete
    }

    /// What became of the photos the drone reported since the last call
    /// (downloaded, or why not); empty with `media.download` off.
    pub fn take_photo_reports(&self) -> Vec<PhotoReport> {
        self.photos
            .as_ref()
            .map(PhotoWorker::take_reports)
            .unwrap_or_default()
    }

    /// Wait for the photo downloads under way (bounded by their timeouts
    /// and tries) and stop the photo thread; the reports not yet taken.
    pub fn finish_photos(&mut self) -> Vec<PhotoReport> {
        self.photos
            .take()
            .map(PhotoWorker::finish)
            .unwrap_or_default()
    }

    /// The newest telemetry values, whether or not `poll` returned them.
    pub fn latest_telemetry(&self) -> Option<Telemetry> {
        let shared = lock(&self.shared);
        shared.telemetry.updated.map(|_| shared.telemetry.sample)
    }

    fn push(&self, command: Command) -> Result<(), DriverError> {
        let mut shared = lock(&self.shared);
        if let Some(reason) = &shared.stopped {
            return Err(DriverError::Stopped {
                reason: reason.clone(),
            });
        }
        shared.commands.push(command);
        Ok(())
    }
}

impl Drop for Bebop2 {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

impl DroneLink for Bebop2 {
    type Error = DriverError;

    #[expect(
        clippy::disallowed_methods,
        reason = "the Bebop driver owns the drone's link: its sockets and the wall-clock times it stamps on it"
    )]
    fn send(&mut self, _tick: Tick, command: DroneCommand) -> Result<(), DriverError> {
        match command {
            DroneCommand::TakeOff => self.push(Command::TakeOff),
            DroneCommand::Land => self.push(Command::Landing),
            DroneCommand::Emergency => self.push(Command::Emergency),
            DroneCommand::TakePhoto => self.push(Command::TakePictureV2),
            DroneCommand::CameraTilt { tilt_deg } => {
                if !tilt_deg.is_finite() {
                    return Err(DriverError::NonFiniteTilt { tilt_deg });
                }
                self.push(Command::CameraOrientationV2 {
                    tilt_deg,
                    pan_deg: 0.0,
                })
            }
            DroneCommand::Pilot(pilot) => {
                let mut shared = lock(&self.shared);
                if let Some(reason) = &shared.stopped {
                    return Err(DriverError::Stopped {
                        reason: reason.clone(),
                    });
                }
                shared.pilot = Some((pilot, Instant::now()));
                Ok(())
            }
        }
    }

    fn poll(&mut self, tick: Tick) -> Result<LinkInputs, DriverError> {
        let mut shared = lock(&self.shared);
        if let Some(reason) = &shared.stopped {
            return Err(DriverError::Stopped {
                reason: reason.clone(),
            });
        }
        let telemetry = if shared.telemetry_fresh && shared.telemetry.publishable() {
            shared.telemetry_fresh = false;
            let state = shared.telemetry;
            // A field that never arrived is as old as the newest one.
            let arrivals = [
                state.updated,
                state.attitude_updated.or(state.updated),
                state.velocity_updated.or(state.updated),
                state.altitude_updated.or(state.updated),
            ];
            let [t_ns, attitude_t_ns, velocity_t_ns, altitude_t_ns] = std::array::from_fn(|i| {
                stamp_on_loop_clock(&mut self.telemetry_stamps[i], arrivals[i], tick)
            });
            Some(Telemetry {
                t_ns,
                attitude_t_ns: attitude_t_ns.min(t_ns),
                velocity_t_ns: velocity_t_ns.min(t_ns),
                altitude_t_ns: altitude_t_ns.min(t_ns),
                ..state.sample
            })
        } else {
            None
        };
        drop(shared);
        #[cfg(feature = "video")]
        let frame = self.video.as_ref().and_then(|v| v.latest()).map(|frame| {
            // Capture time on the driver's clock, moved onto the loop's.
            let now_ns = u64::try_from(self.epoch.elapsed().as_nanos()).unwrap_or(u64::MAX);
            let age_ns = now_ns.saturating_sub(frame.t_ns);
            CameraFrame {
                t_ns: tick.t_ns.saturating_sub(age_ns),
                ..frame
            }
        });
        #[cfg(not(feature = "video"))]
        let frame = None;
        Ok(LinkInputs {
            telemetry,
            frame,
            photo: None,
        })
    }
}

/// The timer thread's state.
struct Timer {
    config: Bebop2Config,
    startup: Startup,
    socket: UdpSocket,
    drone: SocketAddr,
    discovery: SocketAddr,
    request: HandshakeRequest,
    epoch: Instant,
    session: Session,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    reconnect: Option<JoinHandle<Result<HandshakeReply, DriverError>>>,
    next_reconnect: Option<Duration>,
    /// The photo thread's inbox (never blocks).
    photos: Option<PictureEvents>,
}

/// Longest wait for a datagram, so `stop` is seen promptly.
const MAX_WAIT: Duration = Duration::from_millis(25);

impl Timer {
    fn run(&mut self) {
        if let Err(error) = self.run_inner() {
            tracing::error!(%error, "bebop session thread stopped");
            lock(&self.shared).stopped = Some(error.to_string());
        }
    }

    fn now(&self) -> Duration {
        self.epoch.elapsed()
    }

    fn run_inner(&mut self) -> Result<(), DriverError> {
        let mut buf = vec![0u8; 65_536];
        while !self.stop.load(Ordering::Relaxed) {
            let now = self.now();
            let wait = self
                .session
                .next_deadline()
                .saturating_sub(now)
                .clamp(Duration::from_micros(200), MAX_WAIT);
            self.socket
                .set_read_timeout(Some(wait))
                .map_err(io("UDP read timeout"))?;
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) if from.ip() == self.drone.ip() => {
                    let now = self.now();
                    self.session.on_datagram(now, &buf[..n]);
                }
                Ok(_) => {}
                Err(e) if is_quiet_udp_receive(&e) => {}
                Err(e) => return Err(io("UDP receive")(e)),
            }
            self.exchange();
            let now = self.now();
            for datagram in self.session.poll(now) {
                if let Err(e) = self.socket.send_to(&datagram, self.drone) {
                    // The Wi-Fi may be gone for a moment; the watchdog, not
                    // a send error, decides about the link.
                    tracing::debug!(error = %e, "UDP send failed");
                }
            }
            self.publish();
            self.reconnect_if_lost()?;
        }
        Ok(())
    }

    /// Move the loop's commands into the session.
    fn exchange(&mut self) {
        let (commands, pilot) = {
            let mut shared = lock(&self.shared);
            (std::mem::take(&mut shared.commands), shared.pilot)
        };
        let now = self.now();
        let mut refused = 0;
        if let Some((pilot, at)) = pilot {
            self.session
                .set_pilot(at.saturating_duration_since(self.epoch), pilot);
        }
        for command in commands {
            match self.session.send(now, command) {
                Ok(()) => {}
                Err(SessionError::TakeOffRefused) => refused += 1,
                Err(error) => tracing::warn!(%error, "command not sent"),
            }
        }
        lock(&self.shared).refused += refused;
    }

    fn publish(&mut self) {
        let events = self.session.take_events();
        let changes = self.session.take_link_changes();
        let mut shared = lock(&self.shared);
        for (at, event) in events {
            let at = self.epoch + at;
            let state = &mut shared.telemetry;
            let t = &mut state.sample;
            let updated = match event {
                Event::FlyingStateChanged { state } => {
                    t.flying_state = state;
                    true
                }
                Event::AttitudeChanged {
                    roll_rad,
                    pitch_rad,
                    yaw_rad,
                } => {
                    t.roll_rad = roll_rad;
                    t.pitch_rad = pitch_rad;
                    // The drone's yaw is clockwise (NED); the world's is not.
                    t.yaw_rad = -yaw_rad;
                    state.attitude_updated = Some(at);
                    true
                }
                Event::SpeedChanged {
                    speed_north_m_s,
                    speed_east_m_s,
                    speed_down_m_s,
                } => {
                    t.velocity_world_m_s = [speed_north_m_s, -speed_east_m_s, -speed_down_m_s];
                    state.velocity_updated = Some(at);
                    true
                }
                Event::AltitudeChanged { altitude_m } => {
                    t.altitude_m = altitude_m as f32;
                    state.altitude_updated = Some(at);
                    true
                }
                Event::CameraOrientationV2 { tilt_deg, .. } => {
                    t.camera_tilt_deg = tilt_deg;
                    true
                }
                Event::BatteryStateChanged { percent } => {
                    t.battery_pct = percent;
                    true
                }
                Event::PictureEventChanged { event, error } => {
                    if let Some(photos) = &self.photos {
                        photos.report(at, event, error);
                    }
                    false
                }
                _ => false,
            };
            if updated {
                shared.telemetry.updated = Some(at);
                shared.telemetry_fresh = true;
            }
        }
        for (at, state) in changes {
            shared.link_changes.push((self.epoch + at, state));
        }
        shared.link = Some(self.session.link_state());
        shared.stats = self.session.stats();
        shared.rtt = self.session.rtt();
        shared.startup_complete = self.session.startup_complete();
    }

    #[expect(
        clippy::disallowed_methods,
        reason = "the Bebop driver owns the drone's link: its sockets and the wall-clock times it stamps on it"
    )]
    fn reconnect_if_lost(&mut self) -> Result<(), DriverError> {
        let now = self.now();
        if let Some(attempt) = &self.reconnect
            && attempt.is_finished()
            && let Some(attempt) = self.reconnect.take()
        {
            match attempt.join() {
                Ok(Ok(reply)) => {
                    tracing::info!(c2d_port = reply.c2d_port, "bebop reconnected");
                    let pilot_hold = now + Duration::from_millis(self.config.link.resume_after_ms);
                    self.session = Session::new(&self.config.link, &self.startup, now)?;
                    self.session.hold_pilot_until(pilot_hold);
                    if self.request.stream_port.is_some() {
                        start_video(&mut self.session, now)?;
                    }
                    self.drone = SocketAddr::new(self.drone.ip(), reply.c2d_port);
                    let mut shared = lock(&self.shared);
                    shared.sessions += 1;
                    shared
                        .link_changes
                        .push((Instant::now(), LinkState::Connected));
                }
                Ok(Err(error)) => tracing::warn!(%error, "bebop reconnection failed"),
                Err(_) => tracing::warn!("bebop reconnection thread panicked"),
            }
        }
        let silent = now.saturating_sub(self.session.last_rx());
        let lost_long = self.session.link_state() == LinkState::Lost
            && silent >= Duration::from_millis(self.config.reconnect_after_ms);
        if !lost_long {
            self.next_reconnect = None;
            return Ok(());
        }
        let due = *self.next_reconnect.get_or_insert(now);
        if self.reconnect.is_none() && now >= due {
            self.next_reconnect = Some(now + Duration::from_millis(self.config.reconnect_after_ms));
            let (discovery, request) = (self.discovery, self.request.clone());
            let timeout = Duration::from_millis(self.config.handshake_timeout_ms);
            self.reconnect = Some(
                std::thread::Builder::new()
                    .name("bebop-reconnect".into())
                    .spawn(move || handshake(discovery, &request, timeout))
                    .map_err(io("spawn the reconnection thread"))?,
            );
        }
        Ok(())
    }
}

/// A UDP receive error that only means "nothing to read now": a timeout, a
/// signal, or an ICMP port-unreachable left by an earlier send (the peer
/// was not up yet). Both ends of the protocol wait on through these.
pub(crate) fn is_quiet_udp_receive(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock
            | std::io::ErrorKind::TimedOut
            | std::io::ErrorKind::Interrupted
            | std::io::ErrorKind::ConnectionRefused
    )
}
#[cfg(test)]
mod tests {
    use super::*;

    /// The loop gets no telemetry before the drone's attitude came: its
    /// yaw would read a heading of 0.
    #[test]
    #[expect(
        clippy::disallowed_methods,
        reason = "an arrival time, as the driver's receive thread stamps one"
    )]
    fn telemetry_waits_for_the_attitude() {
        let now = Instant::now();
        let battery_only = TelemetryState {
            updated: Some(now),
            ..TelemetryState::default()
        };
        assert!(!battery_only.publishable());
        let with_attitude = TelemetryState {
            attitude_updated: Some(now),
            ..battery_only
        };
        assert!(with_attitude.publishable());
        assert!(!TelemetryState::default().publishable());
    }

    #[test]
    fn utc_startup_formats_known_dates() {
        assert_eq!(
            utc_startup(0),
            Startup {
                date: "1970-01-01".into(),
                time: "T000000+0000".into()
            }
        );
        // 2024-02-29 12:34:56 UTC (a leap day).
        assert_eq!(
            utc_startup(1_709_210_096),
            Startup {
                date: "2024-02-29".into(),
                time: "T123456+0000".into()
            }
        );
        // 2000-03-01 00:00:00 UTC, right after a century leap day.
        assert_eq!(utc_startup(951_868_800).date, "2000-03-01");
    }

    #[test]
    fn config_defaults_are_the_real_drone_and_validate() {
        let config = Bebop2Config::default();
        assert_eq!(config.address, "192.168.42.1");
        assert_eq!(config.discovery_port, 44444);
        assert_eq!(config.d2c_port, 43210);
        assert!(config.validate().is_ok());
        #[cfg(feature = "video")]
        assert_eq!(
            config.video_max_concealed_fraction,
            crate::video::DEFAULT_MAX_CONCEALED_FRACTION
        );
        let bad_share = Bebop2Config {
            video_max_damaged_fraction: 1.5,
            ..config.clone()
        };
        assert!(matches!(
            bad_share.validate(),
            Err(DriverError::Config {
                field: "video_max_damaged_fraction",
                ..
            })
        ));
        let bad = Bebop2Config {
            reconnect_after_ms: 0,
            ..config
        };
        assert!(matches!(
            bad.validate(),
            Err(DriverError::Config {
                field: "reconnect_after_ms",
                ..
            })
        ));
    }
}
