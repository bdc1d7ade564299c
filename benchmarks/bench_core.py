"""Throughput of the simulator core, the expert and the ParallelEnv.

    python benchmarks/bench_core.py [--quick] [--out benchmarks/results]

Prints a markdown table and writes ``core.md`` and ``core.json``. Figures:

* physics: vehicle-physics-steps/s of the compiled RK4 kernel alone (hover wrench, no
  disturbance, the paper's 1 ms step, one kernel call per 2 ms control step with its
  constraint checks), for B x N in {1x3, 64x4, 1024x4};
* core: the same through ``FormationSim.step`` (wrench mode: observations with noise,
  constraint signals, rewards), in vehicle-physics-steps/s;
* expert: microseconds per vehicle per call of the expert kernel (``BatchedExpert``);
* parallel env: agent steps/s of ``parallel_env("paper")`` with hover actions, and the wall
  time of the 60 s paper run with ``ExpertPolicy`` in the loop.

Everything runs on one thread (``FormationSim(threads=1)``, the default: the serial kernels).
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

import quadformation_env as qf
from quadformation_env.control.hosted import BatchedExpert
from quadformation_env.dynamics import integrate
from quadformation_env.envs import FormationSim
from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import atomic_write, write_json


def rate(fn, min_time: float) -> float:
    """Calls per second of ``fn`` over at least ``min_time`` s, after one warm-up call (compilation excluded)."""
    fn()
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= min_time:
            return calls / dt


def _scenario(n: int, **overrides):
    return qf.make_scenario("tetrahedron" if n == 4 else "paper", **overrides)


def bench_physics(b: int, n: int, min_time: float, scenario=None) -> float:
    """Vehicle-physics-steps/s of ``dynamics.integrate`` alone (hover wrench, no disturbance)."""
    sc = qf.make_scenario(_scenario(n) if scenario is None else scenario, disturbance=None)
    core = FormationSim(sc, b)
    core.reset([np.random.default_rng(k) for k in range(b)])
    p = core.params
    wrench = np.zeros((b, sc.n, 4))
    wrench[..., 0] = p["mass"] * qf.dynamics.GRAVITY
    dist = np.zeros((b, 2 * sc.substeps + 1, sc.n, 6))
    pl = core.parts["plant"]

    def call():
        integrate(core.x, wrench, p["mass"], p["inertia"], p["inertia_inv"], dist, core.t, sc.sim_dt, sc.substeps,
                  core.edges, core.edge_d, core.funnel, core.limits, pl.min_pair, pl.max_edge, pl.funnel_margin,
                  pl.min_b3z, pl.status, False)

    return rate(call, min_time) * sc.substeps * b * sc.n


def bench_core_step(b: int, n: int, min_time: float) -> float:
    sc = _scenario(n)
    core = FormationSim(sc, b)
    core.reset([np.random.default_rng(k) for k in range(b)])
    act = np.zeros((b, n, 4))
    return rate(lambda: core.step(act), min_time) * sc.substeps * b * n


def bench_expert(b: int, n: int, min_time: float) -> float:
    sc = _scenario(n)
    core = FormationSim(sc, b)
    obs = core.reset([np.random.default_rng(k) for k in range(b)]).copy()
    p = core.params
    ex = BatchedExpert(b, n, core.max_degree, p, (p["f_max"], p["tau_max"]), core.funnel, sc.control_dt)
    return 1e6 / rate(lambda: ex(obs), min_time) / (b * n)


def bench_parallel_env(min_time: float) -> float:
    env = qf.parallel_env("paper")
    env.reset(seed=0)
    act = {a: np.zeros(4, np.float32) for a in env.possible_agents}

    def call():
        if not env.agents:
            env.reset()
        env.step(act)

    return rate(call, min_time)


def paper_run_walls(mode: str = "wrench", repeats: int = 5) -> tuple[list[float], int]:
    """Wall times of ``repeats`` 60 s paper runs (``ExpertPolicy`` through the ParallelEnv, same
    seed, after one warm-up step) and the ``step`` calls of one run."""
    env = qf.parallel_env("paper", action_mode=mode)
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    env.step(pol(obs))  # compile / load outside the timing
    walls = []
    for _ in range(repeats):
        obs, _ = env.reset(seed=0)
        steps, t0 = 0, time.perf_counter()
        while env.agents:
            obs, *_ = env.step(pol(obs))
            steps += 1
        walls.append(time.perf_counter() - t0)
    return walls, steps


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="shorter timings (smoke test)")
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args()
    mt = 0.2 if args.quick else 2.0
    rows = []
    for b, n in ((1, 3), (64, 4), (1024, 4)):
        rows.append({
            "B": b, "N": n,
            "physics_vps": bench_physics(b, n, mt),
            "core_step_vps": bench_core_step(b, n, mt),
            "expert_us_per_vehicle_call": bench_expert(b, n, mt),
        })
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}",
        "rows": rows,
        "parallel_env_steps_per_s": bench_parallel_env(mt),
        "paper_60s_wall_s": None if args.quick else min(paper_run_walls()[0]),  # the fastest, like timeit
    }
    lines = [
        "| B x N | physics kernel (vehicle-physics-steps/s) | FormationSim.step (vehicle-physics-steps/s) "
        "| expert (us / vehicle / call) |",
        "|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['B']} x {r['N']} | {r['physics_vps']:.3g} | {r['core_step_vps']:.3g} "
                     f"| {r['expert_us_per_vehicle_call']:.3g} |")
    lines.append("")
    lines.append(f"ParallelEnv (paper, hover actions): {res['parallel_env_steps_per_s']:.0f} agent steps/s")
    if res["paper_60s_wall_s"] is not None:
        lines.append(f"60 s paper scenario, ExpertPolicy through the ParallelEnv: {res['paper_60s_wall_s']:.2f} s wall")
    md = "\n".join(lines)
    print(md)
    atomic_write(os.path.join(args.out, "core.md"), lambda fh: fh.write(md + "\n"))
    write_json(res, os.path.join(args.out, "core.json"))


if __name__ == "__main__":
    run_main(main)
