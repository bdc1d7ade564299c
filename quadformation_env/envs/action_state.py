"""The action state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`ActionState` holds what turns an agent's action into the setpoint of a control
sample (``envs.modes``: the action mode's kind and gain, the nominal action-map limits) with
its scratch, and the safety layer of the modes that have one (``control.safety``; the
per-sample scratch is zero-length when the layer is off: :func:`safety_on`). ``B`` swarms of
``N`` agents, ``A`` action components.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy

ACTION_FIELDS = {
    "clipped": "(B, N, A)",  # the actions clipped to [-1, 1]
    "kind": "scalar",  # int: the mode's action map (envs.modes.KIND_*)
    "samples": "scalar",  # M: control samples an agent step
    "control_dt": "scalar",  # control sample, s
    "scale": "scalar",  # the action's gain (ActionMode.scale; residual and velocity kinds)
    "thrust_max": "(B, N)",  # nominal thrust limit, N
    "torque_max": "(B, N, 3)",  # nominal torque limits, N m (body axes)
    "rate_max": "(3,)",  # body-rate limits of the ctbr map, rad/s
    "channel_max": "(B, N, 4)",  # rotor-channel maxima of the rotor map, rad^2/s^2
    "residual": "(B, N, 4)",  # scratch: the scaled action of the residual and velocity kinds
    "applied": "(B, N, 4)",  # scratch: the applied action, action units
    "command": "(B, N, 4)",  # scratch: the setpoint
    "safety_param": "scalar",  # the safety layer's h_ref (wrench rule) or tau (velocity rule)
    "collision_distance": "scalar",  # m
    "sensing_range": "scalar",  # m
    "intervened": "(B, N)",  # out: the safety layer's intervention flag, mean over the samples
    "amount": "(B, N)",  # out: its intervention amount, mean over the samples
    "sample_intervened": "(B, N)",  # scratch of one sample; B = 0: the safety layer is off
    "sample_amount": "(B, N)",  # scratch of one sample
}  # fmt: skip
"""Fields of :class:`ActionState`, in order, with their shapes."""


@structref.register
class ActionStateType(FieldStructRef):
    """Numba type of :class:`ActionState`."""


class ActionState(StateProxy):
    """:data:`ACTION_FIELDS` in one compiled object (:func:`create`)."""


structref.define_proxy(ActionState, ActionStateType, list(ACTION_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return ActionState(*args)


LAYOUT = Layout(ACTION_FIELDS, read_only=("thrust_max", "torque_max", "rate_max", "channel_max"), pack=_pack)


@nb.njit(cache=True, inline="always")
def safety_on(s):
    """Whether the safety layer of ``s`` (an :class:`ActionState`) acts."""
    return s.sample_intervened.shape[0] > 0


def create(num_swarms: int, n: int, action_dim: int, kind: int, samples: int, control_dt: float, scale: float,
           limits: tuple, safety: tuple | None, intervened: np.ndarray, amount: np.ndarray) -> ActionState:
    """The action state of ``num_swarms`` swarms of ``n`` agents.

    ``limits``: ``(thrust_max (B, N), torque_max (B, N, 3), rate_max (3,), channel_max (B, N, 4))``
    (referenced). ``safety``: ``(param, collision distance, sensing range)`` of an enabled
    safety layer, or None. ``intervened``, ``amount``: ``(B, N)`` the layer's outputs (the
    core's; zeroed by every step).
    """
    b, z = num_swarms, np.zeros
    thrust_max, torque_max, rate_max, channel_max = limits
    param, d_c, r_c = (0.0, 0.0, 0.0) if safety is None else (float(v) for v in safety)
    rows = 0 if safety is None else b
    return LAYOUT.pack({
        "clipped": z((b, n, action_dim)), "kind": int(kind), "samples": int(samples), "control_dt": float(control_dt),
        "scale": float(scale), "thrust_max": thrust_max, "torque_max": torque_max, "rate_max": rate_max,
        "channel_max": channel_max, "residual": z((b, n, 4)), "applied": z((b, n, 4)), "command": z((b, n, 4)),
        "safety_param": param, "collision_distance": d_c, "sensing_range": r_c, "intervened": intervened,
        "amount": amount, "sample_intervened": z((rows, n)), "sample_amount": z((rows, n)),
    })
