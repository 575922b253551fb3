//! # rsca-ipc — the rsca wire protocol over iceoryx2
//!
//! Simulators (clients) send observations, the rsca daemon answers actions, through iceoryx2
//! zero-copy shared memory. The full contract, byte by byte, for writing a client in another
//! language is `docs/protocol.md` at the root of the repository, rendered here as
//! [`protocol_doc`]. In short:
//!
//! - Services live under `rsca/<instance>/…` ([`protocol::validate_instance`]:
//!   `[A-Za-z0-9_-]{1,32}`, default [`DEFAULT_INSTANCE`]).
//! - `hello` (publish-subscribe `[u8]` with a [`HelloHeader`], plus an event service): a client
//!   announces a session — magic, [`PROTOCOL_VERSION`], a random 128-bit [`SessionId`], and a
//!   postcard-encoded [`SessionSpec`] of at most [`MAX_SPEC_BYTES`].
//! - Per session, `session/<id>/obs` (client → daemon, [`ObsHeader`] + `[f32]`) and
//!   `session/<id>/act` (daemon → client, [`ActHeader`] + `[f32]`), each with a companion event
//!   service; every send is followed by a notify. The first `act` sample answers the hello
//!   (ACCEPTED or REJECTED); then every reply echoes the client's seq, in order.
//! - `telemetry`: one [`TelemetryRecord`] per step per session; `counters`: one
//!   [`SessionCounters`] per session every second and at its end.
//! - Every error is an [`ErrorCode`] with a stable number; [`validate_obs_message`] and
//!   [`SessionSpec::decode`]/[`SessionSpec::validate`] never panic on any input.
//!
//! [`Client`] is the blocking client; [`Server`] and [`SessionEndpoint`] are the daemon's side;
//! [`TelemetryPublisher`]/[`TelemetrySubscriber`] carry telemetry; [`bench`](mod@bench) measures the
//! bare iceoryx2 floor and provides an echo stand-in for a daemon; [`canary`] tells the host's
//! stalls from rsca's own misses.
#![deny(missing_docs)]

/// The protocol specification (`docs/protocol.md`), included verbatim.
#[doc = include_str!("../../../docs/protocol.md")]
pub mod protocol_doc {}

pub mod bench;
pub mod canary;
pub mod client;
pub mod conformance;
pub mod pacing;
pub mod protocol;
pub mod server;
mod services;
pub mod signals;
pub mod spec;
pub mod telemetry;
mod wait;

/// The iceoryx2 service flavour of every rsca port: inter-process, with thread-safe ports so
/// that clients and session endpoints are `Send` (a daemon hands sessions to worker threads;
/// a Python binding may move its client between threads).
pub type Ipc = iceoryx2::service::ipc_threadsafe::Service;

pub use client::{Client, ClientError, ClientOptions, RawHello, Reply};
pub use protocol::{
    ActHeader, DEFAULT_INSTANCE, ErrorCode, HelloHeader, MAX_SPEC_BYTES, ObsHeader, ObsKind,
    ObsMessage, PROTOCOL_VERSION, SessionCounters, SessionId, Status, TelemetryRecord,
    validate_obs_message,
};
pub use server::{
    HelloRequest, RejectedHello, Server, ServerError, ServerOptions, SessionEndpoint, Wake,
};
pub use spec::{LLayerSpec, Limits, Resume, SessionSpec, SpecError};
pub use telemetry::{
    CountersPublisher, CountersSubscriber, MonitorRecord, RecordPublisher, RecordSubscriber,
    TelemetryError, TelemetryPublisher, TelemetrySubscriber,
};
pub use wait::WaitStrategy;

/// Limits iceoryx2's own log output to errors: its "no config file was loaded" notice at the
/// first service is noise for rsca's users (the defaults are what rsca expects).
pub fn quiet_iceoryx2_log() {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
}
