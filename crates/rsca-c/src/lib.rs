//! # rsca-c — the C ABI of the rsca client
//!
//! `librsca.so` / `librsca.a` and the header `bindings/c/include/rsca.h` (generated from this
//! crate by cbindgen and checked in; `tests/header.rs` fails when it is stale). A thin layer
//! over rsca-ipc's [`Client`]: a session is an opaque `rsca_client *`, every call returns an
//! [`rsca_status`], every failure leaves a message for `rsca_last_error`.
//!
//! - No panic crosses the boundary: every entry point runs inside `catch_unwind` and answers a
//!   panic with `RSCA_ERR_INTERNAL`.
//! - NULL pointers, wrong lengths, NaNs, unknown flag bits and non-UTF-8 strings are status
//!   codes, checked before anything is sent.
//! - A client is used by one thread at a time; a second thread entering a call on the same
//!   client gets `RSCA_ERR_BUSY` (an atomic flag, never a data race).
//!
//! The hot path (`rsca_step`) adds a flag, the argument checks and a copy of the action to the
//! Rust client's round trip; `rsca_last` reads the reply's header when it is asked for.
#![deny(missing_docs)]

use std::cell::UnsafeCell;
use std::ffi::{CStr, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use rsca_core::Mode;
use rsca_core::agent::Phase;
use rsca_core::uncertainty::Trigger;
use rsca_ipc::{
    Client, ClientOptions, DEFAULT_INSTANCE, HelloHeader, Limits, PROTOCOL_VERSION, RawHello,
    Reply, SessionId, SessionSpec, WaitStrategy,
};

pub mod error;

pub use error::rsca_status;
use error::{FfiError, rsca_status::*, set_thread_error, thread_error};

/// The protocol version this library speaks (`rsca_protocol_version()` returns the same at
/// run time; a daemon of another version refuses the hello with
/// `RSCA_ERR_PROTOCOL_MISMATCH`).
pub const RSCA_PROTOCOL_VERSION: u32 = 10;
const _: () = assert!(RSCA_PROTOCOL_VERSION == PROTOCOL_VERSION);

/// `rsca_step` flag: the observation is terminal (the episode ended in a terminal state).
pub const RSCA_TERMINATED: u32 = 1;
/// `rsca_step` flag: the episode was cut (a time limit).
pub const RSCA_TRUNCATED: u32 = 2;
/// `rsca_step_ex` flag: `difficulty` carries the transition's difficulty tag.
pub const RSCA_HAS_DIFFICULTY: u32 = 8;

/// `rsca_options.wait`: spin a few µs (`spin_us`), then block on the reply's event (default).
pub const RSCA_WAIT_HYBRID: u32 = 0;
/// `rsca_options.wait`: spin until the reply arrives (lowest latency, one core busy).
pub const RSCA_WAIT_SPIN: u32 = 1;
/// `rsca_options.wait`: block on the reply's event at once (no spinning; ~50 µs wake-ups).
pub const RSCA_WAIT_BLOCK: u32 = 2;

/// `rsca_info.mode`: the L-layer acted (Fast Mode).
pub const RSCA_MODE_FAST: u32 = 0;
/// `rsca_info.mode`: the planner (CEM over the ensemble) acted (Slow Mode).
pub const RSCA_MODE_SLOW: u32 = 1;

/// `rsca_info.phase`: the gate decides (pre-training is over).
pub const RSCA_PHASE_GATING: u32 = 0;
/// `rsca_info.phase`: collecting the warm-up transitions for the first ensemble fit.
pub const RSCA_PHASE_WARMUP: u32 = 1;
/// `rsca_info.phase`: distilling the L-layer from CEM (`l_layer = distill`).
pub const RSCA_PHASE_DISTILLING: u32 = 2;
/// `rsca_info.phase`: the calibration window (`calibration_steps`) after the fit.
pub const RSCA_PHASE_CALIBRATING: u32 = 3;

/// `rsca_info.trigger`: no signal was measured (warm-up, or a final step).
pub const RSCA_TRIGGER_NONE: u32 = 0;
/// `rsca_info.trigger`: the disagreement D set the gate's input.
pub const RSCA_TRIGGER_DISAGREEMENT: u32 = 1;
/// `rsca_info.trigger`: the surprise S set the gate's input.
pub const RSCA_TRIGGER_SURPRISE: u32 = 2;
/// `rsca_info.trigger`: the L-layer's entropy set it (reserved: a spec cannot ask for it).
pub const RSCA_TRIGGER_ENTROPY: u32 = 3;
/// `rsca_info.trigger`: the CUSUM on the one-step surprise set it (`signal = "cusum"`).
pub const RSCA_TRIGGER_CUSUM: u32 = 4;

/// How a client waits and how long; pass NULL to `rsca_client_connect` for the defaults.
/// Every field's 0 is its default, so `rsca_options o = {0};` is valid.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct rsca_options {
    /// `RSCA_WAIT_HYBRID` (0, default), `RSCA_WAIT_SPIN` or `RSCA_WAIT_BLOCK`.
    pub wait: u32,
    /// Hybrid waits: µs spent spinning before blocking; 0 means 20.
    pub spin_us: u32,
    /// Longest wait for any reply (the hello's included), ms, ≤ 3,600,000; 0 means 5000.
    pub timeout_ms: u32,
    /// For tests of a daemon only: the protocol version the hello claims; 0 (always, in
    /// applications) means `RSCA_PROTOCOL_VERSION`.
    pub protocol_version: u32,
}

