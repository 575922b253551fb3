//! The daemon's monitoring services: `rsca/<instance>/telemetry`, one [`TelemetryRecord`] per
//! step per session, and `rsca/<instance>/counters`, one [`SessionCounters`] per session every
//! counters period and at its end.
//!
//! Either side may start first (both open or create a service with the same limits). A
//! monitor that lags loses the oldest records (safe overflow), never slows the daemon.

use iceoryx2::node::Node;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;

use thiserror::Error;

use crate::Ipc;
use crate::protocol::{
    InstanceNameError, SessionCounters, TelemetryRecord, counters_service_name,
    telemetry_service_name, validate_instance,
};
use crate::services::{
    RecordService, TELEMETRY_BUFFER, create_node, ipc_err, record_pubsub, service_name,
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

/// A record type of a monitoring service: fixed size, `#[repr(C)]`, named for iceoryx2.
pub trait MonitorRecord: Copy + core::fmt::Debug + ZeroCopySend + 'static {
    /// The service the records travel on.
    fn service_name(instance: &str) -> String;
}

impl MonitorRecord for TelemetryRecord {
    fn service_name(instance: &str) -> String {
        telemetry_service_name(instance)
    }
}

impl MonitorRecord for SessionCounters {
    fn service_name(instance: &str) -> String {
        counters_service_name(instance)
    }
}

/// Publishes monitoring records (the daemon side).
pub struct RecordPublisher<T: MonitorRecord> {
    publisher: Publisher<Ipc, T, ()>,
    _service: RecordService<T>,
    _node: Option<Node<Ipc>>,
}

/// Publishes [`TelemetryRecord`]s.
pub type TelemetryPublisher = RecordPublisher<TelemetryRecord>;
/// Publishes [`SessionCounters`].
pub type CountersPublisher = RecordPublisher<SessionCounters>;

impl<T: MonitorRecord> core::fmt::Debug for RecordPublisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecordPublisher").finish_non_exhaustive()
    }
}

impl<T: MonitorRecord> RecordPublisher<T> {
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
        let name = service_name(&T::service_name(instance)).map_err(TelemetryError::Ipc)?;
        let service = record_pubsub::<T>(node, &name)
            .open_or_create()
            .map_err(ipc_err("monitor service"))
            .map_err(TelemetryError::Ipc)?;
        let publisher = service
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(ipc_err("monitor publisher"))
            .map_err(TelemetryError::Ipc)?;
        Ok(RecordPublisher {
            publisher,
            _service: service,
            _node: None,
        })
    }

    /// Publishes one record (copied into shared memory); returns the number of monitors
    /// that received it.
    pub fn publish(&self, record: &T) -> Result<usize, TelemetryError> {
        self.publisher
            .send_copy(*record)
            .map_err(ipc_err("monitor send"))
            .map_err(TelemetryError::Ipc)
    }
}

/// Receives monitoring records (a monitor).
pub struct RecordSubscriber<T: MonitorRecord> {
    subscriber: Subscriber<Ipc, T, ()>,
    _service: RecordService<T>,
    _node: Node<Ipc>,
}

/// Receives [`TelemetryRecord`]s.
pub type TelemetrySubscriber = RecordSubscriber<TelemetryRecord>;
/// Receives [`SessionCounters`].
pub type CountersSubscriber = RecordSubscriber<SessionCounters>;

impl<T: MonitorRecord> core::fmt::Debug for RecordSubscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("RecordSubscriber").finish_non_exhaustive()
    }
}

impl<T: MonitorRecord> RecordSubscriber<T> {
    /// Subscribes to an instance's records (creating the service if no daemon runs yet).
    pub fn new(instance: &str) -> Result<Self, TelemetryError> {
        validate_instance(instance)?;
        let node = create_node("rsca-monitor").map_err(TelemetryError::Ipc)?;
        let name = service_name(&T::service_name(instance)).map_err(TelemetryError::Ipc)?;
        let service = record_pubsub::<T>(&node, &name)
            .open_or_create()
            .map_err(ipc_err("monitor service"))
            .map_err(TelemetryError::Ipc)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(TELEMETRY_BUFFER)
            .create()
            .map_err(ipc_err("monitor subscriber"))
            .map_err(TelemetryError::Ipc)?;
        Ok(RecordSubscriber {
            subscriber,
            _service: service,
            _node: node,
        })
    }

    /// The next record, if any.
    pub fn try_recv(&self) -> Result<Option<T>, TelemetryError> {
        Ok(self
            .subscriber
            .receive()
            .map_err(ipc_err("monitor receive"))
            .map_err(TelemetryError::Ipc)?
            .map(|s| *s.payload()))
    }

    /// Appends every pending record to `out`; returns how many.
    pub fn drain_into(&self, out: &mut Vec<T>) -> Result<usize, TelemetryError> {
        let mut n = 0;
        while let Some(r) = self.try_recv()? {
            out.push(r);
            n += 1;
        }
        Ok(n)
    }
}
