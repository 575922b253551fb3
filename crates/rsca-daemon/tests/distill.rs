//! `l_layer = "distill"`: a CartPole session learns its own L-layer on the daemon's trainer
//! (warmup → distilling → gating), the distilled L-layer does as well at nominal as the lab's
//! pre-training's (both made by rsca-core's one `dagger` implementation), and a checkpoint
//! keeps it (no second distillation) or resumes a distillation in progress.

use std::time::{Duration, Instant};

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, Decision, Phase, StepInput};
use rsca_core::dagger::DaggerConfig;
use rsca_core::policy::{DistillConfig, LPolicy, MlpPolicy, PolicyScratch};
use rsca_daemon::checkpoint::{Checkpoint, decode, encode};
use rsca_daemon::group::Groups;
use rsca_daemon::session::{Request, Session, SessionSettings};
use rsca_daemon::trainer::Trainer;
use rsca_envs::{CartPole, Env};
use rsca_ipc::SessionSpec;

const SEED: u64 = 3;
const WARMUP: usize = 2000;
const DISTILL_STEPS: usize = 1000;
const ROUNDS: usize = 1;
const EPOCHS: usize = 20;
const EVAL_EPISODES: usize = 3;

fn dagger() -> DaggerConfig {
    DaggerConfig {
        distill_steps: DISTILL_STEPS,
        dagger_rounds: ROUNDS,
        distill: DistillConfig {
            epochs: EPOCHS,
            ..DistillConfig::default()
        },
    }
}

/// A distilling CartPole session; `inline`: every fit inside the step (the decisions are
/// then a function of the messages alone), else on the trainer.
fn settings(calibration_steps: usize, inline: bool) -> SessionSettings {
    let agent = AgentConfig {
        seed: SEED,
        warmup_steps: WARMUP,
        calibration_steps,
        online_training: inline,
        ..AgentConfig::default()
    };
    SessionSettings {
        obs_dim: 4,
        action: ActionSpace::Discrete { n: 2 },
        agent,
        l_layer: LPolicy::Client,
        distill: Some(dagger()),
        deadline: None,
        model_group: None,
    }
}

/// Drives CartPole (nominal) through `s` at a client's pace, sending no action, until
/// `until(s)` or the wall-clock bound; returns the phase of every decision.
fn drive(
    s: &mut Session,
    env: &mut CartPole,
    trainer: &Trainer,
    bound: Duration,
    until: impl Fn(&Session) -> bool,
) -> Vec<Phase> {
    let t0 = Instant::now();
    let mut phases = Vec::new();
    let mut obs = [0.0f32; 4];
    let reset = |s: &mut Session, obs: &[f32]| -> Decision {
        s.handle(
            Request::Reset {
                obs,
                client_action: None,
            },
            trainer,
        )
        .unwrap()
    };
    env.reset(None, &mut obs);
    let mut d = reset(s, &obs);
    phases.push(d.phase);
    while !until(s) && t0.elapsed() < bound {
        let out = env.step(d.action(), &mut obs).unwrap();
        let input = StepInput {
            obs: &obs,
            reward: out.reward as f32,
            terminated: out.terminated,
            truncated: out.truncated,
            difficulty: 9.8,
            client_action: None,
        };
        d = s.handle(Request::Step { input }, trainer).unwrap();
        phases.push(d.phase);
        if d.done {
            env.reset(None, &mut obs);
            d = reset(s, &obs);
            phases.push(d.phase);
        }
    }
    phases
}

fn dedup(phases: &[Phase]) -> Vec<Phase> {
    let mut v = phases.to_vec();
    v.dedup();
    v
}

