//! The sweep protocol's configuration (SPEC §6), written back as the run's `config.toml`.
//!
//! Defaults are the paper's CartPole hysteresis experiment: β = 0.9, τ = 0.5, k = 10, K = 5,
//! g 9.8 → 15.0 → 9.8 in steps of 0.2, 10 seeds.

use rsca_core::agent::AgentConfig;
use rsca_core::policy::DistillConfig;
use rsca_core::task::Task;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Pre-training at nominal difficulty (App. C.7 Phase 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PretrainConfig {
    /// Random-policy transitions for the ensemble; 50,000.
    pub transitions: usize,
    /// [project] Steps of H-layer (CEM) control recorded for distillation per round; 3,000.
    pub distill_steps: usize,
    /// [project] DAgger rounds after the first (the L-layer acts, CEM labels); 2.
    pub dagger_rounds: usize,
    /// The L-layer's distillation.
    pub distill: DistillConfig,
    /// [project] Episodes to measure the distilled L-layer's nominal return; 5.
    pub eval_episodes: usize,
    /// [project] Nominal transitions of the L-layer (held out from every fit) on which the
    /// gate's calibration reference is measured; 20,000. S's window median moves with the
    /// state over hundreds of steps, so its tail is a property of whole episodes: measured on
    /// CartPole, 5,000 transitions (10 episodes) put q = 0.99 of S at 1.78 while fresh nominal
    /// episodes of the same L-layer reached 1.86; 20,000 (40 episodes) at 1.79 against 1.75.
    pub calibration_steps: usize,
}

impl Default for PretrainConfig {
    fn default() -> Self {
        PretrainConfig {
            transitions: 50_000,
            distill_steps: 3_000,
            dagger_rounds: 2,
            distill: DistillConfig::default(),
            eval_episodes: 5,
            calibration_steps: 20_000,
        }
    }
}

/// How the difficulty moves during a sweep (SPEC §6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    /// §4.2: levels ascending (loading), then descending (unloading), `episodes_per_level` at
    /// each level and phase.
    #[default]
    ForwardBackward,
    /// §5.4.1's Non-Stationary CartPole: every episode draws its level uniformly from
    /// [`level_min`, `level_max`] (g ~ U[7, 15]); [project] each episode is recorded at the
    /// nearest level of the grid, in phase `random`.
    ///
    /// [`level_min`]: SweepConfig::level_min
    /// [`level_max`]: SweepConfig::level_max
    RandomPerEpisode,
}

/// The L-layer of a sweep's agents.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabLLayer {
    /// SPEC §5: an MLP distilled from CEM at nominal difficulty, with DAgger (`pretrain`).
    #[default]
    Distill,
    /// `l_layer = { onnx = "policy.onnx" }`: the file's policy instead, loaded as the daemon
    /// loads one (rsca-onnx, shapes checked against the environment's spaces, the default
    /// 64 MiB limit); pre-training then fits the ensemble and calibrates with it and distils
    /// nothing. A relative path is the working directory's.
    Onnx(String),
}

/// [project] How a sweep's agents begin (issue 23 part 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LabLifecycle {
    /// App. C.7: the agent arrives pre-trained (the 50,000-transition random-policy fit, the
    /// nominal model and the reference of [`crate::pretrain`]) and gates from its first step.
    #[default]
    Pretrained,
    /// The daemon's session lifecycle (rsca-core's [`rsca_core::lifecycle`]): an untrained
    /// ensemble, a warm-up of `agent.warmup_steps` nominal transitions (the daemon's 1,000
    /// when 0) with the L-layer acting, the fit, the calibration window
    /// (`agent.calibration_steps`) and online updates, all inline and deterministic, before
    /// the sweep's plan starts. The L-layer is pre-training's (the user's own policy).
    Daemon,
}

/// [project] Which pre-trained model a pre-trained agent plans on (and measures D with, and
/// trains online).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanModel {
    /// App. C.7: the fit on random-policy data alone.
    #[default]
    Random,
    /// The nominal model: the same fit on the random-policy data plus L-layer episodes
    /// (pre-training's step 5), which knows the states the L-layer visits.
    Nominal,
}

