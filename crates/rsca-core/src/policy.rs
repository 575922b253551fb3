//! L-layers: the cheap reactive policy π_L ("Fast Mode", paper §3.1).
//!
//! - [`MlpPolicy`] — [project] the default: an MLP [64, 64] ReLU distilled from the H-layer at
//!   nominal difficulty (SPEC §5): it imitates CEM's actions with the loss
//!   `imitation + λ·H(π_L)`, λ = 0.01, the paper's entropy *penalty* (Eq. 5, App. C.7) that
//!   makes it near-deterministic and fragile under shift. Discrete: softmax logits,
//!   loss = cross-entropy + λ·H. Box: a Gaussian with state-independent log-std,
//!   loss = NLL + λ·H; it acts with the mean.
//! - [`LinearPolicy`] — weights given in config (the paper's "manually constructed policies", §5.1).
//! - `client` — the simulator side supplies its own policy's action every step
//!   (see [`crate::agent`]).
//! - [`ExternalPolicy`] — a policy evaluated outside rsca-core (an ONNX file the daemon loads
//!   with tract, crate `rsca-onnx`). The core stays pure: it knows the policy only as a trait
//!   object and, for checkpoints, as the [`ExternalSource`] it was loaded from.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::nn::{self, Adam, AdamConfig, Gradients, Mlp, Scratch, Tape};
use crate::spec::ActionSpace;

/// Problems with an L-layer or its training data.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolicyError {
    /// Linear weights have the wrong shape.
    #[error("linear L-layer needs weights of {rows}x{cols} and bias of {rows}, got {w} and {b}")]
    LinearShape {
        /// output rows
        rows: usize,
        /// obs dim
        cols: usize,
        /// weights given
        w: usize,
        /// bias given
        b: usize,
    },
    /// Distillation needs data.
    #[error("distillation needs at least one (state, action) pair")]
    NoData,
    /// Data rows don't match the dims.
    #[error("distillation data: {0}")]
    Data(String),
    /// The network could not be built.
    #[error("L-layer network: {0}")]
    Net(String),
    /// Hyper-parameters out of range.
    #[error("distillation parameter {0} out of range")]
    Param(&'static str),
    /// An external L-layer's file is not the one its checkpoint was made with.
    #[error(
        "external L-layer {path:?} changed since the checkpoint (size, hash {was:?} then, {now:?} now)"
    )]
    ExternalChanged {
        /// the file
        path: String,
        /// (size, hash) stored in the checkpoint
        was: (u64, u64),
        /// (size, hash) of the file now
        now: (u64, u64),
    },
    /// The caller's stop condition held before the distillation finished.
    #[error("distillation cancelled")]
    Cancelled,
}

/// Distillation hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DistillConfig {
    /// Hidden widths; [64, 64] (App. C.4).
    pub hidden: Vec<usize>,
    /// Entropy penalty λ; 0.01 (App. C.7).
    pub entropy_penalty: f32,
    /// Adam learning rate; 3e-4 (App. C.7).
    pub lr: f32,
    /// Minibatch size; 64.
    pub batch_size: usize,
    /// [project] epochs over the imitation data; 40.
    pub epochs: usize,
}

impl Default for DistillConfig {
    fn default() -> Self {
        DistillConfig {
            hidden: vec![64, 64],
            entropy_penalty: 0.01,
            lr: 3e-4,
            batch_size: 64,
            epochs: 40,
        }
    }
}

/// An MLP L-layer (discrete logits, or Gaussian mean + state-independent log-std).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpPolicy {
    net: Mlp,
    action: ActionSpace,
    /// Box only: log σ per action component.
    log_std: Vec<f32>,
    /// Input standardisation (from the imitation data).
    in_mean: Vec<f32>,
    in_std: Vec<f32>,
}

/// Inference buffers for an L-layer.
#[derive(Debug, Default)]
pub struct PolicyScratch {
    input: Vec<f32>,
    out: Vec<f32>,
    nn: Scratch,
}