/// The daemon's answer to the last `rsca_reset` / `rsca_step` (`rsca_last` fills it).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct rsca_info {
    /// The message's sequence number (1 for the first RESET, then +1 per message).
    pub seq: u64,
    /// True when that step ended the episode (`RSCA_DONE`; no action).
    pub done: bool,
    /// `RSCA_MODE_FAST` or `RSCA_MODE_SLOW`: which layer acted.
    pub mode: u32,
    /// `RSCA_PHASE_*`: warm-up, distillation, calibration window or gating.
    pub phase: u32,
    /// `RSCA_TRIGGER_*`: which signal set the gate's input.
    pub trigger: u32,
    /// True while the session warms up (warm-up, fit, calibration window): the L-layer acted
    /// and the gate was not consulted.
    pub warming_up: bool,
    /// The step overran the session's deadline (`deadline_us`) and answered early.
    pub deadline_missed: bool,
    /// An online ensemble update ran inside this step (`inline_training` sessions).
    pub trained: bool,
    /// CEM iterations run (0 in Fast Mode).
    pub plan_iterations: u32,
    /// α_t after this step (the gate's state, Eq. 2).
    pub alpha: f64,
    /// σ(k(x − τ)) of this step.
    pub alpha_raw: f64,
    /// U(s_t), the ensemble's disagreement D_t (Eq. 6).
    pub uncertainty: f64,
    /// S_t, the surprise of the transition that led here; 0 before the first fit.
    pub surprise: f64,
    /// x_t, the gate's input: the session's signal after calibration.
    pub signal: f64,
    /// Daemon time of U(s), µs.
    pub uncertainty_us: f32,
    /// Daemon time of the L-layer, µs.
    pub policy_us: f32,
    /// Daemon time of CEM, µs (0 in Fast Mode).
    pub plan_us: f32,
    /// Daemon time of an online update inside the step, µs.
    pub train_us: f32,
    /// The whole step inside the daemon, µs.
    pub total_us: f32,
}

/// Round-trip latency of `rsca_bench_rust_client`, µs.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct rsca_latency {
    /// Round trips measured.
    pub n: u64,
    /// Median.
    pub p50_us: f64,
    /// 90th percentile.
    pub p90_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Largest.
    pub max_us: f64,
    /// Mean.
    pub mean_us: f64,
}

/// One session with the daemon; opaque to C. Created by `rsca_client_connect`, freed by
/// `rsca_close` (and only by it). Every call reaches it through a shared reference: the
/// session itself sits in an `UnsafeCell` that only the holder of `busy` touches.
pub struct RscaClient {
    session: UnsafeCell<Session>,
    /// Set while a call runs, so a concurrent call from another thread is refused.
    busy: AtomicBool,
    /// This client's last error (read by `rsca_last_error` from any thread).
    last_error: Mutex<Option<FfiError>>,
}

/// The part of a client that one call at a time uses.
struct Session {
    inner: Client,
    obs_dim: usize,
    /// Floats of a reply's action (1 for Discrete: the index as a float).
    action_dim: usize,
    /// Floats of a client action (the same as `action_dim`).
    client_action_dim: usize,
}

/// Runs `f` with panics caught and errors recorded (thread-local, and on `client` if given).
fn guard<T>(
    client: Option<&RscaClient>,
    f: impl FnOnce() -> Result<T, FfiError>,
) -> Result<T, rsca_status> {
    let r = match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => {
            let what = p
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| p.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown".into());
            Err(FfiError::new(
                RSCA_ERR_INTERNAL,
                format!("internal error (a panic inside librsca): {what}"),
            ))
        }
    };
    r.map_err(|e| {
        set_thread_error(&e);
        // A refused concurrent call leaves the client's own last error (the other thread's).
        if let Some(c) = client.filter(|_| e.status != RSCA_ERR_BUSY)
            && let Ok(mut l) = c.last_error.lock()
        {
            *l = Some(e.clone());
        }
        e.status
    })
}

fn status_of(r: Result<rsca_status, rsca_status>) -> rsca_status {
    r.unwrap_or_else(|s| s)
}

fn null(what: &str) -> FfiError {
    FfiError::new(RSCA_ERR_NULL_POINTER, format!("{what} is NULL"))
}

/// Borrows `n` floats at `p`, checked for NULL, length and finiteness.
///
/// # Safety
/// `p` must be NULL or point to `n` readable floats.
unsafe fn floats<'a>(
    p: *const f32,
    n: usize,
    want: usize,
    what: &str,
) -> Result<&'a [f32], FfiError> {
    if n != want {
        return Err(FfiError::new(
            RSCA_ERR_BAD_LENGTH,
            format!("{what} has {n} floats, the session's is {want}"),
        ));
    }
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: the caller guarantees `n` readable floats at the non-NULL `p`.
    let s = unsafe { std::slice::from_raw_parts(p, n) };
    if let Some(i) = s.iter().position(|x| !x.is_finite()) {
        return Err(FfiError::new(
            RSCA_ERR_NON_FINITE,
            format!("{what}[{i}] is {}", s[i]),
        ));
    }
    Ok(s)
}

/// Reads a NUL-terminated UTF-8 string.
///
/// # Safety
/// `p` must be NULL or point to a NUL-terminated string.
unsafe fn text<'a>(p: *const c_char, what: &str) -> Result<&'a str, FfiError> {
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: the caller guarantees a NUL-terminated string at the non-NULL `p`.
    unsafe { CStr::from_ptr(p) }
        .to_str()
        .map_err(|e| FfiError::new(RSCA_ERR_BAD_ARGUMENT, format!("{what} is not UTF-8: {e}")))
}

