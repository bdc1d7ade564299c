"""quadformation_env: quadrotor swarm formation flight with a barrier-Lyapunov expert.

>>> import quadformation_env
>>> env = quadformation_env.parallel_env()          # PettingZoo ParallelEnv, the paper's scenario
>>> obs, infos = env.reset(seed=0)
"""

from . import obs_layout
from .control.gains import ExpertGains
from .control.policy import ExpertPolicy
from .envs import FormationParallelEnv, FormationSim, FormationVectorEnv, env, parallel_env, vector_env
from .scenarios import SCENARIOS, Scenario, make_scenario

__version__ = "0.1.0"

__all__ = [
    "SCENARIOS",
    "ExpertGains",
    "ExpertPolicy",
    "FormationParallelEnv",
    "FormationSim",
    "FormationVectorEnv",
    "Scenario",
    "env",
    "make_scenario",
    "obs_layout",
    "parallel_env",
    "vector_env",
    "__version__",
]
