//! `_Client`: one session with the daemon (`rsca.Client` subclasses it in Python).
//!
//! The hot path (`reset`/`step`) is a single Rust call from Python: the observation is checked
//! (shape, dtype, finiteness) while the GIL is held, then the GIL is released for
//! `rsca_ipc::Client::step`, which writes the floats into a loaned shared-memory sample, sends,
//! notifies and waits. A contiguous float32 array is read in place (no copy before the shared
//! memory); float64 arrays and Python sequences are cast once into a reusable buffer.

use std::time::{Duration, Instant};

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use rsca_core::agent::{Phase, Timings};
use rsca_core::uncertainty::Trigger;
use rsca_core::{ActionSpace, Mode};
use rsca_ipc::{
    Client, ClientError, ClientOptions, HelloHeader, Limits, RawHello, Reply, SessionId,
    SessionSpec, WaitStrategy,
};

use crate::errors::{ProtocolError, RscaError, client_error, spec_error};

/// Parses the wait strategy's name.
pub fn parse_wait(wait: &str, spin_us: u32) -> PyResult<WaitStrategy> {
    match wait {
        "spin" => Ok(WaitStrategy::Spin),
        "block" => Ok(WaitStrategy::Block),
        "hybrid" => Ok(WaitStrategy::Hybrid { spin_us }),
        other => Err(spec_error(format!(
            "wait must be 'spin', 'block' or 'hybrid', got {other:?}"
        ))),
    }
}

/// A timeout in seconds → a bounded, positive `Duration`.
pub fn parse_timeout(seconds: f64) -> PyResult<Duration> {
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
        return Err(spec_error(format!(
            "timeout must be in (0, 3600] seconds, got {seconds}"
        )));
    }
    Ok(Duration::from_secs_f64(seconds))
}

/// The last DECISION/DONE reply, copied out of the client.
#[derive(Debug, Clone, Default)]
struct Last {
    seq: u64,
    done: bool,
    slow: bool,
    alpha: f64,
    alpha_raw: f64,
    uncertainty: f64,
    surprise: f64,
    signal: f64,
    trigger: Trigger,
    plan_iterations: u32,
    deadline_missed: bool,
    trained: bool,
    warming_up: bool,
    phase: Phase,
    timings: Timings,
    round_trip_us: f64,
    action: Vec<f32>,
}

impl Last {
    fn capture(&mut self, r: &Reply<'_>, round_trip: Duration) {
        self.seq = r.seq;
        self.done = r.is_done();
        self.slow = r.mode == Mode::Slow;
        self.alpha = r.alpha;
        self.alpha_raw = r.alpha_raw;
        self.uncertainty = r.uncertainty;
        self.surprise = r.surprise;
        self.signal = r.signal;
        self.trigger = r.trigger;
        self.plan_iterations = r.plan_iterations;
        self.deadline_missed = r.deadline_missed;
        self.trained = r.trained;
        self.warming_up = r.warming_up;
        self.phase = r.phase;
        self.timings = r.timings;
        self.round_trip_us = round_trip.as_secs_f64() * 1e6;
        self.action.clear();
        self.action.extend_from_slice(r.action);
    }
}

