"""Seeds split over Ray tasks: Monte Carlo, policy evaluation and the scenario table on a cluster.

>>> from quadformation_env.harness import distributed
>>> res = distributed.monte_carlo("paper", runs=1000, duration=30.0, address="auto")  # doctest: +SKIP

Each function takes the same arguments as its single-process counterpart
(:func:`quadformation_env.harness.evaluation.monte_carlo`,
:func:`quadformation_env.harness.rl_eval.evaluate`,
:func:`quadformation_env.harness.scenario_report.scenario_table`), cuts the seed list into
contiguous chunks, runs each chunk as one Ray task (one batched core, one CPU) and
concatenates the chunks in seed order. Every swarm draws only from its own seed's generator
and the metrics reduce episode by episode, so the per-run results are identical to the
single-process run on the same seeds, whatever the number of chunks (the tests compare them);
only the wall times differ. A task whose worker dies (a node lost, a process killed) is
retried by Ray (``max_retries``) and gives the same result.

``address``: ``None`` or ``"local"`` starts Ray on this machine (``num_cpus``, default all),
``"auto"`` joins the running cluster, ``"host:port"`` / ``"ray://host:10001"`` a given one. An
existing connection (``ray.init`` already called) is used as it is. ``chunks`` defaults to the
cluster's CPUs (at most one chunk per seed).

Ray is imported inside the functions (the ``ray`` extra); importing this module needs nothing
beyond the core.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["chunk_bounds", "evaluate", "map_chunks", "monte_carlo", "scenario_table"]

DEFAULT_MAX_RETRIES = 3


def chunk_bounds(n: int, chunks: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: ``n`` items in ``min(chunks, n)`` contiguous chunks of near-equal size."""
    if n < 1:
        raise ValueError(f"nothing to split: n = {n}")
    k = max(1, min(int(chunks), n))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _connect(address: str | None, num_cpus: int | None) -> int:
    """Connect (see the module docstring); returns the cluster's CPU count."""
    from .rllib_training import init_ray

    init_ray(address, num_cpus)
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


def _run_task(fn: Callable, kwargs: dict, fault_marker: str | None) -> Any:
    """The body of every task: ``fn(**kwargs)`` (after the fault injection of ``fault_marker``)."""
    if fault_marker is not None:
        try:
            fd = os.open(fault_marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, str(os.getpid()).encode())
            os.close(fd)
            os._exit(1)  # this worker dies; Ray retries the task on another worker
    return fn(**kwargs)


def map_chunks(fn: Callable, calls: Sequence[dict], *, address: str | None = None, num_cpus: int | None = None,
               max_retries: int = DEFAULT_MAX_RETRIES, fault_marker: str | None = None,
               on_done: Callable[[int, Any], None] | None = None) -> list[Any]:
    """``[fn(**kw) for kw in calls]``, each call a Ray task of one CPU; results in ``calls``' order.

    Args:
        fn: A module-level function (picklable by reference).
        max_retries: Retries of a task whose worker died (Ray's ``max_retries``); exceptions
            raised by ``fn`` are not retried.
        fault_marker: A file path for fault injection (the tests): the first task to find it
            missing creates it and kills its own worker process.
        on_done: Called as ``on_done(index, result)`` as each task finishes.
    """
    _connect(address, num_cpus)
    import ray

    task = ray.remote(num_cpus=1, max_retries=int(max_retries))(_run_task)
    refs = [task.remote(fn, dict(kw), fault_marker) for kw in calls]
    index = {r: i for i, r in enumerate(refs)}
    out: list[Any] = [None] * len(refs)
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for r in done:
            i = index[r]
            out[i] = ray.get(r)
            if on_done is not None:
                on_done(i, out[i])
    return out


def _chunks_for(n: int, chunks: int | None, address, num_cpus) -> list[tuple[int, int]]:
    cpus = _connect(address, num_cpus)
    return chunk_bounds(n, cpus if chunks is None else chunks)


# ---------------------------------------------------------------------------------------------
# Monte Carlo
# ---------------------------------------------------------------------------------------------
def _mc_chunk(**kw):
    from .evaluation import monte_carlo as local

    return local(**kw)


