//! [`SessionSpec`]: what a client asks of the daemon for one session, its limits and its codec.
//!
//! On the wire the spec is [postcard](https://docs.rs/postcard) (serde), at most
//! [`MAX_SPEC_BYTES`] long; `docs/protocol.md` gives the byte layout. rsca-core's `ActionSpace`
//! travels as an externally tagged enum (variant index, then fields) in binary formats and keeps
//! its `{"kind": "box", …}` shape in human-readable ones (JSON, TOML).

use rsca_core::ActionSpace;
use rsca_core::gate::{GateConfig, GateError, GateKind};
use rsca_core::planner::{CemConfig, PlannerError};
use rsca_core::spec::SpaceError;
use rsca_core::task::{Task, TaskMismatch};
use rsca_core::uncertainty::Calibration;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::protocol::{ErrorCode, MAX_SPEC_BYTES};

/// Whether a named session continues the daemon's last checkpoint of its name.
///
/// On the wire a variant index (`0`, `1`, `2`), which is the encoding of protocol 2–3's
/// `bool` for `No` and `Must`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Resume {
    /// A fresh session (a checkpoint of the name, if any, is overwritten by the new one).
    #[default]
    No,
    /// Continue the checkpoint; the hello is REJECTED if there is none.
    Must,
    /// Continue the checkpoint if there is one, else start fresh; the ACCEPTED reply says
    /// which ([`ACT_FLAG_RESUMED`](crate::protocol::ACT_FLAG_RESUMED)). So the first run of a
    /// script written to resume is the same code as every later run.
    Auto,
}

impl Resume {
    /// Every value, in wire order.
    pub const ALL: [Resume; 3] = [Resume::No, Resume::Must, Resume::Auto];

    /// The name in JSON, TOML and Python (`no`, `must`, `auto`).
    pub fn name(self) -> &'static str {
        match self {
            Resume::No => "no",
            Resume::Must => "must",
            Resume::Auto => "auto",
        }
    }
}

/// The L-layer a session uses.
///
/// On the wire (postcard) an externally tagged enum: variant index `0` client, `1` linear,
/// `2` distill, `3` onnx (the path as a string). In JSON and TOML: `"client"`,
/// `{ linear = { weights = […], bias = […] } }`, `{ distill = {} }`, `{ onnx = "policy.onnx" }`.
#[derive(Debug, Clone, PartialEq)]
pub enum LLayerSpec {
    /// The client sends its own policy's action with every RESET and non-final STEP.
    Client,
    /// `a = clip(W·s + b)` (Box) or `argmax(W·s + b)` (Discrete).
    Linear {
        /// Row-major `[rows × obs_dim]`, rows = Box dimension or Discrete `n`.
        weights: Vec<f32>,
        /// `[rows]`.
        bias: Vec<f32>,
    },
    /// [project] The daemon learns the L-layer (SPEC §5): after the warm-up fit, CEM acts and
    /// labels `distill_steps` states, then `dagger_rounds` DAgger rounds of as many steps in
    /// which the MLP so far acts and CEM labels; after each round an MLP [64, 64] is distilled
    /// from every pair so far (imitation + λ·H, λ = 0.01, Adam 3e-4, batch 64, `epochs`
    /// epochs; rsca-core's `dagger`, the lab's pre-training's implementation). Then the gate
    /// starts with it (after the calibration window under `calibration = "nominal"`). The
    /// warm-up acts with the client's action when it sends one, else at random. In JSON/TOML
    /// every field may be left out (`{"distill": {}}`): the defaults below. Index 2 on the
    /// wire in protocol 6.
    Distill {
        /// Labelled steps per round, 1 ..= 1,000,000; 3000 (rsca-lab's `distill_steps`).
        distill_steps: u32,
        /// DAgger rounds after round 0, ≤ 16; 2 (rsca-lab's `dagger_rounds`).
        dagger_rounds: u32,
        /// Epochs over the pairs at each round's fit, 1 ..= 1000; 40 (rsca-core's
        /// `DistillConfig::epochs`).
        epochs: u32,
    },
    /// An ONNX policy file the daemon loads and evaluates itself (protocol 6, index 3 on the
    /// wire). The path is opened by the daemon: absolute, or relative to the daemon's working directory (the
    /// Python client sends absolute paths). Never the file's bytes: a hello stays small.
    Onnx {
        /// The file's path.
        path: String,
    },
}

/// [`LLayerSpec::Distill`]'s default `distill_steps`.
pub const DEFAULT_DISTILL_STEPS: u32 = 3000;
/// [`LLayerSpec::Distill`]'s default `dagger_rounds`.
pub const DEFAULT_DAGGER_ROUNDS: u32 = 2;
/// [`LLayerSpec::Distill`]'s default `epochs`.
pub const DEFAULT_DISTILL_EPOCHS: u32 = 40;
/// Largest [`LLayerSpec::Distill`] `distill_steps`.
pub const MAX_DISTILL_STEPS: u32 = 1_000_000;
/// Largest [`LLayerSpec::Distill`] `dagger_rounds`.
pub const MAX_DAGGER_ROUNDS: u32 = 16;
/// Largest [`LLayerSpec::Distill`] `epochs`.
pub const MAX_DISTILL_EPOCHS: u32 = 1000;
/// Largest [`LLayerSpec::Distill`] last-round fit, in pair-epochs (`distill_steps` ×
/// (`dagger_rounds` + 1) × `epochs`): 10^8, minutes of one trainer thread, so that one
/// session's distillation cannot hold a trainer thread the other sessions need for hours.
/// The defaults are 360,000.
pub const MAX_DISTILL_PAIR_EPOCHS: u64 = 100_000_000;

fn default_distill_steps() -> u32 {
    DEFAULT_DISTILL_STEPS
}
fn default_dagger_rounds() -> u32 {
    DEFAULT_DAGGER_ROUNDS
}
fn default_distill_epochs() -> u32 {
    DEFAULT_DISTILL_EPOCHS
}

