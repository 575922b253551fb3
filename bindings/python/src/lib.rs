//! # `rsca._rsca` — the Rust half of the `rsca` Python package
//!
//! A thin pyo3 layer over the workspace crates; the Python package (`py_src/rsca/`) wraps it
//! in gymnasium's vocabulary and carries the stubs and docstrings users read.
//!
//! - [`client`]: `_Client`, one session with the daemon over `rsca_ipc::Client`. The
//!   observation goes from the numpy buffer straight into the loaned shared-memory sample
//!   (float32, contiguous) or through one cast (float64, lists); shape, dtype and finiteness
//!   are checked before anything is sent; the GIL is released while the reply is awaited.
//! - [`daemon`]: `_Daemon`, `rsca_daemon::Daemon::run` hosted on a background thread, and the
//!   probes behind `rsca.Daemon.attach` (is an instance served?) and the tests' leak checks.
//! - [`telemetry`]: `_Monitor`, the daemon's per-step telemetry records.
//! - [`gate`]: the gate's signal and calibration names, `GateConfig::default()` and
//!   `GateConfig::paper()`, for the checks and docs of `Client(gate=…)`.
//! - [`envs`]: `_Env`, rsca-envs' built-in simulators (gymnasium-exact), for parity tests.
//! - [`sweep`]: `write_sweep`, the Python sweep's records through rsca-lab's own aggregation
//!   and result files (the same metrics code as `rsca sweep`).
//! - [`detection`]: `write_detection`, a Python detection experiment's runs through rsca-lab's
//!   metrics, rows, rule and files (the same code as `rsca experiment detection`).
//! - [`lab`]: rsca-lab's work units for `rsca.ray`: cut an experiment or sweep into units,
//!   run one (GIL released), write many units' results as `rsca experiment` does.
//! - [`bench`]: the raw iceoryx2 floors that `python -m rsca.bench` compares with.
//!
//! Errors become the Python exceptions of `rsca._errors` ([`errors`]).
//!
//! iceoryx2 installs its own handlers for SIGINT, SIGTERM, SIGTSTP and other signals the first
//! time its process-wide signal singleton is touched (the hosted daemon's WaitSet does, checking
//! for termination requests); in a Python process that would turn Ctrl-C into nothing.
//! [`signals::init`] lets iceoryx2 create the singleton at import time and then restores
//! whatever the process had, so Python keeps its own signal handling.
#![deny(missing_docs)]

use pyo3::prelude::*;

pub mod bench;
pub mod client;
pub mod daemon;
pub mod detection;
pub mod envs;
pub mod errors;
pub mod gate;
pub mod lab;
pub mod signals;
pub mod sweep;
pub mod telemetry;

/// The extension module.
#[pymodule]
fn _rsca(m: &Bound<'_, PyModule>) -> PyResult<()> {
    rsca_ipc::quiet_iceoryx2_log();
    signals::init().map_err(pyo3::exceptions::PyOSError::new_err)?;
    m.add("PROTOCOL_VERSION", rsca_ipc::PROTOCOL_VERSION)?;
    m.add("DEFAULT_INSTANCE", rsca_ipc::DEFAULT_INSTANCE)?;
    m.add("ENV_IDS", rsca_envs::KNOWN_IDS.to_vec())?;
    m.add("GATE_SIGNALS", gate::signal_names())?;
    m.add("GATE_CALIBRATIONS", gate::calibration_names())?;
    m.add_class::<client::PyClient>()?;
    m.add_class::<client::PyReply>()?;
    m.add_class::<daemon::PyDaemon>()?;
    m.add_class::<telemetry::PyMonitor>()?;
    m.add_class::<envs::PyEnv>()?;
    m.add_class::<bench::PyRawPing>()?;
    m.add_class::<bench::PyStallCanary>()?;
    m.add_function(wrap_pyfunction!(daemon::serving, m)?)?;
    m.add_function(wrap_pyfunction!(daemon::services, m)?)?;
    m.add_function(wrap_pyfunction!(daemon::cleanup_dead_nodes, m)?)?;
    m.add_function(wrap_pyfunction!(daemon::validate_spec, m)?)?;
    m.add_function(wrap_pyfunction!(daemon::default_daemon_config, m)?)?;
    m.add_function(wrap_pyfunction!(gate::default_gate, m)?)?;
    m.add_function(wrap_pyfunction!(gate::paper_gate, m)?)?;
    m.add_function(wrap_pyfunction!(client::encode_spec, m)?)?;
    m.add_function(wrap_pyfunction!(client::raw_hello, m)?)?;
    m.add_function(wrap_pyfunction!(sweep::write_sweep, m)?)?;
    m.add_function(wrap_pyfunction!(detection::write_detection, m)?)?;
    m.add_function(wrap_pyfunction!(envs::difficulty_range, m)?)?;
    m.add_function(wrap_pyfunction!(lab::experiment_units, m)?)?;
    m.add_function(wrap_pyfunction!(lab::sweep_units, m)?)?;
    m.add_function(wrap_pyfunction!(lab::sweep_config, m)?)?;
    m.add_function(wrap_pyfunction!(lab::run_unit, m)?)?;
    m.add_function(wrap_pyfunction!(lab::write_experiment, m)?)?;
    m.add_function(wrap_pyfunction!(lab::write_sweep_units, m)?)?;
    m.add_function(wrap_pyfunction!(lab::experiment_local, m)?)?;
    m.add_function(wrap_pyfunction!(bench::raw_ping_pong, m)?)?;
    m.add_function(wrap_pyfunction!(bench::random_instance, m)?)?;
    m.add_function(wrap_pyfunction!(signals::signals_preserved, m)?)?;
    Ok(())
}
