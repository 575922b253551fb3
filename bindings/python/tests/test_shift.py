"""rsca.shift's setters change what each simulator actually reads."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pybullet as p
import pytest

import rsca
from rsca import shift
from rsca.bullet import CartPoleBullet


def test_cartpole_setters_reach_the_unwrapped_env_and_recompute_derived_fields() -> None:
    env = gym.make("CartPole-v1")
    shift.set_cartpole_gravity(env, 15.0)
    assert env.unwrapped.gravity == 15.0
    shift.set_cartpole_masses(env, masscart=2.0, masspole=0.5, length=0.25)
    u = env.unwrapped
    assert (u.total_mass, u.polemass_length) == (2.5, 0.125)
    with pytest.raises(rsca.SpecError):
        shift.set_cartpole_gravity(env, -1.0)


def test_cartpole_masses_change_the_dynamics() -> None:
    a, b = gym.make("CartPole-v1"), gym.make("CartPole-v1")
    a.reset(seed=0)
    b.reset(seed=0)
    shift.set_cartpole_masses(b, masspole=1.0)
    oa, *_ = a.step(1)
    ob, *_ = b.step(1)
    assert abs(oa[1] - ob[1]) > 1e-3  # the cart accelerates less under a heavier pole


def test_pendulum_and_acrobot_setters() -> None:
    pend = gym.make("Pendulum-v1")
    shift.set_pendulum(pend, g=12.0, m=2.0, l=0.5)
    assert (pend.unwrapped.g, pend.unwrapped.m, pend.unwrapped.l) == (12.0, 2.0, 0.5)
    acro = gym.make("Acrobot-v1")
    shift.set_acrobot_scale(acro, 2.0)
    u = acro.unwrapped
    assert (u.LINK_LENGTH_1, u.LINK_MASS_2, u.LINK_COM_POS_1, u.LINK_MOI) == (2.0, 2.0, 1.0, 8.0)
    assert type(u).LINK_MASS_1 == 1.0  # the class attribute is untouched
    assert shift.for_env(acro) is not None


def test_mujoco_body_mass_scales_from_the_nominal_value_with_its_inertia() -> None:
    env = gym.make("Hopper-v5")
    m = env.unwrapped.model
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    m0, i0 = float(m.body_mass[torso]), m.body_inertia[torso].copy()
    assert shift.set_mujoco_body_mass(env, "torso", scale=3.0) == pytest.approx(3 * m0)
    np.testing.assert_allclose(m.body_inertia[torso], 3 * i0)
    shift.set_mujoco_body_mass(env, "torso", scale=2.0)  # relative to nominal, not to ×3
    assert m.body_mass[torso] == pytest.approx(2 * m0)
    shift.set_mujoco_body_mass(env, "torso", scale=1.0)
    assert m.body_mass[torso] == m0
    np.testing.assert_array_equal(m.body_inertia[torso], i0)
    shift.set_mujoco_gravity(env, 20.0)
    assert m.opt.gravity.tolist() == [0.0, 0.0, -20.0]
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_body_mass(env, "no-such-body", scale=2.0)
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_body_mass(env, "torso", scale=2.0, mass=1.0)
    shift.for_env(env)(2.0)  # the default MuJoCo setter: torso mass scale
    assert m.body_mass[torso] == pytest.approx(2 * m0)


def test_mujoco_actuator_strength_scales_every_gear_from_its_nominal_value() -> None:
    env = gym.make("InvertedPendulum-v5")
    m = env.unwrapped.model
    g0 = m.actuator_gear.copy()
    shift.set_mujoco_actuator_strength(env, 0.2)
    np.testing.assert_allclose(m.actuator_gear, 0.2 * g0)
    shift.set_mujoco_actuator_strength(env, 0.5)  # relative to nominal, not to ×0.2
    np.testing.assert_allclose(m.actuator_gear, 0.5 * g0)
    shift.set_mujoco_actuator_strength(env, 1.0)
    np.testing.assert_array_equal(m.actuator_gear, g0)
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_actuator_strength(env, 0.0)


def test_mujoco_gravity_scales_from_the_nominal_value() -> None:
    env = gym.make("Hopper-v5")
    m = env.unwrapped.model
    g0 = float(-m.opt.gravity[2])
    assert shift.set_mujoco_gravity(env, scale=5.0) == pytest.approx(5 * g0)
    assert m.opt.gravity.tolist() == pytest.approx([0.0, 0.0, -5 * g0])
    assert shift.set_mujoco_gravity(env, scale=2.0) == pytest.approx(2 * g0)  # not 10 × g0
    assert shift.set_mujoco_gravity(env, 20.0) == 20.0
    assert shift.set_mujoco_gravity(env, scale=1.0) == g0
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_gravity(env)
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_gravity(env, 9.0, scale=1.0)
    with pytest.raises(rsca.SpecError):
        shift.set_mujoco_gravity(env, scale=0.0)
    assert m.opt.gravity[2] == -g0


def test_pybullet_gravity_and_link_mass() -> None:
    env = CartPoleBullet()
    try:
        cid = env.physics_client
        shift.set_pybullet_link_mass(env.body, CartPoleBullet.HINGE, 0.4, physics_client=cid)
        assert p.getDynamicsInfo(env.body, CartPoleBullet.HINGE, physicsClientId=cid)[0] == 0.4
        env.reset(seed=0)
        p.resetJointState(env.body, CartPoleBullet.HINGE, 0.2, 0.0, physicsClientId=cid)
        shift.set_pybullet_gravity(30.0, physics_client=cid)
        fast = env.step([0.0])[0][3]
        p.resetJointState(env.body, CartPoleBullet.HINGE, 0.2, 0.0, physicsClientId=cid)
        shift.set_pybullet_gravity(5.0, physics_client=cid)
        slow = env.step([0.0])[0][3]
        assert fast > 2 * slow > 0  # the pole falls faster under more gravity
    finally:
        env.close()
