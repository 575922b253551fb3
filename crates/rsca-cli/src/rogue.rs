//! `rsca bench rogue`: what a misbehaving client costs the others. A real `rsca serve` child
//! hosts `--clients` paced CartPole sessions; halfway through, a rogue client in another
//! thread starts sending hellos in a loop and keeps every session it gets, until the daemon is
//! full, and then goes on being refused. The report gives the workers' round trips without and
//! with the rogue, measured in the same run (their p99 ratio is the figure), and what the rogue
//! was told, by error code.

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_envs::{CartPole, Env};
use rsca_ipc::{Client, ClientError, ClientOptions, LLayerSpec, SessionSpec, WaitStrategy};
use serde_json::json;

use crate::serve::connect_with_retry;

#[derive(Args)]
pub struct RogueArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Paced worker sessions.
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// Control rate of each worker, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Length of each phase (without, then with the rogue), s.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// The daemon's `max_sessions` (the rogue fills what the workers leave).
    #[arg(long, default_value_t = 32)]
    max_sessions: usize,
}

/// Kills the daemon child when dropped (also on an error path).
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn worker_spec(seed: u64) -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
        bias: vec![0.0; 2],
    };
    s.seed = seed;
    // Fitted and gating before the measured phases begin.
    s.warmup_steps = 200;
    s
}

/// One worker's round trips, µs, per phase (0: without the rogue, 1: with it).
struct Worker {
    rtt: [Histogram<u64>; 2],
    steps: [u64; 2],
    errors: u64,
}

fn worker(
    instance: &str,
    seed: u64,
    period: Duration,
    start: Instant,
    rogue_at: Instant,
    end: Instant,
) -> Result<(Worker, Client)> {
    let hist = || Histogram::new_with_bounds(1, 60_000_000, 3).context("histogram");
    let mut w = Worker {
        rtt: [hist()?, hist()?],
        steps: [0; 2],
        errors: 0,
    };
    let mut c = connect_with_retry(
        instance,
        &worker_spec(seed),
        WaitStrategy::Hybrid { spin_us: 20 },
        Instant::now() + Duration::from_secs(10),
    )?;
    let mut env = CartPole::new();
    let mut obs = [0.0f32; 4];
    env.reset(Some(seed), &mut obs);
    let mut a = c.reset(&obs, None)?.action[0];
    let mut next = Instant::now();
    while Instant::now() < end {
        next += period;
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
        let o = env
            .step(&[a], &mut obs)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let t0 = Instant::now();
        let phase = usize::from(t0 >= rogue_at);
        let measured = t0 >= start;
        let r = c.step(&obs, o.reward as f32, o.terminated, o.truncated, None, None);
        let r = match r {
            Ok(r) => r,
            Err(_) => {
                w.errors += 1;
                continue;
            }
        };
        if measured {
            let _ = w.rtt[phase].record((t0.elapsed().as_micros() as u64).max(1));
            w.steps[phase] += 1;
        }
        a = r.action.first().copied().unwrap_or(0.0);
        if r.is_done() {
            env.reset(None, &mut obs);
            a = c.reset(&obs, None)?.action[0];
        }
    }
    // Closed by the caller once the rogue has stopped, so its count of sessions is exact.
    Ok((w, c))
}

/// The rogue: hellos in a loop until `stop`, keeping every session it is given. Returns the
/// sessions it got and its refusals by error code.
fn rogue(instance: &str, end: Instant) -> (usize, BTreeMap<String, u64>, u64) {
    let mut held = Vec::new();
    let mut refused: BTreeMap<String, u64> = BTreeMap::new();
    let mut hellos = 0u64;
    let mut seed = 1000;
    while Instant::now() < end {
        seed += 1;
        hellos += 1;
        match Client::connect(instance, &worker_spec(seed), ClientOptions::default()) {
            Ok(c) => held.push(c),
            Err(ClientError::Rejected { code, .. }) => {
                *refused.entry(format!("{code:?}")).or_default() += 1;
            }
            Err(e) => {
                let kind = format!("{e}");
                let kind = kind.split(':').next().unwrap_or("error").to_string();
                *refused.entry(kind).or_default() += 1;
            }
        }
    }
    let n = held.len();
    for c in held {
        let _ = c.close();
    }
    (n, refused, hellos)
}

