//! `rsca demo`: a daemon plus N built-in CartPole clients, threads of one process that talk only
//! through iceoryx2 shared memory, under a step change of one physical knob.
//!
//! Each client first warms its session up as fast as it can at nominal physics: `--warmup`
//! transitions with the L-layer, the ensemble's fit on the daemon's trainer thread and, under
//! nominal calibration, the calibration window (`--calibration-steps` decisions in which the
//! L-layer keeps acting while τ's reference is measured). Then the clients meet at a start
//! line, and the paced run has three phases of equal wall-clock length, the same instants for
//! every client: *nominal*, *shifted* (the knob of `--shift KNOB=MULTIPLIER` set with
//! `Env::set_knob` at the boundary) and *back* (the knob at 1 again). Every paced decision is
//! a gated one. Per client and in total, per phase: the Slow-Mode share, mean α and the number
//! of gated decisions; then the warm-up (decisions, seconds), latency and deadline misses.
//! `--json` prints the same as one JSON object.

use anyhow::{Result, bail};
use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::error::ErrorKind;
use clap::{Arg, Args, Command};
use hdrhistogram::Histogram;
use rsca_core::agent::AgentConfig;
use rsca_core::gate::{GateConfig, GateKind};
use rsca_core::uncertainty::{Calibration, Signal};
use rsca_daemon::config::DaemonConfig;
use rsca_ipc::canary::Canary;
use rsca_ipc::{Limits, WaitStrategy};
use serde_json::{Value, json};

use crate::serve::{
    ClientPlan, ClientResult, HostedDaemon, Phase, PhaseTally, Schedule, Shift, canary_json,
    cartpole_spec, run_clients_beside,
};

/// The shift `rsca demo` shows unless `--shift` says otherwise: gravity ×10 (9.8 → 98 m/s²),
/// one that hurts the demo's L-layer (its return falls from 500 to about 100). The paper's
/// 9.8 → 15 does not: near θ = 0 gravity enters CartPole's transition through sin θ, the
/// change of Δs at the visited states is below the model's own error (`rsca experiment
/// detection`: oracle 0.0008 vs model error 0.0026), and the L-layer rides it out, so no
/// signal can see it and none needs to. Change this line to change the demo's default.
pub const DEFAULT_SHIFT: &str = "gravity=10";

#[derive(Args)]
pub struct DemoArgs {
    /// Simulator clients, each in its own thread with its own CartPole.
    #[arg(long, default_value_t = 4)]
    clients: usize,
    /// How long the paced run lasts (three equal phases: nominal, shifted, back), after the
    /// warm-up.
    #[arg(long, default_value_t = 20.0)]
    seconds: f64,
    /// Control rate per client (0 = as fast as possible).
    #[arg(long, default_value_t = 100.0)]
    rate: f64,
    /// Transitions each session collects before its ensemble is first fitted (as fast as the
    /// client can, before the paced run); 1000, the daemon's default. The fit is the nominal
    /// model the surprise is measured against: on 500 transitions (one L-layer episode) one
    /// client of four read a nominal episode as a change (Slow Mode 33 % of its nominal phase).
    #[arg(long, default_value_t = 1000)]
    warmup: u32,
    /// Under `--calibration nominal`: decisions after the fit in which the L-layer keeps
    /// acting while τ's reference is measured (also before the paced run); 0 = the fit's
    /// validation split is the reference.
    #[arg(long, default_value_t = default_calibration_steps())]
    calibration_steps: u32,
    /// The change held through the middle third: a CartPole knob (gravity, force, pole_length,
    /// pole_mass, cart_mass) and the multiplier of its nominal value.
    #[arg(long, value_name = "KNOB=MULTIPLIER", default_value = DEFAULT_SHIFT, value_parser = Shift::parse)]
    shift: Shift,
    /// Per-step deadline in µs (default: half the control period).
    #[arg(long)]
    deadline_us: Option<u32>,
    /// Gate: rsca, always-slow, always-fast.
    #[arg(long, default_value = "rsca")]
    gate: String,
    /// The signal the gate reads.
    #[arg(long, default_value = GateConfig::default().signal.name(), value_parser = Named::<Signal>::new())]
    signal: Signal,
    /// How the signal is scaled before it meets τ.
    #[arg(long, default_value = GateConfig::default().calibration.name(), value_parser = Named::<Calibration>::new())]
    calibration: Calibration,
    /// Reference quantile q ∈ (0, 1) of `nominal` calibration.
    #[arg(long, default_value_t = GateConfig::default().quantile, value_parser = parse_quantile)]
    quantile: f64,
    /// Mode selection from α: sample (Alg. 1) or threshold (α ≥ 0.5) [default: the project
    /// default's].
    #[arg(long, value_enum)]
    selection: Option<crate::gate_args::SelectionArg>,
    /// Start each episode's gate afresh (α = 0, S at its nominal median): true or false.
    #[arg(long, value_name = "BOOL", default_value_t = GateConfig::default().episode_probe, action = clap::ArgAction::Set)]
    episode_probe: bool,
    /// Print one JSON object on stdout instead of the tables (the banner goes to stderr).
    #[arg(long)]
    json: bool,
    /// Service instance (default: a fresh one for this run).
    #[arg(long)]
    instance: Option<String>,
    /// Run no control clients (by default each gated client has one beside it: the same
    /// L-layer alone, always Fast Mode, on the same seeds, shift and clock).
    #[arg(long)]
    no_control: bool,
}

