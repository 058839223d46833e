//! The real-time daemon's machinery: nodes, the loop clock, the deterministic
//! 30 Hz loop, iceoryx2 wiring, the recorder thread, replay and systemd
//! notification.
//!
//! Contract: this crate (with `msgs`' derives) is the only one that knows
//! iceoryx2, and `clock::RealClock` is skyframe's only wall-clock reader. The
//! loop's logic is a pure step ([`logic::LoopLogic`]) over an input snapshot;
//! the runtime hosts it live over iceoryx2 (real or simulated clock) and
//! [`replay`] hosts it offline on a recording, with the same results bit for
//! bit. Modules:
//! - [`clock`]: `Clock`, `RealClock` (absolute deadlines), `SimClock`;
//! - [`bebop_backend`]: the Bebop 2 driver as the loop's drone node;
//! - [`sim_backend`]: the simulated drone as the loop's drone node (the flight's truth kept);
//! - [`bus`]: iceoryx2 services `skyframe/<instance>/<topic>`;
//! - [`node`]: the `Node` trait;
//! - [`nodes`]: perception and slam-lite beside the loop (threads or processes);
//! - [`logic`]: `LoopInputs`, `LoopLogic`;
//! - [`runner`]: the tick scheduler, deadline misses, watchdog, stop;
//! - [`record`]: the recorder thread;
//! - [`live`]: the live view (Foxglove WebSocket) a flight feeds;
//! - [`replay`]: replay and bit-exact check;
//! - [`notify`]: systemd `READY=1` / `WATCHDOG=1`;
//! - [`realtime`]: `SCHED_FIFO` for the loop thread.

pub mod bebop_backend;
pub mod bus;
pub mod clock;
pub mod config;
pub mod daemon;
pub mod emulated;
pub mod live;
pub mod logic;
pub mod mission;
pub mod node;
pub mod nodes;
pub mod notify;
pub mod photos;
pub mod realtime;
pub mod record;
pub mod replay;
pub mod runner;
pub mod sim_backend;
