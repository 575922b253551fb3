//! The daemon's side of the protocol: the hello subscriber, per-session endpoints, waiting,
//! liveness and shutdown. No agent logic: the daemon decides, this module carries.
//!
//! ```text
//! Server::new ─ poll_hello ─┬─ Ok(HelloRequest) ─ accept ─ SessionEndpoint ─ try_recv ─ reply…
//!                           │                   └ reject
//!                           └─ Err(RejectedHello)   (the rejection was already sent)
//! ```
//! A [`SessionEndpoint`] is `Send`: the daemon may hand it to a worker thread, which can wait
//! on it alone ([`SessionEndpoint::wait`]); or one thread can wait on the hello and many
//! sessions at once ([`Server::wait`]), or attach the listeners to its own iceoryx2 WaitSet.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Weak};
use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{
    AllocationStrategy, CallbackProgression, PortFactory, SignalHandlingMode, WaitSetBuilder,
};
use iceoryx2::sample::Sample;
use iceoryx2::waitset::WaitSetRunResult;
use rsca_core::agent::Decision;
use thiserror::Error;

use crate::Ipc;
use crate::pacing::RefusalPacer;
use crate::protocol::{
    ActHeader, ErrorCode, HELLO_MAGIC, HelloHeader, InstanceNameError, MAX_REPLY_ACTION,
    MAX_SPEC_BYTES, ObsHeader, ObsKind, ObsMessage, PROTOCOL_VERSION, SESSION_BUFFER, SessionId,
    Status, act_service_name, decision_header, hello_service_name, obs_service_name,
    validate_instance, validate_obs_message,
};
use crate::services::process_alive;
use crate::services::{
    ActService, EventService, HelloService, ObsService, create_node, hello_event_create,
    hello_pubsub_create, ipc_err, service_name, session_event, session_pubsub,
};
use crate::spec::{Limits, SessionSpec};
use crate::telemetry::{CountersPublisher, TelemetryPublisher};
use crate::wait::{WaitStrategy, pause};

/// Limits of a daemon's endpoints.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerOptions {
    /// Sessions hosted at once (accepted plus awaiting accept); 128.
    pub max_sessions: usize,
    /// Sessions one client may hold at once (accepted plus awaiting accept); 64. A client is
    /// the process that owns the hello's iceoryx2 node (the pid in its `UniqueNodeId`), so a
    /// process cannot get round the limit by making a node per hello. The daemon's own process
    /// (an embedded daemon's clients) is not limited.
    pub max_sessions_per_client: usize,
    /// Clients that may be in the middle of their hello at once (hello publishers); 64.
    pub max_connecting: usize,
    /// What a spec may ask for.
    pub limits: Limits,
    /// Let [`Server::wait`] return [`Wake::Terminate`] on SIGINT/SIGTERM (iceoryx2 installs
    /// the handlers on the first such wait); true.
    pub handle_signals: bool,
}

impl Default for ServerOptions {
    fn default() -> Self {
        ServerOptions {
            max_sessions: 128,
            max_sessions_per_client: 64,
            max_connecting: 64,
            limits: Limits::default(),
            handle_signals: true,
        }
    }
}

/// Everything a daemon-side call can fail with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ServerError {
    /// The instance name is invalid.
    #[error(transparent)]
    Instance(#[from] InstanceNameError),
    /// Another daemon serves this instance.
    #[error("another rsca daemon serves instance {0:?}")]
    AlreadyRunning(String),
    /// `accept`/`reject` of an id that no `poll_hello` returned (or already answered).
    #[error("no pending hello for session {0}")]
    UnknownSession(SessionId),
    /// The client's session services are gone (it died or gave up).
    #[error("the client of session {0} is gone")]
    ClientGone(SessionId),
    /// A reply with no message to answer.
    #[error("session {0} has no message awaiting a reply")]
    NothingToAnswer(SessionId),
    /// An action longer than the protocol carries.
    #[error("action of {0} floats exceeds {MAX_REPLY_ACTION}")]
    ActionTooLong(usize),
    /// iceoryx2 failed.
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

/// A valid hello: the daemon should [`Server::accept`] or [`Server::reject`] it.
#[derive(Debug, Clone, PartialEq)]
pub struct HelloRequest {
    /// The new session's id.
    pub id: SessionId,
    /// What it asks for (validated against the server's limits).
    pub spec: SessionSpec,
}

/// A hello that was refused; the REJECTED reply has been sent already.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RejectedHello {
    /// The session id the hello carried.
    pub id: SessionId,
    /// Why.
    pub code: ErrorCode,
    /// The message sent with the rejection.
    pub message: String,
}

