"""Physics of the compiled integrator, checked against analytic solutions and invariants."""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pytest

from quadformation_env.dynamics import (
    GRAVITY,
    euler_zyx_to_rotation,
    integrate,
    paper_wind,
    quaternion_to_rotation,
    rotation_to_euler_zyx,
    rotation_to_quaternion,
    so3_exp,
)

J_PAPER = np.diag([0.18, 0.34, 0.28])
EDGES = np.array([[0, 1]], dtype=np.int64)


def run(x0, wrench, t_end, dt, mass=8.2, inertia=J_PAPER, dist_fn=None):
    """Integrate one swarm from ``x0`` (N, 13) with a constant wrench for ``t_end`` seconds."""
    x = np.ascontiguousarray(np.asarray(x0, dtype=np.float64)[None].copy())
    n = x.shape[1]
    steps = round(t_end / dt)
    b = 1
    m = np.full((b, n), mass)
    jm = np.broadcast_to(inertia, (b, n, 3, 3)).copy()
    ji = np.linalg.inv(jm)
    w = np.broadcast_to(np.asarray(wrench, dtype=np.float64), (b, n, 4)).copy()
    edges = EDGES if n > 1 else np.zeros((0, 2), dtype=np.int64)  # (a lone vehicle has no edge to check)
    ne = len(edges)
    out = [np.zeros((b, n)), np.zeros((b, ne)), np.zeros((b, ne)), np.zeros((b, n)), np.zeros(b, dtype=np.int64)]
    funnel = np.array([0.5, 0.1, 100.0, 0.1, 0.1])
    limits = np.array([1e6, 1e6])
    chunk = 100 if steps % 100 == 0 else 1
    stage = np.arange(2 * chunk + 1) * 0.5 * dt
    for k in range(steps // chunk):
        t0 = k * chunk * dt
        if dist_fn is None:
            dist = np.zeros((b, 2 * chunk + 1, n, 6))
        else:
            dist = np.ascontiguousarray(dist_fn((t0 + stage)[None], n))
        integrate(x, w, m, jm, ji, dist, np.array([t0]), dt, chunk, edges, np.ones(ne), funnel, limits, *out)
        assert out[-1][0] == 0
    return x[0]


def rest_state(n=2, rot=None):
    x = np.zeros((n, 13))
    x[:, 0] = np.arange(n) * 2.0
    x[:, 6] = 1.0
    if rot is not None:
        x[:, 6:10] = rotation_to_quaternion(rot)
    return x


def test_hover_equilibrium_stays_put_for_10s():
    x0 = rest_state()
    x = run(x0, [8.2 * GRAVITY, 0, 0, 0], 10.0, 1e-3)
    assert np.max(np.abs(x - x0)) < 1e-9


def test_free_fall_matches_half_g_t_squared():
    x0 = rest_state()
    t = 3.0
    x = run(x0, [0, 0, 0, 0], t, 1e-3)
    np.testing.assert_allclose(x[:, 2], -0.5 * GRAVITY * t * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[:, 5], -GRAVITY * t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[:, [0, 1]], x0[:, [0, 1]], atol=1e-12)


def test_torque_free_rotation_conserves_momentum_and_energy():
    x0 = rest_state(1)
    x0[0, 10:13] = [1.0, 0.2, 2.0]  # tumbling about a non-principal axis
    j = J_PAPER

    def invariants(x):
        r = quaternion_to_rotation(x[0, 6:10])
        w = x[0, 10:13]
        return r @ (j @ w), 0.5 * w @ j @ w

    l0, e0 = invariants(x0)
    x = run(x0, [0, 0, 0, 0], 10.0, 1e-3)
    l1, e1 = invariants(x)
    assert np.linalg.norm(l1 - l0) / np.linalg.norm(l0) < 1e-9
    assert abs(e1 - e0) / e0 < 1e-9


def test_rotation_stays_orthonormal():
    x0 = rest_state(1)
    x0[0, 10:13] = [3.0, -2.0, 5.0]
    x = run(x0, [50.0, 0.3, -0.2, 0.1], 5.0, 1e-3, dist_fn=paper_wind())
    r = quaternion_to_rotation(x[0, 6:10])
    assert abs(np.linalg.norm(x[0, 6:10]) - 1.0) < 1e-12
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


def test_rk4_is_fourth_order_in_sim_dt():
    rot0 = euler_zyx_to_rotation(np.array([[0.3, -0.2, 0.5]]))
    x0 = rest_state(1, rot0)
    x0[0, 3:6] = [1.0, -0.5, 0.2]
    x0[0, 10:13] = [2.0, -1.0, 3.0]
    wrench = [90.0, 2.0, -1.0, 0.5]
    t_end = 1.0
    ref = run(x0, wrench, t_end, 1e-3 / 16, dist_fn=paper_wind())
    errs = []
    for dt in (2e-2, 1e-2, 5e-3):
        x = run(x0, wrench, t_end, dt, dist_fn=paper_wind())
        errs.append(np.max(np.abs(x - ref)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), (errs, orders)
    assert np.all(orders < 4.5), (errs, orders)


def test_constant_wrench_against_independent_integration():
    """Constant torque about body x from rest and constant thrust: analytic attitude,
    position from an independent fine quadrature of the acceleration."""
    tau, f, m, t_end = 0.9, 100.0, 8.2, 1.0
    x0 = rest_state(1)
    x = run(x0, [f, tau, 0, 0], t_end, 1e-3)
    alpha = tau / J_PAPER[0, 0]
    theta = 0.5 * alpha * t_end**2
    r_exact = so3_exp(np.array([theta, 0.0, 0.0]))
    np.testing.assert_allclose(quaternion_to_rotation(x[0, 6:10]), r_exact, atol=1e-10)
    np.testing.assert_allclose(x[0, 10:13], [alpha * t_end, 0, 0], atol=1e-10)
    # Independent integration of p'' = f/m (0, -sin th, cos th) - g e3, th = alpha t^2 / 2.
    ts = np.linspace(0.0, t_end, 400_001)
    th = 0.5 * alpha * ts**2
    acc = np.stack([0 * ts, -f / m * np.sin(th), f / m * np.cos(th) - GRAVITY], -1)
    dt = ts[1] - ts[0]
    vel = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (acc[1:] + acc[:-1]) * dt, 0)])
    pos = np.concatenate([[np.zeros(3)], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * dt, 0)])
    np.testing.assert_allclose(x[0, 3:6], vel[-1], atol=1e-8)
    np.testing.assert_allclose(x[0, 0:3], pos[-1], atol=1e-8)


