//! `write_detection`: a detection experiment played from Python (any gymnasium env, through
//! the daemon) aggregated and written by rsca-lab's own code, so that `summary.json` (the
//! `rsca_lab::detection::DetectionSummary` schema) and `summary.csv` mean exactly what
//! `rsca experiment detection` writes: every run's metrics by `Played::metrics`, the rows by
//! `detection::summarise`, the rule's table by `detection::choose_default`, the CSV by
//! `detection::csv`, the PNG by `rsca_lab::plot`.

use std::collections::{BTreeSet, HashSet};
use std::fs;
use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use rsca_core::gate::{GateConfig, GateKind};
use rsca_lab::detection::{
    self, DetectionSummary, GateVariant, Played, RunResult, SINGLE_POLICY, Shift, WINDOW,
};
use serde::Deserialize;

use crate::errors::{RscaError, spec_error};

/// A step change of one knob, as the Python side names it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyShift {
    env: String,
    knob: String,
    multiplier: f64,
    #[serde(default)]
    why: String,
}

/// A gate variant: `name` defaults to `single_policy` for the always-fast gate and to
/// `detection::variant_name` for every other.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyVariant {
    #[serde(default)]
    name: Option<String>,
    /// `GateConfig` fields (defaults for the rest)
    gate: GateConfig,
}

/// What one run recorded: `rsca_lab::detection::Played`, with the nominal error optional
/// (JSON has no NaN; `null` or absent: unknown).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyPlayed {
    slow: Vec<bool>,
    segment_starts: [usize; 3],
    returns: [Vec<f64>; 3],
    shifted_fired: [usize; 2],
    #[serde(default)]
    oracle: Vec<f64>,
    #[serde(default)]
    nominal_error: Option<f64>,
}

/// One run: the shift and the variant (indices into `shifts` and `variants`), the seed.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyRun {
    shift: usize,
    variant: usize,
    seed: u64,
    played: PyPlayed,
}

/// One run's per-decision trace for the PNG: α and the gate input x (before it meets τ).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyTrace {
    shift: usize,
    variant: usize,
    seed: u64,
    alpha: Vec<f64>,
    signal: Vec<f64>,
}

/// Everything a Python detection experiment hands over.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyDetection {
    /// the command that reproduces it
    command: String,
    #[serde(default)]
    quick: bool,
    /// decisions per segment at least
    segment_steps: usize,
    shifts: Vec<PyShift>,
    variants: Vec<PyVariant>,
    runs: Vec<PyRun>,
    #[serde(default)]
    traces: Vec<PyTrace>,
}

/// The checked records: shifts, named variants, runs with their metrics, traces.
struct Checked {
    shifts: Vec<Shift>,
    variants: Vec<GateVariant>,
    runs: Vec<(RunResult, [usize; 3])>,
    seeds: Vec<u64>,
    traces: Vec<PyTrace>,
}

fn finite(what: &str, v: &[f64]) -> Result<(), String> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(format!("{what}[{i}] is not finite ({})", v[i])),
        None => Ok(()),
    }
}

