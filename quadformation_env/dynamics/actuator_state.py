"""The actuators' state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`ActuatorState` holds :func:`dynamics.integrate_actuated`'s actuator, latency, rate
loop and air arguments (:mod:`dynamics.actuators`, :mod:`dynamics.wind`). With every realism
option that acts on the plant off, :func:`empty` builds it with zero-length arrays and the
step runs the ideal-actuator :func:`dynamics.integrate` instead (:func:`is_on`). ``B`` swarms of
``N`` vehicles, ``L`` latency steps; a channel is a rotor's squared speed (motor models) or a
wrench component.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy

ACTUATOR_FIELDS = {
    "mode": "scalar",  # int: what the command is (dynamics.actuators.MODE_*)
    "motors": "scalar",  # bool: rotor channels (motor models) rather than wrench channels
    "allocation": "(B, N, 4, 4)",  # nominal wrench -> channel allocation
    "mixer": "(B, N, 4, 4)",  # simulated channel -> wrench mixer
    "channel_min": "(B, N, 4)",  # channel lower bounds
    "channel_max": "(B, N, 4)",  # channel upper bounds
    "lag_decay": "(B, N)",  # exp(-sim_dt / (2 lag)) of the first-order actuator lag (0: no lag)
    "channels": "(B, N, 4)",  # actuator channel states
    "latency_ring": "(B, N, L, 4)",  # the commands of the last L samples (latency buffer)
    "latency_pos": "(B,)",  # int64 the ring's write position
    "rate_gains": "(3,)",  # onboard rate loop gains (ctbr), 1/s
    "nominal_inertia": "(B, N, 3, 3)",  # the rate loop's inertia, kg m^2 (nominal)
    "drag_coeff": "(B, N)",  # 0.5 rho C_d A, kg/m
    "air_velocity": "(B, N, 3)",  # wind velocity at the vehicles, m/s (W)
    "external_force": "(B, N, 3)",  # constant wind force, N (W)
    "produced": "(B, N, 4)",  # out: the wrench the actuators gave at the end of the sample, N and N m
}  # fmt: skip
"""Fields of :class:`ActuatorState`, in order, with their shapes."""


@structref.register
class ActuatorStateType(FieldStructRef):
    """Numba type of :class:`ActuatorState`."""


class ActuatorState(StateProxy):
    """:data:`ACTUATOR_FIELDS` in one compiled object (:func:`create`, :func:`empty`)."""


structref.define_proxy(ActuatorState, ActuatorStateType, list(ACTUATOR_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return ActuatorState(*args)


LAYOUT = Layout(ACTUATOR_FIELDS, read_only=("allocation", "mixer", "channel_min", "channel_max", "lag_decay",
                                            "rate_gains", "nominal_inertia", "drag_coeff"),
                pack=_pack)


@nb.njit(cache=True, inline="always")
def is_on(s):
    """Whether ``s`` (an :class:`ActuatorState`) is a real one, not :func:`empty`."""
    return s.channels.shape[0] > 0


def create(mode: int, motors: bool, arrays: dict) -> ActuatorState:
    """The actuators of the arrays ``arrays`` (every field but ``mode`` and ``motors``, each
    leading with ``(B, N)`` or as :data:`ACTUATOR_FIELDS` says; referenced, not copied)."""
    return LAYOUT.pack({"mode": int(mode), "motors": bool(motors), **arrays})


def empty() -> ActuatorState:
    """The actuator structure of a plant with ideal actuators and no air model: zero-length arrays."""
    z = np.zeros
    return create(0, False, {
        "allocation": z((0, 0, 4, 4)), "mixer": z((0, 0, 4, 4)), "channel_min": z((0, 0, 4)),
        "channel_max": z((0, 0, 4)), "lag_decay": z((0, 0)), "channels": z((0, 0, 4)),
        "latency_ring": z((0, 0, 0, 4)), "latency_pos": z(0, dtype=np.int64), "rate_gains": z(3),
        "nominal_inertia": z((0, 0, 3, 3)), "drag_coeff": z((0, 0)),
        "air_velocity": z((0, 0, 3)), "external_force": z((0, 0, 3)), "produced": z((0, 0, 4)),
    })
