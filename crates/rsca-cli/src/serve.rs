//! `rsca serve`: host the daemon in this process until SIGINT/SIGTERM; and the built-in
//! CartPole client that `rsca demo` and the capacity and soak benchmarks run in threads, talking
//! to the daemon only through shared memory, its physics shifted by one knob ([`Shift`]) on a
//! wall-clock [`Schedule`].

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier, Condvar, Mutex, OnceLock};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::gate::GateConfig;
use rsca_core::task::Task;
use rsca_core::{ActionSpace, Mode};
use rsca_daemon::Daemon;
use rsca_daemon::config::{DaemonConfig, SessionWait};
use rsca_envs::{CartPole, Env, EnvError, KnobInfo};
use rsca_ipc::{Client, ClientError, ClientOptions, LLayerSpec, SessionSpec, WaitStrategy};

/// `rsca serve`'s flags: every `rsca.toml` field, each overriding the file.
#[derive(Args)]
pub struct ServeArgs {
    /// rsca.toml with the daemon's settings (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service instance (services live under rsca/<instance>/…).
    #[arg(long)]
    instance: Option<String>,
    /// Where named sessions keep their checkpoints (`rsca sessions ls --state-dir` reads it).
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Concurrent sessions accepted.
    #[arg(long)]
    max_sessions: Option<usize>,
    /// Concurrent sessions of one client process.
    #[arg(long)]
    max_sessions_per_client: Option<usize>,
    /// Background trainer threads.
    #[arg(long)]
    trainer_threads: Option<usize>,
    /// Training jobs that may wait; further ones are dropped and counted.
    #[arg(long)]
    trainer_queue: Option<usize>,
    /// A named session checkpoints every this many decisions (0 = only when it ends).
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// How session threads wait for messages.
    #[arg(long, value_parser = ["block", "spin", "hybrid"])]
    session_wait: Option<String>,
    /// Per-step time budget for sessions that set none, µs.
    #[arg(long)]
    default_deadline_us: Option<u32>,
    /// Publish telemetry and per-session counters (true/false).
    #[arg(long)]
    telemetry: Option<bool>,
    /// Period of each session's counters record, ms.
    #[arg(long)]
    counters_interval_ms: Option<u64>,
    /// Dead-client detection period, ms.
    #[arg(long)]
    cleanup_interval_ms: Option<u64>,
    /// Bound on the sum of the sessions' declared buffers, MiB (default: half the machine's
    /// memory).
    #[arg(long)]
    memory_budget_mb: Option<u64>,
    /// Seconds after which a session that never had a RESET or STEP is reclaimed (0 = never).
    #[arg(long)]
    idle_timeout_s: Option<u64>,
    /// Largest ONNX L-layer file a session may name, bytes (default 64 MiB).
    #[arg(long)]
    max_onnx_bytes: Option<u64>,
    /// Print the effective configuration (file, then flags) and exit.
    #[arg(long)]
    print_config: bool,
}

fn daemon_config(a: &ServeArgs) -> Result<DaemonConfig> {
    let mut c: DaemonConfig = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => DaemonConfig::default(),
    };
    fn set<T: Clone>(field: &mut T, flag: &Option<T>) {
        if let Some(v) = flag {
            *field = v.clone();
        }
    }
    set(&mut c.instance, &a.instance);
    set(&mut c.max_sessions, &a.max_sessions);
    set(&mut c.max_sessions_per_client, &a.max_sessions_per_client);
    set(&mut c.trainer_threads, &a.trainer_threads);
    set(&mut c.trainer_queue, &a.trainer_queue);
    set(&mut c.checkpoint_every, &a.checkpoint_every);
    set(&mut c.telemetry, &a.telemetry);
    set(&mut c.counters_interval_ms, &a.counters_interval_ms);
    set(&mut c.cleanup_interval_ms, &a.cleanup_interval_ms);
    set(&mut c.idle_timeout_s, &a.idle_timeout_s);
    set(&mut c.max_onnx_bytes, &a.max_onnx_bytes);
    // Fields that are optional in the file: a flag sets them, its absence keeps the file's.
    fn set_some<T: Clone>(field: &mut Option<T>, flag: &Option<T>) {
        if flag.is_some() {
            field.clone_from(flag);
        }
    }
    set_some(&mut c.state_dir, &a.state_dir);
    set_some(&mut c.default_deadline_us, &a.default_deadline_us);
    set_some(&mut c.memory_budget_mb, &a.memory_budget_mb);
    if let Some(w) = &a.session_wait {
        c.session_wait = match w.as_str() {
            "block" => SessionWait::Block,
            "spin" => SessionWait::Spin,
            _ => SessionWait::Hybrid,
        };
    }
    c.validate().map_err(anyhow::Error::msg)?;
    Ok(c)
}

