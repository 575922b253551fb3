//! Any header and payload of an `obs` sample against a session's spec: validation returns a
//! typed result and never reads outside the payload.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rsca_ipc::{ObsHeader, ObsKind, SessionSpec, validate_obs_message};

fn u32_at(d: &[u8], i: usize) -> u32 {
    let mut w = [0u8; 4];
    for (k, b) in w.iter_mut().enumerate() {
        *b = d.get(i + k).copied().unwrap_or(0);
    }
    u32::from_le_bytes(w)
}

fuzz_target!(|data: &[u8]| {
    let header = ObsHeader {
        seq: u64::from(u32_at(data, 0)),
        kind: u32_at(data, 4) % 8,
        flags: u32_at(data, 8),
        reward: f32::from_bits(u32_at(data, 12)),
        difficulty: f32::from_bits(u32_at(data, 16)),
        obs_len: u32_at(data, 20) % 64,
        action_len: u32_at(data, 24) % 64,
    };
    let payload: Vec<f32> = data
        .get(28..)
        .unwrap_or(&[])
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let spec = SessionSpec::default();
    if let Ok(m) = validate_obs_message(&header, &payload, &spec) {
        // RESET and STEP carry exactly obs_dim finite floats; CLOSE carries none.
        if m.kind != ObsKind::Close {
            assert_eq!(m.obs.len(), spec.obs_dim as usize);
        }
        assert!(m.obs.iter().all(|x| x.is_finite()));
        assert!(m.reward.is_finite());
    }
});
