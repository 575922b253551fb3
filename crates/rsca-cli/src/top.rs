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
//!
//! `iters` is the planner's work against its budget: the interval's mean CEM iterations per
//! plan / the session's iteration cap (with a time budget, the anytime `max_iterations`, at
//! least I; without one, exactly I), e.g. `3.0/3` or `5.2/12`; `-` before the slash when
//! nothing planned in the interval. `cut%` is the share of the interval's plans that the time
//! budget cut below I. `prior` says whether the planner rolls the L-layer π_L through the
//! learned model (its policy-prior rows and its tail): `yes` for the L-layers that act on
//! many rows (linear, ONNX, distilled); `no` for a client-side L-layer (`l_layer =
//! "client"`): π_L runs in the client's process on real states only, so the planner cannot
//! roll it through the model and plans without prior and tail (the session's log says so at
//! its first plan); a `distill` session also shows `no` until its L-layer is distilled.
//! `off`: the spec's planner asks for neither (`policy_prior = 0`, `tail = 0`, Alg. 2). `?`:
//! no counters record of the session yet.
//!
//! `drift` counts the session's calibration windows in which the world moved (rsca-core's
//! `window_drift`): such a window's reference was measured on the side of the change point the
//! world stayed nominal on, and the daemon's log names the change point. `-` for none, `?`
//! without a counters record.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Result, bail};
use clap::Args;
use hdrhistogram::Histogram;
use rsca_core::agent::Phase;
use rsca_ipc::protocol::{
    MODE_SLOW, PRIOR_NO, PRIOR_OFF, PRIOR_YES, TRIGGER_CUSUM, TRIGGER_DISAGREEMENT,
    TRIGGER_ENTROPY, TRIGGER_NONE, TRIGGER_SURPRISE, act_phase,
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
    slow_by_trigger: [u64; 5],
    alpha: f64,
    u: f64,
    surprise: f64,
    signal: f64,
    misses: u64,
    /// Decisions for which CEM ran, their iterations, and those the time budget cut below I.
    plans: u64,
    plan_iterations: u64,
    plans_cut: u64,
    last_step: u64,
    difficulty: f32,
    /// The latest record's phase (warmup, distilling, calibrating, gating).
    phase: Phase,
    lat: Option<Histogram<u64>>,
}

impl Row {
    fn new() -> Self {
        Row {
            steps: 0,
            slow: 0,
            slow_by_trigger: [0; 5],
            alpha: 0.0,
            u: 0.0,
            surprise: 0.0,
            signal: 0.0,
            misses: 0,
            plans: 0,
            plan_iterations: 0,
            plans_cut: 0,
            last_step: 0,
            difficulty: f32::NAN,
            phase: Phase::Warmup,
            lat: Histogram::new_with_bounds(1, 60_000_000, 3).ok(),
        }
    }

    /// Adds one telemetry record.
    fn add(&mut self, r: &TelemetryRecord) {
        self.steps += 1;
        if r.mode == MODE_SLOW {
            self.slow += 1;
            let code = if r.trigger <= TRIGGER_CUSUM {
                r.trigger
            } else {
                TRIGGER_NONE
            };
            self.slow_by_trigger[code as usize] += 1;
        }
        if r.plan_iterations > 0 {
            self.plans += 1;
            self.plan_iterations += u64::from(r.plan_iterations);
            // A plan flagged as a deadline miss stopped below I (rsca-core's step_within).
            self.plans_cut += u64::from(r.deadline_missed != 0);
        }
        self.alpha += r.alpha;
        self.u += r.uncertainty;
        self.surprise += r.surprise;
        self.signal += r.signal;
        self.misses += u64::from(r.deadline_missed);
        self.last_step = r.step;
        self.difficulty = r.difficulty;
        self.phase = act_phase(r.flags);
        if let Some(h) = self.lat.as_mut() {
            let _ = h.record((r.latency_us as u64).max(1));
        }
    }
}

/// The `iters` cell: mean iterations per plan over the interval / the session's iteration
/// cap (`-` without plans, `?` without a counters record).
fn iters(plans: u64, iterations: u64, cap: Option<u32>) -> String {
    let mean = if plans == 0 {
        "-".to_string()
    } else {
        format!("{:.1}", iterations as f64 / plans as f64)
    };
    match cap {
        Some(c) => format!("{mean}/{c}"),
        None => format!("{mean}/?"),
    }
}

