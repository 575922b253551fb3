"""Difficulty setters that are right for each simulator.

Each ``set_*`` function changes one physical parameter of a live environment, effective from
its next step, the way that simulator needs it (see the traps each one avoids);
:func:`for_env` returns the default one-argument setter ``setter(level)`` for a known env, as
:func:`rsca.gymnasium.sweep` takes it. Levels mean what rsca-envs' difficulty knobs mean
(CartPole and Pendulum: gravity in m/s²; Acrobot and MountainCar: a scale δ, nominal 1).

- gymnasium's classic control: parameters live on ``env.unwrapped`` (setting ``env.gravity``
  on a ``gym.make`` wrapper changes nothing); CartPole's ``total_mass`` and
  ``polemass_length`` are derived once in ``__init__`` and are recomputed here.
- MuJoCo (Hopper, Ant, …): ``model.body_mass`` by body name, inertia scaled with the mass;
  ``model.opt.gravity``.
- pybullet: ``p.setGravity`` and ``p.changeDynamics(body, link, mass=…)``.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Callable

from ._errors import SpecError

__all__ = [
    "for_env",
    "set_acrobot_scale",
    "set_cartpole_gravity",
    "set_cartpole_masses",
    "set_mountaincar_continuous_gravity",
    "set_mountaincar_continuous_power",
    "set_mountaincar_gravity",
    "set_mujoco_actuator_strength",
    "set_mujoco_body_mass",
    "set_mujoco_gravity",
    "set_pendulum",
    "set_pybullet_gravity",
    "set_pybullet_link_mass",
]

Setter = Callable[[float], None]


def _u(env: Any) -> Any:
    return getattr(env, "unwrapped", env)


def _positive(name: str, x: float) -> float:
    x = float(x)
    if not (math.isfinite(x) and x > 0):
        raise SpecError(f"{name} must be finite and > 0, got {x}")
    return x


# --- gymnasium classic control -------------------------------------------------------------


def set_cartpole_gravity(env: Any, g: float) -> None:
    """CartPole gravity in m/s² (read every step: effective at once)."""
    _u(env).gravity = _positive("gravity", g)


def set_cartpole_masses(
    env: Any,
    *,
    masscart: float | None = None,
    masspole: float | None = None,
    length: float | None = None,
) -> None:
    """CartPole's cart mass, pole mass and half-length; recomputes ``total_mass`` and
    ``polemass_length``, which gymnasium derives only once in ``__init__``."""
    u = _u(env)
    if masscart is not None:
        u.masscart = _positive("masscart", masscart)
    if masspole is not None:
        u.masspole = _positive("masspole", masspole)
    if length is not None:
        u.length = _positive("length", length)
    u.total_mass = u.masspole + u.masscart
    u.polemass_length = u.masspole * u.length


def set_acrobot_scale(env: Any, delta: float) -> None:
    """Acrobot scale δ (rsca-envs' knob): link lengths, masses and COM positions ×δ, moment
    of inertia ×δ³. Set on the instance (the ``LINK_*`` values are class attributes);
    ``LINK_LENGTH_2`` is set too although gymnasium's dynamics never read it."""
    d = _positive("delta", delta)
    u = _u(env)
    u.LINK_LENGTH_1 = 1.0 * d
    u.LINK_LENGTH_2 = 1.0 * d
    u.LINK_MASS_1 = 1.0 * d
    u.LINK_MASS_2 = 1.0 * d
    u.LINK_COM_POS_1 = 0.5 * d
    u.LINK_COM_POS_2 = 0.5 * d
    u.LINK_MOI = 1.0 * d**3


def set_mountaincar_gravity(env: Any, delta: float) -> None:
    """MountainCar-v0 gravity ×δ (``unwrapped.gravity = 0.0025·δ``)."""
    _u(env).gravity = 0.0025 * _positive("delta", delta)


def set_mountaincar_continuous_power(env: Any, power: float) -> None:
    """MountainCarContinuous engine power (``unwrapped.power``, nominal 0.0015)."""
    _u(env).power = _positive("power", power)


class _ScaledCos:
    """Stands in for the ``math`` module inside gymnasium's continuous_mountain_car.py, whose
    ``step`` hard-codes the gravity term ``0.0025 * math.cos(3 * position)``."""

    def __init__(self, real: Any) -> None:
        self._real = real
        self.scale = 1.0

    def cos(self, x: float) -> float:
        return self.scale * self._real.cos(x)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)


def set_mountaincar_continuous_gravity(env: Any, delta: float) -> None:
    """MountainCarContinuous gravity ×δ, rsca-envs' knob for this env.

    gymnasium has no attribute for it (``0.0025`` is a literal in ``step``), so the module's
    ``math.cos`` is scaled by δ: this is **process-wide**, for every MountainCarContinuous of
    this process (and the car's drawn tilt in ``render``). δ = 1 restores gymnasium exactly.
    """
    d = _positive("delta", delta)
    module = sys.modules.get(type(_u(env)).__module__)
    if module is None or not hasattr(module, "math"):
        raise SpecError("not gymnasium's MountainCarContinuous (no module-level math)")
    shim = module.math
    if not isinstance(shim, _ScaledCos):
        shim = _ScaledCos(shim)
        module.math = shim
    shim.scale = d


