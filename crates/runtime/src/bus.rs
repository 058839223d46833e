//! The iceoryx2 wiring: one iceoryx2 node per runtime thread, publish-subscribe
//! services named `skyframe/<instance>/<topic>`.
//!
//! Contract: every topic payload is a fixed-size `ZeroCopySend` type from
//! `skyframe-msgs` (camera frames: a fixed header plus a bounded `[u8]` slice),
//! so a publish is a copy into preallocated shared memory and never allocates.
//! Services keep no history and a small buffer: a reader wants the newest
//! sample, so [`Latest`] drains whatever arrived and keeps the last one.
//! Ports are `!Send` (`ipc::Service`): create them on the thread that uses them.

use std::fmt::Debug;

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use skyframe_msgs::{CAMERA_FRAME_MAX_BYTES, CameraFrameHeader, topics};

/// Samples a subscriber can hold between two reads; older ones are dropped
/// (safe overflow). "Newest sample" readers need 1; a command queue needs
/// every command of one tick (at most a few).
const SUBSCRIBER_BUFFER: usize = 16;
/// Enough for the loop, the simulator, the recorder and a few tools.
const MAX_PORTS: usize = 8;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("invalid iceoryx2 name `{name}`: {reason}")]
    Name { name: String, reason: String },
    #[error("cannot create the iceoryx2 node for instance `{instance}`: {reason}")]
    Node { instance: String, reason: String },
    #[error("cannot {action} service `{service}`: {reason}")]
    Service {
        service: String,
        action: &'static str,
        reason: String,
    },
    #[error(
        "camera frame of {width_px}x{height_px} px does not fit the {max} byte frame buffer or is not {expected} bytes"
    )]
    FrameSize {
        width_px: u32,
        height_px: u32,
        expected: usize,
        max: usize,
    },
}

fn service_error(service: &str, action: &'static str, reason: impl Debug) -> BusError {
    BusError::Service {
        service: service.to_string(),
        action,
        reason: format!("{reason:?}"),
    }
}

type Factory<T, H = ()> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, H>;

/// Whether an instance name is usable in service names: 1–64 of
/// `[A-Za-z0-9_-]`.
pub fn valid_instance(instance: &str) -> bool {
    (1..=64).contains(&instance.len())
        && instance
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// One instance's view of the topics, owned by one thread.
pub struct Bus {
    instance: String,
    node: Node<ipc::Service>,
}

impl Bus {
    /// Joins (or starts) the topics of `instance`; `node_name` names this
    /// participant in iceoryx2's tools.
    pub fn new(instance: &str, node_name: &str) -> Result<Self, BusError> {
        if !valid_instance(instance) {
            return Err(BusError::Name {
                name: instance.to_string(),
                reason: "an instance name is 1-64 characters of A-Z a-z 0-9 _ -".into(),
            });
        }
        // iceoryx2 warns on stderr when no config file exists; the defaults
        // are what skyframe wants. IOX2_LOG_LEVEL still overrides.
        set_log_level_from_env_or(LogLevel::Error);
        let name = format!("skyframe-{instance}-{node_name}");
        let node_name: NodeName = name.as_str().try_into().map_err(|e| BusError::Name {
            name: name.clone(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            // The runtime handles SIGTERM itself (it lands first).
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node {
                instance: instance.to_string(),
                reason: format!("{e:?}"),
            })?;
        Ok(Self {
            instance: instance.to_string(),
            node,
        })
    }

    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// True once SIGTERM or SIGINT arrived (iceoryx2's handler records it).
    pub fn termination_requested(&self) -> bool {
        self.node.wait(std::time::Duration::ZERO).is_err()
    }

    fn service_name(&self, topic: &str) -> Result<(String, ServiceName), BusError> {
        let full = topics::service_name(&self.instance, topic);
        let name: ServiceName = full.as_str().try_into().map_err(|e| BusError::Name {
            name: full.clone(),
            reason: format!("{e:?}"),
        })?;
        Ok((full, name))
    }

    fn typed_service<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<(String, Factory<T>), BusError> {
        let (full, name) = self.service_name(topic)?;
        let service = self
            .node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .history_size(0)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .max_publishers(MAX_PORTS)
            .max_subscribers(MAX_PORTS)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| service_error(&full, "open or create", e))?;
        Ok((full, service))
    }

    /// A publisher of `T` on `topic`.
    pub fn publisher<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<TopicPublisher<T>, BusError> {
        let (full, service) = self.typed_service::<T>(topic)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| service_error(&full, "create a publisher on", e))?;
        Ok(TopicPublisher {
            service: full,
            publisher,
        })
    }

    /// The subscriber port of `T` on `topic`, with its full service name.
    fn subscriber_port<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<(String, Subscriber<ipc::Service, T, ()>), BusError> {
        let (full, service) = self.typed_service::<T>(topic)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| service_error(&full, "subscribe to", e))?;
        Ok((full, subscriber))
    }

    /// A subscriber of `T` on `topic`, keeping the newest sample.
    pub fn subscriber<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Latest<T>, BusError> {
        let (full, subscriber) = self.subscriber_port::<T>(topic)?;
        Ok(Latest {
            service: full,
            subscriber,
            newest: None,
        })
    }

    /// A subscriber of `T` on `topic` that keeps every sample up to
    /// `SUBSCRIBER_BUFFER` between reads.
    pub fn queue<T: Debug + ZeroCopySend + Copy + 'static>(
        &self,
        topic: &str,
    ) -> Result<Queue<T>, BusError> {
        let (full, subscriber) = self.subscriber_port::<T>(topic)?;
        Ok(Queue {
            service: full,
            subscriber,
        })
    }

    fn frame_service(&self) -> Result<(String, Factory<[u8], CameraFrameHeader>), BusError> {
        let (full, name) = self.service_name(topics::CAMERA_FRAME)?;
        let service = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<CameraFrameHeader>()
            .history_size(0)
            .subscriber_max_buffer_size(1)
            .max_publishers(2)
            .max_subscribers(MAX_PORTS)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| service_error(&full, "open or create", e))?;
        Ok((full, service))
    }

    /// A publisher of camera frames, its buffers preallocated at the
    /// stream's full size.
    pub fn frame_publisher(&self) -> Result<FramePublisher, BusError> {
        let (full, service) = self.frame_service()?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(CAMERA_FRAME_MAX_BYTES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| service_error(&full, "create a publisher on", e))?;
        Ok(FramePublisher {
            service: full,
            publisher,
        })
    }

    /// A subscriber of camera frames.
    pub fn frame_subscriber(&self) -> Result<FrameSubscriber, BusError> {
        let (full, service) = self.frame_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| service_error(&full, "subscribe to", e))?;
        Ok(FrameSubscriber {
            service: full,
            subscriber,
        })
    }
}

