//! Sessions without a transport: warm-up then background fit and swap, typed errors on bad
//! requests, model groups sharing one ensemble, a trainer that never blocks a step.

use std::sync::Arc;
use std::time::{Duration, Instant};

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, StepInput};
use rsca_core::policy::{LPolicy, LinearPolicy};
use rsca_daemon::SessionError;
use rsca_daemon::group::Groups;
use rsca_daemon::session::{Request, Session, SessionSettings};
use rsca_daemon::trainer::Trainer;
use rsca_envs::{CartPole, Env};

fn settings(group: Option<&str>, warmup: usize) -> SessionSettings {
    let space = ActionSpace::Discrete { n: 2 };
    // A hand-made balancing controller: push toward where the pole falls.
    let w = vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5];
    // The warm-up fit and the swaps; the calibration window has its own test below.
    let agent = AgentConfig {
        warmup_steps: warmup,
        calibration_steps: 0,
        online_training: false,
        ..AgentConfig::default()
    };
    SessionSettings {
        obs_dim: 4,
        action: space.clone(),
        agent,
        l_layer: LPolicy::Linear(LinearPolicy::new(w, vec![0.0; 2], 4, space).unwrap()),
        distill: None,
        deadline: None,
        model_group: group.map(str::to_string),
    }
}

/// Steps CartPole through `s`, at a client's pace, until `done(s)`, which must come within
/// the wall-clock bound.
fn drive(
    s: &mut Session,
    env: &mut CartPole,
    trainer: &Trainer,
    bound: Duration,
    done: impl Fn(&Session) -> bool,
) {
    let t0 = Instant::now();
    let mut obs = [0.0f32; 4];
    env.reset(None, &mut obs);
    let mut d = s
        .handle(
            Request::Reset {
                obs: &obs,
                client_action: None,
            },
            trainer,
        )
        .unwrap();
    while !done(s) && t0.elapsed() < bound {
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
        if d.done {
            env.reset(None, &mut obs);
            d = s
                .handle(
                    Request::Reset {
                        obs: &obs,
                        client_action: None,
                    },
                    trainer,
                )
                .unwrap();
        }
        // A client's pace, not a spin: the trainer runs SCHED_IDLE and gets a core only
        // when the sessions leave one free (on 2 cores, this thread and the test beside it).
        std::thread::sleep(Duration::from_micros(100));
    }
    assert!(
        done(s),
        "the condition was not reached within {bound:?} ({} swaps, {} transitions): \
         a SCHED_IDLE trainer gets no CPU on a machine kept busy by other processes",
        s.stats().swaps,
        s.agent().replay().len()
    );
}

#[test]
fn warm_up_then_background_fit_and_swap() {
    let trainer = Trainer::start(1, 4).unwrap();
    let groups = Groups::new();
    let mut s = Session::new(settings(None, 300), &groups).unwrap();
    let mut env = CartPole::new();
    env.reset(Some(1), &mut [0.0; 4]);
    drive(&mut s, &mut env, &trainer, Duration::from_secs(60), |s| {
        s.stats().swaps >= 1
    });
    assert!(s.stats().swaps >= 1, "the fitted ensemble never arrived");
    assert!(s.agent().ensemble().is_fitted());
    assert!(!s.agent().is_warming_up());
    // Online updates keep arriving.
    let before = s.stats().swaps;
    drive(&mut s, &mut env, &trainer, Duration::from_secs(60), |s| {
        s.stats().swaps > before + 2
    });
    assert!(s.stats().swaps > before + 2);
    assert!(
        trainer
            .stats()
            .done
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 3
    );
}

#[test]
fn bad_requests_are_typed_errors_and_the_session_survives() {
    let trainer = Trainer::start(1, 4).unwrap();
    let groups = Groups::new();
    let mut s = Session::new(settings(None, 50), &groups).unwrap();
    let step = |obs: &'static [f32], reward: f32| Request::Step {
        input: StepInput {
            obs,
            reward,
            terminated: false,
            truncated: false,
            difficulty: 9.8,
            client_action: None,
        },
    };
    assert_eq!(
        s.handle(step(&[0.0; 4], 1.0), &trainer),
        Err(SessionError::StepBeforeReset)
    );
    assert!(matches!(
        s.handle(
            Request::Reset {
                obs: &[0.0; 3],
                client_action: None
            },
            &trainer
        ),
        Err(SessionError::ObsLength {
            got: 3,
            expected: 4
        })
    ));
    assert!(matches!(
        s.handle(
            Request::Reset {
                obs: &[f32::NAN, 0.0, 0.0, 0.0],
                client_action: None
            },
            &trainer
        ),
        Err(SessionError::NonFinite(_))
    ));
    s.handle(
        Request::Reset {
            obs: &[0.0; 4],
            client_action: None,
        },
        &trainer,
    )
    .unwrap();
    assert!(matches!(
        s.handle(step(&[0.0; 4], f32::INFINITY), &trainer),
        Err(SessionError::NonFinite(_))
    ));
    assert!(s.handle(step(&[0.0; 4], 1.0), &trainer).is_ok());
    s.close();
    assert_eq!(
        s.handle(step(&[0.0; 4], 1.0), &trainer),
        Err(SessionError::Closed)
    );
    assert_eq!(s.stats().errors, 5);
    assert_eq!(s.stats().decisions, 2);
    // Specs that cannot work are refused at creation.
    let mut bad = settings(None, 0);
    assert!(matches!(
        Session::new(bad.clone(), &groups),
        Err(SessionError::Spec(_))
    ));
    bad.agent.warmup_steps = 10;
    bad.agent.gate.tau = -1.0;
    assert!(matches!(Session::new(bad, &groups), Err(SessionError::Spec(m)) if m.contains("tau")));
}

