//! The iceoryx2 builder chains of every rsca service, in one place so that the side that
//! creates a service and the side that opens it name the same limits.

use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::prelude::{EventId, NodeName, ServiceName, SignalHandlingMode};
use iceoryx2::service::builder::event::Builder as EventBuilder;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;

use crate::Ipc;
use crate::protocol::{
    ActHeader, EVENT_ID_MAX, EVENT_NOTIFIER_DEAD, EVENT_NOTIFIER_DROPPED, HelloHeader, ObsHeader,
    SESSION_BUFFER,
};

/// Publish-subscribe service of one session direction.
pub(crate) type SessionPubSub<H> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [f32], H>;
/// The `obs` data service.
pub(crate) type ObsService = SessionPubSub<ObsHeader>;
/// The `act` data service.
pub(crate) type ActService = SessionPubSub<ActHeader>;
/// The `hello` data service.
pub(crate) type HelloService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], HelloHeader>;
/// A monitoring service (`telemetry`, `counters`) of fixed-size records.
pub(crate) type RecordService<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
/// Any event service.
pub(crate) type EventService = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// Publishers per session channel: the owner plus one spare (a conformance tool reusing an
/// id, or a daemon thread sending SHUTDOWN).
pub(crate) const SESSION_MAX_PUBLISHERS: usize = 2;
/// Subscribers per session channel.
pub(crate) const SESSION_MAX_SUBSCRIBERS: usize = 2;
/// Nodes that may hold a session service open.
pub(crate) const SESSION_MAX_NODES: usize = 4;
/// Samples a subscriber may hold at once.
pub(crate) const SESSION_MAX_BORROWED: usize = 2;
/// Subscribers of `hello` (the daemon; one spare for tools).
pub(crate) const HELLO_MAX_SUBSCRIBERS: usize = 2;
/// Subscriber buffer of `hello`, per publisher.
pub(crate) const HELLO_BUFFER: usize = 2;
/// Publishers of `telemetry` (daemon threads).
pub(crate) const TELEMETRY_MAX_PUBLISHERS: usize = 8;
/// Subscribers of `telemetry` (monitors).
pub(crate) const TELEMETRY_MAX_SUBSCRIBERS: usize = 8;
/// Subscriber buffer of `telemetry`; the oldest record is dropped when a monitor lags.
pub(crate) const TELEMETRY_BUFFER: usize = 1024;

/// Turns any iceoryx2 failure into a message with context.
pub(crate) fn ipc_err<E: core::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> String {
    move |e| format!("{what}: {e:?}")
}

pub(crate) fn service_name(name: &str) -> Result<ServiceName, String> {
    ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}"))
}

/// A node with signal handling disabled: rsca never waits on a node, and a library must not
/// change its host process's SIGINT/SIGTERM behaviour (the daemon's WaitSet opts in itself).
pub(crate) fn create_node(name: &str) -> Result<Node<Ipc>, String> {
    let node_name = NodeName::new(name).map_err(|e| format!("node name {name:?}: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(ipc_err("create node"))
}

/// The data service of one session direction, with its limits.
pub(crate) fn session_pubsub<H>(
    node: &Node<Ipc>,
    name: &ServiceName,
) -> PubSubBuilder<[f32], H, Ipc>
where
    H: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend,
{
    node.service_builder(name)
        .publish_subscribe::<[f32]>()
        .user_header::<H>()
        .max_publishers(SESSION_MAX_PUBLISHERS)
        .max_subscribers(SESSION_MAX_SUBSCRIBERS)
        .max_nodes(SESSION_MAX_NODES)
        .subscriber_max_buffer_size(SESSION_BUFFER)
        .subscriber_max_borrowed_samples(SESSION_MAX_BORROWED)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// The companion event service of one session direction, with its limits.
pub(crate) fn session_event(node: &Node<Ipc>, name: &ServiceName) -> EventBuilder<Ipc> {
    node.service_builder(name)
        .event()
        .max_notifiers(SESSION_MAX_PUBLISHERS)
        .max_listeners(SESSION_MAX_SUBSCRIBERS)
        .max_nodes(SESSION_MAX_NODES)
        .event_id_max_value(EVENT_ID_MAX)
        .disable_notifier_created_event()
        .notifier_dropped_event(EventId::new(EVENT_NOTIFIER_DROPPED))
        .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD))
}

/// `hello` as the daemon creates it.
pub(crate) fn hello_pubsub_create(
    node: &Node<Ipc>,
    name: &ServiceName,
    max_connecting: usize,
) -> PubSubBuilder<[u8], HelloHeader, Ipc> {
    node.service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<HelloHeader>()
        .max_publishers(max_connecting)
        .max_subscribers(HELLO_MAX_SUBSCRIBERS)
        .max_nodes(max_connecting + HELLO_MAX_SUBSCRIBERS + 2)
        .subscriber_max_buffer_size(HELLO_BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// `hello`'s event service as the daemon creates it.
pub(crate) fn hello_event_create(
    node: &Node<Ipc>,
    name: &ServiceName,
    max_connecting: usize,
) -> EventBuilder<Ipc> {
    node.service_builder(name)
        .event()
        .max_notifiers(max_connecting)
        .max_listeners(HELLO_MAX_SUBSCRIBERS)
        .max_nodes(max_connecting + HELLO_MAX_SUBSCRIBERS + 2)
        .event_id_max_value(EVENT_ID_MAX)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
}

/// `telemetry`, opened or created by either side.
pub(crate) fn record_pubsub<T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static>(
    node: &Node<Ipc>,
    name: &ServiceName,
) -> PubSubBuilder<T, (), Ipc> {
    node.service_builder(name)
        .publish_subscribe::<T>()
        .max_publishers(TELEMETRY_MAX_PUBLISHERS)
        .max_subscribers(TELEMETRY_MAX_SUBSCRIBERS)
        .max_nodes(TELEMETRY_MAX_PUBLISHERS + TELEMETRY_MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(TELEMETRY_BUFFER)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// Whether a process exists (`kill(pid, 0)`; EPERM: it exists, another user's).
pub(crate) fn process_alive(pid: i32) -> bool {
    // SAFETY: signal 0 sends nothing; it only checks that the process exists.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Whether every port reported by `list` belongs to a live process (false when there is none
/// or a process cannot be told): then the iceoryx2 dead-node cleanup, which parses the
/// details file of every node on the machine, can be skipped.
pub(crate) fn owners_alive(
    list: impl FnOnce(&mut dyn FnMut(iceoryx2::identifiers::UniqueNodeId)),
) -> bool {
    let (mut any, mut all) = (false, true);
    list(&mut |node| {
        any = true;
        all &= node
            .pid::<crate::Ipc>()
            .is_ok_and(|p| process_alive(p.value()));
    });
    any && all
}
