//! `Daemon::run`: the long-running service loop over iceoryx2 (DESIGN "Protocol", "Sessions").
//!
//! The main thread owns the [`Server`]: it waits on the hello listener, accepts or rejects
//! sessions, runs iceoryx2's dead-node cleanup every `cleanup_interval_ms` (≤ 100 ms), and
//! turns SIGINT/SIGTERM into a clean shutdown that tells every client. Each accepted session
//! gets its own thread, which blocks on the session's listener and answers its messages, so
//! sessions run in parallel and one session's CEM never queues behind another's; training runs
//! on the shared [`Trainer`] threads.

use std::collections::HashMap;

use hdrhistogram::Histogram;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rsca_core::agent::{AgentConfig, StepInput};
use rsca_core::dagger::DaggerConfig;
use rsca_core::ensemble::EnsembleConfig;
use rsca_core::policy::{LPolicy, LinearPolicy};
use rsca_ipc::protocol::{
    ObsKind, PRIOR_NO, PRIOR_OFF, PRIOR_YES, act_flags, mode_to_u32, trigger_to_u32,
};
use rsca_ipc::{
    CountersPublisher, ErrorCode, LLayerSpec, Resume, Server, ServerOptions, SessionCounters,
    SessionEndpoint, SessionId, SessionSpec, TelemetryPublisher, TelemetryRecord, WaitStrategy,
    Wake,
};
use thiserror::Error;
use tracing::{info, warn};

use crate::SessionError;
use crate::checkpoint::{Checkpoint, CheckpointError, Source, Store};
use crate::config::{DaemonConfig, SessionWait};
use crate::group::Groups;
use crate::session::{Prior, Request, Session, SessionSettings};
use crate::trainer::Trainer;

/// Why the daemon could not start or had to stop.
#[derive(Debug, Error)]
pub enum DaemonError {
    /// The configuration is invalid.
    #[error("config: {0}")]
    Config(String),
    /// The iceoryx2 endpoints failed (another daemon on this instance, bad instance name…).
    #[error(transparent)]
    Server(#[from] rsca_ipc::ServerError),
    /// A thread could not be started.
    #[error("thread: {0}")]
    Thread(String),
}

/// What a daemon did, returned when it stops.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DaemonReport {
    /// sessions accepted
    pub accepted: u64,
    /// hellos rejected
    pub rejected: u64,
    /// sessions whose client died
    pub dead_clients: u64,
    /// decisions sent
    pub decisions: u64,
    /// deadline misses
    pub deadline_misses: u64,
    /// checkpoints written
    pub checkpoints: u64,
    /// checkpoints that could not be written (logged) or were skipped because the writer
    /// was behind
    pub checkpoint_failures: u64,
    /// sessions reclaimed for never stepping within `idle_timeout_s`
    pub idle_reclaimed: u64,
}

struct Shared {
    stop: AtomicBool,
    decisions: AtomicU64,
    deadline_misses: AtomicU64,
    telemetry: Option<Mutex<TelemetryPublisher>>,
    counters: Option<Mutex<CountersPublisher>>,
    counters_interval: Duration,
    checkpoints: AtomicU64,
    checkpoint_failures: AtomicU64,
    idle_reclaimed: AtomicU64,
    /// `idle_timeout_s` (None: never)
    idle_timeout: Option<Duration>,
}

/// A named session's checkpointing: where its snapshots go and how often.
struct Saving {
    name: String,
    spec: SessionSpec,
    every: u64,
    writer: crossbeam_channel::Sender<Save>,
    last_saved_at: u64,
    /// Set once the name may be taken by a new session (after CLOSE's checkpoint is on disk).
    released: Arc<AtomicBool>,
    /// How this session's writes went, for its counters records.
    health: Arc<WriteHealth>,
}

/// One named session's checkpoint writes as the writer thread saw them.
#[derive(Default)]
struct WriteHealth {
    /// writes that failed
    failures: AtomicU64,
    /// the last write failed
    failing: AtomicBool,
}

/// One snapshot for the writer, and who waits for it to be on disk.
struct Save {
    checkpoint: Checkpoint,
    done: Option<crossbeam_channel::Sender<()>>,
    health: Arc<WriteHealth>,
}

impl Saving {
    /// Hands a snapshot to the writer thread. A periodic one is skipped if the writer is
    /// behind; the last one (`last`) waits up to 5 s for room, so it is not lost.
    fn save(&mut self, session: &Session, shared: &Shared, last: bool) {
        self.save_with(session, shared, last, None);
    }

    /// CLOSE: the last snapshot, written before the reply (a client may resume right after
    /// CLOSED), then the name is free for a new session.
    fn save_and_release(&mut self, session: &Session, shared: &Shared) {
        let (tx, rx) = crossbeam_channel::bounded(1);
        if self.save_with(session, shared, true, Some(tx))
            && rx.recv_timeout(Duration::from_secs(5)).is_err()
        {
            warn!(name = %self.name, "checkpoint at CLOSE not written within 5 s");
        }
        self.released.store(true, Ordering::Release);
    }

