//! Status codes, the errors behind them, and the last-error store (thread-local, and per client).

use std::cell::RefCell;

use rsca_ipc::{ClientError, ErrorCode};
use thiserror::Error;

/// What every `rsca_*` call returns. `RSCA_OK` (0) and `RSCA_DONE` (1) are successes; every
/// other value is an error whose message `rsca_last_error` copies out and whose protocol error
/// code, when the daemon gave one, `rsca_last_error_code` returns. The numbers are stable.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum rsca_status {
    /// The call succeeded.
    RSCA_OK = 0,
    /// The step ended the episode (it carried `RSCA_TERMINATED` or `RSCA_TRUNCATED`): the
    /// transition was recorded and no action was written; call `rsca_reset` next.
    RSCA_DONE = 1,
    /// A required pointer argument was NULL.
    RSCA_ERR_NULL_POINTER = 2,
    /// An array length does not fit the session: an observation not of `obs_dim` floats, an
    /// action buffer shorter than the action's floats, a client action of the wrong length
    /// (also the daemon's `OBS_LENGTH_MISMATCH`).
    RSCA_ERR_BAD_LENGTH = 3,
    /// An observation, reward, difficulty or client-action value is NaN or infinite (checked
    /// before anything is sent; also the daemon's `NON_FINITE`).
    RSCA_ERR_NON_FINITE = 4,
    /// An argument is malformed: a string that is not UTF-8, an invalid instance name,
    /// unknown flag bits, an option out of range.
    RSCA_ERR_BAD_ARGUMENT = 5,
    /// The spec does not parse (JSON or TOML), is invalid (checked locally with the protocol's
    /// limits), or the daemon refused it (`SPEC_INVALID`, `SPEC_UNDECODABLE`,
    /// `SPEC_TOO_LARGE`).
    RSCA_ERR_SPEC_INVALID = 6,
    /// The daemon refused the hello or the message for another reason; `rsca_last_error_code`
    /// gives its protocol error code (an `rsca_error_code`).
    RSCA_ERR_REJECTED = 7,
    /// No daemon serves the instance, it died, or it is shutting down. The session is over.
    RSCA_ERR_DAEMON_UNAVAILABLE = 8,
    /// The daemon is alive but did not answer within the options' timeout.
    RSCA_ERR_TIMEOUT = 9,
    /// The session is over (closed, or reclaimed by the daemon); connect again.
    RSCA_ERR_SESSION_CLOSED = 10,
    /// The daemon speaks another protocol version (`WRONG_PROTOCOL_VERSION`, `BAD_MAGIC`).
    RSCA_ERR_PROTOCOL_MISMATCH = 11,
    /// The peer broke the protocol (an unknown status, a reply out of order).
    RSCA_ERR_PROTOCOL = 12,
    /// Shared memory, ports or events failed (iceoryx2).
    RSCA_ERR_IPC = 13,
    /// `rsca_last` before any DECISION or DONE reply.
    RSCA_ERR_NO_DECISION = 14,
    /// Another thread is inside a call on the same client right now; nothing was done.
    RSCA_ERR_BUSY = 15,
    /// A bug inside the library (a caught Rust panic); the client should be closed.
    RSCA_ERR_INTERNAL = 16,
}

impl rsca_status {
    /// Every status, in numeric order.
    pub const ALL: [rsca_status; 17] = [
        rsca_status::RSCA_OK,
        rsca_status::RSCA_DONE,
        rsca_status::RSCA_ERR_NULL_POINTER,
        rsca_status::RSCA_ERR_BAD_LENGTH,
        rsca_status::RSCA_ERR_NON_FINITE,
        rsca_status::RSCA_ERR_BAD_ARGUMENT,
        rsca_status::RSCA_ERR_SPEC_INVALID,
        rsca_status::RSCA_ERR_REJECTED,
        rsca_status::RSCA_ERR_DAEMON_UNAVAILABLE,
        rsca_status::RSCA_ERR_TIMEOUT,
        rsca_status::RSCA_ERR_SESSION_CLOSED,
        rsca_status::RSCA_ERR_PROTOCOL_MISMATCH,
        rsca_status::RSCA_ERR_PROTOCOL,
        rsca_status::RSCA_ERR_IPC,
        rsca_status::RSCA_ERR_NO_DECISION,
        rsca_status::RSCA_ERR_BUSY,
        rsca_status::RSCA_ERR_INTERNAL,
    ];

