"""Motor model, allocation and saturation, first-order lag, latency, and the ctbr rate loop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.dynamics import CRAZYFLIE, CRAZYFLIE_MOTOR, GRAVITY, PAPER_VEHICLE, Actuation, MotorModel
from quadformation_env.dynamics.actuators import RateController
from quadformation_env.envs import FormationSim
from quadformation_env.scenarios import InitialState, make_scenario

TRI = ((0.0, 0.0, 0.0), (2.0, 0.0, 0.0), (1.0, 1.7, 0.0))


def quiet(vehicles, **kw):
    """The paper's triangle, upright at rest, no disturbance, no noise, the given vehicles."""
    return make_scenario("paper", vehicles=tuple(vehicles), initial=InitialState(positions=TRI), disturbance=None,
                         sensor_noise=None, **kw)


def sim(sc, b=1, **kw):
    core = FormationSim(sc, b, **kw)
    core.reset([np.random.default_rng(k) for k in range(b)])
    return core


def hover_action(core):
    a = np.zeros((core.num_swarms, core.n, 4))
    a[..., 0] = 2.0 * core.params["mass"] * GRAVITY / core.params["f_max"] - 1.0
    return a


# ----------------------------------------------------------------------------- mixer
@pytest.mark.parametrize("layout", ["x", "+"])
def test_mixer_and_allocation_round_trip(layout):
    m = dataclasses.replace(CRAZYFLIE_MOTOR, layout=layout)
    mix, alloc = m.mixer(), m.allocation()
    np.testing.assert_allclose(mix @ alloc, np.eye(4), atol=1e-12)
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = np.array([rng.uniform(0, 0.6), *rng.uniform(-5e-3, 5e-3, 2), rng.uniform(-1e-3, 1e-3)])
        np.testing.assert_allclose(mix @ (alloc @ w), w, rtol=1e-12, atol=1e-15)
    # Physics of the mixer: rotor thrusts along +b3, lever arms, yaw reaction torques.
    s = np.array([1.0, 0.0, 0.0, 0.0]) * 1e6
    r = m.rotor_positions()[0]
    np.testing.assert_allclose(mix @ s, [m.k_f * 1e6, r[1] * m.k_f * 1e6, -r[0] * m.k_f * 1e6, -m.k_m * 1e6])


def test_max_collective_thrust_and_torque_are_stated():
    m = CRAZYFLIE_MOTOR
    assert m.max_collective_thrust == pytest.approx(4 * m.k_f * m.omega_max**2)
    a = m.arm_length / np.sqrt(2)
    dt = m.thrust_max - m.thrust_min
    np.testing.assert_allclose(m.max_torque, (2 * a * dt, 2 * a * dt, 2 * m.k_m / m.k_f * dt))
    assert CRAZYFLIE.f_max == pytest.approx(m.max_collective_thrust)
    assert CRAZYFLIE.tau_max == pytest.approx(m.max_torque)
    assert 0.027 <= CRAZYFLIE.mass <= 0.033
    assert 2.0 < CRAZYFLIE.f_max / (CRAZYFLIE.mass * GRAVITY) < 3.0


def test_motor_model_validation_names_the_field():
    with pytest.raises(ValueError, match="omega_min"):
        MotorModel(k_f=1e-8, k_m=1e-10, arm_length=0.05, omega_max=100.0, omega_min=200.0)
    with pytest.raises(ValueError, match="layout"):
        MotorModel(k_f=1e-8, k_m=1e-10, arm_length=0.05, omega_max=100.0, layout="h")
    with pytest.raises(ValueError, match="hover thrust"):
        dataclasses.replace(CRAZYFLIE, mass=0.1)
    with pytest.raises(ValueError, match="wrench_lag"):
        dataclasses.replace(CRAZYFLIE, wrench_lag=0.02)
    with pytest.raises(ValueError, match="motor model"):
        quiet((CRAZYFLIE, CRAZYFLIE, dataclasses.replace(CRAZYFLIE, motor=None)),
              graph=make_scenario("paper").graph)


# ----------------------------------------------------------------------------- hover and limits
def cf_scenario(**kw):
    return make_scenario("crazyflie", initial=InitialState(positions=tuple((p[0], p[1], 0.0) for p in (
        (0.0, 0.0), (1.0, 0.0), (0.5, 0.9), (0.5, 0.3)))), disturbance=None, sensor_noise=None, wind=None, **kw)


def test_hover_rotor_speeds_balance_the_weight():
    core = sim(cf_scenario(), 2)
    a = hover_action(core)
    x0 = core.x.copy()
    for _ in range(500):  # 1 s
        core.step(a)
    w_hover = CRAZYFLIE.motor.hover_speed(CRAZYFLIE.mass, GRAVITY)
    np.testing.assert_allclose(core.rotor_speeds(), w_hover, rtol=1e-12)
    np.testing.assert_allclose(4 * CRAZYFLIE.motor.k_f * core.rotor_speeds()[0, 0, 0] ** 2, CRAZYFLIE.mass * GRAVITY,
                               rtol=1e-12)
    np.testing.assert_allclose(core.produced_wrench[..., 0], CRAZYFLIE.mass * GRAVITY, rtol=1e-12)
    np.testing.assert_allclose(core.x[..., :3], x0[..., :3], atol=1e-12)  # hovering: it does not move


