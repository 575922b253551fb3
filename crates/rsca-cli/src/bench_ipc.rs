//! `rsca bench ipc` and `rsca bench capacity`: the daemon measured through real shared memory.
//!
//! `ipc`: round trip of a Rust client through the daemon with a trivial decision (always-fast
//! gate, the session kept in its warm-up so only the L-layer runs) for spin, block and hybrid
//! waits on both sides, beside a raw iceoryx2 ping-pong of the same payload sizes measured in
//! the same run, the same ping-pong carrying the protocol's header sizes, and rsca-ipc's echo
//! server (the protocol stack without an agent), so the overhead splits into the fixed
//! headers, the protocol's logic and the agent. `capacity`: the largest number of concurrent CartPole clients at 100 Hz (g = 15, the
//! real gate and CEM) with zero rsca-attributable misses over the run, for the RSCA gate and the
//! always-slow gate. A lapse (a deadline miss or a reply later than the period) counts against
//! a trial only when the stall canary ([`rsca_ipc::canary`]) saw no host stall in its window;
//! the JSON reports both kinds per trial.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::gate::{GateConfig, GateKind};
use rsca_daemon::config::{DaemonConfig, SessionWait};
use rsca_envs::CartPole;
use rsca_ipc::bench::{
    BENCH_OBS, EchoStats, RawSizes, bench_spec, echo_server, raw_ping_pong, raw_ping_pong_sized,
};
use rsca_ipc::canary::{Attribution, Canary};
use rsca_ipc::{Server, ServerError, ServerOptions, SessionId, WaitStrategy};
use serde_json::{Value, json};

use crate::serve::{ClientPlan, HostedDaemon, Schedule, Shift, connect_with_retry, run_clients};

#[derive(Args)]
pub struct IpcArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Round trips measured per strategy.
    #[arg(long, default_value_t = 20_000)]
    n: usize,
    /// Measure only these wait strategies (spin, block, hybrid), e.g. to profile one of them.
    #[arg(long, value_delimiter = ',', value_parser = ["spin", "block", "hybrid"])]
    only: Vec<String>,
    /// Pairs of raw and rsca measurements per strategy, interleaved (raw, rsca, raw, rsca …),
    /// so that a shared host's drift moves both sides of each ratio alike; the figure is the
    /// median ratio, with its spread.
    #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..=100))]
    runs: u32,
}

/// The median of `v` (the mean of the middle two for an even count); NaN when empty.
fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

#[derive(Args)]
pub struct CapacityArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Seconds each trial runs.
    #[arg(long, default_value_t = 30.0)]
    seconds: f64,
    /// Largest client count tried.
    #[arg(long, default_value_t = 128)]
    max_clients: usize,
    /// Warm-up transitions before each session's first fit.
    #[arg(long, default_value_t = 300)]
    warmup: u32,
    /// Run one trial with this many clients per gate instead of searching (for profiling).
    #[arg(long)]
    clients: Option<usize>,
    /// All clients tick at the same instant (the worst case) instead of spread evenly over
    /// the 10 ms period as independent simulators would.
    #[arg(long)]
    aligned: bool,
    /// Run each trial nominal, then shifted by `rsca demo`'s default change (gravity ×10, one
    /// that hurts the L-layer), then nominal again, so that the RSCA gate really switches;
    /// without it every trial holds g = 15 throughout.
    #[arg(long)]
    shift: bool,
}

fn fresh_instance(tag: &str) -> Result<String> {
    let id = SessionId::random().map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(format!("{tag}{}", &id.to_string()[..16]))
}

fn quantiles(h: &Histogram<u64>) -> (f64, f64, f64) {
    let q = |p| h.value_at_quantile(p) as f64 / 1000.0;
    (q(0.5), q(0.99), q(0.999))
}

/// What answers the bench client.
#[derive(Clone, Copy)]
enum Backend {
    /// The real daemon (`Daemon::run`) with a trivial decision.
    Daemon(SessionWait),
    /// rsca-ipc's echo server: the protocol stack without an agent.
    Echo,
}