/// What the daemon answered to one `reset`/`step`: `client.last`.
#[pyclass(module = "rsca._rsca", name = "Reply", frozen, get_all)]
#[derive(Debug, Clone)]
pub struct PyReply {
    /// The message's sequence number.
    pub seq: u64,
    /// True when the step ended the episode (no action).
    pub done: bool,
    /// `"fast"` (the L-layer acted) or `"slow"` (the planner acted).
    pub mode: &'static str,
    /// α_t after this step.
    pub alpha: f64,
    /// σ(k(x − τ)) of this step (x: `signal`).
    pub alpha_raw: f64,
    /// U(s_t), the ensemble's disagreement D_t (Eq. 6).
    pub uncertainty: f64,
    /// S_t, the surprise of the transition that led here (its standardised residual against
    /// the ensemble's prediction); 0 before the first fit.
    pub surprise: f64,
    /// x_t, the gate's input: the session's signal (`gate["signal"]`) after calibration.
    pub signal: f64,
    /// Which signal set x_t: `"disagreement"`, `"surprise"`, `"entropy"` or `"none"` (the
    /// warm-up, or a final step).
    pub trigger: &'static str,
    /// CEM iterations run.
    pub plan_iterations: u32,
    /// The step overran the session's deadline.
    pub deadline_missed: bool,
    /// An online ensemble update ran inside this step (sessions with `inline_training`).
    pub trained: bool,
    /// The session is still warming up: collecting its warm-up transitions, waiting for its
    /// warm-up fit, or in its calibration window (`calibration_steps`, under nominal
    /// calibration). The L-layer acted and the gate was not consulted; False from the first
    /// gated decision on.
    pub warming_up: bool,
    /// Where the session is: `"warmup"` (its warm-up transitions and fit), `"distilling"`
    /// (`l_layer="distill"`: CEM acts while the daemon distils the L-layer from it),
    /// `"calibrating"` (the calibration window) or `"gating"` (the gate decides).
    pub phase: &'static str,
    /// L-layer time inside the daemon, µs.
    pub policy_us: f32,
    /// U(s) time inside the daemon, µs.
    pub uncertainty_us: f32,
    /// CEM time inside the daemon, µs.
    pub plan_us: f32,
    /// Online-update time inside the daemon, µs.
    pub train_us: f32,
    /// The whole step inside the daemon, µs.
    pub total_us: f32,
    /// This process's round trip (send → reply), µs.
    pub round_trip_us: f64,
    /// The action floats as received (empty for a final step).
    pub action: Vec<f32>,
}

#[pymethods]
impl PyReply {
    /// The timings as a dict.
    #[getter]
    fn timings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("policy_us", self.policy_us)?;
        d.set_item("uncertainty_us", self.uncertainty_us)?;
        d.set_item("plan_us", self.plan_us)?;
        d.set_item("train_us", self.train_us)?;
        d.set_item("total_us", self.total_us)?;
        d.set_item("round_trip_us", self.round_trip_us)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Reply(seq={}, mode='{}', alpha={:.4}, uncertainty={:.4}, surprise={:.4}, signal={:.4}, trigger='{}', warming_up={}, phase='{}', done={}, round_trip_us={:.1})",
            self.seq,
            self.mode,
            self.alpha,
            self.uncertainty,
            self.surprise,
            self.signal,
            self.trigger,
            py_bool(self.warming_up),
            self.phase,
            py_bool(self.done),
            self.round_trip_us
        )
    }
}

/// `True` / `False`, as Python prints them.
fn py_bool(b: bool) -> &'static str {
    if b { "True" } else { "False" }
}

/// Where an observation's floats are: in the caller's float32 array, or in our buffer.
enum Floats<'py> {
    Borrowed(PyReadonlyArray1<'py, f32>),
    Buffer,
}