/// Parses a spec: JSON when its first non-blank character is `{`, TOML otherwise. Every field
/// left out takes `SessionSpec`'s default.
fn parse_spec(s: &str) -> Result<SessionSpec, FfiError> {
    let bad = |fmt: &str, e: String| {
        FfiError::new(
            RSCA_ERR_SPEC_INVALID,
            format!("spec is not a valid {fmt} SessionSpec: {e}"),
        )
    };
    if s.trim_start().starts_with('{') {
        serde_json::from_str(s).map_err(|e| bad("JSON", e.to_string()))
    } else {
        toml::from_str(s).map_err(|e| bad("TOML", e.to_string()))
    }
}

fn client_options(opts: Option<&rsca_options>) -> Result<(ClientOptions, u32), FfiError> {
    let o = opts.copied().unwrap_or_default();
    let spin_us = if o.spin_us == 0 { 20 } else { o.spin_us };
    let wait = match o.wait {
        RSCA_WAIT_HYBRID => WaitStrategy::Hybrid { spin_us },
        RSCA_WAIT_SPIN => WaitStrategy::Spin,
        RSCA_WAIT_BLOCK => WaitStrategy::Block,
        w => {
            return Err(FfiError::new(
                RSCA_ERR_BAD_ARGUMENT,
                format!("options.wait is {w}; RSCA_WAIT_HYBRID, _SPIN or _BLOCK (0, 1, 2)"),
            ));
        }
    };
    if o.timeout_ms > 3_600_000 {
        return Err(FfiError::new(
            RSCA_ERR_BAD_ARGUMENT,
            format!("options.timeout_ms is {}, at most 3600000", o.timeout_ms),
        ));
    }
    let timeout_ms = if o.timeout_ms == 0 {
        5000
    } else {
        o.timeout_ms
    };
    let version = if o.protocol_version == 0 {
        PROTOCOL_VERSION
    } else {
        o.protocol_version
    };
    Ok((
        ClientOptions {
            wait,
            timeout: Duration::from_millis(u64::from(timeout_ms)),
        },
        version,
    ))
}

/// Connects like `Client::connect`, with the hello claiming `version`.
fn connect(
    instance: &str,
    spec: &SessionSpec,
    opts: ClientOptions,
    version: u32,
) -> Result<Client, FfiError> {
    rsca_ipc::signals::preserve().map_err(|e| FfiError::new(RSCA_ERR_INTERNAL, e))?;
    // iceoryx2's "no config file was loaded" notice is noise for a C program's stderr.
    rsca_ipc::quiet_iceoryx2_log();
    if version == PROTOCOL_VERSION {
        return Ok(Client::connect(instance, spec, opts)?);
    }
    spec.validate(&Limits::default())
        .map_err(rsca_ipc::ClientError::from)?;
    let bytes = spec.encode().map_err(rsca_ipc::ClientError::from)?;
    let id = SessionId::random().map_err(|e| FfiError::new(RSCA_ERR_IPC, e.to_string()))?;
    let mut header = HelloHeader::new(id);
    header.protocol_version = version;
    let raw = RawHello {
        header,
        spec_bytes: bytes,
        max_payload: spec.obs_dim as usize + spec.action.dim(),
    };
    Ok(Client::connect_raw(instance, &raw, opts)?)
}

/// Opens a session with the daemon serving `instance` (NULL: `"default"`).
///
/// `spec` is a NUL-terminated `SessionSpec` in JSON (first non-blank character `{`) or TOML;
/// every field left out takes its default (e.g. `{"obs_dim": 4, "action": {"kind": "box",
/// "low": [-3], "high": [3]}, "task": "learned", "l_layer": {"linear": {"weights": [...],
/// "bias": [0]}}}`). It is validated here with the protocol's limits before the hello is sent.
/// `opts` may be NULL (defaults). On `RSCA_OK`, `*client_out` owns the new session; on any
/// error it is set to NULL.
///
/// # Safety
/// `instance` is NULL or a NUL-terminated string; `spec` a NUL-terminated string; `opts` NULL
/// or a valid `rsca_options`; `client_out` NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_client_connect(
    instance: *const c_char,
    spec: *const c_char,
    opts: *const rsca_options,
    client_out: *mut *mut RscaClient,
) -> rsca_status {
    status_of(guard(None, || {
        if client_out.is_null() {
            return Err(null("client_out"));
        }
        // SAFETY: checked non-NULL; the caller guarantees it is writable.
        unsafe { client_out.write(std::ptr::null_mut()) };
        let instance = if instance.is_null() {
            DEFAULT_INSTANCE
        } else {
            // SAFETY: non-NULL, NUL-terminated by the contract.
            unsafe { text(instance, "instance") }?
        };
        // SAFETY: NUL-terminated by the contract (NULL is checked inside).
        let spec = parse_spec(unsafe { text(spec, "spec") }?)?;
        // SAFETY: NULL or a valid rsca_options by the contract.
        let (opts, version) = client_options(unsafe { opts.as_ref() })?;
        let inner = connect(instance, &spec, opts, version)?;
        let action_dim = spec.action.dim();
        let client = Box::new(RscaClient {
            session: UnsafeCell::new(Session {
                inner,
                obs_dim: spec.obs_dim as usize,
                action_dim,
                client_action_dim: action_dim,
            }),
            busy: AtomicBool::new(false),
            last_error: Mutex::new(None),
        });
        // SAFETY: checked non-NULL and writable above.
        unsafe { client_out.write(Box::into_raw(client)) };
        Ok(RSCA_OK)
    }))
}

