//! The dynamics ensemble: K MLPs `f_k(s, a) → Δs` (paper §3.3, App. C.4, C.7) and the
//! uncertainty they measure.
//!
//! ```text
//! U_ens(s, a) = ‖Var_k[f_k(s, a)]‖₂                (Eq. 6: element-wise variance across members,
//!                                                    then the Euclidean norm of that vector)
//! U(s)        = (1/M) Σ_i U_ens(s, a_i)            (§3.3, candidates a_i from π_L)
//! ```
//!
//! [project] Inputs `(s, enc(a))` and targets `Δs` are standardised with mean/std fixed at the
//! end of pre-training ([`Ensemble::fit`]); U is computed in the standardised target space so
//! the paper's absolute τ = 0.5 means the same in every environment (SPEC §3). `Var_k` is the
//! population variance (divide by K). Training (App. C.5/C.7): Adam lr 3e-4, batch 64, L2 weight
//! decay 1e-4, Gaussian input noise σ = 0.01 on standardised inputs, MSE on standardised Δs;
//! member k has its own seed and its own minibatch order. Pre-training stops early on a 10%
//! validation split; online updates train one epoch on the most recent 1,000 transitions with
//! lr_t = lr_0·0.99^(t/100).

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::nn::{self, Adam, AdamConfig, Gradients, Mlp, Scratch, Tape};
use crate::replay::Replay;
use crate::spec::ActionSpace;
use crate::uncertainty::{self, Reference};

/// Where U is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UncertaintySpace {
    /// [project, default] variances of standardised Δs predictions.
    Standardized,
    /// variances in the environment's own units (scale-dependent, as the paper literally has it).
    Raw,
}

/// Ensemble hyper-parameters; defaults are SPEC.md §1 and §5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnsembleConfig {
    /// Number of members K; 5.
    pub members: usize,
    /// Hidden layer widths; [64, 64] ReLU.
    pub hidden: Vec<usize>,
    /// Adam learning rate lr_0; 3e-4.
    pub lr: f32,
    /// Minibatch size; 64.
    pub batch_size: usize,
    /// L2 weight decay (PyTorch Adam `weight_decay`); 1e-4.
    pub weight_decay: f32,
    /// Std of Gaussian noise on standardised inputs during training; 0.01.
    pub input_noise: f32,
    /// Pre-training epoch limit; 100.
    pub max_epochs: usize,
    /// Fraction held out for early stopping; 0.1.
    pub val_fraction: f64,
    /// [project] Epochs without validation improvement before stopping; 5.
    pub patience: usize,
    /// Online update window: most recent transitions; 1,000.
    pub online_window: usize,
    /// Epochs per online update; 1.
    pub online_epochs: usize,
    /// Online lr decay factor per `lr_decay_every` steps; 0.99.
    pub lr_decay: f64,
    /// Steps per decay factor; 100 (lr_t = lr_0·0.99^(t/100)).
    pub lr_decay_every: f64,
    /// Space in which U is measured; standardized.
    pub uncertainty_space: UncertaintySpace,
    /// [project, beyond the paper] Lag-Aware Replay (App. C.2): online minibatches drawn with
    /// probability ∝ the transitions' weights instead of uniformly; false.
    pub lag_aware_replay: bool,
    /// Base seed: member k is initialised and shuffled from seed `seed + k` (App. C.7: 0..K−1).
    pub seed: u64,
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        EnsembleConfig {
            members: 5,
            hidden: vec![64, 64],
            lr: 3e-4,
            batch_size: 64,
            weight_decay: 1e-4,
            input_noise: 0.01,
            max_epochs: 100,
            val_fraction: 0.1,
            patience: 5,
            online_window: 1000,
            online_epochs: 1,
            lr_decay: 0.99,
            lr_decay_every: 100.0,
            uncertainty_space: UncertaintySpace::Standardized,
            lag_aware_replay: false,
            seed: 0,
        }
    }
}

/// A configuration or data problem of the ensemble.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EnsembleError {
    /// K must be at least 1.
    #[error("ensemble needs at least 1 member (K = 0)")]
    NoMembers,
    /// Hidden widths must be non-zero.
    #[error("ensemble hidden layer widths must be >= 1, got {0:?}")]
    Hidden(Vec<usize>),
    /// Learning rate, weight decay, noise and the validation fraction must be sensible.
    #[error("ensemble hyper-parameter {name} = {value} is out of range")]
    Param {
        /// parameter name
        name: &'static str,
        /// offending value
        value: f64,
    },
    /// Not enough data to split into training and validation sets.
    #[error("ensemble fit needs at least {needed} transitions, got {got}")]
    TooLittleData {
        /// required
        needed: usize,
        /// given
        got: usize,
    },
    /// The data's dimensions don't match the ensemble's.
    #[error("replay has obs_dim {got_obs}/act_dim {got_act}, ensemble expects {obs}/{act}")]
    Dims {
        /// replay obs dim
        got_obs: usize,
        /// replay action dim
        got_act: usize,
        /// expected obs dim
        obs: usize,
        /// expected action dim
        act: usize,
    },
    /// The observation dimension must be at least 1.
    #[error("observation dimension must be >= 1")]
    ObsDim,
    /// The action space is malformed.
    #[error(transparent)]
    Space(#[from] crate::spec::SpaceError),
    /// The caller's stop condition held before training finished; the partly trained
    /// ensemble must be discarded.
    #[error("training stopped before it finished")]
    Cancelled,
    /// A nominal reference of the wrong shape (one residual variance per Δs dimension, > 0;
    /// as many samples of each signal as transitions, at least one).
    #[error("nominal reference does not fit this ensemble")]
    Reference,
}