pub fn serve(a: &ServeArgs) -> Result<()> {
    let c = daemon_config(a)?;
    if a.print_config {
        let e = c.effective();
        print!("{}", toml::to_string_pretty(&e)?);
        // TOML has no null: the fields the daemon runs without are named, commented out.
        if e.state_dir.is_none() {
            println!("# state_dir: unset (named sessions are not saved)");
        }
        if e.default_deadline_us.is_none() {
            println!("# default_deadline_us: unset (sessions that set no deadline are unbounded)");
        }
        return Ok(());
    }
    eprintln!(
        "rsca serve: instance {:?}; SIGINT/SIGTERM to stop",
        c.instance
    );
    let report = Daemon::run(&c, Arc::new(AtomicBool::new(false)))?;
    eprintln!(
        "rsca serve: stopped; {} sessions accepted, {} rejected, {} clients lost, {} reclaimed idle, {} decisions, {} deadline misses",
        report.accepted,
        report.rejected,
        report.dead_clients,
        report.idle_reclaimed,
        report.decisions,
        report.deadline_misses
    );
    Ok(())
}

/// A daemon hosted on a thread of this process.
pub(crate) struct HostedDaemon {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<Result<rsca_daemon::DaemonReport, rsca_daemon::DaemonError>>,
}

impl HostedDaemon {
    /// Starts `Daemon::run(config)` on its own thread.
    pub(crate) fn start(config: DaemonConfig) -> Result<HostedDaemon> {
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let handle = std::thread::Builder::new()
            .name("rsca-daemon".into())
            .spawn(move || Daemon::run(&config, s))?;
        Ok(HostedDaemon { stop, handle })
    }

    /// Stops it (every client is told) and returns its report.
    pub(crate) fn stop(self) -> Result<rsca_daemon::DaemonReport> {
        self.stop.store(true, Ordering::Release);
        let r = self
            .handle
            .join()
            .map_err(|_| anyhow::anyhow!("daemon thread panicked"))??;
        Ok(r)
    }
}

/// The part of a run a decision falls in: `rsca demo` holds its shift through the middle third.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// The first third: nominal physics.
    Nominal,
    /// The middle third: the shift applied.
    Shifted,
    /// The last third: nominal physics again.
    Back,
}

impl Phase {
    /// The three phases in time order.
    pub const ALL: [Phase; 3] = [Phase::Nominal, Phase::Shifted, Phase::Back];

    /// The name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Phase::Nominal => "nominal",
            Phase::Shifted => "shifted",
            Phase::Back => "back",
        }
    }

    /// The phase at `elapsed` into a run of `total`: thirds of the wall-clock time.
    pub fn at(elapsed: Duration, total: Duration) -> Phase {
        let third = total.as_secs_f64() / 3.0;
        let t = elapsed.as_secs_f64();
        if t < third {
            Phase::Nominal
        } else if t < 2.0 * third {
            Phase::Shifted
        } else {
            Phase::Back
        }
    }
}

/// A step change of one physical knob of the clients' CartPole (`Env::set_knob`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shift {
    /// The knob (name, parameter, nominal value, unit).
    pub knob: KnobInfo,
    /// Its multiplier while the shift is on (1 is nominal).
    pub multiplier: f64,
}

