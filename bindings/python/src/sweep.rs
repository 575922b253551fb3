//! `write_sweep`: a sweep run from Python (any gymnasium env, through the daemon) aggregated
//! and written by rsca-lab's own code, so `summary.json`, `levels.csv`, `timing.json` and the
//! PNG plots mean exactly what `rsca sweep` writes.

use std::path::PathBuf;

use pyo3::prelude::*;
use rsca_lab::SweepConfig;
use rsca_lab::protocol::{EpisodeRecord, LevelRecord, Phase, RunRecord, Trace};
use rsca_lab::sweep::SweepRecords;
use serde::Deserialize;

use crate::errors::{RscaError, spec_error};

/// One level of one run, as the Python side records it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyLevel {
    phase: Phase,
    level: f64,
    episodes: Vec<EpisodeRecord>,
    u_sum: f64,
    /// sum of the surprise S (0 from a client that does not report it)
    #[serde(default)]
    surprise_sum: f64,
    /// sum of the gate input
    #[serde(default)]
    signal_sum: f64,
    alpha_sum: f64,
    decisions: usize,
    /// None (JSON null) when unknown.
    buffer_mean_difficulty: Option<f64>,
}

/// One seed's run, as the Python side records it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PyRun {
    levels: Vec<PyLevel>,
    h_calls: u64,
    decisions: u64,
    trace: Option<Trace>,
    #[serde(default)]
    plan_us: Vec<f32>,
    #[serde(default)]
    step_us: Vec<f32>,
}

/// Everything a Python sweep hands over.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PySweep {
    /// `rsca_lab::SweepConfig` fields (defaults for the rest).
    config: SweepConfig,
    /// ascending levels
    levels: Vec<f64>,
    main: Vec<PyRun>,
    full: Option<Vec<PyRun>>,
    wall_seconds: f64,
}

fn run_record(r: PyRun, levels: &[f64]) -> Result<RunRecord, String> {
    let n = levels.len();
    if r.levels.len() != 2 * n {
        return Err(format!(
            "a run has {} level records, the schedule of {n} levels has {}",
            r.levels.len(),
            2 * n
        ));
    }
    let schedule = rsca_lab::protocol::schedule(levels);
    for (i, (l, (phase, level))) in r.levels.iter().zip(&schedule).enumerate() {
        if l.phase != *phase || l.level != *level {
            return Err(format!(
                "level record {i} is ({:?}, {}), the schedule says ({phase:?}, {level})",
                l.phase, l.level
            ));
        }
    }
    Ok(RunRecord {
        levels: r
            .levels
            .into_iter()
            .map(|l| LevelRecord {
                phase: l.phase,
                level: l.level,
                episodes: l.episodes,
                u_sum: l.u_sum,
                surprise_sum: l.surprise_sum,
                signal_sum: l.signal_sum,
                alpha_sum: l.alpha_sum,
                decisions: l.decisions,
                buffer_mean_difficulty: l.buffer_mean_difficulty.unwrap_or(f64::NAN),
            })
            .collect(),
        h_calls: r.h_calls,
        decisions: r.decisions,
        trace: r.trace,
        plan_us: r.plan_us,
        step_us: r.step_us,
    })
}

/// Aggregates a Python sweep (`records_json`, see `rsca.gymnasium.sweep`) with rsca-lab and
/// writes the run directory `out`; returns `summary.json`'s text and the files written.
#[pyfunction]
pub fn write_sweep(
    py: Python<'_>,
    records_json: &str,
    out: PathBuf,
) -> PyResult<(String, Vec<String>)> {
    let s: PySweep = serde_json::from_str(records_json)
        .map_err(|e| spec_error(format!("sweep records: {e}")))?;
    if s.levels.is_empty()
        || s.levels
            .windows(2)
            .any(|w| w[0].partial_cmp(&w[1]) != Some(std::cmp::Ordering::Less))
    {
        return Err(spec_error(
            "levels must be non-empty and strictly ascending",
        ));
    }
    if s.main.is_empty() {
        return Err(spec_error("a sweep needs at least one run"));
    }
    let levels = s.levels;
    let main = s
        .main
        .into_iter()
        .map(|r| run_record(r, &levels))
        .collect::<Result<Vec<_>, _>>()
        .map_err(spec_error)?;
    let full = s
        .full
        .map(|f| {
            f.into_iter()
                .map(|r| run_record(r, &levels))
                .collect::<Result<Vec<_>, _>>()
        })
        .transpose()
        .map_err(spec_error)?;
    if full.as_ref().is_some_and(|f| f.len() != main.len()) {
        return Err(spec_error(
            "the full-ensemble baseline needs one run per seed",
        ));
    }
    let rec = SweepRecords {
        config: s.config,
        levels,
        main,
        full,
        pretrain: Vec::new(),
        pretrain_seconds: 0.0,
        wall_seconds: s.wall_seconds,
    };
    let written = py.detach(move || rsca_lab::results::write(&rec, &out));
    let output = written.map_err(|e| RscaError::new_err(format!("writing the sweep: {e}")))?;
    let summary = serde_json::to_string_pretty(&output.summary)
        .map_err(|e| RscaError::new_err(e.to_string()))?;
    let files = output
        .files
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    Ok((summary, files))
}
