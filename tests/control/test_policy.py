"""ExpertPolicy as a policy, the residual mode, and the documented failure cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env import obs_layout as ol
from quadformation_env.scenarios import Constraints


def expert_rollout(seconds, seed=1, **kw):
    env = qf.parallel_env("paper", duration=seconds, **kw)
    obs, _ = env.reset(seed=seed)
    pol = qf.ExpertPolicy(env)
    states = []
    while env.agents:
        obs, *_ = env.step(pol(obs))
        states.append(env.state())
    return np.stack(states)


@pytest.mark.parametrize("agent_dt", [0.002, 0.02])
def test_zero_residual_reproduces_the_expert(agent_dt):
    seconds = 2.0
    ref = expert_rollout(seconds)
    env = qf.parallel_env("paper", action_mode="residual", agent_dt=agent_dt, duration=seconds)
    obs, _ = env.reset(seed=1)
    every = round(agent_dt / 0.002)
    states = []
    while env.agents:
        obs, *_ = env.step({a: np.zeros(4, np.float32) for a in env.agents})
        states.append(env.state())
    states = np.stack(states)
    assert states.shape[0] * every == ref.shape[0]
    assert np.max(np.abs(states - ref[every - 1 :: every])) <= 1e-9


def test_residual_observation_carries_the_expert_command():
    wenv = qf.parallel_env("paper")
    renv = qf.parallel_env("paper", action_mode="residual", agent_dt=0.002)
    wobs, _ = wenv.reset(seed=4)
    robs, _ = renv.reset(seed=4)
    pol = qf.ExpertPolicy(wenv)
    for _ in range(20):
        act = pol(wobs)
        for a in wenv.agents:
            np.testing.assert_array_equal(robs[a][-ol.EXPERT_SIZE :], act[a])
            np.testing.assert_array_equal(robs[a][: -ol.EXPERT_SIZE], wobs[a])
        wobs, *_ = wenv.step(act)
        robs, *_ = renv.step({a: np.zeros(4, np.float32) for a in renv.agents})


def test_expert_actions_lie_in_the_action_space():
    env = qf.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    for _ in range(50):
        act = pol(obs)
        assert all(env.action_space(a).contains(act[a]) for a in env.agents)
        obs, *_ = env.step(act)


def test_expert_in_residual_env_returns_zero_residual():
    env = qf.parallel_env("paper", action_mode="residual")
    obs, _ = env.reset(seed=0)
    act = qf.ExpertPolicy(env)(obs)
    assert all(np.all(v == 0) and v.dtype == np.float32 for v in act.values())


def test_expert_refuses_a_coarse_agent_step():
    env = qf.parallel_env("paper", agent_dt=0.04)
    with pytest.raises(ValueError, match="200 Hz"):
        qf.ExpertPolicy(env)


def test_expert_refuses_an_infeasible_funnel_naming_the_edge():
    pos = ((-5.0, -2.0, 0.0), (30.0, 3.0, 4.0), (10.0, -3.0, 4.0))
    sc = qf.make_scenario("paper")
    env = qf.parallel_env("paper", initial=dataclasses.replace(sc.initial, positions=pos))
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    with pytest.raises(ValueError, match=r"quad_0-quad_1.*outside the funnel"):
        pol(obs)


def test_batched_expert_equals_single_swarm_expert():
    b, seconds = 3, 0.5
    venv = qf.vector_env(b, "paper", duration=seconds)
    obs, _ = venv.reset(seed=20)
    pol = qf.ExpertPolicy(venv)
    for _ in range(round(seconds / 0.002)):
        obs, *_ = venv.step(pol(obs))
    vstate = venv.state()
    for row in range(b):
        ref = expert_rollout(seconds, seed=20 + row)
        np.testing.assert_array_equal(vstate[row], ref[-1])


def test_overturned_start_is_flagged_not_hidden():
    """docs/controller.md §12.2: vehicle 2 left overturned as printed thrusts itself downward."""
    sc = qf.make_scenario("paper")
    env = qf.parallel_env(
        "paper", duration=3.0, initial=dataclasses.replace(sc.initial, overturn_clip_deg=None),
        constraints=Constraints(terminate_on=()),
    )
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    z0 = env.state()[18 * 1 + 2]
    flagged = 0
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pol(obs))
        flagged += infos["quad_1"]["cost_overturn"]
        assert infos["quad_0"]["cost_overturn"] == 0.0
    assert flagged == round(3.0 / 0.002)  # every step
    assert env.state()[18 * 1 + 2] < z0 - 5.0  # it drives itself down
    # With the default configuration the episode ends at once.
    env = qf.parallel_env("paper", initial=dataclasses.replace(sc.initial, overturn_clip_deg=None))
    obs, _ = env.reset(seed=0)
    obs, rew, term, trunc, infos = env.step(qf.ExpertPolicy(env)(obs))
    assert all(term.values()) and infos["quad_1"]["termination_reason"] == "overturn"


def test_initial_conditions_of_the_paper_scenario():
    """docs/controller.md §8: tilts 75.5, 80 (clipped), 82.4 degrees; vehicle 2 at (61.7, 68.5, 30) deg."""
    from quadformation_env.dynamics import rotation_to_euler_zyx

    env = qf.parallel_env("paper")
    env.reset(seed=0)
    s = env.state()
    rot = np.stack([s[18 * i + 6 : 18 * i + 15].reshape(3, 3) for i in range(3)])
    tilt = np.degrees(np.arccos(rot[:, 2, 2]))
    np.testing.assert_allclose(tilt, [75.52, 80.0, 82.36], atol=0.01)
    np.testing.assert_allclose(np.degrees(rotation_to_euler_zyx(rot[1])), [61.7, 68.5, 30.0], atol=0.1)
    np.testing.assert_allclose(rot[:, 2, 2], [0.25, np.cos(np.radians(80)), 0.1330], atol=1e-3)
    np.testing.assert_allclose(s[:54].reshape(3, 18)[:, :3], [[-5, -2, 0], [10, 3, 4], [10, -3, 4]])


def first_costs(env, pol, obs):
    first = {}
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pol(obs))
        for a, inf in infos.items():
            for c in ("collision", "connectivity", "funnel", "overturn"):
                if inf[f"cost_{c}"] and (a, c) not in first:
                    first[(a, c)] = inf["time"]
    return first, infos


def test_paper_gain_k10_violates_the_funnel_and_the_env_flags_it():
    """docs/controller.md §5.1 c / §12.2: the paper's constant k = 10 (k_l = 0) leaves the funnel."""
    env = qf.parallel_env("paper", duration=20.0, constraints=Constraints(terminate_on=("funnel",)))
    obs, _ = env.reset(seed=0)
    first, infos = first_costs(env, qf.ExpertPolicy(env, gains=qf.ExpertGains(k_const=10.0, k_l=0.0)), obs)
    assert infos["quad_0"]["termination_reason"] == "funnel"
    assert any(c == "funnel" for _, c in first)
    assert not any(c in ("collision", "overturn") for _, c in first)


