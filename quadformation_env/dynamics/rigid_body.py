"""The compiled hot path: RK4 of the swarm's rigid-body model over one control step.

Plant (``docs/controller.md`` §2, ENU form of the paper's eqs. 4-9), for vehicle ``i``::

    p' = v
    m v' = -m g e3 + f R e3 + Delta_x(t)             (Delta_x in world axes, N)
    q' = 1/2 q (x) [0, Omega]                        (R = R(q), body to world)
    J Omega' = -Omega x J Omega + tau + Delta_Omega(t)  (body axes, N m)

The packed state of one vehicle is 13 numbers ``[p (3, m), v (3, m/s), q (4, [w,x,y,z]),
Omega (3, rad/s)]``; a swarm batch is ``x`` of shape ``(B, N, 13)``.

:func:`integrate` runs ``n_sub`` fixed RK4 steps of ``sim_dt`` with the wrench held (zero-order
hold over the control step), re-normalises the quaternion after every step and evaluates
the constraints of ``docs/controller.md`` §10 on the true state after every step, keeping the
worst value of each over the control step. It is the ideal-actuator path (the paper's
Assumption 5), used whenever no actuator or air model is on.

:func:`integrate_actuated` is the same integrator with the actuator models of
:mod:`quadformation_env.dynamics.actuators` (command latency, the body-rate loop, rotor
allocation and limits, exact first-order lag, a per-vehicle plant mixer) and the wind of
:mod:`quadformation_env.dynamics.wind`: quadratic drag on the air-relative velocity,
evaluated inside every RK4 stage, plus a constant world force::

    m v' = -m g e3 + f R e3 + Delta_x(t) + F_w - 1/2 rho C_d A |v - w| (v - w)

One RK4 driver serves both (:func:`_make_integrator`, compiled once per variant): it holds
the vehicles in a blocked structure-of-arrays workspace (8 vehicles a block, one row per
quantity, a group of at most about 256 vehicles at a time) and steps a block's vehicles in
one loop without calls, branches or run-time offsets, which the compiler vectorises across
vehicles, each vehicle by one RK4 function on scalars (:func:`_rk4_vehicle` of the plant
model :func:`_rates`: tuples in and out, so the numbers live in registers); the state is
copied back to ``x`` after every step for the constraint checks below (one implementation of
each). :func:`integrate_actuated`'s actuators are a stage in front of every RK4 step
(:func:`_actuate`, per vehicle: they branch) that writes the wrench at the three RK4 stage
times into the workspace; :func:`integrate` holds one wrench over the call. With every
actuator option off the two give the same numbers, bit for bit.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .._borrow import borrow
from .._finite import all_finite
from .actuators import MODE_CTBR, MODE_ROTOR
from .funnel import funnel_bounds
from .vehicle import GRAVITY

STATE_SIZE = 13
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
OMEGA = slice(10, 13)

# The integrators' blocked structure-of-arrays workspace (_make_integrator): _LANES vehicles per block
_LANES = 8  # two AVX2 vectors of float64
_GROUP_VEHICLES = 256  # about how many vehicles the workspace holds at a time (110-135 KB)

STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_DIVERGED = 2

__all__ = [
    "STATE_SIZE", "POS", "VEL", "QUAT", "OMEGA", "integrate", "integrate_actuated", "pack_state",
]


def pack_state(pos: np.ndarray, vel: np.ndarray, quat: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Pack ``(..., 3), (..., 3), (..., 4), (..., 3)`` into the ``(..., 13)`` state layout."""
    return np.ascontiguousarray(np.concatenate([pos, vel, quat, omega], axis=-1), dtype=np.float64)


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _rates(s, f, tau, m, jm, ji, d, kd, air):
    """Time derivative of one vehicle's 13-state: the plant model, on scalars.

    ``s``: the state as a 13-tuple; ``f`` (N); ``tau`` (3-tuple, N m, body); ``m`` (kg);
    ``jm``, ``ji``: the inertia (kg m^2) and its inverse as row-major 9-tuples; ``d``: the
    disturbance 6-tuple (world force, N; body torque, N m); ``kd = 1/2 rho C_d A`` (kg/m) and
    ``air`` (3-tuple, m/s, world) give the quadratic drag, ``kd = 0`` skips it. Returns the
    13-tuple of ``s'``. Tuples in and out, so that a loop over vehicles in the
    structure-of-arrays kernel keeps everything in registers and vectorises.
    """
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    wx, wy, wz = s[10], s[11], s[12]
    # b3 = R e3 from the quaternion.
    b3x = 2.0 * (qx * qz + qw * qy)
    b3y = 2.0 * (qy * qz - qw * qx)
    b3z = 1.0 - 2.0 * (qx * qx + qy * qy)
    fx = f * b3x + d[0]
    fy = f * b3y + d[1]
    fz = f * b3z + d[2]
    if kd > 0.0:  # quadratic drag on the air-relative velocity
        rx, ry, rz = s[3] - air[0], s[4] - air[1], s[5] - air[2]
        c = kd * np.sqrt(rx * rx + ry * ry + rz * rz)
        fx -= c * rx
        fy -= c * ry
        fz -= c * rz
    # J Omega and the gyroscopic term.
    jw0 = jm[0] * wx + jm[1] * wy + jm[2] * wz
    jw1 = jm[3] * wx + jm[4] * wy + jm[5] * wz
    jw2 = jm[6] * wx + jm[7] * wy + jm[8] * wz
    r0 = -(wy * jw2 - wz * jw1) + tau[0] + d[3]
    r1 = -(wz * jw0 - wx * jw2) + tau[1] + d[4]
    r2 = -(wx * jw1 - wy * jw0) + tau[2] + d[5]
    return (s[3], s[4], s[5], fx / m, fy / m, fz / m - GRAVITY,
            0.5 * (-qx * wx - qy * wy - qz * wz),
            0.5 * (qw * wx + qy * wz - qz * wy),
            0.5 * (qw * wy - qx * wz + qz * wx),
            0.5 * (qw * wz + qx * wy - qy * wx),
            ji[0] * r0 + ji[1] * r1 + ji[2] * r2,
            ji[3] * r0 + ji[4] * r1 + ji[5] * r2,
            ji[6] * r0 + ji[7] * r1 + ji[8] * r2)  # fmt: skip


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _lanes13(w, o):
    """Rows 0..12 of lane ``o`` of a blocked workspace (row stride ``_LANES``) as a tuple."""
    return (w[o + 0 * _LANES], w[o + 1 * _LANES], w[o + 2 * _LANES], w[o + 3 * _LANES], w[o + 4 * _LANES],
            w[o + 5 * _LANES], w[o + 6 * _LANES], w[o + 7 * _LANES], w[o + 8 * _LANES], w[o + 9 * _LANES],
            w[o + 10 * _LANES], w[o + 11 * _LANES], w[o + 12 * _LANES])


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _lanes9(w, o):
    return (w[o + 0 * _LANES], w[o + 1 * _LANES], w[o + 2 * _LANES], w[o + 3 * _LANES], w[o + 4 * _LANES],
            w[o + 5 * _LANES], w[o + 6 * _LANES], w[o + 7 * _LANES], w[o + 8 * _LANES])


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _lanes6(w, o):
    return (w[o + 0 * _LANES], w[o + 1 * _LANES], w[o + 2 * _LANES], w[o + 3 * _LANES], w[o + 4 * _LANES],
            w[o + 5 * _LANES])


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _store13(w, o, y, inv_qn):
    """Store the 13-state ``y`` into lane ``o``, its quaternion multiplied by ``inv_qn``."""
    w[o + 0 * _LANES] = y[0]
    w[o + 1 * _LANES] = y[1]
    w[o + 2 * _LANES] = y[2]
    w[o + 3 * _LANES] = y[3]
    w[o + 4 * _LANES] = y[4]
    w[o + 5 * _LANES] = y[5]
    w[o + 6 * _LANES] = y[6] * inv_qn
    w[o + 7 * _LANES] = y[7] * inv_qn
    w[o + 8 * _LANES] = y[8] * inv_qn
    w[o + 9 * _LANES] = y[9] * inv_qn
    w[o + 10 * _LANES] = y[10]
    w[o + 11 * _LANES] = y[11]
    w[o + 12 * _LANES] = y[12]


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _rk4_sum(x, a, k1, k2, k3, k4):
    """``x + a (k1 + 2 k2 + 2 k3 + k4)`` for 13-tuples (the RK4 update, ``a = h / 6``)."""
    return (x[0] + a * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
            x[1] + a * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
            x[2] + a * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
            x[3] + a * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
            x[4] + a * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
            x[5] + a * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
            x[6] + a * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
            x[7] + a * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
            x[8] + a * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
            x[9] + a * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9]),
            x[10] + a * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10]),
            x[11] + a * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11]),
            x[12] + a * (k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12]))


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _rk4_vehicle(x, f, tau0, tau1, tau2, m, jm, ji, d0, d1, d2, kd, air, h):
    """One RK4 step ``h`` of one vehicle (tuples in, tuples out; see :func:`_rates`).

    ``f`` (3-tuple) and ``tau0 .. tau2`` are the thrust and torque at the stage times
    ``t, t + h/2, t + h``, ``d0 .. d2`` the disturbance there. Returns the new state (its
    quaternion not yet normalised) and ``1 / |q|``. Both kernels step their vehicles with
    this, so with every actuator option neutral they give the same numbers."""
    k1 = _rates(x, f[0], tau0, m, jm, ji, d0, kd, air)
    k2 = _rates(_stage(x, 0.5 * h, k1), f[1], tau1, m, jm, ji, d1, kd, air)
    k3 = _rates(_stage(x, 0.5 * h, k2), f[1], tau1, m, jm, ji, d1, kd, air)
    k4 = _rates(_stage(x, h, k3), f[2], tau2, m, jm, ji, d2, kd, air)
    y = _rk4_sum(x, h / 6.0, k1, k2, k3, k4)
    return y, 1.0 / np.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _stage(x, a, k):
    """``x + a k`` for 13-tuples (an RK4 stage's state)."""
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3], x[4] + a * k[4], x[5] + a * k[5],
            x[6] + a * k[6], x[7] + a * k[7], x[8] + a * k[8], x[9] + a * k[9], x[10] + a * k[10],
            x[11] + a * k[11], x[12] + a * k[12])  # fmt: skip


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _begin(b, n, ne, accumulate, status, min_pair_dist, min_b3z, max_edge_len, funnel_margin):
    """Re-initialise swarm ``b``'s extremes (unless accumulating); False if it is to be skipped."""
    if not accumulate:
        status[b] = STATUS_OK
        for i in range(n):
            min_pair_dist[b, i] = np.inf
            min_b3z[b, i] = np.inf
        for e in range(ne):
            max_edge_len[b, e] = 0.0
            funnel_margin[b, e] = np.inf
        return True
    return status[b] == STATUS_OK


