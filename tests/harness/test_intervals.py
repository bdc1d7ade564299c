"""The intervals of the evaluation tables (percentile bootstrap for means, hierarchical over
training runs where runs are pooled, clipped to the quantity's range) and the naming of the
steady-state window; on synthetic per-episode values, no rollout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadformation_env.harness import rl_eval
from quadformation_env.harness.metrics import BOOTSTRAP_RESAMPLES, bootstrap_interval, t_interval
from quadformation_env.harness.residual_study import Study, _policy_row

DURATION = 60.0


def _pe(values: dict[str, np.ndarray], n: int, label="x", runs=None, duration=DURATION) -> rl_eval.PolicyEval:
    """A PolicyEval of ``n`` synthetic episodes: ``values`` for some float metrics, 1.0 for the others."""
    metrics = {m: np.asarray(values.get(m, np.ones(n)), dtype=np.float64) for m in rl_eval.FLOAT_METRICS}
    metrics.update({m: np.zeros(n, dtype=bool) for m in rl_eval.BOOL_METRICS})
    metrics["survived"] = np.ones(n, dtype=bool)
    return rl_eval.PolicyEval(label, {}, tuple(range(n)), metrics, ["truncated"] * n, runs=runs, duration=duration)


def _skewed_runs(rng, means=(3.0, 20.0, 60.0), episodes=50):
    """Three training runs whose episodes are log-normal around very different means (one run
    fails to learn): the case where the t-interval over the runs' means goes below zero."""
    x = np.concatenate([rng.lognormal(math.log(m), 0.6, episodes) for m in means])
    return x, np.repeat(np.arange(len(means)), episodes)


def test_the_t_interval_over_three_skewed_runs_goes_negative_and_the_bootstrap_does_not():
    x, runs = _skewed_runs(np.random.default_rng(1))
    means = [x[runs == r].mean() for r in range(3)]
    assert t_interval(means)[0] < 0.0  # what the tables showed: a negative distance
    lo, hi = bootstrap_interval(x, runs, bounds=(0.0, math.inf))
    assert 0.0 < lo < x.mean() < hi
    assert min(x) <= lo and hi <= max(x)


@pytest.mark.parametrize("seed", range(5))
def test_a_positive_quantity_never_gets_a_negative_bound(seed):
    rng = np.random.default_rng(seed)
    x, runs = _skewed_runs(rng)
    pooled = _pe({"interception_ss_m": x, "formation_ss_m": x / 100.0, "min_distance_m": x / 10.0}, len(x),
                 runs=runs).summary()
    single = _pe({"interception_ss_m": x[:5]}, 5).summary()  # few episodes, one of them far out
    for s in (pooled, single):
        for key in ("interception_ss_m", "formation_ss_m", "min_distance_m", "control_effort", "torque_peak_Nm"):
            lo, hi = s[key]["ci95"]
            assert 0.0 <= lo <= s[key]["mean"] <= hi, (key, lo, hi)
    # a near-zero error with one large outlier: still no negative end
    lo, _ = bootstrap_interval(np.r_[np.full(9, 1e-3), 5.0], bounds=rl_eval.metric_range("formation_ss_m"))
    assert lo >= 0.0


def test_a_settle_time_interval_stays_within_the_episode():
    rng = np.random.default_rng(3)
    # two runs settle late, one at the very end of a 60 s episode: the t-interval of the means passes 60 s
    settle = np.concatenate([rng.uniform(20.0, 40.0, 50), rng.uniform(50.0, 60.0, 50), np.full(50, 59.98)])
    runs = np.repeat(np.arange(3), 50)
    means = [settle[runs == r].mean() for r in range(3)]
    assert t_interval(means)[1] > DURATION
    s = _pe({"settle_time_s": settle, "end_time_s": np.full(150, DURATION)}, 150, runs=runs).summary()
    lo, hi = s["settle_time_s"]["ci95"]
    assert 0.0 <= lo <= hi <= DURATION
    assert rl_eval.metric_range("settle_time_s", DURATION) == (0.0, DURATION)
    # the clip itself: bounds cut an interval that would leave them
    assert bootstrap_interval([59.0, 61.0, 62.0], bounds=(0.0, DURATION))[1] == DURATION


def test_the_bootstrap_is_deterministic():
    x, runs = _skewed_runs(np.random.default_rng(7))
    for groups in (None, runs):
        a = bootstrap_interval(x, groups)
        b = bootstrap_interval(x.copy(), None if groups is None else groups.copy())
        assert a == b
    assert _pe({"interception_ss_m": x}, len(x), runs=runs).summary() == \
        _pe({"interception_ss_m": x.copy()}, len(x), runs=runs.copy()).summary()
    # a different seed gives a (slightly) different interval: the seed is what makes it repeatable
    assert bootstrap_interval(x, seed=1) != bootstrap_interval(x)
    assert BOOTSTRAP_RESAMPLES == 10_000