def test_euler_and_quaternion_conversions_round_trip():
    rng = np.random.default_rng(0)
    e = rng.uniform([-1.5, -1.5, -3.1], [1.5, 1.5, 3.1], size=(50, 3))
    r = euler_zyx_to_rotation(e)
    np.testing.assert_allclose(rotation_to_euler_zyx(r), e, atol=1e-12)
    np.testing.assert_allclose(quaternion_to_rotation(rotation_to_quaternion(r)), r, atol=1e-12)
    # R e3 is the thrust axis: b3_z = cos(phi) cos(theta).
    np.testing.assert_allclose(r[:, 2, 2], np.cos(e[:, 0]) * np.cos(e[:, 1]), atol=1e-12)


def test_nonfinite_state_is_flagged_and_restored():
    x = rest_state()[None].copy()
    x0 = x.copy()
    b, n = 1, 2
    out = [np.zeros((b, n)), np.zeros((b, 1)), np.zeros((b, 1)), np.zeros((b, n)), np.zeros(b, dtype=np.int64)]
    w = np.zeros((b, n, 4))
    w[0, 0, 0] = np.inf
    jm = np.broadcast_to(J_PAPER, (b, n, 3, 3)).copy()
    integrate(x, w, np.full((b, n), 8.2), jm, np.linalg.inv(jm), np.zeros((b, 5, n, 6)), np.zeros(1), 1e-3, 2,
              EDGES, np.array([1.0]), np.array([0.5, 0.1, 100.0, 0.1, 0.1]), np.array([1e3, 1e3]), *out)
    assert out[-1][0] == 1
    np.testing.assert_array_equal(x, x0)


