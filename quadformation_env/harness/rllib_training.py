"""Multi-agent PPO (Ray RLlib, new API stack) on the batched core, with the SB3 path's recipe.

>>> from quadformation_env.harness.training import TrainConfig
>>> from quadformation_env.harness.rllib_training import train_rllib
>>> res = train_rllib(TrainConfig(timesteps=10**6, out_dir="runs/rllib0"), num_env_runners=1)  # doctest: +SKIP

Ray is imported inside the functions (the ``ray`` extra); importing this module needs neither
Ray nor torch.

The setup
=========

* Env: :class:`~quadformation_env.wrappers.rllib.SwarmMultiAgentEnv`. Each of the
  ``num_env_runners`` env runners (Ray actors, one CPU each) steps ``num_envs /
  num_env_runners`` swarms in one compiled call per env step; with ``num_env_runners = 0``
  the driver samples alone. Every agent maps to one shared RLModule (``"shared"``).
* One iteration is one PPO rollout and update: ``n_steps * num_envs * N`` agent-steps
  (``count_steps_by="agent_steps"``), each runner sampling one whole episode of its swarms
  (``n_steps`` = 300 agent steps of 200 ms in the recipe), as the SB3 path's rollout holds one
  episode of every training swarm.
* PPO: the :class:`~quadformation_env.harness.training.TrainConfig` fields map one to one
  (``learning_rate`` -> ``lr``, ``gae_lambda`` -> ``lambda_``, ``clip_range`` -> ``clip_param``,
  ``n_epochs`` -> ``num_epochs``, ``batch_size`` -> ``minibatch_size``, ``max_grad_norm`` ->
  ``grad_clip``, ``vf_coef``, ``ent_coef``, ``gamma``); no KL penalty (SB3 has none);
  separate ``net_arch`` tanh MLPs for policy and value; a state-independent log standard
  deviation starting at ``log_std_init``; in residual modes the action layer is zeroed, so
  the initial mean action is the zero residual (the expert).
* Observations: normalised by :class:`~quadformation_env.wrappers.rllib.SharedMeanStdFilter`
  (one running mean and std for all agents, clipped at ``clip_obs``). Rewards are the core's,
  not normalised (RLlib standardises the advantages per batch; ``norm_reward`` is not used).

What a run folder holds
=======================

================================  ==========================================================
``config.json``                   the :class:`~quadformation_env.harness.training.TrainConfig`
``rllib.json``                    the RLlib settings (``num_env_runners``, Ray and RLlib versions)
``progress.csv``                  one row per iteration: timesteps, iteration, wall time,
                                  agent-steps/s, sampling and learning time, episode return,
                                  and the ``eval/`` selection metrics when evaluated
``evaluations.json``              every selection evaluation (as the SB3 path's)
``best/``                         the best policy on the selection seeds, exported in the SB3
                                  path's form (``model.zip``, ``vecnormalize.pkl``,
                                  ``config.json``, ``selection.json``): ``agents/evaluate.py
                                  --model RUN/best`` flies it
``final/``                        the last policy in the same form
``checkpoints/iter_<k>/``         RLlib's checkpoint of the whole algorithm after iteration
                                  ``k`` plus ``state.json`` (iteration, timesteps)
``timing.json``                   wall time, evaluation time, agent-steps/s
================================  ==========================================================

``train_rllib(config, resume=True)`` restores the newest checkpoint (learner, optimiser,
observation statistics and the iteration count) and continues from its iteration and step
count; ``progress.csv`` and ``evaluations.json`` are cut back to that step.
"""

from __future__ import annotations

import csv
import functools
import math
import os
import shutil
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..scenarios import make_scenario
from .policies import trained_spec
from .rl_eval import common_metric_dt, run_policy, selection_key, stored_selection_key
from .runs import (
    CONFIG_FILE,
    CheckpointError,
    ObsNormalizer,
    RunLock,
    mkdtemp,
    read_run_json,
    replace_dir,
    save_model_folder,
    tree_records,
    verify_tree,
    write_json,
)
from .training import EVAL_FIELDS, TrainConfig, check_settings, open_run, selection_row

