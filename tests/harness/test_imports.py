"""The harness's modules import one another without a circle, lazy imports inside functions included."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

import quadformation_env.harness as harness

HARNESS = os.path.dirname(harness.__file__)
MODULES = sorted(n[:-3] for n in os.listdir(HARNESS) if n.endswith(".py") and n != "__init__.py")


def _harness_imports(name: str) -> set[str]:
    """Harness modules that module ``name`` imports anywhere in its source (top level or in functions)."""
    tree = ast.parse(open(os.path.join(HARNESS, name + ".py")).read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:
                out |= {node.module} if node.module else {a.name for a in node.names}
            elif node.level == 0 and (node.module or "").startswith("quadformation_env.harness"):
                parts = node.module.split(".")
                out |= {parts[2]} if len(parts) > 2 else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[2] for a in node.names if a.name.startswith("quadformation_env.harness.")}
    return out & set(MODULES)


GRAPH = {m: _harness_imports(m) for m in MODULES}


def _closure(m: str) -> set[str]:
    seen, todo = set(), [m]
    while todo:
        for d in GRAPH[todo.pop()]:
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_the_graph_sees_imports():
    assert "rl_eval" in GRAPH["training"] and "runs" in GRAPH["policies"] and "rollout" in GRAPH["rl_eval"]


def test_no_import_circle():
    circles = [m for m in MODULES if m in _closure(m)]
    assert not circles, {m: sorted(GRAPH[m]) for m in circles}


def test_each_module_imports_with_only_what_it_declares():
    """Each module in a fresh interpreter, with every harness module outside its import closure blocked."""
    script = (
        "import sys, importlib\n"
        "for b in sys.argv[2:]: sys.modules['quadformation_env.harness.' + b] = None\n"
        "importlib.import_module('quadformation_env.harness.' + sys.argv[1])\n"
    )
    failed = {}
    for m in MODULES:
        blocked = sorted(set(MODULES) - _closure(m) - {m})
        proc = subprocess.run([sys.executable, "-c", script, m, *blocked], capture_output=True, text=True)
        if proc.returncode:
            failed[m] = proc.stderr.strip().splitlines()[-1]
    assert not failed, failed


def test_the_harness_imports_without_the_rl_extra():
    """The main job (``baselines/run_expert.py``, installed with the ``viz`` extra only) and the
    evaluation of analytic policies need neither torch nor stable-baselines3: every harness module
    imports with both blocked, and the main job's script starts."""
    blocked = ("import sys\n"
               "class Blocked:\n"
               "    def find_spec(self, name, path=None, target=None):\n"
               "        if name.split('.')[0] in ('torch', 'stable_baselines3', 'ray'):\n"
               "            raise ImportError(f'{name} is blocked')\n"
               "sys.meta_path.insert(0, Blocked())\n")
    code = blocked + "".join(f"import quadformation_env.harness.{m}\n" for m in MODULES
                             if m not in ("rllib_training", "distributed"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    script = os.path.join(os.path.dirname(os.path.dirname(HARNESS)), "baselines", "run_expert.py")
    proc = subprocess.run([sys.executable, "-c", blocked + f"sys.argv = [{script!r}, '--help']\n"
                           f"exec(compile(open({script!r}).read(), {script!r}, 'exec'))"],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "--scenario" in proc.stdout, proc.stderr[-2000:]