    fn save_with(
        &mut self,
        session: &Session,
        shared: &Shared,
        last: bool,
        done: Option<crossbeam_channel::Sender<()>>,
    ) -> bool {
        let decisions = session.stats().decisions;
        if !last && (self.every == 0 || decisions < self.last_saved_at + self.every) {
            return false;
        }
        if last && decisions == self.last_saved_at && self.last_saved_at > 0 {
            // Nothing new since the last save; still wait for it to be on disk.
            if let Some(d) = done {
                let c = Checkpoint::now(&self.name, &self.spec, session.agent().snapshot());
                return self
                    .writer
                    .send_timeout(
                        Save {
                            checkpoint: c,
                            done: Some(d),
                            health: Arc::clone(&self.health),
                        },
                        Duration::from_secs(5),
                    )
                    .is_ok();
            }
            return false;
        }
        self.last_saved_at = decisions;
        let save = Save {
            checkpoint: Checkpoint::now(&self.name, &self.spec, session.agent().snapshot()),
            done,
            health: Arc::clone(&self.health),
        };
        let sent = if last {
            self.writer
                .send_timeout(save, Duration::from_secs(5))
                .map_err(|_| ())
        } else {
            self.writer.try_send(save).map_err(|_| ())
        };
        if sent.is_err() {
            shared.checkpoint_failures.fetch_add(1, Ordering::Relaxed);
            warn!(name = %self.name, last, "checkpoint writer behind: snapshot skipped");
        }
        sent.is_ok()
    }
}

/// The checkpoint writer: one thread, so saves of one name stay in order and never run on a
/// session's thread.
fn write_checkpoints(store: Store, rx: crossbeam_channel::Receiver<Save>, shared: &Shared) {
    for Save {
        checkpoint: c,
        done,
        health,
    } in rx
    {
        let r = store.save(&c);
        if let Some(d) = done {
            let _ = d.send(());
        }
        match r {
            Ok(bytes) => {
                shared.checkpoints.fetch_add(1, Ordering::Relaxed);
                if health.failing.swap(false, Ordering::AcqRel) {
                    info!(name = %c.name, bytes, steps = c.state.counters.steps, "checkpoint saved again after failed writes");
                } else {
                    info!(name = %c.name, bytes, steps = c.state.counters.steps, "checkpoint saved");
                }
            }
            Err(e) => {
                shared.checkpoint_failures.fetch_add(1, Ordering::Relaxed);
                health.failures.fetch_add(1, Ordering::Relaxed);
                health.failing.store(true, Ordering::Release);
                // The session serves on; its newest good checkpoint stays where it was.
                warn!(name = %c.name, steps = c.state.counters.steps, error = %e, "checkpoint write failed; the session serves on and keeps its previous checkpoint");
            }
        }
    }
}

/// Opens the session a hello asks for: fresh, or resumed from its checkpoint; the flag says
/// which (`resume = auto` starts fresh when the daemon keeps no checkpoint of the name).
fn open_session(
    spec: &SessionSpec,
    config: &DaemonConfig,
    groups: &Groups,
    store: Option<&Store>,
) -> Result<(Session, bool), SessionError> {
    let settings = settings_from_spec(spec, config)?;
    if spec.resume == Resume::No {
        return Ok((Session::new(settings, groups)?, false));
    }
    let (Some(store), Some(name)) = (store, spec.name.as_deref()) else {
        return Err(SessionError::Spec(
            "resume needs a session name and a daemon with a state_dir".into(),
        ));
    };
    let (c, source) = match store.load(name) {
        Ok(found) => found,
        Err(CheckpointError::NotFound(_)) if spec.resume == Resume::Auto => {
            info!(
                name,
                "resume = auto: no checkpoint of this name, starting fresh"
            );
            return Ok((Session::new(settings, groups)?, false));
        }
        Err(CheckpointError::NotFound(_)) => {
            return Err(SessionError::Spec(format!(
                "resume: no checkpoint named {name:?}"
            )));
        }
        // A checkpoint that exists but cannot be read is not "none": starting fresh would
        // overwrite it.
        Err(e) => return Err(SessionError::Spec(format!("resume: {e}"))),
    };
    let mut theirs = c.spec.clone();
    theirs.resume = spec.resume;
    if &theirs != spec {
        return Err(SessionError::Spec(format!(
            "resume: the spec differs from the one checkpoint {name:?} was made with"
        )));
    }
    if source == Source::Previous {
        warn!(
            name,
            "resuming from the previous checkpoint (the newest was refused)"
        );
    }
    info!(
        name,
        steps = c.state.counters.steps,
        "session resumed from its checkpoint"
    );
    Ok((Session::resume(settings, groups, c.state)?, true))
}