__all__ = ["RLLIB_FILE", "RLlibResult", "TorchActor", "build_ppo_config", "current_policy", "export_policy",
           "init_ray", "latest_rllib_checkpoint", "train_rllib", "verify_rllib_checkpoint"]

RLLIB_FILE = "rllib.json"
STATE_FILE = "state.json"
RAY_EXTRA_HINT = 'RLlib training needs Ray RLlib and torch, the "ray" extra: pip install "quadformation_env[ray]"'


def init_ray(address: str | None = None, num_cpus: int | None = None, **kwargs) -> None:
    """Connect to Ray (:func:`quadformation_env.harness.distributed.connect_ray`): ``None`` or
    ``"local"`` starts a local instance (``num_cpus`` CPUs, default all); ``"auto"`` or
    ``"host:port"`` / ``"ray://..."`` joins an existing cluster, and an address that accepts no
    connection is refused within about 30 s. A running connection is kept."""
    from .distributed import connect_ray

    connect_ray(address, num_cpus, **kwargs)


def _swarms_per_runner(config: TrainConfig, num_env_runners: int) -> int:
    runners = max(1, num_env_runners)
    if config.num_envs % runners:
        raise ValueError(f"num_envs = {config.num_envs} swarms do not split evenly over {runners} env runners")
    return config.num_envs // runners


def build_ppo_config(config: TrainConfig, num_env_runners: int = 1):
    """RLlib's ``PPOConfig`` of a :class:`TrainConfig` (module docstring)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from ..wrappers.rllib import POLICY_ID, SharedMeanStdFilter, SwarmMultiAgentEnv, env_config

    swarms = _swarms_per_runner(config, num_env_runners)
    n = make_scenario(config.scenario).n
    rollout = config.n_steps * config.num_envs * n  # agent-steps per iteration
    clip = float(config.clip_obs)

    def connector(env=None, spaces=None, device=None):
        return SharedMeanStdFilter(clip_by_value=clip)

    model = DefaultModelConfig(fcnet_hiddens=list(config.net_arch), fcnet_activation="tanh",
                               vf_share_layers=False, free_log_std=True)
    return (
        PPOConfig()
        .environment(SwarmMultiAgentEnv, env_config=env_config(config, num_swarms=swarms))
        .multi_agent(policies={POLICY_ID}, policy_mapping_fn=_to_shared, count_steps_by="agent_steps")
        .env_runners(num_env_runners=num_env_runners, rollout_fragment_length=rollout // max(1, num_env_runners),
                     batch_mode="truncate_episodes", env_to_module_connector=connector,
                     num_cpus_per_env_runner=1)
        .training(train_batch_size_per_learner=rollout, minibatch_size=config.batch_size,
                  num_epochs=config.n_epochs, lr=config.learning_rate, gamma=config.gamma,
                  lambda_=config.gae_lambda, clip_param=config.clip_range, vf_loss_coeff=config.vf_coef,
                  entropy_coeff=config.ent_coef, grad_clip=config.max_grad_norm, grad_clip_by="global_norm",
                  use_kl_loss=False, kl_coeff=0.0, vf_clip_param=math.inf)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={POLICY_ID: RLModuleSpec(model_config=model)}))
        .callbacks(on_algorithm_init=functools.partial(_on_algorithm_init, log_std_init=float(config.log_std_init),
                                                       zero_init=bool(config.zero_init)))
        .debugging(seed=config.seed, log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=config.num_envs * n)
    )


def _to_shared(agent_id, *args, **kwargs):
    from ..wrappers.rllib import POLICY_ID

    return POLICY_ID


def _module(algo):
    from ..wrappers.rllib import POLICY_ID

    return algo.learner_group._learner.module[POLICY_ID]


def _on_algorithm_init(*, algorithm, log_std_init: float, zero_init: bool, **kwargs) -> None:
    """RLlib's ``on_algorithm_init`` callback: set the initial log std to ``log_std_init`` and
    (``zero_init``) zero the action layer, then push the weights to the env runners. A restored
    checkpoint overwrites both afterwards."""
    import torch

    mod = _module(algorithm)
    with torch.no_grad():
        mod.pi.log_std.fill_(log_std_init)
        if zero_init:
            last = mod.pi.net.mlp[-1]
            last.weight.zero_()
            last.bias.zero_()
    algorithm.env_runner_group.sync_weights(from_worker_or_learner_group=algorithm.learner_group, inference_only=True)


class TorchActor:
    """The deterministic policy of an RLlib PPO module: ``tanh`` MLP -> mean action, clipped to [-1, 1].

    ``predict(obs (R, D) float32 normalised, deterministic=True) -> (actions (R, A), None)``
    and ``observation_space`` are what :class:`~quadformation_env.harness.policies.SB3Actor`
    uses, so the evaluation harness flies it as an in-memory ``model``.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]], log_std: np.ndarray) -> None:
        from gymnasium import spaces

        self.layers = [(np.asarray(w, np.float32), np.asarray(b, np.float32)) for w, b in layers]
        self.log_std = np.asarray(log_std, np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.layers[0][0].shape[1],), np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True):
        x = np.asarray(obs, np.float32)
        for k, (w, b) in enumerate(self.layers):
            x = x @ w.T + b
            if k < len(self.layers) - 1:
                x = np.tanh(x)
        return np.clip(x, -1.0, 1.0), None


