//! A conformance suite for anything that serves the rsca protocol: every bad hello and every bad
//! message must get its typed REJECTED/ERROR reply, while a healthy session on the same daemon
//! keeps stepping. The echo stand-in ([`bench::echo_server`](crate::bench::echo_server)) and the
//! real daemon (`rsca serve`) both run it in their tests; so can a third-party daemon.
//!
//! The suite uses CartPole's shapes (obs 4, Discrete(2)) with a linear L-layer, so a daemon needs
//! no client action and no warm-up data to answer it.

use std::time::Duration;

use rsca_core::ActionSpace;
use rsca_core::gate::GateError;
use rsca_core::task::Task;
use rsca_core::uncertainty::{Calibration, Signal};

use crate::client::{Client, ClientError, ClientOptions, RawHello};
use crate::protocol::{
    ErrorCode, FLAG_HAS_CLIENT_ACTION, HelloHeader, KIND_CLOSE, KIND_STEP, MAX_SPEC_BYTES,
    PROTOCOL_VERSION, SessionId, Status,
};
use crate::spec::{LLayerSpec, Limits, SessionSpec, SpecError};
use crate::wait::WaitStrategy;

/// What the suite sent, for comparing with the daemon's own counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ConformanceReport {
    /// Sessions the suite opened and the daemon accepted.
    pub accepted: u64,
    /// Hellos the daemon rejected (every one was meant to be).
    pub rejected: u64,
    /// ERROR replies to messages of live sessions.
    pub errors: u64,
}

/// The spec every suite session uses: CartPole's shapes, a zero linear L-layer.
pub fn suite_spec() -> SessionSpec {
    let mut s = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    s.l_layer = LLayerSpec::Linear {
        weights: vec![0.0; 8],
        bias: vec![0.0; 2],
    };
    s.warmup_steps = 1_000;
    s
}

fn opts(timeout: Duration) -> ClientOptions {
    ClientOptions {
        wait: WaitStrategy::Hybrid { spin_us: 20 },
        timeout,
    }
}

fn raw(header: HelloHeader, spec_bytes: Vec<u8>) -> RawHello {
    RawHello {
        header,
        spec_bytes,
        max_payload: 8,
    }
}

fn fresh() -> Result<HelloHeader, String> {
    Ok(HelloHeader::new(
        SessionId::random().map_err(|e| e.to_string())?,
    ))
}

fn expect_rejected(
    what: &str,
    r: Result<Client, ClientError>,
    code: ErrorCode,
    needle: &str,
) -> Result<(), String> {
    match r {
        Err(ClientError::Rejected { code: c, message }) if c == code => {
            if message.contains(needle) {
                Ok(())
            } else {
                Err(format!(
                    "{what}: message {message:?} does not mention {needle:?}"
                ))
            }
        }
        Err(e) => Err(format!("{what}: expected REJECTED {code}, got {e}")),
        Ok(_) => Err(format!(
            "{what}: expected REJECTED {code}, the hello was accepted"
        )),
    }
}

fn expect_error<T: std::fmt::Debug>(
    what: &str,
    r: Result<T, ClientError>,
    code: ErrorCode,
    report: &mut ConformanceReport,
) -> Result<(), String> {
    match r {
        Err(ClientError::Rejected { code: c, .. }) if c == code => {
            report.errors += 1;
            Ok(())
        }
        other => Err(format!("{what}: expected ERROR {code}, got {other:?}")),
    }
}

/// One step of the healthy session, which must still be answered with a valid action.
fn healthy(c: &mut Client, i: usize, after: &str) -> Result<(), String> {
    let r = c
        .step(
            &[0.0, 0.01 * i as f32, 0.0, 0.0],
            1.0,
            false,
            false,
            None,
            None,
        )
        .map_err(|e| format!("the healthy session failed after {after}: {e}"))?;
    if r.status != Status::Decision
        || r.action.len() != 1
        || !(r.action[0] == 0.0 || r.action[0] == 1.0)
    {
        return Err(format!("the healthy session got {r:?} after {after}"));
    }
    Ok(())
}

/// Where the suite spec's `gate.signal` byte sits in its encoding (the fields before it have
/// fixed sizes for its shapes; `docs/protocol.md` §6 shows the same layout); `gate.calibration`
/// follows, then the 8 bytes of `gate.quantile`.
const SUITE_SIGNAL_AT: usize = 71;

