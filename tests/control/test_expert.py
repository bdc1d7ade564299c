"""Unit tests of the expert controller (``docs/controller.md`` §4-§7) and its gains.

Every identity is checked against an independent finite difference of the underlying
kinematics, never against a second copy of the law.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from quadformation_env import obs_layout as ol
from quadformation_env.control import expert as ex
from quadformation_env.control import gains as gains_mod
from quadformation_env.control.gains import NGAINS, ExpertGains

FUNNEL = np.array([0.91, 0.2, 399.0, 0.2, 0.1])  # docs/controller.md §8
M = 8.2
J = np.diag([0.18, 0.34, 0.28])


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def so3_exp(w):
    th = np.linalg.norm(w)
    s = skew(w)
    if th < 1e-12:
        return np.eye(3) + s
    return np.eye(3) + math.sin(th) / th * s + (1 - math.cos(th)) / th**2 * s @ s


def euler_zyx(phi, theta, psi):
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1.0]])
    ry = np.array([[ct, 0, st], [0, 1.0, 0], [-st, 0, ct]])
    rx = np.array([[1.0, 0, 0], [0, cf, -sf], [0, sf, cf]])
    return rz @ ry @ rx


def make_obs(pos, vel, rot, omega, p_target, t, adjacency, d=1.0, leader=None, funnel=FUNNEL):
    """Observation rows ``(1, N, D)`` from true states (no noise), in the obs_layout layout."""
    n = len(pos)
    k = int(max(adjacency.sum(1)))
    lo, up, _, _ = ex.funnel_bounds(funnel, t)
    obs = np.zeros((1, n, ol.obs_dim(k)))
    leader = n - 1 if leader is None else leader
    for i in range(n):
        row = obs[0, i]
        row[ol.VEL] = vel[i]
        row[ol.ROT] = rot[i].ravel()
        row[ol.OMEGA] = omega[i]
        row[ol.TARGET] = p_target - pos[i]
        row[ol.TIME] = t
        row[ol.FUNNEL_L] = lo
        row[ol.FUNNEL_U] = up
        row[ol.LEADER] = 1.0 if i == leader else 0.0
        slot = 0
        for j in range(n):
            if adjacency[i, j]:
                s = ol.slot_start(slot)
                row[s + ol.SLOT_MASK] = 1.0
                row[s + ol.SLOT_DIST] = d
                row[s + ol.SLOT_RELPOS.start : s + ol.SLOT_RELPOS.stop] = pos[j] - pos[i]
                row[s + ol.SLOT_RELVEL.start : s + ol.SLOT_RELVEL.stop] = vel[j] - vel[i]
                slot += 1
    return obs


def run_kernel(obs, state=None, applied=None, init=True, gains=None, dt=0.002, tau_max=500.0):
    b, n, _ = obs.shape
    state = ex.make_state(b, n) if state is None else state
    applied = np.zeros((b, n, 4)) if applied is None else applied
    g = (gains or ExpertGains()).as_array()
    w, fl, dg = ex.make_outputs(b, n)
    mass = np.full((b, n), M)
    inertia = np.broadcast_to(J, (b, n, 3, 3)).copy()
    f_max = 2 * mass * ex.G
    t_max = np.full((b, n, 3), tau_max)
    ex.expert_kernel(obs, applied, state, np.full(b, init), mass, inertia, f_max, t_max, FUNNEL, g, dt, w, fl, dg)
    return w, fl, dg, state


def triangle_scene(rng, n=3, spread=3.0):
    pos = rng.normal(size=(n, 3)) * spread
    vel = rng.normal(size=(n, 3)) * 0.5
    rot = np.array([euler_zyx(*rng.uniform(-0.6, 0.6, 3)) for _ in range(n)])
    omega = rng.normal(size=(n, 3)) * 0.3
    return pos, vel, rot, omega


# ---------------------------------------------------------------------------------------------
# §4 funnel and barrier transform
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("t", [0.0, 3.0, 60.0])
def test_transform_zero_monotone_inverse(t):
    lo, up, lod, upd = ex.funnel_bounds(FUNNEL, t)
    z0, _, om0, c0 = ex.barrier_transform(0.0, lo, up, lod, upd, 1e-9)
    assert z0 == pytest.approx(0.0, abs=1e-12) and not c0
    assert om0 == pytest.approx(0.0, abs=1e-12)  # omega = 0 at l = 0
    ells = np.linspace(lo, up, 2001)[1:-1]
    zs = np.array([ex.barrier_transform(e, lo, up, lod, upd, 1e-9)[0] for e in ells])
    assert np.all(np.diff(zs) > 0)
    back = np.array([ex.funnel_inverse(z, lo, up) for z in zs])
    np.testing.assert_allclose(back, ells, rtol=1e-9, atol=1e-9 * (up - lo))


def test_eta_is_twice_dz_dl():
    lo, up, lod, upd = ex.funnel_bounds(FUNNEL, 2.0)
    for ell in np.linspace(lo, up, 101)[1:-1]:
        h = 1e-6 * (up - lo)
        zp = ex.barrier_transform(ell + h, lo, up, lod, upd, 1e-9)[0]
        zm = ex.barrier_transform(ell - h, lo, up, lod, upd, 1e-9)[0]
        eta = ex.barrier_transform(ell, lo, up, lod, upd, 1e-9)[1]
        assert eta == pytest.approx(2 * (zp - zm) / (2 * h), rel=1e-5)


def test_z_dot_formula_along_trajectory():
    """z_dot = eta (p~^T (v_i - v_j) - omega) along a moving edge in a shrinking funnel."""
    d = 1.0

    def p_rel(t):  # p_i - p_j
        return np.array([1.2 + 0.3 * math.sin(t), 0.4 * math.cos(2 * t), 0.2 * t])

    def v_rel(t):
        return np.array([0.3 * math.cos(t), -0.8 * math.sin(2 * t), 0.2])

    def z_of(t):
        lo, up, lod, upd = ex.funnel_bounds(FUNNEL, t)
        pr = p_rel(t)
        return ex.barrier_transform(pr @ pr - d * d, lo, up, lod, upd, 1e-9)

    for t in (0.5, 4.0, 20.0):
        h = 1e-5
        fd = (z_of(t + h)[0] - z_of(t - h)[0]) / (2 * h)
        _, eta, omega, _ = z_of(t)
        assert eta * (p_rel(t) @ v_rel(t) - omega) == pytest.approx(fd, rel=1e-6)


def test_paper_printed_inverse_is_wrong_ours_right():
    """Normalised transform T(x) = ln((ll lu + lu x)/(ll lu - ll x)); §4 / correction 8."""
    for ll, lu in ((1.0, 1.0), (0.5, 2.0)):
        xs = np.linspace(-ll, lu, 100)[1:-1]  # excludes x = 0, where the printed form is 0/0
        zs = np.log((ll * lu + lu * xs) / (ll * lu - ll * xs))
        printed = ll * lu * (np.exp(zs) - 1) / (ll * np.exp(zs) - lu)
        ours = ll * lu * (np.exp(zs) - 1) / (lu + ll * np.exp(zs))
        np.testing.assert_allclose(ours, xs, atol=1e-12)
        # our general inverse with L = -ll, U = lu is the same function
        np.testing.assert_allclose([ex.funnel_inverse(z, -ll, lu) for z in zs], xs, atol=1e-12)
        if ll == lu:
            np.testing.assert_allclose(printed, lu)  # constant: not an inverse at all
        else:
            assert not np.allclose(printed, xs)


def test_clamp_flag_and_finite_at_wall():
    lo, up, lod, upd = ex.funnel_bounds(FUNNEL, 0.0)
    for ell in (lo, up, lo - 1.0, up + 5.0):
        z, eta, om, c = ex.barrier_transform(ell, lo, up, lod, upd, 1e-9)
        assert c and np.isfinite([z, eta, om]).all()
    assert not ex.barrier_transform(0.5 * up, lo, up, lod, upd, 1e-9)[3]


def test_sat_v_properties():
    v = 2.0
    rng = np.random.default_rng(1)
    norms = np.concatenate([[0.0, 1e-9], np.logspace(-3, 6, 50)])
    vals = np.array([n * ex.sat_factor(n, v) for n in norms])
    assert np.all(vals < v) and np.all(vals <= norms + 1e-300)
    assert np.all(np.diff(vals) > 0)  # monotone in |x|
    assert vals[2] == pytest.approx(norms[2], rel=1e-6)  # identity near 0
    assert vals[-1] == pytest.approx(v, rel=1e-6)  # tends to v
    for _ in range(5):
        x = rng.normal(size=3) * 10
        assert 0 < ex.sat_factor(np.linalg.norm(x), v) <= 1  # a positive multiple of x


# ---------------------------------------------------------------------------------------------
# §7.2-§7.4 attitude kinematics and laws
# ---------------------------------------------------------------------------------------------
def random_upright(rng, max_tilt=1.2):
    r = euler_zyx(0, 0, rng.uniform(-math.pi, math.pi))
    axis = np.array([*rng.normal(size=2), 0.0])
    axis /= np.linalg.norm(axis)
    return so3_exp(axis * rng.uniform(0.05, max_tilt)) @ r


def test_tilt_matrix_det_and_kinematics():
    rng = np.random.default_rng(2)
    for _ in range(20):
        r = random_upright(rng, 1.5) if rng.random() < 0.8 else so3_exp(rng.normal(size=3) * 2)
        a11, a12, a21, a22 = ex.tilt_matrix(r)
        assert a11 * a22 - a12 * a21 == pytest.approx(r[2, 2], abs=1e-12)  # det A = b3_z
        w = rng.normal(size=3)
        h = 1e-6
        zp = (r @ so3_exp(w * h))[:2, 2]
        zm = (r @ so3_exp(-w * h))[:2, 2]
        fd = (zp - zm) / (2 * h)
        np.testing.assert_allclose(np.array([[a11, a12], [a21, a22]]) @ w[:2], fd, atol=1e-8)


def test_tangent_jacobian_and_inverse():
    rng = np.random.default_rng(3)
    for _ in range(20):
        z = rng.normal(size=2)
        z *= rng.uniform(0, 0.99) / np.linalg.norm(z)
        beta = math.sqrt(1 - z @ z)
        jy = np.array(ex.tangent_jacobian(z[0], z[1], beta)).reshape(2, 2)
        jinv = np.array(ex.tangent_jacobian_inv(z[0], z[1], beta)).reshape(2, 2)
        np.testing.assert_allclose(jy @ jinv, np.eye(2), atol=1e-9)
        h = 1e-7  # J_y = dy/dzeta of y = zeta / sqrt(1 - |zeta|^2)

        def y(q):
            return q / math.sqrt(1 - q @ q)

        fd = np.column_stack([(y(z + h * e) - y(z - h * e)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(jy, fd, rtol=1e-6, atol=1e-6)


def _random_command(rng, r):
    """A tilt command near the current tilt, and its rate and acceleration."""
    zc = r[:2, 2] + rng.normal(size=2) * 0.1
    zc *= min(1.0, 0.85 / np.linalg.norm(zc))
    return zc, rng.normal(size=2) * 0.3, rng.normal(size=2)


@pytest.mark.parametrize("law", ["tangent", "ibl_bregman"])
def test_backstepping_identities(law):
    """With Omega = alpha + Omega_e:  psi~' = -kappa1 psi~ + gamma Omega_e   (§7.4)  and
    V_zeta' = -kappa2 (.) + w^T A Omega_e,xy   (§7.3), by finite differences of the kinematics."""
    gains = ExpertGains(tilt_law=law)
    g = gains.as_array()
    rng = np.random.default_rng(4)
    for _ in range(10):
        r = random_upright(rng, 1.2)
        zc, zcd, _ = _random_command(rng, r)
        t = rng.uniform(0, 5)
        psi = math.atan2(r[1, 0], r[0, 0])
        psi_d = 0.2 * math.exp(-0.5 * t)
        ref = ex.wrap_angle(psi - psi_d)
        al0, al1, al2, cr0, cr1, cr2, psit, vz = ex.attitude_virtual_control(r, *zc, *zcd, t, ref, g)
        oe = rng.normal(size=3) * 0.5
        om = np.array([al0, al1, al2]) + oe
        h = 1e-6

        def at(s, r=r, om=om, zc=zc, zcd=zcd, t=t, ref=ref):
            rs = r @ so3_exp(om * s)
            out = ex.attitude_virtual_control(rs, *(zc + s * zcd), *zcd, t + s, ref, g)
            return out[6], out[7]

        (pp, vp), (pm, vm) = at(h), at(-h)
        theta = -math.asin(r[2, 0])
        phi = math.atan2(r[2, 1], r[2, 2])
        gamma = np.array([0.0, math.sin(phi) / math.cos(theta), math.cos(phi) / math.cos(theta)])
        assert (pp - pm) / (2 * h) == pytest.approx(-gains.kappa1 * psit + gamma @ oe, rel=1e-5, abs=1e-6)
        # w^T A Omega_e,xy from the returned cross terms cr = [A^T w; 0] + gamma^T psi~
        atw = np.array([cr0, cr1 - gamma[1] * psit])
        assert cr2 == pytest.approx(gamma[2] * psit)
        z = r[:2, 2]
        if law == "tangent":
            y = z / r[2, 2]
            yc = zc / math.sqrt(1 - zc @ zc)
            neg = -gains.kappa2 * (y - yc) @ (y - yc)
        else:
            ze = z - zc
            hb = np.zeros((2, 2))
            for node, wt in zip(ex.GL_NODES, ex.GL_WEIGHTS, strict=True):
                s = zc + node * ze
                q = 1 - s @ s
                hb += wt * (np.eye(2) / q + 2 * np.outer(s, s) / q**2)
            neg = -gains.kappa2 * ze @ hb @ ze
            w = z / (1 - z @ z) - zc / (1 - zc @ zc)
            np.testing.assert_allclose(hb @ ze, w, rtol=1e-6, atol=1e-9)  # H_bar ze = w
        assert (vp - vm) / (2 * h) == pytest.approx(neg + atw @ oe[:2], rel=1e-5, abs=1e-6)


