"""PPO training throughput and the environment's share of it.

    python benchmarks/bench_training.py [--timesteps 200000] [--swarms 8 32 128] [--threads 1 2] [--env-threads 1 2]

For each (torch threads, env threads, swarms) trains residual PPO on the paper scenario in
``residual_velocity`` mode for ``--timesteps`` with the library's default PPO settings
(``quadformation_env.harness.training.TrainConfig``) and reads the run's ``timing.json``: training
steps/s and the share of training wall time spent inside the env (SB3VecEnv step/reset).
"env threads" is ``FormationSim.threads`` (``TrainConfig.env_threads``): the swarms' chunks
stepped in parallel on numba's thread pool, while torch waits; 1 and 1 is one core's work.
Prints a markdown table and writes ``benchmarks/results/<name>.json``.

Pure PPO as ``agents/train_ppo.py`` trains it (wrench mode, the action layer not zeroed, its
initial log std of -1)::

    python benchmarks/bench_training.py --mode wrench --log-std-init -1 --name training_wrench

A pure PPO policy that is still learning crashes early and often, so episode ends (the
partial resets of SB3's autoreset) are part of the env's time there; ``bench_reset.py``
times one.

The default 2e5 steps (4 PPO iterations at 128 swarms, 65 at 8; 5-15 s a run) keep the
one-time costs of a run (the first reset, the first calls of the kernels and of torch) small
against the steady state that a training run of 1e6 steps and more sees: at 32 swarms they
were about 30 ms of the env's 190 ms in a 2e4-step run, and at 128 swarms such a run is a
single rollout and update.
"""

from __future__ import annotations

import os
import tempfile

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import write_json
from quadformation_env.harness.training import TrainConfig, train


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--timesteps", type=float, default=2e5)
    ap.add_argument("--swarms", type=int, nargs="+", default=[8, 32, 128])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch threads")
    ap.add_argument("--env-threads", type=int, nargs="+", default=[1, 2], help="FormationSim.threads")
    ap.add_argument("--mode", default="residual_velocity")
    ap.add_argument("--batch-size", type=int, default=None, help="PPO minibatch (default: the library's)")
    ap.add_argument("--n-epochs", type=int, default=None, help="PPO epochs (default: the library's)")
    ap.add_argument("--log-std-init", type=float, default=None,
                    help="initial log std of the policy (default: the library's; agents/train_ppo.py uses -1)")
    ap.add_argument("--name", default="training", help="result file name (benchmarks/results/<name>.json)")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    rows = []
    print("| swarms | torch threads | env threads | training steps/s | env share | env share (main-thread CPU) |")
    print("|---|---|---|---|---|---|")
    for threads in args.threads:
        for env_threads in args.env_threads:
            for swarms in args.swarms:
                with tempfile.TemporaryDirectory() as tmp:
                    cfg = TrainConfig(scenario="paper", timesteps=int(args.timesteps), num_envs=swarms, seed=0,
                                      action_mode=args.mode, out_dir=os.path.join(tmp, "run"),
                                      torch_threads=threads, env_threads=env_threads, eval_every=0,
                                      checkpoint_every=0, verbose=0,
                                      **{k: v for k, v in (("batch_size", args.batch_size),
                                                           ("n_epochs", args.n_epochs),
                                                           ("log_std_init", args.log_std_init)) if v is not None})
                    t = train(cfg).timing
                rows.append({"swarms": swarms, "torch_threads": threads, "env_threads": env_threads,
                             "steps_per_s": t["steps_per_s"], "env_share": t["env_share"],
                             "env_share_cpu": t["env_share_cpu"]})
                r = rows[-1]
                print(f"| {swarms} | {threads} | {env_threads} | {r['steps_per_s']:.0f} | "
                      f"{100 * r['env_share']:.0f} % | {100 * r['env_share_cpu']:.0f} % |", flush=True)
    write_json(rows, os.path.join(args.out, f"{args.name}.json"))


if __name__ == "__main__":
    run_main(main)
