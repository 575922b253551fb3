//! `rsca sweep`: pre-train every seed, run the forward–backward protocol for the configured
//! agent and (optionally) the Full-Ensemble baseline from the same pre-training, seeds in
//! parallel (rayon), then aggregate and write the run directory.

use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use rsca_core::agent::{AgentConfig, RscaAgent};
use rsca_core::gate::GateKind;

use crate::LabError;
use crate::config::SweepConfig;
use crate::pretrain::{self, Pretrained};
use crate::protocol::{self, RunRecord};
use crate::results::{self, Summary};

/// Which agent of a sweep a record belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// the configured agent
    Main,
    /// the Full Ensemble / Oracle baseline (always Slow Mode)
    FullEnsemble,
}

impl Variant {
    /// Name used in files.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Main => "rsca",
            Variant::FullEnsemble => "full_ensemble",
        }
    }
}

/// Progress reports while a sweep runs.
pub trait Progress: Sync {
    /// Total work units announced before starting.
    fn start(&self, total: u64);
    /// `n` more units are done; `msg` says what runs now.
    fn advance(&self, n: u64, msg: &str);
}

/// A progress sink that ignores everything (tests, library use).
pub struct NoProgress;
impl Progress for NoProgress {
    fn start(&self, _: u64) {}
    fn advance(&self, _: u64, _: &str) {}
}

/// The records of every seed, before aggregation.
#[derive(Debug, Clone)]
pub struct SweepRecords {
    /// the resolved configuration
    pub config: SweepConfig,
    /// ascending levels
    pub levels: Vec<f64>,
    /// per seed: the main agent's run
    pub main: Vec<RunRecord>,
    /// per seed: the Full Ensemble's run (if compared)
    pub full: Option<Vec<RunRecord>>,
    /// per seed: pre-training measurements
    pub pretrain: Vec<pretrain::PretrainReport>,
    /// wall time of pre-training (all seeds, parallel), seconds
    pub pretrain_seconds: f64,
    /// wall time of everything, seconds
    pub wall_seconds: f64,
}

/// What a finished sweep wrote.
#[derive(Debug, Clone)]
pub struct SweepOutput {
    /// the aggregated metrics (also in `summary.json`)
    pub summary: Summary,
    /// every file written
    pub files: Vec<PathBuf>,
}

fn agent_for(
    cfg: &AgentConfig,
    seed: u64,
    kind: Option<GateKind>,
    env: &dyn rsca_envs::Env,
    pre: &Pretrained,
) -> Result<RscaAgent, LabError> {
    let mut c = cfg.clone();
    c.seed = seed;
    if let Some(k) = kind {
        c.gate.kind = k;
    }
    Ok(RscaAgent::new(
        c,
        env.obs_dim(),
        env.action_space(),
        pre.ensemble.clone(),
        pretrain::as_l_policy(&pre.policy),
    )?)
}

/// Runs the sweep protocol for every seed and returns the raw records.
pub fn run_records(
    config: &SweepConfig,
    progress: &dyn Progress,
) -> Result<SweepRecords, LabError> {
    let t0 = Instant::now();
    let config = config.resolved()?;
    let levels = config.level_list()?;
    let compare = config.compare_full_ensemble && config.agent.gate.kind != GateKind::AlwaysSlow;
    let variants: Vec<Variant> = if compare {
        vec![Variant::Main, Variant::FullEnsemble]
    } else {
        vec![Variant::Main]
    };
    let per_run = 2 * levels.len() as u64;
    let pre_units = per_run; // pre-training weighs about one sweep's worth of levels
    progress.start(config.seeds as u64 * (pre_units + per_run * variants.len() as u64));
    let seeds: Vec<u64> = (0..config.seeds as u64)
        .map(|i| config.first_seed + i)
        .collect();

    let pre: Vec<Pretrained> = seeds
        .par_iter()
        .map(|&s| {
            let p = pretrain::pretrain(&config, s);
            progress.advance(pre_units, &format!("pre-trained seed {s}"));
            p
        })
        .collect::<Result<_, _>>()?;
    let pretrain_seconds = t0.elapsed().as_secs_f64();

    let env_proto = pretrain::make_env(&config)?;
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env_proto.max_episode_steps());
    let jobs: Vec<(usize, Variant)> = (0..seeds.len())
        .flat_map(|i| variants.iter().map(move |&v| (i, v)))
        .collect();
    let runs: Vec<((usize, Variant), RunRecord)> = jobs
        .par_iter()
        .map(|&(i, v)| -> Result<_, LabError> {
            let seed = seeds[i];
            let mut env = pretrain::make_env(&config)?;
            let kind = match v {
                Variant::Main => None,
                Variant::FullEnsemble => Some(GateKind::AlwaysSlow),
            };
            let mut agent = agent_for(&config.agent, seed, kind, env.as_ref(), &pre[i])?;
            let tick = || progress.advance(1, &format!("seed {seed} {}", v.name()));
            let rec = protocol::run_sweep(
                &mut agent,
                env.as_mut(),
                &levels,
                config.episodes_per_level,
                cap,
                seed.wrapping_mul(100_003).wrapping_add(17),
                i == 0 && v == Variant::Main,
                &tick,
            )?;
            Ok(((i, v), rec))
        })
        .collect::<Result<_, _>>()?;
    let mut main = Vec::new();
    let mut full = Vec::new();
    for ((_, v), r) in runs {
        match v {
            Variant::Main => main.push(r),
            Variant::FullEnsemble => full.push(r),
        }
    }
    Ok(SweepRecords {
        levels,
        main,
        full: compare.then_some(full),
        pretrain: pre.into_iter().map(|p| p.report).collect(),
        pretrain_seconds,
        wall_seconds: t0.elapsed().as_secs_f64(),
        config,
    })
}

/// Runs the sweep and writes `config.toml`, `levels.csv`, `summary.json`, `timing.json` and
/// the PNG plots into `out`.
pub fn run(
    config: &SweepConfig,
    out: &Path,
    progress: &dyn Progress,
) -> Result<SweepOutput, LabError> {
    let records = run_records(config, progress)?;
    results::write(&records, out)
}