/// The `cut%` cell: the share of the interval's plans the time budget cut short.
fn cut(plans: u64, cut: u64) -> String {
    if plans == 0 {
        "-".into()
    } else {
        format!("{:.0}%", 100.0 * cut as f64 / plans as f64)
    }
}

/// The `prior` cell from the session's counters (see the module doc).
fn prior(c: Option<&SessionCounters>) -> &'static str {
    match c.map(|c| c.prior) {
        Some(PRIOR_YES) => "yes",
        Some(PRIOR_NO) => "no",
        Some(PRIOR_OFF) => "off",
        Some(_) | None => "?",
    }
}

/// The `drift` cell from the session's counters (see the module doc).
fn drift(c: Option<&SessionCounters>) -> String {
    match c.map(|c| c.calibration_drifts) {
        None => "?".into(),
        Some(0) => "-".into(),
        Some(n) => n.to_string(),
    }
}

/// The `phase` cell: where the session is in its life, from its latest record's flags.
fn phase(p: Phase) -> &'static str {
    p.name()
}

/// The `fired` cell from Slow-Mode decisions per trigger code: the most frequent trigger and
/// its share (ties go to the lower code), or `-` when there were none.
fn fired(slow_by_trigger: [u64; 5]) -> String {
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
        TRIGGER_CUSUM => "C",
        _ => "?",
    };
    format!("{letter} {:.0}%", 100.0 * n as f64 / total as f64)
}

