"""quadformation_env: quadrotor swarm formation flight with a barrier-Lyapunov expert.

>>> import quadformation_env
>>> env = quadformation_env.parallel_env()          # PettingZoo ParallelEnv, the paper's scenario
>>> obs, infos = env.reset(seed=0)
"""

import os as _os

from . import _kernel_cache

_kernel_cache.refresh(_os.path.dirname(_os.path.abspath(__file__)))

from . import obs_layout  # noqa: E402
from .control.gains import ExpertGains  # noqa: E402
from .control.policy import ExpertPolicy  # noqa: E402
from .envs import (  # noqa: E402
    ACTION_MODES,
    FormationParallelEnv,
    FormationSim,
    FormationVectorEnv,
    env,
    parallel_env,
    vector_env,
)
from .scenarios import SCENARIOS, RewardWeights, Scenario, SensorNoise, make_scenario  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "ACTION_MODES",
    "SCENARIOS",
    "ExpertGains",
    "ExpertPolicy",
    "FormationParallelEnv",
    "FormationSim",
    "FormationVectorEnv",
    "RewardWeights",
    "Scenario",
    "SensorNoise",
    "env",
    "make_scenario",
    "obs_layout",
    "parallel_env",
    "vector_env",
    "__version__",
]
