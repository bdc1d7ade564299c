"""The README's first episode: the paper's scenario flown by the expert through the PettingZoo API.

Prints each agent's return, its constraint costs summed over the episode (steps with a
collision, connectivity, funnel or overturn violation: all 0 for the expert) and the final
formation error. About 5 s for the 60 s episode once the kernels are compiled (the first run
after installing compiles them: a few minutes, announced on stderr).

    python examples/first_episode.py [--duration SECONDS]
"""

import argparse

import quadformation_env as qf

parser = argparse.ArgumentParser(description="The README's first episode, flown by the expert.")
parser.add_argument("--duration", type=float, default=None, help="episode length, s (default: the scenario's 60 s)")
args = parser.parse_args()

env = qf.parallel_env("paper", **({} if args.duration is None else {"duration": args.duration}))
obs, infos = env.reset(seed=0)
expert = qf.ExpertPolicy(env)                     # the paper's controller, corrected
ret = dict.fromkeys(env.agents, 0.0)
costs = {a: dict.fromkeys(("cost_collision", "cost_connectivity", "cost_funnel", "cost_overturn"), 0.0)
         for a in env.agents}
while env.agents:
    obs, rew, term, trunc, infos = env.step(expert(obs))
    for a in rew:
        ret[a] += rew[a]
        for k in costs[a]:
            costs[a][k] += infos[a][k]
print(f"{env.scenario.name}, {env.scenario.duration:g} s:")
for a in ret:
    summed = ", ".join(f"{k.removeprefix('cost_')} {v:g}" for k, v in costs[a].items())
    print(f"  {a}: return {ret[a]:.2f}; costs {summed}; final formation error {infos[a]['formation_error']:.4f} m")
