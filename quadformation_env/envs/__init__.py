"""Layer 5: the batched core and its PettingZoo / Gymnasium views."""

from ..dynamics.vehicle import action_to_wrench, wrench_to_action
from .core import (
    ACTION_MODES,
    DEFAULT_RESIDUAL_AGENT_DT,
    DEFAULT_RESIDUAL_SCALE,
    TERMINATION_REASONS,
    FormationSim,
    StepResult,
)
from .parallel import FormationParallelEnv, env, parallel_env
from .vector import FormationVectorEnv, vector_env

__all__ = [
    "ACTION_MODES",
    "DEFAULT_RESIDUAL_AGENT_DT",
    "DEFAULT_RESIDUAL_SCALE",
    "TERMINATION_REASONS",
    "FormationParallelEnv",
    "FormationSim",
    "FormationVectorEnv",
    "StepResult",
    "action_to_wrench",
    "env",
    "parallel_env",
    "vector_env",
    "wrench_to_action",
]
