//! Parrot Bebop 2 over its real protocol (ARSDK3): codec, session, driver,
//! emulator and video.
//!
//! Contract: the codec is pure — bytes in, typed values out, and back,
//! exactly as `docs/bebop-wire.md` (§2 ARNetworkAL, §3 ARCommands)
//! describes the wire. [`frame`] splits a UDP datagram into ARNetworkAL
//! frames (several per datagram, the size field validated) and builds
//! acknowledgements; [`command`] and [`event`] encode and decode the
//! ARCommands payload of one frame, controller→drone and drone→controller.
//! No input bytes make any function here panic: malformed input yields a
//! typed error naming the offending field, and unknown `(project, class,
//! command)` events decode to [`Event::Unknown`] so the caller can skip them
//! (their frame is still acked).
//!
//! Above it, still pure and driven by an injected `now`: [`transport`]
//! (sequence counters, duplicate window, stop-and-wait acks), [`handshake`]
//! (the TCP 44444 JSON), [`session`] (the controller's state machine: acks,
//! pings, 40 Hz PCMD, link watchdog, failsafe gates), [`emulator`] (the
//! drone's side flying any `DroneLink` world) and [`faults`] (seeded fault
//! injection). The thin shells that open sockets and threads — this is the
//! only crate that talks to a drone — are [`driver`] (`Bebop2`, the real
//! drone's `DroneLink`) and [`emulator_server`], plus the video modules and
//! [`media`] (the drone's photos over FTP).

pub mod command;
pub mod driver;
pub mod emulator;
#[cfg(feature = "emulator-media")]
pub mod emulator_media;
pub mod emulator_server;
pub mod event;
pub mod faults;
pub mod frame;
#[cfg(any(test, feature = "fuzzing"))]
pub mod fuzz_checks;
#[cfg(feature = "video")]
pub mod h264;
pub mod handshake;
pub mod media;
pub mod rtp;
pub mod session;
pub mod transport;
#[cfg(feature = "video")]
pub mod video;
mod wire;

#[cfg(test)]
mod golden_tests;
#[cfg(test)]
mod loopback_tests;

pub use command::{Command, Pcmd, VideoStreamMode};
pub use event::{
    AlertState, DisconnectionCause, Event, PictureEvent, PictureEventError, PictureState,
    PictureStateError, SettingRange, VideoEnableState,
};
pub use frame::{Frame, FrameError, FrameType, Frames, ack_for, buffer, encode_datagram, frames};
pub use wire::{CommandId, DecodeError, EncodeError, Message};