/// A forward–backward sweep (§4.2) on a built-in environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SweepConfig {
    /// Built-in environment id (gymnasium's name).
    pub env: String,
    /// Independent seeds (pre-training and sweep each); 10.
    pub seeds: usize,
    /// Seed of the first run; seed i uses `first_seed + i`.
    pub first_seed: u64,
    /// [project] A named physical knob of the environment (`rsca_envs::Env::knobs`, e.g.
    /// CartPole `force`, `pole_length`): the levels are then multipliers of its nominal value
    /// (default range ×1 → ×2 in steps of 0.1) instead of SPEC §6's difficulty level.
    pub knob: Option<String>,
    /// Nominal (lowest) difficulty level; default from the environment (CartPole g = 9.8).
    pub level_min: Option<f64>,
    /// Highest difficulty level; default from the environment (CartPole g = 15.0).
    pub level_max: Option<f64>,
    /// Step between levels; CartPole 0.2, others (max − min)/10.
    pub level_step: Option<f64>,
    /// Explicit ascending level list (overrides min/max/step).
    pub levels: Option<Vec<f64>>,
    /// [project] Episodes per level and phase; 3 (the paper does not say).
    pub episodes_per_level: usize,
    /// How the difficulty moves; forward–backward (§4.2).
    pub schedule: Schedule,
    /// `random_per_episode` only: episodes in all (default: as many as the forward–backward
    /// sweep over the same grid, 2 × levels × `episodes_per_level`).
    pub random_episodes: Option<usize>,
    /// Cap on steps per episode (default: the environment's time limit).
    pub max_episode_steps: Option<usize>,
    /// Return below which an episode counts as a failure (default per env: CartPole 195).
    pub failure_threshold: Option<f64>,
    /// Also run the Full Ensemble (always-slow) baseline from the same pre-training, for
    /// compute savings and return at matched levels; true.
    pub compare_full_ensemble: bool,
    /// Planning task (default: the environment's); copied into `agent.task`.
    pub task: Option<Task>,
    /// [project] The agent is the oracle: `agent.planner` with the true simulator as its
    /// model at every step ([`crate::oracle`]); the gate, ensemble and online learning are
    /// unused. false.
    pub oracle: bool,
    /// The L-layer: distilled (default) or an ONNX file.
    pub l_layer: LabLLayer,
    /// [project] How the agents begin: pre-trained (the paper's) or through the daemon's
    /// session lifecycle; `pretrained`.
    pub lifecycle: LabLifecycle,
    /// [project] The pre-trained model the agent plans on (pre-trained lifecycle only: a
    /// session has one model, its own fit); `random`.
    pub plan_model: PlanModel,
    /// Pre-training.
    pub pretrain: PretrainConfig,
    /// The agent (gate, planner, ensemble, replay, noise); `agent.task` is set from `task`.
    pub agent: AgentConfig,
}

impl Default for SweepConfig {
    fn default() -> Self {
        SweepConfig {
            env: "CartPole-v1".into(),
            seeds: 10,
            first_seed: 0,
            knob: None,
            level_min: None,
            level_max: None,
            level_step: None,
            levels: None,
            episodes_per_level: 3,
            schedule: Schedule::ForwardBackward,
            random_episodes: None,
            max_episode_steps: None,
            failure_threshold: None,
            compare_full_ensemble: true,
            task: None,
            oracle: false,
            l_layer: LabLLayer::Distill,
            lifecycle: LabLifecycle::Pretrained,
            plan_model: PlanModel::Random,
            pretrain: PretrainConfig::default(),
            agent: AgentConfig::default(),
        }
    }
}

/// Why a sweep configuration is unusable.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    /// Unknown environment.
    #[error(transparent)]
    Env(#[from] rsca_envs::EnvError),
    /// Levels are empty, not increasing, or non-finite.
    #[error("levels: {0}")]
    Levels(String),
    /// Another field is out of range.
    #[error("{0}")]
    Invalid(String),
    /// The agent part is invalid for this environment.
    #[error("agent: {0}")]
    Agent(String),
    /// The file could not be parsed.
    #[error("config file: {0}")]
    Parse(String),
}

/// Per-environment defaults the sweep falls back on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvDefaults {
    /// planning task
    pub task: Task,
    /// nominal level
    pub level_min: f64,
    /// highest level
    pub level_max: f64,
    /// step
    pub level_step: f64,
    /// failure threshold on the episode return
    pub failure_threshold: f64,
}

/// SPEC §6's ranges and the failure rule for each built-in environment.
/// Failure [project beyond CartPole's 195]: Acrobot and MountainCar fail when the time limit
/// ends the episode before the goal (return at its floor); Pendulum below −400.
pub fn env_defaults(env: &str) -> Result<EnvDefaults, ConfigError> {
    let id = rsca_envs::make(env)?.id();
    let (nominal, max) = rsca_envs::difficulty_range(id)?;
    let (task, step, fail) = match id {
        "CartPole-v1" => (Task::Cartpole, 0.2, 195.0),
        "Acrobot-v1" => (Task::Acrobot, 0.1, -499.5),
        "MountainCar-v0" => (Task::Mountaincar, 0.2, -199.5),
        "MountainCarContinuous-v0" => (Task::Mountaincar, 0.2, 0.0),
        "Pendulum-v1" => (Task::Pendulum, 0.5, -400.0),
        other => {
            return Err(ConfigError::Invalid(format!(
                "no sweep defaults for {other}"
            )));
        }
    };
    Ok(EnvDefaults {
        task,
        level_min: nominal,
        level_max: max,
        level_step: step,
        failure_threshold: fail,
    })
}