def test_ambiguous_pyramid_lets_non_neighbours_collide_and_the_env_flags_it():
    """docs/controller.md §3: the 9-edge pyramid's non-neighbours (1 and 3, 0-based) collide."""
    from quadformation_env.formation.graph import UncoveredPairWarning

    with pytest.warns(UncoveredPairWarning, match="1 and 3"):
        env = qf.parallel_env("pyramid_ambiguous", duration=30.0)
    obs, _ = env.reset(seed=0)
    first, infos = first_costs(env, qf.ExpertPolicy(env), obs)
    assert infos["quad_1"]["termination_reason"] == "collision"
    assert set(first) == {("quad_1", "collision"), ("quad_3", "collision")}
    assert (1, 3) not in qf.make_scenario("pyramid_ambiguous").graph.edges


def test_k5_and_tetrahedron_fly_without_violations():
    for name, seconds in (("tetrahedron", 20.0), ("k5", 20.0)):
        env = qf.parallel_env(name, duration=seconds)
        obs, _ = env.reset(seed=0)
        first, infos = first_costs(env, qf.ExpertPolicy(env), obs)
        assert first == {}, name
        assert infos["quad_0"]["termination_reason"] == ""


def test_partial_reset_leaves_the_other_swarms_hosted_expert_alone():
    """A swarm's residual-mode trajectory does not depend on when the others are reset."""
    venv = qf.vector_env(3, "paper", action_mode="residual", agent_dt=0.004)
    ref = qf.vector_env(3, "paper", action_mode="residual", agent_dt=0.004)
    obs, _ = venv.reset(seed=7)
    robs, _ = ref.reset(seed=7)
    zero = np.zeros((3, 3, 4), np.float32)
    for k in range(30):
        if k == 10:
            venv.reset(options={"reset_mask": np.array([False, True, False])})
        obs, *_ = venv.step(zero)
        robs, *_ = ref.step(zero)
        np.testing.assert_array_equal(obs[[0, 2]], robs[[0, 2]])
    np.testing.assert_array_equal(venv.state()[[0, 2]], ref.state()[[0, 2]])