#[test]
fn model_group_members_share_one_ensemble() {
    let trainer = Trainer::start(1, 4).unwrap();
    let groups = Groups::new();
    let mut a = Session::new(settings(Some("carts"), 400), &groups).unwrap();
    let mut b = Session::new(settings(Some("carts"), 400), &groups).unwrap();
    assert_eq!(groups.len(), 1);
    let (mut ea, mut eb) = (CartPole::new(), CartPole::new());
    ea.reset(Some(1), &mut [0.0; 4]);
    eb.reset(Some(2), &mut [0.0; 4]);
    // Each contributes half of the group's warm-up.
    drive(&mut a, &mut ea, &trainer, Duration::from_secs(30), |s| {
        s.agent().replay().len() >= 200
    });
    drive(&mut b, &mut eb, &trainer, Duration::from_secs(60), |s| {
        s.stats().swaps >= 1
    });
    drive(&mut a, &mut ea, &trainer, Duration::from_secs(60), |s| {
        s.stats().swaps >= 1
    });
    assert!(a.agent().ensemble().is_fitted() && b.agent().ensemble().is_fitted());
    // Both run on the group's one fit: the normaliser fixed by it is the same object's.
    assert_eq!(
        a.agent().ensemble().normaliser(),
        b.agent().ensemble().normaliser()
    );
    // The group's buffer holds both members' transitions.
    let group_fit_data = a.agent().replay().len() + b.agent().replay().len();
    assert!(group_fit_data >= 400);
    // A member with other spaces is refused.
    let mut other = settings(Some("carts"), 400);
    other.obs_dim = 5;
    other.agent.task = rsca_core::task::Task::Learned;
    other.l_layer = LPolicy::Client;
    assert!(matches!(
        Session::new(other, &groups),
        Err(SessionError::GroupMismatch(_))
    ));
}

/// A pre-training job on 3,000 CartPole-like transitions that runs `epochs` epochs.
fn fit_job(epochs: usize) -> rsca_core::agent::TrainingJob {
    let space = ActionSpace::Discrete { n: 2 };
    let cfg = rsca_core::ensemble::EnsembleConfig {
        max_epochs: epochs,
        patience: epochs,
        ..Default::default()
    };
    let ens = Arc::new(rsca_core::ensemble::Ensemble::new(4, space, false, cfg).unwrap());
    let mut data = rsca_core::replay::Replay::new(3000, 4, 1).unwrap();
    for i in 0..3000 {
        let x = (i as f32 * 0.01).sin();
        data.push(
            &[x, 0.0, x, 0.0],
            &[(i % 2) as f32],
            &[x, 0.1, x, 0.0],
            1.0,
            false,
            9.8,
        )
        .unwrap();
    }
    rsca_core::agent::TrainingJob {
        base: ens,
        data,
        kind: rsca_core::agent::TrainingKind::Fit,
        calibrator: None,
    }
}

#[test]
fn a_full_trainer_queue_drops_instead_of_blocking() {
    let trainer = Trainer::start(1, 1).unwrap();
    let slot = rsca_daemon::trainer::WeightsSlot::new();
    let job = fit_job(rsca_core::ensemble::EnsembleConfig::default().max_epochs);
    let t0 = Instant::now();
    let accepted = (0..5)
        .filter(|_| trainer.submit(job.clone(), &slot))
        .count();
    assert!(t0.elapsed() < Duration::from_millis(200), "submit blocked");
    assert!(accepted < 5);
    assert!(
        trainer
            .stats()
            .dropped
            .load(std::sync::atomic::Ordering::Relaxed)
            >= 1
    );
}

/// Runs `f` on a thread and waits for it at most `bound`; false if it did not return in time.
fn returns_within(bound: Duration, f: impl FnOnce() + Send + 'static) -> bool {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        f();
        let _ = tx.send(());
    });
    rx.recv_timeout(bound).is_ok()
}

