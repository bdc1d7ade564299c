"""The scripts in ``examples/`` run and print what their docstrings say (short runs)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CASES = {
    "first_episode.py": (["--duration", "2"], [r"paper, 2 s:", r"quad_2: return -?\d+\.\d+; costs collision 0, "
                                               r"connectivity 0, funnel 0, overturn 0; final formation error"]),
    "vector_env_expert.py": (["--duration", "1", "--num-envs", "4"],
                             [r"4 swarms x 50 steps \(residual mode, agent step 20 ms\)", r"[\d,]+ swarm-steps/s",
                              r"violations \(agent-steps\): collision 0, connectivity 0, funnel 0, overturn 0"]),
    "custom_scenario.py": (["--duration", "2"], [r"keywords: tetrahedron, N = 4, 2 s, final formation error mean",
                                                 r"make_scenario: tetrahedron, N = 4, 2 s"]),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_example_runs(name):
    args, patterns = CASES[name]
    path = ROOT / "examples" / name
    assert (path.read_text(encoding="utf-8").startswith('"""')), "each example opens with its docstring"
    out = subprocess.run([sys.executable, str(path), *args], capture_output=True, text=True, cwd=ROOT, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    for pattern in patterns:
        assert re.search(pattern, out.stdout), (pattern, out.stdout)


def test_every_example_is_tested():
    assert sorted(p.name for p in (ROOT / "examples").glob("*.py")) == sorted(CASES)
