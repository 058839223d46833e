//! The Bebop 2 video link over UDP: receiver (driver side) and sender
//! (emulator side) of RTP/H.264 (docs/bebop-wire.md §4.1).
//!
//! Contract:
//! - [`VideoReceiver::spawn`] binds `bind:port` (default `0.0.0.0:55004`,
//!   the port the handshake offers as `arstream2_client_stream_port`) and
//!   runs two threads. The socket thread stamps every datagram with the
//!   caller's clock ([`NowNs`], the loop clock), depacketizes it
//!   ([`crate::rtp::Depacketizer`]) and maps the access unit's RTP timestamp
//!   to a capture time ([`crate::rtp::CaptureClock`]). The decoder thread
//!   decodes it ([`crate::h264::H264Decoder`], BGR, cropped to 856×480,
//!   lost slices concealed) and puts it in a one-frame slot. The default
//!   loss policy is [`GapPolicy::KeepIntactSlices`]: a lost datagram costs
//!   the slices it carried, which the decoder fills from the previous
//!   picture, instead of the rest of the GOP. Open the receiver before sending
//!   `VideoEnable(1)`, so the first SPS/PPS are not missed.
//! - **Concealed pictures.** Every access unit with a slice gives a picture
//!   ([`DecodedPicture`]), tagged with the share of it the decoder filled
//!   in (`concealed_fraction`, and `damaged_fraction` with what it inherits
//!   from concealed references). One whose share is over
//!   [`VideoReceiverConfig::max_concealed_fraction`] (default
//!   [`DEFAULT_MAX_CONCEALED_FRACTION`]) or
//!   [`VideoReceiverConfig::max_damaged_fraction`] (default 1, off) is
//!   decoded but not offered, and counts in `dropped_concealed`. A limit
//!   outside 0..=1 (NaN included) is [`VideoError::Fraction`].
//! - **Newest frame wins.** [`VideoReceiver::latest`] takes the newest
//!   decoded frame not yet taken (`None`: nothing new);
//!   [`VideoReceiver::latest_picture`] takes it with its concealment tags.
//!   A frame replaced before anyone took it counts in `dropped_stale`. Every access unit is
//!   still decoded (later pictures reference it); if the decoder falls
//!   behind by more than [`DECODE_QUEUE_LEN`] access units, the newest one
//!   is dropped (`dropped_decoder_busy`) and pictures are skipped until the
//!   next IDR. A decoder error does the same.
//! - Each frame's age (now − capture time) and its datagram-to-frame
//!   latency (now − arrival of the access unit's last datagram) are logged
//!   at `debug` with tracing and summarised in [`VideoReceiver::stats`] over
//!   the last [`LATENCY_WINDOW`] frames.
//! - Dropping the receiver stops both threads (within the socket's
//!   [`POLL_INTERVAL`]).
//! - [`VideoSender`] is the drone side: [`VideoSender::send_frame`] encodes
//!   a BGR [`CameraFrame`] ([`crate::h264::H264Encoder`]), packetizes it
//!   (payload type 96, SSRC "ARSS", ≤ 1400-byte payloads, the RTP timestamp
//!   is the frame's `t_ns` at 90 kHz) and sends the datagrams to `dest`.
//!   [`VideoSender::packetize_frame`] returns the datagrams instead, for an
//!   emulator that injects loss, delay or reordering before
//!   [`VideoSender::send_datagram`].
//!
//! ```no_run
//! use std::sync::Arc;
//! use std::time::Instant;
//! use skyframe_bebop::video::{VideoReceiver, VideoReceiverConfig, VideoSender, VideoSenderConfig};
//! # fn main() -> Result<(), skyframe_bebop::video::VideoError> {
//! let start = Instant::now();
//! let now_ns = Arc::new(move || start.elapsed().as_nanos() as u64);
//! let receiver = VideoReceiver::spawn(VideoReceiverConfig::default(), now_ns)?;
//! // emulator side
//! let mut sender = VideoSender::new("127.0.0.1:55004".parse().unwrap(), VideoSenderConfig::default())?;
//! let frame = skyframe_bebop::h264::test_pattern(856, 480, 0, 0);
//! sender.send_frame(&frame)?;
//! // driver side, at each poll
//! if let Some(frame) = receiver.latest() { /* frame.t_ns is the capture time */ }
//! let stats = receiver.stats();
//! # Ok(()) }
//! ```