@nb.njit(cache=True, error_model="numpy", fastmath=False)
def _tilt_cosine(qx, qy):
    """``b3_z = 1 - 2 (q_x^2 + q_y^2) = cos(phi) cos(theta)`` of a unit quaternion, every
    operation rounded on its own, so that the reported tilt margin does not depend on which
    product a calling kernel's ``contract`` fuses (it did, by 1 ulp, with the compile order
    and the batch). Not inlined by numba, and ``fastmath=False`` given explicitly: a function
    that leaves ``fastmath`` unset inherits its caller's (numba's ``inherit_if_not_set``), so
    it was compiled with ``contract`` or without depending on which kernel compiled it first
    in a process, and a process that loaded the kernels from the cache could report a margin
    1 ulp away from the process that had compiled them."""
    return 1.0 - 2.0 * (qx * qx + qy * qy)


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _check_state(x, b, n, limits, min_b3z, status):
    """Finite, diverged, min b3_z after one physics step; returns False on a numerical failure."""
    bad = False
    for i in range(n):
        if not all_finite(x[b, i], 0, STATE_SIZE):
            bad = True
            break
        v2 = x[b, i, 3] * x[b, i, 3] + x[b, i, 4] * x[b, i, 4] + x[b, i, 5] * x[b, i, 5]
        w2 = x[b, i, 10] * x[b, i, 10] + x[b, i, 11] * x[b, i, 11] + x[b, i, 12] * x[b, i, 12]
        if v2 > limits[0] * limits[0] or w2 > limits[1] * limits[1]:
            status[b] = STATUS_DIVERGED
        b3z = _tilt_cosine(x[b, i, 7], x[b, i, 8])
        if b3z < min_b3z[b, i]:
            min_b3z[b, i] = b3z
    if bad:
        status[b] = STATUS_NONFINITE
    return status[b] == STATUS_OK


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _check_geometry(x, b, n, t_after, edges, edge_d, funnel, min_pair_dist, max_edge_len, funnel_margin):
    ne = edges.shape[0]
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
    lo, up, _, _ = funnel_bounds(funnel, t_after)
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


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _matvec4(m, v, out):
    for r in range(4):
        out[r] = m[r, 0] * v[0] + m[r, 1] * v[1] + m[r, 2] * v[2] + m[r, 3] * v[3]


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _scale_to_fit(base, part, lo, hi):
    """Largest ``lam`` in [0, 1] with ``lo <= base + lam part <= hi`` for every channel (base inside)."""
    lam = 1.0
    for k in range(4):
        if part[k] > 0.0:
            lam = min(lam, max(hi[k] - base[k], 0.0) / part[k])
        elif part[k] < 0.0:
            lam = min(lam, min(lo[k] - base[k], 0.0) / part[k])
    return lam


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _allocate(alloc, wd, lo, hi, s_f, s_rp, s_y, out):
    """Rotor allocation with the saturation rule of ``dynamics.actuators``.

    ``out = alloc wd`` when that is within ``[lo, hi]``; otherwise thrust first (clipped so
    that the collective share fits), then the roll/pitch torque scaled by the largest factor
    that fits, then the yaw torque scaled into the room left. Finally clipped (rounding only).
    """
    f_lo, f_hi = -np.inf, np.inf
    for k in range(4):
        a0 = alloc[k, 0]
        if a0 > 0.0:
            f_lo = max(f_lo, lo[k] / a0)
            f_hi = min(f_hi, hi[k] / a0)
    f = min(max(wd[0], f_lo), f_hi)
    for k in range(4):
        s_f[k] = alloc[k, 0] * f
        s_rp[k] = alloc[k, 1] * wd[1] + alloc[k, 2] * wd[2]
        s_y[k] = alloc[k, 3] * wd[3]
    lam = _scale_to_fit(s_f, s_rp, lo, hi)
    for k in range(4):
        s_f[k] += lam * s_rp[k]
    lam = _scale_to_fit(s_f, s_y, lo, hi)
    for k in range(4):
        out[k] = min(max(s_f[k] + lam * s_y[k], lo[k]), hi[k])


