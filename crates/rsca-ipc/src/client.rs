//! The blocking client: one session of one simulator with the daemon.
//!
//! [`Client::connect`] creates the session's four services and its own ports, publishes the
//! hello and waits for ACCEPTED or REJECTED; [`Client::reset`] and [`Client::step`] write the
//! observation straight into a loaned shared-memory sample, notify, and wait for the reply with
//! the session's [`WaitStrategy`]. Every wait is bounded by [`ClientOptions::timeout`]; a reply
//! that is late makes the client run iceoryx2's dead-node cleanup and look for the daemon's
//! ports, so a dead daemon is reported as [`ClientError::DaemonUnavailable`], never a hang.

use std::time::{Duration, Instant};

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{AllocationStrategy, CallbackProgression, PortFactory};
use rsca_core::agent::Timings;
use rsca_core::spec::Mode;
use rsca_core::uncertainty::Trigger;
use thiserror::Error;

use crate::Ipc;
use crate::protocol::{
    ACT_FLAG_TRAINED, ACT_FLAG_WARMING_UP, ActHeader, ErrorCode, FLAG_HAS_CLIENT_ACTION,
    FLAG_HAS_DIFFICULTY, FLAG_TERMINATED, FLAG_TRUNCATED, HelloHeader, InstanceNameError,
    KIND_CLOSE, KIND_RESET, KIND_STEP, MAX_REPLY_ACTION, MAX_SPEC_BYTES, ObsHeader, SESSION_BUFFER,
    SessionId, Status, act_service_name, hello_service_name, mode_from_u32, obs_service_name,
    trigger_from_u32, validate_instance,
};
use crate::services::owners_alive;
use crate::services::{
    ActService, EventService, HelloService, ObsService, create_node, ipc_err, service_name,
    session_event, session_pubsub,
};
use crate::spec::{Limits, SessionSpec, SpecError};
use crate::wait::{WaitStrategy, pause};

/// After this long without a reply the client starts checking the daemon's liveness.
const LIVENESS_AFTER: Duration = Duration::from_millis(50);
/// Interval of liveness checks while a reply is late.
const LIVENESS_EVERY: Duration = Duration::from_millis(100);

/// How the client waits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClientOptions {
    /// Spin, block or hybrid; default `Hybrid { spin_us: 20 }`.
    pub wait: WaitStrategy,
    /// Longest wait for any reply (the hello's included); default 5 s.
    pub timeout: Duration,
}

impl Default for ClientOptions {
    fn default() -> Self {
        ClientOptions {
            wait: WaitStrategy::default(),
            timeout: Duration::from_secs(5),
        }
    }
}

