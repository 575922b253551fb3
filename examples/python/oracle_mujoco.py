"""The Hopper oracle: the project's CEM planner with the true MuJoCo simulator as its model, the
yardstick of what planning can do at a stress level (rsca-lab's ``oracle.rs`` for Hopper-v5,
which its built-in environments cannot simulate). No rsca and no daemon: numpy and MuJoCo.

    python examples/python/oracle_mujoco.py                              # ×1..×5, both planners
    python examples/python/oracle_mujoco.py --levels 1,3,5 --planner paper --max-steps 200
    python examples/python/oracle_mujoco.py --sweep --levels 1,3,5 --out results   # stress layout

:class:`TrueModel` is a one-member "ensemble" over copies of the simulator: one ``MjData`` per
planner row, set from the env's full integration state (``mj_getState`` with
``mjSTATE_INTEGRATION``: time, qpos, qvel, act, warm start, ctrl, applied forces …) and stepped
with ``mj_step(nstep=frame_skip)`` on a copy of the env's ``MjModel`` taken at the start of the
episode, so the oracle knows the shifted physics (gravity ×level). Its observations, rewards and
terminations are computed exactly as ``gymnasium/envs/mujoco/hopper_v5.py`` does (x velocity =
(x_after − x_before)/dt, dt = 4 × 0.002; healthy: z > 0.7, |angle| < 0.2, |state[2:]| < 100;
obs = qpos[1:] and qvel clipped to ±10): a row's step is ``env.step``'s, bit for bit (the test
``bindings/python/tests/test_oracle_mujoco.py``). Two tasks: ``hopper`` (Hopper-v5's reward
v_x + 1·healthy − 0.001‖a‖², the project planner's) and ``hopper_paper`` (Eq. 12: v_x −
0.001‖a‖² − 1[z < 0.7], the paper's planner's), both terminal when unhealthy; a rollout's
rewards after its terminal step count 0.

:class:`Planner` ports ``crates/rsca-core/src/planner.rs`` (Box actions only) to numpy:
:meth:`CemConfig.paper` is Alg. 2 (N 50, E 10, I 3, H 10, Σ = 1·I, warm start 0.9·Σ + 0.1·I with
μ shifted one step, std floor 0.05·(high − low), action μ[0] clipped), :meth:`CemConfig.project`
adds the policy prior (P = 4 closed-loop L-layer rows, row 0 exact, rows 1..3 with
0.1·(high − low) Gaussian noise, evaluated once per plan; a cold start's μ follows row 0), the
tail (T = 10 L-layer steps past the horizon in every rollout), kept elites (across iterations
and, shifted one step, re-evaluated in the next plan) and the best sequence's first action. The
L-layer is experiments_mujoco.py's PD controller. :class:`OracleAgent` plans every step.

Measured (seed 0, 3 episodes per level): at gravity ×1–×3 the PD controller alone keeps ~999–984
of its return over 1000 steps, while both oracles fall after 50–140 steps (returns ~170–370): H +
T = 20 steps (0.16 s) is myopic with Hopper-v5's reward: the plan speeds forward (v_x up to ~3.8)
and sees the fall only once it cannot be avoided (with T = 50 the project oracle lasts 539 steps
at ×1, return 835). At ×4–×5, where the PD controller falls (84, 64), the oracles get ~160–170.

Deviations from planner.rs: float64 throughout (the Rust planner is f32); numpy's PCG64
(``default_rng(seed ^ 0x0AC1E)``) instead of ChaCha8, so the noise streams differ; no anytime
mode (``max_iterations``) and no Discrete actions; the elite mean and variance use numpy's
(pairwise) sums; rows that have terminated stop being simulated (their rewards are 0 anyway),
except that the prior rows run their whole horizon to write the sequence they stand for, as
planner.rs does. The reward is computed from the simulator's true next state, so v_x is
Hopper-v5's finite difference, not obs[5] (qvel[0] at the end of the step) as rsca-core's task
``hopper`` on an observation; with ``mujoco.rollout`` chained step by step the solver's warm
start is lost and the result is not bit-identical to ``env.step`` (measured here), and the
closed-loop prior and tail need a step at a time, so the rows are plain ``mj_step`` loops.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import mujoco
import numpy as np

from experiments_mujoco import ENVS, pd_controller

ENV = "hopper"
TASKS = ("hopper", "hopper_paper")
STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""the state a row is set from: everything ``mj_step`` reads"""


