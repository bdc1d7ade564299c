"""Ray on one machine: RLlib env-runner throughput, Monte Carlo local against Ray, overhead per task.

    python benchmarks/bench_ray.py                       # about 4 minutes on 2 cores; benchmarks/results/ray.{md,json}
    python benchmarks/bench_ray.py --runners 1 2 --iterations 3 --mc-runs 256 --mc-duration 60

Three measurements, each on a local Ray instance of ``--cpus`` CPUs (default: all):

* **RLlib env runners**: the training recipe's PPO (:func:`quadformation_env.harness.rllib_training.
  build_ppo_config`: ``randomized_mismatch``, ``residual_velocity``, 200 ms agent step, 32
  swarms split over the runners, one 300-step episode per iteration = 28 800 agent-steps) for
  ``--iterations`` rounds after one warm-up iteration. "sampling" is the agent-steps of one
  rollout collected by RLlib's ``synchronous_parallel_sample`` (the runners step in parallel,
  the episodes travel to the driver) over its wall time; "iteration" a rollout's agent-steps
  over the wall time of one whole ``Algorithm.train()`` (sampling, learning, weight sync).
  ``MultiAgentEnv alone`` steps one
  :class:`~quadformation_env.wrappers.rllib.SwarmMultiAgentEnv` of the same swarms with zero
  actions in this process (no RLlib): the difference is RLlib's per-agent bookkeeping.
* **Monte Carlo**: :func:`quadformation_env.harness.evaluation.monte_carlo` of ``--mc-runs`` swarms of
  ``"paper"`` for ``--mc-duration`` s in this process, against
  :func:`quadformation_env.harness.distributed.monte_carlo` with one chunk per CPU (Ray already
  started, its workers warm; the start is reported apart). The results are checked equal.
* **Overhead per task**: ``--tasks`` tasks of a function that returns at once through
  :func:`quadformation_env.harness.distributed.map_chunks` (submission, scheduling, a result back),
  wall time per task with the workers already started.
"""

from __future__ import annotations

import json
import os
import platform
import time

import numpy as np

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.evaluation import monte_carlo
from quadformation_env.harness.runs import atomic_write, to_jsonable, write_json


def _noop(**kw):
    return 0


def bench_env_alone(swarms: int, steps: int = 100) -> float:
    from quadformation_env.harness.training import TrainConfig
    from quadformation_env.wrappers.rllib import SwarmMultiAgentEnv, env_config

    env = SwarmMultiAgentEnv(env_config(TrainConfig(num_envs=swarms)))
    obs, _ = env.reset(seed=0)
    zero = np.zeros(env.core.action_dim, np.float32)
    env.step(dict.fromkeys(obs, zero))
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, *_ = env.step(dict.fromkeys(obs, zero))
    return steps * swarms * env.n_agents / (time.perf_counter() - t0)


def bench_runners(runners: int, iterations: int) -> dict:
    from ray.rllib.execution.rollout_ops import synchronous_parallel_sample

    from quadformation_env.harness.rllib_training import build_ppo_config
    from quadformation_env.harness.training import TrainConfig

    c = TrainConfig()
    rollout = c.n_steps * c.num_envs * 3
    algo = build_ppo_config(c, runners).build_algo()
    algo.train()  # warm-up: the workers' first episode, torch's first update
    sample_rates, iter_rates = [], []
    for _ in range(iterations):
        t0 = time.perf_counter()
        episodes = synchronous_parallel_sample(worker_set=algo.env_runner_group, max_agent_steps=rollout,
                                               _uses_new_env_runners=True)
        dt = time.perf_counter() - t0
        got = sum(e.agent_steps() for e in episodes)
        sample_rates.append(got / dt)
        t0 = time.perf_counter()
        algo.train()
        iter_rates.append(rollout / (time.perf_counter() - t0))
    algo.stop()
    return {"load_average": list(os.getloadavg()), "env_runners": runners,
            "swarms_per_runner": c.num_envs // max(1, runners),
            "agent_steps_per_iteration": rollout,
            "sampling_agent_steps_per_s": float(np.median(sample_rates)),
            "iteration_agent_steps_per_s": float(np.median(iter_rates)), "iterations": iterations}