impl Shift {
    /// The shift of CartPole's knob `name` to `multiplier`, checked by `CartPole::set_knob`
    /// itself (an unknown name lists the known ones; the multiplier must be finite and > 0).
    pub fn new(name: &str, multiplier: f64) -> Result<Shift, EnvError> {
        CartPole::new().set_knob(name, multiplier)?;
        let knob = CartPole::KNOBS
            .iter()
            .find(|k| k.name == name)
            .copied()
            .ok_or_else(|| EnvError::UnknownKnob {
                env: "CartPole-v1",
                name: name.to_string(),
                known: CartPole::KNOBS.iter().map(|k| k.name).collect(),
            })?;
        Ok(Shift { knob, multiplier })
    }

    /// Parses `KNOB=MULTIPLIER` (the `--shift` flag), e.g. `gravity=1.5306`.
    pub fn parse(s: &str) -> Result<Shift, String> {
        let (name, m) = s
            .split_once('=')
            .ok_or_else(|| format!("expected KNOB=MULTIPLIER (e.g. gravity=1.5306), got {s:?}"))?;
        let multiplier: f64 = m
            .trim()
            .parse()
            .map_err(|e| format!("bad multiplier {m:?} for knob {name:?}: {e}"))?;
        Shift::new(name.trim(), multiplier).map_err(|e| e.to_string())
    }

    /// The parameter's value while the shift is on.
    pub fn shifted_value(&self) -> f64 {
        self.knob.nominal * self.multiplier
    }

    /// E.g. `gravity ×1.5306 (9.8 → 15 m/s²)`: the values to 4 significant digits.
    pub fn describe(&self) -> String {
        let unit = if self.knob.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.knob.unit)
        };
        format!(
            "{} ×{} ({} → {}{unit})",
            self.knob.name,
            self.multiplier,
            sig4(self.knob.nominal),
            sig4(self.shifted_value())
        )
    }
}

/// `x` to 4 significant digits, without trailing zeros: 14.99988 → `15`, 0.65 → `0.65`.
fn sig4(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return x.to_string();
    }
    let decimals = (3 - x.abs().log10().floor() as i32).max(0) as usize;
    let s = format!("{x:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

/// When a client's shift is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Schedule {
    /// Nominal, shifted, back: the shift held through the middle third of the run.
    Phases,
    /// The shift held for the whole run (every decision counts as [`Phase::Shifted`]).
    Held,
}

/// What one built-in CartPole client does.
#[derive(Debug, Clone)]
pub struct ClientPlan {
    /// control rate (0 = as fast as possible)
    pub rate: f64,
    /// run time (of the paced run: a warm-up first comes on top)
    pub seconds: f64,
    /// warm-up transitions before the session's first fit
    pub warmup: u32,
    /// the session's calibration window (`SessionSpec::calibration_steps`; opens only under
    /// nominal calibration)
    pub calibration_steps: u32,
    /// run the session's whole warm-up (transitions, fit, calibration window) as fast as the
    /// client can before the start line, so that every paced decision is a gated one and the
    /// phases start at the same instants for all clients; false: the warm-up happens inside
    /// the paced run (the capacity and soak benchmarks, which measure the daemon as clients
    /// come and go)
    pub warm_up_first: bool,
    /// the change of physics
    pub shift: Shift,
    /// when it is on
    pub schedule: Schedule,
    /// per-step deadline, µs
    pub deadline_us: Option<u32>,
    /// the gate
    pub gate: GateConfig,
    /// how the client waits for replies
    pub wait: WaitStrategy,
    /// spread the clients' ticks evenly over the control period (independent simulators),
    /// instead of all ticking at the same instant (the worst case)
    pub stagger: bool,
}

/// Longest a client's warm-up before the start line may take (its fit runs on the daemon's
/// SCHED_IDLE trainer thread: minutes on a machine kept busy by other work, seconds here).
pub const WARMUP_LIMIT: Duration = Duration::from_secs(180);

/// Where the clients' common clock starts: each client connects (and, with
/// [`ClientPlan::warm_up_first`], warms its session up), then waits here until all have, so
/// that phase boundaries (and ticks) are the same wall-clock instants for all; and the finish
/// line, where each waits for all before it closes its session.
pub struct StartLine {
    barrier: Barrier,
    n: usize,
    finished: Mutex<usize>,
    all_finished: Condvar,
    t0: OnceLock<Instant>,
}

