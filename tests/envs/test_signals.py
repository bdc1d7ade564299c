"""The default reward: its formula, its scaling with the agent step, and that crashing never pays.

The formula is ``scenarios.RewardWeights``'s docstring, recomputed here from the step's own
signals (errors, actions, costs, termination); the ordering tests fly the expert, hover and
uniformly random actions on the same seeds.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import quadformation_env as qf
from quadformation_env.dynamics.disturbances import Push
from quadformation_env.envs.modes import MODES
from quadformation_env.envs.signals import REWARD_TERMS
from quadformation_env.harness import rl_eval
from quadformation_env.harness.policies import PolicySpec, expert_spec, hover_spec, random_spec
from quadformation_env.scenarios import Constraints, RewardWeights

TERMS = tuple(f"reward_{k}" for k in REWARD_TERMS)
SEEDS = (5, 6)


def _saturate(x):
    return min(math.log1p(x) / math.log(1001.0), 1.0)


def _rollout(env, steps, policy):
    obs, _ = env.reset(seed=3)
    for _ in range(steps):
        act = policy(obs)
        obs, rew, term, trunc, infos = env.step(act)
        yield act, rew, infos, any(term.values())
        if not env.agents:
            return


@pytest.mark.parametrize("mode, share", [("wrench", 1.0), ("residual", 1.0), ("residual_velocity", 1.0),
                                         ("ctbr", 1.0), ("velocity", 1.0), ("velocity", 0.0), ("wrench", 0.5)])
def test_reward_is_its_documented_formula(mode, share):
    """Share 1 is the default (the team shares the target term); 0, the leader's reward alone has it."""
    env = qf.parallel_env(qf.make_scenario("paper", reward=RewardWeights(target_share=share)), action_mode=mode)
    w, dt = env.core.scenario.reward, env.core.agent_dt
    leader = env.possible_agents[env.core.scenario.leader]
    horizon = env.core.max_steps * dt
    rng = np.random.default_rng(0)
    dim = env.core.action_dim
    seen_termination = False
    steps = 40 if MODES[mode].hosts_expert else 400

    def policy(obs):
        return {a: rng.uniform(-1, 1, dim) for a in obs}

    for act, rew, infos, terminated in _rollout(env, steps, policy):
        for a in rew:
            info = infos[a]
            want = {
                "reward_formation": -dt * w.formation * _saturate(info["formation_error"] / w.formation_scale),
                "reward_target": -dt * (1.0 if a == leader else share) * w.target
                * _saturate(info["interception_error"] / w.target_scale),
                "reward_control": -dt * w.control * float(np.sum(np.square(act[a]))) / dim,
                "reward_cost": -dt * w.cost * min(info["cost"], 1.0),
                "reward_alive": dt * w.alive,
                "reward_termination": -w.termination * horizon * w.penalty_rate if terminated else 0.0,
            }
            for key, value in want.items():
                assert info[key] == pytest.approx(value, rel=1e-9, abs=1e-12), (mode, key)
            assert rew[a] == pytest.approx(sum(info[k] for k in TERMS), rel=1e-12, abs=1e-12)
            rate = (rew[a] - info["reward_termination"]) / dt
            assert w.alive - w.penalty_rate - 1e-12 <= rate <= w.alive + 1e-12
        seen_termination |= terminated
    assert seen_termination or MODES[mode].hosts_expert  # random wrench/ctbr actions overturn within 0.8 s


def test_reward_weights_are_validated():
    for bad in ({"control": math.nan}, {"formation": math.inf}, {"target": -1.0}, {"alive": -0.5},
                {"formation_scale": 0.0}, {"target_scale": math.inf}, {"termination": -1.0},
                {"target_share": 1.5}, {"target_share": -0.1}):
        with pytest.raises(ValueError, match=f"RewardWeights.{next(iter(bad))}"):
            RewardWeights(**bad)


def test_return_does_not_grow_with_the_number_of_agent_steps():
    """The same flight (the expert; hosted with a zero residual at 20 ms, driven at 2 ms in
    wrench mode) has the same return at either agent step: the reward is a rate per second."""
    res = rl_eval.evaluate({"2 ms": expert_spec(),
                            "20 ms": PolicySpec("expert", label="20 ms", action_mode="residual", agent_dt=0.02),
                            "200 ms": PolicySpec("expert", label="200 ms", action_mode="residual", agent_dt=0.2)},
                           "paper", SEEDS, duration=20.0, keep_example=False)
    r = {k: res[k].metrics["episode_return"] for k in ("2 ms", "20 ms", "200 ms")}
    assert np.all(r["2 ms"] > 0.5 * 20.0)  # of at most 20 s x 1/s
    np.testing.assert_allclose(r["20 ms"], r["2 ms"], rtol=0.01)
    np.testing.assert_allclose(r["200 ms"], r["2 ms"], rtol=0.03)