use std::collections::VecDeque;
use std::io::ErrorKind;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Duration;

use skyframe_msgs::link::CameraFrame;
use thiserror::Error;

use crate::h264::{
    BEBOP_HEIGHT_PX, BEBOP_WIDTH_PX, CodecError, DecodedPicture, EncoderSettings, H264Decoder,
    H264Encoder,
};
use crate::rtp::{
    AccessUnit, BEBOP_SSRC, CaptureClock, DEFAULT_MAX_PAYLOAD_LEN, Depacketizer, DepacketizerStats,
    GapPolicy, PAYLOAD_TYPE_H264, Packetizer, PacketizerError, rtp_timestamp_from_ns,
};

/// The controller's RTP port (docs/bebop-wire.md §1.2, §4.1).
pub const DEFAULT_VIDEO_PORT: u16 = 55004;
/// Access units waiting for the decoder before new ones are dropped.
pub const DECODE_QUEUE_LEN: usize = 4;
/// Frames the latency and age summaries cover.
pub const LATENCY_WINDOW: usize = 256;
/// How often the socket thread wakes to check for shutdown.
pub const POLL_INTERVAL: Duration = Duration::from_millis(50);

/// The caller's clock, ns: the loop clock in the daemon.
pub type NowNs = Arc<dyn Fn() -> u64 + Send + Sync>;

