//! `_Env`: rsca-envs' built-in simulators (gymnasium 1.4's exact dynamics plus the difficulty
//! knob of SPEC §6), for parity tests against gymnasium and for quick experiments.

use std::num::NonZeroUsize;

use numpy::PyArray1;
use pyo3::prelude::*;
use rsca_core::ActionSpace;
use rsca_envs::{Env, EnvError};

use crate::errors::spec_error;

fn env_error(e: EnvError) -> PyErr {
    spec_error(e.to_string())
}

/// A built-in environment, as `gym.make(id)` builds it (time limit included).
#[pyclass(module = "rsca._rsca", name = "_Env", unsendable)]
pub struct PyEnv {
    env: Box<dyn Env>,
    obs: Vec<f32>,
    action: Vec<f32>,
    discrete: bool,
}

#[pymethods]
impl PyEnv {
    /// `id`: a gymnasium id (`CartPole-v1`, …) or a short name; `max_episode_steps` as in
    /// `gym.make(id, max_episode_steps=…)`.
    #[new]
    #[pyo3(signature = (id, max_episode_steps = None))]
    fn new(id: &str, max_episode_steps: Option<usize>) -> PyResult<Self> {
        let env = match max_episode_steps {
            None => rsca_envs::make(id),
            Some(n) => {
                let n = NonZeroUsize::new(n)
                    .ok_or_else(|| spec_error("max_episode_steps must be >= 1"))?;
                rsca_envs::make_with_limit(id, n)
            }
        }
        .map_err(env_error)?;
        let discrete = matches!(env.action_space(), ActionSpace::Discrete { .. });
        Ok(PyEnv {
            obs: vec![0.0; env.obs_dim()],
            action: Vec::new(),
            discrete,
            env,
        })
    }

    /// The gymnasium id.
    #[getter]
    fn id(&self) -> &'static str {
        self.env.id()
    }

    /// Observation length.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    /// The time limit.
    #[getter]
    fn max_episode_steps(&self) -> usize {
        self.env.max_episode_steps()
    }

    /// Starts an episode (reseeding with `seed` if given); returns the observation (float32).
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray1<f32>> {
        self.env.reset(seed, &mut self.obs);
        PyArray1::from_slice(py, &self.obs)
    }

    /// One step: returns `(obs, reward, terminated, truncated)`. `action`: an int for
    /// Discrete, a float or a sequence of floats for Box.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool)> {
        self.action.clear();
        if self.discrete {
            let a: i64 = action
                .extract()
                .map_err(|_| spec_error("a Discrete action is an integer"))?;
            self.action.push(a as f32);
        } else if let Ok(x) = action.extract::<f32>() {
            self.action.push(x);
        } else {
            let v: Vec<f32> = action
                .extract()
                .map_err(|_| spec_error("a Box action is a float or a sequence of floats"))?;
            self.action.extend(v);
        }
        let out = self
            .env
            .step(&self.action, &mut self.obs)
            .map_err(env_error)?;
        Ok((
            PyArray1::from_slice(py, &self.obs),
            out.reward,
            out.terminated,
            out.truncated,
        ))
    }

    /// The internal state (float64, gymnasium's layout for this env).
    #[getter]
    fn state(&self) -> Vec<f64> {
        self.env.state()
    }

    /// Replaces the internal state, like `env.unwrapped.state = np.array(state)` (float64).
    fn set_state(&mut self, state: Vec<f64>) -> PyResult<()> {
        self.env.set_state(&state).map_err(env_error)
    }

    /// Sets the difficulty level (SPEC §6), effective from the next step.
    fn set_difficulty(&mut self, level: f64) -> PyResult<()> {
        self.env.set_difficulty(level).map_err(env_error)
    }

    /// The current difficulty level.
    #[getter]
    fn difficulty(&self) -> f64 {
        self.env.difficulty()
    }

    /// The nominal difficulty level.
    #[getter]
    fn nominal_difficulty(&self) -> f64 {
        self.env.nominal_difficulty()
    }
}

/// SPEC §6's sweep range `(nominal, max)` of the difficulty level of a built-in env.
#[pyfunction]
pub fn difficulty_range(id: &str) -> PyResult<(f64, f64)> {
    rsca_envs::difficulty_range(id).map_err(env_error)
}
