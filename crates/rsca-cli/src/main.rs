//! `rsca` — the command line: `demo`, `serve`, `sweep` (the paper's forward–backward protocol)
//! and `bench`.

mod bench;
mod bench_ipc;
mod chaos;
mod demo;
mod experiment;
mod gate_args;
mod peak;
mod rogue;
mod serve;
mod sessions;
mod soak;
mod top;

use std::path::PathBuf;
use std::sync::Mutex;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use rsca_core::gate::GateKind;
use rsca_lab::SweepConfig;
use rsca_lab::results::Summary;

#[derive(Parser)]
#[command(
    name = "rsca",
    version,
    about = "Uncertainty-gated second brain for control loops (RSCA)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the forward–backward difficulty sweep (default: the paper's CartPole experiment).
    Sweep(Box<SweepArgs>),
    /// Run one of the paper's protocols (or `all`), or write docs/REPORT.md from the results (`report`).
    Experiment(Box<experiment::ExperimentArgs>),
    /// Measure the kernels (plan, uncertainty, online update, pre-training) on one thread.
    Bench(bench::BenchArgs),
    /// Run the daemon: serve RSCA decisions to simulator clients over shared memory.
    Serve(serve::ServeArgs),
    /// A daemon plus N built-in CartPole clients over real shared memory; one knob shifted
    /// through the middle third; the gate's Slow-Mode share and α per phase.
    Demo(demo::DemoArgs),
    /// A live table of a daemon's sessions from its telemetry.
    Top(top::TopArgs),
    /// Inspect or delete named-session checkpoints (ls, show NAME, rm NAME).
    Sessions(sessions::SessionsArgs),
}

#[derive(Clone, Copy, ValueEnum)]
enum GateArg {
    Rsca,
    Schmitt,
    AlwaysFast,
    AlwaysSlow,
    Entropy,
    Random,
    Frozen,
}

impl From<GateArg> for GateKind {
    fn from(g: GateArg) -> Self {
        match g {
            GateArg::Rsca => GateKind::Rsca,
            GateArg::Schmitt => GateKind::Schmitt,
            GateArg::AlwaysFast => GateKind::AlwaysFast,
            GateArg::AlwaysSlow => GateKind::AlwaysSlow,
            GateArg::Entropy => GateKind::Entropy,
            GateArg::Random => GateKind::Random,
            GateArg::Frozen => GateKind::Frozen,
        }
    }
}

#[derive(Args)]
struct SweepArgs {
    /// TOML file with a full or partial sweep configuration (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Built-in environment (CartPole-v1, Acrobot-v1, MountainCar-v0, MountainCarContinuous-v0, Pendulum-v1).
    #[arg(long)]
    env: Option<String>,
    /// Gate variant.
    #[arg(long, value_enum)]
    gate: Option<GateArg>,
    /// Mode selection from α: sample (Alg. 1) or threshold (α ≥ 0.5).
    #[arg(long, value_enum)]
    selection: Option<gate_args::SelectionArg>,
    #[command(flatten)]
    gate_input: gate_args::GateInputArgs,
    /// A knob of the environment (e.g. CartPole force, pole_length): the levels are then its
    /// multipliers (default x1 to x2, step 0.1).
    #[arg(long)]
    knob: Option<String>,
    /// Hysteresis coefficient β.
    #[arg(long)]
    beta: Option<f64>,
    /// Uncertainty threshold τ.
    #[arg(long)]
    tau: Option<f64>,
    /// Sigmoid slope k.
    #[arg(long)]
    k: Option<f64>,
    /// Ensemble members K.
    #[arg(long)]
    members: Option<usize>,
    /// Observation noise σ on the ensemble's inputs.
    #[arg(long)]
    noise: Option<f32>,
    /// Replay buffer size.
    #[arg(long)]
    buffer: Option<usize>,
    /// Number of seeds.
    #[arg(long)]
    seeds: Option<usize>,
    /// First seed.
    #[arg(long)]
    first_seed: Option<u64>,
    /// Lowest level (nominal difficulty).
    #[arg(long)]
    level_min: Option<f64>,
    /// Highest level.
    #[arg(long)]
    level_max: Option<f64>,
    /// Level step.
    #[arg(long)]
    level_step: Option<f64>,
    /// Explicit comma-separated ascending levels (overrides min/max/step).
    #[arg(long, value_delimiter = ',')]
    levels: Option<Vec<f64>>,
    /// Episodes per level and phase.
    #[arg(long)]
    episodes: Option<usize>,
    /// Random gating probability.
    #[arg(long)]
    random_p: Option<f64>,
    /// Skip the Full-Ensemble baseline (no compute savings then).
    #[arg(long)]
    no_baseline: bool,
    /// Test-sized run: 2 seeds, 5 levels, 1 short episode per level, small pre-training.
    #[arg(long)]
    quick: bool,
    /// Output directory.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Print the effective configuration and exit.
    #[arg(long)]
    print_config: bool,
}

