"""The PettingZoo and Gymnasium views: conformance suites, seeding, batching, bad input."""

from __future__ import annotations

import pickle

import numba
import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env import obs_layout as ol
from quadformation_env.envs import action_to_wrench, wrench_to_action


def test_observation_layout_and_translation_invariance():
    env = qf.parallel_env("paper", sensor_noise=None)
    obs, _ = env.reset(seed=0)
    s = env.state()
    n = 3
    pos = s[: 18 * n].reshape(n, 18)[:, 0:3]
    tgt = s[18 * n : 18 * n + 3]
    o0 = obs["quad_0"]
    np.testing.assert_allclose(o0[ol.TARGET], tgt - pos[0], atol=1e-5)
    # quad_0's neighbours in the triangle are 1 and 2, in slots 0 and 1.
    assert o0[ol.slot_start(0) + ol.SLOT_MASK] == 1.0
    np.testing.assert_allclose(o0[ol.slot_start(0) + 2 : ol.slot_start(0) + 5], pos[1] - pos[0], atol=1e-5)
    assert obs["quad_2"][ol.LEADER] == 1.0 and o0[ol.LEADER] == 0.0
    assert env.leader == "quad_2"
    # Shift the whole swarm and the target: observations do not change.
    shift = np.array([100.0, -50.0, 7.0])
    env2 = qf.parallel_env(
        qf.make_scenario("paper", sensor_noise=None),
        initial=qf.make_scenario("paper").initial.__class__(
            positions=tuple(tuple(p + shift) for p in np.asarray(qf.make_scenario("paper").initial.positions)),
            euler=qf.make_scenario("paper").initial.euler,
        ),
        target=qf.make_scenario("paper").target.__class__(center=tuple(shift)),
    )
    obs2, _ = env2.reset(seed=0)
    for a in env.possible_agents:
        np.testing.assert_allclose(obs2[a], obs[a], atol=1e-4)


def test_action_map_round_trip():
    f_max, tau_max = np.array([160.7]), np.array([[500.0, 400.0, 300.0]])
    w = np.array([[80.0, 10.0, -5.0, 2.0]])
    np.testing.assert_allclose(action_to_wrench(wrench_to_action(w, f_max, tau_max), f_max, tau_max), w)
    a = action_to_wrench(np.array([[-1.0, -1, 1, 0]]), f_max, tau_max)
    np.testing.assert_allclose(a, [[0.0, -500.0, 400.0, 0.0]])


def random_rollout(env, seed, steps):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [np.stack([obs[a] for a in env.possible_agents])]
    for _ in range(steps):
        if not env.agents:
            break
        act = {a: rng.uniform(-0.05, 0.05, 4).astype(np.float32) for a in env.agents}
        obs, rew, *_ = env.step(act)
        out.append(np.stack([obs[a] for a in env.possible_agents]))
    return np.stack(out), env.state()


def test_seeded_rollouts_are_bitwise_identical():
    a, sa = random_rollout(qf.parallel_env("paper"), 3, 50)
    b, sb = random_rollout(qf.parallel_env("paper"), 3, 50)
    c, _ = random_rollout(qf.parallel_env("paper"), 4, 50)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)
    assert not np.array_equal(a, c)


def test_batched_equals_sequential():
    kw = dict(initial=qf.make_scenario("paper").initial.__class__(
        positions=qf.make_scenario("paper").initial.positions, euler=qf.make_scenario("paper").initial.euler,
        position_jitter=0.5, random_tilt_deg=30.0), disturbance_phase_range=3.0)
    b = 5
    venv = qf.vector_env(b, "paper", **kw)
    vobs, _ = venv.reset(seed=10)
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.1, 0.1, (40, b, 3, 4)).astype(np.float32)
    vhist = [vobs.copy()]
    for k in range(40):
        vobs, *_ = venv.step(acts[k])
        vhist.append(vobs.copy())
    vhist = np.stack(vhist)
    vstate = venv.state()
    for row in range(b):
        env = qf.parallel_env("paper", **kw)
        obs, _ = env.reset(seed=10 + row)
        hist = [np.stack([obs[a] for a in env.possible_agents])]
        for k in range(40):
            obs, *_ = env.step({a: acts[k, row, i] for i, a in enumerate(env.possible_agents)})
            hist.append(np.stack([obs[a] for a in env.possible_agents]))
        np.testing.assert_array_equal(np.stack(hist), vhist[:, row])
        np.testing.assert_array_equal(env.state(), vstate[row])


