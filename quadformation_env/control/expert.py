"""The expert: the paper's barrier-backstepping formation controller (``docs/controller.md`` §4-§9).

One compiled kernel, :func:`expert_kernel`, evaluates the corrected controller of
``docs/controller.md`` for every vehicle of every swarm of a batch ``(B, N)``. Each vehicle's law is
decentralised: vehicle ``i`` of swarm ``b`` reads only its own observation row ``obs[b, i]``
(layout: :mod:`quadformation_env.obs_layout`), its own internal states ``state[b, i]`` and its
own nominal parameters. The loop body follows ``docs/controller.md`` section by section.

Frames: world W is ENU (gravity ``-G e3``), body B is FLU, ``R`` maps body to world and arrives
row-major in the observation; Euler angles are ZYX, ``R = Rz(psi) Ry(theta) Rx(phi)``,
``theta = -asin(R31)``, ``phi = atan2(R32, R33)``, ``psi = atan2(R21, R11)``.

Sampled-data semantics (§9, zero-order hold). A call at time ``t_k`` (``obs[..., TIME]``)

1. unless the vehicle is (re-)initialised, advances every internal state from ``t_{k-1}`` to
   ``t_k`` by one forward-Euler step ``x_k = x_{k-1} + dt * xdot(t_{k-1})``, where ``xdot`` uses
   the measurements and commands stored at ``t_{k-1}`` and the wrench ``applied_prev`` that
   was actually applied over ``[t_{k-1}, t_k)``;
2. computes the command at ``t_k`` from the states at ``t_k`` and the observation;
3. stores the ``t_k`` quantities the next update needs.

The one exception to plain forward Euler is the anti-windup state's outer branch (§5.6): its
state-dependent damping ``g_xi`` becomes stiff under large saturation (``dt * g_xi >> 2``), so
that term is taken implicitly (see :func:`_anti_windup_step`); in the continuous-time limit it
is the same ODE.

Kernel contract::

    expert_kernel(obs, applied_prev, state, needs_init,
                  mass, inertia, f_max, tau_max, funnel, gains, dt,
                  out_wrench, out_flags, out_diag) -> None

======================  ==========================  ==============================================
argument                shape, dtype                meaning
======================  ==========================  ==============================================
``obs``                 (B, N, D) float64           observation rows (obs_layout); D = 22 + 8 K
                                                    or 22 + 8 K + 4 (expert numbers appended, not
                                                    read). K is derived from D.
``applied_prev``        (B, N, 4) float64           wrench [f (N), tau (3, N m, body)] actually
                                                    applied over the previous control sample
``state``               (B, N, STATE_SIZE) float64  internal states (read and written; S_* below)
``needs_init``          (B,) bool                   initialise these swarms from this obs
``mass``                (B, N) float64              nominal mass m, kg
``inertia``             (B, N, 3, 3) float64        nominal inertia J, kg m^2 (body axes)
``f_max``               (B, N) float64              thrust limit, N (f_min = f_min_frac m G)
``tau_max``             (B, N, 3) float64           per-axis torque limits, N m
``funnel``              (5,) float64                (L0, Linf, U0, Uinf, a), m^2, m^2, 1/s (§4)
``gains``               (NGAINS,) float64           :meth:`ExpertGains.as_array`
``dt``                  float                       control period, s
``out_wrench``          (B, N, 4) float64           command [f, tau_x, tau_y, tau_z]
``out_flags``           (B, N) int64                FLAG_* bitmask
``out_diag``            (B, N, NDIAG) float64       diagnostics (D_* below)
======================  ==========================  ==============================================

A vehicle whose state was never initialised (``state[b, i, S_READY] != 1``) is initialised
regardless of ``needs_init``. The kernel does not clear ``needs_init``.

The output torque is clipped per axis to ``+-tau_max`` and the thrust lies in
``[f_min, f_max]`` by construction (§5.5), so an env that applies the same limits applies
exactly the command, and ``applied_prev`` equals the previous ``out_wrench``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .. import obs_layout as _ol
from .._borrow import borrow
from .._finite import all_finite
from ..dynamics.funnel import funnel_bounds
from ..dynamics.rotations import GRAVITY
from .gains import (
    ALPHA_DOT_LEVANT,
    DERIVATIVES_CENTRAL,
    FEEDFORWARD_JACOBI,
    G_ALPHA_DOT,
    G_C_O,
    G_CLAMP_EPS,
    G_DERIVATIVES,
    G_F_MIN_FRAC,
    G_FEEDFORWARD,
    G_H_ALPHA,
    G_H_THETA,
    G_K0,
    G_K1,
    G_K2,
    G_K_CONST,
    G_K_L,
    G_K_OMEGA,
    G_K_OMEGA_O,
    G_K_T,
    G_K_X,
    G_K_XI,
    G_KAPPA1,
    G_KAPPA2,
    G_LEVANT_L,
    G_NU,
    G_OMEGA_F,
    G_OMEGA_O,
    G_PSI_AMP,
    G_PSI_RATE,
    G_TAN_THETA_MAX,
    G_TILT_LAW,
    G_V_F,
    G_V_L,
    G_VARSIGMA,
    NGAINS,
    TILT_IBL_BREGMAN,
)

G = GRAVITY
"""Gravitational acceleration, m/s^2 (ENU: gravity is -G e3); a compile-time constant of the kernels."""

B3Z_MIN = 1e-6
"""Below this b3_z = cos(phi) cos(theta) the tilt law is singular (§7.2): FLAG_SINGULAR."""

# ---------------------------------------------------------------------------------------------
# Observation indices (plain ints so the compiled code sees constants).
# ---------------------------------------------------------------------------------------------
O_VEL = _ol.VEL.start
O_ROT = _ol.ROT.start
O_OMEGA = _ol.OMEGA.start
O_TARGET = _ol.TARGET.start
O_TIME = _ol.TIME
O_LEADER = _ol.LEADER
O_SLOTS = _ol.NEIGHBOURS_START
O_SLOT_SIZE = _ol.SLOT_SIZE
O_SLOT_MASK = _ol.SLOT_MASK
O_SLOT_DIST = _ol.SLOT_DIST
O_SLOT_RELPOS = _ol.SLOT_RELPOS.start
O_SLOT_RELVEL = _ol.SLOT_RELVEL.start
O_EXPERT_SIZE = _ol.EXPERT_SIZE

# ---------------------------------------------------------------------------------------------
# Output flags (bits of out_flags).
# ---------------------------------------------------------------------------------------------
FLAG_CLAMPED = 1
"""A measured l_ij lay outside the funnel (L(t), U(t)) and was clamped for z and eta (§4)."""
FLAG_THRUST_SAT = 2
"""The thrust saturation of §5.5 was active: U0_z outside [f_min, f_max] or |U| limited by f_max."""
FLAG_TILT_SAT = 4
"""The tilt limit theta_max of §5.5 limited the horizontal part of U."""
FLAG_TORQUE_SAT = 8
"""A torque component was clipped to +-tau_max."""
FLAG_SINGULAR = 16
"""b3_z <= B3Z_MIN (tilt law undefined: rate damping only) or a non-finite input (the previous
applied wrench is held, clipped to the limits; the states are not advanced)."""

# ---------------------------------------------------------------------------------------------
# Internal state layout of one vehicle: state[b, i, :].
# ---------------------------------------------------------------------------------------------
S_QX = 0  # (3) translational DOB state q_x, N (§5.7)
S_XI = 3  # (3) anti-windup state xi, N (§5.6)
S_QOM = 6  # (3) rotational DOB state q_Omega, N m (§7.6)
S_X1 = 9  # (2) command filter x1 = zeta_c (§7.1)
S_X2 = 11  # (2) command filter x2 = zeta_c dot, 1/s
S_X3 = 13  # (2) command filter x3 = zeta_c ddot, 1/s^2
S_SHAT = 15  # (3) target observer s_hat (estimate of p_T - p_i), m (§5.2)
S_VT = 18  # (3) target observer v_T hat, m/s
S_AT = 21  # (3) target observer a_T hat, m/s^2
S_LEV_Z0 = 24  # (3) Levant differentiator z0 (tracks alpha), rad/s (§7.5, option)
S_LEV_Z1 = 27  # (3) Levant differentiator z1 (estimate of alpha dot), rad/s^2
# Quantities of t_{k-1} that the Euler update at t_k needs:
S_PREV_V = 30  # (3) measured velocity v_i, m/s
S_PREV_B3 = 33  # (3) measured thrust axis R e3
S_PREV_OMEGA = 36  # (3) measured body rates, rad/s
S_PREV_S = 39  # (3) measured target offset s = p_T - p_i, m
S_PREV_U0 = 42  # (3) unsaturated force vector U0, N
S_PREV_B3D = 45  # (3) desired thrust direction b3d = U / |U|
S_PREV_VE = 48  # (3) velocity error v_e, m/s
S_PREV_ZETA_D = 51  # (2) desired tilt vector zeta_d
S_PREV_ALPHA = 53  # (3) virtual body rates alpha, rad/s
S_READY = 56  # 1.0 once initialised
STATE_SIZE = 57

# ---------------------------------------------------------------------------------------------
# Diagnostics layout: out_diag[b, i, :].
# ---------------------------------------------------------------------------------------------
D_PHI_D = 0  # desired roll phi_d, rad (§6)
D_THETA_D = 1  # desired pitch theta_d, rad (§6)
D_PSI_D = 2  # desired yaw psi_d, rad (§6)
D_ALPHA = 3  # (3) desired body rates alpha, rad/s (§7.3-7.4)
D_OMEGA_E = 6  # (3) rate error Omega - alpha, rad/s (§7.5)
D_VARTHETA = 9  # (3) velocity profile vartheta, m/s (§5.1)
D_VT_HAT = 12  # (3) target velocity estimate, m/s (§5.2)
D_S_HAT = 15  # (3) target offset estimate, m (§5.2)
D_DU_NORM = 18  # |Delta U| = |U - U0|, N (§5.5)
D_VARTHETA_DOT = 19  # (3) directional derivative of vartheta, m/s^2 (§5.3)
D_U0 = 22  # (3) unsaturated force vector U0, N (§5.4)
D_DX_HAT = 25  # (3) translational disturbance estimate, N (§5.7)
D_DOM_HAT = 28  # (3) rotational disturbance estimate, N m (§7.6)
D_ALPHA_DOT = 31  # (3) alpha dot used in tau, rad/s^2 (§7.5)
D_ZETA_C = 34  # (2) filtered tilt command zeta_c (§7.1)
D_ZETA_D = 36  # (2) desired tilt vector zeta_d (§5.5)
D_V_E = 38  # (3) velocity error v - vartheta, m/s (§5.4)
D_PSI_TILDE = 41  # yaw error wrap(psi - psi_d), rad (§7.4)
D_B3Z = 42  # measured b3_z = cos(phi) cos(theta)
D_XI_NORM = 43  # |xi|, N (§5.6)
D_V_ZETA = 44  # tilt Lyapunov value V_zeta (§7.3)
D_Z_MAX = 45  # max_j |z_ij| over the neighbours (§4)
D_TAU_UNSAT = 46  # (3) torque before the +-tau_max clip, N m (§7.5)
NDIAG = 49

# 16-node Gauss-Legendre rule on [0, 1] (for H_bar of the Bregman iBLF, §7.3).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(16)
GL_NODES = 0.5 * (_GL_X + 1.0)
GL_WEIGHTS = 0.5 * _GL_W


# =============================================================================================
# §4 funnel and barrier transform
# =============================================================================================
@njit(cache=True, error_model="numpy")
def barrier_transform(ell, lower, upper, lower_dot, upper_dot, eps):
    """§4: ``(z, eta, omega, clamped)`` of one edge with ``ell = |p~|^2 - d^2``.

    ``z = ln((l - L)/(U - l)) - ln(-L/U)`` computed as differences of logs; ``eta = 2 dz/dl``;
    ``omega`` is the general form of §4 (``z_dot = eta (p~^T v_rel - omega)``). A value outside
    ``(L, U)`` sets ``clamped``; the value used is always clamped to
    ``[L + eps (U - L), U - eps (U - L)]``.
    """
    return _barrier(ell, lower, upper, lower_dot, upper_dot, eps, math.log(-lower) - math.log(upper))


@njit(cache=True, error_model="numpy")
def _barrier(ell, lower, upper, lower_dot, upper_dot, eps, z_ref):
    """:func:`barrier_transform` with its edge-independent ``z_ref = ln(-L) - ln(U)`` given
    (computed once per call of :func:`velocity_profile`, not once per edge)."""
    z, eta, dz_dt, clamped, _, _, _ = _barrier_dot(
        ell, 0.0, lower, upper, lower_dot, upper_dot, 0.0, 0.0, 0.0, 0.0, eps, z_ref, 0.0,
        lower_dot / lower, upper_dot / upper, 0.0, 0.0,
    )  # fmt: skip
    return z, eta, -dz_dt / eta, clamped


@njit(cache=True, error_model="numpy")
def _barrier_dot(ell, d_ell, lower, upper, lower_dot, upper_dot, d_lower, d_upper, d_lower_dot, d_upper_dot,
                 eps, z_ref, d_z_ref, q_l, q_u, d_q_l, d_q_u):  # fmt: skip
    """The barrier transform of one edge and its directional derivative (forward mode).

    Returns ``(z, eta, dz/dt, clamped)`` (``omega = -(dz/dt) / eta``) and the derivatives
    ``(dz, d_eta, d(dz/dt))``, given those of the inputs (``d_ell``, ``d_lower``, ...) and the
    edge-independent ``q_l = L_dot / L``, ``q_u = U_dot / U`` with their derivatives. A
    clamped ``l`` moves with the clamp bound it sits on.
    """
    width = upper - lower
    d_width = d_upper - d_lower
    lo = lower + eps * width
    hi = upper - eps * width
    clamped = not (ell > lower and ell < upper)
    lc = min(max(ell, lo), hi)
    if ell > hi:
        d_lc = d_upper - eps * d_width
    elif ell < lo:
        d_lc = d_lower + eps * d_width
    else:
        d_lc = d_ell
    a = lc - lower
    c = upper - lc
    da = d_lc - d_lower
    dc = d_upper - d_lc
    z = (math.log(a) - math.log(c)) - z_ref
    ia = 1.0 / a
    ic = 1.0 / c
    eta = 2.0 * (ia + ic)
    dz_dt = -lower_dot / a - upper_dot / c - q_l + q_u
    # derivatives through reciprocals (d(p/q) = (dp - (p/q) dq) / q): fewer divisions
    dz = da * ia - dc * ic - d_z_ref
    d_eta = -2.0 * (da * ia * ia + dc * ic * ic)
    d_dz_dt = -(d_lower_dot - lower_dot * da * ia) * ia - (d_upper_dot - upper_dot * dc * ic) * ic - d_q_l + d_q_u
    return z, eta, dz_dt, clamped, dz, d_eta, d_dz_dt


@njit(cache=True, error_model="numpy")
def funnel_inverse(z, lower, upper):
    """§4: the inverse transform ``l = -L U (e^z - 1) / (U - L e^z)``."""
    ez = math.exp(z)
    return -lower * upper * (ez - 1.0) / (upper - lower * ez)


@njit(cache=True, error_model="numpy")
def sat_factor(norm, v):
    """The positive factor of ``sat_v(x) = x / sqrt(1 + |x|^2/v^2)`` for ``|x| = norm``."""
    return 1.0 / math.sqrt(1.0 + (norm / v) ** 2)


# =============================================================================================
# §5.1 velocity profile
# =============================================================================================
@njit(cache=True, error_model="numpy")
def velocity_profile(row, n_slots, h, t, vt0, vt1, vt2, sh0, sh1, sh2, leader, funnel, gains):
    """§5.1: ``vartheta_i`` from vehicle i's row, with the neighbours moved by ``h`` along
    their relative velocities (``p~_ij + h (v_i - v_j)``) for the directional derivative of §5.3.

    ``vartheta = -sat_{v_f}(g) + F + v_T_hat + [leader] sat_{v_L}(k_T s_hat)`` with
    ``g = sum_j [k_z(t) eta_ij z_ij + 2 k_l l_ij] p~_ij``, ``k_z = k0 / (4 eta_bar^2)``.
    Returns ``(vartheta (3 floats), clamped, max_j |z_ij|)``; :func:`velocity_profile_dot`
    gives its derivative as well.
    """
    th0, th1, th2, _, _, _, clamped, z_max = velocity_profile_dot(
        row, n_slots, h, t, vt0, vt1, vt2, 0.0, 0.0, 0.0, sh0, sh1, sh2, 0.0, 0.0, 0.0, leader, funnel, gains
    )
    return th0, th1, th2, clamped, z_max


@njit(cache=True, error_model="numpy")
def velocity_profile_dot(row, n_slots, h, t, vt0, vt1, vt2, at0, at1, at2, sh0, sh1, sh2, ds0, ds1, ds2,
                         leader, funnel, gains):  # fmt: skip
    """§5.1 and §5.3 in one pass: :func:`velocity_profile` and its directional derivative
    (forward mode) along ``(relative velocities, 1, a_T hat, ds)``, i.e. ``p~_ij`` moves with
    ``v_i - v_j``, the clock with 1, ``v_T hat`` with ``at`` and ``s_hat`` with ``ds``.

    Returns ``(vartheta (3), vartheta_dot (3), clamped, max_j |z_ij|)``. The values are bit
    for bit those of :func:`velocity_profile`; the derivative is exact up to rounding (the
    central difference of ``ExpertGains(derivatives="central")`` is its O(h^2) approximation).
    """
    return _profile_dot(row, n_slots, h, funnel_terms(funnel, t, gains), vt0, vt1, vt2, at0, at1, at2,
                        sh0, sh1, sh2, ds0, ds1, ds2, leader, gains)  # fmt: skip


FUNNEL_TERMS = 14
"""Length of the :func:`funnel_terms` tuple."""


@njit(cache=True, error_model="numpy")
def funnel_terms(funnel, t, gains):
    """The edge-independent part of :func:`velocity_profile_dot` at time ``t``: the funnel
    ``(L, U, L_dot, U_dot)``, the derivatives of ``(L_dot, U_dot)``, the gain ``k_z`` and its
    derivative, ``z_ref = ln(-L) - ln(U)`` and its derivative, ``q_l = L_dot / L``,
    ``q_u = U_dot / U`` and their derivatives (:data:`FUNNEL_TERMS` floats). The same for
    every vehicle of a swarm, so the expert computes it once per swarm and sample."""
    lower, upper, lower_dot, upper_dot = funnel_bounds(funnel, t)
    rate = funnel[4]
    # d/dt of (L, U) is (L_dot, U_dot); that of (L_dot, U_dot) is -a (L_dot, U_dot)
    d_lower_dot = -rate * lower_dot
    d_upper_dot = -rate * upper_dot
    eta_bar = 1.0 / (-lower) + 1.0 / upper  # dz/dl at l = 0
    d_eta_bar = lower_dot / (lower * lower) - upper_dot / (upper * upper)
    if gains[G_K_CONST] < 0.0:
        k_z = gains[G_K0] / (4.0 * eta_bar * eta_bar)
        d_k_z = -2.0 * k_z * d_eta_bar / eta_bar
    else:
        k_z = gains[G_K_CONST]
        d_k_z = 0.0
    z_ref = math.log(-lower) - math.log(upper)
    il = 1.0 / lower
    iu = 1.0 / upper
    q_l = lower_dot / lower  # L_dot / L and U_dot / U, and their derivatives
    q_u = upper_dot / upper
    d_q_l = (d_lower_dot - q_l * lower_dot) * il
    d_q_u = (d_upper_dot - q_u * upper_dot) * iu
    d_z_ref = q_l - q_u
    return (lower, upper, lower_dot, upper_dot, d_lower_dot, d_upper_dot, k_z, d_k_z, z_ref, d_z_ref,
            q_l, q_u, d_q_l, d_q_u)  # fmt: skip


@njit(cache=True, error_model="numpy")
def _profile_dot(row, n_slots, h, ft, vt0, vt1, vt2, at0, at1, at2, sh0, sh1, sh2, ds0, ds1, ds2, leader, gains):
    """:func:`velocity_profile_dot` with its :func:`funnel_terms` ``ft`` given."""
    lower, upper, lower_dot, upper_dot, d_lower_dot, d_upper_dot, k_z, d_k_z, z_ref, d_z_ref = ft[:10]
    q_l, q_u, d_q_l, d_q_u = ft[10:]
    k_l = gains[G_K_L]
    eps = gains[G_CLAMP_EPS]
    jacobi = int(gains[G_FEEDFORWARD]) == FEEDFORWARD_JACOBI
    g0 = g1 = g2 = 0.0
    dg0 = dg1 = dg2 = 0.0
    ff0 = ff1 = ff2 = 0.0
    dff0 = dff1 = dff2 = 0.0
    clamped = False
    z_max = 0.0
    for k in range(n_slots):
        base = O_SLOTS + O_SLOT_SIZE * k
        if not row[base + O_SLOT_MASK] > 0.5:
            continue
        d = row[base + O_SLOT_DIST]
        rp = base + O_SLOT_RELPOS
        rv = base + O_SLOT_RELVEL
        # p~_ij = p_i - p_j = -(p_j - p_i); its rate is v_i - v_j = -(v_j - v_i).
        p0 = -(row[rp] + h * row[rv])
        p1 = -(row[rp + 1] + h * row[rv + 1])
        p2 = -(row[rp + 2] + h * row[rv + 2])
        dp0 = -row[rv]
        dp1 = -row[rv + 1]
        dp2 = -row[rv + 2]
        dist2 = p0 * p0 + p1 * p1 + p2 * p2
        d_dist2 = 2.0 * (p0 * dp0 + p1 * dp1 + p2 * dp2)
        ell = dist2 - d * d  # unclamped l_ij (used by the far field)
        z, eta, dz_dt, c, dz, d_eta, d_dz_dt = _barrier_dot(
            ell, d_dist2, lower, upper, lower_dot, upper_dot, lower_dot, upper_dot, d_lower_dot, d_upper_dot,
            eps, z_ref, d_z_ref, q_l, q_u, d_q_l, d_q_u,
        )  # fmt: skip
        clamped = clamped or c
        z_max = max(z_max, abs(z))
        coef = k_z * eta * z + 2.0 * k_l * ell
        d_coef = d_k_z * eta * z + k_z * (d_eta * z + eta * dz) + 2.0 * k_l * d_dist2
        g0 += coef * p0
        g1 += coef * p1
        g2 += coef * p2
        dg0 += d_coef * p0 + coef * dp0
        dg1 += d_coef * p1 + coef * dp1
        dg2 += d_coef * p2 + coef * dp2
        if jacobi:  # F_i = sum_j omega_ij p~_ij / (2 |p~_ij|^2)
            omega = -dz_dt / eta
            d_omega = -(d_dz_dt + omega * d_eta) / eta
            q = max(dist2, 1e-12)
            dq = d_dist2 if dist2 > 1e-12 else 0.0
            w = omega / (2.0 * q)
            dw = (d_omega * q - omega * dq) / (2.0 * q * q)
            ff0 += w * p0
            ff1 += w * p1
            ff2 += w * p2
            dff0 += dw * p0 + w * dp0
            dff1 += dw * p1 + w * dp1
            dff2 += dw * p2 + w * dp2
    # sat_v(g) = sg g with sg = (1 + |g|^2/v^2)^(-1/2), so d sg = -sg^3 (g . dg) / v^2
    v_f = gains[G_V_F]
    sg = sat_factor(math.sqrt(g0 * g0 + g1 * g1 + g2 * g2), v_f)
    d_sg = -sg * sg * sg * (g0 * dg0 + g1 * dg1 + g2 * dg2) / (v_f * v_f)
    th0 = -sg * g0 + ff0 + vt0
    th1 = -sg * g1 + ff1 + vt1
    th2 = -sg * g2 + ff2 + vt2
    thd0 = -(d_sg * g0 + sg * dg0) + dff0 + at0
    thd1 = -(d_sg * g1 + sg * dg1) + dff1 + at1
    thd2 = -(d_sg * g2 + sg * dg2) + dff2 + at2
    if leader:  # leader interception sat_{v_L}(k_T s_hat)
        k_t = gains[G_K_T]
        v_l = gains[G_V_L]
        sf = sat_factor(k_t * math.sqrt(sh0 * sh0 + sh1 * sh1 + sh2 * sh2), v_l)
        sl = k_t * sf
        d_sl = -k_t * k_t * k_t * sf * sf * sf * (sh0 * ds0 + sh1 * ds1 + sh2 * ds2) / (v_l * v_l)
        th0 += sl * sh0
        th1 += sl * sh1
        th2 += sl * sh2
        thd0 += d_sl * sh0 + sl * ds0
        thd1 += d_sl * sh1 + sl * ds1
        thd2 += d_sl * sh2 + sl * ds2
    return th0, th1, th2, thd0, thd1, thd2, clamped, z_max


# =============================================================================================
# §7.2-§7.4 attitude kinematics and the virtual body rates alpha
# =============================================================================================
@njit(cache=True, error_model="numpy")
def wrap_angle(a):
    """Wrap an angle to [-pi, pi).

    ``(a + pi) mod 2 pi - pi``. The modulo is exact, and for ``a + pi`` already in
    ``[0, 2 pi)`` it is the identity, so that case skips it (a library call) with the same
    result bit for bit."""
    x = a + math.pi
    if x >= 0.0 and x < 2.0 * math.pi:
        return x - math.pi
    return x % (2.0 * math.pi) - math.pi


@njit(cache=True, error_model="numpy")
def tilt_matrix(r):
    """§7.2: ``A = [-b2_x b1_x; -b2_y b1_y]`` (``zeta_dot = A omega_xy``) as ``(a11, a12, a21, a22)``."""
    return -r[0, 1], r[0, 0], -r[1, 1], r[1, 0]


@njit(cache=True, error_model="numpy")
def tangent_jacobian(z0, z1, beta):
    """§7.3: ``J_y = I/beta + zeta zeta^T / beta^3`` (dy/dzeta of y = zeta/beta), ``(j11, j12, j21, j22)``."""
    b3 = beta * beta * beta
    return 1.0 / beta + z0 * z0 / b3, z0 * z1 / b3, z0 * z1 / b3, 1.0 / beta + z1 * z1 / b3


@njit(cache=True, error_model="numpy")
def tangent_jacobian_inv(z0, z1, beta):
    """§7.3: ``J_y^{-1} = beta (I - zeta zeta^T)``, ``(k11, k12, k21, k22)``."""
    return beta * (1.0 - z0 * z0), -beta * z0 * z1, -beta * z0 * z1, beta * (1.0 - z1 * z1)


@njit(cache=True, error_model="numpy")
def _bregman_hessian_dot(s0, s1, ds0, ds1):
    """§7.3: ``H(s) = I/(1-|s|^2) + 2 s s^T/(1-|s|^2)^2`` as ``(h11, h12, h22)`` (symmetric),
    then its directional derivative along ``ds`` as ``(dh11, dh12, dh22)``."""
    q_raw = 1.0 - s0 * s0 - s1 * s1
    q = max(q_raw, 1e-12)
    dq = -2.0 * (s0 * ds0 + s1 * ds1) if q_raw > 1e-12 else 0.0
    a = 1.0 / q
    b = 2.0 / (q * q)
    da = -dq / (q * q)
    db = -2.0 * b * dq / q
    return (
        a + b * s0 * s0, b * s0 * s1, a + b * s1 * s1,
        da + db * s0 * s0 + 2.0 * b * s0 * ds0, db * s0 * s1 + b * (ds0 * s1 + s0 * ds1),
        da + db * s1 * s1 + 2.0 * b * s1 * ds1,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def attitude_virtual_control(r, zc0, zc1, zcd0, zcd1, t, psi_ref, gains):
    """§7.3-§7.4: virtual body rates ``alpha`` and the cross terms of the torque law.

    ``r`` is the measured R (3x3, body to world); ``(zc, zcd)`` the filtered tilt command and
    its rate; ``psi_ref`` a yaw error near which ``wrap(psi - psi_d)`` is unwrapped (so the
    function is continuous for the directional derivative of §7.5).

    Returns ``(alpha (3), cross (3), psi_tilde, V_zeta)`` where
    ``cross = gamma^T psi_tilde + [A^T w; 0]`` is the part of ``tau`` (§7.5) that cancels the
    kinematic cross terms; :func:`attitude_virtual_control_dot` gives ``alpha_dot`` as well.
    """
    al0, al1, al2, _, _, _, cr0, cr1, cr2, psi_tilde, v_zeta = attitude_virtual_control_dot(
        r, 0.0, 0.0, 0.0, zc0, zc1, zcd0, zcd1, 0.0, 0.0, t, psi_ref, gains
    )
    return al0, al1, al2, cr0, cr1, cr2, psi_tilde, v_zeta


@njit(cache=True, error_model="numpy")
def attitude_virtual_control_dot(r, om0, om1, om2, zc0, zc1, zcd0, zcd1, zcdd0, zcdd1, t, psi_ref, gains):
    """§7.3-§7.5 in one pass: :func:`attitude_virtual_control` and the exact ``alpha_dot``,
    its directional derivative (forward mode) along ``(R S(Omega), zc_dot, zc_ddot, 1)``.

    Returns ``(alpha (3), alpha_dot (3), cross (3), psi_tilde, V_zeta)``. The values are bit
    for bit those of :func:`attitude_virtual_control`; the derivative is exact up to rounding
    (the central difference of ``ExpertGains(derivatives="central")`` is its O(h^2)
    approximation).
    """
    return _attitude_law_dot(r, om0, om1, om2, zc0, zc1, zcd0, zcd1, zcdd0, zcdd1, psi_ref,
                             math.atan2(r[1, 0], r[0, 0]), math.exp(-gains[G_PSI_RATE] * t), gains)


@njit(cache=True, error_model="numpy")
def _attitude_law_dot(r, om0, om1, om2, zc0, zc1, zcd0, zcd1, zcdd0, zcdd1, psi_ref, psi, e, gains):
    """:func:`attitude_virtual_control_dot` with the yaw ``psi = atan2(R21, R11)`` and
    ``e = exp(-psi_rate t)`` given (the expert has them already)."""
    kappa1 = gains[G_KAPPA1]
    kappa2 = gains[G_KAPPA2]
    # R' = R S(Omega): row i of R S(Omega) is (r_i1 O_z - r_i2 O_y, r_i2 O_x - r_i0 O_z, r_i0 O_y - r_i1 O_x)
    d00 = r[0, 1] * om2 - r[0, 2] * om1
    d01 = r[0, 2] * om0 - r[0, 0] * om2
    d02 = r[0, 0] * om1 - r[0, 1] * om0
    d10 = r[1, 1] * om2 - r[1, 2] * om1
    d11 = r[1, 2] * om0 - r[1, 0] * om2
    d12 = r[1, 0] * om1 - r[1, 1] * om0
    d20 = r[2, 1] * om2 - r[2, 2] * om1
    d21 = r[2, 2] * om0 - r[2, 0] * om2
    d22 = r[2, 0] * om1 - r[2, 1] * om0
    # §7.2 tilt kinematics
    z0 = r[0, 2]
    z1 = r[1, 2]
    beta = r[2, 2]  # b3_z = cos(phi) cos(theta) > 0 (upright)
    dz0, dz1, d_beta = d02, d12, d22
    a11, a12, a21, a22 = tilt_matrix(r)
    da11, da12, da21, da22 = -d01, d00, -d11, d10
    det = a11 * a22 - a12 * a21  # = b3_z
    d_det = da11 * a22 + a11 * da22 - da12 * a21 - a12 * da21
    # §7.3 roll/pitch law: (u0, u1) is A alpha_xy
    if int(gains[G_TILT_LAW]) == TILT_IBL_BREGMAN:
        ze0 = z0 - zc0
        ze1 = z1 - zc1
        dze0 = dz0 - zcd0
        dze1 = dz1 - zcd1
        hb11 = hb12 = hb22 = 0.0
        dhb11 = dhb12 = dhb22 = 0.0
        for k in range(GL_NODES.shape[0]):  # H_bar = int_0^1 H(zc + theta ze) dtheta
            h11, h12, h22, dh11, dh12, dh22 = _bregman_hessian_dot(
                zc0 + GL_NODES[k] * ze0, zc1 + GL_NODES[k] * ze1, zcd0 + GL_NODES[k] * dze0, zcd1 + GL_NODES[k] * dze1
            )
            hb11 += GL_WEIGHTS[k] * h11
            hb12 += GL_WEIGHTS[k] * h12
            hb22 += GL_WEIGHTS[k] * h22
            dhb11 += GL_WEIGHTS[k] * dh11
            dhb12 += GL_WEIGHTS[k] * dh12
            dhb22 += GL_WEIGHTS[k] * dh22
        c11, c12, c22, dc11, dc12, dc22 = _bregman_hessian_dot(zc0, zc1, zcd0, zcd1)
        m0 = c11 * zcd0 + c12 * zcd1  # H(zc) zc_dot
        m1 = c12 * zcd0 + c22 * zcd1
        dm0 = dc11 * zcd0 + c11 * zcdd0 + dc12 * zcd1 + c12 * zcdd1
        dm1 = dc12 * zcd0 + c12 * zcdd0 + dc22 * zcd1 + c22 * zcdd1
        hdet = hb11 * hb22 - hb12 * hb12
        d_hdet = dhb11 * hb22 + hb11 * dhb22 - 2.0 * hb12 * dhb12
        n0 = hb22 * m0 - hb12 * m1
        n1 = -hb12 * m0 + hb11 * m1
        dn0 = dhb22 * m0 + hb22 * dm0 - dhb12 * m1 - hb12 * dm1
        dn1 = -dhb12 * m0 - hb12 * dm0 + dhb11 * m1 + hb11 * dm1
        u0 = -kappa2 * ze0 + n0 / hdet
        u1 = -kappa2 * ze1 + n1 / hdet
        du0 = -kappa2 * dze0 + (dn0 * hdet - n0 * d_hdet) / (hdet * hdet)
        du1 = -kappa2 * dze1 + (dn1 * hdet - n1 * d_hdet) / (hdet * hdet)
        qz = max(1.0 - z0 * z0 - z1 * z1, 1e-12)
        qc = max(1.0 - zc0 * zc0 - zc1 * zc1, 1e-12)
        w0 = z0 / qz - zc0 / qc  # w = grad V_zeta
        w1 = z1 / qz - zc1 / qc
        v_zeta = -0.5 * math.log(qz) + 0.5 * math.log(qc) - (zc0 * ze0 + zc1 * ze1) / qc
    else:  # tangent-coordinate BLF (recommended)
        qc_raw = 1.0 - zc0 * zc0 - zc1 * zc1
        betac = math.sqrt(max(qc_raw, 1e-12))
        ibc = 1.0 / betac
        d_betac = -(zc0 * zcd0 + zc1 * zcd1) * ibc if qc_raw > 1e-12 else 0.0
        y0 = z0 / beta
        y1 = z1 / beta
        yc0 = zc0 / betac
        yc1 = zc1 / betac
        ib = 1.0 / beta
        dy0 = (dz0 - y0 * d_beta) * ib
        dy1 = (dz1 - y1 * d_beta) * ib
        dyc0 = (zcd0 - yc0 * d_betac) * ibc
        dyc1 = (zcd1 - yc1 * d_betac) * ibc
        j11, j12, j21, j22 = tangent_jacobian(zc0, zc1, betac)
        # d J_y(zc): d(1/b) = -db/b^2, d(zc_a zc_b / b^3) = ((zc_a zc_b)' b^3 - zc_a zc_b 3 b^2 db) / b^6
        ib3 = ibc * ibc * ibc
        d_ib3 = -3.0 * ib3 * d_betac * ibc  # d(1/b^3) = -3 db / b^4
        d_inv = -d_betac * ibc * ibc
        dj11 = d_inv + 2.0 * zc0 * zcd0 * ib3 + zc0 * zc0 * d_ib3
        dj12 = (zcd0 * zc1 + zc0 * zcd1) * ib3 + zc0 * zc1 * d_ib3
        dj22 = d_inv + 2.0 * zc1 * zcd1 * ib3 + zc1 * zc1 * d_ib3
        ycd0 = j11 * zcd0 + j12 * zcd1  # y_c dot = J_y(zc) zc_dot
        ycd1 = j21 * zcd0 + j22 * zcd1
        dycd0 = dj11 * zcd0 + j11 * zcdd0 + dj12 * zcd1 + j12 * zcdd1
        dycd1 = dj12 * zcd0 + j21 * zcdd0 + dj22 * zcd1 + j22 * zcdd1
        ye0 = y0 - yc0
        ye1 = y1 - yc1
        r0 = ycd0 - kappa2 * ye0
        r1 = ycd1 - kappa2 * ye1
        dr0 = dycd0 - kappa2 * (dy0 - dyc0)
        dr1 = dycd1 - kappa2 * (dy1 - dyc1)
        k11, k12, k21, k22 = tangent_jacobian_inv(z0, z1, beta)
        dk11 = d_beta * (1.0 - z0 * z0) - 2.0 * beta * z0 * dz0
        dk12 = -(d_beta * z0 * z1 + beta * (dz0 * z1 + z0 * dz1))
        dk22 = d_beta * (1.0 - z1 * z1) - 2.0 * beta * z1 * dz1
        u0 = k11 * r0 + k12 * r1
        u1 = k21 * r0 + k22 * r1
        du0 = dk11 * r0 + k11 * dr0 + dk12 * r1 + k12 * dr1
        du1 = dk12 * r0 + k21 * dr0 + dk22 * r1 + k22 * dr1
        j11, j12, j21, j22 = tangent_jacobian(z0, z1, beta)
        w0 = j11 * ye0 + j21 * ye1  # w = J_y(zeta)^T (y - y_c)
        w1 = j12 * ye0 + j22 * ye1
        v_zeta = 0.5 * (ye0 * ye0 + ye1 * ye1)
    # alpha_xy = A^{-1} u
    nx = a22 * u0 - a12 * u1
    ny = -a21 * u0 + a11 * u1
    ax = nx / det
    ay = ny / det
    i_det = 1.0 / det
    dax = (da22 * u0 + a22 * du0 - da12 * u1 - a12 * du1 - ax * d_det) * i_det
    day = (-da21 * u0 - a21 * du0 + da11 * u1 + a11 * du1 - ay * d_det) * i_det
    # §7.4 yaw law, Euler angles from R (ZYX)
    # cos/sin of theta = -asin(r20) and phi = atan2(r21, r22), without the trigonometry
    s_th = min(max(r[2, 0], -1.0), 1.0)
    ds_th = d20 if -1.0 < r[2, 0] < 1.0 else 0.0
    cth = math.sqrt(1.0 - s_th * s_th)
    dcth = -s_th * ds_th / cth
    rho = math.sqrt(r[2, 1] * r[2, 1] + r[2, 2] * r[2, 2])
    cphi = r[2, 2] / rho
    sphi = r[2, 1] / rho
    i_rho = 1.0 / rho
    d_rho = (r[2, 1] * d21 + r[2, 2] * d22) * i_rho
    dcphi = (d22 - cphi * d_rho) * i_rho
    dsphi = (d21 - sphi * d_rho) * i_rho
    dpsi = (r[0, 0] * d10 - r[1, 0] * d00) / (r[0, 0] * r[0, 0] + r[1, 0] * r[1, 0])
    psi_d = gains[G_PSI_AMP] * e
    psi_d_dot = -gains[G_PSI_RATE] * gains[G_PSI_AMP] * e
    psi_tilde = psi_ref + wrap_angle(psi - psi_d - psi_ref)
    dpsi_tilde = dpsi - psi_d_dot
    ratio_c = cth / cphi
    ratio_s = sphi / cphi
    yaw = psi_d_dot - kappa1 * psi_tilde
    az = ratio_c * yaw - ratio_s * ay
    i_cphi = 1.0 / cphi
    d_ratio_c = (dcth - ratio_c * dcphi) * i_cphi
    d_ratio_s = (dsphi - ratio_s * dcphi) * i_cphi
    d_yaw = -gains[G_PSI_RATE] * psi_d_dot - kappa1 * dpsi_tilde
    daz = d_ratio_c * yaw + ratio_c * d_yaw - d_ratio_s * ay - ratio_s * day
    gamma1 = sphi / cth
    gamma2 = cphi / cth
    # cross = gamma^T psi_tilde + [A^T w; 0]
    cr0 = a11 * w0 + a21 * w1
    cr1 = gamma1 * psi_tilde + a12 * w0 + a22 * w1
    cr2 = gamma2 * psi_tilde
    return ax, ay, az, dax, day, daz, cr0, cr1, cr2, psi_tilde, v_zeta


@njit(cache=True, error_model="numpy")
def _perturb_rotation(r, omega, h, out):
    """``out = R (I + h S(Omega))`` = R + h R S(Omega), the first-order motion of R (§7.5)."""
    for i in range(3):
        c0 = r[i, 1] * omega[2] - r[i, 2] * omega[1]  # (R S(Omega))_{i,0}
        c1 = r[i, 2] * omega[0] - r[i, 0] * omega[2]
        c2 = r[i, 0] * omega[1] - r[i, 1] * omega[0]
        out[i, 0] = r[i, 0] + h * c0
        out[i, 1] = r[i, 1] + h * c1
        out[i, 2] = r[i, 2] + h * c2


# =============================================================================================
# §7.1 command filter, one step
# =============================================================================================
@njit(cache=True, error_model="numpy")
def command_filter_step(x, zd0, zd1, omega_f, dt):
    """§7.1: one forward-Euler step of the triple-pole filter, in place.

    ``x = [x1 (2), x2 (2), x3 (2)]``: ``x1' = x2``, ``x2' = x3``,
    ``x3' = omega_f^3 (zeta_d - x1) - 3 omega_f^2 x2 - 3 omega_f x3``. The Euler map has the
    triple eigenvalue ``1 - omega_f dt`` and a constant numerator, so for ``omega_f dt < 1`` its
    impulse response stays nonnegative and ``|zeta_c| <= sup |zeta_d|`` holds for the sampled
    filter too.
    """
    zd = (zd0, zd1)
    for c in range(2):
        x1 = x[c]
        x2 = x[2 + c]
        x3 = x[4 + c]
        x3_dot = omega_f**3 * (zd[c] - x1) - 3.0 * omega_f**2 * x2 - 3.0 * omega_f * x3
        x[c] = x1 + dt * x2
        x[2 + c] = x2 + dt * x3
        x[4 + c] = x3 + dt * x3_dot


# =============================================================================================
# §5.6 anti-windup, one step
# =============================================================================================
@njit(cache=True, error_model="numpy")
def _anti_windup_step(xi, du, ve, k_xi, vs, nu, dt):
    """§5.6: ``xi`` (3-tuple) advanced by one control step; returns the new 3-tuple.

    ``|xi| >= nu``: ``xi_dot = -K_xi xi - g_xi xi + varsigma dU``,
    ``g_xi = (|v_e^T dU| + varsigma^2 |dU|^2 / 2) / |xi|^2``;
    ``|xi| < nu``: ``xi_dot = -K_xi xi + varsigma dU`` (linear inner branch).

    Forward Euler, except that the state-dependent damping ``g_xi`` is taken implicitly
    (``xi_new = (xi + dt (-K_xi xi + varsigma dU)) / (1 + dt g_xi)``): explicit Euler is
    unstable once ``dt g_xi > 2``, which happens whenever the saturation is active at 500 Hz.
    Tuples and numbers in and out: an array argument costs this small, per-vehicle call a
    reference-count call per array on entry and exit (numba keeps them out of line).
    """
    n2 = xi[0] * xi[0] + xi[1] * xi[1] + xi[2] * xi[2]
    damp = 1.0
    if math.sqrt(n2) >= nu:
        vdu = abs(ve[0] * du[0] + ve[1] * du[1] + ve[2] * du[2])
        du2 = du[0] * du[0] + du[1] * du[1] + du[2] * du[2]
        g_xi = (vdu + 0.5 * vs * vs * du2) / n2
        damp = 1.0 / (1.0 + dt * g_xi)
    return (damp * (xi[0] + dt * (-k_xi * xi[0] + vs * du[0])),
            damp * (xi[1] + dt * (-k_xi * xi[1] + vs * du[1])),
            damp * (xi[2] + dt * (-k_xi * xi[2] + vs * du[2])))


# =============================================================================================
# One vehicle
# =============================================================================================
@njit(cache=True, error_model="numpy")
def _row_is_finite(row, n_slots):
    """All entries of an observation row that the law reads are finite: the own block, every
    slot's mask and the rest of every occupied slot."""
    ok = all_finite(row, 0, O_SLOTS)
    for k in range(n_slots):
        base = O_SLOTS + O_SLOT_SIZE * k
        m = row[base + O_SLOT_MASK]
        ok = ok and math.isfinite(m) and (m <= 0.5 or all_finite(row, base + 1, base + O_SLOT_SIZE))
    return ok


