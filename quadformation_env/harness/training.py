"""PPO training (stable-baselines3) of residual and pure policies on the batched core.

>>> from quadformation_env.harness.training import TrainConfig, train
>>> result = train(TrainConfig(scenario="paper", timesteps=200_000, num_envs=32, out_dir="runs/res0"))  # doctest: +SKIP
>>> # continue from the last checkpoint, up to 400k timesteps:
>>> result = train(TrainConfig(..., timesteps=400_000), resume=True)  # doctest: +SKIP

stable-baselines3 and torch (the ``rl`` extra) are imported inside the functions; importing
this module does not need them.

The setup
=========

* Env: :class:`~quadformation_env.wrappers.sb3.SB3VecEnv` of ``num_envs`` swarms, every agent a
  row (parameter sharing), wrapped ``VecNormalize(VecMonitor(EnvTimer(SB3VecEnv)))``:
  observations and rewards normalised (observations clipped at ``clip_obs``), episode
  statistics per agent row, and the time spent inside the env measured (:class:`EnvTimer`).
  One SB3 timestep is one agent step of one row, so ``timesteps`` counts agent-steps.
* Residual modes (``action_mode="residual"``, or ``"residual_velocity"`` where the core has it)
  start at the expert: the action layer's weights and bias are zeroed (SB3's own init has
  gain 0.01, not 0) and ``log_std_init`` is negative (-2: a standard deviation of 0.14 in
  action units, times ``residual_scale``), so the deterministic policy is exactly the zero
  residual and the exploration noise small.
* Pure PPO (``action_mode="wrench"``) flies thrust and torques directly at the scenario's
  ``control_dt`` (2 ms in ``"paper"``: 30 000 agent steps per 60 s episode).
* ``algo`` picks the learner (:mod:`quadformation_env.harness.marl`): ``"ippo"`` (SB3 PPO, the
  default), ``"mappo"`` (the adapter appends the agent-relative global state to each row for a
  centralised critic; the actor reads the own observation) or ``"ppo_lagrangian"`` (a cost
  critic and a dual-ascent multiplier on :attr:`TrainConfig.cost_budget`).

What a run folder holds
=======================

================================  ==========================================================
``config.json``                   the full :class:`TrainConfig` (written first)
``model.zip``, ``vecnormalize.pkl`` the final model and its normaliser statistics
``progress.csv``                  SB3's logger (``rollout/``, ``train/``, ``time/``, ``eval/``,
                                  ``perf/`` keys); TensorBoard event files beside it when
                                  ``tensorboard`` is importable
``evaluations.json``              every selection evaluation (step, metrics, selection key)
``best/``                         the best model by :func:`~quadformation_env.harness.rl_eval.selection_key`
                                  on the fixed ``eval_seeds``: model, statistics, config,
                                  ``selection.json``
``checkpoints/step_<n>/``         ``model.zip``, ``vecnormalize.pkl``, ``state.json``
                                  (``num_timesteps``, the files' sizes and SHA-256)
``timing.json``                   wall time, env time and its share, steps/s
================================  ==========================================================

Checkpoints are written into a temporary folder and renamed into place (``os.replace``),
so a ``step_<n>`` folder is always complete; :func:`load_checkpoint` still verifies every
file's size and hash and refuses (``CheckpointError``) a truncated or altered one rather than
loading part of it. ``train(config, resume=True)`` continues from the newest checkpoint with
its step count (``reset_num_timesteps=False``) and normaliser statistics; ``progress.csv``
and ``evaluations.json`` are cut back to that step.

Evaluations and checkpoints happen between rollouts (after a gradient update, before the
next rollout), at the first rollout boundary at or after each multiple of ``eval_every`` /
``checkpoint_every``, and once more at the end.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import importlib.util
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..envs import TERMINATION_REASONS
from ..envs.modes import RESIDUAL_MODES
from ..scenarios import CONSTRAINT_NAMES, make_scenario
from .cli import config_from_args, given_fields
from .config import RECIPE_RESIDUAL_SCALE, RESUMABLE_FIELDS, TrainConfig
from .models import load_checkpoint, make_model
from .policies import trained_spec
from .progress import status
from .rl_eval import common_metric_dt, run_policy, selection_key, stored_selection_key
from .runs import (
    CONFIG_FILE,
    LEGACY_FILES,
    MANIFEST_FILE,
    NORMALIZER_FILE,
    POLICY_FILE,
    STATE_FILE,
    ObsNormalizer,
    RunLock,
    checkpoint_dirs,
    latest_checkpoint,
    mkdtemp,
    read_run_json,
    remove_temporaries,
    replace_dir,
    require_sb3,
    save_model_folder,
    verify_checkpoint,
    write_json,
)

__all__ = [
    "RECIPE_RESIDUAL_SCALE",
    "EnvTimer",
    "TrainConfig",
    "TrainResult",
    "resume_config",
    "residual_modes",
    "saved_config",
    "train",
]

SELECTION_METRICS = ("episode_return", "interception_mean_m", "interception_ss_m", "formation_mean_m",
                     "formation_ss_m", "min_distance_m")
"""Means recorded at every selection evaluation (``evaluations.json``, ``eval/`` in the logs)."""
EVAL_FIELDS = ("survival_s", "task_episodes", "failed_episodes", "violation_rate", *SELECTION_METRICS)
"""Every value of a selection evaluation that goes to the logs (as ``eval/<name>``)."""


def selection_row(pe) -> dict:
    """One selection evaluation's record (a :class:`~quadformation_env.harness.rl_eval.PolicyEval`
    on the selection seeds): ``episodes`` and :data:`EVAL_FIELDS` (counts and means over them)."""
    s = pe.summary()
    return {"episodes": pe.episodes, "survival_s": s["end_time_s"]["mean"], "task_episodes": s["flies_task"]["count"],
            "failed_episodes": s["failed"]["count"], "violation_rate": s["violated_any"]["rate"],
            **{m: s[m].get("mean", math.nan) for m in SELECTION_METRICS}}


def residual_modes() -> tuple[str, ...]:
    """The core's residual action modes (``envs.modes.RESIDUAL_MODES``)."""
    return RESIDUAL_MODES


