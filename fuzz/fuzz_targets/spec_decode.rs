//! Any bytes as a hello's spec: decode and validate return a typed result, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rsca_ipc::{Limits, SessionSpec};

fuzz_target!(|data: &[u8]| {
    if let Ok(spec) = SessionSpec::decode(data) {
        let _ = spec.validate(&Limits::default());
        // A decoded spec re-encodes and decodes to itself.
        if let Ok(b) = spec.encode() {
            assert_eq!(SessionSpec::decode(&b).ok().as_ref(), Some(&spec));
        }
    }
});
