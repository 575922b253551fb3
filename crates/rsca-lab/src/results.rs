//! Aggregation over seeds and the run directory: `config.toml`, `levels.csv`,
//! `summary.json` (deterministic for a seed: no wall times in it), `timing.json` (wall times
//! and latency percentiles, which vary run to run) and PNG plots.

use std::fs;
use std::path::{Path, PathBuf};

use rsca_core::metrics;
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::plot::{self, Band};
use crate::protocol::{Phase, RunRecord};
use crate::sweep::{SweepOutput, SweepRecords};

/// Mean, standard error and the per-seed values of one metric.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stat {
    /// mean over seeds
    pub mean: f64,
    /// standard error of the mean over seeds
    pub sem: f64,
    /// one value per seed
    pub per_seed: Vec<f64>,
}

impl Stat {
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
    /// observation noise σ on the ensemble's inputs
    pub obs_noise: f64,
    /// replay capacity
    pub buffer_size: usize,
    /// seeds run
    pub seeds: Vec<u64>,
    /// ascending levels
    pub levels: Vec<f64>,
    /// episodes per level and phase
    pub episodes_per_level: usize,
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
    /// the failure threshold used
    pub failure_threshold: f64,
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

/// The loading curve and the unloading curve (re-ordered ascending) of one value.
fn curves(
    r: &RunRecord,
    n: usize,
    f: impl Fn(&crate::protocol::LevelRecord) -> f64,
) -> (Vec<f64>, Vec<f64>) {
    let load: Vec<f64> = r.levels[..n].iter().map(&f).collect();
    let mut unload: Vec<f64> = r.levels[n..].iter().map(&f).collect();
    unload.reverse();
    (load, unload)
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
    let eps_f = eps.max(1) as f64;
    (
        slow as f64 / dec.max(1) as f64,
        fails as f64 / eps_f,
        ret / eps_f,
        sw as f64 / eps_f,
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
        let (load, unload) = curves(r, n, |l| l.activation());
        area.push(metrics::hysteresis_area(&rec.levels, &load, &unload).unwrap_or(f64::NAN));
        for i in 0..n {
            load_mean[i] += load[i] / rec.main.len() as f64;
            unload_mean[i] += unload[i] / rec.main.len() as f64;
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
        let ui = r.levels[0].mean_u();
        let uo = r.levels[n - 1].mean_u();
        u_in.push(ui);
        u_out.push(uo);
        ood.push(metrics::ood_variance_increase(&[ui], &[uo]).unwrap_or(f64::NAN));
        let end = r
            .levels
            .last()
            .map(|l| l.buffer_mean_difficulty)
            .unwrap_or(f64::NAN);
        buf_end.push(end);
        lag.push((end - rec.levels[0]) / rec.levels[0]);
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
        obs_noise: c.agent.obs_noise as f64,
        buffer_size: c.agent.replay_capacity,
        seeds: (0..c.seeds as u64).map(|i| c.first_seed + i).collect(),
        levels: rec.levels.clone(),
        episodes_per_level: c.episodes_per_level,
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
        failure_threshold: thr,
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
        },
    }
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
            let col = |f: &dyn Fn(&crate::protocol::LevelRecord) -> f64| -> (f64, f64) {
                let v: Vec<f64> = runs.iter().map(|r| f(&r.levels[i])).collect();
                metrics::mean_sem(&v).unwrap_or((f64::NAN, f64::NAN))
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
    let timing = Timing {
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
    let main_rows = |phase: &str, variant: &str| -> Vec<&LevelRow> {
        rows.iter()
            .filter(|r| r.phase == phase && r.variant == variant)
            .collect()
    };
    let (load, unload) = (main_rows("load", "rsca"), main_rows("unload", "rsca"));
    let x_label = level_label(&c.env);
    let title = format!(
        "{} {} gate, beta={}, tau={} ({} seeds)",
        c.env, summary.gate, c.agent.gate.beta, c.agent.gate.tau, c.seeds
    );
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

    let mut ret_series = vec![
        band("RSCA loading", &load, |r| r.return_mean, |r| r.return_sem),
        band(
            "RSCA unloading",
            &unload,
            |r| r.return_mean,
            |r| r.return_sem,
        ),
    ];
    let mut u_series = vec![
        band("U loading", &load, |r| r.u_mean, |r| r.u_sem),
        band("U unloading", &unload, |r| r.u_mean, |r| r.u_sem),
    ];
    if rec.full.is_some() {
        let (fl, fu) = (
            main_rows("load", "full_ensemble"),
            main_rows("unload", "full_ensemble"),
        );
        ret_series.push(band(
            "Full Ensemble loading",
            &fl,
            |r| r.return_mean,
            |r| r.return_sem,
        ));
        ret_series.push(band(
            "Full Ensemble unloading",
            &fu,
            |r| r.return_mean,
            |r| r.return_sem,
        ));
        u_series.push(band(
            "U Full Ensemble loading",
            &fl,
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
        _ => "gravity scale",
    }
}