/// The mean return of `p` alone at nominal difficulty, measured exactly as the lab's
/// pre-training measures its distilled L-layer (step 4 of `rsca_lab::pretrain::pretrain`: the
/// same episode seeds).
fn nominal_return(p: &MlpPolicy, seed: u64) -> f64 {
    let mut env = CartPole::new();
    let mut s = PolicyScratch::new();
    let (mut obs, mut a) = ([0.0f32; 4], [0.0f32]);
    let mut total = 0.0;
    for e in 0..EVAL_EPISODES {
        env.reset(
            Some(seed.wrapping_mul(31).wrapping_add(100 + e as u64)),
            &mut obs,
        );
        let mut t = 0;
        loop {
            p.act(&obs, &mut s, &mut a);
            let out = env.step(&a, &mut obs).unwrap();
            total += out.reward;
            t += 1;
            if out.terminated || out.truncated || t >= env.max_episode_steps() {
                break;
            }
        }
    }
    total / EVAL_EPISODES as f64
}

fn distilled(s: &Session) -> MlpPolicy {
    match s.agent().policy() {
        LPolicy::Mlp(p) => p.clone(),
        other => panic!("not distilled: {other:?}"),
    }
}

#[test]
fn a_cartpole_session_distils_its_l_layer_and_matches_the_lab() {
    // Inline, so that the comparison is of two deterministic runs of the same code.
    let trainer = Trainer::start_with(1, 8, false).unwrap();
    let groups = Groups::default();
    let mut s = Session::new(settings(0, true), &groups).unwrap();
    assert_eq!(s.agent().phase(), Phase::Warmup);
    let mut env = CartPole::new();
    let t0 = Instant::now();
    let phases = drive(&mut s, &mut env, &trainer, Duration::from_secs(240), |s| {
        s.agent().phase() == Phase::Gating
    });
    let took = t0.elapsed();
    assert_eq!(
        dedup(&phases),
        [Phase::Warmup, Phase::Distilling, Phase::Gating]
    );
    assert_eq!(s.agent().phase(), Phase::Gating, "after {took:?}");
    let ours = nominal_return(&distilled(&s), SEED);
    // One more decision is a gated one.
    let more = drive(&mut s, &mut env, &trainer, Duration::from_secs(5), |_| {
        false
    });
    assert_eq!(more.first(), Some(&Phase::Gating));

    // The lab's pre-training for the same seed and sizes: random play of WARMUP transitions,
    // the same ensemble config, the same distillation rounds and epochs (rsca-core's Dagger
    // in both), and the same evaluation episodes.
    let mut cfg = rsca_lab::config::SweepConfig::default();
    cfg.pretrain.transitions = WARMUP;
    cfg.pretrain.distill_steps = DISTILL_STEPS;
    cfg.pretrain.dagger_rounds = ROUNDS;
    cfg.pretrain.distill.epochs = EPOCHS;
    cfg.pretrain.eval_episodes = EVAL_EPISODES;
    cfg.pretrain.calibration_steps = 200;
    let lab = rsca_lab::pretrain::pretrain(&cfg, SEED).unwrap();
    let theirs = lab.report.l_layer_nominal_return;
    let LPolicy::Mlp(lab_policy) = &lab.policy else {
        panic!("the lab distilled no MLP");
    };
    assert!((nominal_return(lab_policy, SEED) - theirs).abs() < 1e-9);
    eprintln!(
        "distilled L-layer at nominal: session {ours:.1}, lab {theirs:.1} \
         (session reached gating in {took:.2?}, {} decisions)",
        phases.len()
    );
    assert!(
        (ours - theirs).abs() <= 0.1 * theirs,
        "session {ours} vs lab {theirs}"
    );
    assert!(ours >= 450.0, "the distilled L-layer balances: {ours}");
}