/// What woke [`Server::wait`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Wake {
    /// A hello is pending ([`Server::poll_hello`]).
    Hello,
    /// The session has a message pending, or its client's notifier went away.
    Session(SessionId),
    /// SIGINT or SIGTERM was received.
    Terminate,
}

/// The part of a session the server keeps to shut it down or find its client dead.
struct SessionShared {
    id: SessionId,
    obs_service: ObsService,
    _act_service: ActService,
    act_pub: Publisher<Ipc, [f32], ActHeader>,
    act_notifier: Notifier<Ipc>,
    client_gone: AtomicBool,
    over: AtomicBool,
}

impl SessionShared {
    fn send(&self, header: &ActHeader, action: &[f32]) -> Result<(), ServerError> {
        if action.len() > MAX_REPLY_ACTION {
            return Err(ServerError::ActionTooLong(action.len()));
        }
        let mut sample = self
            .act_pub
            .loan_slice_uninit(action.len())
            .map_err(ipc_err("act loan"))
            .map_err(ServerError::Ipc)?;
        *sample.user_header_mut() = *header;
        sample
            .write_from_slice(action)
            .send()
            .map_err(ipc_err("act send"))
            .map_err(ServerError::Ipc)?;
        self.act_notifier
            .notify()
            .map_err(ipc_err("act notify"))
            .map_err(ServerError::Ipc)?;
        Ok(())
    }

    fn client_present(&self) -> bool {
        self.obs_service.dynamic_config().number_of_publishers() > 0
    }
}

/// How long the ports that carried a REJECTED stay alive at most: a sample of a publisher
/// that is gone before the subscriber connected to it is lost, so the daemon keeps them until
/// the client dropped its subscriber (it got the answer) or this long.
const REJECTION_LINGER: Duration = Duration::from_secs(5);

/// The dead-node cleanup's period when no known client process has died.
const FULL_CLEANUP_EVERY: Duration = Duration::from_secs(2);

/// Rejections waiting at once ([`crate::pacing`]); beyond it a refusal is answered at once.
const MAX_DEFERRED: usize = 256;

/// A REJECTED that the pacing holds back until `due`.
struct Deferred {
    id: SessionId,
    code: ErrorCode,
    message: String,
    due: Instant,
}

/// The ports of one rejection, kept until the client has read it.
struct RejectionPorts {
    since: Instant,
    act: ActService,
    publisher: Publisher<Ipc, [f32], ActHeader>,
    _event: EventService,
    notifier: Notifier<Ipc>,
}

/// Who sent a hello, for [`ServerOptions::max_sessions_per_client`]: the process of the
/// hello's node, or the node itself where iceoryx2 cannot tell the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Owner {
    Process(i32),
    Node(u128),
}

impl Owner {
    fn of(node: &iceoryx2::identifiers::UniqueNodeId) -> Owner {
        match node.pid::<Ipc>() {
            Ok(p) => Owner::Process(p.value()),
            Err(_) => Owner::Node(node.value()),
        }
    }
}

impl core::fmt::Display for Owner {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Owner::Process(p) => write!(f, "client process {p}"),
            Owner::Node(n) => write!(f, "client node {n:x}"),
        }
    }
}

/// The daemon's endpoints of one instance: the hello channel and the session registry.
pub struct Server {
    instance: String,
    opts: ServerOptions,
    pending: HashMap<SessionId, SessionSpec>,
    sessions: HashMap<SessionId, Weak<SessionShared>>,
    /// The client (see [`ServerOptions::max_sessions_per_client`]) of every pending or live
    /// session.
    owners: HashMap<SessionId, Owner>,
    /// Refusals per client, and the answers they made wait ([`crate::pacing`]).
    pacer: RefusalPacer<Owner>,
    deferred: Vec<Deferred>,
    last_full_cleanup: Instant,
    rejections: HashMap<SessionId, RejectionPorts>,
    shutting_down: bool,
    hello_sub: Subscriber<Ipc, [u8], HelloHeader>,
    hello_listener: Arc<Listener<Ipc>>,
    _hello_service: HelloService,
    _hello_event: EventService,
    node: Node<Ipc>,
}

impl core::fmt::Debug for Server {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Server")
            .field("instance", &self.instance)
            .field("pending", &self.pending.len())
            .field("sessions", &self.sessions.len())
            .finish_non_exhaustive()
    }
}

