"""Closed-loop rollouts of the plain kernels: the package's RK4, noise and wind evaluated vehicle by
vehicle with libm's elementary functions (commit ``df9fc97`` of the repository).

``plain_kernel_rollouts.npz`` holds them (``PYTHONPATH=<checkout of df9fc97> python
tests/data/plain_kernel_rollouts.py`` writes it); ``tests/envs/test_fused.py`` runs :func:`rollouts`
on the blocked kernels and compares. The rollouts cover what the blocked layout rounds
differently: the ideal-actuator RK4 with the hosted expert and sensor noise (``paper``, 15 s),
the actuator/wind kernel (``combined_mismatch``, ``gusty_wind``), wrench mode with the
sinusoidal wind, and batches of swarms that do not fill the kernel's blocks of vehicles.
"""

from __future__ import annotations

import os

import numpy as np

FIXTURE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "plain_kernel_rollouts.npz")

# name: (scenario, action mode, swarms, agent steps, snapshot every, random action scale)
ROLLOUTS = {
    "paper_residual": ("paper", "residual", 2, 750, 50, 0.0),
    "paper_residual_velocity": ("paper", "residual_velocity", 3, 250, 25, 0.3),
    "paper_wrench": ("paper", "wrench", 5, 400, 40, 0.05),
    "combined_mismatch_residual_velocity": ("combined_mismatch", "residual_velocity", 2, 250, 25, 0.3),
    "gusty_wind_wrench": ("gusty_wind", "wrench", 3, 300, 30, 0.05),
    "swarm9_residual": ("swarm9", "residual", 2, 100, 10, 0.2),
}


def rollouts() -> dict[str, np.ndarray]:
    """Every rollout's states at the snapshots, its final observation and termination flags.

    (Rewards are left out: the reward is a function of the recorded signals, checked against
    its definition by ``tests/envs/test_signals.py``.)"""
    import quadformation_env as qf
    from quadformation_env.envs import FormationSim

    out = {}
    for name, (scenario, mode, b, steps, every, scale) in ROLLOUTS.items():
        sc = qf.make_scenario(scenario)
        core = FormationSim(sc, b, action_mode=mode)
        core.reset([np.random.default_rng(100 + k) for k in range(b)])
        rng = np.random.default_rng(7)
        snaps = []
        for s in range(steps):
            if mode == "wrench":
                a = core.hover_action() + scale * rng.standard_normal((b, sc.n, core.action_dim))
            else:
                a = scale * rng.standard_normal((b, sc.n, core.action_dim))
            r = core.step(a)
            if (s + 1) % every == 0:
                snaps.append(core.state().copy())
        out[f"{name}/x"] = np.stack(snaps)
        out[f"{name}/obs"] = r.obs.copy()
        out[f"{name}/terminated"] = r.terminated.copy()
    return out


if __name__ == "__main__":
    np.savez_compressed(FIXTURE, **rollouts())
    print("wrote", FIXTURE)