#[test]
fn a_checkpoint_keeps_the_distilled_l_layer_and_resumes_a_distillation_in_progress() {
    // On the trainer thread (the daemon's path), at normal priority: the suite's machine is
    // busy, and a SCHED_IDLE trainer would get almost no CPU there.
    let trainer = Trainer::start_with(1, 8, false).unwrap();
    let groups = Groups::default();
    let mut s = Session::new(settings(300, false), &groups).unwrap();
    let mut env = CartPole::new();
    // Mid-distillation: some pairs recorded.
    drive(&mut s, &mut env, &trainer, Duration::from_secs(120), |s| {
        s.agent().distillation().is_some_and(|d| d.pairs() >= 100)
    });
    assert_eq!(s.agent().phase(), Phase::Distilling);
    let round_trip = |s: &Session| {
        let c = Checkpoint::now("d", &SessionSpec::default(), s.agent().snapshot());
        let bytes = encode(&c).unwrap();
        decode(&bytes, std::path::Path::new("d.ckpt"))
            .unwrap()
            .state
    };
    let state = round_trip(&s);
    let pairs = state.distill.as_ref().unwrap().pairs();
    let mut r = Session::resume(settings(300, false), &groups, state).unwrap();
    assert_eq!(r.agent().phase(), Phase::Distilling);
    assert_eq!(r.agent().distillation().unwrap().pairs(), pairs);
    assert_eq!(r.agent().distillation(), s.agent().distillation());
    // The resumed session continues the distillation from its pairs, then the calibration
    // window runs with the distilled L-layer, then the gate (from the decision after the
    // window's last, where the drive stops).
    let phases = drive(&mut r, &mut env, &trainer, Duration::from_secs(240), |s| {
        s.agent().phase() == Phase::Gating
    });
    assert_eq!(
        dedup(&phases),
        [Phase::Distilling, Phase::Calibrating],
        "{:?}",
        r.agent().phase()
    );
    assert_eq!(r.agent().phase(), Phase::Gating);
    let p = distilled(&r);

    // A checkpoint of the distilled session: resumed, it gates at once with the same MLP.
    let state = round_trip(&r);
    assert!(state.distill.is_none());
    let mut again = Session::resume(settings(300, false), &groups, state).unwrap();
    assert_eq!(again.agent().phase(), Phase::Gating);
    assert_eq!(distilled(&again), p);
    let phases = drive(
        &mut again,
        &mut env,
        &trainer,
        Duration::from_secs(5),
        |_| false,
    );
    assert!(phases.iter().all(|&ph| ph == Phase::Gating), "{phases:?}");
    assert!(again.agent().distillation().is_none());
}

/// What each phase costs with the spec's defaults (`SessionSpec` with `l_layer = distill`:
/// warm-up 1000, 3 rounds of 3000 labelled steps, 40 epochs, the calibration window of 5000),
/// inline (every fit inside the step), on CartPole: prints each phase's decisions and wall
/// time. A measurement for the README, not a check: `cargo test -p rsca-daemon --test distill
/// -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement (about a minute); run by hand"]
fn what_each_phase_costs_with_the_defaults() {
    let spec = SessionSpec {
        l_layer: rsca_ipc::LLayerSpec::distill(),
        inline_training: true,
        seed: SEED,
        ..SessionSpec::default()
    };
    let settings = rsca_daemon::daemon::settings_from_spec(
        &spec,
        &rsca_daemon::config::DaemonConfig::default(),
    )
    .unwrap();
    let trainer = Trainer::start_with(1, 8, false).unwrap();
    let mut s = Session::new(settings, &Groups::default()).unwrap();
    let mut env = CartPole::new();
    // One drive per phase (each starts a new episode), timed.
    for phase in [Phase::Warmup, Phase::Distilling, Phase::Calibrating] {
        let t0 = Instant::now();
        let n = drive(&mut s, &mut env, &trainer, Duration::from_secs(600), |s| {
            s.agent().phase() != phase
        })
        .len();
        eprintln!("{}: {n} decisions in {:.2?}", phase.name(), t0.elapsed());
    }
    assert_eq!(s.agent().phase(), Phase::Gating);
    eprintln!(
        "distilled L-layer at nominal: {:.1}",
        nominal_return(&distilled(&s), SEED)
    );
}
