//! Experiment protocols (in progress).

pub mod plot;