impl SweepConfig {
    /// Parses a TOML file's text (unknown keys are errors).
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse(e.to_string()))
    }

    /// The effective configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# could not serialise: {e}\n"))
    }

    /// Fills every `None` with the environment's default and the task from the environment,
    /// then validates. The result is what `config.toml` records.
    pub fn resolved(&self) -> Result<SweepConfig, ConfigError> {
        let d = self.defaults()?;
        let mut c = self.clone();
        c.env = rsca_envs::make(&self.env)?.id().to_string();
        if c.levels.is_none() {
            c.level_min.get_or_insert(d.level_min);
            c.level_max.get_or_insert(d.level_max);
            c.level_step.get_or_insert(d.level_step);
        }
        c.failure_threshold.get_or_insert(d.failure_threshold);
        c.agent.task = *c.task.get_or_insert(d.task);
        c.validate()?;
        Ok(c)
    }

    /// The environment's defaults, with the level range of [`SweepConfig::knob`] when set
    /// (multipliers ×1 → ×2, step 0.1); an unknown knob is an error naming the known ones.
    pub fn defaults(&self) -> Result<EnvDefaults, ConfigError> {
        let mut d = env_defaults(&self.env)?;
        if let Some(k) = &self.knob {
            let known = rsca_envs::knob_names(&self.env)?;
            if !known.iter().any(|i| i.name == k) {
                return Err(ConfigError::Invalid(format!(
                    "{} has no knob {k:?} (known: {})",
                    self.env,
                    known.iter().map(|i| i.name).collect::<Vec<_>>().join(", ")
                )));
            }
            d.level_min = 1.0;
            d.level_max = 2.0;
            d.level_step = 0.1;
        }
        Ok(d)
    }

    /// Episodes of a `random_per_episode` sweep (see [`SweepConfig::random_episodes`]).
    pub fn random_episode_count(&self) -> Result<usize, ConfigError> {
        Ok(self
            .random_episodes
            .unwrap_or(2 * self.level_list()?.len() * self.episodes_per_level))
    }

    /// Ascending levels of the loading phase (the unloading phase visits them in reverse);
    /// for `random_per_episode`, the grid episodes are recorded at.
    pub fn level_list(&self) -> Result<Vec<f64>, ConfigError> {
        let levels = if let Some(l) = &self.levels {
            l.clone()
        } else {
            let d = self.defaults()?;
            let lo = self.level_min.unwrap_or(d.level_min);
            let hi = self.level_max.unwrap_or(d.level_max);
            let step = self.level_step.unwrap_or(d.level_step);
            if !(lo.is_finite() && hi.is_finite() && step.is_finite() && step > 0.0 && hi > lo) {
                return Err(ConfigError::Levels(format!(
                    "need finite level_min < level_max and level_step > 0 (got {lo}, {hi}, {step})"
                )));
            }
            let n = ((hi - lo) / step).round() as usize;
            if n > 10_000 {
                return Err(ConfigError::Levels(format!("{n} levels is too many")));
            }
            // Levels from integer multiples (no accumulated float drift), rounded to 1e-9.
            let mut v: Vec<f64> = (0..=n)
                .map(|i| ((lo + i as f64 * step) * 1e9).round() / 1e9)
                .collect();
            if let Some(last) = v.last_mut()
                && (*last - hi).abs() < step * 0.5
            {
                *last = hi;
            }
            v
        };
        if levels.len() < 2 {
            return Err(ConfigError::Levels("need at least 2 levels".into()));
        }
        if levels.iter().any(|x| !x.is_finite() || *x <= 0.0) {
            return Err(ConfigError::Levels("levels must be finite and > 0".into()));
        }
        if levels.windows(2).any(|w| w[1] <= w[0]) {
            return Err(ConfigError::Levels(
                "levels must be strictly increasing".into(),
            ));
        }
        Ok(levels)
    }

    /// Checks everything that does not need an agent built.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let env = rsca_envs::make(&self.env)?;
        self.level_list()?;
        if self.seeds == 0 {
            return Err(ConfigError::Invalid("seeds must be >= 1".into()));
        }
        if self.episodes_per_level == 0 {
            return Err(ConfigError::Invalid(
                "episodes_per_level must be >= 1".into(),
            ));
        }
        if self.random_episodes == Some(0) {
            return Err(ConfigError::Invalid("random_episodes must be >= 1".into()));
        }
        if self.max_episode_steps == Some(0) {
            return Err(ConfigError::Invalid(
                "max_episode_steps must be >= 1".into(),
            ));
        }
        if self.pretrain.transitions < 20 {
            return Err(ConfigError::Invalid(
                "pretrain.transitions must be >= 20".into(),
            ));
        }
        if self.pretrain.distill_steps == 0 {
            return Err(ConfigError::Invalid(
                "pretrain.distill_steps must be >= 1".into(),
            ));
        }
        let a = &self.agent;
        a.gate
            .validate()
            .map_err(|e| ConfigError::Agent(e.to_string()))?;
        a.planner
            .validate()
            .map_err(|e| ConfigError::Agent(e.to_string()))?;
        a.ensemble
            .validate()
            .map_err(|e| ConfigError::Agent(e.to_string()))?;
        a.task
            .check(env.obs_dim(), &env.action_space())
            .map_err(|e| ConfigError::Agent(e.to_string()))?;
        if a.replay_capacity == 0 || a.train_every == 0 {
            return Err(ConfigError::Agent(
                "replay_capacity and train_every must be >= 1".into(),
            ));
        }
        if !(a.obs_noise >= 0.0 && a.obs_noise.is_finite()) {
            return Err(ConfigError::Agent(
                "obs_noise must be finite and >= 0".into(),
            ));
        }
        Ok(())
    }

    /// The configuration for a test-sized run (`--quick`): 2 seeds, 5 levels, 1 episode of at
    /// most 200 steps per level, small pre-training.
    pub fn quick(mut self) -> Self {
        self.seeds = 2;
        let d = self.defaults().ok();
        if self.levels.is_none()
            && let Some(d) = d
        {
            let lo = self.level_min.unwrap_or(d.level_min);
            let hi = self.level_max.unwrap_or(d.level_max);
            self.level_step = Some((hi - lo) / 4.0);
        }
        self.episodes_per_level = 1;
        self.max_episode_steps = Some(200);
        self.pretrain.transitions = 5_000;
        self.pretrain.distill_steps = 400;
        self.pretrain.dagger_rounds = 1;
        self.pretrain.distill.epochs = 20;
        self.pretrain.eval_episodes = 1;
        self.pretrain.calibration_steps = 1_000;
        self.agent.ensemble.max_epochs = 15;
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_levels_are_the_papers() {
        let c = SweepConfig::default().resolved().unwrap();
        let l = c.level_list().unwrap();
        assert_eq!(l.len(), 27);
        assert_eq!(l[0], 9.8);
        assert_eq!(l[26], 15.0);
        assert!((l[1] - 10.0).abs() < 1e-12);
        assert_eq!(c.agent.gate.beta, 0.9);
        assert_eq!(c.agent.gate.tau, 0.5);
        assert_eq!(c.agent.gate.k, 10.0);
        assert_eq!(c.agent.ensemble.members, 5);
    }

    #[test]
    fn bad_configs_are_clear_errors() {
        let mut c = SweepConfig::default();
        c.agent.gate.tau = 0.0;
        assert!(matches!(c.resolved(), Err(ConfigError::Agent(m)) if m.contains("tau")));
        let mut c = SweepConfig::default();
        c.agent.gate.beta = 1.2;
        assert!(matches!(c.resolved(), Err(ConfigError::Agent(m)) if m.contains("beta")));
        let mut c = SweepConfig::default();
        c.agent.ensemble.members = 0;
        assert!(matches!(c.resolved(), Err(ConfigError::Agent(m)) if m.contains("member")));
        // CartPole's 4 observations are not Hopper's 11.
        let c = SweepConfig {
            task: Some(Task::Hopper),
            ..SweepConfig::default()
        };
        assert!(matches!(c.resolved(), Err(ConfigError::Agent(m)) if m.contains("obs_dim")));
        let c = SweepConfig {
            env: "Nope-v0".into(),
            ..SweepConfig::default()
        };
        assert!(matches!(c.resolved(), Err(ConfigError::Env(_))));
        let c = SweepConfig {
            levels: Some(vec![10.0, 9.0]),
            ..SweepConfig::default()
        };
        assert!(matches!(c.resolved(), Err(ConfigError::Levels(_))));
        assert!(matches!(
            SweepConfig::from_toml("seeds = 3\nbogus = 1\n"),
            Err(ConfigError::Parse(_))
        ));
    }

    #[test]
    fn toml_round_trip() {
        let c = SweepConfig::default().resolved().unwrap();
        let back = SweepConfig::from_toml(&c.to_toml()).unwrap();
        assert_eq!(back, c);
    }
}
