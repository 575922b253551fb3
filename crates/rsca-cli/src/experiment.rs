//! `rsca experiment NAME|all|report`: the paper's protocols (SPEC §6) on the built-in
//! environments, and the report that sets them beside the paper's claims (SPEC §7).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use rsca_lab::adaptation::AdaptationOptions;
use rsca_lab::config::{LabLifecycle, PlanModel};
use rsca_lab::detection::{self, DetectionOptions};
use rsca_lab::experiment::{self, ExperimentOptions, ExperimentOutput, Protocol};
use rsca_lab::report::{self, Configuration, ReportColumn, ReportOptions};
use rsca_lab::sweep::Shared;

use crate::{Bar, pm};

#[derive(Args)]
pub struct ExperimentArgs {
    /// A protocol (hysteresis, noise, boundary, frozen, buffer, tau, baselines, nonstationary,
    /// adaptive), `all` of them, `detection` (does the gate notice a change of the physics:
    /// every env and knob, every signal × calibration), `adaptation` (does an old session
    /// learn a change as fast as a fresh one), or `report` (docs/REPORT.md from the results).
    name: String,
    /// Seeds per variant (default 10; 2 with --quick).
    #[arg(long)]
    seeds: Option<usize>,
    /// Test-sized runs: 5 levels, 1 short episode per level, small pre-training.
    #[arg(long)]
    quick: bool,
    /// Results directory of the protocols (default `results`); for `report`, the report file
    /// (default `docs/REPORT.md`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// `report` only: the results directory to read (default `results`): a one-column report.
    #[arg(long)]
    results: Option<PathBuf>,
    /// `report` only, instead of --results and repeatable: a configuration's label and results
    /// root (`rsca experiment all --out DIR`), one column each in the order given, e.g.
    /// `--column paper=results/paper --column default=results/default`. With two or more,
    /// --assets copies each one's files to `<assets>/<LABEL>/`.
    #[arg(long, value_name = "LABEL=DIR")]
    column: Vec<String>,
    /// `report` only: copy the figures and configs the report links into this directory and
    /// link there (e.g. `docs/report`), so the report can be committed without the results.
    #[arg(long)]
    pub assets: Option<PathBuf>,
    /// `report` only: the deviations list to include (default `docs/deviations.md`).
    #[arg(long)]
    deviations: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// The protocols' gate input (signal, calibration, q; `--paper-gate` for the paper's).
    #[command(flatten)]
    gate_input: crate::gate_args::GateInputArgs,
    /// Mode selection from α for every protocol's RSCA gate.
    #[arg(long, value_enum)]
    selection: Option<crate::gate_args::SelectionArg>,
    /// Run the protocols on a Ray cluster instead of here: hands the command to the Python
    /// driver `python -m rsca.ray` (`pip install 'rsca[ray]'`; README "Many machines"), which
    /// writes the same files. ADDRESS: `auto` (the running cluster), `ray://HOST:10001`, or
    /// `local` (start Ray here). The interpreter is `$RSCA_PYTHON`, else `python3`; --threads
    /// becomes each unit's CPUs.
    #[arg(long, value_name = "ADDRESS")]
    ray: Option<String>,
    /// How the agents begin: `pretrained` (the paper's App. C.7: a 50,000-transition fit, the
    /// distilled L-layer, the nominal model and reference of pre-training) or `daemon` (what a
    /// session of `rsca serve` lives through: a 1,000-transition warm-up fit, the 5,000-decision
    /// calibration window and online updates, inline and deterministic, with pre-training's
    /// L-layer as the user's policy).
    #[arg(long, value_enum, default_value = "pretrained")]
    lifecycle: LifecycleArg,
    /// The pre-trained model the agents plan on: `random` (App. C.7's random-policy fit) or
    /// `nominal` (the fit on random plus L-layer data that S is measured against).
    #[arg(long, value_enum, default_value = "random")]
    plan_model: PlanModelArg,
    /// The project planner's horizon H (the paper's planner keeps Alg. 2's 10).
    #[arg(long)]
    horizon: Option<usize>,
    /// The project planner's tail T: L-layer steps after the horizon (0 = none).
    #[arg(long)]
    tail: Option<usize>,
    /// `stress` only: the agents to run, comma-separated (single_policy, oracle_paper, oracle,
    /// full_ensemble_paper, full_ensemble, rsca_paper, rsca_default; default all). Rescue vs
    /// the oracle needs single_policy and oracle.
    #[arg(long, value_delimiter = ',')]
    agents: Vec<String>,
    /// `adaptation` only: nominal decisions the aged session plays before the change
    /// (default 200,000; 3,000 with --quick).
    #[arg(long)]
    age: Option<usize>,
    /// `adaptation` only: decisions after the change (default 5,000; 1,000 with --quick).
    #[arg(long)]
    after: Option<usize>,
    /// `adaptation` and `detection` only: the environments, comma-separated (default every
    /// stress environment).
    #[arg(long, value_delimiter = ',')]
    envs: Vec<String>,
}

