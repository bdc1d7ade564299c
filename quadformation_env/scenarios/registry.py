"""The scenario registry: a plain dict of name -> factory, and keyword overrides.

=====================  ==  ========================================================  =======
name                   N   what                                                      leader
=====================  ==  ========================================================  =======
``paper``              3   the paper's Section 6 exactly as ``controller.md`` §8       2
                           reads it: 1 m triangle, corrected initial conditions,
                           eq. (69) target, the paper's wind, sensor noise, funnel
``tetrahedron``        4   regular tetrahedron K4 (1 m), p4 = [0, 5, 8]                3
``k5``                 5   square pyramid with both base diagonals (K5)                4
``pyramid_ambiguous``  5   the minimally rigid 9-edge pyramid whose ambiguous          4
                           realisation lets non-neighbours 1 and 3 collide
                           (``controller.md`` §3; a known failure case, warns)
``octahedron``         6   regular octahedron (1 m edges, 1.41 m diagonals as edges)   5
=====================  ==  ========================================================  =======
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable


from ..dynamics.disturbances import NO_DISTURBANCE, paper_wind
from ..dynamics.vehicle import PAPER_VEHICLE
from ..formation import shapes
from .base import InitialState, Scenario, SensorNoise

# controller.md §8: p3(0) has the sign of y flipped (the paper prints p3 = p2, a collision at
# t = 0); p4 and p5 extend the list for n = 4, 5; p6 is ours, for the octahedron.
PAPER_POSITIONS = (
    (-5.0, -2.0, 0.0),
    (10.0, 3.0, 4.0),
    (10.0, -3.0, 4.0),
    (0.0, 5.0, 8.0),
    (-4.0, 6.0, 1.0),
    (4.0, -6.0, 6.0),
)


def paper_euler(n: int) -> tuple[tuple[float, float, float], ...]:
    """The paper's initial ZYX angles ``Theta_i(0) = [4, -2, 1] pi / (3 i)``, i = 1..n (rad)."""
    return tuple(tuple(float(c) * math.pi / (3 * i) for c in (4.0, -2.0, 1.0)) for i in range(1, n + 1))


def _paper_family(name: str, graph, duration: float = 60.0) -> Scenario:
    n = graph.n
    return Scenario(
        name=name,
        vehicles=(PAPER_VEHICLE,) * n,
        graph=graph,
        leader=n - 1,
        initial=InitialState(positions=PAPER_POSITIONS[:n], euler=paper_euler(n), overturn_clip_deg=80.0),
        disturbance=paper_wind(),
        sensor_noise=SensorNoise(),
        duration=duration,
    )


def paper() -> Scenario:
    """The paper's Section 6 scenario (``controller.md`` §8, §12.1)."""
    return _paper_family("paper", shapes.triangle(1.0))


def tetrahedron() -> Scenario:
    """Four paper vehicles in a regular tetrahedron (K4, 1 m edges)."""
    return _paper_family("tetrahedron", shapes.tetrahedron(1.0))


def k5() -> Scenario:
    """Five paper vehicles, square pyramid with both base diagonals (K5), apex leader."""
    return _paper_family("k5", shapes.square_pyramid_k5(1.0))


def pyramid_ambiguous() -> Scenario:
    """The 9-edge minimally rigid pyramid: a documented failure case (``controller.md`` §3).

    Constructing it warns (``UncoveredPairWarning``): vehicles 1 and 3 are not neighbours.
    """
    return _paper_family("pyramid_ambiguous", shapes.square_pyramid_one_diagonal(1.0))


def octahedron() -> Scenario:
    """Six paper vehicles in a regular octahedron."""
    return _paper_family("octahedron", shapes.octahedron(1.0))


SCENARIOS: dict[str, Callable[[], Scenario]] = {
    "paper": paper,
    "tetrahedron": tetrahedron,
    "k5": k5,
    "pyramid_ambiguous": pyramid_ambiguous,
    "octahedron": octahedron,
}
"""Registry of named scenarios: name -> zero-argument factory."""


def make_scenario(scenario: str | Scenario = "paper", **overrides) -> Scenario:
    """A scenario by name (or as given), with fields overridden by keyword.

    ``sensor_noise=None`` (or ``False``) turns noise off and ``disturbance=None`` turns the
    disturbance off; any other value must be of the field's type. The result is validated
    again.

    Raises:
        KeyError: Unknown scenario name (the message lists the registered ones).
        TypeError: An override that is not a field of :class:`Scenario` (named).
    """
    if isinstance(scenario, str):
        if scenario not in SCENARIOS:
            raise KeyError(f"unknown scenario {scenario!r}; registered: {sorted(SCENARIOS)}")
        base = SCENARIOS[scenario]()
    elif isinstance(scenario, Scenario):
        base = scenario
    else:
        raise TypeError(f"scenario must be a registered name or a Scenario, got {type(scenario).__name__}")
    if not overrides:
        return base
    fields = {f.name for f in dataclasses.fields(Scenario)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(
            f"unknown keyword argument(s) {unknown} for scenario {base.name!r}; "
            f"Scenario fields are {sorted(fields)}"
        )
    if "sensor_noise" in overrides and overrides["sensor_noise"] in (None, False):
        overrides["sensor_noise"] = SensorNoise.off()
    if "disturbance" in overrides and overrides["disturbance"] in (None, False):
        overrides["disturbance"] = NO_DISTURBANCE
    for key in ("vehicles",):
        if key in overrides:
            overrides[key] = tuple(overrides[key])
    return dataclasses.replace(base, **overrides)


def all_scenario_names() -> list[str]:
    """Registered names, sorted."""
    return sorted(SCENARIOS)


__all__ = ["PAPER_POSITIONS", "SCENARIOS", "all_scenario_names", "make_scenario", "paper_euler"]
