//! ONNX L-layers: a policy file a client names, loaded, checked against the session's spaces
//! and optimised once per session by [tract](https://github.com/sonos/tract), then evaluated
//! on the session's own thread with no Python on the hot path.
//!
//! rsca-core knows such a policy only through its [`ExternalPolicy`](rsca_core::policy::ExternalPolicy)
//! trait object; this crate is where the file I/O and the inference engine live, so the core
//! stays pure. [`onnx_policy::load`] is the one entry point; [`fixture`] hand-encodes small
//! MLP files (for tests and `rsca bench`, since tract reads ONNX but cannot write it).

pub mod fixture;
pub mod onnx_policy;

pub use onnx_policy::{DEFAULT_MAX_BYTES, OnnxError, OnnxPolicy, content_hash, load};
