//! The L-layer distilled from the H-layer with DAgger rounds (SPEC §5 [project]): one
//! implementation for the lab's pre-training (`rsca_lab::pretrain`, which drives its own
//! environment) and for an agent that learns its L-layer while a simulator it does not own
//! steps it (the daemon's `l_layer = "distill"`).
//!
//! Round 0: CEM acts and every state it visits is labelled with CEM's action. Rounds
//! 1..=`dagger_rounds`: the L-layer distilled so far acts, and CEM, planning from the same
//! state with the L-layer's action as its warm start, labels the state (DAgger: the labels come
//! from the states the student visits, not only the teacher's). After each round an MLP is
//! distilled from *all* pairs so far with the loss `imitation + λ·H(π_L)` (Eq. 5, App. C.7;
//! [`crate::policy::distill`]); the last round's MLP is the L-layer.
//!
//! [`Dagger`] is the bookkeeping only: it never steps an environment, never plans and never
//! trains by itself. Its owner asks it for the L-layer's guess ([`Dagger::guess`]), plans,
//! hands it the label ([`Dagger::record`]) and applies [`Dagger::cem_acts`]'s choice; when a
//! round is full it runs [`Dagger::job`] (inline, or on another thread) and installs the result
//! ([`Dagger::install`]). Everything is deterministic for the seed and the caller's random
//! stream.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::policy::{self, DistillConfig, MlpPolicy, PolicyError, PolicyScratch};
use crate::spec::ActionSpace;

/// How much distillation, and how it trains.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaggerConfig {
    /// [project] (state, CEM action) pairs recorded per round; 3,000.
    pub distill_steps: usize,
    /// [project] DAgger rounds after round 0 (in which CEM acts); 2.
    pub dagger_rounds: usize,
    /// The MLP and its training (SPEC §5: λ = 0.01, Adam 3e-4, batch 64).
    pub distill: DistillConfig,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        DaggerConfig {
            distill_steps: 3_000,
            dagger_rounds: 2,
            distill: DistillConfig::default(),
        }
    }
}

/// A uniformly random action (round 0's L-layer guess, and a warm-up without a client action).
pub fn random_action(space: &ActionSpace, rng: &mut impl Rng, out: &mut [f32]) {
    match space {
        ActionSpace::Discrete { n } => out[0] = rng.random_range(0..*n) as f32,
        ActionSpace::Box { low, high } => {
            for ((o, &l), &h) in out.iter_mut().zip(low).zip(high) {
                *o = rng.random_range(l..=h);
            }
        }
    }
}

/// The state of a distillation: the rounds so far, their pairs, the L-layer of the last
/// finished round. Serialisable, so a checkpoint taken mid-distillation resumes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Dagger {
    config: DaggerConfig,
    obs_dim: usize,
    action: ActionSpace,
    seed: u64,
    /// The round being collected (or waiting for its fit); `dagger_rounds + 1` when done.
    round: usize,
    /// Pairs recorded in this round.
    steps: usize,
    /// Every round's states, row-major `[pairs × obs_dim]`.
    obs: Vec<f32>,
    /// Every round's CEM labels, `[pairs × action dim]`.
    labels: Vec<f32>,
    /// The L-layer of the last finished round.
    current: Option<MlpPolicy>,
    /// This round's fit was handed to another thread and has not come back. Not saved: a
    /// restored distillation hands the fit out again.
    #[serde(skip)]
    handed_out: bool,
}

/// One round's fit, detached from its [`Dagger`] so that it can run anywhere.
#[derive(Debug, Clone)]
pub struct DistillJob {
    obs: Vec<f32>,
    labels: Vec<f32>,
    obs_dim: usize,
    action: ActionSpace,
    config: DistillConfig,
    seed: u64,
    /// The round it finishes.
    pub round: usize,
}

impl DistillJob {
    /// Distils the round's MLP ([`policy::distill`], seed = the distillation's seed + round).
    pub fn run(&self) -> Result<MlpPolicy, PolicyError> {
        self.run_until(&|| false)
    }

    /// [`DistillJob::run`] that gives up with [`PolicyError::Cancelled`] once `stop()` holds.
    pub fn run_until(&self, stop: &dyn Fn() -> bool) -> Result<MlpPolicy, PolicyError> {
        policy::distill_until(
            &self.obs,
            &self.labels,
            self.obs_dim,
            &self.action,
            &self.config,
            self.seed,
            stop,
        )
    }

    /// (state, label) pairs it trains on.
    pub fn pairs(&self) -> usize {
        self.obs.len() / self.obs_dim.max(1)
    }
}

