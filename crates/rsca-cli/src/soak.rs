//! `rsca bench soak`: a daemon under N paced CartPole clients for many minutes, each client
//! closing and reopening its session every `--churn-s` seconds; per interval: steps, deadline
//! misses, late replies and round-trip percentiles; RSS at the start, after the first interval
//! (every session warmed up and fitted) and at the end. The stall canary runs throughout, and
//! each lapse (a deadline miss or a late reply) is counted as the host's or rsca's.

use std::io::IsTerminal;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::gate::GateConfig;
use rsca_daemon::config::DaemonConfig;
use rsca_envs::CartPole;
use rsca_ipc::WaitStrategy;
use rsca_ipc::canary::Canary;
use serde_json::json;

use crate::serve::{ClientPlan, HostedDaemon, Schedule, Shift, StartLine, canary_json, run_client};

#[derive(Args)]
pub struct SoakArgs {
    /// Print one JSON object.
    #[arg(long)]
    json: bool,
    /// Concurrent clients.
    #[arg(long, default_value_t = 16)]
    clients: usize,
    /// Control rate of each client, Hz.
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Run time, minutes.
    #[arg(long, default_value_t = 10.0)]
    minutes: f64,
    /// Each client closes and reopens its session this often, s (the interval of the report).
    #[arg(long, default_value_t = 60.0)]
    churn_s: f64,
    /// Warm-up transitions of each session.
    #[arg(long, default_value_t = 300)]
    warmup: u32,
}

/// A `kB` field of `/proc/<pid>/status` (`pid` "self" for this process), e.g. `VmRSS`,
/// `VmHWM`; 0 if unreadable (not Linux, the process gone).
pub(crate) fn status_kb(pid: &str, field: &str) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.strip_prefix(field).is_some_and(|r| r.starts_with(':')))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse().ok())
        })
        .unwrap_or(0)
}

/// Resident set size of this process, kB.
fn rss_kb() -> u64 {
    status_kb("self", "VmRSS")
}

#[derive(Default)]
struct Interval {
    steps: u64,
    misses: u64,
    late: u64,
    errors: u64,
    /// the first few client errors' texts, so that a count is never all the report says
    error_texts: Vec<String>,
    sessions: u64,
    rtt: Option<Histogram<u64>>,
    /// (sent, received) of the interval's lapses, for the canary's attribution
    lapses: Vec<(Instant, Instant)>,
}

