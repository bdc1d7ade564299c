"""A local multi-node Ray cluster (a head and one more node, each its own raylet and workers):
a distributed Monte Carlo that loses a worker and still equals the local run, one RLlib
training iteration, a Tune grid of two trials, shutdown. Slow (under a minute on 2 cores once
the kernels are cached)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def cluster():
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False)
    yield c
    ray.shutdown()
    c.shutdown()


def test_cluster_monte_carlo_survives_a_killed_worker_and_rllib_trains_one_iteration(cluster, tmp_path):
    import ray

    from quadformation_env.harness import distributed
    from quadformation_env.harness.evaluation import monte_carlo
    from quadformation_env.harness.runs import to_jsonable

    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    assert ray.cluster_resources()["CPU"] == 2

    marker = str(tmp_path / "killed")
    nodes = set()

    def done(i, res):
        nodes.add(i)

    rem = distributed.monte_carlo("paper", 4, duration=2.0, seed=3, chunks=4, address="auto", fault_marker=marker,
                                  on_done=done)
    assert os.path.isfile(marker), "no task killed its worker"
    assert nodes == {0, 1, 2, 3}
    loc = monte_carlo("paper", 4, duration=2.0, seed=3)
    assert json.dumps(to_jsonable(rem.per_run()), sort_keys=True) == json.dumps(to_jsonable(loc.per_run()),
                                                                                  sort_keys=True)

    # one RLlib iteration with its env runner on the cluster (the exported policy needs stable-baselines3)
    pytest.importorskip("stable_baselines3")
    from quadformation_env.harness.rllib_training import train_rllib
    from quadformation_env.harness.training import TrainConfig

    c = TrainConfig(num_envs=2, n_steps=5, batch_size=30, n_epochs=1, timesteps=30, eval_every=0,
                    checkpoint_every=0, eval_seeds=(1000,), eval_duration=1.0, duration=1.0,
                    out_dir=str(tmp_path / "rllib"))
    res = train_rllib(c, num_env_runners=1, address="auto", log=lambda s: None)
    assert (res.iteration, res.num_timesteps) == (1, 30)
    assert os.path.isfile(tmp_path / "rllib" / "final" / "manifest.json")
    assert np.isfinite(res.evaluations[-1]["interception_mean_m"])


def test_cluster_tune_sweep_runs_its_grid(cluster, tmp_path):
    pytest.importorskip("ray.tune")
    from _scripts import load_script

    sw = load_script("agents/sweep_rllib.py", "sweep_rllib_script")
    rows = sw.main(sw.Args(address="auto", learning_rates=(1e-4, 3e-4), seeds=(0,), iterations=1, num_envs=2,
                           n_steps=5, batch_size=30, duration=1.0, out=str(tmp_path / "sweep")))
    assert sorted(r["lr"] for r in rows) == [1e-4, 3e-4]
    assert all(r["error"] is None and r["iterations"] == 1 and np.isfinite(r["episode_return_mean"]) for r in rows)
    assert os.path.isfile(tmp_path / "sweep" / "sweep.json")
