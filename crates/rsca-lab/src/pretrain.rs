//! Phase 1 of App. C.7 at nominal difficulty: random-policy data → ensemble fit → L-layer
//! distilled from the H-layer (SPEC §5 [project]: CEM acts and labels first, then DAgger
//! rounds in which the L-layer acts and CEM labels the states it visits). Then [project] the
//! nominal model the surprise signal is measured against, and the gate's calibration reference.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

use rsca_core::ActionSpace;
use rsca_core::agent::{AgentConfig, Phase, RscaAgent, StepInput};
use rsca_core::dagger::{Dagger, DaggerConfig};
use rsca_core::ensemble::{Ensemble, EnsembleScratch, FitReport};
use rsca_core::lifecycle::DAEMON_WARMUP_STEPS;
use rsca_core::planner::{CemConfig, Planner};
use rsca_core::policy::{LPolicy, PolicyScratch};
use rsca_core::replay::Replay;
use rsca_core::uncertainty::{Calibrator, Reference};
use rsca_envs::Env;
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::config::{LabLLayer, LabLifecycle, PlanModel, SweepConfig};

/// The pre-trained models of one seed and what their training measured.
#[derive(Debug, Clone)]
pub struct Pretrained {
    /// the fitted ensemble (random-policy data, App. C.7): the planner's and D's model, the
    /// one that learns online
    pub ensemble: Ensemble,
    /// [project] the nominal model S is measured against (random-policy data and L-layer
    /// episodes of its own; see step 5 of [`pretrain`]); frozen in every agent
    pub nominal: Arc<Ensemble>,
    /// [project] the nominal model's own reference (D measured on it too), for agents that
    /// plan on it ([`crate::config::PlanModel::Nominal`])
    pub nominal_reference: Reference,
    /// the L-layer: distilled, or the sweep's ONNX file
    pub policy: LPolicy,
    /// what pre-training measured
    pub report: PretrainReport,
}

/// Measurements of pre-training, reported in `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainReport {
    /// random-policy transitions collected
    pub transitions: usize,
    /// the ensemble fit
    pub fit: FitReport,
    /// [project] L-layer transitions added to the random-policy ones for the nominal model
    pub nominal_l_transitions: usize,
    /// [project] the nominal model's fit
    pub nominal_fit: FitReport,
    /// (state, CEM action) pairs the L-layer imitated (0 with an ONNX L-layer)
    pub distill_pairs: usize,
    /// mean return of CEM while collecting the first distillation round (0 with an ONNX
    /// L-layer: no round runs)
    pub cem_nominal_return: f64,
    /// mean return of the distilled L-layer alone at nominal difficulty
    pub l_layer_nominal_return: f64,
    /// the nominal reference on the L-layer's held-out nominal episodes (also inside the
    /// ensemble)
    pub reference: Reference,
}

/// A uniformly random action (rsca-core's, shared with the daemon's warm-up).
pub use rsca_core::dagger::random_action;