impl PolicyScratch {
    /// Empty buffers.
    pub fn new() -> Self {
        Self::default()
    }
}

impl MlpPolicy {
    fn head(&self, obs: &[f32], s: &mut PolicyScratch) {
        s.input.resize(obs.len(), 0.0);
        for (((x, &o), m), sd) in s
            .input
            .iter_mut()
            .zip(obs)
            .zip(&self.in_mean)
            .zip(&self.in_std)
        {
            *x = (o - m) / sd;
        }
        s.out.resize(self.net.out_dim(), 0.0);
        self.net.forward(&s.input, 1, &mut s.nn, &mut s.out);
    }

    /// π_L(s): the greedy action (argmax logits / Gaussian mean, clipped).
    pub fn act(&self, obs: &[f32], s: &mut PolicyScratch, out: &mut [f32]) {
        self.head(obs, s);
        match &self.action {
            ActionSpace::Discrete { .. } => {
                let mut best = 0;
                for j in 1..s.out.len() {
                    if s.out[j] > s.out[best] {
                        best = j;
                    }
                }
                out[0] = best as f32;
            }
            ActionSpace::Box { .. } => {
                out[..s.out.len()].copy_from_slice(&s.out);
                self.action.clip(out);
            }
        }
    }

    /// π_L on `n` states at once (one batched forward): what the planner's policy prior and
    /// tail call. Allocates only when `n` exceeds every earlier call's.
    pub fn act_rows(&self, obs: &[f32], n: usize, s: &mut PolicyScratch, out: &mut [f32]) {
        let d = self.in_mean.len();
        let od = self.net.out_dim();
        s.input.resize(n * d, 0.0);
        for (row, x) in s.input.chunks_exact_mut(d).zip(obs.chunks_exact(d)) {
            for (((y, &o), m), sd) in row.iter_mut().zip(x).zip(&self.in_mean).zip(&self.in_std) {
                *y = (o - m) / sd;
            }
        }
        s.out.resize(n * od, 0.0);
        self.net.forward(&s.input, n, &mut s.nn, &mut s.out);
        let ad = self.action.dim();
        for (i, z) in s.out.chunks_exact(od).enumerate() {
            let a = &mut out[i * ad..(i + 1) * ad];
            match &self.action {
                ActionSpace::Discrete { .. } => {
                    let mut best = 0;
                    for j in 1..od {
                        if z[j] > z[best] {
                            best = j;
                        }
                    }
                    a[0] = best as f32;
                }
                ActionSpace::Box { .. } => {
                    a.copy_from_slice(&z[..ad]);
                    self.action.clip(a);
                }
            }
        }
    }

    /// H(π_L(·|s)) in nats (the entropy-gating baseline's signal, §6.5).
    pub fn entropy(&self, obs: &[f32], s: &mut PolicyScratch) -> f64 {
        match &self.action {
            ActionSpace::Discrete { .. } => {
                self.head(obs, s);
                nn::softmax_in_place(&mut s.out);
                -s.out
                    .iter()
                    .filter(|&&p| p > 0.0)
                    .map(|&p| (p as f64) * (p as f64).ln())
                    .sum::<f64>()
            }
            ActionSpace::Box { .. } => gaussian_entropy(&self.log_std),
        }
    }

    /// The action space.
    pub fn action_space(&self) -> &ActionSpace {
        &self.action
    }
}

/// Entropy of a diagonal Gaussian: Σ (½·ln(2πe) + log σ).
fn gaussian_entropy(log_std: &[f32]) -> f64 {
    let c = 0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E).ln();
    log_std.iter().map(|&l| c + l as f64).sum()
}

