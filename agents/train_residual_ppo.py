"""Residual PPO on top of the hosted expert (stable-baselines3), CleanRL style: one ``Args``.

    python agents/train_residual_ppo.py --seed 0 --out runs/residual_s0      # the recipe: defaults
    python agents/train_residual_ppo.py --out runs/residual_s0 --timesteps 8e5 --resume

The defaults are the recipe the README's results come from: a ``residual_velocity`` policy
(a velocity-profile residual of at most 1 m/s per axis, safety layer on) on
``randomized_mismatch`` (mass, inertia, lag and wind drawn anew per episode), 60 s
episodes, a 200 ms agent step, gamma 0.95, without the clock in the observation, and a training
reward whose formation term is sharper in the millimetre range (``--reward formation_scale=0.002``:
the scenario's reward with a 2 mm formation scale instead of 10 mm). The policy
starts at the expert (zeroed action layer); every agent is a row of one shared policy. The
logic is :func:`quadformation_env.harness.training.train`; the run folder's contents are listed there.
``--resume`` continues the run in ``--out`` from its newest checkpoint with the saved
``config.json``; only the fields of ``training.RESUMABLE_FIELDS`` (``--timesteps``,
``--eval-every``, ``--checkpoint-every``, ``--torch-threads``, ``--env-threads``,
``--progress-bar``, ``--verbose``) are taken from the command
line then.
"""

from __future__ import annotations

from quadformation_env.harness.cli import config_args, parse_dataclass_args, run_main
from quadformation_env.harness.training import TrainConfig, TrainResult, train_from_args

Args = config_args(
    TrainConfig,
    doc="Train a residual PPO policy on top of the expert.",
    fields=(
        "scenario", "timesteps", "num_envs", "seed", "action_mode", "residual_scale", "agent_dt",
        "observe_time", "duration", "reward_target", "reward", "out_dir", "n_steps", "batch_size",
        "learning_rate", "gamma", "gae_lambda", "ent_coef", "clip_range", "n_epochs", "net_arch",
        "log_std_init", "eval_every", "eval_seeds", "eval_duration", "checkpoint_every", "torch_threads",
        "env_threads", "progress_bar", "verbose",
    ),
    rename={"out_dir": "out", "action_mode": "residual_mode"},
    defaults={"reward": ("formation_scale=0.002",)},
    help={
        "residual_mode": "the core's residual action mode: residual_velocity (velocity-profile residual) or "
                         "residual (wrench residual)",
        "residual_scale": 'residual bound (None: 1.0 m/s in residual_velocity, 0.05 action units in residual)',
        "agent_dt": 'agent step in s, or None for 20 ms',
        "reward": "changes of the training reward, field=value of RewardWeights (the default sets the formation "
                  "scale to 2 mm; --reward formation_scale=0.01 trains on the scenario's own reward)",
        "torch_threads": "torch.set_num_threads, or None for torch's default (on 2 cores two torch threads beside "
                         "the env collapse throughput)",
        "out": 'run folder (model, normaliser statistics, config, logs, best/, checkpoints/)',
    },
    extra={"resume": (bool, False, 'continue the run in --out from its newest checkpoint')},
)
"""The script's flags: the :class:`TrainConfig` fields it exposes (their docstrings as help), with its
own defaults (and their help) where it differs."""


def main(args) -> TrainResult:
    return train_from_args(args, residual=True, mode_flag="--residual-mode")


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)), resume_flag="--resume")
