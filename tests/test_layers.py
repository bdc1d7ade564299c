"""The package's layers import downwards only, and no kernel depends on the harness.

``quadformation_env._kernel_cache`` leaves the modules of ``ABOVE_KERNELS`` out of the hash
that invalidates numba's cache; that is only sound while no module below them imports them.
"""

from __future__ import annotations

import ast
import os

import quadformation_env
from quadformation_env._kernel_cache import ABOVE_KERNELS

PKG = os.path.dirname(quadformation_env.__file__)
LAYERS = ("dynamics", "formation", "scenarios", "control", "envs")
"""The simulation layers, lowest first (README, "How the code is laid out")."""


def _modules():
    for root, _, files in os.walk(PKG):
        for name in files:
            if name.endswith(".py"):
                path = os.path.join(root, name)
                rel = os.path.relpath(path, PKG)
                yield rel, path


def _imports(path: str, rel: str) -> set[str]:
    """Top-level package parts (``"envs"``, ``"training.py"``, ...) that the module imports."""
    tree = ast.parse(open(path).read())
    pkg_parts = rel.split(os.sep)[:-1]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg_parts[: len(pkg_parts) - (node.level - 1)]
                target = base + (node.module.split(".") if node.module else [])
                names = [target] if node.module else [target + [a.name] for a in node.names]
            elif node.module and node.module.startswith("quadformation_env"):
                names = [node.module.split(".")[1:]]
            else:
                continue
        elif isinstance(node, ast.Import):
            names = [a.name.split(".")[1:] for a in node.names if a.name.startswith("quadformation_env.")]
        else:
            continue
        for parts in names:
            if parts:
                top = parts[0]
                out.add(top if os.path.isdir(os.path.join(PKG, top)) else top + ".py")
    return out


def _top(rel: str) -> str:
    return rel.split(os.sep)[0]


def test_no_module_below_the_harness_imports_it():
    offenders = []
    for rel, path in _modules():
        if _top(rel) in ABOVE_KERNELS:
            continue
        bad = _imports(path, rel) & set(ABOVE_KERNELS)
        if bad:
            offenders.append((rel, sorted(bad)))
    assert not offenders, offenders


def test_simulation_layers_import_downwards_only():
    offenders = []
    for rel, path in _modules():
        top = _top(rel)
        if top not in LAYERS:
            continue
        higher = set(LAYERS[LAYERS.index(top) + 1:])
        bad = _imports(path, rel) & higher
        if bad:
            offenders.append((rel, sorted(bad)))
    assert not offenders, offenders


def test_the_checks_see_imports():
    """The import walk finds a known relative import (so the two tests above can fail)."""
    rel = os.path.join("envs", "core.py")
    assert "control" in _imports(os.path.join(PKG, rel), rel)
    rel = os.path.join("harness", "training.py")
    assert "envs" in _imports(os.path.join(PKG, rel), rel)
