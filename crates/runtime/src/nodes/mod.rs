//! The heavy nodes beside the loop: perception (frames → detections) and
//! slam-lite (frames → pose), each on its own thread with its own [`Bus`], or
//! as its own process (`skyframe node NAME`) on the same instance's bus.
//!
//! Contract: a node never shares a lock, a channel or a thread with the
//! loop; it reads the camera frame topic and publishes its result topic over
//! iceoryx2, so the loop reads the newest result whenever it ticks and never
//! waits for one (a slow node makes its results older, never the loop late).
//! Every result carries the capture time (`t_ns`) of the frame it came from;
//! nothing here reads a clock (the poll pause is a sleep, not a time read).
//! Each node counts what it did in a `skyframe_msgs::NodeStatus` and
//! publishes it on its status topic (`topics::PERCEPTION_STATUS`,
//! `topics::SLAM_STATUS`) whenever it changes. [`NodeThread`] starts a node on a new
//! thread, waits until its ports exist (or returns why it could not start),
//! and stops it through a flag; [`run_until_stopped`] runs one on the calling
//! thread, for the separate process. The `[perception]` and `[slam]` config
//! tables are parsed here ([`PerceptionSection`], [`SlamSection`]).

mod perception;
mod section;
mod slam;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use skyframe_msgs::NodeStatus;

pub use perception::{PerceptionNode, detections_message};
pub use section::{PerceptionSection, RunAs, SlamSection};
pub use slam::{SlamNode, lost_pose};

use crate::bus::{Bus, BusError, TopicPublisher};

/// How long an idle node (or the recorder thread) sleeps before it looks for a
/// new frame again. Frames come at most at 30 Hz (33 ms apart), so 2 ms adds
/// little latency and keeps an idle node's CPU use negligible.
pub(crate) const POLL_INTERVAL: Duration = Duration::from_millis(2);