/// Trains an [`MlpPolicy`] to imitate `(obs, action)` pairs (the H-layer's choices at nominal
/// difficulty) with the −λH penalty. Deterministic for `seed`.
pub fn distill(
    obs: &[f32],
    actions: &[f32],
    obs_dim: usize,
    action: &ActionSpace,
    config: &DistillConfig,
    seed: u64,
) -> Result<MlpPolicy, PolicyError> {
    distill_until(obs, actions, obs_dim, action, config, seed, &|| false)
}

/// [`distill`] that gives up with [`PolicyError::Cancelled`] once `stop()` holds (checked before
/// every minibatch), so that a host shutting down never waits for a whole distillation.
/// Without a stop it is [`distill`], bit for bit.
pub fn distill_until(
    obs: &[f32],
    actions: &[f32],
    obs_dim: usize,
    action: &ActionSpace,
    config: &DistillConfig,
    seed: u64,
    stop: &dyn Fn() -> bool,
) -> Result<MlpPolicy, PolicyError> {
    if config.batch_size == 0 || config.epochs == 0 {
        return Err(PolicyError::Param("batch_size/epochs"));
    }
    if !(config.lr > 0.0 && config.entropy_penalty >= 0.0) {
        return Err(PolicyError::Param("lr/entropy_penalty"));
    }
    let ad = action.dim();
    let n = obs.len() / obs_dim.max(1);
    if n == 0 {
        return Err(PolicyError::NoData);
    }
    if obs.len() != n * obs_dim || actions.len() != n * ad {
        return Err(PolicyError::Data(format!(
            "{} obs floats and {} action floats do not make {} rows of {}+{}",
            obs.len(),
            actions.len(),
            n,
            obs_dim,
            ad
        )));
    }
    let n_out = action.encoded_dim();
    let mut sizes = vec![obs_dim];
    sizes.extend(&config.hidden);
    sizes.push(n_out);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let net = Mlp::new(&sizes, &mut rng).map_err(|e| PolicyError::Net(e.to_string()))?;
    // Standardise inputs with the data's own statistics.
    let mut in_mean = vec![0.0f32; obs_dim];
    let mut in_std = vec![0.0f32; obs_dim];
    for r in obs.chunks_exact(obs_dim) {
        for (m, &x) in in_mean.iter_mut().zip(r) {
            *m += x / n as f32;
        }
    }
    for r in obs.chunks_exact(obs_dim) {
        for ((v, &x), m) in in_std.iter_mut().zip(r).zip(&in_mean) {
            *v += (x - m) * (x - m) / n as f32;
        }
    }
    in_std
        .iter_mut()
        .for_each(|v| *v = if v.sqrt() < 1e-6 { 1.0 } else { v.sqrt() });
    let mut policy = MlpPolicy {
        net,
        action: action.clone(),
        log_std: vec![0.0; if action.is_discrete() { 0 } else { ad }],
        in_mean,
        in_std,
    };
    let x: Vec<f32> = obs
        .chunks_exact(obs_dim)
        .flat_map(|r| {
            r.iter()
                .zip(&policy.in_mean)
                .zip(&policy.in_std)
                .map(|((&o, m), s)| (o - m) / s)
                .collect::<Vec<_>>()
        })
        .collect();
    let mut adam = Adam::new(
        &policy.net,
        AdamConfig {
            lr: config.lr,
            weight_decay: 0.0,
            ..AdamConfig::default()
        },
    );
    let mut grads = Gradients::zeros_like(&policy.net);
    let mut tape = Tape::new();
    let mut order: Vec<usize> = (0..n).collect();
    let mut bx = Vec::new();
    let mut d_out = Vec::new();
    let lambda = config.entropy_penalty;
    // log-std moments for the Box head (plain Adam, same lr).
    let (mut m_ls, mut v_ls) = (
        vec![0.0f32; policy.log_std.len()],
        vec![0.0f32; policy.log_std.len()],
    );
    let mut t_ls = 0i32;
    for _ in 0..config.epochs {
        order.shuffle(&mut rng);
        for chunk in order.chunks(config.batch_size) {
            if stop() {
                return Err(PolicyError::Cancelled);
            }
            let b = chunk.len();
            bx.clear();
            for &r in chunk {
                bx.extend_from_slice(&x[r * obs_dim..(r + 1) * obs_dim]);
            }
            let out = policy.net.forward_train(&bx, b, &mut tape).to_vec();
            d_out.clear();
            d_out.resize(b * n_out, 0.0);
            let mut d_ls = vec![0.0f32; policy.log_std.len()];
            for (j, &r) in chunk.iter().enumerate() {
                let row = &out[j * n_out..(j + 1) * n_out];
                let drow = &mut d_out[j * n_out..(j + 1) * n_out];
                match action {
                    ActionSpace::Discrete { .. } => {
                        // CE + λH on softmax(z): ∂/∂z_i = (p_i − y_i) − λ·p_i·(ln p_i + H).
                        let mut p = row.to_vec();
                        nn::softmax_in_place(&mut p);
                        let h: f32 = -p.iter().map(|&q| q * q.max(1e-12).ln()).sum::<f32>();
                        let target = actions[r] as usize;
                        for i in 0..n_out {
                            let y = if i == target { 1.0 } else { 0.0 };
                            let dh = -p[i] * (p[i].max(1e-12).ln() + h);
                            drow[i] = ((p[i] - y) + lambda * dh) / b as f32;
                        }
                    }
                    ActionSpace::Box { .. } => {
                        // NLL of N(μ, σ²) + λ·H: ∂/∂μ = (μ − a)/σ², ∂/∂logσ = 1 − (a−μ)²/σ² + λ.
                        for i in 0..n_out {
                            let var = (2.0 * policy.log_std[i]).exp();
                            let e = row[i] - actions[r * ad + i];
                            drow[i] = e / var / b as f32;
                            d_ls[i] += (1.0 - e * e / var + lambda) / b as f32;
                        }
                    }
                }
            }
            grads.zero();
            policy.net.backward(&mut tape, &d_out, &mut grads, None);
            adam.step(&mut policy.net, &grads, config.lr);
            if !d_ls.is_empty() {
                t_ls += 1;
                for i in 0..d_ls.len() {
                    m_ls[i] = 0.9 * m_ls[i] + 0.1 * d_ls[i];
                    v_ls[i] = 0.999 * v_ls[i] + 0.001 * d_ls[i] * d_ls[i];
                    let mh = m_ls[i] / (1.0 - 0.9f32.powi(t_ls));
                    let vh = v_ls[i] / (1.0 - 0.999f32.powi(t_ls));
                    policy.log_std[i] =
                        (policy.log_std[i] - config.lr * mh / (vh.sqrt() + 1e-8)).clamp(-5.0, 2.0);
                }
            }
        }
    }
    Ok(policy)
}

