"""PettingZoo views of the core: the ``ParallelEnv`` (one swarm) and the AEC env.

Agents are ``quad_0 ... quad_{N-1}``; the leader is ``quad_{scenario.leader}`` (``quad_2``
in ``"paper"``), also flagged in every observation (``obs_layout.LEADER``).

Observation (per agent, ``Box(-inf, inf, (D,), float32)``): the layout of
:mod:`quadformation_env.obs_layout`. Action (per agent): ``Box(-1, 1, (4,), float32)``,
(``(3,)`` in ``residual_velocity`` mode: a velocity residual in m/s units of ``residual_scale``),
mapped by :mod:`quadformation_env.envs.core` to thrust and body torques (``wrench``) or used
as a residual on the hosted expert (``residual``). Finite values outside ``[-1, 1]`` are
clipped; NaN, inf, a wrong shape or a dtype that cannot be cast raise ``ValueError`` naming
the agent, and leave the env unchanged.

Reward, costs and termination: see :class:`quadformation_env.scenarios.RewardWeights`,
``Constraints`` and the README. The whole swarm terminates together: a constraint in
``constraints.terminate_on`` or a numerical failure ends the episode for every agent with
``infos[agent]["termination_reason"]`` set; reaching ``max_steps`` truncates.
"""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from .._arrays import real_array, short_repr
from .._validate import Integer
from .core import FormationSim

SWARM_INFO_KEYS = ("interception_error", "termination_reason", "time")
"""Info entries that are per swarm (the same in every agent's dict)."""


def agent_action(name: str, action, dim: int) -> np.ndarray:
    """One agent's action as a float64 ``(dim,)`` array.

    Raises:
        ValueError: An action that is not real numbers (complex, strings, a number too large
            for float64), of another shape, or not finite; the message names the agent.
    """
    try:
        a = real_array(action, f"action of agent {name}")
    except ValueError:
        raise ValueError(f"action of agent {name} cannot be cast to float: {short_repr(action)}") from None
    if a.shape != (dim,):
        raise ValueError(f"action of agent {name} must have shape ({dim},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action of agent {name} is not finite: {a.tolist()}")
    return a


def checked_seed(seed) -> int | None:
    """``seed`` as a Python int (NumPy integers too), or None.

    Raises:
        ValueError: Not None or a whole number >= 0 (a bool is not a seed).
    """
    Integer(0, 2**128, optional=True)("seed", seed)
    return None if seed is None else int(seed)


def agent_infos(info: dict[str, np.ndarray], row: int, agents: list[str], signals: np.ndarray,
                keys: tuple[str, ...], layout: tuple | None = None) -> dict[str, dict]:
    """Per-agent info dicts (Python scalars) for swarm ``row`` from the core's batched arrays.

    ``signals``/``keys`` (``StepResult.signals``, ``FormationSim.signal_keys``) supply the
    per-agent float entries in one conversion instead of one per key. ``layout`` is
    ``info_layout(keys, tuple(info))``, for a caller whose info keys never change.
    """
    all_keys, swarm_keys, rest_keys = info_layout(keys, tuple(info)) if layout is None else layout
    swarm = [info[k].item(row) for k in swarm_keys]
    rows = signals[row].tolist()
    # (equal lengths by construction; strict=True would cost a third of the time here)
    out = {name: dict(zip(all_keys, rows[i] + swarm, strict=False)) for i, name in enumerate(agents)}
    for k in rest_keys:
        per_agent = info[k][row].tolist()
        for i, name in enumerate(agents):
            out[name][k] = per_agent[i]
    return out


@functools.lru_cache(maxsize=64)
def info_layout(keys: tuple[str, ...], info_keys: tuple[str, ...]) -> tuple[tuple, tuple, tuple]:
    """``(signal and swarm keys, swarm keys, other per-agent keys)`` of an info dict."""
    swarm_keys = tuple(k for k in SWARM_INFO_KEYS if k in info_keys)
    covered = set(keys) | set(swarm_keys)
    return (*keys, *swarm_keys), swarm_keys, tuple(k for k in info_keys if k not in covered)


