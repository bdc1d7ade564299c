"""From-scratch learners without a residual on the expert: IPPO, MAPPO, PPO-Lagrangian (one ``--algo``).

    python agents/train_marl.py --algo ippo --seed 0 --out runs/ippo_paper_s0
    python agents/train_marl.py --algo mappo --seed 0 --out runs/mappo_paper_s0
    python agents/train_marl.py --algo ppo_lagrangian --cost-budget 30 --seed 0 --out runs/ppolag_paper_s0
    python agents/train_marl.py --out runs/ippo_paper_s0 --timesteps 3e6 --resume

Every learner shares one actor over the agents, which acts on the agent's own observation
(decentralised execution); ``mappo`` trains it with a critic on the swarm's agent-relative
global state, ``ppo_lagrangian`` with a cost critic and a multiplier learned by dual ascent
on ``--cost-budget`` (the expected summed ``cost`` of one agent-episode). The learners are
:mod:`quadformation_env.harness.marl`; the logic and the run folder's layout (``config.json``,
``model.zip``, ``best/``, ``checkpoints/``, ``progress.csv``, ``evaluations.json``,
``timing.json``) are :func:`quadformation_env.harness.training.train`, as for the residual script.

The defaults fly ``paper`` in the ``velocity`` mode (a world-frame velocity command tracked by
the hosted expert's thrust, attitude and tilt-barrier loops) at a 100 ms agent step, gamma
0.98 (about 5 s ahead), 16 swarms and 600-step rollouts (one whole 60 s episode per rollout).
``--action-mode`` takes any mode that is not a residual on the expert (``ctbr``, ``wrench``,
...). ``--resume`` continues the run in ``--out`` from its newest checkpoint with the saved
``config.json``; only ``training.RESUMABLE_FIELDS`` are taken from the command line then.
"""

from __future__ import annotations

from quadformation_env.harness.cli import config_args, parse_dataclass_args, run_main
from quadformation_env.harness.training import TrainConfig, TrainResult, train_from_args

Args = config_args(
    TrainConfig,
    doc="Train a from-scratch IPPO, MAPPO or PPO-Lagrangian policy on the formation task.",
    fields=(
        "algo", "scenario", "timesteps", "num_envs", "seed", "action_mode", "residual_scale", "agent_dt", "duration",
        "cost_budget", "lagrangian_lr", "lagrangian_init", "termination_cost", "reward", "out_dir", "n_steps",
        "batch_size", "learning_rate", "gamma", "gae_lambda", "ent_coef", "clip_range", "n_epochs", "net_arch",
        "log_std_init", "role_features",
        "eval_every", "eval_seeds", "eval_duration", "checkpoint_every", "observe_time", "torch_threads",
        "env_threads", "progress_bar", "verbose",
    ),
    rename={"out_dir": "out"},
    defaults={
        "algo": "ippo",
        "scenario": "paper",
        "action_mode": "velocity",
        "agent_dt": 0.1,
        "gamma": 0.98,
        "n_steps": 600,
        "num_envs": 16,
        "timesteps": 3_000_000,
        "eval_every": 500_000,
        "checkpoint_every": 500_000,
        "out": "runs/marl",
    },
    help={
        "algo": "learner: ippo, mappo or ppo_lagrangian",
        "scenario": "registered scenario name (quadformation_env.SCENARIOS)",
        "action_mode": "the core's action mode (velocity, ctbr, wrench or rotor; not a residual mode: that is "
                       "train_residual_ppo.py)",
        "residual_scale": "gain of the velocity mode's command, m/s per unit action (None: the core's 3 m/s)",
        "agent_dt": "agent step in s, or None for the mode's default",
        "torch_threads": "torch.set_num_threads, or None for torch's default (on 2 cores two torch threads beside "
                         "the env collapse throughput)",
        "out": "run folder (model, normaliser statistics, config, logs, best/, checkpoints/)",
    },
    extra={"resume": (bool, False, "continue the run in --out from its newest checkpoint")},
)
"""The script's flags: the :class:`TrainConfig` fields it exposes (their docstrings as help), with its
own defaults (and their help) where it differs."""


def main(args) -> TrainResult:
    return train_from_args(args, residual=False, zero_init_action=False)


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)), resume_flag="--resume")
