"""With every realism feature off, trajectories are those of the ideal-actuator simulator.

``tests/data/reference_rollouts.npz`` holds rollouts of a simulator without the realism
features (``tests/data/reference_rollouts.py`` says how they were made): 1 s of the expert on
"paper" and "tetrahedron" through ``ExpertPolicy``, random-action rollouts in wrench and
residual mode, with and without noise and disturbance, and a 3-swarm vector env with
randomised initial states.

The physics kernels let the compiler fuse multiply-adds (``fastmath={"contract"}``: one
rounding instead of two), the expert takes ``cos``/``sin`` of its Euler angles from the
rotation matrix algebraically instead of through ``asin``/``atan2``, and the target is
evaluated by a compiled function: the same equations, rounded differently. The rollouts must
therefore agree to floating-point tolerance: ``1e-9`` relative (the largest deviation
measured, 8e-11, is in the closed loop of the expert with random residual actions), while the
float32 observations, the 0/1 costs and termination match exactly. ``tests/envs/test_fused.py``
checks bit for bit that the fused step kernel equals its parts called one by one.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

import quadformation_env as qf

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data"))
import reference_rollouts as rr  # noqa: E402


@pytest.fixture(scope="module")
def reference():
    return np.load(rr.FIXTURE)


@pytest.fixture(scope="module")
def current():
    return rr.flatten(rr.rollouts())


def test_fixture_covers_every_rollout(reference, current):
    assert set(reference.files) == set(current)
    assert len(reference.files) > 40


@pytest.mark.parametrize("rollout", ["expert_paper", "expert_tetrahedron", "random_paper", "random_octahedron",
                                     "residual_paper", "random_paper_clean", "vector_paper"])
def test_features_off_agrees_with_the_reference(reference, current, rollout):
    keys = [k for k in reference.files if k.startswith(rollout + "/")]
    assert keys
    for k in keys:
        ref, cur = reference[k], current[k]
        assert cur.dtype == ref.dtype and cur.shape == ref.shape, k
        if k.endswith("info_cost") or ref.dtype.kind not in "f":
            np.testing.assert_array_equal(cur, ref, err_msg=k)
        elif ref.dtype == np.float32:  # the deviations stay far below one float32 rounding
            np.testing.assert_array_equal(cur, ref, err_msg=k)
        else:
            np.testing.assert_allclose(cur, ref, rtol=1e-9, atol=1e-12, err_msg=k)


def test_default_scenarios_take_the_ideal_actuator_kernel():
    """No feature on means the pre-existing kernel runs (so the features cost nothing when unused)."""
    for name in ("paper", "tetrahedron", "k5", "octahedron", "swarm9", "aggressive_target", "heterogeneous"):
        core = qf.vector_env(1, name).core
        assert not core.actuated, name
        assert not core.parts["sensing"].ring.size, name  # no delay or dropout stage
    for name in ("gusty_wind", "mismatch", "combined_mismatch", "crazyflie"):
        assert qf.vector_env(1, name).core.actuated, name
    assert qf.vector_env(1, "degraded_sensing").core.parts["sensing"].ring.size
