//! The live view as the daemon, `sim` and `replay` run it: the recorder
//! crate's [`LiveServer`] plus the flight clock its frame latency is measured
//! on.
//!
//! Contract: [`LiveView::start`] binds the address at once (a bad or taken
//! address fails before anything flies); [`LiveHandle`] is what a flight
//! takes (the recorder thread's [`LiveFeed`], and the slot the flight puts its
//! real clock into when it starts). A flight on the simulated clock leaves
//! the slot empty: its frames have no real capture time, so no latency is
//! measured. Nothing here can block the loop: the loop never touches the
//! live view, the recorder thread only offers to its queue.

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};

use skyframe_recorder::live::{LiveError, LiveFeed, LiveServer, LiveStats};

use crate::clock::{Clock, RealClock};

/// A running live view.
pub struct LiveView {
    server: LiveServer,
    clock: Arc<OnceLock<RealClock>>,
}

impl LiveView {
    /// Starts serving on `address` (port 0: a free port, see [`Self::url`]).
    pub fn start(address: SocketAddr) -> Result<Self, LiveError> {
        let clock: Arc<OnceLock<RealClock>> = Arc::new(OnceLock::new());
        let reader = Arc::clone(&clock);
        let flight_clock = Arc::new(move || reader.get().map(Clock::now_ns));
        let server = LiveServer::start(address, Some(flight_clock))?;
        Ok(Self { server, clock })
    }

    /// What a flight takes to feed it.
    pub fn handle(&self) -> LiveHandle {
        LiveHandle {
            feed: self.server.feed(),
            clock: Arc::clone(&self.clock),
        }
    }

    /// The `ws://` URL to open in Foxglove.
    pub fn url(&self) -> String {
        self.server.url()
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.server.client_count()
    }

    /// Sends what is queued, closes the connections, says what it did.
    pub fn stop(self) -> LiveStats {
        self.server.stop()
    }
}

/// A flight's side of the live view.
#[derive(Debug, Clone)]
pub struct LiveHandle {
    feed: LiveFeed,
    clock: Arc<OnceLock<RealClock>>,
}

impl LiveHandle {
    /// The queue the recorder thread offers the view messages to.
    pub fn feed(&self) -> LiveFeed {
        self.feed.clone()
    }

    /// The flight runs on `clock` (its frames' capture times are on it).
    /// The first flight's clock stays.
    pub fn flight_clock(&self, clock: &RealClock) {
        let _first = self.clock.set(clock.clone());
    }
}

impl std::fmt::Debug for LiveView {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveView")
            .field("url", &self.url())
            .finish_non_exhaustive()
    }
}
