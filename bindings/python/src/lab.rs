//! rsca-lab's work units ([`rsca_lab::units`]) for `rsca.ray`: cut an experiment or a sweep
//! into units (one pre-training and every run sharing it), run one unit (in a Ray task, with
//! the GIL released), and write the results of many units exactly as `rsca experiment` /
//! `rsca sweep` write them. Units and results cross processes as opaque `bytes`.

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyBytes;
use rsca_core::gate::{GateConfig, Selection};
use rsca_core::uncertainty::{Calibration, Signal};
use rsca_lab::SweepConfig;
use rsca_lab::experiment::{self, ExperimentOptions, Protocol};
use rsca_lab::sweep::{NoProgress, Shared};
use rsca_lab::units::{self, Unit, UnitResult};
use serde::Deserialize;

use crate::errors::{RscaError, spec_error};

/// The gate-input options of `rsca experiment` (`--paper-gate`, `--signal`, `--calibration`,
/// `--quantile`, `--selection`, `--episode-probe`), as JSON from Python.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct GateOptions {
    #[serde(default)]
    paper_gate: bool,
    signal: Option<Signal>,
    calibration: Option<Calibration>,
    quantile: Option<f64>,
    selection: Option<Selection>,
    #[serde(default)]
    episode_probe: Option<bool>,
}

/// The options of one `rsca experiment` command, checked as the CLI checks them.
fn options(seeds: Option<usize>, quick: bool, gate_json: &str) -> PyResult<ExperimentOptions> {
    let o: GateOptions =
        serde_json::from_str(gate_json).map_err(|e| spec_error(format!("gate options: {e}")))?;
    if seeds == Some(0) {
        return Err(spec_error("seeds must be >= 1"));
    }
    let mut gate = GateConfig::default();
    if o.paper_gate {
        gate.adopt_paper_input();
    }
    if let Some(s) = o.signal {
        gate.signal = s;
    }
    if let Some(c) = o.calibration {
        gate.calibration = c;
    }
    if let Some(q) = o.quantile {
        gate.quantile = q;
    }
    if let Some(s) = o.selection {
        gate.selection = s;
    }
    if let Some(p) = o.episode_probe {
        gate.episode_probe = p;
    }
    gate.validate()
        .map_err(|e| spec_error(format!("gate options: {e}")))?;
    Ok(ExperimentOptions {
        seeds,
        quick,
        gate,
        lifecycle: Default::default(),
        plan_model: Default::default(),
        horizon: None,
        tail: None,
        agents: Vec::new(),
    })
}

/// `name` (a protocol or `all`) as the protocols `rsca experiment` runs, in its order.
fn protocols(name: &str) -> PyResult<Vec<Protocol>> {
    if name == "all" {
        return Ok(Protocol::ALL.to_vec());
    }
    Protocol::from_name(name).map(|p| vec![p]).ok_or_else(|| {
        spec_error(format!(
            "unknown experiment {name:?}: expected one of {}, {}, all",
            Protocol::ALL.map(|p| p.name()).join(", "),
            Protocol::EXTRA.map(|p| p.name()).join(", ")
        ))
    })
}

fn lab_error(what: &str, e: rsca_lab::LabError) -> PyErr {
    match e {
        rsca_lab::LabError::Config(_) => spec_error(format!("{what}: {e}")),
        other => RscaError::new_err(format!("{what}: {other}")),
    }
}

type UnitRow = (String, Py<PyBytes>, u64);

fn encode_units(py: Python<'_>, units: &[Unit]) -> PyResult<Vec<UnitRow>> {
    units
        .iter()
        .map(|u| {
            let bytes = u.encode().map_err(|e| lab_error("encoding a unit", e))?;
            Ok((u.label(), PyBytes::new(py, &bytes).unbind(), u.weight()))
        })
        .collect()
}

/// The work units of `rsca experiment NAME` with these options: `(label, unit, weight)` each,
/// in the order `rsca experiment` meets them.
#[pyfunction]
pub fn experiment_units(
    py: Python<'_>,
    name: &str,
    seeds: Option<usize>,
    quick: bool,
    gate_json: &str,
) -> PyResult<Vec<UnitRow>> {
    let opts = options(seeds, quick, gate_json)?;
    let ps = protocols(name)?;
    let units = units::experiment_units(&ps, &opts).map_err(|e| lab_error(name, e))?;
    encode_units(py, &units)
}

/// The work units of `rsca sweep` of this configuration (TOML): one per seed.
#[pyfunction]
pub fn sweep_units(py: Python<'_>, config_toml: &str) -> PyResult<Vec<UnitRow>> {
    let c = SweepConfig::from_toml(config_toml).map_err(|e| spec_error(e.to_string()))?;
    let units = units::sweep_units(&c).map_err(|e| lab_error("sweep", e))?;
    encode_units(py, &units)
}

