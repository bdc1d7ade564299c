"""Cost of ``FormationSim.reset``: one swarm of a batch (what an episode end costs) and all of them.

    python benchmarks/bench_reset.py [--swarms 8] [--repeats 5] [--min-time 0.2] [--out benchmarks/results]

An RL run pays a reset every time a swarm's episode ends: SB3's autoreset of
``SB3VecEnv.step_wait`` resets the swarms that ended, with their own generators. A policy that
crashes early (pure PPO in wrench mode at the start of training) ends episodes every few
hundred agent steps, so this cost is part of the env's share of training time
(``bench_training.py --mode wrench``). For each (scenario, action mode) the script builds
``--swarms`` swarms and times, in microseconds per call, best of ``--repeats`` rounds (after
a warm-up call, compilation excluded; ``bench_core.rate``'s timing, windows of ``--min-time``
s): ``reset(rngs, mask)`` with one swarm in the mask, and ``reset(rngs)`` of every swarm.
Prints a markdown table and writes ``reset.json``.
"""

from __future__ import annotations

import os

import numpy as np
from bench_core import rate  # the same timing as the other benchmarks

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import write_json
from quadformation_env.wrappers.sb3 import build_core

CASES = (("paper", "wrench"), ("paper", "residual_velocity"), ("combined_mismatch", "residual_velocity"))


def per_call_us(fn, min_time: float, repeats: int) -> float:
    """Microseconds per call of ``fn``: the best of ``repeats`` windows of ``bench_core.rate``."""
    return 1e6 / max(rate(fn, min_time) for _ in range(repeats))


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--swarms", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--min-time", type=float, default=0.2, help="seconds per timing window")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    b = args.swarms
    rows = []
    print(f"| scenario | action mode | one swarm of {b} (us) | all {b} swarms (us) |")
    print("|---|---|---|---|")
    for scenario, mode in CASES:
        core = build_core(b, scenario, action_mode=mode)
        rngs = [np.random.default_rng(k) for k in range(b)]
        core.reset(rngs)
        one = np.zeros(b, dtype=bool)
        one[b // 2] = True
        row = {"scenario": scenario, "action_mode": mode, "swarms": b,
               "one_swarm_us": per_call_us(lambda: core.reset(rngs, one), args.min_time, args.repeats),  # noqa: B023
               "all_swarms_us": per_call_us(lambda: core.reset(rngs), args.min_time, args.repeats)}  # noqa: B023
        rows.append(row)
        print(f"| {scenario} | {mode} | {row['one_swarm_us']:.1f} | {row['all_swarms_us']:.1f} |", flush=True)
    write_json(rows, os.path.join(args.out, "reset.json"))


if __name__ == "__main__":
    run_main(main)