@pytest.mark.parametrize("n", [3, 5])
def test_batched_rk4_equals_each_swarm_alone_and_isolates_a_failure(n):
    """``integrate`` holds the vehicles of a group of swarms in blocks of 8 lanes: a batch that
    fills neither its blocks nor one group (B N = 300 and 500 vehicles, over 256 a group) gives
    each swarm, bit for bit, what the swarm gives alone, over three calls that accumulate the
    constraint extremes. One swarm's infinite thrust flags and restores that swarm only."""
    rng = np.random.default_rng(8)
    b = 100
    x = np.zeros((b, n, 13))
    x[..., 0:3] = rng.uniform(-3, 3, (b, n, 3))
    x[..., 3:6] = rng.normal(0, 0.5, (b, n, 3))
    q = rng.normal(size=(b, n, 4))
    x[..., 6:10] = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x[..., 10:13] = rng.normal(0, 0.3, (b, n, 3))
    mass = rng.uniform(6, 10, (b, n))
    jm = np.diag([0.5, 0.5, 0.9]) * rng.uniform(0.8, 1.2, (b, n, 1, 1))
    wrench = np.concatenate([(mass * GRAVITY)[..., None] * rng.uniform(0.8, 1.2, (b, n, 1)),
                             rng.normal(0, 0.2, (b, n, 3))], -1)
    wrench[17, 1, 0] = np.inf
    dist = rng.normal(0, 0.5, (b, 5, n, 6))
    edges = np.array([[i, i + 1] for i in range(n - 1)], dtype=np.int64)
    fun = (edges, np.full(n - 1, 1.5), np.array([0.5, 0.1, 100.0, 0.1, 0.1]), np.array([1e3, 1e3]))

    def outputs(m):
        return [np.zeros((m, n)), np.zeros((m, n - 1)), np.zeros((m, n - 1)), np.zeros((m, n)),
                np.zeros(m, dtype=np.int64)]

    xb, ob = x.copy(), outputs(b)
    for call in range(3):
        integrate(xb, wrench, mass, jm, np.linalg.inv(jm), dist, np.full(b, 0.002 * call), 1e-3, 2, *fun, *ob,
                  call > 0)
    for k in range(b):
        xk, ok = x[k:k + 1].copy(), outputs(1)
        for call in range(3):
            integrate(xk, wrench[k:k + 1], mass[k:k + 1], jm[k:k + 1], np.linalg.inv(jm[k:k + 1]), dist[k:k + 1],
                      np.full(1, 0.002 * call), 1e-3, 2, *fun, *ok, call > 0)
        np.testing.assert_array_equal(xb[k], xk[0])
        for got, alone in zip(ob, ok, strict=True):
            np.testing.assert_array_equal(got[k], alone[0])
    assert ob[-1][17] == 1 and np.count_nonzero(ob[-1]) == 1
    np.testing.assert_array_equal(xb[17], x[17])


def test_sincos_turns_is_sine_and_cosine_to_rounding():
    """The Box-Muller angle's sine and cosine without libm: within 3e-16 of the exact values
    (long-double reference) everywhere on [0, 1), quadrant boundaries included."""
    from quadformation_env.dynamics.rng import sincos_turns

    rng = np.random.default_rng(0)
    eighths = np.arange(8) / 8.0
    us = np.concatenate([rng.random(20000), eighths, np.nextafter(eighths[1:], 0), np.nextafter(eighths, 1),
                         [np.nextafter(1.0, 0)]])  # fmt: skip
    got = np.array([sincos_turns(u) for u in us])
    pi_l = np.longdouble("3.14159265358979323846264338327950288")
    ang = 2 * pi_l * us.astype(np.longdouble)
    if np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps:
        pytest.skip("no extended precision for the reference")
    np.testing.assert_allclose(got[:, 0], np.sin(ang).astype(np.float64), rtol=0, atol=3e-16)
    np.testing.assert_allclose(got[:, 1], np.cos(ang).astype(np.float64), rtol=0, atol=3e-16)


def test_gaussians_follow_the_box_muller_definition_bit_for_bit():
    """The split loops of ``gaussians`` give, for even and odd lengths, exactly the numbers of
    Box-Muller written one pair at a time: splitmix64 in Python integers, the compiled
    logarithm (:func:`log_normal`), libm's square root (``math``), the compiled angle
    (:func:`sincos_turns`)."""
    from quadformation_env.dynamics.elementary import log_normal
    from quadformation_env.dynamics.rng import gaussians, sincos_turns

    log = nb.njit(lambda u: log_normal(u))

    mask = (1 << 64) - 1

    def mix(z):
        z = (z + 0x9E3779B97F4A7C15) & mask
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & mask
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & mask
        return z ^ (z >> 31)

    def reference(key, counter, m):
        base = mix(key ^ mix(counter))
        out = []
        for k in range(0, m, 2):
            u1 = ((mix((base + k + k + 1) & mask) >> 11) + 0.5) * 2.0**-53
            u2 = (mix((base + k + k + 2) & mask) >> 11) * 2.0**-53
            r = math.sqrt(-2.0 * log(u1))
            sn, cs = sincos_turns(u2)
            out += [r * cs, r * sn]
        return np.array(out[:m])

    rng = np.random.default_rng(3)
    for m in (1, 2, 7, 15, 44, 45):
        for _ in range(20):
            key, counter = int(rng.integers(0, 2**63)) * 2 + 1, int(rng.integers(0, 2**40))
            out = np.empty(m)
            gaussians(np.uint64(key), np.uint64(counter), out)
            np.testing.assert_array_equal(out, reference(key, counter, m))


