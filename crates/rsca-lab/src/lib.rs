//! # rsca-lab — the RSCA paper's protocols on the built-in simulators
//!
//! Pre-training at nominal difficulty ([`pretrain`]), the forward–backward sweep
//! ([`protocol`], §4.2), seeds in parallel with the Full-Ensemble baseline beside the agent
//! ([`sweep`]), aggregation into `levels.csv` / `summary.json` / plots ([`results`], [`plot`]).
//! The configuration ([`config`]) is written back as the run's `config.toml`. The paper's
//! protocols (SPEC §6) are named sets of sweeps in [`experiment`]; [`report`] sets their
//! results beside the paper's claims (SPEC §7) in `docs/REPORT.md`. [`units`] cuts an
//! experiment into work units (one pre-training and every run sharing it) that can run in
//! other processes or on other machines and come back to be written here.
#![deny(missing_docs)]

pub mod adaptation;
pub mod config;
pub mod detection;
pub mod experiment;
pub mod oracle;
pub mod plot;
pub mod pretrain;
pub mod protocol;
pub mod report;
pub mod results;
pub mod sections;
pub mod sweep;
pub mod units;

use std::path::Path;

use thiserror::Error;

pub use config::{ConfigError, PretrainConfig, SweepConfig};
pub use sweep::{NoProgress, Progress, SweepOutput};

/// Everything that can stop an experiment.
#[derive(Debug, Error)]
pub enum LabError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// An environment refused something.
    #[error("environment: {0}")]
    Env(#[from] rsca_envs::EnvError),
    /// The agent could not be built or stepped.
    #[error("agent: {0}")]
    Agent(#[from] rsca_core::agent::AgentError),
    /// Ensemble training failed.
    #[error("ensemble: {0}")]
    Ensemble(#[from] rsca_core::ensemble::EnsembleError),
    /// Planner configuration.
    #[error("planner: {0}")]
    Planner(#[from] rsca_core::planner::PlannerError),
    /// L-layer distillation.
    #[error("L-layer: {0}")]
    Policy(#[from] rsca_core::policy::PolicyError),
    /// Replay buffer.
    #[error("replay: {0}")]
    Replay(#[from] rsca_core::replay::ReplayError),
    /// The sweep's ONNX L-layer file cannot be used.
    #[error(transparent)]
    Onnx(#[from] rsca_onnx::OnnxError),
    /// A plot could not be drawn.
    #[error("plot: {0}")]
    Plot(#[from] plot::PlotError),
    /// A file could not be written.
    #[error("{path}: {message}")]
    Io {
        /// the path
        path: String,
        /// what went wrong
        message: String,
    },
    /// A work unit or its result could not be encoded or decoded ([`units`]).
    #[error("work unit: {0}")]
    Unit(String),
    /// Anything else.
    #[error("{0}")]
    Invalid(String),
}

impl LabError {
    /// An I/O error at `path`.
    pub fn io(path: &Path, e: std::io::Error) -> Self {
        LabError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        }
    }
}
