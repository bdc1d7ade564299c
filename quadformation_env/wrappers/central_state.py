"""The agent-relative global state a centralised critic sees (MAPPO), from ``FormationSim.state()``.

For agent ``i`` of a swarm of ``N`` the feature vector has ``18 N + 6`` numbers
(:func:`central_state_dim`), float32:

==========================  =====================================================================
``[18 k : 18 k + 18]``      vehicle ``j = (i + k) mod N`` (``k = 0`` is agent ``i`` itself): its
                            position minus agent ``i``'s (3, m, world frame), velocity (3, m/s,
                            world frame), rotation matrix body-to-world (9, row-major), body rates
                            (3, rad/s, body frame)
``[18 N : 18 N + 3]``       the target's position minus agent ``i``'s (m, world frame)
``[18 N + 3 : 18 N + 6]``   the target's velocity (m/s, world frame)
==========================  =====================================================================

The vehicles are rolled so that the agent itself comes first, and positions are taken
relative to it, so one shared critic sees each agent's situation from that agent (the
same function for every agent, as parameter sharing needs). The clock of ``state()`` is
left out, as the training adapter leaves it out of the observation by default.
"""

from __future__ import annotations

import numpy as np

__all__ = ["agent_relative_state", "central_state_dim"]


def central_state_dim(n: int) -> int:
    """Length of one agent's feature vector for a swarm of ``n`` vehicles: ``18 n + 6``."""
    return 18 * int(n) + 6


def agent_relative_state(state: np.ndarray, n: int) -> np.ndarray:
    """Agent-relative features ``(B, N, 18 N + 6)`` float32 of global states ``(B, 18 N + 7)``.

    Args:
        state: ``FormationSim.state()`` rows (vehicle-major, 18 numbers per vehicle, then the
            target's position and velocity, then the time).
        n: Vehicles per swarm ``N``.
    """
    state = np.asarray(state, dtype=np.float64)
    b = state.shape[0]
    if state.shape != (b, 18 * n + 7):
        raise ValueError(f"state must have shape (B, {18 * n + 7}) for N = {n}, got {state.shape}")
    veh = state[:, : 18 * n].reshape(b, n, 18)
    pos = veh[..., 0:3]  # (B, N, 3)
    order = (np.arange(n)[:, None] + np.arange(n)[None, :]) % n  # order[i, k] = (i + k) mod N
    rolled = veh[:, order]  # (B, N_i, N_k, 18)
    rolled[..., 0:3] -= pos[:, :, None, :]
    out = np.empty((b, n, central_state_dim(n)), dtype=np.float32)
    out[..., : 18 * n] = rolled.reshape(b, n, 18 * n)
    out[..., 18 * n : 18 * n + 3] = state[:, None, 18 * n : 18 * n + 3] - pos
    out[..., 18 * n + 3 : 18 * n + 6] = state[:, None, 18 * n + 3 : 18 * n + 6]
    return out
