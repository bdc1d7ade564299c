"""Evaluation harness: learned and analytic policies on the same seeds, under the same constraints.

>>> from quadformation_env.harness import rl_eval
>>> from quadformation_env.policies import expert_spec, hover_spec
>>> res = rl_eval.evaluate({"expert": expert_spec(), "hover": hover_spec()}, "paper",
...                        seeds=rl_eval.held_out_seeds(32), duration=20.0)   # doctest: +SKIP
>>> print(res.markdown())                                                     # doctest: +SKIP
>>> res.save("results/paper")       # results.md / .csv / .json, episodes.csv, figures  # doctest: +SKIP

How a policy is run
===================

Each policy (:class:`~quadformation_env.policies.PolicySpec`) gets its own batched
core of ``S = len(seeds)`` swarms in its own action mode; swarm ``b`` is reset from
``gymnasium.utils.seeding.np_random(seeds[b])``, exactly as ``parallel_env().reset(seed=s)``.
The sensor noise is counter-based per swarm (keyed at reset, advanced once per control
sample), so every policy sees the same initial state, plant draws, wind and noise
realisation on a given seed, whatever its action mode, agent step or batch. Every swarm runs
until its first termination or the time limit ``duration``; a swarm that has ended is held
at zero action and ignored. Nothing but the seeds is random, so the result is bitwise
reproducible (:meth:`EvalResult.to_dict` without timing is identical across runs).

Metrics (per episode; :data:`METRICS`)
======================================

Time series are sampled on one grid for every policy, ``t_k = k * metric_dt`` (default
:data:`METRIC_DT` = 20 ms, a multiple of every agent step), so a 2 ms wrench-mode policy and a
20 ms residual one are measured at the same instants; with a zero residual the residual mode
flies the expert's trajectory bitwise, and so the metrics are bitwise the expert's.
``e_ij = |p_i - p_j| - d_ij`` over the formation edges, from the true state.

* ``formation_mean_m`` / ``formation_ss_m``: the per-sample edge RMS of ``e_ij`` averaged over
  the whole episode / the last ``steady_window`` (10 s; the samples with
  ``t >= T - steady_window``, so in an episode of ``T <= 10 s`` the whole episode, and the
  tables and figures then name the window by what it is, :func:`steady_window_label`).
* ``formation_rms_m``: RMS of ``e_ij`` over the edges and the grid samples of the episode
  (dominated by the initial transient).
* ``interception_ss_m`` / ``interception_mean_m``: ``|p_leader - p_T|`` averaged over the same
  final window / the whole episode.
* ``settle_time_s``: :func:`quadformation_env.harness.evaluation.settle_time` of ``max |e_ij|`` on the grid.
* ``control_effort``: mean over control samples and agents of ``|a|^2``, ``a`` the *applied*
  action in action units (after the residual is added and clipped; the thrust channel is 0 at
  half ``f_max``, the paper vehicle's hover), from the core's per-sample record
  ``FormationSim.sample_effort``.
* ``torque_peak_Nm`` / ``torque_peak_after_1s_Nm``: largest commanded ``|tau_k|``.
* ``min_distance_m``, ``min_b3z``: minimum pair distance (all pairs) and ``cos(phi) cos(theta)``
  over every physics step (the env's margins, worst over each agent step) and the initial state.
* ``violated_<kind>`` for collision, connectivity, funnel, overturn: the episode flagged that
  constraint at least once; ``violated_any``; ``survived``: the episode reached the time
  limit; ``failed``: a violation or a termination before it; ``flies_task``: the episode
  reached the time limit without a collision or an overturn, with last-10-s formation and
  interception errors under :data:`TASK_FORMATION_M` and :data:`TASK_INTERCEPTION_M` (the bar a
  from-scratch learner is held to on ``paper``; funnel and connectivity violations allowed).
* ``episode_return``: the sum of the swarm-mean reward over the policy's own agent steps,
  under the scenario's :class:`~quadformation_env.scenarios.RewardWeights` (a per-second
  reward, so comparable across agent steps; the control term charges each policy's own
  action). ``end_time_s``: when the episode ended (the time limit, or a termination).
* Safety-layer interventions: for every info key that starts with ``safety`` (when the core
  reports one), ``<key>_rate`` (fraction of live agent-steps where it is non-zero) and
  ``<key>_mean``.

Steady-state and settle values are defined only for episodes that reach the time limit (NaN
otherwise; the summaries give ``n``). Summaries: mean, std, median, min, max of each metric and
a 95 % percentile-bootstrap interval of its mean
(:func:`~quadformation_env.harness.metrics.bootstrap_interval`, 10 000 resamples, seeded, so
deterministic): over the episodes, or for a pooled policy (:meth:`EvalResult.pooled`, one
training run per part) hierarchical, resampling the training runs and then the episodes within
each drawn run; clipped to the metric's range (:func:`metric_range`: errors and distances
``>= 0``, times within ``[0, T]``). For the booleans the rate with its 95 % Wilson interval.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import textwrap
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..envs.modes import RESIDUAL_MODES
from ..scenarios import CONSTRAINT_NAMES, make_scenario
from .config import SELECTION_SEEDS
from .metrics import EPS_T, bootstrap_interval, per_episode, settle_time, wilson_interval
from .policies import PolicySpec, expert_spec
from .rollout import METRIC_DT, record
from .runs import atomic_write, to_jsonable, training_record, write_json

__all__ = [
    "BOOL_METRICS",
    "FLOAT_METRICS",
    "METRIC_DT",
    "SELECTION_SEEDS",
    "STEADY_WINDOW",
    "EvalResult",
    "PolicyEval",
    "bars_figure",
    "evaluate",
    "held_out_seeds",
    "learning_curves_figure",
    "metric_range",
    "metric_title",
    "plot_bars",
    "plot_learning_curves",
    "plot_trajectories",
    "retune_interception_gain",
    "selection_key",
    "steady_window_label",
    "stored_selection_key",
    "training_reward",
    "trajectories_figure",
]

STEADY_WINDOW = 10.0
"""Length (s) of the final window of the steady-state metrics (the whole episode when that is
no longer; :func:`steady_window_label`)."""


def steady_window_label(steady_window: float = STEADY_WINDOW, duration: float | None = None) -> str:
    """The steady-state window by what it is: ``"last 10 s"``, or for an episode of ``T`` s no
    longer than the window (the metrics then average every sample) ``"last 8 s = whole episode"``."""
    w = float(steady_window)
    if duration is not None and math.isfinite(duration) and duration <= w + EPS_T:
        return f"last {float(duration):g} s = whole episode"
    return f"last {w:g} s"


def metric_range(name: str, duration: float | None = None) -> tuple[float, float]:
    """The range a metric's values (and so its interval) lie in: times within ``[0, duration]``,
    errors, distances, torques, effort ``>= 0``, rates within ``[0, 1]``, ``min_b3z`` within
    ``[-1, 1]``, returns unbounded."""
    inf = math.inf
    if name in ("settle_time_s", "end_time_s"):
        return 0.0, (inf if duration is None else float(duration))
    if name == "min_b3z":
        return -1.0, 1.0
    if name.endswith("_rate"):
        return 0.0, 1.0
    if name.endswith(("_m", "_Nm")) or name == "control_effort":
        return 0.0, inf
    return -inf, inf


FLOAT_METRICS = (
    "formation_mean_m", "formation_ss_m", "formation_rms_m", "interception_mean_m", "interception_ss_m",
    "settle_time_s", "control_effort", "torque_peak_Nm", "torque_peak_after_1s_Nm", "min_distance_m", "min_b3z",
    "episode_return", "end_time_s",
)
"""Per-episode real-valued metrics (module docstring)."""
BOOL_METRICS = tuple(f"violated_{k}" for k in CONSTRAINT_NAMES) + (
    "violated_any", "failed", "survived", "settled", "flies_task")
"""Per-episode boolean metrics; summarised as rates with Wilson intervals."""
TASK_FORMATION_M = 0.15
"""``flies_task``: the largest last-10-s formation error, m (the expert's is about 0.003 m on ``paper``)."""
TASK_INTERCEPTION_M = 1.0
"""``flies_task``: the largest last-10-s interception error, m (the expert's is about 0.08 m on ``paper``)."""


HELD_OUT_BASE = 100_000
"""First held-out seed: :func:`held_out_seeds` draws ``HELD_OUT_BASE, HELD_OUT_BASE + 1, ...``."""
RETUNE_GRID: tuple[float, ...] = (0.5, 0.6, 0.75, 1.0, 1.5, 2.0)
"""``k_T`` values (1/s) searched by :func:`retune_interception_gain` (the default is 0.5). The
steps below 1 are there because the constraint usually binds early: in ``combined_mismatch``
``k_T = 0.75`` already leaves the funnel on 3 of the 8 selection seeds and ``k_T = 1`` on all 8."""


def held_out_seeds(n: int, base: int = HELD_OUT_BASE) -> tuple[int, ...]:
    """``n`` reporting seeds, disjoint from :data:`SELECTION_SEEDS` and from training swarms' seeds."""
    if n < 1:
        raise ValueError(f"need at least one held-out seed, got {n}")
    return tuple(range(base, base + int(n)))


# ---------------------------------------------------------------------------------------------
# One policy
# ---------------------------------------------------------------------------------------------
@dataclass
class PolicyEval:
    """Per-episode results of one policy (arrays of length ``S``, seed order).

    ``series`` holds the grid time ``t (T,)`` and ``(T, S)`` arrays ``formation_rms`` and
    ``interception`` (NaN after an episode ended); ``example`` the first seed's positions
    ``(T, N, 3)`` and the target's ``(T, 3)`` (``None`` unless requested).
    """

    label: str
    spec: dict
    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    termination: list[str]
    extra: dict[str, np.ndarray] = field(default_factory=dict)  # safety-layer metrics, when present
    series: dict[str, np.ndarray] = field(default_factory=dict)
    example: dict[str, np.ndarray] | None = None
    wall_time: float = 0.0
    runs: np.ndarray | None = None  # (S,) int: the training run of each episode (pooled policies)
    duration: float | None = None  # s, the episodes' time limit (the range of the times' intervals)

    @property
    def episodes(self) -> int:
        return len(self.seeds)

    def summary(self) -> dict[str, Any]:
        """Aggregates: ``{metric: {mean, std, ci95, median, min, max, n}}``; ``ci95`` the 95 %
        percentile-bootstrap interval of the mean (over the episodes; for a pooled policy
        hierarchical, over its training runs and their episodes), clipped to :func:`metric_range`;
        rates with Wilson intervals over the episodes."""
        out: dict[str, Any] = {"episodes": self.episodes}
        for name in FLOAT_METRICS + tuple(sorted(self.extra)):
            x = np.asarray(self.metrics.get(name, self.extra.get(name)), dtype=np.float64)
            fin = x[np.isfinite(x)]
            if len(fin) == 0:
                out[name] = {"n": 0}
                continue
            lo, hi = bootstrap_interval(x, self.runs, bounds=metric_range(name, self.duration))
            out[name] = {"mean": float(fin.mean()), "std": float(fin.std(ddof=1)) if len(fin) > 1 else 0.0,
                         "ci95": [lo, hi], "median": float(np.median(fin)), "min": float(fin.min()),
                         "max": float(fin.max()), "n": len(fin)}
        for name in BOOL_METRICS:
            x = np.asarray(self.metrics[name], dtype=bool)
            k, n = int(x.sum()), len(x)
            out[name] = {"rate": k / n if n else math.nan, "count": k, "n": n, "ci95": list(wilson_interval(k, n))}
        reasons, counts = np.unique(np.asarray(self.termination, dtype=str), return_counts=True)
        out["termination"] = {str(r): int(c) for r, c in zip(reasons, counts, strict=True)}
        return out

    def per_episode(self) -> list[dict[str, Any]]:
        """One dict per episode (seed, termination and every metric)."""
        rows = []
        for b, s in enumerate(self.seeds):
            row: dict[str, Any] = {"policy": self.label, "seed": int(s), "termination": self.termination[b]}
            for name, arr in {**self.metrics, **self.extra}.items():
                v = arr[b]
                row[name] = bool(v) if arr.dtype == bool else float(v)
            rows.append(row)
        return rows


def run_policy(spec: PolicySpec, scenario="paper", seeds: Sequence[int] = SELECTION_SEEDS,
               duration: float | None = None, *, metric_dt: float = METRIC_DT,
               steady_window: float = STEADY_WINDOW, keep_example: bool = False, label: str | None = None,
               on_step: Callable[[float, float], None] | None = None, **scenario_overrides) -> PolicyEval:
    """Run one policy on ``seeds`` (:func:`~quadformation_env.harness.rollout.record`) and measure every
    episode (module docstring).

    ``on_step(t, t_end)`` is called after every agent step (simulated time reached, episode length, s)."""
    r = record(spec, scenario, seeds, duration, metric_dt=metric_dt, keep_example=keep_example, on_step=on_step,
               **scenario_overrides)
    seeds, t_grid, t_end, b = r.seeds, r.t, r.t_end, len(r.seeds)
    f_rms, e_max, icpt, reason = r.formation_rms, r.edge_max, r.interception, r.termination
    truncated = reason == "truncated"
    window = t_grid >= t_end - steady_window - EPS_T
    metrics: dict[str, np.ndarray] = {}
    metrics["formation_rms_m"] = np.sqrt(per_episode(f_rms**2, np.nanmean))
    metrics["formation_mean_m"] = per_episode(f_rms, np.nanmean)
    metrics["formation_ss_m"] = np.where(truncated, per_episode(f_rms, np.nanmean, window), np.nan)
    metrics["interception_ss_m"] = np.where(truncated, per_episode(icpt, np.nanmean, window), np.nan)
    metrics["interception_mean_m"] = per_episode(icpt, np.nanmean)
    settle = np.full(b, np.nan)
    for j in np.flatnonzero(truncated):
        st = settle_time(t_grid, e_max[:, j])
        settle[j] = np.nan if st is None else st
    metrics["settle_time_s"] = settle
    with np.errstate(invalid="ignore", divide="ignore"):
        metrics["control_effort"] = np.where(r.effort_count > 0, r.effort_sq / np.maximum(r.effort_count, 1), np.nan)
    metrics["torque_peak_Nm"] = r.torque_peak
    metrics["torque_peak_after_1s_Nm"] = np.where(r.torque_count_after_1s > 0, r.torque_peak_after_1s, np.nan)
    metrics["min_distance_m"] = r.min_distance
    metrics["min_b3z"] = r.min_b3z
    metrics["episode_return"] = r.episode_return
    metrics["end_time_s"] = r.end_time
    any_v = np.zeros(b, dtype=bool)
    for k in CONSTRAINT_NAMES:
        metrics[f"violated_{k}"] = r.violated[k]
        any_v |= r.violated[k]
    metrics["violated_any"] = any_v
    metrics["failed"] = any_v | ~truncated
    metrics["survived"] = truncated.copy()
    metrics["settled"] = np.isfinite(settle)
    with np.errstate(invalid="ignore"):  # NaN steady state (an early end) compares False
        metrics["flies_task"] = (truncated & ~r.violated["collision"] & ~r.violated["overturn"]
                                 & (metrics["formation_ss_m"] < TASK_FORMATION_M)
                                 & (metrics["interception_ss_m"] < TASK_INTERCEPTION_M))
    extra = {}
    for key, (nz, tot, cnt) in sorted(r.safety.items()):
        with np.errstate(invalid="ignore", divide="ignore"):
            extra[f"{key}_rate"] = nz / np.maximum(cnt, 1)
            extra[f"{key}_mean"] = tot / np.maximum(cnt, 1)
    return PolicyEval(
        label=label or spec.label, spec=spec.describe(), seeds=seeds, metrics=metrics,
        termination=[str(r) for r in reason], extra=extra,
        series={"t": t_grid, "formation_rms": f_rms, "interception": icpt}, example=r.example,
        wall_time=r.wall_time, duration=float(t_end),
    )


# ---------------------------------------------------------------------------------------------
# Several policies
# ---------------------------------------------------------------------------------------------
@dataclass
class EvalResult:
    """Results of :func:`evaluate`: one :class:`PolicyEval` per policy, in the order given."""

    scenario: str
    seeds: tuple[int, ...]
    duration: float
    metric_dt: float
    steady_window: float
    policies: dict[str, PolicyEval]
    settings: dict = field(default_factory=dict)

    def __getitem__(self, name: str) -> PolicyEval:
        return self.policies[name]

    def summary(self) -> dict[str, dict]:
        return {name: pe.summary() for name, pe in self.policies.items()}

    def pooled(self, names: Sequence[str], label: str) -> PolicyEval:
        """The episodes of several policies (e.g. one per training seed) as one policy, whose
        intervals of means are hierarchical bootstraps over the policies (training runs) and their
        episodes (:meth:`PolicyEval.summary`)."""
        parts = [self.policies[n] for n in names]
        cat = {k: np.concatenate([p.metrics[k] for p in parts]) for k in parts[0].metrics}
        extra = {k: np.concatenate([p.extra[k] for p in parts]) for k in parts[0].extra
                 if all(k in p.extra for p in parts)}
        runs = np.concatenate([np.full(p.episodes, i) for i, p in enumerate(parts)])
        return PolicyEval(label=label, spec={"pooled": list(names)}, seeds=sum((p.seeds for p in parts), ()),
                          metrics=cat, termination=sum((p.termination for p in parts), []), extra=extra,
                          wall_time=sum(p.wall_time for p in parts), runs=runs, duration=parts[0].duration)

    def to_dict(self, timing: bool = True, episodes: bool = True) -> dict:
        """Settings, per-policy spec and summary (and per-episode rows); JSON-friendly."""
        out = {
            "scenario": self.scenario, "seeds": list(self.seeds), "duration_s": self.duration,
            "metric_dt_s": self.metric_dt, "steady_window_s": self.steady_window,
            "steady_window_used_s": min(self.steady_window, self.duration), "settings": self.settings,
            "policies": {name: {"spec": pe.spec, "summary": pe.summary(),
                                **({"episodes": pe.per_episode()} if episodes else {})}
                         for name, pe in self.policies.items()},
        }
        if timing:
            out["wall_time_s"] = {name: pe.wall_time for name, pe in self.policies.items()}
        return to_jsonable(out)

    def markdown(self) -> str:
        """A markdown table: means with 95 % bootstrap intervals, rates with Wilson intervals."""
        text = markdown_table(self.summary(), self.steady_window, self.duration)
        trained = {name: training_record(pe.spec["model_dir"]) for name, pe in self.policies.items()
                   if pe.spec.get("model_dir")}
        if trained:
            text += ("\n\nTraining of the learned policies (their run folders' `config.json`, `selection.json` "
                     "and `timing.json`):\n\n")
            text += "| policy | learner | trained on | action mode | agent-steps | selected at | wall time (s) |\n"
            text += "|---|---|---|---|---|---|---|\n"
            for name, r in trained.items():
                learner = "residual PPO" if r["action_mode"] in RESIDUAL_MODES else r["algo"]
                cells = [learner, r["scenario"], r["action_mode"], _steps(r["agent_steps"]),
                         _steps(r["selected_at"]), _g(r["wall_s"])]
                text += f"| {name} | " + " | ".join("-" if c is None else str(c) for c in cells) + " |\n"
            text = text.rstrip("\n")
        head = (f"Scenario `{self.scenario}`, {len(self.seeds)} seeds ({self.seeds[0]}..{self.seeds[-1]}), "
                f"{self.duration:g} s episodes, metrics sampled every {self.metric_dt * 1e3:g} ms.\n\n")
        notes = "".join(f"\n- {n}" for n in self.settings.get("notes", ()))
        return head + text + ("\n\nNotes:" + notes if notes else "")

    def csv_rows(self) -> list[dict[str, Any]]:
        """One flat row per policy (``<metric>_mean``, ``_ci_lo``, ``_ci_hi``, ``_n``; rates likewise)."""
        rows = []
        for name, s in self.summary().items():
            row: dict[str, Any] = {"policy": name, "episodes": s["episodes"]}
            for key, v in s.items():
                if not isinstance(v, dict) or key == "termination":
                    continue
                if "rate" in v:
                    row.update({f"{key}_rate": v["rate"], f"{key}_ci_lo": v["ci95"][0], f"{key}_ci_hi": v["ci95"][1]})
                elif v.get("n", 0):
                    row.update({f"{key}_mean": v["mean"], f"{key}_ci_lo": v["ci95"][0], f"{key}_ci_hi": v["ci95"][1],
                                f"{key}_n": v["n"]})
            row["termination"] = "; ".join(f"{k}={c}" for k, c in s["termination"].items())
            rows.append(row)
        return rows

    def save(self, out_dir: str | os.PathLike, *, figures: bool = True, dpi: int = 120) -> dict[str, str]:
        """Write ``results.md``, ``results.csv``, ``episodes.csv``, ``results.json``, ``series.npz`` and
        (``figures``) ``bars.png`` and ``trajectories.png``, each atomically. Returns name -> path."""
        out_dir = os.fspath(out_dir)
        os.makedirs(out_dir, exist_ok=True)
        paths = {
            "markdown": _write_text(os.path.join(out_dir, "results.md"), self.markdown() + "\n"),
            "csv": _write_csv(os.path.join(out_dir, "results.csv"), self.csv_rows()),
            "episodes": _write_csv(os.path.join(out_dir, "episodes.csv"),
                                   [r for pe in self.policies.values() for r in pe.per_episode()]),
            "json": write_json(self.to_dict(), os.path.join(out_dir, "results.json")),
        }
        arrays = {}
        for name, pe in self.policies.items():
            for k, v in pe.series.items():
                arrays[f"{name}/{k}"] = v
            for k, v in (pe.example or {}).items():
                arrays[f"{name}/example_{k}"] = v
        if arrays:
            paths["series"] = atomic_write(os.path.join(out_dir, "series.npz"),
                                           lambda fh: np.savez_compressed(fh, **arrays), binary=True)
        if figures:
            paths["bars"] = plot_bars(self, os.path.join(out_dir, "bars.png"), dpi=dpi)
            if any(pe.example is not None for pe in self.policies.values()):
                paths["trajectories"] = plot_trajectories(self, os.path.join(out_dir, "trajectories.png"), dpi=dpi)
        return paths


def common_metric_dt(specs) -> float:
    """The metric grid for ``specs``: :data:`METRIC_DT`, or the coarsest agent step among them
    when that is coarser (every agent step must divide it).

    Raises:
        ValueError: an agent step does not divide the coarsest one.
    """
    steps = [float(s.agent_dt) for s in specs if getattr(s, "agent_dt", None)]
    dt = max([METRIC_DT, *steps])
    for h in [METRIC_DT, *steps]:
        r = dt / h
        if abs(r - round(r)) > 1e-9 * r:
            raise ValueError(f"agent steps {sorted(set(steps))} s and the {METRIC_DT} s metric grid have no common "
                             f"grid at {dt} s; evaluate these policies separately")
    return dt


def policy_dict(policies) -> dict[str, PolicySpec]:
    """``policies`` (a dict name -> spec, or specs named by their labels) as a non-empty dict;
    ``ValueError`` for two specs with one label or none at all."""
    if not isinstance(policies, Mapping):
        specs = list(policies)
        policies = {s.label: s for s in specs}
        if len(policies) != len(specs):
            raise ValueError("policy labels must be distinct; pass a dict name -> spec")
    if not policies:
        raise ValueError("no policies to evaluate")
    return dict(policies)


def evaluate(policies: Mapping[str, PolicySpec] | Sequence[PolicySpec], scenario="paper",
             seeds: Sequence[int] = SELECTION_SEEDS, duration: float | None = None, *,
             metric_dt: float | None = None,
             steady_window: float = STEADY_WINDOW, keep_example: bool = True,
             progress: Callable[[str, PolicyEval], None] | None = None,
             on_step: Callable[[str, float, float], None] | None = None, **scenario_overrides) -> EvalResult:
    """Run every policy on the same ``seeds`` and measure it (module docstring).

    Args:
        policies: ``{name: PolicySpec}`` (or a sequence; names are the specs' labels).
        scenario: Registered name or ``Scenario``. seeds: One episode per seed.
        duration: Episode length, s (default: the scenario's).
        metric_dt: Grid of the time-series metrics, s; a multiple of every policy's agent step
            (default :func:`common_metric_dt`: 20 ms, or the coarsest agent step).
        steady_window: Final window of the steady-state metrics, s.
        keep_example: Keep the first seed's trajectory (for :func:`plot_trajectories`).
        progress: Called as ``progress(name, policy_eval)`` after each policy.
        on_step: Called as ``on_step(name, t, t_end)`` after every agent step of each policy (s).
        **scenario_overrides: Scenario fields for every policy's env.
    """
    policies = policy_dict(policies)
    if metric_dt is None:
        metric_dt = common_metric_dt(policies.values())
    seeds = tuple(int(s) for s in seeds)
    sc = make_scenario(scenario, **({"duration": float(duration)} if duration is not None else {}),
                       **scenario_overrides)
    out = {}
    for name, spec in policies.items():
        step = None if on_step is None else (lambda t, t_end, name=name: on_step(name, t, t_end))
        pe = run_policy(spec, scenario, seeds, duration, metric_dt=metric_dt, steady_window=steady_window,
                        keep_example=keep_example, label=name, on_step=step, **scenario_overrides)
        out[name] = pe
        if progress is not None:
            progress(name, pe)
    settings = {"scenario_overrides": {k: repr(v) for k, v in scenario_overrides.items()}}
    return EvalResult(scenario=sc.name, seeds=seeds, duration=float(sc.duration), metric_dt=float(metric_dt),
                      steady_window=float(steady_window), policies=out, settings=settings)


def selection_key(pe: PolicyEval) -> tuple[float, int, int, float]:
    """Checkpoint selection, lexicographic (smaller is better): minus the mean survival time
    (``end_time_s``), then minus the number of episodes that fly the task (``flies_task``), then
    the number of failed episodes (any violation or an early termination), then minus the mean
    ``episode_return`` under the scenario's reward. Failing policies are ranked by how long they
    fly, so a run in which every checkpoint fails still keeps its best one. Flying the task comes
    before the violation count because the return alone does not resolve the formation error a
    from-scratch learner is judged on: between two evaluations along one run it swings by an order
    of magnitude at nearly the same return. A policy built on the expert (the residual) stays far
    inside the task's thresholds, so for it the ranking is the violation count, then return."""
    return (-float(np.mean(pe.metrics["end_time_s"])), -int(np.sum(pe.metrics["flies_task"])),
            int(np.sum(pe.metrics["failed"])), -float(np.mean(pe.metrics["episode_return"])))


SELECTION_KEY_LEN = 4
"""Length of :func:`selection_key`'s tuple."""


def stored_selection_key(key) -> tuple | None:
    """A selection key read back from a run folder, or None when there is none or it was written
    under a key of another length (another ranking, not comparable): the next evaluation of a
    resumed run then replaces ``best/``."""
    return tuple(key) if key is not None and len(key) == SELECTION_KEY_LEN else None


@dataclass
class RetuneResult:
    """Outcome of :func:`retune_interception_gain`."""

    k_T: float
    gains: Any
    default_k_T: float
    table: list[dict]

    def to_dict(self) -> dict:
        return to_jsonable({"k_T": self.k_T, "default_k_T": self.default_k_T, "table": self.table,
                            "rule": "min mean interception_mean_m (whole episode) over the selection seeds subject to "
                                    "failed episodes <= the default gains'; ties to the smaller k_T"})


def retune_interception_gain(scenario="paper", seeds: Sequence[int] = SELECTION_SEEDS,
                             duration: float | None = None, grid: Sequence[float] = RETUNE_GRID, base_gains=None,
                             on_step: Callable[[str, float, float], None] | None = None,
                             **scenario_overrides) -> RetuneResult:
    """Grid search of the expert's leader interception gain ``k_T`` on the selection seeds.

    Every ``k_T`` in ``grid`` (and the default's) flies the seeds; the choice minimises the
    whole-episode mean interception error (``interception_mean_m``) among the values with no
    more failed episodes (any violation or early termination) than the default gains. Other
    gains stay the scenario's.
    ``on_step`` as in :func:`evaluate` (one policy per ``k_T``, named ``k_T=<value>``).
    """
    from ..control.hosted import scenario_gains

    base = scenario_gains(make_scenario(scenario)) if base_gains is None else base_gains
    values = sorted({float(k) for k in grid} | {float(base.k_T)})
    specs = {f"k_T={k:g}": expert_spec(dataclasses.replace(base, k_T=k)) for k in values}
    res = evaluate(specs, scenario, seeds, duration, keep_example=False, on_step=on_step, **scenario_overrides)
    rows = {}
    for k in values:
        m = res[f"k_T={k:g}"].metrics
        rows[k] = {"k_T": k, "failed": int(np.sum(m["failed"])),
                   **{name: float(np.mean(m[name])) for name in ("interception_mean_m", "interception_ss_m",
                                                                 "formation_ss_m")}}
    allowed = [k for k in values if rows[k]["failed"] <= rows[float(base.k_T)]["failed"]]
    best = min(allowed, key=lambda k: (rows[k]["interception_mean_m"], k))
    table = [{**rows[k], "chosen": k == best} for k in values]
    return RetuneResult(k_T=best, gains=dataclasses.replace(base, k_T=best), default_k_T=float(base.k_T), table=table)


# ---------------------------------------------------------------------------------------------
# Output helpers
# ---------------------------------------------------------------------------------------------
MAIN_COLUMNS = (
    ("survived", "reached the time limit"),
    ("violated_any", "any violation"),
    ("interception_mean_m", "interception, whole episode (m)"),
    ("interception_ss_m", "interception, last 10 s (m)"),
    ("formation_mean_m", "formation, whole episode (m)"),
    ("formation_ss_m", "formation, last 10 s (m)"),
    ("settle_time_s", "settle (s)"),
    ("control_effort", "control effort (action units²)"),
    ("episode_return", "return"),
)
"""The columns of the main table (:func:`markdown_table`); every metric is in the CSV and JSON."""
VIOLATION_COLUMNS = tuple((f"violated_{k}", k) for k in CONSTRAINT_NAMES)
"""The columns of the violations table (episodes with at least one step of each cost)."""


def _steps(x) -> str | None:
    return None if x is None else f"{float(x):.3g}"


def _g(x: float) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.3g}"


