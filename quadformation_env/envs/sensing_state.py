"""The sensing state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`SensingState` holds :func:`envs.sensors.observe`'s random stream, noise and neighbour
slots, the observation buffer, and :func:`envs.sensors.degrade`'s delay ring and dropout
(zero-length ring when sensing is ideal: :func:`degrades`). ``B`` swarms of ``N`` vehicles,
``K`` neighbour slots, ``D`` observation columns, ``L`` delay steps, ``W`` measured columns.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .. import obs_layout as ol
from .._structs import FieldStructRef, Layout, StateProxy
from .sensors import MEASURED_END

SENSING_FIELDS = {
    "keys": "(B,)",  # uint64 the swarms' random keys (drawn at reset)
    "counters": "(B,)",  # uint64 counters of the sensor noise's random stream
    "noise": "(5,)",  # noise standard deviations: position, velocity, attitude, rate, target
    "slot_neighbour": "(N, K)",  # int64 neighbour of each slot (-1: empty)
    "slot_distance": "(N, K)",  # desired distance to it, m
    "leader": "scalar",  # index of the vehicle that sees the target
    "obs": "(B, N, D)",  # float32 out: the observations
    "ring": "(B, L, N, W)",  # float32 the last L measurements (delay); B = 0: ideal sensing
    "ring_pos": "(B,)",  # int64 the ring's write position
    "dropout": "scalar",  # probability that a measurement is lost
    "slots": "scalar",  # K
    "rows_all": "(B,)",  # bool all True: degrade every swarm
    "rows_none": "(B,)",  # bool all False: fill no swarm's ring
}  # fmt: skip
"""Fields of :class:`SensingState`, in order, with their shapes."""


@structref.register
class SensingStateType(FieldStructRef):
    """Numba type of :class:`SensingState`."""


class SensingState(StateProxy):
    """:data:`SENSING_FIELDS` in one compiled object (:func:`create`)."""


structref.define_proxy(SensingState, SensingStateType, list(SENSING_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return SensingState(*args)


LAYOUT = Layout(SENSING_FIELDS, read_only=("noise", "slot_neighbour", "slot_distance", "rows_all", "rows_none"),
                pack=_pack)


@nb.njit(cache=True, inline="always")
def degrades(s):
    """Whether ``s`` (a :class:`SensingState`) delays or drops measurements."""
    return s.ring.shape[0] > 0


def create(num_swarms: int, n: int, scenario, obs_dim: int, slot_neighbour: np.ndarray,
           slot_distance: np.ndarray) -> SensingState:
    """The sensing of ``scenario`` for ``num_swarms`` swarms of ``n`` vehicles with ``obs_dim``
    observation columns and the core's neighbour slots ``(N, K)`` (referenced)."""
    b, k = num_swarms, slot_neighbour.shape[1]
    sn, se = scenario.sensor_noise, scenario.sensing
    if se.is_off:
        ring, ring_pos = np.zeros((0, 0, 0, 1), dtype=np.float32), np.zeros(0, dtype=np.int64)
    else:
        ring = np.zeros((b, se.delay_steps, n, MEASURED_END + ol.SLOT_SIZE * k), dtype=np.float32)
        ring_pos = np.zeros(b, dtype=np.int64)
    return LAYOUT.pack({
        "keys": np.zeros(b, dtype=np.uint64), "counters": np.zeros(b, dtype=np.uint64),
        "noise": np.array([sn.pos, sn.vel, sn.att, sn.rate, sn.target], dtype=np.float64),
        "slot_neighbour": slot_neighbour, "slot_distance": slot_distance, "leader": int(scenario.leader),
        "obs": np.zeros((b, n, obs_dim), dtype=np.float32), "ring": ring, "ring_pos": ring_pos,
        "dropout": float(se.dropout), "slots": int(k), "rows_all": np.ones(b, dtype=bool),
        "rows_none": np.zeros(b, dtype=bool),
    })
