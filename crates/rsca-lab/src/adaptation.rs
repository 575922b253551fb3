//! [project] `rsca experiment adaptation`: does a session that has run for a long time still
//! learn a change of the physics as fast as a fresh one (issue "Slow Mode earns its cost",
//! part 4)?
//!
//! Per environment and seed, two sessions on the daemon's lifecycle
//! ([`crate::config::LabLifecycle::Daemon`]: warm-up fit, calibration window, inline online
//! updates, the project default gate): a *fresh* one, and an *aged* one that first plays
//! `age` more nominal decisions (200,000 by default: 33 minutes at 100 Hz). Then the physics
//! changes to the middle of the environment's stress range and both play `after` more
//! decisions. At every decision after the change the model's one-step error on the
//! transition just observed (before the session trains on it) is measured: the RMS over Δs
//! dimensions of the ensemble mean's error, in the model's standardised units. Its median per
//! window of `window` decisions is the adaptation curve; both curves share one PNG per
//! environment. The summary's `aged_over_fresh` is the ratio of the two curves' means: 1 is
//! "adapts alike".
//!
//! The learning rate's clock ([`rsca_core::agent::LrClock`]) is what this measures: with
//! App. C.7's lifetime clock a 200,000-step session learns at 4·10⁻⁵·lr₀ and its curve stays
//! flat.

use std::fs;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use rsca_core::agent::{RscaAgent, StepInput};
use rsca_core::ensemble::EnsembleScratch;
use rsca_envs::Env;
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::{LabLifecycle, SweepConfig};
use crate::plot::{self, Band};
use crate::pretrain;
use crate::results::Stat;
use crate::sweep::{Progress, Shared};

/// What `rsca experiment adaptation` runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptationOptions {
    /// environment ids
    pub envs: Vec<String>,
    /// seeds per environment
    pub seeds: usize,
    /// nominal decisions the aged session plays before the change (after its calibration)
    pub age: usize,
    /// decisions after the change
    pub after: usize,
    /// decisions per point of the curve
    pub window: usize,
    /// test-sized (small pre-training, `age` and `after` as given)
    pub quick: bool,
}

impl AdaptationOptions {
    /// The defaults: every stress environment, 2 seeds, age 200,000, 5,000 decisions after
    /// the change in windows of 250; `quick`: 1 seed, age 3,000, 1,000 after, windows of 100.
    pub fn new(quick: bool) -> Self {
        AdaptationOptions {
            envs: crate::detection::ENVS
                .iter()
                .filter(|e| crate::detection::stress_range(e).is_some())
                .map(|e| e.to_string())
                .collect(),
            seeds: if quick { 1 } else { 2 },
            age: if quick { 3_000 } else { 200_000 },
            after: if quick { 1_000 } else { 5_000 },
            window: if quick { 100 } else { 250 },
            quick,
        }
    }

    /// The command line that reproduces it.
    pub fn command(&self) -> String {
        let mut c = format!(
            "rsca experiment adaptation --seeds {} --age {} --after {}",
            self.seeds, self.age, self.after
        );
        if self.quick {
            c.push_str(" --quick");
        }
        c
    }
}

/// One session's curve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    /// environment id
    pub env: String,
    /// seed
    pub seed: u64,
    /// nominal decisions played before the change beyond the lifecycle (0 = fresh)
    pub age: usize,
    /// the session's decisions when the physics changed (lifecycle included)
    pub decisions_at_change: u64,
    /// median one-step error of the last window before the change
    pub nominal_error: f64,
    /// median one-step error per window after the change
    pub errors: Vec<f64>,
}

/// Per environment: both curves' means over seeds and their ratio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptationRow {
    /// environment id
    pub env: String,
    /// the knob and multiplier of the change
    pub shift: String,
    /// fresh sessions: mean error after the change (over windows), per seed
    pub fresh: Stat,
    /// aged sessions, the same
    pub aged: Stat,
    /// fresh: the first window's error over the last window's (> 1: it learned)
    pub fresh_learned: Stat,
    /// aged, the same
    pub aged_learned: Stat,
    /// mean of aged / fresh over seeds: 1 = adapts alike
    pub aged_over_fresh: Stat,
}

/// `adaptation/summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AdaptationSummary {
    /// "adaptation"
    pub experiment: String,
    /// the command that reproduces it
    pub command: String,
    /// the options
    pub options: AdaptationOptions,
    /// per environment
    pub rows: Vec<AdaptationRow>,
    /// every session's curve
    pub curves: Vec<Curve>,
}

/// The change each environment gets: the middle of its stress range.
pub fn change(env: &str) -> Option<(&'static str, f64)> {
    crate::detection::stress_range(env).map(|(knob, top)| (knob, 1.0 + (top - 1.0) / 2.0))
}