/// `AgentConfig::default()`'s calibration window, as the spec carries it.
fn default_calibration_steps() -> u32 {
    u32::try_from(AgentConfig::default().calibration_steps).unwrap_or(u32::MAX)
}

/// A gate enum with `ALL`, `name` and `from_name` (the gate's [`Signal`] and [`Calibration`]).
trait NamedEnum: Copy + Send + Sync + 'static {
    fn all() -> &'static [Self];
    fn name(self) -> &'static str;
    fn from_name(name: &str) -> Option<Self>;
}

impl NamedEnum for Signal {
    fn all() -> &'static [Self] {
        &Signal::ALL
    }
    fn name(self) -> &'static str {
        Signal::name(self)
    }
    fn from_name(name: &str) -> Option<Self> {
        Signal::from_name(name)
    }
}

impl NamedEnum for Calibration {
    fn all() -> &'static [Self] {
        &Calibration::ALL
    }
    fn name(self) -> &'static str {
        Calibration::name(self)
    }
    fn from_name(name: &str) -> Option<Self> {
        Calibration::from_name(name)
    }
}

/// clap's parser for a [`NamedEnum`]: the allowed names in `--help` and in the error.
#[derive(Clone)]
struct Named<T>(std::marker::PhantomData<T>);

impl<T: NamedEnum> Named<T> {
    fn new() -> Self {
        Named(std::marker::PhantomData)
    }
    fn names() -> impl Iterator<Item = &'static str> {
        T::all().iter().map(|t| t.name())
    }
}

impl<T: NamedEnum> TypedValueParser for Named<T> {
    type Value = T;

    fn parse_ref(
        &self,
        cmd: &Command,
        arg: Option<&Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<T, clap::Error> {
        let name = PossibleValuesParser::new(Self::names()).parse_ref(cmd, arg, value)?;
        T::from_name(&name).ok_or_else(|| clap::Error::new(ErrorKind::InvalidValue).with_cmd(cmd))
    }

    fn possible_values(&self) -> Option<Box<dyn Iterator<Item = PossibleValue> + '_>> {
        Some(Box::new(Self::names().map(PossibleValue::new)))
    }
}

/// `--quantile`: checked by `GateConfig::validate`, so the CLI and the daemon agree.
fn parse_quantile(s: &str) -> Result<f64, String> {
    let q: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    let g = GateConfig {
        quantile: q,
        ..GateConfig::default()
    };
    g.validate().map_err(|e| e.to_string())?;
    Ok(q)
}

fn gate_kind(name: &str) -> Result<GateKind> {
    Ok(match name {
        "rsca" => GateKind::Rsca,
        "always-slow" => GateKind::AlwaysSlow,
        "always-fast" => GateKind::AlwaysFast,
        other => bail!("unknown --gate {other:?} (rsca, always-slow, always-fast)"),
    })
}

fn phase_json(t: &PhaseTally) -> Value {
    json!({
        "slow_share": t.slow_share(),
        "mean_alpha": t.mean_alpha(),
        "steps": t.steps,
        "return": t.mean_return(),
        "episodes": t.episodes,
    })
}

/// `{"nominal": {slow_share, mean_alpha, steps, return, episodes}, "shifted": …, "back": …}`
/// (`return`: mean per episode that ended in the phase, null without one).
pub(crate) fn phases_json(p: &[PhaseTally; 3]) -> Value {
    let mut m = serde_json::Map::new();
    for ph in Phase::ALL {
        m.insert(ph.name().into(), phase_json(&p[ph as usize]));
    }
    Value::Object(m)
}