def _cell(key: str, v: dict) -> str:
    if "rate" in v:
        return f"{v['count']}/{v['n']}" + ("" if v["count"] in (0, v["n"]) or v["n"] < 2 else
                                           f" [{_g(v['ci95'][0])}, {_g(v['ci95'][1])}]")
    if not v.get("n"):
        return "-"
    if v["n"] < 2 or v["ci95"][0] == v["ci95"][1]:
        return _g(v["mean"])
    return f"{_g(v['mean'])} [{_g(v['ci95'][0])}, {_g(v['ci95'][1])}]"


def _table(summary: Mapping[str, dict], cols, with_terminations: bool = False) -> list[str]:
    head = "| policy | " + " | ".join(t for _, t in cols) + (" | terminations |" if with_terminations else " |")
    lines = [head, "|" + "---|" * (len(cols) + 1 + with_terminations)]
    for name, s in summary.items():
        cells = [_cell(k, s[k]) if k in s else "-" for k, _ in cols]
        term = ", ".join(f"{k} {c}" for k, c in s["termination"].items())
        lines.append(f"| {name} | " + " | ".join(cells) + (f" | {term} |" if with_terminations else " |"))
    return lines


def markdown_table(summary: Mapping[str, dict], steady_window: float = STEADY_WINDOW,
                   duration: float | None = None) -> str:
    """The main table of :meth:`EvalResult.markdown` (:data:`MAIN_COLUMNS`) and a smaller one of
    violations by kind and terminations, from a ``summary()`` dict. The steady-state columns are
    named by their window (:func:`steady_window_label` of ``steady_window`` and the episode
    length ``duration``)."""
    window = steady_window_label(steady_window, duration)
    cols = [(k, t.replace("last 10 s", window)) for k, t in MAIN_COLUMNS]
    lines = _table(summary, cols)
    lines += ["", "Episodes with a violation, by kind:", ""]
    lines += _table(summary, VIOLATION_COLUMNS, with_terminations=True)
    lines.append("")
    lines.append("Means with 95 % percentile-bootstrap intervals [lo, hi] of the mean (10 000 resamples, seeded): "
                 "over the episodes; a pooled row hierarchical, resampling its training runs and then the episodes "
                 "within each drawn run; clipped to the quantity's range (errors >= 0, times within the episode). "
                 f"The {window} values and the "
                 "settle time over the episodes that reached the time limit. Counts: episodes / total [95 % Wilson "
                 "interval]. Errors: interception |p_leader - p_T|, formation the RMS over the edges of "
                 "||p_i - p_j| - d_ij|. Return: the episode's reward under the scenario's RewardWeights (per "
                 "second, so comparable across agent steps). Every metric, with its interval, is in results.csv "
                 "and results.json.")
    return "\n".join(lines)


