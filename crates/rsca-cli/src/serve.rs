//! `rsca serve`: host the daemon in this process until SIGINT/SIGTERM; `rsca demo`: a daemon
//! plus N built-in CartPole clients under a gravity sweep, talking only through shared memory.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::gate::GateKind;
use rsca_core::task::Task;
use rsca_core::{ActionSpace, Mode};
use rsca_daemon::Daemon;
use rsca_daemon::config::DaemonConfig;
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, ClientError, ClientOptions, LLayerSpec, SessionSpec, WaitStrategy};

#[derive(Args)]
pub struct ServeArgs {
    /// rsca.toml with the daemon's settings (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Service instance (services live under rsca/<instance>/…).
    #[arg(long)]
    instance: Option<String>,
    /// Print the effective configuration and exit.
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
    if let Some(i) = &a.instance {
        c.instance = i.clone();
    }
    c.validate().map_err(anyhow::Error::msg)?;
    Ok(c)
}

pub fn serve(a: &ServeArgs) -> Result<()> {
    let c = daemon_config(a)?;
    if a.print_config {
        print!("{}", toml::to_string_pretty(&c)?);
        return Ok(());
    }
    eprintln!(
        "rsca serve: instance {:?}; SIGINT/SIGTERM to stop",
        c.instance
    );
    let report = Daemon::run(&c, Arc::new(AtomicBool::new(false)))?;
    eprintln!(
        "rsca serve: stopped; {} sessions accepted, {} rejected, {} clients lost, {} decisions, {} deadline misses",
        report.accepted,
        report.rejected,
        report.dead_clients,
        report.decisions,
        report.deadline_misses
    );
    Ok(())
}

#[derive(Args)]
pub struct DemoArgs {
    /// Simulator clients, each in its own thread with its own CartPole.
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// How long the clients run.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Control rate per client (0 = as fast as possible).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Transitions each session collects before its ensemble is first fitted.
    #[arg(long, default_value_t = 500)]
    warmup: u32,
    /// Gravity at the middle of the sweep (it rises from 9.8 and falls back).
    #[arg(long, default_value_t = 15.0)]
    g_max: f64,
    /// Per-step deadline in µs (default: half the control period).
    #[arg(long)]
    deadline_us: Option<u32>,
    /// Gate: rsca, always-slow, always-fast.
    #[arg(long, default_value = "rsca")]
    gate: String,
    /// Service instance (default: a fresh one for this run).
    #[arg(long)]
    instance: Option<String>,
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

/// What one built-in CartPole client does.
#[derive(Debug, Clone)]
pub struct ClientPlan {
    /// control rate (0 = as fast as possible)
    pub rate: f64,
    /// run time
    pub seconds: f64,
    /// warm-up transitions before the session's first fit
    pub warmup: u32,
    /// gravity rises from 9.8 to this at half time and falls back (or stays, with `fixed_g`)
    pub g_max: f64,
    /// hold gravity at `g_max` for the whole run
    pub fixed_g: bool,
    /// per-step deadline, µs
    pub deadline_us: Option<u32>,
    /// the gate
    pub gate: GateKind,
    /// how the client waits for replies
    pub wait: WaitStrategy,
    /// spread the clients' ticks evenly over the control period (independent simulators),
    /// instead of all ticking at the same instant (the worst case)
    pub stagger: bool,
}

/// A hand-made CartPole controller as the L-layer: push toward where the pole falls.
fn cartpole_spec(seed: u64, p: &ClientPlan) -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
        bias: vec![0.0; 2],
    };
    s.gate.kind = p.gate;
    s.seed = seed;
    s.warmup_steps = p.warmup;
    s.deadline_us = p.deadline_us;
    s
}

