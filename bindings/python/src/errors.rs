//! Rust errors → the exceptions of `rsca._errors` (defined in Python so that `SpecError` can
//! also be a `ValueError` and `Timeout` a `TimeoutError`).

use pyo3::prelude::*;
use rsca_ipc::{ClientError, ErrorCode};

pyo3::import_exception!(rsca._errors, RscaError);
pyo3::import_exception!(rsca._errors, SpecError);
pyo3::import_exception!(rsca._errors, OnnxError);
pyo3::import_exception!(rsca._errors, DaemonUnavailable);
pyo3::import_exception!(rsca._errors, ProtocolError);
pyo3::import_exception!(rsca._errors, Timeout);

/// A `SpecError` with `msg`.
pub fn spec_error(msg: impl Into<String>) -> PyErr {
    SpecError::new_err(msg.into())
}

/// A `ProtocolError` whose `code` attribute is the protocol's error-code name (or None).
fn protocol_error(msg: String, code: Option<ErrorCode>) -> PyErr {
    Python::attach(|py| {
        let err = ProtocolError::new_err(msg);
        let name = code.map(|c| format!("{c:?}"));
        // Attaching the attribute cannot fail on a fresh exception instance; if it did, the
        // exception is still raised without it.
        let _ = err.value(py).setattr("code", name);
        err
    })
}

/// An `OnnxError` whose `reason` is the case the daemon's message starts with
/// (`onnx too large: …` → `"too_large"`).
fn onnx_error(msg: String, daemon_message: &str) -> PyErr {
    let reason = daemon_message
        .strip_prefix("onnx ")
        .and_then(|rest| rest.split_once(':'))
        .map(|(case, _)| case.replace(' ', "_"));
    Python::attach(|py| {
        let err = OnnxError::new_err(msg);
        // As for `code`: a failed setattr still raises the exception, without the attribute.
        let _ = err.value(py).setattr("reason", reason);
        err
    })
}

/// Maps a client error to the matching Python exception.
pub fn client_error(e: ClientError) -> PyErr {
    let text = e.to_string();
    match e {
        ClientError::DaemonUnavailable { .. } => DaemonUnavailable::new_err(text),
        ClientError::Timeout(_) => Timeout::new_err(text),
        ClientError::Spec(_) | ClientError::Instance(_) => SpecError::new_err(text),
        ClientError::Rejected {
            code: ErrorCode::OnnxInvalid,
            ref message,
        } => onnx_error(text, message),
        ClientError::Rejected { code, .. } => match code {
            ErrorCode::SpecInvalid | ErrorCode::SpecUndecodable | ErrorCode::SpecTooLarge => {
                SpecError::new_err(text)
            }
            ErrorCode::ShuttingDown => DaemonUnavailable::new_err(text),
            other => protocol_error(text, Some(other)),
        },
        ClientError::Protocol(_) => protocol_error(text, None),
        ClientError::Ipc(_) => RscaError::new_err(text),
    }
}
