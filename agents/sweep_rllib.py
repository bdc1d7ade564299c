"""A Ray Tune grid over the RLlib recipe: learning rates x seeds, each trial one RLlib PPO run.

    python agents/sweep_rllib.py --learning-rates 1e-4 3e-4 1e-3 --seeds 0 1 --iterations 20 --out runs/sweep
    python agents/sweep_rllib.py --address auto --num-env-runners 4 --iterations 100 --out /shared/runs/sweep

Every trial is RLlib's ``PPO`` on :func:`quadformation_env.harness.rllib_training.build_ppo_config` of
the :class:`~quadformation_env.harness.training.TrainConfig` recipe (``--scenario``, ``--num-envs``,
``--num-env-runners`` as in ``agents/train_rllib.py``) with its ``lr`` and ``seed`` from the
grid, stopped after ``--iterations`` iterations (one rollout of one episode of every swarm
each). Tune places the trials on the cluster's CPUs (each needs ``1 + num_env_runners``), keeps
their results and checkpoints under ``--out`` and ranks them by the training episode return
(``env_runners/episode_return_mean``, the sum over the swarm's agents); the table goes to
stdout and ``sweep.json`` into ``--out``. Fly a trial's policy through the selection and
held-out evaluations by training it with ``agents/train_rllib.py`` at the chosen settings.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from quadformation_env.harness.cli import parse_dataclass_args, run_main
from quadformation_env.harness.training import TrainConfig

D = TrainConfig
METRIC = "env_runners/episode_return_mean"


@dataclass
class Args:
    """Sweep the RLlib recipe's learning rate and seed with Ray Tune."""

    address: str = "local"
    """Ray cluster: local (start one here), auto (the running cluster) or host:port"""
    num_cpus: int | None = None
    """CPUs of a local Ray instance (None: all)"""
    learning_rates: tuple[float, ...] = (D.learning_rate,)
    """Adam learning rates of the grid"""
    seeds: tuple[int, ...] = (0, 1)
    """seeds of the grid"""
    iterations: int = 20
    """PPO iterations per trial"""
    scenario: str = D.scenario
    """registered scenario name"""
    num_envs: int = D.num_envs
    """swarms per trial (split over its env runners)"""
    num_env_runners: int = 1
    """env runners per trial"""
    n_steps: int = D.n_steps
    """rollout length per agent"""
    batch_size: int = D.batch_size
    """PPO minibatch size"""
    duration: float | None = D.duration
    """training episode length in s (None: the scenario's)"""
    out: str = "runs/sweep_rllib"
    """Tune's storage folder"""


def main(args: Args):
    from ray import tune

    from quadformation_env.harness.distributed import check_ray_address
    from quadformation_env.harness.rllib_training import build_ppo_config, init_ray
    from quadformation_env.harness.runs import write_json

    check_ray_address(args.address)  # an unreachable --address fails within about 30 s
    init_ray(args.address, args.num_cpus)
    c = TrainConfig(scenario=args.scenario, num_envs=args.num_envs, n_steps=args.n_steps, batch_size=args.batch_size,
                    duration=args.duration)
    space = build_ppo_config(c, args.num_env_runners)
    space.training(lr=tune.grid_search([float(x) for x in args.learning_rates]))
    space.debugging(seed=tune.grid_search([int(s) for s in args.seeds]))
    out = os.path.abspath(args.out)
    tuner = tune.Tuner("PPO", param_space=space,
                       run_config=tune.RunConfig(name="grid", storage_path=out, verbose=0,
                                                 stop={"training_iteration": int(args.iterations)}))
    grid = tuner.fit()
    rows = []
    for r in grid:
        rows.append({"lr": r.config["lr"], "seed": r.config["seed"], "iterations": r.metrics.get("training_iteration"),
                     "episode_return_mean": (r.metrics.get("env_runners") or {}).get("episode_return_mean"),
                     "path": r.path, "error": None if r.error is None else str(r.error)})
    rows.sort(key=lambda x: -(x["episode_return_mean"] if x["episode_return_mean"] is not None else -float("inf")))
    print("| lr | seed | iterations | episode return (sum over the agents) |\n|---|---|---|---|")
    for x in rows:
        ret = "-" if x["episode_return_mean"] is None else f"{x['episode_return_mean']:.1f}"
        print(f"| {x['lr']:g} | {x['seed']} | {x['iterations']} | {ret} |")
    write_json({"metric": METRIC, "trials": rows}, os.path.join(out, "sweep.json"))
    return rows


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)))