def saved_config(out_dir: str, **changes) -> TrainConfig:
    """The ``config.json`` of a run with :data:`RESUMABLE_FIELDS` replaced (what ``--resume`` uses)."""
    path = os.path.join(out_dir, CONFIG_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"nothing to resume in {out_dir!r}: no {CONFIG_FILE}")
    bad = sorted(set(changes) - RESUMABLE_FIELDS)
    if bad:
        raise ValueError(f"a resumed run may change only {sorted(RESUMABLE_FIELDS)}, not {bad}")
    d = read_run_json(path, dict)
    return TrainConfig.from_dict({**d, **changes, "out_dir": out_dir})


# ---------------------------------------------------------------------------------------------
# Env pieces
# ---------------------------------------------------------------------------------------------
@functools.cache
def _env_timer_class():
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class _EnvTimer(VecEnvWrapper):
        """Pass-through that adds up the time spent in the wrapped env's ``reset``, ``step_async`` and
        ``step_wait``: wall time (``env_time``) and the calling thread's CPU time (``env_cpu``, which
        other processes on the machine do not inflate)."""

        def __init__(self, venv) -> None:
            super().__init__(venv)
            self.env_time = 0.0
            self.env_cpu = 0.0
            self.calls = 0

        def _timed(self, fn, *args):
            t, c = time.perf_counter(), time.thread_time()
            out = fn(*args)
            self.env_cpu += time.thread_time() - c
            self.env_time += time.perf_counter() - t
            return out

        def reset(self):
            return self._timed(self.venv.reset)

        def step_async(self, actions) -> None:
            self._timed(self.venv.step_async, actions)

        def step_wait(self):
            self.calls += 1
            return self._timed(self.venv.step_wait)

    return _EnvTimer


def EnvTimer(venv):  # noqa: N802 - a class factory (SB3 is imported lazily)
    """``VecEnvWrapper`` that measures the time spent inside ``venv`` (``.env_time`` s, ``.calls``)."""
    return _env_timer_class()(venv)


def _make_env(config: TrainConfig, seed: int):
    from stable_baselines3.common.vec_env import VecMonitor

    from ..wrappers.sb3 import SB3VecEnv

    raw = SB3VecEnv(config.num_envs, config.scenario, seed=seed, info_keys=("cost", "termination_reason"),
                    observe_time=config.observe_time, global_state=config.algo == "mappo",
                    **config.env_kwargs())
    timer = EnvTimer(raw)
    return VecMonitor(timer), timer


def _new_normalizer(venv, config: TrainConfig):
    from stable_baselines3.common.vec_env import VecNormalize

    return VecNormalize(venv, norm_obs=True, norm_reward=config.norm_reward, clip_obs=config.clip_obs,
                        gamma=config.gamma)