/// A linear L-layer: Box `a = clip(W·s + b)`; Discrete `a = argmax(W·s + b)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinearPolicy {
    /// Row-major [rows × obs_dim], rows = Box dim or n actions.
    pub weights: Vec<f32>,
    /// [rows]
    pub bias: Vec<f32>,
    action: ActionSpace,
    obs_dim: usize,
}

impl LinearPolicy {
    /// Checks shapes against the spaces.
    pub fn new(
        weights: Vec<f32>,
        bias: Vec<f32>,
        obs_dim: usize,
        action: ActionSpace,
    ) -> Result<Self, PolicyError> {
        let rows = action.encoded_dim();
        if weights.len() != rows * obs_dim || bias.len() != rows {
            return Err(PolicyError::LinearShape {
                rows,
                cols: obs_dim,
                w: weights.len(),
                b: bias.len(),
            });
        }
        Ok(LinearPolicy {
            weights,
            bias,
            action,
            obs_dim,
        })
    }

    /// π_L(s).
    pub fn act(&self, obs: &[f32], out: &mut [f32]) {
        let rows = self.bias.len();
        let z = |r: usize| -> f32 {
            self.bias[r]
                + self.weights[r * self.obs_dim..(r + 1) * self.obs_dim]
                    .iter()
                    .zip(obs)
                    .map(|(w, x)| w * x)
                    .sum::<f32>()
        };
        match &self.action {
            ActionSpace::Discrete { .. } => {
                let mut best = (0, f32::NEG_INFINITY);
                for r in 0..rows {
                    let v = z(r);
                    if v > best.1 {
                        best = (r, v);
                    }
                }
                out[0] = best.0 as f32;
            }
            ActionSpace::Box { .. } => {
                for (r, o) in out.iter_mut().enumerate().take(rows) {
                    *o = z(r);
                }
                self.action.clip(&mut out[..rows]);
            }
        }
    }
}

