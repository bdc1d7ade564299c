"""The plant's state structure of the env's compiled step (:func:`envs.fused.advance`).

:class:`PlantState` holds what the RK4 physics (:func:`dynamics.integrate`,
:func:`dynamics.integrate_actuated`) and the constraint signals read and write: the vehicle
states and clocks, the simulated vehicles' parameters (``FormationSim.plant``), the
formation's geometry and the integrator's constraint outputs. ``B`` swarms of ``N`` vehicles,
``E`` formation edges.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.experimental import structref

from .._structs import FieldStructRef, Layout, StateProxy
from .rigid_body import STATE_SIZE

PLANT_FIELDS = {
    "x": "(B, N, 13)",  # vehicle states: position (m, W), velocity (m/s, W), quaternion body->world, rates (rad/s, B)
    "t": "(B,)",  # clock, s
    "mass": "(B, N)",  # simulated masses, kg (FormationSim.plant)
    "inertia": "(B, N, 3, 3)",  # simulated inertia, kg m^2 (body axes)
    "inertia_inv": "(B, N, 3, 3)",  # its inverse
    "sim_dt": "scalar",  # RK4 step, s
    "substeps": "scalar",  # RK4 steps per control sample
    "edges": "(E, 2)",  # int64 formation edges (i < j)
    "edge_lengths": "(E,)",  # desired edge lengths d_ij, m
    "funnel": "(5,)",  # funnel parameters (scenarios.Funnel.as_array)
    "limits": "(2,)",  # speed limit (m/s) and body-rate limit (rad/s)
    "min_pair": "(B, N)",  # out: smallest distance to another vehicle over the sample, m
    "max_edge": "(B, E)",  # out: largest edge-length error over the sample, m
    "funnel_margin": "(B, E)",  # out: smallest funnel margin over the sample
    "min_b3z": "(B, N)",  # out: smallest b3 . e3 (cosine of the tilt) over the sample
    "status": "(B,)",  # int64 out: the integrator's constraint status (0: fine)
}  # fmt: skip
"""Fields of :class:`PlantState`, in order, with their shapes."""


@structref.register
class PlantStateType(FieldStructRef):
    """Numba type of :class:`PlantState`."""


class PlantState(StateProxy):
    """:data:`PLANT_FIELDS` in one compiled object (:func:`create`)."""


structref.define_proxy(PlantState, PlantStateType, list(PLANT_FIELDS))


@nb.njit(cache=True)
def _pack(args):
    return PlantState(*args)


LAYOUT = Layout(PLANT_FIELDS, read_only=("mass", "inertia", "inertia_inv", "edges", "edge_lengths", "funnel",
                                         "limits"), pack=_pack)


def create(num_swarms: int, n: int, scenario, plant: dict, edges: np.ndarray, edge_lengths: np.ndarray,
           funnel: np.ndarray, limits: np.ndarray) -> PlantState:
    """The plant of ``num_swarms`` swarms of ``n`` vehicles of ``scenario``, all states zero.

    ``plant`` is ``FormationSim.plant`` (``mass``, ``inertia``, ``inertia_inv``, each with
    leading ``(B, N)``); ``edges ... limits`` the formation's geometry and the constraint
    limits; the structure keeps references to them (never copies).
    """
    b, ne = num_swarms, len(edges)
    return LAYOUT.pack({
        "x": np.zeros((b, n, STATE_SIZE)), "t": np.zeros(b), "mass": plant["mass"], "inertia": plant["inertia"],
        "inertia_inv": plant["inertia_inv"], "sim_dt": float(scenario.sim_dt), "substeps": int(scenario.substeps),
        "edges": edges, "edge_lengths": edge_lengths, "funnel": funnel, "limits": limits,
        "min_pair": np.zeros((b, n)), "max_edge": np.zeros((b, ne)), "funnel_margin": np.zeros((b, ne)),
        "min_b3z": np.zeros((b, n)), "status": np.zeros(b, dtype=np.int64),
    })
