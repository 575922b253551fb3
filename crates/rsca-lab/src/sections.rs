//! The report's sections beyond the paper's claims: whether the gate notices a change of the
//! physics (`rsca experiment detection`), what switching buys on shifts that hurt
//! (`rsca experiment stress`), and the rule that chose the project default.
//!
//! Each reads its results from the first configuration root that has them.

use std::fmt::Write;
use std::fs;
use std::path::Path;

use rsca_core::gate::GateConfig;
use serde::de::DeserializeOwned;

use crate::LabError;
use crate::detection::{self, DetectionRow, DetectionSummary};
use crate::experiment::{ExperimentSummary, STRESS_AGENTS, rescue};
use crate::protocol::Phase;
use crate::report::{Section, SectionContext};
use crate::results::{LevelSummary, Stat, Summary};

/// The sections, in the report's order.
pub const SECTIONS: [Section; 3] = [
    (
        "How the project default was chosen",
        default_section as fn(&mut SectionContext) -> Result<Option<String>, LabError>,
    ),
    (
        "Detection: does the gate notice a change of the physics?",
        detection_section,
    ),
    ("Stress: shifts that hurt the L-layer", stress_section),
];

fn read<T: DeserializeOwned>(p: &Path) -> Result<Option<T>, LabError> {
    match fs::read_to_string(p) {
        Ok(text) => serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| LabError::Invalid(format!("{}: {e}", p.display()))),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(LabError::io(p, e)),
    }
}

/// The first root (index, summary) that has `<root>/<rel>`.
fn first<T: DeserializeOwned>(
    ctx: &SectionContext,
    rel: &str,
) -> Result<Option<(usize, T)>, LabError> {
    for (i, c) in ctx.configurations().iter().enumerate() {
        if let Some(s) = read::<T>(&c.results.join(rel))? {
            return Ok(Some((i, s)));
        }
    }
    Ok(None)
}

fn pm(s: &Stat, d: usize) -> String {
    if !s.mean.is_finite() {
        return "—".into();
    }
    if s.per_seed.len() < 2 || !s.sem.is_finite() {
        return format!("{:.*}", d, s.mean);
    }
    format!("{:.*} ± {:.*}", d, s.mean, d, s.sem)
}

fn pct(s: &Stat) -> String {
    if !s.mean.is_finite() {
        return "—".into();
    }
    format!("{:.1} %", 100.0 * s.mean)
}

fn delay(r: &DetectionRow) -> String {
    let n = r.detection_delay.len();
    let k = r.detection_delay.iter().flatten().count();
    match r.mean_delay {
        Some(d) if k == n => format!("{d:.0}"),
        Some(d) => format!("{d:.0} ({k}/{n} seeds)"),
        None => "never".into(),
    }
}

fn recovery(r: &DetectionRow) -> String {
    let v: Vec<String> = r
        .recovery_steps
        .iter()
        .map(|x| x.map_or("not within the segment".into(), |s| s.to_string()))
        .collect();
    v.join(", ")
}

/// One table line per shift of `s`: the shift's facts, the paper's gate, the default, the
/// L-layer; shifts that hurt and the default missed go to `undetected`.
/// `x` to `digits` decimals, or "—" where it is not known (NaN: the Python runs do not
/// measure the oracle or the model's error).
fn known(x: f64, digits: usize) -> String {
    if x.is_finite() {
        format!("{x:.digits$}")
    } else {
        "—".into()
    }
}

/// (R − R_single) / (R_oracle − R_single) from the means, "—" where the oracle is unknown or
/// gains nothing over the L-layer.
fn rescue_of_means(r: f64, single: f64, oracle: f64) -> String {
    let gain = oracle - single;
    if !gain.is_finite() || gain.abs() < 1e-9 {
        return "—".into();
    }
    format!("{:.2}", (r - single) / gain)
}

