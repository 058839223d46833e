//! The emulator's sockets and threads around the pure [`DroneCore`].
//!
//! Contract: [`Emulator::start`] binds the TCP discovery port and the drone's
//! UDP port on the bind address (127.0.0.1 unless told otherwise; port 0 =
//! any free port, reported by [`Emulator::discovery_port`] /
//! [`Emulator::c2d_port`]) and runs two threads: one answers handshakes (the
//! reply names the UDP port and ends in NUL; the drone then talks to the TCP
//! peer's address on the request's `d2c_port`; each handshake starts a fresh
//! protocol session, the world flies on), the other owns the core and the
//! world and steps them in real time on a monotonic clock started by
//! `start`. Every datagram in both directions passes the seeded
//! [`FaultInjector`]; during a cut the handshake is not answered either.
//! A [`DroneConfig`] out of range is refused before any port is bound.
//! Datagrams from anyone but the current controller are ignored. With a
//! camera switch, a third thread encodes the world's frames (OpenH264) and
//! streams them as RTP H.264 to the controller's offered stream port while
//! video is enabled; video datagrams see the loss and the cut. With
//! `media` (builds with the `emulator-media` feature), a fourth thread keeps
//! the [`crate::emulator_media::MediaStore`]: each PictureV2 stores the
//! newest streamed frame as a JPEG before the drone reports it taken, the
//! store is served over FTP, and the handshake reply names that port as
//! `c2d_user_port`.

use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use skyframe_msgs::link::DroneLink;

use crate::emulator::{CameraSwitch, DroneConfig, DroneCore, DroneError, DroneStatus};
#[cfg(feature = "emulator-media")]
use crate::emulator_media::media_thread;
use crate::faults::{Direction, FaultInjector, FaultsError, LinkFaults};
use crate::handshake::{
    DEFAULT_C2D_PORT, DISCOVERY_PORT, HandshakeError, HandshakeReply, HandshakeRequest,
};

/// How to run the emulator.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorOptions {
    pub bind: IpAddr,
    /// TCP discovery port; 0 = any free port.
    pub discovery_port: u16,
    /// The drone's UDP port; 0 = any free port.
    pub c2d_port: u16,
    pub drone: DroneConfig,
    pub faults: LinkFaults,
    /// Seeds the fault draws (the world seeds its own telemetry errors).
    pub seed: u64,
    /// The media store (photos as JPEG files over FTP); `None` = photos
    /// are reported taken and stored nowhere.
    #[cfg(feature = "emulator-media")]
    pub media: Option<crate::emulator_media::MediaOptions>,
}

