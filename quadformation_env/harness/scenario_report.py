"""The expert across the scenario library: where it holds and where it degrades.

:func:`run_scenario` flies :class:`~quadformation_env.ExpertPolicy` (wrench mode, 500 Hz) on
``runs`` swarms of one scenario at once (one batched ``vector_env``, swarm ``b`` seeded with
``seed + b``: its own noise, disturbance phase, plant draw and wind), and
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
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..control.policy import ExpertPolicy
from ..envs import vector_env
from ..scenarios import CONSTRAINT_NAMES, Scenario, all_scenario_names, make_scenario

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
    """Fly the expert on ``runs`` swarms of ``scenario`` (batched) and score every run.

    Args:
        scenario: Registered name or ``Scenario``. runs: Swarms ``B``. seed: Swarm ``b`` gets
            ``seed + b``. duration: Episode length, s (default: :data:`DEFAULT_DURATIONS` or
            the scenario's). on_step: Called as ``on_step(t, t_end)`` after every agent step (s).
            **env_kwargs: More ``vector_env`` keywords / scenario overrides.
    """
    with warnings.catch_warnings():  # pyramid_ambiguous warns on construction, by design
        warnings.simplefilter("ignore")
        sc = stress_scenario(scenario) if scenario in STRESS_VARIANTS else make_scenario(scenario)
        name = sc.name
        if duration is None:
            duration = DEFAULT_DURATIONS.get(name, sc.duration)
        venv = vector_env(int(runs), sc, duration=float(duration), **env_kwargs)
    core = venv.core
    b = core.num_swarms
    edges, d = core.edges, core.edge_d
    tol = SETTLE_FRACTION * float(d.min())
    leader = sc.leader
    t_half = 0.5 * core.max_steps * core.agent_dt
    obs, _ = venv.reset(seed=int(seed))
    policy = ExpertPolicy(venv)
    policy(obs)  # compile outside the timing (the call at t = 0 is repeated below)
    obs, _ = venv.reset(seed=int(seed))
    policy.reset()

    alive = np.ones(b, dtype=bool)
    last_bad = np.zeros(b)
    sq_sum, sq_cnt = np.zeros(b), np.zeros(b)
    e_max = np.full(b, np.nan)
    p0 = core.x[..., 0:3]
    min_dist = (np.linalg.norm(p0[:, :, None] - p0[:, None], axis=-1) + 1e9 * np.eye(sc.n)).min((-1, -2))
    icpt_sum, icpt_cnt = np.zeros(b), np.zeros(b)
    viol = {k: np.zeros(b, dtype=bool) for k in CONSTRAINT_NAMES}
    terminated = np.zeros(b, dtype=bool)
    reasons = [""] * b
    end_time = np.full(b, float(duration))
    t0 = time.perf_counter()
    t_end = core.max_steps * core.agent_dt
    for step in range(core.max_steps):
        obs, _, term, trunc, info = venv.step(policy(obs))
        t = info["time"]
        if on_step is not None:
            on_step((step + 1) * core.agent_dt, t_end)
        pos = core.x[..., 0:3]
        err = np.abs(np.linalg.norm(pos[:, edges[:, 0]] - pos[:, edges[:, 1]], axis=-1) - d)  # (B, E)
        bad = err.max(-1) >= tol
        last_bad[alive & bad] = t[alive & bad]
        late = alive & (t > t_half + 1e-9)
        sq_sum[late] += (err[late] ** 2).mean(-1)
        sq_cnt[late] += 1
        e_max[late] = np.fmax(e_max[late], err[late].max(-1))
        min_dist[alive] = np.minimum(min_dist[alive], info["margin_collision"][alive].min(-1)
                                     + sc.constraints.collision_distance)
        icpt = np.linalg.norm(pos[:, leader] - sc.target.position(t), axis=-1)
        icpt_sum[late] += icpt[late]
        icpt_cnt[late] += 1
        for k in CONSTRAINT_NAMES:
            viol[k] |= alive & (info[f"cost_{k}"] > 0).any(-1)
        ended = alive & (term | trunc)
        for i in np.flatnonzero(ended & term):
            terminated[i] = True
            reasons[i] = str(info["termination_reason"][i])
            end_time[i] = t[i]
        alive &= ~ended
        if not alive.any():
            break
    wall = time.perf_counter() - t0
    settle = np.where(terminated, np.nan, last_bad)
    settle[np.isfinite(settle) & (last_bad >= end_time - core.agent_dt - 1e-9)] = np.nan  # still unsettled at the end
    with np.errstate(invalid="ignore", divide="ignore"):
        rms = np.sqrt(sq_sum / sq_cnt)
        icpt_mean = icpt_sum / icpt_cnt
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