def test_vector_env_next_step_autoreset():
    venv = qf.vector_env(3, "paper", max_steps=4)
    obs, _ = venv.reset(seed=0)
    first = obs.copy()
    zero = np.zeros((3, 3, 4), np.float32)
    for _ in range(4):
        obs, rew, term, trunc, info = venv.step(zero)
    assert trunc.all() and not term.any()
    assert info["cost"].shape == (3, 3) and info["interception_error"].shape == (3,)
    obs, rew, term, trunc, info = venv.step(zero)  # the autoreset step
    assert not trunc.any() and not term.any() and np.all(rew == 0)
    assert obs.shape == venv.observation_space.shape
    # Same seeds continue: the reset observation differs from the first episode's (new noise draw).
    assert obs[:, :, ol.TIME].max() == 0.0
    assert not np.array_equal(obs, first)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="numba has one thread here")
def test_vector_env_threads_change_nothing_but_the_threads():
    a = qf.vector_env(4, "paper", action_mode="residual_velocity")
    b = qf.vector_env(4, "paper", action_mode="residual_velocity", threads=2)
    assert b.core.threads == 2 and b.core.chunk_bounds == [(0, 2), (2, 4)]
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    g = np.random.default_rng(0)
    for _ in range(5):
        act = g.uniform(-1, 1, (4, 3, 3)).astype(np.float32)
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        np.testing.assert_array_equal(ra[1], rb[1])
        np.testing.assert_array_equal(ra[4]["cost"], rb[4]["cost"])


# ----------------------------------------------------------------------------- constraints
def scripted(forces: dict[int, tuple], positions, **kw):
    """Paper vehicles upright at ``positions``, hover thrust, constant world forces per vehicle."""
    from quadformation_env.dynamics import FunctionDisturbance
    from quadformation_env.scenarios import InitialState

    table = np.zeros((1, 1, 3, 6))
    for i, f in forces.items():
        table[0, 0, i, : len(f)] = f
    dist = FunctionDisturbance(fn=lambda t: np.broadcast_to(table, np.shape(t) + (3, 6)), max_abs=(1e3,) * 6)
    return qf.parallel_env(
        "paper", initial=InitialState(positions=positions), disturbance=dist, sensor_noise=None, **kw
    )


def hover_action(env):
    return {a: np.array([0.0, 0, 0, 0], np.float32) for a in env.agents}  # f = f_max / 2 = m g


def run_until_done(env, act_fn, steps=5000):
    env.reset(seed=0)
    for _ in range(steps):
        obs, rew, term, trunc, infos = env.step(act_fn(env))
        if not env.agents:
            return term, trunc, infos
    raise AssertionError("episode did not end")


def test_scripted_collision_is_detected_and_terminates():
    env = scripted({0: (10.0, 0, 0)}, ((0, 0, 0), (0.6, 0, 0), (0.3, 1.0, 0)))
    term, trunc, infos = run_until_done(env, hover_action)
    assert all(term.values()) and not any(trunc.values())
    assert infos["quad_0"]["termination_reason"] == "collision"
    assert infos["quad_0"]["cost_collision"] == 1.0 and infos["quad_1"]["cost_collision"] == 1.0
    assert infos["quad_2"]["cost_collision"] == 0.0
    assert infos["quad_0"]["margin_collision"] < 0 < infos["quad_2"]["margin_collision"]
    assert infos["quad_0"]["cost"] >= 1.0


def test_scripted_separation_is_a_connectivity_cost():
    from quadformation_env.scenarios import Constraints

    env = scripted({2: (0, 80.0, 0)}, ((0, 0, 0), (1.0, 0, 0), (0.5, 0.87, 0)),
                   constraints=Constraints(sensing_range=1.5, terminate_on=("connectivity",)))
    term, _, infos = run_until_done(env, hover_action)
    assert infos["quad_2"]["termination_reason"] == "connectivity"
    assert all(infos[a]["cost_connectivity"] == 1.0 for a in infos)  # every vertex touches an edge of 2
    assert infos["quad_2"]["cost_collision"] == 0.0


def test_scripted_overturn_is_detected_for_that_agent_only():
    env = scripted({}, ((0, 0, 0), (1.0, 0, 0), (0.5, 0.87, 0)))

    def flip(env):
        act = hover_action(env)
        act["quad_1"] = np.array([0.0, 0.02, 0, 0], np.float32)  # 10 N m roll torque
        return act

    term, _, infos = run_until_done(env, flip)
    assert infos["quad_1"]["termination_reason"] == "overturn"
    assert infos["quad_1"]["cost_overturn"] == 1.0
    assert infos["quad_0"]["cost_overturn"] == 0.0 and infos["quad_2"]["cost_overturn"] == 0.0
    assert infos["quad_1"]["margin_overturn"] <= 0