impl StartLine {
    /// A start line for `n` clients.
    pub fn new(n: usize) -> StartLine {
        StartLine {
            barrier: Barrier::new(n.max(1)),
            n: n.max(1),
            finished: Mutex::new(0),
            all_finished: Condvar::new(),
            t0: OnceLock::new(),
        }
    }

    /// Waits for every client; returns the common start instant.
    fn wait(&self) -> Instant {
        self.barrier.wait();
        *self.t0.get_or_init(Instant::now)
    }

    /// Waits until every client has ended its paced run (each run is bounded by the plan's
    /// seconds and the client's reply timeout), so that no session closes while others are
    /// still measured: closing one (the client's and the daemon's ports and shared memory torn
    /// down) took both cores for milliseconds, and the last ticks of the clients still running
    /// met replies 11–17 ms late (`rsca bench capacity --clients 24`, traced with `perf sched`).
    /// Session churn is what `rsca bench soak` measures. Bounded by [`FINISH_WAIT`] all the
    /// same: a client thread that panicked never arrives.
    fn finish(&self) {
        let Ok(mut done) = self.finished.lock() else {
            return;
        };
        *done += 1;
        self.all_finished.notify_all();
        let _ = self
            .all_finished
            .wait_timeout_while(done, FINISH_WAIT, |d| *d < self.n);
    }
}

/// How long a client waits at the finish line for the others ([`StartLine`]).
const FINISH_WAIT: Duration = Duration::from_secs(60);

/// The spec of one built-in client: CartPole's shapes, a hand-made controller as the L-layer
/// (push toward where the pole falls), the plan's gate, warm-up and calibration window.
pub fn cartpole_spec(seed: u64, p: &ClientPlan) -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
        bias: vec![0.0; 2],
    };
    s.gate = p.gate.clone();
    s.seed = seed;
    s.warmup_steps = p.warmup;
    s.calibration_steps = p.calibration_steps;
    s.deadline_us = p.deadline_us;
    s
}

/// The gated decisions of one phase.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PhaseTally {
    /// post-warm-up decisions
    pub steps: u64,
    /// of them, Slow-Mode decisions
    pub slow: u64,
    /// Σα over them
    pub alpha_sum: f64,
    /// episodes that ended in this phase (of the paced run)
    pub episodes: u64,
    /// Σ their returns
    pub returns: f64,
}

impl PhaseTally {
    /// Slow-Mode share (None without decisions).
    pub fn slow_share(&self) -> Option<f64> {
        (self.steps > 0).then(|| self.slow as f64 / self.steps as f64)
    }
    /// Mean α (None without decisions).
    pub fn mean_alpha(&self) -> Option<f64> {
        (self.steps > 0).then(|| self.alpha_sum / self.steps as f64)
    }
    /// Mean return per episode that ended in the phase (None without one).
    pub fn mean_return(&self) -> Option<f64> {
        (self.episodes > 0).then(|| self.returns / self.episodes as f64)
    }
    /// Adds another tally.
    pub fn add(&mut self, o: &PhaseTally) {
        self.steps += o.steps;
        self.slow += o.slow;
        self.alpha_sum += o.alpha_sum;
        self.episodes += o.episodes;
        self.returns += o.returns;
    }
}

/// Lapses a client keeps for attribution.
pub const MAX_LAPSES: usize = 100_000;

#[derive(Default)]
pub struct ClientResult {
    /// decisions received (warm-up included; DONE replies are not decisions)
    pub steps: u64,
    /// of them, decisions the daemon flagged `warming_up` (warm-up transitions, the wait for
    /// the fit, the calibration window: the L-layer acted, the gate was not consulted)
    pub warmup_steps: u64,
    /// wall time of the warm-up before the start line, s (0 without
    /// [`ClientPlan::warm_up_first`])
    pub warmup_s: f64,
    /// post-warm-up decisions by [`Phase`] (in `Phase::ALL` order); they add up to
    /// `steps - warmup_steps`
    pub phases: [PhaseTally; 3],
    /// daemon-reported deadline misses (of the paced run)
    pub misses: u64,
    /// finished episodes (of the paced run)
    pub episodes: u64,
    /// Σ returns of finished episodes (of the paced run)
    pub returns: f64,
    /// ticks started more than 2 ms late
    pub late_ticks: u64,
    /// `(sent, received)` of each paced exchange whose daemon step missed its deadline or
    /// whose reply came later than the control period: what [`CanaryLog::attribute`] sorts
    /// into the host's and rsca's (at most [`MAX_LAPSES`] kept)
    ///
    /// [`CanaryLog::attribute`]: rsca_ipc::canary::CanaryLog::attribute
    pub lapses: Vec<(Instant, Instant)>,
    /// round trips of the paced run, µs
    pub rtt: Option<Histogram<u64>>,
    /// the daemon's own time per decision (agent step, as the reply reports it), µs
    pub server: Option<Histogram<u64>>,
    /// CEM time of Slow-Mode decisions, µs
    pub plan: Option<Histogram<u64>>,
    /// what stopped the client early
    pub error: Option<String>,
}