struct SessionThread {
    /// the session's declared buffers (`SessionSpec::memory_floats` × 4), against the budget
    bytes: u64,
    stop: Arc<AtomicBool>,
    handle: JoinHandle<()>,
    /// The session's name is free again (CLOSE answered); `None` for unnamed sessions.
    released: Option<Arc<AtomicBool>>,
}

/// Converts a validated spec into what a session is built from.
pub fn settings_from_spec(
    spec: &SessionSpec,
    config: &DaemonConfig,
) -> Result<SessionSettings, SessionError> {
    let obs_dim = spec.obs_dim as usize;
    let mut distill = None;
    let l_layer = match &spec.l_layer {
        LLayerSpec::Client => LPolicy::Client,
        LLayerSpec::Linear { weights, bias } => LPolicy::Linear(
            LinearPolicy::new(weights.clone(), bias.clone(), obs_dim, spec.action.clone())
                .map_err(|e| SessionError::Spec(e.to_string()))?,
        ),
        // Read, checked and optimised here, once, on the main thread at session open (a few
        // ms for a small MLP); a relative path is the daemon's working directory's.
        LLayerSpec::Onnx { path } => LPolicy::External(
            rsca_onnx::load(
                std::path::Path::new(path),
                path,
                obs_dim,
                &spec.action,
                config.max_onnx_bytes,
            )
            .map_err(|e| SessionError::Onnx(e.to_string()))?,
        ),
        &LLayerSpec::Distill {
            distill_steps,
            dagger_rounds,
            epochs,
        } => {
            let mut d = DaggerConfig {
                distill_steps: distill_steps as usize,
                dagger_rounds: dagger_rounds as usize,
                ..DaggerConfig::default()
            };
            d.distill.epochs = epochs as usize;
            distill = Some(d);
            LPolicy::Client
        }
    };
    let agent = AgentConfig {
        seed: spec.seed,
        task: spec.task,
        gate: spec.gate.clone(),
        planner: spec.planner.clone(),
        ensemble: EnsembleConfig::default(),
        replay_capacity: spec.replay_capacity as usize,
        train_every: spec.train_every.max(1) as usize,
        online_training: spec.inline_training,
        warmup_steps: spec.warmup_steps as usize,
        calibration_steps: spec.calibration_steps as usize,
        obs_noise: spec.obs_noise,
        ..AgentConfig::default()
    };
    let deadline = spec
        .deadline_us
        .or(config.default_deadline_us)
        .map(|us| Duration::from_micros(us as u64));
    Ok(SessionSettings {
        obs_dim,
        action: spec.action.clone(),
        agent,
        l_layer,
        distill,
        deadline,
        model_group: spec.model_group.clone(),
    })
}

/// A typed error → the protocol's error code.
fn code_of(e: &SessionError) -> ErrorCode {
    match e {
        SessionError::Spec(_) | SessionError::GroupMismatch(_) => ErrorCode::SpecInvalid,
        SessionError::Onnx(_) => ErrorCode::OnnxInvalid,
        SessionError::StepBeforeReset => ErrorCode::StepBeforeReset,
        SessionError::ObsLength { .. } => ErrorCode::ObsLengthMismatch,
        SessionError::NonFinite(_) => ErrorCode::NonFinite,
        SessionError::BadAction(_) | SessionError::MissingClientAction => {
            ErrorCode::ClientActionInvalid
        }
        SessionError::Closed => ErrorCode::SessionClosed,
        SessionError::Agent(_) | SessionError::Internal(_) => ErrorCode::Internal,
    }
}

/// At most one log line per period for a kind of event that a client can cause at will (a
/// hello flood must not become a log flood); the line that is let through says how many were
/// held back since the last one.
struct LogBudget {
    period: Duration,
    last: Option<Instant>,
    held_back: u64,
}

impl LogBudget {
    fn new(period: Duration) -> Self {
        LogBudget {
            period,
            last: None,
            held_back: 0,
        }
    }

    /// `Some(held back since the last line)` if this event may be logged.
    fn admit(&mut self) -> Option<u64> {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < self.period)
        {
            self.held_back += 1;
            return None;
        }
        self.last = Some(now);
        Some(std::mem::take(&mut self.held_back))
    }
}

/// What a session thread tracks for its `counters` records.
struct Tally {
    started: Instant,
    last_publish: Instant,
    episodes: u64,
    /// µs; preallocated, so recording never allocates.
    latency: Option<Histogram<u64>>,
    /// a named session's checkpoint writes
    writes: Option<Arc<WriteHealth>>,
}

impl Tally {
    fn new(writes: Option<Arc<WriteHealth>>) -> Self {
        let now = Instant::now();
        Tally {
            started: now,
            last_publish: now,
            episodes: 0,
            latency: Histogram::new_with_bounds(1, 60_000_000, 2).ok(),
            writes,
        }
    }

    fn record(&mut self, latency: Duration) {
        if let Some(h) = self.latency.as_mut() {
            let _ = h.record((latency.as_micros() as u64).clamp(1, 60_000_000));
        }
    }