/// Longest ONNX path a spec may carry, in bytes (Linux's `PATH_MAX`).
pub const MAX_ONNX_PATH_BYTES: usize = 4096;

// The wire form: derived, so each variant's index is its position (append only).
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum BinaryLLayer {
    Client,
    Linear {
        weights: Vec<f32>,
        bias: Vec<f32>,
    },
    Distill {
        distill_steps: u32,
        dagger_rounds: u32,
        epochs: u32,
    },
    Onnx {
        path: String,
    },
}

// The human form: `{ onnx = "policy.onnx" }` reads better in a TOML file than a table.
#[derive(Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
enum HumanLLayer {
    Client,
    Linear {
        weights: Vec<f32>,
        bias: Vec<f32>,
    },
    Distill {
        #[serde(default = "default_distill_steps")]
        distill_steps: u32,
        #[serde(default = "default_dagger_rounds")]
        dagger_rounds: u32,
        #[serde(default = "default_distill_epochs")]
        epochs: u32,
    },
    Onnx(String),
}

impl Serialize for LLayerSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let l = self.clone();
        if s.is_human_readable() {
            match l {
                LLayerSpec::Client => HumanLLayer::Client,
                LLayerSpec::Linear { weights, bias } => HumanLLayer::Linear { weights, bias },
                LLayerSpec::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                } => HumanLLayer::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                },
                LLayerSpec::Onnx { path } => HumanLLayer::Onnx(path),
            }
            .serialize(s)
        } else {
            match l {
                LLayerSpec::Client => BinaryLLayer::Client,
                LLayerSpec::Linear { weights, bias } => BinaryLLayer::Linear { weights, bias },
                LLayerSpec::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                } => BinaryLLayer::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                },
                LLayerSpec::Onnx { path } => BinaryLLayer::Onnx { path },
            }
            .serialize(s)
        }
    }
}

impl<'de> Deserialize<'de> for LLayerSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Ok(if d.is_human_readable() {
            match HumanLLayer::deserialize(d)? {
                HumanLLayer::Client => LLayerSpec::Client,
                HumanLLayer::Linear { weights, bias } => LLayerSpec::Linear { weights, bias },
                HumanLLayer::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                } => LLayerSpec::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                },
                HumanLLayer::Onnx(path) => LLayerSpec::Onnx { path },
            }
        } else {
            match BinaryLLayer::deserialize(d)? {
                BinaryLLayer::Client => LLayerSpec::Client,
                BinaryLLayer::Linear { weights, bias } => LLayerSpec::Linear { weights, bias },
                BinaryLLayer::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                } => LLayerSpec::Distill {
                    distill_steps,
                    dagger_rounds,
                    epochs,
                },
                BinaryLLayer::Onnx { path } => LLayerSpec::Onnx { path },
            }
        })
    }
}

impl LLayerSpec {
    /// The distilled L-layer with its defaults.
    pub fn distill() -> LLayerSpec {
        LLayerSpec::Distill {
            distill_steps: DEFAULT_DISTILL_STEPS,
            dagger_rounds: DEFAULT_DAGGER_ROUNDS,
            epochs: DEFAULT_DISTILL_EPOCHS,
        }
    }
}

/// One session's configuration, sent in the hello.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionSpec {
    /// Observation dimension (floats per observation).
    pub obs_dim: u32,
    /// The action space.
    pub action: ActionSpace,
    /// The planner's reward and termination.
    pub task: Task,
    /// The gate.
    pub gate: GateConfig,
    /// The CEM planner.
    pub planner: CemConfig,
    /// The L-layer.
    pub l_layer: LLayerSpec,
    /// Seed of the session's random streams.
    pub seed: u64,
    /// A name for checkpoints and monitors (`[A-Za-z0-9_.-]`, ≤ 64 bytes, not starting with `.`).
    pub name: Option<String>,
    /// Sessions with the same model group share one ensemble (same charset as `name`).
    pub model_group: Option<String>,
    /// Per-step deadline in µs; a plan that would overrun answers early and counts a miss.
    pub deadline_us: Option<u32>,
    /// Transitions collected before the session's ensemble is first fitted; 1000.
    pub warmup_steps: u32,
    /// With `gate.calibration = "nominal"`: decisions after the warm-up fit in which the
    /// L-layer keeps acting while the gate's signals are recorded; the nominal reference is
    /// then measured on them (rsca-core's `AgentConfig::calibration_steps`: the states the gate
    /// will see, the model as it learns online), and only then does the gate start. 0: the
    /// reference of the fit's validation split, at once. Ignored under `calibration = "none"`;
    /// 5000.
    pub calibration_steps: u32,
    /// Online ensemble update every this many steps; 10.
    pub train_every: u32,
    /// Replay buffer capacity; 10,000.
    pub replay_capacity: u32,
    /// Std of the noise added to observations before U is measured (§5.6); 0.
    pub obs_noise: f32,
    /// Train inside the step (the warm-up fit and every online update) instead of on the
    /// daemon's trainer threads: slower steps, but the decisions are then a function of the
    /// messages alone, equal to an in-process `RscaAgent`'s; false.
    pub inline_training: bool,
    /// Continue the named session from the daemon's last checkpoint of `name`: `must` (the
    /// daemon refuses the hello if it keeps no checkpoint of that name), `auto` (start fresh if
    /// it keeps none) or `no`; `no`.
    pub resume: Resume,
}

impl Default for SessionSpec {
    fn default() -> Self {
        SessionSpec::new(4, ActionSpace::Discrete { n: 2 }, Task::Cartpole)
    }
}

impl SessionSpec {
    /// A spec with SPEC.md's defaults for everything but the shapes and the task.
    pub fn new(obs_dim: u32, action: ActionSpace, task: Task) -> Self {
        SessionSpec {
            obs_dim,
            action,
            task,
            gate: GateConfig::default(),
            planner: CemConfig::default(),
            l_layer: LLayerSpec::Client,
            seed: 0,
            name: None,
            model_group: None,
            deadline_us: None,
            warmup_steps: rsca_core::lifecycle::DAEMON_WARMUP_STEPS as u32,
            calibration_steps: 5000,
            train_every: 10,
            replay_capacity: 10_000,
            obs_noise: 0.0,
            inline_training: false,
            resume: Resume::No,
        }
    }

