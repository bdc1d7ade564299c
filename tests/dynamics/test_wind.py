"""Wind: OU gust statistics, quadratic drag on the air-relative velocity, constant force; pushes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.dynamics import GRAVITY, PAPER_VEHICLE, Push, Wind, advance_gusts
from quadformation_env.envs import FormationSim
from quadformation_env.scenarios import InitialState, make_scenario

TRI = ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (1.0, 1.7, 0.0))


def quiet(**kw):
    kw.setdefault("vehicles", (PAPER_VEHICLE,) * 3)
    kw.setdefault("disturbance", None)
    return make_scenario("paper", initial=InitialState(positions=TRI), sensor_noise=None, **kw)


def sim(sc, b=1, seed=0):
    core = FormationSim(sc, b)
    core.reset([np.random.default_rng(seed + k) for k in range(b)])
    return core


def hover(core):
    a = np.zeros((core.num_swarms, core.n, 4))
    a[..., 0] = 2.0 * core.params["mass"] * GRAVITY / core.params["f_max"] - 1.0
    return a


@pytest.mark.parametrize("shared", [True, False])
def test_gust_statistics_match_the_ou_model(shared):
    """Variance sigma^2 per axis and autocorrelation exp(-lag / tau), from 64 seeded swarms."""
    wind = Wind(gust_std=(1.5, 1.0, 0.5), gust_tau=0.5)
    dt, steps, b, n = 0.002, 20000, 64, 2
    a, s = wind.discretisation(dt)
    rng = np.random.default_rng(0)
    keys = rng.integers(0, 2**63 - 1, b, dtype=np.int64).astype(np.uint64)
    counters = np.zeros(b, dtype=np.uint64)
    gust = np.zeros((b, n, 3))
    gust[:] = rng.standard_normal((b, 1 if shared else n, 3)) * wind.gust_std  # stationary start
    mean = np.zeros((b, n, 3))
    air = np.zeros((b, n, 3))
    log = np.empty((steps, b, n, 3))
    for k in range(steps):
        advance_gusts(gust, mean, air, keys, counters, a, s, shared)
        log[k] = air
    std = log.std(axis=(0, 1, 2))
    np.testing.assert_allclose(std, wind.gust_std, rtol=0.08)
    lag = round(wind.gust_tau / dt)
    x = log - log.mean(axis=(0, 1, 2))
    rho = (x[lag:] * x[:-lag]).mean(axis=(0, 1, 2)) / x.var(axis=(0, 1, 2))
    np.testing.assert_allclose(rho, np.exp(-1.0), atol=0.05)
    if shared:
        np.testing.assert_array_equal(log[:, :, 0], log[:, :, 1])
    else:
        c = np.corrcoef(log[:, :, 0, 0].ravel(), log[:, :, 1, 0].ravel())[0, 1]
        assert abs(c) < 0.05
    # Seeded: the same keys give the same stream.
    g2 = np.zeros_like(gust)
    advance_gusts(g2, mean, air, keys, np.zeros(b, dtype=np.uint64), a, s, shared)
    g3 = np.zeros_like(gust)
    advance_gusts(g3, mean, air, keys, np.zeros(b, dtype=np.uint64), a, s, shared)
    np.testing.assert_array_equal(g2, g3)


def test_quadratic_drag_acts_on_the_air_relative_velocity():
    cda, w = 0.25, np.array([4.0, -2.0, 0.0])
    veh = dataclasses.replace(PAPER_VEHICLE, drag_area=cda)
    core = sim(quiet(vehicles=(veh,) * 3, wind=Wind(velocity=tuple(w))))
    core.step(hover(core))
    dt = core.scenario.control_dt
    acc = 0.5 * 1.225 * cda * np.linalg.norm(w) * w / veh.mass  # at rest, air-relative velocity -w
    np.testing.assert_allclose(core.x[0, :, 3:6] / dt, np.broadcast_to(acc, (3, 3)), rtol=2e-3)
    # Moving with the air there is no drag: a vehicle started at v = w keeps it.
    core = sim(quiet(vehicles=(veh,) * 3, wind=Wind(velocity=tuple(w))))
    core.x[..., 3:6] = w
    for _ in range(50):
        core.step(hover(core))
    np.testing.assert_allclose(core.x[0, :, 3:6], np.broadcast_to(w, (3, 3)), atol=1e-12)
    # Still air, moving vehicle: drag -kd |v| v.
    core = sim(quiet(vehicles=(veh,) * 3))
    assert core.actuated
    core.x[..., 3] = 5.0
    core.step(hover(core))
    np.testing.assert_allclose((core.x[0, :, 3] - 5.0) / dt, -0.5 * 1.225 * cda * 25.0 / veh.mass, rtol=2e-3)


def test_wind_without_drag_area_is_refused():
    with pytest.raises(ValueError, match="drag_area"):
        quiet(wind=Wind(velocity=(3.0, 0.0, 0.0)))


def test_constant_wind_force_is_drawn_per_episode_within_its_range():
    sc = quiet(wind=Wind(force_range=(2.0, 3.0)))
    core = sim(sc, b=8)
    f = core.parts["actuators"].external_force
    mag = np.linalg.norm(f, axis=-1)
    assert np.all((mag >= 2.0) & (mag <= 3.0)) and np.all(f[..., 2] == 0.0)
    np.testing.assert_array_equal(f[:, 0], f[:, 1])  # shared by the swarm
    assert len(np.unique(mag[:, 0])) == 8  # differs per swarm
    x0 = core.x.copy()
    core.step(hover(core))
    dt = sc.control_dt
    np.testing.assert_allclose(core.x[..., 3:5] / dt, f[..., :2] / PAPER_VEHICLE.mass, rtol=1e-9)
    np.testing.assert_allclose(core.x[..., :2] - x0[..., :2], 0.5 * f[..., :2] / PAPER_VEHICLE.mass * dt**2,
                               rtol=1e-9)
    # per-vehicle draws differ between vehicles
    core = sim(quiet(wind=Wind(force_range=(2.0, 3.0), per_vehicle=True)), b=2)
    f = core.parts["actuators"].external_force
    assert not np.allclose(f[:, 0], f[:, 1])


def test_gusty_scenario_wind_speed_and_direction_per_episode():
    venv = qf.vector_env(6, "gusty_wind")
    venv.reset(seed=0)
    mean = venv.core.parts["disturbances"].wind_mean
    speed = np.linalg.norm(mean[:, 0], axis=-1)
    assert np.all((speed >= 3.0) & (speed <= 5.0)) and np.all(mean[..., 2] == 0)
    assert len(np.unique(np.round(np.arctan2(mean[:, 0, 1], mean[:, 0, 0]), 6))) == 6
    a = np.zeros((6, 3, 4), np.float32)
    air = venv.core.parts["actuators"].air_velocity
    air0 = air.copy()
    venv.step(a)
    assert not np.array_equal(air, air0)  # the gusts moved


def test_push_delivers_its_impulse():
    f, dur, start = 100.0, 0.1, 0.05
    sc = quiet(disturbance=Push(start=start, duration=dur, force=(0.0, f, 0.0), vehicles=(0,)))
    core = sim(sc)
    for _ in range(100):  # 0.2 s
        core.step(hover(core))
    dv = core.x[0, :, 4]
    assert abs(dv[0] - f * dur / PAPER_VEHICLE.mass) <= f * sc.sim_dt / PAPER_VEHICLE.mass
    np.testing.assert_allclose(dv[1:], 0.0, atol=1e-12)
    with pytest.raises(ValueError, match="duration"):
        Push(duration=0.0)
    # Composition: the paper's wind plus a push is their sum.
    both = qf.make_scenario("push").disturbance
    t = np.array([[19.0, 20.1]])
    np.testing.assert_allclose(both(t, 3)[0, 0], qf.make_scenario("paper").disturbance(t, 3)[0, 0])
    assert both(t, 3)[0, 1, 0, 1] == pytest.approx(qf.make_scenario("paper").disturbance(t, 3)[0, 1, 0, 1] + 150.0)
