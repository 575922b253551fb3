//! Aggregation over seeds and the run directory: `config.toml`, `levels.csv`,
//! `summary.json` (deterministic for a seed: no wall times in it), `timing.json` (wall times
//! and latency percentiles, which vary run to run) and PNG plots.

use std::fs;
use std::path::{Path, PathBuf};

use rsca_core::gate::Selection;
use rsca_core::metrics;
use rsca_core::uncertainty::{self, Calibration, Reference, Signal};

// What a summary written before the gate's signals existed ran: the paper's gate.
fn default_signal() -> Signal {
    Signal::Disagreement
}
fn default_calibration() -> Calibration {
    Calibration::None
}
fn default_quantile() -> f64 {
    0.99
}
fn default_selection() -> Selection {
    Selection::Sample
}
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::Schedule;
use crate::plot::{self, Band};
use crate::pretrain::PretrainReport;
use crate::protocol::{Phase, RunRecord};
use crate::sweep::{SweepOutput, SweepRecords};

/// Mean, standard error and the per-seed values of one metric. An undefined value (NaN) is
/// written as JSON `null` and read back as NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// mean over seeds
    #[serde(deserialize_with = "null_as_nan")]
    pub mean: f64,
    /// standard error of the mean over seeds
    #[serde(deserialize_with = "null_as_nan")]
    pub sem: f64,
    /// one value per seed
    #[serde(deserialize_with = "nulls_as_nan")]
    pub per_seed: Vec<f64>,
}

/// serde_json writes a non-finite f64 as `null`; this reads `null` back as NaN.
pub fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn nulls_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    Ok(Vec::<Option<f64>>::deserialize(d)?
        .into_iter()
        .map(|x| x.unwrap_or(f64::NAN))
        .collect())
}

/// One level of one phase over seeds (`summary.json`'s `per_level`): what the report reads
/// for failure rates by phase (§5.5's boundary hesitation) and curves against difficulty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LevelSummary {
    /// load, unload or random
    pub phase: Phase,
    /// difficulty level
    pub level: f64,
    /// Slow Mode activation σ(Δ) (the gate's choice)
    pub activation: Stat,
    /// fraction of decisions the H-layer executed
    pub h_rate: Stat,
    /// H-layer calls at this level (the compute the level cost)
    #[serde(default = "Stat::missing")]
    pub h_calls: Stat,
    /// fraction of episodes below the failure threshold
    pub failure_rate: Stat,
    /// mean episode return
    pub mean_return: Stat,
    /// mode switches per episode
    pub chatter: Stat,
    /// mean U(s)
    pub u: Stat,
    /// mean surprise S
    #[serde(default = "Stat::missing")]
    pub surprise: Stat,
    /// mean gate input x (the calibrated signal)
    #[serde(default = "Stat::missing")]
    pub signal: Stat,
    /// the buffer's mean difficulty tag when the level ended (App. E)
    pub buffer_mean_difficulty: Stat,
    /// episodes over all seeds
    pub episodes: usize,
}

impl Stat {
    /// A figure a summary written by an older version does not have: NaN, no seeds.
    pub fn missing() -> Stat {
        Stat {
            mean: f64::NAN,
            sem: f64::NAN,
            per_seed: vec![],
        }
    }

    /// From per-seed values (non-finite values are kept in `per_seed` but skipped in the mean).
    pub fn of(per_seed: Vec<f64>) -> Stat {
        let finite: Vec<f64> = per_seed.iter().copied().filter(|x| x.is_finite()).collect();
        let (mean, sem) = metrics::mean_sem(&finite).unwrap_or((f64::NAN, f64::NAN));
        Stat {
            mean,
            sem,
            per_seed,
        }
    }
}

/// The paired Wilcoxon signed-rank test of loading vs unloading activation at matched levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WilcoxonSummary {
    /// non-zero pairs
    pub n: usize,
    /// min(W+, W−)
    pub statistic: f64,
    /// two-sided p-value
    pub p_value: f64,
    /// "exact" or "normal"
    pub method: String,
}

