"""Closed-loop throughput, cost growth, memory and compile time (BENCHMARKS.md's first section).

    python benchmarks/bench_perf.py [--quick] [--repeat 5] [--out benchmarks/results]

Prints a markdown report and writes ``perf.md``, ``perf.json`` and ``perf_scaling.png``.
Everything runs in this process on one thread (``FormationSim(threads=1)``, the default: the
serial kernels), except one row with ``threads=2`` (the swarms' chunks on numba's thread pool,
when numba has two threads) and the compile-time probes, which start fresh interpreters.

Unit: vehicle-physics-steps per second = RK4 steps (1 ms) x vehicles / wall second, with the
named controller in the loop (the unit of BENCHMARKS.md).

Workloads (``paper`` vehicles; B x N = 4098 unless stated):

* physics kernel: :func:`quadformation_env.dynamics.integrate` alone (hover wrench, no
  disturbance), one call per 2 ms control step (2 RK4 steps) including the constraint
  checks after every RK4 step (all pairs, edges, funnel, tilt);
* core, wrench mode: ``FormationSim.step`` with hover actions (the paper's wind at the RK4
  stages, noisy observations, constraint signals, rewards);
* expert in the loop: ``FormationSim(action_mode="residual")`` with a zero residual: the
  env hosts the full expert at its 500 Hz (every 2 ms control sample) inside a 20 ms agent
  step, RK4 at 1 ms, sensor noise on (and, second row, off; third, on with ``threads=2``);
* these four rows (and the physics kernel's) report the best of ``--repeat`` timing windows of
  1.5 s, as ``timeit`` does (the host can only slow a window down), with the median and every
  window in ``perf.json``; the cost-growth rows below are one window each;
* ParallelEnv: the 60 s paper run through ``parallel_env("paper")`` with ``ExpertPolicy``
  (wrench mode, 2 ms agent step: 30 000 ``step`` calls) and in residual mode (the env hosts
  the expert at 500 Hz, 3 000 ``step`` calls of 20 ms); the fastest of 5 runs, as ``timeit``
  reports (the median and every run are in ``perf.json``), measured first, before the
  process has held the large batches.

Cost growth: the expert loop and the physics kernel versus N (``rigid_swarm_scenario(N)``,
a sparse rigid column, B = 4096 // N) and versus B (the paper's N = 3). Memory: bytes per
vehicle of every array the core and its hosted expert hold, plus the peak of the
temporaries one agent step allocates (``tracemalloc``). Compile time: a fresh interpreter
with an empty numba cache (``NUMBA_CACHE_DIR``), then a second one that loads that cache.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc

import numba as nb
import numpy as np
from bench_core import bench_physics, paper_run_walls, rate  # the same timing and workloads as bench_core

import quadformation_env as qf
from quadformation_env.envs import FormationSim
from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import atomic_write, write_json
from quadformation_env.scenarios import rigid_swarm_scenario

TARGETS = {"expert_loop_vps": 3e6, "physics_vps": 1e7, "paper_60s_wall_s": 1.0}


def _scenario(n: int, noise: bool = True):
    sc = qf.make_scenario("paper") if n == 3 else rigid_swarm_scenario(n)
    return sc if noise else qf.make_scenario(sc, sensor_noise=None)


def _core(sc, b: int, mode: str, threads: int = 1) -> FormationSim:
    core = FormationSim(sc, b, action_mode=mode, threads=threads)
    core.reset([np.random.default_rng(k) for k in range(b)])
    return core


def physics_vps(n: int, b: int, min_time: float) -> float:
    return bench_physics(b, n, min_time, scenario=_scenario(n))


def core_vps(n: int, b: int, mode: str, min_time: float, noise: bool = True, threads: int = 1,
             windows: list | None = None, repeat: int = 1) -> float:
    """The best of ``repeat`` timing windows of ``min_time`` s (each window's figure appended to
    ``windows`` when given)."""
    sc = _scenario(n, noise)
    core = _core(sc, b, mode, threads)
    act = core.hover_action() if mode == "wrench" else np.zeros((b, n, core.action_dim))
    per_call = core.samples_per_step * sc.substeps * b * n
    rates = [rate(lambda: core.step(act), min_time) * per_call for _ in range(repeat)]
    if windows is not None:
        windows.extend(rates)
    return max(rates)


def _best_of(measure) -> dict:
    """``{"vps": best, "vps_median": ..., "windows": [...]}`` of the windows ``measure(windows)`` appends."""
    windows: list = []
    measure(windows)
    return {"vps": max(windows), "vps_median": float(np.median(windows)), "windows": windows}


def _arrays(obj, seen: dict, depth: int = 0) -> None:
    """Every ndarray reachable from ``obj`` through attributes, dicts, lists and tuples."""
    if depth > 4:
        return
    if isinstance(obj, np.ndarray):
        base = obj if obj.base is None else obj.base
        if isinstance(base, np.ndarray):
            seen[id(base)] = base.nbytes
        return
    items = ()
    if isinstance(obj, dict):
        items = obj.values()
    elif isinstance(obj, (list, tuple)):
        items = obj
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("quadformation_env"):
        items = vars(obj).values()
    for v in items:
        _arrays(v, seen, depth + 1)


def memory_per_vehicle(n: int, b: int, mode: str = "residual") -> dict:
    core = _core(_scenario(n), b, mode)
    act = np.zeros((b, n, core.action_dim))
    core.step(act)
    seen: dict[int, int] = {}
    _arrays(core, seen)
    tracemalloc.start()
    core.step(act)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"N": n, "B": b, "mode": mode, "state_bytes_per_vehicle": sum(seen.values()) / (b * n),
            "step_temporaries_bytes_per_vehicle": peak / (b * n)}


_PROBE = """
import time, numpy as np
t0 = time.perf_counter()
import quadformation_env as qf
from quadformation_env.envs import FormationSim
t1 = time.perf_counter()
out = {"import_s": t1 - t0}
for mode in ("wrench", "residual"):
    ta = time.perf_counter()
    core = FormationSim(qf.make_scenario("paper"), 2, action_mode=mode)
    core.reset([np.random.default_rng(0), np.random.default_rng(1)])
    core.step(np.zeros((2, 3, 4)))
    out[mode + "_first_step_s"] = time.perf_counter() - ta