/// Client → daemon (or echo) → client round trips, in ns.
fn round_trips(n: usize, wait: WaitStrategy, backend: Backend) -> Result<Histogram<u64>> {
    let instance = fresh_instance("bi")?;
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    enum Host {
        Daemon(HostedDaemon),
        Echo(std::thread::JoinHandle<Result<EchoStats, ServerError>>),
    }
    let host = match backend {
        Backend::Daemon(session_wait) => Host::Daemon(HostedDaemon::start(DaemonConfig {
            instance: instance.clone(),
            telemetry: false,
            session_wait,
            ..DaemonConfig::default()
        })?),
        Backend::Echo => {
            let mut server = Server::new(&instance, ServerOptions::default())?;
            let s = std::sync::Arc::clone(&stop);
            Host::Echo(std::thread::spawn(move || {
                echo_server(&mut server, wait, &s)
            }))
        }
    };
    let mut spec = bench_spec();
    spec.gate.kind = GateKind::AlwaysFast;
    spec.warmup_steps = 1_000_000; // never fitted: the decision is the L-layer's alone
    let measured = (|| -> Result<Histogram<u64>> {
        let mut client = connect_with_retry(
            &instance,
            &spec,
            wait,
            Instant::now() + Duration::from_secs(10),
        )
        .context("connect")?;
        let obs = vec![0.01f32; BENCH_OBS];
        client.reset(&obs, None)?;
        let mut h = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
        for i in 0..n + 1000 {
            let t = Instant::now();
            client.step(&obs, 0.0, false, false, None, None)?;
            if i >= 1000 {
                h.record((t.elapsed().as_nanos() as u64).max(1))?;
            }
        }
        client.close()?;
        Ok(h)
    })();
    match host {
        Host::Daemon(d) => {
            d.stop()?;
        }
        Host::Echo(t) => {
            stop.store(true, std::sync::atomic::Ordering::Release);
            t.join()
                .map_err(|_| anyhow::anyhow!("echo server panicked"))??;
        }
    }
    measured
}

pub fn ipc(a: &IpcArgs) -> Result<()> {
    let mut out = serde_json::Map::new();
    for (name, wait, sw) in [
        ("spin", WaitStrategy::Spin, SessionWait::Spin),
        ("block", WaitStrategy::Block, SessionWait::Block),
        (
            "hybrid",
            WaitStrategy::Hybrid { spin_us: 20 },
            SessionWait::Hybrid,
        ),
    ] {
        if !a.only.is_empty() && !a.only.iter().any(|o| o == name) {
            continue;
        }
        // Each run measures the raw floor and then rsca, back to back; the ratio is taken
        // within a run, never across runs.
        let mut all = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
        let mut runs = Vec::new();
        let (mut raw_p50, mut raw_p99, mut sized_p50, mut echo_p50, mut echo_p99) =
            (vec![], vec![], vec![], vec![], vec![]);
        let (mut ratios, mut sized_ratios) = (vec![], vec![]);
        for _ in 0..a.runs {
            let raw = raw_ping_pong(&fresh_instance("br")?, a.n, wait)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let sized = raw_ping_pong_sized(&fresh_instance("bs")?, a.n, wait, RawSizes::Protocol)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let echo = quantiles(&round_trips(a.n, wait, Backend::Echo)?);
            let h = round_trips(a.n, wait, Backend::Daemon(sw))?;
            all.add(&h)?;
            let p50 = quantiles(&h).0;
            runs.push(json!({
                "p50_us": p50, "raw_p50_us": raw.p50_us,
                "raw_protocol_sizes_p50_us": sized.p50_us, "echo_p50_us": echo.0,
                "ratio_to_raw": p50 / raw.p50_us,
                "ratio_to_raw_protocol_sizes": p50 / sized.p50_us,
            }));
            raw_p50.push(raw.p50_us);
            raw_p99.push(raw.p99_us);
            sized_p50.push(sized.p50_us);
            echo_p50.push(echo.0);
            echo_p99.push(echo.1);
            ratios.push(p50 / raw.p50_us);
            sized_ratios.push(p50 / sized.p50_us);
        }
        let (p50, p99, p999) = quantiles(&all);
        let ratio = median(&ratios);
        let (lo, hi) = ratios
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &r| {
                (l.min(r), h.max(r))
            });
        out.insert(
            name.into(),
            json!({
                "p50_us": p50, "p99_us": p99, "p999_us": p999,
                "raw_p50_us": median(&raw_p50), "raw_p99_us": median(&raw_p99),
                "ratio_to_raw": ratio, "ratio_to_raw_min": lo, "ratio_to_raw_max": hi,
                "n": a.n, "runs": runs,
                "raw_protocol_sizes_p50_us": median(&sized_p50),
                "ratio_to_raw_protocol_sizes": median(&sized_ratios),
                "echo_p50_us": median(&echo_p50), "echo_p99_us": median(&echo_p99),
            }),
        );
        if !a.json {
            println!(
                "{name:<7} p50 {p50:>8.2} µs  p99 {p99:>8.2}  p99.9 {p999:>8.2}   raw p50 {:>8.2}  raw at protocol sizes {:>8.2}  echo p50 {:>8.2}  ratio {ratio:>5.2} (median of {}, {lo:.2}–{hi:.2})",
                median(&raw_p50),
                median(&sized_p50),
                median(&echo_p50),
                a.runs,
            );
        }
    }
    if a.json {
        println!("{}", Value::Object(out));
    }
    Ok(())
}

