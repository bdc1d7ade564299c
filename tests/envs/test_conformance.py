"""PettingZoo's and Gymnasium's own checkers over every scenario and every action mode.

The matrix is generated from ``SCENARIOS x ACTION_MODES`` (a mode that needs a motor model
only where the scenario has one), plus a few keyword variants of the options that change the
views' shapes or clocks.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

import quadformation_env as qf
from quadformation_env.dynamics import Actuation
from quadformation_env.envs.modes import ACTION_MODES, MODES
from quadformation_env.scenarios import SCENARIOS, make_scenario


def _scenario(name):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # pyramid_ambiguous warns about an uncovered pair, by design
        return make_scenario(name)


MATRIX = [(s, {"action_mode": m}) for s in SCENARIOS for m in ACTION_MODES
          if _scenario(s).motors or not MODES[m].needs_motors]
VARIANTS = [
    ("paper", {"sensor_noise": None, "disturbance": None}),
    ("octahedron", {"agent_dt": 0.01}),
    ("k5", {"duration": 0.2}),
    ("tetrahedron", {"action_mode": "residual", "agent_dt": 0.004, "residual_scale": 0.5}),
    ("paper", {"action_mode": "velocity", "agent_dt": 0.1, "residual_scale": 1.0}),
    ("paper", {"actuation": Actuation(latency_steps=3)}),
]
IDS = [f"{s}-{'-'.join(f'{k}={v}' for k, v in kw.items())}" for s, kw in MATRIX + VARIANTS]


def test_matrix_covers_every_scenario_and_mode():
    assert {s for s, _ in MATRIX} == set(SCENARIOS)
    assert {kw["action_mode"] for _, kw in MATRIX} == set(ACTION_MODES)
    assert ("crazyflie", {"action_mode": "rotor"}) in MATRIX and ("paper", {"action_mode": "rotor"}) not in MATRIX


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize(("scenario", "kwargs"), MATRIX + VARIANTS, ids=IDS)
def test_parallel_api_and_seed(scenario, kwargs):
    env = qf.parallel_env(scenario, max_steps=25, **kwargs)
    parallel_api_test(env, num_cycles=30)
    parallel_seed_test(lambda: qf.parallel_env(scenario, max_steps=15, **kwargs), num_cycles=15)
    env = qf.parallel_env(scenario, max_steps=3, **kwargs)
    obs, _ = env.reset(seed=1)
    dim = MODES[kwargs.get("action_mode", "wrench")].dim
    for a in env.possible_agents:
        assert obs[a].shape == env.observation_space(a).shape and obs[a].dtype == env.observation_space(a).dtype
        assert env.action_space(a).shape == (dim,) and env.action_space(a).dtype == np.float32
    assert env.state().shape == env.state_space.shape


AEC = [("paper", {"action_mode": m}) for m in ACTION_MODES if not MODES[m].needs_motors]
AEC += [("crazyflie", {"action_mode": "rotor"}), ("tetrahedron", {}), ("gusty_wind", {})]


@pytest.mark.parametrize(("scenario", "kwargs"), AEC, ids=[f"{s}-{kw}" for s, kw in AEC])
def test_aec_api(scenario, kwargs):
    api_test(qf.env(scenario, max_steps=25, **kwargs), num_cycles=20)