fn sweep_config(a: &SweepArgs) -> Result<SweepConfig> {
    let mut c = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            SweepConfig::from_toml(&text)?
        }
        None => SweepConfig::default(),
    };
    if let Some(v) = &a.env {
        c.env = v.clone();
    }
    if a.quick {
        c = c.quick();
    }
    let g = &mut c.agent.gate;
    if let Some(v) = a.gate {
        g.kind = v.into();
    }
    a.gate_input.apply(g);
    if let Some(v) = a.selection {
        g.selection = v.into();
    }
    if a.knob.is_some() {
        c.knob = a.knob.clone();
    }
    macro_rules! set {
        ($field:expr, $v:expr) => {
            if let Some(v) = $v {
                $field = v;
            }
        };
    }
    set!(g.beta, a.beta);
    set!(g.tau, a.tau);
    set!(g.k, a.k);
    set!(g.random_p, a.random_p);
    set!(c.agent.ensemble.members, a.members);
    set!(c.agent.obs_noise, a.noise);
    set!(c.agent.replay_capacity, a.buffer);
    set!(c.seeds, a.seeds);
    set!(c.first_seed, a.first_seed);
    set!(c.episodes_per_level, a.episodes);
    if a.level_min.is_some() {
        c.level_min = a.level_min;
    }
    if a.level_max.is_some() {
        c.level_max = a.level_max;
    }
    if a.level_step.is_some() {
        c.level_step = a.level_step;
    } else if a.quick && (a.level_min.is_some() || a.level_max.is_some()) {
        c.level_step = None;
        let q = c.clone().quick();
        c.level_step = q.level_step;
    }
    if a.levels.is_some() {
        c.levels = a.levels.clone();
    }
    if a.no_baseline {
        c.compare_full_ensemble = false;
    }
    Ok(c.resolved()?)
}

/// indicatif progress bar behind the lab's progress trait.
struct Bar(Mutex<Option<ProgressBar>>);

impl rsca_lab::Progress for Bar {
    fn start(&self, total: u64) {
        let pb = ProgressBar::new(total);
        pb.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:40} {percent:>3}% eta {eta} {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        if let Ok(mut g) = self.0.lock() {
            *g = Some(pb);
        }
    }
    fn advance(&self, n: u64, msg: &str) {
        if let Ok(g) = self.0.lock()
            && let Some(pb) = g.as_ref()
        {
            pb.inc(n);
            pb.set_message(msg.to_string());
        }
    }
}

fn pm(s: &rsca_lab::results::Stat, digits: usize) -> String {
    format!("{:.*} ± {:.*}", digits, s.mean, digits, s.sem)
}