/// Runs pre-training for one seed.
pub fn pretrain(config: &SweepConfig, seed: u64) -> Result<Pretrained, LabError> {
    let mut env = rsca_envs::make(&config.env)?;
    env.set_difficulty(env.nominal_difficulty())?;
    let (o, space) = (env.obs_dim(), env.action_space());
    let ad = space.dim();
    let cap = config
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x0dd_ba11);

    // 1. Random-policy transitions.
    let n = config.pretrain.transitions;
    let mut data = Replay::new(n, o, ad)?;
    let (mut obs, mut next) = (vec![0.0f32; o], vec![0.0f32; o]);
    let mut a = vec![0.0f32; ad];
    env.reset(Some(seed.wrapping_mul(1_000_003)), &mut obs);
    let mut t = 0;
    while data.len() < n {
        random_action(&space, &mut rng, &mut a);
        let out = env.step(&a, &mut next)?;
        data.push(
            &obs,
            &a,
            &next,
            out.reward as f32,
            out.terminated,
            env.difficulty(),
        )?;
        t += 1;
        if out.terminated || out.truncated || t >= cap {
            env.reset(None, &mut obs);
            t = 0;
        } else {
            obs.copy_from_slice(&next);
        }
    }

    // 2. Ensemble fit with early stopping.
    let mut ens_cfg = config.agent.ensemble.clone();
    ens_cfg.seed = ens_cfg.seed.wrapping_add(seed.wrapping_mul(1000));
    let mut ensemble = Ensemble::new(
        o,
        space.clone(),
        config.agent.task.needs_learned_reward(),
        ens_cfg,
    )?;
    let fit = ensemble.fit(&data)?;

    // 3. The L-layer: distilled from CEM (with DAgger), or the sweep's ONNX file, which
    // needs no distillation.
    let (policy, cem_return, distill_pairs) = match &config.l_layer {
        LabLLayer::Distill => distilled(config, seed, &mut env, &ensemble, &mut rng, cap)?,
        LabLLayer::Onnx(path) => {
            let p = rsca_onnx::load(
                std::path::Path::new(path),
                path,
                o,
                &space,
                rsca_onnx::DEFAULT_MAX_BYTES,
            )?;
            (LPolicy::External(p), 0.0, 0)
        }
    };
    let mut pol_scratch = PolicyScratch::new();

    // 4. The L-layer alone at nominal difficulty.
    let mut total = 0.0;
    let episodes = config.pretrain.eval_episodes.max(1);
    for e in 0..episodes {
        env.reset(
            Some(seed.wrapping_mul(31).wrapping_add(100 + e as u64)),
            &mut obs,
        );
        let mut t = 0;
        loop {
            act(&policy, &space, &obs, &mut pol_scratch, &mut a);
            let out = env.step(&a, &mut obs)?;
            total += out.reward;
            t += 1;
            if out.terminated || out.truncated || t >= cap {
                break;
            }
        }
    }
    // 5. [project] The nominal model and the calibration. The surprise signal asks "is this
    // the world the L-layer was calibrated for?", so its model must know that world where the
    // L-layer goes: the random-policy fit does not (MountainCar's random play never climbs the
    // right hill the L-layer swings up every episode, and there the fit is off by 3-6 target
    // stds, which set the reference's tail and hid a doubled gravity below it). The nominal
    // model is a second fit, with the same configuration, on the random-policy transitions
    // plus L-layer episodes of its own. The paper's ensemble (planner, D, online learning)
    // stays the random-policy fit. Then the calibration: the L-layer plays nominal episodes no
    // fit saw, from the states the gate will see, and the reference is measured on them with
    // the gate's candidates around the L-layer's action: D's from the paper's ensemble, S's
    // (and e_d) from the nominal model. (Tried and left out: a burn-in of online updates on
    // L-layer data. It made CartPole's one-step error 10x larger and MountainCar's
    // disagreement 500x larger, and it changed the paper's pre-training.)
    let mut play = |r: &mut Replay, n: usize, first_episode: u64| -> Result<(), LabError> {
        let mut e = first_episode;
        let target = r.len() + n;
        while r.len() < target {
            env.reset(Some(seed.wrapping_mul(37).wrapping_add(e)), &mut obs);
            e += 1;
            let mut t = 0;
            loop {
                act(&policy, &space, &obs, &mut pol_scratch, &mut a);
                let out = env.step(&a, &mut next)?;
                r.push(
                    &obs,
                    &a,
                    &next,
                    out.reward as f32,
                    out.terminated,
                    env.difficulty(),
                )?;
                t += 1;
                if out.terminated || out.truncated || t >= cap || r.len() >= target {
                    break;
                }
                obs.copy_from_slice(&next);
            }
        }
        Ok(())
    };
    let n_cal = config.pretrain.calibration_steps.max(1);
    let mut mixed = Replay::new(n + n_cal, o, ad)?;
    mixed.extend_from(&data)?;
    play(&mut mixed, n_cal, 90_000)?;
    let mut nominal_cfg = ensemble.config().clone();
    nominal_cfg.seed = nominal_cfg.seed.wrapping_add(0x6e6f_6d69);
    let mut nominal = Ensemble::new(
        o,
        space.clone(),
        config.agent.task.needs_learned_reward(),
        nominal_cfg,
    )?;
    let nominal_fit = nominal.fit(&mixed)?;
    let mut cal = Replay::new(n_cal, o, ad)?;
    play(&mut cal, n_cal, 50_000)?;
    let calibrator = Calibrator::new(policy.clone(), config.agent.candidates(), seed);
    let rows: Vec<usize> = (0..cal.len()).collect();
    let of_paper = calibrator.reference_on(&ensemble, &cal, &rows)?;
    let of_nominal = calibrator.reference_on(&nominal, &cal, &rows)?;
    let nominal_reference = of_nominal.clone();
    let reference = Reference {
        disagreement: of_paper.disagreement,
        ..of_nominal
    };
    ensemble.set_reference(reference.clone())?;
    nominal.set_reference(reference.clone())?;

    let report = PretrainReport {
        transitions: n,
        fit,
        nominal_l_transitions: n_cal,
        nominal_fit,
        distill_pairs,
        cem_nominal_return: cem_return,
        l_layer_nominal_return: total / episodes as f64,
        reference,
    };
    Ok(Pretrained {
        ensemble,
        nominal: Arc::new(nominal),
        nominal_reference,
        policy,
        report,
    })
}