class FormationParallelEnv(ParallelEnv):
    """Quadrotor swarm formation flight, PettingZoo Parallel API (one swarm, ``B = 1``).

    Args:
        scenario: Registered name (``"paper"``, ``"tetrahedron"``, ...) or a ``Scenario``.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"`` (matplotlib 3D, a camera fixed over
            the episode, a legend for the edge colours and markers: :mod:`~quadformation_env.envs.render`).
        **kwargs: The core's keywords, as :class:`~quadformation_env.envs.FormationSim` documents
            them: ``action_mode`` (one of ``envs.ACTION_MODES``, default ``"wrench"``),
            ``agent_dt``, ``max_steps``, ``residual_scale``, ``expert_gains``, ``safety``; and any
            :class:`~quadformation_env.scenarios.Scenario` field as an override, e.g.
            ``sensor_noise=None``, ``duration=20.0``. Unknown names raise ``TypeError``
            (:meth:`FormationSim.build`).
    """

    metadata = {
        "name": "quadformation_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 25,
        "is_parallelizable": True,
    }

    def __init__(self, scenario="paper", *, render_mode: str | None = None, **kwargs) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.core = FormationSim.build(scenario, 1, **kwargs)
        sc = self.scenario = self.core.scenario
        self.render_mode = render_mode
        self.possible_agents = [f"quad_{i}" for i in range(sc.n)]
        self.agents: list[str] = []
        self.leader = self.possible_agents[sc.leader]
        self._obs_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float32)
        self._act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.state_space = spaces.Box(-np.inf, np.inf, (self.core.state_dim,), np.float64)
        self.np_random, self.np_random_seed = seeding.np_random(None)
        self._renderer = None
        self._closed = False
        self._info_layout = None

    # PettingZoo wants the same space object on every call: all agents share these two.
    def observation_space(self, agent: str) -> spaces.Box:
        self._check_agent_name(agent)
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        self._check_agent_name(agent)
        return self._act_space

    def _check_agent_name(self, agent: str) -> None:
        if agent not in self.possible_agents:
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}")

    @property
    def agent_dt(self) -> float:
        """Agent step in s."""
        return self.core.agent_dt

    @property
    def action_mode(self) -> str:
        return self.core.action_mode

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``seed`` reseeds ``np_random``; ``options`` is unused."""
        seed = checked_seed(seed)
        if seed is not None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self._closed = False
        obs = self.core.reset([self.np_random])
        self.agents = list(self.possible_agents)
        if self._renderer is not None:
            self._renderer.reset(self.core)
        infos = {a: {} for a in self.agents}
        observations = {a: obs[0, i].copy() for i, a in enumerate(self.agents)}
        if self.render_mode == "human":
            self.render()
        return observations, infos

    def stack_actions(self, actions: dict) -> np.ndarray:
        """Validate a dict of per-agent actions and stack it to ``(1, N, 4)`` float64.

        Raises:
            ValueError: Missing or unknown agent, wrong shape, uncastable dtype, NaN or inf
                (the message names the agent).
        """
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict agent -> action, got {type(actions).__name__}")
        agents = self.agents
        try:  # fast path (the core checks finiteness and names the agent); the loop below names what is wrong
            if len(actions) == len(agents):  # and every live agent present: no unknown one either
                out = real_array([actions[a] for a in agents], "actions")
                if out.shape == (len(agents), self.core.action_dim):
                    return out[None]
        except (KeyError, TypeError, ValueError):
            pass
        if len(actions) != len(agents) or any(a not in actions for a in agents):
            missing = [a for a in agents if a not in actions]
            unknown = [a for a in actions if a not in agents]
            raise ValueError(f"actions must have one entry per live agent: missing {missing}, unknown {unknown}")
        for name in self.agents:
            agent_action(name, actions[name], self.core.action_dim)
        raise AssertionError("unreachable: actions passed every per-agent check")  # pragma: no cover

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        res = self.core.step(self.stack_actions(actions))
        term, trunc = bool(res.terminated[0]), bool(res.truncated[0])
        agents = self.agents
        obs = res.obs[0].copy()  # one copy: the core reuses its buffer
        observations = {a: obs[i] for i, a in enumerate(agents)}
        rewards = dict(zip(agents, res.reward[0].tolist(), strict=True))
        terminations = dict.fromkeys(agents, term)
        truncations = dict.fromkeys(agents, trunc)
        keys = self.core.signal_keys
        if self._info_layout is None:  # the core's info keys are fixed at construction
            self._info_layout = info_layout(keys, tuple(res.info))
        infos = agent_infos(res.info, 0, agents, res.signals, keys, self._info_layout)
        if term or trunc:
            self.agents = []
        if self._renderer is not None:
            self._renderer.record(self.core)
        if self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """Global state (``FormationSim.state`` layout), float64 ``(18 N + 7,)``."""
        return self.core.state()[0]

    def render(self):
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from .render import SwarmRenderer

            self._renderer = SwarmRenderer(self.scenario, human=self.render_mode == "human")
            self._renderer.reset(self.core)
            self._renderer.record(self.core)
        return self._renderer.draw(self.core)

    def close(self) -> None:
        """Release the renderer. Idempotent; ``reset()`` afterwards starts afresh."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._closed = True


def parallel_env(scenario="paper", **kwargs) -> FormationParallelEnv:
    """The PettingZoo ``ParallelEnv`` (see :class:`FormationParallelEnv` for the arguments)."""
    return FormationParallelEnv(scenario, **kwargs)


class FormationAECEnv(parallel_to_aec_wrapper):
    """The AEC view of a :class:`FormationParallelEnv` (PettingZoo's ``parallel_to_aec``
    conversion), which checks each agent's action at its own turn: a bad one raises
    ``ValueError`` naming the agent there, and the env is left as it was (the turn stays the
    agent's)."""

    def step(self, action) -> None:
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            action = agent_action(agent, action, self.env.core.action_dim)
        super().step(action)


def env(scenario="paper", **kwargs):
    """The PettingZoo AEC env: :class:`FormationAECEnv` under PettingZoo's order enforcing, as
    ``parallel_to_aec`` wraps a ParallelEnv."""
    return OrderEnforcingWrapper(FormationAECEnv(FormationParallelEnv(scenario, **kwargs)))


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel of an expert rollout; returns seconds.

    The evaluation harness calls it before its timed parts, so their wall times measure the
    simulation, not the one-off compilation (reported as ``compile_time_s``).
    """
    import time

    from ..control.policy import ExpertPolicy

    t0 = time.perf_counter()
    env = parallel_env("paper")
    obs, _ = env.reset(seed=0)
    env.step(ExpertPolicy(env)(obs))
    return time.perf_counter() - t0