impl EnsembleConfig {
    /// Checks the hyper-parameters.
    pub fn validate(&self) -> Result<(), EnsembleError> {
        if self.members == 0 {
            return Err(EnsembleError::NoMembers);
        }
        if self.hidden.contains(&0) {
            return Err(EnsembleError::Hidden(self.hidden.clone()));
        }
        let checks: [(&'static str, f64, bool); 7] = [
            ("lr", self.lr as f64, self.lr > 0.0 && self.lr.is_finite()),
            ("batch_size", self.batch_size as f64, self.batch_size >= 1),
            (
                "weight_decay",
                self.weight_decay as f64,
                self.weight_decay >= 0.0 && self.weight_decay.is_finite(),
            ),
            (
                "input_noise",
                self.input_noise as f64,
                self.input_noise >= 0.0 && self.input_noise.is_finite(),
            ),
            (
                "val_fraction",
                self.val_fraction,
                self.val_fraction > 0.0 && self.val_fraction < 1.0,
            ),
            (
                "lr_decay",
                self.lr_decay,
                self.lr_decay > 0.0 && self.lr_decay <= 1.0,
            ),
            (
                "lr_decay_every",
                self.lr_decay_every,
                self.lr_decay_every > 0.0 && self.lr_decay_every.is_finite(),
            ),
        ];
        for (name, value, ok) in checks {
            if !ok {
                return Err(EnsembleError::Param { name, value });
            }
        }
        Ok(())
    }
}

/// [project] Outputs a learned-reward ensemble adds after Δs: the reward r_t and the
/// termination indicator 1[s_{t+1} terminal], both regressed like Δs. A learned task whose
/// reward is +1 per living step carries all its information in the termination, so the
/// planner ends a rollout where the head predicts > 1/2 ([`crate::planner`]); without it a
/// fall costs the plan nothing.
pub const LEARNED_OUTPUTS: usize = 2;

/// Mean/std of inputs and targets, fixed at the end of pre-training (SPEC §3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normaliser {
    /// input means (obs ++ encoded action)
    pub in_mean: Vec<f32>,
    /// input stds (floored; a constant input gets std 1)
    pub in_std: Vec<f32>,
    /// target means (Δs, then reward and termination if learned)
    pub out_mean: Vec<f32>,
    /// target stds
    pub out_std: Vec<f32>,
}

impl Normaliser {
    fn identity(n_in: usize, n_out: usize) -> Self {
        Normaliser {
            in_mean: vec![0.0; n_in],
            in_std: vec![1.0; n_in],
            out_mean: vec![0.0; n_out],
            out_std: vec![1.0; n_out],
        }
    }
}

