"""stable-baselines3 views of the batched core: ``SB3VecEnv`` and ``SingleAgentView``.

This is the only module of the package that imports stable-baselines3 (the ``rl`` extra:
``pip install "quadformation_env[rl]"``); the core and the Gymnasium / PettingZoo views
never do.

``SB3VecEnv``: agents flattened into the batch
=================================================

One :class:`~quadformation_env.envs.core.FormationSim` with ``B`` swarms of ``N`` agents is
exposed as an SB3 ``VecEnv`` with ``num_envs = B * N`` rows, so one policy is shared by every
agent (parameter sharing, as SuperSuit's ``pettingzoo_env_to_vec_env`` does for PettingZoo):

=============================  ==============================================================
row ``r = b * N + i``          agent ``i`` (``quad_i``) of swarm ``b`` (C order of ``(B, N)``)
``observation_space``          the single agent's ``Box(-inf, inf, (D,), float32)``
                               (:mod:`quadformation_env.obs_layout`); ``(D - 1,)`` with
                               ``observe_time=False`` (the clock column removed)
``action_space``               ``Box(-1, 1, (4,), float32)`` (wrench or residual, as the core)
``step`` returns               ``obs (B N, D) float32``, ``rewards (B N,) float32`` (each
                               agent's own reward), ``dones (B N,) bool``, ``infos`` (a list
                               of ``B N`` dicts)
=============================  ==============================================================

Episodes end per swarm: when swarm ``b`` terminates or truncates, all its ``N`` rows get
``dones = True``. Autoreset happens in the same step (SB3's ``DummyVecEnv`` semantics): the
returned observation of those rows is already the first observation of the next episode,
and ``infos[r]["terminal_observation"]`` holds the last observation of the finished one.

``infos[r]`` carries, as Python scalars, every entry of the core's ``info`` for that agent
(``cost``, ``cost_<constraint>``, ``margin_<constraint>``, ``reward_<term>``,
``formation_error``, ``expert_flags`` in residual modes, ...), the swarm-level entries of its
swarm (``termination_reason``: ``""`` or a name from
:data:`~quadformation_env.envs.TERMINATION_REASONS`; ``interception_error``; ``time``), and
``"TimeLimit.truncated"``: ``truncated and not terminated`` (a failure is never a
truncation). Episode statistics are left to SB3's ``VecMonitor``.

Seeding follows SB3: ``seed(s)`` stores the seeds, the next ``reset()`` uses them once.
Swarm ``b`` draws from ``gymnasium.utils.seeding.np_random(s + b)``, so rows ``b N .. b N +
N - 1`` reproduce ``parallel_env().reset(seed=s + b)`` bitwise given the same actions, over
any number of episodes (an autoreset continues the swarm's generator like a ParallelEnv
``reset()`` without a seed), however the other swarms' episodes end. Within the first
episode they also equal row ``b`` of ``vector_env(B).reset(seed=s)`` (whose autoreset comes
one step later, Gymnasium's ``NEXT_STEP`` mode). A later ``reset()`` without a new
``seed()`` continues the generators. ``SB3VecEnv(..., seed=s)`` is ``seed(s)`` at
construction; SB3 algorithms given a ``seed`` call ``seed()`` themselves before their
first ``reset()``.

``observe_time=False`` removes the clock (``obs_layout.TIME``, the time since reset) from
every observation the adapter returns, ``terminal_observation`` included; the training
library uses it so that a learned policy cannot key on the clock of its training horizon
(the funnel bounds, which converge to constants, still tell it how far the episode is).
``global_state=True`` appends to every row the swarm's agent-relative global state
(:func:`~quadformation_env.wrappers.central_state.agent_relative_state`, ``18 N + 6`` numbers
from ``FormationSim.state()``) after the observation, ``terminal_observation`` included (taken
before the autoreset): the input of a centralised critic (MAPPO,
:mod:`quadformation_env.harness.marl`), whose actor reads only the first columns.
``last_info`` holds the core's batched ``info`` of the last step (arrays ``(B, N)`` or
``(B,)``), for callbacks that aggregate over rows without the per-row dicts.

All rows share one core: ``get_attr`` returns the core's (or this adapter's) attribute once
per requested row, and ``set_attr`` / ``env_method`` act on the whole core, so they accept
only ``indices`` that cover every row.

``SingleAgentView``: one agent of one swarm as a ``gymnasium.Env``
====================================================================

Agent ``agent`` of a single swarm (``B = 1``), the other ``N - 1`` agents driven by a fixed
policy: by default the zero action in residual modes (they fly the hosted expert) and their
vehicle's hover wrench in ``wrench`` mode, or any callable ``others(obs (N, D)) -> (N, 4)``.
It is the single-env view that SB3's and Gymnasium's ``check_env`` run on; with a seed ``s``
its observations, rewards and infos equal ``parallel_env().reset(seed=s)``'s ``quad_<agent>``
driven the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils import seeding

try:
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "quadformation_env.wrappers.sb3 needs stable-baselines3 and torch, the 'rl' extra: "
        'pip install "quadformation_env[rl]"'
    ) from exc

from .. import obs_layout as ol
from .._arrays import real_array
from ..dynamics.vehicle import GRAVITY, wrench_to_action
from ..envs.core import FormationSim
from ..envs.parallel import agent_action, agent_infos, checked_seed
from .central_state import agent_relative_state, central_state_dim

__all__ = ["SB3VecEnv", "SingleAgentView", "build_core", "make_sb3_vec_env"]


def build_core(num_swarms: int, scenario="paper", **kwargs) -> FormationSim:
    """``FormationSim(make_scenario(scenario, **overrides), num_swarms, **core_kwargs)``.

    Keywords that ``FormationSim`` takes (``action_mode``, ``agent_dt``, ``max_steps``,
    ``residual_scale``, ``expert_gains``, and any the core adds later) go to the core, the
    rest are scenario overrides (unknown names raise ``TypeError`` there). ``residual_scale
    = None`` means the core's default, as in :func:`quadformation_env.vector_env`.
    """
    return FormationSim.build(scenario, num_swarms, **kwargs)


def _fresh_seed() -> int:
    """An OS-entropy seed that leaves NumPy's global generator alone."""
    return int(np.random.SeedSequence().generate_state(1, np.uint32)[0])