/// Everything a client call can fail with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ClientError {
    /// No daemon serves the instance, it died, or it is shutting down.
    #[error("rsca daemon unavailable (instance {instance:?}): {reason}")]
    DaemonUnavailable {
        /// the instance asked for
        instance: String,
        /// what was observed
        reason: String,
    },
    /// The daemon is alive but did not answer within the timeout.
    #[error("no reply from the rsca daemon within {0:?}")]
    Timeout(Duration),
    /// The daemon refused the hello (REJECTED; the session does not exist) or one message
    /// (ERROR; the session goes on), or answered CLOSED (the session is over).
    #[error("rejected by the rsca daemon: {code}: {message}")]
    Rejected {
        /// why
        code: ErrorCode,
        /// the daemon's explanation
        message: String,
    },
    /// The peer broke the protocol (unknown status, reply out of order, …) or the call
    /// cannot be expressed in it.
    #[error("rsca protocol error: {0}")]
    Protocol(String),
    /// The spec is invalid (checked locally before the hello).
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// The instance name is invalid.
    #[error(transparent)]
    Instance(#[from] InstanceNameError),
    /// iceoryx2 failed (shared memory, ports, events).
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

/// The daemon's answer to one RESET or STEP, borrowing the action from the client's buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reply<'a> {
    /// The seq it answers.
    pub seq: u64,
    /// DECISION, or DONE for a terminated/truncated STEP.
    pub status: Status,
    /// Which layer acted.
    pub mode: Mode,
    /// α_t after this step.
    pub alpha: f64,
    /// σ(k(x − τ)) of this step.
    pub alpha_raw: f64,
    /// U(s_t), the disagreement D_t.
    pub uncertainty: f64,
    /// S_t, the surprise of the transition that led here.
    pub surprise: f64,
    /// x_t, the gate's input (the session's signal after calibration).
    pub signal: f64,
    /// Which signal set x_t.
    pub trigger: Trigger,
    /// CEM iterations run.
    pub plan_iterations: u32,
    /// The step overran the session's deadline.
    pub deadline_missed: bool,
    /// An online update ran inside this step ([`ACT_FLAG_TRAINED`]).
    pub trained: bool,
    /// The session is still warming up ([`ACT_FLAG_WARMING_UP`]): collecting its warm-up
    /// transitions, waiting for its warm-up fit, or in its calibration window; the L-layer
    /// acted and the gate was not consulted. False from the first gated decision on.
    pub warming_up: bool,
    /// The session's phase: warm-up, distillation, calibration window or gating
    /// ([`crate::protocol::act_phase`]).
    pub phase: rsca_core::agent::Phase,
    /// Where the daemon's time went, µs.
    pub timings: Timings,
    /// The action to apply (empty for DONE).
    pub action: &'a [f32],
}

impl Reply<'_> {
    /// The episode ended with this step; `action` is not meant to be applied.
    pub fn is_done(&self) -> bool {
        self.status == Status::Done
    }

    fn from_header<'a>(h: &ActHeader, status: Status, action: &'a [f32]) -> Reply<'a> {
        Reply {
            seq: h.seq,
            status,
            mode: mode_from_u32(h.mode),
            alpha: h.alpha,
            alpha_raw: h.alpha_raw,
            uncertainty: h.uncertainty,
            surprise: h.surprise,
            signal: h.signal,
            trigger: trigger_from_u32(h.trigger),
            plan_iterations: h.plan_iterations,
            deadline_missed: h.deadline_missed != 0,
            trained: h.flags & ACT_FLAG_TRAINED != 0,
            warming_up: h.flags & ACT_FLAG_WARMING_UP != 0,
            phase: crate::protocol::act_phase(h.flags),
            timings: Timings {
                uncertainty_us: h.uncertainty_us,
                policy_us: h.policy_us,
                plan_us: h.plan_us,
                train_us: h.train_us,
                total_us: h.total_us,
            },
            action,
        }
    }
}

/// A hello exactly as given, for conformance tests and fuzzers ([`Client::connect_raw`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RawHello {
    /// The header to send (magic, version and session id as given).
    pub header: HelloHeader,
    /// The spec bytes to send (need not decode).
    pub spec_bytes: Vec<u8>,
    /// Floats per observation message the session's publisher can carry.
    pub max_payload: usize,
}

/// The hello's ports, dropped once the daemon answered.
struct HelloPorts {
    service: HelloService,
    publisher: Publisher<Ipc, [u8], HelloHeader>,
    _event: EventService,
    notifier: Notifier<Ipc>,
}

/// One session with the daemon.
pub struct Client {
    instance: String,
    id: SessionId,
    opts: ClientOptions,
    max_payload: usize,
    seq: u64,
    last: ActHeader,
    /// the ACCEPTED reply said the session continues a checkpoint
    resumed: bool,
    last_status: Status,
    action: Vec<f32>,
    /// Set once the session is over (closed, rejected, shut down).
    over: Option<ClientError>,
    hello: Option<HelloPorts>,
    obs_pub: Publisher<Ipc, [f32], ObsHeader>,
    obs_notifier: Notifier<Ipc>,
    act_sub: Subscriber<Ipc, [f32], ActHeader>,
    act_listener: Listener<Ipc>,
    _obs_service: ObsService,
    _obs_event: EventService,
    act_service: ActService,
    _act_event: EventService,
    node: Node<Ipc>,
}