impl Dagger {
    /// A distillation that has recorded nothing. Reserves room for every round's pairs, so
    /// that [`Dagger::record`] never allocates.
    pub fn new(
        config: DaggerConfig,
        obs_dim: usize,
        action: ActionSpace,
        seed: u64,
    ) -> Result<Dagger, PolicyError> {
        check(&config)?;
        if obs_dim == 0 {
            return Err(PolicyError::Data("observation dimension 0".into()));
        }
        let pairs = config
            .distill_steps
            .checked_mul(config.dagger_rounds + 1)
            .ok_or(PolicyError::Param("distill_steps x dagger_rounds"))?;
        let ad = action.dim();
        Ok(Dagger {
            obs: Vec::with_capacity(pairs.saturating_mul(obs_dim)),
            labels: Vec::with_capacity(pairs.saturating_mul(ad)),
            config,
            obs_dim,
            action,
            seed,
            round: 0,
            steps: 0,
            current: None,
            handed_out: false,
        })
    }

    /// Checks a restored distillation against the spaces it must serve, and re-reserves its
    /// buffers (a deserialised `Vec` has only the capacity of its contents).
    pub fn check_restored(
        &mut self,
        obs_dim: usize,
        action: &ActionSpace,
    ) -> Result<(), PolicyError> {
        check(&self.config)?;
        let (o, ad) = (self.obs_dim, self.action.dim());
        let max_pairs = self
            .config
            .distill_steps
            .checked_mul(self.config.dagger_rounds.saturating_add(1))
            .ok_or(PolicyError::Param("distill_steps x dagger_rounds"))?;
        let pairs = self.obs.len() / o.max(1);
        let shaped = o == obs_dim
            && &self.action == action
            && self.obs.len() == pairs * o
            && self.labels.len() == pairs * ad
            && pairs <= max_pairs
            && self.round <= self.config.dagger_rounds.saturating_add(1)
            && self.steps <= self.config.distill_steps
            && self
                .current
                .as_ref()
                .is_none_or(|p| p.action_space() == action)
            && (self.round == 0) == self.current.is_none();
        if !shaped {
            return Err(PolicyError::Data(
                "distillation state differs in shape from its session".into(),
            ));
        }
        // Shapes checked above: pairs <= max_pairs, so neither difference underflows.
        self.obs
            .reserve_exact(max_pairs.saturating_mul(o) - self.obs.len());
        self.labels
            .reserve_exact(max_pairs.saturating_mul(ad) - self.labels.len());
        self.handed_out = false;
        Ok(())
    }

    /// The configuration.
    pub fn config(&self) -> &DaggerConfig {
        &self.config
    }

    /// The round being collected (0 = CEM acts).
    pub fn round(&self) -> usize {
        self.round
    }

    /// Pairs recorded in every round so far.
    pub fn pairs(&self) -> usize {
        self.obs.len() / self.obs_dim
    }

    /// Every round has been distilled: [`Dagger::policy`] is the L-layer.
    pub fn is_done(&self) -> bool {
        self.round > self.config.dagger_rounds
    }

    /// This round holds its `distill_steps` pairs and waits for its fit.
    pub fn round_full(&self) -> bool {
        !self.is_done() && self.steps >= self.config.distill_steps
    }

    /// This round's fit is due and nobody runs it yet.
    pub fn fit_due(&self) -> bool {
        self.round_full() && !self.handed_out
    }

    /// CEM's action is the one applied (round 0); later rounds apply the L-layer's guess.
    pub fn cem_acts(&self) -> bool {
        self.current.is_none()
    }

    /// The L-layer of the last finished round (the final one once [`Dagger::is_done`]).
    pub fn policy(&self) -> Option<&MlpPolicy> {
        self.current.as_ref()
    }

    /// The L-layer's action for `obs`: the last round's MLP, or (round 0) a uniformly random
    /// action drawn from `rng`. CEM plans from it.
    pub fn guess(
        &self,
        obs: &[f32],
        scratch: &mut PolicyScratch,
        rng: &mut impl Rng,
        out: &mut [f32],
    ) {
        match &self.current {
            Some(p) => p.act(obs, scratch, out),
            None => random_action(&self.action, rng, out),
        }
    }

    /// Records CEM's `label` for `obs`; ignored once the round is full or the distillation is
    /// done. Never allocates (see [`Dagger::new`]).
    pub fn record(&mut self, obs: &[f32], label: &[f32]) {
        if self.is_done() || self.round_full() {
            return;
        }
        self.obs.extend_from_slice(&obs[..self.obs_dim]);
        self.labels.extend_from_slice(&label[..self.action.dim()]);
        self.steps += 1;
    }

