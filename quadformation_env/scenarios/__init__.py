"""Layer 3: scenarios as frozen, validated dataclasses, and a registry of named ones."""

from .base import (
    CONSTRAINT_NAMES,
    Constraints,
    Funnel,
    InitialState,
    RewardWeights,
    Scenario,
    SensorNoise,
    clip_tilt,
)
from .registry import PAPER_POSITIONS, SCENARIOS, all_scenario_names, make_scenario, paper_euler
from .targets import TARGET_KINDS, Target

__all__ = [
    "CONSTRAINT_NAMES",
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
]
