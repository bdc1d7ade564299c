"""``python -m quadformation_env`` (and its console script ``quadformation-env``), run as a subprocess."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from quadformation_env import ACTION_MODES, SCENARIOS, __version__
from quadformation_env.envs.modes import MODES
from quadformation_env.harness import policies as pol

ROOT = Path(__file__).resolve().parent.parent


def _run(*args: str, cmd: tuple[str, ...] = (sys.executable, "-m", "quadformation_env")):
    return subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=ROOT, timeout=600)


def test_no_argument_prints_a_short_help():
    out = _run()
    assert out.returncode == 0, out.stderr
    for word in ("scenarios", "modes", "policies", "info", "baselines/run_expert.py", "agents/train_residual_ppo.py"):
        assert word in out.stdout, word
    assert len(out.stdout.splitlines()) < 30


def test_an_unknown_command_is_one_line_and_exit_2():
    out = _run("fly")
    assert out.returncode == 2
    assert out.stdout == "" and len(out.stderr.strip().splitlines()) == 1 and "'fly'" in out.stderr


def test_scenarios_lists_the_registry():
    out = _run("scenarios")
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines()[2:]}
    assert list(rows) == list(SCENARIOS)
    assert rows["paper"][1:5] == ["3", "3", "edges,", "1.00"] and rows["swarm9"][1] == "9"
    assert "60 s" in out.stdout and "failure case" in out.stdout and out.stderr == ""


def test_modes_lists_every_mode_with_its_width_and_step():
    out = _run("modes")
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line for line in out.stdout.splitlines()[2:]}
    assert list(rows) == list(ACTION_MODES)
    for name, mode in MODES.items():
        assert rows[name].split()[1] == str(mode.dim)
        assert ("20 ms" in rows[name]) == mode.hosts_expert and len(rows[name].split()) > 4
    assert "velocity profile" in rows["residual_velocity"]


def test_policies_lists_the_evaluation_names_and_the_shipped_checkpoints():
    out = _run("policies")
    assert out.returncode == 0, out.stderr
    names = pol.EVALUATE_POLICIES + pol.MARL_POLICIES
    assert set(pol.POLICY_HELP) == set(names)
    for name in names:
        assert any(line.split()[:1] == [name] for line in out.stdout.splitlines()), name
    for policy, folder in pol.SHIPPED_CHECKPOINTS.items():
        assert (ROOT / "agents" / "checkpoints" / folder).is_dir(), folder
        assert any(f"agents/checkpoints/{folder}" in line and line.split()[-1] == policy
                   for line in out.stdout.splitlines()), folder


def test_evaluate_script_accepts_the_same_policy_names():
    """agents/evaluate.py takes its policy lists and shipped checkpoints from the package."""
    from _scripts import load_script

    ev = load_script("agents/evaluate.py", "evaluate_script_for_names")
    assert ev.ALL_POLICIES == pol.EVALUATE_POLICIES and ev.MARL_POLICIES == pol.MARL_POLICIES
    assert os.path.basename(ev.SHIPPED_RESIDUAL) == pol.SHIPPED_CHECKPOINTS["residual"]


def test_info_names_the_version_the_cache_and_the_extras():
    out = _run("info")
    assert out.returncode == 0, out.stderr
    assert __version__ in out.stdout and "kernel cache:" in out.stdout
    assert all(f"extra {e}" in out.stdout for e in ("rl", "ray", "viz")) or "extras: unknown" in out.stdout


def test_the_console_script():
    eps = [e for e in entry_points(group="console_scripts") if e.name == "quadformation-env"]
    if not eps:
        pytest.skip("quadformation_env is not installed with its console script (pip install -e .)")
    assert eps[0].value == "quadformation_env.__main__:main"
    script = shutil.which("quadformation-env", path=os.path.dirname(sys.executable))
    if script is None:
        pytest.skip("the console script is not beside this interpreter")
    out = _run("modes", cmd=(script,))
    assert out.returncode == 0 and "residual_velocity" in out.stdout, out.stderr
    out = _run("nope", cmd=(script,))
    assert out.returncode == 2 and out.stderr.startswith("quadformation-env: unknown command")