    /// The fit of the full round (a copy of every round's pairs), marked as handed out.
    pub fn job(&mut self) -> DistillJob {
        self.handed_out = true;
        DistillJob {
            obs: self.obs.clone(),
            labels: self.labels.clone(),
            obs_dim: self.obs_dim,
            action: self.action.clone(),
            config: self.config.distill.clone(),
            seed: self.seed.wrapping_add(self.round as u64),
            round: self.round,
        }
    }

    /// The fit handed out by [`Dagger::job`] will not come back (a full queue, a failure):
    /// the next [`Dagger::fit_due`] asks for it again.
    pub fn job_dropped(&mut self) {
        self.handed_out = false;
    }

    /// Installs the fit of round `round` and starts the next round. Refused if the round is
    /// not full, `round` is another round's, or the policy serves another action space.
    pub fn install(&mut self, round: usize, policy: MlpPolicy) -> Result<(), PolicyError> {
        if !self.round_full() || round != self.round {
            return Err(PolicyError::Data(format!(
                "a fit of round {round} does not finish round {} ({} of {} pairs)",
                self.round, self.steps, self.config.distill_steps
            )));
        }
        if policy.action_space() != &self.action {
            return Err(PolicyError::Data(
                "distilled policy has another action space".into(),
            ));
        }
        self.current = Some(policy);
        self.round += 1;
        self.steps = 0;
        self.handed_out = false;
        Ok(())
    }
}

fn check(config: &DaggerConfig) -> Result<(), PolicyError> {
    let d = &config.distill;
    if config.distill_steps == 0 {
        return Err(PolicyError::Param("distill_steps"));
    }
    if d.batch_size == 0 || d.epochs == 0 {
        return Err(PolicyError::Param("batch_size/epochs"));
    }
    if !(d.lr > 0.0 && d.entropy_penalty >= 0.0) {
        return Err(PolicyError::Param("lr/entropy_penalty"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn rounds_collect_fit_and_hand_over_to_the_student() {
        let cfg = DaggerConfig {
            distill_steps: 200,
            dagger_rounds: 1,
            distill: DistillConfig {
                epochs: 5,
                ..DistillConfig::default()
            },
        };
        let space = ActionSpace::Discrete { n: 2 };
        let mut d = Dagger::new(cfg, 2, space.clone(), 3).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut s = PolicyScratch::new();
        let teacher = |x: &[f32]| if x[0] > 0.0 { 1.0 } else { 0.0 };
        let mut rounds = 0;
        while !d.is_done() {
            assert_eq!(d.cem_acts(), d.round() == 0);
            while !d.round_full() {
                let x = [rng.random_range(-1.0..1.0f32), rng.random_range(-1.0..1.0)];
                let mut g = [0.0];
                d.guess(&x, &mut s, &mut rng, &mut g);
                d.record(&x, &[teacher(&x)]);
            }
            assert!(d.fit_due());
            let job = d.job();
            assert!(!d.fit_due());
            assert_eq!(job.pairs(), 200 * (rounds + 1));
            let p = job.run().unwrap();
            assert!(d.install(job.round + 1, p.clone()).is_err());
            d.install(job.round, p).unwrap();
            rounds += 1;
        }
        assert_eq!(rounds, 2);
        let p = d.policy().unwrap();
        let mut out = [0.0];
        p.act(&[0.8, 0.0], &mut s, &mut out);
        assert_eq!(out[0], 1.0);
        // Restored state round-trips and keeps its shape checks.
        let mut back: Dagger = serde_json::from_str(&serde_json::to_string(&d).unwrap()).unwrap();
        back.check_restored(2, &space).unwrap();
        assert_eq!(back, d);
        assert!(back.check_restored(3, &space).is_err());
        assert!(job_cancel_is_typed());
    }

    fn job_cancel_is_typed() -> bool {
        let space = ActionSpace::Discrete { n: 2 };
        let mut d = Dagger::new(
            DaggerConfig {
                distill_steps: 4,
                ..DaggerConfig::default()
            },
            1,
            space,
            0,
        )
        .unwrap();
        for i in 0..4 {
            d.record(&[i as f32], &[(i % 2) as f32]);
        }
        matches!(d.job().run_until(&|| true), Err(PolicyError::Cancelled))
    }

    #[test]
    fn bad_configs_are_typed() {
        let space = ActionSpace::Discrete { n: 2 };
        let zero = DaggerConfig {
            distill_steps: 0,
            ..DaggerConfig::default()
        };
        assert!(matches!(
            Dagger::new(zero, 4, space.clone(), 0),
            Err(PolicyError::Param("distill_steps"))
        ));
        assert!(Dagger::new(DaggerConfig::default(), 0, space, 0).is_err());
    }
}
