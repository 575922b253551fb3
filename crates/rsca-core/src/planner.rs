//! The H-layer: CEM planning through every ensemble member (paper Alg. 2, SPEC §4), and the
//! project's planner built on it.
//!
//! ```text
//! first call:  μ ← π_L(s) repeated over the horizon, Σ ← I
//! later calls: μ ← shift(μ_prev), Σ ← 0.9·Σ_prev + 0.1·I
//! for iter in 1..=I:
//!     sample N sequences A⁽ⁿ⁾ ~ N(μ, Σ) (clipped to the bounds)
//!     R⁽ⁿ⁾ = (1/K) Σ_k Σ_h r(s_h^k, a_h),   s_{h}^k = s_{h−1}^k + f_k(s_{h−1}^k, a_h)
//!     elites = top-E by R;  μ ← mean(elites), Σ ← diag var(elites)
//! return μ[0]
//! ```
//!
//! [project] Σ is diagonal with a standard-deviation floor of 0.05×(high−low) so repeated
//! refits cannot collapse it; a rollout stops accumulating reward after the planning
//! termination fires (the terminal step's reward counts). "Later calls" means the planner
//! also acted on the previous step of this episode; otherwise the warm start is stale and the
//! first-call initialisation is used.
//!
//! Discrete(n) actions use a **categorical CEM**: each horizon step has a distribution p_h over
//! the n actions. The analogues of Alg. 2's steps are: first call p_h = ½·onehot(π_L(s)) +
//! ½·uniform (broad around the L-layer's choice, like Σ = I); later calls p ← shift(p_prev)
//! mixed 0.9/0.1 with uniform; refit p_h = elite frequencies; a probability floor of
//! 0.05/n plays the std floor's role; the returned action is argmax p_0, ties broken toward
//! π_L(s)'s action, then the lowest index.
//!
//! **[project] The project planner** ([`CemConfig::default`]; [`CemConfig::paper`] is Alg. 2
//! exactly) adds, each a field of [`CemConfig`], so that a plan is never worse than its L-layer
//! where the model is right:
//! - *policy-prior trajectories* (`policy_prior` = P): row 0 is π_L run closed-loop through
//!   each member, `a_h^k = π_L(s_h^k)`; rows 1..P the same with exploration noise on the
//!   horizon's actions. Their returns are those of the closed-loop rollouts (computed once per
//!   plan: the start state and the model do not change between iterations); the sequence they
//!   stand for in the refit is member 0's actions. A cold start's μ is member 0's π_L rollout,
//!   not π_L(s) repeated (TD-MPC2 mixes policy trajectories into its samples the same way);
//! - a *tail* (`tail` = T): every rollout, sampled or prior, continues T steps past the
//!   horizon with π_L closed-loop, so that the return sees what happens after the horizon
//!   (a terminal value R_T(s_H) = Σ_{t<T} r(s_{H+t}, π_L(s_{H+t})) in every member);
//! - *kept elites* (`keep_elites`): iteration i > 1 keeps the E elites of iteration i − 1
//!   with their returns (rollouts are deterministic, so they are not re-evaluated) and samples
//!   only N − E; a plan that warm-starts re-evaluates the last plan's elites, shifted by one
//!   step, beside its fresh samples;
//! - the *best sequence's* first action (`act = "best"`) instead of μ[0]: with the prior row
//!   among the candidates, the chosen sequence's predicted return is never below the L-layer
//!   rollout's, and where nothing beats it the action is π_L(s) itself;
//! - an *anytime* budget (`max_iterations` > `iterations`): while the caller's budget allows
//!   (see [`Planner::plan_within`]), iterations continue up to `max_iterations`.

use std::ops::Range;

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ensemble::{Ensemble, EnsembleScratch};
use crate::spec::ActionSpace;
use crate::task::Task;

/// Which action a plan returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanAction {
    /// Alg. 2's: μ[0] (Box, clipped) or argmax p_0 (Discrete).
    Mean,
    /// [project] The first action of the highest-return sequence evaluated.
    Best,
}

/// CEM parameters. [`CemConfig::paper`] is Alg. 2 / App. C.4; [`CemConfig::default`] is the
/// project planner (the same N, E, I, H plus the policy prior, tail, kept elites and best
/// action of the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CemConfig {
    /// Samples per iteration N; 50.
    pub samples: usize,
    /// Elites E; 10.
    pub elites: usize,
    /// Iterations I; 3.
    pub iterations: usize,
    /// Horizon H; 10.
    pub horizon: usize,
    /// Initial Σ = init_var·I; 1.0.
    pub init_var: f32,
    /// Warm start Σ ← keep·Σ_prev + (1 − keep)·init_var·I; keep = 0.9.
    pub warm_keep: f32,
    /// [project] std floor as a fraction of (high − low); 0.05. For Discrete: probability floor
    /// `std_floor_frac / n`.
    pub std_floor_frac: f32,
    /// [project] Policy-prior rows P among the N samples (π_L closed-loop; row 0 exact, the
    /// others with noise); 0 = Alg. 2. Project default 4. Needs an L-layer that acts on model
    /// states (not `client`); without one the planner runs with P = 0 and no tail.
    pub policy_prior: usize,
    /// [project] Exploration noise of the prior rows 1..P: Box std as a fraction of
    /// (high − low), Discrete probability of a uniform random action; 0.1.
    pub prior_noise: f32,
    /// [project] Tail T: steps of π_L past the horizon in every rollout (a terminal value);
    /// 0 = Alg. 2. Project default 10.
    pub tail: usize,
    /// [project] Keep the elites across iterations and (shifted) across plans; false = Alg. 2.
    pub keep_elites: bool,
    /// [project] The action returned: `mean` (Alg. 2) or `best`.
    pub act: PlanAction,
    /// [project] Anytime: with a time budget, iterations continue up to this many while the
    /// budget allows; 0 (or ≤ `iterations`) = off, exactly `iterations`.
    pub max_iterations: usize,
}

