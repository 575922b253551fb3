//! `rsca sweep`: pre-train every seed, run the forward–backward protocol for the configured
//! agent and (optionally) the Full-Ensemble baseline from the same pre-training, seeds in
//! parallel (rayon), then aggregate and write the run directory. [`Shared`] lets many sweeps
//! of one process (`rsca experiment`) reuse pre-training and identical runs.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rayon::prelude::*;
use rsca_core::agent::{AgentConfig, RscaAgent};
use rsca_core::gate::GateKind;

use crate::LabError;
use serde::{Deserialize, Serialize};

use crate::config::{Schedule, SweepConfig};
use crate::pretrain::{self, Pretrained};
use crate::protocol::{self, Plan, RunRecord};
use crate::results::{self, Summary};

/// Which agent of a sweep a record belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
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
    sweep: &SweepConfig,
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
    pretrain::lab_agent(sweep, c, env, pre)
}

/// Runs the sweep protocol for every seed and returns the raw records (nothing shared with
/// other sweeps).
pub fn run_records(
    config: &SweepConfig,
    progress: &dyn Progress,
) -> Result<SweepRecords, LabError> {
    run_records_shared(config, progress, &Shared::default())
}

/// [`run_records`] drawing pre-trained models and finished runs from `shared` (and adding
/// its own): a sweep that differs from an earlier one only in what pre-training does not read
/// reuses that pre-training, and one of its runs that equals an earlier run (same resolved
/// configuration, seed, gate and trace) reuses that run. The records are the same as without
/// sharing, bit for bit, because every run is deterministic for its configuration and seed.
pub fn run_records_shared(
    config: &SweepConfig,
    progress: &dyn Progress,
    shared: &Shared,
) -> Result<SweepRecords, LabError> {
    let t0 = Instant::now();
    let config = config.resolved()?;
    let levels = config.level_list()?;
    let jobs = run_jobs(&config)?;
    let per_run = jobs.first().map_or(0, |j| j.units);
    let pre_units = per_run; // pre-training weighs about one sweep's worth of levels
    let todo: u64 = jobs
        .iter()
        .filter(|j| !shared.has_run(&j.key))
        .map(|j| j.units)
        .sum();
    progress.start(config.seeds as u64 * pre_units + todo);
    let seeds: Vec<u64> = (0..config.seeds as u64)
        .map(|i| config.first_seed + i)
        .collect();
    let pre: Vec<pretrain::PretrainReport> = seeds
        .par_iter()
        .map(|&s| {
            let p = shared.pretrain_report(&config, s);
            progress.advance(pre_units, &format!("pre-trained seed {s}"));
            p
        })
        .collect::<Result<_, _>>()?;
    let pretrain_seconds = t0.elapsed().as_secs_f64();
    play(&jobs, shared, progress)?;
    let mut main = Vec::new();
    let mut full = Vec::new();
    for j in &jobs {
        let r = shared
            .run(&j.key)
            .ok_or_else(|| LabError::Invalid(format!("run of seed {} went missing", j.seed)))?;
        let r = Arc::unwrap_or_clone(r);
        match j.variant {
            Variant::Main => main.push(r),
            Variant::FullEnsemble => full.push(r),
        }
    }
    let compare = jobs.iter().any(|j| j.variant == Variant::FullEnsemble);
    Ok(SweepRecords {
        levels,
        main,
        full: compare.then_some(full),
        pretrain: pre,
        pretrain_seconds,
        wall_seconds: t0.elapsed().as_secs_f64(),
        config,
    })
}

/// One agent's run of one seed of a sweep: what [`play`] runs and [`Shared`] remembers.
#[derive(Debug, Clone)]
pub struct RunJob {
    /// the sweep's resolved configuration
    pub config: SweepConfig,
    /// the seed
    pub seed: u64,
    /// the configured agent or the Full-Ensemble baseline
    pub variant: Variant,
    /// the first seed's runs keep the per-step trace
    pub keep_trace: bool,
    /// the run's identity (see [`Shared`])
    pub key: String,
    /// progress units the run reports (levels × phases, or episodes)
    pub units: u64,
}

impl RunJob {
    /// The gate this run uses instead of the configured one, if any.
    pub fn gate_override(&self) -> Option<GateKind> {
        match self.variant {
            Variant::Main => None,
            Variant::FullEnsemble => Some(GateKind::AlwaysSlow),
        }
    }

    /// Whether the H-layer acts at every step (the expensive runs: worth starting first).
    pub fn always_slow(&self) -> bool {
        self.gate_override() == Some(GateKind::AlwaysSlow)
            || self.config.agent.gate.kind == GateKind::AlwaysSlow
            || self.config.oracle
    }
}