/// A policy evaluated outside rsca-core: the daemon implements it for an ONNX file
/// (crate `rsca-onnx`), so the core needs neither I/O nor an inference engine.
///
/// `act` runs on the session's hot path. It must write a valid action into `out`
/// (`ActionSpace::dim()` floats: a Discrete index, or a Box action within the bounds) for any
/// finite `obs` of the length the policy was checked against, and it must not panic: an
/// implementation that fails internally writes a fallback action and counts the failure.
pub trait ExternalPolicy: Send + Sync + fmt::Debug {
    /// π_L(s) into `out`.
    fn act(&self, obs: &[f32], out: &mut [f32]);
}

/// Where an external L-layer came from: what a checkpoint stores instead of the model, so a
/// resumed session reloads the same file and can tell when it changed.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExternalSource {
    /// The file format (`"onnx"`).
    pub format: String,
    /// The path the session was opened with (as the client sent it).
    pub path: String,
    /// The file's size in bytes when it was loaded.
    pub size: u64,
    /// A 64-bit content hash of the file (FNV-1a), with `size` the change check on resume.
    pub hash: u64,
}

/// An external L-layer: its source, and the loaded evaluator once the host has bound one.
///
/// A decoded checkpoint holds only the source (the evaluator is not serialisable); the host
/// loads the file again and binds it with [`ExternalL::bind`] before the agent acts.
#[derive(Clone)]
pub struct ExternalL {
    source: ExternalSource,
    eval: Option<Arc<dyn ExternalPolicy>>,
}

impl ExternalL {
    /// A loaded policy and the source it was loaded from.
    pub fn new(source: ExternalSource, eval: Arc<dyn ExternalPolicy>) -> Self {
        ExternalL {
            source,
            eval: Some(eval),
        }
    }

    /// The source (what a checkpoint stores).
    pub fn source(&self) -> &ExternalSource {
        &self.source
    }

    /// Whether an evaluator is bound (false right after a checkpoint was decoded).
    pub fn is_bound(&self) -> bool {
        self.eval.is_some()
    }

    /// Binds a freshly loaded evaluator of the same source; refuses one loaded from a file
    /// whose path, size or hash differ (the file changed since the checkpoint).
    pub fn bind(&mut self, loaded: &ExternalL) -> Result<(), PolicyError> {
        if loaded.source != self.source {
            return Err(PolicyError::ExternalChanged {
                path: self.source.path.clone(),
                was: (self.source.size, self.source.hash),
                now: (loaded.source.size, loaded.source.hash),
            });
        }
        self.eval.clone_from(&loaded.eval);
        Ok(())
    }

    /// π_L(s). Unbound (a checkpoint decoded but not yet bound, a host bug): the Box action
    /// clipped from zero, or Discrete action 0, so the step still answers.
    pub fn act(&self, action: &ActionSpace, obs: &[f32], out: &mut [f32]) {
        match &self.eval {
            Some(e) => e.act(obs, out),
            None => {
                out.iter_mut().for_each(|x| *x = 0.0);
                if !action.is_discrete() {
                    action.clip(out);
                }
            }
        }
    }
}

impl fmt::Debug for ExternalL {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExternalL")
            .field("source", &self.source)
            .field("bound", &self.eval.is_some())
            .finish()
    }
}