impl Default for CemConfig {
    fn default() -> Self {
        CemConfig {
            policy_prior: 4,
            tail: 10,
            keep_elites: true,
            act: PlanAction::Best,
            ..CemConfig::paper()
        }
    }
}

impl CemConfig {
    /// Alg. 2 exactly (App. C.4's N = 50, E = 10, I = 3, H = 10, Σ = I, keep 0.9).
    pub fn paper() -> Self {
        CemConfig {
            samples: 50,
            elites: 10,
            iterations: 3,
            horizon: 10,
            init_var: 1.0,
            warm_keep: 0.9,
            std_floor_frac: 0.05,
            policy_prior: 0,
            prior_noise: 0.1,
            tail: 0,
            keep_elites: false,
            act: PlanAction::Mean,
            max_iterations: 0,
        }
    }

    /// Whether this is Alg. 2 with none of the project's additions.
    pub fn is_paper(&self) -> bool {
        self.policy_prior == 0
            && self.tail == 0
            && !self.keep_elites
            && self.act == PlanAction::Mean
            && self.max_iterations <= self.iterations
    }

    /// The most iterations one plan can run.
    pub fn iteration_cap(&self) -> usize {
        self.iterations.max(self.max_iterations)
    }
}

/// A CEM configuration that cannot work.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlannerError {
    /// N, E, I, H must be ≥ 1 and E ≤ N.
    #[error(
        "CEM needs samples >= elites >= 1, iterations >= 1, horizon >= 1 (got N={samples}, E={elites}, I={iterations}, H={horizon})"
    )]
    Sizes {
        /// N
        samples: usize,
        /// E
        elites: usize,
        /// I
        iterations: usize,
        /// H
        horizon: usize,
    },
    /// Variances and fractions must be finite and in range.
    #[error("CEM parameter {0} out of range")]
    Param(&'static str),
}

/// A planner's warm-start state: the sampling distribution of the last plan (Box: μ and
/// diagonal Σ, H × dim each; Discrete: p, H × n, and an unused Σ), whether it is valid, and
/// the elites carried to the next plan (`keep_elites`; E × H × action dim, shifted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WarmStart {
    /// Box μ or Discrete p.
    pub mean: Vec<f32>,
    /// Box Σ diagonal.
    pub var: Vec<f32>,
    /// Whether the next plan warm-starts from it.
    pub warm: bool,
    /// The carried elites' sequences (empty without `keep_elites`).
    pub carried: Vec<f32>,
}

impl CemConfig {
    /// Checks the parameters.
    pub fn validate(&self) -> Result<(), PlannerError> {
        if self.elites == 0
            || self.samples < self.elites
            || self.iterations == 0
            || self.horizon == 0
        {
            return Err(PlannerError::Sizes {
                samples: self.samples,
                elites: self.elites,
                iterations: self.iterations,
                horizon: self.horizon,
            });
        }
        if !(self.init_var > 0.0 && self.init_var.is_finite()) {
            return Err(PlannerError::Param("init_var"));
        }
        if !(0.0..=1.0).contains(&self.warm_keep) {
            return Err(PlannerError::Param("warm_keep"));
        }
        if !(0.0..1.0).contains(&self.std_floor_frac) {
            return Err(PlannerError::Param("std_floor_frac"));
        }
        // Sampled rows must remain beside the prior and the kept elites.
        let fixed = self.policy_prior + if self.keep_elites { self.elites } else { 0 };
        if fixed >= self.samples {
            return Err(PlannerError::Param(
                "policy_prior (+ elites when keep_elites) must be < samples",
            ));
        }
        if !(0.0..=1.0).contains(&self.prior_noise) {
            return Err(PlannerError::Param("prior_noise"));
        }
        if self.tail > 10_000 || self.max_iterations > 10_000 {
            return Err(PlannerError::Param(
                "tail and max_iterations must be <= 10000",
            ));
        }
        Ok(())
    }
}

/// A dynamics model the planner can roll sequences through: the ensemble, or the true
/// simulator (the oracle's model).
pub trait Model {
    /// Reusable buffers of this model.
    type Scratch: Default;
    /// Number of members K (rewards are averaged over them).
    fn members(&self) -> usize;
    /// State dimension.
    fn obs_dim(&self) -> usize;
    /// `s ← s + f_k(s, a)` for `n` states in place; learned rewards (if any) into `rewards`
    /// and learned termination probabilities (if any) into `terminal`. A model without a
    /// learned reward or termination leaves those slices as they are.
    #[allow(clippy::too_many_arguments)]
    fn advance(
        &self,
        k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut Self::Scratch,
        rewards: &mut [f32],
        terminal: &mut [f32],
    );
}

impl Model for Ensemble {
    type Scratch = EnsembleScratch;
    fn members(&self) -> usize {
        Ensemble::members(self)
    }
    fn obs_dim(&self) -> usize {
        Ensemble::obs_dim(self)
    }
    #[allow(clippy::too_many_arguments)]
    fn advance(
        &self,
        k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut EnsembleScratch,
        rewards: &mut [f32],
        terminal: &mut [f32],
    ) {
        Ensemble::advance(self, k, states, actions, n, scratch, rewards, terminal)
    }
}

/// π_L on many model states at once: what the policy prior and the tail call. `act_rows`
/// writes `n` actions (`ActionSpace::dim()` floats each) for the `n` states in `states`.
pub trait RowPolicy {
    /// π_L(s_i) for i < n.
    fn act_rows(&mut self, states: &[f32], n: usize, out: &mut [f32]);
}

impl<F: FnMut(&[f32], usize, &mut [f32])> RowPolicy for F {
    fn act_rows(&mut self, states: &[f32], n: usize, out: &mut [f32]) {
        self(states, n, out)
    }
}