def merge_monte_carlo(parts: Sequence, seed: int, wall_time: float):
    """One :class:`~quadformation_env.harness.evaluation.MonteCarloResult` from chunks in seed order."""
    from .evaluation import MonteCarloResult

    first = parts[0]

    def cat(name):
        return np.concatenate([getattr(p, name) for p in parts])

    arrays = ("success", "termination_reason", "end_time", "settle_time", "final_edge_error",
              "max_edge_error_after_20s", "min_distance", "min_b3z", "min_b3z_initial",
              "interception_error_last10s", "target_velocity_error_last10s", "initial_positions", "resamples")
    return MonteCarloResult(
        scenario=first.scenario, settings={**first.settings, "seed": int(seed)}, edges=first.edges,
        violated={k: np.concatenate([p.violated[k] for p in parts]) for k in first.violated},
        violation_steps={k: np.concatenate([p.violation_steps[k] for p in parts]) for k in first.violation_steps},
        wall_time=float(wall_time), compile_time=max(p.compile_time for p in parts),
        **{name: cat(name) for name in arrays},
    )


def monte_carlo(scenario="paper", runs: int = 200, *, seed: int = 0, chunks: int | None = None,
                address: str | None = None, num_cpus: int | None = None, max_retries: int = DEFAULT_MAX_RETRIES,
                fault_marker: str | None = None, on_done=None, **kwargs):
    """:func:`quadformation_env.harness.evaluation.monte_carlo` with its swarms split over Ray tasks.

    Chunk ``[a, b)`` runs ``b - a`` swarms seeded ``seed + a, ...``; the result equals the
    single-process call's except ``wall_time`` (the distributed run's) and ``compile_time``
    (the largest of the chunks'). ``kwargs``: the other keywords of the local function
    (``duration``, ``position_jitter``, ...; no ``on_step``).
    """
    if not (isinstance(runs, (int, np.integer)) and runs >= 1):
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    t0 = time.perf_counter()
    bounds = _chunks_for(int(runs), chunks, address, num_cpus)
    calls = [{"scenario": scenario, "runs": b - a, "seed": int(seed) + a, **kwargs} for a, b in bounds]
    parts = map_chunks(_mc_chunk, calls, address=address, max_retries=max_retries, fault_marker=fault_marker,
                       on_done=on_done)
    return merge_monte_carlo(parts, seed, time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# Policy evaluation
# ---------------------------------------------------------------------------------------------
def _policy_chunk(**kw):
    from .rl_eval import run_policy

    return run_policy(**kw)


def merge_policy_evals(parts: Sequence):
    """One :class:`~quadformation_env.harness.rl_eval.PolicyEval` from chunks in seed order (``wall_time``
    the sum of the chunks', ``example`` the first chunk's)."""
    from .rl_eval import PolicyEval

    first = parts[0]
    series = {}
    if first.series:
        series["t"] = first.series["t"]
        for k in first.series:
            if k != "t":
                series[k] = np.concatenate([p.series[k] for p in parts], axis=1)
    return PolicyEval(
        label=first.label, spec=first.spec, seeds=sum((tuple(p.seeds) for p in parts), ()),
        metrics={k: np.concatenate([p.metrics[k] for p in parts]) for k in first.metrics},
        termination=sum((list(p.termination) for p in parts), []),
        extra={k: np.concatenate([p.extra[k] for p in parts]) for k in first.extra if all(k in p.extra for p in parts)},
        series=series, example=first.example, wall_time=float(sum(p.wall_time for p in parts)),
    )


def evaluate(policies, scenario="paper", seeds: Sequence[int] = (), duration: float | None = None, *,
             metric_dt: float | None = None, chunks: int | None = None, address: str | None = None,
             num_cpus: int | None = None, max_retries: int = DEFAULT_MAX_RETRIES, fault_marker: str | None = None,
             progress: Callable | None = None, keep_example: bool = True, **kwargs):
    """:func:`quadformation_env.harness.rl_eval.evaluate` with every policy's seeds split over Ray tasks.

    All policies' chunks are submitted at once. The result equals the single-process call's
    except ``PolicyEval.wall_time`` (the sum of the chunks' wall times). ``progress(name,
    policy_eval)`` is called as each policy's last chunk finishes. ``kwargs``:
    ``steady_window`` and scenario overrides, as for the local function (no ``on_step``).
    """
    from ..scenarios import make_scenario
    from .rl_eval import STEADY_WINDOW, EvalResult, common_metric_dt, policy_dict

    policies = policy_dict(policies)
    seeds = tuple(int(s) for s in seeds)
    if metric_dt is None:
        metric_dt = common_metric_dt(policies.values())
    steady = kwargs.pop("steady_window", STEADY_WINDOW)
    bounds = _chunks_for(len(seeds), chunks, address, num_cpus)
    calls, owner = [], []
    for name, spec in policies.items():
        for k, (a, b) in enumerate(bounds):
            calls.append({"spec": spec, "scenario": scenario, "seeds": seeds[a:b], "duration": duration,
                          "metric_dt": metric_dt, "steady_window": steady, "keep_example": keep_example and k == 0,
                          "label": name, **kwargs})
            owner.append(name)
    left = {name: len(bounds) for name in policies}
    results: dict[int, Any] = {}

    def done(i, pe):
        results[i] = pe
        left[owner[i]] -= 1
        if progress is not None and left[owner[i]] == 0:
            progress(owner[i], merge_policy_evals([results[j] for j, o in enumerate(owner) if o == owner[i]]))

    parts = map_chunks(_policy_chunk, calls, address=address, max_retries=max_retries, fault_marker=fault_marker,
                       on_done=done)
    out = {name: merge_policy_evals([p for p, o in zip(parts, owner, strict=True) if o == name]) for name in policies}
    sc = make_scenario(scenario, **({"duration": float(duration)} if duration is not None else {}), **kwargs)
    settings = {"scenario_overrides": {k: repr(v) for k, v in kwargs.items()}}
    return EvalResult(scenario=sc.name, seeds=seeds, duration=float(sc.duration), metric_dt=float(metric_dt),
                      steady_window=float(steady), policies=out, settings=settings)


# ---------------------------------------------------------------------------------------------
# Scenario table
# ---------------------------------------------------------------------------------------------
def _scenario_chunk(**kw):
    from .scenario_report import run_scenario

    return run_scenario(**kw)


def merge_scenario_results(parts: Sequence):
    """One :class:`~quadformation_env.harness.scenario_report.ScenarioResult` from chunks in seed order
    (``wall_s`` the sum of the chunks')."""
    from .scenario_report import ScenarioResult

    first = parts[0]

    def cat(name):
        return np.concatenate([getattr(p, name) for p in parts])

    return ScenarioResult(
        first.name, first.n, int(sum(p.runs for p in parts)), first.duration, float(sum(p.wall_s for p in parts)),
        cat("settle_time"), cat("steady_formation_rms"), cat("steady_formation_max"), cat("interception_mean"),
        cat("min_distance"), {k: np.concatenate([p.violations[k] for p in parts]) for k in first.violations},
        cat("terminated"), sum((list(p.reasons) for p in parts), []), cat("end_time"),
    )


def scenario_table(names: list[str] | None = None, *, runs: int = 4, seed: int = 0,
                   durations: dict[str, float] | None = None, chunks: int | None = None,
                   address: str | None = None, num_cpus: int | None = None,
                   max_retries: int = DEFAULT_MAX_RETRIES, fault_marker: str | None = None, progress=None):
    """:func:`quadformation_env.harness.scenario_report.scenario_table` with every scenario's runs split
    over Ray tasks (``chunks`` per scenario, default the cluster's CPUs over the scenarios).

    ``progress(result)`` is called as each scenario's last chunk finishes. The results equal
    the single-process call's except ``wall_s`` (the sum of the chunks')."""
    from ..scenarios import SCENARIOS, all_scenario_names
    from .scenario_report import DEFAULT_DURATIONS, STRESS_VARIANTS

    names = list(SCENARIOS) if names is None else list(names)
    unknown = sorted(set(names) - set(all_scenario_names()) - set(STRESS_VARIANTS))
    if unknown:
        raise KeyError(f"unknown scenario(s) {unknown}; registered: {all_scenario_names()}")
    durations = {**DEFAULT_DURATIONS, **(durations or {})}
    cpus = _connect(address, num_cpus)
    per = chunks if chunks is not None else max(1, -(-cpus // len(names)))
    bounds = chunk_bounds(int(runs), per)
    calls, owner = [], []
    for name in names:
        for a, b in bounds:
            calls.append({"scenario": name, "runs": b - a, "seed": int(seed) + a, "duration": durations.get(name)})
            owner.append(name)
    left = dict.fromkeys(names, len(bounds))
    results: dict[int, Any] = {}

    def done(i, res):
        results[i] = res
        left[owner[i]] -= 1
        if progress is not None and left[owner[i]] == 0:
            progress(merge_scenario_results([results[j] for j, o in enumerate(owner) if o == owner[i]]))

    parts = map_chunks(_scenario_chunk, calls, address=address, max_retries=max_retries, fault_marker=fault_marker,
                       on_done=done)
    return [merge_scenario_results([p for p, o in zip(parts, owner, strict=True) if o == name]) for name in names]