@pytest.mark.parametrize("derivatives", ["forward", "central"])
def test_alpha_dot_is_directional_derivative(derivatives):
    """D_ALPHA_DOT equals d/dt alpha along R' = R S(Omega) (at init zeta_c' = zeta_c'' = 0)."""
    rng = np.random.default_rng(5)
    pos, vel, rot, omega = triangle_scene(rng)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    obs = make_obs(pos, vel, rot, omega, np.array([1.0, 2.0, 3.0]), 1.3, adj)
    gains = ExpertGains(derivatives=derivatives)
    _, _, dg, st = run_kernel(obs, gains=gains)
    g = gains.as_array()
    for i in range(3):
        r = rot[i]
        zc = st[0, i, ex.S_X1 : ex.S_X1 + 2]
        ref = dg[0, i, ex.D_PSI_TILDE]
        h = 1e-5

        def alpha(s, r=r, zc=zc, i=i, ref=ref):
            return np.array(ex.attitude_virtual_control(r @ so3_exp(omega[i] * s), *zc, 0.0, 0.0, 1.3 + s, ref, g)[:3])

        fd = (alpha(h) - alpha(-h)) / (2 * h)
        np.testing.assert_allclose(dg[0, i, ex.D_ALPHA_DOT : ex.D_ALPHA_DOT + 3], fd, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("derivatives", ["forward", "central"])
@pytest.mark.parametrize("feedforward", ["none", "jacobi"])
def test_vartheta_dot_is_total_derivative(feedforward, derivatives):
    """§5.3: D_VARTHETA_DOT is d/dt vartheta along the true relative motion, the clock and the
    estimator's model rates (at init v_T hat = a_T hat = 0, so s_hat' = -v_i)."""
    gains = ExpertGains(feedforward=feedforward, derivatives=derivatives)
    g = gains.as_array()
    rng = np.random.default_rng(14)
    pos, vel, rot, omega = triangle_scene(rng, spread=1.5)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    pt = np.array([4.0, 1.0, 3.0])
    t = 2.5
    _, _, dg, _ = run_kernel(make_obs(pos, vel, rot, omega, pt, t, adj), gains=gains)
    h = 1e-4
    for i in range(3):

        def profile(s, i=i):
            o = make_obs(pos + s * vel, vel, rot, omega, pt, t + s, adj)[0, i]
            sh = pt - pos[i] - s * vel[i]
            return np.array(ex.velocity_profile(o, 2, 0.0, t + s, 0.0, 0.0, 0.0, *sh, i == 2, FUNNEL, g)[:3])

        fd = (profile(h) - profile(-h)) / (2 * h)
        np.testing.assert_allclose(dg[0, i, ex.D_VARTHETA_DOT : ex.D_VARTHETA_DOT + 3], fd, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(dg[0, i, ex.D_VARTHETA : ex.D_VARTHETA + 3], profile(0.0), rtol=1e-12)


@pytest.mark.parametrize("k_const", [None, 2.0])
@pytest.mark.parametrize("feedforward", ["none", "jacobi"])
def test_velocity_profile_dot_is_its_derivative(feedforward, k_const):
    """Forward mode against a central difference of the value along the same direction, on
    random rows: inside the funnel, clamped against either wall, leader and follower. The
    values do not depend on the direction (bit for bit)."""
    g = ExpertGains(feedforward=feedforward, k_const=k_const).as_array()
    rng = np.random.default_rng(21)
    adj = np.ones((4, 4), bool) & ~np.eye(4, dtype=bool)
    h = 1e-6
    for trial in range(40):
        spread = (0.5, 1.0, 3.0, 30.0)[trial % 4]  # 30 m: beyond the funnel's upper wall
        pos, vel, rot, omega = triangle_scene(rng, n=4, spread=spread)
        t = rng.uniform(0.0, 20.0)
        obs = make_obs(pos, vel, rot, omega, rng.normal(size=3) * 5, t, adj, d=rng.uniform(0.5, 2.0))
        row = obs[0, trial % 4]
        vt, at, sh, ds = (rng.normal(size=3) for _ in range(4))
        leader = trial % 2 == 0
        out = ex.velocity_profile_dot(row, 3, 0.0, t, *vt, *at, *sh, *ds, leader, FUNNEL, g)
        ref = ex.velocity_profile(row, 3, 0.0, t, *vt, *sh, leader, FUNNEL, g)
        assert out[:3] + out[6:] == ref  # values bit for bit, whatever the direction

        def value(s, row=row, t=t, vt=vt, at=at, sh=sh, ds=ds, leader=leader):
            moved = (*(vt + s * at), *(sh + s * ds))
            return np.array(ex.velocity_profile(row, 3, s, t + s, *moved, leader, FUNNEL, g)[:3])

        fd = (value(h) - value(-h)) / (2 * h)
        np.testing.assert_allclose(out[3:6], fd, rtol=1e-6, atol=1e-6 * (1 + np.abs(fd).max()))


@pytest.mark.parametrize("law", ["tangent", "ibl_bregman"])
def test_attitude_virtual_control_dot_is_its_derivative(law):
    """Forward mode against a central difference along (R S(Omega), zc_dot, zc_ddot, 1), with R
    moved on SO(3); the values do not depend on the direction (bit for bit)."""
    g = ExpertGains(tilt_law=law).as_array()
    rng = np.random.default_rng(22)
    h = 1e-6
    for _ in range(40):
        r = random_upright(rng, 1.2)
        zc, zcd, zcdd = _random_command(rng, r)
        om = rng.normal(size=3)
        t = rng.uniform(0.0, 10.0)
        ref = ex.wrap_angle(math.atan2(r[1, 0], r[0, 0]) - 0.2 * math.exp(-0.5 * t))
        out = ex.attitude_virtual_control_dot(r, *om, *zc, *zcd, *zcdd, t, ref, g)
        base = ex.attitude_virtual_control(r, *zc, *zcd, t, ref, g)
        assert out[:3] + out[6:] == base

        def alpha(s, r=r, om=om, zc=zc, zcd=zcd, zcdd=zcdd, t=t, ref=ref):
            return np.array(ex.attitude_virtual_control(r @ so3_exp(om * s), *(zc + s * zcd), *(zcd + s * zcdd),
                                                        t + s, ref, g)[:3])  # fmt: skip

        fd = (alpha(h) - alpha(-h)) / (2 * h)
        np.testing.assert_allclose(out[3:6], fd, rtol=1e-5, atol=1e-6 * (1 + np.abs(fd).max()))


# ---------------------------------------------------------------------------------------------
# §7.1 command filter
# ---------------------------------------------------------------------------------------------
def test_command_filter_step_response():
    dt, wf = 0.002, 30.0
    x = np.zeros(6)
    out = []
    for _ in range(1000):
        ex.command_filter_step(x, 0.5, -0.3, wf, dt)
        out.append(x[:2].copy())
    out = np.array(out)
    assert np.all(out[:, 0] <= 0.5 + 1e-15) and np.all(out[:, 1] >= -0.3 - 1e-15)  # no overshoot
    assert np.all(np.diff(out[:, 0]) >= -1e-15)  # monotone
    np.testing.assert_allclose(out[-1], [0.5, -0.3], atol=1e-9)
    # 90 % rise of a triple pole at 30 rad/s: 5.32 / 30 s
    k90 = np.argmax(out[:, 0] >= 0.45)
    assert (k90 + 1) * dt == pytest.approx(5.32 / wf, rel=0.05)


def test_command_filter_bounded_by_sup_input():
    rng = np.random.default_rng(6)
    dt, wf = 0.002, 30.0
    zd = rng.normal(size=(3000, 2))
    zd *= (0.866 * rng.uniform(0, 1, 3000) / np.linalg.norm(zd, axis=1))[:, None]
    x = np.zeros(6)
    x[:2] = zd[0]  # x1(0) = zeta_d(0), x2 = x3 = 0
    sup = np.linalg.norm(zd, axis=1).max()
    worst = 0.0
    for k in range(len(zd)):
        ex.command_filter_step(x, zd[k, 0], zd[k, 1], wf, dt)
        worst = max(worst, np.linalg.norm(x[:2]))
    assert worst <= sup + 1e-12


# ---------------------------------------------------------------------------------------------
# gains
# ---------------------------------------------------------------------------------------------
def test_gains_defaults_and_array():
    g = ExpertGains()
    a = g.as_array()
    assert a.shape == (NGAINS,) and a.dtype == np.float64 and np.isfinite(a).all()
    assert g.k0 == 3 and g.k_l == 0.1 and g.K_Omega == (10.0, 10.0, 10.0) and g.theta_max_deg == 60
    assert a[gains_mod.G_THETA_MAX] == pytest.approx(math.pi / 3)
    assert a[gains_mod.G_TAN_THETA_MAX] == math.tan(a[gains_mod.G_THETA_MAX])
    assert a[gains_mod.G_DERIVATIVES] == gains_mod.DERIVATIVES_FORWARD
    b = dataclasses.replace(g, tilt_law="ibl_bregman", alpha_dot="levant", feedforward="jacobi").as_array()
    assert (b[ex.G_TILT_LAW], b[ex.G_ALPHA_DOT], b[ex.G_FEEDFORWARD]) == (1, 1, 1)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"K_xi": 3.0}, "K_xi"),  # needs K_xi > (k1 + 1)/2 = 3
        ({"k1": 5.0, "k2": 2.5}, "k2"),  # needs k2 > k1/2
        ({"k2": -1.0}, "k2"),
        ({"omega_f": 0.0}, "omega_f"),
        ({"K_Omega": (10.0, -1.0, 10.0)}, "K_Omega"),
        ({"K_Omega_o": (1.0, 2.0)}, "K_Omega_o"),
        ({"theta_max_deg": 90.0}, "theta_max_deg"),
        ({"tilt_law": "paper"}, "tilt_law"),
        ({"alpha_dot": "dirty"}, "alpha_dot"),
        ({"feedforward": "centralised"}, "feedforward"),
        ({"derivatives": "backward"}, "derivatives"),
        ({"k0": float("nan")}, "k0"),
    ],
)
def test_gains_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ExpertGains(**kwargs)


