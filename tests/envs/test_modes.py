"""The action-mode registry and the ``velocity`` mode: lists derived from one record per
mode, hover in every mode, and the velocity command tracked by the expert's own loops."""

from __future__ import annotations

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.control import expert as ex
from quadformation_env.control.safety import SafetyLayer
from quadformation_env.envs import ACTION_MODES, FormationSim
from quadformation_env.envs.modes import ACTION_KINDS, HOSTED_MODES, MODES, RESIDUAL_MODES, action_mode
from quadformation_env.scenarios import InitialState, make_scenario


def quiet(name="paper", **kw):
    """The scenario without noise and disturbance, its swarm at rest and level in the desired
    shape 10 m up: what remains is the closed loop itself."""
    sc = make_scenario(name)
    shape = sc.graph.realise() + np.array([0.0, 0.0, 10.0])
    return make_scenario(name, sensor_noise=None, disturbance=None,
                         initial=InitialState(positions=tuple(map(tuple, shape))), **kw)


def test_every_list_of_modes_is_the_registry():
    assert ACTION_MODES == tuple(MODES) and set(ACTION_KINDS) == set(MODES)
    assert len(set(ACTION_KINDS.values())) == len(MODES)  # one kernel code per mode
    assert set(RESIDUAL_MODES) <= set(HOSTED_MODES) and "velocity" in HOSTED_MODES
    assert "velocity" not in RESIDUAL_MODES
    for name, rec in MODES.items():
        core = FormationSim(quiet("crazyflie" if rec.needs_motors else "paper"), 2, action_mode=name)
        assert core.mode is rec and core.action_dim == rec.dim
        assert (core.expert is not None) == rec.hosts_expert
        assert (core.safety is not None) == (rec.safety is not None)
        assert ("safety_intervened" in core.signal_keys) == (rec.safety is not None)
        assert core.obs_dim == qf.obs_layout.obs_dim(core.max_degree, with_expert=rec.hosts_expert)
        if rec.scale is not None:
            assert core.residual_scale == rec.scale
    with pytest.raises(ValueError, match="action_mode must be one of"):
        action_mode("velocty")
    with pytest.raises(ValueError, match="safety applies to the modes"):
        FormationSim(quiet(), 1, action_mode="velocity", safety=SafetyLayer())


@pytest.mark.parametrize("mode", [m for m in ACTION_MODES if not MODES[m].residual])
def test_hover_action_holds_the_nominal_vehicles(mode):
    """``hover_action()`` in each mode keeps the quiet swarm where it is: after 1 s every
    vehicle is within 5 cm of its start and slower than 5 cm/s (in the residual modes the
    zero action is the expert, which flies to the target)."""
    core = FormationSim(quiet("crazyflie" if MODES[mode].needs_motors else "paper"), 1, action_mode=mode)
    core.reset([np.random.default_rng(0 + k) for k in range(core.num_swarms)])
    x0 = core.x[0, :, :3].copy()
    a = core.hover_action().astype(np.float32)
    for _ in range(round(1.0 / core.agent_dt)):
        res = core.step(a)
    assert not res.terminated.any()
    assert np.abs(core.x[0, :, :3] - x0).max() < 0.05
    assert np.abs(core.x[0, :, 3:6]).max() < 0.05


def test_velocity_command_is_tracked_by_the_expert_loops():
    """A constant command, the same for every vehicle (the formation's shape is then kept):
    after 4 s each vehicle flies it to within 2 cm/s, upright, with no constraint cost."""
    core = FormationSim(quiet(), 1, action_mode="velocity")
    core.reset([np.random.default_rng(0 + k) for k in range(core.num_swarms)])
    cmd = np.array([0.8, -0.4, 0.3])
    a = np.broadcast_to(cmd / core.residual_scale, (1, core.n, 3)).astype(np.float32)
    costs = 0.0
    for _ in range(round(4.0 / core.agent_dt)):
        res = core.step(a)
        costs += float(res.signals[..., core.signal_keys.index("cost")].sum())
    assert not res.terminated.any() and costs == 0.0
    assert np.abs(core.x[0, :, 3:6] - cmd).max() < 0.02
    # the reference the expert's velocity loop tracked is the command itself (its profile's weight is 0)
    np.testing.assert_allclose(core.expert.diag[0, :, ex.D_VARTHETA : ex.D_VARTHETA + 3],
                               a[0].astype(np.float64) * core.residual_scale, rtol=0, atol=1e-12)


def test_velocity_mode_keeps_the_tilt_barrier_at_full_command():
    """Every vehicle commanded to the corner of the box (3 m/s on every axis) for 5 s: the
    tilt never reaches the overturn limit, the vehicles reach the command."""
    core = FormationSim(quiet(), 1, action_mode="velocity")
    core.reset([np.random.default_rng(0 + k) for k in range(core.num_swarms)])
    a = np.ones((1, core.n, 3), np.float32)
    margin = np.inf
    col = core.signal_keys.index("margin_overturn")
    for _ in range(round(5.0 / core.agent_dt)):
        res = core.step(a)
        margin = min(margin, float(res.signals[..., col].min()))
    assert not res.terminated.any() and margin > 0.0
    assert np.abs(core.x[0, :, 3:6] - 3.0).max() < 0.05


def test_profile_weight_one_is_the_offset_and_zero_replaces_the_profile():
    """The expert's velocity input: ``(B, N, 4)`` with weight 1 gives bit for bit the
    ``(B, N, 3)`` offset's command; weight 0 makes the reference the input alone."""
    core = FormationSim(make_scenario("paper"), 2, action_mode="residual_velocity")
    core.reset([np.random.default_rng(4 + k) for k in range(core.num_swarms)])
    e = core.expert
    width = e.width
    obs = np.ascontiguousarray(core.obs[..., :width], dtype=np.float64)
    dv = np.random.default_rng(0).uniform(-0.5, 0.5, (2, core.n, 3))
    nm = e.nominal

    def command(v_offset):
        state = ex.make_state(2, core.n)
        w, fl, dg = ex.make_outputs(2, core.n)
        ex.expert_kernel_offset(obs, np.zeros((2, core.n, 4)), v_offset, state, np.ones(2, bool), nm["mass"],
                                nm["inertia"], nm["f_max"], nm["tau_max"], e.funnel, e.gain_array, e.dt, w, fl, dg)
        return w, dg

    w3, d3 = command(dv)
    w1, d1 = command(np.concatenate([dv, np.ones((2, core.n, 1))], -1))
    np.testing.assert_array_equal(w1, w3)
    np.testing.assert_array_equal(d1, d3)
    w0, d0 = command(np.concatenate([dv, np.zeros((2, core.n, 1))], -1))
    np.testing.assert_array_equal(d0[..., ex.D_VARTHETA : ex.D_VARTHETA + 3], dv)
    assert not np.array_equal(w0, w3)


def test_expert_policy_names_the_modes_it_can_fly():
    with pytest.raises(ValueError, match="zero residual"):
        qf.ExpertPolicy(qf.parallel_env("paper", action_mode="velocity"))
