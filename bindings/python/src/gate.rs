//! The gate's vocabulary for `rsca.Client(gate=…)`: the signal and calibration names, the
//! defaults and the paper's gate, all read from rsca-core, so that the Python checks and docs
//! never restate them.

use pyo3::prelude::*;
use pyo3::types::PyDict;
use rsca_core::gate::GateConfig;
use rsca_core::uncertainty::{Calibration, Signal};

use crate::errors::spec_error;

/// The names `gate["signal"]` accepts, in rsca-core's order.
pub fn signal_names() -> Vec<&'static str> {
    Signal::ALL.iter().map(|s| s.name()).collect()
}

/// The names `gate["calibration"]` accepts, in rsca-core's order.
pub fn calibration_names() -> Vec<&'static str> {
    Calibration::ALL.iter().map(|c| c.name()).collect()
}

/// `GateConfig::default()` as a dict of its fields (what a session gets for every field the
/// `gate=` argument leaves out).
#[pyfunction]
pub fn default_gate(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    gate_dict(py, &GateConfig::default())
}

/// `GateConfig::paper()` as a dict of its fields: the paper's gate input (Eq. 6's
/// disagreement against the absolute τ, sampled selection).
#[pyfunction]
pub fn paper_gate(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    gate_dict(py, &GateConfig::paper())
}

/// A gate configuration as a dict of its fields. Built through serde so that it always has
/// every field; the shock threshold is set from the value itself because JSON cannot hold its
/// default, +inf.
fn gate_dict<'py>(py: Python<'py>, g: &GateConfig) -> PyResult<Bound<'py, PyDict>> {
    let v = serde_json::to_value(g).map_err(|e| spec_error(e.to_string()))?;
    let serde_json::Value::Object(fields) = v else {
        return Err(spec_error("GateConfig did not serialise to an object"));
    };
    let d = PyDict::new(py);
    for (k, v) in fields {
        match v {
            serde_json::Value::String(s) => d.set_item(k, s)?,
            serde_json::Value::Bool(b) => d.set_item(k, b)?,
            serde_json::Value::Number(n) => d.set_item(k, n.as_f64())?,
            other => d.set_item(k, other.to_string())?,
        }
    }
    d.set_item("theta_shock", g.theta_shock)?;
    Ok(d)
}