def test_gains_requirement_boundary_ok():
    ExpertGains(K_xi=3.01, k1=5.0, k2=2.51)


# ---------------------------------------------------------------------------------------------
# the kernel
# ---------------------------------------------------------------------------------------------
def test_decentralised():
    """Vehicle 0's command depends only on its own row: a path graph 0-1-2-3."""
    rng = np.random.default_rng(7)
    n = 4
    pos, vel, rot, omega = triangle_scene(rng, n)
    adj = np.zeros((n, n), bool)
    for i in range(n - 1):
        adj[i, i + 1] = adj[i + 1, i] = True
    obs = make_obs(pos, vel, rot, omega, np.array([0.0, 0.0, 5.0]), 0.7, adj)
    w0, _, d0, _ = run_kernel(obs)
    for j in (1, 2, 3):  # a neighbour's and non-neighbours' rows
        pert = obs.copy()
        pert[0, j, : ol.NEIGHBOURS_START] += rng.normal(size=ol.NEIGHBOURS_START)
        pert[0, j, ol.NEIGHBOURS_START + 2 :] += 0.1
        w1, _, d1, _ = run_kernel(pert)
        np.testing.assert_array_equal(w1[0, 0], w0[0, 0])
        np.testing.assert_array_equal(d1[0, 0], d0[0, 0])
        assert not np.array_equal(w1[0, j], w0[0, j])
    pert = obs.copy()
    pert[0, 0, ol.slot_start(0) + ol.SLOT_RELPOS.start] += 0.05  # own measurement of its neighbour
    w1, *_ = run_kernel(pert)
    assert not np.array_equal(w1[0, 0], w0[0, 0])
    np.testing.assert_array_equal(w1[0, 1:], w0[0, 1:])


