"""Ray: the core never imports it; the RLlib MultiAgentEnv; distributed results equal local ones; RLlib resume.

The tests that need Ray skip without the ``ray`` extra; the import-hygiene test runs always.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from _scripts import load_script

from quadformation_env.harness.distributed import chunk_bounds


# ----------------------------------------------------------------------------- no Ray needed
def test_core_never_imports_ray_and_a_missing_ray_names_the_extra():
    code = (
        "import sys\n"
        "import quadformation_env, quadformation_env.wrappers, quadformation_env.harness.distributed\n"
        "import quadformation_env.harness.rllib_training\n"
        "env = quadformation_env.vector_env(2); env.reset(seed=0)\n"
        "assert 'ray' not in sys.modules, 'eager import of ray'\n"
        "sys.modules['ray'] = None\n"
        "try:\n"
        "    import quadformation_env.wrappers.rllib\n"
        "except ImportError as exc:\n"
        "    assert 'quadformation_env[ray]' in str(exc), str(exc)\n"
        "else:\n"
        "    raise AssertionError('no ImportError without ray')\n"
        "try:\n"
        "    quadformation_env.harness.distributed.monte_carlo('paper', 2)\n"
        "except ImportError as exc:\n"
        "    assert 'quadformation_env[ray]' in str(exc), str(exc)\n"
        "else:\n"
        "    raise AssertionError('no ImportError without ray')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr


@pytest.mark.parametrize("n, k", [(1, 4), (7, 3), (8, 8), (10, 1), (5, 100)])
def test_chunk_bounds_cover_the_seeds_in_order(n, k):
    b = chunk_bounds(n, k)
    assert b[0][0] == 0 and b[-1][1] == n and len(b) == min(n, k)
    assert all(a1 == b0 for (_, a1), (b0, _) in zip(b[:-1], b[1:], strict=True))
    sizes = [y - x for x, y in b]
    assert max(sizes) - min(sizes) <= 1


def test_train_rllib_script_passes_every_recipe_flag_to_the_config():
    import dataclasses

    from quadformation_env.harness.training import TrainConfig

    tr = load_script("agents/train_rllib.py", "train_rllib_script")
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    changes = {"timesteps": 1234, "num_envs": 4, "seed": 9, "learning_rate": 1e-3, "gamma": 0.9, "gae_lambda": 0.8,
               "ent_coef": 0.01, "clip_range": 0.3, "n_epochs": 2, "n_steps": 10, "batch_size": 64,
               "log_std_init": -2.0, "eval_every": 7, "checkpoint_every": 8, "keep_checkpoints": 2,
               "reward_target": 2.0, "duration": 30.0, "eval_duration": 20.0, "residual_scale": 0.5,
               "agent_dt": 0.1, "net_arch": (32,), "reward": ("control=0.1",), "torch_threads": 2}
    args = tr.Args(out="x", **changes)
    c = tr.config_from_args(args)
    assert c.out_dir == "x"
    for k, v in changes.items():
        assert k in names and getattr(c, k) == v, k


# ----------------------------------------------------------------------------- RLlib env
def test_rllib_env_passes_rllibs_checks_and_rows_map_to_the_sb3_adapter():
    pytest.importorskip("ray")
    pytest.importorskip("stable_baselines3")
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    from quadformation_env.harness.training import TrainConfig
    from quadformation_env.wrappers.rllib import SwarmMultiAgentEnv, agent_id, agent_row, env_config
    from quadformation_env.wrappers.sb3 import SB3VecEnv

    c = TrainConfig(num_envs=3, duration=2.0)
    cfg = env_config(c, info_keys=("cost", "cost_collision"))
    env = SwarmMultiAgentEnv(cfg)
    check_multiagent_environments(env)
    b, n = 3, env.n_agents
    assert env.possible_agents == [agent_id(s, i) for s in range(b) for i in range(n)]
    assert [agent_row(a, n) for a in env.possible_agents] == list(range(b * n))

    sb3 = SB3VecEnv(b, c.scenario, seed=11, observe_time=c.observe_time, **c.env_kwargs())
    rows = sb3.reset()
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(5):
        for a in env.possible_agents:
            np.testing.assert_array_equal(obs[a], rows[agent_row(a, n)])
        act = rng.uniform(-1, 1, (b * n, env.core.action_dim)).astype(np.float32)
        rows, rew, dones, infos = sb3.step(act)
        obs, r, te, tr, inf = env.step({a: act[agent_row(a, n)] for a in env.possible_agents})
        for a in env.possible_agents:
            k = agent_row(a, n)
            assert r[a] == pytest.approx(float(rew[k]), rel=1e-6)
            assert inf[a]["cost"] == infos[k]["cost"] and inf[a]["cost_collision"] == infos[k]["cost_collision"]
            assert not te[a] and not tr[a]
    assert env.observation_spaces[env.possible_agents[0]].shape == sb3.observation_space.shape


def test_rllib_env_episode_ends_for_all_agents_at_the_time_limit():
    pytest.importorskip("ray")
    from quadformation_env.wrappers.rllib import SwarmMultiAgentEnv

    env = SwarmMultiAgentEnv({"num_swarms": 2, "scenario": "paper", "action_mode": "residual_velocity",
                              "agent_dt": 0.2, "duration": 0.6})
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, r, te, tr, inf = env.step({a: np.zeros(3, np.float32) for a in obs})
    assert tr["__all__"] and not te["__all__"]
    assert all(tr[a] for a in env.possible_agents) and env.agents == []


# ----------------------------------------------------------------------------- with a local Ray instance
@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _jsonable(obj) -> str:
    from quadformation_env.harness.runs import to_jsonable

    return json.dumps(to_jsonable(obj), sort_keys=True)


def test_ray_monte_carlo_equals_local_for_the_same_seeds(local_ray):
    from quadformation_env.harness import distributed
    from quadformation_env.harness.evaluation import monte_carlo

    loc = monte_carlo("paper", 3, duration=1.0, seed=7)
    rem = distributed.monte_carlo("paper", 3, duration=1.0, seed=7, chunks=2)
    assert _jsonable(loc.per_run()) == _jsonable(rem.per_run())
    sl, sr = loc.summary(), rem.summary()
    for k in ("wall_time_s", "compile_time_s"):
        sl.pop(k), sr.pop(k)
    assert sl == sr


def test_ray_evaluate_and_scenario_table_equal_local(local_ray):
    from quadformation_env.harness import distributed, rl_eval
    from quadformation_env.harness.policies import expert_spec, random_spec
    from quadformation_env.harness.scenario_report import scenario_table

    specs = {"expert": expert_spec(), "random": random_spec(action_mode="residual_velocity", agent_dt=0.2)}
    seeds = (100000, 100001, 100002)
    loc = rl_eval.evaluate(specs, "paper", seeds, 1.0, metric_dt=0.2)
    rem = distributed.evaluate(specs, "paper", seeds, 1.0, metric_dt=0.2, chunks=2)
    assert _jsonable(loc.to_dict(timing=False)) == _jsonable(rem.to_dict(timing=False))
    for name in specs:
        for k in loc[name].series:
            np.testing.assert_array_equal(loc[name].series[k], rem[name].series[k])
        for k in loc[name].example:
            np.testing.assert_array_equal(loc[name].example[k], rem[name].example[k])

    lt = scenario_table(["paper"], runs=3, seed=2, durations={"paper": 1.0})
    rt = distributed.scenario_table(["paper"], runs=3, seed=2, durations={"paper": 1.0}, chunks=2)
    strip = [{k: v for k, v in r.summary().items() if k != "wall_s"} for r in (lt[0], rt[0])]
    assert strip[0] == strip[1]
    np.testing.assert_array_equal(lt[0].settle_time, rt[0].settle_time)
    np.testing.assert_array_equal(lt[0].interception_mean, rt[0].interception_mean)


def test_rllib_resume_continues_the_iteration_count_and_exports_the_sb3_form(local_ray, tmp_path):
    pytest.importorskip("stable_baselines3")
    from quadformation_env.harness.models import load_model
    from quadformation_env.harness.policies import sb3_spec
    from quadformation_env.harness.rllib_training import build_ppo_config, current_policy, train_rllib
    from quadformation_env.harness.runs import ObsNormalizer
    from quadformation_env.harness.training import TrainConfig

    out = str(tmp_path / "run")
    base = dict(num_envs=2, n_steps=5, batch_size=30, n_epochs=1, eval_every=30, checkpoint_every=30,
                eval_seeds=(1000,), eval_duration=1.0, duration=1.0, out_dir=out, progress_bar=False)
    # a fresh algorithm starts at the zero residual with log std log_std_init, on the learner and the runners
    algo = build_ppo_config(TrainConfig(timesteps=60, **base), 0).build_algo()
    try:
        actor, _ = current_policy(algo)
        d = actor.observation_space.shape[0]
        assert np.all(actor.predict(np.random.default_rng(0).normal(size=(5, d)).astype(np.float32))[0] == 0.0)
        assert np.all(actor.log_std == -1.0)
    finally:
        algo.stop()
    first = train_rllib(TrainConfig(timesteps=60, **base), num_env_runners=0, log=lambda s: None)
    assert (first.iteration, first.num_timesteps) == (2, 60)
    with pytest.raises(FileExistsError):
        train_rllib(TrainConfig(timesteps=60, **base), num_env_runners=0, log=lambda s: None)
    res = train_rllib(TrainConfig(timesteps=90, **base), num_env_runners=0, resume=True, log=lambda s: None)
    assert (res.iteration, res.num_timesteps) == (3, 90)
    state = json.load(open(os.path.join(out, "checkpoints", "iter_3", "state.json")))
    assert state["iteration"] == 3 and state["rllib_iteration"] == 3
    with open(os.path.join(out, "progress.csv")) as fh:
        assert [line.split(",")[1] for line in fh.read().splitlines()[1:]] == ["0", "1", "2", "3"]
    assert [e["timesteps"] for e in json.load(open(os.path.join(out, "evaluations.json")))] == [0, 30, 60, 90]

    # the exported final/ flies as an SB3 model folder: same actions as the RLlib weights
    model, norm, cfg = load_model(os.path.join(out, "final"))
    assert cfg["action_mode"] == "residual_velocity" and sb3_spec(os.path.join(out, "final")).observe_time is False
    assert isinstance(norm, ObsNormalizer)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(16, model.observation_space.shape[0])).astype(np.float32)
    act, _ = model.predict(norm(obs), deterministic=True)
    from ray.rllib.algorithms.algorithm import Algorithm

    algo = Algorithm.from_checkpoint(os.path.join(out, "checkpoints", "iter_3", "algorithm"))
    try:
        actor, norm_rllib = current_policy(algo)
    finally:
        algo.stop()
    np.testing.assert_allclose(norm(obs), norm_rllib(obs), rtol=0, atol=1e-6)
    ref, _ = actor.predict(norm_rllib(obs))
    assert act.shape == (16, 3) and np.abs(ref).max() > 0
    np.testing.assert_allclose(act, ref, rtol=0, atol=1e-5)


def test_rllib_resume_refuses_an_altered_checkpoint_and_a_bad_start_leaves_nothing(local_ray, tmp_path):
    pytest.importorskip("stable_baselines3")
    import shutil

    from quadformation_env.harness.rllib_training import latest_rllib_checkpoint, train_rllib
    from quadformation_env.harness.runs import CheckpointError
    from quadformation_env.harness.training import TrainConfig

    out = str(tmp_path / "run")
    base = dict(num_envs=2, n_steps=5, batch_size=30, n_epochs=1, eval_every=30, checkpoint_every=30,
                eval_seeds=(1000,), eval_duration=1.0, duration=1.0, out_dir=out, progress_bar=False)
    with pytest.raises(ValueError, match="do not split evenly"):  # refused before the folder is touched
        train_rllib(TrainConfig(timesteps=30, **{**base, "num_envs": 3}), num_env_runners=2, log=lambda s: None)
    assert not os.path.exists(out)
    train_rllib(TrainConfig(timesteps=30, **base), num_env_runners=0, log=lambda s: None)
    ckpt = latest_rllib_checkpoint(out)
    files = json.load(open(os.path.join(ckpt, "state.json")))["files"]
    rel = max(files, key=lambda k: files[k]["size"])  # the largest file: the weights
    path = os.path.join(ckpt, "algorithm", *rel.split("/"))
    data = open(path, "rb").read()
    backup = str(tmp_path / "backup")
    shutil.copytree(out, backup)
    with open(path, "wb") as fh:  # one flipped byte
        fh.write(data[:-20] + bytes([data[-20] ^ 0xFF]) + data[-19:])
    resume = TrainConfig(timesteps=60, **base)
    with pytest.raises(CheckpointError, match="SHA-256"):
        train_rllib(resume, num_env_runners=0, resume=True, log=lambda s: None)
    with open(path, "wb") as fh:  # truncated
        fh.write(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        train_rllib(resume, num_env_runners=0, resume=True, log=lambda s: None)
    shutil.rmtree(out)
    shutil.copytree(backup, out)
    assert train_rllib(resume, num_env_runners=0, resume=True, log=lambda s: None).num_timesteps == 60


def test_scripts_ray_address_flags_give_the_local_results(local_ray, tmp_path, capsys):
    ev = load_script("agents/evaluate.py", "evaluate_script")
    kw = dict(policies=("expert", "hover"), episodes=2, duration=1.0, figures=False)
    loc = ev.main(ev.Args(out=str(tmp_path / "loc"), **kw))
    rem = ev.main(ev.Args(out=str(tmp_path / "ray"), ray_address="local", chunks=2, **kw))
    assert _jsonable(loc.to_dict(timing=False)) == _jsonable(rem.to_dict(timing=False))

    mc = load_script("baselines/monte_carlo.py", "monte_carlo_script")
    common = ["--runs", "3", "--duration", "1", "--no-plots"]
    assert mc.main([*common, "--out", str(tmp_path / "mc_loc")]) == 0
    assert mc.main([*common, "--out", str(tmp_path / "mc_ray"), "--ray-address", "local", "--chunks", "2"]) == 0
    runs = [json.load(open(tmp_path / d / "monte_carlo.json"))["per_run"] for d in ("mc_loc", "mc_ray")]
    assert runs[0] == runs[1]

    st = load_script("baselines/scenario_table.py", "scenario_table_script")
    args = ["--scenarios", "paper", "--runs", "2", "--duration", "1"]
    assert st.main([*args, "--out", str(tmp_path / "st_loc")]) == 0
    assert st.main([*args, "--out", str(tmp_path / "st_ray"), "--ray-address", "local"]) == 0
    rows = [json.load(open(tmp_path / d / "scenario_table.json"))["scenarios"] for d in ("st_loc", "st_ray")]
    for r in rows:
        for s in r:
            s.pop("wall_s")
    assert rows[0] == rows[1]