/// Checks `obj` as a vector of `dim` finite floats. A contiguous float32 array is borrowed;
/// anything else accepted (float64 arrays, non-contiguous float32 arrays, Python sequences of
/// numbers) is cast once into `buf`.
fn load_floats<'py>(
    obj: &Bound<'py, PyAny>,
    dim: usize,
    buf: &mut Vec<f32>,
    what: &str,
) -> PyResult<Floats<'py>> {
    if let Ok(arr) = obj.cast::<PyArray1<f32>>() {
        let ro = arr
            .try_readonly()
            .map_err(|e| spec_error(format!("{what}: {e}")))?;
        if ro.len() != dim {
            return Err(spec_error(format!(
                "{what} has shape ({},), expected ({dim},)",
                ro.len()
            )));
        }
        if let Ok(s) = ro.as_slice() {
            check_finite(s, what)?;
            return Ok(Floats::Borrowed(ro));
        }
        buf.clear();
        buf.extend(ro.as_array().iter().copied());
        check_finite(buf, what)?;
        return Ok(Floats::Buffer);
    }
    if let Ok(arr) = obj.cast::<PyUntypedArray>() {
        if arr.ndim() != 1 || arr.len() != dim {
            return Err(spec_error(format!(
                "{what} has shape {:?}, expected ({dim},)",
                arr.shape()
            )));
        }
        let Ok(arr64) = obj.cast::<PyArray1<f64>>() else {
            let dtype = arr.dtype().str().map(|s| s.to_string()).unwrap_or_default();
            return Err(spec_error(format!(
                "{what} has dtype {dtype}, expected float32 or float64"
            )));
        };
        let ro = arr64
            .try_readonly()
            .map_err(|e| spec_error(format!("{what}: {e}")))?;
        buf.clear();
        match ro.as_slice() {
            Ok(s) => buf.extend(s.iter().map(|&x| x as f32)),
            Err(_) => buf.extend(ro.as_array().iter().map(|&x| x as f32)),
        }
        check_finite(buf, what)?;
        return Ok(Floats::Buffer);
    }
    // A Python sequence of numbers (or a scalar for a one-dimensional vector).
    let values: Vec<f64> = match obj.extract::<Vec<f64>>() {
        Ok(v) => v,
        Err(_) => match obj.extract::<f64>() {
            Ok(x) => vec![x],
            Err(_) => {
                return Err(spec_error(format!(
                    "{what} must be a numpy array of float32/float64 or a sequence of numbers, got {}",
                    obj.get_type()
                        .name()
                        .map(|n| n.to_string())
                        .unwrap_or_default()
                )));
            }
        },
    };
    if values.len() != dim {
        return Err(spec_error(format!(
            "{what} has {} values, expected {dim}",
            values.len()
        )));
    }
    buf.clear();
    buf.extend(values.iter().map(|&x| x as f32));
    check_finite(buf, what)?;
    Ok(Floats::Buffer)
}

fn check_finite(v: &[f32], what: &str) -> PyResult<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(spec_error(format!(
            "{what}[{i}] is {} (after the cast to float32): values must be finite",
            v[i]
        ))),
    }
}

/// One session with the rsca daemon (the Rust half of `rsca.Client`).
#[pyclass(module = "rsca._rsca", name = "_Client", subclass)]
pub struct PyClient {
    client: Option<Client>,
    instance: String,
    session: String,
    spec: SessionSpec,
    obs_dim: usize,
    /// `Some(n)` for Discrete(n).
    discrete: Option<usize>,
    action_dim: usize,
    client_l_layer: bool,
    obs_buf: Vec<f32>,
    act_buf: Vec<f32>,
    last: Option<Last>,
    resumed: bool,
}

impl PyClient {
    /// The client's own L-layer action, checked, into `act_buf`.
    fn load_action(&mut self, action: &Bound<'_, PyAny>) -> PyResult<()> {
        match self.discrete {
            Some(n) => {
                let a: i64 = if let Ok(i) = action.extract::<i64>() {
                    i
                } else if let Ok(arr) = action.cast::<PyUntypedArray>() {
                    if arr.len() != 1 {
                        return Err(spec_error(format!(
                            "action must be one Discrete index, got shape {:?}",
                            arr.shape()
                        )));
                    }
                    action
                        .call_method0("item")?
                        .extract::<i64>()
                        .map_err(|_| spec_error("action must be an integer Discrete index"))?
                } else {
                    return Err(spec_error("action must be an integer Discrete index"));
                };
                if a < 0 || a as u64 >= n as u64 {
                    return Err(spec_error(format!("action {a} is outside Discrete({n})")));
                }
                self.act_buf.clear();
                self.act_buf.push(a as f32);
                Ok(())
            }
            None => {
                let mut buf = std::mem::take(&mut self.act_buf);
                let r = load_floats(action, self.action_dim, &mut buf, "action");
                if let Ok(Floats::Borrowed(ro)) = &r {
                    buf.clear();
                    buf.extend_from_slice(ro.as_slice().unwrap_or(&[]));
                }
                self.act_buf = buf;
                r.map(|_| ())
            }
        }
    }