/// The Full-Ensemble baseline's figures for the same seeds and levels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BaselineSummary {
    /// mean episode return
    pub mean_return: Stat,
    /// failure rate
    pub failure_rate: Stat,
    /// H-layer calls per seed
    pub h_layer_calls: Stat,
}

/// Pre-training measurements over seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainSummary {
    /// random-policy transitions per seed
    pub transitions: usize,
    /// best validation MSE (standardised Δs), mean over members
    pub ensemble_val_mse: Stat,
    /// epochs to early stop, mean over members
    pub ensemble_epochs: Stat,
    /// CEM's return at nominal difficulty (first distillation round)
    pub cem_nominal_return: Stat,
    /// the distilled L-layer's return at nominal difficulty
    pub l_layer_nominal_return: Stat,
    /// the calibration reference at the sweep's quantile (absent in summaries written before
    /// the reference existed)
    #[serde(default)]
    pub calibration: Option<CalibrationSummary>,
}

/// The nominal reference over seeds (`rsca_core::uncertainty::Reference`, SPEC §3 [project]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibrationSummary {
    /// held-out transitions per seed
    pub transitions: usize,
    /// the reference quantile q
    pub quantile: f64,
    /// Q_q of the disagreement D
    pub disagreement: Stat,
    /// Q_q of the surprise S
    pub surprise: Stat,
    /// the median of S at nominal
    pub surprise_median: Stat,
    /// the ensemble's nominal one-step error (rms over Δs dimensions, standardised units)
    pub nominal_error: Stat,
}

/// Every metric of SPEC §6 for one sweep (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// environment id
    pub env: String,
    /// gate variant
    pub gate: String,
    /// β
    pub beta: f64,
    /// τ
    pub tau: f64,
    /// k
    pub k: f64,
    /// the gate's signal (`disagreement` in summaries written before signals existed)
    #[serde(default = "default_signal")]
    pub signal: Signal,
    /// the signal's calibration
    #[serde(default = "default_calibration")]
    pub calibration: Calibration,
    /// the calibration's reference quantile q
    #[serde(default = "default_quantile")]
    pub quantile: f64,
    /// how α becomes a mode
    #[serde(default = "default_selection")]
    pub selection: Selection,
    /// observation noise σ on the ensemble's inputs
    pub obs_noise: f64,
    /// replay capacity
    pub buffer_size: usize,
    /// seeds run
    pub seeds: Vec<u64>,
    /// the knob the levels multiply (`null`: the SPEC §6 difficulty level)
    #[serde(default)]
    pub knob: Option<String>,
    /// ascending levels
    pub levels: Vec<f64>,
    /// episodes per level and phase
    pub episodes_per_level: usize,
    /// how the difficulty moved (`forward_backward` or `random_per_episode`)
    #[serde(default)]
    pub schedule: Schedule,
    /// Eq. 7 per seed
    pub hysteresis_area: Stat,
    /// loading vs unloading activation (seed means) at matched levels
    pub hysteresis_wilcoxon: Option<WilcoxonSummary>,
    /// fraction of decisions in Slow Mode (the gate's choice)
    pub activation_rate: Stat,
    /// … during loading
    pub activation_rate_load: Stat,
    /// … during unloading
    pub activation_rate_unload: Stat,
    /// mode switches per episode
    pub chatter_per_episode: Stat,
    /// mean environment return per episode
    pub mean_return: Stat,
    /// fraction of episodes below the failure threshold
    pub failure_rate: Stat,
    /// … during loading
    pub failure_rate_load: Stat,
    /// … during unloading
    pub failure_rate_unload: Stat,
    /// the failure threshold used (`None`, `null` in JSON: failure is not defined by return)
    pub failure_threshold: Option<f64>,
    /// H-layer calls per seed
    pub h_layer_calls: Stat,
    /// decisions per seed
    pub decisions: Stat,
    /// 1 − H calls / H calls of the Full Ensemble, per seed
    pub compute_savings: Option<Stat>,
    /// mean return / Full Ensemble's mean return, per seed
    pub return_ratio_to_full_ensemble: Option<Stat>,
    /// the Full Ensemble baseline
    pub full_ensemble: Option<BaselineSummary>,
    /// mean U at the top level (loading) / mean U at the nominal level (loading) − 1
    pub ood_variance_increase: Stat,
    /// mean U at the nominal level, loading
    pub u_nominal: Stat,
    /// mean U at the top level, loading
    pub u_max_level: Stat,
    /// ⌈ln τ / ln β⌉ (App. L), if defined for this β, τ
    pub survival_margin_analytic: Option<u32>,
    /// mean steps α stays ≥ τ after α_raw drops below 0.5 while in Slow Mode (first seed's trace)
    pub survival_margin_measured: Option<f64>,
    /// the buffer's mean difficulty tag at the end of unloading (App. E)
    pub buffer_mean_difficulty_at_end: Stat,
    /// (buffer mean − nominal level) / nominal level at the end of unloading
    pub buffer_lag_at_end: Stat,
    /// every level of every phase (the main agent), in visiting order
    #[serde(default)]
    pub per_level: Vec<LevelSummary>,
    /// pre-training
    pub pretrain: PretrainSummary,
}