# --- the true model ------------------------------------------------------------------------


class TrueModel:
    """The simulator at the env's physics as they are now, as a batch of ``rows`` copies.

    :meth:`start` sets rows to a state of :meth:`state_of`; :meth:`advance` steps rows with
    actions and returns Hopper-v5's observation, the task's reward and the termination."""

    def __init__(self, env: gym.Env, rows: int, task: str = "hopper") -> None:
        if task not in TASKS:
            raise ValueError(f"task {task!r} is not one of {TASKS}")
        u = env.unwrapped
        self.task = task
        self.model = copy.deepcopy(u.model)
        self.frame_skip = int(u.frame_skip)
        self.dt = float(u.dt)
        self.datas = [mujoco.MjData(self.model) for _ in range(rows)]
        self._w_forward = u._forward_reward_weight
        self._w_healthy = u._healthy_reward
        self._w_ctrl = u._ctrl_cost_weight
        self._state_range = u._healthy_state_range
        self._z_range = u._healthy_z_range
        self._angle_range = u._healthy_angle_range
        if not u._exclude_current_positions_from_observation:
            raise ValueError("the oracle expects Hopper-v5's default observation (no x)")
        self._nstate = mujoco.mj_stateSize(self.model, STATE)

    @staticmethod
    def state_of(env: gym.Env) -> np.ndarray:
        """The env's full integration state now (what :meth:`start` sets rows to)."""
        u = env.unwrapped
        s = np.empty(mujoco.mj_stateSize(u.model, STATE))
        mujoco.mj_getState(u.model, u.data, s, STATE)
        return s

    def start(self, rows: Sequence[int] | np.ndarray, state: np.ndarray) -> None:
        """Rows ← ``state``."""
        for i in rows:
            mujoco.mj_setState(self.model, self.datas[i], state, STATE)

    def observe(self, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        """Hopper-v5's observation of rows: qpos[1:], then qvel clipped to ±10."""
        qpos = np.stack([self.datas[i].qpos for i in rows])
        qvel = np.stack([self.datas[i].qvel for i in rows])
        return np.concatenate((qpos[:, 1:], np.clip(qvel, -10, 10)), axis=1)

    def advance(
        self, rows: Sequence[int] | np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One env step of each row with its action (``actions[j]`` for ``rows[j]``):
        ``(obs, reward, terminated)`` arrays, as ``env.step`` computes them."""
        m, fs = self.model, self.frame_skip
        n = len(rows)
        x0 = np.empty(n)
        qpos = np.empty((n, m.nq))
        qvel = np.empty((n, m.nv))
        for j, i in enumerate(rows):
            d = self.datas[i]
            x0[j] = d.qpos[0]
            d.ctrl[:] = actions[j]
            mujoco.mj_step(m, d, nstep=fs)
            qpos[j] = d.qpos
            qvel[j] = d.qvel
        x_velocity = (qpos[:, 0] - x0) / self.dt
        z, angle = qpos[:, 1], qpos[:, 2]
        state = np.concatenate((qpos, qvel), axis=1)[:, 2:]
        lo, hi = self._state_range
        healthy = (
            np.all((lo < state) & (state < hi), axis=1)
            & (self._z_range[0] < z)
            & (z < self._z_range[1])
            & (self._angle_range[0] < angle)
            & (angle < self._angle_range[1])
        )
        ctrl_cost = self._w_ctrl * np.sum(np.square(actions), axis=1)
        forward = self._w_forward * x_velocity
        if self.task == "hopper":
            reward = (forward + healthy * self._w_healthy) - ctrl_cost
        else:
            reward = (x_velocity - ctrl_cost) - (z < 0.7)
        obs = np.concatenate((qpos[:, 1:], np.clip(qvel, -10, 10)), axis=1)
        return obs, reward, ~healthy


# --- the planner -----------------------------------------------------------------------------


@dataclass(frozen=True)
class CemConfig:
    """planner.rs's ``CemConfig`` without the anytime budget (see its field docs)."""

    samples: int = 50
    elites: int = 10
    iterations: int = 3
    horizon: int = 10
    init_var: float = 1.0
    warm_keep: float = 0.9
    std_floor_frac: float = 0.05
    policy_prior: int = 0
    prior_noise: float = 0.1
    tail: int = 0
    keep_elites: bool = False
    act: str = "mean"

    @classmethod
    def paper(cls) -> CemConfig:
        """Alg. 2 exactly (``CemConfig::paper()``)."""
        return cls()

    @classmethod
    def project(cls) -> CemConfig:
        """The project planner (``CemConfig::default()``)."""
        return replace(cls(), policy_prior=4, tail=10, keep_elites=True, act="best")

    def as_json(self) -> dict[str, Any]:
        """The fields rsca-core's serde reads (``agent.planner`` of a sweep config)."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class PlanOutcome:
    """What one plan did (planner.rs's ``PlanOutcome``)."""

    iterations: int
    best_return: float
    prior_return: float
    """the exact L-layer rollout's predicted return (prior row 0); NaN without a prior"""
    chose_prior: bool


RowPolicy = Callable[[np.ndarray], np.ndarray]
"""π_L on model observations: ``(n, obs_dim) -> (n, action_dim)``"""


class Planner:
    """CEM over a :class:`TrueModel` (planner.rs's ``Planner`` for Box actions)."""

    def __init__(self, config: CemConfig, low: np.ndarray, high: np.ndarray) -> None:
        c = config
        fixed = c.policy_prior + (c.elites if c.keep_elites else 0)
        if not (c.samples >= c.elites >= 1 and c.iterations >= 1 and c.horizon >= 1):
            raise ValueError(f"bad CEM sizes {c}")
        if fixed >= c.samples:
            raise ValueError("policy_prior (+ elites when keep_elites) must be < samples")
        if c.act not in ("mean", "best"):
            raise ValueError(f"act must be 'mean' or 'best', not {c.act!r}")
        self.config = c
        self.low = np.asarray(low, np.float64)
        self.high = np.asarray(high, np.float64)
        ad = len(self.low)
        self.mean = np.zeros((c.horizon, ad))
        self.var = np.zeros((c.horizon, ad))
        self.warm = False
        self.seqs = np.zeros((c.samples, c.horizon, ad))
        self.returns = np.zeros(c.samples)
        self.order = np.arange(c.samples)
        self.prior_z = np.zeros((c.policy_prior, c.horizon, ad))
        self.kept = np.zeros((c.elites, c.horizon, ad))
        self.kept_returns = np.zeros(c.elites)
        self.carried = 0
        self.floor_var = (c.std_floor_frac * (self.high - self.low)) ** 2

    def reset(self) -> None:
        """Forgets the warm start (a new episode)."""
        self.warm = False
        self.carried = 0

    def plan(
        self,
        model: TrueModel,
        state: np.ndarray,
        obs: np.ndarray,
        l_action: np.ndarray,
        policy: RowPolicy | None,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, PlanOutcome]:
        """Plans from the simulator state ``state`` (observation ``obs``); ``l_action`` is
        π_L(obs) (a cold start's μ without a policy); ``policy`` enables the prior and the
        tail. Returns the action and the outcome."""
        c = self.config
        n, e = c.samples, c.elites
        prior_rows = c.policy_prior if policy is not None else 0
        tail = c.tail if policy is not None else 0
        prior_return = float("nan")
        if prior_rows > 0:
            self.prior_z[0] = 0.0
            self.prior_z[1:prior_rows] = rng.standard_normal(self.prior_z[1:prior_rows].shape)
            self._rollout(model, state, obs, np.arange(prior_rows), True, tail, policy)
            prior_return = float(self.returns[0])
        self._init_distribution(l_action, prior_rows > 0)
        keep = c.keep_elites
        best_return = -np.inf
        prior_row: int | None = 0 if prior_rows > 0 else None
        chose_prior = False
        iterations = 0
        for it in range(c.iterations):
            if it == 0:
                k = self.carried if keep and self.warm else 0
                self.seqs[prior_rows : prior_rows + k] = self.kept[:k]
                fixed, fresh = prior_rows, prior_rows + k
            elif keep:
                self.seqs[:e] = self.kept
                self.returns[:e] = self.kept_returns
                fixed, fresh = e, e
            else:
                fixed, fresh = 0, 0
            self._sample(fresh, n, rng)
            self._rollout(model, state, obs, np.arange(fixed, n), False, tail, policy)
            best_return = max(best_return, self._refit())
            iterations += 1
            chose_prior = prior_row is not None and prior_row == int(self.order[0])
            if keep and prior_row is not None:
                hit = np.flatnonzero(self.order[:e] == prior_row)
                prior_row = int(hit[0]) if hit.size else None
            else:
                prior_row = None
        first = self.seqs[self.order[0], 0] if c.act == "best" else self.mean[0]
        action = np.clip(first, self.low, self.high)
        if keep:
            self.kept[:, :-1] = self.kept[:, 1:].copy()
            self.carried = e
        self.warm = True
        return action, PlanOutcome(
            iterations, float(best_return), prior_return, chose_prior and c.act == "best"
        )

    def _init_distribution(self, l_action: np.ndarray, from_prior: bool) -> None:
        c = self.config
        if not self.warm:
            self.mean[:] = self.seqs[0] if from_prior else np.asarray(l_action, np.float64)
            self.var[:] = c.init_var
        else:
            self.mean[:-1] = self.mean[1:].copy()
            self.var[:-1] = self.var[1:].copy()
            self.var[:] = c.warm_keep * self.var + (1.0 - c.warm_keep) * c.init_var

    def _sample(self, start: int, stop: int, rng: np.random.Generator) -> None:
        z = rng.standard_normal((stop - start, *self.mean.shape))
        self.seqs[start:stop] = np.clip(self.mean + np.sqrt(self.var) * z, self.low, self.high)

    def _rollout(
        self,
        model: TrueModel,
        state: np.ndarray,
        obs: np.ndarray,
        rows: np.ndarray,
        prior: bool,
        tail: int,
        policy: RowPolicy | None,
    ) -> None:
        """planner.rs's ``rollout`` with one member: the sequences of ``rows`` (or, ``prior``,
        π_L closed-loop plus the rows' noise, written into their sequences), then ``tail``
        steps of π_L; rewards summed until each row's terminal step."""
        h = self.config.horizon
        if rows.size == 0:
            return
        model.start(rows, state)
        cur = np.tile(np.asarray(obs, np.float64), (rows.size, 1))
        alive = np.ones(rows.size, bool)
        ret = np.zeros(rows.size)
        span = self.high - self.low
        for t in range(h + tail):
            closed = prior or t >= h
            if closed:
                if policy is None:
                    break
                a = np.asarray(policy(cur), np.float64)
                if prior and t < h:
                    z = self.prior_z[rows, t]
                    a = np.clip(a + self.config.prior_noise * span * z, self.low, self.high)
                    self.seqs[rows, t] = a
            else:
                a = self.seqs[rows, t]
            # The prior rows keep stepping through their horizon (the sequence they stand for
            # needs π_L's actions there); any other row stops at its terminal step.
            writing_prior = prior and t + 1 < h
            step = np.ones(rows.size, bool) if writing_prior else alive
            idx = np.flatnonzero(step)
            o, r, term = model.advance(rows[idx], a[idx])
            cur[idx] = o
            live = alive[idx]
            r = np.where(np.isfinite(r), r, -1e9)
            ret[idx[live]] += r[live]
            alive[idx[live & term]] = False
            if not alive.any() and not writing_prior:
                break
        self.returns[rows] = ret

    def _refit(self) -> float:
        c = self.config
        # Descending return, ties by index (planner.rs's sort).
        self.order = np.argsort(-self.returns, kind="stable")
        elites = self.seqs[self.order[: c.elites]]
        self.mean = elites.mean(axis=0)
        self.var = np.maximum(((elites - self.mean) ** 2).mean(axis=0), self.floor_var)
        if c.keep_elites:
            self.kept[:] = elites
            self.kept_returns[:] = self.returns[self.order[: c.elites]]
        return float(self.returns[self.order[0]])


# --- the agent -------------------------------------------------------------------------------


def pd_rows(pd: Callable[[np.ndarray], np.ndarray]) -> RowPolicy:
    """A row policy from a one-observation policy, row by row (so that row 0 of the prior is
    the policy's own action on each state, bit for bit)."""

    def rows(obs: np.ndarray) -> np.ndarray:
        return np.stack([pd(o) for o in obs])

    return rows


class OracleAgent:
    """Plans every step through :class:`TrueModel` of ``env``: ``planner="project"`` with
    :meth:`CemConfig.project` and task ``hopper``, ``"paper"`` with :meth:`CemConfig.paper`
    and task ``hopper_paper`` (the PD controller's action initialises its μ on a cold
    start). Call :meth:`reset` after every ``env.reset`` (it copies the env's physics, knob
    included, and forgets the warm start); :meth:`act` reads the env's true state."""

    def __init__(
        self,
        env: gym.Env,
        planner: str = "project",
        seed: int = 0,
        policy: Callable[[np.ndarray], np.ndarray] | None = None,
        config: CemConfig | None = None,
    ) -> None:
        if planner not in ("project", "paper"):
            raise ValueError(f"planner must be 'project' or 'paper', not {planner!r}")
        self.env = env
        self.kind = planner
        self.config = config or (CemConfig.project() if planner == "project" else CemConfig.paper())
        self.task = "hopper" if planner == "project" else "hopper_paper"
        self.pd = policy or pd_controller(ENV)
        self.rows = pd_rows(self.pd)
        space = env.action_space
        self.planner = Planner(self.config, space.low, space.high)
        self.rng = np.random.default_rng(seed ^ 0x0AC1E)
        self.model: TrueModel | None = None
        self.last: PlanOutcome | None = None
        self.decision_us: list[float] = []

    def reset(self) -> None:
        """A new episode: the model is the env's physics now."""
        self.model = TrueModel(self.env, self.config.samples, self.task)
        self.planner.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The planner's action from the env's current (true) state."""
        t0 = time.perf_counter()
        if self.model is None:
            self.reset()
        assert self.model is not None
        state = TrueModel.state_of(self.env)
        policy = self.rows if self.config.policy_prior > 0 or self.config.tail > 0 else None
        action, self.last = self.planner.plan(
            self.model, state, obs, self.pd(obs), policy, self.rng
        )
        self.decision_us.append((time.perf_counter() - t0) * 1e6)
        return action


# --- episodes, knob, sweep -------------------------------------------------------------------


def make_env() -> gym.Env:
    env_id, kwargs, _, _ = ENVS[ENV]
    return gym.make(env_id, **kwargs)


def set_gravity(env: gym.Env, multiplier: float) -> None:
    """Gravity × ``multiplier`` of its nominal value (the value before the first change, kept
    where ``rsca.shift.set_mujoco_gravity`` keeps it, so the two agree)."""
    u = env.unwrapped
    nominal = getattr(u, "_rsca_nominal_gravity", None)
    if nominal is None:
        nominal = float(-u.model.opt.gravity[2])
        u._rsca_nominal_gravity = nominal
    u.model.opt.gravity[:] = (0.0, 0.0, -nominal * multiplier)


def run_episode(
    env: gym.Env,
    agent: OracleAgent | None,
    seed: int,
    max_steps: int | None = None,
    pd: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[float, int]:
    """One episode with the oracle (or, ``agent=None``, the PD controller ``pd`` alone):
    ``(return, steps)``."""
    obs, _ = env.reset(seed=seed)
    if agent is not None:
        agent.reset()
    act = agent.act if agent is not None else pd
    assert act is not None
    ret, steps = 0.0, 0
    while True:
        obs, r, term, trunc, _ = env.step(act(obs))
        ret, steps = ret + float(r), steps + 1
        if term or trunc or (max_steps is not None and steps >= max_steps):
            return ret, steps


KNOBS: dict[str, Callable[[gym.Env, float], None]] = {"gravity": set_gravity}
"""the knobs the oracle's sweep can shift (module-level functions: they go to worker processes)"""


def sweep(
    planner: str,
    levels: Sequence[float],
    *,
    seeds: Sequence[int] = (0,),
    episodes_per_level: int = 3,
    max_episode_steps: int | None = None,
    knob: str = "gravity",
    out: str | Path | None = None,
    label: str | None = None,
    workers: int = 1,
) -> dict[str, Any]:
    """The forward–backward sweep of ``rsca.gymnasium.sweep`` with the oracle: the same
    schedule, the same reset seeds (``seed * 100_000 + i``), no warm-up (nothing to learn).
    Returns its records (``rg.sweep``'s schema) and ``summary``; with ``out``, writes the
    records to ``out/records.json`` and, where rsca is installed, ``rsca sweep``'s files
    beside them (``summary`` is then summary.json's content; otherwise None).
    ``label``: print a progress line per level with this prefix; ``workers`` > 1: seeds in
    that many processes (each run is a function of its seed alone)."""
    levels = [float(x) for x in levels]
    if not levels or any(not b > a for a, b in zip(levels, levels[1:])):
        raise ValueError("levels must be non-empty and strictly ascending")
    if knob not in KNOBS:
        raise ValueError(f"the oracle has no knob {knob!r} ({', '.join(KNOBS)})")
    t_start = time.monotonic()
    jobs = [
        (planner, seed, levels, episodes_per_level, max_episode_steps, knob, label)
        for seed in seeds
    ]
    if workers <= 1 or len(jobs) <= 1:
        runs = [sweep_run(*j) for j in jobs]
    else:
        import concurrent.futures
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        with concurrent.futures.ProcessPoolExecutor(
            min(workers, len(jobs)), mp_context=ctx
        ) as pool:
            runs = list(pool.map(sweep_run, *zip(*jobs)))
    config = planner_config(planner, knob, levels, seeds, episodes_per_level)
    config["max_episode_steps"] = max_episode_steps
    payload = {
        "config": config,
        "levels": levels,
        "main": runs,
        "full": None,
        "wall_seconds": time.monotonic() - t_start,
    }
    summary = write(payload, Path(out)) if out is not None else None
    return {**payload, "summary": summary}


def sweep_run(
    planner: str,
    seed: int,
    levels: list[float],
    episodes_per_level: int,
    max_episode_steps: int | None,
    knob: str,
    label: str | None,
) -> dict[str, Any]:
    """One seed's run of :func:`sweep` (``rg.sweep``'s run record)."""
    schedule = [("load", lv) for lv in levels] + [("unload", lv) for lv in reversed(levels)]
    env = make_env()
    agent = OracleAgent(env, planner, seed)
    run: dict[str, Any] = {
        "levels": [],
        "h_calls": 0,
        "decisions": 0,
        "trace": None,
        "plan_us": [],
        "step_us": [],
    }
    index = 0
    for phase, level in schedule:
        KNOBS[knob](env, level)
        rec: dict[str, Any] = {
            "phase": phase,
            "level": level,
            "episodes": [],
            "u_sum": 0.0,
            "surprise_sum": 0.0,
            "signal_sum": 0.0,
            "alpha_sum": 0.0,
            "decisions": 0,
            "buffer_mean_difficulty": None,
        }
        for _ in range(episodes_per_level):
            n_before = len(agent.decision_us)
            ret, steps = run_episode(env, agent, seed * 100_000 + index, max_episode_steps)
            index += 1
            times = agent.decision_us[n_before:]
            # Always slow: every decision is a plan (alpha 1), no switches.
            rec["episodes"].append(
                {
                    "ret": ret,
                    "steps": steps,
                    "switches": 0,
                    "slow_proposed": steps,
                    "slow_executed": steps,
                }
            )
            rec["alpha_sum"] += float(steps)
            rec["decisions"] += steps
            run["h_calls"] += steps
            run["decisions"] += steps
            run["plan_us"] += times
            run["step_us"] += times
        run["levels"].append(rec)
        if label is not None:
            mean = np.mean([x["ret"] for x in rec["episodes"]])
            print(f"{label}: seed {seed} {phase:6} level {level:g}: return {mean:.1f}", flush=True)
    env.close()
    return run


def planner_config(
    planner: str, knob: str, levels: list[float], seeds: Sequence[int], episodes_per_level: int
) -> dict[str, Any]:
    """The sweep config of an oracle run (rsca-lab's ``SweepConfig`` fields, as rsca-lab's
    own stress variants ``oracle``/``oracle_paper`` set them)."""
    cfg = CemConfig.project() if planner == "project" else CemConfig.paper()
    env_id = ENVS[ENV][0]
    return {
        "env": env_id,
        "seeds": len(seeds),
        "first_seed": int(seeds[0]) if len(seeds) else 0,
        "knob": knob,
        "levels": levels,
        "episodes_per_level": episodes_per_level,
        "failure_threshold": None,
        "compare_full_ensemble": False,
        "pretrain": {"transitions": 0},
        "oracle": True,
        "task": "hopper" if planner == "project" else "hopper_paper",
        "agent": {"gate": {"kind": "always_slow"}, "planner": cfg.as_json()},
    }


def write(payload: dict[str, Any], out: Path) -> dict[str, Any] | None:
    """``out/records.json``, then (if rsca is importable) ``rsca._rsca.write_sweep``'s files
    (summary.json, levels.csv, …), whose parsed summary it returns (None without rsca)."""
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps(payload)
    (out / "records.json").write_text(text)
    try:
        from rsca import _rsca
    except ImportError:
        return None
    summary, _ = _rsca.write_sweep(text, str(out))
    return json.loads(summary)


# --- CLI -------------------------------------------------------------------------------------


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", default="1,2,3,4,5", help="gravity multipliers, ascending")
    ap.add_argument("--episodes", type=int, default=1, help="per level (and phase with --sweep)")
    ap.add_argument("--planner", choices=("project", "paper", "both"), default="both")
    ap.add_argument("--seed", type=int, default=0, help="the first seed")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=None, help="cap per episode")
    ap.add_argument("--sweep", action="store_true", help="the forward–backward stress sweep")
    ap.add_argument("--workers", type=int, default=1, help="with --sweep: seeds in processes")
    ap.add_argument("--out", default="results", help="with --sweep: <out>/stress/hopper-oracle*/")
    a = ap.parse_args()
    levels = [float(x) for x in a.levels.split(",")]
    planners = ["paper", "project"] if a.planner == "both" else [a.planner]
    seeds = list(range(a.seed, a.seed + a.seeds))
    name = {"paper": "oracle_paper", "project": "oracle"}
    if a.sweep:
        for p in planners:
            out = Path(a.out) / "stress" / f"{ENV}-{name[p]}"
            rec = sweep(
                p,
                levels,
                seeds=seeds,
                episodes_per_level=a.episodes,
                max_episode_steps=a.max_steps,
                out=out,
                label=name[p],
                workers=a.workers,
            )
            us = [x for r in rec["main"] for x in r["plan_us"]]
            print(f"{name[p]}: {timing(us)}; files under {out}/")
        return
    env = make_env()
    pd = pd_controller(ENV)
    cols = ["pd", *(name[p] for p in planners)]
    print(f"Hopper-v5, gravity ×level, {a.episodes} episode(s) × {len(seeds)} seed(s) per level")
    print(f"{'×':>5} " + " ".join(f"{c:>14}" for c in cols) + "   (mean return; mean steps)")
    times: dict[str, list[float]] = {p: [] for p in planners}
    for level in levels:
        set_gravity(env, level)
        cells = []
        for c in cols:
            rets, steps = [], []
            for seed in seeds:
                agent = None if c == "pd" else OracleAgent(env, planners[cols.index(c) - 1], seed)
                for i in range(a.episodes):
                    r, n = run_episode(env, agent, seed * 100_000 + i, a.max_steps, pd)
                    rets.append(r)
                    steps.append(n)
                if agent is not None:
                    times[agent.kind] += agent.decision_us
            cells.append(f"{np.mean(rets):>8.1f} ({np.mean(steps):>4.0f})")
        print(f"{level:>5g} " + " ".join(f"{x:>14}" for x in cells), flush=True)
    for p in planners:
        print(f"{name[p]}: {timing(times[p])}")


def timing(us: list[float]) -> str:
    if not us:
        return "no decisions"
    return (
        f"{len(us)} decisions, time per decision median {np.median(us) / 1e3:.1f} ms, "
        f"p90 {np.percentile(us, 90) / 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()
