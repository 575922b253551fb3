//! The raw floors of `python -m rsca.bench`: bare iceoryx2 publish-subscribe + events with the
//! protocol's sizes (17 floats up, 6 down), Rust ↔ Rust in one loop, and Python → Rust one
//! round trip per Python call; and the stall canary that sorts its slow round trips into the
//! host's and rsca's.

use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pyo3::prelude::*;
use pyo3::types::PyDict;
use rsca_ipc::SessionId;
use rsca_ipc::bench::{
    BenchError, LatencyStats, RawPinger, raw_ping_pong as rust_ping_pong, raw_pong,
};
use rsca_ipc::canary::{Canary, CanaryLog};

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

/// `CLOCK_MONOTONIC` in ns: the clock of Python's `time.monotonic_ns()` and, on Linux,
/// `time.perf_counter_ns()`.
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec and CLOCK_MONOTONIC always exists.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec.max(0) as u64) * 1_000_000_000 + ts.tv_nsec.max(0) as u64
}

/// The stall canary ([`rsca_ipc::canary`]) for Python loops: a Rust thread (no GIL) waking
/// every millisecond. `stop()` returns its summary; `attribute(lapses)` then sorts
/// `(start_ns, end_ns)` windows taken with `time.perf_counter_ns()` into the host's and rsca's.
#[pyclass(module = "rsca._rsca", name = "_StallCanary")]
pub struct PyStallCanary {
    canary: Option<Canary>,
    log: Option<CanaryLog>,
    /// one instant on both clocks, to map Python's ns onto `Instant`
    base: (Instant, u64),
}

#[pymethods]
impl PyStallCanary {
    /// Starts the canary thread.
    #[new]
    fn new() -> PyResult<Self> {
        let canary = Canary::start().map_err(|e| RscaError::new_err(e.to_string()))?;
        Ok(PyStallCanary {
            canary: Some(canary),
            log: None,
            base: (Instant::now(), monotonic_ns()),
        })
    }

    /// `CLOCK_MONOTONIC` now, ns (what `time.perf_counter_ns()` reads on Linux).
    #[staticmethod]
    fn now_ns() -> u64 {
        monotonic_ns()
    }

    /// Stops the threads (one per CPU) and returns canaries, wakes, late_wakes, stalls_5ms,
    /// max_oversleep_us and cpu_share (their CPU time over their wall time, in cores).
    fn stop<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        if let Some(c) = self.canary.take() {
            self.log = Some(py.detach(move || c.stop()));
        }
        let log = self.log.as_ref().cloned().unwrap_or_default();
        let d = PyDict::new(py);
        d.set_item("canaries", log.canaries)?;
        d.set_item("wakes", log.wakes)?;
        d.set_item("late_wakes", log.late_wakes)?;
        d.set_item("stalls_5ms", log.stall_count)?;
        d.set_item("max_oversleep_us", log.max_oversleep.as_micros() as u64)?;
        d.set_item("cpu_share", log.cpu_share())?;
        Ok(d)
    }

    /// `(host, rsca)`: how many of the `(start_ns, end_ns)` windows a host stall explains, and
    /// how many it does not. Call after `stop()`.
    fn attribute(&self, lapses: Vec<(u64, u64)>) -> PyResult<(u64, u64)> {
        let log = self
            .log
            .as_ref()
            .ok_or_else(|| RscaError::new_err("attribute() needs stop() first"))?;
        let (t0, ns0) = self.base;
        let at = |ns: u64| {
            if ns >= ns0 {
                t0 + Duration::from_nanos(ns - ns0)
            } else {
                t0.checked_sub(Duration::from_nanos(ns0 - ns)).unwrap_or(t0)
            }
        };
        let a = log.attribute(lapses.into_iter().map(|(a, b)| (at(a), at(b.max(a)))));
        Ok((a.host, a.rsca))
    }
}
