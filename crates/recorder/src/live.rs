//! The live view: the recording's view channels served over the Foxglove
//! WebSocket protocol (the `foxglove` crate's server, which negotiates the
//! subprotocol `foxglove.sdk.v1`: the `foxglove.websocket.v1` messages under
//! their SDK name, schemas inline in `advertise`), for the Foxglove app to
//! connect to while the drone flies.
//!
//! Contract:
//! - The channels are the recording's view channels ([`ViewTopic::ALL`]: the
//!   same topics, schemas and encodings) and the messages are the same
//!   [`ViewMessage`] bytes the MCAP writer stores, with the same log times
//!   (the loop clock, seconds since the flight began).
//! - [`LiveFeed::offer`] never blocks beyond a short mutex: messages go into
//!   a queue of [`QUEUE_MESSAGES`]; when it is full the oldest is dropped and
//!   counted (newest wins). A sender thread drains the queue into the
//!   server, which queues per client again (its own backlog, oldest dropped)
//!   and writes to the sockets on its own tokio threads.
//! - The server has its own [`foxglove::Context`], so it sees only these
//!   channels, and it binds exactly the address it is given (loopback unless
//!   told otherwise; port 0 picks a free port, [`LiveServer::local_addr`]
//!   says which).
//! - "Sent" is when the sender thread hands the message to the server; the
//!   frame latency it measures is from the frame's capture time to then, on
//!   the flight clock it was given, and only while a client subscribes to the
//!   camera channel.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::JoinHandle;

use foxglove::{PartialMetadata, RawChannel, WebSocketServer, WebSocketServerHandle};

use crate::message::{ViewMessage, ViewTopic};

/// Messages queued for the sender thread before the oldest is dropped: a
/// couple of seconds of every channel at 30 Hz.
pub const QUEUE_MESSAGES: usize = 64;

/// Frame latencies kept for the percentiles (the first ones; an hour of
/// frames at 30 Hz).
const MAX_LATENCY_SAMPLES: usize = 108_000;

/// Now on the flight clock (the loop clock of the frames' `t_ns`), ns;
/// `None` while the flight has no real clock.
pub type FlightClock = Arc<dyn Fn() -> Option<u64> + Send + Sync>;

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error(
        "live view address {address:?} is not IP:PORT (e.g. 127.0.0.1:8765, or 0.0.0.0:8765 for every interface)"
    )]
    Address { address: String },
    #[error("cannot start the live view on {address}: {reason}")]
    Start { address: SocketAddr, reason: String },
    #[error("cannot start the live view's sender thread: {0}")]
    Thread(std::io::Error),
}

/// Parses a live-view address, `IP:PORT`.
pub fn parse_address(address: &str) -> Result<SocketAddr, LiveError> {
    address.parse().map_err(|_| LiveError::Address {
        address: address.to_string(),
    })
}

/// What the live view did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiveStats {
    /// Messages offered to the queue.
    pub offered: u64,
    /// Messages dropped because the queue was full.
    pub dropped: u64,
    /// Messages handed to the server.
    pub sent: u64,
    /// Camera frames' capture → send latency, ns, while a client watched.
    pub frame_latency_ns: Vec<u64>,
    /// The part of it after the frame was taken from the camera's bus
    /// (JPEG encoding, the live queue, the hand-off), ns, for frames offered
    /// with [`LiveFeed::offer_taken`].
    pub frame_since_taken_ns: Vec<u64>,
}

impl LiveStats {
    /// The `p`-th percentile (0–100, nearest rank) of the frame latency, ms.
    pub fn frame_latency_percentile_ms(&self, p: f64) -> Option<f64> {
        percentile_ms(&self.frame_latency_ns, p)
    }

    /// The `p`-th percentile of the frames' take → send time, ms.
    pub fn frame_since_taken_percentile_ms(&self, p: f64) -> Option<f64> {
        percentile_ms(&self.frame_since_taken_ns, p)
    }
}

/// Nearest rank, as `skyframe run --measure-jitter` reports its percentiles.
fn percentile_ms(values_ns: &[u64], p: f64) -> Option<f64> {
    let mut sorted = values_ns.to_vec();
    sorted.sort_unstable();
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    let index = rank.clamp(1, sorted.len().max(1)) - 1;
    sorted.get(index).map(|&ns| ns as f64 * 1e-6)
}