/// What one capacity trial saw.
struct Trial {
    misses: u64,
    /// lapses (a missed deadline or a reply later than the period) sorted by the stall canary
    lapses: Attribution,
    /// the canary's largest oversleep in the trial
    max_stall: Duration,
    /// the gate per phase (all in `shifted` without `--shift`)
    phases: [crate::serve::PhaseTally; 3],
    errors: usize,
    /// the first few distinct error texts
    error_texts: Vec<String>,
    /// round trip, client side, µs
    rtt: Histogram<u64>,
    /// the agent's step inside the daemon, µs
    server: Histogram<u64>,
    /// CEM of Slow-Mode steps, µs
    plan: Histogram<u64>,
}

impl Trial {
    /// No rsca-attributable lapse and no error: a lapse in the window of a host stall (the
    /// canary overslept ≥ 5 ms) says nothing about the number of clients rsca can serve.
    fn clean(&self) -> bool {
        self.lapses.rsca == 0 && self.errors == 0
    }

    fn json(&self, n: usize) -> Value {
        json!({
            "clients": n, "deadline_misses_and_late_replies": self.misses,
            "host_misses": self.lapses.host, "rsca_misses": self.lapses.rsca,
            "errors": self.errors, "error_texts": self.error_texts,
            "rtt_p99_us": self.rtt.value_at_quantile(0.99),
            "canary_max_oversleep_us": self.max_stall.as_micros() as u64,
            "phases": crate::demo::phases_json(&self.phases),
        })
    }

    /// One line: the misses and where the time went (p50/p99/max of each stage).
    fn describe(&self, gate: GateKind, n: usize) -> String {
        let q = |h: &Histogram<u64>| {
            format!(
                "{}/{}/{}",
                h.value_at_quantile(0.5),
                h.value_at_quantile(0.99),
                h.max()
            )
        };
        let errors = if self.error_texts.is_empty() {
            String::new()
        } else {
            format!(" ({})", self.error_texts.join("; "))
        };
        format!(
            "capacity {gate:?}: {n} clients → {} misses ({} rsca, {} host; canary max oversleep {} µs), {} errors{errors}; µs p50/p99/max: rtt {}, daemon step {}, plan {}",
            self.misses,
            self.lapses.rsca,
            self.lapses.host,
            self.max_stall.as_micros(),
            self.errors,
            q(&self.rtt),
            q(&self.server),
            q(&self.plan)
        )
    }
}

