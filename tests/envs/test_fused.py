"""The fused step kernel (``envs.fused.advance``) against its parts called one by one.

``FormationSim.step`` runs the ``M`` control samples of an agent step in one compiled call.
Before that kernel existed the core called the same parts from Python, sample by sample
(``_stepwise`` below is that code, kept as the reference): the two must agree bit for bit in
every action mode, with and without actuators, wind gusts, sensing delay and dropout,
including partial resets. The speed itself is measured by ``benchmarks/``, not here.
"""

from __future__ import annotations

import pickle

import numba as nb
import numpy as np
import pytest
from numba.core.unsafe.refcount import get_refcount

import quadformation_env as qf
from quadformation_env._borrow import borrow
from quadformation_env.control.safety import limit_velocity_residual, scale_wrench_residual
from quadformation_env.dynamics import integrate
from quadformation_env.dynamics.rigid_body import integrate_actuated
from quadformation_env.dynamics.wind import advance_gusts
from quadformation_env.envs import FormationSim
from quadformation_env.envs.fused import clip_actions, clock_table
from quadformation_env.envs.sensors import degrade, observe


def _stepwise(core: FormationSim, actions: np.ndarray):
    """One agent step of ``core`` by the per-sample Python sequence (the pre-kernel core)."""
    a = core.check_actions(actions)
    sc = core.scenario
    it_acc = np.zeros((core.num_swarms, core.n))
    am_acc = np.zeros((core.num_swarms, core.n))
    for k in range(core.samples_per_step):
        ex = core.expert
        if ex is None:
            applied = a
        else:
            res = core.residual_scale * (a if core.action_mode == "residual" else a[..., :3])
            res = np.ascontiguousarray(res)
            if core.safety.enabled:
                it, am = np.zeros_like(it_acc), np.zeros_like(am_acc)
                c = sc.constraints
                if core.action_mode == "residual":
                    scale_wrench_residual(core.obs, res, core.max_degree, core.safety.h_ref, c.collision_distance,
                                          c.sensing_range, it, am)
                else:
                    limit_velocity_residual(core.obs, res, core.max_degree, core.safety.tau, c.collision_distance,
                                            c.sensing_range, it, am)
                it_acc += it / core.samples_per_step
                am_acc += am / core.samples_per_step
            if core.action_mode == "residual":
                applied = np.clip(ex.action + res, -1.0, 1.0)
            else:
                ex.v_offset[...] = res
                applied = ex.action.copy()
        cmd = core.command(applied)
        if ex is not None:
            ex.applied[...] = cmd
        pl, ac, di, se = (core.parts[k] for k in ("plant", "actuators", "disturbances", "sensing"))
        times = (core.t + core.phase)[:, None] + di.stage_offsets[None, :]
        dist = np.ascontiguousarray(sc.disturbance(times, core.n))
        p = core.plant
        args = (core.t, sc.sim_dt, sc.substeps, core.edges, core.edge_d, core.funnel, core.limits, pl.min_pair,
                pl.max_edge, pl.funnel_margin, pl.min_b3z, pl.status, k > 0)
        if not core.actuated:
            integrate(core.x, cmd, p["mass"], p["inertia"], p["inertia_inv"], dist, *args)
        else:
            nom = core.params
            integrate_actuated(core.x, cmd, ac.mode, p["mass"], p["inertia"], p["inertia_inv"], dist, *args,
                               core.motors, ac.allocation, p["mix"], ac.channel_min, ac.channel_max, ac.lag_decay,
                               ac.channels, ac.latency_ring, ac.latency_pos, ac.rate_gains, nom["inertia"],
                               nom["tau_max"], p["drag_k"], ac.air_velocity, ac.external_force, core.produced_wrench)
        if core.wind is not None and core.wind.has_gusts:
            advance_gusts(di.gust, di.wind_mean, ac.air_velocity, core.keys, di.gust_counters, di.gust_decay,
                          di.gust_spread, not core.wind.per_vehicle)
        core.t += sc.control_dt
        observe(core.x, sc.target.position(core.t), core.t, core.keys, core.counters, core.noise, core.slot_nbr,
                core.slot_d, sc.leader, core.funnel, core.obs)
        if not sc.sensing.is_off:
            every = np.ones(core.num_swarms, dtype=bool)
            degrade(core.obs, every, ~every, se.ring, se.ring_pos, core.keys, core.counters, float(sc.sensing.dropout),
                    core.max_degree)
        if ex is not None:
            ex.command(core.obs)
    core.steps += 1
    return core.x.copy(), core.obs.copy(), it_acc, am_acc


