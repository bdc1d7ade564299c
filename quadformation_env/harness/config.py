"""The configuration of a training run: :class:`TrainConfig` (saved as a run's ``config.json``).

It imports no other harness module but the learners' registry (:mod:`.marl`), so every layer
(model folders, policies, training loops) can read a run's configuration.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..envs import ACTION_MODES
from ..envs.modes import MODES
from ..scenarios import RewardWeights, make_scenario
from .marl import ALGOS

__all__ = ["RECIPE_RESIDUAL_SCALE", "RESUMABLE_FIELDS", "SELECTION_SEEDS", "TrainConfig"]

SELECTION_SEEDS: tuple[int, ...] = tuple(range(1000, 1008))
"""Seeds on which checkpoints are selected and gains re-tuned (never reported on)."""


RECIPE_RESIDUAL_SCALE: dict[str, float] = {"residual_velocity": 1.0, "residual": 0.05}
"""Residual bound per residual mode when :attr:`TrainConfig.residual_scale` is None: 1 m/s on the
expert's velocity profile (the recipe; at 0.5 m/s the policy removes less of the acquisition
transient), 5 % of each actuator's range on its wrench."""


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Everything a training run depends on (saved as ``config.json``)."""

    algo: str = "ippo"
    """Learner (:mod:`quadformation_env.harness.marl`): ``"ippo"`` (PPO, shared parameters, actor and
    critic on the agent's own observation), ``"mappo"`` (a centralised critic on the swarm's
    agent-relative global state, the actor on the own observation) or ``"ppo_lagrangian"`` (PPO
    with a cost critic and a multiplier learned by dual ascent on :attr:`cost_budget`)."""
    cost_budget: float = 30.0
    """``ppo_lagrangian``: budget of the expected summed ``cost`` of one agent-episode (cost units:
    constraints violated per agent step, summed over the episode's agent steps; so it scales with
    ``1 / agent_dt``: 30 at 100 ms is one constraint violated for 3 s, 5 % of a 60 s episode)."""
    lagrangian_lr: float = 0.002
    """``ppo_lagrangian``: dual-ascent step ``lambda <- max(0, lambda + lagrangian_lr (J_c - cost_budget))``
    once per rollout (an episode cost 150 over the budget raises lambda by 0.3)."""
    lagrangian_init: float = 0.0
    """``ppo_lagrangian``: initial multiplier (>= 0)."""
    termination_cost: float = 1.0
    """``ppo_lagrangian``: cost per agent step an episode lost, charged on the step that terminates it
    (collision or overturn; not the time limit): 1 charges the lost steps as if one constraint
    stayed violated, so ending an episode early never lowers its summed cost below that."""
    scenario: str = "randomized_mismatch"
    """Registered scenario name (the default draws mass, inertia, lag and wind anew per episode)."""
    duration: float | None = None
    """Training episode length, s (``None``: the scenario's)."""
    reward_target: float | None = None
    """Weight of the leader-interception term in the *training* reward
    (``RewardWeights.target``; ``None``: the scenario's). Selection and evaluation are
    unaffected: they use the scenario's own reward and measure the physical errors."""
    reward: tuple[str, ...] = ()
    """More changes of the *training* reward, as ``"field=value"`` of
    :class:`~quadformation_env.scenarios.RewardWeights` (e.g. ``("control=0.05",)``)."""
    timesteps: int = 4_000_000
    """Total agent-steps (SB3 timesteps: rows x vector steps); PPO learns in whole rollouts of
    ``n_steps * num_envs * N`` agent-steps, so the run ends at the first multiple at or above it."""
    num_envs: int = 32
    """Parallel swarms; SB3 sees ``num_envs * N`` rows."""
    seed: int = 0
    """Seed of torch, SB3 and the training swarms (swarm b: seed + b)."""
    action_mode: str = "residual_velocity"
    """The core's action mode: a residual mode (``"residual_velocity"``: a velocity-profile residual
    on the hosted expert; ``"residual"``: a wrench residual) or a mode without the expert
    (``"wrench"``, ``"ctbr"``, ...: pure PPO)."""
    residual_scale: float | None = None
    """Residual bound (residual modes; ``None``: :data:`RECIPE_RESIDUAL_SCALE` of the mode, 1.0 m/s
    in ``residual_velocity``, 0.05 action units in ``residual``). Stored resolved, so a run's
    ``config.json`` names the bound it trained with."""
    agent_dt: float | None = 0.2
    """Agent step, s (``None``: 20 ms in residual modes, ``control_dt`` otherwise). 200 ms holds a
    residual for 100 expert samples, long enough for PPO's exploration to move the flight."""
    observe_time: bool = False
    """Let the policy see the clock (the time since reset). Off: the adapter removes it, so a
    policy cannot key on the clock of its training horizon and flies any longer episode
    from the observations it was trained on."""
    role_features: bool = False
    """Give the shared network the role features ``[o, g o]`` (``g`` 1 on the leader's rows, 0 on the
    followers'; :mod:`quadformation_env.harness.marl`), so the leader's behaviour has weights of its
    own while every agent still acts on its own observation."""
    n_steps: int = 300
    """PPO rollout length per row (a rollout is ``n_steps * num_envs * N`` samples). The training
    swarms start together and, when nothing ends them early, truncate together: a rollout
    shorter than an episode (300 agent steps of 200 ms in 60 s) then holds only one phase of the
    flight (the start, or only steady state), and the residual's learning drifts. One whole
    episode per rollout holds every phase in every update."""
    batch_size: int = 2048
    """PPO minibatch size, samples."""
    learning_rate: float = 3e-4
    """Adam learning rate (constant)."""
    gamma: float = 0.95
    """Discount per agent step (also the reward normaliser's): 0.95 at 200 ms looks about 4 s ahead."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    clip_range: float = 0.2
    """PPO clip range."""
    n_epochs: int = 5
    """Passes over each rollout."""
    vf_coef: float = 0.5
    """Value-loss coefficient."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the (separate) policy and value MLPs."""
    log_std_init: float = -1.0
    """Initial log standard deviation of the Gaussian policy (action units)."""
    zero_init_action: bool | None = None
    """Zero the action layer so the initial mean action is exactly 0 (``None``: in residual modes)."""
    clip_obs: float = 10.0
    """Clip of the normalised observations."""
    norm_reward: bool = True
    """Normalise rewards by a running estimate of the discounted return's std."""
    eval_every: int = 100_000
    """Timesteps between selection evaluations (0: only at the start and the end)."""
    eval_seeds: tuple[int, ...] = SELECTION_SEEDS
    """Fixed selection seeds (disjoint from the held-out reporting seeds)."""
    eval_duration: float | None = None
    """Selection episode length, s (``None``: ``duration``, else the scenario's)."""
    checkpoint_every: int = 100_000
    """Timesteps between checkpoints (0: only at the end)."""
    keep_checkpoints: int = 3
    """Newest checkpoints kept (older ones are deleted)."""
    out_dir: str = "runs/residual_ppo"
    """Run folder."""
    torch_threads: int | None = 1
    """``torch.set_num_threads`` (``None``: torch's default; on 2 cores two torch threads beside the
    env collapse throughput)."""
    env_threads: int = 1
    """Threads that step the training env's swarms (``FormationSim.threads``; the results do not
    depend on it)."""
    device: str = "cpu"
    """Torch device."""
    progress_bar: bool = True
    """Progress on stderr: a tqdm bar on a terminal, plain lines otherwise (steps, rate, ETA, the
    latest selection result)."""
    verbose: int = 0
    """0: the progress bar (or lines) alone; 1: also SB3's table of the logged values on stdout after
    every rollout (the same values always go to ``progress.csv``)."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        for name in ("cost_budget", "lagrangian_lr", "lagrangian_init", "termination_cost"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not (
                    math.isfinite(v) and v >= 0):
                raise ValueError(f"TrainConfig.{name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"action_mode must be one of the core's ACTION_MODES {ACTION_MODES}, "
                             f"got {self.action_mode!r}")
        for name in ("timesteps", "num_envs", "n_steps", "batch_size", "n_epochs", "keep_checkpoints", "env_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"TrainConfig.{name} must be a positive integer, got {v!r}")
        for name in ("eval_every", "checkpoint_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"TrainConfig.{name} must be an integer >= 0, got {v!r}")
        if self.residual_scale is None and self.action_mode in RECIPE_RESIDUAL_SCALE:
            object.__setattr__(self, "residual_scale", RECIPE_RESIDUAL_SCALE[self.action_mode])
        if self.residual_scale is not None and not (math.isfinite(self.residual_scale) and self.residual_scale >= 0):
            raise ValueError(f"residual_scale must be >= 0, got {self.residual_scale!r}")
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        object.__setattr__(self, "eval_seeds", tuple(int(s) for s in self.eval_seeds))
        object.__setattr__(self, "reward", tuple(str(r) for r in self.reward))
        self.reward_changes()  # validates the entries
        if not self.eval_seeds:
            raise ValueError("eval_seeds must not be empty")

    @property
    def residual(self) -> bool:
        """The mode is a residual on the hosted expert (``ActionMode.residual``)."""
        return MODES[self.action_mode].residual

    @property
    def zero_init(self) -> bool:
        return self.residual if self.zero_init_action is None else bool(self.zero_init_action)

    def env_kwargs(self) -> dict[str, Any]:
        """Core keywords and scenario overrides of the training env."""
        kw: dict[str, Any] = {"action_mode": self.action_mode}
        if self.env_threads != 1:
            kw["threads"] = int(self.env_threads)
        if self.agent_dt is not None:
            kw["agent_dt"] = float(self.agent_dt)
        if MODES[self.action_mode].scale is not None and self.residual_scale is not None:
            kw["residual_scale"] = float(self.residual_scale)
        if self.duration is not None:
            kw["duration"] = float(self.duration)
        changes = dict(self.reward_changes())
        if changes:
            kw["reward"] = dataclasses.replace(make_scenario(self.scenario).reward, **changes)
        return kw

    def reward_changes(self) -> list[tuple[str, float]]:
        """``(RewardWeights field, value)`` of :attr:`reward` and :attr:`reward_target`."""
        names = {f.name for f in dataclasses.fields(RewardWeights)}
        out = []
        for item in self.reward:
            name, sep, value = str(item).partition("=")
            if not sep or name.strip() not in names:
                raise ValueError(f"TrainConfig.reward entries are 'field=value' with a field of RewardWeights "
                                 f"{sorted(names)}, got {item!r}")
            try:
                out.append((name.strip(), float(value)))
            except ValueError:
                raise ValueError(f"TrainConfig.reward: {item!r} has no number after '='") from None
        if self.reward_target is not None:
            out.append(("target", float(self.reward_target)))
        return out

    def reward_note(self) -> str:
        """The training-reward changes for a run's first progress line (``""`` when there are none)."""
        changes = " ".join(f"{k}={v:g}" for k, v in self.reward_changes())
        return f"training reward changes {changes} (selection uses the scenario's reward); " if changes else ""

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["net_arch"], d["eval_seeds"], d["reward"] = list(self.net_arch), list(self.eval_seeds), list(self.reward)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise TypeError(f"unknown TrainConfig field(s) {unknown}")
        return cls(**d)


RESUMABLE_FIELDS = frozenset({"timesteps", "eval_every", "checkpoint_every", "keep_checkpoints", "out_dir",
                              "torch_threads", "env_threads", "progress_bar", "verbose", "device"})
"""Fields a resumed run may change; any other difference from the saved config is refused."""


