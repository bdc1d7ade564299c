"""The realism features through the PettingZoo / Gymnasium views: conformance, seeding, batching, registry."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.dynamics import Actuation, Wind
from quadformation_env.envs import TERMINATION_REASONS
from quadformation_env.envs.modes import MODES
from quadformation_env.scenarios import (
    CONSTRAINT_NAMES,
    SCENARIOS,
    InitialState,
    Randomization,
    Sensing,
    make_scenario,
)


def test_modes_report_the_same_constraint_signals():
    keys = None
    for mode in MODES:
        env = qf.parallel_env("crazyflie", action_mode=mode, max_steps=3)
        env.reset(seed=0)
        dim = env.action_space("quad_0").shape
        *_, infos = env.step({a: np.zeros(dim, np.float32) for a in env.agents})
        k = set(infos["quad_0"]) - {"expert_flags", "safety_intervened", "safety_amount"}
        keys = k if keys is None else keys
        assert k == keys, mode
        for c in CONSTRAINT_NAMES:
            assert f"cost_{c}" in k and f"margin_{c}" in k
        assert dim == (MODES[mode].dim,)
    assert "overturn" in TERMINATION_REASONS


def realism_scenario():
    sc = make_scenario("paper")
    return make_scenario(
        "paper",
        initial=InitialState(positions=sc.initial.positions, euler=sc.initial.euler, position_jitter=0.5,
                             random_tilt_deg=30.0),
        disturbance_phase_range=3.0,
        vehicles=tuple(v.__class__(**{**v.__dict__, "drag_area": 0.2}) for v in sc.vehicles),
        randomization=Randomization(mass=(0.8, 1.2), inertia=(0.8, 1.2), lag=(0.0, 0.03)),
        wind=Wind(speed_range=(1.0, 3.0), gust_std=1.0, gust_tau=1.0, force_range=(0.5, 1.0), per_vehicle=True),
        sensing=Sensing(delay_steps=2, dropout=0.2),
        actuation=Actuation(latency_steps=1),
    )


@pytest.mark.parametrize(("scenario", "mode"), [(None, "wrench"), ("crazyflie", "rotor"), ("crazyflie", "ctbr")])
def test_batched_equals_sequential_with_realism_features(scenario, mode):
    sc = realism_scenario() if scenario is None else make_scenario(
        scenario, randomization=Randomization(mass=(0.9, 1.1), k_f=(0.9, 1.1), lag=(0.02, 0.04)),
        sensing=Sensing(delay_steps=1, dropout=0.1))
    b, steps = 4, 30
    venv = qf.vector_env(b, sc, action_mode=mode)
    vobs, _ = venv.reset(seed=10)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.1, 0.1, (steps, b, sc.n, 4)).astype(np.float32)
    vhist = [vobs.copy()]
    for k in range(steps):
        vobs, *_ = venv.step(acts[k])
        vhist.append(vobs.copy())
    vhist = np.stack(vhist)
    vstate = venv.state()
    for row in range(b):
        env = qf.parallel_env(sc, action_mode=mode)
        obs, _ = env.reset(seed=10 + row)
        hist = [np.stack([obs[a] for a in env.possible_agents])]
        for k in range(steps):
            obs, *_ = env.step({a: acts[k, row, i] for i, a in enumerate(env.possible_agents)})
            hist.append(np.stack([obs[a] for a in env.possible_agents]))
        np.testing.assert_array_equal(np.stack(hist), vhist[:, row])
        np.testing.assert_array_equal(env.state(), vstate[row])
        np.testing.assert_array_equal(env.core.plant["mass"][0], venv.core.plant["mass"][row])


def test_every_registered_scenario_builds_and_steps():
    assert {"paper", "tetrahedron", "k5", "pyramid_ambiguous", "octahedron", "swarm9", "aggressive_target",
            "gusty_wind", "mismatch", "combined_mismatch", "randomized_mismatch", "crazyflie"} <= set(SCENARIOS)
    for name in SCENARIOS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = qf.parallel_env(name, max_steps=2)
        obs, _ = env.reset(seed=0)
        qf.ExpertPolicy(env).check_funnel(np.stack([obs[a] for a in env.possible_agents])[None])  # feasible start
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
        assert all(np.isfinite(o).all() for o in obs.values()), name
    sc = make_scenario("swarm9")
    assert sc.n == 9 and len(sc.graph.uncovered_pairs(np.asarray(sc.graph.realise()))) == 0
    assert make_scenario("combined_mismatch").duration == 60.0 == make_scenario("randomized_mismatch").duration
    rm = make_scenario("randomized_mismatch").randomization
    assert rm.mass == (0.7, 1.3) and rm.inertia == (0.7, 1.3) and rm.lag == (0.0, 0.04)
    assert make_scenario("paper").randomization is None and make_scenario("paper").wind is None


def test_scenario_realism_validation_names_the_field():
    with pytest.raises(ValueError, match="latency_steps"):
        Actuation(latency_steps=-1)
    with pytest.raises(TypeError, match="sensing"):
        make_scenario("paper", sensing=0.1)
    with pytest.raises(TypeError, match="expert_gains"):
        make_scenario("paper", expert_gains={"k0": 1.0})
    with pytest.raises(ValueError, match="expert_gains"):
        qf.ExpertPolicy(qf.parallel_env(make_scenario("paper", expert_gains=(("no_such_gain", 1.0),))))
    with pytest.raises(ValueError, match="gust_tau"):
        Wind(gust_tau=0.0)


def test_scenario_gains_reach_the_expert():
    env = qf.parallel_env("aggressive_target")
    pol = qf.ExpertPolicy(env)
    assert pol.expert.gains.omega_o == 8.0 and pol.expert.gains.k_T == 1.0
    hosted = qf.parallel_env("aggressive_target", action_mode="residual").core.expert
    assert hosted.gains.omega_o == 8.0
    assert qf.ExpertPolicy(qf.parallel_env("paper")).expert.gains == qf.ExpertGains()