# ---------------------------------------------------------------------------------------------
# Logging
# ---------------------------------------------------------------------------------------------
def _read_csv(path: str) -> tuple[list[str], list[dict[str, str]]]:
    if not os.path.isfile(path):
        return [], []
    with open(path, newline="") as fh:
        reader = csv.DictReader(fh)
        return list(reader.fieldnames or []), list(reader)


def _make_logger(config: TrainConfig, keep_until: int | None):
    """SB3 logger (csv, stdout if verbose, tensorboard if importable); on resume the old rows up to
    ``keep_until`` timesteps are carried into the new ``progress.csv``."""
    from stable_baselines3.common.logger import CSVOutputFormat, configure

    path = os.path.join(config.out_dir, "progress.csv")
    header, rows = _read_csv(path) if keep_until is not None else ([], [])
    formats = ["csv"] + (["stdout"] if config.verbose >= 1 else [])
    if importlib.util.find_spec("tensorboard") is not None:
        formats.append("tensorboard")
    logger = configure(config.out_dir, formats)
    if header:
        keep = []
        for r in rows:
            try:
                if float(r.get("time/total_timesteps") or "nan") <= keep_until:
                    keep.append(r)
            except ValueError:
                continue
        for fmt in logger.output_formats:
            if isinstance(fmt, CSVOutputFormat):
                fmt.keys = list(header)
                w = csv.DictWriter(fmt.file, fieldnames=header, lineterminator="\n")
                w.writeheader()
                w.writerows(keep)
                fmt.file.flush()
    return logger


def _human(seconds: float) -> str:
    seconds = max(0.0, seconds)
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What :func:`train` returns."""

    out_dir: str
    num_timesteps: int
    best_key: tuple | None
    timing: dict[str, Any] = field(default_factory=dict)
    evaluations: list[dict] = field(default_factory=list)


@functools.cache
def _callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class _RunCallback(BaseCallback):
        """Selection evaluations, best model, checkpoints, progress and the rollout's constraint scalars."""

        def __init__(self, trainer: _Trainer) -> None:
            super().__init__(verbose=0)
            self.trainer = trainer

        def _on_rollout_start(self) -> None:
            self.trainer.between_rollouts(self.model)

        def _on_step(self) -> bool:
            self.trainer.signals.add(self.trainer.adapter.last_info)
            self.trainer.progress.update(int(self.model.num_timesteps))
            return True

        def _on_rollout_end(self) -> None:
            self.trainer.signals.record(self.model.logger)
            self.trainer.progress.update(int(self.model.num_timesteps), rollout_end=True)

    return _RunCallback