/// Holds a client's busy flag for one call.
struct Busy<'a>(&'a AtomicBool);

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.store(false, Ordering::Release);
    }
}

fn enter(c: &RscaClient) -> Result<Busy<'_>, FfiError> {
    c.busy
        .compare_exchange(false, true, Ordering::Acquire, Ordering::Relaxed)
        .map(|_| Busy(&c.busy))
        .map_err(|_| {
            FfiError::new(
                RSCA_ERR_BUSY,
                "another thread is inside a call on this client",
            )
        })
}

/// Runs `f` on the session behind `client` with its busy flag held.
///
/// # Safety
/// `client` is NULL or a live pointer from `rsca_client_connect`.
unsafe fn with_client(
    client: *mut RscaClient,
    f: impl FnOnce(&mut Session) -> Result<rsca_status, FfiError>,
) -> rsca_status {
    // SAFETY: NULL or live by the contract.
    let Some(c) = (unsafe { client.as_ref() }) else {
        return status_of(guard(None, || Err(null("client"))));
    };
    status_of(guard(Some(c), || {
        let _busy = enter(c)?;
        // SAFETY: the busy flag is held until `_busy` drops, and only its holder touches the
        // session, so this is the one reference to it.
        let s = unsafe { &mut *c.session.get() };
        f(s)
    }))
}

/// Copies a reply's action into the caller's buffer (`RSCA_DONE` for a DONE reply, which
/// carries none).
///
/// # Safety
/// `out` is NULL or points to `m` writable floats.
unsafe fn write_action(
    r: &Reply<'_>,
    out: *mut f32,
    m: usize,
    want: usize,
) -> Result<rsca_status, FfiError> {
    if r.is_done() {
        return Ok(RSCA_DONE);
    }
    if r.action.len() != want {
        return Err(FfiError::new(
            RSCA_ERR_PROTOCOL,
            format!(
                "the daemon answered {} action floats, the session's are {want}",
                r.action.len()
            ),
        ));
    }
    // A DECISION to a terminal step (which the daemon answers DONE) finds no buffer here.
    check_out(out, m, want)?;
    // SAFETY: `out` is non-NULL with room for `m >= want` floats (checked just above).
    unsafe { std::ptr::copy_nonoverlapping(r.action.as_ptr(), out, want) };
    Ok(RSCA_OK)
}

fn check_out(out: *mut f32, m: usize, want: usize) -> Result<(), FfiError> {
    if m < want {
        return Err(FfiError::new(
            RSCA_ERR_BAD_LENGTH,
            format!("action_out holds {m} floats, the session's action has {want}"),
        ));
    }
    if out.is_null() {
        return Err(null("action_out"));
    }
    Ok(())
}

/// Starts an episode at `obs` (`n` = the spec's `obs_dim` floats) and writes the first action
/// into `action_out` (`m` ≥ the action's floats: the Box dimension, or 1 for Discrete, whose
/// action is the index as a float). For `l_layer = client` use `rsca_reset_ex`.
///
/// # Safety
/// `client` is NULL or live; `obs` NULL or `n` readable floats; `action_out` NULL or `m`
/// writable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_reset(
    client: *mut RscaClient,
    obs: *const f32,
    n: usize,
    action_out: *mut f32,
    m: usize,
) -> rsca_status {
    // SAFETY: forwarded contract; no client action.
    unsafe { rsca_reset_ex(client, obs, n, std::ptr::null(), 0, action_out, m) }
}

/// `rsca_reset` with the client's own L-layer action (`k` floats, the action's length;
/// required when the spec's `l_layer` is `client`; NULL and 0 for none).
///
/// # Safety
/// As `rsca_reset`; `client_action` NULL or `k` readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_reset_ex(
    client: *mut RscaClient,
    obs: *const f32,
    n: usize,
    client_action: *const f32,
    k: usize,
    action_out: *mut f32,
    m: usize,
) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        with_client(client, |c| {
            // SAFETY: pointers and lengths by the contract.
            let obs = floats(obs, n, c.obs_dim, "obs")?;
            let ca = client_action_arg(client_action, k, c.client_action_dim)?;
            check_out(action_out, m, c.action_dim)?;
            let want = c.action_dim;
            let r = c.inner.reset(obs, ca)?;
            write_action(&r, action_out, m, want)
        })
    }
}

/// # Safety
/// `p` NULL or `k` readable floats.
unsafe fn client_action_arg<'a>(
    p: *const f32,
    k: usize,
    want: usize,
) -> Result<Option<&'a [f32]>, FfiError> {
    if p.is_null() && k == 0 {
        return Ok(None);
    }
    // SAFETY: by the contract.
    unsafe { floats(p, k, want, "client_action") }.map(Some)
}

