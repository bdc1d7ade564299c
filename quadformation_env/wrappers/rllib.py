"""RLlib views of the batched core: ``SwarmMultiAgentEnv`` and the pieces of its PPO setup.

This module imports Ray's RLlib (the ``ray`` extra: ``pip install "quadformation_env[ray]"``);
the core and the other views never do.

``SwarmMultiAgentEnv``: every vehicle of ``B`` swarms is an agent of one ``MultiAgentEnv``
==========================================================================================

One :class:`~quadformation_env.envs.core.FormationSim` with ``B`` swarms of ``N`` agents is one
RLlib ``MultiAgentEnv`` (new API stack) whose ``B * N`` agents are stepped in one compiled call
per env step; one shared policy (``"shared"``) flies all of them (parameter sharing):

=============================  ==============================================================
agent ``"s<b>_quad_<i>"``      agent ``i`` of swarm ``b``, the SB3 adapter's row ``b * N + i``
                               (:func:`agent_id`, :func:`agent_row`)
observation space              ``Box(-inf, inf, (D,), float32)`` per agent, ``(D - 1,)`` with
                               ``observe_time=False`` (the clock column removed), as the SB3
                               adapter's rows
action space                   ``Box(-1, 1, (A,), float32)`` (the core's action units; the core
                               clips)
reward                         each agent's own reward (the core's, float)
infos                          per agent: ``cost``, ``cost_<constraint>`` and the other core
                               entries named in ``info_keys`` (Python scalars), plus the
                               swarm's ``termination_reason``
=============================  ==============================================================

Actions: ``step`` takes a mapping with one action for every live agent (exactly the ids in
``env.agents``) and nothing else, and checks all of it before anything changes, as the
PettingZoo views do (:func:`~quadformation_env.envs.parallel.agent_action`). It raises
``ValueError`` naming the agent for: an ``action_dict`` that is not a mapping; a key that is not
a live agent id (not a string, not an id of this env such as ``"s0_quad_3"`` with 3 agents per
swarm, ``"s0_quad_-1"`` or ``"s00_quad_1"``, or an agent whose swarm already ended); a live
agent without an action; an action that is not real numbers of shape exactly ``(A,)``
(a scalar, a ``(1, A)`` array, complex, strings) or not finite. A refused step leaves the env
exactly as it was: the next valid step gives bit for bit what it would have without the bad
call. Finite values outside ``[-1, 1]`` are clipped by the core.

Episodes: one RLlib episode is one episode of every swarm, all reset together. A swarm that
terminates early (a constraint, a failure) has its agents ``terminated`` and leaves the
episode; the core keeps stepping it at the zero action, ignored, until the other swarms are
done. Truncation at the time limit ends every live agent with ``truncated = True`` (a failure
is never a truncation). ``"__all__"`` is True when no swarm is left. Training swarms of the
recipe start together and truncate together, so this equals the SB3 adapter's per-swarm
autoreset except after an early termination (that swarm waits for the others instead of
starting again at once).

Seeding: ``reset(seed=s)`` draws swarm ``b`` from ``gymnasium.utils.seeding.np_random(s +
b)``, so agent ``s<b>_quad_<i>`` reproduces the SB3 adapter's row ``b N + i`` after
``SB3VecEnv.seed(s)`` (and ``parallel_env().reset(seed=s + b)``'s ``quad_<i>``) given the same
actions. ``reset()`` without a seed continues the swarms' generators.

Configuration: RLlib builds the env from a dict (``env_config``) with ``num_swarms``,
``scenario`` (a registered name), ``observe_time``, ``info_keys`` and every core keyword or
scenario override of :func:`quadformation_env.vector_env` (``action_mode``, ``agent_dt``,
``residual_scale``, ``duration``, ``reward``, ...); :func:`env_config` builds it from a
:class:`~quadformation_env.harness.training.TrainConfig`.

Observation statistics: :class:`SharedMeanStdFilter` is RLlib's ``MeanStdFilter`` with one
running mean and standard deviation for all agents (one policy sees all of them), merged over
the env runners after every iteration; :func:`obs_normalizer` turns its state into the
:class:`~quadformation_env.harness.runs.ObsNormalizer` the evaluation harness applies.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

try:
    from ray.rllib.connectors.env_to_module.mean_std_filter import MeanStdFilter
    from ray.rllib.env.multi_agent_env import MultiAgentEnv
    from ray.rllib.utils.filter import MeanStdFilter as _RunningMeanStd
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        'quadformation_env.wrappers.rllib needs Ray RLlib, the "ray" extra: pip install "quadformation_env[ray]"'
    ) from exc

from .. import obs_layout as ol
from .._arrays import real_array, short_repr
from ..envs.parallel import agent_action, checked_seed
from ..harness.runs import ObsNormalizer
from .sb3 import build_core

__all__ = [
    "POLICY_ID",
    "SharedMeanStdFilter",
    "SwarmMultiAgentEnv",
    "agent_id",
    "agent_row",
    "env_config",
    "obs_normalizer",
]

POLICY_ID = "shared"
"""The one RLModule (policy) every agent maps to."""
DEFAULT_INFO_KEYS = ("cost",)
"""Per-agent info entries copied by default (the constraint signal of the SB3 training path)."""


def agent_id(swarm: int, agent: int) -> str:
    """The agent id of agent ``agent`` of swarm ``swarm``: ``"s<swarm>_quad_<agent>"``."""
    return f"s{swarm}_quad_{agent}"


_AGENT_ID = re.compile(r"s(0|[1-9][0-9]*)_quad_(0|[1-9][0-9]*)")
"""``"s<b>_quad_<i>"`` with ``b`` and ``i`` canonical non-negative integers (no sign, no leading zero)."""


def agent_row(aid: str, n_agents: int) -> int:
    """The SB3 adapter's row ``b * N + i`` of agent id ``"s<b>_quad_<i>"`` (``N = n_agents``).

    Raises:
        ValueError: ``aid`` is not of that form with canonical non-negative integers (a
            string as :func:`agent_id` writes it: not ``"s0_quad_-1"``, ``"s00_quad_1"``), or
            ``i >= n_agents``.
    """
    m = _AGENT_ID.fullmatch(aid) if isinstance(aid, str) else None
    if m is None:
        raise ValueError(f"agent id must be 's<b>_quad_<i>' with integers b, i >= 0, got {aid!r}")
    swarm, agent = int(m[1]), int(m[2])
    if agent >= n_agents:
        raise ValueError(f"agent id {aid!r} names agent {agent} of a swarm of {n_agents} (i < {n_agents})")
    return swarm * n_agents + agent


def _few(names: list, k: int = 3) -> str:
    """The first ``k`` of ``names`` (reprs), ``...`` when there are more."""
    text = ", ".join(short_repr(a) for a in names[:k])
    return f"[{text}{', ...' if len(names) > k else ''}]"


def env_config(config, num_swarms: int | None = None, info_keys: Iterable[str] = DEFAULT_INFO_KEYS) -> dict:
    """The ``env_config`` of a :class:`~quadformation_env.harness.training.TrainConfig`'s training env.

    ``num_swarms`` defaults to ``config.num_envs``.
    """
    return {"num_swarms": int(config.num_envs if num_swarms is None else num_swarms), "scenario": config.scenario,
            "observe_time": bool(config.observe_time), "info_keys": tuple(info_keys), **config.env_kwargs()}


class SwarmMultiAgentEnv(MultiAgentEnv):
    """``B`` swarms of ``N`` agents as one RLlib ``MultiAgentEnv`` (module docstring).

    Args:
        config: ``num_swarms`` (default 1), ``scenario`` (default ``"paper"``),
            ``observe_time`` (default True), ``info_keys`` (default :data:`DEFAULT_INFO_KEYS`;
            ``None``: every per-agent entry of the core's info), and core keywords /
            scenario overrides. RLlib passes an ``EnvContext`` (a dict).
    """

    def __init__(self, config: Mapping[str, Any] | None = None) -> None:
        super().__init__()
        cfg = dict(config or {})
        b = int(cfg.pop("num_swarms", 1))
        scenario = cfg.pop("scenario", "paper")
        self.observe_time = bool(cfg.pop("observe_time", True))
        keys = cfg.pop("info_keys", DEFAULT_INFO_KEYS)
        self.info_keys = None if keys is None else tuple(keys)
        self.core = build_core(b, scenario, **cfg)
        self.num_swarms, self.n_agents = self.core.num_swarms, self.core.n
        n = self.n_agents
        self.ids = [[agent_id(s, i) for i in range(n)] for s in range(b)]
        self.possible_agents = [a for row in self.ids for a in row]
        self._rows = {aid: (s, i) for s in range(b) for i, aid in enumerate(self.ids[s])}
        self.agents = list(self.possible_agents)
        dim = self.core.obs_dim - (0 if self.observe_time else 1)
        obs_space = spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.single_observation_space, self.single_action_space = obs_space, act_space
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)
        self._rngs = [seeding.np_random(None)[0] for _ in range(b)]
        self._live = np.zeros(b, dtype=bool)
        self._actions = np.zeros((b, n, self.core.action_dim))

    # ------------------------------------------------------------------ helpers
    def _policy_obs(self, obs: np.ndarray) -> np.ndarray:
        return obs.copy() if self.observe_time else np.delete(obs, ol.TIME, axis=-1)

    def _obs_dict(self, obs: np.ndarray, swarms: np.ndarray) -> dict[str, np.ndarray]:
        out = {}
        for s in swarms:
            for i, aid in enumerate(self.ids[s]):
                out[aid] = obs[s, i]
        return out

    @property
    def agent_dt(self) -> float:
        """Agent step, s."""
        return self.core.agent_dt

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset every swarm (swarm ``b`` from ``np_random(seed + b)`` when ``seed`` is given)."""
        seed = checked_seed(seed)
        if seed is not None:
            self._rngs = [seeding.np_random(seed + s)[0] for s in range(self.num_swarms)]
        obs = self._policy_obs(self.core.reset(self._rngs))
        self._live[:] = True
        self.agents = list(self.possible_agents)
        swarms = np.arange(self.num_swarms)
        return self._obs_dict(obs, swarms), {aid: {} for aid in self.agents}

    def _checked_slowly(self, action_dict: Mapping) -> np.ndarray:
        """:meth:`_checked_actions` one key and one agent at a time, naming what is wrong."""
        agents = self.agents
        live = set(agents)
        bad = [k for k in action_dict if not (isinstance(k, str) and k in live)]
        if bad:
            ended = [k for k in bad if isinstance(k, str) and k in self._rows]
            unknown = [k for k in bad if not (isinstance(k, str) and k in self._rows)]
            where = f"live agents are {_few(agents)} ({len(agents)} of {len(self._rows)})"
            if unknown:
                raise ValueError(f"action_dict has unknown agent id(s) {_few(unknown)}: ids are 's<b>_quad_<i>' "
                                 f"with b < {self.num_swarms}, i < {self.n_agents}; {where}")
            raise ValueError(f"action_dict has agent(s) {_few(ended)} whose swarm already ended; {where}")
        missing = [a for a in agents if a not in action_dict]
        if missing:
            raise ValueError(f"action_dict has no action for live agent(s) {_few(missing)} "
                             f"({len(missing)} of {len(agents)} live missing)")
        dim = self.core.action_dim
        return np.array([agent_action(aid, action_dict[aid], dim) for aid in agents]).reshape(len(agents), dim)

    def _checked_actions(self, action_dict: Mapping[str, Any]) -> np.ndarray:
        """The live agents' actions, float64 ``(len(agents), A)`` in ``agents`` order; nothing changes.

        Raises:
            ValueError: Not a mapping, a key that is not a live agent, a live agent missing,
                or an action refused by :func:`~quadformation_env.envs.parallel.agent_action`.
        """
        if not isinstance(action_dict, Mapping):
            raise ValueError(f"action_dict must be a mapping agent id -> action, got {type(action_dict).__name__}")
        agents = self.agents
        # fast path: as many keys as live agents and every live agent present (so no other key),
        # one real array of the right shape, finite; anything else is checked one by one. (get,
        # not [], so that a defaultdict does not make up the action of a missing agent.)
        if agents and len(action_dict) == len(agents):
            try:
                out = real_array([action_dict.get(aid) for aid in agents], "actions")
            except (TypeError, ValueError):
                out = None
            if out is not None and out.shape == (len(agents), self.core.action_dim) and np.isfinite(out).all():
                return out
        return self._checked_slowly(action_dict)

    def step(self, action_dict: Mapping[str, Any]):
        """Step every swarm once; agents of swarms that ended earlier are absent from the dicts.

        ``action_dict`` maps every live agent (``env.agents``) to its action, ``(A,)`` real
        and finite; swarms that ended are stepped at the zero action (ignored).

        Raises:
            ValueError: ``action_dict`` is not a mapping; a key is not a live agent id (not a
                string, not an id of this env, or an agent whose swarm ended); a live agent has
                no action; an action is not real, not of shape ``(A,)`` or not finite. The
                message names the agent; everything is checked first, so a refused step
                leaves the env as it was.
        """
        acts = self._checked_actions(action_dict)
        a = self._actions
        a[...] = 0.0
        if len(acts):
            rows = [self._rows[aid] for aid in self.agents]
            a[tuple(np.array(rows).T)] = acts
        n = self.n_agents
        res = self.core.step(a)
        live = np.flatnonzero(self._live)
        obs = self._policy_obs(res.obs)
        info = res.info
        term, trunc = res.terminated, res.truncated & ~res.terminated
        cols = []
        for key, val in info.items():
            if self.info_keys is not None and key not in self.info_keys:
                continue
            val = np.asarray(val)
            if val.shape == (self.num_swarms, n) and val.dtype.kind in "biuf":
                cols.append((key, val.tolist()))
        reasons = info["termination_reason"]
        rewards = res.reward.tolist()
        o, r, te, tr, inf = {}, {}, {}, {}, {}
        for s in live:
            ts, tt = bool(term[s]), bool(trunc[s])
            for i, aid in enumerate(self.ids[s]):
                o[aid] = obs[s, i]
                r[aid] = rewards[s][i]
                te[aid], tr[aid] = ts, tt
                d = {key: col[s][i] for key, col in cols}
                d["termination_reason"] = str(reasons[s])
                inf[aid] = d
        ended = res.terminated | res.truncated
        self._live &= ~ended
        if ended[live].any():
            self.agents = [aid for s in np.flatnonzero(self._live) for aid in self.ids[s]]
        te["__all__"] = tr["__all__"] = False
        if not self._live.any():
            te["__all__"] = bool(term[live].all())
            tr["__all__"] = not te["__all__"]
        return o, r, te, tr, inf

    def close(self) -> None:
        """Nothing to release; idempotent."""


class SharedMeanStdFilter(MeanStdFilter):
    """RLlib's ``MeanStdFilter`` with one running statistic shared by every agent.

    All agents have the same observation space and are flown by one policy, so they share one
    mean and standard deviation (shape ``(D,)``), as ``VecNormalize`` pools the SB3 rows. The
    state is ``{"shared": <MeanStdFilter state>}``; RLlib merges it over the env runners.
    Output: ``clip((obs - mean) / (std + 1e-8), +-clip_by_value)`` float32.
    """

    KEY = "shared"

    def __init__(self, *args, **kwargs) -> None:
        kwargs["multi_agent"] = True
        super().__init__(*args, **kwargs)

    def _init_new_filters(self):
        space = self.input_observation_space
        if isinstance(space, gym.spaces.Dict):
            space = next(iter(space.spaces.values()))
        del self._filters
        self._filters = {self.KEY: _RunningMeanStd(np.array(space.shape), demean=self.de_mean_to_zero,
                                                   destd=self.de_std_to_one, clip=self.clip_by_value)}

    def __call__(self, *, rl_module, batch, episodes, explore=None, persistent_data=None, **kwargs):
        if self._filters is None:
            self._init_new_filters()
        filt = self._filters[self.KEY]
        for sa_episode in self.single_agent_episode_iterator(episodes):
            sa_obs = sa_episode.get_observations(indices=-1)
            normalized = filt(sa_obs, update=self._update_stats).astype(np.float32)
            sa_episode.set_observations(at_indices=-1, new_data=normalized)
            sa_episode.observation_space = self.observation_space[sa_episode.agent_id] if isinstance(
                self.observation_space, gym.spaces.Dict) else self.observation_space
        return batch


def obs_normalizer(filter_state: Mapping[str, Any]) -> ObsNormalizer:
    """The :class:`ObsNormalizer` equal to a :class:`SharedMeanStdFilter` state.

    The filter divides by ``std + 1e-8`` (``std`` of the running statistic), the normaliser by
    ``sqrt(var + epsilon)``: ``var = (std + 1e-8)^2``, ``epsilon = 0``.
    """
    st = filter_state[SharedMeanStdFilter.KEY]
    from ray.rllib.utils.filter import RunningStat

    rs = RunningStat.from_state(st["running_stats"][0])
    std = np.asarray(rs.std, dtype=np.float64)
    mean = np.asarray(rs.mean, dtype=np.float64)
    clip = st["clip_by_value"]
    return ObsNormalizer(mean, (std + 1e-8) ** 2, float(clip) if clip is not None else np.inf, 0.0)