#[test]
fn a_running_fit_stops_when_its_session_goes_or_the_trainer_stops() {
    use std::sync::atomic::Ordering::Relaxed;
    // A million epochs: hours of work, so finishing in time means the job was stopped.
    let endless = fit_job(1_000_000);
    let trainer = Trainer::start(1, 4).unwrap();
    // Its session goes while it runs: the trainer moves on to the next session's job.
    let gone = rsca_daemon::trainer::WeightsSlot::new();
    assert!(trainer.submit(endless.clone(), &gone));
    std::thread::sleep(Duration::from_millis(300));
    drop(gone);
    let next = rsca_daemon::trainer::WeightsSlot::new();
    assert!(trainer.submit(fit_job(2), &next));
    let t0 = Instant::now();
    while next.busy() {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the next job waited for a job whose session was gone"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(next.take().is_some_and(|e| e.is_fitted()));
    assert_eq!(trainer.stats().cancelled.load(Relaxed), 1);
    assert_eq!(trainer.stats().done.load(Relaxed), 1);
    // The trainer stops under a running job: dropping it returns without finishing the job,
    // which publishes nothing.
    let alive = rsca_daemon::trainer::WeightsSlot::new();
    assert!(trainer.submit(endless, &alive));
    std::thread::sleep(Duration::from_millis(300));
    assert!(alive.busy());
    assert!(
        returns_within(Duration::from_secs(60), move || drop(trainer)),
        "dropping the trainer waited for the whole fit"
    );
    assert!(!alive.busy());
    assert!(alive.take().is_none());
}

#[test]
fn a_spec_s_calibration_window_reaches_the_agent_and_flags_its_decisions() {
    use rsca_core::task::Task;
    use rsca_core::uncertainty::{Calibration, Signal};
    use rsca_daemon::config::DaemonConfig;
    use rsca_daemon::daemon::settings_from_spec;
    use rsca_ipc::{LLayerSpec, SessionSpec};

    let mut spec = SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole);
    spec.l_layer = LLayerSpec::Linear {
        weights: vec![0.0, -0.1, -1.0, -0.5, 0.0, 0.1, 1.0, 0.5],
        bias: vec![0.0; 2],
    };
    spec.gate.signal = Signal::Surprise;
    spec.gate.calibration = Calibration::Nominal;
    spec.warmup_steps = 60;
    spec.calibration_steps = 80;
    // The fit inside the step: the window opens at a known transition.
    spec.inline_training = true;
    let settings = settings_from_spec(&spec, &DaemonConfig::default()).unwrap();
    assert_eq!(settings.agent.calibration_steps, 80);
    assert_eq!(settings.agent.warmup_steps, 60);
    let trainer = Trainer::start(1, 4).unwrap();
    let mut s = Session::new(settings, &Groups::new()).unwrap();
    let mut env = CartPole::new();
    let mut obs = [0.0f32; 4];
    env.reset(Some(3), &mut obs);
    let reset = |s: &mut Session, obs: &[f32]| {
        s.handle(
            Request::Reset {
                obs,
                client_action: None,
            },
            &trainer,
        )
        .unwrap()
    };
    let mut d = reset(&mut s, &obs);
    // (a STEP's decision, warming up, U > 0) of every decision.
    let mut seen = vec![(false, d.warming_up, d.uncertainty > 0.0)];
    for _ in 0..300 {
        let out = env.step(d.action(), &mut obs).unwrap();
        let input = StepInput {
            obs: &obs,
            reward: out.reward as f32,
            terminated: out.terminated,
            truncated: out.truncated,
            difficulty: 9.8,
            client_action: None,
        };
        d = s.handle(Request::Step { input }, &trainer).unwrap();
        if d.done {
            env.reset(None, &mut obs);
            d = reset(&mut s, &obs);
            seen.push((false, d.warming_up, d.uncertainty > 0.0));
        } else {
            seen.push((true, d.warming_up, d.uncertainty > 0.0));
        }
    }
    // Warming up is a prefix: the warm-up (U = 0), then the window (U > 0), then gated.
    let warm = seen.iter().take_while(|x| x.1).count();
    assert!(seen[warm..].iter().all(|x| !x.1 && x.2), "{seen:?}");
    let window: Vec<_> = seen[..warm].iter().filter(|x| x.2).collect();
    // The window records one transition per STEP decision, 80 of them (RESET decisions inside
    // it record none and are flagged too).
    assert_eq!(window.iter().filter(|x| x.0).count(), 80, "{seen:?}");
    assert!(!s.agent().is_warming_up());
    // The gate's reference is the window's, not the fit's validation split's.
    let window_ref = s.agent().reference_in_force().unwrap();
    assert_eq!(window_ref.transitions, 80);
    assert_ne!(Some(window_ref), s.agent().ensemble().reference());
}
