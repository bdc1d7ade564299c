"""The stable-baselines3 adapter: ``quadformation_env.wrappers.sb3``."""

from __future__ import annotations

import subprocess
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import quadformation_env as qf  # noqa: E402
from quadformation_env import obs_layout as ol  # noqa: E402
from quadformation_env.wrappers import SB3VecEnv, SingleAgentView  # noqa: E402

MODES = [
    pytest.param({"action_mode": "residual"}, id="residual"),
    pytest.param({"action_mode": "wrench"}, id="wrench"),
]
ROW_KEYS_EXTRA = ("TimeLimit.truncated", "terminal_observation")


def parallel_rows(kwargs, seeds, actions):
    """Per-swarm ParallelEnv rollouts: obs ``(T+1, B, N, D)``, rewards ``(T, B, N)``, infos."""
    obs_hist, rew_hist, info_hist = [], [], []
    for b, seed in enumerate(seeds):
        env = qf.parallel_env("paper", **kwargs)
        obs, _ = env.reset(seed=seed)
        names = env.possible_agents
        o, r, inf = [np.stack([obs[a] for a in names])], [], []
        for k in range(len(actions)):
            obs, rew, term, trunc, infos = env.step({a: actions[k, b, i] for i, a in enumerate(names)})
            assert env.agents, "the reference episode must not end inside the compared window"
            o.append(np.stack([obs[a] for a in names]))
            r.append([rew[a] for a in names])
            inf.append([infos[a] for a in names])
        obs_hist.append(o)
        rew_hist.append(r)
        info_hist.append(inf)
    return (np.stack(obs_hist, 1), np.array(rew_hist).transpose(1, 0, 2),
            [[info_hist[b][k] for b in range(len(seeds))] for k in range(len(actions))])


# ----------------------------------------------------------------------------- spaces and shapes
@pytest.mark.parametrize("kwargs", MODES)
def test_spaces_and_shapes(kwargs):
    b = 4
    venv = SB3VecEnv(num_swarms=b, scenario="paper", seed=0, **kwargs)
    n, d = venv.n_agents, venv.core.obs_dim
    assert venv.num_envs == b * n == 12
    assert venv.observation_space.shape == (d,) and venv.observation_space.dtype == np.float32
    assert venv.action_space.shape == (4,) and venv.action_space.dtype == np.float32
    assert np.all(venv.action_space.low == -1) and np.all(venv.action_space.high == 1)
    obs = venv.reset()
    assert obs.shape == (b * n, d) and obs.dtype == np.float32
    obs, rew, done, infos = venv.step(np.zeros((b * n, 4), np.float32))
    assert obs.shape == (b * n, d) and obs.dtype == np.float32
    assert rew.shape == (b * n,) and rew.dtype == np.float32
    assert done.shape == (b * n,) and done.dtype == bool
    assert isinstance(infos, list) and len(infos) == b * n
    row = infos[0]
    for key in ("cost", "cost_collision", "cost_connectivity", "cost_funnel", "cost_overturn",
                "margin_collision", "margin_overturn", "reward_formation", "reward_target", "reward_control",
                "reward_cost", "termination_reason", "TimeLimit.truncated"):
        assert key in row, key
    assert isinstance(row["cost"], float) and isinstance(row["termination_reason"], str)
    assert row["TimeLimit.truncated"] is False and "episode" not in row and "terminal_observation" not in row
    assert venv.to_swarms(obs).shape == (b, n, d) and venv.row(2, 1) == 7
    lean = SB3VecEnv(num_swarms=b, scenario="paper", seed=0, info_keys=("cost", "termination_reason"), **kwargs)
    lean.reset()
    _, lrew, _, linfos = lean.step(np.zeros((b * n, 4), np.float32))
    assert set(linfos[5]) == {"cost", "termination_reason", "TimeLimit.truncated"}
    assert linfos[5]["cost"] == infos[5]["cost"]
    np.testing.assert_array_equal(lrew, rew)