def test_rotor_limits_hold_and_saturation_keeps_thrust_and_tilt_direction():
    core = sim(cf_scenario())
    rng = np.random.default_rng(1)
    m = CRAZYFLIE.motor
    for _ in range(300):
        core.step(rng.uniform(-1, 1, (1, 4, 4)))
        w = core.rotor_speeds()
        assert w.min() >= m.omega_min - 1e-9 and w.max() <= m.omega_max + 1e-9
        f = core.produced_wrench[..., 0]
        assert f.max() <= m.max_collective_thrust * (1 + 1e-12)
        assert np.all(np.abs(core.produced_wrench[..., 1:]) <= np.array(m.max_torque) * (1 + 1e-12))
    # A torque far beyond the rotors at hover thrust: thrust is kept exactly, the roll/pitch
    # torque is scaled along its direction, yaw is given up first (no lag, to see one sample).
    core = sim(cf_scenario(vehicles=(dataclasses.replace(CRAZYFLIE, motor=dataclasses.replace(
        CRAZYFLIE_MOTOR, time_constant=0.0)),) * 4))
    a = hover_action(core)
    a[..., 1], a[..., 2], a[..., 3] = 1.0, -0.5, 1.0
    core.step(a)
    pw = core.produced_wrench[0, 0]
    assert pw[0] == pytest.approx(CRAZYFLIE.mass * GRAVITY, rel=1e-12)
    assert pw[1] / pw[2] == pytest.approx(a[0, 0, 1] * CRAZYFLIE.tau_max[0] / (a[0, 0, 2] * CRAZYFLIE.tau_max[1]))
    assert 0.5 * CRAZYFLIE.tau_max[0] < pw[1] < CRAZYFLIE.tau_max[0]
    assert abs(pw[3]) < 0.5 * CRAZYFLIE.tau_max[2]  # yaw gets only the room that is left
    w = core.rotor_speeds()[0, 0]
    assert np.isclose(w, CRAZYFLIE.motor.omega_max).any() or np.isclose(w, CRAZYFLIE.motor.omega_min).any()


@pytest.mark.parametrize("with_motor", [True, False])
def test_first_order_lag_step_response_is_exact(with_motor):
    tau = 0.03
    if with_motor:
        sc = cf_scenario(vehicles=(dataclasses.replace(CRAZYFLIE, motor=dataclasses.replace(
            CRAZYFLIE_MOTOR, time_constant=tau)),) * 4)
    else:
        sc = quiet((dataclasses.replace(PAPER_VEHICLE, wrench_lag=tau),) * 3)
    core = sim(sc)
    a = hover_action(core)
    f0 = core.params["mass"][0, 0] * GRAVITY  # the actuators start at the nominal hover
    a[..., 0] += 0.2  # a thrust step at t = 0
    f1 = 0.5 * (a[0, 0, 0] + 1) * core.params["f_max"][0, 0]
    fs = []
    for _ in range(50):
        core.step(a)
        fs.append(core.produced_wrench[0, 0, 0])
    t = np.arange(1, 51) * sc.control_dt
    want = f1 + (f0 - f1) * np.exp(-t / tau)
    np.testing.assert_allclose(fs, want, rtol=1e-10)


def test_latency_delays_the_command_by_whole_physics_steps():
    sc = quiet((PAPER_VEHICLE,) * 3, constraints=make_scenario("paper").constraints.__class__(terminate_on=()))
    rng = np.random.default_rng(2)
    acts = rng.uniform(-0.3, 0.3, (30, 1, 3, 4))
    produced = {}
    for lat in (0, 2, 6):  # 2 physics steps = one control sample
        core = sim(dataclasses.replace(sc, actuation=Actuation(latency_steps=lat)))
        assert core.actuated == (lat > 0)
        if lat == 0:  # the ideal path: the produced wrench is the command
            produced[0] = np.stack([core.command(np.clip(a, -1, 1)) for a in acts])
            continue
        out = []
        for a in acts:
            core.step(a)
            out.append(core.produced_wrench.copy())
        produced[lat] = np.stack(out)
    np.testing.assert_array_equal(produced[2][1:], produced[0][:-1])
    np.testing.assert_array_equal(produced[6][3:], produced[0][:-3])
    hover = PAPER_VEHICLE.mass * GRAVITY  # before the episode the buffer holds the nominal hover
    np.testing.assert_allclose(produced[6][:3, ..., 0], hover)
    np.testing.assert_allclose(produced[6][:3, ..., 1:], 0.0)