/// The one-screen result table.
fn print_table(s: &Summary, files: &[PathBuf]) {
    println!();
    println!(
        "{}  gate={}  beta={}  tau={}  k={}  noise={}  buffer={}  seeds={}  levels={}×2  episodes/level={}",
        s.env,
        s.gate,
        s.beta,
        s.tau,
        s.k,
        s.obs_noise,
        s.buffer_size,
        s.seeds.len(),
        s.levels.len(),
        s.episodes_per_level
    );
    let row = |name: &str, ours: String, paper: &str| println!("  {name:<34} {ours:<26} {paper}");
    row("metric", "measured (mean ± SEM)".into(), "paper (CartPole)");
    row(
        "hysteresis area (Eq. 7)",
        pm(&s.hysteresis_area, 3),
        "0.65 ± 0.08",
    );
    if let Some(w) = &s.hysteresis_wilcoxon {
        row(
            "load vs unload, Wilcoxon p",
            format!("{:.2e} (n={}, {})", w.p_value, w.n, w.method),
            "< 0.01",
        );
    }
    row(
        "chatter (switches/episode)",
        pm(&s.chatter_per_episode, 2),
        "1.0 (β=0.9, σ=0.3)",
    );
    row(
        "activation rate (Slow Mode)",
        pm(&s.activation_rate, 3),
        "≈ 0.58–0.60",
    );
    row(
        "  loading / unloading",
        format!(
            "{:.3} / {:.3}",
            s.activation_rate_load.mean, s.activation_rate_unload.mean
        ),
        "",
    );
    row("mean return", pm(&s.mean_return, 1), "");
    if let Some(f) = &s.full_ensemble {
        row("  Full Ensemble mean return", pm(&f.mean_return, 1), "");
    }
    if let Some(r) = &s.return_ratio_to_full_ensemble {
        row("  return / Full Ensemble", pm(r, 3), "≈ 1 (matches Oracle)");
    }
    if let Some(c) = &s.compute_savings {
        row("compute savings vs Full Ensemble", pm(c, 3), "≈ 0.40");
    }
    row("failure rate", pm(&s.failure_rate, 3), "");
    row(
        "OOD variance increase",
        pm(&s.ood_variance_increase, 2),
        "+0.57 ± 0.12",
    );
    row(
        "U(s) nominal / top level (vs tau)",
        format!(
            "{:.2e} / {:.2e} (τ={})",
            s.u_nominal.mean, s.u_max_level.mean, s.tau
        ),
        "",
    );
    row(
        "survival margin analytic / measured",
        format!(
            "{} / {}",
            s.survival_margin_analytic
                .map_or("-".into(), |m| m.to_string()),
            s.survival_margin_measured
                .map_or("-".into(), |m| format!("{m:.2}"))
        ),
        "7",
    );
    row(
        "buffer mean level at end",
        pm(&s.buffer_mean_difficulty_at_end, 2),
        "≈ 11.5 (g)",
    );
    row(
        "L-layer return at nominal",
        pm(&s.pretrain.l_layer_nominal_return, 1),
        "> 480",
    );
    println!("\nwritten:");
    for f in files {
        println!("  {}", f.display());
    }
}

/// `--threads N`: the size of rayon's global pool that runs seeds in parallel.
pub(crate) fn configure_threads(threads: Option<usize>) -> Result<()> {
    if let Some(t) = threads {
        if t == 0 {
            bail!("--threads must be >= 1");
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build_global()
            .context("configuring the worker pool")?;
    }
    Ok(())
}

fn run_sweep(a: &SweepArgs) -> Result<()> {
    let c = sweep_config(a)?;
    if a.print_config {
        print!("{}", c.to_toml());
        return Ok(());
    }
    configure_threads(a.threads)?;
    let out = a.out.clone().unwrap_or_else(|| {
        PathBuf::from("results").join(format!(
            "sweep-{}-{}",
            c.env.to_lowercase(),
            format!("{:?}", c.agent.gate.kind).to_lowercase()
        ))
    });
    let bar = Bar(Mutex::new(None));
    let o = rsca_lab::sweep::run(&c, &out, &bar)?;
    if let Ok(g) = bar.0.lock()
        && let Some(pb) = g.as_ref()
    {
        pb.finish_and_clear();
    }
    let timing = std::fs::read_to_string(out.join("timing.json")).unwrap_or_default();
    let wall: Option<f64> = serde_json::from_str::<serde_json::Value>(&timing)
        .ok()
        .and_then(|v| v["wall_time_s"].as_f64());
    print_table(&o.summary, &o.files);
    if let Some(w) = wall {
        println!("wall time: {w:.1} s");
    }
    Ok(())
}

/// An expected error (bad input, a daemon already serving, a file that cannot be read) ends the
/// command with its message chain on one line and exit status 1: no backtrace, whatever
/// `RUST_BACKTRACE` says. Bugs still panic, and the panic hook prints their backtrace.
fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rsca: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal: a log redirected to a file or a journal stays plain.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    rsca_ipc::quiet_iceoryx2_log();
    let cli = Cli::parse();
    match cli.command {
        Command::Sweep(a) => run_sweep(&a),
        Command::Experiment(a) => experiment::run(&a),
        Command::Bench(a) => bench::run(&a),
        Command::Serve(a) => serve::serve(&a),
        Command::Demo(a) => demo::demo(&a),
        Command::Top(a) => top::top(&a),
        Command::Sessions(a) => sessions::sessions(&a),
    }
}
