"""The expert on every named scenario: settle time, formation and interception errors, violations.

Runs :func:`quadformation_env.harness.scenario_report.scenario_table` (``--runs`` swarms per scenario,
batched, swarm ``b`` seeded with ``seed + b``), prints the markdown table and writes it with
the per-scenario summaries as JSON. Progress (one bar over the scenarios, advancing with each
one's simulated time) goes to stderr, the table to stdout::

    python baselines/scenario_table.py                        # registry + stress rows, 4 runs each
    python baselines/scenario_table.py --scenarios paper mismatch --runs 8
    python baselines/scenario_table.py --no-stress --out outputs/scenario_table
    python baselines/scenario_table.py --runs 64 --ray-address auto   # every scenario's runs over a Ray cluster

Episode lengths are each scenario's own (60 s) except ``swarm9`` (40 s) and the stress rows
(30 s); ``--duration`` sets one length for all.
"""

from __future__ import annotations

import argparse
import os
import time

from quadformation_env.harness.cli import (
    add_scenario_argument,
    argument_parser,
    check_output_dir,
    nonnegative_int,
    positive_float,
    positive_int,
    run_main,
)
from quadformation_env.harness.progress import bar, status
from quadformation_env.harness.runs import write_json
from quadformation_env.harness.scenario_report import STRESS_VARIANTS, format_markdown, scenario_table
from quadformation_env.scenarios import SCENARIOS


def parse_args(argv=None) -> argparse.Namespace:
    p = argument_parser(description=__doc__.splitlines()[0])
    add_scenario_argument(p, "--scenarios", nargs="+", default=None, names=[*SCENARIOS, *STRESS_VARIANTS],
                          help="scenarios to run (default: all registered, then the stress rows)")
    p.add_argument("--no-stress", action="store_true", help="skip the stress rows beyond the registry")
    p.add_argument("--runs", type=positive_int, default=4, help="swarms per scenario (batched)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="base seed")
    p.add_argument("--duration", type=positive_float, default=None,
                   help="one episode length for all, s (default: each scenario's)")
    p.add_argument("--out", default=os.path.join("outputs", "scenario_table"), help="output folder")
    p.add_argument("--ray-address", default=None, help="split every scenario's runs over Ray tasks: local (start "
                   "Ray here), auto (the running cluster), host:port (quadformation_env.harness.distributed; gives "
                   "up after about 30 s if nothing answers there)")
    p.add_argument("--chunks", type=positive_int, default=None,
                   help="Ray tasks per scenario (default: CPUs / scenarios)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    check_output_dir(args.out, "--out")
    names = args.scenarios or [*SCENARIOS, *([] if args.no_stress else STRESS_VARIANTS)]
    durations = None if args.duration is None else {n: args.duration for n in names}
    t0 = time.perf_counter()
    status(f"scenario_table: {len(names)} scenarios, {args.runs} swarms each; outputs to {args.out}")
    if args.ray_address:
        from quadformation_env.harness import distributed

        results = distributed.scenario_table(names, runs=args.runs, seed=args.seed, durations=durations,
                                             chunks=args.chunks, address=args.ray_address,
                                             progress=lambda res: status(f"  {res.name}: {res.wall_s:.1f} s"))
        return report(args, results, time.perf_counter() - t0)
    index = {name: k for k, name in enumerate(names)}
    with bar(len(names), "scenarios", "scenario", bar_format="{desc}: {percentage:3.0f}%|{bar}| "
             "{n:.1f}/{total} [{elapsed}<{remaining}, {rate_fmt}{postfix}]") as progress_bar:

        def on_step(name, t, t_end):
            if progress_bar.postfix != name:
                progress_bar.set_postfix_str(name, refresh=False)
            progress_bar.update(index[name] + t / t_end - progress_bar.n)

        def progress(res):
            status(f"  {res.name}: {res.wall_s:.1f} s")

        results = scenario_table(names, runs=args.runs, seed=args.seed, durations=durations, progress=progress,
                                 on_step=on_step)
    return report(args, results, time.perf_counter() - t0)


def report(args: argparse.Namespace, results, total: float) -> int:
    """Print the table and write ``scenario_table.md`` and ``scenario_table.json`` into ``args.out``."""
    md = format_markdown(results)
    print(f"## the expert across the scenarios ({args.runs} runs each, seeds {args.seed}..{args.seed + args.runs - 1}, "
          f"{total:.0f} s wall)\n")
    print(md)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "scenario_table.md"), "w") as f:
        f.write(md + "\n")
    path = write_json({"runs": args.runs, "seed": args.seed, "wall_s": total,
                       "scenarios": [r.summary() for r in results]}, os.path.join(args.out, "scenario_table.json"))
    print(f"\nwrote {os.path.join(args.out, 'scenario_table.md')} and {path}")
    status(f"done: outputs in {os.path.abspath(args.out)}")
    return 0


if __name__ == "__main__":
    run_main(main)