class _RolloutSignals:
    """Constraint and termination signals of the agent-steps of one rollout, from the adapter's
    batched ``last_info`` (no per-row work), logged as ``constraints/`` and ``episodes/`` scalars
    (``progress.csv`` and TensorBoard)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.steps = 0
        self.sums: dict[str, float] = {}
        self.ends: dict[str, int] = {}

    def add(self, info: dict) -> None:
        if not info:
            return
        self.steps += int(np.size(info["cost"]))
        for key in ("cost", *(f"cost_{k}" for k in CONSTRAINT_NAMES), "safety_intervened"):
            if key in info:
                self.sums[key] = self.sums.get(key, 0.0) + float(np.sum(info[key] > 0))
        for r in info["termination_reason"][info["termination_reason"] != ""]:
            self.ends[r] = self.ends.get(r, 0) + 1

    def record(self, logger) -> None:
        if self.steps:
            for key, v in self.sums.items():
                logger.record(f"constraints/{key}_rate", v / self.steps)
            for reason in TERMINATION_REASONS[1:]:  # [0] is "" (running)
                logger.record(f"episodes/terminated_{reason}", self.ends.get(reason, 0))
        self.reset()


class _Progress:
    """Training progress on stderr from the first seconds: a tqdm bar on a terminal
    (:func:`quadformation_env.harness.progress.bar`), plain lines every ``every`` s otherwise, messages
    between (:func:`quadformation_env.harness.progress.status`). The rate is over the time spent
    learning (selection evaluations and checkpoints, which the trainer reports with
    :meth:`exclude`, left out: the first evaluation also compiles the kernels on a fresh
    install); the ETA adds the evaluations still to come (:attr:`pending`, s)."""

    def __init__(self, enabled: bool, start: int, total: int, every: float = 10.0) -> None:
        self.enabled, self.start, self.total, self.every = enabled, start, total, every
        self.t0 = self._last = time.perf_counter()
        self.excluded = 0.0
        self.pending = 0.0
        self.steps = start
        self.bar = None
        if enabled and sys.stderr.isatty():
            from .progress import bar

            self.bar = bar(total, "train", "step", initial=start, unit_scale=True,
                           bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")

    def exclude(self, seconds: float) -> None:
        """Leave ``seconds`` (an evaluation or a checkpoint) out of the learning rate."""
        self.excluded += seconds

    def message(self, text: str) -> None:
        if not self.enabled:
            return

        status(f"[train] {text}")  # above the bar when one is showing

    def rate_eta(self, steps: int) -> tuple[float, float]:
        """``(steps/s while learning, seconds left)``."""
        learning = time.perf_counter() - self.t0 - self.excluded
        rate = (steps - self.start) / learning if learning > 0 else 0.0
        eta = (self.total - steps) / rate + self.pending if rate > 0 else math.nan
        return rate, eta

    def update(self, steps: int, rollout_end: bool = False, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.bar is not None:
            self.bar.update(steps - self.steps)
            self.steps = steps
            if force or now - self._last >= 1.0:
                self._last = now
                rate, eta = self.rate_eta(steps)
                self.bar.set_postfix_str(f"{rate:,.0f} steps/s, eta {_human(eta) if math.isfinite(eta) else '?'}")
            return
        self.steps = steps
        wait = 5.0 if rollout_end else self.every
        if not force and now - self._last < wait:
            return
        self._last = now
        rate, eta = self.rate_eta(steps)
        self.message(f"{steps:,}/{self.total:,} steps ({100.0 * steps / self.total:.0f}%), {rate:,.0f} steps/s, "
                     f"elapsed {_human(now - self.t0)}, eta {_human(eta) if math.isfinite(eta) else '?'}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class _Trainer:
    """The state of one :func:`train` call (evaluation / checkpoint schedule, timers, best key)."""

    def __init__(self, config: TrainConfig, vn, timer, start_steps: int, best_key, evaluations,
                 progress: _Progress) -> None:
        self.config, self.vn, self.timer = config, vn, timer
        self.adapter = timer.venv  # the SB3VecEnv under the timer
        self.start_steps = start_steps
        self.best_key = tuple(best_key) if best_key is not None else None
        self.evaluations = evaluations
        self.eval_time = self.ckpt_time = 0.0
        self.eval_cpu = self.ckpt_cpu = 0.0
        self.progress = progress
        self.signals = _RolloutSignals()
        c = config
        self.next_eval = start_steps if start_steps == 0 else (
            _next_multiple(start_steps, c.eval_every) if c.eval_every else math.inf)
        self.next_ckpt = _next_multiple(start_steps, c.checkpoint_every) if c.checkpoint_every else math.inf
        self.last_eval_step = int(evaluations[-1]["timesteps"]) if evaluations else -1
        self.last_ckpt_step = start_steps if start_steps > 0 else -1

    # -- schedule ----------------------------------------------------------------------------
    def between_rollouts(self, model) -> None:
        steps = int(model.num_timesteps)
        if steps >= self.next_eval:
            self.evaluate(model)
            self.next_eval = _next_multiple(steps, self.config.eval_every) if self.config.eval_every else math.inf
        if steps >= self.next_ckpt:
            self.checkpoint(model)
            self.next_ckpt = _next_multiple(steps, self.config.checkpoint_every) if (
                self.config.checkpoint_every) else math.inf

    # -- evaluation --------------------------------------------------------------------------
    def evaluate(self, model, final: bool = False) -> dict:
        c = self.config
        steps = int(model.num_timesteps)
        t, tc = time.perf_counter(), time.thread_time()
        duration = c.eval_duration if c.eval_duration is not None else c.duration
        spec = trained_spec(c, model=(model, ObsNormalizer.from_vecnormalize(self.vn)), label="selection")
        core_duration = duration if duration is not None else make_scenario(c.scenario).duration
        self.progress.message(f"{'final ' if final else ''}selection evaluation at {steps:,} steps: "
                              f"{len(c.eval_seeds)} episodes x {core_duration:g} s ...")
        pe = run_policy(spec, c.scenario, c.eval_seeds, duration, metric_dt=common_metric_dt([spec]))
        key = selection_key(pe)
        row = {"timesteps": steps, "selection_key": list(key), **selection_row(pe)}
        self.evaluations.append(row)
        lg = model.logger
        lg.record("eval/timesteps", steps)  # dumped with the next rollout's row: the step it was taken at
        for name in EVAL_FIELDS:
            lg.record(f"eval/{name}", row[name])
        improved = self.best_key is None or key < self.best_key
        if improved:
            self.best_key = key
            self._save_best(model, row)
        write_json(self.evaluations, os.path.join(c.out_dir, "evaluations.json"))
        self.last_eval_step = steps
        dt = time.perf_counter() - t
        self.eval_time += dt
        self.eval_cpu += time.thread_time() - tc
        self.progress.exclude(dt)
        if c.eval_every and not final:  # the evaluations still to come, at the last one's duration
            self.progress.pending = dt * (1 + max(0, self.progress.total - steps - 1) // c.eval_every)
        self.progress.message(
            f"  survival {row['survival_s']:.1f} s, flies the task {row['task_episodes']}/{pe.episodes}, "
            f"failed {row['failed_episodes']}/{pe.episodes}, "
            f"return {row['episode_return']:.2f}, interception {row['interception_mean_m']:.3g} m (whole) / "
            f"{row['interception_ss_m']:.3g} m (last 10 s), formation {row['formation_ss_m']:.3g} m (last 10 s)"
            f"{' - best so far, saved to best/' if improved else ''} [{dt:.1f} s]")
        return row

    def _save_best(self, model, row) -> None:
        out = self.config.out_dir
        tmp = mkdtemp(".tmp_best_", out)
        try:
            save_model_folder(model, self.vn, self.config.to_dict(), tmp, extra={"selection.json": row})
            replace_dir(tmp, os.path.join(out, "best"))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise

    # -- checkpoints -------------------------------------------------------------------------
    def checkpoint(self, model) -> str:
        steps = int(model.num_timesteps)
        root = os.path.join(self.config.out_dir, "checkpoints")
        final = os.path.join(root, f"step_{steps}")
        if steps == self.last_ckpt_step and os.path.isdir(final):
            return final
        t, tc = time.perf_counter(), time.thread_time()
        os.makedirs(root, exist_ok=True)
        tmp = mkdtemp(f".tmp_step_{steps}_", root)
        try:
            state = {"num_timesteps": steps, "best_key": list(self.best_key) if self.best_key is not None else None,
                     "evaluations": len(self.evaluations), "written_at": time.time()}
            save_model_folder(model, self.vn, self.config.to_dict(), tmp, extra={STATE_FILE: state})
            replace_dir(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        for _, old in checkpoint_dirs(root)[: -self.config.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
        self.last_ckpt_step = steps
        self.progress.message(f"checkpoint {final}")
        self.progress.exclude(time.perf_counter() - t)
        self.ckpt_time += time.perf_counter() - t
        self.ckpt_cpu += time.thread_time() - tc
        return final

def minibatch_note(rollout: int, batch_size: int) -> str:
    """How PPO splits a rollout of ``rollout`` samples into minibatches of ``batch_size`` per epoch
    (SB3 keeps a last, shorter one when the size does not divide the rollout)."""
    full, last = divmod(rollout, batch_size)
    if not last:
        return f"{full} minibatches of {batch_size:,} per epoch"
    return (f"{full} minibatches of {batch_size:,} and a last one of {last:,} per epoch (--batch-size "
            f"{_near_divisor(rollout, batch_size)} would divide the rollout)")


def _near_divisor(n: int, k: int) -> int:
    divisors = [d for d in range(1, n + 1) if n % d == 0]
    return min(divisors, key=lambda d: (abs(d - k), d))


def _next_multiple(steps: int, every: int) -> int:
    return (steps // every + 1) * every


def _check_resume_config(saved: dict, config: TrainConfig) -> None:
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
    saved = {**{k: v for k, v in defaults.items() if k not in saved}, **saved}  # fields added after the run
    new = config.to_dict()
    diff = sorted(k for k in set(saved) | set(new) if k not in RESUMABLE_FIELDS and saved.get(k) != new.get(k))
    if diff:
        detail = ", ".join(f"{k}: saved {saved.get(k)!r} vs now {new.get(k)!r}" for k in diff)
        raise ValueError(f"cannot resume {config.out_dir!r} with a different configuration ({detail}); only "
                         f"{sorted(RESUMABLE_FIELDS)} may change")


RUN_FILES = (CONFIG_FILE, "rllib.json", "progress.csv", "evaluations.json", "timing.json", POLICY_FILE,
             NORMALIZER_FILE, MANIFEST_FILE, *LEGACY_FILES)
"""The files of a run folder's top level that a run writes (and a start afresh removes)."""
RUN_FOLDERS = ("best", "final", "checkpoints")
"""The folders a run writes."""


