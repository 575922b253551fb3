//! Bookkeeping every environment shares: gymnasium's `TimeLimit` and `OrderEnforcing`
//! wrappers (as `gym.make` stacks them), input checks and the reset generator.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::EnvError;

/// The seed of an environment that was never reset with `Some(seed)`. gymnasium draws one
/// from the OS; we start from a fixed stream so that runs are reproducible.
pub(crate) const DEFAULT_SEED: u64 = 0;

/// `TimeLimit` + `OrderEnforcing`: counts steps since `reset` and refuses to step a finished
/// (or never started) episode.
#[derive(Debug, Clone)]
pub(crate) struct Episode {
    elapsed: usize,
    max_steps: usize,
    active: bool,
}

impl Episode {
    pub(crate) fn new(max_steps: usize) -> Self {
        Episode {
            elapsed: 0,
            max_steps,
            active: false,
        }
    }

    pub(crate) fn max_steps(&self) -> usize {
        self.max_steps
    }

    pub(crate) fn set_max_steps(&mut self, max_steps: usize) {
        self.max_steps = max_steps;
    }

    pub(crate) fn elapsed(&self) -> usize {
        self.elapsed
    }

    pub(crate) fn begin(&mut self) {
        self.elapsed = 0;
        self.active = true;
    }

    pub(crate) fn ensure_active(&self, id: &'static str) -> Result<(), EnvError> {
        if self.active {
            Ok(())
        } else {
            Err(EnvError::NeedsReset(id))
        }
    }

    /// Counts the step and returns `truncated` as `TimeLimit` computes it
    /// (`elapsed_steps >= max_episode_steps`, independent of `terminated`).
    pub(crate) fn finish_step(&mut self, terminated: bool) -> bool {
        self.elapsed += 1;
        let truncated = self.elapsed >= self.max_steps;
        if terminated || truncated {
            self.active = false;
        }
        truncated
    }
}

/// The generator behind `reset`: reseeded by `reset(Some(seed))`, continued by `reset(None)`.
#[derive(Debug, Clone)]
pub(crate) struct ResetRng(ChaCha8Rng);

impl ResetRng {
    pub(crate) fn new() -> Self {
        ResetRng(ChaCha8Rng::seed_from_u64(DEFAULT_SEED))
    }

    pub(crate) fn reseed(&mut self, seed: Option<u64>) {
        if let Some(seed) = seed {
            self.0 = ChaCha8Rng::seed_from_u64(seed);
        }
    }

    /// numpy's `uniform(low, high)` formula, `low + (high - low) * U[0, 1)`.
    pub(crate) fn uniform(&mut self, low: f64, high: f64) -> f64 {
        let u: f64 = self.0.random();
        low + (high - low) * u
    }
}

/// Difficulty levels must be finite and positive (every knob is a physical magnitude).
pub(crate) fn check_level(level: f64, id: &'static str) -> Result<f64, EnvError> {
    if level.is_finite() && level > 0.0 {
        Ok(level)
    } else {
        Err(EnvError::BadDifficulty(level, id))
    }
}

/// A state must have the env's length and only finite values.
pub(crate) fn check_state(state: &[f64], len: usize, id: &'static str) -> Result<(), EnvError> {
    if state.len() != len {
        return Err(EnvError::BadState {
            env: id,
            reason: format!("length {}, expected {len}", state.len()),
        });
    }
    if let Some((i, v)) = state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(EnvError::BadState {
            env: id,
            reason: format!("element {i} is not finite ({v})"),
        });
    }
    Ok(())
}

/// Copies an observation into the caller's buffer. A buffer of the wrong length gets the
/// common prefix rather than a panic: the hot path has no error channel in `reset`.
#[inline]
pub(crate) fn write_obs(out: &mut [f32], obs: &[f32]) {
    for (o, v) in out.iter_mut().zip(obs) {
        *o = *v;
    }
}

/// The action index of a Discrete action already validated by `ActionSpace::check`.
#[inline]
pub(crate) fn discrete_index(action: &[f32]) -> usize {
    action[0] as usize
}

/// Python's `x ** 2` on a float: libm's `pow(x, 2.0)`, which glibc rounds differently from
/// `x * x` in about 0.1 % of cases. The exponent is hidden from LLVM, which would otherwise
/// rewrite `pow(x, 2.0)` as `x * x`.
#[inline]
pub(crate) fn py_square(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

/// Python's `x ** 3` on a float (libm's `pow`, kept out of LLVM's reach as in [`py_square`]).
#[inline]
pub(crate) fn py_cube(x: f64) -> f64 {
    x.powf(std::hint::black_box(3.0))
}