@nb.njit(cache=True, inline="always", error_model="numpy", fastmath={"contract"})
def _actuate(x, b, i, s, cmd, dist, act, scratch, w, o, w_wrench, w_dist):
    """The actuator stage of vehicle ``(b, i)`` for physics step ``s``: writes the plant
    wrench at the RK4 stage times ``t, t + h/2, t + h`` into rows ``w_wrench + 4 st + k`` of
    lane ``o`` of the workspace ``w`` (``st`` the stage, ``k`` = f, tau_x, tau_y, tau_z) and the
    disturbance plus the constant wind force into rows ``w_dist + 6 st + c``.

    ``act``: :func:`integrate_actuated`'s actuator arguments as one tuple, in its order
    (``mode`` .. ``wrench_out``); ``scratch``: ``(12, 4)`` work rows. Updates the lag states,
    the latency ring (not its position) and ``wrench_out``. The body-rate loop reads the
    state at the start of the step from ``x``.
    """
    mode, use_mixer, alloc, mix, c_lo, c_hi, lag_half = act[0], act[1], act[2], act[3], act[4], act[5], act[6]
    c_state, ring, ring_pos, rate_kp, j_nom, tau_lim = act[7], act[8], act[9], act[10], act[11], act[12]
    ext_force, wrench_out = act[15], act[16]
    u, wd, cc, sf, srp, sy = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4], scratch[5]
    c0, c1, c2, w0, w1, w2 = scratch[6], scratch[7], scratch[8], scratch[9], scratch[10], scratch[11]
    depth = ring.shape[2]
    # Latency: the setpoint applied now is the one commanded `depth` steps ago.
    if depth > 0:
        p = ring_pos[b]
        for k in range(4):
            u[k] = ring[b, i, p, k]
            ring[b, i, p, k] = cmd[b, i, k]
    else:
        for k in range(4):
            u[k] = cmd[b, i, k]
    # Desired wrench (or channels).
    if mode == MODE_CTBR:
        jm = j_nom[b, i]
        wx, wy, wz = x[b, i, 10], x[b, i, 11], x[b, i, 12]
        e0 = rate_kp[0] * (u[1] - wx)
        e1 = rate_kp[1] * (u[2] - wy)
        e2 = rate_kp[2] * (u[3] - wz)
        jw0 = jm[0, 0] * wx + jm[0, 1] * wy + jm[0, 2] * wz
        jw1 = jm[1, 0] * wx + jm[1, 1] * wy + jm[1, 2] * wz
        jw2 = jm[2, 0] * wx + jm[2, 1] * wy + jm[2, 2] * wz
        t_0 = jm[0, 0] * e0 + jm[0, 1] * e1 + jm[0, 2] * e2 + (wy * jw2 - wz * jw1)
        t_1 = jm[1, 0] * e0 + jm[1, 1] * e1 + jm[1, 2] * e2 + (wz * jw0 - wx * jw2)
        t_2 = jm[2, 0] * e0 + jm[2, 1] * e1 + jm[2, 2] * e2 + (wx * jw1 - wy * jw0)
        wd[0] = u[0]
        wd[1] = min(max(t_0, -tau_lim[b, i, 0]), tau_lim[b, i, 0])
        wd[2] = min(max(t_1, -tau_lim[b, i, 1]), tau_lim[b, i, 1])
        wd[3] = min(max(t_2, -tau_lim[b, i, 2]), tau_lim[b, i, 2])
    else:
        for k in range(4):
            wd[k] = u[k]
    # Allocation and the channel limits.
    if use_mixer and mode != MODE_ROTOR:
        _allocate(alloc[b, i], wd, c_lo[b, i], c_hi[b, i], sf, srp, sy, cc)
    else:
        for k in range(4):
            cc[k] = min(max(wd[k], c_lo[b, i, k]), c_hi[b, i, k])
    # Exact first-order lag at the stage times 0, h/2, h.
    eh = lag_half[b, i]
    for k in range(4):
        if eh > 0.0:
            c0[k] = c_state[b, i, k]
            c1[k] = cc[k] + (c0[k] - cc[k]) * eh
            c2[k] = cc[k] + (c0[k] - cc[k]) * (eh * eh)
        else:
            c0[k] = cc[k]
            c1[k] = cc[k]
            c2[k] = cc[k]
        c_state[b, i, k] = c2[k]
    if use_mixer:
        _matvec4(mix[b, i], c0, w0)
        _matvec4(mix[b, i], c1, w1)
        _matvec4(mix[b, i], c2, w2)
    else:
        for k in range(4):
            w0[k] = c0[k]
            w1[k] = c1[k]
            w2[k] = c2[k]
    for k in range(4):
        w[o + (w_wrench + k) * _LANES] = w0[k]
        w[o + (w_wrench + 4 + k) * _LANES] = w1[k]
        w[o + (w_wrench + 8 + k) * _LANES] = w2[k]
        wrench_out[b, i, k] = w2[k]
    for st in range(3):
        for c in range(6):
            f_ext = ext_force[b, i, c] if c < 3 else 0.0
            w[o + (w_dist + 6 * st + c) * _LANES] = dist[b, 2 * s + st, i, c] + f_ext