    fn counters(&self, id: SessionId, session: &Session, closed: bool) -> SessionCounters {
        let s = session.stats();
        let q = |p: f64| {
            self.latency
                .as_ref()
                .map_or(0.0, |h| h.value_at_quantile(p) as f32)
        };
        SessionCounters {
            session_hi: id.hi,
            session_lo: id.lo,
            decisions: s.decisions,
            slow: s.slow,
            deadline_misses: s.deadline_misses,
            errors: s.errors,
            weight_swaps: s.swaps,
            episodes: self.episodes,
            latency_p50_us: q(0.5),
            latency_p99_us: q(0.99),
            latency_max_us: self.latency.as_ref().map_or(0.0, |h| h.max() as f32),
            age_s: self.started.elapsed().as_secs_f32(),
            closed: u32::from(closed),
            checkpoint_failures: self
                .writes
                .as_ref()
                .map_or(0, |w| saturating_u32(w.failures.load(Ordering::Relaxed))),
            slow_disagreement: s.slow_disagreement,
            slow_surprise: s.slow_surprise,
            checkpoint_failing: self
                .writes
                .as_ref()
                .map_or(0, |w| u32::from(w.failing.load(Ordering::Acquire))),
            // The phase of the session's next decision.
            phase: session.agent().phase().code(),
            plans: s.plans,
            plan_iterations: s.plan_iterations,
            plans_cut: s.plans_cut,
            iterations: saturating_u32(session.agent().config().planner.iterations as u64),
            iteration_cap: saturating_u32(session.iteration_cap() as u64),
            budget_us: session
                .deadline()
                .map_or(0, |d| saturating_u32(d.as_micros() as u64)),
            prior: match session.prior() {
                Prior::Yes => PRIOR_YES,
                Prior::No => PRIOR_NO,
                Prior::Off => PRIOR_OFF,
            },
            calibration_drifts: session.agent().counters().calibration_drifts,
        }
    }

    /// Publishes the session's counters if a period has passed (or it is the last record).
    fn publish(&mut self, shared: &Shared, id: SessionId, session: &Session, closed: bool) {
        if !closed && self.last_publish.elapsed() < shared.counters_interval {
            return;
        }
        self.last_publish = Instant::now();
        if let Some(p) = &shared.counters
            && let Ok(p) = p.lock()
        {
            let _ = p.publish(&self.counters(id, session, closed));
        }
    }
}

/// `v`, or `u32::MAX` if it does not fit (a counters field).
fn saturating_u32(v: u64) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

/// Consecutive failed hello waits after which the daemon gives up (1 s of them).
const MAX_WAIT_FAILURES: u32 = 100;

/// A session thread's wait bound while messages come (it sees a stop this late at most).
const BUSY_WAIT: Duration = Duration::from_millis(50);
/// No message for this long: the session is quiet…
const QUIET_AFTER: Duration = Duration::from_secs(1);
/// …and waits this long at most, without spinning.
const QUIET_WAIT: Duration = Duration::from_millis(250);

