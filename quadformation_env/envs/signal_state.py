"""The task-signal state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`SignalState` holds the target's positions over the agent step (evaluated by the kernel
for a ``scenarios.Target``, else tabulated by the step's Python side), what
:func:`envs.signals.step_signals` needs beyond the plant (thresholds, reward weights, the
terminating constraints) and the episode counters. ``B`` swarms, ``M`` control samples an
agent step, ``C`` terminating constraints.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy
from ..scenarios import CONSTRAINT_NAMES, Target

SIGNAL_FIELDS = {
    "target_positions": "(B, M, 3)",  # target position at the end of every sample, m (W)
    "target_kind": "scalar",  # int: scenarios.targets code evaluated by the kernel; -1: tabulated
    "target_params": "(9,)",  # its parameters (scenarios.Target.compiled)
    "thresholds": "(3,)",  # collision distance (m), sensing range (m), cosine of the tilt limit
    "weights": "(10,)",  # reward weights, indexed by envs.signals.W_*
    "terminating": "(C,)",  # int64 columns of the constraints that end an episode
    "steps": "(B,)",  # int64 agent steps of the episode
    "max_steps": "scalar",  # truncation length, agent steps
    "done": "(B,)",  # bool out: terminated or truncated
}  # fmt: skip
"""Fields of :class:`SignalState`, in order, with their shapes."""


@structref.register
class SignalStateType(FieldStructRef):
    """Numba type of :class:`SignalState`."""


class SignalState(StateProxy):
    """:data:`SIGNAL_FIELDS` in one compiled object (:func:`create`)."""


structref.define_proxy(SignalState, SignalStateType, list(SIGNAL_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return SignalState(*args)


LAYOUT = Layout(SIGNAL_FIELDS, read_only=("target_params", "thresholds", "weights", "terminating"), pack=_pack)


def create(num_swarms: int, samples: int, scenario, agent_dt: float, max_steps: int) -> SignalState:
    """The signals of ``scenario`` for ``num_swarms`` swarms, agent steps of ``agent_dt`` s of
    ``samples`` control samples and episodes of ``max_steps`` agent steps.

    The target is the kernel's (``scenarios.Target.compiled``) or, for a target of another
    kind, tabulated by the step's Python side (``target_kind`` -1). The reward weights are the
    scenario's ``RewardWeights`` with the agent step and the termination penalty for the time
    limit ``max_steps * agent_dt``; the thresholds and the terminating constraints its
    ``Constraints``.
    """
    target = scenario.target.compiled() if isinstance(scenario.target, Target) else None
    kind, params = (-1, np.zeros(9)) if target is None else (int(target[0]), target[1])
    c, w = scenario.constraints, scenario.reward
    thresholds = np.array([c.collision_distance, c.sensing_range, math.cos(math.radians(c.tilt_limit_deg))])
    weights = np.array([w.formation, w.target, w.control, w.cost, w.alive, w.formation_scale, w.target_scale, agent_dt,
                        w.termination_penalty(max_steps * agent_dt), w.target_share])
    terminating = np.array([CONSTRAINT_NAMES.index(k) for k in c.terminate_on], dtype=np.int64)
    return LAYOUT.pack({
        "target_positions": np.zeros((num_swarms, samples, 3)), "target_kind": kind, "target_params": params,
        "thresholds": thresholds, "weights": weights, "terminating": terminating,
        "steps": np.zeros(num_swarms, dtype=np.int64), "max_steps": int(max_steps),
        "done": np.zeros(num_swarms, dtype=bool),
    })
