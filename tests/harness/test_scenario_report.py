"""The scenario table: library function and script (short runs)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from quadformation_env.harness.scenario_report import STRESS_VARIANTS, format_markdown, run_scenario, stress_scenario

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_run_scenario_scores_every_run_and_is_deterministic():
    a = run_scenario("paper", runs=2, duration=1.0)
    b = run_scenario("paper", runs=2, duration=1.0)
    assert a.runs == 2 and a.steady_formation_rms.shape == (2,)
    np.testing.assert_array_equal(a.steady_formation_rms, b.steady_formation_rms)
    np.testing.assert_array_equal(a.interception_mean, b.interception_mean)
    s = a.summary()
    assert s["runs_with_collision"] == 0 and s["terminated_runs"] == 0 and s["settled_runs"] == 0
    assert 0.7 < s["min_distance_m"] < 6.0
    md = format_markdown([a])
    assert md.splitlines()[2].startswith("| `paper` | 3 | 2 x 1 | never (0/2)")


def test_failures_are_counted():
    r = run_scenario("paper+lag80ms", runs=1, duration=3.0)
    s = r.summary()
    assert s["terminated_runs"] == 1 and s["termination_reasons"] == ["overturn"] and s["runs_with_overturn"] == 1
    assert stress_scenario(STRESS_VARIANTS[0]).randomization is not None


def test_script_writes_the_table(tmp_path):
    out = tmp_path / "table"
    res = subprocess.run(
        [sys.executable, os.path.join(ROOT, "baselines", "scenario_table.py"), "--scenarios", "paper", "crazyflie",
         "--runs", "1", "--duration", "0.2", "--out", str(out)],
        capture_output=True, text=True, check=True, cwd=ROOT,
    )
    assert "| `crazyflie` | 4 |" in res.stdout
    data = json.loads((out / "scenario_table.json").read_text())
    assert [s["scenario"] for s in data["scenarios"]] == ["paper", "crazyflie"]
    assert (out / "scenario_table.md").read_text().startswith("| scenario |")
