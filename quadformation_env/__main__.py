"""The command line: what the package holds and what is installed.

    python -m quadformation_env scenarios     # or the console script: quadformation-env scenarios
    python -m quadformation_env modes
    python -m quadformation_env policies
    python -m quadformation_env info

Every list is read from where the package defines it: the scenario registry
(:data:`~quadformation_env.scenarios.SCENARIOS`), the action modes
(:data:`~quadformation_env.envs.modes.MODES`) and the evaluation script's policy names
(:mod:`quadformation_env.harness.policies`).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import re
import sys
import warnings

PACKAGE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(PACKAGE)
SCRIPTS = (
    ("baselines/run_expert.py", "fly the expert on a scenario: metrics, figures, --video, --replay"),
    ("agents/train_residual_ppo.py", "train a residual PPO policy on top of the expert"),
)


def _table(rows: list[tuple], header: tuple) -> None:
    widths = [max(len(str(r[k])) for r in [header, *rows]) for k in range(len(header))]
    for r in [header, tuple("-" * w for w in widths), *rows]:
        print("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())


def _first_line(doc: str | None) -> str:
    return doc.strip().splitlines()[0].rstrip(".").replace("``", "") if doc and doc.strip() else ""


def scenarios() -> None:
    from .scenarios import SCENARIOS

    rows = []
    for name, factory in SCENARIOS.items():
        with warnings.catch_warnings():  # pyramid_ambiguous warns of its uncovered pair, as it should
            warnings.simplefilter("ignore")
            sc = factory()
        d = sc.graph.distances
        span = f"{min(d):.2f} m" if max(d) - min(d) < 5e-3 else f"{min(d):.2f}-{max(d):.2f} m"
        rows.append((name, sc.n, f"{len(sc.graph.edges)} edges, {span}", f"{sc.duration:g} s",
                     _first_line(factory.__doc__)))
    _table(rows, ("scenario", "N", "graph", "duration", "what"))


def _mode_lines() -> dict[str, str]:
    """The one-line description of each mode, from the table of ``envs.modes``' docstring."""
    from .envs import modes

    out: dict[str, str] = {}
    name = None
    for line in (modes.__doc__ or "").splitlines():
        m = re.match(r"``(\w+)``\s+\d+\s+(.*)", line)
        if m:
            name = m.group(1)
            out[name] = m.group(2).strip()
        elif name and line.startswith(" ") and line.strip():
            out[name] += " " + line.strip()
        else:
            name = None
    return {k: v.split(";")[0].split(" (")[0].replace("``", "") for k, v in out.items()}


def modes() -> None:
    from .envs.modes import MODES

    lines = _mode_lines()
    rows = []
    for m in MODES.values():
        dt = m.default_agent_dt
        rows.append((m.name, m.dim, "control_dt" if dt is None else f"{dt * 1e3:g} ms", lines.get(m.name, "")))
    _table(rows, ("mode", "dim", "agent step", "what"))


def policies() -> None:
    from .harness import policies as pol

    names = pol.EVALUATE_POLICIES + pol.MARL_POLICIES
    print("python agents/evaluate.py --policies NAME ...")
    _table([(n, pol.POLICY_HELP.get(n, "")) for n in names], ("policy", "what"))
    print("aliases: " + ", ".join(f"{a} = {b}" for a, b in pol.POLICY_ALIASES.items()))
    folder = os.path.join(ROOT, "agents", "checkpoints")
    if not os.path.isdir(folder):
        print("\nshipped checkpoints: none here (they are in agents/checkpoints/ of a source checkout)")
        return
    default_of = {v: k for k, v in pol.SHIPPED_CHECKPOINTS.items()}
    rows = []
    for name in sorted(os.listdir(folder)):
        try:
            with open(os.path.join(folder, name, "config.json")) as f:
                cfg = json.load(f)
        except (OSError, ValueError):
            continue
        rows.append((f"agents/checkpoints/{name}", cfg.get("action_mode", "?"), cfg.get("scenario", "?"),
                     default_of.get(name, "-")))
    print()
    _table(rows, ("shipped checkpoint", "action mode", "trained on", "default of"))


def _extras() -> dict[str, list[str]]:
    """Extra -> the import names of its requirements, from the installed package's metadata."""
    from importlib.metadata import PackageNotFoundError, requires

    try:
        reqs = requires("quadformation_env") or []
    except PackageNotFoundError:
        return {}
    out: dict[str, list[str]] = {}
    for req in reqs:
        m = re.match(r"([A-Za-z0-9_.-]+).*;\s*extra\s*==\s*['\"](\w+)['\"]", req)
        if m and m.group(2) != "dev":
            out.setdefault(m.group(2), []).append(m.group(1).replace("-", "_").lower())
    return out


def info() -> None:
    from . import __version__

    print(f"quadformation_env {__version__} (python {sys.version.split()[0]}), at {PACKAGE}")
    custom = os.environ.get("NUMBA_CACHE_DIR")
    where = custom or os.path.join(PACKAGE, "**", "__pycache__")
    base = custom or PACKAGE
    cached = sum(n.endswith(".nbi") for _, _, files in os.walk(base) for n in files)
    print(f"kernel cache: {where}{' (NUMBA_CACHE_DIR)' if custom else ''}; {cached} kernels cached"
          + ("" if os.access(base, os.W_OK) else " (read-only: numba falls back to its user cache)"))
    extras = _extras()
    if not extras:
        print("extras: unknown (no installed package metadata; pip install -e . first)")
    for extra, mods in sorted(extras.items()):
        missing = [m for m in dict.fromkeys(mods) if importlib.util.find_spec(m) is None]
        print(f"extra {extra:4s}: " + ("importable" if not missing else f"missing {', '.join(missing)}")
              + f"  (pip install -e \".[{extra}]\")" * bool(missing))


COMMANDS = {
    "scenarios": (scenarios, "the registered scenarios: N, formation graph, duration, what"),
    "modes": (modes, "the action modes: action width, default agent step, what"),
    "policies": (policies, "the names agents/evaluate.py --policies accepts, and the shipped checkpoints"),
    "info": (info, "version, the numba kernel cache, which optional extras import"),
}


def main(argv: list[str] | None = None) -> int:
    scripts = "\n".join(f"  python {path:30s} {what}" for path, what in SCRIPTS)
    prog = os.path.basename(sys.argv[0]) if argv is None else "quadformation-env"
    parser = argparse.ArgumentParser(
        prog="python -m quadformation_env" if prog == "__main__.py" else prog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Quadrotor swarm formation flight: list what the package holds.",
        epilog=f"the main scripts (from a source checkout; --help on each):\n{scripts}")
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(COMMANDS) + "}")
    for name, (_, text) in COMMANDS.items():
        sub.add_parser(name, help=text, description=text)
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and not argv[0].startswith("-") and argv[0] not in COMMANDS:
        print(f"{parser.prog}: unknown command {argv[0]!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    COMMANDS[args.command][0]()
    return 0


if __name__ == "__main__":
    sys.exit(main())