@njit(cache=True, error_model="numpy")
def _hold_command(applied, mass, f_max, tau_max, gains, out_wrench):
    """Fallback for a non-finite input: hold the previous applied wrench within the limits."""
    f_min = gains[G_F_MIN_FRAC] * mass * G
    ok = True
    for c in range(4):
        ok = ok and math.isfinite(applied[c])
    if ok:
        out_wrench[0] = min(max(applied[0], f_min), f_max)
        for c in range(3):
            out_wrench[1 + c] = min(max(applied[1 + c], -tau_max[c]), tau_max[c])
    else:
        out_wrench[0] = min(max(mass * G, f_min), f_max)
        out_wrench[1] = out_wrench[2] = out_wrench[3] = 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _vehicle_law(row, n_slots, applied, st, init, mass, jm, f_max, tau_max, funnel, gains, dt,
                 out_wrench, out_diag, rw, st_backup, dv, euler, memo):  # fmt: skip
    """The controller of one vehicle at one control sample. Returns the flag bitmask.

    ``dv`` (3,) or (4,) is an external velocity input, held over the sample: the reference is
    ``w vartheta + dv[:3]`` (m/s) and its derivative ``w d(vartheta)/dt``, ``w = dv[3]`` (1 when
    ``dv`` has 3 entries). ``w = 1``: a residual policy's velocity correction; ``w = 0``: a
    velocity command that replaces the profile; zeros for the expert alone. ``euler``: write the desired roll and pitch
    ``D_PHI_D``, ``D_THETA_D`` (diagnostics only; false leaves them as they were). ``memo``
    ``(1 + FUNNEL_TERMS,)``: the clock and :func:`funnel_terms` of the last vehicle that
    computed them, shared by the vehicles of one call (NaN: none yet).

    Inlined into :func:`expert_batch` (its one caller): a call of a function this large passes
    each array as its unpacked fields, about 110 numbers, and its entry took 3 % of the closed
    loop's time; inlined, the loop is about 9 % faster, for about 8 s more compilation.
    """
    flags = 0
    if not _row_is_finite(row, n_slots):
        _hold_command(applied, mass, f_max, tau_max, gains, out_wrench)
        return FLAG_SINGULAR
    for c in range(STATE_SIZE):
        st_backup[c] = st[c]
    init = init or st[S_READY] != 1.0
    if not init:
        for c in range(4):
            if not math.isfinite(applied[c]):
                _hold_command(applied, mass, f_max, tau_max, gains, out_wrench)
                return FLAG_SINGULAR

    m = mass
    k_x = gains[G_K_X]
    omega_o = gains[G_OMEGA_O]
    c_o = gains[G_C_O]
    omega_f = gains[G_OMEGA_F]
    h_th = gains[G_H_THETA]
    h_al = gains[G_H_ALPHA]
    levant = int(gains[G_ALPHA_DOT]) == ALPHA_DOT_LEVANT
    central = int(gains[G_DERIVATIVES]) == DERIVATIVES_CENTRAL

    # ---- measurements (row b, i only) ------------------------------------------------------
    v0, v1, v2 = row[O_VEL], row[O_VEL + 1], row[O_VEL + 2]
    for a in range(3):
        for c in range(3):
            rw[0, a, c] = row[O_ROT + 3 * a + c]
    r = rw[0]
    om0, om1, om2 = row[O_OMEGA], row[O_OMEGA + 1], row[O_OMEGA + 2]
    s0, s1, s2 = row[O_TARGET], row[O_TARGET + 1], row[O_TARGET + 2]
    t = row[O_TIME]
    leader = row[O_LEADER] > 0.5

    # ---- §9 Euler update of the internal states from t_{k-1} to t_k ------------------------
    if not init:
        f_app = applied[0]
        # §5.7 translational DOB: q_x' = -K_x q_x - K_x(-m g e3 + f R e3 + K_x m v), applied f, measured R
        for c in range(3):
            grav = -m * G if c == 2 else 0.0
            force = grav + f_app * st[S_PREV_B3 + c] + k_x * m * st[S_PREV_V + c]
            st[S_QX + c] += dt * (-k_x * st[S_QX + c] - k_x * force)
        # §7.6 rotational DOB: q_O' = -K_o q_O - K_o(-O x J O + tau_applied + K_o J O)
        p0, p1, p2 = st[S_PREV_OMEGA], st[S_PREV_OMEGA + 1], st[S_PREV_OMEGA + 2]
        jp0 = jm[0, 0] * p0 + jm[0, 1] * p1 + jm[0, 2] * p2
        jp1 = jm[1, 0] * p0 + jm[1, 1] * p1 + jm[1, 2] * p2
        jp2 = jm[2, 0] * p0 + jm[2, 1] * p1 + jm[2, 2] * p2
        gyro0 = p1 * jp2 - p2 * jp1
        gyro1 = p2 * jp0 - p0 * jp2
        gyro2 = p0 * jp1 - p1 * jp0
        for c, gyro, jp in ((0, gyro0, jp0), (1, gyro1, jp1), (2, gyro2, jp2)):
            k_o = gains[G_K_OMEGA_O + c]
            st[S_QOM + c] += dt * (-k_o * st[S_QOM + c] - k_o * (-gyro + applied[1 + c] + k_o * jp))
        # §5.6 anti-windup with the applied force vector f_applied b3d(t_{k-1})
        du = (
            f_app * st[S_PREV_B3D] - st[S_PREV_U0],
            f_app * st[S_PREV_B3D + 1] - st[S_PREV_U0 + 1],
            f_app * st[S_PREV_B3D + 2] - st[S_PREV_U0 + 2],
        )
        st[S_XI], st[S_XI + 1], st[S_XI + 2] = _anti_windup_step(
            (st[S_XI], st[S_XI + 1], st[S_XI + 2]), du, (st[S_PREV_VE], st[S_PREV_VE + 1], st[S_PREV_VE + 2]),
            gains[G_K_XI], gains[G_VARSIGMA], gains[G_NU], dt)  # fmt: skip
        # §7.1 command filter (triple pole at -omega_f)
        command_filter_step(st[S_X1 : S_X3 + 2], st[S_PREV_ZETA_D], st[S_PREV_ZETA_D + 1], omega_f, dt)
        # §5.2 target-velocity observer on this vehicle's own measurement s = p_T - p_i
        for c in range(3):
            e = st[S_PREV_S + c] - st[S_SHAT + c]
            sig = c_o * math.tanh(e / c_o)
            s_dot = st[S_VT + c] - st[S_PREV_V + c] + 3.0 * omega_o * sig
            vt_dot = st[S_AT + c] + 3.0 * omega_o**2 * sig
            at_dot = omega_o**3 * sig
            st[S_SHAT + c] += dt * s_dot
            st[S_VT + c] += dt * vt_dot
            st[S_AT + c] += dt * at_dot
        # §7.5 Levant differentiator on alpha (option)
        if levant:
            lev_l = gains[G_LEVANT_L]
            for c in range(3):
                e = st[S_LEV_Z0 + c] - st[S_PREV_ALPHA + c]
                sgn = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
                z0_dot = -1.5 * math.sqrt(lev_l) * math.sqrt(abs(e)) * sgn + st[S_LEV_Z1 + c]
                z1_dot = -1.1 * lev_l * sgn
                st[S_LEV_Z0 + c] += dt * z0_dot
                st[S_LEV_Z1 + c] += dt * z1_dot
    else:
        # §5.2 s_hat(0) = s(0), v_T hat = a_T hat = 0; §5.7 q_x(0) = -K_x m v(0);
        # §7.6 q_O(0) = -K_o J O(0); §5.6 xi(0) = 0. (x1, Levant: below, once known.)
        vel = (v0, v1, v2)
        meas_s = (s0, s1, s2)
        for c in range(3):
            st[S_SHAT + c] = meas_s[c]
            st[S_VT + c] = 0.0
            st[S_AT + c] = 0.0
            st[S_QX + c] = -k_x * m * vel[c]
            st[S_XI + c] = 0.0
            jo = jm[c, 0] * om0 + jm[c, 1] * om1 + jm[c, 2] * om2
            st[S_QOM + c] = -gains[G_K_OMEGA_O + c] * jo

    # ---- §5.7 disturbance estimate at t_k --------------------------------------------------
    dx0 = st[S_QX] + k_x * m * v0
    dx1 = st[S_QX + 1] + k_x * m * v1
    dx2 = st[S_QX + 2] + k_x * m * v2

    # ---- §5.1 velocity profile and §5.3 its directional derivative -------------------------
    vt0, vt1, vt2 = st[S_VT], st[S_VT + 1], st[S_VT + 2]
    at0, at1, at2 = st[S_AT], st[S_AT + 1], st[S_AT + 2]
    sh0, sh1, sh2 = st[S_SHAT], st[S_SHAT + 1], st[S_SHAT + 2]
    if central:
        th0, th1, th2, clamped, z_max = velocity_profile(
            row, n_slots, 0.0, t, vt0, vt1, vt2, sh0, sh1, sh2, leader, funnel, gains
        )
        # direction: (relative velocities, 1, a_T hat, v_T hat - v_i), model part of §5.2 only
        tp0, tp1, tp2, _, _ = velocity_profile(
            row, n_slots, h_th, t + h_th,
            vt0 + h_th * at0, vt1 + h_th * at1, vt2 + h_th * at2,
            sh0 + h_th * (vt0 - v0), sh1 + h_th * (vt1 - v1), sh2 + h_th * (vt2 - v2),
            leader, funnel, gains,
        )  # fmt: skip
        tm0, tm1, tm2, _, _ = velocity_profile(
            row, n_slots, -h_th, t - h_th,
            vt0 - h_th * at0, vt1 - h_th * at1, vt2 - h_th * at2,
            sh0 - h_th * (vt0 - v0), sh1 - h_th * (vt1 - v1), sh2 - h_th * (vt2 - v2),
            leader, funnel, gains,
        )  # fmt: skip
        thd0 = (tp0 - tm0) / (2.0 * h_th)
        thd1 = (tp1 - tm1) / (2.0 * h_th)
        thd2 = (tp2 - tm2) / (2.0 * h_th)
    else:  # the same directional derivative in forward mode
        if not memo[0] == t:  # the funnel terms of this clock, once per swarm (and NaN at first)
            ft = funnel_terms(funnel, t, gains)
            memo[0] = t
            for c in range(FUNNEL_TERMS):
                memo[1 + c] = ft[c]
        ft = (memo[1], memo[2], memo[3], memo[4], memo[5], memo[6], memo[7], memo[8], memo[9], memo[10], memo[11],
              memo[12], memo[13], memo[14])  # fmt: skip
        th0, th1, th2, thd0, thd1, thd2, clamped, z_max = _profile_dot(
            row, n_slots, 0.0, ft, vt0, vt1, vt2, at0, at1, at2, sh0, sh1, sh2, vt0 - v0, vt1 - v1, vt2 - v2,
            leader, gains,
        )  # fmt: skip
    if clamped:
        flags |= FLAG_CLAMPED

    # external velocity input (residual_velocity: an offset; velocity: the reference itself)
    if dv.shape[0] > 3 and dv[3] != 1.0:
        w_p = dv[3]
        th0 *= w_p
        th1 *= w_p
        th2 *= w_p
        thd0 *= w_p
        thd1 *= w_p
        thd2 *= w_p
    th0 += dv[0]
    th1 += dv[1]
    th2 += dv[2]

    # ---- §5.4 velocity error and nominal force vector --------------------------------------
    ve0 = v0 - th0
    ve1 = v1 - th1
    ve2 = v2 - th2
    k1 = gains[G_K1]
    k2 = gains[G_K2]
    u00 = m * thd0 - k2 * ve0 - dx0 + k1 * st[S_XI]
    u01 = m * thd1 - k2 * ve1 - dx1 + k1 * st[S_XI + 1]
    u02 = m * G + m * thd2 - k2 * ve2 - dx2 + k1 * st[S_XI + 2]

    # ---- §5.5 vertical-priority thrust and tilt saturation ---------------------------------
    f_min = gains[G_F_MIN_FRAC] * m * G
    uz = u02
    if uz < f_min:
        uz = f_min
        flags |= FLAG_THRUST_SAT
    elif uz > f_max:
        uz = f_max
        flags |= FLAG_THRUST_SAT
    h_tilt = uz * gains[G_TAN_THETA_MAX]
    h_mag = math.sqrt(max(f_max * f_max - uz * uz, 0.0))
    h_max = min(h_tilt, h_mag)
    n_xy = math.sqrt(u00 * u00 + u01 * u01)
    scale = 1.0
    if n_xy > h_max:
        scale = h_max / n_xy
        flags |= FLAG_TILT_SAT if h_tilt <= h_mag else FLAG_THRUST_SAT
    ux = scale * u00
    uy = scale * u01
    thrust = math.sqrt(ux * ux + uy * uy + uz * uz)
    b3d0 = ux / thrust
    b3d1 = uy / thrust
    b3d2 = uz / thrust
    zd0 = b3d0  # zeta_d = (b3d_x, b3d_y)
    zd1 = b3d1
    du_norm = math.sqrt((ux - u00) ** 2 + (uy - u01) ** 2 + (uz - u02) ** 2)

    # ---- §7.1 command filter output (x1(0) = zeta_d(0), x2 = x3 = 0) ------------------------
    if init:
        st[S_X1] = zd0
        st[S_X1 + 1] = zd1
        for c in range(2):
            st[S_X2 + c] = 0.0
            st[S_X3 + c] = 0.0
    zc0, zc1 = st[S_X1], st[S_X1 + 1]
    zcd0, zcd1 = st[S_X2], st[S_X2 + 1]
    zcdd0, zcdd1 = st[S_X3], st[S_X3 + 1]

    # ---- §6 desired attitude (logging only: skipped unless ``euler``) -------------------------
    e_psi = math.exp(-gains[G_PSI_RATE] * t)
    psi_d = gains[G_PSI_AMP] * e_psi
    if euler:
        cpd = math.cos(psi_d)
        spd = math.sin(psi_d)
        wx = cpd * b3d0 + spd * b3d1  # w = Rz(psi_d)^T b3d
        wy = -spd * b3d0 + cpd * b3d1
        out_diag[D_PHI_D] = -math.asin(min(max(wy, -1.0), 1.0))
        out_diag[D_THETA_D] = math.atan2(wx, b3d2)

    # ---- §7.3-§7.5 virtual rates, their derivative and the torque --------------------------
    b3z = r[2, 2]
    jo0 = jm[0, 0] * om0 + jm[0, 1] * om1 + jm[0, 2] * om2
    jo1 = jm[1, 0] * om0 + jm[1, 1] * om1 + jm[1, 2] * om2
    jo2 = jm[2, 0] * om0 + jm[2, 1] * om1 + jm[2, 2] * om2
    dom0 = st[S_QOM] + gains[G_K_OMEGA_O] * jo0  # §7.6 Delta_Omega hat
    dom1 = st[S_QOM + 1] + gains[G_K_OMEGA_O + 1] * jo1
    dom2 = st[S_QOM + 2] + gains[G_K_OMEGA_O + 2] * jo2
    gy0 = om1 * jo2 - om2 * jo1  # Omega x J Omega
    gy1 = om2 * jo0 - om0 * jo2
    gy2 = om0 * jo1 - om1 * jo0
    if b3z > B3Z_MIN:
        psi = math.atan2(r[1, 0], r[0, 0])
        psi_ref = wrap_angle(psi - psi_d)
        if levant or central:
            al0, al1, al2, cr0, cr1, cr2, psi_tilde, v_zeta = attitude_virtual_control(
                r, zc0, zc1, zcd0, zcd1, t, psi_ref, gains
            )
        if levant:
            if init:
                st[S_LEV_Z0] = al0
                st[S_LEV_Z0 + 1] = al1
                st[S_LEV_Z0 + 2] = al2
                for c in range(3):
                    st[S_LEV_Z1 + c] = 0.0
            ald0, ald1, ald2 = st[S_LEV_Z1], st[S_LEV_Z1 + 1], st[S_LEV_Z1 + 2]
        elif central:
            # exact directional derivative along (R S(Omega), zc_dot, zc_ddot, 1), central difference
            omega = (om0, om1, om2)
            _perturb_rotation(r, omega, h_al, rw[1])
            _perturb_rotation(r, omega, -h_al, rw[2])
            ap0, ap1, ap2, _, _, _, _, _ = attitude_virtual_control(
                rw[1], zc0 + h_al * zcd0, zc1 + h_al * zcd1,
                zcd0 + h_al * zcdd0, zcd1 + h_al * zcdd1, t + h_al, psi_tilde, gains,
            )  # fmt: skip
            am0, am1, am2, _, _, _, _, _ = attitude_virtual_control(
                rw[2], zc0 - h_al * zcd0, zc1 - h_al * zcd1,
                zcd0 - h_al * zcdd0, zcd1 - h_al * zcdd1, t - h_al, psi_tilde, gains,
            )  # fmt: skip
            ald0 = (ap0 - am0) / (2.0 * h_al)
            ald1 = (ap1 - am1) / (2.0 * h_al)
            ald2 = (ap2 - am2) / (2.0 * h_al)
        else:  # the same directional derivative in forward mode
            al0, al1, al2, ald0, ald1, ald2, cr0, cr1, cr2, psi_tilde, v_zeta = _attitude_law_dot(
                r, om0, om1, om2, zc0, zc1, zcd0, zcd1, zcdd0, zcdd1, psi_ref, psi, e_psi, gains
            )
    else:
        # overturned or on the horizon: the tilt law is undefined; damp the rates only
        flags |= FLAG_SINGULAR
        if levant and init:
            for c in range(3):
                st[S_LEV_Z0 + c] = 0.0
                st[S_LEV_Z1 + c] = 0.0
        al0 = al1 = al2 = 0.0
        cr0 = cr1 = cr2 = 0.0
        ald0 = ald1 = ald2 = 0.0
        psi_tilde = wrap_angle(math.atan2(r[1, 0], r[0, 0]) - psi_d)
        v_zeta = math.inf
    oe0 = om0 - al0
    oe1 = om1 - al1
    oe2 = om2 - al2
    # §7.5: tau = -K_O O_e + J alpha_dot + O x J O - gamma^T psi~ - [A^T w; 0] - Delta_O hat
    jad0 = jm[0, 0] * ald0 + jm[0, 1] * ald1 + jm[0, 2] * ald2
    jad1 = jm[1, 0] * ald0 + jm[1, 1] * ald1 + jm[1, 2] * ald2
    jad2 = jm[2, 0] * ald0 + jm[2, 1] * ald1 + jm[2, 2] * ald2
    tau0 = -gains[G_K_OMEGA] * oe0 + jad0 + gy0 - cr0 - dom0
    tau1 = -gains[G_K_OMEGA + 1] * oe1 + jad1 + gy1 - cr1 - dom1
    tau2 = -gains[G_K_OMEGA + 2] * oe2 + jad2 + gy2 - cr2 - dom2
    taus = (tau0, tau1, tau2)

    # ---- outputs -----------------------------------------------------------------------------
    out_wrench[0] = thrust
    for c in range(3):
        tc = min(max(taus[c], -tau_max[c]), tau_max[c])
        if tc != taus[c]:
            flags |= FLAG_TORQUE_SAT
        out_wrench[1 + c] = tc

    # ---- store the t_k quantities for the next Euler update ---------------------------------
    prev = (
        (S_PREV_V, v0, v1, v2),
        (S_PREV_B3, r[0, 2], r[1, 2], r[2, 2]),
        (S_PREV_OMEGA, om0, om1, om2),
        (S_PREV_S, s0, s1, s2),
        (S_PREV_U0, u00, u01, u02),
        (S_PREV_B3D, b3d0, b3d1, b3d2),
        (S_PREV_VE, ve0, ve1, ve2),
        (S_PREV_ALPHA, al0, al1, al2),
    )
    for idx, x0, x1, x2 in prev:
        st[idx] = x0
        st[idx + 1] = x1
        st[idx + 2] = x2
    st[S_PREV_ZETA_D] = zd0
    st[S_PREV_ZETA_D + 1] = zd1
    st[S_READY] = 1.0

    # ---- diagnostics -------------------------------------------------------------------------
    vec3 = (
        (D_ALPHA, al0, al1, al2),
        (D_OMEGA_E, oe0, oe1, oe2),
        (D_VARTHETA, th0, th1, th2),
        (D_VT_HAT, vt0, vt1, vt2),
        (D_S_HAT, sh0, sh1, sh2),
        (D_VARTHETA_DOT, thd0, thd1, thd2),
        (D_U0, u00, u01, u02),
        (D_DX_HAT, dx0, dx1, dx2),
        (D_DOM_HAT, dom0, dom1, dom2),
        (D_ALPHA_DOT, ald0, ald1, ald2),
        (D_V_E, ve0, ve1, ve2),
        (D_TAU_UNSAT, tau0, tau1, tau2),
    )
    for idx, x0, x1, x2 in vec3:
        out_diag[idx] = x0
        out_diag[idx + 1] = x1
        out_diag[idx + 2] = x2
    out_diag[D_PSI_D] = psi_d
    out_diag[D_DU_NORM] = du_norm
    out_diag[D_ZETA_C] = zc0
    out_diag[D_ZETA_C + 1] = zc1
    out_diag[D_ZETA_D] = zd0
    out_diag[D_ZETA_D + 1] = zd1
    out_diag[D_PSI_TILDE] = psi_tilde
    out_diag[D_B3Z] = b3z
    out_diag[D_XI_NORM] = math.sqrt(st[S_XI] ** 2 + st[S_XI + 1] ** 2 + st[S_XI + 2] ** 2)
    out_diag[D_V_ZETA] = v_zeta
    out_diag[D_Z_MAX] = z_max

    # ---- last line of defence: never return or keep a non-finite value --------------------
    if not (all_finite(out_wrench, 0, 4) and all_finite(st, 0, STATE_SIZE)):
        for c in range(STATE_SIZE):
            st[c] = st_backup[c]
        _hold_command(applied, mass, f_max, tau_max, gains, out_wrench)
        flags |= FLAG_SINGULAR
    return flags


