//! The spec decoder and the message validator never panic, whatever they are given.

use proptest::prelude::*;
use rsca_core::ActionSpace;
use rsca_core::task::Task;
use rsca_ipc::{LLayerSpec, Limits, ObsHeader, SessionSpec, validate_obs_message};

fn specs() -> Vec<SessionSpec> {
    let mut a = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    a.l_layer = LLayerSpec::Client;
    let mut b = SessionSpec::new(3, ActionSpace::uniform_box(-2.0, 2.0, 1), Task::Pendulum);
    b.l_layer = LLayerSpec::Linear {
        weights: vec![0.1; 3],
        bias: vec![0.0],
    };
    b.name = Some("p".into());
    b.deadline_us = Some(1000);
    let c = SessionSpec::new(17, ActionSpace::uniform_box(-1.0, 1.0, 6), Task::Learned);
    vec![a, b, c]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..10_000)) {
        if let Ok(spec) = SessionSpec::decode(&bytes) {
            let _ = spec.validate(&Limits::default());
        }
    }

    #[test]
    fn decode_of_mutated_specs_never_panics(
        which in 0usize..3,
        edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8),
        cut in any::<usize>(),
    ) {
        let mut bytes = specs()[which].encode().unwrap();
        for (pos, val) in edits {
            let i = pos % bytes.len();
            bytes[i] = val;
        }
        let cut = cut % (bytes.len() + 1);
        for b in [&bytes[..], &bytes[..cut]] {
            if let Ok(spec) = SessionSpec::decode(b) {
                let _ = spec.validate(&Limits::default());
                let _ = spec.encode();
            }
        }
    }

    #[test]
    fn validate_obs_message_never_panics(
        which in 0usize..3,
        seq in any::<u64>(),
        kind in prop_oneof![0u32..5, any::<u32>()],
        flags in prop_oneof![0u32..16, any::<u32>()],
        reward_bits in any::<u32>(),
        difficulty_bits in any::<u32>(),
        obs_len in prop_oneof![0u32..40, any::<u32>()],
        action_len in prop_oneof![0u32..10, any::<u32>()],
        payload_bits in proptest::collection::vec(any::<u32>(), 0..40),
    ) {
        let spec = &specs()[which];
        let header = ObsHeader {
            seq,
            kind,
            flags,
            reward: f32::from_bits(reward_bits),
            difficulty: f32::from_bits(difficulty_bits),
            obs_len,
            action_len,
        };
        let payload: Vec<f32> = payload_bits.into_iter().map(f32::from_bits).collect();
        if let Ok(m) = validate_obs_message(&header, &payload, spec) {
            prop_assert!(m.obs.iter().all(|x| x.is_finite()));
            prop_assert!(m.reward.is_finite());
            if let Some(a) = m.client_action {
                prop_assert!(spec.action.check(a).is_ok());
            }
        }
    }

    #[test]
    fn valid_messages_pass(which in 0usize..3, x in -10.0f32..10.0, r in -1.0f32..1.0) {
        let spec = &specs()[which];
        let n = spec.obs_dim as usize;
        let mut payload = vec![x; n];
        let mut flags = 0;
        let mut action_len = 0;
        if matches!(spec.l_layer, LLayerSpec::Client) {
            let d = spec.action.dim();
            payload.extend(std::iter::repeat_n(0.0, d));
            flags |= rsca_ipc::protocol::FLAG_HAS_CLIENT_ACTION;
            action_len = d as u32;
        }
        let header = ObsHeader {
            seq: 7,
            kind: rsca_ipc::protocol::KIND_STEP,
            flags,
            reward: r,
            difficulty: 0.0,
            obs_len: n as u32,
            action_len,
        };
        let m = validate_obs_message(&header, &payload, spec).unwrap();
        prop_assert_eq!(m.obs.len(), n);
        prop_assert_eq!(m.reward, r);
    }
}