impl Server {
    /// Creates the daemon's node, cleans up resources of dead nodes (a crashed daemon or
    /// client), and creates the hello service with explicit limits. Fails with
    /// [`ServerError::AlreadyRunning`] if a live daemon serves the instance.
    pub fn new(instance: &str, opts: ServerOptions) -> Result<Server, ServerError> {
        validate_instance(instance)?;
        let node = create_node("rsca-daemon").map_err(ServerError::Ipc)?;
        node.try_cleanup_dead_nodes();
        let name = service_name(&hello_service_name(instance)).map_err(ServerError::Ipc)?;
        let max_connecting = opts.max_connecting.max(1);
        let hello_service = hello_pubsub_create(&node, &name, max_connecting)
            .open_or_create()
            .map_err(ipc_err("hello service"))
            .map_err(ServerError::Ipc)?;
        if hello_service.dynamic_config().number_of_subscribers() > 0 {
            return Err(ServerError::AlreadyRunning(instance.to_string()));
        }
        let hello_event = hello_event_create(&node, &name, max_connecting)
            .open_or_create()
            .map_err(ipc_err("hello event"))
            .map_err(ServerError::Ipc)?;
        let hello_sub = hello_service
            .subscriber_builder()
            .buffer_size(crate::services::HELLO_BUFFER)
            .create()
            .map_err(ipc_err("hello subscriber"))
            .map_err(ServerError::Ipc)?;
        let hello_listener = hello_event
            .listener_builder()
            .create()
            .map_err(ipc_err("hello listener"))
            .map_err(ServerError::Ipc)?;
        Ok(Server {
            instance: instance.to_string(),
            opts,
            pending: HashMap::new(),
            sessions: HashMap::new(),
            owners: HashMap::new(),
            pacer: RefusalPacer::default(),
            deferred: Vec::new(),
            last_full_cleanup: Instant::now(),
            rejections: HashMap::new(),
            shutting_down: false,
            hello_sub,
            hello_listener: Arc::new(hello_listener),
            _hello_service: hello_service,
            _hello_event: hello_event,
            node,
        })
    }

    /// The instance served.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The options it was created with.
    pub fn options(&self) -> &ServerOptions {
        &self.opts
    }

    /// The daemon's iceoryx2 node (for liveness listings and extra services).
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// The hello's event listener, to attach to a WaitSet of the daemon's own.
    pub fn hello_listener(&self) -> &Arc<Listener<Ipc>> {
        &self.hello_listener
    }

    /// Whether a hello is waiting for [`Server::poll_hello`].
    pub fn has_hello(&self) -> bool {
        self.hello_sub.has_samples().unwrap_or(false)
    }

    /// Ids of the accepted sessions whose endpoint still exists.
    pub fn sessions(&mut self) -> Vec<SessionId> {
        self.prune();
        self.sessions.keys().copied().collect()
    }

    fn prune(&mut self) {
        self.sessions.retain(|_, w| w.strong_count() > 0);
        let (pending, sessions) = (&self.pending, &self.sessions);
        self.owners
            .retain(|id, _| pending.contains_key(id) || sessions.contains_key(id));
    }