@njit(cache=True, error_model="numpy")
def slot_count(obs_dim):
    """Number K of neighbour slots in an observation row of length ``obs_dim`` (with or
    without the 4 expert numbers appended); -1 if ``obs_dim`` fits neither layout."""
    rest = obs_dim - O_SLOTS
    if rest >= 0 and rest % O_SLOT_SIZE == 0:
        return rest // O_SLOT_SIZE
    rest -= O_EXPERT_SIZE
    if rest >= 0 and rest % O_SLOT_SIZE == 0:
        return rest // O_SLOT_SIZE
    return -1


@njit(cache=True, error_model="numpy")
def expert_kernel(obs, applied_prev, state, needs_init, mass, inertia, f_max, tau_max, funnel, gains, dt,
                  out_wrench, out_flags, out_diag):  # fmt: skip
    """The expert controller for every vehicle of every swarm; see the module docstring."""
    expert_kernel_offset(obs, applied_prev, np.zeros((0, 0, 3)), state, needs_init, mass, inertia, f_max, tau_max,
                         funnel, gains, dt, out_wrench, out_flags, out_diag)


@njit(cache=True, error_model="numpy")
def expert_kernel_offset(obs, applied_prev, v_offset, state, needs_init, mass, inertia, f_max, tau_max, funnel,
                         gains, dt, out_wrench, out_flags, out_diag):  # fmt: skip
    """:func:`expert_kernel` with an external velocity input ``v_offset`` ``(B, N, 3)`` or
    ``(B, N, 4)``: the velocity reference becomes ``w vartheta + dv`` with ``dv = v_offset[..., :3]``
    (m/s, world) and ``w = v_offset[..., 3]`` (1 when there are 3 columns), its time derivative
    ``w d(vartheta)/dt``. ``w = 1`` adds ``dv`` to the expert's profile (the residual of
    ``action_mode="residual_velocity"``); ``w = 0`` replaces the profile by the command ``dv``
    (``action_mode="velocity"``). The thrust, attitude and tilt-barrier loops stay the expert's.
    An empty ``(0, 0, 3)`` array means no input."""
    expert_batch(obs, applied_prev, v_offset, state, needs_init, mass, inertia, f_max, tau_max, funnel, gains, dt,
                 out_wrench, out_flags, out_diag, True)