/// One control step: `obs` is s_t after the previous action, `reward` that action's reward,
/// `flags` a combination of `RSCA_TERMINATED` and `RSCA_TRUNCATED` (0 for a plain step).
/// Writes the next action into `action_out` and returns `RSCA_OK`; a terminated or truncated
/// step returns `RSCA_DONE` and writes nothing (`action_out` may then be NULL).
///
/// # Safety
/// As `rsca_reset`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_step(
    client: *mut RscaClient,
    obs: *const f32,
    n: usize,
    reward: f32,
    flags: u32,
    action_out: *mut f32,
    m: usize,
) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        rsca_step_ex(
            client,
            obs,
            n,
            reward,
            flags,
            std::ptr::null(),
            0,
            0.0,
            action_out,
            m,
        )
    }
}

/// `rsca_step` with everything rsca-ipc's `Client::step` takes: the client's own L-layer
/// action (`k` floats; required on non-final steps when `l_layer` is `client`; NULL and 0 for
/// none) and, with `RSCA_HAS_DIFFICULTY` in `flags`, the transition's difficulty tag (stored
/// with it in the replay buffer).
///
/// # Safety
/// As `rsca_reset`; `client_action` NULL or `k` readable floats.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_step_ex(
    client: *mut RscaClient,
    obs: *const f32,
    n: usize,
    reward: f32,
    flags: u32,
    client_action: *const f32,
    k: usize,
    difficulty: f32,
    action_out: *mut f32,
    m: usize,
) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        with_client(client, |c| {
            let known = RSCA_TERMINATED | RSCA_TRUNCATED | RSCA_HAS_DIFFICULTY;
            if flags & !known != 0 {
                return Err(FfiError::new(
                    RSCA_ERR_BAD_ARGUMENT,
                    format!("unknown flag bits {:#x}", flags & !known),
                ));
            }
            // SAFETY: pointers and lengths by the contract.
            let obs = floats(obs, n, c.obs_dim, "obs")?;
            let ca = client_action_arg(client_action, k, c.client_action_dim)?;
            if !reward.is_finite() {
                return Err(FfiError::new(
                    RSCA_ERR_NON_FINITE,
                    format!("reward is {reward}"),
                ));
            }
            let tag = (flags & RSCA_HAS_DIFFICULTY != 0).then_some(difficulty);
            if tag.is_some_and(|d| !d.is_finite()) {
                return Err(FfiError::new(
                    RSCA_ERR_NON_FINITE,
                    format!("difficulty is {difficulty}"),
                ));
            }
            let end = flags & (RSCA_TERMINATED | RSCA_TRUNCATED) != 0;
            if !end {
                check_out(action_out, m, c.action_dim)?;
            }
            let want = c.action_dim;
            let r = c.inner.step(
                obs,
                reward,
                flags & RSCA_TERMINATED != 0,
                flags & RSCA_TRUNCATED != 0,
                ca,
                tag,
            )?;
            write_action(&r, action_out, m, want)
        })
    }
}

fn info_of(r: &Reply<'_>) -> rsca_info {
    rsca_info {
        seq: r.seq,
        done: r.is_done(),
        mode: match r.mode {
            Mode::Fast => RSCA_MODE_FAST,
            Mode::Slow => RSCA_MODE_SLOW,
        },
        phase: match r.phase {
            Phase::Gating => RSCA_PHASE_GATING,
            Phase::Warmup => RSCA_PHASE_WARMUP,
            Phase::Distilling => RSCA_PHASE_DISTILLING,
            Phase::Calibrating => RSCA_PHASE_CALIBRATING,
        },
        trigger: match r.trigger {
            Trigger::None => RSCA_TRIGGER_NONE,
            Trigger::Disagreement => RSCA_TRIGGER_DISAGREEMENT,
            Trigger::Surprise => RSCA_TRIGGER_SURPRISE,
            Trigger::Entropy => RSCA_TRIGGER_ENTROPY,
            Trigger::Cusum => RSCA_TRIGGER_CUSUM,
        },
        warming_up: r.warming_up,
        deadline_missed: r.deadline_missed,
        trained: r.trained,
        plan_iterations: r.plan_iterations,
        alpha: r.alpha,
        alpha_raw: r.alpha_raw,
        uncertainty: r.uncertainty,
        surprise: r.surprise,
        signal: r.signal,
        uncertainty_us: r.timings.uncertainty_us,
        policy_us: r.timings.policy_us,
        plan_us: r.timings.plan_us,
        train_us: r.timings.train_us,
        total_us: r.timings.total_us,
    }
}

/// Fills `*info` with the last DECISION or DONE reply (mode, α, signals, phase, timings,
/// flags); `RSCA_ERR_NO_DECISION` before the first.
///
/// # Safety
/// `client` NULL or live; `info` NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_last(client: *mut RscaClient, info: *mut rsca_info) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        with_client(client, |c| {
            if info.is_null() {
                return Err(null("info"));
            }
            let Some(r) = c.inner.last() else {
                return Err(FfiError::new(
                    RSCA_ERR_NO_DECISION,
                    "no DECISION or DONE reply yet",
                ));
            };
            // SAFETY: checked non-NULL; writable by the contract.
            info.write(info_of(&r));
            Ok(RSCA_OK)
        })
    }
}

/// Writes the session's observation floats and action floats (either pointer may be NULL).
///
/// # Safety
/// `client` NULL or live; `obs_dim`, `action_dim` NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_dims(
    client: *mut RscaClient,
    obs_dim: *mut usize,
    action_dim: *mut usize,
) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        with_client(client, |c| {
            // SAFETY: NULL or writable by the contract.
            if let Some(o) = obs_dim.as_mut() {
                *o = c.obs_dim;
            }
            // SAFETY: NULL or writable by the contract.
            if let Some(a) = action_dim.as_mut() {
                *a = c.action_dim;
            }
            Ok(RSCA_OK)
        })
    }
}

