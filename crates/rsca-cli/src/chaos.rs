//! `rsca bench chaos`: a chaos soak. A real `rsca serve` child process keeps named sessions'
//! checkpoints in a temporary state directory; N paced CartPole client *processes* (the hidden
//! `rsca bench chaos-client`), each a named session with `resume = auto`, talk to it; and a
//! seeded schedule of faults goes on all the time: a random client SIGKILLed (and restarted
//! with the same session name), SIGSTOPped and SIGCONTed a few seconds later, or restarted
//! cleanly, every few seconds; the daemon itself SIGKILLed and restarted on the same state
//! directory every `--daemon-kill-every-s`.
//!
//! Each client prints one JSON line per event and at least one a second on stdout (decisions
//! since its last line, typed errors by kind, its late replies with CLOCK_MONOTONIC
//! timestamps, and on each (re)connect whether the daemon resumed the session or started it
//! fresh); the supervisor reads every child on a thread of its own and tolerates lines that
//! are not JSON.
//!
//! What the run must show (the process exits non-zero otherwise): no checkpoint lost or
//! corrupted ([`Book`] defines both precisely) and no client hung ([`HANG_BOUND`],
//! [`EXIT_BOUND`]). It reports besides: decisions, sessions resumed and started fresh, errors by
//! kind, faults injected by kind, the peak RSS (VmHWM) of each daemon generation, and the late
//! replies sorted into the host's and rsca's by one stall [`Canary`] in the supervisor (the
//! clients' CLOCK_MONOTONIC timestamps are system-wide, so they compare with its stalls).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, IsTerminal, Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};
use clap::Args;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rsca_core::gate::GateConfig;
use rsca_daemon::checkpoint::{CheckpointError, Source, Store};
use rsca_envs::{CartPole, Env};
use rsca_ipc::canary::Canary;
use rsca_ipc::{
    Client, ClientError, ClientOptions, Resume, SessionSpec, TelemetrySubscriber, WaitStrategy,
};
use serde_json::{Value, json};

use crate::serve::{ClientPlan, Schedule, Shift, canary_json, cartpole_spec};

/// A client child that prints no line for this long (while not stopped by the supervisor) has
/// hung: every wait of a client is bounded well below it (a reply or a hello by
/// [`CLIENT_TIMEOUT`], the telemetry look-up after a connect by 0.5 s), and it prints between
/// any two of them at least once a second.
pub const HANG_BOUND: Duration = Duration::from_secs(10);
/// A client told to quit (its stdin closed) that has not exited this long after has hung.
pub const EXIT_BOUND: Duration = Duration::from_secs(10);
/// Longest wait of a client for one reply or for the daemon's answer to its hello.
pub const CLIENT_TIMEOUT: Duration = Duration::from_secs(2);
/// How long a SIGSTOPped client stays stopped: at least this… The daemon has no liveness
/// timeout for a client that is alive but silent (iceoryx2's dead-node detection sees only dead
/// processes; `idle_timeout_s` reclaims only sessions that never stepped), so what a stop
/// exercises is the client's own timers: a reply it waits for outlives its [`CLIENT_TIMEOUT`]
/// while it is stopped, and its pacing must not burst to catch up afterwards.
pub const STOP_MIN: Duration = Duration::from_secs(2);
/// …and at most this.
pub const STOP_MAX: Duration = Duration::from_secs(4);
/// Bound on the daemon's exit after SIGTERM at the end of the run.
const DAEMON_EXIT_BOUND: Duration = Duration::from_secs(15);
/// Late replies kept per client line (the rest are counted).
const LATE_PER_LINE: usize = 500;
/// Problem descriptions kept for the report.
const MAX_PROBLEMS: usize = 50;

/// `rsca bench chaos`'s flags.
#[derive(Args)]
pub struct ChaosArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Run time, minutes.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Client processes, each a named session.
    #[arg(long, default_value_t = 8)]
    sessions: usize,
    /// Seed of the fault schedule.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Mean time between client faults, s.
    #[arg(long, default_value_t = 3.0)]
    fault_every_s: f64,
    /// The daemon is SIGKILLed and restarted this often, s.
    #[arg(long, default_value_t = 300.0)]
    daemon_kill_every_s: f64,
    /// Control rate of each client, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// The daemon's `--checkpoint-every` (decisions; 300 at 100 Hz is every 3 s).
    #[arg(long, default_value_t = 300)]
    checkpoint_every: u64,
    /// Warm-up transitions of each session.
    #[arg(long, default_value_t = 300)]
    warmup: u32,
    /// Keep the run's directory (state dir and logs) even when the run passes.
    #[arg(long)]
    keep_dir: bool,
}

/// `rsca bench chaos-client`'s flags (the supervisor's children; hidden).
#[derive(Args)]
pub struct ChaosClientArgs {
    /// Service instance of the daemon.
    #[arg(long)]
    instance: String,
    /// This client's index (its session is named `chaos-<index>`).
    #[arg(long)]
    index: usize,
    /// Control rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Warm-up transitions of the session.
    #[arg(long, default_value_t = 300)]
    warmup: u32,
    /// Give up reconnecting after this long without a session, s.
    #[arg(long, default_value_t = 30.0)]
    reconnect_s: f64,
    /// Seed of the simulator (a restarted client starts a new episode stream).
    #[arg(long, default_value_t = 0)]
    sim_seed: u64,
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum FaultKind {
    /// SIGKILL a client, then start it again with the same session name.
    ClientKill,
    /// SIGSTOP a client, SIGCONT it [`Fault::stop_for`] later.
    ClientStop,
    /// Close a client's stdin (it closes its session and exits), then start it again.
    ClientRestart,
    /// SIGKILL the daemon, check the checkpoints, start a new daemon on the same state dir.
    DaemonKill,
}

impl FaultKind {
    /// Every kind.
    pub const ALL: [FaultKind; 4] = [
        FaultKind::ClientKill,
        FaultKind::ClientStop,
        FaultKind::ClientRestart,
        FaultKind::DaemonKill,
    ];

    /// The name in the report.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::ClientKill => "client_kill",
            FaultKind::ClientStop => "client_stop",
            FaultKind::ClientRestart => "client_restart",
            FaultKind::DaemonKill => "daemon_kill",
        }
    }
}

/// One fault of the schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fault {
    /// When, from the start of the run.
    pub at: Duration,
    /// What.
    pub kind: FaultKind,
    /// The client (0 for [`FaultKind::DaemonKill`]).
    pub client: usize,
    /// How long a [`FaultKind::ClientStop`] lasts (zero otherwise).
    pub stop_for: Duration,
}