CASES = [
    ("paper", "wrench"), ("paper", "residual"), ("paper", "residual_velocity"),
    ("combined_mismatch", "residual_velocity"), ("degraded_sensing", "residual"), ("gusty_wind", "wrench"),
    ("crazyflie", "ctbr"), ("crazyflie", "rotor"), ("crazyflie", "residual"), ("push", "residual"),
    ("tetrahedron", "residual_velocity"),
]


@pytest.mark.parametrize(("name", "mode"), CASES)
def test_fused_step_equals_the_parts_called_one_by_one(name, mode):
    """The fused kernel, run in chunks of 2 swarms (here 2 + 1; elsewhere one chunk holds these
    small batches), equals the parts called one by one over the whole batch, bit for bit."""
    b = 3
    sc = qf.make_scenario(name)
    fused, ref = FormationSim(sc, b, action_mode=mode), FormationSim(sc, b, action_mode=mode)
    fused.chunk = 2
    for core in (fused, ref):
        core.reset([np.random.default_rng(100 + k) for k in range(b)])
    g = np.random.default_rng(7)
    for step in range(25):
        a = g.uniform(-1.2, 1.2, (b, sc.n, fused.action_dim))
        if step == 12:  # a partial reset in the middle
            mask = np.array([True, False, True])
            for core in (fused, ref):
                core.reset([np.random.default_rng(200 + k) for k in range(b)], mask)
        res = fused.step(a)
        x_ref, obs_ref, it_ref, am_ref = _stepwise(ref, a)
        np.testing.assert_array_equal(fused.x, x_ref, err_msg=f"state, step {step}")
        np.testing.assert_array_equal(res.obs, obs_ref, err_msg=f"obs, step {step}")
        np.testing.assert_array_equal(fused.t, ref.t)
        if fused.expert is not None:
            np.testing.assert_array_equal(fused.expert.state, ref.expert.state)
            np.testing.assert_array_equal(res.info["safety_intervened"], it_ref)
            np.testing.assert_array_equal(res.info["safety_amount"], am_ref)
        if fused.actuated:
            np.testing.assert_array_equal(fused.produced_wrench, ref.produced_wrench)


class _TabulatedTarget(qf.scenarios.Target):
    """A Target the step kernel does not evaluate itself (the core tabulates it)."""

    def compiled(self):
        return None