/// The clients' phase tallies added up.
pub(crate) fn total_phases(results: &[ClientResult]) -> [PhaseTally; 3] {
    let mut t = [PhaseTally::default(); 3];
    for r in results {
        for (all, p) in t.iter_mut().zip(&r.phases) {
            all.add(p);
        }
    }
    t
}

fn q(h: &Option<Histogram<u64>>, p: f64) -> u64 {
    h.as_ref().map_or(0, |h| h.value_at_quantile(p))
}

/// `12.3` or `-` for a phase without gated decisions.
fn pct(x: Option<f64>) -> String {
    x.map_or("-".into(), |x| format!("{:.1}", 100.0 * x))
}

fn alpha(x: Option<f64>) -> String {
    x.map_or("-".into(), |x| format!("{x:.3}"))
}

fn print_tables(results: &[ClientResult], bounds: [f64; 4]) {
    let span = |i: usize| format!("{:.1}–{:.1} s", bounds[i], bounds[i + 1]);
    println!("\nthe gate per phase (gated steps, Slow-Mode share, mean α)");
    let mut head = format!("{:>6}", "");
    for (i, ph) in Phase::ALL.into_iter().enumerate() {
        head += &format!("   {:<22}", format!("{} {}", ph.name(), span(i)));
    }
    println!("{}", head.trim_end());
    print!("{:>6}", "client");
    for _ in Phase::ALL {
        print!("   {:>6} {:>6} {:>8}", "steps", "slow%", "mean α");
    }
    println!();
    let row = |label: &str, p: &[PhaseTally; 3]| {
        print!("{label:>6}");
        for t in p {
            print!(
                "   {:>6} {:>6} {:>8}",
                t.steps,
                pct(t.slow_share()),
                alpha(t.mean_alpha())
            );
        }
        println!();
    };
    for (i, r) in results.iter().enumerate() {
        row(&i.to_string(), &r.phases);
    }
    row("total", &total_phases(results));

    println!(
        "\n{:>6} {:>9} {:>7} {:>9} {:>9} {:>9} {:>9} {:>7} {:>6} {:>8} {:>8}",
        "client",
        "decisions",
        "warm-up",
        "warm-up s",
        "rtt p50µs",
        "rtt p99µs",
        "rtt max",
        "misses",
        "late",
        "episodes",
        "ret/ep"
    );
    for (i, r) in results.iter().enumerate() {
        println!(
            "{:>6} {:>9} {:>7} {:>9.2} {:>9} {:>9} {:>9} {:>7} {:>6} {:>8} {:>8.1}",
            i,
            r.steps,
            r.warmup_steps,
            r.warmup_s,
            q(&r.rtt, 0.5),
            q(&r.rtt, 0.99),
            r.rtt.as_ref().map_or(0, |h| h.max()),
            r.misses,
            r.late_ticks,
            r.episodes,
            r.returns / r.episodes.max(1) as f64
        );
        if let Some(e) = &r.error {
            println!("       client {i} error: {e}");
        }
    }
}

/// rsca's return per episode beside the policy alone's, per phase.
fn print_returns(results: &[ClientResult], control: &[ClientResult], bounds: [f64; 4]) {
    let ret = |x: Option<f64>| x.map_or("-".into(), |x| format!("{x:.1}"));
    println!("\nreturn per episode that ended in the phase: rsca vs the same L-layer alone");
    print!("{:>6}", "client");
    for (i, ph) in Phase::ALL.into_iter().enumerate() {
        let head = format!("{} {:.0}–{:.0} s", ph.name(), bounds[i], bounds[i + 1]);
        print!("   {head:>20}");
    }
    println!();
    let row = |label: &str, a: &[PhaseTally; 3], b: &[PhaseTally; 3]| {
        print!("{label:>6}");
        for (x, y) in a.iter().zip(b) {
            let cell = format!("{} vs {}", ret(x.mean_return()), ret(y.mean_return()));
            print!("   {cell:>20}");
        }
        println!();
    };
    for (i, (r, c)) in results.iter().zip(control).enumerate() {
        row(&i.to_string(), &r.phases, &c.phases);
    }
    row("total", &total_phases(results), &total_phases(control));
}

