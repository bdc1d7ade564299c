"""SB3 models of a model folder: built from the run's configuration, given the folder's weights.

:func:`make_model` builds a fresh model of a :class:`~quadformation_env.harness.config.TrainConfig`;
:func:`load_model` (evaluation) and :func:`load_checkpoint` (resuming) rebuild one and load a
verified model folder (:mod:`quadformation_env.harness.runs`) into it, so nothing is unpickled;
:func:`convert_legacy_folder` rewrites a trusted folder of the earlier pickle format.

stable-baselines3 and torch (the ``rl`` extra) are imported inside the functions.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Any

from .. import obs_layout as ol
from .config import TrainConfig
from .marl import algo_class
from .runs import (
    CONFIG_FILE,
    LEGACY_FILES,
    NORMALIZER_FILE,
    STATE_FILE,
    CheckpointError,
    ObsNormalizer,
    _apply_model_state,
    _legacy_files,
    _load_normalizer,
    _load_weights,
    legacy_model,
    make_vecnormalize,
    read_run_config,
    read_run_json,
    require_sb3,
    save_model_folder,
    verify_checkpoint,
    verify_model_folder,
)

__all__ = ["convert_legacy_folder", "load_checkpoint", "load_model", "make_model", "zero_action_net"]


def zero_action_net(model) -> None:
    """Zero the weights and bias of the policy's action layer (mean action exactly 0)."""
    import torch

    with torch.no_grad():
        model.policy.action_net.weight.zero_()
        model.policy.action_net.bias.zero_()


def make_model(config: TrainConfig, venv):
    """A fresh model of ``config.algo`` for ``venv`` with ``config``'s hyper-parameters (action layer
    zeroed if asked): SB3 ``PPO`` with the ``MlpPolicy`` (``ippo``) or
    :class:`~quadformation_env.harness.marl.CentralCriticPolicy` (``mappo``), or
    :class:`~quadformation_env.harness.marl.PPOLagrangian` (``ppo_lagrangian``)."""
    arch = list(config.net_arch)
    policy: Any = "MlpPolicy"
    policy_kwargs: dict[str, Any] = {"net_arch": {"pi": arch, "vf": arch}, "log_std_init": config.log_std_init}
    extra: dict[str, Any] = {}
    leader_column = ol.LEADER - (0 if config.observe_time else 1)  # (the clock column precedes it)
    if config.algo == "mappo":
        from .marl import CentralCriticPolicy  # needs torch: imported when a model is built

        policy = CentralCriticPolicy
        policy_kwargs["actor_obs_dim"] = int(venv.get_attr("own_obs_dim")[0])
        if config.role_features:
            policy_kwargs["leader_column"] = leader_column
    elif config.role_features:
        from .marl import RoleFeatures

        policy_kwargs["features_extractor_class"] = RoleFeatures
        policy_kwargs["features_extractor_kwargs"] = {"leader_column": leader_column}
    if config.algo == "ppo_lagrangian":
        extra = {"cost_budget": config.cost_budget, "lagrangian_lr": config.lagrangian_lr,
                 "lagrangian_init": config.lagrangian_init, "termination_cost": config.termination_cost,
                 "episode_steps": int(venv.get_attr("max_steps")[0])}
    with warnings.catch_warnings():  # a last, shorter minibatch is the recipe's: see minibatch_note
        warnings.filterwarnings("ignore", message="You have specified a mini-batch size", category=UserWarning)
        model = algo_class(config.algo)(
            policy, venv, learning_rate=config.learning_rate, n_steps=config.n_steps, batch_size=config.batch_size,
            n_epochs=config.n_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda, clip_range=config.clip_range,
            ent_coef=config.ent_coef, vf_coef=config.vf_coef, max_grad_norm=config.max_grad_norm,
            policy_kwargs=policy_kwargs, seed=config.seed, device=config.device, verbose=0, **extra,
        )
    if config.zero_init:
        zero_action_net(model)
    return model


def _load_config(path: str):
    """The ``TrainConfig`` of a verified model folder."""
    cpath = os.path.join(path, CONFIG_FILE)
    d = read_run_json(cpath, dict)
    try:
        return TrainConfig.from_dict(d)
    except (TypeError, ValueError, KeyError, AttributeError) as exc:
        raise CheckpointError(f"{cpath!r} is corrupt ({exc}); refusing to load the model") from None


def _spaces_env(config):
    """A one-swarm SB3 adapter of ``config``'s training env: the spaces a model is rebuilt on."""
    from ..wrappers.sb3 import SB3VecEnv

    return SB3VecEnv(1, config.scenario, observe_time=config.observe_time, global_state=config.algo == "mappo",
                     **config.env_kwargs())


def _warn_pickle(path: str) -> None:
    warnings.warn(f"loading {path!r} from the earlier pickle format with trust_pickle=True: unpickling runs any "
                  "code the files hold; do this only for folders you made or trust", UserWarning, stacklevel=3)


def _load_legacy(model_dir: str, device: str):
    """``(model, ObsNormalizer | None, config dict)`` of an earlier-format folder (unpickles it)."""
    import pickle

    _warn_pickle(model_dir)
    config = read_run_config(model_dir)
    model = algo_class(config.get("algo")).load(os.path.join(model_dir, LEGACY_FILES[0]), device=device)
    vpath = os.path.join(model_dir, LEGACY_FILES[1])
    normalizer = None
    if os.path.isfile(vpath):
        with open(vpath, "rb") as fh:
            normalizer = ObsNormalizer.from_vecnormalize(pickle.load(fh))  # noqa: S301 - trust_pickle=True
    return model, normalizer, config