    /// Checks everything against the protocol and `limits`; never panics.
    pub fn validate(&self, limits: &Limits) -> Result<(), SpecError> {
        if self.obs_dim == 0 {
            return Err(SpaceError::EmptyObservation.into());
        }
        let obs_dim = self.obs_dim as usize;
        limit("obs_dim", obs_dim as u64, limits.max_obs_dim as u64)?;
        // Bound the sizes before validate() walks the bounds.
        let (dim, encoded) = match &self.action {
            ActionSpace::Discrete { n } => (1, *n),
            ActionSpace::Box { low, high } => (low.len().max(high.len()), low.len()),
        };
        limit("action dimension", dim as u64, limits.max_action_dim as u64)?;
        limit(
            "encoded action dimension",
            encoded as u64,
            limits.max_action_dim as u64,
        )?;
        self.action.validate()?;
        self.task.check(obs_dim, &self.action)?;
        self.gate.validate()?;
        if self.gate.kind == GateKind::Entropy {
            return Err(SpecError::Unsupported(
                "entropy gating needs a distilled MLP L-layer, which a session spec cannot carry",
            ));
        }
        self.planner.validate()?;
        let p = &self.planner;
        limit("planner.samples", p.samples as u64, limits.max_cem_samples)?;
        limit(
            "planner.iterations",
            p.iterations as u64,
            limits.max_cem_iterations,
        )?;
        limit("planner.horizon", p.horizon as u64, limits.max_cem_horizon)?;
        if let LLayerSpec::Linear { weights, bias } = &self.l_layer {
            let rows = self.action.encoded_dim();
            if weights.len() != rows * obs_dim || bias.len() != rows {
                return Err(SpecError::LinearShape {
                    rows,
                    cols: obs_dim,
                    weights: weights.len(),
                    bias: bias.len(),
                });
            }
            if !weights.iter().chain(bias).all(|x| x.is_finite()) {
                return Err(SpecError::OutOfRange {
                    field: "l_layer",
                    why: "linear weights and bias must be finite",
                });
            }
        }
        if let LLayerSpec::Distill {
            distill_steps,
            dagger_rounds,
            epochs,
        } = self.l_layer
        {
            if distill_steps == 0 || distill_steps > MAX_DISTILL_STEPS {
                return Err(SpecError::OutOfRange {
                    field: "l_layer.distill_steps",
                    why: "must be in 1 ..= 1,000,000",
                });
            }
            if dagger_rounds > MAX_DAGGER_ROUNDS {
                return Err(SpecError::OutOfRange {
                    field: "l_layer.dagger_rounds",
                    why: "must be <= 16",
                });
            }
            if epochs == 0 || epochs > MAX_DISTILL_EPOCHS {
                return Err(SpecError::OutOfRange {
                    field: "l_layer.epochs",
                    why: "must be in 1 ..= 1000",
                });
            }
            let work =
                u64::from(distill_steps) * (u64::from(dagger_rounds) + 1) * u64::from(epochs);
            if work > MAX_DISTILL_PAIR_EPOCHS {
                return Err(SpecError::OutOfRange {
                    field: "l_layer",
                    why: "distill_steps x (dagger_rounds + 1) x epochs must be <= 100,000,000",
                });
            }
        }
        if let LLayerSpec::Onnx { path } = &self.l_layer {
            limit(
                "l_layer onnx path (bytes)",
                path.len() as u64,
                MAX_ONNX_PATH_BYTES as u64,
            )?;
            if path.is_empty() || path.contains('\0') {
                return Err(SpecError::OutOfRange {
                    field: "l_layer",
                    why: "an onnx path must be non-empty and contain no NUL byte",
                });
            }
        }
        for (field, s) in [("name", &self.name), ("model_group", &self.model_group)] {
            if let Some(s) = s {
                check_label(field, s, limits.max_string_bytes)?;
            }
        }
        if self.resume != Resume::No && self.name.is_none() {
            return Err(SpecError::OutOfRange {
                field: "resume",
                why: "needs a session name",
            });
        }
        if let Some(d) = self.deadline_us {
            if d == 0 {
                return Err(SpecError::OutOfRange {
                    field: "deadline_us",
                    why: "must be >= 1 when set",
                });
            }
            limit(
                "deadline_us",
                u64::from(d),
                u64::from(limits.max_deadline_us),
            )?;
        }
        if self.train_every == 0 {
            return Err(SpecError::OutOfRange {
                field: "train_every",
                why: "must be >= 1",
            });
        }
        if self.replay_capacity == 0 {
            return Err(SpecError::OutOfRange {
                field: "replay_capacity",
                why: "must be >= 1",
            });
        }
        limit(
            "replay_capacity",
            u64::from(self.replay_capacity),
            u64::from(limits.max_replay_capacity),
        )?;
        limit(
            "warmup_steps",
            u64::from(self.warmup_steps),
            u64::from(limits.max_warmup_steps),
        )?;
        limit(
            "calibration_steps",
            u64::from(self.calibration_steps),
            u64::from(limits.max_calibration_steps),
        )?;
        limit(
            "session memory (floats)",
            self.memory_floats(),
            limits.max_session_floats,
        )?;
        if !(self.obs_noise.is_finite() && self.obs_noise >= 0.0) {
            return Err(SpecError::OutOfRange {
                field: "obs_noise",
                why: "must be finite and >= 0",
            });
        }
        Ok(())
    }