/// One session's thread: wait on its listener, answer each message in order.
fn serve_session(
    mut ep: SessionEndpoint,
    mut session: Session,
    trainer: Arc<Trainer>,
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    strategy: WaitStrategy,
    mut saving: Option<Saving>,
) {
    let id = ep.id();
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    let mut tally = Tally::new(saving.as_ref().map(|s| Arc::clone(&s.health)));
    // A client that opens sessions and never steps them would hold their slots and memory.
    let mut stepped = false;
    let mut last_message = Instant::now();
    while !stop.load(Ordering::Acquire) && !shared.stop.load(Ordering::Acquire) {
        tally.publish(&shared, id, &session, false);
        if let Some(idle) = shared.idle_timeout
            && !stepped
            && tally.started.elapsed() >= idle
        {
            let msg = format!(
                "no RESET or STEP in {} s: session reclaimed",
                idle.as_secs()
            );
            info!(session = %id, "{msg}");
            shared.idle_reclaimed.fetch_add(1, Ordering::Relaxed);
            let _ = ep.reclaim(&msg);
            break;
        }
        // A session that has been quiet for a while waits without spinning and wakes less
        // often: 28 idle sessions waking every 50 ms with a spin cost four paced sessions
        // beside them 3–5× their round-trip p99 on 2 cores (`rsca bench rogue`). A message
        // wakes the thread at once either way; only a stop is seen up to QUIET_WAIT later.
        let quiet = last_message.elapsed() >= QUIET_AFTER;
        let (how, bound) = if quiet {
            (WaitStrategy::Block, QUIET_WAIT)
        } else {
            (strategy, BUSY_WAIT)
        };
        match ep.wait(how, bound) {
            Ok(true) => last_message = Instant::now(),
            Ok(false) => {
                if !ep.client_alive() {
                    break;
                }
                continue;
            }
            Err(e) => {
                warn!(session = %id, error = %e, "session wait failed");
                break;
            }
        }
        while let Some(msg) = ep.try_recv() {
            let t_recv = Instant::now();
            // Copy out of the sample so the reply can borrow the endpoint.
            let parsed = msg.map(|m| {
                obs.clear();
                obs.extend_from_slice(m.obs);
                act.clear();
                let has_act = m.client_action.is_some_and(|a| {
                    act.extend_from_slice(a);
                    true
                });
                (
                    m.kind,
                    m.reward,
                    m.terminated,
                    m.truncated,
                    m.difficulty,
                    has_act,
                )
            });
            let reply = match parsed {
                Err(code) => ep.reply_error(code, code.describe()),
                Ok((ObsKind::Close, ..)) => {
                    if let Some(sv) = saving.as_mut() {
                        sv.save_and_release(&session, &shared);
                    }
                    session.close();
                    ep.reply_closed()
                }
                Ok((kind, reward, terminated, truncated, difficulty, has_act)) => {
                    stepped = true;
                    let client_action = has_act.then_some(&act[..]);
                    let req = match kind {
                        ObsKind::Reset => Request::Reset {
                            obs: &obs,
                            client_action,
                        },
                        _ => Request::Step {
                            input: StepInput {
                                obs: &obs,
                                reward,
                                terminated,
                                truncated,
                                difficulty: difficulty.map_or(f64::NAN, f64::from),
                                client_action,
                            },
                        },
                    };
                    let is_reset = matches!(req, Request::Reset { .. });
                    match session.handle(req, &trainer) {
                        Ok(d) => {
                            tally.episodes += u64::from(is_reset);
                            shared.decisions.fetch_add(1, Ordering::Relaxed);
                            if d.deadline_missed {
                                shared.deadline_misses.fetch_add(1, Ordering::Relaxed);
                            }
                            let r = ep.reply_decision(&d, d.deadline_missed);
                            if let Some(why) = session.take_no_prior_note() {
                                info!(session = %id, "the planner runs without a policy prior or tail: {why}");
                            }
                            if let Some(d) = session.take_calibration_drift() {
                                warn!(session = %id, at = d.at, size = d.size, separation = d.separation, "the world moved inside the calibration window and stayed moved: its reference was measured on the decisions before the change point");
                            }
                            if let Some(sv) = saving.as_mut() {
                                sv.save(&session, &shared, false);
                            }
                            if let Some(t) = &shared.telemetry
                                && let Ok(p) = t.lock()
                            {
                                let _ = p.publish(&TelemetryRecord {
                                    session_hi: id.hi,
                                    session_lo: id.lo,
                                    step: session.agent().counters().steps,
                                    alpha: d.alpha,
                                    uncertainty: d.uncertainty,
                                    mode: mode_to_u32(d.mode),
                                    latency_us: t_recv.elapsed().as_secs_f32() * 1e6,
                                    difficulty: difficulty.unwrap_or(f32::NAN),
                                    deadline_missed: u32::from(d.deadline_missed),
                                    surprise: d.surprise,
                                    signal: d.signal,
                                    trigger: trigger_to_u32(d.trigger),
                                    flags: act_flags(&d),
                                    plan_iterations: d.plan_iterations,
                                    reserved: 0,
                                });
                            }
                            r
                        }
                        Err(e) => {
                            warn!(session = %id, error = %e, "request refused");
                            ep.reply_error(code_of(&e), &e.to_string())
                        }
                    }
                }
            };
            tally.record(t_recv.elapsed());
            if let Err(e) = reply {
                warn!(session = %id, error = %e, "reply failed");
            }
        }
    }
    // Client gone or daemon stopping: a named session keeps what it learned, on disk before
    // the thread ends and its name is free, so a client that reconnects at once resumes from
    // this checkpoint and not an older one.
    if let Some(sv) = saving.as_mut()
        && !session.is_closed()
    {
        sv.save_and_release(&session, &shared);
    }
    tally.publish(&shared, id, &session, true);
    info!(session = %id, decisions = session.stats().decisions, "session ended");
}

/// The daemon (a library, so the CLI, the Python package and tests can host it).
pub struct Daemon;