def test_gaussian_rows_are_gaussians_row_by_row():
    """Every row of the batched draw is, bit for bit, the single-row draw of its key and counter."""
    from quadformation_env.dynamics.rng import gaussian_rows, gaussians

    rng = np.random.default_rng(4)
    for m in (1, 2, 3, 15, 44, 45):
        keys = rng.integers(0, 2**63, 37).astype(np.uint64)
        counters = rng.integers(0, 2**40, 37).astype(np.uint64)
        out = np.empty((37, m))
        gaussian_rows(keys, counters, out)
        one = np.empty(m)
        for b in range(37):
            gaussians(keys[b], counters[b], one)
            np.testing.assert_array_equal(out[b], one)


def _ulps(got, ref):
    return np.abs(got - ref) / np.spacing(np.abs(ref))


def test_log_normal_is_libm_log_to_two_ulp():
    """The compiled logarithm against libm's on the Box-Muller uniforms, near 1 and over the
    whole normal range (within 1 ulp on the uniforms, 2 elsewhere)."""
    from quadformation_env.dynamics.elementary import log_normal

    @nb.njit(error_model="numpy")
    def logs(a, out):
        for k in range(a.shape[0]):
            out[k] = log_normal(a[k])

    rng = np.random.default_rng(5)
    unit = (rng.integers(0, 2**53, 200_000) + 0.5) * 2.0**-53
    cases = [(unit, 1.0), (1.0 + rng.uniform(-1e-3, 1e-3, 100_000), 2.0),
             (np.exp(rng.uniform(-708, 709, 100_000)), 2.0), (np.array([2.0**-1022, 1.0, 2.0, np.sqrt(2.0)]), 1.0)]
    for a, bound in cases:
        out = np.empty_like(a)
        logs(a, out)
        ref = np.log(a)
        nz = ref != 0
        assert np.all(out[~nz] == 0.0)
        assert _ulps(out[nz], ref[nz]).max() <= bound


def test_sincos_radians_is_libm_to_two_ulp():
    """The compiled sine and cosine against libm's, over the reduction's whole range."""
    from quadformation_env.dynamics.elementary import SINCOS_RADIANS_MAX, sincos_radians

    @nb.njit(error_model="numpy")
    def sc(a, s, c):
        for k in range(a.shape[0]):
            s[k], c[k] = sincos_radians(a[k])

    rng = np.random.default_rng(6)
    quarter = np.arange(-8, 9) * (np.pi / 4)
    for a in (rng.uniform(-4, 4, 100_000), rng.uniform(0, 2000, 100_000),
              rng.uniform(-SINCOS_RADIANS_MAX, SINCOS_RADIANS_MAX, 100_000), quarter):
        s, c = np.empty_like(a), np.empty_like(a)
        sc(a, s, c)
        np.testing.assert_allclose(s, np.sin(a), rtol=0, atol=2.3e-16)
        np.testing.assert_allclose(c, np.cos(a), rtol=0, atol=2.3e-16)
        big = np.abs(np.sin(a)) > 1e-3  # relative error where the value is not a near-zero
        assert _ulps(s[big], np.sin(a)[big]).max() <= 2.0


def test_sinusoids_are_the_formula_inside_and_beyond_the_fast_range():
    """``sinusoids_into`` (compiled sine and cosine) gives the disturbance formula to rounding,
    the same value for every vehicle; beyond ``SINCOS_RADIANS_MAX`` it takes libm's."""
    from quadformation_env.dynamics.disturbances import SinusoidalDisturbance
    from quadformation_env.dynamics.elementary import SINCOS_RADIANS_MAX

    d = SinusoidalDisturbance(bias=(1.0, 1.0, 0.0, 0.5, 1.5, 0.0), freqs=(2.0, 0.3),
                              cos_amp=((0.5, 0.5, 0.5, 0.0, 0.0, 0.1), (0.2, 0.0, 0.0, 0.0, 0.3, 0.0)),
                              sin_amp=((0.0, 0.0, 0.0, 0.5, 0.2, 0.1), (0.0, 0.1, 0.0, 0.0, 0.0, 0.4)))
    bias, freqs, ca, sa = d.sinusoids()
    for t in (np.linspace(0.0, 60.0, 777), np.array([0.0, 1.0, SINCOS_RADIANS_MAX])):  # 2e6 rad: libm's branch
        out = d(t, 4)
        ref = bias + np.cos(np.outer(t, freqs)) @ ca + np.sin(np.outer(t, freqs)) @ sa
        assert out.shape == (t.size, 4, 6)
        for i in range(4):
            np.testing.assert_allclose(out[:, i], ref, rtol=0, atol=1e-15)
    zero = SinusoidalDisturbance(bias=(1.0, 2.0, 3.0, 0.0, 0.0, 0.5))
    np.testing.assert_array_equal(zero(np.linspace(0, 1, 5), 2), np.broadcast_to(zero.bias, (5, 2, 6)))