    /// The session's declared buffers in floats: replay (capacity × (2·obs_dim + action_dim +
    /// 4)), planner (N × H × (obs_dim + action_dim)), the calibration window
    /// ([`SessionSpec::calibration_floats`]) and a distillation's pairs
    /// ([`SessionSpec::distill_floats`]). What [`Limits::max_session_floats`] bounds per
    /// session, and what a daemon's memory budget sums over its sessions.
    pub fn memory_floats(&self) -> u64 {
        let (o, ad) = (u64::from(self.obs_dim), self.action.dim() as u64);
        let replay = u64::from(self.replay_capacity).saturating_mul(2 * o + ad + 4);
        let planner = (self.planner.samples as u64)
            .saturating_mul(self.planner.horizon as u64)
            .saturating_mul(o + ad);
        replay
            .saturating_add(planner)
            .saturating_add(self.calibration_floats())
            .saturating_add(self.distill_floats())
    }

    /// Floats a distilling session reserves for its (state, label) pairs when it is built:
    /// `distill_steps × (dagger_rounds + 1)` rows of obs_dim + action_dim (0 for the other
    /// L-layers).
    pub fn distill_floats(&self) -> u64 {
        match self.l_layer {
            LLayerSpec::Distill {
                distill_steps,
                dagger_rounds,
                ..
            } => u64::from(distill_steps)
                .saturating_mul(u64::from(dagger_rounds) + 1)
                .saturating_mul(u64::from(self.obs_dim) + self.action.dim() as u64),
            _ => 0,
        }
    }

    /// Floats the agent reserves for its calibration window when it is built: per recorded
    /// transition its disagreement (an `f32`) and, per observation dimension, its residual
    /// and the members' variance (two `f64`, two floats each). Only a session that opens a
    /// window reserves it: nominal calibration and a warm-up fit of its own (`warmup_steps`
    /// > 0, which a daemon requires anyway).
    pub fn calibration_floats(&self) -> u64 {
        let opens_window = self.gate.calibration == Calibration::Nominal && self.warmup_steps > 0;
        if !opens_window {
            return 0;
        }
        u64::from(self.calibration_steps).saturating_mul(1 + 4 * u64::from(self.obs_dim))
    }

    /// The postcard encoding, at most [`MAX_SPEC_BYTES`] long.
    pub fn encode(&self) -> Result<Vec<u8>, SpecError> {
        let bytes =
            postcard::to_allocvec(self).map_err(|e| SpecError::Undecodable(e.to_string()))?;
        if bytes.len() > MAX_SPEC_BYTES {
            return Err(SpecError::TooLarge(bytes.len()));
        }
        Ok(bytes)
    }

    /// Decodes a hello's spec bytes: bounded, no trailing bytes; never panics.
    pub fn decode(bytes: &[u8]) -> Result<Self, SpecError> {
        if bytes.len() > MAX_SPEC_BYTES {
            return Err(SpecError::TooLarge(bytes.len()));
        }
        let (spec, rest) = postcard::take_from_bytes::<SessionSpec>(bytes)
            .map_err(|e| SpecError::Undecodable(e.to_string()))?;
        if !rest.is_empty() {
            return Err(SpecError::Undecodable(format!(
                "{} trailing bytes after the spec",
                rest.len()
            )));
        }
        Ok(spec)
    }
}

/// Upper bounds the daemon enforces on a spec (defaults: the protocol's own maxima).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Limits {
    /// Largest `obs_dim`; 1024.
    pub max_obs_dim: u32,
    /// Largest action dimension, and largest Discrete `n`; 64 (rsca-core's `MAX_ACTION_DIM`).
    pub max_action_dim: u32,
    /// Longest `name` / `model_group`, bytes; 64.
    pub max_string_bytes: u32,
    /// Largest `replay_capacity`; 1,000,000.
    pub max_replay_capacity: u32,
    /// Largest `warmup_steps`; 1,000,000.
    pub max_warmup_steps: u32,
    /// Largest `calibration_steps`; 1,000,000.
    pub max_calibration_steps: u32,
    /// Largest `deadline_us`; 10 s.
    pub max_deadline_us: u32,
    /// Largest CEM sample count N; 4096.
    pub max_cem_samples: u64,
    /// Largest CEM iteration count I; 64.
    pub max_cem_iterations: u64,
    /// Largest CEM horizon H; 256.
    pub max_cem_horizon: u64,
    /// Largest memory of one session's replay buffer, planner buffers and calibration window,
    /// in floats (replay: capacity × (2·obs_dim + action_dim + 4); planner: N × H × (obs_dim +
    /// action dimension); window: [`SessionSpec::calibration_floats`]); 2^26 (256 MiB). The
    /// per-field maxima alone would allow gigabytes.
    pub max_session_floats: u64,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_obs_dim: 1024,
            max_action_dim: rsca_core::agent::MAX_ACTION_DIM as u32,
            max_string_bytes: 64,
            max_replay_capacity: 1_000_000,
            max_warmup_steps: 1_000_000,
            max_calibration_steps: 1_000_000,
            max_deadline_us: 10_000_000,
            max_cem_samples: 4096,
            max_cem_iterations: 64,
            max_cem_horizon: 256,
            max_session_floats: 1 << 26,
        }
    }
}