def _write_text(path: str, text: str) -> str:
    return atomic_write(path, lambda fh: fh.write(text))


def _write_csv(path: str, rows: list[dict]) -> str:
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()})
    return _write_text(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# Figures (matplotlib, imported lazily)
# ---------------------------------------------------------------------------------------------
def _figure(figsize):
    from .plotting import _figure as fig

    return fig(figsize)


def _save(fig, path: str, dpi: int) -> str:
    return atomic_write(path, lambda fh: fig.savefig(fh, dpi=dpi, format="png"), binary=True)


BAR_METRICS = ("interception_ss_m", "formation_ss_m", "formation_rms_m", "violated_any")

METRIC_TITLES: dict[str, tuple[str, str]] = {
    "formation_rms_m": ("formation error, RMS over the episode", "RMS of e_ij [m]"),
    "formation_ss_m": ("formation error, RMS over the {w}", "RMS of e_ij [m]"),
    "interception_ss_m": ("leader interception error, mean over the {w}", "|p_leader - p_T| [m]"),
    "interception_mean_m": ("leader interception error, episode mean", "|p_leader - p_T| [m]"),
    "settle_time_s": ("settle time (all |e_ij| < 0.05 m for good)", "settle time [s]"),
    "control_effort": ("control effort", "mean |a|\u00b2 [action units\u00b2]"),
    "torque_peak_Nm": ("peak commanded |torque|", "max |\u03c4_k| [N m]"),
    "torque_peak_after_1s_Nm": ("peak commanded |torque| after 1 s", "max |\u03c4_k| [N m]"),
    "min_distance_m": ("minimum inter-vehicle distance", "min |p_i - p_j| [m]"),
    "min_b3z": ("minimum tilt cosine", "min cos \u03c6 cos \u03b8 [-]"),
    "episode_return": ("episode return", "return [-]"),
    "reward_integral": ("reward integrated over time", "sum of r dt [s]"),
    "end_time_s": ("episode end time", "end time [s]"),
    "violated_any": ("episodes with any constraint violation", "fraction of episodes"),
    "failed": ("failed episodes (violation or early end)", "fraction of episodes"),
    "settled": ("settled episodes", "fraction of episodes"),
    "flies_task": ("episodes that fly the task (from-scratch bar)", "fraction of episodes"),
    **{f"violated_{k}": (f"episodes with a {k} violation", "fraction of episodes") for k in CONSTRAINT_NAMES},
}
"""Figure title and y-axis label of each metric key; :func:`metric_title` also reads other keys."""
_UNIT_SUFFIXES = (("_Nm", "N m"), ("_mps", "m/s"), ("_m", "m"), ("_s", "s"))


def metric_title(key: str, steady_window: float = STEADY_WINDOW, duration: float | None = None) -> tuple[str, str]:
    """``(title, y label)`` of a metric key for figures: :data:`METRIC_TITLES` (the steady-state
    window named by :func:`steady_window_label` of ``steady_window`` and the episode length
    ``duration``), or for another key its words (underscores to spaces) with the unit its suffix
    names (``_m``, ``_s``, ``_Nm``, ``_mps``); ``violated_*`` keys are fractions of episodes,
    ``*_rate`` keys fractions."""
    if key in METRIC_TITLES:
        title, ylabel = METRIC_TITLES[key]
        return title.format(w=steady_window_label(steady_window, duration)), ylabel
    for suffix, unit in _UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            words = key[: -len(suffix)].replace("_", " ")
            return words, f"{words} [{unit}]"
    if key.startswith("violated_"):
        return f"episodes with a {key[9:].replace('_', ' ')} violation", "fraction of episodes"
    words = key.replace("_", " ")
    return words, ("fraction" if key.endswith("_rate") else f"{words} [-]")


def plot_bars(result: EvalResult, path: str, metrics: Sequence[str] = BAR_METRICS, dpi: int = 120) -> str:
    """Write :func:`bars_figure` as a PNG; returns the path."""
    return _save(bars_figure(result, metrics), path, dpi)


def _log_panel(key: str, vals: Sequence[float]) -> bool:
    """An error or a distance (a metric ``>= 0`` in metres, not a rate) whose means are all positive:
    drawn on a log axis, so that a policy's 3 mm shows beside another's 3 m."""
    fin = [v for v in vals if math.isfinite(v)]
    return key.endswith("_m") and metric_range(key)[0] == 0.0 and bool(fin) and min(fin) > 0.0


def bars_figure(result: EvalResult, metrics: Sequence[str] = BAR_METRICS):
    """One panel per metric (titles and units from :func:`metric_title`), one bar per policy with
    its 95 % interval (percentile bootstrap for means, Wilson for rates). Errors and distances
    (``*_m``) on a log axis (each panel its own scale: the bars start a decade below the smallest
    value or interval end of the panel), rates on a linear axis from 0 to 1; the legend sits
    under the panels, outside every axes."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    summ = result.summary()
    names = list(summ)
    fig = _figure((3.4 * len(metrics), 4.3))
    for j, key in enumerate(metrics):
        ax = fig.add_subplot(1, len(metrics), j + 1)
        vals, lo, hi, rate = [], [], [], False
        for nme in names:
            v = summ[nme].get(key, {})
            rate = rate or "rate" in v
            m = v.get("rate", v.get("mean", math.nan))
            ci = v.get("ci95", [math.nan, math.nan])
            vals.append(m)
            lo.append(ci[0] if math.isfinite(m) and math.isfinite(ci[0]) else m)
            hi.append(ci[1] if math.isfinite(m) and math.isfinite(ci[1]) else m)
        x = np.arange(len(names))
        colours = [f"C{k % 10}" for k in range(len(names))]
        log = not rate and _log_panel(key, vals)
        if log:
            low = min(v for v in [*vals, *lo] if math.isfinite(v) and v > 0.0)
            bottom = 10.0 ** (math.floor(math.log10(low) - 1e-9) - 1)  # a decade below the smallest
            top = max(v for v in [*vals, *hi] if math.isfinite(v))
            ax.set_yscale("log")
            ax.set_ylim(bottom, 10.0 ** (math.log10(top) + max(0.15, 0.06 * math.log10(top / bottom))))
        else:
            bottom = 0.0
        heights = [v - bottom if math.isfinite(v) else 0.0 for v in vals]
        ax.bar(x, heights, bottom=bottom, color=colours, width=0.7, zorder=2)
        ok = [k for k, v in enumerate(vals) if math.isfinite(v)]
        if ok:
            err_lo = [max(0.0, vals[k] - max(lo[k], bottom)) for k in ok]
            err_hi = [max(0.0, hi[k] - vals[k]) for k in ok]
            ax.errorbar(x[ok], [vals[k] for k in ok], yerr=[err_lo, err_hi], fmt="none", ecolor="k", elinewidth=1.0,
                        capsize=3, zorder=3)
        for k, v in enumerate(vals):
            if not math.isfinite(v):
                ax.text(x[k], bottom if log else 0.0, " n/a", rotation=90, ha="center", va="bottom", fontsize=8,
                        color="0.4")
        ax.set_xticks(x, names, rotation=45, ha="right", fontsize=8)
        title, ylabel = metric_title(key, result.steady_window, result.duration)
        ax.set_title(textwrap.fill(title + (" (log scale)" if log else ""), 34), fontsize=9)
        ax.set_xlabel("policy", fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        if not log:  # from 0 (rates: 0 to 1), and below 0 where a value or interval is negative
            top = max([1.0 if rate else 0.0, *[v for v in hi if math.isfinite(v)]])
            low = min([0.0, *[v for v in lo if math.isfinite(v)]])
            pad = 0.05 * ((top - low) or 1.0)
            ax.set_ylim(low - pad if low < 0 else 0.0, top + pad)
        ax.grid(axis="y", alpha=0.3, which="both" if log else "major", zorder=0)
    fig.legend(handles=[Patch(color="0.6", label="mean, or rate of episodes"),
                        Line2D([], [], color="k", marker="_", ms=9, ls="-",
                               label="95 % interval (percentile bootstrap of the mean; Wilson for rates)")],
               fontsize=8, loc="outside lower center", ncols=2)
    fig.suptitle(f"{result.scenario}: {len(result.seeds)} held-out seeds per policy; bars: mean or rate, "
                 "whiskers: 95 % interval; errors on log axes; n/a: no episode reached the end", fontsize=10)
    return fig


def plot_trajectories(result: EvalResult, path: str, dpi: int = 120) -> str:
    """Write :func:`trajectories_figure` as a PNG; returns the path."""
    return _save(trajectories_figure(result), path, dpi)


def trajectories_figure(result: EvalResult):
    """First seed per policy: interception and formation error over time, and the leader's path
    (top view, equal scale, start and end marked); one legend for the three panels."""
    from matplotlib.lines import Line2D

    fig = _figure((14.0, 4.2))
    ax1, ax2, ax3 = (fig.add_subplot(1, 3, k + 1) for k in range(3))
    handles = []
    for j, (name, pe) in enumerate(result.policies.items()):
        if pe.example is None:
            continue
        col = f"C{j % 10}"
        t = pe.series["t"]
        ax1.plot(t, pe.series["interception"][:, 0], color=col, lw=1.0)
        ax2.plot(t, pe.series["formation_rms"][:, 0], color=col, lw=1.0)
        p = pe.example["positions"][:, int(pe.example["leader"])]
        p = p[np.all(np.isfinite(p), axis=1)]
        ax3.plot(p[:, 0], p[:, 1], color=col, lw=1.0)
        if len(p):
            ax3.plot(p[0, 0], p[0, 1], ls="none", marker="o", ms=6, color=col, mec="k", mew=0.5)
            ax3.plot(p[-1, 0], p[-1, 1], ls="none", marker="s", ms=6, color=col, mec="k", mew=0.5)
        handles.append(Line2D([], [], color=col, lw=1.0, label=name))
        if len(handles) == 1:
            tg = pe.example["target"]
            ax3.plot(tg[:, 0], tg[:, 1], color="k", ls="--", lw=1.0)
    handles += [Line2D([], [], color="k", ls="--", lw=1.0, label="target path"),
                Line2D([], [], ls="none", marker="o", ms=6, color="0.7", mec="k", mew=0.5, label="leader at t = 0"),
                Line2D([], [], ls="none", marker="s", ms=6, color="0.7", mec="k", mew=0.5,
                       label="leader at the episode's end")]
    ax1.set(xlabel="t [s]", ylabel="|p_leader - p_T| [m]", yscale="log", title="leader interception error")
    ax2.set(xlabel="t [s]", ylabel="RMS over the edges of e_ij [m]", yscale="log", title="formation error")
    ax3.set(xlabel="x (east) [m]", ylabel="y (north) [m]", title="leader path, top view")
    ax3.set_aspect("equal", adjustable="datalim")
    for ax in (ax1, ax2, ax3):
        ax.grid(alpha=0.3, which="both" if ax is not ax3 else "major")
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    fig.suptitle(f"{result.scenario}, first held-out seed ({result.seeds[0]}) of every policy", fontsize=10)
    return fig


def _read_progress(run_dir: str) -> dict[str, np.ndarray]:
    path = os.path.join(run_dir, "progress.csv")
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    cols: dict[str, np.ndarray] = {}
    for key in rows[0] if rows else []:
        vals = []
        for r in rows:
            try:
                vals.append(float(r[key]))
            except (TypeError, ValueError):
                vals.append(math.nan)
        cols[key] = np.array(vals)
    return cols


def _read_evaluations(run_dir: str) -> dict[str, np.ndarray] | None:
    """``evaluations.json`` of a run as columns ``time/total_timesteps`` and ``eval/<metric>``."""
    path = os.path.join(run_dir, "evaluations.json")
    if not os.path.isfile(path):
        return None
    with open(path) as fh:
        rows = json.load(fh)
    cols = {"time/total_timesteps": np.array([float(r["timesteps"]) for r in rows])}
    for key in rows[0] if rows else []:
        if key not in ("timesteps", "selection_key"):
            cols[f"eval/{key}"] = np.array([math.nan if r.get(key) is None else float(r[key]) for r in rows])
    return cols


LEARNING_KEYS = ("rollout/ep_rew_mean", "eval/interception_ss_m", "eval/formation_ss_m", "eval/failed_episodes")
_LEARNING_TITLES = {"rollout/ep_rew_mean": ("training episode return (SB3 rollout mean)", "return [-]"),
                    "eval/failed_episodes": ("selection seeds: failed episodes", "failed episodes")}


def _learning_title(key: str) -> tuple[str, str]:
    if key in _LEARNING_TITLES:
        return _LEARNING_TITLES[key]
    if key.startswith("eval/"):
        title, unit = metric_title(key[5:])
        return f"selection seeds: {title}", unit
    return metric_title(key.replace("/", "_"))


RETURN_KEYS = ("rollout/ep_rew_mean",)
"""Learning-curve keys that are training returns: each run's under its own training reward, so
:func:`learning_curves_figure` draws one panel per training reward."""
_STYLES = (("-", "o"), ("--", "s"), ("-.", "^"), (":", "D"), ((0, (5, 1, 1, 1)), "v"), ((0, (3, 1)), "P"),
           ((0, (1, 1)), "X"))


def _read_config(run_dir: str) -> dict | None:
    path = os.path.join(run_dir, "config.json")
    try:
        with open(path) as fh:
            cfg = json.load(fh)
    except (OSError, ValueError):
        return None
    return cfg if isinstance(cfg, dict) else None


def training_reward(config: Mapping | None) -> str:
    """The reward a run was trained on, from its ``config.json`` (``scenario``, ``reward``,
    ``reward_target``): ``"paper RewardWeights"`` or ``"paper RewardWeights, target=1.2
    target_share=0"``; ``"reward unknown (no config.json)"`` without one."""
    if config is None:
        return "reward unknown (no config.json)"
    changes = [str(c) for c in config.get("reward") or ()]
    if config.get("reward_target") is not None:
        changes.append(f"target={float(config['reward_target']):g}")
    return f"{config.get('scenario', '?')} RewardWeights" + (f", {' '.join(changes)}" if changes else "")


def _episodes_per_evaluation(evals: dict | None, config: Mapping | None) -> float | None:
    """Episodes of a run's selection evaluations: ``evaluations.json``'s ``episodes``, or its config's seeds."""
    if evals is not None and "eval/episodes" in evals and np.isfinite(evals["eval/episodes"]).any():
        return float(np.nanmax(evals["eval/episodes"]))
    if config is not None and config.get("eval_seeds"):
        return float(len(config["eval_seeds"]))
    return None


def _band_kind(key: str) -> str:
    if key.endswith("_m"):
        return "log"  # errors: positive, spanning metres to millimetres
    if key.endswith("_episodes"):
        return "count"  # a count of episodes of each evaluation: within [0, episodes]
    return "linear"


_BAND_TEXT = {"log": "line: geometric mean, band: \u00d7/\u00f7 geometric std over the runs",
              "count": "line: mean, band: mean \u00b1 std over the runs, clipped to [0, episodes]",
              "linear": "line: mean, band: mean \u00b1 std over the runs"}


def _curve_band(kind: str, ys: np.ndarray, episodes: float | None):
    """Line and band ``(m, lo, hi)`` over the runs (rows of ``ys``) for a panel of ``kind``."""
    if kind == "log":
        with np.errstate(divide="ignore", invalid="ignore"):
            ly = np.where(ys > 0.0, np.log(np.where(ys > 0.0, ys, 1.0)), np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a grid point where no run is positive
            mu, sd = np.nanmean(ly, axis=0), np.nanstd(ly, axis=0)
        return np.exp(mu), np.exp(mu - sd), np.exp(mu + sd)
    m, sd = ys.mean(0), ys.std(0)
    if kind == "count":
        top = math.inf if episodes is None else episodes
        return np.clip(m, 0.0, top), np.clip(m - sd, 0.0, top), np.clip(m + sd, 0.0, top)
    return m, m - sd, m + sd


def plot_learning_curves(run_dirs: Mapping[str, Sequence[str]] | Sequence[str], path: str,
                         keys: Sequence[str] = LEARNING_KEYS, dpi: int = 120, points: int = 100) -> str:
    """Write :func:`learning_curves_figure` as a PNG; returns the path."""
    return _save(learning_curves_figure(run_dirs, keys, points), path, dpi)


def learning_curves_figure(run_dirs: Mapping[str, Sequence[str]] | Sequence[str],
                           keys: Sequence[str] = LEARNING_KEYS, points: int = 100):
    """Learning curves of several training runs, each group (``{label: [run_dir, ...]}``; a list
    is one group) on a common ``time/total_timesteps`` grid (linear interpolation, within the
    range all its runs cover). Keys from ``progress.csv``; the ``eval/`` keys from
    ``evaluations.json`` when the runs have one (exact evaluation steps).

    * Errors (keys in metres) on a log axis: the geometric mean over the runs and a band
      ``x/÷`` their geometric std (always positive).
    * Counts of episodes (``*_episodes``): mean and mean +- std over the runs, clipped to
      ``[0, episodes]`` (the evaluation's episodes, from ``evaluations.json`` or ``config.json``).
    * Training returns (:data:`RETURN_KEYS`): one panel per training reward (the runs'
      ``config.json``, :func:`training_reward`), named in its title, so that returns under
      different rewards never share an axis.
    * Every group has its own colour, line style and markers (staggered between the groups),
      drawn over semi-transparent bands, so that coinciding curves stay visible; one legend
      under the panels, outside the axes.
    """
    from matplotlib.lines import Line2D

    if isinstance(run_dirs, Mapping):
        groups = {k: list(v) for k, v in run_dirs.items()}
    else:
        groups = {"runs": list(run_dirs)}
    runs = {d: {"progress": _read_progress(d), "evals": _read_evaluations(d), "config": _read_config(d)}
            for dirs in groups.values() for d in dirs}
    rewards: list[str] = []
    for d in runs:
        r = training_reward(runs[d]["config"])
        if r not in rewards:
            rewards.append(r)
    panels: list[tuple[str, str | None]] = []  # (key, training reward of a return panel)
    for key in keys:
        panels += [(key, r) for r in rewards] if key in RETURN_KEYS else [(key, None)]
    fig = _figure((4.3 * len(panels), 4.1))
    axes = [fig.add_subplot(1, len(panels), j + 1) for j in range(len(panels))]
    step = max(1, points // 8)
    handles = []
    panel_episodes: dict[int, float] = {}  # panel -> episodes per evaluation (count panels)
    for g, (label, dirs) in enumerate(groups.items()):
        col = f"C{g % 10}"
        ls, marker = _STYLES[g % len(_STYLES)]
        style = dict(color=col, ls=ls, marker=marker, ms=5, mec="k", mew=0.4, lw=1.6, alpha=0.95)
        handles.append(Line2D([], [], **style, label=f"{label} ({len(dirs)} runs)"))
        for p, (ax, (key, reward)) in enumerate(zip(axes, panels, strict=True)):
            curves, episodes = [], []
            for d in dirs:
                if reward is not None and training_reward(runs[d]["config"]) != reward:
                    continue
                ev = runs[d]["evals"]
                # eval/ keys from evaluations.json: the exact step of each evaluation (progress.csv logs it
                # with the next rollout's row), including the final one.
                src = ev if key.startswith("eval/") and ev is not None else runs[d]["progress"]
                if key not in src or "time/total_timesteps" not in src:
                    continue
                x, y = src["time/total_timesteps"], src[key]
                ok = np.isfinite(x) & np.isfinite(y)
                if ok.sum() >= 1:
                    curves.append((x[ok], y[ok]))
                    episodes.append(_episodes_per_evaluation(ev, runs[d]["config"]))
            if not curves:
                continue
            lo = max(c[0][0] for c in curves)
            hi = min(c[0][-1] for c in curves)
            grid = np.linspace(lo, hi, points) if hi > lo else np.array([lo])
            ys = np.stack([np.interp(grid, cx, cy) for cx, cy in curves])
            kind = _band_kind(key)
            known = [e for e in episodes if e is not None]
            m, b_lo, b_hi = _curve_band(kind, ys, max(known) if known else None)
            ax.fill_between(grid, b_lo, b_hi, color=col, alpha=0.15, lw=0, zorder=1 + 0.01 * g)
            offset = (g * step) // max(1, len(groups))  # markers staggered: two equal curves show both
            ax.plot(grid, m, **style, markevery=(offset % len(grid), step) if len(grid) > 1 else None,
                    zorder=3 + 0.01 * g, label=f"{label} ({len(curves)} runs)")
            if kind == "count" and known:
                panel_episodes[p] = max(*known, panel_episodes.get(p, 0.0))
                ax.set_ylim(-0.03 * panel_episodes[p], 1.03 * panel_episodes[p])
    for p, (ax, (key, reward)) in enumerate(zip(axes, panels, strict=True)):
        title, ylabel = _learning_title(key)
        kind = _band_kind(key)
        if reward is not None:
            title = f"{title}, trained on {reward}"
        if p in panel_episodes:
            title += f" (of {panel_episodes[p]:g})"
        ax.set(xlabel="timesteps (agent steps)", ylabel=ylabel)
        ax.set_title(textwrap.fill(title, 42) + "\n" + textwrap.fill(_BAND_TEXT[kind], 50), fontsize=9)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.grid(alpha=0.3, which="both" if kind == "log" else "major")
        if kind == "log" and ax.lines:
            ax.set_yscale("log")  # errors span metres to centimetres along a run
    if handles:  # the same groups in every panel: one legend under them
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 3), fontsize=8)
    return fig
