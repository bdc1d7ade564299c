"""The prescribed-performance funnel of ``docs/controller.md`` §4, one implementation.

Every edge's ``l_ij = |p_i - p_j|^2 - d_ij^2`` (m^2) is to stay inside ``(L(t), U(t))``::

    L(t) = -[(L0 - L_inf) e^{-a t} + L_inf]      U(t) = (U0 - U_inf) e^{-a t} + U_inf

with the parameters packed as ``funnel = (L0, L_inf, U0, U_inf, a)`` (``Scenario.funnel``'s
``as_array``). :func:`funnel_bounds` is the only place these formulas are written: the
integrator's constraint check, the observation, the expert and ``Funnel.bounds`` (host side)
all call it. It is inlined into each calling kernel, so it is rounded with that kernel's own
floating-point flags.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ["funnel_bounds", "funnel_bounds_at"]


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath=False)
def funnel_bounds(funnel, t):
    """``(L, U, L_dot, U_dot)`` at time ``t`` (s): the walls in m^2 and their rates in m^2/s.

    ``funnel``: ``(5,)`` float64 ``(L0, L_inf, U0, U_inf, a)`` (m^2, m^2, m^2, m^2, 1/s).
    """
    e = math.exp(-funnel[4] * t)
    lower = -((funnel[0] - funnel[1]) * e + funnel[1])
    upper = (funnel[2] - funnel[3]) * e + funnel[3]
    lower_dot = funnel[4] * (funnel[0] - funnel[1]) * e
    upper_dot = -funnel[4] * (funnel[2] - funnel[3]) * e
    return lower, upper, lower_dot, upper_dot


@nb.njit(cache=True, error_model="numpy", fastmath=False)
def funnel_bounds_at(funnel, t):
    """:func:`funnel_bounds`' ``(L, U)`` at every time of ``t`` (``(T,)`` s): two ``(T,)`` arrays, m^2."""
    lower = np.empty(t.shape[0])
    upper = np.empty(t.shape[0])
    for k in range(t.shape[0]):
        lower[k], upper[k], _, _ = funnel_bounds(funnel, t[k])
    return lower, upper