fn check(d: PyDetection) -> Result<Checked, String> {
    if d.segment_steps == 0 {
        return Err("segment_steps must be >= 1".into());
    }
    if d.shifts.is_empty() {
        return Err("a detection experiment needs at least one shift".into());
    }
    let shifts: Vec<Shift> = d
        .shifts
        .into_iter()
        .map(|s| Shift {
            env: s.env,
            knob: s.knob,
            multiplier: s.multiplier,
            why: s.why,
        })
        .collect();
    let mut names = HashSet::new();
    for (i, s) in shifts.iter().enumerate() {
        if s.env.is_empty() || s.knob.is_empty() {
            return Err(format!("shift {i}: env and knob must be non-empty"));
        }
        if !(s.multiplier.is_finite() && s.multiplier > 0.0) {
            return Err(format!(
                "shift {i}: the multiplier must be finite and > 0, got {}",
                s.multiplier
            ));
        }
        if !names.insert((s.env.clone(), s.name())) {
            return Err(format!(
                "shift {i} ({} {}) is listed twice",
                s.env,
                s.name()
            ));
        }
    }
    let mut variants = Vec::new();
    for (i, v) in d.variants.into_iter().enumerate() {
        v.gate.validate().map_err(|e| format!("variant {i}: {e}"))?;
        let single = v.gate.kind == GateKind::AlwaysFast;
        let name = v.name.unwrap_or_else(|| {
            if single {
                SINGLE_POLICY.to_string()
            } else {
                detection::variant_name(&v.gate)
            }
        });
        if (name == SINGLE_POLICY) != single {
            return Err(format!(
                "variant {i} ({name}): `{SINGLE_POLICY}` is the name of the always-fast gate, \
                 and only of it"
            ));
        }
        if variants.iter().any(|x: &GateVariant| x.name == name) {
            return Err(format!("variant {i}: the name {name} is taken"));
        }
        variants.push(GateVariant { name, gate: v.gate });
    }
    if !variants.iter().any(|v| v.name == SINGLE_POLICY) {
        return Err(format!(
            "the variants need the Single Policy (gate kind always_fast, `{SINGLE_POLICY}`): \
             whether a shift hurts and every loss are taken against it"
        ));
    }
    let variant = |i: usize, what: &str| {
        variants.get(i).cloned().ok_or_else(|| {
            format!(
                "{what}: variant index {i} is out of range ({} variants)",
                variants.len()
            )
        })
    };
    let shift = |i: usize, what: &str| {
        shifts.get(i).cloned().ok_or_else(|| {
            format!(
                "{what}: shift index {i} is out of range ({} shifts)",
                shifts.len()
            )
        })
    };
    let mut runs = Vec::new();
    let mut seen = HashSet::new();
    for (i, r) in d.runs.into_iter().enumerate() {
        let what = format!("run {i}");
        let sh = shift(r.shift, &what)?;
        let v = variant(r.variant, &what)?;
        if !seen.insert((r.shift, r.variant, r.seed)) {
            return Err(format!(
                "{what}: ({}, {}, seed {}) is recorded twice",
                sh.name(),
                v.name,
                r.seed
            ));
        }
        let p = r.played;
        let n = p.slow.len();
        let [a, b, c] = p.segment_starts;
        if !(a <= b && b <= c && c <= n) {
            return Err(format!(
                "{what}: segment_starts {:?} must be ascending and at most the {n} decisions",
                p.segment_starts
            ));
        }
        for (k, ret) in p.returns.iter().enumerate() {
            finite(&format!("{what}: returns[{k}]"), ret)?;
        }
        finite(&format!("{what}: oracle"), &p.oracle)?;
        if let Some(e) = p.nominal_error
            && !e.is_finite()
        {
            return Err(format!("{what}: nominal_error is not finite ({e})"));
        }
        let slow_shifted = p.slow[b..c].iter().filter(|&&s| s).count();
        let fired = p.shifted_fired[0] + p.shifted_fired[1];
        if fired > slow_shifted {
            return Err(format!(
                "{what}: shifted_fired {:?} counts more than the shifted segment's \
                 {slow_shifted} Slow-Mode decisions",
                p.shifted_fired
            ));
        }
        let played = Played {
            slow: p.slow,
            segment_starts: p.segment_starts,
            returns: p.returns,
            shifted_fired: p.shifted_fired,
            oracle: p.oracle,
            nominal_error: p.nominal_error.unwrap_or(f64::NAN),
        };
        runs.push((
            RunResult {
                shift: sh,
                variant: v,
                seed: r.seed,
                metrics: played.metrics(),
            },
            played.segment_starts,
        ));
    }
    let seeds: Vec<u64> = runs
        .iter()
        .map(|(r, _)| r.seed)
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    if seeds.is_empty() {
        return Err("a detection experiment needs at least one run".into());
    }
    for (si, s) in shifts.iter().enumerate() {
        for v in &variants {
            let have = runs
                .iter()
                .filter(|(r, _)| r.shift == *s && r.variant.name == v.name)
                .count();
            if have != seeds.len() {
                return Err(format!(
                    "shift {si} ({}) × variant {} has {have} runs: every (shift, variant) needs \
                     one run per seed of {seeds:?}",
                    s.name(),
                    v.name
                ));
            }
        }
    }
    for (i, t) in d.traces.iter().enumerate() {
        let what = format!("trace {i}");
        shift(t.shift, &what)?;
        variant(t.variant, &what)?;
        if t.alpha.len() != t.signal.len() {
            return Err(format!(
                "{what}: alpha has {} values, signal {}",
                t.alpha.len(),
                t.signal.len()
            ));
        }
        finite(&format!("{what}: alpha"), &t.alpha)?;
        finite(&format!("{what}: signal"), &t.signal)?;
    }
    Ok(Checked {
        shifts,
        variants,
        runs,
        seeds,
        traces: d.traces,
    })
}