impl ClientResult {
    /// Counts one decision: in [`ClientResult::warmup_steps`] if the session was warming up,
    /// else in `phase`'s tally.
    fn count(&mut self, phase: Phase, d: &Answer) {
        self.steps += 1;
        if d.warming_up {
            self.warmup_steps += 1;
        } else {
            let t = &mut self.phases[phase as usize];
            t.steps += 1;
            t.slow += u64::from(d.mode == Mode::Slow);
            t.alpha_sum += d.alpha;
        }
    }
}

/// Connects, retrying while no daemon answers yet (it may still be starting) until `until`.
pub(crate) fn connect_with_retry(
    instance: &str,
    spec: &SessionSpec,
    wait: WaitStrategy,
    until: Instant,
) -> Result<Client, ClientError> {
    loop {
        let opts = ClientOptions {
            wait,
            timeout: Duration::from_secs(5),
        };
        match Client::connect(instance, spec, opts) {
            Err(ClientError::DaemonUnavailable { .. }) if Instant::now() < until => {
                std::thread::sleep(Duration::from_millis(20));
            }
            other => return other,
        }
    }
}

/// What a client keeps of one DECISION (the reply borrows the client).
#[derive(Debug, Clone, Copy)]
struct Answer {
    mode: Mode,
    alpha: f64,
    uncertainty: f64,
    warming_up: bool,
    deadline_missed: bool,
    total_us: f32,
    plan_us: f32,
}

/// What one exchange with the daemon was.
enum Exchange {
    /// A DECISION, its action applied to the simulator.
    Decision(Answer),
    /// The episode ended (DONE) with this return; the next exchange is a RESET.
    Done(f64),
}

/// A CartPole episode played through the daemon.
struct Cart {
    env: CartPole,
    obs: [f32; 4],
    /// reward, terminated, truncated of the last `env.step`
    last: (f32, bool, bool),
    pending_reset: bool,
    ep_ret: f64,
}

impl Cart {
    fn new(seed: u64) -> Cart {
        let mut env = CartPole::new();
        let mut obs = [0.0f32; 4];
        env.reset(Some(seed), &mut obs);
        Cart {
            env,
            obs,
            last: (0.0, false, false),
            pending_reset: true,
            ep_ret: 0.0,
        }
    }

    /// Sends the observation (a RESET at an episode's start, else a STEP with the last
    /// reward, flags and difficulty) and applies the answer: the action to the simulator, or
    /// the end of the episode. Returns it and the round trip.
    fn exchange(&mut self, client: &mut Client) -> Result<(Exchange, Duration), String> {
        let sent = Instant::now();
        let reply = if self.pending_reset {
            client.reset(&self.obs, None)
        } else {
            let level = self.env.difficulty() as f32;
            let (r, te, tr) = self.last;
            client.step(&self.obs, r, te, tr, None, Some(level))
        }
        .map_err(|e| e.to_string())?;
        let rtt = sent.elapsed();
        if reply.is_done() {
            let ret = std::mem::take(&mut self.ep_ret);
            self.env.reset(None, &mut self.obs);
            self.pending_reset = true;
            return Ok((Exchange::Done(ret), rtt));
        }
        let d = Answer {
            mode: reply.mode,
            alpha: reply.alpha,
            uncertainty: reply.uncertainty,
            warming_up: reply.warming_up,
            deadline_missed: reply.deadline_missed,
            total_us: reply.timings.total_us,
            plan_us: reply.timings.plan_us,
        };
        let action = [reply.action.first().copied().unwrap_or(0.0)];
        self.pending_reset = false;
        let o = self
            .env
            .step(&action, &mut self.obs)
            .map_err(|e| e.to_string())?;
        self.ep_ret += o.reward;
        self.last = (o.reward as f32, o.terminated, o.truncated);
        Ok((Exchange::Decision(d), rtt))
    }
}

