"""Pure PPO (stable-baselines3) without the expert, CleanRL style.

    python agents/train_ppo.py --scenario paper --timesteps 2e6 --num-envs 32 --seed 0 --out runs/ppo_paper_s0
    python agents/train_ppo.py --action-mode ctbr --agent-dt 0.02 --out runs/ppo_ctbr_s0
    python agents/train_ppo.py --out runs/ppo_paper_s0 --timesteps 3e6 --resume

``--action-mode`` is any of the core's modes that does not host the expert (``wrench``:
thrust and body torques, the default; ``ctbr``: thrust and body rates through the onboard
rate loop; ``rotor``: rotor commands, scenarios with motor models).

The observation is the same as the residual agent's minus the expert's command (wrench mode
has no hosted expert). The agent step is the scenario's ``control_dt``, 2 ms in ``"paper"``
(the attitude dynamics need >= 200 Hz, ``docs/controller.md`` §9), so a 60 s episode is 30 000
agent steps and ``--gamma 0.99`` looks only 0.2 s ahead; ``--agent-dt 0.02`` trades control
bandwidth for horizon. The initial mean action is about 0 (SB3's 0.01-gain action layer):
half ``f_max`` (the paper vehicle's hover thrust) and zero torque.
"""

from __future__ import annotations

from dataclasses import dataclass

from quadformation_env.harness.training import TrainConfig, TrainResult, parse_dataclass_args, resume_config, train

D = TrainConfig


@dataclass
class Args:
    """Train a pure PPO policy (wrench actions) on the formation task."""

    scenario: str = "paper"
    """registered scenario name (quadformation_env.SCENARIOS)"""
    timesteps: int = D.timesteps
    """total agent-steps (rows x vector steps); accepts 2e6"""
    num_envs: int = D.num_envs
    """parallel swarms (SB3 rows = num_envs x N agents)"""
    seed: int = D.seed
    """seed of torch, SB3 and the training swarms"""
    action_mode: str = "wrench"
    """the core's action mode (wrench, ctbr or rotor; not a residual mode: that is train_residual_ppo.py)"""
    agent_dt: float | None = None
    """agent step in s (None: the scenario's control_dt, 2 ms)"""
    duration: float | None = D.duration
    """training episode length in s (None: the scenario's)"""
    out: str = "runs/ppo"
    """run folder (model, normaliser statistics, config, logs, best/, checkpoints/)"""
    resume: bool = False
    """continue the run in --out from its newest checkpoint"""
    n_steps: int = D.n_steps
    """PPO rollout length per row"""
    batch_size: int = D.batch_size
    """PPO minibatch size"""
    learning_rate: float = D.learning_rate
    """Adam learning rate"""
    gamma: float = 0.99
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
    log_std_init: float = -1.0
    """initial log std of the Gaussian policy, action units"""
    eval_every: int = D.eval_every
    """timesteps between evaluations on the selection seeds (0: start and end only)"""
    eval_seeds: tuple[int, ...] = D.eval_seeds
    """fixed selection seeds (the best/ model is chosen on these)"""
    eval_duration: float | None = D.eval_duration
    """selection episode length in s (None: --duration, else the scenario's)"""
    checkpoint_every: int = D.checkpoint_every
    """timesteps between checkpoints (0: at the end only)"""
    observe_time: bool = D.observe_time
    """let the policy see the clock (time since reset)"""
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
        action_mode=args.action_mode, residual_scale=None, agent_dt=args.agent_dt, duration=args.duration,
        observe_time=args.observe_time,
        n_steps=args.n_steps, batch_size=args.batch_size, learning_rate=args.learning_rate, gamma=args.gamma,
        gae_lambda=args.gae_lambda, ent_coef=args.ent_coef, clip_range=args.clip_range, n_epochs=args.n_epochs,
        net_arch=args.net_arch, log_std_init=args.log_std_init, zero_init_action=False,
        eval_every=args.eval_every, eval_seeds=args.eval_seeds, eval_duration=args.eval_duration,
        checkpoint_every=args.checkpoint_every, out_dir=args.out, torch_threads=args.torch_threads,
        env_threads=args.env_threads,
        progress_bar=args.progress_bar, verbose=args.verbose,
    )


def main(args: Args) -> TrainResult:
    config = config_from_args(args)
    if config.residual:
        raise SystemExit(f"--action-mode {config.action_mode!r} hosts the expert; residual policies are "
                         "agents/train_residual_ppo.py")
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