/// Where the suite spec's `calibration_steps` varint (the default window: two bytes) starts:
/// the first byte at which its encoding differs from the same spec's with one-byte
/// `calibration_steps = 0`.
fn calibration_steps_at() -> Result<usize, String> {
    let a = suite_spec().encode().map_err(|e| e.to_string())?;
    let mut zero = suite_spec();
    zero.calibration_steps = 0;
    let b = zero.encode().map_err(|e| e.to_string())?;
    let at = a.iter().zip(&b).position(|(x, y)| x != y);
    let steps = u64::from(suite_spec().calibration_steps);
    let two_byte_varint = |v: &[u8]| {
        v.len() == 2 && v[0] & 0x80 != 0 && v[1] & 0x80 == 0 && {
            u64::from(v[0] & 0x7f) | (u64::from(v[1]) << 7)
        } == steps
    };
    match at {
        Some(at) if a.len() == b.len() + 1 && a.get(at..at + 2).is_some_and(two_byte_varint) => {
            Ok(at)
        }
        _ => Err(format!(
            "the suite spec's calibration_steps ({steps}) is not a two-byte varint"
        )),
    }
}

/// Bad hellos: a previous and a future protocol version, bad magic, undecodable specs (garbage,
/// a gate signal or calibration index past the last variant) and oversized ones, inconsistent
/// spaces, out-of-range parameters (β, the calibration quantile, a calibration window past the
/// limit, the horizon), a duplicate session id. Each must be REJECTED with its code while a session opened first keeps
/// stepping; the healthy session is closed at the end.
pub fn bad_hellos(instance: &str, timeout: Duration) -> Result<ConformanceReport, String> {
    let mut rep = ConformanceReport::default();
    let o = opts(timeout);
    let mut good = Client::connect(instance, &suite_spec(), o).map_err(|e| e.to_string())?;
    rep.accepted += 1;
    good.reset(&[0.0; 4], None).map_err(|e| e.to_string())?;
    let bytes = suite_spec().encode().map_err(|e| e.to_string())?;
    let mut probe = suite_spec();
    probe.gate.signal = Signal::Combined;
    probe.gate.calibration = Calibration::Nominal;
    let probe = probe.encode().map_err(|e| e.to_string())?;
    if probe.get(SUITE_SIGNAL_AT..SUITE_SIGNAL_AT + 2) != Some(&[2, 1][..]) {
        return Err("the suite spec's layout moved: update SUITE_SIGNAL_AT".into());
    }
    let mut reject = |what: &str, h: HelloHeader, b: Vec<u8>, code, needle: &str| {
        expect_rejected(
            what,
            Client::connect_raw(instance, &raw(h, b), o),
            code,
            needle,
        )?;
        rep.rejected += 1;
        Ok::<(), String>(())
    };

    let mut h = fresh()?;
    h.protocol_version = PROTOCOL_VERSION + 1;
    let wrong = format!("protocol version {}", PROTOCOL_VERSION + 1);
    reject(
        "a future protocol version",
        h,
        bytes.clone(),
        ErrorCode::WrongProtocolVersion,
        &wrong,
    )?;
    // What a client of the previous version sends: its version, and its spec encoding, which
    // had no gate signal, calibration or quantile (protocol 2 ended the gate at random_p) and
    // no calibration_steps (after warmup_steps).
    let mut h = fresh()?;
    h.protocol_version = PROTOCOL_VERSION - 1;
    let mut old = bytes.clone();
    let steps_at = calibration_steps_at()?;
    old.drain(steps_at..steps_at + 2);
    old.drain(SUITE_SIGNAL_AT..SUITE_SIGNAL_AT + 10);
    let wrong = format!(
        "protocol version {}, this daemon speaks {PROTOCOL_VERSION}",
        PROTOCOL_VERSION - 1
    );
    reject(
        "the previous protocol version",
        h,
        old,
        ErrorCode::WrongProtocolVersion,
        &wrong,
    )?;
    healthy(&mut good, 1, "a wrong protocol version")?;

    let mut h = fresh()?;
    h.magic ^= 1;
    reject("bad magic", h, bytes.clone(), ErrorCode::BadMagic, "")?;
    healthy(&mut good, 2, "a bad magic")?;

    let garbage = vec![0xff, 0x13, 0x37, 0x00, 0x42];
    reject(
        "garbage spec",
        fresh()?,
        garbage,
        ErrorCode::SpecUndecodable,
        "",
    )?;
    // A signal or calibration the daemon does not know can only be an index past the last
    // variant (postcard carries no names): undecodable, not a default.
    for (what, at, index) in [
        ("gate signal index 4", SUITE_SIGNAL_AT, 4u8),
        ("gate calibration index 2", SUITE_SIGNAL_AT + 1, 2u8),
    ] {
        let mut b = bytes.clone();
        b[at] = index;
        reject(what, fresh()?, b, ErrorCode::SpecUndecodable, "undecodable")?;
    }
    healthy(&mut good, 3, "an undecodable spec")?;

    reject(
        "oversized spec",
        fresh()?,
        vec![0u8; MAX_SPEC_BYTES + 808],
        ErrorCode::SpecTooLarge,
        "",
    )?;
    healthy(&mut good, 4, "an oversized spec")?;

    // Inconsistent spaces: Box bounds reversed; an observation size CartPole's task can't use.
    let mut bad = suite_spec();
    bad.action = ActionSpace::Box {
        low: vec![1.0],
        high: vec![-1.0],
    };
    bad.l_layer = LLayerSpec::Client;
    bad.task = Task::Learned;
    let b = bad.encode().map_err(|e| e.to_string())?;
    reject("reversed Box", fresh()?, b, ErrorCode::SpecInvalid, "Box")?;
    let mut bad = suite_spec();
    bad.obs_dim = 3;
    let b = bad.encode().map_err(|e| e.to_string())?;
    reject(
        "obs_dim 3 for CartPole",
        fresh()?,
        b,
        ErrorCode::SpecInvalid,
        "",
    )?;
    healthy(&mut good, 5, "inconsistent spaces")?;

    // Out-of-range parameters.
    let mut bad = suite_spec();
    bad.gate.beta = 1.5;
    let b = bad.encode().map_err(|e| e.to_string())?;
    reject("beta 1.5", fresh()?, b, ErrorCode::SpecInvalid, "beta")?;
    for q in [1.0, f64::NAN] {
        let mut bad = suite_spec();
        bad.gate.quantile = q;
        let b = bad.encode().map_err(|e| e.to_string())?;
        reject(
            &format!("gate quantile {q}"),
            fresh()?,
            b,
            ErrorCode::SpecInvalid,
            "quantile",
        )?;
    }
    // A calibration window past the limit: refused before any memory is reserved for it.
    let mut bad = suite_spec();
    bad.calibration_steps = Limits::default().max_calibration_steps + 1;
    let b = bad.encode().map_err(|e| e.to_string())?;
    reject(
        "calibration_steps past the limit",
        fresh()?,
        b,
        ErrorCode::SpecInvalid,
        "calibration_steps",
    )?;
    let mut bad = suite_spec();
    bad.planner.horizon = 100_000;
    let b = bad.encode().map_err(|e| e.to_string())?;
    reject("horizon 100000", fresh()?, b, ErrorCode::SpecInvalid, "")?;
    healthy(&mut good, 6, "out-of-range parameters")?;

    // The same kind of bad spec through the normal path fails locally, before any hello.
    let mut bad = suite_spec();
    bad.gate.k = -1.0;
    match Client::connect(instance, &bad, o) {
        Err(ClientError::Spec(SpecError::Gate(_))) => {}
        other => {
            return Err(format!(
                "k = -1 through connect: expected a local SpecError, got {other:?}"
            ));
        }
    }
    let mut bad = suite_spec();
    bad.gate.quantile = 0.0;
    match Client::connect(instance, &bad, o) {
        Err(ClientError::Spec(SpecError::Gate(GateError::Quantile(0.0)))) => {}
        other => {
            return Err(format!(
                "quantile 0 through connect: expected a local SpecError, got {other:?}"
            ));
        }
    }

    // A second hello with a live session's id.
    reject(
        "duplicate id",
        HelloHeader::new(good.id()),
        bytes,
        ErrorCode::DuplicateSessionId,
        "",
    )?;
    healthy(&mut good, 7, "a duplicate session id")?;
    good.close().map_err(|e| e.to_string())?;
    Ok(rep)
}

