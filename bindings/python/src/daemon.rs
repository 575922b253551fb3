//! `_Daemon`: `rsca_daemon::Daemon::run` on a background thread of this process, and the
//! probes behind `rsca.Daemon.attach` and the tests' shared-memory checks.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, NodeState};
use iceoryx2::prelude::{
    CallbackProgression, NodeName, PortFactory, ServiceName, SignalHandlingMode,
};
use iceoryx2::service::Service;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use rsca_daemon::config::DaemonConfig;
use rsca_daemon::{Daemon, DaemonError, DaemonReport};
use rsca_ipc::protocol::{hello_service_name, validate_instance};
use rsca_ipc::{HelloHeader, Ipc, Limits, SessionSpec};

use crate::errors::{DaemonUnavailable, RscaError, spec_error};

type DaemonThread = JoinHandle<Result<DaemonReport, DaemonError>>;

/// A node for probing, with iceoryx2's signal handling off (as every rsca node).
fn probe_node() -> Result<Node<Ipc>, String> {
    let name = NodeName::new("rsca-py-probe").map_err(|e| format!("{e:?}"))?;
    NodeBuilder::new()
        .name(&name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| format!("iceoryx2 node: {e:?}"))
}

/// Whether a daemon serves `instance` now: its hello service exists and has a subscriber.
fn is_serving(node: &Node<Ipc>, instance: &str) -> bool {
    let Ok(name) = ServiceName::new(&hello_service_name(instance)) else {
        return false;
    };
    match node
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<HelloHeader>()
        .open()
    {
        Ok(s) => s.dynamic_config().number_of_subscribers() > 0,
        Err(_) => false,
    }
}