/// Wall times and latency percentiles (`timing.json`): not deterministic, so kept apart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Timing {
    /// whole command, seconds
    pub wall_time_s: f64,
    /// pre-training (all seeds in parallel), seconds
    pub pretrain_s: f64,
    /// CEM per Slow-Mode step, µs: median
    pub plan_median_us: f64,
    /// CEM per Slow-Mode step, µs: 99th percentile
    pub plan_p99_us: f64,
    /// CEM per step of the Full-Ensemble baseline (plans every step), µs: median
    pub full_ensemble_plan_median_us: f64,
    /// … 99th percentile
    pub full_ensemble_plan_p99_us: f64,
    /// whole agent step, µs: median
    pub step_median_us: f64,
    /// whole agent step, µs: 99th percentile
    pub step_p99_us: f64,
    /// whole agent step, µs: mean (the per-step compute cost, online training included)
    pub step_mean_us: f64,
    /// whole step of the Full-Ensemble baseline, µs: mean
    pub full_ensemble_step_mean_us: f64,
    /// rayon threads
    pub threads: usize,
}

fn percentile(v: &mut [f32], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_unstable_by(f32::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i] as f64
}

/// The loading curve and the unloading curve (both ascending in level) of one value; a phase
/// the run does not have gives an empty curve.
fn curves(r: &RunRecord, f: impl Fn(&crate::protocol::LevelRecord) -> f64) -> (Vec<f64>, Vec<f64>) {
    let curve = |phase: Phase| {
        let mut v: Vec<&crate::protocol::LevelRecord> =
            r.levels.iter().filter(|l| l.phase == phase).collect();
        v.sort_by(|a, b| a.level.total_cmp(&b.level));
        v.into_iter().map(&f).collect::<Vec<f64>>()
    };
    (curve(Phase::Load), curve(Phase::Unload))
}

fn totals(r: &RunRecord, phase: Option<Phase>, threshold: f64) -> (f64, f64, f64, f64) {
    let (mut slow, mut dec, mut fails, mut eps, mut ret, mut sw) =
        (0usize, 0usize, 0usize, 0usize, 0.0, 0usize);
    for l in r
        .levels
        .iter()
        .filter(|l| phase.is_none_or(|p| p == l.phase))
    {
        dec += l.decisions;
        for e in &l.episodes {
            slow += e.slow_proposed;
            fails += usize::from(e.ret < threshold);
            eps += 1;
            ret += e.ret;
            sw += e.switches;
        }
    }
    // Undefined (NaN) for a phase the run does not have.
    let per = |x: f64, n: usize| if n == 0 { f64::NAN } else { x / n as f64 };
    (
        per(slow as f64, dec),
        per(fails as f64, eps),
        per(ret, eps),
        per(sw as f64, eps),
    )
}