/// One capacity trial: `n` clients at 100 Hz for `seconds`.
fn trial(n: usize, gate: GateKind, a: &CapacityArgs) -> Result<Trial> {
    let instance = fresh_instance("bc")?;
    let daemon = HostedDaemon::start(DaemonConfig {
        instance: instance.clone(),
        telemetry: false,
        ..DaemonConfig::default()
    })?;
    let plan = ClientPlan {
        rate: 100.0,
        seconds: a.seconds,
        warmup: a.warmup,
        calibration_steps: rsca_ipc::SessionSpec::default().calibration_steps,
        // Without --shift a trial measures the sessions from their hello on, warm-ups
        // included: within 30 s at 100 Hz a session never leaves its 5,000-decision
        // calibration window, so the gate is not consulted. With --shift each session warms
        // up first (as fast as it can, outside the paced trial), and the trial measures the
        // gate deciding through nominal, shifted and nominal phases.
        warm_up_first: a.shift,
        shift: if a.shift {
            Shift::parse(crate::demo::DEFAULT_SHIFT).map_err(anyhow::Error::msg)?
        } else {
            Shift::new("gravity", 15.0 / CartPole::NOMINAL_GRAVITY)?
        },
        schedule: if a.shift {
            Schedule::Phases
        } else {
            Schedule::Held
        },
        deadline_us: Some(10_000),
        gate: GateConfig {
            kind: gate,
            ..GateConfig::default()
        },
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        stagger: !a.aligned,
    };
    let canary = Canary::start()?;
    let results = run_clients(&instance, n, &plan);
    let log = canary.stop();
    daemon.stop()?;
    let hist = || Histogram::<u64>::new_with_bounds(1, 60_000_000, 3);
    let mut t = Trial {
        misses: 0,
        lapses: log.attribute(results.iter().flat_map(|r| r.lapses.iter().copied())),
        max_stall: log.max_oversleep,
        phases: crate::demo::total_phases(&results),
        errors: 0,
        error_texts: Vec::new(),
        rtt: hist()?,
        server: hist()?,
        plan: hist()?,
    };
    for r in &results {
        t.misses += r.misses;
        t.errors += usize::from(r.error.is_some());
        if let Some(e) = &r.error
            && t.error_texts.len() < 3
            && !t.error_texts.contains(e)
        {
            t.error_texts.push(e.clone());
        }
        if let Some(h) = &r.rtt {
            t.rtt.add(h)?;
            // A reply later than the period is a miss too, whatever the daemon thought.
            t.misses += h.count_between(10_000, u64::MAX);
        }
        for (all, h) in [(&mut t.server, &r.server), (&mut t.plan, &r.plan)] {
            if let Some(h) = h {
                all.add(h)?;
            }
        }
    }
    Ok(t)
}

/// Largest n in 1..=max with a clean trial (doubling, then bisection), its round-trip p99, and
/// every trial run on the way as JSON.
fn capacity_of(gate: GateKind, a: &CapacityArgs) -> Result<(usize, f64, Vec<Value>)> {
    let mut trials = Vec::new();
    let mut run = |n: usize| -> Result<Trial> {
        let t = trial(n, gate, a)?;
        eprintln!("{}", t.describe(gate, n));
        trials.push(t.json(n));
        Ok(t)
    };
    if let Some(n) = a.clients {
        let t = run(n)?;
        let p99 = t.rtt.value_at_quantile(0.99) as f64;
        return Ok((if t.clean() { n } else { 0 }, p99, trials));
    }
    let mut good = (0usize, f64::NAN);
    let mut bad = None;
    let mut n = 1;
    while n <= a.max_clients {
        let t = run(n)?;
        if t.clean() {
            good = (n, t.rtt.value_at_quantile(0.99) as f64);
            n *= 2;
        } else {
            bad = Some(n);
            break;
        }
    }
    if let Some(mut hi) = bad {
        let mut lo = good.0;
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            let t = run(mid)?;
            if t.clean() {
                lo = mid;
                good = (mid, t.rtt.value_at_quantile(0.99) as f64);
            } else {
                hi = mid;
            }
        }
    }
    Ok((good.0, good.1, trials))
}

pub fn capacity(a: &CapacityArgs) -> Result<()> {
    if !(a.seconds > 0.0 && a.seconds.is_finite()) || a.max_clients == 0 || a.clients == Some(0) {
        bail!("--seconds must be > 0 and --max-clients >= 1");
    }
    let (rn, rp, rt) = capacity_of(GateKind::Rsca, a)?;
    let (sn, sp, st) = capacity_of(GateKind::AlwaysSlow, a)?;
    let sum = |t: &[Value], k: &str| t.iter().filter_map(|x| x[k].as_u64()).sum::<u64>();
    let v = json!({
        "rsca_gate": {"max_clients": rn, "p99_us": rp, "host_misses": sum(&rt, "host_misses"),
                      "rsca_misses": sum(&rt, "rsca_misses"), "trials": rt},
        "always_slow": {"max_clients": sn, "p99_us": sp, "host_misses": sum(&st, "host_misses"),
                        "rsca_misses": sum(&st, "rsca_misses"), "trials": st},
        "seconds_per_trial": a.seconds,
        "shift": if a.shift { crate::demo::DEFAULT_SHIFT } else { "gravity=15 held" },
        "ticks": if a.aligned { "aligned" } else { "staggered" },
    });
    if a.json {
        println!("{v}");
    } else {
        println!(
            "RSCA gate:   {rn} clients at 100 Hz with zero rsca-attributable misses (rtt p99 {rp:.0} µs)"
        );
        println!(
            "always-slow: {sn} clients at 100 Hz with zero rsca-attributable misses (rtt p99 {sp:.0} µs)"
        );
    }
    Ok(())
}
