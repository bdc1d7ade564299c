"""The rollout recorder against the public ParallelEnv, step by step."""

from __future__ import annotations

import numpy as np

import quadformation_env as qf
from quadformation_env.control import expert as ex
from quadformation_env.harness.policies import expert_spec, hover_spec
from quadformation_env.harness.rollout import record
from quadformation_env.scenarios import InitialState


def test_every_step_recording_is_the_parallel_env_episode():
    """metric_dt=None samples every agent step; each series equals what the ParallelEnv shows."""
    rec = record(expert_spec(), "paper", seeds=(4,), duration=0.6, metric_dt=None)
    env = qf.parallel_env("paper", duration=0.6)
    obs, _ = env.reset(seed=4)
    policy = qf.ExpertPolicy(env)
    n, leader = env.scenario.n, env.scenario.leader
    d_c = env.scenario.constraints.collision_distance
    icpt, vt_err, min_d, flagged = [], [], np.inf, {k: 0 for k in rec.violation_steps}
    while env.agents:
        act = policy(obs)
        s = env.state()
        vt_err.append(np.linalg.norm(policy.diagnostics[0, leader, ex.D_VT_HAT:ex.D_VT_HAT + 3]
                                     - s[18 * n + 3:18 * n + 6]))
        obs, _, _, _, infos = env.step(act)
        inf = list(infos.values())
        icpt.append(inf[0]["interception_error"])
        min_d = min(min_d, min(i["margin_collision"] for i in inf) + d_c)
        for k in flagged:
            flagged[k] += any(i[f"cost_{k}"] > 0 for i in inf)
    assert len(rec.t) == len(icpt) + 1 and rec.t[1] == env.core.agent_dt
    np.testing.assert_allclose(rec.interception[1:, 0], icpt, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.target_velocity_error[:-1, 0], vt_err, rtol=0, atol=1e-12)
    assert np.isnan(rec.target_velocity_error[-1, 0])  # no call on the terminal observation
    assert rec.min_distance[0] <= min_d + 1e-12
    assert {k: int(v[0]) for k, v in rec.violation_steps.items()} == flagged
    pos = env.core.x[0, :, 0:3]
    e = np.linalg.norm(pos[rec.edges[:, 0]] - pos[rec.edges[:, 1]], axis=-1) - env.core.edge_d
    np.testing.assert_allclose(rec.final_edge_error[0], e, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.formation_rms[-1, 0], np.sqrt(np.mean(e**2)), rtol=1e-12)


def test_prepare_redraws_before_anything_is_recorded():
    """A prepare hook that redraws swarm 1 changes only swarm 1's episode, and its initial state is the redrawn one."""
    calls = []

    def redraw(core, generators, obs):
        calls.append(core.x[..., 0:3].copy())
        return core.reset(generators, np.array([False, True]))

    base = qf.make_scenario("paper")
    kw = dict(duration=0.2, initial=InitialState(positions=base.initial.positions, position_jitter=1.0))
    plain = record(expert_spec(), "paper", seeds=(3, 9), **kw)
    redrawn = record(expert_spec(), "paper", seeds=(3, 9), prepare=redraw, **kw)
    assert len(calls) == 1
    np.testing.assert_array_equal(calls[0], plain.initial_positions)
    np.testing.assert_array_equal(redrawn.initial_positions[0], plain.initial_positions[0])
    assert not np.array_equal(redrawn.initial_positions[1], plain.initial_positions[1])
    np.testing.assert_array_equal(redrawn.interception[:, 0], plain.interception[:, 0])


def test_a_policy_without_an_estimator_has_no_velocity_error():
    rec = record(hover_spec(), "paper", seeds=(0,), duration=0.1)
    assert np.isnan(rec.target_velocity_error).all()
