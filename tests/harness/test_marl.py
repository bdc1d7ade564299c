"""From-scratch learners (``quadformation_env.harness.marl``, ``agents/train_marl.py``): the centralised
critic's input, MAPPO's actor isolation, PPO-Lagrangian's multiplier, and a smoke run per learner
(writes, reloads, flies, resumes)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402

from quadformation_env import obs_layout as ol
from quadformation_env.harness import rl_eval  # noqa: E402
from quadformation_env.harness.marl import ALGOS, PPOLagrangian, dual_update  # noqa: E402
from quadformation_env.harness.models import load_model  # noqa: E402
from quadformation_env.harness.policies import sb3_spec  # noqa: E402
from quadformation_env.harness.runs import latest_checkpoint, verify_checkpoint  # noqa: E402
from quadformation_env.harness.training import TrainConfig, make_model, saved_config, train  # noqa: E402
from quadformation_env.wrappers.central_state import agent_relative_state, central_state_dim  # noqa: E402
from quadformation_env.wrappers.sb3 import SB3VecEnv  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


# ---------------------------------------------------------------------------------------------
# The centralised critic's input
# ---------------------------------------------------------------------------------------------
def test_agent_relative_state_rolls_the_vehicles_and_centres_on_the_agent():
    n = 3
    rng = np.random.default_rng(0)
    state = rng.normal(size=(2, 18 * n + 7))
    f = agent_relative_state(state, n)
    assert f.shape == (2, n, central_state_dim(n)) and f.dtype == np.float32
    veh = state[:, : 18 * n].reshape(2, n, 18)
    for b in range(2):
        for i in range(n):
            for k in range(n):
                j = (i + k) % n
                block = f[b, i, 18 * k : 18 * k + 18]
                np.testing.assert_allclose(block[:3], veh[b, j, :3] - veh[b, i, :3], rtol=1e-6, atol=1e-6)
                np.testing.assert_allclose(block[3:], veh[b, j, 3:], rtol=1e-6)
            np.testing.assert_allclose(f[b, i, 18 * n : 18 * n + 3], state[b, 18 * n : 18 * n + 3] - veh[b, i, :3],
                                       rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(f[b, i, 18 * n + 3 :], state[b, 18 * n + 3 : 18 * n + 6], rtol=1e-6)
    with pytest.raises(ValueError, match="shape"):
        agent_relative_state(state[:, :-1], n)


def test_adapter_appends_the_global_state_after_the_own_observation():
    plain = SB3VecEnv(1, "paper", seed=3, action_mode="velocity", agent_dt=0.1, observe_time=False)
    env = SB3VecEnv(1, "paper", seed=3, action_mode="velocity", agent_dt=0.1, observe_time=False, global_state=True)
    d, g = plain.observation_space.shape[0], central_state_dim(env.n_agents)
    assert env.own_obs_dim == d and env.observation_space.shape == (d + g,)
    o0, p0 = env.reset(), plain.reset()
    np.testing.assert_array_equal(o0[:, :d], p0)
    np.testing.assert_array_equal(o0[:, d:], agent_relative_state(env.state(), env.n_agents).reshape(env.num_envs, g))
    a = np.zeros((env.num_envs, 3), np.float32)
    for _ in range(3):
        env.step_async(a)
        plain.step_async(a)
        o, _, _, _ = env.step_wait()
        p, _, _, _ = plain.step_wait()
        np.testing.assert_array_equal(o[:, :d], p)


# ---------------------------------------------------------------------------------------------
# MAPPO: the actor never sees more than the agent's own observation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("role_features", [False, True])
def test_mappo_actor_ignores_the_other_agents_state(role_features):
    cfg = TrainConfig(algo="mappo", scenario="paper", action_mode="velocity", agent_dt=0.1, num_envs=1, n_steps=8,
                      batch_size=8, seed=0, log_std_init=-0.5, role_features=role_features)
    env = SB3VecEnv(1, "paper", seed=5, action_mode="velocity", agent_dt=0.1, observe_time=False, global_state=True)
    model = make_model(cfg, env)
    policy = model.policy
    d, n = env.own_obs_dim, env.n_agents
    assert policy.actor_obs_dim == d
    rows = env.reset()
    # Another agent's state changes (vehicle 1's position and velocity); agent 0's own observation
    # is held fixed, so only the global part of its row changes.
    state = env.state().copy()
    state[0, 18 * 1 : 18 * 1 + 6] += np.array([2.0, -1.0, 0.5, 0.3, 0.2, -0.4])
    moved = rows.copy()
    moved[:, d:] = agent_relative_state(state, n).reshape(n, -1)
    assert not np.array_equal(moved[0, d:], rows[0, d:])
    a0, _ = model.predict(rows, deterministic=True)
    a1, _ = model.predict(moved, deterministic=True)
    np.testing.assert_array_equal(a0, a1)
    np.testing.assert_array_equal(policy.act_own(rows[:, :d]), a0)  # the executed policy: own columns only
    with torch.no_grad():
        v0 = policy.predict_values(torch.as_tensor(rows))
        v1 = policy.predict_values(torch.as_tensor(moved))
    assert not torch.equal(v0, v1)  # the critic does see it
    # Structurally: the actor's mean has zero gradient with respect to every global column.
    x = torch.as_tensor(moved, dtype=torch.float32).requires_grad_(True)
    mean = policy.get_distribution(x).distribution.mean
    mean.sum().backward()
    assert torch.count_nonzero(x.grad[:, d:]) == 0 and torch.count_nonzero(x.grad[:, :d]) > 0


@pytest.mark.parametrize("algo", ALGOS)
def test_role_features_give_the_leader_weights_of_its_own(algo):
    """With role_features the leader's action depends on weights the followers' never use, and
    the followers' on none of those weights: changing them moves the leader's action only."""
    cfg = TrainConfig(algo=algo, scenario="paper", action_mode="velocity", agent_dt=0.1, num_envs=1, n_steps=8,
                      batch_size=8, seed=0, role_features=True)
    env = SB3VecEnv(1, "paper", seed=5, action_mode="velocity", agent_dt=0.1, observe_time=False,
                    global_state=algo == "mappo")
    model = make_model(cfg, env)
    rows = env.reset()
    leader = env.scenario.leader
    col = ol.LEADER - 1  # the clock column is removed
    assert rows[leader, col] == 1.0 and (np.delete(rows[:, col], leader) == 0).all()
    own = env.own_obs_dim if algo == "mappo" else rows.shape[1]
    first = next(m for m in model.policy.mlp_extractor.policy_net.modules() if isinstance(m, torch.nn.Linear))
    assert first.in_features == 2 * own
    a0, _ = model.predict(rows, deterministic=True)
    with torch.no_grad():
        first.weight[:, own:] += 0.5  # the leader's own weights
    a1, _ = model.predict(rows, deterministic=True)
    moved = np.any(a0 != a1, axis=1)
    assert moved[leader] and not np.delete(moved, leader).any()


# ---------------------------------------------------------------------------------------------
# PPO-Lagrangian: the multiplier follows the cost against the budget
# ---------------------------------------------------------------------------------------------
class _CostlyEnv(gym.Env):
    """A 1-D toy: zero reward, ``info["cost"] = 1`` every step, episodes of 5 steps (terminated, or
    truncated with ``truncate``)."""

    truncate = False

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t >= 5
        return np.zeros(1, np.float32), 0.0, end and not self.truncate, end and self.truncate, {"cost": 1.0}


class _TruncatedCostlyEnv(_CostlyEnv):
    truncate = True


def _multipliers(budget: float, init: float, lr: float, rollouts: int = 4, env_class=_CostlyEnv,
                 termination_cost: float = 0.0, episode_steps: int | None = None) -> list[float]:
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    seen: list[float] = []

    class Record(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            seen.append(self.model.lagrange_multiplier)

    env = DummyVecEnv([env_class, env_class])
    model = PPOLagrangian("MlpPolicy", env, n_steps=10, batch_size=10, n_epochs=1, cost_budget=budget,
                          lagrangian_lr=lr, lagrangian_init=init, termination_cost=termination_cost,
                          episode_steps=episode_steps, seed=0,
                          policy_kwargs={"net_arch": [8]})
    model.learn(total_timesteps=rollouts * 20, callback=Record())
    return [init, *seen]


def test_multiplier_rises_above_the_budget_and_falls_below_it():
    assert dual_update(0.5, 7.0, 5.0, 0.1) == pytest.approx(0.7)
    assert dual_update(0.5, 3.0, 5.0, 0.1) == pytest.approx(0.3)
    assert dual_update(0.1, 0.0, 5.0, 0.1) == 0.0  # projected onto lambda >= 0
    # Every episode costs 5 (1 per step for 5 steps).
    up = _multipliers(budget=2.0, init=0.0, lr=0.1)
    np.testing.assert_allclose(np.diff(up), 0.1 * (5.0 - 2.0), rtol=1e-9)
    down = _multipliers(budget=8.0, init=1.0, lr=0.1)
    np.testing.assert_allclose(down, [1.0, 0.7, 0.4, 0.1, 0.0], atol=1e-9)
    flat = _multipliers(budget=5.0, init=0.3, lr=0.1)
    np.testing.assert_allclose(flat, 0.3, rtol=1e-12)
    # A terminated episode of 5 of episode_steps = 9 is charged termination_cost for each lost step
    # (5 + 2 * 4 = 13 > 8); a truncated one is not (5 < 8).
    up = _multipliers(budget=8.0, init=0.0, lr=0.1, termination_cost=2.0, episode_steps=9)
    np.testing.assert_allclose(np.diff(up), 0.1 * (13.0 - 8.0), rtol=1e-9)
    down = _multipliers(budget=8.0, init=1.0, lr=0.1, termination_cost=2.0, episode_steps=9,
                        env_class=_TruncatedCostlyEnv)
    np.testing.assert_allclose(down, [1.0, 0.7, 0.4, 0.1, 0.0], atol=1e-9)


def test_cost_critic_learns_the_cost_return():
    """On the toy the discounted cost-to-go at step t of 5 is sum_{k < 5 - t} gamma^k (4.10 at t = 0);
    the cost critic, fitted on it with one observation for every step, moves from 0 towards their mean."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([_CostlyEnv])
    model = PPOLagrangian("MlpPolicy", env, n_steps=50, batch_size=50, n_epochs=10, learning_rate=3e-3, seed=0,
                          gamma=0.9, gae_lambda=1.0, policy_kwargs={"net_arch": [16]})
    model.learn(total_timesteps=2000)
    ret = model.cost_buffer["returns"][:, 0]
    assert ret.max() == pytest.approx(sum(0.9**k for k in range(5)), rel=1e-4)
    with torch.no_grad():
        v = model.policy.predict_cost_values(torch.zeros((1, 1))).item()
    assert 1.5 < v < 4.0  # one observation for every step: the mean cost-to-go, 2.63