/// Writes whether the daemon continued a checkpoint for this session (`resume = "must"`, or
/// `"auto"` when it kept one) into `*resumed`.
///
/// # Safety
/// `client` NULL or live; `resumed` NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_resumed(client: *mut RscaClient, resumed: *mut bool) -> rsca_status {
    // SAFETY: forwarded contract.
    unsafe {
        with_client(client, |c| {
            // SAFETY: NULL or writable by the contract.
            let Some(out) = resumed.as_mut() else {
                return Err(null("resumed"));
            };
            *out = c.inner.resumed();
            Ok(RSCA_OK)
        })
    }
}

/// Ends the session (CLOSE, then waits for CLOSED within the timeout) and frees the client,
/// whatever the answer: `client` is invalid afterwards. A session already over (the daemon
/// died, or closed it) frees just the same and returns that earlier error. NULL is a no-op
/// (`RSCA_OK`). Returns `RSCA_ERR_BUSY`, and frees nothing, while another thread is inside a
/// call on the client.
///
/// # Safety
/// `client` NULL or live; not used again after this returns anything but `RSCA_ERR_BUSY`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_close(client: *mut RscaClient) -> rsca_status {
    if client.is_null() {
        return RSCA_OK;
    }
    // SAFETY: live by the contract.
    let c = unsafe { &*client };
    status_of(guard(None, || {
        let busy = enter(c)?;
        std::mem::forget(busy); // the client is freed below
        // SAFETY: live, from Box::into_raw in rsca_client_connect, and no other call runs on
        // it (the busy flag is held and never released).
        let b = unsafe { Box::from_raw(client) };
        b.session.into_inner().inner.close()?;
        Ok(RSCA_OK)
    }))
}

/// Copies the last error's message into `buf` (at most `len` bytes including the NUL; cut at
/// a character boundary) and returns the message's whole length in bytes without the NUL, so
/// a return ≥ `len` means it was cut (as `snprintf`). `client` NULL: the calling thread's last
/// error (every failed call records one, `rsca_client_connect`'s included); else that
/// client's last error, from whichever thread it was. An empty message when there was none.
/// `buf` may be NULL when `len` is 0 (to ask for the length).
///
/// # Safety
/// `client` NULL or live; `buf` NULL or `len` writable bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_last_error(
    client: *const RscaClient,
    buf: *mut c_char,
    len: usize,
) -> usize {
    let r = catch_unwind(AssertUnwindSafe(|| {
        let msg = last_error_of(client).map(|e| e.message).unwrap_or_default();
        if !buf.is_null() && len > 0 {
            let mut cut = msg.len().min(len - 1);
            while !msg.is_char_boundary(cut) {
                cut -= 1;
            }
            // SAFETY: `buf` holds `len` > cut bytes by the contract.
            unsafe {
                std::ptr::copy_nonoverlapping(msg.as_ptr(), buf.cast::<u8>(), cut);
                buf.add(cut).write(0);
            }
        }
        msg.len()
    }));
    r.unwrap_or(0)
}

fn last_error_of(client: *const RscaClient) -> Option<FfiError> {
    // SAFETY: NULL or live by the callers' contract.
    match unsafe { client.as_ref() } {
        None => thread_error(),
        Some(c) => c.last_error.lock().ok().and_then(|l| l.clone()),
    }
}

/// The protocol error code (an `rsca_error_code`) of the last error, as `rsca_last_error`
/// chooses it (`client` NULL: this thread's); 0 when the daemon gave none.
///
/// # Safety
/// `client` NULL or live.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_last_error_code(client: *const RscaClient) -> u32 {
    catch_unwind(AssertUnwindSafe(|| {
        last_error_of(client).map_or(0, |e| e.code)
    }))
    .unwrap_or(0)
}

/// The status's name (`"RSCA_ERR_TIMEOUT"`), a static NUL-terminated string;
/// `"RSCA_UNKNOWN"` for a number that is no status.
#[unsafe(no_mangle)]
pub extern "C" fn rsca_status_name(status: i32) -> *const c_char {
    let s = usize::try_from(status)
        .ok()
        .and_then(|i| rsca_status::ALL.get(i))
        .map_or(&b"RSCA_UNKNOWN\0"[..], |s| s.name());
    s.as_ptr().cast()
}

/// The library's version (`"0.1.0"`), a static NUL-terminated string.
#[unsafe(no_mangle)]
pub extern "C" fn rsca_version() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}

/// The protocol version the library speaks (`RSCA_PROTOCOL_VERSION` of the header it was
/// built with); a program can compare it with the header's macro to catch a stale header.
#[unsafe(no_mangle)]
pub extern "C" fn rsca_protocol_version() -> u32 {
    PROTOCOL_VERSION
}

