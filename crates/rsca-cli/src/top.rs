//! `rsca top`: a live table of a daemon's sessions, from its telemetry service (rates, modes,
//! the gate's signals, latencies over the last interval) and its counters service (totals since
//! each session began).
//!
//! `fired` says which signal set the gate input of the interval's Slow-Mode decisions: the
//! most frequent trigger and its share of them (`D` disagreement, `S` surprise, `H` the
//! L-layer's entropy), `-` when the planner never acted; `Σ fired` is the same over the whole
//! session, from the counters (exact, where telemetry may drop records under load).
//! `phase` is the session's phase from its latest record's flags: `warmup` (warm-up
//! transitions and the fit), `distilling` (an `l_layer = "distill"` session learning its
//! L-layer from CEM), `calibrating` (the calibration window: the L-layer acts, the gate waits)
//! or `gating`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::agent::Phase;
use rsca_ipc::protocol::{
    MODE_SLOW, TRIGGER_DISAGREEMENT, TRIGGER_ENTROPY, TRIGGER_NONE, TRIGGER_SURPRISE, act_phase,
};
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
    /// Slow-Mode decisions per trigger code (an unknown code counts as none).
    slow_by_trigger: [u64; 4],
    alpha: f64,
    u: f64,
    surprise: f64,
    signal: f64,
    misses: u64,
    last_step: u64,
    difficulty: f32,
    /// The latest record's phase (warmup, distilling, calibrating, gating).
    phase: Phase,
    lat: Option<Histogram<u64>>,
}

/// The `state` cell.
/// The `phase` cell: where the session is in its life, from its latest record's flags.
fn phase(p: Phase) -> &'static str {
    p.name()
}

/// The `fired` cell from Slow-Mode decisions per trigger code: the most frequent trigger and
/// its share (ties go to the lower code), or `-` when there were none.
fn fired(slow_by_trigger: [u64; 4]) -> String {
    let total: u64 = slow_by_trigger.iter().sum();
    if total == 0 {
        return "-".into();
    }
    let (code, n) = slow_by_trigger
        .iter()
        .enumerate()
        .rev()
        .max_by_key(|(_, n)| **n)
        .map_or((0, 0), |(c, n)| (c as u32, *n));
    let letter = match code {
        TRIGGER_DISAGREEMENT => "D",
        TRIGGER_SURPRISE => "S",
        TRIGGER_ENTROPY => "H",
        _ => "?",
    };
    format!("{letter} {:.0}%", 100.0 * n as f64 / total as f64)
}

/// A session's totals as trigger counts (the Slow-Mode decisions neither signal set are
/// counted as none).
fn total_triggers(c: &SessionCounters) -> [u64; 4] {
    let mut t = [0u64; 4];
    t[TRIGGER_DISAGREEMENT as usize] = c.slow_disagreement;
    t[TRIGGER_SURPRISE as usize] = c.slow_surprise;
    t[TRIGGER_NONE as usize] = c
        .slow
        .saturating_sub(c.slow_disagreement)
        .saturating_sub(c.slow_surprise);
    t
}

/// Failed checkpoint writes so far, `!` while the last one failed (`rsca sessions ls` names
/// the error).
fn checkpoint_health(c: &SessionCounters) -> String {
    if c.checkpoint_failing != 0 {
        format!("{}!", c.checkpoint_failures)
    } else {
        c.checkpoint_failures.to_string()
    }
}