#[derive(Debug, Error)]
pub enum VideoError {
    #[error("cannot bind the video socket to {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("cannot set up the video socket: {source}")]
    Socket { source: std::io::Error },
    #[error("cannot start the video thread {name}: {source}")]
    Thread {
        name: &'static str,
        source: std::io::Error,
    },
    #[error("cannot send a video datagram to {dest}: {source}")]
    Send {
        dest: SocketAddr,
        source: std::io::Error,
    },
    #[error("video receiver setting {field} = {value} must be a number in 0..=1")]
    Fraction { field: &'static str, value: f32 },
    #[error(transparent)]
    Codec(#[from] CodecError),
    #[error(transparent)]
    Packetizer(#[from] PacketizerError),
}

/// Where and how to receive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoReceiverConfig {
    /// Local address to bind (default all interfaces).
    pub bind: IpAddr,
    /// Local UDP port (default 55004; 0 picks a free one, for tests).
    pub port: u16,
    /// Decoded pictures are cut to at most this size (default 856×480).
    pub max_width_px: u32,
    pub max_height_px: u32,
    pub gap_policy: GapPolicy,
    pub payload_type: u8,
    /// A decoded picture whose own lost slices held more than this share
    /// of it ([`DecodedPicture::concealed_fraction`]) is not offered: it is
    /// still decoded, as later pictures are predicted from it, and counts
    /// in `dropped_concealed`. 1 offers every picture (default 0.5).
    pub max_concealed_fraction: f32,
    /// The same for [`DecodedPicture::damaged_fraction`], the share
    /// concealed here or in what the picture is predicted from since the
    /// last IDR (default 1: not filtered; under 20 % loss and an IDR every
    /// 5 frames, half the pictures are over 0.4).
    pub max_damaged_fraction: f32,
    /// The stream's shortest capture-to-arrival latency, ms: the capture
    /// clock takes the fastest picture as this late (default 0: as captured
    /// when it arrived; see [`CaptureClock`]).
    pub min_latency_ms: u32,
}

impl Default for VideoReceiverConfig {
    fn default() -> Self {
        Self {
            bind: IpAddr::V4(Ipv4Addr::UNSPECIFIED),
            port: DEFAULT_VIDEO_PORT,
            max_width_px: BEBOP_WIDTH_PX,
            max_height_px: BEBOP_HEIGHT_PX,
            gap_policy: GapPolicy::KeepIntactSlices,
            payload_type: PAYLOAD_TYPE_H264,
            max_concealed_fraction: DEFAULT_MAX_CONCEALED_FRACTION,
            max_damaged_fraction: 1.0,
            min_latency_ms: 0,
        }
    }
}

/// More than half of the picture filled in by the decoder: the people and
/// marker detectors and the visual odometry would mostly see the picture
/// before, moved by guessed motion.
pub const DEFAULT_MAX_CONCEALED_FRACTION: f32 = 0.5;

impl VideoReceiverConfig {
    fn validate(&self) -> Result<(), VideoError> {
        for (field, value) in [
            ("max_concealed_fraction", self.max_concealed_fraction),
            ("max_damaged_fraction", self.max_damaged_fraction),
        ] {
            // NaN fails the range test.
            if !(0.0..=1.0).contains(&value) {
                return Err(VideoError::Fraction { field, value });
            }
        }
        Ok(())
    }

    /// Whether a decoded picture is offered to [`VideoReceiver::latest`].
    pub fn offers(&self, picture: &DecodedPicture) -> bool {
        picture.concealed_fraction <= self.max_concealed_fraction
            && picture.damaged_fraction <= self.max_damaged_fraction
    }
}

/// Percentiles of a duration over the last [`LATENCY_WINDOW`] frames, ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LatencySummary {
    pub count: usize,
    pub p50_ns: u64,
    pub p90_ns: u64,
    pub max_ns: u64,
}

impl LatencySummary {
    fn of(window: &VecDeque<u64>) -> Self {
        let mut sorted: Vec<u64> = window.iter().copied().collect();
        sorted.sort_unstable();
        let at = |q: usize| sorted.get((sorted.len() - 1) * q / 100).copied();
        match sorted.last() {
            None => Self::default(),
            Some(&max_ns) => Self {
                count: sorted.len(),
                p50_ns: at(50).unwrap_or(max_ns),
                p90_ns: at(90).unwrap_or(max_ns),
                max_ns,
            },
        }
    }
}

/// Counters since the receiver started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct VideoStats {
    pub datagrams: u64,
    pub bytes: u64,
    pub depacketizer: DepacketizerStats,
    /// Access units dropped because the decoder was behind.
    pub dropped_decoder_busy: u64,
    pub decode_errors: u64,
    /// Pictures decoded, offered or not.
    pub frames_decoded: u64,
    /// Decoded frames with concealed parts (lost slices or references).
    pub frames_concealed: u64,
    /// Decoded pictures that lost slices of their own (concealed share
    /// over 0), offered or not.
    pub frames_partial: u64,
    /// Decoded pictures not offered: more of them concealed or damaged
    /// than the config allows.
    pub dropped_concealed: u64,
    /// Frames replaced in the slot before `latest` took them.
    pub dropped_stale: u64,
    pub frames_taken: u64,
    /// Arrival of an access unit's last datagram → its frame in the slot.
    pub datagram_to_frame: LatencySummary,
    /// Capture time → its frame in the slot (a lower bound, see `rtp`).
    pub age: LatencySummary,
}

#[derive(Debug, Default)]
struct Shared {
    slot: Mutex<Option<DecodedPicture>>,
    stats: Mutex<StatsState>,
    stop: AtomicBool,
    /// Set by the decoder thread after an error: skip to the next IDR.
    need_idr: AtomicBool,
}

#[derive(Debug, Default)]
struct StatsState {
    stats: VideoStats,
    latency_ns: VecDeque<u64>,
    age_ns: VecDeque<u64>,
}

fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    // The guarded values stay valid if a holder panicked (plain counters
    // and an Option), so a poisoned lock is used as it is.
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

fn push_window(window: &mut VecDeque<u64>, value: u64) {
    if window.len() == LATENCY_WINDOW {
        window.pop_front();
    }
    window.push_back(value);
}

