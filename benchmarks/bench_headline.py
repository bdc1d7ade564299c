"""bench_perf's two headline rows and the one-swarm step, as one JSON line: for A/B runs.

    python benchmarks/bench_headline.py     # about 15 s after compilation

Prints ``expert_loop_vps`` (the closed loop with the hosted expert, ``residual`` mode, 1 366
swarms of 3 with noise on: vehicle-physics-steps/s, the best of 3 windows of 1.5 s),
``physics_vps`` (the physics kernel alone, same batch) and ``one_swarm_step_us`` (one swarm's
agent step in ``residual`` mode, the best of 5 timings of 2 000 steps, microseconds). To compare
two checkouts, run it in each, alternating, on a quiet machine and compare the medians.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_perf import _core, _scenario, core_vps, physics_vps  # noqa: E402


def main() -> dict:
    ex = core_vps(3, 1366, "residual", 1.5, repeat=3)
    ph = physics_vps(3, 1366, 1.5)
    core = _core(_scenario(3), 1, "residual")
    act = np.zeros((1, 3, 4))
    for _ in range(200):
        core.step(act)
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(2000):
            core.step(act)
        best = min(best, (time.perf_counter() - t0) / 2000)
    out = {"expert_loop_vps": ex, "physics_vps": ph, "one_swarm_step_us": best * 1e6}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
