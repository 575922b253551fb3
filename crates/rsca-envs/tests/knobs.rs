//! Named knobs: the tables, multiplier 1 as gymnasium's exact dynamics, one hand-computed
//! step per knob, persistence through `reset`, typed errors, agreement with the difficulty
//! level, and finite states under any multiplier in [0.1, 10].

use proptest::prelude::*;
use rsca_envs::{
    Acrobot, CartPole, Env, EnvError, KNOWN_IDS, MountainCar, MountainCarContinuous, Pendulum,
    SHORT_NAMES, StepOutcome, difficulty_range, knob_names, make,
};

fn fresh(id: &str) -> (Box<dyn Env>, Vec<f32>) {
    let env = make(id).expect("known id");
    let obs = vec![0.0; env.obs_dim()];
    (env, obs)
}

/// The knob names each env must have, first the difficulty level's.
fn expected_names(id: &str) -> &'static [&'static str] {
    match id {
        "CartPole-v1" => &["gravity", "force", "pole_length", "pole_mass", "cart_mass"],
        "Acrobot-v1" => &["links", "link_mass", "torque", "gravity"],
        "MountainCar-v0" => &["gravity", "force"],
        "MountainCarContinuous-v0" => &["gravity", "power"],
        "Pendulum-v1" => &["gravity", "mass", "length", "torque"],
        _ => unreachable!(),
    }
}

/// A reproducible action stream (xorshift64*) covering the whole action space; Box actions
/// go up to 1.5× the bounds so that the clip is exercised too.
struct Actions(u64);

impl Actions {
    fn next(&mut self, env: &dyn Env) -> Vec<f32> {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let r = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        match env.action_space() {
            rsca_core::ActionSpace::Discrete { n } => vec![(r % n as u64) as f32],
            rsca_core::ActionSpace::Box { high, .. } => {
                let u = (r >> 11) as f64 / (1u64 << 53) as f64; // [0, 1)
                vec![((2.0 * u - 1.0) * 1.5 * high[0] as f64) as f32]
            }
        }
    }
}

/// Steps `a` and `b` side by side with the same actions for `steps` steps (resetting both,
/// unseeded, when an episode ends) and asserts that they agree to the bit: states,
/// observations, rewards and flags.
fn assert_same_trajectory(a: &mut dyn Env, b: &mut dyn Env, seed: u64, steps: usize, what: &str) {
    let (mut oa, mut ob) = (vec![0.0f32; a.obs_dim()], vec![0.0f32; b.obs_dim()]);
    a.reset(Some(seed), &mut oa);
    b.reset(Some(seed), &mut ob);
    let mut actions = Actions(seed | 1);
    for t in 0..steps {
        let act = actions.next(a);
        let x: StepOutcome = a.step(&act, &mut oa).unwrap();
        let y = b.step(&act, &mut ob).unwrap();
        let bits = |s: Vec<f64>| s.into_iter().map(f64::to_bits).collect::<Vec<_>>();
        assert_eq!(
            bits(a.state()),
            bits(b.state()),
            "{what}: state at step {t}"
        );
        let obits = |o: &[f32]| o.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(obits(&oa), obits(&ob), "{what}: obs at step {t}");
        assert_eq!(
            x.reward.to_bits(),
            y.reward.to_bits(),
            "{what}: reward at {t}"
        );
        assert_eq!(
            (x.terminated, x.truncated),
            (y.terminated, y.truncated),
            "{what}"
        );
        if x.terminated || x.truncated {
            a.reset(None, &mut oa);
            b.reset(None, &mut ob);
        }
    }
}

fn assert_close(got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= tol, "{got:?} vs {want:?}");
    }
}

/// An env of `id`, reset, placed at `state`, with the knob `name` at `multiplier`.
fn at_state(id: &str, state: &[f64], name: &str, multiplier: f64) -> Box<dyn Env> {
    let (mut env, mut obs) = fresh(id);
    env.reset(Some(0), &mut obs);
    env.set_state(state).unwrap();
    env.set_knob(name, multiplier).unwrap();
    env
}

fn step_once(env: &mut dyn Env, action: f32) -> StepOutcome {
    let mut obs = vec![0.0; env.obs_dim()];
    env.step(&[action], &mut obs).unwrap()
}

