"""Every ``qf.X`` / ``quadformation_env.X`` that the README and docs/environment.md name resolves,
and the names the README builds from the top level are exported there."""

from __future__ import annotations

import importlib
import importlib.util
import re
from pathlib import Path

import pytest

import quadformation_env as qf

ROOT = Path(__file__).resolve().parent.parent
DOCS = ("README.md", "docs/environment.md")
NAME = re.compile(r"(?<![\w./])(?:qf|quadformation_env)\.([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)")
TOP_LEVEL = ("RewardWeights", "SensorNoise", "ACTION_MODES", "SCENARIOS", "make_scenario", "Scenario",
             "ExpertPolicy", "ExpertGains", "parallel_env", "vector_env", "env")
"""Names the README uses without a module path (``RewardWeights(...)``, ``make_scenario(name, **fields)``)."""


def _mentioned() -> list[str]:
    found = set()
    for doc in DOCS:
        found |= set(NAME.findall((ROOT / doc).read_text(encoding="utf-8")))
    return sorted(found)


def test_the_docs_name_something():
    names = _mentioned()
    assert {"parallel_env", "ExpertPolicy", "vector_env", "SCENARIOS"} <= set(names), names


@pytest.mark.parametrize("dotted", _mentioned())
def test_each_mentioned_name_resolves(dotted):
    parts = dotted.split(".")
    assert hasattr(qf, parts[0]) or importlib.util.find_spec(f"quadformation_env.{parts[0]}"), dotted
    obj, path = qf, "quadformation_env"
    for part in parts:
        path += "." + part
        if not hasattr(obj, part):
            try:
                importlib.import_module(path)
            except ModuleNotFoundError as exc:
                if not (exc.name or "").startswith("quadformation_env"):
                    pytest.skip(f"{dotted} needs {exc.name} (an optional extra)")
                raise
        obj = getattr(obj, part)


@pytest.mark.parametrize("name", TOP_LEVEL)
def test_the_readme_names_are_exported_at_the_top(name):
    assert name in qf.__all__ and getattr(qf, name) is not None


def test_every_exported_name_resolves():
    missing = [n for n in qf.__all__ if not hasattr(qf, n)]
    assert not missing
    assert qf.RewardWeights(control=0.1).control == 0.1 and "residual_velocity" in qf.ACTION_MODES


def test_the_package_ships_its_type_marker():
    assert (ROOT / "quadformation_env" / "py.typed").is_file()
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert "py.typed" in cfg["tool"]["setuptools"]["package-data"]["quadformation_env"]
