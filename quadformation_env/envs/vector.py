"""Gymnasium ``VectorEnv`` over ``B`` swarms of the batched core.

One sub-env is one swarm: single observation ``Box(-inf, inf, (N, D), float32)`` (agent
rows in the ``obs_layout`` layout), single action ``Box(-1, 1, (N, A), float32)`` (``A = 4``;
3 in ``residual_velocity`` mode). The reward of a swarm is the mean of its agents' rewards; the per-agent rewards are in
``infos["agent_reward"]`` ``(B, N)``. ``infos`` is a dict of arrays with leading ``B``
(per-agent entries ``(B, N)``, as the ParallelEnv's ``infos[agent]`` keys).

Autoreset is Gymnasium's ``NEXT_STEP`` mode: a swarm that terminated or truncated at step
``t`` is reset by the call at ``t + 1``, which ignores its action and returns its first
observation with reward 0 and both flags False.

Seeding: ``reset(seed=s)`` seeds swarm ``b`` with ``s + b`` (or with ``seed[b]`` for a list),
so row ``b`` reproduces ``parallel_env().reset(seed=s + b)`` bitwise.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .._arrays import real_array
from .core import FormationSim
from .parallel import checked_seed


class FormationVectorEnv(VectorEnv):
    """``B`` independent swarms stepped together (see the module docstring).

    Args:
        num_envs: Number of swarms ``B``.
        scenario, **kwargs: As for :func:`quadformation_env.parallel_env`: the core's keywords
            (:class:`~quadformation_env.envs.FormationSim`) and ``Scenario`` overrides; among the
            core's, ``threads``: threads that step the swarms (default 1, the calling thread
            only; the results are bitwise the same for any value).
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario="paper", **kwargs) -> None:
        self.core = FormationSim.build(scenario, num_envs, **kwargs)
        sc = self.scenario = self.core.scenario
        self.num_envs = self.core.num_swarms
        n = sc.n
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (n, self.core.obs_dim), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (n, self.core.action_dim), np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = None
        self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        self._needs_reset = np.zeros(self.num_envs, dtype=bool)

    @property
    def agent_dt(self) -> float:
        return self.core.agent_dt

    @property
    def swarm_rngs(self) -> list[np.random.Generator]:
        """The swarms' generators, one per swarm (row ``b``'s resets draw from ``swarm_rngs[b]``;
        ``reset(seed=...)`` replaces them). The list itself, as ``FormationSim.reset`` takes it."""
        return self._rngs

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Reset every swarm (or those in ``options["reset_mask"]``, a ``(B,)`` bool array).

        The seeds and the mask are checked before anything changes (``ValueError``)."""
        seeds = None
        if seed is not None:
            if isinstance(seed, (list, tuple, np.ndarray)):
                seeds = [checked_seed(s) for s in seed]
            else:
                first = checked_seed(seed)
                seeds = [first + b for b in range(self.num_envs)]
            if len(seeds) != self.num_envs:
                raise ValueError(f"need {self.num_envs} seeds, got {len(seeds)}")
        mask = None
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (self.num_envs,) or mask.dtype != bool:
                raise ValueError(f"options['reset_mask'] must be a ({self.num_envs},) bool array (one flag per swarm), "
                                 f"got shape {mask.shape} dtype {mask.dtype}")
        for b, s in enumerate(seeds or ()):
            if s is not None:
                self._rngs[b] = seeding.np_random(s)[0]
        obs = self.core.reset(self._rngs, mask)
        self._needs_reset[:] = False if mask is None else self._needs_reset & ~mask
        return obs.copy(), {}

    def step(self, actions):
        resetting = self._needs_reset.copy()
        a = actions
        if resetting.any():
            a = real_array(actions, "actions").copy()
            if a.shape[:1] != (self.num_envs,):
                raise ValueError(f"actions must have shape {self.action_space.shape}, got {a.shape}")
            a[resetting] = 0.0  # ignored: these swarms are reset below
        res = self.core.step(a)
        reward = res.reward.mean(-1)
        terminated, truncated = res.terminated.copy(), res.truncated.copy()
        info = dict(res.info)
        info["agent_reward"] = res.reward
        if resetting.any():
            self.core.reset(self._rngs, resetting)
            reward[resetting] = 0.0
            terminated[resetting] = False
            truncated[resetting] = False
            for val in info.values():
                if val.dtype == object:
                    val[resetting] = ""
                else:
                    val[resetting] = 0
        self._needs_reset = terminated | truncated
        return res.obs.copy(), reward, terminated, truncated, info

    def state(self) -> np.ndarray:
        """Global states ``(B, 18 N + 7)`` (``FormationSim.state`` layout)."""
        return self.core.state()

    def close_extras(self, **kwargs) -> None:
        """Nothing to release."""


def vector_env(num_envs: int = 1, scenario="paper", **kwargs) -> FormationVectorEnv:
    """The Gymnasium ``VectorEnv`` over ``num_envs`` swarms (see :class:`FormationVectorEnv`)."""
    return FormationVectorEnv(num_envs, scenario, **kwargs)