def test_velocity_offset_enters_the_velocity_profile_only():
    from quadformation_env.control import expert as ex

    env = qf.parallel_env("paper")
    obs, _ = env.reset(seed=0)
    o = np.stack([obs[a] for a in env.possible_agents])[None].astype(np.float64)
    p = env.core.params
    g = qf.ExpertGains().as_array()

    def call(offset):
        state = ex.make_state(1, 3)
        w, f, d = ex.make_outputs(1, 3)
        args = (p["mass"], p["inertia"], p["f_max"], p["tau_max"], env.core.funnel, g, 0.002, w, f, d)
        if offset is None:
            ex.expert_kernel(o, np.zeros((1, 3, 4)), state, np.ones(1, bool), *args)
        else:
            ex.expert_kernel_offset(o, np.zeros((1, 3, 4)), offset, state, np.ones(1, bool), *args)
        return w.copy(), d.copy()

    w0, d0 = call(None)
    wz, dz = call(np.zeros((1, 3, 3)))
    np.testing.assert_array_equal(w0, wz)
    dv = np.array([[[0.3, -0.2, 0.1], [0.0, 0.0, 0.0], [-0.1, 0.4, 0.0]]])
    w1, d1 = call(dv)
    vt = slice(ex.D_VARTHETA, ex.D_VARTHETA + 3)
    np.testing.assert_allclose(d1[..., vt] - d0[..., vt], dv, atol=1e-12)
    np.testing.assert_array_equal(w1[0, 1], w0[0, 1])  # vehicle 1 had no offset
    assert not np.array_equal(w1[0, 0], w0[0, 0])


def test_zero_velocity_residual_reproduces_the_expert():
    seconds = 1.0
    ref = expert_rollout(seconds)
    env = qf.parallel_env("paper", action_mode="residual_velocity", agent_dt=0.01, duration=seconds)
    obs, _ = env.reset(seed=1)
    assert env.action_space("quad_0").shape == (3,)
    states = []
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
        states.append(env.state())
        assert infos["quad_0"]["safety_intervened"] == 0.0
    np.testing.assert_array_equal(np.stack(states), ref[4::5])


def nearest_neighbour_push(obs):
    """Each agent's velocity residual points at its nearest graph neighbour, full magnitude."""
    act = {}
    for a, o in obs.items():
        rel = [o[ol.slot_start(k) + 2 : ol.slot_start(k) + 5] for k in range(2) if o[ol.slot_start(k)] > 0.5]
        best = min(rel, key=np.linalg.norm)
        act[a] = (best / np.linalg.norm(best)).astype(np.float32)
    return act


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_safety_layer_stops_an_adversarial_velocity_residual_from_colliding(seed):
    from quadformation_env.control.safety import SafetyLayer

    def run(enabled):
        env = qf.parallel_env("paper", action_mode="residual_velocity", residual_scale=10.0, duration=30.0,
                              safety=SafetyLayer(enabled=enabled), constraints=Constraints(terminate_on=()))
        obs, _ = env.reset(seed=seed)
        collisions, intervened, dmin = 0.0, 0.0, np.inf
        while env.agents:
            obs, rew, term, trunc, infos = env.step(nearest_neighbour_push(obs))
            collisions += sum(infos[a]["cost_collision"] for a in infos)
            intervened += infos["quad_0"]["safety_intervened"]
            dmin = min(dmin, min(infos[a]["margin_collision"] for a in infos) + 0.3)
        return collisions, intervened, dmin

    c_off, i_off, d_off = run(False)
    c_on, i_on, d_on = run(True)
    assert c_off > 0 and i_off == 0  # the adversary does collide without the layer
    assert c_on == 0 and d_on > 0.3 and i_on > 0  # and cannot with it


def test_hosted_expert_diagnostics_are_those_of_the_last_sample():
    """The env-hosted expert computes the desired roll and pitch (diagnostics only) at the last
    control sample of each agent step: after every step they match that sample's desired
    thrust direction and yaw (§6), never an earlier sample's."""
    from quadformation_env.control import expert as ex

    env = qf.parallel_env("paper", action_mode="residual", agent_dt=0.02)
    env.reset(seed=2)
    diag = env.core.expert.diag
    for _ in range(40):
        env.step({a: np.zeros(4, np.float32) for a in env.agents})
        zd = diag[0, :, ex.D_ZETA_D : ex.D_ZETA_D + 2]
        b3d = np.concatenate([zd, np.sqrt(1.0 - (zd**2).sum(-1, keepdims=True))], -1)
        psi = diag[0, :, ex.D_PSI_D]
        wx = np.cos(psi) * b3d[:, 0] + np.sin(psi) * b3d[:, 1]
        wy = -np.sin(psi) * b3d[:, 0] + np.cos(psi) * b3d[:, 1]
        np.testing.assert_allclose(diag[0, :, ex.D_PHI_D], -np.arcsin(wy), rtol=0, atol=1e-12)
        np.testing.assert_allclose(diag[0, :, ex.D_THETA_D], np.arctan2(wx, b3d[:, 2]), rtol=0, atol=1e-12)