/// What one plan did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOutcome {
    /// CEM iterations completed (< I when the caller's budget stopped it; up to
    /// `max_iterations` in anytime mode).
    pub iterations: usize,
    /// Best sequence return seen (mean over members).
    pub best_return: f32,
    /// The predicted return of the exact L-layer rollout (prior row 0), NaN without a prior.
    pub prior_return: f32,
    /// The returned action is the L-layer's own (prior row 0 was the best sequence).
    pub chose_prior: bool,
}

impl PlanOutcome {
    /// best − prior: what the plan expects to gain over the L-layer (NaN without a prior).
    pub fn advantage(&self) -> f32 {
        self.best_return - self.prior_return
    }
}

/// CEM state: the warm start and all buffers (allocated once at construction).
#[derive(Debug, Clone)]
pub struct Planner {
    config: CemConfig,
    action: ActionSpace,
    task: Task,
    obs_dim: usize,
    /// Box: μ (H × dim); Discrete: p (H × n).
    mean: Vec<f32>,
    /// Box: diagonal Σ (H × dim); unused for Discrete.
    var: Vec<f32>,
    warm: bool,
    /// N × H × action dim (as actions travel)
    seqs: Vec<f32>,
    returns: Vec<f32>,
    alive: Vec<bool>,
    states: Vec<f32>,
    step_actions: Vec<f32>,
    learned: Vec<f32>,
    /// The model's predicted termination probability per rollout (learned tasks; 0 else).
    learned_terminal: Vec<f32>,
    order: Vec<usize>,
    /// P × H × action dim: the prior rows' noise (Box: a standard normal draw; Discrete: a
    /// random action index, or −1 for π_L's own).
    prior_noise: Vec<f32>,
    /// E × H × action dim and E: the elites kept for the next iteration (and plan).
    kept: Vec<f32>,
    kept_returns: Vec<f32>,
    /// Elites carried from the last plan (0 or E).
    carried: usize,
}