/// `--plan-model`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PlanModelArg {
    Random,
    Nominal,
}

/// `--lifecycle`.
#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LifecycleArg {
    Pretrained,
    Daemon,
}

impl From<LifecycleArg> for LabLifecycle {
    fn from(l: LifecycleArg) -> Self {
        match l {
            LifecycleArg::Pretrained => LabLifecycle::Pretrained,
            LifecycleArg::Daemon => LabLifecycle::Daemon,
        }
    }
}

pub fn run(a: &ExperimentArgs) -> Result<()> {
    if a.name == "report" {
        if a.seeds.is_some() || a.quick {
            bail!("`report` reads results; --seeds and --quick belong to the protocols");
        }
        let configurations = configurations(a)?;
        for c in &configurations {
            if !c.results.is_dir() {
                bail!("{} is not a results directory", c.results.display());
            }
        }
        let opts = ReportOptions {
            configurations,
            out: a
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("docs/REPORT.md")),
            deviations: a
                .deviations
                .clone()
                .unwrap_or_else(|| PathBuf::from("docs/deviations.md")),
            assets: a.assets.clone(),
        };
        let o = report::write(&opts)?;
        print_verdicts(&o.columns);
        println!("\nwritten: {}", o.path.display());
        return Ok(());
    }
    if a.results.is_some() || !a.column.is_empty() || a.deviations.is_some() || a.assets.is_some() {
        bail!("--results, --column, --deviations and --assets belong to `rsca experiment report`");
    }
    if a.name != "adaptation" && (a.age.is_some() || a.after.is_some()) {
        bail!("--age and --after belong to `rsca experiment adaptation`");
    }
    if !matches!(a.name.as_str(), "adaptation" | "detection") && !a.envs.is_empty() {
        bail!("--envs belongs to `rsca experiment adaptation` and `detection`");
    }
    check_envs(&a.envs)?;
    if a.name == "adaptation" {
        if a.ray.is_some() {
            bail!("`adaptation` runs here, not on Ray");
        }
        crate::configure_threads(a.threads)?;
        return adaptation(a);
    }
    let protocols: Vec<Protocol> = if a.name == "all" {
        Protocol::ALL.to_vec()
    } else if a.name == "detection" {
        vec![]
    } else {
        match Protocol::from_name(&a.name) {
            Some(p) => vec![p],
            None => bail!(
                "unknown experiment {:?}: expected one of {}, {}, all, detection, adaptation, report",
                a.name,
                Protocol::ALL.map(|p| p.name()).join(", "),
                Protocol::EXTRA.map(|p| p.name()).join(", ")
            ),
        }
    };
    if a.seeds == Some(0) {
        bail!("--seeds must be >= 1");
    }
    if !a.agents.is_empty() && a.name != "stress" {
        bail!("--agents chooses the agents of `rsca experiment stress`");
    }
    if let Some(bad) = a
        .agents
        .iter()
        .find(|x| !experiment::STRESS_AGENTS.contains(&x.as_str()))
    {
        bail!(
            "unknown stress agent {bad:?}: expected some of {}",
            experiment::STRESS_AGENTS.join(", ")
        );
    }
    if let Some(address) = &a.ray {
        if protocols.is_empty() {
            bail!("--ray runs the protocols (a name or all), not `detection`");
        }
        if a.lifecycle == LifecycleArg::Daemon
            || a.plan_model == PlanModelArg::Nominal
            || a.horizon.is_some()
            || a.tail.is_some()
            || !a.agents.is_empty()
        {
            bail!(
                "--lifecycle, --plan-model, --horizon, --tail and --agents run here: the Ray driver runs \
                 the defaults"
            );
        }
        return ray(a, address);
    }
    crate::configure_threads(a.threads)?;
    if a.name == "detection" {
        return detection(a);
    }
    let mut gate = rsca_core::gate::GateConfig::default();
    a.gate_input.apply(&mut gate);
    if let Some(s) = a.selection {
        gate.selection = s.into();
    }
    gate.validate()?;
    let opts = ExperimentOptions {
        seeds: a.seeds,
        quick: a.quick,
        gate,
        lifecycle: a.lifecycle.into(),
        plan_model: match a.plan_model {
            PlanModelArg::Random => PlanModel::Random,
            PlanModelArg::Nominal => PlanModel::Nominal,
        },
        horizon: a.horizon,
        tail: a.tail,
        agents: a.agents.clone(),
    };
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results"));
    let shared = Shared::default();
    let t0 = Instant::now();
    let mut timings = Vec::new();
    let mut cpu = Vec::new();
    for p in protocols {
        eprintln!("== {} ({})", p.name(), opts.command(p.name()));
        let bar = Bar(Mutex::new(None));
        let c0 = process_cpu_seconds();
        let o = experiment::run(p, &opts, &out, &shared, &bar)?;
        cpu.push(c0.zip(process_cpu_seconds()).map(|(a, b)| b - a));
        if let Ok(g) = bar.0.lock()
            && let Some(pb) = g.as_ref()
        {
            pb.finish_and_clear();
        }
        print_table(&o, &out);
        timings.push(o.timing);
    }
    let total = t0.elapsed().as_secs_f64();
    if timings.len() > 1 {
        println!(
            "\n{:<14} {:>10} {:>10} {:>10} {:>8} {:>8}",
            "protocol", "wall s", "cpu s", "runs s", "played", "reused"
        );
        for (t, c) in timings.iter().zip(&cpu) {
            println!(
                "{:<14} {:>10.1} {:>10} {:>10.1} {:>8} {:>8}",
                t.experiment,
                t.wall_time_s,
                c.map_or("-".into(), |c| format!("{c:.1}")),
                t.played_core_s,
                t.runs_played,
                t.runs_reused
            );
        }
        let cpu_total: Option<f64> = cpu.iter().copied().sum();
        println!(
            "{:<14} {:>10.1} {:>10}",
            "total",
            total,
            cpu_total.map_or("-".into(), |c| format!("{c:.1}"))
        );
        let all = serde_json::json!({
            "wall_time_s": total,
            "cpu_s": cpu_total,
            "protocols": timings
                .iter()
                .zip(&cpu)
                .map(|(t, c)| serde_json::json!({ "timing": t, "cpu_s": c }))
                .collect::<Vec<_>>(),
        });
        let p = out.join("timing.json");
        std::fs::write(&p, serde_json::to_string_pretty(&all)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    println!(
        "\nreport: rsca experiment report --results {}",
        out.display()
    );
    Ok(())
}

/// `--ray ADDRESS`: the same command through `python -m rsca.ray experiment`, its exit status
/// passed on. The wait for the driver is bounded by the driver's own `timeout` (24 h).
fn ray(a: &ExperimentArgs, address: &str) -> Result<()> {
    use clap::ValueEnum;
    let python = std::env::var_os("RSCA_PYTHON").unwrap_or_else(|| "python3".into());
    let mut cmd = std::process::Command::new(&python);
    cmd.args(["-m", "rsca.ray", "experiment", &a.name]);
    if address != "local" {
        cmd.args(["--address", address]);
    }
    if let Some(n) = a.seeds {
        cmd.args(["--seeds", &n.to_string()]);
    }
    if a.quick {
        cmd.arg("--quick");
    }
    if let Some(o) = &a.out {
        cmd.arg("--out").arg(o);
    }
    if let Some(t) = a.threads {
        cmd.args(["--cpus-per-unit", &t.to_string()]);
    }
    let g = &a.gate_input;
    if g.paper_gate {
        cmd.arg("--paper-gate");
    }
    let name = |v: Option<clap::builder::PossibleValue>| v.map(|v| v.get_name().to_string());
    if let Some(s) = g.signal.and_then(|s| name(s.to_possible_value())) {
        cmd.args(["--signal", &s]);
    }
    if let Some(c) = g.calibration.and_then(|c| name(c.to_possible_value())) {
        cmd.args(["--calibration", &c]);
    }
    if let Some(q) = g.quantile {
        cmd.args(["--quantile", &q.to_string()]);
    }
    if let Some(p) = g.episode_probe {
        cmd.args(["--episode-probe", &p.to_string()]);
    }
    if let Some(s) = a.selection.and_then(|s| name(s.to_possible_value())) {
        cmd.args(["--selection", &s]);
    }
    let status = cmd.status().with_context(|| {
        format!(
            "starting {} -m rsca.ray (set RSCA_PYTHON to an interpreter with rsca[ray])",
            std::path::Path::new(&python).display()
        )
    })?;
    if !status.success() {
        bail!("the Ray driver failed ({status})");
    }
    Ok(())
}

/// `rsca experiment detection`: runs it and prints the shifts, the rule's table and its choice.
fn detection(a: &ExperimentArgs) -> Result<()> {
    let mut opts = DetectionOptions::new(a.seeds, a.quick);
    opts.lifecycle = a.lifecycle.into();
    let mut gate = rsca_core::gate::GateConfig::default();
    a.gate_input.apply(&mut gate);
    opts.episode_probe = gate.episode_probe;
    if !a.envs.is_empty() {
        opts.envs = a.envs.clone();
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results"));
    let shared = Shared::default();
    let t0 = Instant::now();
    let bar = Bar(Mutex::new(None));
    let o = detection::run(&opts, &out, &shared, &bar)?;
    if let Ok(g) = bar.0.lock()
        && let Some(pb) = g.as_ref()
    {
        pb.finish_and_clear();
    }
    let s = &o.summary;
    println!("detection — {}", s.command);
    println!(
        "  {:<26} {:<20} {:>10} {:>8} {:>12} {:>9}",
        "env", "shift", "L-layer loss", "hurts", "oracle Δs", "model err"
    );
    for x in &s.shifts {
        println!(
            "  {:<26} {:<20} {:>10.2} {:>8} {:>12.4} {:>9.4}",
            x.env, x.shift, x.single_policy_loss, x.hurts, x.oracle_shift, x.nominal_error
        );
    }
    println!(
        "
  the rule: {}",
        s.choice.rule
    );
    println!(
        "  {:<40} {:>12} {:<26} {:>10} {:>10} {:>10}",
        "candidate", "worst FA", "(env)", "detected", "delay", "loss"
    );
    for c in s.choice.candidates.iter().take(12) {
        println!(
            "  {:<40} {:>12.4} {:<26} {:>6}/{:<3} {:>10.1} {:>10.3}",
            c.variant,
            c.worst_false_alarm,
            c.worst_env,
            c.hurting_detected,
            c.hurting,
            c.mean_delay,
            c.mean_shifted_loss
        );
    }
    println!(
        "  chosen: {}",
        s.choice.chosen.as_deref().unwrap_or("(none)")
    );
    println!(
        "  wall {:.1} s; written: {}",
        t0.elapsed().as_secs_f64(),
        out.join("detection").display()
    );
    Ok(())
}

/// `rsca experiment adaptation`: a fresh and an aged session learn one change of the physics.
fn adaptation(a: &ExperimentArgs) -> Result<()> {
    let mut opts = AdaptationOptions::new(a.quick);
    if let Some(s) = a.seeds {
        if s == 0 {
            bail!("--seeds must be >= 1");
        }
        opts.seeds = s;
    }
    if let Some(n) = a.age {
        if n == 0 {
            bail!("--age must be >= 1: age 0 is the fresh session it is compared with");
        }
        opts.age = n;
    }
    if let Some(n) = a.after {
        opts.after = n;
    }
    if !a.envs.is_empty() {
        opts.envs = a.envs.clone();
    }
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results"));
    let shared = Shared::default();
    let t0 = Instant::now();
    let bar = Bar(Mutex::new(None));
    let o = rsca_lab::adaptation::run(&opts, &out, &shared, &bar)?;
    if let Ok(g) = bar.0.lock()
        && let Some(pb) = g.as_ref()
    {
        pb.finish_and_clear();
    }
    let s = &o.summary;
    println!("adaptation — {}", s.command);
    println!(
        "  {:<26} {:<14} {:>16} {:>16} {:>14}",
        "env", "change", "error fresh", "error aged", "aged / fresh"
    );
    for r in &s.rows {
        println!(
            "  {:<26} {:<14} {:>16} {:>16} {:>14}",
            r.env,
            r.shift,
            pm(&r.fresh, 4),
            pm(&r.aged, 4),
            pm(&r.aged_over_fresh, 3)
        );
    }
    println!(
        "  wall {:.1} s; written: {}",
        t0.elapsed().as_secs_f64(),
        out.join("adaptation").display()
    );
    Ok(())
}

/// The report's configurations: every `--column LABEL=DIR`, or the one `--results` directory.
fn configurations(a: &ExperimentArgs) -> Result<Vec<Configuration>> {
    if a.column.is_empty() {
        let results = a
            .results
            .clone()
            .unwrap_or_else(|| PathBuf::from("results"));
        return Ok(vec![Configuration {
            label: "results".into(),
            results,
        }]);
    }
    if a.results.is_some() {
        bail!("give every configuration with --column LABEL=DIR, or one with --results, not both");
    }
    a.column
        .iter()
        .map(|c| match c.split_once('=') {
            Some((label, dir)) if !label.is_empty() && !dir.is_empty() => Ok(Configuration {
                label: label.into(),
                results: PathBuf::from(dir),
            }),
            _ => bail!("--column {c:?}: expected LABEL=DIR"),
        })
        .collect()
}

/// Each claim's verdict, one column per configuration.
fn print_verdicts(columns: &[ReportColumn]) {
    let Some(first) = columns.first() else {
        return;
    };
    if let [only] = columns {
        println!("{:<4} {:<16} claim", "#", "verdict");
        for (i, r) in only.rows.iter().enumerate() {
            println!("{:<4} {:<16} {}", i + 1, r.verdict.text(), r.claim);
        }
        return;
    }
    let width = |c: &ReportColumn| c.label.len().max(16);
    let head: String = columns
        .iter()
        .map(|c| format!("{:<w$} ", c.label, w = width(c)))
        .collect();
    println!("{:<4} {head}claim", "#");
    for (i, r) in first.rows.iter().enumerate() {
        let cells: String = columns
            .iter()
            .map(|c| format!("{:<w$} ", c.rows[i].verdict.text(), w = width(c)))
            .collect();
        println!("{:<4} {cells}{}", i + 1, r.claim);
    }
}

fn print_table(o: &ExperimentOutput, out: &std::path::Path) {
    let s = &o.summary;
    println!("\n{} — {}", s.experiment, s.command);
    println!(
        "  {:<24} {:<18} {:<16} {:<16} {:<18} {:<14} {:<12}",
        "variant", "area", "Slow share", "chatter/ep", "return", "failure", "savings"
    );
    for v in &s.variants {
        println!(
            "  {:<24} {:<18} {:<16} {:<16} {:<18} {:<14} {:<12}",
            v.name,
            pm(&v.hysteresis_area, 3),
            pm(&v.activation_rate, 3),
            pm(&v.chatter_per_episode, 2),
            pm(&v.mean_return, 1),
            pm(&v.failure_rate, 2),
            v.compute_savings.as_ref().map_or("-".into(), |c| pm(c, 3))
        );
    }
    for f in &s.findings {
        println!(
            "  {}: {}{}",
            f.name,
            pm(&f.value, 3),
            f.test.as_ref().map_or(String::new(), |t| format!(
                " (paired Wilcoxon p = {:.2e})",
                t.p_value
            ))
        );
    }
    println!(
        "  wall {:.1} s (pre-training {:.1} s, {} runs played, {} reused); written: {}",
        o.timing.wall_time_s,
        o.timing.pretrain_s,
        o.timing.runs_played,
        o.timing.runs_reused,
        out.join(&s.experiment).display()
    );
}

/// CPU time of this process so far (user + system, every thread), from `/proc/self/stat`
/// (Linux; clock ticks of 1/100 s, the kernel's USER_HZ). `None` elsewhere. Unlike wall time it
/// does not grow when other processes share the cores, so it is what extrapolations use.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line, 12 and 13 after the name.
    let ticks: u64 = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
    Some(ticks as f64 / 100.0)
}

/// `--envs`: every name one of the stress environments (each has a range and a shift).
fn check_envs(envs: &[String]) -> Result<()> {
    for e in envs {
        if rsca_lab::adaptation::change(e).is_none() {
            bail!(
                "{e:?} has no stress range (CartPole-v1, Acrobot-v1, MountainCar-v0, MountainCarContinuous-v0, Pendulum-v1)"
            );
        }
    }
    Ok(())
}