/// An access unit on its way to the decoder, with its capture time.
struct Job {
    access_unit: AccessUnit,
    capture_ns: u64,
}

/// The receiving end of the video link; see the module doc.
pub struct VideoReceiver {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    socket_thread: Option<JoinHandle<()>>,
    decoder_thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for VideoReceiver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoReceiver")
            .field("local_addr", &self.local_addr)
            .finish_non_exhaustive()
    }
}

impl VideoReceiver {
    /// Binds the socket and starts the socket and decoder threads.
    #[expect(
        clippy::disallowed_methods,
        reason = "the video receiver owns its RTP socket"
    )]
    pub fn spawn(config: VideoReceiverConfig, now_ns: NowNs) -> Result<Self, VideoError> {
        config.validate()?;
        let addr = SocketAddr::new(config.bind, config.port);
        let socket = UdpSocket::bind(addr).map_err(|source| VideoError::Bind { addr, source })?;
        socket
            .set_read_timeout(Some(POLL_INTERVAL))
            .map_err(|source| VideoError::Socket { source })?;
        let local_addr = socket
            .local_addr()
            .map_err(|source| VideoError::Socket { source })?;
        let decoder = H264Decoder::new(config.max_width_px, config.max_height_px)?;
        let shared = Arc::new(Shared::default());
        let (jobs_tx, jobs_rx) = sync_channel::<Job>(DECODE_QUEUE_LEN);

        let decoder_thread = {
            let shared = Arc::clone(&shared);
            let now_ns = Arc::clone(&now_ns);
            std::thread::Builder::new()
                .name("bebop-video-dec".into())
                .spawn(move || decode_loop(decoder, config, jobs_rx, &shared, &*now_ns))
                .map_err(|source| VideoError::Thread {
                    name: "bebop-video-dec",
                    source,
                })?
        };
        let depacketizer = Depacketizer::new(config.gap_policy, config.payload_type);
        let capture_clock =
            CaptureClock::with_min_latency_ns(u64::from(config.min_latency_ms) * 1_000_000);
        let socket_thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("bebop-video-rx".into())
                .spawn(move || {
                    socket_loop(
                        socket,
                        depacketizer,
                        capture_clock,
                        jobs_tx,
                        &shared,
                        &*now_ns,
                    )
                })
        };
        let socket_thread = match socket_thread {
            Ok(handle) => handle,
            Err(source) => {
                // The decoder thread ends once its sender (moved into the
                // failed closure, now dropped) is gone.
                let _ = decoder_thread.join();
                return Err(VideoError::Thread {
                    name: "bebop-video-rx",
                    source,
                });
            }
        };
        tracing::info!(%local_addr, "video receiver listening");
        Ok(Self {
            shared,
            local_addr,
            socket_thread: Some(socket_thread),
            decoder_thread: Some(decoder_thread),
        })
    }

    /// The bound address (its port is the real one when 0 was asked).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Takes the newest decoded frame not taken yet.
    pub fn latest(&self) -> Option<CameraFrame> {
        self.latest_picture().map(|picture| picture.frame)
    }

    /// [`Self::latest`], with how much of the picture is concealed.
    pub fn latest_picture(&self) -> Option<DecodedPicture> {
        let picture = lock(&self.shared.slot).take();
        if picture.is_some() {
            lock(&self.shared.stats).stats.frames_taken += 1;
        }
        picture
    }

    pub fn stats(&self) -> VideoStats {
        let state = lock(&self.shared.stats);
        VideoStats {
            datagram_to_frame: LatencySummary::of(&state.latency_ns),
            age: LatencySummary::of(&state.age_ns),
            ..state.stats
        }
    }
}

impl Drop for VideoReceiver {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        // The socket thread ends within POLL_INTERVAL and drops the job
        // sender, which ends the decoder thread. A thread that panicked has
        // nothing left to clean up, so its join error is ignored.
        if let Some(handle) = self.socket_thread.take() {
            let _ = handle.join();
        }
        if let Some(handle) = self.decoder_thread.take() {
            let _ = handle.join();
        }
    }
}