fn mean_std(rows: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let n = (rows.len() / width).max(1) as f64;
    let mut mean = vec![0.0f64; width];
    for r in rows.chunks_exact(width) {
        for (m, &x) in mean.iter_mut().zip(r) {
            *m += x as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    let mut var = vec![0.0f64; width];
    for r in rows.chunks_exact(width) {
        for ((v, &x), m) in var.iter_mut().zip(r).zip(&mean) {
            *v += (x as f64 - m).powi(2);
        }
    }
    let std = var
        .iter()
        .map(|v| {
            let s = (v / n).sqrt();
            // A (near-)constant column carries no information; std 1 keeps it harmless.
            if s < 1e-6 { 1.0 } else { s as f32 }
        })
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

/// What one pre-training fit did, per member.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// epochs run per member
    pub epochs: Vec<usize>,
    /// best validation MSE (standardised targets) per member
    pub val_mse: Vec<f32>,
    /// final training MSE per member
    pub train_mse: Vec<f32>,
    /// transitions in the training split
    pub n_train: usize,
    /// transitions in the validation split
    pub n_val: usize,
}

/// Reusable buffers for inference (`&self` methods), so an ensemble can be shared.
#[derive(Debug, Default)]
pub struct EnsembleScratch {
    input: Vec<f32>,
    preds: Vec<f32>,
    nn: Scratch,
    /// the observed Δs of the last transition, standardised
    observed: Vec<f32>,
    /// its residual r_d and the members' variance v_d (see [`crate::uncertainty`])
    residual: Vec<f64>,
    spread: Vec<f64>,
    /// e_d = 1 for an ensemble without a reference
    unit: Vec<f32>,
    /// σ² of the Δs targets (raw-space U)
    raw_var: Vec<f32>,
}

impl EnsembleScratch {
    /// Empty buffers; they grow on first use and are then reused.
    pub fn new() -> Self {
        Self::default()
    }

    /// The residual `r_d` and members' variance `v_d` of the transition row of the last
    /// [`Ensemble::signals`] call that had one (see [`crate::uncertainty::residual`]).
    pub fn last_residual(&self, r: &mut [f64], v: &mut [f64]) {
        r.copy_from_slice(&self.residual[..r.len()]);
        v.copy_from_slice(&self.spread[..v.len()]);
    }
}

/// What one forward pass measured (see [`crate::uncertainty`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Signals {
    /// D_t, Eq. 6 averaged over the candidates
    pub disagreement: f64,
    /// S_t of the transition given, if one was
    pub surprise: Option<f64>,
}

/// Training buffers (owned by the ensemble; not part of its state).
#[derive(Debug, Default)]
struct TrainScratch {
    x: Vec<f32>,
    y: Vec<f32>,
    order: Vec<usize>,
    rows: Vec<usize>,
    cdf: Vec<f64>,
    bx: Vec<f32>,
    by: Vec<f32>,
    d_out: Vec<f32>,
    tape: Tape,
    grads: Vec<Gradients>,
}

/// K dynamics models with their optimisers, normaliser and training streams.
#[derive(Debug, Serialize, Deserialize)]
pub struct Ensemble {
    config: EnsembleConfig,
    obs_dim: usize,
    action: ActionSpace,
    learned_reward: bool,
    members: Vec<Mlp>,
    optims: Vec<Adam>,
    norm: Normaliser,
    rngs: Vec<ChaCha8Rng>,
    online_updates: u64,
    /// Whether [`Ensemble::fit`] has fixed the normaliser (pre-training done).
    #[serde(default)]
    fitted: bool,
    /// 1/std of every input, and (Discrete) the standardised one-hot row of every action:
    /// derived from the normaliser, so the hot path multiplies instead of dividing.
    inv_in_std: Vec<f32>,
    onehot_std: Vec<f32>,
    /// [project] The nominal reference measured on the validation split when the fit ended
    /// ([`crate::uncertainty::Calibrator`]); fixed while the ensemble learns online.
    reference: Option<Reference>,
    #[serde(skip)]
    train: TrainScratch,
}

impl Clone for Ensemble {
    fn clone(&self) -> Self {
        Ensemble {
            config: self.config.clone(),
            obs_dim: self.obs_dim,
            action: self.action.clone(),
            learned_reward: self.learned_reward,
            members: self.members.clone(),
            optims: self.optims.clone(),
            norm: self.norm.clone(),
            rngs: self.rngs.clone(),
            online_updates: self.online_updates,
            fitted: self.fitted,
            inv_in_std: self.inv_in_std.clone(),
            onehot_std: self.onehot_std.clone(),
            reference: self.reference.clone(),
            train: TrainScratch::default(),
        }
    }
}

impl PartialEq for Ensemble {
    fn eq(&self, o: &Self) -> bool {
        self.config == o.config
            && self.obs_dim == o.obs_dim
            && self.action == o.action
            && self.learned_reward == o.learned_reward
            && self.members == o.members
            && self.optims == o.optims
            && self.norm == o.norm
            && self.rngs == o.rngs
            && self.online_updates == o.online_updates
            && self.fitted == o.fitted
            && self.reference == o.reference
    }
}

impl Ensemble {
    /// A freshly initialised ensemble (identity normaliser until [`Ensemble::fit`]).
    /// `learned_reward` adds two outputs ([`LEARNED_OUTPUTS`]): the predicted reward (SPEC §4
    /// `learned`) and the predicted termination.
    pub fn new(
        obs_dim: usize,
        action: ActionSpace,
        learned_reward: bool,
        config: EnsembleConfig,
    ) -> Result<Self, EnsembleError> {
        config.validate()?;
        action.validate()?;
        if obs_dim == 0 {
            return Err(EnsembleError::ObsDim);
        }
        let n_in = obs_dim + action.encoded_dim();
        let n_out = obs_dim + LEARNED_OUTPUTS * usize::from(learned_reward);
        let mut sizes = vec![n_in];
        sizes.extend(&config.hidden);
        sizes.push(n_out);
        let adam = AdamConfig {
            lr: config.lr,
            weight_decay: config.weight_decay,
            ..AdamConfig::default()
        };
        let mut members = Vec::with_capacity(config.members);
        let mut optims = Vec::with_capacity(config.members);
        let mut rngs = Vec::with_capacity(config.members);
        for k in 0..config.members {
            let mut rng = ChaCha8Rng::seed_from_u64(config.seed.wrapping_add(k as u64));
            let m = Mlp::new(&sizes, &mut rng).map_err(|_| EnsembleError::Hidden(sizes.clone()))?;
            optims.push(Adam::new(&m, adam));
            members.push(m);
            rngs.push(rng);
        }
        Ok(Ensemble {
            norm: Normaliser::identity(n_in, n_out),
            config,
            obs_dim,
            action,
            learned_reward,
            members,
            optims,
            rngs,
            online_updates: 0,
            fitted: false,
            inv_in_std: vec![],
            onehot_std: vec![],
            reference: None,
            train: TrainScratch::default(),
        }
        .with_input_table())
    }

    /// The configuration.
    pub fn config(&self) -> &EnsembleConfig {
        &self.config
    }
    /// Number of members K.
    pub fn members(&self) -> usize {
        self.members.len()
    }
    /// Observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    /// The action space the models were built for.
    pub fn action_space(&self) -> &ActionSpace {
        &self.action
    }
    /// Whether the outputs after Δs are a learned reward and termination.
    pub fn has_learned_reward(&self) -> bool {
        self.learned_reward
    }
    /// The fixed normaliser.
    pub fn normaliser(&self) -> &Normaliser {
        &self.norm
    }
    /// The member networks (standardised input → standardised output).
    pub fn networks(&self) -> &[Mlp] {
        &self.members
    }
    /// Number of online updates done.
    pub fn online_updates(&self) -> u64 {
        self.online_updates
    }
    /// Whether pre-training ([`Ensemble::fit`]) has run.
    pub fn is_fitted(&self) -> bool {
        self.fitted
    }
    /// The nominal reference (set after a fit by [`crate::uncertainty::Calibrator`]).
    pub fn reference(&self) -> Option<&Reference> {
        self.reference.as_ref()
    }
    /// Sets the nominal reference; it must have one residual variance per Δs dimension.
    pub fn set_reference(&mut self, reference: Reference) -> Result<(), EnsembleError> {
        if reference.residual_var.len() != self.obs_dim
            || reference
                .residual_var
                .iter()
                .any(|e| !(e.is_finite() && *e > 0.0))
            || reference.disagreement.len() != reference.transitions
            || reference.surprise.is_empty()
            || reference.surprise.len() > reference.transitions
            || reference.transitions == 0
        {
            return Err(EnsembleError::Reference);
        }
        self.reference = Some(reference);
        Ok(())
    }
    fn n_in(&self) -> usize {
        self.obs_dim + self.action.encoded_dim()
    }
    fn n_out(&self) -> usize {
        self.obs_dim + LEARNED_OUTPUTS * usize::from(self.learned_reward)
    }

    fn with_input_table(mut self) -> Self {
        self.rebuild_input_table();
        self
    }

    /// Recomputes the derived input table from the normaliser.
    fn rebuild_input_table(&mut self) {
        self.inv_in_std = self.norm.in_std.iter().map(|s| 1.0 / s).collect();
        self.onehot_std.clear();
        if let ActionSpace::Discrete { n } = self.action {
            let o = self.obs_dim;
            for j in 0..n {
                for i in 0..n {
                    let x = if i == j { 1.0 } else { 0.0 };
                    self.onehot_std
                        .push((x - self.norm.in_mean[o + i]) * self.inv_in_std[o + i]);
                }
            }
        }
    }

    /// Writes the standardised model input for (s, a) into `out`.
    #[inline]
    fn encode_input(&self, obs: &[f32], action: &[f32], out: &mut [f32]) {
        let o = self.obs_dim;
        let (mean, inv) = (&self.norm.in_mean, &self.inv_in_std);
        for i in 0..o {
            out[i] = (obs[i] - mean[i]) * inv[i];
        }
        match self.action {
            ActionSpace::Discrete { n } => {
                // Out-of-range indices are clamped so that the hot path never panics.
                let j = (action[0].max(0.0) as usize).min(n - 1);
                out[o..o + n].copy_from_slice(&self.onehot_std[j * n..(j + 1) * n]);
            }
            ActionSpace::Box { .. } => {
                for d in 0..self.action.dim() {
                    out[o + d] = (action[d] - mean[o + d]) * inv[o + d];
                }
            }
        }
    }

    fn check_replay(&self, data: &Replay) -> Result<(), EnsembleError> {
        if data.obs_dim() != self.obs_dim || data.act_dim() != self.action.dim() {
            return Err(EnsembleError::Dims {
                got_obs: data.obs_dim(),
                got_act: data.act_dim(),
                obs: self.obs_dim,
                act: self.action.dim(),
            });
        }
        Ok(())
    }

    /// Raw (unstandardised) inputs and targets of transitions `range` into the train buffers.
    fn gather_raw(&mut self, data: &Replay, range: std::ops::Range<usize>) {
        let (n_in, n_out, o) = (self.n_in(), self.n_out(), self.obs_dim);
        let t = &mut self.train;
        t.x.clear();
        t.y.clear();
        t.x.resize(range.len() * n_in, 0.0);
        t.y.resize(range.len() * n_out, 0.0);
        for (row, i) in range.enumerate() {
            let Some(tr) = data.get(i) else { break };
            let x = &mut t.x[row * n_in..(row + 1) * n_in];
            x[..o].copy_from_slice(tr.obs);
            self.action.encode_into(tr.action, &mut x[o..]);
            let y = &mut t.y[row * n_out..(row + 1) * n_out];
            for ((y, n), s) in y.iter_mut().zip(tr.next_obs).zip(tr.obs) {
                *y = n - s;
            }
            if self.learned_reward {
                y[o] = tr.reward;
                y[o + 1] = f32::from(u8::from(tr.terminated));
            }
        }
    }

    fn standardise_train_buffers(&mut self) {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let norm = &self.norm;
        for r in self.train.x.chunks_exact_mut(n_in) {
            for ((x, m), s) in r.iter_mut().zip(&norm.in_mean).zip(&self.inv_in_std) {
                *x = (*x - m) * s;
            }
        }
        for r in self.train.y.chunks_exact_mut(n_out) {
            for ((y, m), s) in r.iter_mut().zip(&norm.out_mean).zip(&norm.out_std) {
                *y = (*y - m) / s;
            }
        }
    }

    /// One epoch of member `k` over rows `rows` of the (standardised) train buffers; `None` if
    /// `stop()` held before a minibatch.
    fn train_epoch(
        &mut self,
        k: usize,
        rows: &[usize],
        lr: f32,
        stop: &dyn Fn() -> bool,
    ) -> Option<f32> {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let bs = self.config.batch_size;
        let noise = self.config.input_noise;
        let t = &mut self.train;
        if t.grads.len() != self.members.len() {
            t.grads = self.members.iter().map(Gradients::zeros_like).collect();
        }
        t.order.clear();
        t.order.extend_from_slice(rows);
        t.order.shuffle(&mut self.rngs[k]);
        let mut loss_sum = 0.0f64;
        let mut batches = 0usize;
        for chunk in t.order.chunks(bs) {
            if stop() {
                return None;
            }
            let b = chunk.len();
            t.bx.resize(b * n_in, 0.0);
            t.by.resize(b * n_out, 0.0);
            t.d_out.resize(b * n_out, 0.0);
            for (j, &r) in chunk.iter().enumerate() {
                t.bx[j * n_in..(j + 1) * n_in].copy_from_slice(&t.x[r * n_in..(r + 1) * n_in]);
                t.by[j * n_out..(j + 1) * n_out].copy_from_slice(&t.y[r * n_out..(r + 1) * n_out]);
            }
            if noise > 0.0 {
                let rng = &mut self.rngs[k];
                for x in t.bx.iter_mut() {
                    let e: f32 = StandardNormal.sample(rng);
                    *x += noise * e;
                }
            }
            let pred = self.members[k].forward_train(&t.bx, b, &mut t.tape);
            let loss = nn::mse_loss_grad(pred, &t.by, &mut t.d_out);
            let g = &mut t.grads[k];
            g.zero();
            self.members[k].backward(&mut t.tape, &t.d_out, g, None);
            self.optims[k].step(&mut self.members[k], g, lr);
            loss_sum += loss as f64;
            batches += 1;
        }
        Some((loss_sum / batches.max(1) as f64) as f32)
    }

    /// Mean MSE of member `k` on rows `rows` of the standardised train buffers (no noise).
    fn eval_mse(&mut self, k: usize, rows: &[usize], scratch: &mut Scratch) -> f32 {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        let t = &mut self.train;
        let mut sum = 0.0f64;
        for chunk in rows.chunks(256) {
            let b = chunk.len();
            t.bx.resize(b * n_in, 0.0);
            t.by.resize(b * n_out, 0.0);
            t.d_out.resize(b * n_out, 0.0);
            for (j, &r) in chunk.iter().enumerate() {
                t.bx[j * n_in..(j + 1) * n_in].copy_from_slice(&t.x[r * n_in..(r + 1) * n_in]);
                t.by[j * n_out..(j + 1) * n_out].copy_from_slice(&t.y[r * n_out..(r + 1) * n_out]);
            }
            self.members[k].forward(&t.bx, b, scratch, &mut t.d_out);
            for (p, y) in t.d_out.iter().zip(&t.by) {
                sum += ((p - y) as f64).powi(2);
            }
        }
        (sum / (rows.len() * n_out).max(1) as f64) as f32
    }

    /// The validation and training rows [`Ensemble::fit`] uses for `n` transitions: one
    /// shared split (a stream independent of the members'), `val_fraction` of the rows held out.
    fn split(&self, n: usize) -> Result<(Vec<usize>, Vec<usize>), EnsembleError> {
        let n_val = ((n as f64) * self.config.val_fraction).round() as usize;
        if n_val < 1 || n - n_val < 1 {
            return Err(EnsembleError::TooLittleData {
                needed: (2.0 / self.config.val_fraction.min(0.5)).ceil() as usize,
                got: n,
            });
        }
        let mut split_rng = ChaCha8Rng::seed_from_u64(self.config.seed ^ 0x5eed_5911_7000);
        let mut idx: Vec<usize> = (0..n).collect();
        idx.shuffle(&mut split_rng);
        let train = idx.split_off(n_val);
        Ok((idx, train))
    }

    /// The rows a fit on `n` transitions holds out for validation (held-out nominal data for
    /// the calibration reference), in the split's order.
    pub fn validation_rows(&self, n: usize) -> Result<Vec<usize>, EnsembleError> {
        Ok(self.split(n)?.0)
    }

    /// Pre-training (App. C.7): fixes the normaliser from `data`, then trains every member with
    /// minibatches until the validation MSE has not improved for `patience` epochs (or
    /// `max_epochs`), keeping each member's best weights.
    pub fn fit(&mut self, data: &Replay) -> Result<FitReport, EnsembleError> {
        self.fit_until(data, &|| false)
    }

    /// [`Ensemble::fit`] that gives up with [`EnsembleError::Cancelled`] as soon as `stop()`
    /// holds (checked before every minibatch), so an owner that shuts down waits at most one
    /// minibatch for it. A cancelled ensemble is partly trained: discard it.
    pub fn fit_until(
        &mut self,
        data: &Replay,
        stop: &dyn Fn() -> bool,
    ) -> Result<FitReport, EnsembleError> {
        self.check_replay(data)?;
        let n = data.len();
        let (val, train) = self.split(n)?;
        let n_val = val.len();
        self.gather_raw(data, 0..n);
        let (in_mean, in_std) = mean_std(&self.train.x, self.n_in());
        let (out_mean, out_std) = mean_std(&self.train.y, self.n_out());
        self.norm = Normaliser {
            in_mean,
            in_std,
            out_mean,
            out_std,
        };
        self.rebuild_input_table();
        self.standardise_train_buffers();
        let mut scratch = Scratch::new();
        let mut report = FitReport {
            epochs: vec![],
            val_mse: vec![],
            train_mse: vec![],
            n_train: train.len(),
            n_val,
        };
        let lr = self.config.lr;
        for k in 0..self.members.len() {
            let mut best = (f32::INFINITY, self.members[k].clone(), 0usize);
            let mut since_best = 0;
            let mut epochs = 0;
            let mut last_train = f32::NAN;
            for _ in 0..self.config.max_epochs {
                last_train = self
                    .train_epoch(k, &train, lr, stop)
                    .ok_or(EnsembleError::Cancelled)?;
                epochs += 1;
                let v = self.eval_mse(k, &val, &mut scratch);
                if v < best.0 {
                    best = (v, self.members[k].clone(), epochs);
                    since_best = 0;
                } else {
                    since_best += 1;
                    if since_best >= self.config.patience {
                        break;
                    }
                }
            }
            self.members[k] = best.1;
            report.epochs.push(epochs);
            report.val_mse.push(best.0);
            report.train_mse.push(last_train);
        }
        self.fitted = true;
        Ok(report)
    }

    /// Online update (App. C.7): `online_epochs` epoch(s) on the most recent `online_window`
    /// transitions of `replay` with lr_t = lr_0 · decay^(t / decay_every), `t` = environment
    /// steps since the sweep began. The normaliser stays fixed. Returns the mean training MSE.
    pub fn online_update(&mut self, replay: &Replay, t: u64) -> Result<f32, EnsembleError> {
        self.online_update_until(replay, t, &|| false)
    }

    /// [`Ensemble::online_update`] that gives up with [`EnsembleError::Cancelled`] as soon as
    /// `stop()` holds (checked before every minibatch). A cancelled ensemble is partly trained:
    /// discard it.
    pub fn online_update_until(
        &mut self,
        replay: &Replay,
        t: u64,
        stop: &dyn Fn() -> bool,
    ) -> Result<f32, EnsembleError> {
        self.check_replay(replay)?;
        if replay.is_empty() {
            return Ok(0.0);
        }
        let range = replay.recent(self.config.online_window);
        // Reuse the row list: an online update allocates nothing once warm.
        let mut rows = std::mem::take(&mut self.train.rows);
        rows.clear();
        if self.config.lag_aware_replay {
            self.weighted_rows(replay, range.clone(), &mut rows);
        } else {
            rows.extend(0..range.len());
        }
        self.gather_raw(replay, range);
        self.standardise_train_buffers();
        let lr = self.online_lr(t);
        let mut loss = Some(0.0);
        'members: for k in 0..self.members.len() {
            for _ in 0..self.config.online_epochs {
                loss = loss
                    .zip(self.train_epoch(k, &rows, lr, stop))
                    .map(|(a, l)| a + l);
                if loss.is_none() {
                    break 'members;
                }
            }
        }
        self.train.rows = rows;
        let loss = loss.ok_or(EnsembleError::Cancelled)?;
        self.online_updates += 1;
        Ok(loss / (self.members.len() * self.config.online_epochs.max(1)) as f32)
    }

    /// Lag-Aware Replay (App. C.2): as many draws as the window holds, with replacement, with
    /// probability ∝ exp(log-weight) (the weights the agent stored, w_i = exp(k·(U(s_i) − τ))
    /// decayed by γ while U < τ). The rows are drawn once per update from the first member's
    /// stream; every member then visits them in its own order.
    fn weighted_rows(
        &mut self,
        replay: &Replay,
        range: std::ops::Range<usize>,
        rows: &mut Vec<usize>,
    ) {
        let n = range.len();
        let cdf = &mut self.train.cdf;
        cdf.clear();
        let max = range
            .clone()
            .filter_map(|i| replay.log_weight(i))
            .fold(f32::NEG_INFINITY, f32::max);
        let mut acc = 0.0f64;
        for i in range {
            let lw = replay.log_weight(i).unwrap_or(max);
            acc += ((lw - max) as f64).exp();
            cdf.push(acc);
        }
        let rng = &mut self.rngs[0];
        for _ in 0..n {
            let u: f64 = rng.random::<f64>() * acc;
            let j = cdf.partition_point(|&c| c <= u).min(n - 1);
            rows.push(j);
        }
    }

    /// lr_t = lr_0 · decay^(t / decay_every) (App. C.7).
    pub fn online_lr(&self, t: u64) -> f32 {
        (self.config.lr as f64
            * self
                .config
                .lr_decay
                .powf(t as f64 / self.config.lr_decay_every)) as f32
    }

    /// U(s) (Eq. 6 averaged over candidates, §3.3): `candidates` holds `m` actions of
    /// `action_space().dim()` floats each.
    pub fn uncertainty(
        &self,
        obs: &[f32],
        candidates: &[f32],
        m: usize,
        scratch: &mut EnsembleScratch,
    ) -> f64 {
        self.signals(obs, candidates, m, None, scratch).disagreement
    }

    /// D(s_t) over `m` candidates and, given the transition that just happened `(s_{t−1},
    /// a_{t−1}, s_t)`, its surprise S_t, from one batched forward pass per member: the
    /// candidate rows plus one row at (s_{t−1}, a_{t−1}). A row's output does not depend on
    /// the rows beside it ([`crate::nn`]), so D is the same with or without the extra row.
    /// Formulas: [`crate::uncertainty`].
    pub fn signals(
        &self,
        obs: &[f32],
        candidates: &[f32],
        m: usize,
        last: Option<(&[f32], &[f32], &[f32])>,
        scratch: &mut EnsembleScratch,
    ) -> Signals {
        self.signals_against(obs, candidates, m, last, None, scratch)
    }

    /// [`Ensemble::signals`] with the surprise normalised by `residual_var` (e_d, one per Δs
    /// dimension) instead of this ensemble's reference's (an agent that measured its own).
    pub fn signals_against(
        &self,
        obs: &[f32],
        candidates: &[f32],
        m: usize,
        last: Option<(&[f32], &[f32], &[f32])>,
        residual_var: Option<&[f32]>,
        scratch: &mut EnsembleScratch,
    ) -> Signals {
        let (n_in, n_out, o) = (self.n_in(), self.n_out(), self.obs_dim);
        let ad = self.action.dim();
        let kk = self.members.len();
        let rows = m + usize::from(last.is_some());
        scratch.input.resize(rows * n_in, 0.0);
        scratch.preds.resize(kk * rows * n_out, 0.0);
        for i in 0..m {
            let (inp, cand) = (
                &mut scratch.input[i * n_in..(i + 1) * n_in],
                &candidates[i * ad..(i + 1) * ad],
            );
            self.encode_input(obs, cand, inp);
        }
        if let Some((prev, action, _)) = last {
            self.encode_input(prev, action, &mut scratch.input[m * n_in..rows * n_in]);
        }
        for (k, net) in self.members.iter().enumerate() {
            let out = &mut scratch.preds[k * rows * n_out..(k + 1) * rows * n_out];
            net.forward(&scratch.input, rows, &mut scratch.nn, out);
        }
        let raw_var = if self.config.uncertainty_space == UncertaintySpace::Raw {
            scratch.raw_var.clear();
            let std = &self.norm.out_std[..o];
            scratch.raw_var.extend(std.iter().map(|s| s * s));
            Some(&scratch.raw_var[..])
        } else {
            None
        };
        let disagreement =
            uncertainty::disagreement(&scratch.preds, kk, rows, m, n_out, o, raw_var);
        let surprise = last.map(|(prev, _, next)| {
            scratch.observed.clear();
            let norm = &self.norm;
            scratch
                .observed
                .extend((0..o).map(|d| (next[d] - prev[d] - norm.out_mean[d]) / norm.out_std[d]));
            scratch.residual.resize(o, 0.0);
            scratch.spread.resize(o, 0.0);
            uncertainty::residual(
                &scratch.preds,
                kk,
                rows,
                m,
                n_out,
                &scratch.observed,
                &mut scratch.residual,
                &mut scratch.spread,
            );
            let e = match (residual_var, &self.reference) {
                (Some(e), _) if e.len() == o => e,
                (_, Some(r)) => &r.residual_var[..],
                _ => {
                    if scratch.unit.len() != o {
                        scratch.unit.clear();
                        scratch.unit.resize(o, 1.0);
                    }
                    &scratch.unit[..]
                }
            };
            uncertainty::surprise(&scratch.residual, &scratch.spread, e)
        });
        Signals {
            disagreement,
            surprise,
        }
    }

    /// Advances `n` states in place through member `k`: `s ← s + f_k(s, a)` in raw units
    /// (Alg. 2's rollout step). `actions` holds `n` actions; learned-reward ensembles write
    /// their predicted rewards to `rewards` and their predicted termination (the regressed
    /// indicator, ≈ its probability) to `terminal`.
    #[allow(clippy::too_many_arguments)]
    pub fn advance(
        &self,
        k: usize,
        states: &mut [f32],
        actions: &[f32],
        n: usize,
        scratch: &mut EnsembleScratch,
        rewards: &mut [f32],
        terminal: &mut [f32],
    ) {
        let (n_in, n_out, o) = (self.n_in(), self.n_out(), self.obs_dim);
        let ad = self.action.dim();
        scratch.input.resize(n * n_in, 0.0);
        scratch.preds.resize(n * n_out, 0.0);
        for i in 0..n {
            let (s, a) = (&states[i * o..(i + 1) * o], &actions[i * ad..(i + 1) * ad]);
            let inp = &mut scratch.input[i * n_in..(i + 1) * n_in];
            self.encode_input(s, a, inp);
        }
        self.members[k].forward(&scratch.input, n, &mut scratch.nn, &mut scratch.preds);
        let norm = &self.norm;
        for i in 0..n {
            let p = &scratch.preds[i * n_out..(i + 1) * n_out];
            let s = &mut states[i * o..(i + 1) * o];
            for d in 0..o {
                s[d] += p[d] * norm.out_std[d] + norm.out_mean[d];
            }
            if self.learned_reward {
                rewards[i] = p[o] * norm.out_std[o] + norm.out_mean[o];
                let t = o + 1;
                terminal[i] = p[t] * norm.out_std[t] + norm.out_mean[t];
            }
        }
    }

    /// Standardised MSE of every member's Δs prediction on `data` (held-out evaluation).
    pub fn standardized_mse(&mut self, data: &Replay) -> Result<f32, EnsembleError> {
        self.check_replay(data)?;
        self.gather_raw(data, 0..data.len());
        self.standardise_train_buffers();
        let rows: Vec<usize> = (0..data.len()).collect();
        let mut scratch = Scratch::new();
        let mut s = 0.0;
        for k in 0..self.members.len() {
            s += self.eval_mse(k, &rows, &mut scratch);
        }
        Ok(s / self.members.len() as f32)
    }

    /// Replaces member `k`'s network (tests: identical members must give U = 0).
    pub fn set_network(&mut self, k: usize, net: Mlp) {
        self.members[k] = net;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Linear toy dynamics s' = s + 0.1·a·[1, 100] with a ∈ {0, 1}: Δs has very different
    /// scales per dimension, which standardisation must remove.
    fn toy_data(n: usize) -> Replay {
        let mut r = Replay::new(n, 2, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..n {
            let s = [
                rng.random_range(-1.0..1.0f32),
                rng.random_range(-1.0..1.0f32),
            ];
            let a = rng.random_range(0..2) as f32;
            let next = [s[0] + 0.1 * a + 0.01 * s[1], s[1] + 10.0 * a - 0.5 * s[0]];
            r.push(&s, &[a], &next, 0.0, false, 1.0).unwrap();
        }
        r
    }

    fn small_cfg() -> EnsembleConfig {
        EnsembleConfig {
            max_epochs: 30,
            hidden: vec![32, 32],
            lr: 3e-3,
            ..EnsembleConfig::default()
        }
    }

    /// A learned-reward ensemble also learns when a transition ends the episode: s' = s ±
    /// 0.2 (a ∈ {0, 1}), terminal when |s'| > 1, reward 1 while alive. Its termination head
    /// must say so on either side and not in the middle.
    #[test]
    fn the_termination_head_learns_where_episodes_end() {
        let n = 3000;
        let mut data = Replay::new(n, 1, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..n {
            let s = [rng.random_range(-1.2..1.2f32)];
            let a = rng.random_range(0..2) as f32;
            let next = [s[0] + 0.4 * a - 0.2];
            let done = next[0].abs() > 1.0;
            let r = if done { 0.0 } else { 1.0 };
            data.push(&s, &[a], &next, r, done, 1.0).unwrap();
        }
        let mut e = Ensemble::new(1, ActionSpace::Discrete { n: 2 }, true, small_cfg()).unwrap();
        e.fit(&data).unwrap();
        let mut scratch = EnsembleScratch::new();
        let terminal_at = |s: f32, a: f32, scratch: &mut EnsembleScratch| {
            let (mut st, mut r, mut t) = ([s], [0.0], [0.0]);
            let mut mean = 0.0;
            for k in 0..e.members() {
                st[0] = s;
                e.advance(k, &mut st, &[a], 1, scratch, &mut r, &mut t);
                mean += t[0] / e.members() as f32;
            }
            mean
        };
        for (s, a, ends) in [
            (0.95, 1.0, true),
            (-0.95, 0.0, true),
            (0.0, 1.0, false),
            (0.5, 0.0, false),
            (-0.5, 1.0, false),
        ] {
            let p = terminal_at(s, a, &mut scratch);
            assert_eq!(p > 0.5, ends, "s = {s}, a = {a}: predicted termination {p}");
        }
    }

    #[test]
    fn identical_members_have_zero_uncertainty() {
        let mut e = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        let net = e.networks()[0].clone();
        for k in 1..e.members() {
            e.set_network(k, net.clone());
        }
        let mut s = EnsembleScratch::new();
        assert_eq!(e.uncertainty(&[0.3, -0.2], &[0.0, 1.0], 2, &mut s), 0.0);
    }

    #[test]
    fn uncertainty_is_eq6_and_grows_with_disagreement() {
        let mut e = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        e.fit(&toy_data(2000)).unwrap();
        let base = e.networks()[0].clone();
        for k in 1..e.members() {
            e.set_network(k, base.clone());
        }
        let mut s = EnsembleScratch::new();
        let kk = e.members() as f64;
        let mut last = 0.0;
        for delta in [0.1f32, 0.5, 1.0, 2.0] {
            // Member 0's prediction of output dim 1 moves by δ (standardised units).
            let mut net = base.clone();
            let l = net.layers_mut().last_mut().unwrap();
            l.b[1] += delta;
            e.set_network(0, net);
            let u = e.uncertainty(&[0.1, 0.2], &[1.0], 1, &mut s);
            // Population variance of {δ, 0, 0, 0, 0}: δ²(K−1)/K²; the norm of (0, var) is var.
            let want = (delta as f64).powi(2) * (kk - 1.0) / (kk * kk);
            assert!(
                (u - want).abs() < 1e-5 * want.max(1e-3),
                "δ={delta}: {u} vs {want}"
            );
            assert!(u > last);
            last = u;
        }
    }

    #[test]
    fn standardisation_is_fixed_by_fit_and_applied() {
        let mut e = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        let data = toy_data(4000);
        e.fit(&data).unwrap();
        let n = e.normaliser();
        // Δs[1] = 10·a − 0.5·s0 with a ~ Bernoulli(½): std ≈ sqrt(25 + 0.25/3) ≈ 5.01.
        assert!((n.out_std[1] - 5.01).abs() < 0.2, "{:?}", n.out_std);
        assert!((n.out_mean[1] - 5.0).abs() < 0.3);
        // One-hot inputs: mean ½, std ½.
        assert!((n.in_mean[2] - 0.5).abs() < 0.03 && (n.in_std[2] - 0.5).abs() < 0.01);
        // The fit predicts held-out Δs well in standardised units.
        assert!(e.standardized_mse(&toy_data(500)).unwrap() < 0.02);
        // Raw U = standardised variances × σ² (only dim 1 disagrees here).
        let base = e.networks()[0].clone();
        for k in 1..e.members() {
            e.set_network(k, base.clone());
        }
        let mut net = base.clone();
        net.layers_mut().last_mut().unwrap().b[1] += 1.0;
        e.set_network(0, net);
        let mut s = EnsembleScratch::new();
        let u_std = e.uncertainty(&[0.0, 0.0], &[0.0], 1, &mut s);
        let mut raw = e.clone();
        raw.config.uncertainty_space = UncertaintySpace::Raw;
        let u_raw = raw.uncertainty(&[0.0, 0.0], &[0.0], 1, &mut s);
        let s2 = (e.normaliser().out_std[1] as f64).powi(2);
        assert!((u_raw / u_std - s2).abs() < 1e-3 * s2);
    }

    #[test]
    fn online_update_follows_the_lr_schedule_and_changes_weights() {
        let mut e = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        let data = toy_data(1500);
        e.fit(&data).unwrap();
        assert!((e.online_lr(0) - 3e-3).abs() < 1e-9);
        assert!((e.online_lr(100) as f64 - 3e-3 * 0.99).abs() < 1e-9);
        assert!((e.online_lr(1000) as f64 - 3e-3 * 0.99f64.powi(10)).abs() < 1e-9);
        let before = e.networks()[0].clone();
        e.online_update(&data, 10).unwrap();
        assert_ne!(&before, &e.networks()[0]);
        assert_eq!(e.online_updates(), 1);
    }

    #[test]
    fn fit_is_deterministic_and_errors_are_typed() {
        let data = toy_data(600);
        let mut a = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        let mut b = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        assert_eq!(a.fit(&data).unwrap(), b.fit(&data).unwrap());
        assert_eq!(a, b);
        let cfg = EnsembleConfig {
            members: 0,
            ..EnsembleConfig::default()
        };
        assert_eq!(
            Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, cfg).unwrap_err(),
            EnsembleError::NoMembers
        );
        let wrong = Replay::new(10, 3, 1).unwrap();
        assert!(matches!(a.fit(&wrong), Err(EnsembleError::Dims { .. })));
        let tiny = toy_data(3);
        assert!(matches!(
            a.fit(&tiny),
            Err(EnsembleError::TooLittleData { .. })
        ));
    }

    #[test]
    fn training_stops_at_the_minibatch_where_the_stop_condition_holds() {
        use std::cell::Cell;
        let data = toy_data(600);
        let fresh =
            || Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, small_cfg()).unwrap();
        // A stop condition that never holds changes nothing.
        let (mut a, mut b) = (fresh(), fresh());
        let calls = Cell::new(0usize);
        let never = || {
            calls.set(calls.get() + 1);
            false
        };
        let report = b.fit_until(&data, &never).unwrap();
        assert_eq!(a.fit(&data).unwrap(), report);
        assert_eq!(a, b);
        // Asked once per minibatch: 540 training rows in batches of 64 are 9 an epoch.
        let epochs: usize = report.epochs.iter().sum();
        assert_eq!(report.n_train, 540);
        assert_eq!(calls.get(), epochs * 9);
        // It holds at the 5th minibatch: cancelled there, after 4 minibatches of work.
        let calls = Cell::new(0usize);
        let fifth = || {
            calls.set(calls.get() + 1);
            calls.get() >= 5
        };
        let mut c = fresh();
        assert_eq!(c.fit_until(&data, &fifth), Err(EnsembleError::Cancelled));
        assert_eq!(calls.get(), 5);
        assert!(!c.is_fitted());
        // The online update likewise, and a cancelled one does not count as an update.
        let mut d = a.clone();
        let mut e = a.clone();
        let l = d.online_update(&data, 10).unwrap();
        assert_eq!(e.online_update_until(&data, 10, &|| false).unwrap(), l);
        assert_eq!(d, e);
        let calls = Cell::new(0usize);
        let second = || {
            calls.set(calls.get() + 1);
            calls.get() >= 2
        };
        let before = e.online_updates();
        assert_eq!(
            e.online_update_until(&data, 11, &second),
            Err(EnsembleError::Cancelled)
        );
        assert_eq!((calls.get(), e.online_updates()), (2, before));
        // Updates in sequence stay a function of their inputs: two on one clone equal two on
        // another.
        assert_eq!(d.online_update(&data, 11).unwrap(), {
            let mut f = a.clone();
            f.online_update(&data, 10).unwrap();
            f.online_update(&data, 11).unwrap()
        });
    }

    #[test]
    fn lag_aware_replay_samples_by_weight() {
        let mut data = Replay::new(200, 2, 1).unwrap();
        for i in 0..200 {
            let x = i as f32 / 200.0;
            data.push(&[x, 0.0], &[0.0], &[x, 0.1], 0.0, false, 1.0)
                .unwrap();
            // Odd transitions weigh a third of even ones.
            data.set_last_log_weight(if i % 2 == 0 { 0.0 } else { (1.0f32 / 3.0).ln() });
        }
        assert_eq!(data.log_weight(0), Some(0.0));
        let cfg = EnsembleConfig {
            lag_aware_replay: true,
            online_window: 200,
            ..small_cfg()
        };
        let mut e = Ensemble::new(2, ActionSpace::Discrete { n: 2 }, false, cfg).unwrap();
        let (mut even, mut odd) = (0usize, 0usize);
        let mut rows = Vec::new();
        for _ in 0..100 {
            rows.clear();
            e.weighted_rows(&data, data.recent(200), &mut rows);
            assert_eq!(rows.len(), 200);
            for &r in &rows {
                if r % 2 == 0 { even += 1 } else { odd += 1 }
            }
        }
        // 20,000 draws with p(even) = 3/4: 5 standard errors ≈ 0.015.
        let p = even as f64 / (even + odd) as f64;
        assert!((p - 0.75).abs() < 0.015, "p(even) = {p}");
        // The online update runs with it.
        e.fit(&data).unwrap();
        e.online_update(&data, 10).unwrap();
    }
}