/// For comparing the C API's overhead: opens a session like `rsca_client_connect` and runs
/// one RESET and `steps` STEP round trips with rsca-ipc's Rust `Client` directly (no C layer
/// in between), all with the observation `obs` (`n` floats) and reward 0, then closes it and
/// writes their round-trip latency into `*out`. The same session through `rsca_step` gives
/// the C API's figure.
///
/// # Safety
/// As `rsca_client_connect`; `obs` NULL or `n` readable floats; `out` NULL or writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn rsca_bench_rust_client(
    instance: *const c_char,
    spec: *const c_char,
    opts: *const rsca_options,
    obs: *const f32,
    n: usize,
    steps: u32,
    out: *mut rsca_latency,
) -> rsca_status {
    status_of(guard(None, || {
        if out.is_null() {
            return Err(null("out"));
        }
        let instance = if instance.is_null() {
            DEFAULT_INSTANCE
        } else {
            // SAFETY: by the contract.
            unsafe { text(instance, "instance") }?
        };
        // SAFETY: by the contract.
        let spec = parse_spec(unsafe { text(spec, "spec") }?)?;
        // SAFETY: by the contract.
        let obs = unsafe { floats(obs, n, spec.obs_dim as usize, "obs") }?;
        // SAFETY: by the contract.
        let (opts, version) = client_options(unsafe { opts.as_ref() })?;
        let mut client = connect(instance, &spec, opts, version)?;
        client.reset(obs, None)?;
        let mut ns = Vec::with_capacity(steps as usize);
        for _ in 0..steps {
            let t = Instant::now();
            client.step(obs, 0.0, false, false, None, None)?;
            ns.push(t.elapsed().as_nanos() as u64);
        }
        client.close()?;
        let s = rsca_ipc::bench::LatencyStats::from_nanos(&mut ns);
        // SAFETY: checked non-NULL; writable by the contract.
        unsafe {
            out.write(rsca_latency {
                n: s.n as u64,
                p50_us: s.p50_us,
                p90_us: s.p90_us,
                p99_us: s.p99_us,
                max_us: s.max_us,
                mean_us: s.mean_us,
            })
        };
        Ok(RSCA_OK)
    }))
}

/// The protocol's error codes, as `rsca_last_error_code` returns them (the numbers of
/// `docs/protocol.md`).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum rsca_error_code {
    /// No code: the error did not come from the daemon.
    RSCA_CODE_NONE = 0,
    /// The hello's protocol version is not the daemon's.
    RSCA_CODE_WRONG_PROTOCOL_VERSION = 1,
    /// The hello's magic is wrong.
    RSCA_CODE_BAD_MAGIC = 2,
    /// The spec bytes do not decode.
    RSCA_CODE_SPEC_UNDECODABLE = 3,
    /// The spec is too large.
    RSCA_CODE_SPEC_TOO_LARGE = 4,
    /// The spec is inconsistent or outside the daemon's limits.
    RSCA_CODE_SPEC_INVALID = 5,
    /// A session with this id exists already.
    RSCA_CODE_DUPLICATE_SESSION_ID = 6,
    /// The observation's length is not `obs_dim`.
    RSCA_CODE_OBS_LENGTH_MISMATCH = 7,
    /// A value is NaN or infinite.
    RSCA_CODE_NON_FINITE = 8,
    /// A STEP with no episode in progress (before the first RESET, or after a final STEP).
    RSCA_CODE_STEP_BEFORE_RESET = 9,
    /// The session is closed.
    RSCA_CODE_SESSION_CLOSED = 10,
    /// The daemon is shutting down.
    RSCA_CODE_SHUTTING_DOWN = 11,
    /// The step overran its deadline (informational).
    RSCA_CODE_DEADLINE_MISSED = 12,
    /// A fault inside the daemon.
    RSCA_CODE_INTERNAL = 13,
    /// The message is malformed.
    RSCA_CODE_BAD_MESSAGE = 14,
    /// The client action is missing, of the wrong length, or not a valid index.
    RSCA_CODE_CLIENT_ACTION_INVALID = 15,
    /// The daemon hosts its maximum number of sessions.
    RSCA_CODE_TOO_MANY_SESSIONS = 16,
    /// The daemon's memory budget would be exceeded.
    RSCA_CODE_MEMORY_BUDGET = 17,
    /// This process holds `max_sessions_per_client` sessions already.
    RSCA_CODE_CLIENT_SESSION_LIMIT = 18,
    /// The spec's ONNX L-layer file cannot be used.
    RSCA_CODE_ONNX_INVALID = 19,
}

impl rsca_error_code {
    /// Every code, in numeric order.
    pub const ALL: [rsca_error_code; 20] = [
        rsca_error_code::RSCA_CODE_NONE,
        rsca_error_code::RSCA_CODE_WRONG_PROTOCOL_VERSION,
        rsca_error_code::RSCA_CODE_BAD_MAGIC,
        rsca_error_code::RSCA_CODE_SPEC_UNDECODABLE,
        rsca_error_code::RSCA_CODE_SPEC_TOO_LARGE,
        rsca_error_code::RSCA_CODE_SPEC_INVALID,
        rsca_error_code::RSCA_CODE_DUPLICATE_SESSION_ID,
        rsca_error_code::RSCA_CODE_OBS_LENGTH_MISMATCH,
        rsca_error_code::RSCA_CODE_NON_FINITE,
        rsca_error_code::RSCA_CODE_STEP_BEFORE_RESET,
        rsca_error_code::RSCA_CODE_SESSION_CLOSED,
        rsca_error_code::RSCA_CODE_SHUTTING_DOWN,
        rsca_error_code::RSCA_CODE_DEADLINE_MISSED,
        rsca_error_code::RSCA_CODE_INTERNAL,
        rsca_error_code::RSCA_CODE_BAD_MESSAGE,
        rsca_error_code::RSCA_CODE_CLIENT_ACTION_INVALID,
        rsca_error_code::RSCA_CODE_TOO_MANY_SESSIONS,
        rsca_error_code::RSCA_CODE_MEMORY_BUDGET,
        rsca_error_code::RSCA_CODE_CLIENT_SESSION_LIMIT,
        rsca_error_code::RSCA_CODE_ONNX_INVALID,
    ];
}

