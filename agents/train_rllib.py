"""Residual (or pure) multi-agent PPO with Ray RLlib on the batched core, the SB3 recipe's settings.

    python agents/train_rllib.py --out runs/rllib_s0                                  # local Ray, 1 env runner
    python agents/train_rllib.py --out runs/rllib_s0 --num-env-runners 2 --timesteps 2e6
    python agents/train_rllib.py --out runs/rllib_s0 --timesteps 4e6 --resume        # continue the run
    python agents/train_rllib.py --address auto --num-env-runners 8 --num-envs 64 --out /shared/runs/r0

Every vehicle of the env runner's swarms is an agent of one ``MultiAgentEnv`` stepped in one
compiled call (:mod:`quadformation_env.wrappers.rllib`); one shared policy flies all of them.
The defaults are :class:`~quadformation_env.harness.training.TrainConfig`'s (``randomized_mismatch``,
``residual_velocity`` bound 1 m/s, 200 ms agent step, gamma 0.95, rollouts of one 60 s episode
of 32 swarms). ``--address``: ``local`` (default) starts Ray on this machine, ``auto`` joins the
running cluster (``ray start --head`` / ``ray job submit``), or ``host:port``. The logic and the
run folder (``config.json``, ``rllib.json``, ``progress.csv``, ``evaluations.json``, ``best/``
and ``final/`` in the SB3 form that ``agents/evaluate.py --model`` flies,
``checkpoints/iter_<k>/``) are :mod:`quadformation_env.harness.rllib_training`. ``--resume`` continues
from the newest checkpoint with the saved ``config.json`` (only ``training.RESUMABLE_FIELDS``
may change: ``--timesteps``, ``--eval-every``, ``--checkpoint-every``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass

from quadformation_env.harness.cli import parse_dataclass_args, run_main
from quadformation_env.harness.progress import status
from quadformation_env.harness.training import TrainConfig, resume_config

D = TrainConfig


@dataclass
class Args:
    """Train multi-agent PPO with RLlib."""

    address: str = "local"
    """Ray cluster: local (start one here), auto (the running cluster) or host:port"""
    num_env_runners: int = 1
    """RLlib env runners (Ray actors, one CPU each; 0: the driver samples); --num-envs must split evenly"""
    num_cpus: int | None = None
    """CPUs of a local Ray instance (None: all)"""
    scenario: str = D.scenario
    """registered scenario name"""
    action_mode: str = D.action_mode
    """the core's action mode (residual_velocity, residual, or a pure mode such as wrench)"""
    timesteps: int = D.timesteps
    """total agent-steps; accepts 2e6"""
    num_envs: int = D.num_envs
    """swarms in all (split over the env runners)"""
    seed: int = D.seed
    """seed of RLlib, torch and the training swarms"""
    residual_scale: float | None = D.residual_scale
    """residual bound (None: the recipe's per mode)"""
    agent_dt: float | None = D.agent_dt
    """agent step in s"""
    observe_time: bool = D.observe_time
    """let the policy see the clock"""
    duration: float | None = D.duration
    """training episode length in s (None: the scenario's)"""
    reward_target: float | None = D.reward_target
    """weight of the interception term in the training reward (None: the scenario's)"""
    reward: tuple[str, ...] = D.reward
    """changes of the training reward, field=value of RewardWeights"""
    out: str = "runs/rllib_ppo"
    """run folder"""
    resume: bool = False
    """continue the run in --out from its newest checkpoint"""
    n_steps: int = D.n_steps
    """rollout length per agent (agent steps)"""
    batch_size: int = D.batch_size
    """PPO minibatch size"""
    learning_rate: float = D.learning_rate
    """Adam learning rate"""
    gamma: float = D.gamma
    """discount per agent step"""
    gae_lambda: float = D.gae_lambda
    """GAE lambda"""
    ent_coef: float = D.ent_coef
    """entropy coefficient"""
    clip_range: float = D.clip_range
    """PPO clip range"""
    n_epochs: int = D.n_epochs
    """epochs per rollout"""
    net_arch: tuple[int, ...] = D.net_arch
    """hidden layers of the policy and value MLPs"""
    log_std_init: float = D.log_std_init
    """initial log std of the Gaussian policy"""
    eval_every: int = D.eval_every
    """agent-steps between selection evaluations"""
    eval_duration: float | None = D.eval_duration
    """selection episode length in s"""
    checkpoint_every: int = D.checkpoint_every
    """agent-steps between checkpoints"""
    keep_checkpoints: int = D.keep_checkpoints
    """newest checkpoints kept"""
    torch_threads: int | None = D.torch_threads
    """torch.set_num_threads of the learner (driver)"""


def config_from_args(args: Args) -> TrainConfig:
    if args.resume:
        return resume_config(args, args.out)
    return TrainConfig(
        scenario=args.scenario, action_mode=args.action_mode, timesteps=args.timesteps, num_envs=args.num_envs,
        seed=args.seed, residual_scale=args.residual_scale, agent_dt=args.agent_dt, observe_time=args.observe_time,
        duration=args.duration, reward_target=args.reward_target, reward=args.reward, n_steps=args.n_steps,
        batch_size=args.batch_size, learning_rate=args.learning_rate, gamma=args.gamma, gae_lambda=args.gae_lambda,
        ent_coef=args.ent_coef, clip_range=args.clip_range, n_epochs=args.n_epochs, net_arch=args.net_arch,
        log_std_init=args.log_std_init, eval_every=args.eval_every, eval_duration=args.eval_duration,
        checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints, out_dir=args.out,
        torch_threads=args.torch_threads,
    )


def main(args: Args):
    from quadformation_env.harness.distributed import check_ray_address
    from quadformation_env.harness.rllib_training import train_rllib

    config = config_from_args(args)
    if args.address not in (None, "local"):
        status(f"train_rllib: joining the Ray cluster at {args.address} ...")
        check_ray_address(args.address)  # an unreachable --address fails within about 30 s
    res = train_rllib(config, args.num_env_runners, resume=args.resume, address=args.address,
                      num_cpus=args.num_cpus, log=lambda s: print(s, flush=True))
    t = res.timing
    print(f"done: iteration {res.iteration}, {res.num_timesteps:,} agent-steps, {t['wall_s']:.0f} s "
          f"({t['steps_per_s'] or 0:.0f} agent-steps/s in training); wrote {res.out_dir}/ (best/, final/, "
          "checkpoints/, progress.csv, evaluations.json)")
    return res


if __name__ == "__main__":
    run_main(lambda: main(parse_dataclass_args(Args)), resume_flag="--resume")
