//! Prints one trajectory of a built-in environment as JSON lines, for parity tests against
//! gymnasium (the Python side steps `gym.make(env)` from the same state with the same
//! actions and compares).
//!
//! Run: `echo '{"env":"CartPole-v1","state":[0,0,0.05,0],"actions":[1,0,1]}' |
//! cargo run -q -p rsca-envs --example trajectory`
//!
//! Input (one JSON object on stdin):
//! - `env`: gymnasium id or short name (required);
//! - `seed`: seed of the initial `reset` (default 0);
//! - `state`: state given to `set_state` after the reset, in the env's layout (CartPole
//!   `[x, ẋ, θ, θ̇]`, Acrobot `[θ1, θ2, θ̇1, θ̇2]`, MountainCar* `[p, v]`, Pendulum `[θ, θ̇]`);
//!   like `env.unwrapped.state = np.array(state)` (float64); default: the reset state;
//! - `max_episode_steps`: as in `gym.make(env, max_episode_steps=…)` (default gymnasium's);
//! - `difficulty`: `[[step, level], …]`, each level set just before step number `step`
//!   (0-based, so `[0, 15.0]` applies from the first step);
//! - `actions`: one entry per step, a number (Discrete index or 1-D Box) or an array of f32.
//!
//! Output: first `{"t":0,"state":[…]}`, then for step `t = 1, 2, …`
//! `{"t":t,"difficulty":…,"obs":[…],"reward":…,"terminated":…,"truncated":…,"state":[…]}`,
//! until the actions run out or the episode ends. A step error prints `{"t":t,"error":"…"}`
//! and exits with 1; a malformed input exits with 2.

use std::io::{Read, Write};
use std::num::NonZeroUsize;

use serde::Deserialize;

/// One action as written in the input.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Action {
    Scalar(f32),
    Vector(Vec<f32>),
}

/// The input object (see the module doc).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Spec {
    env: String,
    #[serde(default)]
    seed: u64,
    state: Option<Vec<f64>>,
    max_episode_steps: Option<usize>,
    #[serde(default)]
    difficulty: Vec<(usize, f64)>,
    actions: Vec<Action>,
}

/// Why a run stopped early.
#[derive(Debug)]
pub enum RunError {
    /// The input could not be used (exit code 2).
    Input(String),
    /// A step failed (exit code 1); its line is already printed.
    Step,
}

/// Reads a spec from `input` and writes the trajectory to `out`.
pub fn run(input: &str, out: &mut impl Write) -> Result<(), RunError> {
    let spec: Spec = serde_json::from_str(input).map_err(|e| RunError::Input(e.to_string()))?;
    let io = |e: std::io::Error| RunError::Input(e.to_string());
    let mut env = match spec.max_episode_steps {
        None => rsca_envs::make(&spec.env),
        Some(n) => {
            let n = NonZeroUsize::new(n)
                .ok_or_else(|| RunError::Input("max_episode_steps must be >= 1".into()))?;
            rsca_envs::make_with_limit(&spec.env, n)
        }
    }
    .map_err(|e| RunError::Input(e.to_string()))?;
    let mut obs = vec![0.0f32; env.obs_dim()];
    env.reset(Some(spec.seed), &mut obs);
    if let Some(state) = &spec.state {
        env.set_state(state)
            .map_err(|e| RunError::Input(e.to_string()))?;
    }
    writeln!(
        out,
        "{}",
        serde_json::json!({ "t": 0, "state": env.state() })
    )
    .map_err(io)?;
    let mut action = Vec::new();
    for (t, a) in spec.actions.iter().enumerate() {
        for &(_, level) in spec.difficulty.iter().filter(|(at, _)| *at == t) {
            env.set_difficulty(level)
                .map_err(|e| RunError::Input(e.to_string()))?;
        }
        action.clear();
        match a {
            Action::Scalar(x) => action.push(*x),
            Action::Vector(v) => action.extend_from_slice(v),
        }
        match env.step(&action, &mut obs) {
            Ok(o) => {
                let line = serde_json::json!({
                    "t": t + 1,
                    "difficulty": env.difficulty(),
                    "obs": obs,
                    "reward": o.reward,
                    "terminated": o.terminated,
                    "truncated": o.truncated,
                    "state": env.state(),
                });
                writeln!(out, "{line}").map_err(io)?;
                if o.terminated || o.truncated {
                    break;
                }
            }
            Err(e) => {
                let line = serde_json::json!({ "t": t + 1, "error": e.to_string() });
                writeln!(out, "{line}").map_err(io)?;
                return Err(RunError::Step);
            }
        }
    }
    Ok(())
}

fn main() {
    let mut input = String::new();
    if let Err(e) = std::io::stdin().read_to_string(&mut input) {
        eprintln!("trajectory: cannot read stdin: {e}");
        std::process::exit(2);
    }
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let result = run(&input, &mut out);
    let _ = out.flush();
    match result {
        Ok(()) => {}
        Err(RunError::Input(msg)) => {
            eprintln!("trajectory: {msg}");
            std::process::exit(2);
        }
        Err(RunError::Step) => std::process::exit(1),
    }
}