#[derive(Default)]
pub struct ClientResult {
    /// decisions received
    pub steps: u64,
    /// Slow-Mode decisions
    pub slow: u64,
    /// Σα
    pub alpha_sum: f64,
    /// daemon-reported deadline misses
    pub misses: u64,
    /// finished episodes
    pub episodes: u64,
    /// Σ returns of finished episodes
    pub returns: f64,
    /// ticks started more than 2 ms late
    pub late_ticks: u64,
    /// round trips, µs
    pub rtt: Option<Histogram<u64>>,
    /// the daemon's own time per decision (agent step, as the reply reports it), µs
    pub server: Option<Histogram<u64>>,
    /// CEM time of Slow-Mode decisions, µs
    pub plan: Option<Histogram<u64>>,
    /// what stopped the client early
    pub error: Option<String>,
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

/// Runs one CartPole client against the daemon on `instance`, its ticks offset by `phase`.
pub fn run_client(
    i: usize,
    instance: &str,
    a: &ClientPlan,
    phase: Duration,
    stop: &AtomicBool,
) -> ClientResult {
    let hist = || Histogram::new_with_bounds(1, 60_000_000, 3).ok();
    let mut r = ClientResult {
        rtt: hist(),
        server: hist(),
        plan: hist(),
        ..ClientResult::default()
    };
    let spec = cartpole_spec(i as u64, a);
    let mut client = match connect_with_retry(
        instance,
        &spec,
        a.wait,
        Instant::now() + Duration::from_secs(10),
    ) {
        Ok(c) => c,
        Err(e) => {
            r.error = Some(e.to_string());
            return r;
        }
    };
    let mut env = CartPole::new();
    let mut obs = [0.0f32; 4];
    env.reset(Some(1000 + i as u64), &mut obs);
    let period = (a.rate > 0.0).then(|| Duration::from_secs_f64(1.0 / a.rate));
    let t0 = Instant::now();
    let total = Duration::from_secs_f64(a.seconds);
    let mut action = [0.0f32];
    let mut ep_ret = 0.0;
    let mut tick = 0u64;
    let mut pending_reset = true;
    let mut last = (0.0f32, false, false);
    while t0.elapsed() < total && !stop.load(Ordering::Relaxed) {
        if let Some(p) = period {
            // Sleep to the tick: with many clients on two cores a spin before each tick
            // would take the daemon's CPU (sleep lateness here: p99 ≈ 0.3–0.5 ms).
            let due = t0 + phase + p * tick as u32;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            } else if now - due > Duration::from_millis(2) {
                r.late_ticks += 1;
            }
            tick += 1;
        }
        // Gravity rises 9.8 → g_max over the first half and falls back over the second.
        let phase = (t0.elapsed().as_secs_f64() / a.seconds).min(1.0);
        let g = if a.fixed_g {
            a.g_max
        } else {
            9.8 + (a.g_max - 9.8) * (1.0 - (2.0 * phase - 1.0).abs())
        };
        let _ = env.set_difficulty(g);
        let sent = Instant::now();
        let reply = if pending_reset {
            client.reset(&obs, None)
        } else {
            client.step(&obs, last.0, last.1, last.2, None, Some(g as f32))
        };
        let reply = match reply {
            Ok(x) => x,
            Err(e) => {
                r.error = Some(e.to_string());
                break;
            }
        };
        let rtt = sent.elapsed().as_nanos() as u64;
        if let Some(h) = r.rtt.as_mut() {
            let _ = h.record((rtt / 1000).clamp(1, 60_000_000));
        }
        if reply.is_done() {
            r.episodes += 1;
            r.returns += ep_ret;
            ep_ret = 0.0;
            env.reset(None, &mut obs);
            pending_reset = true;
            continue;
        }
        r.steps += 1;
        r.slow += u64::from(reply.mode == Mode::Slow);
        let us = |x: f32| (x.max(0.0) as u64).clamp(1, 60_000_000);
        if let Some(h) = r.server.as_mut() {
            let _ = h.record(us(reply.timings.total_us));
        }
        if reply.mode == Mode::Slow
            && let Some(h) = r.plan.as_mut()
        {
            let _ = h.record(us(reply.timings.plan_us));
        }
        r.alpha_sum += reply.alpha;
        r.misses += u64::from(reply.deadline_missed);
        action[0] = reply.action.first().copied().unwrap_or(0.0);
        pending_reset = false;
        match env.step(&action, &mut obs) {
            Ok(o) => {
                ep_ret += o.reward;
                last = (o.reward as f32, o.terminated, o.truncated);
            }
            Err(e) => {
                r.error = Some(e.to_string());
                break;
            }
        }
    }
    let _ = client.close();
    r
}

