"""The evaluation harness (``quadformation_env.harness.rl_eval``) and its policy registry."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os

import numpy as np
import pytest

from quadformation_env.control.gains import ExpertGains
from quadformation_env.envs import ACTION_MODES
from quadformation_env.harness import rl_eval
from quadformation_env.harness.metrics import bootstrap_interval, student_t975, t_interval, wilson_interval
from quadformation_env.harness.policies import (
    PolicySpec,
    expert_spec,
    gradient_spec,
    hover_spec,
    random_spec,
    velocity_law_spec,
)
from quadformation_env.harness.runs import ObsNormalizer

SEEDS = (11, 12)
DURATION = 2.0
PHYSICAL = tuple(m for m in rl_eval.FLOAT_METRICS if m not in ("episode_return", "reward_integral")) + \
    rl_eval.BOOL_METRICS
"""Metrics of the flown trajectory; the returns also reward each policy's own action (mode dependent)."""


@pytest.fixture(scope="module")
def basic():
    return rl_eval.evaluate({"expert": expert_spec(), "hover": hover_spec(), "random": random_spec()}, "paper",
                            SEEDS, DURATION)


def test_harness_reports_every_metric(basic):
    assert list(basic.policies) == ["expert", "hover", "random"]
    for name, pe in basic.policies.items():
        assert pe.seeds == SEEDS and len(pe.termination) == 2
        for m in rl_eval.FLOAT_METRICS + rl_eval.BOOL_METRICS:
            assert pe.metrics[m].shape == (2,), (name, m)
        s = pe.summary()
        for m in rl_eval.FLOAT_METRICS:
            assert m in s
        for m in rl_eval.BOOL_METRICS:
            lo, hi = s[m]["ci95"]
            assert 0.0 <= lo <= s[m]["rate"] <= hi <= 1.0
        assert sum(s["termination"].values()) == 2
    ex = basic["expert"].summary()
    # The expert flies the whole 2 s without a violation; the paper's start is far from the formation.
    assert ex["termination"] == {"truncated": 2} and ex["violated_any"]["count"] == 0
    for m in ("formation_rms_m", "formation_ss_m", "interception_ss_m", "control_effort", "torque_peak_Nm",
              "torque_peak_after_1s_Nm", "min_distance_m", "min_b3z"):
        assert ex[m]["n"] == 2 and math.isfinite(ex[m]["mean"]), m
    assert ex["min_distance_m"]["min"] > 0.3 and 0.0 < ex["min_b3z"]["min"] <= 1.0
    assert ex["torque_peak_Nm"]["min"] > ex["torque_peak_after_1s_Nm"]["max"] > 0  # the initial transient
    # Hover cannot hold the paper's tilted start: it overturns (a termination, so no steady state).
    hv = basic["hover"].summary()
    assert hv["termination"] == {"overturn": 2} and hv["violated_overturn"]["count"] == 2
    assert hv["formation_ss_m"] == {"n": 0} and hv["failed"]["rate"] == 1.0
    assert hv["control_effort"]["mean"] == pytest.approx(0.0, abs=1e-12)  # hover = 0 in action units (f_max = 2mg)
    assert basic["random"].summary()["control_effort"]["mean"] > 0.2


def test_markdown_csv_json_and_figures(basic, tmp_path):
    pytest.importorskip("matplotlib")
    paths = basic.save(tmp_path)
    for key in ("markdown", "csv", "episodes", "json", "series", "bars", "trajectories"):
        assert os.path.getsize(paths[key]) > 0, key
    md = open(paths["markdown"]).read()
    for name in basic.policies:
        assert f"| {name} |" in md
    with open(paths["json"]) as fh:
        data = json.load(fh)  # strict JSON: NaN written as null
    assert set(data["policies"]) == {"expert", "hover", "random"}
    assert len(data["policies"]["expert"]["episodes"]) == 2
    with open(paths["csv"], newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["policy"] for r in rows] == ["expert", "hover", "random"]
    assert float(rows[0]["interception_ss_m_mean"]) == pytest.approx(
        basic["expert"].summary()["interception_ss_m"]["mean"])
    assert not any(f.startswith(".tmp_") for f in os.listdir(tmp_path))


def test_bitwise_reproducible():
    specs = {"expert": expert_spec(), "random": random_spec(seed=3), "gradient": gradient_spec()}
    a = rl_eval.evaluate(specs, "paper", SEEDS, 1.0)
    b = rl_eval.evaluate(specs, "paper", SEEDS, 1.0)
    assert json.dumps(a.to_dict(timing=False)) == json.dumps(b.to_dict(timing=False))
    for name in specs:
        for k, v in a[name].series.items():
            np.testing.assert_array_equal(v, b[name].series[k])