def test_compiled_disturbance_and_target_equal_their_tables():
    """The kernel's own evaluation of a sinusoidal disturbance and a ``Target`` gives the same
    trajectory, bit for bit, as the tables the core fills for any other kind."""
    from quadformation_env.dynamics.disturbances import FunctionDisturbance

    sc = qf.make_scenario("paper", disturbance_phase_range=3.0)
    wind = sc.disturbance
    tabulated = qf.make_scenario("paper", disturbance_phase_range=3.0, target=_TabulatedTarget(),
                                 disturbance=FunctionDisturbance(lambda t: wind(t, 1)))
    cores = [FormationSim(s, 2, action_mode="residual") for s in (sc, tabulated)]
    di, sg = [c.parts["disturbances"] for c in cores], [c.parts["signals"] for c in cores]
    assert di[0].table.shape[1] == 0 and sg[0].target_kind >= 0  # the kernel's own
    assert di[1].table.shape[1] == cores[1].samples_per_step and sg[1].target_kind == -1  # tabulated in Python
    for core in cores:
        core.reset([np.random.default_rng(5 + k) for k in range(2)])
    g = np.random.default_rng(3)
    for _ in range(20):
        a = g.uniform(-1.0, 1.0, (2, sc.n, 4))
        r0, r1 = cores[0].step(a), cores[1].step(a)
        np.testing.assert_array_equal(cores[0].x, cores[1].x)
        np.testing.assert_array_equal(r0.obs, r1.obs)
        np.testing.assert_array_equal(sg[0].target_positions, sg[1].target_positions)
    # the kernel evaluates the sinusoids sample by sample and keeps no table; the other's is filled
    assert np.any(di[1].table != 0.0) and np.any(cores[0].phase != 0.0)


def test_clock_table_is_the_repeated_addition_of_the_step():
    t = np.array([0.0, 0.37, 12.345678])
    phase = np.array([0.0, 0.5, 1.25])
    tstage = np.arange(5) * 0.0005
    tk, times = np.empty((3, 11)), np.empty((3, 10, 5))
    clock_table(t, phase, 0.002, tstage, tk, times)
    want = t.copy()
    for k in range(10):
        np.testing.assert_array_equal(tk[:, k], want)
        np.testing.assert_array_equal(times[:, k], (want + phase)[:, None] + tstage)
        want = want + 0.002
    np.testing.assert_array_equal(tk[:, 10], want)


def test_clip_actions_clips_and_finds_the_first_non_finite_agent():
    a = np.array([[[2.0, -3.0, 0.5, 0.0], [0.1, 0.2, 0.3, 0.4]], [[0.0, 0.0, 0.0, 0.0], [0.0, np.nan, 0.0, 0.0]]])
    out = np.empty_like(a)
    assert clip_actions(a, out) == 3
    ok = a[:1]
    out = np.empty_like(ok)
    assert clip_actions(ok, out) == -1
    np.testing.assert_array_equal(out, np.clip(ok, -1.0, 1.0))


def test_kernel_cache_is_dropped_when_any_source_changes(tmp_path):
    from quadformation_env import _kernel_cache

    pkg = tmp_path / "pkg"
    (pkg / "sub" / "__pycache__").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    cached = pkg / "sub" / "__pycache__" / "b.f-1.py311.nbi"
    cached.write_text("index")
    assert _kernel_cache.refresh(str(pkg))  # first sight: no stamp, the cache is not trusted
    assert not cached.exists()
    cached.write_text("index")
    assert not _kernel_cache.refresh(str(pkg)) and cached.exists()  # unchanged sources keep it
    (pkg / "a.py").write_text("x = 3\n")  # a change in another module than the cached kernel's
    assert _kernel_cache.refresh(str(pkg)) and not cached.exists()


def test_chunk_is_validated():
    from quadformation_env.envs.core import CHUNK_VEHICLES

    core = FormationSim(qf.make_scenario("paper"), 2)
    assert core.chunk == CHUNK_VEHICLES // 3 and core.chunk_bounds == [(0, 2)]
    core.chunk = 1
    assert core.chunk_bounds == [(0, 1), (1, 2)]
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="chunk"):
            core.chunk = bad


needs_two_threads = pytest.mark.skipif(nb.config.NUMBA_NUM_THREADS < 2, reason="numba has one thread here")


@needs_two_threads
@pytest.mark.parametrize(("name", "mode"), [("paper", "wrench"), ("paper", "residual_velocity"),
                                            ("degraded_sensing", "residual"), ("crazyflie", "rotor")])
