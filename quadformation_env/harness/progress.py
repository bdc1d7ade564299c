"""Progress on stderr for the scripts: tqdm bars over simulated time and over work items.

The batched loops of the library (:func:`~quadformation_env.harness.evaluation.run_expert`,
:func:`~quadformation_env.harness.evaluation.monte_carlo`,
:func:`~quadformation_env.harness.scenario_report.run_scenario`,
:func:`~quadformation_env.harness.rl_eval.run_policy`) take an ``on_step(t, t_end)`` callback, called
after every agent step with the simulated time reached and the episode length (s); they print
nothing themselves. :class:`SimTimeBar` is such a callback: a bar in simulated seconds whose
rate is simulated seconds per wall-clock second and whose ETA is the remaining simulated time
at that rate. Everything goes to stderr, so stdout keeps only the scripts' tables.

>>> from quadformation_env.harness.evaluation import run_expert
>>> from quadformation_env.harness.progress import SimTimeBar
>>> with SimTimeBar("expert") as bar:                     # doctest: +SKIP
...     run = run_expert("paper", on_step=bar)
"""

from __future__ import annotations

import sys

from tqdm import tqdm

__all__ = ["SimTimeBar", "bar", "status"]

_SIM_FORMAT = "{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}, {rate_noinv_fmt}]"


def status(message: str) -> None:
    """One line on stderr (above any bar that is showing)."""
    tqdm.write(message, file=sys.stderr)


def bar(total: float, desc: str, unit: str, **kwargs) -> tqdm:
    """A tqdm bar on stderr: redrawn at most twice a second on a terminal, every 10 s into a file."""
    interval = 0.5 if sys.stderr.isatty() else 10.0
    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True, mininterval=interval,
                smoothing=0.1, **kwargs)


class SimTimeBar:
    """``on_step(t, t_end)`` callback drawing a bar over simulated seconds; opens at the first call."""

    def __init__(self, desc: str) -> None:
        self.desc = desc
        self.bar: tqdm | None = None

    def __call__(self, t: float, t_end: float) -> None:
        if self.bar is None:
            self.bar = bar(float(t_end), self.desc, " sim s", bar_format=_SIM_FORMAT)
        total = self.bar.total
        t = total if abs(float(t) - total) <= 1e-9 * max(1.0, total) else min(float(t), total)  # clock rounding
        self.bar.update(t - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __enter__(self) -> SimTimeBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
