"""The safety layer's rules on hand-built observation rows."""

from __future__ import annotations

import numpy as np
import pytest

from quadformation_env import obs_layout as ol
from quadformation_env.control.safety import SafetyLayer, limit_velocity_residual, scale_wrench_residual


def row_with_neighbour(rel_pos, d=1.0, lo=-0.91, up=399.0):
    """One agent's observation with a single neighbour at ``p_j - p_i = rel_pos``."""
    o = np.zeros((1, 1, ol.obs_dim(1)))
    o[0, 0, ol.FUNNEL_L], o[0, 0, ol.FUNNEL_U] = lo, up
    base = ol.slot_start(0)
    o[0, 0, base + ol.SLOT_MASK] = 1.0
    o[0, 0, base + ol.SLOT_DIST] = d
    o[0, 0, base + 2 : base + 5] = rel_pos
    return o


def run_velocity(o, dv, tau=0.5, d_c=0.3, r_c=20.0):
    dv = np.array(dv, dtype=np.float64).reshape(1, 1, 3)
    it, am = np.zeros((1, 1)), np.zeros((1, 1))
    limit_velocity_residual(o, dv, 1, tau, d_c, r_c, it, am)
    return dv[0, 0], it[0, 0], am[0, 0]


def test_velocity_rule_limits_the_approach_rate_to_margin_over_tau():
    o = row_with_neighbour([0.5, 0.0, 0.0])  # j is 0.5 m along +x; u = (p_i - p_j)/r = -x
    dv, it, am = run_velocity(o, [2.0, 1.0, 0.0])  # pushes toward j at 2 m/s, plus 1 m/s sideways
    h_lo = 0.5 - 0.3  # the collision distance (0.3 m) is the nearer lower wall here
    np.testing.assert_allclose(dv, [h_lo / 0.5, 1.0, 0.0])  # radial part capped, tangential kept
    assert it == 1.0 and am == pytest.approx(2.0 - h_lo / 0.5)


def test_velocity_rule_leaves_safe_residuals_alone():
    o = row_with_neighbour([1.0, 0.0, 0.0])
    dv, it, am = run_velocity(o, [0.3, -0.2, 0.1])
    np.testing.assert_array_equal(dv, [0.3, -0.2, 0.1])
    assert it == 0.0 and am == 0.0


def test_velocity_rule_upper_wall_and_beyond_a_wall():
    o = row_with_neighbour([0.0, 0.0, 1.5], lo=-0.2, up=1.0)  # upper wall sqrt(2) = 1.414 m
    dv, it, _ = run_velocity(o, [0.3, 0.0, -3.0])  # moving away from j (j is above)
    np.testing.assert_allclose(dv, [0.3, 0.0, 0.0])  # h_up < 0: no further separation, tangential kept
    assert it == 1.0
    dv, it, _ = run_velocity(o, [0.0, 0.0, 0.0])  # the layer never pushes by itself
    assert it == 0.0 and np.all(dv == 0)


def test_wrench_rule_scales_with_the_smallest_margin():
    o = row_with_neighbour([0.4, 0.0, 0.0])  # h_lo = 0.1 m
    res = np.ones((1, 1, 4))
    it, am = np.zeros((1, 1)), np.zeros((1, 1))
    scale_wrench_residual(o, res, 1, 0.2, 0.3, 20.0, it, am)
    np.testing.assert_allclose(res[0, 0], 0.5)
    assert it[0, 0] == 1.0 and am[0, 0] == pytest.approx(1.0)


def test_safety_layer_validates():
    with pytest.raises(ValueError, match="tau"):
        SafetyLayer(tau=0.0)
