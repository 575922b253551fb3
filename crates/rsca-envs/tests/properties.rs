//! Properties every built-in environment must have: seeded resets, typed errors on bad
//! input, no panics on any action or state.

use std::f64::consts::PI;

use proptest::prelude::*;
use rsca_envs::{EnvError, KNOWN_IDS, SHORT_NAMES, difficulty_range, make};

fn fresh(id: &str) -> (Box<dyn rsca_envs::Env>, Vec<f32>) {
    let env = make(id).expect("known id");
    let obs = vec![0.0; env.obs_dim()];
    (env, obs)
}

/// gymnasium's initial-state distribution of each env, as (low, high) per state component.
fn reset_ranges(id: &str) -> Vec<(f64, f64)> {
    match id {
        "CartPole-v1" => vec![(-0.05, 0.05); 4],
        "Acrobot-v1" => vec![(-0.1, 0.1); 4],
        "MountainCar-v0" | "MountainCarContinuous-v0" => vec![(-0.6, -0.4), (0.0, 0.0)],
        "Pendulum-v1" => vec![(-PI, PI), (-1.0, 1.0)],
        _ => unreachable!(),
    }
}

#[test]
fn make_accepts_ids_and_short_names_only() {
    for (id, short) in KNOWN_IDS.iter().zip(SHORT_NAMES) {
        assert_eq!(make(id).unwrap().id(), *id);
        assert_eq!(make(short).unwrap().id(), *id);
        let (nominal, max) = difficulty_range(id).unwrap();
        assert_eq!(difficulty_range(short).unwrap(), (nominal, max));
        assert_eq!(make(id).unwrap().nominal_difficulty(), nominal);
        assert!(max > nominal);
    }
    for bad in ["CartPole-v0", "cart_pole", "", "Pendulum"] {
        assert!(matches!(make(bad), Err(EnvError::UnknownEnv(_))));
        assert!(difficulty_range(bad).is_err());
    }
    assert_eq!(difficulty_range("CartPole-v1").unwrap(), (9.8, 15.0));
    assert_eq!(difficulty_range("acrobot").unwrap(), (1.0, 2.0));
    assert_eq!(difficulty_range("mountaincar").unwrap(), (1.0, 3.0));
    assert_eq!(
        difficulty_range("mountaincar_continuous").unwrap(),
        (1.0, 3.0)
    );
    assert_eq!(difficulty_range("pendulum").unwrap(), (10.0, 15.0));
}

#[test]
fn spaces_dims_and_limits_are_gymnasiums() {
    let expect = [
        ("CartPole-v1", 4, 500),
        ("Acrobot-v1", 6, 500),
        ("MountainCar-v0", 2, 200),
        ("MountainCarContinuous-v0", 2, 999),
        ("Pendulum-v1", 3, 200),
    ];
    for (id, dim, limit) in expect {
        let env = make(id).unwrap();
        assert_eq!(env.obs_dim(), dim);
        assert_eq!(env.max_episode_steps(), limit);
        env.action_space().validate().unwrap();
    }
    use rsca_core::ActionSpace;
    assert_eq!(
        make("cartpole").unwrap().action_space(),
        ActionSpace::Discrete { n: 2 }
    );
    assert_eq!(
        make("acrobot").unwrap().action_space(),
        ActionSpace::Discrete { n: 3 }
    );
    assert_eq!(
        make("mountaincar").unwrap().action_space(),
        ActionSpace::Discrete { n: 3 }
    );
    assert_eq!(
        make("mountaincar_continuous").unwrap().action_space(),
        ActionSpace::uniform_box(-1.0, 1.0, 1)
    );
    assert_eq!(
        make("pendulum").unwrap().action_space(),
        ActionSpace::uniform_box(-2.0, 2.0, 1)
    );
}

#[test]
fn step_before_reset_needs_reset() {
    for id in KNOWN_IDS {
        let (mut env, mut obs) = fresh(id);
        let a = vec![0.0; env.action_space().dim()];
        assert_eq!(env.step(&a, &mut obs), Err(EnvError::NeedsReset(id)));
    }
}

#[test]
fn bad_inputs_give_typed_errors_and_change_nothing() {
    for id in KNOWN_IDS {
        let (mut env, mut obs) = fresh(id);
        env.reset(Some(1), &mut obs);
        let state = env.state();
        let dim = env.action_space().dim();
        let mut bad_actions = vec![
            vec![f32::NAN],
            vec![f32::INFINITY],
            vec![],
            vec![0.0; dim + 1],
        ];
        if env.action_space().is_discrete() {
            bad_actions.extend([vec![-1.0], vec![0.5], vec![3.0], vec![1e9]]);
        }
        for a in &bad_actions {
            assert!(
                matches!(env.step(a, &mut obs), Err(EnvError::BadAction(_))),
                "{id} {a:?}"
            );
        }
        for level in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -1.0, -0.0] {
            assert!(matches!(
                env.set_difficulty(level),
                Err(EnvError::BadDifficulty(..))
            ));
        }
        assert_eq!(env.difficulty(), env.nominal_difficulty());
        let n = state.len();
        for s in [vec![0.0; n + 1], vec![0.0; n - 1], vec![], {
            let mut s = vec![0.0; n];
            s[n - 1] = f64::NAN;
            s
        }] {
            assert!(matches!(env.set_state(&s), Err(EnvError::BadState { .. })));
        }
        assert_eq!(env.state(), state, "{id}: state untouched by failed calls");
        // After all the rejected calls the episode goes on normally.
        assert!(env.step(&vec![0.0; dim], &mut obs).is_ok());
    }
}