def test_ctbr_rate_loop_tracks_body_rates_with_the_stated_dynamics():
    sc = quiet((PAPER_VEHICLE,) * 3, actuation=Actuation(rate_loop=RateController(kp=(20.0, 20.0, 10.0),
                                                                                  max_rate=(10.0, 10.0, 5.0))))
    core = sim(sc, action_mode="ctbr")
    a = hover_action(core)
    a[..., 1] = 0.1  # roll rate 1 rad/s about body x
    for _ in range(50):
        core.step(a)
    h, k = sc.sim_dt, 100
    want = 1.0 * (1.0 - (1.0 - 20.0 * h) ** k)  # P loop at the physics rate, ZOH per step
    np.testing.assert_allclose(core.x[0, :, 10], want, rtol=1e-9)
    np.testing.assert_allclose(core.x[0, :, 11:13], 0.0, atol=1e-12)


def test_rotor_mode_commands_rotor_thrusts_and_needs_a_motor_model():
    core = sim(cf_scenario(), action_mode="rotor")
    m = CRAZYFLIE.motor
    a = np.full((1, 4, 4), 2.0 * CRAZYFLIE.mass * GRAVITY / 4 / m.thrust_max - 1.0)  # each rotor a quarter of m g
    x0 = core.x.copy()
    for _ in range(100):
        core.step(a)
    np.testing.assert_allclose(core.rotor_speeds(), m.hover_speed(CRAZYFLIE.mass, GRAVITY), rtol=1e-12)
    np.testing.assert_allclose(core.x[..., :3], x0[..., :3], atol=1e-12)
    with pytest.raises(ValueError, match="motor model"):
        qf.parallel_env("paper", action_mode="rotor")


def test_expert_policy_refuses_ctbr_and_rotor_modes():
    for sc, mode in (("paper", "ctbr"), ("crazyflie", "rotor")):
        env = qf.parallel_env(sc, action_mode=mode)
        with pytest.raises(ValueError, match="wrench"):
            qf.ExpertPolicy(env)


def test_expert_with_motor_model_flies_the_crazyflie_swarm():
    """Dynamic similarity: the paper's expert through the rotors, with lag, of four 28 g vehicles."""
    env = qf.parallel_env("crazyflie", duration=4.0)
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(pol(obs))
        assert not any(term.values())
    assert infos["quad_0"]["termination_reason"] == ""
    assert max(infos[a]["formation_error"] for a in infos) < 2.0  # from about 6 m


@pytest.mark.parametrize(("scenario", "mode"), [("paper", "wrench"), ("paper", "ctbr"), ("crazyflie", "rotor"),
                                                ("crazyflie", "wrench"), ("crazyflie", "ctbr")])
def test_hover_action_hovers_in_every_mode(scenario, mode):
    sc = cf_scenario() if scenario == "crazyflie" else make_scenario(
        "paper", initial=InitialState(positions=TRI), disturbance=None, sensor_noise=None)
    core = sim(sc, action_mode=mode)
    x0 = core.x.copy()
    for _ in range(100):
        core.step(core.hover_action())
    np.testing.assert_allclose(core.x[..., :3], x0[..., :3], atol=1e-9)


def test_actuated_kernel_with_every_option_neutral_equals_the_ideal_kernel():
    """One plant, two kernels: integrate_actuated with no mixer, lag, latency, drag or wind is integrate."""
    from quadformation_env.dynamics import MODE_WRENCH, integrate, integrate_actuated

    sc = make_scenario("paper")
    b, n = 3, 3
    core = sim(sc, b)
    rng = np.random.default_rng(4)
    x0 = core.x.copy()
    x0[..., 3:6] = rng.normal(0, 1, (b, n, 3))
    x0[..., 10:13] = rng.normal(0, 1, (b, n, 3))
    p = core.params
    wrench = core.command(rng.uniform(-0.5, 0.5, (b, n, 4)))
    times = (core.t + core.phase)[:, None] + core.parts["disturbances"].stage_offsets[None, :]
    dist = np.ascontiguousarray(sc.disturbance(times, n))
    outs = []
    for kernel in ("ideal", "actuated"):
        x = x0.copy()
        bufs = [np.zeros((b, n)), np.zeros((b, len(core.edges))), np.zeros((b, len(core.edges))), np.zeros((b, n)),
                np.zeros(b, dtype=np.int64)]
        common = (p["mass"], p["inertia"], p["inertia_inv"], dist, core.t, sc.sim_dt, sc.substeps, core.edges,
                  core.edge_d, core.funnel, core.limits, *bufs)
        if kernel == "ideal":
            integrate(x, wrench, *common, False)
        else:
            eye = np.ascontiguousarray(np.broadcast_to(np.eye(4), (b, n, 4, 4)))
            lim = np.concatenate([p["f_max"][..., None], p["tau_max"]], -1)
            lo = np.concatenate([np.zeros((b, n, 1)), -p["tau_max"]], -1)
            integrate_actuated(x, wrench, MODE_WRENCH, *common, False, False, eye, eye, lo, lim, np.zeros((b, n)),
                               np.zeros((b, n, 4)), np.zeros((b, n, 0, 4)), np.zeros(b, dtype=np.int64), np.ones(3),
                               p["inertia"], p["tau_max"], np.zeros((b, n)), np.zeros((b, n, 3)), np.zeros((b, n, 3)),
                               np.zeros((b, n, 4)))
        outs.append((x, *bufs))
    for u, v in zip(*outs, strict=True):
        np.testing.assert_array_equal(u, v)