/// Aggregates a sweep into its [`Summary`].
pub fn summarise(rec: &SweepRecords) -> Summary {
    let c = &rec.config;
    let n = rec.levels.len();
    let thr = c.failure_threshold.unwrap_or(f64::NEG_INFINITY);
    let mut area = vec![];
    let (mut act, mut act_l, mut act_u) = (vec![], vec![], vec![]);
    let (mut fail, mut fail_l, mut fail_u) = (vec![], vec![], vec![]);
    let (mut ret, mut chat, mut hc, mut decs) = (vec![], vec![], vec![], vec![]);
    let (mut ood, mut u_in, mut u_out, mut buf_end, mut lag) =
        (vec![], vec![], vec![], vec![], vec![]);
    let mut load_mean = vec![0.0; n];
    let mut unload_mean = vec![0.0; n];
    for r in &rec.main {
        let (load, unload) = curves(r, |l| l.activation());
        area.push(metrics::hysteresis_area(&rec.levels, &load, &unload).unwrap_or(f64::NAN));
        for i in 0..n {
            load_mean[i] += load.get(i).copied().unwrap_or(f64::NAN) / rec.main.len() as f64;
            unload_mean[i] += unload.get(i).copied().unwrap_or(f64::NAN) / rec.main.len() as f64;
        }
        let (a, f, rt, ch) = totals(r, None, thr);
        act.push(a);
        fail.push(f);
        ret.push(rt);
        chat.push(ch);
        let (a, f, _, _) = totals(r, Some(Phase::Load), thr);
        act_l.push(a);
        fail_l.push(f);
        let (a, f, _, _) = totals(r, Some(Phase::Unload), thr);
        act_u.push(a);
        fail_u.push(f);
        hc.push(r.h_calls as f64);
        decs.push(r.decisions as f64);
        // Nominal and top level of the loading phase (of the grid for a random schedule).
        let (ui, uo) = match c.schedule {
            Schedule::ForwardBackward => (r.levels[0].mean_u(), r.levels[n - 1].mean_u()),
            Schedule::RandomPerEpisode => (
                r.levels.first().map_or(f64::NAN, |l| l.mean_u()),
                r.levels.last().map_or(f64::NAN, |l| l.mean_u()),
            ),
        };
        u_in.push(ui);
        u_out.push(uo);
        ood.push(metrics::ood_variance_increase(&[ui], &[uo]).unwrap_or(f64::NAN));
        let end = r
            .levels
            .last()
            .map(|l| l.buffer_mean_difficulty)
            .unwrap_or(f64::NAN);
        buf_end.push(end);
        // The §6.3 lag is defined at the end of unloading, back at nominal difficulty.
        lag.push(match c.schedule {
            Schedule::ForwardBackward => (end - rec.levels[0]) / rec.levels[0],
            Schedule::RandomPerEpisode => f64::NAN,
        });
    }
    let wilcoxon = metrics::wilcoxon_signed_rank(&load_mean, &unload_mean)
        .ok()
        .map(|w| WilcoxonSummary {
            n: w.n,
            statistic: w.statistic,
            p_value: w.p_value,
            method: format!("{:?}", w.method).to_lowercase(),
        });
    let (savings, ratio, baseline) = match &rec.full {
        Some(full) => {
            let sav = rec
                .main
                .iter()
                .zip(full)
                .map(|(m, f)| metrics::compute_savings(m.h_calls, f.h_calls).unwrap_or(f64::NAN))
                .collect();
            let fr: Vec<f64> = full.iter().map(|f| totals(f, None, thr).2).collect();
            let rat = ret.iter().zip(&fr).map(|(a, b)| a / b).collect();
            let base = BaselineSummary {
                mean_return: Stat::of(fr),
                failure_rate: Stat::of(full.iter().map(|f| totals(f, None, thr).1).collect()),
                h_layer_calls: Stat::of(full.iter().map(|f| f.h_calls as f64).collect()),
            };
            (Some(Stat::of(sav)), Some(Stat::of(rat)), Some(base))
        }
        None => (None, None, None),
    };
    let measured = rec
        .main
        .first()
        .and_then(|r| r.trace.as_ref())
        .and_then(|t| {
            let raw: Vec<f64> = t.alpha_raw.iter().map(|&x| x as f64).collect();
            let a: Vec<f64> = t.alpha.iter().map(|&x| x as f64).collect();
            metrics::survival_margin_measured(&raw, &a, c.agent.gate.tau)
                .ok()
                .flatten()
        });
    let p = &rec.pretrain;
    let mean_of = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>() / v.len().max(1) as f64;
    Summary {
        env: c.env.clone(),
        gate: format!("{:?}", c.agent.gate.kind).to_lowercase(),
        beta: c.agent.gate.beta,
        tau: c.agent.gate.tau,
        k: c.agent.gate.k,
        signal: c.agent.gate.signal,
        calibration: c.agent.gate.calibration,
        quantile: c.agent.gate.quantile,
        selection: c.agent.gate.selection,
        obs_noise: c.agent.obs_noise as f64,
        buffer_size: c.agent.replay_capacity,
        seeds: (0..c.seeds as u64).map(|i| c.first_seed + i).collect(),
        knob: c.knob.clone(),
        levels: rec.levels.clone(),
        episodes_per_level: c.episodes_per_level,
        schedule: c.schedule,
        hysteresis_area: Stat::of(area),
        hysteresis_wilcoxon: wilcoxon,
        activation_rate: Stat::of(act),
        activation_rate_load: Stat::of(act_l),
        activation_rate_unload: Stat::of(act_u),
        chatter_per_episode: Stat::of(chat),
        mean_return: Stat::of(ret),
        failure_rate: Stat::of(fail),
        failure_rate_load: Stat::of(fail_l),
        failure_rate_unload: Stat::of(fail_u),
        failure_threshold: c.failure_threshold,
        h_layer_calls: Stat::of(hc),
        decisions: Stat::of(decs),
        compute_savings: savings,
        return_ratio_to_full_ensemble: ratio,
        full_ensemble: baseline,
        ood_variance_increase: Stat::of(ood),
        u_nominal: Stat::of(u_in),
        u_max_level: Stat::of(u_out),
        survival_margin_analytic: metrics::survival_margin_analytic(
            c.agent.gate.beta,
            c.agent.gate.tau,
        )
        .ok(),
        survival_margin_measured: measured,
        buffer_mean_difficulty_at_end: Stat::of(buf_end),
        buffer_lag_at_end: Stat::of(lag),
        per_level: level_summaries(&rec.main, thr),
        pretrain: PretrainSummary {
            transitions: c.pretrain.transitions,
            ensemble_val_mse: Stat::of(p.iter().map(|r| mean_of(&r.fit.val_mse)).collect()),
            ensemble_epochs: Stat::of(
                p.iter()
                    .map(|r| {
                        r.fit.epochs.iter().sum::<usize>() as f64 / r.fit.epochs.len().max(1) as f64
                    })
                    .collect(),
            ),
            cem_nominal_return: Stat::of(p.iter().map(|r| r.cem_nominal_return).collect()),
            l_layer_nominal_return: Stat::of(p.iter().map(|r| r.l_layer_nominal_return).collect()),
            calibration: calibration_summary(p, c.agent.gate.quantile),
        },
    }
}

