//! `rsca/<instance>/telemetry`: one [`TelemetryRecord`] per step per session, for monitors.
//!
//! Either side may start first (both open or create the service with the same limits). A
//! monitor that lags loses the oldest records (safe overflow), never slows the daemon.

use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;

use thiserror::Error;

use crate::Ipc;
use crate::protocol::{
    InstanceNameError, TelemetryRecord, telemetry_service_name, validate_instance,
};
use crate::services::{
    TELEMETRY_BUFFER, TelemetryService, create_node, ipc_err, service_name, telemetry_pubsub,
};

/// A telemetry port could not be made or used.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TelemetryError {
    /// The instance name is invalid.
    #[error(transparent)]
    Instance(#[from] InstanceNameError),
    /// iceoryx2 failed.
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

/// Publishes telemetry records (the daemon side).
pub struct TelemetryPublisher {
    publisher: Publisher<Ipc, TelemetryRecord, ()>,
    _service: TelemetryService,
    _node: Option<Node<Ipc>>,
}

impl core::fmt::Debug for TelemetryPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TelemetryPublisher").finish_non_exhaustive()
    }
}

impl TelemetryPublisher {
    /// A publisher with its own node.
    pub fn new(instance: &str) -> Result<Self, TelemetryError> {
        validate_instance(instance)?;
        let node = create_node("rsca-telemetry").map_err(TelemetryError::Ipc)?;
        let mut p = Self::on_node(&node, instance)?;
        p._node = Some(node);
        Ok(p)
    }

    /// A publisher on an existing node.
    pub fn on_node(node: &Node<Ipc>, instance: &str) -> Result<Self, TelemetryError> {
        validate_instance(instance)?;
        let name = service_name(&telemetry_service_name(instance)).map_err(TelemetryError::Ipc)?;
        let service = telemetry_pubsub(node, &name)
            .open_or_create()
            .map_err(ipc_err("telemetry service"))
            .map_err(TelemetryError::Ipc)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(ipc_err("telemetry publisher"))
            .map_err(TelemetryError::Ipc)?;
        Ok(TelemetryPublisher {
            publisher,
            _service: service,
            _node: None,
        })
    }

    /// Publishes one record (copied into shared memory); returns the number of monitors
    /// that received it.
    pub fn publish(&self, record: &TelemetryRecord) -> Result<usize, TelemetryError> {
        self.publisher
            .send_copy(*record)
            .map_err(ipc_err("telemetry send"))
            .map_err(TelemetryError::Ipc)
    }
}

/// Receives telemetry records (a monitor).
pub struct TelemetrySubscriber {
    subscriber: Subscriber<Ipc, TelemetryRecord, ()>,
    _service: TelemetryService,
    _node: Node<Ipc>,
}

impl core::fmt::Debug for TelemetrySubscriber {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("TelemetrySubscriber")
            .finish_non_exhaustive()
    }
}

impl TelemetrySubscriber {
    /// Subscribes to an instance's telemetry (creating the service if no daemon runs yet).
    pub fn new(instance: &str) -> Result<Self, TelemetryError> {
        validate_instance(instance)?;
        let node = create_node("rsca-monitor").map_err(TelemetryError::Ipc)?;
        let name = service_name(&telemetry_service_name(instance)).map_err(TelemetryError::Ipc)?;
        let service = telemetry_pubsub(&node, &name)
            .open_or_create()
            .map_err(ipc_err("telemetry service"))
            .map_err(TelemetryError::Ipc)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(TELEMETRY_BUFFER)
            .create()
            .map_err(ipc_err("telemetry subscriber"))
            .map_err(TelemetryError::Ipc)?;
        Ok(TelemetrySubscriber {
            subscriber,
            _service: service,
            _node: node,
        })
    }

    /// The next record, if any.
    pub fn try_recv(&self) -> Result<Option<TelemetryRecord>, TelemetryError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(ipc_err("telemetry receive"))
            .map_err(TelemetryError::Ipc)?
            .map(|s| *s.payload()))
    }

    /// Appends every pending record to `out`; returns how many.
    pub fn drain_into(&self, out: &mut Vec<TelemetryRecord>) -> Result<usize, TelemetryError> {
        let mut n = 0;
        while let Some(r) = self.try_recv()? {
            out.push(r);
            n += 1;
        }
        Ok(n)
    }
}