    /// Takes one hello, decodes and validates it. A bad hello is answered with REJECTED on the
    /// session's `act` channel here and returned as `Err` for the daemon's log; a good one is
    /// returned as `Ok` and awaits [`Server::accept`] or [`Server::reject`]. `None`: no hello.
    pub fn poll_hello(&mut self) -> Option<Result<HelloRequest, RejectedHello>> {
        self.send_due_rejections();
        if !self.rejections.is_empty() {
            self.reap_rejections();
        }
        let sample = match self.hello_sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) | Err(_) => return None,
        };
        let header = *sample.user_header();
        let id = header.session_id();
        let owner = Owner::of(
            &iceoryx2::service::header::payload_header::PayloadHeader::node_id(sample.header()),
        );
        let verdict = self.judge_hello(&header, sample.payload(), owner);
        drop(sample);
        match verdict {
            Ok(spec) => {
                self.pending.insert(id, spec.clone());
                self.owners.insert(id, owner);
                Some(Ok(HelloRequest { id, spec }))
            }
            Err((code, message)) => {
                self.refuse(id, owner, code, &message);
                Some(Err(RejectedHello { id, code, message }))
            }
        }
    }

    /// Answers REJECTED now, or later if `owner` has been refused many times in a row
    /// ([`crate::pacing`]). Best effort: a hello from something that made no session
    /// services has nobody to answer.
    fn refuse(&mut self, id: SessionId, owner: Owner, code: ErrorCode, message: &str) {
        let now = Instant::now();
        // An embedded daemon's own process is not paced (as it is not limited).
        let own = owner == Owner::Process(std::process::id() as i32);
        let delay = if own {
            Duration::ZERO
        } else {
            self.pacer.refuse(owner, now)
        };
        if delay.is_zero() || self.deferred.len() >= MAX_DEFERRED {
            let _ = self.send_rejection(id, code, message);
        } else {
            self.deferred.push(Deferred {
                id,
                code,
                message: message.to_string(),
                due: now + delay,
            });
        }
    }

    /// Sends the paced rejections whose time has come (all of them with `all`).
    fn send_due_rejections_at(&mut self, all: bool) {
        if self.deferred.is_empty() {
            return;
        }
        let now = Instant::now();
        let (due, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.deferred)
            .into_iter()
            .partition(|d| all || d.due <= now);
        self.deferred = later;
        for d in due {
            let _ = self.send_rejection(d.id, d.code, &d.message);
        }
    }

    fn send_due_rejections(&mut self) {
        self.send_due_rejections_at(false);
    }

    /// Time until the next paced rejection is due, if one waits.
    fn next_due(&self) -> Option<Duration> {
        let now = Instant::now();
        self.deferred
            .iter()
            .map(|d| d.due.saturating_duration_since(now))
            .min()
    }

    fn judge_hello(
        &mut self,
        header: &HelloHeader,
        bytes: &[u8],
        owner: Owner,
    ) -> Result<SessionSpec, (ErrorCode, String)> {
        if header.magic != HELLO_MAGIC {
            return Err((
                ErrorCode::BadMagic,
                format!("magic {:#018x}, expected {HELLO_MAGIC:#018x}", header.magic),
            ));
        }
        if header.protocol_version != PROTOCOL_VERSION {
            return Err((
                ErrorCode::WrongProtocolVersion,
                format!(
                    "protocol version {}, this daemon speaks {PROTOCOL_VERSION}",
                    header.protocol_version
                ),
            ));
        }
        if bytes.len() > MAX_SPEC_BYTES {
            return Err((
                ErrorCode::SpecTooLarge,
                format!(
                    "spec of {} bytes, the limit is {MAX_SPEC_BYTES}",
                    bytes.len()
                ),
            ));
        }
        let spec = SessionSpec::decode(bytes).map_err(|e| (e.code(), e.to_string()))?;
        spec.validate(&self.opts.limits)
            .map_err(|e| (e.code(), e.to_string()))?;
        let id = header.session_id();
        if self.shutting_down {
            return Err((
                ErrorCode::ShuttingDown,
                "the daemon is shutting down".into(),
            ));
        }
        self.prune();
        if self.pending.contains_key(&id) || self.sessions.contains_key(&id) {
            return Err((
                ErrorCode::DuplicateSessionId,
                format!("session {id} exists already"),
            ));
        }
        if self.pending.len() + self.sessions.len() >= self.opts.max_sessions {
            return Err((
                ErrorCode::TooManySessions,
                format!("the daemon hosts {} sessions", self.opts.max_sessions),
            ));
        }
        // An embedded daemon's own clients share its process and are not limited.
        let own = owner == Owner::Process(std::process::id() as i32);
        let held = self.owners.values().filter(|o| **o == owner).count();
        if !own && held >= self.opts.max_sessions_per_client {
            return Err((
                ErrorCode::ClientSessionLimit,
                format!(
                    "{owner} holds {held} sessions, the limit per client is {}",
                    self.opts.max_sessions_per_client
                ),
            ));
        }
        Ok(spec)
    }

    fn send_rejection(
        &mut self,
        id: SessionId,
        code: ErrorCode,
        message: &str,
    ) -> Result<(), ServerError> {
        self.reap_rejections();
        if !self.rejections.contains_key(&id) {
            let ports = self.rejection_ports(id)?;
            self.rejections.insert(id, ports);
        }
        let Some(ports) = self.rejections.get_mut(&id) else {
            return Err(ServerError::ClientGone(id));
        };
        ports.since = Instant::now();
        let mut header = ActHeader::status(0, Status::Rejected, Some(code));
        header.set_message(message);
        let mut sample = ports
            .publisher
            .loan_slice_uninit(0)
            .map_err(ipc_err("act loan"))
            .map_err(ServerError::Ipc)?;
        *sample.user_header_mut() = header;
        sample
            .write_from_slice(&[])
            .send()
            .map_err(ipc_err("act send"))
            .map_err(ServerError::Ipc)?;
        ports
            .notifier
            .notify()
            .map_err(ipc_err("act notify"))
            .map_err(ServerError::Ipc)?;
        Ok(())
    }

    fn rejection_ports(&self, id: SessionId) -> Result<RejectionPorts, ServerError> {
        let name = service_name(&act_service_name(&self.instance, id)).map_err(ServerError::Ipc)?;
        let act = session_pubsub::<ActHeader>(&self.node, &name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let event = session_event(&self.node, &name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let publisher = act
            .publisher_builder()
            .initial_max_slice_len(1)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(ipc_err("act publisher"))
            .map_err(ServerError::Ipc)?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(ipc_err("act notifier"))
            .map_err(ServerError::Ipc)?;
        Ok(RejectionPorts {
            since: Instant::now(),
            act,
            publisher,
            _event: event,
            notifier,
        })
    }

    /// Drops the ports of rejections that were read (the client's subscriber is gone) or
    /// are older than [`REJECTION_LINGER`].
    fn reap_rejections(&mut self) {
        self.rejections.retain(|_, r| {
            r.since.elapsed() < REJECTION_LINGER
                && r.act.dynamic_config().number_of_subscribers() > 0
        });
    }

    /// Accepts a pending hello: opens the session's services, creates the daemon's ports,
    /// answers ACCEPTED, and returns the endpoint.
    pub fn accept(&mut self, id: SessionId) -> Result<SessionEndpoint, ServerError> {
        self.accept_with(id, false)
    }

    /// [`Server::accept`], the ACCEPTED reply carrying
    /// [`ACT_FLAG_RESUMED`](crate::protocol::ACT_FLAG_RESUMED) when `resumed`: the session
    /// continues a checkpoint.
    pub fn accept_with(
        &mut self,
        id: SessionId,
        resumed: bool,
    ) -> Result<SessionEndpoint, ServerError> {
        let spec = self
            .pending
            .remove(&id)
            .ok_or(ServerError::UnknownSession(id))?;
        let obs_name =
            service_name(&obs_service_name(&self.instance, id)).map_err(ServerError::Ipc)?;
        let act_name =
            service_name(&act_service_name(&self.instance, id)).map_err(ServerError::Ipc)?;
        let obs_service = session_pubsub::<ObsHeader>(&self.node, &obs_name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let obs_event = session_event(&self.node, &obs_name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let act_service = session_pubsub::<ActHeader>(&self.node, &act_name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let act_event = session_event(&self.node, &act_name)
            .open()
            .map_err(|_| ServerError::ClientGone(id))?;
        let obs_sub = obs_service
            .subscriber_builder()
            .buffer_size(SESSION_BUFFER)
            .create()
            .map_err(ipc_err("obs subscriber"))
            .map_err(ServerError::Ipc)?;
        let obs_listener = obs_event
            .listener_builder()
            .create()
            .map_err(ipc_err("obs listener"))
            .map_err(ServerError::Ipc)?;
        let act_pub = act_service
            .publisher_builder()
            .initial_max_slice_len(spec.action.dim().max(1))
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .create()
            .map_err(ipc_err("act publisher"))
            .map_err(ServerError::Ipc)?;
        let act_notifier = act_event
            .notifier_builder()
            .create()
            .map_err(ipc_err("act notifier"))
            .map_err(ServerError::Ipc)?;
        let shared = Arc::new(SessionShared {
            id,
            obs_service,
            _act_service: act_service,
            act_pub,
            act_notifier,
            client_gone: AtomicBool::new(false),
            over: AtomicBool::new(false),
        });
        if !shared.client_present() {
            return Err(ServerError::ClientGone(id));
        }
        let mut accepted = ActHeader::status(0, Status::Accepted, None);
        if resumed {
            accepted.flags |= crate::protocol::ACT_FLAG_RESUMED;
        }
        shared.send(&accepted, &[])?;
        self.sessions.insert(id, Arc::downgrade(&shared));
        Ok(SessionEndpoint {
            shared,
            spec,
            pending_seq: None,
            current: None,
            in_episode: false,
            closed: false,
            received_at: None,
            obs_sub,
            obs_listener: Arc::new(obs_listener),
            _obs_event: obs_event,
            _act_event: act_event,
        })
    }

    /// Refuses a pending hello with REJECTED (`message` is cut to
    /// [`MESSAGE_LEN`](crate::protocol::MESSAGE_LEN) = 80 bytes, at a character boundary).
    pub fn reject(
        &mut self,
        id: SessionId,
        code: ErrorCode,
        message: &str,
    ) -> Result<(), ServerError> {
        self.pending
            .remove(&id)
            .ok_or(ServerError::UnknownSession(id))?;
        match self.owners.remove(&id) {
            Some(owner) => {
                self.refuse(id, owner, code, message);
                Ok(())
            }
            None => self.send_rejection(id, code, message),
        }
    }

    /// Waits until a hello or a message of one of `sessions` is pending, a session's client
    /// notifier went away, the process was asked to terminate, or `timeout` passed (empty
    /// result). Drains the listeners, re-checks, then blocks in a WaitSet built for this call
    /// (so its cost grows with the number of sessions; a daemon with many idle sessions can
    /// keep its own WaitSet over [`Server::hello_listener`] and [`SessionEndpoint::listener`]).
    pub fn wait(
        &self,
        sessions: &[&SessionEndpoint],
        timeout: Duration,
    ) -> Result<Vec<Wake>, ServerError> {
        let drain = |l: &Listener<Ipc>| -> Result<bool, ServerError> {
            let mut any = false;
            l.try_wait(|_| any = true)
                .map_err(ipc_err("listener try_wait"))
                .map_err(ServerError::Ipc)?;
            Ok(any)
        };
        let ready = |fired: &[bool]| -> Vec<Wake> {
            let mut v = Vec::new();
            if self.has_hello() {
                v.push(Wake::Hello);
            }
            for (i, s) in sessions.iter().enumerate() {
                if fired.get(i).copied().unwrap_or(false) || s.has_pending() {
                    v.push(Wake::Session(s.id()));
                }
            }
            v
        };
        drain(&self.hello_listener)?;
        let mut fired = vec![false; sessions.len()];
        for (i, s) in sessions.iter().enumerate() {
            fired[i] = drain(&s.obs_listener)? && !s.client_alive();
        }
        let now = ready(&fired);
        if !now.is_empty() {
            return Ok(now);
        }
        let mode = if self.opts.handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        // Wake in time to send a paced rejection.
        let timeout = self.next_due().map_or(timeout, |d| d.min(timeout));
        let ws = WaitSetBuilder::new()
            .signal_handling_mode(mode)
            .create::<Ipc>()
            .map_err(ipc_err("waitset"))
            .map_err(ServerError::Ipc)?;
        let mut guards = Vec::with_capacity(sessions.len() + 1);
        guards.push(
            ws.attach_notification(&*self.hello_listener)
                .map_err(ipc_err("waitset attach"))
                .map_err(ServerError::Ipc)?,
        );
        for s in sessions {
            guards.push(
                ws.attach_notification(&*s.obs_listener)
                    .map_err(ipc_err("waitset attach"))
                    .map_err(ServerError::Ipc)?,
            );
        }
        let result = ws
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(ipc_err("waitset wait"))
            .map_err(ServerError::Ipc)?;
        drop(guards);
        if matches!(
            result,
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt
        ) {
            return Ok(vec![Wake::Terminate]);
        }
        drain(&self.hello_listener)?;
        for (i, s) in sessions.iter().enumerate() {
            fired[i] = drain(&s.obs_listener)? && !s.client_alive();
        }
        Ok(ready(&fired))
    }

    /// Runs iceoryx2's dead-node cleanup and returns the sessions (accepted or awaiting
    /// accept) whose client is gone: died, or dropped its ports without CLOSE (a session that
    /// ended, by CLOSE, SHUTDOWN or reclaim, is never reported). Call it
    /// periodically (≤ 100 ms). Each id is reported once.
    pub fn cleanup_dead_clients(&mut self) -> Vec<SessionId> {
        // iceoryx2's cleanup reads the details file of every node on the machine (a TOML
        // parse each), which with tens of sessions took more CPU than the daemon's main
        // thread did otherwise. A client's process is known from its hello, so the cleanup
        // runs when one of them has died (or an owner is known only by its node), and
        // otherwise every FULL_CLEANUP_EVERY, for nodes this check cannot see.
        let now = Instant::now();
        let someone_died = self.owners.values().any(|o| match o {
            Owner::Process(pid) => !process_alive(*pid),
            Owner::Node(_) => true,
        });
        if someone_died || now.duration_since(self.last_full_cleanup) >= FULL_CLEANUP_EVERY {
            self.node.try_cleanup_dead_nodes();
            self.last_full_cleanup = now;
        }
        self.reap_rejections();
        self.prune();
        let mut gone = Vec::new();
        for (id, w) in &self.sessions {
            // A session that ended (CLOSED, SHUTDOWN or reclaimed) lets its client go: the
            // client dropping its ports then is the goodbye, not a loss. Without this check a
            // client that closed and left before its session thread noticed was counted lost
            // (`rsca bench soak` in CI: clients_lost 1 of 6 churned sessions).
            if let Some(s) = w.upgrade()
                && !s.over.load(Ordering::Acquire)
                && !s.client_present()
                && !s.client_gone.swap(true, Ordering::AcqRel)
            {
                gone.push(*id);
            }
        }
        let instance = self.instance.clone();
        let node = &self.node;
        self.pending.retain(|id, _| {
            let alive = service_name(&obs_service_name(&instance, *id))
                .ok()
                .and_then(|n| session_pubsub::<ObsHeader>(node, &n).open().ok())
                .is_some_and(|s| s.dynamic_config().number_of_publishers() > 0);
            if !alive {
                gone.push(*id);
            }
            alive
        });
        gone
    }

    /// Sends SHUTDOWN to every session, rejects pending hellos with
    /// [`ErrorCode::ShuttingDown`], and refuses hellos from now on. Returns how many
    /// sessions were told.
    pub fn shutdown(&mut self) -> usize {
        self.shutting_down = true;
        self.send_due_rejections_at(true);
        for (id, _) in std::mem::take(&mut self.pending) {
            let _ = self.send_rejection(id, ErrorCode::ShuttingDown, "the daemon is shutting down");
        }
        self.prune();
        let mut told = 0;
        for w in self.sessions.values() {
            if let Some(s) = w.upgrade()
                && !s.over.swap(true, Ordering::AcqRel)
            {
                let mut h = ActHeader::status(0, Status::Shutdown, Some(ErrorCode::ShuttingDown));
                h.set_message("the daemon is shutting down");
                if s.send(&h, &[]).is_ok() {
                    told += 1;
                }
            }
        }
        told
    }

    /// A telemetry publisher on this server's node.
    pub fn telemetry_publisher(&self) -> Result<TelemetryPublisher, ServerError> {
        TelemetryPublisher::on_node(&self.node, &self.instance)
            .map_err(|e| ServerError::Ipc(e.to_string()))
    }

    /// A publisher of this instance's `counters` service, on the server's node.
    pub fn counters_publisher(&self) -> Result<CountersPublisher, ServerError> {
        CountersPublisher::on_node(&self.node, &self.instance)
            .map_err(|e| ServerError::Ipc(e.to_string()))
    }
}

/// The daemon's end of one session: receive observations, send replies.
pub struct SessionEndpoint {
    shared: Arc<SessionShared>,
    spec: SessionSpec,
    pending_seq: Option<u64>,
    current: Option<Sample<Ipc, [f32], ObsHeader>>,
    in_episode: bool,
    closed: bool,
    received_at: Option<Instant>,
    obs_sub: Subscriber<Ipc, [f32], ObsHeader>,
    obs_listener: Arc<Listener<Ipc>>,
    _obs_event: EventService,
    _act_event: EventService,
}

impl core::fmt::Debug for SessionEndpoint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("SessionEndpoint")
            .field("id", &self.shared.id)
            .field("pending_seq", &self.pending_seq)
            .field("in_episode", &self.in_episode)
            .field("closed", &self.closed)
            .finish_non_exhaustive()
    }
}

impl SessionEndpoint {
    /// The session's id.
    pub fn id(&self) -> SessionId {
        self.shared.id
    }

    /// The session's validated spec.
    pub fn spec(&self) -> &SessionSpec {
        &self.spec
    }

    /// The obs event listener, to attach to a WaitSet.
    pub fn listener(&self) -> &Arc<Listener<Ipc>> {
        &self.obs_listener
    }

    /// Whether an observation message is waiting for [`SessionEndpoint::try_recv`].
    pub fn has_pending(&self) -> bool {
        self.obs_sub.has_samples().unwrap_or(false)
    }

    /// Whether the client still has its ports (see also [`Server::cleanup_dead_clients`],
    /// which runs the dead-node cleanup that makes a killed client's ports disappear).
    pub fn client_alive(&self) -> bool {
        !self.shared.client_gone.load(Ordering::Acquire) && self.shared.client_present()
    }

    /// The session ended: CLOSE received, or SHUTDOWN sent.
    pub fn is_closed(&self) -> bool {
        self.closed || self.shared.over.load(Ordering::Acquire)
    }

    /// When the message awaiting a reply was received (for latency telemetry).
    pub fn received_at(&self) -> Option<Instant> {
        self.received_at
    }

    /// The seq of the message awaiting a reply.
    pub fn pending_seq(&self) -> Option<u64> {
        self.pending_seq
    }

    /// Waits with `strategy` until a message is pending (true) or `timeout` passed (false).
    pub fn wait(&self, strategy: WaitStrategy, timeout: Duration) -> Result<bool, ServerError> {
        let started = Instant::now();
        let deadline = started + timeout;
        loop {
            if self.has_pending() {
                return Ok(true);
            }
            if Instant::now() >= deadline {
                return Ok(false);
            }
            let p = pause(strategy, started, deadline, &self.obs_listener, || {
                self.has_pending()
            })
            .map_err(ServerError::Ipc)?;
            if p.peer_event && !self.client_alive() {
                return Ok(self.has_pending());
            }
        }
    }

    /// Takes the next message. `Some(Ok)`: a valid RESET/STEP/CLOSE to act on and answer;
    /// `Some(Err(code))`: a message that must be answered with [`SessionEndpoint::reply_error`];
    /// `None`: nothing pending. Validation is [`validate_obs_message`] plus the session's
    /// state: STEP needs an episode in progress, nothing may follow CLOSE.
    pub fn try_recv(&mut self) -> Option<Result<ObsMessage<'_>, ErrorCode>> {
        self.current = None;
        let sample = match self.obs_sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) | Err(_) => return None,
        };
        self.received_at = Some(Instant::now());
        let header = *sample.user_header();
        self.pending_seq = Some(header.seq);
        let sample = self.current.insert(sample);
        if self.closed {
            return Some(Err(ErrorCode::SessionClosed));
        }
        let msg = match validate_obs_message(&header, sample.payload(), &self.spec) {
            Ok(m) => m,
            Err(e) => return Some(Err(e)),
        };
        match msg.kind {
            ObsKind::Reset => self.in_episode = true,
            ObsKind::Step if !self.in_episode => return Some(Err(ErrorCode::StepBeforeReset)),
            ObsKind::Step => {
                if msg.is_done() {
                    self.in_episode = false;
                }
            }
            ObsKind::Close => self.closed = true,
        }
        Some(Ok(msg))
    }

    fn answer(&mut self, mut header: ActHeader, action: &[f32]) -> Result<(), ServerError> {
        let seq = self
            .pending_seq
            .take()
            .ok_or(ServerError::NothingToAnswer(self.shared.id))?;
        self.current = None;
        header.seq = seq;
        self.shared.send(&header, action)
    }

    /// Answers the pending RESET/STEP with an agent decision (DECISION, or DONE when the
    /// decision ends the episode; DONE carries no action).
    pub fn reply_decision(
        &mut self,
        decision: &Decision,
        deadline_missed: bool,
    ) -> Result<(), ServerError> {
        let header = decision_header(0, decision, deadline_missed);
        let action = if decision.done {
            &[][..]
        } else {
            decision.action()
        };
        self.answer(header, action)
    }

    /// Answers the pending message with a header of the caller's (its `seq` is replaced by
    /// the pending seq) and an action: for daemons and tests without an rsca-core agent.
    pub fn reply_with(&mut self, header: ActHeader, action: &[f32]) -> Result<(), ServerError> {
        self.answer(header, action)
    }

    /// Answers the pending message with ERROR (`message` is cut to
    /// [`MESSAGE_LEN`](crate::protocol::MESSAGE_LEN) = 80 bytes, at a character boundary).
    pub fn reply_error(&mut self, code: ErrorCode, message: &str) -> Result<(), ServerError> {
        let mut h = ActHeader::status(0, Status::Error, Some(code));
        h.set_message(message);
        self.answer(h, &[])
    }

    /// Ends the session from the daemon's side: an unsolicited SHUTDOWN with
    /// [`ErrorCode::SessionClosed`] and `message` (the client's next call fails with it).
    pub fn reclaim(&mut self, message: &str) -> Result<(), ServerError> {
        self.closed = true;
        if self.shared.over.swap(true, Ordering::AcqRel) {
            return Ok(());
        }
        let mut h = ActHeader::status(0, Status::Shutdown, Some(ErrorCode::SessionClosed));
        h.set_message(message);
        self.shared.send(&h, &[])
    }

    /// Answers the pending CLOSE with CLOSED.
    pub fn reply_closed(&mut self) -> Result<(), ServerError> {
        self.closed = true;
        self.shared.over.store(true, Ordering::Release);
        self.answer(ActHeader::status(0, Status::Closed, None), &[])
    }
}