/// The effective sweep configuration (TOML) of a full or partial one, with `seeds` /
/// `first_seed` / `quick` applied as `rsca sweep --seeds --first-seed --quick` applies them,
/// and the command's default results directory for it (`results/sweep-<env>-<gate>`).
#[pyfunction]
#[pyo3(signature = (config_toml, seeds=None, first_seed=None, quick=false))]
pub fn sweep_config(
    config_toml: &str,
    seeds: Option<usize>,
    first_seed: Option<u64>,
    quick: bool,
) -> PyResult<(String, PathBuf)> {
    let mut c = SweepConfig::from_toml(config_toml).map_err(|e| spec_error(e.to_string()))?;
    if quick {
        c = c.quick();
    }
    if let Some(s) = seeds {
        if s == 0 {
            return Err(spec_error("seeds must be >= 1"));
        }
        c.seeds = s;
    }
    if let Some(f) = first_seed {
        c.first_seed = f;
    }
    let c = c.resolved().map_err(|e| spec_error(e.to_string()))?;
    let out = PathBuf::from("results").join(format!(
        "sweep-{}-{}",
        c.env.to_lowercase(),
        format!("{:?}", c.agent.gate.kind).to_lowercase()
    ));
    Ok((c.to_toml(), out))
}

/// Runs one unit (pre-training, then its runs on `threads` threads; 0: rayon's default) with
/// the GIL released, and returns its result.
#[pyfunction]
#[pyo3(signature = (unit, threads=0))]
pub fn run_unit(py: Python<'_>, unit: &[u8], threads: usize) -> PyResult<Py<PyBytes>> {
    let unit = Unit::decode(unit).map_err(|e| spec_error(e.to_string()))?;
    let label = unit.label();
    let out = py.detach(move || -> Result<Vec<u8>, String> {
        let go = || units::run_unit(&unit).and_then(|r| r.encode());
        let r = if threads > 0 {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| format!("worker pool: {e}"))?
                .install(go)
        } else {
            go()
        };
        r.map_err(|e| e.to_string())
    });
    let bytes = out.map_err(|e| RscaError::new_err(format!("unit {label}: {e}")))?;
    Ok(PyBytes::new(py, &bytes).unbind())
}

fn absorb_all(results: &[Bound<'_, PyBytes>]) -> PyResult<Shared> {
    let shared = Shared::default();
    for r in results {
        let r = UnitResult::decode(r.as_bytes()).map_err(|e| spec_error(e.to_string()))?;
        units::absorb(&shared, r);
    }
    Ok(shared)
}

/// Writes `rsca experiment NAME` from unit results, each protocol exactly as the command
/// writes it into `out/<protocol>/`. Returns per protocol `(name, timing JSON)` when it was
/// written, `(name, None)` when results of its units are missing (nothing is then written for
/// it, and nothing is computed here).
#[pyfunction]
pub fn write_experiment(
    py: Python<'_>,
    name: &str,
    seeds: Option<usize>,
    quick: bool,
    gate_json: &str,
    out: PathBuf,
    results: Vec<Bound<'_, PyBytes>>,
) -> PyResult<Vec<(String, Option<String>)>> {
    let opts = options(seeds, quick, gate_json)?;
    let ps = protocols(name)?;
    let shared = absorb_all(&results)?;
    py.detach(move || -> Result<Vec<(String, Option<String>)>, String> {
        let mut rows = Vec::new();
        for p in ps {
            let us = units::experiment_units(&[p], &opts).map_err(|e| e.to_string())?;
            if !units::missing(&us, &shared).is_empty() {
                rows.push((p.name().to_string(), None));
                continue;
            }
            let o = experiment::run(p, &opts, &out, &shared, &NoProgress)
                .map_err(|e| format!("{}: {e}", p.name()))?;
            let t = serde_json::to_string(&o.timing).map_err(|e| e.to_string())?;
            rows.push((p.name().to_string(), Some(t)));
        }
        Ok(rows)
    })
    .map_err(RscaError::new_err)
}

/// Writes `rsca sweep` of this configuration (TOML) from unit results into `out`, as the
/// command writes it; returns `summary.json`'s text. Every unit's result must be there.
#[pyfunction]
pub fn write_sweep_units(
    py: Python<'_>,
    config_toml: &str,
    out: PathBuf,
    results: Vec<Bound<'_, PyBytes>>,
) -> PyResult<String> {
    let c = SweepConfig::from_toml(config_toml).map_err(|e| spec_error(e.to_string()))?;
    let shared = absorb_all(&results)?;
    py.detach(move || -> Result<String, String> {
        let us = units::sweep_units(&c).map_err(|e| e.to_string())?;
        let missing: Vec<String> = units::missing(&us, &shared)
            .iter()
            .map(|u| u.label())
            .collect();
        if !missing.is_empty() {
            return Err(format!("results missing for {}", missing.join(", ")));
        }
        let o = rsca_lab::sweep::run_shared(&c, &out, &NoProgress, &shared)
            .map_err(|e| e.to_string())?;
        serde_json::to_string_pretty(&o.summary).map_err(|e| e.to_string())
    })
    .map_err(RscaError::new_err)
}

/// Runs `rsca experiment NAME` here, in this process, exactly as the command does (one
/// [`Shared`] over its protocols); the reference the Ray driver is compared with.
#[pyfunction]
pub fn experiment_local(
    py: Python<'_>,
    name: &str,
    seeds: Option<usize>,
    quick: bool,
    gate_json: &str,
    out: PathBuf,
) -> PyResult<()> {
    let opts = options(seeds, quick, gate_json)?;
    let ps = protocols(name)?;
    py.detach(move || -> Result<(), String> {
        let shared = Shared::default();
        for p in ps {
            experiment::run(p, &opts, &out, &shared, &NoProgress)
                .map_err(|e| format!("{}: {e}", p.name()))?;
        }
        Ok(())
    })
    .map_err(RscaError::new_err)
}