def _actor_and_value(algo):
    mod = _module(algo)
    sd = {k: v.detach().cpu().numpy() for k, v in mod.state_dict().items()}
    enc = sorted({int(k.split(".")[4]) for k in sd if k.startswith("encoder.actor_encoder.net.mlp.")})
    layers = [(sd[f"encoder.actor_encoder.net.mlp.{i}.weight"], sd[f"encoder.actor_encoder.net.mlp.{i}.bias"])
              for i in enc]
    head = sorted({int(k.split(".")[3]) for k in sd if k.startswith("pi.net.mlp.")})
    layers += [(sd[f"pi.net.mlp.{i}.weight"], sd[f"pi.net.mlp.{i}.bias"]) for i in head]
    venc = sorted({int(k.split(".")[4]) for k in sd if k.startswith("encoder.critic_encoder.net.mlp.")})
    value = [(sd[f"encoder.critic_encoder.net.mlp.{i}.weight"], sd[f"encoder.critic_encoder.net.mlp.{i}.bias"])
             for i in venc]
    value += [(sd["vf.net.mlp.0.weight"], sd["vf.net.mlp.0.bias"])]
    return TorchActor(layers, sd["pi.log_std"]), value


def _normalizer(algo) -> ObsNormalizer:
    from ..wrappers.rllib import obs_normalizer

    state = algo.env_runner_group.local_env_runner._env_to_module.get_state()
    filt = next(v for k, v in state.items() if "SharedMeanStdFilter" in k or "shared" in v)
    return obs_normalizer(filt)


def current_policy(algo) -> tuple[TorchActor, ObsNormalizer]:
    """The learner's current policy and the merged observation statistics."""
    return _actor_and_value(algo)[0], _normalizer(algo)