#[derive(Default)]
struct QueueState {
    /// Each with the flight-clock time its frame was taken, if given.
    messages: VecDeque<(ViewMessage, Option<u64>)>,
    closed: bool,
    offered: u64,
    dropped: u64,
}

#[derive(Default)]
struct Queue {
    state: Mutex<QueueState>,
    ready: Condvar,
}

impl Queue {
    fn lock(&self) -> std::sync::MutexGuard<'_, QueueState> {
        // A panicking holder leaves counters and a deque, both still valid.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The next message, waiting for one; `None` once closed and drained.
    fn next(&self) -> Option<(ViewMessage, Option<u64>)> {
        let mut state = self.lock();
        loop {
            if let Some(message) = state.messages.pop_front() {
                return Some(message);
            }
            if state.closed {
                return None;
            }
            state = self
                .ready
                .wait(state)
                .unwrap_or_else(PoisonError::into_inner);
        }
    }
}

/// The loop side of the live view: cheap to clone, never blocks.
#[derive(Clone)]
pub struct LiveFeed {
    queue: Arc<Queue>,
    flight_clock: Option<FlightClock>,
}

impl LiveFeed {
    /// Queues `message` for the clients; drops the oldest queued one when
    /// the queue is full.
    pub fn offer(&self, message: ViewMessage) {
        self.offer_taken(message, None);
    }

    /// Now on the flight clock, ns (`None` without a real one).
    pub fn now_ns(&self) -> Option<u64> {
        self.flight_clock.as_ref().and_then(|clock| clock())
    }

    /// As [`Self::offer`], for a camera frame taken from the camera's bus at
    /// `taken_ns` ([`Self::now_ns`]): its latency is also measured from there.
    pub fn offer_taken(&self, message: ViewMessage, taken_ns: Option<u64>) {
        let mut state = self.queue.lock();
        if state.closed {
            return;
        }
        state.offered += 1;
        if state.messages.len() >= QUEUE_MESSAGES {
            state.messages.pop_front();
            state.dropped += 1;
        }
        state.messages.push_back((message, taken_ns));
        drop(state);
        self.queue.ready.notify_one();
    }
}

impl std::fmt::Debug for LiveFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveFeed").finish_non_exhaustive()
    }
}

/// A running live view: the WebSocket server and its sender thread.
pub struct LiveServer {
    feed: LiveFeed,
    server: Option<WebSocketServerHandle>,
    sender: Option<JoinHandle<SenderCounts>>,
    local_addr: SocketAddr,
}

#[derive(Default)]
struct SenderCounts {
    sent: u64,
    frame_latency_ns: Vec<u64>,
    frame_since_taken_ns: Vec<u64>,
}