impl core::fmt::Debug for Client {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Client")
            .field("instance", &self.instance)
            .field("id", &self.id)
            .field("seq", &self.seq)
            .finish_non_exhaustive()
    }
}

fn unavailable(instance: &str, reason: impl Into<String>) -> ClientError {
    ClientError::DaemonUnavailable {
        instance: instance.to_string(),
        reason: reason.into(),
    }
}

/// The error of an unsolicited SHUTDOWN: the daemon stops (`SHUTTING_DOWN`), or it reclaimed
/// this session (`SESSION_CLOSED`, e.g. opened and never stepped within its idle timeout).
fn ended(instance: &str, h: &ActHeader) -> ClientError {
    if ErrorCode::from_u32(h.error_code) == Some(ErrorCode::SessionClosed) {
        ClientError::Rejected {
            code: ErrorCode::SessionClosed,
            message: h.message_text(),
        }
    } else {
        unavailable(instance, "the daemon is shutting down")
    }
}

impl Client {
    /// Opens a session: validates `spec` (with the protocol's default [`Limits`]), creates the
    /// session's services and ports, sends the hello and waits for the daemon's answer.
    pub fn connect(
        instance: &str,
        spec: &SessionSpec,
        opts: ClientOptions,
    ) -> Result<Client, ClientError> {
        validate_instance(instance)?;
        spec.validate(&Limits::default())?;
        let bytes = spec.encode()?;
        let id = SessionId::random().map_err(|e| ClientError::Ipc(e.to_string()))?;
        let raw = RawHello {
            header: HelloHeader::new(id),
            spec_bytes: bytes,
            max_payload: spec.obs_dim as usize + spec.action.dim(),
        };
        Self::connect_raw(instance, &raw, opts)
    }

    /// Sends a hello exactly as given (no local validation) and waits for the answer.
    /// For conformance tests and fuzzers of a daemon; applications use [`Client::connect`].
    /// If the session's services exist already (a reused id), they are opened, not created.
    pub fn connect_raw(
        instance: &str,
        hello: &RawHello,
        opts: ClientOptions,
    ) -> Result<Client, ClientError> {
        validate_instance(instance)?;
        let id = hello.header.session_id();
        let node = create_node("rsca-client").map_err(ClientError::Ipc)?;
        let hello_name = service_name(&hello_service_name(instance)).map_err(ClientError::Ipc)?;
        // The daemon creates `hello`; a client only opens it.
        let hello_service = match node
            .service_builder(&hello_name)
            .publish_subscribe::<[u8]>()
            .user_header::<HelloHeader>()
            .open()
        {
            Ok(s) => s,
            Err(e) => return Err(unavailable(instance, format!("no hello service ({e:?})"))),
        };
        let hello_event = match node.service_builder(&hello_name).event().open() {
            Ok(s) => s,
            Err(e) => return Err(unavailable(instance, format!("no hello event ({e:?})"))),
        };
        if hello_service.dynamic_config().number_of_subscribers() == 0 {
            node.try_cleanup_dead_nodes();
            if hello_service.dynamic_config().number_of_subscribers() == 0 {
                return Err(unavailable(instance, "no daemon subscribed to hello"));
            }
        }

        let obs_name = service_name(&obs_service_name(instance, id)).map_err(ClientError::Ipc)?;
        let act_name = service_name(&act_service_name(instance, id)).map_err(ClientError::Ipc)?;
        let obs_service = session_pubsub::<ObsHeader>(&node, &obs_name)
            .open_or_create()
            .map_err(ipc_err("obs service"))
            .map_err(ClientError::Ipc)?;
        let obs_event = session_event(&node, &obs_name)
            .open_or_create()
            .map_err(ipc_err("obs event"))
            .map_err(ClientError::Ipc)?;
        let act_service = session_pubsub::<ActHeader>(&node, &act_name)
            .open_or_create()
            .map_err(ipc_err("act service"))
            .map_err(ClientError::Ipc)?;
        let act_event = session_event(&node, &act_name)
            .open_or_create()
            .map_err(ipc_err("act event"))
            .map_err(ClientError::Ipc)?;
        let max_payload = hello.max_payload.max(1);
        let obs_pub = obs_service
            .publisher_builder()
            .initial_max_slice_len(max_payload)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(ipc_err("obs publisher"))
            .map_err(ClientError::Ipc)?;
        let obs_notifier = obs_event
            .notifier_builder()
            .create()
            .map_err(ipc_err("obs notifier"))
            .map_err(ClientError::Ipc)?;
        let act_sub = act_service
            .subscriber_builder()
            .buffer_size(SESSION_BUFFER)
            .create()
            .map_err(ipc_err("act subscriber"))
            .map_err(ClientError::Ipc)?;
        let act_listener = act_event
            .listener_builder()
            .create()
            .map_err(ipc_err("act listener"))
            .map_err(ClientError::Ipc)?;

        // The spec may be larger than MAX_SPEC_BYTES here (raw hellos test that limit).
        let hello_pub = hello_service
            .publisher_builder()
            .initial_max_slice_len(hello.spec_bytes.len().max(MAX_SPEC_BYTES))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| match e {
                // Every hello slot is taken by a client whose hello the daemon has not answered
                // yet (`ServerOptions::max_connecting`, 64): busy for now, not broken, so it is
                // DaemonUnavailable, which callers retry (found by 80 clients connecting at once
                // in `rsca bench capacity`).
                PublisherCreateError::ExceedsMaxSupportedPublishers => unavailable(
                    instance,
                    "as many clients as the daemon admits at once are connecting; try again",
                ),
                e => ClientError::Ipc(format!("hello publisher: {e:?}")),
            })?;
        let hello_notifier = hello_event
            .notifier_builder()
            .create()
            .map_err(ipc_err("hello notifier"))
            .map_err(ClientError::Ipc)?;

