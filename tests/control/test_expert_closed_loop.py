"""The expert in closed loop with the env core: the paper's Section-6 scenario (``docs/controller.md`` §12.1).

The kernel runs as a 500 Hz sampled-data controller (ZOH) on the noisy observations of
:class:`~quadformation_env.envs.core.FormationSim` in ``wrench`` mode, whose plant is RK4 at
1 ms with the paper's disturbances. The initial attitudes are docs/controller.md's reading of the paper
(§8): the paper's angles, with only the overturned vehicle 2 clipped to 80 degrees of tilt
(vehicle 3 keeps its 82.4 degrees); the test checks that the scenario starts there.

One 60 s run takes about 5 s of wall time (the kernel itself about 0.15 s of it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import quadformation_env.envs.core as core  # noqa: E402
import quadformation_env.scenarios as scenarios  # noqa: E402
from quadformation_env.control import expert as ex
from quadformation_env.control.gains import ExpertGains


def _rot_zyx(phi, theta, psi):
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(theta),
        math.sin(theta),
        math.cos(psi),
        math.sin(psi),
    )
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def spec_initial_euler() -> np.ndarray:
    """§8: Theta_i(0) = [4, -2, 1] pi / (3 i); vehicle 2 (overturned) clipped to 80 deg tilt,
    keeping its yaw and the horizontal direction of its thrust axis (§6's construction)."""
    eu = np.array([[4.0, -2.0, 1.0]]) * math.pi / (3.0 * np.arange(1, 4)[:, None])
    psi = eu[1, 2]
    b3 = _rot_zyx(*eu[1])[:, 2]
    assert b3[2] < 0  # the paper's vehicle 2 starts overturned
    w = np.array([math.cos(psi) * b3[0] + math.sin(psi) * b3[1], -math.sin(psi) * b3[0] + math.cos(psi) * b3[1]])
    w = np.array([*(math.sin(math.radians(80)) * w / np.linalg.norm(w)), math.cos(math.radians(80))])
    eu[1] = [-math.asin(w[1]), math.atan2(w[0], w[2]), psi]
    np.testing.assert_allclose(np.degrees(eu[1]), [61.7, 68.5, 30.0], atol=0.05)  # as printed in §8
    return eu


def check_initial_attitudes(sim) -> None:
    """The scenario's initial attitudes are §8's reading (vehicles 1 and 3 as printed, 2 clipped)."""
    q = sim.x[0, :, 6:10]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    want = np.array([_rot_zyx(*e) for e in spec_initial_euler()])
    np.testing.assert_allclose(r, want, atol=1e-9)
    np.testing.assert_allclose(np.degrees(np.arccos(r[:, 2, 2])), [75.5, 80.0, 82.4], atol=0.05)


def run_closed_loop(duration: float, gains: ExpertGains | None = None, seed: int = 0) -> dict:
    """Run the kernel against FormationSim; log the true state at every control sample."""
    sc = scenarios.make_scenario("paper")
    assert sc.control_dt == pytest.approx(0.002) and sc.sim_dt == pytest.approx(0.001)
    sim = core.FormationSim(sc, 1, action_mode="wrench")
    sim.reset([np.random.default_rng(seed)])
    check_initial_attitudes(sim)
    p = sim.params
    n = sc.n
    f_max, tau_max = p["f_max"], p["tau_max"]
    state = ex.make_state(1, n)
    wrench, flags, diag = ex.make_outputs(1, n)
    gain_array = (gains or ExpertGains()).as_array()
    applied = np.zeros((1, n, 4))
    init = np.ones(1, dtype=bool)
    steps = round(duration / sc.control_dt)
    log = {k: [] for k in ("t", "pos", "b3z", "wrench", "flags", "vt_hat", "target", "cost", "min_pair", "min_b3z")}
    for _ in range(steps):
        ex.expert_kernel(
            sim.obs.astype(np.float64), applied, state, init, p["mass"], p["inertia"], f_max, tau_max,
            sim.funnel, gain_array, sc.control_dt, wrench, flags, diag,
        )  # fmt: skip
        init[:] = False
        # the env's documented action map: f = (a0 + 1)/2 f_max, tau_k = a_k tau_max_k
        action = np.empty((1, n, 4))
        action[..., 0] = 2.0 * wrench[..., 0] / f_max - 1.0
        action[..., 1:] = wrench[..., 1:] / tau_max
        a = np.clip(action, -1.0, 1.0)
        applied = np.concatenate([0.5 * (a[..., :1] + 1.0) * f_max[..., None], a[..., 1:] * tau_max], -1)
        q = sim.x[0, :, 6:10]
        log["t"].append(sim.t[0])
        log["pos"].append(sim.x[0, :, 0:3].copy())
        log["b3z"].append(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2))
        log["wrench"].append(wrench[0].copy())
        log["flags"].append(flags[0].copy())
        log["vt_hat"].append(diag[0, :, ex.D_VT_HAT : ex.D_VT_HAT + 3].copy())
        log["target"].append(sc.target.position(sim.t)[0])
        res = sim.step(a)
        log["cost"].append(res.info["cost"][0].copy())
        log["min_pair"].append(res.info["margin_collision"][0] + sc.constraints.collision_distance)
        log["min_b3z"].append(res.info["margin_overturn"][0] + math.cos(math.radians(sc.constraints.tilt_limit_deg)))
        assert not res.terminated[0], res.info["termination_reason"]
    out = {k: np.array(v) for k, v in log.items()}
    out["scenario"] = sc
    return out