/// A session's totals as trigger counts (the Slow-Mode decisions neither signal set are
/// counted as none).
fn total_triggers(c: &SessionCounters) -> [u64; 5] {
    let mut t = [0u64; 5];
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
        "{:<34} {:>8} {:>7} {:>7} {:>9} {:>9} {:>9} {:>7} {:>7} {:>5} {:>9} {:>9} {:>7} {:>8} {:>6} {:>9} {:>7} {:>6} {:>6} {:>6} {:>9} {:>5} {:>5} {:>7}\n",
        "session",
        "steps/s",
        "slow%",
        "mean α",
        "mean U",
        "mean S",
        "mean x",
        "fired",
        "iters",
        "cut%",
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
        "drift",
        "prior",
        "phase"
    );
    for (id, r) in rows {
        let n = r.steps.max(1) as f64;
        let q = |p| r.lat.as_ref().map_or(0, |h| h.value_at_quantile(p));
        let latest = totals.get(id);
        let t = latest.copied().unwrap_or_default();
        s += &format!(
            "{:<34} {:>8.0} {:>7.1} {:>7.3} {:>9.2e} {:>9.2e} {:>9.2e} {:>7} {:>7} {:>5} {:>9} {:>9} {:>7} {:>8} {:>6.2} {:>9} {:>7} {:>6} {:>6} {:>6} {:>9} {:>5} {:>5} {:>7}\n",
            id.to_string(),
            r.steps as f64 / secs,
            100.0 * r.slow as f64 / n,
            r.alpha / n,
            r.u / n,
            r.surprise / n,
            r.signal / n,
            fired(r.slow_by_trigger),
            iters(r.plans, r.plan_iterations, latest.map(|c| c.iteration_cap)),
            cut(r.plans, r.plans_cut),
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
            drift(latest),
            prior(latest),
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
                rows.entry(r.session_id()).or_insert_with(Row::new).add(r);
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
        assert_eq!(fired([0, 0, 0, 0, 0]), "-");
        assert_eq!(fired([0, 8, 92, 0, 0]), "S 92%");
        assert_eq!(fired([0, 92, 8, 0, 0]), "D 92%");
        assert_eq!(fired([0, 0, 5, 0, 0]), "S 100%");
        assert_eq!(fired([0, 0, 0, 3, 0]), "H 100%");
        assert_eq!(fired([0, 0, 0, 0, 2]), "C 100%");
        // A tie goes to disagreement (the lower code).
        assert_eq!(fired([0, 5, 5, 0, 0]), "D 50%");
    }

    #[test]
    fn phase_says_where_the_session_is_in_its_life() {
        let row = |phase| Row {
            steps: 10,
            last_step: 10,
            difficulty: 9.8,
            phase,
            lat: None,
            ..Row::new()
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
    fn iters_cut_and_prior_show_the_planner_s_work_against_its_budget() {
        let rec = |plan_iterations, deadline_missed| TelemetryRecord {
            session_hi: 7,
            mode: if plan_iterations > 0 { MODE_SLOW } else { 0 },
            plan_iterations,
            deadline_missed,
            ..TelemetryRecord::default()
        };
        // An anytime session (cap 12, I = 3) over one interval: five plans, one of them cut to
        // 2 iterations by the budget, and one Fast-Mode decision.
        let mut r = Row::new();
        for (it, miss) in [(12, 0), (6, 0), (2, 1), (4, 0), (2, 0), (0, 0)] {
            r.add(&rec(it, miss));
        }
        assert_eq!(
            (r.steps, r.plans, r.plan_iterations, r.plans_cut),
            (6, 5, 26, 1)
        );
        assert_eq!(iters(r.plans, r.plan_iterations, Some(12)), "5.2/12");
        assert_eq!(cut(r.plans, r.plans_cut), "20%");
        assert_eq!(iters(4, 12, Some(3)), "3.0/3");
        assert_eq!(iters(0, 0, Some(3)), "-/3");
        assert_eq!(iters(2, 6, None), "3.0/?");
        assert_eq!(cut(0, 0), "-");
        let c = |prior| SessionCounters {
            prior,
            ..SessionCounters::default()
        };
        assert_eq!(prior(Some(&c(PRIOR_YES))), "yes");
        assert_eq!(prior(Some(&c(PRIOR_NO))), "no");
        assert_eq!(prior(Some(&c(PRIOR_OFF))), "off");
        assert_eq!(prior(Some(&c(9))), "?");
        assert_eq!(prior(None), "?");

        // The table: a client-L-layer session with its counters, and one without any yet.
        let client = SessionId { hi: 7, lo: 0 };
        let other = SessionId { hi: 8, lo: 0 };
        let mut o = Row::new();
        o.add(&TelemetryRecord {
            session_hi: 8,
            ..rec(3, 0)
        });
        let totals = BTreeMap::from([(
            client,
            SessionCounters {
                session_hi: 7,
                iteration_cap: 12,
                prior: PRIOR_NO,
                calibration_drifts: 1,
                ..SessionCounters::default()
            },
        )]);
        let t = table(&BTreeMap::from([(client, r), (other, o)]), &totals, 1.0);
        let lines: Vec<&str> = t.lines().collect();
        let header: Vec<&str> = lines[0].split_whitespace().collect();
        assert!(
            lines[0].contains(" fired   iters  cut% "),
            "iters and cut% follow fired: {t}"
        );
        assert_eq!(
            header[header.len() - 3..],
            ["drift", "prior", "phase"],
            "{t}"
        );
        let cells = |id: SessionId| -> Vec<String> {
            let l = lines
                .iter()
                .find(|l| l.starts_with(&id.to_string()))
                .unwrap();
            l.split_whitespace().map(str::to_string).collect()
        };
        // session, steps/s, slow%, mean α, mean U, mean S, mean x, fired (2 tokens), iters, cut%…
        let a = cells(client);
        assert_eq!((a[9].as_str(), a[10].as_str()), ("5.2/12", "20%"), "{t}");
        assert_eq!(a[a.len() - 2], "no", "{t}");
        assert_eq!(a[a.len() - 3], "1", "one window the world moved in: {t}");
        let b = cells(other);
        assert_eq!((b[9].as_str(), b[10].as_str()), ("3.0/?", "0%"), "{t}");
        assert_eq!(b[b.len() - 2], "?", "{t}");
        assert_eq!(b[b.len() - 3], "?", "{t}");
        assert_eq!(drift(Some(&SessionCounters::default())), "-");
        // The width stays that of one wide terminal line.
        assert!(lines.iter().all(|l| l.chars().count() <= 240), "{t}");
    }

    #[test]
    fn totals_split_the_slow_decisions_by_trigger() {
        let c = SessionCounters {
            slow: 10,
            slow_disagreement: 3,
            slow_surprise: 6,
            ..SessionCounters::default()
        };
        assert_eq!(total_triggers(&c), [1, 3, 6, 0, 0]);
        assert_eq!(fired(total_triggers(&c)), "S 60%");
        // A CUSUM session's telemetry names its trigger.
        assert_eq!(fired([1, 0, 0, 0, 3]), "C 75%");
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