/// The seeds' references at quantile `q`.
fn calibration_summary(p: &[PretrainReport], q: f64) -> Option<CalibrationSummary> {
    let first = p.first()?;
    let of = |f: &dyn Fn(&Reference) -> f64| Stat::of(p.iter().map(|r| f(&r.reference)).collect());
    Some(CalibrationSummary {
        transitions: first.reference.transitions,
        quantile: q,
        disagreement: of(&|r| r.disagreement_quantile(q)),
        surprise: of(&|r| r.surprise_quantile(q)),
        surprise_median: of(&|r| uncertainty::quantile(&r.surprise, 0.5)),
        nominal_error: of(&|r| r.nominal_error()),
    })
}

/// [`LevelSummary`] of every record index of `runs` (all runs share one plan shape).
fn level_summaries(runs: &[RunRecord], threshold: f64) -> Vec<LevelSummary> {
    let Some(first) = runs.first() else {
        return vec![];
    };
    (0..first.levels.len())
        .map(|i| {
            let col = |f: &dyn Fn(&crate::protocol::LevelRecord) -> f64| {
                Stat::of(runs.iter().map(|r| f(&r.levels[i])).collect())
            };
            LevelSummary {
                phase: first.levels[i].phase,
                level: first.levels[i].level,
                activation: col(&|l| l.activation()),
                h_rate: col(&|l| l.h_rate()),
                h_calls: col(&|l| l.episodes.iter().map(|e| e.slow_executed as f64).sum()),
                failure_rate: col(&|l| l.failure_rate(threshold)),
                mean_return: col(&|l| l.mean_return()),
                chatter: col(&|l| l.chatter()),
                u: col(&|l| l.mean_u()),
                surprise: col(&|l| l.mean_surprise()),
                signal: col(&|l| l.mean_signal()),
                buffer_mean_difficulty: col(&|l| l.buffer_mean_difficulty),
                episodes: runs.iter().map(|r| r.levels[i].episodes.len()).sum(),
            }
        })
        .collect()
}

