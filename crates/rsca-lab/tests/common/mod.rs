//! A sweep small enough for a test: 1 seed, 3 levels, 80-step episodes, tiny pre-training.

use rsca_lab::SweepConfig;

pub fn tiny() -> SweepConfig {
    let mut c = SweepConfig::default().quick();
    c.seeds = 1;
    c.levels = Some(vec![9.8, 12.4, 15.0]);
    c.max_episode_steps = Some(80);
    c.pretrain.transitions = 1_500;
    c.pretrain.distill_steps = 150;
    c.pretrain.dagger_rounds = 0;
    c.agent.ensemble.max_epochs = 5;
    c
}
