//! `_Monitor`: the daemon's telemetry records (one per step per session) for `rsca.monitor`.

use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::PyTuple;
use rsca_ipc::protocol::{ACT_FLAG_WARMING_UP, MODE_SLOW, trigger_from_u32};
use rsca_ipc::{TelemetryRecord, TelemetrySubscriber};

use crate::errors::{RscaError, spec_error};

/// One record as a flat tuple: (session, step, alpha, uncertainty, slow, latency_us,
/// difficulty, deadline_missed, surprise, signal, trigger, warming_up, plan_iterations). Built
/// from two tuples, since pyo3 converts tuples of at most 12 elements.
fn tuple<'py>(py: Python<'py>, r: &TelemetryRecord) -> PyResult<Bound<'py, PyTuple>> {
    let head = (
        r.session_id().to_string(),
        r.step,
        r.alpha,
        r.uncertainty,
        r.mode == MODE_SLOW,
        r.latency_us,
        r.difficulty,
        r.deadline_missed != 0,
    )
        .into_pyobject(py)?;
    let tail = (
        r.surprise,
        r.signal,
        trigger_from_u32(r.trigger).name(),
        r.flags & ACT_FLAG_WARMING_UP != 0,
        r.plan_iterations,
    )
        .into_pyobject(py)?;
    let items: Vec<Bound<'py, PyAny>> = head.iter().chain(tail.iter()).collect();
    PyTuple::new(py, items)
}

/// A subscription to an instance's telemetry (the Rust half of `rsca.monitor.Monitor`).
#[pyclass(module = "rsca._rsca", name = "_Monitor")]
pub struct PyMonitor {
    sub: TelemetrySubscriber,
}

#[pymethods]
impl PyMonitor {
    /// Subscribes to `instance`'s telemetry (works before the daemon starts).
    #[new]
    fn new(instance: &str) -> PyResult<Self> {
        let sub = TelemetrySubscriber::new(instance).map_err(|e| match e {
            rsca_ipc::TelemetryError::Instance(e) => spec_error(e.to_string()),
            e => RscaError::new_err(e.to_string()),
        })?;
        Ok(PyMonitor { sub })
    }

    /// Returns up to `max` pending records; waits up to `timeout` seconds (GIL released) for
    /// the first one. An empty list means none arrived in time.
    #[pyo3(signature = (max = 1024, timeout = 0.0))]
    fn poll<'py>(
        &self,
        py: Python<'py>,
        max: usize,
        timeout: f64,
    ) -> PyResult<Vec<Bound<'py, PyTuple>>> {
        if !(timeout.is_finite() && (0.0..=3600.0).contains(&timeout)) {
            return Err(spec_error(format!(
                "timeout must be in [0, 3600] s, got {timeout}"
            )));
        }
        let sub = &self.sub;
        let records = py.detach(|| {
            let until = Instant::now() + Duration::from_secs_f64(timeout);
            let mut out = Vec::new();
            loop {
                while out.len() < max {
                    match sub.try_recv() {
                        Ok(Some(r)) => out.push(r),
                        Ok(None) => break,
                        Err(e) => return Err(RscaError::new_err(e.to_string())),
                    }
                }
                if !out.is_empty() || Instant::now() >= until {
                    return Ok(out);
                }
                std::thread::sleep(Duration::from_micros(500));
            }
        })?;
        records.iter().map(|r| tuple(py, r)).collect()
    }
}