def test_batched_equals_sequential_and_repeat_steps():
    rng = np.random.default_rng(8)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    scenes = [make_obs(*triangle_scene(rng), np.array([1.0, 0.0, 2.0]), 0.1 * k, adj) for k in range(4)]
    batch = np.concatenate(scenes, 0)
    wb, fb, db, sb = run_kernel(batch)
    for k, o in enumerate(scenes):
        w, f, d, s = run_kernel(o)
        np.testing.assert_array_equal(wb[k], w[0])
        np.testing.assert_array_equal(sb[k], s[0])
    # a second (Euler-update) call with the applied command: finite and deterministic
    wb2, fb2, _, sb2 = run_kernel(batch, state=sb.copy(), applied=wb, init=False)
    wb3, _, _, _ = run_kernel(batch, state=sb.copy(), applied=wb, init=False)
    np.testing.assert_array_equal(wb2, wb3)
    assert np.isfinite(wb2).all() and np.isfinite(sb2).all()


def test_each_vehicle_reads_its_own_clock():
    """Rows of one call on different clocks, across swarms and within one: every vehicle's
    command, diagnostics and state are those of the vehicle alone (the funnel terms the kernel
    shares between consecutive vehicles of one clock are recomputed when the clock changes)."""
    rng = np.random.default_rng(9)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    obs = np.concatenate([make_obs(*triangle_scene(rng), np.array([1.0, 0.0, 2.0]), t, adj)
                          for t in (0.3, 0.3, 1.1)], 0)  # fmt: skip
    obs[1, 1, ol.TIME] = 0.7  # the middle vehicle of swarm 1 on another clock
    wb, fb, db, sb = run_kernel(obs)
    for b in range(3):
        for i in range(3):
            w, f, d, s = run_kernel(obs[b : b + 1, i : i + 1].copy())
            np.testing.assert_array_equal(wb[b, i], w[0, 0])
            np.testing.assert_array_equal(db[b, i], d[0, 0])
            np.testing.assert_array_equal(sb[b, i], s[0, 0])
    same_clock = obs[1:2, 1:2].copy()
    same_clock[..., ol.TIME] = 0.3
    assert not np.array_equal(wb[1, 1], run_kernel(same_clock)[0][0, 0])  # the clock matters