def test_on_a_large_normal_sample_the_bootstrap_agrees_with_the_t_interval():
    rng = np.random.default_rng(11)
    x = rng.normal(5.0, 2.0, 4000)
    lo_t, hi_t = t_interval(x)
    lo_b, hi_b = bootstrap_interval(x)
    half = 0.5 * (hi_t - lo_t)
    assert abs(lo_b - lo_t) < 0.05 * half and abs(hi_b - hi_t) < 0.05 * half
    # hierarchical, runs drawn from one distribution: resampling both levels counts the episodes'
    # spread twice, so it is conservative: wider than the pooled t-interval, by at most sqrt(2)
    runs = np.repeat(np.arange(20), 200)
    lo_h, hi_h = bootstrap_interval(x, runs)
    assert 1.0 < (hi_h - lo_h) / (hi_t - lo_t) < math.sqrt(2.0) * 1.05


def test_the_hierarchical_bootstrap_resamples_runs_and_episodes():
    # every run the same mean, the episodes spread: only the within-run resampling gives width
    x = np.concatenate([np.linspace(0.0, 2.0, 51)] * 3)
    runs = np.repeat(np.arange(3), 51)
    lo, hi = bootstrap_interval(x, runs)
    assert lo < 1.0 < hi
    # every episode of a run equal, the runs apart: only the run resampling gives width, as wide as the runs
    y = np.repeat([1.0, 2.0, 6.0], 50)
    lo, hi = bootstrap_interval(y, np.repeat(np.arange(3), 50))
    assert 1.0 <= lo < y.mean() < hi <= 6.0
    # unequal runs and NaNs (episodes that did not reach the end) are handled
    z = np.r_[np.full(10, 1.0), np.full(40, 3.0), np.nan, np.nan]
    g = np.r_[np.zeros(10), np.ones(40), 0, 1]
    lo, hi = bootstrap_interval(z, g)
    assert 1.0 <= lo <= np.nanmean(z) <= hi <= 3.0


def test_rates_keep_wilson_intervals():
    pe = _pe({}, 10)
    pe.metrics["violated_any"][:3] = True
    s = pe.summary()["violated_any"]
    assert s["rate"] == 0.3 and s["ci95"] == pytest.approx([0.1078, 0.6032], abs=1e-4)


def test_the_residual_studys_rows_use_the_bootstrap():
    rng = np.random.default_rng(5)
    pes = [_pe({k: rng.lognormal(math.log(m), 0.6, 50) for k in ("interception_mean_m", "interception_ss_m",
                                                                    "formation_mean_m", "formation_ss_m")}
               | {"settle_time_s": np.full(50, 59.9 if m > 10 else 20.0)}, 50) for m in (3.0, 20.0, 60.0)]
    row = _policy_row(pes)
    for key in ("interception_mean_m", "interception_ss_m", "formation_mean_m", "formation_ss_m"):
        lo, hi = row[key]["ci95"]
        assert 0.0 <= lo <= row[key]["mean"] <= hi and len(row[key]["per_seed"]) == 3
    assert row["settle_time_s"]["ci95"][1] <= DURATION


# ---------------------------------------------------------------------------------------------
# The steady-state window, named by what it is
# ---------------------------------------------------------------------------------------------
def test_the_steady_window_label():
    assert rl_eval.steady_window_label(10.0, 60.0) == "last 10 s"
    assert rl_eval.steady_window_label(10.0) == "last 10 s"
    assert rl_eval.steady_window_label(10.0, 8.0) == "last 8 s = whole episode"
    assert rl_eval.steady_window_label(4.0, 8.0) == "last 4 s"
    assert rl_eval.metric_title("formation_ss_m", 10.0, 8.0)[0].endswith("last 8 s = whole episode")
    assert rl_eval.metric_title("interception_ss_m", 10.0, 60.0)[0].endswith("last 10 s")


def _result(duration: float, steady_window: float = rl_eval.STEADY_WINDOW) -> rl_eval.EvalResult:
    pe = _pe({}, 3, duration=duration)
    return rl_eval.EvalResult(scenario="paper", seeds=(1, 2, 3), duration=duration, metric_dt=0.02,
                              steady_window=steady_window, policies={"expert": pe})


@pytest.mark.parametrize(("duration", "window", "label"), [
    (8.0, 10.0, "last 8 s = whole episode"), (60.0, 10.0, "last 10 s"), (8.0, 4.0, "last 4 s"),
    (10.0, 10.0, "last 10 s = whole episode")])
def test_a_short_episodes_table_names_its_window(duration, window, label):
    text = _result(duration, window).markdown()
    head = next(line for line in text.splitlines() if line.startswith("| policy |"))
    assert f"interception, {label} (m)" in head and f"formation, {label} (m)" in head
    assert ("interception, last 10 s (m)" in head) == (label == "last 10 s")
    if "10" not in label:
        assert "last 10 s" not in text
    assert "percentile-bootstrap" in text and "Wilson" in text and "t-interval" not in text
    assert _result(duration, window).to_dict()["steady_window_used_s"] == min(window, duration)


def test_the_residual_studys_table_names_its_window():
    def study(durations):
        return Study(runs=[], results={("paper", d): _result(d) for d in durations})

    assert study([8.0]).window_label() == "last 8 s = whole episode"
    assert "interception, last 8 s = whole episode (m)" in study([8.0]).markdown()
    assert study([60.0, 120.0]).window_label() == "last 10 s"
    assert "or the whole episode" in study([8.0, 60.0]).window_label()
    assert "last 10 s" not in study([8.0]).markdown()