fn detection_rows(
    md: &mut String,
    s: &DetectionSummary,
    paper: &str,
    chosen: &str,
    undetected: &mut Vec<String>,
) {
    let row = |shift: &str, env: &str, v: &str| {
        s.rows
            .iter()
            .find(|r| r.env == env && r.shift == shift && r.variant == v)
    };
    for x in &s.shifts {
        let (Some(p), Some(c), Some(l)) = (
            row(&x.shift, &x.env, paper),
            row(&x.shift, &x.env, chosen),
            row(&x.shift, &x.env, detection::SINGLE_POLICY),
        ) else {
            continue;
        };
        if x.hurts && c.detected_fraction < 1.0 {
            undetected.push(format!(
                "{} {} (oracle {} vs model error {}{})",
                x.env,
                x.shift,
                known(x.oracle_shift, 3),
                known(x.nominal_error, 3),
                if x.visible || x.nominal_error.is_nan() {
                    ""
                } else {
                    ": below the model's own error"
                }
            ));
        }
        let _ = writeln!(
            md,
            "| {} | {} | {:.2} | {} | {} | {} | {} | {} / {} / {} | {} / {} / {} / {} | {} | {} | {} |",
            x.env,
            x.shift,
            x.single_policy_loss,
            if x.hurts { "**yes**" } else { "no" },
            known(x.oracle_shift, 4),
            known(x.nominal_error, 4),
            match (x.nominal_error.is_nan(), x.visible) {
                (true, _) => "—",
                (false, true) => "yes",
                (false, false) => "no",
            },
            pct(&p.false_alarm_rate),
            delay(p),
            pm(&p.shifted_return, 1),
            pct(&c.false_alarm_rate),
            delay(c),
            pm(&c.shifted_return, 1),
            recovery(c),
            pm(&l.shifted_return, 1),
            known(x.oracle_return, 1),
            rescue_of_means(
                c.shifted_return.mean,
                l.shifted_return.mean,
                x.oracle_return
            ),
        );
    }
}

/// The rule, its table and whether the code's default is the rule's choice.
fn default_section(ctx: &mut SectionContext) -> Result<Option<String>, LabError> {
    let Some((_, s)) = first::<DetectionSummary>(ctx, "detection/summary.json")? else {
        return Ok(None);
    };
    let mut md = String::new();
    let _ = writeln!(
        md,
        "The rule was written down before any detection or stress result was looked at (and \
         never at a hysteresis area); `rsca experiment detection` applies it to its own \
         summary (`rsca_lab::detection::choose_default`):\n\n> {}\n",
        s.choice.rule
    );
    let code = detection::variant_name(&GateConfig::default());
    let paper = detection::variant_name(&GateConfig::paper());
    match &s.choice.chosen {
        Some(c) if *c == code => {
            let _ = writeln!(
                md,
                "**Chosen: `{c}`**, which is `GateConfig::default()`: the project default \
                 everywhere (daemon sessions, `rsca sweep`, `rsca experiment`, the demo). The \
                 paper's configuration, `{paper}`, is one flag away: `--paper-gate`.\n"
            );
        }
        Some(c) => {
            let _ = writeln!(
                md,
                "**Chosen: `{c}`. The code's default is `{code}`, not the choice.** Either \
                 these results came from another build, or the default differs on purpose: \
                 every such difference, with the measurement behind it, is a row of the \
                 deviations below (`defaults`). The paper's configuration, \
                 `{paper}`, is one flag away: `--paper-gate`.\n"
            );
        }
        None => {
            let _ = writeln!(md, "No candidate; the code's default is `{code}`.\n");
        }
    }
    let _ = writeln!(
        md,
        "| # | candidate | worst false alarms (env) | admissible (≤ 2 %) | shifts that hurt detected on every seed | mean delay over them | mean loss while shifted |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    for (i, c) in s.choice.candidates.iter().enumerate() {
        let name = if s.choice.chosen.as_deref() == Some(c.variant.as_str()) {
            format!("**`{}`**", c.variant)
        } else {
            format!("`{}`", c.variant)
        };
        let _ = writeln!(
            md,
            "| {} | {name} | {:.1} % ({}) | {} | {} / {} | {:.0} | {:.3} |",
            i + 1,
            100.0 * c.worst_false_alarm,
            c.worst_env,
            if c.admissible { "yes" } else { "no" },
            c.hurting_detected,
            c.hurting,
            c.mean_delay,
            c.mean_shifted_loss
        );
    }
    Ok(Some(md))
}

