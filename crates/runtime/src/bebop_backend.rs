//! The real Bebop 2 (or anything speaking its protocol, such as `skyframe
//! emulate`) behind the bus.
//!
//! Contract: [`BebopBackend`] is the `Bebop2` driver as a [`Node`], the
//! counterpart of `sim_backend::SimBackend`. Each tick it drains the loop's
//! command queue into the driver (a pilot command is held by the driver's
//! own 40 Hz timer, which falls back to hover when the loop goes quiet for
//! 200 ms), then polls it and publishes the telemetry and the newest decoded
//! camera frame. It publishes no pose and no detections: on a real drone
//! those come from the slam-lite and perception nodes, which read the frames
//! published here. Telemetry stops while the link is down, so the loop's
//! failsafe sees the silence; the driver's own failsafe (hover while the
//! link is not healthy, land on a critical battery) is in docs/bebop.md.
//! When the backend is dropped (the daemon ends) it logs the video and link
//! counters once, at `info` (frames decoded of the datagrams received, lost
//! packets, concealed frames, sessions), so a flight's video health is on
//! record. The photos the driver downloads (on its own thread) are logged
//! and kept in the [`PhotoLog`] each tick; on drop the backend waits for the
//! downloads under way (bounded by their timeouts) and keeps those too.

use skyframe_bebop::driver::{Bebop2, Bebop2Config, DriverError};
use skyframe_msgs::link::DroneLink;
use skyframe_msgs::{DroneCommandMsg, TelemetryMsg, Tick, topics};

use crate::bus::{Bus, BusError, FramePublisher, Queue, TopicPublisher};
use crate::node::{Node, NodeError};
use crate::photos::PhotoLog;

#[derive(Debug, thiserror::Error)]
pub enum BebopBackendError {
    #[error(transparent)]
    Driver(#[from] DriverError),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Command(#[from] skyframe_msgs::UnknownCommandKind),
}

/// The Bebop 2 behind the bus.
pub struct BebopBackend {
    link: Bebop2,
    /// Kept alive for the ports below.
    _bus: Bus,
    commands: Queue<DroneCommandMsg>,
    telemetry: TopicPublisher<TelemetryMsg>,
    frames: FramePublisher,
    photos: PhotoLog,
}

impl BebopBackend {
    /// Connect to the drone `config` names (handshake, start-up sequence,
    /// video, the photo thread) and open the ports on `instance`'s bus; the
    /// photo outcomes go to `photos`.
    pub fn connect(
        instance: &str,
        config: &Bebop2Config,
        photos: PhotoLog,
    ) -> Result<Self, BebopBackendError> {
        let link = Bebop2::connect(config)?;
        tracing::info!(
            address = %config.address,
            d2c_port = link.local_port(),
            "connected to the Bebop 2"
        );
        let bus = Bus::new(instance, "bebop")?;
        Ok(Self {
            link,
            commands: bus.queue(topics::COMMAND)?,
            telemetry: bus.publisher(topics::TELEMETRY)?,
            frames: bus.frame_publisher()?,
            photos,
            _bus: bus,
        })
    }

    /// The driver, for its link state and counters.
    pub fn link(&self) -> &Bebop2 {
        &self.link
    }

    fn step_inner(&mut self, tick: Tick) -> Result<(), BebopBackendError> {
        for message in self.commands.drain()? {
            if let Some(command) = message.command()? {
                self.link.send(tick, command)?;
            }
        }
        let inputs = self.link.poll(tick)?;
        self.photos.add(self.link.take_photo_reports());
        if let Some(telemetry) = inputs.telemetry {
            self.telemetry.publish(TelemetryMsg::from(telemetry))?;
        }
        if let Some(frame) = inputs.frame {
            self.frames.publish_frame(&frame)?;
        }
        Ok(())
    }
}

impl Drop for BebopBackend {
    fn drop(&mut self) {
        self.photos.add(self.link.finish_photos());
        let link = self.link.stats();
        let sessions = self.link.sessions();
        match self.link.video_stats() {
            Some(video) => tracing::info!(
                frames_decoded = video.frames_decoded,
                frames_concealed = video.frames_concealed,
                frames_taken = video.frames_taken,
                decode_errors = video.decode_errors,
                dropped_decoder_busy = video.dropped_decoder_busy,
                video_datagrams = video.datagrams,
                lost_packets = video.depacketizer.lost_packets,
                access_units = video.depacketizer.access_units,
                sessions,
                ?link,
                "bebop link closed"
            ),
            None => tracing::info!(sessions, ?link, "bebop link closed (no video)"),
        }
    }
}

impl Node for BebopBackend {
    fn name(&self) -> &'static str {
        "bebop"
    }

    fn step(&mut self, tick: Tick) -> Result<(), NodeError> {
        self.step_inner(tick)
            .map_err(|error| NodeError::new("bebop", "step", error))
    }
}
