"""Reference rollouts for the bitwise "realism features off" test (``tests/envs/test_reference_rollouts.py``).

The fixture ``reference_rollouts.npz`` beside this file was recorded with the code *before*
the realism features (motor model, latency, randomisation, wind and gusts, pushes, sensor
delay and dropout, new action spaces) existed: the commit
``a9a45dc`` ("Expert closed-loop and policy tests ...") plus the untracked files of that time.
With every feature off, the current code must reproduce it bit for bit.

The expert's directional derivatives (§5.3, §7.5) were central differences then; they are
forward mode now (``ExpertGains.derivatives``), which rounds differently. The rollouts here
therefore ask for ``derivatives="central"``, the implementation the fixture was recorded with;
``tests/control/test_expert_closed_loop.py`` checks that the two fly the same trajectories to
floating-point tolerance.

Re-record only when a change of the *defaults* is intended (and say so in the commit)::

    python tests/data/reference_rollouts.py        # rewrites reference_rollouts.npz

Each rollout returns a dict of arrays: global states (``env.state()``), observations
(float32) and a few info arrays, subsampled every ``EVERY`` steps plus the last one. Rewards
are not recorded: they are a function of these signals that ``tests/envs/test_signals.py`` checks
against the definition of ``RewardWeights``.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

import quadformation_env as qf

EVERY = 25
HERE = os.path.dirname(os.path.abspath(__file__))
FIXTURE = os.path.join(HERE, "reference_rollouts.npz")
INFO_KEYS = ("cost", "formation_error", "margin_funnel", "margin_collision", "interception_error")
CENTRAL = qf.ExpertGains(derivatives="central")
"""The expert's gains in every rollout: the expert as it was when the fixture was recorded
("paper" and "tetrahedron" override no gain)."""


def _record(env, policy, steps, seed):
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents
    states, observations = [env.state()], [np.stack([obs[a] for a in agents])]
    info_log = {k: [] for k in INFO_KEYS}
    for k in range(steps):
        act = policy(obs)
        obs, _, term, trunc, infos = env.step(act)
        if k % EVERY == EVERY - 1 or k == steps - 1 or not env.agents:
            states.append(env.state())
            observations.append(np.stack([obs[a] for a in agents]))
            for key in INFO_KEYS:
                info_log[key].append(np.array([infos[a][key] for a in agents], dtype=np.float64))
        if not env.agents:
            break
    out = {"state": np.stack(states), "obs": np.stack(observations)}
    out.update({f"info_{k}": np.stack(v) for k, v in info_log.items()})
    return out


def _random_policy(env, seed, scale):
    rng = np.random.default_rng(seed)

    def act(obs):
        return {a: rng.uniform(-scale, scale, 4).astype(np.float32) for a in env.agents}

    return act


def _vector(seed=7, steps=60):
    sc = qf.make_scenario("paper")
    ini = sc.initial.__class__(positions=sc.initial.positions, euler=sc.initial.euler,
                               position_jitter=0.5, random_tilt_deg=30.0)
    venv = qf.vector_env(3, "paper", initial=ini, disturbance_phase_range=3.0)
    obs, _ = venv.reset(seed=seed)
    rng = np.random.default_rng(seed)
    states, observations = [venv.state()], [obs.copy()]
    for k in range(steps):
        obs, *_ = venv.step(rng.uniform(-0.1, 0.1, (3, 3, 4)).astype(np.float32))
        if k % 10 == 9:
            states.append(venv.state())
            observations.append(obs.copy())
    return {"state": np.stack(states), "obs": np.stack(observations)}


def rollouts() -> dict[str, dict[str, np.ndarray]]:
    """Every reference rollout, by name."""
    out = {}
    for name in ("paper", "tetrahedron"):  # 1 s of the expert at 500 Hz
        env = qf.parallel_env(name)
        out[f"expert_{name}"] = _record(env, qf.ExpertPolicy(env, gains=CENTRAL), 500, seed=0)
    env = qf.parallel_env("paper")
    out["random_paper"] = _record(env, _random_policy(env, 1, 0.05), 150, seed=1)
    oct_ini = dataclasses.replace(qf.make_scenario("octahedron").initial, euler=None)  # upright: runs 0.6 s
    env = qf.parallel_env("octahedron", agent_dt=0.01, initial=oct_ini)
    out["random_octahedron"] = _record(env, _random_policy(env, 2, 0.05), 60, seed=2)
    env = qf.parallel_env("paper", action_mode="residual", expert_gains=CENTRAL)
    out["residual_paper"] = _record(env, _random_policy(env, 3, 0.5), 25, seed=3)
    env = qf.parallel_env("paper", sensor_noise=None, disturbance=None)
    out["random_paper_clean"] = _record(env, _random_policy(env, 4, 0.1), 100, seed=4)
    out["vector_paper"] = _vector()
    return out


def flatten(rolls: dict[str, dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {f"{name}/{key}": arr for name, d in rolls.items() for key, arr in d.items()}


if __name__ == "__main__":
    np.savez_compressed(FIXTURE, **flatten(rollouts()))
    print(f"wrote {FIXTURE} ({os.path.getsize(FIXTURE) / 1024:.0f} KiB)")