def set_pendulum(
    env: Any,
    *,
    g: float | None = None,
    m: float | None = None,
    l: float | None = None,  # noqa: E741 - gymnasium's name
) -> None:
    """Pendulum gravity ``g`` (m/s², rsca-envs' knob), mass ``m`` and length ``l``."""
    u = _u(env)
    if g is not None:
        u.g = _positive("g", g)
    if m is not None:
        u.m = _positive("m", m)
    if l is not None:
        u.l = _positive("l", l)


# --- MuJoCo ---------------------------------------------------------------------------------


def _mj_model(env: Any) -> Any:
    model = getattr(_u(env), "model", None)
    if model is None or not hasattr(model, "body_mass"):
        raise SpecError("not a MuJoCo env (no unwrapped.model.body_mass)")
    return model


def set_mujoco_body_mass(
    env: Any,
    body: str = "torso",
    *,
    mass: float | None = None,
    scale: float | None = None,
    scale_inertia: bool = True,
) -> float:
    """Sets a MuJoCo body's mass by name: ``mass`` in kg, or ``scale`` × its nominal mass (the
    value before rsca's first change). With ``scale_inertia`` the body's inertia is scaled by
    the same factor (a denser body of the same shape), so the model stays consistent.
    Returns the new mass. (Hopper starts in the air: a change shows once it lands.)"""
    import mujoco

    model = _mj_model(env)
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    if bid < 0:
        raise SpecError(f"the model has no body named {body!r}")
    u = _u(env)
    nominal = getattr(u, "_rsca_nominal_mass", None)
    if nominal is None:
        nominal = {}
        u._rsca_nominal_mass = nominal
    if bid not in nominal:
        nominal[bid] = (float(model.body_mass[bid]), model.body_inertia[bid].copy())
    m0, i0 = nominal[bid]
    if (mass is None) == (scale is None):
        raise SpecError("give exactly one of mass= and scale=")
    new = _positive("mass", mass) if mass is not None else m0 * _positive("scale", scale)
    model.body_mass[bid] = new
    if scale_inertia:
        model.body_inertia[bid] = i0 * (new / m0)
    return new


def set_mujoco_gravity(env: Any, g: float | None = None, *, scale: float | None = None) -> float:
    """MuJoCo gravity: ``model.opt.gravity = (0, 0, -g)``, ``g`` in m/s², or ``scale`` × its
    nominal magnitude (the value before rsca's first change). Returns the new ``g``."""
    model = _mj_model(env)
    u = _u(env)
    nominal = getattr(u, "_rsca_nominal_gravity", None)
    if nominal is None:
        nominal = float(-model.opt.gravity[2])
        u._rsca_nominal_gravity = nominal
    if (g is None) == (scale is None):
        raise SpecError("give exactly one of g and scale=")
    new = _positive("g", g) if g is not None else nominal * _positive("scale", scale)
    model.opt.gravity[:] = (0.0, 0.0, -new)
    return new


def set_mujoco_actuator_strength(env: Any, scale: float) -> None:
    """Every MuJoCo actuator's strength as ``scale`` × its nominal value: the gear (the factor
    from control to force or torque) of each actuator, relative to the values before rsca's
    first change, so a weaker motor (``scale < 1``) or a stronger one. The action space is
    unchanged: the same command gives ``scale`` times the force."""
    model = _mj_model(env)
    u = _u(env)
    nominal = getattr(u, "_rsca_nominal_gear", None)
    if nominal is None:
        nominal = model.actuator_gear.copy()
        u._rsca_nominal_gear = nominal
    model.actuator_gear[:] = nominal * _positive("scale", scale)


# --- pybullet -------------------------------------------------------------------------------


def set_pybullet_gravity(g: float, *, physics_client: int = 0) -> None:
    """pybullet gravity ``(0, 0, -g)`` (effective from the next ``stepSimulation``)."""
    import pybullet as p

    p.setGravity(0, 0, -_positive("g", g), physicsClientId=physics_client)


def set_pybullet_link_mass(body: int, link: int, mass: float, *, physics_client: int = 0) -> None:
    """A pybullet link's mass (``link = -1`` is the base), via ``p.changeDynamics``."""
    import pybullet as p

    p.changeDynamics(body, link, mass=_positive("mass", mass), physicsClientId=physics_client)


# --- defaults -------------------------------------------------------------------------------


def for_env(env: Any) -> Setter:
    """The default difficulty setter of a gymnasium env, by its id: CartPole and Pendulum
    gravity, Acrobot δ, MountainCar(Continuous) gravity δ, and for MuJoCo envs (Hopper, Ant,
    …) the torso's mass scale."""
    env_id = getattr(getattr(env, "spec", None), "id", "") or ""
    name = env_id.split("/")[-1].split("-")[0]
    table: dict[str, Setter] = {
        "CartPole": lambda x: set_cartpole_gravity(env, x),
        "Acrobot": lambda x: set_acrobot_scale(env, x),
        "MountainCar": lambda x: set_mountaincar_gravity(env, x),
        "MountainCarContinuous": lambda x: set_mountaincar_continuous_gravity(env, x),
        "Pendulum": lambda x: set_pendulum(env, g=x),
    }
    if name in table:
        return table[name]
    if hasattr(_u(env), "model") and hasattr(_u(env).model, "body_mass"):

        def torso_mass_scale(x: float) -> None:
            set_mujoco_body_mass(env, "torso", scale=x)

        return torso_mass_scale
    raise SpecError(f"no default difficulty setter for {env_id or env!r}: pass one")
