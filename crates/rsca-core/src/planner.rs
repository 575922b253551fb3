//! The H-layer: CEM planning through every ensemble member (paper Alg. 2, SPEC §4).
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
//! 0.05/n plays the std floor's role; the returned action is argmax p_0 (ties → lowest index).

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::ensemble::{Ensemble, EnsembleScratch};
use crate::spec::ActionSpace;
use crate::task::Task;

/// CEM parameters; defaults are Alg. 2 / App. C.4.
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
}

impl Default for CemConfig {
    fn default() -> Self {
        CemConfig {
            samples: 50,
            elites: 10,
            iterations: 3,
            horizon: 10,
            init_var: 1.0,
            warm_keep: 0.9,
            std_floor_frac: 0.05,
        }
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
/// diagonal Σ, H × dim each; Discrete: p, H × n, and an unused Σ) and whether it is valid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WarmStart {
    /// Box μ or Discrete p.
    pub mean: Vec<f32>,
    /// Box Σ diagonal.
    pub var: Vec<f32>,
    /// Whether the next plan warm-starts from it.
    pub warm: bool,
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
        Ok(())
    }
}

/// A dynamics model the planner can roll sequences through: the ensemble, or (in tests) the
/// true simulator.
pub trait Model {
    /// Reusable buffers of this model.
    type Scratch: Default;
    /// Number of members K (rewards are averaged over them).
    fn members(&self) -> usize;
    /// State dimension.
    fn obs_dim(&self) -> usize;
    /// `s ← s + f_k(s, a)` for `n` states in place; learned rewards (if any) into `rewards`.
    fn advance(
        &self,
        k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut Self::Scratch,
        rewards: &mut [f32],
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
    fn advance(
        &self,
        k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut EnsembleScratch,
        rewards: &mut [f32],
    ) {
        Ensemble::advance(self, k, states, actions, n, scratch, rewards)
    }
}

/// What one plan did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOutcome {
    /// CEM iterations completed (< I when the caller's budget stopped it).
    pub iterations: usize,
    /// Best sequence return seen (mean over members).
    pub best_return: f32,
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
    order: Vec<usize>,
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
        let (n, h) = (config.samples, config.horizon);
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
            order: (0..n).collect(),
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
    }

    /// What the planner carries from one step to the next (Alg. 2's warm start), for a
    /// checkpoint.
    pub fn warm_start(&self) -> WarmStart {
        WarmStart {
            mean: self.mean.clone(),
            var: self.var.clone(),
            warm: self.warm,
        }
    }

    /// Restores a [`Planner::warm_start`] of a planner with the same configuration and spaces.
    pub fn set_warm_start(&mut self, w: WarmStart) -> Result<(), PlannerError> {
        let finite = w.mean.iter().chain(&w.var).all(|x| x.is_finite());
        if w.mean.len() != self.mean.len() || w.var.len() != self.var.len() || !finite {
            return Err(PlannerError::Param("warm start (shape or values)"));
        }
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
    /// initialise μ on a cold start. Runs all I iterations.
    pub fn plan<M: Model>(
        &mut self,
        model: &M,
        scratch: &mut M::Scratch,
        obs: &[f32],
        l_action: &[f32],
        rng: &mut impl Rng,
        out: &mut [f32],
    ) -> PlanOutcome {
        self.plan_within(model, scratch, obs, l_action, rng, out, &mut || true)
    }

    /// As [`Planner::plan`], but `keep_going()` is asked after each completed iteration; when
    /// it answers false the best plan so far is returned (deadlines: DESIGN "hot path" 5).
    #[allow(clippy::too_many_arguments)]
    pub fn plan_within<M: Model>(
        &mut self,
        model: &M,
        scratch: &mut M::Scratch,
        obs: &[f32],
        l_action: &[f32],
        rng: &mut impl Rng,
        out: &mut [f32],
        keep_going: &mut dyn FnMut() -> bool,
    ) -> PlanOutcome {
        self.init_distribution(l_action);
        let mut best_return = f32::NEG_INFINITY;
        let mut iterations = 0;
        for it in 0..self.config.iterations {
            if it > 0 && !keep_going() {
                break;
            }
            self.sample(rng);
            self.evaluate(model, scratch, obs);
            best_return = best_return.max(self.refit());
            iterations += 1;
        }
        self.first_action(out);
        self.warm = true;
        PlanOutcome {
            iterations,
            best_return,
        }
    }

    fn floor_var(&self, d: usize) -> f32 {
        let s = self.config.std_floor_frac * self.action.range(d);
        s * s
    }

    /// Alg. 2 step 1 (cold or warm start).
    fn init_distribution(&mut self, l_action: &[f32]) {
        let h = self.config.horizon;
        match &self.action {
            ActionSpace::Box { .. } => {
                let dim = self.action.dim();
                if !self.warm {
                    for t in 0..h {
                        self.mean[t * dim..(t + 1) * dim].copy_from_slice(&l_action[..dim]);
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
                    let a = (l_action[0].max(0.0) as usize).min(n - 1);
                    for t in 0..h {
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

    /// Alg. 2 step 2.1: N sequences from the current distribution.
    fn sample(&mut self, rng: &mut impl Rng) {
        let (n, h) = (self.config.samples, self.config.horizon);
        match &self.action {
            ActionSpace::Box { low, high } => {
                let dim = low.len();
                for s in 0..n {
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
                for s in 0..n {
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

    /// Alg. 2 step 2.2: every sequence through every member, reward averaged over members.
    fn evaluate<M: Model>(&mut self, model: &M, scratch: &mut M::Scratch, obs: &[f32]) {
        let (n, h) = (self.config.samples, self.config.horizon);
        let (o, ad) = (self.obs_dim, self.action.dim());
        let kk = model.members();
        let inv_k = 1.0 / kk as f32;
        self.returns.fill(0.0);
        for k in 0..kk {
            for s in 0..n {
                self.states[s * o..(s + 1) * o].copy_from_slice(obs);
            }
            self.alive.fill(true);
            for t in 0..h {
                for s in 0..n {
                    let src = (s * h + t) * ad;
                    self.step_actions[s * ad..(s + 1) * ad]
                        .copy_from_slice(&self.seqs[src..src + ad]);
                }
                model.advance(
                    k,
                    &mut self.states,
                    &self.step_actions,
                    n,
                    scratch,
                    &mut self.learned,
                );
                for s in 0..n {
                    if !self.alive[s] {
                        continue;
                    }
                    let (r, term) = self.task.reward(
                        &self.states[s * o..(s + 1) * o],
                        &self.step_actions[s * ad..(s + 1) * ad],
                        self.learned[s],
                    );
                    // A diverged model (NaN/∞) makes that sequence the worst, never the best.
                    let r = if r.is_finite() { r } else { -1e9 };
                    self.returns[s] += r * inv_k;
                    if term {
                        self.alive[s] = false;
                    }
                }
            }
        }
    }

    /// Alg. 2 steps 2.3–2.4: top-E elites (ties by index), refit, floor. Returns the best return.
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
        best
    }

    /// Alg. 2 step 3: μ[0] (Box, clipped) or argmax p_0 (Discrete).
    fn first_action(&self, out: &mut [f32]) {
        match &self.action {
            ActionSpace::Box { .. } => {
                let dim = self.action.dim();
                out[..dim].copy_from_slice(&self.mean[..dim]);
                self.action.clip(&mut out[..dim]);
            }
            &ActionSpace::Discrete { n } => {
                let p = &self.mean[..n];
                let mut best = 0;
                for j in 1..n {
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
        p.plan(&model, &mut (), &[0.0], &[0.0], &mut rng, &mut out);
        assert!((out[0] - 1.3).abs() < 0.1, "got {}", out[0]);
        // Warm start keeps it there.
        for _ in 0..5 {
            p.plan(&model, &mut (), &[0.0], &[0.0], &mut rng, &mut out);
        }
        assert!((out[0] - 1.3).abs() < 0.05, "got {}", out[0]);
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
        p.plan(&model, &mut (), &[0.0], &[0.0], &mut rng, &mut out);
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
            &mut rng,
            &mut out,
            &mut || false,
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
                &mut rng,
                &mut out,
            );
        }
        let floor = (0.05f32 * 4.0).powi(2);
        assert!(p.var.iter().all(|&v| v >= floor * 0.999));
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
