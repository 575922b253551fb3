//! # rsca-core — the RSCA algorithm, pure and deterministic
//!
//! Robust State-Certainty Adaptive control (see `SPEC.md` and the paper):
//! 1. a Deep Ensemble of K dynamics models `f_k(s, a) → Δs` ([`ensemble`]) measures how little the
//!    agent knows about a state: `U(s) = mean_a ‖Var_k f_k(s, a)‖₂` (Eq. 6, §3.3);
//! 2. a soft hysteresis gate ([`gate`]) smooths it: `α_t = β α_{t−1} + (1−β) σ(k (U − τ))` (Eq. 2);
//! 3. the agent acts with a cheap L-layer ([`policy`]) while α is low and with a CEM planner over
//!    every ensemble member ([`planner`], Alg. 2) when the gate selects Slow Mode (Alg. 1);
//! 4. the ensemble keeps learning online from a FIFO replay buffer ([`replay`], App. C.7).
//!
//! [`agent::RscaAgent`] is the one entry point; [`metrics`] holds the paper's measurements.
//! Nothing here does I/O, spawns a thread or reads a clock for a decision: the same seed and
//! config give the same decisions.
#![deny(missing_docs)]

pub mod agent;
pub mod dagger;
pub mod detector;
pub mod ensemble;
pub mod gate;
pub mod iteration_cost;
pub mod lifecycle;
pub mod metrics;
pub mod nn;
pub mod planner;
pub mod policy;
pub mod replay;
pub mod spec;
pub mod task;
pub mod uncertainty;

pub use spec::{ActionSpace, Mode, SpaceError};