#[test]
fn knob_tables_are_listed_by_id_and_by_instance() {
    for (id, short) in KNOWN_IDS.iter().zip(SHORT_NAMES) {
        let env = make(id).unwrap();
        let table = knob_names(id).unwrap();
        assert_eq!(table, env.knobs(), "{id}");
        assert_eq!(knob_names(short).unwrap(), table);
        let names: Vec<_> = table.iter().map(|k| k.name).collect();
        assert_eq!(names, expected_names(id), "{id}");
        for k in table {
            assert!(
                k.name.chars().all(|c| c.is_ascii_lowercase() || c == '_'),
                "{id}: {} is not snake_case",
                k.name
            );
            assert!(!k.parameter.is_empty() && !k.description.is_empty());
            assert!(k.nominal.is_finite() && k.nominal > 0.0);
            assert_eq!(env.knob(k.name), Ok(1.0), "{id} {} starts at 1", k.name);
        }
    }
    for bad in ["CartPole-v0", "", "Pendulum"] {
        assert!(matches!(knob_names(bad), Err(EnvError::UnknownEnv(_))));
    }
    let param = |id, i: usize| knob_names(id).unwrap()[i].parameter;
    assert_eq!(param("cartpole", 1), "force_mag");
    assert_eq!(param("cartpole", 2), "length");
    assert_eq!(param("cartpole", 3), "masspole");
    assert_eq!(param("cartpole", 4), "masscart");
    assert_eq!(param("acrobot", 2), "AVAIL_TORQUE");
    assert_eq!(param("mountaincar_continuous", 1), "power");
    assert_eq!(param("pendulum", 1), "m");
}

#[test]
fn nominal_values_are_the_parameters_at_multiplier_one() {
    let c = CartPole::new();
    let k = CartPole::KNOBS;
    assert_eq!(
        [
            k[0].nominal,
            k[1].nominal,
            k[2].nominal,
            k[3].nominal,
            k[4].nominal
        ],
        [
            c.gravity(),
            c.force_mag(),
            c.length(),
            c.masspole(),
            c.masscart()
        ]
    );
    assert_eq!(c.force_mag(), 10.0);
    let a = Acrobot::new();
    assert_eq!(Acrobot::KNOBS[0].nominal, a.link_length_1());
    assert_eq!(Acrobot::KNOBS[1].nominal, a.link_mass_1());
    assert_eq!(Acrobot::KNOBS[2].nominal, a.torque());
    assert_eq!(Acrobot::KNOBS[3].nominal, a.gravity());
    let m = MountainCar::new();
    assert_eq!(MountainCar::KNOBS[0].nominal, m.gravity());
    assert_eq!(MountainCar::KNOBS[1].nominal, m.force());
    let mc = MountainCarContinuous::new();
    assert_eq!(MountainCarContinuous::KNOBS[0].nominal, mc.gravity());
    assert_eq!(MountainCarContinuous::KNOBS[1].nominal, mc.power());
    let p = Pendulum::new();
    let k = Pendulum::KNOBS;
    assert_eq!(
        [k[0].nominal, k[1].nominal, k[2].nominal, k[3].nominal],
        [p.g(), p.m(), p.l(), p.torque_gain()]
    );
}

#[test]
fn multiplier_one_gives_the_untouched_trajectory_bit_for_bit() {
    for id in KNOWN_IDS {
        for k in knob_names(id).unwrap() {
            // Set to 1 directly, and back to 1 after another value.
            for detour in [None, Some(3.0), Some(0.25)] {
                let (mut untouched, _) = fresh(id);
                let (mut touched, _) = fresh(id);
                if let Some(m) = detour {
                    touched.set_knob(k.name, m).unwrap();
                }
                touched.set_knob(k.name, 1.0).unwrap();
                let what = format!("{id} {} via {detour:?}", k.name);
                assert_same_trajectory(&mut *untouched, &mut *touched, 7, 200, &what);
            }
        }
    }
}

#[test]
fn cartpole_force_half_from_rest_matches_the_hand_computation() {
    // θ = 0: sin θ = 0, cos θ = 1, F = 0.5 · 10 = 5 N, M = 1.1 kg, mp·l = 0.05.
    // temp = F/M = 50/11; θ̈ = -temp / (l (4/3 - mp/M)) = -(50/11) / (41/66) = -300/41;
    // ẍ = temp - mp·l·θ̈/M = 50/11 + 150/451 = 200/41. One Euler step of 0.02 s.
    let mut env = at_state("CartPole-v1", &[0.0; 4], "force", 0.5);
    step_once(&mut *env, 1.0);
    assert_close(
        &env.state(),
        &[0.0, 0.02 * 200.0 / 41.0, 0.0, -0.02 * 300.0 / 41.0],
        1e-15,
    );
    // Nominal force for comparison: both accelerations are linear in F at rest.
    let mut nominal = at_state("CartPole-v1", &[0.0; 4], "force", 1.0);
    step_once(&mut *nominal, 1.0);
    let half: Vec<f64> = nominal.state().iter().map(|v| 0.5 * v).collect();
    assert_close(&env.state(), &half, 1e-15);
}