def test_same_seed_same_episode_whatever_the_batch():
    """Swarm rows are independent: a seed's episode does not depend on the other seeds run beside it."""
    both = rl_eval.evaluate({"expert": expert_spec(), "random": random_spec()}, "paper", (5, 6), 1.0)
    one = rl_eval.evaluate({"expert": expert_spec(), "random": random_spec()}, "paper", (6,), 1.0)
    for name in ("expert", "random"):
        for m in rl_eval.FLOAT_METRICS + rl_eval.BOOL_METRICS:
            np.testing.assert_array_equal(both[name].metrics[m][1:], one[name].metrics[m], err_msg=f"{name} {m}")


RESIDUAL_MODES = [m for m in ACTION_MODES if m.startswith("residual")]


@pytest.mark.parametrize("mode", RESIDUAL_MODES)
def test_zero_residual_model_evaluates_as_the_expert(mode):
    """A fresh residual PPO (zeroed action layer, deterministic) flies the expert's trajectory bitwise."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import VecNormalize

    from quadformation_env.harness.policies import trained_spec
    from quadformation_env.harness.training import TrainConfig, make_model
    from quadformation_env.wrappers.sb3 import SB3VecEnv

    cfg = TrainConfig(action_mode=mode, num_envs=1, n_steps=8, batch_size=8, seed=None or 0, out_dir="unused")
    vn = VecNormalize(SB3VecEnv(1, "paper", seed=0, observe_time=cfg.observe_time, **cfg.env_kwargs()),
                      clip_obs=cfg.clip_obs)
    vn.reset()
    for _ in range(5):  # non-trivial normaliser statistics
        vn.step(np.zeros((vn.num_envs,) + vn.action_space.shape, np.float32))
    model = make_model(dataclasses.replace(cfg, seed=0), vn)
    w = model.policy.action_net
    assert not w.weight.detach().numpy().any() and not w.bias.detach().numpy().any()
    res = rl_eval.evaluate({"expert": expert_spec(),
                            "zero": trained_spec(cfg, model=(model, ObsNormalizer.from_vecnormalize(vn)))},
                           "paper", SEEDS, DURATION)
    for m in PHYSICAL:
        np.testing.assert_array_equal(res["zero"].metrics[m], res["expert"].metrics[m], err_msg=m)
    for k in ("formation_rms", "interception"):
        np.testing.assert_array_equal(res["zero"].series[k], res["expert"].series[k])


def test_hosted_expert_gains_follow_the_spec():
    """A residual-mode expert spec with gains hosts those gains (the zero residual is that expert)."""
    g = ExpertGains(k_T=1.5)
    res = rl_eval.evaluate({"wrench": expert_spec(g), "hosted": PolicySpec("expert", action_mode="residual", gains=g)},
                           "paper", SEEDS, 1.0)
    for m in PHYSICAL:
        np.testing.assert_array_equal(res["hosted"].metrics[m], res["wrench"].metrics[m], err_msg=m)


def test_retune_interception_gain_picks_the_lowest_feasible():
    rt = rl_eval.retune_interception_gain("paper", SEEDS, DURATION, grid=(0.5, 1.0))
    assert [r["k_T"] for r in rt.table] == [0.5, 1.0] and rt.default_k_T == 0.5
    feasible = [r for r in rt.table if r["failed"] <= rt.table[0]["failed"]]
    best = min(feasible, key=lambda r: r["interception_ss_m"])
    assert rt.k_T == best["k_T"] and rt.gains.k_T == rt.k_T
    assert sum(r["chosen"] for r in rt.table) == 1


def test_intervals():
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(10, 10)[1] == 1.0 and all(math.isnan(v) for v in wilson_interval(0, 0))
    # Student's t 97.5 % quantiles as printed in tables (3 decimals) and beyond 30 df
    assert student_t975(1) == pytest.approx(12.706, abs=5e-4) and student_t975(2) == pytest.approx(4.303, abs=5e-4)
    assert student_t975(60) == pytest.approx(2.0003, abs=2e-4)
    assert student_t975(120) == pytest.approx(1.9799, abs=2e-4)
    lo, hi = t_interval([1.0, 2.0, 3.0, np.nan])
    h = student_t975(2) / math.sqrt(3)
    assert (lo, hi) == pytest.approx((2.0 - h, 2.0 + h), rel=1e-12)
    assert (lo, hi) == pytest.approx((2.0 - 4.303 / math.sqrt(3), 2.0 + 4.303 / math.sqrt(3)), abs=5e-4)


def _pe(end, failed, ret, task=None):
    m = {"end_time_s": np.array(end, float), "failed": np.array(failed), "episode_return": np.array(ret, float),
         "flies_task": np.array(task if task is not None else [False] * len(end))}
    return rl_eval.PolicyEval("x", {}, tuple(range(len(end))), m, [])


def test_selection_key_ranks_survival_then_task_then_failures_then_return():
    key = rl_eval.selection_key
    # all failing: the longest-surviving ranks first, whatever its return
    assert key(_pe([3.0, 4.0], [True, True], [-59, -58])) < key(_pe([0.1, 0.2], [True, True], [-50, -50]))
    # the same survival: more episodes flying the task first, even with more violations and a lower return
    assert key(_pe([60, 60], [True, True], [40, 40], [True, True])) < key(
        _pe([60, 60], [False, False], [50, 50], [True, False]))
    # the same survival and task count: fewer failed episodes first, then the higher return
    assert key(_pe([60, 60], [False, False], [40, 40])) < key(_pe([60, 60], [True, False], [50, 50]))
    assert key(_pe([60, 60], [False, False], [45, 45])) < key(_pe([60, 60], [False, False], [40, 40]))
    assert len(key(_pe([60], [False], [1.0]))) == rl_eval.SELECTION_KEY_LEN


def test_stored_selection_key_drops_another_ranking():
    assert rl_eval.stored_selection_key([-60.0, -2, 1, -40.0]) == (-60.0, -2, 1, -40.0)
    assert rl_eval.stored_selection_key([-60.0, 1, -40.0]) is None  # written under the 3-term ranking
    assert rl_eval.stored_selection_key(None) is None


def test_selection_with_all_failing_checkpoints_picks_the_longest_surviving():
    """Pure PPO's early checkpoints all crash; ``best/`` must still move off the step-0 policy.
    The selection of :func:`training.train` is ``min(selection_key)``: a policy that flies longer
    wins over the step-0 one that crashes at once."""
    crash_now = _pe([0.02] * 4, [True] * 4, [-60.0] * 4)
    later = [_pe([0.5 * k] * 4, [True] * 4, [-60.0 + 0.3 * k] * 4) for k in range(1, 5)]
    best = min([crash_now, *later], key=rl_eval.selection_key)
    assert best is later[-1]


def test_seed_sets_and_errors():
    held = rl_eval.held_out_seeds(32)
    assert len(held) == 32 and not set(held) & set(rl_eval.SELECTION_SEEDS)
    with pytest.raises(ValueError, match="whole multiple"):
        rl_eval.evaluate({"expert": expert_spec()}, "paper", SEEDS, 1.0, metric_dt=0.003)
    with pytest.raises(ValueError, match="unknown policy kind"):
        PolicySpec("nope")
    with pytest.raises(ValueError, match="model_dir"):
        PolicySpec("sb3")


def test_learning_curves_from_progress_csv(tmp_path):
    pytest.importorskip("matplotlib")
    runs = []
    for k in range(3):
        d = tmp_path / f"run{k}"
        d.mkdir()
        with open(d / "progress.csv", "w") as fh:
            fh.write("time/total_timesteps,rollout/ep_rew_mean,eval/interception_ss_m\n")
            for step in range(1, 6):
                fh.write(f"{step * 1000},{-10 + step + k},{1.0 / step if step % 2 else ''}\n")
        runs.append(str(d))
    path = rl_eval.plot_learning_curves({"a": runs[:2], "b": runs[2:]}, str(tmp_path / "lc.png"))
    assert os.path.getsize(path) > 0


def test_a_pooled_policys_intervals_are_over_its_runs_and_their_episodes(basic):
    """Pooling runs (e.g. training seeds): the mean is over every episode, the interval of the mean a
    hierarchical bootstrap (the runs, then the episodes within them) clipped to the metric's range,
    the rates' Wilson intervals over the episodes."""
    pooled = basic.pooled(["expert", "random"], "pooled").summary()
    for key in ("min_distance_m", "control_effort", "episode_return"):
        allv = np.concatenate([basic[name].metrics[key] for name in ("expert", "random")])
        runs = np.repeat([0, 1], [basic[name].episodes for name in ("expert", "random")])
        want = bootstrap_interval(allv, runs, bounds=rl_eval.metric_range(key, basic["expert"].duration))
        assert pooled[key]["ci95"] == pytest.approx(list(want), rel=1e-12)
        if key != "episode_return":
            assert pooled[key]["ci95"][0] >= 0.0
        assert pooled[key]["mean"] == pytest.approx(float(np.mean(allv)), rel=1e-12)
    k = int(sum(basic[name].metrics["failed"].sum() for name in ("expert", "random")))
    assert pooled["failed"]["ci95"] == pytest.approx(list(wilson_interval(k, 2 * len(SEEDS))))


def test_flies_task_is_the_from_scratch_bar(basic):
    """``flies_task``: the velocity law holds ``paper``'s formation (0.096 m) and the target (0.41 m)
    over the last 10 s of 60 s; the expert after 2 s has not formed yet; hover overturns."""
    law = rl_eval.evaluate({"law": velocity_law_spec()}, "paper", SEEDS)["law"].metrics
    assert np.all(law["flies_task"]) and np.all(law["formation_ss_m"] < rl_eval.TASK_FORMATION_M)
    assert not np.any(basic["expert"].metrics["flies_task"]) and not np.any(basic["hover"].metrics["flies_task"])