/// Two external L-layers are equal when they come from the same file content (the evaluator
/// is a function of it).
impl PartialEq for ExternalL {
    fn eq(&self, other: &Self) -> bool {
        self.source == other.source
    }
}

/// The L-layer an agent uses. Internally tagged (`kind`) in human-readable formats,
/// externally tagged in binary ones (as [`ActionSpace`](crate::ActionSpace)).
#[derive(Debug, Clone, PartialEq)]
pub enum LPolicy {
    /// Distilled MLP.
    Mlp(MlpPolicy),
    /// Linear weights.
    Linear(LinearPolicy),
    /// The caller supplies the action with every step.
    Client,
    /// A policy evaluated outside the core (an ONNX file); serialised as its source only.
    External(ExternalL),
}

#[derive(Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
enum TaggedPolicy {
    Mlp(MlpPolicy),
    Linear(LinearPolicy),
    Client,
    External(ExternalSource),
}

// Variants are appended only: an older checkpoint's index means the same variant here.
#[derive(Serialize, Deserialize)]
enum BinaryPolicy {
    Mlp(MlpPolicy),
    Linear(LinearPolicy),
    Client,
    External(ExternalSource),
}

impl LPolicy {
    /// Whether this L-layer can act on states the planner's model predicts (every kind but
    /// `client`, whose actions exist only for the states the simulator sends): the planner's
    /// policy prior and tail need it.
    pub fn acts_on_states(&self) -> bool {
        !matches!(self, LPolicy::Client)
    }

    /// π_L on `n` states (`obs_dim` floats each) into `out` (`action.dim()` floats each);
    /// `client` writes nothing (see [`LPolicy::acts_on_states`]).
    pub fn act_rows(
        &self,
        action: &ActionSpace,
        states: &[f32],
        n: usize,
        scratch: &mut PolicyScratch,
        out: &mut [f32],
    ) {
        let ad = action.dim();
        let o = states.len().checked_div(n).unwrap_or(0);
        match self {
            LPolicy::Mlp(p) => p.act_rows(&states[..n * o], n, scratch, out),
            LPolicy::Linear(p) => {
                for i in 0..n {
                    p.act(&states[i * o..(i + 1) * o], &mut out[i * ad..(i + 1) * ad]);
                }
            }
            LPolicy::External(p) => {
                for i in 0..n {
                    p.act(
                        action,
                        &states[i * o..(i + 1) * o],
                        &mut out[i * ad..(i + 1) * ad],
                    );
                }
            }
            LPolicy::Client => {}
        }
    }
}