    /// Sends one RESET (`step == None`) or STEP and returns the action for Python.
    #[allow(clippy::too_many_arguments)]
    fn exchange<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        step: Option<(f32, bool, bool)>,
        action: Option<&Bound<'py, PyAny>>,
        difficulty: Option<f64>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        if self.client.is_none() {
            return Err(ProtocolError::new_err("the client is closed"));
        }
        let is_final = step.is_some_and(|(_, term, trunc)| term || trunc);
        let client_action = match action {
            Some(a) if !a.is_none() => {
                self.load_action(a)?;
                true
            }
            _ => {
                if self.client_l_layer && !is_final {
                    return Err(spec_error(
                        "this session's L-layer is 'client': pass action= (your policy's action for obs)",
                    ));
                }
                false
            }
        };
        let difficulty = match difficulty {
            None => None,
            Some(d) if d.is_finite() && (d as f32).is_finite() => Some(d as f32),
            Some(d) => return Err(spec_error(format!("difficulty must be finite, got {d}"))),
        };
        if let Some((reward, _, _)) = step
            && !reward.is_finite()
        {
            return Err(spec_error(format!(
                "reward must be finite (as float32), got {reward}"
            )));
        }
        let mut obs_buf = std::mem::take(&mut self.obs_buf);
        let floats = match load_floats(obs, self.obs_dim, &mut obs_buf, "observation") {
            Ok(f) => f,
            Err(e) => {
                self.obs_buf = obs_buf;
                return Err(e);
            }
        };
        let obs_slice: &[f32] = match &floats {
            Floats::Borrowed(ro) => ro.as_slice().unwrap_or(&obs_buf),
            Floats::Buffer => &obs_buf,
        };
        let act_slice: Option<&[f32]> = client_action.then_some(&self.act_buf[..]);
        let mut last = self.last.take().unwrap_or_default();
        let client = self
            .client
            .as_mut()
            .ok_or_else(|| ProtocolError::new_err("the client is closed"))?;
        // The GIL is released for the shared-memory write, the send and the wait. The numpy
        // buffer stays borrowed (read-only) for that time; mutating it from another thread
        // during the call is the caller's data race, as with any GIL-releasing numpy routine.
        let result: Result<(), ClientError> = py.detach(|| {
            let t0 = Instant::now();
            let r = match step {
                None => client.reset(obs_slice, act_slice),
                Some((reward, term, trunc)) => {
                    client.step(obs_slice, reward, term, trunc, act_slice, difficulty)
                }
            }?;
            last.capture(&r, t0.elapsed());
            Ok(())
        });
        drop(floats);
        self.obs_buf = obs_buf;
        match result {
            Ok(()) => {
                let out = self.action_object(py, &last);
                self.last = Some(last);
                out
            }
            Err(e) => {
                self.last = None;
                Err(client_error(e))
            }
        }
    }

    fn action_object<'py>(
        &self,
        py: Python<'py>,
        last: &Last,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        if last.done {
            return Ok(None);
        }
        match self.discrete {
            Some(n) => {
                let a = last.action.first().copied().unwrap_or(f32::NAN);
                if !(a.is_finite() && a >= 0.0 && (a as usize) < n && a.fract() == 0.0) {
                    return Err(ProtocolError::new_err(format!(
                        "the daemon answered {a}, not an index of Discrete({n})"
                    )));
                }
                Ok(Some((a as i64).into_pyobject(py)?.into_any()))
            }
            None => {
                if last.action.len() != self.action_dim {
                    return Err(ProtocolError::new_err(format!(
                        "the daemon answered {} action floats, expected {}",
                        last.action.len(),
                        self.action_dim
                    )));
                }
                Ok(Some(PyArray1::from_slice(py, &last.action).into_any()))
            }
        }
    }
}

