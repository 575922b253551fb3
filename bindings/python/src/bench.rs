//! The raw floors of `python -m rsca.bench`: bare iceoryx2 publish-subscribe + events with the
//! protocol's sizes (17 floats up, 6 down), Rust ↔ Rust in one loop, and Python → Rust one
//! round trip per Python call.

use std::thread::JoinHandle;

use pyo3::prelude::*;
use pyo3::types::PyDict;
use rsca_ipc::SessionId;
use rsca_ipc::bench::{
    BenchError, LatencyStats, RawPinger, raw_ping_pong as rust_ping_pong, raw_pong,
};

use crate::client::parse_wait;
use crate::errors::{RscaError, spec_error};

fn bench_error(e: BenchError) -> PyErr {
    RscaError::new_err(format!("raw benchmark: {e}"))
}

fn stats_dict<'py>(py: Python<'py>, s: &LatencyStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("n", s.n)?;
    d.set_item("p50_us", s.p50_us)?;
    d.set_item("p90_us", s.p90_us)?;
    d.set_item("p99_us", s.p99_us)?;
    d.set_item("max_us", s.max_us)?;
    d.set_item("mean_us", s.mean_us)?;
    Ok(d)
}

/// A fresh instance name (`prefix` + 16 random hex digits), for tests and benchmarks.
#[pyfunction]
#[pyo3(signature = (prefix = "py"))]
pub fn random_instance(prefix: &str) -> PyResult<String> {
    let id = SessionId::random().map_err(|e| RscaError::new_err(e.to_string()))?;
    let name = format!("{prefix}{}", &id.to_string()[..16]);
    rsca_ipc::protocol::validate_instance(&name).map_err(|e| spec_error(e.to_string()))?;
    Ok(name)
}

/// Rust ↔ Rust raw round trips between two threads (`iterations` after a warm-up), both
/// sides waiting with `wait`; returns n, p50_us, p90_us, p99_us, max_us, mean_us.
#[pyfunction]
#[pyo3(signature = (instance, iterations = 20000, wait = "spin", spin_us = 20))]
pub fn raw_ping_pong<'py>(
    py: Python<'py>,
    instance: &str,
    iterations: usize,
    wait: &str,
    spin_us: u32,
) -> PyResult<Bound<'py, PyDict>> {
    let w = parse_wait(wait, spin_us)?;
    let inst = instance.to_string();
    let stats = py
        .detach(move || rust_ping_pong(&inst, iterations, w))
        .map_err(bench_error)?;
    stats_dict(py, &stats)
}

/// The ping side driven from Python (one raw round trip per `round_trip()` call) against a
/// pong thread in Rust: the floor of any Python → Rust shared-memory call.
#[pyclass(module = "rsca._rsca", name = "_RawPing")]
pub struct PyRawPing {
    pinger: Option<RawPinger>,
    pong: Option<JoinHandle<Result<u64, BenchError>>>,
    wait: rsca_ipc::WaitStrategy,
}

#[pymethods]
impl PyRawPing {
    /// Starts the pong thread on `instance` and opens the ping side; both wait with `wait`.
    #[new]
    #[pyo3(signature = (instance, wait = "spin", spin_us = 20))]
    fn new(py: Python<'_>, instance: &str, wait: &str, spin_us: u32) -> PyResult<Self> {
        let w = parse_wait(wait, spin_us)?;
        let inst = instance.to_string();
        let pong = std::thread::Builder::new()
            .name("rsca-raw-pong".into())
            .spawn(move || raw_pong(&inst, w))
            .map_err(|e| RscaError::new_err(e.to_string()))?;
        let inst = instance.to_string();
        let pinger = py
            .detach(move || RawPinger::open(&inst))
            .map_err(bench_error)?;
        Ok(PyRawPing {
            pinger: Some(pinger),
            pong: Some(pong),
            wait: w,
        })
    }

    /// One raw round trip (GIL released while waiting, as `Client.step` does).
    fn round_trip(&mut self, py: Python<'_>) -> PyResult<()> {
        let wait = self.wait;
        let p = self
            .pinger
            .as_mut()
            .ok_or_else(|| RscaError::new_err("closed"))?;
        py.detach(|| p.round_trip(wait)).map_err(bench_error)
    }

    /// Stops the pong thread; returns how many pings it answered.
    fn close(&mut self, py: Python<'_>) -> PyResult<u64> {
        self.pinger = None;
        match self.pong.take() {
            None => Ok(0),
            Some(h) => match py.detach(move || h.join()) {
                Ok(r) => r.map_err(bench_error),
                Err(_) => Err(RscaError::new_err("the pong thread panicked")),
            },
        }
    }
}

impl Drop for PyRawPing {
    fn drop(&mut self) {
        self.pinger = None;
        if let Some(h) = self.pong.take() {
            let _ = h.join();
        }
    }
}