/// One Euler step of the Barto–Sutton–Anderson equations with every parameter explicit.
fn cartpole_step(s: [f64; 4], force: f64, g: f64, l: f64, mp: f64, mc: f64) -> [f64; 4] {
    let (sin, cos) = s[2].sin_cos();
    let m = mc + mp;
    let temp = (force + mp * l * s[3] * s[3] * sin) / m;
    let th_acc = (g * sin - cos * temp) / (l * (4.0 / 3.0 - mp * cos * cos / m));
    let x_acc = temp - mp * l * th_acc * cos / m;
    let tau = 0.02;
    [
        s[0] + tau * s[1],
        s[1] + tau * x_acc,
        s[2] + tau * s[3],
        s[3] + tau * th_acc,
    ]
}

#[test]
fn cartpole_every_knob_enters_the_equations() {
    let s = [0.1, -0.2, 0.05, 0.3];
    let k = 2.5;
    let cases = [
        ("gravity", [10.0, 9.8 * k, 0.5, 0.1, 1.0]),
        ("force", [10.0 * k, 9.8, 0.5, 0.1, 1.0]),
        ("pole_length", [10.0, 9.8, 0.5 * k, 0.1, 1.0]),
        ("pole_mass", [10.0, 9.8, 0.5, 0.1 * k, 1.0]),
        ("cart_mass", [10.0, 9.8, 0.5, 0.1, 1.0 * k]),
    ];
    for (name, [f, g, l, mp, mc]) in cases {
        let mut env = at_state("CartPole-v1", &s, name, k);
        step_once(&mut *env, 1.0);
        assert_close(&env.state(), &cartpole_step(s, f, g, l, mp, mc), 1e-12);
    }
    // FACTS.md's trap: total_mass and polemass_length follow the masses and the length.
    let mut c = CartPole::new();
    c.set_knob("pole_mass", 5.0).unwrap();
    c.set_knob("pole_length", 2.0).unwrap();
    c.set_knob("cart_mass", 0.5).unwrap();
    assert_eq!(c.total_mass(), c.masspole() + c.masscart());
    assert_eq!(c.polemass_length(), c.masspole() * c.length());
    assert_eq!((c.masspole(), c.length(), c.masscart()), (0.5, 1.0, 0.5));
    // The absolute setters move the knobs too.
    c.set_length(0.75).unwrap();
    assert_eq!(c.knob("pole_length"), Ok(1.5));
    c.set_masscart(2.0).unwrap();
    assert_eq!(c.knob("cart_mass"), Ok(2.0));
}

/// One RK4 step of 0.2 s of the acrobot, written as the mass-matrix system `M q̈ = b`
/// solved by Cramer's rule, every parameter explicit (algebraically gymnasium's "book"
/// form); angles wrapped and velocities bounded afterwards.
#[allow(clippy::too_many_arguments)]
fn acrobot_step(
    s: [f64; 4],
    torque: f64,
    m1: f64,
    m2: f64,
    l1: f64,
    lc1: f64,
    lc2: f64,
    i: f64,
    g: f64,
) -> [f64; 4] {
    use std::f64::consts::PI;
    let f = |y: [f64; 4]| -> [f64; 4] {
        let [t1, t2, w1, w2] = y;
        let d1 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * t2.cos()) + 2.0 * i;
        let d2 = m2 * (lc2 * lc2 + l1 * lc2 * t2.cos()) + i;
        let m22 = m2 * lc2 * lc2 + i;
        let phi2 = m2 * lc2 * g * (t1 + t2).sin();
        let phi1 = -m2 * l1 * lc2 * w2 * w2 * t2.sin() - 2.0 * m2 * l1 * lc2 * w2 * w1 * t2.sin()
            + (m1 * lc1 + m2 * l1) * g * t1.sin()
            + phi2;
        let h = m2 * l1 * lc2 * w1 * w1 * t2.sin();
        let (b1, b2) = (-phi1, torque - h - phi2);
        let det = d1 * m22 - d2 * d2;
        [
            w1,
            w2,
            (b1 * m22 - d2 * b2) / det,
            (d1 * b2 - d2 * b1) / det,
        ]
    };
    let add = |y: [f64; 4], h: f64, k: [f64; 4]| std::array::from_fn(|j| y[j] + h * k[j]);
    let k1 = f(s);
    let k2 = f(add(s, 0.1, k1));
    let k3 = f(add(s, 0.1, k2));
    let k4 = f(add(s, 0.2, k3));
    let mut n: [f64; 4] =
        std::array::from_fn(|j| s[j] + 0.2 / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]));
    for a in &mut n[..2] {
        *a = (*a + PI).rem_euclid(2.0 * PI) - PI;
    }
    n[2] = n[2].clamp(-4.0 * PI, 4.0 * PI);
    n[3] = n[3].clamp(-9.0 * PI, 9.0 * PI);
    n
}

