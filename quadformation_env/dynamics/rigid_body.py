"""The compiled hot path: RK4 of the swarm's rigid-body model over one control step.

Plant (``controller.md`` §2, ENU form of the paper's eqs. 4-9), for vehicle ``i``::

    p' = v
    m v' = -m g e3 + f R e3 + Delta_x(t)             (Delta_x in world axes, N)
    q' = 1/2 q (x) [0, Omega]                        (R = R(q), body to world)
    J Omega' = -Omega x J Omega + tau + Delta_Omega(t)  (body axes, N m)

The packed state of one vehicle is 13 numbers ``[p (3, m), v (3, m/s), q (4, [w,x,y,z]),
Omega (3, rad/s)]``; a swarm batch is ``x`` of shape ``(B, N, 13)``.

:func:`integrate` runs ``n_sub`` fixed RK4 steps of ``sim_dt`` with the wrench held (zero-order
hold over the control step), re-normalises the quaternion after every step and evaluates
the constraints of ``controller.md`` §10 on the true state after every step, keeping the
worst value of each over the control step.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .vehicle import GRAVITY

STATE_SIZE = 13
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DIVERGED = 2

__all__ = ["STATE_SIZE", "POS", "VEL", "QUAT", "OMEGA", "integrate", "funnel_bounds", "pack_state"]


def pack_state(pos: np.ndarray, vel: np.ndarray, quat: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Pack ``(..., 3), (..., 3), (..., 4), (..., 3)`` into the ``(..., 13)`` state layout."""
    return np.ascontiguousarray(np.concatenate([pos, vel, quat, omega], axis=-1), dtype=np.float64)


@nb.njit(cache=True, inline="always")
def funnel_bounds(t: float, funnel: np.ndarray) -> tuple[float, float]:
    """``(L(t), U(t))`` of ``controller.md`` §4 from ``funnel = (L0, Linf, U0, Uinf, a)``."""
    e = np.exp(-funnel[4] * t)
    return -((funnel[0] - funnel[1]) * e + funnel[1]), (funnel[2] - funnel[3]) * e + funnel[3]


@nb.njit(cache=True, inline="always")
def _deriv(x, f, tau, m, jm, jinv, d, out):
    """Time derivative of one vehicle's 13-state; writes ``out``."""
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    # b3 = R e3 from the quaternion.
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    out[0], out[1], out[2] = x[3], x[4], x[5]
    out[3] = (f * b3x + d[0]) / m
    out[4] = (f * b3y + d[1]) / m
    out[5] = (f * b3z + d[2]) / m - GRAVITY
    out[6] = 0.5 * (-qx * wx - qy * wy - qz * wz)
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[8] = 0.5 * (qw * wy - qx * wz + qz * wx)
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
    # J Omega and the gyroscopic term.
    jw0 = jm[0, 0] * wx + jm[0, 1] * wy + jm[0, 2] * wz
    jw1 = jm[1, 0] * wx + jm[1, 1] * wy + jm[1, 2] * wz
    jw2 = jm[2, 0] * wx + jm[2, 1] * wy + jm[2, 2] * wz
    r0 = -(wy * jw2 - wz * jw1) + tau[0] + d[3]
    r1 = -(wz * jw0 - wx * jw2) + tau[1] + d[4]
    r2 = -(wx * jw1 - wy * jw0) + tau[2] + d[5]
    out[10] = jinv[0, 0] * r0 + jinv[0, 1] * r1 + jinv[0, 2] * r2
    out[11] = jinv[1, 0] * r0 + jinv[1, 1] * r1 + jinv[1, 2] * r2
    out[12] = jinv[2, 0] * r0 + jinv[2, 1] * r1 + jinv[2, 2] * r2