/// One row of `levels.csv`.
#[derive(Debug, Clone, Serialize)]
struct LevelRow {
    variant: &'static str,
    phase: &'static str,
    level: f64,
    activation_mean: f64,
    activation_sem: f64,
    h_rate_mean: f64,
    return_mean: f64,
    return_sem: f64,
    failure_rate: f64,
    chatter_per_episode: f64,
    u_mean: f64,
    u_sem: f64,
    alpha_mean: f64,
    buffer_mean_difficulty: f64,
    episodes: usize,
    decisions: usize,
}

fn level_rows(variant: &'static str, runs: &[RunRecord], threshold: f64) -> Vec<LevelRow> {
    let Some(first) = runs.first() else {
        return vec![];
    };
    (0..first.levels.len())
        .map(|i| {
            // Seeds without a value at this level (an empty grid point) are left out.
            let col = |f: &dyn Fn(&crate::protocol::LevelRecord) -> f64| -> (f64, f64) {
                let s = Stat::of(runs.iter().map(|r| f(&r.levels[i])).collect());
                (s.mean, s.sem)
            };
            let l0 = &first.levels[i];
            let (am, asem) = col(&|l| l.activation());
            let (rm, rsem) = col(&|l| l.mean_return());
            let (um, usem) = col(&|l| l.mean_u());
            LevelRow {
                variant,
                phase: l0.phase.name(),
                level: l0.level,
                activation_mean: am,
                activation_sem: asem,
                h_rate_mean: col(&|l| l.h_rate()).0,
                return_mean: rm,
                return_sem: rsem,
                failure_rate: col(&|l| l.failure_rate(threshold)).0,
                chatter_per_episode: col(&|l| l.chatter()).0,
                u_mean: um,
                u_sem: usem,
                alpha_mean: col(&|l| l.mean_alpha()).0,
                buffer_mean_difficulty: col(&|l| l.buffer_mean_difficulty).0,
                episodes: runs.iter().map(|r| r.levels[i].episodes.len()).sum(),
                decisions: runs.iter().map(|r| r.levels[i].decisions).sum(),
            }
        })
        .collect()
}

