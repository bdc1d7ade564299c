"""The RLlib view refuses bad actions: ``quadformation_env.wrappers.rllib.SwarmMultiAgentEnv.step``.

Each bad call raises ``ValueError`` naming the agent and leaves the env as it was: the next valid
step equals, bit for bit, that of a twin env that never saw the bad call. (The env's other
behaviour is tested in ``tests/test_ray.py``.) Skips without the ``ray`` extra.
"""

from __future__ import annotations

import re
from collections import defaultdict
from types import MappingProxyType

import numpy as np
import pytest

pytest.importorskip("ray")

from quadformation_env.wrappers.rllib import SwarmMultiAgentEnv, agent_id, agent_row  # noqa: E402

CONFIG = {"num_swarms": 2, "scenario": "paper", "duration": 5.0}  # wrench mode: A = 4, 2 swarms of 3
BAD = "s1_quad_1"  # the live agent whose action is spoilt


@pytest.fixture(scope="module")
def pair():
    """Two envs of the same config; every test resets both alike, so they stay twins."""
    return SwarmMultiAgentEnv(dict(CONFIG)), SwarmMultiAgentEnv(dict(CONFIG))


def _actions(env, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    return {a: rng.uniform(-0.3, 0.3, env.core.action_dim).astype(np.float32) for a in env.agents}


@pytest.fixture
def twins(pair):
    """``(env, twin)`` reset with the same seed and stepped twice with the same actions."""
    for env in pair:
        env.reset(seed=5)
    for k in range(2):
        for env in pair:
            env.step(_actions(env, k))
    return pair


def _refused(env, action_dict, *names) -> str:
    """Step with ``action_dict``; assert a ValueError whose message names every one of ``names``."""
    with pytest.raises(ValueError) as exc:
        env.step(action_dict)
    msg = str(exc.value)
    for name in names:
        assert repr(name) in msg, msg
    assert len(msg) < 400, msg  # short: a few ids and a count, not every id
    return msg


def _assert_unchanged(env, twin, seed: int = 99) -> None:
    """The next valid step of ``env`` equals its twin's, bit for bit."""
    assert env.agents == twin.agents
    np.testing.assert_array_equal(env.core.state(), twin.core.state())
    out, ref = env.step(_actions(env, seed)), twin.step(_actions(twin, seed))
    assert out[0].keys() == ref[0].keys()
    for a in ref[0]:
        np.testing.assert_array_equal(out[0][a], ref[0][a])
    assert out[1:] == ref[1:]  # rewards, terminateds, truncateds, infos
    np.testing.assert_array_equal(env.core.state(), twin.core.state())


def _with(env, key, value, drop=None) -> dict:
    act = _actions(env, 7)
    act.pop(drop, None)
    act[key] = value
    return act


# ----------------------------------------------------------------------------- agent ids
def test_out_of_range_agent_index_is_refused_not_moved_to_the_next_swarm(twins):
    env, twin = twins
    msg = _refused(env, _with(env, "s0_quad_3", np.zeros(4)), "s0_quad_3")
    assert "unknown" in msg and "6 of 6" in msg
    _assert_unchanged(env, twin)


def test_negative_agent_index_is_refused(twins):
    env, twin = twins
    _refused(env, _with(env, "s0_quad_-1", np.zeros(4)), "s0_quad_-1")
    _assert_unchanged(env, twin)


@pytest.mark.parametrize("key", ["s00_quad_1", "s0_quad_01", "s2_quad_0", "x", "", "s0_quad_0 ", 0, 1.5, None,
                                 ("s0_quad_0",)])
def test_unknown_or_non_string_agent_id_is_refused(twins, key):
    env, twin = twins
    _refused(env, _with(env, key, np.zeros(4)), key)
    _assert_unchanged(env, twin)


def test_agent_of_an_ended_swarm_is_refused(twins):
    env, twin = twins
    flip = np.ones(4, np.float32)  # full thrust and torque: swarm 0 overturns, swarm 1 hovers
    for _ in range(300):
        for e in twins:
            e.step({a: flip if a.startswith("s0_") else np.zeros(4, np.float32) for a in e.agents})
        if env.agents != env.possible_agents:
            break
    assert env.agents == [agent_id(1, i) for i in range(3)], "swarm 0 did not end alone"
    act = {a: np.zeros(4) for a in env.agents} | {"s0_quad_0": np.zeros(4)}
    msg = _refused(env, act, "s0_quad_0")
    assert "ended" in msg and "3 of 6" in msg
    _assert_unchanged(env, twin)


def test_missing_live_agent_is_refused_not_given_the_zero_action(twins):
    env, twin = twins
    act = _actions(env, 7)
    del act[BAD]
    msg = _refused(env, act, BAD)
    assert "no action" in msg
    dd = defaultdict(lambda: np.zeros(4), act)  # a defaultdict does not make up the missing action
    _refused(env, dd, BAD)
    assert BAD not in dd
    _assert_unchanged(env, twin)


# ----------------------------------------------------------------------------- actions
@pytest.mark.parametrize("value, what", [
    pytest.param(0.5, "shape", id="scalar"),
    pytest.param(np.zeros((1, 4)), "shape", id="1x4"),
    pytest.param(np.zeros(3), "shape", id="short"),
    pytest.param(np.zeros(4, complex), "cast", id="complex"),
    pytest.param(["a", "b", "c", "d"], "cast", id="strings"),
    pytest.param(np.array([0.0, np.nan, 0.0, 0.0]), "finite", id="nan"),
    pytest.param([0.0, 0.0, np.inf, 0.0], "finite", id="inf"),
])
def test_bad_action_is_refused_naming_the_agent(twins, value, what):
    env, twin = twins
    msg = _refused(env, _with(env, BAD, value))
    assert f"agent {BAD}" in msg and what in msg, msg
    _assert_unchanged(env, twin)


@pytest.mark.parametrize("value", [None, [np.zeros(4)] * 6, np.zeros((6, 4)), "s0_quad_0"],
                         ids=["none", "list", "array", "string"])
def test_action_dict_that_is_not_a_mapping_is_refused(twins, value):
    env, twin = twins
    with pytest.raises(ValueError, match="must be a mapping"):
        env.step(value)
    _assert_unchanged(env, twin)


def test_any_mapping_in_any_order_steps_like_the_dict(twins):
    env, twin = twins
    act = _actions(env, 99)
    shuffled = MappingProxyType({a: [float(x) for x in act[a]] for a in reversed(list(act))})
    out, ref = env.step(shuffled), twin.step(act)
    for a in ref[0]:
        np.testing.assert_array_equal(out[0][a], ref[0][a])
    assert out[1:] == ref[1:]


# ----------------------------------------------------------------------------- agent_row
def test_agent_row_parses_canonical_ids_only():
    assert agent_row("s0_quad_0", 3) == 0 and agent_row("s2_quad_1", 3) == 7 and agent_row("s10_quad_2", 3) == 32
    assert agent_row(agent_id(4, 5), 6) == 29
    for bad in ("s0_quad_3", "s0_quad_-1", "s-1_quad_0", "s00_quad_1", "s0_quad_01", "s0_quad_", "x", "s0_quad_1x",
                "s+1_quad_0", "s 1_quad_0", "s\u0661_quad_0", 0, None):
        with pytest.raises(ValueError, match=re.escape(repr(bad))):
            agent_row(bad, 3)