def test_funnel_cost_when_an_edge_leaves_the_funnel():
    # Start inside the funnel, then pull vehicle 2 outward faster than the upper wall allows.
    from quadformation_env.scenarios import Constraints, Funnel

    env = scripted({2: (0, 200.0, 0)}, ((0, 0, 0), (1.0, 0, 0), (0.5, 0.87, 0)),
                   funnel=Funnel(L0=0.91, L_inf=0.2, U0=3.0, U_inf=0.2, a=0.1),
                   constraints=Constraints(terminate_on=("funnel",)))
    _, _, infos = run_until_done(env, hover_action)
    assert infos["quad_0"]["termination_reason"] == "funnel"
    assert infos["quad_2"]["cost_funnel"] == 1.0 and infos["quad_2"]["margin_funnel"] < 0


def test_divergence_terminates_with_reason_and_finite_observations():
    from quadformation_env.scenarios import Constraints

    env = qf.parallel_env("paper", constraints=Constraints(max_rate=50.0, terminate_on=()))

    def spin(env):
        return {a: np.array([1.0, 1.0, 1.0, 1.0], np.float32) for a in env.agents}

    env.reset(seed=0)
    for _ in range(2000):
        obs, rew, term, trunc, infos = env.step(spin(env))
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
        if not env.agents:
            break
    assert infos["quad_0"]["termination_reason"] == "diverged"
    assert np.all(np.isfinite(env.state()))


# ----------------------------------------------------------------------------- bad input
BAD_ACTIONS = [
    ("nan", lambda act: act.update(quad_1=np.array([0, np.nan, 0, 0], np.float32)), "quad_1"),
    ("inf", lambda act: act.update(quad_2=np.array([np.inf, 0, 0, 0])), "quad_2"),
    ("shape", lambda act: act.update(quad_0=np.zeros(3, np.float32)), "quad_0"),
    ("dtype", lambda act: act.update(quad_1=np.array(["a", "b", "c", "d"])), "quad_1"),
    ("object", lambda act: act.update(quad_1=object()), "quad_1"),
    ("missing", lambda act: act.pop("quad_2"), "quad_2"),
    ("unknown", lambda act: act.update(quad_9=np.zeros(4, np.float32)), "quad_9"),
]


@pytest.mark.parametrize(("case", "corrupt", "agent"), BAD_ACTIONS, ids=[c[0] for c in BAD_ACTIONS])
def test_bad_action_raises_and_changes_nothing(case, corrupt, agent):
    good = lambda env: {a: np.full(4, 0.01, np.float32) for a in env.agents}  # noqa: E731
    env, ref = qf.parallel_env("paper"), qf.parallel_env("paper")
    env.reset(seed=5)
    ref.reset(seed=5)
    for _ in range(3):
        env.step(good(env))
        ref.step(good(ref))
    before = env.state()
    bad = good(env)
    corrupt(bad)
    with pytest.raises(ValueError, match=agent):
        env.step(bad)
    np.testing.assert_array_equal(env.state(), before)
    o1, r1, *_ = env.step(good(env))
    o2, r2, *_ = ref.step(good(ref))
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])
        assert r1[a] == r2[a]


def test_out_of_range_actions_are_clipped():
    e1, e2 = qf.parallel_env("paper"), qf.parallel_env("paper")
    e1.reset(seed=0)
    e2.reset(seed=0)
    o1, *_ = e1.step({a: np.array([5.0, -3.0, 2.0, 0.5], np.float32) for a in e1.agents})
    o2, *_ = e2.step({a: np.array([1.0, -1.0, 1.0, 0.5], np.float32) for a in e2.agents})
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


def test_vector_env_rejects_bad_actions_unchanged():
    venv = qf.vector_env(2, "paper")
    venv.reset(seed=0)
    before = venv.state()
    bad = np.zeros((2, 3, 4))
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="quad_2"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 3, 3)))
    np.testing.assert_array_equal(venv.state(), before)


def test_unknown_keyword_is_a_type_error_naming_it():
    with pytest.raises(TypeError, match="sensor_nosie"):
        qf.parallel_env("paper", sensor_nosie=None)
    with pytest.raises(KeyError, match="registered"):
        qf.parallel_env("no_such_scenario")


def test_step_after_end_and_close_semantics():
    env = qf.parallel_env("paper", max_steps=2)
    env.reset(seed=0)
    env.step(hover_action(env))
    env.step(hover_action(env))
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.close()
    env.close()  # idempotent
    obs, _ = env.reset(seed=0)  # documented: reset after close starts afresh
    assert set(obs) == set(env.possible_agents)


def test_env_pickles_and_continues_identically():
    env = qf.parallel_env("paper")
    env.reset(seed=2)
    env.step(hover_action(env))
    clone = pickle.loads(pickle.dumps(env))
    o1, *_ = env.step(hover_action(env))
    o2, *_ = clone.step(hover_action(clone))
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])