#[test]
fn acrobot_every_knob_enters_the_equations() {
    let s = [0.1, -0.2, 0.3, -0.4];
    let k: f64 = 1.5;
    // (knob, torque of action 2, m1 = m2, l1, lc1 = lc2, I, g)
    let cases = [
        ("links", [1.0, k, k, 0.5 * k, k.powi(3), 9.8]),
        ("link_mass", [1.0, k, 1.0, 0.5, 1.0, 9.8]),
        ("torque", [k, 1.0, 1.0, 0.5, 1.0, 9.8]),
        ("gravity", [1.0, 1.0, 1.0, 0.5, 1.0, 9.8 * k]),
    ];
    for (name, [tau, m, l1, lc, i, g]) in cases {
        let mut env = at_state("Acrobot-v1", &s, name, k);
        step_once(&mut *env, 2.0);
        let want = acrobot_step(s, tau, m, m, l1, lc, lc, i, g);
        assert_close(&env.state(), &want, 1e-12);
        // Action 0 pushes with the scaled torque the other way.
        let mut env = at_state("Acrobot-v1", &s, name, k);
        step_once(&mut *env, 0.0);
        assert_close(
            &env.state(),
            &acrobot_step(s, -tau, m, m, l1, lc, lc, i, g),
            1e-12,
        );
    }
    // links and link_mass compose: masses 1.0 · δ · k.
    let mut a = Acrobot::new();
    a.set_difficulty(2.0).unwrap();
    a.set_knob("link_mass", 1.5).unwrap();
    assert_eq!((a.link_mass_1(), a.link_mass_2()), (3.0, 3.0));
    assert_eq!((a.link_length_1(), a.link_moi()), (2.0, 8.0));
    a.set_difficulty(1.0).unwrap();
    assert_eq!((a.link_mass_1(), a.link_length_1()), (1.5, 1.0));
    a.set_knob("torque", 0.5).unwrap();
    a.set_knob("gravity", 2.0).unwrap();
    assert_eq!((a.torque(), a.gravity()), (0.5, 19.6));
}

#[test]
fn mountain_car_knobs_enter_the_equations() {
    // v' = v + (a - 1)·force - gravity·cos 3p, p' = p + v'.
    let s = [-0.5, 0.01];
    let mut env = at_state("MountainCar-v0", &s, "force", 2.0);
    step_once(&mut *env, 2.0);
    let v = 0.01 + 0.002 - 0.0025 * (-1.5f64).cos();
    assert_close(&env.state(), &[-0.5 + v, v], 1e-15);
    let mut env = at_state("MountainCar-v0", &s, "gravity", 3.0);
    step_once(&mut *env, 0.0);
    let v = 0.01 - 0.001 - 0.0075 * (-1.5f64).cos();
    assert_close(&env.state(), &[-0.5 + v, v], 1e-15);
}