/// The run's faults in time order, a function of its arguments alone. Client faults come
/// `fault_every × U(0.5, 1.5)` apart, from `fault_every` on, until 3 s before the end; their
/// kinds in blocks of three, each block a random order of kill, stop and restart (so any three
/// consecutive blocks' worth has every kind); a stop lasts U([`STOP_MIN`], [`STOP_MAX`]).
/// Daemon kills come at every multiple of `daemon_kill_every` up to 5 s before the end.
pub fn schedule(
    seed: u64,
    total: Duration,
    sessions: usize,
    fault_every: Duration,
    daemon_kill_every: Duration,
) -> Vec<Fault> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let end = total.saturating_sub(Duration::from_secs(3));
    let mut t = fault_every;
    let mut block: Vec<FaultKind> = Vec::new();
    while sessions > 0 && !fault_every.is_zero() && t < end {
        if block.is_empty() {
            block = vec![
                FaultKind::ClientKill,
                FaultKind::ClientStop,
                FaultKind::ClientRestart,
            ];
            block.shuffle(&mut rng);
        }
        let kind = block.pop().unwrap_or(FaultKind::ClientKill);
        let stop_for = if kind == FaultKind::ClientStop {
            Duration::from_secs_f64(
                rng.random_range(STOP_MIN.as_secs_f64()..STOP_MAX.as_secs_f64()),
            )
        } else {
            Duration::ZERO
        };
        out.push(Fault {
            at: t,
            kind,
            client: rng.random_range(0..sessions),
            stop_for,
        });
        t += fault_every.mul_f64(rng.random_range(0.5..1.5));
    }
    if !daemon_kill_every.is_zero() {
        let mut k = 1u32;
        while daemon_kill_every * k + Duration::from_secs(5) <= total {
            out.push(Fault {
                at: daemon_kill_every * k,
                kind: FaultKind::DaemonKill,
                client: 0,
                stop_for: Duration::ZERO,
            });
            k += 1;
        }
    }
    out.sort_by(|a, b| a.at.cmp(&b.at).then(a.kind.cmp(&b.kind)));
    out
}

/// CLOCK_MONOTONIC, ns (the clock `Instant` reads on Linux, the same in every process).
fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and CLOCK_MONOTONIC a clock Linux has.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    if rc != 0 {
        return 0;
    }
    (ts.tv_sec.max(0) as u64) * 1_000_000_000 + ts.tv_nsec.clamp(0, 999_999_999) as u64
}

fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The session of client `index`: the built-in CartPole spec, named, `resume = auto`. The same
/// for every start of the client (a resumed spec must equal the checkpoint's).
fn chaos_spec(index: usize, rate: f64, warmup: u32) -> Result<SessionSpec> {
    let plan = ClientPlan {
        rate,
        seconds: 0.0,
        warmup,
        calibration_steps: SessionSpec::default().calibration_steps,
        warm_up_first: false,
        shift: Shift::new("gravity", 1.0)?,
        schedule: Schedule::Held,
        deadline_us: Some((1e6 / rate) as u32),
        gate: GateConfig::default(),
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        stagger: false,
    };
    let mut s = cartpole_spec(index as u64, &plan);
    s.name = Some(session_name(index));
    s.resume = Resume::Auto;
    Ok(s)
}

fn session_name(index: usize) -> String {
    format!("chaos-{index}")
}

/// The error's kind as the report counts it: the [`ClientError`] variant, with the
/// [`rsca_ipc::ErrorCode`] of a rejection.
fn error_kind(e: &ClientError) -> String {
    match e {
        ClientError::DaemonUnavailable { .. } => "DaemonUnavailable".into(),
        ClientError::Timeout(_) => "Timeout".into(),
        ClientError::Rejected { code, .. } => format!("Rejected:{code:?}"),
        ClientError::Protocol(_) => "Protocol".into(),
        ClientError::Spec(_) => "Spec".into(),
        ClientError::Instance(_) => "Instance".into(),
        ClientError::Ipc(_) => "Ipc".into(),
    }
}

/// What a client child has to say since its last line.
struct Emitter {
    decisions: u64,
    errors: BTreeMap<String, u64>,
    late: Vec<(u64, u64)>,
    late_dropped: u64,
    last: Instant,
}

impl Emitter {
    fn error(&mut self, phase: &str, e: &ClientError) {
        *self
            .errors
            .entry(format!("{phase}:{}", error_kind(e)))
            .or_default() += 1;
    }

    /// Prints a line; exits the process if stdout is gone (the supervisor died).
    fn line(&mut self, v: Value) {
        let mut out = std::io::stdout().lock();
        if writeln!(out, "{v}").and_then(|()| out.flush()).is_err() {
            std::process::exit(3);
        }
        self.last = Instant::now();
    }

    /// The tick line: the counts since the last one.
    fn tick(&mut self) {
        let v = json!({
            "ev": "tick",
            "decisions": std::mem::take(&mut self.decisions),
            "errors": std::mem::take(&mut self.errors),
            "late": std::mem::take(&mut self.late),
            "late_dropped": std::mem::take(&mut self.late_dropped),
        });
        self.line(v);
    }

    /// A tick line if the last line is a second old.
    fn maybe_tick(&mut self) {
        if self.last.elapsed() >= Duration::from_secs(1) {
            self.tick();
        }
    }
}

/// Connects, retrying (every wait bounded by [`CLIENT_TIMEOUT`]) until `until` or `quit`.
fn connect_bounded(
    a: &ChaosClientArgs,
    spec: &SessionSpec,
    quit: &AtomicBool,
    until: Instant,
    out: &mut Emitter,
) -> Option<(Client, u32)> {
    let mut attempts = 0u32;
    let mut backoff = Duration::from_millis(20);
    while !quit.load(Ordering::Relaxed) && Instant::now() < until {
        attempts += 1;
        let opts = ClientOptions {
            wait: WaitStrategy::Hybrid { spin_us: 20 },
            timeout: CLIENT_TIMEOUT,
        };
        match Client::connect(&a.instance, spec, opts) {
            Ok(c) => return Some((c, attempts)),
            Err(e) => {
                out.error("connect", &e);
                out.maybe_tick();
                std::thread::sleep(backoff);
                backoff = (backoff * 2).min(Duration::from_millis(200));
            }
        }
    }
    None
}

/// A CartPole played through the daemon by the chaos client.
struct Sim {
    env: CartPole,
    obs: [f32; 4],
    last: (f32, bool, bool),
    pending_reset: bool,
}