print(__import__("json").dumps(out))
"""


def compile_times() -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        res = {}
        for label in ("cold", "cached"):
            t0 = time.perf_counter()
            out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
            res[label] = json.loads(out.stdout.strip().splitlines()[-1])
            res[label]["process_s"] = time.perf_counter() - t0
        return res


def _figure(scaling: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, xlabel in ((axes[0], "vs_N", "vehicles per swarm N (B = 4096 // N)"),
                            (axes[1], "vs_B", "swarms B (N = 3)")):
        rows = scaling[key]
        x = [r["N" if key == "vs_N" else "B"] for r in rows]
        ax.loglog(x, [r["physics_vps"] for r in rows], "o-", label="physics kernel (RK4 + constraint checks)")
        ax.loglog(x, [r["expert_loop_vps"] for r in rows], "s-", label="expert in the loop at 500 Hz")
        ax.axhline(TARGETS["expert_loop_vps"], color="C1", ls=":", lw=1, label="targets")
        ax.axhline(TARGETS["physics_vps"], color="C0", ls=":", lw=1)
        ax.set_xlabel(xlabel)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("vehicle-physics-steps / s (one core)")
    axes[0].legend(fontsize=8)
    fig.suptitle("quadformation_env cost growth (paper vehicles, RK4 at 1 ms)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short timings and fewer sizes (smoke test)")
    ap.add_argument("--no-compile", action="store_true", help="skip the fresh-interpreter compile probes")
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--repeat", type=int, default=5, help="timing windows of each headline row (the best is reported)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    mt = 0.2 if args.quick else 1.5
    big_b = 1366  # B x N = 4098
    # the single-swarm runs first, in a process that has not yet held the large batches
    runs, paper_rows = {}, []
    for mode in ("wrench", "residual"):
        walls, steps = ([float("nan")], 0) if args.quick else paper_run_walls(mode)
        wall = min(walls)
        runs[mode] = {"wall_s": wall, "wall_s_median": float(np.median(walls)), "walls_s": walls, "step_calls": steps}
        paper_rows.append({"workload": f"ParallelEnv + ExpertPolicy, 60 s paper run, {mode} mode ({steps} step calls, "
                                       f"{wall:.2f} s wall, fastest of {len(walls)}; median "
                                       f"{np.median(walls):.2f} s)", "B": 1, "N": 3, "vps": 60000 * 3 / wall,
                           "wall_s": wall, "target_wall_s": TARGETS["paper_60s_wall_s"]})
    k = args.repeat  # the headline rows: the best of k windows, as timeit reports (the host only slows a run)
    table = [
        {"workload": "physics kernel alone: RK4 1 ms + constraint checks, hover", "B": big_b, "N": 3,
         **_best_of(lambda w: w.extend(physics_vps(3, big_b, mt) for _ in range(k))),
         "target": TARGETS["physics_vps"]},
        {"workload": "core, wrench mode: wind, noisy observations, signals, hover actions", "B": big_b, "N": 3,
         **_best_of(lambda w: core_vps(3, big_b, "wrench", mt, windows=w, repeat=k))},
        {"workload": "expert in the loop at 500 Hz (hosted, zero residual), sensor noise on", "B": big_b, "N": 3,
         **_best_of(lambda w: core_vps(3, big_b, "residual", mt, windows=w, repeat=k)),
         "target": TARGETS["expert_loop_vps"]},
        {"workload": "expert in the loop at 500 Hz, sensor noise off", "B": big_b, "N": 3,
         **_best_of(lambda w: core_vps(3, big_b, "residual", mt, noise=False, windows=w, repeat=k))},
    ]
    if nb.config.NUMBA_NUM_THREADS >= 2:  # not the one-core figure the target is about
        table.append({"workload": "expert in the loop at 500 Hz, sensor noise on, `threads=2` (two cores)",
                      "B": big_b, "N": 3,
                      **_best_of(lambda w: core_vps(3, big_b, "residual", mt, threads=2, windows=w, repeat=k))})
    for row in table:
        row["workload"] += f" (best of {k} windows of {mt:g} s; median {row['vps_median']:.3g})"
    table += paper_rows
    ns = (3, 10, 30) if args.quick else (3, 5, 10, 20, 50, 100)
    bs = (1, 64, 1024) if args.quick else (1, 4, 16, 64, 256, 1024, 4096, 16384)
    scaling = {
        "vs_N": [{"N": n, "B": max(1, 4096 // n), "physics_vps": physics_vps(n, max(1, 4096 // n), mt),
                  "expert_loop_vps": core_vps(n, max(1, 4096 // n), "residual", mt)} for n in ns],
        "vs_B": [{"B": b, "N": 3, "physics_vps": physics_vps(3, b, mt),
                  "expert_loop_vps": core_vps(3, b, "residual", mt)} for b in bs],
    }
    memory = [memory_per_vehicle(3, big_b), memory_per_vehicle(3, big_b, "wrench"),
              memory_per_vehicle(100, 40)]
    compile_info = None if args.no_compile else compile_times()
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}, numpy {np.__version__}, "
                   f"numba {__import__('numba').__version__}",
        "command": "python benchmarks/bench_perf.py" + (" --quick" if args.quick else ""),
        "table": table, "paper_runs": runs, "scaling": scaling, "memory": memory, "compile": compile_info,
        "targets": TARGETS,
    }

    lines = ["| workload | B x N | vehicle-physics-steps/s | target |", "|---|---|---|---|"]
    for r in table:
        tgt = (f"{r['target']:.0e}" if "target" in r else
               f"< {r['target_wall_s']:g} s wall" if "target_wall_s" in r else "")
        lines.append(f"| {r['workload']} | {r['B']} x {r['N']} | {r['vps']:.3g} | {tgt} |")
    lines += ["", "| N (B = 4096 // N) | physics | expert in the loop |", "|---|---|---|"]
    lines += [f"| {r['N']} ({r['B']}) | {r['physics_vps']:.3g} | {r['expert_loop_vps']:.3g} |"
              for r in scaling["vs_N"]]
    lines += ["", "| B (N = 3) | physics | expert in the loop |", "|---|---|---|"]
    lines += [f"| {r['B']} | {r['physics_vps']:.3g} | {r['expert_loop_vps']:.3g} |" for r in scaling["vs_B"]]
    lines += ["", "| memory | state bytes / vehicle | step temporaries bytes / vehicle |", "|---|---|---|"]
    lines += [f"| {m['mode']}, {m['B']} x {m['N']} | {m['state_bytes_per_vehicle']:.0f} | "
              f"{m['step_temporaries_bytes_per_vehicle']:.0f} |" for m in memory]
    if compile_info:
        c, w = compile_info["cold"], compile_info["cached"]
        lines += ["", f"Compile: first wrench-mode step {c['wrench_first_step_s']:.1f} s and then residual mode "
                      f"{c['residual_first_step_s']:.1f} s with an empty numba cache (import {c['import_s']:.1f} s); "
                      f"{w['wrench_first_step_s']:.2f} s and {w['residual_first_step_s']:.2f} s from the cache."]
    md = "\n".join(lines)
    print(md)
    atomic_write(os.path.join(args.out, "perf.md"), lambda fh: fh.write(md + "\n"))
    write_json(res, os.path.join(args.out, "perf.json"))
    _figure(scaling, os.path.join(args.out, "perf_scaling.png"))


if __name__ == "__main__":
    run_main(main)