def export_policy(algo, config: TrainConfig, folder: str, extra: dict | None = None) -> str:
    """Write the current policy into ``folder`` as a model folder of the SB3 path
    (:mod:`quadformation_env.harness.runs`): an SB3 PPO ``MlpPolicy`` with the RLlib weights, the
    observation statistics as ``VecNormalize``'s (``epsilon = 0``), ``config.json``, (``extra``)
    ``selection.json`` and the manifest. Needs stable-baselines3 (the ``rl`` extra). Returns ``folder``."""
    import torch
    from stable_baselines3 import PPO

    from ..wrappers.sb3 import SB3VecEnv

    actor, value = _actor_and_value(algo)
    norm = _normalizer(algo)
    venv = SB3VecEnv(1, config.scenario, observe_time=config.observe_time, **config.env_kwargs())
    arch = list(config.net_arch)
    model = PPO("MlpPolicy", venv, policy_kwargs={"net_arch": {"pi": arch, "vf": arch},
                                                  "log_std_init": config.log_std_init}, seed=config.seed, device="cpu")
    pol = model.policy
    pi_lin = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    vf_lin = [m for m in pol.mlp_extractor.value_net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for lin, (w, b) in zip([*pi_lin, pol.action_net], actor.layers, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        for lin, (w, b) in zip([*vf_lin, pol.value_net], value, strict=True):
            lin.weight.copy_(torch.as_tensor(w))
            lin.bias.copy_(torch.as_tensor(b))
        pol.log_std.copy_(torch.as_tensor(actor.log_std))
    arrays = {"obs_mean": norm.mean.copy(), "obs_var": norm.var.copy(), "obs_count": np.float64(1.0),
              "ret_mean": np.float64(0.0), "ret_var": np.float64(1.0), "ret_count": np.float64(1.0),
              "clip_obs": np.float64(norm.clip_obs), "clip_reward": np.float64(10.0),
              "gamma": np.float64(config.gamma), "epsilon": np.float64(norm.epsilon), "norm_obs": np.bool_(True),
              "norm_reward": np.bool_(False)}
    os.makedirs(folder, exist_ok=True)
    save_model_folder(model, arrays, config.to_dict(), folder,
                      extra={"selection.json": extra} if extra is not None else None)
    venv.close()
    return folder


# ---------------------------------------------------------------------------------------------
# Run folders
# ---------------------------------------------------------------------------------------------
def _checkpoint_dirs(root: str) -> list[tuple[int, str]]:
    if not os.path.isdir(root):
        return []
    out = [(int(name[5:]), os.path.join(root, name)) for name in os.listdir(root)
           if name.startswith("iter_") and name[5:].isdigit() and os.path.isfile(os.path.join(root, name, STATE_FILE))]
    return sorted(out)


def latest_rllib_checkpoint(out_dir: str) -> str | None:
    """The newest complete ``checkpoints/iter_<k>`` of an RLlib run (``None`` if there is none)."""
    dirs = _checkpoint_dirs(os.path.join(out_dir, "checkpoints"))
    return dirs[-1][1] if dirs else None


PROGRESS_FIELDS = ("timesteps", "iteration", "time_s", "agent_steps_per_s", "sample_s", "learn_s",
                   "episode_return_mean", "agent_episode_return_mean", "vf_loss", "policy_loss", "entropy",
                   *(f"eval/{m}" for m in EVAL_FIELDS))


class _ProgressCSV:
    def __init__(self, path: str, keep_until: int | None) -> None:
        rows = []
        if keep_until is not None and os.path.isfile(path):
            with open(path, newline="") as fh:
                rows = [r for r in csv.DictReader(fh) if float(r["timesteps"]) <= keep_until]
        self.fh = open(path, "w", newline="")  # noqa: SIM115 - held for the run
        self.w = csv.DictWriter(self.fh, fieldnames=PROGRESS_FIELDS, extrasaction="ignore", lineterminator="\n")
        self.w.writeheader()
        self.w.writerows(rows)
        self.fh.flush()

    def write(self, row: dict) -> None:
        self.w.writerow({k: ("" if v is None else v) for k, v in row.items()})
        self.fh.flush()

    def close(self) -> None:
        self.fh.close()


@dataclass
class RLlibResult:
    """What :func:`train_rllib` returns: the run folder, the iteration and agent-step counts
    reached, the best selection key, every selection evaluation and the ``timing.json`` dict."""

    out_dir: str
    iteration: int
    num_timesteps: int
    best_key: tuple | None
    evaluations: list[dict]
    timing: dict


def _metric(result: dict, *path, default=None):
    v: Any = result
    for p in path:
        if not isinstance(v, dict) or p not in v:
            return default
        v = v[p]
    return v


def _lifetime_steps(result: dict) -> float:
    from ..wrappers.rllib import POLICY_ID

    v = _metric(result, "env_runners", "num_module_steps_sampled_lifetime", POLICY_ID)
    return float(v) if v is not None else math.nan


def train_rllib(config: TrainConfig, num_env_runners: int = 1, *, resume: bool = False,
                address: str | None = None, num_cpus: int | None = None, log=print) -> RLlibResult:
    """Train (``resume=True``: continue) multi-agent PPO with RLlib; see the module docstring.

    Args:
        config: The recipe (:class:`~quadformation_env.harness.training.TrainConfig`; ``out_dir`` is
            the run folder, ``timesteps`` the agent-steps to reach, ``eval_every`` /
            ``checkpoint_every`` in agent-steps, ``keep_checkpoints``).
        num_env_runners: Ray actors that sample (0: the driver samples).
        address: Ray cluster (``None`` / ``"local"``: start one; ``"auto"``: join the running one).
        num_cpus: CPUs of a local Ray instance (default: all).
        log: Called with each progress line.

    Raises:
        ValueError, KeyError: A setting the env or the runner split refuses, checked before the run
            folder is touched (as is the Ray ``address``).
        RunInUseError: Another process is writing the run folder.
        FileExistsError: ``resume=False`` and the folder already holds a run with a checkpoint.
        FileNotFoundError: ``resume=True`` and the folder holds no run.
        CheckpointError: The newest checkpoint's files differ from what it recorded.
        ValueError: ``resume=True`` with a configuration that differs in more than
            ``training.RESUMABLE_FIELDS``.
    """
    t_start = time.perf_counter()
    _swarms_per_runner(config, num_env_runners)  # the settings first: a refused start leaves no trace
    check_settings(config)
    init_ray(address, num_cpus)
    with RunLock(config.out_dir):
        return _train_rllib(config, num_env_runners, resume, log, t_start)


def verify_rllib_checkpoint(path: str) -> dict[str, Any]:
    """``state.json`` of an RLlib checkpoint after checking that its ``algorithm/`` tree holds exactly
    the files it recorded, each with its size and SHA-256.

    Raises:
        CheckpointError: A garbled ``state.json``, a missing, added, truncated or altered file.
    """
    state = read_run_json(os.path.join(path, STATE_FILE), dict)
    verify_tree(os.path.join(path, "algorithm"), state.get("files"), "checkpoint")
    for key in ("timesteps", "iteration"):
        if isinstance(state.get(key), bool) or not isinstance(state.get(key), int):
            raise CheckpointError(f"checkpoint {path!r}: {STATE_FILE} is corrupt (no {key}); refusing to load it")
    return state


def _train_rllib(c: TrainConfig, num_env_runners: int, resume: bool, log, t_start: float) -> RLlibResult:
    import ray

    cfg_path = os.path.join(c.out_dir, CONFIG_FILE)
    ckpt = open_run(c, resume, latest_rllib_checkpoint, "checkpoints/iter_<k>", log=log)
    if ckpt is not None:
        state = verify_rllib_checkpoint(ckpt)  # before anything is restored
        saved = read_run_json(os.path.join(c.out_dir, RLLIB_FILE), dict)
        if saved.get("num_env_runners") != int(num_env_runners):
            log(f"note: the run was started with {saved.get('num_env_runners')} env runners, continuing with "
                f"{num_env_runners}")
    write_json(c.to_dict(), cfg_path)
    write_json({"num_env_runners": int(num_env_runners), "ray": ray.__version__,
                "swarms_per_runner": _swarms_per_runner(c, num_env_runners)}, os.path.join(c.out_dir, RLLIB_FILE))

    if c.torch_threads is not None:
        import torch

        torch.set_num_threads(int(c.torch_threads))
    algo = build_ppo_config(c, num_env_runners).build_algo()
    resume = ckpt is not None
    if resume:
        algo.restore_from_path(os.path.abspath(os.path.join(ckpt, "algorithm")))
        steps, iteration = int(state["timesteps"]), int(state["iteration"])
        best_key = stored_selection_key(state.get("best_key"))
        ev_path = os.path.join(c.out_dir, "evaluations.json")
        evaluations = [e for e in read_run_json(ev_path, list) if e["timesteps"] <= steps] if os.path.isfile(
            ev_path) else []
        progress = _ProgressCSV(os.path.join(c.out_dir, "progress.csv"), keep_until=steps)
        log(f"resumed {c.out_dir} at iteration {iteration}, {steps:,} agent-steps (RLlib's count: {algo.iteration})")
    else:
        steps, iteration, best_key, evaluations = 0, 0, None, []
        progress = _ProgressCSV(os.path.join(c.out_dir, "progress.csv"), keep_until=None)

    n = make_scenario(c.scenario).n
    rollout = c.n_steps * c.num_envs * n
    duration = c.eval_duration if c.eval_duration is not None else c.duration
    eval_time = ckpt_time = 0.0
    last_ckpt_iter = iteration if resume else -1

    def evaluate() -> dict:
        nonlocal best_key, eval_time
        t = time.perf_counter()
        actor, norm = current_policy(algo)
        spec = trained_spec(c, model=(actor, norm), label="selection")
        pe = run_policy(spec, c.scenario, c.eval_seeds, duration, metric_dt=common_metric_dt([spec]))
        key = selection_key(pe)
        row = {"timesteps": steps, "iteration": iteration, "selection_key": list(key), **selection_row(pe)}
        evaluations.append(row)
        improved = best_key is None or key < best_key
        if improved:
            best_key = key
            tmp = mkdtemp(".tmp_best_", c.out_dir)
            try:
                export_policy(algo, c, tmp, extra=row)
                replace_dir(tmp, os.path.join(c.out_dir, "best"))
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        write_json(evaluations, os.path.join(c.out_dir, "evaluations.json"))
        dt = time.perf_counter() - t
        eval_time += dt
        log(f"selection at {steps:,} agent-steps (iteration {iteration}): survival {row['survival_s']:.1f} s, "
            f"flies the task {row['task_episodes']}/{pe.episodes}, failed {row['failed_episodes']}/{pe.episodes}, "
            f"interception {row['interception_mean_m']:.3g} m "
            f"(whole) / {row['interception_ss_m']:.3g} m (last 10 s), formation {row['formation_ss_m']:.3g} m "
            f"(last 10 s){' - best so far, saved to best/' if improved else ''} [{dt:.1f} s]")
        return row

    def checkpoint() -> None:
        nonlocal ckpt_time, last_ckpt_iter
        if last_ckpt_iter == iteration:
            return
        t = time.perf_counter()
        root = os.path.join(c.out_dir, "checkpoints")
        os.makedirs(root, exist_ok=True)
        tmp = mkdtemp(f".tmp_iter_{iteration}_", root)
        try:
            algo.save_to_path(os.path.abspath(os.path.join(tmp, "algorithm")))
            write_json({"iteration": iteration, "timesteps": steps, "rllib_iteration": int(algo.iteration),
                        "best_key": list(best_key) if best_key is not None else None,
                        "evaluations": len(evaluations), "written_at": time.time(),
                        "files": tree_records(os.path.join(tmp, "algorithm"))}, os.path.join(tmp, STATE_FILE))
            replace_dir(tmp, os.path.join(root, f"iter_{iteration}"))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        for _, old in _checkpoint_dirs(root)[: -c.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
        last_ckpt_iter = iteration
        ckpt_time += time.perf_counter() - t

    def next_multiple(every: int) -> float:
        return (steps // every + 1) * every if every else math.inf

    eval_row = evaluate() if not resume else None
    if eval_row is not None:
        progress.write({"timesteps": steps, "iteration": iteration, "time_s": 0.0,
                        **{f"eval/{k}": eval_row[k] for k in EVAL_FIELDS}})
    next_eval, next_ckpt = next_multiple(c.eval_every), next_multiple(c.checkpoint_every)
    remaining = max(0, c.timesteps - steps)
    end_steps = steps + -(-remaining // rollout) * rollout
    log(f"{c.scenario}, action_mode={c.action_mode}, agent_dt={c.agent_dt} s, {c.num_envs} swarms x {n} agents "
        f"over {max(1, num_env_runners)} env runner(s); {rollout:,} agent-steps per iteration, "
        f"{steps:,} -> {end_steps:,}; {c.reward_note()}run folder {c.out_dir}")
    train_wall, new_steps = 0.0, 0
    prev_lifetime = None
    while steps < c.timesteps:
        t = time.perf_counter()
        result = algo.train()
        dt = time.perf_counter() - t
        train_wall += dt
        lifetime = _lifetime_steps(result)
        got = rollout if prev_lifetime is None or not math.isfinite(lifetime) else int(lifetime - prev_lifetime)
        prev_lifetime = lifetime
        got = got if got > 0 else rollout
        steps += got
        new_steps += got
        iteration += 1
        row = {"timesteps": steps, "iteration": iteration, "time_s": time.perf_counter() - t_start,
               "agent_steps_per_s": got / dt,
               "sample_s": _metric(result, "timers", "env_runner_sampling_timer"),
               "learn_s": _metric(result, "timers", "learner_update_timer"),
               "episode_return_mean": _metric(result, "env_runners", "episode_return_mean"),
               "agent_episode_return_mean": _metric(result, "env_runners", "module_episode_returns_mean", "shared"),
               "vf_loss": _metric(result, "learners", "shared", "vf_loss"),
               "policy_loss": _metric(result, "learners", "shared", "policy_loss"),
               "entropy": _metric(result, "learners", "shared", "entropy")}
        log(f"iteration {iteration}: {steps:,} agent-steps, {got / dt:,.0f} agent-steps/s "
            f"(sampling {row['sample_s'] or 0:.1f} s, learning {row['learn_s'] or 0:.1f} s), "
            f"episode return {row['episode_return_mean']}")
        if steps >= next_eval or steps >= c.timesteps:
            ev = evaluate()
            row.update({f"eval/{k}": ev[k] for k in EVAL_FIELDS})
            next_eval = next_multiple(c.eval_every)
        progress.write(row)
        if steps >= next_ckpt:
            checkpoint()
            next_ckpt = next_multiple(c.checkpoint_every)
    checkpoint()
    tmp = mkdtemp(".tmp_final_", c.out_dir)
    try:
        export_policy(algo, c, tmp)
        replace_dir(tmp, os.path.join(c.out_dir, "final"))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    progress.close()
    timing = {"end_timesteps": steps, "new_timesteps": new_steps, "iterations": iteration,
              "num_env_runners": int(num_env_runners), "wall_s": time.perf_counter() - t_start,
              "train_wall_s": train_wall, "eval_s": eval_time, "checkpoint_s": ckpt_time,
              "steps_per_s": new_steps / train_wall if train_wall > 0 else None,
              "notes": "train_wall_s = the time inside Algorithm.train() (sampling, learning, weight sync); "
                       "wall_s = the whole call, Ray start, selection evaluations and checkpoints included"}
    write_json(timing, os.path.join(c.out_dir, "timing.json"))
    algo.stop()
    return RLlibResult(out_dir=c.out_dir, iteration=iteration, num_timesteps=steps, best_key=best_key,
                       evaluations=evaluations, timing=timing)