/// Step 3 of [`pretrain`] for the distilled L-layer: CEM acts (round 0), then the L-layer acts
/// and CEM labels (DAgger). Returns the policy, CEM's mean return in round 0 and the number of
/// (state, action) pairs imitated.
fn distilled(
    config: &SweepConfig,
    seed: u64,
    env: &mut Box<dyn Env>,
    ensemble: &Ensemble,
    rng: &mut ChaCha8Rng,
    cap: usize,
) -> Result<(LPolicy, f64, usize), LabError> {
    let (o, space) = (env.obs_dim(), env.action_space());
    let ad = space.dim();
    let (mut obs, mut next) = (vec![0.0f32; o], vec![0.0f32; o]);
    // 3. Distillation: CEM acts (round 0), then the L-layer acts and CEM labels (DAgger);
    // the bookkeeping is rsca-core's, shared with the daemon's `l_layer = "distill"`.
    // The teacher is the paper's CEM on Eq. 12's reward whatever planner the agents use, so
    // that every agent of an environment (paper's or project's planner) shares one L-layer.
    let mut planner = Planner::new(
        CemConfig::paper(),
        space.clone(),
        config.agent.task.paper(),
        o,
    )?;
    let mut scratch = EnsembleScratch::new();
    let mut pol_scratch = PolicyScratch::new();
    let mut dagger = Dagger::new(
        DaggerConfig {
            distill_steps: config.pretrain.distill_steps,
            dagger_rounds: config.pretrain.dagger_rounds,
            distill: config.pretrain.distill.clone(),
        },
        o,
        space.clone(),
        seed,
    )?;
    let mut cem_return = 0.0;
    let mut l_guess = vec![0.0f32; ad];
    let mut cem_a = vec![0.0f32; ad];
    while !dagger.is_done() {
        let round = dagger.round();
        let mut returns = Vec::new();
        env.reset(
            Some(seed.wrapping_mul(7919).wrapping_add(round as u64)),
            &mut obs,
        );
        planner.reset();
        let (mut ep_ret, mut ep_t) = (0.0, 0);
        while !dagger.round_full() {
            dagger.guess(&obs, &mut pol_scratch, rng, &mut l_guess);
            planner.plan(
                ensemble,
                &mut scratch,
                &obs,
                &l_guess,
                None,
                rng,
                &mut cem_a,
            );
            dagger.record(&obs, &cem_a);
            let act = if dagger.cem_acts() { &cem_a } else { &l_guess };
            let out = env.step(act, &mut next)?;
            ep_ret += out.reward;
            ep_t += 1;
            if out.terminated || out.truncated || ep_t >= cap {
                returns.push(ep_ret);
                env.reset(None, &mut obs);
                planner.reset();
                (ep_ret, ep_t) = (0.0, 0);
            } else {
                obs.copy_from_slice(&next);
            }
        }
        if returns.is_empty() {
            returns.push(ep_ret);
        }
        if round == 0 {
            cem_return = returns.iter().sum::<f64>() / returns.len() as f64;
        }
        let job = dagger.job();
        let p = job.run()?;
        dagger.install(job.round, p)?;
    }
    let policy = dagger
        .policy()
        .cloned()
        .ok_or_else(|| LabError::Invalid("no distillation round ran".into()))?;
    let pairs = dagger.pairs();
    Ok((LPolicy::Mlp(policy), cem_return, pairs))
}

/// π_L(s) of a lab L-layer (distilled or ONNX).
pub fn act(p: &LPolicy, space: &ActionSpace, obs: &[f32], s: &mut PolicyScratch, out: &mut [f32]) {
    match p {
        LPolicy::Mlp(m) => m.act(obs, s, out),
        LPolicy::Linear(l) => l.act(obs, out),
        LPolicy::External(e) => e.act(space, obs, out),
        // Not a lab L-layer: the lab never builds one.
        LPolicy::Client => out.iter_mut().for_each(|x| *x = 0.0),
    }
}