        let mut client = Client {
            instance: instance.to_string(),
            id,
            opts,
            max_payload,
            seq: 0,
            last: ActHeader::default(),
            last_status: Status::Accepted,
            resumed: false,
            action: Vec::with_capacity(MAX_REPLY_ACTION),
            over: None,
            hello: Some(HelloPorts {
                service: hello_service,
                publisher: hello_pub,
                _event: hello_event,
                notifier: hello_notifier,
            }),
            obs_pub,
            obs_notifier,
            act_sub,
            act_listener,
            _obs_service: obs_service,
            _obs_event: obs_event,
            act_service,
            _act_event: act_event,
            node,
        };
        client.send_hello(hello)?;
        let result = client.wait_reply(0);
        // The hello's ports are not needed any more, whatever the answer.
        client.hello = None;
        match result {
            Ok(Status::Accepted) => Ok(client),
            Ok(other) => Err(ClientError::Protocol(format!(
                "hello answered with {other:?}"
            ))),
            Err(e) => {
                client.over = Some(e.clone());
                Err(e)
            }
        }
    }

    fn send_hello(&mut self, hello: &RawHello) -> Result<(), ClientError> {
        let Some(h) = &self.hello else {
            return Err(ClientError::Protocol("hello already sent".into()));
        };
        let mut sample = h
            .publisher
            .loan_slice_uninit(hello.spec_bytes.len())
            .map_err(ipc_err("hello loan"))
            .map_err(ClientError::Ipc)?;
        *sample.user_header_mut() = hello.header;
        let sample = sample.write_from_slice(&hello.spec_bytes);
        sample
            .send()
            .map_err(ipc_err("hello send"))
            .map_err(ClientError::Ipc)?;
        h.notifier
            .notify()
            .map_err(ipc_err("hello notify"))
            .map_err(ClientError::Ipc)?;
        Ok(())
    }

    /// The session's id.
    pub fn id(&self) -> SessionId {
        self.id
    }

    /// The instance this client talks to.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The options it waits with.
    pub fn options(&self) -> ClientOptions {
        self.opts
    }

    /// Changes how the client waits from the next call on.
    pub fn set_options(&mut self, opts: ClientOptions) {
        self.opts = opts;
    }

    /// Whether the daemon continued a checkpoint for this session (`resume = must`, or `auto`
    /// when it kept one), as its ACCEPTED reply said.
    pub fn resumed(&self) -> bool {
        self.resumed
    }

    /// The last DECISION/DONE reply, if any.
    pub fn last(&self) -> Option<Reply<'_>> {
        matches!(self.last_status, Status::Decision | Status::Done)
            .then(|| Reply::from_header(&self.last, self.last_status, &self.action))
    }

    /// Starts an episode at `obs`; `client_action` is the client's own L-layer action (required
    /// when the spec's L-layer is `client`). Returns the first action.
    pub fn reset(
        &mut self,
        obs: &[f32],
        client_action: Option<&[f32]>,
    ) -> Result<Reply<'_>, ClientError> {
        let mut flags = 0;
        if client_action.is_some() {
            flags |= FLAG_HAS_CLIENT_ACTION;
        }
        self.exchange(KIND_RESET, flags, 0.0, 0.0, obs, client_action)
    }

    /// One control step: `obs` is s_t after the previous action, `reward` that action's
    /// reward. A terminated or truncated step answers DONE (no action).
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        obs: &[f32],
        reward: f32,
        terminated: bool,
        truncated: bool,
        client_action: Option<&[f32]>,
        difficulty: Option<f32>,
    ) -> Result<Reply<'_>, ClientError> {
        let mut flags = 0;
        if terminated {
            flags |= FLAG_TERMINATED;
        }
        if truncated {
            flags |= FLAG_TRUNCATED;
        }
        if client_action.is_some() {
            flags |= FLAG_HAS_CLIENT_ACTION;
        }
        if difficulty.is_some() {
            flags |= FLAG_HAS_DIFFICULTY;
        }
        self.exchange(
            KIND_STEP,
            flags,
            reward,
            difficulty.unwrap_or(0.0),
            obs,
            client_action,
        )
    }

    /// Sends a message with the given header fields and payload (`seq`, `obs_len` and
    /// `action_len` are filled in: `obs_len = payload.len()`, `action_len = 0`), for
    /// conformance tests of a daemon. Applications use [`Client::reset`] / [`Client::step`].
    ///
    /// Unlike every other call it sends even after the session is over, so a test can check
    /// what the daemon answers a message on a closed session. Returns the reply's status
    /// (REJECTED/ERROR become [`ClientError::Rejected`]); [`Client::last`] holds a DECISION.
    pub fn send_raw(
        &mut self,
        kind: u32,
        flags: u32,
        reward: f32,
        difficulty: f32,
        payload: &[f32],
    ) -> Result<Status, ClientError> {
        self.send(kind, flags, reward, difficulty, payload, None)?;
        let seq = self.seq;
        let status = self.wait_reply(seq)?;
        if matches!(status, Status::Decision | Status::Done) {
            self.last_status = status;
        }
        Ok(status)
    }

    /// Ends the session: sends CLOSE and waits for CLOSED.
    pub fn close(mut self) -> Result<(), ClientError> {
        if let Some(e) = self.over.take() {
            return match e {
                ClientError::Rejected {
                    code: ErrorCode::SessionClosed,
                    ..
                } => Ok(()),
                e => Err(e),
            };
        }
        self.send(KIND_CLOSE, 0, 0.0, 0.0, &[], None)?;
        let seq = self.seq;
        match self.wait_reply(seq) {
            Ok(Status::Closed) => {
                self.over = Some(closed_error());
                Ok(())
            }
            Ok(s) => Err(ClientError::Protocol(format!("CLOSE answered with {s:?}"))),
            Err(ClientError::Rejected {
                code: ErrorCode::SessionClosed,
                ..
            }) => {
                self.over = Some(closed_error());
                Ok(())
            }
            Err(e) => {
                self.over = Some(e.clone());
                Err(e)
            }
        }
    }

    fn exchange(
        &mut self,
        kind: u32,
        flags: u32,
        reward: f32,
        difficulty: f32,
        obs: &[f32],
        client_action: Option<&[f32]>,
    ) -> Result<Reply<'_>, ClientError> {
        if let Some(e) = &self.over {
            return Err(e.clone());
        }
        self.send(kind, flags, reward, difficulty, obs, client_action)?;
        let seq = self.seq;
        match self.wait_reply(seq)? {
            s @ (Status::Decision | Status::Done) => {
                self.last_status = s;
                Ok(Reply::from_header(&self.last, s, &self.action))
            }
            Status::Closed => {
                let e = closed_error();
                self.over = Some(e.clone());
                Err(e)
            }
            s => Err(ClientError::Protocol(format!(
                "message {seq} answered with {s:?}"
            ))),
        }
    }

    /// Writes one observation message straight into a loaned sample, sends it, notifies.
    fn send(
        &mut self,
        kind: u32,
        flags: u32,
        reward: f32,
        difficulty: f32,
        obs: &[f32],
        client_action: Option<&[f32]>,
    ) -> Result<(), ClientError> {
        let action = client_action.unwrap_or(&[]);
        let total = obs.len() + action.len();
        if total > self.max_payload {
            return Err(ClientError::Protocol(format!(
                "message of {total} floats exceeds the session's {} (obs_dim + action dim)",
                self.max_payload
            )));
        }
        let (Ok(obs_len), Ok(action_len)) = (u32::try_from(obs.len()), u32::try_from(action.len()))
        else {
            return Err(ClientError::Protocol("message too long".into()));
        };
        self.seq += 1;
        let mut sample = self
            .obs_pub
            .loan_slice_uninit(total)
            .map_err(ipc_err("obs loan"))
            .map_err(ClientError::Ipc)?;
        *sample.user_header_mut() = ObsHeader {
            seq: self.seq,
            kind,
            flags,
            reward,
            difficulty,
            obs_len,
            action_len,
        };
        let payload = sample.payload_mut();
        for (dst, src) in payload.iter_mut().zip(obs.iter().chain(action)) {
            dst.write(*src);
        }
        // SAFETY: the payload has exactly `total` = obs.len() + action.len() elements and the
        // loop above wrote every one of them from the chained iterator of that length.
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(ipc_err("obs send"))
            .map_err(ClientError::Ipc)?;
        self.obs_notifier
            .notify()
            .map_err(ipc_err("obs notify"))
            .map_err(ClientError::Ipc)?;
        Ok(())
    }

    /// Whether the daemon still has its ports: runs iceoryx2's dead-node cleanup first, so a
    /// killed daemon's ports disappear.
    fn daemon_alive(&self) -> bool {
        // The cleanup costs a TOML parse per node on the machine; a late reply from a daemon
        // whose process lives (a long plan, a paced rejection) needs none.
        let live = match &self.hello {
            Some(h) => owners_alive(|f| {
                h.service.dynamic_config().list_subscribers(|d| {
                    f(d.node_id);
                    CallbackProgression::Continue
                })
            }),
            None => owners_alive(|f| {
                self.act_service.dynamic_config().list_publishers(|d| {
                    f(d.node_id);
                    CallbackProgression::Continue
                })
            }),
        };
        if live {
            return true;
        }
        self.node.try_cleanup_dead_nodes();
        match &self.hello {
            // Before ACCEPTED the daemon is the hello subscriber.
            Some(h) => {
                h.service.dynamic_config().number_of_subscribers() > 0
                    || self.act_service.dynamic_config().number_of_publishers() > 0
            }
            None => self.act_service.dynamic_config().number_of_publishers() > 0,
        }
    }

    /// Waits for the reply to `seq`; skips stale replies; maps REJECTED/ERROR/CLOSED/SHUTDOWN.
    fn wait_reply(&mut self, seq: u64) -> Result<Status, ClientError> {
        let started = Instant::now();
        let deadline = started + self.opts.timeout;
        let mut next_check = started + LIVENESS_AFTER.min(self.opts.timeout / 2);
        loop {
            while let Some(sample) = self
                .act_sub
                .receive()
                .map_err(ipc_err("act receive"))
                .map_err(ClientError::Ipc)?
            {
                let h = *sample.user_header();
                let status = Status::from_u32(h.status);
                if status == Some(Status::Shutdown) {
                    let e = ended(&self.instance, &h);
                    self.over = Some(e.clone());
                    return Err(e);
                }
                if h.seq < seq {
                    continue; // the answer to a message that timed out earlier
                }
                if h.seq > seq {
                    return Err(ClientError::Protocol(format!(
                        "reply to seq {} while waiting for {seq}",
                        h.seq
                    )));
                }
                let Some(status) = status else {
                    return Err(ClientError::Protocol(format!(
                        "unknown status {}",
                        h.status
                    )));
                };
                return self.take_reply(h, status, sample.payload());
            }
            let now = Instant::now();
            if now >= deadline {
                if !self.daemon_alive() {
                    return Err(unavailable(&self.instance, "the daemon's ports are gone"));
                }
                return Err(ClientError::Timeout(self.opts.timeout));
            }
            if now >= next_check {
                if !self.daemon_alive() {
                    return Err(unavailable(&self.instance, "the daemon's ports are gone"));
                }
                next_check = now + LIVENESS_EVERY;
            }
            let sub = &self.act_sub;
            let p = pause(
                self.opts.wait,
                started,
                deadline.min(next_check),
                &self.act_listener,
                || sub.has_samples().unwrap_or(true),
            )
            .map_err(ClientError::Ipc)?;
            if p.peer_event {
                // A daemon notifier was dropped or found dead: look right away.
                next_check = Instant::now();
            }
        }
    }

    fn take_reply(
        &mut self,
        h: ActHeader,
        status: Status,
        payload: &[f32],
    ) -> Result<Status, ClientError> {
        let code = || {
            ErrorCode::from_u32(h.error_code).ok_or_else(|| {
                ClientError::Protocol(format!(
                    "unknown error code {}: {}",
                    h.error_code,
                    h.message_text()
                ))
            })
        };
        match status {
            Status::Accepted => {
                self.resumed = h.flags & crate::protocol::ACT_FLAG_RESUMED != 0;
                Ok(status)
            }
            Status::Closed => Ok(status),
            Status::Decision | Status::Done => {
                if payload.len() > MAX_REPLY_ACTION {
                    return Err(ClientError::Protocol(format!(
                        "action of {} floats exceeds {MAX_REPLY_ACTION}",
                        payload.len()
                    )));
                }
                self.action.clear();
                self.action.extend_from_slice(payload);
                self.last = h;
                Ok(status)
            }
            Status::Rejected => {
                let e = ClientError::Rejected {
                    code: code()?,
                    message: h.message_text(),
                };
                self.over = Some(e.clone());
                Err(e)
            }
            Status::Error => {
                let code = code()?;
                let e = ClientError::Rejected {
                    code,
                    message: h.message_text(),
                };
                if code == ErrorCode::SessionClosed {
                    self.over = Some(e.clone());
                }
                Err(e)
            }
            Status::Shutdown => Err(ended(&self.instance, &h)),
        }
    }
}

fn closed_error() -> ClientError {
    ClientError::Rejected {
        code: ErrorCode::SessionClosed,
        message: "the session was closed".into(),
    }
}

impl Drop for Client {
    /// Best effort: tells the daemon the session ends (no wait).
    fn drop(&mut self) {
        if self.over.is_none() {
            let _ = self.send(KIND_CLOSE, 0, 0.0, 0.0, &[], None);
        }
    }
}