#[pymethods]
impl PyClient {
    /// Connects: `spec_json` is an `rsca_ipc::SessionSpec` in JSON; waits (GIL released) for
    /// the daemon's ACCEPTED.
    #[new]
    #[pyo3(signature = (spec_json, instance = "default", wait = "hybrid", spin_us = 20, timeout = 5.0))]
    fn new(
        py: Python<'_>,
        spec_json: &str,
        instance: &str,
        wait: &str,
        spin_us: u32,
        timeout: f64,
    ) -> PyResult<Self> {
        let spec: SessionSpec = serde_json::from_str(spec_json)
            .map_err(|e| spec_error(format!("session spec: {e}")))?;
        spec.validate(&Limits::default())
            .map_err(|e| spec_error(e.to_string()))?;
        let opts = ClientOptions {
            wait: parse_wait(wait, spin_us)?,
            timeout: parse_timeout(timeout)?,
        };
        let inst = instance.to_string();
        let spec2 = spec.clone();
        let client = py
            .detach(move || Client::connect(&inst, &spec2, opts))
            .map_err(client_error)?;
        let (discrete, action_dim) = match &spec.action {
            ActionSpace::Discrete { n } => (Some(*n), 1),
            ActionSpace::Box { low, .. } => (None, low.len()),
        };
        Ok(PyClient {
            resumed: client.resumed(),
            session: client.id().to_string(),
            client: Some(client),
            instance: instance.to_string(),
            obs_dim: spec.obs_dim as usize,
            discrete,
            action_dim,
            client_l_layer: matches!(spec.l_layer, rsca_ipc::LLayerSpec::Client),
            obs_buf: Vec::with_capacity(spec.obs_dim as usize),
            act_buf: Vec::with_capacity(action_dim),
            spec,
            last: None,
        })
    }

    /// Starts an episode at `obs`; returns the first action (int for Discrete, else a float32
    /// array). `action` is your own policy's action for `obs` (required with the `client`
    /// L-layer).
    #[pyo3(signature = (obs, action = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        action: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.exchange(py, obs, None, action, None)
    }

    /// One control step: `obs` after the previous action, that action's `reward`, gymnasium's
    /// flags. Returns the next action, or None when the step ended the episode.
    #[pyo3(signature = (obs, reward, terminated = false, truncated = false, action = None, difficulty = None))]
    #[allow(clippy::too_many_arguments)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        reward: f64,
        terminated: bool,
        truncated: bool,
        action: Option<&Bound<'py, PyAny>>,
        difficulty: Option<f64>,
    ) -> PyResult<Option<Bound<'py, PyAny>>> {
        self.exchange(
            py,
            obs,
            Some((reward as f32, terminated, truncated)),
            action,
            difficulty,
        )
    }

    /// The last reply (mode, α, U, S, gate input, trigger, warming_up, timings), or None
    /// before the first or after an error.
    #[getter]
    fn last(&self) -> Option<PyReply> {
        self.last.as_ref().map(|l| PyReply {
            seq: l.seq,
            done: l.done,
            mode: if l.slow { "slow" } else { "fast" },
            alpha: l.alpha,
            alpha_raw: l.alpha_raw,
            uncertainty: l.uncertainty,
            surprise: l.surprise,
            signal: l.signal,
            trigger: l.trigger.name(),
            plan_iterations: l.plan_iterations,
            deadline_missed: l.deadline_missed,
            trained: l.trained,
            warming_up: l.warming_up,
            phase: l.phase.name(),
            policy_us: l.timings.policy_us,
            uncertainty_us: l.timings.uncertainty_us,
            plan_us: l.timings.plan_us,
            train_us: l.timings.train_us,
            total_us: l.timings.total_us,
            round_trip_us: l.round_trip_us,
            action: l.action.clone(),
        })
    }

    /// `True` when the last reply came from the planner (Slow Mode); cheap, no object built.
    #[getter]
    fn last_slow(&self) -> Option<bool> {
        self.last.as_ref().map(|l| l.slow)
    }

    /// α_t of the last reply.
    #[getter]
    fn last_alpha(&self) -> Option<f64> {
        self.last.as_ref().map(|l| l.alpha)
    }

    /// Ends the session (CLOSE, then waits for CLOSED, GIL released). Idempotent. A daemon
    /// that is gone has nothing left to close: that is not an error.
    fn close(&mut self, py: Python<'_>) -> PyResult<()> {
        let Some(client) = self.client.take() else {
            return Ok(());
        };
        match py.detach(move || client.close()) {
            Ok(()) | Err(ClientError::DaemonUnavailable { .. }) => Ok(()),
            Err(e) => Err(client_error(e)),
        }
    }

    /// Whether `close()` was called.
    #[getter]
    fn closed(&self) -> bool {
        self.client.is_none()
    }

    /// Whether the daemon continued a checkpoint for this session (``resume="must"``, or
    /// ``"auto"`` when it kept one); False for a fresh session.
    #[getter]
    fn resumed(&self) -> bool {
        self.resumed
    }

    /// The daemon instance.
    #[getter]
    fn instance(&self) -> &str {
        &self.instance
    }

    /// The session id (32 hex digits).
    #[getter]
    fn session_id(&self) -> &str {
        &self.session
    }

    /// Floats per observation.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// The session spec sent in the hello, as JSON.
    #[getter]
    fn spec_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.spec).map_err(|e| spec_error(e.to_string()))
    }

    /// Changes the wait strategy and timeout from the next call on.
    #[pyo3(signature = (wait, spin_us = 20, timeout = None))]
    fn set_wait(&mut self, wait: &str, spin_us: u32, timeout: Option<f64>) -> PyResult<()> {
        let w = parse_wait(wait, spin_us)?;
        let client = self
            .client
            .as_mut()
            .ok_or_else(|| ProtocolError::new_err("the client is closed"))?;
        let mut opts = client.options();
        opts.wait = w;
        if let Some(t) = timeout {
            opts.timeout = parse_timeout(t)?;
        }
        client.set_options(opts);
        Ok(())
    }
}