# ----------------------------------------------------------------------------- the row mapping
@pytest.mark.parametrize("kwargs", MODES)
def test_rows_equal_parallel_env_and_vector_env_bitwise(kwargs):
    b, steps, seed = 3, 25, 7
    rng = np.random.default_rng(1)
    amp = 0.3 if kwargs["action_mode"] == "residual" else 0.02
    actions = rng.uniform(-amp, amp, (steps, b, 3, 4)).astype(np.float32)
    if kwargs["action_mode"] == "wrench":  # around hover (a_0 = 0 is m g for the paper vehicle)
        actions[..., 1:] *= 0.05
    venv = SB3VecEnv(b, "paper", seed=seed, **kwargs)
    vec = qf.vector_env(b, "paper", **kwargs)
    vobs, _ = vec.reset(seed=seed)
    sobs = [venv.reset()]
    srew, sinf = [], []
    for k in range(steps):
        o, r, d, inf = venv.step(actions[k].reshape(b * 3, 4))
        assert not d.any()
        sobs.append(o)
        srew.append(r)
        sinf.append(inf)
        vo, *_ = vec.step(actions[k])
        np.testing.assert_array_equal(o, vo.reshape(b * 3, -1))
    pobs, prew, pinf = parallel_rows(kwargs, [seed + s for s in range(b)], actions)
    np.testing.assert_array_equal(np.stack(sobs), pobs.reshape(steps + 1, b * 3, -1))
    np.testing.assert_array_equal(np.stack(srew), prew.reshape(steps, b * 3).astype(np.float32))
    for k in range(steps):
        for sw in range(b):
            for i in range(3):
                row = {key: v for key, v in sinf[k][sw * 3 + i].items() if key not in ROW_KEYS_EXTRA}
                assert row == pinf[k][sw][i]
    np.testing.assert_array_equal(venv.state(), vec.state())


def test_a_swarm_ending_early_leaves_the_others_bitwise_unchanged():
    """Partial autoresets (one swarm overturning every step) do not perturb another swarm's flight."""
    kwargs = {"action_mode": "residual", "residual_scale": 1.0}
    venv = SB3VecEnv(2, "paper", seed=5, **kwargs)
    venv.reset()
    act = np.zeros((6, 4), np.float32)
    act[:3] = [1.0, 1.0, 1.0, 0.0]  # swarm 0: full thrust and torques
    ref = qf.parallel_env("paper", **kwargs)
    robs, _ = ref.reset(seed=6)
    resets = 0
    for _ in range(60):
        obs, rew, done, infos = venv.step(act)
        resets += int(done[0])
        robs, rrew, *_ = ref.step({a: np.zeros(4, np.float32) for a in ref.agents})
        assert not done[3]
        np.testing.assert_array_equal(obs[3:], np.stack([robs[a] for a in ref.possible_agents]))
        np.testing.assert_array_equal(rew[3:], np.float32([rrew[a] for a in ref.possible_agents]))
    assert resets >= 5