def test_init_values_and_limits():
    rng = np.random.default_rng(9)
    pos, vel, rot, omega = triangle_scene(rng)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    pt = np.array([3.0, -1.0, 2.0])
    obs = make_obs(pos, vel, rot, omega, pt, 0.0, adj)
    w, _, dg, st = run_kernel(obs, tau_max=5.0)
    for i in range(3):
        np.testing.assert_allclose(st[0, i, ex.S_SHAT : ex.S_SHAT + 3], pt - pos[i])  # s_hat(0) = s(0)
        np.testing.assert_array_equal(st[0, i, ex.S_VT : ex.S_AT + 3], 0.0)
        np.testing.assert_allclose(st[0, i, ex.S_QX : ex.S_QX + 3], -15 * M * vel[i])  # q_x(0)
        np.testing.assert_allclose(st[0, i, ex.S_QOM : ex.S_QOM + 3], -5 * J @ omega[i])  # q_Omega(0)
        np.testing.assert_allclose(dg[0, i, ex.D_DX_HAT : ex.D_DX_HAT + 3], 0.0, atol=1e-9)
        np.testing.assert_allclose(st[0, i, ex.S_X1 : ex.S_X1 + 2], dg[0, i, ex.D_ZETA_D : ex.D_ZETA_D + 2])
        assert st[0, i, ex.S_READY] == 1.0
    assert np.all(w[..., 0] >= 0.1 * M * ex.G - 1e-9) and np.all(w[..., 0] <= 2 * M * ex.G + 1e-9)
    assert np.all(np.abs(w[..., 1:]) <= 5.0)


