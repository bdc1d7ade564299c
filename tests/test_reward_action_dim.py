"""The control term of the reward reads exactly the agent's action (3 numbers in residual_velocity).

Regression: the reward kernel summed 4 action components in every mode, so in
``residual_velocity`` (action ``(B, N, 3)``) it read past each row (numba does no bounds
checks): a zero residual got a control penalty of hundreds, and now and then a garbage value
overflowed float32 in the SB3 adapter and turned VecNormalize's statistics into NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

from quadformation_env.envs.core import FormationSim
from quadformation_env.scenarios import make_scenario


@pytest.mark.parametrize("mode", ["residual_velocity", "residual"])
def test_control_term_is_the_action_norm(mode):
    sc = make_scenario("combined_mismatch", duration=1.0)
    sim = FormationSim(sc, 4, action_mode=mode)
    sim.reset([np.random.default_rng(s) for s in range(4)])
    w = sc.reward.control
    rng = np.random.default_rng(0)
    for t in range(10):
        a = np.zeros((4, sim.n, sim.action_dim), np.float32) if t < 5 else \
            rng.uniform(-1, 1, (4, sim.n, sim.action_dim)).astype(np.float32)
        res = sim.step(a)
        want = -w * np.sum(np.asarray(a, np.float64) ** 2, axis=-1)
        np.testing.assert_allclose(res.info["reward_control"], want, rtol=1e-12, atol=1e-12)