class SB3VecEnv(VecEnv):
    """``B`` swarms of ``N`` agents as an SB3 ``VecEnv`` of ``B * N`` rows (module docstring).

    Args:
        num_swarms: ``B``.
        scenario: Registered name or a ``Scenario``.
        seed: Seed of the first ``reset()`` (swarm ``b`` gets ``seed + b``); ``None``: OS
            entropy unless ``seed()`` is called before.
        info_keys: Core info entries copied into each row's dict (default: all of them);
            ``"TimeLimit.truncated"`` and ``"terminal_observation"`` are always there. A
            short list (e.g. ``("cost", "termination_reason")``) makes ``step`` cheaper.
        observe_time: Keep the clock column in the observations (``False``: removed).
        global_state: Append the agent-relative global state (``18 N + 6`` columns) to each row.
        **env_kwargs: ``action_mode``, ``agent_dt``, ``max_steps``, ``residual_scale``,
            ``expert_gains`` and scenario overrides, as for
            :func:`quadformation_env.vector_env`.
    """

    def __init__(self, num_swarms: int = 1, scenario="paper", *, seed: int | None = None,
                 info_keys: Iterable[str] | None = None, observe_time: bool = True, global_state: bool = False,
                 **env_kwargs) -> None:
        self.core = build_core(num_swarms, scenario, **env_kwargs)
        self.info_keys = None if info_keys is None else frozenset(info_keys)
        self.observe_time = bool(observe_time)
        self.global_state = bool(global_state)
        self.last_info: dict[str, np.ndarray] = {}
        self.scenario = self.core.scenario
        self.num_swarms = b = self.core.num_swarms
        self.n_agents = n = self.core.n
        self.render_mode = None
        self._rngs = [seeding.np_random(None)[0] for _ in range(b)]
        self._swarm_seeds: list[int] | None = None
        self._actions: np.ndarray | None = None
        obs_dim = self.core.obs_dim - (0 if self.observe_time else 1)
        self.own_obs_dim = obs_dim
        if self.global_state:
            obs_dim += central_state_dim(n)
        obs_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        super().__init__(b * n, obs_space, act_space)
        if seed is not None:
            self.seed(seed)

    # ------------------------------------------------------------------ layout helpers
    @property
    def agent_dt(self) -> float:
        """Agent step, s."""
        return self.core.agent_dt

    @property
    def action_mode(self) -> str:
        return self.core.action_mode

    def row(self, swarm: int, agent: int) -> int:
        """The row of agent ``agent`` of swarm ``swarm``: ``swarm * N + agent``."""
        return swarm * self.n_agents + agent

    def to_swarms(self, rows: np.ndarray) -> np.ndarray:
        """Reshape a per-row array ``(B N, ...)`` to ``(B, N, ...)`` (a view when possible)."""
        rows = np.asarray(rows)
        return rows.reshape((self.num_swarms, self.n_agents) + rows.shape[1:])

    def state(self) -> np.ndarray:
        """Global states of the swarms ``(B, 18 N + 7)`` (``FormationSim.state`` layout)."""
        return self.core.state()

    # ------------------------------------------------------------------ seeding and reset
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next ``reset()``: swarm ``b`` with ``seed + b``; returns each row's seed."""
        seed = _fresh_seed() if seed is None else checked_seed(seed)
        self._swarm_seeds = [seed + b for b in range(self.num_swarms)]
        self._seeds = [seed + r // self.n_agents for r in range(self.num_envs)]
        return self._seeds

    def reset(self) -> np.ndarray:
        """Reset every swarm (with the seeds of ``seed()``, once); returns ``(B N, D)`` float32.

        Options set by ``set_options`` are accepted and ignored: the core takes none.
        """
        if self._swarm_seeds is not None:
            self._rngs = [seeding.np_random(s)[0] for s in self._swarm_seeds]
            self._swarm_seeds = None
        obs = self.core.reset(self._rngs)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._actions = None
        self.last_info = {}
        return self._policy_obs(obs.reshape(self.num_envs, -1), self._central())

    def _central(self, swarms: np.ndarray | None = None) -> np.ndarray | None:
        """Agent-relative global states ``(B N, G)`` (or ``(k, N, G)`` of ``swarms``); None without ``global_state``."""
        if not self.global_state:
            return None
        feats = agent_relative_state(self.core.state(), self.n_agents)
        return feats.reshape(self.num_envs, -1) if swarms is None else feats[swarms]

    def _policy_obs(self, obs: np.ndarray, central: np.ndarray | None = None) -> np.ndarray:
        """A copy of ``obs`` (``(..., D)``) as the policy sees it (the clock removed unless ``observe_time``;
        ``central``, the matching agent-relative global states, appended with ``global_state``)."""
        out = obs.copy() if self.observe_time else np.delete(obs, ol.TIME, axis=-1)
        if central is not None:
            out = np.concatenate([out, central.astype(out.dtype, copy=False)], axis=-1)
        return out

    # ------------------------------------------------------------------ step
    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without a pending step_async(actions)")
        a = np.asarray(self._actions)
        self._actions = None
        ad = self.core.action_dim
        if a.shape != (self.num_envs, ad):
            raise ValueError(f"actions must have shape ({self.num_envs}, {ad}) (rows b * N + i), got {a.shape}")
        b, n = self.num_swarms, self.n_agents
        try:
            res = self.core.step(a.reshape(b, n, ad))
        except ValueError as exc:  # the core names swarm and agent; add the row
            try:
                bad = np.flatnonzero(~np.isfinite(np.asarray(a, dtype=np.float64)).all(-1))
            except (TypeError, ValueError):
                bad = []
            where = ""
            if len(bad):
                r = int(bad[0])
                where = f" (SB3 row {r} = swarm {r // n} * {n} + agent {r % n})"
            raise ValueError(f"{exc}{where}") from None
        done = res.terminated | res.truncated
        self.last_info = res.info
        infos = self._row_infos(res.info, res.truncated & ~res.terminated)
        if done.any():
            swarms = np.flatnonzero(done)
            last = self._policy_obs(res.obs[swarms], self._central(swarms))  # (k, N, D): before the reset
            for j, sb in enumerate(swarms):
                base = sb * n
                for i in range(n):
                    infos[base + i]["terminal_observation"] = last[j, i]
            self.core.reset(self._rngs, done)
        obs = self._policy_obs(self.core.obs.reshape(self.num_envs, -1), self._central())
        rewards = res.reward.reshape(-1).astype(np.float32)
        dones = np.repeat(done, n)
        return obs, rewards, dones, infos

    def _row_infos(self, info: dict[str, np.ndarray], time_limit: np.ndarray) -> list[dict[str, Any]]:
        """One dict per row from the core's batched info: one ``tolist()`` per key.

        Filled key by key (faster than a ``dict(zip(...))`` per row); about 1 us per row for
        the ~20 keys of the core.
        """
        b, n = self.num_swarms, self.n_agents
        rows: list[dict[str, Any]] = [{} for _ in range(b * n)]
        wanted = self.info_keys
        for key, val in info.items():
            if wanted is not None and key not in wanted:
                continue
            val = np.asarray(val)
            if val.shape == (b,):
                col = np.repeat(val, n).tolist()
            elif val.shape[:2] == (b, n) and val.ndim == 2:
                col = val.reshape(b * n).tolist()
            elif val.shape[:2] == (b, n):  # per-agent vectors: one array per row
                col = list(val.reshape((b * n,) + val.shape[2:]).copy())
            else:  # neither per swarm nor per agent: shared by every row
                col = [val] * (b * n)
            for row, x in zip(rows, col, strict=True):
                row[key] = x
        for row, x in zip(rows, np.repeat(time_limit, n).tolist(), strict=True):
            row["TimeLimit.truncated"] = x
        return rows

    # ------------------------------------------------------------------ VecEnv plumbing
    def close(self) -> None:
        """Nothing to release; idempotent."""

    def _rows(self, indices: VecEnvIndices) -> list[int]:
        rows = list(self._get_indices(indices))
        for r in rows:
            if not 0 <= int(r) < self.num_envs:
                raise IndexError(f"row {r} out of range for {self.num_envs} rows")
        return rows

    def _require_all(self, indices: VecEnvIndices, what: str) -> None:
        rows = self._rows(indices)
        if sorted(set(int(r) for r in rows)) != list(range(self.num_envs)):
            raise ValueError(
                f"{what} acts on the one core shared by all {self.num_envs} rows; pass indices=None (all rows)"
            )

    def _lookup(self, name: str) -> Any:
        if hasattr(self.core, name):
            return getattr(self.core, name)
        if name in ("render_mode", "scenario", "agent_dt", "action_mode", "num_swarms", "n_agents", "own_obs_dim",
                    "global_state"):
            return getattr(self, name)
        raise AttributeError(f"neither the core ({type(self.core).__name__}) nor {type(self).__name__} has {name!r}")

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The core's attribute (or this adapter's ``render_mode``, ``scenario``, ``agent_dt``,
        ``action_mode``, ``num_swarms``, ``n_agents``, ``own_obs_dim``, ``global_state``), once per
        requested row (the same object)."""
        value = self._lookup(attr_name)
        return [value] * len(self._rows(indices))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the shared core; ``indices`` must cover every row."""
        self._require_all(indices, "set_attr")
        setattr(self.core, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method of the shared core once; its result is returned once per row."""
        self._require_all(indices, "env_method")
        result = getattr(self.core, method_name)(*method_args, **method_kwargs)
        return [result] * self.num_envs

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        """Always False: the rows are not Gymnasium envs, so no ``gym.Wrapper`` wraps them."""
        return [False] * len(self._rows(indices))


def make_sb3_vec_env(num_swarms: int = 1, scenario="paper", **kwargs) -> SB3VecEnv:
    """``SB3VecEnv(num_swarms, scenario, **kwargs)``."""
    return SB3VecEnv(num_swarms, scenario, **kwargs)


SINGLE_VIEW_ID = "quadformation_env/SingleAgentView-v0"
"""The id in :attr:`SingleAgentView.spec` (not registered: the spec carries the entry point)."""


class SingleAgentView(gym.Env):
    """One agent of one swarm as a ``gymnasium.Env`` (module docstring).

    Args:
        scenario: Registered name or a ``Scenario``.
        agent: Index of the agent this env exposes (``quad_<agent>``).
        others: ``None`` (zero action in residual modes: the hosted expert; the hover wrench
            of each vehicle in ``wrench`` mode) or a callable mapping the swarm's observation
            ``(N, D)`` float32 to actions ``(N, A)`` (``A`` = 4, 3 in ``residual_velocity`` mode; row
            ``agent`` is replaced).
        **env_kwargs: As for :class:`SB3VecEnv` (core keywords and scenario overrides).
    """

    metadata = {"render_modes": []}

    def __init__(self, scenario="paper", *, agent: int = 0,
                 others: Callable[[np.ndarray], np.ndarray] | None = None, **env_kwargs) -> None:
        self.core = build_core(1, scenario, **env_kwargs)
        self.scenario = self.core.scenario
        n = self.core.n
        if not (isinstance(agent, (int, np.integer)) and 0 <= agent < n):
            raise ValueError(f"agent must be an index in [0, {n}), got {agent!r}")
        self.agent = int(agent)
        self.agent_name = f"quad_{self.agent}"
        self.others = others
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (self.core.action_dim,), np.float32)
        self.render_mode = None
        # An (unregistered) spec, so ``gymnasium.make(env.spec)`` / ``env.spec.make()`` rebuild it.
        self.spec = EnvSpec(
            id=SINGLE_VIEW_ID, entry_point=f"{__name__}:SingleAgentView",
            kwargs={"scenario": scenario, "agent": self.agent, "others": others, **env_kwargs},
        )
        self._fixed = np.zeros((1, n, self.core.action_dim))
        if self.core.action_mode == "wrench":
            p = self.core.params
            hover = np.zeros((1, n, 4))
            hover[..., 0] = p["mass"] * GRAVITY
            self._fixed = np.clip(wrench_to_action(hover, p["f_max"], p["tau_max"]), -1.0, 1.0)
        self._running = False

    @property
    def fixed_action(self) -> np.ndarray:
        """``(N, A)`` the swarm's actions when ``others`` is None (a copy): the zero action, or
        each vehicle's hover wrench in ``wrench`` mode; row ``agent`` is replaced by the agent's."""
        return self._fixed[0].copy()

    @property
    def agent_dt(self) -> float:
        return self.core.agent_dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=checked_seed(seed))
        obs = self.core.reset([self.np_random])
        self._running = True
        return obs[0, self.agent].copy(), {}

    def step(self, action):
        if not self._running:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        dim = self.core.action_dim
        a = agent_action(self.agent_name, action, dim)
        if self.others is None:
            full = self._fixed.copy()
        else:
            full = real_array(self.others(self.core.obs[0].copy()), "others' actions")
            if full.shape != (self.core.n, dim):
                raise ValueError(f"others must return actions of shape ({self.core.n}, {dim}), got {full.shape}")
            full = full.reshape(1, self.core.n, dim)
        full[0, self.agent] = a
        res = self.core.step(full)
        terminated, truncated = bool(res.terminated[0]), bool(res.truncated[0])
        if terminated or truncated:
            self._running = False
        info = agent_infos(res.info, 0, [f"quad_{i}" for i in range(self.core.n)], res.signals,
                           self.core.signal_keys)[self.agent_name]
        return res.obs[0, self.agent].copy(), float(res.reward[0, self.agent]), terminated, truncated, info

    def close(self) -> None:
        """Nothing to release; idempotent."""

