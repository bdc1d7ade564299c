"""The classical gradient-formation baseline: converges where it should, refuses what it cannot do."""

from __future__ import annotations

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.control.classical import GradientFormationPolicy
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