def clear_run(out_dir: str) -> None:
    """Remove what a run wrote into ``out_dir`` (:data:`RUN_FILES`, :data:`RUN_FOLDERS`, TensorBoard
    event files); anything else in the folder stays."""
    for name in os.listdir(out_dir):
        path = os.path.join(out_dir, name)
        if name in RUN_FOLDERS and os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        elif name in RUN_FILES or name.startswith("events.out.tfevents."):
            os.remove(path)


def open_run(config: TrainConfig, resume: bool, latest: Callable[[str], str | None], pattern: str,
             log: Callable[[str], None] = print) -> str | None:
    """Prepare ``config.out_dir`` for a run (the caller holds its :class:`~.runs.RunLock`); return
    the checkpoint to resume from, or ``None`` for a start from scratch.

    Unfinished temporaries of a killed run are removed first. A run that stopped before its
    first checkpoint (its ``config.json`` is there, no ``pattern`` folder) has nothing to lose:
    a new start and ``resume=True`` both start it afresh, say so through ``log`` and clear the
    files it wrote (:func:`clear_run`). Otherwise a new start needs a folder without a run
    (``FileExistsError``), and a resume needs the run's ``config.json`` (its configuration may
    differ only in :data:`RESUMABLE_FIELDS`, ``ValueError`` otherwise) and resumes from the newest
    checkpoint by ``latest(out_dir)``. Shared by the SB3 and the RLlib training loops.
    """
    out = config.out_dir
    cfg_path = os.path.join(out, CONFIG_FILE)
    remove_temporaries(out)
    ckpt = latest(out)
    if not resume:
        if ckpt is not None:
            raise FileExistsError(f"{out!r} already holds a run (newest checkpoint {os.path.basename(ckpt)}); "
                                  "continue it with --resume (resume=True), choose another --out, or delete the "
                                  "folder to start over")
        if os.path.exists(cfg_path):
            log(f"note: {out} holds a run that stopped before its first checkpoint; starting it afresh")
            clear_run(out)
        return None
    if not os.path.isfile(cfg_path):
        raise FileNotFoundError(f"nothing to resume in {out!r}: no {CONFIG_FILE}; start the run without --resume")
    _check_resume_config(read_run_json(cfg_path, dict), config)
    if ckpt is None:
        log(f"note: {out} has no {pattern}: the run stopped before its first checkpoint; starting it afresh")
        clear_run(out)
    return ckpt


