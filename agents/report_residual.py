"""The residual policies against the expert on held-out scenarios and horizons, and the bar.

    python agents/report_residual.py --runs runs/residual_s0 runs/residual_s1 runs/residual_s2 \\
        --out results/residual

For each of ``--scenarios`` (default: ``combined_mismatch``, ``mismatch``, ``gusty_wind`` and
the nominal ``paper``) and ``--durations`` (default 60 and 120 s): the expert, the expert with
its interception gain re-tuned on the selection seeds, and every run's ``best/`` policy on
``--episodes`` held-out seeds. Writes ``summary.md`` (the tables and whether the bar is met),
``summary.json`` (every figure, per training seed too), one folder of evaluation files per
scenario and horizon, ``error_over_time_<T>s.png`` and ``learning_curves.png``. The logic is
:mod:`quadformation_env.harness.residual_study`.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

from quadformation_env.harness import rl_eval
from quadformation_env.harness.cli import parse_dataclass_args, run_main
from quadformation_env.harness.residual_study import run_study


@dataclass
class Args:
    """Evaluate residual training runs against the expert and check the bar."""

    runs: tuple[str, ...] = ()
    """training run folders (their best/ is flown), one per training seed"""
    scenarios: tuple[str, ...] = ("combined_mismatch", "mismatch", "gusty_wind", "paper")
    """registered scenarios; paper is the do-no-harm check"""
    durations: tuple[float, ...] = (60.0, 120.0)
    """episode lengths in s"""
    episodes: int = 50
    """held-out seeds per policy"""
    seed_base: int = rl_eval.HELD_OUT_BASE
    """first held-out seed"""
    out: str = "results/residual"
    """output folder"""
    figures: bool = True
    """write the figures (needs matplotlib)"""
    torch_threads: int = 1
    """torch.set_num_threads for the policies' inference"""


def main(args: Args):
    if not args.runs:
        raise SystemExit("give the training run folders with --runs")
    import torch

    torch.set_num_threads(int(args.torch_threads))

    def say(text: str) -> None:
        print(f"[report] {text}", file=sys.stderr, flush=True)

    study = run_study(args.runs, args.scenarios, args.durations, args.episodes, args.seed_base, args.out, say)
    paths = study.save(args.out, figures=args.figures)
    if args.figures:
        paths["learning_curves"] = rl_eval.plot_learning_curves(
            {"residual PPO (randomized_mismatch)": list(args.runs)}, os.path.join(args.out, "learning_curves.png"),
            keys=("eval/interception_mean_m", "eval/formation_ss_m", "eval/episode_return"))
    print(study.markdown())
    print(f"\nwrote {args.out}/: " + ", ".join(sorted(os.path.basename(p) for p in paths.values())))
    return study


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)))