@pytest.mark.parametrize("mode", ["wrench", "residual_velocity"])
def test_env_and_expert_policy_pickle_mid_episode_and_fly_on_identically(mode):
    """The compiled argument structures (the core's StepState of subsystem parts, the expert's ExpertArgs) are
    not pickled but packed again over the clone's own arrays."""
    env = qf.parallel_env("paper", action_mode=mode)
    obs, _ = env.reset(seed=4)
    pol = qf.ExpertPolicy(env)
    for _ in range(5):
        obs, *_ = env.step(pol(obs))
    env2, pol2, obs2 = pickle.loads(pickle.dumps((env, pol, obs)))
    for _ in range(5):
        obs, *_ = env.step(pol(obs))
        obs2, *_ = env2.step(pol2(obs2))
        for a in obs:
            np.testing.assert_array_equal(obs[a], obs2[a])
    np.testing.assert_array_equal(env.state(), env2.state())
    assert env.core.x is not env2.core.x and env.core.x.base is not env2.core.x


def test_rgb_array_render():
    pytest.importorskip("matplotlib")
    env = qf.parallel_env("paper", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(hover_action(env))
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0
    env.close()


def test_heterogeneous_swarm_hovers_with_its_own_parameters():
    from quadformation_env.dynamics import GRAVITY, VehicleParams
    from quadformation_env.scenarios import InitialState

    vehicles = (
        VehicleParams.diagonal(8.2, (0.18, 0.34, 0.28)),
        VehicleParams.diagonal(1.5, (0.02, 0.02, 0.04), tau_max=(5.0, 5.0, 2.0)),
        VehicleParams.diagonal(0.03, (1.4e-5, 1.4e-5, 2.2e-5), f_max=0.6, tau_max=(0.01, 0.01, 0.005)),
    )
    env = qf.parallel_env(
        "paper", vehicles=vehicles, disturbance=None, sensor_noise=None,
        initial=InitialState(positions=((0, 0, 0), (1.0, 0, 0), (0.5, 0.87, 0))),
    )
    env.reset(seed=0)
    s0 = env.state()
    act = {f"quad_{i}": np.array([2 * v.mass * GRAVITY / v.f_max - 1, 0, 0, 0]) for i, v in enumerate(vehicles)}
    for _ in range(500):
        env.step(act)
    assert np.max(np.abs(env.state()[:54] - s0[:54])) < 1e-9  # the vehicles; the target moves
    np.testing.assert_allclose(env.core.params["mass"][0], [8.2, 1.5, 0.03])


def test_sensor_noise_is_on_observations_only_with_the_stated_statistics():
    from quadformation_env.scenarios import SensorNoise

    sn = SensorNoise(pos=0.02, vel=0.03, att=0.004, rate=0.05, target=0.1)
    clean = qf.parallel_env("paper", sensor_noise=None, disturbance=None)
    noisy = qf.parallel_env("paper", sensor_noise=sn, disturbance=None)
    oc, _ = clean.reset(seed=0)
    on, _ = noisy.reset(seed=0)
    act = {a: np.zeros(4, np.float32) for a in clean.agents}
    diffs = []
    for _ in range(400):
        diffs.append(np.stack([on[a] - oc[a] for a in clean.agents]))
        oc, *_ = clean.step(act)
        on, *_ = noisy.step(act)
        np.testing.assert_array_equal(clean.state(), noisy.state())  # the true state is untouched
    d = np.stack(diffs)  # (T, N, D)
    s0 = ol.slot_start(0)
    np.testing.assert_allclose(d[..., ol.VEL].std(), sn.vel, rtol=0.1)
    np.testing.assert_allclose(d[..., ol.OMEGA].std(), sn.rate, rtol=0.1)
    np.testing.assert_allclose(d[..., ol.TARGET].std(), sn.target, rtol=0.1)
    np.testing.assert_allclose(d[..., s0 + 2 : s0 + 5].std(), sn.pos, rtol=0.1)  # relative position
    np.testing.assert_allclose(d[..., s0 + 5 : s0 + 8].std(), sn.vel * np.sqrt(2), rtol=0.1)
    assert 0.5 * sn.att < d[..., ol.ROT].std() < 1.5 * sn.att
    # Relative positions agree between agents: p_1 - p_0 seen by 0 is -(p_0 - p_1) seen by 1.
    np.testing.assert_allclose(on["quad_0"][s0 + 2 : s0 + 5], -on["quad_1"][s0 + 2 : s0 + 5], atol=1e-6)


def test_human_render_mode_runs_headless(monkeypatch):
    pytest.importorskip("matplotlib")
    import matplotlib

    matplotlib.use("Agg")
    env = qf.parallel_env("paper", render_mode="human", max_steps=3)
    env.reset(seed=0)
    while env.agents:
        env.step(hover_action(env))
    assert env.render() is None
    env.close()