def test_threads_step_the_chunks_in_parallel_with_the_same_results_bit_for_bit(name, mode):
    """``threads=2`` (chunks on numba's thread pool, here 2 + 2 + 1 swarms) against one serial
    call over the batch, through a partial reset; the caller's numba thread count is restored."""
    b = 5
    sc = qf.make_scenario(name)
    par, ser = FormationSim(sc, b, action_mode=mode, threads=2), FormationSim(sc, b, action_mode=mode)
    par.chunk = 2
    assert par.chunk_bounds == [(0, 2), (2, 4), (4, 5)] and ser.chunk_bounds == [(0, 5)]
    for core in (par, ser):
        core.reset([np.random.default_rng(300 + k) for k in range(b)])
    g = np.random.default_rng(8)
    before = nb.get_num_threads()
    for step in range(20):
        a = g.uniform(-1.2, 1.2, (b, sc.n, par.action_dim))
        if mode in ("wrench", "rotor"):
            a = np.clip(a, -0.3, 0.3) + (par.hover_action() if mode == "wrench" else 0.0)
        if step == 10:
            mask = np.array([False, True, False, False, True])
            for core in (par, ser):
                core.reset([np.random.default_rng(400 + k) for k in range(b)], mask)
        rp, rs = par.step(a), ser.step(a)
        np.testing.assert_array_equal(par.x, ser.x, err_msg=f"state, step {step}")
        np.testing.assert_array_equal(rp.obs, rs.obs)
        np.testing.assert_array_equal(rp.signals, rs.signals)
        np.testing.assert_array_equal(rp.reward, rs.reward)
        np.testing.assert_array_equal(rp.info["termination_reason"], rs.info["termination_reason"])
        np.testing.assert_array_equal(par.sample_effort, ser.sample_effort)
        if par.expert is not None:
            np.testing.assert_array_equal(par.expert.state, ser.expert.state)
    assert nb.get_num_threads() == before


@needs_two_threads
def test_threads_is_validated_settable_picklable_and_a_bad_action_still_changes_nothing():
    sc = qf.make_scenario("paper")
    core = FormationSim(sc, 4, threads=2)
    assert core.threads == 2 and core.chunk_bounds == [(0, 2), (2, 4)]
    core.threads = 1
    assert core.chunk_bounds == [(0, 4)]
    core.threads = 2
    for bad in (0, -1, 1.5, True, "2", nb.config.NUMBA_NUM_THREADS + 1):
        with pytest.raises(ValueError, match="threads"):
            core.threads = bad
        with pytest.raises(ValueError, match="threads"):
            FormationSim(sc, 2, threads=bad)
    core.reset([np.random.default_rng(k) for k in range(4)])
    x0 = core.x.copy()
    a = core.hover_action()
    a[3, 1, 0] = np.inf  # in the second chunk: the first must not move either
    with pytest.raises(ValueError, match=r"quad_1 \(swarm 3\) is not finite"):
        core.step(a)
    np.testing.assert_array_equal(core.x, x0)
    twin = pickle.loads(pickle.dumps(core))
    assert twin.threads == 2
    h = core.hover_action()
    np.testing.assert_array_equal(twin.step(h).obs, core.step(h).obs)


def test_changing_residual_scale_or_safety_after_construction_takes_effect():
    from quadformation_env.control.safety import SafetyLayer

    sc = qf.make_scenario("paper")
    a = np.full((1, 3, 3), 0.7)
    ref = FormationSim(sc, 1, action_mode="residual_velocity", residual_scale=0.2, safety=SafetyLayer(enabled=False))
    core = FormationSim(sc, 1, action_mode="residual_velocity")
    core.residual_scale = 0.2
    core.safety = SafetyLayer(enabled=False)
    for c in (ref, core):
        c.reset([np.random.default_rng(0)])
    for _ in range(5):
        np.testing.assert_array_equal(core.step(a).obs, ref.step(a).obs)
    with pytest.raises(ValueError, match="non-negative"):
        core.residual_scale = -1.0
    with pytest.raises(ValueError, match="safety applies to the modes"):
        FormationSim(sc, 1).safety = SafetyLayer()