/// The postcard bytes a hello carries for `spec_json` (an `rsca_ipc::SessionSpec` in JSON),
/// *without* validating it: with [`raw_hello`], for testing a daemon's answers to bad specs.
#[pyfunction]
pub fn encode_spec<'py>(py: Python<'py>, spec_json: &str) -> PyResult<Bound<'py, PyBytes>> {
    let spec: SessionSpec =
        serde_json::from_str(spec_json).map_err(|e| spec_error(format!("session spec: {e}")))?;
    let bytes = spec.encode().map_err(|e| spec_error(e.to_string()))?;
    Ok(PyBytes::new(py, &bytes))
}

/// Sends one hello exactly as given (a fresh session id, `protocol_version`, the `spec` bytes
/// unchecked) and waits (GIL released) for the daemon's answer: a rejection raises what
/// `Client` would (`SpecError` for a spec the daemon refuses, `ProtocolError` for a version
/// mismatch…); an accepted session is closed again at once. For conformance tests of a
/// daemon: applications use `Client`, which checks the spec before anything is sent.
#[pyfunction]
#[pyo3(signature = (instance, spec, protocol_version = rsca_ipc::PROTOCOL_VERSION, timeout = 5.0))]
pub fn raw_hello(
    py: Python<'_>,
    instance: &str,
    spec: &[u8],
    protocol_version: u32,
    timeout: f64,
) -> PyResult<()> {
    let opts = ClientOptions {
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        timeout: parse_timeout(timeout)?,
    };
    let id = SessionId::random().map_err(|e| RscaError::new_err(e.to_string()))?;
    let mut header = HelloHeader::new(id);
    header.protocol_version = protocol_version;
    let hello = RawHello {
        header,
        spec_bytes: spec.to_vec(),
        max_payload: 64,
    };
    let inst = instance.to_string();
    py.detach(move || Client::connect_raw(&inst, &hello, opts).and_then(Client::close))
        .map_err(client_error)
}