impl Default for EmulatorOptions {
    fn default() -> Self {
        Self {
            bind: IpAddr::from([127, 0, 0, 1]),
            discovery_port: DISCOVERY_PORT,
            c2d_port: DEFAULT_C2D_PORT,
            drone: DroneConfig::default(),
            faults: LinkFaults::default(),
            seed: 1,
            #[cfg(feature = "emulator-media")]
            media: None,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    LinkFaults(#[from] FaultsError),
    #[error(transparent)]
    Drone(#[from] DroneError),
    #[error("the emulator thread {0} panicked")]
    Panicked(&'static str),
    #[error("video: {0}")]
    Video(String),
    #[cfg(feature = "emulator-media")]
    #[error(transparent)]
    Media(#[from] crate::emulator_media::MediaStoreError),
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> EmulatorError {
    let what = what.into();
    move |source| EmulatorError::Io { what, source }
}

/// What the emulator is doing, for the CLI and for tests.
#[derive(Debug, Clone, Default)]
pub struct EmulatorStatus {
    pub drone: DroneStatus,
    /// Where the drone sends its datagrams.
    pub controller: Option<SocketAddr>,
    /// Handshakes answered.
    pub sessions: u32,
    /// Handshakes not answered (bad request, or during a cut).
    pub refused_handshakes: u32,
    pub cut_active: bool,
    pub datagrams_dropped: u64,
    /// Camera frames encoded and streamed as RTP H.264.
    pub video_frames_sent: u64,
    /// Capture (the frame's world time) to its first datagram's send, over
    /// the frames sent: shortest, longest and sum, ns. The receiver's
    /// capture clock takes the shortest as zero latency.
    pub video_capture_to_send_min_ns: u64,
    pub video_capture_to_send_max_ns: u64,
    pub video_capture_to_send_total_ns: u64,
    /// The media store's FTP port and folder, when it has one.
    pub media_ftp_port: Option<u16>,
    pub media_folder: Option<std::path::PathBuf>,
    /// The photo files stored, by name, in order.
    pub photos_stored: Vec<String>,
    /// Photos the store refused (memoryFull, a failed write).
    pub photo_failures: u64,
    pub error: Option<String>,
}

/// A running emulator; dropping it stops the threads.
pub struct Emulator {
    stop: Arc<AtomicBool>,
    status: Arc<Mutex<EmulatorStatus>>,
    threads: Vec<(&'static str, JoinHandle<Result<(), EmulatorError>>)>,
    discovery_port: u16,
    c2d_port: u16,
    started: Instant,
}

fn lock(status: &Mutex<EmulatorStatus>) -> MutexGuard<'_, EmulatorStatus> {
    // Plain values: a poisoned lock still holds a usable status.
    status
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl Emulator {
    /// Bind the ports and fly `world` in real time. With `camera`, the
    /// world's frames are streamed as RTP H.264 to the controller's
    /// `arstream2_client_stream_port` while it has video enabled (builds
    /// with the `video` feature; without it, no frames are streamed).
    #[expect(
        clippy::disallowed_methods,
        reason = "the emulator's servers own their sockets and their clock"
    )]
    pub fn start<W>(
        world: W,
        options: &EmulatorOptions,
        camera: Option<CameraSwitch<W>>,
    ) -> Result<Self, EmulatorError>
    where
        W: DroneLink + Send + 'static,
    {
        let injector = FaultInjector::new(options.faults, options.seed)?;
        // Refused before any port is bound.
        options.drone.validate().map_err(DroneError::from)?;
        let listener = TcpListener::bind((options.bind, options.discovery_port)).map_err(io(
            format!("bind TCP {}:{}", options.bind, options.discovery_port),
        ))?;
        listener
            .set_nonblocking(true)
            .map_err(io("TCP non-blocking"))?;
        let socket = UdpSocket::bind((options.bind, options.c2d_port)).map_err(io(format!(
            "bind UDP {}:{}",
            options.bind, options.c2d_port
        )))?;
        let discovery_port = listener.local_addr().map_err(io("TCP address"))?.port();
        let c2d_port = socket.local_addr().map_err(io("UDP address"))?.port();
        let started = Instant::now();
        let stop = Arc::new(AtomicBool::new(false));
        let status = Arc::new(Mutex::new(EmulatorStatus::default()));
        let (controllers, new_controllers) = channel();
        let mut threads = Vec::new();
        #[cfg(feature = "emulator-media")]
        let media = match &options.media {
            Some(media) => {
                let (link, thread) = media_thread(options.bind, media, &status)?;
                threads.push(("bebop-emu-media", thread));
                Some(link)
            }
            None => None,
        };
        #[cfg(feature = "emulator-media")]
        let user_port = media.as_ref().map(|m| m.ftp_port);
        #[cfg(not(feature = "emulator-media"))]
        let user_port = None;
        let discovery = Discovery {
            listener,
            c2d_port,
            user_port,
            faults: options.faults,
            started,
            controllers,
            stop: Arc::clone(&stop),
            status: Arc::clone(&status),
        };
        #[cfg(feature = "video")]
        let (video, video_thread) = if camera.is_some() {
            let (frames, queue) = std::sync::mpsc::sync_channel(1);
            let streamer = Streamer {
                queue,
                bind: SocketAddr::new(options.bind, 0),
                idr_interval_frames: options.drone.video_idr_interval_frames,
                // Its own draws, so video never shifts the control link's.
                injector: FaultInjector::new(options.faults, options.seed ^ 0x5649_4445_4f00)?,
                started,
                status: Arc::clone(&status),
                #[cfg(feature = "emulator-media")]
                newest: media.as_ref().map(|m| Arc::clone(&m.newest_frame)),
            };
            (Some(frames), Some(streamer))
        } else {
            (None, None)
        };
        #[cfg_attr(
            not(feature = "emulator-media"),
            expect(unused_mut, reason = "only the media store sets the core up further")
        )]
        let mut core = DroneCore::new(world, options.drone, camera)?;
        #[cfg(feature = "emulator-media")]
        core.set_media_store(media.is_some());
        let radio = Radio {
            core,
            #[cfg(feature = "emulator-media")]
            media,
            #[cfg(feature = "video")]
            video,
            socket,
            injector,
            started,
            new_controllers,
            controller: None,
            stream_dest: None,
            in_flight: BinaryHeap::new(),
            order: 0,
            stop: Arc::clone(&stop),
            status: Arc::clone(&status),
        };
        #[cfg(feature = "video")]
        if let Some(streamer) = video_thread {
            let handle = std::thread::Builder::new()
                .name("bebop-emu-video".into())
                .spawn(move || streamer.run())
                .map_err(io("spawn bebop-emu-video"))?;
            threads.push(("bebop-emu-video", handle));
        }
        for (name, body) in [
            (
                "bebop-emu-tcp",
                Box::new(move || discovery.run()) as Box<dyn FnOnce() -> _ + Send>,
            ),
            ("bebop-emu-udp", Box::new(move || radio.run())),
        ] {
            let handle = std::thread::Builder::new()
                .name(name.into())
                .spawn(body)
                .map_err(io(format!("spawn {name}")))?;
            threads.push((name, handle));
        }
        Ok(Self {
            stop,
            status,
            threads,
            discovery_port,
            c2d_port,
            started,
        })
    }

    pub fn discovery_port(&self) -> u16 {
        self.discovery_port
    }

    pub fn c2d_port(&self) -> u16 {
        self.c2d_port
    }

    /// The instant the emulator clock reads zero (`cut_at_s` counts from it).
    pub fn started(&self) -> Instant {
        self.started
    }

    pub fn status(&self) -> EmulatorStatus {
        lock(&self.status).clone()
    }

    /// Whether both threads still run.
    pub fn running(&self) -> bool {
        self.threads.iter().all(|(_, t)| !t.is_finished())
    }

    /// Stop the threads; the first error one of them hit, if any.
    pub fn stop(mut self) -> Result<(), EmulatorError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<(), EmulatorError> {
        self.stop.store(true, Ordering::Relaxed);
        let mut result = Ok(());
        for (name, thread) in self.threads.drain(..) {
            let outcome = thread.join().unwrap_or(Err(EmulatorError::Panicked(name)));
            if result.is_ok() {
                result = outcome;
            }
        }
        result
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The TCP 44444 side.
struct Discovery {
    listener: TcpListener,
    c2d_port: u16,
    /// The media store's FTP port, for `c2d_user_port`.
    user_port: Option<u16>,
    faults: LinkFaults,
    started: Instant,
    controllers: Sender<Controller>,
    stop: Arc<AtomicBool>,
    status: Arc<Mutex<EmulatorStatus>>,
}

/// A controller that completed the handshake.
#[derive(Debug, Clone, Copy)]
struct Controller {
    /// Its UDP address for the control link.
    d2c: SocketAddr,
    /// Its RTP address, when it offered one.
    stream: Option<SocketAddr>,
}

impl Discovery {
    fn run(self) -> Result<(), EmulatorError> {
        while !self.stop.load(Ordering::Relaxed) {
            match self.listener.accept() {
                Ok((stream, peer)) => {
                    let answered = if self.faults.cut_active(self.started.elapsed()) {
                        false
                    } else {
                        match self.answer(stream, peer) {
                            Ok(()) => true,
                            Err(error) => {
                                tracing::warn!(%peer, %error, "handshake refused");
                                false
                            }
                        }
                    };
                    let mut status = lock(&self.status);
                    if answered {
                        status.sessions += 1;
                    } else {
                        status.refused_handshakes += 1;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => return Err(io("TCP accept")(e)),
            }
        }
        Ok(())
    }

    /// Read one request, hand the controller's UDP addresses to the radio,
    /// then answer. The radio learns of the controller before the reply is
    /// sent: a client may send its first datagrams the moment it reads the
    /// reply (node-bebop does, and resends none of them).
    fn answer(&self, mut stream: TcpStream, peer: SocketAddr) -> Result<(), HandshakeFailure> {
        stream.set_nonblocking(false)?;
        stream.set_read_timeout(Some(Duration::from_secs(2)))?;
        let mut request = Vec::new();
        let mut chunk = [0u8; 512];
        // The request has no terminator: it is complete when it parses.
        let parsed = loop {
            let n = stream.read(&mut chunk)?;
            if n == 0 {
                break HandshakeRequest::parse(&request)?;
            }
            request.extend_from_slice(&chunk[..n]);
            match HandshakeRequest::parse(&request) {
                Ok(parsed) => break parsed,
                Err(HandshakeError::Json { .. }) if request.len() < 4096 => {}
                Err(error) => return Err(error.into()),
            }
        };
        let reply = HandshakeReply {
            user_port: self.user_port,
            ..HandshakeReply::accept(self.c2d_port)
        }
        .to_bytes()?;
        self.controllers
            .send(Controller {
                d2c: SocketAddr::new(peer.ip(), parsed.d2c_port),
                stream: parsed.stream_port.map(|p| SocketAddr::new(peer.ip(), p)),
            })
            .map_err(|_| HandshakeFailure::RadioStopped)?;
        stream.write_all(&reply)?;
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
enum HandshakeFailure {
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Handshake(#[from] HandshakeError),
    #[error("the emulator's radio thread has stopped")]
    RadioStopped,
}

/// A datagram on its way, released at `.0`.
type InFlight = Reverse<(Duration, u64, DirectionKey, Vec<u8>)>;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum DirectionKey {
    ToDrone,
    ToController,
}

/// The UDP side: the core, the world and the faulty air between.
struct Radio<W> {
    core: DroneCore<W>,
    socket: UdpSocket,
    injector: FaultInjector,
    started: Instant,
    new_controllers: Receiver<Controller>,
    controller: Option<SocketAddr>,
    stream_dest: Option<SocketAddr>,
    #[cfg(feature = "video")]
    video: Option<std::sync::mpsc::SyncSender<(crate::emulator::StreamFrame, SocketAddr)>>,
    #[cfg(feature = "emulator-media")]
    media: Option<crate::emulator_media::MediaLink>,
    in_flight: BinaryHeap<InFlight>,
    order: u64,
    stop: Arc<AtomicBool>,
    status: Arc<Mutex<EmulatorStatus>>,
}

/// Longest wait between two world steps.
const MAX_WAIT: Duration = Duration::from_millis(10);
/// Datagrams read between two world steps at most (the world keeps
/// stepping under a flood).
const MAX_DATAGRAMS_PER_STEP: usize = 256;

impl<W: DroneLink> Radio<W> {
    fn run(mut self) -> Result<(), EmulatorError> {
        let result = self.run_inner();
        if let Err(error) = &result {
            lock(&self.status).error = Some(error.to_string());
        }
        result
    }

    fn now(&self) -> Duration {
        self.started.elapsed()
    }

    /// Take the controllers whose handshake finished; the newest replaces
    /// the session.
    fn accept_new_controllers(&mut self, now: Duration) {
        while let Ok(controller) = self.new_controllers.try_recv() {
            tracing::info!(controller = %controller.d2c, "controller connected");
            self.controller = Some(controller.d2c);
            self.stream_dest = controller.stream;
            self.in_flight.clear();
            self.core.new_session(now);
        }
    }

    fn enqueue(&mut self, now: Duration, direction: DirectionKey, datagram: Vec<u8>) {
        let way = match direction {
            DirectionKey::ToDrone => Direction::ToDrone,
            DirectionKey::ToController => Direction::ToController,
        };
        let arrivals = self.injector.route(now, way);
        if arrivals.is_empty() {
            lock(&self.status).datagrams_dropped += 1;
        }
        for at in arrivals {
            self.order += 1;
            self.in_flight
                .push(Reverse((at, self.order, direction, datagram.clone())));
        }
    }

    fn run_inner(&mut self) -> Result<(), EmulatorError> {
        let mut buf = vec![0u8; 65_536];
        while !self.stop.load(Ordering::Relaxed) {
            let now = self.now();
            self.accept_new_controllers(now);
            let mut deadline = self.core.next_deadline();
            if let Some(Reverse((at, ..))) = self.in_flight.peek() {
                deadline = deadline.min(*at);
            }
            let wait = deadline
                .saturating_sub(now)
                .clamp(Duration::from_micros(200), MAX_WAIT);
            self.socket
                .set_read_timeout(Some(wait))
                .map_err(io("UDP read timeout"))?;
            // Wait for the first datagram, then take every one already
            // queued: a step can take tens of milliseconds (the world
            // renders its camera frame in it), and reading one datagram
            // per step let the controller's 50 datagrams a second pile up
            // in the socket buffer — measured: PCMDs obeyed 4 s late.
            let mut received = 0;
            while received < MAX_DATAGRAMS_PER_STEP {
                match self.socket.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        received += 1;
                        // A client that has just finished its handshake sends
                        // at once (node-bebop: date, time, AllStates, TakeOff,
                        // none resent): take its registration before judging
                        // where the datagram came from, or the whole burst is
                        // dropped.
                        if self.controller.is_none_or(|c| c.ip() != from.ip()) {
                            let now = self.now();
                            self.accept_new_controllers(now);
                        }
                        if self.controller.is_some_and(|c| c.ip() == from.ip()) {
                            let now = self.now();
                            self.enqueue(now, DirectionKey::ToDrone, buf[..n].to_vec());
                        }
                    }
                    Err(e) if crate::driver::is_quiet_udp_receive(&e) => break,
                    Err(e) => return Err(io("UDP receive")(e)),
                }
                if received == 1 {
                    self.socket
                        .set_nonblocking(true)
                        .map_err(io("UDP non-blocking"))?;
                }
            }
            if received > 0 {
                self.socket
                    .set_nonblocking(false)
                    .map_err(io("UDP blocking"))?;
            }
            let now = self.now();
            self.deliver(now, DirectionKey::ToDrone)?;
            for datagram in self.core.step(now)? {
                self.enqueue(now, DirectionKey::ToController, datagram);
            }
            self.deliver(now, DirectionKey::ToController)?;
            let frame = self.core.take_frame();
            #[cfg(feature = "video")]
            if let (Some(frame), Some(video), Some(dest)) = (frame, &self.video, self.stream_dest) {
                // A busy encoder drops the frame: the newest one matters.
                let _ = video.try_send((frame, dest));
            }
            #[cfg(not(feature = "video"))]
            let _ = (frame, self.stream_dest);
            #[cfg(feature = "emulator-media")]
            if let Some(media) = &self.media {
                media.exchange(&mut self.core);
            }
            let mut status = lock(&self.status);
            status.drone = self.core.status();
            status.controller = self.controller;
            status.cut_active = self.injector.faults().cut_active(now);
        }
        Ok(())
    }

    /// Hand over everything due by `now`, in arrival order.
    fn deliver(&mut self, now: Duration, direction: DirectionKey) -> Result<(), EmulatorError> {
        let mut later = Vec::new();
        while let Some(Reverse((at, ..))) = self.in_flight.peek() {
            if *at > now {
                break;
            }
            let Some(Reverse((at, order, way, datagram))) = self.in_flight.pop() else {
                break;
            };
            if way != direction {
                later.push(Reverse((at, order, way, datagram)));
                continue;
            }
            match way {
                DirectionKey::ToDrone => self.core.on_datagram(now, &datagram)?,
                DirectionKey::ToController => {
                    if let Some(controller) = self.controller
                        && let Err(e) = self.socket.send_to(&datagram, controller)
                    {
                        tracing::debug!(error = %e, "UDP send to the controller failed");
                    }
                }
            }
        }
        self.in_flight.extend(later);
        Ok(())
    }
}

/// The video thread: encode, packetize, fault-inject, send.
#[cfg(feature = "video")]
struct Streamer {
    queue: Receiver<(crate::emulator::StreamFrame, SocketAddr)>,
    bind: SocketAddr,
    idr_interval_frames: u32,
    injector: FaultInjector,
    started: Instant,
    status: Arc<Mutex<EmulatorStatus>>,
    /// Where the newest frame sent is kept for the media store's photo.
    #[cfg(feature = "emulator-media")]
    newest: Option<crate::emulator_media::NewestFrame>,
}

#[cfg(feature = "video")]
impl Streamer {
    fn run(mut self) -> Result<(), EmulatorError> {
        use crate::video::{VideoSender, VideoSenderConfig};
        let mut sender: Option<VideoSender> = None;
        // Ends when the radio thread (the only sender) is gone.
        while let Ok((frame, dest)) = self.queue.recv() {
            // A world that left its frame unrendered has it rendered here,
            // off the radio thread.
            let frame = frame.into_frame();
            let video = match &mut sender {
                Some(video) => {
                    video.set_dest(dest);
                    video
                }
                None => sender.insert(
                    VideoSender::new(
                        dest,
                        VideoSenderConfig {
                            bind: self.bind,
                            encoder: crate::h264::EncoderSettings {
                                idr_interval_frames: self.idr_interval_frames,
                                ..crate::h264::EncoderSettings::default()
                            },
                            ..VideoSenderConfig::default()
                        },
                    )
                    .map_err(|e| EmulatorError::Video(e.to_string()))?,
                ),
            };
            let packets = match video.packetize_frame(&frame) {
                Ok(packets) => packets,
                Err(error) => {
                    tracing::warn!(%error, "frame not encoded");
                    continue;
                }
            };
            let now = self.started.elapsed();
            let latency_ns = u64::try_from(now.as_nanos())
                .unwrap_or(u64::MAX)
                .saturating_sub(frame.t_ns);
            for datagram in &packets.datagrams {
                // Video sees loss and the cut; delay and reordering apply
                // to the control link only.
                if !self.injector.route(now, Direction::ToController).is_empty()
                    && let Err(error) = video.send_datagram(datagram)
                {
                    tracing::debug!(%error, "video datagram not sent");
                }
            }
            let mut status = lock(&self.status);
            status.video_capture_to_send_min_ns = if status.video_frames_sent == 0 {
                latency_ns
            } else {
                status.video_capture_to_send_min_ns.min(latency_ns)
            };
            status.video_capture_to_send_max_ns =
                status.video_capture_to_send_max_ns.max(latency_ns);
            status.video_capture_to_send_total_ns = status
                .video_capture_to_send_total_ns
                .saturating_add(latency_ns);
            status.video_frames_sent += 1;
            drop(status);
            #[cfg(feature = "emulator-media")]
            if let Some(newest) = &self.newest {
                *crate::emulator_media::lock_frame(newest) = Some(frame);
            }
        }
        Ok(())
    }
}