# ---------------------------------------------------------------------------------------------
# Smoke runs: every learner writes, reloads, flies and resumes
# ---------------------------------------------------------------------------------------------
def _quick(algo: str, out: str, **kw) -> TrainConfig:
    # 2 swarms x 3 agents = 6 rows; 64 steps a rollout = 384 timesteps; 700 -> 2 rollouts (768).
    base = dict(algo=algo, scenario="paper", action_mode="velocity", agent_dt=0.1, duration=3.0, num_envs=2,
                n_steps=64, batch_size=128, n_epochs=2, timesteps=700, eval_seeds=(1000,), eval_duration=1.0,
                eval_every=384, checkpoint_every=384, out_dir=out, progress_bar=False, verbose=0, seed=0,
                cost_budget=0.0, lagrangian_lr=0.05)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo", ALGOS)
def test_learner_smoke_run_writes_reloads_flies_and_resumes(algo, tmp_path):
    out = str(tmp_path / algo)
    res = train(_quick(algo, out))
    assert res.num_timesteps == 768
    for name in ("config.json", "policy.pt", "normalizer.npz", "manifest.json", "progress.csv", "evaluations.json",
                 "timing.json", "best/policy.pt", "best/config.json"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    assert saved_config(out).algo == algo
    model, normalizer, cfg = load_model(out)
    assert cfg["algo"] == algo and model.num_timesteps == 768
    assert type(model).__name__ == ("PPOLagrangian" if algo == "ppo_lagrangian" else "PPO")
    if algo == "mappo":
        assert model.observation_space.shape[0] == model.policy.actor_obs_dim + central_state_dim(3)
    if algo == "ppo_lagrangian":
        lam = model.lagrange_multiplier
        assert (model.termination_cost, model.episode_steps) == (1.0, 30)  # 3 s / 0.1 s
        assert lam > 0  # budget 0: any cost raises it
        with open(os.path.join(out, "progress.csv")) as fh:
            assert "lagrangian/multiplier" in fh.readline()
    spec = sb3_spec(out)
    assert spec.label == algo
    pe = rl_eval.run_policy(spec, "paper", (7,), 1.0, metric_dt=0.1)
    assert np.isfinite(pe.metrics["formation_mean_m"]).all()
    # Resume: the step count, and PPO-Lagrangian's multiplier, continue from the checkpoint.
    ckpt = latest_checkpoint(out)
    assert verify_checkpoint(ckpt)["num_timesteps"] == 768
    res2 = train(_quick(algo, out, timesteps=1100), resume=True)
    assert res2.num_timesteps == 1152
    with open(os.path.join(out, "timing.json")) as fh:
        assert json.load(fh)["start_timesteps"] == 768
    model2, _, _ = load_model(out)
    assert model2.num_timesteps == 1152
    if algo == "ppo_lagrangian":
        assert model2.lagrange_multiplier > lam  # one more rollout over budget 0, from the saved value


def test_train_marl_script_trains_resumes_and_evaluate_flies_it(tmp_path):
    out = str(tmp_path / "mappo")
    common = ["--num-envs", "2", "--n-steps", "64", "--batch-size", "128", "--n-epochs", "1", "--duration", "2",
              "--eval-seeds", "1000", "--eval-duration", "1", "--eval-every", "384", "--checkpoint-every", "384",
              "--verbose", "0", "--no-progress-bar"]

    def run(script, *args):
        proc = subprocess.run([sys.executable, os.path.join(ROOT, "agents", script), *args], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc

    run("train_marl.py", "--algo", "mappo", "--timesteps", "384", "--out", out, *common)
    cfg = saved_config(out)
    assert (cfg.algo, cfg.action_mode, cfg.agent_dt, cfg.gamma, cfg.scenario) == ("mappo", "velocity", 0.1, 0.98,
                                                                                  "paper")
    run("train_marl.py", "--out", out, "--timesteps", "768", "--resume", "--verbose", "0")
    assert verify_checkpoint(latest_checkpoint(out))["num_timesteps"] == 768
    copy = str(tmp_path / "copy")
    shutil.copytree(out, copy)
    proc = run("evaluate.py", "--policies", "expert", "mappo", "--mappo-model", os.path.join(copy, "best"),
               "--episodes", "1", "--duration", "1", "--no-figures", "--out", str(tmp_path / "eval"))
    assert "mappo" in proc.stdout