/// The session's warm-up, as fast as the client can, at nominal physics: until a reply says the
/// session no longer warms up (its transitions collected, its fit in, its calibration window
/// over). Warm-up decisions are counted in [`ClientResult::warmup_steps`]; the first gated
/// one, whose action the paced run goes on from, in the nominal phase. Its episodes, round
/// trips and misses stay out of the paced run's figures.
fn warm_up(
    client: &mut Client,
    cart: &mut Cart,
    a: &ClientPlan,
    stop: &AtomicBool,
    r: &mut ClientResult,
) -> Result<(), String> {
    let t0 = Instant::now();
    let mut transitions = 0u64;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Err("stopped during the warm-up".into());
        }
        if t0.elapsed() > WARMUP_LIMIT {
            return Err(format!(
                "the session was still warming up after {WARMUP_LIMIT:?} ({transitions} \
                 transitions)"
            ));
        }
        transitions += u64::from(!cart.pending_reset);
        match cart.exchange(client)?.0 {
            Exchange::Done(_) => {}
            Exchange::Decision(d) => {
                r.count(Phase::Nominal, &d);
                if !d.warming_up {
                    r.warmup_s = t0.elapsed().as_secs_f64();
                    return Ok(());
                }
                // U is exactly 0 until the fit is in. The fit runs on the daemon's SCHED_IDLE
                // trainer thread, which gets a core only when the sessions leave one free: a
                // client stepping flat out while its fit is due would starve the fit it waits
                // for. So it waits a millisecond between those steps.
                if d.uncertainty == 0.0 && transitions >= u64::from(a.warmup) {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        }
    }
}