pub fn soak(a: &SoakArgs) -> Result<()> {
    let ok = a.clients > 0
        && a.clients <= 128
        && a.rate > 0.0
        && a.rate.is_finite()
        && a.minutes > 0.0
        && a.minutes.is_finite()
        && a.churn_s > 1.0
        && a.churn_s.is_finite();
    if !ok {
        bail!("--clients 1..=128, --rate > 0, --minutes > 0, --churn-s > 1");
    }
    let total = Duration::from_secs_f64(a.minutes * 60.0);
    let n_int = (total.as_secs_f64() / a.churn_s).ceil() as usize;
    let instance = format!("soak-{}", std::process::id());
    let rss_start = rss_kb();
    let daemon = HostedDaemon::start(DaemonConfig {
        instance: instance.clone(),
        ..DaemonConfig::default()
    })?;
    let intervals: Vec<Mutex<Interval>> = (0..n_int).map(|_| Mutex::default()).collect();
    let rss_first = Arc::new(Mutex::new(0u64));
    let stop = AtomicBool::new(false);
    let bar = (!a.json && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(n_int as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("soak {bar:40} {pos}/{len} intervals {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    });
    // Each session: nominal, gravity 15 m/s² through its middle third, nominal again.
    let shift = Shift::new("gravity", 15.0 / CartPole::NOMINAL_GRAVITY)?;
    let canary = Canary::start()?;
    let t0 = Instant::now();
    std::thread::scope(|s| {
        for i in 0..a.clients {
            let (intervals, stop, instance) = (&intervals, &stop, &instance);
            s.spawn(move || {
                for slot in intervals {
                    let left = total.saturating_sub(t0.elapsed()).as_secs_f64();
                    if left <= 0.0 {
                        break;
                    }
                    let plan = ClientPlan {
                        rate: a.rate,
                        seconds: a.churn_s.min(left),
                        warmup: a.warmup,
                        calibration_steps: rsca_ipc::SessionSpec::default().calibration_steps,
                        // Sessions come and go during the measured run, warm-ups included.
                        warm_up_first: false,
                        shift,
                        schedule: Schedule::Phases,
                        deadline_us: Some((1e6 / a.rate) as u32),
                        gate: GateConfig::default(),
                        wait: WaitStrategy::Hybrid { spin_us: 20 },
                        stagger: true,
                    };
                    let phase = Duration::from_secs_f64(i as f64 / (a.clients as f64 * a.rate));
                    let r = run_client(i, instance, &plan, phase, stop, &StartLine::new(1));
                    if let Ok(mut iv) = slot.lock() {
                        iv.steps += r.steps;
                        iv.misses += r.misses;
                        iv.late += r
                            .rtt
                            .as_ref()
                            .map_or(0, |h| h.count_between((1e6 / a.rate) as u64, u64::MAX));
                        iv.errors += u64::from(r.error.is_some());
                        if let Some(e) = &r.error
                            && iv.error_texts.len() < 8
                        {
                            iv.error_texts.push(e.clone());
                        }
                        iv.sessions += 1;
                        iv.lapses.extend_from_slice(&r.lapses);
                        match (&mut iv.rtt, &r.rtt) {
                            (Some(all), Some(h)) => {
                                let _ = all.add(h);
                            }
                            (slot @ None, Some(h)) => *slot = Some(h.clone()),
                            _ => {}
                        }
                    }
                }
            });
        }
        // The watcher: progress, and RSS once the first interval is over.
        let mut shown = 0;
        while t0.elapsed() < total + Duration::from_secs(2) {
            std::thread::sleep(Duration::from_millis(200));
            let done = ((t0.elapsed().as_secs_f64() / a.churn_s) as usize).min(n_int);
            if done >= 1
                && let Ok(mut r) = rss_first.lock()
                && *r == 0
            {
                *r = rss_kb();
            }
            if done > shown {
                shown = done;
                if let Some(b) = &bar {
                    b.set_position(done as u64);
                } else if !a.json {
                    eprintln!("soak: interval {done}/{n_int}");
                }
            }
            if done >= n_int {
                break;
            }
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let log = canary.stop();
    let report = daemon.stop()?;
    let rss_end = rss_kb();
    let rss_first = rss_first.lock().map_or(0, |r| *r);
    let mut rows = Vec::new();
    let (mut misses, mut late, mut errors, mut opened) = (0, 0, 0, 0);
    let (mut host, mut rsca) = (0, 0);
    for (k, iv) in intervals.iter().enumerate() {
        let iv = iv.lock().map_err(|_| anyhow::anyhow!("poisoned"))?;
        let q = |p: f64| iv.rtt.as_ref().map_or(0, |h| h.value_at_quantile(p));
        misses += iv.misses;
        late += iv.late;
        errors += iv.errors;
        opened += iv.sessions;
        let who = log.attribute(iv.lapses.iter().copied());
        host += who.host;
        rsca += who.rsca;
        rows.push(json!({
            "t_s": (k as f64 + 1.0) * a.churn_s,
            "steps": iv.steps, "deadline_misses": iv.misses, "late_replies": iv.late,
            "host_misses": who.host, "rsca_misses": who.rsca,
            "errors": iv.errors, "error_texts": iv.error_texts, "sessions": iv.sessions,
            "rtt_p50_us": q(0.5), "rtt_p99_us": q(0.99), "rtt_p999_us": q(0.999),
            "rtt_max_us": iv.rtt.as_ref().map_or(0, |h| h.max()),
        }));
    }
    let growth = if rss_first > 0 {
        100.0 * (rss_end as f64 - rss_first as f64) / rss_first as f64
    } else {
        f64::NAN
    };
    let v = json!({
        "clients": a.clients, "rate_hz": a.rate, "minutes": a.minutes, "churn_s": a.churn_s,
        "sessions_opened": opened, "sessions_accepted": report.accepted,
        "sessions_rejected": report.rejected, "clients_lost": report.dead_clients,
        "decisions": report.decisions, "deadline_misses": misses, "late_replies": late,
        "host_misses": host, "rsca_misses": rsca, "canary": canary_json(&log),
        "errors": errors,
        "rss_start_kb": rss_start, "rss_after_first_interval_kb": rss_first,
        "rss_end_kb": rss_end, "rss_growth_pct": growth,
        "intervals": rows,
    });
    if a.json {
        println!("{v}");
    } else {
        println!(
            "soak: {} clients at {} Hz for {} min; {} sessions opened and closed; {} decisions",
            a.clients, a.rate, a.minutes, report.accepted, report.decisions
        );
        println!(
            "deadline misses {misses}, replies later than the period {late}, client errors {errors}"
        );
        println!(
            "of the lapses: {rsca} rsca's, {host} the host's ({} canary stalls ≥ 5 ms, max oversleep {} µs)",
            log.stall_count,
            log.max_oversleep.as_micros()
        );
        println!(
            "RSS {rss_start} kB at start, {rss_first} kB after the first interval, {rss_end} kB at the end ({growth:+.2} %)"
        );
        for r in v["intervals"].as_array().into_iter().flatten() {
            println!(
                "  t={:>5}s steps {:>7} misses {:>3} late {:>3} (rsca {:>3}, host {:>3}) rtt p50 {:>5} µs p99 {:>6} µs max {:>6} µs",
                r["t_s"],
                r["steps"],
                r["deadline_misses"],
                r["late_replies"],
                r["rsca_misses"],
                r["host_misses"],
                r["rtt_p50_us"],
                r["rtt_p99_us"],
                r["rtt_max_us"]
            );
        }
    }
    Ok(())
}
