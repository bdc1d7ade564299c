"""A registered scenario with fields overridden by keyword, flown by the expert.

Any ``Scenario`` field is a keyword of ``qf.parallel_env`` (here the tetrahedron of four paper
vehicles, 10 s long, without sensor noise); ``qf.make_scenario`` builds the same scenario as a
value (here also with a heavier control penalty, ``qf.RewardWeights(control=0.1)``) that
``qf.parallel_env`` takes in place of a name. Prints the final formation error of both runs
(the same: the reward does not change the flight). About 3 s once the kernels are compiled.

    python examples/custom_scenario.py [--duration SECONDS]
"""

import argparse

import quadformation_env as qf

parser = argparse.ArgumentParser(description="A scenario with fields overridden, flown by the expert.")
parser.add_argument("--duration", type=float, default=10.0, help="episode length, s")
args = parser.parse_args()


def fly(env) -> dict[str, float]:
    """One episode by the expert; each agent's formation error at the end, m."""
    obs, infos = env.reset(seed=0)
    expert = qf.ExpertPolicy(env)
    while env.agents:
        obs, rew, term, trunc, infos = env.step(expert(obs))
    return {a: info["formation_error"] for a, info in infos.items()}


by_keyword = qf.parallel_env("tetrahedron", duration=args.duration, sensor_noise=None)
sc = qf.make_scenario("tetrahedron", duration=args.duration, sensor_noise=None, reward=qf.RewardWeights(control=0.1))
for label, env in (("keywords", by_keyword), ("make_scenario", qf.parallel_env(sc))):
    err = fly(env)
    print(f"{label}: {env.scenario.name}, N = {env.scenario.n}, {env.scenario.duration:g} s, final formation error "
          f"mean {sum(err.values()) / len(err):.4f} m, max {max(err.values()):.4f} m")
