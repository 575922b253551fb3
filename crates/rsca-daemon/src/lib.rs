//! # rsca-daemon — many simulator sessions, one service
//!
//! A session ([`session`]) owns an RSCA agent whose ensemble is fitted on the session's own
//! warm-up data and then updated online by the background [`trainer`], never inside a step;
//! sessions naming the same model group share one ensemble and buffer ([`group`]). The
//! transport (iceoryx2, `rsca-ipc`) turns client messages into [`session::Request`]s.
#![deny(missing_docs)]

pub mod checkpoint;
pub mod config;
pub mod daemon;
pub mod group;
pub mod session;
pub mod trainer;

pub use daemon::{Daemon, DaemonError, DaemonReport};

use rsca_core::SpaceError;
use rsca_core::agent::AgentError;
use thiserror::Error;

/// Why a session refused a request or could not be created.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SessionError {
    /// The session spec is invalid.
    #[error("invalid session spec: {0}")]
    Spec(String),
    /// `step` before the first `reset` (or after the episode ended).
    #[error("step before reset")]
    StepBeforeReset,
    /// The observation has the wrong length.
    #[error("observation has length {got}, the session expects {expected}")]
    ObsLength {
        /// received
        got: usize,
        /// expected
        expected: usize,
    },
    /// NaN or ±∞ in an observation, reward or action.
    #[error("non-finite value: {0}")]
    NonFinite(String),
    /// An action outside the action space.
    #[error("bad action: {0}")]
    BadAction(String),
    /// The `client` L-layer needs the client's action with every step.
    #[error("the client L-layer needs an action with every step")]
    MissingClientAction,
    /// The session was closed.
    #[error("session closed")]
    Closed,
    /// The spec's ONNX L-layer file cannot be used; the text starts with `onnx <case>:`
    /// (rsca-onnx's `OnnxError`, or `onnx changed:` on a resume whose file is not the
    /// checkpoint's).
    #[error("{0}")]
    Onnx(String),
    /// A model group's members must share their spaces.
    #[error("model group {0:?} has other observation/action spaces")]
    GroupMismatch(String),
    /// Anything else from the agent.
    #[error("agent: {0}")]
    Agent(String),
    /// A bug or poisoned state; logged.
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<AgentError> for SessionError {
    fn from(e: AgentError) -> Self {
        match e {
            AgentError::NoEpisode => SessionError::StepBeforeReset,
            AgentError::MissingClientAction => SessionError::MissingClientAction,
            AgentError::Space(SpaceError::Length {
                what: "obs",
                got,
                expected,
            }) => SessionError::ObsLength { got, expected },
            AgentError::Space(s @ SpaceError::NonFinite { .. }) => {
                SessionError::NonFinite(s.to_string())
            }
            AgentError::Space(s) => SessionError::BadAction(s.to_string()),
            other => SessionError::Agent(other.to_string()),
        }
    }
}