/// The built-in experiment's PNG of one environment (`<env>.png`, the id's name part in lower
/// case): the first seed's run of its shift that hurt the Single Policy most, α of the paper's gate and of the project default (`GateConfig::default()`)
/// and each one's gate input over τ (clipped at 3), with the segment starts marked: each of
/// the two whose trace is there; no PNG without either.
fn plot_env(
    dir: &Path,
    env: &str,
    s: &DetectionSummary,
    c: &Checked,
) -> Result<Option<PathBuf>, String> {
    let Some(worst) = s
        .shifts
        .iter()
        .filter(|x| x.env == env && x.single_policy_loss.is_finite())
        .max_by(|a, b| a.single_policy_loss.total_cmp(&b.single_policy_loss))
    else {
        return Ok(None);
    };
    let Some(si) = c
        .shifts
        .iter()
        .position(|x| x.env == worst.env && x.name() == worst.shift)
    else {
        return Ok(None);
    };
    let seed = c.seeds[0];
    let paper = detection::variant_name(&GateConfig::paper());
    let default = detection::variant_name(&GateConfig::default());
    let mut names = vec![("paper", paper)];
    if names[0].1 != default {
        names.push(("default", default));
    }
    let mut series = Vec::new();
    let mut markers = Vec::new();
    for (label, name) in &names {
        let Some(vi) = c.variants.iter().position(|v| &v.name == name) else {
            continue;
        };
        let v = &c.variants[vi];
        let Some(t) = c
            .traces
            .iter()
            .find(|t| t.shift == si && t.seed == seed && t.variant == vi)
        else {
            continue;
        };
        if let Some((_, starts)) = c
            .runs
            .iter()
            .find(|(r, _)| r.shift == c.shifts[si] && r.seed == seed && &r.variant.name == name)
        {
            markers = starts[1..].iter().map(|&b| b as f64).collect();
        }
        series.push((format!("α, {label} ({name})"), t.alpha.clone()));
        let tau = v.gate.tau;
        series.push((
            format!("gate input x/τ, {label} (≤ 3)"),
            t.signal.iter().map(|x| (x / tau).min(3.0)).collect(),
        ));
    }
    if series.is_empty() {
        return Ok(None);
    }
    let short = worst
        .env
        .split('-')
        .next()
        .unwrap_or(&worst.env)
        .to_lowercase();
    let path = dir.join(format!("{short}.png"));
    rsca_lab::plot::trace_png_with_markers(
        &path,
        &format!(
            "{}: {} (nominal | shifted | back), seed {seed}",
            worst.env, worst.shift
        ),
        "decision",
        "α and gate input / τ",
        &series,
        &[
            ("signal at τ (x/τ = 1)".to_string(), 1.0),
            ("α = 0.5".to_string(), 0.5),
        ],
        &markers,
    )
    .map_err(|e| e.to_string())?;
    Ok(Some(path))
}

/// One PNG per environment of the summary ([`plot_env`]), in the order they first appear.
fn plot(dir: &Path, s: &DetectionSummary, c: &Checked) -> Result<Vec<PathBuf>, String> {
    let mut files = Vec::new();
    for env in s.envs() {
        files.extend(plot_env(dir, env, s, c)?);
    }
    Ok(files)
}

fn write(dir: &Path, c: &Checked, summary: &DetectionSummary) -> Result<Vec<PathBuf>, String> {
    fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let put = |name: &str, text: &str| {
        let p = dir.join(name);
        fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
        Ok::<_, String>(p)
    };
    let json = serde_json::to_string_pretty(summary).map_err(|e| e.to_string())?;
    let mut files = vec![put("summary.json", &(json + "\n"))?];
    let csv = detection::csv(summary).map_err(|e| e.to_string())?;
    files.push(put("summary.csv", &csv)?);
    files.extend(plot(dir, summary, c)?);
    Ok(files)
}

/// Aggregates a Python detection experiment (`records_json`: `command`, `quick`,
/// `segment_steps`, `shifts`, `variants`, `runs`, optional `traces`) with rsca-lab and
/// writes `out/summary.json`, `out/summary.csv` and, given the traces, the PNG; returns
/// `summary.json`'s text and the files written.
#[pyfunction]
pub fn write_detection(
    py: Python<'_>,
    records_json: &str,
    out: PathBuf,
) -> PyResult<(String, Vec<String>)> {
    let d: PyDetection = serde_json::from_str(records_json)
        .map_err(|e| spec_error(format!("detection records: {e}")))?;
    let (command, quick, segment_steps) = (d.command.clone(), d.quick, d.segment_steps);
    let c = check(d).map_err(|e| spec_error(format!("detection records: {e}")))?;
    let written = py.detach(move || {
        let runs: Vec<RunResult> = c.runs.iter().map(|(r, _)| r.clone()).collect();
        let (shift_rows, rows) = detection::summarise(&c.shifts, &c.variants, &runs);
        let choice = detection::choose_default(&rows, &shift_rows, segment_steps);
        let summary = DetectionSummary {
            experiment: "detection".into(),
            command,
            seeds: c.seeds.clone(),
            quick,
            segment_steps,
            window: WINDOW,
            shifts: shift_rows,
            rows,
            choice,
        };
        write(&out, &c, &summary).map(|files| (summary, files))
    });
    let (summary, files) =
        written.map_err(|e| RscaError::new_err(format!("writing the detection summary: {e}")))?;
    let text =
        serde_json::to_string_pretty(&summary).map_err(|e| RscaError::new_err(e.to_string()))?;
    let files = files.iter().map(|p| p.display().to_string()).collect();
    Ok((text, files))
}