/// An agent of `config` around pre-trained models: the paper's ensemble (which learns
/// online), the distilled L-layer, and the nominal model S is measured against.
pub fn agent(config: AgentConfig, env: &dyn Env, pre: &Pretrained) -> Result<RscaAgent, LabError> {
    let mut a = RscaAgent::new(
        config,
        env.obs_dim(),
        env.action_space(),
        pre.ensemble.clone(),
        as_l_policy(&pre.policy),
    )?;
    a.set_nominal_model(Arc::clone(&pre.nominal))?;
    Ok(a)
}

/// An agent of `config` as the sweep's lifecycle starts it: around the pre-trained models
/// ([`agent`]), or through the daemon's session lifecycle ([`session_agent`]).
pub fn lab_agent(
    sweep: &SweepConfig,
    config: AgentConfig,
    env: &dyn Env,
    pre: &Pretrained,
) -> Result<RscaAgent, LabError> {
    match sweep.lifecycle {
        LabLifecycle::Pretrained if sweep.plan_model == PlanModel::Nominal => {
            // The nominal model (its own reference: D from it too) plans and learns online;
            // its frozen copy measures S.
            let mut e = (*pre.nominal).clone();
            e.set_reference(pre.nominal_reference.clone())?;
            let mut a = RscaAgent::new(
                config,
                env.obs_dim(),
                env.action_space(),
                e,
                as_l_policy(&pre.policy),
            )?;
            a.set_nominal_model(Arc::clone(&pre.nominal))?;
            Ok(a)
        }
        LabLifecycle::Pretrained => agent(config, env, pre),
        LabLifecycle::Daemon => session_agent(sweep, config, env, pre),
    }
}

/// [project] An agent that has lived through the daemon's session lifecycle
/// ([`rsca_core::lifecycle`]) at nominal physics: an untrained ensemble, `warmup_steps`
/// transitions with pre-training's L-layer acting (the daemon's 1,000 when the config says
/// 0), the fit and its reference, the calibration window, the online updates, all trained
/// inline (deterministic for the seed), on nominal episodes of their own (reset seeds apart
/// from the plan's). Returned at its first gating decision; the plan then starts a new
/// episode. Its nominal model is its own warm-up fit, as a session's is.
pub fn session_agent(
    sweep: &SweepConfig,
    mut config: AgentConfig,
    env: &dyn Env,
    pre: &Pretrained,
) -> Result<RscaAgent, LabError> {
    if config.warmup_steps == 0 {
        config.warmup_steps = DAEMON_WARMUP_STEPS;
    }
    config.online_training = true;
    let (o, space) = (env.obs_dim(), env.action_space());
    let seed = config.seed;
    let mut ens_cfg = config.ensemble.clone();
    ens_cfg.seed = ens_cfg.seed.wrapping_add(seed.wrapping_mul(1000));
    let ensemble = Ensemble::new(
        o,
        space.clone(),
        config.task.needs_learned_reward(),
        ens_cfg,
    )?;
    let limit = (config.warmup_steps + config.calibration_steps) as u64 + 100_000;
    let mut a = RscaAgent::new(config, o, space, ensemble, as_l_policy(&pre.policy))?;
    let mut env = env.boxed_clone();
    env.set_difficulty(env.nominal_difficulty())?;
    let level = env.difficulty();
    let cap = sweep
        .max_episode_steps
        .unwrap_or(usize::MAX)
        .min(env.max_episode_steps());
    let mut obs = vec![0.0f32; o];
    let mut episode = 0u64;
    while a.phase() != Phase::Gating {
        if a.counters().steps > limit {
            return Err(LabError::Invalid(format!(
                "the session lifecycle did not reach gating within {limit} steps (phase {})",
                a.phase().name()
            )));
        }
        env.reset(
            Some(seed.wrapping_mul(41).wrapping_add(700_000 + episode)),
            &mut obs,
        );
        episode += 1;
        let mut d = a.reset(&obs, None)?;
        let mut t = 0;
        while !d.done && a.phase() != Phase::Gating {
            let out = env.step(d.action(), &mut obs)?;
            t += 1;
            d = a.step(&StepInput {
                obs: &obs,
                reward: out.reward as f32,
                terminated: out.terminated,
                truncated: out.truncated || t >= cap,
                difficulty: level,
                client_action: None,
            })?;
        }
    }
    Ok(a)
}

/// The L-layer as an agent component.
pub fn as_l_policy(p: &LPolicy) -> LPolicy {
    p.clone()
}

/// Boxed env helper used by the protocol runners.
pub fn make_env(config: &SweepConfig) -> Result<Box<dyn Env>, LabError> {
    Ok(rsca_envs::make(&config.env)?)
}