def edge_errors(log) -> np.ndarray:
    sc = log["scenario"]
    edges = np.asarray(sc.graph.edge_array)
    pos = log["pos"]
    return np.linalg.norm(pos[:, edges[:, 0]] - pos[:, edges[:, 1]], axis=-1) - np.asarray(sc.graph.distance_array)


def check_safety(log) -> None:
    """No constraint flagged by the env (every physics step) or by the expert."""
    assert np.all(log["cost"] == 0)
    assert log["min_pair"].min() > 0.3
    b3z0 = log["b3z"][0].min()
    assert log["min_b3z"].min() >= b3z0 - 1e-9  # never below its initial minimum
    assert np.all(np.isfinite(log["wrench"]))
    assert not np.any(log["flags"] & (ex.FLAG_CLAMPED | ex.FLAG_SINGULAR))


def test_closed_loop_paper_scenario_section_12_1():
    log = run_closed_loop(60.0)
    t = log["t"]
    check_safety(log)
    err = np.abs(edge_errors(log)).max(1)
    bad = np.flatnonzero(err >= 0.05)
    settle = t[bad[-1] + 1] if len(bad) else 0.0
    assert settle <= 15.0  # §12.1: 12.3 s
    assert err[t >= 20.0].max() < 0.02  # §12.1: 0.016 m
    sc = log["scenario"]
    icpt = np.linalg.norm(log["pos"][:, sc.leader] - log["target"], axis=-1)
    assert icpt[t >= t[-1] - 10.0].mean() < 0.15  # §12.1: 0.077 m
    n = sc.n
    pairs = [np.linalg.norm(log["pos"][:, i] - log["pos"][:, j], axis=-1) for i in range(n) for j in range(i + 1, n)]
    assert np.min(pairs) > 0.3  # §12.1: 0.766 m
    tilt = np.degrees(np.arccos(log["b3z"]))
    assert tilt[t >= 1.0].max() < 45.0  # §12.1: 37 deg
    # §5.2 target-velocity estimate (last 10 s): 0.013 m/s in §12.1
    vt = np.asarray(sc.target.velocity(t))
    vt_err = np.linalg.norm(log["vt_hat"] - vt[:, None], axis=-1)
    assert vt_err[t >= t[-1] - 10.0].mean() < 0.03


@pytest.mark.parametrize("name", ["paper", "combined_mismatch", "aggressive_target"])
def test_forward_and_central_derivatives_fly_the_same_trajectory(name):
    """§5.3 and §7.5 allow either way of taking the directional derivatives. Over whole episodes
    (noise, wind, the env-hosted expert at 500 Hz, two swarms) the forward-mode default and the
    central differences it replaced fly the same trajectories to floating-point tolerance: the
    central difference's own rounding error (about 1e-10 relative in alpha_dot at h = 1e-6),
    carried by the closed loop. Measured: at most 9e-8 m in position and 5e-6 rad/s in body
    rate (combined_mismatch); the bounds below leave a factor of about 10."""
    import quadformation_env as qf

    runs = {}
    for derivatives in ("forward", "central"):
        base = qf.make_scenario(name)
        sc = qf.make_scenario(base, expert_gains=tuple(dict(base.expert_gains, derivatives=derivatives).items()))
        sim = core.FormationSim(sc, 2, action_mode="residual")
        sim.reset([np.random.default_rng(3), np.random.default_rng(4)])
        zero = np.zeros((2, sim.n, sim.action_dim))
        xs, costs = [], []
        while True:
            res = sim.step(zero)
            xs.append(sim.x.copy())
            costs.append(res.info["cost"].copy())
            if res.truncated.all() or res.terminated.any():
                break
        runs[derivatives] = np.array(xs), np.array(costs)
    (xf, cf), (xc, cc) = runs["forward"], runs["central"]
    assert xf.shape == xc.shape and xf.shape[0] >= 750  # whole episodes, not an early termination
    assert not np.array_equal(xf, xc)  # the two really are different computations
    np.testing.assert_allclose(xf[..., 0:3], xc[..., 0:3], rtol=0, atol=1e-6)  # position, m
    np.testing.assert_allclose(xf[..., 3:6], xc[..., 3:6], rtol=0, atol=3e-6)  # velocity, m/s
    np.testing.assert_allclose(xf[..., 6:10], xc[..., 6:10], rtol=0, atol=2e-6)  # quaternion
    np.testing.assert_allclose(xf[..., 10:13], xc[..., 10:13], rtol=0, atol=5e-5)  # body rate, rad/s
    np.testing.assert_array_equal(cf, cc)  # the same constraint signals