impl Daemon {
    /// Serves until `stop` is set or SIGINT/SIGTERM arrives; then tells every client and returns.
    pub fn run(config: &DaemonConfig, stop: Arc<AtomicBool>) -> Result<DaemonReport, DaemonError> {
        config.validate().map_err(DaemonError::Config)?;
        let mut server = Server::new(
            &config.instance,
            ServerOptions {
                max_sessions: config.max_sessions,
                max_sessions_per_client: config.max_sessions_per_client,
                ..ServerOptions::default()
            },
        )?;
        let trainer = Arc::new(
            Trainer::start(config.trainer_threads, config.trainer_queue)
                .map_err(|e| DaemonError::Thread(e.to_string()))?,
        );
        let telemetry = if config.telemetry {
            match server.telemetry_publisher() {
                Ok(p) => Some(Mutex::new(p)),
                Err(e) => {
                    warn!(error = %e, "telemetry disabled");
                    None
                }
            }
        } else {
            None
        };
        let counters = if config.telemetry {
            match server.counters_publisher() {
                Ok(p) => Some(Mutex::new(p)),
                Err(e) => {
                    warn!(error = %e, "session counters disabled");
                    None
                }
            }
        } else {
            None
        };
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            decisions: AtomicU64::new(0),
            deadline_misses: AtomicU64::new(0),
            telemetry,
            counters,
            counters_interval: Duration::from_millis(config.counters_interval_ms),
            checkpoints: AtomicU64::new(0),
            checkpoint_failures: AtomicU64::new(0),
            idle_reclaimed: AtomicU64::new(0),
            idle_timeout: (config.idle_timeout_s > 0)
                .then(|| Duration::from_secs(config.idle_timeout_s)),
        });
        let store = match &config.state_dir {
            Some(d) => {
                let store = Store::open(d).map_err(|e| DaemonError::Config(e.to_string()))?;
                store.remove_temp_files();
                Some(store)
            }
            None => None,
        };
        let (ckpt_tx, writer) = match &store {
            Some(st) => {
                let (tx, rx) = crossbeam_channel::bounded::<Save>(64);
                let (st, sh) = (st.clone(), Arc::clone(&shared));
                let h = std::thread::Builder::new()
                    .name("rsca-checkpoints".into())
                    .spawn(move || write_checkpoints(st, rx, &sh))
                    .map_err(|e| DaemonError::Thread(e.to_string()))?;
                (Some(tx), Some(h))
            }
            None => (None, None),
        };
        // Named sessions alive now (a name has one writer at a time).
        let mut names: HashMap<String, SessionId> = HashMap::new();
        let groups = Groups::new();
        let mut threads: HashMap<SessionId, SessionThread> = HashMap::new();
        let mut report = DaemonReport::default();
        let interval = Duration::from_millis(config.cleanup_interval_ms);
        let budget = config.memory_budget_bytes();
        info!(
            memory_budget_mib = budget >> 20,
            "sessions' declared buffers are bounded"
        );
        let mut last_cleanup = Instant::now();
        let mut rejections = LogBudget::new(Duration::from_secs(1));
        let mut wait_failures = 0u32;
        info!(instance = %config.instance, "rsca daemon serving");
        'serve: while !stop.load(Ordering::Acquire) {
            // A wait that fails (a WaitSet that cannot be made for a moment) is retried: the
            // daemon's sessions run on their own threads and must not die with it.
            let wakes = match server.wait(&[], interval) {
                Ok(w) => {
                    wait_failures = 0;
                    w
                }
                Err(e) if wait_failures < MAX_WAIT_FAILURES => {
                    wait_failures += 1;
                    warn!(error = %e, wait_failures, "hello wait failed; retrying");
                    std::thread::sleep(Duration::from_millis(10));
                    Vec::new()
                }
                Err(e) => return Err(e.into()),
            };
            for w in wakes {
                match w {
                    Wake::Terminate => break 'serve,
                    Wake::Hello => {}
                    Wake::Session(_) => {}
                }
            }
            while let Some(hello) = server.poll_hello() {
                let req = match hello {
                    Ok(r) => r,
                    Err(rej) => {
                        if let Some(more) = rejections.admit() {
                            warn!(session = %rej.id, code = %rej.code, message = %rej.message, suppressed = more, "hello rejected");
                        }
                        report.rejected += 1;
                        continue;
                    }
                };
                let name = req.spec.name.clone();
                // A name whose session answered CLOSE is free even before its thread ends.
                names.retain(|_, id| {
                    threads
                        .get(id)
                        .and_then(|t| t.released.as_ref())
                        .is_none_or(|r| !r.load(Ordering::Acquire))
                });
                // The memory budget, before anything of the session is allocated.
                let bytes = req.spec.memory_floats().saturating_mul(4);
                let used: u64 = threads.values().map(|t| t.bytes).sum();
                if used.saturating_add(bytes) > budget {
                    const MIB: f64 = (1u64 << 20) as f64;
                    // Short enough for ActHeader's message field.
                    let msg = format!(
                        "buffers need {:.1} MiB; budget {:.1} MiB, {:.1} MiB used by {} sessions",
                        bytes as f64 / MIB,
                        budget as f64 / MIB,
                        used as f64 / MIB,
                        threads.len()
                    );
                    warn!(session = %req.id, "hello rejected: {msg}");
                    let _ = server.reject(req.id, ErrorCode::MemoryBudget, &msg);
                    report.rejected += 1;
                    continue;
                }
                let built = match &name {
                    Some(n) if names.contains_key(n) => Err(SessionError::Spec(format!(
                        "a session named {n:?} is already live"
                    ))),
                    _ => open_session(&req.spec, config, &groups, store.as_ref()),
                };
                let (session, resumed) = match built {
                    Ok(s) => s,
                    Err(e) => {
                        warn!(session = %req.id, error = %e, "session refused");
                        let _ = server.reject(req.id, code_of(&e), &e.to_string());
                        report.rejected += 1;
                        continue;
                    }
                };
                let ep = match server.accept_with(req.id, resumed) {
                    Ok(ep) => ep,
                    Err(e) => {
                        warn!(session = %req.id, error = %e, "accept failed");
                        continue;
                    }
                };
                let st = Arc::new(AtomicBool::new(false));
                let (tr, sh, st2) = (Arc::clone(&trainer), Arc::clone(&shared), Arc::clone(&st));
                let wait = match config.session_wait {
                    SessionWait::Block => WaitStrategy::Block,
                    SessionWait::Spin => WaitStrategy::Spin,
                    SessionWait::Hybrid => WaitStrategy::Hybrid { spin_us: 20 },
                };
                let released = Arc::new(AtomicBool::new(false));
                let saving = match (&name, &ckpt_tx) {
                    (Some(n), Some(tx)) => {
                        names.insert(n.clone(), req.id);
                        Some(Saving {
                            name: n.clone(),
                            spec: req.spec.clone(),
                            every: config.checkpoint_every,
                            writer: tx.clone(),
                            last_saved_at: 0,
                            released: Arc::clone(&released),
                            health: Arc::default(),
                        })
                    }
                    _ => None,
                };
                let released = saving.is_some().then_some(released);
                let handle = std::thread::Builder::new()
                    .name(format!("rsca-session-{}", &req.id.to_string()[..8]))
                    .spawn(move || serve_session(ep, session, tr, sh, st2, wait, saving))
                    .map_err(|e| DaemonError::Thread(e.to_string()))?;
                threads.insert(
                    req.id,
                    SessionThread {
                        bytes,
                        stop: st,
                        handle,
                        released,
                    },
                );
                report.accepted += 1;
            }
            if last_cleanup.elapsed() >= interval {
                last_cleanup = Instant::now();
                for id in server.cleanup_dead_clients() {
                    report.dead_clients += 1;
                    if let Some(t) = threads.get(&id) {
                        t.stop.store(true, Ordering::Release);
                    }
                    info!(session = %id, "client gone: session closed");
                }
                // Reap finished session threads.
                let done: Vec<SessionId> = threads
                    .iter()
                    .filter(|(_, t)| t.handle.is_finished())
                    .map(|(id, _)| *id)
                    .collect();
                for id in done {
                    if let Some(t) = threads.remove(&id) {
                        let _ = t.handle.join();
                    }
                    names.retain(|_, v| *v != id);
                }
            }
        }
        info!("rsca daemon shutting down");
        shared.stop.store(true, Ordering::Release);
        let told = server.shutdown();
        info!(clients = told, "clients told");
        for (_, t) in threads.drain() {
            let _ = t.handle.join();
        }
        // Every session thread has handed over its last snapshot: let the writer finish.
        drop(ckpt_tx);
        if let Some(w) = writer {
            let _ = w.join();
        }
        report.checkpoints = shared.checkpoints.load(Ordering::Relaxed);
        report.checkpoint_failures = shared.checkpoint_failures.load(Ordering::Relaxed);
        report.idle_reclaimed = shared.idle_reclaimed.load(Ordering::Relaxed);
        report.decisions = shared.decisions.load(Ordering::Relaxed);
        report.deadline_misses = shared.deadline_misses.load(Ordering::Relaxed);
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rsca_core::ActionSpace;
    use rsca_core::gate::GateKind;
    use rsca_core::planner::CemConfig;
    use rsca_core::task::Task;
    use rsca_envs::{CartPole, Env};

    /// A CartPole session whose planner acts at every gated step, after a short warm-up fitted
    /// inside the step.
    fn planning_spec(l_layer: LLayerSpec) -> SessionSpec {
        let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
        s.l_layer = l_layer;
        s.gate.kind = GateKind::AlwaysSlow;
        s.warmup_steps = 20;
        s.calibration_steps = 0;
        s.inline_training = true;
        s.seed = 5;
        s
    }

    fn linear() -> LLayerSpec {
        LLayerSpec::Linear {
            weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
            bias: vec![0.0; 2],
        }
    }

    fn open(spec: &SessionSpec) -> Session {
        let settings = settings_from_spec(spec, &DaemonConfig::default()).unwrap();
        Session::new(settings, &Groups::new()).unwrap()
    }

    /// `steps` STEPs of CartPole (a client L-layer's action is 0 or 1 in turn); returns the
    /// decisions' (plans, iterations) as the replies told them.
    fn drive(session: &mut Session, steps: usize) -> (u64, u64) {
        let trainer = Trainer::start(1, 4).unwrap();
        let client = matches!(session.agent().policy(), LPolicy::Client);
        let mut env = CartPole::new();
        let mut obs = [0.0f32; 4];
        env.reset(Some(5), &mut obs);
        let (mut plans, mut iterations) = (0, 0);
        let mut count = |d: &rsca_core::agent::Decision| {
            plans += u64::from(d.plan_iterations > 0);
            iterations += u64::from(d.plan_iterations);
        };
        let act = |i: usize| [(i % 2) as f32];
        let reset = |session: &mut Session, obs: &[f32], i| {
            let a = act(i);
            let req = Request::Reset {
                obs,
                client_action: client.then_some(&a[..]),
            };
            session.handle(req, &trainer).unwrap()
        };
        let mut d = reset(session, &obs, 0);
        count(&d);
        for i in 1..=steps {
            let o = env.step(d.action(), &mut obs).unwrap();
            let a = act(i);
            let input = StepInput {
                obs: &obs,
                reward: o.reward as f32,
                terminated: o.terminated,
                truncated: o.truncated,
                difficulty: f64::NAN,
                client_action: client.then_some(&a[..]),
            };
            d = session.handle(Request::Step { input }, &trainer).unwrap();
            count(&d);
            if d.done {
                env.reset(None, &mut obs);
                d = reset(session, &obs, i);
                count(&d);
            }
        }
        (plans, iterations)
    }

    #[test]
    fn the_counters_carry_the_plans_their_iterations_and_the_prior() {
        let id = SessionId { hi: 1, lo: 2 };
        // A client L-layer: every gated decision plans its I = 3 iterations, without a prior.
        let mut s = open(&planning_spec(LLayerSpec::Client));
        assert_eq!(s.take_no_prior_note(), None, "no plan yet");
        let (plans, iterations) = drive(&mut s, 60);
        let c = Tally::new(None).counters(id, &s, false);
        assert!(plans >= 30, "the planner acted after the warm-up: {plans}");
        assert_eq!((c.plans, c.plan_iterations), (plans, iterations));
        assert_eq!(c.plan_iterations, 3 * c.plans);
        assert_eq!(c.plans, c.slow, "every plan was a Slow-Mode decision");
        assert_eq!(c.plans_cut, 0);
        assert_eq!((c.iterations, c.iteration_cap, c.budget_us), (3, 3, 0));
        assert_eq!(c.prior, PRIOR_NO);
        // The first plan left one note for the log, naming the client L-layer.
        let note = s.take_no_prior_note().expect("a note after the first plan");
        assert!(note.contains("client"), "{note}");
        assert_eq!(s.take_no_prior_note(), None, "once per session");

        // A linear L-layer, with a time budget and the anytime cap: the planner gets the
        // prior, and a budget of 1 s lets every plan run to the cap.
        let mut spec = planning_spec(linear());
        spec.planner.max_iterations = 12;
        spec.deadline_us = Some(1_000_000);
        let mut s = open(&spec);
        let (plans, iterations) = drive(&mut s, 40);
        let c = Tally::new(None).counters(id, &s, false);
        assert!(plans >= 10, "{plans}");
        assert_eq!((c.plans, c.plan_iterations), (plans, iterations));
        assert_eq!(c.plan_iterations, 12 * c.plans);
        assert_eq!(c.plans_cut, 0);
        assert_eq!(
            (c.iterations, c.iteration_cap, c.budget_us),
            (3, 12, 1_000_000)
        );
        assert_eq!(c.prior, PRIOR_YES);
        assert_eq!(s.take_no_prior_note(), None);
    }

    #[test]
    fn the_prior_is_off_for_alg_2_and_waits_for_a_distilled_l_layer() {
        let id = SessionId::default();
        let counters = |spec: &SessionSpec| Tally::new(None).counters(id, &open(spec), false);
        // Alg. 2 asks for no prior, whatever the L-layer.
        for l in [LLayerSpec::Client, linear()] {
            let mut spec = planning_spec(l);
            spec.planner = CemConfig::paper();
            assert_eq!(counters(&spec).prior, PRIOR_OFF);
        }
        // A distilling session plans without one until its L-layer is distilled.
        let spec = planning_spec(LLayerSpec::Distill {
            distill_steps: 10,
            dagger_rounds: 1,
            epochs: 1,
        });
        assert_eq!(counters(&spec).prior, PRIOR_NO);
        // Nothing planned yet: no plans, and no budget without a deadline.
        let c = counters(&planning_spec(linear()));
        assert_eq!((c.plans, c.plan_iterations, c.plans_cut), (0, 0, 0));
        assert_eq!((c.prior, c.iteration_cap, c.budget_us), (PRIOR_YES, 3, 0));
    }

    #[test]
    fn a_log_budget_lets_one_line_through_per_period_and_counts_the_rest() {
        let mut b = super::LogBudget::new(std::time::Duration::from_millis(50));
        assert_eq!(b.admit(), Some(0));
        assert_eq!(b.admit(), None);
        assert_eq!(b.admit(), None);
        std::thread::sleep(std::time::Duration::from_millis(60));
        assert_eq!(b.admit(), Some(2));
        assert_eq!(b.admit(), None);
    }
}
