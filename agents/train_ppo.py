"""Pure PPO (stable-baselines3) without the expert, CleanRL style.

    python agents/train_ppo.py --scenario paper --timesteps 2e6 --num-envs 32 --seed 0 --out runs/ppo_paper_s0
    python agents/train_ppo.py --action-mode ctbr --agent-dt 0.02 --out runs/ppo_ctbr_s0
    python agents/train_ppo.py --out runs/ppo_paper_s0 --timesteps 3e6 --resume

``--action-mode`` is any of the core's modes that is not a residual on the expert (``wrench``:
thrust and body torques, the default; ``ctbr``: thrust and body rates through the onboard
rate loop; ``rotor``: rotor commands, scenarios with motor models; ``velocity``: a world-frame
velocity command that the hosted expert's thrust, attitude and tilt-barrier loops track, at a
20 ms agent step by default).

The observation is the same as the residual agent's minus the expert's command (in the modes
without a hosted expert; ``velocity`` observes the expert's wrench command as the residual
modes do). The agent step is the scenario's ``control_dt``, 2 ms in ``"paper"``
(the attitude dynamics need >= 200 Hz, ``docs/controller.md`` §9), so a 60 s episode is 30 000
agent steps and ``--gamma 0.99`` looks only 0.2 s ahead; ``--agent-dt 0.02`` trades control
bandwidth for horizon. The initial mean action is about 0 (SB3's 0.01-gain action layer):
half ``f_max`` (the paper vehicle's hover thrust) and zero torque.
"""

from __future__ import annotations

from quadformation_env.harness.cli import config_args, parse_dataclass_args, run_main
from quadformation_env.harness.training import TrainConfig, TrainResult, train_from_args

Args = config_args(
    TrainConfig,
    doc="Train a pure PPO policy (wrench actions) on the formation task.",
    fields=(
        "scenario", "timesteps", "num_envs", "seed", "action_mode", "agent_dt", "duration", "out_dir",
        "n_steps", "batch_size", "learning_rate", "gamma", "gae_lambda", "ent_coef", "clip_range", "n_epochs",
        "net_arch", "log_std_init", "eval_every", "eval_seeds", "eval_duration", "checkpoint_every",
        "observe_time", "torch_threads", "env_threads", "progress_bar", "verbose",
    ),
    rename={"out_dir": "out"},
    defaults={
        "scenario": "paper",
        "action_mode": "wrench",
        "agent_dt": None,
        "out": "runs/ppo",
        "gamma": 0.99,
        "log_std_init": -1.0,
    },
    help={
        "scenario": 'registered scenario name (quadformation_env.SCENARIOS)',
        "action_mode": "the core's action mode (wrench, ctbr, rotor or velocity; not a residual mode: that "
                       "is train_residual_ppo.py)",
        "agent_dt": "agent step in s (None: the mode's default: the scenario's control_dt, 2 ms; 20 ms in "
                    "velocity mode)",
        "out": 'run folder (model, normaliser statistics, config, logs, best/, checkpoints/)',
        "gamma": 'discount per agent step',
        "log_std_init": 'initial log std of the Gaussian policy, action units',
        "torch_threads": "torch.set_num_threads, or None for torch's default (on 2 cores two torch threads beside "
                         "the env collapse throughput)",
    },
    extra={"resume": (bool, False, 'continue the run in --out from its newest checkpoint')},
)
"""The script's flags: the :class:`TrainConfig` fields it exposes (their docstrings as help), with its
own defaults (and their help) where it differs."""


def main(args) -> TrainResult:
    return train_from_args(args, residual=False)


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)), resume_flag="--resume")