# ----------------------------------------------------------------------------- autoreset semantics
@pytest.mark.parametrize("kwargs", MODES)
def test_truncation_autoresets_in_the_same_step(kwargs):
    b, max_steps, seed = 2, 3, 11
    venv = SB3VecEnv(b, "paper", seed=seed, max_steps=max_steps, **kwargs)
    venv.reset()
    refs = [qf.parallel_env("paper", max_steps=max_steps, **kwargs) for _ in range(b)]
    for s, ref in enumerate(refs):
        ref.reset(seed=seed + s)
    zero = np.zeros((b * 3, 4), np.float32)
    for k in range(max_steps):
        obs, rew, done, infos = venv.step(zero)
        robs = [ref.step({a: zero[0] for a in ref.agents})[0] for ref in refs]
        assert done.all() == (k == max_steps - 1) and done.any() == done.all()
    assert all(not ref.agents for ref in refs)
    for r, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True and info["termination_reason"] == ""
        np.testing.assert_array_equal(info["terminal_observation"], robs[r // 3][f"quad_{r % 3}"])
        assert info["terminal_observation"][ol.TIME] > 0
    # The returned observation is already the next episode's first: the generators continue,
    # as a ParallelEnv reset without a seed.
    assert np.all(obs[:, ol.TIME] == 0.0)
    nxt = [ref.reset()[0] for ref in refs]
    np.testing.assert_array_equal(obs, np.concatenate([np.stack([o[a] for a in refs[0].possible_agents]) for o in nxt]))
    obs, rew, done, infos = venv.step(zero)
    assert not done.any() and "terminal_observation" not in infos[0]
    assert np.all(obs[:, ol.TIME] > 0)


@pytest.mark.parametrize("kwargs", [pytest.param({"action_mode": "residual", "residual_scale": 1.0}, id="residual"),
                                    pytest.param({"action_mode": "wrench"}, id="wrench")])
def test_failure_is_a_termination_not_a_truncation(kwargs):
    venv = SB3VecEnv(2, "paper", seed=0, **kwargs)
    venv.reset()
    act = np.zeros((6, 4), np.float32)
    act[:, 0] = 1.0
    act[:, 1:] = 1.0  # full thrust and full torque about every axis: overturns
    for _ in range(200):
        before = venv.core.obs.reshape(6, -1).copy()
        obs, rew, done, infos = venv.step(act)
        if done.any():
            break
    else:
        raise AssertionError("full torque did not end the episode")
    assert done.all()  # both swarms flew the same actions from the same (paper) initial state
    for info in infos:
        assert info["TimeLimit.truncated"] is False
        assert info["termination_reason"] in ("overturn", "collision", "diverged")
        assert info["terminal_observation"].shape == obs.shape[1:]
        assert not np.array_equal(info["terminal_observation"], before[0])
    assert np.all(obs[:, ol.TIME] == 0.0)


# ----------------------------------------------------------------------------- seeding and plumbing
def test_seed_then_reset_convention():
    venv = SB3VecEnv(3, "paper", action_mode="wrench")
    assert venv.seed(4) == [4, 4, 4, 5, 5, 5, 6, 6, 6]
    a = venv.reset()
    b = venv.reset()  # no new seed: generators continue
    venv.seed(4)
    c = venv.reset()
    np.testing.assert_array_equal(a, c)
    assert not np.array_equal(a, b)
    np.testing.assert_array_equal(a, SB3VecEnv(3, "paper", action_mode="wrench", seed=4).reset())
    state = np.random.get_state()[1].copy()  # noqa: NPY002 - checking the legacy global generator
    assert len(venv.seed(None)) == 9
    np.testing.assert_array_equal(np.random.get_state()[1], state)  # noqa: NPY002 - untouched


def test_get_set_attr_env_method_and_wrapped():
    from stable_baselines3.common.monitor import Monitor

    venv = SB3VecEnv(2, "paper", action_mode="residual", seed=0)
    assert venv.get_attr("agent_dt") == [0.02] * 6
    assert venv.get_attr("max_steps", indices=[0, 4]) == [venv.core.max_steps] * 2
    assert venv.get_attr("render_mode") == [None] * 6
    assert venv.has_attr("residual_scale") and not venv.has_attr("no_such_attribute")
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attribute")
    venv.set_attr("residual_scale", 0.1)
    assert venv.core.residual_scale == 0.1
    with pytest.raises(ValueError, match="shared"):
        venv.set_attr("residual_scale", 0.2, indices=[0])
    states = venv.env_method("state")
    assert len(states) == 6 and states[0].shape == (2, venv.core.state_dim)
    assert venv.env_is_wrapped(Monitor) == [False] * 6
    venv.close()
    venv.close()


def test_bad_actions_raise_naming_the_row():
    venv = SB3VecEnv(2, "paper", action_mode="wrench", seed=0)
    venv.reset()
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((2, 3, 4), np.float32))
    act = np.zeros((6, 4), np.float32)
    act[4, 2] = np.nan
    with pytest.raises(ValueError, match="row 4 = swarm 1"):
        venv.step(act)
    with pytest.raises(RuntimeError):
        venv.step_wait()


# ----------------------------------------------------------------------------- the single view
@pytest.mark.parametrize("kwargs", MODES)
def test_single_view_passes_sb3_and_gymnasium_check_env(kwargs):
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(SingleAgentView(**kwargs))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(SingleAgentView(**kwargs))
    # The only ones left: the observation is physically unbounded (noisy velocities, relative
    # positions), so its Box is (-inf, inf) as in every other view.
    left = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert left == []


@pytest.mark.parametrize("kwargs", MODES)
def test_single_view_is_the_parallel_envs_agent(kwargs):
    env = SingleAgentView(agent=1, **kwargs)
    ref = qf.parallel_env("paper", **kwargs)
    obs, _ = env.reset(seed=3)
    robs, _ = ref.reset(seed=3)
    np.testing.assert_array_equal(obs, robs["quad_1"])
    fixed = env.fixed_action.astype(np.float32)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform(-0.02, 0.02, 4).astype(np.float32)
        obs, rew, term, trunc, info = env.step(a)
        robs, rrew, rterm, rtrunc, rinfo = ref.step({n: (a if n == "quad_1" else fixed[i])
                                                     for i, n in enumerate(ref.possible_agents)})
        np.testing.assert_array_equal(obs, robs["quad_1"])
        assert rew == rrew["quad_1"] and info == rinfo["quad_1"]
        assert (term, trunc) == (rterm["quad_1"], rtrunc["quad_1"])
    assert env.spec is not None and env.spec.make().unwrapped.agent == 1


# ----------------------------------------------------------------------------- SB3 wrappers and PPO
def test_vec_normalize_and_vec_monitor():
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    max_steps = 40
    venv = VecNormalize(VecMonitor(SB3VecEnv(2, "paper", action_mode="residual", seed=0, max_steps=max_steps)))
    obs = venv.reset()
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(300):
        obs, rew, done, infos = venv.step(rng.uniform(-1, 1, (6, 4)).astype(np.float32))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        for r in np.flatnonzero(done):
            episodes.append(infos[r]["episode"])
            assert np.isfinite(infos[r]["terminal_observation"]).all()
    assert len(episodes) >= 6
    assert all(ep["l"] <= max_steps for ep in episodes) and any(ep["l"] == max_steps for ep in episodes)
    assert venv.obs_rms.count > 300 * 6 * 0.99 and np.all(venv.obs_rms.var > 0)
    # The other order wraps as well.
    other = VecMonitor(VecNormalize(SB3VecEnv(2, "paper", action_mode="wrench", seed=0, max_steps=max_steps)))
    other.reset()
    for _ in range(100):
        other.step(rng.uniform(-0.05, 0.05, (6, 4)).astype(np.float32))


def test_ppo_smoke():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    venv = VecMonitor(VecNormalize(SB3VecEnv(2, "paper", action_mode="residual", seed=0)))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(256)
    assert model.num_timesteps >= 256
    act, _ = model.predict(venv.reset(), deterministic=True)
    assert act.shape == (6, 4)


# ----------------------------------------------------------------------------- import hygiene
def test_core_never_imports_sb3_and_a_missing_sb3_names_the_extra():
    code = (
        "import sys\n"
        "import quadformation_env, quadformation_env.wrappers\n"
        "env = quadformation_env.vector_env(2); env.reset(seed=0)\n"
        "assert 'stable_baselines3' not in sys.modules and 'torch' not in sys.modules, 'eager import'\n"
        "sys.modules['stable_baselines3'] = None\n"
        "try:\n"
        "    from quadformation_env.wrappers import SB3VecEnv\n"
        "except ImportError as exc:\n"
        "    assert 'quadformation_env[rl]' in str(exc), str(exc)\n"
        "else:\n"
        "    raise AssertionError('no ImportError without stable-baselines3')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
