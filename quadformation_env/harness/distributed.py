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

A cluster that does not answer is refused within a bounded time: before joining one,
:func:`check_ray_address` waits at most :data:`RAY_CONNECT_TIMEOUT_S` (30 s; the environment
variable ``QUADFORMATION_RAY_TIMEOUT_S`` changes it) for the address's port to accept a TCP
connection and then raises a ``ConnectionError`` naming the address. (``ray.init`` itself retries
an unreachable address for more than ten minutes: 20 attempts of about 41 s each in Ray 2.60,
which ``RAY_gcs_rpc_server_connect_timeout_s`` and ``RAY_gcs_server_request_timeout_seconds`` do
not shorten; ``RAY_gcs_server_port_wait_time_s=1`` cuts it to one attempt.)

Ray is imported inside the functions (the ``ray`` extra); importing this module needs nothing
beyond the core.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .progress import status

__all__ = ["RAY_CONNECT_TIMEOUT_S", "check_ray_address", "chunk_bounds", "connect_ray", "evaluate", "map_chunks",
           "monte_carlo", "ray_connect_timeout", "scenario_table"]

DEFAULT_MAX_RETRIES = 3
RAY_CONNECT_TIMEOUT_S = 30.0
"""How long :func:`check_ray_address` waits for a cluster's address to accept a connection, s
(the environment variable ``QUADFORMATION_RAY_TIMEOUT_S`` overrides it)."""
RAY_TIMEOUT_ENV = "QUADFORMATION_RAY_TIMEOUT_S"
RAY_EXTRA_HINT = 'distributed runs need Ray, the "ray" extra: pip install "quadformation_env[ray]"'


def ray_connect_timeout() -> float:
    """:data:`RAY_CONNECT_TIMEOUT_S`, or the positive number of seconds in ``QUADFORMATION_RAY_TIMEOUT_S``."""
    text = os.environ.get(RAY_TIMEOUT_ENV, "").strip()
    if not text:
        return RAY_CONNECT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and np.isfinite(value)):
        raise ValueError(f"{RAY_TIMEOUT_ENV} must be a positive number of seconds, got {text!r}")
    return value


def _bootstrap_host_port(address: str) -> tuple[str, int] | None:
    """The ``(host, port)`` that joining ``address`` connects to (``None``: nothing to check, e.g.
    ``auto`` without a recorded cluster, which Ray refuses at once)."""
    if address.startswith("ray://"):  # Ray Client: its server's port, 10001 by default
        rest = address[len("ray://"):].split("/", 1)[0]
        host, sep, port = rest.rpartition(":")
        return (host, int(port)) if sep and port.isdigit() else (rest, 10001)
    try:  # what ray.init resolves: auto -> the recorded cluster, RAY_ADDRESS, localhost -> the node's IP
        from ray._private.services import canonicalize_bootstrap_address

        resolved = canonicalize_bootstrap_address(address)
    except Exception:  # a private helper of Ray: fall back to the address as given
        resolved = None if address == "auto" else address
    if not resolved:
        return None
    host, sep, port = str(resolved).rpartition(":")
    if not sep or not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def check_ray_address(address: str | None, timeout: float | None = None) -> None:
    """Refuse, within ``timeout`` seconds (default :func:`ray_connect_timeout`, 30 s), a Ray cluster
    address that accepts no connection: retry a TCP connection to its port (GCS, or the Ray Client
    server of ``ray://``) until the deadline, then raise ``ConnectionError`` naming the address.

    ``None`` / ``"local"`` (a Ray started here) and an existing connection need no check.
    Connecting with ``ray.init(address=...)`` should call this first (as this module's functions
    do): Ray's own retries of an unreachable address last more than ten minutes.
    """
    if address in (None, "local"):
        return
    try:
        import ray

        if ray.is_initialized():
            return
    except ImportError:
        return  # init_ray names the extra
    target = _bootstrap_host_port(str(address))
    if target is None:
        return
    wait = ray_connect_timeout() if timeout is None else float(timeout)
    host, port = target
    deadline = time.monotonic() + wait
    last: OSError | None = None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            with socket.create_connection((host, port), timeout=min(5.0, max(left, 0.1))):
                return
        except OSError as exc:
            if last is None:  # said once, when the first attempt fails (Ctrl-C stops the wait)
                status(f"waiting up to {wait:g} s for a Ray cluster at {host}:{port} ({exc.strerror or exc}) ...")
            last = exc
        time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
    shown = str(address) if f"{host}:{port}" in str(address) else f"{address} ({host}:{port})"
    why = (last.strerror or str(last)) if last is not None else "no answer"
    raise ConnectionError(f"no Ray cluster answers at {shown}: {why}; gave up after {wait:g} s "
                          f"({RAY_TIMEOUT_ENV} changes the wait); start one with 'ray start --head' or use local")


def chunk_bounds(n: int, chunks: int) -> list[tuple[int, int]]:
    """``[(start, stop), ...]``: ``n`` items in ``min(chunks, n)`` contiguous chunks of near-equal size."""
    if n < 1:
        raise ValueError(f"nothing to split: n = {n}")
    k = max(1, min(int(chunks), n))
    edges = np.linspace(0, n, k + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def connect_ray(address: str | None = None, num_cpus: int | None = None, **kwargs) -> None:
    """Connect to Ray: ``None`` or ``"local"`` starts a local instance (``num_cpus`` CPUs, default
    all); ``"auto"``, ``"host:port"`` or ``"ray://..."`` joins an existing cluster after
    :func:`check_ray_address` (an unreachable one fails within about 30 s). A running connection
    is kept; ``kwargs`` go to ``ray.init``."""
    try:
        import ray
    except ImportError as exc:
        raise ImportError(RAY_EXTRA_HINT) from exc
    if ray.is_initialized():
        return
    if address in (None, "local"):
        ray.init(num_cpus=num_cpus, include_dashboard=False, **kwargs)
    else:
        check_ray_address(address)
        ray.init(address=address, **kwargs)


def _connect(address: str | None, num_cpus: int | None) -> int:
    """Connect (:func:`connect_ray`); returns the cluster's CPU count."""
    connect_ray(address, num_cpus)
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
        duration=first.duration,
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
