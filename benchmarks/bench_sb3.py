"""Env throughput of the SB3 adapter (``SB3VecEnv``), in agent-steps/s.

    python benchmarks/bench_sb3.py [--quick] [--min-time S] [--swarms 8 32 128] [--out benchmarks/results]
    python benchmarks/bench_sb3.py --profile [--swarms 32]     # cProfile of step() instead

One agent-step is one row of one ``SB3VecEnv.step`` call (``B * N`` per call). Scenario
``"paper"`` (N = 3), uniform random actions in ``[-1, 1]`` drawn outside the timing, with the
adapter's same-step autoresets included (random wrench actions overturn a swarm within a
few steps, so wrench mode also measures resets). Agent steps differ by mode: ``residual``
is 20 ms (10 control samples of the hosted expert plus 2 RK4 physics steps each), ``wrench``
2 ms (one control sample, no expert), so the table also gives simulated seconds per wall
second summed over swarms. ``core`` is ``FormationSim.step`` plus ``FormationSim.reset`` of
the done swarms on the same actions (no info dicts, no copies): the difference is the
adapter's overhead.

Prints a markdown table and writes ``sb3.md`` and ``sb3.json`` (atomically) under ``--out``.
Single thread (numba kernels are serial).
"""

from __future__ import annotations

import cProfile
import os
import platform
import pstats
import time

import numpy as np

from quadformation_env.harness.cli import argument_parser, run_main
from quadformation_env.harness.runs import atomic_write, write_json
from quadformation_env.wrappers.sb3 import SB3VecEnv

TARGET = 1e4
"""Agent-steps/s the adapter must reach at 32 swarms so PPO's own time dominates."""


def _actions(num_envs: int, count: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (count, num_envs, 4)).astype(np.float32)


def bench_adapter(b: int, mode: str, min_time: float) -> dict:
    venv = SB3VecEnv(b, "paper", action_mode=mode, seed=0)
    venv.reset()
    acts = _actions(venv.num_envs, 64)
    for k in range(3):  # warm-up (numba cache load, first resets)
        venv.step(acts[k])
    calls, resets, t0 = 0, 0, time.perf_counter()
    while True:
        _, _, dones, _ = venv.step(acts[calls % len(acts)])
        resets += int(dones.sum()) // venv.n_agents
        calls += 1
        dt = time.perf_counter() - t0
        if dt >= min_time:
            break
    # The core alone on the same actions, resetting done swarms (no info dicts, no copies).
    core, rngs = venv.core, [np.random.default_rng(k) for k in range(b)]
    core.reset(rngs)
    cacts = acts.reshape(len(acts), b, venv.n_agents, 4)
    core.step(cacts[0])
    ccalls, c0 = 0, time.perf_counter()
    while True:
        res = core.step(cacts[ccalls % len(cacts)])
        done = res.terminated | res.truncated
        if done.any():
            core.reset(rngs, done)
        ccalls += 1
        cdt = time.perf_counter() - c0
        if cdt >= min_time:
            break
    rate = calls * venv.num_envs / dt
    return {
        "mode": mode,
        "swarms": b,
        "rows": venv.num_envs,
        "agent_dt_s": venv.agent_dt,
        "agent_steps_per_s": rate,
        "core_agent_steps_per_s": ccalls * venv.num_envs / cdt,
        "adapter_overhead": 1.0 - (rate / (ccalls * venv.num_envs / cdt)),
        "sim_s_per_wall_s": calls * b * venv.agent_dt / dt,
        "episodes_reset_per_1000_swarm_steps": 1000.0 * resets / (calls * b),
        "step_ms": 1e3 * dt / calls,
    }


def profile(b: int, mode: str, steps: int, top: int = 25) -> str:
    venv = SB3VecEnv(b, "paper", action_mode=mode, seed=0)
    venv.reset()
    acts = _actions(venv.num_envs, steps)
    venv.step(acts[0])
    prof = cProfile.Profile()
    prof.enable()
    for k in range(steps):
        venv.step(acts[k])
    prof.disable()
    import io

    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(top)
    return f"## cProfile: {mode}, {b} swarms, {steps} steps\n\n" + buf.getvalue()


def main() -> None:
    ap = argument_parser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short timings (smoke test)")
    ap.add_argument("--min-time", type=float, default=None, help="seconds per measurement (default 3, quick 0.3)")
    ap.add_argument("--swarms", type=int, nargs="+", default=[8, 32, 128])
    ap.add_argument("--modes", nargs="+", default=["residual", "wrench"])
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--profile", action="store_true", help="print a cProfile of step() and write nothing")
    args = ap.parse_args()
    if args.profile:
        for mode in args.modes:
            for b in args.swarms:
                print(profile(b, mode, 200 if mode == "residual" else 1000))
        return
    mt = args.min_time if args.min_time is not None else (0.3 if args.quick else 3.0)
    rows = [bench_adapter(b, mode, mt) for mode in args.modes for b in args.swarms]
    lines = [
        "| mode | swarms | rows (B x N) | agent dt (ms) | SB3VecEnv agent-steps/s | core alone agent-steps/s "
        "| adapter overhead | step (ms) | sim s / wall s | resets / 1000 swarm-steps |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['mode']} | {r['swarms']} | {r['rows']} | {1e3 * r['agent_dt_s']:.0f} | {r['agent_steps_per_s']:.3g} "
            f"| {r['core_agent_steps_per_s']:.3g} | {100 * r['adapter_overhead']:.0f}% | {r['step_ms']:.2f} "
            f"| {r['sim_s_per_wall_s']:.3g} | {r['episodes_reset_per_1000_swarm_steps']:.3g} |"
        )
    at32 = {r["mode"]: r["agent_steps_per_s"] for r in rows if r["swarms"] == 32}
    lines.append("")
    for mode, rate in at32.items():
        verdict = "meets" if rate >= TARGET else "MISSES"
        lines.append(f"{mode} at 32 swarms: {rate:.3g} agent-steps/s, {verdict} the {TARGET:.0e} target")
    md = "\n".join(lines)
    print(md)
    res = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                   f"Python {platform.python_version()}, numpy {np.__version__}",
        "command": "python benchmarks/bench_sb3.py" + (" --quick" if args.quick else ""),
        "min_time_s": mt,
        "scenario": "paper",
        "actions": "uniform random in [-1, 1]",
        "target_agent_steps_per_s_at_32_swarms": TARGET,
        "rows": rows,
    }
    os.makedirs(args.out, exist_ok=True)
    atomic_write(os.path.join(args.out, "sb3.md"), lambda fh: fh.write(md + "\n"))
    write_json(res, os.path.join(args.out, "sb3.json"))


if __name__ == "__main__":
    run_main(main)
