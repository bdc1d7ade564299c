"""Model mismatch: per-vehicle, per-episode plant draws within their ranges, reproducible; nominal expert."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.dynamics import CRAZYFLIE
from quadformation_env.scenarios import Randomization, make_scenario

RND = Randomization(mass=(0.7, 1.3), inertia=(0.8, 1.2), lag=(0.01, 0.04))


def plants(scenario, b, seed):
    venv = qf.vector_env(b, scenario)
    venv.reset(seed=seed)
    return venv.core


def test_draws_lie_in_their_ranges_per_vehicle_and_axis():
    core = plants(make_scenario("tetrahedron", randomization=RND), 16, 0)
    nom, pl = core.params, core.plant
    f_m = pl["mass"] / nom["mass"]
    assert f_m.min() >= 0.7 and f_m.max() <= 1.3 and np.unique(f_m).size == f_m.size
    f_j = np.diagonal(pl["inertia"], axis1=-2, axis2=-1) / np.diagonal(nom["inertia"], axis1=-2, axis2=-1)
    assert f_j.min() >= 0.8 and f_j.max() <= 1.2
    assert np.unique(f_j.round(12)).size == f_j.size  # independent per axis
    np.testing.assert_allclose(pl["inertia_inv"] @ pl["inertia"], np.broadcast_to(np.eye(3), pl["inertia"].shape),
                               atol=1e-12)
    assert pl["lag"].min() >= 0.01 and pl["lag"].max() <= 0.04
    # The nominal parameters (the expert's and the action map's) are untouched.
    np.testing.assert_array_equal(nom["mass"], 8.2)
    np.testing.assert_array_equal(nom["f_max"], 2 * 8.2 * 9.8)


def test_full_inertia_matrix_stays_symmetric_positive_definite():
    core = plants(make_scenario("crazyflie", randomization=Randomization(inertia=(0.7, 1.3), k_f=(0.9, 1.1),
                                                                        k_m=(0.8, 1.2))), 8, 3)
    j = core.plant["inertia"]
    np.testing.assert_allclose(j, np.swapaxes(j, -1, -2), atol=0)
    assert np.linalg.eigvalsh(j).min() > 0
    # the plant's mixer uses the drawn motor constants: thrust row k_f * factor
    kf = core.plant["mix"][..., 0, 0] / CRAZYFLIE.motor.k_f
    assert kf.min() >= 0.9 and kf.max() <= 1.1
    km = np.abs(core.plant["mix"][..., 3, 0]) / CRAZYFLIE.motor.k_m
    assert km.min() >= 0.8 and km.max() <= 1.2
    alloc = core.parts["actuators"].allocation
    np.testing.assert_allclose(alloc[0, 0], CRAZYFLIE.motor.allocation())  # allocation stays nominal


def test_draws_are_reproducible_and_batch_independent():
    sc = make_scenario("paper", randomization=RND)
    a, b = plants(sc, 4, 7), plants(sc, 4, 7)
    for k in ("mass", "inertia", "lag"):
        np.testing.assert_array_equal(a.plant[k], b.plant[k])
    c = plants(sc, 4, 8)
    assert not np.array_equal(a.plant["mass"], c.plant["mass"])
    single = qf.parallel_env(sc)
    single.reset(seed=7 + 2)
    np.testing.assert_array_equal(single.core.plant["mass"][0], a.plant["mass"][2])  # row b = seed + b
    # A new episode draws a new plant.
    before = a.plant["mass"].copy()
    a.reset([np.random.default_rng(99)] * 4)
    assert not np.array_equal(before, a.plant["mass"])


def test_expert_gets_nominal_parameters_not_the_plant():
    sc = make_scenario("paper", randomization=Randomization(mass=(1.3, 1.3), inertia=(1.3, 1.3)))
    env = qf.parallel_env(sc)
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    np.testing.assert_array_equal(pol.expert.nominal["mass"], 8.2)
    np.testing.assert_array_equal(env.core.plant["mass"], 8.2 * 1.3)
    hosted = qf.parallel_env(sc, action_mode="residual").core.expert
    np.testing.assert_array_equal(hosted.nominal["mass"], 8.2)
    np.testing.assert_array_equal(hosted.f_lim, 2 * 8.2 * 9.8)  # the action map keeps the declared limits
    np.testing.assert_array_equal(hosted.nominal["inertia"][0, 0], np.diag([0.18, 0.34, 0.28]))


def test_mass_mismatch_changes_the_plant_response_only():
    """Hover thrust for the nominal mass accelerates a heavier plant downwards at g (1 - 1/f)."""
    from quadformation_env.scenarios import InitialState

    sc = make_scenario("paper", initial=InitialState(positions=((0, 0, 0), (2, 0, 0), (1, 1.7, 0))),
                       disturbance=None, sensor_noise=None, randomization=Randomization(mass=(1.25, 1.25)))
    env = qf.parallel_env(sc)
    env.reset(seed=0)
    env.step({a: np.zeros(4, np.float32) for a in env.agents})  # f = f_max / 2 = nominal m g
    vz = env.core.x[0, :, 5]
    np.testing.assert_allclose(vz / sc.control_dt, -9.8 * (1 - 1 / 1.25), rtol=1e-9)


def test_randomization_validation_names_the_field():
    with pytest.raises(ValueError, match="Randomization.mass"):
        Randomization(mass=(1.2, 0.8))
    with pytest.raises(ValueError, match="lag"):
        Randomization(lag=(-0.01, 0.02))
    with pytest.raises(ValueError, match="randomization.mass"):
        make_scenario("paper", randomization=Randomization(mass=(1.0, 2.5)))  # could not hover
    with pytest.raises(ValueError, match="motor model"):
        make_scenario("paper", randomization=Randomization(k_f=(0.9, 1.1)))
    assert dataclasses.replace(RND, mass=(1.0, 1.0)).mass == (1.0, 1.0)


def test_dynamic_similarity_is_the_identity_for_the_reference_vehicle():
    """expert_reference = the vehicle itself: factors 1, the same commands bitwise."""
    from quadformation_env.dynamics import PAPER_VEHICLE

    out = []
    for ref in (None, PAPER_VEHICLE):
        env = qf.parallel_env(make_scenario("paper", expert_reference=ref))
        obs, _ = env.reset(seed=0)
        pol = qf.ExpertPolicy(env)
        acts = []
        for _ in range(50):
            act = pol(obs)
            acts.append(np.stack([act[a] for a in env.possible_agents]))
            obs, *_ = env.step(act)
        out.append(np.stack(acts))
        assert (pol.expert.scale is None) == (ref is None)
    np.testing.assert_array_equal(out[0], out[1])


def test_dynamic_similarity_scales_the_expert_to_the_crazyflie():
    env = qf.parallel_env("crazyflie")
    obs, _ = env.reset(seed=0)
    pol = qf.ExpertPolicy(env)
    mu = pol.expert.scale[0, 0]
    assert mu[0] == pytest.approx(CRAZYFLIE.mass / 8.2)
    assert mu[1] == pytest.approx(np.trace(np.asarray(CRAZYFLIE.inertia)) / 0.8)
    act = pol(obs)
    # the command respects the vehicle's own (declared) limits
    w = pol.expert.wrench[0]
    assert np.all(w[:, 0] <= CRAZYFLIE.f_max + 1e-12)
    assert np.all(np.abs(w[:, 1:]) <= np.array(CRAZYFLIE.tau_max) + 1e-15)
    assert all(np.all(np.abs(a) <= 1) for a in act.values())
