"""The env's step with other work between the steps, as inside PPO training.

    python benchmarks/bench_between.py [--swarms 32] [--threads 1 2] [--kinds ...] [--steps 500] [--repeat 3]
                                        [--name between]

``SB3VecEnv`` in ``residual_velocity`` mode (paper scenario, the info keys the training uses,
zero actions), stepped in a loop with one kind of work between two steps:

* ``none``: nothing (the env alone);
* ``busy 2 ms``: a 2 ms Python busy-wait, about what PPO spends between two steps at 32 swarms;
  it touches almost no memory, so it only lets numba's thread pool fall asleep;
* ``mlp``: a forward pass of two 64 x 64 tanh MLPs (torch, one thread) on the rows'
  observations, the policy and value networks of the training's default PPO;
* ``sweep 4 MB``: 2 ms of sums over a 4 MB array (numpy), which pushes the env's code and data
  out of the core's caches.

Only the env's step is timed: microseconds per agent step (one row of one step), the best of
``--repeat`` runs of ``--steps`` steps after a warm-up. Prints a markdown table and writes
``benchmarks/results/<--name>.json`` (default ``between``).
"""

from __future__ import annotations

import os
import time

import numpy as np

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import write_json
from quadformation_env.wrappers.sb3 import SB3VecEnv

KINDS = ("none", "busy 2 ms", "mlp", "sweep 4 MB")


def _between(kind: str, obs_dim: int, action_dim: int):
    """A callable ``f(obs)`` doing the named work (``obs``: ``(rows, obs_dim)`` float32)."""
    if kind == "none":
        return lambda obs: None
    if kind == "busy 2 ms":
        def busy(obs):
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 2e-3:
                pass
        return busy
    if kind == "sweep 4 MB":
        big = np.ones(4 * 2**20 // 8)

        def sweep(obs):
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < 2e-3:
                big.sum()
        return sweep
    if kind == "mlp":
        import torch

        torch.set_num_threads(1)
        nets = [torch.nn.Sequential(torch.nn.Linear(d_in, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64),
                                    torch.nn.Tanh(), torch.nn.Linear(64, d_out))
                for d_in, d_out in ((obs_dim, action_dim), (obs_dim, 1))]

        def mlp(obs):
            with torch.no_grad():
                t = torch.as_tensor(obs)
                for net in nets:
                    net(t)
        return mlp
    raise ValueError(f"unknown kind {kind!r}; one of {KINDS}")


def measure(swarms: int, threads: int, kind: str, steps: int, repeat: int) -> float:
    """Best microseconds per agent step of ``SB3VecEnv.step`` with ``kind`` between the steps."""
    env = SB3VecEnv(swarms, "paper", seed=0, info_keys=("cost", "termination_reason"),
                    action_mode="residual_velocity", threads=threads)
    obs = env.reset()
    actions = np.zeros((env.num_envs, env.core.action_dim), np.float32)
    work = _between(kind, obs.shape[1], env.core.action_dim)
    for _ in range(20):  # warm-up: the kernels' first calls, the thread pool
        work(obs)
        obs = env.step(actions)[0]
    best = np.inf
    for _ in range(repeat):
        total = 0.0
        for _ in range(steps):
            work(obs)
            t = time.perf_counter()
            obs = env.step(actions)[0]
            total += time.perf_counter() - t
        best = min(best, total / (steps * env.num_envs))
    return 1e6 * best


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--swarms", type=int, default=32)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="FormationSim.threads")
    ap.add_argument("--kinds", nargs="+", default=list(KINDS), choices=KINDS, help="work between the steps")
    ap.add_argument("--steps", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--name", default="between", help="result file name (<out>/<name>.json)")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    rows = []
    print(f"| between two steps ({args.swarms} swarms) | " + " | ".join(f"threads={k}" for k in args.threads) + " |")
    print("|---|" + "---|" * len(args.threads))
    for kind in args.kinds:
        us = [measure(args.swarms, k, kind, args.steps, args.repeat) for k in args.threads]
        rows += [{"between": kind, "threads": k, "us_per_agent_step": u} for k, u in zip(args.threads, us, strict=True)]
        print(f"| {kind} | " + " | ".join(f"{u:.2f} us" for u in us) + " |", flush=True)
    os.makedirs(args.out, exist_ok=True)
    write_json({"swarms": args.swarms, "mode": "residual_velocity", "steps": args.steps, "repeat": args.repeat,
                "rows": rows}, os.path.join(args.out, f"{args.name}.json"))


if __name__ == "__main__":
    run_main(main)