/// The runs of a sweep, seed by seed (the main agent, then the Full Ensemble if compared).
pub fn run_jobs(config: &SweepConfig) -> Result<Vec<RunJob>, LabError> {
    let config = config.resolved()?;
    let levels = config.level_list()?;
    let compare = config.compare_full_ensemble && config.agent.gate.kind != GateKind::AlwaysSlow;
    let variants: &[Variant] = if compare {
        &[Variant::Main, Variant::FullEnsemble]
    } else {
        &[Variant::Main]
    };
    let units = match config.schedule {
        Schedule::ForwardBackward => 2 * levels.len() as u64,
        Schedule::RandomPerEpisode => config.random_episode_count()? as u64,
    };
    let mut jobs = Vec::new();
    for i in 0..config.seeds as u64 {
        let seed = config.first_seed + i;
        for &variant in variants {
            // The first seed's runs keep a trace whichever agent they hold, so that a run's
            // key does not depend on the role it plays in a sweep (the results plot the main
            // agent's).
            let keep_trace = i == 0;
            let mut job = RunJob {
                config: config.clone(),
                seed,
                variant,
                keep_trace,
                key: String::new(),
                units,
            };
            job.key = run_key(&config, seed, job.gate_override(), keep_trace);
            jobs.push(job);
        }
    }
    Ok(jobs)
}

/// Plays every job whose run `shared` does not hold yet, in parallel (rayon), the
/// always-Slow-Mode runs first; each distinct key is played once. Pre-training comes from
/// `shared` too.
pub fn play(jobs: &[RunJob], shared: &Shared, progress: &dyn Progress) -> Result<(), LabError> {
    let mut todo: Vec<&RunJob> = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for j in jobs {
        if !shared.has_run(&j.key) && seen.insert(j.key.as_str()) {
            todo.push(j);
        }
    }
    // Longest first, so no core idles on a long tail (stable: ties keep their order).
    todo.sort_by_key(|j| !j.always_slow());
    todo.par_iter()
        .map(|j| -> Result<(), LabError> {
            let t = Instant::now();
            let rec = play_one(j, shared, progress)?;
            shared.insert_run(j.key.clone(), rec, t.elapsed().as_secs_f64());
            Ok(())
        })
        .collect()
}

fn play_one(job: &RunJob, shared: &Shared, progress: &dyn Progress) -> Result<RunRecord, LabError> {
    let config = &job.config;
    let levels = config.level_list()?;
    let pre = shared.pretrained(config, job.seed)?;
    let mut env = pretrain::make_env(config)?;
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    let mut agent: Box<dyn protocol::Controller> = if config.oracle {
        Box::new(crate::oracle::OracleAgent::new(
            config.agent.planner.clone(),
            config.agent.task,
            env.as_ref(),
            pretrain::as_l_policy(&pre.policy),
            job.seed,
        )?)
    } else {
        Box::new(agent_for(
            config,
            &config.agent,
            job.seed,
            job.gate_override(),
            env.as_ref(),
            &pre,
        )?)
    };
    let episode_seed = job.seed.wrapping_mul(100_003).wrapping_add(17);
    let plan = match config.schedule {
        Schedule::ForwardBackward => Plan::forward_backward(&levels, config.episodes_per_level),
        Schedule::RandomPerEpisode => Plan::random_per_episode(
            &levels,
            config.level_min.unwrap_or(levels[0]),
            config.level_max.unwrap_or(levels[levels.len() - 1]),
            config.random_episode_count()?,
            episode_seed,
        ),
    }
    .on_knob(config.knob.clone());
    let random = config.schedule == Schedule::RandomPerEpisode;
    let msg = format!("{} seed {} {}", config.env, job.seed, job.variant.name());
    let tick = |last_of_record: bool| {
        if random || last_of_record {
            progress.advance(1, &msg)
        }
    };
    protocol::run_plan(
        agent.as_mut(),
        env.as_mut(),
        &plan,
        cap,
        episode_seed,
        job.keep_trace,
        &tick,
    )
}

/// The identity of one run: the resolved configuration as one seed of itself, with the gate
/// the run actually uses, and whether it keeps a trace. Two runs with the same key produce the
/// same record.
pub(crate) fn run_key(
    config: &SweepConfig,
    seed: u64,
    kind: Option<GateKind>,
    keep_trace: bool,
) -> String {
    let mut c = config.clone();
    c.seeds = 1;
    c.first_seed = seed;
    c.compare_full_ensemble = false;
    if let Some(k) = kind {
        c.agent.gate.kind = k;
    }
    format!("{}\n# trace = {keep_trace}\n", c.to_toml())
}

/// Everything pre-training reads (see [`pretrain::pretrain`]): two sweeps that agree on it
/// pre-train identically for a seed.
#[derive(Serialize)]
struct PretrainKey<'a> {
    env: &'a str,
    seed: u64,
    max_episode_steps: Option<usize>,
    /// the teacher's reward (Eq. 12's where the task has one)
    task: rsca_core::task::Task,
    pretrain: &'a crate::config::PretrainConfig,
    ensemble: &'a rsca_core::ensemble::EnsembleConfig,
    /// the calibration reference's candidates (Box spaces)
    box_candidates: usize,
    candidate_noise: f32,
}

