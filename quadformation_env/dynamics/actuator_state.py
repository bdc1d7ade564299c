"""The actuators' state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`ActuatorState` holds :func:`dynamics.integrate_actuated`'s actuator, latency, rate
loop and air arguments (:mod:`dynamics.actuators`, :mod:`dynamics.wind`), built from the
scenario by :func:`create` when :func:`needed`. With every realism option that acts on the
plant off, :func:`empty` builds it with zero-length arrays and the step runs the
ideal-actuator :func:`dynamics.integrate` instead (:func:`is_on`). ``B`` swarms of ``N``
vehicles, ``L`` latency steps; a channel is a rotor's squared speed (motor models) or a
wrench component.

The simulated vehicles' actuator and air parameters (:func:`plant_parameters`: mixer, lag,
drag) are the ``FormationSim.plant`` entries that a ``Randomization`` rewrites at reset; the
structure's ``mixer`` and ``drag_coeff`` are those arrays and its ``lag_decay`` is
:func:`lag_decay` of the lags.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy
from .actuators import MODE_ROTOR, MODE_WRENCH
from .rotations import GRAVITY
from .wind import AIR_DENSITY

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


def needed(scenario, actuator_mode: int) -> bool:
    """Whether ``scenario`` with the command ``actuator_mode`` (``dynamics.actuators.MODE_*``,
    the action mode's actuator stage) needs the actuator/air kernel: any realism option that
    acts on the plant is on (motor models, actuator lag or its randomisation, latency, a
    command other than the wrench, wind, drag)."""
    rnd = scenario.randomization
    return bool(
        scenario.motors or any(v.lag > 0 for v in scenario.vehicles) or (rnd is not None and rnd.lag is not None)
        or scenario.actuation.latency_steps > 0 or actuator_mode != MODE_WRENCH
        or scenario.wind is not None
        or any(v.drag_area > 0 for v in scenario.vehicles)
    )


def _bcast(a, num_swarms: int) -> np.ndarray:
    """``a`` repeated over a leading swarm axis, as a fresh C-contiguous float64 array."""
    a = np.asarray(a, dtype=np.float64)
    return np.ascontiguousarray(np.broadcast_to(a, (num_swarms,) + a.shape)).copy()


def _channels(scenario, nominal: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The vehicles' nominal ``(allocation, mixer, channel_min, channel_max)``, ``(N, ...)``:
    the rotors' (motor models) or the identity and the wrench limits (ideal actuators)."""
    vs, n = scenario.vehicles, scenario.n
    if scenario.motors:
        alloc = np.stack([v.motor.allocation() for v in vs])
        mix = np.stack([v.motor.mixer() for v in vs])
        c_lo = np.stack([np.full(4, v.motor.omega_min**2) for v in vs])
        c_hi = np.stack([np.full(4, v.motor.omega_max**2) for v in vs])
    else:
        alloc = mix = np.broadcast_to(np.eye(4), (n, 4, 4))
        c_hi = np.concatenate([nominal["f_max"][0][:, None], nominal["tau_max"][0]], -1)
        c_lo = np.concatenate([np.zeros((n, 1)), -nominal["tau_max"][0]], -1)
    return alloc, mix, c_lo, c_hi


def plant_parameters(num_swarms: int, scenario, nominal: dict) -> dict:
    """The nominal actuator and air parameters of the simulated vehicles, ``(B, N, ...)`` fresh
    arrays: ``mix`` the channel -> wrench mixers ``(B, N, 4, 4)``, ``lag`` the actuator lags
    ``(B, N)`` (s), ``drag_k`` ``0.5 rho C_d A`` ``(B, N)`` (kg/m; ``rho`` the wind's air
    density, else :data:`dynamics.wind.AIR_DENSITY`). ``nominal``: the vehicles' declared
    parameters (``f_max``, ``tau_max`` with leading ``(B, N)``; row 0 is read)."""
    vs, b = scenario.vehicles, num_swarms
    mix = _channels(scenario, nominal)[1]
    rho = scenario.wind.air_density if scenario.wind is not None else AIR_DENSITY
    drag = np.array([v.drag_area for v in vs], dtype=np.float64)
    return {"mix": _bcast(mix, b), "lag": _bcast(np.array([v.lag for v in vs], dtype=np.float64), b),
            "drag_k": _bcast(0.5 * rho * drag, b)}


def lag_decay(lag: np.ndarray, sim_dt: float) -> np.ndarray:
    """``exp(-sim_dt / (2 lag))`` of the lags ``lag`` (s), 0 where ``lag`` is 0 (no lag)."""
    with np.errstate(divide="ignore", over="ignore"):
        return np.where(lag > 0, np.exp(-0.5 * sim_dt / np.where(lag > 0, lag, 1.0)), 0.0)


def hover_point(scenario, nominal: dict, actuator_mode: int) -> tuple[np.ndarray, np.ndarray]:
    """The nominal vehicles' hover (thrust ``m g``, no torque): ``(channels, command)``, each
    ``(N, 4)``. ``channels``: the actuator states, the hover wrench allocated to the rotors
    (motor models) and clipped to the channel bounds; ``command``: what the latency ring holds
    before t = 0, the channels when the command is rotor channels (``MODE_ROTOR``), else the
    wrench. ``nominal``: ``mass``, ``f_max``, ``tau_max`` with leading ``(B, N)`` (row 0)."""
    alloc, _, c_lo, c_hi = _channels(scenario, nominal)
    hover_w = np.zeros((scenario.n, 4))
    hover_w[:, 0] = nominal["mass"][0] * GRAVITY
    hover_c = np.einsum("nij,nj->ni", alloc, hover_w) if scenario.motors else hover_w
    hover_c = np.clip(hover_c, c_lo, c_hi)
    return hover_c, hover_c if actuator_mode == MODE_ROTOR else hover_w


def create(num_swarms: int, n: int, scenario, nominal: dict, plant: dict, actuator_mode: int) -> ActuatorState:
    """The actuators of ``num_swarms`` swarms of the ``n`` vehicles of ``scenario``, at the
    nominal hover (:func:`hover_point`: channel states and latency ring), no air velocity or
    external force (``FormationSim.reset`` draws the wind).

    ``nominal``: the declared parameters (``FormationSim.params``: ``mass``, ``inertia``,
    ``f_max``, ``tau_max``, leading ``(B, N)``; the rate loop's inertia is ``inertia``,
    referenced). ``plant``: :func:`plant_parameters` (``mix``, ``lag``, ``drag_k``; the mixer
    and the drag coefficients are referenced, the lags give ``lag_decay``). ``actuator_mode``:
    what the command is (``dynamics.actuators.MODE_*``).
    """
    b, sc = num_swarms, scenario
    alloc, _, c_lo, c_hi = _channels(sc, nominal)
    hover_c, hover_u = hover_point(sc, nominal, actuator_mode)
    ring = np.zeros((b, n, sc.actuation.latency_steps, 4))
    ring[:] = hover_u[None, :, None, :]
    return LAYOUT.pack({
        "mode": int(actuator_mode), "motors": bool(sc.motors), "allocation": _bcast(alloc, b),
        "mixer": plant["mix"], "channel_min": _bcast(c_lo, b), "channel_max": _bcast(c_hi, b),
        "lag_decay": lag_decay(plant["lag"], sc.sim_dt), "channels": _bcast(hover_c, b), "latency_ring": ring,
        "latency_pos": np.zeros(b, dtype=np.int64),
        "rate_gains": np.array(sc.actuation.rate_loop.kp, dtype=np.float64), "nominal_inertia": nominal["inertia"],
        "drag_coeff": plant["drag_k"], "air_velocity": np.zeros((b, n, 3)), "external_force": np.zeros((b, n, 3)),
        "produced": np.zeros((b, n, 4)),
    })


def empty() -> ActuatorState:
    """The actuator structure of a plant with ideal actuators and no air model: zero-length arrays."""
    z = np.zeros
    return LAYOUT.pack({
        "mode": 0, "motors": False, "allocation": z((0, 0, 4, 4)), "mixer": z((0, 0, 4, 4)),
        "channel_min": z((0, 0, 4)), "channel_max": z((0, 0, 4)), "lag_decay": z((0, 0)), "channels": z((0, 0, 4)),
        "latency_ring": z((0, 0, 0, 4)), "latency_pos": z(0, dtype=np.int64), "rate_gains": z(3),
        "nominal_inertia": z((0, 0, 3, 3)), "drag_coeff": z((0, 0)),
        "air_velocity": z((0, 0, 3)), "external_force": z((0, 0, 3)), "produced": z((0, 0, 4)),
    })