impl LiveServer {
    /// Binds `address` and starts serving the view channels. `flight_clock`
    /// (when given) measures the frames' capture → send latency.
    pub fn start(
        address: SocketAddr,
        flight_clock: Option<FlightClock>,
    ) -> Result<Self, LiveError> {
        let start_error = |reason: String| LiveError::Start { address, reason };
        let context = foxglove::Context::new();
        let channels = ViewTopic::ALL
            .into_iter()
            .map(|topic| {
                context
                    .channel_builder(topic.topic())
                    .message_encoding(topic.message_encoding())
                    .schema(topic.schema())
                    .build_raw()
                    .map_err(|error| start_error(format!("channel {}: {error}", topic.topic())))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let server = WebSocketServer::new()
            .context(&context)
            .name("skyframe")
            .bind(address.ip().to_string(), address.port())
            .start_blocking()
            .map_err(|error| start_error(error.to_string()))?;
        let local_addr = SocketAddr::new(address.ip(), server.port());
        let queue = Arc::new(Queue::default());
        let sender_queue = Arc::clone(&queue);
        let sender_clock = flight_clock.clone();
        let sender = std::thread::Builder::new()
            .name("skyframe-live".into())
            .spawn(move || {
                // The channels close when their context drops: it lives as
                // long as the thread that logs to them.
                let _context = context;
                send_thread(&sender_queue, &channels, sender_clock.as_ref())
            })
            .map_err(LiveError::Thread)?;
        Ok(Self {
            feed: LiveFeed {
                queue,
                flight_clock,
            },
            server: Some(server),
            sender: Some(sender),
            local_addr,
        })
    }

    /// The address it listens on (the port resolved when 0 was asked).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The `ws://` URL a client connects to.
    pub fn url(&self) -> String {
        format!("ws://{}", self.local_addr)
    }

    /// A handle that queues messages for the clients.
    pub fn feed(&self) -> LiveFeed {
        self.feed.clone()
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.server
            .as_ref()
            .map_or(0, |server| server.client_count())
    }

    /// Sends what is queued, closes the connections and says what it did.
    pub fn stop(mut self) -> LiveStats {
        self.shut_down()
    }

    fn shut_down(&mut self) -> LiveStats {
        {
            let mut state = self.feed.queue.lock();
            state.closed = true;
        }
        self.feed.queue.ready.notify_all();
        let counts = self
            .sender
            .take()
            .and_then(|sender| sender.join().ok())
            .unwrap_or_default();
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        let state = self.feed.queue.lock();
        LiveStats {
            offered: state.offered,
            dropped: state.dropped,
            sent: counts.sent,
            frame_latency_ns: counts.frame_latency_ns,
            frame_since_taken_ns: counts.frame_since_taken_ns,
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        if self.sender.is_some() || self.server.is_some() {
            self.shut_down();
        }
    }
}

fn send_thread(
    queue: &Queue,
    channels: &[Arc<RawChannel>],
    flight_clock: Option<&FlightClock>,
) -> SenderCounts {
    let mut counts = SenderCounts::default();
    while let Some((message, taken_ns)) = queue.next() {
        let Some(channel) = channels.get(message.topic.index()) else {
            continue;
        };
        let watched = channel.has_sinks();
        channel.log_with_meta(&message.data, PartialMetadata::with_log_time(message.t_ns));
        counts.sent += 1;
        if watched
            && message.topic == ViewTopic::CameraImage
            && counts.frame_latency_ns.len() < MAX_LATENCY_SAMPLES
            && let Some(now_ns) = flight_clock.and_then(|clock| clock())
        {
            counts
                .frame_latency_ns
                .push(now_ns.saturating_sub(message.t_ns));
            if let Some(taken_ns) = taken_ns {
                counts
                    .frame_since_taken_ns
                    .push(now_ns.saturating_sub(taken_ns));
            }
        }
    }
    counts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn message(t_ns: u64) -> ViewMessage {
        ViewMessage {
            topic: ViewTopic::Log,
            t_ns,
            data: vec![1, 2, 3],
        }
    }

    #[test]
    fn a_full_queue_drops_its_oldest_and_counts_it() {
        let feed = LiveFeed {
            queue: Arc::new(Queue::default()),
            flight_clock: None,
        };
        let offered = QUEUE_MESSAGES as u64 + 5;
        for t_ns in 0..offered {
            feed.offer(message(t_ns));
        }
        let state = feed.queue.lock();
        assert_eq!(state.offered, offered);
        assert_eq!(state.dropped, 5);
        let kept: Vec<u64> = state.messages.iter().map(|(m, _)| m.t_ns).collect();
        assert_eq!(kept, (5..offered).collect::<Vec<_>>());
    }

    #[test]
    fn a_closed_queue_is_drained_then_ends() {
        let queue = Queue::default();
        queue.lock().messages.push_back((message(7), None));
        queue.lock().closed = true;
        assert_eq!(queue.next().map(|(m, _)| m.t_ns), Some(7));
        assert_eq!(queue.next(), None);
    }

    #[test]
    fn a_bad_address_names_itself() {
        let error = parse_address("localhost:8765").expect_err("not an IP");
        assert!(error.to_string().contains("\"localhost:8765\""), "{error}");
        assert_eq!(
            parse_address("0.0.0.0:8765").expect("every interface"),
            SocketAddr::from(([0, 0, 0, 0], 8765))
        );
    }
}
