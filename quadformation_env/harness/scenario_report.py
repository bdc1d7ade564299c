"""The expert across the scenario library: where it holds and where it degrades.

:func:`run_scenario` flies :class:`~quadformation_env.ExpertPolicy` (wrench mode, 500 Hz) on
``runs`` swarms of one scenario at once (one batched
:func:`~quadformation_env.harness.rollout.record`, swarm ``b`` seeded with ``seed + b``: its own
noise, disturbance phase, plant draw and wind), and
:func:`scenario_table` does it for every registered scenario; :func:`format_markdown`
renders the table that ``baselines/scenario_table.py`` prints and the README shows.

Metrics per run, from the true state at every control sample (2 ms) and the env's constraint
signals (checked every physics step):

* settle time: the first time after which every edge error ``|e_ij| = | |p_i - p_j| - d_ij |``
  stays below :data:`SETTLE_FRACTION` times the smallest desired distance (0.05 m in the
  paper's scenario, as ``docs/controller.md`` §12); "never" if that does not happen;
* steady formation error: RMS of ``e_ij`` over edges and samples in the second half of the
  episode (m), and the largest ``|e_ij|`` there;
* interception error: mean ``|p_leader - p_T|`` over the second half (m);
* minimum distance between any two vehicles over the run (m);
* violations: how many runs had at least one step with a cost of each kind (collision,
  connectivity, funnel, overturn), and how many ended early (a termination: by default
  collision and overturn terminate). A run that ends early is scored on what it flew.

Numpy only; deterministic for given seeds.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..scenarios import CONSTRAINT_NAMES, Scenario, all_scenario_names, make_scenario
from .metrics import per_episode
from .policies import expert_spec
from .rollout import record

__all__ = [
    "DEFAULT_DURATIONS",
    "SETTLE_FRACTION",
    "STRESS_VARIANTS",
    "ScenarioResult",
    "format_markdown",
    "run_scenario",
    "scenario_table",
    "stress_scenario",
]

SETTLE_FRACTION = 0.05
"""Settled when every ``|e_ij| < SETTLE_FRACTION * min d_ij`` from then on."""

DEFAULT_DURATIONS: dict[str, float] = {"swarm9": 40.0}
"""Episode lengths (s) the table uses instead of the scenario's own, for expensive scenarios."""


def _stress_variants() -> dict[str, Scenario]:
    from ..dynamics import Actuation
    from ..scenarios import Randomization, Sensing

    paper = make_scenario("paper", duration=30.0)

    def variant(name, **changes):
        return make_scenario(paper, name=name, **changes)

    return {
        "paper+lag60ms": variant("paper+lag60ms", randomization=Randomization(lag=(0.06, 0.06))),
        "paper+lag80ms": variant("paper+lag80ms", randomization=Randomization(lag=(0.08, 0.08))),
        "paper+latency20ms": variant("paper+latency20ms", actuation=Actuation(latency_steps=20)),
        "paper+delay20ms": variant("paper+delay20ms", sensing=Sensing(delay_steps=10)),
        "paper+dropout30%": variant("paper+dropout30%", sensing=Sensing(dropout=0.3)),
        "paper+mass1.6": variant("paper+mass1.6", randomization=Randomization(mass=(1.6, 1.6))),
    }


STRESS_VARIANTS = tuple(_stress_variants())
"""Names of the stress rows beyond the registry (``"paper"`` pushed past the library's
ranges, 30 s each), built by :func:`stress_scenario`: where the expert breaks."""


def stress_scenario(name: str) -> Scenario:
    """One of :data:`STRESS_VARIANTS` as a ``Scenario``."""
    variants = _stress_variants()
    if name not in variants:
        raise KeyError(f"unknown stress variant {name!r}; known: {list(variants)}")
    return variants[name]


@dataclass
class ScenarioResult:
    """One scenario's runs: per-run arrays and their summary."""

    name: str
    n: int
    runs: int
    duration: float
    wall_s: float
    settle_time: np.ndarray  # (runs,) s, nan = never
    steady_formation_rms: np.ndarray  # (runs,) m
    steady_formation_max: np.ndarray  # (runs,) m
    interception_mean: np.ndarray  # (runs,) m
    min_distance: np.ndarray  # (runs,) m
    violations: dict[str, np.ndarray] = field(default_factory=dict)  # kind -> (runs,) bool
    terminated: np.ndarray = None  # (runs,) bool
    reasons: list[str] = field(default_factory=list)
    end_time: np.ndarray = None  # (runs,) s

    def summary(self) -> dict:
        """Aggregates over the runs (JSON-ready)."""
        settled = np.isfinite(self.settle_time)

        def mean(a):
            a = a[np.isfinite(a)]
            return float(a.mean()) if a.size else None

        return {
            "scenario": self.name,
            "n": self.n,
            "runs": self.runs,
            "duration_s": self.duration,
            "settled_runs": int(settled.sum()),
            "settle_time_median_s": float(np.median(self.settle_time[settled])) if settled.any() else None,
            "steady_formation_rms_m": mean(self.steady_formation_rms),
            "steady_formation_max_m": float(np.nanmax(self.steady_formation_max))
            if np.isfinite(self.steady_formation_max).any() else None,
            "interception_mean_m": mean(self.interception_mean),
            "min_distance_m": float(self.min_distance.min()),
            **{f"runs_with_{k}": int(v.sum()) for k, v in self.violations.items()},
            "terminated_runs": int(self.terminated.sum()),
            "termination_reasons": sorted({r for r in self.reasons if r}),
            "wall_s": self.wall_s,
        }


