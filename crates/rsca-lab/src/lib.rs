//! Experiment protocols (in progress).