def test_hover_equilibrium_gives_weight_and_no_torque():
    """At the desired shape, at rest, upright and on the target: f = m g, tau = 0 (no noise)."""
    d = 1.0
    pos = np.array([[0, 0, 0], [d, 0, 0], [d / 2, d * math.sqrt(3) / 2, 0.0]])
    rot = np.array([euler_zyx(0, 0, 0.2 * math.exp(-0.5 * 100.0))] * 3)
    obs = make_obs(pos, np.zeros((3, 3)), rot, np.zeros((3, 3)), pos[2], 100.0,
                   np.ones((3, 3), bool) & ~np.eye(3, dtype=bool))  # fmt: skip
    w, fl, _, _ = run_kernel(obs)
    np.testing.assert_allclose(w[0, :, 0], M * ex.G, rtol=1e-9)
    np.testing.assert_allclose(w[0, :, 1:], 0.0, atol=1e-9)
    assert not fl.any()


@pytest.mark.parametrize("tilt_deg", [89.9, 95.0, 179.0])
def test_finite_at_extreme_tilt(tilt_deg):
    rng = np.random.default_rng(10)
    pos, vel, _, omega = triangle_scene(rng)
    rot = np.array([so3_exp(np.array([math.radians(tilt_deg), 0.0, 0.0]))] * 3)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    obs = make_obs(pos, vel, rot, omega, np.zeros(3), 1.0, adj)
    w, fl, dg, st = run_kernel(obs, tau_max=50.0)
    w2, fl2, _, st2 = run_kernel(obs, state=st, applied=w, init=False, tau_max=50.0)
    for a, b in ((w, st), (w2, st2)):
        assert np.isfinite(a).all() and np.isfinite(b).all()
        assert np.all(np.abs(a[..., 1:]) <= 50.0) and np.all(a[..., 0] > 0)
    if tilt_deg > 90:
        assert np.all(fl & ex.FLAG_SINGULAR)