impl Serialize for LPolicy {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let hr = s.is_human_readable();
        match (self.clone(), hr) {
            (LPolicy::Mlp(p), true) => TaggedPolicy::Mlp(p).serialize(s),
            (LPolicy::Linear(p), true) => TaggedPolicy::Linear(p).serialize(s),
            (LPolicy::Client, true) => TaggedPolicy::Client.serialize(s),
            (LPolicy::External(p), true) => TaggedPolicy::External(p.source).serialize(s),
            (LPolicy::Mlp(p), false) => BinaryPolicy::Mlp(p).serialize(s),
            (LPolicy::Linear(p), false) => BinaryPolicy::Linear(p).serialize(s),
            (LPolicy::Client, false) => BinaryPolicy::Client.serialize(s),
            (LPolicy::External(p), false) => BinaryPolicy::External(p.source).serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for LPolicy {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let unbound = |source| LPolicy::External(ExternalL { source, eval: None });
        Ok(if d.is_human_readable() {
            match TaggedPolicy::deserialize(d)? {
                TaggedPolicy::Mlp(p) => LPolicy::Mlp(p),
                TaggedPolicy::Linear(p) => LPolicy::Linear(p),
                TaggedPolicy::Client => LPolicy::Client,
                TaggedPolicy::External(s) => unbound(s),
            }
        } else {
            match BinaryPolicy::deserialize(d)? {
                BinaryPolicy::Mlp(p) => LPolicy::Mlp(p),
                BinaryPolicy::Linear(p) => LPolicy::Linear(p),
                BinaryPolicy::Client => LPolicy::Client,
                BinaryPolicy::External(s) => unbound(s),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distilled_discrete_policy_imitates_a_rule() {
        // Teacher: push right iff θ + 0.5·θ̇ > 0 (a CartPole-like rule).
        let mut obs = vec![];
        let mut act = vec![];
        let mut r = ChaCha8Rng::seed_from_u64(4);
        use rand::Rng;
        for _ in 0..3000 {
            let s: [f32; 4] = std::array::from_fn(|_| r.random_range(-1.0..1.0));
            obs.extend_from_slice(&s);
            act.push(if s[2] + 0.5 * s[3] > 0.0 { 1.0 } else { 0.0 });
        }
        let space = ActionSpace::Discrete { n: 2 };
        let cfg = DistillConfig {
            lr: 3e-3,
            epochs: 30,
            ..DistillConfig::default()
        };
        let p = distill(&obs, &act, 4, &space, &cfg, 0).unwrap();
        let mut s = PolicyScratch::new();
        let mut out = [0.0];
        let mut correct = 0;
        for _ in 0..500 {
            let x: [f32; 4] = std::array::from_fn(|_| r.random_range(-1.0..1.0));
            p.act(&x, &mut s, &mut out);
            let want = if x[2] + 0.5 * x[3] > 0.0 { 1.0 } else { 0.0 };
            correct += usize::from(out[0] == want);
        }
        assert!(correct > 470, "accuracy {correct}/500");
        // The penalty makes it confident away from the boundary: low entropy.
        let h = p.entropy(&[0.0, 0.0, 0.8, 0.8], &mut s);
        assert!(h < 0.1, "entropy {h}");
    }

    #[test]
    fn distilled_box_policy_regresses_the_mean() {
        let mut obs = vec![];
        let mut act = vec![];
        let mut r = ChaCha8Rng::seed_from_u64(5);
        use rand::Rng;
        for _ in 0..2000 {
            let s: f32 = r.random_range(-1.0..1.0);
            obs.push(s);
            act.push((1.5 * s).clamp(-1.0, 1.0));
        }
        let space = ActionSpace::uniform_box(-1.0, 1.0, 1);
        let cfg = DistillConfig {
            lr: 3e-3,
            epochs: 30,
            ..DistillConfig::default()
        };
        let p = distill(&obs, &act, 1, &space, &cfg, 1).unwrap();
        let mut s = PolicyScratch::new();
        let mut out = [0.0];
        p.act(&[0.4], &mut s, &mut out);
        assert!((out[0] - 0.6).abs() < 0.1, "{}", out[0]);
        p.act(&[0.9], &mut s, &mut out);
        // The teacher saturates at 1 here, so the mean sits at the bound.
        assert!(out[0] <= 1.0 && out[0] > 0.95, "saturated: {}", out[0]);
    }

    #[test]
    fn linear_policy_and_shapes() {
        let space = ActionSpace::Discrete { n: 2 };
        let p = LinearPolicy::new(
            vec![0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            vec![0.0; 2],
            4,
            space,
        )
        .unwrap();
        let mut out = [0.0];
        p.act(&[0.0, 0.0, 0.1, 0.0], &mut out);
        assert_eq!(out[0], 1.0);
        assert!(matches!(
            LinearPolicy::new(vec![0.0; 3], vec![0.0], 4, ActionSpace::Discrete { n: 2 }),
            Err(PolicyError::LinearShape { .. })
        ));
        assert!(matches!(
            distill(
                &[],
                &[],
                4,
                &ActionSpace::Discrete { n: 2 },
                &DistillConfig::default(),
                0
            ),
            Err(PolicyError::NoData)
        ));
    }
}
