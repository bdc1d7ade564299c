"""A batch of 64 swarms in one Gymnasium VectorEnv, flown by the expert the env hosts.

``action_mode="residual"`` runs the expert inside the compiled step, so the zero residual is
the expert (bit for bit ``ExpertPolicy`` in wrench mode) at a 20 ms agent step;
``--wrench`` flies ``qf.ExpertPolicy(venv)`` from Python instead, at 2 ms. Prints swarm-steps
(and simulated swarm-seconds) per wall-clock second and the constraint violations counted over
the run. About 10 s for 64 swarms of 60 s each on one core, either way.

    python examples/vector_env_expert.py [--duration SECONDS] [--num-envs 64] [--wrench]
"""

import argparse
import time

import numpy as np

import quadformation_env as qf

parser = argparse.ArgumentParser(description="64 swarms flown by the expert in one VectorEnv.")
parser.add_argument("--duration", type=float, default=60.0, help="episode length, s")
parser.add_argument("--num-envs", type=int, default=64, help="swarms in the batch")
parser.add_argument("--wrench", action="store_true", help="ExpertPolicy in wrench mode instead of the hosted expert")
args = parser.parse_args()

mode = "wrench" if args.wrench else "residual"
venv = qf.vector_env(num_envs=args.num_envs, scenario="paper", action_mode=mode, duration=args.duration)
obs, _ = venv.reset(seed=0)
act = qf.ExpertPolicy(venv) if args.wrench else (lambda o: np.zeros(venv.action_space.shape, np.float32))
steps = round(args.duration / venv.agent_dt)                 # one episode: every swarm truncates at the end
violations = dict.fromkeys(("collision", "connectivity", "funnel", "overturn"), 0)
start = time.perf_counter()
for _ in range(steps):
    obs, rew, term, trunc, info = venv.step(act(obs))
    for k in violations:
        violations[k] += int(np.count_nonzero(info[f"cost_{k}"]))
wall = time.perf_counter() - start
print(f"{args.num_envs} swarms x {steps} steps ({mode} mode, agent step {venv.agent_dt * 1e3:g} ms) in {wall:.2f} s: "
      f"{args.num_envs * steps / wall:,.0f} swarm-steps/s, {args.num_envs * args.duration / wall:,.0f} swarm-s/s")
print("violations (agent-steps): " + ", ".join(f"{k} {v}" for k, v in violations.items())
      + f"; swarms that ended early: {int(np.count_nonzero(term))}")