def _returns(scenario, specs, seeds=SEEDS, **overrides):
    res = rl_eval.evaluate(specs, scenario, seeds, keep_example=False, **overrides)
    return {k: res[k] for k in specs}


def _check_crashing_never_pays(pes):
    """Every episode cut short returns less than every episode that reached the time limit."""
    full, short = [], []
    for pe in pes:
        ret, survived = pe.metrics["episode_return"], pe.metrics["survived"]
        full += list(ret[survived])
        short += list(ret[~survived])
    if full and short:
        assert max(short) < min(full)


def _check_ordering(scenario):
    pes = _returns(scenario, {"expert": expert_spec(), "hover": hover_spec(), "random": random_spec()})
    ex = pes["expert"].metrics["episode_return"].mean()
    for other in ("hover", "random"):
        assert ex > pes[other].metrics["episode_return"].mean(), (scenario, other)
    _check_crashing_never_pays(pes.values())


def test_expert_beats_hover_and_random_on_paper():
    _check_ordering("paper")


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(qf.SCENARIOS))
def test_expert_beats_hover_and_random_on_every_scenario(scenario):
    _check_ordering(scenario)


@pytest.mark.parametrize("mode", ["ctbr", "residual", "residual_velocity"])
def test_random_actions_score_below_the_expert_in_every_mode(mode):
    """Random actions in ``mode`` against the expert on the same seeds (in the residual modes
    the expert is the zero residual of the same mode)."""
    if mode.startswith("residual"):
        expert = PolicySpec("expert", label="expert", action_mode=mode)
    else:
        expert = expert_spec()
    pes = _returns("paper", {"expert": expert, "random": random_spec(action_mode=mode)}, duration=20.0)
    assert pes["random"].metrics["episode_return"].max() < pes["expert"].metrics["episode_return"].min()


@pytest.mark.slow
def test_random_rotor_commands_score_below_the_expert():
    pes = _returns("crazyflie", {"expert": expert_spec(), "random": random_spec(action_mode="rotor")}, duration=20.0)
    assert pes["random"].metrics["episode_return"].max() < pes["expert"].metrics["episode_return"].min()


def test_an_episode_cut_short_scores_below_the_same_policys_full_episode():
    """The expert flown with a collision distance it violates (0.8 m; its closest approach is
    0.76 m), with a push that makes a vehicle diverge, and as usual: each cut-short episode
    returns less than the full one."""
    spec = {"expert": expert_spec()}
    full = _returns("paper", spec)["expert"]
    assert full.metrics["survived"].all()
    collided = _returns("paper", spec, constraints=Constraints(collision_distance=0.8))["expert"]
    assert set(collided.termination) == {"collision"}
    sc = qf.make_scenario("paper")
    push = sc.disturbance + Push(start=5.0, duration=0.5, force=(2e5, 0.0, 0.0), vehicles=(0,))
    diverged = _returns("paper", spec, disturbance=push)["expert"]
    assert set(diverged.termination) <= {"diverged", "non_finite", "overturn", "collision"}
    assert not diverged.metrics["survived"].any()
    for cut in (collided, diverged):
        assert np.all(cut.metrics["episode_return"] < full.metrics["episode_return"])
        assert np.all(cut.metrics["episode_return"] < 0.0)  # below any full episode (those are >= 0)


def test_termination_penalty_follows_the_time_limit():
    """``P = termination * T * penalty_rate`` with ``T = max_steps * agent_dt``."""
    w = dataclasses.replace(RewardWeights(), termination=2.0)
    env = qf.parallel_env("paper", reward=w, max_steps=500)
    _, infos = env.reset(seed=0)
    rng = np.random.default_rng(1)
    while env.agents:
        _, _, term, _, infos = env.step({a: rng.uniform(-1, 1, 4) for a in env.agents})
    assert any(term.values())
    info = next(iter(infos.values()))
    assert info["reward_termination"] == pytest.approx(-2.0 * 500 * env.core.agent_dt * w.penalty_rate)