def _make_integrator(staged: bool):
    """The RK4 driver of :func:`integrate` (``staged=False``: the wrench held over the call,
    no air) and of :func:`integrate_actuated` (``staged=True``: :func:`_actuate` in front of
    every RK4 step, its wrench per stage time, drag on the air-relative velocity).

    Both step every vehicle by :func:`_rk4_vehicle` on a blocked structure-of-arrays
    workspace: vehicle ``r = (b - b0) N + i`` of a group of swarms is lane ``r % _LANES`` of
    block ``r // _LANES``, and row ``k`` of a block holds quantity ``k`` of its lanes (rows
    below). The RK4 loop over a block's lanes has no calls or branches and constant offsets
    between its loads and stores, so the compiler vectorises it across vehicles. ``staged`` is
    a constant of the compiled code: the branches on it are removed before typing, and the
    two kernels are compiled (and cached) apart.
    """
    # Workspace rows (compile-time constants of the kernels below).
    w_wrench = STATE_SIZE  # f, tau (4), held; staged: at t, t + h/2, t + h (12)
    w_mass = w_wrench + (12 if staged else 4)
    w_j = w_mass + 1  # inertia, row-major (9)
    w_jinv = w_j + 9  # its inverse (9)
    w_dist = w_jinv + 9  # the disturbance at the three stage times of the current step (6 each)
    w_drag = w_dist + 18  # staged: 1/2 rho C_d A, then the air velocity (3)
    w_stride = (w_drag + (4 if staged else 0)) * _LANES  # numbers per block

    @nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
    def rk4_blocks(w, n_blk, h):
        """One RK4 step of ``h`` of every lane of the workspace ``w`` (``n_blk`` blocks of
        ``w_stride`` numbers), in place; the quaternion re-normalised.

        Every offset here is a compile-time constant: with a run-time block size or
        disturbance row the compiler cannot tell a lane's loads from the previous lane's
        stores, and the loop runs about four times slower (measured)."""
        for blk in range(n_blk):
            for lane in range(_LANES):
                o = blk * w_stride + lane
                xi = _lanes13(w, o)
                m = w[o + w_mass * _LANES]
                jm = _lanes9(w, o + w_j * _LANES)
                ji = _lanes9(w, o + w_jinv * _LANES)
                da = _lanes6(w, o + w_dist * _LANES)
                db = _lanes6(w, o + (w_dist + 6) * _LANES)
                dc = _lanes6(w, o + (w_dist + 12) * _LANES)
                if staged:
                    f = (w[o + w_wrench * _LANES], w[o + (w_wrench + 4) * _LANES], w[o + (w_wrench + 8) * _LANES])
                    tau0 = (w[o + (w_wrench + 1) * _LANES], w[o + (w_wrench + 2) * _LANES],
                            w[o + (w_wrench + 3) * _LANES])
                    tau1 = (w[o + (w_wrench + 5) * _LANES], w[o + (w_wrench + 6) * _LANES],
                            w[o + (w_wrench + 7) * _LANES])
                    tau2 = (w[o + (w_wrench + 9) * _LANES], w[o + (w_wrench + 10) * _LANES],
                            w[o + (w_wrench + 11) * _LANES])
                    kd = w[o + w_drag * _LANES]
                    air = (w[o + (w_drag + 1) * _LANES], w[o + (w_drag + 2) * _LANES], w[o + (w_drag + 3) * _LANES])
                    y, inv_qn = _rk4_vehicle(xi, f, tau0, tau1, tau2, m, jm, ji, da, db, dc, kd, air, h)
                else:
                    f0 = w[o + w_wrench * _LANES]
                    tau = (w[o + (w_wrench + 1) * _LANES], w[o + (w_wrench + 2) * _LANES],
                           w[o + (w_wrench + 3) * _LANES])
                    y, inv_qn = _rk4_vehicle(xi, (f0, f0, f0), tau, tau, tau, m, jm, ji, da, db, dc, 0.0,
                                             (0.0, 0.0, 0.0), h)
                _store13(w, o, y, inv_qn)

    @nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
    def run(x, u, mass, inertia, inertia_inv, dist, t0, sim_dt, n_sub, edges, edge_d, funnel, limits,
            min_pair_dist, max_edge_len, funnel_margin, min_b3z, status, accumulate, act):
        """:func:`integrate` (``u`` the held wrench, ``act`` unused) or :func:`integrate_actuated`
        (``u`` the setpoint, ``act`` its actuator arguments as one tuple: see :func:`_actuate`)."""
        nb_, n = x.shape[0], x.shape[1]
        ne = edges.shape[0]
        h = sim_dt
        group = max(1, _GROUP_VEHICLES // n)  # swarms per group, so that the workspace stays in cache
        n_blk_max = (min(group, nb_) * n + _LANES - 1) // _LANES
        w = np.empty(n_blk_max * w_stride)
        x_start = np.empty((min(group, nb_), n, STATE_SIZE))
        alive = np.empty(nb_, dtype=np.bool_)
        # borrowed (quadformation_env._borrow): the per-vehicle views skip atomic reference counting
        x, u, dist = borrow(x), borrow(u), borrow(dist)
        inertia, inertia_inv, mass, t0 = borrow(inertia), borrow(inertia_inv), borrow(mass), borrow(t0)
        # (the checks' arrays too: each inlined check otherwise takes and drops a reference to
        # each of them, atomically, per swarm and step)
        limits, min_b3z, status, edges = borrow(limits), borrow(min_b3z), borrow(status), borrow(edges)
        edge_d, funnel, min_pair_dist = borrow(edge_d), borrow(funnel), borrow(min_pair_dist)
        max_edge_len, funnel_margin = borrow(max_edge_len), borrow(funnel_margin)
        if staged:
            scratch = np.empty((12, 4))
            ring, ring_pos, drag_k, air = act[8], act[9], act[13], act[14]
            depth = ring.shape[2]
            act = (act[0], act[1], borrow(act[2]), borrow(act[3]), borrow(act[4]), borrow(act[5]), borrow(act[6]),
                   borrow(act[7]), borrow(ring), borrow(ring_pos), borrow(act[10]), borrow(act[11]), borrow(act[12]),
                   borrow(drag_k), borrow(air), borrow(act[15]), borrow(act[16]))
        for b in range(nb_):
            alive[b] = _begin(b, n, ne, accumulate, status, min_pair_dist, min_b3z, max_edge_len, funnel_margin)
        for b0 in range(0, nb_, group):
            b1 = min(b0 + group, nb_)
            nr = (b1 - b0) * n
            n_blk = (nr + _LANES - 1) // _LANES
            x_start[: b1 - b0] = x[b0:b1]
            if nr < n_blk * _LANES:  # the last block has padding lanes: zero it (contiguous), then gather
                w[(n_blk - 1) * w_stride : n_blk * w_stride] = 0.0
            r = 0
            for b in range(b0, b1):
                for i in range(n):
                    o = (r // _LANES) * w_stride + r % _LANES
                    for k in range(STATE_SIZE):  # indexed, not through views (see _check_state)
                        w[o + k * _LANES] = x[b, i, k]
                    if staged:
                        w[o + w_drag * _LANES] = drag_k[b, i]
                        for k in range(3):
                            w[o + (w_drag + 1 + k) * _LANES] = air[b, i, k]
                    else:
                        for k in range(4):
                            w[o + (w_wrench + k) * _LANES] = u[b, i, k]
                    w[o + w_mass * _LANES] = mass[b, i]
                    for k in range(3):
                        for c in range(3):
                            w[o + (w_j + 3 * k + c) * _LANES] = inertia[b, i, k, c]
                            w[o + (w_jinv + 3 * k + c) * _LANES] = inertia_inv[b, i, k, c]
                    r += 1
            for r in range(nr, n_blk * _LANES):  # padding lanes: a unit vehicle at rest
                o = (r // _LANES) * w_stride + r % _LANES
                w[o + 6 * _LANES] = 1.0
                w[o + w_mass * _LANES] = 1.0
                for k in range(3):
                    w[o + (w_j + 4 * k) * _LANES] = 1.0
                    w[o + (w_jinv + 4 * k) * _LANES] = 1.0
            for s in range(n_sub):
                if staged:  # the actuators of every live vehicle: its wrench and disturbance at the stage times
                    for b in range(b0, b1):
                        if not alive[b]:
                            continue
                        for i in range(n):
                            r = (b - b0) * n + i
                            _actuate(x, b, i, s, u, dist, act, borrow(scratch), borrow(w),
                                     (r // _LANES) * w_stride + r % _LANES, w_wrench, w_dist)
                        if depth > 0:
                            ring_pos[b] = (ring_pos[b] + 1) % depth
                else:
                    r = 0
                    for b in range(b0, b1):  # the disturbance at the step's stage times t, t + h/2, t + h
                        for i in range(n):
                            o = (r // _LANES) * w_stride + r % _LANES + w_dist * _LANES
                            for st in range(3):
                                for c in range(6):
                                    w[o + (6 * st + c) * _LANES] = dist[b, 2 * s + st, i, c]
                            r += 1
                rk4_blocks(w, n_blk, h)  # every vehicle, alive or not (a failed swarm is not written back)
                for b in range(b0, b1):
                    if not alive[b]:
                        continue
                    for i in range(n):
                        r = (b - b0) * n + i
                        o = (r // _LANES) * w_stride + r % _LANES
                        for k in range(STATE_SIZE):
                            x[b, i, k] = w[o + k * _LANES]
                    if not _check_state(x, b, n, limits, min_b3z, status):
                        x[b] = x_start[b - b0]
                        alive[b] = False
                        continue
                    _check_geometry(x, b, n, t0[b] + (s + 1) * h, edges, edge_d, funnel, min_pair_dist,
                                    max_edge_len, funnel_margin)

    return run


_integrate_held = _make_integrator(False)
_integrate_staged = _make_integrator(True)


@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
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
        funnel: ``(5,)`` ``(L0, Linf, U0, Uinf, a)`` of ``docs/controller.md`` §4.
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
    _integrate_held(x, wrench, mass, inertia, inertia_inv, dist, t0, sim_dt, n_sub, edges, edge_d, funnel, limits,
                    min_pair_dist, max_edge_len, funnel_margin, min_b3z, status, accumulate, None)


@nb.njit(cache=True, error_model="numpy", fastmath={"contract"})
def integrate_actuated(
    x,
    cmd,
    mode,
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
    accumulate,
    use_mixer,
    alloc,
    mix,
    c_lo,
    c_hi,
    lag_half,
    c_state,
    ring,
    ring_pos,
    rate_kp,
    j_nom,
    tau_lim,
    drag_k,
    air,
    ext_force,
    wrench_out,
):
    """:func:`integrate` with actuator dynamics and wind (``dynamics.actuators``, ``dynamics.wind``).

    Per physics step ``h`` and vehicle: the setpoint ``u`` (``cmd``, held over the call)
    passes the latency ring; in ``MODE_CTBR`` the body-rate loop turns ``[f, Omega_des]`` into
    ``[f, tau]`` from the state at the start of the step; the wrench is allocated to the four
    actuator channels (``alloc`` with the thrust-first saturation rule of :func:`_allocate`,
    or clipped to ``[c_lo, c_hi]`` component by component without ``use_mixer``;
    ``MODE_ROTOR`` commands the channels directly, clipped); the channels lag exactly
    (``lag_half = exp(-h / (2 T))``, 0 for no lag) and give the plant wrench ``mix c`` at the
    RK4 stage times ``0, h/2, h``.

    Args (beyond :func:`integrate`'s; every array has leading ``(B, N)`` unless stated):
        cmd: ``(B, N, 4)`` setpoint in the units of ``mode``. mode: ``MODE_*``.
        accumulate: As for :func:`integrate`.
        use_mixer: Channels are rotors (``alloc``/``mix`` used) or the wrench itself.
        alloc: ``(4, 4)`` nominal wrench -> channel map. mix: ``(4, 4)`` plant channel -> wrench.
        c_lo, c_hi: ``(4,)`` channel limits. lag_half: lag factor per vehicle (``(B, N)``).
        c_state: ``(4,)`` channel values (the lag states), updated.
        ring: ``(B, N, L, 4)`` latency buffer (``L = 0``: no latency); ring_pos: ``(B,)`` int64.
        rate_kp: ``(3,)`` rate-loop gains, 1/s. j_nom: ``(3, 3)`` nominal inertia.
        tau_lim: ``(3,)`` torque limits of the rate loop, N m.
        drag_k: ``1/2 rho C_d A``, kg/m. air: ``(3,)`` air velocity, m/s, world.
        ext_force: ``(3,)`` constant world force, N.
        wrench_out: ``(4,)`` out: the plant wrench at the end of the call.
    """
    _integrate_staged(x, cmd, mass, inertia, inertia_inv, dist, t0, sim_dt, n_sub, edges, edge_d, funnel, limits,
                      min_pair_dist, max_edge_len, funnel_margin, min_b3z, status, accumulate,
                      (mode, use_mixer, alloc, mix, c_lo, c_hi, lag_half, c_state, ring, ring_pos, rate_kp, j_nom,
                       tau_lim, drag_k, air, ext_force, wrench_out))
