"""Soak test: one million env steps with autoreset through the ParallelEnv and the VectorEnv.

    python benchmarks/soak.py [--steps 1000000] [--out benchmarks/results]

Checks that no NaN or inf ever appears, that traced memory (tracemalloc) stays bounded and
that the step time does not drift; prints a table and writes ``soak.json``.
"""

from __future__ import annotations

import os

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.reliability import soak
from quadformation_env.harness.runs import write_json


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=float, default=1e6, help="env steps per view")
    ap.add_argument("--num-envs", type=int, default=16, help="swarms in the vector env")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    rows = [soak(view, int(args.steps), num_envs=args.num_envs).as_dict() for view in ("parallel", "vector")]
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(f"{r[k]:.4g}" if isinstance(r[k], float) else str(r[k]) for k in keys) + " |")
    write_json(rows, os.path.join(args.out, "soak.json"))


if __name__ == "__main__":
    run_main(main)