def test_funnel_wall_clamped_and_finite():
    lo, up, _, _ = ex.funnel_bounds(FUNNEL, 0.0)
    rng = np.random.default_rng(11)
    _, vel, rot, omega = triangle_scene(rng)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    for ell in (lo, up, up + 10.0):  # edge 0-1 exactly on / beyond a wall
        r01 = math.sqrt(1.0 + ell)
        pos = np.array([[0, 0, 0], [r01, 0, 0], [r01 / 2, 0.9, 0.0]])
        obs = make_obs(pos, vel, rot, omega, np.zeros(3), 0.0, adj)
        w, fl, dg, st = run_kernel(obs)
        assert fl[0, 0] & ex.FLAG_CLAMPED and fl[0, 1] & ex.FLAG_CLAMPED
        assert np.isfinite(w).all() and np.isfinite(st).all()


def test_non_finite_input_holds_command():
    rng = np.random.default_rng(12)
    pos, vel, rot, omega = triangle_scene(rng)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    obs = make_obs(pos, vel, rot, omega, np.zeros(3), 0.0, adj)
    w, _, _, st = run_kernel(obs)
    bad = obs.copy()
    bad[0, 1, ol.VEL.start] = np.nan
    w2, fl2, _, st2 = run_kernel(bad, state=st.copy(), applied=w, init=False)
    assert fl2[0, 1] & ex.FLAG_SINGULAR and np.isfinite(w2).all()
    np.testing.assert_allclose(w2[0, 1], w[0, 1])  # held
    np.testing.assert_array_equal(st2[0, 1], st[0, 1])  # not advanced