/// The shifts, and per shift the paper's gate beside the code's default (`GateConfig::default()`,
/// which the rule's choice may not be: see [`default_section`]).
fn detection_section(ctx: &mut SectionContext) -> Result<Option<String>, LabError> {
    let Some((root, s)) = first::<DetectionSummary>(ctx, "detection/summary.json")? else {
        return Ok(None);
    };
    let mut md = String::new();
    let summary_link = ctx.link(root, "detection/summary.json");
    let _ = writeln!(
        md,
        "`{}` ([summary]({summary_link})): every built-in environment and knob, nominal → a \
         step change held for a segment → nominal, each segment at least {} decisions of whole \
         episodes; seeds {:?}. Detection delay: shifted decisions until the Slow-Mode share of \
         the trailing {} decisions reaches ½. *Oracle Δs*: the exact change of Δs at the \
         visited states (the built-in simulator stepped at both physics from the same internal \
         state), standardised, median; beside it the ensemble's nominal one-step error in the \
         same units. A shift **hurts** when the L-layer alone loses at least half of the way \
         from its nominal return to the environment's floor. *Oracle return*: the project \
         planner on the true simulator at the shifted physics, every step (what planning can \
         do there; — for the Python runs); *rescue* = (R − R_L)/(R_oracle − R_L) of the \
         default's shifted return.\n",
        s.command, s.segment_steps, s.seeds, s.window
    );
    if s.quick {
        let _ = writeln!(
            md,
            "> Test-sized (`--quick`): small pre-training, short segments, one shift per \
             environment.\n"
        );
    }
    let paper = detection::variant_name(&GateConfig::paper());
    let chosen = detection::variant_name(&GateConfig::default());
    let _ = writeln!(
        md,
        "| env | shift | L-layer loss | hurts | oracle Δs | model error | visible | paper `{paper}`: false alarms / delay / return | default `{chosen}`: false alarms / delay / return / recovery | L-layer return | oracle return | default's rescue vs oracle |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let mut undetected = Vec::new();
    let hopper = first::<DetectionSummary>(ctx, "detection_mujoco/summary.json")?;
    for part in std::iter::once(&s).chain(hopper.as_ref().map(|(_, h)| h)) {
        detection_rows(&mut md, part, &paper, &chosen, &mut undetected);
    }
    if hopper.is_none() {
        let _ = writeln!(
            md,
            "\n(The MuJoCo rows come from `examples/python/detection_mujoco.py`; not run here.)"
        );
    }
    if undetected.is_empty() {
        let _ = writeln!(
            md,
            "\nWith the default, every shift that hurts was detected on every seed.\n"
        );
    } else {
        let _ = writeln!(
            md,
            "\nShifts that hurt and were not detected on every seed with the default: {}.\n",
            undetected.join("; ")
        );
    }
    let _ = writeln!(
        md,
        "Per environment, the first seed's run of the shift that hurt the L-layer most (α of \
         both gates, the calibrated signals over τ, the segment boundaries dotted):\n"
    );
    for env in detection::ENVS {
        let short = env.split('-').next().unwrap_or(env).to_lowercase();
        let rel = format!("detection/{short}.png");
        if ctx
            .configurations()
            .get(root)
            .is_some_and(|c| c.results.join(&rel).is_file())
        {
            let l = ctx.link(root, &rel);
            let _ = writeln!(md, "- {env}: ![{env}]({l})");
        }
    }
    if let Some((h, external)) = &hopper {
        let h = *h;
        for env in external.envs() {
            let short = env.split('-').next().unwrap_or(env).to_lowercase();
            let rel = format!("detection_mujoco/{short}.png");
            if ctx
                .configurations()
                .get(h)
                .is_some_and(|c| c.results.join(&rel).is_file())
            {
                let l = ctx.link(h, &rel);
                let _ = writeln!(md, "- {env}: ![{env}]({l})");
            }
        }
    }
    Ok(Some(md))
}

/// The environments of the stress section: the built-in ones, then Hopper (its rows come
/// from `examples/python/stress_mujoco.py`, in the same layout).
const STRESS_ENVS: [(&str, &str); 6] = [
    ("CartPole-v1", "cartpole"),
    ("Acrobot-v1", "acrobot"),
    ("MountainCar-v0", "mountaincar"),
    ("MountainCarContinuous-v0", "mountaincarcontinuous"),
    ("Pendulum-v1", "pendulum"),
    ("Hopper-v5", "hopper"),
];

/// Per environment: the four agents' returns by level and the planner's share, the L-layer's
/// loss at the top, each agent's rescue there and its compute.
fn stress_section(ctx: &mut SectionContext) -> Result<Option<String>, LabError> {
    let mut found = None;
    for (i, c) in ctx.configurations().iter().enumerate() {
        if c.results.join("stress").is_dir() {
            found = Some((i, c.results.join("stress")));
            break;
        }
    }
    let Some((root, dir)) = found else {
        return Ok(None);
    };
    let head = read::<ExperimentSummary>(&dir.join("summary.json"))?;
    let mut md = String::new();
    let _ = writeln!(
        md,
        "{}Returns while loading (mean ± SEM over seeds); *planner share* = decisions the \
         H-layer made. *Rescue* at the top level = (R − R_Single) / (R_Full − R_Single): 1 is \
         the Full Ensemble's return, 0 the L-layer's. *Compute* = H-layer calls over the whole \
         sweep / the Full Ensemble's. Hopper runs through the Python client \
         (`examples/python/stress_mujoco.py`).\n",
        head.as_ref().map_or(String::new(), |h| format!(
            "`{}`: {}. ",
            h.command, h.description
        ))
    );
    let mut any = false;
    for (env, short) in STRESS_ENVS {
        let mut sums: Vec<(&str, Summary)> = Vec::new();
        for a in STRESS_AGENTS {
            if let Some(x) = read::<Summary>(&dir.join(format!("{short}-{a}/summary.json")))? {
                sums.push((a, x));
            }
        }
        let get = |a: &str| sums.iter().find(|(n, _)| *n == a).map(|(_, s)| s);
        let (Some(single), Some(full)) = (get("single_policy"), get("full_ensemble")) else {
            continue;
        };
        any = true;
        let knob = single.knob.clone().unwrap_or_else(|| "level".into());
        let top = single.levels.last().copied().unwrap_or(f64::NAN);
        let low = single.levels.first().copied().unwrap_or(f64::NAN);
        fn at(s: &Summary, level: f64) -> Option<&LevelSummary> {
            s.per_level
                .iter()
                .find(|l| l.phase == Phase::Load && (l.level - level).abs() < 1e-9)
        }
        let _ = writeln!(md, "### {env}: {knob} ×{low} → ×{top}\n");
        if let (Some(n), Some(t)) = (at(single, low), at(single, top)) {
            let loss = Stat::of(
                n.mean_return
                    .per_seed
                    .iter()
                    .zip(&t.mean_return.per_seed)
                    .map(|(a, b)| detection::normalised_loss(env, *a, *b))
                    .collect(),
            );
            let _ = writeln!(
                md,
                "The L-layer's loss at the top of the range: {} ({}).\n",
                pm(&loss, 2),
                if loss.mean >= 0.5 {
                    "the range hurts"
                } else {
                    "less than half: the range does not hurt enough"
                }
            );
        }
        let mut head = String::from("| ×level |");
        let mut rule = String::from("|---|");
        for (a, _) in &sums {
            head.push_str(&format!(" {a} return |"));
            rule.push_str("---|");
            if a.starts_with("rsca") {
                head.push_str(&format!(" {a} planner share |"));
                rule.push_str("---|");
            }
        }
        let _ = writeln!(md, "{head}\n{rule}");
        for &level in &single.levels {
            let mut line = format!("| {level} |");
            for (a, x) in &sums {
                let l = at(x, level);
                line.push_str(&format!(
                    " {} |",
                    l.map_or("—".into(), |l| pm(&l.mean_return, 1))
                ));
                if a.starts_with("rsca") {
                    line.push_str(&format!(" {} |", l.map_or("—".into(), |l| pct(&l.h_rate))));
                }
            }
            let _ = writeln!(md, "{line}");
        }
        let _ = writeln!(md);
        let (Some(s_top), Some(f_top)) = (at(single, top), at(full, top)) else {
            continue;
        };
        for a in ["rsca_paper", "rsca_default", "full_ensemble"] {
            let Some(s) = get(a) else { continue };
            let Some(r_top) = at(s, top) else { continue };
            let share = Stat::of(
                s.h_layer_calls
                    .per_seed
                    .iter()
                    .zip(&full.h_layer_calls.per_seed)
                    .map(|(x, y)| if *y > 0.0 { x / y } else { f64::NAN })
                    .collect(),
            );
            // Against what planning with a perfect model does there (the project planner's
            // oracle), where the stress run has it.
            let vs_oracle = get("oracle")
                .and_then(|o| at(o, top))
                .map_or(String::new(), |o| {
                    format!(
                        ", rescue vs the oracle {}",
                        pm(
                            &rescue(&r_top.mean_return, &s_top.mean_return, &o.mean_return),
                            2
                        )
                    )
                });
            let _ = writeln!(
                md,
                "- {a}: return at the top {}, rescue there {}{vs_oracle}, compute {} of the Full Ensemble's.",
                pm(&r_top.mean_return, 1),
                pm(
                    &rescue(&r_top.mean_return, &s_top.mean_return, &f_top.mean_return),
                    2
                ),
                pct(&share)
            );
        }
        for fig in ["return", "compute"] {
            let rel = format!("stress/{short}_{fig}.png");
            if dir.join(format!("{short}_{fig}.png")).is_file() {
                let l = ctx.link(root, &rel);
                let _ = writeln!(md, "\n![{env} {fig}]({l})");
            }
        }
        let _ = writeln!(md);
    }
    Ok(any.then_some(md))
}