    /// The status's name as the header spells it, NUL-terminated.
    pub fn name(self) -> &'static [u8] {
        match self {
            rsca_status::RSCA_OK => b"RSCA_OK\0",
            rsca_status::RSCA_DONE => b"RSCA_DONE\0",
            rsca_status::RSCA_ERR_NULL_POINTER => b"RSCA_ERR_NULL_POINTER\0",
            rsca_status::RSCA_ERR_BAD_LENGTH => b"RSCA_ERR_BAD_LENGTH\0",
            rsca_status::RSCA_ERR_NON_FINITE => b"RSCA_ERR_NON_FINITE\0",
            rsca_status::RSCA_ERR_BAD_ARGUMENT => b"RSCA_ERR_BAD_ARGUMENT\0",
            rsca_status::RSCA_ERR_SPEC_INVALID => b"RSCA_ERR_SPEC_INVALID\0",
            rsca_status::RSCA_ERR_REJECTED => b"RSCA_ERR_REJECTED\0",
            rsca_status::RSCA_ERR_DAEMON_UNAVAILABLE => b"RSCA_ERR_DAEMON_UNAVAILABLE\0",
            rsca_status::RSCA_ERR_TIMEOUT => b"RSCA_ERR_TIMEOUT\0",
            rsca_status::RSCA_ERR_SESSION_CLOSED => b"RSCA_ERR_SESSION_CLOSED\0",
            rsca_status::RSCA_ERR_PROTOCOL_MISMATCH => b"RSCA_ERR_PROTOCOL_MISMATCH\0",
            rsca_status::RSCA_ERR_PROTOCOL => b"RSCA_ERR_PROTOCOL\0",
            rsca_status::RSCA_ERR_IPC => b"RSCA_ERR_IPC\0",
            rsca_status::RSCA_ERR_NO_DECISION => b"RSCA_ERR_NO_DECISION\0",
            rsca_status::RSCA_ERR_BUSY => b"RSCA_ERR_BUSY\0",
            rsca_status::RSCA_ERR_INTERNAL => b"RSCA_ERR_INTERNAL\0",
        }
    }
}

/// An error of one call: its status, the daemon's protocol error code (0 when none) and a
/// message.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{message}")]
pub struct FfiError {
    /// The status the call returns.
    pub status: rsca_status,
    /// The protocol's [`ErrorCode`] number, 0 when the daemon gave none.
    pub code: u32,
    /// What went wrong, for `rsca_last_error`.
    pub message: String,
}

impl FfiError {
    /// An error of the C layer itself (no protocol code).
    pub fn new(status: rsca_status, message: impl Into<String>) -> Self {
        FfiError {
            status,
            code: 0,
            message: message.into(),
        }
    }
}

/// The status a protocol error code maps to.
fn status_of_code(code: ErrorCode) -> rsca_status {
    use rsca_status::*;
    match code {
        ErrorCode::WrongProtocolVersion | ErrorCode::BadMagic => RSCA_ERR_PROTOCOL_MISMATCH,
        ErrorCode::SpecInvalid | ErrorCode::SpecUndecodable | ErrorCode::SpecTooLarge => {
            RSCA_ERR_SPEC_INVALID
        }
        ErrorCode::SessionClosed => RSCA_ERR_SESSION_CLOSED,
        ErrorCode::ShuttingDown => RSCA_ERR_DAEMON_UNAVAILABLE,
        ErrorCode::NonFinite => RSCA_ERR_NON_FINITE,
        ErrorCode::ObsLengthMismatch => RSCA_ERR_BAD_LENGTH,
        _ => RSCA_ERR_REJECTED,
    }
}

impl From<ClientError> for FfiError {
    fn from(e: ClientError) -> Self {
        use rsca_status::*;
        let message = e.to_string();
        let (status, code) = match e {
            ClientError::DaemonUnavailable { .. } => (RSCA_ERR_DAEMON_UNAVAILABLE, 0),
            ClientError::Timeout(_) => (RSCA_ERR_TIMEOUT, 0),
            ClientError::Rejected { code, .. } => (status_of_code(code), code.as_u32()),
            ClientError::Protocol(_) => (RSCA_ERR_PROTOCOL, 0),
            ClientError::Spec(ref s) => (RSCA_ERR_SPEC_INVALID, s.code().as_u32()),
            ClientError::Instance(_) => (RSCA_ERR_BAD_ARGUMENT, 0),
            ClientError::Ipc(_) => (RSCA_ERR_IPC, 0),
        };
        FfiError {
            status,
            code,
            message,
        }
    }
}

thread_local! {
    /// The last error of this thread's calls.
    static LAST: RefCell<Option<FfiError>> = const { RefCell::new(None) };
}

/// Records `e` as this thread's last error.
pub fn set_thread_error(e: &FfiError) {
    LAST.with(|l| *l.borrow_mut() = Some(e.clone()));
}

/// This thread's last error, if any.
pub fn thread_error() -> Option<FfiError> {
    LAST.with(|l| l.borrow().clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_are_numbered_in_order_and_named_as_the_header_spells_them() {
        for (i, s) in rsca_status::ALL.iter().enumerate() {
            assert_eq!(*s as usize, i);
            let name = s.name();
            assert_eq!(name.last(), Some(&0));
            assert_eq!(
                format!("{s:?}").as_bytes(),
                &name[..name.len() - 1],
                "{s:?}"
            );
        }
    }

    #[test]
    fn a_rejection_keeps_its_protocol_code() {
        let e = FfiError::from(ClientError::Rejected {
            code: ErrorCode::TooManySessions,
            message: "full".into(),
        });
        assert_eq!(e.status, rsca_status::RSCA_ERR_REJECTED);
        assert_eq!(e.code, ErrorCode::TooManySessions.as_u32());
        assert!(e.message.contains("full"), "{}", e.message);
        let e = FfiError::from(ClientError::Rejected {
            code: ErrorCode::WrongProtocolVersion,
            message: String::new(),
        });
        assert_eq!(e.status, rsca_status::RSCA_ERR_PROTOCOL_MISMATCH);
    }
}