/// Everything that can be wrong with a spec.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SpecError {
    /// The bytes are not a postcard-encoded spec (or have trailing bytes).
    #[error("spec undecodable: {0}")]
    Undecodable(String),
    /// The encoding is longer than `MAX_SPEC_BYTES`.
    #[error("spec is {0} bytes, the limit is {MAX_SPEC_BYTES}")]
    TooLarge(usize),
    /// The action space or observation dimension is malformed.
    #[error("spec spaces: {0}")]
    Space(#[from] SpaceError),
    /// The task does not fit the spaces.
    #[error("spec task: {0}")]
    Task(#[from] TaskMismatch),
    /// Gate parameters.
    #[error("spec gate: {0}")]
    Gate(#[from] GateError),
    /// Planner parameters.
    #[error("spec planner: {0}")]
    Planner(#[from] PlannerError),
    /// A size above the daemon's limit.
    #[error("spec {field} is {got}, the limit is {max}")]
    Limit {
        /// which value
        field: &'static str,
        /// its value
        got: u64,
        /// the limit
        max: u64,
    },
    /// Linear L-layer weights of the wrong shape.
    #[error(
        "linear L-layer needs {rows}x{cols} weights and {rows} biases, got {weights} and {bias}"
    )]
    LinearShape {
        /// output rows (Box dimension or Discrete n)
        rows: usize,
        /// obs_dim
        cols: usize,
        /// weights given
        weights: usize,
        /// biases given
        bias: usize,
    },
    /// A value outside its range.
    #[error("spec {field}: {why}")]
    OutOfRange {
        /// which field
        field: &'static str,
        /// the rule it breaks
        why: &'static str,
    },
    /// A combination the daemon cannot host.
    #[error("spec unsupported: {0}")]
    Unsupported(&'static str),
}

impl SpecError {
    /// The error code a daemon answers this with.
    pub fn code(&self) -> ErrorCode {
        match self {
            SpecError::Undecodable(_) => ErrorCode::SpecUndecodable,
            SpecError::TooLarge(_) => ErrorCode::SpecTooLarge,
            _ => ErrorCode::SpecInvalid,
        }
    }
}

fn limit(field: &'static str, got: u64, max: u64) -> Result<(), SpecError> {
    if got > max {
        Err(SpecError::Limit { field, got, max })
    } else {
        Ok(())
    }
}

fn check_label(field: &'static str, s: &str, max: u32) -> Result<(), SpecError> {
    limit(field, s.len() as u64, u64::from(max))?;
    let ok = !s.is_empty()
        && !s.starts_with('.')
        && s.bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'));
    if ok {
        Ok(())
    } else {
        Err(SpecError::OutOfRange {
            field,
            why: "must be non-empty [A-Za-z0-9_.-], not starting with '.'",
        })
    }
}

/// The action space as it travels in binary formats: externally tagged (postcard cannot
/// decode rsca-core's internally tagged enum).
#[cfg(test)]
mod tests {
    use super::*;

    fn pendulum() -> SessionSpec {
        let mut s = SessionSpec::new(3, ActionSpace::uniform_box(-2.0, 2.0, 1), Task::Pendulum);
        s.l_layer = LLayerSpec::Linear {
            weights: vec![0.1, 0.2, 0.3],
            bias: vec![0.0],
        };
        s.name = Some("pend-1".into());
        s.deadline_us = Some(5000);
        s
    }

    #[test]
    fn round_trips_through_postcard() {
        for s in [SessionSpec::default(), pendulum()] {
            s.validate(&Limits::default()).unwrap();
            let b = s.encode().unwrap();
            assert!(b.len() < 256, "{} bytes", b.len());
            assert_eq!(SessionSpec::decode(&b).unwrap(), s);
        }
    }

    #[test]
    fn the_session_defaults_are_the_agent_s() {
        // A spec's warm-up and calibration window default to rsca-core's, so that a client
        // that leaves them out gets what an in-process agent would.
        let (s, a) = (
            SessionSpec::default(),
            rsca_core::agent::AgentConfig::default(),
        );
        assert_eq!(s.calibration_steps as usize, a.calibration_steps);
        assert_eq!(s.train_every as usize, a.train_every);
        assert_eq!(s.replay_capacity as usize, a.replay_capacity);
        // JSON without the field (a client of this protocol that leaves it out) gets it too.
        let mut j = serde_json::to_value(pendulum_finite()).unwrap();
        j.as_object_mut().unwrap().remove("calibration_steps");
        let back: SessionSpec = serde_json::from_value(j).unwrap();
        assert_eq!(back.calibration_steps, 5000);
    }

    /// [`pendulum`] with a finite shock threshold (JSON has no infinity).
    fn pendulum_finite() -> SessionSpec {
        let mut s = pendulum();
        s.gate.theta_shock = 1e9;
        s
    }

    #[test]
    fn json_keeps_core_shape() {
        let mut s = pendulum();
        // JSON has no infinity (serde_json writes null): use a finite shock threshold.
        s.gate.theta_shock = 1e9;
        let j = serde_json::to_string(&s).unwrap();
        assert!(j.contains("\"kind\":\"box\""), "{j}");
        assert_eq!(serde_json::from_str::<SessionSpec>(&j).unwrap(), s);
    }

    #[test]
    fn rejects_bad_specs() {
        let l = Limits::default();
        let mut s = pendulum();
        s.task = Task::Cartpole;
        assert!(matches!(s.validate(&l), Err(SpecError::Task(_))));
        let mut s = pendulum();
        s.action = ActionSpace::Box {
            low: vec![1.0],
            high: vec![0.0],
        };
        assert!(matches!(s.validate(&l), Err(SpecError::Space(_))));
        let mut s = pendulum();
        s.gate.beta = 2.0;
        assert!(matches!(s.validate(&l), Err(SpecError::Gate(_))));
        let mut s = pendulum();
        s.planner.samples = 1_000_000;
        assert!(matches!(s.validate(&l), Err(SpecError::Limit { .. })));
        // Each size within its own maximum, together 8 GiB of replay: refused.
        let mut s = SessionSpec::new(1024, ActionSpace::Discrete { n: 2 }, Task::Learned);
        // Without a calibration window (counted by its own test below).
        s.gate.calibration = Calibration::None;
        s.replay_capacity = 1_000_000;
        assert!(matches!(
            s.validate(&l),
            Err(SpecError::Limit { field: "session memory (floats)", got, max }) if got == 1_000_000 * (2048 + 1 + 4) + 50 * 10 * (1024 + 1) && max == 1 << 26
        ));
        s.replay_capacity = 30_000;
        assert!(s.validate(&l).is_ok());
        let mut s = pendulum();
        s.l_layer = LLayerSpec::Linear {
            weights: vec![0.0; 2],
            bias: vec![0.0],
        };
        assert!(matches!(s.validate(&l), Err(SpecError::LinearShape { .. })));
        let mut s = pendulum();
        s.name = Some("../etc".into());
        assert!(matches!(s.validate(&l), Err(SpecError::OutOfRange { .. })));
        let mut s = pendulum();
        s.name = Some("x".repeat(65));
        assert!(matches!(s.validate(&l), Err(SpecError::Limit { .. })));
        let mut s = SessionSpec::new(2000, ActionSpace::Discrete { n: 2 }, Task::Learned);
        assert!(matches!(s.validate(&l), Err(SpecError::Limit { .. })));
        s.obs_dim = 0;
        assert!(matches!(s.validate(&l), Err(SpecError::Space(_))));
        let s = SessionSpec::new(4, ActionSpace::Discrete { n: 1 << 40 }, Task::Learned);
        assert!(matches!(s.validate(&l), Err(SpecError::Limit { .. })));
    }

    #[test]
    fn decode_rejects_garbage_and_oversize() {
        assert!(matches!(
            SessionSpec::decode(&[0xff; 10]),
            Err(SpecError::Undecodable(_))
        ));
        assert!(matches!(
            SessionSpec::decode(&vec![0; MAX_SPEC_BYTES + 1]),
            Err(SpecError::TooLarge(_))
        ));
        let mut b = SessionSpec::default().encode().unwrap();
        b.push(0);
        assert!(matches!(
            SessionSpec::decode(&b),
            Err(SpecError::Undecodable(_))
        ));
    }
}

#[cfg(test)]
mod golden {
    use super::*;
    use rsca_core::uncertainty::{Calibration, Signal};

    /// The bytes `docs/protocol.md` shows: [`documented`].
    const DOCUMENTED_SPEC: &str = "04 00 02 00 00 cd cc cc cc cc cc ec 3f 00 00 00 00 00 00 e0 3f \
        00 00 00 00 00 00 24 40 00 00 00 00 00 00 00 f0 7f 00 00 00 00 00 00 14 40 33 33 33 \
        33 33 33 e3 3f 9a 99 99 99 99 99 d9 3f 00 00 00 00 00 00 00 e0 3f 00 00 ae 47 e1 7a \
        14 ae ef 3f 00 32 0a 03 0a 00 00 80 3f 66 66 66 3f cd cc 4c 3d 04 cd cc cc 3d 0a 01 01 \
        00 00 00 00 00 00 e8 07 e8 07 0a 90 4e 00 00 00 00 00 00";

    /// Where `gate.selection` sits (after obs_dim, the action space, the task, the gate kind,
    /// β, τ and k).
    const SELECTION_AT: usize = 29;
    /// Where `gate.signal`, `gate.calibration` and `gate.quantile` sit in a spec with the
    /// documented shapes (obs 4, Discrete(2), cartpole): after 71 bytes of fixed-size fields.
    const SIGNAL_AT: usize = 71;
    const CALIBRATION_AT: usize = 72;
    const QUANTILE_AT: usize = 73;
    /// Where `gate.episode_probe` sits in it (protocol 10).
    const PROBE_AT: usize = 81;
    /// Where `warmup_steps` and `calibration_steps` (each 1000: the varint `e8 07`) sit in it.
    const WARMUP_AT: usize = 112;
    const CALIBRATION_STEPS_AT: usize = 114;
    /// Where the L-layer's variant index sits in it (`00`: client).
    const L_LAYER_AT: usize = 107;

    /// The documented example: `SessionSpec::default()` with the paper's gate input spelled
    /// out (disagreement, no calibration, q = 0.99, sampled selection, no episode probe) and a
    /// calibration
    /// window of 1000, so that the example stays true when the project changes its defaults.
    /// (Also the paper's gate: [`GateConfig::paper`] with q = 0.99.)
    fn documented() -> SessionSpec {
        let mut s = SessionSpec::default();
        s.gate.signal = Signal::Disagreement;
        s.gate.calibration = Calibration::None;
        s.gate.quantile = 0.99;
        s.gate.selection = rsca_core::gate::Selection::Sample;
        s.gate.episode_probe = false;
        s.calibration_steps = 1000;
        s
    }

    fn documented_bytes() -> Vec<u8> {
        DOCUMENTED_SPEC
            .split_whitespace()
            .map(|h| u8::from_str_radix(h, 16).unwrap())
            .collect()
    }

    #[test]
    fn the_documented_spec_encoding_is_true() {
        let want = documented_bytes();
        assert_eq!(documented().encode().unwrap(), want);
        assert_eq!(want.len(), 125);
        assert_eq!(SessionSpec::decode(&want).unwrap(), documented());
    }

    #[test]
    fn the_default_spec_differs_from_the_example_only_in_the_default_gate_and_window() {
        // Whatever GateConfig::default() says: the example's bytes with its three values.
        let g = GateConfig::default();
        let mut want = documented_bytes();
        want[SIGNAL_AT] = Signal::ALL.iter().position(|&s| s == g.signal).unwrap() as u8;
        want[CALIBRATION_AT] = Calibration::ALL
            .iter()
            .position(|&c| c == g.calibration)
            .unwrap() as u8;
        want[QUANTILE_AT..QUANTILE_AT + 8].copy_from_slice(&g.quantile.to_le_bytes());
        want[PROBE_AT] = u8::from(g.episode_probe);
        want[SELECTION_AT] = match g.selection {
            rsca_core::gate::Selection::Sample => 0,
            rsca_core::gate::Selection::Threshold => 1,
        };
        // The default window as a two-byte varint (any value in 128..16384 is two bytes).
        let c = SessionSpec::default().calibration_steps;
        assert!((128..16384).contains(&c), "{c}");
        want[CALIBRATION_STEPS_AT] = (c & 0x7f) as u8 | 0x80;
        want[CALIBRATION_STEPS_AT + 1] = (c >> 7) as u8;
        assert_eq!(SessionSpec::default().encode().unwrap(), want);
    }

    /// `LLayerSpec::Distill`'s variant index in protocol 6 (docs/protocol.md).
    const DISTILL_INDEX: u8 = 2;
    /// `LLayerSpec::Onnx`'s variant index in protocol 6 (docs/protocol.md).
    const ONNX_INDEX: u8 = 3;

    #[test]
    fn the_distill_l_layer_travels_as_its_index_and_three_varints() {
        let mut s = documented();
        s.l_layer = LLayerSpec::distill();
        let mut want = documented_bytes();
        assert_eq!(want[L_LAYER_AT], 0);
        // The index, then distill_steps 3000 (b8 17), dagger_rounds 2, epochs 40 (28).
        want.splice(
            L_LAYER_AT..=L_LAYER_AT,
            [DISTILL_INDEX, 0xb8, 0x17, 0x02, 0x28],
        );
        assert_eq!(s.encode().unwrap(), want);
        assert_eq!(SessionSpec::decode(&want).unwrap(), s);
        // In JSON every field may be left out.
        let json = serde_json::json!({"distill": {}});
        let l: LLayerSpec = serde_json::from_value(json).unwrap();
        assert_eq!(l, LLayerSpec::distill());
        assert_eq!(s.validate(&Limits::default()), Ok(()));
        for (bad, field) in [
            ((0, 2, 40), "l_layer.distill_steps"),
            ((10, 17, 40), "l_layer.dagger_rounds"),
            ((10, 2, 0), "l_layer.epochs"),
            ((1_000_000, 16, 1000), "l_layer"),
        ] {
            s.l_layer = LLayerSpec::Distill {
                distill_steps: bad.0,
                dagger_rounds: bad.1,
                epochs: bad.2,
            };
            assert!(
                matches!(s.validate(&Limits::default()), Err(SpecError::OutOfRange { field: f, .. }) if f == field),
                "{field}"
            );
        }
    }

    #[test]
    fn resume_travels_as_its_variant_index_in_the_last_byte() {
        // `no` and `must` are the bytes of protocol 2–3's `false` and `true`.
        for (i, r) in Resume::ALL.into_iter().enumerate() {
            let mut s = documented();
            s.name = Some("n".into());
            s.resume = r;
            let b = s.encode().unwrap();
            assert_eq!(*b.last().unwrap(), i as u8);
            assert_eq!(SessionSpec::decode(&b).unwrap(), s);
            let json = serde_json::to_value(&s).unwrap();
            assert_eq!(json["resume"], r.name());
        }
        let mut s = documented();
        s.resume = Resume::Auto;
        assert!(matches!(
            s.validate(&Limits::default()),
            Err(SpecError::OutOfRange {
                field: "resume",
                ..
            })
        ));
    }

    #[test]
    fn an_onnx_l_layer_travels_as_its_index_then_its_path() {
        let mut s = documented();
        s.l_layer = LLayerSpec::Onnx {
            path: "p.onnx".into(),
        };
        let b = s.encode().unwrap();
        // The client L-layer's single byte `00` becomes the index, the length 6, the path.
        let mut want = documented_bytes();
        let at = L_LAYER_AT;
        assert_eq!(want[at], 0);
        want.splice(
            at..at + 1,
            [ONNX_INDEX, 6, b'p', b'.', b'o', b'n', b'n', b'x'],
        );
        assert_eq!(b, want);
        assert_eq!(SessionSpec::decode(&b).unwrap(), s);
        assert!(s.validate(&Limits::default()).is_ok());
        // JSON and TOML: `{ onnx = "p.onnx" }`.
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["l_layer"], serde_json::json!({"onnx": "p.onnx"}));
        // (The whole spec does not round-trip through JSON: theta_shock's +inf is null.)
        let back: LLayerSpec = serde_json::from_value(json["l_layer"].clone()).unwrap();
        assert_eq!(back, s.l_layer);
        for bad in [
            String::new(),
            "a\0b".into(),
            "x".repeat(MAX_ONNX_PATH_BYTES + 1),
        ] {
            s.l_layer = LLayerSpec::Onnx { path: bad };
            assert!(s.validate(&Limits::default()).is_err());
        }
    }

    #[test]
    fn signal_and_calibration_travel_as_their_variant_index() {
        for (i, signal) in Signal::ALL.into_iter().enumerate() {
            for (j, calibration) in Calibration::ALL.into_iter().enumerate() {
                let mut s = documented();
                s.gate.signal = signal;
                s.gate.calibration = calibration;
                s.gate.quantile = 0.95;
                let b = s.encode().unwrap();
                assert_eq!((b[SIGNAL_AT], b[CALIBRATION_AT]), (i as u8, j as u8));
                assert_eq!(b[QUANTILE_AT..QUANTILE_AT + 8], 0.95f64.to_le_bytes());
                assert_eq!(SessionSpec::decode(&b).unwrap(), s);
            }
        }
        // The names of the human-readable encodings (JSON, TOML) are rsca-core's.
        let mut s = documented();
        s.gate.signal = Signal::Combined;
        s.gate.calibration = Calibration::Nominal;
        s.gate.theta_shock = 1e9;
        let j = serde_json::to_string(&s).unwrap();
        assert!(
            j.contains("\"signal\":\"combined\"") && j.contains("\"calibration\":\"nominal\""),
            "{j}"
        );
    }

    #[test]
    fn an_unknown_signal_or_calibration_index_is_undecodable() {
        // A name that is not a signal cannot be written in postcard: only an index can, and
        // an index past the last variant must be a typed error, not a panic or a default.
        for (at, index) in [(SIGNAL_AT, 4u8), (SIGNAL_AT, 0x7f), (CALIBRATION_AT, 2)] {
            let mut b = documented_bytes();
            b[at] = index;
            assert!(
                matches!(SessionSpec::decode(&b), Err(SpecError::Undecodable(_))),
                "index {index} at {at}"
            );
            assert_eq!(
                SessionSpec::decode(&b).unwrap_err().code(),
                ErrorCode::SpecUndecodable
            );
        }
    }

    #[test]
    fn a_quantile_outside_the_open_unit_interval_is_invalid() {
        for q in [0.0, 1.0, -0.5, 1.5, f64::NAN, f64::INFINITY] {
            let mut s = documented();
            s.gate.quantile = q;
            // It encodes (any f64 does) and decodes, and validation refuses it.
            let back = SessionSpec::decode(&s.encode().unwrap()).unwrap();
            match back.validate(&Limits::default()) {
                Err(e @ SpecError::Gate(GateError::Quantile(got))) => {
                    assert!(got.to_bits() == q.to_bits(), "{got} vs {q}");
                    assert_eq!(e.code(), ErrorCode::SpecInvalid);
                    assert!(e.to_string().contains("quantile"), "{e}");
                }
                other => panic!("q = {q}: {other:?}"),
            }
        }
        let mut s = documented();
        s.gate.quantile = 0.5;
        assert!(s.validate(&Limits::default()).is_ok());
    }

    #[test]
    fn calibration_steps_follows_warmup_steps_as_a_varint() {
        let b = documented_bytes();
        assert_eq!(b[WARMUP_AT..WARMUP_AT + 2], [0xe8, 0x07]);
        assert_eq!(
            b[CALIBRATION_STEPS_AT..CALIBRATION_STEPS_AT + 2],
            [0xe8, 0x07]
        );
        for (n, varint) in [
            (0u32, &[0x00][..]),
            (300, &[0xac, 0x02]),
            (1_000_000, &[0xc0, 0x84, 0x3d]),
        ] {
            let mut s = documented();
            s.calibration_steps = n;
            let e = s.encode().unwrap();
            // Only the calibration_steps varint differs: the bytes before and after are the same.
            let end = CALIBRATION_STEPS_AT + varint.len();
            assert_eq!(e[..CALIBRATION_STEPS_AT], b[..CALIBRATION_STEPS_AT], "{n}");
            assert_eq!(&e[CALIBRATION_STEPS_AT..end], varint, "{n}");
            assert_eq!(e[end..], b[CALIBRATION_STEPS_AT + 2..], "{n}");
            assert_eq!(SessionSpec::decode(&e).unwrap(), s);
            assert!(s.validate(&Limits::default()).is_ok(), "{n}");
        }
    }

    #[test]
    fn too_many_calibration_steps_are_a_typed_rejection() {
        let l = Limits::default();
        let mut s = documented();
        s.calibration_steps = l.max_calibration_steps + 1;
        // It travels (any u32 does), and validation refuses it, naming the field and the limit.
        let back = SessionSpec::decode(&s.encode().unwrap()).unwrap();
        match back.validate(&l) {
            Err(
                e @ SpecError::Limit {
                    field: "calibration_steps",
                    got,
                    max,
                },
            ) => {
                assert_eq!((got, max), (1_000_001, 1_000_000));
                assert_eq!(e.code(), ErrorCode::SpecInvalid);
                assert!(e.to_string().contains("calibration_steps"), "{e}");
            }
            other => panic!("{other:?}"),
        }
        // A daemon may set a lower limit of its own.
        let strict = Limits {
            max_calibration_steps: 100,
            ..Limits::default()
        };
        assert!(matches!(
            documented().validate(&strict),
            Err(SpecError::Limit {
                field: "calibration_steps",
                got: 1000,
                max: 100
            })
        ));
    }

    #[test]
    fn the_calibration_window_counts_in_the_session_memory_only_when_it_opens() {
        // obs 1024 and a million window steps: ~4·10^9 floats under nominal calibration.
        let mut s = SessionSpec::new(1024, ActionSpace::Discrete { n: 2 }, Task::Learned);
        s.replay_capacity = 1000;
        s.calibration_steps = 1_000_000;
        s.gate.calibration = Calibration::Nominal;
        assert_eq!(s.calibration_floats(), 1_000_000 * (1 + 4 * 1024));
        assert!(matches!(
            s.validate(&Limits::default()),
            Err(SpecError::Limit {
                field: "session memory (floats)",
                ..
            })
        ));
        // Without nominal calibration no window opens and nothing is reserved for one.
        s.gate.calibration = Calibration::None;
        assert_eq!(s.calibration_floats(), 0);
        assert!(s.validate(&Limits::default()).is_ok());
        // Nor without a warm-up fit of the session's own.
        s.gate.calibration = Calibration::Nominal;
        s.warmup_steps = 0;
        assert_eq!(s.calibration_floats(), 0);
        // The default window is small: 5000 × (1 + 4·4) floats for CartPole's shapes.
        assert_eq!(
            SessionSpec {
                gate: GateConfig {
                    calibration: Calibration::Nominal,
                    ..GateConfig::default()
                },
                ..SessionSpec::default()
            }
            .calibration_floats(),
            85_000
        );
    }

    #[test]
    fn protocol_md_shows_the_documented_bytes() {
        // The example of docs/protocol.md §6: each line starts with its bytes as hex pairs.
        let doc = include_str!("../../../docs/protocol.md");
        let from = doc.find("**Example**").expect("the example");
        let block = &doc[from..];
        let start = block.find("```text\n").expect("its code block") + "```text\n".len();
        let end = start + block[start..].find("```").expect("its end");
        let hex: Vec<u8> = block[start..end]
            .lines()
            .flat_map(|l| {
                l.split_whitespace()
                    .take_while(|t| t.len() == 2 && t.bytes().all(|b| b.is_ascii_hexdigit()))
                    .map(|t| u8::from_str_radix(t, 16).unwrap())
                    .collect::<Vec<_>>()
            })
            .collect();
        assert_eq!(hex, documented_bytes());
        assert!(
            doc.contains(&format!("is these {} bytes", hex.len())),
            "the byte count"
        );
    }

    #[test]
    fn the_fuzz_seed_is_the_documented_spec() {
        // fuzz/corpus/spec_decode/default_spec seeds the decoder's fuzzer with a valid spec;
        // re-encode it with `documented().encode()` when the encoding changes.
        let seed = include_bytes!("../../../fuzz/corpus/spec_decode/default_spec");
        assert_eq!(&seed[..], &documented_bytes()[..]);
    }
}