def test_rodrigues_coefficients_of_the_attitude_noise():
    """``sin th / th`` and ``(1 - cos th) / th^2`` (the attitude noise's rotation): the series
    below ``th = 1/2`` against an extended-precision reference, libm's formula above, exact
    limits at 0."""
    from quadformation_env.envs.sensors import _rodrigues_coefficients

    coef = nb.njit(lambda t2: _rodrigues_coefficients(t2))
    assert coef(0.0) == (1.0, 0.5)
    if np.finfo(np.longdouble).eps >= np.finfo(np.float64).eps:
        pytest.skip("no extended precision for the reference")
    for th in np.concatenate([np.linspace(0.05, 0.4999, 300), np.linspace(0.5, 3.0, 50)]):
        a, c = coef(th * th)
        tl = np.longdouble(th)
        assert abs(a - float(np.sin(tl) / tl)) <= 2.3e-16
        assert abs(c - float((1 - np.cos(tl)) / (tl * tl))) <= 2.3e-16
    for th in (1e-9, 1e-5, 1e-3, 1e-2):  # where 1 - cos th cancels: the series' leading terms
        a, c = coef(th * th)
        assert abs(a - (1 - th**2 / 6 + th**4 / 120)) <= 2.3e-16
        assert abs(c - (0.5 - th**2 / 24 + th**4 / 720)) <= 2.3e-16


def test_gaussians_are_standard_normal():
    """The counter-based draws: mean 0, variance 1, Gaussian tails and no correlation between
    neighbouring indices or counters (4e5 draws)."""
    from quadformation_env.dynamics.rng import gaussians

    out = np.empty(45)
    draws = []
    for c in range(9000):
        gaussians(np.uint64(12345), np.uint64(c), out)
        draws.append(out.copy())
    g = np.array(draws)
    x = g.ravel()
    assert abs(x.mean()) < 5e-3 and abs(x.var() - 1) < 1e-2
    assert abs(np.mean(np.abs(x) > 1.959964) - 0.05) < 2e-3  # two-sided 5 % tail
    assert abs(np.mean(x**4) - 3) < 0.05  # kurtosis
    assert abs(np.corrcoef(g[:, :-1].ravel(), g[:, 1:].ravel())[0, 1]) < 5e-3  # index k vs k + 1 (cos, sin pairs)
    assert abs(np.corrcoef(g[:-1].ravel(), g[1:].ravel())[0, 1]) < 5e-3  # counter c vs c + 1


def test_funnel_bounds_host_side_is_the_kernels_function():
    """``Funnel.bounds`` evaluates :func:`dynamics.funnel_bounds` (the one implementation the
    kernels inline), keeps the shape of ``t``, and the rates are the walls' time derivatives."""
    from quadformation_env.dynamics import funnel_bounds
    from quadformation_env.scenarios import Funnel

    fun = Funnel(L0=0.8, L_inf=0.1, U0=50.0, U_inf=0.3, a=0.7)
    t = np.linspace(0.0, 30.0, 12).reshape(3, 4)
    lo, up = fun.bounds(t)
    assert lo.shape == up.shape == (3, 4)
    for k, tk in enumerate(t.ravel()):
        bl, bu, bl_dot, bu_dot = funnel_bounds(fun.as_array(), float(tk))
        assert (lo.ravel()[k], up.ravel()[k]) == (bl, bu)
        h = 1e-6
        lp, upp, _, _ = funnel_bounds(fun.as_array(), float(tk) + h)
        lm, upm, _, _ = funnel_bounds(fun.as_array(), float(tk) - h)
        assert bl_dot == pytest.approx((lp - lm) / (2 * h), rel=1e-6, abs=1e-9)
        assert bu_dot == pytest.approx((upp - upm) / (2 * h), rel=1e-6, abs=1e-9)
    lo0, up0 = fun.bounds(0.0)
    assert lo0.shape == () and float(lo0) == -0.8 and float(up0) == 50.0