/// Publishes `T` on one topic.
pub struct TopicPublisher<T: Debug + ZeroCopySend + 'static> {
    service: String,
    publisher: Publisher<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> TopicPublisher<T> {
    pub fn publish(&self, value: T) -> Result<(), BusError> {
        self.publisher
            .send_copy(value)
            .map(|_receivers| ())
            .map_err(|e| service_error(&self.service, "publish on", e))
    }
}

/// Subscribes to one topic and keeps its newest sample.
pub struct Latest<T: Debug + ZeroCopySend + 'static> {
    service: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
    newest: Option<T>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Latest<T> {
    /// Drains what arrived and returns the newest sample ever received
    /// (held across reads: an input that stops is seen as stale by its
    /// timestamp, not as missing).
    pub fn newest(&mut self) -> Result<Option<T>, BusError> {
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| service_error(&self.service, "receive from", e))?
        {
            self.newest = Some(*sample.payload());
        }
        Ok(self.newest)
    }
}

/// Subscribes to one topic and hands over every sample, in order (for
/// commands, where none may be skipped).
pub struct Queue<T: Debug + ZeroCopySend + 'static> {
    service: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
}

impl<T: Debug + ZeroCopySend + Copy + 'static> Queue<T> {
    /// Every sample that arrived since the last call, oldest first.
    pub fn drain(&mut self) -> Result<Vec<T>, BusError> {
        let mut samples = Vec::new();
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| service_error(&self.service, "receive from", e))?
        {
            samples.push(*sample.payload());
        }
        Ok(samples)
    }
}

/// Publishes camera frames.
pub struct FramePublisher {
    service: String,
    publisher: Publisher<ipc::Service, [u8], CameraFrameHeader>,
}

impl FramePublisher {
    /// Publishes a drone link's camera frame (its time, size and damaged
    /// macroblocks as the header).
    pub fn publish_frame(&self, frame: &skyframe_msgs::link::CameraFrame) -> Result<(), BusError> {
        self.publish(
            CameraFrameHeader {
                t_ns: frame.t_ns,
                width_px: frame.width_px,
                height_px: frame.height_px,
                damaged_mbs: frame.damaged_mbs,
            },
            &frame.bgr,
        )
    }

    pub fn publish(&self, header: CameraFrameHeader, bgr: &[u8]) -> Result<(), BusError> {
        let size_error = || BusError::FrameSize {
            width_px: header.width_px,
            height_px: header.height_px,
            expected: bgr.len(),
            max: CAMERA_FRAME_MAX_BYTES,
        };
        if header.payload_bytes().ok_or_else(size_error)? != bgr.len() {
            return Err(size_error());
        }
        let mut sample = self
            .publisher
            .loan_slice_uninit(bgr.len())
            .map_err(|e| service_error(&self.service, "loan a frame on", e))?;
        *sample.user_header_mut() = header;
        sample
            .write_from_slice(bgr)
            .send()
            .map(|_receivers| ())
            .map_err(|e| service_error(&self.service, "publish on", e))
    }
}

/// Receives camera frames.
pub struct FrameSubscriber {
    service: String,
    subscriber: Subscriber<ipc::Service, [u8], CameraFrameHeader>,
}

impl FrameSubscriber {
    /// The newest frame that arrived since the last call, copied out.
    pub fn take_newest(&mut self) -> Result<Option<(CameraFrameHeader, Vec<u8>)>, BusError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| service_error(&self.service, "receive from", e))?
        {
            newest = Some((*sample.user_header(), sample.payload().to_vec()));
        }
        Ok(newest)
    }
}
