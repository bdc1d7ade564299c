"""The policies the evaluation harness compares, as data: :class:`PolicySpec` and a registry.

A :class:`PolicySpec` says *what* flies (``kind``) and *through which action interface*
(``action_mode``, ``agent_dt``, ``residual_scale``, extra core keywords); :func:`build_actor`
turns it into a batched actor ``act(obs (B, N, D) float32) -> (B, N, 4)`` for one
:class:`~quadformation_env.envs.core.FormationSim`. The harness
(:mod:`quadformation_env.harness.rl_eval`) builds one env per spec, so specs in different action modes
are compared on the same seeds (and therefore the same noise draws).

==================  ===============  ==========================================================
kind                action mode      what
==================  ===============  ==========================================================
``expert``          wrench, 2 ms     :class:`~quadformation_env.ExpertPolicy` (``gains``:
                                     :class:`~quadformation_env.ExpertGains`, default the
                                     scenario's); in a residual mode it is the zero residual
``gradient``        wrench, 2 ms     :class:`~quadformation_env.control.classical.GradientFormationPolicy`
``velocity_law``    velocity, 100    :class:`~quadformation_env.control.classical.VelocityFormationPolicy`
                    ms               (the learners' action interface)
``hover``           wrench           each vehicle's nominal hover wrench, zero torque
``random``          any              uniform actions in the mode's box, one generator per swarm
                                     seeded by ``(spec.seed, swarm seed)``
``sb3``             the model's      a trained stable-baselines3 model: observations normalised
                                     with its saved ``VecNormalize`` statistics, deterministic
                                     (mean) actions, run in the mode it was trained in
==================  ===============  ==========================================================

Named constructors for the evaluation script: :func:`expert_spec`, :func:`gradient_spec`,
:func:`hover_spec`, :func:`random_spec`, :func:`sb3_spec` (from a run folder written by
:func:`quadformation_env.harness.training.train`). Only the ``sb3`` kind imports stable-baselines3.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium.utils import seeding

from .. import obs_layout as ol
from ..control.classical import GradientFormationPolicy, GradientGains, VelocityFormationPolicy, VelocityLawGains
from ..control.expert import D_VT_HAT
from ..control.gains import ExpertGains
from ..control.policy import ExpertPolicy
from ..dynamics.vehicle import GRAVITY, wrench_to_action
from ..envs.modes import MODES
from .config import TrainConfig
from .models import load_model
from .runs import ObsNormalizer, legacy_model, read_run_config, verify_model_folder

__all__ = [
    "EVALUATE_POLICIES",
    "MARL_POLICIES",
    "POLICY_ALIASES",
    "POLICY_HELP",
    "POLICY_KINDS",
    "SHIPPED_CHECKPOINTS",
    "PolicySpec",
    "build_actor",
    "expert_spec",
    "gradient_spec",
    "hover_spec",
    "random_spec",
    "sb3_spec",
    "trained_spec",
    "velocity_law_spec",
]

EVALUATE_POLICIES = ("expert", "expert_retuned", "residual", "ppo", "hover", "random", "gradient", "velocity_law")
"""The policy names of ``agents/evaluate.py --policies`` besides :data:`MARL_POLICIES`."""
MARL_POLICIES = ("ippo", "mappo", "ppo_lagrangian")
"""The from-scratch learners of ``agents/train_marl.py`` (``--policies``; their folders ``--<algo>-model``)."""
POLICY_ALIASES = {"residual_ppo": "residual"}
"""Other names ``--policies`` accepts, and the policy each one names."""
POLICY_HELP = {
    "expert": "the paper's expert, wrench mode, 2 ms",
    "expert_retuned": "the expert with k_T chosen by a grid search on the selection seeds",
    "residual": "residual PPO on the hosted expert: every --model folder (default: the shipped checkpoint)",
    "ppo": "pure PPO: every --ppo-model folder (skipped without one)",
    "hover": "each vehicle's nominal hover wrench",
    "random": "uniform actions in the action box",
    "gradient": "the classical gradient formation baseline",
    "velocity_law": "a memoryless proportional law in the learners' velocity mode",
    "ippo": "IPPO run folders of agents/train_marl.py (--ippo-model; default: the shipped checkpoint)",
    "mappo": "MAPPO run folders (--mappo-model; default: the shipped checkpoint)",
    "ppo_lagrangian": "PPO-Lagrangian run folders (--ppo-lagrangian-model; default: the shipped checkpoint)",
}
"""One line per name of :data:`EVALUATE_POLICIES` and :data:`MARL_POLICIES`."""
SHIPPED_CHECKPOINTS = {
    "residual": "residual_velocity_randomized_mismatch",
    "ippo": "ippo_paper",
    "mappo": "mappo_paper",
    "ppo_lagrangian": "ppo_lagrangian_paper",
}
"""Policy -> its default model folder under ``agents/checkpoints/`` of a source checkout."""

@dataclass(frozen=True, eq=False)
class PolicySpec:
    """One policy to evaluate (see the module docstring for the kinds).

    Attributes:
        kind: ``"expert"``, ``"gradient"``, ``"hover"``, ``"random"`` or ``"sb3"``.
        label: Name in tables and figures (default: ``kind``).
        action_mode: The core's action mode the policy acts through.
        agent_dt: Agent step, s (``None``: the core's default for the mode: ``control_dt`` =
            2 ms in wrench mode, 20 ms in residual modes).
        residual_scale: Residual gain of the residual modes (``None``: the core's default).
        gains: ``ExpertGains`` (``expert``; also the hosted expert's gains in residual modes)
            or ``GradientGains`` (``gradient``) or ``VelocityLawGains`` (``velocity_law``); ``None``: defaults.
        model_dir: A model folder (``sb3``; :mod:`quadformation_env.harness.runs`: ``policy.pt``,
            ``normalizer.npz``, ``config.json``, ``manifest.json``).
        model: An in-memory ``(sb3_model, ObsNormalizer | None)`` pair instead of
            ``model_dir`` (the training callback uses this).
        seed: Seed of the ``random`` kind (combined with each swarm's seed).
        observe_time: Whether an ``sb3`` model sees the clock column of the observation
            (``False`` for models trained with it removed, ``TrainConfig.observe_time``).
        env_kwargs: More ``FormationSim`` keywords or scenario overrides for this policy's env
            (e.g. a safety-layer switch once the core has one).
        trust_pickle: Also load a ``model_dir`` of the earlier pickle format (``model.zip``,
            ``vecnormalize.pkl``). Unsafe: unpickling runs any code the files hold.
    """

    kind: str
    label: str = ""
    action_mode: str = "wrench"
    agent_dt: float | None = None
    residual_scale: float | None = None
    gains: Any = None
    model_dir: str | None = None
    model: Any = None
    seed: int = 0
    observe_time: bool = True
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    trust_pickle: bool = False

    def __post_init__(self) -> None:
        if self.kind not in POLICY_KINDS:
            raise ValueError(f"unknown policy kind {self.kind!r}; kinds are {sorted(POLICY_KINDS)}")
        if not self.label:
            object.__setattr__(self, "label", self.kind)
        if self.kind == "sb3" and self.model is None and self.model_dir is None:
            raise ValueError("a PolicySpec of kind 'sb3' needs model_dir= (a run folder) or model=(model, normalizer)")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))

    def core_kwargs(self) -> dict[str, Any]:
        """Keywords of the policy's env: action mode, agent step, residual scale, hosted gains, extras."""
        kw: dict[str, Any] = {"action_mode": self.action_mode}
        if self.agent_dt is not None:
            kw["agent_dt"] = float(self.agent_dt)
        mode = MODES[self.action_mode]
        if mode.scale is not None and self.residual_scale is not None:
            kw["residual_scale"] = float(self.residual_scale)
        if mode.hosts_expert and isinstance(self.gains, ExpertGains):
            kw["expert_gains"] = self.gains
        kw.update(self.env_kwargs)
        return kw

    def describe(self) -> dict[str, Any]:
        """A JSON-friendly description (gains as their non-default fields)."""
        gains = None
        if self.gains is not None:
            base = type(self.gains)()
            gains = {f.name: getattr(self.gains, f.name) for f in dataclasses.fields(self.gains)
                     if getattr(self.gains, f.name) != getattr(base, f.name)}
        return {"kind": self.kind, "label": self.label, "action_mode": self.action_mode, "agent_dt": self.agent_dt,
                "residual_scale": self.residual_scale, "gains": gains, "model_dir": self.model_dir,
                "seed": self.seed, "observe_time": self.observe_time,
                "env_kwargs": {k: repr(v) if not isinstance(v, (int, float, str, bool)) else v
                               for k, v in self.env_kwargs.items()}}


# ---------------------------------------------------------------------------------------------
# Actors
# ---------------------------------------------------------------------------------------------
class CoreView:
    """The minimal env facade (``.core``) the expert and classical policies are built on."""

    def __init__(self, core) -> None:
        self.core = core


class _Constant:
    def __init__(self, action: np.ndarray) -> None:
        self.action = np.asarray(action, dtype=np.float32)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self.action, obs.shape[:2] + (4,)).copy()


class _Random:
    """Uniform actions in ``[-1, 1]^dim``; swarm ``b``'s generator is seeded by ``(seed, swarm_seeds[b])``."""

    def __init__(self, seed: int, swarm_seeds, dim: int = 4) -> None:
        self.seed = int(seed)
        self.swarm_seeds = [int(s) for s in swarm_seeds]
        self.dim = int(dim)
        self.reset()

    def reset(self) -> None:
        self.rngs = [np.random.default_rng([self.seed, s]) for s in self.swarm_seeds]

    def act(self, obs: np.ndarray) -> np.ndarray:
        n = obs.shape[1]
        return np.stack([g.uniform(-1.0, 1.0, (n, self.dim)) for g in self.rngs]).astype(np.float32)


class _Wrapped:
    """``ExpertPolicy`` / ``GradientFormationPolicy`` / ``VelocityFormationPolicy`` behind the actor interface."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def reset(self) -> None:
        self.policy.reset()

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.policy.act(obs)

    def target_velocity_estimate(self) -> np.ndarray | None:
        """``(B, N, 3)`` m/s, the expert's target-velocity estimate of its last call (``None``: no estimator)."""
        if not isinstance(self.policy, ExpertPolicy):
            return None
        return self.policy.diagnostics[..., D_VT_HAT : D_VT_HAT + 3]


class SB3Actor:
    """A stable-baselines3 model flying every agent (parameter sharing: rows ``b N + i``).

    With ``observe_time=False`` the clock column (``obs_layout.TIME``) is removed from the
    observation before the model sees it, as the training adapter removed it. A centralised-critic
    model (MAPPO, :class:`~quadformation_env.harness.marl.CentralCriticPolicy`) flies on the own
    observation alone: its actor (``policy.act_own``) with the first ``actor_obs_dim`` columns of
    the normaliser; the global state its critic was trained on is never needed.
    """

    def __init__(self, model, normalizer: ObsNormalizer | None, obs_dim: int, observe_time: bool = True) -> None:
        shape = tuple(model.observation_space.shape)
        want = obs_dim - (0 if observe_time else 1)
        self.own_dim = getattr(getattr(model, "policy", None), "actor_obs_dim", None)  # MAPPO only
        if self.own_dim is not None:  # the actor's columns of [own observation, global state]
            shape = (int(self.own_dim),)
            if normalizer is not None and normalizer.mean.shape[-1] > self.own_dim:
                normalizer = dataclasses.replace(normalizer, mean=normalizer.mean[..., : self.own_dim],
                                                 var=normalizer.var[..., : self.own_dim])
        if shape != (want,):
            raise ValueError(
                f"the model observes {shape} but this env's observation is ({want},) as the model "
                "was trained to see it: it was trained in another action mode or scenario (residual modes add the "
                "expert's 4 numbers)"
            )
        self.model = model
        self.normalizer = normalizer
        self.observe_time = bool(observe_time)

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        b, n, d = obs.shape
        rows = obs.reshape(b * n, d)
        if not self.observe_time:
            rows = np.delete(rows, ol.TIME, axis=1)
        if self.normalizer is not None:
            rows = self.normalizer(rows)
        if self.own_dim is not None:
            return self.model.policy.act_own(rows).astype(np.float32).reshape(b, n, -1)
        act, _ = self.model.predict(rows, deterministic=True)
        return np.asarray(act, dtype=np.float32).reshape(b, n, -1)


def _law(kind: str, policy_cls, gains_cls) -> Callable:
    """The actor builder of a policy class that takes ``(env, gains=)``, checking the gains' type."""

    def build(spec: PolicySpec, core, seeds) -> _Wrapped:
        gains = spec.gains
        if gains is not None and not isinstance(gains, gains_cls):
            raise TypeError(f"{kind} gains must be {gains_cls.__name__}, got {type(gains).__name__}")
        return _Wrapped(policy_cls(CoreView(core), gains=gains))

    return build


def _hover(spec: PolicySpec, core, seeds) -> _Constant:
    if core.action_mode != "wrench":
        raise ValueError("the hover policy acts in action_mode='wrench'")
    p = core.params
    w = np.zeros((core.n, 4))
    w[:, 0] = p["mass"][0] * GRAVITY
    return _Constant(np.clip(wrench_to_action(w, p["f_max"][0], p["tau_max"][0]), -1.0, 1.0))


def _random(spec: PolicySpec, core, seeds) -> _Random:
    return _Random(spec.seed, seeds, core.action_dim)


def _sb3(spec: PolicySpec, core, seeds) -> SB3Actor:
    if spec.model is not None:
        model, normalizer = spec.model
    else:
        model, normalizer, _ = load_model(spec.model_dir, trust_pickle=spec.trust_pickle)
    return SB3Actor(model, normalizer, core.obs_dim, spec.observe_time)


POLICY_KINDS: dict[str, Callable] = {
    "expert": _law("expert", ExpertPolicy, ExpertGains),
    "gradient": _law("gradient", GradientFormationPolicy, GradientGains),
    "velocity_law": _law("velocity_law", VelocityFormationPolicy, VelocityLawGains),
    "hover": _hover,
    "random": _random,
    "sb3": _sb3,
}
"""kind -> builder ``(spec, core, swarm_seeds) -> actor`` (``actor.reset()``, ``actor.act(obs)``)."""


def build_actor(spec: PolicySpec, core, seeds) -> Any:
    """The batched actor of ``spec`` for ``core`` (whose swarm ``b`` was seeded with ``seeds[b]``)."""
    return POLICY_KINDS[spec.kind](spec, core, seeds)


# ---------------------------------------------------------------------------------------------
# Named specs
# ---------------------------------------------------------------------------------------------
def expert_spec(gains: ExpertGains | None = None, label: str = "expert", **kw) -> PolicySpec:
    """The expert through the wrench action at the scenario's ``control_dt`` (2 ms in ``paper``)."""
    return PolicySpec("expert", label=label, action_mode="wrench", gains=gains, **kw)


def velocity_law_spec(gains: VelocityLawGains | None = None, label: str = "velocity_law", **kw) -> PolicySpec:
    """The memoryless proportional law in the ``velocity`` mode at the learners' 100 ms agent step."""
    return PolicySpec("velocity_law", label=label, action_mode="velocity", agent_dt=0.1, gains=gains, **kw)


def gradient_spec(gains: GradientGains | None = None, label: str = "gradient", **kw) -> PolicySpec:
    """The classical gradient-formation baseline (wrench mode, no barrier)."""
    return PolicySpec("gradient", label=label, action_mode="wrench", gains=gains, **kw)


def hover_spec(label: str = "hover", **kw) -> PolicySpec:
    """Constant hover wrench (wrench mode)."""
    return PolicySpec("hover", label=label, action_mode="wrench", **kw)


def random_spec(label: str = "random", seed: int = 0, action_mode: str = "wrench", **kw) -> PolicySpec:
    """Uniform random actions (wrench mode by default)."""
    return PolicySpec("random", label=label, seed=seed, action_mode=action_mode, **kw)


def sb3_spec(model_dir: str | os.PathLike, label: str | None = None, **kw) -> PolicySpec:
    """A trained model from a run folder (``runs/x``, ``runs/x/best`` or a checkpoint folder).

    The action mode, agent step, residual scale and whether the model sees the clock come
    from the run's ``config.json``, so the model flies the interface it was trained on. The
    default label is ``residual`` in a residual mode, else the run's ``algo`` (``ippo``,
    ``mappo``, ``ppo_lagrangian``; ``ppo`` for a run without one).

    The folder is verified here (:func:`~quadformation_env.harness.runs.verify_model_folder`), so a
    missing, altered or earlier-format model is refused before anything flies; ``trust_pickle=True``
    (a keyword of ``kw``) admits the earlier pickle format.
    """
    model_dir = os.fspath(model_dir)
    if not (kw.get("trust_pickle") and legacy_model(model_dir)):
        verify_model_folder(model_dir)
    cfg = read_run_config(model_dir)
    mode = cfg.get("action_mode", "residual")
    scaled = MODES[mode].scale is not None
    return PolicySpec(
        "sb3", label=label or ("residual" if MODES[mode].residual else cfg.get("algo") or "ppo"), action_mode=mode,
        agent_dt=cfg.get("agent_dt"), residual_scale=cfg.get("residual_scale") if scaled else None,
        observe_time=bool(cfg.get("observe_time", True)), model_dir=model_dir, **kw,
    )


def trained_spec(config: TrainConfig, model=None, model_dir: str | None = None, label: str = "policy") -> PolicySpec:
    """The evaluation spec of a model trained with ``config`` (an in-memory ``(model, normalizer)``
    pair, or a model folder): the interface it was trained on (action mode, agent step, residual
    scale, whether it sees the clock)."""
    return PolicySpec("sb3", label=label, action_mode=config.action_mode, agent_dt=config.agent_dt,
                      residual_scale=config.residual_scale if MODES[config.action_mode].scale is not None else None,
                      observe_time=config.observe_time, model=model, model_dir=model_dir)


def seeded_generators(seeds) -> list[np.random.Generator]:
    """One Gymnasium generator per swarm seed, as ``parallel_env().reset(seed=s)`` draws them."""
    return [seeding.np_random(int(s))[0] for s in seeds]