def check_settings(config: TrainConfig) -> None:
    """Refuse what the training env would refuse (an unknown scenario, an agent step that is no
    multiple of the control step, a negative duration, an infeasible funnel, ...) by building a
    one-swarm env of ``config``, before a run folder is touched."""
    from ..wrappers.sb3 import SB3VecEnv

    SB3VecEnv(1, config.scenario, observe_time=config.observe_time, global_state=config.algo == "mappo",
              **config.env_kwargs()).close()


def _resume_seed(seed: int, steps: int) -> int:
    """A fresh, reproducible seed for the env and torch after a resume at ``steps``."""
    return int(np.random.SeedSequence([int(seed), int(steps)]).generate_state(1, np.uint32)[0])


def _set_threads(config: TrainConfig) -> None:
    if config.torch_threads is not None:
        import torch

        torch.set_num_threads(int(config.torch_threads))


def train(config: TrainConfig, resume: bool = False) -> TrainResult:
    """Train (or, ``resume=True``, continue training) a PPO policy; see the module docstring.

    The settings are checked (:func:`check_settings`) before the run folder is touched, and the
    folder is held by a :class:`~quadformation_env.harness.runs.RunLock` while the run writes it.
    A run that stopped before its first checkpoint is started afresh (:func:`open_run`).

    Raises:
        ValueError, KeyError: A setting the env refuses (nothing is written).
        RunInUseError: Another process is writing ``config.out_dir``.
        FileExistsError: ``resume=False`` and ``config.out_dir`` already holds a run with a checkpoint.
        FileNotFoundError: ``resume=True`` and the folder holds no run.
        CheckpointError: The newest checkpoint is truncated or corrupt (nothing is loaded).
        ValueError: ``resume=True`` with a configuration that differs in more than
            :data:`RESUMABLE_FIELDS`.
    """
    require_sb3()
    t_start = time.perf_counter()
    check_settings(config)  # a refused setting leaves no trace in the folder
    with RunLock(config.out_dir):
        return _train(config, resume, t_start)