/// Why a node could not start or had to stop.
#[derive(Debug, thiserror::Error)]
pub enum NodeRunError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("[perception]: {0}")]
    Perception(#[from] skyframe_perception::PerceptionError),
    #[error("[slam]: {0}")]
    Slam(#[from] skyframe_slam_lite::SlamError),
    #[error("[slam] camera = {path:?}: {reason}")]
    Camera { path: String, reason: String },
    #[error("[{node}] is not enabled in the config")]
    NotEnabled { node: &'static str },
    #[error("cannot start the {node} thread: {source}")]
    Spawn {
        node: &'static str,
        source: std::io::Error,
    },
    #[error("the {node} thread panicked")]
    Panicked { node: &'static str },
}

/// The counters a node keeps, readable from any thread.
#[derive(Debug, Default)]
pub struct NodeCounters {
    t_ns: AtomicU64,
    frames_received: AtomicU64,
    results_published: AtomicU64,
    frames_dropped: AtomicU64,
    frame_errors: AtomicU64,
}

impl NodeCounters {
    pub fn snapshot(&self) -> NodeStatus {
        NodeStatus {
            t_ns: self.t_ns.load(Ordering::Relaxed),
            frames_received: self.frames_received.load(Ordering::Relaxed),
            results_published: self.results_published.load(Ordering::Relaxed),
            frames_dropped: self.frames_dropped.load(Ordering::Relaxed),
            frame_errors: self.frame_errors.load(Ordering::Relaxed),
        }
    }

    fn received(&self, t_ns: u64) {
        self.t_ns.store(t_ns, Ordering::Relaxed);
        self.frames_received.fetch_add(1, Ordering::Relaxed);
    }

    fn published(&self) {
        self.results_published.fetch_add(1, Ordering::Relaxed);
    }

    fn set_dropped(&self, dropped: u64) {
        self.frames_dropped.store(dropped, Ordering::Relaxed);
    }

    fn frame_error(&self) {
        self.frame_errors.fetch_add(1, Ordering::Relaxed);
    }
}

/// One node's work, polled by [`run_until_stopped`] on the node's thread.
pub trait BesideLoop {
    fn name(&self) -> &'static str;
    fn bus(&self) -> &Bus;
    /// Takes a new frame and publishes finished results, without waiting for
    /// either. Returns whether anything happened (else the caller pauses).
    /// Errors are fatal (the bus failed); a bad frame is counted instead.
    fn poll(&mut self, counters: &NodeCounters) -> Result<bool, NodeRunError>;
}

/// Runs `node` on this thread until `stop` is set or, with `watch_signals`,
/// SIGTERM/SIGINT arrives; publishes its status on `status` whenever it
/// changes. Returns the final counters.
pub fn run_until_stopped(
    node: &mut dyn BesideLoop,
    status: &TopicPublisher<NodeStatus>,
    counters: &NodeCounters,
    stop: &AtomicBool,
    watch_signals: bool,
) -> Result<NodeStatus, NodeRunError> {
    let mut last = None;
    loop {
        let signalled = watch_signals && node.bus().termination_requested();
        if stop.load(Ordering::SeqCst) || signalled {
            break;
        }
        let busy = node.poll(counters)?;
        let now = counters.snapshot();
        if last != Some(now) {
            status.publish(now)?;
            last = Some(now);
        }
        if !busy {
            std::thread::sleep(POLL_INTERVAL);
        }
    }
    tracing::info!(node = node.name(), status = ?counters.snapshot(), "node stopped");
    Ok(counters.snapshot())
}

/// A node running on its own thread.
pub struct NodeThread {
    name: &'static str,
    stop: Arc<AtomicBool>,
    counters: Arc<NodeCounters>,
    thread: Option<JoinHandle<Result<NodeStatus, NodeRunError>>>,
}

impl NodeThread {
    /// Starts a thread that builds its node with `build` (on that thread:
    /// iceoryx2 ports are `!Send`) and runs it. Returns once the node's ports
    /// exist, or with the error that kept it from starting.
    pub fn spawn<N, B>(name: &'static str, build: B) -> Result<Self, NodeRunError>
    where
        N: BesideLoop,
        B: FnOnce() -> Result<(N, TopicPublisher<NodeStatus>), NodeRunError> + Send + 'static,
    {
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(NodeCounters::default());
        let (ready_tx, ready_rx) = mpsc::sync_channel::<Result<(), NodeRunError>>(1);
        let thread_stop = Arc::clone(&stop);
        let thread_counters = Arc::clone(&counters);
        let thread = std::thread::Builder::new()
            .name(format!("node-{name}"))
            .spawn(move || {
                let (mut node, status) = match build() {
                    Ok(built) => {
                        // The receiver waits for this one message.
                        let _ = ready_tx.send(Ok(()));
                        built
                    }
                    Err(error) => {
                        let _ = ready_tx.send(Err(error));
                        return Ok(NodeStatus::default());
                    }
                };
                // The loop handles SIGTERM; a thread node stops on the flag.
                let result =
                    run_until_stopped(&mut node, &status, &thread_counters, &thread_stop, false);
                // Said now, not only when the daemon stops: the loop flies on
                // without this node's results until then.
                if let Err(error) = &result {
                    tracing::error!(node = name, %error, "node failed; its topic goes stale");
                }
                result
            })
            .map_err(|source| NodeRunError::Spawn { node: name, source })?;
        match ready_rx.recv() {
            Ok(Ok(())) => Ok(Self {
                name,
                stop,
                counters,
                thread: Some(thread),
            }),
            Ok(Err(error)) => {
                let _ = thread.join();
                Err(error)
            }
            // The thread died before it could report: it panicked.
            Err(mpsc::RecvError) => {
                let _ = thread.join();
                Err(NodeRunError::Panicked { node: name })
            }
        }
    }

    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The node's counters now.
    pub fn status(&self) -> NodeStatus {
        self.counters.snapshot()
    }

    /// Stops the node and waits for its thread; its final counters.
    pub fn stop(mut self) -> Result<NodeStatus, NodeRunError> {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> Result<NodeStatus, NodeRunError> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take() {
            Some(thread) => thread
                .join()
                .map_err(|_| NodeRunError::Panicked { node: self.name })?,
            None => Ok(self.counters.snapshot()),
        }
    }
}

impl Drop for NodeThread {
    fn drop(&mut self) {
        if let Err(error) = self.stop_and_join() {
            tracing::error!(node = self.name, %error, "node ended with an error");
        }
    }
}

/// Starts the nodes the config enables with `run_as = "thread"`, in the
/// order perception, slam.
pub fn start_threads(
    instance: &str,
    perception: &PerceptionSection,
    slam: &SlamSection,
) -> Result<Vec<NodeThread>, NodeRunError> {
    let mut threads = Vec::new();
    if perception.enabled && perception.run_as == RunAs::Thread {
        threads.push(PerceptionNode::spawn_from_config(instance, perception)?);
    }
    if slam.enabled && slam.run_as == RunAs::Thread {
        threads.push(SlamNode::spawn_from_config(instance, slam)?);
    }
    Ok(threads)
}
