//! Any bytes as a hello's spec: decode and validate return a typed result, never panic.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rsca_ipc::{Limits, SessionSpec};

fuzz_target!(|data: &[u8]| {
    if let Ok(spec) = SessionSpec::decode(data) {
        let _ = spec.validate(&Limits::default());
        // A decoded spec re-encodes to bytes that decode and re-encode to the same bytes
        // (compared as bytes: a NaN field makes the specs themselves unequal).
        if let Ok(b) = spec.encode() {
            let again = SessionSpec::decode(&b).expect("re-encoded spec decodes");
            assert_eq!(again.encode().ok(), Some(b));
        }
    }
});