fn band(
    label: &str,
    rows: &[&LevelRow],
    mean: impl Fn(&LevelRow) -> f64,
    sem: impl Fn(&LevelRow) -> f64,
) -> Band {
    let mut rs: Vec<&&LevelRow> = rows.iter().collect();
    rs.sort_by(|a, b| a.level.total_cmp(&b.level));
    Band {
        label: label.to_string(),
        x: rs.iter().map(|r| r.level).collect(),
        mean: rs.iter().map(|r| mean(r)).collect(),
        sem: rs.iter().map(|r| sem(r)).collect(),
    }
}

/// Writes the run directory and returns the summary and the files written.
pub fn write(rec: &SweepRecords, out: &Path) -> Result<SweepOutput, LabError> {
    fs::create_dir_all(out).map_err(|e| LabError::io(out, e))?;
    let mut files: Vec<PathBuf> = vec![];
    let put = |name: &str, text: &str| -> Result<PathBuf, LabError> {
        let p = out.join(name);
        fs::write(&p, text).map_err(|e| LabError::io(&p, e))?;
        Ok(p)
    };
    let c = &rec.config;
    files.push(put("config.toml", &c.to_toml())?);

    let thr = c.failure_threshold.unwrap_or(f64::NEG_INFINITY);
    let mut rows = level_rows("rsca", &rec.main, thr);
    if let Some(full) = &rec.full {
        rows.extend(level_rows("full_ensemble", full, thr));
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    for r in &rows {
        w.serialize(r)
            .map_err(|e| LabError::Invalid(e.to_string()))?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put("levels.csv", &String::from_utf8_lossy(&bytes))?);

    let summary = summarise(rec);
    let json =
        serde_json::to_string_pretty(&summary).map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put("summary.json", &(json + "\n"))?);

    let mut plan: Vec<f32> = rec
        .main
        .iter()
        .flat_map(|r| r.plan_us.iter().copied())
        .collect();
    let mut step: Vec<f32> = rec
        .main
        .iter()
        .flat_map(|r| r.step_us.iter().copied())
        .collect();
    let mut full_plan: Vec<f32> = rec
        .full
        .iter()
        .flatten()
        .flat_map(|r| r.plan_us.iter().copied())
        .collect();
    let full_step: Vec<f32> = rec
        .full
        .iter()
        .flatten()
        .flat_map(|r| r.step_us.iter().copied())
        .collect();
    let mean = |v: &[f32]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().map(|&x| f64::from(x)).sum::<f64>() / v.len() as f64
        }
    };
    let timing = Timing {
        step_mean_us: mean(&step),
        full_ensemble_step_mean_us: mean(&full_step),
        wall_time_s: rec.wall_seconds,
        pretrain_s: rec.pretrain_seconds,
        plan_median_us: percentile(&mut plan, 0.5),
        plan_p99_us: percentile(&mut plan, 0.99),
        full_ensemble_plan_median_us: percentile(&mut full_plan, 0.5),
        full_ensemble_plan_p99_us: percentile(&mut full_plan, 0.99),
        step_median_us: percentile(&mut step, 0.5),
        step_p99_us: percentile(&mut step, 0.99),
        threads: rayon::current_num_threads(),
    };
    let tj = serde_json::to_string_pretty(&timing).map_err(|e| LabError::Invalid(e.to_string()))?;
    files.push(put("timing.json", &(tj + "\n"))?);

    // Plots.
    let rows_of = |phase: &str, variant: &str| -> Vec<&LevelRow> {
        rows.iter()
            .filter(|r| r.phase == phase && r.variant == variant)
            .collect()
    };
    let x_label = level_label(&c.env);
    let title = format!(
        "{} {} gate, beta={}, tau={} ({} seeds)",
        c.env, summary.gate, c.agent.gate.beta, c.agent.gate.tau, c.seeds
    );
    // The phases this schedule has, with their legend names.
    let phases: &[(&str, &str)] = match c.schedule {
        Schedule::ForwardBackward => &[("load", "loading"), ("unload", "unloading")],
        Schedule::RandomPerEpisode => &[("random", "random level per episode")],
    };
    if c.schedule == Schedule::ForwardBackward {
        let (load, unload) = (rows_of("load", "rsca"), rows_of("unload", "rsca"));
        let p = out.join("hysteresis_loop.png");
        plot::hysteresis_loop_png(
            &p,
            &title,
            x_label,
            &band(
                "loading",
                &load,
                |r| r.activation_mean,
                |r| r.activation_sem,
            ),
            &band(
                "unloading",
                &unload,
                |r| r.activation_mean,
                |r| r.activation_sem,
            ),
            summary
                .hysteresis_area
                .mean
                .is_finite()
                .then_some(summary.hysteresis_area.mean),
        )?;
        files.push(p);
    } else {
        let p = out.join("activation.png");
        let series: Vec<Band> = phases
            .iter()
            .map(|(ph, name)| {
                band(
                    name,
                    &rows_of(ph, "rsca"),
                    |r| r.activation_mean,
                    |r| r.activation_sem,
                )
            })
            .collect();
        plot::lines_png(
            &p,
            &title,
            x_label,
            "Slow Mode activation",
            &series,
            Some((0.0, 1.0)),
        )?;
        files.push(p);
    }

    let mut ret_series = Vec::new();
    let mut u_series = Vec::new();
    for (ph, name) in phases {
        let r = rows_of(ph, "rsca");
        ret_series.push(band(
            &format!("RSCA {name}"),
            &r,
            |r| r.return_mean,
            |r| r.return_sem,
        ));
        u_series.push(band(&format!("U {name}"), &r, |r| r.u_mean, |r| r.u_sem));
    }
    if rec.full.is_some() {
        for (ph, name) in phases {
            let r = rows_of(ph, "full_ensemble");
            ret_series.push(band(
                &format!("Full Ensemble {name}"),
                &r,
                |r| r.return_mean,
                |r| r.return_sem,
            ));
        }
        let (ph, name) = phases[0];
        u_series.push(band(
            &format!("U Full Ensemble {name}"),
            &rows_of(ph, "full_ensemble"),
            |r| r.u_mean,
            |r| r.u_sem,
        ));
    }
    let p = out.join("returns.png");
    plot::lines_png(
        &p,
        &format!("{} return per episode", c.env),
        x_label,
        "return",
        &ret_series,
        None,
    )?;
    files.push(p);
    let p = out.join("uncertainty.png");
    plot::lines_png(
        &p,
        &format!("{} ensemble uncertainty U(s)", c.env),
        x_label,
        "U(s)",
        &u_series,
        None,
    )?;
    files.push(p);

    if let Some(t) = rec.main.first().and_then(|r| r.trace.as_ref()) {
        let stride = (t.alpha.len() / 4000).max(1);
        let pick =
            |v: &[f32]| -> Vec<f64> { v.iter().step_by(stride).map(|&x| x as f64).collect() };
        let p = out.join("alpha_trace.png");
        plot::trace_png(
            &p,
            &format!(
                "alpha over the sweep (seed {}, every {stride}th step)",
                c.first_seed
            ),
            "step / stride",
            "alpha",
            &[
                ("alpha_t".to_string(), pick(&t.alpha)),
                ("alpha_raw".to_string(), pick(&t.alpha_raw)),
            ],
            &[("0.5".to_string(), 0.5)],
        )?;
        files.push(p);
    }
    Ok(SweepOutput { summary, files })
}

/// Axis label for an environment's difficulty knob.
pub fn level_label(env: &str) -> &'static str {
    match env {
        "CartPole-v1" => "gravity g (m/s^2)",
        "Pendulum-v1" => "gravity g (m/s^2)",
        "Acrobot-v1" => "link length and mass scale",
        e if e.starts_with("MountainCar") => "gravity scale",
        e if e.starts_with("Hopper") || e.starts_with("Ant") => "torso mass scale",
        _ => "difficulty",
    }
}