/// Runs one CartPole client against the daemon on `instance`: connects, warms its session up
/// first if the plan says so, waits at `start`, then ticks from the common start instant, its
/// ticks offset by `offset`. The plan's shift is set with `Env::set_knob` at the phase
/// boundaries of its schedule.
///
/// A decision counts as post-warm-up when its reply does not carry the daemon's `warming_up`
/// flag (U is no sign: it is > 0 in the calibration window); it falls in the phase of the
/// tick that sent it.
pub fn run_client(
    i: usize,
    instance: &str,
    a: &ClientPlan,
    offset: Duration,
    stop: &AtomicBool,
    start: &StartLine,
) -> ClientResult {
    let hist = || Histogram::new_with_bounds(1, 60_000_000, 3).ok();
    let mut r = ClientResult {
        rtt: hist(),
        server: hist(),
        plan: hist(),
        ..ClientResult::default()
    };
    let spec = cartpole_spec(i as u64, a);
    let mut cart = Cart::new(1000 + i as u64);
    let connected = connect_with_retry(
        instance,
        &spec,
        a.wait,
        Instant::now() + Duration::from_secs(10),
    )
    .map_err(|e| e.to_string())
    .and_then(|mut c| {
        if a.warm_up_first {
            warm_up(&mut c, &mut cart, a, stop, &mut r)?;
        }
        Ok(c)
    });
    // Everyone waits, connected and warmed up or not, so that no client is left at the barrier.
    let t0 = start.wait();
    let mut client = match connected {
        Ok(c) => c,
        Err(e) => {
            r.error = Some(e);
            start.finish();
            return r;
        }
    };
    let period = (a.rate > 0.0).then(|| Duration::from_secs_f64(1.0 / a.rate));
    let total = Duration::from_secs_f64(a.seconds);
    let mut tick = 0u64;
    let mut knob_on = false;
    while t0.elapsed() < total && !stop.load(Ordering::Relaxed) {
        if let Some(p) = period {
            // Sleep to the tick: with many clients on two cores a spin before each tick
            // would take the daemon's CPU (sleep lateness here: p99 ≈ 0.3–0.5 ms).
            let due = t0 + offset + p * tick as u32;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > Duration::from_millis(2) {
                r.late_ticks += 1;
            }
            tick += 1;
        }
        let phase = match a.schedule {
            Schedule::Phases => Phase::at(t0.elapsed(), total),
            Schedule::Held => Phase::Shifted,
        };
        // The step change: on at the start of the shifted phase, off at the next boundary.
        let want_on = phase == Phase::Shifted;
        if want_on != knob_on {
            let m = if want_on { a.shift.multiplier } else { 1.0 };
            if let Err(e) = cart.env.set_knob(a.shift.knob.name, m) {
                r.error = Some(e.to_string());
                break;
            }
            knob_on = want_on;
        }
        let (x, rtt) = match cart.exchange(&mut client) {
            Ok(x) => x,
            Err(e) => {
                r.error = Some(e);
                break;
            }
        };
        if let Some(h) = r.rtt.as_mut() {
            let _ = h.record((rtt.as_micros() as u64).clamp(1, 60_000_000));
        }
        let missed = matches!(&x, Exchange::Decision(d) if d.deadline_missed);
        if (missed || period.is_some_and(|p| rtt > p)) && r.lapses.len() < MAX_LAPSES {
            let received = Instant::now();
            r.lapses
                .push((received.checked_sub(rtt).unwrap_or(received), received));
        }
        let d = match x {
            Exchange::Done(ret) => {
                r.episodes += 1;
                r.returns += ret;
                let t = &mut r.phases[phase as usize];
                t.episodes += 1;
                t.returns += ret;
                continue;
            }
            Exchange::Decision(d) => d,
        };
        r.count(phase, &d);
        let us = |x: f32| (x.max(0.0) as u64).clamp(1, 60_000_000);
        if let Some(h) = r.server.as_mut() {
            let _ = h.record(us(d.total_us));
        }
        if d.mode == Mode::Slow
            && let Some(h) = r.plan.as_mut()
        {
            let _ = h.record(us(d.plan_us));
        }
        r.misses += u64::from(d.deadline_missed);
    }
    start.finish();
    let _ = client.close();
    r
}

/// Runs `n` clients, each in its own thread, until they finish; they start together.
pub fn run_clients(instance: &str, n: usize, plan: &ClientPlan) -> Vec<ClientResult> {
    run_clients_beside(instance, n, plan, None).0
}

/// [`run_clients`], and with `control` a second set of `n` clients beside them on the same
/// seeds, shift and clock (client i of both sets: the same session seed, the same
/// simulator seed, the same ticks) but `control`'s plan: `rsca demo`'s policy-alone clients.
pub fn run_clients_beside(
    instance: &str,
    n: usize,
    plan: &ClientPlan,
    control: Option<&ClientPlan>,
) -> (Vec<ClientResult>, Vec<ClientResult>) {
    let client_stop = AtomicBool::new(false);
    let sets = 1 + usize::from(control.is_some());
    let start = StartLine::new(n * sets);
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..n * sets)
            .map(|j| {
                let (cs, st) = (&client_stop, &start);
                let (i, p) = match control {
                    Some(c) if j >= n => (j - n, c),
                    _ => (j, plan),
                };
                let offset = match (p.stagger, p.rate > 0.0) {
                    (true, true) => Duration::from_secs_f64(i as f64 / (n as f64 * p.rate)),
                    _ => Duration::ZERO,
                };
                s.spawn(move || run_client(i, instance, p, offset, cs, st))
            })
            .collect();
        let mut all: Vec<ClientResult> = hs
            .into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect();
        let control = all.split_off(n.min(all.len()));
        (all, control)
    })
}

/// The canaries' summary: how many (one per CPU), wake-ups, stalls and their own cost.
pub(crate) fn canary_json(log: &rsca_ipc::canary::CanaryLog) -> serde_json::Value {
    serde_json::json!({
        "canaries": log.canaries, "wakes": log.wakes, "late_wakes": log.late_wakes, "stalls_5ms": log.stall_count,
        "max_oversleep_us": log.max_oversleep.as_micros() as u64,
        "cpu_share": log.cpu_share(),
    })
}