#[test]
fn wrong_obs_buffer_length_does_not_panic() {
    for id in KNOWN_IDS {
        let mut env = make(id).unwrap();
        let a = vec![0.0; env.action_space().dim()];
        env.reset(Some(0), &mut []);
        env.step(&a, &mut []).unwrap();
        let mut long = vec![9.0; env.obs_dim() + 3];
        env.step(&a, &mut long).unwrap();
        assert_eq!(long[env.obs_dim()..], [9.0; 3]);
    }
}

#[test]
fn difficulty_persists_across_resets_and_clones() {
    for id in KNOWN_IDS {
        let (mut env, mut obs) = fresh(id);
        let (_, max) = difficulty_range(id).unwrap();
        env.set_difficulty(max).unwrap();
        env.reset(Some(3), &mut obs);
        assert_eq!(env.difficulty(), max);
        let mut twin = env.boxed_clone();
        let a = vec![0.0; env.action_space().dim()];
        let mut obs2 = obs.clone();
        for _ in 0..20 {
            let x = env.step(&a, &mut obs);
            let y = twin.step(&a, &mut obs2);
            assert_eq!(x, y);
            assert_eq!(obs, obs2);
            if x.is_err() {
                break;
            }
        }
    }
}

#[test]
fn unseeded_reset_continues_the_stream() {
    for id in KNOWN_IDS {
        let (mut a, mut obs) = fresh(id);
        let (mut b, _) = fresh(id);
        a.reset(Some(11), &mut obs);
        let first = a.state();
        a.reset(None, &mut obs);
        let second = a.state();
        if id.starts_with("MountainCar") {
            assert_ne!(first[0], second[0]);
        } else {
            assert_ne!(first, second);
        }
        b.reset(Some(11), &mut obs);
        assert_eq!(b.state(), first);
        b.reset(None, &mut obs);
        assert_eq!(b.state(), second);
    }
}

proptest! {
    #[test]
    fn seeded_resets_are_deterministic_and_in_range(seed in any::<u64>(), other in any::<u64>()) {
        prop_assume!(seed != other);
        for id in KNOWN_IDS {
            let (mut env, mut obs) = fresh(id);
            env.reset(Some(seed), &mut obs);
            let (s, o) = (env.state(), obs.clone());
            // Some steps in between do not matter to the next seeded reset.
            let a = vec![0.0; env.action_space().dim()];
            let _ = env.step(&a, &mut obs);
            env.reset(Some(seed), &mut obs);
            prop_assert_eq!(&env.state(), &s);
            prop_assert_eq!(&obs, &o);
            for (v, (lo, hi)) in s.iter().zip(reset_ranges(id)) {
                prop_assert!(*v >= lo && (*v < hi || (lo == hi && *v == lo)), "{} {:?}", id, s);
            }
            env.reset(Some(other), &mut obs);
            prop_assert_ne!(env.state()[0], s[0]);
        }
    }

    #[test]
    fn arbitrary_actions_never_panic(
        seed in any::<u64>(),
        actions in proptest::collection::vec(proptest::collection::vec(any::<f32>(), 0..3), 1..40),
    ) {
        for id in KNOWN_IDS {
            let (mut env, mut obs) = fresh(id);
            env.reset(Some(seed), &mut obs);
            let space = env.action_space();
            for a in &actions {
                let valid = space.check(a).is_ok();
                match env.step(a, &mut obs) {
                    Ok(_) => prop_assert!(valid),
                    Err(EnvError::BadAction(_)) => prop_assert!(!valid),
                    Err(EnvError::NeedsReset(_)) => env.reset(None, &mut obs),
                    Err(e) => prop_assert!(false, "unexpected {e}"),
                }
            }
        }
    }

    #[test]
    fn arbitrary_states_and_levels_never_panic(
        state in proptest::collection::vec(-1e300f64..1e300, 4),
        small in proptest::collection::vec(-10.0f64..10.0, 4),
        level in 1e-6f64..1e6,
        a in -1e30f32..1e30,
    ) {
        for id in KNOWN_IDS {
            for s in [&state, &small] {
                let (mut env, mut obs) = fresh(id);
                env.reset(Some(0), &mut obs);
                let n = env.state().len();
                env.set_state(&s[..n]).unwrap();
                env.set_difficulty(level).unwrap();
                let action = if env.action_space().is_discrete() {
                    vec![(a.abs() as u64 % 2) as f32]
                } else {
                    vec![a]
                };
                for _ in 0..5 {
                    if env.step(&action, &mut obs).is_err() {
                        break;
                    }
                }
            }
        }
    }
}
