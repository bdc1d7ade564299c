"""The classical gradient-formation baseline: converges where it should, refuses what it cannot do."""

from __future__ import annotations

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env import obs_layout as ol
from quadformation_env.control.classical import GradientFormationPolicy, VelocityFormationPolicy, VelocityLawGains
from quadformation_env.scenarios import InitialState, Target


def test_gradient_baseline_converges_near_the_formation_without_disturbance():
    env = qf.parallel_env(
        "paper", duration=20.0, disturbance=None, sensor_noise=None, target=Target(kind="stationary"),
        initial=InitialState(positions=((0.0, 0.0, 0.0), (1.3, 0.2, 0.1), (0.4, 0.8, -0.2))),
    )
    obs, _ = env.reset(seed=0)
    pol = GradientFormationPolicy(env)
    while env.agents:
        act = pol(obs)
        assert all(env.action_space(a).contains(act[a]) for a in act)
        obs, rew, term, trunc, infos = env.step(act)
    assert infos["quad_0"]["termination_reason"] == ""
    assert max(infos[a]["formation_error"] for a in infos) < 0.01
    assert infos["quad_0"]["interception_error"] < 0.05  # the leader sits on the stationary target


def test_gradient_baseline_refuses_residual_mode_and_coarse_steps():
    with pytest.raises(ValueError, match="wrench"):
        GradientFormationPolicy(qf.parallel_env("paper", action_mode="residual"))
    with pytest.raises(ValueError, match="agent step"):
        GradientFormationPolicy(qf.parallel_env("paper", agent_dt=0.02))


def test_gradient_baseline_is_batched():
    venv = qf.vector_env(2, "paper", duration=0.2)
    obs, _ = venv.reset(seed=0)
    pol = GradientFormationPolicy(venv)
    for _ in range(100):
        obs, rew, term, trunc, info = venv.step(pol(obs))
    assert np.all(np.isfinite(obs))


def test_velocity_law_commands_are_the_stated_law():
    """Leader: k_T (p_T - p_i); followers: the mean over neighbours of v_j + k_f (|p_ij| - d_ij) u_ij;
    divided by the mode's 3 m/s gain and clipped to the box."""
    env = qf.vector_env(2, "paper", action_mode="velocity", agent_dt=0.1, sensor_noise=None)
    obs, _ = env.reset(seed=3)
    gains = VelocityLawGains(k_T=0.2, k_f=0.3)
    act = VelocityFormationPolicy(env, gains).act(obs)
    assert act.shape == (2, 3, 3) and act.dtype == np.float32
    leader, x = env.scenario.leader, env.core.x
    np.testing.assert_allclose(act[:, leader], np.clip(0.2 * obs[:, leader, ol.TARGET] / 3.0, -1, 1), rtol=1e-6)
    edges, d = env.core.edges, env.core.edge_d
    for b in range(2):
        for i in set(range(3)) - {leader}:
            cmd = np.zeros(3)
            nbrs = [(j if i == k else k, dd) for (k, j), dd in zip(edges, d, strict=True) if i in (k, j)]
            for j, dd in nbrs:
                rel = x[b, j, 0:3] - x[b, i, 0:3]
                cmd += x[b, j, 3:6] + 0.3 * (np.linalg.norm(rel) - dd) * rel / np.linalg.norm(rel)
            np.testing.assert_allclose(act[b, i], np.clip(cmd / len(nbrs) / 3.0, -1, 1), rtol=1e-5, atol=1e-6)


def test_velocity_law_flies_and_refuses_other_modes():
    env = qf.vector_env(1, "paper", action_mode="velocity", agent_dt=0.1)
    obs, _ = env.reset(seed=0)
    policy = VelocityFormationPolicy(env)
    for _ in range(30):
        obs, _, term, _, _ = env.step(policy.act(obs))
        assert not term.any()
    with pytest.raises(ValueError, match="velocity"):
        VelocityFormationPolicy(qf.vector_env(1, "paper"))