def main() -> None:
    p = argument_parser(description=__doc__.splitlines()[0])
    p.add_argument("--cpus", type=int, default=None, help="CPUs of the local Ray instance (default: all)")
    p.add_argument("--runners", type=int, nargs="+", default=[1, 2], help="env-runner counts to measure")
    p.add_argument("--iterations", type=int, default=3, help="measured PPO iterations per runner count")
    p.add_argument("--mc-runs", type=int, default=256, help="Monte Carlo swarms")
    p.add_argument("--mc-duration", type=float, default=60.0, help="Monte Carlo episode length, s")
    p.add_argument("--tasks", type=int, default=200, help="no-op tasks for the overhead per task")
    p.add_argument("--out", default=os.path.join("benchmarks", "results"))
    args = p.parse_args()

    import ray
    import torch

    from quadformation_env.harness import distributed
    from quadformation_env.harness.rllib_training import init_ray

    torch.set_num_threads(1)
    out: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "ray": ray.__version__,
                             "load_average_at_start": list(os.getloadavg())}}
    alone = bench_env_alone(32)
    out["multiagent_env_alone_agent_steps_per_s"] = alone
    print(f"SwarmMultiAgentEnv alone, 32 swarms: {alone:,.0f} agent-steps/s")

    t0 = time.perf_counter()
    init_ray(None, args.cpus)
    out["ray_start_s"] = time.perf_counter() - t0
    cpus = int(ray.cluster_resources()["CPU"])
    out["ray_cpus"] = cpus

    out["rllib"] = []
    for r in args.runners:
        res = bench_runners(r, args.iterations)
        out["rllib"].append(res)
        print(f"RLlib, {r} env runner(s): sampling {res['sampling_agent_steps_per_s']:,.0f} agent-steps/s, "
              f"whole iteration {res['iteration_agent_steps_per_s']:,.0f}")

    t0 = time.perf_counter()
    loc = monte_carlo("paper", args.mc_runs, duration=args.mc_duration, seed=0)
    local_s = time.perf_counter() - t0
    # workers started, the package imported and the kernels loaded from the cache
    distributed.monte_carlo("paper", cpus, duration=1.0, seed=0, chunks=cpus)
    t0 = time.perf_counter()
    rem = distributed.monte_carlo("paper", args.mc_runs, duration=args.mc_duration, seed=0, chunks=cpus)
    ray_s = time.perf_counter() - t0
    same = json.dumps(to_jsonable(loc.per_run()), sort_keys=True) == json.dumps(to_jsonable(rem.per_run()),
                                                                                  sort_keys=True)
    out["monte_carlo"] = {"load_average": list(os.getloadavg()), "runs": args.mc_runs, "duration_s": args.mc_duration,
                          "chunks": cpus,
                          "local_s": local_s, "ray_s": ray_s, "speedup": local_s / ray_s, "results_equal": same}
    print(f"Monte Carlo {args.mc_runs} x {args.mc_duration:g} s: local {local_s:.1f} s, Ray ({cpus} chunks) "
          f"{ray_s:.1f} s, x{local_s / ray_s:.2f}, results equal: {same}")

    t0 = time.perf_counter()
    distributed.map_chunks(_noop, [{}] * args.tasks)
    per = (time.perf_counter() - t0) / args.tasks
    out["overhead_per_task_ms"] = 1e3 * per
    out["overhead_load_average"] = list(os.getloadavg())
    print(f"overhead per task: {1e3 * per:.2f} ms ({args.tasks} no-op tasks)")
    out["load_average_at_end"] = list(os.getloadavg())
    ray.shutdown()

    os.makedirs(args.out, exist_ok=True)
    write_json(out, os.path.join(args.out, "ray.json"))
    rows = ["| measurement | value |", "|---|---|",
            f"| SwarmMultiAgentEnv alone, 32 swarms (agent-steps/s) | {alone:,.0f} |"]
    for r in out["rllib"]:
        rows.append(f"| RLlib, {r['env_runners']} env runner(s): sampling / whole iteration (agent-steps/s) | "
                    f"{r['sampling_agent_steps_per_s']:,.0f} / {r['iteration_agent_steps_per_s']:,.0f} |")
    mc = out["monte_carlo"]
    rows.append(f"| Monte Carlo {mc['runs']} x {mc['duration_s']:g} s: local / Ray, {mc['chunks']} chunks (s) | "
                f"{mc['local_s']:.1f} / {mc['ray_s']:.1f} |")
    rows.append(f"| overhead per task (ms) | {out['overhead_per_task_ms']:.2f} |")
    rows.append(f"| Ray start (s) | {out['ray_start_s']:.1f} |")
    atomic_write(os.path.join(args.out, "ray.md"), lambda fh: fh.write("\n".join(rows) + "\n"))
    print("\n".join(rows))


if __name__ == "__main__":
    run_main(main)