/// Runs `n` clients, each in its own thread, until they finish.
pub fn run_clients(instance: &str, n: usize, plan: &ClientPlan) -> Vec<ClientResult> {
    let client_stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let hs: Vec<_> = (0..n)
            .map(|i| {
                let cs = &client_stop;
                let phase = match (plan.stagger, plan.rate > 0.0) {
                    (true, true) => Duration::from_secs_f64(i as f64 / (n as f64 * plan.rate)),
                    _ => Duration::ZERO,
                };
                s.spawn(move || run_client(i, instance, plan, phase, cs))
            })
            .collect();
        hs.into_iter()
            .map(|h| h.join().unwrap_or_default())
            .collect()
    })
}

pub fn demo(a: &DemoArgs) -> Result<()> {
    if a.clients == 0 || a.clients > 128 {
        bail!("--clients must be in 1..=128");
    }
    let valid = a.seconds > 0.0 && a.seconds.is_finite() && a.rate >= 0.0 && a.rate.is_finite();
    if !valid {
        bail!("--seconds must be > 0 and --rate >= 0");
    }
    let gate = match a.gate.as_str() {
        "rsca" => GateKind::Rsca,
        "always-slow" => GateKind::AlwaysSlow,
        "always-fast" => GateKind::AlwaysFast,
        other => bail!("unknown --gate {other:?} (rsca, always-slow, always-fast)"),
    };
    let instance = a
        .instance
        .clone()
        .unwrap_or_else(|| format!("demo-{}", std::process::id()));
    let config = DaemonConfig {
        instance: instance.clone(),
        ..DaemonConfig::default()
    };
    let daemon = HostedDaemon::start(config)?;
    println!(
        "rsca demo: daemon on instance {instance:?}; {} CartPole clients at {} Hz for {} s, gravity 9.8 → {} → 9.8, gate {}",
        a.clients, a.rate, a.seconds, a.g_max, a.gate
    );
    let plan = ClientPlan {
        rate: a.rate,
        seconds: a.seconds,
        warmup: a.warmup,
        g_max: a.g_max,
        fixed_g: false,
        deadline_us: a
            .deadline_us
            .or_else(|| (a.rate > 0.0).then(|| (0.5e6 / a.rate) as u32)),
        gate,
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        stagger: true,
    };
    let results = run_clients(&instance, a.clients, &plan);
    let report = daemon.stop()?;
    println!(
        "\n{:>6} {:>7} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>6} {:>9}",
        "client",
        "steps",
        "slow%",
        "mean α",
        "rtt p50µs",
        "rtt p99µs",
        "rtt max",
        "misses",
        "late",
        "ret/ep"
    );
    let mut failed = 0;
    for (i, r) in results.iter().enumerate() {
        let q = |p: f64| r.rtt.as_ref().map_or(0, |h| h.value_at_quantile(p));
        println!(
            "{:>6} {:>7} {:>7.1} {:>7.3} {:>9} {:>9} {:>9} {:>7} {:>6} {:>9.1}",
            i,
            r.steps,
            100.0 * r.slow as f64 / r.steps.max(1) as f64,
            r.alpha_sum / r.steps.max(1) as f64,
            q(0.5),
            q(0.99),
            r.rtt.as_ref().map_or(0, |h| h.max()),
            r.misses,
            r.late_ticks,
            r.returns / r.episodes.max(1) as f64
        );
        if let Some(e) = &r.error {
            println!("       client {i} error: {e}");
            failed += 1;
        }
    }
    println!(
        "\ndaemon: {} sessions, {} decisions, {} deadline misses, {} clients lost",
        report.accepted, report.decisions, report.deadline_misses, report.dead_clients
    );
    if failed > 0 {
        bail!("{failed} client(s) failed");
    }
    Ok(())
}
