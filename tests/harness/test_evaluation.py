"""The analytic baseline's evaluation library, figures and scripts (``quadformation_env.harness.evaluation``).

Fast tests use runs of a few seconds. The ``slow`` ones (``pytest -m slow``) check the closed
loop against ``docs/controller.md`` §12: the full 60 s paper run, the tetrahedron, and a Monte Carlo
batch.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from gymnasium.error import DependencyNotInstalled

from quadformation_env.harness.evaluation import (
    PAPER_REFERENCE,
    ExpertRun,
    format_table,
    monte_carlo,
    run_expert,
)
from quadformation_env.harness.metrics import settle_time
from quadformation_env.harness.runs import to_jsonable, write_json

ROOT = Path(__file__).resolve().parents[2]

METRIC_KEYS = {
    "scenario", "seed", "initial_edge_error_m", "settle_time_s", "max_abs_edge_error_after_20s_m",
    "final_edge_error_m", "interception_error_mean_last10s_m", "interception_error_final_m",
    "interception_error_max_after_20s_m", "target_velocity_error_mean_last10s_mps", "min_distance_m",
    "max_tilt_deg", "max_tilt_after_1s_deg", "min_b3z", "min_b3z_initial", "thrust_min_N", "thrust_max_N",
    "thrust_min_after_20s_N", "thrust_max_after_20s_N", "torque_peak_Nm", "torque_peak_after_1s_Nm",
    "torque_peak_after_20s_Nm", "torque_std_after_20s_Nm", "violations", "expert_clamped_samples",
    "expert_singular_samples", "termination_reason", "wall_time_s", "compile_time_s", "simulated_s",
    "wall_time_per_sim_s",
}

# Metrics defined only for windows a 3 s run does not reach.
LATE_KEYS = {"settle_time_s", "max_abs_edge_error_after_20s_m", "interception_error_max_after_20s_m",
             "thrust_min_after_20s_N", "thrust_max_after_20s_N", "torque_peak_after_20s_Nm",
             "torque_std_after_20s_Nm"}


@pytest.fixture(scope="module")
def short_run() -> ExpertRun:
    return run_expert("paper", duration=3.0, seed=0)


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        yield obj


def test_short_run_shapes(short_run):
    r = short_run
    t_len, n, ne = len(r.t), 3, 3
    assert t_len == 1500 and r.log_every == 1
    assert np.allclose(np.diff(r.t), 0.002)
    assert r.pos.shape == r.vel.shape == r.omega.shape == (t_len, n, 3)
    assert r.rot.shape == (t_len, n, 3, 3)
    assert r.thrust.shape == (t_len, n) and r.torque.shape == (t_len, n, 3)
    assert r.edge_error.shape == r.funnel_lower.shape == r.funnel_upper.shape == (t_len, ne)
    assert r.attitude_error.shape == r.omega_error.shape == r.euler.shape == (t_len, n, 3)
    assert r.min_distance.shape == r.min_b3z.shape == r.interception_error.shape == (t_len,)
    assert r.costs.shape == (t_len, 4)
    # The edge errors sit inside the funnel walls; the walls match L(0), U(0) of the paper's funnel.
    assert np.all(r.edge_error > r.funnel_lower - r.edge_d) and np.all(r.edge_error < r.funnel_upper - r.edge_d)
    assert math.isclose(r.funnel_upper[0, 0], math.sqrt(1 + 399.0)) and math.isclose(r.funnel_lower[0, 0], 0.3)
    # Commanded wrench within the actuator map; rotation matrices orthonormal.
    assert r.thrust.min() >= 0 and r.thrust.max() <= 2 * 8.2 * 9.8 + 1e-9
    assert np.allclose(r.rot[:, 0] @ np.swapaxes(r.rot[:, 0], -1, -2), np.eye(3), atol=1e-9)
    # Yaw error is wrapped.
    assert np.all(np.abs(r.attitude_error[..., 2]) <= np.pi + 1e-12)


def test_metrics_keys_finite_and_json_round_trip(short_run, tmp_path):
    m = short_run.metrics()
    assert set(m) == METRIC_KEYS
    for key, val in m.items():
        if key in LATE_KEYS:
            continue
        assert val is not None, key
        assert all(math.isfinite(x) for x in _numbers(val)), key
    assert set(m["violations"]) == {"collision", "connectivity", "funnel", "overturn"}
    assert m["termination_reason"] == "truncated"
    assert m["simulated_s"] == pytest.approx(3.0)
    assert m["max_abs_edge_error_after_20s_m"] is None  # window not reached
    path = write_json(m, tmp_path / "sub" / "metrics.json")
    assert json.loads(Path(path).read_text()) == m
    assert not [p for p in os.listdir(tmp_path / "sub") if p.startswith(".tmp_")]
    table = format_table(m, PAPER_REFERENCE)
    assert table.startswith("| quantity | value |") and "settle_time_s" in table


def test_json_writer_strict_and_numpy():
    obj = {"a": np.float32(1.5), "b": np.arange(3), "c": float("nan"), "d": [np.inf, np.bool_(True)]}
    assert to_jsonable(obj) == {"a": 1.5, "b": [0, 1, 2], "c": None, "d": [None, True]}


def test_settle_time_definition():
    t = np.arange(6) * 1.0
    assert settle_time(t, np.array([1, 1, 0.01, 1, 0.01, 0.01])) == 4.0
    assert settle_time(t, np.full(6, 0.01)) == 0.0
    assert settle_time(t, np.array([0.01, 0.01, 0.01, 0.01, 0.01, 1.0])) is None


def test_log_every_keeps_constraint_extremes(short_run):
    r5 = run_expert("paper", duration=3.0, seed=0, log_every=5)
    assert len(r5.t) == 300
    np.testing.assert_array_equal(r5.pos, short_run.pos[::5])  # same rollout, subsampled
    np.testing.assert_allclose(r5.min_distance, short_run.min_distance.reshape(-1, 5).min(1))
    assert r5.metrics()["min_distance_m"] == pytest.approx(short_run.metrics()["min_distance_m"])


def test_run_expert_rejects_residual_mode():
    with pytest.raises(ValueError, match="wrench"):
        run_expert("paper", duration=0.1, action_mode="residual")


def test_plots_write_six_pngs(short_run, tmp_path):
    pytest.importorskip("matplotlib")
    from quadformation_env.harness.plotting import FIGURE_FILES, plot_expert_run

    paths = plot_expert_run(short_run, tmp_path)
    assert sorted(os.path.basename(p) for p in paths) == sorted(FIGURE_FILES.values())
    for p in paths:
        data = Path(p).read_bytes()
        assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_monte_carlo_small_batch(tmp_path):
    res = monte_carlo("paper", runs=4, duration=2.0, seed=3)
    assert res.runs == 4
    for arr in (res.success, res.settle_time, res.min_distance, res.min_b3z, res.interception_error_last10s,
                res.end_time, res.termination_reason, res.resamples):
        assert len(arr) == 4
    assert res.final_edge_error.shape == (4, 3) and res.initial_positions.shape == (4, 3, 3)
    assert all(len(v) == 4 for v in res.violated.values())
    np.testing.assert_allclose(res.end_time, 2.0)
    assert set(res.termination_reason) == {"truncated"}
    # Distinct random draws per swarm; attitudes upright within the tilt bound.
    assert len({tuple(p.ravel().round(6)) for p in res.initial_positions}) == 4
    assert np.all(res.min_b3z_initial >= math.cos(math.radians(60.0)) - 1e-9)
    assert np.all(res.min_distance > 0.3)
    s = res.summary()
    assert s["runs"] == 4 and 0.0 <= s["success_rate"] <= 1.0
    back = json.loads(Path(write_json({"summary": s, "per_run": res.per_run()}, tmp_path / "mc.json")).read_text())
    assert back["summary"]["runs"] == 4 and len(back["per_run"]["min_distance_m"]) == 4
    try:
        from quadformation_env.harness.plotting import plot_monte_carlo

        png = plot_monte_carlo(res, tmp_path / "mc.png")
    except DependencyNotInstalled:  # no matplotlib, no figure
        return
    assert os.path.getsize(png) > 10_000


def test_monte_carlo_matches_parallel_env_row():
    """Row b of the batch is the same rollout as the ParallelEnv seeded with seed + b."""
    res = monte_carlo("paper", runs=2, duration=0.5, seed=7)
    from quadformation_env.envs import parallel_env
    from quadformation_env.scenarios import InitialState, make_scenario

    base = make_scenario("paper")
    ini = InitialState(positions=base.initial.positions, euler=None, position_jitter=2.0, random_tilt_deg=60.0)
    env = parallel_env(base, initial=ini, duration=0.5, disturbance_phase_range=np.pi)
    env.reset(seed=8)
    if res.resamples[1] == 0:
        np.testing.assert_array_equal(env.core.x[0, :, 0:3], res.initial_positions[1])


def test_monte_carlo_resamples_infeasible_starts():
    # A 4 m jitter often stretches edge 1-2 (16.3 m nominal) past the funnel's 20 m upper wall.
    res = monte_carlo("paper", runs=16, duration=0.05, seed=0, position_jitter=4.0)
    assert res.resamples.sum() > 0
    d = np.linalg.norm(res.initial_positions[:, :, None] - res.initial_positions[:, None], axis=-1)
    iu = np.triu_indices(3, 1)
    assert np.all(d[:, iu[0], iu[1]] < 20.0 - 0.1) and np.all(d[:, iu[0], iu[1]] > 0.3 + 0.1)


def test_run_expert_script(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "baselines" / "run_expert.py"), "--scenario", "paper", "--duration", "1",
         "--out", str(out)],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| settle_time_s |" in proc.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["simulated_s"] == pytest.approx(1.0)
    pngs = sorted(p.name for p in out.glob("*.png"))
    if pngs or "matplotlib" in sys.modules:
        assert len(pngs) == 6


def test_monte_carlo_script(tmp_path):
    out = tmp_path / "mc"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "baselines" / "monte_carlo.py"), "--runs", "2", "--duration", "0.2",
         "--out", str(out), "--no-plots"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    assert "| success_rate |" in proc.stdout
    assert json.loads((out / "monte_carlo.json").read_text())["summary"]["runs"] == 2


# ---------------------------------------------------------------------------------------------
# Slow: closed-loop checks against docs/controller.md §12
# ---------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_paper_60s_meets_section_12_1():
    r = run_expert("paper", duration=60.0, seed=0)
    m = r.metrics()
    abs_e = np.abs(r.edge_error).max(-1)
    assert np.all(abs_e[r.t >= 15.0] < 0.05)
    assert np.all(abs_e[r.t >= 20.0] < 0.02)
    assert m["settle_time_s"] is not None and m["settle_time_s"] < 15.0
    assert m["interception_error_mean_last10s_m"] < 0.15
    assert m["target_velocity_error_mean_last10s_mps"] < 0.05
    assert m["min_distance_m"] > 0.3
    assert m["min_b3z"] >= m["min_b3z_initial"] - 1e-9
    assert m["termination_reason"] == "truncated"
    assert all(v == 0 for v in m["violations"].values())
    assert m["expert_clamped_samples"] == 0 and m["expert_singular_samples"] == 0
    assert r.costs.sum() == 0
    # the reference column's bounds ("<= X") hold for the run they are printed beside
    bounds = {k: float(v.split()[1]) for k, v in PAPER_REFERENCE.items() if v.startswith("<=")}
    assert bounds.keys() == {"interception_error_max_after_20s_m", "torque_peak_after_20s_Nm"}
    for key, bound in bounds.items():
        assert m[key] <= bound, (key, m[key], bound)


@pytest.mark.slow
def test_tetrahedron_settles_within_20s():
    r = run_expert("tetrahedron", duration=25.0, seed=0)
    m = r.metrics()
    assert m["settle_time_s"] is not None and m["settle_time_s"] < 20.0
    assert m["min_distance_m"] > 0.3
    assert all(v == 0 for v in m["violations"].values())
    assert m["termination_reason"] == "truncated"


@pytest.mark.slow
def test_monte_carlo_50_runs_no_collision_or_overturn():
    res = monte_carlo("paper", runs=50, duration=30.0, seed=100)
    assert not res.violated["collision"].any()
    assert not res.violated["overturn"].any()
    assert np.all(res.min_distance > 0.3)
    assert np.all(res.min_b3z > 0.0)
    assert set(res.termination_reason) == {"truncated"}