#[test]
fn mountain_car_continuous_knobs_enter_the_equations() {
    // v' = v + clip(a)·power - gravity·cos 3p, p' = p + v' (float32 where gymnasium is).
    let s = [-0.5, 0.01];
    let mut env = at_state("MountainCarContinuous-v0", &s, "power", 2.0);
    let out = step_once(&mut *env, 0.5);
    let v = 0.01 + 0.5 * 0.003 - 0.0025 * (-1.5f64).cos();
    assert_close(&env.state(), &[-0.5 + v, v], 1e-7);
    assert_eq!(
        out.reward, -0.025,
        "the cost is on the action, not the power"
    );
    // A clipped action: the force is ±1 exactly.
    let mut env = at_state("MountainCarContinuous-v0", &s, "power", 2.0);
    step_once(&mut *env, -3.0);
    let v = 0.01 - 0.003 - 0.0025 * (-1.5f64).cos();
    assert_close(&env.state(), &[-0.5 + v, v], 1e-7);
    let mut env = at_state("MountainCarContinuous-v0", &s, "gravity", 2.0);
    step_once(&mut *env, 0.0);
    let v = 0.01 - 0.005 * (-1.5f64).cos();
    assert_close(&env.state(), &[-0.5 + v, v], 1e-7);
}

#[test]
fn pendulum_knobs_enter_the_equations() {
    // θ̇' = θ̇ + (3g/(2l)·sin θ + k·3/(m l²)·u)·dt, θ' = θ + θ̇'·dt, from θ = 1, θ̇ = -0.5.
    let s = [1.0, -0.5];
    let sin = 1f64.sin();
    let expect = |g: f64, m: f64, l: f64, k: f64, u: f64| {
        let w = -0.5 + (3.0 * g / (2.0 * l) * sin + k * 3.0 / (m * l * l) * u) * 0.05;
        [1.0 + w * 0.05, w]
    };
    let nominal_reward = {
        let mut env = at_state("Pendulum-v1", &s, "torque", 1.0);
        step_once(&mut *env, 1.5).reward
    };
    let cases = [
        ("gravity", 1.5, (15.0, 1.0, 1.0, 1.0)),
        ("mass", 2.0, (10.0, 2.0, 1.0, 1.0)),
        ("length", 2.0, (10.0, 1.0, 2.0, 1.0)),
        ("torque", 0.5, (10.0, 1.0, 1.0, 0.5)),
    ];
    for (name, k, (g, m, l, gain)) in cases {
        let mut env = at_state("Pendulum-v1", &s, name, k);
        let out = step_once(&mut *env, 1.5);
        assert_close(&env.state(), &expect(g, m, l, gain, 1.5), 1e-7);
        // The cost is on the state before the step and the commanded torque.
        assert_eq!(out.reward, nominal_reward, "{name}");
    }
    // The gain applies after the ±2 clip: 3.0 → 2 → 0.5 · 2 in the dynamics.
    let mut p = Pendulum::new();
    p.reset(Some(0), &mut [0.0; 3]);
    p.set_state(&s).unwrap();
    p.set_knob("torque", 0.5).unwrap();
    p.step(&[3.0], &mut [0.0; 3]).unwrap();
    assert_eq!(p.last_u(), Some(2.0));
    assert_close(&p.state(), &expect(10.0, 1.0, 1.0, 0.5, 2.0), 1e-7);
    assert_eq!(
        p.action_space(),
        rsca_core::ActionSpace::uniform_box(-2.0, 2.0, 1)
    );
}

#[test]
fn knobs_survive_reset_and_clone() {
    for id in KNOWN_IDS {
        for k in knob_names(id).unwrap() {
            let (mut env, mut obs) = fresh(id);
            env.set_knob(k.name, 1.7).unwrap();
            env.reset(Some(3), &mut obs);
            env.reset(None, &mut obs);
            assert_eq!(env.knob(k.name), Ok(1.7), "{id} {}", k.name);
            // Stepping after the resets is the dynamics of 1.7, as in an env set afterwards.
            let (mut late, _) = fresh(id);
            let mut twin = env.boxed_clone();
            assert_eq!(twin.knob(k.name), Ok(1.7));
            late.set_knob(k.name, 1.7).unwrap();
            let what = format!("{id} {}", k.name);
            assert_same_trajectory(&mut *twin, &mut *late, 5, 50, &what);
            // The other knobs were left alone.
            for other in knob_names(id).unwrap().iter().filter(|o| o.name != k.name) {
                assert_eq!(env.knob(other.name), Ok(1.0), "{what} moved {}", other.name);
            }
        }
    }
}

