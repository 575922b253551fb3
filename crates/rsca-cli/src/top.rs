//! `rsca top`: a live table of a daemon's sessions, from its telemetry service (rates, modes,
//! latencies over the last interval) and its counters service (totals since each session began).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_ipc::protocol::MODE_SLOW;
use rsca_ipc::{
    CountersSubscriber, SessionCounters, SessionId, TelemetryRecord, TelemetrySubscriber,
};

#[derive(Args)]
pub struct TopArgs {
    /// Service instance of the daemon.
    #[arg(long, default_value = "default")]
    instance: String,
    /// Print one snapshot (one interval) and exit.
    #[arg(long)]
    once: bool,
    /// Refresh interval, ms.
    #[arg(long, default_value_t = 1000)]
    interval_ms: u64,
}

struct Row {
    steps: u64,
    slow: u64,
    alpha: f64,
    u: f64,
    misses: u64,
    last_step: u64,
    difficulty: f32,
    lat: Option<Histogram<u64>>,
}

fn table(
    rows: &BTreeMap<SessionId, Row>,
    totals: &BTreeMap<SessionId, SessionCounters>,
    secs: f64,
) -> String {
    let mut s = format!(
        "{:<34} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>8} {:>6} {:>9} {:>6} {:>6} {:>6}\n",
        "session",
        "steps/s",
        "slow%",
        "mean α",
        "mean U",
        "lat p50µs",
        "lat p99µs",
        "misses",
        "step",
        "diff",
        "Σ misses",
        "errors",
        "swaps",
        "eps"
    );
    for (id, r) in rows {
        let n = r.steps.max(1) as f64;
        let q = |p| r.lat.as_ref().map_or(0, |h| h.value_at_quantile(p));
        let t = totals.get(id).copied().unwrap_or_default();
        s += &format!(
            "{:<34} {:>8.0} {:>7.1} {:>7.3} {:>9.2e} {:>9} {:>9} {:>7} {:>8} {:>6.2} {:>9} {:>6} {:>6} {:>6}\n",
            id.to_string(),
            r.steps as f64 / secs,
            100.0 * r.slow as f64 / n,
            r.alpha / n,
            r.u / n,
            q(0.5),
            q(0.99),
            r.misses,
            r.last_step,
            r.difficulty,
            t.deadline_misses,
            t.errors,
            t.weight_swaps,
            t.episodes
        );
    }
    s
}

pub fn top(a: &TopArgs) -> Result<()> {
    if a.interval_ms == 0 {
        bail!("--interval-ms must be >= 1");
    }
    let sub = TelemetrySubscriber::new(&a.instance)?;
    let counters = CountersSubscriber::new(&a.instance)?;
    let mut buf: Vec<TelemetryRecord> = Vec::new();
    let mut cbuf: Vec<SessionCounters> = Vec::new();
    // Latest totals of each live session (a closed session's last record removes it).
    let mut totals: BTreeMap<SessionId, SessionCounters> = BTreeMap::new();
    loop {
        let t0 = Instant::now();
        let interval = Duration::from_millis(a.interval_ms);
        let mut rows: BTreeMap<SessionId, Row> = BTreeMap::new();
        while t0.elapsed() < interval {
            buf.clear();
            sub.drain_into(&mut buf)?;
            for r in &buf {
                let e = rows.entry(r.session_id()).or_insert_with(|| Row {
                    steps: 0,
                    slow: 0,
                    alpha: 0.0,
                    u: 0.0,
                    misses: 0,
                    last_step: 0,
                    difficulty: f32::NAN,
                    lat: Histogram::new_with_bounds(1, 60_000_000, 3).ok(),
                });
                e.steps += 1;
                e.slow += u64::from(r.mode == MODE_SLOW);
                e.alpha += r.alpha;
                e.u += r.uncertainty;
                e.misses += u64::from(r.deadline_missed);
                e.last_step = r.step;
                e.difficulty = r.difficulty;
                if let Some(h) = e.lat.as_mut() {
                    let _ = h.record((r.latency_us as u64).max(1));
                }
            }
            cbuf.clear();
            counters.drain_into(&mut cbuf)?;
            for c in &cbuf {
                if c.closed != 0 {
                    totals.remove(&c.session_id());
                } else {
                    totals.insert(c.session_id(), *c);
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let secs = t0.elapsed().as_secs_f64();
        let body = if rows.is_empty() {
            format!(
                "no telemetry from instance {:?} in the last {secs:.1} s\n",
                a.instance
            )
        } else {
            table(&rows, &totals, secs)
        };
        if a.once {
            print!("{body}");
            return Ok(());
        }
        // Clear the screen and redraw.
        print!(
            "\x1b[2J\x1b[Hrsca top — instance {:?} (Ctrl-C to quit)\n\n{body}",
            a.instance
        );
    }
}