@njit(cache=True, error_model="numpy")
def expert_batch(obs, applied_prev, v_offset, state, needs_init, mass, inertia, f_max, tau_max, funnel,
                 gains, dt, out_wrench, out_flags, out_diag, euler):  # fmt: skip
    """:func:`expert_kernel_offset`; ``euler`` false skips the desired roll and pitch of the
    diagnostics (``D_PHI_D``, ``D_THETA_D`` keep their previous values). The env-hosted expert
    writes them at the last control sample of an agent step only, the one its diagnostics
    show."""
    n_b, n_n, n_d = obs.shape
    has_offset = v_offset.shape[0] > 0
    if has_offset and (v_offset.shape[0] != n_b or v_offset.shape[1] != n_n or not 3 <= v_offset.shape[2] <= 4):
        raise ValueError("expert_kernel_offset: v_offset must have shape (B, N, 3) or (B, N, 4)")
    zero3 = np.zeros(3)
    n_slots = slot_count(n_d)
    if n_slots < 0:
        raise ValueError("expert_kernel: obs.shape[2] is not 22 + 8 K (+ 4) for any K")
    if state.shape[0] != n_b or state.shape[1] != n_n or state.shape[2] != STATE_SIZE:
        raise ValueError("expert_kernel: state must have shape (B, N, STATE_SIZE)")
    if out_diag.shape[0] != n_b or out_diag.shape[1] != n_n or out_diag.shape[2] != NDIAG:
        raise ValueError("expert_kernel: out_diag must have shape (B, N, NDIAG)")
    if (applied_prev.shape[0] != n_b or applied_prev.shape[1] != n_n or applied_prev.shape[2] != 4
            or out_wrench.shape[0] != n_b or out_wrench.shape[1] != n_n or out_wrench.shape[2] != 4):  # fmt: skip
        raise ValueError("expert_kernel: applied_prev and out_wrench must have shape (B, N, 4)")
    if (out_flags.shape[0] != n_b or out_flags.shape[1] != n_n or needs_init.shape[0] != n_b
            or mass.shape[0] != n_b or mass.shape[1] != n_n or f_max.shape[0] != n_b or f_max.shape[1] != n_n
            or inertia.shape[0] != n_b or inertia.shape[1] != n_n
            or tau_max.shape[0] != n_b or tau_max.shape[1] != n_n):  # fmt: skip
        raise ValueError("expert_kernel: per-vehicle arrays must lead with (B, N)")
    if gains.shape[0] != NGAINS or funnel.shape[0] != 5:
        raise ValueError("expert_kernel: gains must have NGAINS entries and funnel 5")
    rw = np.empty((3, 3, 3))  # workspace: R and its two perturbations (§7.5)
    st_backup = np.empty(STATE_SIZE)
    memo = np.full(1 + FUNNEL_TERMS, np.nan)
    # the arguments, borrowed: the per-vehicle views and calls below then cost no atomic
    # reference counting (quadformation_env._borrow; the caller keeps the arrays alive). The
    # local workspaces are borrowed in the call itself, so they outlive it.
    obs, applied_prev, v_offset, state = borrow(obs), borrow(applied_prev), borrow(v_offset), borrow(state)
    needs_init, mass, inertia, f_max = borrow(needs_init), borrow(mass), borrow(inertia), borrow(f_max)
    tau_max, funnel, gains = borrow(tau_max), borrow(funnel), borrow(gains)
    out_wrench, out_flags, out_diag = borrow(out_wrench), borrow(out_flags), borrow(out_diag)
    for b in range(n_b):
        for i in range(n_n):
            out_flags[b, i] = _vehicle_law(
                obs[b, i], n_slots, applied_prev[b, i], state[b, i], needs_init[b],
                mass[b, i], inertia[b, i], f_max[b, i], tau_max[b, i], funnel, gains, dt,
                out_wrench[b, i], out_diag[b, i], borrow(rw), borrow(st_backup),
                v_offset[b, i] if has_offset else borrow(zero3), euler, borrow(memo),
            )  # fmt: skip


def make_state(num_envs: int, num_vehicles: int) -> np.ndarray:
    """A zeroed ``(B, N, STATE_SIZE)`` state array (every vehicle initialises on first call)."""
    return np.zeros((num_envs, num_vehicles, STATE_SIZE), dtype=np.float64)


def make_outputs(num_envs: int, num_vehicles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zeroed ``(out_wrench, out_flags, out_diag)`` arrays for :func:`expert_kernel`."""
    return (
        np.zeros((num_envs, num_vehicles, 4), dtype=np.float64),
        np.zeros((num_envs, num_vehicles), dtype=np.int64),
        np.zeros((num_envs, num_vehicles, NDIAG), dtype=np.float64),
    )