/// Bad messages on a live session: step before reset, wrong observation length, NaN/±∞ in the
/// observation, reward or difficulty, an invalid client action, unknown flags and kinds, a step
/// on a closed session. Each must get its ERROR code; the offending session must go on stepping
/// after its errors, and a second session must never notice. Both sessions end closed.
pub fn bad_messages(instance: &str, timeout: Duration) -> Result<ConformanceReport, String> {
    let mut rep = ConformanceReport::default();
    let o = opts(timeout);
    let mut good = Client::connect(instance, &suite_spec(), o).map_err(|e| e.to_string())?;
    good.reset(&[0.0; 4], None).map_err(|e| e.to_string())?;
    let mut bad = Client::connect(instance, &suite_spec(), o).map_err(|e| e.to_string())?;
    rep.accepted += 2;
    let r = &mut rep;

    expect_error(
        "step before reset",
        bad.step(&[0.0; 4], 0.0, false, false, None, None),
        ErrorCode::StepBeforeReset,
        r,
    )?;
    healthy(&mut good, 1, "a step before reset")?;
    bad.reset(&[0.0; 4], None)
        .map_err(|e| format!("reset after an error: {e}"))?;

    expect_error(
        "obs length 3",
        bad.step(&[0.0; 3], 0.0, false, false, None, None),
        ErrorCode::ObsLengthMismatch,
        r,
    )?;
    let non_finite: [(&str, [f32; 4], f32, Option<f32>); 5] = [
        ("NaN in obs", [0.0, f32::NAN, 0.0, 0.0], 0.0, None),
        ("+inf in obs", [f32::INFINITY, 0.0, 0.0, 0.0], 0.0, None),
        ("NaN reward", [0.0; 4], f32::NAN, None),
        ("-inf reward", [0.0; 4], f32::NEG_INFINITY, None),
        ("NaN difficulty", [0.0; 4], 0.0, Some(f32::NAN)),
    ];
    for (what, obs, reward, difficulty) in non_finite {
        expect_error(
            what,
            bad.step(&obs, reward, false, false, None, difficulty),
            ErrorCode::NonFinite,
            r,
        )?;
    }
    healthy(&mut good, 2, "non-finite values")?;

    expect_error(
        "client action 3 for Discrete(2)",
        bad.step(&[0.0; 4], 0.0, false, false, Some(&[3.0]), None),
        ErrorCode::ClientActionInvalid,
        r,
    )?;
    expect_error(
        "unknown flag bits",
        bad.send_raw(KIND_STEP, 0x100, 0.0, 0.0, &[0.0; 4]),
        ErrorCode::BadMessage,
        r,
    )?;
    expect_error(
        "unknown kind",
        bad.send_raw(99, 0, 0.0, 0.0, &[0.0; 4]),
        ErrorCode::BadMessage,
        r,
    )?;
    expect_error(
        "client-action flag without an action",
        bad.send_raw(KIND_STEP, FLAG_HAS_CLIENT_ACTION, 0.0, 0.0, &[0.0; 4]),
        ErrorCode::ClientActionInvalid,
        r,
    )?;
    // After all that, the offending session still steps.
    healthy(&mut bad, 1, "its own errors")?;
    healthy(&mut good, 3, "the other session's errors")?;

    // A step on a closed session: the daemon answers SESSION_CLOSED...
    match bad.send_raw(KIND_CLOSE, 0, 0.0, 0.0, &[]) {
        Ok(Status::Closed) => {}
        other => return Err(format!("close: expected CLOSED, got {other:?}")),
    }
    expect_error(
        "step on a closed session (daemon)",
        bad.send_raw(KIND_STEP, 0, 0.0, 0.0, &[0.0; 4]),
        ErrorCode::SessionClosed,
        r,
    )?;
    // ...and the client refuses locally too (not counted: nothing was sent).
    match bad.step(&[0.0; 4], 0.0, false, false, None, None) {
        Err(ClientError::Rejected {
            code: ErrorCode::SessionClosed,
            ..
        }) => {}
        other => return Err(format!("local step on a closed session: {other:?}")),
    }
    drop(bad);
    healthy(&mut good, 4, "the other session closed")?;
    good.close().map_err(|e| e.to_string())?;
    Ok(rep)
}