fn client_json(i: usize, r: &ClientResult) -> Value {
    json!({
        "client": i,
        "phases": phases_json(&r.phases),
        "decisions": r.steps,
        "warmup_decisions": r.warmup_steps,
        "warmup_s": r.warmup_s,
        "rtt_p50_us": q(&r.rtt, 0.5),
        "rtt_p99_us": q(&r.rtt, 0.99),
        "rtt_max_us": r.rtt.as_ref().map_or(0, |h| h.max()),
        "daemon_step_p99_us": q(&r.server, 0.99),
        "deadline_misses": r.misses,
        "late_ticks": r.late_ticks,
        "episodes": r.episodes,
        "mean_return": r.returns / r.episodes.max(1) as f64,
        "error": r.error,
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
    if a.warmup == 0 {
        bail!("--warmup must be >= 1: a session's ensemble is fitted on its own data");
    }
    let gate = GateConfig {
        kind: gate_kind(&a.gate)?,
        signal: a.signal,
        calibration: a.calibration,
        quantile: a.quantile,
        selection: a
            .selection
            .map_or(GateConfig::default().selection, Into::into),
        episode_probe: a.episode_probe,
        ..GateConfig::default()
    };
    gate.validate()?;
    let instance = a
        .instance
        .clone()
        .unwrap_or_else(|| format!("demo-{}", std::process::id()));
    let config = DaemonConfig {
        instance: instance.clone(),
        ..DaemonConfig::default()
    };
    let third = a.seconds / 3.0;
    let bounds = [0.0, third, 2.0 * third, a.seconds];
    let plan = ClientPlan {
        rate: a.rate,
        seconds: a.seconds,
        warmup: a.warmup,
        calibration_steps: a.calibration_steps,
        warm_up_first: true,
        shift: a.shift,
        schedule: Schedule::Phases,
        deadline_us: a
            .deadline_us
            .or_else(|| (a.rate > 0.0).then(|| (0.5e6 / a.rate) as u32)),
        gate: gate.clone(),
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        stagger: true,
    };
    // Every client's spec, checked before the daemon starts: a bad flag is one clear error,
    // not N failed clients.
    cartpole_spec(0, &plan)
        .validate(&Limits::default())
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let window = if gate.calibration == Calibration::Nominal && a.calibration_steps > 0 {
        format!(
            ", then a calibration window of {} decisions",
            a.calibration_steps
        )
    } else {
        String::new()
    };
    let banner = format!(
        "rsca demo: daemon on instance {instance:?}; {} CartPole clients; each warms up first \
         as fast as it can ({} transitions and the fit{window}); then {} s at {} Hz with the \
         shift {} held from {:.1} s to {:.1} s; gate {} (signal {}, calibration {}, q {}, selection {}, episode probe {})",
        a.clients,
        a.warmup,
        a.seconds,
        a.rate,
        a.shift.describe(),
        bounds[1],
        bounds[2],
        a.gate,
        gate.signal.name(),
        gate.calibration.name(),
        gate.quantile,
        match gate.selection {
            rsca_core::gate::Selection::Sample => "sample",
            rsca_core::gate::Selection::Threshold => "threshold",
        },
        if gate.episode_probe { "on" } else { "off" },
    );
    if a.json {
        eprintln!("{banner}");
    } else {
        println!("{banner}");
    }
    // The control: the same L-layer alone (always Fast Mode), beside each gated client on its
    // seeds, shift and clock; it costs the daemon microseconds a step.
    let control_plan = ClientPlan {
        gate: GateConfig {
            kind: GateKind::AlwaysFast,
            ..gate.clone()
        },
        ..plan.clone()
    };
    let control_plan = (!a.no_control && gate.kind != GateKind::AlwaysFast).then_some(control_plan);
    let daemon = HostedDaemon::start(config)?;
    let canary = Canary::start()?;
    let (results, control) = run_clients_beside(&instance, a.clients, &plan, control_plan.as_ref());
    let log = canary.stop();
    let who = log.attribute(results.iter().flat_map(|r| r.lapses.iter().copied()));
    let report = daemon.stop()?;
    let failed = results
        .iter()
        .chain(&control)
        .filter(|r| r.error.is_some())
        .count();
    if a.json {
        let total = total_phases(&results);
        let v = json!({
            "instance": instance,
            "seconds": a.seconds,
            "rate": a.rate,
            "warmup": a.warmup,
            "calibration_steps": a.calibration_steps,
            "shift": {
                "knob": a.shift.knob.name,
                "parameter": a.shift.knob.parameter,
                "multiplier": a.shift.multiplier,
                "nominal": a.shift.knob.nominal,
                "shifted": a.shift.shifted_value(),
                "unit": a.shift.knob.unit,
                "from_s": bounds[1],
                "until_s": bounds[2],
            },
            "gate": {
                "kind": gate.kind,
                "signal": gate.signal,
                "calibration": gate.calibration,
                "quantile": gate.quantile,
                "beta": gate.beta,
                "tau": gate.tau,
                "k": gate.k,
                "selection": gate.selection,
                "episode_probe": gate.episode_probe,
            },
            "clients": results.iter().enumerate().map(|(i, r)| client_json(i, r)).collect::<Vec<_>>(),
            "total": {
                "phases": phases_json(&total),
                "decisions": results.iter().map(|r| r.steps).sum::<u64>(),
                "warmup_decisions": results.iter().map(|r| r.warmup_steps).sum::<u64>(),
                "warmup_s_max": results.iter().map(|r| r.warmup_s).fold(0.0, f64::max),
                "deadline_misses": results.iter().map(|r| r.misses).sum::<u64>(),
                "host_misses": who.host,
                "rsca_misses": who.rsca,
            },
            "control": if control.is_empty() {
                Value::Null
            } else {
                let t = total_phases(&control);
                let mut m = serde_json::Map::new();
                for ph in Phase::ALL {
                    let p = &t[ph as usize];
                    m.insert(ph.name().into(), json!({"return": p.mean_return(), "episodes": p.episodes}));
                }
                m.insert("gate".into(), json!("always_fast"));
                m.insert("clients".into(), json!(control.iter().enumerate().map(|(i, r)| client_json(i, r)).collect::<Vec<_>>()));
                Value::Object(m)
            },
            "canary": canary_json(&log),
            "daemon": {
                "sessions": report.accepted,
                "decisions": report.decisions,
                "deadline_misses": report.deadline_misses,
                "clients_lost": report.dead_clients,
            },
        });
        println!("{v}");
    } else {
        print_tables(&results, bounds);
        if !control.is_empty() {
            print_returns(&results, &control, bounds);
        }
        println!(
            "\ndaemon: {} sessions, {} decisions, {} deadline misses, {} clients lost",
            report.accepted, report.decisions, report.deadline_misses, report.dead_clients
        );
        println!(
            "lapses (missed deadlines or replies later than the period): {} rsca's, {} the host's \
             (stall canary: {} oversleeps ≥ 5 ms, max {} µs)",
            who.rsca,
            who.host,
            log.stall_count,
            log.max_oversleep.as_micros()
        );
    }
    if failed > 0 {
        bail!("{failed} client(s) failed");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn the_default_shift_parses() {
        let s = Shift::parse(DEFAULT_SHIFT).unwrap();
        assert!(s.multiplier > 0.0);
        assert_eq!(
            Shift::parse("gravity=1.5306").unwrap().describe(),
            "gravity ×1.5306 (9.8 → 15 m/s²)"
        );
        assert_eq!(
            Shift::parse("pole_length=1.3").unwrap().describe(),
            "pole_length ×1.3 (0.5 → 0.65 m)"
        );
    }

    #[test]
    fn shifts_are_checked_by_the_env() {
        let s = Shift::parse("force=2").unwrap();
        assert_eq!(s.knob.name, "force");
        assert_eq!(s.shifted_value(), 20.0);
        let e = Shift::parse("wind=2").unwrap_err();
        assert!(
            e.contains("unknown knob") && e.contains("pole_length"),
            "{e}"
        );
        for bad in ["gravity=0", "gravity=-1", "gravity=nan", "gravity=inf"] {
            let e = Shift::parse(bad).unwrap_err();
            assert!(e.contains("multiplier"), "{bad}: {e}");
        }
        assert!(
            Shift::parse("gravity=x")
                .unwrap_err()
                .contains("bad multiplier")
        );
        assert!(
            Shift::parse("gravity")
                .unwrap_err()
                .contains("KNOB=MULTIPLIER")
        );
    }

    #[test]
    fn phases_are_thirds_of_the_wall_clock() {
        let t = Duration::from_secs(9);
        let at = |s: f64| Phase::at(Duration::from_secs_f64(s), t);
        assert_eq!(at(0.0), Phase::Nominal);
        assert_eq!(at(2.99), Phase::Nominal);
        assert_eq!(at(3.0), Phase::Shifted);
        assert_eq!(at(5.99), Phase::Shifted);
        assert_eq!(at(6.0), Phase::Back);
        assert_eq!(at(100.0), Phase::Back);
    }

    #[test]
    fn quantile_is_checked_by_the_gate() {
        assert_eq!(parse_quantile("0.9"), Ok(0.9));
        assert!(parse_quantile("1").unwrap_err().contains("quantile"));
        assert!(parse_quantile("x").is_err());
    }
}
