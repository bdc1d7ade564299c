"""``ExpertPolicy``: the paper's controller as a policy in the env's own action space.

>>> env = quadformation_env.parallel_env()
>>> obs, _ = env.reset(seed=0)
>>> expert = quadformation_env.ExpertPolicy(env)
>>> while env.agents:
...     obs, rew, term, trunc, infos = env.step(expert(obs))

The policy reads only the observations (agent ``i``'s command depends on agent ``i``'s row
and the controller's own states) and returns float32 actions in ``Box(-1, 1, (4,))``, so
its commands pass through the env's clipping, saturation and constraint checks like any
agent's. It is a sampled-data controller running at the env's agent step; ``docs/controller.md``
§9 needs at least 200 Hz (at 25 Hz the loop overturns), so an env whose agent step is
coarser than :data:`MAX_EXPERT_DT` is refused.

In residual action modes the env already hosts the expert; there the policy returns the zero
residual, so ``ExpertPolicy`` is the expert in every mode.
"""

from __future__ import annotations

import numpy as np

from .. import obs_layout as ol
from .._arrays import kernel_array
from .hosted import BatchedExpert, funnel_violation, scenario_gains, similarity_scale

MAX_EXPERT_DT = 0.005
"""Coarsest agent step (s) at which the expert may act in wrench mode: 200 Hz (``docs/controller.md`` §9)."""


def core_of(env):
    """The batched ``FormationSim`` behind a ParallelEnv, AEC env or VectorEnv."""
    for cand in (env, getattr(env, "unwrapped", None), getattr(getattr(env, "unwrapped", None), "env", None)):
        core = getattr(cand, "core", None)
        if core is not None:
            return core
    raise TypeError(f"ExpertPolicy needs a quadformation_env env, got {type(env).__name__}")


def checked_observations(obs, core) -> np.ndarray:
    """``obs`` as ``(B, N, D)`` float32 or float64 observations of ``core``'s env, C-contiguous.

    Raises:
        ValueError: Another shape (the env's ``(B, N, D)``), dtype or not a numpy array.
    """
    return kernel_array(obs, "observations", (core.num_swarms, core.n, core.obs_dim), (np.float32, np.float64))


class SwarmPolicy:
    """Shared call convention of the analytic policies: a ParallelEnv's dict of observations
    (returns a dict of actions) or a VectorEnv's ``(B, N, D)`` array (returns ``(B, N, A)``).

    Subclasses set ``self.agents`` and implement ``act(obs (B, N, D)) -> (B, N, A)``.
    """

    agents: list[str]

    def __call__(self, observations):
        if isinstance(observations, dict):
            act = self.act(np.array([observations[a] for a in self.agents])[None])[0]
            return {a: act[i] for i, a in enumerate(self.agents)}
        return self.act(np.asarray(observations))

    def act(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError


class ExpertPolicy(SwarmPolicy):
    """The barrier-backstepping expert of ``docs/controller.md`` acting through the env's actions.

    Args:
        env: A ``parallel_env()`` (dict observations) or ``vector_env()`` (arrays
            ``(B, N, D)``).
        gains: :class:`~quadformation_env.control.ExpertGains` (default: the scenario's
            recommended overrides ``Scenario.expert_gains`` on ``docs/controller.md`` §8's values).

    The expert is given the nominal vehicle parameters (``core.params``), never the
    randomised plant's.

    Raises:
        ValueError: The env is in a mode other than ``wrench`` and the residual modes
            (``ctbr``, ``rotor``: the expert commands torques; ``velocity``: the action replaces
            the expert's velocity profile), the env's agent step is
            coarser than :data:`MAX_EXPERT_DT` in wrench mode, or (at the first call of an
            episode) an edge starts outside the funnel, where the expert's barrier is undefined.
    """

    def __init__(self, env, gains=None) -> None:
        core = core_of(env)
        self.core = core
        self.agents = [f"quad_{i}" for i in range(core.n)]
        self.mode = core.action_mode
        if not (self.mode == "wrench" or core.mode.residual):
            raise ValueError(
                f"ExpertPolicy acts through the wrench action or as the zero residual; this env's action_mode is "
                f"{self.mode!r}. Use action_mode='wrench' (the motor model, lag and latency still apply to its "
                "wrench) or a residual mode ('residual', 'residual_velocity'), where the env hosts the expert"
            )
        if self.mode == "wrench" and core.agent_dt > MAX_EXPERT_DT * (1 + 1e-9):
            raise ValueError(
                f"ExpertPolicy needs an agent step of at most {MAX_EXPERT_DT * 1e3:g} ms in wrench mode "
                f"(the expert is a sampled-data controller for >= 200 Hz, docs/controller.md §9: at 25 Hz the "
                f"loop overturns); this env steps every {core.agent_dt * 1e3:g} ms. Use agent_dt <= "
                f"{MAX_EXPERT_DT} or action_mode='residual', where the env runs the expert at its own rate"
            )
        p = core.params  # nominal: never the randomised plant's
        gains = scenario_gains(core.scenario) if gains is None else gains
        self.expert = BatchedExpert(core.num_swarms, core.n, core.max_degree, p, (p["f_max"], p["tau_max"]),
                                    core.funnel, core.agent_dt, gains, similarity_scale(core.scenario, p))

    def reset(self) -> None:
        """Forget the controller's internal states (done automatically at t = 0)."""
        self.expert.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Batched form: ``(B, N, D)`` observations -> ``(B, N, 4)`` float32 actions."""
        obs = checked_observations(obs, self.core)
        clock = obs[:, 0, ol.TIME]
        if np.count_nonzero(clock) != clock.size:  # some swarm at t = 0: a new episode
            fresh = clock == 0.0
            self.check_funnel(obs[fresh])
            self.expert.reset(fresh)
        if self.mode != "wrench":
            return np.zeros(obs.shape[:2] + (self.core.action_dim,), dtype=np.float32)
        return self.expert(obs).astype(np.float32)

    @property
    def flags(self) -> np.ndarray:
        """``(B, N)`` bitmask of the last call (``control.expert.FLAG_*``)."""
        return self.expert.flags

    @property
    def diagnostics(self) -> np.ndarray:
        """``(B, N, NDIAG)`` diagnostics of the last call (``control.expert.D_*``)."""
        return self.expert.diag

    def check_funnel(self, obs: np.ndarray) -> None:
        """Refuse a start outside the funnel ``L(0) < l_ij(0) < U(0)`` (``docs/controller.md`` §4)."""
        core = self.core
        for row in obs:
            for i in range(core.n):
                lo, up = float(row[i, ol.FUNNEL_L]), float(row[i, ol.FUNNEL_U])
                for s in range(core.max_degree):
                    base = ol.slot_start(s)
                    if row[i, base + ol.SLOT_MASK] == 0:
                        continue
                    d = float(row[i, base + ol.SLOT_DIST])
                    dist = float(np.linalg.norm(row[i, base + 2 : base + 5]))
                    why = funnel_violation(i, int(core.slot_nbr[i, s]), dist, d, lo, up)
                    if why is not None:
                        raise ValueError(why)