/// The RMS over Δs dimensions of the ensemble mean's one-step error for `(s, a) → next`, in
/// the model's standardised units.
fn one_step_error(agent: &RscaAgent, s: &[f32], a: &[f32], next: &[f32], ws: &mut Work) -> f64 {
    let ens = agent.ensemble();
    let o = s.len();
    let k = ens.members();
    ws.mean.clear();
    ws.mean.resize(o, 0.0);
    for m in 0..k {
        ws.state.clear();
        ws.state.extend_from_slice(s);
        ens.advance(
            m,
            &mut ws.state,
            a,
            1,
            &mut ws.scratch,
            &mut [0.0],
            &mut [0.0],
        );
        for (x, p) in ws.mean.iter_mut().zip(&ws.state) {
            *x += *p as f64 / k as f64;
        }
    }
    let std = &ens.normaliser().out_std;
    let ss: f64 = (0..o)
        .map(|d| (ws.mean[d] - next[d] as f64) / std[d] as f64)
        .map(|z| z * z)
        .sum();
    (ss / o as f64).sqrt()
}

#[derive(Default)]
struct Work {
    mean: Vec<f64>,
    state: Vec<f32>,
    scratch: EnsembleScratch,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Plays `decisions` decisions of whole episodes (the last one is cut there) with `agent` on
/// `env`; `measure` gets every transition's one-step error before the agent learns from it.
fn play(
    agent: &mut RscaAgent,
    env: &mut dyn Env,
    cap: usize,
    decisions: usize,
    episodes: &mut u64,
    episode_seed: u64,
    mut measure: impl FnMut(f64),
) -> Result<(), LabError> {
    let o = env.obs_dim();
    let (mut obs, mut prev) = (vec![0.0f32; o], vec![0.0f32; o]);
    let mut ws = Work::default();
    let mut n = 0usize;
    while n < decisions {
        env.reset(Some(episode_seed.wrapping_add(*episodes)), &mut obs);
        *episodes += 1;
        let mut d = agent.reset(&obs, None)?;
        let mut t = 0usize;
        loop {
            prev.copy_from_slice(&obs);
            let action = d.action().to_vec();
            let out = env.step(&action, &mut obs)?;
            measure(one_step_error(agent, &prev, &action, &obs, &mut ws));
            t += 1;
            n += 1;
            let truncated = out.truncated || t >= cap || n >= decisions;
            d = agent.step(&StepInput {
                obs: &obs,
                reward: out.reward as f32,
                terminated: out.terminated,
                truncated,
                difficulty: 1.0,
                client_action: None,
            })?;
            if d.done {
                break;
            }
        }
    }
    Ok(())
}

/// One session: the daemon's lifecycle, `age` nominal decisions, the change, `after` more.
/// `config` must be resolved ([`SweepConfig::resolved`]: the environment's task).
pub fn run_one(
    config: &SweepConfig,
    shared: &Shared,
    seed: u64,
    age: usize,
    after: usize,
    window: usize,
) -> Result<Curve, LabError> {
    let pre = shared.pretrained(config, seed)?;
    let mut env = pretrain::make_env(config)?;
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    let mut agent_cfg = config.agent.clone();
    agent_cfg.seed = seed;
    let mut agent = pretrain::lab_agent(config, agent_cfg, env.as_ref(), &pre)?;
    let episode_seed = seed.wrapping_mul(100_003).wrapping_add(47);
    let mut episodes = 0u64;
    // The aged session's nominal life, and for both the window just before the change.
    let mut before = Vec::with_capacity(window);
    let nominal = age + window;
    let mut i = 0usize;
    play(
        &mut agent,
        env.as_mut(),
        cap,
        nominal,
        &mut episodes,
        episode_seed,
        |e| {
            if i >= age {
                before.push(e);
            }
            i += 1;
        },
    )?;
    let decisions_at_change = agent.counters().decisions;
    let (knob, m) = change(&config.env)
        .ok_or_else(|| LabError::Invalid(format!("{} has no stress range", config.env)))?;
    env.set_knob(knob, m)?;
    let mut errs = Vec::with_capacity(after);
    play(
        &mut agent,
        env.as_mut(),
        cap,
        after,
        &mut episodes,
        episode_seed,
        |e| errs.push(e),
    )?;
    let errors = errs.chunks_mut(window.max(1)).map(median).collect();
    Ok(Curve {
        env: config.env.clone(),
        seed,
        age,
        decisions_at_change,
        nominal_error: median(&mut before),
        errors,
    })
}

/// What [`run`] wrote.
#[derive(Debug, Clone)]
pub struct AdaptationOutput {
    /// the summary
    pub summary: AdaptationSummary,
    /// every file written
    pub files: Vec<PathBuf>,
}

/// Runs the experiment into `out/adaptation/`.
pub fn run(
    opts: &AdaptationOptions,
    out: &Path,
    shared: &Shared,
    progress: &dyn Progress,
) -> Result<AdaptationOutput, LabError> {
    if opts.window == 0 || opts.after < opts.window {
        return Err(LabError::Invalid(format!(
            "--after ({}) must hold at least one window ({})",
            opts.after, opts.window
        )));
    }
    let dir = out.join("adaptation");
    fs::create_dir_all(&dir).map_err(|e| LabError::io(&dir, e))?;
    let configs: Vec<SweepConfig> = opts
        .envs
        .iter()
        .map(|e| {
            let mut c = SweepConfig {
                env: e.clone(),
                ..SweepConfig::default()
            };
            if opts.quick {
                c = c.quick();
            }
            c.lifecycle = LabLifecycle::Daemon;
            // The environment's task, levels and episode cap (SweepConfig::default is
            // CartPole's).
            c.resolved().map_err(LabError::from)
        })
        .collect::<Result<_, _>>()?;
    let mut jobs = Vec::new();
    for (ci, _) in configs.iter().enumerate() {
        for s in 0..opts.seeds as u64 {
            for age in [opts.age, 0] {
                jobs.push((ci, s, age));
            }
        }
    }
    // One unit per 1,000 decisions (the aged sessions dominate).
    let units = |age: usize| ((age + opts.after) / 1000).max(1) as u64;
    progress.start(jobs.iter().map(|j| units(j.2)).sum());
    let curves: Vec<Curve> = jobs
        .par_iter()
        .map(|&(ci, s, age)| {
            let c = run_one(&configs[ci], shared, s, age, opts.after, opts.window);
            progress.advance(
                units(age),
                &format!("{} seed {s} age {age}", configs[ci].env),
            );
            c
        })
        .collect::<Result<_, _>>()?;
    let mut rows = Vec::new();
    let mut files = Vec::new();
    for c in &configs {
        let of = |aged: bool| -> Vec<&Curve> {
            curves
                .iter()
                .filter(|x| x.env == c.env && (x.age > 0) == aged)
                .collect()
        };
        let (fresh, aged) = (of(false), of(true));
        let mean = |x: &Curve| x.errors.iter().sum::<f64>() / x.errors.len().max(1) as f64;
        let learned = |x: &Curve| match (x.errors.first(), x.errors.last()) {
            (Some(a), Some(b)) if *b > 0.0 => a / b,
            _ => f64::NAN,
        };
        let (knob, m) = change(&c.env).unwrap_or(("", f64::NAN));
        rows.push(AdaptationRow {
            env: c.env.clone(),
            shift: format!("{knob}×{m}"),
            fresh: Stat::of(fresh.iter().map(|x| mean(x)).collect()),
            aged: Stat::of(aged.iter().map(|x| mean(x)).collect()),
            fresh_learned: Stat::of(fresh.iter().map(|x| learned(x)).collect()),
            aged_learned: Stat::of(aged.iter().map(|x| learned(x)).collect()),
            aged_over_fresh: Stat::of(
                aged.iter()
                    .zip(&fresh)
                    .map(|(a, f)| mean(a) / mean(f))
                    .collect(),
            ),
        });
        let band = |label: String, v: &[&Curve]| {
            let n = v.iter().map(|x| x.errors.len()).min().unwrap_or(0);
            let x = (0..n).map(|i| ((i + 1) * opts.window) as f64).collect();
            let stats: Vec<Stat> = (0..n)
                .map(|i| Stat::of(v.iter().map(|c| c.errors[i]).collect()))
                .collect();
            Band {
                label,
                x,
                mean: stats.iter().map(|s| s.mean).collect(),
                sem: stats.iter().map(|s| s.sem).collect(),
            }
        };
        let short = c.env.split('-').next().unwrap_or(&c.env).to_lowercase();
        let path = dir.join(format!("{short}.png"));
        plot::lines_png(
            &path,
            &format!(
                "{} {knob} ×{m}: one-step model error after the change",
                c.env
            ),
            "decisions after the change",
            "median one-step error (standardised RMS)",
            &[
                band("fresh session".into(), &fresh),
                band(format!("session {} decisions old", opts.age), &aged),
            ],
            None,
        )?;
        files.push(path);
    }
    let summary = AdaptationSummary {
        experiment: "adaptation".into(),
        command: opts.command(),
        options: opts.clone(),
        rows,
        curves,
    };
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| LabError::Invalid(e.to_string()))?;
    let p = dir.join("summary.json");
    fs::write(&p, json + "\n").map_err(|e| LabError::io(&p, e))?;
    files.push(p);
    Ok(AdaptationOutput { summary, files })
}