impl Sim {
    /// One exchange: RESET at an episode's start, else STEP; applies the action. Returns
    /// (was a decision, deadline missed, sent ns, received ns).
    fn exchange(&mut self, c: &mut Client) -> Result<(bool, bool, u64, u64), ClientError> {
        let sent = mono_ns();
        let reply = if self.pending_reset {
            c.reset(&self.obs, None)?
        } else {
            let (r, te, tr) = self.last;
            c.step(
                &self.obs,
                r,
                te,
                tr,
                None,
                Some(self.env.difficulty() as f32),
            )?
        };
        let received = mono_ns();
        if reply.is_done() {
            self.env.reset(None, &mut self.obs);
            self.pending_reset = true;
            return Ok((false, false, sent, received));
        }
        let missed = reply.deadline_missed;
        let action = [reply.action.first().copied().unwrap_or(0.0)];
        self.pending_reset = false;
        match self.env.step(&action, &mut self.obs) {
            Ok(o) => self.last = (o.reward as f32, o.terminated, o.truncated),
            Err(_) => {
                // Not the daemon's fault; start a new episode.
                self.env.reset(None, &mut self.obs);
                self.pending_reset = true;
            }
        }
        Ok((true, missed, sent, received))
    }
}

/// The session's step counter as the daemon's telemetry shows it on the session's first
/// decision (the RESET the caller just made), or None within 0.5 s.
fn first_step(sub: &TelemetrySubscriber, id: rsca_ipc::SessionId) -> Option<u64> {
    let t0 = Instant::now();
    let mut best: Option<u64> = None;
    while t0.elapsed() < Duration::from_millis(500) {
        while let Ok(Some(r)) = sub.try_recv() {
            if r.session_id() == id {
                best = Some(best.map_or(r.step, |b| b.min(r.step)));
            }
        }
        if best.is_some() {
            return best;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    best
}

/// `rsca bench chaos-client`: one paced CartPole client for the supervisor. Runs until its
/// stdin is closed (then closes its session and exits 0), or until it has been without a
/// session for `--reconnect-s` (exits 2).
pub fn client(a: &ChaosClientArgs) -> Result<()> {
    if !(a.rate > 0.0 && a.rate.is_finite()) {
        bail!("--rate must be > 0");
    }
    let quit = Arc::new(AtomicBool::new(false));
    {
        let q = Arc::clone(&quit);
        std::thread::Builder::new()
            .name("stdin".into())
            .spawn(move || {
                let mut sink = Vec::new();
                // Whatever is written, EOF (the supervisor closed stdin or died) is the signal.
                let _ = std::io::stdin().lock().read_to_end(&mut sink);
                q.store(true, Ordering::Relaxed);
            })?;
    }
    let spec = chaos_spec(a.index, a.rate, a.warmup)?;
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let mut out = Emitter {
        decisions: 0,
        errors: BTreeMap::new(),
        late: Vec::new(),
        late_dropped: 0,
        last: Instant::now(),
    };
    let mut sim = Sim {
        env: CartPole::new(),
        obs: [0.0; 4],
        last: (0.0, false, false),
        pending_reset: true,
    };
    sim.env
        .reset(Some(a.sim_seed.wrapping_add(a.index as u64)), &mut sim.obs);
    out.line(json!({"ev": "start", "index": a.index, "pid": std::process::id()}));
    'session: while !quit.load(Ordering::Relaxed) {
        let until = Instant::now() + Duration::from_secs_f64(a.reconnect_s.max(1.0));
        let Some((mut c, attempts)) = connect_bounded(a, &spec, &quit, until, &mut out) else {
            if quit.load(Ordering::Relaxed) {
                break;
            }
            out.tick();
            out.line(json!({"ev": "exit", "reason": "gave up reconnecting"}));
            std::process::exit(2);
        };
        let accepted_ms = unix_ms();
        let resumed = c.resumed();
        // Subscribe before the first decision so its telemetry record is not missed.
        let sub = TelemetrySubscriber::new(&a.instance).ok();
        sim.pending_reset = true;
        sim.env.reset(None, &mut sim.obs);
        let first = match sim.exchange(&mut c) {
            Ok((decision, ..)) => {
                out.decisions += u64::from(decision);
                sub.as_ref().and_then(|s| first_step(s, c.id()))
            }
            Err(e) => {
                out.error("step", &e);
                None
            }
        };
        drop(sub);
        out.line(json!({
            "ev": "connect", "resumed": resumed, "session": c.id().to_string(),
            "accepted_unix_ms": accepted_ms, "first_step": first, "attempts": attempts,
        }));
        let mut anchor = Instant::now();
        let mut tick = 0u32;
        loop {
            out.maybe_tick();
            if quit.load(Ordering::Relaxed) {
                if let Err(e) = c.close() {
                    out.error("close", &e);
                }
                break 'session;
            }
            tick += 1;
            let due = anchor + period * tick;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > Duration::from_millis(50) {
                // Stopped, or back from a reconnect: pace from now on, no burst to catch up.
                anchor = now;
                tick = 0;
            }
            match sim.exchange(&mut c) {
                Ok((decision, missed, sent, received)) => {
                    out.decisions += u64::from(decision);
                    let rtt = Duration::from_nanos(received.saturating_sub(sent));
                    if missed || rtt > period {
                        if out.late.len() < LATE_PER_LINE {
                            out.late.push((sent, received));
                        } else {
                            out.late_dropped += 1;
                        }
                    }
                }
                Err(e) => {
                    out.error("step", &e);
                    // The session is gone or in doubt: a new one (resumed) takes over.
                    drop(c);
                    continue 'session;
                }
            }
        }
    }
    out.tick();
    out.line(json!({"ev": "exit", "reason": "quit"}));
    Ok(())
}

/// Sends `sig` to a child that has not been reaped (so its pid is still its own).
fn signal(child: &mut Child, sig: libc::c_int) -> bool {
    if !matches!(child.try_wait(), Ok(None)) {
        return false;
    }
    let Ok(pid) = libc::pid_t::try_from(child.id()) else {
        return false;
    };
    // SAFETY: kill(2) takes any pid and signal number; the pid is our unreaped child's.
    unsafe { libc::kill(pid, sig) == 0 }
}

/// Makes `cmd`'s process receive SIGKILL when the supervisor dies (even by SIGKILL, when no
/// `Drop` runs): no daemon or client outlives its run.
fn die_with_parent(cmd: &mut Command) -> &mut Command {
    // SAFETY: the closure runs in the child between fork and exec and calls only prctl(2),
    // which is async-signal-safe; it allocates nothing and touches no lock.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        })
    }
}

/// VmHWM of a process, kB (0 if unreadable).
fn peak_rss_kb(pid: u32) -> u64 {
    crate::soak::status_kb(&pid.to_string(), "VmHWM")
}