def load_model(model_dir: str | os.PathLike, device: str = "cpu", trust_pickle: bool = False):
    """``(model, ObsNormalizer | None, config dict)`` of a model folder (for evaluation).

    The folder is verified (:func:`verify_model_folder`), the model rebuilt from its
    ``config.json`` (:func:`~quadformation_env.harness.training.make_model` on a one-swarm env of
    that configuration) and its weights loaded into it; nothing is unpickled.

    Args:
        trust_pickle: Also load a folder of the earlier pickle format (``model.zip``,
            ``vecnormalize.pkl``). Unsafe: unpickling runs whatever code the files hold.

    Raises:
        LegacyModelError: An earlier-format folder without ``trust_pickle``.
        CheckpointError: A missing, garbled, truncated, altered or mismatched file.
    """
    require_sb3()
    model_dir = os.fspath(model_dir)
    if trust_pickle and legacy_model(model_dir):
        return _load_legacy(model_dir, device)
    manifest = verify_model_folder(model_dir)
    config = _load_config(model_dir)
    arrays = _load_normalizer(model_dir)
    weights = _load_weights(model_dir, device)
    try:
        venv = _spaces_env(config)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{os.path.join(model_dir, CONFIG_FILE)!r} describes no env this package builds "
                              f"({exc}); refusing to load the model") from None
    try:
        with warnings.catch_warnings():  # one swarm's rollout buffer need not be a multiple of the minibatch
            warnings.filterwarnings("ignore", message="You have specified a mini-batch size", category=UserWarning)
            model = make_model(dataclasses.replace(config, device=device), venv)
    finally:
        venv.close()
    _apply_model_state(model, weights, manifest, model_dir, with_optim=False)
    normalizer = ObsNormalizer.from_arrays(arrays)
    if normalizer is not None and normalizer.mean.shape != model.observation_space.shape:
        raise CheckpointError(f"{os.path.join(model_dir, NORMALIZER_FILE)!r} holds statistics of "
                              f"{normalizer.mean.shape[0]} observation columns, the model reads "
                              f"{model.observation_space.shape[0]}; refusing to load it")
    return model, normalizer, config.to_dict()


def load_checkpoint(path: str, venv, config, device: str = "cpu"):
    """``(model, vecnormalize, state)`` of a verified checkpoint, ``venv`` wrapped by its statistics.

    The model is rebuilt from ``config`` (the run's, :func:`~quadformation_env.harness.training.make_model`)
    and given the checkpoint's weights, optimiser state and step count; nothing is unpickled.
    """
    state = verify_checkpoint(path)
    manifest = verify_model_folder(path)
    vn = make_vecnormalize(venv, _load_normalizer(path))
    weights = _load_weights(path, device)
    model = make_model(config, vn)
    _apply_model_state(model, weights, manifest, path, with_optim=True)
    return model, vn, state


def convert_legacy_folder(path: str | os.PathLike, keep_pickle: bool = False) -> dict[str, Any]:
    """Rewrite an earlier-format model folder (``model.zip``, ``vecnormalize.pkl``) in the current
    format, in place; return the new manifest. This unpickles the old files: call it only on a
    folder you trust. The policy's actions are unchanged (the same weights and statistics).

    A ``selection.json``, ``state.json`` or ``timing.json`` beside the model is kept (its old
    ``files`` records dropped) and hashed in the manifest; ``config.json`` is the folder's or the
    nearest one up (a checkpoint: its ``state.json``'s ``config``).
    """
    import pickle

    from .marl import algo_class
    require_sb3()
    path = os.fspath(path)
    if not _legacy_files(path) or LEGACY_FILES[0] not in _legacy_files(path):
        raise CheckpointError(f"{path!r} holds no {LEGACY_FILES[0]} to convert")
    state_path = os.path.join(path, STATE_FILE)
    state = read_run_json(state_path, dict) if os.path.isfile(state_path) else None
    cfg = state["config"] if state is not None and isinstance(state.get("config"), dict) else read_run_config(path)
    config = TrainConfig.from_dict(cfg)
    _warn_pickle(path)
    model = algo_class(config.algo).load(os.path.join(path, LEGACY_FILES[0]), device="cpu")
    vpath = os.path.join(path, LEGACY_FILES[1])
    with open(vpath, "rb") as fh:
        vn = pickle.load(fh)  # noqa: S301 - the caller trusts this folder
    extra = {}
    for name in ("selection.json", STATE_FILE, "timing.json"):
        p = os.path.join(path, name)
        if os.path.isfile(p):
            doc = read_run_json(p, dict)
            doc.pop("files", None)
            extra[name] = doc
    if state is not None:
        extra[STATE_FILE]["num_timesteps"] = int(model.num_timesteps)
    manifest = save_model_folder(model, vn, config.to_dict(), path, extra=extra)
    if not keep_pickle:
        for name in LEGACY_FILES:
            if os.path.isfile(os.path.join(path, name)):
                os.remove(os.path.join(path, name))
    return manifest