impl Planner {
    /// A planner for this action space and task.
    pub fn new(
        config: CemConfig,
        action: ActionSpace,
        task: Task,
        obs_dim: usize,
    ) -> Result<Self, PlannerError> {
        config.validate()?;
        let (n, h, e) = (config.samples, config.horizon, config.elites);
        let ad = action.dim();
        let width = action.encoded_dim();
        Ok(Planner {
            mean: vec![0.0; h * width],
            var: vec![0.0; h * width],
            warm: false,
            seqs: vec![0.0; n * h * ad],
            returns: vec![0.0; n],
            alive: vec![true; n],
            states: vec![0.0; n * obs_dim],
            step_actions: vec![0.0; n * ad],
            learned: vec![0.0; n],
            learned_terminal: vec![0.0; n],
            order: (0..n).collect(),
            prior_noise: vec![0.0; config.policy_prior * h * ad],
            kept: vec![0.0; e * h * ad],
            kept_returns: vec![0.0; e],
            carried: 0,
            config,
            action,
            task,
            obs_dim,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &CemConfig {
        &self.config
    }

    /// Forgets the warm start (next call initialises from π_L, as Alg. 2's first step).
    pub fn reset(&mut self) {
        self.warm = false;
        self.carried = 0;
    }

    /// What the planner carries from one step to the next (Alg. 2's warm start), for a
    /// checkpoint.
    pub fn warm_start(&self) -> WarmStart {
        let width = self.config.horizon * self.action.dim();
        WarmStart {
            mean: self.mean.clone(),
            var: self.var.clone(),
            warm: self.warm,
            carried: self.kept[..self.carried * width].to_vec(),
        }
    }

    /// Restores a [`Planner::warm_start`] of a planner with the same configuration and spaces.
    pub fn set_warm_start(&mut self, w: WarmStart) -> Result<(), PlannerError> {
        let width = self.config.horizon * self.action.dim();
        let finite = w
            .mean
            .iter()
            .chain(&w.var)
            .chain(&w.carried)
            .all(|x| x.is_finite());
        let carried_ok = w.carried.is_empty()
            || (self.config.keep_elites && w.carried.len() == self.config.elites * width);
        if w.mean.len() != self.mean.len()
            || w.var.len() != self.var.len()
            || !finite
            || !carried_ok
        {
            return Err(PlannerError::Param("warm start (shape or values)"));
        }
        self.carried = w.carried.len() / width.max(1);
        self.kept[..w.carried.len()].copy_from_slice(&w.carried);
        self.mean = w.mean;
        self.var = w.var;
        self.warm = w.warm;
        Ok(())
    }

    /// Whether the next call will warm-start.
    pub fn is_warm(&self) -> bool {
        self.warm
    }

    /// Plans from `obs` and writes the first action into `out`. `l_action` is π_L(s), used to
    /// initialise μ on a cold start when there is no `policy`; `policy` (π_L on model states)
    /// enables the policy prior and the tail. Runs exactly `iterations` iterations.
    #[allow(clippy::too_many_arguments)]
    pub fn plan<M: Model>(
        &mut self,
        model: &M,
        scratch: &mut M::Scratch,
        obs: &[f32],
        l_action: &[f32],
        policy: Option<&mut dyn RowPolicy>,
        rng: &mut impl Rng,
        out: &mut [f32],
    ) -> PlanOutcome {
        let iters = self.config.iterations;
        self.plan_within(model, scratch, obs, l_action, policy, rng, out, &mut |it| {
            it < iters
        })
    }

    /// As [`Planner::plan`], but `keep_going(it)` is asked before every iteration `it` ≥ 1
    /// (0-based), up to [`CemConfig::iteration_cap`]; when it answers false the best plan so
    /// far is returned. The caller decides: `it < iterations` without a budget (the plan is
    /// deterministic), "the budget allows one more" with one (deadlines, DESIGN "hot path" 5;
    /// the anytime mode).
    #[allow(clippy::too_many_arguments)]
    pub fn plan_within<M: Model>(
        &mut self,
        model: &M,
        scratch: &mut M::Scratch,
        obs: &[f32],
        l_action: &[f32],
        mut policy: Option<&mut dyn RowPolicy>,
        rng: &mut impl Rng,
        out: &mut [f32],
        keep_going: &mut dyn FnMut(usize) -> bool,
    ) -> PlanOutcome {
        let (n, e) = (self.config.samples, self.config.elites);
        let prior_rows = if policy.is_some() {
            self.config.policy_prior
        } else {
            0
        };
        let tail = if policy.is_some() {
            self.config.tail
        } else {
            0
        };
        // The prior rows first: their rollouts fix the cold start's μ.
        let mut prior_return = f32::NAN;
        if prior_rows > 0 {
            self.draw_prior_noise(prior_rows, rng);
            self.rollout(model, scratch, obs, 0..prior_rows, true, tail, &mut policy);
            prior_return = self.returns[0];
        }
        self.init_distribution(l_action, prior_rows > 0);
        let keep = self.config.keep_elites;
        let mut best_return = f32::NEG_INFINITY;
        let mut iterations = 0;
        let mut prior_row = (prior_rows > 0).then_some(0usize);
        let mut chose_prior = false;
        for it in 0..self.config.iteration_cap() {
            if it > 0 && !keep_going(it) {
                break;
            }
            // Rows [0, fixed) already hold evaluated sequences: the prior (first iteration) or
            // the kept elites (later ones). Rows [fixed, fresh) are the last plan's elites, to
            // re-evaluate from this state; the rest are sampled.
            let (fixed, fresh) = if it == 0 {
                let c = if keep && self.warm { self.carried } else { 0 };
                self.place_carried(prior_rows, c);
                (prior_rows, prior_rows + c)
            } else if keep {
                self.place_kept();
                (e, e)
            } else {
                (0, 0)
            };
            self.sample(fresh..n, rng);
            self.rollout(model, scratch, obs, fixed..n, false, tail, &mut policy);
            best_return = best_return.max(self.refit());
            iterations += 1;
            chose_prior = prior_row.is_some() && prior_row == Some(self.order[0]);
            // Where prior row 0 sits in the next iteration: among the kept elites, or gone.
            prior_row = if keep {
                prior_row.and_then(|r| self.order[..e].iter().position(|&s| s == r))
            } else {
                None
            };
        }
        self.first_action(out, l_action);
        if keep {
            self.carry_elites();
        }
        self.warm = true;
        PlanOutcome {
            iterations,
            best_return,
            prior_return,
            chose_prior: chose_prior && self.config.act == PlanAction::Best,
        }
    }

    fn floor_var(&self, d: usize) -> f32 {
        let s = self.config.std_floor_frac * self.action.range(d);
        s * s
    }

    /// Alg. 2 step 1 (cold or warm start). With the prior, a cold start's μ (p) follows
    /// member 0's π_L rollout (row 0) instead of π_L(s) repeated.
    fn init_distribution(&mut self, l_action: &[f32], from_prior: bool) {
        let h = self.config.horizon;
        match &self.action {
            ActionSpace::Box { .. } => {
                let dim = self.action.dim();
                if !self.warm {
                    for t in 0..h {
                        let src = if from_prior {
                            &self.seqs[t * dim..(t + 1) * dim]
                        } else {
                            &l_action[..dim]
                        };
                        self.mean[t * dim..(t + 1) * dim].copy_from_slice(src);
                    }
                    self.var.fill(self.config.init_var);
                } else {
                    self.mean.copy_within(dim.., 0);
                    self.var.copy_within(dim.., 0);
                    let keep = self.config.warm_keep;
                    let add = (1.0 - keep) * self.config.init_var;
                    self.var.iter_mut().for_each(|v| *v = keep * *v + add);
                }
            }
            &ActionSpace::Discrete { n } => {
                let u = 1.0 / n as f32;
                if !self.warm {
                    for t in 0..h {
                        let a = if from_prior {
                            self.seqs[t]
                        } else {
                            l_action[0]
                        };
                        let a = (a.max(0.0) as usize).min(n - 1);
                        let p = &mut self.mean[t * n..(t + 1) * n];
                        p.fill(0.5 * u);
                        p[a] += 0.5;
                    }
                } else {
                    self.mean.copy_within(n.., 0);
                    let keep = self.config.warm_keep;
                    self.mean
                        .iter_mut()
                        .for_each(|p| *p = keep * *p + (1.0 - keep) * u);
                }
            }
        }
    }

    /// The prior rows' exploration noise for this plan (row 0 has none).
    fn draw_prior_noise(&mut self, rows: usize, rng: &mut impl Rng) {
        let (h, ad) = (self.config.horizon, self.action.dim());
        let w = h * ad;
        match &self.action {
            ActionSpace::Box { .. } => {
                self.prior_noise[..w].fill(0.0);
                for x in &mut self.prior_noise[w..rows * w] {
                    *x = StandardNormal.sample(rng);
                }
            }
            &ActionSpace::Discrete { n } => {
                self.prior_noise[..w].fill(-1.0);
                let eps = self.config.prior_noise;
                for x in &mut self.prior_noise[w..rows * w] {
                    let flip = rng.random::<f32>() < eps;
                    let a = rng.random_range(0..n);
                    *x = if flip { a as f32 } else { -1.0 };
                }
            }
        }
    }

    /// Rows [at, at + c) get the last plan's elites (already shifted by one step).
    fn place_carried(&mut self, at: usize, c: usize) {
        let w = self.config.horizon * self.action.dim();
        self.seqs[at * w..(at + c) * w].copy_from_slice(&self.kept[..c * w]);
    }

    /// Rows [0, E) get the elites of the last refit, with their returns.
    fn place_kept(&mut self) {
        let (w, e) = (self.config.horizon * self.action.dim(), self.config.elites);
        self.seqs[..e * w].copy_from_slice(&self.kept[..e * w]);
        self.returns[..e].copy_from_slice(&self.kept_returns[..e]);
    }

    /// The elites shifted by one step (drop the first action, repeat the last), for the next
    /// plan.
    fn carry_elites(&mut self) {
        let (h, ad, e) = (self.config.horizon, self.action.dim(), self.config.elites);
        let w = h * ad;
        for i in 0..e {
            let row = &mut self.kept[i * w..(i + 1) * w];
            row.copy_within(ad.., 0);
            if h > 1 {
                row.copy_within((h - 2) * ad..(h - 1) * ad, (h - 1) * ad);
            }
        }
        self.carried = e;
    }

    /// Alg. 2 step 2.1: sequences for `rows` from the current distribution.
    fn sample(&mut self, rows: Range<usize>, rng: &mut impl Rng) {
        let h = self.config.horizon;
        match &self.action {
            ActionSpace::Box { low, high } => {
                let dim = low.len();
                for s in rows {
                    for t in 0..h {
                        for d in 0..dim {
                            let e: f32 = StandardNormal.sample(rng);
                            let i = t * dim + d;
                            let a = self.mean[i] + self.var[i].sqrt() * e;
                            self.seqs[(s * h + t) * dim + d] = a.clamp(low[d], high[d]);
                        }
                    }
                }
            }
            &ActionSpace::Discrete { n: na } => {
                for s in rows {
                    for t in 0..h {
                        let p = &self.mean[t * na..(t + 1) * na];
                        let u: f32 = rng.random();
                        let mut acc = 0.0;
                        let mut a = na - 1;
                        for (j, &pj) in p.iter().enumerate() {
                            acc += pj;
                            if u < acc {
                                a = j;
                                break;
                            }
                        }
                        self.seqs[s * h + t] = a as f32;
                    }
                }
            }
        }
    }

    /// Alg. 2 step 2.2: the sequences of `rows` through every member, the reward averaged
    /// over members. `prior`: the rows are policy-prior rows (actions π_L(s_h^k) plus their
    /// noise; member 0's actions are written into the rows' sequences). After the horizon,
    /// `tail` more steps of π_L.
    #[allow(clippy::too_many_arguments)]
    fn rollout<M: Model>(
        &mut self,
        model: &M,
        scratch: &mut M::Scratch,
        obs: &[f32],
        rows: Range<usize>,
        prior: bool,
        tail: usize,
        policy: &mut Option<&mut dyn RowPolicy>,
    ) {
        let h = self.config.horizon;
        let (o, ad) = (self.obs_dim, self.action.dim());
        let (r0, r1) = (rows.start, rows.end);
        let n = r1 - r0;
        if n == 0 {
            return;
        }
        let kk = model.members();
        let inv_k = 1.0 / kk as f32;
        self.returns[rows.clone()].fill(0.0);
        for k in 0..kk {
            for s in rows.clone() {
                self.states[s * o..(s + 1) * o].copy_from_slice(obs);
            }
            self.alive[rows.clone()].fill(true);
            for t in 0..h + tail {
                let closed = prior || t >= h;
                if closed {
                    let Some(pol) = policy.as_mut() else {
                        break;
                    };
                    pol.act_rows(
                        &self.states[r0 * o..r1 * o],
                        n,
                        &mut self.step_actions[r0 * ad..r1 * ad],
                    );
                    if prior && t < h {
                        self.perturb_prior(rows.clone(), t);
                        if k == 0 {
                            for s in rows.clone() {
                                let dst = (s * h + t) * ad;
                                self.seqs[dst..dst + ad]
                                    .copy_from_slice(&self.step_actions[s * ad..(s + 1) * ad]);
                            }
                        }
                    }
                } else {
                    for s in rows.clone() {
                        let src = (s * h + t) * ad;
                        self.step_actions[s * ad..(s + 1) * ad]
                            .copy_from_slice(&self.seqs[src..src + ad]);
                    }
                }
                model.advance(
                    k,
                    &mut self.states[r0 * o..r1 * o],
                    &self.step_actions[r0 * ad..r1 * ad],
                    n,
                    scratch,
                    &mut self.learned[r0..r1],
                    &mut self.learned_terminal[r0..r1],
                );
                let mut any_alive = false;
                for s in rows.clone() {
                    if !self.alive[s] {
                        continue;
                    }
                    let (r, term) = self.task.reward(
                        &self.states[s * o..(s + 1) * o],
                        &self.step_actions[s * ad..(s + 1) * ad],
                        self.learned[s],
                    );
                    // A learned task ends where its termination head says so (p > 1/2).
                    let term = term || self.learned_terminal[s] > 0.5;
                    // A diverged model (NaN/∞) makes that sequence the worst, never the best.
                    let r = if r.is_finite() { r } else { -1e9 };
                    self.returns[s] += r * inv_k;
                    if term {
                        self.alive[s] = false;
                    } else {
                        any_alive = true;
                    }
                }
                // Once every rollout has ended the remaining steps earn nothing; the prior's
                // member-0 pass still writes its whole horizon (the sequence it stands for).
                let writing_prior = prior && k == 0 && t + 1 < h;
                if !any_alive && !writing_prior {
                    break;
                }
            }
        }
    }

    /// The prior rows' noise at horizon step `t` on their π_L actions.
    fn perturb_prior(&mut self, rows: Range<usize>, t: usize) {
        let (h, ad) = (self.config.horizon, self.action.dim());
        match &self.action {
            ActionSpace::Box { low, high } => {
                let frac = self.config.prior_noise;
                for s in rows {
                    for d in 0..ad {
                        let z = self.prior_noise[(s * h + t) * ad + d];
                        let a = &mut self.step_actions[s * ad + d];
                        *a = (*a + frac * (high[d] - low[d]) * z).clamp(low[d], high[d]);
                    }
                }
            }
            ActionSpace::Discrete { .. } => {
                for s in rows {
                    let z = self.prior_noise[s * h + t];
                    if z >= 0.0 {
                        self.step_actions[s] = z;
                    }
                }
            }
        }
    }

    /// Alg. 2 steps 2.3–2.4: top-E elites (ties by index), refit, floor. Returns the best
    /// return; with `keep_elites` the elites are saved for the next iteration.
    fn refit(&mut self) -> f32 {
        let (h, e) = (self.config.horizon, self.config.elites);
        let returns = &self.returns;
        self.order
            .sort_unstable_by(|&a, &b| returns[b].total_cmp(&returns[a]).then(a.cmp(&b)));
        let best = returns[self.order[0]];
        let elites = &self.order[..e];
        match &self.action {
            ActionSpace::Box { .. } => {
                let dim = self.action.dim();
                for i in 0..h * dim {
                    let (t, d) = (i / dim, i % dim);
                    let mut m = 0.0f32;
                    for &s in elites {
                        m += self.seqs[(s * h + t) * dim + d];
                    }
                    m /= e as f32;
                    let mut v = 0.0f32;
                    for &s in elites {
                        let x = self.seqs[(s * h + t) * dim + d] - m;
                        v += x * x;
                    }
                    v /= e as f32;
                    self.mean[i] = m;
                    self.var[i] = v.max(self.floor_var(d));
                }
            }
            &ActionSpace::Discrete { n } => {
                let floor = self.config.std_floor_frac / n as f32;
                for t in 0..h {
                    let p = &mut self.mean[t * n..(t + 1) * n];
                    p.fill(0.0);
                    for &s in elites {
                        let a = self.seqs[s * h + t] as usize;
                        p[a] += 1.0 / e as f32;
                    }
                    let mut sum = 0.0;
                    for x in p.iter_mut() {
                        *x = x.max(floor);
                        sum += *x;
                    }
                    p.iter_mut().for_each(|x| *x /= sum);
                }
            }
        }
        if self.config.keep_elites {
            let w = h * self.action.dim();
            for (i, &s) in self.order[..e].iter().enumerate() {
                self.kept[i * w..(i + 1) * w].copy_from_slice(&self.seqs[s * w..(s + 1) * w]);
                self.kept_returns[i] = self.returns[s];
            }
        }
        best
    }

    /// Alg. 2 step 3: μ[0] (Box, clipped) or argmax p_0 (Discrete, ties toward π_L(s)'s
    /// action, then the lowest index); with `act = "best"` the best sequence's first action.
    fn first_action(&self, out: &mut [f32], l_action: &[f32]) {
        let dim = self.action.dim();
        if self.config.act == PlanAction::Best {
            let b = self.order[0];
            let h = self.config.horizon;
            out[..dim].copy_from_slice(&self.seqs[b * h * dim..b * h * dim + dim]);
            self.action.clip(&mut out[..dim]);
            return;
        }
        match &self.action {
            ActionSpace::Box { .. } => {
                out[..dim].copy_from_slice(&self.mean[..dim]);
                self.action.clip(&mut out[..dim]);
            }
            &ActionSpace::Discrete { n } => {
                let p = &self.mean[..n];
                let la = (l_action[0].max(0.0) as usize).min(n - 1);
                let mut best = la;
                for j in 0..n {
                    if p[j] > p[best] {
                        best = j;
                    }
                }
                out[0] = best as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A one-member "model" whose state is the action sum: s ← s + a. With the Learned task and
    /// reward −(a − target)², CEM must find a ≈ target at every step.
    struct Toy {
        target: f32,
    }
    impl Model for Toy {
        type Scratch = ();
        fn members(&self) -> usize {
            1
        }
        fn obs_dim(&self) -> usize {
            1
        }
        fn advance(
            &self,
            _k: usize,
            states: &mut [f32],
            actions: &[f32],
            n: usize,
            _: &mut (),
            rewards: &mut [f32],
            _: &mut [f32],
        ) {
            for i in 0..n {
                states[i] += actions[i];
                rewards[i] = -(actions[i] - self.target).powi(2);
            }
        }
    }

    #[test]
    fn box_cem_finds_known_optimum() {
        let space = ActionSpace::uniform_box(-2.0, 2.0, 1);
        // A short horizon keeps the toy's selection pressure per step high enough for a few
        // iterations to converge.
        let cfg = CemConfig {
            iterations: 8,
            horizon: 2,
            ..CemConfig::default()
        };
        let mut p = Planner::new(cfg, space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut out = [0.0];
        let model = Toy { target: 1.3 };
        p.plan(&model, &mut (), &[0.0], &[0.0], None, &mut rng, &mut out);
        assert!((out[0] - 1.3).abs() < 0.1, "got {}", out[0]);
        // Warm start keeps it there.
        for _ in 0..5 {
            p.plan(&model, &mut (), &[0.0], &[0.0], None, &mut rng, &mut out);
        }
        assert!((out[0] - 1.3).abs() < 0.05, "got {}", out[0]);
    }

    /// Learned task, +1 per living step: the only information is the termination head, here
    /// "the state left [−1, 1]". The plan must keep the state inside for the whole horizon
    /// and avoid a first action that leaves it.
    #[test]
    fn a_learned_termination_ends_rollouts() {
        struct Fall;
        impl Model for Fall {
            type Scratch = ();
            fn members(&self) -> usize {
                1
            }
            fn obs_dim(&self) -> usize {
                1
            }
            fn advance(
                &self,
                _: usize,
                s: &mut [f32],
                a: &[f32],
                n: usize,
                _: &mut (),
                r: &mut [f32],
                terminal: &mut [f32],
            ) {
                for i in 0..n {
                    s[i] += a[i];
                    r[i] = 1.0;
                    terminal[i] = if s[i].abs() > 1.0 { 0.9 } else { 0.1 };
                }
            }
        }
        let space = ActionSpace::uniform_box(-0.5, 0.5, 1);
        let cfg = CemConfig {
            policy_prior: 0,
            tail: 0,
            horizon: 4,
            ..CemConfig::default()
        };
        let mut p = Planner::new(cfg, space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut out = [0.0];
        // From 0.9 every action above +0.1 ends the episode at once: π_L's +0.5 among them.
        let o = p.plan(&Fall, &mut (), &[0.9], &[0.5], None, &mut rng, &mut out);
        assert!(0.9 + out[0] <= 1.0, "the plan steps out: {}", out[0]);
        // Without the head every sequence would earn 4 and the first action would be CEM's
        // luck; with it only those that stay inside do.
        assert_eq!(
            o.best_return, 4.0,
            "a sequence that stays inside earns every step"
        );
    }

    #[test]
    fn discrete_cem_finds_known_optimum() {
        // Reward −(a − 2)² over Discrete(4): the optimum is action 2 even though π_L says 0.
        let space = ActionSpace::Discrete { n: 4 };
        let cfg = CemConfig {
            iterations: 5,
            horizon: 2,
            ..CemConfig::default()
        };
        let mut p = Planner::new(cfg, space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut out = [0.0];
        let model = Toy { target: 2.0 };
        p.plan(&model, &mut (), &[0.0], &[0.0], None, &mut rng, &mut out);
        assert_eq!(out[0], 2.0);
    }

    #[test]
    fn budget_stops_after_first_iteration() {
        let space = ActionSpace::uniform_box(-1.0, 1.0, 2);
        let mut p = Planner::new(CemConfig::default(), space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut out = [0.0; 2];
        struct Two;
        impl Model for Two {
            type Scratch = ();
            fn members(&self) -> usize {
                2
            }
            fn obs_dim(&self) -> usize {
                1
            }
            fn advance(
                &self,
                _: usize,
                _: &mut [f32],
                a: &[f32],
                n: usize,
                _: &mut (),
                r: &mut [f32],
                _: &mut [f32],
            ) {
                for i in 0..n {
                    r[i] = -a[2 * i].abs();
                }
            }
        }
        let o = p.plan_within(
            &Two,
            &mut (),
            &[0.0],
            &[0.5, 0.5],
            None,
            &mut rng,
            &mut out,
            &mut |_| false,
        );
        assert_eq!(o.iterations, 1);
        assert!(out.iter().all(|a| a.abs() <= 1.0));
    }

    #[test]
    fn std_floor_holds() {
        let space = ActionSpace::uniform_box(-2.0, 2.0, 1);
        let mut p = Planner::new(CemConfig::default(), space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut out = [0.0];
        for _ in 0..30 {
            p.plan(
                &Toy { target: 0.0 },
                &mut (),
                &[0.0],
                &[0.0],
                None,
                &mut rng,
                &mut out,
            );
        }
        let floor = (0.05f32 * 4.0).powi(2);
        assert!(p.var.iter().all(|&v| v >= floor * 0.999));
    }

    /// A double integrator x' = x + 0.1·v', v' = v + 0.1·a with reward −(x'² + 0.1·v'²),
    /// K identical members (the true model); counts every row it advances.
    struct Integrator {
        k: usize,
        rows: std::cell::Cell<usize>,
    }
    impl Model for Integrator {
        type Scratch = ();
        fn members(&self) -> usize {
            self.k
        }
        fn obs_dim(&self) -> usize {
            2
        }
        fn advance(
            &self,
            _: usize,
            s: &mut [f32],
            a: &[f32],
            n: usize,
            _: &mut (),
            r: &mut [f32],
            _: &mut [f32],
        ) {
            self.rows.set(self.rows.get() + n);
            for i in 0..n {
                let v = s[2 * i + 1] + 0.1 * a[i];
                let x = s[2 * i] + 0.1 * v;
                s[2 * i] = x;
                s[2 * i + 1] = v;
                r[i] = -(x * x + 0.1 * v * v);
            }
        }
    }

    /// π_L = clip(−0.8·x − 0.5·v): a stabilising but far from optimal PD controller.
    fn pd(states: &[f32], n: usize, out: &mut [f32]) {
        for i in 0..n {
            out[i] = (-0.8 * states[2 * i] - 0.5 * states[2 * i + 1]).clamp(-1.0, 1.0);
        }
    }

    /// The L-layer's closed-loop return from `s` over `steps`, by hand.
    fn pd_return(mut s: [f32; 2], steps: usize) -> f32 {
        let mut ret = 0.0;
        for _ in 0..steps {
            let mut a = [0.0];
            pd(&s, 1, &mut a);
            let v = s[1] + 0.1 * a[0];
            let x = s[0] + 0.1 * v;
            s = [x, v];
            ret += -(x * x + 0.1 * v * v);
        }
        ret
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        /// With the true model, the project planner's chosen sequence predicts at least the
        /// L-layer rollout's return (prior row 0 is a candidate and elites are kept), the
        /// prior's return is exactly π_L's closed-loop return over H + T steps, and when the
        /// L-layer's own sequence wins the action is π_L(s).
        #[test]
        fn the_plan_is_never_predicted_worse_than_the_l_layer(
            x in -3.0f32..3.0, v in -3.0f32..3.0, seed in 0u64..1000, warm_steps in 0usize..4,
        ) {
            let cfg = CemConfig::default();
            let space = ActionSpace::uniform_box(-1.0, 1.0, 1);
            let mut p = Planner::new(cfg.clone(), space, Task::Learned, 2).unwrap();
            let model = Integrator { k: 3, rows: Default::default() };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut s = [x, v];
            let mut out = [0.0];
            let mut pol = pd;
            // A few warm-started plans first: carried elites must not break the guarantee.
            for _ in 0..=warm_steps {
                let mut la = [0.0];
                pd(&s, 1, &mut la);
                let o = p.plan(&model, &mut (), &s, &la, Some(&mut pol), &mut rng, &mut out);
                let want = pd_return(s, cfg.horizon + cfg.tail);
                proptest::prop_assert!((o.prior_return - want).abs() <= 1e-4 * want.abs().max(1.0),
                    "prior {} hand {}", o.prior_return, want);
                proptest::prop_assert!(o.best_return >= o.prior_return,
                    "best {} < prior {}", o.best_return, o.prior_return);
                if o.chose_prior {
                    proptest::prop_assert_eq!(out[0], la[0]);
                }
                proptest::prop_assert_eq!(o.iterations, cfg.iterations);
                let mut st = s;
                let mut r = [0.0];
                model.advance(0, &mut st, &out, 1, &mut (), &mut r, &mut [0.0]);
                s = st;
            }
        }
    }

    #[test]
    fn the_paper_planner_is_alg2_and_has_no_prior() {
        let cfg = CemConfig::paper();
        assert!(cfg.is_paper());
        assert!(!CemConfig::default().is_paper());
        let space = ActionSpace::uniform_box(-1.0, 1.0, 1);
        let mut p = Planner::new(cfg, space, Task::Learned, 2).unwrap();
        let model = Integrator {
            k: 2,
            rows: Default::default(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut out = [0.0];
        let mut pol = pd;
        let o = p.plan(
            &model,
            &mut (),
            &[1.0, 0.0],
            &[0.0],
            Some(&mut pol),
            &mut rng,
            &mut out,
        );
        // N × H rows per member and iteration, nothing else (no prior, no tail).
        assert_eq!(model.rows.get(), 50 * 10 * 2 * 3);
        assert!(o.prior_return.is_nan());
        assert!(!o.chose_prior);
    }

    #[test]
    fn the_anytime_budget_stops_the_iterations_where_it_ends() {
        // A fake clock: every advanced row costs 1 unit; the budget allows exactly 5
        // iterations' rows (prior rows first, then N − E sampled rows per later iteration).
        let cfg = CemConfig {
            max_iterations: 20,
            tail: 0,
            ..CemConfig::default()
        };
        let (n, e, h, pp, k) = (cfg.samples, cfg.elites, cfg.horizon, cfg.policy_prior, 2);
        let first = (pp * h + (n - pp) * h) * k;
        let later = (n - e) * h * k;
        let budget = first + 4 * later;
        let space = ActionSpace::uniform_box(-1.0, 1.0, 1);
        let mut p = Planner::new(cfg, space, Task::Learned, 2).unwrap();
        let model = Integrator {
            k,
            rows: Default::default(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut out = [0.0];
        let mut pol = pd;
        let rows = &model.rows;
        // "One more iteration fits": the rows so far plus one later iteration's.
        let o = p.plan_within(
            &model,
            &mut (),
            &[1.0, 0.0],
            &[0.0],
            Some(&mut pol),
            &mut rng,
            &mut out,
            &mut |_| rows.get() + later <= budget,
        );
        assert_eq!(o.iterations, 5);
        assert_eq!(model.rows.get(), budget, "never past the budget");
        // The cap holds even with an endless budget; without a budget, exactly I.
        let o = p.plan_within(
            &model,
            &mut (),
            &[1.0, 0.0],
            &[0.0],
            Some(&mut pol),
            &mut rng,
            &mut out,
            &mut |_| true,
        );
        assert_eq!(o.iterations, 20);
        let o = p.plan(
            &model,
            &mut (),
            &[1.0, 0.0],
            &[0.0],
            Some(&mut pol),
            &mut rng,
            &mut out,
        );
        assert_eq!(o.iterations, 3);
    }

    #[test]
    fn discrete_ties_go_to_the_l_layers_action() {
        // Every sequence scores the same: p_0 stays ½·onehot(π_L) + ½·uniform refitted to
        // a split, and the Alg. 2 (mean) action must follow π_L = 1, not index 0.
        let space = ActionSpace::Discrete { n: 2 };
        let mut p = Planner::new(CemConfig::paper(), space, Task::Learned, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut out = [0.0];
        // A constant-reward model: every sequence ties.
        struct Flat;
        impl Model for Flat {
            type Scratch = ();
            fn members(&self) -> usize {
                1
            }
            fn obs_dim(&self) -> usize {
                1
            }
            fn advance(
                &self,
                _: usize,
                _: &mut [f32],
                _: &[f32],
                n: usize,
                _: &mut (),
                r: &mut [f32],
                _: &mut [f32],
            ) {
                r[..n].fill(1.0);
            }
        }
        p.plan(&Flat, &mut (), &[0.0], &[1.0], None, &mut rng, &mut out);
        let mean = &p.warm_start().mean;
        if mean[0] == mean[1] {
            assert_eq!(out[0], 1.0);
        } else {
            assert_eq!(out[0], if mean[1] > mean[0] { 1.0 } else { 0.0 });
        }
    }

    #[test]
    fn bad_configs() {
        let bad = |c: CemConfig| CemConfig::validate(&c).unwrap_err();
        assert!(matches!(
            bad(CemConfig {
                elites: 60,
                ..CemConfig::default()
            }),
            PlannerError::Sizes { .. }
        ));
        assert!(matches!(
            bad(CemConfig {
                horizon: 0,
                ..CemConfig::default()
            }),
            PlannerError::Sizes { .. }
        ));
    }
}