#[test]
fn unknown_knobs_and_bad_multipliers_are_typed_errors() {
    for id in KNOWN_IDS {
        let (mut env, mut obs) = fresh(id);
        env.reset(Some(1), &mut obs);
        let known = expected_names(id).to_vec();
        // Knob names only: not gymnasium's attribute names, not another case.
        for bad in ["nope", "", "Gravity", "force_mag", "max_torque", "gravity "] {
            let err = EnvError::UnknownKnob {
                env: id,
                name: bad.to_string(),
                known: known.clone(),
            };
            assert_eq!(env.set_knob(bad, 2.0), Err(err.clone()), "{id} {bad:?}");
            // The name is checked before the multiplier.
            assert_eq!(env.set_knob(bad, f64::NAN), Err(err.clone()));
            assert_eq!(env.knob(bad), Err(err.clone()));
            let msg = err.to_string();
            assert!(
                msg.contains(&format!("{bad:?}")) && msg.contains(id),
                "{msg}"
            );
            for name in &known {
                assert!(msg.contains(name), "{msg} lists {name}");
            }
        }
        for k in knob_names(id).unwrap() {
            env.set_knob(k.name, 2.0).unwrap();
            for m in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -0.0, -1.0] {
                let err = env.set_knob(k.name, m).unwrap_err();
                assert!(
                    matches!(err, EnvError::BadKnob { env, name, multiplier }
                        if env == *id && name == k.name
                            && (multiplier.to_bits() == m.to_bits())),
                    "{id} {} {m}: {err:?}",
                    k.name
                );
                assert!(err.to_string().contains(k.name));
                assert_eq!(
                    env.knob(k.name),
                    Ok(2.0),
                    "a rejected multiplier changes nothing"
                );
            }
        }
        let dim = env.action_space().dim();
        assert!(env.step(&vec![0.0; dim], &mut obs).is_ok());
    }
}

#[test]
fn difficulty_level_and_first_knob_agree() {
    for id in KNOWN_IDS {
        let (nominal, max) = difficulty_range(id).unwrap();
        let first = knob_names(id).unwrap()[0];
        if nominal != 1.0 {
            // A level in physical units (CartPole, Pendulum): the knob's nominal is the level's.
            assert_eq!(first.nominal, nominal, "{id}");
        }
        // set_difficulty moves the knob ...
        let (mut by_level, _) = fresh(id);
        by_level.set_difficulty(max).unwrap();
        assert_eq!(by_level.knob(first.name), Ok(max / nominal), "{id}");
        // ... and the knob moves the level, with the same dynamics.
        let (mut by_knob, _) = fresh(id);
        by_knob.set_knob(first.name, 1.5).unwrap();
        assert_eq!(by_knob.difficulty(), nominal * 1.5, "{id}");
        let (mut by_level, _) = fresh(id);
        by_level.set_difficulty(nominal * 1.5).unwrap();
        assert_same_trajectory(&mut *by_level, &mut *by_knob, 9, 100, id);
        // Back to 1: the nominal level exactly.
        by_knob.set_knob(first.name, 1.0).unwrap();
        assert_eq!(by_knob.difficulty(), by_knob.nominal_difficulty(), "{id}");
    }
    // CartPole's example from the brief: gravity knob ×m is gravity 9.8·m.
    let mut c = CartPole::new();
    c.set_knob("gravity", 2.0).unwrap();
    assert_eq!((c.gravity(), c.difficulty()), (19.6, 19.6));
    c.set_difficulty(15.0).unwrap();
    assert_eq!(c.knob("gravity"), Ok(15.0 / 9.8));
    assert_eq!(c.gravity(), 15.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn states_stay_finite_under_any_multipliers(
        // The corners of [0.1, 10] drawn as often as the inside: the extremes are where a
        // step could overflow.
        multipliers in proptest::collection::vec(
            prop_oneof![Just(0.1), Just(10.0), 0.1f64..=10.0],
            5,
        ),
        seed in any::<u64>(),
    ) {
        for id in KNOWN_IDS {
            let (mut env, mut obs) = fresh(id);
            for (k, m) in knob_names(id).unwrap().iter().zip(&multipliers) {
                env.set_knob(k.name, *m).unwrap();
                prop_assert_eq!(env.knob(k.name), Ok(*m));
            }
            env.reset(Some(seed), &mut obs);
            let mut actions = Actions(seed | 1);
            for _ in 0..100 {
                let a = actions.next(&*env);
                let out = env.step(&a, &mut obs).unwrap();
                prop_assert!(env.state().iter().all(|v| v.is_finite()), "{} {:?}", id, env.state());
                prop_assert!(obs.iter().all(|v| v.is_finite()), "{} {:?}", id, obs);
                prop_assert!(out.reward.is_finite());
                if out.terminated || out.truncated {
                    env.reset(None, &mut obs);
                }
            }
        }
    }
}