@pytest.mark.parametrize("chunk", [None, 1])
def test_step_accepts_any_float_layout_and_rejects_non_finite_actions_before_any_change(chunk):
    core = FormationSim(qf.make_scenario("paper"), 2)
    if chunk is not None:  # one kernel call per swarm: the bad action in swarm 1 must stop swarm 0 too
        core.chunk = chunk
    core.reset([np.random.default_rng(k) for k in range(2)])
    hover = core.hover_action()
    x0, t0, obs0 = core.x.copy(), core.t.copy(), core.obs.copy()
    bad = hover.copy()
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match=r"quad_2 \(swarm 1\) is not finite"):
        core.step(bad)
    np.testing.assert_array_equal(core.x, x0)
    np.testing.assert_array_equal(core.t, t0)
    np.testing.assert_array_equal(core.obs, obs0)
    assert (core.steps == 0).all()
    # read-only and Fortran-ordered copies step identically (no second compiled layout); float32 is cast
    twins = [FormationSim(qf.make_scenario("paper"), 2) for _ in range(3)]
    for tw in twins:
        tw.reset([np.random.default_rng(k) for k in range(2)])
    ro = hover.copy()
    ro.flags.writeable = False
    for tw, a in zip(twins, (ro, np.asfortranarray(hover), hover.astype(np.float32)), strict=True):
        tw.step(a)
    core.step(hover)
    for tw in twins[:2]:
        np.testing.assert_array_equal(tw.x, core.x)


@nb.njit(cache=False)
def _views_and_refcounts(a, borrowed):
    b = borrow(a) if borrowed else a
    before = get_refcount(a)
    views = [b[k:] for k in range(10)]
    after = get_refcount(a)
    views[3][0] = 42.0  # a write through a view of b lands in a
    return after - before, len(views)


def test_borrowed_arrays_share_data_and_skip_reference_counts():
    """``_borrow.borrow``: the same memory, and views of it do not touch the owner's reference
    count (a plain array's ten views add ten)."""
    a = np.zeros(20)
    assert _views_and_refcounts(a, True) == (0, 10)
    assert a[3] == 42.0 and np.count_nonzero(a) == 1
    assert _views_and_refcounts(np.zeros(20), False) == (10, 10)


def test_trajectories_agree_with_the_plain_kernels():
    """The blocked kernels round differently from plain ones: the RK4 kernel on blocks of vehicles
    (multiply-adds fused across what were memory round trips; ``1 / |q|`` taken once), the
    Gaussians' logarithm and the wind's sine and cosine by polynomials
    (``dynamics.elementary``, within 2 ulp of libm's), the attitude noise's rotation
    coefficients by their series. ``tests/data/plain_kernel_rollouts.npz`` holds closed-loop rollouts
    of a plain implementation (``tests/data/plain_kernel_rollouts.py``): up to 15 s with the hosted expert and
    sensor noise, the actuator/wind kernel, wrench mode with the sinusoidal wind.

    The states stay within about 1e-13 of the plain implementation's until, in the 15 s expert run, one
    float32 observation rounds the other way (about 9 s in); from then on they differ by the
    float32 resolution of a measurement (4e-8 m, measured) and do not grow. Hence: states to
    1e-6 (relative and absolute), observations to a few float32 roundings, termination
    exactly."""
    import os
    import sys

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data"))
    import plain_kernel_rollouts as pre

    ref = np.load(pre.FIXTURE)
    cur = pre.rollouts()
    assert set(ref.files) == set(cur)
    for k in ref.files:
        if k.endswith("/terminated"):
            np.testing.assert_array_equal(cur[k], ref[k], err_msg=k)
        elif k.endswith("/obs"):
            np.testing.assert_allclose(cur[k], ref[k], rtol=1e-5, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_allclose(cur[k], ref[k], rtol=1e-6, atol=1e-6, err_msg=k)