fn socket_loop(
    socket: UdpSocket,
    mut depacketizer: Depacketizer,
    mut capture_clock: CaptureClock,
    jobs: SyncSender<Job>,
    shared: &Shared,
    now_ns: &(dyn Fn() -> u64 + Send + Sync),
) {
    // The largest UDP payload: a datagram is never truncated.
    let mut buf = vec![0u8; 65_536];
    while !shared.stop.load(Ordering::Relaxed) {
        let len = match socket.recv_from(&mut buf) {
            Ok((len, _peer)) => len,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => continue,
            Err(e) => {
                // ICMP errors and the like: the socket stays usable.
                tracing::debug!(error = %e, "video socket receive error");
                continue;
            }
        };
        let arrival_ns = now_ns();
        if shared.need_idr.swap(false, Ordering::Relaxed) {
            depacketizer.require_idr();
        }
        let pushed = depacketizer.push(&buf[..len], arrival_ns);
        if let Some(error) = &pushed.error {
            tracing::debug!(%error, "video datagram refused");
        }
        let mut busy = 0;
        for access_unit in pushed.access_units {
            let capture_ns =
                capture_clock.capture_ns(access_unit.timestamp_90khz, access_unit.first_arrival_ns);
            match jobs.try_send(Job {
                access_unit,
                capture_ns,
            }) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) => {
                    busy += 1;
                    depacketizer.require_idr();
                }
                Err(TrySendError::Disconnected(_)) => return,
            }
        }
        let mut state = lock(&shared.stats);
        state.stats.datagrams += 1;
        state.stats.bytes += len as u64;
        state.stats.dropped_decoder_busy += busy;
        state.stats.depacketizer = depacketizer.stats();
    }
}

fn decode_loop(
    mut decoder: H264Decoder,
    config: VideoReceiverConfig,
    jobs: Receiver<Job>,
    shared: &Shared,
    now_ns: &(dyn Fn() -> u64 + Send + Sync),
) {
    // Warn once per run of errors; a broken stream would otherwise log at
    // the frame rate.
    let mut failing = false;
    for job in jobs {
        let picture = match decoder.decode_access_unit(&job.access_unit, job.capture_ns) {
            Ok(Some(picture)) => {
                failing = false;
                picture
            }
            Ok(None) => continue,
            Err(error) => {
                if failing {
                    tracing::debug!(%error, "video access unit did not decode");
                } else {
                    tracing::warn!(%error, "video access unit did not decode; waiting for an IDR");
                }
                failing = true;
                shared.need_idr.store(true, Ordering::Relaxed);
                lock(&shared.stats).stats.decode_errors += 1;
                continue;
            }
        };
        let partial = picture.concealed_fraction > 0.0;
        if !config.offers(&picture) {
            let mut state = lock(&shared.stats);
            state.stats.frames_decoded += 1;
            state.stats.frames_concealed = decoder.concealed_frames();
            state.stats.frames_partial += u64::from(partial);
            state.stats.dropped_concealed += 1;
            continue;
        }
        let concealed_fraction = picture.concealed_fraction;
        let replaced = lock(&shared.slot).replace(picture).is_some();
        let done_ns = now_ns();
        let latency_ns = done_ns.saturating_sub(job.access_unit.last_arrival_ns);
        let age_ns = done_ns.saturating_sub(job.capture_ns);
        tracing::debug!(
            age_ms = age_ns as f64 / 1e6,
            datagram_to_frame_ms = latency_ns as f64 / 1e6,
            idr = job.access_unit.is_idr,
            concealed_fraction,
            "video frame"
        );
        let mut state = lock(&shared.stats);
        state.stats.frames_decoded += 1;
        state.stats.frames_concealed = decoder.concealed_frames();
        state.stats.frames_partial += u64::from(partial);
        state.stats.dropped_stale += u64::from(replaced);
        push_window(&mut state.latency_ns, latency_ns);
        push_window(&mut state.age_ns, age_ns);
    }
}