@pytest.mark.parametrize(
    "options",
    [{"tilt_law": "ibl_bregman"}, {"alpha_dot": "levant"}, {"feedforward": "jacobi"}],
)
def test_options_run_finite(options):
    rng = np.random.default_rng(13)
    pos, vel, rot, omega = triangle_scene(rng)
    adj = np.ones((3, 3), bool) & ~np.eye(3, dtype=bool)
    gains = ExpertGains(**options)
    obs = make_obs(pos, vel, rot, omega, np.zeros(3), 0.5, adj)
    w, _, _, st = run_kernel(obs, gains=gains)
    w2, _, _, st2 = run_kernel(obs, state=st, applied=w, init=False, gains=gains)
    assert np.isfinite(w2).all() and np.isfinite(st2).all()
    base, *_ = run_kernel(obs)
    assert not np.array_equal(w, base) or options.get("alpha_dot") == "levant"


def test_obs_dim_with_expert_numbers():
    assert ex.slot_count(ol.obs_dim(2)) == 2
    assert ex.slot_count(ol.obs_dim(2, with_expert=True)) == 2
    assert ex.slot_count(ol.obs_dim(5, with_expert=True)) == 5
    assert ex.slot_count(ol.NEIGHBOURS_START + 3) == -1


def test_gravity_matches_dynamics():
    import quadformation_env.dynamics.vehicle as dyn
    assert dyn.GRAVITY == ex.G