/// The pre-training key of `config` for `seed`: [`PretrainKey`] as TOML.
pub fn pretrain_key(config: &SweepConfig, seed: u64) -> String {
    let k = PretrainKey {
        env: &config.env,
        seed,
        max_episode_steps: config.max_episode_steps,
        task: config.agent.task.paper(),
        pretrain: &config.pretrain,
        ensemble: &config.agent.ensemble,
        box_candidates: config.agent.box_candidates,
        candidate_noise: config.agent.candidate_noise,
    };
    toml::to_string(&k).unwrap_or_else(|e| format!("unserialisable key ({e}) {config:?} {seed}"))
}

/// What sweeps run in one process share ([project], the budget of `rsca experiment all`):
/// pre-trained models per (pre-training configuration, seed) and finished runs per run key.
/// Both maps only grow; entries are immutable and shared by `Arc`.
///
/// Work done elsewhere (another process or machine, [`crate::units`]) comes in through
/// [`Shared::absorb`]: its runs, and its pre-training's report without the models.
#[derive(Default)]
pub struct Shared {
    pretrained: Mutex<HashMap<String, Arc<Pretrained>>>,
    /// reports of pre-trainings run elsewhere (their models stayed there)
    reports: Mutex<HashMap<String, pretrain::PretrainReport>>,
    runs: Mutex<HashMap<String, (Arc<RunRecord>, f64)>>,
    counts: Mutex<SharedCounts>,
}

/// How much work [`Shared`] saw done (everything else it answered from its maps).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SharedCounts {
    /// pre-trainings run
    pub pretrain_runs: u64,
    /// sweep runs played
    pub runs_played: u64,
    /// one-core seconds of the runs played
    pub played_s: f64,
}

impl Shared {
    /// The pre-trained models for `config` (resolved) and `seed`: reused, or trained now.
    pub fn pretrained(&self, config: &SweepConfig, seed: u64) -> Result<Arc<Pretrained>, LabError> {
        let key = pretrain_key(config, seed);
        if let Some(p) = lock(&self.pretrained).get(&key).cloned() {
            return Ok(p);
        }
        // Trained outside the lock: two sweeps asking at once both train (the same result).
        let p = Arc::new(pretrain::pretrain(config, seed)?);
        lock(&self.counts).pretrain_runs += 1;
        Ok(lock(&self.pretrained).entry(key).or_insert(p).clone())
    }

    /// The report of the pre-training for `config` (resolved) and `seed`: the one absorbed
    /// from elsewhere, or that of the models held, or of models trained now.
    pub fn pretrain_report(
        &self,
        config: &SweepConfig,
        seed: u64,
    ) -> Result<pretrain::PretrainReport, LabError> {
        let key = pretrain_key(config, seed);
        if let Some(r) = lock(&self.reports).get(&key).cloned() {
            return Ok(r);
        }
        Ok(self.pretrained(config, seed)?.report.clone())
    }

    /// Whether pre-training with this key ([`pretrain_key`]) is held: its models, or the
    /// report of one run elsewhere.
    pub fn has_pretrained(&self, key: &str) -> bool {
        lock(&self.pretrained).contains_key(key) || lock(&self.reports).contains_key(key)
    }

    /// Takes in a pre-training and runs done elsewhere: the report under its key and each
    /// run under its key (`seconds`: the run's one-core wall time there). They count as
    /// done by this [`Shared`] ([`Shared::counts`]); a key already held keeps its entry.
    pub fn absorb(
        &self,
        pretrain_key: String,
        report: pretrain::PretrainReport,
        runs: Vec<(String, RunRecord, f64)>,
    ) {
        if !self.has_pretrained(&pretrain_key) {
            lock(&self.counts).pretrain_runs += 1;
            lock(&self.reports).insert(pretrain_key, report);
        }
        for (key, rec, seconds) in runs {
            if !self.has_run(&key) {
                self.insert_run(key, rec, seconds);
            }
        }
    }

    /// Whether the run with this key is held.
    pub fn has_run(&self, key: &str) -> bool {
        lock(&self.runs).contains_key(key)
    }

    /// The run with this key, if held.
    pub fn run(&self, key: &str) -> Option<Arc<RunRecord>> {
        lock(&self.runs).get(key).map(|(r, _)| r.clone())
    }

    /// Wall time the run with this key took when it was played, seconds (one core).
    pub fn run_seconds(&self, key: &str) -> Option<f64> {
        lock(&self.runs).get(key).map(|(_, s)| *s)
    }

    fn insert_run(&self, key: String, rec: RunRecord, seconds: f64) {
        {
            let mut c = lock(&self.counts);
            c.runs_played += 1;
            c.played_s += seconds;
        }
        lock(&self.runs)
            .entry(key)
            .or_insert((Arc::new(rec), seconds));
    }

    /// The counts so far.
    pub fn counts(&self) -> SharedCounts {
        *lock(&self.counts)
    }
}

/// A poisoned map is still consistent (entries are inserted whole), so use it.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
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

/// [`run`] with pre-training and runs shared through `shared` (see [`run_records_shared`]).
pub fn run_shared(
    config: &SweepConfig,
    out: &Path,
    progress: &dyn Progress,
    shared: &Shared,
) -> Result<SweepOutput, LabError> {
    let records = run_records_shared(config, progress, shared)?;
    results::write(&records, out)
}