fn quantiles(h: &Histogram<u64>) -> serde_json::Value {
    json!({
        "n": h.len(),
        "p50_us": h.value_at_quantile(0.5),
        "p99_us": h.value_at_quantile(0.99),
        "max_us": h.max(),
    })
}

pub fn rogue_bench(a: &RogueArgs) -> Result<()> {
    let ok = (1..=64).contains(&a.clients)
        && a.rate > 0.0
        && a.rate.is_finite()
        && a.seconds >= 1.0
        && a.seconds.is_finite()
        && a.max_sessions > a.clients;
    if !ok {
        bail!(
            "--clients must be in 1..=64, --rate > 0, --seconds >= 1 and --max-sessions > --clients"
        );
    }
    let instance = format!(
        "br{}",
        &rsca_ipc::SessionId::random()
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .to_string()[..20]
    );
    let exe = std::env::current_exe().context("the rsca binary")?;
    let _daemon = Daemon(
        Command::new(exe)
            .args(["serve", "--instance", &instance, "--max-sessions"])
            .arg(a.max_sessions.to_string())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("spawn rsca serve")?,
    );
    let period = Duration::from_secs_f64(1.0 / a.rate);
    let phase = Duration::from_secs_f64(a.seconds);
    // The workers connect, warm up and fit before the measured phases begin.
    let start = Instant::now() + Duration::from_secs(5);
    let rogue_at = start + phase;
    let end = rogue_at + phase;
    let (workers, rogue_out) = std::thread::scope(|s| {
        let hs: Vec<_> = (0..a.clients)
            .map(|i| {
                let inst = instance.as_str();
                s.spawn(move || worker(inst, i as u64 + 1, period, start, rogue_at, end))
            })
            .collect();
        let inst = instance.as_str();
        let r = s.spawn(move || {
            if let Some(d) = rogue_at.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
            rogue(inst, end)
        });
        let rogue_out = r.join();
        let ws: Vec<_> = hs.into_iter().map(|h| h.join()).collect();
        (ws, rogue_out)
    });
    let (held, refused, hellos) = rogue_out.map_err(|_| anyhow::anyhow!("the rogue panicked"))?;
    let mut all = [
        Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?,
        Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)?,
    ];
    let mut errors = 0;
    for w in workers {
        let (w, c) = w.map_err(|_| anyhow::anyhow!("a worker panicked"))??;
        let _ = c.close();
        all[0].add(&w.rtt[0])?;
        all[1].add(&w.rtt[1])?;
        errors += w.errors;
    }
    let ratio =
        all[1].value_at_quantile(0.99) as f64 / all[0].value_at_quantile(0.99).max(1) as f64;
    let out = json!({
        "clients": a.clients,
        "rate_hz": a.rate,
        "seconds_per_phase": a.seconds,
        "max_sessions": a.max_sessions,
        "without_rogue": quantiles(&all[0]),
        "with_rogue": quantiles(&all[1]),
        "p99_ratio": ratio,
        "worker_errors": errors,
        "rogue": {"hellos": hellos, "sessions_held": held, "refused": refused},
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "{} workers at {} Hz, {} s without and {} s with a rogue client (daemon max_sessions {})",
            a.clients, a.rate, a.seconds, a.seconds, a.max_sessions
        );
        for (name, h) in [("without rogue", &all[0]), ("with rogue", &all[1])] {
            println!(
                "  {name:<14} round trip p50 {:>6} µs  p99 {:>6} µs  max {:>7} µs  ({} steps)",
                h.value_at_quantile(0.5),
                h.value_at_quantile(0.99),
                h.max(),
                h.len()
            );
        }
        println!("  p99 ratio {ratio:.2}; worker errors {errors}");
        println!("  rogue: {hellos} hellos, {held} sessions held, refused {refused:?}");
    }
    Ok(())
}
