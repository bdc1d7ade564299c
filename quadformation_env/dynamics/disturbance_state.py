"""The wind and disturbance state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`DisturbanceState` holds the external disturbance's clock and values at the RK4 stage
times of every control sample, either as a table the step's Python side fills (a disturbance
of any kind: ``Disturbance.__call__``) or as the sinusoids the kernel evaluates itself
(``Disturbance.sinusoids``: then the table is empty), and the wind gusts
(:func:`dynamics.wind.advance_gusts`; zero-length arrays when the wind has no gusts).
``B`` swarms of ``N`` vehicles, ``M`` control samples an agent step, ``T = 2 substeps + 1``
RK4 stage times a sample, ``F`` sinusoid frequencies.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy

DISTURBANCE_FIELDS = {
    "phase": "(B,)",  # the disturbance clock's offset from the swarm's clock, s
    "stage_offsets": "(T,)",  # the RK4 stage times after a sample's start, s
    "stage_times": "(B, M, T)",  # scratch: the disturbance clock at the stages of every sample, s
    "table": "(B, M, T, N, 6)",  # force (N, W) and torque (N m, B) at those times; M = 0: sinusoids
    "bias": "(6,)",  # sinusoids: constant part
    "frequencies": "(F,)",  # sinusoids: angular frequencies, rad/s
    "cos": "(F, 6)",  # sinusoids: cosine amplitudes
    "sin": "(F, 6)",  # sinusoids: sine amplitudes
    "gust": "(B, N, 3)",  # gust velocity, m/s (W); B = 0: no gusts
    "wind_mean": "(B, N, 3)",  # mean wind velocity, m/s (W)
    "air_velocity": "(B, N, 3)",  # out: wind_mean + gust, m/s (the actuators' air_velocity)
    "gust_counters": "(B,)",  # uint64 counters of the gusts' random stream
    "gust_decay": "scalar",  # exp(-control_dt / tau) of the gusts' Ornstein-Uhlenbeck process
    "gust_spread": "(3,)",  # sigma sqrt(1 - gust_decay^2) per axis, m/s
    "gust_shared": "scalar",  # bool: one gust for the whole swarm
}  # fmt: skip
"""Fields of :class:`DisturbanceState`, in order, with their shapes."""


@structref.register
class DisturbanceStateType(FieldStructRef):
    """Numba type of :class:`DisturbanceState`."""


class DisturbanceState(StateProxy):
    """:data:`DISTURBANCE_FIELDS` in one compiled object (:func:`create`)."""


structref.define_proxy(DisturbanceState, DisturbanceStateType, list(DISTURBANCE_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return DisturbanceState(*args)


LAYOUT = Layout(DISTURBANCE_FIELDS, read_only=("stage_offsets", "bias", "frequencies", "cos", "sin", "gust_spread"),
                pack=_pack)


@nb.njit(cache=True, inline="always")
def tabulated(s):
    """Whether the disturbance of ``s`` (a :class:`DisturbanceState`) comes as a table (else: sinusoids)."""
    return s.table.shape[1] > 0


@nb.njit(cache=True, inline="always")
def has_gusts(s):
    """Whether ``s`` (a :class:`DisturbanceState`) carries wind gusts."""
    return s.gust.shape[0] > 0


def create(num_swarms: int, n: int, samples: int, scenario, air_velocity: np.ndarray | None = None
           ) -> DisturbanceState:
    """The disturbance of ``scenario`` for ``num_swarms`` swarms of ``n`` vehicles and agent
    steps of ``samples`` control samples, phases zero (``FormationSim.reset`` draws them).

    With a wind that has gusts (``Wind.has_gusts``), the gusts' state: zero gusts, mean wind
    and counters (``FormationSim.reset`` draws the first two), the exact discretisation of the
    Ornstein-Uhlenbeck process over ``control_dt`` (``Wind.discretisation``), and
    ``air_velocity``: the actuators' ``(B, N, 3)`` array (``ActuatorState.air_velocity``,
    referenced, not copied), which :func:`dynamics.wind.advance_gusts` sets to mean + gust.
    Otherwise the gust fields are zero-length.
    """
    b, z = num_swarms, np.zeros
    stage_offsets = np.arange(2 * scenario.substeps + 1) * (0.5 * scenario.sim_dt)
    ts = len(stage_offsets)
    sinusoids = scenario.disturbance.sinusoids()
    if sinusoids is None:  # tabulated at the stage times by the step's Python side
        table = z((b, samples, ts, n, 6))
        bias, freqs, cos, sin = z(6), z(0), z((0, 6)), z((0, 6))
    else:  # evaluated by the kernel sample by sample in a scratch of its own: no table
        table = z((b, 0, ts, n, 6))
        bias, freqs, cos, sin = (np.ascontiguousarray(v, dtype=np.float64) for v in sinusoids)
    values = {"phase": np.zeros(b), "stage_offsets": stage_offsets, "stage_times": z((b, samples, ts)), "table": table,
              "bias": bias, "frequencies": freqs, "cos": cos, "sin": sin}
    wind = scenario.wind
    if wind is None or not wind.has_gusts:
        values.update(gust=z((0, 0, 3)), wind_mean=z((0, 0, 3)), air_velocity=z((0, 0, 3)),
                      gust_counters=z(0, dtype=np.uint64), gust_decay=0.0, gust_spread=z(3), gust_shared=False)
    else:
        if air_velocity is None or air_velocity.shape != (b, n, 3):
            raise ValueError(f"a wind with gusts needs the actuators' ({b}, {n}, 3) air_velocity array")
        decay, spread = wind.discretisation(scenario.control_dt)
        values.update(gust=z((b, n, 3)), wind_mean=z((b, n, 3)), air_velocity=air_velocity,
                      gust_counters=z(b, dtype=np.uint64), gust_decay=float(decay),
                      gust_spread=np.asarray(spread, dtype=np.float64), gust_shared=not wind.per_vehicle)
    return LAYOUT.pack(values)
