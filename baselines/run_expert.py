"""The analytic baseline agent: the paper's barrier-backstepping expert on one scenario.

Runs :class:`quadformation_env.ExpertPolicy` through the PettingZoo ``parallel_env`` (wrench
mode, every 2 ms sample logged), prints the ``docs/controller.md`` §12 metrics as a markdown table,
and writes ``metrics.json`` and the counterparts of the paper's Figures 5-10 into ``--out``;
``--video`` adds an MP4 of the run (real time, 25 fps) and ``--replay`` an interactive 3D
replay (one self-contained HTML file, :mod:`quadformation_env.harness.replay`). Progress goes to
stderr, the table to stdout::

    python baselines/run_expert.py --scenario paper
    python baselines/run_expert.py --scenario tetrahedron --duration 20 --out outputs/tetra
    python baselines/run_expert.py --scenario paper --video outputs/paper/run.mp4 --replay outputs/paper/replay.html
"""

from __future__ import annotations

import argparse
import os

from quadformation_env.harness.cli import (
    add_scenario_argument,
    argument_parser,
    check_output_dir,
    check_output_file,
    nonnegative_int,
    positive_float,
    positive_int,
    run_main,
)
from quadformation_env.harness.evaluation import PAPER_REFERENCE, format_table, run_expert
from quadformation_env.harness.progress import SimTimeBar, bar, status
from quadformation_env.harness.runs import write_json
from quadformation_env.scenarios import make_scenario


def parse_args(argv=None) -> argparse.Namespace:
    p = argument_parser(description=__doc__.splitlines()[0])
    add_scenario_argument(p)
    p.add_argument("--duration", type=positive_float, default=None,
                   help="episode length in s (default: the scenario's)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="reset seed (noise, disturbance phase)")
    p.add_argument("--log-every", type=positive_int, default=1, help="keep every k-th 2 ms sample (metrics coarsen)")
    p.add_argument("--out", default=None, help="output folder (default: outputs/<scenario>)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures (no matplotlib needed)")
    p.add_argument("--dpi", type=positive_int, default=120, help="resolution of the figures")
    p.add_argument("--video", default=None, metavar="PATH.mp4", help="also write an MP4 of the run (real time, 25 fps)")
    p.add_argument("--replay", default=None, metavar="PATH.html",
                   help="also write an interactive 3D replay (self-contained HTML, opens offline in a browser)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    out = check_output_dir(args.out or os.path.join("outputs", args.scenario), "--out")
    for flag, path in (("--video", args.video), ("--replay", args.replay)):
        if path:
            check_output_file(path, flag)
    status(f"run_expert: the expert on '{args.scenario}', seed {args.seed}; outputs to {out}")
    with SimTimeBar(args.scenario) as on_step:
        run = run_expert(args.scenario, duration=args.duration, seed=args.seed, log_every=args.log_every,
                         on_step=on_step)
    metrics = run.metrics()
    reference = PAPER_REFERENCE if args.scenario == "paper" else None
    print(f"## expert on '{args.scenario}', {metrics['simulated_s']:g} s simulated, seed {args.seed}\n")
    print(format_table(metrics, reference))
    path = write_json(metrics, os.path.join(out, "metrics.json"))
    print(f"\nwrote {path}")
    written = [path]
    if not args.no_plots:
        from quadformation_env.harness.plotting import FIGURE_FILES, plot_expert_run

        with bar(len(FIGURE_FILES), "figures", "figure") as figures:
            paths = plot_expert_run(run, out, dpi=args.dpi, progress=lambda _: figures.update())
        for p in paths:
            print(f"wrote {p}")
        written += paths
    sc = make_scenario(args.scenario)
    if args.video:
        from quadformation_env.envs.render import write_video

        with SimTimeBar("video") as frames:
            video, _ = write_video(args.video, sc, run.t, run.pos, run.rot, run.target_pos, progress=frames)
        print(f"wrote {video}")
        written.append(video)
    if args.replay:
        from quadformation_env.harness.replay import write_replay

        status("writing the replay ...")
        replay = write_replay(args.replay, sc, run.t, run.pos, run.target_pos)
        print(f"wrote {replay}")
        written.append(replay)
    status(f"done: outputs in {', '.join(sorted({os.path.dirname(os.path.abspath(p)) for p in written}))}")
    return 0


if __name__ == "__main__":
    run_main(main)