def _train(c: TrainConfig, resume: bool, t_start: float) -> TrainResult:
    import torch

    cfg_path = os.path.join(c.out_dir, CONFIG_FILE)
    log = status if c.progress_bar else (lambda text: None)
    ckpt = open_run(c, resume, latest_checkpoint, "checkpoints/step_<n>", log=lambda text: log(f"[train] {text}"))
    if ckpt is not None:
        start_steps = verify_checkpoint(ckpt)["num_timesteps"]  # before building or writing anything
        write_json(c.to_dict(), cfg_path)  # the resumable fields as now run (e.g. a longer timesteps)
        seed = _resume_seed(c.seed, start_steps)
        _set_threads(c)
        venv, timer = _make_env(c, seed)
        model, vn, state = load_checkpoint(ckpt, venv, c, c.device)
        vn.training, vn.norm_reward = True, c.norm_reward
        model.set_random_seed(seed)
        best_key = stored_selection_key(state.get("best_key"))
        sel_path = os.path.join(c.out_dir, "best", "selection.json")
        if os.path.isfile(sel_path):
            bk = stored_selection_key(read_run_json(sel_path, dict).get("selection_key"))
            if bk is not None and (best_key is None or bk < best_key):
                best_key = bk
        evaluations = []
        ev_path = os.path.join(c.out_dir, "evaluations.json")
        if os.path.isfile(ev_path):
            evaluations = [e for e in read_run_json(ev_path, list) if e["timesteps"] <= start_steps]
        logger = _make_logger(c, keep_until=start_steps)
    else:
        write_json(c.to_dict(), cfg_path)
        start_steps = 0
        _set_threads(c)
        venv, timer = _make_env(c, c.seed)
        vn = _new_normalizer(venv, c)
        model = make_model(c, vn)
        best_key, evaluations = None, []
        logger = _make_logger(c, keep_until=None)
    model.set_logger(logger)

    rollout = int(c.n_steps * vn.num_envs)
    remaining = max(0, c.timesteps - start_steps)
    end_steps = start_steps + -(-remaining // rollout) * rollout
    progress = _Progress(c.progress_bar, start_steps, end_steps)
    progress.message(
        f"{c.scenario}, action_mode={c.action_mode}, agent_dt={venv.get_attr('agent_dt')[0]:g} s, {c.num_envs} swarms "
        f"= {vn.num_envs} agent rows; PPO learns in whole rollouts of {rollout:,} agent-steps, so "
        f"{c.timesteps:,} requested -> {end_steps:,} ({-(-remaining // rollout)} rollouts"
        f"{f' after {start_steps:,}' if start_steps else ''}), {minibatch_note(rollout, c.batch_size)}; "
        f"{c.reward_note()}run folder {c.out_dir}")
    trainer = _Trainer(c, vn, timer, start_steps, best_key, evaluations, progress)
    callback = _callback_class()(trainer)
    env_time0, env_cpu0 = timer.env_time, timer.env_cpu
    t_learn, c_learn, p_learn = time.perf_counter(), time.thread_time(), time.process_time()
    try:
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=callback, reset_num_timesteps=False, progress_bar=False)
        learn_wall = time.perf_counter() - t_learn
        learn_cpu_main, learn_cpu = time.thread_time() - c_learn, time.process_time() - p_learn
        eval_cpu, ckpt_cpu = trainer.eval_cpu, trainer.ckpt_cpu
        steps = int(model.num_timesteps)
        in_learn_overhead = trainer.eval_time + trainer.ckpt_time
        progress.update(steps, force=True)
        if trainer.last_eval_step != steps:
            trainer.evaluate(model, final=True)
        trainer.checkpoint(model)
    finally:
        progress.close()

    # Final model at the top of the run folder (atomic replace of each file, the manifest last;
    # its config.json is the run's own, written the same way).
    tmp = mkdtemp(".tmp_final_", c.out_dir)
    try:
        save_model_folder(model, vn, c.to_dict(), tmp)
        for name in (POLICY_FILE, NORMALIZER_FILE, MANIFEST_FILE):
            os.replace(os.path.join(tmp, name), os.path.join(c.out_dir, name))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    ppo_wall = learn_wall - in_learn_overhead
    env_time = timer.env_time - env_time0
    env_cpu = timer.env_cpu - env_cpu0
    main_cpu = learn_cpu_main - eval_cpu - ckpt_cpu
    new_steps = steps - start_steps
    timing = {
        "start_timesteps": start_steps, "end_timesteps": steps, "new_timesteps": new_steps,
        "requested_timesteps": c.timesteps, "rollout_timesteps": rollout,
        "rows": int(vn.num_envs), "num_swarms": c.num_envs, "torch_threads": torch.get_num_threads(),
        "env_threads": c.env_threads,
        "wall_s": time.perf_counter() - t_start, "learn_wall_s": learn_wall,
        "train_wall_s": ppo_wall, "env_s": env_time,
        "env_share": env_time / ppo_wall if ppo_wall > 0 else None,
        "eval_s": trainer.eval_time, "checkpoint_s": trainer.ckpt_time,
        "steps_per_s": new_steps / ppo_wall if ppo_wall > 0 else None,
        "steps_per_s_with_eval": new_steps / learn_wall if learn_wall > 0 else None,
        "env_steps_per_s": new_steps / env_time if env_time > 0 else None,
        "main_thread_cpu_s": main_cpu, "env_cpu_s": env_cpu, "process_cpu_s": learn_cpu,
        "env_share_cpu": env_cpu / main_cpu if main_cpu > 0 else None,
        "steps_per_main_cpu_s": new_steps / main_cpu if main_cpu > 0 else None,
        "notes": "wall_s = the whole train() call (building the env, evaluations and checkpoints included); "
                 "train_wall_s = learn() wall time minus in-training evaluations and checkpoints; env_share = "
                 "time inside SB3VecEnv.step_async/step_wait/reset over train_wall_s; *_cpu: CPU time of the "
                 "main thread (evaluations and checkpoints excluded), not inflated by other processes; "
                 "process_cpu_s includes torch's worker threads",
    }
    write_json(timing, os.path.join(c.out_dir, "timing.json"))
    venv.close()
    return TrainResult(out_dir=c.out_dir, num_timesteps=steps, best_key=trainer.best_key, timing=timing,
                       evaluations=trainer.evaluations)


