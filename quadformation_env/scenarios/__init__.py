"""Layer 3: scenarios as frozen, validated dataclasses, and a registry of named ones."""

from .base import (
    CONSTRAINT_NAMES,
    Constraints,
    Funnel,
    InitialState,
    Randomization,
    RewardWeights,
    Scenario,
    Sensing,
    SensorNoise,
    clip_tilt,
)
from .registry import (
    CRAZYFLIE_SCALE,
    PAPER_POSITIONS,
    SCENARIOS,
    all_scenario_names,
    length_scaled_gains,
    make_scenario,
    paper_euler,
    paper_type_vehicle,
    rigid_swarm_scenario,
)
from .targets import TARGET_KINDS, Target

__all__ = [
    "CONSTRAINT_NAMES",
    "CRAZYFLIE_SCALE",
    "Randomization",
    "Sensing",
    "length_scaled_gains",
    "paper_type_vehicle",
    "PAPER_POSITIONS",
    "SCENARIOS",
    "TARGET_KINDS",
    "Constraints",
    "Funnel",
    "InitialState",
    "RewardWeights",
    "Scenario",
    "SensorNoise",
    "Target",
    "all_scenario_names",
    "clip_tilt",
    "make_scenario",
    "paper_euler",
    "rigid_swarm_scenario",
]
