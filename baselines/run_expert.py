"""The analytic baseline agent: the paper's barrier-backstepping expert on one scenario.

Runs :class:`quadformation_env.ExpertPolicy` through the PettingZoo ``parallel_env`` (wrench
mode, every 2 ms sample logged), prints the ``controller.md`` §12 metrics as a markdown table,
and writes ``metrics.json`` and the counterparts of the paper's Figures 5-10 into ``--out``::

    python baselines/run_expert.py --scenario paper
    python baselines/run_expert.py --scenario tetrahedron --duration 20 --out outputs/tetra
"""

from __future__ import annotations

import argparse
import os
import sys

from quadformation_env.evaluation import PAPER_REFERENCE, format_table, run_expert, write_json
from quadformation_env.scenarios import all_scenario_names


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="paper", choices=all_scenario_names(), help="registered scenario")
    p.add_argument("--duration", type=float, default=None, help="episode length in s (default: the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (noise, disturbance phase)")
    p.add_argument("--log-every", type=int, default=1, help="keep every k-th 2 ms sample (metrics coarsen)")
    p.add_argument("--out", default=None, help="output folder (default: outputs/<scenario>)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures (no matplotlib needed)")
    p.add_argument("--dpi", type=int, default=120)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = args.out or os.path.join("outputs", args.scenario)
    run = run_expert(args.scenario, duration=args.duration, seed=args.seed, log_every=args.log_every)
    metrics = run.metrics()
    reference = PAPER_REFERENCE if args.scenario == "paper" else None
    print(f"## expert on '{args.scenario}', {metrics['simulated_s']:g} s simulated, seed {args.seed}\n")
    print(format_table(metrics, reference))
    path = write_json(metrics, os.path.join(out, "metrics.json"))
    print(f"\nwrote {path}")
    if not args.no_plots:
        from quadformation_env.plotting import plot_expert_run

        for p in plot_expert_run(run, out, dpi=args.dpi):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