/// Where and how to send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoSenderConfig {
    /// Local address to send from (the drone uses port 5004; default any).
    pub bind: SocketAddr,
    /// RTP payload bytes per datagram at most.
    pub max_payload_len: usize,
    pub ssrc: u32,
    pub payload_type: u8,
    pub encoder: EncoderSettings,
}

impl Default for VideoSenderConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::new(IpAddr::V4(Ipv4Addr::UNSPECIFIED), 0),
            max_payload_len: DEFAULT_MAX_PAYLOAD_LEN,
            ssrc: BEBOP_SSRC,
            payload_type: PAYLOAD_TYPE_H264,
            encoder: EncoderSettings::default(),
        }
    }
}

/// What [`VideoSender::send_frame`] sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SentFrame {
    pub datagrams: usize,
    pub bytes: usize,
    pub is_idr: bool,
}

/// One frame as RTP datagrams, in sending order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PacketizedFrame {
    pub datagrams: Vec<Vec<u8>>,
    pub is_idr: bool,
}

/// The sending end of the video link (the emulator); see the module doc.
pub struct VideoSender {
    socket: UdpSocket,
    dest: SocketAddr,
    encoder: H264Encoder,
    packetizer: Packetizer,
}

impl std::fmt::Debug for VideoSender {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSender")
            .field("dest", &self.dest)
            .finish_non_exhaustive()
    }
}

impl VideoSender {
    #[expect(
        clippy::disallowed_methods,
        reason = "the video receiver owns its RTP socket"
    )]
    pub fn new(dest: SocketAddr, config: VideoSenderConfig) -> Result<Self, VideoError> {
        let packetizer =
            Packetizer::new(config.ssrc, config.payload_type, config.max_payload_len, 0)?;
        let encoder = H264Encoder::new(config.encoder)?;
        let socket = UdpSocket::bind(config.bind).map_err(|source| VideoError::Bind {
            addr: config.bind,
            source,
        })?;
        Ok(Self {
            socket,
            dest,
            encoder,
            packetizer,
        })
    }

    /// Sends later datagrams to `dest` instead (a new controller).
    pub fn set_dest(&mut self, dest: SocketAddr) {
        self.dest = dest;
    }

    /// Makes the next frame an IDR, e.g. when a controller (re)connects.
    pub fn force_idr(&mut self) {
        self.encoder.force_idr();
    }

    /// Encodes and packetizes one frame; the datagrams are not sent.
    pub fn packetize_frame(&mut self, frame: &CameraFrame) -> Result<PacketizedFrame, VideoError> {
        let picture = self.encoder.encode(frame)?;
        let mut datagrams = Vec::new();
        self.packetizer.packetize(
            picture.nal_units.iter().map(Vec::as_slice),
            rtp_timestamp_from_ns(frame.t_ns),
            &mut datagrams,
        );
        Ok(PacketizedFrame {
            datagrams,
            is_idr: picture.is_idr,
        })
    }

    /// Sends one datagram to `dest`.
    pub fn send_datagram(&self, datagram: &[u8]) -> Result<(), VideoError> {
        self.socket
            .send_to(datagram, self.dest)
            .map(|_| ())
            .map_err(|source| VideoError::Send {
                dest: self.dest,
                source,
            })
    }

    /// Encodes, packetizes and sends one frame.
    pub fn send_frame(&mut self, frame: &CameraFrame) -> Result<SentFrame, VideoError> {
        let packetized = self.packetize_frame(frame)?;
        for datagram in &packetized.datagrams {
            self.send_datagram(datagram)?;
        }
        Ok(SentFrame {
            datagrams: packetized.datagrams.len(),
            bytes: packetized.datagrams.iter().map(Vec::len).sum(),
            is_idr: packetized.is_idr,
        })
    }
}

#[cfg(test)]
#[path = "video_tests.rs"]
mod tests;
