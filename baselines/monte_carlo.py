"""Monte Carlo validation of the expert: many randomised swarms in one batched core (``harness.rollout.record``).

Random initial positions (uniform jitter around the scenario's), random upright attitudes (tilt
up to ``--max-tilt`` degrees, random direction and yaw), random disturbance phases and per-swarm
noise seeds; draws outside the controller's domain (an edge outside the funnel at t = 0) are
redrawn. Prints the summary as a markdown table and writes ``monte_carlo.json`` (summary and
per-run arrays) and ``monte_carlo.png`` into ``--out``. Progress (simulated seconds of the
batch) goes to stderr, the table to stdout::

    python baselines/monte_carlo.py --runs 200
    python baselines/monte_carlo.py --runs 50 --duration 30 --scenario tetrahedron
    python baselines/monte_carlo.py --runs 2000 --ray-address auto     # split over a Ray cluster's CPUs

``--ray-address`` (``local`` starts Ray here, ``auto`` joins the running cluster) splits the
swarms over Ray tasks (:func:`quadformation_env.harness.distributed.monte_carlo`, ``--chunks`` of them,
default one per CPU); the results are those of the single batch for the same seeds.
"""

from __future__ import annotations

import argparse
import math
import os

from quadformation_env.harness.cli import (
    add_scenario_argument,
    argument_parser,
    check_output_dir,
    nonnegative_float,
    nonnegative_int,
    positive_float,
    positive_int,
    run_main,
)
from quadformation_env.harness.evaluation import format_table, monte_carlo
from quadformation_env.harness.progress import SimTimeBar, status
from quadformation_env.harness.runs import write_json


def parse_args(argv=None) -> argparse.Namespace:
    p = argument_parser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=positive_int, default=200, help="number of swarms (one batch)")
    add_scenario_argument(p)
    p.add_argument("--duration", type=positive_float, default=60.0, help="episode length in s")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="swarm b is seeded with seed + b")
    p.add_argument("--jitter", type=nonnegative_float, default=2.0, help="uniform position jitter per component, m")
    p.add_argument("--max-tilt", type=nonnegative_float, default=60.0, help="bound of the random initial tilt, degrees")
    p.add_argument("--phase-range", type=nonnegative_float, default=math.pi, help="disturbance phase range, s")
    p.add_argument("--out", default=os.path.join("outputs", "monte_carlo"), help="output folder")
    p.add_argument("--no-plots", action="store_true", help="skip the histogram figure")
    p.add_argument("--ray-address", default=None,
                   help="split the swarms over Ray tasks: local (start Ray here), auto (the running cluster), "
                   "host:port (gives up after about 30 s if nothing answers there)")
    p.add_argument("--chunks", type=positive_int, default=None, help="Ray tasks (default: the cluster's CPUs)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    check_output_dir(args.out, "--out")
    status(f"monte_carlo: {args.runs} swarms of '{args.scenario}' in one batch, {args.duration:g} s each; "
           f"outputs to {args.out}")
    kw = dict(duration=args.duration, seed=args.seed, position_jitter=args.jitter, max_tilt_deg=args.max_tilt,
              phase_range=args.phase_range)
    if args.ray_address:
        from quadformation_env.harness import distributed

        res = distributed.monte_carlo(args.scenario, args.runs, chunks=args.chunks, address=args.ray_address,
                                      on_done=lambda i, r: status(f"  chunk {i}: {r.runs} swarms done"), **kw)
    else:
        with SimTimeBar(f"{args.runs} swarms") as on_step:
            res = monte_carlo(args.scenario, args.runs, on_step=on_step, **kw)
    summary = res.summary()
    print(f"## Monte Carlo: {res.runs} runs of '{args.scenario}', {args.duration:g} s\n")
    print(format_table({k: v for k, v in summary.items() if k != "settings"}))
    print("\nsettings: " + ", ".join(f"{k} = {v}" for k, v in summary["settings"].items()))
    path = write_json({"summary": summary, "per_run": res.per_run()}, os.path.join(args.out, "monte_carlo.json"))
    print(f"\nwrote {path}")
    if not args.no_plots:
        from quadformation_env.harness.plotting import plot_monte_carlo

        print(f"wrote {plot_monte_carlo(res, os.path.join(args.out, 'monte_carlo.png'))}")
    status(f"done: outputs in {os.path.abspath(args.out)}")
    return 0


if __name__ == "__main__":
    run_main(main)