/// A line from a client child.
struct Msg {
    slot: usize,
    line: Option<Value>,
}

/// One running client child.
struct ClientProc {
    child: Child,
    stdin: Option<ChildStdin>,
    /// ms since the run's start of its last line
    last_line: Arc<AtomicU64>,
    /// no hang is counted for silence before this (its start, or its SIGCONT)
    grace: Instant,
}

/// What the supervisor is doing with a client.
#[derive(Debug, Clone, Copy, PartialEq)]
enum SlotState {
    Running,
    /// SIGSTOPped since `since`, to be SIGCONTed at `until`
    Stopped {
        since: Instant,
        until: Instant,
    },
    /// stdin closed; must exit by `deadline`; started again if `restart`
    Quitting {
        deadline: Instant,
        restart: bool,
    },
}

struct Slot {
    proc: Option<ClientProc>,
    state: SlotState,
    /// stop windows, for the late replies' attribution
    stops: Vec<(Instant, Instant)>,
    starts: u64,
}

/// One daemon process and what was measured of it.
struct Generation {
    child: Child,
    started: Instant,
    peak_rss_kb: u64,
}

/// The record of one generation for the report.
struct GenerationReport {
    pid: u32,
    uptime_s: f64,
    peak_rss_kb: u64,
    end: &'static str,
    /// For a generation that ended on its own: its exit status and the last lines of its log.
    crash: Option<(String, Vec<String>)>,
}

/// The last `n` lines of a daemon generation's log (what it said before it ended).
fn log_tail(path: &Path, n: usize) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..]
        .iter()
        .map(|l| l.to_string())
        .collect()
}

/// Every child of the run and its directory; dropping it SIGKILLs and reaps the children that
/// are left (on error paths too) and removes the directory unless it is to be kept.
struct Run {
    dir: PathBuf,
    keep_dir: bool,
    daemon: Option<Generation>,
    slots: Vec<Slot>,
}