def resume_config(args, out_dir: str) -> TrainConfig:
    """The saved config of ``out_dir`` with the resumable fields the user set in ``args`` (script ``--resume``)."""
    given = given_fields(args)
    changes = {k: getattr(args, k) for k in RESUMABLE_FIELDS - {"out_dir"} if k in given and hasattr(args, k)}
    return saved_config(out_dir, **changes)


def train_from_args(args, *, residual: bool, mode_flag: str = "--action-mode", **fixed) -> TrainResult:
    """What a training script does with its parsed ``args`` (made by :func:`~.cli.config_args` from
    :class:`TrainConfig`, with ``out`` and ``resume``): the saved config on ``--resume``, else the
    flags' (plus ``fixed`` fields); refuse a mode of the wrong family (``residual``: a residual on
    the expert, else a mode without one); train; print one line with the steps, wall time, rate
    and env share and the run folder's files."""
    config = resume_config(args, args.out) if args.resume else config_from_args(args, TrainConfig, **fixed)
    if residual and not config.residual:
        raise SystemExit(f"{mode_flag} must be a residual mode, got {config.action_mode!r}; policies without the "
                         "expert are agents/train_marl.py and agents/train_ppo.py")
    if not residual and config.residual:
        raise SystemExit(f"{mode_flag} {config.action_mode!r} is a residual on the expert; residual policies are "
                         "agents/train_residual_ppo.py")
    result = train(config, resume=args.resume)
    t = result.timing
    rate = "no new steps"
    if t["steps_per_s"]:
        rate = f"{t['steps_per_s']:.0f} steps/s, env share {100 * t['env_share']:.0f}%"
    print(f"done ({'residual PPO' if config.residual else config.algo}): {result.num_timesteps:,} timesteps, "
          f"{t['wall_s']:.0f} s ({rate}); wrote {result.out_dir}/ (the final model, best/ by the selection seeds, "
          "progress.csv, evaluations.json, timing.json)")
    return result