fn table(
    rows: &BTreeMap<SessionId, Row>,
    totals: &BTreeMap<SessionId, SessionCounters>,
    secs: f64,
) -> String {
    let mut s = format!(
        "{:<34} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>9} {:>9} {:>7} {:>8} {:>6} {:>9} {:>7} {:>6} {:>6} {:>6} {:>9} {:>7}\n",
        "session",
        "steps/s",
        "slow%",
        "mean α",
        "mean U",
        "mean S",
        "mean x",
        "fired",
        "lat p50µs",
        "lat p99µs",
        "misses",
        "step",
        "diff",
        "Σ misses",
        "Σ fired",
        "errors",
        "swaps",
        "eps",
        "ckpt fail",
        "phase"
    );
    for (id, r) in rows {
        let n = r.steps.max(1) as f64;
        let q = |p| r.lat.as_ref().map_or(0, |h| h.value_at_quantile(p));
        let t = totals.get(id).copied().unwrap_or_default();
        s += &format!(
            "{:<34} {:>8.0} {:>7.1} {:>7.3} {:>9.2e} {:>9.2e} {:>9.2e} {:>7} {:>9} {:>9} {:>7} {:>8} {:>6.2} {:>9} {:>7} {:>6} {:>6} {:>6} {:>9} {:>7}\n",
            id.to_string(),
            r.steps as f64 / secs,
            100.0 * r.slow as f64 / n,
            r.alpha / n,
            r.u / n,
            r.surprise / n,
            r.signal / n,
            fired(r.slow_by_trigger),
            q(0.5),
            q(0.99),
            r.misses,
            r.last_step,
            r.difficulty,
            t.deadline_misses,
            fired(total_triggers(&t)),
            t.errors,
            t.weight_swaps,
            t.episodes,
            checkpoint_health(&t),
            phase(r.phase)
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
                    slow_by_trigger: [0; 4],
                    alpha: 0.0,
                    u: 0.0,
                    surprise: 0.0,
                    signal: 0.0,
                    misses: 0,
                    last_step: 0,
                    difficulty: f32::NAN,
                    phase: Phase::Warmup,
                    lat: Histogram::new_with_bounds(1, 60_000_000, 3).ok(),
                });
                e.steps += 1;
                if r.mode == MODE_SLOW {
                    e.slow += 1;
                    let code = if r.trigger <= TRIGGER_ENTROPY {
                        r.trigger
                    } else {
                        TRIGGER_NONE
                    };
                    e.slow_by_trigger[code as usize] += 1;
                }
                e.alpha += r.alpha;
                e.u += r.uncertainty;
                e.surprise += r.surprise;
                e.signal += r.signal;
                e.misses += u64::from(r.deadline_missed);
                e.last_step = r.step;
                e.difficulty = r.difficulty;
                e.phase = act_phase(r.flags);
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fired_names_the_most_frequent_trigger_and_its_share() {
        assert_eq!(fired([0, 0, 0, 0]), "-");
        assert_eq!(fired([0, 8, 92, 0]), "S 92%");
        assert_eq!(fired([0, 92, 8, 0]), "D 92%");
        assert_eq!(fired([0, 0, 5, 0]), "S 100%");
        assert_eq!(fired([0, 0, 0, 3]), "H 100%");
        // A tie goes to disagreement (the lower code).
        assert_eq!(fired([0, 5, 5, 0]), "D 50%");
    }

    #[test]
    fn phase_says_where_the_session_is_in_its_life() {
        let row = |phase| Row {
            steps: 10,
            slow: 0,
            slow_by_trigger: [0; 4],
            alpha: 0.0,
            u: 0.0,
            surprise: 0.0,
            signal: 0.0,
            misses: 0,
            last_step: 10,
            difficulty: 9.8,
            phase,
            lat: None,
        };
        let warm = SessionId { hi: 1, lo: 1 };
        let gated = SessionId { hi: 2, lo: 2 };
        let distilling = SessionId { hi: 3, lo: 3 };
        let rows = BTreeMap::from([
            (warm, row(Phase::Warmup)),
            (gated, row(Phase::Gating)),
            (distilling, row(Phase::Distilling)),
        ]);
        let t = table(&rows, &BTreeMap::new(), 1.0);
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].ends_with("phase"), "{t}");
        let last = |id: SessionId| {
            let l = lines
                .iter()
                .find(|l| l.starts_with(&id.to_string()))
                .unwrap();
            l.split_whitespace().last().unwrap().to_string()
        };
        assert_eq!(last(warm), "warmup");
        assert_eq!(last(gated), "gating");
        assert_eq!(last(distilling), "distilling");
    }

    #[test]
    fn totals_split_the_slow_decisions_by_trigger() {
        let c = SessionCounters {
            slow: 10,
            slow_disagreement: 3,
            slow_surprise: 6,
            ..SessionCounters::default()
        };
        assert_eq!(total_triggers(&c), [1, 3, 6, 0]);
        assert_eq!(fired(total_triggers(&c)), "S 60%");
    }

    #[test]
    fn checkpoint_failures_show_their_count_and_whether_the_last_write_failed() {
        let mut c = SessionCounters::default();
        assert_eq!(checkpoint_health(&c), "0");
        c.checkpoint_failures = 3;
        c.checkpoint_failing = 1;
        assert_eq!(checkpoint_health(&c), "3!");
        c.checkpoint_failing = 0;
        assert_eq!(checkpoint_health(&c), "3");
    }
}