/// Whether a daemon serves `instance`, waiting up to `timeout` seconds for one to appear.
#[pyfunction]
#[pyo3(signature = (instance, timeout = 0.0))]
pub fn serving(py: Python<'_>, instance: &str, timeout: f64) -> PyResult<bool> {
    validate_instance(instance).map_err(|e| spec_error(e.to_string()))?;
    if !(timeout.is_finite() && (0.0..=3600.0).contains(&timeout)) {
        return Err(spec_error(format!(
            "timeout must be in [0, 3600] s, got {timeout}"
        )));
    }
    let inst = instance.to_string();
    py.detach(move || {
        let node = probe_node().map_err(RscaError::new_err)?;
        node.try_cleanup_dead_nodes();
        let until = Instant::now() + Duration::from_secs_f64(timeout);
        loop {
            if is_serving(&node, &inst) {
                return Ok(true);
            }
            if Instant::now() >= until {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    })
}

/// The names of the iceoryx2 services of `instance` that exist now (after a dead-node
/// cleanup): empty once every daemon and client of the instance is gone.
#[pyfunction]
pub fn services(py: Python<'_>, instance: &str) -> PyResult<Vec<String>> {
    validate_instance(instance).map_err(|e| spec_error(e.to_string()))?;
    let prefix = format!("rsca/{instance}/");
    py.detach(move || {
        let node = probe_node().map_err(RscaError::new_err)?;
        node.try_cleanup_dead_nodes();
        drop(node);
        let mut v = Vec::new();
        Ipc::list(Config::global_config(), |s| {
            let name = s.static_details.name().as_str().to_string();
            if name.starts_with(&prefix) {
                v.push(name);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| RscaError::new_err(format!("iceoryx2 service list: {e:?}")))?;
        v.sort();
        Ok(v)
    })
}

/// Removes the resources of dead iceoryx2 nodes (killed processes); returns how many dead
/// nodes were found.
#[pyfunction]
pub fn cleanup_dead_nodes(py: Python<'_>) -> PyResult<usize> {
    py.detach(|| {
        let mut dead = 0usize;
        Node::<Ipc>::list(Config::global_config(), |state| {
            if let NodeState::Dead(view) = state {
                dead += 1;
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        })
        .map_err(|e| RscaError::new_err(format!("iceoryx2 node list: {e:?}")))?;
        Ok(dead)
    })
}

/// Checks a session spec (JSON) as `Client` would before connecting; returns it normalised
/// (every default filled in).
#[pyfunction]
pub fn validate_spec(spec_json: &str) -> PyResult<String> {
    let spec: SessionSpec =
        serde_json::from_str(spec_json).map_err(|e| spec_error(format!("session spec: {e}")))?;
    spec.validate(&Limits::default())
        .map_err(|e| spec_error(e.to_string()))?;
    serde_json::to_string(&spec).map_err(|e| spec_error(e.to_string()))
}

/// The daemon's default configuration (`rsca.toml` shape) as JSON.
#[pyfunction]
pub fn default_daemon_config() -> PyResult<String> {
    serde_json::to_string(&DaemonConfig::default()).map_err(|e| spec_error(e.to_string()))
}

fn report_dict<'py>(py: Python<'py>, r: &DaemonReport) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("accepted", r.accepted)?;
    d.set_item("rejected", r.rejected)?;
    d.set_item("dead_clients", r.dead_clients)?;
    d.set_item("decisions", r.decisions)?;
    d.set_item("deadline_misses", r.deadline_misses)?;
    d.set_item("checkpoints", r.checkpoints)?;
    d.set_item("checkpoint_failures", r.checkpoint_failures)?;
    d.set_item("idle_reclaimed", r.idle_reclaimed)?;
    Ok(d)
}

/// The rsca daemon hosted on a background thread of this process (the Rust half of
/// `rsca.Daemon`).
#[pyclass(module = "rsca._rsca", name = "_Daemon")]
pub struct PyDaemon {
    instance: String,
    stop: Arc<AtomicBool>,
    thread: Option<DaemonThread>,
    report: Option<DaemonReport>,
}

impl PyDaemon {
    /// Stops the thread (if running) and keeps its report.
    fn shutdown(&mut self) -> Result<(), String> {
        let Some(t) = self.thread.take() else {
            return Ok(());
        };
        self.stop.store(true, Ordering::Release);
        match t.join() {
            Ok(Ok(r)) => {
                self.report = Some(r);
                Ok(())
            }
            Ok(Err(e)) => Err(e.to_string()),
            Err(_) => Err("the daemon thread panicked".into()),
        }
    }
}

#[pymethods]
impl PyDaemon {
    /// Starts a daemon with `config_json` (the `rsca.toml` fields as JSON; missing fields take
    /// their defaults) and waits up to `ready_timeout` seconds until it serves.
    #[new]
    #[pyo3(signature = (config_json, ready_timeout = 10.0))]
    fn new(py: Python<'_>, config_json: &str, ready_timeout: f64) -> PyResult<Self> {
        let config: DaemonConfig = serde_json::from_str(config_json)
            .map_err(|e| spec_error(format!("daemon config: {e}")))?;
        config.validate().map_err(spec_error)?;
        validate_instance(&config.instance).map_err(|e| spec_error(e.to_string()))?;
        if !(ready_timeout.is_finite() && ready_timeout > 0.0 && ready_timeout <= 3600.0) {
            return Err(spec_error(format!(
                "ready_timeout must be in (0, 3600] s, got {ready_timeout}"
            )));
        }
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let instance = config.instance.clone();
        let thread = std::thread::Builder::new()
            .name("rsca-daemon".into())
            .spawn(move || Daemon::run(&config, s))
            .map_err(|e| RscaError::new_err(format!("cannot start the daemon thread: {e}")))?;
        let inst = instance.clone();
        // Wait until the hello service has the daemon's subscriber, or the thread ended.
        let outcome: Result<DaemonThread, String> = py.detach(move || {
            let node = probe_node()?;
            let until = Instant::now() + Duration::from_secs_f64(ready_timeout);
            loop {
                if thread.is_finished() {
                    return Err(match thread.join() {
                        Ok(Ok(_)) => "the daemon stopped right after starting".to_string(),
                        Ok(Err(e)) => e.to_string(),
                        Err(_) => "the daemon thread panicked".to_string(),
                    });
                }
                if is_serving(&node, &inst) {
                    return Ok(thread);
                }
                if Instant::now() >= until {
                    // Leave it a chance to stop cleanly before reporting.
                    return Err(format!(
                        "the daemon did not serve instance {inst:?} within {ready_timeout} s"
                    ));
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        match outcome {
            Ok(thread) => Ok(PyDaemon {
                instance,
                stop,
                thread: Some(thread),
                report: None,
            }),
            Err(msg) => {
                stop.store(true, Ordering::Release);
                Err(DaemonUnavailable::new_err(format!(
                    "could not host a daemon: {msg}"
                )))
            }
        }
    }

    /// Stops the daemon (every client is told SHUTDOWN) and returns its report
    /// (accepted, rejected, dead_clients, decisions, deadline_misses, checkpoints,
    /// checkpoint_failures, idle_reclaimed). Idempotent.
    fn stop<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let mut this = std::mem::replace(
            self,
            PyDaemon {
                instance: self.instance.clone(),
                stop: Arc::clone(&self.stop),
                thread: None,
                report: self.report.clone(),
            },
        );
        let r = py.detach(move || this.shutdown().map(|_| this.report.take()));
        match r {
            Ok(rep) => {
                if rep.is_some() {
                    self.report = rep;
                }
                self.report.as_ref().map(|r| report_dict(py, r)).transpose()
            }
            Err(msg) => Err(RscaError::new_err(format!("daemon: {msg}"))),
        }
    }

    /// Whether the daemon thread is serving.
    #[getter]
    fn running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// The instance it serves.
    #[getter]
    fn instance(&self) -> &str {
        &self.instance
    }

    /// The report of a stopped daemon, else None.
    #[getter]
    fn report<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.report.as_ref().map(|r| report_dict(py, r)).transpose()
    }
}

impl Drop for PyDaemon {
    /// A daemon object that is garbage-collected stops its thread.
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}
