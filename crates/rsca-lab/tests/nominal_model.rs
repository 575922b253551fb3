//! Pre-training's nominal model: a second fit that has seen the L-layer's own episodes, which
//! every agent measures the surprise against, while the paper's ensemble (the planner's, D's,
//! the one that learns online) stays the random-policy fit.

mod common;

use rsca_core::ensemble::{Ensemble, EnsembleScratch};
use rsca_core::policy::PolicyScratch;
use rsca_lab::pretrain::{self, Pretrained};

/// The median one-step surprise of `model` on `episodes` fresh nominal episodes of the L-layer.
fn median_surprise(pre: &Pretrained, model: &Ensemble, env_id: &str, episodes: u64) -> f64 {
    let mut env = rsca_envs::make(env_id).unwrap();
    let (o, ad) = (env.obs_dim(), env.action_space().dim());
    let (mut obs, mut a) = (vec![0.0f32; o], vec![0.0f32; ad]);
    let (mut ps, mut sc) = (PolicyScratch::new(), EnsembleScratch::new());
    let mut s = Vec::new();
    for e in 0..episodes {
        env.reset(Some(7_000 + e), &mut obs);
        for _ in 0..env.max_episode_steps() {
            pretrain::act(&pre.policy, &env.action_space(), &obs, &mut ps, &mut a);
            let prev = obs.clone();
            let out = env.step(&a, &mut obs).unwrap();
            let sig = model.signals(&obs, &a, 1, Some((&prev, &a, &obs)), &mut sc);
            s.push(sig.surprise.unwrap());
            if out.terminated || out.truncated {
                break;
            }
        }
    }
    s.sort_by(f64::total_cmp);
    s[s.len() / 2]
}

#[test]
fn every_agent_measures_the_surprise_against_the_nominal_model() {
    let c = common::tiny().resolved().unwrap();
    let pre = pretrain::pretrain(&c, 0).unwrap();
    assert_ne!(pre.ensemble, *pre.nominal, "two fits");
    assert_eq!(
        pre.ensemble.reference(),
        pre.nominal.reference(),
        "one reference: D's from the paper's ensemble, S's from the nominal model"
    );
    assert_eq!(
        pre.report.nominal_l_transitions,
        c.pretrain.calibration_steps
    );
    let env = pretrain::make_env(&c).unwrap();
    let a = pretrain::agent(c.agent.clone(), env.as_ref(), &pre).unwrap();
    assert_eq!(a.ensemble(), &pre.ensemble);
    assert_eq!(a.nominal_model(), Some(&*pre.nominal));
}

#[test]
fn the_nominal_model_knows_the_states_the_l_layer_visits() {
    // MountainCar: random play stays in the valley, the L-layer climbs the right hill every
    // episode. The random-policy fit is off there; the nominal model has seen it.
    let mut c = common::tiny();
    c.env = "MountainCar-v0".into();
    c.levels = None;
    c.max_episode_steps = None;
    let c = c.resolved().unwrap();
    let pre = pretrain::pretrain(&c, 0).unwrap();
    let paper = median_surprise(&pre, &pre.ensemble, &c.env, 5);
    let nominal = median_surprise(&pre, &pre.nominal, &c.env, 5);
    assert!(
        nominal < 0.5 * paper,
        "median one-step S on the L-layer's episodes: nominal model {nominal}, random-policy fit {paper}"
    );
}
