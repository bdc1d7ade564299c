"""Residual PPO on top of the hosted expert (stable-baselines3), CleanRL style: one ``Args``.

    python agents/train_residual_ppo.py --seed 0 --out runs/residual_s0      # the recipe: defaults
    python agents/train_residual_ppo.py --out runs/residual_s0 --timesteps 8e5 --resume

The defaults are the recipe the README's results come from: a ``residual_velocity`` policy
(a velocity-profile residual of at most 0.5 m/s per axis, safety layer on) on
``randomized_mismatch`` (mass, inertia, lag and wind drawn anew per episode), 60 s
episodes, a 200 ms agent step, gamma 0.95, without the clock in the observation. The policy
starts at the expert (zeroed action layer); every agent is a row of one shared policy. The
logic is :func:`quadformation_env.harness.training.train`; the run folder's contents are listed there.
``--resume`` continues the run in ``--out`` from its newest checkpoint with the saved
``config.json``; only the fields of ``training.RESUMABLE_FIELDS`` (``--timesteps``,
``--eval-every``, ``--checkpoint-every``, ``--torch-threads``, ``--env-threads``,
``--progress-bar``, ``--verbose``) are taken from the command
line then.
"""

from __future__ import annotations

from dataclasses import dataclass

from quadformation_env.harness.training import TrainConfig, TrainResult, parse_dataclass_args, resume_config, train

D = TrainConfig  # defaults live in one place


@dataclass
class Args:
    """Train a residual PPO policy on top of the expert."""

    scenario: str = D.scenario
    """registered scenario name (quadformation_env.SCENARIOS)"""
    timesteps: int = D.timesteps
    """total agent-steps (rows x vector steps); accepts 2e6"""
    num_envs: int = D.num_envs
    """parallel swarms (SB3 rows = num_envs x N agents)"""
    seed: int = D.seed
    """seed of torch, SB3 and the training swarms"""
    residual_mode: str = D.action_mode
    """the core's residual action mode: residual_velocity (velocity-profile residual) or residual (wrench residual)"""
    residual_scale: float | None = D.residual_scale
    """residual bound (None: 1.0 m/s in residual_velocity, 0.05 action units in residual)"""
    agent_dt: float | None = D.agent_dt
    """agent step in s (None: 20 ms)"""
    observe_time: bool = D.observe_time
    """let the policy see the clock (time since reset)"""
    duration: float | None = D.duration
    """training episode length in s (None: the scenario's)"""
    reward_target: float | None = D.reward_target
    """weight of the interception term in the training reward (None: the scenario's RewardWeights.target)"""
    reward: tuple[str, ...] = D.reward
    """more changes of the training reward, field=value of RewardWeights (e.g. control=0.05)"""
    out: str = "runs/residual_ppo"
    """run folder (model, normaliser statistics, config, logs, best/, checkpoints/)"""
    resume: bool = False
    """continue the run in --out from its newest checkpoint"""
    n_steps: int = D.n_steps
    """PPO rollout length per row"""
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
    """initial log std of the Gaussian policy (negative: start near the zero residual)"""
    eval_every: int = D.eval_every
    """timesteps between evaluations on the selection seeds (0: start and end only)"""
    eval_seeds: tuple[int, ...] = D.eval_seeds
    """fixed selection seeds (the best/ model is chosen on these)"""
    eval_duration: float | None = D.eval_duration
    """selection episode length in s (None: --duration, else the scenario's)"""
    checkpoint_every: int = D.checkpoint_every
    """timesteps between checkpoints (0: at the end only)"""
    torch_threads: int | None = D.torch_threads
    """torch.set_num_threads (None: torch's default)"""
    env_threads: int = D.env_threads
    """threads that step the env's swarms (numba; the results do not depend on it)"""
    progress_bar: bool = D.progress_bar
    """progress on stderr (a tqdm bar on a terminal, else a line every 10 s)"""
    verbose: int = D.verbose
    """1: SB3's table after every rollout; 0: quiet"""


def config_from_args(args: Args) -> TrainConfig:
    if args.resume:
        return resume_config(args, args.out)
    return TrainConfig(
        scenario=args.scenario, timesteps=args.timesteps, num_envs=args.num_envs, seed=args.seed,
        action_mode=args.residual_mode, residual_scale=args.residual_scale, agent_dt=args.agent_dt,
        observe_time=args.observe_time, duration=args.duration, reward_target=args.reward_target,
        reward=args.reward, n_steps=args.n_steps, batch_size=args.batch_size,
        learning_rate=args.learning_rate,
        gamma=args.gamma, gae_lambda=args.gae_lambda, ent_coef=args.ent_coef, clip_range=args.clip_range,
        n_epochs=args.n_epochs, net_arch=args.net_arch, log_std_init=args.log_std_init, eval_every=args.eval_every,
        eval_seeds=args.eval_seeds, eval_duration=args.eval_duration, checkpoint_every=args.checkpoint_every,
        out_dir=args.out, torch_threads=args.torch_threads,
        env_threads=args.env_threads, progress_bar=args.progress_bar, verbose=args.verbose,
    )


def main(args: Args) -> TrainResult:
    config = config_from_args(args)
    if not config.residual:
        raise SystemExit(f"--residual-mode must be a residual mode, got {config.action_mode!r}; "
                         "pure PPO is agents/train_ppo.py")
    result = train(config, resume=args.resume)
    t = result.timing
    rate = "no new steps"
    if t["steps_per_s"]:
        rate = f"{t['steps_per_s']:.0f} steps/s, env share {100 * t['env_share']:.0f}%"
    print(f"done: {result.num_timesteps:,} timesteps, {t['wall_s']:.0f} s ({rate}); wrote {result.out_dir}/ "
          f"(model.zip, best/ by the selection seeds, progress.csv, evaluations.json, timing.json)")
    return result


if __name__ == "__main__":
    main(parse_dataclass_args(Args))