/// The name of a protocol error code (`"RSCA_CODE_SPEC_INVALID"`), a static NUL-terminated
/// string; `"RSCA_CODE_UNKNOWN"` for a number this library does not know.
#[unsafe(no_mangle)]
pub extern "C" fn rsca_error_code_name(code: u32) -> *const c_char {
    static NAMES: std::sync::OnceLock<Vec<std::ffi::CString>> = std::sync::OnceLock::new();
    let names = NAMES.get_or_init(|| {
        rsca_error_code::ALL
            .iter()
            .filter_map(|c| std::ffi::CString::new(format!("{c:?}")).ok())
            .collect()
    });
    names
        .get(code as usize)
        .map_or(c"RSCA_CODE_UNKNOWN".as_ptr(), |n| n.as_ptr())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rsca_ipc::ErrorCode;

    /// `WrongProtocolVersion` → `WRONG_PROTOCOL_VERSION`.
    fn screaming(camel: &str) -> String {
        let mut out = String::new();
        for (i, ch) in camel.chars().enumerate() {
            if ch.is_ascii_uppercase() && i > 0 {
                out.push('_');
            }
            out.push(ch.to_ascii_uppercase());
        }
        out
    }

    #[test]
    fn the_error_codes_are_the_protocols() {
        assert_eq!(rsca_error_code::ALL.len(), ErrorCode::ALL.len() + 1);
        for (i, o) in rsca_error_code::ALL.iter().enumerate() {
            assert_eq!(*o as usize, i);
        }
        for (o, p) in rsca_error_code::ALL[1..].iter().zip(ErrorCode::ALL) {
            assert_eq!(*o as u32, p.as_u32(), "{o:?} vs {p:?}");
            assert_eq!(
                format!("{o:?}"),
                format!("RSCA_CODE_{}", screaming(&format!("{p:?}")))
            );
            // SAFETY: a static NUL-terminated string.
            let name = unsafe { CStr::from_ptr(rsca_error_code_name(p.as_u32())) };
            assert_eq!(name.to_str().unwrap(), format!("{o:?}"));
        }
    }

    #[test]
    fn specs_parse_as_json_or_toml_with_defaults() {
        let j = parse_spec(r#" {"obs_dim": 3, "action": {"kind": "box", "low": [-2], "high": [2]}, "task": "pendulum"}"#)
            .unwrap();
        let t = parse_spec(
            "obs_dim = 3\ntask = \"pendulum\"\naction = { kind = \"box\", low = [-2.0], high = [2.0] }\n",
        )
        .unwrap();
        assert_eq!(j, t);
        assert_eq!(j.warmup_steps, SessionSpec::default().warmup_steps);
        let e = parse_spec("{\"obs_dim\": 3, \"nope\": 1}").unwrap_err();
        assert_eq!(e.status, RSCA_ERR_SPEC_INVALID);
        assert!(e.message.contains("nope"), "{}", e.message);
    }

    #[test]
    fn null_and_bad_arguments_are_statuses_with_messages() {
        // SAFETY: every pointer is NULL or valid.
        unsafe {
            let mut c: *mut RscaClient = std::ptr::null_mut();
            let spec = c"{\"obs_dim\": 0}";
            assert_eq!(
                rsca_client_connect(std::ptr::null(), spec.as_ptr(), std::ptr::null(), &mut c),
                RSCA_ERR_SPEC_INVALID
            );
            assert!(c.is_null());
            let mut buf = [0 as c_char; 8];
            let n = rsca_last_error(std::ptr::null(), buf.as_mut_ptr(), buf.len());
            assert!(n > 7);
            assert_eq!(CStr::from_ptr(buf.as_ptr()).to_bytes().len(), 7);
            assert_eq!(
                rsca_client_connect(
                    std::ptr::null(),
                    spec.as_ptr(),
                    std::ptr::null(),
                    std::ptr::null_mut()
                ),
                RSCA_ERR_NULL_POINTER
            );
            let obs = [0f32; 4];
            let mut act = [0f32; 1];
            assert_eq!(
                rsca_step(
                    std::ptr::null_mut(),
                    obs.as_ptr(),
                    4,
                    0.0,
                    0,
                    act.as_mut_ptr(),
                    1
                ),
                RSCA_ERR_NULL_POINTER
            );
            assert_eq!(rsca_close(std::ptr::null_mut()), RSCA_OK);
            let bad = rsca_options {
                wait: 7,
                ..rsca_options::default()
            };
            let good = c"{\"obs_dim\": 4}";
            assert_eq!(
                rsca_client_connect(c"x".as_ptr(), good.as_ptr(), &bad, &mut c),
                RSCA_ERR_BAD_ARGUMENT
            );
            let name = CStr::from_ptr(rsca_status_name(RSCA_ERR_TIMEOUT as i32));
            assert_eq!(name.to_str().unwrap(), "RSCA_ERR_TIMEOUT");
            assert_eq!(
                CStr::from_ptr(rsca_status_name(-1)).to_str().unwrap(),
                "RSCA_UNKNOWN"
            );
            assert_eq!(
                CStr::from_ptr(rsca_version()).to_str().unwrap(),
                env!("CARGO_PKG_VERSION")
            );
        }
    }
}