def run_scenario(scenario: str | Scenario, *, runs: int = 4, seed: int = 0, duration: float | None = None,
                 on_step=None, **env_kwargs) -> ScenarioResult:
    """Fly the expert on ``runs`` swarms of ``scenario`` (one :func:`~quadformation_env.harness.rollout.record`
    at every agent step) and score every run.

    Args:
        scenario: Registered name or ``Scenario``. runs: Swarms ``B``. seed: Swarm ``b`` gets
            ``seed + b``. duration: Episode length, s (default: :data:`DEFAULT_DURATIONS` or
            the scenario's). on_step: Called as ``on_step(t, t_end)`` after every agent step (s).
            **env_kwargs: More ``FormationSim`` keywords / scenario overrides.
    """
    with warnings.catch_warnings():  # pyramid_ambiguous warns on construction, by design
        warnings.simplefilter("ignore")
        sc = stress_scenario(scenario) if scenario in STRESS_VARIANTS else make_scenario(scenario)
        name = sc.name
        if duration is None:
            duration = DEFAULT_DURATIONS.get(name, sc.duration)
        rec = record(expert_spec(), sc, range(int(seed), int(seed) + int(runs)), float(duration), metric_dt=None,
                     on_step=on_step, **env_kwargs)
    sc = rec.scenario
    tol = SETTLE_FRACTION * float(np.min(sc.graph.distances))
    t, dt = rec.t, float(rec.t[1])
    post = np.arange(len(t)) >= 1  # the states after a step
    late = post & (t > 0.5 * rec.t_end + 1e-9)  # the second half (a run that ended before it: NaN)
    with np.errstate(invalid="ignore"):
        last_bad = np.where(post[:, None] & (rec.edge_max >= tol), t[:, None], 0.0).max(0)
    rms = np.sqrt(per_episode(rec.formation_rms**2, rows=late))
    e_max = per_episode(rec.edge_max, np.nanmax, rows=late)
    icpt_mean = per_episode(rec.interception, rows=late)
    terminated = rec.termination != "truncated"
    reasons = [str(r) if term else "" for r, term in zip(rec.termination, terminated, strict=True)]
    end_time = np.where(terminated, rec.end_time, float(duration))
    settle = np.where(terminated, np.nan, last_bad)
    settle[np.isfinite(settle) & (last_bad >= end_time - dt - 1e-9)] = np.nan  # still unsettled at the end
    wall, b = rec.wall_time, rec.formation_rms.shape[1]
    viol = rec.violated
    min_dist = rec.min_distance
    return ScenarioResult(name, sc.n, b, float(duration), wall, settle, rms, e_max, icpt_mean, min_dist, viol,
                          terminated, reasons, end_time)


def scenario_table(names: list[str] | None = None, *, runs: int = 4, seed: int = 0,
                   durations: dict[str, float] | None = None, progress=None, on_step=None) -> list[ScenarioResult]:
    """:func:`run_scenario` for each name (default: every registered scenario, in registry order).

    ``progress(result)`` is called after each scenario, ``on_step(name, t, t_end)`` after every
    agent step of each (s)."""
    from ..scenarios import SCENARIOS

    names = list(SCENARIOS) if names is None else list(names)
    unknown = sorted(set(names) - set(all_scenario_names()) - set(STRESS_VARIANTS))
    if unknown:
        raise KeyError(f"unknown scenario(s) {unknown}; registered: {all_scenario_names()}")
    durations = {**DEFAULT_DURATIONS, **(durations or {})}
    out = []
    for name in names:
        step = None if on_step is None else (lambda t, t_end, name=name: on_step(name, t, t_end))
        res = run_scenario(name, runs=runs, seed=seed, duration=durations.get(name), on_step=step)
        out.append(res)
        if progress is not None:
            progress(res)
    return out


def _fmt(x, digits=3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{digits}g}"


def format_markdown(results: list[ScenarioResult]) -> str:
    """The scenario table in markdown (one row per scenario)."""
    head = ("| scenario | N | runs x s | settle s (median; settled) | formation RMS / max m (2nd half) "
            "| interception m | min distance m | collision | connectivity | funnel | overturn | ended early |")
    lines = [head, "|" + "---|" * 12]
    for r in results:
        s = r.summary()
        settle = f"{_fmt(s['settle_time_median_s'])} ({s['settled_runs']}/{r.runs})" if s["settled_runs"] else (
            f"never (0/{r.runs})")
        ended = str(s["terminated_runs"])
        if s["termination_reasons"]:
            ended += " (" + ", ".join(s["termination_reasons"]) + ")"
        lines.append(
            f"| `{r.name}` | {r.n} | {r.runs} x {r.duration:g} | {settle} | {_fmt(s['steady_formation_rms_m'])} / "
            f"{_fmt(s['steady_formation_max_m'])} | {_fmt(s['interception_mean_m'])} | {_fmt(s['min_distance_m'])} | "
            + " | ".join(f"{s[f'runs_with_{k}']}" for k in CONSTRAINT_NAMES)
            + f" | {ended} |"
        )
    return "\n".join(lines)