impl Drop for Run {
    fn drop(&mut self) {
        for s in &mut self.slots {
            if let Some(mut p) = s.proc.take() {
                let _ = p.child.kill();
                let _ = p.child.wait();
            }
        }
        if let Some(mut g) = self.daemon.take() {
            let _ = g.child.kill();
            let _ = g.child.wait();
        }
        if !self.keep_dir {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// One session a client opened, as it reported it.
struct Connect {
    name: String,
    /// when the client got ACCEPTED, ms since the Unix epoch
    accepted_ms: u64,
    /// the daemon continued a checkpoint
    resumed: bool,
    /// the session's step counter in the daemon's telemetry record of its first decision
    first_step: Option<u64>,
}

/// Client-side figures, summed over every child.
#[derive(Default)]
struct Tally {
    decisions: u64,
    resumed: u64,
    fresh: u64,
    errors: BTreeMap<String, u64>,
    garbage_lines: u64,
    /// (slot, sent ns, received ns) of late replies
    lapses: Vec<(usize, u64, u64)>,
    late_dropped: u64,
    /// every (re)connect of a client
    connects: Vec<Connect>,
    gave_up: u64,
}

impl Tally {
    fn take(&mut self, slot: usize, v: &Value) {
        let u = |k: &str| v.get(k).and_then(Value::as_u64).unwrap_or(0);
        match v.get("ev").and_then(Value::as_str) {
            Some("tick") => {
                self.decisions += u("decisions");
                self.late_dropped += u("late_dropped");
                if let Some(m) = v.get("errors").and_then(Value::as_object) {
                    for (k, n) in m {
                        *self.errors.entry(k.clone()).or_default() += n.as_u64().unwrap_or(0);
                    }
                }
                for l in v
                    .get("late")
                    .and_then(Value::as_array)
                    .into_iter()
                    .flatten()
                {
                    if let (Some(s), Some(r)) = (
                        l.get(0).and_then(Value::as_u64),
                        l.get(1).and_then(Value::as_u64),
                    ) {
                        self.lapses.push((slot, s, r));
                    }
                }
            }
            Some("connect") => {
                let resumed = v.get("resumed").and_then(Value::as_bool) == Some(true);
                if resumed {
                    self.resumed += 1;
                } else {
                    self.fresh += 1;
                }
                self.connects.push(Connect {
                    name: session_name(slot),
                    accepted_ms: u("accepted_unix_ms"),
                    resumed,
                    first_step: v.get("first_step").and_then(Value::as_u64),
                });
            }
            Some("exit") if v.get("reason").and_then(Value::as_str) != Some("quit") => {
                self.gave_up += 1;
            }
            _ => {}
        }
    }
}

/// What the supervisor knows of one name's checkpoints.
#[derive(Default)]
struct NameBook {
    /// (modified, length) of `<name>.ckpt` when last read
    stamp: Option<(SystemTime, u64)>,
    /// the most steps a load of the name has shown
    max_steps: u64,
    /// (saved_unix_ms, steps) of every checkpoint read
    saves: Vec<(u64, u64)>,
    /// its file was found missing (and counted lost) and has not been read since
    gone: bool,
}

/// The checkpoint ledger: every name's checkpoints as the supervisor read them with
/// [`Store::load`] (polled every 250 ms when the file changed or vanished, and every name after
/// each daemon kill and at the end). Definitions:
///
/// - **corrupted**: a load that, three times 50 ms apart, is refused while `<name>.ckpt`
///   exists: an error other than "not found", or a fallback to `<name>.ckpt.prev` (a save's two
///   renames leave a moment without a current file, hence the retries; a fallback while the
///   current file is absent is counted apart, as `from_previous`, and its steps checked).
/// - **lost**: (a) a name that has had a checkpoint read and then, three times 50 ms apart,
///   has none ("not found"); (b) a load showing fewer steps (`AgentCounters::steps`) than an
///   earlier load of the same name (a checkpoint went backwards); (c) a session, resumed or
///   started fresh, whose step counter on its first decision (the daemon's telemetry record
///   of it; 0 for a fresh one without a record) is below the steps of a checkpoint of its
///   name saved (`saved_unix_ms`) before the client got ACCEPTED: it continued from less than
///   the last successful checkpoint, or (with `resume = auto`) started over although there
///   was one. (c) is checked at the end, over every session and every checkpoint read; a
///   resume without a telemetry record (none within 0.5 s) is counted as
///   `resumes_unverified`. Each disappearance of a name's file counts once under (a).
#[derive(Default)]
struct Book {
    names: BTreeMap<String, NameBook>,
    reads: u64,
    lost: u64,
    corrupted: u64,
    from_previous: u64,
    resumes_checked: u64,
    resumes_unverified: u64,
    problems: Vec<String>,
}

impl Book {
    fn problem(&mut self, p: String) {
        if self.problems.len() < MAX_PROBLEMS {
            self.problems.push(p);
        }
    }

    fn observe(&mut self, name: &str, saved_ms: u64, steps: u64, context: &str) {
        self.reads += 1;
        let max = self.names.get(name).map_or(0, |n| n.max_steps);
        if steps < max {
            self.lost += 1;
            self.problem(format!(
                "{context}: checkpoint {name} went back from {max} to {steps} steps"
            ));
        }
        let n = self.names.entry(name.to_string()).or_default();
        n.gone = false;
        n.max_steps = n.max_steps.max(steps);
        n.saves.push((saved_ms, steps));
    }

    /// Loads `name` (up to three tries, see [`Book`]) and books the result.
    fn load(&mut self, store: &Store, name: &str, context: &str) {
        let had = self
            .names
            .get(name)
            .is_some_and(|n| !n.saves.is_empty() && !n.gone);
        for attempt in 0..3 {
            let last = attempt == 2;
            match store.load(name) {
                Ok((c, Source::Current)) => {
                    self.observe(name, c.saved_unix_ms, c.state.counters.steps, context);
                    return;
                }
                Ok((c, Source::Previous)) if last => {
                    if store.path(name).exists() {
                        self.corrupted += 1;
                        self.problem(format!("{context}: {name}.ckpt refused, .prev used"));
                    } else {
                        self.from_previous += 1;
                        self.observe(name, c.saved_unix_ms, c.state.counters.steps, context);
                    }
                    return;
                }
                Err(CheckpointError::NotFound(_)) if last => {
                    if had {
                        self.names.entry(name.to_string()).or_default().gone = true;
                        self.lost += 1;
                        self.problem(format!("{context}: checkpoint {name} is gone"));
                    }
                    return;
                }
                Err(e) if last => {
                    self.corrupted += 1;
                    self.problem(format!("{context}: {name}: {e}"));
                    return;
                }
                _ => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    /// Reads each of `names` whose current file changed since the last read, or vanished.
    fn poll(&mut self, store: &Store, names: &[String]) {
        for name in names {
            let Ok(m) = std::fs::metadata(store.path(name)) else {
                if self
                    .names
                    .get(name)
                    .is_some_and(|n| !n.saves.is_empty() && !n.gone)
                {
                    self.load(store, name, "poll");
                }
                continue;
            };
            let stamp = (m.modified().unwrap_or(UNIX_EPOCH), m.len());
            if self.names.get(name).and_then(|n| n.stamp) == Some(stamp) {
                continue;
            }
            self.names.entry(name.clone()).or_default().stamp = Some(stamp);
            self.load(store, name, "poll");
        }
    }

    /// Loads every name that has had a checkpoint (after a daemon kill, at the end).
    fn check_all(&mut self, store: &Store, context: &str) {
        let names: Vec<String> = self
            .names
            .iter()
            .filter(|(_, n)| !n.saves.is_empty())
            .map(|(k, _)| k.clone())
            .collect();
        for n in names {
            self.load(store, &n, context);
        }
    }

    /// Rule (c) of [`Book`] over every session.
    fn check_connects(&mut self, connects: &[Connect]) {
        for c in connects {
            let (name, accepted_ms) = (&c.name, &c.accepted_ms);
            let first = match (c.first_step, c.resumed) {
                (Some(f), _) => f,
                (None, false) => 0,
                (None, true) => {
                    self.resumes_unverified += 1;
                    continue;
                }
            };
            self.resumes_checked += u64::from(c.resumed);
            let best = self.names.get(name).and_then(|n| {
                n.saves
                    .iter()
                    .filter(|(saved, _)| saved < accepted_ms)
                    .map(|(_, steps)| *steps)
                    .max()
            });
            if let Some(best) = best
                && first < best
            {
                self.lost += 1;
                let how = if c.resumed {
                    "resumed"
                } else {
                    "started fresh"
                };
                self.problem(format!(
                    "{name} {how} at {first} steps (accepted at {accepted_ms} unix ms), below \
                     a checkpoint of {best} saved before"
                ));
            }
        }
    }
}

fn spawn_daemon(
    exe: &Path,
    instance: &str,
    dir: &Path,
    state: &Path,
    checkpoint_every: u64,
    generation: usize,
) -> Result<Generation> {
    let log = std::fs::File::create(dir.join(format!("daemon-{generation}.log")))?;
    let child = die_with_parent(&mut Command::new(exe))
        .arg("serve")
        .args(["--instance", instance, "--state-dir"])
        .arg(state)
        .args(["--checkpoint-every", &checkpoint_every.to_string()])
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .context("spawning rsca serve")?;
    Ok(Generation {
        child,
        started: Instant::now(),
        peak_rss_kb: 0,
    })
}

#[allow(clippy::too_many_arguments)]
fn spawn_client(
    exe: &Path,
    a: &ChaosArgs,
    instance: &str,
    dir: &Path,
    slot: usize,
    start: u64,
    t0: Instant,
    tx: &mpsc::Sender<Msg>,
) -> Result<ClientProc> {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join(format!("client-{slot}.log")))?;
    let mut child = die_with_parent(&mut Command::new(exe))
        .args(["bench", "chaos-client", "--instance", instance])
        .args(["--index", &slot.to_string()])
        .args(["--rate", &a.rate.to_string()])
        .args(["--warmup", &a.warmup.to_string()])
        .args([
            "--sim-seed",
            &(a.seed.wrapping_mul(1000) + start).to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .context("spawning a chaos client")?;
    let stdin = child.stdin.take();
    let stdout = child.stdout.take().context("client stdout")?;
    let last_line = Arc::new(AtomicU64::new(t0.elapsed().as_millis() as u64));
    let (last, tx) = (Arc::clone(&last_line), tx.clone());
    std::thread::Builder::new()
        .name(format!("chaos-read-{slot}"))
        .spawn(move || {
            for line in BufReader::new(stdout).split(b'\n') {
                let Ok(bytes) = line else { break };
                last.store(t0.elapsed().as_millis() as u64, Ordering::Relaxed);
                let v = serde_json::from_slice::<Value>(&bytes)
                    .ok()
                    .filter(Value::is_object);
                if tx.send(Msg { slot, line: v }).is_err() {
                    break;
                }
            }
        })?;
    Ok(ClientProc {
        child,
        stdin,
        last_line,
        grace: Instant::now(),
    })
}

/// `rsca bench chaos`.
pub fn chaos(a: &ChaosArgs) -> Result<()> {
    let ok = a.sessions > 0
        && a.sessions <= 64
        && a.minutes > 0.0
        && a.minutes.is_finite()
        && a.rate > 0.0
        && a.rate.is_finite()
        && a.fault_every_s > 0.0
        && a.fault_every_s.is_finite()
        && a.daemon_kill_every_s > 0.0
        && a.daemon_kill_every_s.is_finite()
        && a.checkpoint_every > 0;
    if !ok {
        bail!(
            "--sessions 1..=64, --minutes > 0, --rate > 0, --fault-every-s > 0, \
             --daemon-kill-every-s > 0, --checkpoint-every > 0"
        );
    }
    let total = Duration::from_secs_f64(a.minutes * 60.0);
    let faults = schedule(
        a.seed,
        total,
        a.sessions,
        Duration::from_secs_f64(a.fault_every_s),
        Duration::from_secs_f64(a.daemon_kill_every_s),
    );
    let exe = std::env::current_exe().context("locating the rsca binary")?;
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let instance = format!("chaos-{}-{}", std::process::id(), stamp % 1_000_000_000);
    let dir = std::env::temp_dir().join(format!("rsca-{instance}"));
    let state = dir.join("sessions");
    // Opened once, before any daemon runs: `Store::open` removes temp files, which must not
    // happen while a daemon writes one.
    let store = Store::open(&state)?;
    let names: Vec<String> = (0..a.sessions).map(session_name).collect();
    let mut run = Run {
        dir: dir.clone(),
        keep_dir: true,
        daemon: None,
        slots: Vec::new(),
    };
    let canary = Canary::start()?;
    // Instant ↔ CLOCK_MONOTONIC, for the clients' timestamps.
    let (base_i, base_ns) = (Instant::now(), mono_ns());
    let to_instant = |ns: u64| {
        if ns >= base_ns {
            base_i + Duration::from_nanos(ns - base_ns)
        } else {
            base_i
                .checked_sub(Duration::from_nanos(base_ns - ns))
                .unwrap_or(base_i)
        }
    };
    let mut generations: Vec<GenerationReport> = Vec::new();
    let mut fault_counts: BTreeMap<&'static str, u64> =
        FaultKind::ALL.iter().map(|k| (k.name(), 0)).collect();
    let mut tally = Tally::default();
    let mut book = Book::default();
    let mut hangs = 0u64;
    let mut hang_details: Vec<String> = Vec::new();
    let mut unexpected_exits = 0u64;
    let mut daemon_crashes = 0u64;
    let (tx, rx) = mpsc::channel::<Msg>();
    let t0 = Instant::now();
    // Client `i`'s `starts`-th process.
    let respawn =
        |i: usize, starts: u64| spawn_client(&exe, a, &instance, &dir, i, starts, t0, &tx);
    run.daemon = Some(spawn_daemon(
        &exe,
        &instance,
        &dir,
        &state,
        a.checkpoint_every,
        0,
    )?);
    for i in 0..a.sessions {
        let p = respawn(i, 0)?;
        run.slots.push(Slot {
            proc: Some(p),
            state: SlotState::Running,
            stops: Vec::new(),
            starts: 1,
        });
    }
    let bar = (!a.json && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(total.as_secs());
        b.set_style(
            indicatif::ProgressStyle::with_template("chaos {bar:40} {pos}/{len} s {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    let mut next_fault = 0usize;
    let mut last_poll = Instant::now();
    let mut last_rss = Instant::now();
    let mut last_note = Instant::now();
    // The run.
    while t0.elapsed() < total {
        std::thread::sleep(Duration::from_millis(20));
        let now = Instant::now();
        while let Ok(m) = rx.try_recv() {
            match &m.line {
                Some(v) => tally.take(m.slot, v),
                None => tally.garbage_lines += 1,
            }
        }
        // The daemon: peak RSS now and then, a crash noticed.
        if let Some(g) = run.daemon.as_mut() {
            if last_rss.elapsed() >= Duration::from_secs(2) {
                last_rss = now;
                g.peak_rss_kb = g.peak_rss_kb.max(peak_rss_kb(g.child.id()));
            }
            if let Ok(Some(status)) = g.child.try_wait() {
                daemon_crashes += 1;
                if let Some(g) = run.daemon.take() {
                    let log = dir.join(format!("daemon-{}.log", generations.len()));
                    generations.push(GenerationReport {
                        pid: g.child.id(),
                        uptime_s: g.started.elapsed().as_secs_f64(),
                        peak_rss_kb: g.peak_rss_kb,
                        end: "crashed",
                        crash: Some((status.to_string(), log_tail(&log, 20))),
                    });
                }
                book.check_all(&store, "after a daemon crash");
                run.daemon = Some(spawn_daemon(
                    &exe,
                    &instance,
                    &dir,
                    &state,
                    a.checkpoint_every,
                    generations.len(),
                )?);
            }
        }
        // Faults due.
        while next_fault < faults.len() && faults[next_fault].at <= t0.elapsed() {
            let f = faults[next_fault];
            next_fault += 1;
            if f.kind == FaultKind::DaemonKill {
                if let Some(mut g) = run.daemon.take() {
                    g.peak_rss_kb = g.peak_rss_kb.max(peak_rss_kb(g.child.id()));
                    let _ = g.child.kill();
                    let _ = g.child.wait();
                    generations.push(GenerationReport {
                        pid: g.child.id(),
                        uptime_s: g.started.elapsed().as_secs_f64(),
                        peak_rss_kb: g.peak_rss_kb,
                        end: "killed",
                        crash: None,
                    });
                }
                *fault_counts.entry(f.kind.name()).or_default() += 1;
                book.check_all(&store, "after a daemon kill");
                run.daemon = Some(spawn_daemon(
                    &exe,
                    &instance,
                    &dir,
                    &state,
                    a.checkpoint_every,
                    generations.len(),
                )?);
                continue;
            }
            let slot = &mut run.slots[f.client % a.sessions];
            // A client that is not simply running (stopped, or on its way out) is left alone.
            if slot.state != SlotState::Running {
                continue;
            }
            let Some(p) = slot.proc.as_mut() else {
                continue;
            };
            match f.kind {
                FaultKind::ClientKill => {
                    let _ = p.child.kill();
                    let _ = p.child.wait();
                    slot.proc = Some(respawn(f.client, slot.starts)?);
                    slot.starts += 1;
                }
                FaultKind::ClientStop => {
                    if !signal(&mut p.child, libc::SIGSTOP) {
                        continue;
                    }
                    slot.state = SlotState::Stopped {
                        since: now,
                        until: now + f.stop_for,
                    };
                }
                FaultKind::ClientRestart => {
                    p.stdin = None;
                    slot.state = SlotState::Quitting {
                        deadline: now + EXIT_BOUND,
                        restart: true,
                    };
                }
                FaultKind::DaemonKill => {}
            }
            *fault_counts.entry(f.kind.name()).or_default() += 1;
        }
        // Each client: continue the stopped, restart the quitters, catch hangs and exits.
        for (i, slot) in run.slots.iter_mut().enumerate() {
            let Some(p) = slot.proc.as_mut() else {
                continue;
            };
            match slot.state {
                SlotState::Stopped { since, until } if now >= until => {
                    let _ = signal(&mut p.child, libc::SIGCONT);
                    slot.stops.push((since, now));
                    p.grace = Instant::now();
                    slot.state = SlotState::Running;
                }
                SlotState::Stopped { .. } => {}
                SlotState::Quitting { deadline, restart } => {
                    let exited = matches!(p.child.try_wait(), Ok(Some(_)));
                    if !exited && now < deadline {
                        continue;
                    }
                    if !exited {
                        hangs += 1;
                        hang_details.push(format!(
                            "client {i} did not exit within {EXIT_BOUND:?} of being told to"
                        ));
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                    }
                    slot.proc = None;
                    slot.state = SlotState::Running;
                    if restart {
                        slot.proc = Some(respawn(i, slot.starts)?);
                        slot.starts += 1;
                    }
                }
                SlotState::Running => {
                    let last = t0 + Duration::from_millis(p.last_line.load(Ordering::Relaxed));
                    let since = now.saturating_duration_since(last.max(p.grace));
                    let exited = matches!(p.child.try_wait(), Ok(Some(_)));
                    if !exited && since <= HANG_BOUND {
                        continue;
                    }
                    if exited {
                        unexpected_exits += 1;
                    } else {
                        hangs += 1;
                        hang_details.push(format!(
                            "client {i} printed nothing for {since:?} (at t = {:.1} s)",
                            t0.elapsed().as_secs_f64()
                        ));
                        let _ = p.child.kill();
                        let _ = p.child.wait();
                    }
                    slot.proc = Some(respawn(i, slot.starts)?);
                    slot.starts += 1;
                }
            }
        }
        if last_poll.elapsed() >= Duration::from_millis(250) {
            last_poll = Instant::now();
            book.poll(&store, &names);
        }
        let s = t0.elapsed().as_secs();
        if let Some(b) = &bar {
            b.set_position(s);
            b.set_message(format!(
                "{} decisions, {} resumed, {} lost/corrupted, {} hangs",
                tally.decisions,
                tally.resumed,
                book.lost + book.corrupted,
                hangs
            ));
        } else if !a.json && last_note.elapsed() >= Duration::from_secs(30) {
            last_note = Instant::now();
            eprintln!(
                "chaos: {s} s, {} decisions, {} resumed, {} lost/corrupted, {hangs} hangs",
                tally.decisions,
                tally.resumed,
                book.lost + book.corrupted
            );
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    // The end: every client told to quit (the stopped ones continued first), within a bound.
    let now = Instant::now();
    for slot in &mut run.slots {
        let Some(p) = slot.proc.as_mut() else {
            continue;
        };
        if let SlotState::Stopped { since, .. } = slot.state {
            let _ = signal(&mut p.child, libc::SIGCONT);
            slot.stops.push((since, now));
        }
        p.stdin = None;
    }
    let deadline = Instant::now() + EXIT_BOUND;
    for (i, slot) in run.slots.iter_mut().enumerate() {
        let Some(mut p) = slot.proc.take() else {
            continue;
        };
        loop {
            if let Ok(Some(_)) = p.child.try_wait() {
                break;
            }
            if Instant::now() >= deadline {
                hangs += 1;
                hang_details.push(format!(
                    "client {i} did not exit within {EXIT_BOUND:?} of the end"
                ));
                let _ = p.child.kill();
                let _ = p.child.wait();
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    // Lines still in flight.
    std::thread::sleep(Duration::from_millis(100));
    while let Ok(m) = rx.try_recv() {
        match &m.line {
            Some(v) => tally.take(m.slot, v),
            None => tally.garbage_lines += 1,
        }
    }
    let mut daemon_clean_exit = false;
    if let Some(mut g) = run.daemon.take() {
        g.peak_rss_kb = g.peak_rss_kb.max(peak_rss_kb(g.child.id()));
        let _ = signal(&mut g.child, libc::SIGTERM);
        let t = Instant::now();
        loop {
            match g.child.try_wait() {
                Ok(Some(s)) => {
                    daemon_clean_exit = s.success();
                    break;
                }
                _ if t.elapsed() >= DAEMON_EXIT_BOUND => {
                    let _ = g.child.kill();
                    let _ = g.child.wait();
                    break;
                }
                _ => std::thread::sleep(Duration::from_millis(20)),
            }
        }
        generations.push(GenerationReport {
            pid: g.child.id(),
            uptime_s: g.started.elapsed().as_secs_f64(),
            peak_rss_kb: g.peak_rss_kb,
            end: "stopped",
            crash: None,
        });
    }
    book.poll(&store, &names);
    book.check_all(&store, "at the end");
    book.check_connects(&tally.connects);
    let log = canary.stop();
    // Late replies: during the client's own stop (its clock ran on while it could not read),
    // else the host's or rsca's.
    let margin = Duration::from_millis(50);
    let mut during_stop = 0u64;
    let mut lapses = Vec::new();
    for &(slot, s, r) in &tally.lapses {
        let (from, to) = (to_instant(s), to_instant(r));
        let stopped = run.slots.get(slot).is_some_and(|sl| {
            sl.stops
                .iter()
                .any(|&(a, b)| from <= b + margin && to + margin >= a)
        });
        if stopped {
            during_stop += 1;
        } else {
            lapses.push((from, to));
        }
    }
    let who = log.attribute(lapses.iter().copied());
    // A daemon that ended on its own is a failure of the run too: it is restarted so the
    // rest of the run still measures, and its exit status and log tail are reported.
    let failed = book.lost > 0 || book.corrupted > 0 || hangs > 0 || daemon_crashes > 0;
    run.keep_dir = a.keep_dir || failed;
    let v = json!({
        "minutes": a.minutes, "sessions": a.sessions, "seed": a.seed, "rate_hz": a.rate,
        "fault_every_s": a.fault_every_s, "daemon_kill_every_s": a.daemon_kill_every_s,
        "checkpoint_every": a.checkpoint_every,
        "decisions": tally.decisions,
        "sessions_resumed": tally.resumed, "sessions_fresh": tally.fresh,
        "checkpoints": {
            "lost": book.lost, "corrupted": book.corrupted,
            "names": book.names.values().filter(|n| !n.saves.is_empty()).count(),
            "reads": book.reads, "from_previous": book.from_previous,
            "resumes_checked": book.resumes_checked,
            "resumes_unverified": book.resumes_unverified,
            "problems": book.problems,
        },
        "lost_checkpoints": book.lost, "corrupted_checkpoints": book.corrupted,
        "hangs": hangs, "hang_details": hang_details,
        "client_unexpected_exits": unexpected_exits, "clients_gave_up": tally.gave_up,
        "client_starts": run.slots.iter().map(|s| s.starts).sum::<u64>(),
        "errors": tally.errors,
        "garbage_lines": tally.garbage_lines,
        "faults": fault_counts,
        "daemon_crashes": daemon_crashes, "daemon_clean_exit": daemon_clean_exit,
        "daemon_generations": generations.iter().map(|g| json!({
            "pid": g.pid, "uptime_s": g.uptime_s, "peak_rss_kb": g.peak_rss_kb, "end": g.end,
            "exit": g.crash.as_ref().map(|c| c.0.clone()),
            "log_tail": g.crash.as_ref().map(|c| c.1.clone()),
        })).collect::<Vec<_>>(),
        "late_replies": {
            "total": tally.lapses.len() as u64 + tally.late_dropped,
            "host": who.host, "rsca": who.rsca, "during_client_stop": during_stop,
            "unattributed_dropped": tally.late_dropped,
        },
        "canary": canary_json(&log),
        "dir_kept": run.keep_dir.then(|| dir.display().to_string()),
    });
    if a.json {
        println!("{v}");
    } else {
        println!(
            "chaos: {} client processes at {} Hz for {} min, seed {}; {} decisions",
            a.sessions, a.rate, a.minutes, a.seed, tally.decisions
        );
        println!(
            "sessions: {} resumed, {} started fresh; checkpoints: {} lost, {} corrupted ({} names, {} reads, {} resumes checked)",
            tally.resumed,
            tally.fresh,
            book.lost,
            book.corrupted,
            v["checkpoints"]["names"],
            book.reads,
            book.resumes_checked
        );
        println!("hung clients: {hangs}; unexpected client exits: {unexpected_exits}");
        println!(
            "faults: {}",
            fault_counts
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for (k, g) in generations.iter().enumerate() {
            println!(
                "  daemon generation {k}: pid {} up {:.1} s, peak RSS {} kB, {}",
                g.pid, g.uptime_s, g.peak_rss_kb, g.end
            );
            if let Some((status, tail)) = &g.crash {
                println!("    {status}; its log ended with:");
                for l in tail {
                    println!("    | {l}");
                }
            }
        }
        println!(
            "late replies: {} ({} rsca's, {} the host's, {} during the client's own stop)",
            v["late_replies"]["total"], who.rsca, who.host, during_stop
        );
        println!(
            "errors: {}",
            tally
                .errors
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for p in &book.problems {
            println!("  problem: {p}");
        }
        for h in &hang_details {
            println!("  hang: {h}");
        }
        if run.keep_dir {
            println!("state dir and logs kept in {}", dir.display());
        }
    }
    if failed {
        bail!(
            "chaos: {} checkpoints lost, {} corrupted, {hangs} clients hung, {daemon_crashes} daemon crashes (run dir kept: {})",
            book.lost,
            book.corrupted,
            dir.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fault_schedule_is_a_function_of_the_seed() {
        let s = |seed| {
            schedule(
                seed,
                Duration::from_secs(180),
                8,
                Duration::from_secs(3),
                Duration::from_secs(60),
            )
        };
        let (a, b, c) = (s(0), s(0), s(1));
        assert_eq!(a, b);
        assert_ne!(a, c);
        for kind in FaultKind::ALL {
            assert!(a.iter().any(|f| f.kind == kind), "no {kind:?}");
        }
        let kills: Vec<_> = a
            .iter()
            .filter(|f| f.kind == FaultKind::DaemonKill)
            .map(|f| f.at)
            .collect();
        assert_eq!(kills, [Duration::from_secs(60), Duration::from_secs(120)]);
        assert!(a.windows(2).all(|w| w[0].at <= w[1].at));
        for f in &a {
            assert!(f.client < 8 && f.at < Duration::from_secs(177));
            if f.kind == FaultKind::ClientStop {
                assert!(f.stop_for >= STOP_MIN && f.stop_for < STOP_MAX);
            }
        }
    }

    #[test]
    fn the_ledger_counts_a_checkpoint_that_goes_back_and_a_short_resume_as_lost() {
        let mut b = Book::default();
        b.observe("chaos-0", 1_000, 300, "t");
        b.observe("chaos-0", 2_000, 600, "t");
        assert_eq!(b.lost, 0);
        b.observe("chaos-0", 3_000, 599, "t");
        assert_eq!(b.lost, 1);
        // Accepted after the 600-step save: resuming at 600 is right, at 300 lost steps.
        let c = |accepted_ms, resumed, first_step| Connect {
            name: "chaos-0".into(),
            accepted_ms,
            resumed,
            first_step,
        };
        b.check_connects(&[
            c(2_500, true, Some(600)),
            c(2_500, true, Some(300)),
            // Accepted before any save of 600: 300 is what it could have.
            c(1_500, true, Some(300)),
            c(2_500, true, None),
            // The first start, and a fresh start although 300 steps had been saved.
            c(500, false, None),
            c(1_500, false, Some(0)),
        ]);
        assert_eq!((b.lost, b.resumes_checked, b.resumes_unverified), (3, 3, 1));
    }

    #[test]
    fn the_ledger_counts_a_garbage_file_as_corrupted_and_a_vanished_one_as_lost() {
        let dir = tempfile::tempdir().expect("tempdir");
        let store = Store::open(dir.path()).expect("store");
        let mut b = Book::default();
        // A name never saved and absent: nothing to say.
        b.load(&store, "chaos-1", "t");
        assert_eq!((b.lost, b.corrupted), (0, 0));
        std::fs::write(store.path("chaos-1"), b"not a checkpoint").expect("write");
        b.poll(&store, &["chaos-1".to_string()]);
        assert_eq!((b.lost, b.corrupted), (0, 1));
        // A name read once whose file is gone: lost, once.
        b.observe("chaos-2", 1, 10, "t");
        b.check_all(&store, "t");
        let names = ["chaos-1".to_string(), "chaos-2".to_string()];
        b.poll(&store, &names);
        b.poll(&store, &names);
        assert_eq!((b.lost, b.corrupted), (1, 1));
    }
}
