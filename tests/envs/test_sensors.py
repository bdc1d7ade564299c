"""Sensing: measurement delay (ring buffer) and neighbour dropout (mask 0), and the expert on masked slots."""

from __future__ import annotations

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env import obs_layout as ol
from quadformation_env.control.hosted import BatchedExpert
from quadformation_env.envs.sensors import MEASURED_END
from quadformation_env.scenarios import Constraints, Sensing, make_scenario


def rollout(sc, steps, seed=0):
    env = qf.parallel_env(sc, constraints=Constraints(terminate_on=()))
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        obs, *_ = env.step({a: rng.uniform(-0.05, 0.05, 4).astype(np.float32) for a in env.agents})
        out.append(np.stack([obs[a] for a in env.possible_agents]))
    return np.stack(out), env


def measured(o):
    return np.concatenate([o[..., :MEASURED_END], o[..., ol.NEIGHBOURS_START:]], -1)


@pytest.mark.parametrize("noise", [None, "default"])
def test_delay_shifts_the_measurements_by_whole_samples(noise):
    kw = {} if noise else {"sensor_noise": None}
    base = make_scenario("tetrahedron", **kw)
    d = 4
    ref, _ = rollout(base, 30)
    late, _ = rollout(make_scenario(base, sensing=Sensing(delay_steps=d)), 30)
    np.testing.assert_array_equal(measured(late[d:]), measured(ref[:-d]))
    for k in range(d):  # the first samples repeat the measurement of t = 0
        np.testing.assert_array_equal(measured(late[k]), measured(ref[0]))
    # the clock and the configuration are not delayed
    for idx in (ol.TIME, ol.FUNNEL_L, ol.FUNNEL_U, ol.LEADER):
        np.testing.assert_array_equal(late[..., idx], ref[..., idx])


def test_dropout_masks_slots_with_the_stated_probability():
    p = 0.2
    obs, env = rollout(make_scenario("octahedron", sensing=Sensing(dropout=p)), 400)
    k = env.core.max_degree
    masks = np.stack([obs[..., ol.slot_start(s) + ol.SLOT_MASK] for s in range(k)], -1)
    occupied = env.core.slot_nbr >= 0
    frac = 1.0 - masks[..., occupied].mean()
    assert abs(frac - p) < 0.02  # 401 samples x 30 slots
    dropped = masks == 0.0
    for s in range(k):  # a dropped slot is all zeros, exactly like an empty one
        block = obs[..., ol.slot_start(s) : ol.slot_start(s) + ol.SLOT_SIZE]
        assert np.all(block[dropped[..., s]] == 0.0)
    # independent per agent: i losing j does not mean j loses i
    m01 = masks[:, 0, 0] == 0  # quad_0's slot 0 is quad_1
    m10 = masks[:, 1, 0] == 0  # quad_1's slot 0 is quad_0
    assert env.core.slot_nbr[0, 0] == 1 and env.core.slot_nbr[1, 0] == 0
    assert (m01 != m10).any()
    ref, _ = rollout(make_scenario("octahedron"), 5)
    assert np.all(np.stack([ref[..., ol.slot_start(s)] for s in range(k)], -1)[..., occupied] == 1.0)


def test_sensing_is_bitwise_batch_independent_and_seeded():
    sc = make_scenario("paper", sensing=Sensing(delay_steps=3, dropout=0.3))
    a, _ = rollout(sc, 40, seed=5)
    b, _ = rollout(sc, 40, seed=5)
    c, _ = rollout(sc, 40, seed=6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_expert_skips_a_masked_neighbour_slot():
    """control/expert.py reads a slot only when its mask is 1: garbage behind mask 0 is ignored."""
    env = qf.vector_env(1, "tetrahedron")
    obs, _ = env.reset(seed=0)
    core = env.core
    p = core.params
    masked = obs.astype(np.float64).copy()
    s = ol.slot_start(1)
    masked[0, 0, s : s + ol.SLOT_SIZE] = 0.0
    garbage = masked.copy()
    garbage[0, 0, s + 1 : s + ol.SLOT_SIZE] = np.array([7.0, -3.0, 9.0, 1e3, 5.0, -2.0, 4.0])
    out = []
    for o in (masked, garbage, obs.astype(np.float64)):
        ex = BatchedExpert(1, core.n, core.max_degree, p, (p["f_max"], p["tau_max"]), core.funnel, 0.002)
        out.append(ex(o).copy())
    np.testing.assert_array_equal(out[0], out[1])
    assert not np.array_equal(out[0][0, 0], out[2][0, 0])  # the slot did matter when unmasked
    np.testing.assert_array_equal(out[0][0, 1:], out[2][0, 1:])  # the other agents are unaffected


def test_expert_flies_with_delay_and_dropout():
    env = qf.parallel_env("degraded_sensing", duration=3.0)
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pol(obs))
        assert not any(term.values())
    assert all(np.isfinite(o).all() for o in obs.values())


def test_sensing_validation():
    with pytest.raises(ValueError, match="dropout"):
        Sensing(dropout=1.0)
    with pytest.raises(ValueError, match="delay_steps"):
        Sensing(delay_steps=-1)
    with pytest.raises(ValueError, match="delay_steps"):
        Sensing(delay_steps=1.5)
    assert make_scenario("degraded_sensing", sensing=None).sensing == Sensing()