@nb.njit(cache=True)
def integrate(
    x,
    wrench,
    mass,
    inertia,
    inertia_inv,
    dist,
    t0,
    sim_dt,
    n_sub,
    edges,
    edge_d,
    funnel,
    limits,
    min_pair_dist,
    max_edge_len,
    funnel_margin,
    min_b3z,
    status,
    accumulate=False,
):
    """Advance every swarm by ``n_sub`` RK4 steps of ``sim_dt`` and check the constraints.

    Args:
        x: ``(B, N, 13)`` state, updated in place. A swarm whose state turns non-finite or
            diverges is restored to its state at the start of the call and flagged.
        wrench: ``(B, N, 4)`` held input ``[f (N), tau (3, N m, body)]``, already saturated.
        mass: ``(B, N)`` kg. inertia, inertia_inv: ``(B, N, 3, 3)`` kg m^2 and its inverse.
        dist: ``(B, 2 n_sub + 1, N, 6)`` disturbance at the RK4 stage times
            ``t0 + k sim_dt / 2``: world force (N) and body torque (N m).
        t0: ``(B,)`` time of each swarm at the start of the call, s.
        sim_dt: Physics step, s. n_sub: Number of physics steps.
        edges: ``(E, 2)`` int64 formation edges. edge_d: ``(E,)`` desired distances, m.
        funnel: ``(5,)`` ``(L0, Linf, U0, Uinf, a)`` of ``controller.md`` §4.
        limits: ``(2,)`` divergence limits ``(|v| max in m/s, |Omega| max in rad/s)``.
        min_pair_dist: ``(B, N)`` out: minimum distance of each vehicle to any other, m.
        max_edge_len: ``(B, E)`` out: maximum edge length, m.
        funnel_margin: ``(B, E)`` out: minimum over the step of the edge's distance to the
            nearer funnel wall, ``min(|p_ij| - sqrt(d^2 + L), sqrt(d^2 + U) - |p_ij|)``, m;
            negative outside the funnel.
        min_b3z: ``(B, N)`` out: minimum of ``b3_z = cos(phi) cos(theta)``.
        status: ``(B,)`` int64 out: 0 ok, 1 non-finite state, 2 diverged.
        accumulate: If True, the extremes and the status carry on from their values on
            entry (several control samples aggregated into one agent step) instead of being
            re-initialised.
    """
    nb_, n = x.shape[0], x.shape[1]
    ne = edges.shape[0]
    h = sim_dt
    k1 = np.empty(STATE_SIZE)
    k2 = np.empty(STATE_SIZE)
    k3 = np.empty(STATE_SIZE)
    k4 = np.empty(STATE_SIZE)
    xs = np.empty(STATE_SIZE)
    x_start = np.empty((n, STATE_SIZE))
    for b in range(nb_):
        x_start[:, :] = x[b]
        if not accumulate:
            status[b] = STATUS_OK
            for i in range(n):
                min_pair_dist[b, i] = np.inf
                min_b3z[b, i] = np.inf
            for e in range(ne):
                max_edge_len[b, e] = 0.0
                funnel_margin[b, e] = np.inf
        elif status[b] != STATUS_OK:
            continue
        for s in range(n_sub):
            for i in range(n):
                xi = x[b, i]
                f = wrench[b, i, 0]
                tau = wrench[b, i, 1:4]
                m = mass[b, i]
                jm = inertia[b, i]
                ji = inertia_inv[b, i]
                _deriv(xi, f, tau, m, jm, ji, dist[b, 2 * s, i], k1)
                for k in range(STATE_SIZE):
                    xs[k] = xi[k] + 0.5 * h * k1[k]
                _deriv(xs, f, tau, m, jm, ji, dist[b, 2 * s + 1, i], k2)
                for k in range(STATE_SIZE):
                    xs[k] = xi[k] + 0.5 * h * k2[k]
                _deriv(xs, f, tau, m, jm, ji, dist[b, 2 * s + 1, i], k3)
                for k in range(STATE_SIZE):
                    xs[k] = xi[k] + h * k3[k]
                _deriv(xs, f, tau, m, jm, ji, dist[b, 2 * s + 2, i], k4)
                for k in range(STATE_SIZE):
                    xi[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
                qn = np.sqrt(xi[6] * xi[6] + xi[7] * xi[7] + xi[8] * xi[8] + xi[9] * xi[9])
                for k in range(6, 10):
                    xi[k] /= qn
            # Constraint checks on the true state after this physics step (controller.md §10).
            bad = False
            for i in range(n):
                xi = x[b, i]
                for k in range(STATE_SIZE):
                    if not np.isfinite(xi[k]):
                        bad = True
                if bad:
                    break
                v2 = xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5]
                w2 = xi[10] * xi[10] + xi[11] * xi[11] + xi[12] * xi[12]
                if v2 > limits[0] * limits[0] or w2 > limits[1] * limits[1]:
                    status[b] = STATUS_DIVERGED
                b3z = 1.0 - 2.0 * (xi[7] * xi[7] + xi[8] * xi[8])
                if b3z < min_b3z[b, i]:
                    min_b3z[b, i] = b3z
            if bad:
                status[b] = STATUS_NONFINITE
            if status[b] != STATUS_OK:
                x[b] = x_start
                break
            for i in range(n):
                for j in range(i + 1, n):
                    dx = x[b, i, 0] - x[b, j, 0]
                    dy = x[b, i, 1] - x[b, j, 1]
                    dz = x[b, i, 2] - x[b, j, 2]
                    dd = np.sqrt(dx * dx + dy * dy + dz * dz)
                    if dd < min_pair_dist[b, i]:
                        min_pair_dist[b, i] = dd
                    if dd < min_pair_dist[b, j]:
                        min_pair_dist[b, j] = dd
            lo, up = funnel_bounds(t0[b] + (s + 1) * h, funnel)
            for e in range(ne):
                i, j = edges[e, 0], edges[e, 1]
                dx = x[b, i, 0] - x[b, j, 0]
                dy = x[b, i, 1] - x[b, j, 1]
                dz = x[b, i, 2] - x[b, j, 2]
                dd = np.sqrt(dx * dx + dy * dy + dz * dz)
                if dd > max_edge_len[b, e]:
                    max_edge_len[b, e] = dd
                d2 = edge_d[e] * edge_d[e]
                mlo = dd - np.sqrt(max(d2 + lo, 0.0))
                mup = np.sqrt(d2 + up) - dd
                mm = min(mlo, mup)
                if mm < funnel_margin[b, e]:
                    funnel_margin[b, e] = mm
